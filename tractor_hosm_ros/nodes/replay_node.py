"""replay_node: play a recorded bag back onto the graph, with /clock from the bag's time.

Republishes the bag's topics (raw CDR, no deserialisation) with their recorded types and
offered QoS (reliability, durability), in log-time order. Each publisher keeps the last
``history_depth`` messages (default: as many as one pass plays of its topic, at least 1000,
at most 100 000), so a reader's lost sample can still be resent (below). Before each new log
time it publishes ``/clock`` = that time (the recorded ``/clock`` itself is not replayed), so
nodes with ``use_sim_time`` follow the bag. Topics are remapped with the usual
``--ros-args -r /from:=/to``.

Pacing (parameter ``pace_topic``):

``''`` (default)
    Wall-clock playback at ``rate_factor`` times real time.
``TOPIC``
    Lockstep with whoever answers on ``TOPIC`` (e.g. ``/afs/steer_angle_cmd`` in shadow mode),
    for bags of a lockstep run, where every topic carries one message per tick: the n-th
    message of every topic is released once ``n < acks + pace_window`` (``acks`` counts the
    answers), and ``/clock`` is ``t_start + n * pace_period_s``. Receive (log) times are not
    used for this: a recorder that falls behind logs late. Deterministic and lossless
    whatever the speed of the nodes under test.

Before the first message it waits (up to ``wait_subscribers_s``) until every replayed topic
has a matched subscription, or as many as ``min_subscribers`` names for it
(``TOPIC=N,...``: the exact count of readers its nodes make, which shadow mode gives), so a
reader that starts with the player loses nothing. One match per topic is not enough in
lockstep: a second reader of a topic that matched a moment late would miss the first ticks
and the tick it waits for would never come.

History depth: a reliable writer forgets an unacknowledged sample once ``depth`` newer ones
are out, so keeping a whole pass lets a sample the middleware dropped on a busy machine be
resent; the cap bounds a long bag's memory (measured losses: doc/recording.md, replay_node).
"""

from __future__ import annotations

import time
from typing import Any, Iterator

from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from ..bag.io import BagError, BagMessage, info, iter_messages
from ..core.errors import ConfigError, ExitCode
from ..core.topics import CLOCK, TOPIC_TYPES
from ..ros.convert import message_class, stamp_of
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import declare_options, require, split_list
from ..ros.qos import CLOCK_QOS, TICK_QOS

OPTIONS = {
    'bag_path': ('', 'bag directory (or its .mcap file) to play'),
    'rate_factor': (1.0, 'wall-clock pacing: bag seconds per wall second'),
    'start_offset_s': (0.0, 'skip the first seconds of the bag'),
    'stop_offset_s': (0.0, 'stop this many seconds after the bag start (0: at the end)'),
    'topics': ('', 'topics to play, comma separated (empty: all)'),
    'exclude': ('', 'topics not to play, comma separated'),
    'loop': (False, 'start again at the end (the clock keeps increasing)'),
    'publish_clock': (True, 'publish /clock from the bag time'),
    'pace_topic': ('', 'lockstep: release messages as answers arrive on this topic'),
    'pace_period_s': (0.001, 'lockstep: bag time released per answer (the control period)'),
    'pace_window': (20, 'lockstep: answers the player may run ahead'),
    'wait_subscribers_s': (10.0, 'wall time to wait for every topic to have a subscriber'),
    'min_subscribers': (
        '',
        'subscriptions to wait for per topic, TOPIC=N comma separated (others: 1)',
    ),
    'exit_when_done': (True, 'exit when the bag has been played'),
    'history_depth': (
        0,
        'messages each publisher keeps for resends (0: one pass of its topic, '
        'at least 1000, at most 100 000)',
    ),
}

MIN_DEPTH = 1000


def parse_min_subscribers(text: str, topics: set[str]) -> dict[str, int]:
    """``{topic: count}`` of the ``min_subscribers`` option (``/a=2,/b=1``).

    Raises
    ------
    ConfigError
        For an entry without ``=``, a count that is not an integer >= 1, or a topic that is
        not played.
    """
    out: dict[str, int] = {}
    for item in split_list(text):
        topic, sep, count = item.partition('=')
        topic = '/' + topic.strip().lstrip('/')
        require(bool(sep), 'min_subscribers', f'{item!r}: expected TOPIC=N')
        require(
            count.strip().isdigit() and int(count) >= 1,
            'min_subscribers',
            f'{item!r}: N must be an integer >= 1',
        )
        require(topic in topics, 'min_subscribers', f'{topic} is not played')
        out[topic] = int(count)
    return out


