"""Run one of our nodes with a deliberate defect, so a test can show that it catches it.

    python test/patched_node.py PATCH tractor_hosm_ros.nodes.NODE --ros-args ...

PATCH is one of:

``none``
    no defect (the same entry point, for comparison);
``no_rate_limit``
    the safety gate's rate limiter removed: each command jumps to the (magnitude-clipped)
    target at once;
``law_fails_after_N``
    the control law raises a core error at its N-th evaluation (a node's own fatal error).

The patches exist only here, in the test tree; the package has no switch for them.
"""

from __future__ import annotations

import importlib
import sys


def _no_rate_limit() -> None:
    from tractor_hosm_ros.core import safety

    def step(self, prev: float, target: float, dt_s: float, to_zero: bool) -> float:
        return target if dt_s > 0.0 else prev

    safety._Limiter.step = step  # the defect under test


def _law_fails_after(n: int) -> None:
    from tractor_hosm_ros.core.control import Controller
    from tractor_hosm_ros.core.errors import TractorHosmError

    compute = Controller.compute
    calls = [0]

    def failing(self, *args, **kwargs):
        calls[0] += 1
        if calls[0] >= n:
            raise TractorHosmError(f'injected failure of the control law at evaluation {n}')
        return compute(self, *args, **kwargs)

    Controller.compute = failing


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    patch, name = argv[1], argv[2]
    if patch == 'no_rate_limit':
        _no_rate_limit()
    elif patch.startswith('law_fails_after_'):
        _law_fails_after(int(patch.rsplit('_', 1)[1]))
    elif patch != 'none':
        print(f'unknown patch {patch!r}', file=sys.stderr)
        return 2
    module = importlib.import_module(name)
    return module.main([name.rsplit('.', 1)[-1], *argv[3:]])


if __name__ == '__main__':
    raise SystemExit(main(sys.argv))
