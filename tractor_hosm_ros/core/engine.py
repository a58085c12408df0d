"""The closed loop on the compiled kernels: the thin Python side of :mod:`.kernels`.

Everything that is not arithmetic happens here, once per block of ticks: the records of a run
unpacked into the kernels' flat arrays, the driver's and the field's inputs of the block
evaluated, the output allocated. The kernels then run the block without Python per tick.

Engines (``engine`` of :func:`run`, :func:`run_batch` and the commands' ``--engine``):

``compiled``
    the kernels compiled with numba (cached on disk: the first run in a fresh environment
    compiles for some seconds and says so on stderr, the next ones load the cache);
``python``
    the same kernel functions uncompiled (:func:`.kernels.python_twin`), for debugging with a
    Python debugger or a profiler; equal to ``compiled`` to round-off;
``stages``
    the stage classes of :mod:`.tick` — the executable specification that the ROS nodes run,
    and the only engine of what the kernels do not cover yet (:func:`unsupported`);
``auto``
    ``compiled`` where it covers the run, else ``stages`` (the default).

The kernels cover the ``none``, ``pi``, ``hosm`` and ``sampled`` laws with every sensor and
actuator model, on any speed profile and ground, in both plant forms.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

from . import kernels as K
from .conditions import Conditions
from .errors import ConfigError
from .maneuvers import SteerGenerator
from .metrics import T_SETTLE_S
from .params import Config
from .plant import PlantModel
from .reference import ReferenceModel
from .units import DEG

ENGINES = ('auto', 'compiled', 'python', 'stages')
KERNEL_MODES = {'none': K.MODE_NONE, 'pi': K.MODE_PI, 'hosm': K.MODE_HOSM,
                'sampled': K.MODE_SAMPLED}
BLOCK_TICKS = 8192
"""Ticks per block: the inputs and the rows of one block are in memory at a time."""


def unsupported(cfg: Config) -> str | None:
    """Why the kernels cannot run ``cfg`` (None: they can)."""
    if cfg.controller.mode not in KERNEL_MODES:
        return f'controller.mode {cfg.controller.mode} runs on the stage classes only'
    return None


def choose(cfg: Config, engine: str) -> str:
    """The engine that runs ``cfg`` for the requested ``engine`` (one of :data:`ENGINES`).

    Raises
    ------
    ConfigError
        On an unknown engine, or ``compiled``/``python`` for a run the kernels do not cover.
    """
    if engine not in ENGINES:
        raise ConfigError(f'unknown engine {engine!r}; choose one of {", ".join(ENGINES)}')
    if engine == 'stages':
        return engine
    why = unsupported(cfg)
    if why is None:
        return 'compiled' if engine == 'auto' else engine
    if engine == 'auto':
        return 'stages'
    raise ConfigError(f'--engine {engine}: {why}; use --engine stages or auto')


def kernels(engine: str) -> Any:
    """The kernel module of ``engine``: compiled (announcing a first compilation), or its
    uncompiled twin."""
    if engine == 'python':
        return K.python_twin()
    warm_up()
    return K


_WARM = False


def warm_up(announce: bool = True) -> float:
    """Compile (or load from the disk cache) the kernels by running one tiny block; returns
    the seconds it took. When that is a real compilation (over 1 s), one line on stderr says
    so. Call before any timing starts (a node: before it reports ready)."""
    global _WARM
    if _WARM:
        return 0.0
    from .params import load_config, with_overrides
    from .resources import config_path

    start = time.perf_counter()
    if announce and not K.cache_present():
        print('compiling the closed loop ...', end=' ', file=sys.stderr, flush=True)
        announce_done = True
    else:
        announce_done = False
    cfg = with_overrides(load_config(config_path()), {'controller.mode': 'hosm'})
    one = _Run(cfg, K, None)
    one.advance(0, 2, keep=True)
    batch = _Run(cfg, K, np.ones((2, 7)))
    batch.advance(0, 2, keep=True)
    _WARM = True
    took = time.perf_counter() - start
    if announce_done:
        print(f'{took:.0f} s, cached for next time', file=sys.stderr, flush=True)
    return took


# --- the records unpacked -------------------------------------------------------------------

def law_constants(cfg: Config) -> np.ndarray:
    """The law's and the estimator's parameters in :mod:`.kernels`' layout."""
    c, e = cfg.controller, cfg.estimator
    lim = c.limits
    tire = cfg.vehicle.front_tire
    out = np.zeros(K.LAW_SIZE)
    out[K.L_MODE] = KERNEL_MODES[c.mode]
    out[[K.L_KPY, K.L_KIY, K.L_KPZ, K.L_KIZ]] = c.k_p_y, c.k_i_y, c.k_p_z, c.k_i_z
    out[K.L_AFS_MAX] = lim.afs_angle_max_deg * DEG
    out[K.L_AFS_STEP] = lim.afs_rate_max_deg_s * DEG * c.period_s
    out[K.L_MZ_MAX] = lim.yaw_moment_max_nm
    out[K.L_MZ_STEP] = lim.yaw_moment_rate_max_nm_s * c.period_s
    out[[K.L_TB, K.L_TC, K.L_TD, K.L_TAMAX]] = tire.b, tire.c, tire.d_n, tire.alpha_max_rad
    out[K.L_FORCE_FORM] = cfg.plant.form == 'force'
    out[[K.L_L1Y, K.L_L2Y, K.L_L1Z, K.L_L2Z]] = e.lambda1_y, e.lambda2_y, e.lambda1_z, \
        e.lambda2_z
    out[K.L_IMPLICIT] = e.discretisation == 'implicit'
    out[K.L_NEWTON] = c.newton_steps
    return out


