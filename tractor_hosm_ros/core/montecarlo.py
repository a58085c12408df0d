"""Monte Carlo robustness study: ``N`` true plants ticked together, vectorised across samples.

Each sample is a true tractor–implement whose seven parameters of MODEL §8 (``m_t``, ``m_i``,
``J_z,t``, ``J_z,i`` and the peak forces ``D`` of the front, rear and implement tires) are the
nominal values times the sample's factors; controller, estimator and reference model always
use the nominal values. One tick advances every sample at once with arrays of shape ``(N,)``;
there is no Python loop over samples.

The batch closed loop mirrors the single-run one exactly: :class:`BatchPlantModel` is
:class:`~.plant.PlantModel` (same right-hand side, same RK4 substeps, same first-order hold of
the front angle), :class:`BatchSuperTwisting` is :class:`~.estimator.SuperTwisting`,
:class:`BatchController` is :class:`~.control.Controller` (same four laws, limits and
anti-windup; the sampled law's Newton steps are batched 2×2 solves) and
:class:`BatchClosedLoop` chains them in the order of :class:`~.tick.ClosedLoop`. The driver
and the reference model are the same for every sample, so they are the scalar stages of
``tick.py`` themselves. Every floating-point operation is done in the order of the scalar
code, so a sample agrees with :func:`~.simulate.simulate` of the same factors to round-off
(``numpy``'s ``arctan``/``tan``/``arcsin`` may differ from ``math``'s in the last bit).

Divergence is judged per sample and per tick as in :func:`~.simulate.check_state`: a sample
whose row is non-finite or beyond the model's validity bounds is retired (its states are
zeroed so the others run on), counted, and its message recorded; its metrics are ``nan``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import numpy as np
import numpy.typing as npt

from . import simulate as _simulate
from .errors import ConfigError, DivergenceError
from .maneuvers import SteerGenerator, SteerSample
from .params import (Config, ControllerParams, EstimatorParams, PlantFactors, VehicleParams,
                     with_overrides)
from .plant import mass_matrix
from .reference import ReferenceModel, RefState
from .tick import ReferenceStage

Vec = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

#: Perturbed parameters, in the order of the columns of a factor array (MODEL §8).
FACTOR_NAMES: tuple[str, ...] = ('m_t', 'm_i', 'j_t', 'j_i', 'd_f_t', 'd_r_t', 'd_r_i')

DEG = math.pi / 180.0


# --- sample draw ------------------------------------------------------------------------


def draw_factors(n_samples: int, spread: float, seed: int | None = None) -> Vec:
    """Draw true-plant factors, each uniform in ``[1 − spread, 1 + spread]``, independent.

    With ``spread = 0.10`` this is the Monte Carlo set of MODEL §8 (each factor in
    ``[0.90, 1.10]``).

    Parameters
    ----------
    n_samples
        Number of plants ``N >= 1``.
    spread
        Half-width of the uniform distribution around 1, ``0 <= spread < 1``.
    seed
        Seed of ``numpy.random.default_rng``; equal seeds give equal draws.

    Returns
    -------
    numpy.ndarray
        Shape ``(N, 7)``, columns in :data:`FACTOR_NAMES` order.

    Raises
    ------
    ConfigError
        If ``n_samples`` is not a positive integer or ``spread`` is outside ``[0, 1)``.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
            or n_samples < 1:
        raise ConfigError(f'number of samples must be an integer >= 1, got {n_samples!r}')
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) \
            or not (math.isfinite(spread) and 0.0 <= spread < 1.0):
        raise ConfigError(f'spread must be a number in [0, 1) (a fraction: 0.10 = +-10 %), '
                          f'got {spread!r}')
    rng = np.random.default_rng(seed)
    return rng.uniform(1.0 - spread, 1.0 + spread, size=(int(n_samples), len(FACTOR_NAMES)))


def check_factors(factors: Any) -> Vec:
    """Return ``factors`` as a float array of shape ``(N, 7)`` in the range of
    :class:`~.params.PlantFactors`.

    Raises
    ------
    ConfigError
        On a wrong shape or a non-finite or out-of-range factor (sample and name given).
    """
    arr = np.asarray(factors, dtype=float)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != len(FACTOR_NAMES):
        raise ConfigError(f'factors must have shape (N >= 1, {len(FACTOR_NAMES)}) with columns '
                          f'{", ".join(FACTOR_NAMES)}; got shape {arr.shape}')
    bad = ~(np.isfinite(arr) & (arr > 0.0) & (arr <= 10.0))
    if bad.any():
        j, c = (int(v) for v in np.argwhere(bad)[0])
        raise ConfigError(f'factor {FACTOR_NAMES[c]} of sample {j} = {float(arr[j, c])!r} '
                          'is outside the allowed range (0, 10]')
    return arr


def sample_config(cfg: Config, factors_row: Any) -> Config:
    """The single-run configuration of one sample: ``cfg`` with the true plant set to the
    nominal values times ``factors_row`` (``plant.model: factors``)."""
    row = check_factors(np.reshape(np.asarray(factors_row, dtype=float), (1, -1)))[0]
    overrides: dict[str, Any] = {'plant.model': 'factors'}
    overrides.update({f'plant.factors.{name}': float(v) for name, v in zip(FACTOR_NAMES, row)})
    return with_overrides(cfg, overrides)


# --- plant ------------------------------------------------------------------------------


