"""The by-wire stages (core/by_wire.py): one plausibility contract, no latch, timed commands.

Unit tests of each stage with exact times, then property tests (hypothesis) of the three
stages wired in-process around a simulated tractor (by_wire_loop.BusLoop), for every
controller mode, over random sequences of good, corrupted and missing samples on every
channel, estimator kills and restarts, engagement requests and law compute times.
"""

from __future__ import annotations

import math
import os
import random

import pytest
from by_wire_loop import BUS_CHANNELS, FAULT_KINDS, INTERNAL, T0_S, BusLoop
from hypothesis import HealthCheck, event, given, settings, strategies as st

from tractor_hosm_ros.core.by_wire import (
    QUARANTINE_TIMEOUTS,
    WATCHDOG_PERIODS,
    ByWireController,
    ByWireEstimator,
    ByWireReference,
)
from tractor_hosm_ros.core.control import Controller
from tractor_hosm_ros.core.estimator import HosmEstimator
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.plant import PlantModel
from tractor_hosm_ros.core.reference import ReferenceModel
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.safety import (
    CHANNEL_VALUES,
    CHANNELS,
    DEG,
    ESTIMATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    REFERENCE,
    ROAD_WHEEL_ANGLE,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    GateError,
    GateState,
    InputCheck,
    Level,
    SafetyGate,
)
from tractor_hosm_ros.core.tick import ReferenceStage, predictive_law

# The shipped by-wire file with the sampled law, the mode of the tests that name none.
CFG = with_overrides(load_config(config_path('by_wire.yaml')), {'controller.mode': 'sampled'})
H = CFG.controller.period_s
MODES = ('none', 'pi', 'hosm', 'sampled', 'predictive')
P = CFG.safety


def cfg_of(mode: str):
    return with_overrides(CFG, {'controller.mode': mode})


def law_of(cfg) -> Controller:
    v_x = cfg.scenario.v_x_mps
    return Controller(
        cfg.controller,
        PlantModel(cfg.vehicle, v_x),
        ReferenceModel(cfg.vehicle, cfg.reference, v_x),
        cfg.plant.form,
        cfg.plant.max_step_s,
        cfg.plant.steer_hold == 'first_order',
        predictive=predictive_law(cfg),
    )


# --- the plausibility contract --------------------------------------------------------------

VALUE = st.one_of(
    st.floats(-30.0, 30.0),
    st.sampled_from([math.nan, math.inf, -1e9, 1e9]),
    st.floats(allow_nan=True, allow_infinity=True),
)


@settings(max_examples=300, deadline=None)
@given(channel=st.sampled_from(CHANNELS), values=st.lists(VALUE, min_size=0, max_size=5))
def test_the_gate_rejects_exactly_what_the_input_check_rejects(channel, values) -> None:
    gate, check = SafetyGate(P), InputCheck(P)
    parsed, reason = check.check(channel, values)
    assert gate.observe(channel, values, 1.0) == (reason is None)
    if reason is not None:
        assert gate.status().rejected[channel][reason] == 1
    else:
        assert gate.last_sample(channel) == (parsed, 1.0)


def test_input_check_bounds_and_leading_values() -> None:
    check = InputCheck(P)
    assert check.bounds(TRACTOR_TWIST) == ((-15.0, 25.0), (-10.0, 10.0), (-3.0, 3.0))
    assert len(check.bounds(REFERENCE)) == len(CHANNEL_VALUES[REFERENCE]) == 4
    assert check.accepts(REFERENCE, (0.1, 0.1), leading=2)
    assert check.check(REFERENCE, (0.1, 0.1)) == ((), 'malformed')
    assert check.check(REFERENCE, (0.1, 1e9), leading=2)[1] == 'out_of_range'
    assert check.error_plausible(19.9, -5.9) and not check.error_plausible(20.1, 0.0)
    assert not check.error_plausible(math.nan, 0.0)
    with pytest.raises(GateError, match="unknown safety-gate channel 'odom'"):
        check.check('odom', (1.0,))


# --- reference --------------------------------------------------------------------------------


def test_reference_advances_the_model_one_period_per_plausible_sample() -> None:
    ref = ByWireReference(CFG)
    model = ReferenceStage(CFG)
    deltas = [0.0, 0.01, 0.02, 0.02, -0.01, 0.0]
    for k, delta in enumerate(deltas):
        out = ref.on_road_wheel(delta, 5.0 + k * H)
        if k:
            model.advance(H, deltas[k - 1], None)  # zero-order hold (by_wire.yaml)
        assert out is not None and (out.r, out.r_dot) == model.output(delta)
    assert ref.reinitialisations == 1  # the first sample: steady state of δ_d = 0 is 0


