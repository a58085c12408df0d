"""A closed-loop run as the analysis sees it: reading a CSV, a JSON summary or a bag, checking it.

A run is a set of named columns, the :data:`~..core.simulate.COLUMNS` (one row per control
tick, SI units), optionally with the run's configuration mapping (as
:func:`~..core.params.to_mapping` produces it) and metadata. It comes from the simulator's CSV
(``tractor-hosm simulate`` or ``tractor-hosm launch``), optionally with its JSON summary, or from
a recorded rosbag2 bag (:mod:`..bag.io`). Runs written before the conditions columns existed
(the paper's world) are completed with the values those columns have there.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..core.control import ESTIMATOR_MODES
from ..core.errors import ConfigError, ExitCode, InputError, TractorHosmError
from ..core.params import Config, from_mapping, load_config, to_mapping
from ..core.simulate import (
    COLUMNS,
    CONDITION_COLUMNS,
    ESTIMATE_COLUMNS,
    PAPER_COLUMNS,
    complete_columns,
)

CHI_COLUMNS = ('chi1_y', 'chi2_y', 'chi1_z', 'chi2_z')
BAG_SUFFIXES = ('.mcap',)
SUMMARY_KEYS = (
    'success',
    'message',
    'duration_s',
    'any_limit_saturated',
    'saturated_ticks',
    'wall_time_s',
    'real_time_factor',
)


class AnalysisError(TractorHosmError):
    """The analysis cannot be carried out (missing dependency, unwritable output)."""


class RunDataError(AnalysisError, InputError):
    """A run (CSV, JSON summary, bag) is missing, malformed or inconsistent (bad input)."""

    exit_code = ExitCode.USAGE


@dataclass
class Run:
    """One closed-loop run, whatever recorded it.

    Attributes
    ----------
    columns
        Named 1-D arrays of equal length, one entry per control tick, the names and SI units of
        :data:`core.simulate.COLUMNS`.
    config
        The run's configuration as a nested mapping (:func:`core.params.to_mapping` form), or
        ``None`` when it is not known.
    source
        Where the run was read from (a path), for messages and the report.
    info
        Metadata of the source (format, summary of the simulator, bag details); JSON-able.
    """

    columns: dict[str, np.ndarray]
    config: dict[str, Any] | None
    source: str
    info: dict[str, Any] = field(default_factory=dict)


# --- reading -------------------------------------------------------------------------------


def _expected_header() -> str:
    return ', '.join(PAPER_COLUMNS)


def read_run_csv(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], list[str]]:
    """Read and check a run CSV (the format of :func:`core.simulate.write_csv`).

    Returns the same arrays as :func:`core.simulate.read_csv` on a valid file, but refuses a
    malformed one with a message naming the file, the line and the column.

    Parameters
    ----------
    path
        CSV with a header row naming at least every column of :data:`PAPER_COLUMNS` (any
        order); the conditions columns are taken when present, further columns are ignored.

    Returns
    -------
    columns, ignored
        The arrays of :data:`COLUMNS` present (float64, one per data row) and the names of the
        columns that were ignored.

    Raises
    ------
    RunDataError
        If the file cannot be read, lacks a column, has a row of the wrong length, a value
        that is not a finite number, or no data rows.
    """
    p = pathlib.Path(path)
    try:
        fh = p.open(newline='', encoding='utf-8')
    except OSError as err:
        raise RunDataError(f'cannot read run {p}: {err.strerror}') from err
    rows: list[list[float]] = []
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
            missing = [c for c in PAPER_COLUMNS if c not in header]
            if missing:
                raise RunDataError(
                    f'{p}:1: not a tractor-hosm run CSV: missing column(s) '
                    f'{", ".join(missing)} (expected the header {_expected_header()})'
                )
            dup = sorted({h for h in header if header.count(h) > 1})
            if dup:
                raise RunDataError(f'{p}:1: column(s) {", ".join(dup)} appear more than once')
            n = len(header)
            for row in reader:
                if not row:
                    continue  # blank line
                line = reader.line_num
                if len(row) != n:
                    raise RunDataError(
                        f'{p}:{line}: {len(row)} values, the header has {n} '
                        '(truncated or malformed row)'
                    )
                values: list[float] = []
                for name, text in zip(header, row):
                    try:
                        v = float(text)
                    except ValueError:
                        raise RunDataError(
                            f'{p}:{line}: column {name}: {text.strip()!r} is not a number'
                        ) from None
                    if not math.isfinite(v):
                        raise RunDataError(
                            f'{p}:{line}: column {name}: value {text.strip()} is not finite'
                        )
                    values.append(v)
                rows.append(values)
        except StopIteration:
            raise RunDataError(
                f'{p}: empty file (expected the header {_expected_header()})'
            ) from None
        except UnicodeDecodeError as err:
            raise RunDataError(f'{p}: not a text CSV file ({err.reason})') from err
        except csv.Error as err:
            raise RunDataError(f'{p}:{reader.line_num}: malformed CSV ({err})') from err
    if not rows:
        raise RunDataError(f'{p}: header only, no data rows')
    data = np.array(rows, dtype=float)
    columns = {c: data[:, header.index(c)].copy() for c in COLUMNS if c in header}
    return columns, [h for h in header if h not in COLUMNS]


def check_columns(columns: Mapping[str, Any], source: str) -> dict[str, np.ndarray]:
    """Check a run's columns and return them as float arrays in :data:`COLUMNS` order.

    A run without the conditions columns (one from before they existed, in the paper's
    world) gets them as that world has them (:func:`~..core.simulate.complete_columns`, the
    speed from the recorded path).

    Raises
    ------
    RunDataError
        If a column is missing, the columns differ in length, a value is not finite, there are
        fewer than two ticks or time does not strictly increase.
    """
    missing = [c for c in PAPER_COLUMNS if c not in columns]
    if missing:
        raise RunDataError(f'{source}: missing column(s) {", ".join(missing)}')
    out: dict[str, np.ndarray] = {}
    for c in (c for c in COLUMNS if c in columns):
        try:
            a = np.asarray(columns[c], dtype=float)
        except (TypeError, ValueError) as err:
            raise RunDataError(f'{source}: column {c} is not numeric ({err})') from err
        if a.ndim != 1:
            raise RunDataError(f'{source}: column {c} has shape {a.shape}, expected 1-D')
        out[c] = a
    n = out['t_s'].size
    lengths = {c: a.size for c, a in out.items() if a.size != n}
    if lengths:
        raise RunDataError(
            f'{source}: columns differ in length: t_s has {n} values, '
            + ', '.join(f'{c} {k}' for c, k in lengths.items())
        )
    for c, a in out.items():
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise RunDataError(f'{source}: column {c} is not finite at tick {int(bad[0])}')
    if n < 2:
        raise RunDataError(f'{source}: {n} tick(s); at least 2 are needed')
    if any(c not in out for c in CONDITION_COLUMNS + ESTIMATE_COLUMNS):
        out = complete_columns(out, speed_from_path_mps(out))
        out = {c: out[c] for c in COLUMNS}
    dt = np.diff(out['t_s'])
    if np.any(dt <= 0.0):
        k = int(np.flatnonzero(dt <= 0.0)[0]) + 1
        raise RunDataError(
            f'{source}: t_s does not increase at tick {k} '
            f'({out["t_s"][k - 1]:g} s then {out["t_s"][k]:g} s)'
        )
    return out


def read_summary(path: str | pathlib.Path) -> dict[str, Any]:
    """Read the JSON summary of ``tractor-hosm simulate --json`` (or ``launch --json``).

    Raises
    ------
    RunDataError
        If the file cannot be read, is not JSON, is not an object or its ``config`` entry is
        not an object.
    """
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as err:
        raise RunDataError(f'cannot read summary {p}: {err.strerror}') from err
    except UnicodeDecodeError as err:
        raise RunDataError(f'{p}: not a text JSON file ({err.reason})') from err
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise RunDataError(f'{p}:{err.lineno}: not valid JSON: {err.msg}') from err
    if not isinstance(doc, dict):
        raise RunDataError(f'{p}: expected a JSON object (the simulator summary)')
    if 'config' in doc and not isinstance(doc['config'], dict):
        raise RunDataError(f'{p}: its "config" entry is not an object')
    return doc


def _read_bag(p: pathlib.Path) -> Run:
    try:
        from ..bag.io import read_columns
    except ModuleNotFoundError as err:
        if err.name != f'{__package__.rsplit(".", 1)[0]}.bag.io':
            raise AnalysisError(
                f'reading the bag {p} needs the Python module {err.name}; '
                "install the bag extra: pip install '.[bag]'"
            ) from err
        raise RunDataError(
            f'{p}: this installation cannot read rosbag2 bags (module '
            f'{err.name} is missing); export the run as CSV with '
            'tractor-hosm simulate --csv or tractor-hosm launch --csv'
        ) from err
    cols, config, meta = read_columns(p)
    meta = {k: v for k, v in meta.items() if k != 'topics'} | {
        'format': 'rosbag2 (mcap)',
        'topics': {t: v['count'] for t, v in meta['topics'].items()},
    }
    return Run(columns=cols, config=config, source=str(meta['path']), info=meta)


def load_run(
    path: str | pathlib.Path,
    summary_path: str | pathlib.Path | None = None,
    config_file: str | pathlib.Path | None = None,
) -> Run:
    """Load a run from a CSV file or a rosbag2 bag, with its configuration if known.

    Parameters
    ----------
    path
        A ``.csv`` file (simulator or launcher CSV), or a rosbag2 bag: a directory or an
        ``.mcap`` file (read by :func:`tractor_hosm_ros.bag_io.read_run`).
    summary_path
        JSON summary of the run. For a CSV, ``RUN.json`` next to ``RUN.csv`` is used when this
        is ``None`` and that file exists. Its ``config`` entry becomes the run's configuration
        unless the run already carries one.
    config_file
        A ROS 2 parameter file; when given, it is the run's configuration (it wins over the
        summary's and the bag's).

    Raises
    ------
    RunDataError
        If the run, the summary or the configuration is missing or malformed.
    ConfigError
        If ``config_file`` is not a valid configuration.
    """
    p = pathlib.Path(path)
    if not p.exists():
        raise RunDataError(f'run {p} does not exist')
    if p.is_dir() or p.suffix.lower() in BAG_SUFFIXES:
        run = _read_bag(p)
        run.info.setdefault('format', 'rosbag2')
    elif p.suffix.lower() == '.csv':
        columns, ignored = read_run_csv(p)
        run = Run(columns=columns, config=None, source=str(p), info={'format': 'csv'})
        if ignored:
            run.info['ignored_columns'] = ignored
        if summary_path is None and p.with_suffix('.json').is_file():
            summary_path = p.with_suffix('.json')
    else:
        raise RunDataError(
            f'{p}: unknown run format; expected a .csv file written by '
            'tractor-hosm simulate/launch, or a rosbag2 bag (a directory or '
            'an .mcap file)'
        )
    run.columns = check_columns(run.columns, run.source)
    if run.config is not None:
        run.info.setdefault('config_source', run.info.get('format', 'run'))
    if summary_path is not None:
        summary = read_summary(summary_path)
        run.info['summary_path'] = str(summary_path)
        # What the columns cannot tell: outcome, saturation count, wall time.
        run.info['summary'] = {k: v for k, v in summary.items() if k in SUMMARY_KEYS}
        if run.config is None and 'config' in summary:
            run.config = summary['config']
            run.info['config_source'] = str(summary_path)
    if config_file is not None:
        run.config = to_mapping(load_config(config_file))
        run.info['config_source'] = str(config_file)
    return run


def config_of(run: Run) -> Config | None:
    """The run's validated configuration record, or ``None`` if it is not known.

    Raises
    ------
    RunDataError
        If the configuration mapping does not describe a valid :class:`Config`.
    """
    if run.config is None:
        return None
    try:
        return from_mapping(Config, run.config)
    except ConfigError as err:
        where = run.info.get('config_source', run.source)
        raise RunDataError(f'configuration of {where}: {err}') from err


def speed_from_path_mps(cols: Mapping[str, np.ndarray]) -> float:
    """Longitudinal speed ``v_x`` recovered from the recorded pose (m/s).

    The CG moves at ``sqrt(v_x² + v_y²)`` (doc/model.md §2), so ``v_x`` is the median of
    ``sqrt(|ṗ|² − v_y²)`` with ``ṗ`` by finite differences of ``(x_m, y_m)``.
    """
    t = cols['t_s']
    speed2 = np.diff(cols['x_m']) ** 2 + np.diff(cols['y_m']) ** 2
    speed2 = speed2 / np.diff(t) ** 2
    v_y_mid = 0.5 * (cols['v_y_mps'][1:] + cols['v_y_mps'][:-1])
    return float(np.median(np.sqrt(np.maximum(speed2 - v_y_mid**2, 0.0))))


def has_estimator(run: Run, cfg: Config | None) -> bool:
    """Whether the run had the super-twisting estimator (``hosm`` mode).

    Known from the configuration when there is one; otherwise from the χ columns, which are
    identically zero in the modes without estimator.
    """
    if cfg is not None:
        return cfg.controller.mode in ESTIMATOR_MODES
    return any(bool(np.any(run.columns[c] != 0.0)) for c in CHI_COLUMNS)
