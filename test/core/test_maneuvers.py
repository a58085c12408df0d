"""Driver maneuvers (doc/model.md §8): rate limiter, double step, other shapes and CSV profiles."""

from __future__ import annotations

import math
import pathlib
import random

import numpy as np
import pytest

from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.maneuvers import (
    RateLimiter,
    SteerGenerator,
    load_profile,
    target_function,
)
from tractor_hosm_ros.core.params import ManeuverParams, load_config

DEG = math.pi / 180.0
H = 0.001  # the control period of the paper scenario


# --- rate limiter ------------------------------------------------------------------------


def _check_limited(times: list[float], values: list[float], rate: float) -> None:
    for k in range(1, len(times)):
        dt = times[k] - times[k - 1]
        assert abs(values[k] - values[k - 1]) <= rate * dt * (1.0 + 1e-12) + 1e-15, k


def test_rate_limiter_at_1ms_never_exceeds_rate_and_reaches_target() -> None:
    rate = 400.0 * DEG
    lim = RateLimiter(rate)
    targets = [(0.0, 0.0), (0.1, 50.0 * DEG), (0.5, -50.0 * DEG), (1.0, 0.2), (1.5, 0.2)]
    times: list[float] = []
    values: list[float] = []
    reached: dict[float, float] = {}
    for k in range(2001):
        t = k * H
        target = [v for t0, v in targets if t >= t0][-1]
        value = lim.update(t, target)
        times.append(t)
        values.append(value)
        if value == target:
            reached.setdefault(target, t)
    _check_limited(times, values, rate)
    # Full rate while far from the target: 50 deg at 400 deg/s takes 0.125 s ...
    assert reached[50.0 * DEG] == pytest.approx(0.1 + 0.125, abs=1.5 * H)
    # ... 100 deg takes 0.25 s, and the target is then held exactly.
    assert reached[-50.0 * DEG] == pytest.approx(0.5 + 0.25, abs=1.5 * H)
    assert values[999] == -50.0 * DEG
    assert values[-1] == 0.2
    # Half-way up the first ramp the value is where the rate says.
    assert values[int(round(0.1625 / H))] == pytest.approx(25.0 * DEG, abs=rate * H)


def test_rate_limiter_at_irregular_times() -> None:
    rng = random.Random(7)
    rate = 2.5
    lim = RateLimiter(rate, initial=0.3, t0_s=1.0)
    t, times, values = 1.0, [1.0], [0.3]
    targets: list[float] = []
    for _ in range(3000):
        t += rng.choice([1e-5, rng.uniform(1e-4, 1e-2), rng.uniform(0.01, 0.3)])
        target = rng.choice([targets[-1] if targets else 0.0, rng.uniform(-2.0, 2.0)])
        targets.append(target)
        times.append(t)
        values.append(lim.update(t, target))
    _check_limited(times, values, rate)
    # Whenever a sample had enough time to get there, it landed exactly on the target;
    # otherwise it moved by exactly the allowed amount.
    for k in range(1, len(values)):
        if abs(targets[k - 1] - values[k - 1]) <= rate * (times[k] - times[k - 1]):
            assert values[k] == targets[k - 1]
        else:
            assert abs(values[k] - values[k - 1]) == pytest.approx(
                rate * (times[k] - times[k - 1]), rel=1e-9
            )


def test_rate_limiter_holds_when_time_does_not_advance() -> None:
    lim = RateLimiter(1.0, initial=0.0, t0_s=2.0)
    assert lim.update(2.0, 5.0) == 0.0
    assert lim.update(1.0, 5.0) == 0.0  # time going backwards never allows a step
    assert lim.update(1.5, 5.0) == pytest.approx(0.5, rel=1e-15)  # rate x (t_k - t_k-1)


@pytest.mark.parametrize('rate', [0.0, -1.0, math.nan])
def test_rate_limiter_refuses_non_positive_rate(rate: float) -> None:
    with pytest.raises(ConfigError, match='rate limit must be > 0'):
        RateLimiter(rate)


# --- double step (doc/model.md §8) --------------------------------------------------------------


