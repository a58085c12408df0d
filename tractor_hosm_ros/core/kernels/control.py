"""Kernels of the estimator and the laws: the super-twisting channel, the cancelling law,
the sampled-data law and the actuator limiter (doc/model.md §6, §7)."""

from __future__ import annotations

import math

from ._jit import decorators
from .layout import (
    F_DOWN,
    F_GS,
    F_MU,
    F_VX,
    L_AFS_MAX,
    L_AFS_STEP,
    L_FORCE_FORM,
    L_KIY,
    L_KIZ,
    L_KPY,
    L_KPZ,
    L_MZ_MAX,
    L_MZ_STEP,
    L_NEWTON,
    L_TAMAX,
    L_TB,
    L_TC,
    L_TD,
    O_ANGLE,
    O_FORCE,
    O_MOMENT,
    P_GINV,
    S_AFS_CMD,
    S_I,
    S_MISMATCH,
    S_MZ,
    S_SAMPLED,
    S_SAMPLED_SET,
    U_FIRST_ORDER,
    U_H,
    U_NSUB,
)
from .physics import plant_step, reference_step, tire_force

kernel, _, _ = decorators(__name__)


@kernel
def super_twisting(chi1, chi2, y, nu, h, l1, l2, implicit):
    """One super-twisting channel advanced one period (:class:`.estimator.SuperTwisting`)."""
    if implicit:
        b = y - chi1 - h * chi2 - h * nu
        h2l2 = h * h * l2
        chi2 = chi2 + h * l2 * min(1.0, max(-1.0, b / h2l2))
        r = max(abs(b) - h2l2, 0.0)
        q = 2.0 * r / (h * l1 + math.sqrt(h * h * l1 * l1 + 4.0 * r))
        return y - math.copysign(q * q, b), chi2
    s = chi1 - y
    sign = float((s > 0.0) - (s < 0.0))
    return (chi1 + h * (-l1 * math.sqrt(abs(s)) * sign + chi2 + nu), chi2 - h * l2 * sign)


@kernel
def _clip_rate(value, previous, magnitude, step):
    """``value`` within ``±magnitude`` and ``previous ± step``; and whether it was clipped."""
    lo = max(-magnitude, previous - step)
    hi = min(magnitude, previous + step)
    if lo <= value <= hi:
        return value, False
    return min(hi, max(lo, value)), True


@kernel
def limit(law, alpha_d, afs_request, mz_request, dc_prev, mz_prev, angle_request):
    """The actuator limits (:meth:`.control.Controller._limit`): ``(δ_c, Δ_f, M_z,
    saturated)`` from an angle or force request, at the driver-only front slip ``alpha_d``."""
    b, c, d, alpha_max = law[L_TB], law[L_TC], law[L_TD], law[L_TAMAX]
    f_d = tire_force(b, c, d, alpha_d)
    saturated = False
    if angle_request:
        delta_c = afs_request
    else:
        ratio = (f_d + afs_request) / d
        saturated = abs(ratio) >= 1.0
        if saturated:
            delta_c = math.copysign(alpha_max, ratio) - alpha_d
        else:
            delta_c = math.tan(math.asin(ratio) / c) / b - alpha_d
    delta_c, out = _clip_rate(delta_c, dc_prev, law[L_AFS_MAX], law[L_AFS_STEP])
    force = tire_force(b, c, d, alpha_d + delta_c) - f_d
    mz, out_mz = _clip_rate(mz_request, mz_prev, law[L_MZ_MAX], law[L_MZ_STEP])
    return delta_c, force, mz, saturated or out or out_mz


@kernel
def cancelling_request(law, nom, e_y, e_z, i_y, i_z, rdot_y, rdot_z, chi2_y, chi2_z, phi_y, phi_z):
    """The force and moment of the cancelling law ``u = G⁻¹(−K_p e − K_i I + ṙ − χ₂ − φ)``
    (doc/model.md §6); ``χ₂ = 0`` for the ``pi`` mode."""
    a_y = -law[L_KPY] * e_y - law[L_KIY] * i_y + rdot_y - chi2_y - phi_y
    a_z = -law[L_KPZ] * e_z - law[L_KIZ] * i_z + rdot_z - chi2_z - phi_z
    g = P_GINV
    return nom[g] * a_y + nom[g + 1] * a_z, nom[g + 2] * a_y + nom[g + 3] * a_z


