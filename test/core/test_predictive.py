"""The predictive law's mechanisms against closed forms (doc/model.md §11): the predictor on a
delay-only plant, the model matching scheduled on the measured speed, the engagement that keeps
the law silent below its floors, the disturbance path's threshold and the allocation within
the actuators' reach."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.plant import PlantModel
from tractor_hosm_ros.core.predictive import (
    PREDICTION_BLOCKS,
    ActuatorModel,
    PredictiveLaw,
    _blocks,
    garrote,
)
from tractor_hosm_ros.core.presets import expand
from tractor_hosm_ros.core.reference import ReferenceModel
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.tick import ClosedLoop

H = 0.01
# Command shaping and the angle's relaxation off: the mechanisms below are checked on the
# unshaped request (the shaping has its own tests).
PREDICTIVE = {
    'controller.mode': 'predictive',
    'controller.period_s': H,
    'predictive.command_lag_s': 0.0,
    'predictive.relaxation_s': 0.0,
}


@pytest.fixture(scope='module')
def paper():
    return load_config(config_path('double_step.yaml'))


def test_actuator_model_previews_exactly_what_the_actuator_will_apply(paper):
    cfg = with_overrides(
        paper,
        {
            **PREDICTIVE,
            'actuators.afs.dead_time_s': 0.05,
            'actuators.afs.lag_s': 0.08,
            'actuators.rtv.dead_time_s': 0.1,
            'actuators.rtv.lag_s': 0.0,
            'actuators.rtv.dead_band_nm': 5.0,
        },
    )
    model = ActuatorModel(cfg, 2)
    rng = np.random.default_rng(0)
    for _ in range(7):
        model.push(rng.normal(size=2) * 0.01, rng.normal(size=2) * 100.0)
    preview = model.future(15)
    held = model.command
    got = [model.push(*held) for _ in range(15)]
    for (pa, pm), (ga, gm) in zip(preview, got):
        np.testing.assert_array_equal(pa, ga)
        np.testing.assert_array_equal(pm, gm)
    # The horizon: dead time plus lag in periods (the longer channel's of each).
    assert model.horizon == round(0.1 / H) + round(0.08 / H)


def test_blocks_cover_the_horizon():
    for n in range(1, 40):
        sizes = _blocks(n)
        assert sum(sizes) == n and len(sizes) == min(n, PREDICTION_BLOCKS)
        assert max(sizes) - min(sizes) <= 1


def test_predictor_is_exact_on_a_delay_only_plant(paper):
    # The true plant is the nominal model, the sensors are exact and the actuators a pure
    # dead time of 10 periods: the law's prediction made at tick k is the tractor's state at
    # tick k + 10, up to the integration error of its exponential Euler blocks. A 14 t trailer
    # at 40 km/h after a steering step: the law commands several kN m, which the prediction
    # must take from the commands in flight.
    cfg = with_overrides(
        paper,
        {
            **PREDICTIVE,
            **expand('implement', 'trailer_14t'),
            'scenario.v_x_kmh': 40.0,
            'maneuver.kind': 'step',
            'maneuver.amplitude_deg': 30.0,
            'plant.model': 'nominal',
            'actuators.afs.dead_time_s': 0.1,
            'actuators.rtv.dead_time_s': 0.1,
            'predictive.significance': 1e9,  # no disturbance path
            'predictive.engage_error_y_mps': 1e-6,  # always engaged
            'predictive.engage_error_z_rps': 1e-6,
            'scenario.duration_s': 4.0,
        },
    )
    loop = ClosedLoop(cfg)
    law = loop.controller.predictive
    assert law.actuators.horizon == 10
    predicted, states, law_moments = {}, [], []
    for k in range(400):
        rec = loop.tick()
        states.append(np.array(rec.x[:4]))
        law_moments.append(rec.command.yaw_moment_nm)
        # Only where the driver's angle is constant over the horizon (the law holds it).
        predicted[k] = law.predicted[0].copy()
    t = np.arange(400) * H
    steady = (t > 1.3) & (t < 3.8)  # after the first steering ramp, still in the step
    errors = [np.abs(predicted[k] - states[k + 10]) for k in np.flatnonzero(steady)]
    change = [np.abs(states[k + 10] - states[k]) for k in np.flatnonzero(steady)]
    # Against the state change over the horizon it predicts: within 1 % (measured 0.08 %;
    # holding the last command instead of the commands in flight: 8 %).
    assert np.max(errors) <= 0.01 * np.max(change)
    # The commands in flight differed from the held one over the window (the prediction had
    # to use them).
    window = np.array(law_moments)[np.flatnonzero(steady)]
    assert np.ptp(window) > 1000.0


def _steady_law(paper, v_x_kmh: float) -> tuple[PredictiveLaw, PlantModel, ReferenceModel]:
    cfg = with_overrides(
        paper,
        {
            **PREDICTIVE,
            'scenario.v_x_kmh': v_x_kmh,
            'predictive.engage_error_y_mps': 1e-12,
            'predictive.engage_error_z_rps': 1e-12,
        },
    )
    return (
        PredictiveLaw(cfg),
        PlantModel(cfg.vehicle, cfg.scenario.v_x_mps),
        ReferenceModel(cfg.vehicle, cfg.reference, cfg.scenario.v_x_mps),
    )


@pytest.mark.parametrize('v_x_kmh', [7.0, 30.0])
def test_model_matching_is_scheduled_on_the_measured_speed(paper, v_x_kmh):
    # Ideal actuators, the internal model at the reference's steady state for a held steer:
    # the law's request is the closed form u = G⁻¹(ṙ − φ(r, ω_i, θ)) at the measured speed.
    law, model, ref = _steady_law(paper, v_x_kmh)
    v = v_x_kmh / 3.6
    delta = 0.03
    r = ref.steady_state(delta)
    law.x_m[0] = [r[0], r[1], r[1], 0.05]
    law.x_0[0] = [r[0] + 1.0, r[1], r[1], 0.05]  # a large uncorrected error: fully engaged
    law._last = (np.array([delta]), np.array([v]))
    law._a = None
    zero = (0.0, 0.0)
    # The internal models advance one period first; the closed form is evaluated where they
    # land (the reference is held at its steady state).
    req = law.request(delta, v, r, zero, (1.0, 1.0), True)
    x = law.x_m[0]
    r_dot = ref.derivative(r, delta, v)
    phi = model.drift(r[0], r[1], x[2], x[3], delta, v)
    force, mz = model.input_for(r_dot[0] - phi[0], r_dot[1] - phi[1])
    assert req.engagement[0] == 1.0
    assert float(req.yaw_moment_nm[0]) == pytest.approx(mz, rel=1e-9)
    tire = model.vehicle.front_tire
    alpha_d = delta - (x[0] + model.vehicle.l_f_t_m * x[1]) / v
    f = tire.d_n * math.sin(tire.c * math.atan(tire.b * (alpha_d + req.delta_c_rad[0])))
    f_d = tire.d_n * math.sin(tire.c * math.atan(tire.b * alpha_d))
    assert f - f_d == pytest.approx(force, rel=1e-9, abs=1e-6)


def test_the_schedule_differs_between_speeds(paper):
    requests = []
    for v_x_kmh in (7.0, 30.0):
        law, _, ref = _steady_law(paper, v_x_kmh)
        v = v_x_kmh / 3.6
        r = ref.steady_state(0.03)
        law.x_m[0] = [r[0], r[1], r[1], 0.05]
        law.x_0[0] = [r[0] + 1.0, r[1], r[1], 0.05]
        requests.append(
            float(law.request(0.03, v, r, (0.0, 0.0), (1.0, 1.0), True).yaw_moment_nm[0])
        )
    assert abs(requests[0] - requests[1]) > 0.1 * max(abs(r) for r in requests)


def test_below_its_floors_the_law_commands_nothing(paper):
    cfg = with_overrides(
        paper,
        {
            **PREDICTIVE,
            'predictive.engage_error_y_mps': 0.01,
            'predictive.engage_error_z_rps': 0.01,
        },
    )
    law = PredictiveLaw(cfg)
    law.x_0[0] = [0.009, 0.0, 0.0, 0.0]  # uncorrected error just below the floor
    req = law.request(0.01, 2.0, (0.0, 0.0), (0.05, 0.05), (1.0, 1.0), True)
    assert req.engagement[0] == 0.0
    assert req.delta_c_rad[0] == 0.0 and req.yaw_moment_nm[0] == 0.0
    # At 1.5 floors half engaged, at twice the floor and beyond fully.
    for e, w in ((0.015, 0.5), (0.02, 1.0), (0.05, 1.0)):
        law.reset()
        law.x_0[0] = [e, 0.0, 0.0, 0.0]
        got = law.request(0.0, 2.0, (0.0, 0.0), (0.0, 0.0), (1.0, 1.0), True).engagement[0]
        assert got == pytest.approx(w, abs=1e-9)


def test_engagement_rises_at_once_and_falls_with_its_release_time(paper):
    cfg = with_overrides(paper, {**PREDICTIVE, 'predictive.release_s': 2.0})
    law = PredictiveLaw(cfg)
    floor = cfg.predictive.engage_error_y_mps
    law.level[:] = 3.0  # was three floors
    law.x_0[:] = 0.0
    law._last = None
    levels = []
    for _ in range(100):  # one second with no uncorrected error
        law.x_0[:] = 0.0
        law._last = None  # keep the internal models where they are
        law.request(0.0, 2.0, (0.0, 0.0), (0.0, 0.0), (1.0, 1.0), True)
        levels.append(float(law.level[0]))
    assert levels[-1] == pytest.approx(3.0 * math.exp(-1.0 / 2.0), rel=1e-9)
    assert floor > 0


def test_garrote_is_zero_inside_and_nearly_the_value_far_outside():
    v = np.array([-5.0, -1.0, 0.5, 1.0, 2.0, 30.0])
    out = garrote(v, np.full(6, 1.0))
    np.testing.assert_allclose(
        out, [-5.0 * (1 - 1 / 25), 0.0, 0.0, 0.0, 2.0 * 0.75, 30.0 * (1 - 1 / 900)]
    )


def test_disturbance_path_needs_significance_and_health(paper):
    cfg = with_overrides(
        paper,
        {**PREDICTIVE, 'predictive.disturbance_filter_s': 0.0, 'predictive.significance': 3.0},
    )
    for d, sigma, healthy, used in (
        (0.2, 0.1, True, 0.0),
        (1.0, 0.1, True, 1.0 * 0.91),
        (1.0, 0.1, False, 0.0),
    ):
        law = PredictiveLaw(cfg)
        law.request(0.0, 2.0, (0.0, 0.0), (d, 0.0), (sigma, sigma), healthy)
        assert law.d_used[0, 0] == pytest.approx(used, rel=1e-12, abs=1e-15)


def test_allocation_within_reach_serves_both_channels(paper):
    # A request beyond the yaw-moment limit: the law keeps the yaw moment at its reach and
    # chooses the AFS force that minimises the weighted acceleration error, which is better
    # than clipping the unconstrained pair.
    law = PredictiveLaw(with_overrides(paper, PREDICTIVE))
    g = law.model.g
    want = np.array([[2.0, 12.0]])  # m/s², rad/s²: needs far more than 30 kN m
    free = np.linalg.solve(g, want[0])
    box_f = (np.array([-20000.0]), np.array([20000.0]))
    box_m = (-29400.0, 29400.0)
    f, m = law._allocate(want, box_f, box_m, (np.array([free[0]]), np.array([free[1]])))
    assert abs(m[0]) == pytest.approx(29400.0)
    wy, wz = 1.0 / law.floor[0], 1.0 / law.floor[1]

    def cost(fv, mv):
        r = g @ np.array([fv, mv]) - want[0]
        return (wy * r[0]) ** 2 + (wz * r[1]) ** 2

    clipped = cost(np.clip(free[0], -20000, 20000), np.clip(free[1], *box_m))
    assert cost(f[0], m[0]) <= clipped
    # The best AFS force along the clamped yaw moment: no other force does better.
    assert all(cost(f[0], m[0]) <= cost(fv, m[0]) + 1e-9 for fv in np.linspace(-20000, 20000, 401))


def _held_requests(cfg, ticks, d_hat=(1.0, 0.5), error=(0.0, 0.0)):
    """``ticks`` requests with the internal models held where they are (every input equal),
    each committed as it is."""
    law = PredictiveLaw(cfg)
    out = []
    for _ in range(ticks):
        law._last = None  # keep the internal models where they are
        req = law.request(0.0, 2.0, (0.0, 0.0), d_hat, (0.01, 0.01), True, error)
        law.commit(req.delta_c_rad, req.yaw_moment_nm)
        out.append(req)
    return out


def test_a_disturbance_alone_is_not_cancelled_below_the_floors(paper):
    """A significant d̂ with no tracking error in the model nor in the estimate: nothing is
    applied; the same d̂ with the estimated error beyond twice a floor: fully applied."""
    cfg = with_overrides(
        paper,
        {**PREDICTIVE, 'predictive.disturbance_filter_s': 0.0, 'predictive.command_lag_s': 0.0},
    )
    quiet = _held_requests(cfg, 3)[-1]
    assert quiet.d_used_y[0] > 0.9 and quiet.engagement[0] == 0.0
    assert quiet.delta_c_rad[0] == 0.0 and quiet.yaw_moment_nm[0] == 0.0
    floor = cfg.predictive.engage_error_y_mps
    seen = _held_requests(cfg, 3, error=(2.5 * floor, 0.0))[-1]
    assert seen.engagement[0] == 1.0
    assert abs(seen.yaw_moment_nm[0]) > 100.0 and abs(seen.delta_c_rad[0]) > 1e-4


def test_command_shaping_is_a_first_order_lag_where_the_actuator_is_faster(paper):
    """Instantaneous actuators (the paper's): the commands approach the unshaped request as
    ``1 − exp(−k h / command_lag_s)``; an actuator with a lag of its own beyond
    ``command_lag_s`` gets the request unshaped."""
    engaged = {
        **PREDICTIVE,
        'predictive.disturbance_filter_s': 0.0,
        'predictive.engage_error_y_mps': 1e-9,
        'predictive.engage_error_z_rps': 1e-9,
        'predictive.k_i_y': 0.0,
        'predictive.k_i_z': 0.0,
    }  # no trim: a held request
    assert paper.actuators.afs.lag_s == 0.0 and paper.actuators.rtv.lag_s == 0.0
    tau = 0.05
    seen = (1e-3, 1e-3)  # an estimated error far beyond the floors: fully engaged
    raw = _held_requests(
        with_overrides(paper, {**engaged, 'predictive.command_lag_s': 0.0}), 1, error=seen
    )[0]
    assert abs(raw.delta_c_rad[0]) > 1e-4 and abs(raw.yaw_moment_nm[0]) > 100.0
    shaped = _held_requests(
        with_overrides(paper, {**engaged, 'predictive.command_lag_s': tau}), 30, error=seen
    )
    for k, req in enumerate(shaped, start=1):
        share = 1.0 - math.exp(-k * H / tau)
        assert req.yaw_moment_nm[0] == pytest.approx(share * raw.yaw_moment_nm[0], rel=1e-9)
        assert req.delta_c_rad[0] == pytest.approx(share * raw.delta_c_rad[0], rel=1e-9)
    slow = with_overrides(
        paper,
        {
            **engaged,
            'predictive.command_lag_s': tau,
            'actuators.afs.lag_s': 0.08,
            'actuators.rtv.lag_s': 0.08,
        },
    )
    law = PredictiveLaw(slow)
    assert law.shaping == (1.0, 1.0)


def test_both_commands_are_relaxed_whatever_the_actuator_lag(paper):
    """Without command shaping both commands approach the request as
    ``1 − exp(−k h / relaxation_s)``; an actuator slower than ``command_lag_s`` (not shaped)
    keeps that relaxation, and where the shaping is the slower the shaping holds."""
    engaged = {
        **PREDICTIVE,
        'predictive.disturbance_filter_s': 0.0,
        'predictive.engage_error_y_mps': 1e-9,
        'predictive.engage_error_z_rps': 1e-9,
        'predictive.k_i_y': 0.0,
        'predictive.k_i_z': 0.0,
    }  # no trim: a held request
    seen = (1e-3, 1e-3)  # fully engaged
    raw = _held_requests(with_overrides(paper, engaged), 1, error=seen)[0]
    tau = 0.05
    relaxed = _held_requests(
        with_overrides(paper, {**engaged, 'predictive.relaxation_s': tau}), 20, error=seen
    )
    assert abs(raw.delta_c_rad[0]) > 1e-4 and abs(raw.yaw_moment_nm[0]) > 100.0
    for k, req in enumerate(relaxed, start=1):
        share = 1.0 - math.exp(-k * H / tau)
        assert req.delta_c_rad[0] == pytest.approx(share * raw.delta_c_rad[0], rel=1e-9)
        assert req.yaw_moment_nm[0] == pytest.approx(share * raw.yaw_moment_nm[0], rel=1e-9)
    beta = 1.0 - math.exp(-H / tau)
    slow = with_overrides(
        paper,
        {
            **engaged,
            'predictive.command_lag_s': 0.05,
            'predictive.relaxation_s': tau,
            'actuators.afs.lag_s': 0.08,
            'actuators.rtv.lag_s': 0.08,
        },
    )
    assert PredictiveLaw(slow).shaping == (pytest.approx(beta), pytest.approx(beta))
    shaped = with_overrides(
        paper, {**engaged, 'predictive.command_lag_s': 0.2, 'predictive.relaxation_s': tau}
    )  # ideal actuators
    assert PredictiveLaw(shaped).shaping == (pytest.approx(1.0 - math.exp(-H / 0.2)),) * 2


def _slip_case(paper, **overrides):
    """A law at rest asked for far more front force than the tire gives, with an estimated
    slide downhill (a front slip of the tractor's own); the driver-only front slip there."""
    cfg = with_overrides(
        paper,
        {
            **PREDICTIVE,
            'predictive.disturbance_filter_s': 0.0,
            'predictive.engage_error_y_mps': 1e-9,
            'predictive.engage_error_z_rps': 1e-9,
            'predictive.k_i_y': 0.0,
            'predictive.k_i_z': 0.0,
            **{f'predictive.{k}': v for k, v in overrides.items()},
        },
    )
    v, dd = 2.0, 0.03
    tractor = (-0.05, 0.01)
    slip_d = dd - (tractor[0] + cfg.vehicle.l_f_t_m * tractor[1]) / v

    def request(law, estimate):
        law._last = None
        return law.request(
            dd, v, (0.0, 0.0), (-6.0, 0.0), (0.01, 0.01), True, (1e-3, 1e-3), tractor=estimate
        ).delta_c_rad[0]

    return cfg, slip_d, tractor, request


def test_the_grip_slips_are_the_closed_form_of_the_tires_shape(paper):
    """``tan(asin(1 − r)/C)/B``, independent of the grip ``D``; with no reserve the peak."""
    cfg, *_ = _slip_case(paper, front_grip_reserve=0.1, front_grip_backstop=0.05)
    tire = cfg.vehicle.front_tire
    law = PredictiveLaw(cfg)
    for slip, r in ((law.slip_limit, 0.1), (law.slip_backstop, 0.05)):
        assert slip == pytest.approx(math.tan(math.asin(1.0 - r) / tire.c) / tire.b, rel=1e-12)
    assert 0.45 * tire.alpha_max_rad < law.slip_limit < 0.55 * tire.alpha_max_rad
    assert law.slip_limit < law.slip_backstop < tire.alpha_max_rad
    wet = PredictiveLaw(with_overrides(cfg, {'vehicle.front_tire.d_n': 1000.0}))
    assert wet.slip_limit == law.slip_limit
    peak = PredictiveLaw(
        with_overrides(
            cfg, {'predictive.front_grip_reserve': 0.0, 'predictive.front_grip_backstop': 0.0}
        )
    )
    assert peak.slip_limit == peak.slip_backstop == tire.alpha_max_rad


def test_the_afs_angle_never_takes_the_estimated_front_slip_past_the_backstop(paper):
    """Whatever the plan, the angle is cut where the front slip at the observer's estimate
    of the tractor now reaches the backstop's slip; without that estimate it is not limited.
    (Plan and backstop at the same reserve: the plan's offset has not converged in one tick,
    so the backstop is the limit that binds.)"""
    cfg, slip_d, tractor, request = _slip_case(
        paper, front_grip_reserve=0.1, front_grip_backstop=0.1
    )
    law = PredictiveLaw(cfg)
    free = request(PredictiveLaw(cfg), None)
    assert slip_d + free > law.slip_backstop  # the request goes beyond it
    cut = request(law, tractor)
    # at the limit, short of it by the allocation's margin (REACH of the force increment)
    assert 0.98 * law.slip_backstop <= slip_d + cut <= law.slip_backstop


def test_the_plan_keeps_the_predicted_front_slip_below_the_reserve(paper):
    """The allocation plans with the slip predicted for when the command acts: the internal
    model's, corrected by the low-passed offset of the observer's from it. At rest with that
    offset converged (and no horizon: ideal actuators), the predicted slip is the observed
    one, and the planned angle stops at the reserve's slip, inside the backstop's; with the
    offset still at zero the plan sees only the model's slip and plans further."""
    cfg, slip_d, tractor, request = _slip_case(
        paper, front_grip_reserve=0.1, front_grip_backstop=0.0
    )
    law = PredictiveLaw(cfg)
    assert law.actuators.horizon == 0 and law.slip_backstop == cfg.vehicle.front_tire.alpha_max_rad
    dd = 0.03
    law.slip_offset[:] = slip_d - dd  # the model at rest: its driver-only slip is δ_d
    planned = request(law, tractor)
    assert law.slip_offset[0] == pytest.approx(slip_d - dd, abs=1e-15)  # a fixed point
    assert 0.98 * law.slip_limit <= slip_d + planned <= law.slip_limit
    fresh = PredictiveLaw(cfg)
    unconverged = request(fresh, tractor)
    assert 0.0 < fresh.slip_offset[0] < slip_d - dd
    assert slip_d + unconverged > law.slip_limit


def _side_slope_run(paper, overrides: dict, seconds: float) -> dict[str, np.ndarray]:
    """``side_slope_wet`` with its sensors and actuators (rtk_ins, typical), the by-wire
    period: per tick the true and the internal model's hitch angle, the commands and the
    true yaw-rate error against the ideal tractor of the true inputs."""
    from tractor_hosm_ros.core.resources import scenario_path
    from tractor_hosm_ros.core.scenarios import resolve

    cfg = resolve(
        'double_step.yaml',
        str(scenario_path('side_slope_wet')),
        {
            'controller.mode': 'predictive',
            'controller.period_s': H,
            'scenario.duration_s': seconds,
            **overrides,
        },
    ).cfg
    loop = ClosedLoop(cfg)
    law = loop.controller.predictive
    rows = []
    for _ in range(round(seconds / H)):
        rec = loop.tick()
        rows.append(
            (
                rec.x[3],
                law.x_m[0, 3],
                rec.command.delta_c_rad,
                rec.command.yaw_moment_nm,
                rec.x[1] - rec.r_true[1],
            )
        )
    a = np.array(rows)
    return {
        'theta': a[:, 0],
        'theta_model': a[:, 1],
        'afs': a[:, 2],
        'rtv': a[:, 3],
        'e_z': a[:, 4],
    }


def test_the_internal_implement_follows_the_true_one_on_a_wet_side_slope(paper):
    """The lumped uncertainty of the tractor's channels holds the hitch's reaction to the
    slope's pull on the true implement; without the implement's own ``d̂_i`` the model's
    implement is not in equilibrium behind the corrected tractor and spins (its hitch angle
    off by hundreds of radians by the end of the run, measured). With it, the model's hitch
    angle stays within 0.1 rad of the truth (measured 0.01 rad over the run)."""
    run = _side_slope_run(paper, {}, 35.0)
    assert np.max(np.abs(run['theta_model'] - run['theta'])) < 0.1
    # the check can fail: the law with d̂_i left out (its significance never reached)
    from tractor_hosm_ros.core import predictive

    original = predictive.PredictiveLaw.request

    def without_implement(self, *args, **kwargs):
        kwargs['implement'] = (0.0, 0.0)
        return original(self, *args, **kwargs)

    predictive.PredictiveLaw.request = without_implement  # type: ignore[method-assign]
    try:
        bad = _side_slope_run(paper, {}, 35.0)
    finally:
        predictive.PredictiveLaw.request = original  # type: ignore[method-assign]
    assert np.max(np.abs(bad['theta_model'] - bad['theta'])) > 1.0


def _alternating_share(u: np.ndarray) -> float:
    """Share of ticks whose command increment reverses the last one's sign."""
    d = np.diff(u)
    big = np.abs(d[1:]) > 1e-3 * np.max(np.abs(u))
    return float(np.mean((d[1:] * d[:-1] < 0.0) & big))


def test_the_commands_do_not_alternate_every_period_near_the_tires_peak(paper):
    """On the wet side slope the front tire works in its nonlinear range, and where the
    allocation sits on a slip edge that moves with the tractor's estimate (the plan at the
    observed slip) the request depends on the last commands more than one for one:
    unrelaxed, both commands then reverse their increment on about half the ticks (a 50 Hz
    square wave on the bus; over these 10 s 45 % and 52 %, measured). Planned at the
    predicted slip, unrelaxed, on 7 % and 17 %; relaxed over ``relaxation_s`` too, on under
    one per cent (0.7 % and 0.9 %)."""
    smooth = _side_slope_run(paper, {}, 10.0)
    assert _alternating_share(smooth['afs']) < 0.05 and _alternating_share(smooth['rtv']) < 0.05
    unrelaxed = _side_slope_run(paper, {'predictive.relaxation_s': 0.0}, 10.0)
    assert max(_alternating_share(unrelaxed['afs']), _alternating_share(unrelaxed['rtv'])) < 0.2
    chattering = _side_slope_run(
        paper, {'predictive.relaxation_s': 0.0, 'predictive.slip_offset_filter_s': 1e-3}, 10.0
    )
    assert min(_alternating_share(chattering['afs']), _alternating_share(chattering['rtv'])) > 0.3


def _band_rms(u: np.ndarray, t0_s: float, band_hz: tuple[float, float]) -> float:
    """RMS of the part of ``u`` (from ``t0_s`` on, its mean removed) in a frequency band."""
    x = u[round(t0_s / H) :]
    x = x - x.mean()
    f = np.fft.rfftfreq(len(x), H)
    inside = (f >= band_hz[0]) & (f <= band_hz[1])
    return float(np.sqrt(2.0 * np.sum(np.abs(np.fft.rfft(x)[inside]) ** 2)) / len(x))


def test_planning_at_the_predicted_slip_removes_the_limit_cycle_on_a_wet_slope(paper):
    """Planned at the observed front slip, the allocation re-chose the yaw moment from a
    slip edge that moves with the tractor, at the nominal tire's stiffness (three times the
    wet tire's), and the loop through the tractor and 0.2 s of actuator delay ran at a gain
    near one: a 1.6 Hz limit cycle that held most of the yaw-rate error after the onset.
    Planning at the predicted slip, whose correction by the observer is low-passed, closes
    no such loop: the yaw-rate error between 1.4 and 2.4 Hz is a quarter (measured). The
    offset filter made instantaneous gives back the observed slip (plus the model's
    predicted change). The slower loop through the disturbance estimate, near 1 Hz, is
    another matter (doc/model.md §11, item 4)."""
    planned = _side_slope_run(paper, {}, 20.0)
    observed = _side_slope_run(paper, {'predictive.slip_offset_filter_s': 1e-3}, 20.0)
    quiet = _band_rms(planned['e_z'], 8.0, (1.4, 2.4))
    cycling = _band_rms(observed['e_z'], 8.0, (1.4, 2.4))
    assert quiet < 0.5 * cycling, (quiet, cycling)


def test_the_integral_trim_does_not_wind_up_while_nothing_is_applied(paper):
    cfg = with_overrides(paper, {**PREDICTIVE, 'predictive.disturbance_filter_s': 0.0})
    law = PredictiveLaw(cfg)
    for _ in range(50):  # a significant d̂, an error just below the floor: disengaged
        law._last = None
        law.request(
            0.0,
            2.0,
            (0.0, 0.0),
            (1.0, 0.5),
            (0.01, 0.01),
            True,
            (0.9 * cfg.predictive.engage_error_y_mps, 0.0),
        )
    assert law.level[0] < 1.0
    np.testing.assert_array_equal(law.integral, 0.0)


def test_the_internal_model_takes_the_held_driver_angle_as_held():
    """The law's uncorrected model ``x_0`` is the nominal tractor–implement driven by the
    measured driver angle over each period as the tractor received it; by wire
    (``plant.steer_hold: zero_order``) each sample is held for the period, as the reference
    takes it too. On the nominal plant with exact sensors and actuators ``x_0`` then follows
    the tractor through the paper's double step to 3e-5 (measured; the integrators differ:
    RK4 substeps against one exponential Euler step per period, exact on the linearised
    model with the input held), and the law, below its floors, commands nothing. Taken as
    ramping, ``x_0`` ran half a period ahead: 2.7e-3 m/s and 1.6e-3 rad/s off at the steps
    (measured), beyond the engagement floors, and the law corrected an error that was not
    there."""
    from tractor_hosm_ros.core.scenarios import resolve

    cfg = resolve(
        'by_wire.yaml', 'paper', {'plant.model': 'nominal', 'scenario.duration_s': 15.0}
    ).cfg
    assert cfg.plant.steer_hold == 'zero_order'
    loop = ClosedLoop(cfg)
    law = loop.controller.predictive
    off, commanded = np.zeros(2), 0.0
    for _ in range(round(15.0 / cfg.controller.period_s)):
        rec = loop.tick()
        off = np.maximum(off, np.abs(law.x_0[0, :2] - np.asarray(rec.x[:2])))
        commanded = max(commanded, abs(rec.command.delta_c_rad), abs(rec.command.yaw_moment_nm))
    assert off[0] < 2e-4 and off[1] < 2e-4, off
    assert commanded < 1e-12


@pytest.mark.slow
def test_the_by_wire_default_does_no_harm_in_its_own_exact_world():
    """The paper scenario on config/by_wire.yaml (exact sensors and actuators, the driver's
    angle held per bus sample): the default law tracks the ideal tractor at least as well as
    no correction on the same bus, in both channels (the study's ratio ≤ 1; the equality is
    to rounding: below its floors the law stays out of the way). The law that took the held
    angle as ramping was 1.40 and 2.86 times worse (measured)."""
    from tractor_hosm_ros.core.scenarios import resolve
    from tractor_hosm_ros.core.simulate import simulate

    cfg = resolve('by_wire.yaml', 'paper').cfg
    assert cfg.plant.steer_hold == 'zero_order' and cfg.controller.mode == 'predictive'
    law = simulate(cfg).metrics
    none = simulate(with_overrides(cfg, {'controller.mode': 'none'})).metrics
    ratio = max(law['rms_e_y_mps'] / none['rms_e_y_mps'], law['rms_e_z_rps'] / none['rms_e_z_rps'])
    assert ratio <= 1.0 + 1e-12, ratio


def _held_paper_rtk_ideal(seconds: float) -> dict[str, np.ndarray]:
    """``paper`` on config/by_wire.yaml (the driver's angle held per bus sample) with
    ``rtk_ins`` sensors and instantaneous actuators (no horizon), seed 1: per tick the true
    tracking errors against the ideal tractor of the true inputs and the yaw moment."""
    from tractor_hosm_ros.core.scenarios import resolve

    cfg = resolve(
        'by_wire.yaml',
        'paper',
        {**expand('sensors', 'rtk_ins'), 'sensors.seed': 1, 'scenario.duration_s': seconds},
    ).cfg
    out = {}
    for mode in ('predictive', 'none'):
        loop = ClosedLoop(with_overrides(cfg, {'controller.mode': mode}))
        rows = [
            (rec.x[0] - rec.r_true[0], rec.x[1] - rec.r_true[1], rec.command.yaw_moment_nm)
            for rec in (loop.tick() for _ in range(round(seconds / H)))
        ]
        out[mode] = np.array(rows)
    return out


@pytest.mark.slow
def test_a_held_driver_angle_is_matched_at_the_middle_of_the_period(monkeypatch):
    """Held, the driver's angle steps at every sample and the fast tire modes settle within
    the period; matched at the start of the period, right after the step, the law's
    ``ṙ − φ`` is the transient's peak. Over the paper's first step and its reverse (15 s,
    ``rtk_ins`` sensors, instantaneous actuators) the law matched at the middle of the
    period tracks better than no correction on the same bus in both channels (measured
    0.82 and 0.72 over the whole run); matched at the start it put 1.3 kN·m RMS of yaw
    moment on the tractor over the reverse step and was 1.45 and 3.2 times worse (the whole
    run, measured)."""
    from tractor_hosm_ros.core import predictive

    def ratios(run: dict[str, np.ndarray]) -> np.ndarray:
        rms = np.sqrt(np.mean(run['predictive'][:, :2] ** 2, axis=0))
        return rms / np.sqrt(np.mean(run['none'][:, :2] ** 2, axis=0))

    good = ratios(_held_paper_rtk_ideal(15.0))
    assert np.all(good < 1.0), good
    monkeypatch.setattr(predictive, 'HELD_MATCH_SHARE', 0.0)  # matched at the step
    bad = ratios(_held_paper_rtk_ideal(15.0))
    assert bad[1] > 1.5, bad


@pytest.mark.slow
def test_a_late_driver_angle_does_no_harm_with_exact_sensors():
    """``latency_stress`` on config/by_wire.yaml with exact sensors and actuators in place of
    its own (the do-no-harm grid's cell: the scenario's bus kept, so the driver's angle comes
    at 50 Hz, 0.02 s late, and the velocities at 10 Hz, 0.1 s late, all without noise): the
    default law is no worse than no correction on the same bus. Observer and law driven by
    the late angle on the tractor's time were 1.084 times worse, and with every tractor
    channel exact 2.3 (measured; doc/study.md)."""
    from dataclasses import replace

    from tractor_hosm_ros.core.resources import config_path, scenario_path
    from tractor_hosm_ros.core.scenarios import load_scenario_config, read_scenario
    from tractor_hosm_ros.core.simulate import simulate

    sc = read_scenario(scenario_path('latency_stress'))
    sc = replace(sc, presets={**sc.presets, 'sensors': 'ideal', 'actuators': 'ideal'})
    cfg = load_scenario_config(sc, config_path('by_wire.yaml'))
    driver = cfg.sensors.road_wheel_angle
    assert (driver.latency_s, driver.rate_hz, driver.noise_std) == (0.02, 50.0, 0.0)
    assert cfg.controller.mode == 'predictive' and cfg.actuators.afs.dead_time_s == 0.0
    law = simulate(cfg).metrics
    none = simulate(with_overrides(cfg, {'controller.mode': 'none'})).metrics
    ratio = max(law['rms_e_y_mps'] / none['rms_e_y_mps'], law['rms_e_z_rps'] / none['rms_e_z_rps'])
    assert ratio <= 1.0, ratio
