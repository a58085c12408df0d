"""Compiled kernels of the closed loop: plain functions over floats and float arrays.

Each stage of a tick is one function here — the Pacejka curve, the plant's right-hand side
and its RK4 step, the reference model, the super-twisting estimator, the cancelling law with
its limiter, the metrics' running sums — and :func:`advance` chains them over a block of ticks
of one vehicle, :func:`advance_batch` runs that same function over ``N`` vehicles with
``prange``. Records, validation and random draws stay in the thin Python functions that call
them (:mod:`.engine`); a kernel only does arithmetic and fills the arrays it is given.

The functions are compiled with numba (``njit(cache=True)``: compiled once, cached on disk next
to this file). The same source, loaded under the module name ``…kernels_python``
(:func:`python_twin`), runs uncompiled: the debugging engine, tested against the compiled one.

Layouts of the flat arrays (indices are the module's constants):

- a plant: :data:`PLANT_SIZE` floats, ``N⁻¹`` row by row, geometry, tyres, masses;
- the reference model: :data:`REF_SIZE` floats;
- the law and the estimator: :data:`LAW_SIZE` floats;
- the state of a run between blocks: :data:`STATE_SIZE` floats (:data:`S_X` …).
"""

from __future__ import annotations

import math

import numpy as np

from .units import DEG  # noqa: F401  (the layouts below are in SI; records convert)

_COMPILED = not __name__.endswith('_python')

if _COMPILED:
    from numba import njit as _njit, prange

    def kernel(fn):  # type: ignore[no-untyped-def]
        """Compile ``fn`` (nopython, cached on disk, fastmath off: IEEE results)."""
        return _njit(cache=True, nogil=True)(fn)

    def parallel_kernel(fn):  # type: ignore[no-untyped-def]
        return _njit(cache=True, nogil=True, parallel=True)(fn)
else:  # the python twin: the same functions, uncompiled
    prange = range

    def kernel(fn):  # type: ignore[no-untyped-def]
        return fn

    parallel_kernel = kernel

# --- plant layout ------------------------------------------------------------------------
P_N = 0          # N = M⁻¹, 9 entries row by row
P_LF, P_LR, P_LP, P_LFI, P_LI = 9, 10, 11, 12, 13
P_TIRES = 14     # bf, cf, df, br, cr, dr, bi, ci, di
P_NEG_M, P_MT, P_MI = 23, 24, 25
P_G = 26         # G = N₁₂ B, 4 entries
P_GINV = 30      # G⁻¹, 4 entries
PLANT_SIZE = 34

# --- reference layout --------------------------------------------------------------------
R_LF, R_LR, R_MT, R_JT, R_TIRES = 0, 1, 2, 3, 4  # tyres: bf, cf, df, br, cr, dr
REF_SIZE = 10

# --- law and estimator layout -------------------------------------------------------------
MODE_NONE, MODE_PI, MODE_HOSM, MODE_SAMPLED = 0, 1, 2, 3
L_MODE, L_KPY, L_KIY, L_KPZ, L_KIZ = 0, 1, 2, 3, 4
L_AFS_MAX, L_AFS_STEP, L_MZ_MAX, L_MZ_STEP = 5, 6, 7, 8
L_TB, L_TC, L_TD, L_TAMAX = 9, 10, 11, 12   # the nominal front tyre
L_FORCE_FORM = 13
L_L1Y, L_L2Y, L_L1Z, L_L2Z, L_IMPLICIT = 14, 15, 16, 17, 18
L_NEWTON = 19  # the sampled law's Newton steps
LAW_SIZE = 20

# --- run layout (scalars of a run) ---------------------------------------------------------
U_H, U_NSUB, U_MAX_STEP, U_FIRST_ORDER, U_SPEED_A, U_EXACT_REF, U_VX0, U_T_SETTLE = range(8)
U_MAX_V_Y, U_MAX_YAW_RATE, U_MAX_HITCH = 8, 9, 10  # the model's validity (.simulate)
U_SENSORS_IDEAL, U_ACTUATORS_IDEAL = 11, 12
RUN_SIZE = 13

# --- state between blocks -------------------------------------------------------------------
S_X = 0                 # plant state, 7
S_R = 7                 # the controller's reference, 2
S_RT = 9                # the ideal tractor of the true inputs, 2
S_VF, S_VF_SET = 11, 12  # the reference's speed filter
S_CHI = 13              # chi1_y, chi2_y, chi1_z, chi2_z
S_EST_SET = 17
S_NU = 18               # ν of the last tick, 2
S_I = 20                # integrators, 2
S_DC, S_MZ = 22, 23     # the limiter's last outputs
S_PREV = 24             # applied δ_c, Δ_f, M_z of the last substep
S_DD_END = 27           # the driver's angle at the end of the last tick
S_VX_PREV, S_VX_PREV_SET = 28, 29
S_LAST_DD, S_LAST_DD_SET = 30, 31
S_AFS_CMD = 32          # δ_c (angle form) or Δ_f (force form) of the last tick
S_SAMPLED = 33          # the sampled law's last tick: v_y, ω_t, ω_i, θ, v_x, δ_d, afs, M_z
S_SAMPLED_SET = 41
S_MISMATCH = 42         # its one-step prediction error, 2
STATE_SIZE = 44

