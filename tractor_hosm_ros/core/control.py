"""Tracking control laws, AFS force→angle inversion and actuator limits (MODEL §6, §7).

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

Every mode ends in the same limiter: AFS angle magnitude and rate, yaw moment magnitude and
rate. The integrator is frozen while a limit is active (conditional anti-windup).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .params import ControllerParams
from .plant import PlantModel, State
from .reference import ReferenceModel
from .tires import inverse_force, lateral_force

DEG = math.pi / 180.0


class Measurement(NamedTuple):
    """Measured plant state used by the controller (REP 103, SI)."""

    v_y_mps: float
    yaw_rate_rps: float
    implement_yaw_rate_rps: float
    hitch_angle_rad: float


class Command(NamedTuple):
    """What a tick applies to the vehicle, and how it got there.

    ``afs_force_n`` is the applied AFS lateral-force increment ``Δ_f`` as the nominal tire
    sees it (equal to the command in force form).
    """

    delta_c_rad: float
    afs_force_n: float
    yaw_moment_nm: float
    e_y_mps: float
    e_z_rps: float
    nu_y: float
    nu_z: float
    saturated: bool


ZERO_ESTIMATE = (0.0, 0.0)


class Controller:
    """Stateful control law of one of the four modes.

    Parameters
    ----------
    p
        Gains, mode, period and limits.
    nominal
        The controller's (nominal) model of the tractor–implement.
    form
        ``'angle'``: the actuator takes the corrective angle ``δ_c`` (Δ_f is converted with
        the nominal tire); ``'force'``: the actuator takes ``Δ_f`` directly.
    reference
        The reference model; the sampled law uses it to predict ``r_{k+1}`` exactly (an
        Euler prediction ``r_k + h ṙ_k`` overshoots the reference's fast mode, −816 s⁻¹).
    max_step_s
        Largest RK4 step of the sampled law's internal predictions.
    extrapolate_steer
        Sampled law: assume the driver's angle keeps moving at its last rate over the coming
        period (``True``, a continuously moving wheel) or stays held (``False``).
    """

    def __init__(self, p: ControllerParams, nominal: PlantModel, reference: ReferenceModel,
                 form: str = 'angle', max_step_s: float = 0.001,
                 extrapolate_steer: bool = True) -> None:
        self.extrapolate_steer = extrapolate_steer
        self.p = p
        self.nominal = nominal
        self.reference = reference
        self.form = form
        self.max_step_s = max_step_s
        lim = p.limits
        self._afs_max = lim.afs_angle_max_deg * DEG
        self._afs_step = lim.afs_rate_max_deg_s * DEG * p.period_s
        self._mz_max = lim.yaw_moment_max_nm
        self._mz_step = lim.yaw_moment_rate_max_nm_s * p.period_s
        self.reset()

    def reset(self) -> None:
        """Zero the integrators, the held actuator values and the sampled law's memory."""
        self.i_y = 0.0
        self.i_z = 0.0
        self.delta_c_rad = 0.0
        self.yaw_moment_nm = 0.0
        self.afs_cmd = 0.0  # δ_c (angle form) or Δ_f (force form) of the last tick
        # Last tick's measurement, driver angle and applied commands (sampled law).
        self._last: tuple[Measurement, float, float, float] | None = None
        self.mismatch = (0.0, 0.0)

    # --- the tick -------------------------------------------------------------------------

    def compute(self, m: Measurement, delta_d_rad: float, r: tuple[float, float],
                r_dot: tuple[float, float],
                chi2: tuple[float, float] = ZERO_ESTIMATE) -> Command:
        """One control tick at measurement ``m``, driver angle ``δ_d`` and reference ``r, ṙ``.

        ``chi2`` is the estimator's ``(χ₂,y, χ₂,z)``; it is used only in ``hosm`` mode.
        """
        p = self.p
        h = p.period_s
        e_y = m.v_y_mps - r[0]
        e_z = m.yaw_rate_rps - r[1]
        phi_y, phi_z = self.nominal.drift(m.v_y_mps, m.yaw_rate_rps, m.implement_yaw_rate_rps,
                                          m.hitch_angle_rad, delta_d_rad)
        mode = p.mode
        if mode == 'none':
            force_des, mz_des = 0.0, 0.0
        elif mode == 'sampled':
            # The driver's angle over the coming period, extrapolated from the last two
            # samples (the plant sees it move continuously, not held).
            last = delta_d_rad if self._last is None or not self.extrapolate_steer \
                else self._last[1]
            delta_d_next = 2.0 * delta_d_rad - last
            force_des, mz_des = self._sampled_request(m, delta_d_rad, delta_d_next, r, e_y, e_z)
        else:
            chi_y, chi_z = chi2 if mode == 'hosm' else ZERO_ESTIMATE
            a_y = -p.k_p_y * e_y - p.k_i_y * self.i_y + r_dot[0] - chi_y - phi_y
            a_z = -p.k_p_z * e_z - p.k_i_z * self.i_z + r_dot[1] - chi_z - phi_z
            force_des, mz_des = self.nominal.input_for(a_y, a_z)

        delta_c, force, mz, saturated = self._limit(m, delta_d_rad, force_des, mz_des,
                                                    angle_request=(mode == 'sampled'
                                                                   and self.form == 'angle'))
        self.afs_cmd = self._actuator(delta_c, force)
        if mode != 'none' and not saturated:
            self.i_y += h * e_y
            self.i_z += h * e_z
        if mode == 'sampled':
            self._last = (m, delta_d_rad, self.afs_cmd, mz)
        gu_y, gu_z = self.nominal.input_effect(force, mz)
        return Command(delta_c, force, mz, e_y, e_z, phi_y + gu_y - r_dot[0],
                       phi_z + gu_z - r_dot[1], saturated)

    def nominal_rate(self, m: Measurement, delta_d_rad: float, r_dot: tuple[float, float],
                     delta_c_rad: float, yaw_moment_nm: float) -> tuple[float, float]:
        """``ν = φ(x) + G u − ṙ`` for an AFS angle and yaw moment actually applied.

        What the estimator needs when the applied input differs from the law's request
        (a safety gate ramping it); angle form: ``Δ_f`` is the nominal front tire's force
        change due to ``δ_c``.
        """
        nom = self.nominal
        tire = nom.vehicle.front_tire
        alpha_d = delta_d_rad - (m.v_y_mps + nom.vehicle.l_f_t_m * m.yaw_rate_rps) / nom.v_x_mps
        force = lateral_force(alpha_d + delta_c_rad, tire) - lateral_force(alpha_d, tire)
        phi_y, phi_z = nom.drift(m.v_y_mps, m.yaw_rate_rps, m.implement_yaw_rate_rps,
                                 m.hitch_angle_rad, delta_d_rad)
        gu_y, gu_z = nom.input_effect(force, yaw_moment_nm)
        return phi_y + gu_y - r_dot[0], phi_z + gu_z - r_dot[1]

    # --- limits ---------------------------------------------------------------------------

    def _limit(self, m: Measurement, delta_d_rad: float, afs_request: float, mz_des: float,
               angle_request: bool) -> tuple[float, float, float, bool]:
        """Apply the actuator limits; returns ``(δ_c, Δ_f applied, M_z, saturated)``.

        ``afs_request`` is an angle ``δ_c`` if ``angle_request`` else a force ``Δ_f``.
        """
        saturated = False
        nom = self.nominal
        tire = nom.vehicle.front_tire
        alpha_d = delta_d_rad - (m.v_y_mps + nom.vehicle.l_f_t_m * m.yaw_rate_rps) / nom.v_x_mps
        f_d = lateral_force(alpha_d, tire)
        if angle_request:
            delta_c = afs_request
        else:
            inv = inverse_force(f_d + afs_request, tire)
            saturated = inv.saturated
            delta_c = inv.alpha_rad - alpha_d
        lo = max(-self._afs_max, self.delta_c_rad - self._afs_step)
        hi = min(self._afs_max, self.delta_c_rad + self._afs_step)
        if not lo <= delta_c <= hi:
            saturated = True
            delta_c = min(hi, max(lo, delta_c))
        force = lateral_force(alpha_d + delta_c, tire) - f_d
        lo = max(-self._mz_max, self.yaw_moment_nm - self._mz_step)
        hi = min(self._mz_max, self.yaw_moment_nm + self._mz_step)
        mz = mz_des
        if not lo <= mz <= hi:
            saturated = True
            mz = min(hi, max(lo, mz))
        self.delta_c_rad = delta_c
        self.yaw_moment_nm = mz
        return delta_c, force, mz, saturated

    # --- sampled-data law -----------------------------------------------------------------

    def _actuator(self, delta_c: float, force: float) -> float:
        return delta_c if self.form == 'angle' else force

    def _predict(self, m: Measurement, delta_d_rad: float, delta_d_next_rad: float,
                 afs_cmd: float, mz: float) -> tuple[float, float]:
        """Nominal ``(v_y, ω_t)`` one period ahead with ``(afs_cmd, M_z)`` held and the
        driver's angle ramping to ``delta_d_next_rad``."""
        x: State = (m.v_y_mps, m.yaw_rate_rps, m.implement_yaw_rate_rps, m.hitch_angle_rad,
                    0.0, 0.0, 0.0)
        ramp = delta_d_next_rad - delta_d_rad
        if self.form == 'angle':
            x1 = self.nominal.step_dynamics(x, self.p.period_s, delta_d_rad + afs_cmd, 0.0, mz,
                                            self.max_step_s, delta_d_rad + afs_cmd + ramp)
        else:
            x1 = self.nominal.step_dynamics(x, self.p.period_s, delta_d_rad, afs_cmd, mz,
                                            self.max_step_s, delta_d_next_rad)
        return x1[0], x1[1]

    def _sampled_request(self, m: Measurement, delta_d_rad: float, delta_d_next_rad: float,
                         r: tuple[float, float], e_y: float,
                         e_z: float) -> tuple[float, float]:
        p = self.p
        h = p.period_s
        if self._last is not None:
            # One-step prediction error of the nominal model over the last period, with the
            # driver's angle as it actually moved: what remains is model mismatch.
            m_last, dd_last, afs_last, mz_last = self._last
            dd_end = delta_d_rad if self.extrapolate_steer else dd_last
            pred = self._predict(m_last, dd_last, dd_end, afs_last, mz_last)
            self.mismatch = (m.v_y_mps - pred[0], m.yaw_rate_rps - pred[1])
        d_y, d_z = self.mismatch
        # Desired next state: the reference one period ahead plus the desired next error.
        r_next = self.reference.step(r, h, delta_d_rad, self.max_step_s, delta_d_next_rad)
        want_y = r_next[0] + e_y + h * (-p.k_p_y * e_y - p.k_i_y * self.i_y) - d_y
        want_z = r_next[1] + e_z + h * (-p.k_p_z * e_z - p.k_i_z * self.i_z) - d_z
        u0 = self.afs_cmd
        u1 = self.yaw_moment_nm
        eps0 = 1e-5 if self.form == 'angle' else 10.0
        eps1 = 10.0
        for _ in range(int(p.newton_steps)):
            f0 = self._predict(m, delta_d_rad, delta_d_next_rad, u0, u1)
            fa = self._predict(m, delta_d_rad, delta_d_next_rad, u0 + eps0, u1)
            fb = self._predict(m, delta_d_rad, delta_d_next_rad, u0, u1 + eps1)
            j00, j10 = (fa[0] - f0[0]) / eps0, (fa[1] - f0[1]) / eps0
            j01, j11 = (fb[0] - f0[0]) / eps1, (fb[1] - f0[1]) / eps1
            det = j00 * j11 - j01 * j10
            if det == 0.0 or not math.isfinite(det):
                break
            r0, r1 = want_y - f0[0], want_z - f0[1]
            u0 += (j11 * r0 - j01 * r1) / det
            u1 += (-j10 * r0 + j00 * r1) / det
        return u0, u1
