"""``tractor-hosm launch``: the ROS 2 node graph, started, watched and stopped."""

from __future__ import annotations

import argparse
import pathlib

from ..core.resources import BY_WIRE_CONFIG, DEFAULT_CONFIG
from ..nodes.registry import GRAPH_NODES
from .args import (
    CONTROLLERS,
    add_config_options,
    add_foxglove_options,
    int_at_least,
    positive_float,
)

HELP = 'run the ROS 2 node graph (sim, steer, reference, estimator, controller)'
DESCRIPTION = """\
Start the node graph as separate processes (or one, --single-process) on the simulated
clock, show progress, stop it cleanly at the end of the scenario and print the metrics.
With --by-wire only the reference, estimator (hosm) and controller run, on the wall clock,
against a tractor's topics, behind the safety gate; --stand-in adds the simulator as a
stand-in tractor.

The start-up (Python and rclpy in every process, DDS discovery) takes about 9 s on a
2-core machine; the status line shows what it waits for. By wire, every change of the safety
gate is printed with its reason, a status line every second shows the gate's state, the age
of each input and the last commands, and the end prints a summary: time engaged, faults,
rejected samples per input (and the stand-in tractor's tracking). An option that does not
apply to the chosen mode is refused, never ignored.

Exit status: 0 done, 1 a node failed or the run was interrupted, 2 bad configuration or
arguments (nothing is started).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_options(p)
    p.add_argument(
        '--controller',
        choices=CONTROLLERS,
        help="control law (default: the config's controller.mode)",
    )
    p.add_argument('--plant', choices=('nominal', 'perturbed'), help='true plant parameters')
    p.add_argument('--period', type=positive_float, metavar='SECONDS', help='control period')
    p.add_argument('--duration', type=positive_float, metavar='SECONDS', help='simulated duration')
    p.add_argument(
        '--mode',
        choices=('lockstep', 'realtime'),
        help='sim_node: lockstep (deterministic, as fast as the graph runs; the '
        'default) or realtime (wall clock x --rate-factor, commands held)',
    )
    p.add_argument(
        '--rate-factor',
        type=positive_float,
        metavar='FACTOR',
        help='realtime mode: simulated seconds per wall second (default 1)',
    )
    p.add_argument(
        '--single-process',
        action='store_true',
        help='run all nodes in one process with one executor',
    )
    p.add_argument(
        '--nodes',
        nargs='+',
        choices=GRAPH_NODES,
        metavar='NODE',
        help=f'start only these nodes (default: all of {", ".join(GRAPH_NODES)}; '
        'estimator_node only in hosm mode)',
    )
    p.add_argument(
        '--remap',
        action='append',
        default=[],
        metavar='FROM:=TO',
        help='topic remapping passed to every node (repeatable)',
    )
    p.add_argument('--csv', metavar='PATH', help='write the per-tick CSV (simulate columns)')
    p.add_argument('--json', metavar='PATH', help='write the JSON summary')
    p.add_argument('--log-dir', metavar='DIR', help='where node logs go (default: a temp dir)')
    p.add_argument(
        '--no-rows',
        dest='record_rows',
        action='store_false',
        help='do not assemble per-tick rows (no CSV, no metrics)',
    )
    p.add_argument(
        '--by-wire',
        action='store_true',
        help='tractor operation: only reference_node, estimator_node (hosm) and '
        'controller_node, on the wall clock at controller.period_s, behind '
        f'the safety gate (default config {BY_WIRE_CONFIG}); map them onto '
        "the tractor's topics with --remap; runs until Ctrl-C or "
        '--duration-wall',
    )
    p.add_argument(
        '--stand-in',
        action='store_true',
        help='--by-wire plus sim_node (realtime) and steer_node as a stand-in '
        'tractor on the same (remapped) topics; ends with the scenario',
    )
    p.add_argument(
        '--record',
        metavar='DIR',
        type=pathlib.Path,
        help='also run recorder_node into this new bag directory (rosbag2, MCAP)',
    )
    p.add_argument(
        '--record-topics',
        nargs='+',
        metavar='TOPIC',
        help='record only these topics (default: every topic of the graph)',
    )
    p.add_argument(
        '--record-flush',
        type=positive_float,
        metavar='SECONDS',
        help='recorder flush period: the most a killed recorder loses (default 1)',
    )
    p.add_argument(
        '--record-compression',
        choices=('none', 'zstd', 'lz4'),
        default=None,
        help="MCAP chunk compression of the bag (default: the recorder's, zstd)",
    )
    p.add_argument(
        '--external-readers',
        type=int_at_least(0),
        default=0,
        metavar='N',
        help='sim_node waits for N more subscriptions on tractor/twist than the '
        "launcher's own nodes make (a recorder or monitor started outside it) "
        'before its first tick',
    )
    p.add_argument(
        '--duration-wall',
        type=positive_float,
        metavar='SECONDS',
        help='stop after this much wall time of operation, in every mode: counted '
        'from the first simulated tick (a simulation, the stand-in tractor) '
        "or from the controller's first command (--by-wire); a simulation "
        'cut short reports the ticks it completed',
    )
    add_foxglove_options(p, 'every topic of the run (simulated clock; by wire the wall clock)')
    p.set_defaults(config=DEFAULT_CONFIG)


def cmd_launch(args: argparse.Namespace) -> int:
    from ..launcher.launch import Launch, LaunchOptions

    return Launch(LaunchOptions.from_namespace(args)).run()
