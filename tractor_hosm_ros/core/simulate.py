"""Offline closed-loop simulation: :class:`ClosedLoop` ticked over a scenario.

The result is a record of named columns (one row per control tick, SI units), a success flag
and message, and the summary metrics; CSV/JSON writers live here too. Plotting is elsewhere.
The row of a tick and the validity bounds are written once, for one run or a batch of runs
(:func:`row_of`, :func:`invalid`).
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import numpy as np

from .backend import SCALAR, Backend
from .control import ESTIMATOR_MODES
from .errors import DivergenceError
from .metrics import ESTIMATOR_METRICS, metrics_of_columns
from .params import Config, to_mapping
from .tick import ClosedLoop, TickRecord

PAPER_COLUMNS: tuple[str, ...] = (
    't_s',
    'steer_wheel_rad',
    'delta_d_rad',
    'delta_c_rad',
    'v_y_mps',
    'yaw_rate_rps',
    'implement_yaw_rate_rps',
    'hitch_angle_rad',
    'v_y_ref_mps',
    'yaw_rate_ref_rps',
    'afs_force_n',
    'yaw_moment_nm',
    'chi1_y',
    'chi2_y',
    'chi1_z',
    'chi2_z',
    'delta_y_true',
    'delta_z_true',
    'x_m',
    'y_m',
    'heading_rad',
)
"""The columns of the paper's world: true states, the controller's reference and commands."""

CONDITION_COLUMNS: tuple[str, ...] = (
    'v_x_mps',
    'v_x_meas_mps',
    'v_y_meas_mps',
    'yaw_rate_meas_rps',
    'implement_yaw_rate_meas_rps',
    'hitch_angle_meas_rad',
    'delta_d_meas_rad',
    'a_y_meas_mps2',
    'delta_c_applied_rad',
    'yaw_moment_applied_nm',
    'slope_rad',
    'mu_factor',
    'a_y_mps2',
    'v_y_ref_true_mps',
    'yaw_rate_ref_true_rps',
)
"""What the tractor measured and its actuators applied, the ground, and the ideal tractor of
the true inputs (doc/model.md §9). In the paper's world each measured or applied column
equals its true one."""

ESTIMATE_COLUMNS: tuple[str, ...] = ('v_y_est_mps', 'v_y_est_error_mps')
"""The lateral velocity the controller used — the observer's estimate in ``predictive`` mode,
the measurement otherwise — and its error against the truth (doc/model.md §11)."""

COLUMNS: tuple[str, ...] = PAPER_COLUMNS + CONDITION_COLUMNS + ESTIMATE_COLUMNS
"""One row per control tick (SI units)."""

STATE_NAMES = (
    'v_y_mps',
    'yaw_rate_rps',
    'implement_yaw_rate_rps',
    'hitch_angle_rad',
    'heading_rad',
    'x_m',
    'y_m',
)

# Beyond these the single-track, small-angle model is meaningless: the run has diverged.
MAX_ABS_V_Y_MPS = 50.0
MAX_ABS_YAW_RATE_RPS = 20.0
MAX_ABS_HITCH_RAD = math.pi / 2.0


def row_of(rec: TickRecord) -> tuple[Any, ...]:
    """The CSV row of one tick, in :data:`COLUMNS` order (floats, or ``(N,)`` arrays and
    shared floats for a batch)."""
    x, e, c, m, g = rec.x, rec.estimate, rec.command, rec.measured, rec.ground
    return (
        rec.t_s,
        rec.steer.steer_wheel_rad,
        rec.steer.road_wheel_rad,
        c.delta_c_rad,
        x[0],
        x[1],
        x[2],
        x[3],
        rec.r[0],
        rec.r[1],
        c.afs_force_n,
        c.yaw_moment_nm,
        e.chi1_y,
        e.chi2_y,
        e.chi1_z,
        e.chi2_z,
        rec.truth.delta_y,
        rec.truth.delta_z,
        x[5],
        x[6],
        x[4],
        rec.true_channels.tractor_v_x,
        m.tractor_v_x,
        m.tractor_v_y,
        m.tractor_yaw_rate,
        m.implement_yaw_rate,
        m.hitch_angle,
        m.road_wheel_angle,
        m.tractor_a_y,
        rec.applied[0],
        rec.applied[1],
        g.slope_rad,
        g.friction_factor,
        rec.true_channels.tractor_a_y,
        rec.r_true[0],
        rec.r_true[1],
        rec.used.v_y_mps,
        rec.used.v_y_mps - x[0],
    )


def complete_columns(
    cols: dict[str, np.ndarray], v_x_mps: float | None = None
) -> dict[str, np.ndarray]:
    """``cols`` with every :data:`CONDITION_COLUMNS` and :data:`ESTIMATE_COLUMNS` entry it
    lacks, as the paper's world has it (the estimate is the measurement): measured and
    applied values equal to the true ones, flat ground, friction factor 1,
    the ideal tractor of the true inputs equal to the controller's reference, ``v_x`` the
    given constant speed (NaN if unknown) and the lateral acceleration ``v̇_y + v_x ω_t`` by
    finite differences. For runs written before these columns existed."""
    out = dict(cols)
    t = cols['t_s']
    n = t.size
    vx = out.get('v_x_mps')
    if vx is None:
        vx = np.full(n, np.nan if v_x_mps is None else v_x_mps)
    same = {
        'v_x_mps': vx,
        'v_x_meas_mps': vx,
        'v_y_meas_mps': cols['v_y_mps'],
        'yaw_rate_meas_rps': cols['yaw_rate_rps'],
        'implement_yaw_rate_meas_rps': cols['implement_yaw_rate_rps'],
        'hitch_angle_meas_rad': cols['hitch_angle_rad'],
        'delta_d_meas_rad': cols['delta_d_rad'],
        'delta_c_applied_rad': cols['delta_c_rad'],
        'yaw_moment_applied_nm': cols['yaw_moment_nm'],
        'slope_rad': np.zeros(n),
        'mu_factor': np.ones(n),
        'v_y_ref_true_mps': cols['v_y_ref_mps'],
        'yaw_rate_ref_true_rps': cols['yaw_rate_ref_rps'],
    }
    if n > 1:
        a_y = np.gradient(cols['v_y_mps'], t) + vx * cols['yaw_rate_rps']
    else:
        a_y = np.full(n, np.nan)
    same['a_y_mps2'] = same['a_y_meas_mps2'] = a_y
    for name in CONDITION_COLUMNS:
        if name not in out:
            out[name] = np.asarray(same[name], dtype=float)
    if 'v_y_est_mps' not in out:
        out['v_y_est_mps'] = np.asarray(out['v_y_meas_mps'], dtype=float)
    if 'v_y_est_error_mps' not in out:
        out['v_y_est_error_mps'] = out['v_y_est_mps'] - cols['v_y_mps']
    return out


def invalid(x: tuple[Any, ...], values: tuple[Any, ...], xp: Backend = SCALAR) -> Any:
    """Whether a tick is outside the model's validity: a non-finite value in ``values`` (the
    row or the state), ``|v_y|`` beyond :data:`MAX_ABS_V_Y_MPS`, a yaw rate beyond
    :data:`MAX_ABS_YAW_RATE_RPS` or the hitch angle beyond :data:`MAX_ABS_HITCH_RAD`.

    A bool for one run, an ``(N,)`` mask for a batch.
    """
    # A finite sum means every value is finite (an inf or nan propagates); only when the sum
    # is not finite (or overflowed) are the values looked at one by one.
    bad = xp.logical_not(xp.isfinite(sum(values)))
    if xp.any(bad):
        bad = False
        for v in values:
            bad = bad | xp.logical_not(xp.isfinite(v))
    fabs = xp.fabs
    return (
        bad
        | (fabs(x[0]) > MAX_ABS_V_Y_MPS)
        | (fabs(x[1]) > MAX_ABS_YAW_RATE_RPS)
        | (fabs(x[2]) > MAX_ABS_YAW_RATE_RPS)
        | (fabs(x[3]) > MAX_ABS_HITCH_RAD)
    )


def validity_bounds() -> tuple[float, float, float]:
    """``(|v_y|, yaw rates, hitch angle)`` bounds of :func:`invalid`, as the kernels take
    them."""
    return MAX_ABS_V_Y_MPS, MAX_ABS_YAW_RATE_RPS, MAX_ABS_HITCH_RAD


def check_state(t_s: float, x: tuple[float, ...], row: tuple[float, ...] | None = None) -> None:
    """Raise :class:`DivergenceError` if the state (or a tick's row) is :func:`invalid`, with
    the reason."""
    values = row if row is not None else x
    if not invalid(x, values):
        return
    names = COLUMNS if row is not None else STATE_NAMES
    bad = [n for n, v in zip(names, values) if not math.isfinite(v)]
    if bad:
        raise DivergenceError(t_s, f'non-finite {", ".join(bad)}')
    if abs(x[0]) > MAX_ABS_V_Y_MPS:
        raise DivergenceError(t_s, f'|v_y| = {abs(x[0]):.3g} m/s > {MAX_ABS_V_Y_MPS:g}')
    if abs(x[1]) > MAX_ABS_YAW_RATE_RPS or abs(x[2]) > MAX_ABS_YAW_RATE_RPS:
        raise DivergenceError(t_s, f'yaw rate beyond {MAX_ABS_YAW_RATE_RPS:g} rad/s')
    raise DivergenceError(
        t_s, f'hitch angle {math.degrees(x[3]):.1f} deg beyond 90 deg (jackknife)'
    )


@dataclass
class SimResult:
    """Columns (one row per tick), outcome and metrics of one closed-loop run."""

    columns: dict[str, np.ndarray]
    success: bool
    message: str
    config: Config
    wall_time_s: float
    saturated_ticks: int
    metrics: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def n_ticks(cfg: Config) -> int:
    """Number of control ticks in the scenario: ticks at ``t_k = k h < duration``."""
    return int(round(cfg.scenario.duration_s / cfg.controller.period_s))


def simulate(
    cfg: Config,
    progress: Callable[[float], None] | None = None,
    *,
    engine: str = 'auto',
    keep_columns: bool = True,
    on_rows: Callable[[np.ndarray], None] | None = None,
) -> SimResult:
    """Run the closed loop of ``cfg`` over its scenario.

    Divergence does not raise: the run stops, ``success`` is ``False`` and ``message`` says
    when and why; the columns hold every tick up to that point.

    ``engine``: one of :data:`.engine.ENGINES` (``auto``: the compiled kernels where they
    cover the run, else the stage classes). ``on_rows``: called with each block of rows
    (``(ticks, 38)``, :data:`COLUMNS` order) as the run produces them, e.g. a CSV written in
    blocks (:class:`CsvWriter`). ``keep_columns=False``: keep no column (memory does not
    grow with the duration; the metrics come from running sums).
    """
    from .engine import choose

    chosen = choose(cfg, engine)
    if chosen != 'stages':
        return _simulate_kernels(cfg, chosen, progress, keep_columns, on_rows)
    loop = ClosedLoop(cfg)
    total = n_ticks(cfg)
    rows: list[tuple[float, ...]] = []
    saturated = 0
    success, message = True, 'completed'
    every = max(1, total // 20)
    start = time.perf_counter()
    sent = 0
    try:
        for k in range(total):
            rec = loop.tick()
            row = row_of(rec)
            check_state(rec.t_s, rec.x, row)
            rows.append(row)
            saturated += rec.command.saturated
            if progress is not None and k % every == 0:
                progress(k / total)
            if on_rows is not None and len(rows) - sent >= _BLOCK_ROWS:
                on_rows(np.array(rows[sent:], dtype=float))
                sent = len(rows)
    except DivergenceError as err:
        success, message = False, str(err)
    wall = time.perf_counter() - start
    data = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    if on_rows is not None and sent < data.shape[0]:
        on_rows(data[sent:])
    columns = {name: data[:, j] for j, name in enumerate(COLUMNS)}
    result = SimResult(columns, success, message, cfg, wall, saturated)
    result.metrics = metrics(result)
    if not keep_columns:
        result.columns = {name: data[:0, j] for j, name in enumerate(COLUMNS)}
    return result


_BLOCK_ROWS = 8192


def _simulate_kernels(
    cfg: Config,
    engine: str,
    progress: Callable[[float], None] | None,
    keep: bool,
    on_rows: Callable[[np.ndarray], None] | None,
) -> SimResult:
    """:func:`simulate` on the kernels of ``engine`` (:func:`.engine.run`)."""
    from . import kernels as K
    from .engine import accumulator, run

    kr = run(
        cfg, n_ticks(cfg), validity_bounds(), engine, keep=keep, on_rows=on_rows, progress=progress
    )
    success, message = True, 'completed'
    if kr.invalid_row is not None:
        row = tuple(float(v) for v in kr.invalid_row)
        x = (row[4], row[5], row[6], row[7], row[20], row[18], row[19])
        try:
            check_state(row[0], x, row)
        except DivergenceError as err:
            success, message = False, str(err)
    columns = {name: kr.rows[:, j] for j, name in enumerate(COLUMNS)}
    result = SimResult(columns, success, message, cfg, kr.wall_time_s, int(kr.acc[K.A_SAT]))
    acc = None if keep else accumulator(kr.acc)
    result.metrics = metrics(result, acc, kr.ticks)
    return result


def metrics(result: SimResult, sums: Any = None, ticks: int | None = None) -> dict[str, Any]:
    """Summary of a run: the JSON written by ``tractor-hosm simulate --json``.

    ``sums``: a :class:`.metrics.MetricAccumulator` of a run that kept no columns, with its
    number of ``ticks``."""
    cfg = result.config
    estimator = cfg.controller.mode in ESTIMATOR_MODES
    if sums is None:
        out = metrics_of_columns(result.columns, estimator)
        ticks = int(result.columns['t_s'].size)
    else:
        out = sums.metrics()
        if not estimator:
            for k in ESTIMATOR_METRICS:
                out[k] = None
    assert ticks is not None
    out.update(
        {
            'controller': cfg.controller.mode,
            'plant': cfg.plant.model,
            'plant_form': cfg.plant.form,
            'period_s': cfg.controller.period_s,
            'scenario': cfg.scenario.name,
            'duration_s': cfg.scenario.duration_s,
            'ticks': ticks,
            'success': result.success,
            'message': result.message,
            'any_limit_saturated': result.saturated_ticks > 0,
            'saturated_ticks': result.saturated_ticks,
            'wall_time_s': result.wall_time_s,
            'real_time_factor': (
                float(ticks * cfg.controller.period_s / result.wall_time_s)
                if result.wall_time_s > 0
                else None
            ),
        }
    )
    return out


class CsvWriter:
    """A CSV written in blocks of rows: the header, then each block as it comes
    (:meth:`write`); full float precision (``repr``: the values read back exactly).

    ``names``: the columns of the file; ``of``: the columns of the blocks given to
    :meth:`write` (default :data:`COLUMNS`, the rows of :func:`simulate`).
    """

    def __init__(
        self, path: str | pathlib.Path, names: Iterable[str] = COLUMNS, of: Iterable[str] = COLUMNS
    ) -> None:
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.names = list(names)
        of = list(of)
        self._index = None if self.names == of else [of.index(n) for n in self.names]
        self.rows = 0
        self._fh = self.path.open('w', newline='', encoding='utf-8')
        csv.writer(self._fh).writerow(self.names)

    def write(self, block: np.ndarray) -> None:
        """Append the rows of ``block`` (``(rows, len(of))``)."""
        data = np.asarray(block, dtype=float)
        if self._index is not None:
            data = data[:, self._index]
        join = ','.join
        self._fh.write(''.join(join(map(repr, r)) + '\r\n' for r in data.tolist()))
        self.rows += data.shape[0]

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> 'CsvWriter':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def write_csv(
    path: str | pathlib.Path, columns: dict[str, np.ndarray], names: Iterable[str] = COLUMNS
) -> pathlib.Path:
    """Write ``columns`` as CSV with a header row; full float precision (``repr``)."""
    names = list(names)
    data = np.column_stack([columns[n] for n in names]) if names else np.empty((0, 0))
    with CsvWriter(path, names, names) as w:
        for k0 in range(0, data.shape[0], _BLOCK_ROWS):
            w.write(data[k0 : k0 + _BLOCK_ROWS])
    return w.path


def read_csv(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` back into named columns."""
    p = pathlib.Path(path)
    with p.open(newline='', encoding='utf-8') as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(v) for v in row] for row in reader]
    data = np.array(rows, dtype=float).reshape(-1, len(header))
    return {n: data[:, j] for j, n in enumerate(header)}


def write_json(
    path: str | pathlib.Path, summary: dict[str, Any], cfg: Config | None = None
) -> pathlib.Path:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    doc = dict(summary)
    if cfg is not None:
        doc['config'] = to_mapping(cfg)
    p.write_text(json.dumps(doc, indent=2, sort_keys=False) + '\n', encoding='utf-8')
    return p
