"""Quasi-static bound of tracking on a slope: what any law could reach within the actuators'
limits and the front tire's grip.

At each time of the scenario's run (every ``--step-s``), the true plant — the scenario's, with
its slope and friction, the front tire's peak force optionally scaled by ``--front-factor`` —
is put in quasi-static equilibrium: ``v̇_y = ω̇_t = ω̇_i = 0`` with ``ω_i = ω_t`` (the hitch
angle steady), at the ideal tractor's heading and the driver's angle of that time, under a
constant AFS angle and yaw moment within ``controller.limits`` and with the front tire's slip
angle within the rising branch of its curve up to ``--reserve`` of its peak force. Over those
inputs it finds

- **exact tracking**: the inputs that hold the true tractor at the ideal tractor's state, if
  any; reported as the most of the front tire's peak force and of the yaw moment they need;
- **the bound**: the smallest ``max(RMS e_y / RMS e_y(none), RMS e_z / RMS e_z(none))``
  (the study's ratio) over every choice of equilibrium per time (SLSQP on a weighted sum of
  the two errors, over a range of weights).

The transients (the steps of the manoeuvre, the slope's onset at the start) are not in it: it
bounds what the slow part of the run allows, the part that dominates a slope. The same
equilibrium without correction, at the uncorrected tractor's own heading, reproduces the
simulated run without correction; both are printed, the check that the quasi-static picture
holds for the scenario.

``tractor-hosm slope-bound`` runs it (doc/study.md: ``tractor-hosm slope-bound --markdown
doc/study.md``); :func:`slope_bound_rows` is the library form.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Iterator, Sequence

import attrs
import numpy as np
from scipy.optimize import least_squares, minimize

from ..core.conditions import Conditions
from ..core.errors import ConfigError
from ..core.params import with_overrides
from ..core.plant import PlantModel
from ..core.scenarios import resolve
from ..core.simulate import simulate

BEGIN, END = '<!-- slope-bound:begin -->', '<!-- slope-bound:end -->'
WEIGHTS = np.logspace(-2, 2, 9)
"""Weights of ``(e_z/N_z)²`` against ``(e_y/N_y)²`` in the per-time minimisation."""
MZ_SCALE = 1e4
"""The yaw moment is optimised in units of 10 kN·m (the variables of one order)."""


class Case:
    """The scenario's true plant with its front tire scaled, and the run without correction."""

    def __init__(self, scenario: str, front_factor: float, step_s: float) -> None:
        cfg = resolve('double_step.yaml', scenario, {}).cfg
        self.cfg = cfg
        true = cfg.true_vehicle
        front = attrs.evolve(true, front_tire=true.front_tire.scaled(front_factor))
        self.tire = front.front_tire
        self.l_f = front.l_f_t_m
        self.plant = PlantModel(front, cfg.scenario.v_x_mps)
        ground = Conditions(cfg)
        if not (ground.speed.constant and ground.terrain.uniform):
            raise ConfigError(
                f'scenario {scenario!r}: the bound needs a constant speed and '
                'uniform ground (no patch)'
            )
        self.ground = ground.terrain.at(0.0)
        self.v_x = cfg.scenario.v_x_mps
        lim = cfg.controller.limits
        self.afs_max = math.radians(lim.afs_angle_max_deg)
        self.mz_max = lim.yaw_moment_max_nm
        none = simulate(
            with_overrides(
                cfg,
                {'controller.mode': 'none', 'controller.period_s': 0.001}
                | (
                    {'vehicle.front_tire.d_n': cfg.vehicle.front_tire.d_n * front_factor}
                    if front_factor != 1.0
                    else {}
                ),
            )
        )
        z = none.columns
        t = np.asarray(z['t_s'])
        self.r_y = np.asarray(z['v_y_ref_true_mps'])
        self.r_z = np.asarray(z['yaw_rate_ref_true_rps'])
        e_y = np.asarray(z['v_y_mps']) - self.r_y
        e_z = np.asarray(z['yaw_rate_rps']) - self.r_z
        self.none_rms = (float(np.sqrt(np.mean(e_y**2))), float(np.sqrt(np.mean(e_z**2))))
        # The ideal tractor's heading: the integral of its yaw rate.
        self.psi_ref = np.concatenate(
            ([0.0], np.cumsum(0.5 * (self.r_z[1:] + self.r_z[:-1]) * np.diff(t)))
        )
        self.index = np.arange(0, t.size, max(1, int(round(step_s / (t[1] - t[0])))))
        self.columns = z

    def rates(
        self, v_y: float, w: float, theta: float, delta_f: float, mz: float, psi: float
    ) -> list[float]:
        g = self.ground
        a = self.plant.accelerations(
            v_y,
            w,
            w,
            theta,
            delta_f,
            0.0,
            mz,
            self.v_x,
            g.friction_factor,
            g.g_slope_mps2,
            psi,
            g.downhill_heading_rad,
        )
        return [float(a[0]), float(a[1]), float(a[2])]

    def alpha_f(self, k: int, v_y: float, w: float, delta_c: float) -> float:
        return float(self.columns['delta_d_rad'][k]) + delta_c - (v_y + self.l_f * w) / self.v_x

    def use(self, alpha: float) -> float:
        """The front tire's force as a share of its peak at slip angle ``alpha``."""
        tire = self.tire
        return abs(math.sin(tire.c * math.atan(tire.b * alpha)))


