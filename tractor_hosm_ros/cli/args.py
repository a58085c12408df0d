"""Argument types and shared options of the ``tractor-hosm`` commands.

Every type refuses a bad value with one line that names the value and what was expected;
argparse turns it into ``usage: ... error: ...`` and exit status 2.
"""

from __future__ import annotations

import argparse
import math
from typing import Any, Callable

from ..core.params import ControllerParams, field_metadata, load_yaml
from ..core.resources import DEFAULT_CONFIG, scenario_names

CONTROLLERS: tuple[str, ...] = tuple(field_metadata(ControllerParams, 'mode')['choices'])
"""The controller modes (``controller.mode``)."""

BUS_LAWS = ('sampled', 'predictive')
"""The laws designed for a by-wire bus period (10 ms by default in the commands that compare
laws), the others for the paper's 1 ms."""


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number > 0')
    return value


def int_at_least(lo: int) -> Callable[[str], int]:
    """An integer ``>= lo``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if value < lo:
            raise argparse.ArgumentTypeError(f'{text!r} must be an integer >= {lo}')
        return value

    return parse


def float_in(lo: float, hi: float, unit: str = '') -> Callable[[str], float]:
    """A number in ``[lo, hi]``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(
                f'{text!r} is outside the range [{lo:g}, {hi:g}]{" " + unit if unit else ""}'
            )
        return value

    return parse


def float_list(lo: float, hi: float) -> Callable[[str], list[float]]:
    """Comma-separated numbers, each in ``(lo, hi]``."""

    def parse(text: str) -> list[float]:
        try:
            values = [float(v) for v in text.split(',') if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f'expected comma-separated numbers, got {text!r}'
            ) from None
        if not values or any(not lo < v <= hi for v in values):
            raise argparse.ArgumentTypeError(
                f'each value must be in ({lo:g}, {hi:g}], got {text!r}'
            )
        return values

    return parse


def override(text: str) -> tuple[str, Any]:
    """``NAME=VALUE``: a dotted parameter name and a YAML value (``1e6`` is a number)."""
    if '=' not in text:
        raise argparse.ArgumentTypeError(f'{text!r} is not of the form name=value')
    name, _, raw = text.partition('=')
    return name.strip(), load_yaml(raw)


ENGINE_CHOICES = ('auto', 'compiled', 'python', 'stages')
"""The engines of the closed loop (:mod:`..core.engine`; the list is stdlib-only here so that
``--help`` does not import the compiler)."""


def add_engine_option(p: argparse.ArgumentParser) -> None:
    """``--engine``, as every command that runs the closed loop offline takes it."""
    p.add_argument(
        '--engine',
        choices=ENGINE_CHOICES,
        default='auto',
        help='how the closed loop runs: compiled (numba kernels, cached on disk; '
        'the first run compiles for some seconds), python (the same kernel '
        'functions uncompiled, for debugging), stages (the stage classes the '
        'ROS nodes run: every law, sensor and actuator model), auto (compiled '
        'where it covers the run, else stages; the default)',
    )


def add_config_options(p: argparse.ArgumentParser, default: str = DEFAULT_CONFIG) -> None:
    """``--config``, ``--scenario`` and ``--set``, as every simulating command takes them."""
    p.add_argument(
        '--config',
        default=default,
        metavar='FILE',
        help=f'ROS 2 parameter file (default: the shipped {default}, the paper scenario)',
    )
    known = ', '.join(scenario_names())
    p.add_argument(
        '--scenario',
        metavar='NAME|FILE',
        help='a scenario applied on top of the parameter file: manoeuvre, speed, '
        'ground, sensors, actuators, implement (shipped: '
        f'{known or "none found"}; doc/conditions.md)',
    )
    p.add_argument(
        '--set',
        action='append',
        type=override,
        default=[],
        metavar='NAME=VALUE',
        help='override any parameter by its dotted name, applied last, e.g. '
        '--set estimator.lambda2_z=5 (repeatable)',
    )


def port_number(text: str) -> int:
    """A TCP port, 1..65535."""
    value = int_at_least(1)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f'{text!r} must be a TCP port in 1..65535')
    return value


def add_foxglove_options(p: argparse.ArgumentParser, what: str = 'every recorded topic') -> None:
    """``--foxglove``, ``--foxglove-port`` and ``--foxglove-host`` (doc/foxglove.md)."""
    p.add_argument(
        '--foxglove',
        action='store_true',
        help=f'serve {what} live to Foxglove over its WebSocket protocol '
        '(ROS 2 schemas, CDR), each topic at most 50 Hz; open a connection to '
        'ws://127.0.0.1:8765 with the layout config/foxglove/tractor_hosm.json '
        '(needs the "live" extra, foxglove-sdk)',
    )
    p.add_argument(
        '--foxglove-port',
        type=port_number,
        metavar='PORT',
        help='TCP port of the Foxglove server (default 8765); a port in use is '
        'refused before anything starts',
    )
    p.add_argument(
        '--foxglove-host',
        metavar='ADDRESS',
        help='address the Foxglove server listens on (default 127.0.0.1, this '
        'machine only; 0.0.0.0 opens it to the network, without '
        'authentication: a warning is printed)',
    )
