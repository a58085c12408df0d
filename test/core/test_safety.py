"""Safety gate between the control law and the by-wire actuators (core/safety.py).

Most tests run on a 64 Hz tick grid (``H = 1/64 s``, within the 50–100 Hz of a tractor bus)
because its times are exact binary fractions: tick ``k`` is at exactly ``k H``, so every
expected transition tick below is computed from the parameters, not observed.
"""

from __future__ import annotations

import itertools
import math
import re
from typing import Any

import pytest
from hypothesis import event, given, settings, strategies as st

from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import (
    Config,
    LimitParams,
    SafetyParams,
    from_mapping,
    load_config,
    parameter_specs,
    with_overrides,
)
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.safety import (
    CHANNEL_VALUES,
    CHANNELS,
    DEG,
    ESTIMATE,
    REASONS,
    GateError,
    GateState,
    Level,
    SafetyGate,
)

H = 1.0 / 64.0
REQUIRED = ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle', 'reference')
GOOD: dict[str, tuple[float, ...]] = {
    'tractor_twist': (2.0, 0.1, 0.05),
    'implement_twist': (2.0, -0.05, 0.04),
    'hitch_angle': (0.01,),
    'road_wheel_angle': (0.02,),
    'reference': (0.09, 0.05, 0.01, -0.02),
    'estimate': (0.01, -0.002, 0.003),
    'tractor_accel': (0.2,),
}
AFS_MAX = 10.0 * DEG
AFS_RATE = 60.0 * DEG
MZ_MAX = 30000.0
MZ_RATE = 3.0e5


def feed(
    gate: SafetyGate,
    t: float,
    skip: tuple[str, ...] = (),
    v_x: float = 2.0,
    channels: tuple[str, ...] = REQUIRED,
) -> None:
    """Report a good sample of every channel in ``channels`` except ``skip`` at ``t``."""
    for ch in channels:
        if ch in skip:
            continue
        values = GOOD[ch]
        if ch == 'tractor_twist':
            values = (v_x,) + values[1:]
        assert gate.observe(ch, values, t), ch


def engage(
    gate: SafetyGate,
    k0: int = 0,
    channels: tuple[str, ...] = REQUIRED,
    afs: float = 1.0,
    mz: float = 1.0e6,
) -> int:
    """Feed good data from tick ``k0`` until the output sits at both magnitude limits.

    Returns the next tick index.
    """
    k = k0
    while True:
        feed(gate, k * H, channels=channels)
        cmd = gate.command(k * H, afs, mz)
        k += 1
        if (
            cmd.state is GateState.ENGAGED
            and abs(cmd.afs_angle_rad) == AFS_MAX
            and abs(cmd.yaw_moment_nm) == MZ_MAX
        ):
            return k
        assert k < k0 + 200, 'never engaged'


def engage_at_rest(gate: SafetyGate) -> int:
    """Feed good data with zero requests until the gate is ENGAGED; return the next tick."""
    k = 0
    while gate.state is not GateState.ENGAGED:
        feed(gate, k * H)
        gate.command(k * H, 0.0, 0.0)
        k += 1
        assert k < 200, 'never engaged'
    return k


# --- parameters ---------------------------------------------------------------------------


def test_defaults_are_the_documented_values() -> None:
    p = SafetyParams()
    assert p.initial_request == 'engaged'
    assert (
        p.tractor_twist_timeout_s,
        p.implement_twist_timeout_s,
        p.hitch_angle_timeout_s,
        p.road_wheel_angle_timeout_s,
        p.estimate_timeout_s,
    ) == (0.2,) * 5
    assert (p.hold_s, p.min_speed_mps, p.speed_hysteresis_mps) == (0.5, 1.0, 0.2)
    assert (p.v_x_min_mps, p.v_x_max_mps, p.v_y_max_mps, p.yaw_rate_max_rps) == (
        -15.0,
        25.0,
        10.0,
        3.0,
    )
    assert (p.hitch_angle_max_deg, p.road_wheel_angle_max_deg) == (80.0, 45.0)
    # The gate's own limits, equal in value to the controller's but a separate record.
    assert p.limits == LimitParams() == Config().controller.limits
    cfg = with_overrides(Config(), {'controller.limits.afs_angle_max_deg': 5.0})
    assert cfg.safety.limits.afs_angle_max_deg == 10.0


def test_shipped_yaml_has_the_safety_section() -> None:
    cfg = load_config(config_path('double_step.yaml'))
    assert cfg.safety == SafetyParams()
    cfg = load_config(
        config_path('double_step.yaml'),
        {'safety.hold_s': 1.5, 'safety.limits.yaw_moment_max_nm': 1e4},
    )
    assert (cfg.safety.hold_s, cfg.safety.limits.yaw_moment_max_nm) == (1.5, 1e4)


def test_safety_parameters_are_declared_with_metadata() -> None:
    specs = {name: (default, meta) for name, default, meta in parameter_specs()}
    default, meta = specs['safety.tractor_twist_timeout_s']
    assert default == 0.2 and meta['unit'] == 's' and meta['lo_open'] and meta['hi'] == 10.0
    assert specs['safety.initial_request'][1]['choices'] == ('engaged', 'disengaged')
    assert specs['safety.limits.afs_rate_max_deg_s'][0] == 60.0
    assert all(
        meta['source'] == 'assumption'
        for name, (_, meta) in specs.items()
        if name.startswith('safety.')
    )