class BatchPlantModel:
    """:class:`~.plant.PlantModel` for a batch of plants sharing geometry and speed.

    A batch state is an array of shape ``(7, M)`` (the components of :data:`~.plant.State`
    by row) or ``(4, M)`` (``v_y, ω_t, ω_i, θ`` only, for the controller's predictions).

    Parameters
    ----------
    vehicle
        Nominal parameters.
    v_x_mps
        Constant longitudinal speed, > 0.
    factors
        ``(N, 7)`` factors of :data:`FACTOR_NAMES` (the true plants: ``M = N``), or ``None``
        for the nominal model alone (one set of parameters, broadcast over any ``M``).
    """

    def __init__(self, vehicle: VehicleParams, v_x_mps: float,
                 factors: Vec | None = None) -> None:
        if not v_x_mps > 0.0:
            raise ValueError(f'v_x_mps must be > 0, got {v_x_mps!r}')
        self.v_x_mps = v_x_mps
        f = np.ones((1, len(FACTOR_NAMES))) if factors is None else check_factors(factors)
        self.size = f.shape[0]
        v = vehicle
        # The products of VehicleParams.scaled, sample by sample.
        m_t, m_i = v.m_t_kg * f[:, 0], v.m_i_kg * f[:, 1]
        j_t, j_i = v.j_t_kgm2 * f[:, 2], v.j_i_kgm2 * f[:, 3]
        ft, rt, it = v.front_tire, v.rear_tire, v.implement_tire
        # Tires by row: front, rear, implement (B and C shared, D per sample).
        self._tire_b = np.array([[ft.b], [rt.b], [it.b]])
        self._tire_c = np.array([[ft.c], [rt.c], [it.c]])
        self._tire_d = np.stack((ft.d_n * f[:, 4], rt.d_n * f[:, 5], it.d_n * f[:, 6]))
        if factors is None:
            mass = mass_matrix(v)[np.newaxis]
        else:
            # mass_matrix() of each sample, entry by entry in its order of operations.
            lp, lfi = v.l_p_m, v.l_f_i_m
            mass = np.empty((self.size, 3, 3))
            mass[:, 0, 0] = m_t + m_i
            mass[:, 0, 1] = mass[:, 1, 0] = -lp * m_i
            mass[:, 0, 2] = mass[:, 2, 0] = -lfi * m_i
            mass[:, 1, 1] = j_t + lp ** 2 * m_i
            mass[:, 1, 2] = mass[:, 2, 1] = lp * lfi * m_i
            mass[:, 2, 2] = j_i + lfi ** 2 * m_i
        n = np.linalg.inv(mass)  # stacked: the same LAPACK solve per sample as the scalar model
        self._n = np.ascontiguousarray(n.transpose(1, 2, 0))  # (3, 3, N): N_ij of each sample
        lf = v.l_f_t_m
        self._geometry = (lf, v.l_r_t_m, v.l_p_m, v.l_f_i_m, v.l_f_i_m + v.l_r_i_m)
        self._m_vx = -(m_t + m_i) * v_x_mps
        self._mi_vx = m_i * v_x_mps
        g = np.empty((self.size, 2, 2))
        g[:, 0, 0] = n[:, 0, 0] + lf * n[:, 0, 1]
        g[:, 0, 1] = n[:, 0, 1]
        g[:, 1, 0] = n[:, 1, 0] + lf * n[:, 1, 1]
        g[:, 1, 1] = n[:, 1, 1]
        g_inv = np.linalg.inv(g)
        self._g = tuple(g[:, i, j].copy() for i in range(2) for j in range(2))
        self._g_inv = tuple(g_inv[:, i, j].copy() for i in range(2) for j in range(2))

    @property
    def front_tire_d_n(self) -> Vec:
        """Peak force ``D`` of the front tire of each sample (N)."""
        d: Vec = self._tire_d[0]
        return d

    def accelerations(self, v_y: Vec, w_t: Vec, w_i: Vec, theta: Vec, delta_f_rad: Vec | float,
                      afs_force_n: Vec | float, yaw_moment_nm: Vec | float,
                      out: Vec | None = None) -> Vec:
        """``(v̇_y, ω̇_t, ω̇_i)`` by row, as :meth:`~.plant.PlantModel.accelerations`.

        The three tires are evaluated as one ``(3, M)`` array and ``N (f̄ + B u)`` as one
        product, with the same operations per element as the scalar model.
        """
        vx = self.v_x_mps
        lf, lr, lp, lfi, l_i = self._geometry
        alpha = np.empty((3,) + np.shape(v_y))
        alpha[0] = delta_f_rad - (v_y + lf * w_t) / vx
        alpha[1] = -(v_y - lr * w_t) / vx
        alpha[2] = -theta - (v_y - lp * w_t - l_i * w_i) / vx
        f_f, f_r, f_i = self._tire_d * np.sin(self._tire_c * np.arctan(self._tire_b * alpha))
        mi_vx_w = self._mi_vx * w_t
        r = np.empty_like(alpha)
        r[0] = self._m_vx * w_t + f_f + f_r + f_i + afs_force_n
        r[1] = lp * mi_vx_w + lf * f_f - lr * f_r - lp * f_i + lf * afs_force_n + yaw_moment_nm
        r[2] = lfi * mi_vx_w - l_i * f_i
        prod = self._n * r[np.newaxis]  # prod[i, j] = N_ij r_j
        acc: Vec = np.add(prod[:, 0], prod[:, 1], out=out)
        acc += prod[:, 2]
        return acc

    def derivative(self, x: Vec, delta_f_rad: Vec | float, afs_force_n: Vec | float,
                   yaw_moment_nm: Vec | float) -> Vec:
        """State derivative of a ``(7, M)`` or ``(4, M)`` batch state (pose if 7 rows)."""
        k = np.empty_like(x)
        self.accelerations(x[0], x[1], x[2], x[3], delta_f_rad, afs_force_n, yaw_moment_nm,
                           out=k[:3])
        np.subtract(x[1], x[2], out=k[3])
        if x.shape[0] == 7:
            c, s = np.cos(x[4]), np.sin(x[4])
            vx = self.v_x_mps
            k[4] = x[1]
            k[5] = vx * c - x[0] * s
            k[6] = vx * s + x[0] * c
        return k

    def step(self, x: Vec, h_s: float, delta_f_rad: Vec | float, afs_force_n: Vec | float,
             yaw_moment_nm: Vec | float, max_step_s: float,
             delta_f_end_rad: Vec | float) -> Vec:
        """Advance a batch state by ``h_s``, as :meth:`~.plant.PlantModel.step` (7 rows) or
        :meth:`~.plant.PlantModel.step_dynamics` (4 rows)."""
        n_sub = max(1, math.ceil(h_s / max_step_s - 1e-9))
        dt = h_s / n_sub
        half, dt6 = 0.5 * dt, dt / 6.0
        d0 = delta_f_rad
        slope = (delta_f_end_rad - d0) / h_s
        f = self.derivative
        fz, mz = afs_force_n, yaw_moment_nm
        for i in range(n_sub):
            da = d0 + slope * (i * dt)
            db = da + slope * (0.5 * dt)
            dc = da + slope * dt
            k1 = f(x, da, fz, mz)
            k2 = f(x + half * k1, db, fz, mz)
            k3 = f(x + half * k2, db, fz, mz)
            k4 = f(x + dt * k3, dc, fz, mz)
            x = x + dt6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def drift(self, v_y: Vec, w_t: Vec, w_i: Vec, theta: Vec,
              delta_d_rad: float) -> tuple[Vec, Vec]:
        """``φ(x)``: ``(v̇_y, ω̇_t)`` with the driver's steer alone."""
        a = self.accelerations(v_y, w_t, w_i, theta, delta_d_rad, 0.0, 0.0)
        return a[0], a[1]

    def input_effect(self, afs_force_n: Vec, yaw_moment_nm: Vec) -> tuple[Vec, Vec]:
        """``G u``."""
        g00, g01, g10, g11 = self._g
        return (g00 * afs_force_n + g01 * yaw_moment_nm, g10 * afs_force_n + g11 * yaw_moment_nm)

    def input_for(self, a_y: Vec, a_z: Vec) -> tuple[Vec, Vec]:
        """``G⁻¹ a``."""
        gi00, gi01, gi10, gi11 = self._g_inv
        return gi00 * a_y + gi01 * a_z, gi10 * a_y + gi11 * a_z


