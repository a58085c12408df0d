"""The vectorised Monte Carlo closed loop against the single-run simulator (doc/model.md §8)."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.montecarlo import (
    FACTOR_NAMES,
    METRIC_UNITS,
    check_factors,
    draw_factors,
    sample_config,
    simulate_batch,
)
from tractor_hosm_ros.core.params import PlantFactors, load_config, with_overrides
from tractor_hosm_ros.core.plant import PlantModel
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.scenarios import load_scenario_config, read_scenario
from tractor_hosm_ros.core.simulate import COLUMNS, simulate

# Shortened paper scenario: the first steering step (1 s) and its settling.
SHORT = {'scenario.duration_s': 3.0}

# Every controller mode, then the settings that change the code path: force form, the
# zero-order steer hold, several RK4 substeps per tick, longer periods.
CASES = {
    'none': {'controller.mode': 'none'},
    'pi': {'controller.mode': 'pi'},
    'hosm': {'controller.mode': 'hosm'},
    'sampled': {'controller.mode': 'sampled', 'controller.period_s': 0.01},
    'hosm-force': {'controller.mode': 'hosm', 'plant.form': 'force'},
    'hosm-2ms-held-substeps': {
        'controller.mode': 'hosm',
        'controller.period_s': 0.002,
        'plant.steer_hold': 'zero_order',
        'plant.max_step_s': 0.0007,
    },
    'sampled-force-20ms-held': {
        'controller.mode': 'sampled',
        'plant.form': 'force',
        'controller.period_s': 0.02,
        'plant.steer_hold': 'zero_order',
    },
    'predictive': {'controller.mode': 'predictive', 'controller.period_s': 0.01},
}

# numpy's arctan/tan/arcsin may differ from math's in the last bit, so "equal" means equal to
# 1e-9 of the column's peak, with an absolute floor of 1e-12 SI units for columns that are
# round-off noise around zero (e.g. δ_c in open loop).
RTOL, ATOL = 1e-9, 1e-12


@pytest.fixture(scope='module')
def paper():
    return load_config(config_path('double_step.yaml'))


def _assert_columns_close(batch_col, single_col, name, j, atol=ATOL):
    scale = float(np.max(np.abs(single_col))) if single_col.size else 0.0
    diff = np.abs(batch_col - single_col)
    assert np.all(diff <= RTOL * scale + atol), (
        f'sample {j}, column {name}: max difference {diff.max():.3e} '
        f'(peak {scale:.3e}) at tick {int(np.argmax(diff))}'
    )


@pytest.mark.slow
@pytest.mark.parametrize('case', CASES)
def test_batch_equals_single_runs_sample_by_sample(paper, case):
    cfg = with_overrides(paper, {**SHORT, **CASES[case]})
    factors = draw_factors(3, 0.10, seed=7)
    batch = simulate_batch(cfg, factors, record=True)
    assert batch.columns is not None and not batch.diverged.any()
    for j in range(factors.shape[0]):
        single = simulate(sample_config(cfg, factors[j]))
        assert single.success
        assert batch.columns['t_s'].shape == (single['t_s'].size, 3)
        for name in COLUMNS:
            _assert_columns_close(batch.columns[name][:, j], single[name], name, j)
        assert batch.saturated_ticks[j] == single.saturated_ticks
        for name, value in batch.metrics.items():
            expected = single.metrics.get(name)
            if name == 'saturated_tick_share':
                expected = single.saturated_ticks / single['t_s'].size
            if expected is None:
                assert np.isnan(value[j]), name
            else:
                assert value[j] == pytest.approx(expected, rel=RTOL, abs=ATOL), name


def test_explicit_estimator_agrees_to_its_own_chatter(paper):
    """The explicit update is chaotic at round-off level: near the sliding set the map
    ``χ₁ ↦ χ₁ − h λ₁ √|χ₁ − e| sign(χ₁ − e)`` has slope ``h λ₁ / (2√|χ₁ − e|) ≫ 1``, so a
    last-bit difference in a tire force grows until a sign decides differently and χ₂ steps
    by ``2 λ₂ h``. The single run would do the same under any reordering of its own
    arithmetic. Batch and single runs therefore agree only at the level of that chatter: χ₂
    within a few quanta ``λ₂ h``, the tracking metrics to a few per cent."""
    cfg = with_overrides(
        paper,
        {
            **SHORT,
            'controller.mode': 'hosm',
            'plant.form': 'force',
            'estimator.discretisation': 'explicit',
        },
    )
    factors = draw_factors(4, 0.10, seed=11)
    batch = simulate_batch(cfg, factors, record=True)
    h = cfg.controller.period_s
    for j in range(factors.shape[0]):
        single = simulate(sample_config(cfg, factors[j]))
        for ch, lam2 in (('y', cfg.estimator.lambda2_y), ('z', cfg.estimator.lambda2_z)):
            diff = np.abs(batch.columns[f'chi2_{ch}'][:, j] - single[f'chi2_{ch}'])
            assert diff.max() <= 4.0 * lam2 * h * (1 + 1e-9), (j, ch, diff.max() / (lam2 * h))
        for name in ('rms_e_y_mps', 'rms_e_z_rps', 'max_abs_e_y_mps', 'max_abs_e_z_rps'):
            assert batch.metrics[name][j] == pytest.approx(single.metrics[name], rel=0.05)


def test_batch_true_plant_matches_the_scalar_model():
    """Stacked mass-matrix inverses and the tire rows give the scalar model's accelerations."""
    from tractor_hosm_ros.core.params import VehicleParams

    factors = draw_factors(5, 0.10, seed=3)
    batch = PlantModel(VehicleParams(), 1.9444, factors)
    rng = np.random.default_rng(0)
    x = rng.normal(scale=[[0.05], [0.1], [0.1], [0.05]], size=(4, 5))
    got = np.array(batch.accelerations(x[0], x[1], x[2], x[3], 0.02, 150.0, -800.0))
    for j in range(5):
        scalar = PlantModel(VehicleParams().scaled(PlantFactors(*factors[j])), 1.9444)
        want = scalar.accelerations(*(float(v) for v in x[:, j]), 0.02, 150.0, -800.0)
        np.testing.assert_allclose(got[:, j], want, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_samples_do_not_interact(paper):
    cfg = with_overrides(
        paper, {**SHORT, 'controller.mode': 'sampled', 'controller.period_s': 0.01}
    )
    factors = draw_factors(4, 0.10, seed=5)
    together = simulate_batch(cfg, factors, record=True)
    alone = simulate_batch(cfg, factors[2:3], record=True)
    for name in COLUMNS:
        _assert_columns_close(together.columns[name][:, 2], alone.columns[name][:, 0], name, 2)


def test_recording_some_columns_every_mth_tick_is_the_full_recording_subsampled(paper):
    cfg = with_overrides(paper, {**SHORT, 'controller.mode': 'hosm'})
    factors = draw_factors(3, 0.10, seed=2)
    full = simulate_batch(cfg, factors, record=True)
    kept = ('x_m', 'hitch_angle_rad')
    part = simulate_batch(cfg, factors, record=kept, record_every=7)
    assert set(part.columns) == set(kept)
    for name in kept:
        np.testing.assert_array_equal(part.columns[name], full.columns[name][::7])
    with pytest.raises(ConfigError, match="^no column 'x' to record; known: t_s, "):
        simulate_batch(cfg, factors, record=('x',))


def test_seed_makes_the_study_reproducible(paper):
    a, b = draw_factors(50, 0.10, seed=42), draw_factors(50, 0.10, seed=42)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, draw_factors(50, 0.10, seed=43))
    assert a.shape == (50, len(FACTOR_NAMES))
    assert a.min() >= 0.90 and a.max() <= 1.10
    assert a.min() < 0.91 and a.max() > 1.09  # the whole interval is used
    cfg = with_overrides(paper, {'scenario.duration_s': 0.5, 'controller.mode': 'hosm'})
    r1, r2 = simulate_batch(cfg, a[:8]), simulate_batch(cfg, b[:8])
    for name in r1.metrics:
        np.testing.assert_array_equal(r1.metrics[name], r2.metrics[name])


