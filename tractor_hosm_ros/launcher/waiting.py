"""Waiting for a condition with a deadline: the one way the launcher and the tests wait."""

from __future__ import annotations

import time
from typing import Callable


def wait_until(
    condition: Callable[[], bool],
    timeout_s: float,
    poll_s: float = 0.05,
    abort: Callable[[], bool] | None = None,
) -> bool:
    """Poll ``condition`` until it holds (True), ``timeout_s`` passes or ``abort()`` holds
    (False). The condition is evaluated once more at the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return True
        if abort is not None and abort():
            return False
        if time.monotonic() >= deadline:
            return condition()
        time.sleep(poll_s)