# --- estimator --------------------------------------------------------------------------


class BatchSuperTwisting:
    """:class:`~.estimator.SuperTwisting` for ``n`` samples (same gains for all).

    Parameters
    ----------
    lambda1, lambda2
        Gains ``λ₁ > 0``, ``λ₂ > 0``.
    implicit
        Implicit (Acary–Brogliato) or explicit Euler update.
    n
        Number of samples.
    """

    def __init__(self, lambda1: float, lambda2: float, implicit: bool, n: int) -> None:
        if not (lambda1 > 0.0 and lambda2 > 0.0):
            raise ValueError(f'gains must be > 0, got λ1={lambda1!r}, λ2={lambda2!r}')
        self.lambda1 = lambda1
        self.lambda2 = lambda2
        self.implicit = implicit
        self.chi1: Vec = np.zeros(n)
        self.chi2: Vec = np.zeros(n)

    def reset(self, e: Vec) -> None:
        """Re-initialise at measurement ``e`` (``χ₁ = e``, ``χ₂ = 0``)."""
        self.chi1 = e.copy()
        self.chi2 = np.zeros_like(e)

    def update(self, y: Vec, nu: Vec | float, h_s: float) -> None:
        """Advance one period ``h_s``, as :meth:`~.estimator.SuperTwisting.update`.

        Raises
        ------
        ValueError
            If ``h_s <= 0`` or is not finite.
        """
        if not (h_s > 0.0 and math.isfinite(h_s)):
            raise ValueError(f'estimator period must be > 0, got {h_s!r}')
        l1, l2 = self.lambda1, self.lambda2
        if self.implicit:
            b = y - self.chi1 - h_s * self.chi2 - h_s * nu
            h2l2 = h_s * h_s * l2
            # fmin/fmax: Python's min/max semantics (a nan argument is passed over).
            self.chi2 = self.chi2 + h_s * l2 * np.fmin(1.0, np.fmax(-1.0, b / h2l2))
            r = np.maximum(np.abs(b) - h2l2, 0.0)
            q = 2.0 * r / (h_s * l1 + np.sqrt(h_s * h_s * l1 * l1 + 4.0 * r))
            self.chi1 = y - np.copysign(q * q, b)
        else:
            s = self.chi1 - y
            sign = (s > 0.0).astype(np.float64) - (s < 0.0)
            self.chi1 = self.chi1 + h_s * (-l1 * np.sqrt(np.abs(s)) * sign + self.chi2 + nu)
            self.chi2 = self.chi2 - h_s * l2 * sign


class BatchEstimate(NamedTuple):
    """Both channels for every sample (``χ₁ ≈ e``, ``χ₂ ≈ δ``); shapes ``(N,)``."""

    chi1_y: Vec
    chi2_y: Vec
    chi1_z: Vec
    chi2_z: Vec