@pytest.mark.parametrize(
    'mapping, message',
    [
        ({'safety': {'hold_s': -1.0}}, r'safety\.hold_s = -1\.0 is outside the allowed range'),
        ({'safety': {'tractor_twist_timeout_s': 0.0}}, r'safety\.tractor_twist_timeout_s = 0\.0'),
        ({'safety': {'initial_request': 'maybe'}}, r"initial_request = 'maybe' is not one of"),
        (
            {'safety': {'limits': {'afs_rate_max_deg_s': 0.0}}},
            r'safety\.limits\.afs_rate_max_deg_s',
        ),
        (
            {'safety': {'min_speed_mps': 20.0, 'speed_hysteresis_mps': 5.0}},
            r'min_speed_mps \+ speed_hysteresis_mps must be below v_x_max_mps',
        ),
    ],
)
def test_bad_safety_parameters_are_refused(mapping: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_mapping(Config, mapping)


# --- start-up and engagement --------------------------------------------------------------


def test_no_data_is_a_fault_naming_every_channel() -> None:
    gate = SafetyGate(SafetyParams())
    cmd = gate.command(0.0, 0.1, 1000.0)
    assert cmd.state is GateState.FAULT
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)
    assert not (cmd.law_output_used or cmd.estimator_active or cmd.reinitialise_estimator)
    s = gate.status()
    assert s.level is Level.ERROR
    assert s.stale_channels == REQUIRED
    assert s.fault_causes == ('stale',)
    for ch in REQUIRED:
        assert f'{ch} (no valid sample yet)' in s.message


def test_engages_only_after_hold_with_estimator_reinitialised_at_its_start() -> None:
    gate = SafetyGate(SafetyParams())  # requested at start, hold 0.5 s
    hold_ticks = 32  # 0.5 s / H
    for k in range(hold_ticks + 3):
        feed(gate, k * H)
        cmd = gate.command(k * H, 0.01, 100.0)
        assert cmd.reinitialise_estimator == (k == 0), k
        assert cmd.estimator_active
        if k < hold_ticks:
            assert cmd.state is GateState.ARMING, k
            assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)
            assert not cmd.law_output_used
            assert gate.status().message.startswith('arming: inputs good for')
        else:
            assert cmd.state is GateState.ENGAGED, k
            assert cmd.law_output_used
    assert gate.status().ticks_engaged == 3


def test_engaged_request_within_limits_passes_through_exactly() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage_at_rest(gate)
    for j in range(50):
        t = (k + j) * H
        feed(gate, t)
        # a smooth request far inside the magnitude and rate limits
        afs, mz = 0.01 * math.sin(t), 2000.0 * math.cos(t) - 2000.0
        cmd = gate.command(t, afs, mz)
        assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (afs, mz)
        assert cmd.law_output_used and not cmd.limited


def test_engaged_output_is_rate_then_magnitude_limited() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage_at_rest(gate)
    afs_prev = mz_prev = 0.0
    for j in range(20):
        feed(gate, (k + j) * H)
        cmd = gate.command((k + j) * H, 1.0, -1.0e6)  # far beyond both limits
        assert cmd.limited
        assert cmd.afs_angle_rad == pytest.approx(min(AFS_MAX, afs_prev + AFS_RATE * H), rel=1e-12)
        assert cmd.yaw_moment_nm == pytest.approx(max(-MZ_MAX, mz_prev - MZ_RATE * H), rel=1e-12)
        afs_prev, mz_prev = cmd.afs_angle_rad, cmd.yaw_moment_nm
    assert (afs_prev, mz_prev) == (AFS_MAX, -MZ_MAX)  # exactly at the limits, not beyond


# --- staleness watchdog -------------------------------------------------------------------


def test_ramp_and_fault_bounds_from_the_limits() -> None:
    gate = SafetyGate(SafetyParams())
    assert gate.ramp_time_s == pytest.approx(max(10.0 / 60.0, 30000.0 / 3.0e5), rel=1e-15)
    assert gate.fault_to_zero_bound_s == pytest.approx(0.2 + 1.0 / 6.0, rel=1e-15)
    p = with_overrides(Config(), {'safety.hitch_angle_timeout_s': 0.5}).safety
    gate = SafetyGate(p)
    assert gate.zero_deadline_s('hitch_angle') == pytest.approx(0.5 + 1.0 / 6.0, rel=1e-15)
    assert gate.zero_deadline_s('road_wheel_angle') == pytest.approx(0.2 + 1.0 / 6.0)
    assert gate.fault_to_zero_bound_s == gate.zero_deadline_s('hitch_angle')
    with pytest.raises(GateError, match=r"'estimate' is not a required channel"):
        gate.zero_deadline_s(ESTIMATE)


@pytest.mark.parametrize('channel', REQUIRED + (ESTIMATE,))
def test_a_stopped_sensor_faults_and_zeroes_the_command_in_time(channel: str) -> None:
    channels = REQUIRED + (ESTIMATE,)
    gate = SafetyGate(SafetyParams(), require_estimate=True)
    k = engage(gate, channels=channels)
    k_c = k  # last sample of `channel`
    bound = gate.zero_deadline_s(channel)
    # Stale when age > 0.2 s: first tick with (k - k_c) H > 0.2, i.e. 13 ticks later.
    first_fault = k_c + 13
    # From the limits, the AFS angle falls 0.9375 deg per tick: zero after ceil(10/0.9375)=11.
    first_zero = first_fault + 10
    prev = (AFS_MAX, MZ_MAX)
    for j in range(k_c, k_c + 40):
        t = j * H
        feed(gate, t, channels=channels, skip=() if j == k_c else (channel,))
        cmd = gate.command(t, 1.0, 1.0e6)
        out = (cmd.afs_angle_rad, cmd.yaw_moment_nm)
        if j < first_fault:
            assert cmd.state is GateState.ENGAGED, j
            assert out == (AFS_MAX, MZ_MAX)
            continue
        assert cmd.state is GateState.FAULT, j
        assert not cmd.law_output_used and not cmd.estimator_active
        n = j - first_fault + 1  # FAULT ticks so far
        assert out[0] == pytest.approx(max(0.0, AFS_MAX - n * AFS_RATE * H), abs=1e-15), j
        assert out[1] == pytest.approx(max(0.0, MZ_MAX - n * MZ_RATE * H), abs=1e-9), j
        assert abs(out[0]) <= abs(prev[0]) and abs(out[1]) <= abs(prev[1])
        assert (out == (0.0, 0.0)) == (j >= first_zero), j
        if t >= k_c * H + bound:
            assert out == (0.0, 0.0)
        prev = out
    assert (first_zero - k_c) * H <= bound  # the grid reaches zero within the bound
    s = gate.status()
    assert s.state is GateState.FAULT and s.level is Level.ERROR
    assert s.stale_channels == (channel,)
    assert re.search(rf'stale input: {channel} \(0\.6\d+ s old, timeout 0\.2 s\)', s.message)


