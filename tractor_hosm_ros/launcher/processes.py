"""Child processes of a launch: start one per node with its log file, stop them all.

A node is stopped with SIGINT (so it can end in order: the controller ramps its commands to
zero, the recorder closes its bag), then SIGTERM, then SIGKILL of its whole process group,
each after a timeout, so nothing is ever left running.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
from dataclasses import dataclass, field
from typing import Any, Sequence

from .waiting import wait_until


@dataclass
class Child:
    """One started process and where its output goes."""

    name: str
    proc: subprocess.Popen[Any]
    log_path: pathlib.Path
    log: Any = field(repr=False, default=None)

    def tail(self, lines: int = 15) -> str:
        """The last ``lines`` of its log."""
        try:
            text = self.log_path.read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def failure(self, what: str) -> str:
        """An error message naming the process, its status and its last log lines."""
        return (
            f'error: {self.name} {what} (exit status {self.proc.returncode}); '
            f'its last log lines ({self.log_path}):\n{self.tail()}'
        )


def ros_args(config: pathlib.Path, parameters: dict[str, Any], remaps: Sequence[str]) -> list[str]:
    """``--ros-args`` for a node: the parameter file, node options and remappings."""
    args = ['--ros-args', '--params-file', str(config)]
    for name, value in parameters.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{name}:={text}']
    for remap in remaps:
        args += ['-r', remap]
    return args


def start(name: str, cmd: list[str], log_dir: pathlib.Path) -> Child:
    """Start ``cmd`` in its own session (process group), output to ``log_dir/name.log``."""
    log_path = log_dir / f'{name}.log'
    log = log_path.open('w', encoding='utf-8')
    proc = subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
        env={**os.environ, 'PYTHONUNBUFFERED': '1'},
    )
    return Child(name, proc, log_path, log)


def stop_all(
    children: list[Child], sigint_timeout_s: float = 5.0, sigterm_timeout_s: float = 3.0
) -> None:
    """SIGINT every live child, escalate to SIGTERM then SIGKILL (whole process groups)."""
    for sig, timeout in (
        (signal.SIGINT, sigint_timeout_s),
        (signal.SIGTERM, sigterm_timeout_s),
        (signal.SIGKILL, 5.0),
    ):
        live = [c for c in children if c.running]
        if not live:
            break
        for c in live:
            try:
                os.killpg(c.proc.pid, sig)
            except ProcessLookupError:
                pass
        wait_until(lambda: not any(c.running for c in live), timeout)
    for c in children:
        try:  # a node's own children (none expected) go with its group
            os.killpg(c.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if c.log is not None:
            c.log.close()
