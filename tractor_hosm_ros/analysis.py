"""Analysis of a closed-loop run: metrics, the paper's Figures 3–9, a field view, a report page.

A run is a set of named columns, exactly :data:`core.simulate.COLUMNS` (one row per control
tick, SI units), optionally with the run's configuration mapping (as
:func:`core.params.to_mapping` produces it) and metadata. It comes from the simulator's CSV
(``tractor-hosm simulate`` or ``tractor-hosm launch``), optionally with its JSON summary, or from
a recorded rosbag2 bag (through :mod:`tractor_hosm_ros.bag_io`).

:func:`analyze` writes into one directory:

- ``metrics.json``: :func:`core.simulate.metrics_of_columns` of the columns plus a ``run`` entry
  describing where the run came from;
- the figures of the paper (Acosta Lúa et al. 2024, Figures 3–9) as PNG, and a field view of
  the tractor and implement paths;
- ``report.md`` and/or ``report.html``: all figures (by relative path), the metrics table and
  the run's configuration.

Plots are in degrees and deg/s for angles and yaw rates (what a person reads), SI otherwise;
matplotlib is imported only when figures are drawn, and always renders with the Agg canvas (no
display, no global pyplot state). This module imports no ROS.
"""

from __future__ import annotations

import csv
import html
import importlib
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from .core.errors import ConfigError, TractorHosmError
from .core.params import Config, flatten, from_mapping, load_config, parameter_specs, to_mapping
from .core.simulate import COLUMNS, metrics_of_columns

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

RAD2DEG = 180.0 / math.pi
CHI_COLUMNS = ('chi1_y', 'chi2_y', 'chi1_z', 'chi2_z')
BAG_SUFFIXES = ('.mcap',)
SUMMARY_KEYS = ('success', 'message', 'duration_s', 'any_limit_saturated', 'saturated_ticks',
                'wall_time_s', 'real_time_factor')


class AnalysisError(TractorHosmError):
    """The analysis cannot be carried out (missing dependency, unwritable output)."""


class RunDataError(AnalysisError, ValueError):
    """A run (CSV, JSON summary, bag) is missing, malformed or inconsistent."""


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
    return ', '.join(COLUMNS)


