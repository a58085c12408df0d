"""By-wire actuators against closed forms (``core/actuators.py``, doc/model.md §9).

The chain is ``command → dead time T_d → first-order lag τ → dead band b → limit → plant`` at
the plant substep ``dt``. Closed forms, for a command held over each substep:

- lag: the exact discretisation of ``τ ẏ = u − y``; from rest, a unit step gives
  ``y_i = 1 − exp(−(i + 1) dt/τ)`` in substep ``i`` (the lag's value at the end of the
  substep), and a sequence of steps the sum of shifted step responses (linearity);
- dead time: the output is the input shifted by ``round(T_d / dt)`` substeps, zeros first;
- dead band: ``sign(y) max(|y| − b, 0)``; limit: ``clip(·, −L, L)`` after it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tractor_hosm_ros.core.actuators import Actuator
from tractor_hosm_ros.core.backend import BATCH
from tractor_hosm_ros.core.params import Config, with_overrides
from tractor_hosm_ros.core.tick import PlantStage
from tractor_hosm_ros.core.units import DEG

DT_S = 0.001


def _outputs(act: Actuator, commands: list[float], n_sub: int = 1) -> np.ndarray:
    """Applied values per substep for each command held over ``n_sub`` substeps."""
    out: list[float] = []
    for u in commands:
        out.extend(act.substeps(u, n_sub))
    return np.array(out, dtype=float)


def _step_response(i: np.ndarray, tau_s: float) -> np.ndarray:
    """Unit step from rest, value in substep ``i`` (zero for ``i < 0``)."""
    return np.where(i >= 0, 1.0 - np.exp(-(i + 1) * DT_S / tau_s), 0.0)


@pytest.mark.parametrize('tau_s', [0.05, 0.1, 0.27])
@pytest.mark.parametrize('n_sub', [1, 7])
def test_lag_step_response(tau_s: float, n_sub: int) -> None:
    act = Actuator(tau_s, 0.0, 0.0, 100.0, DT_S)
    assert not act.ideal
    got = _outputs(act, [1.0] * (700 // n_sub), n_sub)
    i = np.arange(got.size)
    np.testing.assert_allclose(got, _step_response(i, tau_s), rtol=1e-12, atol=1e-15)
    assert act.output == got[-1]


def test_lag_is_linear_a_sequence_of_steps_is_a_sum_of_step_responses() -> None:
    tau = 0.08
    commands = [2.0] * 150 + [-0.5] * 200 + [0.25] * 150
    got = _outputs(Actuator(tau, 0.0, 0.0, 100.0, DT_S), commands)
    i = np.arange(got.size)
    want = (
        2.0 * _step_response(i, tau)
        - 2.5 * _step_response(i - 150, tau)
        + 0.75 * _step_response(i - 350, tau)
    )
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-13)


@pytest.mark.parametrize(
    'dead_time_s, shift', [(0.0237, 24), (0.0234, 23), (0.1, 100), (0.0004, 0)]
)
def test_dead_time_is_an_exact_shift(dead_time_s: float, shift: int) -> None:
    act = Actuator(0.0, dead_time_s, 0.0, 100.0, DT_S)
    assert act.dead_time_substeps == shift
    commands = list(np.random.default_rng(1).normal(size=400))
    got = _outputs(act, commands)
    np.testing.assert_array_equal(got, np.concatenate([np.zeros(shift), commands])[:400])
    # Held over several substeps per call, the shift is still in substeps.
    act = Actuator(0.0, dead_time_s, 0.0, 100.0, DT_S)
    got = _outputs(act, commands[:80], n_sub=5)
    per_substep = np.repeat(commands[:80], 5)
    np.testing.assert_array_equal(
        got, np.concatenate([np.zeros(shift), per_substep])[: per_substep.size]
    )


def test_dead_time_then_lag() -> None:
    tau, shift = 0.1, 100
    got = _outputs(Actuator(tau, shift * DT_S, 0.0, 100.0, DT_S), [1.0] * 600)
    np.testing.assert_allclose(
        got, _step_response(np.arange(600) - shift, tau), rtol=1e-12, atol=1e-15
    )


def test_dead_band_removes_b_from_the_magnitude() -> None:
    b = 0.1
    u = np.concatenate([np.linspace(-0.5, 0.5, 201), [b, -b, b * (1 + 1e-12), -b * (1 - 1e-12)]])
    got = _outputs(Actuator(0.0, 0.0, b, 100.0, DT_S), list(u))
    np.testing.assert_array_equal(got, np.sign(u) * np.maximum(np.abs(u) - b, 0.0))


def test_limit_after_dead_band() -> None:
    b, limit = 0.1, 1.0
    u = np.linspace(-3.0, 3.0, 301)
    got = _outputs(Actuator(0.0, 0.0, b, limit, DT_S), list(u))
    np.testing.assert_array_equal(
        got, np.clip(np.sign(u) * np.maximum(np.abs(u) - b, 0.0), -limit, limit)
    )
    got = _outputs(Actuator(0.0, 0.0, 0.0, limit, DT_S), list(u))
    np.testing.assert_array_equal(got, np.clip(u, -limit, limit))


def test_limit_acts_on_the_output_not_on_the_lag_state() -> None:
    """The lag runs unlimited; the limit clips what the plant feels (the law's own limiter
    keeps commands inside it, so in the closed loop the clip is a guard)."""
    tau, limit = 0.05, 1.0
    act = Actuator(tau, 0.0, 0.0, limit, DT_S)
    _outputs(act, [10.0] * 2000)  # lag state at 10 (to 1e-17)
    got = _outputs(act, [0.0] * 300)
    i = np.arange(300)
    np.testing.assert_allclose(
        got, np.minimum(10.0 * np.exp(-(i + 1) * DT_S / tau), limit), rtol=1e-9, atol=1e-15
    )


def test_ideal_actuator_is_the_identity() -> None:
    act = Actuator(0.0, 0.0004, 0.0, 2.0, DT_S)  # dead time rounds to zero substeps
    assert act.ideal
    for u in np.random.default_rng(2).uniform(-1.9, 1.9, size=50):
        out = act.substeps(float(u), 3)
        assert out == [float(u)] * 3
    assert act.substeps(5.0, 1) == [2.0] and act.substeps(-5.0, 1) == [-2.0]


def test_batch_equals_scalar_per_element() -> None:
    n, params = 4, (0.05, 0.0237, 0.02, 0.5, DT_S)
    rng = np.random.default_rng(3)
    commands = rng.normal(scale=0.4, size=(120, n))
    batch = Actuator(*params, backend=BATCH, zero=np.zeros(n))
    got = np.array([v for u in commands for v in batch.substeps(u, 3)])
    for j in range(n):
        single = _outputs(Actuator(*params), list(commands[:, j]), n_sub=3)
        np.testing.assert_array_equal(got[:, j], single, err_msg=f'sample {j}')


def test_retired_sample_restarts_from_rest() -> None:
    n, params = 3, (0.05, 0.01, 0.0, 5.0, DT_S)
    commands = np.random.default_rng(4).normal(size=(100, n))
    batch = Actuator(*params, backend=BATCH, zero=np.zeros(n))
    for u in commands[:50]:
        batch.substeps(u, 2)
    batch.retire(np.array([False, True, False]))
    got = np.array([v for u in commands[50:] for v in batch.substeps(u, 2)])
    fresh = _outputs(Actuator(*params), list(commands[50:, 1]), n_sub=2)
    np.testing.assert_array_equal(got[:, 1], fresh)


def test_plant_stage_applies_the_configured_actuators() -> None:
    """Wiring: each actuator runs at the plant substep; the AFS dead band is in degrees."""
    cfg = with_overrides(
        Config(),
        {
            'controller.period_s': 0.005,
            'plant.max_step_s': 0.001,
            'actuators.rtv.lag_s': 0.1,
            'actuators.rtv.dead_time_s': 0.1,
            'actuators.afs.dead_band_deg': 0.05,
        },
    )
    stage = PlantStage(cfg)
    assert stage.n_sub == 5 and not stage.ideal_actuators
    mz, dc_small, dc_large = [], [], []
    for _ in range(100):
        applied = stage.actuate(0.04 * DEG, 0.0, 1000.0)
        mz.extend(applied.yaw_moment_nm)
        dc_small.extend(applied.afs_angle_rad)
    for _ in range(2):
        dc_large.extend(stage.actuate(0.3 * DEG, 0.0, 1000.0).afs_angle_rad)
    np.testing.assert_allclose(
        mz, 1000.0 * _step_response(np.arange(500) - 100, 0.1), rtol=1e-12, atol=1e-10
    )
    assert dc_small == [0.0] * 500
    np.testing.assert_allclose(dc_large, (0.3 - 0.05) * DEG, rtol=1e-12)
    assert math.isclose(stage.rtv.substep_s, 0.001)
