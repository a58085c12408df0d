"""``tractor-hosm bag info|check|recover|play``: look into a bag, verify its CRCs, rescue a
killed recorder's bag, play it back (onto ROS topics, or live to Foxglove)."""

from __future__ import annotations

import argparse

from ..core.errors import ExitCode

HELP = 'inspect, check, recover or play a recorded bag'
DESCRIPTION = 'Work with rosbag2 bags written by recorder_node (MCAP storage).'


def cmd_info(args: argparse.Namespace) -> int:
    from ..bag.io import info

    meta = info(args.bag)
    print(
        f'{meta["path"]}: {meta["message_count"]} messages, '
        f'{meta["duration_s"]:.3f} s from t = {meta["start_ns"] * 1e-9:.3f} s; '
        f'{meta["size_bytes"] / 1e6:.1f} MB in {meta["chunks"]} {meta["compression"]} '
        f'chunks (profile {meta["profile"]!r})'
    )
    width = max(len(t) for t in meta['topics']) if meta['topics'] else 0
    for topic, t in sorted(meta['topics'].items()):
        qos = t['qos'][0] if t['qos'] else None
        offered = (
            f'{qos.get("reliability")}, {qos.get("durability")}'
            if qos is not None
            else 'no QoS recorded'
        )
        print(f'  {topic:<{width}}  {t["count"]:8d}  {t["type"]}  ({offered})')
    print('CRCs are checked by: tractor-hosm bag check ' + str(meta['path']))
    return ExitCode.OK


def cmd_check(args: argparse.Namespace) -> int:
    from ..bag.check import describe
    from ..bag.io import check

    result = check(args.bag)
    for line in describe(result):
        print(line)
    if result.ok:
        print('OK: every CRC holds')
        return ExitCode.OK
    print(
        f'FAILED: {len(result.bad_chunks)} bad chunks'
        + ('' if result.complete else '; file incomplete')
        + f' (tractor-hosm bag recover {args.bag} NEW_BAG keeps the good chunks)'
    )
    return ExitCode.FAILED


def cmd_recover(args: argparse.Namespace) -> int:
    from ..bag.io import recover

    out = recover(args.src, args.dst, compression=args.compression)
    counts, status = out['counts'], out['status']
    state = 'complete' if status['complete'] else 'cut off'
    print(
        f'{args.src}: {state}{" (" + status["error"] + ")" if status["error"] else ""}; '
        f'kept {status["chunks"] - status["dropped_chunks"]} of {status["chunks"]} chunks, '
        f'dropped {status["dropped_chunks"]} whose CRC failed'
        + (
            f' and {status["dropped_messages"]} messages of channels defined in them'
            if status['dropped_messages']
            else ''
        )
    )
    first = status['first_bad_chunk']
    if first is not None:
        print(
            f'  first bad chunk: #{first.index} at byte {first.offset} '
            f'(log time {first.start_ns * 1e-9:.3f}-{first.end_ns * 1e-9:.3f} s)'
        )
    print(f'wrote {sum(counts.values())} messages on {len(counts)} topics to {args.dst}')
    for topic, n in sorted(counts.items()):
        print(f'  {n:8d}  {topic}')
    return ExitCode.OK


def cmd_play(args: argparse.Namespace) -> int:
    if not args.foxglove:
        return _replay_onto_ros(args)
    from ..bag.foxglove import (
        FoxgloveView,
        SubscriptionWatch,
        foxglove_address,
        foxglove_view_note,
        play_bag,
        summary_lines,
    )
    from ..bag.io import bag_dir

    bag_dir(args.bag)  # a missing or unclosed bag: one line, before the server starts
    host, port = foxglove_address(args.foxglove_host, args.foxglove_port)
    watch = SubscriptionWatch()
    view = FoxgloveView(host, port, listener=watch)
    try:
        print(
            '\n'.join(foxglove_view_note(host, view.port)).replace(
                'on the simulated clock', "on the bag's clock"
            ),
            flush=True,
        )
        stats = play_bag(
            args.bag,
            view,
            rate=args.rate,
            wait_client=not args.no_wait,
            progress=lambda line: print(line, flush=True),
            watch=watch,
        )
    finally:
        view.close()
    print(f"played {args.bag} to Foxglove (sent of the bag's messages per topic):")
    print('\n'.join(summary_lines(stats)))
    return ExitCode.OK


