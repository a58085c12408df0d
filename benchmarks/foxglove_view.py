"""What a live Foxglove view costs the lockstep: real-time factor with and without it.

Runs ``tractor-hosm launch --duration D --json ...`` in pairs, one run without a view and
one with ``--foxglove`` and a client that subscribes to every channel at once (the headless
client of ``tractor_hosm_ros.bag.foxglove_client``, in its own process, decoding every
payload), alternating which of the two goes first, on a fresh DDS domain each. The real-time
factor is the launcher's own (simulated seconds over wall seconds from the first tick). Prints
a Markdown table of every run, the medians and the ratio.

    python benchmarks/foxglove_view.py --pairs 5 --duration 5

A measurement, not a test: the machine's load moves each figure by several per cent, which is
why the runs are interleaved and the medians compared.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time

import tractor_hosm_ros


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _env(domain: int) -> dict[str, str]:
    return {
        **os.environ,
        'ROS_DOMAIN_ID': str(domain),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'PYTHONUNBUFFERED': '1',
    }


GRAPH = ('sim_node', 'steer_node', 'reference_node', 'estimator_node', 'controller_node')
_TICK_S = os.sysconf('SC_CLK_TCK')


def _graph_cpu(domain: int, seen: dict[int, tuple[str, float]]) -> None:
    """Update ``seen`` (pid -> (node, CPU seconds so far)) from /proc for the graph's nodes on
    ``domain``: their CPU time is read until they exit."""
    marker = f'ROS_DOMAIN_ID={domain}'.encode()
    for d in os.scandir('/proc'):
        if not d.name.isdigit():
            continue
        try:
            with open(f'/proc/{d.name}/cmdline', 'rb') as f:
                cmd = f.read().decode(errors='replace')
            node = next(
                (n for n in GRAPH + ('foxglove_node',) if f'nodes.{n}' in cmd),
                'launcher' if 'cli.main\0launch' in cmd else None,
            )
            if node is None:
                continue
            with open(f'/proc/{d.name}/environ', 'rb') as f:
                if marker not in f.read().split(b'\0'):
                    continue
            with open(f'/proc/{d.name}/stat', encoding='ascii') as f:
                fields = f.read().rsplit(')', 1)[1].split()
            seen[int(d.name)] = (node, (int(fields[11]) + int(fields[12])) / _TICK_S)
        except OSError:
            continue


def run_once(duration: float, foxglove: bool, domain: int, work: str) -> dict[str, float]:
    """One launch; its real-time factor and, with the view, what the client received."""
    summary = os.path.join(work, f'run_{domain}.json')
    cmd = [
        sys.executable,
        '-m',
        'tractor_hosm_ros.cli.main',
        'launch',
        '--duration',
        str(duration),
        '--json',
        summary,
        '--log-dir',
        os.path.join(work, f'logs_{domain}'),
    ]
    client = None
    seen_path = os.path.join(work, f'seen_{domain}.json')
    if foxglove:
        port = _free_port()
        cmd += ['--foxglove', '--foxglove-port', str(port)]
        client = subprocess.Popen(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.bag.foxglove_client',
                f'ws://127.0.0.1:{port}',
                '--seconds',
                '3600',
                '--connect-timeout',
                '120',
                '--json',
                seen_path,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    proc = subprocess.Popen(
        cmd, env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    cpu: dict[int, tuple[str, float]] = {}
    while proc.poll() is None:
        _graph_cpu(domain, cpu)
        time.sleep(0.1)
    stdout, stderr = proc.communicate()
    out = subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)
    if client is not None:
        client.wait(timeout=120)
    if out.returncode != 0:
        raise SystemExit(f'launch failed ({out.returncode}):\n{out.stdout}\n{out.stderr}')
    with open(summary, encoding='utf-8') as f:
        m = json.load(f)
    result = {
        'rtf': float(m['real_time_factor']),
        'wall_s': float(m['wall_time_s']),
        'graph_cpu_s': sum(c for n, c in cpu.values() if n in GRAPH),
        'launcher_cpu_s': sum(c for n, c in cpu.values() if n == 'launcher'),
    }
    if client is not None:
        with open(seen_path, encoding='utf-8') as f:
            seen = json.load(f)
        result['messages'] = sum(t['count'] for t in seen['topics'].values())
        result['channels'] = len(seen['topics'])
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--pairs', type=int, default=5, help='runs with and without (default 5)')
    p.add_argument(
        '--duration', type=float, default=5.0, help='simulated seconds per run (default 5)'
    )
    p.add_argument('--domain', type=int, default=130, help='first ROS_DOMAIN_ID to use')
    p.add_argument('--json', help='write the results here')
    args = p.parse_args()
    load = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix='foxglove_bench_') as work:
        for i in range(args.pairs):
            order = (False, True) if i % 2 == 0 else (True, False)
            for foxglove in order:
                domain = args.domain + len(rows)
                r = run_once(args.duration, foxglove, domain, work)
                r['foxglove'] = foxglove
                rows.append(r)
                print(
                    f'pair {i + 1}: {"with" if foxglove else "without"} view: real-time '
                    f'factor {r["rtf"]:.3f}, graph CPU {r["graph_cpu_s"]:.1f} s, launcher '
                    f'CPU {r["launcher_cpu_s"]:.1f} s',
                    file=sys.stderr,
                    flush=True,
                )
    without = [r['rtf'] for r in rows if not r['foxglove']]
    with_view = [r['rtf'] for r in rows if r['foxglove']]
    pairs = [(rows[2 * i], rows[2 * i + 1]) for i in range(args.pairs)]
    ratios = [
        (b if b['foxglove'] else a)['rtf'] / (a if b['foxglove'] else b)['rtf'] for a, b in pairs
    ]
    med_without, med_with = statistics.median(without), statistics.median(with_view)
    print(
        f'Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
        f'CPython {platform.python_version()}, tractor_hosm_ros from '
        f'{os.path.dirname(tractor_hosm_ros.__file__)}; 1-minute load average {load:.1f} at '
        f'the start; {time.strftime("%Y-%m-%d")}.\n'
    )
    print(
        '| pair | real-time factor without view | with view + client | ratio | CPU of the '
        'five graph nodes without / with (s) | launcher CPU without / with (s), the bridge '
        'runs there | messages received (channels) |'
    )
    print('|---|---|---|---|---|---|---|')
    for i, (a, b) in enumerate(pairs):
        off, on = (a, b) if b['foxglove'] else (b, a)
        print(
            f'| {i + 1} | {off["rtf"]:.3f} | {on["rtf"]:.3f} | {on["rtf"] / off["rtf"]:.3f} '
            f'| {off["graph_cpu_s"]:.1f} / {on["graph_cpu_s"]:.1f} '
            f'| {off["launcher_cpu_s"]:.1f} / {on["launcher_cpu_s"]:.1f} '
            f'| {on.get("messages", 0)} ({on.get("channels", 0)}) |'
        )
    cpu_off = statistics.median(r['graph_cpu_s'] for r in rows if not r['foxglove'])
    cpu_on = statistics.median(r['graph_cpu_s'] for r in rows if r['foxglove'])
    print(
        f'| median | {med_without:.3f} | {med_with:.3f} | {med_with / med_without:.3f} '
        f'(median of the pair ratios {statistics.median(ratios):.3f}) '
        f'| {cpu_off:.1f} / {cpu_on:.1f} ({cpu_on / cpu_off:.3f}) | | |'
    )
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(
                {
                    'rows': rows,
                    'median_without': med_without,
                    'median_with': med_with,
                    'ratios': ratios,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
