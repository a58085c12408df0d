"""Scenarios: a manoeuvre, speed, ground, sensors, actuators and implement, in one small file.

A scenario file (``config/scenarios/NAME.yaml``) names presets and overrides the parameters
of a base parameter file (the paper's ``double_step.yaml``, or ``by_wire.yaml`` on a bus)::

    description: Lane change at 40 km/h with a 14 t trailer on a dry road.
    sensors: rtk_ins          # preset names (core/presets.py), optional
    actuators: typical
    implement: trailer_14t
    parameters:               # dotted names of the '/**' section, applied last
      scenario.v_x_kmh: 40.0
      maneuver.kind: sine

The loader expands the presets into explicit parameter values, so a node, a recorded bag and a
result always carry every value that was used. Unknown keys and names are refused with one
line naming the file and the key, and the closest known name.
"""

from __future__ import annotations

import difflib
import pathlib
from dataclasses import dataclass
from typing import Any, Mapping

import yaml

from .errors import ConfigError
from .params import Config, flatten, load_config, load_yaml, yaml_error_line
from .presets import PRESETS, expand

KEYS = ('description', 'sensors', 'actuators', 'implement', 'parameters')
"""The keys a scenario file may have."""


def closest(name: str, known: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean X?"`` for the known name closest to ``name``, or ``""``."""
    match = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f'; did you mean {match[0]}?' if match else ''


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file."""

    name: str
    path: pathlib.Path
    description: str
    presets: dict[str, str]
    parameters: dict[str, Any]

    def overrides(self) -> dict[str, Any]:
        """Dotted-name overrides: the presets expanded, then the file's parameters, then the
        scenario's name."""
        out: dict[str, Any] = {}
        for kind in ('implement', 'sensors', 'actuators'):
            if kind in self.presets:
                out.update(expand(kind, self.presets[kind]))
        out.update(self.parameters)
        for key in ('maneuver.csv_path', 'scenario.speed_csv_path'):
            value = out.get(key)
            if isinstance(value, str) and value and not pathlib.Path(value).is_absolute():
                out[key] = str((self.path.resolve().parent / value).resolve())
        out['scenario.name'] = self.name
        return out


def read_scenario(path: str | pathlib.Path) -> Scenario:
    """Parse and check a scenario file.

    Raises
    ------
    ConfigError
        If the file is missing or not YAML, has an unknown key, names an unknown preset, or
        its ``parameters`` is not a mapping (the message names the file).
    """
    p = pathlib.Path(path)
    try:
        doc = load_yaml(p.read_text(encoding='utf-8'))
    except OSError as err:
        raise ConfigError(f'cannot read scenario file {p}: {err.strerror}') from err
    except yaml.YAMLError as err:
        raise ConfigError(yaml_error_line(p, err)) from err
    if not isinstance(doc, Mapping):
        raise ConfigError(f'{p}: a scenario file is a mapping with keys {", ".join(KEYS)}')
    for key in doc:
        if key not in KEYS:
            raise ConfigError(
                f'{p}: unknown key {key!r}{closest(str(key), KEYS)} (known: {", ".join(KEYS)})'
            )
    presets: dict[str, str] = {}
    for kind in ('sensors', 'actuators', 'implement'):
        if kind in doc:
            name = doc[kind]
            table = PRESETS[kind]
            if name not in table:
                raise ConfigError(
                    f'{p}: unknown {kind} preset {name!r}'
                    f'{closest(str(name), tuple(table))} (known: '
                    f'{", ".join(table)})'
                )
            presets[kind] = name
    params = doc.get('parameters') or {}
    if not isinstance(params, Mapping):
        raise ConfigError(f'{p}: parameters must be a mapping of dotted names to values')
    return Scenario(
        name=p.stem,
        path=p,
        description=str(doc.get('description', '')),
        presets=presets,
        parameters=flatten(params),
    )


def load_scenario_config(
    scenario: Scenario, base: str | pathlib.Path, overrides: Mapping[str, Any] | None = None
) -> Config:
    """The configuration of ``scenario`` on the parameter file ``base``, with ``overrides``
    (the command line's ``--set``) applied last.

    Raises
    ------
    ConfigError
        Naming the scenario file for a bad value it sets (the base file is named by
        :func:`~.params.load_config` for its own).
    """
    merged = scenario.overrides()
    cfg = load_config(base, merged, overrides_source=str(scenario.path))
    if not overrides:
        return cfg
    return load_config(base, {**merged, **overrides})


@dataclass(frozen=True)
class Resolved:
    """A run's configuration with where it came from."""

    cfg: Config
    base: pathlib.Path
    scenario: Scenario | None


def resolve(
    config: str, scenario: str | None = None, overrides: Mapping[str, Any] | None = None
) -> Resolved:
    """The configuration of a command: the parameter file ``config`` (a shipped name or a
    path), the ``scenario`` (a shipped name or a path) on top, then ``overrides``.

    Raises
    ------
    ConfigError
        Naming the file, the scenario or the command line, whichever is wrong.
    """
    from .resources import config_path, scenario_path

    base = config_path(config).resolve()
    if scenario:
        sc = read_scenario(scenario_path(scenario))
        return Resolved(load_scenario_config(sc, base, overrides), base, sc)
    return Resolved(load_config(base, overrides), base, None)
