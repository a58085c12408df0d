"""Shadow mode: the reference, estimator and controller recompute a recorded drive's commands.

:class:`Shadow` takes a bag of a lockstep run (``tractor-hosm launch --record``, ``make
run``), reads the run's configuration from it (``controller/config``), and in one go:

1. starts ``recorder_node`` (the recomputed commands and the shadow run's configuration),
   ``reference_node``, ``estimator_node`` (``hosm`` only) and ``controller_node`` with that
   configuration (``--set`` overrides on top) on the simulated clock, no simulator;
2. starts ``replay_node`` with the bag's sensor topics (tractor/twist, implement/twist,
   hitch_angle, driver/road_wheel_angle), paced in lockstep by the controller's answers on
   ``afs/steer_angle_cmd``: deterministic and lossless at any speed;
3. once every tick is answered, stops every process (SIGINT, the recorder closing its bag;
   SIGTERM and SIGKILL after timeouts), so nothing is left running;
4. compares the recomputed commands with the recorded ones tick by tick and writes the
   comparison (``comparison.csv``, ``comparison.json``) next to the new bag and the logs.

Only a lockstep run's bag can be replayed in lockstep (one message per control tick on every
topic, stamped ``t_k = k h``); any other bag is refused before anything starts, with the
reason (:func:`read_lockstep_bag`).
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from ..core.control import ESTIMATOR_MODES
from ..core.errors import ConfigError, ExitCode, InputError
from ..core.params import (
    Config,
    check_override_names,
    from_mapping,
    to_mapping,
    with_overrides,
    write_parameter_file,
)
from ..core.topics import (
    AFS_ANGLE_CMD,
    CLOCK,
    COMMAND_STAMPED,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    ROAD_WHEEL,
    RTV_MOMENT_CMD,
    RUN_CONFIG,
    TRACTOR_TWIST,
)
from ..nodes.registry import NODES
from .console import Console
from .processes import Child, ros_args, start, stop_all
from .waiting import wait_until

SENSORS = tuple('/' + t for t in (TRACTOR_TWIST, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL))
"""What the tractor measured: the topics replayed."""
COMMANDS = ('/' + AFS_ANGLE_CMD, '/' + RTV_MOMENT_CMD)
"""What the controller commands: recorded again and compared (units: rad, N m)."""
UNITS = {COMMANDS[0]: 'rad', COMMANDS[1]: 'N m'}
PACE_TOPIC = COMMANDS[0]
OVERRIDES_SOURCE = 'command line (--set)'
START_TIMEOUT_S = 60.0
QUIET_TIMEOUT_S = 30.0
"""No new answer for this long (wall) while ticks are missing: the shadow run failed."""

_READS = {
    'reference_node': (ROAD_WHEEL, TRACTOR_TWIST),
    'estimator_node': (TRACTOR_TWIST,),
    'controller_node': (TRACTOR_TWIST, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL),
}
"""The replayed topics each node reads with ``timing: tick`` in every mode but
``predictive`` (the graph test builds each node and compares)."""
_READS_PREDICTIVE = {
    **_READS,
    'estimator_node': (TRACTOR_TWIST, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL),
}
"""With ``controller.mode: predictive`` the estimator node is the law's observer."""


def sensor_readers(nodes: tuple[str, ...], mode: str) -> dict[str, int]:
    """``{replayed topic: subscriptions}`` the shadow run's ``nodes`` make on it: the exact
    count replay_node waits for before its first tick (``min_subscribers``). With one
    matched reader per topic only, a second reader matching a moment later (a node slower
    to start on a busy machine) would miss the first ticks, and lockstep would wait for
    an answer that never comes."""
    out = dict.fromkeys(SENSORS, 0)
    reads = _READS_PREDICTIVE if mode == 'predictive' else _READS
    for node in nodes:
        for topic in reads[node]:
            out['/' + topic] += 1
    return out


@dataclass(frozen=True)
class RecordedRun:
    """A lockstep run's bag, as shadow mode needs it."""

    path: pathlib.Path
    config: dict[str, Any]
    """The run's configuration (``core.params.to_mapping`` form), from ``controller/config``."""
    period_s: float
    ticks: int
    """Control ticks in the bag (messages on tractor/twist)."""
    commands: dict[str, list[float]]
    """The recorded commands per topic, in tick order."""


