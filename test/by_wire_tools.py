"""A fake tractor bus for the by-wire tests: publishes the by-wire inputs, records commands.

It lives in the test process, in its own rclpy context on the test's DDS domain, and spins
in a background thread. Each input channel can be switched between good values, silence,
and bad values (NaN, inf, absurd), a single frame can be replaced by a corrupted one, and the
publishing rate can be changed, while the controller under test runs in its own processes.

It records the two commands, their stamped mirror ``controller/command_stamped`` (the gate's
time of each command on the controller's steady clock, which is this process's
``time.monotonic()`` clock too: both are CLOCK_MONOTONIC), /diagnostics and estimator/chi1.
"""

from __future__ import annotations

import math
import os
import pathlib
import random
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

from tractor_hosm_ros.ros.qos import COMMAND_QOS, LIVE_QOS

# The fake tractor's bus writers: reliable, volatile, the last 10 kept (the controller's
# command writers' profile). Observers keep every command: a rate check needs each pair.
BUS_QOS = COMMAND_QOS
RECORD_QOS = LIVE_QOS
# Inputs with the tractor at rest relative to a steady left turn of the driver: the law has
# an error to correct, so the commands sit away from zero (at the limits) while engaged.
GOOD = {
    'tractor_twist': (1.944, 0.0, 0.0),
    'implement_twist': (1.944, 0.0, 0.0),
    'hitch_angle': (0.0,),
    'road_wheel_angle': (0.05,),
}
BAD = {'nan': math.nan, 'inf': math.inf, 'absurd': 1e9}
HERE = pathlib.Path(__file__).resolve().parent


@dataclass
class Sample:
    t_s: float
    value: float


@dataclass
class Stamped:
    """One command as issued (the mirror): receive time, the gate's time, both values."""

    t_recv_s: float
    t_cmd_s: float
    afs_angle_rad: float
    yaw_moment_nm: float


@dataclass
class Bus:
    """What the fake tractor received."""

    afs: list[Sample] = field(default_factory=list)
    rtv: list[Sample] = field(default_factory=list)
    stamped: list[Stamped] = field(default_factory=list)
    chi1: list[tuple[float, float, float]] = field(default_factory=list)
    diagnostics: list[tuple[float, int, str, dict[str, str]]] = field(default_factory=list)