@pytest.mark.parametrize('bad', [math.nan, math.inf, 1e9, math.radians(46.0)])
def test_a_rejected_driver_sample_never_reaches_the_reference_model(bad) -> None:
    dropped, clean = ByWireReference(CFG), ByWireReference(CFG)
    for k, delta in enumerate([0.0, 0.02, bad, 0.03, 0.03]):
        got = dropped.on_road_wheel(delta, k * H)
        if delta is bad:
            assert got is None
            continue
        assert got == clean.on_road_wheel(delta, k * H)
    assert sum(dropped.rejected.values()) == 1


def test_reference_restarts_at_the_steady_state_after_its_timeout() -> None:
    ref = ByWireReference(CFG)
    for k in range(20):
        ref.on_road_wheel(0.05, k * H)
    t_last = 19 * H
    out = ref.on_road_wheel(0.045, t_last + P.road_wheel_angle_timeout_s)  # within: advances
    assert out is not None and out.r != ref.stage.model.steady_state(0.045)
    out = ref.on_road_wheel(0.045, t_last + 2 * P.road_wheel_angle_timeout_s + 1e-6)
    assert out is not None and ref.reinitialisations == 2
    steady = ref.stage.model.steady_state(0.045)
    assert out.r == steady and max(abs(v) for v in out.r_dot) < 1e-9


def test_reference_withholds_what_the_gate_would_reject() -> None:
    # A 40° step of the driver's wheel in one sample: the ideal tractor's yaw acceleration
    # exceeds the plausible 20 rad/s² for a moment; that reference is not published.
    ref = ByWireReference(CFG)
    gate = SafetyGate(P)
    ref.on_road_wheel(0.0, 0.0)
    outs = [ref.on_road_wheel(math.radians(40.0), k * H) for k in range(1, 30)]
    assert outs[0] is None and ref.withheld >= 1
    published = [o for o in outs if o is not None]
    assert published, 'the reference must come back once the transient has decayed'
    assert all(gate.observe(REFERENCE, (*o.r, *o.r_dot), 0.0) for o in published)


# --- estimator --------------------------------------------------------------------------------

TWIST = (1.944, 0.01, 0.02)


def feed_estimator(est: ByWireEstimator, t: float, twist=TWIST, ref=(0.0, 0.0), nu=(0.1, -0.05)):
    """One period: tractor twist (None: lost), ν, then the reference; returns the output."""
    if twist is not None:
        est.on_tractor_twist(twist, t)
    est.on_nominal_rate(nu, t)
    return est.on_reference(ref, t + 1e-4)


def test_inactive_estimator_publishes_the_reinitialised_estimate() -> None:
    est = ByWireEstimator(cfg_of('hosm'))
    for k in range(5):
        out = feed_estimator(est, k * H, twist=(2.0, 0.01 * k, 0.002 * k))
        assert out == (0.01 * k, 0.0, 0.002 * k, 0.0)


def test_active_estimator_is_the_super_twisting_estimator() -> None:
    cfg = cfg_of('hosm')
    est, ref = ByWireEstimator(cfg), HosmEstimator(cfg.estimator)
    feed_estimator(est, 0.0)
    est.on_active(True, 0.005)
    for k in range(1, 40):
        twist = (2.0, 0.01 * math.sin(k), 0.02 * math.cos(k))
        out = feed_estimator(est, k * H, twist=twist, nu=(0.1 * k, -0.01 * k))
        expect = ref.update(twist[1], twist[2], 0.1 * k, -0.01 * k, H)
        assert out == expect
    assert est.restarts == {'no_usable_input': 0, 'implausible_state': 0}


@pytest.mark.parametrize(
    'bad',
    [(2.0, 1e9, 0.0), (2.0, math.nan, 0.0), (2.0, 0.0, -math.inf), (2.0, 0.0), (30.0, 0.0, 0.0)],
)
def test_a_corrupted_tractor_frame_never_reaches_the_estimator(bad) -> None:
    cfg = cfg_of('hosm')
    with_bad, without = ByWireEstimator(cfg), ByWireEstimator(cfg)
    for est in (with_bad, without):
        feed_estimator(est, 0.0)
        est.on_active(True, 0.005)
    for k in range(1, 30):
        twist = (2.0, 0.01 * math.sin(k), 0.0)
        a = feed_estimator(with_bad, k * H, twist=bad if k == 10 else twist)
        b = feed_estimator(without, k * H, twist=None if k == 10 else twist)
        assert a == b and a is not None
    assert sum(with_bad.rejected['tractor_twist'].values()) == 1