@pytest.mark.parametrize(
    't_start, timeout, n', [(0.0, 0.25, 1), (0.0, 0.2, 25), (1000.0, 0.25, 1), (1000.0, 0.25, 7)]
)
def test_the_fault_bound_is_attained_exactly(t_start: float, timeout: float, n: int) -> None:
    # The worst case of the bound: the last ENGAGED command at exactly t_c + timeout with the
    # output at its limit, then n equal periods ending exactly at the deadline. The output
    # is still non-zero one period before the deadline and exactly zero at it (the first
    # case would leave 4e-14 rad without the 1 ns zero snap, the second 1e-17 rad).
    gate = SafetyGate(from_mapping(SafetyParams, {'hitch_angle_timeout_s': timeout, 'hold_s': 0.0}))
    t = t_start
    while gate.output != (AFS_MAX, MZ_MAX):
        feed(gate, t)
        gate.command(t, 1.0, 1.0e6)
        t += H
    t_c = t
    feed(gate, t_c)
    gate.command(t_c, 1.0, 1.0e6)
    t_last = t_c + timeout
    feed(gate, t_last, skip=('hitch_angle',))
    cmd = gate.command(t_last, 1.0, 1.0e6)
    assert cmd.state is GateState.ENGAGED  # age == timeout: still fresh
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (AFS_MAX, MZ_MAX)
    deadline = t_c + gate.zero_deadline_s('hitch_angle')
    assert gate.ramp_time_s == pytest.approx(1.0 / 6.0)  # the AFS ramp, the longer one
    for i in range(1, n + 1):
        t_i = t_last + (deadline - t_last) * i / n if i < n else deadline
        feed(gate, t_i, skip=('hitch_angle',))
        cmd = gate.command(t_i, 1.0, 1.0e6)
        assert cmd.state is GateState.FAULT
        if i < n:
            assert cmd.afs_angle_rad == pytest.approx(AFS_MAX * (n - i) / n, rel=1e-9)
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)


def test_just_before_the_deadline_the_command_is_not_yet_zero() -> None:
    gate = SafetyGate(from_mapping(SafetyParams, {'hitch_angle_timeout_s': 0.25, 'hold_s': 0.0}))
    k = engage(gate)
    t_c = k * H
    feed(gate, t_c)
    gate.command(t_c, 1.0, 1.0e6)
    feed(gate, t_c + 0.25, skip=('hitch_angle',))
    assert gate.command(t_c + 0.25, 1.0, 1.0e6).state is GateState.ENGAGED
    t_before = t_c + gate.zero_deadline_s('hitch_angle') - 1e-3
    cmd = gate.command(t_before, 1.0, 1.0e6)
    assert cmd.state is GateState.FAULT
    assert cmd.afs_angle_rad == pytest.approx(AFS_RATE * 1e-3, rel=1e-6)
    assert cmd.yaw_moment_nm == 0.0  # its ramp (0.1 s) is the shorter one


def test_recovery_needs_the_hold_and_reinitialises_the_estimator() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    for j in range(k, k + 40):  # hitch angle lost long enough to fault and reach zero
        feed(gate, j * H, skip=('hitch_angle',))
        gate.command(j * H, 1.0, 1.0e6)
    assert gate.state is GateState.FAULT and gate.output == (0.0, 0.0)
    k_r = k + 40
    for j in range(k_r, k_r + 40):
        feed(gate, j * H)
        cmd = gate.command(j * H, 1.0, 1.0e6)
        assert cmd.reinitialise_estimator == (j == k_r), j
        assert cmd.estimator_active
        if j < k_r + 32:  # hold 0.5 s = 32 ticks
            assert cmd.state is GateState.ARMING, j
            assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)
            assert gate.status().level is Level.OK
        else:
            assert cmd.state is GateState.ENGAGED, j
            n = j - (k_r + 32) + 1
            assert cmd.afs_angle_rad == pytest.approx(min(AFS_MAX, n * AFS_RATE * H), rel=1e-12)


def test_a_stale_fault_during_arming_restarts_the_hold() -> None:
    gate = SafetyGate(SafetyParams())
    for k in range(20):
        feed(gate, k * H)
        assert gate.command(k * H, 0.0, 0.0).state is GateState.ARMING
    for k in range(20, 40):  # road-wheel angle lost: stale at 20 + 13 ticks
        feed(gate, k * H, skip=('road_wheel_angle',))
        gate.command(k * H, 0.0, 0.0)
    assert gate.state is GateState.FAULT
    for k in range(40, 40 + 32):
        feed(gate, k * H)
        cmd = gate.command(k * H, 0.0, 0.0)
        assert cmd.state is GateState.ARMING and cmd.reinitialise_estimator == (k == 40)
    feed(gate, 72 * H)
    assert gate.command(72 * H, 0.0, 0.0).state is GateState.ENGAGED


