"""``tractor-hosm study`` on real Dask processes: a ``dask scheduler`` and two ``dask worker``
processes on 127.0.0.1 (free ports, killed after), a LocalCluster of this machine, and the
faults: a worker killed while it holds unfinished tasks, a scheduler that is not there, a
scheduler lost mid-study, Ctrl-C. The table is the same wherever it ran."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from tractor_hosm_ros.analysis.study import plan_study, run_study, study_document
from tractor_hosm_ros.analysis.study_engine import (
    THREAD_VARIABLES,
    CellStore,
    SchedulerError,
    single_threaded_environment,
    start_local_cluster,
)
from tractor_hosm_ros.cli.main import build_parser
from tractor_hosm_ros.cli.study import build_spec

pytestmark = [pytest.mark.cluster, pytest.mark.slow]

DEADLINE_S = 300.0
"""Guards every wait against a hang; the conditions are met in seconds."""

SMALL = (
    '--scenario',
    'paper_rtk,mu_drop',
    '--controller',
    'none,pi',
    '--seeds',
    '2',
    '--chunk',
    '1',
    '--set',
    'scenario.duration_s=1.2',
)
"""4 cells of 2 runs, 8 tasks of a fraction of a second."""

LONGER = (
    *SMALL[:-1],
    'scenario.duration_s=2.5',
    '--engine',
    'stages',
)
"""4 cells of 2 runs, 8 tasks of a second or two: a fault lands while tasks are unfinished
(the stage classes, which step in Python, not the compiled kernels, whose tasks of this size
end in milliseconds, before a fault can land)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def wait_for(condition: Any, what: str, timeout_s: float = DEADLINE_S) -> Any:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f'timed out waiting for {what}')


@dataclass
class DaskProcesses:
    address: str
    scheduler: subprocess.Popen[bytes]
    workers: dict[str, subprocess.Popen[bytes]]
    client: Any


@pytest.fixture
def dask_processes(tmp_path: pathlib.Path) -> Iterator[DaskProcesses]:
    from distributed import Client

    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    env = {**os.environ, **single_threaded_environment()}
    logs = []

    def start(name: str, *argv: str) -> subprocess.Popen[bytes]:
        log = open(tmp_path / f'{name}.log', 'wb')
        logs.append(log)
        return subprocess.Popen(
            [sys.executable, '-m', 'dask', *argv], stdout=log, stderr=subprocess.STDOUT, env=env
        )

    procs = [
        start(
            'scheduler', 'scheduler', '--host', '127.0.0.1', '--port', str(port), '--no-dashboard'
        )
    ]
    client = None
    try:
        workers = {
            name: start(
                name,
                'worker',
                address,
                '--nthreads',
                '1',
                '--no-nanny',
                '--no-dashboard',
                '--host',
                '127.0.0.1',
                '--name',
                name,
            )
            for name in ('w1', 'w2')
        }
        procs += workers.values()
        client = Client(address, timeout=60)
        client.wait_for_workers(2, timeout=DEADLINE_S)
        yield DaskProcesses(address, procs[0], workers, client)
    finally:
        if client is not None:
            client.close()
        for p in procs:
            p.kill()
            p.wait()
        for log in logs:
            log.close()


def study(
    tmp_path: pathlib.Path, name: str, *args: str, new_session: bool = False
) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'study',
            *args,
            '--cells',
            str(tmp_path / f'{name}_cells'),
            '--json',
            str(tmp_path / f'{name}.json'),
            '--markdown',
            str(tmp_path / f'{name}.md'),
            '--no-png',
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,
        # Ctrl-C as a terminal's shell leaves it: default. The test process may ignore SIGINT
        # (pytest-xdist's workers do), and an ignored signal is inherited across exec.
        restore_signals=True,
        preexec_fn=_default_sigint,
    )


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def finish(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=DEADLINE_S)
    return proc.returncode, out, err


def without_timings(doc: Any) -> Any:
    """The document with every timing (``wall_time_s``, ``cpu_time_s``) left out."""
    if isinstance(doc, dict):
        return {
            k: without_timings(v) for k, v in doc.items() if k not in ('wall_time_s', 'cpu_time_s')
        }
    if isinstance(doc, list):
        return [without_timings(v) for v in doc]
    return doc


def table(tmp_path: pathlib.Path, name: str) -> Any:
    return without_timings(json.loads((tmp_path / f'{name}.json').read_text()))


def reference(*args: str) -> Any:
    """The study of ``args`` in this process, as its JSON document reads back."""
    result = run_study(build_spec(build_parser().parse_args(['study', *args])))
    return without_timings(json.loads(json.dumps(study_document(result))))


def stored_cells(folder: pathlib.Path, *args: str) -> int:
    """How many tasks of the study of ``args`` are stored in ``folder``: what a rerun reuses."""
    plan = plan_study(build_spec(build_parser().parse_args(['study', *args])))
    store = CellStore(folder)
    return sum(store.load(key) is not None for key in plan.tasks)


def last_line(err: str) -> str:
    return err.strip().splitlines()[-1]


def test_the_table_is_the_same_on_one_two_workers_and_a_cluster(
    tmp_path: pathlib.Path, dask_processes: DaskProcesses
) -> None:
    runs = {
        'one': study(tmp_path, 'one', *SMALL, '--workers', '1'),
        'two': study(tmp_path, 'two', *SMALL, '--workers', '2'),
        'cluster': study(tmp_path, 'cluster', *SMALL, '--cluster', dask_processes.address),
    }
    for name, proc in runs.items():
        code, out, err = finish(proc)
        assert code == 0, (name, err)
        assert 'reused 0 of 8 cells' in out and 'Traceback' not in err
    assert (
        table(tmp_path, 'one')
        == table(tmp_path, 'two')
        == table(tmp_path, 'cluster')
        == reference(*SMALL)
    )
    # The cluster's workers ran the tasks.
    counts = dask_processes.client.run(lambda dask_worker: len(dask_worker.state.log))
    assert all(n > 0 for n in counts.values()), counts


