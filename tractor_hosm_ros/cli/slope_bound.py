"""``tractor-hosm slope-bound``: what any law could reach on a slope (quasi-static bound)."""

from __future__ import annotations

import argparse
import pathlib
import sys

from .args import float_in, float_list

HELP = "quasi-static bound of tracking on a slope within the actuators' limits and grip"
DESCRIPTION = """\
At instants of a scenario's run (every --step-s), the true plant (its slope and friction, the
front tire's peak force scaled by --front-factor) is held in quasi-static equilibrium under
constant AFS angle and yaw moment within controller.limits, the front slip within the rising
branch up to --reserve of the peak force. Prints, per factor and reserve, whether exact
tracking is possible (and what it needs) and the bound: the smallest max(RMS e_y / RMS
e_y(none), RMS e_z / RMS e_z(none)) any law could reach in the slow part of the run. The
uncorrected quasi-static errors are printed beside the simulated ones: the check that the
quasi-static picture holds for the scenario (doc/study.md, "What any law could reach").

Prints one row per case as it completes (minutes per case at --step-s 0.25).

Exit status: 0 done, 2 bad input (the scenario needs a constant speed and uniform ground).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm slope-bound``."""
    p.add_argument(
        '--scenario',
        default='side_slope_wet',
        help='shipped scenario name or file (constant speed, uniform ground; default %(default)s)',
    )
    p.add_argument(
        '--front-factor',
        type=float_list(0.0, 2.0),
        default=[1.0, 0.95, 0.9],
        metavar='F[,F...]',
        help="factors on the true front tire's peak force, in (0, 2] (default 1,0.95,0.9)",
    )
    p.add_argument(
        '--reserve',
        type=float_list(0.0, 1.0),
        default=[1.0, 0.9],
        metavar='R[,R...]',
        help="most of the front tire's peak force the bound may use, in (0, 1] "
        '(default 1,0.9: none kept, a tenth kept)',
    )
    p.add_argument(
        '--step-s',
        type=float_in(0.001, 10.0, 's'),
        default=0.25,
        metavar='S',
        help='time between the evaluated instants, s, in [0.001, 10] (default %(default)s)',
    )
    p.add_argument(
        '--markdown',
        metavar='FILE',
        help='write the table into FILE (between its slope-bound markers if it '
        'has them, else as the whole file)',
    )


def cmd_slope_bound(args: argparse.Namespace) -> int:
    from ..analysis.slope_bound import BEGIN, END, slope_bound_table
    from ..analysis.study import write_table

    text = slope_bound_table(
        args.scenario,
        args.front_factor,
        args.reserve,
        args.step_s,
        progress=lambda row: print(row, flush=True),
    )
    print(text.rsplit('\n', 1)[-1])
    if args.markdown:
        md = pathlib.Path(args.markdown)
        write_table(md, text, BEGIN, END)
        print(f'table: {md}', file=sys.stderr)
    return 0
