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
from .errors import ConfigError
from .kernel_inputs import KERNEL_MODES, Devices, Inputs, law_constants, run_constants
from .params import Config
from .plant import PlantModel
from .reference import ReferenceModel

ENGINES = ('auto', 'compiled', 'python', 'stages')
NO_BOUNDS = (np.inf, np.inf, np.inf)
"""Validity bounds that never stop a run (the warm-up's)."""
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
    one = _Run(cfg, K, None, None, NO_BOUNDS)
    one.advance(0, 2, keep=True)
    batch = _Run(cfg, K, np.ones((2, 7)), None, NO_BOUNDS)
    batch.advance(0, 2, keep=True)
    _WARM = True
    took = time.perf_counter() - start
    if announce_done:
        print(f'{took:.0f} s, cached for next time', file=sys.stderr, flush=True)
    return took


# --- the records unpacked -------------------------------------------------------------------


class _Run:
    """One vehicle (``factors`` None) or ``N`` (an ``(N, 7)`` array), advanced in blocks."""

    def __init__(
        self, cfg: Config, mod: Any, factors: Any, seeds: Any, bounds: tuple[float, float, float]
    ) -> None:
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
        self.run = run_constants(cfg, exact_reference_inputs(cfg), bounds)
        if seeds is None:
            seeds = cfg.sensors.seed
        self.devices = Devices(
            cfg, np.broadcast_to(np.asarray(seeds, dtype=np.int64), (self.n,)).copy()
        )
        self.run[K.U_SENSORS_IDEAL] = self.devices.ideal_sensors
        self.run[K.U_ACTUATORS_IDEAL] = self.devices.ideal_actuators
        self.states = np.zeros((self.n, K.STATE_SIZE))
        self.accs = np.zeros((self.n, K.ACC_SIZE))
        self.bad = np.full((self.n, K.N_COLUMNS), np.nan)
        self.alive = np.ones(self.n, dtype=np.bool_)
        self.died = np.full(self.n, -1, dtype=np.int64)
        self.inputs = Inputs(cfg, int(self.run[K.U_NSUB]), mod)

    def advance(self, k0: int, k1: int, keep: bool) -> tuple[np.ndarray, int]:
        """Ticks ``k0 … k1 − 1``: the rows ``(N, k1 − k0, 38)`` (or the invalid tick's
        rows ``(N, 1, 38)`` when not ``keep``) and, for one vehicle, the valid ticks."""
        inp = self.inputs.block(k0, k1)
        size = k1 - k0 if keep else 1
        rows = np.full((self.n, size, K.N_COLUMNS), np.nan)
        dev = self.devices
        draws = dev.draws(k1 - k0)
        if not self.batch:
            done = self.mod.advance(
                self.states[0],
                self.plants[0],
                self.nom,
                self.q,
                self.law,
                self.run,
                *inp,
                dev.arrays(draws, 0),
                rows[0],
                keep,
                self.accs[0],
            )
            dev.used()
            if done < k1 - k0:
                self.alive[0] = False
                self.died[0] = k0 + done
            return rows, int(done)
        self.mod.advance_batch(
            self.states,
            self.plants,
            self.nom,
            self.q,
            self.law,
            self.run,
            *inp,
            dev.arrays(draws, None),
            rows,
            keep,
            self.accs,
            self.alive,
            self.died,
            k0,
            self.bad,
        )
        dev.used()
        return rows, k1 - k0


def accumulator(acc: np.ndarray) -> Any:
    """The kernels' metric sums (``(17,)`` or ``(N, 17)``) as a
    :class:`.metrics.MetricAccumulator` (the same definition of every metric)."""
    from .metrics import MetricAccumulator

    acc = np.asarray(acc)
    # the counts are per sample; a batch's samples all count the same ticks while alive
    rows = int(np.max(acc[..., K.A_ROWS])) if acc.size else 0
    late = int(np.max(acc[..., K.A_LATE_ROWS])) if acc.size else 0
    return MetricAccumulator.of_sums(
        acc[..., K.A_SUMS : K.A_SUMS + 4],
        acc[..., K.A_LATE : K.A_LATE + 4],
        acc[..., K.A_PEAKS : K.A_PEAKS + 6],
        rows,
        late,
    )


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


def run(
    cfg: Config,
    total: int,
    bounds: tuple[float, float, float],
    engine: str = 'compiled',
    keep: bool = True,
    on_rows: Callable[[np.ndarray], None] | None = None,
    progress: Callable[[float], None] | None = None,
    block_ticks: int = BLOCK_TICKS,
) -> KernelRun:
    """``total`` ticks of the closed loop of ``cfg`` on the kernels of ``engine``
    (``compiled`` or ``python``), stopping at the first outside the validity ``bounds``
    (:func:`.simulate.validity_bounds`).

    ``keep``: keep every row (else only the metric sums and, on divergence, the invalid
    row); ``on_rows``: called with each block's valid rows as they are produced (a CSV
    written in blocks).
    """
    mod = kernels(engine)
    one = _Run(cfg, mod, None, None, bounds)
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


def run_batch(
    cfg: Config,
    factors: np.ndarray,
    total: int,
    bounds: tuple[float, float, float],
    engine: str = 'compiled',
    record: bool = False,
    progress: Callable[[float], None] | None = None,
    block_ticks: int = BLOCK_TICKS,
    seeds: Any = None,
) -> KernelBatch:
    """``total`` ticks of ``N`` true plants (``factors``: ``(N, 7)``,
    :data:`~.plant.FACTOR_NAMES`; ``seeds``: their measurement-noise seeds, default
    ``cfg.sensors.seed``; ``bounds``: the model's validity) on the kernels of
    ``engine``, in parallel over the samples; the same :func:`.kernels.advance` as the single
    run."""
    mod = kernels(engine)
    batch = _Run(cfg, mod, factors, seeds, bounds)
    block_ticks = batch.devices.block_ticks(block_ticks)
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
