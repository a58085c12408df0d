"""Parameter records, the YAML loader and the mass-matrix identity of doc/model.md §4."""

from __future__ import annotations

import pathlib
import random
import re
from fractions import Fraction
from typing import Any

import attrs
import numpy as np
import pytest

from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import (
    NOMINAL_FACTORS,
    PERTURBED_FACTORS,
    Config,
    ControllerParams,
    ManeuverParams,
    PlantFactors,
    ScenarioParams,
    TireParams,
    VehicleParams,
    flatten,
    from_mapping,
    load_config,
    parameter_specs,
    to_mapping,
    unflatten,
    with_overrides,
)
from tractor_hosm_ros.core.plant import mass_determinant, mass_matrix
from tractor_hosm_ros.core.presets import expand

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config'
SHIPPED_YAML = sorted(CONFIG_DIR.glob('*.yaml'))


# --- doc/model.md §4: mass matrix and the paper's determinant D ---------------------------------


def _model_mass_matrix(v: VehicleParams) -> list[list[float]]:
    """``M`` written out from doc/model.md §4 (independent of ``plant.mass_matrix``)."""
    mt, mi, jt, ji, lp, lfi = (v.m_t_kg, v.m_i_kg, v.j_t_kgm2, v.j_i_kgm2, v.l_p_m, v.l_f_i_m)
    return [
        [mt + mi, -lp * mi, -lfi * mi],
        [-lp * mi, jt + lp * lp * mi, lp * lfi * mi],
        [-lfi * mi, lp * lfi * mi, ji + lfi * lfi * mi],
    ]


def _exact_det(m: Any) -> Fraction:
    """Determinant by cofactor expansion in exact rational arithmetic."""
    a = [[Fraction(float(x)) for x in row] for row in m]
    return (
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    )


def _random_factors(seed: int, lo: float, hi: float) -> PlantFactors:
    rng = random.Random(seed)
    return PlantFactors(**{f.name: rng.uniform(lo, hi) for f in attrs.fields(PlantFactors)})


def _random_geometry(seed: int) -> VehicleParams:
    rng = random.Random(seed)
    base = VehicleParams().scaled(_random_factors(seed, 0.5, 2.0))
    return attrs.evolve(
        base,
        l_p_m=rng.uniform(0.5, 4.0),
        l_f_i_m=rng.uniform(0.5, 8.0),
        l_r_i_m=rng.uniform(0.0, 2.0),
    )


VEHICLES = [
    ('nominal', VehicleParams().scaled(NOMINAL_FACTORS)),
    ('perturbed', VehicleParams().scaled(PERTURBED_FACTORS)),
    *[
        (f'monte_carlo_{s}', VehicleParams().scaled(_random_factors(s, 0.90, 1.10)))
        for s in range(4)
    ],
    *[(f'random_geometry_{s}', _random_geometry(100 + s)) for s in range(3)],
]
VEHICLE_CASES = pytest.mark.parametrize(
    'vehicle', [v for _, v in VEHICLES], ids=[n for n, _ in VEHICLES]
)


@VEHICLE_CASES
def test_mass_matrix_is_the_model_matrix(vehicle: VehicleParams) -> None:
    np.testing.assert_allclose(
        mass_matrix(vehicle), _model_mass_matrix(vehicle), rtol=1e-15, atol=0.0
    )


@VEHICLE_CASES
def test_det_mass_matrix_equals_paper_closed_form(vehicle: VehicleParams) -> None:
    d_paper = mass_determinant(vehicle)
    d_exact = _exact_det(mass_matrix(vehicle))
    assert abs(Fraction(d_paper) - d_exact) <= Fraction(1, 10**12) * abs(d_exact)
    assert float(np.linalg.det(mass_matrix(vehicle))) == pytest.approx(d_paper, rel=1e-12)


def test_paper_determinant_golden_value() -> None:
    # D = J_i m_t (J_t + l_p^2 m_i) + J_t m_i (J_i + l_f,i^2 m_t) with the paper's numbers.
    d = 6018.9 * 8639.7 * (3392.4 + 2.1**2 * 1956.8) + 3392.4 * 1956.8 * (6018.9 + 3.62**2 * 8639.7)
    assert mass_determinant(VehicleParams()) == pytest.approx(d, rel=1e-15)
    assert d == pytest.approx(1.41668e12, rel=1e-5)


