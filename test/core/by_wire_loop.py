"""The three by-wire stages wired in-process around a simulated tractor, with fault injection.

``BusLoop`` runs what the by-wire nodes run (core/by_wire.py: ``ByWireReference``,
``ByWireEstimator``, ``ByWireController``), in the order the graph delivers messages, with
the tractor simulated by ``core.tick.PlantStage`` on the driver's double step, so every mode
sees a physically consistent motion. Per bus period ``k`` at ``t_k = t0 + k h``:

1. the bus frame: tractor twist (to the controller and the estimator), implement twist, hitch
   angle, driver angle (to the controller and the reference);
2. the reference's output (rate, then twist) to the controller, then the twist to the
   estimator; the estimator's χ₂ to the controller, which evaluates the law (``hosm``); in the
   other modes the completed reference pair triggers the law;
3. after each command, ``ν`` and the estimator's activation go back to the estimator;
4. the watchdog timer half a period later;
5. the plant integrates the period with the commands as they were issued.

Each delivery can be corrupted (NaN, inf, 1e9, wrong length) or dropped, per channel and
period, and the estimator can be killed (no messages) and restarted (a new object that gets
the latched activation flag). ``compute_delay_s(k)`` is how long the law "takes": the clock
the controller reads after the law is that much later, as on a real computer.

Spies on the law, the estimator and the reference model record every input they were fed, so
a test can check the plausibility contract on what actually reached them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from tractor_hosm_ros.core.by_wire import (
    ByWireController,
    ByWireEstimator,
    ByWireObserver,
    ByWireReference,
    Issued,
)
from tractor_hosm_ros.core.control import ESTIMATOR_MODES, Controller
from tractor_hosm_ros.core.maneuvers import SteerGenerator
from tractor_hosm_ros.core.params import Config
from tractor_hosm_ros.core.reference import ReferenceModel
from tractor_hosm_ros.core.safety import (
    DEG,
    ESTIMATE,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    REFERENCE,
    ROAD_WHEEL_ANGLE,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    InputCheck,
)
from tractor_hosm_ros.core.tick import PlantStage, predictive_law

BUS_CHANNELS = (TRACTOR_TWIST, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL_ANGLE)
OBSERVED = BUS_CHANNELS + (TRACTOR_ACCEL,)  # what the predictive observer reads
INTERNAL = ('reference', 'estimate', 'nu')
FAULT_KINDS = ('missing', 'nan', 'inf', 'absurd', 'malformed', 'slow')
T0_S = 1000.0


def corrupt(values: tuple[float, ...], kind: str, index: int) -> tuple[float, ...] | None:
    """``values`` with value ``index`` spoiled by ``kind`` (None: the message is dropped)."""
    if kind == 'missing':
        return None
    if kind == 'malformed':
        return values[:-1] if len(values) > 1 else values + (0.0,)
    bad = {'nan': math.nan, 'inf': -math.inf, 'absurd': 1e9}[kind]
    out = list(values)
    out[index % len(out)] = bad
    return tuple(out)


class BusLoop:
    """Reference, estimator and controller stages around a simulated tractor.

    Parameters
    ----------
    cfg
        Configuration (the by-wire profile); ``controller.mode`` selects the law.
    compute_delay_s
        ``k -> seconds`` the law takes at period ``k`` (read clock = event time + delay).
    estimator_class
        The estimator stage (a test substitutes a defective one to show a check fails).
    """

    def __init__(
        self,
        cfg: Config,
        compute_delay_s: Callable[[int], float] = lambda k: 0.0,
        estimator_class: type[ByWireEstimator] = ByWireEstimator,
    ):
        self.cfg = cfg
        self.estimator_class = estimator_class
        self.h = cfg.controller.period_s
        self.hosm = cfg.controller.mode == 'hosm'
        self.predictive = cfg.controller.mode == 'predictive'
        self.estimated = cfg.controller.mode in ESTIMATOR_MODES
        self.check = InputCheck(cfg.safety)
        v_x = cfg.scenario.v_x_mps
        self.v_x = v_x
        self.plant = PlantStage(cfg)
        law = Controller(
            cfg.controller,
            self.plant.nominal,
            ReferenceModel(cfg.vehicle, cfg.reference, v_x),
            cfg.plant.form,
            cfg.plant.max_step_s,
            cfg.plant.steer_hold == 'first_order',
            predictive=predictive_law(cfg),
        )
        self.law_inputs: list[tuple[Any, ...]] = []
        compute = law.compute

        def spy_compute(m, delta_d, r, r_dot, chi2=(0.0, 0.0), observer=None):
            # χ₂ as the gate saw it: the implement's channel is the observer's (0 otherwise)
            d_i = 0.0 if observer is None else float(observer.d_i)
            self.law_inputs.append((m, delta_d, r, r_dot, (*chi2, d_i)))
            self._computing = True
            return compute(m, delta_d, r, r_dot, chi2, observer)

        law.compute = spy_compute  # type: ignore[method-assign]
        self.ctl = ByWireController(cfg, law)
        self.ref = ByWireReference(cfg, self.check)
        self.ref_inputs: list[float] = []
        advance, output = self.ref.stage.advance, self.ref.stage.output

        def spy_advance(h_s, delta, delta_next):
            self.ref_inputs.append(delta)
            return advance(h_s, delta, delta_next)

        def spy_output(delta):
            self.ref_inputs.append(delta)
            return output(delta)

        self.ref.stage.advance = spy_advance  # type: ignore[method-assign]
        self.ref.stage.output = spy_output  # type: ignore[method-assign]
        self.estimator_inputs: list[tuple[float, float, tuple[float, float]]] = []
        self.observer_inputs: list[Any] = []
        self.est: Any = None
        self.restart_estimator()
        self.steer = SteerGenerator(cfg.maneuver)
        self.delay = compute_delay_s
        self.k = 0
        self.issued: list[Issued] = []
        self.active_flag: bool | None = None  # the latched controller/engaged
        self.faults: dict[str, str] = {}
        self._computing = False
        self._t_event = T0_S
        self._delta_d = 0.0

    # --- wiring ---------------------------------------------------------------------------

    def restart_estimator(self) -> None:
        """A new estimator process: fresh state, gets the latched activation flag."""
        if self.predictive:
            obs = ByWireObserver(self.cfg, self.check)
            obs_update = obs.stage.update

            def spy_observer(measured, arrived=None):
                self.observer_inputs.append(measured)
                return obs_update(measured, arrived)

            obs.stage.update = spy_observer  # type: ignore[method-assign]
            self.est = obs
            if getattr(self, 'active_flag', None) is not None:
                obs.on_active(self.active_flag, self._t_event)
            return
        if not self.hosm:
            return
        est = self.estimator_class(self.cfg, self.check)
        update = est.stage.update

        def spy_update(e_y, e_z, h_s):
            self.estimator_inputs.append((e_y, e_z, est.stage.nu))
            return update(e_y, e_z, h_s)

        est.stage.update = spy_update  # type: ignore[method-assign]
        self.est = est
        if getattr(self, 'active_flag', None) is not None:
            est.on_active(self.active_flag, self._t_event)

    def kill_estimator(self) -> None:
        self.est = None

    def _clock(self) -> float:
        """The controller's clock: after a law evaluation, the law's compute time later."""
        if self._computing:
            self._computing = False
            self._t_event += self.delay(self.k)
        return self._t_event

    def _at(self, t_s: float) -> float:
        self._t_event = max(self._t_event, t_s)
        return self._t_event

    def _deliver(self, channel: str, values: tuple[float, ...], index: int = 0):
        kind = self.faults.get(channel, 'good')
        if kind == 'good' or kind == 'slow':
            return values
        return corrupt(values, kind, index + self.k)

    def _issue(self, law: bool) -> None:
        issued = self.ctl.issue(self._clock, law)
        self.issued.append(issued)
        if self.predictive and self.est is not None:  # controller/command_stamped
            self.est.on_command(issued.afs_angle_rad, issued.yaw_moment_nm, issued.t_s)
        follow = self.ctl.follow_up(issued)
        if follow.estimator_active is not None:
            self.active_flag = follow.estimator_active
            if self.est is not None:
                self.est.on_active(follow.estimator_active, issued.t_s)
        if follow.nominal_rate is not None and self.est is not None and not self.predictive:
            nu = self._deliver('nu', follow.nominal_rate)
            if nu is not None:
                self.est.on_nominal_rate(nu, issued.t_s)

    # --- one bus period -------------------------------------------------------------------

    def period(self, faults: dict[str, str] | None = None) -> None:
        """One bus period with ``faults`` ``{channel: kind}`` (others good)."""
        self.faults = faults or {}
        h = self.h
        t = self._at(T0_S + self.k * h)
        ctl = self.ctl
        x = self.plant.measurement()
        self._delta_d = self.steer.sample(self.k * h).road_wheel_rad
        v_x = 0.5 if self.faults.get(TRACTOR_TWIST) == 'slow' else self.v_x
        truth = self.plant.truth(self._delta_d)
        frames = {
            TRACTOR_TWIST: (v_x, x.v_y_mps, x.yaw_rate_rps),
            IMPLEMENT_TWIST: (self.v_x, truth.implement_v_y, x.implement_yaw_rate_rps),
            HITCH_ANGLE: (x.hitch_angle_rad,),
            ROAD_WHEEL_ANGLE: (self._delta_d,),
            TRACTOR_ACCEL: (truth.tractor_a_y,),
        }
        law_due = False
        for i, ch in enumerate(OBSERVED if self.predictive else BUS_CHANNELS):
            values = self._deliver(ch, frames[ch], i)
            t = self._at(t + 1e-5)  # one delivery slot per message, sent or not
            if values is None:
                continue
            if self.predictive and self.est is not None:
                self.est.on_sample(ch, values, t)
            law_due |= ctl.on_sample(ch, values, t)
            if ch == TRACTOR_TWIST and self.est is not None and not self.predictive:
                self.est.on_tractor_twist(values, t)
            if ch == ROAD_WHEEL_ANGLE:
                out = self.ref.on_road_wheel(values[0] if len(values) == 1 else values, t)
                if out is not None:
                    law_due |= self._reference(out, t)
        if law_due:
            self._issue(law=True)
        # the watchdog timer, half a period later
        self._advance_plant(0.5 * h)
        t = self._at(T0_S + (self.k + 0.5) * h)
        if ctl.watchdog_due(t):
            self._issue(law=False)
        self._advance_plant(0.5 * h)
        self.k += 1

    def _reference(self, out: Any, t: float) -> bool:
        ctl = self.ctl
        values = self._deliver('reference', (*out.r, *out.r_dot))
        t = self._at(t + 1e-5)
        if values is None:
            return False
        key = ('ref', self.k)
        due = ctl.on_reference_part('rate', values[2:], key, t)
        due |= ctl.on_reference_part('twist', values[:2], key, t)
        if self.est is None:
            return due
        est = self.est.on_reference(values[:2], self._at(t + 1e-5))
        if est is None:
            return due
        if self.predictive:  # state and uncertainty first, then χ₂ (the trigger)
            e = est.estimate
            ctl.on_observer(
                (est.v_x_mps, float(e.v_y[0]), float(e.yaw_rate[0])),
                (
                    float(e.nis[0]),
                    float(e.sigma_d_y[0]),
                    float(est.consistent),
                    float(e.sigma_d_z[0]),
                    float(e.sigma_d_i[0]),
                ),
                self._at(t + 1.5e-5),
            )
            chi2 = self._deliver('estimate', (float(e.d_y[0]), float(e.d_z[0]), float(e.d_i[0])))
        else:
            chi2 = self._deliver('estimate', (est.chi2_y, est.chi2_z, 0.0))
        if chi2 is None:
            return due
        return ctl.on_sample(ESTIMATE, chi2, self._at(t + 2e-5)) or due

    def _advance_plant(self, h_s: float) -> None:
        out = self.ctl.gate.output
        self.plant.advance(h_s, self._delta_d, self._delta_d, out[0], 0.0, out[1])

    # --- checks ---------------------------------------------------------------------------

    def assert_contract(self) -> None:
        """Everything that reached the law, the estimator and the reference was plausible."""
        c = self.check
        for m, delta_d, r, r_dot, chi2 in self.law_inputs:
            assert c.accepts(TRACTOR_TWIST, (self.v_x, m.v_y_mps, m.yaw_rate_rps)), m
            assert c.accepts(IMPLEMENT_TWIST, (self.v_x, 0.0, m.implement_yaw_rate_rps)), m
            assert c.accepts(HITCH_ANGLE, (m.hitch_angle_rad,)), m
            assert c.accepts(ROAD_WHEEL_ANGLE, (delta_d,)), delta_d
            assert c.accepts(REFERENCE, (*r, *r_dot)), (r, r_dot)
            if self.estimated:
                assert c.accepts(ESTIMATE, chi2), chi2
        for e_y, e_z, nu in self.estimator_inputs:
            assert c.error_plausible(e_y, e_z), (e_y, e_z)
            # ν is the controller's own output (from accepted samples): checked finite; an
            # absurd finite ν makes the estimator's state implausible, and it restarts
            assert all(math.isfinite(v) for v in nu), nu
        for delta in self.ref_inputs:
            assert c.accepts(ROAD_WHEEL_ANGLE, (delta,)), delta
        for m in self.observer_inputs:  # only accepted samples reach the observer
            assert c.accepts(TRACTOR_TWIST, (m.tractor_v_x, m.tractor_v_y, m.tractor_yaw_rate)), m
            assert c.accepts(IMPLEMENT_TWIST, (self.v_x, m.implement_v_y, m.implement_yaw_rate)), m
            assert c.accepts(HITCH_ANGLE, (m.hitch_angle,)), m
            assert c.accepts(ROAD_WHEEL_ANGLE, (m.road_wheel_angle,)), m
            assert c.accepts(TRACTOR_ACCEL, (m.tractor_a_y,)), m

    def assert_commands_safe(self) -> None:
        """Finite, within the magnitude limits, within rate x (time between the commands)."""
        lim = self.cfg.safety.limits
        limits = (
            (lim.afs_angle_max_deg * DEG, lim.afs_rate_max_deg_s * DEG),
            (lim.yaw_moment_max_nm, lim.yaw_moment_rate_max_nm_s),
        )
        prev_t, prev = None, (0.0, 0.0)
        for cmd in self.issued:
            out = (cmd.afs_angle_rad, cmd.yaw_moment_nm)
            dt = 0.0 if prev_t is None else cmd.t_s - prev_t
            assert dt >= 0.0
            for i, (max_abs, rate) in enumerate(limits):
                assert math.isfinite(out[i]) and abs(out[i]) <= max_abs, (cmd, i)
                # the gate's stated tolerance: the 1 ns zero snap and rounding of the step
                assert abs(out[i] - prev[i]) <= rate * (dt + 1e-9) * (1 + 1e-12), (cmd, prev)
            prev_t, prev = cmd.t_s, out
