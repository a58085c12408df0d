"""The predictive model-matching law for a real tractor (``controller.mode: predictive``).

The paper's law cancels the nominal drift at the *measured* state, so sensor noise becomes
commanded correction and, with actuator dead time, the loop it closes is unstable. This law
keeps the tractor's own stable tire dynamics and corrects only what makes the tractor
differ from the ideal one. Per period (doc/model.md §11, **Law**, where each step's reasons
and measurements are):

1. **Internal models**: the nominal tractor–implement ``x_m`` (corrected) and ``x_0``
   (uncorrected), driven by the measured driver's angle as the tractor received it
   (:func:`.reference.mean_driver_angle`), the filtered speed and the actuator outputs of
   :class:`ActuatorModel`; with a late driver's angle they and the observer run behind by
   its latency (:func:`.observer.driver_lag_ticks`).
2. **Predictor**: ``x_m`` and the reference ``r`` integrated over the actuators' dead time
   plus lag (plus the periods run behind), the driver's angle held, by exponential Euler
   steps; under a zero-order hold half a period more (:data:`HELD_MATCH_SHARE`).
3. **Model matching** at the predicted reference state:

       u = G⁻¹ ( ṙ_p − φ(r_p, ω_i,p, θ_p) − d̂ − K (x_m,p − r_p) )

4. **Disturbance feedback** ``d̂`` from the observer (:mod:`.observer`), low-passed, used
   only beyond ``significance`` of its standard deviation and while the observer is healthy
   (the implement's channel ``d̂_i`` alike).
5. **Do no harm**: the whole correction weighted by ``w ∈ [0, 1]``, rising with the
   tracking error of ``x_0`` or of the observer's estimate above the floors
   ``engage_error_y_mps`` / ``engage_error_z_rps``; nothing is applied below them.
6. **Command shaping**: commands to an actuator faster than ``command_lag_s`` low-passed
   by the difference, and both relaxed over at least ``relaxation_s``.
7. **The front tire on the rising side of its curve**: the plan keeps the predicted front
   slip below the slip of ``1 − front_grip_reserve``, a backstop keeps the observed one
   below that of ``1 − front_grip_backstop``.

Everything is scheduled on the measured (filtered) speed; the gate enforces the validated
speed range. Values are numpy arrays of shape ``(N,)`` (one vehicle: ``N = 1``).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .actuators import Actuator
from .backend import BATCH
from .observer import exponential_euler
from .params import Config
from .plant import PlantModel
from .reference import ReferenceModel, mean_driver_angle
from .tires import pacejka
from .units import DEG

REACH = 0.98
"""Fraction of a magnitude limit the law's request may use (the limiter keeps the rest)."""


