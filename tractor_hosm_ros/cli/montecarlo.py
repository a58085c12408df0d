"""``tractor-hosm montecarlo``: robustness of each controller over randomly perturbed plants.

Draws ``N`` true plants (the seven factors of doc/model.md §8, each uniform in ``[1 − spread,
1 + spread]``), runs every requested controller on all of them at once with the vectorised
closed loop of :mod:`tractor_hosm_ros.core.montecarlo`, and reports the distribution of the
tracking and actuator metrics: a printed table, a JSON file and a box-plot PNG.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
from typing import Any

from ..analysis.study_figures import MONTECARLO_ROWS as ROWS
from ..core.errors import ExitCode
from .args import (
    BUS_LAWS,
    CONTROLLERS,
    add_config_options,
    add_engine_option,
    int_at_least,
    positive_float,
)

DEFAULT_SAMPLED_PERIOD_S = 0.01

HELP = 'robustness study: every controller on N randomly perturbed plants (no ROS needed)'
DESCRIPTION = (
    'Draw N true plants, each of the seven parameters of doc/model.md §8 (tractor and '
    'implement mass and yaw inertia, peak force of the front, rear and implement tires) '
    'multiplied by a factor drawn uniformly in [1 - spread, 1 + spread] (default spread 0.10: '
    'the +-10 % of doc/model.md), independently per factor and plant; the controller, estimator '
    'and reference model keep the nominal values. Every controller runs the scenario on all N '
    "plants at once (one tick advances every plant, the sampled law's Newton steps included; "
    'the same plants for every controller). '
    'Prints, per controller, the median, 95th percentile and worst value over the completed '
    'runs of RMS and max |e_y|, RMS and max |e_z|, peak AFS angle and force, peak yaw moment '
    'and the share of ticks at an actuator limit, and the share of diverged runs (non-finite '
    'state, |v_y| > 50 m/s, yaw rate > 20 rad/s or hitch angle beyond 90 deg: counted and left '
    'out of the statistics, the run goes on). Writes the same as JSON (with every sample) and '
    'a box-plot PNG. Progress goes to stderr. Exit status 0 when the study ran (diverged '
    'plants are a result, not an error), 2 for bad arguments or configuration.'
)


_count = int_at_least(1)
_seed = int_at_least(0)


def _spread(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(
            f'{text!r} must be a fraction in [0, 1) (0.10 means each factor in [0.90, 1.10])'
        )
    return value


def _controllers(text: str) -> list[str]:
    names = [t.strip() for t in text.split(',') if t.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f'unknown controller {", ".join(bad) or repr(text)}; choose from '
            f'{", ".join(CONTROLLERS)} (repeat the option or separate by commas)'
        )
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm montecarlo``."""

    p.add_argument(
        '--samples',
        type=_count,
        default=100,
        metavar='N',
        help='number of random plants (default 100)',
    )
    p.add_argument(
        '--spread',
        type=_spread,
        default=0.10,
        metavar='FRACTION',
        help='half-width of the uniform distribution of each factor around 1 '
        '(default 0.10: every factor in [0.90, 1.10], doc/model.md §8)',
    )
    p.add_argument(
        '--controller',
        action='append',
        type=_controllers,
        metavar='MODE[,MODE]',
        help=f'controller(s) to compare: {", ".join(CONTROLLERS)}; repeatable or a '
        'comma list (default: all of them)',
    )
    p.add_argument(
        '--seed',
        type=_seed,
        default=0,
        metavar='S',
        help='random seed of the plant draw; the same seed gives the same plants '
        'and the same numbers (default 0)',
    )
    add_config_options(p)
    p.add_argument(
        '--noise-seed',
        type=_seed,
        default=None,
        metavar='S',
        help='measurement-noise seed of the first plant; plant j gets S + j '
        "(default: the configuration's sensors.seed for every plant)",
    )
    p.add_argument(
        '--period',
        type=positive_float,
        metavar='SECONDS',
        help="control period of none, pi and hosm in s (default: the config's "
        'controller.period_s, 0.001)',
    )
    p.add_argument(
        '--sampled-period',
        type=positive_float,
        default=DEFAULT_SAMPLED_PERIOD_S,
        metavar='SECONDS',
        help='control period of the bus laws (sampled, predictive) in s (default '
        '0.01: the bus '
        'rate it is designed for)',
    )
    p.add_argument(
        '--duration',
        type=positive_float,
        metavar='SECONDS',
        help='simulated duration in s (default: the config, 35 s)',
    )
    p.add_argument(
        '--json',
        default='out/montecarlo.json',
        metavar='PATH',
        help='JSON output: study settings, statistics per controller and every '
        "sample's factors and metrics (default out/montecarlo.json)",
    )
    p.add_argument(
        '--png',
        default='out/montecarlo.png',
        metavar='PATH',
        help='box-plot figure (default out/montecarlo.png)',
    )
    p.add_argument(
        '--no-png',
        dest='png',
        action='store_const',
        const=None,
        help='do not draw the figure (no matplotlib needed)',
    )
    add_engine_option(p)
    p.add_argument('--quiet', action='store_true', help='no progress output')


