"""By-wire actuators between the commands and the plant (doc/model.md §9).

Each actuator (AFS steer angle, RTV yaw moment) passes its command through

    dead time T_d  →  first-order lag τ  →  dead band b  →  magnitude limit  →  plant

at the plant's substep ``dt`` (at most 1 ms). The dead time is rounded to whole substeps. The
lag is discretised exactly for a command held over a substep: the value applied during substep
``i`` is the lag's response at the end of it, ``y_i = u_i + (y_{i−1} − u_i) e^{−dt/τ}`` (so with
``τ = 0`` it is the delayed command itself). The dead band removes ``b`` from the magnitude
(``sign(y) max(|y| − b, 0)``: small commands do not move the actuator, larger ones move it by
the excess). The controller sees only its commands; the applied values are ground truth.

Values are floats, or ``(N,)`` arrays for a batch (:mod:`.backend`).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from .backend import SCALAR, Backend


class Actuator:
    """One actuator channel.

    Parameters
    ----------
    lag_s, dead_time_s, dead_band
        First-order time constant (s), dead time (s) and dead band (the channel's unit).
    limit
        Magnitude limit of the output (the channel's unit).
    substep_s
        The plant substep ``dt`` the actuator is advanced with (s).
    backend
        Floats or ``(N,)`` arrays.
    zero
        The initial command and output (``0.0``, or an ``(N,)`` array of zeros).
    """

    def __init__(
        self,
        lag_s: float,
        dead_time_s: float,
        dead_band: float,
        limit: float,
        substep_s: float,
        backend: Backend = SCALAR,
        zero: Any = 0.0,
    ) -> None:
        if not substep_s > 0.0:
            raise ValueError(f'substep must be > 0, got {substep_s!r}')
        self.xp = backend
        self.dead_time_substeps = int(round(dead_time_s / substep_s))
        self.decay = math.exp(-substep_s / lag_s) if lag_s > 0.0 else 0.0
        self.dead_band = dead_band
        self.limit = limit
        self.substep_s = substep_s
        self.ideal = self.dead_time_substeps == 0 and self.decay == 0.0 and dead_band == 0.0
        # Commands of the last dead_time_substeps substeps, oldest first.
        self._line: deque[Any] = deque([zero] * self.dead_time_substeps)
        self._y: Any = zero
        self.output: Any = zero
        """The value applied during the last substep."""

    def substeps(self, command: Any, n_sub: int) -> list[Any]:
        """Advance ``n_sub`` substeps with ``command`` held; the value applied in each."""
        if self.ideal:
            out = self.xp.clip(command, -self.limit, self.limit)
            self.output = out
            return [out] * n_sub
        xp = self.xp
        values = []
        line, a, b = self._line, self.decay, self.dead_band
        for _ in range(n_sub):
            if line:
                line.append(command)
                u = line.popleft()
            else:
                u = command
            self._y = u + (self._y - u) * a
            y = self._y
            if b > 0.0:
                y = xp.copysign(xp.maximum(xp.fabs(y) - b, 0.0), y)
            values.append(xp.clip(y, -self.limit, self.limit))
        self.output = values[-1]
        return values

    def snapshot(self) -> tuple[Any, ...]:
        """The actuator's memory, for :meth:`restore`."""
        return (deque(self._line), self._y, self.output)

    def restore(self, memory: tuple[Any, ...]) -> None:
        """Back to a :meth:`snapshot`."""
        line, self._y, self.output = memory
        self._line = deque(line)

    def preview(self, command: Any, n_sub: int) -> list[Any]:
        """What :meth:`substeps` would return for ``command`` held over ``n_sub`` substeps,
        without advancing the actuator (the commands already in its dead time come first)."""
        if self.ideal:
            out = self.xp.clip(command, -self.limit, self.limit)
            return [out] * n_sub
        xp = self.xp
        line, a, b = list(self._line), self.decay, self.dead_band
        y = self._y
        values = []
        for i in range(n_sub):
            u = line[i] if i < len(line) else command
            y = u + (y - u) * a
            v = xp.copysign(xp.maximum(xp.fabs(y) - b, 0.0), y) if b > 0.0 else y
            values.append(xp.clip(v, -self.limit, self.limit))
        return values

    def retire(self, mask: Any) -> None:
        """Zero the memory of the samples in ``mask`` (batch)."""
        where = self.xp.where
        self._line = deque(where(mask, 0.0, c) for c in self._line)
        self._y = where(mask, 0.0, self._y)
        self.output = where(mask, 0.0, self.output)
