"""A node that assembles the graph's topics into the offline simulator's per-tick rows.

The launcher runs it in its own process to show progress and to write the run's CSV, which has
exactly the columns of ``tractor-hosm simulate`` so the two can be compared number for number.
The row assembly itself is :class:`~..core.rows.RowAssembler`, shared with the bag reader.
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.subscription import Subscription
from rosgraph_msgs.msg import Clock

from ..core.params import Config
from ..core.rows import ROW_ORDERED, ROW_STAMPED, RowAssembler, seconds_of
from ..core.topics import CLOCK, DIAGNOSTICS, ESTIMATE_STATE, TOPIC_TYPES
from ..ros.convert import message_class
from ..ros.node import GraphNode
from ..ros.qos import CLOCK_QOS, OBSERVER_QOS


class RunLogger(GraphNode):
    """Collects one row per tick from the graph's topics."""

    def __init__(self, cfg: Config, estimator: bool) -> None:
        super().__init__('run_logger')
        self.cfg = cfg
        observer = estimator and cfg.controller.mode == 'predictive'
        topics = tuple(
            t
            for t in ROW_STAMPED + ROW_ORDERED
            if (estimator or not t.startswith('estimator/')) and (observer or t != ESTIMATE_STATE)
        )
        self.assembler = RowAssembler(cfg.controller.period_s, topics)
        self.subscriptions_by_topic: dict[str, Subscription] = {}
        self.sim_time_s = 0.0
        self.t_first: float | None = None
        for topic in topics:
            self.subscriptions_by_topic[topic] = self.create_subscription(
                message_class(TOPIC_TYPES[topic]), topic, self._on(topic), OBSERVER_QOS
            )
        self.create_subscription(Clock, CLOCK, self._on_clock, CLOCK_QOS)

    @property
    def rows(self) -> list[tuple[float, ...]]:
        return self.assembler.rows

    def unmatched(self, topics: tuple[str, ...]) -> list[str]:
        """Those of ``topics`` whose subscription has no matched publisher yet."""
        return [
            t
            for t in topics
            if t in self.subscriptions_by_topic
            and self.subscriptions_by_topic[t].get_publisher_count() == 0
        ]

    def _on_clock(self, msg: Clock) -> None:
        self.sim_time_s = seconds_of(msg.clock)
        if self.t_first is None:
            self.t_first = time.monotonic()

    def _on(self, topic: str):
        put = self.assembler.put

        def callback(msg) -> None:
            put(topic, msg)

        return callback

    def missing(self) -> list[str]:
        return self.assembler.missing()

    def columns(self) -> dict[str, np.ndarray]:
        return self.assembler.columns()


class RecorderMonitor(GraphNode):
    """Follows recorder_node's status on /diagnostics: which topics, how many messages."""

    def __init__(self) -> None:
        super().__init__('launch_monitor')
        self.topics: set[str] = set()
        self.counts: dict[str, int] = {}
        self.messages = -1
        self.t_change = time.monotonic()
        self.watched: set[str] | None = None
        """The topics whose counts tell the recorder is still busy (None: every one)."""
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_status, 50)

    def _on_status(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if not st.name.startswith('recorder_node'):
                continue
            values = {kv.key: kv.value for kv in st.values}
            self.counts = {
                k[len('count ') :]: int(v) for k, v in values.items() if k.startswith('count ')
            }
            self.topics = set(self.counts)
            # Its own status is recorded too; only the graph's topics tell it is still busy.
            watched = self.watched
            n = sum(
                int(v)
                for k, v in values.items()
                if k.startswith('count ')
                and k != f'count {DIAGNOSTICS}'
                and (watched is None or k[len('count ') :] in watched)
            )
            if n != self.messages:
                self.messages, self.t_change = n, time.monotonic()

    def wait_quiet(
        self, timeout_s: float, quiet_s: float = 1.0, topics: set[str] | None = None
    ) -> None:
        """Return once the recorder's message count has not changed for ``quiet_s``: of
        ``topics`` only, if given (by wire a tractor's bus goes on after the nodes stop)."""
        if topics is not None:
            self.watched, self.messages, self.t_change = set(topics), -1, time.monotonic()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and time.monotonic() - self.t_change < quiet_s:
            time.sleep(0.05)
