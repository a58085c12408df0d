"""``tractor-hosm montecarlo``: robustness of each controller over randomly perturbed plants.

Draws ``N`` true plants (the seven factors of MODEL §8, each uniform in ``[1 − spread,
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
from typing import Any, Sequence

from .cli import _int_at_least
from .resources import DEFAULT_CONFIG, config_path

CONTROLLERS = ('none', 'pi', 'hosm', 'sampled')
DEFAULT_SAMPLED_PERIOD_S = 0.01

HELP = 'robustness study: every controller on N randomly perturbed plants (no ROS needed)'
DESCRIPTION = (
    'Draw N true plants, each of the seven parameters of MODEL.md section 8 (tractor and '
    'implement mass and yaw inertia, peak force of the front, rear and implement tires) '
    'multiplied by a factor drawn uniformly in [1 - spread, 1 + spread] (default spread 0.10: '
    'the +-10 % of MODEL.md), independently per factor and plant; the controller, estimator '
    'and reference model keep the nominal values. Every controller runs the scenario on all N '
    'plants at once (one tick advances every plant, the sampled law\'s Newton steps included; '
    'the same plants for every controller). '
    'Prints, per controller, the median, 95th percentile and worst value over the completed '
    'runs of RMS and max |e_y|, RMS and max |e_z|, peak AFS angle and force, peak yaw moment '
    'and the share of ticks at an actuator limit, and the share of diverged runs (non-finite '
    'state, |v_y| > 50 m/s, yaw rate > 20 rad/s or hitch angle beyond 90 deg: counted and left '
    'out of the statistics, the run goes on). Writes the same as JSON (with every sample) and '
    'a box-plot PNG. Progress goes to stderr. Exit status 0 when the study ran (diverged '
    'plants are a result, not an error), 2 for bad arguments or configuration.')


_count = _int_at_least(1)
_seed = _int_at_least(0)


def _spread(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise argparse.ArgumentTypeError(
            f'{text!r} must be a fraction in [0, 1) (0.10 means each factor in [0.90, 1.10])')
    return value


def _controllers(text: str) -> list[str]:
    names = [t.strip() for t in text.split(',') if t.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f'unknown controller {", ".join(bad) or repr(text)}; choose from '
            f'{", ".join(CONTROLLERS)} (repeat the option or separate by commas)')
    return names


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm montecarlo``."""
    from .cli import _override, _positive_float

    p.add_argument('--samples', type=_count, default=100, metavar='N',
                   help='number of random plants (default 100)')
    p.add_argument('--spread', type=_spread, default=0.10, metavar='FRACTION',
                   help='half-width of the uniform distribution of each factor around 1 '
                        '(default 0.10: every factor in [0.90, 1.10], MODEL.md section 8)')
    p.add_argument('--controller', action='append', type=_controllers, metavar='MODE[,MODE]',
                   help=f'controller(s) to compare: {", ".join(CONTROLLERS)}; repeatable or a '
                        'comma list (default: all four)')
    p.add_argument('--seed', type=_seed, default=0, metavar='S',
                   help='random seed of the plant draw; the same seed gives the same plants '
                        'and the same numbers (default 0)')
    p.add_argument('--config', default=DEFAULT_CONFIG, metavar='FILE',
                   help=f'ROS 2 parameter file with the scenario (default: {DEFAULT_CONFIG}, '
                        'the paper double step); its plant.model is replaced by the draw')
    p.add_argument('--period', type=_positive_float, metavar='SECONDS',
                   help="control period of none, pi and hosm in s (default: the config's "
                        'controller.period_s, 0.001)')
    p.add_argument('--sampled-period', type=_positive_float, default=DEFAULT_SAMPLED_PERIOD_S,
                   metavar='SECONDS',
                   help='control period of the sampled-data law in s (default 0.01: the bus '
                        'rate it is designed for)')
    p.add_argument('--duration', type=_positive_float, metavar='SECONDS',
                   help='simulated duration in s (default: the config, 35 s)')
    p.add_argument('--set', action='append', type=_override, metavar='NAME=VALUE',
                   help='override any config parameter by its dotted name (repeatable)')
    p.add_argument('--json', default='out/montecarlo.json', metavar='PATH',
                   help='JSON output: study settings, statistics per controller and every '
                        "sample's factors and metrics (default out/montecarlo.json)")
    p.add_argument('--png', default='out/montecarlo.png', metavar='PATH',
                   help='box-plot figure (default out/montecarlo.png)')
    p.add_argument('--no-png', dest='png', action='store_const', const=None,
                   help='do not draw the figure (no matplotlib needed)')
    p.add_argument('--quiet', action='store_true', help='no progress output')


