"""foxglove_node: the graph's topics, live in Foxglove (WebSocket server, ROS 2 schemas, CDR).

Serves every discovered topic (or the listed ones) on ``ws://host:port`` with
:class:`~..bag.foxglove.FoxgloveView`: each channel's schema is the ROS 2 message definition
the recorder writes into a bag (:mod:`..bag.msgdefs`), its payloads the raw CDR bytes as
published, never deserialised. The WebSocket server runs in the SDK's own thread.

What it costs the graph: every discovered topic is advertised to the clients, but subscribed
to only while a client subscribes to its channel (and ``/clock``, the view's time, always), as
a reader that holds only the newest sample (best effort, keep-last 1), taken by a wall timer
every ``1 / view_rate_hz``; so a 1 kHz topic is shown at ``view_rate_hz`` (doc/foxglove.md), a
topic nobody watches costs its publisher nothing, and the node wakes ``view_rate_hz`` times a
second whatever the graph's rate. Event topics (``/diagnostics``, the run's configuration, the
engagement flag) keep every sample (keep-last 100; the latched ones reliable and
transient-local like their publishers). Nothing here can make a publisher wait: no reader of
this node is reliable on a per-tick topic.

Time (``sim_time: true``, a simulation): a message is shown at its header stamp, the simulated
time of its tick; an unstamped one (``std_msgs/Float64``) at the latest ``/clock``. By wire
(``sim_time: false``) every message is shown at its arrival on this machine's wall clock, the
log time the recorder gives it by wire (the header stamps in the payload stay as published:
the tractor's, and the gate's steady clock on ``controller/command_stamped``). Foxglove's
playhead follows the same clock.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.clock import Clock as RclClock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.foxglove import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    EVENT_TOPICS,
    VIEW_RATE_HZ,
    FoxgloveView,
    SubscriptionWatch,
    exposure_warning,
    summary_lines,
)
from ..bag.io import typestore
from ..bag.log_time import clock_ns_from_cdr
from ..bag.msgdefs import message_definition
from ..core.topics import CLOCK
from ..ros.convert import message_class
from ..ros.main import run
from ..ros.node import GraphNode
from ..ros.parameters import declare_options, require, split_list

OPTIONS = {
    'host': (
        DEFAULT_HOST,
        'address the WebSocket server listens on (127.0.0.1: this machine only)',
    ),
    'port': (DEFAULT_PORT, 'TCP port of the WebSocket server'),
    'topics': ('', 'topics to serve, comma separated (empty: every topic discovered)'),
    'exclude': ('/rosout,/parameter_events', 'topics never served, comma separated'),
    'sim_time': (
        True,
        'messages and the playhead on the simulated clock (header stamps, '
        'else the latest /clock); false: every message at its arrival on the '
        'wall clock (by wire)',
    ),
    'view_rate_hz': (VIEW_RATE_HZ, 'most messages per topic and wall second sent to viewers'),
    'discovery_period_s': (0.5, 'wall time between looks for new topics'),
}
EVENT_DEPTH = 100


class FoxgloveNode(GraphNode):
    """Foxglove WebSocket bridge: every topic advertised; of each one a client watches, the
    newest sample view_rate_hz times a second."""

    OPTIONS = OPTIONS
    CORE_PARAMETERS = False  # its own options only

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('foxglove_node', **kwargs)
        opt = declare_options(self, OPTIONS)
        require(0 < opt['port'] < 65536, 'port', f'must be in 1..65535, got {opt["port"]}')
        require(opt['view_rate_hz'] > 0.0, 'view_rate_hz', 'must be > 0')
        require(opt['discovery_period_s'] > 0.0, 'discovery_period_s', 'must be > 0')
        self.opt = opt
        self.wanted = {self.resolve_topic_name(t) for t in split_list(opt['topics'])}
        self.excluded = {self.resolve_topic_name(t) for t in split_list(opt['exclude'])}
        self.store = typestore()
        self.watch = SubscriptionWatch()
        self.view = FoxgloveView(
            opt['host'], opt['port'], rate_hz=opt['view_rate_hz'], listener=self.watch
        )
        warning = exposure_warning(opt['host'])
        if warning:
            self.get_logger().warning(warning)
        # Subscriptions in a node no executor spins, taken by the wall timer (as the
        # recorder does): no Python callback per message.
        self.reader = Node(
            f'{self.get_name()}_reader',
            namespace=self.get_namespace(),
            context=self.context,
            use_global_arguments=False,
            start_parameter_services=False,
            enable_rosout=False,
        )
        self.subs: dict[str, Any] = {}
        self.offers: dict[str, tuple[Any, QoSProfile]] = {}  # topic -> (class, QoS)
        self.skipped: dict[str, str] = {}
        self.definitions: dict[str, str] = {}
        self.clock_ns: int | None = None
        self.polls = 0
        self.errors: dict[str, int] = {}
        self.report_on_close = True  # the launcher prints its own summary
        self.cpu0, self.t0 = time.process_time(), time.monotonic()
        wall = RclClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(
            opt['discovery_period_s'], lambda: self._safely(self._discover), clock=wall
        )
        self.create_timer(1.0 / opt['view_rate_hz'], self.poll, clock=wall)
        self._discover()
        self.get_logger().info(
            f'Foxglove: {self.view.url} ({", ".join(sorted(self.wanted)) or "every topic"}; '
            f'at most {opt["view_rate_hz"]:g} messages per topic and second)'
        )

    def _discover(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self.offers or topic in self.skipped or topic in self.excluded:
                continue
            if self.wanted and topic not in self.wanted and topic != CLOCK:
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if pubs:
                self._offer(topic, types[0], pubs)

    def _offer(self, topic: str, msgtype: str, pubs: list[Any]) -> None:
        """Advertise ``topic`` to the clients; subscribe to /clock at once."""
        try:
            cls = message_class(msgtype)
            if msgtype not in self.definitions:
                self.definitions[msgtype], _ = message_definition(msgtype, self.store)
        except Exception as err:  # a type neither this Python nor the type store knows
            self.skipped[topic] = f'{msgtype}: {err}'
            self.get_logger().warning(f'not serving {topic}: unknown type {msgtype}')
            return
        # The per-tick topics are transient-local too (the lockstep's late joiners); a viewer
        # wants none of their history: volatile and best effort, the newest sample only.
        events = topic in EVENT_TOPICS
        latched = events and all(
            p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs
        )
        reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=EVENT_DEPTH if events else 1,
            reliability=ReliabilityPolicy.RELIABLE
            if events and reliable
            else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        self.offers[topic] = (cls, qos)
        if not self.wanted or topic in self.wanted:
            self.view.add_topic(topic, msgtype, self.definitions[msgtype], latched=latched)
        if topic == CLOCK and self.opt['sim_time']:
            self._subscribe(topic)

    def _subscribe(self, topic: str) -> None:
        cls, qos = self.offers[topic]
        self.subs[topic] = self.reader.create_subscription(cls, topic, _never_called, qos, raw=True)

    def _follow_clients(self) -> None:
        """Subscribe to what the clients watch, unsubscribe from what they no longer do."""
        watched = self.watch.wanted() & set(self.offers)
        keep = {CLOCK} if self.opt['sim_time'] else set()
        for topic in watched - set(self.subs):
            self._subscribe(topic)
        for topic in set(self.subs) - watched - keep:
            self.reader.destroy_subscription(self.subs.pop(topic))

    def poll(self) -> None:
        """Take the newest sample of each topic (every sample of an event topic) and send it;
        /clock first, so unstamped messages are shown at the time they belong to.

        A view never stops the run it shows: an error here is logged (once per kind) and the
        next poll goes on.
        """
        self._safely(self._poll)

    def _safely(self, work: Any) -> None:
        try:
            work()
        except Exception as err:  # the graph must not fail for its viewer
            kind = type(err).__name__
            if kind not in self.errors:
                self.get_logger().warning(f'Foxglove view: {kind}: {err} (the run goes on)')
            self.errors[kind] = self.errors.get(kind, 0) + 1

    def _poll(self) -> None:
        view = self.view
        self.polls += 1
        self._follow_clients()
        sim_time = self.opt['sim_time']
        clock = self.subs.get(CLOCK)
        if clock is not None:
            for data, _ in _take_all(clock):
                self.clock_ns = clock_ns_from_cdr(data)
                if CLOCK in view.topics:
                    view.log(CLOCK, data, self.clock_ns, time.monotonic_ns(), thin=False)
        wall_ns = time.monotonic_ns()
        for topic, sub in self.subs.items():
            if topic == CLOCK or topic not in view.topics:
                continue
            for data, info in _take_all(sub):
                if sim_time:
                    log_ns = view.log_time(
                        topic,
                        data,
                        self.clock_ns
                        if self.clock_ns is not None
                        else int(info['received_timestamp']),
                    )
                else:  # the wall clock, as the recorder's log time by wire
                    log_ns = int(info['received_timestamp'])
                # Thinned already: a per-tick topic holds its newest sample only.
                view.log(topic, data, log_ns, wall_ns, thin=False)
        now = self.clock_ns if sim_time else time.time_ns()
        if now is not None:
            view.set_time(now)
        view.resend_latched(wall_ns)

    def report(self) -> list[str]:
        """What was served: the node's CPU time, sent of taken samples per topic."""
        stats = self.view.stats()
        return [
            f'foxglove_node: served {len(stats.sent)} topics on {self.view.url}: '
            f'{sum(stats.sent.values())} messages sent in {self.polls} polls over '
            f'{time.monotonic() - self.t0:.1f} s'
        ] + summary_lines(stats)

    def destroy_node(self) -> None:
        lines = self.report()
        self.view.close()
        if self.report_on_close:
            head = lines[0].replace(': ', '] ', 1)
            print(
                '\n'.join(
                    [
                        f'[{head}, {time.process_time() - self.cpu0:.2f} s CPU (sent '
                        'of taken per topic):'
                    ]
                    + lines[1:]
                ),
                flush=True,
            )
        self.reader.destroy_node()
        super().destroy_node()


def _take_all(sub: Any) -> list[tuple[bytes, Any]]:
    out: list[tuple[bytes, Any]] = []
    take = sub.handle.take_message
    while True:
        got = take(sub.msg_type, True)
        if got is None:
            return out
        out.append(got)


def _never_called(_msg: Any) -> None:
    """Callback of the polled subscriptions (their node is never spun)."""


def main(args: list[str] | None = None) -> int:
    return run(FoxgloveNode, 'foxglove_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
