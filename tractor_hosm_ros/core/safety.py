"""Safety gate between the control law and the by-wire actuators of a real tractor.

On a tractor the reference, estimator and controller run on the wall clock at a fixed rate
(50–100 Hz), fed by the tractor's by-wire topics, and publish the AFS corrective steer angle
``δ_c`` (rad) and the RTV yaw moment ``M_z`` (N m). The gate sits **after** the control law
(and after the law's own limiter in ``core/control.py``) as a second, independent line of
defence: it assumes nothing about the law's output and decides, tick by tick, what is actually
sent to the actuators.

Time
----
Every call takes ``t_s``, seconds of one monotonic clock chosen by the caller (a node passes
its steady clock, not message stamps). The gate never reads a clock itself, so it is
deterministic and can be tested with exact times.

Inputs
------
Named channels, each a fixed tuple of values in SI units (REP 103: x forward, y left, yaw
positive counter-clockwise), reported with :meth:`SafetyGate.observe`:

==================  ======================================================  =============
channel             values                                                  required
==================  ======================================================  =============
tractor_twist       ``(v_x_mps, v_y_mps, yaw_rate_rps)``                    always
implement_twist     ``(v_x_mps, v_y_mps, yaw_rate_rps)`` of the implement   always
hitch_angle         ``(hitch_angle_rad,)`` θ = ψ_t − ψ_i                     always
road_wheel_angle    ``(road_wheel_angle_rad,)`` driver's δ_d                 always
reference           ``(v_y_ref, yaw_rate_ref, v̇_y,ref, ω̇_ref)`` (SI)        always
estimate            ``(chi2_y_mps2, chi2_z_rps2, chi2_i_rps2)`` χ₂           if the law uses it
tractor_accel       ``(a_y_mps2,)`` lateral specific force                   ``predictive``
==================  ======================================================  =============

(``chi2_i_rps2``: the observer's lumped uncertainty of the implement's yaw, ``d̂_i``; the
super-twisting estimator has no such channel and sends 0.)

A sample is **rejected** (not used, counted per channel and reason) when it is

- ``malformed``: wrong number of values, or a value that is not a real number;
- ``non_finite``: a value is NaN or ±inf;
- ``out_of_range``: a value is outside its plausible range (:class:`SafetyParams`; defaults
  v_x ∈ [−15, 25] m/s, |v_y| ≤ 10 m/s, |yaw rate| ≤ 3 rad/s for both bodies, |θ| ≤ 80°,
  |δ_d| ≤ 45°, |χ₂,y| ≤ 20 m/s², |χ₂,z| and the implement's |χ₂,i| ≤ 20 rad/s²; a bound
  itself is plausible);
- ``bad_time``: its time is not finite.

Checks are made in that order and the first failing one is the reason. The value checks are
:class:`InputCheck`'s, the one plausibility contract shared with the by-wire reference and
estimator (``core/by_wire.py``), so what the gate rejects reaches no stage. The last accepted
sample of each channel and its time are kept; a later sample replaces it whatever its time
(a sample stamped before the kept one makes the channel look older, never fresher).

States
------
At every :meth:`SafetyGate.command` the gate evaluates the first true one of these
conditions (:data:`CONDITIONS`, in this order of precedence) and moves by the row of
:data:`TRANSITIONS` for its current state and that condition. The table is the one
specification of the state machine: the decision code only looks it up (and a figure of it
can be drawn from it, :func:`transition_table_markdown`).

``fault``
    a required channel is *stale* — no accepted sample yet, or its last accepted sample is
    older than the channel's timeout (``age > timeout``), or stamped after the command time
    (``age < 0``: the clocks disagree, so its freshness is unknown), or, for the ``estimate``
    (computed from the others), older than the first sample with which another required
    channel came back after a gap (it was computed without that input); the law's request is
    not finite (``law_fault``; it is then taken as zero and counted); the command time is not
    finite or earlier than the previous command's (``clock_fault``); or the estimator reports
    its sensors inconsistent with its model (``inconsistent``, :meth:`SafetyGate.
    observe_consistency`: the predictive law's observer, degraded). So the gate starts in
    ``FAULT`` until every required channel has reported, and a disengaged gate with a dead
    sensor still reports ERROR.
``latched``
    ``latch_faults`` *counted* faults (below) within ``latch_window_s``: engagement is no
    longer requested until the engage service asks again (:meth:`SafetyGate.
    request_engaged`, which also forgets the counted faults).
``not_requested``
    engagement is not requested.
``out_of_speed_range``
    the last accepted ``v_x`` fell below ``min_speed_mps`` and has not yet come back to
    ``min_speed_mps + speed_hysteresis_mps``, or it rose above ``max_speed_mps`` and has not
    yet come back to ``max_speed_mps − speed_hysteresis_mps`` (:class:`SpeedRange`). The
    comparison is on signed ``v_x``, so reversing disengages too: the law's model assumes
    forward travel (doc/model.md §2).
``arming``
    every condition above is good, but not yet continuously for ``hold_s``.
``held``
    every condition has been good at every command since a first good command at
    ``t_good`` and ``t_s − t_good >= hold_s``; the law's request is used.

**Counted faults.** An entry into ``FAULT`` from ``ARMING`` or ``ENGAGED`` (a row marked
``counts``) is counted towards the latch when its cause is implausible or inconsistent data
or a stage that stopped: ``law_fault``, ``clock_fault``, ``inconsistent``, a required channel
stale after its last sample was *rejected* (implausible), or the estimate stale while every
other required channel is fresh (the estimator restarted or stopped). A channel that merely
falls silent, a stop (the speed range), an engagement request and the start-up are not
counted. So the gate never cycles ``ENGAGED``/``FAULT`` for good: the ``latch_faults``-th
counted fault leaves it ``DISENGAGED`` (level WARN, the reason in its message) until an
explicit re-engagement.

Level WARN replaces OK while any channel has rejected a sample within its timeout before the
last command, and while the gate is latched.

Output
------
In ``ENGAGED`` the request is clipped to the magnitude limits; in every other state the
target is zero. The output then moves from the previous output towards the target by at most
``rate · dt`` per component, ``dt`` being the time since the previous command with a finite
time (0 for the first command, for a non-finite time and for a time earlier than the
previous one: no motion; after a backward step, the next ``dt`` counts from the new time).
The first output is zero. So the output is always finite, within the magnitude limits, never
changes faster than the rate limits, and outside ``ENGAGED`` its magnitude never increases
and it does not change sign. (Outside ``ENGAGED`` a remainder that the ramp would cover in 1 ns, the
resolution of ROS time, is set to zero: it is rounding of the elapsed times, and zeroing it
makes the deadline below hold exactly at any clock value.)

Bounds, exact in elapsed command time whatever the calling pattern:

- if the last ``ENGAGED`` command was at ``t_0``, every later command with
  ``t_s >= t_0 + ramp_time_s`` returns exactly zero, where :attr:`SafetyGate.ramp_time_s`
  ``= max(afs_max/afs_rate, mz_max/mz_rate)`` (1/6 s with the defaults);
- if a required channel ``c`` stops (last accepted sample at ``t_c``), every command with
  ``t_s >= t_c + timeout_c + ramp_time_s`` returns exactly zero in state ``FAULT``
  (:meth:`SafetyGate.zero_deadline_s`; the worst case over the required channels is
  :attr:`SafetyGate.fault_to_zero_bound_s`, 0.2 + 10/60 ≈ 0.367 s with the defaults).

If the clock passed in stops advancing, the output holds (no motion is possible without
elapsed time); the actuator's own command timeout is the last line of defence then.

Estimator
---------
``GatedCommand.estimator_active`` is False in ``DISENGAGED`` and ``FAULT``: the estimator
holds itself re-initialised then (``χ₁ = e``, ``χ₂ = 0``) and keeps publishing that plausible
estimate, so the ``estimate`` channel stays fresh and the gate can arm again (a frozen
estimator whose state had left the plausible range would keep the gate in ``FAULT`` for
good). ``GatedCommand.reinitialise_estimator`` is True on exactly the command that enters
``ARMING`` (or ``ENGAGED`` directly, if ``hold_s`` is 0) from ``DISENGAGED``, ``FAULT`` or the
start: the estimator starts updating there from the measured error (the law's integrators
should be reset on the same edge) and re-converges during the hold, before its estimate is
used. The estimator's ``ν`` must be computed from the gated output, the input actually
applied. ``core/by_wire.py`` implements this side.
"""

