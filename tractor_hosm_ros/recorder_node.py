"""recorder_node: record topics into a rosbag2 bag (MCAP storage, metadata version 9).

Subscribes raw (CDR bytes, no deserialisation) to every discovered topic, or to the listed
ones, with a QoS adapted to what the publishers offer (reliable and transient-local only if all
of them are), keeps every message (keep-all history) and writes it with ``rosbags`` at its
receive time on the node's clock (the simulated clock with ``use_sim_time``). The bag carries
the message definitions, type hashes and offered QoS profiles, so ``ros2 bag info/play`` and
Foxglove read it.

Durability: the MCAP chunk in memory is closed and flushed to the file every
``flush_period_s`` of wall time, so if the process is killed (SIGKILL, power loss of the
process, not of the disk) at most the last ``flush_period_s`` of messages is lost; the rest is
recovered with ``tractor-hosm bag recover``. SIGINT/SIGTERM close the bag completely.
Per-topic counts are printed when it closes and published on /diagnostics while it runs.
"""

from __future__ import annotations

import importlib
import pathlib
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from . import ros_common as rc
from .bag_io import qos_from_profile, typestore
from .core.errors import ConfigError

OPTIONS = {
    'bag_path': ('', 'bag directory to create (must not exist)'),
    'topics': ('', 'topics to record, comma separated (empty: every topic discovered)'),
    'exclude': ('/rosout,/parameter_events', 'topics never recorded, comma separated'),
    'discovery_period_s': (0.1, 'wall time between looks for new topics'),
    'flush_period_s': (1.0, 'wall time between flushes to disk (bounds the loss on SIGKILL)'),
    'status_period_s': (1.0, 'wall time between status messages on /diagnostics'),
}


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name``."""
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.replace(' ', ',').split(',') if t.strip()]


class RecorderNode(rc.GraphNode):
    """Bag recorder: raw subscriptions to the graph's topics, rosbag2 MCAP (version 9)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        from rosbags.rosbag2 import StoragePlugin, Writer

        opt = rc.declare_options(self, OPTIONS)
        rc.require(bool(opt['bag_path']), 'bag_path', 'is required')
        path = pathlib.Path(opt['bag_path'])
        rc.require(not path.exists(), 'bag_path',
                   f'{path} exists already; refusing to overwrite a bag')
        for name in ('discovery_period_s', 'flush_period_s', 'status_period_s'):
            rc.require(opt[name] > 0.0, name, 'must be > 0')
        self.path = path
        self.wanted = {self.resolve_topic_name(t) for t in _split(opt['topics'])}
        self.excluded = {self.resolve_topic_name(t) for t in _split(opt['exclude'])}
        self.store = typestore()
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
        except Exception as err:
            raise ConfigError(f'parameter bag_path: cannot create {path}: {err}') from err
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.subs: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self.closed = False
        self.pub_status = self.create_publisher(DiagnosticArray, rc.DIAGNOSTICS, 10)
        wall = RclClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(opt['discovery_period_s'], self._discover, clock=wall)
        self.create_timer(opt['flush_period_s'], self._flush, clock=wall)
        self.create_timer(opt['status_period_s'], self._status, clock=wall)
        self.t_flush = time.monotonic()
        self._discover()
        self.get_logger().info(f'recording into {path} '
                               f'({", ".join(sorted(self.wanted)) or "every topic"})')

    # --- subscriptions ----------------------------------------------------------------------

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic in self.skipped or topic in self.excluded:
                continue
            if self.wanted and topic not in self.wanted:
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # only subscribers so far; the type could still be ambiguous
            self._subscribe(topic, types[0], pubs)

    def _subscribe(self, topic: str, msgtype: str, pubs: list[Any]) -> None:
        try:
            cls = message_class(msgtype)
            msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
            rihs01 = self.store.hash_rihs01(msgtype)
        except Exception as err:  # a type neither this Python nor the typestore knows
            self.skipped[topic] = f'{msgtype}: {err}'
            self.get_logger().warning(f'not recording {topic}: unknown type {msgtype}')
            return
        offered = [p.qos_profile for p in pubs]
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        conn = self.writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=rihs01,
            offered_qos_profiles=[qos_from_profile(q) for q in offered])
        self.connections[topic] = conn
        self.counts[topic] = 0
        self.subs[topic] = self.create_subscription(cls, topic, self._on(topic, conn), qos,
                                                    raw=True)

    def _on(self, topic: str, conn: Any):
        write = self.writer.write
        counts = self.counts
        clock = self.get_clock()

        def callback(data: bytes) -> None:
            if self.closed:
                return
            write(conn, clock.now().nanoseconds, data)
            counts[topic] += 1
        return callback

    # --- durability and status --------------------------------------------------------------

    def _flush(self) -> None:
        storage = self.writer.storage
        if storage is None:
            return
        # Close the pending MCAP chunk (schemas, channels and messages so far) and push it
        # to the file, so a killed process leaves a readable prefix behind.
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self.t_flush = time.monotonic()

    def _status(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        missing = sorted(self.wanted - set(self.subs) - set(self.skipped))
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if not missing and not self.skipped
            else DiagnosticStatus.WARN,
            name='recorder_node: bag', hardware_id=str(self.path),
            message=(f'recording {len(self.subs)} topics'
                     + (f', waiting for {", ".join(missing)}' if missing else '')))
        status.values = [KeyValue(key='bag_path', value=str(self.path)),
                         KeyValue(key='subscribed', value=str(len(self.subs))),
                         KeyValue(key='waiting_for', value=','.join(missing)),
                         KeyValue(key='messages', value=str(sum(self.counts.values())))]
        status.values += [KeyValue(key=f'count {t}', value=str(n))
                          for t, n in sorted(self.counts.items())]
        msg.status = [status]
        self.pub_status.publish(msg)

    def close(self) -> None:
        """Close the bag (index, summary, metadata.yaml) and print the per-topic counts."""
        if self.closed:
            return
        self.closed = True
        self.writer.close()
        total = sum(self.counts.values())
        lines = [f'[recorder_node] closed {self.path}: {total} messages on '
                 f'{len(self.counts)} topics']
        lines += [f'  {n:8d}  {t}' for t, n in sorted(self.counts.items())]
        lines += [f'  not recorded: {t} ({why})' for t, why in sorted(self.skipped.items())]
        print('\n'.join(lines), flush=True)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return rc.run(RecorderNode, 'recorder_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
