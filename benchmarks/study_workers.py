"""Cost of ``tractor-hosm study`` on Dask workers: 1 against 2 local workers, time per run, and
the projection of the full grid (1000 plants × 60 do-no-harm variants × 5 laws) on 10 and 100
workers.

1. Speedup: the same small study (transport_40kmh, rtk_ins sensors, typical actuators, the five
   laws, ``--plants P --chunk C``) with ``--workers 1`` and ``--workers 2`` in turn, A B A B,
   each in a fresh cells folder (nothing reused), wall time of the whole command.
2. Time per run: one study with one task per law (``--chunk`` = the plants); each cell's
   CPU time (its tasks' worker CPU time over the batch, from the JSON: on a shared machine the
   wall time counts the other jobs too) over its runs and over the simulated seconds, per law.
3. Projection: every law's runs of the full grid (1000 plants × 60 variants; the variants' mean
   duration from the shipped scenarios: 31 s) at its measured cost per simulated second, on N
   workers at the parallel efficiency measured in 1.

    python benchmarks/study_workers.py --doc doc/cluster.md

Prints the block (Markdown) and, with ``--doc``, writes it between the markers
``<!-- cluster-measured:begin -->`` and ``<!-- cluster-measured:end -->``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

from tractor_hosm_ros.analysis.study import write_table
from tractor_hosm_ros.core.resources import config_path, scenario_path
from tractor_hosm_ros.core.scenarios import load_scenario_config, read_scenario

BEGIN, END = '<!-- cluster-measured:begin -->', '<!-- cluster-measured:end -->'
LAWS = 'none,pi,hosm,sampled,predictive'
BASE = (
    '--scenario',
    'transport_40kmh',
    '--sensors',
    'rtk_ins',
    '--actuators',
    'typical',
    '--controller',
    LAWS,
    '--seeds',
    '1',
    '--no-png',
    '--quiet',
)
DO_NO_HARM_VARIANTS = 60
"""7 scenarios × 3 sensor × 4 actuator presets, the paper family's three as one: 5 × 12."""


