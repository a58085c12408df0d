"""The metrics of a run for ``metrics.json`` and the report, with labels and units."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..core.metrics import metrics_of_columns
from ..core.params import Config
from .geometry import speed_from_path_mps
from .run import Run, config_of, has_estimator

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
    'rms_afs_angle_rad': ('RMS AFS corrective angle δ_c', 'rad'),
    'rms_yaw_moment_nm': ('RMS RTV yaw moment M_z', 'N m'),
    'max_abs_hitch_angle_rad': ('peak hitch angle |θ|', 'rad'),
    'rms_delta_y_true_after_1s': ('RMS lumped uncertainty δ_y (t ≥ 1 s)', 'm/s²'),
    'rms_delta_z_true_after_1s': ('RMS lumped uncertainty δ_z (t ≥ 1 s)', 'rad/s²'),
    'rms_chi2_minus_delta_y_after_1s': ('RMS estimation error χ₂,y − δ_y (t ≥ 1 s)', 'm/s²'),
    'rms_chi2_minus_delta_z_after_1s': ('RMS estimation error χ₂,z − δ_z (t ≥ 1 s)', 'rad/s²'),
}
DEGREE_UNITS = {'rad': 'deg', 'rad/s': 'deg/s', 'rad/s²': 'deg/s²'}


def json_safe(value: Any) -> Any:
    """JSON-able copy: non-finite floats become ``None`` (JSON has no NaN), other objects
    their ``str``; containers recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if value is None or isinstance(value, (str, int, float)):
        return value
    return str(value)  # paths and other metadata of a bag reader


def run_info(run: Run, cfg: Config | None, estimator: bool) -> dict[str, Any]:
    """Description of a run for ``metrics.json`` and the report (JSON-able)."""
    t = run.columns['t_s']
    info: dict[str, Any] = {
        'source': run.source,
        'format': run.info.get('format'),
        'ticks': int(t.size),
        't_first_s': float(t[0]),
        't_last_s': float(t[-1]),
        'period_s': float(np.median(np.diff(t))),
        'estimator': estimator,
        'config_source': run.info.get('config_source'),
    }
    if cfg is not None:
        info.update(
            {
                'controller': cfg.controller.mode,
                'plant': cfg.plant.model,
                'plant_form': cfg.plant.form,
                'maneuver': cfg.maneuver.kind,
                'v_x_kmh': cfg.scenario.v_x_kmh,
                'configured_period_s': cfg.controller.period_s,
            }
        )
    else:
        info.update(
            {
                'controller': None,
                'plant': None,
                'plant_form': None,
                'maneuver': None,
                'v_x_kmh': speed_from_path_mps(run.columns) * 3.6,
                'v_x_from': 'recorded path',
            }
        )
    for key, value in run.info.items():
        if key not in ('format', 'config_source'):
            info.setdefault(key, value)
    return json_safe(info)


def run_metrics(run: Run, cfg: Config | None = None) -> dict[str, Any]:
    """Metrics of a run: :func:`core.simulate.metrics_of_columns` plus ``run`` (its info).

    The estimator metrics are computed when the run had the estimator (:func:`has_estimator`)
    and are ``None`` otherwise; non-finite values (e.g. nothing after 1 s) become ``None``.
    """
    cfg = cfg if cfg is not None else config_of(run)
    estimator = has_estimator(run, cfg)
    out = json_safe(metrics_of_columns(run.columns, estimator))
    out['run'] = run_info(run, cfg, estimator)
    return out
