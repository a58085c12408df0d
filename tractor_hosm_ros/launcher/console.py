"""The launcher's console: a status line on stderr, events and results on stdout.

On a terminal the status line is rewritten in place (``\\r``) and cleared before an event
line, so events stay on screen above it; into a pipe or a log file every status is a line of
its own (a log then reads one status line per second, never a run of ``\\r``).
"""

from __future__ import annotations

import shutil
import sys
import time
from typing import TextIO


class Console:
    """Status line and event lines.

    Parameters
    ----------
    out, err
        Streams of the events (stdout) and of the status line (stderr).
    tty
        Rewrite the status line in place; default: whether ``err`` is a terminal.
    """

    def __init__(
        self, out: TextIO | None = None, err: TextIO | None = None, tty: bool | None = None
    ) -> None:
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        if tty is None:
            isatty = getattr(self.err, 'isatty', None)
            tty = bool(isatty and isatty())
        self.tty = tty
        self._width = 0
        self._t_status = -1e9

    def status(self, text: str, min_interval_s: float = 0.0) -> bool:
        """Show ``text`` as the status line, unless the last one is younger than
        ``min_interval_s`` (returns whether it was shown)."""
        now = time.monotonic()
        if now - self._t_status < min_interval_s:
            return False
        self._t_status = now
        if self.tty:
            # one physical line: a wrapped line cannot be rewritten with a carriage return
            text = text[: max(20, shutil.get_terminal_size().columns - 1)]
            self.err.write('\r' + text.ljust(self._width))
            self._width = len(text)
        else:
            self.err.write(text + '\n')
        self.err.flush()
        return True

    def clear(self) -> None:
        """Remove the status line (on a terminal)."""
        if self.tty and self._width:
            self.err.write('\r' + ' ' * self._width + '\r')
            self.err.flush()
            self._width = 0

    def event(self, text: str) -> None:
        """One line on stdout, below the cleared status line."""
        self.clear()
        self.out.write(text + '\n')
        self.out.flush()

    def error(self, text: str) -> None:
        """One line on stderr, below the cleared status line."""
        self.clear()
        self.err.write(text + '\n')
        self.err.flush()
