"""The launcher: start the node graph, watch it, stop it cleanly, report the run.

:class:`Launch` starts each node as its own process (or all of them in one process with one
executor), passes them one resolved parameter file and the remappings, shows progress
(simulated time, real-time factor), waits until sim_node ends the scenario, then stops the
rest: SIGINT, then SIGTERM and SIGKILL after timeouts, so nothing is left behind. If any node
dies or fails to start, the launcher stops the others, names the node, shows its last log
lines and fails. ``tractor-hosm launch`` is its command line (:mod:`..cli.launch`).

The console shows the start-up as a phase of the status line (which nodes it still waits
for), then, in a simulation, simulated time and real-time factor; in by-wire operation every
change of the safety gate with its reason, a status line every second (state, input ages,
commands) and a summary at the end (time engaged, faults, rejected samples per input; for the
stand-in tractor its tracking). An option that does not apply to the chosen mode is refused
(:func:`check_options`), never ignored.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ..core.control import ESTIMATOR_MODES
from ..core.errors import ConfigError, ExitCode
from ..core.metrics import format_metrics, metrics_of_columns
from ..core.params import Config, node_sections, write_parameter_file
from ..core.resources import BY_WIRE_CONFIG, DEFAULT_CONFIG
from ..core.scenarios import resolve
from ..core.simulate import n_ticks, write_csv, write_json
from ..core.topics import (
    COMMAND_STAMPED,
    HITCH_ANGLE,
    IMPLEMENT_TWIST,
    ODOM,
    ROAD_WHEEL,
    TRACKING_ERROR,
    TRACTOR_ACCEL,
    TRACTOR_TWIST,
    TRUE_REFERENCE,
)
from ..nodes.registry import BY_WIRE_NODES, GRAPH_NODES, NODES
from .console import Console
from .processes import Child, ros_args, start, stop_all
from .startup import StartupWatch, first_tick_wait
from .waiting import wait_until

# How long the launcher waits for the graph to come up, and for an observer to drain.
START_TIMEOUT_S = 60.0
DRAIN_QUIET_S = 5.0
# After a stop at the wall-time limit nothing more is coming: a shorter quiet time.
DRAIN_QUIET_CUT_S = 1.0
STATUS_PERIOD_S = 1.0
BY_WIRE_INPUTS = (TRACTOR_TWIST, IMPLEMENT_TWIST, HITCH_ANGLE, ROAD_WHEEL)
"""What a tractor must publish for the by-wire nodes (doc/by_wire.md, topic contract); the
predictive law's observer also reads TRACTOR_ACCEL."""


def by_wire_inputs(cfg: Config) -> tuple[str, ...]:
    """The tractor topics the by-wire nodes of ``cfg``'s controller mode read."""
    return BY_WIRE_INPUTS + ((TRACTOR_ACCEL,) if cfg.controller.mode == 'predictive' else ())


STARTUP_MEASURED_S = (8.0, 8.4)
"""The start-up, launch to first tick, median and maximum (s), recorded or not (the larger of
each): doc/benchmarks.md, *Start-up* (``benchmarks/startup.py``); a test keeps them equal."""
STARTUP_NOTE = (
    f'the start-up takes {STARTUP_MEASURED_S[0]:.1f} s (median), at most '
    f'{STARTUP_MEASURED_S[1]:.1f} s measured on a 2-core machine, recorded or not: '
    'Python and rclpy in every process, DDS discovery'
)


