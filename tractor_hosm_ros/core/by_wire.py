"""By-wire stages: the reference, the estimator and the controller of a tractor, without ROS.

On a tractor, ``reference_node``, ``estimator_node`` and ``controller_node`` run on the wall
clock against the tractor's by-wire topics (``timing: by_wire``). What each of them decides is
defined here, one class per node, so the nodes are thin adapters (subscriptions in, publishers
out) and the same code can be driven in-process by tests with any sequence of samples and
times. Every method takes the time ``t_s`` (s, one monotonic clock; a node passes its steady
clock, never message stamps) or a clock to read; nothing here reads a clock itself.

One plausibility contract
-------------------------
Every stage judges its inputs with the gate's own :class:`core.safety.InputCheck`, built from
the same :class:`core.params.SafetyParams`, so a sample the gate rejects never reaches the
reference model, the estimator or the law, in every controller mode:

- :class:`ByWireReference` feeds the model only plausible driver angles, and publishes a
  reference only if the gate would accept it (``(v_y,ref, ω_ref, v̇_y,ref, ω̇_ref)`` within the
  ``reference`` bounds);
- :class:`ByWireEstimator` updates only from a plausible tractor twist, a plausible reference
  and a finite ``ν``;
- :class:`ByWireController` runs the law only on the gate's last *accepted* samples.

No latch (but for repeated faults)
----------------------------------
No stateful stage can hold the controller off once its inputs are good again (the gate
alone latches, after ``safety.latch_faults`` counted faults within ``safety.latch_window_s``,
until the engage service re-engages it: :mod:`core.safety`):

- the reference re-initialises (at the ideal tractor's steady state for the new driver angle)
  when it has had no plausible driver sample for ``safety.road_wheel_angle_timeout_s`` or its
  own state is implausible;
- the estimator re-initialises (``χ₁ = e``, ``χ₂ = 0``) at every sample while the controller
  reports it inactive (gate ``FAULT`` or ``DISENGAGED``), so the gate always sees a plausible,
  fresh estimate and can arm, which activates it again; and it re-initialises on its own when
  it has had nothing usable for ``safety.estimate_timeout_s`` or its state leaves the
  plausible range (``χ₂`` within the ``estimate`` bounds, ``χ₁`` within the plausible tracking
  error). A restart on its own while the controller believes it active is followed by a
  **quarantine**: it publishes nothing until the controller reports it inactive (or
  ``QUARANTINE_TIMEOUTS`` estimate timeouts have passed, a net for a lost message), so the
  gate's estimate goes stale, the gate faults and re-arms for the full ``hold_s`` while the
  estimator re-converges; a freshly restarted estimate is never used in ``ENGAGED``;
- the law's integrators and memory are reset at every command outside ``ENGAGED``;
- the gate leaves ``FAULT`` as soon as every required input is fresh and plausible.

Re-engagement is bounded per cause (:meth:`ByWireController.recovery_bound_s`): after a
cause that is no sensor fault (v_x back in the speed range, an engagement request) ``hold_s``
+ two periods in every mode — the predictive law's observer holds itself restarted outside
the speed range, so nothing waits for its statistics; after a sensor fault (every input good
again) ``estimate_timeout_s`` (the gate noticing a quarantined estimator) + ``hold_s`` + three
periods (the watchdog's command, the estimator's next sample, the arming command) where an
estimator runs, ``hold_s`` + two periods otherwise; after sensors inconsistent with the
observer's model, the wait for the observer's next restart (or its health average falling
below :func:`health_clear_level`, :func:`core.observer.health_recovery_s`, if sooner) and a
health window of evidence, then ``hold_s`` + three periods.

Commands
--------
:meth:`ByWireController.issue` evaluates the law (when due), **then** reads the clock and
passes the request through the safety gate: the gate's time is the moment the command is
issued, so the rate limits hold between the published commands, not between the starts of
the law's computations. The gate's output is published at once; :meth:`ByWireController.
follow_up` then gives what depends on it (the nominal error rate ``ν`` of the applied input,
the tracking error, the estimator's activation, diagnostics when due).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from .control import ESTIMATOR_MODES, Command, Controller, Measurement
from .errors import ConfigError
from .estimator import Estimate
from .observer import ObserverEstimate, health_recovery_s
from .params import Config
from .safety import (
    ESTIMATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    REFERENCE,
    ROAD_WHEEL_ANGLE,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    GateError,
    GateState,
    GateStatus,
    InputCheck,
    SafetyGate,
    SpeedRange,
)
from .sensors import ChannelValues
from .tick import EstimatorStage, ObserverStage, ReferenceStage

LAW_INPUTS: tuple[str, ...] = (
    TRACTOR_TWIST,
    IMPLEMENT_TWIST,
    HITCH_ANGLE,
    ROAD_WHEEL_ANGLE,
    REFERENCE,
)
"""Gate channels the law needs in every mode (``hosm`` and ``predictive`` add
:data:`core.safety.ESTIMATE`)."""

QUARANTINE_TIMEOUTS = 5.0
"""A quarantined estimator publishes again at the latest after this many estimate timeouts,
even if the controller never reported it inactive (1 s with the defaults)."""

RECOVERY_CAUSES = ('speed', 'request', 'sensor', 'inconsistent')
"""What :meth:`ByWireController.recovery_bound_s` bounds the recovery from."""

WATCHDOG_PERIODS = 1.5
"""The watchdog commands when no bus sample triggered the law for this many periods."""

DIAGNOSTICS_PERIOD_S = 1.0
"""Diagnostics are published at least this often, and at once on every change of state,
level, fault causes or stale inputs. They go out with a command, so they are due one period
early: with a command every period the next one would come after this interval."""


def health_clear_level(cfg: Config) -> float:
    """The health average below which a degraded observer is consistent again:
    ``safety.health_clear_ratio · observer.health_limit`` (the hysteresis of the verdict).

    Raises
    ------
    ConfigError
        If it is not above 1, the average of a sensor that matches its noise model: a
        degraded observer would then never be consistent again.
    """
    level = cfg.safety.health_clear_ratio * cfg.observer.health_limit
    if level <= 1.0:
        raise ConfigError(
            f'safety.health_clear_ratio x observer.health_limit must be above 1 (the health '
            f'average of sensors that match their noise model), got '
            f'{cfg.safety.health_clear_ratio:g} x {cfg.observer.health_limit:g} = {level:g}'
        )
    return level


def _finite(t_s: float) -> bool:
    return isinstance(t_s, (int, float)) and math.isfinite(t_s)


def _fresh(sample: tuple[object, float] | None, t_s: float, timeout_s: float) -> bool:
    return sample is not None and 0.0 <= t_s - sample[1] <= timeout_s


# --- reference ------------------------------------------------------------------------------


class ReferenceOutput(NamedTuple):
    """What reference_node publishes for one driver sample (SI units)."""

    r: tuple[float, float]
    """``(v_y,ref, ω_ref)`` (m/s, rad/s)."""
    r_dot: tuple[float, float]
    """``(v̇_y,ref, ω̇_ref)`` (m/s², rad/s²)."""


class ByWireReference:
    """The ideal tractor driven by the driver's road-wheel angle from the bus.

    One output per plausible driver sample; the model advances one period per accepted
    sample (the bus period ``controller.period_s``), with the previous angle held
    (``plant.steer_hold: zero_order``) or ramping to the new one (``first_order``).

    Parameters
    ----------
    cfg
        The run's configuration (vehicle, reference tires, speed, period, safety ranges).
    check
        The plausibility contract (default: built from ``cfg.safety``).
    """

    def __init__(self, cfg: Config, check: InputCheck | None = None) -> None:
        self.stage = ReferenceStage(cfg)
        self.check = check if check is not None else InputCheck(cfg.safety)
        self.period_s = cfg.controller.period_s
        self.first_order = cfg.plant.steer_hold == 'first_order'
        self.timeout_s = cfg.safety.road_wheel_angle_timeout_s
        self.rejected: dict[str, int] = {}
        """Driver samples not fed to the model, per reason (``core.safety.REASONS``)."""
        self.withheld = 0
        """Outputs not published because the gate would reject them."""
        self.reinitialisations = 0
        self._last: tuple[float, float] | None = None  # (δ_d, t) of the last accepted sample
        self._reinitialise(0.0)  # also loads the equilibrium solver before the first sample
        self.reinitialisations = 0

    def on_road_wheel(self, value: float, t_s: float) -> ReferenceOutput | None:
        """A driver sample ``δ_d`` (rad) received at ``t_s``: the reference to publish or None.

        None when the sample is rejected (counted in :attr:`rejected`) or the output would be
        implausible (counted in :attr:`withheld`).
        """
        parsed, reason = self.check.check(ROAD_WHEEL_ANGLE, (value,))
        if reason is None and not _finite(t_s):
            reason = 'bad_time'
        if reason is not None:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            return None
        delta = parsed[0]
        last = self._last
        if last is None or not 0.0 <= t_s - last[1] <= self.timeout_s:
            self._reinitialise(delta)  # fed nothing usable for its timeout
        else:
            self.stage.advance(self.period_s, last[0], delta if self.first_order else None)
        self._last = (delta, t_s)
        r, r_dot = self.stage.output(delta)
        if not self.check.accepts(REFERENCE, r, leading=2):
            self._reinitialise(delta)  # its own state left the plausible range
            r, r_dot = self.stage.output(delta)
        if not self.check.accepts(REFERENCE, (*r, *r_dot)):
            self.withheld += 1
            return None
        return ReferenceOutput(r, r_dot)

    def _reinitialise(self, delta_d_rad: float) -> None:
        """Restart at the ideal tractor's equilibrium for ``δ_d`` held (zero if none)."""
        self.reinitialisations += 1
        try:
            r = self.stage.model.steady_state(delta_d_rad)
        except ArithmeticError:
            r = (0.0, 0.0)
        if not self.check.accepts(REFERENCE, r, leading=2):
            r = (0.0, 0.0)
        self.stage.r = r


