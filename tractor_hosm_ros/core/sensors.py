"""What the tractor measures: sample rate, latency, noise, bias, quantisation, dropouts
(doc/model.md §9).

A channel turns the true value ``y`` of one quantity into the measurement a bus would carry:

    y_meas(t_k) = Q( y(t_k − L) + b + β_j + n_j )

updated at the channel's own rate (the first control tick at or after each update instant
``j / f_s``; at every tick for ``rate_hz = 0``) and held between updates. ``L`` is the latency
(the truth is interpolated linearly between control ticks), ``b`` a constant bias, ``β`` a
bias random walk sampled at the update ticks ``t_j`` (``β_0 = 0``,
``β_j = β_{j−1} + q √(t_j − t_{j−1}) w_j``, so ``Var β(t_j) = q² t_j`` at any rate), ``n_j``
white noise of standard deviation ``σ`` per update, ``Q`` rounding to a multiple of the
quantum; an update is lost with probability ``p`` (the last value is held and its age grows).

Randomness is seeded and deterministic: every channel has its own stream
(``numpy.random.default_rng([seed, channel])``), drawn in fixed blocks of three numbers per
update (noise, random walk, dropout), so the offline run, the node graph and a sample of the
Monte Carlo study with the same seed measure the same values. A batch has one stream per
sample and channel (the sample's seed).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from .backend import SCALAR, Backend
from .params import SENSOR_CHANNELS, SensorChannelParams, SensorParams

BLOCK_UPDATES = 512
"""Updates whose random numbers a channel draws at once."""

CHANNEL_NAMES: tuple[str, ...] = tuple(SENSOR_CHANNELS)


class SensorChannel:
    """One measured quantity of one vehicle (floats) or a batch (``(N,)`` arrays).

    Parameters
    ----------
    p
        The channel's parameters.
    index
        The channel's number in :data:`CHANNEL_NAMES` (its random stream).
    period_s
        The control period: the grid the channel is sampled on.
    seeds
        The seed (an int) of one vehicle, or the ``(N,)`` seeds of a batch.
    backend
        Floats or arrays.
    """

    def __init__(
        self,
        p: SensorChannelParams,
        index: int,
        period_s: float,
        seeds: Any,
        backend: Backend = SCALAR,
    ) -> None:
        self.p = p
        self.xp = backend
        self.h = period_s
        self.ideal = (
            p.rate_hz == 0.0
            and p.latency_s == 0.0
            and p.noise_std == 0.0
            and p.bias == 0.0
            and p.bias_rw == 0.0
            and p.quantum == 0.0
            and p.dropout == 0.0
        )
        self.random = p.noise_std > 0.0 or p.bias_rw > 0.0 or p.dropout > 0.0
        if backend.batched:
            self._rngs = [np.random.default_rng([int(s), index]) for s in np.atleast_1d(seeds)]
        else:
            self._rngs = [np.random.default_rng([int(seeds), index])]
        self._block: np.ndarray | None = None
        self._j = BLOCK_UPDATES
        # Latency: truth at the last ticks, newest last (enough to interpolate t_k − L).
        self._lag_ticks = p.latency_s / period_s
        self._history: deque[Any] = deque(maxlen=int(math.ceil(self._lag_ticks)) + 2)
        self._update_dt = 1.0 / p.rate_hz if p.rate_hz > 0.0 else period_s
        self._next_update_s = 0.0
        self._walk: Any = 0.0
        self._last_update_s: float | None = None
        self.value: Any = None
        """The last measurement (held between updates)."""
        self.updated = False
        """Whether the last :meth:`measure` took a new sample (not held, not dropped); per
        sample in a batch."""

    def _draws(self) -> tuple[Any, Any, Any]:
        """Noise, random-walk and dropout numbers of the next update."""
        if self._j >= BLOCK_UPDATES:
            # Per update: a normal for the noise, a normal for the random walk, a uniform
            # for the dropout, drawn in this order from each stream.
            blocks = [
                np.column_stack(
                    (rng.standard_normal((BLOCK_UPDATES, 2)), rng.random(BLOCK_UPDATES))
                )
                for rng in self._rngs
            ]
            self._block = np.stack(blocks, axis=-1)  # (updates, 3, samples)
            self._j = 0
        assert self._block is not None
        row = self._block[self._j]
        self._j += 1
        if self.xp.batched:
            return row[0], row[1], row[2]
        return float(row[0, 0]), float(row[1, 0]), float(row[2, 0])

    def _delayed(self, truth: Any) -> Any:
        """The truth ``L`` ago, linear between control ticks (the oldest kept before that)."""
        hist = self._history
        hist.append(truth)
        lag = self._lag_ticks
        if lag == 0.0:
            return truth
        i = int(math.floor(lag))
        frac = lag - i
        n = len(hist)
        newer = hist[max(n - 1 - i, 0)]
        older = hist[max(n - 2 - i, 0)]
        return newer + (older - newer) * frac if frac else newer

    def measure(self, t_s: float, truth: Any) -> Any:
        """The measurement at control tick ``t_s`` given the true value now."""
        if self.ideal:
            self.value = truth
            self.updated = True
            return truth
        delayed = self._delayed(truth)
        due = self.value is None or t_s >= self._next_update_s - 1e-9
        self.updated = False
        if not due:
            return self.value
        while self._next_update_s <= t_s + 1e-9:
            self._next_update_s += self._update_dt
        p = self.p
        xp = self.xp
        noise = walk = 0.0
        keep: Any = False
        if self.random:
            n, w, u = self._draws()
            noise = p.noise_std * n
            # Time since the previous update, not the nominal 1/f_s: updates land on control
            # ticks, and a channel faster than the ticks skips update instants.
            elapsed = 0.0 if self._last_update_s is None else max(t_s - self._last_update_s, 0.0)
            self._walk = self._walk + p.bias_rw * math.sqrt(elapsed) * w
            walk = self._walk
            keep = (u < p.dropout) if p.dropout > 0.0 else False
        self._last_update_s = t_s
        y = delayed + p.bias + walk + noise
        if p.quantum > 0.0:
            y = xp.floor(y / p.quantum + 0.5) * p.quantum
        if self.value is None:  # the first update is never lost: a sensor starts valid
            self.value = y
            self.updated = True
        else:
            self.value = xp.where(keep, self.value, y)
            self.updated = xp.logical_not(keep)
        return self.value

    def retire(self, mask: Any) -> None:
        """Zero the held value and history of the samples in ``mask`` (batch)."""
        where = self.xp.where
        if self.value is not None:
            self.value = where(mask, 0.0, self.value)
        self._history = deque(
            (where(mask, 0.0, v) for v in self._history), maxlen=self._history.maxlen
        )
        self._walk = where(mask, 0.0, self._walk)


class ChannelValues(NamedTuple):
    """The value of every measured channel at one tick, true or measured (SI; floats or
    ``(N,)``): what :meth:`Sensors.measure` takes and returns."""

    tractor_v_x: Any
    tractor_v_y: Any
    tractor_yaw_rate: Any
    tractor_a_y: Any
    implement_v_y: Any
    implement_yaw_rate: Any
    hitch_angle: Any
    road_wheel_angle: Any


DRIVER_CHANNELS = ('road_wheel_angle',)
"""Measured where the driver steers (steer_node, the steering-angle sensor)."""
TRACTOR_CHANNELS = tuple(c for c in CHANNEL_NAMES if c not in DRIVER_CHANNELS)
"""Measured on the tractor (sim_node)."""


class Sensors:
    """Channels of :data:`CHANNEL_NAMES`, measured together at each control tick.

    ``channels`` selects the modelled ones (default all); the others pass their true value
    through. Each channel keeps its own random stream whatever the selection, so the driver's
    and the tractor's sensors may live in different nodes and still measure what a single run
    measures.
    """

    def __init__(
        self,
        p: SensorParams,
        period_s: float,
        seeds: Any = None,
        backend: Backend = SCALAR,
        channels: tuple[str, ...] = CHANNEL_NAMES,
    ) -> None:
        seeds = p.seed if seeds is None else seeds
        self.channels: dict[str, SensorChannel] = {
            name: SensorChannel(getattr(p, name), j, period_s, seeds, backend)
            for j, name in enumerate(CHANNEL_NAMES)
            if name in channels
        }
        self.ideal = all(c.ideal for c in self.channels.values())

    def measure(self, t_s: float, truth: ChannelValues) -> ChannelValues:
        """Measured values at tick ``t_s`` (unselected channels: their true value)."""
        if self.ideal:
            return truth
        chans = self.channels
        return ChannelValues(
            *(
                chans[name].measure(t_s, y) if name in chans else y
                for name, y in zip(CHANNEL_NAMES, truth)
            )
        )

    def measure_channel(self, name: str, t_s: float, value: Any) -> Any:
        """The measurement of one selected channel at tick ``t_s``."""
        return self.channels[name].measure(t_s, value)

    def updated(self, name: str) -> bool:
        """Whether the last measurement of channel ``name`` was a new sample (an exact
        channel samples at every tick)."""
        channel = self.channels[name]
        return channel.ideal or bool(np.all(channel.updated))

    def retire(self, mask: Any) -> None:
        for c in self.channels.values():
            c.retire(mask)
