"""A live view of the graph's topics, or of a bag's, in Foxglove (its WebSocket protocol).

:class:`FoxgloveView` serves raw CDR messages over the ``foxglove.websocket.v1`` protocol with
the WebSocket server of ``foxglove-sdk`` (the ``live`` extra): one channel per topic, its schema
the ROS 2 message definition (``ros2msg``, the text a bag's MCAP schema holds,
:mod:`.msgdefs`) and its message encoding ``cdr``, so Foxglove decodes and plots every field.
The server runs in its own thread (the SDK's); logging a message only queues it, and a client
that reads slowly loses its oldest queued messages (``message_backlog_size``), never slowing
the caller. A disconnecting client changes nothing for the caller.

Thinning (doc/foxglove.md): the graph's per-tick topics run at 1 kHz, more than a plot needs
and more than a browser keeps up with. Each topic is shown at most :data:`VIEW_RATE_HZ` times a
second of wall time; the topics in :data:`EVENT_TOPICS` (a gate change, the run's
configuration, status) are shown whole. The bag keeps every message.

Time: each message goes out with a log time: in a simulation its header stamp for stamped
types, else the time of the latest ``/clock``; by wire its arrival on the wall clock; from a
bag its log time. The server's time (Foxglove's playhead) follows the same clock. No rclpy
here: ``tractor-hosm bag play --foxglove`` needs no ROS.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

from ..core.errors import InputError
from ..core.topics import DIAGNOSTICS, ENGAGED, RUN_CONFIG

DEFAULT_PORT = 8765
"""Foxglove's own default port for a WebSocket connection."""
DEFAULT_HOST = '127.0.0.1'
VIEW_RATE_HZ = 50.0
"""Most messages per topic and second of wall time sent to a viewer (20 ms: a 60 Hz screen
shows every third sample of a 1 kHz topic at most anyway)."""
EVENT_TOPICS = frozenset({DIAGNOSTICS, '/' + RUN_CONFIG, '/' + ENGAGED, '/rosout'})
"""Topics sent whole: events and status, never per tick."""
LATCHED_RESEND_S = 1.0
"""A latched topic's last message is sent again this often, for a client that joins late."""
END_LINGER_S = 1.0
"""Wall time the server stays up after the end of a play, for its queue to drain."""
BACKLOG_MESSAGES = 4096
"""Messages queued per client before the oldest are dropped (a slow or stalled client)."""
_NO_SDK = '--foxglove needs the foxglove-sdk package: pip install "tractor_hosm_ros[live]"'
_STAMP_FIELDS = (
    'std_msgs/Header',
    'Header',
    'std_msgs/msg/Header',
    'builtin_interfaces/Time',
    'builtin_interfaces/msg/Time',
)


class PortInUse(InputError):
    """The Foxglove port cannot be bound (in use, or not allowed)."""


def check_port(host: str, port: int) -> None:
    """Refuse a port the server could not bind, before anything is started.

    Raises
    ------
    PortInUse
        Naming the address and what to do.
    """
    family = socket.AF_INET6 if ':' in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as err:
            why = (
                'is in use (another Foxglove server or bridge?)'
                if err.errno == errno.EADDRINUSE
                else f'cannot be bound: {err.strerror}'
            )
            raise PortInUse(
                f'--foxglove-port {port}: {host}:{port} {why}; choose another '
                'port with --foxglove-port'
            ) from None


def check_view(host: str | None, port: int | None) -> None:
    """Refuse a live view that could not start (no foxglove-sdk, the port taken), before
    anything else is started.

    Raises
    ------
    InputError
        Naming what is missing or taken.
    """
    import importlib.util

    if importlib.util.find_spec('foxglove') is None:
        raise InputError(_NO_SDK)
    check_port(*foxglove_address(host, port))


def foxglove_address(host: str | None, port: int | None) -> tuple[str, int]:
    """``(host, port)`` with the defaults for what is not given."""
    return (host or DEFAULT_HOST, DEFAULT_PORT if port is None else int(port))


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str) -> str | None:
    """The warning for a server any machine on the network can reach (None: loopback)."""
    if is_loopback(host):
        return None
    return (
        f'warning: the Foxglove server listens on {host}: anyone who can reach this '
        'machine sees every topic of the run (no authentication); use 127.0.0.1 unless '
        'the network is trusted'
    )


