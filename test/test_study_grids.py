"""The named grids of ``tractor-hosm study --grid``: each computes, on a small case, what the
study it replaces computed its own way (variant files and the study's cells for do-no-harm,
``tractor-hosm montecarlo`` for robustness, batches with the estimator's gains scaled for
hosm-noise), and its table is made of those numbers."""

from __future__ import annotations

import json
import pathlib
from typing import Any

import numpy as np
import pytest
import yaml

from tractor_hosm_ros.analysis.grids import GRIDS, by_wire_law
from tractor_hosm_ros.analysis.study import StudyResult, run_study
from tractor_hosm_ros.cli.main import build_parser, main as cli_main
from tractor_hosm_ros.cli.study import build_spec
from tractor_hosm_ros.core.montecarlo import FACTOR_NAMES, simulate_batch
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.presets import PRESETS
from tractor_hosm_ros.core.resources import config_path, scenario_path
from tractor_hosm_ros.core.scenarios import read_scenario, resolve

pytestmark = pytest.mark.slow


def grid(*argv: str) -> StudyResult:
    """The study of a command line, run in this process."""
    return run_study(build_spec(build_parser().parse_args(['study', *argv])))


def ratio(run: Any, none: Any) -> np.ndarray:
    """The ratio to no correction as the scripts computed it."""
    m, n = run.metrics, none.metrics
    with np.errstate(divide='ignore', invalid='ignore'):
        r = np.maximum(
            np.asarray(m['rms_e_y_mps']) / np.asarray(n['rms_e_y_mps']),
            np.asarray(m['rms_e_z_rps']) / np.asarray(n['rms_e_z_rps']),
        )
    return np.where(run.diverged, np.inf, r)


def true_plant(cfg: Any, n: int) -> np.ndarray:
    tf = cfg.plant.true_factors
    return np.tile([getattr(tf, name) for name in FACTOR_NAMES], (n, 1))


def test_do_no_harm_is_the_variant_files_run_against_none(tmp_path: pathlib.Path) -> None:
    names, sensors, actuators = ['mu_drop', 'paper', 'paper_rtk'], ['ideal', 'rtk_ins'], ['typical']
    result = grid(
        '--grid',
        'do-no-harm',
        '--scenario',
        ','.join(names),
        '--sensors',
        ','.join(sensors),
        '--actuators',
        ','.join(actuators),
        '--seeds',
        '2',
        '--set',
        'scenario.duration_s=1.5',
    )
    law = by_wire_law()
    seeds = 1 + np.arange(2)
    # The variant files as the do-no-harm study wrote them: presets replaced, the rest kept,
    # a variant of equal content run once.
    seen, rows = set(), []
    for name in names:
        base = read_scenario(scenario_path(name))
        for s in sensors:
            for a in actuators:
                doc = {
                    'description': base.description,
                    'sensors': s,
                    'actuators': a,
                    'parameters': {**base.parameters, 'scenario.duration_s': 1.5},
                }
                if 'implement' in base.presets:
                    doc['implement'] = base.presets['implement']
                key = json.dumps(
                    {k: v for k, v in doc.items() if k != 'description'},
                    sort_keys=True,
                    default=str,
                )
                if key in seen:
                    continue
                seen.add(key)
                path = tmp_path / f'{name}__{s}__{a}.yaml'
                path.write_text(yaml.safe_dump(doc), encoding='utf-8')
                rows.append((name, s, a, path))
    got = [
        (c.dims['scenario'], c.dims['sensors'], c.dims['actuators'])
        for (_, mode), c in result.cells.items()
        if mode == law[0]
    ]
    assert got == [(n, s, a) for n, s, a, _ in rows]
    for (name, s, a, path), cell in zip(
        rows, (c for (_, m), c in result.cells.items() if m == law[0])
    ):
        cfg = resolve('double_step.yaml', str(path)).cfg
        f = true_plant(cfg, 2)
        runs = {
            mode: simulate_batch(
                with_overrides(cfg, {'controller.mode': mode, 'controller.period_s': period}),
                f,
                seeds=seeds,
            )
            for mode, period in (('none', 0.001), law)
        }
        np.testing.assert_allclose(cell.ratio, ratio(runs[law[0]], runs['none']), rtol=1e-12)
    table = GRIDS['do-no-harm'].table(result)
    first = next(c for (_, m), c in result.cells.items() if m == law[0])
    assert f'| mu_drop | ideal | typical | {np.median(first.ratio):.3f} |' in table
    assert '| mu_drop | rtk_ins | typical |' in table and '≤ 0.33: ' in table