@dataclass
class LaunchOptions:
    """What to launch (the options of ``tractor-hosm launch``, ``doc/graph.md``)."""

    config: str = DEFAULT_CONFIG
    scenario: str | None = None
    controller: str | None = None
    plant: str | None = None
    period: float | None = None
    duration: float | None = None
    set: list[tuple[str, Any]] = field(default_factory=list)
    mode: str | None = None
    """sim_node's mode; None: lockstep (realtime for the stand-in tractor)."""
    rate_factor: float | None = None
    """Realtime mode: simulated seconds per wall second; None: 1."""
    single_process: bool = False
    nodes: list[str] | None = None
    remap: list[str] = field(default_factory=list)
    csv: str | None = None
    json: str | None = None
    log_dir: str | None = None
    record_rows: bool = True
    record: pathlib.Path | None = None
    record_topics: list[str] | None = None
    record_flush: float = 1.0
    record_compression: str | None = None
    by_wire: bool = False
    stand_in: bool = False
    external_readers: int = 0
    foxglove: bool = False
    """Also run foxglove_node (in the launcher's process): every topic live on
    ws://foxglove_host:foxglove_port."""
    foxglove_port: int | None = None
    foxglove_host: str | None = None
    duration_wall: float | None = None
    """Stop after this much wall time of operation (s): counted from the first simulated
    tick, or in by-wire operation without a simulator from the controller's first command."""

    @classmethod
    def from_namespace(cls, ns: Any) -> 'LaunchOptions':
        """The options of an ``argparse`` namespace (attributes of the same names)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in vars(ns).items() if k in names and v is not None})


def check_options(opt: LaunchOptions) -> None:
    """Refuse every option that would not apply to the chosen mode (nothing is ignored).

    Raises
    ------
    ConfigError
        Naming the option, why it does not apply and what to use instead.
    """
    problems: list[str] = []
    by_wire = opt.by_wire or opt.stand_in
    flag = '--stand-in' if opt.stand_in else '--by-wire'
    if by_wire:
        if opt.mode is not None:
            problems.append(
                f'--mode: {flag} fixes the mode (the controller on the wall clock'
                + (', the stand-in tractor in realtime)' if opt.stand_in else ')')
            )
        if opt.rate_factor is not None:
            problems.append(f'--rate-factor: {flag} runs on the wall clock, at real time')
        if opt.csv or opt.json:
            problems.append(
                f'--csv/--json: {flag} assembles no per-tick rows (the bus has no '
                'ticks); record the run with --record DIR'
            )
        if opt.single_process:
            problems.append(
                f'--single-process: not with {flag} (each by-wire node runs in '
                'its own process with its own timing options)'
            )
    if opt.by_wire and not opt.stand_in:
        if opt.duration is not None:
            problems.append(
                '--duration: simulated time, but --by-wire runs on the wall '
                'clock until Ctrl-C; use --duration-wall SECONDS'
            )
        if opt.plant is not None:
            problems.append('--plant: --by-wire runs no simulated plant (add --stand-in for one)')
        if opt.external_readers:
            problems.append('--external-readers: --by-wire runs no sim_node to wait for them')
    if not by_wire and opt.rate_factor is not None and (opt.mode or 'lockstep') != 'realtime':
        problems.append(
            '--rate-factor: applies to --mode realtime only (lockstep runs as '
            'fast as the graph can)'
        )
    if not opt.record_rows and not by_wire and (opt.csv or opt.json):
        problems.append('--csv/--json: --no-rows assembles no rows to write')
    if opt.record is None:
        for name, value in (
            ('--record-topics', opt.record_topics),
            ('--record-compression', opt.record_compression),
        ):
            if value:
                problems.append(f'{name}: needs --record DIR')
        if opt.record_flush != LaunchOptions.record_flush:
            problems.append('--record-flush: needs --record DIR')
    if not opt.foxglove:
        for name, value in (
            ('--foxglove-port', opt.foxglove_port),
            ('--foxglove-host', opt.foxglove_host),
        ):
            if value is not None:
                problems.append(f'{name}: needs --foxglove')
    if problems:
        raise ConfigError('; '.join(problems))


class Launch:
    """One run of the graph.

    Parameters
    ----------
    opt
        What to launch.
    console
        Where progress, events and results go (default: stdout and stderr).

    Raises
    ------
    ConfigError
        At construction, for a bad configuration, scenario or option (nothing started).
    """

    def __init__(self, opt: LaunchOptions, console: Console | None = None) -> None:
        check_options(opt)
        self.opt = opt
        self.console = console or Console()
        self.by_wire = bool(opt.by_wire or opt.stand_in)
        self.mode = 'realtime' if opt.stand_in else (opt.mode or 'lockstep')
        self.rate_factor = 1.0 if opt.rate_factor is None else float(opt.rate_factor)
        if self.by_wire:
            if opt.config == DEFAULT_CONFIG:
                opt.config = BY_WIRE_CONFIG
            opt.record_rows = False  # no simulated ticks to assemble
        overrides: dict[str, Any] = dict(opt.set or [])
        for key, value in (
            ('controller.mode', opt.controller),
            ('plant.model', opt.plant),
            ('controller.period_s', opt.period),
            ('scenario.duration_s', opt.duration),
        ):
            if value is not None:
                overrides[key] = value
        # Refuse bad input before anything starts.
        resolved = resolve(opt.config, opt.scenario, overrides)
        self.cfg: Config = resolved.cfg
        self.scenario = resolved.scenario
        if opt.nodes:
            self.nodes: tuple[str, ...] = tuple(opt.nodes)
        elif self.by_wire:
            self.nodes = tuple(
                n
                for n in BY_WIRE_NODES
                if n != 'estimator_node' or self.cfg.controller.mode in ESTIMATOR_MODES
            )
            if opt.stand_in:
                self.nodes = ('steer_node', *self.nodes, 'sim_node')
        else:
            self.nodes = tuple(
                n
                for n in GRAPH_NODES
                if n != 'estimator_node' or self.cfg.controller.mode in ESTIMATOR_MODES
            )
        if opt.record is not None and opt.record.exists():
            raise ConfigError(f'--record {opt.record}: exists already; refusing to overwrite a bag')
        if opt.foxglove:
            from ..bag.foxglove import check_view

            # No SDK or a taken port is refused here, before any process starts.
            check_view(opt.foxglove_host, opt.foxglove_port)
        self.log_dir = pathlib.Path(opt.log_dir or tempfile.mkdtemp(prefix='tractor_hosm_'))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        # One resolved parameter file for every node: every value explicit, as the run used
        # it (scenario presets expanded, overrides applied), plus the base file's node
        # sections.
        self.parameters = write_parameter_file(
            self.log_dir / 'parameters.yaml',
            self.cfg,
            node_sections(resolved.base),
            header=f'Parameters of this run, resolved from {resolved.base}'
            + (f' and the scenario {self.scenario.path}' if self.scenario else ''),
        )
        self._stop_signal: int | None = None
        self._t_starting = -1e9
        self.cut_by_wall = False
        self.t_launch = time.monotonic()
        self.recorder_report: list[str] = []

    # --- what to start ----------------------------------------------------------------

    def tractor_readers(self) -> int:
        """Subscriptions on tractor/twist sim_node must see matched before its first tick.

        Exact, not a lower bound: with one reader too few counted, sim_node could start
        before a recorder or an external reader had matched and that reader would miss the
        first ticks. The reference follows the measured speed in a simulated run (not by
        wire); the graph test compares this count with the nodes' subscriptions.
        """
        return (
            ('controller_node' in self.nodes)
            + ('estimator_node' in self.nodes)
            + ('reference_node' in self.nodes and not self.by_wire)
            + bool(self.opt.record_rows)
            + bool(self.opt.record)
            + self.opt.external_readers
        )

    def commands(self) -> list[tuple[str, list[str]]]:
        """``(name, argv)`` of every process to start, the recorder first."""
        py = [sys.executable, '-m']
        opt = self.opt
        sim_opts = {
            'mode': self.mode,
            'rate_factor': self.rate_factor,
            'min_tractor_subscribers': self.tractor_readers(),
            'observed': bool(opt.record_rows or (opt.record and not opt.record_topics)),
        }
        remaps = opt.remap or []
        out = []
        if opt.record:
            rec: dict[str, Any] = {
                'use_sim_time': 'sim_node' in self.nodes and not self.by_wire,
                'bag_path': str(opt.record),
                'flush_period_s': float(opt.record_flush),
                'status_period_s': 0.25,
            }
            if opt.record_compression:
                rec['compression'] = opt.record_compression
            if opt.record_topics:
                rec['topics'] = ','.join(opt.record_topics)
            out.append(
                (
                    'recorder_node',
                    py + [NODES['recorder_node'].module] + ros_args(self.parameters, rec, remaps),
                )
            )
        if opt.single_process:
            extra = sim_opts if 'sim_node' in self.nodes else {}
            return out + [
                (
                    'graph',
                    py
                    + ['tractor_hosm_ros.launcher.graph_process', *self.nodes]
                    + ros_args(self.parameters, extra, remaps),
                )
            ]
        for name in self.nodes:
            params: dict[str, Any] = {}
            if name == 'sim_node':
                params.update(sim_opts)
            elif self.by_wire and name in BY_WIRE_NODES:
                params.update({'use_sim_time': False, 'timing': 'by_wire'})
            elif self.by_wire and name == 'steer_node':
                params.update({'use_sim_time': True, 'lookahead_ticks': 0})
            else:
                params['use_sim_time'] = 'sim_node' in self.nodes
            out.append(
                (name, py + [NODES[name].module] + ros_args(self.parameters, params, remaps))
            )
        return out

    def foxglove_parameters(self) -> dict[str, Any]:
        """foxglove_node's options: where it listens, and its clock."""
        from ..bag.foxglove import foxglove_address

        host, port = foxglove_address(self.opt.foxglove_host, self.opt.foxglove_port)
        return {
            'host': host,
            'port': port,
            'sim_time': 'sim_node' in self.nodes and not self.by_wire,
        }

    def remapped(self, topic: str) -> str:
        """Absolute name of ``topic`` after the launcher's remappings."""
        for remap in self.opt.remap or []:
            src, _, dst = remap.partition(':=')
            if src.lstrip('/') == topic.lstrip('/'):
                topic = dst
        return '/' + topic.lstrip('/')

    def publishers(self) -> dict[str, tuple[str, ...]]:
        """The topics each started node other than sim_node publishes in this run's controller
        mode (:meth:`~..nodes.registry.NodeInfo.topics`)."""
        out: dict[str, tuple[str, ...]] = {}
        for name in self.nodes:
            if name == 'sim_node':
                continue
            out[name] = NODES[name].topics(self.cfg.controller.mode, self.by_wire)
        return out

    # --- the run ------------------------------------------------------------------------

    def run(self) -> int:
        """Start, watch and stop the graph; print the metrics. Returns the exit status."""
        import rclpy

        self.t_launch = time.monotonic()
        rclpy.init(args=['tractor-hosm-launch'])
        observers = _Observers(self)
        children: list[Child] = []
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        code = ExitCode.OK
        t0 = time.monotonic()
        try:
            failed = self._start(children, observers)
            if failed:
                self.console.error(failed)
                code = ExitCode.FAILED
            else:
                code = self._watch(children, observers)
            if code == ExitCode.OK and observers.logger is not None and not self.cut_by_wall:
                # The last tick's messages may still be in flight; the logger's
                # subscriptions keep every message: wait while it is still catching up.
                observers.drain_logger(n_ticks(self.cfg))
        finally:
            code = self._stop(children, observers, code)
            for s, h in old.items():
                signal.signal(s, h)
        if self.cut_by_wall and observers.logger is not None:
            observers.drain_logger(n_ticks(self.cfg), DRAIN_QUIET_CUT_S)
        wall = time.monotonic() - (observers.t_first_tick or t0)
        for line in observers.take_events():
            self.console.event(line)
        failed = observers.failure()
        if failed:
            self.console.error(failed)
            code = ExitCode.FAILED
        if observers.logger is not None and code == ExitCode.OK:
            code = self.report(observers.logger, wall)
        for lines in observers.summaries():
            self.console.event('\n'.join(lines))
        if self.recorder_report:
            self.console.event('\n'.join(self.recorder_report))
        observers.close()
        rclpy.try_shutdown()
        return code

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._stop_signal = signum

    def _starting(self, what: Callable[[], str]) -> None:
        """The start-up phase on the status line, once a second: time since the launch,
        what it waits for (``what()``, asked only when the line is due)."""
        now = time.monotonic()
        if now - self._t_starting < STATUS_PERIOD_S:
            return
        self._t_starting = now
        self.console.status(f'  starting: {now - self.t_launch:5.1f} s, {what()}')

    def _start(self, children: list[Child], observers: '_Observers') -> str | None:
        """Start every node, sim_node last once the observers have matched the others;
        the error if they did not within ``START_TIMEOUT_S`` (None: started, or a node
        died, which :meth:`_watch` reports)."""
        cmds = self.commands()
        names = [c[0] for c in cmds]
        self.console.event(
            f'starting {", ".join(names)} '
            f'({"one process" if self.opt.single_process else "one process each"}); logs in '
            f'{self.log_dir}\n  ({STARTUP_NOTE})'
        )
        if self.by_wire:
            self.console.event(
                '  by-wire: every change of the safety gate is printed with its reason, a '
                'status line every second; Ctrl-C stops (the commands ramp to zero)'
                + (
                    f'; stops after {self.opt.duration_wall:g} s of operation'
                    if self.opt.duration_wall
                    else ''
                )
            )
        if self.opt.foxglove:
            from ..bag.foxglove import foxglove_view_note

            for line in foxglove_view_note(**self.foxglove_parameters()):
                self.console.event(line)
        for name, cmd in [c for c in cmds if c[0] != 'sim_node']:
            children.append(start(name, cmd, self.log_dir))

        def died() -> bool:
            return any(not c.running for c in children) or self._stop_signal is not None

        def shown(condition: Any) -> Any:
            def check() -> bool:
                ok = bool(condition())
                if not ok:
                    self._starting(observers.waiting_for)
                return ok

            return check

        startup = observers.startup
        if startup is not None and not wait_until(
            shown(startup.ready), START_TIMEOUT_S, abort=died
        ):
            if not died():
                return (
                    f'error: start-up: after {START_TIMEOUT_S:g} s still '
                    f'{startup.describe()}; logs in {self.log_dir}'
                )
        if observers.gate is not None and any(c[0] == 'sim_node' for c in cmds):
            # The stand-in: the gate's first changes come with the simulator's first ticks;
            # the monitor must hear them (the controller's status is not latched).
            observers.waiting_gate = True
            wait_until(shown(observers.gate.matched), START_TIMEOUT_S, abort=died)
            observers.waiting_gate = False
        for name, cmd in [c for c in cmds if c[0] == 'sim_node']:
            children.append(start(name, cmd, self.log_dir))
        observers.all_started = True
        return None

    def _watch(self, children: list[Child], observers: '_Observers') -> int:
        """Until the scenario ends, a node fails, a signal arrives or the wall time is up."""
        sim = next((c for c in children if c.name in ('sim_node', 'graph')), None)
        t_watch = time.monotonic()
        running = False
        last_status = 0.0
        while True:
            time.sleep(0.05)
            if self._stop_signal is not None:
                self.console.error(f'stopping on signal {self._stop_signal}')
                return ExitCode.FAILED
            for c in children:
                status = c.proc.poll()
                if status is not None and (c is not sim or status != 0):
                    self.console.error(c.failure('exited early' if c is not sim else 'failed'))
                    return ExitCode.FAILED
            if sim is not None and sim.proc.poll() == 0:
                return ExitCode.OK
            now = time.monotonic()
            t_op = observers.t_operation()
            if t_op is None and not observers.observes_start():
                t_op = t_watch
            if t_op is None:
                self._starting(observers.waiting_for)
                continue
            if not running:
                running = True
                self.console.event(
                    f'running: {observers.first_what()} '
                    f'{t_op - self.t_launch:.1f} s after the launch'
                )
            for line in observers.take_events():
                self.console.event(line)
            if self.opt.duration_wall and now - t_op >= self.opt.duration_wall:
                self.cut_by_wall = True
                self.console.event(
                    f'stopping: --duration-wall {self.opt.duration_wall:g} s of operation reached'
                )
                return ExitCode.OK
            if now - last_status >= STATUS_PERIOD_S:
                last_status = now
                self.console.status(observers.status_line(self.cfg.scenario.duration_s))

    def _stop(self, children: list[Child], observers: '_Observers', code: int) -> int:
        """Stop every node (the recorder last, after it has drained); its report."""
        recorder = [c for c in children if c.name == 'recorder_node']
        stop_all([c for c in children if c not in recorder])
        if recorder and observers.monitor is not None:
            # A tractor's bus (by wire, no stand-in) goes on: only what the stopped nodes
            # published tells the recorder has drained; otherwise everything recorded is ours.
            own = (
                {self.remapped(t) for ts in self.publishers().values() for t in ts}
                if self.by_wire and 'sim_node' not in self.nodes
                else None
            )
            observers.monitor.wait_quiet(timeout_s=30.0, topics=own)
        stop_all(recorder)
        for c in recorder:
            if c.proc.returncode != 0:
                self.console.error(c.failure('failed'))
                code = ExitCode.FAILED
            else:
                self.recorder_report = recorder_summary(c.tail(200), self.opt.record)
        return code

    def report(self, logger: Any, wall_s: float) -> int:
        """Print the metrics of the logged rows; write the CSV and JSON summary."""
        cols = logger.columns()
        expected = n_ticks(self.cfg)
        self.console.clear()
        k = cols['t_s'].size
        cfg = self.cfg
        if self.cut_by_wall:
            self.console.event(
                f'stopped at the wall-time limit: {k} of {expected} ticks '
                f'({k * cfg.controller.period_s:g} of {cfg.scenario.duration_s:g} s simulated)'
            )
            if k == 0:
                self.console.event('no complete tick was logged: no metrics')
                return ExitCode.OK
            expected = k
        if k != expected:
            self.console.error(
                f'error: recorded {k} of {expected} ticks; tick {k} lacks '
                f'{", ".join(logger.missing())}; first ticks seen: '
                f'{logger.assembler.inputs.first_seen}'
            )
            return ExitCode.FAILED
        m = metrics_of_columns(cols, cfg.controller.mode in ESTIMATOR_MODES)
        m.update(
            {
                'controller': cfg.controller.mode,
                'plant': cfg.plant.model,
                'plant_form': cfg.plant.form,
                'period_s': cfg.controller.period_s,
                'scenario': cfg.scenario.name,
                'duration_s': expected * cfg.controller.period_s,
                'ticks': expected,
                'success': True,
                'message': 'stopped at the wall-time limit' if self.cut_by_wall else 'completed',
                'any_limit_saturated': None,
                'saturated_ticks': None,
                'wall_time_s': wall_s,
                'real_time_factor': expected * cfg.controller.period_s / wall_s,
                'processes': 'single' if self.opt.single_process else 'multi',
                'sim_mode': self.mode,
            }
        )
        self.console.event(
            format_metrics(m, f'over the ROS graph ({m["processes"]}-process, {self.mode})')
        )
        if self.opt.csv:
            write_csv(self.opt.csv, cols)
            self.console.event(f'CSV ({expected} rows): {self.opt.csv}')
        if self.opt.json:
            write_json(self.opt.json, m, cfg)
            self.console.event(f'JSON summary: {self.opt.json}')
        return ExitCode.OK


