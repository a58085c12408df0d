"""Math backends: one source of the equations for a single run and for a batch of runs.

The plant, the estimator, the control laws and the metrics are written once, in terms of the
functions of a :class:`Backend` bound at construction:

- :data:`SCALAR` works on Python floats with :mod:`math` (a single run, the ROS nodes: the
  fastest form for one vehicle);
- :data:`BATCH` works on numpy arrays of shape ``(N,)`` (the Monte Carlo study: ``N`` true
  plants advanced in one tick, no Python loop over samples).

Arithmetic operators are the same for both, so an equation such as
``d * sin(c * atan(b * alpha))`` is one line of code whichever backend runs it. What differs is
here: the elementary functions, ``min``/``max`` (for NaN, numpy's ``fmin``/``fmax`` behave as
Python's ``min``/``max`` with a finite first argument: the NaN is passed over), and selection
(``where``: a conditional expression for floats, :func:`numpy.where` for arrays).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

Fn1 = Callable[[Any], Any]
Fn2 = Callable[[Any, Any], Any]


def _scalar_where(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _scalar_sign(x: float) -> float:
    return float((x > 0.0) - (x < 0.0))


def _scalar_full(template: Any, value: float) -> float:
    return value


def _scalar_any(mask: Any) -> bool:
    return bool(mask)


def _batch_sign(x: Any) -> Any:
    # Zero for NaN, as the scalar form (np.sign would give NaN).
    return (x > 0.0).astype(np.float64) - (x < 0.0)


@dataclass(frozen=True)
class Backend:
    """The elementary functions a core equation may call, for one kind of number.

    Attributes
    ----------
    name
        ``'scalar'`` or ``'batch'``.
    batched
        True when values are arrays of shape ``(N,)``.
    sin, cos, tan, atan, asin, sqrt, fabs, floor
        Elementary functions.
    copysign
        ``copysign(a, b)``: magnitude of ``a``, sign of ``b``.
    minimum, maximum
        Elementwise min/max; a NaN in the second argument is passed over.
    sign
        ``-1, 0, +1`` as a float.
    logical_not
        Elementwise negation of a mask.
    where
        ``where(cond, a, b)``: ``a`` where ``cond`` else ``b`` (both are evaluated).
    isfinite
        Elementwise finiteness.
    full_like
        ``full_like(template, value)``: ``value`` in the shape of ``template`` (a float for
        scalars).
    any
        True if any element of a mask is set.
    """

    name: str
    batched: bool
    sin: Fn1
    cos: Fn1
    tan: Fn1
    atan: Fn1
    asin: Fn1
    sqrt: Fn1
    fabs: Fn1
    floor: Fn1
    copysign: Fn2
    minimum: Fn2
    maximum: Fn2
    sign: Fn1
    where: Callable[[Any, Any, Any], Any]
    isfinite: Fn1
    full_like: Fn2
    any: Fn1
    logical_not: Fn1

    def clip(self, x: Any, lo: Any, hi: Any) -> Any:
        """``min(hi, max(lo, x))`` elementwise."""
        return self.minimum(hi, self.maximum(lo, x))


SCALAR = Backend(
    name='scalar',
    batched=False,
    sin=math.sin,
    cos=math.cos,
    tan=math.tan,
    atan=math.atan,
    asin=math.asin,
    sqrt=math.sqrt,
    fabs=abs,
    floor=math.floor,
    copysign=math.copysign,
    minimum=min,
    maximum=max,
    sign=_scalar_sign,
    where=_scalar_where,
    isfinite=math.isfinite,
    full_like=_scalar_full,
    any=_scalar_any,
    logical_not=operator.not_,
)
"""Python floats and :mod:`math`."""

BATCH = Backend(
    name='batch',
    batched=True,
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    atan=np.arctan,
    asin=np.arcsin,
    sqrt=np.sqrt,
    fabs=np.abs,
    floor=np.floor,
    copysign=np.copysign,
    minimum=np.fmin,
    maximum=np.fmax,
    sign=_batch_sign,
    where=np.where,
    isfinite=np.isfinite,
    full_like=np.full_like,
    any=np.any,
    logical_not=np.logical_not,
)
"""numpy arrays of shape ``(N,)``."""