class BatchEstimatorStage:
    """:class:`~.tick.EstimatorStage` with :class:`~.estimator.HosmEstimator` inside."""

    def __init__(self, p: EstimatorParams, n: int) -> None:
        implicit = p.discretisation == 'implicit'
        self.y = BatchSuperTwisting(p.lambda1_y, p.lambda2_y, implicit, n)
        self.z = BatchSuperTwisting(p.lambda1_z, p.lambda2_z, implicit, n)
        self.initialised = False
        self.nu: tuple[Vec | float, Vec | float] = (0.0, 0.0)

    def update(self, e_y: Vec, e_z: Vec, h_s: float) -> BatchEstimate:
        if not self.initialised:
            self.y.reset(e_y)
            self.z.reset(e_z)
            self.initialised = True
        else:
            self.y.update(e_y, self.nu[0], h_s)
            self.z.update(e_z, self.nu[1], h_s)
        return BatchEstimate(self.y.chi1, self.y.chi2, self.z.chi1, self.z.chi2)

    def set_input(self, nu_y: Vec, nu_z: Vec) -> None:
        self.nu = (nu_y, nu_z)

    def retire(self, mask: Mask) -> None:
        """Zero the channels of the samples in ``mask``."""
        for ch in (self.y, self.z):
            ch.chi1[mask] = 0.0
            ch.chi2[mask] = 0.0
        for nu in self.nu:
            if isinstance(nu, np.ndarray):
                nu[mask] = 0.0


# --- controller -------------------------------------------------------------------------


class BatchMeasurement(NamedTuple):
    """Measured plant states of every sample (REP 103, SI), shapes ``(N,)``."""

    v_y_mps: Vec
    yaw_rate_rps: Vec
    implement_yaw_rate_rps: Vec
    hitch_angle_rad: Vec


class BatchCommand(NamedTuple):
    """:class:`~.control.Command` of every sample, plus the drift ``φ(x)`` it used."""

    delta_c_rad: Vec
    afs_force_n: Vec
    yaw_moment_nm: Vec
    e_y_mps: Vec
    e_z_rps: Vec
    nu_y: Vec
    nu_z: Vec
    saturated: Mask
    phi_y: Vec
    phi_z: Vec


