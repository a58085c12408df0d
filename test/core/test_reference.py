"""Reference ("ideal tractor") model of doc/model.md §5 against independent steady-state solutions.

The reference steady state is solved here from the two algebraic equations of doc/model.md §5 with
``ṙ = 0``, written out again from the model text (own tire formula and inverse), reduced to one
equation in the yaw rate and solved with ``brentq``:

- ``ω̇ = 0``  ⇒  ``l_f F_f = l_r F_r``;  ``v̇_y = 0``  ⇒  ``F_f + F_r = m v_x ω``;
  so ``F_r = m v_x ω l_f / L`` and ``F_f = m v_x ω l_r / L`` with ``L = l_f + l_r``;
- the slip kinematics give ``α_f − α_r = δ − L ω / v_x``.

Given ``ω``, ``α_r`` follows from the rear tire's inverse, ``α_f`` from the kinematics, and the
residual is the front tire's force minus its required share.
"""

from __future__ import annotations

import math

import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tractor_hosm_ros.core.params import ReferenceParams, TireParams, VehicleParams
from tractor_hosm_ros.core.reference import ReferenceModel

VEHICLE = VehicleParams()
REFERENCE = ReferenceParams()


def _force(alpha: float, t: TireParams) -> float:
    return t.d_n * math.sin(t.c * math.atan(t.b * alpha))


def _inverse(force: float, t: TireParams) -> float:
    return math.tan(math.asin(force / t.d_n) / t.c) / t.b


def algebraic_steady_state(delta_rad: float, v_x_mps: float) -> tuple[float, float]:
    """``(v_y, ω)`` with ``ṙ = 0`` for constant ``δ_d`` (independent of ReferenceModel)."""
    lf, lr, m = VEHICLE.l_f_t_m, VEHICLE.l_r_t_m, VEHICLE.m_t_kg
    wheelbase = lf + lr
    ft, rt = REFERENCE.front_tire, REFERENCE.rear_tire

    def residual(w: float) -> float:
        total = m * v_x_mps * w
        a_r = _inverse(total * lf / wheelbase, rt)
        a_f = a_r + delta_rad - wheelbase * w / v_x_mps
        return _force(a_f, ft) - total * lr / wheelbase

    # Largest yaw rate for which both axles can still deliver their share.
    w_max = 0.999 * min(rt.d_n * wheelbase / lf, ft.d_n * wheelbase / lr) / (m * v_x_mps)
    w = brentq(residual, 0.0, math.copysign(w_max, delta_rad), xtol=1e-16, rtol=1e-15)
    v_y = lr * w - v_x_mps * _inverse(m * v_x_mps * w * lf / wheelbase, rt)
    return v_y, w


def _simulate(delta_rad: float, v_x_mps: float, duration_s: float = 20.0) -> tuple[float, float]:
    """Step from rest to ``δ_d`` and integrate, 10 ms ticks of 1 ms RK4 substeps."""
    model = ReferenceModel(VEHICLE, REFERENCE, v_x_mps)
    r = (0.0, 0.0)
    for _ in range(int(round(duration_s / 0.01))):
        r = model.step(r, 0.01, delta_rad, 0.001)
    return r


# (speed km/h, road-wheel angle deg): the paper's point, large steer at 7 km/h, and a
# faster case where the rear axle uses more than half its peak force.
CASES = [(7.0, 3.125), (7.0, -3.125), (7.0, 20.0), (7.0, -30.0), (30.0, 10.0), (30.0, -5.0)]


def test_algebraic_solution_is_nonlinear_in_the_fast_case() -> None:
    # Guards the choice of CASES: the 30 km/h, 10 deg case is far from the linear tire.
    v_x = 30.0 / 3.6
    v_y, w = algebraic_steady_state(math.radians(10.0), v_x)
    f_r = VEHICLE.m_t_kg * v_x * w * VEHICLE.l_f_t_m / (VEHICLE.l_f_t_m + VEHICLE.l_r_t_m)
    assert f_r / REFERENCE.rear_tire.d_n > 0.5
    a_r = -(v_y - VEHICLE.l_r_t_m * w) / v_x
    linear = REFERENCE.rear_tire.b * REFERENCE.rear_tire.c * REFERENCE.rear_tire.d_n * a_r
    assert linear / f_r > 1.1  # the linear tire would overestimate the force by > 10 %


@pytest.mark.parametrize('v_kmh, delta_deg', CASES)
def test_simulated_steady_state_matches_algebraic(v_kmh: float, delta_deg: float) -> None:
    v_x = v_kmh / 3.6
    delta = math.radians(delta_deg)
    v_y_ref, w_ref = algebraic_steady_state(delta, v_x)
    v_y, w = _simulate(delta, v_x)
    assert w == pytest.approx(w_ref, rel=1e-9)
    assert v_y == pytest.approx(v_y_ref, rel=1e-9)
    # A left steer gives a left (counter-clockwise, positive) yaw rate (REP 103).
    assert math.copysign(1.0, w) == math.copysign(1.0, delta_deg)


