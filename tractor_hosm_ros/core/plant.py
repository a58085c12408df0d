"""Tractor + towed implement lateral/yaw dynamics (MODEL §4) and its fixed-step integration.

State ``x = (v_y, ω_t, ω_i, θ, ψ, X, Y)``: tractor lateral velocity at its CG (m/s), tractor
and implement yaw rates (rad/s), hitch angle ``θ = ψ_t − ψ_i`` (rad), tractor heading (rad) and
tractor CG position in the field frame (m). The first four are the dynamic states of the paper;
the pose is integrated alongside for plots.

The equations are ``M [v̇_y, ω̇_t, ω̇_i]ᵀ = f̄ + B [Δ_f, M_z]ᵀ``, ``θ̇ = ω_t − ω_i``. ``M`` is
constant, so its inverse ``N`` is computed once; everything per step is plain float arithmetic.
"""

from __future__ import annotations

import math
from math import atan, cos, sin

import numpy as np

from .params import VehicleParams

State = tuple[float, float, float, float, float, float, float]
ZERO_STATE: State = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def mass_matrix(v: VehicleParams) -> np.ndarray:
    """The 3×3 generalised mass matrix ``M`` of MODEL §4 (symmetric positive definite)."""
    mi = v.m_i_kg
    return np.array([
        [v.m_t_kg + mi, -v.l_p_m * mi, -v.l_f_i_m * mi],
        [-v.l_p_m * mi, v.j_t_kgm2 + v.l_p_m ** 2 * mi, v.l_p_m * v.l_f_i_m * mi],
        [-v.l_f_i_m * mi, v.l_p_m * v.l_f_i_m * mi, v.j_i_kgm2 + v.l_f_i_m ** 2 * mi],
    ])


def mass_determinant(v: VehicleParams) -> float:
    """The paper's closed form ``D = J_i m_t (J_t + l_p² m_i) + J_t m_i (J_i + l_f,i² m_t)``."""
    return (v.j_i_kgm2 * v.m_t_kg * (v.j_t_kgm2 + v.l_p_m ** 2 * v.m_i_kg)
            + v.j_t_kgm2 * v.m_i_kg * (v.j_i_kgm2 + v.l_f_i_m ** 2 * v.m_t_kg))