def recorder_summary(log_tail: str, bag: pathlib.Path | None) -> list[str]:
    """The recorder's closing report without its per-topic table (``bag info`` has it)."""
    lines = log_tail.splitlines()
    first = next((i for i, line in enumerate(lines) if '[recorder_node] closed' in line), None)
    if first is None:
        return [
            f'bag: {bag} (the recorder printed no closing report; its log is in the log directory)'
        ]
    head, rest = lines[first], lines[first + 1 :]
    out = [head.replace('[recorder_node] ', 'bag: ', 1)]
    out += [line for line in rest if not re.match(r'\s+\d+\s+/', line) and not line.startswith('[')]
    out.append(f'  per topic: tractor-hosm bag info {bag}')
    return out


def _foxglove_node(parameters: dict[str, Any]) -> Any:
    """foxglove_node with these options, for the launcher's own executor."""
    from rclpy.parameter import Parameter

    from ..nodes.foxglove_node import FoxgloveNode

    node = FoxgloveNode(parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
    node.report_on_close = False  # one line in the launcher's summary instead
    return node


class _Observers:
    """The launcher's own nodes, spun in a thread of the launcher process: the per-tick row
    logger, the recorder monitor, by wire the gate and truth monitors, and the Foxglove
    bridge."""

    def __init__(self, launch: Launch) -> None:
        import rclpy

        from ..core.safety import required_channels
        from ..ros.main import make_executor
        from .by_wire_monitor import GateMonitor, TruthMonitor
        from .gate_report import GateReport, TrackingReport
        from .run_logger import RecorderMonitor, RunLogger

        self.launch = launch
        nodes = launch.nodes
        self.logger = (
            RunLogger(launch.cfg, 'estimator_node' in nodes) if launch.opt.record_rows else None
        )
        self.monitor = RecorderMonitor() if launch.opt.record else None
        self.all_started = False
        self.waiting_gate = False
        self.gate = self.truth = None
        if launch.by_wire and 'controller_node' in nodes:
            channels = required_channels(launch.cfg.controller.mode)
            self.gate = GateMonitor(GateReport(channels=channels), launch.remapped(COMMAND_STAMPED))
        if launch.by_wire and 'sim_node' in nodes:
            self.truth = TruthMonitor(
                TrackingReport(),
                launch.remapped(ODOM),
                launch.remapped(TRUE_REFERENCE),
                launch.remapped(TRACKING_ERROR),
            )
        # The live view runs here, not in a process of its own: its readers then share the
        # deliveries the row logger already receives (one per process and sample), so a
        # client costs the lockstep's publishers next to nothing (doc/foxglove.md).
        self.foxglove = (
            _foxglove_node(launch.foxglove_parameters()) if launch.opt.foxglove else None
        )
        self.nodes = [
            n
            for n in (self.logger, self.monitor, self.gate, self.truth, self.foxglove)
            if n is not None
        ]
        # sim_node starts last once the logger sees the others' writers (not in one process:
        # it starts with them); any start-up waits for the recorder to subscribe to them.
        separate = not launch.opt.single_process
        logger = self.logger if separate and 'sim_node' in nodes else None
        monitor = self.monitor if separate else None
        self.startup = (
            StartupWatch(
                launch.publishers(),
                launch.remapped,
                self.nodes[0],
                logger,
                monitor,
                launch.opt.record_topics,
            )
            if logger is not None or monitor is not None
            else None
        )
        self.executor = make_executor()
        for node in self.nodes:
            self.executor.add_node(node)
        self.done = threading.Event()

        def spin() -> None:
            while rclpy.ok() and not self.done.is_set() and not any(n.failure for n in self.nodes):
                self.executor.spin_once(timeout_sec=0.1)

        self.thread = threading.Thread(target=spin, daemon=True)
        self.thread.start()

    @property
    def t_first_tick(self) -> float | None:
        if self.logger is not None:
            return self.logger.t_first
        if self.truth is not None:
            return self.truth.t_first
        return None

    def observes_start(self) -> bool:
        """Whether an observer will tell when operation starts (else: when all started)."""
        return self.logger is not None or self.truth is not None or self.gate is not None

    def t_operation(self) -> float | None:
        """When operation began (monotonic): the first simulated tick if a simulator runs,
        else the controller's first status; None while starting."""
        if 'sim_node' in self.launch.nodes and (self.logger or self.truth):
            return self.t_first_tick
        if self.gate is not None:
            return self.gate.t_first
        return None

    def first_what(self) -> str:
        if 'sim_node' in self.launch.nodes and (self.logger or self.truth):
            return 'first tick'
        if self.gate is not None:
            return "controller_node's first command"
        return 'every node started'

    def waiting_for(self) -> str:
        """What the start-up still waits for: by node, topic and endpoint."""
        launch = self.launch
        if self.waiting_gate:
            return "waiting for controller_node's status to reach the launcher"
        if not self.all_started:
            return (
                self.startup.describe()
                if self.startup is not None
                else 'waiting for the nodes to appear'
            )
        if 'sim_node' in launch.nodes and (self.logger or self.truth):
            return first_tick_wait(
                self.nodes[0], launch.remapped(TRACTOR_TWIST), launch.tractor_readers()
            )
        return "waiting for controller_node's first status"

    def status_line(self, duration_s: float) -> str:
        """The 1 Hz status: simulated time and real-time factor; by wire the gate."""
        parts = []
        if self.logger is not None and self.logger.t_first:
            wall = time.monotonic() - self.logger.t_first
            rtf = self.logger.sim_time_s / wall if wall > 0 else 0.0
            parts.append(
                f'  t = {self.logger.sim_time_s:7.2f} s of {duration_s:g} s   '
                f'real-time factor {rtf:5.2f}'
            )
        if self.truth is not None:
            parts.append(f'tractor t = {self.truth.t_sim_s:6.2f} s of {duration_s:g} s')
        if self.gate is not None:
            parts.append(self.gate.status_line())
            if self.gate.no_input_yet():
                topics = ', '.join(self.launch.remapped(t) for t in by_wire_inputs(self.launch.cfg))
                parts.append(
                    f'no input received yet on {topics} (--remap maps them onto '
                    "the tractor's topics)"
                )
        return ' | '.join(parts) or f'  running ({", ".join(self.launch.nodes)})'

    def take_events(self) -> list[str]:
        return self.gate.take_events() if self.gate is not None else []

    def summaries(self) -> list[list[str]]:
        """The by-wire summaries: the gate's, the stand-in's tracking."""
        out = []
        if self.gate is not None:
            out.append(self.gate.summary())
        if self.truth is not None:
            out.append(self.truth.summary())
        if self.foxglove is not None:
            out.append(self.foxglove.report()[:1])
        return out

    def drain_logger(self, rows: int, quiet_s: float = DRAIN_QUIET_S) -> None:
        """Wait until the logger has ``rows`` rows, or made no progress for ``quiet_s``."""
        logger = self.logger
        assert logger is not None
        state = {'n': -1, 't': time.monotonic()}

        def settled() -> bool:
            n = len(logger.rows)
            if n != state['n']:
                state['n'], state['t'] = n, time.monotonic()
            return n >= rows or bool(logger.failure) or time.monotonic() - state['t'] > quiet_s

        wait_until(settled, timeout_s=3600.0)

    def failure(self) -> str | None:
        failed = next((n for n in self.nodes if n.failure is not None), None)
        if failed is None:
            return None
        return f'error: {failed.get_name()} failed: {failed.failure!r}'

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