def test_sample_from_the_future_is_not_fresh() -> None:
    # Clocks disagree (sample stamped after the command): freshness unknown, so stale.
    gate = SafetyGate(SafetyParams())
    feed(gate, 0.0)
    feed(gate, 5.0, skip=('tractor_twist', 'implement_twist', 'road_wheel_angle', 'reference'))
    cmd = gate.command(0.0, 0.0, 0.0)
    assert cmd.state is GateState.FAULT
    assert gate.status().stale_channels == ('hitch_angle',)


def test_estimate_is_required_only_where_the_law_uses_it() -> None:
    hosm = SafetyGate.from_config(with_overrides(Config(), {'controller.mode': 'hosm'}))
    sampled = SafetyGate.from_config(with_overrides(Config(), {'controller.mode': 'sampled'}))
    assert hosm.required == REQUIRED + (ESTIMATE,)
    assert sampled.required == REQUIRED
    for gate in (hosm, sampled):
        feed(gate, 0.0)
        gate.command(0.0, 0.0, 0.0)
    assert hosm.state is GateState.FAULT and hosm.status().stale_channels == (ESTIMATE,)
    assert sampled.state is GateState.ARMING
    assert not sampled.observe(ESTIMATE, (math.nan, 0.0, 0.0), 0.0)  # still checked and counted
    assert sampled.status().rejected[ESTIMATE]['non_finite'] == 1


# --- plausibility of samples --------------------------------------------------------------


def _bad_samples() -> list[tuple[str, tuple[Any, ...], str]]:
    cases: list[tuple[str, tuple[Any, ...], str]] = []
    absurd = {
        'v_x_mps': (30.0, -16.0),
        'v_y_mps': (10.5, -11.0),
        'yaw_rate_rps': (3.2, -4.0),
        'hitch_angle_rad': (81.0 * DEG, -90.0 * DEG),
        'road_wheel_angle_rad': (46.0 * DEG, -1e9),
        'chi2_y_mps2': (25.0, -1e300),
        'chi2_z_rps2': (20.5, -30.0),
        'chi2_i_rps2': (20.5, -30.0),
        'v_y_ref_mps': (10.5, -11.0),
        'yaw_rate_ref_rps': (3.2, -4.0),
        'v_y_ref_rate_mps2': (25.0, -1e300),
        'yaw_rate_ref_rate_rps2': (20.5, -30.0),
        'a_y_mps2': (30.5, -1e9),
    }
    for ch in CHANNELS:
        good = GOOD[ch]
        for i, name in enumerate(CHANNEL_VALUES[ch]):
            for bad in (math.nan, math.inf, -math.inf, 10**400):
                cases.append((ch, good[:i] + (bad,) + good[i + 1 :], 'non_finite'))
            for bad in absurd[name]:
                cases.append((ch, good[:i] + (bad,) + good[i + 1 :], 'out_of_range'))
        cases.append((ch, good + (0.0,), 'malformed'))
        cases.append((ch, good[:-1] + ('1.0',), 'malformed'))
        cases.append((ch, good[:-1] + (None,), 'malformed'))
        cases.append((ch, good[:-1] + (True,), 'malformed'))
    cases.append(('tractor_twist', (), 'malformed'))
    return cases


@pytest.mark.parametrize('channel, values, reason', _bad_samples())
def test_bad_sample_is_rejected_and_counted(
    channel: str, values: tuple[Any, ...], reason: str
) -> None:
    gate = SafetyGate(SafetyParams(), require_estimate=True)
    assert gate.observe(channel, GOOD[channel], 1.0)
    assert not gate.observe(channel, values, 1.01)
    assert gate.last_sample(channel) == (GOOD[channel], 1.0)  # the bad sample is not used
    s = gate.status()
    assert s.accepted[channel] == 1
    for ch in CHANNELS:
        for r in REASONS:
            assert s.rejected[ch][r] == (1 if (ch, r) == (channel, reason) else 0), (ch, r)


@pytest.mark.parametrize('t', [math.nan, math.inf, -math.inf, 10**400, '1.0', None])
def test_sample_with_bad_time_is_rejected(t: Any) -> None:
    gate = SafetyGate(SafetyParams())
    assert not gate.observe('hitch_angle', 0.0, t)
    assert gate.last_sample('hitch_angle') is None
    assert gate.status().rejected['hitch_angle']['bad_time'] == 1


def test_plausible_range_ends_are_accepted() -> None:
    gate = SafetyGate(SafetyParams(), require_estimate=True)
    ends: dict[str, list[tuple[float, ...]]] = {
        'tractor_twist': [(-15.0, 10.0, 3.0), (25.0, -10.0, -3.0)],
        'implement_twist': [(-15.0, 10.0, -3.0), (25.0, -10.0, 3.0)],
        'hitch_angle': [(80.0 * DEG,), (-80.0 * DEG,)],
        'road_wheel_angle': [(45.0 * DEG,), (-45.0 * DEG,)],
        'estimate': [(20.0, 20.0, 20.0), (-20.0, -20.0, -20.0)],
    }
    for ch, samples in ends.items():
        for values in samples:
            assert gate.observe(ch, values, 0.0), (ch, values)
            beyond = tuple(math.nextafter(v, math.copysign(math.inf, v)) for v in values)
            assert not gate.observe(ch, beyond, 0.0), (ch, beyond)
    # a scalar is accepted for one-value channels, as is any real-number type
    assert gate.observe('hitch_angle', 0.1, 0.0) and gate.observe('hitch_angle', [0], 0.0)