def run_constants(cfg: Config, exact_reference: bool) -> np.ndarray:
    h = cfg.controller.period_s
    tau = cfg.reference.speed_filter_s
    out = np.zeros(K.RUN_SIZE)
    out[K.U_H] = h
    out[K.U_NSUB] = PlantModel.substep_count(h, cfg.plant.max_step_s)
    out[K.U_MAX_STEP] = cfg.plant.max_step_s
    out[K.U_FIRST_ORDER] = cfg.plant.steer_hold == 'first_order'
    out[K.U_SPEED_A] = 1.0 - np.exp(-h / tau) if tau > 0.0 else 1.0
    out[K.U_EXACT_REF] = exact_reference
    out[K.U_VX0] = cfg.scenario.v_x_mps
    out[K.U_T_SETTLE] = T_SETTLE_S
    from . import simulate as sim

    out[K.U_MAX_V_Y] = sim.MAX_ABS_V_Y_MPS
    out[K.U_MAX_YAW_RATE] = sim.MAX_ABS_YAW_RATE_RPS
    out[K.U_MAX_HITCH] = sim.MAX_ABS_HITCH_RAD
    return out


class _Devices:
    """The sensors and actuators of ``n`` vehicles in the kernels' layout, and the random
    numbers of their next block of ticks: drawn from each channel's own stream
    (:class:`.sensors.SensorChannel`: ``default_rng([seed, channel])``, blocks of
    :data:`.sensors.BLOCK_UPDATES` updates of three numbers) in the order the stage classes
    draw them, so every engine measures the same values."""

    def __init__(self, cfg: Config, seeds: np.ndarray) -> None:
        from .backend import BATCH
        from .sensors import BLOCK_UPDATES, Sensors
        from .tick import PlantStage

        h = cfg.controller.period_s
        n = seeds.shape[0]
        self.n = n
        self.block_updates = BLOCK_UPDATES
        chans = Sensors(cfg.sensors, h, seeds, BATCH).channels
        self.channels = [chans[name] for name in chans]
        assert len(self.channels) == K.N_CHANNELS
        self.par = np.zeros((K.N_CHANNELS, K.SENSOR_SIZE))
        hist = 1
        for c, ch in enumerate(self.channels):
            p = ch.p
            self.par[c] = (ch.ideal, ch.random, ch._lag_ticks, ch._update_dt, p.noise_std,
                           p.bias, p.bias_rw, p.quantum, p.dropout, ch._history.maxlen)
            hist = max(hist, int(ch._history.maxlen or 1))
        self.state = np.zeros((n, K.N_CHANNELS, K.SENSOR_STATE))
        self.hist = np.zeros((n, K.N_CHANNELS, hist))
        self.ideal_sensors = all(ch.ideal for ch in self.channels)
        self.random = [c for c, ch in enumerate(self.channels) if ch.random]
        self._left = {(i, c): np.empty((0, 3)) for i in range(n) for c in self.random}
        plant = PlantStage(cfg)  # the actuators as the plant builds them (and its checks)
        self.act_par = np.zeros((2, K.ACTUATOR_SIZE))
        for j, a in enumerate((plant.afs, plant.rtv)):
            self.act_par[j] = (a.dead_time_substeps, a.decay, a.dead_band, a.limit, a.ideal)
        self.ideal_actuators = plant.ideal_actuators
        dead = max(1, plant.afs.dead_time_substeps, plant.rtv.dead_time_substeps)
        self.act_state = np.zeros((n, 2, K.ACTUATOR_STATE))
        self.act_line = np.zeros((n, 2, dead))

    def block_ticks(self, wanted: int) -> int:
        """Ticks per block keeping the random numbers of a block near 32 MB."""
        if not self.random:
            return wanted
        return max(64, min(wanted, (1 << 22) // (self.n * len(self.random) * 3)))

    def draws(self, ticks: int) -> np.ndarray:
        """``(n, channels, ticks, 3)``: each random channel's next numbers (at most one update
        per tick)."""
        out = np.zeros((self.n, K.N_CHANNELS, ticks if self.random else 1, 3))
        for c in self.random:
            rngs = self.channels[c]._rngs
            for i in range(self.n):
                left = self._left[i, c]
                while left.shape[0] < ticks:
                    rng = rngs[i]
                    b = self.block_updates
                    left = np.concatenate((left, np.column_stack(
                        (rng.standard_normal((b, 2)), rng.random(b)))))
                out[i, c] = left[:ticks]
                self._left[i, c] = left
        return out

    def used(self) -> None:
        """Drop the numbers the last block used."""
        for c in self.random:
            for i in range(self.n):
                j = int(self.state[i, c, K.Y_DRAW])
                self._left[i, c] = self._left[i, c][j:]
                self.state[i, c, K.Y_DRAW] = 0.0

    def arrays(self, draws: np.ndarray, i: int | None) -> tuple[np.ndarray, ...]:
        if i is None:
            return (self.par, self.state, self.hist, draws, self.act_par, self.act_state,
                    self.act_line)
        return (self.par, self.state[i], self.hist[i], draws[i], self.act_par,
                self.act_state[i], self.act_line[i])


class _Inputs:
    """The driver's and the field's values of a block of ticks (open loop: functions of
    time only), evaluated as the stage classes do (the plant's clock accumulates ``h``)."""

    def __init__(self, cfg: Config, n_sub: int, mod: Any = K) -> None:
        self.h = cfg.controller.period_s
        self.rate_limit = mod.rate_limit
        self.ratio = cfg.maneuver.steering_ratio
        self.n_sub = n_sub
        self.driver = SteerGenerator(cfg.maneuver)
        self.cond = Conditions(cfg)
        self.trivial = self.cond.trivial
        self.vx = cfg.scenario.v_x_mps
        self._next = self.driver.sample(0.0)
        self._clock = 0.0
        self._k = 0

    def block(self, k0: int, k1: int) -> tuple[np.ndarray, ...]:
        assert k0 == self._k, 'blocks are evaluated in order'
        n, h, ns = k1 - k0, self.h, self.n_sub
        t = np.arange(k0, k1) * h
        steer, road = np.empty(n + 1), np.empty(n + 1)
        steer[0], road[0] = self._next
        # The driver (:class:`.maneuvers.SteerGenerator`): targets, then its rate limiter.
        times = np.arange(k0 + 1, k1 + 1) * h
        target = self.driver._target
        limiter = self.driver._limiter
        targets = np.array([target(tj) for tj in times.tolist()])
        limiter.value = self.rate_limit(times, targets, limiter.rate_per_s, limiter.value,
                                        limiter._t, steer[1:])
        limiter._t = float(times[-1])
        road[1:] = steer[1:] / self.ratio
        self._next = (steer[-1], road[-1])
        ground = np.empty((n, 4))
        field = np.empty((n, K.FIELD_ROWS, ns))
        if self.trivial:
            v_x = np.full(n, self.vx)
            ground[:] = (0.0, 0.0, 1.0, 0.0)
            field[:, K.F_VX], field[:, K.F_MU] = self.vx, 1.0
            field[:, K.F_GS], field[:, K.F_DOWN] = 0.0, 0.0
            self._clock += n * h  # unused on trivial ground
        else:
            v_x = np.empty(n)
            speed, terrain = self.cond.speed, self.cond.terrain
            dt = h / ns
            for j in range(n):
                clock = self._clock
                g = terrain.at(clock)
                v_x[j] = speed(clock)
                ground[j] = g.g_slope_mps2, g.downhill_heading_rad, g.friction_factor, \
                    g.slope_rad
                field[j] = self.cond.substeps(clock, dt, ns)
                self._clock = clock + h
        self._k = k1
        return t, steer, road, v_x, ground, field


class _Run:
    """One vehicle (``factors`` None) or ``N`` (an ``(N, 7)`` array), advanced in blocks."""

    def __init__(self, cfg: Config, mod: Any, factors: Any, seeds: Any = None) -> None:
        from .tick import exact_reference_inputs

        self.cfg = cfg
        self.mod = mod
        v_x = cfg.scenario.v_x_mps
        self.nom = PlantModel(cfg.vehicle, v_x).constants()
        if factors is None:
            self.plants = PlantModel(cfg.true_vehicle, v_x).constants()[None, :]
        else:
            self.plants = np.atleast_2d(PlantModel(cfg.vehicle, v_x, factors).constants())
        self.n = self.plants.shape[0]
        self.batch = factors is not None
        self.q = ReferenceModel(cfg.vehicle, cfg.reference, v_x).constants()
        self.law = law_constants(cfg)
        self.run = run_constants(cfg, exact_reference_inputs(cfg))
        if seeds is None:
            seeds = cfg.sensors.seed
        self.devices = _Devices(cfg, np.broadcast_to(np.asarray(seeds, dtype=np.int64),
                                                     (self.n,)).copy())
        self.run[K.U_SENSORS_IDEAL] = self.devices.ideal_sensors
        self.run[K.U_ACTUATORS_IDEAL] = self.devices.ideal_actuators
        self.states = np.zeros((self.n, K.STATE_SIZE))
        self.accs = np.zeros((self.n, K.ACC_SIZE))
        self.bad = np.full((self.n, K.N_COLUMNS), np.nan)
        self.alive = np.ones(self.n, dtype=np.bool_)
        self.died = np.full(self.n, -1, dtype=np.int64)
        self.inputs = _Inputs(cfg, int(self.run[K.U_NSUB]), mod)

    def advance(self, k0: int, k1: int, keep: bool) -> tuple[np.ndarray, int]:
        """Ticks ``k0 … k1 − 1``: the rows ``(N, k1 − k0, 38)`` (or the invalid tick's
        rows ``(N, 1, 38)`` when not ``keep``) and, for one vehicle, the valid ticks."""
        inp = self.inputs.block(k0, k1)
        size = k1 - k0 if keep else 1
        rows = np.full((self.n, size, K.N_COLUMNS), np.nan)
        dev = self.devices
        draws = dev.draws(k1 - k0)
        if not self.batch:
            done = self.mod.advance(self.states[0], self.plants[0], self.nom, self.q,
                                    self.law, self.run, *inp, dev.arrays(draws, 0),
                                    rows[0], keep, self.accs[0])
            dev.used()
            if done < k1 - k0:
                self.alive[0] = False
                self.died[0] = k0 + done
            return rows, int(done)
        self.mod.advance_batch(self.states, self.plants, self.nom, self.q, self.law,
                               self.run, *inp, dev.arrays(draws, None), rows, keep,
                               self.accs, self.alive, self.died, k0, self.bad)
        dev.used()
        return rows, k1 - k0


def accumulator(acc: np.ndarray) -> Any:
    """The kernels' metric sums (``(17,)`` or ``(N, 17)``) as a
    :class:`.metrics.MetricAccumulator` (the same definition of every metric)."""
    from .metrics import _LATE_SQUARES, _PEAKS, _SQUARES, MetricAccumulator

    acc = np.asarray(acc)
    out = MetricAccumulator(acc.shape[:-1])
    for j, name in enumerate(_SQUARES):
        out.sums[name] = acc[..., K.A_SUMS + j].copy()
    for j, name in enumerate(_LATE_SQUARES):
        out.late_sums[name] = acc[..., K.A_LATE + j].copy()
    for j, name in enumerate(_PEAKS):
        out.peaks[name] = acc[..., K.A_PEAKS + j].copy()
    # the counts are per sample; a batch's samples all count the same ticks while alive
    out.rows = int(np.max(acc[..., K.A_ROWS])) if acc.size else 0
    out.late_rows = int(np.max(acc[..., K.A_LATE_ROWS])) if acc.size else 0
    return out


def blocks(total: int, size: int = BLOCK_TICKS) -> Iterator[tuple[int, int]]:
    for k0 in range(0, total, size):
        yield k0, min(total, k0 + size)


@dataclass
class KernelRun:
    """What :func:`run` returns: the kept rows, the metric sums, the outcome."""

    rows: np.ndarray
    """``(ticks, 38)``: every valid tick when kept, else ``(0, 38)``."""
    acc: np.ndarray
    ticks: int
    invalid_row: np.ndarray | None
    """The row of the tick that left the model's validity (None: the run completed)."""
    wall_time_s: float


def run(cfg: Config, engine: str = 'compiled', keep: bool = True,
        on_rows: Callable[[np.ndarray], None] | None = None,
        progress: Callable[[float], None] | None = None,
        block_ticks: int = BLOCK_TICKS) -> KernelRun:
    """The closed loop of ``cfg`` on the kernels of ``engine`` (``compiled`` or ``python``).

    ``keep``: keep every row (else only the metric sums and, on divergence, the invalid
    row); ``on_rows``: called with each block's valid rows as they are produced (a CSV
    written in blocks).
    """
    from .simulate import n_ticks

    mod = kernels(engine)
    one = _Run(cfg, mod, None)
    total = n_ticks(cfg)
    kept: list[np.ndarray] = []
    bad = None
    start = time.perf_counter()
    for k0, k1 in blocks(total, block_ticks):
        rows, done = one.advance(k0, k1, keep=keep or on_rows is not None)
        valid = rows[0, :done]
        if on_rows is not None:
            on_rows(valid)
        if keep:
            kept.append(valid)
        if done < k1 - k0:
            bad = rows[0, done] if (keep or on_rows is not None) else rows[0, 0]
            break
        if progress is not None:
            progress(k1 / total)
    wall = time.perf_counter() - start
    ticks = int(one.accs[0, K.A_ROWS])
    data = np.concatenate(kept) if kept else np.empty((0, K.N_COLUMNS))
    return KernelRun(data, one.accs[0].copy(), ticks, bad, wall)


@dataclass
class KernelBatch:
    """What :func:`run_batch` returns (per sample: ``accs``, ``alive``, ``died`` tick)."""

    accs: np.ndarray
    alive: np.ndarray
    died: np.ndarray
    invalid_rows: np.ndarray
    """``(N, 38)``: each diverged sample's invalid row (NaN for the others)."""
    columns: np.ndarray | None
    """``(N, ticks, 38)`` when recorded (NaN from a sample's divergence on)."""
    wall_time_s: float


def run_batch(cfg: Config, factors: np.ndarray, engine: str = 'compiled',
              record: bool = False, progress: Callable[[float], None] | None = None,
              block_ticks: int = BLOCK_TICKS, seeds: Any = None) -> KernelBatch:
    """``N`` true plants (``factors``: ``(N, 7)``, :data:`~.plant.FACTOR_NAMES`; ``seeds``:
    their measurement-noise seeds, default ``cfg.sensors.seed``) on the kernels of
    ``engine``, in parallel over the samples; the same :func:`.kernels.advance` as the single
    run."""
    from .simulate import n_ticks

    mod = kernels(engine)
    batch = _Run(cfg, mod, factors, seeds)
    block_ticks = batch.devices.block_ticks(block_ticks)
    total = n_ticks(cfg)
    cols = []
    start = time.perf_counter()
    for k0, k1 in blocks(total, block_ticks):
        rows, _ = batch.advance(k0, k1, keep=record)
        if record:
            cols.append(rows)
        if progress is not None:
            progress(k1 / total)
    wall = time.perf_counter() - start
    columns = np.concatenate(cols, axis=1) if record else None
    return KernelBatch(batch.accs, batch.alive, batch.died, batch.bad, columns, wall)