def test_estimator_without_usable_input_restarts_and_waits_for_the_gate() -> None:
    est = ByWireEstimator(cfg_of('hosm'))
    feed_estimator(est, 0.0)
    est.on_active(True, 0.005)
    for k in range(1, 5):
        assert feed_estimator(est, k * H) is not None
    # ν stops (the controller stopped computing): the last one is used for its timeout,
    # then no update and nothing published
    t_nu = 4 * H
    for k in range(5, 60):
        est.on_tractor_twist(TWIST, k * H)
        out = est.on_reference((0.0, 0.0), k * H + 1e-4)
        assert (out is None) == (k * H + 1e-4 - t_nu > P.estimate_timeout_s), k
    # ν is back, but nothing usable for longer than the timeout: restart, in quarantine
    assert feed_estimator(est, 60 * H) is None
    assert est.quarantined and est.restarts['no_usable_input'] == 1
    for k in range(61, 70):
        assert feed_estimator(est, k * H) is None
    est.on_active(False, 70 * H)  # the gate faulted
    assert not est.quarantined
    assert feed_estimator(est, 71 * H) == (TWIST[1], 0.0, TWIST[2], 0.0)


def test_estimator_state_leaving_the_plausible_range_restarts_it_unpublished() -> None:
    est = ByWireEstimator(cfg_of('hosm'))
    check = InputCheck(P)
    feed_estimator(est, 0.0)
    est.on_active(True, 0.005)
    outs = []
    for k in range(1, 400):
        # a large ν the tractor does not follow (an actuator that does not act) drives χ₁
        # away from the measured error
        outs.append(feed_estimator(est, k * H, nu=(50.0, 30.0)))
        if est.quarantined:
            break
    assert est.restarts['implausible_state'] == 1
    assert outs[-1] is None and len(outs) > 5
    assert all(
        o is not None
        and check.accepts(ESTIMATE, (o[1], o[3], 0.0))
        and check.error_plausible(o[0], o[2])
        for o in outs[:-1]
    )
    assert est.stage.estimator.estimate[1::2] == (0.0, 0.0)
    # never told inactive: the quarantine ends after its own limit (a net for a lost message)
    k0 = k
    limit = QUARANTINE_TIMEOUTS * P.estimate_timeout_s
    k = k0 + 1
    while (k - k0) * H <= limit - 1e-9:
        assert feed_estimator(est, k * H) is None
        k += 1
    k += 1
    assert feed_estimator(est, k * H) is not None and not est.quarantined


# --- controller -------------------------------------------------------------------------------


class FakeClock:
    def __init__(self, t: float) -> None:
        self.t = t
        self.reads: list[float] = []

    def __call__(self) -> float:
        self.reads.append(self.t)
        return self.t


GOOD = {
    TRACTOR_TWIST: (1.944, 0.0, 0.0),
    IMPLEMENT_TWIST: (1.944, 0.0, 0.0),
    HITCH_ANGLE: (0.0,),
    ROAD_WHEEL_ANGLE: (0.05,),
}


def feed_controller(
    ctl: ByWireController, t: float, skip=(), ref=(0.01, 0.02, 0.0, 0.0), estimate=(0.0, 0.0, 0.0)
) -> bool:
    due = False
    for ch, values in GOOD.items():
        if ch not in skip:
            due |= ctl.on_sample(ch, values, t)
    if REFERENCE not in skip:
        due |= ctl.on_reference_part('rate', ref[2:], t, t)
        due |= ctl.on_reference_part('twist', ref[:2], t, t)
    if ctl.predictive and TRACTOR_ACCEL not in skip:
        due |= ctl.on_sample(TRACTOR_ACCEL, (0.0,), t)
    if ctl.estimated and ESTIMATE not in skip:
        if ctl.predictive:  # the observer's state and uncertainty come first
            ctl.on_observer((GOOD[TRACTOR_TWIST][0], ref[0], ref[1]), (1.0, 0.1, 1.0, 0.1, 0.1), t)
        due |= ctl.on_sample(ESTIMATE, estimate, t)
    return due