def uncorrected_check(case: Case) -> tuple[float, float]:
    """RMS errors of the quasi-static run without correction, at the tractor's own heading."""
    z, errs = case.columns, []
    for k in case.index:
        dd = float(z['delta_d_rad'][k])
        psi = float(z['heading_rad'][k])
        x0 = [float(z['v_y_mps'][k]), float(z['yaw_rate_rps'][k]), float(z['hitch_angle_rad'][k])]
        sol = least_squares(
            lambda u: case.rates(u[0], u[1], u[2], dd, 0.0, psi),
            x0,
            xtol=1e-14,
            ftol=1e-14,
            gtol=1e-14,
        )
        errs.append((sol.x[0] - case.r_y[k], sol.x[1] - case.r_z[k]))
    e = np.asarray(errs)
    return float(np.sqrt(np.mean(e[:, 0] ** 2))), float(np.sqrt(np.mean(e[:, 1] ** 2)))


def exact_tracking(case: Case) -> tuple[bool, float, float]:
    """Whether constant inputs within the limits hold the true tractor at the ideal one's state
    at every time; the most front-tire use and yaw moment they need."""
    z, prev = case.columns, [0.0, 0.05, -2.5]
    feasible, top_use, top_mz = True, 0.0, 0.0
    alpha_peak = case.tire.alpha_max_rad
    for k in case.index:
        dd, psi = float(z['delta_d_rad'][k]), float(case.psi_ref[k])
        ry, rz = float(case.r_y[k]), float(case.r_z[k])

        def residual(u: np.ndarray) -> list[float]:
            return case.rates(ry, rz, u[0], dd + u[1], u[2] * MZ_SCALE, psi)

        # Within the rising branch of the front tire: beyond its peak a steady state is not
        # one a law can hold (more steer, less force).
        lo_c = -alpha_peak - dd + (ry + case.l_f * rz) / case.v_x
        hi_c = alpha_peak - dd + (ry + case.l_f * rz) / case.v_x
        lo = [-0.8, max(-case.afs_max, lo_c), -case.mz_max / MZ_SCALE]
        hi = [0.8, min(case.afs_max, hi_c), case.mz_max / MZ_SCALE]
        best: Any = None
        for start in (prev, [0.0, 0.5 * (lo[1] + hi[1]), 0.0]):
            x0 = np.clip(start, lo, hi)
            sol = least_squares(residual, x0, bounds=(lo, hi), xtol=1e-14, ftol=1e-14, gtol=1e-14)
            if best is None or np.max(np.abs(sol.fun)) < np.max(np.abs(best.fun)):
                best = sol
        prev = list(best.x)
        if np.max(np.abs(best.fun)) > 1e-8:
            feasible = False
        top_use = max(top_use, case.use(case.alpha_f(int(k), ry, rz, best.x[1])))
        top_mz = max(top_mz, abs(best.x[2]) * MZ_SCALE)
    return feasible, top_use, top_mz


