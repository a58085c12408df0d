"""``tractor-hosm``: command-line entry point (offline simulation and, later, the ROS tools)."""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
from typing import Any, Sequence

from .core.errors import TractorHosmError
from .resources import DEFAULT_CONFIG, config_path

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'{text!r} must be a finite number > 0')
    return value


def _int_at_least(lo: int):
    """argparse type: an integer >= ``lo``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
        if value < lo:
            raise argparse.ArgumentTypeError(f'{text!r} must be an integer >= {lo}')
        return value
    return parse


def _override(text: str) -> tuple[str, Any]:
    if '=' not in text:
        raise argparse.ArgumentTypeError(f'{text!r} is not of the form name=value')
    import yaml

    name, _, raw = text.partition('=')
    value = yaml.safe_load(raw)
    if isinstance(value, str):
        try:  # YAML 1.1 reads '1e6' as a string
            value = float(value)
        except ValueError:
            pass
    return name.strip(), value


def format_metrics(m: dict[str, Any]) -> str:
    """Human-readable block of the run's summary metrics."""
    def num(key: str, unit: str) -> str:
        v = m.get(key)
        return 'n/a' if v is None else f'{v:.3e} {unit}'
    lines = [
        f"controller {m['controller']} at {m['period_s'] * 1e3:g} ms on the {m['plant']} plant "
        f"({m['plant_form']} form), {m['ticks']} ticks: {m['message']}",
        f"  lateral velocity error  RMS {num('rms_e_y_mps', 'm/s')}   max {num('max_abs_e_y_mps', 'm/s')}",
        f"  yaw rate error          RMS {num('rms_e_z_rps', 'rad/s')} max {num('max_abs_e_z_rps', 'rad/s')}",
        f"  peak AFS angle {math.degrees(m['peak_afs_angle_rad']):.3f} deg, peak AFS force "
        f"{m['peak_afs_force_n']:.1f} N, peak yaw moment {m['peak_yaw_moment_nm']:.1f} N m",
        f"  any actuator limit saturated: {'yes' if m['any_limit_saturated'] else 'no'}"
        f" ({m['saturated_ticks']} ticks)",
    ]
    if m.get('rms_chi2_minus_delta_y_after_1s') is not None:
        lines.append(
            f"  estimator RMS(chi2 - delta) after 1 s: y {num('rms_chi2_minus_delta_y_after_1s', 'm/s^2')}"
            f" (RMS delta_y {num('rms_delta_y_true_after_1s', 'm/s^2')}), z "
            f"{num('rms_chi2_minus_delta_z_after_1s', 'rad/s^2')} (RMS delta_z "
            f"{num('rms_delta_z_true_after_1s', 'rad/s^2')})")
    if m.get('wall_time_s') is not None:
        lines.append(f"  wall time {m['wall_time_s']:.2f} s"
                     + (f" ({m['real_time_factor']:.1f}x real time)"
                        if m.get('real_time_factor') else ''))
    return '\n'.join(lines)