def test_rejected_samples_do_not_keep_a_channel_fresh() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    states = []
    for j in range(k, k + 20):
        feed(gate, j * H, skip=('implement_twist',))
        assert not gate.observe('implement_twist', (2.0, math.nan, 0.0), j * H)
        states.append(gate.command(j * H, 1.0, 1.0e6).state)
        if j < k + 12:
            # rejected samples within the timeout: still engaged, but reported as WARN
            assert gate.status().level is Level.WARN
            assert 'rejected input samples recently' in gate.status().message
    # last accepted sample at tick k - 1: stale when (j - k + 1) H > 0.2, i.e. j >= k + 12
    assert states == [GateState.ENGAGED] * 12 + [GateState.FAULT] * 8
    assert gate.status().rejected['implement_twist']['non_finite'] == 20


def test_warn_clears_one_timeout_after_the_last_rejection() -> None:
    gate = SafetyGate(SafetyParams())
    gate.observe('hitch_angle', 2.0, 0.0)  # 115 deg: out of range
    for k in range(30):
        feed(gate, k * H)
        gate.command(k * H, 0.0, 0.0)
        assert gate.status().level is (Level.WARN if k * H <= 0.2 else Level.OK), k


# --- speed threshold ----------------------------------------------------------------------


def test_low_speed_disengages_with_hysteresis_and_reinitialises_on_reentry() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    speeds = [0.99] * 12 + [1.15] * 5 + [1.2] * 40
    prev = gate.output
    entered = None
    for j, v_x in enumerate(speeds):
        t = (k + j) * H
        feed(gate, t, v_x=v_x)
        cmd = gate.command(t, 1.0, 1.0e6)
        if v_x < 1.2:
            # below the threshold, and in the hysteresis band after it
            assert cmd.state is GateState.DISENGAGED, (j, v_x)
            assert not cmd.estimator_active and not cmd.law_output_used
            assert gate.status().level is Level.OK
            assert cmd.afs_angle_rad == pytest.approx(max(0.0, prev[0] - AFS_RATE * H), abs=1e-15)
            assert gate.status().message == (
                'disengaged: v_x %.2f m/s outside the validated range, engages at 1.20 to '
                '24.80 m/s' % v_x
            )
        else:
            if entered is None:
                entered = j
                assert cmd.reinitialise_estimator
            else:
                assert not cmd.reinitialise_estimator
            expected = GateState.ENGAGED if j - entered >= 32 else GateState.ARMING
            assert cmd.state is expected, j
        prev = (cmd.afs_angle_rad, cmd.yaw_moment_nm)
    assert entered == 17


def test_reversing_disengages() -> None:
    # The law's model assumes forward travel: the speed condition is on signed v_x.
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    feed(gate, k * H, v_x=-3.0)
    assert gate.command(k * H, 1.0, 1.0e6).state is GateState.DISENGAGED
    assert gate.status().message == (
        'disengaged: v_x -3.00 m/s outside the validated range, engages at 1.20 to 24.80 m/s'
    )


def test_high_speed_disengages_with_hysteresis() -> None:
    # Above the top of the validated speed range the law is not used; back inside the range
    # by the hysteresis it arms again.
    gate = SafetyGate(SafetyParams(max_speed_mps=12.0))
    k = engage(gate)
    states = []
    for j, v_x in enumerate([11.9] * 3 + [12.1] * 3 + [11.9] * 3 + [11.7] * 3):
        t = (k + j) * H
        feed(gate, t, v_x=v_x)
        states.append(gate.command(t, 1.0, 1.0e6).state)
    assert states[:3] == [GateState.ENGAGED] * 3
    assert states[3:9] == [GateState.DISENGAGED] * 6  # above, then inside the hysteresis band
    assert states[9:] == [GateState.ARMING] * 3
    assert gate.status().message.startswith('arming')
    with pytest.raises(ConfigError, match='the validated speed range is empty'):
        SafetyParams(min_speed_mps=5.0, max_speed_mps=5.3)


@pytest.mark.parametrize('v_x', [-3.0, 0.0, 0.5])
def test_reversing_or_standing_never_engages(v_x: float) -> None:
    gate = SafetyGate(SafetyParams())
    for k in range(100):
        feed(gate, k * H, v_x=v_x)
        cmd = gate.command(k * H, 0.1, 1000.0)
        assert cmd.state is GateState.DISENGAGED
        assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)


def test_low_speed_below_hysteresis_band_at_start_waits_for_the_upper_threshold() -> None:
    gate = SafetyGate(SafetyParams())
    feed(gate, 0.0, v_x=1.1)  # above min_speed but below min_speed + hysteresis
    assert gate.command(0.0, 0.0, 0.0).state is GateState.DISENGAGED
    feed(gate, H, v_x=1.2)
    assert gate.command(H, 0.0, 0.0).state is GateState.ARMING


# --- engagement request (SetBool) ---------------------------------------------------------


def test_disengage_request_ramps_to_zero_and_engage_request_rearms() -> None:
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    t_0 = (k - 1) * H  # last ENGAGED command
    assert gate.request_engaged(False) == 'disengagement requested: corrections ramp to zero'
    for j in range(k, k + 12):
        feed(gate, j * H)
        cmd = gate.command(j * H, 1.0, 1.0e6)
        assert cmd.state is GateState.DISENGAGED and not cmd.estimator_active
        # 11 ticks of 0.9375 deg cover 10 deg, within the documented ramp time
        assert (cmd.afs_angle_rad == 0.0) == (j >= k + 10), j
        if j * H >= t_0 + gate.ramp_time_s:
            assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0)
    s = gate.status()
    assert (s.level, s.message, s.requested) == (Level.OK, 'disengaged: not requested', False)
    message = gate.request_engaged(True)
    assert message.startswith('engagement requested: engages after every condition holds for 0.5 s')
    k += 12
    feed(gate, k * H)
    cmd = gate.command(k * H, 1.0, 1.0e6)
    assert cmd.state is GateState.ARMING and cmd.reinitialise_estimator


