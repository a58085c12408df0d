"""recorder_node: record topics into a rosbag2 bag (MCAP storage, metadata version 9).

Subscribes raw (CDR bytes, no deserialisation) to every discovered topic, or to the listed
ones, with a QoS adapted to what the publishers offer (reliable and transient-local only if all
of them are), keeps every message (keep-all history) and writes it with :mod:`bag_writer`: the
MCAP layout of rosbag2's MCAP storage plugin (schemas with the message definitions, channels
with offered QoS profiles and RIHS01 type hashes, the ``rosbag2`` metadata record), chunk,
data-section and summary CRCs, chunk compression ``compression`` (none, zstd, lz4), and
``metadata.yaml``, so ``ros2 bag info/play`` and Foxglove read it.

Times of each message (doc/bags.md):

* ``publish_time`` is the DDS source timestamp (the publisher's wall clock), as rosbag2 writes.
* ``log_time``, with ``use_sim_time`` (a simulated run): the simulated time at which the message
  was *published* - the value of the latest /clock published at or before its source timestamp
  (:mod:`log_time`). Exact whatever the recorder's backlog, stamped or not. A message still
  waiting for a later /clock after ``clock_grace_s`` of wall time is placed at the newest one
  taken: the clock has stopped (a paused or finished run). The grace outlasts a late /clock: a
  sample the middleware dropped is resent at the writer's next heartbeat (every 3 s by default
  in Fast DDS, ``WriterTimes.heartbeat_period``), so 6 s allows that and as much again for a
  loaded machine. With the flush period (1 s) as the grace, messages of a run's last two ticks
  were placed two and three ticks early when the /clock of the second-last tick came late.
* ``log_time`` on the wall clock (by-wire): the middleware's receive time, as rosbag2.

The subscriptions live in a second node (``recorder_node_reader``) that no executor spins; a
wall timer takes every waiting sample from each of them every ``poll_period_s`` with its
message info (the events executor cannot hand message info to a callback), /clock first.

Durability: the MCAP chunk in memory is closed and flushed to the file every
``flush_period_s`` of wall time, so if the process is killed (SIGKILL, power loss of the
process, not of the disk) at most the last ``flush_period_s`` of messages is lost (plus, on the
simulated clock, those still waiting for a later /clock, at most ``clock_grace_s``); the
rest is recovered with ``tractor-hosm bag recover``. SIGINT/SIGTERM close the bag completely.
Per-topic counts are printed when it closes and published on /diagnostics while it runs.
"""

from __future__ import annotations

import pathlib
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.io import qos_from_profile, typestore
from ..bag.log_time import Pending, SimTimeMapper, clock_ns_from_cdr
from ..bag.msgdefs import message_definition, type_hash
from ..bag.writer import COMPRESSIONS, DEFAULT_COMPRESSION, BagWriteError, BagWriter
from ..core.errors import ConfigError
from ..core.topics import CLOCK, DIAGNOSTICS
from ..ros.convert import message_class
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import declare_options, require, split_list

OPTIONS = {
    'bag_path': ('', 'bag directory to create (must not exist)'),
    'topics': ('', 'topics to record, comma separated (empty: every topic discovered)'),
    'exclude': ('/rosout,/parameter_events', 'topics never recorded, comma separated'),
    'compression': (DEFAULT_COMPRESSION, 'MCAP chunk compression: ' + ', '.join(COMPRESSIONS)),
    'discovery_period_s': (0.1, 'wall time between looks for new topics'),
    'poll_period_s': (0.002, 'wall time between takes of the waiting messages'),
    'flush_period_s': (1.0, 'wall time between flushes to disk (bounds the loss on SIGKILL)'),
    'clock_grace_s': (
        6.0,
        'simulated time: wall time a message waits for a later /clock '
        'before the clock counts as stopped',
    ),
    'status_period_s': (1.0, 'wall time between status messages on /diagnostics'),
}


