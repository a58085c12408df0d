"""Monte Carlo robustness study: ``N`` true plants ticked together, vectorised across samples.

Each sample is a true tractor–implement whose seven parameters of doc/model.md §8 (``m_t``,
``m_i``, ``J_z,t``, ``J_z,i`` and the peak forces ``D`` of the front, rear and implement tires)
are the nominal values times the sample's factors; controller, estimator and reference model
always use the nominal values. One tick advances every sample at once with arrays of shape
``(N,)``; there is no Python loop over samples.

There is no second copy of the physics here: the batch is :class:`~.tick.ClosedLoop` with
``factors``, whose plant, estimator and control law run their one definition on arrays
(:mod:`.backend`); rows, validity bounds and metrics are those of :mod:`.simulate` and
:mod:`.metrics`. A sample therefore agrees with :func:`~.simulate.simulate` of the same
factors to round-off (``numpy``'s ``arctan``/``tan``/``arcsin`` may differ from ``math``'s in
the last bit).

Divergence is judged per sample and per tick with :func:`~.simulate.invalid`: a sample whose
row is non-finite or beyond the model's validity bounds is retired (its states are zeroed so
the others run on), counted, and its message recorded; its metrics are ``nan``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import numpy.typing as npt

from .backend import BATCH
from .control import ESTIMATOR_MODES
from .errors import ConfigError, DivergenceError
from .metrics import ESTIMATOR_METRICS, METRIC_UNITS as RUN_METRIC_UNITS, MetricAccumulator, Terms
from .params import Config, with_overrides
from .plant import FACTOR_NAMES, check_factors
from .simulate import COLUMNS, check_state, invalid, n_ticks, row_of, validity_bounds
from .tick import ClosedLoop, TickRecord

Vec = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]

__all__ = [
    'FACTOR_NAMES',
    'METRIC_UNITS',
    'BatchResult',
    'check_factors',
    'check_seeds',
    'draw_factors',
    'sample_config',
    'simulate_batch',
]


NUMPY_FROM_SAMPLES = 500
"""From this many samples on, ``engine='auto'`` runs the batch on the stage classes over
``(N,)`` arrays rather than the compiled kernels: numpy's vectorised sin/atan over the samples
cost less per plant-tick than the kernels' scalar ones once its fixed cost per tick (about
0.3 ms) is spread over enough samples (measured in doc/benchmarks.md: the kernels win 30x at
N = 10 and 3x at N = 100, numpy 1.3–2.7x at N = 1000–3000)."""


# --- sample draw ------------------------------------------------------------------------


def draw_factors(n_samples: int, spread: float, seed: int | None = None) -> Vec:
    """Draw true-plant factors, each uniform in ``[1 − spread, 1 + spread]``, independent.

    With ``spread = 0.10`` this is the Monte Carlo set of doc/model.md §8 (each factor in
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
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
        raise ConfigError(f'number of samples must be an integer >= 1, got {n_samples!r}')
    if (
        isinstance(spread, bool)
        or not isinstance(spread, (int, float))
        or not (math.isfinite(spread) and 0.0 <= spread < 1.0)
    ):
        raise ConfigError(
            f'spread must be a number in [0, 1) (a fraction: 0.10 = +-10 %), got {spread!r}'
        )
    rng = np.random.default_rng(seed)
    return rng.uniform(1.0 - spread, 1.0 + spread, size=(int(n_samples), len(FACTOR_NAMES)))


def sample_config(cfg: Config, factors_row: Any, seed: int | None = None) -> Config:
    """The single-run configuration of one sample: ``cfg`` with the true plant set to the
    nominal values times ``factors_row`` (``plant.model: factors``) and, if given, the
    sample's measurement-noise ``seed``."""
    row = check_factors(np.reshape(np.asarray(factors_row, dtype=float), (1, -1)))[0]
    overrides: dict[str, Any] = {'plant.model': 'factors'}
    overrides.update({f'plant.factors.{name}': float(v) for name, v in zip(FACTOR_NAMES, row)})
    if seed is not None:
        overrides['sensors.seed'] = int(seed)
    return with_overrides(cfg, overrides)


def check_seeds(seeds: Any, n: int) -> np.ndarray:
    """``n`` measurement-noise seeds as an int array (one seed broadcast to all samples).

    Raises
    ------
    ConfigError
        On a wrong count or a seed that is not an integer in ``[0, 2³¹)``.
    """
    arr = np.asarray(seeds)
    if arr.ndim == 0:
        arr = np.full(n, arr)
    if arr.shape != (n,):
        raise ConfigError(f'need one noise seed per sample ({n}), got shape {arr.shape}')
    if not np.issubdtype(arr.dtype, np.integer) or (arr < 0).any() or (arr >= 2**31).any():
        raise ConfigError(f'noise seeds must be integers in [0, 2^31), got {arr[:5]!r}...')
    return arr.astype(np.int64)


#: Per-sample metrics of a batch run, with their units: those of a single run
#: (:data:`.metrics.METRIC_UNITS`), plus the share of ticks with an active limit.
METRIC_UNITS: dict[str, str] = {**RUN_METRIC_UNITS, 'saturated_tick_share': ''}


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
        With ``record``: the recorded :data:`~.simulate.COLUMNS` entries as
        ``(recorded ticks, N)``, ``nan`` from a sample's divergence on; otherwise ``None``.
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
    seeds: npt.NDArray[np.int64] | None = None
    """Measurement-noise seed of each sample."""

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
            'samples': self.n_samples,
            'diverged': int(self.diverged.sum()),
            'diverged_share': float(self.diverged.mean()),
            'ticks_per_run': self.ticks,
            'wall_time_s': self.wall_time_s,
            'plant_runs_per_s': (
                self.n_samples / self.wall_time_s if self.wall_time_s > 0 else None
            ),
            'metrics': {},
        }
        for name, values in self.metrics.items():
            v = values[ok]
            v = v[np.isfinite(v)]
            out['metrics'][name] = (
                None
                if v.size == 0
                else {
                    'unit': METRIC_UNITS[name],
                    'median': float(np.median(v)),
                    'p95': float(np.percentile(v, 95.0)),
                    'worst': float(np.max(v)),
                }
            )
        return out