# --- sensors: one row per channel (.sensors.CHANNEL_NAMES order) ---------------------------
C_VX, C_VY, C_YAW, C_AY, C_IMPL_VY, C_IMPL_YAW, C_HITCH, C_ROAD = range(8)
N_CHANNELS = 8
# parameters
Z_IDEAL, Z_RANDOM, Z_LAG_TICKS, Z_UPDATE_DT, Z_NOISE, Z_BIAS, Z_BIAS_RW, Z_QUANTUM, \
    Z_DROPOUT, Z_HIST = range(10)
SENSOR_SIZE = 10
# state
Y_NEXT, Y_WALK, Y_LAST, Y_LAST_SET, Y_VALUE, Y_VALUE_SET, Y_UPDATED, Y_COUNT, Y_POS, \
    Y_DRAW = range(10)
SENSOR_STATE = 10

# --- actuators: afs, rtv ---------------------------------------------------------------------
X_DEAD, X_DECAY, X_BAND, X_LIMIT, X_IDEAL = range(5)
ACTUATOR_SIZE = 5
W_Y, W_POS = 0, 1
ACTUATOR_STATE = 2

# --- metric accumulator ---------------------------------------------------------------------
# sums of squares e_y, e_z, δ_c, M_z; late sums δ_y, δ_z, χ₂−δ_y, χ₂−δ_z; peaks e_y, e_z, δ_c,
# Δ_f, M_z, θ; rows, late rows; saturated ticks.
A_SUMS, A_LATE, A_PEAKS, A_ROWS, A_LATE_ROWS, A_SAT = 0, 4, 8, 14, 15, 16
ACC_SIZE = 17

N_COLUMNS = 38
"""Columns of a row (:data:`.simulate.COLUMNS`)."""

# === the stages ==============================================================================

@kernel
def tire_force(b, c, d, alpha):
    """The simplified Pacejka curve ``F = D sin(C arctan(B α))`` (N; doc/model.md §3)."""
    return d * math.sin(c * math.atan(b * alpha))


@kernel
def plant_accelerations(p, v_y, w_t, w_i, theta, delta_f, afs_force, yaw_moment, v_x,
                        friction, g_slope, psi, downhill):
    """``(v̇_y, ω̇_t, ω̇_i)`` of the plant ``p`` (doc/model.md §4, §9): :meth:`.plant.PlantModel.
    accelerations` over a flat constant array."""
    lf, lr, lp, lfi, l_i = p[P_LF], p[P_LR], p[P_LP], p[P_LFI], p[P_LI]
    t = P_TIRES
    a_f = delta_f - (v_y + lf * w_t) / v_x
    a_r = -(v_y - lr * w_t) / v_x
    a_i = -theta - (v_y - lp * w_t - l_i * w_i) / v_x
    f_f = tire_force(p[t], p[t + 1], p[t + 2] * friction, a_f)
    f_r = tire_force(p[t + 3], p[t + 4], p[t + 5] * friction, a_r)
    f_i = tire_force(p[t + 6], p[t + 7], p[t + 8] * friction, a_i)
    mi_vx_w = (p[P_MI] * v_x) * w_t
    r1 = (p[P_NEG_M] * v_x) * w_t + f_f + f_r + f_i + afs_force
    r2 = lp * mi_vx_w + lf * f_f - lr * f_r - lp * f_i + lf * afs_force + yaw_moment
    r3 = lfi * mi_vx_w - l_i * f_i
    if g_slope != 0.0:
        rel = downhill - psi
        f_gt = p[P_MT] * g_slope * math.sin(rel)
        f_gi = p[P_MI] * g_slope * math.sin(rel + theta)
        r1 = r1 + f_gt + f_gi
        r2 = r2 - lp * f_gi
        r3 = r3 - lfi * f_gi
    n = P_N
    return (p[n] * r1 + p[n + 1] * r2 + p[n + 2] * r3,
            p[n + 3] * r1 + p[n + 4] * r2 + p[n + 5] * r3,
            p[n + 6] * r1 + p[n + 7] * r2 + p[n + 8] * r3)