@pytest.mark.parametrize('mode', MODES)
def test_the_command_is_timed_after_the_law(mode) -> None:
    cfg = cfg_of(mode)
    law = law_of(cfg)
    clock = FakeClock(10.0)
    compute = law.compute

    def slow_compute(*args):
        clock.t += 0.004  # the law takes 4 ms
        return compute(*args)

    law.compute = slow_compute
    ctl = ByWireController(cfg, law)
    for k in range(80):
        clock.t = 10.0 + k * H
        assert feed_controller(ctl, clock.t)
        issued = ctl.issue(clock, law=True)
        assert issued.law_evaluated
        assert issued.t_s == 10.0 + k * H + 0.004  # read after the computation
    assert issued.state is GateState.ENGAGED
    assert ctl.gate.status().t_s == issued.t_s


def test_reference_halves_pair_only_with_the_same_key() -> None:
    ctl = ByWireController(CFG, law_of(CFG))
    assert not ctl.on_reference_part('rate', (0.0, 0.0), 'a', 1.0)
    assert not ctl.on_reference_part('twist', (0.1, 0.1), 'b', 1.0)
    assert ctl.gate.last_sample(REFERENCE) is None
    assert ctl.on_reference_part('rate', (0.0, 0.0), 'b', 1.01)  # completes 'b': law due
    assert ctl.gate.last_sample(REFERENCE) == ((0.1, 0.1, 0.0, 0.0), 1.01)
    with pytest.raises(ValueError, match="'twist' or 'rate'"):
        ctl.on_reference_part('accel', (0.0, 0.0), 'c', 1.0)
    with pytest.raises(GateError, match='two parts'):
        ctl.on_sample(REFERENCE, (0.0,) * 4, 1.0)


def watchdog_run(ctl: ByWireController, t0: float, n: int, jitter: random.Random) -> list[float]:
    """Fire the watchdog timer ``n`` times, every period with jitter; return command times."""
    times = []
    for j in range(n):
        t = t0 + j * H + jitter.uniform(0.0, 0.3 * H)
        if ctl.watchdog_due(t):
            times.append(ctl.issue(lambda: t, law=False).t_s)
    return times


def test_watchdog_commands_once_per_period_while_the_bus_is_silent() -> None:
    ctl = ByWireController(CFG, law_of(CFG))
    t = 0.0
    for k in range(60):
        t = k * H
        feed_controller(ctl, t)
        ctl.issue(lambda: t, law=True)
    # bus silent from t: after the first watchdog command (within WATCHDOG_PERIODS + 1
    # periods), exactly one command per timer period
    times = watchdog_run(ctl, t + H, 200, random.Random(1))
    assert times[0] - t <= (WATCHDOG_PERIODS + 1.3) * H
    assert len(times) >= 200 - (WATCHDOG_PERIODS + 1)
    assert all(0.7 * H <= b - a <= 1.3 * H for a, b in zip(times, times[1:]))
    # with the bus live, the watchdog stays quiet
    for k in range(1, 50):
        tk = t + 300 * H + k * H
        feed_controller(ctl, tk)
        ctl.issue(lambda: tk, law=True)
        assert not ctl.watchdog_due(tk + 0.5 * H)


def test_diagnostics_at_once_on_every_change_naming_every_stale_input() -> None:
    ctl = ByWireController(CFG, law_of(CFG))
    sent = []
    t = 0.0
    for k in range(350):
        t = k * H
        feed_controller(ctl, t)
        follow = ctl.follow_up(ctl.issue(lambda: t, law=True))
        if follow.diagnostics is not None:
            sent.append((t, follow.diagnostics))
    assert [s.state for _, s in sent[:2]] == [GateState.ARMING, GateState.ENGAGED]
    # at least once a second while nothing changes
    gaps = [b[0] - a[0] for a, b in zip(sent[1:], sent[2:])]
    assert len(gaps) >= 2 and max(gaps) <= 1.0 + 1e-9
    # the inputs stop one after the other within a period: every change is published, and
    # once all are stale, the status names all of them
    t_stop = t
    stale_seen = []
    for j in range(1, 60):
        tj = t_stop + j * H
        silent = BUS_CHANNELS[: min(4, j)]  # one more input stops each period
        feed_controller(ctl, tj, skip=silent + (REFERENCE,))
        # one input goes stale at each of these commands
        follow = ctl.follow_up(ctl.issue(lambda: tj, law=False))
        st = ctl.gate.status()
        if st.stale_channels != (stale_seen[-1] if stale_seen else ()):
            assert follow.diagnostics is not None, (tj, st.stale_channels)
            assert follow.diagnostics.level is Level.ERROR
            for ch in st.stale_channels:
                assert ch in follow.diagnostics.message
            stale_seen.append(st.stale_channels)
    assert set(stale_seen[-1]) == set(BUS_CHANNELS) | {REFERENCE}
    assert len(stale_seen) >= 4  # each stopped input was published as it went stale


