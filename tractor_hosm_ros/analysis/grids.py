"""The named grids of ``tractor-hosm study --grid NAME``: the studies doc/study.md reports.

A grid gives the defaults of a :class:`~.study.StudySpec` (every option given on the command
line wins, ``--config`` is the base of every grid) and its own table. Every table takes its
ratio to no correction and its verdict from the study's cells (:mod:`.study`): one definition
for all of them.

- ``do-no-harm``: the by-wire default law (``controller.mode`` and ``controller.period_s`` of
  config/by_wire.yaml) against no correction on every shipped scenario with each sensor preset
  × each actuator preset in place of its own (its ground, speed, manoeuvre and implement kept;
  variants of equal parameters run once), 20 noise seeds.
- ``robustness``: the by-wire default and no correction on 1000 true plants (each factor of
  doc/model.md §8 uniform in [0.90, 1.10], plant seed 0), plant ``j`` with noise seed
  ``1 + j``, on the scenarios where correction matters.
- ``hosm-noise``: the paper law (``hosm`` at 1 ms) on the paper scenario (15 s) with white
  noise σ on the measured lateral velocity and σ/10 rad/s on the yaw rate, for each σ and each
  gain scale ``c`` of the super-twisting estimator (``λ₁ ·√c``, ``λ₂ · c``), 5 seeds: the
  estimator's error against the true lumped uncertainty and the tracking ratio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from ..core.params import load_config
from ..core.presets import PRESETS
from ..core.resources import BY_WIRE_CONFIG, config_path, scenario_names
from .study import Axis, StudyResult, no_correction_period

DEG = 180.0 / math.pi

CORRECTION_MATTERS = ('transport_40kmh', 'side_slope_wet', 'mu_drop')
"""Scenarios where correction matters (doc/study.md): the robustness grid's."""

TARGETS = {'transport_40kmh': 0.33, 'side_slope_wet': 0.33, 'mu_drop': 0.33}
"""Where correction matters: the ratio p95 asked for with rtk_ins sensors, typical actuators."""

NOISE_MPS = (0.0, 0.001, 0.003, 0.01, 0.03)
"""σ of the measured lateral velocity of the hosm-noise grid (m/s; the yaw rate's σ/10 rad/s)."""
GAIN_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
"""Scales ``c`` of the estimator's Lipschitz constant of the hosm-noise grid."""


def by_wire_law() -> tuple[str, float]:
    """The by-wire default law: mode and period of config/by_wire.yaml."""
    c = load_config(config_path(BY_WIRE_CONFIG)).controller
    return c.mode, c.period_s


def _law_against_none(config: str) -> tuple[tuple[str, float], tuple[str, float]]:
    """No correction and the by-wire default law, no correction at the period
    :func:`no_correction_period` gives on the base configuration file ``config``."""
    law = by_wire_law()
    return ('none', no_correction_period(load_config(config_path(config)), law[1])), law


@dataclass(frozen=True)
class Grid:
    """A named study: its spec defaults (from the base configuration file) and its table."""

    name: str
    summary: str
    defaults: Callable[[str], dict[str, Any]]
    table: Callable[[StudyResult], str]
    axes: dict[str, Callable[[str, tuple[float, ...]], Axis]] = field(default_factory=dict)
    """The grid's own varied dimensions: ``--vary NAME=V1,V2`` of one of them replaces its
    values (built from the base configuration file and the values)."""

    @property
    def markers(self) -> tuple[str, str]:
        """The Markdown lines between which ``--markdown FILE`` replaces the table."""
        return f'<!-- {self.name}:begin -->', f'<!-- {self.name}:end -->'


# --- do no harm -------------------------------------------------------------------------------


def _do_no_harm(config: str) -> dict[str, Any]:
    return {
        'scenarios': tuple(sorted(scenario_names())),
        'controllers': _law_against_none(config),
        'sensors': tuple(PRESETS['sensors']),
        'actuators': tuple(PRESETS['actuators']),
        'seeds': 20,
    }