def test_a_dead_sensor_is_an_error_even_when_disengaged() -> None:
    gate = SafetyGate(SafetyParams(initial_request='disengaged'))
    feed(gate, 0.0)
    assert gate.command(0.0, 0.0, 0.0).state is GateState.DISENGAGED
    feed(gate, 0.5, skip=('road_wheel_angle',))
    assert gate.command(0.5, 0.0, 0.0).state is GateState.FAULT
    assert gate.status().level is Level.ERROR
    assert gate.status().stale_channels == ('road_wheel_angle',)


def test_initially_disengaged_gate_waits_for_the_request() -> None:
    gate = SafetyGate(SafetyParams(initial_request='disengaged'))
    for k in range(100):
        feed(gate, k * H)
        assert gate.command(k * H, 0.1, 1000.0).state is GateState.DISENGAGED
    gate.request_engaged(True)
    for k in range(100, 133):
        feed(gate, k * H)
        cmd = gate.command(k * H, 0.1, 1000.0)
        assert cmd.state is (GateState.ENGAGED if k == 132 else GateState.ARMING), k


# --- faults of the law and of the clock ---------------------------------------------------


@pytest.mark.parametrize(
    'afs, mz',
    [(math.nan, 0.0), (0.0, math.inf), (-math.inf, math.nan), (None, 0.0), (0.0, 10**400)],
)
def test_non_finite_law_request_is_a_fault(afs: Any, mz: Any) -> None:
    gate = SafetyGate(SafetyParams())
    k = engage(gate)
    feed(gate, k * H)
    cmd = gate.command(k * H, afs, mz)
    assert cmd.state is GateState.FAULT and not cmd.law_output_used
    assert cmd.afs_angle_rad == pytest.approx(AFS_MAX - AFS_RATE * H, rel=1e-12)
    assert cmd.yaw_moment_nm == pytest.approx(MZ_MAX - MZ_RATE * H, rel=1e-12)
    s = gate.status()
    assert (s.law_faults, s.fault_causes, s.level) == (1, ('law_fault',), Level.ERROR)
    assert 'control law request not finite' in s.message
    feed(gate, (k + 1) * H)
    cmd = gate.command((k + 1) * H, 1.0, 1.0e6)
    assert cmd.state is GateState.ARMING and cmd.reinitialise_estimator


def test_command_time_not_advancing_means_no_motion() -> None:
    gate = SafetyGate(SafetyParams())
    k = 0
    while gate.state is not GateState.ENGAGED or gate.output != (0.05, 1000.0):
        feed(gate, k * H)
        gate.command(k * H, 0.05, 1000.0)
        k += 1
    held = gate.output
    t = (k - 1) * H
    cmd = gate.command(t, -1.0, -1e6)  # dt = 0: same time again
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == held
    assert cmd.state is GateState.ENGAGED  # dt = 0 is not a clock fault
    cmd = gate.command(t - 0.5, -1.0, -1e6)  # backwards
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == held
    assert cmd.state is GateState.FAULT and gate.status().fault_causes[-1] == 'clock_fault'
    cmd = gate.command(math.nan, -1.0, -1e6)
    assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == held and cmd.state is GateState.FAULT
    s = gate.status()
    assert s.clock_faults == 2
    assert 'command time not finite or earlier than the previous one' in s.message
    # The backward time re-synchronised the gate: the next dt counts from t - 0.5.
    cmd = gate.command(t - 0.5 + H, -1.0, -1e6)
    assert cmd.afs_angle_rad == pytest.approx(held[0] - AFS_RATE * H, rel=1e-12)


def test_unknown_channel_is_a_clear_error() -> None:
    gate = SafetyGate(SafetyParams())
    with pytest.raises(
        GateError,
        match=r"unknown safety-gate channel 'gps'; known: "
        r'tractor_twist, implement_twist',
    ):
        gate.observe('gps', (1.0,), 0.0)
    with pytest.raises(GateError, match=r"unknown safety-gate channel 'imu'"):
        gate.last_sample('imu')


# --- diagnostics --------------------------------------------------------------------------


def test_status_key_values_are_strings_with_a_fixed_key_set() -> None:
    gate = SafetyGate(SafetyParams())
    gate.command(0.0, 0.0, 0.0)
    keys_fault = [k for k, _ in gate.status().as_key_values()]
    gate.observe('hitch_angle', math.nan, 0.01)
    k = engage(gate, k0=1)
    kv = gate.status().as_key_values()
    assert [key for key, _ in kv] == keys_fault
    assert all(isinstance(key, str) and isinstance(value, str) for key, value in kv)
    d = dict(kv)
    assert (d['state'], d['level'], d['message'], d['requested']) == (
        'ENGAGED',
        'OK',
        'engaged',
        'true',
    )
    assert d['hitch_angle.rejected.non_finite'] == '1'
    assert d['hitch_angle.accepted'] == str(k - 1)
    assert d['estimate.age_s'] == 'never'
    assert d['tractor_twist.age_s'] == '0.000000'
    assert d['ticks_engaged'] == str(gate.status().ticks_engaged)
    assert int(d['ticks_engaged']) > 0
    assert len(kv) == 15 + len(CHANNELS) * (2 + len(REASONS))


def test_level_values_are_those_of_diagnostic_status() -> None:
    # diagnostic_msgs/DiagnosticStatus: OK=0, WARN=1, ERROR=2
    assert (Level.OK, Level.WARN, Level.ERROR) == (0, 1, 2)


# --- properties ---------------------------------------------------------------------------