@kernel
def plant_step(p, x, h, n_sub, delta0, slope, vx, mu, gs, down, fz, mz, dc):
    """``x`` (7 floats) advanced by ``h`` in ``n_sub`` RK4 substeps; returns the new state.

    The driver's front angle is ``delta0 + slope·t`` plus the AFS angle ``dc[i]`` of substep
    ``i``; ``vx``, ``mu``, ``gs``, ``down`` (speed and ground) and ``fz``, ``mz`` (the
    actuators' force and moment) hold one value per substep (:meth:`.plant.PlantModel.step`).
    """
    dt = h / n_sub
    half, dt6 = 0.5 * dt, dt / 6.0
    v, wt, wi, th, psi, px, py = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    for i in range(n_sub):
        u, f, m, g, s, dn = vx[i], fz[i], mz[i], mu[i], gs[i], down[i]
        da = delta0 + slope * (i * dt) + dc[i]
        db = da + slope * (0.5 * dt)
        dd = da + slope * dt
        psi2 = psi + half * wt
        a0, a1, a2 = plant_accelerations(p, v, wt, wi, th, da, f, m, u, g, s, psi, dn)
        a3 = wt - wi
        v2, wt2, wi2, th2 = v + half * a0, wt + half * a1, wi + half * a2, th + half * a3
        psi3 = psi + half * wt2
        b0, b1, b2 = plant_accelerations(p, v2, wt2, wi2, th2, db, f, m, u, g, s, psi2, dn)
        b3 = wt2 - wi2
        v3, wt3, wi3, th3 = v + half * b0, wt + half * b1, wi + half * b2, th + half * b3
        psi4 = psi + dt * wt3
        c0, c1, c2 = plant_accelerations(p, v3, wt3, wi3, th3, db, f, m, u, g, s, psi3, dn)
        c3 = wt3 - wi3
        v4, wt4, wi4, th4 = v + dt * c0, wt + dt * c1, wi + dt * c2, th + dt * c3
        e0, e1, e2 = plant_accelerations(p, v4, wt4, wi4, th4, dd, f, m, u, g, s, psi4, dn)
        e3 = wt4 - wi4
        ca, sa = math.cos(psi), math.sin(psi)
        cb, sb = math.cos(psi2), math.sin(psi2)
        cc, sc = math.cos(psi3), math.sin(psi3)
        cd, sd = math.cos(psi4), math.sin(psi4)
        xa, ya = u * ca - v * sa, u * sa + v * ca
        xb, yb = u * cb - v2 * sb, u * sb + v2 * cb
        xc, yc = u * cc - v3 * sc, u * sc + v3 * cc
        xd, yd = u * cd - v4 * sd, u * sd + v4 * cd
        psi = psi + dt6 * (wt + 2.0 * wt2 + 2.0 * wt3 + wt4)
        px = px + dt6 * (xa + 2.0 * xb + 2.0 * xc + xd)
        py = py + dt6 * (ya + 2.0 * yb + 2.0 * yc + yd)
        v = v + dt6 * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
        wt = wt + dt6 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
        wi = wi + dt6 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
        th = th + dt6 * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
    return v, wt, wi, th, psi, px, py


@kernel
def reference_derivative(q, v_y, w, delta_d, v_x):
    """``ṙ`` of the ideal tractor ``q`` (doc/model.md §5)."""
    lf, lr, t = q[R_LF], q[R_LR], R_TIRES
    a_f = delta_d - (v_y + lf * w) / v_x
    a_r = -(v_y - lr * w) / v_x
    f_f = tire_force(q[t], q[t + 1], q[t + 2], a_f)
    f_r = tire_force(q[t + 3], q[t + 4], q[t + 5], a_r)
    return -v_x * w + (f_f + f_r) / q[R_MT], (lf * f_f - lr * f_r) / q[R_JT]


@kernel
def reference_step(q, y0, y1, h, n_sub, delta_d, slope, vx):
    """The reference advanced by ``h`` in ``n_sub`` RK4 substeps, ``δ_d`` ramping at
    ``slope``; ``vx``: one speed per substep (:meth:`.reference.ReferenceModel.step`)."""
    dt = h / n_sub
    for i in range(n_sub):
        u = vx[i]
        da = delta_d + slope * (i * dt)
        db = da + slope * (0.5 * dt)
        dc = da + slope * dt
        a0, a1 = reference_derivative(q, y0, y1, da, u)
        b0, b1 = reference_derivative(q, y0 + 0.5 * dt * a0, y1 + 0.5 * dt * a1, db, u)
        c0, c1 = reference_derivative(q, y0 + 0.5 * dt * b0, y1 + 0.5 * dt * b1, db, u)
        d0, d1 = reference_derivative(q, y0 + dt * c0, y1 + dt * c1, dc, u)
        y0 = y0 + dt / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        y1 = y1 + dt / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    return y0, y1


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
    return (chi1 + h * (-l1 * math.sqrt(abs(s)) * sign + chi2 + nu),
            chi2 - h * l2 * sign)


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
def cancelling_request(law, nom, e_y, e_z, i_y, i_z, rdot_y, rdot_z, chi2_y, chi2_z,
                       phi_y, phi_z):
    """The force and moment of the cancelling law ``u = G⁻¹(−K_p e − K_i I + ṙ − χ₂ − φ)``
    (doc/model.md §6); ``χ₂ = 0`` for the ``pi`` mode."""
    a_y = -law[L_KPY] * e_y - law[L_KIY] * i_y + rdot_y - chi2_y - phi_y
    a_z = -law[L_KPZ] * e_z - law[L_KIZ] * i_z + rdot_z - chi2_z - phi_z
    g = P_GINV
    return nom[g] * a_y + nom[g + 1] * a_z, nom[g + 2] * a_y + nom[g + 3] * a_z


