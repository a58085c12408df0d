"""What ``tractor-hosm launch`` and ``tractor-hosm shadow`` tell a user, run as a user runs
them (subprocesses on an isolated DDS domain, the real console output checked):

- by wire, with a (fake) tractor on the bus: every gate state change with its reason, a
  status line about once a second, a summary at the end that agrees with what the gate
  itself reported on /diagnostics;
- by wire with no tractor: the fault and its reason on the console, a hint about --remap,
  and --duration-wall honoured;
- the stand-in tractor: --duration-wall honoured (not the whole 35 s scenario), its tracking;
- a lockstep simulation cut by --duration-wall: the ticks it made, reported and written;
- the start-up shown as a phase of the progress line; the recorder's report after the run's
  metrics, without its per-topic table;
- shadow mode in one command: recomputed commands equal the recorded ones bit for bit, a
  changed gain shows its difference, nothing is left running, bags it cannot replay refused.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
from by_wire_tools import FakeTractor
from graph_tools import assert_no_orphans, graph_env

from tractor_hosm_ros.bag import io as bag_io

BIN = pathlib.Path(sys.executable).parent
TRACTOR_HOSM = str(BIN / 'tractor-hosm')
STATUS = re.compile(
    r'^(?:tractor t = .* \| )?gate (FAULT|DISENGAGED|ARMING|ENGAGED) '
    r'\+(\d+\.\d+) s \| input ages ms: '
)


# Input timeouts that ride out the scheduling stalls of a shared 2-core machine (the gate's
# reactions are under test in test_by_wire.py; here, what the console says about them).
SLACK = [
    x
    for ch in ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle', 'reference')
    for x in ('--set', f'safety.{ch}_timeout_s=0.5')
]


def run(
    *args: str, env: dict[str, str], cwd: pathlib.Path | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [TRACTOR_HOSM, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout
    )


class Live:
    """A command whose merged output is read line by line as it comes, with arrival times."""

    def __init__(self, *args: str, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [TRACTOR_HOSM, *args],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.lines: list[tuple[float, str]] = []
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.lock:
                self.lines.append((time.monotonic(), line.rstrip('\n')))

    def wait_for(self, pattern: str, timeout_s: float, after: int = 0) -> int:
        """Index of the first line at or after ``after`` matching ``pattern``."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                for i in range(after, len(self.lines)):
                    if re.search(pattern, self.lines[i][1]):
                        return i
            if time.monotonic() >= deadline or (
                self.proc.poll() is not None and not self.thread.is_alive()
            ):
                break
            time.sleep(0.05)
        raise AssertionError(
            f'no line matching {pattern!r} within {timeout_s:g} s:\n' + self.text[-4000:]
        )

    @property
    def text(self) -> str:
        with self.lock:
            return '\n'.join(line for _, line in self.lines)

    def interrupt(self, timeout_s: float = 90.0) -> int:
        """Ctrl-C: SIGINT to the launcher, as a terminal sends it."""
        os.kill(self.proc.pid, signal.SIGINT)
        return self.finish(timeout_s)

    def finish(self, timeout_s: float) -> int:
        code = self.proc.wait(timeout=timeout_s)
        self.thread.join(timeout=10.0)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def summary_inputs(text: str) -> dict[str, tuple[int, int]]:
    """``{channel: (accepted, rejected)}`` of the summary's input table."""
    return {
        m.group(1): (int(m.group(2)), int(m.group(3)))
        for m in re.finditer(r'^    (\w+)\s+(\d+) / (\d+)', text, re.M)
    }


def summary_span_and_engaged(text: str) -> tuple[float, float]:
    m = re.search(
        r'safety gate over ([\d.]+) s of operation \(from the first command\): '
        r'engaged ([\d.]+) s',
        text,
    )
    assert m, text[-3000:]
    return float(m.group(1)), float(m.group(2))


# --- by wire, a tractor on the bus ----------------------------------------------------------