class BatchController:
    """:class:`~.control.Controller` for ``n`` samples (same mode, gains and limits).

    Parameters are those of :class:`~.control.Controller`, with ``nominal`` the batch form of
    the nominal model and ``n`` the number of samples.
    """

    def __init__(self, p: ControllerParams, nominal: BatchPlantModel,
                 reference: ReferenceModel, form: str, max_step_s: float,
                 extrapolate_steer: bool, n: int) -> None:
        self.p = p
        self.nominal = nominal
        self.reference = reference
        self.form = form
        self.max_step_s = max_step_s
        self.extrapolate_steer = extrapolate_steer
        self.n = n
        lim = p.limits
        self._afs_max = lim.afs_angle_max_deg * DEG
        self._afs_step = lim.afs_rate_max_deg_s * DEG * p.period_s
        self._mz_max = lim.yaw_moment_max_nm
        self._mz_step = lim.yaw_moment_rate_max_nm_s * p.period_s
        self._tire = _front_tire_constants(nominal)
        self.i_y: Vec = np.zeros(n)
        self.i_z: Vec = np.zeros(n)
        self.delta_c_rad: Vec = np.zeros(n)
        self.yaw_moment_nm: Vec = np.zeros(n)
        self.afs_cmd: Vec = np.zeros(n)
        self._last: tuple[BatchMeasurement, float, Vec, Vec] | None = None
        self.mismatch: tuple[Vec | float, Vec | float] = (0.0, 0.0)

    def compute(self, m: BatchMeasurement, delta_d_rad: float, r: RefState, r_dot: RefState,
                chi2: tuple[Vec, Vec] | None) -> BatchCommand:
        """One control tick for every sample, as :meth:`~.control.Controller.compute`."""
        p = self.p
        h = p.period_s
        e_y = m.v_y_mps - r[0]
        e_z = m.yaw_rate_rps - r[1]
        phi_y, phi_z = self.nominal.drift(m.v_y_mps, m.yaw_rate_rps, m.implement_yaw_rate_rps,
                                          m.hitch_angle_rad, delta_d_rad)
        mode = p.mode
        if mode == 'none':
            force_des: Vec = np.zeros(self.n)
            mz_des: Vec = np.zeros(self.n)
        elif mode == 'sampled':
            last = delta_d_rad if self._last is None or not self.extrapolate_steer \
                else self._last[1]
            delta_d_next = 2.0 * delta_d_rad - last
            force_des, mz_des = self._sampled_request(m, delta_d_rad, delta_d_next, r, e_y, e_z)
        else:
            a_y = -p.k_p_y * e_y - p.k_i_y * self.i_y + r_dot[0]
            a_z = -p.k_p_z * e_z - p.k_i_z * self.i_z + r_dot[1]
            if mode == 'hosm' and chi2 is not None:  # (pi: the scalar law's "- 0.0" is exact)
                a_y = a_y - chi2[0]
                a_z = a_z - chi2[1]
            force_des, mz_des = self.nominal.input_for(a_y - phi_y, a_z - phi_z)

        delta_c, force, mz, saturated = self._limit(m, delta_d_rad, force_des, mz_des,
                                                    angle_request=(mode == 'sampled'
                                                                   and self.form == 'angle'))
        self.afs_cmd = delta_c if self.form == 'angle' else force
        if mode != 'none':
            self.i_y = np.where(saturated, self.i_y, self.i_y + h * e_y)
            self.i_z = np.where(saturated, self.i_z, self.i_z + h * e_z)
        if mode == 'sampled':
            self._last = (m, delta_d_rad, self.afs_cmd, mz)
        gu_y, gu_z = self.nominal.input_effect(force, mz)
        return BatchCommand(delta_c, force, mz, e_y, e_z, phi_y + gu_y - r_dot[0],
                            phi_z + gu_z - r_dot[1], saturated, phi_y, phi_z)

    def _limit(self, m: BatchMeasurement, delta_d_rad: float, afs_request: Vec, mz_des: Vec,
               angle_request: bool) -> tuple[Vec, Vec, Vec, Mask]:
        """:meth:`~.control.Controller._limit` for every sample."""
        lf, vx = self.nominal._geometry[0], self.nominal.v_x_mps
        b, c, d, alpha_max = self._tire
        alpha_d = delta_d_rad - (m.v_y_mps + lf * m.yaw_rate_rps) / vx
        f_d = d * np.sin(c * np.arctan(b * alpha_d))
        if angle_request:
            delta_c = afs_request
            saturated = np.zeros(self.n, dtype=bool)
        else:
            # inverse_force(): the monotone branch, or ±α_max at or beyond the peak force.
            ratio = (f_d + afs_request) / d
            saturated = np.abs(ratio) >= 1.0
            inside = np.tan(np.arcsin(np.where(saturated, 0.0, ratio)) / c) / b
            delta_c = np.where(saturated, np.copysign(alpha_max, ratio), inside) - alpha_d
        lo = np.maximum(-self._afs_max, self.delta_c_rad - self._afs_step)
        hi = np.minimum(self._afs_max, self.delta_c_rad + self._afs_step)
        out = ~((lo <= delta_c) & (delta_c <= hi))
        delta_c = np.where(out, np.fmin(hi, np.fmax(lo, delta_c)), delta_c)
        force = d * np.sin(c * np.arctan(b * (alpha_d + delta_c))) - f_d
        lo = np.maximum(-self._mz_max, self.yaw_moment_nm - self._mz_step)
        hi = np.minimum(self._mz_max, self.yaw_moment_nm + self._mz_step)
        out_mz = ~((lo <= mz_des) & (mz_des <= hi))
        mz = np.where(out_mz, np.fmin(hi, np.fmax(lo, mz_des)), mz_des)
        self.delta_c_rad = delta_c
        self.yaw_moment_nm = mz
        return delta_c, force, mz, saturated | out | out_mz

    def _predict(self, x: Vec, delta_d_rad: float, delta_d_next_rad: float,
                 afs_cmd: Vec, mz: Vec) -> tuple[Vec, Vec]:
        """:meth:`~.control.Controller._predict` for a ``(4, M)`` batch state."""
        ramp = delta_d_next_rad - delta_d_rad
        if self.form == 'angle':
            x1 = self.nominal.step(x, self.p.period_s, delta_d_rad + afs_cmd, 0.0, mz,
                                   self.max_step_s, delta_d_rad + afs_cmd + ramp)
        else:
            x1 = self.nominal.step(x, self.p.period_s, delta_d_rad, afs_cmd, mz,
                                   self.max_step_s, delta_d_next_rad)
        return x1[0], x1[1]

    def _sampled_request(self, m: BatchMeasurement, delta_d_rad: float,
                         delta_d_next_rad: float, r: RefState, e_y: Vec,
                         e_z: Vec) -> tuple[Vec, Vec]:
        """:meth:`~.control.Controller._sampled_request`: Newton steps with a
        finite-difference Jacobian, the 2×2 solves batched over the samples."""
        p = self.p
        h = p.period_s
        if self._last is not None:
            m_last, dd_last, afs_last, mz_last = self._last
            dd_end = delta_d_rad if self.extrapolate_steer else dd_last
            pred = self._predict(np.stack(m_last), dd_last, dd_end, afs_last, mz_last)
            self.mismatch = (m.v_y_mps - pred[0], m.yaw_rate_rps - pred[1])
        d_y, d_z = self.mismatch
        r_next = self.reference.step(r, h, delta_d_rad, self.max_step_s, delta_d_next_rad)
        want_y = r_next[0] + e_y + h * (-p.k_p_y * e_y - p.k_i_y * self.i_y) - d_y
        want_z = r_next[1] + e_z + h * (-p.k_p_z * e_z - p.k_i_z * self.i_z) - d_z
        u0 = self.afs_cmd
        u1 = self.yaw_moment_nm
        eps0 = 1e-5 if self.form == 'angle' else 10.0
        eps1 = 10.0
        n = self.n
        # The three predictions of a Newton step (u, u + ε₀ e₀, u + ε₁ e₁) as one batch of 3N.
        x3 = np.tile(np.stack(m), (1, 3))
        active = np.ones(n, dtype=bool)
        for _ in range(int(p.newton_steps)):
            f = self._predict(x3, delta_d_rad, delta_d_next_rad,
                              np.concatenate((u0, u0 + eps0, u0)),
                              np.concatenate((u1, u1, u1 + eps1)))
            f00, fa0, fb0 = f[0][:n], f[0][n:2 * n], f[0][2 * n:]
            f01, fa1, fb1 = f[1][:n], f[1][n:2 * n], f[1][2 * n:]
            j00, j10 = (fa0 - f00) / eps0, (fa1 - f01) / eps0
            j01, j11 = (fb0 - f00) / eps1, (fb1 - f01) / eps1
            det = j00 * j11 - j01 * j10
            # The scalar law stops iterating where the Jacobian is singular or non-finite.
            active &= (det != 0.0) & np.isfinite(det)
            r0, r1 = want_y - f00, want_z - f01
            u0 = np.where(active, u0 + (j11 * r0 - j01 * r1) / det, u0)
            u1 = np.where(active, u1 + (-j10 * r0 + j00 * r1) / det, u1)
        return u0, u1

    def retire(self, mask: Mask) -> None:
        """Zero the integrators, held commands and memory of the samples in ``mask``."""
        for a in (self.i_y, self.i_z, self.delta_c_rad, self.yaw_moment_nm, self.afs_cmd):
            a[mask] = 0.0
        if self._last is not None:
            for a in self._last[0]:
                a[mask] = 0.0
            self._last[2][mask] = 0.0
            self._last[3][mask] = 0.0
        for d in self.mismatch:
            if isinstance(d, np.ndarray):
                d[mask] = 0.0


