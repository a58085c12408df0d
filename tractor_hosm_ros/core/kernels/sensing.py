"""Kernels of what the tractor measures and how its actuators answer (doc/model.md §9), and
the driver's rate limiter."""

from __future__ import annotations

import math

from ._jit import decorators
from .layout import (
    W_POS,
    W_Y,
    X_BAND,
    X_DEAD,
    X_DECAY,
    X_IDEAL,
    X_LIMIT,
    Y_COUNT,
    Y_DRAW,
    Y_LAST,
    Y_LAST_SET,
    Y_NEXT,
    Y_POS,
    Y_UPDATED,
    Y_VALUE,
    Y_VALUE_SET,
    Y_WALK,
    Z_BIAS,
    Z_BIAS_RW,
    Z_DROPOUT,
    Z_IDEAL,
    Z_LAG_TICKS,
    Z_NOISE,
    Z_QUANTUM,
    Z_RANDOM,
    Z_UPDATE_DT,
)

kernel, _, _ = decorators(__name__)


@kernel
def _delayed(st, hist, c, truth, lag):
    """The truth ``lag`` ticks ago, linear between ticks (the oldest kept before that), after
    adding ``truth`` to channel ``c``'s history ring."""
    size = hist.shape[1]
    pos = int(st[c, Y_POS])
    hist[c, pos] = truth
    st[c, Y_POS] = (pos + 1) % size
    n = min(int(st[c, Y_COUNT]) + 1, size)
    st[c, Y_COUNT] = n
    if lag == 0.0:
        return truth
    i = int(math.floor(lag))
    frac = lag - i
    # entry m of the n kept (0 the oldest) sits at (pos - (n - 1 - m)) mod size
    newer = hist[c, (pos - (n - 1 - max(n - 1 - i, 0))) % size]
    older = hist[c, (pos - (n - 1 - max(n - 2 - i, 0))) % size]
    return newer + (older - newer) * frac if frac != 0.0 else newer


@kernel
def measure(par, st, hist, draws, c, t, truth):
    """Sensor channel ``c`` at control tick ``t`` given the true value now
    (:meth:`.sensors.SensorChannel.measure`): ``par[c]`` its parameters, ``st[c]`` its state,
    ``hist[c]`` its truth history (latency), ``draws[c]`` its next random numbers (noise,
    random walk, dropout per update; ``st[c, Y_DRAW]`` of them used so far)."""
    if par[c, Z_IDEAL] != 0.0:
        st[c, Y_VALUE], st[c, Y_VALUE_SET], st[c, Y_UPDATED] = truth, 1.0, 1.0
        return truth
    delayed = _delayed(st, hist, c, truth, par[c, Z_LAG_TICKS])
    due = st[c, Y_VALUE_SET] == 0.0 or t >= st[c, Y_NEXT] - 1e-9
    st[c, Y_UPDATED] = 0.0
    if not due:
        return st[c, Y_VALUE]
    while st[c, Y_NEXT] <= t + 1e-9:
        st[c, Y_NEXT] += par[c, Z_UPDATE_DT]
    noise = 0.0
    walk = 0.0
    keep = False
    if par[c, Z_RANDOM] != 0.0:
        j = int(st[c, Y_DRAW])
        st[c, Y_DRAW] = j + 1
        noise = par[c, Z_NOISE] * draws[c, j, 0]
        elapsed = 0.0 if st[c, Y_LAST_SET] == 0.0 else max(t - st[c, Y_LAST], 0.0)
        st[c, Y_WALK] = st[c, Y_WALK] + par[c, Z_BIAS_RW] * math.sqrt(elapsed) * draws[c, j, 1]
        walk = st[c, Y_WALK]
        keep = draws[c, j, 2] < par[c, Z_DROPOUT] if par[c, Z_DROPOUT] > 0.0 else False
    st[c, Y_LAST], st[c, Y_LAST_SET] = t, 1.0
    y = delayed + par[c, Z_BIAS] + walk + noise
    q = par[c, Z_QUANTUM]
    if q > 0.0:
        y = math.floor(y / q + 0.5) * q
    if st[c, Y_VALUE_SET] == 0.0:
        st[c, Y_VALUE], st[c, Y_VALUE_SET], st[c, Y_UPDATED] = y, 1.0, 1.0
    elif not keep:
        st[c, Y_VALUE], st[c, Y_UPDATED] = y, 1.0
    return st[c, Y_VALUE]


@kernel
def actuate(par, st, line, a, command, out, row, n_sub):
    """Actuator ``a`` over the ``n_sub`` substeps of a period with ``command`` held
    (:meth:`.actuators.Actuator.substeps`): dead time (``line[a]``), first-order lag, dead
    band and magnitude limit; the value applied in each substep goes to ``out[row]``."""
    lim = par[a, X_LIMIT]
    if par[a, X_IDEAL] != 0.0:
        v = min(lim, max(-lim, command))
        for i in range(n_sub):
            out[row, i] = v
        return
    dead = int(par[a, X_DEAD])
    decay, band = par[a, X_DECAY], par[a, X_BAND]
    for i in range(n_sub):
        if dead > 0:
            p = int(st[a, W_POS])
            u = line[a, p]
            line[a, p] = command
            st[a, W_POS] = (p + 1) % dead
        else:
            u = command
        st[a, W_Y] = u + (st[a, W_Y] - u) * decay
        y = st[a, W_Y]
        if band > 0.0:
            y = math.copysign(max(abs(y) - band, 0.0), y)
        out[row, i] = min(lim, max(-lim, y))


@kernel
def rate_limit(times, targets, rate, value, t_prev, out):
    """The driver's rate limiter (:class:`.maneuvers.RateLimiter`) over a block: each sample
    moves at most ``rate · (t_k − t_{k−1})`` towards its target; returns the last value."""
    for j in range(times.shape[0]):
        step = rate * max(times[j] - t_prev, 0.0)
        value += min(step, max(-step, targets[j] - value))
        t_prev = times[j]
        out[j] = value
    return value
