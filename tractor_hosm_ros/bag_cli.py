"""``tractor-hosm bag info|recover``: look into a bag, rescue a killed recorder's bag."""

from __future__ import annotations

import argparse
import sys

EXIT_OK, EXIT_FAILED = 0, 1


def cmd_info(args: argparse.Namespace) -> int:
    from .bag_io import info

    meta = info(args.bag)
    print(f'{meta["path"]}: {meta["message_count"]} messages, '
          f'{meta["duration_s"]:.3f} s from t = {meta["start_ns"] * 1e-9:.3f} s')
    width = max(len(t) for t in meta['topics']) if meta['topics'] else 0
    for topic, t in sorted(meta['topics'].items()):
        qos = t['qos'][0] if t['qos'] else None
        offered = (f'{qos.reliability.name.lower()}, {qos.durability.name.lower()}'
                   if qos is not None else 'no QoS recorded')
        print(f'  {topic:<{width}}  {t["count"]:8d}  {t["type"]}  ({offered})')
    return EXIT_OK


def cmd_recover(args: argparse.Namespace) -> int:
    from .bag_io import read_partial, recover

    _, status = read_partial(args.src)
    counts = recover(args.src, args.dst)
    print(f'{args.src}: {"complete" if status["complete"] else "cut off"}'
          f'{" (" + status["error"] + ")" if status["error"] else ""}; '
          f'wrote {sum(counts.values())} messages on {len(counts)} topics to {args.dst}')
    for topic, n in sorted(counts.items()):
        print(f'  {n:8d}  {topic}')
    return EXIT_OK


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest='bag_command', required=True, metavar='ACTION')
    i = sub.add_parser('info', help='topics, types, counts, QoS and time span of a bag',
                       description='Print what a rosbag2 bag (directory or .mcap) holds.')
    i.add_argument('bag', help='bag directory or its .mcap file')
    i.set_defaults(func=cmd_info)
    r = sub.add_parser('recover', help='rescue what a killed recorder flushed',
                       description='Read a bag whose recorder was killed (no metadata.yaml, '
                                   'no MCAP summary) up to its last complete record and '
                                   'write it as a new, complete bag.')
    r.add_argument('src', help='the incomplete bag directory (or its .mcap file)')
    r.add_argument('dst', help='new bag directory to write (must not exist)')
    r.set_defaults(func=cmd_recover)


if __name__ == '__main__':
    from .cli import main

    sys.exit(main(['bag', *sys.argv[1:]]))