@kernel
def nominal_prediction(nom, run, v_y, w_t, w_i, theta, v_x, dd, dd_next, afs_cmd, mz,
                       force_form, buf):
    """The nominal ``(v_y, ω_t)`` one period ahead with ``(afs_cmd, M_z)`` held and the
    driver's angle ramping to ``dd_next``, at the speed ``v_x``
    (:meth:`.control.Controller._predict`). ``buf``: 7 × n_sub floats."""
    h, n = run[U_H], int(run[U_NSUB])
    vx, mu, gs, down = buf[:n], buf[n:2 * n], buf[2 * n:3 * n], buf[3 * n:4 * n]
    fz, mzs, dcs = buf[4 * n:5 * n], buf[5 * n:6 * n], buf[6 * n:7 * n]
    for i in range(n):
        vx[i], mu[i], gs[i], down[i], mzs[i] = v_x, 1.0, 0.0, 0.0, mz
        fz[i], dcs[i] = (afs_cmd, 0.0) if force_form else (0.0, afs_cmd)
    x = np.zeros(7)
    x[0], x[1], x[2], x[3] = v_y, w_t, w_i, theta
    x1 = plant_step(nom, x, h, n, dd, (dd_next - dd) / h, vx, mu, gs, down, fz, mzs, dcs)
    return x1[0], x1[1]


@kernel
def sampled_request(s, nom, q, law, run, m_vy, m_wt, m_wi, m_th, m_vx, dd, r0, r1, e_y, e_z,
                    buf):
    """The sampled-data law's ``(afs, M_z)`` request (:meth:`.control.Controller.
    _sampled_request`): two Newton steps so that the nominal model, one period ahead, lands
    on the desired next error, corrected by the last one-step prediction error."""
    h, n = run[U_H], int(run[U_NSUB])
    force_form = law[L_FORCE_FORM] != 0.0
    extrapolate = run[U_FIRST_ORDER] != 0.0
    o = S_SAMPLED
    last_dd = s[o + 5] if s[S_SAMPLED_SET] != 0.0 and extrapolate else dd
    dd_next = 2.0 * dd - last_dd
    if s[S_SAMPLED_SET] != 0.0:
        dd_end = dd if extrapolate else s[o + 5]
        p0, p1 = nominal_prediction(nom, run, s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4],
                                    s[o + 5], dd_end, s[o + 6], s[o + 7], force_form, buf)
        s[S_MISMATCH], s[S_MISMATCH + 1] = m_vy - p0, m_wt - p1
    d_y, d_z = s[S_MISMATCH], s[S_MISMATCH + 1]
    vx = buf[:n]
    for i in range(n):
        vx[i] = m_vx
    rn0, rn1 = reference_step(q, r0, r1, h, n, dd, (dd_next - dd) / h, vx)
    want_y = rn0 + e_y + h * (-law[L_KPY] * e_y - law[L_KIY] * s[S_I]) - d_y
    want_z = rn1 + e_z + h * (-law[L_KPZ] * e_z - law[L_KIZ] * s[S_I + 1]) - d_z
    u0, u1 = s[S_AFS_CMD], s[S_MZ]
    eps0 = 10.0 if force_form else 1e-5
    eps1 = 10.0
    for _ in range(int(law[L_NEWTON])):
        f00, f01 = nominal_prediction(nom, run, m_vy, m_wt, m_wi, m_th, m_vx, dd, dd_next,
                                      u0, u1, force_form, buf)
        fa0, fa1 = nominal_prediction(nom, run, m_vy, m_wt, m_wi, m_th, m_vx, dd, dd_next,
                                      u0 + eps0, u1, force_form, buf)
        fb0, fb1 = nominal_prediction(nom, run, m_vy, m_wt, m_wi, m_th, m_vx, dd, dd_next,
                                      u0, u1 + eps1, force_form, buf)
        j00, j10 = (fa0 - f00) / eps0, (fa1 - f01) / eps0
        j01, j11 = (fb0 - f00) / eps1, (fb1 - f01) / eps1
        det = j00 * j11 - j01 * j10
        if det == 0.0 or not math.isfinite(det):
            break
        q0, q1 = want_y - f00, want_z - f01
        u0 = u0 + (j11 * q0 - j01 * q1) / det
        u1 = u1 + (-j10 * q0 + j00 * q1) / det
    return u0, u1, dd_next


