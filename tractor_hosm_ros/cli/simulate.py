"""``tractor-hosm simulate``: the closed loop offline, one CSV row per control tick."""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any

from ..core.errors import ExitCode
from .args import CONTROLLERS, add_config_options, add_engine_option, positive_float

HELP = 'offline closed-loop simulation (no ROS needed)'
DESCRIPTION = """\
Run the closed loop offline: the one-tick definition the ROS graph also uses, ticked over the
scenario. Prints the metrics, writes one CSV row per control tick (SI units) and optionally a
JSON summary.

Exit status: 0 done, 1 the closed loop diverged (the CSV holds every tick up to it),
2 bad configuration or arguments (one line naming the parameter).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_options(p)
    p.add_argument(
        '--controller',
        choices=CONTROLLERS,
        help='control law: none (open loop), pi (paper law without estimator), '
        'hosm (paper law + super-twisting estimator), sampled (sampled-data '
        'law for 50-100 Hz buses), predictive (model matching with observer and '
        "predictor, for a real tractor's sensors and actuators); default: the "
        "config's controller.mode",
    )
    p.add_argument(
        '--plant',
        choices=('nominal', 'perturbed'),
        help='true plant parameters: nominal, or perturbed by 7-10 %% '
        "(doc/model.md section 8); default: the config's plant.model",
    )
    p.add_argument(
        '--period',
        type=positive_float,
        metavar='SECONDS',
        help='control period h in s (e.g. 0.001 for 1 kHz); the plant is always '
        'integrated with RK4 substeps <= 1 ms',
    )
    p.add_argument(
        '--duration',
        type=positive_float,
        metavar='SECONDS',
        help='simulated duration in s (default: the config, 35 s)',
    )
    p.add_argument(
        '--csv',
        metavar='PATH',
        help='CSV output (default: out/sim_<controller>_<plant>_<period>ms.csv)',
    )
    p.add_argument(
        '--no-csv',
        action='store_true',
        help='write no CSV and keep no per-tick column (memory does not grow with '
        'the duration; the metrics come from running sums)',
    )
    p.add_argument('--json', metavar='PATH', help='also write the JSON summary here')
    add_engine_option(p)
    p.add_argument('--quiet', action='store_true', help='no progress output')


def _progress(fraction: float) -> None:
    print(f'\r  simulating... {fraction * 100:5.1f} %', end='', file=sys.stderr, flush=True)


def run_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--set`` overrides plus the shortcut options (``--controller`` etc.)."""
    overrides: dict[str, Any] = dict(args.set or [])
    for key, value in (
        ('controller.mode', getattr(args, 'controller', None)),
        ('plant.model', getattr(args, 'plant', None)),
        ('controller.period_s', getattr(args, 'period', None)),
        ('scenario.duration_s', getattr(args, 'duration', None)),
    ):
        if value is not None:
            overrides[key] = value
    return overrides


def cmd_simulate(args: argparse.Namespace) -> int:
    from ..core.metrics import format_metrics
    from ..core.scenarios import resolve
    from ..core.simulate import CsvWriter, simulate, write_json

    cfg = resolve(args.config, args.scenario, run_overrides(args)).cfg
    name = '' if cfg.scenario.name in ('', 'paper') else f'{cfg.scenario.name}_'
    csv_path = pathlib.Path(
        args.csv
        or f'out/sim_{name}{cfg.controller.mode}_{cfg.plant.model}_'
        f'{cfg.controller.period_s * 1e3:g}ms.csv'
    )
    progress = None if args.quiet else _progress
    if args.no_csv:
        result = simulate(cfg, progress, engine=args.engine, keep_columns=False)
    else:
        with CsvWriter(csv_path) as writer:  # rows written block by block as they come
            result = simulate(
                cfg, progress, engine=args.engine, keep_columns=False, on_rows=writer.write
            )
    if not args.quiet:
        print('\r' + ' ' * 40 + '\r', end='', file=sys.stderr)
    print(format_metrics(result.metrics))
    if not args.no_csv:
        print(f'CSV ({writer.rows} rows): {csv_path}')
    if args.json:
        write_json(args.json, result.metrics, cfg)
        print(f'JSON summary: {args.json}')
    if not result.success:
        print(f'error: {result.message}', file=sys.stderr)
        return ExitCode.FAILED
    return ExitCode.OK
