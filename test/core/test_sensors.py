"""Sensor channels against closed forms (``core/sensors.py``, doc/model.md §9).

A channel measures ``y_meas(t_k) = Q(y(t_k − L) + b + β_j + n_j)`` at its own rate, held
between updates, with dropped updates. Each term is checked alone against what it must be:
the exact value where the model is deterministic (ideal channel, bias, quantisation, update
instants, latency), and a statistical bound where it is random. Every statistical bound is
two-sided with a false-alarm probability of ``ALPHA = 1e-6`` for a correct model and an
arbitrary seed (chi-square for variances, binomial for counts, normal for correlations), so
none is tuned to the seeds used here.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy import stats

from tractor_hosm_ros.core.backend import BATCH
from tractor_hosm_ros.core.params import SensorChannelParams, SensorParams
from tractor_hosm_ros.core.sensors import CHANNEL_NAMES, ChannelValues, SensorChannel, Sensors

H_S = 0.01  # control period of most tests (a 100 Hz bus)
ALPHA = 1e-6  # false-alarm probability of every statistical bound
Z = stats.norm.isf(ALPHA / 2.0)  # two-sided normal quantile, ≈ 4.89


def _channel(h_s: float = H_S, seed: int = 0, index: int = 0, **params: float) -> SensorChannel:
    return SensorChannel(SensorChannelParams(**params), index, h_s, seed)


def _measure(
    ch: SensorChannel, truths: np.ndarray, h_s: float = H_S
) -> tuple[np.ndarray, np.ndarray]:
    """Measured values and ``updated`` flags at ticks ``t_k = k h`` for the true values."""
    values, updated = [], []
    for k, y in enumerate(truths):
        values.append(ch.measure(k * h_s, y))
        updated.append(ch.updated)
    return np.array(values, dtype=float), np.array(updated)


def _chi2_bounds(dof: int) -> tuple[float, float]:
    """Two-sided bounds of ``χ²_dof / dof`` at probability ``ALPHA``."""
    return (stats.chi2.ppf(ALPHA / 2.0, dof) / dof, stats.chi2.isf(ALPHA / 2.0, dof) / dof)


# --- deterministic terms ------------------------------------------------------------------


def test_ideal_channel_and_ideal_sensors_are_exact() -> None:
    ch = _channel()
    assert ch.ideal
    rng = np.random.default_rng(1)
    for k, y in enumerate(rng.normal(size=50)):
        assert ch.measure(k * H_S, float(y)) == float(y) and ch.updated
    sensors = Sensors(SensorParams(), H_S)
    assert sensors.ideal
    truth = ChannelValues(*(float(v) for v in rng.normal(size=len(CHANNEL_NAMES))))
    assert sensors.measure(0.0, truth) is truth


def test_constant_bias_is_added_exactly() -> None:
    truths = np.random.default_rng(2).normal(size=300)
    values, updated = _measure(_channel(bias=0.0123), truths)
    np.testing.assert_array_equal(values, truths + 0.0123)
    assert updated.all()


def test_quantisation_rounds_to_the_nearest_multiple() -> None:
    q = 0.01
    truths = np.random.default_rng(3).uniform(-3.0, 3.0, size=5000)
    values, _ = _measure(_channel(quantum=q), truths)
    steps = values / q
    np.testing.assert_allclose(steps, np.round(steps), rtol=0.0, atol=1e-9)
    assert np.max(np.abs(values - truths)) <= q / 2.0 * (1.0 + 1e-9)
    # The error covers the whole step (a wrong quantum, e.g. q/2, would halve it).
    assert np.max(np.abs(values - truths)) > 0.49 * q
    # With noise and bias the sum is quantised, so the output still sits on the grid.
    values, _ = _measure(_channel(quantum=q, noise_std=0.05, bias=0.003), truths)
    np.testing.assert_allclose(values / q, np.round(values / q), rtol=0.0, atol=1e-9)


@pytest.mark.parametrize(
    'h_s, rate_hz', [(0.01, 30.0), (0.001, 20.0), (0.002, 7.0), (0.01, 100.0), (0.01, 400.0)]
)
def test_updates_at_the_first_tick_at_or_after_each_instant(h_s: float, rate_hz: float) -> None:
    """Update ``j`` lands on tick ``k_j = ⌈j / (f_s h)⌉`` (exact rationals); held between."""
    n = int(round(3.0 / h_s))
    values, updated = _measure(_channel(h_s=h_s, rate_hz=rate_hz), np.arange(n, dtype=float), h_s)
    ticks_per_update = 1 / (Fraction(str(rate_hz)) * Fraction(str(h_s)))
    update_ticks = set()
    j = 0
    while (k := math.ceil(j * ticks_per_update)) < n:
        update_ticks.add(k)
        j += 1
    expected_updated = np.array([k in update_ticks for k in range(n)])
    np.testing.assert_array_equal(updated, expected_updated)
    last = np.maximum.accumulate(np.where(expected_updated, np.arange(n), 0))
    np.testing.assert_array_equal(values, last.astype(float))  # held: the last update's truth
    if rate_hz * h_s >= 1.0:
        assert expected_updated.all()


@pytest.mark.parametrize('latency_s', [0.02, 0.0237, 0.1, 0.29])
def test_latency_measures_a_ramp_exactly_late(latency_s: float) -> None:
    """A ramp is measured exactly ``L`` late (linear interpolation is exact on a ramp), and
    held at its first value while ``t_k < L``."""
    t = np.arange(400) * H_S
    ramp = 0.3 + 2.0 * t
    values, _ = _measure(_channel(latency_s=latency_s), ramp)
    expected = 0.3 + 2.0 * np.maximum(t - latency_s, 0.0)
    np.testing.assert_allclose(values, expected, rtol=0.0, atol=1e-12)


def test_latency_interpolates_linearly_between_ticks() -> None:
    """``L = (i + f) h``: ``y_meas,k = (1 − f) y_{k−i} + f y_{k−i−1}`` for any signal."""
    i, f = 2, 0.37
    y = np.random.default_rng(4).normal(size=300)
    values, _ = _measure(_channel(latency_s=(i + f) * H_S), y)
    k = np.arange(i + 1, y.size)
    np.testing.assert_allclose(
        values[k], (1.0 - f) * y[k - i] + f * y[k - i - 1], rtol=0.0, atol=1e-12
    )


def test_latency_and_rate_together_sample_the_delayed_truth() -> None:
    t = np.arange(300) * H_S
    ramp = 1.0 + 0.5 * t
    values, updated = _measure(_channel(latency_s=0.035, rate_hz=20.0), ramp)
    k_update = np.flatnonzero(updated)
    np.testing.assert_array_equal(k_update, np.arange(0, 300, 5))
    held = k_update[np.searchsorted(k_update, np.arange(300), side='right') - 1]
    np.testing.assert_allclose(
        values, 1.0 + 0.5 * np.maximum(t[held] - 0.035, 0.0), rtol=0.0, atol=1e-12
    )


# --- random terms -------------------------------------------------------------------------


@pytest.mark.parametrize('rate_hz', [0.0, 20.0])
def test_white_noise_standard_deviation(rate_hz: float) -> None:
    """Sample variance of ``n`` updates: ``(n − 1) s² / σ² ~ χ²_{n−1}``; mean ``~ N(0, σ²/n)``.
    At 20 Hz only the update ticks count (the held ticks repeat a sample)."""
    sigma, n = 0.03, 20000
    per_update = 1 if rate_hz == 0.0 else int(round(1.0 / (rate_hz * H_S)))
    truths = np.full(n * per_update, 1.5)
    values, updated = _measure(_channel(noise_std=sigma, rate_hz=rate_hz, seed=11), truths)
    noise = values[updated] - 1.5
    assert noise.size == n
    lo, hi = _chi2_bounds(n - 1)
    ratio = np.var(noise, ddof=1) / sigma**2
    assert lo <= ratio <= hi, (ratio, lo, hi)
    assert abs(noise.mean()) <= Z * sigma / math.sqrt(n)


def test_white_noise_is_white() -> None:
    """Autocorrelations at lags 1–10 within ``Z/√n``; Allan variance ``σ²/m`` at every
    averaging length ``m`` (slope −1/2 of the Allan deviation), within its own spread.

    The non-overlapping Allan variance of ``K`` block means, ``A = Σ d_i² / (2(K − 1))`` with
    ``d_i = ȳ_{i+1} − ȳ_i``, has mean ``s² = σ²/m`` for white noise and, since neighbouring
    ``d_i`` share a block (covariance ``−s²``), variance ``(3K − 4)/(K − 1)² s⁴``.
    """
    sigma, n = 0.5, 2**15
    values, _ = _measure(_channel(noise_std=sigma, seed=12), np.zeros(n))
    x = values - values.mean()
    for lag in range(1, 11):
        r = float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))
        assert abs(r) <= Z / math.sqrt(n), (lag, r)
    for m in (2**e for e in range(0, 9)):
        means = values.reshape(-1, m).mean(axis=1)
        k = means.size
        avar = float(np.sum(np.diff(means) ** 2) / (2.0 * (k - 1)))
        spread = math.sqrt(3 * k - 4) / (k - 1)
        assert abs(avar * m / sigma**2 - 1.0) <= Z * spread, (m, avar * m / sigma**2)


@pytest.mark.parametrize('rate_hz', [0.0, 20.0, 30.0, 400.0])
def test_bias_random_walk_variance_grows_as_q2_t(rate_hz: float) -> None:
    """Over an ensemble of seeds: ``β = 0`` at the first update and ``E β(t_j)² = q² t_j`` at
    the update ticks, whatever the rate (slower, off the tick grid, or faster than the ticks).
    With the mean known to be zero, ``Σ β² / (q² t) ~ χ²_N`` over ``N`` seeds."""
    q, n_seeds, n_ticks = 0.2, 3000, 201
    ch = SensorChannel(
        SensorChannelParams(bias_rw=q, rate_hz=rate_hz), 0, H_S, np.arange(n_seeds), BATCH
    )
    walk = []
    ticks = []
    for k in range(n_ticks):
        value = ch.measure(k * H_S, np.zeros(n_seeds))
        if np.all(ch.updated):
            walk.append(value.copy())
            ticks.append(k)
    np.testing.assert_array_equal(walk[0], 0.0)
    lo, hi = _chi2_bounds(n_seeds)
    t_update = np.array(ticks) * H_S
    for t_check in (0.1, 0.5, 1.0, 2.0):
        j = int(np.flatnonzero(t_update <= t_check + 1e-9)[-1])
        ratio = float(np.mean(walk[j] ** 2) / (q**2 * t_update[j]))
        assert lo <= ratio <= hi, (t_update[j], ratio, lo, hi)


def test_dropout_rate_within_binomial_bounds() -> None:
    """Each update is lost with probability ``p``, independently (also of the previous one);
    a lost update holds the last value; the first update is never lost."""
    p, n = 0.2, 20000
    truths = np.arange(n, dtype=float)  # every tick's truth is new: a hold is visible
    values, updated = _measure(_channel(dropout=p, seed=13), truths)
    assert updated[0] and values[0] == 0.0
    lost = ~updated[1:]
    held = values[1:] == values[:-1]
    np.testing.assert_array_equal(lost, held)
    np.testing.assert_array_equal(values[updated], truths[updated])
    lo, hi = (stats.binom.ppf(ALPHA / 2.0, n - 1, p), stats.binom.isf(ALPHA / 2.0, n - 1, p))
    assert lo <= lost.sum() <= hi, (lost.sum(), lo, hi)
    after_loss = lost[1:][lost[:-1]]
    m = after_loss.size
    lo, hi = (stats.binom.ppf(ALPHA / 2.0, m, p), stats.binom.isf(ALPHA / 2.0, m, p))
    assert lo <= after_loss.sum() <= hi, (after_loss.sum(), m, lo, hi)


# --- streams: seeds, channels, batch ------------------------------------------------------

NOISY = {'noise_std': 0.05, 'bias_rw': 0.01, 'dropout': 0.1}


def test_same_seed_same_sequence_and_distinct_streams() -> None:
    truths = np.zeros(700)  # more updates than one block of draws
    a, _ = _measure(_channel(seed=5, **NOISY), truths)
    b, _ = _measure(_channel(seed=5, **NOISY), truths)
    np.testing.assert_array_equal(a, b)
    other_seed, _ = _measure(_channel(seed=6, **NOISY), truths)
    other_channel, _ = _measure(_channel(seed=5, index=1, **NOISY), truths)
    assert np.all(a[1:] != other_seed[1:]) and np.all(a[1:] != other_channel[1:])
    # In Sensors every channel has its own stream.
    params = SensorParams(
        **{name: SensorChannelParams(noise_std=1.0) for name in CHANNEL_NAMES}, seed=5
    )
    measured = Sensors(params, H_S).measure(0.0, ChannelValues(*([0.0] * len(CHANNEL_NAMES))))
    assert len(set(measured)) == len(CHANNEL_NAMES)


@pytest.mark.parametrize(
    'params',
    [
        {
            'noise_std': 0.05,
            'bias': 0.01,
            'bias_rw': 0.02,
            'quantum': 0.004,
            'dropout': 0.15,
            'latency_s': 0.0237,
        },
        {
            'noise_std': 0.05,
            'bias_rw': 0.02,
            'quantum': 0.004,
            'dropout': 0.3,
            'latency_s': 0.05,
            'rate_hz': 30.0,
        },
    ],
    ids=['every-tick', '30Hz'],
)
def test_batch_channel_equals_scalar_channels(params: dict[str, float]) -> None:
    """Sample ``j`` of a batch measures exactly what a single channel with seed ``j`` does,
    value and ``updated`` flag, across more than one block of draws."""
    seeds = [0, 7, 123456]
    n = 1200
    truths = np.random.default_rng(14).normal(size=(n, len(seeds)))
    batch = SensorChannel(SensorChannelParams(**params), 3, H_S, np.array(seeds), BATCH)
    got, got_updated = [], []
    for k in range(n):
        got.append(np.array(batch.measure(k * H_S, truths[k]), copy=True))
        got_updated.append(np.broadcast_to(batch.updated, len(seeds)).copy())
    got_arr, got_upd = np.array(got), np.array(got_updated)
    for j, seed in enumerate(seeds):
        single, updated = _measure(_channel(seed=seed, index=3, **params), truths[:, j])
        np.testing.assert_array_equal(got_arr[:, j], single, err_msg=f'sample {j}')
        np.testing.assert_array_equal(got_upd[:, j], updated, err_msg=f'sample {j}')
    assert (~got_upd).any()  # dropped and held ticks were compared too