# --- report -------------------------------------------------------------------------------


def format_table(summaries: list[dict[str, Any]]) -> str:
    """Human-readable statistics, one block per controller."""
    lines = []
    for s in summaries:
        rate = s['plant_runs_per_s']
        lines.append(
            f'{s["controller"]} at {s["period_s"] * 1e3:g} ms: {s["samples"]} plants, '
            f'{s["diverged"]} diverged ({s["diverged_share"] * 100:.1f} %), '
            f'wall time {s["wall_time_s"]:.1f} s' + (f' ({rate:.3g} plant-runs/s)' if rate else '')
        )
        lines.append(f'  {"metric":<42}{"median":>12}{"p95":>12}{"worst":>12}')
        for key, label, scale in ROWS:
            stats = s['metrics'].get(key)
            if stats is None:
                continue
            lines.append(
                f'  {label:<42}'
                + ''.join(f'{stats[q] * scale:>12.3e}' for q in ('median', 'p95', 'worst'))
            )
    return '\n'.join(lines)


def _finite_or_none(values: Any) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def study_document(settings: dict[str, Any], results: list[Any]) -> dict[str, Any]:
    """The JSON document: settings, per-controller statistics and every sample."""
    from ..core.montecarlo import FACTOR_NAMES

    factors = results[0].factors
    return {
        'study': settings,
        'factor_names': list(FACTOR_NAMES),
        'factors': [[float(v) for v in row] for row in factors],
        'controllers': [
            {
                **r.summary(),
                'per_sample': {
                    'diverged': [bool(d) for d in r.diverged],
                    'divergence_t_s': _finite_or_none(r.divergence_t_s),
                    'message': r.messages,
                    'saturated_ticks': [int(v) for v in r.saturated_ticks],
                    **{k: _finite_or_none(v) for k, v in r.metrics.items()},
                },
            }
            for r in results
        ],
    }


# --- command ------------------------------------------------------------------------------


def _progress(label: str) -> Any:
    def report(fraction: float) -> None:
        print(f'\r  {label}: {fraction * 100:5.1f} %', end='', file=sys.stderr, flush=True)

    return report


def cmd_montecarlo(args: argparse.Namespace) -> int:
    import numpy as np

    from ..core.montecarlo import draw_factors, simulate_batch
    from ..core.params import to_mapping, with_overrides
    from ..core.scenarios import resolve

    modes: list[str] = []
    for group in args.controller or [list(CONTROLLERS)]:
        modes += [m for m in group if m not in modes]
    overrides: dict[str, Any] = dict(args.set or [])
    if args.duration:
        overrides['scenario.duration_s'] = args.duration
    resolved = resolve(args.config, args.scenario, overrides)
    base = resolved.cfg
    factors = draw_factors(args.samples, args.spread, args.seed)
    seeds = None if args.noise_seed is None else args.noise_seed + np.arange(args.samples)
    lo, hi = 1.0 - args.spread, 1.0 + args.spread
    print(
        f'Monte Carlo: {args.samples} plants, each factor uniform in [{lo:.2f}, {hi:.2f}] '
        f'(seed {args.seed}), {base.maneuver.kind} over {base.scenario.duration_s:g} s at '
        f'{base.scenario.v_x_kmh:g} km/h, {base.plant.form} form',
        flush=True,
    )
    results = []
    for mode in modes:
        period = (
            args.sampled_period if mode in BUS_LAWS else (args.period or base.controller.period_s)
        )
        cfg = with_overrides(base, {'controller.mode': mode, 'controller.period_s': period})
        label = f'{mode} ({period * 1e3:g} ms, {args.samples} plants)'
        res = simulate_batch(
            cfg,
            factors,
            seeds=seeds,
            engine=args.engine,
            progress=None if args.quiet else _progress(label),
        )
        if not args.quiet:
            print('\r' + ' ' * 60 + '\r', end='', file=sys.stderr)
        results.append(res)
        print(format_table([res.summary()]), flush=True)
    settings = {
        'samples': args.samples,
        'spread': args.spread,
        'seed': args.seed,
        'distribution': 'each factor independently uniform in [1 - spread, 1 + spread]',
        'controllers': modes,
        'config_file': str(resolved.base),
        'scenario': base.scenario.name,
        'noise_seed': args.noise_seed,
        'overrides': overrides,
        'config': to_mapping(base),
    }
    json_path = pathlib.Path(args.json)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(
        json.dumps(study_document(settings, results), indent=1) + '\n', encoding='utf-8'
    )
    print(f'JSON: {json_path}')
    if args.png:
        from ..analysis.study_figures import plot_montecarlo

        title = (
            f'{args.samples} perturbed plants, factors uniform in [{lo:.2f}, {hi:.2f}], '
            f'seed {args.seed}, {base.maneuver.kind} {base.scenario.duration_s:g} s'
        )
        print(f'figure: {plot_montecarlo(pathlib.Path(args.png), results, title)}')
    return ExitCode.OK
