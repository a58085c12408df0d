"""Do no harm: the by-wire default law against no correction on every scenario with every
sensor and actuator preset.

Each shipped scenario (config/scenarios) is run as it is and with each combination of the
sensor presets and actuator presets of core/presets.py in place of its own (its ground,
speed, manoeuvre and implement kept), on the base configuration ``--config`` as
``tractor-hosm study`` does (default double_step.yaml; config/by_wire.yaml is the one a
by-wire tractor runs); variants with equal parameters are run once. Every variant runs the
by-wire default (``controller.mode`` and ``controller.period_s`` of config/by_wire.yaml) and
no correction on the same noise seeds, through the study's own code (analysis/study.py); no
correction at the period :func:`no_correction_period` gives for the base (the law's where the
base holds the driver's angle per period). The ratio is the study's: per seed,
max(RMS e_y / RMS e_y(none), RMS e_z / RMS e_z(none)) of the true state against the ideal
tractor.

Writes a Markdown table (between ``<!-- do-no-harm:begin -->`` and ``<!-- do-no-harm:end
-->`` if the file has them) and a JSON file with every seed's ratio; prints one line per
variant as it completes. Exit status 0 when it ran (a harm is a result), 2 for bad arguments.

    python scripts/do_no_harm.py --config by_wire.yaml --seeds 20 --jobs 2 --markdown doc/study.md --json out/do_no_harm.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np
import yaml

from tractor_hosm_ros.analysis.study import (
    StudySpec,
    default_jobs,
    no_correction_period,
    run_study,
    write_table,
)
from tractor_hosm_ros.core.errors import ConfigError
from tractor_hosm_ros.core.params import load_config
from tractor_hosm_ros.core.presets import PRESETS
from tractor_hosm_ros.core.resources import config_path, scenario_names, scenario_path
from tractor_hosm_ros.core.scenarios import read_scenario, resolve

BEGIN, END = '<!-- do-no-harm:begin -->', '<!-- do-no-harm:end -->'
TARGETS = {'transport_40kmh': 0.33, 'side_slope_wet': 0.33, 'mu_drop': 0.33}
"""Where correction matters: the ratio asked for with rtk_ins sensors, typical actuators."""


def variants(names: list[str], out: pathlib.Path) -> list[tuple[str, str, str, pathlib.Path]]:
    """``(scenario, sensors, actuators, file)`` of every distinct variant."""
    seen: dict[str, str] = {}
    rows = []
    for name in names:
        base = read_scenario(scenario_path(name))
        for sensors in PRESETS['sensors']:
            for actuators in PRESETS['actuators']:
                doc = {'description': base.description, 'sensors': sensors,
                       'actuators': actuators, 'parameters': dict(base.parameters)}
                if 'implement' in base.presets:
                    doc['implement'] = base.presets['implement']
                key = json.dumps({k: v for k, v in doc.items() if k != 'description'},
                                 sort_keys=True, default=str)
                if key in seen:
                    continue
                seen[key] = name
                path = out / f'{name}__{sensors}__{actuators}.yaml'
                path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding='utf-8')
                rows.append((name, sensors, actuators, path))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=20, help='noise seeds per cell (default 20)')
    ap.add_argument('--first-seed', type=int, default=1,
                    help='first noise seed (default 1: seeds 1..SEEDS; another value checks '
                         'seeds the table was not made with)')
    ap.add_argument('--scenario', action='append', default=None,
                    help='shipped scenario(s) (default: all), repeatable')
    ap.add_argument('--config', default='double_step.yaml', metavar='FILE',
                    help='base parameter file under every variant, a shipped name or a path '
                         '(default double_step.yaml, as tractor-hosm study; by_wire.yaml: the '
                         'by-wire tractor, its driver\'s angle held per bus sample)')
    ap.add_argument('--jobs', type=int, default=default_jobs(), help='worker processes')
    ap.add_argument('--markdown', default='out/do_no_harm.md', help='Markdown table')
    ap.add_argument('--json', default='out/do_no_harm.json', help='every seed\'s ratio')
    args = ap.parse_args(argv)
    shipped = scenario_names()
    names = args.scenario or sorted(shipped)
    unknown = [n for n in names if n not in shipped]
    if unknown or args.seeds < 1 or args.first_seed < 0:
        print(f'error: unknown scenario {", ".join(unknown)} (known: {", ".join(shipped)})'
              if unknown else 'error: --seeds must be at least 1 and --first-seed at least 0',
              file=sys.stderr)
        return 2
    bw = load_config(config_path('by_wire.yaml')).controller
    law = (bw.mode, bw.period_s)
    try:
        none = ('none', no_correction_period(resolve(args.config).cfg, law[1]))
    except ConfigError as err:
        print(f'error: {err}', file=sys.stderr)
        return 2
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rows = variants(names, pathlib.Path(tmp))
        print(f'{len(rows)} variants on {args.config} x (none {none[1] * 1e3:g} ms, {law[0]} '
              f'{law[1] * 1e3:g} ms), {args.seeds} seeds, {args.jobs} jobs', file=sys.stderr,
              flush=True)
        spec = StudySpec(scenarios=tuple(str(p) for *_, p in rows),
                         controllers=(none, law), seeds=args.seeds,
                         first_seed=args.first_seed, config=args.config)

        def progress(done, total, cell, elapsed):
            print(f'  [{done:3d}/{total}] {pathlib.Path(cell.scenario).stem} {cell.label}: '
                  f'{elapsed:.0f} s',
                  file=sys.stderr, flush=True)
        result = run_study(spec, jobs=args.jobs, progress=progress)
    table = ['| scenario | sensors | actuators | ratio median | ratio p95 | ratio worst | '
             'verdict | target |', '|---|---|---|---|---|---|---|---|']
    doc = []
    worst_harm = []
    for (name, sensors, actuators, path) in rows:
        cell = result.cell(str(path), law[0])
        r = np.asarray(cell.ratio, dtype=float)
        med, p95, worst = (float(np.median(r)), float(np.percentile(r, 95)), float(r.max()))
        target = TARGETS.get(name) if (sensors, actuators) == ('rtk_ins', 'typical') else None
        mark = '' if target is None else (f'≤ {target}: ' + ('met' if p95 <= target
                                                              else 'not met'))
        if p95 > 1.0:
            worst_harm.append(f'{name}/{sensors}/{actuators}')
        table.append(f'| {name} | {sensors} | {actuators} | {med:.3f} | {p95:.3f} | '
                     f'{worst:.3f} | {cell.verdict()} | {mark} |')
        doc.append({'scenario': name, 'sensors': sensors, 'actuators': actuators,
                    'law': law[0], 'period_s': law[1], 'none_period_s': none[1],
                    'ratios': r.tolist(),
                    'verdict': cell.verdict()})
        print(table[-1], flush=True)
    last = args.first_seed + args.seeds - 1
    summary = (f'{len(rows)} variants, {args.seeds} noise seeds each '
               f'({args.first_seed}–{last}), on {args.config}, law {law[0]} at '
               f'{law[1] * 1e3:g} ms against none at {none[1] * 1e3:g} ms; ratio p95 > 1 in '
               f'{len(worst_harm)} variants' + (f' ({", ".join(worst_harm)})' if worst_harm
                                                else '')
               + f'; wall time {time.perf_counter() - start:.0f} s with {args.jobs} jobs')
    text = '\n'.join(table) + '\n\n' + summary + '\n'
    md = pathlib.Path(args.markdown)
    write_table(md, text.rstrip('\n'), BEGIN, END)
    js = pathlib.Path(args.json)
    js.parent.mkdir(parents=True, exist_ok=True)
    js.write_text(json.dumps({'config': args.config, 'seeds': args.seeds,
                              'first_seed': args.first_seed,
                              'variants': doc}, indent=1),
                  encoding='utf-8')
    print(summary)
    print(f'table: {md}\nJSON: {js}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