class PlantModel:
    """Continuous-time right-hand side of the tractor–implement model.

    Parameters
    ----------
    vehicle
        Parameters (nominal for the controller's model, scaled for the true plant).
    v_x_mps
        Constant longitudinal speed, > 0.
    """

    def __init__(self, vehicle: VehicleParams, v_x_mps: float) -> None:
        if not v_x_mps > 0.0:
            raise ValueError(f'v_x_mps must be > 0, got {v_x_mps!r}')
        self.vehicle = vehicle
        self.v_x_mps = v_x_mps
        self.mass = mass_matrix(vehicle)
        n = np.linalg.inv(self.mass)
        lf = vehicle.l_f_t_m
        # G = N_12 B: effect of (Δ_f, M_z) on (v̇_y, ω̇_t).
        self.g = np.array([[n[0, 0] + lf * n[0, 1], n[0, 1]],
                           [n[1, 0] + lf * n[1, 1], n[1, 1]]])
        self.g_inv = np.linalg.inv(self.g)
        self._g = tuple(tuple(float(a) for a in row) for row in self.g)
        self._g_inv = tuple(tuple(float(a) for a in row) for row in self.g_inv)
        # Flat constants of the right-hand side, read once per call (hot loop).
        self._n_flat = tuple(float(a) for a in n.ravel())
        self._geometry = (lf, vehicle.l_r_t_m, vehicle.l_p_m, vehicle.l_f_i_m,
                          vehicle.l_f_i_m + vehicle.l_r_i_m)
        ft, rt, it = vehicle.front_tire, vehicle.rear_tire, vehicle.implement_tire
        self._tires = (ft.b, ft.c, ft.d_n, rt.b, rt.c, rt.d_n, it.b, it.c, it.d_n)
        # -(m_t + m_i) v_x and m_i v_x: the factors of ω_t in f̄1 and (f̄2, f̄3).
        self._m_vx = -(vehicle.m_t_kg + vehicle.m_i_kg) * v_x_mps
        self._mi_vx = vehicle.m_i_kg * v_x_mps

    def accelerations(self, v_y: float, w_t: float, w_i: float, theta: float,
                      delta_f_rad: float, afs_force_n: float,
                      yaw_moment_nm: float) -> tuple[float, float, float]:
        """``(v̇_y, ω̇_t, ω̇_i)`` for front angle ``δ_f``, AFS force ``Δ_f`` and moment ``M_z``.

        Angle form: pass ``δ_f = δ_d + δ_c`` and ``Δ_f = 0``. Force form: ``δ_f = δ_d``.
        """
        vx = self.v_x_mps
        lf, lr, lp, lfi, l_i = self._geometry  # l_i = l_f,i + l_r,i: hitch to implement axle
        bf, cf, df, br, cr, dr, bi, ci, di = self._tires
        a_f = delta_f_rad - (v_y + lf * w_t) / vx
        a_r = -(v_y - lr * w_t) / vx
        a_i = -theta - (v_y - lp * w_t - l_i * w_i) / vx
        f_f = df * sin(cf * atan(bf * a_f))
        f_r = dr * sin(cr * atan(br * a_r))
        f_i = di * sin(ci * atan(bi * a_i))
        mi_vx_w = self._mi_vx * w_t
        # f̄ + B u, MODEL §4.
        r1 = self._m_vx * w_t + f_f + f_r + f_i + afs_force_n
        r2 = lp * mi_vx_w + lf * f_f - lr * f_r - lp * f_i + lf * afs_force_n + yaw_moment_nm
        r3 = lfi * mi_vx_w - l_i * f_i
        n00, n01, n02, n10, n11, n12, n20, n21, n22 = self._n_flat
        return (n00 * r1 + n01 * r2 + n02 * r3,
                n10 * r1 + n11 * r2 + n12 * r3,
                n20 * r1 + n21 * r2 + n22 * r3)

    def derivative(self, x: State, delta_f_rad: float, afs_force_n: float,
                   yaw_moment_nm: float) -> State:
        """Full state derivative including the planar pose."""
        v_y, w_t, w_i, theta, psi = x[0], x[1], x[2], x[3], x[4]
        dv, dwt, dwi = self.accelerations(v_y, w_t, w_i, theta, delta_f_rad, afs_force_n,
                                          yaw_moment_nm)
        c, s = cos(psi), sin(psi)
        vx = self.v_x_mps
        return (dv, dwt, dwi, w_t - w_i, w_t, vx * c - v_y * s, vx * s + v_y * c)

    def step(self, x: State, h_s: float, delta_f_rad: float, afs_force_n: float,
             yaw_moment_nm: float, max_step_s: float = 0.001,
             delta_f_end_rad: float | None = None) -> State:
        """Advance ``x`` by ``h_s`` with fixed RK4 substeps ``<= max_step_s``.

        ``afs_force_n`` and ``yaw_moment_nm`` are held (zero-order hold: actuator commands).
        The front angle goes linearly from ``delta_f_rad`` to ``delta_f_end_rad`` over the
        step (first-order hold of the driver's continuous steering; held if ``None``).
        """
        return self._rk4(x, h_s, delta_f_rad, afs_force_n, yaw_moment_nm, max_step_s,
                         delta_f_end_rad, True)

    def step_dynamics(self, x: State, h_s: float, delta_f_rad: float, afs_force_n: float,
                      yaw_moment_nm: float, max_step_s: float = 0.001,
                      delta_f_end_rad: float | None = None) -> State:
        """:meth:`step` without the pose: ``(v_y, ω_t, ω_i, θ)`` advanced, pose returned as is.

        The dynamic states do not depend on the pose, so they equal those of :meth:`step`
        bit for bit; the controller's one-period predictions use this.
        """
        return self._rk4(x, h_s, delta_f_rad, afs_force_n, yaw_moment_nm, max_step_s,
                         delta_f_end_rad, False)

    def _rk4(self, x: State, h_s: float, delta_f_rad: float, afs_force_n: float,
             yaw_moment_nm: float, max_step_s: float, delta_f_end_rad: float | None,
             pose: bool) -> State:
        # RK4 written out per component: the stages are those of :meth:`derivative`.
        n_sub = max(1, math.ceil(h_s / max_step_s - 1e-9))
        dt = h_s / n_sub
        half, dt6 = 0.5 * dt, dt / 6.0
        d0 = delta_f_rad
        slope = 0.0 if delta_f_end_rad is None else (delta_f_end_rad - d0) / h_s
        acc = self.accelerations
        vx = self.v_x_mps
        fz, mz = afs_force_n, yaw_moment_nm
        v, wt, wi, th, psi, px, py = x
        for i in range(n_sub):
            da = d0 + slope * (i * dt)
            db = da + slope * (0.5 * dt)
            dc = da + slope * dt
            a0, a1, a2 = acc(v, wt, wi, th, da, fz, mz)
            a3 = wt - wi
            v2, wt2, wi2, th2 = v + half * a0, wt + half * a1, wi + half * a2, th + half * a3
            b0, b1, b2 = acc(v2, wt2, wi2, th2, db, fz, mz)
            b3 = wt2 - wi2
            v3, wt3, wi3, th3 = v + half * b0, wt + half * b1, wi + half * b2, th + half * b3
            c0, c1, c2 = acc(v3, wt3, wi3, th3, db, fz, mz)
            c3 = wt3 - wi3
            v4, wt4, wi4, th4 = v + dt * c0, wt + dt * c1, wi + dt * c2, th + dt * c3
            e0, e1, e2 = acc(v4, wt4, wi4, th4, dc, fz, mz)
            e3 = wt4 - wi4
            if pose:
                # ψ̇ = ω_t, Ẋ = v_x cos ψ − v_y sin ψ, Ẏ = v_x sin ψ + v_y cos ψ per stage.
                ca, sa = cos(psi), sin(psi)
                psi2 = psi + half * wt
                cb, sb = cos(psi2), sin(psi2)
                psi3 = psi + half * wt2
                cc, sc = cos(psi3), sin(psi3)
                psi4 = psi + dt * wt3
                cd, sd = cos(psi4), sin(psi4)
                xa, ya = vx * ca - v * sa, vx * sa + v * ca
                xb, yb = vx * cb - v2 * sb, vx * sb + v2 * cb
                xc, yc = vx * cc - v3 * sc, vx * sc + v3 * cc
                xd, yd = vx * cd - v4 * sd, vx * sd + v4 * cd
                psi += dt6 * (wt + 2.0 * wt2 + 2.0 * wt3 + wt4)
                px += dt6 * (xa + 2.0 * xb + 2.0 * xc + xd)
                py += dt6 * (ya + 2.0 * yb + 2.0 * yc + yd)
            v += dt6 * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
            wt += dt6 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
            wi += dt6 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
            th += dt6 * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
        return (v, wt, wi, th, psi, px, py)

    # --- the controller's view (nominal model, MODEL §6) -----------------------------------

    def drift(self, v_y: float, w_t: float, w_i: float, theta: float,
              delta_d_rad: float) -> tuple[float, float]:
        """``φ(x) = N₁₂ f̄(x, δ_d)``: ``(v̇_y, ω̇_t)`` with the driver's steer alone."""
        a = self.accelerations(v_y, w_t, w_i, theta, delta_d_rad, 0.0, 0.0)
        return a[0], a[1]

    def input_effect(self, afs_force_n: float, yaw_moment_nm: float) -> tuple[float, float]:
        """``G u``: effect of ``(Δ_f, M_z)`` on ``(v̇_y, ω̇_t)``."""
        g = self._g
        return (g[0][0] * afs_force_n + g[0][1] * yaw_moment_nm,
                g[1][0] * afs_force_n + g[1][1] * yaw_moment_nm)

    def input_for(self, a_y: float, a_z: float) -> tuple[float, float]:
        """``G⁻¹ a``: the ``(Δ_f, M_z)`` producing the acceleration change ``a``."""
        gi = self._g_inv
        return gi[0][0] * a_y + gi[0][1] * a_z, gi[1][0] * a_y + gi[1][1] * a_z


def hitch_and_implement(x: State, vehicle: VehicleParams) -> tuple[float, float, float, float, float]:
    """Planar positions ``(X_hitch, Y_hitch, X_impl, Y_impl, ψ_impl)`` from the state (m, rad)."""
    psi, px, py = x[4], x[5], x[6]
    hx = px - vehicle.l_p_m * math.cos(psi)
    hy = py - vehicle.l_p_m * math.sin(psi)
    psi_i = psi - x[3]
    ix = hx - vehicle.l_f_i_m * math.cos(psi_i)
    iy = hy - vehicle.l_f_i_m * math.sin(psi_i)
    return hx, hy, ix, iy, psi_i
