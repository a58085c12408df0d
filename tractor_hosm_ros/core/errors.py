"""Error hierarchy of the numerical core.

Every error the core raises on purpose derives from :class:`TractorHosmError`, so the
command-line tools and the ROS nodes can catch it at their boundary, print one clear line and
exit non-zero instead of showing a traceback.
"""

from __future__ import annotations


class TractorHosmError(Exception):
    """Base class of all errors raised on purpose by ``tractor_hosm_ros``."""


class ConfigError(TractorHosmError, ValueError):
    """A parameter or configuration file is malformed or out of its allowed range."""


class DivergenceError(TractorHosmError, ArithmeticError):
    """The closed loop produced a non-finite or absurdly large state.

    Parameters
    ----------
    t_s
        Simulated time at which the divergence was detected.
    cause
        Human-readable description of what went wrong.
    """

    def __init__(self, t_s: float, cause: str) -> None:
        self.t_s = t_s
        self.cause = cause
        msg = f'closed loop diverged at t = {t_s:.4f} s: {cause}'
        super().__init__(msg)