def simulate_batch(
    cfg: Config,
    factors: Any,
    *,
    seeds: Any = None,
    record: bool | Sequence[str] = False,
    record_every: int = 1,
    progress: Callable[[float], None] | None = None,
    engine: str = 'auto',
) -> BatchResult:
    """Run the closed loop of ``cfg`` for every true plant of ``factors`` at once.

    Parameters
    ----------
    cfg
        Scenario, controller, estimator and nominal vehicle; ``cfg.plant.model`` and
        ``cfg.plant.factors`` are ignored (each sample's true plant is the nominal vehicle
        times its row of ``factors``).
    factors
        ``(N, 7)`` factors, columns :data:`FACTOR_NAMES` (see :func:`draw_factors`).
    seeds
        Measurement-noise seed of each sample (``N`` ints, or one for all; default
        ``cfg.sensors.seed``): sample ``j`` measures what a single run with
        ``sensors.seed = seeds[j]`` measures (:func:`sample_config`).
    record
        ``True``: keep every column of every tick (memory ``38 × ticks × N`` floats: for
        tests and short runs); a sequence of :data:`~.simulate.COLUMNS` names: keep only
        those.
    record_every
        Keep every ``record_every``-th tick only (ticks ``0, m, 2m, …``).
    progress
        Called with the completed fraction about twenty times.
    engine
        One of :data:`.engine.ENGINES`: ``auto`` runs the compiled kernels (the single run's
        :func:`.kernels.advance` over the samples in parallel) where they cover the run and
        there are fewer than :data:`NUMPY_FROM_SAMPLES` samples, else the stage classes on
        ``(N,)`` arrays.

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
    from .engine import choose

    f = check_factors(factors)
    n = f.shape[0]
    seed_arr = check_seeds(cfg.sensors.seed if seeds is None else seeds, n)
    total = n_ticks(cfg)
    if record is True:
        kept: tuple[str, ...] = COLUMNS
    else:
        kept = tuple(record or ())
        unknown = [name for name in kept if name not in COLUMNS]
        if unknown:
            raise ConfigError(f'no column {unknown[0]!r} to record; known: {", ".join(COLUMNS)}')
    if record_every < 1:
        raise ConfigError(f'record_every must be an integer >= 1, got {record_every!r}')
    chosen = choose(cfg, engine)
    if engine == 'auto' and n >= NUMPY_FROM_SAMPLES:
        chosen = 'stages'  # numpy's vector math over many samples beats the scalar kernels
    if chosen != 'stages':
        return _batch_kernels(cfg, f, seed_arr, kept, record_every, progress, chosen, total)
    loop = ClosedLoop(cfg, f, seed_arr)
    acc = MetricAccumulator((n,))
    saturated = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    died_t = np.full(n, np.nan)
    messages = ['completed'] * n
    index = [COLUMNS.index(name) for name in kept]
    n_kept = -(-total // record_every)
    columns = {name: np.full((n_kept, n), np.nan) for name in kept} if kept else None
    every = max(1, total // 20)
    start = time.perf_counter()
    with np.errstate(all='ignore'):  # a diverging sample may overflow before it is retired
        for k in range(total):
            rec = loop.tick()
            values = row_of(rec)
            new = invalid(rec.x, values, BATCH) & alive
            if new.any():
                for j in np.flatnonzero(new):
                    messages[j] = _divergence_message(rec, values, int(j))
                alive &= ~new
                died_t[new] = rec.t_s
            if columns is not None and k % record_every == 0:
                for name, i in zip(kept, index):
                    columns[name][k // record_every] = np.where(alive, values[i], np.nan)
            c, e, truth = rec.command, rec.estimate, rec.truth
            acc.add_tick(
                rec.t_s,
                Terms(
                    rec.x[0] - rec.r_true[0],
                    rec.x[1] - rec.r_true[1],
                    c.delta_c_rad,
                    c.afs_force_n,
                    c.yaw_moment_nm,
                    rec.x[3],
                    truth.delta_y,
                    truth.delta_z,
                    e.chi2_y - truth.delta_y,
                    e.chi2_z - truth.delta_z,
                ),
            )
            saturated += c.saturated & alive
            if new.any():
                loop.retire(new)
            if progress is not None and k % every == 0:
                progress(k / total)
    wall = time.perf_counter() - start
    return _result(cfg, f, seed_arr, ~alive, died_t, messages, acc, saturated, total, wall, columns)


def _result(
    cfg: Config,
    f: Vec,
    seeds: np.ndarray,
    diverged: Mask,
    died_t: Vec,
    messages: list[str],
    acc: MetricAccumulator,
    saturated: np.ndarray,
    total: int,
    wall: float,
    columns: dict[str, np.ndarray] | None,
) -> BatchResult:
    n = f.shape[0]
    metrics = acc.metrics()
    if cfg.controller.mode not in ESTIMATOR_MODES:
        for name in ESTIMATOR_METRICS:
            metrics[name] = np.full(n, np.nan)
    metrics['saturated_tick_share'] = saturated / total if total else np.full(n, np.nan)
    for v in metrics.values():
        v[diverged] = np.nan
    return BatchResult(
        cfg, f, diverged, died_t, messages, metrics, saturated, total, wall, columns, seeds
    )


def _batch_kernels(
    cfg: Config,
    f: Vec,
    seeds: np.ndarray,
    kept: tuple[str, ...],
    record_every: int,
    progress: Callable[[float], None] | None,
    engine: str,
    total: int,
) -> BatchResult:
    """:func:`simulate_batch` on the kernels (:func:`.engine.run_batch`)."""
    from . import kernels as K
    from .engine import accumulator, run_batch

    kb = run_batch(
        cfg, f, total, validity_bounds(), engine, record=bool(kept), progress=progress, seeds=seeds
    )
    diverged = ~kb.alive
    died_t = np.where(diverged, kb.died * cfg.controller.period_s, np.nan)
    messages = ['completed'] * f.shape[0]
    for j in np.flatnonzero(diverged):
        row = tuple(float(v) for v in kb.invalid_rows[j])
        x = (row[4], row[5], row[6], row[7], row[20], row[18], row[19])
        try:
            check_state(row[0], x, row)
            messages[j] = str(DivergenceError(row[0], 'beyond the validity bounds'))
        except DivergenceError as err:
            messages[j] = str(err)
    columns = None
    if kept:
        assert kb.columns is not None
        columns = {
            name: np.ascontiguousarray(kb.columns[:, ::record_every, COLUMNS.index(name)].T)
            for name in kept
        }
    saturated = kb.accs[:, K.A_SAT].astype(np.int64)
    return _result(
        cfg,
        f,
        seeds,
        diverged,
        died_t,
        messages,
        accumulator(kb.accs),
        saturated,
        total,
        kb.wall_time_s,
        columns,
    )


def _divergence_message(rec: TickRecord, values: tuple[Any, ...], j: int) -> str:
    """The message :func:`~.simulate.check_state` gives for sample ``j`` of this tick."""
    row = tuple(float(v[j]) if np.ndim(v) else float(v) for v in values)
    x = tuple(float(a[j]) for a in rec.x)
    try:
        check_state(rec.t_s, x, row)
    except DivergenceError as err:
        return str(err)
    return str(DivergenceError(rec.t_s, 'beyond the validity bounds'))
