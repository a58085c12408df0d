"""The study of every scenario × controller over noise seeds: where each law helps, harms or
fails under real sensing and actuation (doc/study.md).

A study is a grid: every *variant* (a scenario, optionally with a sensor and an actuator
preset in place of its own and with values of varied parameters, the cross product of them)
times every controller. Each *cell*, one variant and one controller, runs the same list of
runs: true plants and noise seeds (run ``j`` is the single run with ``sensors.seed`` its seed,
on its plant). The plants are the configuration's (the paper's perturbed plant) for every
seed, or with a plant spread one drawn plant per seed, or ``--plants N`` drawn plants each on
``seeds`` consecutive seeds; the same plants for every cell. Cells run in chunks of runs on the
engine of :mod:`.study_engine` (this process or Dask workers), each chunk stored once done.
Every metric is the true state's against the ideal tractor driven by the true inputs
(:mod:`..core.metrics`), never what the controller measures.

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

import itertools
import json
import math
import pathlib
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping

import numpy as np

from ..core.errors import ConfigError
from ..core.montecarlo import FACTOR_NAMES, draw_factors
from ..core.params import Config, to_mapping, with_overrides
from ..core.presets import PRESETS
from ..core.scenarios import closest, load_scenario_config, read_scenario, resolve
from .metrics import json_safe
from .study_engine import (
    POSE_COLUMNS,
    POSE_INTERVAL_S,
    STUDY_METRICS,
    CellStore,
    Chunk,
    Progress,
    Task,
    chunks_of,
    concatenate,
    default_workers,
    run_task,
    run_tasks,
    source_digest,
)

__all__ = [
    'DEFAULT_CONTROLLERS',
    'POSE_COLUMNS',
    'POSE_INTERVAL_S',
    'STUDY_METRICS',
    'Cell',
    'StudyPlan',
    'StudyResult',
    'StudySpec',
    'Variant',
    'default_workers',
    'describe',
    'markdown_table',
    'parameter_axis',
    'plan_study',
    'run_cell',
    'run_study',
    'study_document',
    'variants',
    'write_table',
]

#: The study's controllers: (mode, control period in s). The continuous laws at the paper's
#: 1 ms, the bus laws (sampled-data, predictive) at the 10 ms bus period they are designed for.
DEFAULT_CONTROLLERS: tuple[tuple[str, float], ...] = (
    ('none', 0.001),
    ('pi', 0.001),
    ('hosm', 0.001),
    ('sampled', 0.010),
    ('predictive', 0.010),
)


def no_correction_period(
    cfg: Config, law_period_s: float, default_s: float = DEFAULT_CONTROLLERS[0][1]
) -> float:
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


HOLD_SHARE = 0.5
"""A median share of ticks at a limit above this is a loop held at its limits."""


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
    dims: dict[str, Any] = field(default_factory=dict)
    """The variant's dimensions: scenario, sensors, actuators and each varied parameter."""
    cpu_time_s: float = 0.0
    """CPU time of its tasks (``wall_time_s``: their wall time)."""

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
            'scenario': self.scenario,
            'variant': dict(self.dims),
            'controller': self.mode,
            'period_s': self.period_s,
            'seeds': int(self.seeds.size),
            'diverged': int(self.diverged.sum()),
            'diverged_share': float(self.diverged.mean()),
            'verdict': self.verdict(),
            'wall_time_s': self.wall_time_s,
            'cpu_time_s': self.cpu_time_s,
            'metrics': {},
        }
        for name, values in self.metrics.items():
            v = values[ok]
            v = v[np.isfinite(v)]
            out['metrics'][name] = (
                None
                if v.size == 0
                else {
                    'unit': STUDY_METRICS[name],
                    'median': float(np.median(v)),
                    'p95': float(np.percentile(v, 95.0)),
                    'worst': float(np.max(v)),
                }
            )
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
    """Every cell, keyed ``(variant label, mode)``, in the grid's order (a variant without
    presets or varied parameters is labelled with its scenario's name)."""

    spec: StudySpec
    cells: dict[tuple[str, str], Cell]
    descriptions: dict[str, str]
    configs: dict[str, Config]
    factors: np.ndarray
    wall_time_s: float
    reused: int = 0
    """Tasks read from the cells folder instead of run."""
    tasks: int = 0

    def cell(self, scenario: str, mode: str) -> Cell:
        return self.cells[(scenario, mode)]