ANY_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0]),
    st.floats(-30.0, 30.0),
)
PLAUSIBLE = st.floats(-2.0, 3.0)
VALUE = st.one_of(PLAUSIBLE, PLAUSIBLE, PLAUSIBLE, ANY_FLOAT)
DT = st.one_of(
    st.floats(0.0, 0.05),
    st.floats(0.0, 0.05),
    st.floats(0.0, 0.05),
    st.floats(-1.0, 0.0),
    st.floats(0.05, 2.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300]),
)
OBSERVE = st.tuples(
    st.just('observe'), st.sampled_from(CHANNELS), st.lists(VALUE, min_size=0, max_size=4), DT
)
COMMAND = st.tuples(
    st.just('command'),
    st.one_of(st.floats(-0.5, 0.5), ANY_FLOAT),
    st.one_of(st.floats(-5e4, 5e4), ANY_FLOAT),
    DT,
)
REQUEST = st.tuples(st.just('request'), st.booleans())
GATE_PARAMS = st.fixed_dictionaries(
    {
        'hold_s': st.sampled_from([0.0, 0.02, 0.5]),
        'tractor_twist_timeout_s': st.floats(0.01, 0.5),
        'hitch_angle_timeout_s': st.floats(0.01, 0.5),
        'min_speed_mps': st.floats(0.1, 2.0),
        'initial_request': st.sampled_from(['engaged', 'disengaged']),
        'limits': st.fixed_dictionaries(
            {
                'afs_angle_max_deg': st.floats(0.5, 45.0),
                'afs_rate_max_deg_s': st.floats(1.0, 500.0),
                'yaw_moment_max_nm': st.floats(100.0, 1e5),
                'yaw_moment_rate_max_nm_s': st.floats(1e3, 1e7),
            }
        ),
    }
)


def _advance(clock: float, dt: float) -> tuple[float, float]:
    """``(new clock, time of the operation)``: a moderate finite ``dt`` advances the clock
    (backwards too); anything else is used as an arbitrary absolute time."""
    if math.isfinite(dt) and abs(dt) < 1e3:
        return clock + dt, clock + dt
    return clock, dt


class _Checker:
    """Drives a gate and checks every command against the gate's contract."""

    def __init__(self, p: SafetyParams, require_estimate: bool) -> None:
        self.gate = SafetyGate(p, require_estimate=require_estimate)
        self.limits = (
            (p.limits.afs_angle_max_deg * DEG, p.limits.afs_rate_max_deg_s * DEG),
            (p.limits.yaw_moment_max_nm, p.limits.yaw_moment_rate_max_nm_s),
        )
        self.clock = 0.0
        self.t_ref: float | None = None  # last finite command time
        self.prev = (0.0, 0.0)
        self.requested = p.initial_request == 'engaged'
        self.ever_accepted: set[str] = set()

    def request(self, engaged: bool) -> None:
        assert isinstance(self.gate.request_engaged(engaged), str)
        self.requested = engaged

    def observe(self, channel: str, values: Any, dt: float) -> None:
        self.clock, t = _advance(self.clock, dt)
        self.observe_at(channel, values, t)

    def observe_at(self, channel: str, values: Any, t: float) -> None:
        if self.gate.observe(channel, values, t):
            self.ever_accepted.add(channel)

    def command(self, afs: Any, mz: Any, dt: float) -> None:
        self.clock, t = _advance(self.clock, dt)
        self.command_at(afs, mz, t)

    def command_at(self, afs: Any, mz: Any, t: float) -> None:
        gate = self.gate
        cmd = gate.command(t, afs, mz)
        out = (cmd.afs_angle_rad, cmd.yaw_moment_nm)
        elapsed = t - self.t_ref if math.isfinite(t) and self.t_ref is not None else 0.0
        elapsed = max(elapsed, 0.0)
        for i, (max_abs, rate) in enumerate(self.limits):
            assert math.isfinite(out[i]) and abs(out[i]) <= max_abs
            moved = abs(out[i] - self.prev[i])
            if elapsed == 0.0:
                assert moved == 0.0
            else:
                # rounding of the difference itself, and the documented 1 ns zero snap
                assert moved <= rate * (elapsed + 1e-9) * (1 + 1e-12), (i, moved, elapsed)
            if cmd.state is not GateState.ENGAGED:
                assert abs(out[i]) <= abs(self.prev[i]) and out[i] * self.prev[i] >= 0.0
        event(f'reached {cmd.state.value}')  # shown by --hypothesis-show-statistics
        if cmd.limited:
            event('limited while engaged')
        assert cmd.law_output_used == (cmd.state is GateState.ENGAGED)
        assert cmd.estimator_active == (cmd.state in (GateState.ARMING, GateState.ENGAGED))
        if cmd.state is GateState.ENGAGED:
            assert self.requested and math.isfinite(t)
            assert all(isinstance(v, float) and math.isfinite(v) for v in (afs, mz))
            assert self.ever_accepted >= set(gate.required)
        status = gate.status()
        assert (status.level is Level.ERROR) == (cmd.state is GateState.FAULT)
        assert all(isinstance(k, str) and isinstance(v, str) for k, v in status.as_key_values())
        if math.isfinite(t):
            self.t_ref = t
        self.prev = out


@settings(max_examples=300, deadline=None)
@given(
    params=GATE_PARAMS,
    require_estimate=st.booleans(),
    ops=st.lists(st.one_of(OBSERVE, OBSERVE, OBSERVE, COMMAND, COMMAND, REQUEST), max_size=120),
)
def test_arbitrary_calls_never_break_the_output_contract(
    params: dict[str, Any], require_estimate: bool, ops: list[tuple[Any, ...]]
) -> None:
    # Any sequence of observations (NaN, inf, huge, wrong length, missing channels), law
    # requests, times (negative steps, NaN, inf) and engagement requests.
    check = _Checker(from_mapping(SafetyParams, params), require_estimate)
    for op in ops:
        if op[0] == 'request':
            check.request(op[1])
        elif op[0] == 'observe':
            check.observe(op[1], op[2], op[3])
        else:
            check.command(op[1], op[2], op[3])


