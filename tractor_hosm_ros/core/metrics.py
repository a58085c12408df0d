"""Metrics of a closed-loop run: one definition for a single run, a recorded run and a batch.

A run is scored by the RMS and largest magnitude of its tracking errors ``e_y = v_y − v_y,ref``
and ``e_z = ω_t − ω_ref``, the peak actuator use, and — once the first ``t_settle_s`` (1 s) are
over — the RMS of the true lumped uncertainty ``δ`` and of the estimator's error ``χ₂ − δ``.

:class:`MetricAccumulator` keeps the running sums and peaks. A single run (or the columns of a
CSV or a bag) adds all its ticks at once (:meth:`MetricAccumulator.add_block`); the Monte Carlo
study adds one tick of ``N`` samples at a time (:meth:`MetricAccumulator.add_tick`), so it never
has to keep the columns of a thousand runs. Both take the same :class:`Terms`; the module's
_SQUARES, _LATE_SQUARES and _PEAKS say which quantity is squared and which is peak-held.
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import numpy as np

T_SETTLE_S = 1.0
"""Estimator metrics start after this time (s): the estimator's finite-time transient."""

METRIC_UNITS: dict[str, str] = {
    'rms_e_y_mps': 'm/s',
    'max_abs_e_y_mps': 'm/s',
    'rms_e_z_rps': 'rad/s',
    'max_abs_e_z_rps': 'rad/s',
    'peak_afs_angle_rad': 'rad',
    'peak_afs_force_n': 'N',
    'peak_yaw_moment_nm': 'N m',
    'rms_afs_angle_rad': 'rad',
    'rms_yaw_moment_nm': 'N m',
    'max_abs_hitch_angle_rad': 'rad',
    'rms_delta_y_true_after_1s': 'm/s^2',
    'rms_delta_z_true_after_1s': 'rad/s^2',
    'rms_chi2_minus_delta_y_after_1s': 'm/s^2',
    'rms_chi2_minus_delta_z_after_1s': 'rad/s^2',
}
"""Every metric of :meth:`MetricAccumulator.metrics`, with its SI unit. The actuator metrics
are those of the law's commands (``δ_c``, ``Δ_f``, ``M_z``); the hitch angle is the true one."""

ESTIMATOR_METRICS = ('rms_chi2_minus_delta_y_after_1s', 'rms_chi2_minus_delta_z_after_1s')


class Terms(NamedTuple):
    """What one tick (floats or ``(N,)`` arrays) or a block of ticks (``(T,) + shape``)
    contributes to the metrics, SI units."""

    e_y: Any
    """True tracking errors ``v_y − v_y,ref`` and ``ω_t − ω_ref``."""
    e_z: Any
    delta_c: Any
    """The law's commands: AFS angle, its force ``Δ_f`` and the yaw moment."""
    force: Any
    moment: Any
    hitch: Any
    """True hitch angle."""
    delta_y: Any
    """True lumped uncertainty and the estimator's error ``χ₂ − δ`` per channel."""
    delta_z: Any
    chi_err_y: Any
    chi_err_z: Any


# Squared terms (summed; the 'late' ones only after t_settle_s) and peak-held magnitudes: the
# one place that says (with :class:`Terms`) which quantity is squared and which is peak-held.
_SQUARES = ('e_y', 'e_z', 'delta_c', 'moment')
_LATE_SQUARES = ('delta_y', 'delta_z', 'chi_err_y', 'chi_err_z')
_PEAKS = ('e_y', 'e_z', 'delta_c', 'force', 'moment', 'hitch')


