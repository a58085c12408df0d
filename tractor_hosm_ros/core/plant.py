"""Tractor + towed implement lateral/yaw dynamics (``doc/model.md`` §4) and its fixed-step
integration, for one vehicle or a batch of them.

State ``x = (v_y, ω_t, ω_i, θ, ψ, X, Y)``: tractor lateral velocity at its CG (m/s), tractor
and implement yaw rates (rad/s), hitch angle ``θ = ψ_t − ψ_i`` (rad), tractor heading (rad) and
tractor CG position in the field frame (m). The first four are the dynamic states of the paper;
the pose is integrated alongside for plots. A state is a tuple of seven components: floats for
one vehicle, arrays of shape ``(N,)`` for a batch (:mod:`.backend`).

The equations are ``M [v̇_y, ω̇_t, ω̇_i]ᵀ = f̄ + B [Δ_f, M_z]ᵀ``, ``θ̇ = ω_t − ω_i``. ``M`` is
constant, so its inverse ``N`` is computed once (one LAPACK solve per sample of a batch);
everything per step is plain arithmetic on the flat constants, the same code for both forms.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .backend import BATCH, SCALAR, Backend
from .params import VehicleParams
from .tires import pacejka

State = tuple[float, float, float, float, float, float, float]
ZERO_STATE: State = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

FACTOR_NAMES: tuple[str, ...] = ('m_t', 'm_i', 'j_t', 'j_i', 'd_f_t', 'd_r_t', 'd_r_i')
"""Parameters a true plant scales (doc/model.md §8), in the order of a factor array's columns:
the two masses, the two yaw inertias and the peak forces ``D`` of the front, rear and implement
tires (the fields of :class:`~.params.PlantFactors`)."""


class Substeps(NamedTuple):
    """Per-substep inputs of a plant step (doc/model.md §9), one entry per RK4 substep.

    An empty tuple leaves that group at its default: the model's speed; no friction change
    and flat ground; the step's held commands. ``v_x_mps`` with one entry holds it over the
    whole step.
    """

    v_x_mps: tuple[float, ...] | list[float] = ()
    friction: tuple[float, ...] | list[float] = ()
    g_slope_mps2: tuple[float, ...] | list[float] = ()
    downhill_rad: tuple[float, ...] | list[float] = ()
    afs_force_n: tuple[Any, ...] | list[Any] = ()
    yaw_moment_nm: tuple[Any, ...] | list[Any] = ()
    afs_angle_rad: tuple[Any, ...] | list[Any] = ()
    """Actuator outputs applied in each substep: ``Δ_f``, ``M_z`` and the AFS angle added to
    the front angle (angle form)."""


def mass_entries(
    m_t: Any, m_i: Any, j_t: Any, j_i: Any, l_p: float, l_f_i: float
) -> tuple[Any, Any, Any, Any, Any, Any]:
    """Upper triangle ``(M00, M01, M02, M11, M12, M22)`` of the symmetric mass matrix.

    Floats, or arrays of shape ``(N,)`` for a batch of plants (doc/model.md §4).
    """
    return (
        m_t + m_i,
        -l_p * m_i,
        -l_f_i * m_i,
        j_t + l_p**2 * m_i,
        l_p * l_f_i * m_i,
        j_i + l_f_i**2 * m_i,
    )


def _symmetric(entries: tuple[Any, ...]) -> np.ndarray:
    m00, m01, m02, m11, m12, m22 = (np.asarray(e, dtype=float) for e in entries)
    rows = [[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]]
    out: np.ndarray = np.moveaxis(np.array(rows), (0, 1), (-2, -1))
    return out  # (3, 3), or (N, 3, 3) for arrays


def mass_matrix(v: VehicleParams) -> np.ndarray:
    """The 3×3 generalised mass matrix ``M`` of doc/model.md §4 (symmetric positive definite)."""
    return _symmetric(mass_entries(v.m_t_kg, v.m_i_kg, v.j_t_kgm2, v.j_i_kgm2, v.l_p_m, v.l_f_i_m))


def mass_determinant(v: VehicleParams) -> float:
    """The paper's closed form ``D = J_i m_t (J_t + l_p² m_i) + J_t m_i (J_i + l_f,i² m_t)``."""
    return v.j_i_kgm2 * v.m_t_kg * (v.j_t_kgm2 + v.l_p_m**2 * v.m_i_kg) + v.j_t_kgm2 * v.m_i_kg * (
        v.j_i_kgm2 + v.l_f_i_m**2 * v.m_t_kg
    )