def _replay_onto_ros(args: argparse.Namespace) -> int:
    """The bag onto ROS topics: replay_node, with /clock from the bag."""
    import subprocess
    import sys

    from ..bag.io import bag_dir

    if args.foxglove_port is not None or args.foxglove_host is not None or args.no_wait:
        from ..core.errors import ConfigError

        raise ConfigError('--foxglove-port/--foxglove-host/--no-wait: need --foxglove')
    bag_dir(args.bag)
    cmd = [
        sys.executable,
        '-m',
        'tractor_hosm_ros.nodes.replay_node',
        '--ros-args',
        '-p',
        f'bag_path:={args.bag}',
        '-p',
        f'rate_factor:={args.rate}',
    ]
    return subprocess.call(cmd)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..bag.writer import COMPRESSIONS
    from .args import add_foxglove_options, positive_float

    sub = p.add_subparsers(dest='bag_command', required=True, metavar='ACTION')
    i = sub.add_parser(
        'info',
        help='topics, types, counts, QoS, size and time span of a bag',
        description='Print what a complete rosbag2 bag (directory or .mcap) '
        'holds, from its MCAP summary.',
    )
    i.add_argument('bag', help='bag directory or its .mcap file')
    i.set_defaults(func=cmd_info)
    c = sub.add_parser(
        'check',
        help='verify every chunk, data-section and summary CRC',
        description="Read every record of the bag's .mcap file (complete or "
        'cut off by a killed recorder), decompress every chunk and '
        'check its CRC, the data-section CRC and the summary CRC. '
        'Names the first bad chunk; exit status 1 if any CRC fails '
        'or the file is incomplete.',
    )
    c.add_argument('bag', help='bag directory or its .mcap file')
    c.set_defaults(func=cmd_check)
    r = sub.add_parser(
        'recover',
        help='rescue what a killed recorder flushed',
        description='Read a bag up to its last complete record (a killed '
        'recorder leaves no metadata.yaml and no MCAP summary), '
        'keep only chunks whose CRC holds, say how many were '
        'dropped, and write the rest as a new, complete bag.',
    )
    r.add_argument('src', help='the incomplete bag directory (or its .mcap file)')
    r.add_argument('dst', help='new bag directory to write (must not exist)')
    r.add_argument(
        '--compression',
        choices=COMPRESSIONS,
        default=None,
        help='chunk compression of the new bag (default: that of the source)',
    )
    r.set_defaults(func=cmd_recover)
    pl = sub.add_parser(
        'play',
        help='play a bag onto ROS topics, or live to Foxglove',
        description='Play a complete bag in log-time order at --rate times '
        'real time. Without --foxglove onto ROS topics with '
        '/clock from the bag (replay_node, doc/recording.md); with '
        '--foxglove to a Foxglove WebSocket server (no ROS '
        'needed): it waits for a client, then streams every topic '
        "on the bag's clock, each per-tick topic at most 50 "
        'messages per wall second (doc/foxglove.md).',
    )
    pl.add_argument('bag', help='bag directory or its .mcap file')
    pl.add_argument(
        '--rate',
        type=positive_float,
        default=1.0,
        metavar='X',
        help='bag seconds per wall second (default 1)',
    )
    pl.add_argument(
        '--no-wait',
        action='store_true',
        help='--foxglove: start at once, without waiting for a client',
    )
    add_foxglove_options(pl, 'the bag')
    pl.set_defaults(func=cmd_play)