def read_run_csv(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], list[str]]:
    """Read and check a run CSV (the format of :func:`core.simulate.write_csv`).

    Returns the same arrays as :func:`core.simulate.read_csv` on a valid file, but refuses a
    malformed one with a message naming the file, the line and the column.

    Parameters
    ----------
    path
        CSV with a header row naming at least every column of :data:`COLUMNS` (any order);
        further columns are ignored.

    Returns
    -------
    columns, ignored
        The :data:`COLUMNS` arrays (float64, one entry per data row) and the names of the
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
            missing = [c for c in COLUMNS if c not in header]
            if missing:
                raise RunDataError(
                    f'{p}:1: not a tractor-hosm run CSV: missing column(s) '
                    f'{", ".join(missing)} (expected the header {_expected_header()})')
            dup = sorted({h for h in header if header.count(h) > 1})
            if dup:
                raise RunDataError(f'{p}:1: column(s) {", ".join(dup)} appear more than once')
            n = len(header)
            for row in reader:
                if not row:
                    continue  # blank line
                line = reader.line_num
                if len(row) != n:
                    raise RunDataError(f'{p}:{line}: {len(row)} values, the header has {n} '
                                       '(truncated or malformed row)')
                values: list[float] = []
                for name, text in zip(header, row):
                    try:
                        v = float(text)
                    except ValueError:
                        raise RunDataError(f'{p}:{line}: column {name}: {text.strip()!r} is '
                                           'not a number') from None
                    if not math.isfinite(v):
                        raise RunDataError(f'{p}:{line}: column {name}: value {text.strip()} '
                                           'is not finite')
                    values.append(v)
                rows.append(values)
        except StopIteration:
            raise RunDataError(f'{p}: empty file (expected the header '
                               f'{_expected_header()})') from None
        except UnicodeDecodeError as err:
            raise RunDataError(f'{p}: not a text CSV file ({err.reason})') from err
        except csv.Error as err:
            raise RunDataError(f'{p}:{reader.line_num}: malformed CSV ({err})') from err
    if not rows:
        raise RunDataError(f'{p}: header only, no data rows')
    data = np.array(rows, dtype=float)
    columns = {c: data[:, header.index(c)].copy() for c in COLUMNS}
    return columns, [h for h in header if h not in COLUMNS]


def check_columns(columns: Mapping[str, Any], source: str) -> dict[str, np.ndarray]:
    """Check a run's columns and return them as float arrays in :data:`COLUMNS` order.

    Raises
    ------
    RunDataError
        If a column is missing, the columns differ in length, a value is not finite, there are
        fewer than two ticks or time does not strictly increase.
    """
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise RunDataError(f'{source}: missing column(s) {", ".join(missing)}')
    out: dict[str, np.ndarray] = {}
    for c in COLUMNS:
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
        raise RunDataError(f'{source}: columns differ in length: t_s has {n} values, '
                           + ', '.join(f'{c} {k}' for c, k in lengths.items()))
    for c, a in out.items():
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise RunDataError(f'{source}: column {c} is not finite at tick {int(bad[0])}')
    if n < 2:
        raise RunDataError(f'{source}: {n} tick(s); at least 2 are needed')
    dt = np.diff(out['t_s'])
    if np.any(dt <= 0.0):
        k = int(np.flatnonzero(dt <= 0.0)[0]) + 1
        raise RunDataError(f'{source}: t_s does not increase at tick {k} '
                           f'({out["t_s"][k - 1]:g} s then {out["t_s"][k]:g} s)')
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
    try:  # bag_io imports Run from here, so it is imported only when a bag is read
        bag_io = importlib.import_module(f'{__package__}.bag_io')
    except ModuleNotFoundError as err:
        if err.name != f'{__package__}.bag_io':
            raise AnalysisError(f'reading the bag {p} needs the Python module {err.name}; '
                                "install the bag extra: pip install '.[bag]'") from err
        raise RunDataError(f'{p}: this installation cannot read rosbag2 bags (module '
                           f'{__package__}.bag_io is missing); export the run as CSV with '
                           'tractor-hosm simulate --csv or tractor-hosm launch --csv') from err
    run = bag_io.read_run(p)
    if not isinstance(run, Run):
        raise RunDataError(f'{p}: the bag reader returned {type(run).__name__}, not a Run')
    return run


def load_run(path: str | pathlib.Path, summary_path: str | pathlib.Path | None = None,
             config_file: str | pathlib.Path | None = None) -> Run:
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
        raise RunDataError(f'{p}: unknown run format; expected a .csv file written by '
                           'tractor-hosm simulate/launch, or a rosbag2 bag (a directory or '
                           'an .mcap file)')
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


# --- derived quantities ----------------------------------------------------------------------


def has_estimator(run: Run, cfg: Config | None) -> bool:
    """Whether the run had the super-twisting estimator (``hosm`` mode).

    Known from the configuration when there is one; otherwise from the χ columns, which are
    identically zero in the modes without estimator.
    """
    if cfg is not None:
        return cfg.controller.mode == 'hosm'
    return any(bool(np.any(run.columns[c] != 0.0)) for c in CHI_COLUMNS)


def speed_from_path_mps(cols: Mapping[str, np.ndarray]) -> float:
    """Longitudinal speed ``v_x`` recovered from the recorded pose (m/s).

    The CG moves at ``sqrt(v_x² + v_y²)`` (MODEL §2), so ``v_x`` is the median of
    ``sqrt(|ṗ|² − v_y²)`` with ``ṗ`` by finite differences of ``(x_m, y_m)``.
    """
    t = cols['t_s']
    speed2 = np.diff(cols['x_m']) ** 2 + np.diff(cols['y_m']) ** 2
    speed2 = speed2 / np.diff(t) ** 2
    v_y_mid = 0.5 * (cols['v_y_mps'][1:] + cols['v_y_mps'][:-1])
    return float(np.median(np.sqrt(np.maximum(speed2 - v_y_mid ** 2, 0.0))))


@dataclass(frozen=True)
class VehicleGeometry:
    """Planar points of the tractor and the implement over a run (m, rad), MODEL §2.

    The tractor's pose ``(x_m, y_m, heading_rad)`` is its CG; the front and rear axles are
    ``l_f,t`` ahead and ``l_r,t`` behind it, the hitch ``l_p`` behind it, all along the
    tractor heading ``ψ_t``. The implement's heading is ``ψ_i = ψ_t − θ``; its CG is ``l_f,i``
    and its axle ``l_f,i + l_r,i`` behind the hitch along ``ψ_i``.
    """

    heading_rad: np.ndarray
    implement_heading_rad: np.ndarray
    cg: np.ndarray             # (n, 2)
    front_axle: np.ndarray     # (n, 2)
    rear_axle: np.ndarray      # (n, 2)
    hitch: np.ndarray          # (n, 2)
    implement_cg: np.ndarray   # (n, 2)
    implement_axle: np.ndarray  # (n, 2)


def vehicle_geometry(cols: Mapping[str, np.ndarray], cfg: Config) -> VehicleGeometry:
    """Tractor axles, hitch and implement positions from the pose and the hitch angle."""
    v = cfg.vehicle
    psi = cols['heading_rad']
    psi_i = psi - cols['hitch_angle_rad']
    u_t = np.column_stack([np.cos(psi), np.sin(psi)])
    u_i = np.column_stack([np.cos(psi_i), np.sin(psi_i)])
    cg = np.column_stack([cols['x_m'], cols['y_m']])
    hitch = cg - v.l_p_m * u_t
    return VehicleGeometry(
        heading_rad=psi, implement_heading_rad=psi_i, cg=cg,
        front_axle=cg + v.l_f_t_m * u_t, rear_axle=cg - v.l_r_t_m * u_t, hitch=hitch,
        implement_cg=hitch - v.l_f_i_m * u_i,
        implement_axle=hitch - (v.l_f_i_m + v.l_r_i_m) * u_i)


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def ideal_path(cols: Mapping[str, np.ndarray], v_x_mps: float) -> np.ndarray:
    """Path of the ideal (reference) tractor's CG, ``(n, 2)`` in m.

    Integrates ``ψ̇ = ω_ref``, ``Ẋ = v_x cos ψ − v_y,ref sin ψ``, ``Ẏ = v_x sin ψ + v_y,ref cos ψ``
    (trapezoidal rule on the tick grid) from the run's initial pose.
    """
    t = cols['t_s']
    psi = cols['heading_rad'][0] + _cumtrapz(cols['yaw_rate_ref_rps'], t)
    vy = cols['v_y_ref_mps']
    x = cols['x_m'][0] + _cumtrapz(v_x_mps * np.cos(psi) - vy * np.sin(psi), t)
    y = cols['y_m'][0] + _cumtrapz(v_x_mps * np.sin(psi) + vy * np.cos(psi), t)
    return np.column_stack([x, y])


def lateral_offset_m(path: np.ndarray, points: np.ndarray, lag_m: float = 0.0) -> np.ndarray:
    """Signed distance (m, positive to the left of travel) of each point from a path.

    Parameters
    ----------
    path
        ``(n, 2)`` polyline in travel order (a run's path: distinct consecutive points).
    points
        ``(n, 2)`` points, ``points[k]`` recorded at the same tick as ``path[k]``.
    lag_m
        How far (m of arclength) ``points[k]`` is expected behind ``path[k]``: the start of
        the search for its foot on the path (e.g. the hitch-to-axle distance for an implement).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` offsets. The foot of each point is found by Newton iterations on the arclength
        (the path is extended straight beyond its ends), so curvature radii much larger than
        the offsets are assumed, as on a field.
    """
    ds_all = np.hypot(*np.diff(path, axis=0).T)
    s_all = np.concatenate([[0.0], np.cumsum(ds_all)])  # arclength at each tick
    keep = np.concatenate([[True], ds_all > 1e-12])     # interpolation needs increasing s
    s, xy = s_all[keep], path[keep]
    if s.size < 2:
        raise RunDataError('the path does not move: no lateral offset can be computed')
    seg = np.diff(xy, axis=0)
    s_mid = 0.5 * (s[1:] + s[:-1])
    phi_mid = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))

    def foot(sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi = np.interp(sq, s_mid, phi_mid)
        before, after = np.minimum(sq, 0.0), np.maximum(sq - s[-1], 0.0)
        x = (np.interp(sq, s, xy[:, 0]) + before * math.cos(phi_mid[0])
             + after * math.cos(phi_mid[-1]))
        y = (np.interp(sq, s, xy[:, 1]) + before * math.sin(phi_mid[0])
             + after * math.sin(phi_mid[-1]))
        return np.column_stack([x, y]), phi

    s_q = s_all - lag_m
    for _ in range(6):  # Newton on the arclength of the foot point
        p, phi = foot(s_q)
        d = points - p
        s_q = s_q + d[:, 0] * np.cos(phi) + d[:, 1] * np.sin(phi)
    p, phi = foot(s_q)
    d = points - p
    return -d[:, 0] * np.sin(phi) + d[:, 1] * np.cos(phi)


# --- metrics -------------------------------------------------------------------------------

# (label, SI unit) of each metric of core.simulate.metrics_of_columns, for the report.
METRIC_LABELS: dict[str, tuple[str, str]] = {
    'rms_e_y_mps': ('RMS lateral-velocity error e_y', 'm/s'),
    'max_abs_e_y_mps': ('max |e_y|', 'm/s'),
    'rms_e_z_rps': ('RMS yaw-rate error e_z', 'rad/s'),
    'max_abs_e_z_rps': ('max |e_z|', 'rad/s'),
    'peak_afs_angle_rad': ('peak AFS corrective angle |δ_c|', 'rad'),
    'peak_afs_force_n': ('peak AFS lateral force |Δ_f|', 'N'),
    'peak_yaw_moment_nm': ('peak RTV yaw moment |M_z|', 'N m'),
    'rms_delta_y_true_after_1s': ('RMS lumped uncertainty δ_y (t ≥ 1 s)', 'm/s²'),
    'rms_delta_z_true_after_1s': ('RMS lumped uncertainty δ_z (t ≥ 1 s)', 'rad/s²'),
    'rms_chi2_minus_delta_y_after_1s': ('RMS estimation error χ₂,y − δ_y (t ≥ 1 s)', 'm/s²'),
    'rms_chi2_minus_delta_z_after_1s': ('RMS estimation error χ₂,z − δ_z (t ≥ 1 s)', 'rad/s²'),
}
_DEGREE_UNITS = {'rad': 'deg', 'rad/s': 'deg/s', 'rad/s²': 'deg/s²'}


def _json_safe(value: Any) -> Any:
    """JSON-able copy: non-finite floats become ``None`` (JSON has no NaN), other objects
    their ``str``; containers recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    if value is None or isinstance(value, (str, int, float)):
        return value
    return str(value)  # paths and other metadata of a bag reader


def run_info(run: Run, cfg: Config | None, estimator: bool) -> dict[str, Any]:
    """Description of a run for ``metrics.json`` and the report (JSON-able)."""
    t = run.columns['t_s']
    info: dict[str, Any] = {
        'source': run.source, 'format': run.info.get('format'),
        'ticks': int(t.size), 't_first_s': float(t[0]), 't_last_s': float(t[-1]),
        'period_s': float(np.median(np.diff(t))), 'estimator': estimator,
        'config_source': run.info.get('config_source'),
    }
    if cfg is not None:
        info.update({'controller': cfg.controller.mode, 'plant': cfg.plant.model,
                     'plant_form': cfg.plant.form, 'maneuver': cfg.maneuver.kind,
                     'v_x_kmh': cfg.scenario.v_x_kmh,
                     'configured_period_s': cfg.controller.period_s})
    else:
        info.update({'controller': None, 'plant': None, 'plant_form': None, 'maneuver': None,
                     'v_x_kmh': speed_from_path_mps(run.columns) * 3.6,
                     'v_x_from': 'recorded path'})
    for key, value in run.info.items():
        if key not in ('format', 'config_source'):
            info.setdefault(key, value)
    return _json_safe(info)


def run_metrics(run: Run, cfg: Config | None = None) -> dict[str, Any]:
    """Metrics of a run: :func:`core.simulate.metrics_of_columns` plus ``run`` (its info).

    The estimator metrics are computed when the run had the estimator (:func:`has_estimator`)
    and are ``None`` otherwise; non-finite values (e.g. nothing after 1 s) become ``None``.
    """
    cfg = cfg if cfg is not None else config_of(run)
    estimator = has_estimator(run, cfg)
    out = _json_safe(metrics_of_columns(run.columns, estimator))
    out['run'] = run_info(run, cfg, estimator)
    return out


# --- figure specifications ----------------------------------------------------------------


@dataclass(frozen=True)
class FigureSpec:
    """One figure file: its name, the paper's figure it reproduces and its caption."""

    name: str
    label: str
    title: str
    caption: str
    needs_estimator: bool = False

    @property
    def filename(self) -> str:
        return f'{self.name}.png'


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec('fig3_steering', 'Figure 3', 'Steering angle',
               "(a) The driver's road-wheel angle δ_d (left axis) and the steering-wheel "
               'angle it comes from (right axis, δ_d × steering ratio), with the front '
               'road-wheel angle actually applied, δ_f = δ_d + δ_c; (b) the AFS corrective '
               'angle δ_c. Degrees.'),
    FigureSpec('fig4_lateral_velocity', 'Figure 4', 'Tractor lateral velocity',
               '(a) Lateral velocity v_y of the tractor CG (solid) and the ideal-tractor '
               'reference v_y,ref (dashed), m/s; (b) tracking error e_y = v_y − v_y,ref on '
               'its own scale.'),
    FigureSpec('fig5_yaw_rate', 'Figure 5', 'Tractor yaw rate',
               '(a) Yaw rate ω_t of the tractor (solid) and the ideal-tractor reference ω_ref '
               '(dashed), deg/s; (b) tracking error e_z = ω_t − ω_ref on its own scale.'),
    FigureSpec('fig6_actuators', 'Figure 6', 'AFS and RTV actions',
               '(a) AFS corrective steer angle δ_c (deg); (b) the AFS lateral-force increment '
               'Δ_f the control law asks for (N); (c) RTV yaw moment M_z (N m). Actuator '
               'limits are drawn (dotted) when a signal comes within half of them.'),
    FigureSpec('fig7_implement', 'Figure 7', 'Implement yaw rate and hitch angle',
               '(a) Yaw rate ω_i of the implement, with the tractor yaw rate ω_t for '
               'comparison, deg/s; (b) their difference θ̇ = ω_t − ω_i, deg/s; (c) the hitch '
               '(articulation) angle θ = ψ_t − ψ_i, deg.'),
    FigureSpec('fig8_estimator_lateral', 'Figure 8', 'Estimator, lateral channel',
               '(a) Tracking error e_y (solid) and its estimate χ₁,y (dashed), m/s; (b) the '
               'true lumped uncertainty δ_y (solid) and its estimate χ₂,y (dashed), m/s²; '
               '(c) error χ₁,y − e_y; (d) error χ₂,y − δ_y, each on its own scale.',
               needs_estimator=True),
    FigureSpec('fig9_estimator_yaw', 'Figure 9', 'Estimator, yaw channel',
               '(a) Tracking error e_z (solid) and its estimate χ₁,z (dashed), deg/s; (b) the '
               'true lumped uncertainty δ_z (solid) and its estimate χ₂,z (dashed), deg/s²; '
               '(c) error χ₁,z − e_z; (d) error χ₂,z − δ_z, each on its own scale.',
               needs_estimator=True),
    FigureSpec('field_view', 'Field view', 'Tractor and implement paths',
               '(a) Paths in the field frame (equal scale, m): tractor CG (solid), the ideal '
               "tractor's CG integrated from v_y,ref and ω_ref from the same start (dashed), "
               'and the implement axle, placed from the tractor pose, the hitch angle θ and '
               'the lengths l_p, l_f,i, l_r,i. Outlines at round times show the tractor (front '
               'to rear axle, with an arrow along its heading), the hitch point and the '
               'implement on its drawbar; their widths are for illustration only. (b) '
               "Off-tracking: the implement axle's lateral offset from the tractor CG's path "
               "(positive to the left, i.e. inside a left turn); (c) the tractor CG's lateral "
               "offset from the ideal tractor's path, the tracking error seen on the ground."),
)

# --- plotting building blocks ---------------------------------------------------------------

STYLE: dict[str, dict[str, Any]] = {
    'actual': {'color': 'black', 'linestyle': '-', 'linewidth': 1.6},
    'reference': {'color': '#d62728', 'linestyle': (0, (5, 2.5)), 'linewidth': 1.6},
    'estimate': {'color': '#1f77b4', 'linestyle': (0, (5, 2.5)), 'linewidth': 1.6},
    'error': {'color': '#7b3294', 'linestyle': '-', 'linewidth': 1.2},
    'applied': {'color': '#2a9d8f', 'linestyle': '-', 'linewidth': 1.2},
    'context': {'color': '0.6', 'linestyle': '-', 'linewidth': 1.3},
    'implement': {'color': '#e07b00', 'linestyle': '-', 'linewidth': 1.6},
}
RC_PARAMS: dict[str, Any] = {
    'font.size': 11, 'axes.titlesize': 11.5, 'axes.labelsize': 11, 'legend.fontsize': 10,
    'xtick.labelsize': 10, 'ytick.labelsize': 10, 'figure.titlesize': 13,
    'axes.grid': True, 'grid.alpha': 0.35, 'grid.linewidth': 0.6,
    'axes.spines.top': False, 'axes.spines.right': False, 'axes.titlelocation': 'left',
    'legend.frameon': False, 'axes.formatter.useoffset': False, 'axes.formatter.use_mathtext': True,
}
_SI_PREFIXES = {-9: 'n', -6: 'µ', -3: 'm', 3: 'k', 6: 'M'}
_PREFIXABLE_UNITS = ('m', 'm/s', 'm/s²', 'N', 'N m', 'rad/s', 'rad/s²')
_SUPERSCRIPT = str.maketrans('-0123456789', '⁻⁰¹²³⁴⁵⁶⁷⁸⁹')


# Actuator commands below these are floating-point round-off of a zero command (the AFS
# inversion of a zero force increment gives ~1e-19 rad): plotted unscaled, as zero.
ROUND_OFF: dict[str, float] = {'deg': 1e-9, 'N': 1e-6, 'N m': 1e-6}


def is_round_off(arrays: Iterable[np.ndarray], unit: str) -> bool:
    """Whether every value is below the round-off level :data:`ROUND_OFF` of ``unit``."""
    floor = ROUND_OFF.get(unit)
    return floor is not None and all(float(np.max(np.abs(a))) < floor for a in arrays if a.size)


def scaled_unit(arrays: Iterable[np.ndarray], unit: str) -> tuple[float, str]:
    """Factor and unit label that bring the peak of ``arrays`` into [0.01, 10 000).

    SI units get a prefix (µm/s, kN m); others a power of ten (10⁻³ deg/s). Signals already
    in range, identically zero or at round-off level (:data:`ROUND_OFF`) keep their unit.
    """
    arrays = list(arrays)
    peaks = [float(np.max(np.abs(a))) for a in arrays if a.size]
    peak = max(peaks) if peaks else 0.0
    if not math.isfinite(peak) or peak == 0.0 or 1e-2 <= peak < 1e4 \
            or is_round_off(arrays, unit):
        return 1.0, unit
    exp = 3 * math.floor(math.log10(peak) / 3)
    if unit in _PREFIXABLE_UNITS and exp in _SI_PREFIXES:
        return 10.0 ** -exp, _SI_PREFIXES[exp] + unit
    return 10.0 ** -exp, f'10{str(exp).translate(_SUPERSCRIPT)} {unit}'


def _load_matplotlib() -> Any:
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
        from matplotlib.figure import Figure  # noqa: F401
    except ModuleNotFoundError as err:
        raise AnalysisError("figures need matplotlib: pip install '.[plot]' "
                            f'(missing module {err.name})') from err
    return matplotlib


@dataclass
class _Context:
    """What every figure needs: the columns, the configuration and the run's label."""

    cols: dict[str, np.ndarray]
    cfg: Config | None
    run_label: str
    v_x_mps: float
    events_s: list[float]

    @property
    def t(self) -> np.ndarray:
        return self.cols['t_s']


def _context(run: Run, cfg: Config | None) -> _Context:
    if cfg is not None:
        v_x = cfg.scenario.v_x_mps
        mode = {'none': 'open loop', 'pi': 'PI law (no estimator)', 'hosm': 'HOSM law',
                'sampled': 'sampled-data law'}[cfg.controller.mode]
        label = (f'{mode} at {cfg.controller.period_s * 1e3:g} ms, {cfg.plant.model} plant, '
                 f'v_x = {cfg.scenario.v_x_kmh:g} km/h')
        m = cfg.maneuver
        events = {'double_step': [m.t_start_s, m.t_reverse_s, m.t_end_s],
                  'step': [m.t_start_s], 'ramp': [m.t_start_s],
                  'sine': [m.t_start_s, m.t_end_s], 'chirp': [m.t_start_s, m.t_end_s]
                  }.get(m.kind, [])
    else:
        v_x = speed_from_path_mps(run.columns)
        label = (f'{pathlib.Path(run.source).name}, configuration unknown, '
                 f'v_x ≈ {v_x * 3.6:.3g} km/h (from the path)')
        events = []
    t = run.columns['t_s']
    events = [e for e in events if t[0] < e < t[-1]]
    return _Context(run.columns, cfg, label, v_x, events)


def _suptitle(ctx: _Context, spec: FigureSpec) -> str:
    return f"{spec.label}: {spec.title}   ·   {ctx.run_label.replace('v_x', '$v_x$')}"


def _new_figure(ctx: _Context, spec: FigureSpec, rows: int, cols: int = 1,
                height_ratios: Sequence[float] | None = None,
                panel_height_in: float = 2.3) -> tuple[Figure, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width = 10.0 if cols == 1 else 12.0
    fig = Figure(figsize=(width, 0.9 + panel_height_in * rows), layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False,
                        gridspec_kw={'height_ratios': height_ratios} if height_ratios else None)
    fig.suptitle(_suptitle(ctx, spec))
    for ax in axes.flat:
        ax.set_xlim(float(ctx.t[0]), float(ctx.t[-1]))
        for e in ctx.events_s:
            ax.axvline(e, color='0.75', linewidth=0.8, linestyle=':', zorder=0)
    for ax in axes[-1, :]:
        ax.set_xlabel('time t (s)')
    return fig, axes


def _title(ax: Axes, letter: str, text: str) -> None:
    ax.set_title(f'({letter}) {text}', loc='left')


def _legend(ax: Axes) -> None:
    """Legend above the axes on the right, next to the panel title: it never covers data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc='lower right', bbox_to_anchor=(1.0, 1.0),
                  ncol=len(handles), borderaxespad=0.1, handlelength=2.6, columnspacing=1.2)


def _plot(ax: Axes, t: np.ndarray, y: np.ndarray, role: str, label: str | None = None,
          **kw: Any) -> None:
    ax.plot(t, y, label=label, **{**STYLE[role], **kw})


def _signal_panel(ax: Axes, t: np.ndarray, series: Sequence[tuple[np.ndarray, str, str]],
                  quantity: str, unit: str) -> float:
    """Plot ``(values, role, label)`` series on a common scaled unit; returns the factor."""
    factor, shown = scaled_unit([s[0] for s in series], unit)
    for values, role, label in series:
        if is_round_off([values], unit) and np.any(values != 0.0):
            label = f'{label} (zero up to round-off)'
        _plot(ax, t, values * factor, role, label)
    if is_round_off([s[0] for s in series], unit):
        ax.set_ylim(-1.0, 1.0)  # an unscaled axis, where round-off shows as the zero it is
    ax.set_ylabel(f'{quantity} ({shown})')
    _legend(ax)
    return factor


def _error_panel(ax: Axes, t: np.ndarray, err: np.ndarray, quantity: str, unit: str,
                 label: str) -> None:
    factor, shown = scaled_unit([err], unit)
    ax.axhline(0.0, color='0.4', linewidth=0.8)
    _plot(ax, t, err * factor, 'error', label)
    ax.set_ylabel(f'{quantity} ({shown})')
    _legend(ax)


def _limit_lines(ax: Axes, values: np.ndarray, limit: float, factor: float,
                 label: str) -> None:
    """Dotted ±limit lines when the signal uses at least half of the limit."""
    if values.size and float(np.max(np.abs(values))) >= 0.5 * limit:
        for sign in (1.0, -1.0):
            ax.axhline(sign * limit * factor, color='0.35', linewidth=1.0, linestyle=':',
                       label=label if sign > 0 else None)
        _legend(ax)


# --- the figures -------------------------------------------------------------------------------

# Mathtext symbols of the paper's notation, shared by labels and legends.
SYM = {
    'v_y': r'$v_y$', 'v_y_ref': r'$v_{y,\mathrm{ref}}$', 'e_y': r'$e_y$',
    'w_t': r'$\omega_t$', 'w_ref': r'$\omega_\mathrm{ref}$', 'e_z': r'$e_z$',
    'w_i': r'$\omega_i$', 'theta': r'$\theta$', 'theta_dot': r'$\dot{\theta}$',
    'd_d': r'$\delta_d$', 'd_c': r'$\delta_c$', 'd_f': r'$\delta_f$', 'D_f': r'$\Delta_f$',
    'M_z': r'$M_z$',
}


def _steering_ratio(ctx: _Context) -> float | None:
    if ctx.cfg is not None:
        return ctx.cfg.maneuver.steering_ratio
    d, sw = ctx.cols['delta_d_rad'], ctx.cols['steer_wheel_rad']
    moving = np.abs(d) > 1e-9
    return float(np.median(sw[moving] / d[moving])) if np.any(moving) else None


def fig_steering(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 3: driver's road-wheel angle (steering wheel on a second axis) and AFS angle."""
    c, t = ctx.cols, ctx.t
    fig, axes = _new_figure(ctx, spec, 2, height_ratios=(3, 2))
    ax = axes[0, 0]
    _title(ax, 'a', 'Road-wheel angle')
    _plot(ax, t, c['delta_d_rad'] * RAD2DEG, 'actual', f"driver {SYM['d_d']}")
    _plot(ax, t, (c['delta_d_rad'] + c['delta_c_rad']) * RAD2DEG, 'applied',
          r'applied $\delta_f = \delta_d + \delta_c$')
    ax.set_ylabel('road-wheel angle (deg)')
    _legend(ax)
    ratio = _steering_ratio(ctx)
    if ratio:
        sec = ax.secondary_yaxis('right', functions=(lambda a: a * ratio, lambda a: a / ratio))
        sec.set_ylabel(f'steering-wheel angle (deg)\n= {ratio:g} × road-wheel angle')
    ax = axes[1, 0]
    _title(ax, 'b', 'AFS corrective angle')
    ax.axhline(0.0, color='0.4', linewidth=0.8)
    values = c['delta_c_rad'] * RAD2DEG
    factor = _signal_panel(ax, t, [(values, 'actual', SYM['d_c'])], SYM['d_c'], 'deg')
    if ctx.cfg is not None:
        _limit_lines(ax, values, ctx.cfg.controller.limits.afs_angle_max_deg, factor,
                     'actuator limit')
    return fig


def _tracking_figure(ctx: _Context, spec: FigureSpec, actual: np.ndarray, ref: np.ndarray,
                     names: tuple[str, str, str], unit: str, what: str) -> Figure:
    sym, ref_sym, err_sym = (SYM[n] for n in names)
    fig, axes = _new_figure(ctx, spec, 2, height_ratios=(3, 2))
    _title(axes[0, 0], 'a', f'{what} and its reference')
    _signal_panel(axes[0, 0], ctx.t, [(actual, 'actual', f'tractor {sym}'),
                                      (ref, 'reference', f'ideal tractor {ref_sym}')],
                  sym, unit)
    _title(axes[1, 0], 'b', 'Tracking error')
    eq = f'{err_sym[:-1]} = {sym[1:-1]} - {ref_sym[1:]}'
    _error_panel(axes[1, 0], ctx.t, actual - ref, err_sym, unit, eq)
    return fig


def fig_lateral_velocity(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 4: lateral velocity, reference and tracking error (m/s)."""
    c = ctx.cols
    return _tracking_figure(ctx, spec, c['v_y_mps'], c['v_y_ref_mps'],
                            ('v_y', 'v_y_ref', 'e_y'), 'm/s', 'Lateral velocity')


def fig_yaw_rate(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 5: yaw rate, reference and tracking error (deg/s)."""
    c = ctx.cols
    return _tracking_figure(ctx, spec, c['yaw_rate_rps'] * RAD2DEG,
                            c['yaw_rate_ref_rps'] * RAD2DEG, ('w_t', 'w_ref', 'e_z'), 'deg/s',
                            'Yaw rate')


def fig_actuators(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 6: AFS angle (deg) and force (N), RTV yaw moment (N m)."""
    c, t = ctx.cols, ctx.t
    fig, axes = _new_figure(ctx, spec, 3)
    lim = ctx.cfg.controller.limits if ctx.cfg is not None else None
    panels = (
        ('a', 'AFS corrective steer angle', c['delta_c_rad'] * RAD2DEG, 'd_c', 'deg',
         lim.afs_angle_max_deg if lim else None),
        ('b', 'AFS lateral-force increment', c['afs_force_n'], 'D_f', 'N', None),
        ('c', 'RTV yaw moment', c['yaw_moment_nm'], 'M_z', 'N m',
         lim.yaw_moment_max_nm if lim else None),
    )
    for ax, (letter, title, values, name, unit, limit) in zip(axes[:, 0], panels):
        _title(ax, letter, title)
        ax.axhline(0.0, color='0.4', linewidth=0.8)
        factor = _signal_panel(ax, t, [(values, 'actual', SYM[name])], SYM[name], unit)
        if limit is not None:
            _limit_lines(ax, values, limit, factor, 'actuator limit')
    return fig


def fig_implement(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 7: implement yaw rate, yaw-rate difference and hitch angle (deg/s, deg)."""
    c, t = ctx.cols, ctx.t
    w_t, w_i = c['yaw_rate_rps'] * RAD2DEG, c['implement_yaw_rate_rps'] * RAD2DEG
    fig, axes = _new_figure(ctx, spec, 3)
    _title(axes[0, 0], 'a', 'Implement yaw rate')
    _signal_panel(axes[0, 0], t, [(w_t, 'context', f"tractor {SYM['w_t']}"),
                                  (w_i, 'actual', f"implement {SYM['w_i']}")],
                  'yaw rate', 'deg/s')
    _title(axes[1, 0], 'b', 'Yaw-rate difference (hitch-angle rate)')
    _error_panel(axes[1, 0], t, w_t - w_i, SYM['theta_dot'], 'deg/s',
                 r'$\dot{\theta} = \omega_t - \omega_i$')
    _title(axes[2, 0], 'c', 'Hitch angle')
    axes[2, 0].axhline(0.0, color='0.4', linewidth=0.8)
    _signal_panel(axes[2, 0], t, [(c['hitch_angle_rad'] * RAD2DEG, 'actual',
                                   r'$\theta = \psi_t - \psi_i$')], SYM['theta'], 'deg')
    return fig


def _estimator_figure(ctx: _Context, spec: FigureSpec, ch: str, scale: float, e_unit: str,
                      d_unit: str) -> Figure:
    c, t = ctx.cols, ctx.t
    if ch == 'y':
        e = c['v_y_mps'] - c['v_y_ref_mps']
    else:
        e = c['yaw_rate_rps'] - c['yaw_rate_ref_rps']
    e, chi1 = e * scale, c[f'chi1_{ch}'] * scale
    delta, chi2 = c[f'delta_{ch}_true'] * scale, c[f'chi2_{ch}'] * scale
    s_e, s_d = f'e_{ch}', rf'\delta_{ch}'
    s_1, s_2 = rf'\chi_{{1,{ch}}}', rf'\chi_{{2,{ch}}}'
    fig, axes = _new_figure(ctx, spec, 2, 2, panel_height_in=2.8)
    _title(axes[0, 0], 'a', r'Tracking error and $\chi_1$')
    _signal_panel(axes[0, 0], t, [(e, 'actual', f'${s_e}$'), (chi1, 'estimate', f'${s_1}$')],
                  f'${s_e}$, ${s_1}$', e_unit)
    _title(axes[0, 1], 'b', r'Lumped uncertainty and $\chi_2$')
    _signal_panel(axes[0, 1], t, [(delta, 'actual', f'true ${s_d}$'),
                                  (chi2, 'estimate', f'${s_2}$')], f'${s_d}$, ${s_2}$', d_unit)
    _title(axes[1, 0], 'c', r'Error of $\chi_1$')
    _error_panel(axes[1, 0], t, chi1 - e, f'${s_1} - {s_e}$', e_unit, f'${s_1} - {s_e}$')
    _title(axes[1, 1], 'd', r'Error of $\chi_2$')
    _error_panel(axes[1, 1], t, chi2 - delta, f'${s_2} - {s_d}$', d_unit, f'${s_2} - {s_d}$')
    return fig


def fig_estimator_lateral(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 8: estimator outputs of the lateral channel against e_y and the true δ_y."""
    return _estimator_figure(ctx, spec, 'y', 1.0, 'm/s', 'm/s²')


def fig_estimator_yaw(ctx: _Context, spec: FigureSpec) -> Figure:
    """Figure 9: estimator outputs of the yaw channel against e_z and the true δ_z (deg)."""
    return _estimator_figure(ctx, spec, 'z', RAD2DEG, 'deg/s', 'deg/s²')


# Outline sizes for the drawing only: the single-track model has no widths.
TRACTOR_WIDTH_M = 2.2
TRACTOR_OVERHANG_M = 0.6
IMPLEMENT_WIDTH_M = 2.6
IMPLEMENT_LENGTH_M = 1.6


def _outline_times(t0: float, t1: float, most: int = 8, min_step_s: float = 0.0) -> list[float]:
    """Round times (multiples of 1, 2, 5, 10, ... s) in ``[t0, t1]``: at most ``most``, at
    least ``min_step_s`` apart."""
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0):
        if step < min_step_s:
            continue
        first = math.ceil(t0 / step) * step
        times = [float(x) for x in np.arange(first, t1 + 1e-9, step)]
        if len(times) <= most:
            return times
    return [t0, t1]


def _rectangle(centre: np.ndarray, heading: float, front_m: float, back_m: float,
               width_m: float) -> np.ndarray:
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-u[1], u[0]])
    h = 0.5 * width_m
    return np.array([centre + front_m * u + h * n, centre + front_m * u - h * n,
                     centre - back_m * u - h * n, centre - back_m * u + h * n])


def _draw_outlines(ax: Axes, ctx: _Context, geo: VehicleGeometry) -> None:
    from matplotlib.patches import Polygon

    assert ctx.cfg is not None
    v, t = ctx.cfg.vehicle, ctx.t
    colour = STYLE['implement']['color']
    # Outlines at least 1.5 vehicle-combination lengths apart, so they do not touch.
    length_m = (v.l_f_t_m + v.l_p_m + v.l_f_i_m + v.l_r_i_m + TRACTOR_OVERHANG_M
                + 0.5 * IMPLEMENT_LENGTH_M)
    min_step_s = 1.5 * length_m / ctx.v_x_mps
    times = _outline_times(float(t[0]), float(t[-1]), min_step_s=min_step_s)
    if float(t[-1]) - times[-1] >= min_step_s:
        times.append(float(t[-1]))  # the final pose, when it does not touch the last outline
    for ts in times:
        k = int(np.argmin(np.abs(t - ts)))
        psi, psi_i = float(geo.heading_rad[k]), float(geo.implement_heading_rad[k])
        u = np.array([math.cos(psi), math.sin(psi)])
        body = _rectangle(geo.cg[k], psi, v.l_f_t_m + TRACTOR_OVERHANG_M,
                          v.l_r_t_m + TRACTOR_OVERHANG_M, TRACTOR_WIDTH_M)
        ax.add_patch(Polygon(body, closed=True, facecolor='0.3', alpha=0.22, edgecolor='black',
                             linewidth=1.0, zorder=3))
        ax.annotate('', xy=tuple(geo.front_axle[k] + 1.4 * u), xytext=tuple(geo.rear_axle[k]),
                    zorder=4, arrowprops={'arrowstyle': '-|>', 'color': 'black',
                                          'linewidth': 1.0, 'shrinkA': 0, 'shrinkB': 0})
        imp = _rectangle(geo.implement_axle[k], psi_i, 0.5 * IMPLEMENT_LENGTH_M,
                         0.5 * IMPLEMENT_LENGTH_M, IMPLEMENT_WIDTH_M)
        ax.add_patch(Polygon(imp, closed=True, facecolor=colour, alpha=0.28, edgecolor=colour,
                             linewidth=1.0, zorder=3))
        ax.plot([geo.hitch[k, 0], geo.implement_axle[k, 0]],
                [geo.hitch[k, 1], geo.implement_axle[k, 1]], color=colour, linewidth=1.6,
                zorder=4)
        ax.plot([geo.hitch[k, 0]], [geo.hitch[k, 1]], marker='o', markersize=3.5,
                color='black', zorder=5)
        normal = np.array([-u[1], u[0]])
        ax.annotate(f't = {ts:.3g} s', xy=tuple(geo.cg[k] + 3.2 * normal), ha='center',
                    va='center', fontsize=9, color='0.25', zorder=5)


def fig_field_view(ctx: _Context, spec: FigureSpec) -> Figure:
    """Field view: paths with outlines (m, equal scale) and the offsets between them."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    c, t = ctx.cols, ctx.t
    cg = np.column_stack([c['x_m'], c['y_m']])
    ideal = ideal_path(c, ctx.v_x_mps)
    geo = vehicle_geometry(c, ctx.cfg) if ctx.cfg is not None else None
    pts = np.vstack([cg, ideal] + ([geo.implement_axle, geo.front_axle] if geo is not None
                                   else []))
    margin_m = 6.0
    span = np.ptp(pts, axis=0) + 2.0 * margin_m
    # Axes about 11.2 in wide; 0.8 in for the panel title and the axis label.
    map_height_in = float(np.clip(11.2 * span[1] / span[0], 1.6, 5.5)) + 0.8
    offsets = [("Tractor CG: lateral offset from the ideal tractor's path", 'actual',
                'tractor CG', lateral_offset_m(ideal, cg))]
    if geo is not None and ctx.cfg is not None:
        v = ctx.cfg.vehicle
        offsets.insert(0, ("Implement off-tracking: lateral offset of its axle from the "
                           "tractor CG's path", 'implement', 'implement axle',
                           lateral_offset_m(cg, geo.implement_axle,
                                            v.l_p_m + v.l_f_i_m + v.l_r_i_m)))
    fig = Figure(figsize=(12.0, 1.2 + map_height_in + 2.0 * len(offsets)), layout='constrained')
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1 + len(offsets), 1,
                            height_ratios=[map_height_in] + [2.0] * len(offsets))
    fig.suptitle(_suptitle(ctx, spec))
    ax = fig.add_subplot(grid[0])
    ax.plot(cg[:, 0], cg[:, 1], label='tractor CG', zorder=2, **STYLE['actual'])
    ax.plot(ideal[:, 0], ideal[:, 1], label='ideal tractor CG', zorder=2.2,
            **STYLE['reference'])
    if geo is not None:
        ax.plot(geo.implement_axle[:, 0], geo.implement_axle[:, 1], label='implement axle',
                zorder=1.8, **STYLE['implement'])
        _draw_outlines(ax, ctx, geo)
    else:
        ax.text(0.01, 0.03, 'implement not drawn: the run carries no configuration (vehicle '
                'lengths unknown)', transform=ax.transAxes, fontsize=9, color='0.3')
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect('equal', adjustable='box')
    ax.set_xlabel('field X (m)')
    ax.set_ylabel('field Y (m)')
    _title(ax, 'a', 'Paths (X forward at the start, Y to the left)')
    _legend(ax)
    first = None
    for i, (title, role, label, off) in enumerate(offsets):
        sub = fig.add_subplot(grid[1 + i], sharex=first)
        first = first or sub
        sub.set_xlim(float(t[0]), float(t[-1]))
        for e in ctx.events_s:
            sub.axvline(e, color='0.75', linewidth=0.8, linestyle=':', zorder=0)
        _title(sub, chr(ord('b') + i), f'{title} (positive to the left)')
        sub.axhline(0.0, color='0.4', linewidth=0.8)
        _signal_panel(sub, t, [(off, role, label)], 'offset', 'm')
    for sub in fig.axes[1:-1]:
        sub.tick_params(labelbottom=False)
    fig.axes[-1].set_xlabel('time t (s)')
    return fig


_DRAW: dict[str, Callable[[_Context, FigureSpec], Figure]] = {
    'fig3_steering': fig_steering,
    'fig4_lateral_velocity': fig_lateral_velocity,
    'fig5_yaw_rate': fig_yaw_rate,
    'fig6_actuators': fig_actuators,
    'fig7_implement': fig_implement,
    'fig8_estimator_lateral': fig_estimator_lateral,
    'fig9_estimator_yaw': fig_estimator_yaw,
    'field_view': fig_field_view,
}

# --- report --------------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if value is None:
        return '—'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if value == 0.0:
            return '0'
        return f'{value:.4g}' if 1e-3 <= abs(value) < 1e5 else f'{value:.3e}'
    return str(value)


def metrics_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """``(quantity, value with SI unit, value in degrees or '')`` rows of the metrics table."""
    rows: list[tuple[str, str, str]] = []
    for key, (label, unit) in METRIC_LABELS.items():
        if key not in metrics:
            continue
        value = metrics[key]
        deg = ''
        if unit in _DEGREE_UNITS and isinstance(value, float):
            deg = f'{_fmt(value * RAD2DEG)} {_DEGREE_UNITS[unit]}'
        if value is not None:
            shown = f'{_fmt(value)} {unit}'
        else:
            shown = '— (no estimator)' if 'chi2' in key else '—'
        rows.append((label, shown, deg))
    return rows


def config_rows(cfg: Config) -> list[tuple[str, str, str, str, str]]:
    """``(parameter, value, unit, description, source)`` rows of the configuration table.

    Values are shown exactly (shortest round-trip form). ``source`` is the label of the
    package default in the parameter records (``paper`` or ``assumption``) when the run used
    the default, and ``changed (default ..., label)`` otherwise.
    """
    values = flatten(to_mapping(cfg))
    rows = []
    for name, default, meta in parameter_specs(Config):
        value = values.get(name)
        source = meta.get('source') or ''
        note = source if value == default else f'changed (default {default}, {source})'
        rows.append((name, str(value), meta.get('unit', ''), meta.get('doc', ''), note))
    return rows


@dataclass
class AnalysisOutput:
    """What :func:`analyze` wrote, and why it left something out."""

    out_dir: pathlib.Path
    metrics_path: pathlib.Path
    figures: dict[str, pathlib.Path] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)
    reports: list[pathlib.Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    metrics: dict[str, Any] = field(default_factory=dict)


def _describe_run(metrics: Mapping[str, Any]) -> list[tuple[str, str]]:
    r = metrics['run']
    rows = [('source', f"{r['source']} ({r.get('format')})"),
            ('ticks', f"{r['ticks']} from {r['t_first_s']:g} s to {r['t_last_s']:g} s, period "
                      f"{r['period_s'] * 1e3:.4g} ms"),
            ('controller', _fmt(r.get('controller'))), ('plant', _fmt(r.get('plant'))),
            ('AFS form', _fmt(r.get('plant_form'))), ('maneuver', _fmt(r.get('maneuver'))),
            ('speed v_x', f"{r['v_x_kmh']:.4g} km/h"
                          + (' (from the recorded path)' if r.get('v_x_from') else '')),
            ('estimator', _fmt(r['estimator'])),
            ('configuration from', _fmt(r.get('config_source')))]
    summary = r.get('summary') or {}
    if summary:
        rows.append(('outcome', f"{summary.get('message', '—')}; actuator limit reached on "
                                f"{_fmt(summary.get('saturated_ticks'))} ticks"))
    return rows


def _md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    def cell(s: str) -> str:
        return str(s).replace('|', '\\|')
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cell(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def write_markdown_report(path: pathlib.Path, out: AnalysisOutput, cfg: Config | None,
                          title: str) -> pathlib.Path:
    """``report.md``: run, metrics, every figure (relative paths), notes, configuration."""
    parts = [f'# {title}', '', _md_table(('run', ''), _describe_run(out.metrics)), '',
             '## Metrics', '', _md_table(('quantity', 'value', 'in degrees'),
                                         metrics_rows(out.metrics)), '']
    if out.notes:
        parts += ['## Notes', ''] + [f'- {n}' for n in out.notes] + ['']
    parts += ['## Figures', '']
    for spec in FIGURES:
        if spec.name in out.figures:
            parts += [f'### {spec.label}: {spec.title}', '',
                      f'![{spec.label}: {spec.title}]({out.figures[spec.name].name})', '',
                      spec.caption, '']
        else:
            parts += [f'### {spec.label}: {spec.title}', '',
                      f'*Not drawn: {out.skipped.get(spec.name, "")}*', '']
    parts += ['## Configuration', '']
    if cfg is None:
        parts += ['The run carries no configuration (give `--json` or `--config`).', '']
    else:
        parts += ['Every parameter of the run; *source* is the label of the package default '
                  '(paper or assumption, as in MODEL.md), or says that the run changed it.', '',
                  _md_table(('parameter', 'value', 'unit', 'description', 'source'),
                            config_rows(cfg)), '']
    _write(path, '\n'.join(parts))
    return path


_HTML_STYLE = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; max-width: 1180px;
       margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; } td.num { font-variant-numeric: tabular-nums; white-space: nowrap; }
figure { margin: 1.2em 0 2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.95em; color: #444; max-width: 62em; }
.note { background: #fff8e1; border-left: 4px solid #f0b400; padding: 0.4em 0.8em; }
nav a { margin-right: 1em; }
"""


def write_html_report(path: pathlib.Path, out: AnalysisOutput, cfg: Config | None,
                      title: str) -> pathlib.Path:
    """``report.html``: the same content as the Markdown report, figures by relative path."""
    e = html.escape

    def table(header: Sequence[str], rows: Iterable[Sequence[str]], num: Sequence[int] = ()) -> str:
        head = ''.join(f'<th>{e(h)}</th>' for h in header)
        body = ''.join('<tr>' + ''.join(
            f'<td class="num">{e(str(c))}</td>' if i in num else f'<td>{e(str(c))}</td>'
            for i, c in enumerate(row)) + '</tr>' for row in rows)
        return f'<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'

    parts = [f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{e(title)}'
             f'</title><style>{_HTML_STYLE}</style></head><body>', f'<h1>{e(title)}</h1>',
             '<nav>' + ''.join(f'<a href="#{s.name}">{e(s.label)}</a>' for s in FIGURES)
             + '<a href="#configuration">Configuration</a></nav>',
             table(('run', ''), _describe_run(out.metrics)),
             '<h2>Metrics</h2>', table(('quantity', 'value', 'in degrees'),
                                       metrics_rows(out.metrics), num=(1, 2))]
    if out.notes:
        parts.append('<h2>Notes</h2>' + ''.join(f'<p class="note">{e(n)}</p>'
                                                for n in out.notes))
    parts.append('<h2>Figures</h2>')
    for spec in FIGURES:
        head = f'<h3 id="{spec.name}">{e(spec.label)}: {e(spec.title)}</h3>'
        if spec.name in out.figures:
            src = e(out.figures[spec.name].name)
            parts.append(f'{head}<figure><img src="{src}" alt="{e(spec.label)}: '
                         f'{e(spec.title)}"><figcaption>{e(spec.caption)}</figcaption>'
                         '</figure>')
        else:
            parts.append(f'{head}<p class="note">Not drawn: '
                         f'{e(out.skipped.get(spec.name, ""))}</p>')
    parts.append('<h2 id="configuration">Configuration</h2>')
    if cfg is None:
        parts.append('<p>The run carries no configuration (give --json or --config).</p>')
    else:
        parts.append('<p>Every parameter of the run; <em>source</em> is the label of the '
                     'package default (paper or assumption, as in MODEL.md), or says that the '
                     'run changed it.</p>')
        parts.append(table(('parameter', 'value', 'unit', 'description', 'source'),
                           config_rows(cfg), num=(1,)))
    parts.append('</body></html>\n')
    _write(path, '\n'.join(parts))
    return path


# --- the whole analysis -----------------------------------------------------------------------

REPORT_FORMATS = ('md', 'html')


def default_out_dir(source: str | pathlib.Path) -> pathlib.Path:
    """``<dir>/<name>_analysis`` next to a run file or bag directory."""
    p = pathlib.Path(source)
    stem = p.name if p.is_dir() else p.stem
    return p.parent / f'{stem}_analysis'


def analyze(run: Run, out_dir: str | pathlib.Path, *, dpi: float = 110.0,
            reports: Sequence[str] = REPORT_FORMATS,
            progress: Callable[[str], None] | None = None) -> AnalysisOutput:
    """Write the metrics, the figures and the report page of ``run`` into ``out_dir``.

    Parameters
    ----------
    run
        The run; its columns are checked first.
    out_dir
        Output directory, created if needed; existing files of the same names are replaced.
    dpi
        Resolution of the PNG figures.
    reports
        Which report pages to write: any of ``'md'``, ``'html'``.
    progress
        Called with a short message before each step (figures take a moment each).

    Raises
    ------
    RunDataError
        If the run's columns or configuration are invalid.
    AnalysisError
        If matplotlib is missing or the output cannot be written.
    """
    say = progress or (lambda _msg: None)
    run.columns = check_columns(run.columns, run.source)
    cfg = config_of(run)
    if not all(r in REPORT_FORMATS for r in reports):
        raise AnalysisError(f'unknown report format in {list(reports)}; '
                            f'choose from {", ".join(REPORT_FORMATS)}')
    out_path = pathlib.Path(out_dir)
    try:
        out_path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise AnalysisError(f'cannot create the output directory {out_path}: '
                            f'{err.strerror}') from err
    metrics = run_metrics(run, cfg)
    result = AnalysisOutput(out_path, out_path / 'metrics.json', metrics=metrics)
    estimator = bool(metrics['run']['estimator'])
    if cfg is None:
        result.notes.append('The run carries no configuration: the speed was recovered from '
                            'the recorded path, the implement is not drawn in the field view '
                            'and no parameters are listed (give --json or --config).')
    if not estimator:
        mode = cfg.controller.mode if cfg is not None else 'unknown'
        reason = (f'this run had no estimator (controller mode {mode}; the χ columns are '
                  'zero)')
        for spec in FIGURES:
            if spec.needs_estimator:
                result.skipped[spec.name] = reason
        result.notes.append(f'Figures 8 and 9 (estimator outputs) are not drawn: {reason}. The '
                            'true lumped uncertainty δ is still summarised in the metrics.')
    _write(result.metrics_path, json.dumps(metrics, indent=2, allow_nan=False) + '\n')

    matplotlib = _load_matplotlib()
    ctx = _context(run, cfg)
    todo = [s for s in FIGURES if s.name not in result.skipped]
    with matplotlib.rc_context(RC_PARAMS):
        for i, spec in enumerate(todo, 1):
            say(f'[{i}/{len(todo)}] {spec.label}: {spec.title}')
            fig = _DRAW[spec.name](ctx, spec)
            path = out_path / spec.filename
            try:
                fig.savefig(path, dpi=dpi)
            except OSError as err:
                raise AnalysisError(f'cannot write {path}: {err.strerror}') from err
            result.figures[spec.name] = path
    title = f'Run analysis: {ctx.run_label}'
    if 'md' in reports:
        result.reports.append(write_markdown_report(out_path / 'report.md', result, cfg, title))
    if 'html' in reports:
        result.reports.append(write_html_report(out_path / 'report.html', result, cfg, title))
    return result


def _write(path: pathlib.Path, text: str) -> None:
    try:
        path.write_text(text, encoding='utf-8')
    except OSError as err:
        raise AnalysisError(f'cannot write {path}: {err.strerror}') from err


__all__ = [
    'AnalysisError', 'AnalysisOutput', 'FIGURES', 'FigureSpec', 'Run', 'RunDataError',
    'VehicleGeometry', 'analyze', 'check_columns', 'config_of', 'default_out_dir',
    'has_estimator', 'ideal_path', 'load_run', 'read_run_csv', 'read_summary', 'run_metrics',
    'scaled_unit', 'speed_from_path_mps', 'vehicle_geometry',
]