class ActuatorModel:
    """The controller's model of its two actuators, at the control period.

    The same :class:`.actuators.Actuator` as the simulated plant's (dead time rounded to
    periods, first-order lag, dead band, limit), advanced once per period with the command of
    that period. The estimator node runs one on the commands it receives, the law one on the
    commands it issues: the same inputs give the same applied values.
    """

    def __init__(self, cfg: Config, n: int) -> None:
        from collections import deque

        from .observer import driver_lag_ticks

        a, lim, h = cfg.actuators, cfg.controller.limits, cfg.controller.period_s
        zero = np.zeros(n)
        self.behind = driver_lag_ticks(cfg)
        self._past: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.behind + 1)
        self.afs = Actuator(
            a.afs.lag_s,
            a.afs.dead_time_s,
            a.afs.dead_band_deg * DEG,
            lim.afs_angle_max_deg * DEG,
            h,
            BATCH,
            zero,
        )
        self.rtv = Actuator(
            a.rtv.lag_s,
            a.rtv.dead_time_s,
            a.rtv.dead_band_nm,
            lim.yaw_moment_max_nm,
            h,
            BATCH,
            zero,
        )
        self.applied = (zero.copy(), zero.copy())
        """``(δ_c, M_z)`` the actuators apply over the coming period."""
        self.command = (zero.copy(), zero.copy())
        """The last commands."""
        self.horizon = max(self.afs.dead_time_substeps, self.rtv.dead_time_substeps) + int(
            round(max(a.afs.lag_s, a.rtv.lag_s) / h)
        )
        """``n_p``: periods of dead time plus lag (the predictor's horizon)."""

    def push(self, delta_c_rad: Any, yaw_moment_nm: Any) -> tuple[np.ndarray, np.ndarray]:
        """The commands of this period; returns the values applied over it."""
        self._before = (self.afs.snapshot(), self.rtv.snapshot(), self.applied, self.command)
        n = self.applied[0].shape[0]
        dc = np.broadcast_to(np.asarray(delta_c_rad, float), (n,)).copy()
        mz = np.broadcast_to(np.asarray(yaw_moment_nm, float), (n,)).copy()
        self.command = (dc, mz)
        self.applied = (
            np.asarray(self.afs.substeps(dc, 1)[0]),
            np.asarray(self.rtv.substeps(mz, 1)[0]),
        )
        self._past.append(self.applied)
        return self.applied

    def applied_behind(self) -> tuple[np.ndarray, np.ndarray]:
        """What was applied over the period ending :attr:`behind` periods ago (the input of
        a model that runs that far behind; :attr:`applied` itself when it runs on time)."""
        if len(self._past) > self.behind:
            return self._past[-1 - self.behind]
        zero = np.zeros_like(self.applied[0])
        return (zero, zero.copy())

    def applied_since_behind(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """What was applied over each of the last :attr:`behind` periods, oldest first (the
        periods a model that runs behind predicts across before those still to come)."""
        if not self.behind:
            return []
        past = list(self._past)[-self.behind :]
        zero = np.zeros_like(self.applied[0])
        return [(zero, zero.copy())] * (self.behind - len(past)) + past

    def amend(self, delta_c_rad: Any, yaw_moment_nm: Any) -> tuple[np.ndarray, np.ndarray]:
        """Replace the commands of the last :meth:`push` (what went out on the bus after the
        safety gate, instead of the law's request)."""
        afs, rtv, self.applied, self.command = self._before
        self.afs.restore(afs)
        self.rtv.restore(rtv)
        self._past.pop()
        return self.push(delta_c_rad, yaw_moment_nm)

    def future(self, periods: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """The applied values over the next ``periods`` periods if the last command is held
        (the commands in flight first); the model itself is left unchanged."""
        dc, mz = self.command
        return [
            (np.asarray(a), np.asarray(b))
            for a, b in zip(self.afs.preview(dc, periods), self.rtv.preview(mz, periods))
        ]

    def retire(self, mask: Any) -> None:
        self.afs.retire(mask)
        self.rtv.retire(mask)
        self.applied = tuple(np.where(mask, 0.0, v) for v in self.applied)  # type: ignore
        self.command = tuple(np.where(mask, 0.0, v) for v in self.command)  # type: ignore
        for i, (dc, mz) in enumerate(self._past):
            self._past[i] = (np.where(mask, 0.0, dc), np.where(mask, 0.0, mz))


class Request(NamedTuple):
    """What the law asks of the actuators for this period (``(N,)`` arrays)."""

    delta_c_rad: np.ndarray
    yaw_moment_nm: np.ndarray
    engagement: np.ndarray
    """The model-matching weight ``w``."""
    d_used_y: np.ndarray
    """The disturbance estimate past the significance threshold (applied with the weight
    ``engagement``)."""
    d_used_z: np.ndarray


HELD_MATCH_SHARE = 0.5
"""Where the driver's angle is held over each period (``plant.steer_hold: zero_order``): the
share of the period, past the horizon, at which the command held over it is matched (its
middle; doc/model.md §11, "What the law assumes about the driver's input")."""

PREDICTION_BLOCKS = 4
"""The predictor integrates its horizon in at most this many exponential Euler steps."""


def _blocks(periods: int) -> list[int]:
    """``periods`` split into at most :data:`PREDICTION_BLOCKS` near-equal blocks."""
    m = min(periods, PREDICTION_BLOCKS)
    base, extra = divmod(periods, m)
    return [base + 1] * extra + [base] * (m - extra)


def garrote(value: np.ndarray, width: np.ndarray) -> np.ndarray:
    """The non-negative garrote ``v max(0, 1 − (width/v)²)``: zero within ``±width``, and
    nearly ``v`` itself well beyond it (a soft threshold ``v − width`` would under-correct a
    large, certain disturbance by ``width``)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        shrink = np.where(np.abs(value) > width, 1.0 - (width / value) ** 2, 0.0)
    out: np.ndarray = value * np.maximum(shrink, 0.0)
    return out


class PredictiveLaw:
    """The law of the module docstring, for ``n`` vehicles.

    Parameters
    ----------
    cfg
        The run (nominal vehicle, reference tires, actuators, limits, ``cfg.predictive``).
    n
        Number of vehicles.
    """

    def __init__(self, cfg: Config, n: int = 1) -> None:
        self.cfg = cfg
        self.n = n
        p = cfg.predictive
        self.h_s = cfg.controller.period_s
        self.model = PlantModel(cfg.vehicle, cfg.scenario.v_x_mps, backend=BATCH)
        self.reference = ReferenceModel(cfg.vehicle, cfg.reference, cfg.scenario.v_x_mps, BATCH)
        self.floor = (p.engage_error_y_mps, p.engage_error_z_rps)
        self.release = float(np.exp(-self.h_s / p.release_s)) if p.release_s > 0 else 0.0
        self.significance = p.significance
        self.d_filter = (
            1.0 - float(np.exp(-self.h_s / p.disturbance_filter_s))
            if p.disturbance_filter_s > 0
            else 1.0
        )
        self.k = (p.k_y, p.k_z)
        self.k_i = (p.k_i_y, p.k_i_z)
        lags = (cfg.actuators.afs.lag_s, cfg.actuators.rtv.lag_s)
        shaping = [
            1.0 - math.exp(-self.h_s / (p.command_lag_s - lag)) if p.command_lag_s > lag else 1.0
            for lag in lags
        ]
        if p.relaxation_s > 0.0:
            relax = 1.0 - math.exp(-self.h_s / p.relaxation_s)
            shaping = [min(weight, relax) for weight in shaping]
        self.shaping = tuple(shaping)
        """Per channel ``(δ_c, M_z)``: the weight of the new request in the shaped command
        (1: unshaped)."""
        lim = cfg.controller.limits
        self.afs_max = lim.afs_angle_max_deg * DEG
        self.mz_max = lim.yaw_moment_max_nm
        tire = cfg.vehicle.front_tire
        self._tire = (tire.b, tire.c, tire.d_n, tire.alpha_max_rad)
        self.slip_limit = self._grip_slip(p.front_grip_reserve)
        """The front slip at ``1 − front_grip_reserve`` of the tire's peak force (rad): the
        limit of the predicted slip the allocation plans with."""
        self.slip_backstop = self._grip_slip(p.front_grip_backstop)
        """The front slip at ``1 − front_grip_backstop`` of the peak force (rad): the limit of
        the slip at the observer's estimate now, which the angle the law asks for never
        passes."""
        self.offset_filter = 1.0 - math.exp(-self.h_s / p.slip_offset_filter_s)
        self._lf = cfg.vehicle.l_f_t_m
        self.first_order = cfg.plant.steer_hold == 'first_order'
        self.actuators = ActuatorModel(cfg, n)
        self.reset()

    def _grip_slip(self, reserve: float) -> float:
        """The front slip at which the tire gives ``1 − reserve`` of its peak force (rad):
        ``tan(asin(1 − reserve)/C)/B``, the tire's shape alone (``reserve`` 0: the peak)."""
        tire = self.cfg.vehicle.front_tire
        return (
            math.tan(math.asin(1.0 - reserve) / tire.c) / tire.b
            if reserve > 0.0
            else tire.alpha_max_rad
        )

    def restart(self) -> None:
        """Start a new engagement: nothing engaged, no integral trim, the rate limiter's
        memory at zero. The internal models and the actuator model keep running: they
        follow the tractor and the commands on the bus whatever the gate does."""
        n = self.n
        self.level = np.zeros(n)
        self.integral = np.zeros((n, 2))

    def amend(self, delta_c_rad: Any, yaw_moment_nm: Any) -> None:
        """The commands that actually went out after :meth:`commit` (by wire: the safety
        gate's output): the actuator model carries those."""
        self.actuators.amend(delta_c_rad, yaw_moment_nm)

    def reset(self) -> None:
        """Internal models at rest, nothing engaged, the actuator model at zero."""
        n = self.n
        self.actuators = ActuatorModel(self.cfg, n)
        self.x_m = np.zeros((n, 4))
        self.x_0 = np.zeros((n, 4))
        self.level = np.zeros(n)
        self.d_used = np.zeros((n, 3))
        """``(d_y, d_z, d_i)`` past the significance threshold."""
        self.d_slow = np.zeros((n, 3))
        self.sigma_slow = np.zeros((n, 3))
        self.error_slow = np.zeros((n, 2))
        self.integral = np.zeros((n, 2))
        self.slip_offset = np.zeros(n)
        """The low-passed front slip at the observer's estimate minus the internal model's
        (rad)."""
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (δ_d, v_x) of last tick
        self._a: np.ndarray | None = None

    def retire(self, mask: Any) -> None:
        mask = np.asarray(mask, dtype=bool)
        self.actuators.retire(mask)
        self.x_m = np.where(mask[:, None], 0.0, self.x_m)
        self.x_0 = np.where(mask[:, None], 0.0, self.x_0)
        self.level = np.where(mask, 0.0, self.level)
        self.d_used = np.where(mask[:, None], 0.0, self.d_used)
        self.d_slow = np.where(mask[:, None], 0.0, self.d_slow)
        self.sigma_slow = np.where(mask[:, None], 0.0, self.sigma_slow)
        self.error_slow = np.where(mask[:, None], 0.0, self.error_slow)
        self.integral = np.where(mask[:, None], 0.0, self.integral)
        self.slip_offset = np.where(mask, 0.0, self.slip_offset)

    # --- models -------------------------------------------------------------------------

    def _rates(
        self, x: np.ndarray, delta_f: np.ndarray, mz: np.ndarray, v_x: np.ndarray, d: np.ndarray
    ) -> np.ndarray:
        a = self.model.accelerations(x[:, 0], x[:, 1], x[:, 2], x[:, 3], delta_f, 0.0, mz, v_x)
        return np.stack(
            (a[0] + d[:, 0], a[1] + d[:, 1], a[2] + d[:, 2], x[:, 1] - x[:, 2]), axis=-1
        )

    def _jacobian(
        self, x: np.ndarray, delta_f: np.ndarray, mz: np.ndarray, v_x: np.ndarray
    ) -> np.ndarray:
        """Jacobian ``A`` ``(N, 4, 4)`` of the nominal model's rates at ``x`` (central
        differences, all eight perturbed states in one evaluation)."""
        n = x.shape[0]
        steps = 1e-6 * np.maximum(1.0, np.abs(x))
        shifts = np.concatenate(
            [sign * np.eye(4)[j] * steps for j in range(4) for sign in (1.0, -1.0)]
        )  # (8N, 4)
        stacked = np.tile(x, (8, 1)) + shifts
        rates = self._rates(
            stacked, np.tile(delta_f, 8), np.tile(mz, 8), np.tile(v_x, 8), np.zeros((8 * n, 3))
        ).reshape(4, 2, n, 4)
        return np.transpose((rates[:, 0] - rates[:, 1]) / (2.0 * steps.T[:, :, None]), (1, 2, 0))

    def _reference_jacobian(self, r: np.ndarray, delta: np.ndarray, v_x: np.ndarray) -> np.ndarray:
        n = r.shape[0]
        steps = 1e-7 * np.maximum(1.0, np.abs(r))
        a = np.zeros((n, 2, 2))
        for j in range(2):
            up, down = r.copy(), r.copy()
            up[:, j] += steps[:, j]
            down[:, j] -= steps[:, j]
            fu = np.stack(self.reference.derivative((up[:, 0], up[:, 1]), delta, v_x), -1)
            fd = np.stack(self.reference.derivative((down[:, 0], down[:, 1]), delta, v_x), -1)
            a[:, :, j] = (fu - fd) / (2 * steps[:, j : j + 1])
        return a

    # --- the tick -----------------------------------------------------------------------

    def request(
        self,
        delta_d_rad: Any,
        v_x_mps: Any,
        r: tuple[Any, Any],
        d_hat: tuple[Any, Any],
        sigma_d: tuple[Any, Any],
        healthy: Any,
        error: tuple[Any, Any] = (0.0, 0.0),
        implement: tuple[Any, Any] = (0.0, 0.0),
        tractor: tuple[Any, Any] | None = None,
    ) -> Request:
        """The actuator commands wanted for this period (before the limiter).

        ``delta_d_rad``: the measured driver angle; ``v_x_mps``: the filtered measured
        speed; ``r``: the reference now; ``d_hat``, ``sigma_d``, ``healthy``: the
        observer's disturbance estimate ``(d_y, d_z)``, its standard deviation and health;
        ``error``: the observer's tracking error; ``implement``: the observer's implement
        uncertainty ``d_i`` and its standard deviation; ``tractor``: the observer's
        ``(v̂_y, ω̂_t)``, for the front slip limits (none: no limit, and the slip offset
        of the plan held). Call :meth:`commit` with the limited commands afterwards.
        """
        n = self.n

        def col(v: Any) -> np.ndarray:
            return np.broadcast_to(np.asarray(v, float), (n,)).copy()

        dd, vx = col(delta_d_rad), col(v_x_mps)
        r_now = np.stack((col(r[0]), col(r[1])), axis=-1)
        # 1. The internal models over the last period (its driver angle, speed, outputs).
        # One linearisation per tick, at the corrected model's state, serves its update, the
        # uncorrected model's and the prediction (all near the same operating point).
        if self._last is not None:
            dd_l, vx_l = self._last
            dd_l = mean_driver_angle(dd_l, dd, self.first_order)  # as the reference has it
            # The models run as far behind as the driver's angle that drives them.
            dc_a, mz_a = self.actuators.applied_behind()
            self._a = self._jacobian(self.x_m, dd_l + dc_a, mz_a, vx_l)
            phi = exponential_euler(self._a, self.h_s)[1]
            self.x_m = self.x_m + np.einsum(
                'nij,nj->ni', phi, self._rates(self.x_m, dd_l + dc_a, mz_a, vx_l, self.d_used)
            )
            zero = np.zeros(n)
            self.x_0 = self.x_0 + np.einsum(
                'nij,nj->ni', phi, self._rates(self.x_0, dd_l, zero, vx_l, np.zeros((n, 3)))
            )
        self._last = (dd, vx)
        # 2. The disturbance estimate, where it is significant and the observer healthy.
        # Low-pass first (only what changes slower than the loop can act is cancelled), then
        # the significance threshold on the filtered value with the filtered deviation.
        ok = np.broadcast_to(np.asarray(healthy, dtype=bool), (n,))
        alpha = self.d_filter
        d_now = np.stack((col(d_hat[0]), col(d_hat[1]), col(implement[0])), axis=-1)
        s_now = np.stack((col(sigma_d[0]), col(sigma_d[1]), col(implement[1])), axis=-1)
        self.d_slow = np.where(ok[:, None], self.d_slow + alpha * (d_now - self.d_slow), 0.0)
        self.sigma_slow = self.sigma_slow + alpha * (s_now - self.sigma_slow)
        self.d_used = garrote(self.d_slow, self.significance * self.sigma_slow)
        e_obs = np.stack((col(error[0]), col(error[1])), axis=-1)
        # 3. Engagement from the tracking error of the uncorrected model and of the
        # observer's estimate (low-passed like the disturbance).
        self.error_slow = self.error_slow + alpha * (e_obs - self.error_slow)
        e0 = np.abs(self.x_0[:, :2] - r_now)
        seen = np.maximum(e0, np.abs(self.error_slow))
        m = np.maximum(seen[:, 0] / self.floor[0], seen[:, 1] / self.floor[1])
        self.level = np.maximum(m, self.level * self.release)
        w = np.clip(self.level - 1.0, 0.0, 1.0)
        # Integral trim of the observer's tracking error while a disturbance is cancelled
        # (what the disturbance estimate's own bias leaves); it decays otherwise.
        active = np.any(self.d_used[:, :2] != 0.0, axis=1) & (w > 0.0)
        self.integral = np.where(
            active[:, None], self.integral + self.h_s * e_obs, self.integral * self.release
        )
        # 4. Predict the model and the reference n_p periods ahead, the driver's angle held
        # (and the periods the models run behind more, across what was applied over them).
        n_p = self.actuators.horizon + self.actuators.behind
        x, rr = self.x_m.copy(), r_now.copy()
        # Held over each period (zero-order hold), the driver's angle steps at the sample and
        # the fast tire modes settle within the period: half a period more, so that the
        # command, held over the period it acts in, is matched at that period's middle
        # (doc/model.md §11, "What the law assumes about the driver's input").
        half = 0.0 if self.first_order else HELD_MATCH_SHARE
        future = self.actuators.applied_since_behind() + self.actuators.future(
            self.actuators.horizon + (half > 0.0)
        )
        if n_p or half:
            a = (
                self._a
                if self._a is not None
                else self._jacobian(x, dd + future[0][0], future[0][1], vx)
            )
            a_r = self._reference_jacobian(rr, dd, vx)
            phis: dict[float, tuple[np.ndarray, np.ndarray]] = {}
            start = 0
            # In at most PREDICTION_BLOCKS exponential Euler steps, each with the mean of
            # the actuator outputs over its periods; then the half period.
            for size in (_blocks(n_p) if n_p else []) + ([half] if half else []):
                if size not in phis:
                    phis[size] = (
                        exponential_euler(a, size * self.h_s)[1],
                        exponential_euler(a_r, size * self.h_s)[1],
                    )
                phi, phi_r = phis[size]
                block = future[start : start + max(1, int(size))]
                dc_a = np.asarray(sum(f[0] for f in block)) / len(block)
                mz_a = np.asarray(sum(f[1] for f in block)) / len(block)
                start += int(size)
                x = x + np.einsum(
                    'nij,nj->ni', phi, self._rates(x, dd + dc_a, mz_a, vx, self.d_used)
                )
                rr = rr + np.einsum(
                    'nij,nj->ni',
                    phi_r,
                    np.stack(self.reference.derivative((rr[:, 0], rr[:, 1]), dd, vx), -1),
                )
        self.predicted = x
        """The internal model's state predicted ``n_p`` periods ahead, and half a period more
        where the driver's angle is held (diagnostics, tests)."""
        # 5. Model matching at the predicted reference state.
        r_dot = np.stack(self.reference.derivative((rr[:, 0], rr[:, 1]), dd, vx), -1)
        phi_y, phi_z = self.model.drift(rr[:, 0], rr[:, 1], x[:, 2], x[:, 3], dd, vx)
        e_p = x[:, :2] - rr
        ff = self.model.input_for(
            r_dot[:, 0] - phi_y - self.k[0] * e_p[:, 0], r_dot[:, 1] - phi_z - self.k[1] * e_p[:, 1]
        )
        fd = self.model.input_for(
            -self.d_used[:, 0] - self.k_i[0] * self.integral[:, 0],
            -self.d_used[:, 1] - self.k_i[1] * self.integral[:, 1],
        )
        force = w * (ff[0] + fd[0])
        mz = w * (ff[1] + fd[1])
        # 6. Within the actuators' reach: the commands closest to the wanted accelerations
        # (weighted least squares in (v̇_y, ω̇_t), box-constrained). When the yaw moment is
        # at its limit, the AFS force is the one that best serves both channels, not the one
        # the unconstrained solution pairs with a yaw moment that is not available.
        b, c, d, alpha_max = self._tire
        alpha_d = dd - (x[:, 0] + self._lf * x[:, 1]) / vx
        f_d = self._front_force(alpha_d)
        # The corrective angle's range: the AFS limit and, with the observer's estimate of
        # the tractor, the front tire kept on the rising side of its curve. The tire's shape
        # (B, C) sets the slips, not its grip: they hold on wet ground, where the model's
        # slip is not the tractor's. Two ranges (0 always in both: the angle never has to
        # move the other way to stay there):
        # - the backstop: the angle may not take the front slip at the observer's estimate
        #   now beyond the slip of (1 − backstop) of the peak force;
        # - the plan, within it: the allocation keeps the slip predicted for when the
        #   command acts (the internal model's, corrected by the low-passed offset of the
        #   observer's from the model's) below the slip of (1 − reserve). Planning at the
        #   observed slip instead closes a loop through the tractor and the actuators' delay
        #   that the allocation's trade of yaw moment for the nominal tire's force drives at
        #   a gain near 1: a 1.6 Hz limit cycle on a wet slope (doc/model.md §11, item 9).
        dc_lo: float | np.ndarray = -self.afs_max
        dc_hi: float | np.ndarray = self.afs_max
        plan_lo, plan_hi = dc_lo, dc_hi
        if tractor is not None:
            slip_d = dd - (col(tractor[0]) + self._lf * col(tractor[1])) / vx
            slip_m = dd - (self.x_m[:, 0] + self._lf * self.x_m[:, 1]) / vx
            self.slip_offset = self.slip_offset + self.offset_filter * (
                slip_d - slip_m - self.slip_offset
            )
            if self.slip_backstop < alpha_max:
                dc_lo, dc_hi = plan_lo, plan_hi = self._angle_range(self.slip_backstop, slip_d)
            if self.slip_limit < alpha_max:
                lo, hi = self._angle_range(self.slip_limit, alpha_d + self.slip_offset)
                plan_lo, plan_hi = np.maximum(lo, dc_lo), np.minimum(hi, dc_hi)
        lo_f = self._front_force(np.clip(alpha_d + plan_lo, -alpha_max, alpha_max)) - f_d
        hi_f = self._front_force(np.clip(alpha_d + plan_hi, -alpha_max, alpha_max)) - f_d
        want = np.stack(self.model.input_effect(force, mz), axis=-1)  # the accelerations
        force, mz = self._allocate(
            want,
            (REACH * lo_f, REACH * hi_f),
            (-REACH * self.mz_max, REACH * self.mz_max),
            (force, mz),
        )
        # 7. The corrective angle that gives Δ_f at the predicted state (nominal tire), in
        # the backstop's range.
        ratio = np.clip((f_d + force) / d, -1.0, 1.0)
        alpha = np.where(
            np.abs(ratio) >= 1.0, np.copysign(alpha_max, ratio), np.tan(np.arcsin(ratio) / c) / b
        )
        target = np.clip(alpha - alpha_d, dc_lo, dc_hi)
        # 8. Shaping and relaxation: toward the request from the last command on the bus.
        last = self.actuators.command
        dc = last[0] + self.shaping[0] * (target - last[0])
        mz = last[1] + self.shaping[1] * (mz - last[1])
        return Request(dc, mz, w, self.d_used[:, 0], self.d_used[:, 1])

    def _angle_range(self, limit: float, slip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The corrective angles within the AFS limit that keep ``slip + δ_c`` within
        ``±limit``, and never exclude ``δ_c = 0`` (rad)."""
        return (
            np.clip(-limit - slip, -self.afs_max, 0.0),
            np.clip(limit - slip, 0.0, self.afs_max),
        )

    def _front_force(self, alpha: np.ndarray) -> np.ndarray:
        """The nominal front tire's lateral force at slip ``alpha`` (N)."""
        b, c, d, _ = self._tire
        out: np.ndarray = pacejka(b, c, d, alpha, BATCH)
        return out

    def _allocate(
        self,
        want: np.ndarray,
        force_box: tuple[np.ndarray, np.ndarray],
        mz_box: tuple[float, float],
        free: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(Δ_f, M_z)`` in the boxes minimising ``‖W (G u − want)‖²``, ``W`` the inverse of
        the engagement floors (errors of equal weight at equal multiples of the floors;
        accelerations ÷ 1 s). ``free`` is the unconstrained solution ``G⁻¹ want``."""
        g = self.model.g  # (2, 2)
        wy, wz = 1.0 / self.floor[0], 1.0 / self.floor[1]
        lo_f, hi_f = force_box
        lo_m, hi_m = mz_box
        f0, m0 = free
        inside = (lo_f <= f0) & (f0 <= hi_f) & (lo_m <= m0) & (m0 <= hi_m)
        if inside.all():
            return f0, m0

        def cost(f: np.ndarray, m: np.ndarray) -> np.ndarray:
            ry = g[0, 0] * f + g[0, 1] * m - want[:, 0]
            rz = g[1, 0] * f + g[1, 1] * m - want[:, 1]
            return np.asarray((wy * ry) ** 2 + (wz * rz) ** 2)

        def best_other(
            col_fixed: int, value: np.ndarray, lo: np.ndarray, hi: np.ndarray
        ) -> np.ndarray:
            # 1-D weighted least squares for the other command, then clipped to its box.
            other = 1 - col_fixed
            ay = want[:, 0] - g[0, col_fixed] * value
            az = want[:, 1] - g[1, col_fixed] * value
            num = wy**2 * g[0, other] * ay + wz**2 * g[1, other] * az
            den = wy**2 * g[0, other] ** 2 + wz**2 * g[1, other] ** 2
            return np.asarray(np.clip(num / den, lo, hi))

        lo_m_a, hi_m_a = np.full_like(f0, lo_m), np.full_like(f0, hi_m)
        m_fix = np.clip(m0, lo_m, hi_m)
        f_fix = np.clip(f0, lo_f, hi_f)
        cands = [
            (best_other(1, m_fix, lo_f, hi_f), m_fix),
            (f_fix, best_other(0, f_fix, lo_m_a, hi_m_a)),
        ]
        costs = np.stack([cost(f, m) for f, m in cands])
        pick = np.argmin(costs, axis=0)
        f = np.where(pick == 0, cands[0][0], cands[1][0])
        m = np.where(pick == 0, cands[0][1], cands[1][1])
        return np.where(inside, f0, f), np.where(inside, m0, m)

    def commit(self, delta_c_rad: Any, yaw_moment_nm: Any) -> tuple[np.ndarray, np.ndarray]:
        """The commands actually issued (after the limiter); returns the values the
        actuator model says are applied over the coming period."""
        return self.actuators.push(delta_c_rad, yaw_moment_nm)