@pytest.mark.parametrize('mode', ['pi', 'hosm', 'sampled', 'predictive'])  # 'none': zero
def test_stop_ramps_to_exact_zero_at_the_rate_limits(mode) -> None:
    cfg = cfg_of(mode)
    ctl = ByWireController(cfg, law_of(cfg))
    gate = ctl.gate
    # engaged with both commands driven to their limits
    for k in range(300):
        t = k * H
        feed_controller(ctl, t, ref=(0.5, 0.5, 0.0, 0.0))
        ctl.issue(lambda: t, law=True)
    lim = cfg.safety.limits
    assert ctl.gate.state is GateState.ENGAGED
    # At the limit (the predictive law asks for at most 98 % of it, its reach, and its
    # relaxed command approaches that exponentially: to within rounding after 300 periods).
    assert abs(gate.output[1]) >= 0.98 * lim.yaw_moment_max_nm * (1.0 - 1e-12)
    ctl.stop()
    assert ctl.request_engaged(True).startswith('stopping')
    t_stop = t
    out = []
    k = 0
    while True:
        k += 1
        t = t_stop + k * H
        feed_controller(ctl, t, ref=(0.5, 0.5, 0.0, 0.0))  # the bus goes on: ignored
        issued = ctl.issue(lambda: t, law=True)
        assert not issued.law_evaluated
        out.append(issued)
        if ctl.at_zero:
            break
    assert t - t_stop <= ctl.stop_bound_s + 1e-12
    assert (out[-1].afs_angle_rad, out[-1].yaw_moment_nm) == (0.0, 0.0)
    rates = (lim.afs_rate_max_deg_s * DEG, lim.yaw_moment_rate_max_nm_s)
    for a, b in zip(out, out[1:]):
        for i, rate in enumerate(rates):
            assert abs(b[1 + i] - a[1 + i]) <= rate * (b.t_s - a.t_s + 1e-9) * (1 + 1e-12)
    assert 'stopping' in ctl.follow_up(out[-1]).diagnostics.message


# --- the stages wired together: properties ----------------------------------------------------

SEGMENT = st.tuples(
    st.sampled_from(BUS_CHANNELS + INTERNAL),
    st.sampled_from(FAULT_KINDS),
    st.integers(0, 149),
    st.integers(1, 60),
)
EVENTS = st.lists(
    st.one_of(
        st.tuples(st.just('kill'), st.integers(0, 149), st.integers(1, 80)),
        st.tuples(st.just('request'), st.integers(0, 149), st.booleans()),
    ),
    max_size=3,
)


def run_faulty_then_good(
    mode: str, segments, events, n_fault: int, delays: random.Random, max_delay_s: float
) -> tuple[BusLoop, float]:
    """``n_fault`` periods with the faults, then good inputs; returns (loop, t_good)."""
    loop = BusLoop(cfg_of(mode), lambda k: delays.uniform(0.0, max_delay_s))
    kills = {}
    requests = {}
    for ev in events:
        if ev[0] == 'kill':
            kills[ev[1]] = ev[1] + ev[2]
        else:
            requests[ev[1]] = ev[2]
    restart_at = {}
    for k in range(n_fault):
        if k in kills and loop.estimated:
            loop.kill_estimator()
            restart_at[min(kills[k], n_fault)] = True
        if k in restart_at and loop.est is None:
            loop.restart_estimator()
        if k in requests:
            loop.ctl.request_engaged(requests[k])
        faults = {ch: kind for ch, kind, start, length in segments if start <= k < start + length}
        loop.period(faults)
    if loop.estimated and loop.est is None:
        loop.restart_estimator()
    loop.ctl.request_engaged(True)
    return loop, T0_S + n_fault * H