from __future__ import annotations

import enum
import math
import numbers
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

from .errors import TractorHosmError
from .params import Config, SafetyParams
from .units import DEG

TRACTOR_TWIST = 'tractor_twist'
IMPLEMENT_TWIST = 'implement_twist'
HITCH_ANGLE = 'hitch_angle'
ROAD_WHEEL_ANGLE = 'road_wheel_angle'
REFERENCE = 'reference'
ESTIMATE = 'estimate'
TRACTOR_ACCEL = 'tractor_accel'
"""The predictive observer's lateral specific force: required (a law input that never arrives
keeps the gate in ``FAULT`` naming it) only where the law needs it."""

CHANNELS: tuple[str, ...] = (
    TRACTOR_TWIST,
    IMPLEMENT_TWIST,
    HITCH_ANGLE,
    ROAD_WHEEL_ANGLE,
    REFERENCE,
    ESTIMATE,
    TRACTOR_ACCEL,
)
"""Every input channel, in the order of :meth:`GateStatus.as_key_values`."""

CHANNEL_VALUES: dict[str, tuple[str, ...]] = {
    TRACTOR_TWIST: ('v_x_mps', 'v_y_mps', 'yaw_rate_rps'),
    IMPLEMENT_TWIST: ('v_x_mps', 'v_y_mps', 'yaw_rate_rps'),
    HITCH_ANGLE: ('hitch_angle_rad',),
    ROAD_WHEEL_ANGLE: ('road_wheel_angle_rad',),
    REFERENCE: ('v_y_ref_mps', 'yaw_rate_ref_rps', 'v_y_ref_rate_mps2', 'yaw_rate_ref_rate_rps2'),
    ESTIMATE: ('chi2_y_mps2', 'chi2_z_rps2', 'chi2_i_rps2'),
    TRACTOR_ACCEL: ('a_y_mps2',),
}
"""Names (with units) of the values of each channel, in the order :meth:`observe` takes them."""

REASONS: tuple[str, ...] = ('malformed', 'non_finite', 'out_of_range', 'bad_time')
"""Rejection reasons, in the order they are checked."""

