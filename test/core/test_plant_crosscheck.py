"""Cross-check of the plant (doc/model.md §3–4) against an independent Newton–Euler formulation.

The reference below never touches ``PlantModel.accelerations``, ``mass_matrix`` or the
plant's right-hand side: it writes Newton's and Euler's laws for the two rigid bodies
separately and solves the hitch force as a Lagrange multiplier.

Derivation (REP 103: x forward, y left, z up, yaw counter-clockwise positive)
------------------------------------------------------------------------------
Tractor body frame, CG velocity ``(v_x, v_y)`` with ``v_x`` constant; yaw rate ``ω_t``.
Its inertial lateral CG acceleration is ``a_t = v̇_y + v_x ω_t``. Forces on the tractor:
front axle ``F_f`` (+ AFS increment ``Δ_f``) at ``+l_f,t``, rear axle ``F_r`` at ``−l_r,t``,
RTV moment ``M_z``, and the hitch force ``F_h`` (on the tractor, from the implement) at
``−l_p``::

    m_t a_t   = F_f + Δ_f + F_r + F_h
    J_t ω̇_t  = l_f,t (F_f + Δ_f) − l_r,t F_r − l_p F_h + M_z

Implement body frame (heading ``ψ_i = ψ_t − θ``), yaw rate ``ω_i``. The hitch velocity,
``(v_x, v_y − l_p ω_t)`` in the tractor frame, rotated by ``θ`` into the implement frame and
moved ``l_f,i`` back to the implement CG gives ``v_y,i = v_y − l_p ω_t − l_f,i ω_i + v_x θ``
(``sin θ ≈ θ``, ``cos θ ≈ 1``). Forces on the implement: ``−F_h`` at its front ``+l_f,i`` and
the axle force ``F_i`` at ``−l_r,i``::

    m_i a_i   = F_i − F_h
    J_i ω̇_i  = −l_f,i F_h − l_r,i F_i

Constraint: the hitch point has the same lateral acceleration seen from both bodies,
``a_t − l_p ω̇_t = a_i + l_f,i ω̇_i``. The centripetal terms (``l_p ω_t²``, ``l_f,i ω_i²``,
``v_y ω_t``) are longitudinal and reach the other body's lateral axis only through ``sin θ``:
products of small quantities, dropped. With ``a = (a_t, ω̇_t, a_i, ω̇_i)``, the constraint
row ``g = (1, −l_p, −1, −l_f,i)`` and ``λ = F_h``, the hitch force on the bodies is ``gᵀλ``::

    | diag(m_t, J_t, m_i, J_i)  −gᵀ | | a |   | Q |
    | g                           0 | | λ | = | 0 |

and the states follow from ``v̇_y = a_t − v_x ω_t``, ``θ̇ = ω_t − ω_i``. Eliminating ``λ``
and ``a_i`` by hand reproduces doc/model.md §4 exactly (same linearisation), so the two
formulations must agree to integration accuracy.

Slip angles (doc/model.md §3) from the per-body axle velocities:
``α_f = δ − (v_y + l_f,t ω_t)/v_x``,
``α_r = −(v_y − l_r,t ω_t)/v_x``, ``α_i = −(v_y,i − l_r,i ω_i)/v_x``. Small-angle
assumptions (paper Assumptions 1–2), the same on both sides: ``arctan(v/v_x) ≈ v/v_x``; the
front force's lateral projection ``F_f cos δ ≈ F_f`` (its longitudinal part is ignored,
``v_x`` being held); equal and opposite lateral hitch forces in both frames (``cos θ ≈ 1``,
the longitudinal hitch force times ``sin θ`` dropped); implement forward speed ``≈ v_x``.

External lateral forces: side slope (doc/model.md §9)
----------------------------------------------
On a plane inclined by ``φ`` whose steepest descent has the field heading ``ψ_s``, gravity's
in-plane component ``m g sin φ`` along the descent has, on the lateral axis of a body heading
``ψ_b``, the component ``m g sin φ sin(ψ_s − ψ_b)``. It acts at each body's CG: on the tractor
(``ψ_b = ψ``) ``F_gt = m_t g sin φ sin(ψ_s − ψ)``, on the implement (``ψ_b = ψ − θ``)
``F_gi = m_i g sin φ sin(ψ_s − ψ + θ)``. Each enters its own body's Newton equation and, being
applied at the CG, no Euler equation::

    m_t a_t   = F_f + Δ_f + F_r + F_h + F_gt
    m_i a_i   = F_i − F_h + F_gi

The heading becomes a state (``ψ̇ = ω_t``), since the forces depend on it. Friction: a factor
``μ`` on every tire's peak force (``μ D sin(C arctan(B α))``, ``B`` and ``C`` unchanged). The
package writes these as terms of ``f̄`` after eliminating ``λ`` (``(F_gt + F_gi, −l_p F_gi,
−l_f,i F_gi)``); here they are forces on bodies, so the two meet only if both are right.

Comparison
----------
Both sides get the same piecewise-constant road-wheel angle on a 1 ms grid: the rate-limited
double step of doc/model.md §8 (built here as a continuous piecewise-linear steering-wheel angle,
400 °/s, ±50°, ratio 16) sampled at each interval's midpoint. The reference integrates every
stretch of constant input with ``solve_ivp`` (DOP853, rtol 1e-12, atol 1e-14) so no step
crosses an input change; the package is ticked with ``PlantModel.step`` at 1 ms with 0.1 ms
RK4 substeps. (With its default 1 ms substep the RK4 error in ``ω_t`` is ≈ 3e-6 relative RMS,
above the 1e-6 acceptance, hence the finer substep here.) On a slope the heading is compared
too, and the package gets the slope and friction per substep (``Substeps``).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import lu_factor, lu_solve

from tractor_hosm_ros.core.params import PERTURBED_FACTORS, TireParams, VehicleParams
from tractor_hosm_ros.core.plant import ZERO_STATE, PlantModel, Substeps

DEG = math.pi / 180.0
V_X_MPS = 7.0 / 3.6
TICK_S = 1.0e-3
N_TICKS = 35_000  # 35 s
PACKAGE_SUBSTEP_S = 1.0e-4
REL_RMS_TOL = 1.0e-6
STATE_NAMES = ('v_y', 'omega_t', 'omega_i', 'theta', 'psi')

# Double step at the steering wheel (doc/model.md §8).
WHEEL_AMPLITUDE_RAD = 50.0 * DEG
WHEEL_RATE_RAD_S = 400.0 * DEG
STEERING_RATIO = 16.0
T_START_S, T_REVERSE_S, T_END_S = 1.0, 12.5, 25.0

# Force-form inputs: about 0.2° of equivalent front steer and a small RTV moment.
AFS_FORCE_N = 5000.0
YAW_MOMENT_NM = -4000.0

# Side slope of the trajectory test: 10°, downhill to the right of the initial heading, the
# tires at half their peak force (a wet field).
G_MPS2 = 9.80665
SLOPE_DEG = 10.0
DOWNHILL_RAD = -0.5 * math.pi
FRICTION = 0.5

VEHICLES = {'nominal': VehicleParams(), 'perturbed': VehicleParams().scaled(PERTURBED_FACTORS)}


# --- input -------------------------------------------------------------------------------


def steering_wheel_rad(t_s: np.ndarray) -> np.ndarray:
    """Rate-limited double step as a continuous piecewise-linear function of time (rad)."""
    a = WHEEL_AMPLITUDE_RAD
    ramp_s = a / WHEEL_RATE_RAD_S  # 0 → ±a
    knots_s = [
        0.0,
        T_START_S,
        T_START_S + ramp_s,
        T_REVERSE_S,
        T_REVERSE_S + 2.0 * ramp_s,
        T_END_S,
        T_END_S + ramp_s,
        N_TICKS * TICK_S,
    ]
    values = [0.0, 0.0, a, a, -a, -a, 0.0, 0.0]
    return np.interp(t_s, knots_s, values)


def held_road_wheel_rad() -> np.ndarray:
    """Road-wheel angle held over tick ``k`` (value at the interval midpoint), shape (N,)."""
    mid_s = (np.arange(N_TICKS) + 0.5) * TICK_S
    return steering_wheel_rad(mid_s) / STEERING_RATIO


# --- independent Newton–Euler reference --------------------------------------------------


def pacejka_n(alpha_rad: float, tire: TireParams) -> float:
    """``D sin(C arctan(B α))`` (N), written out here rather than imported."""
    return tire.d_n * np.sin(tire.c * np.arctan(tire.b * alpha_rad))


class NewtonEulerPlant:
    """Two rigid bodies joined at the hitch; hitch force solved as a Lagrange multiplier.

    Parameters
    ----------
    v
        Vehicle parameters.
    v_x_mps
        Constant forward speed (m/s).
    afs_force_n, yaw_moment_nm
        Constant AFS lateral force at the front axle (N) and RTV moment on the tractor (N·m).
    slope_rad, downhill_rad
        Side slope ``φ`` and field heading ``ψ_s`` of its steepest descent.
    friction
        Factor on every tire's peak force.
    """

    def __init__(
        self,
        v: VehicleParams,
        v_x_mps: float,
        afs_force_n: float = 0.0,
        yaw_moment_nm: float = 0.0,
        slope_rad: float = 0.0,
        downhill_rad: float = 0.0,
        friction: float = 1.0,
    ) -> None:
        self.v = v
        self.v_x = v_x_mps
        self.afs_force_n = afs_force_n
        self.yaw_moment_nm = yaw_moment_nm
        self.g_sin_phi = G_MPS2 * math.sin(slope_rad)
        self.downhill_rad = downhill_rad
        self.friction = friction
        # Constraint row on (a_t, ω̇_t, a_i, ω̇_i): hitch lateral accel (tractor − implement).
        g = np.array([1.0, -v.l_p_m, -1.0, -v.l_f_i_m])
        kkt = np.zeros((5, 5))
        kkt[:4, :4] = np.diag([v.m_t_kg, v.j_t_kgm2, v.m_i_kg, v.j_i_kgm2])
        kkt[:4, 4] = -g
        kkt[4, :4] = g
        self._kkt = lu_factor(kkt)  # constant: factor once

    def solve(self, x: np.ndarray, delta_f_rad: float, psi_rad: float = 0.0) -> np.ndarray:
        """Body accelerations and hitch force ``(a_t, ω̇_t, a_i, ω̇_i, F_h)`` at heading
        ``psi_rad``."""
        v, vx, mu = self.v, self.v_x, self.friction
        v_y, w_t, w_i, theta = x[:4]
        v_y_i = v_y - v.l_p_m * w_t - v.l_f_i_m * w_i + vx * theta  # implement CG
        alpha_f = delta_f_rad - (v_y + v.l_f_t_m * w_t) / vx
        alpha_r = -(v_y - v.l_r_t_m * w_t) / vx
        alpha_i = -(v_y_i - v.l_r_i_m * w_i) / vx
        f_front = mu * pacejka_n(alpha_f, v.front_tire) + self.afs_force_n
        f_rear = mu * pacejka_n(alpha_r, v.rear_tire)
        f_impl = mu * pacejka_n(alpha_i, v.implement_tire)
        # Lateral gravity at each CG (no moment about it): the body heads ψ or ψ − θ.
        f_gt = v.m_t_kg * self.g_sin_phi * math.sin(self.downhill_rad - psi_rad)
        f_gi = v.m_i_kg * self.g_sin_phi * math.sin(self.downhill_rad - (psi_rad - theta))
        q = np.array(
            [
                f_front + f_rear + f_gt,
                v.l_f_t_m * f_front - v.l_r_t_m * f_rear + self.yaw_moment_nm,
                f_impl + f_gi,
                -v.l_r_i_m * f_impl,
                0.0,
            ]
        )
        return lu_solve(self._kkt, q)

    def rhs(self, t_s: float, x: np.ndarray, delta_f_rad: float) -> list[float]:
        """``(v̇_y, ω̇_t, ω̇_i, θ̇)`` for ``solve_ivp``; with a fifth state ``ψ``, also
        ``ψ̇ = ω_t`` (the slope's forces depend on the heading)."""
        psi = float(x[4]) if len(x) > 4 else 0.0
        a_t, dw_t, _, dw_i, _ = self.solve(x, delta_f_rad, psi)
        out = [a_t - self.v_x * x[1], dw_t, dw_i, x[1] - x[2]]
        return out + [x[1]] if len(x) > 4 else out


# --- trajectories (cached: the force-form test reuses the open-loop run) -----------------


def _n_states(slope_deg: float, friction: float) -> int:
    """4 dynamic states; 5 (with the heading) on a slope or with a friction factor."""
    return 4 if slope_deg == 0.0 and friction == 1.0 else 5


@functools.lru_cache(maxsize=None)
def reference_trajectory(
    vehicle: str,
    afs_force_n: float = 0.0,
    yaw_moment_nm: float = 0.0,
    slope_deg: float = 0.0,
    friction: float = 1.0,
) -> np.ndarray:
    """Newton–Euler states on the tick grid, shape (N + 1, 4 or 5), from the zero state."""
    plant = NewtonEulerPlant(
        VEHICLES[vehicle],
        V_X_MPS,
        afs_force_n,
        yaw_moment_nm,
        math.radians(slope_deg),
        DOWNHILL_RAD,
        friction,
    )
    delta = held_road_wheel_rad()
    n = _n_states(slope_deg, friction)
    out = np.zeros((N_TICKS + 1, n))
    x = np.zeros(n)
    k = 0
    while k < N_TICKS:
        j = k  # [k, j] is a stretch of constant input
        while j + 1 < N_TICKS and delta[j + 1] == delta[k]:
            j += 1
        t_eval = np.arange(k + 1, j + 2) * TICK_S
        sol = solve_ivp(
            plant.rhs,
            (k * TICK_S, (j + 1) * TICK_S),
            x,
            method='DOP853',
            rtol=1e-12,
            atol=1e-14,
            t_eval=t_eval,
            args=(float(delta[k]),),
        )
        assert sol.success, sol.message
        out[k + 1 : j + 2] = sol.y.T
        x = sol.y[:, -1]
        k = j + 1
    return out


@functools.lru_cache(maxsize=None)
def package_trajectory(
    vehicle: str,
    afs_force_n: float = 0.0,
    yaw_moment_nm: float = 0.0,
    slope_deg: float = 0.0,
    friction: float = 1.0,
) -> np.ndarray:
    """``PlantModel.step`` ticked at 1 ms with the same held input, shape (N + 1, 4 or 5);
    the slope and friction given per substep."""
    plant = PlantModel(VEHICLES[vehicle], V_X_MPS)
    delta = held_road_wheel_rad()
    n = _n_states(slope_deg, friction)
    subs = None
    if n == 5:
        k_sub = PlantModel.substep_count(TICK_S, PACKAGE_SUBSTEP_S)
        g_sin = G_MPS2 * math.sin(math.radians(slope_deg))
        subs = Substeps(
            friction=[friction] * k_sub,
            g_slope_mps2=[g_sin] * k_sub,
            downhill_rad=[DOWNHILL_RAD] * k_sub,
        )
    out = np.zeros((N_TICKS + 1, n))
    x = ZERO_STATE
    for k in range(N_TICKS):
        x = plant.step(
            x, TICK_S, float(delta[k]), afs_force_n, yaw_moment_nm, PACKAGE_SUBSTEP_S, None, subs
        )
        out[k + 1] = x[:n]
    return out


def relative_rms(actual: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per state: RMS(actual − reference) / RMS(reference)."""
    return np.sqrt(np.mean((actual - reference) ** 2, axis=0)) / np.sqrt(
        np.mean(reference**2, axis=0)
    )


def _report(rel: np.ndarray) -> str:
    return ', '.join(f'{n}: {r:.2e}' for n, r in zip(STATE_NAMES, rel))


# --- tests -------------------------------------------------------------------------------


@pytest.mark.parametrize('vehicle', sorted(VEHICLES))
def test_right_hand_side_matches_newton_euler(vehicle: str) -> None:
    """Pointwise: plant derivative = Newton–Euler derivative at random states and inputs."""
    rng = np.random.default_rng(7)
    plant = PlantModel(VEHICLES[vehicle], V_X_MPS)
    for _ in range(200):
        x = rng.uniform([-0.2, -0.3, -0.3, -0.3], [0.2, 0.3, 0.3, 0.3])
        delta = float(rng.uniform(-5.0, 5.0)) * DEG
        afs, mz = float(rng.uniform(-2e4, 2e4)), float(rng.uniform(-2e4, 2e4))
        ne = NewtonEulerPlant(VEHICLES[vehicle], V_X_MPS, afs, mz)
        expected = np.array(ne.rhs(0.0, x, delta))
        # Pose (ψ, X, Y) is irrelevant to the dynamic states.
        state = (float(x[0]), float(x[1]), float(x[2]), float(x[3]), 0.3, 1.0, -2.0)
        got = np.array(list(plant.derivative(state, delta, afs, mz)[:4]))
        np.testing.assert_allclose(
            got, expected, rtol=1e-9, atol=1e-9, err_msg=f'x={x}, delta={delta}, afs={afs}, mz={mz}'
        )


@pytest.mark.slow
@pytest.mark.parametrize('vehicle', sorted(VEHICLES))
def test_open_loop_double_step_matches_newton_euler(vehicle: str) -> None:
    """35 s open-loop double step: per-state relative RMS difference <= 1e-6."""
    ref = reference_trajectory(vehicle)
    got = package_trajectory(vehicle)
    assert np.all(np.sqrt(np.mean(ref**2, axis=0)) > 1e-3)  # non-trivial response
    rel = relative_rms(got, ref)
    assert np.all(rel <= REL_RMS_TOL), f'{vehicle}: {_report(rel)}'


@pytest.mark.slow
def test_force_form_inputs_match_newton_euler() -> None:
    """Force form: constant ``Δ_f`` at the front axle and ``M_z`` on the tractor (B of §4)."""
    ref = reference_trajectory('perturbed', AFS_FORCE_N, YAW_MOMENT_NM)
    got = package_trajectory('perturbed', AFS_FORCE_N, YAW_MOMENT_NM)
    rel = relative_rms(got, ref)
    assert np.all(rel <= REL_RMS_TOL), f'force form: {_report(rel)}'
    # The inputs must matter far beyond the tolerance, or the check above proves nothing.
    effect = relative_rms(reference_trajectory('perturbed'), ref)
    assert np.all(effect > 1e3 * REL_RMS_TOL), f'input effect: {_report(effect)}'


@pytest.mark.parametrize('vehicle', sorted(VEHICLES))
def test_slope_and_friction_right_hand_side_matches_newton_euler(vehicle: str) -> None:
    """Pointwise, with lateral gravity on both bodies and a friction factor: random states,
    headings, slopes (0–20°), downhill directions, friction factors and inputs."""
    rng = np.random.default_rng(8)
    plant = PlantModel(VEHICLES[vehicle], V_X_MPS)
    for _ in range(300):
        x = rng.uniform([-0.2, -0.3, -0.3, -0.3, -math.pi], [0.2, 0.3, 0.3, 0.3, math.pi])
        delta = float(rng.uniform(-5.0, 5.0)) * DEG
        afs, mz = float(rng.uniform(-2e4, 2e4)), float(rng.uniform(-2e4, 2e4))
        slope = float(rng.uniform(0.0, 20.0)) * DEG
        down = float(rng.uniform(-math.pi, math.pi))
        mu = float(rng.uniform(0.2, 1.5))
        ne = NewtonEulerPlant(VEHICLES[vehicle], V_X_MPS, afs, mz, slope, down, mu)
        expected = np.array(ne.rhs(0.0, x, delta)[:3])
        got = np.array(
            plant.accelerations(
                *(float(c) for c in x[:4]),
                delta,
                afs,
                mz,
                None,
                mu,
                G_MPS2 * math.sin(slope),
                float(x[4]),
                down,
            )
        )
        np.testing.assert_allclose(
            got,
            expected,
            rtol=1e-9,
            atol=1e-9,
            err_msg=f'x={x}, slope={slope}, down={down}, mu={mu}',
        )


@pytest.mark.slow
def test_open_loop_double_step_on_a_wet_side_slope_matches_newton_euler() -> None:
    """35 s open-loop double step along a 10° slope at half friction, the heading a state:
    per-state relative RMS difference <= 1e-6, heading included."""
    ref = reference_trajectory('perturbed', slope_deg=SLOPE_DEG, friction=FRICTION)
    got = package_trajectory('perturbed', slope_deg=SLOPE_DEG, friction=FRICTION)
    rel = relative_rms(got, ref)
    assert np.all(rel <= REL_RMS_TOL), f'slope: {_report(rel)}'
    # The slope and the friction must matter far beyond the tolerance.
    effect = relative_rms(reference_trajectory('perturbed'), ref[:, :4])
    assert np.all(effect > 1e3 * REL_RMS_TOL), f'slope effect: {_report(effect)}'
