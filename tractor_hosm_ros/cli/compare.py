"""``tractor-hosm compare``: every controller on one configuration, side by side."""

from __future__ import annotations

import argparse
import pathlib
import sys

from .args import add_config_options, int_at_least

HELP = 'every controller (none, pi, hosm at 1/2/5 ms, sampled at 10/20 ms) side by side'
DESCRIPTION = """\
Simulates the configuration (--config, --scenario, --set) once per row: none and pi at 1 ms,
hosm at 1, 2 and 5 ms, sampled at 10 and 20 ms, each with its controller.mode and
controller.period_s set; with --model-setting the same rows again with the driver's angle
held between ticks and the explicit estimator at lambda = 2 (doc/model.md §7's reference
runs). Prints a Markdown table: RMS and peak tracking errors, peak commands, saturated ticks,
the estimator's error and the outcome (ok, diverged, or unstable and held at the limits).

The runs go in parallel, one process per core (--workers). doc/results.md is made with
  tractor-hosm compare --model-setting --markdown doc/results.md

Exit status: 0 done, 2 bad input (configuration, override, scenario).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm compare``."""
    add_config_options(p)
    p.add_argument(
        '--model-setting',
        action='store_true',
        help="add the rows in doc/model.md §7's setting (held driver angle, "
        'explicit estimator, lambda = 2)',
    )
    p.add_argument(
        '--workers',
        type=int_at_least(1),
        default=None,
        metavar='N',
        help='parallel simulations (default: one per core)',
    )
    p.add_argument(
        '--markdown',
        metavar='FILE',
        help='write the table into FILE (between its results-table markers if it '
        'has them, else as the whole file)',
    )


def cmd_compare(args: argparse.Namespace) -> int:
    from ..analysis.compare import BEGIN, END, ROWS, compare_table
    from ..analysis.study import write_table
    from ..core.scenarios import resolve

    cfg = resolve(args.config, args.scenario, dict(args.set or [])).cfg
    runs = len(ROWS) * (2 if args.model_setting else 1)
    print(
        f'simulating {runs} runs of {cfg.scenario.duration_s:g} s...', file=sys.stderr, flush=True
    )
    text = compare_table(cfg, model_setting=args.model_setting, workers=args.workers)
    print(text)
    if args.markdown:
        md = pathlib.Path(args.markdown)
        write_table(md, text, BEGIN, END)
        print(f'table: {md}', file=sys.stderr)
    return 0
