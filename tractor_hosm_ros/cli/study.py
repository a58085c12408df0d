"""``tractor-hosm study``: every study of the package in one command, on Dask workers.

The grid is scenarios × sensor presets × actuator presets × varied parameters × controllers on
noise seeds and true plants (:mod:`..analysis.study`), or a named grid
(:mod:`..analysis.grids`). Its cells run in chunks on a Dask LocalCluster of this machine or on
a running scheduler; each finished chunk is stored under ``--cells`` and reused by a rerun.
Writes the table as Markdown, the JSON document with every run, and a figure.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import sys
from typing import Any

from ..core.errors import ConfigError, ExitCode
from ..core.resources import DEFAULT_CONFIG, scenario_names
from .args import (
    BUS_LAWS,
    CONTROLLERS,
    ENGINE_CHOICES,
    int_at_least,
    override,
    positive_float,
)

HELP = (
    'every study: scenarios x presets x parameters x controllers over seeds and plants, '
    'ratio to no correction, on Dask workers'
)
DESCRIPTION = (
    'One command for every study. Run every scenario (default: all shipped ones, '
    'doc/conditions.md) with every controller (default none, pi and hosm at 1 ms, sampled '
    'and predictive at 10 ms) on N noise seeds (default 20), all '
    "seeds of a cell at once. Every metric is the true state's against the ideal tractor driven "
    'by the true inputs: RMS and max of e_y and e_z, peak hitch angle, implement off-tracking '
    "(its axle's lateral offset from the tractor's path), actuator use (peak AFS angle, RMS "
    "yaw moment, share of ticks at a limit) and the share of diverged runs. Each controller's "
    'ratio to no correction is, per seed, max(RMS e_y / RMS e_y(none), RMS e_z / RMS e_z(none)); '
    'a diverged run counts as infinite. Verdicts, the first that applies: diverges (a run '
    'diverged), at limits (the median run is held at an actuator limit more than half the '
    'time), harms (median ratio > 1), mixed (median <= 1 < p95), helps (p95 <= 1). '
    'One progress bar on stderr (cells done / total, runs per second, time left, failed '
    'cells); writes the Markdown table, a JSON file with every run and a figure.\n\n'
    "The grid: --sensors and --actuators put presets in place of each scenario's own, --vary "
    'NAME=V1,V2 (repeatable) runs the cross product of parameter values, --plants N runs N '
    'drawn true plants; --grid NAME gives the defaults of a named study (do-no-harm, '
    'robustness, hosm-noise; every option given wins, --config is the base of each). '
    'The cells run on Dask: --workers N processes on this machine (default: the CPUs '
    'available) or --cluster tcp://HOST:PORT, a running "dask scheduler" with "dask worker"s '
    '(doc/cluster.md). Every finished cell is stored under --cells, keyed by a hash of its '
    "parameters, seeds, plants, engine and the package's source, and a rerun reuses it.\n\n"
    'Exit status 0 when the study ran (divergences are results), 1 when a cell failed or the '
    'scheduler is unreachable or lost (finished cells kept), 2 for bad arguments, 130 '
    'interrupted (finished cells kept).'
)

MARKERS = ('<!-- study-table:begin -->', '<!-- study-table:end -->')


def _list(kind: str, known: tuple[str, ...] | list[str]) -> Any:
    def parse(text: str) -> list[str]:
        names = [t.strip() for t in text.split(',') if t.strip()]
        from ..core.scenarios import closest

        for n in names:
            if n not in known and not (kind == 'scenario' and pathlib.Path(n).is_file()):
                raise argparse.ArgumentTypeError(
                    f'unknown {kind} {n!r}{closest(n, list(known))} (known: {", ".join(known)})'
                )
        if not names:
            raise argparse.ArgumentTypeError(f'no {kind} in {text!r}')
        return names

    return parse


ADDRESS = re.compile(r'^(tcp|tls)://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$')


def _address(text: str) -> str:
    m = ADDRESS.match(text.strip())
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise argparse.ArgumentTypeError(
            f'bad scheduler address {text!r}: expected tcp://HOST:PORT (port 1-65535)'
        )
    return text.strip()


def _vary(text: str) -> tuple[str, tuple[Any, ...]]:
    from ..core.params import load_yaml

    name, eq, raw = text.partition('=')
    name = name.strip()
    if not eq or not name:
        raise argparse.ArgumentTypeError(f'--vary {text!r} is not of the form NAME=V1,V2,...')
    items = raw.split(',')
    if not raw.strip() or any(not item.strip() for item in items):
        raise argparse.ArgumentTypeError(
            f'--vary {text!r}: empty value in {raw!r} (expected NAME=V1,V2,...)'
        )
    values = tuple(load_yaml(item.strip()) for item in items)
    if len(set(map(repr, values))) != len(values):
        raise argparse.ArgumentTypeError(f'--vary {text!r}: a value is listed twice')
    return name, values


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``tractor-hosm study``."""
    from ..analysis.grids import GRIDS
    from ..core.presets import PRESETS

    grid = p.add_argument_group('the grid')
    grid.add_argument(
        '--grid',
        choices=tuple(GRIDS),
        metavar='NAME',
        help='a named study, its defaults under the options given: '
        + '; '.join(f'{g.name}: {g.summary}' for g in GRIDS.values()).replace('%', '%%'),
    )
    grid.add_argument(
        '--scenario',
        action='append',
        type=_list('scenario', scenario_names()),
        metavar='NAME[,NAME]',
        help='scenario(s): shipped names or files; repeatable or a comma list '
        f'(default: all shipped: {", ".join(scenario_names())})',
    )
    grid.add_argument(
        '--sensors',
        type=_list('sensors preset', tuple(PRESETS['sensors'])),
        metavar='PRESET[,PRESET]',
        help="sensor presets in place of each scenario's own, each a variant "
        f"({', '.join(PRESETS['sensors'])}; default: the scenario's own)",
    )
    grid.add_argument(
        '--actuators',
        type=_list('actuators preset', tuple(PRESETS['actuators'])),
        metavar='PRESET[,PRESET]',
        help="actuator presets in place of each scenario's own, each a variant "
        f"({', '.join(PRESETS['actuators'])}; default: the scenario's own)",
    )
    grid.add_argument(
        '--vary',
        action='append',
        type=_vary,
        default=[],
        metavar='NAME=V1,V2,...',
        help='run every value of a parameter (dotted name, YAML values), '
        'repeatable: the cross product, e.g. --vary scenario.v_x_kmh=7,12 '
        '--vary estimator.lambda2_z=5,10',
    )
    grid.add_argument(
        '--controller',
        action='append',
        type=_list('controller', CONTROLLERS),
        metavar='MODE[,MODE]',
        help=f'controller(s): {", ".join(CONTROLLERS)}; repeatable or a comma '
        'list (default: all; without none there is no ratio)',
    )
    grid.add_argument(
        '--seeds',
        type=int_at_least(1),
        default=None,
        metavar='N',
        help='noise seeds per cell, with --plants per plant (default 20)',
    )
    grid.add_argument(
        '--first-seed',
        type=int_at_least(0),
        default=None,
        metavar='S',
        help='the seeds are S, S+1, ... (default 1)',
    )
    grid.add_argument(
        '--period',
        type=positive_float,
        default=0.001,
        metavar='SECONDS',
        help='control period of none, pi and hosm (default 0.001, the paper)',
    )
    grid.add_argument(
        '--sampled-period',
        type=positive_float,
        default=0.01,
        metavar='SECONDS',
        help='control period of the bus laws, sampled and predictive (default '
        '0.01, their bus rate)',
    )
    grid.add_argument(
        '--plants',
        type=int_at_least(1),
        default=None,
        metavar='N',
        help='N true plants drawn with --plant-spread (default 0.10 with --plants)'
        ', plant i on the seeds S + i*SEEDS ... S + i*SEEDS + SEEDS - 1; the '
        'same plants for every cell',
    )
    grid.add_argument(
        '--plant-spread',
        type=float,
        default=None,
        metavar='FRACTION',
        help="0 (default): every seed on the configuration's true plant (the "
        "paper's perturbed plant); > 0: each plant factor uniform in "
        '[1 - spread, 1 + spread], without --plants one plant per seed',
    )
    grid.add_argument(
        '--plant-seed',
        type=int_at_least(0),
        default=None,
        metavar='S',
        help='seed of the plant draw (default 0)',
    )
    grid.add_argument(
        '--config',
        default=DEFAULT_CONFIG,
        metavar='FILE',
        help=f'base parameter file under every scenario and every grid (default {DEFAULT_CONFIG})',
    )
    grid.add_argument(
        '--set',
        action='append',
        type=override,
        default=[],
        metavar='NAME=VALUE',
        help='override a parameter in every scenario, applied after the '
        'scenario and before --vary (repeatable)',
    )
    grid.add_argument(
        '--engine',
        default=None,
        choices=ENGINE_CHOICES,
        help="the core's simulation engine (default: auto, the compiled kernels where they "
        "cover the run); part of every cell's key",
    )
    run = p.add_argument_group('where it runs')
    run.add_argument(
        '--workers',
        type=int_at_least(1),
        default=None,
        metavar='N',
        help='Dask worker processes on this machine, one thread each (default: the CPUs available)',
    )
    run.add_argument(
        '--cluster',
        type=_address,
        default=None,
        metavar='tcp://HOST:PORT',
        help='submit to the running Dask scheduler at this address instead (doc/cluster.md)',
    )
    run.add_argument(
        '--jobs',
        type=int_at_least(1),
        default=None,
        metavar='N',
        help='replaced by --workers N (still accepted, with a note)',
    )
    run.add_argument(
        '--chunk',
        type=int_at_least(1),
        default=None,
        metavar='RUNS',
        help='runs per task at most: a cell of more runs is split (default 50: seconds per task)',
    )
    run.add_argument(
        '--cells',
        default='out/study_cells',
        metavar='DIR',
        help='every finished cell is stored here and reused by a rerun (default out/study_cells)',
    )
    out = p.add_argument_group('output')
    out.add_argument(
        '--json',
        default=None,
        metavar='PATH',
        help='JSON output with every run (default out/study.json, out/GRID.json)',
    )
    out.add_argument(
        '--markdown',
        default=None,
        metavar='PATH',
        help='the table as Markdown (default out/study.md, out/GRID.md); if PATH '
        f'exists and has the lines {MARKERS[0]} and {MARKERS[1]} (with '
        '--grid: <!-- GRID:begin --> and <!-- GRID:end -->), only the part '
        'between them is replaced (how doc/study.md is kept current)',
    )
    out.add_argument(
        '--png', default=None, metavar='PATH', help='figure (default out/study.png, out/GRID.png)'
    )
    out.add_argument(
        '--no-png',
        dest='no_png',
        action='store_true',
        help='do not draw the figure (no matplotlib needed)',
    )
    out.add_argument('--quiet', action='store_true', help='no progress bar')


