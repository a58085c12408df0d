"""The engines of the closed loop agree: compiled kernels, the same kernels uncompiled, and
the stage classes the ROS nodes run."""

from __future__ import annotations

import numpy as np
import pytest

from tractor_hosm_ros.core.engine import choose, unsupported
from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path, scenario_names
from tractor_hosm_ros.core.scenarios import resolve
from tractor_hosm_ros.core.simulate import COLUMNS, CsvWriter, read_csv, simulate

STATES = (
    'v_y_mps',
    'yaw_rate_rps',
    'implement_yaw_rate_rps',
    'hitch_angle_rad',
    'heading_rad',
    'x_m',
    'y_m',
)


@pytest.fixture(scope='module')
def paper():
    return with_overrides(
        load_config(config_path('double_step.yaml')),
        {'controller.mode': 'hosm', 'controller.period_s': 0.001},
    )


@pytest.fixture(scope='module')
def runs(paper):
    return {e: simulate(paper, engine=e) for e in ('compiled', 'python', 'stages')}


@pytest.mark.slow
@pytest.mark.parametrize('engine', ['compiled', 'python'])
def test_kernels_equal_the_stage_classes_on_the_paper_run(runs, engine):
    """Every state of every tick to 1e-9, every column to 1e-9 relative to its scale."""
    a, b = runs[engine], runs['stages']
    assert a.success and b.success
    assert a.columns['t_s'].size == b.columns['t_s'].size == 35000
    for name in STATES:
        assert np.max(np.abs(a[name] - b[name])) < 1e-9, name
    for name in COLUMNS:
        scale = max(1.0, float(np.max(np.abs(b[name]))))
        assert np.max(np.abs(a[name] - b[name])) < 1e-9 * scale, name
    assert a.saturated_ticks == b.saturated_ticks


@pytest.mark.slow
def test_paper_figures(paper):
    m = simulate(paper, engine='compiled').metrics
    assert f'{m["rms_e_y_mps"]:.3e}' == '5.353e-06'
    assert f'{m["rms_e_z_rps"]:.3e}' == '6.984e-06'


@pytest.mark.slow
def test_compiled_and_uncompiled_kernels_agree_to_round_off(runs):
    a, b = runs['compiled'], runs['python']
    for name in COLUMNS:
        scale = max(1.0, float(np.max(np.abs(b[name]))))
        assert np.max(np.abs(a[name] - b[name])) < 1e-12 * scale, name


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['none', 'pi', 'hosm', 'sampled'])
@pytest.mark.parametrize(
    'overrides',
    [
        {'plant.form': 'force'},
        {'plant.steer_hold': 'zero_order', 'controller.period_s': 0.01},
        {'terrain.slope_deg': 8.0, 'terrain.friction_factor': 0.7},
        {
            'scenario.speed_profile': 'ramp',
            'scenario.v_x_end_kmh': 12.0,
            'scenario.ramp_start_s': 2.0,
            'scenario.ramp_end_s': 8.0,
        },
    ],
    ids=['force', 'zoh-10ms', 'slope-wet', 'speed-ramp'],
)
def test_kernels_equal_the_stage_classes_off_the_paper_world(paper, mode, overrides):
    cfg = with_overrides(paper, {'controller.mode': mode, 'scenario.duration_s': 10.0, **overrides})
    assert unsupported(cfg) is None
    a, b = simulate(cfg, engine='compiled'), simulate(cfg, engine='stages')
    assert (a.success, a.message) == (b.success, b.message)
    for name in COLUMNS:
        scale = max(1.0, float(np.max(np.abs(b[name])))) if b[name].size else 1.0
        assert np.allclose(a[name], b[name], rtol=0.0, atol=1e-9 * scale), name


@pytest.mark.slow
def test_running_sums_equal_the_metrics_of_the_columns(paper):
    kept = simulate(paper, engine='compiled').metrics
    bare = simulate(paper, engine='compiled', keep_columns=False)
    assert bare.columns['t_s'].size == 0
    for key, value in kept.items():
        if isinstance(value, float) and key not in ('wall_time_s', 'real_time_factor'):
            assert bare.metrics[key] == pytest.approx(value, rel=1e-12, abs=1e-300), key


@pytest.mark.slow
def test_csv_in_blocks_round_trips_exactly(tmp_path, paper):
    path = tmp_path / 'run.csv'
    with CsvWriter(path) as w:
        simulate(
            with_overrides(paper, {'scenario.duration_s': 20.0}),
            engine='compiled',
            keep_columns=False,
            on_rows=w.write,
        )
    back = read_csv(path)
    assert list(back) == list(COLUMNS)
    full = simulate(paper, engine='compiled')
    n = back['t_s'].size
    assert n == 20000
    for name in COLUMNS:
        assert np.array_equal(back[name], full[name][:n]), name


@pytest.mark.slow
def test_divergence_is_reported_by_the_kernels(paper):
    cfg = with_overrides(
        paper,
        {
            'controller.mode': 'pi',
            'controller.limits.yaw_moment_max_nm': 1.0e6,
            'controller.limits.yaw_moment_rate_max_nm_s': 1.0e9,
        },
    )
    a, b = simulate(cfg, engine='compiled'), simulate(cfg, engine='stages')
    assert a.success == b.success
    assert a.message == b.message
    assert a.columns['t_s'].size == b.columns['t_s'].size


def test_engine_choice(paper):
    assert choose(paper, 'auto') == 'compiled'
    pred = with_overrides(paper, {'controller.mode': 'predictive'})
    assert choose(pred, 'auto') == 'stages'
    with pytest.raises(ConfigError, match='predictive'):
        choose(pred, 'compiled')
    with pytest.raises(ConfigError, match='unknown engine'):
        choose(paper, 'fast')


@pytest.mark.slow
@pytest.mark.parametrize('scenario', scenario_names())
def test_kernels_equal_the_stage_classes_on_every_shipped_scenario(scenario):
    """Sensor and actuator models, speed profiles and ground included: the same random
    streams, every column to 1e-9 of its scale, the RMS figures to 4 significant digits."""
    cfg = with_overrides(
        resolve('double_step.yaml', scenario, {}).cfg, {'scenario.duration_s': 8.0}
    )
    a, b = simulate(cfg, engine='compiled'), simulate(cfg, engine='stages')
    assert (a.success, a.message) == (b.success, b.message)
    assert a.columns['t_s'].size == b.columns['t_s'].size
    for name in COLUMNS:
        scale = max(1.0, float(np.max(np.abs(b[name])))) if b[name].size else 1.0
        assert np.allclose(a[name], b[name], rtol=0.0, atol=1e-9 * scale), name
    for key in ('rms_e_y_mps', 'rms_e_z_rps'):
        assert f'{a.metrics[key]:.4g}' == f'{b.metrics[key]:.4g}', key
