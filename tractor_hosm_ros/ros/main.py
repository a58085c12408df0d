"""The main loop of every node: the executor, spinning, and Jazzy's ``main()`` shape."""

from __future__ import annotations

import sys
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from ..core.errors import ConfigError, ExitCode, TractorHosmError
from .node import Finished, report_published

EXECUTORS = ('events', 'single')
EXECUTOR_ENV = 'TRACTOR_HOSM_EXECUTOR'


def make_executor(context: Any = None, kind: str | None = None) -> Any:
    """The executor every node of ours spins in: rclpy's events executor by default.

    It dispatches callbacks from C++ instead of rebuilding a wait set in Python for every
    message, which is where rclpy's ``SingleThreadedExecutor`` spends most of a lockstep tick.
    ``TRACTOR_HOSM_EXECUTOR=single`` selects the ``SingleThreadedExecutor`` (for comparison).
    """
    import os

    if kind is None:
        kind = os.environ.get(EXECUTOR_ENV, 'events') or 'events'
    if kind not in EXECUTORS:
        raise ConfigError(f'{EXECUTOR_ENV}={kind!r}: must be one of {", ".join(EXECUTORS)}')
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


def spin(
    executor: Any,
    nodes: list[Node],
    context: Any = None,
    stop_requested: Callable[[], bool] | None = None,
) -> None:
    """Spin ``nodes`` until the context shuts down (a signal), ``stop_requested()`` is true
    (a signal handled by the node itself) or a callback failed.

    A callback's exception (kept by :class:`GraphNode`) is re-raised here, in the main loop,
    so ``Finished`` and core errors end the process as they would from ``rclpy.spin``.
    """
    for node in nodes:
        executor.add_node(node)
    ok = (context or rclpy.get_default_context()).ok
    try:
        while ok() and not (stop_requested is not None and stop_requested()):
            for node in nodes:
                failure = getattr(node, 'failure', None)
                if failure is not None:
                    raise failure
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()


def _install_stop_handlers(node_of: Callable[[], Any]) -> Callable[[], bool]:
    """SIGINT/SIGTERM handlers that ask the node to stop instead of shutting rclpy down.

    The handler only records the signal and calls the node's ``request_stop()`` (an
    attribute change, safe between any two bytecodes); the main loop then leaves the spin
    and the node's ``orderly_stop()`` runs with the context still valid, so it can publish.
    """
    import signal

    received: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        received.append(signum)
        node = node_of()
        request = getattr(node, 'request_stop', None)
        if request is not None:
            request()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return lambda: bool(received)


UNIT_SUFFIXES = (
    ('_s', 's'),
    ('_hz', 'Hz'),
    ('_rad', 'rad'),
    ('_mps', 'm/s'),
    ('_m', 'm'),
    ('_nm', 'N m'),
)
"""Units read from an option's name (its suffix), as the package names its quantities."""


def _option_unit(name: str) -> str:
    return next((unit for suffix, unit in UNIT_SUFFIXES if name.endswith(suffix)), '')


