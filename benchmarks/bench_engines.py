"""How fast the closed loop runs: the compiled kernels against a C loop and against an older
checkout of the package, measured side by side in one run on one machine.

Figures (each the fastest of ``--repeat`` interleaved rounds, so a drift of the machine's
load hits every contender alike):

- ``paper``: the paper run (hosm, 1 ms, 35 s), the loop only (no CSV, no process start):
  the kernels (this package), the same loop in C (``paper_loop.c``, built here with
  ``cc -O2``), and ``--base-python`` (the package of an older commit) if given;
- ``predictive``: the by-wire default (predictive, 10 ms, rtk sensors) on side_slope_wet;
- ``montecarlo``: ``--samples`` plants of the paper run (``simulate_batch``);
- ``growth``: the single run at 35, 350 and 3500 s simulated, with and without the CSV, time
  and peak memory (each in its own process);
- ``batch``: the batch at N = 10 … 10 000 plants, cost per plant-tick.

Usage::

    python benchmarks/bench_engines.py [--base-python OTHER/bin/python] [--only paper,...]
    python benchmarks/bench_engines.py --dump constants.npz   # input of jax_paper_loop.py
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from tractor_hosm_ros.core import engine
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import n_ticks

HERE = os.path.dirname(os.path.abspath(__file__))
PAPER = {'controller.mode': 'hosm', 'controller.period_s': 0.001}
# The by-wire default: its parameter file on the wet side slope.
PREDICTIVE = ('by_wire.yaml', 'side_slope_wet')

# Run in a fresh interpreter (this one or the older package's): prints one JSON line.
SNIPPET = r"""
import json, sys, time
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import simulate
what, arg = sys.argv[1], json.loads(sys.argv[2])
if what == 'single':
    if arg.get('scenario'):
        from tractor_hosm_ros.core.scenarios import resolve
        cfg = resolve(arg['config'], arg['scenario'], arg['set']).cfg
    else:
        cfg = with_overrides(load_config(config_path(arg['config'])), arg['set'])
    kw = {'engine': arg['engine']} if arg.get('engine') else {}
    if arg.get('engine'):
        from tractor_hosm_ros.core.engine import warm_up
        warm_up(announce=False)
    best = float('inf')
    for _ in range(arg['repeat']):
        r = simulate(cfg, **kw)
        best = min(best, r.wall_time_s)
    print(json.dumps({'loop_s': best, 'rms_e_y': r.metrics['rms_e_y_mps'],
                      'rms_e_z': r.metrics['rms_e_z_rps']}))