# --- estimator ------------------------------------------------------------------------------


class ByWireEstimator:
    """The super-twisting estimator on the bus: plausible inputs only, never latched.

    It updates once per reference sample with the latest tractor twist and the latest ``ν``
    (see the module docstring for activation, re-initialisation and quarantine).

    Parameters
    ----------
    cfg
        The run's configuration (estimator gains, period, safety ranges and timeouts).
    check
        The plausibility contract (default: built from ``cfg.safety``).
    """

    def __init__(self, cfg: Config, check: InputCheck | None = None) -> None:
        self.stage = EstimatorStage(cfg)
        self.check = check if check is not None else InputCheck(cfg.safety)
        self.period_s = cfg.controller.period_s
        p = cfg.safety
        self.twist_timeout_s = p.tractor_twist_timeout_s
        self.timeout_s = p.estimate_timeout_s
        """Nothing usable this long (s): re-initialise; also how old ``ν`` may be."""
        self.quarantine_max_s = QUARANTINE_TIMEOUTS * p.estimate_timeout_s
        self.active = False
        """The controller's last report (controller/engaged): update (True) or hold reset."""
        self._twist: tuple[tuple[float, float], float] | None = None
        self._nu: tuple[tuple[float, float], float] | None = None
        self._t_usable: float | None = None
        self._quarantine_since: float | None = None
        self.rejected: dict[str, dict[str, int]] = {
            'tractor_twist': {},
            'reference': {},
            'nominal_rate': {},
        }
        """Rejected input samples per input and reason."""
        self.restarts: dict[str, int] = {'no_usable_input': 0, 'implausible_state': 0}
        """Re-initialisations on its own, per cause (each followed by a quarantine)."""

    @property
    def quarantined(self) -> bool:
        """Publishing nothing until the controller reports the estimator inactive."""
        return self._quarantine_since is not None

    def _reject(self, what: str, reason: str) -> None:
        counts = self.rejected[what]
        counts[reason] = counts.get(reason, 0) + 1

    def on_tractor_twist(self, values: Iterable[float], t_s: float) -> bool:
        """A tractor twist ``(v_x, v_y, yaw_rate)``; returns whether it was accepted."""
        parsed, reason = self.check.check(TRACTOR_TWIST, values)
        if reason is None and not _finite(t_s):
            reason = 'bad_time'
        if reason is not None:
            self._reject('tractor_twist', reason)
            return False
        self._twist = ((parsed[1], parsed[2]), t_s)
        return True

    def on_nominal_rate(self, values: Iterable[float], t_s: float) -> bool:
        """The controller's ``ν = (ν_y, ν_z)`` of the applied input; accepted if finite."""
        try:
            nu = tuple(float(v) for v in values)
        except (TypeError, ValueError):
            nu = ()
        if len(nu) != 2:
            self._reject('nominal_rate', 'malformed')
            return False
        if not (all(math.isfinite(v) for v in nu) and _finite(t_s)):
            self._reject('nominal_rate', 'non_finite')
            return False
        self._nu = ((nu[0], nu[1]), t_s)
        return True

    def on_active(self, active: bool, t_s: float) -> None:
        """The controller reports whether the estimator may run (gate ARMING or ENGAGED)."""
        active = bool(active)
        if not active:
            self._quarantine_since = None  # the gate has left ENGAGED: it re-arms in full
        elif not self.active:
            # Restart from the measured error at the first active sample (χ₁ = e, χ₂ = 0).
            self.stage.estimator.initialised = False
        self.active = active

    def on_reference(self, values: Iterable[float], t_s: float) -> Estimate | None:
        """A reference sample ``(v_y,ref, ω_ref)``: the estimate to publish now, or None.

        While inactive: the re-initialised estimate ``(χ₁ = e, χ₂ = 0)``. While active: the
        updated estimate. None when an input is missing or implausible, in quarantine, or
        when the update left the plausible range (the estimator then restarts in
        quarantine).
        """
        parsed, reason = self.check.check(REFERENCE, values, leading=2)
        if reason is None and not _finite(t_s):
            reason = 'bad_time'
        if reason is not None:
            self._reject('reference', reason)
            return None
        if not _fresh(self._twist, t_s, self.twist_timeout_s):
            return None
        assert self._twist is not None
        (v_y, w), _ = self._twist
        e_y, e_z = v_y - parsed[0], w - parsed[1]
        est = self.stage.estimator
        if not self.active:
            est.reset(e_y, e_z)
            self._t_usable = t_s
            return est.estimate
        if self._quarantine_since is not None:
            if t_s - self._quarantine_since <= self.quarantine_max_s:
                return None
            self._quarantine_since = None  # never told inactive: a net for a lost message
            est.reset(e_y, e_z)
            self._t_usable = t_s
            return est.estimate
        if not _fresh(self._nu, t_s, self.timeout_s):
            return None
        if self._t_usable is None or not 0.0 <= t_s - self._t_usable <= self.timeout_s:
            self._restart('no_usable_input', e_y, e_z, t_s)
            return None
        assert self._nu is not None
        self.stage.set_input(*self._nu[0])
        out = self.stage.update(e_y, e_z, self.period_s)
        self._t_usable = t_s
        if not (
            self.check.accepts(ESTIMATE, (out.chi2_y, out.chi2_z, 0.0))
            and self.check.error_plausible(out.chi1_y, out.chi1_z)
        ):
            # Not published: χ₂ of an update that drove χ₁ away may still look plausible.
            self._restart('implausible_state', e_y, e_z, t_s)
            return None
        return out

    def _restart(self, cause: str, e_y: float, e_z: float, t_s: float) -> None:
        self.restarts[cause] += 1
        self.stage.estimator.reset(e_y, e_z)
        self._t_usable = t_s
        self._quarantine_since = t_s


