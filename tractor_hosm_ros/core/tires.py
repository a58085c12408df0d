"""Simplified Pacejka lateral tire force and its inverse (doc/model.md §3).

Sign convention: a positive slip angle gives a positive (leftward, REP 103) lateral force.
Plain ``math`` floats: these run several times per integration step.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from .backend import SCALAR, Backend
from .params import TireParams


def pacejka(b: float, c: float, d: Any, alpha_rad: Any, xp: Backend = SCALAR) -> Any:
    """The simplified Pacejka curve ``F = D sin(C arctan(B α))`` (N): the one definition the
    stage classes evaluate, on floats or, with the batch backend, ``(N,)`` arrays (the
    compiled kernels' :func:`.kernels.tire_force` is its compiled form, tested equal)."""
    return d * xp.sin(c * xp.atan(b * alpha_rad))


def lateral_force(alpha_rad: float, tire: TireParams) -> float:
    """Lateral force ``F = D sin(C arctan(B α))`` of ``tire`` in N."""
    return float(pacejka(tire.b, tire.c, tire.d_n, alpha_rad))


def cornering_stiffness(tire: TireParams) -> float:
    """Small-slip slope ``dF/dα`` at zero, ``B C D`` in N/rad."""
    return tire.b * tire.c * tire.d_n


class InverseResult(NamedTuple):
    """Slip angle producing a requested force, and whether it had to be saturated."""

    alpha_rad: float
    saturated: bool


def inverse_force(force_n: float, tire: TireParams) -> InverseResult:
    """Slip angle on the monotone branch ``|α| <= α_max`` that produces ``force_n``.

    ``α = tan(arcsin(F/D)/C)/B`` for ``|F| < D``; a request at or beyond the peak force
    ``D`` returns ``±α_max`` and ``saturated=True``.
    """
    ratio = force_n / tire.d_n
    if abs(ratio) >= 1.0:
        return InverseResult(math.copysign(tire.alpha_max_rad, ratio), True)
    return InverseResult(math.tan(math.asin(ratio) / tire.c) / tire.b, False)