@kernel
def nominal_prediction(nom, run, x, v_x, dd, dd_next, afs_cmd, mz, force_form, field, out):
    """The nominal ``(v_y, ω_t)`` one period ahead of ``x = (v_y, ω_t, ω_i, θ)`` with
    ``(afs_cmd, M_z)`` held and the driver's angle ramping to ``dd_next``, at the speed
    ``v_x`` on flat ground (:meth:`.control.Controller._predict`). ``field``: ``(1, 4,
    n_sub)``, ``out``: ``(3, n_sub)`` scratch."""
    h, n = run[U_H], int(run[U_NSUB])
    for i in range(n):
        field[0, F_VX, i], field[0, F_MU, i] = v_x, 1.0
        field[0, F_GS, i], field[0, F_DOWN, i] = 0.0, 0.0
        out[O_MOMENT, i] = mz
        out[O_FORCE, i], out[O_ANGLE, i] = (afs_cmd, 0.0) if force_form else (0.0, afs_cmd)
    x1 = plant_step(
        nom, (x[0], x[1], x[2], x[3], 0.0, 0.0, 0.0), h, n, dd, (dd_next - dd) / h, field, 0, out
    )
    return x1[0], x1[1]


@kernel
def _mismatch(s, nom, run, m_vy, m_wt, dd, force_form, field, out):
    """The last period's one-step prediction error of the nominal model, with the driver's
    angle as it actually moved: the model mismatch the sampled law corrects."""
    o = S_SAMPLED
    if s[S_SAMPLED_SET] == 0.0:
        return s[S_MISMATCH], s[S_MISMATCH + 1]
    dd_end = dd if run[U_FIRST_ORDER] != 0.0 else s[o + 5]
    p0, p1 = nominal_prediction(
        nom,
        run,
        (s[o], s[o + 1], s[o + 2], s[o + 3]),
        s[o + 4],
        s[o + 5],
        dd_end,
        s[o + 6],
        s[o + 7],
        force_form,
        field,
        out,
    )
    s[S_MISMATCH], s[S_MISMATCH + 1] = m_vy - p0, m_wt - p1
    return s[S_MISMATCH], s[S_MISMATCH + 1]


@kernel
def sampled_request(s, nom, q, law, run, m, m_vx, dd, r0, r1, e_y, e_z, field, out):
    """The sampled-data law's ``(afs, M_z)`` request (:meth:`.control.Controller.
    _sampled_request`): Newton steps on the nominal one-period prediction from the measured
    ``m = (v_y, ω_t, ω_i, θ)`` so that it lands on the desired next error, corrected by the
    last one-step prediction error."""
    h, n = run[U_H], int(run[U_NSUB])
    force_form = law[L_FORCE_FORM] != 0.0
    extrapolate = run[U_FIRST_ORDER] != 0.0
    last_dd = s[S_SAMPLED + 5] if s[S_SAMPLED_SET] != 0.0 and extrapolate else dd
    dd_next = 2.0 * dd - last_dd
    d_y, d_z = _mismatch(s, nom, run, m[0], m[1], dd, force_form, field, out)
    rn0, rn1 = reference_step(q, r0, r1, h, n, dd, (dd_next - dd) / h, m_vx, field, 0)
    want_y = rn0 + e_y + h * (-law[L_KPY] * e_y - law[L_KIY] * s[S_I]) - d_y
    want_z = rn1 + e_z + h * (-law[L_KPZ] * e_z - law[L_KIZ] * s[S_I + 1]) - d_z
    u0, u1 = s[S_AFS_CMD], s[S_MZ]
    eps0 = 10.0 if force_form else 1e-5
    eps1 = 10.0
    for _ in range(int(law[L_NEWTON])):
        f00, f01 = nominal_prediction(
            nom, run, m, m_vx, dd, dd_next, u0, u1, force_form, field, out
        )
        fa0, fa1 = nominal_prediction(
            nom, run, m, m_vx, dd, dd_next, u0 + eps0, u1, force_form, field, out
        )
        fb0, fb1 = nominal_prediction(
            nom, run, m, m_vx, dd, dd_next, u0, u1 + eps1, force_form, field, out
        )
        j00, j10 = (fa0 - f00) / eps0, (fa1 - f01) / eps0
        j01, j11 = (fb0 - f00) / eps1, (fb1 - f01) / eps1
        det = j00 * j11 - j01 * j10
        if det == 0.0 or not math.isfinite(det):
            break
        q0, q1 = want_y - f00, want_z - f01
        u0 = u0 + (j11 * q0 - j01 * q1) / det
        u1 = u1 + (-j10 * q0 + j00 * q1) / det
    return u0, u1