@pytest.fixture(scope='module')
def double_step() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Default maneuver sampled on the 1 ms tick grid ``t_k = k h`` for 35 s."""
    gen = SteerGenerator(ManeuverParams())
    t = np.array([k * H for k in range(35001)])
    samples = [gen.sample(float(tk)) for tk in t]
    wheel = np.degrees([s.steer_wheel_rad for s in samples])
    road = np.degrees([s.road_wheel_rad for s in samples])
    return t, wheel, road


def _window(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (t >= lo - 1e-9) & (t < hi - 1e-9)


def test_double_step_levels(double_step: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    t, wheel, _ = double_step
    # 0 until 1 s; +50 deg once the 400 deg/s ramp (0.125 s) is done; -50 deg once the
    # 100 deg reversal (0.25 s) from 12.5 s is done; 0 from 25.125 s.
    assert np.all(wheel[_window(t, 0.0, 1.0)] == 0.0)
    assert np.all(wheel[_window(t, 1.126, 12.5)] == 50.0)
    assert np.all(wheel[_window(t, 12.751, 25.0)] == -50.0)
    assert np.all(wheel[_window(t, 25.126, 35.001)] == 0.0)
    # The ramps start at the step times, not before.
    assert wheel[int(round(1.0 / H))] > 0.0
    assert wheel[int(round(12.5 / H))] < 50.0
    assert wheel[int(round(25.0 / H))] > -50.0
    # ... and take the time the rate limit says (within one tick).
    first_full = t[np.argmax(wheel >= 50.0)]
    assert first_full == pytest.approx(1.125, abs=1.5 * H)
    first_neg_full = t[np.argmax(wheel <= -50.0)]
    assert first_neg_full == pytest.approx(12.75, abs=1.5 * H)
    back = t[(t > 25.0) & (wheel == 0.0)][0]
    assert back == pytest.approx(25.125, abs=1.5 * H)
    # Mid-ramp values lie on the 400 deg/s line.
    assert wheel[int(round(1.0625 / H))] == pytest.approx(25.0, abs=0.5)
    assert wheel[int(round(12.625 / H))] == pytest.approx(0.0, abs=0.5)


def test_double_step_rate_and_road_wheel(
    double_step: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    t, wheel, road = double_step
    rates = np.abs(np.diff(wheel)) / np.diff(t)
    assert rates.max() <= 400.0 * (1.0 + 1e-9)
    assert rates.max() >= 400.0 * (1.0 - 1e-9)  # the limit is actually used
    np.testing.assert_allclose(road, wheel / 16.0, rtol=1e-15, atol=1e-15)
    assert road.max() == pytest.approx(3.125, rel=1e-15)
    assert road.min() == pytest.approx(-3.125, rel=1e-15)
    assert (np.abs(np.diff(road)) / np.diff(t)).max() <= 25.0 * (1.0 + 1e-9)


def test_double_step_target_is_unlimited() -> None:
    f = target_function(ManeuverParams())
    a = 50.0 * DEG
    for t, expected in [
        (0.0, 0.0),
        (0.999, 0.0),
        (1.0, a),
        (12.499, a),
        (12.5, -a),
        (24.999, -a),
        (25.0, 0.0),
        (35.0, 0.0),
    ]:
        assert f(t) == pytest.approx(expected, abs=1e-15), t


def test_steer_generator_follows_ratio_and_amplitude() -> None:
    p = ManeuverParams(amplitude_deg=-90.0, steering_ratio=20.0, rate_limit_deg_s=900.0)
    gen = SteerGenerator(p)
    s = [gen.sample(k * H) for k in range(3001)][-1]  # t = 3 s: on the first plateau
    assert s.steer_wheel_rad == pytest.approx(-90.0 * DEG, rel=1e-15)
    assert s.road_wheel_rad == pytest.approx(-4.5 * DEG, rel=1e-15)


# --- other shapes ------------------------------------------------------------------------


def test_step_shape() -> None:
    f = target_function(ManeuverParams(kind='step', amplitude_deg=30.0, t_start_s=2.0))
    assert f(0.0) == 0.0
    assert f(1.999) == 0.0
    assert f(2.0) == pytest.approx(30.0 * DEG)
    assert f(1000.0) == pytest.approx(30.0 * DEG)


@pytest.mark.parametrize('rate_deg_s', [10.0, -25.0])
def test_ramp_shape(rate_deg_s: float) -> None:
    f = target_function(
        ManeuverParams(kind='ramp', amplitude_deg=40.0, t_start_s=1.0, ramp_rate_deg_s=rate_deg_s)
    )
    sign = math.copysign(1.0, rate_deg_s)
    t_full = 1.0 + 40.0 / abs(rate_deg_s)
    assert f(0.5) == 0.0
    assert f(1.0) == 0.0
    assert f(1.5) == pytest.approx(0.5 * rate_deg_s * DEG, rel=1e-12)
    assert f(0.5 * (1.0 + t_full)) == pytest.approx(sign * 20.0 * DEG, rel=1e-12)
    assert f(t_full + 0.1) == pytest.approx(sign * 40.0 * DEG, rel=1e-15)
    assert f(1e4) == pytest.approx(sign * 40.0 * DEG, rel=1e-15)


def test_sine_shape() -> None:
    p = ManeuverParams(
        kind='sine', amplitude_deg=20.0, frequency_hz=0.5, t_start_s=1.0, t_end_s=9.0
    )
    f = target_function(p)
    a = 20.0 * DEG
    assert f(0.99) == 0.0
    assert f(9.0) == 0.0
    assert f(20.0) == 0.0
    assert f(1.0) == pytest.approx(0.0, abs=1e-15)
    assert f(1.5) == pytest.approx(a, rel=1e-12)  # quarter period of 2 s
    assert f(2.5) == pytest.approx(-a, rel=1e-12)
    assert f(3.0) == pytest.approx(0.0, abs=1e-12)
    t = np.arange(1.0, 9.0, 1e-3)
    y = np.array([f(float(tk)) for tk in t])
    assert np.abs(y).max() == pytest.approx(a, rel=1e-6)
    crossings = t[1:][np.sign(y[1:]) != np.sign(y[:-1])]
    np.testing.assert_allclose(np.diff(crossings), 1.0, atol=2e-3)  # half period


def _crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Linearly interpolated zero crossings."""
    idx = np.nonzero(np.sign(y[1:]) * np.sign(y[:-1]) < 0)[0]
    return t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])


