#!/usr/bin/env python3
"""Start-up of the ROS graph: launch to first tick, with and without recording.

Usage::

    python benchmarks/startup.py                       # this environment's tractor-hosm
    python benchmarks/startup.py --vs OTHER/bin/tractor-hosm --vs-label OLD
    python benchmarks/startup.py --runs 5 --duration 0.2 --domains 150-229 --json out/startup.json

Each run is ``tractor-hosm launch --duration D`` (the paper graph, HOSM law, lockstep), with
``--record DIR`` or without, on a ROS_DOMAIN_ID of its own (one of ``--domains`` that no
process uses: no UDP port of its range is bound, by whoever's process)
and localhost-only discovery. The start-up is the wall time from starting the command to the
console's ``running: first tick`` line, as a user sees it: Python and rclpy in every
process, DDS discovery, the launcher's wait for its observers and sim_node's settle time.
Every run must then complete (exit status 0); a failed run is reported, not counted.

The runs of every variant are interleaved (this tree unrecorded, recorded, then the other
command's), so drift in the machine's load falls on all of them alike. The table gives the
median and the maximum of each variant over ``--runs`` runs, and the load average before and
after. Measured, never asserted: this is not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

import tractor_hosm_ros
from tractor_hosm_ros.launcher.waiting import wait_until
from tractor_hosm_ros.ros.domains import domains_bound

FIRST_TICK = re.compile(r'^running: first tick ')


@dataclass
class Variant:
    """One command and recording choice, and what its runs measured."""

    label: str
    command: list[str]
    record: bool
    start_s: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)


class Domains:
    """Hands out ROS domain IDs from a range, each one unused when it is handed out: no UDP
    port of its range is bound (by any process of the machine, whoever started it)."""

    def __init__(self, first: int, last: int) -> None:
        self.ids = list(range(first, last + 1))
        self.i = 0

    def next(self) -> int:
        for _ in range(len(self.ids)):
            d = self.ids[self.i % len(self.ids)]
            self.i += 1
            if d not in domains_bound():
                return d
        raise SystemExit(f'error: every ROS domain of {self.ids[0]}-{self.ids[-1]} is in use')


def start_up_s(
    command: list[str], args: list[str], domain: int, timeout_s: float, log: pathlib.Path
) -> float:
    """Wall time from starting ``command launch ARGS`` to its first-tick line (s).

    Raises
    ------
    RuntimeError
        The run printed no first-tick line or did not end with status 0 (its output is in
        ``log``).
    """
    env = {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'PYTHONUNBUFFERED': '1',
    }
    lines: list[str] = []
    seen: list[float] = []
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [*command, 'launch', *args],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if not seen and FIRST_TICK.match(line):
                seen.append(time.monotonic())
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        wait_until(lambda: bool(seen) or proc.poll() is not None, timeout_s)
        code = proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait()
        reader.join(timeout=10.0)
        log.write_text(''.join(lines), encoding='utf-8')
    if not seen or code != 0:
        raise RuntimeError(
            f'exit status {code}, first tick {"seen" if seen else "not seen"} (output: {log})'
        )
    return seen[0] - t0


def _load() -> str:
    return ' '.join(f'{x:.1f}' for x in os.getloadavg())


def table(variants: list[Variant], labels: list[str]) -> list[str]:
    """Markdown rows: one per recording choice, median and max per command side by side."""
    head = (
        '| start-up, launch to first tick | '
        + ' | '.join(f'{label}: median s | {label}: max s' for label in labels)
        + ' |'
    )
    rows = [head, '|---|' + '---:|---:|' * len(labels)]
    for record in (False, True):
        cells = []
        for label in labels:
            v = next(v for v in variants if v.label == label and v.record == record)
            if v.start_s:
                cells += [f'{statistics.median(v.start_s):.1f}', f'{max(v.start_s):.1f}']
            else:
                cells += ['failed', 'failed']
            if v.failures:
                cells[-1] += f' ({len(v.failures)} failed)'
        name = 'recorded (`--record DIR`)' if record else 'unrecorded'
        rows.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument('--runs', type=int, default=5, help='runs of each variant (default 5)')
    p.add_argument(
        '--duration', type=float, default=0.2, help='simulated seconds of each run (default 0.2)'
    )
    p.add_argument('--label', default='this tree', help='name of this environment')
    p.add_argument(
        '--vs',
        metavar='TRACTOR_HOSM',
        help="another tractor-hosm executable (another commit's environment)",
    )
    p.add_argument('--vs-label', default='other', help="name of the --vs command's version")
    p.add_argument(
        '--domains',
        default='150-229',
        metavar='FIRST-LAST',
        help='ROS domain IDs to use (default 150-229)',
    )
    p.add_argument(
        '--timeout',
        type=float,
        default=300.0,
        help='wall seconds before a run counts as hung (default 300)',
    )
    p.add_argument('--json', type=pathlib.Path, help='also write the results to this file')
    args = p.parse_args(argv)
    if args.runs < 1 or args.duration <= 0.0:
        p.error('--runs must be >= 1 and --duration > 0')
    m = re.fullmatch(r'(\d+)-(\d+)', args.domains)
    if not m or not 0 <= int(m.group(1)) <= int(m.group(2)) <= 232:
        p.error(f'--domains: FIRST-LAST within 0-232, got {args.domains!r}')
    domains = Domains(int(m.group(1)), int(m.group(2)))
    commands = [(args.label, [sys.executable, '-m', 'tractor_hosm_ros.cli.main'])]
    if args.vs:
        if shutil.which(args.vs) is None:
            p.error(f'--vs {args.vs}: not an executable')
        commands.append((args.vs_label, [args.vs]))
    variants = [Variant(label, cmd, record) for label, cmd in commands for record in (False, True)]
    work = pathlib.Path(tempfile.mkdtemp(prefix='startup_bench_'))
    load_before = _load()
    print(
        f'tractor_hosm_ros of this environment: {pathlib.Path(tractor_hosm_ros.__file__).parent}'
        f'\n{args.runs} runs of each of {len(variants)} variants, --duration '
        f'{args.duration:g}; {os.cpu_count()} cores, load average {load_before}; outputs in '
        f'{work}',
        flush=True,
    )
    for i in range(args.runs):
        for v in variants:
            name = f'{re.sub(r"[^A-Za-z0-9]+", "_", v.label)}_{"rec" if v.record else "plain"}_{i}'
            run_args = ['--duration', f'{args.duration:g}', '--log-dir', str(work / name)]
            if v.record:
                run_args += ['--record', str(work / f'{name}.bag')]
            domain = domains.next()
            try:
                s = start_up_s(v.command, run_args, domain, args.timeout, work / f'{name}.out')
                v.start_s.append(s)
                print(
                    f'  run {i + 1}/{args.runs} {v.label}, '
                    f'{"recorded" if v.record else "unrecorded"}: first tick {s:.1f} s after '
                    f'the launch (domain {domain})',
                    flush=True,
                )
            except (RuntimeError, subprocess.TimeoutExpired) as err:
                v.failures.append(str(err))
                print(
                    f'  run {i + 1}/{args.runs} {v.label}, '
                    f'{"recorded" if v.record else "unrecorded"}: failed: {err}',
                    flush=True,
                )
    rows = table(variants, [label for label, _ in commands])
    print(f'\nload average before {load_before}, after {_load()} (1, 5, 15 min)')
    print('\n'.join(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps(
                {
                    'duration_s': args.duration,
                    'runs': args.runs,
                    'load_before': load_before,
                    'load_after': _load(),
                    'variants': [
                        {
                            'label': v.label,
                            'record': v.record,
                            'start_up_s': v.start_s,
                            'failures': v.failures,
                        }
                        for v in variants
                    ],
                },
                indent=1,
            )
        )
    return 0 if not any(v.failures for v in variants) else 1


if __name__ == '__main__':
    raise SystemExit(main())