def test_by_wire_console_reports_every_gate_change_a_status_line_and_a_summary(tmp_path):
    """A fake tractor at 100 Hz. One NaN hitch angle (rejected), the road-wheel angle silent
    for a while (FAULT naming it), then good again (ENGAGED again); Ctrl-C. The tractor
    starts talking once the launcher hears the gate ("running:"): the controller's status is
    not latched, so what it published before the launcher's subscription matched is not seen.

    The console shows each change with its reason, status lines with the state, every
    input's age and the commands, and a summary whose counts equal the gate's own last
    status on /diagnostics (as the fake tractor received it). Status lines come about once a
    second: at least one per 2 s of operation on average, never two within 0.5 s of the
    gate's clock (the launcher prints when a second of its own clock has passed; a stall of
    the machine delays a line, it does not add one).
    """
    env = graph_env()
    bus = FakeTractor(int(env['ROS_DOMAIN_ID']))
    for ch in bus.mode:  # the tractor starts talking once the launcher hears the gate
        bus.mode[ch] = 'silent'
    live = Live(
        'launch',
        '--by-wire',
        '--controller',
        'sampled',
        '--log-dir',
        str(tmp_path / 'logs'),
        *SLACK,
        env=env,
    )  # the fake tractor stands still
    try:
        live.wait_for(r"^running: controller_node's first command", 90.0)
        for ch in bus.mode:
            bus.mode[ch] = 'good'
        i = live.wait_for(r'^gate ENGAGED at \+', 30.0)
        bus.wait_for(lambda: bus.state() == 'ENGAGED', 10.0, 'ENGAGED on the bus')
        bus.inject_once('hitch_angle', (math.nan,))
        bus.wait_for(
            lambda: (
                (bus.last_status() or (0, 0, '', {}))[3].get('hitch_angle.rejected.non_finite')
                == '1'
            ),
            10.0,
            'the NaN rejected',
        )
        bus.mode['road_wheel_angle'] = 'silent'
        j = live.wait_for(
            r'^gate FAULT at \+[\d.]+ s: .*stale input: road_wheel_angle', 10.0, after=i
        )
        bus.mode['road_wheel_angle'] = 'good'
        k = live.wait_for(r'^gate ENGAGED at \+', 20.0, after=j)
        live.wait_for(r'^gate ENGAGED \+[\d.]+ s \| input ages ms: ', 10.0, after=k)
        code = live.interrupt()
    finally:
        live.kill()
        bus.close()
    text = live.text
    assert code == 1 and 'stopping on signal 2' in text  # Ctrl-C: "interrupted" (doc/cli.md)
    assert 'Traceback' not in text
    events = [line for _, line in live.lines if re.match(r'gate \w+ at \+', line)]
    states = [line.split()[1] for line in events]
    entered = [s for n, s in enumerate(states) if n == 0 or s != states[n - 1]]
    assert entered[:3] == ['FAULT', 'ARMING', 'ENGAGED'], events  # a change of the stale
    assert 'no valid sample yet' in events[0]  # inputs is printed too
    assert any(
        'stale input: road_wheel_angle' in line for line in events if line.startswith('gate FAULT')
    ), events
    status = [
        (float(STATUS.match(line).group(2)), line) for _, line in live.lines if STATUS.match(line)
    ]
    assert len(status) >= 3, text
    for _, line in status:
        for short in ('twist ', 'impl ', 'hitch ', 'wheel ', 'ref '):
            assert short in line, line
        assert re.search(r'AFS [+-]\d+\.\d+ deg, RTV [+-]\d+ N m', line), line
    clocks = [c for c, _ in status]
    assert min(b - a for a, b in zip(clocks, clocks[1:])) >= 0.5, clocks
    span, engaged = summary_span_and_engaged(text)
    assert len(status) >= span / 2.0 - 1, (len(status), span)
    assert 0.0 < engaged < span
    # every entry into FAULT on the console is a fault of the summary, the first at start-up
    # (a stall of the shared machine longer than the timeouts would add one: both counts)
    m = re.search(r'^  faults: (\d+) \(1 at start-up, before every input had arrived\)', text, re.M)
    assert m, text[-3000:]
    assert int(m.group(1)) == entered.count('FAULT') >= 2, (m.group(0), entered)
    inputs = summary_inputs(text)
    last = bus.last_status()[3]
    for ch in ('tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle', 'reference'):
        rejected = sum(int(v) for key, v in last.items() if key.startswith(f'{ch}.rejected.'))
        assert inputs[ch] == (int(last[f'{ch}.accepted']), rejected), (ch, inputs, last)
    assert inputs['hitch_angle'][1] == 1
    assert re.search(r'^    hitch_angle\s+\d+ / 1\s+\(non_finite 1\)$', text, re.M)
    assert re.search(r'^  commands: \d+ received, peak \|AFS\| [\d.]+ deg', text, re.M)
    assert_no_orphans(env)


# --- by wire, nobody on the bus ---------------------------------------------------------------


