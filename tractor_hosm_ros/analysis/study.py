"""The study of every scenario × controller over noise seeds: where each law helps, harms or
fails under real sensing and actuation (doc/study.md).

Each *cell* of the study is one scenario and one controller run on ``N`` noise seeds at once
(the vectorised closed loop of :mod:`..core.montecarlo`; seed ``j`` is the single run with
``sensors.seed = first_seed + j``). Every cell of a scenario sees the same true plants: the
configuration's (the paper's perturbed plant) or, with a plant spread, ``N`` plants drawn once
for the whole study. Every metric is the true state's against the ideal tractor driven by the
true inputs (:mod:`..core.metrics`), never what the controller measures.

A controller's *ratio* to no correction, per seed ``j``, is

    ratio_y = RMS e_y(controller, j) / RMS e_y(none, j),   ratio_z likewise,
    ratio   = max(ratio_y, ratio_z)

(worse in either channel counts as harm); a diverged run has ratio ``inf``. A cell's verdict,
the first that applies:

- ``diverges``: a run diverged;
- ``at limits``: the median run spends more than half its ticks at an actuator limit (the loop
  is held at its limits, not controlled, whatever its ratio);
- ``harms``: median ratio > 1;
- ``mixed``: median ratio ≤ 1 < 95th-percentile ratio;
- ``helps``: 95th-percentile ratio ≤ 1.

This module imports no ROS and no matplotlib (the figure is :func:`.studies.plot_study`).
"""

from __future__ import annotations

import math
import os
import pathlib
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from ..core.errors import ConfigError
from ..core.montecarlo import FACTOR_NAMES, draw_factors, simulate_batch
from ..core.params import Config, to_mapping, with_overrides
from ..core.scenarios import resolve
from .geometry import implement_off_tracking_m
from .metrics import json_safe

#: The study's controllers: (mode, control period in s). The continuous laws at the paper's
#: 1 ms, the bus laws (sampled-data, predictive) at the 10 ms bus period they are designed for.
DEFAULT_CONTROLLERS: tuple[tuple[str, float], ...] = (
    ('none', 0.001), ('pi', 0.001), ('hosm', 0.001), ('sampled', 0.010),
    ('predictive', 0.010))


def no_correction_period(cfg: Config, law_period_s: float,
                         default_s: float = DEFAULT_CONTROLLERS[0][1]) -> float:
    """The control period of the no-correction run a bus law at ``law_period_s`` is compared
    with on the base configuration ``cfg`` (s).

    Where the driver's angle is held over each period (``plant.steer_hold: zero_order``, the
    by-wire tractor: one bus sample per period) the period is the driver's sample-and-hold,
    and switching the law off does not change the bus: no correction runs at the law's
    period, on the same driver samples. At 1 ms instead, the same tractor gets a staircase
    ten times finer than the law's, and the comparison measures the bus, not the law (paper
    scenario on config/by_wire.yaml: RMS e_z 5.9e-5 rad/s at 10 ms, 5.3e-5 at 1 ms, with no
    correction either way). Where it ramps (``first_order``) the period only places the
    ramp's knots on a continuous steering wheel: ``default_s``, the study's (the paper's
    1 ms).
    """
    return law_period_s if cfg.plant.steer_hold == 'zero_order' else default_s


#: Metrics of a cell, per seed, with their units (those of the batch, then the study's own).
STUDY_METRICS: dict[str, str] = {
    'rms_e_y_mps': 'm/s', 'max_abs_e_y_mps': 'm/s', 'rms_e_z_rps': 'rad/s',
    'max_abs_e_z_rps': 'rad/s', 'max_abs_hitch_angle_rad': 'rad',
    'max_abs_off_tracking_m': 'm', 'peak_afs_angle_rad': 'rad', 'rms_afs_angle_rad': 'rad',
    'peak_yaw_moment_nm': 'N m', 'rms_yaw_moment_nm': 'N m', 'saturated_tick_share': '',
}