def _front_tire_constants(nominal: BatchPlantModel) -> tuple[float, float, float, float]:
    """``(B, C, D, α_max)`` of the nominal front tire (its parameters are one value each)."""
    b, c = float(nominal._tire_b[0, 0]), float(nominal._tire_c[0, 0])
    d = float(nominal.front_tire_d_n[0])
    return b, c, d, math.tan(math.pi / (2.0 * c)) / b


# --- the closed loop --------------------------------------------------------------------


class BatchGroundTruth(NamedTuple):
    """Lumped uncertainty ``δ`` of every sample (m/s², rad/s²)."""

    delta_y: Vec
    delta_z: Vec


class BatchPlantStage:
    """:class:`~.tick.PlantStage` for ``N`` true plants."""

    def __init__(self, cfg: Config, factors: Vec) -> None:
        v_x = cfg.scenario.v_x_mps
        self.true = BatchPlantModel(cfg.vehicle, v_x, factors)
        self.nominal = BatchPlantModel(cfg.vehicle, v_x)
        self.form = cfg.plant.form
        self.max_step_s = cfg.plant.max_step_s
        self.x: Vec = np.zeros((7, self.true.size))

    def measurement(self) -> BatchMeasurement:
        x = self.x
        return BatchMeasurement(x[0], x[1], x[2], x[3])

    def _inputs(self, delta_d_rad: float, delta_c_rad: Vec,
                afs_force_n: Vec) -> tuple[Vec | float, Vec | float]:
        if self.form == 'angle':
            return delta_d_rad + delta_c_rad, 0.0
        return delta_d_rad, afs_force_n

    def ground_truth(self, delta_d_rad: float, cmd: BatchCommand) -> BatchGroundTruth:
        """:meth:`~.tick.PlantStage.ground_truth`; ``φ(x_k)`` is the command's (same value)."""
        x = self.x
        delta_f, force = self._inputs(delta_d_rad, cmd.delta_c_rad, cmd.afs_force_n)
        a = self.true.accelerations(x[0], x[1], x[2], x[3], delta_f, force, cmd.yaw_moment_nm)
        gu = self.nominal.input_effect(cmd.afs_force_n, cmd.yaw_moment_nm)
        return BatchGroundTruth(a[0] - cmd.phi_y - gu[0], a[1] - cmd.phi_z - gu[1])

    def advance(self, h_s: float, delta_d_rad: float, delta_d_next_rad: float,
                cmd: BatchCommand) -> None:
        delta_f, force = self._inputs(delta_d_rad, cmd.delta_c_rad, cmd.afs_force_n)
        delta_f_end = delta_f + (delta_d_next_rad - delta_d_rad)
        self.x = self.true.step(self.x, h_s, delta_f, force, cmd.yaw_moment_nm,
                                self.max_step_s, delta_f_end)

    def retire(self, mask: Mask) -> None:
        self.x[:, mask] = 0.0


class BatchTickRecord(NamedTuple):
    """Everything one tick produced for every sample (SI units)."""

    t_s: float
    steer: SteerSample
    x: Vec
    r: RefState
    r_dot: RefState
    estimate: BatchEstimate | None
    command: BatchCommand
    truth: BatchGroundTruth


class BatchClosedLoop:
    """:class:`~.tick.ClosedLoop` for the true plants of ``factors`` (shape ``(N, 7)``)."""

    def __init__(self, cfg: Config, factors: Vec) -> None:
        self.cfg = cfg
        self.h_s = cfg.controller.period_s
        self.steer = SteerGenerator(cfg.maneuver)
        self.reference = ReferenceStage(cfg)
        self.plant = BatchPlantStage(cfg, factors)
        self.n = self.plant.true.size
        self.estimator = BatchEstimatorStage(cfg.estimator, self.n)
        self.first_order_steer = cfg.plant.steer_hold == 'first_order'
        self.controller = BatchController(cfg.controller, self.plant.nominal,
                                          self.reference.model, cfg.plant.form,
                                          cfg.plant.max_step_s, self.first_order_steer, self.n)
        self.k = 0
        self._steer_next = self.steer.sample(0.0)

    def tick(self) -> BatchTickRecord:
        h = self.h_s
        t = self.k * h
        steer = self._steer_next
        self._steer_next = self.steer.sample((self.k + 1) * h)
        delta_d = steer.road_wheel_rad
        delta_d_next = self._steer_next.road_wheel_rad if self.first_order_steer else delta_d
        r, r_dot = self.reference.output(delta_d)
        m = self.plant.measurement()
        est: BatchEstimate | None = None
        if self.cfg.controller.mode == 'hosm':
            est = self.estimator.update(m.v_y_mps - r[0], m.yaw_rate_rps - r[1], h)
        cmd = self.controller.compute(m, delta_d, r, r_dot,
                                      None if est is None else (est.chi2_y, est.chi2_z))
        self.estimator.set_input(cmd.nu_y, cmd.nu_z)
        truth = self.plant.ground_truth(delta_d, cmd)
        record = BatchTickRecord(t, steer, self.plant.x, r, r_dot, est, cmd, truth)
        self.plant.advance(h, delta_d, delta_d_next, cmd)
        self.reference.advance(h, delta_d, delta_d_next)
        self.k += 1
        return record

    def retire(self, mask: Mask) -> None:
        """Zero every per-sample state of the samples in ``mask`` (diverged: no longer
        meaningful), so that they stay finite while the others run on."""
        self.plant.retire(mask)
        self.estimator.retire(mask)
        self.controller.retire(mask)