EVENT = st.one_of(
    st.tuples(st.just('skip'), st.sampled_from(CHANNELS)),
    st.tuples(st.just('garbage'), st.sampled_from(CHANNELS), st.lists(VALUE, max_size=4)),
    st.tuples(st.just('dt'), DT),
    st.tuples(st.just('law'), ANY_FLOAT, ANY_FLOAT),
    st.tuples(st.just('request'), st.booleans()),
    st.tuples(st.just('speed'), st.floats(-16.0, 26.0)),
    OBSERVE,
    COMMAND,
)


@settings(max_examples=300, deadline=None)
@given(
    params=GATE_PARAMS,
    require_estimate=st.booleans(),
    n_ticks=st.integers(0, 150),
    period_s=st.floats(0.005, 0.03),
    v_x_mps=st.one_of(st.floats(1.5, 4.0), st.floats(1.5, 4.0), st.floats(-1.0, 4.0)),
    amplitude=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1e5)),
    events=st.lists(st.tuples(st.integers(0, 149), EVENT), max_size=25),
)
def test_bus_ticks_with_faults_never_break_the_output_contract(
    params: dict[str, Any],
    require_estimate: bool,
    n_ticks: int,
    period_s: float,
    v_x_mps: float,
    amplitude: tuple[float, float],
    events: list[tuple[int, tuple[Any, ...]]],
) -> None:
    # A steady bus (so every state is reached) with faults injected at random ticks: missing
    # or garbage samples, clock steps, non-finite law requests, requests, speed changes.
    check = _Checker(from_mapping(SafetyParams, params), require_estimate)
    at: dict[int, list[tuple[Any, ...]]] = {}
    for k, ev in events:
        at.setdefault(k, []).append(ev)
    for k in range(n_ticks):
        evs = at.get(k, [])
        dt = period_s
        afs = amplitude[0] * math.sin(0.3 * k)
        mz = amplitude[1] * math.cos(0.2 * k)
        skip = {ev[1] for ev in evs if ev[0] in ('skip', 'garbage')}
        for ev in evs:
            if ev[0] == 'dt':
                dt = ev[1]
            elif ev[0] == 'law':
                afs, mz = ev[1], ev[2]
            elif ev[0] == 'request':
                check.request(ev[1])
            elif ev[0] == 'speed':
                v_x_mps = ev[1]
        check.clock, t = _advance(check.clock, dt)
        for ch in CHANNELS:
            if ch not in skip:
                values = (v_x_mps,) + GOOD[ch][1:] if ch == 'tractor_twist' else GOOD[ch]
                check.observe_at(ch, values, t)
        for ev in evs:
            if ev[0] == 'garbage':
                check.observe_at(ev[1], ev[2], t)
            elif ev[0] == 'observe':
                check.observe(ev[1], ev[2], ev[3])
            elif ev[0] == 'command':
                check.command(ev[1], ev[2], ev[3])
        check.command_at(afs, mz, t)


RAMP_LIMITS = st.tuples(
    st.floats(0.5, 45.0), st.floats(0.01, 1.0), st.floats(100.0, 1e5), st.floats(0.01, 1.0)
)


@settings(max_examples=200, deadline=None)
@given(
    params=GATE_PARAMS,
    limits=RAMP_LIMITS,
    channel=st.sampled_from(REQUIRED),
    periods=st.lists(st.floats(0.005, 0.05), min_size=1, max_size=20),
    requests=st.tuples(st.floats(-1.0, 1.0), st.floats(-1e6, 1e6)),
    engaged_ticks=st.integers(0, 60),
    t_start=st.sampled_from([0.0, 1234.5678, 86400.0 * 30 + 0.3]),
)
def test_stopped_sensor_gives_zero_by_the_deadline_for_any_cadence(
    params: dict[str, Any],
    limits: tuple[float, float, float, float],
    channel: str,
    periods: list[float],
    requests: tuple[float, float],
    engaged_ticks: int,
    t_start: float,
) -> None:
    # Includes a command exactly at the deadline, and clocks a month after their origin
    # (where a time's rounding, ulp(t) = 5e-10 s, exceeds a ramp's rounding).
    afs_max, afs_ramp, mz_max, mz_ramp = limits
    p = from_mapping(
        SafetyParams,
        {
            **params,
            'initial_request': 'engaged',
            'limits': {
                'afs_angle_max_deg': afs_max,
                'afs_rate_max_deg_s': afs_max / afs_ramp,
                'yaw_moment_max_nm': mz_max,
                'yaw_moment_rate_max_nm_s': mz_max / mz_ramp,
            },
        },
    )
    gate = SafetyGate(p)
    t = t_start
    for _ in range(engaged_ticks):  # run with every channel fresh, possibly engaging
        feed(gate, t)
        gate.command(t, *requests)
        t += 0.01
    feed(gate, t)
    t_c = t  # last sample of `channel`
    deadline = t_c + gate.zero_deadline_s(channel)
    zeros = 0
    for dt in itertools.cycle(periods):
        t = deadline if t < deadline < t + dt else t + dt
        feed(gate, t, skip=(channel,))
        cmd = gate.command(t, *requests)
        if t - t_c > gate.timeouts_s[channel]:
            assert cmd.state is GateState.FAULT
        if t >= deadline:
            assert (cmd.afs_angle_rad, cmd.yaw_moment_nm) == (0.0, 0.0), (t, deadline)
            zeros += 1
            if zeros == 3:
                break
