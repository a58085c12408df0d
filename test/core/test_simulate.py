"""Closed-loop behaviour of the offline simulator on the paper scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import COLUMNS, n_ticks, read_csv, simulate, write_csv


@pytest.fixture(scope='module')
def paper():
    return load_config(config_path('double_step.yaml'))


@pytest.fixture(scope='module')
def hosm_run(paper):
    return simulate(
        with_overrides(paper, {'controller.mode': 'hosm', 'controller.period_s': 0.001})
    )


def test_hosm_estimator_tracks_true_uncertainty(hosm_run):
    """χ₂ follows δ_true: RMS of the difference after 1 s is far below the RMS of δ."""
    m = hosm_run.metrics
    assert hosm_run.success
    for ch in 'yz':
        err = m[f'rms_chi2_minus_delta_{ch}_after_1s']
        size = m[f'rms_delta_{ch}_true_after_1s']
        assert size > 1e-3  # the perturbed plant has a real uncertainty to estimate
        assert err < 0.1 * size, (ch, err, size)


def test_hosm_beats_open_loop_and_pi(paper, hosm_run):
    none = simulate(with_overrides(paper, {'controller.mode': 'none'})).metrics
    pi = simulate(with_overrides(paper, {'controller.mode': 'pi'})).metrics
    h = hosm_run.metrics
    assert h['rms_e_y_mps'] < 0.2 * none['rms_e_y_mps']
    assert h['rms_e_z_rps'] < 0.5 * none['rms_e_z_rps']
    # Without the estimator, the cancelling law on the mismatched plant is unstable: it ends
    # pinned at the yaw-moment limit with a yaw-rate error of the order of the reference.
    assert pi['rms_e_z_rps'] > 100 * h['rms_e_z_rps']
    assert pi['peak_yaw_moment_nm'] == pytest.approx(paper.controller.limits.yaw_moment_max_nm)


def test_sampled_law_tracks_at_bus_rate(paper):
    m = simulate(
        with_overrides(paper, {'controller.mode': 'sampled', 'controller.period_s': 0.01})
    ).metrics
    none = simulate(
        with_overrides(paper, {'controller.mode': 'none', 'controller.period_s': 0.01})
    ).metrics
    assert m['success'] and not m['any_limit_saturated']
    assert m['rms_e_y_mps'] < 0.3 * none['rms_e_y_mps']
    assert m['rms_e_z_rps'] < 0.5 * none['rms_e_z_rps']


def test_open_loop_nominal_plant_tracks_reference_closely(paper):
    """Sanity: with no mismatch beyond the implement and tires, open loop is near the ref."""
    res = simulate(with_overrides(paper, {'controller.mode': 'none'}))
    yaw_ref = np.max(np.abs(res['yaw_rate_ref_rps']))
    assert yaw_ref > 0.03  # ~ v_x * delta / wheelbase for 3.125 deg at 7 km/h
    assert res.metrics['max_abs_e_z_rps'] < 0.05 * yaw_ref


def test_columns_rows_and_csv_round_trip(tmp_path, paper):
    cfg = with_overrides(paper, {'scenario.duration_s': 0.5})
    res = simulate(cfg)
    assert tuple(res.columns) == COLUMNS
    assert res['t_s'].size == n_ticks(cfg) == 500
    assert np.allclose(np.diff(res['t_s']), 0.001)
    back = read_csv(write_csv(tmp_path / 'run.csv', res.columns))
    assert tuple(back) == COLUMNS
    for name in COLUMNS:
        np.testing.assert_array_equal(back[name], res[name])


def test_modes_without_estimator_have_zero_chi_columns(paper):
    for mode in ('none', 'pi', 'sampled'):
        res = simulate(with_overrides(paper, {'controller.mode': mode, 'scenario.duration_s': 2.0}))
        for col in ('chi1_y', 'chi2_y', 'chi1_z', 'chi2_z'):
            assert not np.any(res[col]), (mode, col)


def test_divergence_stops_with_a_message(paper, monkeypatch):
    # The paper's closed loop stays bounded (tire forces saturate), so tighten the model's
    # validity bound instead: the unstable PI law crosses 0.1 rad/s within the run.
    import tractor_hosm_ros.core.simulate as sim

    monkeypatch.setattr(sim, 'MAX_ABS_YAW_RATE_RPS', 0.1)
    cfg = with_overrides(
        paper,
        {
            'controller.mode': 'pi',
            'controller.limits.yaw_moment_max_nm': 1.0e6,
            'controller.limits.yaw_moment_rate_max_nm_s': 1.0e9,
        },
    )
    res = sim.simulate(cfg)
    assert not res.success
    assert 'diverged at t =' in res.message and 'yaw rate' in res.message
    assert 0 < res['t_s'].size < n_ticks(cfg)
    assert np.all(np.abs(res['yaw_rate_rps']) <= 0.1)
    assert res.metrics['success'] is False


def test_non_finite_state_is_reported():
    from tractor_hosm_ros.core.errors import DivergenceError
    from tractor_hosm_ros.core.simulate import check_state
    from tractor_hosm_ros.core.tick import ClosedLoop

    loop = ClosedLoop(load_config(config_path('double_step.yaml')))
    rec = loop.tick()
    x = (float('nan'),) + rec.x[1:]
    with pytest.raises(DivergenceError, match=r'non-finite v_y_mps'):
        check_state(rec.t_s, x)
    with pytest.raises(DivergenceError, match=r'hitch angle 114.6 deg'):
        check_state(rec.t_s, rec.x[:3] + (2.0,) + rec.x[4:])


def test_limits_are_respected(paper):
    cfg = with_overrides(paper, {'controller.mode': 'pi'})
    res = simulate(cfg)
    lim = cfg.controller.limits
    h = cfg.controller.period_s
    assert np.max(np.abs(res['delta_c_rad'])) <= math.radians(lim.afs_angle_max_deg) + 1e-15
    assert np.max(np.abs(np.diff(res['delta_c_rad']))) <= math.radians(
        lim.afs_rate_max_deg_s
    ) * h * (1 + 1e-12)
    assert np.max(np.abs(res['yaw_moment_nm'])) <= lim.yaw_moment_max_nm
    assert np.max(np.abs(np.diff(res['yaw_moment_nm']))) <= lim.yaw_moment_rate_max_nm_s * h * (
        1 + 1e-12
    )
    assert res.metrics['any_limit_saturated']
