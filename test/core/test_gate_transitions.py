"""The safety gate's state machine (core/safety.py): its transition table and the decisions
made from it, with exact times (a 64 Hz grid, as in test_safety.py).

What counts towards the latch, what does not, the latch itself and its release, a rejected
sample that changes nothing, a law input that never arrives, the speed rule's hysteresis.
"""

from __future__ import annotations

import itertools
import math
import pathlib

import pytest
from test_safety import GOOD, H  # the 64 Hz grid and good samples of every channel

from tractor_hosm_ros.core import safety
from tractor_hosm_ros.core.params import SafetyParams, load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.safety import (
    CONDITIONS,
    ESTIMATE,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    TRANSITIONS,
    GateState,
    Level,
    SafetyGate,
    SpeedRange,
    Transition,
    decide,
    required_channels,
    transition_table_markdown,
)

BUS = ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle', 'reference')
DOC = pathlib.Path(__file__).resolve().parents[2] / 'doc' / 'by_wire.md'


class Run:
    """A gate on the 64 Hz grid: each :meth:`tick` feeds the channels and commands once."""

    def __init__(self, gate: SafetyGate) -> None:
        self.gate = gate
        self.k = 0
        self.states: list[GateState] = []

    def tick(
        self, skip: tuple[str, ...] = (), bad: tuple[str, ...] = (), v_x: float = 2.0, n: int = 1
    ) -> None:
        for _ in range(n):
            t = self.k * H
            for ch in self.gate.required:
                if ch in skip:
                    continue
                values = GOOD[ch]
                if ch == TRACTOR_TWIST:
                    values = (v_x,) + values[1:]
                if ch in bad:
                    values = (1e9,) * len(values)
                assert self.gate.observe(ch, values, t) == (ch not in bad)
            self.states.append(self.gate.command(t, 0.01, 100.0).state)
            self.k += 1

    def until(self, state: GateState, limit: int = 200, **kw) -> int:
        """Tick until ``state``; the number of ticks it took."""
        for n in range(1, limit + 1):
            self.tick(**kw)
            if self.states[-1] is state:
                return n
        raise AssertionError(f'not {state.value} within {limit} ticks: {self.states[-5:]}')

    def entries(self, state: GateState) -> int:
        return sum(
            1 for a, b in zip([None] + self.states, self.states) if b is state and a is not state
        )


def engaged(params: SafetyParams | None = None, **kw) -> Run:
    run = Run(SafetyGate(params or SafetyParams(), **kw))
    run.until(GateState.ENGAGED)
    return run


def hold_ticks(p: SafetyParams = SafetyParams()) -> int:
    """Ticks from the first good command to the first ENGAGED one, inclusive."""
    return math.ceil(p.hold_s / H) + 1


# --- the table --------------------------------------------------------------------------------


def test_the_table_has_one_row_per_state_and_condition() -> None:
    keys = [(r.state, r.condition) for r in TRANSITIONS]
    assert sorted(keys) == sorted(itertools.product(GateState, CONDITIONS))
    assert len(set(keys)) == len(keys)
    for r in TRANSITIONS:
        assert decide(r.state, r.condition) is r
        assert isinstance(r, Transition) and r.reason


def test_the_table_restarts_the_estimator_and_counts_faults_only_where_it_should() -> None:
    running = (GateState.ARMING, GateState.ENGAGED)
    for r in TRANSITIONS:
        entering_run = r.next_state in running and r.state not in running
        assert r.reinitialise == entering_run, r
        assert r.counts == (r.next_state is GateState.FAULT and r.state in running), r
        # the condition alone decides where the gate goes, whatever it was in
        assert r.next_state is decide(GateState.FAULT, r.condition).next_state


def test_doc_carries_the_table_verbatim() -> None:
    assert transition_table_markdown() in DOC.read_text(encoding='utf-8')


def test_the_decision_is_the_table(monkeypatch: pytest.MonkeyPatch) -> None:
    # a different table, a different gate: the code has no second copy of the rules
    run = engaged()
    row = decide(GateState.ENGAGED, 'fault')
    monkeypatch.setitem(
        safety._NEXT,
        (GateState.ENGAGED, 'fault'),
        row._replace(next_state=GateState.DISENGAGED, counts=False),
    )
    run.tick(skip=BUS, n=20)
    after = [s for s in run.states[-20:] if s is not GateState.ENGAGED]
    assert after[0] is GateState.DISENGAGED  # the patched row; then FAULT's own row
    assert after[1:] and set(after[1:]) == {GateState.FAULT}


