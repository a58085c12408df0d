"""Driver steering maneuvers (doc/model.md §8), defined at the steering wheel and rate limited.

A maneuver is a target steering-wheel angle ``target(t)``; :class:`SteerGenerator` samples it
once per control tick, passes it through a discrete rate limiter and divides by the steering
ratio to give the road-wheel angle ``δ_d``. Sampling on the tick grid keeps the offline
simulator and the node graph identical number for number.
"""

from __future__ import annotations

import bisect
import csv
import math
import pathlib
from typing import Callable, NamedTuple

from .errors import ConfigError
from .params import ManeuverParams
from .units import DEG


def _double_step(p: ManeuverParams) -> Callable[[float], float]:
    a = p.amplitude_deg * DEG

    def target(t: float) -> float:
        if t < p.t_start_s or t >= p.t_end_s:
            return 0.0
        return a if t < p.t_reverse_s else -a

    return target


def _step(p: ManeuverParams) -> Callable[[float], float]:
    a = p.amplitude_deg * DEG
    return lambda t: a if t >= p.t_start_s else 0.0


def _ramp(p: ManeuverParams) -> Callable[[float], float]:
    a = abs(p.amplitude_deg) * DEG
    rate = p.ramp_rate_deg_s * DEG

    def target(t: float) -> float:
        if t < p.t_start_s:
            return 0.0
        return math.copysign(min(abs(rate) * (t - p.t_start_s), a), rate)

    return target


def _sine(p: ManeuverParams) -> Callable[[float], float]:
    a = p.amplitude_deg * DEG

    def target(t: float) -> float:
        if t < p.t_start_s or t >= p.t_end_s:
            return 0.0
        return a * math.sin(2.0 * math.pi * p.frequency_hz * (t - p.t_start_s))

    return target


def _chirp(p: ManeuverParams) -> Callable[[float], float]:
    a = p.amplitude_deg * DEG
    span = max(p.t_end_s - p.t_start_s, 1e-9)
    k = (p.frequency_end_hz - p.frequency_hz) / span

    def target(t: float) -> float:
        if t < p.t_start_s or t >= p.t_end_s:
            return 0.0
        tau = t - p.t_start_s
        return a * math.sin(2.0 * math.pi * (p.frequency_hz * tau + 0.5 * k * tau * tau))

    return target


def load_profile(path: str | pathlib.Path) -> tuple[list[float], list[float]]:
    """Read a steering profile CSV with columns ``t_s`` and ``steer_wheel_deg`` or ``_rad``.

    Returns
    -------
    times_s, angles_rad
        Strictly increasing times and steering-wheel angles in rad.

    Raises
    ------
    ConfigError
        If the file is missing, lacks the columns, or holds non-numeric, non-finite or
        non-increasing values (the message names the line).
    """
    p = pathlib.Path(path)
    try:
        with p.open(newline='', encoding='utf-8') as fh:
            reader = csv.DictReader(fh)
            cols = reader.fieldnames or []
            if 't_s' not in cols or not ({'steer_wheel_deg', 'steer_wheel_rad'} & set(cols)):
                raise ConfigError(
                    f'{p}: need columns t_s and steer_wheel_deg or '
                    f'steer_wheel_rad, found {", ".join(cols) or "none"}'
                )
            col = 'steer_wheel_deg' if 'steer_wheel_deg' in cols else 'steer_wheel_rad'
            scale = DEG if col == 'steer_wheel_deg' else 1.0
            times: list[float] = []
            angles: list[float] = []
            for row in reader:
                line = reader.line_num
                try:
                    t, a = float(row['t_s']), float(row[col]) * scale
                except (TypeError, ValueError) as err:
                    raise ConfigError(f'{p}:{line}: not a number: {row}') from err
                if not (math.isfinite(t) and math.isfinite(a)):
                    raise ConfigError(f'{p}:{line}: non-finite value')
                if times and t <= times[-1]:
                    raise ConfigError(f'{p}:{line}: t_s = {t:g} does not increase')
                times.append(t)
                angles.append(a)
    except OSError as err:
        raise ConfigError(f'cannot read steering profile {p}: {err.strerror}') from err
    if not times:
        raise ConfigError(f'{p}: steering profile has no rows')
    return times, angles


def _profile(p: ManeuverParams) -> Callable[[float], float]:
    times, angles = load_profile(p.csv_path)

    def target(t: float) -> float:
        if t <= times[0]:
            return angles[0]
        if t >= times[-1]:
            return angles[-1]
        j = bisect.bisect_right(times, t)
        t0, t1 = times[j - 1], times[j]
        return angles[j - 1] + (angles[j] - angles[j - 1]) * (t - t0) / (t1 - t0)

    return target


_KINDS: dict[str, Callable[[ManeuverParams], Callable[[float], float]]] = {
    'double_step': _double_step,
    'step': _step,
    'ramp': _ramp,
    'sine': _sine,
    'chirp': _chirp,
    'csv': _profile,
}


def target_function(p: ManeuverParams) -> Callable[[float], float]:
    """Un-limited steering-wheel target ``t ↦ angle (rad)`` of maneuver ``p``."""
    return _KINDS[p.kind](p)


class RateLimiter:
    """Discrete rate limiter: each sample moves at most ``rate · (t_k − t_{k−1})``.

    The output starts at ``initial`` at time ``t0_s``.
    """

    def __init__(self, rate_per_s: float, initial: float = 0.0, t0_s: float = 0.0) -> None:
        if not rate_per_s > 0.0:
            raise ConfigError(f'rate limit must be > 0, got {rate_per_s!r}')
        self.rate_per_s = rate_per_s
        self.value = initial
        self._t = t0_s

    def update(self, t_s: float, target: float) -> float:
        step = self.rate_per_s * max(t_s - self._t, 0.0)
        self.value += min(step, max(-step, target - self.value))
        self._t = t_s
        return self.value


class SteerSample(NamedTuple):
    steer_wheel_rad: float
    road_wheel_rad: float


class SteerGenerator:
    """Driver model: rate-limited maneuver at the steering wheel, divided by the ratio."""

    def __init__(self, p: ManeuverParams) -> None:
        self.params = p
        self._target = target_function(p)
        # The wheel starts from rest at zero at t = 0.
        self._limiter = RateLimiter(p.rate_limit_deg_s * DEG)

    def sample(self, t_s: float) -> SteerSample:
        """Next sample at ``t_s``; call once per tick with non-decreasing times."""
        wheel = self._limiter.update(t_s, self._target(t_s))
        return SteerSample(wheel, wheel / self.params.steering_ratio)
