#!/usr/bin/env python3
"""Offline benchmarks: wall time, real-time factor, accuracy and Monte Carlo throughput.

Usage::

    .venv/bin/python benchmarks/benchmarks.py                    # every section, full size
    .venv/bin/python benchmarks/benchmarks.py --quick            # shorter runs, fewer plants
    .venv/bin/python benchmarks/benchmarks.py --single-run       # only the named section(s)
    .venv/bin/python benchmarks/benchmarks.py --doc              # also update doc/benchmarks.md

Results go to a JSON file (``--json``, default ``out/benchmarks.json``); ``--doc`` replaces
the text between ``<!-- benchmarks:begin -->`` and ``<!-- benchmarks:end -->`` in doc/benchmarks.md
with the machine description, the command and one table per section.

Sections are functions registered in :data:`SECTIONS` with :func:`section`; each returns a
:class:`SectionResult` (JSON-able data and Markdown table rows), so a new benchmark is one
more decorated function. Wall times are measured, never asserted: this is not a test.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from tractor_hosm_ros.core.params import Config, load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import simulate

ROOT = pathlib.Path(__file__).resolve().parent.parent  # the checkout: doc/ and out/

BEGIN, END = '<!-- benchmarks:begin -->', '<!-- benchmarks:end -->'
CONFIG = config_path('double_step.yaml')


@dataclass
class Options:
    """What the command line asked for."""

    quick: bool
    solve_ivp_budget_s: float
    progress: bool = True


@dataclass
class SectionResult:
    """A section's measurements (JSON) and its table in the docs (header row + rows)."""

    title: str
    data: dict[str, Any]
    header: tuple[str, ...]
    rows: list[tuple[str, ...]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        lines = [
            f'**{self.title}**',
            '',
            '| ' + ' | '.join(self.header) + ' |',
            '|' + '---|' * len(self.header),
        ]
        lines += ['| ' + ' | '.join(r) + ' |' for r in self.rows]
        if self.notes:
            lines += [''] + [f'- {n}' for n in self.notes]
        return '\n'.join(lines)


@dataclass
class Section:
    name: str
    help: str
    run: Callable[[Options], SectionResult]


SECTIONS: dict[str, Section] = {}


def section(
    name: str, help: str
) -> Callable[[Callable[[Options], SectionResult]], Callable[[Options], SectionResult]]:
    """Register a benchmark section under ``name`` (its command-line flag is ``--name``)."""

    def register(fn: Callable[[Options], SectionResult]) -> Callable[[Options], SectionResult]:
        SECTIONS[name] = Section(name, help, fn)
        return fn

    return register


def log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def machine() -> dict[str, Any]:
    """CPU model, cores, Python and library versions, load at the start."""
    model = platform.processor() or 'unknown'
    try:
        for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    import scipy

    return {
        'cpu': model,
        'cores': os.cpu_count(),
        'python': platform.python_version(),
        'implementation': platform.python_implementation(),
        'platform': platform.platform(),
        'numpy': np.__version__,
        'scipy': scipy.__version__,
        'load_average_1min_at_start': os.getloadavg()[0] if hasattr(os, 'getloadavg') else None,
    }


def paper_config(**overrides: Any) -> Config:
    return with_overrides(load_config(CONFIG), overrides) if overrides else load_config(CONFIG)


def fmt_s(seconds: float) -> str:
    return f'{seconds:.3g} s' if seconds < 100 else f'{seconds:.0f} s'


# --- single run against solve_ivp ------------------------------------------------------------

# The continuous closed loop in the paper's force form without actuator limits: the form in
# which the continuous-time law of doc/model.md §6 is defined. Our discrete run uses the same.
NO_LIMITS = {
    'plant.form': 'force',
    'controller.mode': 'hosm',
    'controller.limits.afs_angle_max_deg': 45.0,
    'controller.limits.afs_rate_max_deg_s': 1.0e4,
    'controller.limits.yaw_moment_max_nm': 1.0e6,
    'controller.limits.yaw_moment_rate_max_nm_s': 1.0e9,
}


# Decades from loose to tight, each refined at 1-2-5, until solve_ivp is as accurate as ours.
RTOL_SEARCH = (1e-1, 5e-2, 2e-2, 1e-2, 5e-3, 2e-3, 1e-3, 1e-4)


class BudgetExceeded(Exception):
    def __init__(self, t_s: float) -> None:
        super().__init__(t_s)
        self.t_s = t_s


class ContinuousLoop:
    """Plant + reference + continuous paper law with the super-twisting estimator as ODE
    states, ``z = (v_y, ω_t, ω_i, θ, v_y,ref, ω_ref, I_y, I_z, χ₁,y, χ₂,y, χ₁,z, χ₂,z)``.

    What a user would hand to ``scipy.integrate.solve_ivp``: doc/model.md §4–6 verbatim,
    driven by the rate-limited double step in continuous time.
    """

    def __init__(self, cfg: Config) -> None:
        from tractor_hosm_ros.core.plant import PlantModel
        from tractor_hosm_ros.core.reference import ReferenceModel

        vx = cfg.scenario.v_x_mps
        self.true = PlantModel(cfg.true_vehicle, vx)
        self.nominal = PlantModel(cfg.vehicle, vx)
        self.reference = ReferenceModel(cfg.vehicle, cfg.reference, vx)
        self.cfg = cfg
        m = cfg.maneuver
        if m.kind != 'double_step':
            raise ValueError('the continuous benchmark drives the double step only')
        self.amplitude_rad = math.radians(m.amplitude_deg) / m.steering_ratio
        self.rate_rps = math.radians(m.rate_limit_deg_s) / m.steering_ratio
        self.evaluations = 0
        self.deadline = math.inf

    def delta_d(self, t: float) -> float:
        """Rate-limited double step at the road wheel (rad), continuous in time."""
        m, a, rate = self.cfg.maneuver, self.amplitude_rad, self.rate_rps
        at_reverse = min(a, rate * (m.t_reverse_s - m.t_start_s))
        at_end = max(-a, at_reverse - rate * (m.t_end_s - m.t_reverse_s))
        if t < m.t_start_s:
            return 0.0
        if t < m.t_reverse_s:
            return min(a, rate * (t - m.t_start_s))
        if t < m.t_end_s:
            return max(-a, at_reverse - rate * (t - m.t_reverse_s))
        return min(0.0, at_end + rate * (t - m.t_end_s))

    def rhs(self, t: float, z: np.ndarray) -> list[float]:
        self.evaluations += 1
        if self.evaluations % 20000 == 0 and time.perf_counter() > self.deadline:
            raise BudgetExceeded(t)
        v, wt, wi, th, vr, wr, iy, iz, c1y, c2y, c1z, c2z = z.tolist()
        p, est = self.cfg.controller, self.cfg.estimator
        dd = self.delta_d(t)
        rd = self.reference.derivative((vr, wr), dd)
        ey, ez = v - vr, wt - wr
        phy, phz = self.nominal.drift(v, wt, wi, th, dd)
        force, mz = self.nominal.input_for(
            -p.k_p_y * ey - p.k_i_y * iy + rd[0] - c2y - phy,
            -p.k_p_z * ez - p.k_i_z * iz + rd[1] - c2z - phz,
        )
        gy, gz = self.nominal.input_effect(force, mz)
        nuy, nuz = phy + gy - rd[0], phz + gz - rd[1]
        a = self.true.accelerations(v, wt, wi, th, dd, force, mz)
        sy, sz = c1y - ey, c1z - ez
        return [
            a[0],
            a[1],
            a[2],
            wt - wi,
            rd[0],
            rd[1],
            ey,
            ez,
            -est.lambda1_y * math.copysign(math.sqrt(abs(sy)), sy) + c2y + nuy,
            -est.lambda2_y * ((sy > 0.0) - (sy < 0.0)),
            -est.lambda1_z * math.copysign(math.sqrt(abs(sz)), sz) + c2z + nuz,
            -est.lambda2_z * ((sz > 0.0) - (sz < 0.0)),
        ]

    def solve(self, rtol: float, t_eval: np.ndarray, budget_s: float) -> dict[str, Any]:
        from scipy.integrate import solve_ivp

        self.evaluations = 0
        start, cpu = time.perf_counter(), time.process_time()
        self.deadline = start + budget_s
        try:
            sol = solve_ivp(
                self.rhs,
                (0.0, float(t_eval[-1])),
                np.zeros(12),
                method='RK45',
                rtol=rtol,
                atol=rtol * 1e-3,
                t_eval=t_eval,
            )
        except BudgetExceeded as stop:
            return {
                'rtol': rtol,
                'finished': False,
                'wall_time_s': time.perf_counter() - start,
                'cpu_time_s': time.process_time() - cpu,
                'reached_t_s': stop.t_s,
                'rhs_evaluations': self.evaluations,
            }
        return {
            'rtol': rtol,
            'finished': bool(sol.success),
            'wall_time_s': time.perf_counter() - start,
            'cpu_time_s': time.process_time() - cpu,
            'rhs_evaluations': int(sol.nfev),
            'v_y': sol.y[0],
            'w_t': sol.y[1],
        }


def rel_error(a: tuple[np.ndarray, np.ndarray], ref: tuple[np.ndarray, np.ndarray]) -> float:
    """Largest error over the run of ``v_y`` and ``ω_t``, relative to their peak magnitude."""
    return float(max(np.max(np.abs(a[i] - ref[i])) / np.max(np.abs(ref[i])) for i in (0, 1)))


def discrete_run(cfg: Config, h_s: float) -> dict[str, Any]:
    c = with_overrides(cfg, {'controller.period_s': h_s, 'plant.max_step_s': min(h_s, 0.001)})
    cpu = time.process_time()
    res = simulate(c)
    cpu = time.process_time() - cpu
    every = int(round(0.001 / h_s))
    return {
        'period_s': h_s,
        'wall_time_s': res.wall_time_s,
        'cpu_time_s': cpu,
        'success': res.success,
        'saturated_ticks': res.saturated_ticks,
        'v_y': res['v_y_mps'][::every],
        'w_t': res['yaw_rate_rps'][::every],
    }


@section(
    'single-run',
    'one offline run of the paper scenario at 1 ms against scipy solve_ivp '
    'of the continuous closed loop at equal accuracy',
)
def bench_single_run(opt: Options) -> SectionResult:
    duration = 5.0 if opt.quick else 35.0
    # 1. The headline: the shipped configuration, as `tractor-hosm simulate` runs it.
    shipped, shipped_cpu = [], []
    for _ in range(1 if opt.quick else 3):
        cpu = time.process_time()
        shipped.append(simulate(paper_config(**{'scenario.duration_s': duration})))
        shipped_cpu.append(time.process_time() - cpu)
    wall = min(r.wall_time_s for r in shipped)
    log(f'single run, shipped config, {duration:g} s: best of {len(shipped)} {wall:.3f} s')
    cfg = paper_config(**{'scenario.duration_s': duration, **NO_LIMITS})
    loop = ContinuousLoop(cfg)
    t_grid = np.arange(int(round(duration / 0.001))) * 0.001
    # The simulator's driver is the continuous double step sampled on the tick grid, one tick
    # early: its discrete rate limiter moves over (t_k - h, t_k]. That shift is part of the
    # sampled-data loop and vanishes with h, as the other O(h) effects do.
    from tractor_hosm_ros.core.maneuvers import SteerGenerator

    gen = SteerGenerator(cfg.maneuver)
    sampled = np.array([gen.sample(t).road_wheel_rad for t in t_grid])
    assert np.allclose(sampled, [loop.delta_d(t + 0.001) for t in t_grid], rtol=0, atol=1e-12)

    # 2. Reference of the continuous closed loop: the sampled-data loop converges to it at
    #    first order in h (control hold, one-tick estimator input); two fine runs,
    #    Richardson-extrapolated. solve_ivp below converges to the same solution.
    h_fine = 1e-4 if opt.quick else 1e-4
    runs = {h: discrete_run(cfg, h) for h in (0.001, h_fine, h_fine / 2)}
    for h, r in runs.items():
        log(f'  discrete h = {h * 1e3:g} ms: {r["wall_time_s"]:.2f} s')
    fine, finer = runs[h_fine], runs[h_fine / 2]
    ref = (2.0 * finer['v_y'] - fine['v_y'], 2.0 * finer['w_t'] - fine['w_t'])
    ours = runs[0.001]
    ours_err = rel_error((ours['v_y'], ours['w_t']), ref)
    fine_err = rel_error((fine['v_y'], fine['w_t']), ref)
    ref_spread = rel_error((finer['v_y'], finer['w_t']), ref)

    # 3. solve_ivp: rtol over decades, loosest first, until its error is at most ours.
    ivp: list[dict[str, Any]] = []
    chosen: dict[str, Any] | None = None
    for rtol in RTOL_SEARCH:
        r = loop.solve(rtol, t_grid, opt.solve_ivp_budget_s)
        if r['finished']:
            r['error'] = rel_error((r.pop('v_y'), r.pop('w_t')), ref)
        ivp.append(r)
        log(
            f'  solve_ivp RK45 rtol {rtol:g}: {r["wall_time_s"]:.2f} s, '
            + (
                f'error {r["error"]:.2e}'
                if r['finished']
                else f'stopped at t = {r["reached_t_s"]:.2f} s (budget)'
            )
        )
        if r['finished'] and r['error'] <= ours_err:
            chosen = r
            break
        if not r['finished']:
            break
    # 4. The reference's own check: solve_ivp one decade tighter than the chosen rtol.
    check = None
    if chosen is not None and chosen['rtol'] > RTOL_SEARCH[-1]:
        check = loop.solve(chosen['rtol'] / 10, t_grid, opt.solve_ivp_budget_s)
        if check['finished']:
            check['error'] = rel_error((check.pop('v_y'), check.pop('w_t')), ref)
        log(
            f'  solve_ivp check rtol {check["rtol"]:g}: {check["wall_time_s"]:.2f} s'
            + (f', error {check["error"]:.2e}' if check['finished'] else ' (budget)')
        )

    def rtf(w: float) -> str:
        return f'{duration / w:.1f}x' if w > 0 else 'n/a'

    best = int(np.argmin([r.wall_time_s for r in shipped]))
    rows = [
        (
            'ours, shipped config (angle form, limits), hosm at 1 ms',
            fmt_s(wall),
            fmt_s(shipped_cpu[best]),
            rtf(wall),
            'n/a',
            f'best of {len(shipped)}',
        ),
        (
            'ours, force form, no limits, hosm at 1 ms',
            fmt_s(ours['wall_time_s']),
            fmt_s(ours['cpu_time_s']),
            rtf(ours['wall_time_s']),
            f'{ours_err:.1e}',
            'the 1 kHz sampled-data loop: its error is the sampling of the law, not integration',
        ),
        (
            f'ours at {h_fine * 1e3:g} ms',
            fmt_s(fine['wall_time_s']),
            fmt_s(fine['cpu_time_s']),
            rtf(fine['wall_time_s']),
            f'{fine_err:.1e}',
            'part of the reference',
        ),
    ]
    for r in ivp + ([check] if check else []):
        label = f'solve_ivp RK45, rtol {r["rtol"]:g}, atol rtol/1000'
        if r is chosen:
            label += ' (loosest rtol with error <= ours)'
        if r is check:
            label += ' (check of the reference)'
        if r['finished']:
            rows.append(
                (
                    label,
                    fmt_s(r['wall_time_s']),
                    fmt_s(r['cpu_time_s']),
                    rtf(r['wall_time_s']),
                    f'{r["error"]:.1e}',
                    f'{r["rhs_evaluations"]} RHS evaluations',
                )
            )
        else:
            rows.append(
                (
                    label,
                    f'> {fmt_s(r["wall_time_s"])}',
                    fmt_s(r['cpu_time_s']),
                    'n/a',
                    'n/a',
                    f'stopped by the budget at t = {r["reached_t_s"]:.2f} s of {duration:g} s',
                )
            )
    notes = [
        f'Error: largest deviation of v_y and ω_t over the run from the continuous closed '
        f'loop, relative to their peak. Reference: the sampled-data loop at '
        f'{h_fine * 1e3:g} and {h_fine * 500:g} ms, Richardson-extrapolated (first-order '
        f'convergence in h; the {h_fine * 500:g} ms run is {ref_spread:.1e} from it).',
        'solve_ivp integrates the continuous law with the estimator as ODE states (12 states); '
        'the sign of the super-twisting term switches at every step once the estimator '
        'slides, which forces steps far below the plant time constants.',
    ]
    done = [r for r in ivp if r['finished']]
    if done:
        # The tried rtol whose error is nearest ours (in ratio), whichever side it falls on.
        near = min(done, key=lambda r: abs(math.log(r['error'] / ours_err)))
        notes.append(
            f'Nearest accuracy to our 1 ms run ({ours_err:.1e}): solve_ivp at rtol '
            f'{near["rtol"]:g} (error {near["error"]:.1e}) takes '
            f'{near["wall_time_s"] / ours["wall_time_s"]:.1f}x our wall time '
            f'({near["cpu_time_s"] / ours["cpu_time_s"]:.1f}x our CPU time).'
        )
    if chosen is not None:
        notes.append(
            f'At least as accurate as our 1 ms run: rtol {chosen["rtol"]:g} (error '
            f'{chosen["error"]:.1e}), {chosen["wall_time_s"] / ours["wall_time_s"]:.1f}x '
            f'our wall time. For that accuracy our loop needs a finer period: at '
            f'{h_fine * 1e3:g} ms ({fine_err:.1e}) it takes '
            f'{fine["wall_time_s"] / chosen["wall_time_s"]:.2f}x the wall time of that '
            f'solve_ivp run.'
        )
    data = {
        'duration_s': duration,
        'shipped_config_wall_time_s': wall,
        'shipped_config_cpu_time_s': shipped_cpu[best],
        'shipped_config_real_time_factor': duration / wall,
        'discrete': [
            {k: v for k, v in r.items() if k not in ('v_y', 'w_t')}
            | {'error': rel_error((r['v_y'], r['w_t']), ref)}
            for r in runs.values()
        ],
        'solve_ivp': ivp,
        'solve_ivp_check': check,
        'chosen_rtol': None if chosen is None else chosen['rtol'],
        'error_definition': 'max over the run of |x - x_ref| / max |x_ref|, x in (v_y, w_t)',
        'reference': f'Richardson extrapolation of the discrete loop at {h_fine} s and '
        f'{h_fine / 2} s',
    }
    return SectionResult(
        f'Single run: {duration:g} s double step (perturbed plant) against scipy solve_ivp',
        data,
        (
            'run',
            'wall time',
            'CPU time',
            'real-time factor (wall)',
            'error vs continuous loop',
            'note',
        ),
        rows,
        notes,
    )


# --- Monte Carlo throughput -----------------------------------------------------------------


@section(
    'montecarlo',
    'Monte Carlo throughput (plant-runs per second) of the vectorised '
    'closed loop against looping the single-run simulator',
)
def bench_montecarlo(opt: Options) -> SectionResult:
    from tractor_hosm_ros.core.montecarlo import draw_factors, sample_config, simulate_batch

    duration = 5.0 if opt.quick else 35.0
    sizes = (1, 100) if opt.quick else (1, 100, 1000)
    looped = 2 if opt.quick else 3
    cfg = paper_config(**{'scenario.duration_s': duration, 'controller.mode': 'hosm'})
    factors = draw_factors(max(sizes), 0.10, seed=0)
    loop_times, loop_cpu = [], []
    for j in range(looped):
        cpu = time.process_time()
        loop_times.append(simulate(sample_config(cfg, factors[j])).wall_time_s)
        loop_cpu.append(time.process_time() - cpu)
    per_run = float(np.mean(loop_times))
    log(f'Monte Carlo: simulate() loop, {looped} runs of {duration:g} s: {per_run:.3f} s each')
    rows = []
    batches = []
    for n in sizes:
        cpu = time.process_time()
        res = simulate_batch(cfg, factors[:n])
        cpu = time.process_time() - cpu
        batches.append(
            {
                'samples': n,
                'wall_time_s': res.wall_time_s,
                'cpu_time_s': cpu,
                'plant_runs_per_s': n / res.wall_time_s,
                'diverged': int(res.diverged.sum()),
            }
        )
        loop_total = n * per_run
        log(f'  batch of {n}: {res.wall_time_s:.2f} s')
        rows.append(
            (
                str(n),
                fmt_s(res.wall_time_s),
                fmt_s(cpu),
                f'{n / res.wall_time_s:.3g}',
                fmt_s(loop_total),
                f'{1 / per_run:.3g}',
                f'{loop_total / res.wall_time_s:.2g}x',
            )
        )
    notes = [
        f'Controller hosm at 1 ms, {duration:g} s double step per plant, factors uniform '
        f'in [0.90, 1.10]. The loop column is extrapolated: the mean wall time of '
        f'{looped} single runs through simulate() times N (the runs are independent, so '
        f'the loop scales linearly).'
    ]
    data = {
        'duration_s': duration,
        'controller': 'hosm',
        'period_s': 0.001,
        'looped_runs': looped,
        'looped_wall_time_s': loop_times,
        'looped_cpu_time_s': loop_cpu,
        'loop_plant_runs_per_s': 1 / per_run,
        'batches': batches,
    }
    return SectionResult(
        f'Monte Carlo throughput: {duration:g} s double step per plant, hosm at 1 ms',
        data,
        (
            'plants N',
            'vectorised wall time',
            'CPU time',
            'plant-runs/s',
            'simulate() loop, extrapolated',
            'loop plant-runs/s',
            'speed-up',
        ),
        rows,
        notes,
    )


# --- the ROS graph and the recorder (benchmarks/graph_bench.py) -----------------------------


def _graph_bench() -> Any:
    import graph_bench  # beside this file: on sys.path as the script's folder

    return graph_bench


@section(
    'graph',
    'node graph at 1 kHz lockstep (multi- and single-process, both executors) '
    'against a bare rclpy round trip measured in the same run',
)
def bench_graph(opt: Options) -> SectionResult:
    gb = _graph_bench()
    duration = 3.0 if opt.quick else 10.0
    names = {'events': 'events executor', 'single': 'SingleThreadedExecutor'}
    rts, runs, rows = {}, [], []
    for ex in gb.EXECUTORS:
        log(f'graph: bare rclpy publish->subscribe round trip between two processes ({ex})')
        rts[ex] = rt = gb.roundtrip(500 if opt.quick else 3000, ex)
        log(f'  round trip p50 {rt["p50_ms"]:.3f} ms')
        rows.append(
            (
                f'bare round trip (2 processes, Float64), {names[ex]}',
                '—',
                '—',
                f'{rt["p50_ms"]:.3f}',
                f'{rt["p90_ms"]:.3f}',
                f'{rt["p99_ms"]:.3f}',
                '1',
            )
        )
    for ex in gb.EXECUTORS:
        for single in (False, True):
            where = 'one process' if single else 'five processes'
            log(f'graph: {duration:g} s of the paper scenario, {where}, {ex}')
            r = gb.graph(duration, single, ex)
            runs.append(r)
            log(f'  real-time factor {r["real_time_factor"]:.3f}')
            q = r['tick_ms']
            rows.append(
                (
                    f'graph, {where}, {names[ex]}',
                    f'{r["ticks_per_s"]:.0f}',
                    f'{r["real_time_factor"]:.2f}',
                    f'{q["p50"]:.3f}',
                    f'{q["p90"]:.3f}',
                    f'{q["p99"]:.3f}',
                    f'{q["p50"] / rts[ex]["p50_ms"]:.1f}',
                )
            )
    notes = [
        f'{duration:g} s of the paper scenario (hosm, 1 ms lockstep, no run logger, no '
        'recorder). Tick time: wall time from sim_node publishing the state of tick k to '
        'its having the commands of tick k and publishing tick k+1, per tick. The nodes '
        "spin rclpy's events executor (the default) or its SingleThreadedExecutor "
        '(`TRACTOR_HOSM_EXECUTOR=single`); the ratio is against the round trip with the '
        'same executor. Target: ≤ 1.5 bare round trips per tick (≥ 1× real time).'
    ]
    return SectionResult(
        'ROS graph at 1 kHz lockstep',
        {'roundtrip': rts, 'graph': runs},
        (
            '',
            'ticks/s',
            'real-time factor',
            'tick p50 (ms)',
            'p90 (ms)',
            'p99 (ms)',
            'p50 / round trip',
        ),
        rows,
        notes,
    )


@section('recorder', 'recorder_node: sustained messages per second with zero loss')
def bench_recorder(opt: Options) -> SectionResult:
    gb = _graph_bench()
    rates = (
        (5000.0, 10000.0) if opt.quick else (5000.0, 10000.0, 15000.0, 20000.0, 30000.0, 40000.0)
    )
    seconds = 3.0 if opt.quick else 5.0
    rows, data = [], gb.recorder(rates, seconds)
    for r in data:
        log(
            f'recorder: offered {r["offered_msgs_per_s"]:.0f}/s, sent {r["sent"]}, '
            f'in bag {r["in_bag"]}'
        )
        rows.append(
            (
                f'{r["offered_msgs_per_s"]:.0f}',
                f'{r["sent_per_s"]:.0f}',
                str(r['sent']),
                str(r['in_bag']),
                str(r['lost']),
            )
        )
    # Zero loss at a rate and at every lower one: a loss at a lower rate is not outrun by
    # luck at a higher one.
    lossless = []
    for r in sorted(data, key=lambda r: r['offered_msgs_per_s']):
        if r['lost']:
            break
        lossless.append(r['sent_per_s'])
    losses = [f'{r["lost"]} at {r["offered_msgs_per_s"]:.0f}/s' for r in data if r['lost']]
    notes = [
        f'TwistStamped on 10 topics from one publisher process, {seconds:g} s per rate, '
        "reliable transient-local keep-last 1000 (the graph's QoS); the recorder in its "
        'own process. Highest rate with zero loss there and at every lower rate: '
        + (f'{max(lossless):.0f} messages/s' if lossless else 'none of these')
        + (f' (lost: {", ".join(losses)})' if losses else '')
        + '. The 1 kHz graph publishes 17 messages per tick: 17 000 messages/s at 1× '
        'real time.'
    ]
    return SectionResult(
        'Recorder throughput',
        {'rates': data},
        ('offered (msg/s)', 'achieved (msg/s)', 'sent', 'in bag', 'lost'),
        rows,
        notes,
    )


# --- driver ---------------------------------------------------------------------------------


def machine_line(m: dict[str, Any]) -> str:
    return (
        f'Machine: {m["cpu"]}, {m["cores"]} cores, {m["implementation"]} {m["python"]}, '
        f'numpy {m["numpy"]}, scipy {m["scipy"]}, {m["platform"]}. The machine is shared: '
        'wall times vary by tens of per cent between runs; CPU times vary less.'
    )


def section_chunk(name: str, result: SectionResult, command: str, load: float | None) -> str:
    """One section's text in the docs, delimited so that a later run of other sections keeps it."""
    load_s = '' if load is None else f', 1-minute load average {load:.1f} at the start'
    return (
        f'<!-- section:{name} -->\n{result.markdown()}\n\nMeasured with `{command}`{load_s}.'
        f'\n<!-- /section:{name} -->'
    )


def update_doc(
    info: dict[str, Any],
    chunks: dict[str, str],
    readme: pathlib.Path = ROOT / 'doc' / 'benchmarks.md',
) -> None:
    """Replace the sections just measured in the block of doc/benchmarks.md, keep the others."""
    doc = readme.read_text(encoding='utf-8')
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f'error: {readme} has no {BEGIN} ... {END} markers')
    a, b = doc.index(BEGIN) + len(BEGIN), doc.index(END)
    old = {
        m.group(1): m.group(0)
        for m in re.finditer(r'<!-- section:(\S+) -->.*?<!-- /section:\1 -->', doc[a:b], flags=re.S)
    }
    merged = {**old, **chunks}
    order = [n for n in SECTIONS if n in merged] + [n for n in merged if n not in SECTIONS]
    block = machine_line(info) + '\n\n' + '\n\n'.join(merged[n] for n in order)
    readme.write_text(doc[:a] + '\n' + block + '\n' + doc[b:], encoding='utf-8')
    log(f'updated {readme}')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0] + ' Without section flags every section runs.'
    )
    for s in SECTIONS.values():
        parser.add_argument(
            f'--{s.name}', action='append_const', const=s.name, dest='sections', help=s.help
        )
    parser.add_argument(
        '--quick',
        action='store_true',
        help='5 s scenario instead of 35 s, Monte Carlo up to N = 100',
    )
    parser.add_argument(
        '--json',
        default=str(ROOT / 'out' / 'benchmarks.json'),
        metavar='PATH',
        help='results file (default out/benchmarks.json)',
    )
    parser.add_argument(
        '--doc', action='store_true', help='replace the benchmarks block of doc/benchmarks.md'
    )
    parser.add_argument(
        '--solve-ivp-budget',
        type=float,
        default=900.0,
        metavar='SECONDS',
        help='wall-time budget of one solve_ivp call (default 900 s); a call '
        'over budget is reported as unfinished',
    )
    args = parser.parse_args(argv)
    names = args.sections or list(SECTIONS)
    opt = Options(quick=args.quick, solve_ivp_budget_s=args.solve_ivp_budget)
    info = machine()
    log(f'{info["cpu"]}, {info["cores"]} cores, Python {info["python"]}')
    results = []
    for name in names:
        log(f'== {name}')
        results.append(SECTIONS[name].run(opt))
    command = 'python benchmarks/benchmarks.py ' + ' '.join(
        argv if argv is not None else sys.argv[1:]
    )
    doc = {
        'machine': info,
        'command': command.strip(),
        'quick': args.quick,
        'sections': {n: r.data for n, r in zip(names, results)},
    }
    out = pathlib.Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1, default=float) + '\n', encoding='utf-8')
    chunks = {
        n: section_chunk(n, r, command.strip(), info['load_average_1min_at_start'])
        for n, r in zip(names, results)
    }
    print(machine_line(info) + '\n\n' + '\n\n'.join(r.markdown() for r in results))
    log(f'JSON: {out}')
    if args.doc:
        update_doc(info, chunks)
    return 0


if __name__ == '__main__':
    sys.exit(main())
