"""The launcher's eyes on a by-wire run: the safety gate's status and commands, and for the
stand-in tractor the simulator's truth.

:class:`GateMonitor` subscribes to ``/diagnostics`` (the ``controller_node: safety gate``
status) and ``controller/command_stamped``; :class:`TruthMonitor` to ``odom``,
``ground_truth/reference`` and ``controller/tracking_error``. Both hand what they receive to
the ROS-free reports of :mod:`.gate_report` under a lock; the launcher's main thread reads
the reports and prints. Topic names are passed in already remapped (the launcher's
``--remap``).
"""

from __future__ import annotations

import threading
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.rows import seconds_of
from ..core.topics import DIAGNOSTICS
from ..ros.node import GraphNode
from ..ros.qos import LIVE_QOS, OBSERVER_QOS
from .gate_report import GateReport, GateSnapshot, TrackingReport

GATE_STATUS_NAME = 'controller_node: safety gate'
"""``DiagnosticStatus.name`` of the gate's status (nodes/by_wire.py)."""

# The controller's by-wire evaluation outputs are best-effort (a reliable reader would not
# match them).
BEST_EFFORT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=200,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


def _key(stamp: object) -> tuple[int, int]:
    return (stamp.sec, stamp.nanosec)  # type: ignore[attr-defined]


class GateMonitor(GraphNode):
    """Follows the safety gate: every status change, the latest commands.

    Parameters
    ----------
    report
        Filled as statuses and commands arrive.
    command_topic
        ``controller/command_stamped`` after remapping.
    """

    def __init__(self, report: GateReport, command_topic: str) -> None:
        super().__init__('launch_gate_monitor')
        self.report = report
        self.lock = threading.Lock()
        self.events: deque[str] = deque()
        self.t_first: float | None = None
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, LIVE_QOS)
        self.commands_sub = self.create_subscription(
            Vector3Stamped, command_topic, self._on_command, LIVE_QOS
        )

    def matched(self) -> bool:
        """Whether controller_node's status and commands reach this monitor already (its
        publishers are volatile: what they sent before the match is not replayed)."""
        diag = {i.node_name for i in self.get_publishers_info_by_topic(DIAGNOSTICS)}
        return 'controller_node' in diag and self.commands_sub.get_publisher_count() > 0

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name != GATE_STATUS_NAME:
                continue
            snap = GateSnapshot.from_key_values((kv.key, kv.value) for kv in st.values)
            with self.lock:
                if self.t_first is None:
                    self.t_first = time.monotonic()
                line = self.report.on_status(snap)
                if line is not None:
                    self.events.append(line)

    def _on_command(self, msg: Vector3Stamped) -> None:
        with self.lock:
            self.report.on_command(seconds_of(msg.header.stamp), msg.vector.x, msg.vector.z)

    def take_events(self) -> list[str]:
        """The change lines received since the last call, oldest first."""
        with self.lock:
            out = list(self.events)
            self.events.clear()
        return out

    def status_line(self) -> str:
        with self.lock:
            return self.report.status_line()

    def summary(self) -> list[str]:
        with self.lock:
            return self.report.summary()

    def no_input_yet(self) -> bool:
        """The gate has reported, and has never accepted a sample of any tractor input."""
        with self.lock:
            return self.report.no_input_yet()


class TruthMonitor(GraphNode):
    """The stand-in tractor's truth: true motion, ideal tractor, the controller's error."""

    def __init__(self, report: TrackingReport, odom: str, reference: str, error: str) -> None:
        super().__init__('launch_truth_monitor')
        self.report = report
        self.lock = threading.Lock()
        self.t_first: float | None = None
        # sim_node publishes the truth reliable and transient-local, one message per tick
        self.create_subscription(Odometry, odom, self._on_odom, OBSERVER_QOS)
        self.create_subscription(TwistStamped, reference, self._on_reference, OBSERVER_QOS)
        self.create_subscription(TwistStamped, error, self._on_error, BEST_EFFORT_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        t = msg.twist.twist
        with self.lock:
            # The stand-in runs at real time from t = 0 (it can lag, never lead), and this
            # subscription may match after its first ticks, which then arrive late from the
            # history: the wall time of tick 0 is the smallest arrival time less simulated
            # time over the messages so far (a live message: its delivery latency late).
            t0 = time.monotonic() - max(0.0, seconds_of(msg.header.stamp))
            if self.t_first is None or t0 < self.t_first:
                self.t_first = t0
            self.report.on_motion(
                _key(msg.header.stamp), seconds_of(msg.header.stamp), t.linear.y, t.angular.z
            )

    def _on_reference(self, msg: TwistStamped) -> None:
        with self.lock:
            self.report.on_reference(
                _key(msg.header.stamp), msg.twist.linear.y, msg.twist.angular.z
            )

    def _on_error(self, msg: TwistStamped) -> None:
        with self.lock:
            self.report.on_controller_error(msg.twist.linear.y, msg.twist.angular.z)

    @property
    def t_sim_s(self) -> float:
        with self.lock:
            return self.report.t_sim_s

    def summary(self) -> list[str]:
        with self.lock:
            return self.report.summary()