# --- observer (predictive mode) -----------------------------------------------------------


class ObserverOutput(NamedTuple):
    """What estimator_node publishes for one bus sample in ``predictive`` mode."""

    estimate: ObserverEstimate
    """The observer's estimate (``(1,)`` arrays)."""
    v_x_mps: float
    """The filtered speed the observer ran at."""
    chi1: tuple[float, float]
    """``x̂ − r``: the estimated tracking error."""
    consistent: bool
    """The sensors agree with the observer's model (its health verdict, with hysteresis):
    published as the health flag; the gate faults while it is False."""


FUSED_FROM = {
    'tractor_v_y': TRACTOR_TWIST,
    'tractor_yaw_rate': TRACTOR_TWIST,
    'tractor_a_y': TRACTOR_ACCEL,
    'implement_v_y': IMPLEMENT_TWIST,
    'implement_yaw_rate': IMPLEMENT_TWIST,
    'hitch_angle': HITCH_ANGLE,
}
"""The bus channel each fused observer channel (:data:`core.tick.OBSERVER_CHANNELS`) comes
in."""


class ByWireObserver:
    """The predictive law's observer on the bus: plausible inputs only, never latched.

    Every sample is judged by the gate's :class:`core.safety.InputCheck`; the observer runs
    once per reference sample (one per bus period) with the latest plausible values of each
    channel, fusing those that are new (:class:`core.tick.ObserverStage`: a stale channel
    repeats its value and is not fused), after predicting the periods it skipped (no
    reference, or a stale input) with no measurement; its input is the gated command on the bus
    (controller/command_stamped), not the law's request. Unlike the super-twisting estimator
    it runs whatever the gate's state: it estimates the tractor's motion, which the law needs
    converged before it engages.

    Its health verdict has hysteresis: it turns *degraded* (sensors worse than their noise
    model, ``observer.health_limit``: the law is not validated there) and is consistent again
    only once the health average is back below :func:`health_clear_level`. It keeps
    publishing while degraded, with the verdict as the health flag, so the gate names the
    cause (``inconsistent``) instead of seeing a stale estimate. Outside the gate's speed
    range (:class:`core.safety.SpeedRange`, on the same tractor twist) it holds itself
    restarted at the measured motion (its model divides by ``v_x``; nothing to judge at a
    stop), so when the tractor is back at speed it starts afresh, healthy, and the gate
    re-arms in ``hold_s`` as in every mode.

    It publishes nothing (so the gate's estimate goes stale, the gate faults and re-arms for
    ``hold_s``) while

    - the tractor twist or the driver's angle is stale (they drive its model);
    - after a restart on its own (no usable input for ``safety.estimate_timeout_s``, or an
      implausible state) while the controller is active, for a quarantine until the
      controller reports it inactive or :data:`QUARANTINE_TIMEOUTS` estimate timeouts have
      passed (a restart while it is inactive needs none: the gate re-arms in full).

    Parameters
    ----------
    cfg
        The run's configuration (sensors, observer, actuators, period, safety ranges).
    check
        The plausibility contract (default: built from ``cfg.safety``).
    """

    CHANNELS = (TRACTOR_TWIST, TRACTOR_ACCEL, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL_ANGLE)

    def __init__(self, cfg: Config, check: InputCheck | None = None) -> None:
        self.cfg = cfg
        self.stage = ObserverStage(cfg)
        self.check = check if check is not None else InputCheck(cfg.safety)
        self.period_s = cfg.controller.period_s
        p = cfg.safety
        self.timeout_s = p.estimate_timeout_s
        self.quarantine_max_s = QUARANTINE_TIMEOUTS * p.estimate_timeout_s
        self.timeouts = {
            TRACTOR_TWIST: p.tractor_twist_timeout_s,
            ROAD_WHEEL_ANGLE: p.road_wheel_angle_timeout_s,
        }
        self._latest: dict[str, tuple[tuple[float, ...], float]] = {}
        self._arrived: set[str] = set()
        self._command = (0.0, 0.0)
        self._delta_d = 0.0
        self._t_usable: float | None = None
        self._quarantine_since: float | None = None
        self.active = False
        self.degraded = False
        """The health verdict: sensors worse than their noise model (with hysteresis)."""
        self.clear_level = health_clear_level(cfg)
        self.window_s = cfg.observer.health_window_s
        self._t_restart = -math.inf
        self.speed = SpeedRange(p)
        """The gate's speed rule on the accepted tractor twist: held restarted outside it."""
        self.rejected: dict[str, dict[str, int]] = {
            ch: {} for ch in self.CHANNELS + (REFERENCE, 'command')
        }
        self.restarts: dict[str, int] = {'no_usable_input': 0, 'implausible_state': 0}

    def _reject(self, what: str, reason: str) -> None:
        counts = self.rejected[what]
        counts[reason] = counts.get(reason, 0) + 1

    def on_sample(self, channel: str, values: Iterable[float] | float, t_s: float) -> bool:
        """A sample of one of :attr:`CHANNELS`; returns whether it was accepted."""
        parsed, reason = self.check.check(channel, values)
        if reason is None and not _finite(t_s):
            reason = 'bad_time'
        if reason is not None:
            self._reject(channel, reason)
            return False
        self._latest[channel] = (parsed, t_s)
        self._arrived.add(channel)
        if channel == TRACTOR_TWIST:
            self.speed.update(parsed[0])
        return True

    def on_command(self, afs_angle_rad: float, yaw_moment_nm: float, t_s: float) -> bool:
        """The gated command on the bus (what the actuators were told); accepted if finite."""
        if not (math.isfinite(afs_angle_rad) and math.isfinite(yaw_moment_nm) and _finite(t_s)):
            self._reject('command', 'non_finite')
            return False
        self._command = (afs_angle_rad, yaw_moment_nm)
        return True

    def on_active(self, active: bool, t_s: float) -> None:
        """The controller reports whether the law may run (gate ARMING or ENGAGED)."""
        if not active:
            self._quarantine_since = None
        self.active = bool(active)

    @property
    def quarantined(self) -> bool:
        return self._quarantine_since is not None

    def on_reference(self, values: Iterable[float], t_s: float) -> ObserverOutput | None:
        """A reference sample ``(v_y,ref, ω_ref)``: the update of this bus period, and what
        to publish (None: nothing, see the class docstring)."""
        parsed, reason = self.check.check(REFERENCE, values, leading=2)
        if reason is None and not _finite(t_s):
            reason = 'bad_time'
        if reason is not None:
            self._reject(REFERENCE, reason)
            return None
        for ch, timeout in self.timeouts.items():
            if not _fresh(self._latest.get(ch), t_s, timeout):
                return None
        measured = self._measured()
        stage = self.stage
        if not self.speed.ok:  # at a stop (or too fast): afresh when back in the range
            self._start_afresh(measured, t_s)
            self._arrived.clear()
            self._t_usable = None
            self._quarantine_since = None
            self.degraded = False
            v_x = max(measured.tractor_v_x, self.cfg.safety.min_speed_mps)
            return ObserverOutput(
                self._held_estimate(measured),
                v_x,
                (measured.tractor_v_y - parsed[0], measured.tractor_yaw_rate - parsed[1]),
                True,
            )
        if self._t_usable is None or not 0.0 <= t_s - self._t_usable <= self.timeout_s:
            if self._t_usable is not None:
                self._restart('no_usable_input', t_s)
            self._start_afresh(measured, t_s)
        else:
            # Periods whose update was skipped (a stale input, a lost reference frame) are
            # predicted with the commands in flight, so the filter stays on time.
            # The driver's angle is taken as ramping from its last fused value to this one.
            skipped = round((t_s - self._t_usable) / self.period_s) - 1
            for j in range(skipped):
                delta = self._delta_d + (measured.road_wheel_angle - self._delta_d) * (
                    (j + 1) / (skipped + 1)
                )
                stage.set_commands(delta, *self._command)
                stage.coast()
            stage.set_commands(self._delta_d, *self._command)
        arrived = {name: channel in self._arrived for name, channel in FUSED_FROM.items()}
        self._arrived.clear()
        est = stage.update(measured, arrived)
        self._delta_d = measured.road_wheel_angle
        self._t_usable = t_s
        v_y, w = float(est.v_y[0]), float(est.yaw_rate[0])
        plausible = self.check.accepts(
            ESTIMATE, (float(est.d_y[0]), float(est.d_z[0]), float(est.d_i[0]))
        ) and self.check.accepts(TRACTOR_TWIST, (measured.tractor_v_x, v_y, w))
        if not plausible:
            self._restart('implausible_state', t_s)
            self._start_afresh(measured, t_s)
            return None
        self._judge(est, measured, t_s)
        if self._quarantine_since is not None:
            if t_s - self._quarantine_since <= self.quarantine_max_s:
                return None
            self._quarantine_since = None
        return ObserverOutput(
            est, float(stage.v_x_mps), (v_y - parsed[0], w - parsed[1]), not self.degraded
        )

    def _start_afresh(self, measured: ChannelValues, t_s: float) -> None:
        self.stage.restart(measured)
        self._t_restart = t_s

    def _judge(self, est: ObserverEstimate, measured: ChannelValues, t_s: float) -> None:
        """The health verdict, with hysteresis: degraded when the health average exceeds its
        limit; consistent again once it is back below the clear level with a full
        ``health_window_s`` of evidence since the last restart. A degraded observer restarts
        at the measured motion every ``health_window_s`` (its state may have drifted on
        samples it rejected as outliers, which would keep it degraded for good)."""
        since_restart = t_s - self._t_restart
        if not bool(est.healthy[0]):
            self.degraded = True
        elif (
            self.degraded
            and float(est.nis[0]) <= self.clear_level
            and since_restart >= self.window_s
        ):
            self.degraded = False
        if self.degraded and since_restart >= self.window_s:
            self._start_afresh(measured, t_s)

    def _held_estimate(self, measured: ChannelValues) -> ObserverEstimate:
        """The estimate of an observer held restarted: the measured motion, no disturbance,
        a fresh health average (what :meth:`core.tick.ObserverStage.restart` starts from)."""

        def one(v: float) -> np.ndarray:
            return np.asarray([float(v)])

        zero = one(0.0)
        return ObserverEstimate(
            one(measured.tractor_v_y),
            one(measured.tractor_yaw_rate),
            one(measured.implement_yaw_rate),
            one(measured.hitch_angle),
            zero,
            zero,
            one(math.nan),
            zero,
            zero,
            one(1.0),
            np.asarray([True]),
            zero,
            zero,
        )

    def _measured(self) -> ChannelValues:
        """The latest accepted value of every channel (zero for one never received: it is
        then never new, so never fused)."""

        def value(ch: str, j: int) -> float:
            sample = self._latest.get(ch)
            return sample[0][j] if sample is not None else 0.0

        return ChannelValues(
            value(TRACTOR_TWIST, 0),
            value(TRACTOR_TWIST, 1),
            value(TRACTOR_TWIST, 2),
            value(TRACTOR_ACCEL, 0),
            value(IMPLEMENT_TWIST, 1),
            value(IMPLEMENT_TWIST, 2),
            value(HITCH_ANGLE, 0),
            value(ROAD_WHEEL_ANGLE, 0),
        )

    def _restart(self, cause: str, t_s: float) -> None:
        self.restarts[cause] += 1
        # Quarantine only while the law may run: an inactive controller re-arms in full.
        self._quarantine_since = t_s if self.active else None


