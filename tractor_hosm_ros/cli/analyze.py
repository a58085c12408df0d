"""``tractor-hosm analyze``: metrics, the paper's Figures 3–9, a field view and a report page."""

from __future__ import annotations

import argparse
import pathlib
import sys

from ..core.errors import ExitCode
from .args import float_in

HELP = "metrics, the paper's Figures 3-9, a field view and a report page of a run"
DESCRIPTION = """\
Analyse one closed-loop run: a CSV written by `tractor-hosm simulate --csv` or
`tractor-hosm launch --csv`, or a recorded rosbag2 bag (directory or .mcap file).

Writes into --out DIR:
  metrics.json                tracking, actuator and estimator metrics (SI units) and run info
  fig3_steering.png           driver's road-wheel angle (steering wheel on a 2nd axis), AFS angle
  fig4_lateral_velocity.png   lateral velocity v_y, its reference, the error e_y
  fig5_yaw_rate.png           yaw rate, its reference, the error e_z (deg/s)
  fig6_actuators.png          AFS angle (deg) and lateral force (N), RTV yaw moment (N m)
  fig7_implement.png          implement yaw rate, yaw-rate difference, hitch angle
  fig8_estimator_lateral.png  estimator chi1_y, chi2_y against e_y and the true delta_y
  fig9_estimator_yaw.png      estimator chi1_z, chi2_z against e_z and the true delta_z
  field_view.png              tractor, ideal-tractor and implement paths, offsets
  report.md, report.html      every figure, the metrics table and the run's configuration

Figures 8 and 9 are skipped, with a note, when the run had no estimator. The run's
configuration (speed, vehicle lengths, limits) comes from --config, else from the JSON
summary (--json, or RUN.json next to RUN.csv), else from the bag; without one, the speed
is recovered from the recorded path and the implement is not drawn.

Exit status: 0 done, 2 bad input (a message names the file, line and column).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm analyze``."""
    p.add_argument(
        'run',
        metavar='RUN',
        help='the run: a CSV file (one row per control tick, the columns of '
        'tractor-hosm simulate) or a rosbag2 bag (directory or .mcap file)',
    )
    p.add_argument(
        '--json',
        metavar='SUMMARY.json',
        help='JSON summary of the run (tractor-hosm simulate --json); its "config" '
        'entry gives the configuration (default: RUN.json next to RUN.csv, '
        'if it exists)',
    )
    p.add_argument(
        '--config',
        metavar='FILE.yaml',
        help="ROS 2 parameter file the run was made with; wins over the summary's "
        "and the bag's configuration (a shipped name such as "
        'double_step.yaml is found in the package)',
    )
    p.add_argument(
        '--out', metavar='DIR', help='output directory (default: RUN_analysis/ next to the run)'
    )
    p.add_argument(
        '--report',
        choices=('md', 'html', 'both'),
        default='both',
        help='report page(s) to write: report.md, report.html or both (default)',
    )
    p.add_argument(
        '--dpi',
        type=float_in(20.0, 600.0, 'dpi'),
        default=110.0,
        help='resolution of the PNG figures in dots per inch (default 110)',
    )
    p.add_argument('--quiet', action='store_true', help='no progress output')


def cmd_analyze(args: argparse.Namespace) -> int:
    """Run the analysis; errors in the input raise :class:`TractorHosmError` (exit 2)."""
    from .. import analysis
    from ..core.resources import config_path

    def say(msg: str) -> None:
        if not args.quiet:
            print(f'  {msg}', file=sys.stderr, flush=True)

    say(f'reading {args.run}')
    run = analysis.load_run(
        args.run,
        summary_path=args.json,
        config_file=config_path(args.config) if args.config else None,
    )
    n = run.columns['t_s'].size
    print(
        f'run {run.source}: {n} ticks, {run.columns["t_s"][0]:g} to '
        f'{run.columns["t_s"][-1]:g} s; configuration: '
        f'{run.info.get("config_source") or "not known"}'
    )
    out_dir = pathlib.Path(args.out) if args.out else analysis.default_out_dir(args.run)
    reports = ('md', 'html') if args.report == 'both' else (args.report,)
    result = analysis.analyze(run, out_dir, dpi=args.dpi, reports=reports, progress=say)
    m = result.metrics
    print(
        f'  RMS e_y {m["rms_e_y_mps"]:.3e} m/s, RMS e_z {m["rms_e_z_rps"]:.3e} rad/s, peak '
        f'yaw moment {m["peak_yaw_moment_nm"]:.1f} N m'
    )
    for note in result.notes:
        print(f'note: {note}')
    print(f'metrics: {result.metrics_path}')
    print(
        f'figures ({len(result.figures)}): {out_dir}/'
        + ', '.join(p.name for p in result.figures.values())
    )
    for path in result.reports:
        print(f'report: {path}')
    return ExitCode.OK