# Outside ENGAGED, a remainder that the ramp would cover in this time (the 1 ns resolution of
# ROS time) is rounding of the summed elapsed times, not output: it is zeroed so the
# documented deadline holds at any clock value (ulp(t) is 1e-10 s at t = 1e6 s).
_ZERO_SNAP_S = 1e-9


class GateError(TractorHosmError, ValueError):
    """The gate was called with an unknown channel name (a wiring error, not sensor data)."""


class GateState(enum.StrEnum):
    """State of the gate; see the module docstring for the conditions."""

    FAULT = 'FAULT'
    DISENGAGED = 'DISENGAGED'
    ARMING = 'ARMING'
    ENGAGED = 'ENGAGED'


CONDITIONS: tuple[str, ...] = (
    'fault',
    'latched',
    'not_requested',
    'out_of_speed_range',
    'arming',
    'held',
)
"""The conditions a command is judged by, in order of precedence (module docstring)."""


class Transition(NamedTuple):
    """One row of the gate's state machine: in ``state``, when ``condition`` is the first
    true one of :data:`CONDITIONS`, go to ``next_state``."""

    state: 'GateState'
    condition: str
    next_state: 'GateState'
    reason: str
    """What the row means, for diagnostics and the drawn figure."""
    reinitialise: bool = False
    """The estimator and the law's integrators start afresh (first command of a run)."""
    counts: bool = False
    """An entry into ``FAULT`` that counts towards the latch (if its cause does)."""


def _transitions() -> tuple[Transition, ...]:
    f, d, a, e = GateState.FAULT, GateState.DISENGAGED, GateState.ARMING, GateState.ENGAGED
    rows = []
    for src in (f, d, a, e):
        run = src in (a, e)  # the law is about to act, or acts: its faults count
        rows += [
            Transition(
                src,
                'fault',
                f,
                'an input is stale, implausible or inconsistent, or the law or the clock failed',
                counts=run,
            ),
            Transition(src, 'latched', d, 'repeated faults: off until re-engaged'),
            Transition(src, 'not_requested', d, 'engagement not requested'),
            Transition(src, 'out_of_speed_range', d, 'v_x outside the validated range'),
            Transition(src, 'arming', a, 'inputs good, waiting for hold_s', reinitialise=not run),
            Transition(src, 'held', e, 'inputs good for hold_s', reinitialise=not run),
        ]
    return tuple(rows)


class Level(enum.IntEnum):
    """Severity, with the byte values of ``diagnostic_msgs/DiagnosticStatus``."""

    OK = 0
    WARN = 1
    ERROR = 2


TRANSITIONS: tuple[Transition, ...] = _transitions()
"""The gate's state machine: one row per state and condition (complete, no duplicates)."""

_NEXT: dict[tuple[GateState, str], Transition] = {(r.state, r.condition): r for r in TRANSITIONS}


def decide(state: GateState, condition: str) -> Transition:
    """The row of :data:`TRANSITIONS` for ``state`` and the first true ``condition``."""
    return _NEXT[(state, condition)]


def transition_table_markdown() -> str:
    """:data:`TRANSITIONS` as a Markdown table (doc/by_wire.md carries it verbatim)."""
    lines = [
        '| state | first true condition | next state | reinitialise | counts | meaning |',
        '|---|---|---|---|---|---|',
    ]
    for r in TRANSITIONS:
        lines.append(
            f'| `{r.state.value}` | `{r.condition}` | `{r.next_state.value}` | '
            f'{"yes" if r.reinitialise else ""} | {"yes" if r.counts else ""} | '
            f'{r.reason} |'
        )
    return '\n'.join(lines)


class GatedCommand(NamedTuple):
    """What one :meth:`SafetyGate.command` decided.

    Attributes
    ----------
    afs_angle_rad
        AFS corrective steer angle to publish (rad, positive = left).
    yaw_moment_nm
        RTV yaw moment to publish (N m, positive = counter-clockwise).
    state
        Gate state at this command.
    law_output_used
        True only in ``ENGAGED``: the output tracks the law's request (clipped and rate
        limited); otherwise the request is ignored.
    limited
        ``ENGAGED`` and the output differs from the request (magnitude or rate limit).
    estimator_active
        The estimator should update at this tick (``ARMING``, ``ENGAGED``); frozen otherwise.
    reinitialise_estimator
        Re-initialise the estimator (and the law's integrators) at this tick: the first
        command of an ``ARMING``/``ENGAGED`` run.
    """

    afs_angle_rad: float
    yaw_moment_nm: float
    state: GateState
    law_output_used: bool
    limited: bool
    estimator_active: bool
    reinitialise_estimator: bool


