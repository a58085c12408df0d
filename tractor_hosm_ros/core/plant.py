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
        self._n = tuple(tuple(float(a) for a in row) for row in n)
        lf = vehicle.l_f_t_m
        # G = N_12 B: effect of (Δ_f, M_z) on (v̇_y, ω̇_t).
        self.g = np.array([[n[0, 0] + lf * n[0, 1], n[0, 1]],
                           [n[1, 0] + lf * n[1, 1], n[1, 1]]])
        self.g_inv = np.linalg.inv(self.g)
        self._g = tuple(tuple(float(a) for a in row) for row in self.g)
        self._g_inv = tuple(tuple(float(a) for a in row) for row in self.g_inv)

    def accelerations(self, v_y: float, w_t: float, w_i: float, theta: float,
                      delta_f_rad: float, afs_force_n: float,
                      yaw_moment_nm: float) -> tuple[float, float, float]:
        """``(v̇_y, ω̇_t, ω̇_i)`` for front angle ``δ_f``, AFS force ``Δ_f`` and moment ``M_z``.

        Angle form: pass ``δ_f = δ_d + δ_c`` and ``Δ_f = 0``. Force form: ``δ_f = δ_d``.
        """
        v = self.vehicle
        vx = self.v_x_mps
        lf, lr, lp, lfi = v.l_f_t_m, v.l_r_t_m, v.l_p_m, v.l_f_i_m
        a_f = delta_f_rad - (v_y + lf * w_t) / vx
        a_r = -(v_y - lr * w_t) / vx
        a_i = -theta - (v_y - lp * w_t - (lfi + v.l_r_i_m) * w_i) / vx
        ft, rt, it = v.front_tire, v.rear_tire, v.implement_tire
        f_f = ft.d_n * math.sin(ft.c * math.atan(ft.b * a_f))
        f_r = rt.d_n * math.sin(rt.c * math.atan(rt.b * a_r))
        f_i = it.d_n * math.sin(it.c * math.atan(it.b * a_i))
        mi_vx_w = v.m_i_kg * vx * w_t
        # f̄ + B u, MODEL §4.
        r1 = -(v.m_t_kg + v.m_i_kg) * vx * w_t + f_f + f_r + f_i + afs_force_n
        r2 = lp * mi_vx_w + lf * f_f - lr * f_r - lp * f_i + lf * afs_force_n + yaw_moment_nm
        r3 = lfi * mi_vx_w - (lfi + v.l_r_i_m) * f_i
        n = self._n
        return (n[0][0] * r1 + n[0][1] * r2 + n[0][2] * r3,
                n[1][0] * r1 + n[1][1] * r2 + n[1][2] * r3,
                n[2][0] * r1 + n[2][1] * r2 + n[2][2] * r3)

    def derivative(self, x: State, delta_f_rad: float, afs_force_n: float,
                   yaw_moment_nm: float) -> State:
        """Full state derivative including the planar pose."""
        v_y, w_t, w_i, theta, psi = x[0], x[1], x[2], x[3], x[4]
        dv, dwt, dwi = self.accelerations(v_y, w_t, w_i, theta, delta_f_rad, afs_force_n,
                                          yaw_moment_nm)
        c, s = math.cos(psi), math.sin(psi)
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
        n_sub = max(1, math.ceil(h_s / max_step_s - 1e-9))
        dt = h_s / n_sub
        d0 = delta_f_rad
        slope = 0.0 if delta_f_end_rad is None else (delta_f_end_rad - d0) / h_s
        f = self.derivative
        fz, mz = afs_force_n, yaw_moment_nm
        for i in range(n_sub):
            da = d0 + slope * (i * dt)
            db = da + slope * (0.5 * dt)
            dc = da + slope * dt
            k1 = f(x, da, fz, mz)
            x2 = tuple(xi + 0.5 * dt * ki for xi, ki in zip(x, k1))
            k2 = f(x2, db, fz, mz)  # type: ignore[arg-type]
            x3 = tuple(xi + 0.5 * dt * ki for xi, ki in zip(x, k2))
            k3 = f(x3, db, fz, mz)  # type: ignore[arg-type]
            x4 = tuple(xi + dt * ki for xi, ki in zip(x, k3))
            k4 = f(x4, dc, fz, mz)  # type: ignore[arg-type]
            x = tuple(xi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)  # type: ignore[assignment]
                      for xi, a, b, c, d in zip(x, k1, k2, k3, k4))
        return x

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