# --- the run ----------------------------------------------------------------------------


def row_values(rec: BatchTickRecord) -> list[Vec | float]:
    """The :data:`~.simulate.COLUMNS` of one tick, arrays of shape ``(N,)`` or shared floats."""
    x, c = rec.x, rec.command
    e = rec.estimate
    zero = 0.0
    chi = (zero, zero, zero, zero) if e is None else (e.chi1_y, e.chi2_y, e.chi1_z, e.chi2_z)
    return [rec.t_s, rec.steer.steer_wheel_rad, rec.steer.road_wheel_rad, c.delta_c_rad,
            x[0], x[1], x[2], x[3], rec.r[0], rec.r[1], c.afs_force_n, c.yaw_moment_nm,
            *chi, rec.truth.delta_y, rec.truth.delta_z, x[5], x[6], x[4]]


def diverging(rec: BatchTickRecord, values: list[Vec | float]) -> Mask:
    """Samples whose tick fails :func:`~.simulate.check_state` (non-finite or absurd)."""
    x = rec.x
    total = sum(values, np.zeros_like(x[0]))
    bad = ~np.isfinite(total)
    if bad.any():  # look at the values one by one only when the sum is not finite
        bad = np.zeros_like(bad)
        for v in values:
            bad |= ~np.isfinite(v)
    bad |= np.abs(x[0]) > _simulate.MAX_ABS_V_Y_MPS
    bad |= (np.abs(x[1]) > _simulate.MAX_ABS_YAW_RATE_RPS) \
        | (np.abs(x[2]) > _simulate.MAX_ABS_YAW_RATE_RPS)
    bad |= np.abs(x[3]) > _simulate.MAX_ABS_HITCH_RAD
    return bad


#: Per-sample metrics of a batch run, with their units (the names of
#: :func:`~.simulate.metrics_of_columns`, plus the share of ticks with an active limit).
METRIC_UNITS: dict[str, str] = {
    'rms_e_y_mps': 'm/s', 'max_abs_e_y_mps': 'm/s', 'rms_e_z_rps': 'rad/s',
    'max_abs_e_z_rps': 'rad/s', 'peak_afs_angle_rad': 'rad', 'peak_afs_force_n': 'N',
    'peak_yaw_moment_nm': 'N m', 'rms_chi2_minus_delta_y_after_1s': 'm/s^2',
    'rms_chi2_minus_delta_z_after_1s': 'rad/s^2', 'saturated_tick_share': ''}


class _Accumulator:
    """Running sums and peaks of the metrics of :func:`~.simulate.metrics_of_columns`."""

    def __init__(self, n: int, t_settle_s: float = 1.0) -> None:
        self.t_settle_s = t_settle_s
        z = np.zeros(n)
        self.sum_e_y2, self.sum_e_z2 = z.copy(), z.copy()
        self.max_e_y, self.max_e_z = z.copy(), z.copy()
        self.peak_dc, self.peak_force, self.peak_mz = z.copy(), z.copy(), z.copy()
        self.sum_chi_y2, self.sum_chi_z2 = z.copy(), z.copy()
        self.saturated = np.zeros(n, dtype=np.int64)
        self.rows = 0
        self.late_rows = 0

    def add(self, rec: BatchTickRecord, alive: Mask) -> None:
        x, c = rec.x, rec.command
        e_y = x[0] - rec.r[0]
        e_z = x[1] - rec.r[1]
        self.sum_e_y2 += e_y * e_y
        self.sum_e_z2 += e_z * e_z
        np.fmax(self.max_e_y, np.abs(e_y), out=self.max_e_y)
        np.fmax(self.max_e_z, np.abs(e_z), out=self.max_e_z)
        np.fmax(self.peak_dc, np.abs(c.delta_c_rad), out=self.peak_dc)
        np.fmax(self.peak_force, np.abs(c.afs_force_n), out=self.peak_force)
        np.fmax(self.peak_mz, np.abs(c.yaw_moment_nm), out=self.peak_mz)
        self.saturated += c.saturated & alive
        self.rows += 1
        if rec.t_s >= self.t_settle_s and rec.estimate is not None:
            dy = rec.estimate.chi2_y - rec.truth.delta_y
            dz = rec.estimate.chi2_z - rec.truth.delta_z
            self.sum_chi_y2 += dy * dy
            self.sum_chi_z2 += dz * dz
        if rec.t_s >= self.t_settle_s:
            self.late_rows += 1

    def metrics(self, estimator: bool) -> dict[str, Vec]:
        if not self.rows:  # no tick at all: nothing measured (as simulate() reports it)
            return {name: np.full_like(self.sum_e_y2, np.nan) for name in METRIC_UNITS}
        rows = self.rows
        nan = np.full_like(self.sum_e_y2, np.nan)
        late = (lambda s: np.sqrt(s / self.late_rows)) if self.late_rows and estimator \
            else (lambda s: nan.copy())
        return {
            'rms_e_y_mps': np.sqrt(self.sum_e_y2 / rows),
            'max_abs_e_y_mps': self.max_e_y.copy(),
            'rms_e_z_rps': np.sqrt(self.sum_e_z2 / rows),
            'max_abs_e_z_rps': self.max_e_z.copy(),
            'peak_afs_angle_rad': self.peak_dc.copy(),
            'peak_afs_force_n': self.peak_force.copy(),
            'peak_yaw_moment_nm': self.peak_mz.copy(),
            'rms_chi2_minus_delta_y_after_1s': late(self.sum_chi_y2),
            'rms_chi2_minus_delta_z_after_1s': late(self.sum_chi_z2),
            'saturated_tick_share': self.saturated / rows,
        }


