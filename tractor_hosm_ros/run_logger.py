"""A node that assembles the graph's topics into the offline simulator's per-tick rows.

The launcher runs it in its own process to show progress and to write the run's CSV, which has
exactly the columns of ``tractor-hosm simulate`` so the two can be compared number for number.
"""

from __future__ import annotations

import math
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from . import ros_common as rc
from .core.params import Config
from .core.simulate import COLUMNS

STAMPED = {rc.TRACTOR_TWIST: rc.TwistStamped, rc.IMPLEMENT_TWIST: rc.TwistStamped,
           rc.REFERENCE_TWIST: rc.TwistStamped, rc.DELTA_TRUE: rc.AccelStamped,
           rc.ODOM: Odometry, rc.ESTIMATE_CHI1: rc.TwistStamped,
           rc.ESTIMATE_CHI2: rc.AccelStamped}
ORDERED = (rc.STEER_WHEEL, rc.ROAD_WHEEL, rc.AFS_ANGLE_CMD, rc.HITCH_ANGLE, rc.AFS_FORCE,
           rc.RTV_MOMENT_CMD)


class RunLogger(Node):
    """Collects one row per tick from the graph's topics."""

    def __init__(self, cfg: Config, estimator: bool) -> None:
        super().__init__('run_logger')
        self.cfg = cfg
        self.h = cfg.controller.period_s
        self.estimator = estimator
        stamped = tuple(t for t in STAMPED if estimator or not t.startswith('estimator/'))
        self.inputs = rc.TickInputs(self.h, stamped, ORDERED)
        self.rows: list[tuple[float, ...]] = []
        self.subscriptions_by_topic: dict[str, object] = {}
        self.sim_time_s = 0.0
        self.t_first: float | None = None
        for topic in stamped:
            self.subscriptions_by_topic[topic] = self.create_subscription(
                STAMPED[topic], topic, self._stamped(topic), rc.TICK_QOS)
        for topic in ORDERED:
            self.subscriptions_by_topic[topic] = self.create_subscription(
                Float64, topic, self._ordered(topic), rc.TICK_QOS)
        self.create_subscription(Clock, rc.CLOCK, self._on_clock, rc.CLOCK_QOS)

    def unmatched(self, topics: tuple[str, ...]) -> list[str]:
        """Those of ``topics`` whose subscription has no matched publisher yet."""
        return [t for t in topics if t in self.subscriptions_by_topic
                and self.subscriptions_by_topic[t].get_publisher_count() == 0]

    def _on_clock(self, msg: Clock) -> None:
        self.sim_time_s = rc.seconds_of(msg.clock)
        if self.t_first is None:
            self.t_first = time.monotonic()

    def _stamped(self, topic: str):
        def callback(msg) -> None:
            self.inputs.put_stamped(topic, msg)
            self._collect()
        return callback

    def _ordered(self, topic: str):
        def callback(msg: Float64) -> None:
            self.inputs.put_ordered(topic, msg.data)
            self._collect()
        return callback

    def _collect(self) -> None:
        k = len(self.rows)
        while self.inputs.has(k):
            g = self.inputs.get
            x, imp = g(rc.TRACTOR_TWIST, k).twist, g(rc.IMPLEMENT_TWIST, k).twist
            ref, truth = g(rc.REFERENCE_TWIST, k).twist, g(rc.DELTA_TRUE, k).accel
            pose = g(rc.ODOM, k).pose.pose
            heading = 2.0 * math.atan2(pose.orientation.z, pose.orientation.w)
            if self.estimator:
                c1, c2 = g(rc.ESTIMATE_CHI1, k).twist, g(rc.ESTIMATE_CHI2, k).accel
                chi = (c1.linear.y, c2.linear.y, c1.angular.z, c2.angular.z)
            else:
                chi = (0.0, 0.0, 0.0, 0.0)
            self.rows.append((
                k * self.h, g(rc.STEER_WHEEL, k), g(rc.ROAD_WHEEL, k), g(rc.AFS_ANGLE_CMD, k),
                x.linear.y, x.angular.z, imp.angular.z, g(rc.HITCH_ANGLE, k), ref.linear.y,
                ref.angular.z, g(rc.AFS_FORCE, k), g(rc.RTV_MOMENT_CMD, k), *chi,
                truth.linear.y, truth.angular.z, pose.position.x, pose.position.y, heading))
            self.inputs.drop_before(k + 1)
            k += 1

    def columns(self) -> dict[str, np.ndarray]:
        data = np.array(self.rows, dtype=float).reshape(-1, len(COLUMNS))
        return {name: data[:, j] for j, name in enumerate(COLUMNS)}