@dataclass(frozen=True)
class GateStatus:
    """Snapshot of the gate for diagnostics (``diagnostic_msgs/DiagnosticStatus``).

    Attributes
    ----------
    t_s
        Time of the last command with a finite time (NaN before the first).
    state, level, message
        State, severity and a one-line human-readable explanation.
    fault_causes
        Subset of ``('stale', 'law_fault', 'clock_fault')`` at the last command.
    stale_channels
        Required channels stale at the last command, in :data:`CHANNELS` order.
    accepted
        Accepted samples per channel.
    rejected
        Rejected samples per channel and reason (every channel and reason present).
    law_faults
        Commands whose request was not finite.
    clock_faults
        Commands whose time was not finite or went backwards.
    ticks_engaged
        Commands issued in ``ENGAGED``.
    requested
        Engagement is requested.
    speed_ok
        The speed condition (with hysteresis) is met.
    ages_s
        Age of each channel's last accepted sample at ``t_s`` (None: none yet).
    """

    t_s: float
    state: GateState
    level: Level
    message: str
    fault_causes: tuple[str, ...]
    stale_channels: tuple[str, ...]
    accepted: Mapping[str, int]
    rejected: Mapping[str, Mapping[str, int]]
    law_faults: int
    clock_faults: int
    ticks_engaged: int
    requested: bool
    speed_ok: bool
    ages_s: Mapping[str, float | None]
    latched: bool = False
    """Latched off by repeated faults until the engage service re-engages."""
    counted_faults: int = 0
    """Counted faults within ``latch_window_s`` before the last command."""
    last_counted: str = ''
    """The cause of the last counted fault (empty: none yet)."""
    consistent: bool = True
    """The estimator's last report: its sensors agree with its model."""

    def as_key_values(self) -> list[tuple[str, str]]:
        """Key/value strings for ``DiagnosticStatus.values``, in a fixed order and key set.

        Returns
        -------
        list of (str, str)
            ``state``, ``level``, ``message``, ``t_s``, ``fault_causes``, ``stale_channels``,
            ``requested``, ``speed_ok``, ``ticks_engaged``, ``law_faults``, ``clock_faults``,
            ``latched``, ``counted_faults``, ``last_counted``, ``consistent``, then per
            channel ``<channel>.age_s`` (``never`` before the first sample),
            ``<channel>.accepted`` and ``<channel>.rejected.<reason>`` for every reason.
        """
        kv = [
            ('state', self.state.value),
            ('level', self.level.name),
            ('message', self.message),
            ('t_s', f'{self.t_s:.6f}'),
            ('fault_causes', ', '.join(self.fault_causes)),
            ('stale_channels', ', '.join(self.stale_channels)),
            ('requested', str(self.requested).lower()),
            ('speed_ok', str(self.speed_ok).lower()),
            ('ticks_engaged', str(self.ticks_engaged)),
            ('law_faults', str(self.law_faults)),
            ('clock_faults', str(self.clock_faults)),
            ('latched', str(self.latched).lower()),
            ('counted_faults', str(self.counted_faults)),
            ('last_counted', self.last_counted),
            ('consistent', str(self.consistent).lower()),
        ]
        for ch in CHANNELS:
            age = self.ages_s.get(ch)
            kv.append((f'{ch}.age_s', 'never' if age is None else f'{age:.6f}'))
            kv.append((f'{ch}.accepted', str(self.accepted.get(ch, 0))))
            for reason in REASONS:
                kv.append((f'{ch}.rejected.{reason}', str(self.rejected[ch][reason])))
        return kv


class _Limiter:
    """Magnitude and rate limit of one output component."""

    def __init__(self, max_abs: float, rate_max: float) -> None:
        self.max_abs = max_abs
        self.rate_max = rate_max

    def step(self, prev: float, target: float, dt_s: float, to_zero: bool) -> float:
        """Move from ``prev`` towards ``target`` (already within ±max) by ≤ ``rate·dt_s``."""
        if dt_s <= 0.0:
            return prev
        step = self.rate_max * dt_s
        gap = target - prev
        if to_zero and abs(prev) <= self.rate_max * (dt_s + _ZERO_SNAP_S):
            return 0.0
        if abs(gap) <= step:
            return target
        # target is representable and prev + step lies strictly between prev and target, so
        # rounding cannot overshoot target (nor cross zero when target is 0).
        return prev + math.copysign(step, gap)

    def clip(self, value: float) -> float:
        return min(self.max_abs, max(-self.max_abs, value))