def foxglove_view_note(host: str, port: int, sim_time: bool = True) -> list[str]:
    """What a user reads when a live view starts: where to connect, the layout, the clock."""
    shown = f'[{host}]' if ':' in host else host
    if host in ('0.0.0.0', '::'):
        shown = socket.gethostname()
    lines = [
        f'  Foxglove: open a connection to ws://{shown}:{port} (Foxglove WebSocket); '
        f'layout config/foxglove/tractor_hosm.json (doc/foxglove.md); each topic at most '
        f'{VIEW_RATE_HZ:g} Hz, on the {"simulated" if sim_time else "wall"} clock'
    ]
    warning = exposure_warning(host)
    if warning:
        lines.append('  ' + warning)
    return lines


def starts_with_stamp(definition: str) -> bool:
    """Whether a ROS 2 message definition's first field is a header or a time (its stamp
    then sits at bytes 4-12 of the CDR message)."""
    for line in definition.splitlines():
        text = line.split('#', 1)[0].strip()
        if text:
            return text.split()[0] in _STAMP_FIELDS
    return False


def stamp_ns(data: bytes) -> int:
    """The leading stamp (header or time, ns) of a CDR message of either endianness."""
    sec, nanosec = struct.unpack_from('<iI' if data[1] == 1 else '>iI', data, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


@dataclass
class _Topic:
    channel: Any
    stamped: bool
    thinned: bool
    latched: bool
    min_gap_ns: int
    last_sent_ns: int | None = None
    last: tuple[bytes, int] | None = None
    last_resent_ns: int = 0
    held: tuple[bytes, int] | None = None
    sent: int = 0
    offered: int = 0


@dataclass
class ViewStats:
    """What the view offered and sent, per topic."""

    offered: dict[str, int] = field(default_factory=dict)
    sent: dict[str, int] = field(default_factory=dict)


class FoxgloveView:
    """A Foxglove WebSocket server for raw CDR messages with their ROS 2 definitions.

    Parameters
    ----------
    host, port
        Where the server listens (port 0: any free port, see :attr:`port`).
    name
        The server's name, as Foxglove shows it.
    rate_hz
        Most messages per thinned topic and second of the clock given to :meth:`log` with
        ``wall_ns`` (wall time, or bag time divided by the play rate).

    Raises
    ------
    PortInUse
        If the port cannot be bound.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        name: str = 'tractor_hosm_ros',
        rate_hz: float = VIEW_RATE_HZ,
        listener: Any = None,
    ) -> None:
        try:
            import foxglove
            from foxglove.websocket import Capability
        except ImportError as err:
            raise InputError(_NO_SDK) from err
        if port:
            check_port(host, port)
        self._foxglove = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                capabilities=[Capability.Time],
                supported_encodings=['cdr'],
                context=self.context,
                server_listener=listener,
                message_backlog_size=BACKLOG_MESSAGES,
            )
        except Exception as err:  # the SDK's bind error (a port taken since the check)
            raise PortInUse(
                f'--foxglove-port {port}: cannot serve on {host}:{port}: {err}'
            ) from err
        self.host = host
        self.port = int(self.server.port)
        self.min_gap_ns = int(1e9 / rate_hz)
        self.topics: dict[str, _Topic] = {}

    @property
    def url(self) -> str:
        host = f'[{self.host}]' if ':' in self.host else self.host
        return f'ws://{host}:{self.port}'

    def add_topic(self, topic: str, msgtype: str, definition: str, latched: bool = False) -> None:
        """Advertise ``topic`` (a ``pkg/msg/Type`` with its full ROS 2 definition)."""
        if topic in self.topics:
            return
        fg = self._foxglove
        schema = fg.Schema(name=msgtype, encoding='ros2msg', data=definition.encode())
        channel = fg.Channel(topic, schema=schema, message_encoding='cdr', context=self.context)
        self.topics[topic] = _Topic(
            channel,
            starts_with_stamp(definition),
            topic not in EVENT_TOPICS and not latched,
            latched,
            self.min_gap_ns,
        )

    def log_time(self, topic: str, data: bytes, fallback_ns: int) -> int:
        """The time a message is shown at: its stamp if it has one, else ``fallback_ns``."""
        t = self.topics[topic]
        return stamp_ns(data) if t.stamped and len(data) >= 12 else fallback_ns

    def log(self, topic: str, data: bytes, log_ns: int, wall_ns: int, thin: bool = True) -> bool:
        """Send one message; with ``thin``, not if its topic was sent less than
        ``1 / rate_hz`` ago on the clock of ``wall_ns`` (event topics are never thinned).
        Returns whether it was sent."""
        t = self.topics[topic]
        t.offered += 1
        if t.latched:
            t.last, t.last_resent_ns = (data, log_ns), wall_ns
        if (
            thin
            and t.thinned
            and t.last_sent_ns is not None
            and wall_ns - t.last_sent_ns < t.min_gap_ns
        ):
            t.held = (data, log_ns)
            return False
        t.last_sent_ns, t.held = wall_ns, None
        t.sent += 1
        t.channel.log(data, log_time=log_ns)
        return True

    def flush_thinned(self) -> None:
        """Send each topic's newest message if thinning held it back (the end of a play)."""
        for t in self.topics.values():
            if t.held is not None:
                t.channel.log(t.held[0], log_time=t.held[1])
                t.sent += 1
                t.held = None

    def resend_latched(self, wall_ns: int) -> None:
        """Send each latched topic's last message again (every :data:`LATCHED_RESEND_S`)."""
        for t in self.topics.values():
            if t.last is not None and wall_ns - t.last_resent_ns >= LATCHED_RESEND_S * 1e9:
                t.last_resent_ns = wall_ns
                t.channel.log(t.last[0], log_time=t.last[1])

    def set_time(self, ns: int) -> None:
        """Foxglove's current time (the playhead of a live connection)."""
        self.server.broadcast_time(int(ns))

    def stats(self) -> ViewStats:
        return ViewStats(
            {k: t.offered for k, t in self.topics.items()},
            {k: t.sent for k, t in self.topics.items()},
        )

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        for t in self.topics.values():
            t.channel.close()
        self.server.stop()


class SubscriptionWatch:
    """A ``ServerListener`` that counts the clients' subscriptions, per topic.

    Its callbacks run in the server's thread; readers in another thread see whole counts.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_topic: dict[str, int] = {}

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._by_topic[channel.topic] = self._by_topic.get(channel.topic, 0) + 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._by_topic[channel.topic] = max(0, self._by_topic.get(channel.topic, 0) - 1)

    @property
    def subscriptions(self) -> int:
        with self._lock:
            return sum(self._by_topic.values())

    def wanted(self) -> set[str]:
        """The topics at least one client subscribes to."""
        with self._lock:
            return {t for t, n in self._by_topic.items() if n > 0}


def summary_lines(stats: ViewStats, topics: Iterable[str] | None = None) -> list[str]:
    """``sent/offered`` per topic, for the end of a view."""
    names = sorted(topics if topics is not None else stats.offered)
    return [f'  {stats.sent.get(n, 0):8d} of {stats.offered.get(n, 0):8d}  {n}' for n in names]


def play_bag(
    path: str,
    view: FoxgloveView,
    rate: float = 1.0,
    wait_client: bool = True,
    progress: Callable[[str], None] | None = None,
    watch: SubscriptionWatch | None = None,
) -> ViewStats:
    """Stream a bag to ``view`` on the bag's clock, ``rate`` bag seconds per wall second.

    Each message goes out at its log time (the simulated time of a simulated run); the
    server's time follows, so Foxglove's playhead shows the bag's clock. Per-tick topics are
    thinned to the view's rate in wall time (every ``rate / rate_hz`` of bag time).

    Raises
    ------
    BagError
        If the bag cannot be read.
    """
    from .io import info, iter_messages

    meta = info(path)
    for topic, t in sorted(meta['topics'].items()):
        view.add_topic(
            topic,
            t['type'],
            t['definition'] or _definition(t['type']),
            latched=topic in EVENT_TOPICS,
        )
    say = progress or (lambda _line: None)
    if wait_client and watch is not None:
        say(f'waiting for a Foxglove client on {view.url} (Ctrl-C stops)')
        while watch.subscriptions <= 0:
            time.sleep(0.05)
        time.sleep(0.5)  # the client subscribes channel by channel, in one burst
    t0_ns = meta['start_ns']
    span_s = meta['duration_s']
    wall0 = time.monotonic()
    last_time = last_say = -1.0
    for m in iter_messages(path):
        bag_s = (m.log_time_ns - t0_ns) * 1e-9
        ahead = wall0 + bag_s / rate - time.monotonic()
        if ahead > 0.001:
            time.sleep(ahead)
        view.log(m.topic, m.data, m.log_time_ns, round((m.log_time_ns - t0_ns) / rate))
        now = time.monotonic()
        if now - last_time >= 1.0 / VIEW_RATE_HZ:
            last_time = now
            view.set_time(m.log_time_ns)
            view.resend_latched(int((now - wall0) * 1e9))
        if now - last_say >= 1.0:
            last_say = now
            say(f'  t = {bag_s:7.2f} s of {span_s:.2f} s of the bag (x{rate:g})')
    view.flush_thinned()  # the last state of every topic
    view.set_time(meta['end_ns'])
    # The server sends from its own queue: give it a moment before it is stopped (which
    # drops what is queued), so the clients see the end of the bag.
    time.sleep(END_LINGER_S)
    return view.stats()


def _definition(msgtype: str) -> str:
    from .io import typestore
    from .msgdefs import message_definition

    return message_definition(msgtype, typestore())[0]