# --- report -------------------------------------------------------------------------------

#: Printed and plotted metrics: (key, label with unit, factor from SI to the label's unit).
ROWS: tuple[tuple[str, str, float], ...] = (
    ('rms_e_y_mps', 'RMS e_y (m/s)', 1.0),
    ('max_abs_e_y_mps', 'max |e_y| (m/s)', 1.0),
    ('rms_e_z_rps', 'RMS e_z (rad/s)', 1.0),
    ('max_abs_e_z_rps', 'max |e_z| (rad/s)', 1.0),
    ('peak_afs_angle_rad', 'peak AFS angle (deg)', 180.0 / math.pi),
    ('peak_afs_force_n', 'peak AFS force (N)', 1.0),
    ('peak_yaw_moment_nm', 'peak yaw moment (N m)', 1.0),
    ('saturated_tick_share', 'ticks at a limit (%)', 100.0),
    ('rms_chi2_minus_delta_y_after_1s', 'RMS chi2 - delta, y, after 1 s (m/s^2)', 1.0),
    ('rms_chi2_minus_delta_z_after_1s', 'RMS chi2 - delta, z, after 1 s (rad/s^2)', 1.0),
)


def format_table(summaries: list[dict[str, Any]]) -> str:
    """Human-readable statistics, one block per controller."""
    lines = []
    for s in summaries:
        rate = s['plant_runs_per_s']
        lines.append(
            f"{s['controller']} at {s['period_s'] * 1e3:g} ms: {s['samples']} plants, "
            f"{s['diverged']} diverged ({s['diverged_share'] * 100:.1f} %), "
            f"wall time {s['wall_time_s']:.1f} s"
            + (f' ({rate:.3g} plant-runs/s)' if rate else ''))
        lines.append(f"  {'metric':<42}{'median':>12}{'p95':>12}{'worst':>12}")
        for key, label, scale in ROWS:
            stats = s['metrics'].get(key)
            if stats is None:
                continue
            lines.append(f'  {label:<42}' + ''.join(
                f'{stats[q] * scale:>12.3e}' for q in ('median', 'p95', 'worst')))
    return '\n'.join(lines)


def _finite_or_none(values: Any) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def study_document(settings: dict[str, Any], results: list[Any]) -> dict[str, Any]:
    """The JSON document: settings, per-controller statistics and every sample."""
    from .core.montecarlo import FACTOR_NAMES

    factors = results[0].factors
    return {
        'study': settings,
        'factor_names': list(FACTOR_NAMES),
        'factors': [[float(v) for v in row] for row in factors],
        'controllers': [{
            **r.summary(),
            'per_sample': {
                'diverged': [bool(d) for d in r.diverged],
                'divergence_t_s': _finite_or_none(r.divergence_t_s),
                'message': r.messages,
                'saturated_ticks': [int(v) for v in r.saturated_ticks],
                **{k: _finite_or_none(v) for k, v in r.metrics.items()},
            }} for r in results],
    }