class InputCheck:
    """The plausibility contract of the by-wire inputs: one check for every consumer.

    The gate, the by-wire reference, the by-wire estimator and (through the gate) the law all
    judge a sample with this one object, so whatever the gate would reject never reaches the
    reference model, the estimator or the law. A sample is judged on its values only (the
    gate adds the ``bad_time`` check of its time): ``malformed``, ``non_finite`` and
    ``out_of_range`` as in the module docstring, in that order.

    Parameters
    ----------
    p
        The plausible ranges (:class:`SafetyParams`).
    """

    def __init__(self, p: SafetyParams) -> None:
        vx = (p.v_x_min_mps, p.v_x_max_mps)
        vy = (-p.v_y_max_mps, p.v_y_max_mps)
        wz = (-p.yaw_rate_max_rps, p.yaw_rate_max_rps)
        hitch = p.hitch_angle_max_deg * DEG
        wheel = p.road_wheel_angle_max_deg * DEG
        est = (
            (-p.estimate_y_max_mps2, p.estimate_y_max_mps2),
            (-p.estimate_z_max_rps2, p.estimate_z_max_rps2),
        )
        est_i = (-p.estimate_z_max_rps2, p.estimate_z_max_rps2)  # the implement's yaw
        self._bounds: dict[str, tuple[tuple[float, float], ...]] = {
            TRACTOR_TWIST: (vx, vy, wz),
            IMPLEMENT_TWIST: (vx, vy, wz),
            HITCH_ANGLE: ((-hitch, hitch),),
            ROAD_WHEEL_ANGLE: ((-wheel, wheel),),
            # The reference is a tractor's motion too; its rates share the estimate's bounds.
            REFERENCE: (vy, wz) + est,
            ESTIMATE: est + (est_i,),
            TRACTOR_ACCEL: ((-p.a_y_max_mps2, p.a_y_max_mps2),),
        }
        # A tracking error e = x - r of a plausible motion x and a plausible reference r.
        self.error_bounds: tuple[tuple[float, float], tuple[float, float]] = (
            (-2.0 * p.v_y_max_mps, 2.0 * p.v_y_max_mps),
            (-2.0 * p.yaw_rate_max_rps, 2.0 * p.yaw_rate_max_rps),
        )
        """Plausible ``(e_y, e_z)`` (m/s, rad/s): the difference of two plausible motions."""

    def bounds(self, channel: str) -> tuple[tuple[float, float], ...]:
        """``(lo, hi)`` of each value of ``channel``, in :data:`CHANNEL_VALUES` order.

        Raises
        ------
        GateError
            If ``channel`` is not one of :data:`CHANNELS`.
        """
        try:
            return self._bounds[channel]
        except KeyError:
            raise GateError(
                f'unknown safety-gate channel {channel!r}; known: {", ".join(CHANNELS)}'
            ) from None

    def check(
        self, channel: str, values: Iterable[float] | float, leading: int | None = None
    ) -> tuple[tuple[float, ...], str | None]:
        """Judge a sample of ``channel``: ``(parsed values, reason)``, reason None if plausible.

        Parameters
        ----------
        channel
            One of :data:`CHANNELS`.
        values
            The values in :data:`CHANNEL_VALUES` order (a number for a one-value channel).
        leading
            Judge a sample of only the first ``leading`` values of the channel (e.g. the
            reference's ``(v_y_ref, yaw_rate_ref)`` without its rates); all by default.

        Returns
        -------
        tuple
            The values as floats (empty if ``malformed``) and the first failing reason of
            :data:`REASONS` other than ``bad_time``, or None.

        Raises
        ------
        GateError
            If ``channel`` is not one of :data:`CHANNELS`.
        """
        bounds = self.bounds(channel)
        if leading is not None:
            bounds = bounds[:leading]
        items: list[object]
        if _as_float(values) is not None:
            items = [values]
        else:
            try:
                items = list(values)  # type: ignore[arg-type]
            except TypeError:
                return (), 'malformed'
        floats = [_as_float(v) for v in items]
        parsed = tuple(v for v in floats if v is not None)
        if len(items) != len(bounds) or len(parsed) != len(bounds):
            return (), 'malformed'
        if not all(math.isfinite(v) for v in parsed):
            return parsed, 'non_finite'
        if not all(lo <= v <= hi for v, (lo, hi) in zip(parsed, bounds)):
            return parsed, 'out_of_range'
        return parsed, None

    def accepts(
        self, channel: str, values: Iterable[float] | float, leading: int | None = None
    ) -> bool:
        """Whether :meth:`check` finds the sample plausible."""
        return self.check(channel, values, leading)[1] is None

    def error_plausible(self, e_y: float, e_z: float) -> bool:
        """Whether a tracking error (or the estimator's χ₁ ≈ e) is finite and plausible."""
        return all(
            math.isfinite(v) and lo <= v <= hi for v, (lo, hi) in zip((e_y, e_z), self.error_bounds)
        )


class SpeedRange:
    """The speed condition with hysteresis: whether ``v_x`` is within the validated range.

    Out below ``min_speed_mps`` or above ``max_speed_mps``; in again only from
    ``min_speed_mps + speed_hysteresis_mps`` to ``max_speed_mps − speed_hysteresis_mps``;
    between, unchanged. Starts out of range. One rule for the gate and for the stages that
    hold themselves restarted at a stop (core/by_wire.py).
    """

    def __init__(self, p: SafetyParams) -> None:
        self.p = p
        self.ok = False

    def update(self, v_x_mps: float) -> bool:
        """Judge a plausible ``v_x`` (m/s); returns :attr:`ok`."""
        p = self.p
        if v_x_mps < p.min_speed_mps or v_x_mps > p.max_speed_mps:
            self.ok = False
        elif (
            p.min_speed_mps + p.speed_hysteresis_mps
            <= v_x_mps
            <= p.max_speed_mps - p.speed_hysteresis_mps
        ):
            self.ok = True
        return self.ok


def required_channels(mode: str) -> tuple[str, ...]:
    """The channels whose staleness faults the gate for the law of controller ``mode``:
    every bus input and the reference, the estimate where the law uses one (``hosm``,
    ``predictive``), the lateral specific force where it needs it (``predictive``)."""
    from .control import ESTIMATOR_MODES

    return tuple(
        ch
        for ch in CHANNELS
        if (ch != ESTIMATE or mode in ESTIMATOR_MODES)
        and (ch != TRACTOR_ACCEL or mode == 'predictive')
    )