@VEHICLE_CASES
def test_mass_matrix_symmetric_positive_definite(vehicle: VehicleParams) -> None:
    m = mass_matrix(vehicle)
    assert m.shape == (3, 3)
    np.testing.assert_array_equal(m, m.T)
    assert np.all(np.linalg.eigvalsh(m) > 0.0)
    np.linalg.cholesky(m)  # raises LinAlgError if not positive definite


# --- validation: bad values give errors naming field, value and range --------------------


def _write_config(tmp_path: pathlib.Path, body: str, name: str = 'cfg.yaml') -> pathlib.Path:
    path = tmp_path / name
    path.write_text(body, encoding='utf-8')
    return path


def _shared(section: str, leaf: str) -> str:
    """A parameter file setting one leaf ``section: {leaf}``."""
    return f'/**:\n  ros__parameters:\n    {section}:\n      {leaf}\n'


RANGE_CASES = [
    # (section, yaml leaf, field, value text, range text)
    ('vehicle', 'm_t_kg: -1.0', 'm_t_kg', '-1.0', '(0, inf]'),
    ('vehicle', 'm_i_kg: -1956.8', 'm_i_kg', '-1956.8', '(0, inf]'),
    ('vehicle', 'j_t_kgm2: 0.0', 'j_t_kgm2', '0.0', '(0, inf]'),
    ('vehicle', 'j_i_kgm2: 0', 'j_i_kgm2', '0.0', '(0, inf]'),
    ('scenario', 'v_x_kmh: 0.0', 'v_x_kmh', '0.0', '[0.5, 100]'),
    ('scenario', 'v_x_kmh: -7.0', 'v_x_kmh', '-7.0', '[0.5, 100]'),
    ('controller', 'k_p_y: .nan', 'k_p_y', 'nan', '(0, inf]'),
    ('controller', 'k_i_z: .inf', 'k_i_z', 'inf', '(0, inf]'),
    ('controller', 'period_s: 0.0', 'period_s', '0.0', '(0, 0.1]'),
    ('controller', 'period_s: -0.001', 'period_s', '-0.001', '(0, 0.1]'),
]


@pytest.mark.parametrize(
    'section, leaf, name, value, allowed', RANGE_CASES, ids=[c[1] for c in RANGE_CASES]
)
def test_out_of_range_value_is_refused(
    tmp_path: pathlib.Path, section: str, leaf: str, name: str, value: str, allowed: str
) -> None:
    path = _write_config(tmp_path, _shared(section, leaf))
    with pytest.raises(ConfigError, match=rf'\b{name} = {re.escape(value)} is outside') as info:
        load_config(path)
    msg = str(info.value)
    assert f'allowed range {allowed}' in msg
    assert str(path) in msg


def test_range_error_from_direct_construction() -> None:
    with pytest.raises(
        ConfigError,
        match=r'VehicleParams\.m_t_kg = -5\.0 is outside the allowed range '
        r'\(0, inf\] kg',
    ):
        VehicleParams(m_t_kg=-5.0)
    with pytest.raises(ConfigError, match=r'TireParams\.c = 2\.5 .*\(1, 1\.999\]'):
        TireParams(c=2.5)
    with pytest.raises(ConfigError, match=r'ScenarioParams\.v_x_kmh = 0\.0 .*\[0\.5, 100\] km/h'):
        ScenarioParams(v_x_kmh=0.0)


@pytest.mark.parametrize(
    'mapping, dotted',
    [
        ({'vehicle': {'m_t_kg': -1.0}}, 'vehicle.m_t_kg'),
        ({'vehicle': {'front_tire': {'c': 2.5}}}, 'vehicle.front_tire.c'),
        (
            {'controller': {'limits': {'afs_angle_max_deg': 0.0}}},
            'controller.limits.afs_angle_max_deg',
        ),
    ],
)
def test_range_error_names_dotted_parameter(mapping: dict[str, Any], dotted: str) -> None:
    # from_mapping's documented contract: "the message names the dotted parameter path",
    # i.e. the ROS parameter name a user has to fix.
    with pytest.raises(ConfigError, match=re.escape(dotted)):
        from_mapping(Config, mapping)


def test_unknown_key_is_refused_by_name(tmp_path: pathlib.Path) -> None:
    path = _write_config(tmp_path, _shared('vehicle', 'm_t_kgg: 8639.7'))
    with pytest.raises(ConfigError, match=r'unknown parameter\(s\) vehicle\.m_t_kgg;') as info:
        load_config(path)
    assert 'vehicle.m_t_kg,' in str(info.value)  # the known names are listed
    with pytest.raises(ConfigError, match=r'unknown parameter\(s\) scenaro'):
        from_mapping(Config, {'scenaro': {}})
    with pytest.raises(ConfigError, match=r'vehicle\.front_tire\.bb'):
        from_mapping(Config, {'vehicle': {'front_tire': {'bb': 16.0}}})