class MetricAccumulator:
    """Running sums and peaks of the metrics of :data:`METRIC_UNITS`.

    Parameters
    ----------
    shape
        ``()`` for one run, ``(N,)`` for a batch.
    t_settle_s
        Start of the estimator metrics (s).
    """

    def __init__(self, shape: tuple[int, ...] = (), t_settle_s: float = T_SETTLE_S) -> None:
        self.t_settle_s = t_settle_s
        self.sums = {k: np.zeros(shape) for k in _SQUARES}
        self.late_sums = {k: np.zeros(shape) for k in _LATE_SQUARES}
        self.peaks = {k: np.zeros(shape) for k in _PEAKS}
        self.rows = 0
        self.late_rows = 0

    @classmethod
    def of_sums(
        cls,
        squares: np.ndarray,
        late_squares: np.ndarray,
        peaks: np.ndarray,
        rows: int,
        late_rows: int,
    ) -> 'MetricAccumulator':
        """An accumulator holding sums kept elsewhere (the compiled kernels'): the last axis
        of each array in the order of the module's _SQUARES, _LATE_SQUARES and _PEAKS."""
        out = cls(squares.shape[:-1])
        for j, k in enumerate(_SQUARES):
            out.sums[k] = squares[..., j].copy()
        for j, k in enumerate(_LATE_SQUARES):
            out.late_sums[k] = late_squares[..., j].copy()
        for j, k in enumerate(_PEAKS):
            out.peaks[k] = peaks[..., j].copy()
        out.rows, out.late_rows = rows, late_rows
        return out

    def add_tick(self, t_s: float, terms: Terms) -> None:
        """Add one tick at time ``t_s``."""
        for k in _SQUARES:
            v = getattr(terms, k)
            self.sums[k] += v * v
        for k in _PEAKS:
            np.fmax(self.peaks[k], np.abs(getattr(terms, k)), out=self.peaks[k])
        self.rows += 1
        if t_s >= self.t_settle_s:
            for k in _LATE_SQUARES:
                v = getattr(terms, k)
                self.late_sums[k] += v * v
            self.late_rows += 1

    def add_block(self, t_s: np.ndarray, terms: Terms) -> None:
        """Add ``T`` ticks at once: ``t_s`` of shape ``(T,)``, terms ``(T,) + shape``."""
        t = np.asarray(t_s)
        is_late = t >= self.t_settle_s
        for k in _SQUARES:
            v = np.asarray(getattr(terms, k))
            self.sums[k] += np.sum(v * v, axis=0)
        for k in _PEAKS:
            v = np.abs(np.asarray(getattr(terms, k)))
            if v.size:
                np.fmax(self.peaks[k], np.max(v, axis=0), out=self.peaks[k])
        for k in _LATE_SQUARES:
            v = np.asarray(getattr(terms, k))[is_late]
            self.late_sums[k] += np.sum(v * v, axis=0)
        self.rows += int(t.size)
        self.late_rows += int(np.count_nonzero(is_late))

    def metrics(self) -> dict[str, Any]:
        """Every metric of :data:`METRIC_UNITS`: floats for one run, arrays for a batch; NaN
        where no tick counted (no tick at all, or none after ``t_settle_s``)."""

        def rms(total: np.ndarray, n: int) -> Any:
            return np.sqrt(total / n) if n else np.full_like(total, np.nan)

        def peak(value: np.ndarray) -> Any:
            return value.copy() if self.rows else np.full_like(value, np.nan)

        s, late, n, n_late = self.sums, self.late_sums, self.rows, self.late_rows
        out = {
            'rms_e_y_mps': rms(s['e_y'], n),
            'max_abs_e_y_mps': peak(self.peaks['e_y']),
            'rms_e_z_rps': rms(s['e_z'], n),
            'max_abs_e_z_rps': peak(self.peaks['e_z']),
            'peak_afs_angle_rad': peak(self.peaks['delta_c']),
            'peak_afs_force_n': peak(self.peaks['force']),
            'peak_yaw_moment_nm': peak(self.peaks['moment']),
            'rms_afs_angle_rad': rms(s['delta_c'], n),
            'rms_yaw_moment_nm': rms(s['moment'], n),
            'max_abs_hitch_angle_rad': peak(self.peaks['hitch']),
            'rms_delta_y_true_after_1s': rms(late['delta_y'], n_late),
            'rms_delta_z_true_after_1s': rms(late['delta_z'], n_late),
            'rms_chi2_minus_delta_y_after_1s': rms(late['chi_err_y'], n_late),
            'rms_chi2_minus_delta_z_after_1s': rms(late['chi_err_z'], n_late),
        }
        return {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}