def study(workers: int, cells: pathlib.Path, json_path: pathlib.Path, *args: str) -> float:
    """Wall time (s) of one ``tractor-hosm study`` process."""
    cmd = [
        sys.executable,
        '-m',
        'tractor_hosm_ros.cli.main',
        'study',
        *BASE,
        *args,
        '--workers',
        str(workers),
        '--cells',
        str(cells),
        '--json',
        str(json_path),
        '--markdown',
        str(json_path.with_suffix('.md')),
    ]
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def mean_variant_duration_s() -> float:
    """Mean scenario duration of the do-no-harm variants (the paper family counted once)."""
    names = ('latency_stress', 'mu_drop', 'paper', 'side_slope_wet', 'transport_40kmh')
    base = config_path('double_step.yaml')
    return statistics.mean(
        load_scenario_config(read_scenario(scenario_path(n)), base).scenario.duration_s
        for n in names
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--plants', type=int, default=4, help='plants of the speedup study')
    ap.add_argument('--chunk', type=int, default=2, help='runs per task of the speedup study')
    ap.add_argument('--pairs', type=int, default=2, help='A B pairs of the speedup study')
    ap.add_argument(
        '--duration',
        type=float,
        default=5.0,
        help='simulated seconds of the speedup study (default 5)',
    )
    ap.add_argument(
        '--cost-plants',
        type=int,
        default=10,
        help='plants of the time-per-run study (one task per law)',
    )
    ap.add_argument('--doc', default=None, help='Markdown file to write the block into')
    args = ap.parse_args(argv)
    small = (
        '--plants',
        str(args.plants),
        '--chunk',
        str(args.chunk),
        '--set',
        f'scenario.duration_s={args.duration:g}',
    )
    with tempfile.TemporaryDirectory() as tmp:
        root = pathlib.Path(tmp)
        times: dict[int, list[float]] = {1: [], 2: []}
        for k in range(args.pairs):
            for w in (1, 2):
                times[w].append(study(w, root / f'c{w}_{k}', root / f's{w}_{k}.json', *small))
                print(f'pair {k + 1}: {w} worker(s) {times[w][-1]:.1f} s', file=sys.stderr)
        ratios = [a / b for a, b in zip(times[1], times[2])]
        speedup = statistics.median(ratios)
        load = os.getloadavg()
        cost_json = root / 'cost.json'
        cost_wall = study(
            2,
            root / 'cost_cells',
            cost_json,
            '--plants',
            str(args.cost_plants),
            '--chunk',
            str(args.cost_plants),
        )
        doc = json.loads(cost_json.read_text())
    duration = doc['scenarios'][next(iter(doc['scenarios']))]['config']['scenario']['duration_s']
    per_run = {c['controller']: c['cpu_time_s'] / c['seeds'] for c in doc['cells']}
    per_sim_s = {m: t / duration for m, t in per_run.items()}
    mean_s = mean_variant_duration_s()
    runs_per_law = 1000 * DO_NO_HARM_VARIANTS
    total_cpu_s = sum(runs_per_law * mean_s * c for c in per_sim_s.values())
    efficiency = min(1.0, speedup / 2.0)  # above 1 is the machine's noise, not a gain
    n_runs = runs_per_law * len(per_sim_s)
    small_runs = args.plants * 5
    lines = [
        f'Measured on this machine ({os.cpu_count()} cores, shared: load average '
        f'{load[0]:.1f} during the measurement; CPython {platform.python_version()}) by '
        '`python benchmarks/study_workers.py --doc doc/cluster.md`.',
        '',
        f'**1 against 2 local workers**: `tractor-hosm study --scenario transport_40kmh '
        f'--sensors rtk_ins --actuators typical --controller {LAWS} --plants {args.plants} '
        f'--seeds 1 --chunk {args.chunk} --set scenario.duration_s={args.duration:g} '
        f'--workers N` ({small_runs} runs of {args.duration:g} s in '
        f'{5 * -(-args.plants // args.chunk)} tasks), each run in a fresh cells folder, '
        f'{args.pairs} pairs in turn:',
        '',
        '| workers | wall time, each run (s) | median (s) |',
        '|---|---|---|',
        *(
            f'| {w} | {", ".join(f"{t:.1f}" for t in ts)} | {statistics.median(ts):.1f} |'
            for w, ts in times.items()
        ),
        '',
        f'Speedup 2 workers over 1: {speedup:.2f} (median of the pairs: '
        f'{", ".join(f"{r:.2f}" for r in ratios)}); the wall time includes starting the '
        'LocalCluster (a few seconds). The other jobs of the shared machine load it unevenly, '
        'so single pairs scatter widely; the projection takes the efficiency as '
        f'{efficiency:.0%} (the measured speedup over 2, at most 100 %).',
        '',
        f'**Time per run** (one task of {args.cost_plants} runs per law; CPU time of the task '
        f'over its runs; {cost_wall:.0f} s wall time on 2 workers):',
        '',
        '| law | period | s per run of 15 s | s per simulated second per run |',
        '|---|---|---|---|',
        *(
            f'| {c["controller"]} | {c["period_s"] * 1e3:g} ms | {per_run[c["controller"]]:.3f} | '
            f'{per_sim_s[c["controller"]]:.4f} |'
            for c in doc['cells']
        ),
        '',
        f'**The full grid**: 1000 plants × {DO_NO_HARM_VARIANTS} do-no-harm variants × 5 laws '
        f"= {n_runs} runs of {mean_s:.0f} s on average (the variants' scenarios), at the "
        f'costs above: {total_cpu_s / 3600:.1f} core-hours of this machine. At the measured '
        f'parallel efficiency ({efficiency:.0%}):',
        '',
        '| workers (one core each) | projected wall time |',
        '|---|---|',
        *(f'| {n} | {total_cpu_s / (n * efficiency) / 3600:.2f} h |' for n in (10, 100)),
        '',
        "A projection from this machine's per-core cost, not a measurement on 10 or 100 "
        'machines: a faster core, or the compiled engine, divides it. The grid is '
        f'{n_runs // 50} tasks of 50 runs (the default chunk), enough to keep 100 workers busy; '
        f'the cost per run was measured at {args.cost_plants} runs per task.',
    ]
    block = '\n'.join(lines)
    print(block)
    if args.doc:
        write_table(args.doc, block, BEGIN, END)
        print(f'written: {args.doc}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
