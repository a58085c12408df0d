"""Where and how fast the tractor drives: speed profile, side slope and friction (doc/model.md §9).

These are prescribed functions of time (the slope and friction patch may be placed in metres
travelled, which is a function of time too, because the speed is prescribed). They are the
same for every sample of a batch, so they stay plain floats. The plant evaluates them at the
start of each RK4 substep (at most 1 ms) and holds them over it.
"""

from __future__ import annotations

import bisect
import csv
import math
import pathlib
from typing import NamedTuple

from .errors import ConfigError
from .params import Config, ScenarioParams, TerrainParams

G_MPS2 = 9.80665
"""Standard gravity (m/s²)."""


def load_speed_profile(path: str | pathlib.Path) -> tuple[list[float], list[float]]:
    """Read a speed profile CSV with columns ``t_s`` and ``v_x_kmh`` or ``v_x_mps``.

    Returns
    -------
    times_s, speeds_mps
        Strictly increasing times and positive speeds.

    Raises
    ------
    ConfigError
        If the file is missing, lacks the columns, or holds a value that is not a finite
        number, a time that does not increase or a speed that is not positive (the message
        names the file and line).
    """
    p = pathlib.Path(path)
    try:
        with p.open(newline='', encoding='utf-8') as fh:
            reader = csv.DictReader(fh)
            cols = reader.fieldnames or []
            if 't_s' not in cols or not ({'v_x_kmh', 'v_x_mps'} & set(cols)):
                raise ConfigError(
                    f'{p}: speed profile needs columns t_s and v_x_kmh or '
                    f'v_x_mps, found {", ".join(cols) or "none"}'
                )
            col = 'v_x_kmh' if 'v_x_kmh' in cols else 'v_x_mps'
            scale = 3.6 if col == 'v_x_kmh' else 1.0
            times: list[float] = []
            speeds: list[float] = []
            for row in reader:
                line = reader.line_num
                try:
                    t, v = float(row['t_s']), float(row[col]) / scale
                except (TypeError, ValueError) as err:
                    raise ConfigError(f'{p}:{line}: not a number: {row}') from err
                if not (math.isfinite(t) and math.isfinite(v)):
                    raise ConfigError(f'{p}:{line}: non-finite value')
                if times and t <= times[-1]:
                    raise ConfigError(f'{p}:{line}: t_s = {t:g} does not increase')
                if not v > 0.0:
                    raise ConfigError(
                        f'{p}:{line}: speed {row[col]} must be > 0 (the model '
                        'assumes forward travel)'
                    )
                times.append(t)
                speeds.append(v)
    except OSError as err:
        raise ConfigError(f'cannot read speed profile {p}: {err.strerror}') from err
    except UnicodeDecodeError as err:
        raise ConfigError(f'{p}: speed profile is not UTF-8 text ({err.reason})') from err
    if not times:
        raise ConfigError(f'{p}: speed profile has no rows')
    return times, speeds


