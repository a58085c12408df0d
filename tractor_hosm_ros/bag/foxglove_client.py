"""A headless Foxglove client: connect, subscribe, decode what a Foxglove app would show.

``python -m tractor_hosm_ros.bag.foxglove_client ws://127.0.0.1:8765 --seconds 5`` connects
with the Foxglove WebSocket subprotocol, subscribes to every advertised channel (or those
given with ``--topics``) at once, decodes each CDR payload with the ``ros2msg`` schema the
server advertised (nothing else: the decoder starts from an empty type store), and prints per
topic the messages received, the span of their log times and the last message's fields; with
``--json FILE`` the same as JSON. It checks a live view from a terminal (a tractor over ssh, a
test), and ``--disconnect-after`` leaves early, like a closed browser tab.

Protocol: ``serverInfo`` and ``advertise`` arrive as JSON text; the client answers
``subscribe``; data comes as binary frames, opcode 1 (message data: uint32 subscription id,
uint64 log time in ns, payload) and 2 (the server's time: uint64 ns), little endian.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any

SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
"""The Foxglove SDK's server names the protocol ``foxglove.sdk.v1`` (0.30), older bridges
``foxglove.websocket.v1``; the frames are the same."""
_DELIMITER = '=' * 80


@dataclass
class TopicSeen:
    schema_name: str
    encoding: str
    schema_encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    last: dict[str, Any] | None = None
    errors: int = 0


@dataclass
class Seen:
    """What the client received."""

    subprotocol: str | None = None
    server: dict[str, Any] = field(default_factory=dict)
    topics: dict[str, TopicSeen] = field(default_factory=dict)
    times_ns: list[int] = field(default_factory=list)
    wall_s: float = 0.0
    closed_by_server: bool = False


def decoder(schema_name: str, definition: str) -> Any:
    """A function CDR bytes -> message, built from the advertised ROS 2 definition only."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    sections = definition.split(_DELIMITER)
    types = dict(get_types_from_msg(sections[0], schema_name))
    for section in sections[1:]:
        head, _, body = section.strip('\n').partition('\n')
        name = head.removeprefix('MSG: ').strip()
        pkg, _, typ = name.partition('/')
        types.update(get_types_from_msg(body, f'{pkg}/msg/{typ.split("/")[-1]}'))
    store.register(types)

    def decode(data: bytes) -> Any:
        return store.deserialize_cdr(data, schema_name)

    return decode


def as_dict(msg: Any) -> Any:
    """A decoded message as plain Python (fields by name)."""
    if hasattr(msg, '__dataclass_fields__'):
        return {k: as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != '__msgtype__'}
    if isinstance(msg, (list, tuple)):
        return [as_dict(m) for m in msg]
    if hasattr(msg, 'tolist'):
        return msg.tolist()
    return msg


async def watch(
    url: str,
    seconds: float,
    topics: set[str] | None = None,
    disconnect_after: float | None = None,
    until_count: int | None = None,
) -> Seen:
    """Receive for ``seconds`` (or until every subscribed topic has ``until_count``
    messages, or leave after ``disconnect_after`` seconds)."""
    import websockets
    import websockets.exceptions
    from websockets.typing import Subprotocol

    seen = Seen()
    decoders: dict[int, tuple[str, Any]] = {}
    t0 = time.monotonic()
    limit = seconds if disconnect_after is None else min(seconds, disconnect_after)
    async with websockets.connect(
        url, subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS], proxy=None, max_size=None
    ) as ws:
        seen.subprotocol = ws.subprotocol
        next_id = 1
        while time.monotonic() - t0 < limit:
            try:
                frame = await asyncio.wait_for(
                    ws.recv(), timeout=max(0.01, limit - (time.monotonic() - t0))
                )
            except asyncio.TimeoutError:
                break
            except websockets.exceptions.ConnectionClosed:
                seen.closed_by_server = True
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get('op') == 'serverInfo':
                    seen.server = msg
                elif msg.get('op') == 'advertise':
                    subs = []
                    for ch in msg['channels']:
                        if topics is not None and ch['topic'] not in topics:
                            continue
                        seen.topics[ch['topic']] = TopicSeen(
                            ch['schemaName'], ch['encoding'], ch.get('schemaEncoding', '')
                        )
                        decoders[next_id] = (ch['topic'], decoder(ch['schemaName'], ch['schema']))
                        subs.append({'id': next_id, 'channelId': ch['id']})
                        next_id += 1
                    if subs:  # everything at once
                        await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                continue
            if frame[0] == 2:
                seen.times_ns.append(struct.unpack_from('<Q', frame, 1)[0])
            elif frame[0] == 1:
                sub_id, log_ns = struct.unpack_from('<IQ', frame, 1)
                topic, decode = decoders[sub_id]
                t = seen.topics[topic]
                t.count += 1
                t.first_ns = log_ns if t.first_ns is None else t.first_ns
                t.last_ns = log_ns
                try:
                    t.last = as_dict(decode(bytes(frame[13:])))
                except Exception:  # counted: a payload that does not match its schema
                    t.errors += 1
                if (
                    until_count
                    and seen.topics
                    and all(x.count >= until_count for x in seen.topics.values())
                ):
                    break
    seen.wall_s = time.monotonic() - t0
    return seen


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog='python -m tractor_hosm_ros.bag.foxglove_client', description=__doc__.split('\n\n')[0]
    )
    p.add_argument('url', help='ws://HOST:PORT of a Foxglove WebSocket server')
    p.add_argument('--seconds', type=float, default=5.0, help='how long to receive')
    p.add_argument('--topics', nargs='+', help='subscribe to these only (default: all)')
    p.add_argument(
        '--disconnect-after',
        type=float,
        metavar='SECONDS',
        help='close the connection after this long (a closed browser tab)',
    )
    p.add_argument(
        '--until-count',
        type=int,
        metavar='N',
        help='stop once every subscribed topic has N messages',
    )
    p.add_argument(
        '--connect-timeout',
        type=float,
        default=30.0,
        metavar='SECONDS',
        help='keep retrying the connection this long (a server still starting)',
    )
    p.add_argument('--json', metavar='FILE', help='write what was received as JSON')
    args = p.parse_args(argv)
    deadline = time.monotonic() + args.connect_timeout
    while True:
        try:
            seen = asyncio.run(
                watch(
                    args.url,
                    args.seconds,
                    set(args.topics) if args.topics else None,
                    args.disconnect_after,
                    args.until_count,
                )
            )
            break
        except OSError as err:  # refused: not listening yet
            if time.monotonic() > deadline:
                print(f'error: cannot connect to {args.url}: {err}', file=sys.stderr)
                return 1
            time.sleep(0.2)
    out = asdict(seen)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(out, f)
    print(
        f'{args.url}: subprotocol {seen.subprotocol}, {len(seen.topics)} channels, '
        f'{sum(t.count for t in seen.topics.values())} messages in {seen.wall_s:.1f} s '
        f'({time.process_time():.2f} s CPU)'
    )
    for name, t in sorted(seen.topics.items()):
        span = (
            f'{t.first_ns * 1e-9:.3f}..{t.last_ns * 1e-9:.3f} s'
            if t.first_ns is not None and t.last_ns is not None
            else '-'
        )
        print(
            f'  {t.count:6d}  {name}  ({t.schema_name}, {t.encoding}; log time {span}'
            + (f'; {t.errors} undecodable' if t.errors else '')
            + ')'
        )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
