"""Tracking control laws, AFS force→angle inversion and actuator limits (doc/model.md §6, §7).

Modes
-----
``none``
    Open loop: no correction.
``pi``
    The paper's cancelling law without the estimator (``χ₂ = 0``).
``hosm``
    The paper's law ``u = G⁻¹(−K_p e − K_i I + ṙ − χ₂ − φ(x))`` with the super-twisting
    estimate ``χ₂`` of the lumped uncertainty.
``sampled``
    Sampled-data law: ``u_k`` is chosen (two Newton steps, finite-difference Jacobian) so
    that the nominal model integrated over one period from ``x_k`` with ``u_k`` held, plus
    the last one-step prediction error ``d̂_k``, lands on the desired next error
    ``e_{k+1} = e_k + h(−K_p e_k − K_i I_k)``.
``predictive``
    Model matching at the reference state with an internal model, a predictor across the
    actuators' dead time and lag, the observer's disturbance estimate where significant, and
    an engagement that stays at zero where the correction could only inject sensor noise
    (:mod:`.predictive`).

Every mode ends in the same limiter: AFS angle magnitude and rate, yaw moment magnitude and
rate. The integrator is frozen while a limit is active (conditional anti-windup).

One source for a single run and a batch: measurements, commands and the law's memory are
floats, or ``(N,)`` arrays with the nominal model's batch :mod:`.backend`. Branches on values
are selections (``where``), so a sample of a batch follows the same path as the single run.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from .errors import ConfigError
from .params import ControllerParams
from .plant import PlantModel
from .predictive import PredictiveLaw
from .reference import ReferenceModel
from .tires import pacejka
from .units import DEG

ESTIMATOR_MODES = ('hosm', 'predictive')
"""The modes whose law needs ``estimator_node``: the super-twisting estimate (``hosm``) or the
observer's (``predictive``)."""


class Measurement(NamedTuple):
    """Measured plant state used by the controller (REP 103, SI; floats or ``(N,)`` arrays).

    ``v_x_mps``: the measured speed the nominal models are evaluated at (``None``: the
    nominal model's own speed).
    """

    v_y_mps: Any
    yaw_rate_rps: Any
    implement_yaw_rate_rps: Any
    hitch_angle_rad: Any
    v_x_mps: Any = None


class Command(NamedTuple):
    """What a tick applies to the vehicle, and how it got there.

    ``afs_force_n`` is the applied AFS lateral-force increment ``Δ_f`` as the nominal tire
    sees it (equal to the command in force form); ``phi_y``, ``phi_z`` the nominal drift
    ``φ(x)`` the law evaluated (the plant stage's ground truth reuses it).
    """

    delta_c_rad: Any
    afs_force_n: Any
    yaw_moment_nm: Any
    e_y_mps: Any
    e_z_rps: Any
    nu_y: Any
    nu_z: Any
    saturated: Any
    phi_y: Any
    phi_z: Any


ZERO_ESTIMATE = (0.0, 0.0)