def _progress(fraction: float) -> None:
    print(f'\r  simulating... {fraction * 100:5.1f} %', end='', file=sys.stderr, flush=True)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .core.params import load_config
    from .core.simulate import simulate, write_csv, write_json

    overrides: dict[str, Any] = dict(args.set or [])
    if args.controller:
        overrides['controller.mode'] = args.controller
    if args.plant:
        overrides['plant.model'] = args.plant
    if args.period:
        overrides['controller.period_s'] = args.period
    if args.duration:
        overrides['scenario.duration_s'] = args.duration
    cfg = load_config(config_path(args.config), overrides)
    csv_path = pathlib.Path(args.csv or
                            f'out/sim_{cfg.controller.mode}_{cfg.plant.model}_'
                            f'{cfg.controller.period_s * 1e3:g}ms.csv')
    result = simulate(cfg, progress=None if args.quiet else _progress)
    if not args.quiet:
        print('\r' + ' ' * 40 + '\r', end='', file=sys.stderr)
    write_csv(csv_path, result.columns)
    print(format_metrics(result.metrics))
    print(f'CSV ({result.columns["t_s"].size} rows): {csv_path}')
    if args.json:
        write_json(args.json, result.metrics, cfg)
        print(f'JSON summary: {args.json}')
    if not result.success:
        print(f'error: {result.message}', file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tractor-hosm',
        description='Robust AFS/RTV control of a tractor with towed implement '
                    '(super-twisting estimator + cancelling PI law).')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')

    sim = sub.add_parser(
        'simulate', help='offline closed-loop simulation (no ROS needed)',
        description='Run the closed loop offline: the one-tick definition the ROS graph also '
                    'uses, ticked over the scenario. Prints the metrics, writes one CSV row '
                    'per control tick (SI units) and optionally a JSON summary. Exit status 1 '
                    'if the closed loop diverges, 2 for a bad configuration.')
    sim.add_argument('--config', default=DEFAULT_CONFIG, metavar='FILE',
                     help='ROS 2 parameter file (default: the shipped paper scenario '
                          f'{DEFAULT_CONFIG}: double-step steer, perturbed plant)')
    sim.add_argument('--controller', choices=('none', 'pi', 'hosm', 'sampled'),
                     help="control law: none (open loop), pi (paper law without estimator), "
                          "hosm (paper law + super-twisting estimator), sampled (sampled-data "
                          "law for 50-100 Hz buses); default: the config's controller.mode")
    sim.add_argument('--plant', choices=('nominal', 'perturbed'),
                     help="true plant parameters: nominal, or perturbed by 7-10 %% (MODEL.md "
                          "section 8); default: the config's plant.model")
    sim.add_argument('--period', type=_positive_float, metavar='SECONDS',
                     help='control period h in s (e.g. 0.001 for 1 kHz); the plant is always '
                          'integrated with RK4 substeps <= 1 ms')
    sim.add_argument('--duration', type=_positive_float, metavar='SECONDS',
                     help='simulated duration in s (default: the config, 35 s)')
    sim.add_argument('--csv', metavar='PATH',
                     help='CSV output (default: out/sim_<controller>_<plant>_<period>ms.csv)')
    sim.add_argument('--json', metavar='PATH', help='also write the JSON summary here')
    sim.add_argument('--set', action='append', type=_override, metavar='NAME=VALUE',
                     help='override any config parameter by its dotted name, e.g. '
                          '--set estimator.lambda2_z=5 (repeatable)')
    sim.add_argument('--quiet', action='store_true', help='no progress output')
    sim.set_defaults(func=cmd_simulate)

    from .launch import add_arguments, cmd_launch

    launch = sub.add_parser(
        'launch', help='run the ROS 2 node graph (sim, steer, reference, estimator, controller)',
        description='Start the node graph as separate processes (or one, --single-process) on '
                    'the simulated clock, show progress, stop it cleanly at the end of the '
                    'scenario and print the metrics. Exit status 1 if a node fails.')
    add_arguments(launch)
    launch.set_defaults(func=cmd_launch)

    from . import paper_job

    paper = sub.add_parser(
        'paper', help='the main job: paper scenario over the ROS graph, recorded, analysed',
        description=paper_job.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    paper_job.add_arguments(paper)
    paper.set_defaults(func=paper_job.cmd_paper)

    from . import bag_cli

    bag = sub.add_parser('bag', help='inspect a recorded bag, recover a killed recording',
                         description='Work with rosbag2 bags written by recorder_node.')
    bag_cli.add_arguments(bag)

    from . import analyze_cli

    analyze = sub.add_parser('analyze', help=analyze_cli.HELP,
                             description=analyze_cli.DESCRIPTION,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    analyze_cli.add_arguments(analyze)
    analyze.set_defaults(func=analyze_cli.cmd_analyze)

    from . import montecarlo_cli

    mc = sub.add_parser('montecarlo', help=montecarlo_cli.HELP,
                        description=montecarlo_cli.DESCRIPTION)
    montecarlo_cli.add_arguments(mc)
    mc.set_defaults(func=montecarlo_cli.cmd_montecarlo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except TractorHosmError as err:
        print(f'error: {err}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