@kernel
def invalid_row(row, run):
    """Whether a row is outside the model's validity (:func:`.simulate.invalid`; the bounds
    are the run's)."""
    total = 0.0
    for j in range(row.shape[0]):
        total += row[j]
    if not math.isfinite(total):
        return True
    w = run[U_MAX_YAW_RATE]
    return (abs(row[4]) > run[U_MAX_V_Y] or abs(row[5]) > w or abs(row[6]) > w
            or abs(row[7]) > run[U_MAX_HITCH])


@kernel
def accumulate(acc, t, late_from, e_y, e_z, delta_c, force, moment, hitch, d_y, d_z, c_y, c_z):
    """Add one tick to the metric sums (:class:`.metrics.MetricAccumulator`)."""
    acc[A_SUMS] += e_y * e_y
    acc[A_SUMS + 1] += e_z * e_z
    acc[A_SUMS + 2] += delta_c * delta_c
    acc[A_SUMS + 3] += moment * moment
    k = A_PEAKS
    for j, v in enumerate((e_y, e_z, delta_c, force, moment, hitch)):
        a = abs(v)
        if a > acc[k + j] or acc[k + j] != acc[k + j]:
            acc[k + j] = a
    acc[A_ROWS] += 1.0
    if t >= late_from:
        acc[A_LATE] += d_y * d_y
        acc[A_LATE + 1] += d_z * d_z
        acc[A_LATE + 2] += c_y * c_y
        acc[A_LATE + 3] += c_z * c_z
        acc[A_LATE_ROWS] += 1.0


@kernel
def measure(par, st, hist, draws, t, truth):
    """One sensor channel at control tick ``t`` given the true value now
    (:meth:`.sensors.SensorChannel.measure`): ``par`` its parameters, ``st`` its state,
    ``hist`` its truth history (latency), ``draws`` its next random numbers (noise, random
    walk, dropout per update; ``st[Y_DRAW]`` of them used so far)."""
    if par[Z_IDEAL] != 0.0:
        st[Y_VALUE], st[Y_VALUE_SET], st[Y_UPDATED] = truth, 1.0, 1.0
        return truth
    # the truth L ago, linear between control ticks
    size = hist.shape[0]
    pos = int(st[Y_POS])
    hist[pos] = truth
    st[Y_POS] = (pos + 1) % size
    n = min(int(st[Y_COUNT]) + 1, size)
    st[Y_COUNT] = n
    lag = par[Z_LAG_TICKS]
    delayed = truth
    if lag != 0.0:
        i = int(math.floor(lag))
        frac = lag - i
        newest = pos  # index of entry n - 1; entry m is at (pos - (n - 1 - m)) mod size
        newer = hist[(newest - (n - 1 - max(n - 1 - i, 0))) % size]
        older = hist[(newest - (n - 1 - max(n - 2 - i, 0))) % size]
        delayed = newer + (older - newer) * frac if frac != 0.0 else newer
    due = st[Y_VALUE_SET] == 0.0 or t >= st[Y_NEXT] - 1e-9
    st[Y_UPDATED] = 0.0
    if not due:
        return st[Y_VALUE]
    while st[Y_NEXT] <= t + 1e-9:
        st[Y_NEXT] += par[Z_UPDATE_DT]
    noise = 0.0
    walk = 0.0
    keep = False
    if par[Z_RANDOM] != 0.0:
        j = int(st[Y_DRAW])
        st[Y_DRAW] = j + 1
        noise = par[Z_NOISE] * draws[j, 0]
        elapsed = 0.0 if st[Y_LAST_SET] == 0.0 else max(t - st[Y_LAST], 0.0)
        st[Y_WALK] = st[Y_WALK] + par[Z_BIAS_RW] * math.sqrt(elapsed) * draws[j, 1]
        walk = st[Y_WALK]
        keep = draws[j, 2] < par[Z_DROPOUT] if par[Z_DROPOUT] > 0.0 else False
    st[Y_LAST], st[Y_LAST_SET] = t, 1.0
    y = delayed + par[Z_BIAS] + walk + noise
    q = par[Z_QUANTUM]
    if q > 0.0:
        y = math.floor(y / q + 0.5) * q
    if st[Y_VALUE_SET] == 0.0:
        st[Y_VALUE], st[Y_VALUE_SET], st[Y_UPDATED] = y, 1.0, 1.0
    elif not keep:
        st[Y_VALUE], st[Y_UPDATED] = y, 1.0
    return st[Y_VALUE]


@kernel
def actuate(par, st, line, command, out):
    """One actuator over the substeps of a period with ``command`` held
    (:meth:`.actuators.Actuator.substeps`): dead time (``line``), first-order lag, dead band
    and magnitude limit; fills ``out`` with the value applied in each substep."""
    lim = par[X_LIMIT]
    if par[X_IDEAL] != 0.0:
        v = min(lim, max(-lim, command))
        for i in range(out.shape[0]):
            out[i] = v
        return
    dead = int(par[X_DEAD])
    a, b = par[X_DECAY], par[X_BAND]
    for i in range(out.shape[0]):
        if dead > 0:
            p = int(st[W_POS])
            u = line[p]
            line[p] = command
            st[W_POS] = (p + 1) % dead
        else:
            u = command
        st[W_Y] = u + (st[W_Y] - u) * a
        y = st[W_Y]
        if b > 0.0:
            y = math.copysign(max(abs(y) - b, 0.0), y)
        out[i] = min(lim, max(-lim, y))