def test_a_killed_worker_s_tasks_run_on_the_other_and_the_table_holds(
    tmp_path: pathlib.Path, dask_processes: DaskProcesses
) -> None:
    client = dask_processes.client
    proc = study(tmp_path, 'killed', *LONGER, '--cluster', dask_processes.address)
    names = {addr: w['name'] for addr, w in client.scheduler_info()['workers'].items()}

    def both_busy() -> dict[str, list[str]] | None:
        held = {
            names[a]: [k for k in keys if str(k).startswith('study-')]
            for a, keys in client.processing().items()
            if a in names
        }
        return held if len(held) == 2 and all(held.values()) else None

    held = wait_for(both_busy, 'both workers holding study tasks')
    victim = 'w1'
    # The worker holds unfinished tasks when it is killed: they must run elsewhere.
    held_now = [
        k
        for a, keys in client.processing().items()
        if names.get(a) == victim
        for k in keys
        if str(k).startswith('study-')
    ]
    assert held[victim] and held_now
    dask_processes.workers[victim].send_signal(signal.SIGKILL)
    dask_processes.workers[victim].wait()
    code, out, err = finish(proc)
    assert code == 0, err
    assert len(client.scheduler_info()['workers']) == 1
    assert table(tmp_path, 'killed') == reference(*LONGER)


def test_no_scheduler_at_the_address_is_one_line_and_exit_1(tmp_path: pathlib.Path) -> None:
    address = f'tcp://127.0.0.1:{free_port()}'  # closed: nothing listens there
    start = time.monotonic()
    code, out, err = finish(study(tmp_path, 'closed', *SMALL, '--cluster', address))
    assert code == 1 and time.monotonic() - start < 30.0
    assert last_line(err).startswith(f'error: no Dask scheduler at {address}')
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1, err


def test_a_lost_scheduler_is_one_line_exit_1_and_the_finished_cells_stay(
    tmp_path: pathlib.Path, dask_processes: DaskProcesses
) -> None:
    cells = tmp_path / 'lost_cells'
    proc = study(tmp_path, 'lost', *LONGER, '--cluster', dask_processes.address, '--quiet')
    wait_for(lambda: stored_cells(cells, *LONGER), 'a finished cell')
    dask_processes.scheduler.send_signal(signal.SIGKILL)
    dask_processes.scheduler.wait()
    kept = {p.name for p in cells.glob('*.npz')}
    code, out, err = finish(proc)
    assert code == 1, err
    assert last_line(err).startswith(f'error: lost the Dask scheduler at {dask_processes.address}')
    assert 'Traceback' not in err
    assert kept and kept <= {p.name for p in cells.glob('*.npz')}
    assert 0 < stored_cells(cells, *LONGER) < 8  # the study's own cells, a rerun reuses them


def test_ctrl_c_exits_130_and_keeps_the_finished_cells(tmp_path: pathlib.Path) -> None:
    cells = tmp_path / 'int_cells'
    proc = study(tmp_path, 'int', *LONGER, '--workers', '1', new_session=True)
    wait_for(lambda: stored_cells(cells, *LONGER), 'a finished cell')
    # As a terminal's Ctrl-C does: to the whole process group, the local workers too.
    os.killpg(proc.pid, signal.SIGINT)
    code, out, err = finish(proc)
    assert code == 130, err
    assert last_line(err) == 'interrupted' and 'Traceback' not in err
    assert 0 < stored_cells(cells, *LONGER) < 8


def test_local_workers_are_single_threaded_processes() -> None:
    cluster, client = start_local_cluster(2)
    try:
        info = client.scheduler_info()['workers']
        assert len(info) == 2 and all(w['nthreads'] == 1 for w in info.values())
        env = client.run(lambda: {n: os.environ.get(n) for n in THREAD_VARIABLES})
        assert all(all(v == '1' for v in e.values()) for e in env.values()), env
        pids = client.run(os.getpid)
        assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    finally:
        client.close()
        cluster.close()


@pytest.mark.parametrize('where', ['wait', 'result', 'exception'])
def test_a_connection_closed_with_the_scheduler_is_the_lost_scheduler_error(
    monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    """The scheduler gone, distributed raises its CommClosedError (an OSError) from the wait,
    or from fetching a finished cell's result or a failed one's error, depending on when it
    went: each is the one-line lost-scheduler error (exit 1, finished cells kept), never a
    traceback."""
    import distributed
    from distributed.comm.core import CommClosedError

    from tractor_hosm_ros.analysis import study_engine

    closed = CommClosedError('in <TCP (closed) ConnectionPool.gather>: Stream is closed')

    class Future:
        status = 'error' if where == 'exception' else 'finished'

        def result(self) -> Any:
            raise closed

        def exception(self) -> Any:
            raise closed

    class Client:
        status = 'running'
        scheduler = type('Scheduler', (), {'address': 'tcp://127.0.0.1:8786'})()

        def submit(self, *_args: Any, **_kwargs: Any) -> Future:
            return Future()

        def cancel(self, _futures: Any) -> None:
            pass

    def wait(futures: list[Any], **_kwargs: Any) -> tuple[set[Any], set[Any]]:
        if where == 'wait':
            raise closed
        return set(futures), set()

    monkeypatch.setattr(distributed, 'wait', wait)
    with pytest.raises(SchedulerError, match='lost the Dask scheduler at tcp://127.0.0.1:8786'):
        study_engine._run_on_cluster(
            Client(), {'cell': object()}, lambda *_: None, [], lambda: None
        )