class SpeedProfile:
    """Prescribed longitudinal speed ``v_x(t)`` (m/s) and distance travelled ``s(t)`` (m).

    ``constant``; ``ramp`` (linear between ``ramp_start_s`` and ``ramp_end_s``, constant
    before and after); ``csv`` (linear between rows, held before the first and after the
    last). The distance is the exact integral of the piecewise-linear speed.
    """

    def __init__(self, p: ScenarioParams) -> None:
        if p.speed_profile == 'csv':
            self._t, self._v = load_speed_profile(p.speed_csv_path)
        elif p.speed_profile == 'ramp':
            v0, v1 = p.v_x_kmh / 3.6, p.v_x_end_kmh / 3.6
            if p.ramp_end_s > p.ramp_start_s:
                self._t, self._v = [p.ramp_start_s, p.ramp_end_s], [v0, v1]
            else:  # a step at ramp_start_s
                self._t, self._v = [p.ramp_start_s, p.ramp_start_s + 1e-9], [v0, v1]
        else:
            self._t, self._v = [0.0], [p.v_x_mps]
        self.constant = len(self._v) == 1 or all(v == self._v[0] for v in self._v)
        # Distance at each breakpoint (trapezoids), for s(t).
        s = [self._v[0] * self._t[0]] if self._t[0] > 0.0 else [0.0]
        for j in range(1, len(self._t)):
            s.append(s[-1] + 0.5 * (self._v[j - 1] + self._v[j]) * (self._t[j] - self._t[j - 1]))
        self._s = s

    def __call__(self, t_s: float) -> float:
        """``v_x(t)`` in m/s."""
        t, v = self._t, self._v
        if self.constant or t_s <= t[0]:
            return v[0]
        if t_s >= t[-1]:
            return v[-1]
        j = bisect.bisect_right(t, t_s)
        return v[j - 1] + (v[j] - v[j - 1]) * (t_s - t[j - 1]) / (t[j] - t[j - 1])

    def distance(self, t_s: float) -> float:
        """Distance travelled since ``t = 0`` (m)."""
        t, v, s = self._t, self._v, self._s
        if t_s <= t[0]:
            return v[0] * t_s
        if t_s >= t[-1]:
            return s[-1] + v[-1] * (t_s - t[-1])
        j = bisect.bisect_right(t, t_s)
        dt = t_s - t[j - 1]
        v_t = self(t_s)
        return s[j - 1] + 0.5 * (v[j - 1] + v_t) * dt


class Ground(NamedTuple):
    """The field under the tractor at one instant."""

    g_slope_mps2: float
    """``g sin φ``: gravity's component along the slope's steepest descent (m/s²)."""
    downhill_heading_rad: float
    """``ψ_s``: field-frame heading of the steepest descent (rad)."""
    friction_factor: float
    """Factor on every tire's peak force ``D``."""
    slope_rad: float
    """``φ`` (rad)."""


class Terrain:
    """Side slope and friction as functions of time (doc/model.md §9)."""

    def __init__(self, p: TerrainParams, speed: SpeedProfile) -> None:
        self.p = p
        self.speed = speed
        self._outside = self._ground(p.slope_deg, p.friction_factor)
        self._inside = self._ground(p.patch_slope_deg, p.patch_friction_factor)
        self.has_patch = p.patch_end > p.patch_start
        self.flat = p.slope_deg == 0.0 and (not self.has_patch or p.patch_slope_deg == 0.0)
        self.uniform = not self.has_patch or self._inside == self._outside
        self.trivial = self.flat and self.uniform and p.friction_factor == 1.0
        """Flat, uniform ground with the nominal friction: no term of the plant changes."""

    def _ground(self, slope_deg: float, friction: float) -> Ground:
        phi = math.radians(slope_deg)
        return Ground(
            G_MPS2 * math.sin(phi), math.radians(self.p.downhill_heading_deg), friction, phi
        )

    def at(self, t_s: float) -> Ground:
        """The ground at time ``t_s``."""
        if self.uniform:
            return self._outside
        where = self.speed.distance(t_s) if self.p.patch_along == 'distance' else t_s
        inside = self.p.patch_start <= where < self.p.patch_end
        return self._inside if inside else self._outside


class Conditions:
    """Speed and ground of a run, evaluated per plant substep."""

    def __init__(self, cfg: Config) -> None:
        self.speed = SpeedProfile(cfg.scenario)
        self.terrain = Terrain(cfg.terrain, self.speed)
        self.trivial = self.speed.constant and self.terrain.trivial
        """Constant speed on flat, uniform ground with the nominal friction: the paper's
        world."""

    def substeps(
        self, t0_s: float, dt_s: float, n_sub: int
    ) -> tuple[list[float], list[float], list[float], list[float]]:
        """Per substep ``i`` (from ``t0 + i dt``): ``v_x``, friction factor, ``g sin φ`` and
        the downhill heading."""
        vx, mu, gs, psi = [], [], [], []
        for i in range(n_sub):
            t = t0_s + i * dt_s
            g = self.terrain.at(t)
            vx.append(self.speed(t))
            mu.append(g.friction_factor)
            gs.append(g.g_slope_mps2)
            psi.append(g.downhill_heading_rad)
        return vx, mu, gs, psi