def _do_no_harm_table(result: StudyResult) -> str:
    spec = result.spec
    law = next((m, p) for m, p in spec.controllers if m != 'none')
    none_s = next(p for m, p in spec.controllers if m == 'none')
    lines = [
        '| scenario | sensors | actuators | ratio median | ratio p95 | ratio worst | '
        'verdict | target |',
        '|---|---|---|---|---|---|---|---|',
    ]
    harm = []
    for (label, mode), cell in result.cells.items():
        if mode != law[0]:
            continue
        s, d = cell.summary(), cell.dims
        r = s['ratio']
        target = (
            TARGETS.get(d['scenario'])
            if (d['sensors'], d['actuators']) == ('rtk_ins', 'typical')
            else None
        )
        mark = (
            ''
            if target is None
            else (f'≤ {target}: ' + ('met' if r['p95'] <= target else 'not met'))
        )
        if r['p95'] > 1.0:
            harm.append(f'{d["scenario"]}/{d["sensors"]}/{d["actuators"]}')
        lines.append(
            f'| {d["scenario"]} | {d["sensors"]} | {d["actuators"]} | '
            f'{_f3(r["median"])} | {_f3(r["p95"])} | {_f3(r["worst"])} | '
            f'{s["verdict"]} | {mark} |'
        )
    last = spec.first_seed + spec.seeds - 1
    lines += [
        '',
        f'{len(result.descriptions)} variants, {spec.seeds} noise seeds each '
        f'({spec.first_seed}–{last}), law {law[0]} at {law[1] * 1e3:g} ms against none at '
        f'{none_s * 1e3:g} ms '
        f'on {spec.config}; ratio p95 > 1 in {len(harm)} variants'
        + (f' ({", ".join(harm)})' if harm else '')
        + f'; wall time {result.wall_time_s:.0f} s',
    ]
    return '\n'.join(lines)


# --- robustness -------------------------------------------------------------------------------


def _robustness(config: str) -> dict[str, Any]:
    return {
        'scenarios': CORRECTION_MATTERS,
        'controllers': _law_against_none(config),
        'plants': 1000,
        'plant_spread': 0.10,
        'plant_seed': 0,
        'seeds': 1,
        'first_seed': 1,
    }


def _robustness_table(result: StudyResult) -> str:
    spec = result.spec
    lines = [
        '| scenario | controller | RMS e_y (m/s) median / p95 / worst | RMS e_z (rad/s) '
        'median / p95 / worst | ratio to none median / p95 / worst | diverged |',
        '|---|---|---|---|---|---|',
    ]
    for (label, mode), cell in result.cells.items():
        s = cell.summary()
        ratio = '—' if mode == 'none' else _stats(s['ratio'])
        lines.append(
            f'| {label} | {cell.label} | {_stats(s["metrics"]["rms_e_y_mps"])} | '
            f'{_stats(s["metrics"]["rms_e_z_rps"])} | {ratio} | '
            f'{s["diverged"]}/{s["seeds"]} |'
        )
    spread = spec.plant_spread
    per = (
        f'plant j with noise seed {spec.first_seed} + j'
        if spec.seeds == 1
        else f'plant j with the {spec.seeds} noise seeds from {spec.first_seed} + {spec.seeds}j'
    )
    lines += [
        '',
        f'{spec.plants or spec.seeds} plants per scenario, each of the seven factors '
        f'of doc/model.md §8 uniform in [{1 - spread:.2f}, {1 + spread:.2f}] (plant seed '
        f'{spec.plant_seed}), {per}; the ratio is per run against no correction on the '
        f'same plant and seed; wall time {result.wall_time_s:.0f} s.',
    ]
    return '\n'.join(lines)


# --- the estimator under noise ----------------------------------------------------------------


def noise_axis(config: str, values: tuple[float, ...] = NOISE_MPS) -> Axis:
    """σ on the measured lateral velocity, σ/10 rad/s on the yaw rate."""
    return 'sigma_v_y_mps', tuple(
        (s, {'sensors.tractor_v_y.noise_std': s, 'sensors.tractor_yaw_rate.noise_std': s / 10.0})
        for s in values
    )


