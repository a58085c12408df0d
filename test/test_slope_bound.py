"""The quasi-static bound of tractor-hosm slope-bound: its uncorrected equilibrium reproduces
the simulated run without correction, and where exact tracking is feasible the bound is zero."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from tractor_hosm_ros.analysis.slope_bound import (
    Case,
    bound,
    exact_tracking,
    slope_bound_rows,
    uncorrected_check,
)
from tractor_hosm_ros.core.errors import ConfigError

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def case() -> Case:
    return Case('side_slope_wet', 1.0, step_s=5.0)  # 8 instants of the 35 s run


def test_uncorrected_equilibrium_matches_the_simulated_run(case: Case) -> None:
    """At the same instants, the quasi-static errors without correction are those the
    simulator produced (the slow part dominates on the slope) once the start's transient,
    which the quasi-static picture leaves out, is over (from 5 s on)."""
    case = copy.copy(case)
    case.index = case.index[1:]
    z, k = case.columns, case.index
    simulated = (
        float(np.sqrt(np.mean((np.asarray(z['v_y_mps'])[k] - case.r_y[k]) ** 2))),
        float(np.sqrt(np.mean((np.asarray(z['yaw_rate_rps'])[k] - case.r_z[k]) ** 2))),
    )
    quasi_static = uncorrected_check(case)
    assert quasi_static == pytest.approx(simulated, rel=0.05)


def test_feasible_exact_tracking_gives_a_zero_bound(case: Case) -> None:
    feasible, use, mz = exact_tracking(case)
    assert feasible and 0.0 < use <= 1.0 and 0.0 < mz <= case.mz_max
    ratio, r_y, r_z, missing = bound(case, reserve=1.0)
    assert missing == 0 and ratio == max(r_y, r_z) and ratio < 1e-3


def test_a_scenario_with_a_patch_is_refused() -> None:
    with pytest.raises(ConfigError, match='constant speed and uniform ground'):
        next(slope_bound_rows('mu_drop', [1.0], [1.0], 5.0))