@kernel
def rate_limit(times, targets, rate, value, t_prev, out):
    """The driver's rate limiter (:class:`.maneuvers.RateLimiter`) over a block: each sample
    moves at most ``rate · (t_k − t_{k−1})`` towards its target; returns the last value."""
    for j in range(times.shape[0]):
        step = rate * max(times[j] - t_prev, 0.0)
        value += min(step, max(-step, targets[j] - value))
        t_prev = times[j]
        out[j] = value
    return value


# === the tick ==================================================================================

@kernel
def tick(s, true_p, nom, q, law, run, k, t, steer_wheel, dd, dd_next, vx_t, ground, vx_sub,
         mu_sub, gs_sub, down_sub, sens, row, scratch, buf):
    """One control tick of one vehicle (:meth:`.tick.ClosedLoop.tick`): reads and updates
    the state ``s`` and the sensors' and actuators' memories in ``sens``, fills ``row``;
    returns whether a limit was active.

    ``dd``, ``dd_next``: the driver's true angle at this tick and the next; ``ground``:
    ``g sin φ``, downhill heading, friction factor, slope ``φ`` at this tick; ``*_sub``: speed
    and ground per plant substep of the coming period. ``sens``: the tuple ``(sensor
    parameters, sensor states, histories, random draws, actuator parameters, actuator states,
    dead-time lines)``. ``scratch``: 3 × n_sub floats, ``buf``: 7 × n_sub.
    """
    sp, ss, sh, sd, ap, ast, al = sens
    h, n_sub = run[U_H], int(run[U_NSUB])
    gs, down, mu, slope_rad = ground[0], ground[1], ground[2], ground[3]
    x0, x1, x2, x3, x4 = s[S_X], s[S_X + 1], s[S_X + 2], s[S_X + 3], s[S_X + 4]
    force_form = law[L_FORCE_FORM] != 0.0
    # The true value of every measured channel, the inputs applied just before.
    dc_prev, f_prev, mz_prev = s[S_PREV], s[S_PREV + 1], s[S_PREV + 2]
    d_end = s[S_DD_END]
    if force_form:
        acc0 = plant_accelerations(true_p, x0, x1, x2, x3, d_end, f_prev, mz_prev, vx_t, mu,
                                   gs, x4, down)
    else:
        acc0 = plant_accelerations(true_p, x0, x1, x2, x3, d_end + dc_prev, 0.0, mz_prev,
                                   vx_t, mu, gs, x4, down)
    a_y = acc0[0] + vx_t * x1
    if gs != 0.0:
        a_y = a_y - gs * math.sin(down - x4)
    impl_vy = x0 - nom[P_LP] * x1 - nom[P_LFI] * x2 + vx_t * x3
    # What the tractor measures (the driver's angle on its own sensor).
    m_dd = measure(sp[C_ROAD], ss[C_ROAD], sh[C_ROAD], sd[C_ROAD], t, dd)
    m_vx = measure(sp[C_VX], ss[C_VX], sh[C_VX], sd[C_VX], t, vx_t)
    m_vy = measure(sp[C_VY], ss[C_VY], sh[C_VY], sd[C_VY], t, x0)
    m_wt = measure(sp[C_YAW], ss[C_YAW], sh[C_YAW], sd[C_YAW], t, x1)
    m_ay = measure(sp[C_AY], ss[C_AY], sh[C_AY], sd[C_AY], t, a_y)
    m_ivy = measure(sp[C_IMPL_VY], ss[C_IMPL_VY], sh[C_IMPL_VY], sd[C_IMPL_VY], t, impl_vy)
    m_wi = measure(sp[C_IMPL_YAW], ss[C_IMPL_YAW], sh[C_IMPL_YAW], sd[C_IMPL_YAW], t, x2)
    m_th = measure(sp[C_HITCH], ss[C_HITCH], sh[C_HITCH], sd[C_HITCH], t, x3)
    # The reference of tick k at the speed measured at tick k - 1, through its filter.
    v_ref = m_vx if s[S_VX_PREV_SET] == 0.0 else s[S_VX_PREV]
    s[S_VX_PREV], s[S_VX_PREV_SET] = m_vx, 1.0
    a = run[U_SPEED_A]
    if s[S_VF_SET] == 0.0 or a == 1.0:
        s[S_VF] = v_ref
    else:
        s[S_VF] = s[S_VF] + a * (v_ref - s[S_VF])
    s[S_VF_SET] = 1.0
    v_f = s[S_VF]
    if s[S_LAST_DD_SET] != 0.0:
        last = s[S_LAST_DD]
        slope = (m_dd - last) / h if run[U_FIRST_ORDER] != 0.0 else 0.0
        for i in range(n_sub):
            scratch[i] = v_f
        s[S_R], s[S_R + 1] = reference_step(q, s[S_R], s[S_R + 1], h, n_sub, last, slope,
                                            scratch)
    s[S_LAST_DD], s[S_LAST_DD_SET] = m_dd, 1.0
    r0, r1 = s[S_R], s[S_R + 1]
    rd0, rd1 = reference_derivative(q, r0, r1, m_dd, v_f)
    # The estimator, with ν of the last tick.
    e_y, e_z = m_vy - r0, m_wt - r1
    mode = int(law[L_MODE])
    if mode == MODE_HOSM:
        if s[S_EST_SET] == 0.0:
            s[S_CHI], s[S_CHI + 1], s[S_CHI + 2], s[S_CHI + 3] = e_y, 0.0, e_z, 0.0
            s[S_EST_SET] = 1.0
        else:
            imp = law[L_IMPLICIT] != 0.0
            s[S_CHI], s[S_CHI + 1] = super_twisting(s[S_CHI], s[S_CHI + 1], e_y, s[S_NU], h,
                                                    law[L_L1Y], law[L_L2Y], imp)
            s[S_CHI + 2], s[S_CHI + 3] = super_twisting(s[S_CHI + 2], s[S_CHI + 3], e_z,
                                                        s[S_NU + 1], h, law[L_L1Z],
                                                        law[L_L2Z], imp)
    chi1_y, chi2_y, chi1_z, chi2_z = s[S_CHI], s[S_CHI + 1], s[S_CHI + 2], s[S_CHI + 3]
    # The law at the measured state and speed.
    phi_y, phi_z = plant_accelerations(nom, m_vy, m_wt, m_wi, m_th, m_dd, 0.0, 0.0, m_vx,
                                       1.0, 0.0, 0.0, 0.0)[:2]
    if mode == MODE_NONE:
        force_des, mz_des = 0.0, 0.0
    elif mode == MODE_SAMPLED:
        force_des, mz_des, _ = sampled_request(s, nom, q, law, run, m_vy, m_wt, m_wi, m_th,
                                               m_vx, m_dd, r0, r1, e_y, e_z, buf)
    else:
        c2y, c2z = (chi2_y, chi2_z) if mode == MODE_HOSM else (0.0, 0.0)
        force_des, mz_des = cancelling_request(law, nom, e_y, e_z, s[S_I], s[S_I + 1], rd0,
                                               rd1, c2y, c2z, phi_y, phi_z)
    alpha_d = m_dd - (m_vy + nom[P_LF] * m_wt) / m_vx
    delta_c, force, mz, saturated = limit(law, alpha_d, force_des, mz_des, s[S_DC], s[S_MZ],
                                          mode == MODE_SAMPLED and not force_form)
    s[S_DC], s[S_MZ] = delta_c, mz
    s[S_AFS_CMD] = force if force_form else delta_c
    if mode != MODE_NONE and not saturated:
        s[S_I] = s[S_I] + h * e_y
        s[S_I + 1] = s[S_I + 1] + h * e_z
    if mode == MODE_SAMPLED:
        o = S_SAMPLED
        s[o], s[o + 1], s[o + 2], s[o + 3], s[o + 4] = m_vy, m_wt, m_wi, m_th, m_vx
        s[o + 5], s[o + 6], s[o + 7] = m_dd, s[S_AFS_CMD], mz
        s[S_SAMPLED_SET] = 1.0
    g = P_G
    gu_y = nom[g] * force + nom[g + 1] * mz
    gu_z = nom[g + 2] * force + nom[g + 3] * mz
    s[S_NU], s[S_NU + 1] = phi_y + gu_y - rd0, phi_z + gu_z - rd1
    # The actuators over the coming period, and the ground truth δ at the true state.
    fz = scratch[:n_sub]
    mzs = scratch[n_sub:2 * n_sub]
    dcs = scratch[2 * n_sub:3 * n_sub]
    if force_form:
        for i in range(n_sub):
            fz[i], dcs[i] = force, 0.0
    else:
        actuate(ap[0], ast[0], al[0], delta_c, dcs)
        for i in range(n_sub):
            fz[i] = 0.0
    actuate(ap[1], ast[1], al[1], mz, mzs)
    dc_a, f_a, mz_a = dcs[0], fz[0], mzs[0]
    if run[U_SENSORS_IDEAL] == 0.0:
        phi_y, phi_z = plant_accelerations(nom, x0, x1, x2, x3, dd, 0.0, 0.0, vx_t, 1.0, 0.0,
                                           0.0, 0.0)[:2]
    if force_form:
        acc1 = plant_accelerations(true_p, x0, x1, x2, x3, dd, f_a, mz_a, vx_t, mu, gs, x4,
                                   down)
    else:
        acc1 = plant_accelerations(true_p, x0, x1, x2, x3, dd + dc_a, 0.0, mz_a, vx_t, mu, gs,
                                   x4, down)
    delta_y = acc1[0] - phi_y - gu_y
    delta_z = acc1[1] - phi_z - gu_z
    exact_ref = run[U_EXACT_REF] != 0.0
    rt0, rt1 = (r0, r1) if exact_ref else (s[S_RT], s[S_RT + 1])
    values = (t, steer_wheel, dd, delta_c, x0, x1, x2, x3, r0, r1, force, mz, chi1_y, chi2_y,
              chi1_z, chi2_z, delta_y, delta_z, s[S_X + 5], s[S_X + 6], x4,
              vx_t, m_vx, m_vy, m_wt, m_wi, m_th, m_dd, m_ay, dc_a, mz_a, slope_rad, mu, a_y,
              rt0, rt1, m_vy, m_vy - x0)
    for j in range(N_COLUMNS):
        row[j] = values[j]
    # The coming period: the ideal tractor of the true inputs, then the plant.
    if not exact_ref:
        s[S_RT], s[S_RT + 1] = reference_step(q, rt0, rt1, h, n_sub, dd, (dd_next - dd) / h,
                                              vx_sub)
    x = plant_step(true_p, s[S_X:S_X + 7], h, n_sub, dd, (dd_next - dd) / h, vx_sub, mu_sub,
                   gs_sub, down_sub, fz, mzs, dcs)
    for j in range(7):
        s[S_X + j] = x[j]
    s[S_PREV], s[S_PREV + 1], s[S_PREV + 2] = dcs[n_sub - 1], fz[n_sub - 1], mzs[n_sub - 1]
    s[S_DD_END] = dd_next
    return saturated