@dataclass
class BatchResult:
    """Outcome of every sample of a batch run.

    Attributes
    ----------
    config
        The scenario and controller (the true plant is given by ``factors`` instead).
    factors
        ``(N, 7)`` true-plant factors, columns :data:`FACTOR_NAMES`.
    diverged
        ``(N,)`` ``True`` where the sample failed :func:`~.simulate.check_state`.
    divergence_t_s
        Simulated time of the divergence, ``nan`` for completed samples.
    messages
        ``'completed'`` or the divergence message of :func:`~.simulate.check_state`.
    metrics
        Per-sample metrics of :data:`METRIC_UNITS`, ``nan`` for diverged samples (and for
        the estimator metrics outside ``hosm`` mode).
    saturated_ticks
        ``(N,)`` ticks with an active actuator limit (up to the divergence, if any).
    ticks
        Control ticks of the scenario.
    wall_time_s
        Wall time of the run.
    columns
        With ``record=True``: every :data:`~.simulate.COLUMNS` entry as ``(ticks, N)``,
        ``nan`` from a sample's divergence on; otherwise ``None``.
    """

    config: Config
    factors: Vec
    diverged: Mask
    divergence_t_s: Vec
    messages: list[str]
    metrics: dict[str, Vec]
    saturated_ticks: npt.NDArray[np.int64]
    ticks: int
    wall_time_s: float
    columns: dict[str, Vec] | None = None

    @property
    def n_samples(self) -> int:
        return int(self.factors.shape[0])

    def summary(self) -> dict[str, Any]:
        """Distribution of each metric over the completed samples: median, 95th percentile
        (linear interpolation) and worst (largest), with the number and share diverged."""
        ok = ~self.diverged
        out: dict[str, Any] = {
            'controller': self.config.controller.mode,
            'period_s': self.config.controller.period_s,
            'samples': self.n_samples, 'diverged': int(self.diverged.sum()),
            'diverged_share': float(self.diverged.mean()),
            'ticks_per_run': self.ticks, 'wall_time_s': self.wall_time_s,
            'plant_runs_per_s': (self.n_samples / self.wall_time_s
                                 if self.wall_time_s > 0 else None),
            'metrics': {}}
        for name, values in self.metrics.items():
            v = values[ok]
            v = v[np.isfinite(v)]
            out['metrics'][name] = None if v.size == 0 else {
                'unit': METRIC_UNITS[name], 'median': float(np.median(v)),
                'p95': float(np.percentile(v, 95.0)), 'worst': float(np.max(v))}
        return out


def simulate_batch(cfg: Config, factors: Any, *, record: bool = False,
                   progress: Callable[[float], None] | None = None) -> BatchResult:
    """Run the closed loop of ``cfg`` for every true plant of ``factors`` at once.

    Parameters
    ----------
    cfg
        Scenario, controller, estimator and nominal vehicle; ``cfg.plant.model`` and
        ``cfg.plant.factors`` are ignored (each sample's true plant is the nominal vehicle
        times its row of ``factors``).
    factors
        ``(N, 7)`` factors, columns :data:`FACTOR_NAMES` (see :func:`draw_factors`).
    record
        Keep every column of every tick (memory ``21 × ticks × N`` floats: for tests and
        short runs).
    progress
        Called with the completed fraction about twenty times.

    Returns
    -------
    BatchResult
        Diverged samples are retired at their divergence tick and counted; the run never
        stops early.

    Raises
    ------
    ConfigError
        If ``factors`` has the wrong shape or an out-of-range value.
    """
    f = check_factors(factors)
    loop = BatchClosedLoop(cfg, f)
    n = loop.n
    total = _simulate.n_ticks(cfg)
    acc = _Accumulator(n)
    alive = np.ones(n, dtype=bool)
    died_t = np.full(n, np.nan)
    messages = ['completed'] * n
    columns = ({name: np.full((total, n), np.nan) for name in _simulate.COLUMNS}
               if record else None)
    every = max(1, total // 20)
    start = time.perf_counter()
    with np.errstate(all='ignore'):  # a diverging sample may overflow before it is retired
        for k in range(total):
            rec = loop.tick()
            values = row_values(rec)
            new = diverging(rec, values) & alive
            if new.any():
                for j in np.flatnonzero(new):
                    messages[j] = _divergence_message(rec, values, int(j))
                alive &= ~new
                died_t[new] = rec.t_s
            if columns is not None:
                for name, v in zip(_simulate.COLUMNS, values):
                    columns[name][k] = np.where(alive, v, np.nan)
            acc.add(rec, alive)
            if new.any():
                loop.retire(new)
            if progress is not None and k % every == 0:
                progress(k / total)
    wall = time.perf_counter() - start
    diverged = ~alive
    metrics = acc.metrics(cfg.controller.mode == 'hosm')
    for v in metrics.values():
        v[diverged] = np.nan
    return BatchResult(cfg, f, diverged, died_t, messages, metrics, acc.saturated.copy(),
                       total, wall, columns)


def _divergence_message(rec: BatchTickRecord, values: list[Vec | float], j: int) -> str:
    """The message :func:`~.simulate.check_state` gives for sample ``j`` of this tick."""
    row = tuple(float(v[j]) if isinstance(v, np.ndarray) else float(v) for v in values)
    x = tuple(float(a[j]) for a in rec.x)
    try:
        _simulate.check_state(rec.t_s, x, row)  # type: ignore[arg-type]
    except DivergenceError as err:
        return str(err)
    return str(DivergenceError(rec.t_s, 'beyond the validity bounds'))