def read_lockstep_bag(path: str | pathlib.Path) -> RecordedRun:
    """Read a bag of a lockstep run: its configuration, tick count and commands.

    Raises
    ------
    InputError
        If the bag is unreadable, lacks a topic shadow mode needs, or is not a lockstep
        run's bag (a by-wire run, a realtime run, a bag cut short at its start), naming why.
    """
    import yaml

    from ..bag.io import bag_dir, decode, info, iter_messages, typestore

    meta = info(path)
    where = bag_dir(path)
    topics = meta['topics']
    if '/' + COMMAND_STAMPED in topics:
        raise InputError(
            f'{where}: a by-wire run (it has /{COMMAND_STAMPED}): its inputs '
            'came on the wall clock, not one per tick, so it cannot be replayed '
            'in lockstep; shadow mode needs a lockstep run (tractor-hosm launch '
            '--record DIR)'
        )
    missing = [t for t in (*SENSORS, *COMMANDS, '/' + RUN_CONFIG, CLOCK) if t not in topics]
    if missing:
        raise InputError(
            f'{where}: shadow mode needs {", ".join(missing)} in the bag '
            '(a lockstep run recorded with every topic: tractor-hosm launch '
            '--record DIR)'
        )
    store = typestore()
    config = None
    for m in iter_messages(path, {'/' + RUN_CONFIG}):
        config = yaml.safe_load(decode(m.msgtype, m.data, store).data)
    if not isinstance(config, dict):
        raise InputError(f'{where}: /{RUN_CONFIG} holds no configuration mapping')
    try:
        period_s = float(config['controller']['period_s'])
    except (KeyError, TypeError, ValueError):
        raise InputError(f'{where}: /{RUN_CONFIG} has no controller.period_s') from None
    ticks = 0
    for m in iter_messages(path, {SENSORS[0]}):
        st = decode(m.msgtype, m.data, store).header.stamp
        t_s = st.sec + st.nanosec * 1e-9
        if abs(t_s - ticks * period_s) > 1e-6:
            raise InputError(
                f'{where}: not a lockstep run: message {ticks} of {SENSORS[0]} is stamped '
                f'{t_s:.6f} s, not tick {ticks} (t = {ticks * period_s:.6f} s at '
                f'{period_s:g} s per tick); shadow mode replays one message per tick'
            )
        ticks += 1
    commands = {
        t: [float(decode(m.msgtype, m.data, store).data) for m in iter_messages(path, {t})]
        for t in COMMANDS
    }
    for topic in (*SENSORS[1:], *COMMANDS):
        n = topics[topic]['count']
        if not ticks <= n <= ticks + 1:
            raise InputError(
                f'{where}: not a lockstep run: {n} messages on {topic} for '
                f'{ticks} ticks (one per tick expected)'
            )
    if ticks == 0:
        raise InputError(f'{where}: no tick on {SENSORS[0]}')
    return RecordedRun(where, config, period_s, ticks, commands)


def compare(recorded: list[float], recomputed: list[float], period_s: float) -> dict[str, Any]:
    """Tick-by-tick comparison of two command sequences (index = tick).

    Returns counts, ``identical`` (every tick equal, bit for bit, and as many ticks), the
    largest absolute difference with its time, the first differing tick's time and the RMS
    of the differences over the common ticks.
    """
    n = min(len(recorded), len(recomputed))
    diffs = [recomputed[k] - recorded[k] for k in range(n)]
    first = next(
        (
            k
            for k, d in enumerate(diffs)
            if d != 0.0 or math.isnan(recorded[k]) != math.isnan(recomputed[k])
        ),
        None,
    )
    k_max = max(range(n), key=lambda k: abs(diffs[k])) if n else None
    return {
        'recorded': len(recorded),
        'recomputed': len(recomputed),
        'identical': first is None and len(recorded) == len(recomputed),
        'max_abs_difference': abs(diffs[k_max]) if k_max is not None else math.nan,
        't_max_difference_s': k_max * period_s if k_max is not None else None,
        't_first_difference_s': first * period_s if first is not None else None,
        'rms_difference': math.sqrt(sum(d * d for d in diffs) / n) if n else math.nan,
    }