def test_spread_zero_is_the_nominal_plant(paper):
    f = draw_factors(2, 0.0, seed=1)
    np.testing.assert_array_equal(f, np.ones((2, 7)))
    cfg = with_overrides(paper, {'scenario.duration_s': 1.5, 'controller.mode': 'pi'})
    batch = simulate_batch(cfg, f)
    single = simulate(with_overrides(cfg, {'plant.model': 'nominal'}))
    assert batch.metrics['rms_e_z_rps'][1] == pytest.approx(single.metrics['rms_e_z_rps'], rel=1e-9)


def test_diverged_samples_are_counted_and_the_rest_run_on(paper):
    # Absurd integral gains with the yaw-moment limits lifted: some of the perturbed plants
    # spin up or jackknife, the others stay bounded.
    cfg = with_overrides(
        paper,
        {
            'controller.mode': 'pi',
            'scenario.duration_s': 4.0,
            'controller.k_i_y': 1e6,
            'controller.k_i_z': 1e6,
            'controller.limits.yaw_moment_max_nm': 1e6,
            'controller.limits.yaw_moment_rate_max_nm_s': 1e9,
        },
    )
    factors = draw_factors(6, 0.10, seed=3)
    batch = simulate_batch(cfg, factors, record=True)
    assert 0 < batch.diverged.sum() < factors.shape[0]
    summary = batch.summary()
    assert summary['diverged'] == batch.diverged.sum()
    assert summary['diverged_share'] == pytest.approx(batch.diverged.mean())
    for j in range(factors.shape[0]):
        single = simulate(sample_config(cfg, factors[j]))
        assert single.success == (not batch.diverged[j])
        assert batch.messages[j] == single.message
        rows = single['t_s'].size
        for name in ('v_y_mps', 'yaw_rate_rps', 'hitch_angle_rad', 'yaw_moment_nm'):
            _assert_columns_close(batch.columns[name][:rows, j], single[name], name, j)
        if batch.diverged[j]:
            assert batch.divergence_t_s[j] == pytest.approx(rows * cfg.controller.period_s)
            assert np.all(np.isnan(batch.columns['v_y_mps'][rows:, j]))
            assert all(np.isnan(v[j]) for v in batch.metrics.values())
        else:
            assert np.isnan(batch.divergence_t_s[j]) and batch.messages[j] == 'completed'
            assert np.isfinite(batch.metrics['rms_e_z_rps'][j])
    # The distribution is over the completed samples only.
    ok = ~batch.diverged
    stats = summary['metrics']['rms_e_z_rps']
    assert stats['median'] == pytest.approx(np.median(batch.metrics['rms_e_z_rps'][ok]))
    assert stats['worst'] == pytest.approx(np.max(batch.metrics['rms_e_z_rps'][ok]))
    assert stats['p95'] == pytest.approx(np.percentile(batch.metrics['rms_e_z_rps'][ok], 95))