def test_string_for_number_is_refused(tmp_path: pathlib.Path) -> None:
    path = _write_config(tmp_path, _shared('vehicle', 'm_t_kg: "8639.7"'))
    with pytest.raises(
        ConfigError, match=r"m_t_kg = '8639\.7' is not a number \(allowed range \(0, inf\]"
    ):
        load_config(path)
    with pytest.raises(ConfigError, match=r'k_p_y = True is not a number'):
        from_mapping(Config, {'controller': {'k_p_y': True}})


def test_front_grip_backstop_may_not_exceed_the_planned_reserve() -> None:
    with pytest.raises(
        ConfigError,
        match=r'front_grip_backstop \(0\.2\) must not exceed '
        r'front_grip_reserve \(0\.1\)',
    ):
        from_mapping(
            Config, {'predictive': {'front_grip_backstop': 0.2, 'front_grip_reserve': 0.1}}
        )
    ok = from_mapping(
        Config, {'predictive': {'front_grip_backstop': 0.1, 'front_grip_reserve': 0.1}}
    )
    assert ok.predictive.front_grip_backstop == ok.predictive.front_grip_reserve == 0.1


def test_number_for_string_is_refused() -> None:
    with pytest.raises(ConfigError, match=r'controller\.mode = 3 must be a string'):
        from_mapping(Config, {'controller': {'mode': 3}})
    with pytest.raises(ConfigError, match=r'vehicle must be a mapping'):
        from_mapping(Config, {'vehicle': 3})


def test_integer_is_accepted_as_float(tmp_path: pathlib.Path) -> None:
    cfg = load_config(_write_config(tmp_path, _shared('vehicle', 'm_t_kg: 8000')))
    assert cfg.vehicle.m_t_kg == 8000.0
    assert isinstance(cfg.vehicle.m_t_kg, float)


def test_bad_choice_is_refused(tmp_path: pathlib.Path) -> None:
    path = _write_config(tmp_path, _shared('controller', 'mode: pid'))
    with pytest.raises(ConfigError, match=r"mode = 'pid' is not one of none, pi, hosm, sampled"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"discretisation = 'trapezoidal' is not one of"):
        from_mapping(Config, {'estimator': {'discretisation': 'trapezoidal'}})


@pytest.mark.parametrize(
    'times, shown',
    [
        ({'t_reverse_s': 30.0}, '1, 30, 25'),
        ({'t_start_s': 13.0}, '13, 12.5, 25'),
        ({'t_end_s': 10.0}, '1, 12.5, 10'),
    ],
)
def test_double_step_times_out_of_order(
    tmp_path: pathlib.Path, times: dict[str, float], shown: str
) -> None:
    ((key, value),) = times.items()
    path = _write_config(tmp_path, _shared('maneuver', f'{key}: {value}'))
    with pytest.raises(
        ConfigError, match=r't_start_s <= t_reverse_s <= t_end_s, got ' + re.escape(shown)
    ):
        load_config(path)


def test_out_of_order_times_are_fine_for_other_maneuvers() -> None:
    # The ordering check is specific to the double step.
    assert ManeuverParams(kind='step', t_start_s=13.0).t_start_s == 13.0


def test_csv_maneuver_needs_a_path() -> None:
    with pytest.raises(ConfigError, match=r'csv_path'):
        ManeuverParams(kind='csv')


def test_missing_file(tmp_path: pathlib.Path) -> None:
    path = tmp_path / 'nowhere.yaml'
    with pytest.raises(
        ConfigError, match=rf'cannot read configuration file {re.escape(str(path))}'
    ):
        load_config(path)


