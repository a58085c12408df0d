"""tractor-hosm compare: one row per controller and period, with the run's own metrics."""

from __future__ import annotations

import pytest

from tractor_hosm_ros.analysis.compare import HEADER, compare_table
from tractor_hosm_ros.cli.main import main
from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import simulate


def test_rows_are_the_runs_metrics() -> None:
    cfg = with_overrides(load_config(config_path()), {'scenario.duration_s': 2.0})
    rows = [('none', 0.001), ('hosm', 0.002)]
    lines = compare_table(cfg, model_setting=True, rows=rows, workers=1).splitlines()
    assert lines[:2] == HEADER.splitlines()
    body = lines[2:]
    assert [line.split(' | ')[:3] for line in body] == [
        ['| none', '1 ms', 'as configured'],
        ['| hosm', '2 ms', 'as configured'],
        ['| none', '1 ms', 'held δ_d, explicit λ=2'],
        ['| hosm', '2 ms', 'held δ_d, explicit λ=2'],
    ]
    hosm = simulate(
        with_overrides(cfg, {'controller.mode': 'hosm', 'controller.period_s': 0.002})
    ).metrics
    assert body[1].split(' | ')[3] == f'{hosm["rms_e_y_mps"]:.1e}'
    assert body[0].split(' | ')[7] == '0.000'  # no correction: no AFS angle


def test_bad_override_is_refused_before_any_run(capsys) -> None:
    assert main(['compare', '--set', 'controller.k_p_y=-1']) == 2
    err = capsys.readouterr().err
    assert 'controller.k_p_y = -1.0 is outside the allowed range' in err
    assert 'simulating' not in err


@pytest.mark.parametrize(
    'argv, message',
    [
        (['slope-bound', '--reserve', '1.5'], 'each value must be in (0, 1]'),
        (['slope-bound', '--step-s', '0'], 'outside the range [0.001, 10] s'),
    ],
)
def test_slope_bound_refuses_bad_arguments(argv: list[str], message: str, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2 and message in capsys.readouterr().err