def test_every_sample_diverging_leaves_empty_statistics(paper, monkeypatch):
    import tractor_hosm_ros.core.simulate as sim

    monkeypatch.setattr(sim, 'MAX_ABS_YAW_RATE_RPS', 1e-6)  # crossed right after the step
    cfg = with_overrides(paper, {'scenario.duration_s': 1.5, 'controller.mode': 'none'})
    batch = simulate_batch(cfg, draw_factors(3, 0.1, seed=0))
    assert batch.diverged.all()
    assert all('yaw rate beyond' in m for m in batch.messages)
    summary = batch.summary()
    assert summary['diverged_share'] == 1.0
    assert all(v is None for v in summary['metrics'].values())


@pytest.mark.parametrize(
    'n, spread, match',
    [
        (0, 0.1, 'number of samples must be an integer >= 1, got 0'),
        (2.5, 0.1, 'number of samples'),
        (True, 0.1, 'number of samples'),
        (10, 1.0, r'spread must be a number in \[0, 1\)'),
        (10, -0.1, 'spread'),
        (10, float('nan'), 'spread'),
    ],
)
def test_bad_draw_arguments_are_refused_clearly(n, spread, match):
    with pytest.raises(ConfigError, match=match):
        draw_factors(n, spread, seed=0)


def test_bad_factors_are_refused_clearly(paper):
    with pytest.raises(ConfigError, match=r'shape \(N >= 1, 7\).*got shape \(3, 6\)'):
        check_factors(np.ones((3, 6)))
    bad = np.ones((4, 7))
    bad[2, 5] = -0.5
    with pytest.raises(ConfigError, match=r'factor d_r_t of sample 2 = -0.5 is outside'):
        simulate_batch(paper, bad)
    bad[2, 5] = np.inf
    with pytest.raises(ConfigError, match=r'factor d_r_t of sample 0 = inf is outside'):
        sample_config(paper, bad[2])