@kernel
def advance(s, true_p, nom, q, law, run, k0, k1, t, steer, road, vx_t, ground, vx_sub,
            mu_sub, gs_sub, down_sub, sens, rows, keep, acc):
    """Ticks ``k0 … k1 − 1`` of one vehicle; the inputs are indexed from ``k0`` (``steer``,
    ``road``: one more sample than ticks). Fills ``rows`` (when ``keep``) and ``acc``; returns
    the number of valid ticks (the row of the first invalid one is left in ``rows[done]``, or
    ``rows[0]`` when not ``keep``)."""
    n_sub = int(run[U_NSUB])
    scratch = np.empty(3 * n_sub)
    buf = np.empty(7 * n_sub)
    row = np.empty(N_COLUMNS)
    first_order = run[U_FIRST_ORDER] != 0.0
    late = run[U_T_SETTLE]
    for j in range(k1 - k0):
        k = k0 + j
        dd = road[j]
        dd_next = road[j + 1] if first_order else dd
        target = rows[j] if keep else row
        sat = tick(s, true_p, nom, q, law, run, k, t[j], steer[j], dd, dd_next, vx_t[j],
                   ground[j], vx_sub[j], mu_sub[j], gs_sub[j], down_sub[j], sens, target,
                   scratch, buf)
        if invalid_row(target, run):
            if not keep:
                rows[0, :] = target
            return j
        accumulate(acc, t[j], late, target[4] - target[34], target[5] - target[35],
                   target[3], target[10], target[11], target[7], target[16], target[17],
                   target[13] - target[16], target[15] - target[17])
        if sat:
            acc[A_SAT] += 1.0
    return k1 - k0