#: Pose columns recorded for the off-tracking, and the interval between recorded ticks (s).
POSE_COLUMNS = ('x_m', 'y_m', 'heading_rad', 'hitch_angle_rad')
POSE_INTERVAL_S = 0.01

HOLD_SHARE = 0.5
"""A median share of ticks at a limit above this is a loop held at its limits."""


@dataclass(frozen=True)
class StudySpec:
    """What to run: scenarios, controllers, seeds and the true plants."""

    scenarios: tuple[str, ...]
    controllers: tuple[tuple[str, float], ...] = DEFAULT_CONTROLLERS
    seeds: int = 20
    first_seed: int = 1
    plant_spread: float = 0.0
    """0: every seed on the configuration's true plant; > 0: one plant per seed, each factor
    uniform in ``[1 − spread, 1 + spread]`` (doc/model.md §8)."""
    plant_seed: int = 0
    config: str = 'double_step.yaml'
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Applied after each scenario (``--set``)."""

    def check(self) -> None:
        """Raise :class:`ConfigError` for a spec that cannot run."""
        if not self.scenarios:
            raise ConfigError('the study needs at least one scenario')
        if not self.controllers:
            raise ConfigError('the study needs at least one controller')
        if self.seeds < 1:
            raise ConfigError(f'the study needs at least one noise seed, got {self.seeds}')
        if len(set(self.controllers)) != len(self.controllers):
            raise ConfigError('a controller is listed twice')


@dataclass
class Cell:
    """One scenario × controller over every seed: per-seed metrics of :data:`STUDY_METRICS`
    (``nan`` for a diverged seed), the divergences and the ratios to no correction."""

    scenario: str
    mode: str
    period_s: float
    seeds: np.ndarray
    diverged: np.ndarray
    divergence_t_s: np.ndarray
    messages: list[str]
    metrics: dict[str, np.ndarray]
    wall_time_s: float
    ratio_y: np.ndarray | None = None
    ratio_z: np.ndarray | None = None
    ratio: np.ndarray | None = None

    @property
    def label(self) -> str:
        return f'{self.mode} {self.period_s * 1e3:g} ms'

    def verdict(self) -> str:
        """``diverges``, ``at limits``, ``harms``, ``mixed`` or ``helps`` (module
        docstring); ``—`` for the reference itself or without one."""
        if self.diverged.any():
            return 'diverges'
        if np.median(self.metrics['saturated_tick_share']) > HOLD_SHARE:
            return 'at limits'
        if self.mode == 'none' or self.ratio is None:
            return '—'
        med, p95 = _quantiles(self.ratio)
        if med > 1.0:
            return 'harms'
        return 'mixed' if p95 > 1.0 else 'helps'

    def summary(self) -> dict[str, Any]:
        """Median, 95th percentile and worst of each metric over the completed seeds, the
        ratios over every seed (``inf`` for a diverged one), the divergence share and the
        verdict."""
        ok = ~self.diverged
        out: dict[str, Any] = {
            'scenario': self.scenario, 'controller': self.mode, 'period_s': self.period_s,
            'seeds': int(self.seeds.size), 'diverged': int(self.diverged.sum()),
            'diverged_share': float(self.diverged.mean()), 'verdict': self.verdict(),
            'wall_time_s': self.wall_time_s, 'metrics': {}}
        for name, values in self.metrics.items():
            v = values[ok]
            v = v[np.isfinite(v)]
            out['metrics'][name] = None if v.size == 0 else {
                'unit': STUDY_METRICS[name], 'median': float(np.median(v)),
                'p95': float(np.percentile(v, 95.0)), 'worst': float(np.max(v))}
        for name in ('ratio', 'ratio_y', 'ratio_z'):
            r = getattr(self, name)
            if r is not None:
                med, p95 = _quantiles(r)
                out[name] = {'median': med, 'p95': p95, 'worst': float(np.max(r))}
        return out


def _quantiles(values: np.ndarray) -> tuple[float, float]:
    """Median and 95th percentile (linear interpolation; ``inf`` counts as the largest)."""
    v = np.sort(np.asarray(values, dtype=float))
    return _percentile_sorted(v, 50.0), _percentile_sorted(v, 95.0)


def _percentile_sorted(v: np.ndarray, q: float) -> float:
    # numpy's percentile gives nan when it interpolates towards inf: any weight on an inf
    # neighbour (they sort last) makes the percentile inf.
    pos = (v.size - 1) * q / 100.0
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if lo == hi:
        return float(v[lo])
    if math.isinf(v[hi]):
        return math.inf
    return float(v[lo] + (v[hi] - v[lo]) * (pos - lo))


@dataclass
class StudyResult:
    """Every cell, keyed ``(scenario, mode)``, in the spec's order."""

    spec: StudySpec
    cells: dict[tuple[str, str], Cell]
    descriptions: dict[str, str]
    configs: dict[str, Config]
    factors: np.ndarray
    wall_time_s: float

    def cell(self, scenario: str, mode: str) -> Cell:
        return self.cells[(scenario, mode)]


