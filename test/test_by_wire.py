"""By-wire operation: fault injection against the reference, estimator and controller nodes.

A fake tractor bus in the test process (by_wire_tools.FakeTractor) feeds the by-wire inputs
at 100 Hz and records the commands, their stamped mirror (controller/command_stamped: the
gate's time of each command), /diagnostics and the estimator's χ₁, while the nodes run in
their own processes with config/by_wire.yaml.

Deadlines: the gate's bounds are exact on the controller's clock (proven clock-free in
test/core/test_safety.py and test/core/test_by_wire_stages.py). Here each bound gets the
slack the machine adds to it, *measured in the same run* (by_wire_tools.Jitter): the largest
delivery latency of a command (stamp to arrival; it also bounds how late an input reaches the
controller) plus the largest lateness of the controller's command period. The rate limit is
checked on the commands' own stamps, with a floating-point tolerance only.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip('rclpy')

from by_wire_tools import (
    GOOD,
    FakeTractor,
    StallMeter,  # noqa: E402
    Stamped,
    assert_mirror_matches_bus,
    assert_rate_limited,
    jitter_of,
    start_patched_node,
)
from graph_tools import assert_no_orphans, graph_env, start_node, stop  # noqa: E402

from tractor_hosm_ros.bag import io as bag_io  # noqa: E402
from tractor_hosm_ros.core.by_wire import WATCHDOG_PERIODS, ByWireController  # noqa: E402
from tractor_hosm_ros.core.control import Controller  # noqa: E402
from tractor_hosm_ros.core.params import load_config, with_overrides  # noqa: E402
from tractor_hosm_ros.core.plant import PlantModel  # noqa: E402
from tractor_hosm_ros.core.reference import ReferenceModel  # noqa: E402
from tractor_hosm_ros.core.resources import config_path  # noqa: E402
from tractor_hosm_ros.core.safety import InputCheck, SafetyGate  # noqa: E402
from tractor_hosm_ros.core.scenarios import resolve  # noqa: E402
from tractor_hosm_ros.core.simulate import (
    metrics as simulate_metrics,  # noqa: E402
    simulate,  # noqa: E402
)

# Every test starts the by-wire nodes in their own processes and engages them: slow.
pytestmark = pytest.mark.slow

CONFIG = config_path('by_wire.yaml')
# The shipped by-wire file with the sampled law: the fake tractor stands still, which the
# predictive law's observer rightly reports as sensors inconsistent with its model (it gets
# its own tests on the stand-in tractor below and in test/core/test_by_wire_stages.py).
CFG = with_overrides(load_config(CONFIG), {'controller.mode': 'sampled'})
GATE = SafetyGate.from_config(CFG)
PERIOD_S = CFG.controller.period_s
AFS_MAX = math.radians(CFG.safety.limits.afs_angle_max_deg)
AFS_RATE = math.radians(CFG.safety.limits.afs_rate_max_deg_s)
MZ_MAX = CFG.safety.limits.yaw_moment_max_nm
MZ_RATE = CFG.safety.limits.yaw_moment_rate_max_nm_s
CHANNELS = ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle')
LIMITS = (AFS_RATE, MZ_RATE, AFS_MAX, MZ_MAX)
# The driver's angle of the fake tractor (which stands still): with 0.05 rad the sampled law
# drives both commands to their limits; the paper law (hosm) does too at 0.01 rad, where its
# estimate stays plausible (at 0.05 rad it runs away from a tractor that does not follow,
# which the rejected-estimate test uses).
WHEEL_RAD = {'sampled': 0.05, 'hosm': 0.01}
CHECK = InputCheck(CFG.safety)


def cfg_of(mode: str):
    return with_overrides(CFG, {'controller.mode': mode})


def recovery_bound_s(mode: str) -> float:
    cfg = cfg_of(mode)
    v_x = cfg.scenario.v_x_mps
    law = Controller(
        cfg.controller,
        PlantModel(cfg.vehicle, v_x),
        ReferenceModel(cfg.vehicle, cfg.reference, v_x),
    )
    return ByWireController(cfg, law).recovery_bound_s()


def by_wire_nodes(
    env, tmp_path, mode: str = 'sampled', estimator: bool = False, patch: str | None = None
):
    names = ['reference_node'] + (['estimator_node'] if estimator else []) + ['controller_node']
    args = ('--params-file', str(CONFIG), '-p', f'controller.mode:={mode}')
    nodes = {}
    for n in names:
        log = tmp_path / f'{n}.log'
        if patch is not None and n == 'controller_node':
            nodes[n] = start_patched_node(patch, n, *args, env=env, log=log)
        else:
            nodes[n] = start_node(n, *args, env=env, log=log)
    return nodes


@pytest.fixture
def bus_and_nodes(tmp_path, request):
    """The by-wire nodes (sampled law unless the test is parametrised with ``mode``) and
    the fake tractor."""
    mode = getattr(request, 'param', None) or 'sampled'
    env = graph_env()
    nodes = by_wire_nodes(env, tmp_path, mode=mode, estimator=mode == 'hosm')
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']), road_wheel_rad=WHEEL_RAD[mode])
    bus.mode_name = mode
    try:
        yield bus, nodes, env
    finally:
        bus.close()
        stop(*nodes.values())
        assert_no_orphans(env)


def assert_estimator_sane(bus: FakeTractor, since: float, log) -> None:
    """χ₁ ≈ e stayed a plausible tracking error and the estimator never restarted."""
    chi1 = [c for c in bus.bus.chi1 if c[0] >= since]
    assert chi1 and all(CHECK.error_plausible(y, z) for _, y, z in chi1), max(
        chi1, key=lambda c: max(abs(c[1]), abs(c[2]))
    )
    assert 'restarted on its own' not in log.read_text()


def engaged_at_limits(bus: FakeTractor, timeout_s: float = 30.0) -> float:
    """Wait until ENGAGED with the yaw moment at its limit.

    The fake tractor does not move, so the law's correction of the error it sees grows
    until the yaw moment saturates (the AFS angle settles below its limit).
    """
    return bus.wait_for(
        lambda: (
            bus.state() == 'ENGAGED'
            and bus.commands_since(0.0)
            and abs(bus.commands_since(0.0)[-1][2]) >= MZ_MAX * 0.999
        ),
        timeout_s,
        'ENGAGED with the yaw moment at its limit',
    )


def engaged(bus: FakeTractor, since: float = 0.0, timeout_s: float = 30.0) -> float:
    """Wait for ENGAGED after ``since``; returns the arrival of the first such status."""

    def first() -> float | None:
        return next(
            (d[0] for d in bus.diagnostics_since(since) if d[3]['state'] == 'ENGAGED'), None
        )

    bus.wait_for(lambda: first() is not None, timeout_s, 'ENGAGED')
    t = first()
    assert t is not None
    return t


def first_zero_for_good(records: list[Stamped]) -> Stamped:
    """The first command from which on every command is exactly zero on both actuators."""
    assert records and (records[-1].afs_angle_rad, records[-1].yaw_moment_nm) == (0.0, 0.0)
    i = len(records) - 1
    while i > 0 and (records[i - 1].afs_angle_rad, records[i - 1].yaw_moment_nm) == (0.0, 0.0):
        i -= 1
    return records[i]


def figure(name: str, **seconds: float) -> None:
    """Print one measured figure of the README's fault table (shown with ``pytest -s``)."""
    print(
        f'[figure] {name}: ' + ', '.join(f'{k} {v * 1e3:.0f} ms' for k, v in seconds.items()),
        flush=True,
    )


