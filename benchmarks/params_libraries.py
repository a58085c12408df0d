"""Parameter records on three foundations: what a node pays to import them, how long the
declarations are, what a bad value says.

The same record tree as ``tractor_hosm_ros.core.params.Config`` (every record, field, default
and range) is written out as a module three ways: standard-library dataclasses with a
hand-written validator (the records before pydantic), pydantic v2 dataclasses, and attrs
classes structured by cattrs. Each module is imported, and one Config built from a
nested mapping, in a fresh interpreter that has imported rclpy first, as a node has; the
figure is the median wall time of that step over ``--repeat`` interpreters.

    python benchmarks/params_libraries.py [--repeat 15]

Needs pydantic, attrs and cattrs installed (``pip install attrs cattrs``; pydantic is a
dependency of the package).
"""

from __future__ import annotations

import argparse
import os
import dataclasses
import pathlib
import statistics
import subprocess
import sys
import tempfile

from tractor_hosm_ros.core import params


def _records() -> list[type]:
    """Every record class of Config, leaves first."""
    seen: list[type] = []

    def walk(cls: type) -> None:
        for f in dataclasses.fields(cls):
            if f.default_factory is not dataclasses.MISSING:
                sub = f.default_factory()
                if dataclasses.is_dataclass(sub) and type(sub) not in seen:
                    walk(type(sub))
        if cls not in seen:
            seen.append(cls)
    walk(params.Config)
    return seen


def _kind(f: dataclasses.Field) -> str:
    m = f.metadata
    if f.default_factory is not dataclasses.MISSING:
        return 'record'
    if 'choices' in m:
        return 'choice'
    if m.get('integer'):
        return 'int'
    if 'lo' in m:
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
    lines = ['from typing import Literal',
             'from pydantic import Field, TypeAdapter',
             'from pydantic.dataclasses import dataclass', '']
    for cls in _records():
        lines += ['@dataclass(frozen=True, config={"extra": "forbid"})', f'class {cls.__name__}:']
        for f in dataclasses.fields(cls):
            k, m = _kind(f), f.metadata
            desc = f'description={m.get("doc", "")!r}'
            if k == 'record':
                sub = type(f.default_factory()).__name__
                lines.append(f'    {f.name}: {sub} = Field(default_factory={sub}, {desc})')
            elif k == 'choice':
                lit = ', '.join(repr(c) for c in m['choices'])
                lines.append(f'    {f.name}: Literal[{lit}] = Field({f.default!r}, {desc})')
            elif k in ('int', 'float'):
                b = ', '.join(_bounds(m, 'pydantic') + [desc, 'strict=True' if k == 'float'
                                                        else 'strict=False'])
                extra = ', allow_inf_nan=False' if k == 'float' else ''
                lines.append(f'    {f.name}: {k} = Field({f.default!r}, {b}{extra}, '
                             f'json_schema_extra={{"unit": {m.get("unit", "")!r}}})')
            else:
                lines.append(f'    {f.name}: str = Field({f.default!r}, strict=True, {desc})')
        lines.append('')
    lines += ['ADAPTER = TypeAdapter(Config)', 'def build(data): return ADAPTER.validate_python(data)']
    return '\n'.join(lines) + '\n'


def attrs_module() -> str:
    lines = ['import attrs', 'from attrs import validators as v', 'import cattrs', '']
    for cls in _records():
        lines += ['@attrs.frozen', f'class {cls.__name__}:']
        for f in dataclasses.fields(cls):
            k, m = _kind(f), f.metadata
            meta = f'metadata={{"doc": {m.get("doc", "")!r}, "unit": {m.get("unit", "")!r}}}'
            if k == 'record':
                sub = type(f.default_factory()).__name__
                lines.append(f'    {f.name}: {sub} = attrs.field(factory={sub}, {meta})')
            elif k == 'choice':
                lines.append(f'    {f.name}: str = attrs.field(default={f.default!r}, '
                             f'validator=v.in_({m["choices"]!r}), {meta})')
            elif k in ('int', 'float'):
                vals = ', '.join([f'v.instance_of({k})'] + _bounds(m, 'attrs'))
                lines.append(f'    {f.name}: {k} = attrs.field(default={f.default!r}, '
                             f'converter={k}, validator=[{vals}], {meta})')
            else:
                lines.append(f'    {f.name}: str = attrs.field(default={f.default!r}, '
                             f'validator=v.instance_of(str), {meta})')
        lines.append('')
    lines += ['CONVERTER = cattrs.Converter(forbid_extra_keys=True)',
              'def build(data): return CONVERTER.structure(data, Config)']
    return '\n'.join(lines) + '\n'


TIMED = '''
import sys, time
sys.path.insert(0, {folder!r})
import rclpy  # a node has imported rclpy before its parameters
t0 = time.perf_counter()
{body}
print(time.perf_counter() - t0)
'''

BODIES = {
    'dataclasses (hand-written validation)':
        'from tractor_hosm_ros.core.params import Config, from_mapping\n'
        "from_mapping(Config, {'controller': {'k_p_y': 12.0}})",
    'pydantic v2 dataclasses':
        "import rec_pydantic as m\nm.build({'controller': {'k_p_y': 12.0}})",
    'attrs + cattrs':
        "import rec_attrs as m\nm.build({'controller': {'k_p_y': 12.0}})",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=15, help='fresh interpreters per variant')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = pathlib.Path(tmp)
        (folder / 'rec_pydantic.py').write_text(pydantic_module())
        (folder / 'rec_attrs.py').write_text(attrs_module())
        print(f'{len(_records())} records, {len(params.parameter_specs())} parameters; '
              f'1-minute load average {os.getloadavg()[0]:.1f}; '
              f'median of {args.repeat} fresh interpreters (rclpy imported first)')
        for name, body in BODIES.items():
            code = TIMED.format(folder=tmp, body=body)
            times = []
            for _ in range(args.repeat):
                out = subprocess.run([sys.executable, '-c', code], check=True,
                                     capture_output=True, text=True).stdout
                times.append(float(out.split()[-1]))
            print(f'  {name:40s} {1e3 * statistics.median(times):7.1f} ms  '
                  f'(min {1e3 * min(times):.1f}, max {1e3 * max(times):.1f})')
        print('error for controller.k_p_y = -1:')
        for name, mod in (('pydantic', 'rec_pydantic'), ('attrs + cattrs', 'rec_attrs')):
            code = (f'import sys; sys.path.insert(0, {tmp!r}); import {mod} as m\n'
                    "try:\n    m.build({'controller': {'k_p_y': -1.0}})\n"
                    'except Exception as err:\n'
                    '    import traceback; print(repr(err)); print(str(err))\n')
            out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
            print(f'--- {name}\n{out.stdout.strip()}')


if __name__ == '__main__':
    main()