# --- what counts towards the latch --------------------------------------------------------------


def bad_burst(run: Run, channel: str = TRACTOR_TWIST, n: int = 20) -> None:
    """``n`` ticks of implausible samples of ``channel``, then good until ENGAGED again."""
    run.tick(bad=(channel,), n=n)
    run.until(GateState.ENGAGED)


def test_repeated_implausible_input_latches_disengaged_until_re_engaged() -> None:
    p = SafetyParams()
    run = engaged(p)
    for _ in range(p.latch_faults - 1):
        bad_burst(run)
    assert run.entries(GateState.FAULT) == p.latch_faults - 1
    assert not run.gate.status().latched
    run.tick(bad=(TRACTOR_TWIST,), n=20)
    run.tick(n=200)  # good inputs for 3 s: it stays off
    st = run.gate.status()
    assert run.states[-200 + 20 :] == [GateState.DISENGAGED] * 180
    assert st.latched and st.level is Level.WARN and not st.requested
    assert st.counted_faults == p.latch_faults
    assert 'latched' in st.message and 'implausible input: tractor_twist' in st.message
    # exactly one FAULT per injected fault, one entry into the latch
    assert run.entries(GateState.FAULT) == p.latch_faults
    assert run.entries(GateState.DISENGAGED) == 1
    assert run.gate.request_engaged(True).startswith('engagement requested (the latch is')
    assert run.until(GateState.ENGAGED) == hold_ticks(p)
    assert not run.gate.status().latched and run.gate.status().counted_faults == 0


def test_faults_further_apart_than_the_window_never_latch() -> None:
    p = SafetyParams(latch_window_s=1.0)
    run = engaged(p)
    for _ in range(3 * p.latch_faults):
        bad_burst(run)
        run.tick(n=math.ceil(p.latch_window_s / H))
    assert not run.gate.status().latched
    assert run.states[-1] is GateState.ENGAGED


@pytest.mark.parametrize('cause', ['inconsistent', 'estimate_lost', 'law_fault'])
def test_every_counted_cause_latches(cause: str) -> None:
    p = SafetyParams()
    run = engaged(p, require_estimate=True)
    gate = run.gate
    for _ in range(p.latch_faults):
        if cause == 'inconsistent':
            gate.observe_consistency(False, run.k * H)
            run.tick(n=5)
            gate.observe_consistency(True, run.k * H)
        elif cause == 'estimate_lost':
            run.tick(skip=(ESTIMATE,), n=20)
        else:
            for ch in gate.required:
                gate.observe(ch, GOOD[ch], run.k * H)
            gate.command(run.k * H, math.nan, 0.0)
            run.k += 1
        run.tick(n=60)
    st = gate.status()
    assert st.latched and run.states[-1] is GateState.DISENGAGED, st.message
    expected = {
        'inconsistent': 'sensors inconsistent with the model',
        'estimate_lost': 'estimate lost',
        'law_fault': 'control law request',
    }[cause]
    assert expected in st.last_counted


@pytest.mark.parametrize('cause', ['silent_sensor', 'stop', 'request', 'silent_at_a_stop'])
def test_what_is_not_a_sensor_fault_never_latches(cause: str) -> None:
    p = SafetyParams()
    run = engaged(p, require_estimate=True)
    for _ in range(3 * p.latch_faults):
        if cause == 'silent_sensor':
            run.tick(skip=('hitch_angle',), n=30)
        elif cause == 'stop':
            run.tick(v_x=0.5, n=30)
        elif cause == 'silent_at_a_stop':  # the estimate lost while standing still
            run.tick(v_x=0.5, n=5)
            run.tick(v_x=0.5, skip=(ESTIMATE,), n=30)
        else:
            run.gate.request_engaged(False)
            run.tick(n=30)
            run.gate.request_engaged(True)
        run.until(GateState.ENGAGED)
    st = run.gate.status()
    assert not st.latched and st.counted_faults == 0