@dataclass
class ShadowOptions:
    """What to shadow (the options of ``tractor-hosm shadow``)."""

    bag: pathlib.Path
    out: pathlib.Path | None = None
    """Output folder (default: ``BAG_shadow`` next to the bag)."""
    set: list[tuple[str, Any]] = field(default_factory=list)
    """Parameter overrides on top of the bag's configuration."""
    pace_window: int = 20


class Shadow:
    """One shadow run.

    Raises
    ------
    InputError, ConfigError
        At construction, for a bag shadow mode cannot replay, a bad override or an output
        folder holding a shadow bag already (nothing started).
    """

    def __init__(self, opt: ShadowOptions, console: Console | None = None) -> None:
        self.opt = opt
        self.console = console or Console()
        self.recorded = read_lockstep_bag(opt.bag)
        try:
            cfg = from_mapping(Config, self.recorded.config)
        except ConfigError as err:
            raise InputError(f'{self.recorded.path}: its configuration: {err}') from err
        overrides = dict(opt.set or [])
        if overrides:
            check_override_names(overrides, OVERRIDES_SOURCE)
            try:
                cfg = with_overrides(cfg, overrides)
            except ConfigError as err:
                raise ConfigError(f'{OVERRIDES_SOURCE}: {err}') from err
        if cfg.controller.period_s != self.recorded.period_s:
            raise ConfigError(
                f'{OVERRIDES_SOURCE}: controller.period_s must stay '
                f'{self.recorded.period_s:g} s, the period of the recorded ticks'
            )
        self.cfg = cfg
        self.overrides = overrides
        folder = self.recorded.path
        self.out = pathlib.Path(opt.out) if opt.out else folder.with_name(folder.name + '_shadow')
        self.bag_out = self.out / 'bag'
        if self.bag_out.exists():
            raise ConfigError(
                f'{self.bag_out} exists already (a previous shadow run?); choose another --out'
            )
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_dir = self.out / 'logs'
        self.log_dir.mkdir(exist_ok=True)
        self.parameters = write_parameter_file(
            self.log_dir / 'parameters.yaml',
            cfg,
            header=f'Shadow run of {self.recorded.path}: its recorded configuration'
            + (
                f', with {", ".join(f"{k}={v}" for k, v in overrides.items())}' if overrides else ''
            ),
        )
        self.nodes = (
            ('reference_node',)
            + (('estimator_node',) if cfg.controller.mode in ESTIMATOR_MODES else ())
            + ('controller_node',)
        )
        self._stop_signal: int | None = None
        self.t_start = time.monotonic()

    # --- processes -------------------------------------------------------------------------

    def _command(self, name: str, params: dict[str, Any]) -> list[str]:
        return [sys.executable, '-m', NODES[name].module] + ros_args(self.parameters, params, [])

    def recorder_command(self) -> list[str]:
        return self._command(
            'recorder_node',
            {
                'use_sim_time': True,
                'bag_path': str(self.bag_out),
                'status_period_s': 0.25,
                'topics': ','.join((*COMMANDS, '/' + RUN_CONFIG)),
            },
        )

    def node_command(self, name: str) -> list[str]:
        return self._command(name, {'use_sim_time': True, 'timing': 'tick'})

    def replay_command(self) -> list[str]:
        return self._command(
            'replay_node',
            {
                'bag_path': str(self.recorded.path),
                'topics': ','.join(SENSORS),
                'pace_topic': PACE_TOPIC,
                'pace_period_s': self.recorded.period_s,
                'pace_window': self.opt.pace_window,
                'wait_subscribers_s': START_TIMEOUT_S,
                'min_subscribers': ','.join(
                    f'{t}={n}'
                    for t, n in sensor_readers(self.nodes, self.cfg.controller.mode).items()
                    if n
                ),
            },
        )

    # --- the run ---------------------------------------------------------------------------

    def run(self) -> int:
        """Start, replay, record, stop, compare. Returns the exit status."""
        import rclpy

        from ..ros.main import make_executor
        from .run_logger import RecorderMonitor

        cfg = self.cfg
        n = self.recorded.ticks
        self.console.event(
            f'shadow run of {self.recorded.path}: {n} ticks at {cfg.controller.period_s:g} s, '
            f'{cfg.controller.mode} law, scenario {cfg.scenario.name or "(none)"}'
            + (f', overrides {self.overrides}' if self.overrides else '')
            + f'\n  {", ".join(self.nodes)} against the recorded sensor topics; output in '
            f'{self.out}'
        )
        rclpy.init(args=['tractor-hosm-shadow'])
        monitor = RecorderMonitor()
        executor = make_executor()
        executor.add_node(monitor)
        done = threading.Event()

        def spin() -> None:
            while rclpy.ok() and not done.is_set():
                executor.spin_once(timeout_sec=0.1)

        thread = threading.Thread(target=spin, daemon=True)
        thread.start()
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        children: list[Child] = []
        code: int = ExitCode.OK
        try:
            code = self._run(children, monitor)
        finally:
            recorder = [c for c in children if c.name == 'recorder_node']
            stop_all([c for c in children if c not in recorder])
            if recorder:
                monitor.wait_quiet(timeout_s=30.0)
            stop_all(recorder)
            for s, h in old.items():
                signal.signal(s, h)
            done.set()
            thread.join(timeout=5.0)
            executor.shutdown()
            monitor.destroy_node()
            rclpy.try_shutdown()
        self.console.clear()
        for c in children:
            if c.name == 'recorder_node' and c.proc.returncode != 0:
                self.console.error(c.failure('failed'))
                return ExitCode.FAILED
        if code != ExitCode.OK:
            return code
        return self.report()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._stop_signal = signum

    def _status(self, text: str) -> None:
        self.console.status(
            f'  {time.monotonic() - self.t_start:6.1f} s: {text}', min_interval_s=1.0
        )

    def _run(self, children: list[Child], monitor: Any) -> int:
        n = self.recorded.ticks
        children.append(start('recorder_node', self.recorder_command(), self.log_dir))
        for name in self.nodes:
            children.append(start(name, self.node_command(name), self.log_dir))

        def died() -> bool:
            return any(not c.running for c in children) or self._stop_signal is not None

        def failed() -> int:
            if self._stop_signal is not None:
                self.console.error(f'stopping on signal {self._stop_signal}')
                return ExitCode.FAILED
            dead = next(c for c in children if not c.running)
            self.console.error(dead.failure('exited early'))
            return ExitCode.FAILED

        # The recorder subscribes to a topic once it has discovered its publisher, the
        # controller (its commands are transient-local: a reader matching a moment later
        # still gets the first ones); the replay then waits for the nodes' subscriptions.
        wanted = {*COMMANDS, '/' + RUN_CONFIG}

        def up() -> bool:
            self._status(f'starting {", ".join(c.name for c in children)}')
            return wanted <= monitor.topics

        if not wait_until(up, START_TIMEOUT_S, abort=died):
            if died():
                return failed()
            self.console.error(
                f'error: the recorder found no publisher of '
                f'{", ".join(sorted(wanted - monitor.topics))} within '
                f'{START_TIMEOUT_S:g} s; logs in {self.log_dir}'
            )
            return ExitCode.FAILED
        replay = start('replay_node', self.replay_command(), self.log_dir)
        children.append(replay)
        self.console.event(
            f'nodes up {time.monotonic() - self.t_start:.1f} s after the start; '
            f'replaying {n} ticks in lockstep with controller_node'
        )
        progress = {'n': -1, 't': time.monotonic()}

        def answered() -> int:
            return min(monitor.counts.get(t, 0) for t in COMMANDS)

        def finished() -> bool:
            k = answered()
            if k != progress['n']:
                progress['n'], progress['t'] = k, time.monotonic()
            self._status(
                f'tick {k} of {n} answered'
                if k
                else 'starting replay_node (it waits for every reader)'
            )
            return k >= n

        def stuck() -> bool:
            # Before the first answer the replay may still wait for its readers.
            quiet_s = QUIET_TIMEOUT_S + (START_TIMEOUT_S if progress['n'] <= 0 else 0.0)
            others = [c for c in children if c is not replay]
            return (
                self._stop_signal is not None
                or any(not c.running for c in others)
                or (replay.proc.poll() not in (None, 0))
                or time.monotonic() - progress['t'] > quiet_s
            )

        if not wait_until(finished, timeout_s=24 * 3600.0, poll_s=0.1, abort=stuck):
            if self._stop_signal is not None or any(
                not c.running for c in children if c is not replay
            ):
                return failed()
            if replay.proc.poll() not in (None, 0):
                self.console.error(replay.failure('failed'))
                return ExitCode.FAILED
            self.console.error(
                f'error: {answered()} of {n} ticks answered, none for '
                f'{time.monotonic() - progress["t"]:.0f} s; logs in {self.log_dir}'
                + ''.join(f'\n  {c.name}, its last log lines:\n{c.tail()}' for c in children)
            )
            return ExitCode.FAILED
        self.console.event(
            f'all {n} ticks answered {time.monotonic() - self.t_start:.1f} s '
            'after the start; stopping every node'
        )
        return ExitCode.OK

    # --- comparison ------------------------------------------------------------------------

    def report(self) -> int:
        """Compare, write ``comparison.csv`` and ``comparison.json``, print the result."""
        from ..bag.io import decode, iter_messages, typestore

        store = typestore()
        h = self.recorded.period_s
        recomputed = {
            t: [
                float(decode(m.msgtype, m.data, store).data)
                for m in iter_messages(self.bag_out, {t})
            ]
            for t in COMMANDS
        }
        results = {t: compare(self.recorded.commands[t], recomputed[t], h) for t in COMMANDS}
        csv_path = self.out / 'comparison.csv'
        with csv_path.open('w', newline='', encoding='utf-8') as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    't_s',
                    'afs_recorded_rad',
                    'afs_recomputed_rad',
                    'afs_difference_rad',
                    'yaw_moment_recorded_nm',
                    'yaw_moment_recomputed_nm',
                    'yaw_moment_difference_nm',
                ]
            )
            a_rec, a_new = self.recorded.commands[COMMANDS[0]], recomputed[COMMANDS[0]]
            m_rec, m_new = self.recorded.commands[COMMANDS[1]], recomputed[COMMANDS[1]]
            for k in range(min(len(a_rec), len(a_new), len(m_rec), len(m_new))):
                w.writerow(
                    [
                        repr(k * h),
                        repr(a_rec[k]),
                        repr(a_new[k]),
                        repr(a_new[k] - a_rec[k]),
                        repr(m_rec[k]),
                        repr(m_new[k]),
                        repr(m_new[k] - m_rec[k]),
                    ]
                )
        json_path = self.out / 'comparison.json'
        json_path.write_text(
            json.dumps(
                {
                    'recorded_bag': str(self.recorded.path),
                    'shadow_bag': str(self.bag_out),
                    'ticks': self.recorded.ticks,
                    'period_s': h,
                    'nodes': list(self.nodes),
                    'overrides': self.overrides,
                    'config': to_mapping(self.cfg),
                    'commands': {t: {**r, 'unit': UNITS[t]} for t, r in results.items()},
                },
                indent=1,
                default=str,
            )
            + '\n',
            encoding='utf-8',
        )
        complete = True
        self.console.event('recomputed against recorded commands, tick by tick:')
        for t, r in results.items():
            unit = UNITS[t]
            head = f'  {t}: {r["recomputed"]} recomputed, {r["recorded"]} recorded: '
            if r['identical']:
                self.console.event(head + 'identical, bit for bit')
            else:
                where = (
                    f' at t = {r["t_max_difference_s"]:.3f} s'
                    if r['t_max_difference_s'] is not None
                    else ''
                )
                first = (
                    f', first difference at t = {r["t_first_difference_s"]:.3f} s'
                    if r['t_first_difference_s'] is not None
                    else ''
                )
                self.console.event(
                    head + f'max |difference| {r["max_abs_difference"]:.3e} '
                    f'{unit}{where}, RMS {r["rms_difference"]:.3e} {unit}{first}'
                )
            complete = complete and r['recomputed'] >= r['recorded']
        self.console.event(
            f'comparison: {csv_path} (per tick), {json_path}\n'
            f'recomputed commands: {self.bag_out} (tractor-hosm bag info '
            f'{self.bag_out}); logs: {self.log_dir}'
        )
        if not complete:
            self.console.error('error: fewer commands recomputed than recorded')
            return ExitCode.FAILED
        return ExitCode.OK