def test_chirp_shape_and_frequency_sweep() -> None:
    f0, f1, t0, t1 = 0.2, 1.0, 1.0, 25.0
    p = ManeuverParams(
        kind='chirp',
        amplitude_deg=10.0,
        frequency_hz=f0,
        frequency_end_hz=f1,
        t_start_s=t0,
        t_end_s=t1,
    )
    f = target_function(p)
    assert f(0.5) == 0.0
    assert f(t1) == 0.0
    assert f(t1 + 3.0) == 0.0
    assert f(t0) == pytest.approx(0.0, abs=1e-15)
    t = np.arange(t0, t1, 1e-3)
    y = np.array([f(float(tk)) for tk in t])
    assert np.abs(y).max() == pytest.approx(10.0 * DEG, rel=1e-4)
    # Instantaneous frequency from zero-crossing spacing (half periods): it sweeps linearly
    # from f0 at t_start to f1 at t_end.
    zc = _crossings(t, y)
    mid = 0.5 * (zc[1:] + zc[:-1])
    freq = 0.5 / np.diff(zc)
    expected = f0 + (f1 - f0) * (mid - t0) / (t1 - t0)
    np.testing.assert_allclose(freq, expected, rtol=0.01)
    assert freq[0] < 0.3 and freq[-1] > 0.95
    # The crossing count equals twice the number of cycles, ∫f dt = (f0 + f1)/2 · T = 14.4.
    assert len(zc) == pytest.approx(2 * 0.5 * (f0 + f1) * (t1 - t0), abs=1)


# --- CSV profiles ------------------------------------------------------------------------


def _csv(tmp_path: pathlib.Path, text: str, name: str = 'profile.csv') -> pathlib.Path:
    path = tmp_path / name
    path.write_text(text, encoding='utf-8')
    return path


def test_csv_degrees(tmp_path: pathlib.Path) -> None:
    path = _csv(tmp_path, 't_s,steer_wheel_deg\n0,0\n1,90\n3,-90\n')
    times, angles = load_profile(path)
    assert times == [0.0, 1.0, 3.0]
    np.testing.assert_allclose(angles, [0.0, math.pi / 2, -math.pi / 2], rtol=1e-15)


def test_csv_radians_and_extra_columns(tmp_path: pathlib.Path) -> None:
    path = _csv(tmp_path, 'note,t_s,steer_wheel_rad\na,0.5,0.1\nb,1.5,-0.25\n')
    times, angles = load_profile(path)
    assert times == [0.5, 1.5]
    assert angles == [0.1, -0.25]