# --- real-tractor conditions --------------------------------------------------------------

SCENARIO_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'scenarios'
# Noise on every channel with a seed per sample, lagging and delayed actuators, a wet side
# slope, a slow bus with latency, a friction drop. Short runs: the first steering step moved
# to 0.2 s, and the friction drop of mu_drop to 0.6 s, inside the run.
CONDITION_SCENARIOS = {
    'paper_rtk': {},
    'side_slope_wet': {},
    'latency_stress': {},
    'mu_drop': {'terrain.patch_start': 0.6},
}
CONDITIONS_SHORT = {'scenario.duration_s': 1.2, 'maneuver.t_start_s': 0.2}
MODES = {
    'none': {'controller.mode': 'none'},
    'pi': {'controller.mode': 'pi'},
    'hosm': {'controller.mode': 'hosm'},
    'sampled': {'controller.mode': 'sampled', 'controller.period_s': 0.01},
    'predictive': {'controller.mode': 'predictive', 'controller.period_s': 0.01},
}
NOISE_SEEDS = np.array([3, 1234, 2**31 - 1])
# The AFS force Δ_f is a difference of two front-tire forces of size up to D (55 kN): numpy's
# and math's arctan/sin differ in its last bits (≈ 1e-11 N in open loop, where it is zero), so
# force and moment columns get the floor RTOL × D instead of ATOL.
FORCE_ATOL = RTOL * 55275.38
FORCE_UNITS = ('_n', '_nm')


@pytest.mark.slow
@pytest.mark.parametrize('mode', MODES)
@pytest.mark.parametrize('scenario', CONDITION_SCENARIOS)
def test_batch_with_conditions_equals_single_runs_sample_by_sample(scenario, mode):
    cfg = load_scenario_config(
        read_scenario(SCENARIO_DIR / f'{scenario}.yaml'),
        SCENARIO_DIR.parent / 'double_step.yaml',
        {**CONDITIONS_SHORT, **CONDITION_SCENARIOS[scenario], **MODES[mode]},
    )
    factors = draw_factors(3, 0.10, seed=7)
    batch = simulate_batch(cfg, factors, seeds=NOISE_SEEDS, record=True)
    assert batch.columns is not None and not batch.diverged.any()
    np.testing.assert_array_equal(batch.seeds, NOISE_SEEDS)
    cols = batch.columns
    # The conditions are in force: measurements are noisy and differ between the samples'
    # seeds, the actuators lag the commands, and the ground is what the scenario says.
    noise = cols['v_y_meas_mps'] - cols['v_y_mps']
    assert np.all(np.std(noise, axis=0) > 1e-3)
    assert np.all(np.abs(np.diff(noise, axis=1)).max(axis=0) > 1e-3)
    if mode != 'none':
        assert np.abs(cols['delta_c_applied_rad'] - cols['delta_c_rad']).max() > 1e-6
    if scenario == 'side_slope_wet':
        np.testing.assert_allclose(cols['slope_rad'], np.radians(10.0), rtol=1e-15)
        np.testing.assert_allclose(cols['mu_factor'], 1.0 / 3.0, rtol=1e-15)
    if scenario == 'mu_drop':
        t = cols['t_s'][:, 0]
        np.testing.assert_array_equal(
            cols['mu_factor'][:, 0], np.where(t < 0.6 - 1e-9, 1.0, 1.0 / 3.0)
        )
    for j in range(factors.shape[0]):
        single = simulate(sample_config(cfg, factors[j], int(NOISE_SEEDS[j])))
        assert single.success, single.message
        assert cols['t_s'].shape == (single['t_s'].size, 3)
        for name in COLUMNS:
            atol = FORCE_ATOL if name.endswith(FORCE_UNITS) else ATOL
            _assert_columns_close(cols[name][:, j], single[name], name, j, atol)
        assert batch.saturated_ticks[j] == single.saturated_ticks
        for name, value in batch.metrics.items():
            expected = single.metrics.get(name)
            if name == 'saturated_tick_share':
                expected = single.saturated_ticks / single['t_s'].size
            if expected is None:
                assert np.isnan(value[j]), name
            else:
                atol = FORCE_ATOL if METRIC_UNITS[name] in ('N', 'N m') else ATOL
                assert value[j] == pytest.approx(expected, rel=RTOL, abs=atol), name
