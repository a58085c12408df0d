"""Quality-of-service profiles of the graph's topics, by role (doc/graph.md, topics)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Everything a tick needs is reliable and kept: a lost message would stall lockstep or, on a
# vehicle, silently drop a command. Transient-local lets a subscriber that matches late still
# receive what was published before discovery completed (startup of a lockstep run). The
# depth is also how far a reader (the recorder) may fall behind before a reliable keep-last
# writer drops samples it has not acknowledged: 1000 messages per topic, 1 s at 1 kHz.
TICK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
CLOCK_QOS = TICK_QOS
# Observers of a run (the launcher's row logger): the same, but every message kept until
# taken, so a reader slower than the graph falls behind instead of losing samples (the
# recorder does the same).
OBSERVER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# A tractor's by-wire bus: the latest sample is what matters, a late one is worthless.
# Best-effort readers match reliable and best-effort writers alike (any bus bridge).
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
# Commands to a tractor: reliable, not latched (a stale command must never be replayed).
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# Observers that check every message of reliable, volatile writers (the launcher's by-wire
# monitors, a test's fake tractor): every message kept, volatile so that it matches them (a
# transient-local request would not).
LIVE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# The run's configuration, latched: a recorder or a late reader always gets it once.
CONFIG_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
