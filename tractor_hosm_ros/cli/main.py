"""``tractor-hosm``: the command line of the package, one subcommand per module of this package.

Every command exits with the statuses of :class:`~..core.errors.ExitCode` (0 done, 1 the work
failed, 2 bad input, 130 interrupted); an error raised on purpose ends the command with one
line, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from types import ModuleType
from typing import Sequence

from ..core.errors import ExitCode, TractorHosmError
from . import (
    analyze,
    bag,
    compare,
    config,
    doc_figures,
    launch,
    montecarlo,
    paper,
    shadow,
    simulate,
    slope_bound,
    study,
)

# Subcommand name -> its module: HELP, DESCRIPTION, add_arguments(parser) and a cmd_<name>
# function, '-' in the name as '_' (or, for a command with actions, add_arguments setting
# func per action).
COMMANDS: dict[str, ModuleType] = {
    'simulate': simulate,
    'launch': launch,
    'paper': paper,
    'bag': bag,
    'analyze': analyze,
    'montecarlo': montecarlo,
    'shadow': shadow,
    'study': study,
    'config': config,
    'slope-bound': slope_bound,
    'compare': compare,
    'doc-figures': doc_figures,
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='tractor-hosm',
        description='Robust AFS/RTV control of a tractor with towed implement '
        '(super-twisting estimator + cancelling PI law), offline and over ROS 2.',
        epilog='Exit status: 0 done, 1 the work failed (diverged, a node failed), 2 bad input '
        '(arguments, configuration, files), 130 interrupted. "tractor-hosm COMMAND -h" '
        'explains each command.',
    )
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name, module in COMMANDS.items():
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.DESCRIPTION,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        cmd = getattr(module, f'cmd_{name.replace("-", "_")}', None)
        if cmd is not None:
            p.set_defaults(func=cmd)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except TractorHosmError as err:
        print(f'error: {err}', file=sys.stderr)
        return int(err.exit_code)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return int(ExitCode.INTERRUPTED)


if __name__ == '__main__':
    sys.exit(main())