class Controller:
    """Stateful control law of one of the four modes.

    Parameters
    ----------
    p
        Gains, mode, period and limits.
    nominal
        The controller's (nominal) model of the tractor–implement; its backend decides
        whether the law runs on floats or on ``(N,)`` arrays.
    reference
        The reference model; the sampled law uses it to predict ``r_{k+1}`` exactly (an
        Euler prediction ``r_k + h ṙ_k`` overshoots the reference's fast mode, −816 s⁻¹).
    form
        ``'angle'``: the actuator takes the corrective angle ``δ_c`` (Δ_f is converted with
        the nominal tire); ``'force'``: the actuator takes ``Δ_f`` directly.
    max_step_s
        Largest RK4 step of the sampled law's internal predictions.
    extrapolate_steer
        Sampled law: assume the driver's angle keeps moving at its last rate over the coming
        period (``True``, a continuously moving wheel) or stays held (``False``).
    n
        Batch size (only with a batch backend): the law's memory starts as ``(n,)`` zeros.
    predictive
        The law of ``predictive`` mode (:class:`.predictive.PredictiveLaw` for ``n``
        vehicles, one for a single one); required in that mode.
    """

    def __init__(
        self,
        p: ControllerParams,
        nominal: PlantModel,
        reference: ReferenceModel,
        form: str = 'angle',
        max_step_s: float = 0.001,
        extrapolate_steer: bool = True,
        n: int | None = None,
        predictive: PredictiveLaw | None = None,
    ) -> None:
        if p.mode == 'predictive' and (predictive is None or form != 'angle'):
            raise ConfigError(
                'controller.mode predictive needs its law and plant.form: angle '
                '(it commands a steer angle through the actuator model)'
            )
        self.predictive = predictive
        self.extrapolate_steer = extrapolate_steer
        self.p = p
        self.nominal = nominal
        self.reference = reference
        self.form = form
        self.max_step_s = max_step_s
        self.xp = nominal.xp
        self.n = n
        lim = p.limits
        self._afs_max = lim.afs_angle_max_deg * DEG
        self._afs_step = lim.afs_rate_max_deg_s * DEG * p.period_s
        self._mz_max = lim.yaw_moment_max_nm
        self._mz_step = lim.yaw_moment_rate_max_nm_s * p.period_s
        tire = nominal.vehicle.front_tire
        self._tire = (tire.b, tire.c, tire.d_n, tire.alpha_max_rad)
        self.reset()

    def _zeros(self) -> Any:
        return np.zeros(self.n) if self.xp.batched else 0.0

    def reset(self) -> None:
        """Zero the integrators, the held actuator values and the sampled law's memory."""
        self.i_y = self._zeros()
        self.i_z = self._zeros()
        self.delta_c_rad = self._zeros()
        self.yaw_moment_nm = self._zeros()
        self.afs_cmd = self._zeros()  # δ_c (angle form) or Δ_f (force form) of the last tick
        # Last tick's measurement, driver angle and applied commands (sampled law).
        self._last: tuple[Measurement, float, Any, Any] | None = None
        self.mismatch: tuple[Any, Any] = (0.0, 0.0)
        if self.predictive is not None:
            self.predictive.restart()
        self.engagement: Any = self._zeros()
        """Predictive mode: the model-matching weight of the last tick."""

    def retire(self, mask: Any) -> None:
        """Zero every memory of the samples in ``mask`` (batch: samples no longer run)."""
        where = self.xp.where

        def z(a: Any) -> Any:
            return where(mask, 0.0, a)

        self.i_y, self.i_z = z(self.i_y), z(self.i_z)
        self.delta_c_rad, self.yaw_moment_nm, self.afs_cmd = (
            z(self.delta_c_rad),
            z(self.yaw_moment_nm),
            z(self.afs_cmd),
        )
        if self._last is not None:
            m, dd, afs, mz = self._last
            self._last = (Measurement(*(z(v) for v in m)), dd, z(afs), z(mz))
        self.mismatch = (z(self.mismatch[0]), z(self.mismatch[1]))
        if self.predictive is not None:
            self.predictive.retire(mask)

    # --- the tick -------------------------------------------------------------------------

    def compute(
        self,
        m: Measurement,
        delta_d_rad: float,
        r: tuple[float, float],
        r_dot: tuple[float, float],
        chi2: tuple[Any, Any] = ZERO_ESTIMATE,
        observer: Any = None,
    ) -> Command:
        """One control tick at measurement ``m``, driver angle ``δ_d`` and reference ``r, ṙ``.

        ``chi2`` is the estimator's ``(χ₂,y, χ₂,z)``; it is used only in ``hosm`` mode.
        ``observer``: predictive mode, the observer's :class:`.observer.ObserverEstimate`
        (``m`` is then its state estimate, with the filtered speed).
        """
        p = self.p
        h = p.period_s
        e_y = m.v_y_mps - r[0]
        e_z = m.yaw_rate_rps - r[1]
        phi_y, phi_z = self.nominal.drift(
            m.v_y_mps,
            m.yaw_rate_rps,
            m.implement_yaw_rate_rps,
            m.hitch_angle_rad,
            delta_d_rad,
            m.v_x_mps,
        )
        mode = p.mode
        if mode == 'predictive':
            return self._predictive(m, delta_d_rad, r, r_dot, e_y, e_z, phi_y, phi_z, observer)
        if mode == 'none':
            force_des, mz_des = self._zeros(), self._zeros()
        elif mode == 'sampled':
            # The driver's angle over the coming period, extrapolated from the last two
            # samples (the plant sees it move continuously, not held).
            last = (
                delta_d_rad if self._last is None or not self.extrapolate_steer else self._last[1]
            )
            delta_d_next = 2.0 * delta_d_rad - last
            force_des, mz_des = self._sampled_request(m, delta_d_rad, delta_d_next, r, e_y, e_z)
        else:
            chi_y, chi_z = chi2 if mode == 'hosm' else ZERO_ESTIMATE
            a_y = -p.k_p_y * e_y - p.k_i_y * self.i_y + r_dot[0] - chi_y - phi_y
            a_z = -p.k_p_z * e_z - p.k_i_z * self.i_z + r_dot[1] - chi_z - phi_z
            force_des, mz_des = self.nominal.input_for(a_y, a_z)

        delta_c, force, mz, saturated = self._limit(
            m,
            delta_d_rad,
            force_des,
            mz_des,
            angle_request=(mode == 'sampled' and self.form == 'angle'),
        )
        self.afs_cmd = delta_c if self.form == 'angle' else force
        if mode != 'none':
            where = self.xp.where
            self.i_y = where(saturated, self.i_y, self.i_y + h * e_y)
            self.i_z = where(saturated, self.i_z, self.i_z + h * e_z)
        if mode == 'sampled':
            self._last = (m, delta_d_rad, self.afs_cmd, mz)
        return self._command(delta_c, force, mz, e_y, e_z, phi_y, phi_z, r_dot, saturated)

    def _predictive(
        self,
        m: Measurement,
        delta_d_rad: Any,
        r: tuple[Any, Any],
        r_dot: tuple[Any, Any],
        e_y: Any,
        e_z: Any,
        phi_y: Any,
        phi_z: Any,
        observer: Any,
    ) -> Command:
        law = self.predictive
        assert law is not None
        if observer is None:
            raise ConfigError("controller.mode predictive needs the observer's estimate")
        req = law.request(
            delta_d_rad,
            m.v_x_mps,
            r,
            (observer.d_y, observer.d_z),
            (observer.sigma_d_y, observer.sigma_d_z),
            observer.healthy,
            (e_y, e_z),
            implement=(observer.d_i, observer.sigma_d_i),
            tractor=(m.v_y_mps, m.yaw_rate_rps),
        )
        batched = self.xp.batched
        dc_req, mz_req = (
            (req.delta_c_rad, req.yaw_moment_nm)
            if batched
            else (float(req.delta_c_rad[0]), float(req.yaw_moment_nm[0]))
        )
        delta_c, force, mz, saturated = self._limit(
            m, delta_d_rad, dc_req, mz_req, angle_request=True
        )
        law.commit(delta_c, mz)
        self.afs_cmd = delta_c
        self.engagement = req.engagement if batched else float(req.engagement[0])
        return self._command(delta_c, force, mz, e_y, e_z, phi_y, phi_z, r_dot, saturated)

    def _command(
        self,
        delta_c: Any,
        force: Any,
        mz: Any,
        e_y: Any,
        e_z: Any,
        phi_y: Any,
        phi_z: Any,
        r_dot: Any,
        saturated: Any,
    ) -> Command:
        """The tick's :class:`Command`, with the nominal error rate ``φ + G u − ṙ`` of the
        limited commands (what the estimator integrates)."""
        gu_y, gu_z = self.nominal.input_effect(force, mz)
        return Command(
            delta_c,
            force,
            mz,
            e_y,
            e_z,
            phi_y + gu_y - r_dot[0],
            phi_z + gu_z - r_dot[1],
            saturated,
            phi_y,
            phi_z,
        )

    def nominal_rate(
        self,
        m: Measurement,
        delta_d_rad: float,
        r_dot: tuple[float, float],
        delta_c_rad: Any,
        yaw_moment_nm: Any,
    ) -> tuple[Any, Any]:
        """``ν = φ(x) + G u − ṙ`` for an AFS angle and yaw moment actually applied.

        What the estimator needs when the applied input differs from the law's request
        (a safety gate ramping it); angle form: ``Δ_f`` is the nominal front tire's force
        change due to ``δ_c``.
        """
        nom = self.nominal
        force = self._front_force(m, delta_d_rad, delta_c_rad)
        phi_y, phi_z = nom.drift(
            m.v_y_mps,
            m.yaw_rate_rps,
            m.implement_yaw_rate_rps,
            m.hitch_angle_rad,
            delta_d_rad,
            m.v_x_mps,
        )
        gu_y, gu_z = nom.input_effect(force, yaw_moment_nm)
        return phi_y + gu_y - r_dot[0], phi_z + gu_z - r_dot[1]

    # --- limits ---------------------------------------------------------------------------

    def _alpha_d(self, m: Measurement, delta_d_rad: float) -> Any:
        """Front slip angle with the driver's steer alone (nominal geometry and speed)."""
        nom = self.nominal
        vx = nom.v_x_mps if m.v_x_mps is None else m.v_x_mps
        return delta_d_rad - (m.v_y_mps + nom.vehicle.l_f_t_m * m.yaw_rate_rps) / vx

    def _front_force(self, m: Measurement, delta_d_rad: float, delta_c_rad: Any) -> Any:
        """Nominal front-tire force change ``Δ_f`` caused by the corrective angle ``δ_c``."""
        xp = self.xp
        b, c, d, _ = self._tire
        alpha_d = self._alpha_d(m, delta_d_rad)
        return pacejka(b, c, d, alpha_d + delta_c_rad, xp) - pacejka(b, c, d, alpha_d, xp)

    def _limit(
        self, m: Measurement, delta_d_rad: float, afs_request: Any, mz_des: Any, angle_request: bool
    ) -> tuple[Any, Any, Any, Any]:
        """Apply the actuator limits; returns ``(δ_c, Δ_f applied, M_z, saturated)``.

        ``afs_request`` is an angle ``δ_c`` if ``angle_request`` else a force ``Δ_f``, which is
        turned into an angle on the monotone branch of the nominal front tire (the request is
        saturated at ``±α_max`` at or beyond its peak force ``D``).
        """
        xp = self.xp
        b, c, d, alpha_max = self._tire
        alpha_d = self._alpha_d(m, delta_d_rad)
        f_d = pacejka(b, c, d, alpha_d, xp)
        if angle_request:
            delta_c = afs_request
            saturated: Any = xp.full_like(delta_c, 0.0) != 0.0
        else:
            ratio = (f_d + afs_request) / d
            saturated = xp.fabs(ratio) >= 1.0
            inside = xp.tan(xp.asin(xp.where(saturated, 0.0, ratio)) / c) / b
            delta_c = xp.where(saturated, xp.copysign(alpha_max, ratio), inside) - alpha_d
        lo = xp.maximum(-self._afs_max, self.delta_c_rad - self._afs_step)
        hi = xp.minimum(self._afs_max, self.delta_c_rad + self._afs_step)
        out = xp.logical_not((lo <= delta_c) & (delta_c <= hi))
        delta_c = xp.where(out, xp.clip(delta_c, lo, hi), delta_c)
        force = pacejka(b, c, d, alpha_d + delta_c, xp) - f_d
        lo = xp.maximum(-self._mz_max, self.yaw_moment_nm - self._mz_step)
        hi = xp.minimum(self._mz_max, self.yaw_moment_nm + self._mz_step)
        out_mz = xp.logical_not((lo <= mz_des) & (mz_des <= hi))
        mz = xp.where(out_mz, xp.clip(mz_des, lo, hi), mz_des)
        self.delta_c_rad = delta_c
        self.yaw_moment_nm = mz
        return delta_c, force, mz, saturated | out | out_mz

    # --- sampled-data law -----------------------------------------------------------------

    def _predict(
        self, m: Measurement, delta_d_rad: float, delta_d_next_rad: float, afs_cmd: Any, mz: Any
    ) -> tuple[Any, Any]:
        """Nominal ``(v_y, ω_t)`` one period ahead with ``(afs_cmd, M_z)`` held and the
        driver's angle ramping to ``delta_d_next_rad``."""
        zero = 0.0
        x = (
            m.v_y_mps,
            m.yaw_rate_rps,
            m.implement_yaw_rate_rps,
            m.hitch_angle_rad,
            zero,
            zero,
            zero,
        )
        ramp = delta_d_next_rad - delta_d_rad
        if self.form == 'angle':
            x1 = self.nominal.step_dynamics(
                x,
                self.p.period_s,
                delta_d_rad + afs_cmd,
                0.0,
                mz,
                self.max_step_s,
                delta_d_rad + afs_cmd + ramp,
                m.v_x_mps,
            )
        else:
            x1 = self.nominal.step_dynamics(
                x,
                self.p.period_s,
                delta_d_rad,
                afs_cmd,
                mz,
                self.max_step_s,
                delta_d_next_rad,
                m.v_x_mps,
            )
        return x1[0], x1[1]

    def _predict_candidates(
        self,
        m: Measurement,
        delta_d_rad: float,
        delta_d_next_rad: float,
        candidates: list[tuple[Any, Any]],
    ) -> list[tuple[Any, Any]]:
        """:meth:`_predict` for several ``(afs_cmd, M_z)``; a batch stacks them into one
        prediction of ``len(candidates) × N`` samples (fewer, larger array operations)."""
        if not self.xp.batched:
            return [self._predict(m, delta_d_rad, delta_d_next_rad, a, z) for a, z in candidates]
        k = len(candidates)
        n = np.shape(m.v_y_mps)[0]

        def tile(v: Any) -> Any:
            return np.tile(np.broadcast_to(v, (n,)), k) if np.ndim(v) else v

        stacked = Measurement(*(tile(v) if v is not None else None for v in m))
        afs = np.concatenate([np.broadcast_to(a, (n,)) for a, _ in candidates])
        mz = np.concatenate([np.broadcast_to(z, (n,)) for _, z in candidates])
        f_y, f_z = self._predict(stacked, tile(delta_d_rad), tile(delta_d_next_rad), afs, mz)
        return [(f_y[j * n : (j + 1) * n], f_z[j * n : (j + 1) * n]) for j in range(k)]

    def _sampled_request(
        self,
        m: Measurement,
        delta_d_rad: float,
        delta_d_next_rad: float,
        r: tuple[float, float],
        e_y: Any,
        e_z: Any,
    ) -> tuple[Any, Any]:
        p = self.p
        h = p.period_s
        xp = self.xp
        if self._last is not None:
            # One-step prediction error of the nominal model over the last period, with the
            # driver's angle as it actually moved: what remains is model mismatch.
            m_last, dd_last, afs_last, mz_last = self._last
            dd_end = delta_d_rad if self.extrapolate_steer else dd_last
            pred = self._predict(m_last, dd_last, dd_end, afs_last, mz_last)
            self.mismatch = (m.v_y_mps - pred[0], m.yaw_rate_rps - pred[1])
        d_y, d_z = self.mismatch
        # Desired next state: the reference one period ahead plus the desired next error.
        r_next = self.reference.step(
            r, h, delta_d_rad, self.max_step_s, delta_d_next_rad, m.v_x_mps
        )
        want_y = r_next[0] + e_y + h * (-p.k_p_y * e_y - p.k_i_y * self.i_y) - d_y
        want_z = r_next[1] + e_z + h * (-p.k_p_z * e_z - p.k_i_z * self.i_z) - d_z
        u0 = self.afs_cmd
        u1 = self.yaw_moment_nm
        eps0 = 1e-5 if self.form == 'angle' else 10.0
        eps1 = 10.0
        active: Any = True
        for _ in range(p.newton_steps):
            f0, fa, fb = self._predict_candidates(
                m, delta_d_rad, delta_d_next_rad, [(u0, u1), (u0 + eps0, u1), (u0, u1 + eps1)]
            )
            j00, j10 = (fa[0] - f0[0]) / eps0, (fa[1] - f0[1]) / eps0
            j01, j11 = (fb[0] - f0[0]) / eps1, (fb[1] - f0[1]) / eps1
            det = j00 * j11 - j01 * j10
            # Stop iterating (per sample) where the Jacobian is singular or not finite.
            active = active & (det != 0.0) & xp.isfinite(det)
            if not xp.any(active):
                break
            det = xp.where(active, det, 1.0)
            r0, r1 = want_y - f0[0], want_z - f0[1]
            u0 = xp.where(active, u0 + (j11 * r0 - j01 * r1) / det, u0)
            u1 = xp.where(active, u1 + (-j10 * r0 + j00 * r1) / det, u1)
        return u0, u1