def test_by_wire_without_a_tractor_says_why_and_stops_at_the_wall_limit(tmp_path):
    """No tractor: the FAULT and its reason, the --remap hint, then it stops by itself."""
    env = graph_env()
    t0 = time.monotonic()
    out = run(
        'launch',
        '--by-wire',
        '--duration-wall',
        '3',
        '--log-dir',
        str(tmp_path / 'logs'),
        env=env,
        timeout=120,
    )
    took = time.monotonic() - t0
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert re.search(
        r'^gate FAULT at \+0\.00 s: .*stale input: tractor_twist \(no valid '
        r'sample yet\)',
        out.stdout,
        re.M,
    ), text
    assert (
        'no input received yet on /tractor/twist, /implement/twist, /hitch_angle, '
        '/driver/road_wheel_angle, /tractor/accel (--remap' in out.stderr
    )  # predictive
    assert 'stopping: --duration-wall 3 s of operation reached' in out.stdout
    span, engaged = summary_span_and_engaged(out.stdout)
    assert span >= 3.0 and engaged == 0.0  # the wall time counted from the first command
    assert took > span
    assert summary_inputs(out.stdout)['tractor_twist'] == (0, 0)
    assert_no_orphans(env)


# --- the stand-in tractor ----------------------------------------------------------------


def test_stand_in_honours_the_wall_limit_and_reports_its_tracking(tmp_path):
    """--stand-in --duration-wall 5 stops after about 5 s of the 35 s scenario and prints the
    gate's summary and the tracking of the simulated tractor (true motion against the ideal
    tractor of the true inputs, and the error the controller measured)."""
    env = graph_env()
    out = run(
        'launch',
        '--stand-in',
        '--duration-wall',
        '5',
        '--log-dir',
        str(tmp_path / 'logs'),
        env=env,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'stopping: --duration-wall 5 s of operation reached' in out.stdout
    m = re.search(r'^stand-in tracking over ([\d.]+) s simulated \((\d+) ticks', out.stdout, re.M)
    assert m, out.stdout
    simulated = float(m.group(1))
    assert 1.0 <= simulated < 35.0 - 5.0, simulated  # stopped, long before the scenario ends
    for what in (
        'lateral velocity error  RMS',
        'yaw rate error          RMS',
        'error the controller measured',
    ):
        assert what in out.stdout
    rms = [float(v) for v in re.findall(r'RMS ([\d.e+-]+) (?:m/s|rad/s)', out.stdout)]
    assert rms and all(math.isfinite(v) for v in rms)
    assert re.search(r'^gate ENGAGED at \+', out.stdout, re.M)
    assert re.search(r'^tractor t = +[\d.]+ s of 35 s \| gate ', out.stderr, re.M)
    span, engaged = summary_span_and_engaged(out.stdout)
    assert 0.0 < engaged <= span
    assert_no_orphans(env)


# --- a lockstep simulation cut short ----------------------------------------------------------


def test_a_lockstep_run_stops_at_the_wall_limit_and_reports_the_ticks_it_made(tmp_path):
    """The paper's 35 s scenario with --duration-wall 4: the start-up is shown as a phase
    (what it waits for), then it stops 4 s of wall time after the first tick, prints the
    metrics of the ticks it made and writes exactly those to the CSV."""
    env = graph_env()
    live = Live(
        'launch',
        '--duration-wall',
        '4',
        '--csv',
        str(tmp_path / 'run.csv'),
        '--log-dir',
        str(tmp_path / 'logs'),
        env=env,
    )
    try:
        code = live.finish(300)
    finally:
        live.kill()
    text = live.text
    assert code == 0, text[-3000:]
    assert re.search(r'^  starting: +[\d.]+ s, waiting for .*controller_node', text, re.M)
    assert re.search(r"^  starting: +[\d.]+ s, waiting for sim_node's first tick", text, re.M)
    i = live.wait_for(r'^running: first tick [\d.]+ s after the launch', 0.0)
    j = live.wait_for(r'^stopping: --duration-wall 4 s of operation reached', 0.0, after=i)
    assert live.lines[j][0] - live.lines[i][0] >= 4.0 - 0.1  # the line lags the tick
    m = re.search(r'^stopped at the wall-time limit: (\d+) of 35000 ticks', text, re.M)
    assert m, text[-3000:]
    ticks = int(m.group(1))
    assert 0 < ticks < 35000
    assert f'({ticks * 1e-3:g} of 35 s simulated)' in text
    assert 'stopped at the wall-time limit' in text and 'lateral velocity error' in text
    with (tmp_path / 'run.csv').open() as fh:
        assert sum(1 for _ in csv.reader(fh)) == 1 + ticks
    assert f'CSV ({ticks} rows)' in text
    assert_no_orphans(env)


# --- a recorded run and shadow mode -------------------------------------------------------------


@pytest.fixture(scope='module')
def recorded(paper_run):
    """A 2 s lockstep run of the paper graph, recorded (as the quick start does); the
    driver's double step starts at 1 s (the session's shared run, test/conftest.py)."""
    assert paper_run.ticks == 2000
    return paper_run.root, paper_run.out


def test_the_recorder_reports_after_the_metrics_without_its_table(recorded):
    root, out = recorded
    text = out.stdout
    metrics = text.index('over the ROS graph')
    closed = text.index(f'bag: closed {root / "bag"}: ')
    assert closed > metrics
    assert f'per topic: tractor-hosm bag info {root / "bag"}' in text
    assert not re.search(r'^\s+\d+\s+/tractor/twist$', text, re.M)  # the table is bag info's


def test_shadow_recomputes_the_recorded_commands_and_leaves_nothing_running(recorded, tmp_path):
    root, _ = recorded
    env = graph_env()
    out = run('shadow', str(root / 'bag'), '--out', str(tmp_path / 'shadow'), env=env)
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)  # every node it started has exited
    for topic in ('/afs/steer_angle_cmd', '/rtv/yaw_moment_cmd'):
        assert f'{topic}: 2000 recomputed, 2000 recorded: identical, bit for bit' in out.stdout
    comparison = tmp_path / 'shadow' / 'comparison.csv'
    assert f'comparison: {comparison} (per tick)' in out.stdout
    with comparison.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2000
    assert all(float(r['afs_difference_rad']) == 0.0 for r in rows)
    assert max(abs(float(r['yaw_moment_recorded_nm'])) for r in rows) > 100.0  # it acted
    doc = json.loads((tmp_path / 'shadow' / 'comparison.json').read_text())
    assert all(c['identical'] for c in doc['commands'].values())
    meta = bag_io.info(tmp_path / 'shadow' / 'bag')
    assert meta['topics']['/rtv/yaw_moment_cmd']['count'] == 2000


