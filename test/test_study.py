"""``tractor-hosm study``: each cell equals the single runs of its seeds, the ratio and verdict
rules, and the command's outputs and errors."""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from tractor_hosm_ros.analysis.geometry import implement_off_tracking_m
from tractor_hosm_ros.analysis.study import (
    STUDY_METRICS,
    Cell,
    StudySpec,
    _add_ratios,
    _quantiles,
    parameter_axis,
    plan_study,
    run_cell,
    run_study,
    scenario_config,
    study_factors,
    study_runs,
    variants,
)
from tractor_hosm_ros.core.montecarlo import draw_factors, sample_config
from tractor_hosm_ros.core.simulate import simulate

SHORT = {'scenario.duration_s': 1.5}


def run_cli(*args: str, cwd: pathlib.Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', 'study', *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


@pytest.mark.parametrize(
    'scenario, mode, period',
    [('paper_low_cost', 'hosm', 0.001), ('side_slope_wet', 'sampled', 0.01)],
)
def test_a_cell_is_the_single_runs_of_its_seeds(scenario: str, mode: str, period: float) -> None:
    spec = StudySpec((scenario,), seeds=3, first_seed=11, overrides=SHORT)
    cfg, _ = scenario_config(spec, scenario)
    factors = study_factors(spec, cfg)
    seeds = np.array([11, 12, 13])
    cell = run_cell(cfg, scenario, mode, period, factors, seeds)
    assert not cell.diverged.any()
    for j, seed in enumerate(seeds):
        single_cfg = sample_config(cfg, factors[j], int(seed))
        from tractor_hosm_ros.core.params import with_overrides

        single = simulate(
            with_overrides(single_cfg, {'controller.mode': mode, 'controller.period_s': period})
        )
        for name in (
            'rms_e_y_mps',
            'max_abs_e_y_mps',
            'rms_e_z_rps',
            'max_abs_e_z_rps',
            'max_abs_hitch_angle_rad',
            'peak_afs_angle_rad',
            'rms_yaw_moment_nm',
        ):
            assert cell.metrics[name][j] == pytest.approx(
                single.metrics[name], rel=1e-9, abs=1e-9
            ), (name, j)
        # The off-tracking of the pose recorded every 10 ms.
        every = max(1, round(0.01 / period))
        pose = {
            k: single.columns[k][::every] for k in ('x_m', 'y_m', 'heading_rad', 'hitch_angle_rad')
        }
        want = np.max(np.abs(implement_off_tracking_m(pose, cfg)))
        assert cell.metrics['max_abs_off_tracking_m'][j] == pytest.approx(want, rel=1e-9)
    # Different seeds, different noise: the cell is not one run repeated.
    assert np.ptp(cell.metrics['rms_e_z_rps']) > 0.0


def _cell(
    mode: str,
    e_y: list[float],
    e_z: list[float],
    diverged: list[bool] | None = None,
    saturated: float = 0.0,
) -> Cell:
    n = len(e_y)
    metrics = {name: np.full(n, 1.0) for name in STUDY_METRICS}
    metrics['rms_e_y_mps'] = np.array(e_y)
    metrics['rms_e_z_rps'] = np.array(e_z)
    metrics['saturated_tick_share'] = np.full(n, saturated)
    div = np.array(diverged or [False] * n)
    for v in metrics.values():
        v[div] = np.nan
    return Cell('s', mode, 0.001, np.arange(n), div, np.full(n, np.nan), [''] * n, metrics, 0.0)


def _ratios(cells: dict[str, Cell]) -> dict[tuple[str, str], Cell]:
    keyed = {('s', m): c for m, c in cells.items()}
    _add_ratios(keyed, StudySpec(('s',), tuple((m, 0.001) for m in cells)))
    return keyed


def test_ratio_is_the_worse_channel_per_seed_and_a_divergence_is_infinite() -> None:
    cells = _ratios(
        {
            'none': _cell('none', [1.0, 2.0, 4.0], [1.0, 1.0, 1.0]),
            'pi': _cell('pi', [0.5, 1.0, 1.0], [0.1, 3.0, 0.5]),
            'hosm': _cell('hosm', [0.5, 1.0, 1.0], [0.1, 0.1, 0.1], [False, True, False]),
        }
    )
    np.testing.assert_allclose(cells[('s', 'pi')].ratio, [0.5, 3.0, 0.5])
    np.testing.assert_allclose(cells[('s', 'pi')].ratio_y, [0.5, 0.5, 0.25])
    assert list(cells[('s', 'hosm')].ratio) == [0.5, math.inf, 0.25]
    np.testing.assert_allclose(cells[('s', 'none')].ratio, 1.0)


def test_quantiles_with_infinite_ratios() -> None:
    assert _quantiles(np.array([1.0, 2.0, 3.0])) == (2.0, pytest.approx(2.9))
    # The median of 4 with the largest infinite is finite, the 95th percentile is not.
    assert _quantiles(np.array([1.0, 2.0, 3.0, math.inf])) == (2.5, math.inf)
    assert _quantiles(np.array([math.inf] * 3)) == (math.inf, math.inf)


@pytest.mark.parametrize(
    'cell, verdict',
    [
        (_cell('pi', [0.1] * 4, [0.1] * 4), 'helps'),
        (_cell('pi', [0.1, 0.1, 0.1, 5.0], [0.1] * 4), 'mixed'),
        (_cell('pi', [2.0] * 4, [0.1] * 4), 'harms'),
        (_cell('pi', [0.1] * 4, [0.1] * 4, saturated=0.6), 'at limits'),
        (_cell('pi', [0.1] * 4, [0.1] * 4, [False, False, False, True]), 'diverges'),
    ],
)
def test_verdicts(cell: Cell, verdict: str) -> None:
    keyed = _ratios({'none': _cell('none', [1.0] * 4, [1.0] * 4), 'pi': cell})
    assert keyed[('s', 'pi')].verdict() == verdict


def test_chunks_of_a_cell_give_the_cell() -> None:
    # A cell cut into tasks of one run is the cell run at once: a run's numbers do not depend
    # on the runs it is batched with.
    spec = StudySpec(
        ('paper_rtk',),
        (('none', 0.001), ('pi', 0.001)),
        seeds=3,
        overrides={'scenario.duration_s': 0.5},
    )
    one, split = run_study(spec), run_study(replace(spec, chunk=1))
    assert split.tasks == 6 and one.tasks == 2
    for key, cell in one.cells.items():
        for name, values in cell.metrics.items():
            np.testing.assert_array_equal(values, split.cells[key].metrics[name])
        np.testing.assert_array_equal(cell.ratio, split.cells[key].ratio)


def test_a_rerun_reuses_every_cell_and_a_change_runs_again(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tractor_hosm_ros.analysis import study_engine

    spec = StudySpec(
        ('paper_rtk',),
        (('none', 0.001), ('pi', 0.001)),
        seeds=2,
        overrides={'scenario.duration_s': 0.3},
    )
    first = run_study(spec, cells_dir=tmp_path)
    assert (first.reused, first.tasks) == (0, 2) and len(list(tmp_path.glob('*.npz'))) == 2
    again = run_study(spec, cells_dir=tmp_path)
    assert again.reused == 2
    for key, cell in first.cells.items():
        for name, values in cell.metrics.items():
            np.testing.assert_array_equal(values, again.cells[key].metrics[name])
    # A parameter, a seed or the engine changes the key of what it touches.
    assert (
        run_study(replace(spec, overrides={'scenario.duration_s': 0.31}), cells_dir=tmp_path).reused
        == 0
    )
    assert run_study(replace(spec, first_seed=2), cells_dir=tmp_path).reused == 0
    plan = plan_study(spec)
    task = next(iter(plan.tasks.values()))
    assert replace(task, engine='other').key('x') != task.key('x')
    # So does the package's source, whatever its version string says.
    monkeypatch.setattr(study_engine, '_DIGEST', 'f' * 64)
    assert run_study(spec, cells_dir=tmp_path).reused == 0


def test_presets_and_varied_parameters_make_the_cross_product_of_variants() -> None:
    spec = StudySpec(
        ('mu_drop', 'paper', 'paper_rtk'),
        (('none', 0.001),),
        seeds=1,
        sensors=('ideal', 'rtk_ins'),
        actuators=('typical',),
        vary=(parameter_axis('scenario.v_x_kmh', (5.0, 9.0)),),
        overrides={'scenario.duration_s': 0.2},
    )
    found = variants(spec)
    # paper and paper_rtk differ only in their presets: with the presets replaced they are
    # one variant (the first name kept).
    assert [v.label for v in found] == [
        'mu_drop/ideal/typical scenario.v_x_kmh=5.0',
        'mu_drop/ideal/typical scenario.v_x_kmh=9.0',
        'mu_drop/rtk_ins/typical scenario.v_x_kmh=5.0',
        'mu_drop/rtk_ins/typical scenario.v_x_kmh=9.0',
        'paper/ideal/typical scenario.v_x_kmh=5.0',
        'paper/ideal/typical scenario.v_x_kmh=9.0',
        'paper/rtk_ins/typical scenario.v_x_kmh=5.0',
        'paper/rtk_ins/typical scenario.v_x_kmh=9.0',
    ]
    v = found[3]
    assert v.cfg.scenario.v_x_kmh == 9.0 and v.dims['sensors'] == 'rtk_ins'
    assert v.cfg.sensors.tractor_v_y.noise_std == pytest.approx(0.03)  # the rtk_ins preset
    assert v.cfg.actuators == found[0].cfg.actuators


def test_plants_each_on_their_own_seeds() -> None:
    spec = StudySpec(
        ('paper',),
        (('none', 0.001),),
        seeds=2,
        first_seed=5,
        plants=3,
        plant_spread=0.1,
        plant_seed=4,
    )
    factors, seeds = study_runs(spec, variants(spec)[0].cfg)
    drawn = draw_factors(3, 0.1, 4)
    np.testing.assert_array_equal(factors, np.repeat(drawn, 2, axis=0))
    assert list(seeds) == [5, 6, 7, 8, 9, 10]


def test_command_writes_table_json_figure_and_keeps_the_doc_around_the_markers(
    tmp_path: pathlib.Path,
) -> None:
    doc = tmp_path / 'study.md'
    doc.write_text(
        '# Study\n\nbefore\n<!-- study-table:begin -->\nold\n<!-- study-table:end -->\nafter\n'
    )
    # 1.5 s: the first steering step starts at 1 s, before it nothing is to be tracked.
    out = run_cli(
        '--scenario',
        'paper_rtk,paper',
        '--controller',
        'none,pi',
        '--seeds',
        '2',
        '--set',
        'scenario.duration_s=1.5',
        '--workers',
        '1',
        '--cells',
        str(tmp_path / 'cells'),
        '--json',
        str(tmp_path / 's.json'),
        '--markdown',
        str(doc),
        '--png',
        str(tmp_path / 's.png'),
    )
    assert out.returncode == 0, out.stderr
    assert 'cells 4/4' in out.stderr and 'runs/s, 0 failed' in out.stderr  # progress
    assert 'reused 0 of 4 cells' in out.stdout
    text = doc.read_text()
    assert text.startswith('# Study\n\nbefore\n<!-- study-table:begin -->\n| scenario |')
    assert text.endswith('<!-- study-table:end -->\nafter\n') and 'old' not in text
    rows = [line for line in text.splitlines() if line.startswith('| paper')]
    assert len(rows) == 4
    data = json.loads((tmp_path / 's.json').read_text())
    assert [c['controller'] for c in data['cells']] == ['none', 'pi', 'none', 'pi']
    pi = data['cells'][1]
    assert len(pi['per_seed']['ratio']) == 2 and pi['ratio']['median'] > 1.0  # pi harms
    assert (tmp_path / 's.png').stat().st_size > 10_000


def test_help_explains_the_grid_the_engine_and_the_named_grids() -> None:
    out = run_cli('-h')
    assert out.returncode == 0, out.stderr
    text = ' '.join(out.stdout.split())
    for option in (
        '--grid',
        '--sensors',
        '--actuators',
        '--vary',
        '--plants',
        '--workers',
        '--cluster',
        '--cells',
        '--jobs',
        'do-no-harm',
        'robustness',
        'hosm-noise',
    ):
        assert option in text, option


@pytest.mark.parametrize(
    'args, message',
    [
        (('--scenario', 'papr'), "unknown scenario 'papr'; did you mean paper?"),
        (('--controller', 'lqr'), "unknown controller 'lqr'"),
        (('--sensors', 'rtk'), "unknown sensors preset 'rtk'; did you mean rtk_ins?"),
        (('--actuators', 'typical,quick'), "unknown actuators preset 'quick'"),
        (('--seeds', '0'), "'0' must be an integer >= 1"),
        (('--plant-spread', '1.5'), '--plant-spread must be a fraction in [0, 1), got 1.5'),
        (('--set', 'controller.kp=1'), 'unknown parameter controller.kp; did you mean'),
        (('--vary', 'estimator.lambda2_q=1,2'), 'unknown parameter estimator.lambda2_q'),
        (('--vary', 'scenario.v_x_kmh='), "--vary 'scenario.v_x_kmh=': empty value"),
        (('--vary', 'scenario.v_x_kmh=5,,7'), "empty value in '5,,7'"),
        (('--vary', 'scenario.v_x_kmh'), 'is not of the form NAME=V1,V2,...'),
        (('--vary', 'scenario.v_x_kmh=-3'), 'scenario.v_x_kmh'),
        (('--cluster', 'localhost:8786'), "bad scheduler address 'localhost:8786'"),
        (('--cluster', 'tcp://127.0.0.1:99999'), 'bad scheduler address'),
        (
            ('--grid', 'do-no-harm', '--scenario', 'mu_drop', '--vary', 'gain_scale=1'),
            'unknown parameter gain_scale',
        ),
        (('--grid', 'hosm-noise', '--vary', 'gain_scale=big'), 'the values must be numbers'),
    ],
)
def test_bad_input_is_one_line_before_anything_runs(
    args: tuple[str, ...], message: str, tmp_path: pathlib.Path
) -> None:
    out = run_cli(
        *args,
        '--seeds' if '--seeds' not in args else '--quiet',
        *(('1',) if '--seeds' not in args else ()),
        '--json',
        str(tmp_path / 'j'),
        '--cells',
        str(tmp_path / 'cells'),
        '--no-png',
    )
    assert out.returncode == 2, out.stderr
    # One line says what is wrong (argparse puts its usage before it).
    last = out.stderr.strip().splitlines()[-1]
    assert message in last and 'Traceback' not in out.stderr
    assert 'reused' not in out.stdout and not (tmp_path / 'cells').exists()
