"""Helpers of the graph tests: isolated DDS domains, launching, orphan checks, and waiting
for a condition with a deadline (never a fixed pause)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import time
from typing import Any, Callable

_DOMAIN = [10 + (os.getpid() * 7) % 200]


def _domains_in_use() -> set[str]:
    """ROS_DOMAIN_ID of every running process that has one (another test run's graph)."""
    used = set()
    for pid_dir in pathlib.Path('/proc').iterdir():
        if not pid_dir.name.isdigit():
            continue
        try:
            for item in (pid_dir / 'environ').read_bytes().split(b'\0'):
                if item.startswith(b'ROS_DOMAIN_ID='):
                    used.add(item[len(b'ROS_DOMAIN_ID=') :].decode())
        except OSError:
            continue
    return used


def _domains_bound() -> set[str]:
    """Domains with a DDS participant of any process on this network, whoever runs it
    (:func:`tractor_hosm_ros.ros.domains.domains_bound`)."""
    from tractor_hosm_ros.ros.domains import domains_bound

    return {str(d) for d in domains_bound()}


def _other_workers_domain(domain: int) -> bool:
    """Under pytest-xdist each worker takes the domains ``≡ its index`` modulo the number of
    workers, so two workers never choose the same free domain at the same moment."""
    worker, count = (
        os.environ.get('PYTEST_XDIST_WORKER', ''),
        int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1')),
    )
    return worker.startswith('gw') and domain % count != int(worker[2:]) % count


def graph_env() -> dict[str, str]:
    used = _domains_in_use() | _domains_bound()
    _DOMAIN[0] += 1
    while (
        str(_DOMAIN[0] % 230) in used
        or _DOMAIN[0] % 230 == 0
        or _other_workers_domain(_DOMAIN[0] % 230)
    ):
        _DOMAIN[0] += 1
    return {
        **os.environ,
        'ROS_DOMAIN_ID': str(_DOMAIN[0] % 230),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'PYTHONUNBUFFERED': '1',
    }


def our_processes(domain: str) -> list[tuple[int, str]]:
    found = []
    for pid_dir in pathlib.Path('/proc').iterdir():
        if not pid_dir.name.isdigit() or int(pid_dir.name) == os.getpid():
            continue
        try:
            cmd = (pid_dir / 'cmdline').read_bytes().replace(b'\0', b' ').decode()
            env = (pid_dir / 'environ').read_bytes().split(b'\0')
        except OSError:
            continue
        if 'tractor_hosm_ros' in cmd and f'ROS_DOMAIN_ID={domain}'.encode() in env:
            found.append((int(pid_dir.name), cmd))
    return found


def launch(*args: str, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', 'launch', *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def wait_for(
    condition: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.05
) -> Any:
    """Poll ``condition()`` until it returns something true and return that; fail naming
    ``what`` after ``timeout_s`` (a guard against a hang, not a bound under test)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f'timed out after {timeout_s:g} s waiting for {what}')
        time.sleep(poll_s)


def log_says(log: pathlib.Path, text: str) -> bool:
    """Whether the log file ``log`` exists and contains ``text``."""
    try:
        return text in log.read_text(encoding='utf-8', errors='replace')
    except FileNotFoundError:
        return False


def assert_no_orphans(env: dict[str, str]) -> None:
    """No process of ours is left on the test's domain (exits in flight get 5 s)."""
    deadline = time.monotonic() + 5.0
    while our_processes(env['ROS_DOMAIN_ID']) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert our_processes(env['ROS_DOMAIN_ID']) == []


def start_node(
    name: str, *ros_args: str, env: dict[str, str], log: pathlib.Path
) -> subprocess.Popen:
    """Start ``python -m tractor_hosm_ros.nodes.<name> --ros-args ...`` in its own process group."""
    fh = log.open('w', encoding='utf-8')
    return subprocess.Popen(
        [sys.executable, '-m', f'tractor_hosm_ros.nodes.{name}', '--ros-args', *ros_args],
        env=env,
        stdout=fh,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def stop(*procs: subprocess.Popen, sig: int = 2, timeout: float = 10.0) -> None:
    """Signal each process group, wait, SIGKILL what is left."""
    import signal

    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
