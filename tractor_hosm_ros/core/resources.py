"""Where the package's shipped files are: source checkout, pip prefix or ROS install space."""

from __future__ import annotations

import difflib
import os
import pathlib
import sys

from .errors import ConfigError

PACKAGE = 'tractor_hosm_ros'
DEFAULT_CONFIG = 'double_step.yaml'
"""The paper scenario's parameter file: what every command uses unless told otherwise."""
BY_WIRE_CONFIG = 'by_wire.yaml'
"""The parameter file of by-wire operation on a tractor's bus."""
SCENARIO_DIR = 'scenarios'


def config_dirs() -> list[pathlib.Path]:
    """Candidate ``config`` directories, most specific first."""
    dirs = [pathlib.Path(__file__).resolve().parents[2] / 'config']  # source checkout
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(pathlib.Path(prefix) / 'share' / PACKAGE / 'config')
    dirs.append(pathlib.Path(sys.prefix) / 'share' / PACKAGE / 'config')
    return dirs


def config_path(name: str = DEFAULT_CONFIG) -> pathlib.Path:
    """Path of shipped config file ``name``; a path that exists is returned unchanged."""
    given = pathlib.Path(name)
    if given.exists():
        return given
    for d in config_dirs():
        if (d / name).exists():
            return d / name
    return given  # the loader then reports the missing file by name


def scenario_names() -> list[str]:
    """Names of the shipped scenarios (``config/scenarios/*.yaml``)."""
    for d in config_dirs():
        if (d / SCENARIO_DIR).is_dir():
            return sorted(p.stem for p in (d / SCENARIO_DIR).glob('*.yaml'))
    return []


def scenario_path(name: str) -> pathlib.Path:
    """The scenario file of ``name`` (a shipped scenario) or a path to a scenario file.

    Raises
    ------
    ConfigError
        If it is neither, naming the closest shipped scenario.
    """
    given = pathlib.Path(name)
    if given.is_file():
        return given
    for d in config_dirs():
        candidate = d / SCENARIO_DIR / f'{name}.yaml'
        if candidate.is_file():
            return candidate
    known = scenario_names()
    match = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f'; did you mean {match[0]}?' if match else ''
    raise ConfigError(
        f'--scenario {name}: no such scenario or file{hint} (shipped: {", ".join(known) or "none"})'
    )