def _value_text(value: Any) -> str:
    """A value as ``-p NAME:=VALUE`` takes it."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return value if value else "''"
    return f'{value!r}'


def node_help(name: str, node_class: Any) -> str:
    """``NODE --help``: what the node does, its own parameters with defaults and units, and
    whether it takes the shared configuration. Plain text, read from the class alone (no
    rclpy initialisation)."""
    import textwrap

    doc = ' '.join((node_class.__doc__ or '').split())
    options: dict[str, tuple[Any, str]] = getattr(node_class, 'OPTIONS', {})
    lines = [
        f'usage: {name} [--ros-args [--params-file FILE] [-p NAME:=VALUE ...] [-r FROM:=TO ...]]',
        f'       {name} --help | --help-parameters',
        '',
        *textwrap.wrap(doc, 96),
        '',
        *textwrap.wrap(
            f'Parameters of {name}, shown with their defaults (set one with '
            f'-p NAME:=VALUE, or in a section "{name}:" of a parameter '
            'file):',
            96,
        ),
    ]
    width = max([len(f'{k}:={_value_text(v[0])}') for k, v in options.items()] + [24])
    for key, (default, text) in options.items():
        unit = _option_unit(key)
        head = f'  {key}:={_value_text(default)}'.ljust(width + 4)
        body = textwrap.wrap(f'{text}' + (f' [{unit}]' if unit else ''), max(40, 100 - len(head)))
        lines.append(head + body[0])
        lines += [' ' * len(head) + more for more in body[1:]]
    lines.append(
        f'  {"use_sim_time:=false".ljust(width + 2)}the ROS clock: true follows /clock '
        '(a simulated run or a replay)'
    )
    if getattr(node_class, 'CORE_PARAMETERS', False):
        from ..core.params import parameter_specs

        n = len(parameter_specs())
        lines += [
            '',
            *textwrap.wrap(
                f'It also takes every parameter of the shared configuration ({n} of them, '
                'read-only, range-checked at start-up; the /** section of '
                'config/double_step.yaml), e.g. controller.mode:=hosm, '
                'controller.period_s:=0.001 [s], vehicle.m_t_kg:=8639.7'
                f' [kg]. "{name} --help-parameters" lists each with its unit, default, range and '
                'source (paper or assumption); doc/model.md explains them, doc/graph.md the node '
                'options and topics.',
                96,
            ),
        ]
    lines += ['', 'Exit status: 0 done, 1 failed, 2 a bad parameter (refused at start-up).']
    return '\n'.join(lines)


def parameters_help(name: str) -> str:
    """``NODE --help-parameters``: every parameter of the shared configuration."""
    from ..core.params import parameter_specs

    lines = [
        f'Parameters of the shared configuration ({name} declares each, read-only):',
        f'  {"name:=default":<44} {"unit":<10} {"range / choices":<22} source: meaning',
    ]
    for key, default, meta in parameter_specs():
        if 'choices' in meta:
            rng = '|'.join(meta['choices'])
        elif 'lo' in meta:
            lo, hi = meta['lo'], meta['hi']
            rng = (
                ('(' if meta.get('lo_open') else '[')
                + ('-inf' if lo is None else f'{lo:g}')
                + ', '
                + ('inf)' if hi is None else f'{hi:g}]')
            )
        else:
            rng = 'text'
        lines.append(
            f'  {key + ":=" + _value_text(default):<44} {meta.get("unit") or "-":<10} '
            f'{rng:<22} {meta.get("source", "")}: {meta.get("doc", "")}'
        )
    return '\n'.join(lines)


def run(node_factory: Callable[[], Node], name: str, args: list[str] | None = None) -> int:
    """Jazzy ``main()``: init, build, spin, and exit non-zero on a core error.

    A node class with ``ORDERLY_STOP = True`` handles SIGINT/SIGTERM itself (rclpy's handlers
    would invalidate the context at once): the signal ends the spin, and its
    ``orderly_stop()`` runs before the node is destroyed, also after its own fatal error.
    """
    if args is None:
        args = sys.argv
    mine = args[1 : args.index('--ros-args')] if '--ros-args' in args else args[1:]
    if '--help-parameters' in mine:
        print(
            parameters_help(name)
            if getattr(node_factory, 'CORE_PARAMETERS', False)
            else f'{name} takes no parameter of the shared configuration; its own parameters: '
            f'{name} --help'
        )
        return ExitCode.OK
    if any(a in ('-h', '--help') for a in mine):
        print(node_help(name, node_factory))
        return ExitCode.OK
    orderly = bool(getattr(node_factory, 'ORDERLY_STOP', False))
    node: Node | None = None
    stop_requested = None
    if orderly:
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        stop_requested = _install_stop_handlers(lambda: node)
    else:
        rclpy.init(args=args)
    code: int = ExitCode.OK
    try:
        node = node_factory()
        spin(make_executor(), [node], stop_requested=stop_requested)
        code = getattr(node, 'exit_code', ExitCode.OK)
    except Finished as done:
        code = done.code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = getattr(node, 'exit_code', ExitCode.OK) if node is not None else ExitCode.OK
    except ConfigError as err:
        print(f'[{name}] error: refusing to start: {err}', file=sys.stderr, flush=True)
        code = ExitCode.USAGE
    except TractorHosmError as err:
        print(f'[{name}] error: {err}', file=sys.stderr, flush=True)
        code = err.exit_code
    except Exception:
        # SIGINT/SIGTERM shut the context down while the executor was building its wait set
        # (rclpy raises RCLError "context is not valid"): an orderly stop, not a failure.
        if rclpy.ok():
            raise
        code = getattr(node, 'exit_code', ExitCode.OK) if node is not None else ExitCode.OK
    finally:
        if node is not None:
            if orderly and rclpy.ok():
                try:
                    node.orderly_stop()  # type: ignore[attr-defined]
                except Exception as err:  # never mask the reason the node is ending
                    print(
                        f'[{name}] error: orderly stop failed: {err!r}', file=sys.stderr, flush=True
                    )
                    code = code or ExitCode.FAILED
            report_published(node, name)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