@pytest.mark.slow
@pytest.mark.parametrize('mode', MODES)
@settings(
    max_examples=int(os.environ.get('BY_WIRE_EXAMPLES', '25')),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    segments=st.lists(SEGMENT, max_size=8),
    events=EVENTS,
    n_fault=st.integers(0, 150),
    seed=st.integers(0, 2**32 - 1),
    max_delay_s=st.sampled_from([0.0, 0.001, 0.004]),
)
def test_random_faults_never_break_the_contract_nor_latch_the_controller(
    mode, segments, events, n_fault, seed, max_delay_s
) -> None:
    loop, t_good = run_faulty_then_good(
        mode, segments, events, n_fault, random.Random(seed), max_delay_s
    )
    bound = loop.ctl.recovery_bound_s('inconsistent') + max_delay_s  # the worst cause
    n_good = math.ceil((bound + 0.3) / H)
    for _ in range(n_good):
        loop.period()
    loop.assert_contract()
    loop.assert_commands_safe()
    late = [c for c in loop.issued if c.t_s >= t_good + bound]
    assert late and all(c.state is GateState.ENGAGED for c in late), [
        (round(c.t_s - t_good, 4), c.state.value) for c in loop.issued if c.t_s >= t_good
    ]
    first = next(
        c.t_s
        for c in loop.issued
        if c.t_s >= t_good
        and c.state is GateState.ENGAGED
        and all(d.state is GateState.ENGAGED for d in loop.issued if d.t_s >= c.t_s)
    )
    event(f'{mode}: recovered within {math.ceil((first - t_good) / H)} periods')
    if loop.est is not None and any(loop.est.restarts.values()):
        event('the estimator restarted on its own')
    if os.environ.get('BY_WIRE_RECOVERY_LOG'):  # measuring the bound: one line per example
        with open(os.environ['BY_WIRE_RECOVERY_LOG'], 'a', encoding='utf-8') as fh:
            fh.write(f'{mode} {first - t_good:.6f} {bound:.6f}\n')


@pytest.mark.parametrize('mode', MODES)
def test_a_single_corrupted_frame_changes_nothing(mode) -> None:
    # v_y = 1e9 in one tractor frame, engaged: exactly as if the frame had been lost
    runs = []
    for kind in ('absurd', 'missing'):
        loop = BusLoop(cfg_of(mode))
        for k in range(300):
            loop.period({TRACTOR_TWIST: kind} if k == 150 else None)
        runs.append(loop)
    a, b = runs
    assert [tuple(c) for c in a.issued] == [tuple(c) for c in b.issued]
    assert all(c.state is GateState.ENGAGED for c in a.issued[60:])
    assert a.ctl.gate.status().rejected[TRACTOR_TWIST]['out_of_range'] == 1


@pytest.mark.parametrize(
    'fault',
    [
        'estimate_rejected',
        'estimator_killed',
        'frames_corrupted',
        'nu_lost',
        'estimator_state_implausible',
    ],
)
@pytest.mark.parametrize('mode', ['sampled', 'hosm', 'predictive'])
def test_fault_then_recovery(mode, fault) -> None:
    """FAULT (hosm, and predictive where its observer's estimate is lost; sampled does not
    use the estimate) and back to ENGAGED within the bound.

    ``nu_lost``: the controller's ν stops reaching the estimator, which falls silent once
    its last ν is older than its timeout, so the gate faults; it re-arms when ν is back.
    ``estimator_state_implausible``: one absurd (finite) ν drives the estimator's state out of
    the plausible range (as a corrupted frame did before the plausibility contract): it
    restarts without publishing that state and waits in quarantine until the gate re-armed.
    """
    loop = BusLoop(cfg_of(mode))
    for _ in range(100):
        loop.period()
    assert loop.issued[-1].state is GateState.ENGAGED
    n0 = len(loop.issued)
    if fault == 'estimate_rejected':
        faults = {'estimate': 'absurd'}
    elif fault == 'estimator_killed':
        loop.kill_estimator()
        faults = {}
    elif fault == 'nu_lost':
        faults = {'nu': 'missing'}
    elif fault == 'estimator_state_implausible':
        loop.period({'nu': 'absurd'})
        faults = {}
    else:
        faults = {TRACTOR_TWIST: 'absurd'}
    for _ in range(50):  # 0.5 s, beyond every timeout
        loop.period(faults)
    states = {c.state for c in loop.issued[n0:]}
    if fault == 'estimator_state_implausible' and mode == 'hosm':
        assert loop.est.restarts['implausible_state'] == 1
    # The sampled law needs no estimate; the predictive law's observer does not use ν.
    if (
        mode == 'hosm'
        or fault == 'frames_corrupted'
        or (mode == 'predictive' and fault in ('estimate_rejected', 'estimator_killed'))
    ):
        assert GateState.FAULT in states
    else:
        assert states == {GateState.ENGAGED}
    if fault == 'estimator_killed':
        loop.restart_estimator()
    t_good = T0_S + loop.k * H
    bound = loop.ctl.recovery_bound_s()
    for _ in range(math.ceil((bound + 0.3) / H)):
        loop.period()
    late = [c for c in loop.issued if c.t_s >= t_good + bound]
    assert all(c.state is GateState.ENGAGED for c in late)
    loop.assert_contract()
    loop.assert_commands_safe()


