"""``tractor-hosm shadow``: recompute a recorded drive's commands and compare them."""

from __future__ import annotations

import argparse
import pathlib

from .args import override

HELP = "recompute a recorded lockstep run's commands (shadow mode) and compare them"
DESCRIPTION = """\
Shadow mode in one command. From a bag of a lockstep run (tractor-hosm launch --record DIR,
or the bag of make run), with the run's own configuration (recorded on controller/config):

  1. starts reference_node, estimator_node (hosm only) and controller_node on the simulated
     clock, no simulator, and recorder_node for the commands they compute;
  2. replays the bag's sensor topics (tractor/twist, implement/twist, hitch_angle,
     driver/road_wheel_angle) in lockstep with the controller's answers: deterministic and
     lossless at any speed;
  3. once every tick is answered, stops every process it started (nothing is left running);
  4. compares the recomputed AFS angle (rad) and RTV yaw moment (N m) commands with the
     recorded ones, tick by tick, and prints where the comparison is.

With the recorded configuration the commands are identical, bit for bit; with --set (a
gain, a limit, the law) the comparison shows what the change would have commanded on the
same recorded drive. The replay is open loop: the recorded tractor does not answer the new
commands. A bag of a by-wire or realtime run is refused (its inputs are not one per tick).

Writes into --out DIR (default: BAG_shadow next to the bag): bag/ (the recomputed commands,
rosbag2/MCAP), comparison.csv (t_s and both commands, recorded, recomputed and their
difference, per tick), comparison.json (the same summarised, with the configuration used),
logs/ (every node's log and the parameter file).

Exit status: 0 done, 1 a node failed, a tick went unanswered or the run was interrupted,
2 bad input (the bag, an override, an existing output bag; nothing is started).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm shadow``."""
    p.add_argument(
        'bag',
        metavar='BAG',
        type=pathlib.Path,
        help='bag directory (or its .mcap file) of a lockstep run',
    )
    p.add_argument(
        '--out',
        metavar='DIR',
        type=pathlib.Path,
        help='output folder (default: BAG_shadow next to the bag); must not hold a bag/ already',
    )
    p.add_argument(
        '--set',
        action='append',
        type=override,
        default=[],
        metavar='NAME=VALUE',
        help="override a parameter of the bag's configuration by its dotted "
        'name, e.g. --set controller.k_p_z=20 (repeatable; the control '
        'period must stay that of the recorded ticks)',
    )


def cmd_shadow(args: argparse.Namespace) -> int:
    from ..launcher.shadow import Shadow, ShadowOptions

    return Shadow(ShadowOptions(bag=args.bag, out=args.out, set=args.set)).run()
