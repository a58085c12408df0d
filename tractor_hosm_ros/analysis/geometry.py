"""Geometry of a run: speed from the path, vehicle outlines, the ideal path, lateral offsets
(doc/model.md §2)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..core.params import Config
from .run import RunDataError, speed_from_path_mps  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class VehicleGeometry:
    """Planar points of the tractor and the implement over a run (m, rad), doc/model.md §2.

    The tractor's pose ``(x_m, y_m, heading_rad)`` is its CG; the front and rear axles are
    ``l_f,t`` ahead and ``l_r,t`` behind it, the hitch ``l_p`` behind it, all along the
    tractor heading ``ψ_t``. The implement's heading is ``ψ_i = ψ_t − θ``; its CG is ``l_f,i``
    and its axle ``l_f,i + l_r,i`` behind the hitch along ``ψ_i``.
    """

    heading_rad: np.ndarray
    implement_heading_rad: np.ndarray
    cg: np.ndarray  # (n, 2)
    front_axle: np.ndarray  # (n, 2)
    rear_axle: np.ndarray  # (n, 2)
    hitch: np.ndarray  # (n, 2)
    implement_cg: np.ndarray  # (n, 2)
    implement_axle: np.ndarray  # (n, 2)


def vehicle_geometry(cols: Mapping[str, np.ndarray], cfg: Config) -> VehicleGeometry:
    """Tractor axles, hitch and implement positions from the pose and the hitch angle."""
    v = cfg.vehicle
    psi = cols['heading_rad']
    psi_i = psi - cols['hitch_angle_rad']
    u_t = np.column_stack([np.cos(psi), np.sin(psi)])
    u_i = np.column_stack([np.cos(psi_i), np.sin(psi_i)])
    cg = np.column_stack([cols['x_m'], cols['y_m']])
    hitch = cg - v.l_p_m * u_t
    return VehicleGeometry(
        heading_rad=psi,
        implement_heading_rad=psi_i,
        cg=cg,
        front_axle=cg + v.l_f_t_m * u_t,
        rear_axle=cg - v.l_r_t_m * u_t,
        hitch=hitch,
        implement_cg=hitch - v.l_f_i_m * u_i,
        implement_axle=hitch - (v.l_f_i_m + v.l_r_i_m) * u_i,
    )


def implement_off_tracking_m(
    cols: Mapping[str, np.ndarray], cfg: Config, geo: VehicleGeometry | None = None
) -> np.ndarray:
    """The implement's off-tracking (m): signed lateral offset of its axle from the path of
    the tractor's CG (positive to the left of travel), per tick."""
    v = cfg.vehicle
    geo = geo if geo is not None else vehicle_geometry(cols, cfg)
    return lateral_offset_m(geo.cg, geo.implement_axle, v.l_p_m + v.l_f_i_m + v.l_r_i_m)


def _cumtrapz(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def ideal_path(cols: Mapping[str, np.ndarray], v_x_mps: float) -> np.ndarray:
    """Path of the ideal (reference) tractor's CG, ``(n, 2)`` in m.

    Integrates ``ψ̇ = ω_ref``, ``Ẋ = v_x cos ψ − v_y,ref sin ψ``, ``Ẏ = v_x sin ψ + v_y,ref cos ψ``
    (trapezoidal rule on the tick grid) from the run's initial pose.
    """
    t = cols['t_s']
    psi = cols['heading_rad'][0] + _cumtrapz(cols['yaw_rate_ref_rps'], t)
    vy = cols['v_y_ref_mps']
    x = cols['x_m'][0] + _cumtrapz(v_x_mps * np.cos(psi) - vy * np.sin(psi), t)
    y = cols['y_m'][0] + _cumtrapz(v_x_mps * np.sin(psi) + vy * np.cos(psi), t)
    return np.column_stack([x, y])


def lateral_offset_m(path: np.ndarray, points: np.ndarray, lag_m: float = 0.0) -> np.ndarray:
    """Signed distance (m, positive to the left of travel) of each point from a path.

    Parameters
    ----------
    path
        ``(n, 2)`` polyline in travel order (a run's path: distinct consecutive points).
    points
        ``(n, 2)`` points, ``points[k]`` recorded at the same tick as ``path[k]``.
    lag_m
        How far (m of arclength) ``points[k]`` is expected behind ``path[k]``: the start of
        the search for its foot on the path (e.g. the hitch-to-axle distance for an implement).

    Returns
    -------
    numpy.ndarray
        ``(n,)`` offsets. The foot of each point is found by Newton iterations on the arclength
        (the path is extended straight beyond its ends), so curvature radii much larger than
        the offsets are assumed, as on a field.
    """
    ds_all = np.hypot(*np.diff(path, axis=0).T)
    s_all = np.concatenate([[0.0], np.cumsum(ds_all)])  # arclength at each tick
    keep = np.concatenate([[True], ds_all > 1e-12])  # interpolation needs increasing s
    s, xy = s_all[keep], path[keep]
    if s.size < 2:
        raise RunDataError('the path does not move: no lateral offset can be computed')
    seg = np.diff(xy, axis=0)
    s_mid = 0.5 * (s[1:] + s[:-1])
    phi_mid = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))

    def foot(sq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi = np.interp(sq, s_mid, phi_mid)
        before, after = np.minimum(sq, 0.0), np.maximum(sq - s[-1], 0.0)
        x = (
            np.interp(sq, s, xy[:, 0])
            + before * math.cos(phi_mid[0])
            + after * math.cos(phi_mid[-1])
        )
        y = (
            np.interp(sq, s, xy[:, 1])
            + before * math.sin(phi_mid[0])
            + after * math.sin(phi_mid[-1])
        )
        return np.column_stack([x, y]), phi

    s_q = s_all - lag_m
    for _ in range(6):  # Newton on the arclength of the foot point
        p, phi = foot(s_q)
        d = points - p
        s_q = s_q + d[:, 0] * np.cos(phi) + d[:, 1] * np.sin(phi)
    p, phi = foot(s_q)
    d = points - p
    return -d[:, 0] * np.sin(phi) + d[:, 1] * np.cos(phi)
