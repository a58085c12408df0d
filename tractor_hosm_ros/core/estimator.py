"""Super-twisting (HOSM) estimator of the lumped uncertainty (doc/model.md §6, §7).

Per channel ``j ∈ {y, z}``, with measured tracking error ``e`` and the nominal error rate ``ν``::

    χ̇₁ = −λ₁ ⌈χ₁ − e⌋^{1/2} + χ₂ + ν
    χ̇₂ = −λ₂ sign(χ₁ − e)

``χ₁ → e`` and ``χ₂ → δ`` (the lumped uncertainty ``ė − ν``) in finite time when
``|δ̇| ≤ L`` and the gains are large enough (``λ₂ > L``, ``λ₁ ≈ 1.5√L``).

One source for a single run and a batch: the channel values are floats or ``(N,)`` arrays,
with the functions of the :mod:`.backend` given at construction.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from .backend import SCALAR, Backend
from .params import EstimatorParams


class SuperTwisting:
    """One super-twisting channel with explicit or implicit (Acary–Brogliato) update.

    Parameters
    ----------
    lambda1, lambda2
        Gains ``λ₁ > 0``, ``λ₂ > 0``.
    implicit
        ``True``: implicit Euler, no discretisation chattering; ``False``: explicit Euler,
        chattering of amplitude ≈ ``λ₂ h`` on ``χ₂``.
    backend
        Floats (:data:`~.backend.SCALAR`, default) or ``(N,)`` arrays.
    """

    def __init__(
        self, lambda1: float, lambda2: float, implicit: bool = True, backend: Backend = SCALAR
    ) -> None:
        if not (lambda1 > 0.0 and lambda2 > 0.0):
            raise ValueError(f'gains must be > 0, got λ1={lambda1!r}, λ2={lambda2!r}')
        self.lambda1 = lambda1
        self.lambda2 = lambda2
        self.implicit = implicit
        self.xp = backend
        self.chi1: Any = 0.0
        self.chi2: Any = 0.0

    def reset(self, e: Any) -> None:
        """Re-initialise at measurement ``e`` (``χ₁ = e``, ``χ₂ = 0``)."""
        self.chi1 = e
        self.chi2 = self.xp.full_like(e, 0.0)

    def retire(self, mask: Any) -> None:
        """Zero both values where ``mask`` is set (batch: samples no longer simulated)."""
        where = self.xp.where
        self.chi1 = where(mask, 0.0, self.chi1)
        self.chi2 = where(mask, 0.0, self.chi2)

    def update(self, y: Any, nu: Any, h_s: float) -> tuple[Any, Any]:
        """Advance one period ``h_s`` with new measurement ``y = e_k`` and held input ``ν``.

        Raises
        ------
        ValueError
            If ``h_s <= 0`` or is not finite.
        """
        if not (h_s > 0.0 and math.isfinite(h_s)):
            raise ValueError(f'estimator period must be > 0, got {h_s!r}')
        l1, l2 = self.lambda1, self.lambda2
        xp = self.xp
        if self.implicit:
            b = y - self.chi1 - h_s * self.chi2 - h_s * nu
            h2l2 = h_s * h_s * l2
            self.chi2 = self.chi2 + h_s * l2 * xp.clip(b / h2l2, -1.0, 1.0)
            r = xp.maximum(xp.fabs(b) - h2l2, 0.0)
            q = 2.0 * r / (h_s * l1 + xp.sqrt(h_s * h_s * l1 * l1 + 4.0 * r))
            self.chi1 = y - xp.copysign(q * q, b)
        else:
            s = self.chi1 - y
            sign = xp.sign(s)
            self.chi1 = self.chi1 + h_s * (-l1 * xp.sqrt(xp.fabs(s)) * sign + self.chi2 + nu)
            self.chi2 = self.chi2 - h_s * l2 * sign
        return self.chi1, self.chi2


class Estimate(NamedTuple):
    """Both channels: ``χ₁ ≈ e`` and ``χ₂ ≈ δ`` (lateral y in m/s, m/s²; yaw z in rad/s, rad/s²).

    Floats, or ``(N,)`` arrays for a batch.
    """

    chi1_y: Any
    chi2_y: Any
    chi1_z: Any
    chi2_z: Any


class HosmEstimator:
    """The two super-twisting channels of the paper (lateral velocity y, yaw rate z)."""

    def __init__(self, p: EstimatorParams, backend: Backend = SCALAR) -> None:
        implicit = p.discretisation == 'implicit'
        self.y = SuperTwisting(p.lambda1_y, p.lambda2_y, implicit, backend)
        self.z = SuperTwisting(p.lambda1_z, p.lambda2_z, implicit, backend)
        self.initialised = False

    def reset(self, e_y: Any, e_z: Any) -> None:
        self.y.reset(e_y)
        self.z.reset(e_z)
        self.initialised = True

    def retire(self, mask: Any) -> None:
        """Zero both channels where ``mask`` is set (batch)."""
        self.y.retire(mask)
        self.z.retire(mask)

    def update(self, e_y: Any, e_z: Any, nu_y: Any, nu_z: Any, h_s: float) -> Estimate:
        """One tick: new errors ``e_k`` and the nominal rates ``ν_{k−1}`` of the last input.

        The first call (or the first after :meth:`reset` is requested by ``initialised =
        False``) only initialises the channels at the measured error.
        """
        if not self.initialised:
            self.reset(e_y, e_z)
        else:
            self.y.update(e_y, nu_y, h_s)
            self.z.update(e_z, nu_z, h_s)
        return self.estimate

    @property
    def estimate(self) -> Estimate:
        return Estimate(self.y.chi1, self.y.chi2, self.z.chi1, self.z.chi2)