def test_csv_interpolation_and_clamping(tmp_path: pathlib.Path) -> None:
    path = _csv(tmp_path, 't_s,steer_wheel_deg\n1,10\n2,30\n4,-10\n')
    f = target_function(ManeuverParams(kind='csv', csv_path=str(path)))
    for t, deg in [
        (0.0, 10.0),
        (1.0, 10.0),
        (1.25, 15.0),
        (1.5, 20.0),
        (2.0, 30.0),
        (3.0, 10.0),
        (3.5, 0.0),
        (4.0, -10.0),
        (100.0, -10.0),
    ]:
        assert f(t) == pytest.approx(deg * DEG, abs=1e-15), t


def test_csv_maneuver_through_config(tmp_path: pathlib.Path) -> None:
    # A relative csv_path is resolved against the config file's directory.
    sub = tmp_path / 'cfg'
    sub.mkdir()
    _csv(sub, 't_s,steer_wheel_deg\n0,0\n1,160\n', name='steer.csv')
    cfg_path = sub / 'csv.yaml'
    cfg_path.write_text(
        '/**:\n  ros__parameters:\n    maneuver:\n      kind: csv\n'
        '      csv_path: steer.csv\n      steering_ratio: 16.0\n'
        '      rate_limit_deg_s: 400.0\n',
        encoding='utf-8',
    )
    cfg = load_config(cfg_path)
    assert pathlib.Path(cfg.maneuver.csv_path) == (sub / 'steer.csv').resolve()
    gen = SteerGenerator(cfg.maneuver)
    samples = [gen.sample(k * H) for k in range(2001)]
    assert samples[500].steer_wheel_rad == pytest.approx(80.0 * DEG, rel=1e-12)
    assert samples[-1].road_wheel_rad == pytest.approx(10.0 * DEG, rel=1e-12)


@pytest.mark.parametrize(
    'text, pattern',
    [
        (
            'time,steer_wheel_deg\n0,0\n',
            r'need columns t_s and steer_wheel_deg or steer_wheel_rad, '
            r'found time, steer_wheel_deg',
        ),
        ('t_s,angle\n0,0\n', r'found t_s, angle'),
        ('', r'need columns .* found none'),
        ('t_s,steer_wheel_deg\n0,0\n1,abc\n', r'profile\.csv:3: not a number'),
        ('t_s,steer_wheel_deg\n0,0\nx,1\n', r'profile\.csv:3: not a number'),
        ('t_s,steer_wheel_deg\n0,0\n1\n', r'profile\.csv:3: not a number'),
        ('t_s,steer_wheel_deg\n0,0\n1,nan\n', r'profile\.csv:3: non-finite'),
        ('t_s,steer_wheel_deg\n0,0\n1,2\n0.5,3\n', r'profile\.csv:4: t_s = 0\.5 does not increase'),
        ('t_s,steer_wheel_deg\n0,0\n1,2\n1,3\n', r'profile\.csv:4: t_s = 1 does not increase'),
        ('t_s,steer_wheel_deg\n', r'profile\.csv: steering profile has no rows'),
    ],
    ids=[
        'missing_t_s',
        'missing_angle',
        'empty_file',
        'non_numeric_angle',
        'non_numeric_time',
        'short_row',
        'nan',
        'decreasing',
        'repeated_time',
        'header_only',
    ],
)
def test_bad_csv(tmp_path: pathlib.Path, text: str, pattern: str) -> None:
    path = _csv(tmp_path, text)
    with pytest.raises(ConfigError, match=pattern):
        load_profile(path)


def test_bad_csv_line_number_counts_blank_lines(tmp_path: pathlib.Path) -> None:
    # The error must name the physical line of the file, which is what an editor shows;
    # here the bad value is on line 5 (line 3 is blank, line 4 is fine).
    path = _csv(tmp_path, 't_s,steer_wheel_deg\n0,0\n\n1,1\n2,abc\n')
    with pytest.raises(ConfigError, match=r'profile\.csv:5: not a number'):
        load_profile(path)


def test_missing_csv(tmp_path: pathlib.Path) -> None:
    with pytest.raises(ConfigError, match=r'cannot read steering profile .*nope\.csv'):
        load_profile(tmp_path / 'nope.csv')
    with pytest.raises(ConfigError, match=r'nope\.csv'):
        SteerGenerator(ManeuverParams(kind='csv', csv_path=str(tmp_path / 'nope.csv')))