# --- the grid -------------------------------------------------------------------------------

Axis = tuple[str, tuple[tuple[Any, Mapping[str, Any]], ...]]
"""A varied dimension: its name and its values, each a label and the overrides it sets."""


def parameter_axis(name: str, values: tuple[Any, ...]) -> Axis:
    """The axis of ``--vary NAME=V1,V2``: one parameter, one value per point."""
    return name, tuple((v, {name: v}) for v in values)


@dataclass(frozen=True)
class StudySpec:
    """What to run: scenarios × sensor presets × actuator presets × varied parameters (the
    variants) × controllers, on seeds and true plants."""

    scenarios: tuple[str, ...]
    controllers: tuple[tuple[str, float], ...] = DEFAULT_CONTROLLERS
    seeds: int = 20
    """Noise seeds per cell (with ``plants``: per plant)."""
    first_seed: int = 1
    plant_spread: float = 0.0
    """0: every seed on the configuration's true plant; > 0: drawn plants, each factor
    uniform in ``[1 − spread, 1 + spread]`` (doc/model.md §8)."""
    plant_seed: int = 0
    config: str = 'double_step.yaml'
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Applied after each scenario (``--set``)."""
    sensors: tuple[str | None, ...] = (None,)
    """Sensor presets in place of each scenario's own (``None``: its own)."""
    actuators: tuple[str | None, ...] = (None,)
    """Actuator presets in place of each scenario's own (``None``: its own)."""
    vary: tuple[Axis, ...] = ()
    """Varied dimensions, applied after ``overrides``; the study runs their cross product."""
    plants: int | None = None
    """``None``: one plant per seed (the configuration's, or drawn with a spread); ``N``: ``N``
    drawn plants, plant ``i`` on the seeds ``first_seed + i·seeds + k``."""
    engine: str | None = None
    """The core's simulation engine (``None``: its default); part of every cell's key."""
    chunk: int = 50
    """Runs per task at most: a cell of more runs is split."""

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
        if len({m for m, _ in self.controllers}) != len(self.controllers):
            raise ConfigError('a controller mode is listed with two periods')
        if self.plants is not None and not self.plant_spread > 0.0:
            raise ConfigError('--plants N draws N true plants: it needs --plant-spread > 0')
        if self.chunk < 1:
            raise ConfigError(f'a task needs at least one run, got chunk {self.chunk}')
        for name, values in self.vary:
            if not values:
                raise ConfigError(f'the varied parameter {name} has no values')

    @property
    def runs_per_cell(self) -> int:
        return self.seeds * (self.plants or 1)


@dataclass(frozen=True)
class Variant:
    """One point of the grid without the controller: its label (the cells' key), its
    dimensions and its configuration."""

    label: str
    dims: dict[str, Any]
    cfg: Config
    description: str


def variant_label(
    scenario: str, sensors: str | None, actuators: str | None, values: tuple[tuple[str, Any], ...]
) -> str:
    """``scenario``, then ``/sensors/actuators`` when presets replace the scenario's own,
    then ``name=value`` of each varied dimension."""
    label = scenario
    if sensors is not None or actuators is not None:
        label += f'/{sensors or "own"}/{actuators or "own"}'
    return ' '.join([label, *(f'{name}={value}' for name, value in values)])


def _scenario_with_presets(scenario: str, sensors: str | None, actuators: str | None) -> Any:
    from ..core.resources import scenario_path

    sc = read_scenario(scenario_path(scenario))
    presets = dict(sc.presets)
    for kind, name in (('sensors', sensors), ('actuators', actuators)):
        if name is not None:
            if name not in PRESETS[kind]:
                raise ConfigError(
                    f'unknown {kind} preset {name!r}'
                    f'{closest(name, tuple(PRESETS[kind]))} (known: '
                    f'{", ".join(PRESETS[kind])})'
                )
            presets[kind] = name
    return replace(sc, presets=presets)