def test_shadow_with_a_changed_gain_shows_the_difference(recorded, tmp_path):
    """The same drive with twice the yaw-rate gain: the comparison must see the change."""
    root, _ = recorded
    env = graph_env()
    out = run(
        'shadow',
        str(root / 'bag'),
        '--out',
        str(tmp_path / 'shadow'),
        '--set',
        'controller.k_p_z=20',
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    line = next(line for line in out.stdout.splitlines() if '/rtv/yaw_moment_cmd:' in line)
    assert 'identical' not in line
    m = re.search(r'max \|difference\| ([\d.e+-]+) N m at t = ([\d.]+) s', line)
    assert m and float(m.group(1)) > 1.0, line
    doc = json.loads((tmp_path / 'shadow' / 'comparison.json').read_text())
    assert doc['overrides'] == {'controller.k_p_z': 20}
    assert not doc['commands']['/rtv/yaw_moment_cmd']['identical']


def _fake_bag(path: pathlib.Path, stamp_s: float, by_wire: bool) -> pathlib.Path:
    """A bag with the topics shadow mode needs: 10 ticks stamped from ``stamp_s``."""
    import yaml

    from tractor_hosm_ros.bag.msgdefs import message_definition, type_hash
    from tractor_hosm_ros.bag.writer import BagWriter, qos_dict
    from tractor_hosm_ros.core.params import Config, to_mapping

    store = bag_io.typestore()
    T = store.types
    qos = [qos_dict('keep_last', 10, 'reliable', 'volatile', 0, 0, 'automatic', 0, False)]
    kinds = {
        '/tractor/twist': 'geometry_msgs/msg/TwistStamped',
        '/implement/twist': 'geometry_msgs/msg/TwistStamped',
        '/hitch_angle': 'std_msgs/msg/Float64',
        '/driver/road_wheel_angle': 'std_msgs/msg/Float64',
        '/afs/steer_angle_cmd': 'std_msgs/msg/Float64',
        '/rtv/yaw_moment_cmd': 'std_msgs/msg/Float64',
        '/controller/config': 'std_msgs/msg/String',
        '/clock': 'rosgraph_msgs/msg/Clock',
    }
    if by_wire:
        kinds['/controller/command_stamped'] = 'geometry_msgs/msg/Vector3Stamped'
    with BagWriter(path) as w:
        topics = {}
        for name, kind in kinds.items():
            text, _ = message_definition(kind, store)
            topics[name] = w.add_topic(name, kind, text, type_hash(kind, store), qos)

        def put(name: str, msg: object, t_ns: int) -> None:
            w.write(topics[name], t_ns, bytes(store.serialize_cdr(msg, kinds[name])))

        put(
            '/controller/config',
            T['std_msgs/msg/String'](data=yaml.safe_dump(to_mapping(Config()))),
            0,
        )
        for k in range(10):
            t = stamp_s + k * 0.001
            t_ns = int(round(t * 1e9))
            time_msg = T['builtin_interfaces/msg/Time'](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
            header = T['std_msgs/msg/Header'](stamp=time_msg, frame_id='base_link')
            v3 = T['geometry_msgs/msg/Vector3']
            twist = T['geometry_msgs/msg/TwistStamped'](
                header=header,
                twist=T['geometry_msgs/msg/Twist'](
                    linear=v3(x=1.9, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)
                ),
            )
            put('/clock', T['rosgraph_msgs/msg/Clock'](clock=time_msg), t_ns)
            for name in ('/tractor/twist', '/implement/twist'):
                put(name, twist, t_ns)
            for name in (
                '/hitch_angle',
                '/driver/road_wheel_angle',
                '/afs/steer_angle_cmd',
                '/rtv/yaw_moment_cmd',
            ):
                put(name, T['std_msgs/msg/Float64'](data=0.0), t_ns)
            if by_wire:
                put(
                    '/controller/command_stamped',
                    T['geometry_msgs/msg/Vector3Stamped'](
                        header=header, vector=v3(x=0.0, y=0.0, z=0.0)
                    ),
                    t_ns,
                )
    return path


@pytest.mark.parametrize(
    'case, needle',
    [
        ('missing', 'no such bag'),
        ('wall_clock', 'not a lockstep run: message 0 of /tractor/twist is stamped 1700000000'),
        ('by_wire', 'a by-wire run (it has /controller/command_stamped)'),
        (
            'set_typo',
            'command line (--set): unknown parameter estimator.lamda2_z; did you mean '
            'estimator.lambda2_z?',
        ),
    ],
)
def test_shadow_refuses_what_it_cannot_replay_before_starting_anything(
    case, needle, tmp_path, recorded
):
    env = graph_env()
    extra: list[str] = []
    if case == 'missing':
        bag = tmp_path / 'nothing_here'
    elif case == 'set_typo':
        bag = recorded[0] / 'bag'
        extra = ['--set', 'estimator.lamda2_z=5']
    else:
        bag = _fake_bag(
            tmp_path / case, 1.7e9 if case == 'wall_clock' else 0.0, by_wire=case == 'by_wire'
        )
    out = run('shadow', str(bag), '--out', str(tmp_path / 'out'), *extra, env=env, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.startswith('error: ') and needle in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and 'Traceback' not in out.stderr
    assert not (tmp_path / 'out').exists()  # nothing started, nothing written
    assert_no_orphans(env)


def test_a_lockstep_fake_bag_passes_the_check(tmp_path):
    """The check refuses for the reasons above only: a bag stamped one tick per period from
    0 with every topic is accepted (the refusal tests are not refusing everything)."""
    from tractor_hosm_ros.launcher.shadow import read_lockstep_bag

    run_ = read_lockstep_bag(_fake_bag(tmp_path / 'ok', 0.0, by_wire=False))
    assert run_.ticks == 10 and run_.period_s == 0.001
    assert run_.commands['/afs/steer_angle_cmd'] == [0.0] * 10


def test_by_wire_the_recorder_is_stopped_once_the_nodes_outputs_are_recorded():
    """The launcher stops the recorder once the counts it watches stop changing. By wire
    those are the counts of what its own nodes publish: the tractor's bus goes on after they
    stopped, and watching it too kept every recorded run waiting out the 30 s timeout."""
    from types import SimpleNamespace

    from tractor_hosm_ros.launcher.run_logger import RecorderMonitor

    def status(commands: int, twists: int) -> SimpleNamespace:
        values = [
            SimpleNamespace(key='count /afs/steer_angle_cmd', value=str(commands)),
            SimpleNamespace(key='count /tractor/twist', value=str(twists)),
            SimpleNamespace(key='count /diagnostics', value='7'),
        ]
        return SimpleNamespace(status=[SimpleNamespace(name='recorder_node: bag', values=values)])

    for watched, changes in ((None, True), ({'/afs/steer_angle_cmd'}, False)):
        monitor = SimpleNamespace(
            topics=set(), counts={}, messages=-1, t_change=0.0, watched=watched
        )
        RecorderMonitor._on_status(monitor, status(100, 500))  # type: ignore[arg-type]
        assert monitor.t_change > 0.0  # the first count seen is a change
        monitor.t_change = 0.0
        RecorderMonitor._on_status(monitor, status(100, 600))  # only the bus moved on
        assert (monitor.t_change != 0.0) is changes, watched
        assert monitor.counts == {
            '/afs/steer_angle_cmd': 100,
            '/tractor/twist': 600,
            '/diagnostics': 7,
        }