# --- running ----------------------------------------------------------------------------------

def scenario_config(spec: StudySpec, scenario: str) -> tuple[Config, str]:
    """The configuration of ``scenario`` with the spec's overrides, and its description."""
    res = resolve(spec.config, scenario, dict(spec.overrides))
    description = res.scenario.description if res.scenario is not None else ''
    return res.cfg, description


def study_factors(spec: StudySpec, cfg: Config) -> np.ndarray:
    """``(N, 7)`` true-plant factors: the configuration's plant for every seed, or a draw."""
    if spec.plant_spread > 0.0:
        return draw_factors(spec.seeds, spec.plant_spread, spec.plant_seed)
    tf = cfg.plant.true_factors
    row = [getattr(tf, name) for name in FACTOR_NAMES]
    return np.tile(np.asarray(row, dtype=float), (spec.seeds, 1))


def run_cell(cfg: Config, scenario: str, mode: str, period_s: float, factors: np.ndarray,
             seeds: np.ndarray) -> Cell:
    """Run one cell: ``cfg`` with the controller set, on every seed at once."""
    cfg = with_overrides(cfg, {'controller.mode': mode, 'controller.period_s': period_s})
    every = max(1, round(POSE_INTERVAL_S / period_s))
    batch = simulate_batch(cfg, factors, seeds=seeds, record=POSE_COLUMNS, record_every=every)
    metrics = {name: np.asarray(batch.metrics[name], dtype=float)
               for name in STUDY_METRICS if name in batch.metrics}
    off = np.full(batch.n_samples, np.nan)
    cols = batch.columns or {}
    for j in np.flatnonzero(~batch.diverged):
        pose = {name: cols[name][:, j] for name in POSE_COLUMNS}
        off[j] = float(np.max(np.abs(implement_off_tracking_m(pose, cfg))))
    metrics['max_abs_off_tracking_m'] = off
    metrics = {name: metrics[name] for name in STUDY_METRICS}
    return Cell(scenario, mode, period_s, np.asarray(seeds), batch.diverged.copy(),
                batch.divergence_t_s.copy(), list(batch.messages), metrics, batch.wall_time_s)


def _run_job(job: tuple[Config, str, str, float, np.ndarray, np.ndarray]) -> Cell:
    return run_cell(*job)


