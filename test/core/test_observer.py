"""The lateral-velocity observer (doc/model.md §11) against closed forms and known
trajectories: the matrix exponential, convergence to a known lumped uncertainty, the lateral
velocity of a noisy GNSS made better, outliers, and the health test of the noise model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from tractor_hosm_ros.core.observer import (
    OUTLIER_RUN,
    LateralObserver,
    expm_batch,
    exponential_euler,
)
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.presets import expand
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import simulate

H = 0.01


@pytest.fixture(scope='module')
def paper():
    return load_config(config_path('double_step.yaml'))


def test_expm_batch_equals_scipy_including_stiff_matrices():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 8, 8)) * np.array([0.01, 0.5, 1.0, 3.0, 8.0, 20.0])[:, None, None]
    got = expm_batch(a)
    for j in range(a.shape[0]):
        want = expm(a[j])
        np.testing.assert_allclose(got[j], want, rtol=1e-11, atol=1e-13 * np.abs(want).max())


def test_exponential_euler_is_the_phi_function():
    # Scalar closed forms: e^{ah} and (e^{ah} − 1)/a, for a stiff and a slow mode.
    for a in (-550.0, -0.5, 2.0):
        e, phi = exponential_euler(np.array([[[a]]]), H)
        assert e[0, 0, 0] == pytest.approx(np.exp(a * H), rel=1e-13)
        assert phi[0, 0, 0] == pytest.approx(np.expm1(a * H) / a, rel=1e-12)


def _rest(cfg, n=1):
    """An observer of a tractor driving straight at rest in yaw (every state zero)."""
    obs = LateralObserver(cfg, n)
    zero = {
        name: np.zeros(n)
        for name in (
            'tractor_v_y',
            'tractor_yaw_rate',
            'implement_yaw_rate',
            'hitch_angle',
            'tractor_a_y',
            'implement_v_y',
        )
    }
    return obs, zero


def test_a_constant_unknown_yaw_moment_is_found_as_the_lumped_uncertainty(paper):
    # The observer is told a yaw moment of 2 kN m that the tractor does not feel: to it, the
    # motion at rest means a lumped uncertainty that cancels the moment's effect, G·(0, −M).
    cfg = with_overrides(paper, {'controller.period_s': H})
    obs, zero = _rest(cfg)
    m = 2000.0
    obs.set_input(0.0, m)
    for _ in range(400):
        obs.predict(cfg.scenario.v_x_mps)
        obs.update(zero, {})
    g = obs.model.g
    est = obs.estimate()
    assert est.d_y[0] == pytest.approx(-g[0, 1] * m, rel=1e-3)
    assert est.d_z[0] == pytest.approx(-g[1, 1] * m, rel=1e-3)
    assert abs(est.v_y[0]) < 1e-6 and abs(est.yaw_rate[0]) < 1e-6
    assert est.healthy[0]


@pytest.mark.parametrize('scenario, better', [('paper_rtk', 5.0), ('transport_40kmh', 2.0)])
def test_lateral_velocity_better_than_the_gnss(scenario, better):
    # On the scenario's own trajectory (noise seed 1), after the first 2 s: the observer's
    # lateral velocity error against the truth is several times smaller than the GNSS/INS
    # measurement's (measured: 8x at 7 km/h, 3x at 40 km/h).
    from tractor_hosm_ros.core.scenarios import resolve

    cfg = resolve(
        'double_step.yaml', scenario, {'controller.mode': 'predictive', 'controller.period_s': H}
    ).cfg
    res = simulate(cfg)
    assert res.success
    c = res.columns
    late = c['t_s'] > 2.0
    est = np.sqrt(np.mean(c['v_y_est_error_mps'][late] ** 2))
    meas = np.sqrt(np.mean((c['v_y_meas_mps'] - c['v_y_mps'])[late] ** 2))
    assert meas > 0.02  # the GNSS noise is there
    assert est * better < meas
    assert abs(np.mean(c['v_y_est_error_mps'][late])) < 0.3 * est + 1e-3  # no large bias


def test_one_wild_sample_is_rejected_and_a_lasting_change_believed(paper):
    cfg = with_overrides(paper, {'controller.period_s': H, **expand('sensors', 'rtk_ins')})
    obs, meas = _rest(cfg)
    for _ in range(100):
        obs.predict(cfg.scenario.v_x_mps)
        obs.update(meas, {})
    before = obs.estimate().v_y[0]
    wild = dict(meas, tractor_v_y=np.array([5.0]))
    obs.predict(cfg.scenario.v_x_mps)
    obs.update(wild, {})
    assert obs.estimate().v_y[0] == before or abs(obs.estimate().v_y[0] - before) < 1e-9
    assert obs.outliers['tractor_v_y'] == 1
    for _ in range(OUTLIER_RUN):
        obs.predict(cfg.scenario.v_x_mps)
        obs.update(wild, {})
    assert obs.estimate().v_y[0] > 0.05  # the lasting change is believed


def test_health_says_whether_the_sensors_match_their_noise_model(paper):
    # Gyro noise as assumed: NIS near 1. Five times the assumed noise: NIS near 25, not
    # healthy (limit 4).
    cfg = with_overrides(
        paper, {'controller.period_s': H, 'sensors.tractor_yaw_rate.noise_std': 1e-3}
    )
    rng = np.random.default_rng(3)
    for scale, healthy in ((1.0, True), (5.0, False)):
        obs, meas = _rest(cfg)
        for _ in range(1000):
            obs.predict(cfg.scenario.v_x_mps)
            noisy = dict(meas, tractor_yaw_rate=rng.normal(size=1) * 1e-3 * scale)
            obs.update(noisy, {})
        est = obs.estimate()
        assert bool(est.healthy[0]) is healthy, est.nis
        if healthy:
            assert 0.5 < est.nis[0] < 2.0


def test_behind_a_late_driver_angle_a_younger_sample_is_fused_when_it_is_due(paper):
    """Driven by a driver's angle 0.02 s late, the filter runs two periods behind the
    tractor: a yaw-rate sample without latency is two periods younger than the filter's time
    and is fused two updates later, one as late as the angle at once; without a late angle
    nothing waits (the filter is on time)."""
    base = {
        'controller.period_s': H,
        **expand('sensors', 'rtk_ins'),
        'sensors.tractor_yaw_rate.latency_s': 0.0,
    }

    def reaction(latency: dict[str, float]) -> list[float]:
        cfg = with_overrides(paper, {**base, **latency})
        obs, meas = _rest(cfg)
        turn = dict(meas, tractor_yaw_rate=np.array([0.003]))  # about 2 sigma: not wild
        seen = []
        for k in range(5):
            obs.predict(cfg.scenario.v_x_mps)
            obs.update(turn if k == 0 else meas, {})
            seen.append(float(obs.estimate().yaw_rate[0]))
        assert obs.outliers['tractor_yaw_rate'] == 0
        return seen

    on_time = reaction({})
    assert LateralObserver(with_overrides(paper, base)).behind_ticks == 0
    assert abs(on_time[0]) > 1e-4  # fused at once
    late = {'sensors.road_wheel_angle.latency_s': 0.02}
    assert LateralObserver(with_overrides(paper, {**base, **late})).behind_ticks == 2
    behind = reaction(late)
    assert behind[0] == behind[1] == 0.0  # waiting
    assert abs(behind[2]) > 1e-4  # due
    same_lag = reaction({**late, 'sensors.tractor_yaw_rate.latency_s': 0.02})
    assert abs(same_lag[0]) > 1e-4  # as late as the angle: on the filter's time