class SafetyGate:
    """Input plausibility, staleness watchdog, speed and request conditions, output ramps.

    See the module docstring for the exact behaviour.

    Parameters
    ----------
    p
        Gate parameters (timeouts, plausible ranges, speed threshold, hold time, limits).
    require_estimate
        Whether the ``estimate`` channel is required (the law uses χ₂: ``hosm`` mode). If
        not, its samples are still checked and counted but it never makes the gate stale.
    require_accel
        Whether the ``tractor_accel`` channel is required (``predictive``); likewise.
    """

    def __init__(
        self, p: SafetyParams, require_estimate: bool = False, require_accel: bool = False
    ) -> None:
        self.p = p
        lim = p.limits
        self._afs = _Limiter(lim.afs_angle_max_deg * DEG, lim.afs_rate_max_deg_s * DEG)
        self._mz = _Limiter(lim.yaw_moment_max_nm, lim.yaw_moment_rate_max_nm_s)
        self.check = InputCheck(p)
        """The plausibility contract of the inputs (shared with the by-wire stages)."""
        self.timeouts_s: dict[str, float] = {
            TRACTOR_TWIST: p.tractor_twist_timeout_s,
            IMPLEMENT_TWIST: p.implement_twist_timeout_s,
            HITCH_ANGLE: p.hitch_angle_timeout_s,
            ROAD_WHEEL_ANGLE: p.road_wheel_angle_timeout_s,
            REFERENCE: p.reference_timeout_s,
            ESTIMATE: p.estimate_timeout_s,
            TRACTOR_ACCEL: p.tractor_accel_timeout_s,
        }
        """Staleness timeout per channel (s)."""
        self.required: tuple[str, ...] = tuple(
            ch
            for ch in CHANNELS
            if (ch != ESTIMATE or require_estimate) and (ch != TRACTOR_ACCEL or require_accel)
        )
        """Channels whose staleness faults the gate."""
        self._requested = p.initial_request == 'engaged'
        self._last: dict[str, tuple[tuple[float, ...], float]] = {}
        self._accepted = {ch: 0 for ch in CHANNELS}
        self._rejected = {ch: {r: 0 for r in REASONS} for ch in CHANNELS}
        self._last_reject_s: dict[str, float] = {}
        self._back_s: dict[str, float] = {}  # per channel: its first sample after a gap
        self._speed = SpeedRange(p)
        self._consistent = True
        self._counted: deque[float] = deque()
        self._last_counted = ''
        self._latched = False
        self._t_cmd_s: float | None = None
        self._ok_since_s: float | None = None
        self._out = (0.0, 0.0)
        self._state = GateState.FAULT
        self._causes: tuple[str, ...] = ('stale',)
        self._stale: tuple[str, ...] = self.required
        self._law_faults = 0
        self._clock_faults = 0
        self._ticks_engaged = 0

    @classmethod
    def from_config(cls, cfg: Config) -> 'SafetyGate':
        """Gate of ``cfg.safety`` with the channels the law of ``cfg.controller.mode`` needs
        (:func:`required_channels`)."""
        required = required_channels(cfg.controller.mode)
        return cls(
            cfg.safety,
            require_estimate=ESTIMATE in required,
            require_accel=TRACTOR_ACCEL in required,
        )

    # --- bounds ---------------------------------------------------------------------------

    @property
    def ramp_time_s(self) -> float:
        """Longest time (s) for the output to ramp from a magnitude limit to zero."""
        return max(self._afs.max_abs / self._afs.rate_max, self._mz.max_abs / self._mz.rate_max)

    def zero_deadline_s(self, channel: str) -> float:
        """Delay (s) after a channel's last accepted sample by which the output is zero.

        ``timeout_s[channel] + ramp_time_s``: every command at or after the channel's last
        accepted sample time plus this delay returns ``(0.0, 0.0)`` in state ``FAULT``, as
        long as no newer sample is accepted (required channels only).

        Raises
        ------
        GateError
            If ``channel`` is unknown or not required.
        """
        if channel not in self.required:
            raise GateError(
                f'{channel!r} is not a required channel of this gate; required: '
                f'{", ".join(self.required)}'
            )
        return self.timeouts_s[channel] + self.ramp_time_s

    @property
    def fault_to_zero_bound_s(self) -> float:
        """Worst case over the required channels of :meth:`zero_deadline_s` (s)."""
        return max(self.zero_deadline_s(ch) for ch in self.required)

    @property
    def state(self) -> GateState:
        """State decided at the last command (``FAULT`` before the first)."""
        return self._state

    @property
    def output(self) -> tuple[float, float]:
        """Last output ``(afs_angle_rad, yaw_moment_nm)`` (zero before the first command)."""
        return self._out

    # --- inputs ---------------------------------------------------------------------------

    def observe(self, channel: str, values: Iterable[float] | float, t_s: float) -> bool:
        """Report a sample of ``channel`` taken at ``t_s``; return whether it was accepted.

        Parameters
        ----------
        channel
            One of :data:`CHANNELS`.
        values
            The channel's values in the order and units of :data:`CHANNEL_VALUES` (a single
            number is accepted for one-value channels).
        t_s
            Time of the sample on the gate's clock (s).

        Returns
        -------
        bool
            True if accepted; otherwise the sample is ignored and counted under its reason.

        Raises
        ------
        GateError
            If ``channel`` is not one of :data:`CHANNELS`.
        """
        self._require_channel(channel)
        parsed, t, reason = self._check(channel, values, t_s)
        if reason is not None or t is None:
            self._rejected[channel][reason or 'bad_time'] += 1
            when = t if t is not None else self._t_cmd_s
            if when is not None:
                self._last_reject_s[channel] = when
            return False
        prev = self._last.get(channel)
        if prev is None or not 0.0 <= t - prev[1] <= self.timeouts_s[channel]:
            self._back_s[channel] = t  # this sample ends a gap (or is the first)
        self._last[channel] = (parsed, t)
        self._accepted[channel] += 1
        if channel == TRACTOR_TWIST:
            self._speed.update(parsed[0])
        return True

    def observe_consistency(self, consistent: bool, t_s: float) -> None:
        """The estimator's verdict on its sensors with the estimate that follows: False while
        they are inconsistent with its model (the predictive law's observer, degraded, with
        its own hysteresis). A fault condition while False; estimators that have no such
        test never report (always consistent)."""
        self._consistent = bool(consistent)

    def _check(
        self, channel: str, values: Iterable[float] | float, t_s: float
    ) -> tuple[tuple[float, ...], float | None, str | None]:
        """Parsed values, finite time (None if not) and rejection reason (None: accepted)."""
        t = _finite_or_none(t_s)
        parsed, reason = self.check.check(channel, values)
        if reason is None and t is None:
            reason = 'bad_time'
        return parsed, t, reason

    def _require_channel(self, channel: str) -> None:
        self.check.bounds(channel)

    def last_sample(self, channel: str) -> tuple[tuple[float, ...], float] | None:
        """``(values, t_s)`` of the channel's last accepted sample, or None.

        Raises
        ------
        GateError
            If ``channel`` is not one of :data:`CHANNELS`.
        """
        self._require_channel(channel)
        return self._last.get(channel)

    def request_engaged(self, engaged: bool) -> str:
        """Request engagement (True) or disengagement (False), e.g. from a SetBool service.

        Disengagement acts at the next command. Engagement needs every other condition to
        hold for ``hold_s`` first.

        Returns
        -------
        str
            A one-line message for the service response.
        """
        self._requested = bool(engaged)
        if self._requested:
            was = ' (the latch is released)' if self._latched else ''
            self._latched = False
            self._counted.clear()
            return (
                f'engagement requested{was}: engages after every condition holds for '
                f'{self.p.hold_s:g} s (state now {self._state.value})'
            )
        return 'disengagement requested: corrections ramp to zero'

    # --- the command ----------------------------------------------------------------------

    def command(
        self, t_s: float, afs_angle_request_rad: float, yaw_moment_request_nm: float
    ) -> GatedCommand:
        """Decide the state at ``t_s`` and the command to publish for the law's request.

        Parameters
        ----------
        t_s
            Command time on the gate's clock (s).
        afs_angle_request_rad
            The law's AFS corrective angle δ_c (rad).
        yaw_moment_request_nm
            The law's RTV yaw moment M_z (N m).

        Returns
        -------
        GatedCommand
            Always finite, within the magnitude limits, within ``rate · dt`` of the previous
            output.
        """
        causes: list[str] = []
        t = _finite_or_none(t_s)
        dt = 0.0
        if t is None or (self._t_cmd_s is not None and t < self._t_cmd_s):
            causes.append('clock_fault')
            self._clock_faults += 1
        elif self._t_cmd_s is not None:
            dt = t - self._t_cmd_s
        if t is not None:
            self._t_cmd_s = t  # a backward jump re-synchronises: later dt count from here

        afs_req = _finite_or_none(afs_angle_request_rad)
        mz_req = _finite_or_none(yaw_moment_request_nm)
        if afs_req is None or mz_req is None:
            causes.append('law_fault')
            self._law_faults += 1
        stale = self._stale_at(t) if t is not None else self.required
        if stale:
            causes.insert(0, 'stale')
        if not self._consistent:
            causes.append('inconsistent')

        if causes or t is None:
            condition = 'fault'
        elif self._latched:
            condition = 'latched'
        elif not self._requested:
            condition = 'not_requested'
        elif not self._speed.ok:
            condition = 'out_of_speed_range'
        else:
            if self._ok_since_s is None:
                self._ok_since_s = t
            condition = 'held' if t - self._ok_since_s >= self.p.hold_s else 'arming'
        row = decide(self._state, condition)
        state, reinit = row.next_state, row.reinitialise
        if state in (GateState.FAULT, GateState.DISENGAGED):
            self._ok_since_s = None
        if row.counts and t is not None:
            self._count(self._counted_cause(causes, stale), t)

        limited = False
        if state is GateState.ENGAGED and afs_req is not None and mz_req is not None:
            self._ticks_engaged += 1
            out = (
                self._afs.step(self._out[0], self._afs.clip(afs_req), dt, False),
                self._mz.step(self._out[1], self._mz.clip(mz_req), dt, False),
            )
            limited = out != (afs_req, mz_req)
        else:
            out = (
                self._afs.step(self._out[0], 0.0, dt, True),
                self._mz.step(self._out[1], 0.0, dt, True),
            )
        self._out = out
        self._state = state
        self._causes = tuple(causes)
        self._stale = stale
        engaged = state is GateState.ENGAGED
        return GatedCommand(
            out[0],
            out[1],
            state,
            engaged,
            limited,
            state in (GateState.ARMING, GateState.ENGAGED),
            reinit,
        )

    def _counted_cause(self, causes: list[str], stale: tuple[str, ...]) -> str | None:
        """Why an entry into ``FAULT`` counts towards the latch, or None if it does not."""
        for cause, text in (
            ('law_fault', 'control law request not finite'),
            ('clock_fault', 'command time not finite or going back'),
            ('inconsistent', 'sensors inconsistent with the model'),
        ):
            if cause in causes:
                return text
        implausible = [
            ch
            for ch in stale
            if ch in self._last_reject_s
            and (ch not in self._last or self._last_reject_s[ch] >= self._last[ch][1])
        ]
        if implausible:
            return 'implausible input: ' + ', '.join(implausible)
        if stale == (ESTIMATE,):
            return 'estimate lost (the estimator restarted or stopped)'
        return None

    def _count(self, cause: str | None, t_s: float) -> None:
        if cause is None:
            return
        window = self._counted
        window.append(t_s)
        while window and t_s - window[0] > self.p.latch_window_s:
            window.popleft()
        self._last_counted = cause
        if len(window) >= self.p.latch_faults:
            self._latched = True
            self._requested = False

    def _age_s(self, channel: str, t_s: float) -> float | None:
        last = self._last.get(channel)
        return None if last is None else t_s - last[1]

    def _stale_at(self, t_s: float) -> tuple[str, ...]:
        stale = []
        for ch in self.required:
            age = self._age_s(ch, t_s)
            if age is None or not 0.0 <= age <= self.timeouts_s[ch]:
                stale.append(ch)
            elif ch == ESTIMATE and self._older_than_its_inputs() is not None:
                stale.append(ch)
        return tuple(stale)

    def _older_than_its_inputs(self) -> str | None:
        """The input whose return after a gap is newer than the last estimate (None: none):
        that estimate was computed without it."""
        last = self._last.get(ESTIMATE)
        if last is None:
            return None
        newer = [
            ch
            for ch in self.required
            if ch != ESTIMATE and self._back_s.get(ch, -math.inf) > last[1]
        ]
        return newer[0] if newer else None

    # --- status ---------------------------------------------------------------------------

    def status(self) -> GateStatus:
        """Snapshot for diagnostics, as of the last command."""
        t = self._t_cmd_s
        ages: dict[str, float | None] = {
            ch: (self._age_s(ch, t) if t is not None else None) for ch in CHANNELS
        }
        warn = t is not None and any(
            0.0 <= t - when <= self.timeouts_s[ch] for ch, when in self._last_reject_s.items()
        )
        if self._state is GateState.FAULT:
            level = Level.ERROR
        else:
            level = Level.WARN if warn or self._latched else Level.OK
        counted = sum(
            1 for when in self._counted if t is not None and t - when <= self.p.latch_window_s
        )
        return GateStatus(
            t_s=math.nan if t is None else t,
            state=self._state,
            level=level,
            message=self._message(ages, warn),
            fault_causes=self._causes,
            stale_channels=self._stale,
            accepted=dict(self._accepted),
            rejected={ch: dict(r) for ch, r in self._rejected.items()},
            law_faults=self._law_faults,
            clock_faults=self._clock_faults,
            ticks_engaged=self._ticks_engaged,
            requested=self._requested,
            speed_ok=self._speed.ok,
            ages_s=ages,
            latched=self._latched,
            counted_faults=counted,
            last_counted=self._last_counted,
            consistent=self._consistent,
        )

    def _message(self, ages: Mapping[str, float | None], warn: bool) -> str:
        state = self._state
        if state is GateState.FAULT:
            parts = []
            if self._stale:
                names = []
                for ch in self._stale:
                    age = ages.get(ch)
                    back = self._older_than_its_inputs() if ch == ESTIMATE else None
                    if age is None:
                        names.append(
                            f'{ch} (no valid sample yet'
                            + (': the law needs it)' if ch == TRACTOR_ACCEL else ')')
                        )
                    elif back is not None and 0.0 <= age <= self.timeouts_s[ch]:
                        names.append(f'{ch} (computed before {back} came back)')
                    else:
                        names.append(f'{ch} ({age:.3f} s old, timeout {self.timeouts_s[ch]:g} s)')
                parts.append('stale input: ' + ', '.join(names))
            if 'law_fault' in self._causes:
                parts.append('control law request not finite')
            if 'clock_fault' in self._causes:
                parts.append('command time not finite or earlier than the previous one')
            if 'inconsistent' in self._causes:
                parts.append('sensors inconsistent with the model (observer degraded)')
            text = 'fault, corrections ramping to zero: ' + '; '.join(parts)
        elif state is GateState.DISENGAGED:
            if self._latched:
                text = (
                    f'disengaged, latched: {self.p.latch_faults} faults within '
                    f'{self.p.latch_window_s:g} s, the last: {self._last_counted}; '
                    're-engage with the engage service'
                )
            elif not self._requested:
                text = 'disengaged: not requested'
            else:
                last = self._last.get(TRACTOR_TWIST)
                v_x = last[0][0] if last is not None else math.nan
                p = self.p
                text = (
                    f'disengaged: v_x {v_x:.2f} m/s outside the validated range, engages '
                    f'at {p.min_speed_mps + p.speed_hysteresis_mps:.2f} to '
                    f'{p.max_speed_mps - p.speed_hysteresis_mps:.2f} m/s'
                )
        elif state is GateState.ARMING:
            since = self._ok_since_s if self._ok_since_s is not None else math.nan
            held = (self._t_cmd_s or 0.0) - since
            text = f'arming: inputs good for {held:.3f} of {self.p.hold_s:g} s'
        else:
            text = 'engaged'
        if warn:
            text += '; rejected input samples recently'
        return text


def _as_float(value: object) -> float | None:
    """``float(value)`` for a real number (not a bool; inf if it overflows), else None."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return None
    try:
        return float(value)
    except OverflowError:
        return math.inf  # a huge integer or fraction: only its non-finiteness matters here


def _finite_or_none(value: object) -> float | None:
    x = _as_float(value)
    return x if x is not None and math.isfinite(x) else None
