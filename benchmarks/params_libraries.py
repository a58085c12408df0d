"""Parameter records on three foundations: what a node pays to import them and what a bad
value says.

The same record tree as ``tractor_hosm_ros.core.params.Config`` (every record, field, default
and range) is written out as a module two ways: pydantic v2 dataclasses (``Field``
constraints, strict types, ``extra='forbid'``) and attrs classes (attrs validators) structured
by cattrs (``forbid_extra_keys``). These, the package's own records (attrs, its validators
and loader) and, with ``--before DIR``, the records of an older checkout (standard-library
dataclasses with a hand-written validator) are each imported, and one Config built from a
nested mapping, in a fresh interpreter that has imported rclpy first, as a node has; the
figure is the median wall time of that step over ``--repeat`` interpreters, the variants
interleaved.

    python benchmarks/params_libraries.py [--repeat 15] [--before DIR]

Needs pydantic and cattrs besides the package (``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import tempfile
from typing import Any

import attrs

from tractor_hosm_ros.core import params


def _fields(cls: type) -> list[tuple[str, Any, dict]]:
    """``(name, default or record class, metadata)`` of every field of record ``cls``."""
    out = []
    for f in attrs.fields(cls):
        meta = params.field_metadata(cls, f.name)
        if meta.get('record'):
            out.append((f.name, type(f.default.factory()), meta))
        else:
            out.append((f.name, f.default, meta))
    return out


def _records() -> list[type]:
    """Every record class of Config, leaves first."""
    seen: list[type] = []

    def walk(cls: type) -> None:
        for _, default, meta in _fields(cls):
            if meta.get('record') and default not in seen:
                walk(default)
        if cls not in seen:
            seen.append(cls)

    walk(params.Config)
    return seen


def _kind(meta: dict) -> str:
    if meta.get('record'):
        return 'record'
    if 'choices' in meta:
        return 'choice'
    if meta.get('integer'):
        return 'int'
    if 'lo' in meta:
        return 'float'
    return 'str'


def _bounds(m: dict, style: str) -> list[str]:
    out = []
    lo, hi = m.get('lo'), m.get('hi')
    if lo is not None:
        op = 'gt' if m.get('lo_open') else 'ge'
        out.append(f'{op}={lo!r}' if style == 'pydantic' else f'v.{op}({lo!r})')
    if hi is not None:
        out.append(f'le={hi!r}' if style == 'pydantic' else f'v.le({hi!r})')
    return out


def pydantic_module() -> str:
    lines = [
        'from typing import Literal',
        'from pydantic import Field, TypeAdapter',
        'from pydantic.dataclasses import dataclass',
        '',
    ]
    for cls in _records():
        lines += ['@dataclass(frozen=True, config={"extra": "forbid"})', f'class {cls.__name__}:']
        for name, default, m in _fields(cls):
            k = _kind(m)
            desc = f'description={m.get("doc", "")!r}'
            if k == 'record':
                sub = default.__name__
                lines.append(f'    {name}: {sub} = Field(default_factory={sub}, {desc})')
            elif k == 'choice':
                lit = ', '.join(repr(c) for c in m['choices'])
                lines.append(f'    {name}: Literal[{lit}] = Field({default!r}, {desc})')
            elif k in ('int', 'float'):
                b = ', '.join(
                    _bounds(m, 'pydantic')
                    + [desc, 'strict=True' if k == 'float' else 'strict=False']
                )
                extra = ', allow_inf_nan=False' if k == 'float' else ''
                lines.append(
                    f'    {name}: {k} = Field({default!r}, {b}{extra}, '
                    f'json_schema_extra={{"unit": {m.get("unit", "")!r}}})'
                )
            else:
                lines.append(f'    {name}: str = Field({default!r}, strict=True, {desc})')
        lines.append('')
    lines += [
        'ADAPTER = TypeAdapter(Config)',
        'def build(data): return ADAPTER.validate_python(data)',
    ]
    return '\n'.join(lines) + '\n'


def attrs_module() -> str:
    lines = ['import attrs', 'from attrs import validators as v', 'import cattrs', '']
    for cls in _records():
        lines += ['@attrs.frozen', f'class {cls.__name__}:']
        for name, default, m in _fields(cls):
            k = _kind(m)
            meta = f'metadata={{"doc": {m.get("doc", "")!r}, "unit": {m.get("unit", "")!r}}}'
            if k == 'record':
                sub = default.__name__
                lines.append(f'    {name}: {sub} = attrs.field(factory={sub}, {meta})')
            elif k == 'choice':
                lines.append(
                    f'    {name}: str = attrs.field(default={default!r}, '
                    f'validator=v.in_({m["choices"]!r}), {meta})'
                )
            elif k in ('int', 'float'):
                vals = ', '.join([f'v.instance_of({k})'] + _bounds(m, 'attrs'))
                lines.append(
                    f'    {name}: {k} = attrs.field(default={default!r}, '
                    f'converter={k}, validator=[{vals}], {meta})'
                )
            else:
                lines.append(
                    f'    {name}: str = attrs.field(default={default!r}, '
                    f'validator=v.instance_of(str), {meta})'
                )
        lines.append('')
    lines += [
        'CONVERTER = cattrs.Converter(forbid_extra_keys=True)',
        'def build(data): return CONVERTER.structure(data, Config)',
    ]
    return '\n'.join(lines) + '\n'


TIMED = """
import time
import rclpy  # a node has imported rclpy before its parameters
t0 = time.perf_counter()
{body}
print(time.perf_counter() - t0)
"""

BUILD = "from_mapping(Config, {'controller': {'k_p_y': 12.0}})"
PACKAGE = f'from tractor_hosm_ros.core.params import Config, from_mapping\n{BUILD}'
GENERATED = "import {module} as m\nm.build({{'controller': {{'k_p_y': 12.0}}}})"
BODIES = {
    'attrs (the package now)': PACKAGE,
    'pydantic v2 dataclasses (generated)': GENERATED.format(module='rec_pydantic'),
    'attrs + cattrs (generated)': GENERATED.format(module='rec_attrs'),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=15, help='fresh interpreters per variant')
    ap.add_argument(
        '--before',
        metavar='DIR',
        help='a checkout of the package before pydantic '
        '(hand-written dataclass validation), timed the same way',
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp)
        (folder / 'rec_pydantic.py').write_text(pydantic_module())
        (folder / 'rec_attrs.py').write_text(attrs_module())
        # the generated modules are found through PYTHONPATH, the package as installed
        env = {**os.environ, 'PYTHONPATH': tmp}
        print(
            f'{len(_records())} records, {len(params.parameter_specs())} parameters; '
            f'1-minute load average {os.getloadavg()[0]:.1f}; '
            f'median of {args.repeat} fresh interpreters (rclpy imported first)'
        )
        variants = [(name, body, tmp) for name, body in BODIES.items()]
        if args.before:  # a copy, so that its bytecode is cached like the others'
            shutil.copytree(
                pathlib.Path(args.before) / 'tractor_hosm_ros',
                folder / 'before' / 'tractor_hosm_ros',
            )
            variants.insert(
                0, ('dataclasses, hand-written (--before)', PACKAGE, str(folder / 'before'))
            )
        times: dict[str, list[float]] = {name: [] for name, _, _ in variants}
        for round_ in range(args.repeat + 1):  # interleaved; round 0 warms the caches
            for name, body, path in variants:
                env = {**os.environ, 'PYTHONPATH': path}
                out = subprocess.run(
                    [sys.executable, '-c', TIMED.format(body=body)],
                    check=True,
                    capture_output=True,
                    text=True,
                    env=env,
                    cwd=tmp,  # not the source tree: -c puts the current folder first
                )
                if round_:
                    times[name].append(float(out.stdout.split()[-1]))
        for name, t in times.items():
            print(
                f'  {name:40s} {1e3 * statistics.median(t):7.1f} ms  '
                f'(min {1e3 * min(t):.1f}, max {1e3 * max(t):.1f})'
            )
        print('error for controller.k_p_y = -1:')
        bad = "{'controller': {'k_p_y': -1.0}}"
        cases = (
            (
                'the package',
                f'from tractor_hosm_ros.core.params import Config, from_mapping\n'
                f'from_mapping(Config, {bad})',
            ),
            ('pydantic', f'import rec_pydantic as m\nm.build({bad})'),
            ('attrs + cattrs', f'import rec_attrs as m\nm.build({bad})'),
        )
        for name, body in cases:
            code = (
                'try:\n'
                + ''.join(f'    {line}\n' for line in body.splitlines())
                + 'except Exception as err:\n'
                '    print(str(err) if str(err) != repr(err) else "")\n'
                '    print(repr(err))\n'
            )
            out = subprocess.run(
                [sys.executable, '-c', code],
                capture_output=True,
                text=True,
                env={**os.environ, 'PYTHONPATH': tmp},
                cwd=tmp,
            )
            print(f'--- {name}\n{out.stdout.strip()}')


if __name__ == '__main__':
    main()
