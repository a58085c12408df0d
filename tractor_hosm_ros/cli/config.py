"""``tractor-hosm config``: check a configuration file; write the JSON Schema and the
parameter tables that are generated from the parameter records."""

from __future__ import annotations

import argparse
import pathlib
import sys

from .args import add_config_options

HELP = 'check a configuration file; write config/schema.json and doc/parameters.md tables'
DESCRIPTION = """\
Actions:

  check      load a parameter file (with --scenario and --set, as simulate does) and report
             the first bad parameter in one line, or that the file is valid
  schema     write the JSON Schema of the parameter files (config/schema.json; --scenario:
             of the scenario files, config/scenario.schema.json); editors that read the
             '# yaml-language-server: $schema=...' line of a YAML file then check names,
             types, ranges and choices while you type
  doc        rewrite the generated parameter tables of doc/parameters.md

Schema and tables are generated from the parameter records (tractor_hosm_ros.core.params);
a test fails when the shipped files differ from what this command writes.

Exit status: 0 done, 2 bad input (the file names the parameter, its value and the range).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Actions of ``tractor-hosm config``."""
    sub = p.add_subparsers(dest='config_command', required=True, metavar='ACTION')
    c = sub.add_parser(
        'check',
        help='validate a parameter file (and scenario, overrides)',
        description='Load the parameter file as every command does and print '
        'the first bad parameter (name, value, allowed range, file) '
        'or "valid".',
    )
    add_config_options(c)
    c.set_defaults(func=cmd_check)
    s = sub.add_parser(
        'schema',
        help='write the JSON Schema of the parameter files',
        description='Write the JSON Schema generated from the parameter '
        'records (default: print it).',
    )
    s.add_argument('--out', metavar='FILE', help='file to write (e.g. config/schema.json)')
    s.add_argument(
        '--scenario',
        action='store_true',
        help='the schema of scenario files instead (config/scenario.schema.json)',
    )
    s.set_defaults(func=cmd_schema)
    d = sub.add_parser(
        'doc',
        help='rewrite the generated tables of doc/parameters.md',
        description='Replace the generated part of the page with the tables '
        'made from the parameter records (default: print them).',
    )
    d.add_argument('--out', metavar='FILE', help='page to update (e.g. doc/parameters.md)')
    d.set_defaults(func=cmd_doc)


def cmd_check(args: argparse.Namespace) -> int:
    from ..core.params import parameter_names
    from ..core.scenarios import resolve

    resolve(args.config, args.scenario, dict(args.set or [])).cfg
    extra = f' with scenario {args.scenario}' if args.scenario else ''
    print(f'{args.config}{extra}: valid ({len(parameter_names())} parameters)')
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from ..core.param_docs import schema_text

    text = schema_text(scenario=args.scenario)
    if args.out:
        pathlib.Path(args.out).write_text(text, encoding='utf-8')
        print(f'wrote {args.out}')
    else:
        sys.stdout.write(text)
    return 0


def cmd_doc(args: argparse.Namespace) -> int:
    from ..core.errors import ConfigError
    from ..core.param_docs import parameter_tables, with_tables

    if not args.out:
        sys.stdout.write(parameter_tables())
        return 0
    page = pathlib.Path(args.out)
    try:
        text = with_tables(page.read_text(encoding='utf-8'))
    except (OSError, ValueError) as err:
        raise ConfigError(f'{page}: {getattr(err, "strerror", None) or err}') from err
    page.write_text(text, encoding='utf-8')
    print(f'wrote {page}')
    return 0
