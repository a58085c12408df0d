"""The engine of the studies: cells of runs on Dask workers, each stored once it is done.

A *task* is one chunk of a study cell: one configuration (scenario, sensors, actuators, the
varied parameters and the controller already applied), a list of true plants and their noise
seeds, and the simulation engine. :func:`run_task` runs it with the core's public batch
(:func:`~..core.montecarlo.simulate_batch`) and nothing else, so a faster core plugs in
through ``engine`` without a change here.

Every task has a key: the SHA-256 of everything that determines its numbers — the full
configuration, every plant's factors, every seed, the engine, what is recorded, and the
content of the package's source files and shipped configuration (:func:`source_digest`; the
version string alone does not change with the code). A finished task is written under the
cells folder as ``KEY.npz`` the moment its result arrives; a rerun of the same study finds it
and runs only the others. :func:`run_tasks` runs the missing ones in this process or on a
Dask cluster (a :class:`distributed.Client`), gathering results as they complete.

This module imports no ROS and no matplotlib; Dask is imported only when a client is given.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import signal
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from ..core.errors import TractorHosmError
from ..core.montecarlo import simulate_batch
from ..core.params import Config, to_mapping
from .geometry import implement_off_tracking_m

#: Metrics of a cell, per run, with their units (those of the batch, then the study's own).
STUDY_METRICS: dict[str, str] = {
    'rms_e_y_mps': 'm/s',
    'max_abs_e_y_mps': 'm/s',
    'rms_e_z_rps': 'rad/s',
    'max_abs_e_z_rps': 'rad/s',
    'max_abs_hitch_angle_rad': 'rad',
    'max_abs_off_tracking_m': 'm',
    'peak_afs_angle_rad': 'rad',
    'rms_afs_angle_rad': 'rad',
    'peak_yaw_moment_nm': 'N m',
    'rms_yaw_moment_nm': 'N m',
    'saturated_tick_share': '',
    'rms_chi2_minus_delta_y_after_1s': 'm/s^2',
    'rms_chi2_minus_delta_z_after_1s': 'rad/s^2',
    'rms_delta_y_true_after_1s': 'm/s^2',
}

#: Pose columns recorded for the off-tracking, and the interval between recorded ticks (s).
POSE_COLUMNS = ('x_m', 'y_m', 'heading_rad', 'hitch_angle_rad')
POSE_INTERVAL_S = 0.01

STORE_FORMAT = 1
"""Version of the stored cell files; part of every key."""

THREAD_VARIABLES = (
    'OMP_NUM_THREADS',
    'OPENBLAS_NUM_THREADS',
    'MKL_NUM_THREADS',
    'NUMEXPR_NUM_THREADS',
    'VECLIB_MAXIMUM_THREADS',
)
"""Set to 1 in every worker before numpy is imported: one worker process, one core."""


class SchedulerError(TractorHosmError):
    """The Dask scheduler cannot be reached or was lost during a study (exit status 1)."""


class TaskFailed(TractorHosmError):
    """A task raised on a worker (exit status 1; the finished cells are kept)."""


# --- tasks ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """One chunk of a cell: ``cfg`` (controller set) on the plants ``factors`` with the noise
    ``seeds`` (one per row), with ``engine`` (``None``: the core's default)."""

    cfg: Config
    factors: np.ndarray
    seeds: np.ndarray
    engine: str | None = None

    @property
    def runs(self) -> int:
        return int(self.seeds.size)

    def key(self, source: str) -> str:
        """SHA-256 of everything that determines the result (``source``: :func:`source_digest`)."""
        doc = {
            'format': STORE_FORMAT,
            'source': source,
            'engine': self.engine or 'default',
            'config': to_mapping(self.cfg),
            'factors': self.factors.tolist(),
            'seeds': [int(s) for s in self.seeds],
            'pose': list(POSE_COLUMNS),
            'pose_interval_s': POSE_INTERVAL_S,
            'metrics': list(STUDY_METRICS),
        }
        text = json.dumps(doc, sort_keys=True, default=str, allow_nan=True)
        return hashlib.sha256(text.encode('utf-8')).hexdigest()

    @property
    def cost(self) -> float:
        """Relative run time: ticks × runs."""
        return self.cfg.scenario.duration_s / self.cfg.controller.period_s * self.runs


@dataclass
class Chunk:
    """What a task gives: per run its seed, divergence and :data:`STUDY_METRICS`."""

    seeds: np.ndarray
    diverged: np.ndarray
    divergence_t_s: np.ndarray
    messages: list[str]
    metrics: dict[str, np.ndarray]
    wall_time_s: float
    source: str = ''
    """:func:`source_digest` of the process that ran it."""
    cpu_time_s: float = 0.0
    """CPU time of the process that ran it, over the batch (the cost on a shared machine)."""


def run_task(task: Task) -> Chunk:
    """Run ``task`` with the core's batch (all its runs at once); the study's metrics."""
    cfg = task.cfg
    every = max(1, round(POSE_INTERVAL_S / cfg.controller.period_s))
    extra: dict[str, Any] = {} if task.engine is None else {'engine': task.engine}
    cpu = time.process_time()
    batch = simulate_batch(
        cfg, task.factors, seeds=task.seeds, record=POSE_COLUMNS, record_every=every, **extra
    )
    n = batch.n_samples
    metrics = {
        name: np.asarray(batch.metrics[name], dtype=float)
        if name in batch.metrics
        else np.full(n, np.nan)
        for name in STUDY_METRICS
    }
    off = np.full(n, np.nan)
    cols = batch.columns or {}
    for j in np.flatnonzero(~batch.diverged):
        pose = {name: cols[name][:, j] for name in POSE_COLUMNS}
        off[j] = float(np.max(np.abs(implement_off_tracking_m(pose, cfg))))
    metrics['max_abs_off_tracking_m'] = off
    return Chunk(
        np.asarray(task.seeds, dtype=np.int64),
        batch.diverged.copy(),
        batch.divergence_t_s.copy(),
        list(batch.messages),
        metrics,
        batch.wall_time_s,
        source_digest(),
        time.process_time() - cpu,
    )


def concatenate(chunks: list[Chunk]) -> Chunk:
    """The chunks of one cell, in order, as one."""
    if len(chunks) == 1:
        return chunks[0]
    return Chunk(
        np.concatenate([c.seeds for c in chunks]),
        np.concatenate([c.diverged for c in chunks]),
        np.concatenate([c.divergence_t_s for c in chunks]),
        [m for c in chunks for m in c.messages],
        {name: np.concatenate([c.metrics[name] for c in chunks]) for name in STUDY_METRICS},
        sum(c.wall_time_s for c in chunks),
        chunks[0].source,
        sum(c.cpu_time_s for c in chunks),
    )


# --- what determines a result -----------------------------------------------------------------

_DIGEST: str | None = None


def source_digest() -> str:
    """SHA-256 of the package's Python sources and shipped configuration files (their paths
    and contents), computed once per process."""
    global _DIGEST
    if _DIGEST is None:
        from ..core.resources import config_dirs

        package = pathlib.Path(__file__).resolve().parents[1]
        files = sorted(package.rglob('*.py'))
        for d in config_dirs():
            if d.is_dir():
                files += sorted(p for p in d.rglob('*') if p.suffix in ('.yaml', '.csv'))
                break
        h = hashlib.sha256()
        for p in files:
            h.update(p.name.encode('utf-8') + b'\0' + p.read_bytes() + b'\0')
        _DIGEST = h.hexdigest()
    return _DIGEST


# --- the store --------------------------------------------------------------------------------


class CellStore:
    """Finished tasks as ``DIR/KEY.npz`` (numpy arrays only, no pickles), written atomically."""

    def __init__(self, folder: str | pathlib.Path | None) -> None:
        self.folder = None if folder is None else pathlib.Path(folder)

    def path(self, key: str) -> pathlib.Path:
        assert self.folder is not None
        return self.folder / f'{key}.npz'

    def load(self, key: str) -> Chunk | None:
        """The stored chunk of ``key``, or ``None`` (absent or unreadable: it runs again)."""
        if self.folder is None or not self.path(key).is_file():
            return None
        try:
            with np.load(self.path(key), allow_pickle=False) as z:
                return Chunk(
                    z['seeds'],
                    z['diverged'],
                    z['divergence_t_s'],
                    [str(m) for m in z['messages']],
                    {name: z[f'metric_{name}'] for name in STUDY_METRICS},
                    float(z['wall_time_s']),
                    str(z['source']),
                    float(z['cpu_time_s']),
                )
        except (OSError, KeyError, ValueError):
            return None

    def save(self, key: str, chunk: Chunk) -> None:
        if self.folder is None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f'.{key}.{os.getpid()}.tmp'
        try:
            metrics: dict[str, Any] = {f'metric_{k}': v for k, v in chunk.metrics.items()}
            with open(tmp, 'wb') as f:
                np.savez(
                    f,
                    seeds=chunk.seeds,
                    diverged=chunk.diverged,
                    divergence_t_s=chunk.divergence_t_s,
                    messages=np.asarray(chunk.messages, dtype=str),
                    wall_time_s=np.float64(chunk.wall_time_s),
                    cpu_time_s=np.float64(chunk.cpu_time_s),
                    source=np.str_(chunk.source),
                    **metrics,
                )
            os.replace(tmp, self.path(key))
        finally:
            tmp.unlink(missing_ok=True)


# --- running ----------------------------------------------------------------------------------


@dataclass
class Progress:
    """What :func:`run_tasks` reports after every task: counts of tasks and runs."""

    done: int
    total: int
    reused: int
    failed: int
    runs_done: int
    """Runs finished by this call (not the reused ones)."""
    runs_total: int
    elapsed_s: float


def run_tasks(
    tasks: Mapping[str, Task],
    store: CellStore,
    client: Any = None,
    progress: Callable[[Progress], None] | None = None,
) -> tuple[dict[str, Chunk], int]:
    """Every task's chunk, keyed like ``tasks`` (by :meth:`Task.key`), and how many came
    from ``store``.

    The stored ones are read; the others run in this process (``client`` ``None``) or on the
    Dask cluster of ``client``, longest first, each saved to ``store`` as it arrives.

    Raises
    ------
    TaskFailed
        After every other task finished, if a task raised (its message).
    SchedulerError
        If the scheduler is lost before the tasks are done.
    """
    start = time.perf_counter()
    out: dict[str, Chunk] = {}
    for key in tasks:
        chunk = store.load(key)
        if chunk is not None:
            out[key] = chunk
    reused = len(out)
    reused_runs = sum(tasks[k].runs for k in out)
    todo = sorted((k for k in tasks if k not in out), key=lambda k: -tasks[k].cost)
    failures: list[str] = []
    runs_total = sum(t.runs for t in tasks.values())

    def report() -> None:
        if progress is not None:
            progress(
                Progress(
                    len(out) + len(failures),
                    len(tasks),
                    reused,
                    len(failures),
                    sum(tasks[k].runs for k in out) - reused_runs,
                    runs_total,
                    time.perf_counter() - start,
                )
            )

    def arrived(key: str, chunk: Chunk) -> None:
        store.save(key, chunk)
        out[key] = chunk
        report()

    report()
    if client is None:
        for key in todo:
            arrived(key, run_task(tasks[key]))
    else:
        _run_on_cluster(client, {k: tasks[k] for k in todo}, arrived, failures, report)
    if failures:
        raise TaskFailed(
            f'{len(failures)} of {len(tasks)} cells failed (the other '
            f'{len(out)} are kept); the first: {failures[0]}'
        )
    return out, reused


def _run_on_cluster(
    client: Any,
    tasks: dict[str, Task],
    arrived: Callable[[str, Chunk], None],
    failures: list[str],
    report: Callable[[], None],
) -> None:
    from concurrent.futures import CancelledError

    from distributed import wait

    if not tasks:
        return
    address = client.scheduler.address
    futures = {
        client.submit(run_task, task, key=f'study-{key}', pure=False, retries=0): key
        for key, task in tasks.items()
    }
    pending = set(futures)

    def lost() -> SchedulerError:
        return SchedulerError(
            f'lost the Dask scheduler at {address} ({len(pending)} of '
            f'{len(tasks)} cells unfinished; the finished ones are kept)'
        )

    lost_since: float | None = None
    try:
        while pending:
            try:
                done, _ = wait(list(pending), timeout=0.5, return_when='FIRST_COMPLETED')
            except TimeoutError:
                done = set()
            except (CancelledError, OSError):  # OSError: distributed's CommClosedError
                raise lost() from None
            if client.status != 'running':
                lost_since = lost_since or time.monotonic()
                if client.status in ('closed', 'closing') or time.monotonic() - lost_since > 10.0:
                    raise lost()
            else:
                lost_since = None
            for fut in done:
                if fut.status == 'cancelled':
                    raise lost()
                pending.discard(fut)
                key = futures[fut]
                if fut.status == 'finished':
                    try:
                        chunk = fut.result()
                    except (CancelledError, OSError):  # its result went with the scheduler
                        raise lost() from None
                    if chunk.source != source_digest():
                        failures.append(
                            'a worker runs other package sources than this '
                            'machine (install the same commit on every machine)'
                        )
                        report()
                    else:
                        arrived(key, chunk)
                else:
                    try:
                        err = fut.exception()
                    except (CancelledError, OSError):
                        raise lost() from None
                    failures.append(f'{type(err).__name__}: {err}'.splitlines()[0])
                    report()
    finally:
        if pending and client.status == 'running':
            client.cancel(list(pending))


def chunks_of(n: int, size: int) -> Iterable[slice]:
    """``[0, n)`` in consecutive slices of at most ``size``."""
    for lo in range(0, n, size):
        yield slice(lo, min(n, lo + size))


def default_workers() -> int:
    """Worker processes on this machine: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def single_threaded_environment() -> dict[str, str]:
    """The environment variables that keep numpy/scipy on one thread per worker."""
    return {name: '1' for name in THREAD_VARIABLES}


def start_local_cluster(workers: int) -> tuple[Any, Any]:
    """A :class:`distributed.LocalCluster` of ``workers`` single-threaded worker processes and
    a client of it; no dashboard, and the workers' logs only for what is critical: a cell
    that fails comes back through its future and the study reports it, while a worker that
    loses the scheduler while the cluster closes (its heartbeat a moment too late) logged a
    traceback at ERROR under a successful study."""
    import logging

    import dask
    from distributed import Client, LocalCluster

    env = single_threaded_environment()
    # Ctrl-C in a terminal reaches the whole process group: the workers ignore it (they
    # inherit the ignored signal) and this process ends them, so one line says "interrupted".
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with dask.config.set(
            {
                'distributed.nanny.pre-spawn-environ': {
                    **dask.config.get('distributed.nanny.pre-spawn-environ', {}),
                    **env,
                }
            }
        ):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=':0',
                silence_logs=logging.CRITICAL,
                host='127.0.0.1',
                env=env,
            )
    finally:
        signal.signal(signal.SIGINT, previous)
    return cluster, Client(cluster)


def connect(address: str, timeout_s: float = 10.0) -> Any:
    """A client of the running scheduler at ``address``.

    Raises
    ------
    SchedulerError
        Naming the address, if nothing answers there within ``timeout_s``.
    """
    import logging

    from distributed import Client

    for name in ('distributed.client', 'distributed.comm', 'distributed.core'):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise SchedulerError(f'no Dask scheduler at {address} ({reason})') from None
