"""Speed, ground and friction against closed forms (``core/conditions.py``, doc/model.md §9),
and how they enter the plant (``PlantModel.accelerations`` and its RK4 step).

Speed: ``v_x(t)`` constant, a ramp or linear between the rows of a CSV file, and the distance
``s(t) = ∫₀ᵗ v_x`` exactly. Ground: a side slope and a friction factor, with a patch placed in
time or in metres travelled. In the plant: the speed argument is the speed of a model built
with it; a friction factor ``f`` is a vehicle with every ``D`` times ``f``; on a side slope
the tires carry the weight's lateral component.

Steady state on a side slope (the statics of the two bodies, derived here)
--------------------------------------------------------------------------
Driving straight (``ω_t = ω_i = 0``, constant ``v_y`` and ``θ``) with heading ``ψ`` on a plane
inclined by ``φ`` whose steepest descent has the field heading ``ψ_s``: gravity pushes the
tractor CG sideways by ``F_gt = m_t g sin φ sin(ψ_s − ψ)`` and the implement CG by
``F_gi = m_i g sin φ sin(ψ_s − ψ + θ)`` (the implement heads ``ψ − θ``). The implement's
moments about the hitch (axle ``l_i = l_f,i + l_r,i`` behind it, CG ``l_f,i``) give
``F_i = −(l_f,i / l_i) F_gi``; its lateral balance the hitch force on the tractor
``F_h = F_i + F_gi``. The tractor's lateral and yaw balances ``F_f + F_r = −F_h − F_gt =: S``
and ``l_f F_f − l_r F_r = l_p F_h`` give ``F_f = (l_p F_h + l_r S)/(l_f + l_r)`` and
``F_r = (l_f S − l_p F_h)/(l_f + l_r)``. Each force fixes its slip angle on the tire's monotone
branch, ``α = tan(arcsin(F / (μ D)) / C) / B``, and with ``ω = 0`` the slip angles are
``α_r = −v_y/v_x``, ``α_f = δ − v_y/v_x``, ``α_i = −θ − v_y/v_x``. So
``v_y = −v_x α_r``, ``δ = α_f − α_r`` (the steering that holds the heading: without it the
yaw moments do not balance and the tractor turns uphill) and ``θ = α_r − α_i``; ``θ`` enters
``F_gi`` only through ``sin(· + θ)``, a contraction solved by fixed-point iteration. Along the
contour with downhill to the right (``ψ_s = ψ − 90°``) the tires carry
``F_f + F_r + F_i = −F_gt − F_gi = (m_t + m_i cos θ) g sin φ`` uphill.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
from scipy.integrate import quad

from tractor_hosm_ros.core.conditions import (
    G_MPS2,
    Conditions,
    SpeedProfile,
    Terrain,
    load_speed_profile,
)
from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import (
    PERTURBED_FACTORS,
    Config,
    PlantFactors,
    ScenarioParams,
    TerrainParams,
    TireParams,
    VehicleParams,
    with_overrides,
)
from tractor_hosm_ros.core.plant import ZERO_STATE, PlantModel, Substeps
from tractor_hosm_ros.core.tick import PlantStage

KMH = 1.0 / 3.6
DEG = math.pi / 180.0

# --- speed profiles -----------------------------------------------------------------------


def test_constant_speed_and_distance() -> None:
    speed = SpeedProfile(ScenarioParams(v_x_kmh=12.6))
    assert speed.constant
    for t in (0.0, 0.3, 17.0, 1e3):
        assert speed(t) == pytest.approx(3.5, rel=1e-15)
        assert speed.distance(t) == pytest.approx(3.5 * t, rel=1e-15)


@pytest.mark.parametrize('t0, t1', [(2.0, 8.0), (0.0, 5.0)])
def test_ramp_speed_and_distance(t0: float, t1: float) -> None:
    v0, v1 = 7.0 * KMH, 25.0 * KMH
    speed = SpeedProfile(
        ScenarioParams(
            speed_profile='ramp', v_x_kmh=7.0, v_x_end_kmh=25.0, ramp_start_s=t0, ramp_end_s=t1
        )
    )
    assert not speed.constant
    a = (v1 - v0) / (t1 - t0)
    s1 = v0 * t1 + 0.5 * a * (t1 - t0) ** 2
    for t in np.linspace(0.0, 12.0, 241):
        tau = min(max(t - t0, 0.0), t1 - t0)
        assert speed(t) == pytest.approx(v0 + a * tau, rel=1e-14)
        if t <= t0:
            s = v0 * t
        elif t <= t1:
            s = v0 * t + 0.5 * a * tau**2
        else:
            s = s1 + v1 * (t - t1)
        assert speed.distance(t) == pytest.approx(s, rel=1e-13, abs=1e-13)


def test_step_speed() -> None:
    """``ramp_end_s = ramp_start_s``: a step at ``ramp_start_s``."""
    speed = SpeedProfile(
        ScenarioParams(
            speed_profile='ramp', v_x_kmh=5.0, v_x_end_kmh=15.0, ramp_start_s=3.0, ramp_end_s=3.0
        )
    )
    assert speed(2.999) == speed(3.0) == pytest.approx(5.0 * KMH)
    assert speed(3.001) == pytest.approx(15.0 * KMH)
    assert speed.distance(10.0) == pytest.approx(5.0 * KMH * 3.0 + 15.0 * KMH * 7.0, rel=1e-9)


def _write(tmp_path: pathlib.Path, name: str, text: str | bytes) -> pathlib.Path:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding='utf-8')
    return path


@pytest.mark.parametrize('column, scale', [('v_x_kmh', KMH), ('v_x_mps', 1.0)])
def test_csv_speed_and_distance(tmp_path: pathlib.Path, column: str, scale: float) -> None:
    times = [0.5, 2.0, 3.0, 7.5]
    values = [6.0, 10.0, 10.0, 4.0]
    rows = '\n'.join(f'{t},{v}' for t, v in zip(times, values))
    path = _write(tmp_path, 'speed.csv', f't_s,{column}\n{rows}\n')
    speeds = [v * scale for v in values]
    got_times, got_speeds = load_speed_profile(path)
    assert got_times == times
    np.testing.assert_allclose(got_speeds, speeds, rtol=1e-15)
    speed = SpeedProfile(ScenarioParams(speed_profile='csv', speed_csv_path=str(path)))

    def v_x(t: float) -> float:  # linear between rows, held before and after
        return float(np.interp(t, times, speeds))

    for t in np.linspace(0.0, 10.0, 201):
        assert speed(t) == pytest.approx(v_x(t), rel=1e-14)
        exact, _ = quad(
            v_x,
            0.0,
            t,
            points=[p for p in times if p < t] or None,
            epsabs=1e-13,
            epsrel=1e-13,
            limit=200,
        )
        assert speed.distance(t) == pytest.approx(exact, rel=1e-11, abs=1e-12), t


MALFORMED = {
    'not-a-number': ('t_s,v_x_kmh\n0,7\n1,fast\n', ':3: not a number'),
    'missing-value': ('t_s,v_x_kmh\n0,7\n1,8\n2\n', ':4: not a number'),
    'time-not-increasing': ('t_s,v_x_kmh\n0,7\n0,8\n', ':3: t_s = 0 does not increase'),
    'speed-not-positive': ('t_s,v_x_mps\n0,0\n', ':2: speed 0 must be > 0'),
    'non-finite': ('t_s,v_x_kmh\n0,7\n1,nan\n', ':3: non-finite value'),
    'wrong-columns': (
        't,speed\n0,7\n',
        ': speed profile needs columns t_s and v_x_kmh or v_x_mps, found t, speed',
    ),
    'no-rows': ('t_s,v_x_kmh\n', ': speed profile has no rows'),
    'empty': ('', ': speed profile needs columns'),
    'not-utf8': (b't_s,v_x_kmh\n0,7\n1,8\xe9\n', ': speed profile is not UTF-8 text'),
}


@pytest.mark.parametrize('case', MALFORMED)
def test_malformed_speed_csv_is_refused_with_one_line(tmp_path: pathlib.Path, case: str) -> None:
    text, fragment = MALFORMED[case]
    path = _write(tmp_path, f'{case}.csv', text)
    with pytest.raises(ConfigError) as err:
        load_speed_profile(path)
    message = str(err.value)
    assert '\n' not in message
    assert message.startswith(f'{path}{fragment}'), message
    # The run refuses it the same way when it builds its conditions.
    cfg = with_overrides(
        Config(), {'scenario.speed_profile': 'csv', 'scenario.speed_csv_path': str(path)}
    )
    with pytest.raises(ConfigError, match='^' + str(path)):
        Conditions(cfg)


def test_missing_speed_csv_is_named(tmp_path: pathlib.Path) -> None:
    path = tmp_path / 'no_such_profile.csv'
    with pytest.raises(ConfigError, match=f'^cannot read speed profile {path}: No such file'):
        load_speed_profile(path)


# --- terrain ------------------------------------------------------------------------------


def test_patch_by_time() -> None:
    p = TerrainParams(
        slope_deg=2.0,
        downhill_heading_deg=-80.0,
        friction_factor=0.9,
        patch_along='time',
        patch_start=2.0,
        patch_end=5.0,
        patch_slope_deg=8.0,
        patch_friction_factor=0.4,
    )
    terrain = Terrain(p, SpeedProfile(ScenarioParams()))
    assert not terrain.trivial
    for t, inside in [
        (0.0, False),
        (1.999, False),
        (2.0, True),
        (3.3, True),
        (4.999, True),
        (5.0, False),
        (9.0, False),
    ]:
        g = terrain.at(t)
        slope, mu = (8.0, 0.4) if inside else (2.0, 0.9)
        assert g.slope_rad == pytest.approx(slope * DEG, rel=1e-15), t
        assert g.g_slope_mps2 == pytest.approx(G_MPS2 * math.sin(slope * DEG), rel=1e-15)
        assert g.friction_factor == mu
        assert g.downhill_heading_rad == pytest.approx(-80.0 * DEG, rel=1e-15)


def test_patch_by_distance_on_a_speed_ramp() -> None:
    """Patch ``[15 m, 60 m)`` under a ramp 5 → 20 km/h over 4–10 s: the tractor enters and
    leaves it when ``s(t)`` reaches each bound (closed-form inverse of the ramp's distance)."""
    scen = ScenarioParams(
        speed_profile='ramp', v_x_kmh=5.0, v_x_end_kmh=20.0, ramp_start_s=4.0, ramp_end_s=10.0
    )
    p = TerrainParams(
        patch_along='distance', patch_start=15.0, patch_end=60.0, patch_friction_factor=0.3
    )
    terrain = Terrain(p, SpeedProfile(scen))
    v0, v1, t0, t1 = 5.0 * KMH, 20.0 * KMH, 4.0, 10.0
    a = (v1 - v0) / (t1 - t0)
    s0, s1 = v0 * t0, v0 * t0 + 0.5 * (v0 + v1) * (t1 - t0)

    def time_at(s: float) -> float:
        if s <= s0:
            return s / v0
        if s <= s1:
            return t0 + (-v0 + math.sqrt(v0**2 + 2.0 * a * (s - s0))) / a
        return t1 + (s - s1) / v1

    enter, leave = time_at(15.0), time_at(60.0)
    assert t0 < enter < t1 < leave  # one bound in the ramp, one after it
    for t, mu in [
        (enter - 1e-6, 1.0),
        (enter + 1e-6, 0.3),
        (leave - 1e-6, 0.3),
        (leave + 1e-6, 1.0),
    ]:
        assert terrain.at(t).friction_factor == mu, t


def test_conditions_per_substep_and_the_paper_world() -> None:
    cfg = with_overrides(
        Config(),
        {
            'scenario.speed_profile': 'ramp',
            'scenario.v_x_end_kmh': 14.0,
            'scenario.ramp_start_s': 0.0,
            'scenario.ramp_end_s': 2.0,
            'terrain.slope_deg': 5.0,
            'terrain.patch_along': 'time',
            'terrain.patch_start': 1.0,
            'terrain.patch_end': 1.5,
            'terrain.patch_friction_factor': 0.5,
        },
    )
    cond = Conditions(cfg)
    vx, mu, gs, down = cond.substeps(0.9975, 0.001, 5)
    times = 0.9975 + 0.001 * np.arange(5)
    np.testing.assert_allclose(vx, (7.0 + 3.5 * times) * KMH, rtol=1e-14)
    assert mu == [1.0, 1.0, 1.0, 0.5, 0.5]
    # Inside the patch the ground has the patch's own slope (flat here).
    np.testing.assert_allclose(
        gs, G_MPS2 * math.sin(5.0 * DEG) * np.array([1, 1, 1, 0, 0]), rtol=1e-15
    )
    np.testing.assert_allclose(down, -90.0 * DEG, rtol=1e-15)
    assert not cond.trivial
    assert Conditions(Config()).trivial
    for change in (
        {'terrain.slope_deg': 1.0},
        {'terrain.friction_factor': 0.9},
        {'scenario.speed_profile': 'ramp', 'scenario.v_x_end_kmh': 8.0},
    ):
        assert not Conditions(with_overrides(Config(), change)).trivial, change


# --- conditions in the plant --------------------------------------------------------------

VEHICLES = {'nominal': VehicleParams(), 'perturbed': VehicleParams().scaled(PERTURBED_FACTORS)}
V_X_MPS = 7.0 * KMH


def _random_states(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(
        [-0.2, -0.3, -0.3, -0.3, -np.pi, -5 * DEG, -2e4, -2e4],
        [0.2, 0.3, 0.3, 0.3, np.pi, 5 * DEG, 2e4, 2e4],
        size=(n, 8),
    )


@pytest.mark.parametrize('vehicle', sorted(VEHICLES))
@pytest.mark.parametrize('friction', [0.2, 1.0 / 3.0, 0.6, 1.4])
def test_friction_factor_is_a_vehicle_with_every_d_scaled(vehicle: str, friction: float) -> None:
    v = VEHICLES[vehicle]
    plant = PlantModel(v, V_X_MPS)
    scaled = PlantModel(
        v.scaled(PlantFactors(d_f_t=friction, d_r_t=friction, d_r_i=friction)), V_X_MPS
    )
    for x in _random_states(100, 1):
        args = tuple(float(a) for a in x[[0, 1, 2, 3, 5, 6, 7]])
        got = plant.accelerations(*args, None, friction)
        assert got == scaled.accelerations(*args)
    # Over an RK4 step with the friction given per substep, and for a batch of plants.
    subs = Substeps(friction=[friction] * 10, g_slope_mps2=[0.0] * 10, downhill_rad=[0.0] * 10)
    x0 = (0.05, 0.1, 0.08, 0.02, 0.3, 1.0, 2.0)
    assert plant.step(x0, 0.01, 0.03, 100.0, -500.0, 0.001, 0.02, subs) == scaled.step(
        x0, 0.01, 0.03, 100.0, -500.0, 0.001, 0.02
    )
    factors = np.random.default_rng(2).uniform(0.9, 1.1, size=(5, 7))
    batch = PlantModel(v, V_X_MPS, factors)
    batch_scaled = PlantModel(v, V_X_MPS, factors * [1, 1, 1, 1, friction, friction, friction])
    xs = _random_states(5, 3).T
    np.testing.assert_allclose(
        batch.accelerations(*xs[[0, 1, 2, 3, 5, 6, 7]], None, friction),
        batch_scaled.accelerations(*xs[[0, 1, 2, 3, 5, 6, 7]]),
        rtol=1e-12,
        atol=1e-12,
    )


@pytest.mark.parametrize('v_x_mps', [0.7, 4.2, 11.1])
def test_speed_argument_is_the_model_at_that_speed(v_x_mps: float) -> None:
    v = VEHICLES['perturbed']
    plant, at_speed = PlantModel(v, V_X_MPS), PlantModel(v, v_x_mps)
    for x in _random_states(100, 4):
        args = tuple(float(a) for a in x[[0, 1, 2, 3, 5, 6, 7]])
        assert plant.accelerations(*args, v_x_mps) == at_speed.accelerations(*args)
        assert plant.drift(*args[:5], v_x_mps) == at_speed.drift(*args[:5])
    x0 = (0.05, 0.1, 0.08, 0.02, 0.3, 1.0, 2.0)
    held = Substeps(v_x_mps=(v_x_mps,))
    assert plant.step(x0, 0.01, 0.03, 100.0, -500.0, 0.001, 0.02, held) == at_speed.step(
        x0, 0.01, 0.03, 100.0, -500.0, 0.001, 0.02
    )


def test_speed_enters_every_substep() -> None:
    """A step with one speed per substep equals single-substep steps of models at each
    speed (the driver's angle held, pose included)."""
    v = VEHICLES['nominal']
    speeds = [1.5, 2.5, 4.0, 6.0, 9.0]
    x = x0 = (0.05, 0.1, 0.08, 0.02, 0.3, 1.0, 2.0)
    for s in speeds:
        x = PlantModel(v, s).step(x, 0.001, 0.03, 100.0, -500.0, 0.001)
    got = PlantModel(v, V_X_MPS).step(
        x0, 0.005, 0.03, 100.0, -500.0, 0.001, None, Substeps(v_x_mps=speeds)
    )
    assert got == x


# --- side slope ---------------------------------------------------------------------------


def _inverse_tire(force_n: float, tire: TireParams, friction: float) -> float:
    ratio = force_n / (friction * tire.d_n)
    assert abs(ratio) < 1.0, 'the steady state needs more grip than the tire has'
    return math.tan(math.asin(ratio) / tire.c) / tire.b


def slope_steady_state(
    v: VehicleParams,
    v_x: float,
    slope_rad: float,
    downhill_rad: float,
    friction: float = 1.0,
    psi_rad: float = 0.0,
) -> tuple[float, float, float, tuple[float, float, float]]:
    """``(v_y, θ, δ, (F_f, F_r, F_i))`` of straight driving on the slope (module docstring)."""
    g_sin = G_MPS2 * math.sin(slope_rad)
    lf, lr, lp, lfi = v.l_f_t_m, v.l_r_t_m, v.l_p_m, v.l_f_i_m
    l_i = lfi + v.l_r_i_m
    theta = 0.0
    for _ in range(50):
        f_gt = v.m_t_kg * g_sin * math.sin(downhill_rad - psi_rad)
        f_gi = v.m_i_kg * g_sin * math.sin(downhill_rad - psi_rad + theta)
        f_i = -(lfi / l_i) * f_gi
        f_h = f_i + f_gi
        s = -f_h - f_gt
        f_f = (lp * f_h + lr * s) / (lf + lr)
        f_r = (lf * s - lp * f_h) / (lf + lr)
        a_f = _inverse_tire(f_f, v.front_tire, friction)
        a_r = _inverse_tire(f_r, v.rear_tire, friction)
        a_i = _inverse_tire(f_i, v.implement_tire, friction)
        theta_new = a_r - a_i
        if theta_new == theta:
            break
        theta = theta_new
    return -v_x * a_r, theta, a_f - a_r, (f_f, f_r, f_i)


SLOPES = [
    ('nominal', 10.0, 1.0),
    ('perturbed', 10.0, 1.0),
    ('nominal', 10.0, 1.0 / 3.0),
    ('perturbed', 15.0, 0.6),
]


def _slope_case(
    vehicle: str, slope_deg: float, friction: float
) -> tuple[PlantModel, Substeps, tuple[float, float, float, tuple[float, ...]]]:
    v = VEHICLES[vehicle]
    phi, down = slope_deg * DEG, -90.0 * DEG
    g_sin = G_MPS2 * math.sin(phi)
    n = 10  # 10 ms steps of 1 ms RK4 substeps
    subs = Substeps(friction=[friction] * n, g_slope_mps2=[g_sin] * n, downhill_rad=[down] * n)
    return PlantModel(v, V_X_MPS), subs, slope_steady_state(v, V_X_MPS, phi, down, friction)


@pytest.mark.parametrize('vehicle, slope_deg, friction', SLOPES)
def test_side_slope_steady_state_is_an_equilibrium(
    vehicle: str, slope_deg: float, friction: float
) -> None:
    """Along the contour, downhill to the right: the tires carry ``(m_t + m_i cos θ) g sin φ``
    uphill; the statics' state has zero accelerations in the plant, and integrated for 60 s
    it stays there (no turning, no heading drift)."""
    v = VEHICLES[vehicle]
    plant, subs, (v_y, theta, delta, forces) = _slope_case(vehicle, slope_deg, friction)
    g_sin = subs.g_slope_mps2[0]
    assert sum(forces) == pytest.approx((v.m_t_kg + v.m_i_kg * math.cos(theta)) * g_sin, rel=1e-12)
    assert v_y < 0.0 and delta < 0.0  # it crabs downhill and steers against it
    acc = plant.accelerations(
        v_y, 0.0, 0.0, theta, delta, 0.0, 0.0, None, friction, g_sin, 0.0, subs.downhill_rad[0]
    )
    scale = g_sin * (1.0 + v.m_i_kg / v.m_t_kg)  # size of the terms that cancel
    np.testing.assert_allclose(acc, 0.0, atol=1e-12 * scale)
    x = (v_y, 0.0, 0.0, theta, 0.0, 0.0, 0.0)
    for _ in range(6000):
        x = plant.step(x, 0.01, delta, 0.0, 0.0, 0.001, None, subs)
    assert x[0] == pytest.approx(v_y, rel=1e-12) and x[3] == pytest.approx(theta, rel=1e-12)
    assert abs(x[1]) < 1e-15 and abs(x[2]) < 1e-15 and abs(x[4]) < 1e-13, x
    # It crabs: X = v_x t, Y = v_y t (to the round-off of 60 000 substeps).
    assert x[5] == pytest.approx(60.0 * V_X_MPS, rel=1e-9)
    assert x[6] == pytest.approx(60.0 * v_y, rel=1e-9)


@pytest.mark.parametrize('vehicle, slope_deg, friction', SLOPES)
def test_side_slope_steady_state_is_reached_from_rest(
    vehicle: str, slope_deg: float, friction: float
) -> None:
    """From rest with the holding steer the plant settles on the statics' state.

    The transient turns the tractor by a small ``Δψ`` off the contour, where the implement's
    gravity term changes by about ``θ Δψ`` and the holding steer by about ``Δψ²`` (relative):
    the settled ``v_y`` and ``θ`` equal the contour's to first order in ``Δψ``."""
    plant, subs, (v_y, theta, delta, _) = _slope_case(vehicle, slope_deg, friction)
    x = ZERO_STATE
    peak = 0.0
    for _ in range(4000):  # 40 s
        x = plant.step(x, 0.01, delta, 0.0, 0.0, 0.001, None, subs)
        peak = max(peak, abs(x[1]))
    d_psi = abs(x[4])
    assert peak > 1e-3 and d_psi < 1e-3  # a real transient; still on the contour
    assert abs(x[1]) < 1e-5 * peak and abs(x[2]) < 1e-5 * peak, x
    assert x[0] == pytest.approx(v_y, rel=d_psi)
    assert x[3] == pytest.approx(theta, rel=d_psi)


def test_side_slope_mirror_symmetry() -> None:
    """Downhill to the left is the mirror image: mirrored state, negated accelerations."""
    plant = PlantModel(VEHICLES['perturbed'], V_X_MPS)
    g_sin = G_MPS2 * math.sin(12.0 * DEG)
    for x in _random_states(50, 5):
        vy, wt, wi, th, psi, d, fz, mz = (float(a) for a in x)
        right = plant.accelerations(
            vy, wt, wi, th, d, fz, mz, None, 0.7, g_sin, psi, psi - 0.5 * math.pi
        )
        left = plant.accelerations(
            -vy, -wt, -wi, -th, -d, -fz, -mz, None, 0.7, g_sin, -psi, -psi + 0.5 * math.pi
        )
        np.testing.assert_allclose(left, [-a for a in right], rtol=1e-12, atol=1e-12)


def test_accelerometer_reads_the_tilt_at_the_slope_steady_state() -> None:
    """At rest in yaw on the slope the lateral specific force is ``g sin φ`` (uphill): the
    accelerometer feels the tilt, not an acceleration."""
    cfg = with_overrides(
        Config(),
        {'plant.model': 'nominal', 'terrain.slope_deg': 10.0, 'terrain.friction_factor': 0.5},
    )
    stage = PlantStage(cfg)
    v_y, theta, delta, _ = slope_steady_state(
        cfg.true_vehicle, cfg.scenario.v_x_mps, 10.0 * DEG, -90.0 * DEG, 0.5
    )
    stage.x = (v_y, 0.0, 0.0, theta, 0.0, 0.0, 0.0)
    stage.advance(cfg.controller.period_s, delta, delta, 0.0, 0.0, 0.0)  # steering held
    truth = stage.truth(delta)
    assert truth.tractor_a_y == pytest.approx(G_MPS2 * math.sin(10.0 * DEG), rel=1e-10)
    assert truth.tractor_v_y == pytest.approx(v_y, rel=1e-10)
    assert truth.hitch_angle == pytest.approx(theta, rel=1e-10)
