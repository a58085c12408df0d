"""CPU time of the core in one checkout: single runs and Monte Carlo batches (best of repeats).

Run it on two checkouts in turn, under the same load, to compare commits (doc/benchmarks.md,
"Old commit against new"):

    git worktree add /tmp/old <commit>
    PYTHONPATH=/tmp/old python benchmarks/ab_core_timing.py      # the old commit's package
    PYTHONPATH=.        python benchmarks/ab_core_timing.py      # this one

Prints one JSON line: the checkout's root and the process CPU time (s) of each case: the
paper's 35 s double step with hosm at 1 ms, sampled at 10 ms and none at 1 ms (best of
``--repeat``), and a Monte Carlo batch of ``--mc`` plants over ``--mc-duration`` seconds with
hosm at 1 ms and sampled at 10 ms (one run each).
"""

import argparse
import json
import pathlib
import time

import tractor_hosm_ros
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.simulate import simulate

try:
    from tractor_hosm_ros.core.montecarlo import draw_factors, simulate_batch
except ImportError:  # checkouts from before the Monte Carlo moved
    from tractor_hosm_ros.core.batch import draw_factors, simulate_batch  # type: ignore

ROOT = pathlib.Path(tractor_hosm_ros.__file__).resolve().parent.parent
SINGLE = {
    'single_hosm_1ms': {'controller.mode': 'hosm'},
    'single_sampled_10ms': {'controller.mode': 'sampled', 'controller.period_s': 0.01},
    'single_none_1ms': {'controller.mode': 'none'},
}
BATCH = {
    'mc_hosm_1ms': {'controller.mode': 'hosm'},
    'mc_sampled_10ms': {'controller.mode': 'sampled', 'controller.period_s': 0.01},
}


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--mc', type=int, default=200, help='plants of the batch (default 200)')
    ap.add_argument('--mc-duration', type=float, default=10.0, help='batch duration (s)')
    ap.add_argument('--repeat', type=int, default=3, help='repeats of each single run')
    a = ap.parse_args()
    cfg0 = load_config(ROOT / 'config' / 'double_step.yaml')
    out: dict[str, object] = {'root': str(ROOT)}
    for name, ov in SINGLE.items():
        cfg = with_overrides(cfg0, ov)
        out[name] = best(lambda: simulate(cfg), a.repeat)
    factors = draw_factors(a.mc, 0.10, seed=0)
    for name, ov in BATCH.items():
        cfg = with_overrides(cfg0, {**ov, 'scenario.duration_s': a.mc_duration})
        out[name] = best(lambda: simulate_batch(cfg, factors), 1)
    print(json.dumps(out))


if __name__ == '__main__':
    main()