def plot_study(path: pathlib.Path, results: list[Any], title: str) -> pathlib.Path:
    """Box plots of the main metrics over the completed runs, one box per controller."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import numpy as np

    keys = [r for r in ROWS if r[0] in ('rms_e_y_mps', 'max_abs_e_y_mps', 'rms_e_z_rps',
                                        'max_abs_e_z_rps', 'peak_afs_angle_rad',
                                        'peak_yaw_moment_nm')]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    labels = [f"{r.config.controller.mode}\n{r.config.controller.period_s * 1e3:g} ms\n"
              f"{r.diverged.mean() * 100:.0f} % diverged" for r in results]
    for ax, (key, label, scale) in zip(axes.flat, keys):
        data = [r.metrics[key][~r.diverged] * scale for r in results]
        data = [d[np.isfinite(d)] for d in data]
        shown = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(shown, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        # Tracking errors span decades between controllers; actuator peaks stay linear (the
        # open loop's are zero up to round-off).
        if key.endswith(('_mps', '_rps')) and all(d.size and np.all(d > 0) for d in data):
            ax.set_yscale('log')
        ax.set_ylabel(label)
        ax.set_title(label.split(' (')[0], fontsize=10)
        ax.grid(True, which='both', axis='y', alpha=0.3)
    fig.suptitle(title + '\nboxes: quartiles and median; whiskers: 5th-95th percentile; '
                 'diverged runs left out', fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- command ------------------------------------------------------------------------------


def _progress(label: str) -> Any:
    def report(fraction: float) -> None:
        print(f'\r  {label}: {fraction * 100:5.1f} %', end='', file=sys.stderr, flush=True)
    return report


def cmd_montecarlo(args: argparse.Namespace) -> int:
    from .core.montecarlo import draw_factors, simulate_batch
    from .core.params import load_config, to_mapping, with_overrides

    modes: list[str] = []
    for group in args.controller or [list(CONTROLLERS)]:
        modes += [m for m in group if m not in modes]
    overrides: dict[str, Any] = dict(args.set or [])
    if args.duration:
        overrides['scenario.duration_s'] = args.duration
    base = load_config(config_path(args.config), overrides)
    factors = draw_factors(args.samples, args.spread, args.seed)
    lo, hi = 1.0 - args.spread, 1.0 + args.spread
    print(f'Monte Carlo: {args.samples} plants, each factor uniform in [{lo:.2f}, {hi:.2f}] '
          f'(seed {args.seed}), {base.maneuver.kind} over {base.scenario.duration_s:g} s at '
          f'{base.scenario.v_x_kmh:g} km/h, {base.plant.form} form', flush=True)
    results = []
    for mode in modes:
        period = args.sampled_period if mode == 'sampled' else (
            args.period or base.controller.period_s)
        cfg = with_overrides(base, {'controller.mode': mode, 'controller.period_s': period})
        label = f'{mode} ({period * 1e3:g} ms, {args.samples} plants)'
        res = simulate_batch(cfg, factors, progress=None if args.quiet else _progress(label))
        if not args.quiet:
            print('\r' + ' ' * 60 + '\r', end='', file=sys.stderr)
        results.append(res)
        print(format_table([res.summary()]), flush=True)
    settings = {
        'samples': args.samples, 'spread': args.spread, 'seed': args.seed,
        'distribution': 'each factor independently uniform in [1 - spread, 1 + spread]',
        'controllers': modes, 'config_file': str(config_path(args.config)),
        'overrides': overrides, 'config': to_mapping(base)}
    json_path = pathlib.Path(args.json)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(study_document(settings, results), indent=1) + '\n',
                         encoding='utf-8')
    print(f'JSON: {json_path}')
    if args.png:
        title = (f'{args.samples} perturbed plants, factors uniform in [{lo:.2f}, {hi:.2f}], '
                 f'seed {args.seed}, {base.maneuver.kind} {base.scenario.duration_s:g} s')
        print(f'figure: {plot_study(pathlib.Path(args.png), results, title)}')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from .cli import main as cli_main

    return cli_main(['montecarlo', *(argv if argv is not None else sys.argv[1:])])


if __name__ == '__main__':
    sys.exit(main())