def _merged(groups: list[list[str]] | None) -> list[str]:
    out: list[str] = []
    for group in groups or []:
        out += [s for s in group if s not in out]
    return out


def build_spec(args: argparse.Namespace) -> Any:
    """The :class:`~..analysis.study.StudySpec` of the options over the grid's defaults."""
    from ..analysis.grids import GRIDS
    from ..analysis.study import StudySpec, parameter_axis

    base: dict[str, Any] = GRIDS[args.grid].defaults(args.config) if args.grid else {}
    spec: dict[str, Any] = {
        'scenarios': tuple(scenario_names()),
        'seeds': 20,
        'first_seed': 1,
        'plant_spread': 0.0,
        'plant_seed': 0,
        **base,
    }
    if args.scenario:
        spec['scenarios'] = tuple(_merged(args.scenario))
    if args.controller:
        spec['controllers'] = tuple(
            (m, args.sampled_period if m in BUS_LAWS else args.period)
            for m in _merged(args.controller)
        )
    elif 'controllers' not in spec:
        spec['controllers'] = tuple(
            (m, args.sampled_period if m in BUS_LAWS else args.period) for m in CONTROLLERS
        )
    for kind in ('sensors', 'actuators'):
        if getattr(args, kind):
            spec[kind] = tuple(getattr(args, kind))
    for name in ('seeds', 'first_seed', 'plants', 'plant_seed', 'engine', 'chunk'):
        if getattr(args, name) is not None:
            spec[name] = getattr(args, name)
    if args.plant_spread is not None:
        spec['plant_spread'] = args.plant_spread
    elif args.plants is not None:
        spec['plant_spread'] = 0.10
    if not 0.0 <= spec['plant_spread'] < 1.0:
        raise ConfigError(
            f'--plant-spread must be a fraction in [0, 1), got {spec["plant_spread"]:g}'
        )
    spec['overrides'] = {**spec.get('overrides', {}), **dict(args.set)}
    names = [name for name, _ in args.vary]
    for name in names:
        if names.count(name) > 1:
            raise ConfigError(f'--vary {name} is given twice (list all its values in one)')
    own = GRIDS[args.grid].axes if args.grid else {}
    vary = list(spec.get('vary', ()))
    for name, values in args.vary:
        if name in own:
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
                raise ConfigError(
                    f'--vary {name}: the values must be numbers, got {", ".join(map(str, values))}'
                )
            vary = [
                own[name](args.config, tuple(float(v) for v in values)) if axis[0] == name else axis
                for axis in vary
            ]
        else:
            vary.append(parameter_axis(name, values))
    spec['vary'] = tuple(vary)
    spec['config'] = args.config
    return StudySpec(**spec)