def metrics_of_columns(
    cols: Mapping[str, np.ndarray], estimator: bool, t_settle_s: float = T_SETTLE_S
) -> dict[str, Any]:
    """Tracking, actuator and estimator metrics of a run's columns (SI units).

    ``cols`` has the columns of :data:`~.simulate.COLUMNS`; without an estimator the two
    estimator metrics are ``None``. The tracking errors are the true state's against the
    ideal tractor of the true inputs (``*_ref_true_*``; the controller's reference where a
    run does not have those columns, e.g. one recorded before they existed).
    """
    ref_y = cols['v_y_ref_true_mps'] if 'v_y_ref_true_mps' in cols else cols['v_y_ref_mps']
    ref_z = (
        cols['yaw_rate_ref_true_rps']
        if 'yaw_rate_ref_true_rps' in cols
        else cols['yaw_rate_ref_rps']
    )
    acc = MetricAccumulator(t_settle_s=t_settle_s)
    acc.add_block(
        cols['t_s'],
        Terms(
            cols['v_y_mps'] - ref_y,
            cols['yaw_rate_rps'] - ref_z,
            cols['delta_c_rad'],
            cols['afs_force_n'],
            cols['yaw_moment_nm'],
            cols['hitch_angle_rad'],
            cols['delta_y_true'],
            cols['delta_z_true'],
            cols['chi2_y'] - cols['delta_y_true'],
            cols['chi2_z'] - cols['delta_z_true'],
        ),
    )
    out: dict[str, Any] = acc.metrics()
    if not estimator:
        for k in ESTIMATOR_METRICS:
            out[k] = None
    return out


def format_metrics(m: Mapping[str, Any], source: str = '') -> str:
    """Human-readable block of a run's summary (the keys of ``tractor-hosm simulate --json``).

    ``source`` follows the tick count in the first line (``"over the ROS graph"``); the
    saturation line is left out when the summary does not know (``any_limit_saturated`` is
    ``None``).
    """
    import math as _math

    def num(key: str, unit: str) -> str:
        v = m.get(key)
        return 'n/a' if v is None else f'{v:.3e} {unit}'

    where = f' {source}' if source else ''
    scenario = f', scenario {m["scenario"]}' if m.get('scenario') else ''
    lines = [
        f'controller {m["controller"]} at {m["period_s"] * 1e3:g} ms on the {m["plant"]} plant '
        f'({m["plant_form"]} form){scenario}, {m["ticks"]} ticks{where}: {m["message"]}',
        f'  lateral velocity error  RMS {num("rms_e_y_mps", "m/s")}   max '
        f'{num("max_abs_e_y_mps", "m/s")}',
        f'  yaw rate error          RMS {num("rms_e_z_rps", "rad/s")} max '
        f'{num("max_abs_e_z_rps", "rad/s")}',
        f'  peak AFS angle {_math.degrees(m["peak_afs_angle_rad"]):.3f} deg, peak AFS force '
        f'{m["peak_afs_force_n"]:.1f} N, peak yaw moment {m["peak_yaw_moment_nm"]:.1f} N m',
    ]
    if m.get('any_limit_saturated') is not None:
        lines.append(
            f'  any actuator limit saturated: '
            f'{"yes" if m["any_limit_saturated"] else "no"} ({m["saturated_ticks"]} '
            'ticks)'
        )
    if m.get('rms_chi2_minus_delta_y_after_1s') is not None:
        lines.append(
            f'  estimator RMS(chi2 - delta) after 1 s: y '
            f'{num("rms_chi2_minus_delta_y_after_1s", "m/s^2")} (RMS delta_y '
            f'{num("rms_delta_y_true_after_1s", "m/s^2")}), z '
            f'{num("rms_chi2_minus_delta_z_after_1s", "rad/s^2")} (RMS delta_z '
            f'{num("rms_delta_z_true_after_1s", "rad/s^2")})'
        )
    if m.get('wall_time_s') is not None:
        lines.append(
            f'  wall time {m["wall_time_s"]:.2f} s'
            + (f' ({m["real_time_factor"]:.1f}x real time)' if m.get('real_time_factor') else '')
        )
    return '\n'.join(lines)