# --- controller -----------------------------------------------------------------------------


class Issued(NamedTuple):
    """A command as issued by :meth:`ByWireController.issue` (publish it at once)."""

    t_s: float
    """The gate's time of the command: read after the law's computation."""
    afs_angle_rad: float
    yaw_moment_nm: float
    state: GateState
    law_evaluated: bool
    """The law ran for this command (otherwise the last request, or zero, was gated)."""


class FollowUp(NamedTuple):
    """What to publish after a command (None: nothing)."""

    nominal_rate: tuple[float, float] | None
    """``ν`` of the input actually applied (the gated command), for the estimator."""
    tracking_error: tuple[float, float] | None
    """``(e_y, e_z)`` the law saw (m/s, rad/s)."""
    estimator_active: bool | None
    """The estimator's activation, when it changed (controller/engaged)."""
    diagnostics: GateStatus | None
    """The gate's status, when due (a change, or :data:`DIAGNOSTICS_PERIOD_S` elapsed)."""


class ByWireController:
    """The law behind the safety gate, one command per bus sample, a watchdog, orderly stop.

    The law is evaluated once per new bus sample, when the last link of the chain arrives:
    the reference (a complete pair of reference/twist and reference/accel with the same
    stamp) or, in ``hosm`` mode, the estimate. A watchdog every period commands through the
    gate with the last request when no bus sample triggered the law for
    :data:`WATCHDOG_PERIODS` periods, so commands keep flowing, one per period, and ramp to
    zero once an input is stale.

    Parameters
    ----------
    cfg
        The run's configuration (``controller``, ``safety``).
    law
        The control law of ``cfg.controller.mode``.
    """

    def __init__(self, cfg: Config, law: Controller) -> None:
        self.law = law
        self.period_s = cfg.controller.period_s
        self.hosm = cfg.controller.mode == 'hosm'
        self.predictive = cfg.controller.mode == 'predictive'
        self.estimated = cfg.controller.mode in ESTIMATOR_MODES
        self.gate = SafetyGate.from_config(cfg)
        self.needed = LAW_INPUTS + ((ESTIMATE,) if self.estimated else ())
        self.estimate_timeout_s = cfg.safety.estimate_timeout_s
        self.health_recovery_s = (
            min(health_recovery_s(cfg, health_clear_level(cfg)), cfg.observer.health_window_s)
            + cfg.observer.health_window_s
            if self.predictive
            else 0.0
        )
        """Predictive: the longest a degraded verdict outlasts sensors that match their noise
        model again: the wait for the observer's next restart (or its average decaying below
        the clear level, if sooner) and a health window of evidence (s)."""
        self._observer: tuple[tuple[float, ...], tuple[float, ...], float] | None = None
        self._request = (0.0, 0.0)
        self._t_bus = -math.inf
        self._ref: dict[str, tuple[object, tuple[float, ...]]] = {}
        self._law_inputs: tuple[Measurement, float, tuple[float, float], Command] | None = None
        self._active: bool | None = None
        self._diag_key: tuple[object, ...] | None = None
        self._t_diag = -math.inf
        self._stopping = False
        self._output = (0.0, 0.0)

    # --- inputs ---------------------------------------------------------------------------

    def on_sample(self, channel: str, values: Iterable[float], t_s: float) -> bool:
        """A sample of a gate channel other than the reference; True: evaluate the law now.

        Raises
        ------
        core.safety.GateError
            For an unknown channel or the reference (use :meth:`on_reference_part`).
        """
        if channel == REFERENCE:
            raise GateError('the reference comes in two parts: use on_reference_part')
        accepted = self.gate.observe(channel, values, t_s)
        return accepted and self.estimated and channel == ESTIMATE

    def on_reference_part(
        self, part: str, values: Iterable[float], key: object, t_s: float
    ) -> bool:
        """Half of a reference sample: ``part`` ``'twist'`` ``(v_y,ref, ω_ref)`` or ``'rate'``
        ``(v̇_y,ref, ω̇_ref)``, with ``key`` identifying the sample (its stamp).

        The two halves with equal keys form one ``reference`` sample for the gate. Returns
        True when the law should be evaluated now (not ``hosm``: the reference completes the
        chain).
        """
        if part not in ('twist', 'rate'):
            raise ValueError(f"reference part must be 'twist' or 'rate', got {part!r}")
        self._ref[part] = (key, tuple(values))
        twist, rate = self._ref.get('twist'), self._ref.get('rate')
        if twist is None or rate is None or twist[0] != rate[0]:
            return False
        del self._ref['twist'], self._ref['rate']
        accepted = self.gate.observe(REFERENCE, (*twist[1], *rate[1]), t_s)
        return accepted and not self.estimated

    def on_observer(self, state: Iterable[float], sigma: Iterable[float], t_s: float) -> bool:
        """Predictive mode: the observer's state ``(v_x, v̂_y, ω̂_t)`` and uncertainty
        ``(NIS, σ_dy, healthy, σ_dz, σ_di)`` of the estimate that follows
        (estimator/tractor_twist and estimator/chi2_std, published before estimator/chi2).
        Accepted if finite; the health flag is the observer's verdict on its sensors, which
        the gate takes as its consistency condition."""
        st, sg = tuple(float(v) for v in state), tuple(float(v) for v in sigma)
        if len(st) != 3 or len(sg) != 5 or not all(math.isfinite(v) for v in st + sg):
            return False
        self._observer = (st, sg, t_s)
        self.gate.observe_consistency(sg[2] > 0.5, t_s)
        return True

    def request_engaged(self, engaged: bool) -> str:
        """Engagement request (the ``~/engage`` service); a one-line answer."""
        if self._stopping:
            return 'stopping: corrections ramp to zero before the node exits'
        return self.gate.request_engaged(engaged)

    # --- commands -------------------------------------------------------------------------

    def watchdog_due(self, t_s: float) -> bool:
        """Whether the watchdog must command at ``t_s`` (no bus-triggered command lately)."""
        return t_s - self._t_bus > WATCHDOG_PERIODS * self.period_s

    def issue(self, clock: Callable[[], float], law: bool) -> Issued:
        """Evaluate the law (``law``: a bus sample completed the chain), then gate it.

        ``clock()`` is read after the law's computation: its value is the command's time.
        """
        g = self.gate
        self._law_inputs = None
        samples = [g.last_sample(ch) for ch in self.needed]
        if law and not self._stopping and all(s is not None for s in samples):
            s = {ch: smp for ch, smp in zip(self.needed, samples) if smp is not None}
            _, v_y, w = s[TRACTOR_TWIST][0]
            m = Measurement(
                v_y,
                w,
                s[IMPLEMENT_TWIST][0][2],
                s[HITCH_ANGLE][0][0],
            )
            delta_d = s[ROAD_WHEEL_ANGLE][0][0]
            r_y, r_z, rd_y, rd_z = s[REFERENCE][0]
            chi = s[ESTIMATE][0] if self.estimated else (0.0, 0.0, 0.0)
            observer = None
            if self.predictive:  # the law runs only with its observer's estimate
                observer, m = self._observer_estimate(m, s[ESTIMATE][1])  # type: ignore
            if observer is not None or not self.predictive:
                cmd = self.law.compute(
                    m, delta_d, (r_y, r_z), (rd_y, rd_z), (chi[0], chi[1]), observer
                )
                self._request = (cmd.delta_c_rad, cmd.yaw_moment_nm)
                self._law_inputs = (m, delta_d, (rd_y, rd_z), cmd)
        t = clock()
        if law:
            self._t_bus = t
        out = g.command(t, *self._request)
        if self.predictive and self._law_inputs is not None:
            # The law's actuator model carries what went out on the bus, not its request.
            assert self.law.predictive is not None
            self.law.predictive.amend(out.afs_angle_rad, out.yaw_moment_nm)
        if out.state is not GateState.ENGAGED:
            self.law.reset()  # integrators and held values start afresh on engagement
            self._request = (0.0, 0.0)
        self._output = (out.afs_angle_rad, out.yaw_moment_nm)
        return Issued(
            t, out.afs_angle_rad, out.yaw_moment_nm, out.state, self._law_inputs is not None
        )

    def _observer_estimate(
        self, m: Measurement, t_estimate: float
    ) -> tuple[ObserverEstimate | None, Measurement]:
        """The observer's estimate that came with the last accepted estimate sample (None if
        there is none within the estimate timeout)."""
        if self._observer is None:
            return None, m
        (v_x, v_y, w), (nis, s_y, healthy, s_z, s_i), t_obs = self._observer
        if not 0.0 <= t_estimate - t_obs <= self.estimate_timeout_s:
            return None, m
        chi = self.gate.last_sample(ESTIMATE)
        assert chi is not None
        # One vehicle: floats where the batch has (N,) arrays (the law takes either).
        est = ObserverEstimate(
            *(
                np.asarray(v)
                for v in (
                    v_y,
                    w,
                    m.implement_yaw_rate_rps,
                    m.hitch_angle_rad,
                    chi[0][0],
                    chi[0][1],
                    math.nan,
                    s_y,
                    s_z,
                    nis,
                    healthy > 0.5,
                    chi[0][2],
                    s_i,
                )
            )
        )
        return est, Measurement(v_y, w, m.implement_yaw_rate_rps, m.hitch_angle_rad, v_x)

    def follow_up(self, issued: Issued) -> FollowUp:
        """What to publish after ``issued`` went out (see :class:`FollowUp`)."""
        nu = error = None
        if self._law_inputs is not None:
            m, delta_d, r_dot, cmd = self._law_inputs
            # ν from the input actually applied: the gated output.
            nu = self.law.nominal_rate(
                m, delta_d, r_dot, issued.afs_angle_rad, issued.yaw_moment_nm
            )
            error = (cmd.e_y_mps, cmd.e_z_rps)
        active = issued.state in (GateState.ARMING, GateState.ENGAGED)
        changed: bool | None = None
        if active != self._active:
            self._active = changed = active
        status = self.gate.status()
        if self._stopping:
            status = replace(
                status,
                message='stopping, corrections ramping to zero before '
                'the node exits; ' + status.message,
            )
        key = (
            status.state,
            status.level,
            status.fault_causes,
            status.stale_channels,
            self._stopping,
        )
        diag = None
        if (
            key != self._diag_key
            or issued.t_s - self._t_diag >= DIAGNOSTICS_PERIOD_S - self.period_s
        ):
            self._diag_key = key
            self._t_diag = issued.t_s
            diag = status
        return FollowUp(nu, error, changed, diag)

    # --- orderly stop ---------------------------------------------------------------------

    def stop(self) -> None:
        """Begin the orderly stop: from now on the target is zero, reached at the rate limits.

        Every later command ramps towards zero (the law is no longer evaluated); the commands
        are exactly zero at most :attr:`core.safety.SafetyGate.ramp_time_s` after the last
        ``ENGAGED`` command.
        """
        self._stopping = True
        self.gate.request_engaged(False)

    @property
    def stopping(self) -> bool:
        return self._stopping

    @property
    def at_zero(self) -> bool:
        """The last issued command is exactly zero on both actuators."""
        return self._output == (0.0, 0.0)

    @property
    def stop_bound_s(self) -> float:
        """From :meth:`stop` to the last (zero) command: ramp time + one period (s)."""
        return self.gate.ramp_time_s + self.period_s

    def recovery_bound_s(self, cause: str = 'sensor') -> float:
        """Worst case (s) from the end of ``cause`` to ``ENGAGED`` (module docstring).

        Parameters
        ----------
        cause
            One of :data:`RECOVERY_CAUSES`: ``'speed'`` (v_x back in the range) and
            ``'request'`` (engagement requested, or re-engaged after a latch) are no sensor
            faults: ``hold_s`` + 2 periods in every mode. ``'sensor'``: every input fresh and
            plausible again (a stale, implausible input or a stage that stopped):
            ``estimate_timeout_s`` + ``hold_s`` + 3 periods where an estimator runs, ``hold_s``
            + 2 periods otherwise. ``'inconsistent'`` (predictive): the sensors match their
            noise model again; that plus the observer's health average falling back below
            :func:`health_clear_level`.

        Raises
        ------
        ValueError
            For an unknown cause.
        """
        if cause not in RECOVERY_CAUSES:
            raise ValueError(
                f'unknown recovery cause {cause!r}; known: {", ".join(RECOVERY_CAUSES)}'
            )
        p = self.gate.p
        if cause in ('speed', 'request') or not self.estimated:
            return p.hold_s + 2.0 * self.period_s
        if cause == 'inconsistent' and self.predictive:
            return self.health_recovery_s + p.hold_s + 3.0 * self.period_s
        return p.estimate_timeout_s + p.hold_s + 3.0 * self.period_s