class FakeTractor:
    """The tractor's side of the by-wire contract, on DDS domain ``domain``.

    ``road_wheel_rad`` is the driver's angle: 0.05 rad makes the law correct (the fake tractor
    does not move), 0.0 leaves it nothing to do (every command and estimate stays zero).
    """

    def __init__(
        self,
        domain: int,
        rate_hz: float = 100.0,
        road_wheel_rad: float = 0.05,
        corrupt_estimates: bool = False,
        accel: bool = False,
    ) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('fake_tractor', context=self.ctx)
        n = self.node
        self.mode = {ch: 'good' for ch in GOOD}
        self.yaw_rate_noise_rps = 0.0
        """Standard deviation of white noise on the tractor's yaw rate (rad/s): a gyro noisier
        than the observer's model says."""
        self._rng = random.Random(0)
        self.frames: list[tuple[float, float, float]] = []
        """``(time.monotonic(), v_x, driver's angle)`` of every frame as it was published."""
        self.v_x_mps: float | None = None
        """Forward speed of both twists when set (a stop: below the gate's speed range);
        None: ``GOOD``'s."""
        self.alternate = False
        self.once: dict[str, tuple[float, ...]] = {}
        self.lock = threading.Lock()
        self.bus = Bus()
        self.pubs = {
            'tractor_twist': n.create_publisher(TwistStamped, 'tractor/twist', BUS_QOS),
            'implement_twist': n.create_publisher(TwistStamped, 'implement/twist', BUS_QOS),
            'hitch_angle': n.create_publisher(Float64, 'hitch_angle', BUS_QOS),
            'road_wheel_angle': n.create_publisher(Float64, 'driver/road_wheel_angle', BUS_QOS),
        }
        # The lateral specific force of a tractor going straight (the predictive law's input).
        self.pub_accel = (
            n.create_publisher(AccelStamped, 'tractor/accel', BUS_QOS) if accel else None
        )
        self.accel_on = accel
        # A second, faulty source of estimates (every one of them implausible).
        self.pub_estimate = (
            n.create_publisher(AccelStamped, 'estimator/chi2', BUS_QOS)
            if corrupt_estimates
            else None
        )
        self.corrupt_estimates = False
        n.create_subscription(Float64, 'afs/steer_angle_cmd', self._on(self.bus.afs), RECORD_QOS)
        n.create_subscription(Float64, 'rtv/yaw_moment_cmd', self._on(self.bus.rtv), RECORD_QOS)
        n.create_subscription(
            Vector3Stamped, 'controller/command_stamped', self._on_stamped, RECORD_QOS
        )
        n.create_subscription(TwistStamped, 'estimator/chi1', self._on_chi1, 50)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.engage = n.create_client(SetBool, 'controller_node/engage')
        self.count = 0
        self.road_wheel_rad = road_wheel_rad
        self.timer = n.create_timer(1.0 / rate_hz, self._publish)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    # --- bus -------------------------------------------------------------------------------

    def set_rate(self, rate_hz: float) -> None:
        self.timer.timer_period_ns = int(1e9 / rate_hz)
        self.timer.reset()

    def inject_once(self, channel: str, values: tuple[float, ...]) -> None:
        """Replace the next frame of ``channel`` by ``values`` (a single corrupted frame)."""
        with self.lock:
            self.once[channel] = values

    def _value(self, ch: str) -> tuple[float, ...]:
        mode = self.mode[ch]
        if mode == 'good' or (self.alternate and self.count % 2 == 0):
            if ch == 'road_wheel_angle':
                return (self.road_wheel_rad,)
            return GOOD[ch]
        bad = BAD[mode]
        return (bad,) + GOOD[ch][1:] if ch != 'tractor_twist' else (GOOD[ch][0], bad, 0.0)

    def _publish(self) -> None:
        self.count += 1
        now = self.node.get_clock().now()
        with self.lock:
            self.frames.append((time.monotonic(), self.v_x_mps, self.road_wheel_rad))
        for ch, pub in self.pubs.items():
            if self.mode[ch] == 'silent':
                continue
            with self.lock:
                v = self.once.pop(ch, None)
            if v is None:
                v = self._value(ch)
                if ch.endswith('twist') and self.v_x_mps is not None:
                    v = (self.v_x_mps,) + tuple(v[1:])
            if ch.endswith('twist'):
                msg = TwistStamped()
                msg.header.stamp = now.to_msg()
                if ch == 'tractor_twist' and self.yaw_rate_noise_rps > 0.0:
                    v = v[:2] + (v[2] + self._rng.gauss(0.0, self.yaw_rate_noise_rps),)
                msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = v
            else:
                msg = Float64(data=v[0])
            pub.publish(msg)
        if self.pub_accel is not None and self.accel_on:
            msg = AccelStamped()
            msg.header.stamp = now.to_msg()
            self.pub_accel.publish(msg)
        if self.pub_estimate is not None and self.corrupt_estimates:
            msg = AccelStamped()
            msg.accel.linear.y, msg.accel.angular.z = 1e9, 0.0
            self.pub_estimate.publish(msg)

    def _on(self, store: list[Sample]):
        def callback(msg: Float64) -> None:
            with self.lock:
                store.append(Sample(time.monotonic(), msg.data))

        return callback

    def _on_stamped(self, msg: Vector3Stamped) -> None:
        t = time.monotonic()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            self.bus.stamped.append(Stamped(t, stamp, msg.vector.x, msg.vector.z))

    def _on_chi1(self, msg: TwistStamped) -> None:
        with self.lock:
            self.bus.chi1.append((time.monotonic(), msg.twist.linear.y, msg.twist.angular.z))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.startswith('controller_node'):
                with self.lock:
                    self.bus.diagnostics.append(
                        (
                            time.monotonic(),
                            st.level[0] if isinstance(st.level, bytes) else int(st.level),
                            st.message,
                            {kv.key: kv.value for kv in st.values},
                        )
                    )

    # --- queries --------------------------------------------------------------------------

    def commands_since(self, t_s: float) -> list[tuple[float, float, float]]:
        """``(t, afs, rtv)`` of commands received after ``t_s`` (pairs matched in order)."""
        with self.lock:
            afs = [s for s in self.bus.afs if s.t_s >= t_s]
            rtv = [s for s in self.bus.rtv if s.t_s >= t_s]
        return [(a.t_s, a.value, r.value) for a, r in zip(afs, rtv)]

    def stamped_since(self, t_s: float) -> list[Stamped]:
        """Commands as issued by the controller's gate at or after ``t_s`` (its clock)."""
        with self.lock:
            return [s for s in self.bus.stamped if s.t_cmd_s >= t_s]

    def diagnostics_since(self, t_s: float) -> list[tuple[float, int, str, dict[str, str]]]:
        with self.lock:
            return [d for d in self.bus.diagnostics if d[0] >= t_s]

    def first_frame_since(
        self, t_s: float, v_x_mps: float | None = None, road_wheel_rad: float | None = None
    ) -> float:
        """When the first frame after ``t_s`` with these values was published (waits)."""

        def found() -> float | None:
            with self.lock:
                return next(
                    (
                        t
                        for t, v, d in self.frames
                        if t >= t_s and v_x_mps in (None, v) and road_wheel_rad in (None, d)
                    ),
                    None,
                )

        self.wait_for(lambda: found() is not None, 10.0, 'the next frame')
        t = found()
        assert t is not None
        return t

    def last_status(self) -> tuple[float, int, str, dict[str, str]] | None:
        with self.lock:
            return self.bus.diagnostics[-1] if self.bus.diagnostics else None

    def wait_for(self, predicate: Any, timeout_s: float, what: str) -> float:
        """Poll ``predicate()`` until true; returns the time it became true."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return time.monotonic()
            time.sleep(0.005)
        raise AssertionError(
            f'timed out after {timeout_s:g} s waiting for {what}; last status {self.last_status()}'
        )

    def state(self) -> str:
        st = self.last_status()
        return st[3].get('state', '') if st else ''

    def request_engaged(self, engaged: bool, timeout_s: float = 10.0) -> str:
        assert self.engage.wait_for_service(timeout_sec=timeout_s), 'no ~/engage service'
        future = self.engage.call_async(SetBool.Request(data=engaged))
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), 'engage service did not answer'
        return future.result().message

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(timeout=5.0)


# --- what the bus saw -------------------------------------------------------------------------


@dataclass(frozen=True)
class Jitter:
    """Delivery and scheduling jitter measured on the commands of one run (s).

    ``latency_max_s``: the largest time from a command's issue (its stamp) to its arrival at
    the fake tractor; the same DDS path on the same machine bounds how late an input reaches
    the controller. ``lateness_max_s``: the largest amount by which the controller's time
    between two consecutive commands exceeded one period. Deadline tests add both to the
    gate's exact bound (``slack_s``): the gate's bound holds on the controller's clock, and
    these are what the machine adds to it, measured in the same run.
    """

    latency_max_s: float
    latency_p50_s: float
    lateness_max_s: float
    n: int

    @property
    def slack_s(self) -> float:
        return self.latency_max_s + self.lateness_max_s


def jitter_of(records: list[Stamped], period_s: float) -> Jitter:
    assert len(records) >= 2, 'too few commands to measure jitter'
    lat = [r.t_recv_s - r.t_cmd_s for r in records]
    late = [max(0.0, b.t_cmd_s - a.t_cmd_s - period_s) for a, b in zip(records, records[1:])]
    return Jitter(max(lat), statistics.median(lat), max(late), len(records))


class StallMeter:
    """How late this machine runs a 1 ms sleep loop in a thread of the test process (s).

    A measure of scheduling stalls independent of the nodes under test: while it runs,
    ``max_late_s`` is the longest a thread here was kept from running beyond its 1 ms sleep.
    """

    def __init__(self) -> None:
        self.max_late_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            t = time.monotonic()
            time.sleep(0.001)
            self.max_late_s = max(self.max_late_s, time.monotonic() - t - 0.001)

    def __enter__(self) -> 'StallMeter':
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


RATE_TOLERANCE_S = 3e-9
"""Floating-point tolerance of the on-bus rate check, in seconds of rate: the stamps' 1 ns
rounding at each end and the gate's documented 1 ns zero snap (core/safety.py)."""