def gain_axis(config: str, scales: tuple[float, ...] = GAIN_SCALES) -> Axis:
    """The estimator's Lipschitz constant times ``c``: ``λ₁ ·√c``, ``λ₂ · c`` (both channels,
    from the gains of ``config``)."""
    e = load_config(config_path(config)).estimator
    return 'gain_scale', tuple(
        (
            c,
            {
                'estimator.lambda1_y': e.lambda1_y * c**0.5,
                'estimator.lambda2_y': e.lambda2_y * c,
                'estimator.lambda1_z': e.lambda1_z * c**0.5,
                'estimator.lambda2_z': e.lambda2_z * c,
            },
        )
        for c in scales
    )


def _hosm_noise(config: str) -> dict[str, Any]:
    return {
        'scenarios': ('paper',),
        'controllers': (('none', 0.001), ('hosm', 0.001)),
        'seeds': 5,
        'overrides': {'scenario.duration_s': 15.0},
        'vary': (noise_axis(config), gain_axis(config)),
    }


def _hosm_noise_table(result: StudyResult) -> str:
    spec = result.spec
    rows = []
    for (label, mode), cell in result.cells.items():
        if mode != 'hosm':
            continue
        s = cell.summary()
        m = s['metrics']
        rows.append(
            {
                'sigma': cell.dims.get('sigma_v_y_mps'),
                'c': cell.dims.get('gain_scale'),
                'label': label,
                'chi_y': _median(m['rms_chi2_minus_delta_y_after_1s']),
                'chi_z': _median(m['rms_chi2_minus_delta_z_after_1s']),
                'delta_y': _median(m['rms_delta_y_true_after_1s']),
                'ratio': s['ratio'],
                'diverged': f'{s["diverged"]}/{s["seeds"]}',
            }
        )
    lines = [
        '| σ v_y (m/s) | gain scale c | RMS χ₂,y − δ_y (m/s²) | RMS χ₂,z − δ_z (rad/s²) '
        '| ratio to none, median | worst | diverged |',
        '|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        same = [x for x in rows if x['sigma'] == r['sigma']]
        best = min(same, key=lambda x: x['chi_y'] if math.isfinite(x['chi_y']) else math.inf)
        star = ' **(best)**' if best is r else ''
        lines.append(
            f'| {r["sigma"]:g} | {r["c"]:g}{star} | {r["chi_y"]:.3g} | '
            f'{r["chi_z"]:.3g} | {r["ratio"]["median"]:.3g} | '
            f'{r["ratio"]["worst"]:.3g} | {r["diverged"]} |'
        )
    duration = next(iter(result.configs.values())).scenario.duration_s
    lines += [
        '',
        f'hosm at 1 ms on the paper scenario ({duration:g} s), {spec.seeds} noise '
        f'seeds per cell, yaw-rate noise σ/10 rad/s; RMS δ_y of the true plant '
        f'{rows[0]["delta_y"]:.3g} m/s²; wall time {result.wall_time_s:.0f} s'
        if rows
        else '(no hosm cell)',
    ]
    return '\n'.join(lines)


# --- helpers ----------------------------------------------------------------------------------


def _f3(v: float) -> str:
    return '∞' if math.isinf(v) else f'{v:.3f}'


def _g3(v: float) -> str:
    return '∞' if math.isinf(v) else f'{v:.3g}'


def _stats(st: dict[str, float] | None) -> str:
    if st is None:
        return '—'
    return f'{_g3(st["median"])} / {_g3(st["p95"])} / {_g3(st["worst"])}'


def _median(st: dict[str, float] | None) -> float:
    return math.nan if st is None else st['median']


GRIDS: dict[str, Grid] = {
    g.name: g
    for g in (
        Grid(
            'do-no-harm',
            'the by-wire default against none on every scenario x sensor preset x '
            'actuator preset, 20 seeds',
            _do_no_harm,
            _do_no_harm_table,
        ),
        Grid(
            'robustness',
            'the by-wire default and none on 1000 true plants (+-10 %) per scenario '
            'where correction matters',
            _robustness,
            _robustness_table,
        ),
        Grid(
            'hosm-noise',
            'hosm at 1 ms under measurement noise: 5 noise levels x 5 estimator gain '
            'scales, 5 seeds, 15 s (--vary sigma_v_y_mps=... or gain_scale=... picks others)',
            _hosm_noise,
            _hosm_noise_table,
            {'sigma_v_y_mps': noise_axis, 'gain_scale': gain_axis},
        ),
    )
}
"""The named grids, by name."""
