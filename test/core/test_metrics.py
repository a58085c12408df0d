"""The run metrics against closed forms, and one definition for a block and tick by tick."""

from __future__ import annotations

import numpy as np
import pytest

from tractor_hosm_ros.core.metrics import (
    METRIC_UNITS,
    MetricAccumulator,
    Terms,
    metrics_of_columns,
)
from tractor_hosm_ros.core.simulate import COLUMNS


def _columns(n: int = 4000, h: float = 0.001) -> dict[str, np.ndarray]:
    t = np.arange(n) * h
    cols = {name: np.zeros(n) for name in COLUMNS}
    cols['t_s'] = t
    w = 2.0 * np.pi  # whole periods over 4 s: RMS of a sine amplitude / sqrt(2)
    cols['v_y_mps'] = 0.3 * np.sin(w * t)
    cols['yaw_rate_rps'] = 0.1 * np.cos(w * t)
    cols['delta_c_rad'] = 0.02 * np.sin(w * t)
    cols['yaw_moment_nm'] = np.where(t < 2.0, 1000.0, -3000.0)
    cols['hitch_angle_rad'] = -0.4 * np.sin(0.5 * w * t) ** 2
    cols['delta_y_true'] = np.where(t >= 1.0, 2.0, 50.0)
    cols['chi2_y'] = cols['delta_y_true'] + 0.5
    return cols


def test_metrics_of_columns_against_closed_forms() -> None:
    m = metrics_of_columns(_columns(), estimator=True)
    assert m['rms_e_y_mps'] == pytest.approx(0.3 / np.sqrt(2.0), rel=1e-9)
    assert m['rms_e_z_rps'] == pytest.approx(0.1 / np.sqrt(2.0), rel=1e-9)
    assert m['rms_afs_angle_rad'] == pytest.approx(0.02 / np.sqrt(2.0), rel=1e-9)
    assert m['rms_yaw_moment_nm'] == pytest.approx(np.sqrt((1000.0**2 + 3000.0**2) / 2.0))
    assert m['peak_yaw_moment_nm'] == 3000.0
    assert m['max_abs_hitch_angle_rad'] == pytest.approx(0.4, rel=1e-6)
    # After the first second only: the 50 before it must not count.
    assert m['rms_delta_y_true_after_1s'] == pytest.approx(2.0)
    assert m['rms_chi2_minus_delta_y_after_1s'] == pytest.approx(0.5)
    assert set(m) == set(METRIC_UNITS)


def test_tick_by_tick_equals_the_block() -> None:
    cols = _columns(n=1500)  # 1.5 s: ticks before and after the 1 s settling time
    block = metrics_of_columns(cols, estimator=True)
    acc = MetricAccumulator()
    for k in range(cols['t_s'].size):
        acc.add_tick(
            float(cols['t_s'][k]),
            Terms(
                cols['v_y_mps'][k],
                cols['yaw_rate_rps'][k],
                cols['delta_c_rad'][k],
                cols['afs_force_n'][k],
                cols['yaw_moment_nm'][k],
                cols['hitch_angle_rad'][k],
                cols['delta_y_true'][k],
                cols['delta_z_true'][k],
                cols['chi2_y'][k] - cols['delta_y_true'][k],
                cols['chi2_z'][k] - cols['delta_z_true'][k],
            ),
        )
    for name, value in acc.metrics().items():
        assert value == pytest.approx(block[name], rel=1e-12, abs=1e-15), name


def test_no_ticks_give_nan_not_zero() -> None:
    m = MetricAccumulator().metrics()
    assert all(np.isnan(v) for v in m.values())