class FrozenEstimator(ByWireEstimator):
    """The estimator as it was before the no-latch rules: frozen while inactive (publishing
    its held state) and never restarting on its own. A planted defect: the recovery check
    above must fail with it."""

    def on_reference(self, values, t_s):
        parsed, reason = self.check.check(REFERENCE, values, leading=2)
        if reason is not None or self._twist is None or self._nu is None:
            return None
        (v_y, w), _ = self._twist
        if not self.active:
            return self.stage.estimator.estimate
        self.stage.set_input(*self._nu[0])
        return self.stage.update(v_y - parsed[0], w - parsed[1], self.period_s)


def test_the_recovery_check_fails_with_a_frozen_estimator() -> None:
    # the scenario of test_fault_then_recovery[hosm-estimator_state_implausible]
    for estimator, latched in ((ByWireEstimator, False), (FrozenEstimator, True)):
        loop = BusLoop(cfg_of('hosm'), estimator_class=estimator)
        for _ in range(100):
            loop.period()
        loop.period({'nu': 'absurd'})
        for _ in range(50 + math.ceil((loop.ctl.recovery_bound_s() + 0.3) / H)):
            loop.period()
        assert (loop.issued[-1].state is GateState.FAULT) == latched, estimator


# --- the gate settles: causes, recovery per cause, the latch, the observer's verdict ----------


def run_states(loop: BusLoop, n0: int) -> list[GateState]:
    return [c.state for c in loop.issued[n0:]]


def entries(states: list[GateState], state: GateState) -> int:
    return sum(1 for a, b in zip([None] + states, states) if b is state and a is not state)


def engaged_loop(mode: str, periods: int = 100) -> BusLoop:
    loop = BusLoop(cfg_of(mode))
    for _ in range(periods):
        loop.period()
    assert loop.issued[-1].state is GateState.ENGAGED
    return loop


def first_engaged_after(loop: BusLoop, t_s: float) -> float:
    return next(c.t_s for c in loop.issued if c.t_s >= t_s and c.state is GateState.ENGAGED)


@pytest.mark.parametrize('cause', ['speed', 'request'])
@pytest.mark.parametrize('mode', MODES)
def test_no_sensor_fault_re_engages_within_hold_and_two_periods(mode, cause) -> None:
    """A stop (v_x 0.5 m/s for 0.5 s) or a disengage request: every mode, the predictive
    law's observer included, is ENGAGED within hold_s + 2 periods of the cause's end, with
    one DISENGAGED and one recovery, no FAULT, nothing counted."""
    loop = engaged_loop(mode)
    n0 = len(loop.issued)
    if cause == 'request':
        loop.ctl.request_engaged(False)
    for _ in range(50):
        loop.period({TRACTOR_TWIST: 'slow'} if cause == 'speed' else None)
    if cause == 'request':
        loop.ctl.request_engaged(True)
    t_end = T0_S + loop.k * H
    for _ in range(80):
        loop.period()
    bound = loop.ctl.recovery_bound_s(cause)
    assert bound == pytest.approx(P.hold_s + 2 * H)
    assert first_engaged_after(loop, t_end) - t_end <= bound
    states = run_states(loop, n0)
    assert entries(states, GateState.FAULT) == 0, states
    assert entries(states, GateState.DISENGAGED) == 1 and entries(states, GateState.ENGAGED) == 1
    assert loop.ctl.gate.status().counted_faults == 0
    if loop.est is not None:
        assert not any(loop.est.restarts.values()), loop.est.restarts
    loop.assert_contract()
    loop.assert_commands_safe()


@pytest.mark.parametrize('mode', MODES)
def test_repeated_implausible_frames_latch_until_the_engage_service(mode) -> None:
    """Bursts of implausible tractor frames (0.3 s each, 1 s apart): one FAULT and one
    recovery per burst, and the latch_faults-th leaves the gate DISENGAGED, latched, with its
    reason, until an explicit re-engagement."""
    loop = engaged_loop(mode)
    n0 = len(loop.issued)
    for _ in range(P.latch_faults):
        for _ in range(30):
            loop.period({TRACTOR_TWIST: 'absurd'})
        for _ in range(100):
            loop.period()
    states = run_states(loop, n0)
    assert entries(states, GateState.FAULT) == P.latch_faults, states
    assert entries(states, GateState.ENGAGED) == P.latch_faults  # from the start, + 2 recoveries
    assert states[-60:] == [GateState.DISENGAGED] * 60
    st = loop.ctl.gate.status()
    assert st.latched and 'implausible input: tractor_twist' in st.message
    loop.ctl.request_engaged(True)
    t_req = T0_S + loop.k * H
    for _ in range(80):
        loop.period()
    assert first_engaged_after(loop, t_req) - t_req <= loop.ctl.recovery_bound_s('request')
    assert loop.issued[-1].state is GateState.ENGAGED
    loop.assert_contract()
    loop.assert_commands_safe()