def test_the_start_up_and_a_fault_while_disengaged_do_not_count() -> None:
    gate = SafetyGate(SafetyParams(initial_request='disengaged'))
    run = Run(gate)
    for _ in range(5):
        run.tick(n=10)
        run.tick(bad=(TRACTOR_TWIST,), n=20)
    assert gate.status().counted_faults == 0
    assert gate.request_engaged(True)
    run.until(GateState.ENGAGED)


# --- one bad frame changes nothing ------------------------------------------------------------


def test_a_single_rejected_sample_changes_only_the_counter_and_the_level() -> None:
    runs = []
    for bad in (True, False):
        run = engaged()
        t = run.k * H
        run.tick(skip=(TRACTOR_TWIST,))
        if bad:
            assert not run.gate.observe(TRACTOR_TWIST, (2.0, 1e9, 0.0), t + 1e-4)
        run.tick(n=100)
        runs.append(run)
    bad_run, lost_run = runs
    assert bad_run.states == lost_run.states
    assert set(bad_run.states[-101:]) == {GateState.ENGAGED}
    st = bad_run.gate.status()
    assert st.rejected[TRACTOR_TWIST]['out_of_range'] == 1 and st.counted_faults == 0
    assert st.level is Level.OK  # WARN for one timeout after the rejection, then OK


# --- a law input that never arrives -----------------------------------------------------------


def test_predictive_requires_tractor_accel_and_names_it_while_it_never_arrives() -> None:
    cfg = load_config(config_path('by_wire.yaml'))
    assert cfg.controller.mode == 'predictive'
    gate = SafetyGate.from_config(cfg)
    assert TRACTOR_ACCEL in gate.required and ESTIMATE in gate.required
    for mode in ('none', 'pi', 'sampled', 'hosm'):
        assert (
            TRACTOR_ACCEL
            not in SafetyGate.from_config(with_overrides(cfg, {'controller.mode': mode})).required
        )
        assert TRACTOR_ACCEL not in required_channels(mode)
    run = Run(gate)
    run.tick(skip=(TRACTOR_ACCEL,), n=300)
    assert set(run.states) == {GateState.FAULT}  # one clear state, no flipping
    st = gate.status()
    assert st.stale_channels == (TRACTOR_ACCEL,) and st.level is Level.ERROR
    assert 'tractor_accel (no valid sample yet: the law needs it)' in st.message
    assert st.counted_faults == 0
    assert run.until(GateState.ENGAGED) == hold_ticks(gate.p)


# --- the speed rule ---------------------------------------------------------------------------


def test_speed_range_has_hysteresis_at_both_ends() -> None:
    p = SafetyParams(max_speed_mps=12.5)
    rng = SpeedRange(p)
    verdicts = [
        rng.update(v)
        for v in (1.1, 1.2, 1.05, 0.99, 1.1, 1.19, 1.2, 12.4, 12.51, 12.4, 12.3, 12.29)
    ]
    assert verdicts == [
        False,
        True,
        True,
        False,
        False,
        False,
        True,
        True,
        False,
        False,
        True,
        True,
    ]


def test_back_at_speed_the_gate_engages_after_the_hold_exactly() -> None:
    p = SafetyParams()
    run = engaged(p)
    run.tick(v_x=0.5, n=50)
    assert run.states[-1] is GateState.DISENGAGED
    assert run.until(GateState.ENGAGED) == hold_ticks(p)
    assert run.entries(GateState.FAULT) == 0


def test_an_estimate_computed_before_an_input_came_back_does_not_arm() -> None:
    """The tractor twist stops for 0.3 s; the estimate from before the gap is still within
    its timeout when the twist is back, but was computed without it: FAULT until a newer
    estimate arrives, then ARMING."""
    p = SafetyParams()
    run = engaged(p, require_estimate=True)
    run.tick(skip=(TRACTOR_TWIST,), n=10)
    run.tick(skip=(TRACTOR_TWIST, ESTIMATE), n=10)  # the estimator falls silent too
    assert run.states[-1] is GateState.FAULT
    run.tick(skip=(ESTIMATE,))  # the twist is back, the old estimate 0.16 s old
    st = run.gate.status()
    assert run.states[-1] is GateState.FAULT and st.stale_channels == (ESTIMATE,)
    assert 'estimate (computed before tractor_twist came back)' in st.message
    run.tick()
    assert run.states[-1] is GateState.ARMING
    assert run.gate.status().counted_faults == 0  # a silent sensor does not count