def test_invalid_yaml(tmp_path: pathlib.Path) -> None:
    path = _write_config(tmp_path, '/**:\n  ros__parameters:\n    vehicle: [1, 2\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value).startswith(f'{path} line 4, column 1: not valid YAML')
    assert '\n' not in str(err.value)


@pytest.mark.parametrize(
    'body',
    [
        'controller_node:\n  ros__parameters:\n    mode: hosm\n',
        '/**:\n  parameters:\n    vehicle: {}\n',
        '/**:\n  ros__parameters: 3\n',
        '',
        '- a\n- b\n',
    ],
)
def test_missing_shared_section(tmp_path: pathlib.Path, body: str) -> None:
    path = _write_config(tmp_path, body)
    with pytest.raises(
        ConfigError, match=rf"{re.escape(str(path))} has no '/\*\*: ros__parameters:' section"
    ):
        load_config(path)


def test_with_overrides_validates() -> None:
    with pytest.raises(ConfigError, match=r'v_x_kmh = 0\.0 is outside'):
        with_overrides(Config(), {'scenario.v_x_kmh': 0.0})
    cfg = with_overrides(Config(), {'scenario.v_x_kmh': 14.4, 'vehicle.front_tire.b': 12.0})
    assert cfg.scenario.v_x_mps == pytest.approx(4.0, rel=1e-15)
    assert cfg.vehicle.front_tire.b == 12.0
    assert cfg.vehicle.front_tire.c == 1.4  # untouched siblings keep their values


def test_load_config_overrides(tmp_path: pathlib.Path) -> None:
    path = _write_config(tmp_path, _shared('controller', 'mode: pi'))
    cfg = load_config(path, {'controller.period_s': 0.01, 'vehicle.rear_tire.d_n': 1.0e4})
    assert (cfg.controller.mode, cfg.controller.period_s) == ('pi', 0.01)
    assert cfg.vehicle.rear_tire == TireParams(16.0, 1.5, 1.0e4)
    with pytest.raises(ConfigError, match=r'period_s = 0\.5 is outside'):
        load_config(path, {'controller.period_s': 0.5})


# --- shipped files and round trips ------------------------------------------------------


def test_config_directory_is_not_empty() -> None:
    assert SHIPPED_YAML, f'no YAML files in {CONFIG_DIR}'


@pytest.mark.parametrize('path', SHIPPED_YAML, ids=[p.name for p in SHIPPED_YAML])
def test_every_shipped_yaml_loads(path: pathlib.Path) -> None:
    cfg = load_config(path)
    assert isinstance(cfg, Config)
    assert from_mapping(Config, to_mapping(cfg)) == cfg


def test_double_step_yaml_holds_the_paper_values() -> None:
    # Golden values of doc/model.md §2 and §8.
    cfg = load_config(CONFIG_DIR / 'double_step.yaml')
    v = cfg.vehicle
    assert (v.m_t_kg, v.m_i_kg, v.j_t_kgm2, v.j_i_kgm2) == (8639.7, 1956.8, 3392.4, 6018.9)
    assert (v.l_f_t_m, v.l_r_t_m, v.l_p_m, v.l_f_i_m, v.l_r_i_m) == (1.7, 1.2, 2.1, 3.62, 0.1)
    assert v.front_tire == TireParams(16.0, 1.4, 55275.38)
    assert v.rear_tire == TireParams(16.0, 1.5, 36850.28)
    assert v.implement_tire == TireParams(16.0, 1.5, 18680.0)
    assert cfg.reference.front_tire == TireParams(16.0, 1.4, 60000.0)
    assert cfg.reference.rear_tire == TireParams(16.0, 1.5, 40000.0)
    c = cfg.controller
    assert (c.k_p_y, c.k_p_z, c.k_i_y, c.k_i_z) == (10.0, 10.0, 8.0, 5.0)
    assert cfg.scenario.v_x_mps == pytest.approx(1.9444, abs=1e-4)
    m = cfg.maneuver
    assert (m.kind, m.amplitude_deg, m.t_start_s, m.t_reverse_s, m.t_end_s) == (
        'double_step',
        50.0,
        1.0,
        12.5,
        25.0,
    )
    assert (m.steering_ratio, m.rate_limit_deg_s) == (16.0, 400.0)
    assert cfg.plant.model == 'perturbed'
    assert cfg.plant.true_factors == PlantFactors(
        m_t=1.08, m_i=1.10, j_t=0.92, j_i=1.07, d_f_t=0.92, d_r_t=0.90, d_r_i=0.90
    )
    tv = cfg.true_vehicle
    assert tv.m_t_kg == pytest.approx(8639.7 * 1.08, rel=1e-15)
    assert tv.front_tire.d_n == pytest.approx(55275.38 * 0.92, rel=1e-15)
    assert tv.l_p_m == 2.1  # geometry is not perturbed


def _modified_config() -> Config:
    return with_overrides(
        Config(),
        {
            'controller.mode': 'sampled',
            'controller.limits.yaw_moment_max_nm': 1234.5,
            'plant.model': 'factors',
            'plant.factors.m_t': 1.05,
            'vehicle.front_tire.b': 12.0,
            'maneuver.kind': 'sine',
            'estimator.discretisation': 'explicit',
        },
    )


@pytest.mark.parametrize('cfg', [Config(), _modified_config()], ids=['default', 'modified'])
def test_mapping_round_trip(cfg: Config) -> None:
    mapping = to_mapping(cfg)
    assert isinstance(mapping['controller']['limits'], dict)
    back = from_mapping(Config, mapping)
    assert back == cfg
    assert to_mapping(back) == mapping


def test_modified_config_differs_from_default() -> None:
    # Guards the round-trip test above against comparing two defaults.
    cfg = _modified_config()
    assert cfg != Config()
    assert cfg.controller.limits.yaw_moment_max_nm == 1234.5
    assert cfg.true_vehicle.m_t_kg == pytest.approx(8639.7 * 1.05, rel=1e-15)


@pytest.mark.parametrize('cfg', [Config(), _modified_config()], ids=['default', 'modified'])
def test_flatten_unflatten_round_trip(cfg: Config) -> None:
    nested = to_mapping(cfg)
    flat = flatten(nested)
    assert all(not isinstance(v, dict) for v in flat.values())
    assert flat['vehicle.front_tire.b'] == cfg.vehicle.front_tire.b
    assert flat['controller.limits.afs_angle_max_deg'] == cfg.controller.limits.afs_angle_max_deg
    assert unflatten(flat) == nested
    assert flatten(unflatten(flat)) == flat


def test_parameter_specs_cover_every_leaf_with_defaults() -> None:
    leaves = flatten(to_mapping(Config()))
    specs = parameter_specs()
    names = [name for name, _, _ in specs]
    assert len(names) == len(set(names)), 'duplicate parameter names'
    assert set(names) == set(leaves)
    for name, default, meta in specs:
        assert default == leaves[name], name
        assert type(default) is type(leaves[name]), name
        assert 'doc' in meta and meta['doc'], name
        if isinstance(default, float):
            assert 'lo' in meta and 'unit' in meta, name
    assert len(names) > 50  # every record contributes


def test_parameter_specs_carry_ranges() -> None:
    specs = {name: meta for name, _, meta in parameter_specs()}
    assert specs['scenario.v_x_kmh']['lo'] == 0.5
    assert specs['scenario.v_x_kmh']['hi'] == 100.0
    assert specs['controller.period_s']['lo_open'] is True
    assert specs['controller.mode']['choices'] == ('none', 'pi', 'hosm', 'sampled', 'predictive')
    assert specs['vehicle.m_t_kg']['unit'] == 'kg'
    defaults = {name: default for name, default, _ in parameter_specs()}
    # Nested records report their own factory's defaults, not the TireParams class default.
    assert defaults['vehicle.implement_tire.d_n'] == 18680.0
    assert defaults['reference.rear_tire.d_n'] == 40000.0


def test_controller_defaults_are_the_paper_gains() -> None:
    c = ControllerParams()
    assert (c.k_p_y, c.k_p_z, c.k_i_y, c.k_i_z) == (10.0, 10.0, 8.0, 5.0)


def test_by_wire_yaml_is_the_paper_file_but_for_its_by_wire_lines() -> None:
    """by_wire.yaml differs from double_step.yaml only where it says 'by-wire'."""
    paper = flatten(to_mapping(load_config(CONFIG_DIR / 'double_step.yaml')))
    by_wire = flatten(to_mapping(load_config(CONFIG_DIR / 'by_wire.yaml')))
    differ = {k for k in paper if paper[k] != by_wire[k]}
    # The tractor the observer and the law assume: the rtk_ins sensors, typical actuators.
    tractor = {**expand('sensors', 'rtk_ins'), **expand('actuators', 'typical')}
    assert differ == {
        'controller.mode',
        'controller.period_s',
        'plant.steer_hold',
        'safety.max_speed_mps',
    } | {k for k in tractor if paper[k] != tractor[k]}
    assert all(by_wire[k] == pytest.approx(v, rel=1e-9) for k, v in tractor.items())
    assert by_wire['controller.mode'] == 'predictive' and by_wire['controller.period_s'] == 0.01
    text = (CONFIG_DIR / 'by_wire.yaml').read_text()
    paper_lines = set((CONFIG_DIR / 'double_step.yaml').read_text().splitlines())
    for line in text.split('\n\n# by-wire: each node')[0].splitlines():
        if line not in paper_lines and not line.lstrip().startswith('#') and not line.endswith(':'):
            assert 'by-wire' in line, line  # every line of its own says so
    for node in ('reference_node', 'estimator_node', 'controller_node'):
        assert f'{node}:\n  ros__parameters:\n    timing: by_wire' in text