def test_robustness_is_the_montecarlo_of_each_scenario(tmp_path: pathlib.Path) -> None:
    result = grid(
        '--grid',
        'robustness',
        '--scenario',
        'mu_drop',
        '--plants',
        '3',
        '--set',
        'scenario.duration_s=1.5',
    )
    law = by_wire_law()
    path = tmp_path / 'mu_drop.json'
    assert (
        cli_main(
            [
                'montecarlo',
                '--scenario',
                'mu_drop',
                '--controller',
                f'none,{law[0]}',
                '--samples',
                '3',
                '--noise-seed',
                '1',
                '--sampled-period',
                str(law[1]),
                '--set',
                'scenario.duration_s=1.5',
                '--json',
                str(path),
                '--no-png',
                '--quiet',
            ]
        )
        == 0
    )
    mc = {c['controller']: c['per_sample'] for c in json.loads(path.read_text())['controllers']}
    for mode in ('none', law[0]):
        cell = result.cell('mu_drop', mode)
        for name in ('rms_e_y_mps', 'rms_e_z_rps'):
            np.testing.assert_allclose(cell.metrics[name], mc[mode][name], rtol=1e-12)
    want = np.maximum(
        np.asarray(mc[law[0]]['rms_e_y_mps']) / np.asarray(mc['none']['rms_e_y_mps']),
        np.asarray(mc[law[0]]['rms_e_z_rps']) / np.asarray(mc['none']['rms_e_z_rps']),
    )
    np.testing.assert_allclose(result.cell('mu_drop', law[0]).ratio, want, rtol=1e-12)
    table = GRIDS['robustness'].table(result)
    assert f'| mu_drop | {law[0]} {law[1] * 1e3:g} ms |' in table and '| 0/3 |' in table
    assert '3 plants per scenario' in table and 'plant j with noise seed 1 + j' in table


def test_hosm_noise_is_the_estimator_gains_and_noise_scan() -> None:
    sigmas, scales = (0.0, 0.01), (0.5, 2.0)
    result = grid(
        '--grid',
        'hosm-noise',
        '--seeds',
        '2',
        '--set',
        'scenario.duration_s=1.5',
        '--vary',
        'sigma_v_y_mps=0,0.01',
        '--vary',
        'gain_scale=0.5,2',
    )
    base = with_overrides(
        load_config(config_path('double_step.yaml')), {'scenario.duration_s': 1.5}
    )
    e, seeds, f = base.estimator, 1 + np.arange(2), true_plant(base, 2)
    cells = [c for (_, m), c in result.cells.items() if m == 'hosm']
    assert [(c.dims['sigma_v_y_mps'], c.dims['gain_scale']) for c in cells] == [
        (s, c) for s in sigmas for c in scales
    ]
    table = GRIDS['hosm-noise'].table(result)
    for cell in cells:
        sigma, c = cell.dims['sigma_v_y_mps'], cell.dims['gain_scale']
        cfg = with_overrides(
            base,
            {
                'sensors.tractor_v_y.noise_std': sigma,
                'sensors.tractor_yaw_rate.noise_std': sigma / 10.0,
            },
        )
        none = simulate_batch(with_overrides(cfg, {'controller.mode': 'none'}), f, seeds=seeds)
        run = simulate_batch(
            with_overrides(
                cfg,
                {
                    'estimator.lambda1_y': e.lambda1_y * c**0.5,
                    'estimator.lambda2_y': e.lambda2_y * c,
                    'estimator.lambda1_z': e.lambda1_z * c**0.5,
                    'estimator.lambda2_z': e.lambda2_z * c,
                },
            ),
            f,
            seeds=seeds,
        )
        np.testing.assert_allclose(cell.ratio, ratio(run, none), rtol=1e-12)
        chi_y = float(np.nanmedian(run.metrics['rms_chi2_minus_delta_y_after_1s']))
        assert cell.summary()['metrics']['rms_chi2_minus_delta_y_after_1s'][
            'median'
        ] == pytest.approx(chi_y, rel=1e-12)
        assert f'| {sigma:g} | {c:g}' in table and f'{chi_y:.3g}' in table


def test_every_grid_has_its_markers_and_presets_exist() -> None:
    assert set(GRIDS) == {'do-no-harm', 'robustness', 'hosm-noise'}
    assert GRIDS['do-no-harm'].markers == ('<!-- do-no-harm:begin -->', '<!-- do-no-harm:end -->')
    spec = build_spec(build_parser().parse_args(['study', '--grid', 'do-no-harm']))
    assert spec.sensors == tuple(PRESETS['sensors']) and len(spec.scenarios) == 7
    assert spec.controllers == (('none', 0.001), by_wire_law())