def check_factors(factors: Any) -> np.ndarray:
    """``factors`` as a float array of shape ``(N, 7)`` (columns :data:`FACTOR_NAMES`) in the
    range of :class:`~.params.PlantFactors`, ``(0, 10]``.

    Raises
    ------
    ConfigError
        On a wrong shape or a non-finite or out-of-range factor (sample and name given).
    """
    from .errors import ConfigError

    arr = np.asarray(factors, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != len(FACTOR_NAMES):
        raise ConfigError(
            f'factors must have shape (N >= 1, {len(FACTOR_NAMES)}) with columns '
            f'{", ".join(FACTOR_NAMES)}; got shape {arr.shape}'
        )
    bad = ~(np.isfinite(arr) & (arr > 0.0) & (arr <= 10.0))
    if bad.any():
        j, c = (int(v) for v in np.argwhere(bad)[0])
        raise ConfigError(
            f'factor {FACTOR_NAMES[c]} of sample {j} = {float(arr[j, c])!r} '
            'is outside the allowed range (0, 10]'
        )
    return arr


class PlantModel:
    """Continuous-time right-hand side of the tractor–implement model and its RK4 step.

    Parameters
    ----------
    vehicle
        Parameters (nominal for the controller's model, scaled for a true plant).
    v_x_mps
        Constant longitudinal speed, > 0.
    factors
        ``None``: the plant of ``vehicle``. An ``(N, 7)`` array (columns
        :data:`FACTOR_NAMES`): ``N`` true plants, each ``vehicle`` scaled by its row, with the
        batch backend.
    backend
        Math backend of the states and inputs; default :data:`~.backend.SCALAR` without
        factors, :data:`~.backend.BATCH` with them. A model with one set of parameters and
        the batch backend (the controller's nominal model in a batch run) evaluates the same
        parameters on arrays of states.

    Attributes
    ----------
    size
        Number of parameter sets (1 without factors).
    g, g_inv
        ``G = N₁₂ B`` and its inverse, ``(2, 2)`` (or ``(N, 2, 2)``) numpy arrays.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        v_x_mps: float,
        factors: Any = None,
        backend: Backend | None = None,
    ) -> None:
        if not v_x_mps > 0.0:
            raise ValueError(f'v_x_mps must be > 0, got {v_x_mps!r}')
        self.vehicle = vehicle
        self.v_x_mps = v_x_mps
        self.xp = backend or (SCALAR if factors is None else BATCH)
        v = vehicle
        ft, rt, it = v.front_tire, v.rear_tire, v.implement_tire
        scalars = factors is None
        if scalars:  # the vehicle as given
            self.size = 1
            m_t, m_i, j_t, j_i = v.m_t_kg, v.m_i_kg, v.j_t_kgm2, v.j_i_kgm2
            d_f, d_r, d_i = ft.d_n, rt.d_n, it.d_n
        else:  # the products of VehicleParams.scaled, sample by sample
            f = check_factors(factors).T
            self.size = f.shape[1]
            m_t, m_i, j_t, j_i = (
                v.m_t_kg * f[0],
                v.m_i_kg * f[1],
                v.j_t_kgm2 * f[2],
                v.j_i_kgm2 * f[3],
            )
            d_f, d_r, d_i = ft.d_n * f[4], rt.d_n * f[5], it.d_n * f[6]
        n = np.linalg.inv(_symmetric(mass_entries(m_t, m_i, j_t, j_i, v.l_p_m, v.l_f_i_m)))
        lf = v.l_f_t_m
        # G = N_12 B: effect of (Δ_f, M_z) on (v̇_y, ω̇_t).
        g = np.stack(
            (
                np.stack((n[..., 0, 0] + lf * n[..., 0, 1], n[..., 0, 1]), -1),
                np.stack((n[..., 1, 0] + lf * n[..., 1, 1], n[..., 1, 1]), -1),
            ),
            -2,
        )
        self.g = g
        self.g_inv = np.linalg.inv(g)

        def flat(a: np.ndarray) -> tuple[Any, ...]:
            # (…, k, l) → one entry per (k, l): floats for one plant, (N,) arrays for a batch.
            rows, cols = a.shape[-2:]
            if scalars:
                return tuple(float(a[k, c]) for k in range(rows) for c in range(cols))
            return tuple(np.ascontiguousarray(a[:, k, c]) for k in range(rows) for c in range(cols))

        self._g = flat(g)
        self._g_inv = flat(self.g_inv)
        # Flat constants of the right-hand side, read once per call (hot loop).
        self._n_flat = flat(n)
        self._geometry = (lf, v.l_r_t_m, v.l_p_m, v.l_f_i_m, v.l_f_i_m + v.l_r_i_m)
        self._tires = (ft.b, ft.c, d_f, rt.b, rt.c, d_r, it.b, it.c, d_i)
        # -(m_t + m_i) and m_i: times v_x, the factors of ω_t in f̄1 and (f̄2, f̄3).
        self._neg_m = -(m_t + m_i)
        self._m_t, self._m_i = m_t, m_i
        self._sin, self._cos, self._atan = self.xp.sin, self.xp.cos, self.xp.atan

    def constants(self) -> np.ndarray:
        """The model as the kernels take it (:mod:`.kernels`' plant layout): ``(34,)``, or
        ``(N, 34)`` for a batch of parameter sets."""
        parts = (
            *self._n_flat,
            *self._geometry,
            *self._tires,
            self._neg_m,
            self._m_t,
            self._m_i,
            *self._g,
            *self._g_inv,
        )
        cols = [np.broadcast_to(np.asarray(v, dtype=float), (self.size,)) for v in parts]
        out = np.ascontiguousarray(np.stack(cols, axis=-1))
        return out[0] if self.size == 1 and not self.xp.batched else out

    @property
    def front_tire_d_n(self) -> Any:
        """Peak force ``D`` of the front tire (N): a float, or ``(N,)`` for a batch."""
        return self._tires[2]

    def accelerations(
        self,
        v_y: Any,
        w_t: Any,
        w_i: Any,
        theta: Any,
        delta_f_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        v_x_mps: Any = None,
        friction: float = 1.0,
        g_slope_mps2: float = 0.0,
        psi_rad: Any = 0.0,
        downhill_rad: float = 0.0,
    ) -> tuple[Any, Any, Any]:
        """``(v̇_y, ω̇_t, ω̇_i)`` for front angle ``δ_f``, AFS force ``Δ_f`` and moment ``M_z``.

        Angle form: pass ``δ_f = δ_d + δ_c`` and ``Δ_f = 0``. Force form: ``δ_f = δ_d``.
        Conditions (doc/model.md §9): ``v_x_mps`` (default: the model's speed), a
        ``friction`` factor on every tire's ``D``, and on a side slope ``g sin φ``
        (``g_slope_mps2``) with the tractor heading ``psi_rad`` and the field's downhill
        heading ``downhill_rad``: gravity pushes each body sideways by
        ``m g sin φ sin(ψ_s − ψ_body)``.
        """
        sin = self._sin
        vx = self.v_x_mps if v_x_mps is None else v_x_mps
        lf, lr, lp, lfi, l_i = self._geometry  # l_i = l_f,i + l_r,i: hitch to implement axle
        bf, cf, df, br, cr, dr, bi, ci, di = self._tires
        if friction != 1.0:
            df, dr, di = df * friction, dr * friction, di * friction
        a_f = delta_f_rad - (v_y + lf * w_t) / vx
        a_r = -(v_y - lr * w_t) / vx
        a_i = -theta - (v_y - lp * w_t - l_i * w_i) / vx
        xp = self.xp
        f_f = pacejka(bf, cf, df, a_f, xp)
        f_r = pacejka(br, cr, dr, a_r, xp)
        f_i = pacejka(bi, ci, di, a_i, xp)
        mi_vx_w = (self._m_i * vx) * w_t
        # f̄ + B u, doc/model.md §4.
        r1 = (self._neg_m * vx) * w_t + f_f + f_r + f_i + afs_force_n
        r2 = lp * mi_vx_w + lf * f_f - lr * f_r - lp * f_i + lf * afs_force_n + yaw_moment_nm
        r3 = lfi * mi_vx_w - l_i * f_i
        if g_slope_mps2:
            # Lateral gravity at each CG; at the implement CG it acts through the hitch, with
            # the lever arms of the implement's own terms (doc/model.md §9).
            rel = downhill_rad - psi_rad
            f_gt = self._m_t * g_slope_mps2 * sin(rel)
            f_gi = self._m_i * g_slope_mps2 * sin(rel + theta)
            r1 = r1 + f_gt + f_gi
            r2 = r2 - lp * f_gi
            r3 = r3 - lfi * f_gi
        n00, n01, n02, n10, n11, n12, n20, n21, n22 = self._n_flat
        return (
            n00 * r1 + n01 * r2 + n02 * r3,
            n10 * r1 + n11 * r2 + n12 * r3,
            n20 * r1 + n21 * r2 + n22 * r3,
        )

    def derivative(
        self, x: tuple[Any, ...], delta_f_rad: Any, afs_force_n: Any, yaw_moment_nm: Any
    ) -> tuple[Any, ...]:
        """Full state derivative including the planar pose."""
        v_y, w_t, w_i, theta, psi = x[0], x[1], x[2], x[3], x[4]
        dv, dwt, dwi = self.accelerations(
            v_y, w_t, w_i, theta, delta_f_rad, afs_force_n, yaw_moment_nm
        )
        c, s = self._cos(psi), self._sin(psi)
        vx = self.v_x_mps
        return (dv, dwt, dwi, w_t - w_i, w_t, vx * c - v_y * s, vx * s + v_y * c)

    def step(
        self,
        x: tuple[Any, ...],
        h_s: float,
        delta_f_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        max_step_s: float = 0.001,
        delta_f_end_rad: Any = None,
        substeps: 'Substeps | None' = None,
    ) -> tuple[Any, ...]:
        """Advance ``x`` by ``h_s`` with fixed RK4 substeps ``<= max_step_s``.

        ``afs_force_n`` and ``yaw_moment_nm`` are held (zero-order hold: actuator commands).
        The front angle goes linearly from ``delta_f_rad`` to ``delta_f_end_rad`` over the
        step (first-order hold of the driver's continuous steering; held if ``None``).
        ``substeps`` gives per-substep actuator outputs and conditions instead
        (:class:`Substeps`; each list must have one entry per substep).
        """
        return self._rk4(
            x,
            h_s,
            delta_f_rad,
            afs_force_n,
            yaw_moment_nm,
            max_step_s,
            delta_f_end_rad,
            True,
            substeps,
        )

    def step_dynamics(
        self,
        x: tuple[Any, ...],
        h_s: float,
        delta_f_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        max_step_s: float = 0.001,
        delta_f_end_rad: Any = None,
        v_x_mps: float | None = None,
    ) -> tuple[Any, ...]:
        """:meth:`step` without the pose: ``(v_y, ω_t, ω_i, θ)`` advanced, pose returned as is.

        The dynamic states do not depend on the pose (on flat ground), so they equal those of
        :meth:`step` bit for bit; the controller's one-period predictions use this, at the
        speed ``v_x_mps`` (default: the model's).
        """
        subs = None if v_x_mps is None else Substeps(v_x_mps=(v_x_mps,))
        return self._rk4(
            x,
            h_s,
            delta_f_rad,
            afs_force_n,
            yaw_moment_nm,
            max_step_s,
            delta_f_end_rad,
            False,
            subs,
        )

    @staticmethod
    def substep_count(h_s: float, max_step_s: float) -> int:
        """Number of RK4 substeps of a step ``h_s``: the fewest with ``dt <= max_step_s``."""
        return max(1, math.ceil(h_s / max_step_s - 1e-9))

    def _rk4(
        self,
        x: tuple[Any, ...],
        h_s: float,
        delta_f_rad: Any,
        afs_force_n: Any,
        yaw_moment_nm: Any,
        max_step_s: float,
        delta_f_end_rad: Any,
        pose: bool,
        subs: 'Substeps | None' = None,
    ) -> tuple[Any, ...]:
        # RK4 written out per component: the stages are those of :meth:`derivative`. Each
        # component is a float or an (N,) array; the operations are the same (never in
        # place: ``a = a + b``, so the caller's arrays are not modified).
        n_sub = self.substep_count(h_s, max_step_s)
        dt = h_s / n_sub
        half, dt6 = 0.5 * dt, dt / 6.0
        d0 = delta_f_rad
        slope = 0.0 if delta_f_end_rad is None else (delta_f_end_rad - d0) / h_s
        acc = self.accelerations
        cos, sin = self._cos, self._sin
        vx = self.v_x_mps
        fz, mz = afs_force_n, yaw_moment_nm
        dc: Any = 0.0
        mu, gs, down = 1.0, 0.0, 0.0
        if subs is not None:
            per_vx, per_mu, per_gs, per_down = (
                subs.v_x_mps,
                subs.friction,
                subs.g_slope_mps2,
                subs.downhill_rad,
            )
            per_fz, per_mz, per_dc = subs.afs_force_n, subs.yaw_moment_nm, subs.afs_angle_rad
        v, wt, wi, th, psi, px, py = x
        for i in range(n_sub):
            if subs is not None:
                if per_vx:
                    vx = per_vx[i] if len(per_vx) > 1 else per_vx[0]
                if per_mu:
                    mu, gs, down = per_mu[i], per_gs[i], per_down[i]
                if per_mz:
                    fz, mz, dc = per_fz[i], per_mz[i], per_dc[i]
            da = d0 + slope * (i * dt) + dc
            db = da + slope * (0.5 * dt)
            dc_ = da + slope * dt
            if gs:  # the slope's lateral gravity depends on the heading of each stage
                psi2 = psi + half * wt
                a0, a1, a2 = acc(v, wt, wi, th, da, fz, mz, vx, mu, gs, psi, down)
            else:
                a0, a1, a2 = acc(v, wt, wi, th, da, fz, mz, vx, mu)
            a3 = wt - wi
            v2, wt2, wi2, th2 = v + half * a0, wt + half * a1, wi + half * a2, th + half * a3
            if gs:
                b0, b1, b2 = acc(v2, wt2, wi2, th2, db, fz, mz, vx, mu, gs, psi2, down)
                psi3 = psi + half * wt2
            else:
                b0, b1, b2 = acc(v2, wt2, wi2, th2, db, fz, mz, vx, mu)
            b3 = wt2 - wi2
            v3, wt3, wi3, th3 = v + half * b0, wt + half * b1, wi + half * b2, th + half * b3
            if gs:
                c0, c1, c2 = acc(v3, wt3, wi3, th3, db, fz, mz, vx, mu, gs, psi3, down)
                psi4 = psi + dt * wt3
            else:
                c0, c1, c2 = acc(v3, wt3, wi3, th3, db, fz, mz, vx, mu)
            c3 = wt3 - wi3
            v4, wt4, wi4, th4 = v + dt * c0, wt + dt * c1, wi + dt * c2, th + dt * c3
            if gs:
                e0, e1, e2 = acc(v4, wt4, wi4, th4, dc_, fz, mz, vx, mu, gs, psi4, down)
            else:
                e0, e1, e2 = acc(v4, wt4, wi4, th4, dc_, fz, mz, vx, mu)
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
                psi = psi + dt6 * (wt + 2.0 * wt2 + 2.0 * wt3 + wt4)
                px = px + dt6 * (xa + 2.0 * xb + 2.0 * xc + xd)
                py = py + dt6 * (ya + 2.0 * yb + 2.0 * yc + yd)
            v = v + dt6 * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
            wt = wt + dt6 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
            wi = wi + dt6 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
            th = th + dt6 * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
        return (v, wt, wi, th, psi, px, py)

    # --- the controller's view (nominal model, doc/model.md §6) ----------------------------

    def drift(
        self, v_y: Any, w_t: Any, w_i: Any, theta: Any, delta_d_rad: Any, v_x_mps: Any = None
    ) -> tuple[Any, Any]:
        """``φ(x) = N₁₂ f̄(x, δ_d)``: ``(v̇_y, ω̇_t)`` with the driver's steer alone."""
        a = self.accelerations(v_y, w_t, w_i, theta, delta_d_rad, 0.0, 0.0, v_x_mps)
        return a[0], a[1]

    def input_effect(self, afs_force_n: Any, yaw_moment_nm: Any) -> tuple[Any, Any]:
        """``G u``: effect of ``(Δ_f, M_z)`` on ``(v̇_y, ω̇_t)``."""
        g00, g01, g10, g11 = self._g
        return (g00 * afs_force_n + g01 * yaw_moment_nm, g10 * afs_force_n + g11 * yaw_moment_nm)

    def input_for(self, a_y: Any, a_z: Any) -> tuple[Any, Any]:
        """``G⁻¹ a``: the ``(Δ_f, M_z)`` producing the acceleration change ``a``."""
        gi00, gi01, gi10, gi11 = self._g_inv
        return gi00 * a_y + gi01 * a_z, gi10 * a_y + gi11 * a_z


def implement_lateral_velocity(x: tuple[Any, ...], vehicle: VehicleParams, v_x_mps: float) -> Any:
    """Lateral velocity of the implement CG in its own frame (m/s; small angles, §4).

    ``v_y,i = v_y − l_p ω_t − l_f,i ω_i + v_x θ``: the tractor CG velocity carried to the hitch,
    then along the drawbar to the implement CG, seen in the implement frame.
    """
    return x[0] - vehicle.l_p_m * x[1] - vehicle.l_f_i_m * x[2] + v_x_mps * x[3]


def hitch_and_implement(
    x: State, vehicle: VehicleParams
) -> tuple[float, float, float, float, float]:
    """Planar positions ``(X_hitch, Y_hitch, X_impl, Y_impl, ψ_impl)`` from the state (m, rad)."""
    psi, px, py = x[4], x[5], x[6]
    hx = px - vehicle.l_p_m * math.cos(psi)
    hy = py - vehicle.l_p_m * math.sin(psi)
    psi_i = psi - x[3]
    ix = hx - vehicle.l_f_i_m * math.cos(psi_i)
    iy = hy - vehicle.l_f_i_m * math.sin(psi_i)
    return hx, hy, ix, iy, psi_i