def variants(spec: StudySpec) -> list[Variant]:
    """Every distinct variant of ``spec`` in grid order (scenario, sensors, actuators, then the
    varied dimensions); a variant whose configuration equals an earlier one's but for the
    scenario's name is left out (it would give the same numbers).

    Raises
    ------
    ConfigError
        For an unknown scenario, preset or parameter, or a bad value (before anything runs).
    """
    from ..core.resources import config_path

    base = config_path(spec.config).resolve()
    out: list[Variant] = []
    seen: set[str] = set()
    axes = [[(name, label, ov) for label, ov in values] for name, values in spec.vary]
    for scenario in spec.scenarios:
        for sensors in spec.sensors:
            for actuators in spec.actuators:
                sc = _scenario_with_presets(scenario, sensors, actuators)
                for point in itertools.product(*axes):
                    overrides = dict(spec.overrides)
                    for _, _, ov in point:
                        overrides.update(ov)
                    cfg = load_scenario_config(sc, base, overrides)
                    mapping = to_mapping(cfg)
                    mapping['scenario'] = {
                        k: v for k, v in mapping['scenario'].items() if k != 'name'
                    }
                    same = json.dumps(mapping, sort_keys=True, default=str)
                    if same in seen:
                        continue
                    seen.add(same)
                    values = tuple((name, label) for name, label, _ in point)
                    dims = {
                        'scenario': scenario,
                        'sensors': sensors or sc.presets.get('sensors'),
                        'actuators': actuators or sc.presets.get('actuators'),
                        **dict(values),
                    }
                    out.append(
                        Variant(
                            variant_label(scenario, sensors, actuators, values),
                            dims,
                            cfg,
                            sc.description,
                        )
                    )
    return out


def scenario_config(spec: StudySpec, scenario: str) -> tuple[Config, str]:
    """The configuration of ``scenario`` with the spec's overrides, and its description."""
    res = resolve(spec.config, scenario, dict(spec.overrides))
    description = res.scenario.description if res.scenario is not None else ''
    return res.cfg, description


