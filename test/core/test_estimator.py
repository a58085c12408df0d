"""Super-twisting estimator (doc/model.md §6, §7) on signals with a known derivative.

Test signal: ``e(t) = e_ν(t) + e_δ(t)``. The estimator is told ``ν = ė_ν`` (known, large and
time-varying); ``δ = ė_δ`` is the "unknown" part it has to recover, with
``|δ̇| = |ë_δ| ≤ L``. Gains follow doc/model.md §2 for a bound ``L̄ = k L`` with safety factor
``k = 2``: ``λ₁ = 1.5 √L̄``, ``λ₂ = 1.1 L̄`` (so ``λ₂ > L``).

Timing convention of :meth:`SuperTwisting.update` (``y = e_k``, ``ν`` held over the last
period): the implicit update returns ``χ₁`` at ``t_k``; the explicit Euler update evaluates the
right-hand side at ``t_k`` and returns the state at ``t_{k+1}``, i.e. ``χ₁`` is then the
one-step prediction of ``e_{k+1}``.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from tractor_hosm_ros.core.estimator import Estimate, HosmEstimator, SuperTwisting
from tractor_hosm_ros.core.params import EstimatorParams

H = 0.001

# e_δ = a1 sin(w1 t) + a2 cos(w2 t)  ⇒  δ = a1 w1 cos(w1 t) − a2 w2 sin(w2 t),
# |δ̇| ≤ a1 w1² + a2 w2² = L.
A1, W1, A2, W2 = 0.5, 1.0, 0.1, 3.0
L = A1 * W1**2 + A2 * W2**2
SAFETY = 2.0
LAMBDA1 = 1.5 * math.sqrt(SAFETY * L)
LAMBDA2 = 1.1 * SAFETY * L


def e_nu(t: float) -> float:
    return 2.0 * math.sin(0.7 * t) + 0.3 * t


def nu(t: float) -> float:
    return 1.4 * math.cos(0.7 * t) + 0.3


def e_delta(t: float) -> float:
    return A1 * math.sin(W1 * t) + A2 * math.cos(W2 * t)


def delta(t: float) -> float:
    return A1 * W1 * math.cos(W1 * t) - A2 * W2 * math.sin(W2 * t)


def e(t: float) -> float:
    return e_nu(t) + e_delta(t)


def test_signal_derivatives() -> None:
    # The test signal's stated derivatives (finite differences), and the gain condition.
    for t in (0.0, 0.3, 2.0, 7.7):
        d = 1e-6
        assert (e_nu(t + d) - e_nu(t - d)) / (2 * d) == pytest.approx(nu(t), abs=1e-8)
        assert (e_delta(t + d) - e_delta(t - d)) / (2 * d) == pytest.approx(delta(t), abs=1e-8)
    ts = np.linspace(0.0, 20.0, 20001)
    dd = np.gradient([delta(float(t)) for t in ts], ts)
    assert np.abs(dd).max() <= L
    assert LAMBDA2 > L


def _run(implicit: bool, duration_s: float = 10.0) -> dict[str, np.ndarray]:
    """Feed ``y = e(t_k)`` and ``ν(t_{k−1})`` (held from the previous tick) at 1 kHz."""
    st = SuperTwisting(LAMBDA1, LAMBDA2, implicit=implicit)
    st.reset(e(0.0))
    n = int(round(duration_s / H))
    t = np.array([k * H for k in range(1, n + 1)])
    chi1 = np.empty(n)
    chi2 = np.empty(n)
    for i, tk in enumerate(t):
        chi1[i], chi2[i] = st.update(e(float(tk)), nu(float(tk) - H), H)
    # The time χ₁ refers to (module docstring).
    t_chi1 = t if implicit else t + H
    return {
        't': t,
        'chi1_err': chi1 - np.array([e(float(s)) for s in t_chi1]),
        'chi2_err': chi2 - np.array([delta(float(s)) for s in t]),
    }


@pytest.mark.parametrize('implicit', [True, False], ids=['implicit', 'explicit'])
def test_converges_in_finite_time(implicit: bool) -> None:
    run = _run(implicit)
    t, err1, err2 = run['t'], np.abs(run['chi1_err']), np.abs(run['chi2_err'])
    # Starts far off: χ₂(0) = 0 while δ(0) = a1 w1 = 0.5.
    assert err2[0] > 0.4
    tol2 = 4.0 * LAMBDA2 * H  # O(h) accuracy of χ₂ at 1 kHz (~1e-2 here)
    tol1 = 10.0 * LAMBDA2 * H * H  # O(h²) accuracy of χ₁
    converged = t >= 1.0
    assert err2[converged].max() < tol2
    assert err1[converged].max() < tol1
    # ... and it got there well before T = 1 s, with no late excursions.
    assert t[np.nonzero(err2 >= tol2)[0][-1]] < 0.5


def test_implicit_is_exactly_on_the_sliding_surface() -> None:
    # Finite time, not asymptotic: after convergence χ₁ equals the measurement exactly.
    run = _run(implicit=True)
    converged = run['t'] >= 1.0
    assert np.abs(run['chi1_err'][converged]).max() <= 1e-12
    # The residual error of χ₂ is the ν held over the period, O(h |ν̇|) ~ 1e-3.
    assert np.abs(run['chi2_err'][converged]).max() < 1.5e-3


def test_implicit_recovers_interval_mean_of_delta() -> None:
    # With the exact period-mean ν, the implicit χ₂ is the period mean of δ to round-off.
    st = SuperTwisting(LAMBDA1, LAMBDA2, implicit=True)
    st.reset(e(0.0))
    worst = 0.0
    for k in range(1, 5001):
        t, tp = k * H, (k - 1) * H
        _, chi2 = st.update(e(t), (e_nu(t) - e_nu(tp)) / H, H)
        if t >= 1.0:
            worst = max(worst, abs(chi2 - (e_delta(t) - e_delta(tp)) / H))
    assert worst < 1e-9


DELTA0 = 0.37


def _constant_delta(implicit: bool) -> tuple[np.ndarray, np.ndarray]:
    """``δ ≡ δ₀`` with a time-varying known ν (exact period mean: noise-free case)."""
    st = SuperTwisting(LAMBDA1, LAMBDA2, implicit=implicit)
    st.reset(e_nu(0.0))
    t = np.array([k * H for k in range(1, 5001)])
    chi2 = np.empty(len(t))
    for i, tk in enumerate(t):
        tk = float(tk)
        y = e_nu(tk) + DELTA0 * tk
        chi2[i] = st.update(y, (e_nu(tk) - e_nu(tk - H)) / H, H)[1]
    return t, chi2


def test_implicit_has_no_chattering() -> None:
    t, chi2 = _constant_delta(implicit=True)
    after = chi2[t >= 1.0]
    assert np.abs(after - DELTA0).max() <= 1e-9
    assert np.abs(np.diff(after)).max() <= 1e-9


def test_explicit_chatters_with_amplitude_lambda2_h() -> None:
    t, chi2 = _constant_delta(implicit=False)
    after = chi2[t >= 1.0]
    tick = np.abs(np.diff(after))
    # Each tick χ₂ moves by λ₂h (sign switching around δ₀): chattering of order λ₂h.
    assert tick.max() == pytest.approx(LAMBDA2 * H, rel=1e-9)
    assert np.median(tick) == pytest.approx(LAMBDA2 * H, rel=1e-9)
    assert LAMBDA2 * H <= np.ptp(after) <= 3.0 * LAMBDA2 * H
    assert abs(after.mean() - DELTA0) < LAMBDA2 * H  # centred on δ₀
    # Orders of magnitude more than the implicit update.
    _, chi2_implicit = _constant_delta(implicit=True)
    implicit_tick = np.abs(np.diff(chi2_implicit[t >= 1.0])).max()
    assert tick.max() > 1e5 * max(implicit_tick, 1e-300)


@pytest.mark.parametrize('implicit', [True, False], ids=['implicit', 'explicit'])
def test_single_step_solves_its_euler_equations(implicit: bool) -> None:
    # Independent of the update formulas of doc/model.md §7: the implicit step must satisfy the
    # implicit Euler equations of χ̇₁ = −λ₁⌈χ₁ − y⌋^½ + χ₂ + ν, χ̇₂ = −λ₂ sign(χ₁ − y)
    # (with sign(0) ∈ [−1, 1]); the explicit step is forward Euler of the same equations.
    rng = random.Random(3)
    l1, l2, h = 1.7, 2.3, 0.01
    sliding = 0
    for _ in range(2000):
        chi1, chi2, y, n = (rng.uniform(-1, 1) * 10 ** rng.uniform(-6, 0) for _ in range(4))
        st = SuperTwisting(l1, l2, implicit=implicit)
        st.chi1, st.chi2 = chi1, chi2
        new1, new2 = st.update(y, n, h)
        if implicit:
            s = new1 - y
            root = math.copysign(math.sqrt(abs(s)), s)
            assert new1 == pytest.approx(chi1 + h * (-l1 * root + new2 + n), abs=1e-12)
            if s != 0.0:
                assert new2 == pytest.approx(chi2 - h * l2 * math.copysign(1.0, s), abs=1e-12)
            else:
                sliding += 1
                assert abs(new2 - chi2) <= h * l2 * (1.0 + 1e-12)
        else:
            s = chi1 - y
            sign = (s > 0) - (s < 0)
            assert new1 == pytest.approx(
                chi1 + h * (-l1 * math.sqrt(abs(s)) * sign + chi2 + n), abs=1e-12
            )
            assert new2 == pytest.approx(chi2 - h * l2 * sign, abs=1e-15)
    if implicit:
        assert 100 < sliding < 1900  # both branches of the update were exercised


@pytest.mark.parametrize('implicit', [True, False], ids=['implicit', 'explicit'])
@pytest.mark.parametrize('h', [0.0, -0.001, math.nan, math.inf])
def test_refuses_bad_period(implicit: bool, h: float) -> None:
    st = SuperTwisting(1.0, 1.0, implicit=implicit)
    with pytest.raises(ValueError, match='estimator period must be > 0'):
        st.update(0.1, 0.0, h)
    assert (st.chi1, st.chi2) == (0.0, 0.0)  # state untouched


@pytest.mark.parametrize('l1, l2', [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (math.nan, 1.0)])
def test_refuses_bad_gains(l1: float, l2: float) -> None:
    with pytest.raises(ValueError, match='gains must be > 0'):
        SuperTwisting(l1, l2)


# --- HosmEstimator: two channels, reset semantics -----------------------------------------


def _params(discretisation: str = 'implicit') -> EstimatorParams:
    return EstimatorParams(
        discretisation=discretisation, lambda1_y=1.1, lambda2_y=2.2, lambda1_z=3.3, lambda2_z=4.4
    )


def test_first_update_initialises_at_the_measurement() -> None:
    est = HosmEstimator(_params())
    assert not est.initialised
    out = est.update(0.25, -0.5, nu_y=7.0, nu_z=-9.0, h_s=H)
    assert out == Estimate(0.25, 0.0, -0.5, 0.0)
    assert est.initialised
    # The second update advances, from that initial state.
    out = est.update(0.3, -0.4, nu_y=1.0, nu_z=2.0, h_s=H)
    assert out != Estimate(0.3, 0.0, -0.4, 0.0)


@pytest.mark.parametrize('discretisation', ['implicit', 'explicit'])
def test_channels_use_their_own_gains(discretisation: str) -> None:
    est = HosmEstimator(_params(discretisation))
    implicit = discretisation == 'implicit'
    ref_y = SuperTwisting(1.1, 2.2, implicit=implicit)
    ref_z = SuperTwisting(3.3, 4.4, implicit=implicit)
    est.update(0.2, -0.1, 0.0, 0.0, H)
    ref_y.reset(0.2)
    ref_z.reset(-0.1)
    for k in range(1, 200):
        ey, ez = 0.2 + 0.3 * math.sin(0.05 * k), -0.1 + 0.01 * k
        out = est.update(ey, ez, 0.5, -0.2, H)
        assert (out.chi1_y, out.chi2_y) == ref_y.update(ey, 0.5, H)
        assert (out.chi1_z, out.chi2_z) == ref_z.update(ez, -0.2, H)
    # The two channels really differ (different gains, signals).
    assert out.chi2_y != out.chi2_z


def test_reinitialises_after_a_gap() -> None:
    est = HosmEstimator(_params())
    est.update(0.0, 0.0, 0.0, 0.0, H)
    for k in range(1, 100):
        est.update(0.01 * k, -0.02 * k, 0.0, 0.0, H)
    assert est.estimate.chi2_y != 0.0
    est.initialised = False  # what a caller does after a gap in the stamps
    assert est.update(5.0, -6.0, 3.0, 3.0, H) == Estimate(5.0, 0.0, -6.0, 0.0)
    est.reset(1.0, 2.0)
    assert est.estimate == Estimate(1.0, 0.0, 2.0, 0.0)
    assert est.initialised


def test_first_update_ignores_the_period() -> None:
    # Initialisation needs no period; the next update validates it.
    est = HosmEstimator(_params())
    assert est.update(0.1, 0.2, 0.0, 0.0, 0.0) == Estimate(0.1, 0.0, 0.2, 0.0)
    with pytest.raises(ValueError, match='period'):
        est.update(0.1, 0.2, 0.0, 0.0, 0.0)