def assert_rate_limited(
    records: list[Stamped], afs_rate: float, mz_rate: float, afs_max: float, mz_max: float
) -> None:
    """Consecutive issued commands differ by at most rate x (time between them) + tolerance.

    The times are the commands' own stamps: the gate's time, read after the law's
    computation, immediately before publishing. No slack for scheduling is needed or given.
    """
    assert len(records) >= 2
    for a, b in zip(records, records[1:]):
        dt = b.t_cmd_s - a.t_cmd_s
        assert dt >= 0.0, (a, b)
        for name, va, vb, rate, max_abs in (
            ('AFS angle', a.afs_angle_rad, b.afs_angle_rad, afs_rate, afs_max),
            ('yaw moment', a.yaw_moment_nm, b.yaw_moment_nm, mz_rate, mz_max),
        ):
            assert math.isfinite(vb) and abs(vb) <= max_abs, (name, b)
            bound = rate * (dt + RATE_TOLERANCE_S) * (1 + 1e-12)
            assert abs(vb - va) <= bound, (
                f'{name} changed by {abs(vb - va):.6g} in {dt * 1e3:.3f} ms: more than '
                f'{bound:.6g} (rate {rate:g}/s); commands {a} -> {b}'
            )


def assert_mirror_matches_bus(
    bus: FakeTractor, records: list[Stamped], timeout_s: float = 10.0
) -> None:
    """The stamped mirror carries exactly the values published on the two command topics.

    The three topics are delivered independently: the mirror of the last period can arrive
    before that period's commands do, so the check waits (up to ``timeout_s``) for the
    commands to catch up; and each topic's reader matched its writer at its own moment, so
    one topic may hold a command of the first periods the other missed. Each command topic
    must therefore hold the mirror's values for it as one contiguous run; a mirror that
    differs never matches and fails."""
    afs = [r.afs_angle_rad for r in records]
    rtv = [r.yaw_moment_nm for r in records]
    n = len(afs)
    assert n, 'no stamped commands'

    def run_of(values: list[float], received: list[float]) -> bool:
        return any(received[i : i + n] == values for i in range(len(received) - n + 1))

    def matched() -> bool:
        with bus.lock:
            got_afs = [s.value for s in bus.bus.afs]
            got_rtv = [s.value for s in bus.bus.rtv]
        return run_of(afs, got_afs) and run_of(rtv, got_rtv)

    try:
        bus.wait_for(
            matched,
            timeout_s,
            'the stamped mirror to equal the commands on afs/steer_angle_cmd, rtv/yaw_moment_cmd',
        )
    except AssertionError as err:
        with bus.lock:
            got_afs = [s.value for s in bus.bus.afs]
            got_rtv = [s.value for s in bus.bus.rtv]
        raise AssertionError(
            f'{err}: {n} mirrored, {len(got_afs)} on afs (a run: {run_of(afs, got_afs)}), '
            f'{len(got_rtv)} on rtv (a run: {run_of(rtv, got_rtv)})'
        ) from None


def start_patched_node(
    patch: str, name: str, *ros_args: str, env: dict[str, str], log: pathlib.Path
) -> subprocess.Popen:
    """Start node ``name`` with a deliberate defect ``patch`` (test/patched_node.py)."""
    fh = log.open('w', encoding='utf-8')
    return subprocess.Popen(
        [
            sys.executable,
            str(HERE / 'patched_node.py'),
            patch,
            f'tractor_hosm_ros.nodes.{name}',
            '--ros-args',
            *ros_args,
        ],
        env=env,
        stdout=fh,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