def study_runs(spec: StudySpec, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """``(factors (R, 7), seeds (R,))`` of every cell's runs (see :class:`StudySpec`)."""
    if spec.plants is not None:
        plants = draw_factors(spec.plants, spec.plant_spread, spec.plant_seed)
        return (
            np.repeat(plants, spec.seeds, axis=0),
            spec.first_seed + np.arange(spec.plants * spec.seeds),
        )
    return study_factors(spec, cfg), spec.first_seed + np.arange(spec.seeds)


def study_factors(spec: StudySpec, cfg: Config) -> np.ndarray:
    """``(N, 7)`` true-plant factors: the configuration's plant for every seed, or a draw."""
    if spec.plant_spread > 0.0:
        return draw_factors(spec.seeds, spec.plant_spread, spec.plant_seed)
    tf = cfg.plant.true_factors
    row = [getattr(tf, name) for name in FACTOR_NAMES]
    return np.tile(np.asarray(row, dtype=float), (spec.seeds, 1))


@dataclass
class StudyPlan:
    """Every cell of a study as its tasks: ``cells[(variant, mode)]`` lists task keys."""

    spec: StudySpec
    variants: list[Variant]
    factors: np.ndarray
    seeds: np.ndarray
    tasks: dict[str, Task]
    cells: dict[tuple[str, str], list[str]]

    @property
    def runs(self) -> int:
        return sum(t.runs for t in self.tasks.values())


def plan_study(spec: StudySpec) -> StudyPlan:
    """Resolve every variant and cut every cell into tasks; nothing runs.

    Raises
    ------
    ConfigError
        For a bad spec, scenario, preset, parameter or value.
    """
    spec.check()
    found = variants(spec)
    factors, seeds = study_runs(spec, found[0].cfg)
    source = source_digest()
    tasks: dict[str, Task] = {}
    cells: dict[tuple[str, str], list[str]] = {}
    for v in found:
        # Per variant its own factors when they come from its configuration (its implement
        # may differ, its perturbation factors do not); a drawn set is shared.
        f = factors if spec.plant_spread > 0.0 else study_factors(spec, v.cfg)
        for mode, period in spec.controllers:
            cfg = with_overrides(v.cfg, {'controller.mode': mode, 'controller.period_s': period})
            keys = []
            for part in chunks_of(seeds.size, spec.chunk):
                task = Task(cfg, f[part], seeds[part], spec.engine)
                key = task.key(source)
                tasks[key] = task
                keys.append(key)
            cells[(v.label, mode)] = keys
    return StudyPlan(spec, found, factors, seeds, tasks, cells)


def run_cell(
    cfg: Config,
    scenario: str,
    mode: str,
    period_s: float,
    factors: np.ndarray,
    seeds: np.ndarray,
    engine: str | None = None,
) -> Cell:
    """Run one cell in this process: ``cfg`` with the controller set, every seed at once."""
    cfg = with_overrides(cfg, {'controller.mode': mode, 'controller.period_s': period_s})
    return _cell(
        scenario,
        mode,
        period_s,
        {},
        run_task(Task(cfg, np.asarray(factors), np.asarray(seeds), engine)),
    )


def _cell(label: str, mode: str, period_s: float, dims: dict[str, Any], c: Chunk) -> Cell:
    return Cell(
        label,
        mode,
        period_s,
        c.seeds,
        c.diverged,
        c.divergence_t_s,
        c.messages,
        {name: c.metrics[name] for name in STUDY_METRICS},
        c.wall_time_s,
        dims=dims,
        cpu_time_s=c.cpu_time_s,
    )


def run_study(
    spec: StudySpec,
    client: Any = None,
    cells_dir: str | pathlib.Path | None = None,
    progress: Callable[[Progress], None] | None = None,
    plan: StudyPlan | None = None,
) -> StudyResult:
    """Run every cell of ``spec``: in this process (``client`` ``None``) or on the Dask
    cluster of ``client``; finished tasks are read from and written to ``cells_dir``.

    ``progress`` is called after every task (:class:`~.study_engine.Progress`).

    Raises
    ------
    ConfigError
        For a bad spec, scenario or override (before anything runs).
    TaskFailed, SchedulerError
        From :func:`~.study_engine.run_tasks` (the finished tasks are stored).
    """
    plan = plan or plan_study(spec)
    start = time.perf_counter()
    chunks, reused = run_tasks(plan.tasks, CellStore(cells_dir), client, progress)
    periods = dict(spec.controllers)
    cells: dict[tuple[str, str], Cell] = {}
    for v in plan.variants:
        for mode, _ in spec.controllers:
            parts = [chunks[k] for k in plan.cells[(v.label, mode)]]
            cells[(v.label, mode)] = _cell(v.label, mode, periods[mode], v.dims, concatenate(parts))
    _add_ratios(cells, spec)
    return StudyResult(
        spec,
        cells,
        {v.label: v.description for v in plan.variants},
        {v.label: v.cfg for v in plan.variants},
        plan.factors,
        time.perf_counter() - start,
        reused=reused,
        tasks=len(plan.tasks),
    )


def _add_ratios(cells: dict[tuple[str, str], Cell], spec: StudySpec) -> None:
    """The ratio to no correction of every cell whose variant has a ``none`` cell (the
    module docstring): the one definition every table of the studies uses."""
    modes = [m for m, _ in spec.controllers]
    if 'none' not in modes:
        return
    with np.errstate(divide='ignore', invalid='ignore'):
        for label in dict.fromkeys(v for v, _ in cells):
            ref = cells[(label, 'none')]
            for m in modes:
                c = cells[(label, m)]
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
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for (scenario, _), cell in result.cells.items():
        s = cell.summary()
        m = s['metrics']

        def q(
            name: str,
            which: str = 'median',
            scale: float = 1.0,
            fmt: str = '.2g',
            m: dict[str, Any] = m,
        ) -> str:
            st = m.get(name)
            return '—' if st is None else _fmt(st[which] * scale, fmt)

        ratio = s.get('ratio')
        ratio_s = (
            '—'
            if ratio is None or cell.mode == 'none'
            else f'{_fmt(ratio["median"])} / {_fmt(ratio["p95"])}'
        )
        lines.append(
            f'| {scenario} | {cell.label} '
            f'| {q("rms_e_y_mps")} / {q("rms_e_y_mps", "p95")} '
            f'| {q("rms_e_z_rps")} / {q("rms_e_z_rps", "p95")} '
            f'| {q("max_abs_e_z_rps", "p95")} | {ratio_s} | {s["verdict"]} '
            f'| {s["diverged"]}/{s["seeds"]} '
            f'| {q("max_abs_hitch_angle_rad", "worst", 180.0 / math.pi, ".3g")} '
            f'| {q("max_abs_off_tracking_m", "worst", 1.0, ".3g")} '
            f'| {q("peak_afs_angle_rad", "median", 180.0 / math.pi, ".2g")} '
            f'| {q("rms_yaw_moment_nm", "median", 1e-3, ".2g")} '
            f'| {q("saturated_tick_share", "median", 100.0, ".0f")} |'
        )
    return '\n'.join(lines)


def describe(result: StudyResult) -> str:
    """The settings of a study in one paragraph (for the table's caption)."""
    spec = result.spec
    n_plants = spec.plants or spec.seeds
    plants = (
        f'{n_plants} plants with every factor uniform in [{1 - spread:.2f}, '
        f'{1 + spread:.2f}] (seed {spec.plant_seed})'
        if (spread := spec.plant_spread) > 0
        else "the configuration's true plant"
    )
    ctrl = ', '.join(f'{m} at {p * 1e3:g} ms' for m, p in spec.controllers)
    last = spec.first_seed + spec.runs_per_cell - 1
    per = f'{spec.seeds} per plant, ' if spec.plants else ''
    grid = [f'{len(spec.scenarios)} scenarios']
    grid += [
        f'{len(x)} {kind} presets'
        for kind, x in (('sensor', spec.sensors), ('actuator', spec.actuators))
        if x != (None,)
    ]
    grid += [f'{len(values)} values of {name}' for name, values in spec.vary]
    return (
        f'{" × ".join(grid)} ({len(result.descriptions)} distinct variants) × '
        f'{len(spec.controllers)} controllers ({ctrl}) '
        f'on {spec.config}, noise seeds {spec.first_seed}–{last}'
        f' ({per}{spec.runs_per_cell} runs per cell), {plants}'
        + (f', overrides {dict(spec.overrides)}' if spec.overrides else '')
        + (f', engine {spec.engine}' if spec.engine else '')
        + f'; wall time {result.wall_time_s:.0f} s'
    )


def study_document(result: StudyResult) -> dict[str, Any]:
    """The JSON document: settings, every cell's summary and its per-run values (the timings
    are under ``wall_time_s`` keys only)."""
    spec = result.spec
    any_cell = next(iter(result.cells.values()))
    return json_safe(
        {
            'study': {
                'scenarios': list(spec.scenarios),
                'sensors': list(spec.sensors),
                'actuators': list(spec.actuators),
                'vary': {name: [label for label, _ in values] for name, values in spec.vary},
                'controllers': [{'mode': m, 'period_s': p} for m, p in spec.controllers],
                'seeds': [int(s) for s in any_cell.seeds],
                'plants': spec.plants,
                'plant_spread': spec.plant_spread,
                'plant_seed': spec.plant_seed,
                'config': spec.config,
                'overrides': dict(spec.overrides),
                'engine': spec.engine or 'default',
                'ratio': 'per run max(RMS e_y / RMS e_y(none), RMS e_z / RMS e_z(none)); '
                'a diverged run counts as infinite (null in JSON)',
                'wall_time_s': result.wall_time_s,
            },
            'factor_names': list(FACTOR_NAMES),
            'factors': result.factors.tolist(),
            'scenarios': {
                name: {'description': result.descriptions[name], 'config': to_mapping(cfg)}
                for name, cfg in result.configs.items()
            },
            'cells': [
                {
                    **cell.summary(),
                    'per_seed': {
                        'seed': [int(s) for s in cell.seeds],
                        'diverged': [bool(d) for d in cell.diverged],
                        'divergence_t_s': [float(v) for v in cell.divergence_t_s],
                        'message': cell.messages,
                        **{k: [float(x) for x in v] for k, v in cell.metrics.items()},
                        **{
                            k: [float(x) for x in v]
                            for k in ('ratio', 'ratio_y', 'ratio_z')
                            if (v := getattr(cell, k)) is not None
                        },
                    },
                }
                for cell in result.cells.values()
            ],
        }
    )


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
    return text[: i + len(begin)] + '\n' + table + '\n' + text[j:]
