"""The by-wire console's reports, without ROS: a real safety gate (core/safety.py) driven
through a run with start-up, engagement, a rejected sample, a silent input and recovery; its
statuses fed as the launcher receives them (on every change, at least once a second).

The report's engaged time must equal the commands the gate issued in ENGAGED times their
period, its faults the gate's entries into FAULT, its accepted and rejected counts the
gate's own; the tracking report pairs motion and reference by stamp whatever their order.
"""

from __future__ import annotations

import math
import random

import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.safety import CHANNELS, REASONS, GateState, SafetyGate
from tractor_hosm_ros.launcher.gate_report import GateReport, GateSnapshot, TrackingReport

H = 0.01
START = 5  # the first commands go out before any input has arrived
GOOD = {
    'tractor_twist': (1.944, 0.0, 0.0),
    'implement_twist': (1.944, 0.0, 0.0),
    'hitch_angle': (0.0,),
    'road_wheel_angle': (0.02,),
    'reference': (0.0, 0.0, 0.0, 0.0),
}


# The shipped by-wire file's gate with the sampled law: the channels these tests feed (the
# default, predictive, also needs the observer's estimate).
SAMPLED = with_overrides(load_config(config_path('by_wire.yaml')), {'controller.mode': 'sampled'})


def drive(report: GateReport, silent: range, nan_at: int, n: int = 600):
    """Tick a gate at 100 Hz, the inputs arriving from tick START on; the road-wheel angle
    silent over ``silent``, one NaN hitch sample at ``nan_at``. Returns the gate, the states
    issued and the change lines."""
    gate = SafetyGate.from_config(SAMPLED)
    states, lines = [], []
    last_key, t_diag = None, -math.inf
    for k in range(n):
        t = k * H
        for ch, values in GOOD.items():
            if k < START or (ch == 'road_wheel_angle' and k in silent):
                continue
            gate.observe(ch, (math.nan,) if ch == 'hitch_angle' and k == nan_at else values, t)
        out = gate.command(t, 0.01, 100.0)
        states.append(out.state)
        st = gate.status()
        key = (st.state, st.stale_channels)
        report.on_command(t, out.afs_angle_rad, out.yaw_moment_nm)
        if key != last_key or t - t_diag >= 1.0:  # as controller_node publishes them
            last_key, t_diag = key, t
            line = report.on_status(GateSnapshot.from_key_values(st.as_key_values()))
            if line:
                lines.append(line)
    # the last status, as controller_node publishes one when it begins its orderly stop
    report.on_status(GateSnapshot.from_key_values(gate.status().as_key_values()))
    return gate, states, lines


def test_the_report_tells_what_the_gate_did():
    report = GateReport()
    gate, states, lines = drive(report, silent=range(300, 340), nan_at=150)
    assert [line.split()[1] for line in lines] == [
        'FAULT',
        'ARMING',
        'ENGAGED',
        'FAULT',
        'ARMING',
        'ENGAGED',
    ]
    assert 'no valid sample yet' in lines[0]
    assert 'stale input: road_wheel_angle' in lines[3]
    # engaged time: the ENGAGED commands times the period, to one period per entry
    engaged_ticks = sum(s is GateState.ENGAGED for s in states)
    entries = sum(
        1
        for a, b in zip(states, states[1:])
        if b is GateState.ENGAGED and a is not GateState.ENGAGED
    )
    assert abs(report.time_engaged_s() - engaged_ticks * H) <= entries * H + 1e-9
    assert gate.status().ticks_engaged == engaged_ticks
    # faults: every entry into FAULT, the first at start-up
    fault_entries = sum(
        1
        for a, b in zip([None] + states, states)
        if b is GateState.FAULT and a is not GateState.FAULT
    )
    assert len(report.faults) == fault_entries == 2
    assert [f.startup for f in report.faults] == [True, False]
    text = '\n'.join(report.summary())
    assert 'faults: 2 (1 at start-up, before every input had arrived)' in text
    st = gate.status()
    for ch in GOOD:
        rejected = sum(st.rejected[ch].values())
        assert f'    {ch:<17} {st.accepted[ch]:8d} / {rejected:<6d}' in text, ch
    assert st.rejected['hitch_angle']['non_finite'] == 1
    assert 'hitch_angle' in text and '(non_finite 1)' in text
    line = report.status_line()
    assert line.startswith(
        'gate ENGAGED +5.99 s | input ages ms: twist 0, impl 0, hitch 0, wheel 0, ref 0 |'
    )


def test_a_report_that_missed_the_fault_would_disagree():
    """The check above can fail: statuses only once a second miss the short fault, and the
    report then counts one fault (the start-up one) where the gate had two."""
    report = GateReport()
    gate = SafetyGate.from_config(SAMPLED)
    for k in range(600):
        t = k * H
        for ch, values in GOOD.items():
            if k >= START and not (ch == 'road_wheel_angle' and 300 <= k < 340):
                gate.observe(ch, values, t)
        gate.command(t, 0.0, 0.0)
        if k % 100 == 0:
            report.on_status(GateSnapshot.from_key_values(gate.status().as_key_values()))
    assert len(report.faults) == 1


def test_snapshot_reads_every_key_of_a_gate_status():
    gate = SafetyGate.from_config(SAMPLED)
    gate.observe('hitch_angle', (1e9,), 0.0)
    gate.observe('tractor_twist', (1.9, 0.0, 0.0), 0.0)
    gate.command(0.05, 0.0, 0.0)
    st = gate.status()
    snap = GateSnapshot.from_key_values(st.as_key_values())
    assert snap.state == st.state.value and snap.message == st.message
    assert snap.t_s == pytest.approx(st.t_s) and snap.stale_channels == st.stale_channels
    for ch in CHANNELS:
        assert snap.accepted[ch] == st.accepted[ch]
        for r in REASONS:
            assert snap.rejected[ch][r] == st.rejected[ch][r]
        age = st.ages_s[ch]
        assert (
            math.isnan(snap.ages_s[ch])
            if age is None
            else snap.ages_s[ch] == pytest.approx(age, abs=1e-6)
        )
    assert snap.rejected['hitch_angle']['out_of_range'] == 1


def test_tracking_pairs_by_stamp_in_any_order():
    rng = random.Random(3)
    truth = [(k, 0.001 * k, 0.1 * math.sin(k), 0.05 * math.cos(k)) for k in range(200)]
    ref = [(k, 0.1 * math.sin(k) - 0.01, 0.05 * math.cos(k) + 0.002) for k in range(200)]
    events = [('m', x) for x in truth] + [('r', x) for x in ref]
    rng.shuffle(events)
    rep = TrackingReport()
    for kind, x in events:
        if kind == 'm':
            rep.on_motion(x[0], x[1], x[2], x[3])
        else:
            rep.on_reference(*x)
    m = rep.metrics()
    assert m['ticks'] == 200
    assert m['rms_e_y_mps'] == pytest.approx(0.01) and m['max_abs_e_y_mps'] == pytest.approx(0.01)
    assert m['rms_e_z_rps'] == pytest.approx(0.002)
    assert m['simulated_s'] == pytest.approx(0.199)
