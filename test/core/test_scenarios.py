"""Scenario files and presets (``core/scenarios.py``, ``core/presets.py``,
``config/scenarios/*.yaml``).

Every shipped scenario loads onto the paper's parameter file and runs; each states what its
description promises; ``paper`` is the paper's parameter file alone, to the bit; and bad input
is refused with one line that names the file and the offending key or value.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import flatten, load_config, to_mapping, with_overrides
from tractor_hosm_ros.core.presets import PRESETS, SOURCES, expand
from tractor_hosm_ros.core.scenarios import load_scenario_config, read_scenario
from tractor_hosm_ros.core.simulate import COLUMNS, simulate

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config'
BASE = CONFIG_DIR / 'double_step.yaml'
SCENARIO_FILES = sorted((CONFIG_DIR / 'scenarios').glob('*.yaml'))
REQUIRED = {
    'paper',
    'paper_rtk',
    'paper_low_cost',
    'transport_40kmh',
    'side_slope_wet',
    'mu_drop',
    'latency_stress',
}


def _load(path: pathlib.Path, overrides: dict | None = None):
    return load_scenario_config(read_scenario(path), BASE, overrides)


def test_the_required_scenarios_are_shipped() -> None:
    assert REQUIRED <= {p.stem for p in SCENARIO_FILES}


@pytest.mark.parametrize('path', SCENARIO_FILES, ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_runs(path: pathlib.Path) -> None:
    scenario = read_scenario(path)
    assert scenario.description
    cfg = load_scenario_config(scenario, BASE)
    assert cfg.scenario.name == path.stem
    flat = flatten(to_mapping(cfg))
    for name, value in scenario.overrides().items():  # presets expanded, then parameters
        assert (
            flat[name] == pytest.approx(value) if isinstance(value, float) else flat[name] == value
        ), name
    result = simulate(with_overrides(cfg, {'scenario.duration_s': 0.3}))
    assert result.success, result.message


S = 'sensors.'
A = 'actuators.'
PROMISES = {
    'side_slope_wet': {
        'scenario.v_x_kmh': 7.0,
        'terrain.slope_deg': 10.0,
        'terrain.friction_factor': pytest.approx(1.0 / 3.0),
    },
    'mu_drop': {
        'terrain.friction_factor': 1.0,
        'terrain.patch_friction_factor': pytest.approx(1.0 / 3.0),
        'terrain.patch_along': 'time',
        'terrain.patch_start': 6.0,
    },
    'transport_40kmh': {
        'scenario.v_x_kmh': 40.0,
        'vehicle.m_i_kg': 14000.0,
        'maneuver.kind': 'sine',
        'terrain.friction_factor': 1.0,
    },
    'latency_stress': {
        A + 'afs.lag_s': 0.27,
        A + 'afs.dead_time_s': 0.24,
        A + 'rtv.lag_s': 0.27,
        A + 'rtv.dead_time_s': 0.24,
        S + 'tractor_v_y.rate_hz': 10.0,
        S + 'tractor_v_x.rate_hz': 10.0,
        S + 'tractor_yaw_rate.rate_hz': 50.0,
        S + 'hitch_angle.rate_hz': 50.0,
    },
    'paper_rtk': {
        S + 'tractor_v_y.noise_std': 0.03,
        A + 'afs.lag_s': 0.1,
        A + 'afs.dead_time_s': 0.1,
    },
    'paper_low_cost': {S + 'tractor_v_y.noise_std': 0.05, S + 'tractor_v_y.rate_hz': 10.0},
}


@pytest.mark.parametrize('name', PROMISES)
def test_scenarios_are_what_they_describe(name: str) -> None:
    flat = flatten(to_mapping(_load(CONFIG_DIR / 'scenarios' / f'{name}.yaml')))
    for key, value in PROMISES[name].items():
        assert flat[key] == value, key


def test_every_preset_loads_and_has_its_source() -> None:
    for kind, table in PRESETS.items():
        assert set(table) == set(SOURCES[kind]), kind
        for name in table:
            assert SOURCES[kind][name]
            load_config(BASE, {k: v for k, v in expand(kind, name).items()})


def test_paper_scenario_is_the_paper_parameter_file_alone() -> None:
    """Same configuration, and the same columns bit for bit over the first step (3 s)."""
    base = load_config(BASE)
    paper = _load(CONFIG_DIR / 'scenarios' / 'paper.yaml')
    assert paper == base
    short = {'scenario.duration_s': 3.0}
    a = simulate(with_overrides(paper, short))
    b = simulate(with_overrides(base, short))
    assert a.success and b.success and a['t_s'].size == 3000
    for name in COLUMNS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# --- bad input ----------------------------------------------------------------------------


def _write(tmp_path: pathlib.Path, name: str, text: str) -> pathlib.Path:
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    return path


BAD_SCENARIOS = {
    'unknown-key': ('sensor: rtk_ins\n', "unknown key 'sensor'; did you mean sensors?"),
    'unknown-preset': (
        'actuators: typcal\n',
        "unknown actuators preset 'typcal'; did you mean typical?",
    ),
    'unknown-parameter': (
        'parameters:\n  sensors.tractor_vy.noise_std: 0.01\n',
        'unknown parameter sensors.tractor_vy.noise_std; did you mean '
        'sensors.tractor_v_y.noise_std?',
    ),
    'negative-lag': (
        'parameters:\n  actuators.afs.lag_s: -0.1\n',
        'actuators.afs.lag_s = -0.1 is outside the allowed range [0, 5] s',
    ),
    'negative-noise': (
        'parameters:\n  sensors.tractor_yaw_rate.noise_std: -1.0e-3\n',
        'sensors.tractor_yaw_rate.noise_std = -0.001 is outside the allowed range [0, inf]',
    ),
    'not-a-mapping': ('- sensors\n', 'a scenario file is a mapping with keys'),
    'parameters-not-a-mapping': ('parameters: 3\n', 'parameters must be a mapping'),
}


@pytest.mark.parametrize('case', BAD_SCENARIOS)
def test_bad_scenario_file_is_refused_with_one_line(tmp_path: pathlib.Path, case: str) -> None:
    text, fragment = BAD_SCENARIOS[case]
    path = _write(tmp_path, f'{case}.yaml', text)
    with pytest.raises(ConfigError) as err:
        _load(path)
    message = str(err.value)
    assert '\n' not in message
    assert message.startswith(f'{path}: '), message
    assert fragment in message, message


def test_scenario_file_that_is_not_yaml_is_refused_with_one_line(tmp_path: pathlib.Path) -> None:
    path = _write(tmp_path, 'broken.yaml', 'parameters: [\n')
    with pytest.raises(ConfigError) as err:
        _load(path)
    assert str(err.value).startswith(f'{path} line 2, column 1: not valid YAML')
    assert '\n' not in str(err.value)


def test_missing_scenario_is_named() -> None:
    path = CONFIG_DIR / 'scenarios' / 'no_such_scenario.yaml'
    with pytest.raises(
        ConfigError, match=f'^cannot read scenario file {path}: No such file or directory$'
    ):
        read_scenario(path)


def test_unknown_preset_name_is_refused_with_the_known_ones() -> None:
    with pytest.raises(
        ConfigError,
        match=r"^unknown sensors preset 'rtk'; known: ideal, "
        r'rtk_ins, low_cost$',
    ):
        expand('sensors', 'rtk')
    with pytest.raises(ConfigError, match=r"^unknown preset kind 'tires'"):
        expand('tires', 'ideal')


def test_command_line_override_on_a_scenario_is_named() -> None:
    with pytest.raises(ConfigError) as err:
        _load(CONFIG_DIR / 'scenarios' / 'paper_rtk.yaml', {'actuators.rtv.lag_s': -1.0})
    assert str(err.value) == (
        'command line (--set): actuators.rtv.lag_s = -1.0 is outside the allowed range [0, 5] s'
    )


def test_speed_profile_of_a_scenario_is_found_next_to_it_and_checked(
    tmp_path: pathlib.Path,
) -> None:
    """A relative profile path is the scenario file's folder's; a malformed profile stops the
    run before it starts, naming the profile file and line."""
    (tmp_path / 'profiles').mkdir()
    good = _write(tmp_path, 'profiles/speed.csv', 't_s,v_x_kmh\n0,5\n2,12\n')
    path = _write(
        tmp_path,
        'accelerate.yaml',
        'parameters:\n  scenario.speed_profile: csv\n'
        '  scenario.speed_csv_path: profiles/speed.csv\n',
    )
    cfg = _load(path, {'scenario.duration_s': 0.5})
    assert cfg.scenario.speed_csv_path == str(good.resolve())
    assert simulate(cfg).success
    bad = _write(tmp_path, 'profiles/speed.csv', 't_s,v_x_kmh\n0,5\n2,twelve\n')
    with pytest.raises(ConfigError) as err:
        simulate(_load(path, {'scenario.duration_s': 0.5}))
    assert str(err.value).startswith(f'{bad.resolve()}:3: not a number')
    assert '\n' not in str(err.value)
