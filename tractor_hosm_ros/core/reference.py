"""The "ideal tractor" reference model (doc/model.md §5, paper eq. 33–35).

Same single-track tractor as the plant, without implement and without control inputs, with the
nominal ``m_t``, ``J_t`` and the reference tires. It turns the driver's road-wheel angle into the
lateral velocity and yaw rate the controlled tractor should have, at the speed it is given (the
controller's reference runs on the measured speed). Floats, or ``(N,)`` arrays with the batch
:mod:`.backend` (one reference per sample when every sample measures its own inputs).
"""

from __future__ import annotations

import math
from typing import Any

from .backend import SCALAR, Backend
from .params import ReferenceParams, VehicleParams
from .tires import pacejka

RefState = tuple[Any, Any]


class ReferenceModel:
    """Right-hand side and fixed-step RK4 integration of the reference model.

    Parameters
    ----------
    vehicle
        Nominal vehicle (only ``m_t``, ``J_t``, ``l_f,t``, ``l_r,t`` are used).
    reference
        Reference tires.
    v_x_mps
        Longitudinal speed, > 0 (the default of every call that gives none).
    backend
        Floats (default) or ``(N,)`` arrays.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        reference: ReferenceParams,
        v_x_mps: float,
        backend: Backend = SCALAR,
    ) -> None:
        if not v_x_mps > 0.0:
            raise ValueError(f'v_x_mps must be > 0, got {v_x_mps!r}')
        self.vehicle = vehicle
        self.reference = reference
        self.v_x_mps = v_x_mps
        self.xp = backend
        self._sin, self._atan = backend.sin, backend.atan
        ft, rt = reference.front_tire, reference.rear_tire
        # Flat constants of the right-hand side, read once per call (hot loop).
        self._constants = (
            vehicle.l_f_t_m,
            vehicle.l_r_t_m,
            vehicle.m_t_kg,
            vehicle.j_t_kgm2,
            ft.b,
            ft.c,
            ft.d_n,
            rt.b,
            rt.c,
            rt.d_n,
        )

    def constants(self) -> Any:
        """The model as the kernels take it (:mod:`.kernels`' reference layout)."""
        import numpy as np

        return np.array(self._constants, dtype=float)

    def derivative(self, r: RefState, delta_d_rad: Any, v_x_mps: Any = None) -> RefState:
        """``ṙ = (v̇_y,ref, ω̇_ref)`` at state ``r``, road-wheel angle ``δ_d`` and speed."""
        lf, lr, m_t, j_t, bf, cf, df, br, cr, dr = self._constants
        xp = self.xp
        vx = self.v_x_mps if v_x_mps is None else v_x_mps
        v_y, w = r
        a_f = delta_d_rad - (v_y + lf * w) / vx
        a_r = -(v_y - lr * w) / vx
        f_f = pacejka(bf, cf, df, a_f, xp)
        f_r = pacejka(br, cr, dr, a_r, xp)
        return (-vx * w + (f_f + f_r) / m_t, (lf * f_f - lr * f_r) / j_t)

    def step(
        self,
        r: RefState,
        h_s: float,
        delta_d_rad: Any,
        max_step_s: float = 0.001,
        delta_d_end_rad: Any = None,
        v_x_mps: Any = None,
    ) -> RefState:
        """Advance ``r`` by ``h_s`` with RK4 substeps ``<= max_step_s``.

        ``δ_d`` goes linearly from ``delta_d_rad`` to ``delta_d_end_rad`` (first-order hold;
        held if ``None``), as the plant sees it. ``v_x_mps``: held over the step (a value), or
        one value per substep (a list), or the model's speed (``None``).
        """
        n_sub = max(1, math.ceil(h_s / max_step_s - 1e-9))
        dt = h_s / n_sub
        slope = 0.0 if delta_d_end_rad is None else (delta_d_end_rad - delta_d_rad) / h_s
        f = self.derivative
        per_substep = isinstance(v_x_mps, list)
        vx = v_x_mps
        y0, y1 = r
        for i in range(n_sub):
            if per_substep:
                vx = v_x_mps[i]
            da = delta_d_rad + slope * (i * dt)
            db = da + slope * (0.5 * dt)
            dc = da + slope * dt
            a0, a1 = f((y0, y1), da, vx)
            b0, b1 = f((y0 + 0.5 * dt * a0, y1 + 0.5 * dt * a1), db, vx)
            c0, c1 = f((y0 + 0.5 * dt * b0, y1 + 0.5 * dt * b1), db, vx)
            d0, d1 = f((y0 + dt * c0, y1 + dt * c1), dc, vx)
            y0 = y0 + dt / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
            y1 = y1 + dt / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        return (y0, y1)

    def steady_state(self, delta_d_rad: float) -> RefState:
        """Algebraic steady state ``ṙ = 0`` for a constant ``δ_d``.

        Newton-type root finding started from the linear-tire (cornering stiffness ``BCD``)
        solution.

        Raises
        ------
        ArithmeticError
            If no equilibrium is found (the residual is checked, never assumed).
        """
        import numpy as np
        from scipy.optimize import root

        v, ref, vx = self.vehicle, self.reference, self.v_x_mps
        cf = ref.front_tire.b * ref.front_tire.c * ref.front_tire.d_n
        cr = ref.rear_tire.b * ref.rear_tire.c * ref.rear_tire.d_n
        lf, lr = v.l_f_t_m, v.l_r_t_m
        # Linear single-track equilibrium: A [v_y, ω] = b.
        a = np.array(
            [
                [-(cf + cr) / vx, -v.m_t_kg * vx - (cf * lf - cr * lr) / vx],
                [-(cf * lf - cr * lr) / vx, -(cf * lf * lf + cr * lr * lr) / vx],
            ]
        )
        b = np.array([-cf * delta_d_rad, -lf * cf * delta_d_rad])
        guess = np.linalg.solve(a, b)
        scale = np.array([v.m_t_kg, v.j_t_kgm2])
        sol = root(
            lambda y: np.array(self.derivative((y[0], y[1]), delta_d_rad)) * scale,
            guess,
            method='hybr',
            options={'xtol': 1e-13},
        )
        residual = np.abs(self.derivative((sol.x[0], sol.x[1]), delta_d_rad))
        if not np.all(residual < 1e-9):  # judged by the residual, not the solver's flag
            raise ArithmeticError(
                f'no reference equilibrium found for delta_d = {delta_d_rad:g} rad: {sol.message}'
            )
        return float(sol.x[0]), float(sol.x[1])


class SpeedFilter:
    """The speed the models run at: a first-order filter of the measured ``v_x``.

    ``v ← v + a (v_meas − v)`` with ``a = 1 − e^{−h/τ}`` once per tick, starting at the first
    measurement; ``τ = 0`` passes the measurement through. A constant exact speed passes
    unchanged bit for bit (``v + a·0 = v``), so the paper's runs do not depend on ``τ``. A GNSS
    speed with 0.03 m/s of noise at 7 km/h is 1.5 % of ``v_x``, and the models' slip angles go
    with ``1/v_x``: unfiltered, that noise alone moves the ideal tractor's lateral velocity by
    more than the uncorrected tractor's tracking error (doc/model.md §11).

    Values are floats or ``(N,)`` arrays.
    """

    def __init__(self, tau_s: float, h_s: float) -> None:
        self.a = 1.0 - math.exp(-h_s / tau_s) if tau_s > 0.0 else 1.0
        self.value: Any = None

    def __call__(self, v_x_mps: Any) -> Any:
        """The filtered speed after the measurement ``v_x_mps`` of this tick."""
        if self.value is None or self.a == 1.0:
            self.value = v_x_mps
        else:
            self.value = self.value + self.a * (v_x_mps - self.value)
        return self.value

    def reset(self) -> None:
        self.value = None


def mean_driver_angle(last_rad: Any, now_rad: Any, ramps: bool) -> Any:
    """The driver's road-wheel angle over the period from sample ``last_rad`` to sample
    ``now_rad``, averaged as the tractor received it (rad): ramping between the samples
    (``plant.steer_hold: first_order``, ``ramps`` true) their mean, held
    (``zero_order``) the earlier sample, ``last_rad``. The reference advances the same way
    (:meth:`ReferenceModel.step`); the observer and the predictive law's internal models
    take this value so that their model of the driver's input is the reference's
    (doc/model.md §11)."""
    return 0.5 * (last_rad + now_rad) if ramps else last_rad