def default_jobs() -> int:
    """Worker processes: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def run_study(spec: StudySpec, jobs: int = 1,
              progress: Callable[[int, int, Cell, float], None] | None = None) -> StudyResult:
    """Run every cell of ``spec`` (``jobs`` worker processes; 1: in this process).

    ``progress(done, total, cell, elapsed_s)`` is called as each cell finishes.

    Raises
    ------
    ConfigError
        For a bad spec, scenario or override (before anything runs).
    """
    spec.check()
    configs: dict[str, Config] = {}
    descriptions: dict[str, str] = {}
    for name in spec.scenarios:
        configs[name], descriptions[name] = scenario_config(spec, name)
    seeds = spec.first_seed + np.arange(spec.seeds)
    factors = study_factors(spec, next(iter(configs.values())))
    # Per scenario its own factors when they come from its configuration (its implement may
    # differ, its perturbation factors do not); a drawn set is shared.
    work = []
    for name, cfg in configs.items():
        f = factors if spec.plant_spread > 0.0 else study_factors(spec, cfg)
        for mode, period in spec.controllers:
            work.append((cfg, name, mode, period, f, seeds))
    # Longest first (ticks × samples): the workers finish together.
    work.sort(key=lambda j: -j[0].scenario.duration_s / j[3])
    start = time.perf_counter()
    cells: dict[tuple[str, str], Cell] = {}

    def done(cell: Cell) -> None:
        cells[(cell.scenario, cell.mode)] = cell
        if progress is not None:
            progress(len(cells), len(work), cell, time.perf_counter() - start)

    if jobs <= 1:
        for job in work:
            done(_run_job(job))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_run_job, job) for job in work]
            try:
                for fut in as_completed(futures):
                    done(fut.result())
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    ordered = {(s, m): cells[(s, m)] for s in spec.scenarios for m, _ in spec.controllers}
    _add_ratios(ordered, spec)
    return StudyResult(spec, ordered, descriptions, configs, factors,
                       time.perf_counter() - start)


def _add_ratios(cells: dict[tuple[str, str], Cell], spec: StudySpec) -> None:
    modes = [m for m, _ in spec.controllers]
    if 'none' not in modes:
        return
    with np.errstate(divide='ignore', invalid='ignore'):
        for s in spec.scenarios:
            ref = cells[(s, 'none')]
            for m in modes:
                c = cells[(s, m)]
                ry = c.metrics['rms_e_y_mps'] / ref.metrics['rms_e_y_mps']
                rz = c.metrics['rms_e_z_rps'] / ref.metrics['rms_e_z_rps']
                bad = c.diverged | ~np.isfinite(ry) | ~np.isfinite(rz)
                c.ratio_y = np.where(bad, np.inf, ry)
                c.ratio_z = np.where(bad, np.inf, rz)
                c.ratio = np.maximum(c.ratio_y, c.ratio_z)


# --- reporting --------------------------------------------------------------------------------

def _fmt(v: float | None, spec: str = '.2g') -> str:
    if v is None:
        return '—'
    if math.isinf(v):
        return '∞'
    return f'{v:{spec}}'


def markdown_table(result: StudyResult) -> str:
    """The study as a Markdown table: one row per scenario × controller."""
    lines = [
        '| scenario | controller | RMS e_y (m/s) median / p95 | RMS e_z (rad/s) median / p95 '
        '| max abs e_z (rad/s) p95 | ratio to none median / p95 | verdict | diverged '
        '| peak hitch (deg) | off-tracking (m) | peak δ_c (deg) | RMS M_z (kN m) '
        '| ticks at a limit (%) |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for (scenario, _), cell in result.cells.items():
        s = cell.summary()
        m = s['metrics']

        def q(name: str, which: str = 'median', scale: float = 1.0, fmt: str = '.2g',
              m: dict[str, Any] = m) -> str:
            st = m.get(name)
            return '—' if st is None else _fmt(st[which] * scale, fmt)
        ratio = s.get('ratio')
        ratio_s = '—' if ratio is None or cell.mode == 'none' else \
            f"{_fmt(ratio['median'])} / {_fmt(ratio['p95'])}"
        lines.append(
            f"| {scenario} | {cell.label} "
            f"| {q('rms_e_y_mps')} / {q('rms_e_y_mps', 'p95')} "
            f"| {q('rms_e_z_rps')} / {q('rms_e_z_rps', 'p95')} "
            f"| {q('max_abs_e_z_rps', 'p95')} | {ratio_s} | {s['verdict']} "
            f"| {s['diverged']}/{s['seeds']} "
            f"| {q('max_abs_hitch_angle_rad', 'worst', 180.0 / math.pi, '.3g')} "
            f"| {q('max_abs_off_tracking_m', 'worst', 1.0, '.3g')} "
            f"| {q('peak_afs_angle_rad', 'median', 180.0 / math.pi, '.2g')} "
            f"| {q('rms_yaw_moment_nm', 'median', 1e-3, '.2g')} "
            f"| {q('saturated_tick_share', 'median', 100.0, '.0f')} |")
    return '\n'.join(lines)


def describe(result: StudyResult) -> str:
    """The settings of a study in one paragraph (for the table's caption)."""
    spec = result.spec
    plants = (f'{spec.seeds} plants with every factor uniform in [{1 - spread:.2f}, '
              f'{1 + spread:.2f}] (seed {spec.plant_seed})'
              if (spread := spec.plant_spread) > 0 else "the configuration's true plant")
    ctrl = ', '.join(f'{m} at {p * 1e3:g} ms' for m, p in spec.controllers)
    return (f'{len(spec.scenarios)} scenarios × {len(spec.controllers)} controllers ({ctrl}) '
            f'on {spec.config}, noise seeds {spec.first_seed}–{spec.first_seed + spec.seeds - 1}'
            f' ({spec.seeds} per cell), {plants}'
            + (f', overrides {dict(spec.overrides)}' if spec.overrides else '')
            + f'; wall time {result.wall_time_s:.0f} s')


def study_document(result: StudyResult) -> dict[str, Any]:
    """The JSON document: settings, every cell's summary and its per-seed values."""
    spec = result.spec
    return json_safe({
        'study': {
            'scenarios': list(spec.scenarios),
            'controllers': [{'mode': m, 'period_s': p} for m, p in spec.controllers],
            'seeds': [int(s) for s in spec.first_seed + np.arange(spec.seeds)],
            'plant_spread': spec.plant_spread, 'plant_seed': spec.plant_seed,
            'config': spec.config, 'overrides': dict(spec.overrides),
            'ratio': 'per seed max(RMS e_y / RMS e_y(none), RMS e_z / RMS e_z(none)); '
                     'a diverged run counts as infinite (null in JSON)',
            'wall_time_s': result.wall_time_s,
        },
        'factor_names': list(FACTOR_NAMES),
        'scenarios': {name: {'description': result.descriptions[name],
                             'config': to_mapping(cfg)}
                      for name, cfg in result.configs.items()},
        'cells': [{
            **cell.summary(),
            'per_seed': {
                'seed': [int(s) for s in cell.seeds],
                'diverged': [bool(d) for d in cell.diverged],
                'divergence_t_s': [float(v) for v in cell.divergence_t_s],
                'message': cell.messages,
                **{k: [float(x) for x in v] for k, v in cell.metrics.items()},
                **{k: [float(x) for x in v] for k in ('ratio', 'ratio_y', 'ratio_z')
                   if (v := getattr(cell, k)) is not None},
            }} for cell in result.cells.values()],
    })


def write_table(path: str | pathlib.Path, table: str, begin: str, end: str) -> bool:
    """Write ``table`` into the Markdown file ``path``: between its ``begin`` and ``end``
    lines if it has them (True), else as the whole file (False)."""
    p = pathlib.Path(path)
    text = p.read_text(encoding='utf-8') if p.is_file() else None
    replaced = replace_between_markers(text, table, begin, end) if text is not None else None
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(replaced if replaced is not None else table + '\n', encoding='utf-8')
    return replaced is not None


def replace_between_markers(text: str, table: str, begin: str, end: str) -> str | None:
    """``text`` with the part between the lines ``begin`` and ``end`` replaced by ``table``;
    ``None`` if the markers are not there (once each, in order)."""
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i or text.count(begin) != 1 or text.count(end) != 1:
        return None
    return text[:i + len(begin)] + '\n' + table + '\n' + text[j:]