class RecorderNode(GraphNode):
    """Bag recorder: raw subscriptions to the graph's topics, rosbag2 MCAP (version 9)."""

    OPTIONS = OPTIONS
    CORE_PARAMETERS = False  # its own options only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        opt = declare_options(self, OPTIONS)
        require(bool(opt['bag_path']), 'bag_path', 'is required')
        path = pathlib.Path(opt['bag_path'])
        require(
            not path.exists(), 'bag_path', f'{path} exists already; refusing to overwrite a bag'
        )
        require(
            opt['compression'] in COMPRESSIONS,
            'compression',
            f'must be one of {", ".join(COMPRESSIONS)}, got {opt["compression"]!r}',
        )
        for name in (
            'discovery_period_s',
            'poll_period_s',
            'flush_period_s',
            'clock_grace_s',
            'status_period_s',
        ):
            require(opt[name] > 0.0, name, 'must be > 0')
        self.path = path
        self.opt = opt
        self.wanted = {self.resolve_topic_name(t) for t in split_list(opt['topics'])}
        self.excluded = {self.resolve_topic_name(t) for t in split_list(opt['exclude'])}
        self.store = typestore()
        self.sim_time = bool(self.get_parameter('use_sim_time').value)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = BagWriter(path, compression=opt['compression'])
        except (BagWriteError, OSError) as err:
            raise ConfigError(f'parameter bag_path: cannot create {path}: {err}') from err
        # Subscriptions in a node no executor spins: poll() takes their samples with the
        # message info (source and receive timestamps). Names are the discovered, absolute
        # ones, so no remapping applies to them.
        self.reader = Node(
            f'{self.get_name()}_reader',
            namespace=self.get_namespace(),
            context=self.context,
            use_global_arguments=False,
            start_parameter_services=False,
            enable_rosout=False,
        )
        self.mapper = SimTimeMapper() if self.sim_time else None
        self.topics: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.subs: dict[str, tuple[Any, Any]] = {}
        self.clock_sub: tuple[Any, Any] | None = None
        self.skipped: dict[str, str] = {}
        self.definitions: dict[str, str] = {}
        self.closed = False
        self.t_first: float | None = None
        self.cpu0 = time.process_time()
        self.pub_status = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        wall = RclClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(opt['discovery_period_s'], self._discover, clock=wall)
        self.create_timer(opt['poll_period_s'], self.poll, clock=wall)
        self.create_timer(opt['flush_period_s'], self.flush, clock=wall)
        self.create_timer(opt['status_period_s'], self._status, clock=wall)
        self.t_flush = time.monotonic()
        self._discover()
        self.get_logger().info(
            f'recording into {path} ({", ".join(sorted(self.wanted)) or "every topic"}; '
            f'{opt["compression"]} chunks; log time: '
            f'{"simulated time of publication" if self.sim_time else "receive time"})'
        )

    # --- subscriptions ----------------------------------------------------------------------

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.subs or topic in self.skipped:
                continue
            record = topic not in self.excluded and (not self.wanted or topic in self.wanted)
            if not record and not (topic == CLOCK and self.mapper is not None):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # only subscribers so far; the type could still be ambiguous
            self._subscribe(topic, types[0], pubs, record)

    def _subscribe(self, topic: str, msgtype: str, pubs: list[Any], record: bool) -> None:
        try:
            cls = message_class(msgtype)
            if msgtype not in self.definitions:
                self.definitions[msgtype], _ = message_definition(msgtype, self.store)
            rihs01 = type_hash(msgtype, self.store)
        except Exception as err:  # a type neither this Python nor the typestore knows
            self.skipped[topic] = f'{msgtype}: {err}'
            self.get_logger().warning(f'not recording {topic}: unknown type {msgtype}')
            return
        offered = [p.qos_profile for p in pubs]
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL,
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        handle = None
        if record:
            handle = self.writer.add_topic(
                topic,
                msgtype,
                self.definitions[msgtype],
                rihs01,
                [qos_from_profile(q) for q in offered],
            )
            self.topics[topic] = handle
            self.counts[topic] = 0
        sub = self.reader.create_subscription(cls, topic, _never_called, qos, raw=True)
        self.subs[topic] = (sub, handle)
        if topic == CLOCK:
            self.clock_sub = (sub, handle)

    def poll(self) -> None:
        """Take every waiting sample (/clock first) and write what can be placed in time."""
        if self.closed:
            return
        mapper = self.mapper
        if self.clock_sub is not None:
            self._take(*self.clock_sub, clock=True)
        for sub, handle in self.subs.values():
            if (sub, handle) != self.clock_sub:
                self._take(sub, handle)
        if self.clock_sub is not None:  # the /clock of what was just taken
            self._take(*self.clock_sub, clock=True)
        if mapper is not None and mapper.pending:
            self._write(mapper.resolve())

    def _take(self, sub: Any, handle: Any, clock: bool = False) -> None:
        take = sub.handle.take_message
        kind = sub.msg_type
        mapper = self.mapper
        write = self.writer.write
        now = time.monotonic()
        while True:
            got = take(kind, True)
            if got is None:
                return
            data, info = got
            source_ns = int(info['source_timestamp'])
            received_ns = int(info['received_timestamp'])
            if self.t_first is None:
                self.t_first = time.monotonic()
            if mapper is None:
                if handle is not None:
                    write(handle, received_ns, data, source_ns)
                    self.counts[handle.name] += 1
                continue
            if clock:
                mapper.add_clock(source_ns, clock_ns_from_cdr(data))
            if handle is not None:
                mapper.add(Pending(source_ns, received_ns, handle, data, now))

    def _write(self, placed: list[tuple[int, Pending]]) -> None:
        write = self.writer.write
        counts = self.counts
        for log_ns, m in placed:
            write(m.topic, log_ns, m.data, m.source_ns)
            counts[m.topic.name] += 1

    # --- durability and status --------------------------------------------------------------

    def flush(self) -> None:
        """Write what can be placed and push the pending chunk to the file (every
        ``flush_period_s``)."""
        if self.closed:
            return
        # Messages still waiting for a later /clock after the grace: the clock has stopped
        # (paused or finished run), so the latest /clock is theirs (module docstring).
        if self.mapper is not None and self.mapper.pending:
            self._write(
                self.mapper.resolve(taken_before_s=time.monotonic() - self.opt['clock_grace_s'])
            )
        # Close the pending MCAP chunk (schemas, channels and messages so far) and push it
        # to the file, so a killed process leaves a readable, CRC-checked prefix behind.
        self.writer.flush()
        self.t_flush = time.monotonic()

    def _status(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        missing = sorted(self.wanted - set(self.subs) - set(self.skipped))
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK
            if not missing and not self.skipped
            else DiagnosticStatus.WARN,
            name='recorder_node: bag',
            hardware_id=str(self.path),
            message=(
                f'recording {len(self.topics)} topics'
                + (f', waiting for {", ".join(missing)}' if missing else '')
            ),
        )
        status.values = [
            KeyValue(key='bag_path', value=str(self.path)),
            KeyValue(key='subscribed', value=str(len(self.topics))),
            KeyValue(key='waiting_for', value=','.join(missing)),
            KeyValue(key='messages', value=str(sum(self.counts.values()))),
            KeyValue(
                key='pending', value=str(len(self.mapper.pending) if self.mapper is not None else 0)
            ),
        ]
        status.values += [
            KeyValue(key=f'count {t}', value=str(n)) for t, n in sorted(self.counts.items())
        ]
        msg.status = [status]
        self.pub_status.publish(msg)

    def close(self) -> None:
        """Take what is left, place it, close the bag (metadata record, summary,
        metadata.yaml) and print the per-topic counts and the recorder's throughput."""
        if self.closed:
            return
        try:
            self.poll()  # what the middleware still holds
        except Exception as err:  # the context may be shut down already (signal)
            print(f'[recorder_node] could not take the last samples: {err}', flush=True)
        self.closed = True
        if self.mapper is not None:
            self._write(self.mapper.resolve(all_pending=True))
        self.writer.close()
        cpu_s = time.process_time() - self.cpu0
        wall_s = time.monotonic() - self.t_first if self.t_first is not None else 0.0
        total = sum(self.counts.values())
        size = (self.path / self.writer.file_name).stat().st_size
        data_mb = self.writer.stats.bytes_in / 1e6
        lines = [
            f'[recorder_node] closed {self.path}: {total} messages on {len(self.counts)} topics',
            f'  {self.opt["compression"]} chunks: {size / 1e6:.1f} MB file for '
            f'{data_mb:.1f} MB of messages; {wall_s:.1f} s wall, {cpu_s:.1f} s CPU '
            f'({total / cpu_s if cpu_s > 0 else 0.0:.0f} messages per CPU second)',
        ]
        if self.mapper is not None and self.mapper.placed_without_later_clock:
            lines.append(
                f'  {self.mapper.placed_without_later_clock} messages placed at the '
                'last /clock (published after it)'
            )
        lines += [f'  {n:8d}  {t}' for t, n in sorted(self.counts.items())]
        lines += [f'  not recorded: {t} ({why})' for t, why in sorted(self.skipped.items())]
        print('\n'.join(lines), flush=True)

    def destroy_node(self) -> None:
        self.close()
        self.reader.destroy_node()
        super().destroy_node()


def _never_called(_msg: Any) -> None:
    """Callback of the polled subscriptions (their node is never spun)."""


def main(args: list[str] | None = None) -> int:
    return run(RecorderNode, 'recorder_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