def cmd_study(args: argparse.Namespace) -> int:
    from ..analysis.grids import GRIDS
    from ..analysis.study import (
        describe,
        markdown_table,
        plan_study,
        run_study,
        study_document,
        write_table,
    )
    from ..analysis.study_engine import CellStore, default_workers

    if args.jobs is not None:
        print(
            f'note: --jobs is replaced by --workers (Dask worker processes); running with '
            f'--workers {args.jobs}',
            file=sys.stderr,
        )
        args.workers = args.workers or args.jobs
    if args.cluster and args.workers:
        raise ConfigError(
            '--workers starts workers on this machine, --cluster uses a running '
            "scheduler's: give one of them"
        )
    spec = build_spec(args)
    plan = plan_study(spec)  # every scenario, preset and parameter resolved: bad input is 2
    stem = args.grid or 'study'
    store = CellStore(args.cells)
    stored = sum(store.path(k).is_file() for k in plan.tasks)
    workers = args.workers or default_workers()
    where = (
        f'the Dask scheduler at {args.cluster}'
        if args.cluster
        else f'{workers} local Dask worker process{"es" if workers > 1 else ""}'
    )
    cells = len(plan.cells)
    print(
        f'study{" " + args.grid if args.grid else ""}: {len(plan.variants)} variants x '
        f'{len(spec.controllers)} controllers = {cells} cells of {spec.runs_per_cell} runs '
        f'({plan.runs} runs in {len(plan.tasks)} tasks), on {where}',
        flush=True,
    )
    print(f'reused {stored} of {len(plan.tasks)} cells (from {args.cells})', flush=True)
    client = cluster = bar = None
    try:
        if stored < len(plan.tasks):
            from ..analysis import study_engine

            if args.cluster:
                client = study_engine.connect(args.cluster)
            else:
                cluster, client = study_engine.start_local_cluster(workers)
        bar = _Bar(len(plan.tasks), stored, args.quiet)
        result = run_study(spec, client, args.cells, bar.update, plan)
    finally:
        if bar is not None:
            bar.close()
        _close(client, cluster)
    table = (GRIDS[args.grid].table if args.grid else markdown_table)(result)
    markers = GRIDS[args.grid].markers if args.grid else MARKERS
    caption = '' if args.grid else f'\n\n{describe(result)}.'
    print(table)
    if not args.grid:
        print(describe(result))
    json_path = pathlib.Path(args.json or f'out/{stem}.json')
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(study_document(result), indent=1) + '\n', encoding='utf-8')
    print(f'JSON: {json_path}')
    md_path = pathlib.Path(args.markdown or f'out/{stem}.md')
    replaced = write_table(md_path, table + caption, *markers)
    print(f'table: {md_path}{" (between its markers)" if replaced else ""}')
    if not args.no_png:
        from ..analysis.study_figures import plot_study

        print(f'figure: {plot_study(pathlib.Path(args.png or f"out/{stem}.png"), result)}')
    return ExitCode.OK


class _Bar:
    """One progress bar on stderr: cells done / total, runs per second, ETA, failures."""

    def __init__(self, total: int, reused: int, quiet: bool) -> None:
        from tqdm import tqdm  # type: ignore[import-untyped]

        self.bar = tqdm(
            total=total,
            initial=reused,
            unit='cell',
            desc='cells',
            file=sys.stderr,
            disable=quiet,
            dynamic_ncols=True,
            smoothing=0.1,
            bar_format='{desc} {n_fmt}/{total_fmt} |{bar}| {elapsed}<{remaining}{postfix}',
        )

    def update(self, p: Any) -> None:
        rate = p.runs_done / p.elapsed_s if p.elapsed_s > 0 else 0.0
        self.bar.set_postfix_str(f'{rate:.1f} runs/s, {p.failed} failed', refresh=False)
        self.bar.update(p.done - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def _close(client: Any, cluster: Any) -> None:
    import contextlib
    import logging

    logging.getLogger('distributed').setLevel(logging.CRITICAL)
    if client is not None:
        with contextlib.suppress(Exception):
            client.close()
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close(timeout=5)