@pytest.mark.parametrize('v_kmh', [7.0, 20.0, 40.0])
def test_small_angle_matches_linear_single_track(v_kmh: float) -> None:
    # Classic linear bicycle model with cornering stiffnesses C = B·C·D:
    #   ω = v_x δ / (L + K v_x²),  K = m (l_r C_r − l_f C_f) / (L C_f C_r)   (understeer gradient)
    #   v_y = l_r ω − v_x α_r,     α_r = m v_x ω l_f / (L C_r)
    v_x = v_kmh / 3.6
    delta = 1e-4
    lf, lr, m = VEHICLE.l_f_t_m, VEHICLE.l_r_t_m, VEHICLE.m_t_kg
    wheelbase = lf + lr
    ft, rt = REFERENCE.front_tire, REFERENCE.rear_tire
    c_f, c_r = ft.b * ft.c * ft.d_n, rt.b * rt.c * rt.d_n
    k_us = m * (lr * c_r - lf * c_f) / (wheelbase * c_f * c_r)
    w_lin = v_x * delta / (wheelbase + k_us * v_x**2)
    v_y_lin = lr * w_lin - v_x * m * v_x * w_lin * lf / (wheelbase * c_r)
    v_y, w = _simulate(delta, v_x)
    assert w == pytest.approx(w_lin, rel=1e-6)
    assert v_y == pytest.approx(v_y_lin, rel=1e-6)
    # Not the kinematic (Ackermann) yaw rate: the tire term matters at this tolerance.
    assert abs(w / (v_x * delta / wheelbase) - 1.0) > 1e-3


def test_reference_tires_make_it_oversteer() -> None:
    # With the paper's reference tires l_f C_f > l_r C_r: the gradient is negative
    # (oversteer) and the linear critical speed, ~33 m/s, is far above the config's 60 km/h,
    # so every steady state tested here is a stable one the simulation can reach.
    ft, rt = REFERENCE.front_tire, REFERENCE.rear_tire
    c_f, c_r = ft.b * ft.c * ft.d_n, rt.b * rt.c * rt.d_n
    lf, lr = VEHICLE.l_f_t_m, VEHICLE.l_r_t_m
    k_us = VEHICLE.m_t_kg * (lr * c_r - lf * c_f) / ((lf + lr) * c_f * c_r)
    assert k_us < 0.0
    assert math.sqrt((lf + lr) / -k_us) > 60.0 / 3.6


def test_derivative_at_rest_is_the_front_tire_force() -> None:
    # r = 0, δ_d = δ: only the front axle has slip α_f = δ.
    model = ReferenceModel(VEHICLE, REFERENCE, 7.0 / 3.6)
    delta = math.radians(2.0)
    f_f = _force(delta, REFERENCE.front_tire)
    dv, dw = model.derivative((0.0, 0.0), delta)
    assert dv == pytest.approx(f_f / VEHICLE.m_t_kg, rel=1e-14)
    assert dw == pytest.approx(VEHICLE.l_f_t_m * f_f / VEHICLE.j_t_kgm2, rel=1e-14)


@pytest.mark.parametrize('v_kmh, delta_deg', CASES + [(7.0, 10.0), (7.0, 15.0), (7.0, 25.0)])
def test_steady_state_method_matches_algebraic(v_kmh: float, delta_deg: float) -> None:
    # ReferenceModel.steady_state is public API: it must return the equilibrium, or fail
    # loudly, for every road-wheel angle the model can reach.
    v_x = v_kmh / 3.6
    delta = math.radians(delta_deg)
    model = ReferenceModel(VEHICLE, REFERENCE, v_x)
    v_y_ref, w_ref = algebraic_steady_state(delta, v_x)
    v_y, w = model.steady_state(delta)
    assert w == pytest.approx(w_ref, rel=1e-9)
    assert v_y == pytest.approx(v_y_ref, rel=1e-9)


def test_first_order_hold_step_follows_a_steering_ramp() -> None:
    # δ_d(t) = 25 deg/s · t for 0.5 s, fed tick by tick as (δ_k, δ_k+1) pairs, against a
    # tight stiff integration of doc/model.md §5 with the same continuous ramp.
    v_x = 7.0 / 3.6
    rate = math.radians(25.0)
    lf, lr, m, j = VEHICLE.l_f_t_m, VEHICLE.l_r_t_m, VEHICLE.m_t_kg, VEHICLE.j_t_kgm2

    def rhs(t: float, y: list[float]) -> list[float]:
        a_f = rate * t - (y[0] + lf * y[1]) / v_x
        a_r = -(y[0] - lr * y[1]) / v_x
        f_f, f_r = _force(a_f, REFERENCE.front_tire), _force(a_r, REFERENCE.rear_tire)
        return [-v_x * y[1] + (f_f + f_r) / m, (lf * f_f - lr * f_r) / j]

    exact = solve_ivp(rhs, (0.0, 0.5), [0.0, 0.0], method='Radau', rtol=1e-12, atol=1e-15).y[:, -1]
    model = ReferenceModel(VEHICLE, REFERENCE, v_x)
    h = 0.01
    r_foh = r_zoh = (0.0, 0.0)
    for k in range(50):
        r_foh = model.step(r_foh, h, rate * k * h, 0.001, rate * (k + 1) * h)
        r_zoh = model.step(r_zoh, h, rate * k * h, 0.001)
    assert r_foh == pytest.approx(tuple(exact), rel=1e-9)
    # The zero-order hold lags the ramp by half a tick: a percent-level difference here.
    assert r_zoh[1] == pytest.approx(exact[1], rel=0.05)
    assert abs(r_zoh[1] / exact[1] - 1.0) > 1e-3


@pytest.mark.parametrize('v_x', [0.0, -1.0, math.nan])
def test_refuses_non_positive_speed(v_x: float) -> None:
    with pytest.raises(ValueError, match='v_x_mps must be > 0'):
        ReferenceModel(VEHICLE, REFERENCE, v_x)