def test_predictive_without_tractor_accel_stays_in_fault_naming_it() -> None:
    loop = BusLoop(cfg_of('predictive'))
    for _ in range(300):
        loop.period({TRACTOR_ACCEL: 'missing'})
    assert {c.state for c in loop.issued} == {GateState.FAULT}
    st = loop.ctl.gate.status()
    assert st.stale_channels == (TRACTOR_ACCEL,) and 'the law needs it' in st.message
    assert st.counted_faults == 0
    t_good = T0_S + loop.k * H
    for _ in range(80):
        loop.period()
    assert first_engaged_after(loop, t_good) - t_good <= loop.ctl.recovery_bound_s('sensor')


def with_nis(loop: BusLoop, nis_of_period) -> None:
    """The observer's health average replaced by ``nis_of_period(k)`` (what the sensors would
    give), so the verdict's hysteresis can be driven exactly."""
    import numpy as np

    update = loop.est.stage.update

    def forced(measured, arrived=None):
        est = update(measured, arrived)
        nis = float(nis_of_period(loop.k))
        limit = loop.cfg.observer.health_limit
        return est._replace(nis=np.asarray([nis]), healthy=np.asarray([nis <= limit]))

    loop.est.stage.update = forced


def test_the_observer_verdict_has_hysteresis_and_faults_the_gate_once() -> None:
    """NIS above health_limit (4), then hovering between the clear level (3) and the limit:
    one FAULT naming the inconsistency, no flipping; below the clear level: ENGAGED within
    the bound of the cause (a health window of evidence after a restart of the observer)."""
    loop = engaged_loop('predictive')
    clear = loop.est.clear_level
    assert clear == pytest.approx(P.health_clear_ratio * loop.cfg.observer.health_limit)
    k0, n0 = loop.k, len(loop.issued)
    # 5 above the limit for 0.1 s, then alternating 3.9 / 3.1 for 1 s, then 1
    with_nis(
        loop, lambda k: 5.0 if k < k0 + 10 else (3.9 if k % 2 else 3.1) if k < k0 + 110 else 1.0
    )
    for _ in range(110):
        loop.period()
    states = run_states(loop, n0)
    assert entries(states, GateState.FAULT) == 1 and states[-1] is GateState.FAULT, states
    st = loop.ctl.gate.status()
    assert 'inconsistent' in st.fault_causes and 'observer degraded' in st.message
    assert not st.consistent and st.stale_channels == ()
    t_good = T0_S + loop.k * H
    bound = loop.ctl.recovery_bound_s('inconsistent')
    for _ in range(math.ceil((bound + 0.3) / H)):
        loop.period()
    took = first_engaged_after(loop, t_good) - t_good
    assert loop.ctl.recovery_bound_s('sensor') < took <= bound
    states = run_states(loop, n0)
    assert entries(states, GateState.FAULT) == 1 and entries(states, GateState.ENGAGED) == 1
    assert loop.ctl.gate.status().counted_faults == 1
    assert not any(loop.est.restarts.values())  # its restarts while degraded are not counted


def test_recovery_bounds_per_cause() -> None:
    for mode in MODES:
        ctl = BusLoop(cfg_of(mode)).ctl
        quick = P.hold_s + 2 * H
        assert ctl.recovery_bound_s('speed') == ctl.recovery_bound_s('request') == quick
        sensor = (
            quick if mode in ('none', 'pi', 'sampled') else P.estimate_timeout_s + P.hold_s + 3 * H
        )
        assert ctl.recovery_bound_s('sensor') == pytest.approx(sensor)
        assert (ctl.recovery_bound_s('inconsistent') > sensor) == (mode == 'predictive')
        if mode == 'predictive':  # two health windows (2 s each), the hold, three periods
            assert ctl.recovery_bound_s('inconsistent') == pytest.approx(4.0 + P.hold_s + 3 * H)
    with pytest.raises(ValueError, match="unknown recovery cause 'rain'"):
        ctl.recovery_bound_s('rain')