@parallel_kernel
def advance_batch(states, plants, nom, q, law, run, k0, k1, t, steer, road, vx_t, ground,
                  vx_sub, mu_sub, gs_sub, down_sub, sens, rows, keep, accs, alive, died, bad):
    """:func:`advance` for ``N`` vehicles in parallel (``states``, ``plants``, ``accs`` and
    every array of ``sens`` but the parameters: one entry per vehicle; ``rows``:
    ``(N, ticks, 38)`` when ``keep``, else ``(N, 1, 38)``). A vehicle that turns invalid
    stops: ``died`` gets its tick, ``bad`` its invalid row, and its kept rows stay NaN from
    that tick on."""
    sp, ss, sh, sd, ap, ast, al = sens
    n = states.shape[0]
    for i in prange(n):
        if alive[i]:
            done = advance(states[i], plants[i], nom, q, law, run, k0, k1, t, steer, road,
                           vx_t, ground, vx_sub, mu_sub, gs_sub, down_sub,
                           (sp, ss[i], sh[i], sd[i], ap, ast[i], al[i]), rows[i], keep,
                           accs[i])
            if done < k1 - k0:
                alive[i] = False
                died[i] = k0 + done
                at = done if keep else 0
                bad[i, :] = rows[i, at, :]
                rows[i, at, :] = np.nan


def python_twin():  # type: ignore[no-untyped-def]
    """This module's functions uncompiled (the same source loaded as ``…kernels_python``)."""
    import importlib.util
    import sys

    name = __name__ + '_python'
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, __file__)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