def bound(case: Case, reserve: float) -> tuple[float, float, float, int]:
    """``(ratio, ratio_y, ratio_z, times without an equilibrium)``: the best quasi-static
    tracking with the front tire at most ``reserve`` of its peak force."""
    tire = case.tire
    alpha_cap = (
        tire.alpha_max_rad if reserve >= 1.0 else math.tan(math.asin(reserve) / tire.c) / tire.b
    )
    n_y, n_z = case.none_rms
    z = case.columns
    chosen: dict[float, list[tuple[float, float]]] = {lam: [] for lam in WEIGHTS}
    warm: dict[float, np.ndarray | None] = {lam: None for lam in WEIGHTS}
    missing = 0
    bounds = [
        (-1.0, 1.0),
        (-0.5, 0.5),
        (-0.8, 0.8),
        (-case.afs_max, case.afs_max),
        (-case.mz_max / MZ_SCALE, case.mz_max / MZ_SCALE),
    ]
    for k in case.index:
        dd, psi = float(z['delta_d_rad'][k]), float(case.psi_ref[k])
        ry, rz = float(case.r_y[k]), float(case.r_z[k])

        def equilibrium(u: np.ndarray) -> np.ndarray:
            return np.asarray(case.rates(u[0], u[1], u[2], dd + u[3], u[4] * MZ_SCALE, psi))

        def slip(u: np.ndarray) -> float:
            return case.alpha_f(int(k), u[0], u[1], u[3])

        constraints = [
            {'type': 'eq', 'fun': equilibrium},
            {'type': 'ineq', 'fun': lambda u: alpha_cap - slip(u)},
            {'type': 'ineq', 'fun': lambda u: alpha_cap + slip(u)},
        ]
        starts = [
            [
                float(z['v_y_mps'][k]),
                float(z['yaw_rate_rps'][k]),
                float(z['hitch_angle_rad'][k]),
                0.0,
                0.0,
            ],
            [ry, rz, 0.0, 0.05, -2.5],
        ]
        found = False
        for lam in WEIGHTS:
            best = None
            for x0 in ([warm[lam]] if warm[lam] is not None else []) + starts:
                sol = minimize(
                    lambda u: ((u[0] - ry) / n_y) ** 2 + lam * ((u[1] - rz) / n_z) ** 2,
                    x0,
                    method='SLSQP',
                    bounds=bounds,
                    constraints=constraints,
                    options={'maxiter': 300, 'ftol': 1e-12},
                )
                ok = (
                    np.max(np.abs(equilibrium(sol.x))) < 1e-7
                    and abs(slip(sol.x)) <= alpha_cap + 1e-7
                )
                if ok and (best is None or sol.fun < best.fun):
                    best = sol
            if best is not None:
                found = True
                warm[lam] = best.x
                chosen[lam].append((best.x[0] - ry, best.x[1] - rz))
        missing += not found
    results = []
    for lam in WEIGHTS:
        e = np.asarray(chosen[lam])
        if len(e) < len(case.index):
            continue
        r_y = float(np.sqrt(np.mean(e[:, 0] ** 2))) / n_y
        r_z = float(np.sqrt(np.mean(e[:, 1] ** 2))) / n_z
        results.append((max(r_y, r_z), r_y, r_z))
    if not results:
        return math.inf, math.inf, math.inf, missing
    return (*min(results), missing)


HEADER = (
    '| front tire peak force | exact tracking | front tire use / yaw moment it needs '
    '| none RMS e_y, e_z: simulated / quasi-static | grip kept | bound ratio (y, z) |\n'
    '|---|---|---|---|---|---|'
)


def slope_bound_rows(
    scenario: str, front_factors: Sequence[float], reserves: Sequence[float], step_s: float
) -> Iterator[str]:
    """One Markdown table row per (front factor, reserve), as each completes.

    Raises
    ------
    ConfigError
        If the scenario is unknown or has no constant speed and uniform ground.
    """
    for factor in front_factors:
        case = Case(scenario, factor, step_s)
        qs = uncorrected_check(case)
        feasible, use, mz = exact_tracking(case)
        for reserve in reserves:
            ratio, r_y, r_z, missing = bound(case, reserve)
            note = f'; no equilibrium at {missing} instants' if missing else ''
            needs = f'{use:.3f} / {mz / 1e3:.1f} kN·m' if feasible else 'more than its peak force'
            yield (
                f'| {factor:g} × | {"yes" if feasible else "no"} | {needs} | '
                f'{case.none_rms[0]:.4f}, {case.none_rms[1]:.4f} / '
                f'{qs[0]:.4f}, {qs[1]:.4f} | {1.0 - reserve:.0%} | {ratio:.3f} '
                f'({r_y:.3f}, {r_z:.3f}){note} |'
            )


def slope_bound_table(
    scenario: str,
    front_factors: Sequence[float],
    reserves: Sequence[float],
    step_s: float,
    progress: Callable[[str], None] | None = None,
) -> str:
    """The Markdown table of doc/study.md's quasi-static bound, with its caption line."""
    start = time.perf_counter()
    rows = [HEADER]
    for row in slope_bound_rows(scenario, front_factors, reserves, step_s):
        rows.append(row)
        if progress is not None:
            progress(f'{row} [{time.perf_counter() - start:.0f} s]')
    lim = resolve('double_step.yaml', scenario, {}).cfg.controller.limits
    return '\n'.join(rows) + (
        f'\n\n{scenario}: true plant of the scenario (perturbed), quasi-static every '
        f"{step_s:g} s at the ideal tractor's heading; AFS within "
        f'±{lim.afs_angle_max_deg:g}°, yaw moment within ±{lim.yaw_moment_max_nm / 1e3:g} kN·m; '
        f'wall time {time.perf_counter() - start:.0f} s.'
    )