def errors_since(bus: FakeTractor, t: float) -> list[tuple]:
    return [d for d in bus.diagnostics_since(t) if d[1] == 2]


def errors_naming(bus: FakeTractor, t: float, channel: str) -> list[tuple]:
    """ERRORs since ``t`` that name ``channel`` stale while some bus input is fresh.

    (Every bus input stale at once is a stall of the shared machine, which the gate rightly
    faults on, not a consequence of what a test did to one input.)
    """
    out = []
    for d in errors_since(bus, t):
        stale = set(d[3]['stale_channels'].split(', '))
        if channel in stale and not set(CHANNELS) <= stale:
            out.append(d)
    return out


def wait_commands(bus: FakeTractor, after_s: float, what: str, timeout_s: float = 10.0) -> None:
    """Wait until the controller has issued commands up to ``after_s`` (its clock)."""
    bus.wait_for(lambda: bus.stamped_since(after_s), timeout_s, what)


# --- inputs that stop, come back, go bad --------------------------------------------------


@pytest.mark.parametrize('bus_and_nodes', ['sampled', 'hosm'], indirect=True)
@pytest.mark.parametrize('channel', CHANNELS)
def test_a_sensor_that_stops_brings_the_commands_to_zero_and_back(bus_and_nodes, channel):
    bus, nodes, _ = bus_and_nodes
    engaged_at_limits(bus)
    t_stop = time.monotonic()
    bus.mode[channel] = 'silent'
    t_error = bus.wait_for(
        lambda: (
            (st := bus.last_status()) is not None
            and st[0] > t_stop
            and st[1] == 2
            and channel in st[3]['stale_channels']
        ),
        5.0,
        f'ERROR naming {channel}',
    )
    bus.wait_for(
        lambda: (
            (c := bus.stamped_since(t_stop))
            and (c[-1].afs_angle_rad, c[-1].yaw_moment_nm) == (0.0, 0.0)
        ),
        5.0,
        'commands at zero',
    )
    t_zero_cmd = bus.stamped_since(t_stop)[-1].t_cmd_s
    wait_commands(bus, t_zero_cmd + 0.3, 'the commands after the zero')  # they stay zero
    records = bus.stamped_since(t_stop - 1.0)
    jit = jitter_of(records, PERIOD_S)
    zero = first_zero_for_good(records)
    assert (
        t_error - t_stop <= GATE.timeouts_s[channel] + PERIOD_S + jit.slack_s + jit.latency_max_s
    ), (t_error - t_stop, jit)
    bound_s = GATE.zero_deadline_s(channel) + PERIOD_S + jit.slack_s
    assert zero.t_cmd_s - t_stop <= bound_s, (zero.t_cmd_s - t_stop, bound_s, jit)
    assert zero.t_recv_s - t_stop <= bound_s + jit.latency_max_s
    assert_rate_limited(records, *LIMITS)
    # recovery: data back -> ARMING for hold_s -> ENGAGED, commands at the limit again
    t_back = time.monotonic()
    bus.mode[channel] = 'good'
    t_engaged = engaged_at_limits(bus, timeout_s=10.0)
    assert t_engaged - t_back >= CFG.safety.hold_s
    t_engaged = engaged(bus, since=t_back)
    figure(
        f'{channel} stops ({bus.mode_name})',
        error=t_error - t_stop,
        zero_issued=zero.t_cmd_s - t_stop,
        zero_at_tractor=zero.t_recv_s - t_stop,
        engaged_after_return=t_engaged - t_back,
    )
    for p in nodes.values():
        assert p.poll() is None


