"""A fake tractor bus for the by-wire tests: publishes the by-wire inputs, records commands.

It lives in the test process, in its own rclpy context on the test's DDS domain, and spins
in a background thread. Each input channel can be switched between good values, silence,
and bad values (NaN, inf, absurd), and the publishing rate can be changed, while the
controller under test runs in its own processes.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

BUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
# Inputs with the tractor at rest relative to a steady left turn of the driver: the law has
# an error to correct, so the commands sit away from zero (at the limits) while engaged.
GOOD = {'tractor_twist': (1.944, 0.0, 0.0), 'implement_twist': (1.944, 0.0, 0.0),
        'hitch_angle': (0.0,), 'road_wheel_angle': (0.05,)}
BAD = {'nan': math.nan, 'inf': math.inf, 'absurd': 1e9}


@dataclass
class Sample:
    t_s: float
    value: float


@dataclass
class Bus:
    """What the fake tractor received."""

    afs: list[Sample] = field(default_factory=list)
    rtv: list[Sample] = field(default_factory=list)
    diagnostics: list[tuple[float, int, str, dict[str, str]]] = field(default_factory=list)


class FakeTractor:
    """The tractor's side of the by-wire contract, on DDS domain ``domain``."""

    def __init__(self, domain: int, rate_hz: float = 100.0) -> None:
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('fake_tractor', context=self.ctx)
        n = self.node
        self.mode = {ch: 'good' for ch in GOOD}
        self.alternate = False
        self.lock = threading.Lock()
        self.bus = Bus()
        self.pubs = {
            'tractor_twist': n.create_publisher(TwistStamped, 'tractor/twist', BUS_QOS),
            'implement_twist': n.create_publisher(TwistStamped, 'implement/twist', BUS_QOS),
            'hitch_angle': n.create_publisher(Float64, 'hitch_angle', BUS_QOS),
            'road_wheel_angle': n.create_publisher(Float64, 'driver/road_wheel_angle',
                                                   BUS_QOS),
        }
        n.create_subscription(Float64, 'afs/steer_angle_cmd', self._on(self.bus.afs), BUS_QOS)
        n.create_subscription(Float64, 'rtv/yaw_moment_cmd', self._on(self.bus.rtv), BUS_QOS)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.engage = n.create_client(SetBool, 'controller_node/engage')
        self.count = 0
        self.road_wheel_rad = GOOD['road_wheel_angle'][0]
        self.timer = n.create_timer(1.0 / rate_hz, self._publish)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    # --- bus -------------------------------------------------------------------------------

    def set_rate(self, rate_hz: float) -> None:
        self.timer.timer_period_ns = int(1e9 / rate_hz)
        self.timer.reset()

    def _value(self, ch: str) -> tuple[float, ...]:
        mode = self.mode[ch]
        if mode == 'good' or (self.alternate and self.count % 2 == 0):
            return GOOD[ch]
        bad = BAD[mode]
        return (bad,) + GOOD[ch][1:] if ch != 'tractor_twist' else (GOOD[ch][0], bad, 0.0)

    def _publish(self) -> None:
        self.count += 1
        now = self.node.get_clock().now()
        for ch, pub in self.pubs.items():
            if self.mode[ch] == 'silent':
                continue
            v = self._value(ch)
            if ch.endswith('twist'):
                msg = TwistStamped()
                msg.header.stamp = now.to_msg()
                msg.twist.linear.x, msg.twist.linear.y, msg.twist.angular.z = v
            else:
                msg = Float64(data=v[0])
            if ch == 'road_wheel_angle' and self.mode[ch] == 'good':
                msg.data = self.road_wheel_rad
            pub.publish(msg)

    def _on(self, store: list[Sample]):
        def callback(msg: Float64) -> None:
            with self.lock:
                store.append(Sample(time.monotonic(), msg.data))
        return callback

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.startswith('controller_node'):
                with self.lock:
                    self.bus.diagnostics.append((time.monotonic(), st.level[0] if isinstance(
                        st.level, bytes) else int(st.level), st.message,
                        {kv.key: kv.value for kv in st.values}))

    # --- queries --------------------------------------------------------------------------

    def commands_since(self, t_s: float) -> list[tuple[float, float, float]]:
        """``(t, afs, rtv)`` of commands received after ``t_s`` (pairs matched in order)."""
        with self.lock:
            afs = [s for s in self.bus.afs if s.t_s >= t_s]
            rtv = [s for s in self.bus.rtv if s.t_s >= t_s]
        return [(a.t_s, a.value, r.value) for a, r in zip(afs, rtv)]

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
        raise AssertionError(f'timed out after {timeout_s:g} s waiting for {what}; last '
                             f'status {self.last_status()}')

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