MAX_DEPTH = 100_000


def history_depth(option: int, messages: int) -> int:
    """Publisher history for a topic with ``messages`` in one pass (module docstring)."""
    if option > 0:
        return option
    return max(MIN_DEPTH, min(messages, MAX_DEPTH))


def _qos(recorded: list[dict[str, Any]], depth: int) -> QoSProfile:
    """Publisher QoS from the recorded offered profiles (reliable/latched if any was)."""
    reliable = any(q.get('reliability') == 'reliable' for q in recorded) or not recorded
    latched = any(q.get('durability') == 'transient_local' for q in recorded)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class ReplayNode(GraphNode):
    """Bag player: republishes a bag's topics and /clock (wall-clock or lockstep pacing)."""

    OPTIONS = OPTIONS
    CORE_PARAMETERS = False  # its own options only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('replay_node', **kwargs)
        opt = self.opt = declare_options(self, OPTIONS)
        require(bool(opt['bag_path']), 'bag_path', 'is required')
        require(opt['rate_factor'] > 0.0, 'rate_factor', 'must be > 0')
        require(opt['start_offset_s'] >= 0.0, 'start_offset_s', 'must be >= 0')
        require(opt['stop_offset_s'] >= 0.0, 'stop_offset_s', 'must be >= 0')
        require(opt['pace_period_s'] > 0.0, 'pace_period_s', 'must be > 0')
        require(opt['pace_window'] >= 1, 'pace_window', 'must be >= 1')
        require(opt['history_depth'] >= 0, 'history_depth', 'must be >= 0')
        try:
            self.info = info(opt['bag_path'])
        except BagError as err:
            raise ConfigError(f'parameter bag_path: {err}') from err
        if self.info['message_count'] == 0:
            raise ConfigError(f'parameter bag_path: {self.info["path"]} holds no messages')
        include = set(split_list(opt['topics']))
        exclude = set(split_list(opt['exclude'])) | {CLOCK}
        self.topics = {
            t for t in self.info['topics'] if (not include or t in include) and t not in exclude
        }
        unknown = include - set(self.info['topics'])
        require(not unknown, 'topics', f'not in the bag: {", ".join(sorted(unknown))}')
        require(bool(self.topics), 'topics', 'nothing left to play')
        self.min_subscribers = parse_min_subscribers(opt['min_subscribers'], self.topics)
        self.t0_ns = self.info['start_ns'] + int(opt['start_offset_s'] * 1e9)
        self.t_end_ns = (
            self.info['start_ns'] + int(opt['stop_offset_s'] * 1e9)
            if opt['stop_offset_s'] > 0.0
            else self.info['end_ns']
        )
        require(self.t_end_ns >= self.t0_ns, 'stop_offset_s', 'must be after start_offset_s')
        self.pubs: dict[str, Any] = {}
        self.pub_clock = (
            self.create_publisher(Clock, CLOCK, CLOCK_QOS) if opt['publish_clock'] else None
        )
        self.acks = 0
        if opt['pace_topic']:
            cls = message_class(self._pace_type(opt['pace_topic']))
            self.create_subscription(cls, opt['pace_topic'], self._on_ack, TICK_QOS, raw=True)
        self.loop_index = 0
        self.played = 0
        self.stream: Iterator[BagMessage] | None = None
        self.pending: BagMessage | None = None
        self.by_topic: dict[str, list[BagMessage]] | None = None
        self.rounds_before = 0
        self.last_clock_ns = -1
        self.started = False
        self.exit_code = ExitCode.OK
        self.t_wait = time.monotonic()
        self.wall = RclClock(clock_type=ClockType.STEADY_TIME)
        self.timer = self.create_timer(0.001, self._on_timer, clock=self.wall)
        self.get_logger().info(
            f'playing {len(self.topics)} topics of {self.info["path"]} '
            f'({self.info["duration_s"]:.3f} s, {self.info["message_count"]} messages)'
        )

    def _pace_type(self, topic: str) -> str:
        name = '/' + topic.lstrip('/')
        if name in self.info['topics']:
            return self.info['topics'][name]['type']
        known = TOPIC_TYPES.get(topic.lstrip('/')) or TOPIC_TYPES.get(name)
        require(known is not None, 'pace_topic', f'unknown type of {topic}')
        return str(known)

    def _on_ack(self, _data: bytes) -> None:
        self.acks += 1

    def _paced(self) -> None:
        if self.by_topic is None:
            self.by_topic = {t: [] for t in self.topics}
            for m in self.stream or ():
                self.by_topic[m.topic].append(m)
            self.n_rounds = max(len(v) for v in self.by_topic.values())
            self.round = 0
        while (
            self.round < self.n_rounds
            and self.rounds_before + self.round < self.acks + self.opt['pace_window']
        ):
            n = self.round
            if self.pub_clock is not None:  # a loop continues the clock
                t_s = self.t0_ns * 1e-9 + (self.rounds_before + n) * self.opt['pace_period_s']
                self.pub_clock.publish(Clock(clock=stamp_of(t_s)))
            for topic, msgs in self.by_topic.items():
                if n < len(msgs):
                    self.pubs[topic].publish(msgs[n].data)
                    self.played += 1
            self.round += 1
        if self.round >= self.n_rounds:
            self.by_topic = None
            self.rounds_before += self.n_rounds
            self._end()

    def _open(self) -> None:
        self.stream = (
            m
            for m in iter_messages(self.opt['bag_path'], self.topics)
            if self.t0_ns <= m.log_time_ns <= self.t_end_ns
        )
        self.pending = None
        self.t_wall0 = time.monotonic()

    def _release_until_ns(self) -> int:
        if self.opt['pace_topic']:
            return self.t0_ns + int(
                round((self.acks + self.opt['pace_window']) * self.opt['pace_period_s'] * 1e9)
            )
        return self.t0_ns + int((time.monotonic() - self.t_wall0) * self.opt['rate_factor'] * 1e9)

    def _on_timer(self) -> None:
        if not self.started:
            self._start()
            return
        if self.opt['pace_topic']:
            self._paced()
            return
        limit = self._release_until_ns()
        offset = self.loop_index * (self.t_end_ns - self.t0_ns + 1)
        assert self.stream is not None
        while True:
            if self.pending is None:
                self.pending = next(self.stream, None)
                if self.pending is None:
                    self._end()
                    return
            m = self.pending
            if m.log_time_ns > limit:
                return
            t_ns = m.log_time_ns + offset
            if self.pub_clock is not None and t_ns > self.last_clock_ns:
                self.pub_clock.publish(Clock(clock=stamp_of(t_ns * 1e-9)))
                self.last_clock_ns = t_ns
            self.pubs[m.topic].publish(m.data)
            self.played += 1
            self.pending = None

    def publisher_qos(self, topic: str) -> QoSProfile:
        """The QoS ``topic`` is played with: as recorded, keeping ``history_depth``."""
        meta = self.info['topics'][topic]
        return _qos(meta['qos'], history_depth(self.opt['history_depth'], meta['count']))

    def _start(self) -> None:
        # Publishers first (types are known from the bag), then wait for readers to match.
        if not self.pubs:
            for topic in sorted(self.topics):
                kind = self.info['topics'][topic]['type']
                self.pubs[topic] = self.create_publisher(
                    message_class(kind), topic, self.publisher_qos(topic)
                )
        waiting = [
            t
            for t, p in self.pubs.items()
            if p.get_subscription_count() < self.min_subscribers.get(t, 1)
        ]
        if waiting and time.monotonic() - self.t_wait < self.opt['wait_subscribers_s']:
            return
        if waiting:
            self.get_logger().warning(
                f'fewer subscribers than waited for on {", ".join(waiting)}; playing anyway'
            )
        self.started = True
        self._open()

    def _end(self) -> None:
        if self.opt['loop']:
            self.loop_index += 1
            self._open()
            return
        self.get_logger().info(f'played {self.played} messages')
        self.timer.cancel()
        if self.opt['exit_when_done']:
            self.finish_when_delivered()


def main(args: list[str] | None = None) -> int:
    return run(ReplayNode, 'replay_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
