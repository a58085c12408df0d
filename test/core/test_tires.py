"""Simplified Pacejka tire (doc/model.md §3): symmetry, slope, peak, inverse and its saturation.

The reference values are computed here from the formulas of doc/model.md §3 with the tire's
``B, C, D``; the functions under test are only ever compared against those.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest

from tractor_hosm_ros.core.params import TireParams, load_config
from tractor_hosm_ros.core.tires import cornering_stiffness, inverse_force, lateral_force

CONFIG_DIR = pathlib.Path(__file__).resolve().parents[2] / 'config'


def _shipped_tires() -> list[tuple[str, TireParams]]:
    """Every tire of every shipped configuration: nominal, true (scaled) and reference."""
    found: dict[TireParams, str] = {}
    for path in sorted(CONFIG_DIR.glob('*.yaml')):
        cfg = load_config(path)
        for owner, vehicle in (('vehicle', cfg.vehicle), ('true_vehicle', cfg.true_vehicle)):
            for axle in ('front_tire', 'rear_tire', 'implement_tire'):
                found.setdefault(getattr(vehicle, axle), f'{path.stem}.{owner}.{axle}')
        for axle in ('front_tire', 'rear_tire'):
            found.setdefault(getattr(cfg.reference, axle), f'{path.stem}.reference.{axle}')
    return [(name, tire) for tire, name in found.items()]


SHIPPED = _shipped_tires()
TIRES = pytest.mark.parametrize('tire', [t for _, t in SHIPPED], ids=[n for n, _ in SHIPPED])


def test_shipped_tires_were_found() -> None:
    # Guards the parametrisation: the paper's three axles and two reference tires at least.
    assert len(SHIPPED) >= 5


def _alpha_max(tire: TireParams) -> float:
    return math.tan(math.pi / (2.0 * tire.c)) / tire.b


@TIRES
def test_force_is_odd(tire: TireParams) -> None:
    alphas = np.concatenate([np.linspace(-1.0, 1.0, 401), [1e-9, 3e-5, 0.2, 1.3, 20.0]])
    for a in alphas:
        a = float(a)
        assert lateral_force(-a, tire) == pytest.approx(
            -lateral_force(a, tire), abs=1e-12 * tire.d_n
        )
    assert lateral_force(0.0, tire) == 0.0


@TIRES
def test_positive_slip_gives_positive_force(tire: TireParams) -> None:
    # doc/model.md §1: a positive slip angle gives a positive (leftward) lateral force.
    for a in (1e-6, 0.01, 0.5 * _alpha_max(tire), _alpha_max(tire), 0.5):
        assert lateral_force(a, tire) > 0.0


@TIRES
def test_small_slip_slope_is_bcd(tire: TireParams) -> None:
    bcd = tire.b * tire.c * tire.d_n
    eps = 1e-7
    slope = (lateral_force(eps, tire) - lateral_force(-eps, tire)) / (2.0 * eps)
    assert slope == pytest.approx(bcd, rel=1e-7)
    assert cornering_stiffness(tire) == pytest.approx(bcd, rel=1e-15)


@TIRES
def test_peak_force_d_at_alpha_max(tire: TireParams) -> None:
    a_max = _alpha_max(tire)
    assert tire.alpha_max_rad == pytest.approx(a_max, rel=1e-15)
    assert lateral_force(a_max, tire) == pytest.approx(tire.d_n, rel=1e-12)
    assert lateral_force(-a_max, tire) == pytest.approx(-tire.d_n, rel=1e-12)
    # A maximum: zero slope, lower on both sides, monotone before it.
    eps = 1e-6 * a_max
    slope = (lateral_force(a_max + eps, tire) - lateral_force(a_max - eps, tire)) / (2 * eps)
    assert abs(slope) < 1e-6 * tire.b * tire.c * tire.d_n
    assert lateral_force(0.99 * a_max, tire) < tire.d_n
    assert lateral_force(1.01 * a_max, tire) < tire.d_n
    branch = [lateral_force(float(a), tire) for a in np.linspace(0.0, a_max, 500)]
    assert all(np.diff(branch) > 0.0)
    beyond = [lateral_force(float(a), tire) for a in np.linspace(a_max, 3.0 * a_max, 500)]
    assert all(np.diff(beyond) < 0.0)


@TIRES
def test_inverse_round_trip_over_forces(tire: TireParams) -> None:
    a_max = _alpha_max(tire)
    forces = np.linspace(-tire.d_n, tire.d_n, 4001)[1:-1]  # |F| < D strictly
    alphas = []
    for f in forces:
        alpha, saturated = inverse_force(float(f), tire)
        assert not saturated
        assert abs(alpha) <= a_max * (1.0 + 1e-12)
        assert lateral_force(alpha, tire) == pytest.approx(float(f), abs=1e-9 * tire.d_n)
        alphas.append(alpha)
    # On the monotone branch the inverse is increasing and sign-preserving.
    assert all(np.diff(alphas) > 0.0)
    assert np.array_equal(np.sign(alphas), np.sign(forces))
    assert inverse_force(0.0, tire) == (0.0, False)


@TIRES
def test_inverse_round_trip_over_slip_angles(tire: TireParams) -> None:
    a_max = _alpha_max(tire)
    for a in np.linspace(-0.95 * a_max, 0.95 * a_max, 1001):
        a = float(a)
        alpha, saturated = inverse_force(lateral_force(a, tire), tire)
        assert not saturated
        assert alpha == pytest.approx(a, rel=1e-9, abs=1e-15)


@TIRES
@pytest.mark.parametrize('ratio', [1.0, 1.0 + 1e-12, 1.2, 10.0, -1.0, -1.5, -1e3])
def test_inverse_saturates_at_and_beyond_peak(tire: TireParams, ratio: float) -> None:
    alpha, saturated = inverse_force(ratio * tire.d_n, tire)
    assert saturated is True
    assert alpha == pytest.approx(math.copysign(_alpha_max(tire), ratio), rel=1e-15)


def test_inverse_of_example_value() -> None:
    # Golden value: paper front tire, half the peak force.
    # α = tan(asin(0.5)/1.4)/16 = tan(π/8.4)/16.
    tire = TireParams(16.0, 1.4, 55275.38)
    alpha, saturated = inverse_force(0.5 * 55275.38, tire)
    assert not saturated
    assert alpha == pytest.approx(math.tan(math.pi / 8.4) / 16.0, rel=1e-14)
    assert alpha == pytest.approx(0.0245294, rel=1e-5)


def test_the_compiled_curve_is_the_stage_classes_curve():
    """The kernels' Pacejka curve (compiled and uncompiled) equals :func:`pacejka` on floats
    and on the batch backend's arrays."""
    import numpy as np

    from tractor_hosm_ros.core import kernels
    from tractor_hosm_ros.core.backend import BATCH
    from tractor_hosm_ros.core.tires import pacejka

    alphas = np.linspace(-0.5, 0.5, 101)
    batch = pacejka(7.0, 1.4, 30000.0, alphas, BATCH)
    for fn in (kernels.tire_force, kernels.python_twin().tire_force):
        got = np.array([fn(7.0, 1.4, 30000.0, float(a)) for a in alphas])
        assert np.allclose(got, batch, rtol=1e-15, atol=1e-9)
        assert all(
            fn(7.0, 1.4, 30000.0, float(a)) == pacejka(7.0, 1.4, 30000.0, float(a)) for a in alphas
        )
