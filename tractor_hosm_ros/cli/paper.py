"""``tractor-hosm paper``: the main job: the paper scenario over the ROS graph, recorded and
analysed, everything in one output folder."""

from __future__ import annotations

import argparse
import datetime
import pathlib
import sys

from ..core.errors import ExitCode
from .args import add_foxglove_options, positive_float

HELP = 'the main job: paper scenario over the ROS graph, recorded, analysed'
DESCRIPTION = """\
The main job (make run). In one output folder DIR/paper_<date>_<time>/ (and DIR/paper_latest):

  1. the five nodes in lockstep at 1 kHz on the simulated clock (HOSM law, perturbed plant,
     double-step steer, 35 s), with recorder_node writing the bag (bag/);
  2. the analysis of that bag: metrics.json, the paper's Figures 3-9, the field view,
     report.md and report.html; the per-tick run.csv, summary.json and the node logs.

About 2 minutes on a 2-core machine. Exit status: 0 done, 1 the graph run failed,
2 bad arguments.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        '--out',
        type=pathlib.Path,
        default=pathlib.Path('out'),
        metavar='DIR',
        help='parent folder; the run goes into DIR/paper_<date>_<time>/ (default: out)',
    )
    p.add_argument(
        '--duration',
        type=positive_float,
        metavar='SECONDS',
        help='simulated duration (default: the scenario, 35 s)',
    )
    p.add_argument(
        '--record-compression',
        choices=('none', 'zstd', 'lz4'),
        default=None,
        help='MCAP chunk compression of the bag (default: zstd)',
    )
    p.add_argument(
        '--single-process',
        action='store_true',
        help='run the nodes in one process (faster on 2 cores)',
    )
    add_foxglove_options(p, 'every topic of the run')


def cmd_paper(args: argparse.Namespace) -> int:
    from ..launcher.launch import Launch, LaunchOptions
    from .analyze import cmd_analyze

    if args.foxglove:
        from ..bag.foxglove import check_view

        check_view(args.foxglove_host, args.foxglove_port)  # before the folder is made
    stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
    folder = args.out / f'paper_{stamp}'
    folder.mkdir(parents=True, exist_ok=False)
    print(f'paper scenario over the ROS graph, recorded and analysed, into {folder}', flush=True)
    opts = LaunchOptions(
        record=folder / 'bag',
        csv=str(folder / 'run.csv'),
        json=str(folder / 'summary.json'),
        log_dir=str(folder / 'logs'),
        duration=args.duration,
        single_process=args.single_process,
        record_compression=args.record_compression,
        foxglove=args.foxglove,
        foxglove_port=args.foxglove_port,
        foxglove_host=args.foxglove_host,
    )
    code = Launch(opts).run()
    if code != ExitCode.OK:
        print(
            f'error: the graph run failed (exit status {code}); logs in {folder / "logs"}',
            file=sys.stderr,
        )
        return code
    code = cmd_analyze(
        argparse.Namespace(
            run=str(folder / 'bag'),
            json=None,
            config=None,
            out=str(folder),
            report='both',
            dpi=110.0,
            quiet=False,
        )
    )
    if code != ExitCode.OK:
        return code
    latest = args.out / 'paper_latest'
    if latest.is_symlink() or not latest.exists():
        latest.unlink(missing_ok=True)
        latest.symlink_to(folder.name)
    print(
        f'\ndone: bag, figures, report and metrics in {folder}\n'
        f'  report:  {folder / "report.html"} (and report.md)\n'
        f'  metrics: {folder / "metrics.json"}\n'
        f'  bag:     {folder / "bag"}  (tractor-hosm bag info {folder / "bag"})'
    )
    return ExitCode.OK
