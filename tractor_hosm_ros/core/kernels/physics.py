"""Kernels of the physics: the Pacejka curve, the tractor–implement plant and its RK4 step,
the ideal tractor (doc/model.md §3–5, §9)."""

from __future__ import annotations

import math

from ._jit import decorators
from .layout import (
    F_DOWN,
    F_GS,
    F_MU,
    F_VX,
    O_ANGLE,
    O_FORCE,
    O_MOMENT,
    P_LF,
    P_LFI,
    P_LI,
    P_LP,
    P_LR,
    P_MI,
    P_MT,
    P_N,
    P_NEG_M,
    P_TIRES,
    R_JT,
    R_LF,
    R_LR,
    R_MT,
    R_TIRES,
)

kernel, _, _ = decorators(__name__)


@kernel
def tire_force(b, c, d, alpha):
    """The simplified Pacejka curve ``F = D sin(C arctan(B α))`` (N; doc/model.md §3): the
    compiled form of :func:`.tires.pacejka`."""
    return d * math.sin(c * math.atan(b * alpha))


@kernel
def plant_accelerations(
    p, v_y, w_t, w_i, theta, delta_f, afs_force, yaw_moment, v_x, friction, g_slope, psi, downhill
):
    """``(v̇_y, ω̇_t, ω̇_i)`` of the plant ``p`` (:meth:`.plant.PlantModel.accelerations`
    over the flat constants)."""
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
    return (
        p[n] * r1 + p[n + 1] * r2 + p[n + 2] * r3,
        p[n + 3] * r1 + p[n + 4] * r2 + p[n + 5] * r3,
        p[n + 6] * r1 + p[n + 7] * r2 + p[n + 8] * r3,
    )


@kernel
def _pose_rate(v_x, v_y, psi):
    """``(Ẋ, Ẏ)`` of the tractor's CG in the field frame."""
    c, s = math.cos(psi), math.sin(psi)
    return v_x * c - v_y * s, v_x * s + v_y * c


@kernel
def plant_step(p, x, h, n_sub, delta0, slope, field, j, out):
    """The state ``x`` (a 7-tuple) advanced by ``h`` in ``n_sub`` RK4 substeps
    (:meth:`.plant.PlantModel.step`). The driver's front angle is ``delta0 + slope·t`` plus
    the AFS angle of each substep; ``field[j]`` holds the speed and ground per substep
    (:data:`.layout.F_VX` …), ``out`` the actuators' outputs (:data:`.layout.O_FORCE` …)."""
    dt = h / n_sub
    half, dt6 = 0.5 * dt, dt / 6.0
    v, wt, wi, th, psi, px, py = x
    for i in range(n_sub):
        u, g, s, dn = field[j, F_VX, i], field[j, F_MU, i], field[j, F_GS, i], field[j, F_DOWN, i]
        f, m = out[O_FORCE, i], out[O_MOMENT, i]
        da = delta0 + slope * (i * dt) + out[O_ANGLE, i]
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
        xa, ya = _pose_rate(u, v, psi)
        xb, yb = _pose_rate(u, v2, psi2)
        xc, yc = _pose_rate(u, v3, psi3)
        xd, yd = _pose_rate(u, v4, psi4)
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
def reference_step(q, y0, y1, h, n_sub, delta_d, slope, v_x, field, j):
    """The reference advanced by ``h`` in ``n_sub`` RK4 substeps with ``δ_d`` ramping at
    ``slope`` (:meth:`.reference.ReferenceModel.step`), at the speed ``v_x``, or (``v_x``
    NaN) at the speed of each substep in ``field[j]``."""
    dt = h / n_sub
    held = v_x == v_x
    for i in range(n_sub):
        u = v_x if held else field[j, F_VX, i]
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