elif what == 'batch':
    from tractor_hosm_ros.core.montecarlo import draw_factors, simulate_batch
    cfg = with_overrides(load_config(config_path(arg['config'])), arg['set'])
    if arg.get('engine'):
        from tractor_hosm_ros.core.engine import warm_up
        warm_up(announce=False)
    f = draw_factors(arg['n'], 0.10, 0)
    kw = {'engine': arg['engine']} if arg.get('engine') else {}
    t = time.perf_counter()
    r = simulate_batch(cfg, f, **kw)
    print(json.dumps({'wall_s': time.perf_counter() - t,
                      'median_rms_e_y': float(sorted(r.metrics['rms_e_y_mps'])[arg['n'] // 2])}))
"""


def child(python: str, what: str, arg: dict) -> dict:
    # From a neutral folder: ``-c`` puts the working directory first on sys.path, and each
    # interpreter must import its own installed package.
    out = subprocess.run(
        [python, '-c', SNIPPET, what, json.dumps(arg)],
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),
    )
    if out.returncode:
        raise SystemExit(f'{python} {what} failed:\n{out.stderr[-2000:]}')
    return json.loads(out.stdout.strip().splitlines()[-1])


def paper_cfg():
    return with_overrides(load_config(config_path('double_step.yaml')), PAPER)


def c_input(path: str) -> dict:
    """The C loop's input from the package's records (the same constants as the kernels)."""
    cfg = paper_cfg()
    one = engine._Run(cfg, engine.K, None, None, engine.NO_BOUNDS)
    total = n_ticks(cfg)
    road = one.inputs.block(0, total)[2]
    parts = {
        'plant': one.plants[0],
        'nominal': one.nom,
        'reference': one.q,
        'law': one.law,
        'run': one.run,
        'road': road,
    }
    with open(path, 'w') as fh:
        for key in ('plant', 'nominal', 'reference', 'law', 'run'):
            fh.write(f'{len(parts[key])} ' + ' '.join(repr(float(v)) for v in parts[key]) + '\n')
        fh.write(f'{total}\n')
        fh.write('\n'.join(repr(float(v)) for v in road) + '\n')
    return parts


def build_c(folder: str) -> str | None:
    exe = os.path.join(folder, 'paper_loop')
    try:
        subprocess.run(
            ['cc', '-O2', '-o', exe, os.path.join(HERE, 'paper_loop.c'), '-lm'],
            check=True,
            capture_output=True,
        )
    except (OSError, subprocess.CalledProcessError) as err:
        print(f'no C compiler ({err}); the C loop is skipped', file=sys.stderr)
        return None
    return exe


def bench_paper(args, tmp: str) -> dict:
    inp = os.path.join(tmp, 'paper.txt')
    c_input(inp)
    exe = build_c(tmp)
    arg = {'config': 'double_step.yaml', 'set': PAPER, 'repeat': 3}
    res: dict = {'c_s': [], 'kernels_s': [], 'base_s': []}
    for _ in range(args.repeat):
        if exe:
            out = subprocess.run([exe, inp, '5'], check=True, capture_output=True, text=True)
            ey, ez, secs = (float(v) for v in out.stdout.split())
            if not ey > 0.0:
                raise SystemExit(f'the C loop did not run: {out.stdout} {out.stderr}')
            res['c_s'].append(secs)
            res['c_rms'] = (ey, ez)
        r = child(sys.executable, 'single', {**arg, 'engine': 'compiled'})
        res['kernels_s'].append(r['loop_s'])
        res['kernels_rms'] = (r['rms_e_y'], r['rms_e_z'])
        if args.base_python:
            b = child(args.base_python, 'single', {**arg, 'repeat': 1})
            res['base_s'].append(b['loop_s'])
            res['base_rms'] = (b['rms_e_y'], b['rms_e_z'])
    return res


def bench_predictive(args) -> dict:
    arg = {'config': PREDICTIVE[0], 'scenario': PREDICTIVE[1], 'set': {}, 'repeat': 1}
    res: dict = {'ours_s': [], 'base_s': []}
    for _ in range(args.repeat):
        r = child(sys.executable, 'single', {**arg, 'engine': 'auto'})
        res['ours_s'].append(r['loop_s'])
        res['ours_rms'] = (r['rms_e_y'], r['rms_e_z'])
        if args.base_python:
            b = child(args.base_python, 'single', arg)
            res['base_s'].append(b['loop_s'])
            res['base_rms'] = (b['rms_e_y'], b['rms_e_z'])
    return res


def bench_montecarlo(args) -> dict:
    arg = {'config': 'double_step.yaml', 'set': PAPER, 'n': args.samples}
    res: dict = {'ours_s': [], 'kernels_s': [], 'base_s': []}
    for _ in range(args.repeat):
        r = child(sys.executable, 'batch', {**arg, 'engine': 'auto'})
        res['ours_s'].append(r['wall_s'])
        res['ours_median_rms_e_y'] = r['median_rms_e_y']
        r = child(sys.executable, 'batch', {**arg, 'engine': 'compiled'})
        res['kernels_s'].append(r['wall_s'])
        if args.base_python:
            b = child(args.base_python, 'batch', arg)
            res['base_s'].append(b['wall_s'])
            res['base_median_rms_e_y'] = b['median_rms_e_y']
    return res


def bench_growth(args, tmp: str) -> dict:
    """``tractor-hosm simulate`` at 35, 350, 3500 s, with and without the CSV: wall time and
    peak memory of the whole process (``resource.getrusage`` of the child)."""
    import resource

    exe = os.path.join(os.path.dirname(sys.executable), 'tractor-hosm')
    res = {}
    for duration in (35, 350, 3500):
        for csv in (True, False):
            cmd = [
                exe,
                'simulate',
                '--controller',
                'hosm',
                '--period',
                '0.001',
                '--duration',
                str(duration),
                '--quiet',
            ]
            cmd += ['--csv', os.path.join(tmp, 'g.csv')] if csv else ['--no-csv']
            before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            wall = time.perf_counter() - t
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            res[f'{duration}s_{"csv" if csv else "nocsv"}'] = {
                'wall_s': wall,
                'peak_rss_mb': peak / 1024.0,
                'peak_grew': peak > before,
            }
    return res


def bench_batch(args) -> dict:
    from tractor_hosm_ros.core.montecarlo import draw_factors

    cfg = with_overrides(paper_cfg(), {'scenario.duration_s': 3.5})
    engine.warm_up(announce=False)
    ticks = n_ticks(cfg)
    res = {}
    for n in (10, 100, 1000, 10000):
        f = draw_factors(n, 0.10, 0)
        best = float('inf')
        for _ in range(2):
            t = time.perf_counter()
            engine.run_batch(cfg, f, ticks, engine.NO_BOUNDS)
            best = min(best, time.perf_counter() - t)
        res[str(n)] = {'wall_s': best, 'us_per_plant_tick': best / (n * ticks) * 1e6}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--base-python',
        help='the Python of an older checkout (its package installed) to measure side by side',
    )
    ap.add_argument('--only', default='paper,predictive,montecarlo,growth,batch')
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--samples', type=int, default=1000)
    ap.add_argument(
        '--dump', metavar='NPZ', help='write the paper constants for jax_paper_loop.py and stop'
    )
    ap.add_argument('--json', help='also write the results here')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.dump:
            np.savez(args.dump, **c_input(os.path.join(tmp, 'x.txt')))
            return
        out = {'cores': os.cpu_count(), 'loadavg_start': os.getloadavg()}
        for name in args.only.split(','):
            t = time.perf_counter()
            fn = {
                'paper': lambda: bench_paper(args, tmp),
                'predictive': lambda: bench_predictive(args),
                'montecarlo': lambda: bench_montecarlo(args),
                'growth': lambda: bench_growth(args, tmp),
                'batch': lambda: bench_batch(args),
            }[name]
            out[name] = fn()
            print(name, json.dumps(out[name]), f'({time.perf_counter() - t:.0f} s)', flush=True)
        out['loadavg_end'] = os.getloadavg()
        print(json.dumps({k: out[k] for k in ('cores', 'loadavg_start', 'loadavg_end')}))
        if args.json:
            with open(args.json, 'w') as fh:
                json.dump(out, fh, indent=1)


if __name__ == '__main__':
    main()