def test_all_inputs_stop_diagnostics_name_every_one_and_one_command_per_period(bus_and_nodes):
    bus, nodes, _ = bus_and_nodes
    engaged_at_limits(bus)
    t_stop = time.monotonic()
    for ch in CHANNELS:
        bus.mode[ch] = 'silent'

    def names_all(d) -> bool:
        return set(CHANNELS) <= set(d[3]['stale_channels'].split(', '))

    bus.wait_for(
        lambda: any(names_all(d) for d in errors_since(bus, t_stop)),
        5.0,
        'an ERROR naming every stopped input',
    )
    first = errors_since(bus, t_stop)[0]
    t_all = next(d[0] for d in errors_since(bus, t_stop) if names_all(d))
    # The inputs go stale within a period of each other: a status naming all four follows
    # the first ERROR at once (the stale set changed), not a second later.
    jit = jitter_of(bus.stamped_since(t_stop - 1.0), PERIOD_S)
    assert t_all - first[0] <= PERIOD_S + jit.slack_s, (t_all - first[0], jit)
    figure(
        'all four inputs stop (sampled)',
        first_error=first[0] - t_stop,
        error_naming_all=t_all - t_stop,
    )
    # With the bus silent, only the watchdog commands: exactly one command per period.
    t_a = bus.stamped_since(t_stop)[-1].t_cmd_s
    wait_commands(bus, t_a + 2.5, '2.5 s of watchdog commands')
    records = [r for r in bus.stamped_since(t_a) if r.t_cmd_s <= t_a + 2.0]
    periods = (records[-1].t_cmd_s - records[0].t_cmd_s) / PERIOD_S
    intervals = sorted(b.t_cmd_s - a.t_cmd_s for a, b in zip(records, records[1:]))
    print(
        f'silent bus: {len(records) - 1} intervals over {periods:.1f} periods, median '
        f'{intervals[len(intervals) // 2] * 1e3:.3f} ms'
    )
    # A timer loses a period only when the node is scheduled more than a period late (a
    # loaded machine); the old watchdog commanded every second period (half the count).
    assert 0.9 * periods <= len(records) - 1 <= periods + 1
    assert abs(intervals[len(intervals) // 2] - PERIOD_S) <= 0.1 * PERIOD_S
    # diagnostics at least once a second meanwhile
    diag_times = [d[0] for d in bus.diagnostics_since(t_all)]
    assert (
        len(diag_times) >= 3
        and max(b - a for a, b in zip(diag_times, diag_times[1:])) <= 1.0 + jit.slack_s
    ), diag_times
    assert all(p.poll() is None for p in nodes.values())


@pytest.mark.parametrize('mode', ['sampled', 'hosm'])
@pytest.mark.parametrize('bad', ['nan', 'inf', 'absurd'])
def test_bad_values_are_rejected_counted_and_never_reach_any_stage(tmp_path, mode, bad):
    env = graph_env()
    hosm = mode == 'hosm'
    nodes = by_wire_nodes(env, tmp_path, mode=mode, estimator=hosm)
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']), road_wheel_rad=WHEEL_RAD[mode])
    try:
        engaged_at_limits(bus)
        t0 = time.monotonic()
        # Every other sample bad on every channel: the good ones keep each input fresh.
        bus.alternate = True
        for ch in CHANNELS:
            bus.mode[ch] = bad
        reason = 'non_finite' if bad in ('nan', 'inf') else 'out_of_range'
        bus.wait_for(
            lambda: (
                (st := bus.last_status()) is not None
                and all(int(st[3][f'{ch}.rejected.{reason}']) >= 40 for ch in CHANNELS)
            ),
            10.0,
            '40 rejected samples per input',
        )
        # still ENGAGED on the good samples, level WARN; no input faulted on its own
        bus.wait_for(
            lambda: (
                (st := bus.last_status()) is not None
                and st[3]['state'] == 'ENGAGED'
                and st[3]['level'] == 'WARN'
            ),
            5.0,
            'ENGAGED with level WARN',
        )
        for ch in CHANNELS + ('estimate',):
            assert not errors_naming(bus, t0, ch), errors_naming(bus, t0, ch)[:1]
        if hosm:  # nothing bad reached the estimator (before: χ₁,y grew to 3e4 m/s)
            assert_estimator_sane(bus, t0, tmp_path / 'estimator_node.log')
        # Only bad samples: the inputs go stale -> FAULT, zero commands.
        bus.alternate = False
        t_all_bad = time.monotonic()
        bus.wait_for(
            lambda: (
                (c := bus.stamped_since(t_all_bad))
                and (c[-1].afs_angle_rad, c[-1].yaw_moment_nm) == (0.0, 0.0)
            ),
            5.0,
            'commands at zero',
        )
        records = bus.stamped_since(t0)
        jit = jitter_of(records, PERIOD_S)
        zero = first_zero_for_good([r for r in records if r.t_cmd_s >= t_all_bad - PERIOD_S])
        gate = SafetyGate.from_config(cfg_of(mode))
        assert zero.t_cmd_s - t_all_bad <= gate.fault_to_zero_bound_s + PERIOD_S + jit.slack_s
        figure(
            f'{bad} on every input, then only bad ({mode})', zero_issued=zero.t_cmd_s - t_all_bad
        )
        assert_rate_limited(records, *LIMITS)
        for ch in CHANNELS:
            bus.mode[ch] = 'good'
        engaged_at_limits(bus, timeout_s=10.0)
        assert all(p.poll() is None for p in nodes.values())
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


def test_the_engage_service_disengages_and_reengages(bus_and_nodes):
    bus, _, _ = bus_and_nodes
    engaged_at_limits(bus)
    assert 'disengagement' in bus.request_engaged(False)
    t_off = time.monotonic()
    bus.wait_for(
        lambda: (
            (c := bus.stamped_since(t_off))
            and (c[-1].afs_angle_rad, c[-1].yaw_moment_nm) == (0.0, 0.0)
        ),
        5.0,
        'commands at zero',
    )
    records = bus.stamped_since(t_off - 1.0)
    jit = jitter_of(records, PERIOD_S)
    zero = first_zero_for_good(records)
    # the service call's own delivery is another trip over the same DDS: latency_max again
    assert zero.t_cmd_s - t_off <= GATE.ramp_time_s + PERIOD_S + jit.slack_s + jit.latency_max_s
    figure('engage false (sampled)', zero_issued=zero.t_cmd_s - t_off)
    assert_rate_limited(records, *LIMITS)
    assert bus.wait_for(lambda: bus.state() == 'DISENGAGED', 3.0, 'DISENGAGED')
    assert 'engagement requested' in bus.request_engaged(True)
    engaged_at_limits(bus, timeout_s=10.0)


def test_low_speed_disengages(bus_and_nodes):
    bus, _, _ = bus_and_nodes
    engaged_at_limits(bus)
    GOOD['tractor_twist'] = (0.5, 0.0, 0.0)
    try:
        t_slow = time.monotonic()
        bus.wait_for(lambda: bus.state() == 'DISENGAGED', 3.0, 'DISENGAGED when slow')
        bus.wait_for(
            lambda: (
                (c := bus.stamped_since(t_slow))
                and (c[-1].afs_angle_rad, c[-1].yaw_moment_nm) == (0.0, 0.0)
            ),
            5.0,
            'zero commands',
        )
        records = bus.stamped_since(t_slow - 1.0)
        jit = jitter_of(records, PERIOD_S)
        zero = first_zero_for_good(records)
        assert zero.t_cmd_s - t_slow <= GATE.ramp_time_s + PERIOD_S + jit.slack_s
        figure('v_x 0.5 m/s (sampled)', zero_issued=zero.t_cmd_s - t_slow)
    finally:
        GOOD['tractor_twist'] = (1.944, 0.0, 0.0)
    engaged_at_limits(bus, timeout_s=10.0)


# --- FAULT and recovery in both modes -------------------------------------------------------


def _recovered(bus: FakeTractor, mode: str, t_good: float) -> float:
    """ENGAGED again, within the stated recovery bound plus the measured jitter."""
    t_engaged = engaged(bus, since=t_good, timeout_s=10.0)
    jit = jitter_of(bus.stamped_since(t_good - 1.0), PERIOD_S)
    bound = recovery_bound_s(mode) + jit.slack_s + jit.latency_max_s
    assert t_engaged - t_good <= bound, (t_engaged - t_good, bound, jit)
    return t_engaged - t_good


@pytest.mark.parametrize('mode', ['sampled', 'hosm'])
def test_a_corrupted_frame_changes_nothing_and_a_burst_faults_then_recovers(tmp_path, mode):
    env = graph_env()
    hosm = mode == 'hosm'
    nodes = by_wire_nodes(env, tmp_path, mode=mode, estimator=hosm)
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']), road_wheel_rad=WHEEL_RAD[mode])
    try:
        engaged_at_limits(bus)
        t_frame = time.monotonic()
        bus.inject_once('tractor_twist', (1.944, 1e9, 0.0))  # one frame with v_y = 1e9
        bus.wait_for(
            lambda: (
                (st := bus.last_status()) is not None
                and st[3]['tractor_twist.rejected.out_of_range'] == '1'
            ),
            5.0,
            'the corrupted frame rejected',
        )
        # before the plausibility contract, the hosm controller faulted 1.8 s after such a
        # frame and never recovered: watch 2.5 s of commands
        t_cmd = bus.stamped_since(t_frame)[0].t_cmd_s
        wait_commands(bus, t_cmd + 2.5, '2.5 s of commands after the frame')
        for ch in ('tractor_twist', 'estimate'):
            assert not errors_naming(bus, t_frame, ch), errors_naming(bus, t_frame, ch)[:1]
        assert int(bus.last_status()[3]['tractor_twist.rejected.out_of_range']) == 1
        if hosm:  # before: χ₁,y jumped by 1255 m/s
            assert_estimator_sane(bus, t_frame, tmp_path / 'estimator_node.log')
        # every frame corrupted for 0.5 s: FAULT; then good frames: back to ENGAGED
        t_burst = time.monotonic()
        bus.mode['tractor_twist'] = 'absurd'
        t_fault = bus.wait_for(
            lambda: errors_since(bus, t_burst), 5.0, 'FAULT on the corrupted input'
        )
        bus.wait_for(lambda: time.monotonic() > t_burst + 0.5, 5.0, 'the burst')
        bus.mode['tractor_twist'] = 'good'
        back = _recovered(bus, mode, time.monotonic())
        figure(
            f'corrupted tractor frames ({mode})',
            fault_after_burst_start=t_fault - t_burst,
            engaged_after_good_frames=back,
        )
        assert_rate_limited(bus.stamped_since(0.0), *LIMITS)
        assert all(p.poll() is None for p in nodes.values())
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


@pytest.mark.parametrize('mode', ['sampled', 'hosm'])
def test_rejected_estimates_fault_hosm_only_and_it_recovers(tmp_path, mode):
    """A tractor that does not follow the commands (the fake one stands still in a turn):
    the estimator's state runs away from the measured error.

    hosm: the estimator restarts without publishing that state, the gate faults on the
    estimate and re-arms, ENGAGED again. Before, every later estimate was rejected and the
    gate stayed in FAULT for good. sampled: the estimator (started anyway) restarts the same
    way, but the law does not use it: ENGAGED throughout.
    """
    env = graph_env()
    nodes = by_wire_nodes(env, tmp_path, mode=mode, estimator=True)
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    log = tmp_path / 'estimator_node.log'
    try:
        t0 = engaged(bus)
        bus.wait_for(
            lambda: 'implausible state: 1' in log.read_text(),
            20.0,
            'the estimator restarting on an implausible state',
        )
        if mode == 'hosm':
            t_fault = bus.wait_for(
                lambda: any('estimate' in d[3]['stale_channels'] for d in errors_since(bus, t0)),
                5.0,
                'FAULT naming the estimate',
            )
            back = _recovered(bus, mode, t_fault)
            figure('estimate runs away, tractor does not follow (hosm)', engaged_after_fault=back)
        else:
            t = time.monotonic()
            wait_commands(bus, t + 1.0, 'a second of commands after the restart')
            assert not errors_naming(bus, t0, 'estimate')
        assert_rate_limited(bus.stamped_since(0.0), *LIMITS)
        assert all(p.poll() is None for p in nodes.values())
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


@pytest.mark.parametrize('mode', ['sampled', 'hosm'])
def test_a_killed_estimator_faults_hosm_only_and_a_restart_recovers(tmp_path, mode):
    env = graph_env()
    hosm = mode == 'hosm'
    nodes = by_wire_nodes(env, tmp_path, mode=mode, estimator=True)
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']), road_wheel_rad=WHEEL_RAD[mode])
    try:
        engaged_at_limits(bus)
        t_kill = time.monotonic()
        nodes['estimator_node'].send_signal(signal.SIGKILL)
        nodes['estimator_node'].wait()
        if hosm:
            t_error = bus.wait_for(
                lambda: any(
                    'estimate' in d[3]['stale_channels'] for d in errors_since(bus, t_kill)
                ),
                5.0,
                'ERROR naming the estimate',
            )
            bus.wait_for(
                lambda: (
                    (c := bus.stamped_since(t_kill))
                    and (c[-1].afs_angle_rad, c[-1].yaw_moment_nm) == (0.0, 0.0)
                ),
                5.0,
                'commands at zero',
            )
            records = bus.stamped_since(t_kill - 1.0)
            jit = jitter_of(records, PERIOD_S)
            assert (
                t_error - t_kill
                <= GATE.timeouts_s['estimate'] + PERIOD_S + jit.slack_s + jit.latency_max_s
            )
            zero = first_zero_for_good(records)
            hosm_gate = SafetyGate.from_config(cfg_of('hosm'))
            assert (
                zero.t_cmd_s - t_kill
                <= hosm_gate.zero_deadline_s('estimate') + PERIOD_S + jit.slack_s
            )
            figure(
                'estimator_node killed (hosm)',
                error=t_error - t_kill,
                zero_issued=zero.t_cmd_s - t_kill,
            )
        else:
            wait_commands(bus, time.monotonic() + 1.0, 'a second without the estimator')
            assert not errors_naming(bus, t_kill, 'estimate')
        t_restart = time.monotonic()
        nodes['estimator_node'] = start_node(
            'estimator_node',
            '--params-file',
            str(CONFIG),
            '-p',
            f'controller.mode:={mode}',
            env=env,
            log=tmp_path / 'estimator_node.restarted.log',
        )
        if hosm:
            engaged_at_limits(bus, timeout_s=20.0)  # includes the process start-up
            assert bus.last_status()[0] > t_restart
            figure(
                'estimator_node restarted (hosm)',
                engaged_after_start=engaged(bus, since=t_restart) - t_restart,
            )
        else:
            wait_commands(bus, time.monotonic() + 1.0, 'a second with the new estimator')
            assert not errors_naming(bus, t_kill, 'estimate')
        assert_rate_limited(bus.stamped_since(0.0), *LIMITS)
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


# --- the rate limits on the bus -------------------------------------------------------------


@pytest.mark.parametrize('limiter', ['shipped', 'removed'])
def test_rate_limits_hold_between_published_commands(tmp_path, limiter):
    """Consecutive published commands differ by at most rate x (time between them) + 3 ns of
    rate; the same check, against a controller whose gate has no rate limiter
    (test/patched_node.py), must fail."""
    env = graph_env()
    nodes = by_wire_nodes(env, tmp_path, patch=None if limiter == 'shipped' else 'no_rate_limit')
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    try:
        engaged_at_limits(bus)
        for _ in range(4):  # the driver turns the other way and back: the law reverses
            t = time.monotonic()
            side = math.copysign(1.0, bus.commands_since(0.0)[-1][2])
            bus.road_wheel_rad = -bus.road_wheel_rad
            bus.wait_for(
                lambda: (c := bus.commands_since(t)) and -side * c[-1][2] >= 0.999 * MZ_MAX,
                20.0,
                'the yaw moment at its opposite limit',
            )
        records = bus.stamped_since(0.0)
        assert_mirror_matches_bus(bus, records)
        jit = jitter_of(records, PERIOD_S)
        print(
            f'{len(records)} commands, delivery latency median '
            f'{jit.latency_p50_s * 1e3:.3f} ms, max {jit.latency_max_s * 1e3:.3f} ms'
        )
        worst = max(
            max(
                abs(b.afs_angle_rad - a.afs_angle_rad) / AFS_RATE,
                abs(b.yaw_moment_nm - a.yaw_moment_nm) / MZ_RATE,
            )
            / max(b.t_cmd_s - a.t_cmd_s, 1e-9)
            for a, b in zip(records, records[1:])
        )
        print(
            f'[figure] rate ({limiter} limiter): largest change between published commands '
            f'{worst:.4f} x rate x time between them'
        )
        if limiter == 'shipped':
            assert_rate_limited(records, *LIMITS)
        else:
            with pytest.raises(AssertionError, match='changed by'):
                assert_rate_limited(records, *LIMITS)
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


def test_the_mirror_check_allows_each_topic_its_own_first_command_and_nothing_else():
    """Each command topic's reader matches its writer at its own moment, so one topic may hold
    a command of the first periods that the other missed: the check accepts that. A mirror
    whose values differ from what the topics carried still fails it."""
    import threading
    from types import SimpleNamespace

    def fake_bus(afs: list[float], rtv: list[float]) -> SimpleNamespace:
        def wait_for(condition, _timeout_s, what):
            if not condition():
                raise AssertionError(f'timed out waiting for {what}')

        topics = SimpleNamespace(
            afs=[SimpleNamespace(value=v) for v in afs],
            rtv=[SimpleNamespace(value=v) for v in rtv],
        )
        return SimpleNamespace(lock=threading.Lock(), bus=topics, wait_for=wait_for)

    afs = [0.0, 0.01, 0.02, 0.03]  # rad, one period more than rtv: it matched earlier
    rtv = [100.0, 200.0, 300.0]  # N m
    records = [SimpleNamespace(afs_angle_rad=a, yaw_moment_nm=m) for a, m in zip(afs[1:], rtv)]
    assert_mirror_matches_bus(fake_bus(afs, rtv), records)  # zipped, the topics disagree
    wrong = [
        SimpleNamespace(afs_angle_rad=r.afs_angle_rad, yaw_moment_nm=r.yaw_moment_nm)
        for r in records
    ]
    wrong[1].yaw_moment_nm = 250.0
    with pytest.raises(AssertionError, match=r'on rtv \(a run: False\)'):
        assert_mirror_matches_bus(fake_bus(afs, rtv), wrong)


# --- orderly stop: zero on the bus ----------------------------------------------------------


def _assert_ramped_to_zero(bus: FakeTractor, t_from: float) -> Stamped:
    records = bus.stamped_since(t_from - 1.0)
    last = records[-1]
    assert (last.afs_angle_rad, last.yaw_moment_nm) == (0.0, 0.0), last
    with bus.lock:  # the last commands on the two topics themselves
        assert bus.bus.afs[-1].value == 0.0 and bus.bus.rtv[-1].value == 0.0
    assert_rate_limited(records, *LIMITS)
    return first_zero_for_good(records)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_ramps_the_commands_to_zero_before_the_controller_exits(tmp_path, sig):
    env = graph_env()
    nodes = by_wire_nodes(env, tmp_path)
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    ctl = nodes['controller_node']
    try:
        engaged_at_limits(bus)
        t_sig = time.monotonic()
        os.killpg(ctl.pid, sig)
        assert ctl.wait(timeout=10.0) == 0
        t_exit = time.monotonic()
        zero = _assert_ramped_to_zero(bus, t_sig)
        jit = jitter_of(bus.stamped_since(t_sig - 1.0), PERIOD_S)
        # the ramp (ramp time + one period) starts when the signal is handled, at the
        # controller's next callback: at most a period (+ its lateness) after delivery
        bound = GATE.ramp_time_s + 2 * PERIOD_S + jit.lateness_max_s
        figure(
            f'{signal.Signals(sig).name} to controller_node (sampled)',
            last_zero_issued=zero.t_cmd_s - t_sig,
            at_tractor=zero.t_recv_s - t_sig,
            bound=bound,
            exit=t_exit - t_sig,
        )
        assert zero.t_cmd_s - t_sig <= bound, (zero.t_cmd_s - t_sig, bound, jit)
        text = (tmp_path / 'controller_node.log').read_text()
        assert 'orderly stop: commands at zero' in text and 'acknowledged' in text, text
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


def test_a_fatal_error_of_the_controller_ramps_to_zero_then_exits_non_zero(tmp_path):
    env = graph_env()
    # the law fails at its 150th evaluation: 1.5 s in, engaged with the yaw moment at its limit
    nodes = by_wire_nodes(env, tmp_path, patch='law_fails_after_150')
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    ctl = nodes['controller_node']
    try:
        t_engaged = engaged_at_limits(bus, timeout_s=30.0)
        assert ctl.wait(timeout=30.0) == 1
        zero = _assert_ramped_to_zero(bus, t_engaged)
        records = [r for r in bus.stamped_since(t_engaged)]
        # the ramp: from the last command at the limit to the zero, at most the ramp time
        # plus a period (and the controller's measured lateness)
        at_limit = [r for r in records if abs(r.yaw_moment_nm) >= 0.999 * MZ_MAX]
        jit = jitter_of(records, PERIOD_S)
        assert (
            zero.t_cmd_s - at_limit[-1].t_cmd_s <= GATE.ramp_time_s + PERIOD_S + jit.lateness_max_s
        )
        figure(
            'fatal error of the law (sampled)',
            last_at_limit_to_zero=zero.t_cmd_s - at_limit[-1].t_cmd_s,
        )
        text = (tmp_path / 'controller_node.log').read_text()
        assert 'injected failure of the control law' in text
        assert 'orderly stop: commands at zero' in text
    finally:
        bus.close()
        stop(*nodes.values())
    assert_no_orphans(env)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_to_the_launcher_leaves_zero_on_the_bus_and_closes_the_bag(tmp_path, sig):
    env = graph_env()
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    launcher = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'launch',
            '--by-wire',
            '--controller',
            'sampled',
            '--record',
            str(tmp_path / 'bag'),
            '--log-dir',
            str(tmp_path / 'logs'),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        engaged_at_limits(bus)
        t = bus.stamped_since(0.0)[-1].t_cmd_s
        wait_commands(bus, t + 1.0, 'a second engaged at the limit')
        t_sig = time.monotonic()
        launcher.send_signal(sig)
        out, _ = launcher.communicate(timeout=60)
    finally:
        bus.close()
        if launcher.poll() is None:
            stop(launcher)
    t_exit = time.monotonic()
    assert 'stopping on signal' in out
    assert_no_orphans(env)
    zero = _assert_ramped_to_zero(bus, t_sig)
    figure(
        f'{signal.Signals(sig).name} to the launcher (sampled, recording)',
        last_zero_issued=zero.t_cmd_s - t_sig,
        all_exited=t_exit - t_sig,
    )
    meta = bag_io.info(tmp_path / 'bag')  # complete: metadata.yaml and MCAP summary
    for topic in (
        '/afs/steer_angle_cmd',
        '/rtv/yaw_moment_cmd',
        '/tractor/twist',
        '/diagnostics',
        '/controller/config',
        '/controller/command_stamped',
    ):
        assert meta['topics'][topic]['count'] > 0, topic
    store = bag_io.typestore()
    for m in bag_io.iter_messages(tmp_path / 'bag', {'/afs/steer_angle_cmd'}):
        assert abs(bag_io.decode(m.msgtype, m.data, store).data) <= AFS_MAX


# --- bus rate -----------------------------------------------------------------------------


def _reaction_s(bus: FakeTractor) -> float:
    """Time from flipping the driver's angle to the yaw moment crossing over to the new side.

    (Crossing zero, not a first move: at its limit the law's yaw moment dips by some 10 % now
    and then on the fake tractor, which does not move, and a dip is no reaction.)

    Before the flip: ENGAGED with the yaw moment settled (its last 20 commands within 10 % of
    its limit of each other) at 10 % of its limit or more, so its sign is the side of the
    driver's last angle (at the bus rate it saturates; with a 1 kHz burst the law settles
    elsewhere, so saturation is not needed).
    """

    def settled() -> bool:
        c = bus.commands_since(0.0)[-20:]
        mz = [x[2] for x in c]
        return (
            bus.state() == 'ENGAGED'
            and len(c) == 20
            and min(abs(m) for m in mz) >= 0.1 * MZ_MAX
            and max(mz) - min(mz) <= 0.1 * MZ_MAX
        )

    bus.wait_for(settled, 30.0, 'ENGAGED with a sizeable, settled yaw moment')
    mz0 = bus.commands_since(0.0)[-1][2]
    sign = 1.0 if mz0 > 0 else -1.0
    t_flip = time.monotonic()
    bus.road_wheel_rad = -bus.road_wheel_rad
    t_move = bus.wait_for(
        lambda: any(sign * c[2] < 0.0 for c in bus.commands_since(t_flip)),
        5.0,
        'the yaw moment to turn around',
    )
    return t_move - t_flip


def test_a_burst_at_ten_times_the_rate_adds_no_latency(bus_and_nodes):
    bus, nodes, _ = bus_and_nodes
    nominal = [_reaction_s(bus) for _ in range(3)]
    bus.set_rate(10.0 / PERIOD_S)  # 1 kHz
    t_burst = time.monotonic()
    with StallMeter() as stalls:
        burst = [_reaction_s(bus) for _ in range(3)]
    records = bus.stamped_since(t_burst)
    bus.set_rate(1.0 / PERIOD_S)
    jit = jitter_of(records, PERIOD_S)
    # the slack: the spread of the reaction time itself at the bus rate (three processes'
    # scheduling, measured in this run) plus the commands' largest delivery latency
    spread_s = max(nominal) - min(nominal)
    print(
        f'reaction at 100 Hz {[round(r * 1e3, 1) for r in nominal]} ms, at 1 kHz '
        f'{[round(r * 1e3, 1) for r in burst]} ms'
    )
    assert max(burst) <= max(nominal) + PERIOD_S + spread_s + jit.latency_max_s, (
        nominal,
        burst,
        jit,
    )
    assert_rate_limited(records, *LIMITS)
    # commands keep flowing: never longer apart than the watchdog's own delay (it commands
    # when no bus sample triggered the law for WATCHDOG_PERIODS) plus the machine's stalls
    # measured meanwhile in this process (a stall of the machine stops every process)
    gaps = [b.t_cmd_s - a.t_cmd_s for a, b in zip(records, records[1:])]
    assert max(gaps) <= (WATCHDOG_PERIODS + 1) * PERIOD_S + stalls.max_late_s + jit.latency_max_s, (
        max(gaps),
        stalls.max_late_s,
        jit,
    )
    assert all(p.poll() is None for p in nodes.values())


# --- the stand-in tractor -------------------------------------------------------------------


def _stand_in_run(tmp_path, name: str, controller: str, scenario: str) -> dict:
    env = graph_env()
    remaps = [
        'tractor/twist:=/bus/motion',
        'implement/twist:=/bus/implement_motion',
        'tractor/accel:=/bus/accel',
        'hitch_angle:=/bus/hitch_angle',
        'driver/road_wheel_angle:=/bus/road_wheel',
        'afs/steer_angle_cmd:=/bus/afs_cmd',
        'rtv/yaw_moment_cmd:=/bus/rtv_cmd',
    ]
    # Tracking, not the watchdogs, is under test: timeouts that ride out the scheduling
    # stalls of six processes on a shared 2-core machine.
    slack = [
        x
        for ch in (
            'tractor_twist',
            'implement_twist',
            'hitch_angle',
            'road_wheel_angle',
            'reference',
        )
        for x in ('--set', f'safety.{ch}_timeout_s=0.5')
    ]
    bag = tmp_path / name
    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'launch',
            '--stand-in',
            '--duration',
            '15',
            '--controller',
            controller,
            '--scenario',
            scenario,
            '--record',
            str(bag),
            '--log-dir',
            str(tmp_path / f'{name}_logs'),
            *[x for r in remaps for x in ('--remap', r)],
            *slack,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    assert '/bus/afs_cmd' in bag_io.info(bag)['topics']
    track = bag_io.tracking_from_bag(bag, motion='/bus/motion')
    # The launcher's own report: the true motion against the ideal tractor of the true
    # inputs, paired by stamp (the offline definition; the bag's measure uses the measured,
    # noisy motion at receive times).
    for key, label in (
        ('true_rms_e_y_mps', 'lateral velocity error'),
        ('true_rms_e_z_rps', 'yaw rate error'),
    ):
        m = re.search(rf'^  {label} +RMS ([\d.e+-]+) ', out.stdout, re.M)
        assert m, out.stdout
        track[key] = float(m.group(1))
    return track


def test_stand_in_tractor_with_the_default_law_does_no_harm(tmp_path):
    """The by-wire default (predictive law and its observer in estimator_node) on the stand-in
    tractor with GNSS/INS sensors and 0.1 s actuators (paper_rtk): engaged almost throughout,
    every estimate accepted by the gate, and the true tracking error no worse than the
    uncorrected tractor's on the same scenario offline (+20 % for the wall-clock run's
    jitter; measured here: the ratio is about 1, a law that harms fails it)."""
    track = _stand_in_run(tmp_path, 'predictive', 'predictive', 'paper_rtk')
    print('stand-in tracking (predictive, paper_rtk):', track)
    assert track['engaged_fraction'] > 0.8, track
    res = resolve(
        str(CONFIG), 'paper_rtk', {'controller.mode': 'none', 'scenario.duration_s': 15.0}
    )
    none = simulate_metrics(simulate(res.cfg))
    assert track['true_rms_e_y_mps'] <= 1.2 * none['rms_e_y_mps'], (track, none)
    assert track['true_rms_e_z_rps'] <= 1.2 * none['rms_e_z_rps'], (track, none)


def test_stand_in_tractor_follows_the_reference(tmp_path):
    """sim_node (realtime) as the tractor, the by-wire profile at 100 Hz on the wall clock.

    "Follows": engaged almost throughout, and the error the controller measured (the bus
    samples of one period against the reference of the same period) stays within 5 % of the
    reference's peak on the double step (measured here: 0.2-2 %, it depends on how steady the
    stand-in's timer is on a busy machine). A diverging or wrong-signed law fails this by far.
    """
    track = _stand_in_run(tmp_path, 'sampled', 'sampled', 'paper')  # the paper's exact world
    print('stand-in tracking:', track)  # shown with pytest -s (README quotes it)
    assert track['engaged_fraction'] > 0.8, track
    v_y_ref, yaw_rate_ref = 0.0433, 0.0367  # steady state of the step (offline reference)
    assert track['controller_rms_e_y_mps'] < 0.05 * v_y_ref, track
    assert track['controller_rms_e_z_rps'] < 0.05 * yaw_rate_ref, track
    assert track['rms_e_y_mps'] < 0.1 * v_y_ref and track['rms_e_z_rps'] < 0.1 * yaw_rate_ref
