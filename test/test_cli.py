"""``tractor-hosm simulate``: options, outputs and error handling (run as a subprocess)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

from tractor_hosm_ros.core.simulate import COLUMNS


def run_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_help_explains_every_option():
    out = run_cli('simulate', '--help')
    assert out.returncode == 0
    for opt in (
        '--config',
        '--controller',
        '--plant',
        '--period',
        '--duration',
        '--csv',
        '--json',
        '--set',
    ):
        assert opt in out.stdout


def test_simulate_writes_csv_and_json(tmp_path):
    csv_path, json_path = tmp_path / 'run.csv', tmp_path / 'run.json'
    out = run_cli(
        'simulate',
        '--controller',
        'hosm',
        '--plant',
        'perturbed',
        '--period',
        '0.002',
        '--duration',
        '2',
        '--csv',
        str(csv_path),
        '--json',
        str(json_path),
        '--quiet',
    )
    assert out.returncode == 0, out.stderr
    assert str(csv_path) in out.stdout and 'lateral velocity error' in out.stdout
    with csv_path.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) == 1 + 1000
    summary = json.loads(json_path.read_text())
    for key in (
        'rms_e_y_mps',
        'max_abs_e_y_mps',
        'rms_e_z_rps',
        'max_abs_e_z_rps',
        'peak_afs_angle_rad',
        'peak_afs_force_n',
        'peak_yaw_moment_nm',
        'rms_chi2_minus_delta_y_after_1s',
        'rms_chi2_minus_delta_z_after_1s',
        'any_limit_saturated',
        'wall_time_s',
    ):
        assert key in summary
    assert summary['period_s'] == 0.002 and summary['controller'] == 'hosm'


def test_bad_input_gives_message_not_traceback(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    vehicle: {m_t_kg: -5.0}\n')
    out = run_cli('simulate', '--config', str(bad), '--quiet')
    assert out.returncode == 2
    assert 'm_t_kg' in out.stderr and '-5.0' in out.stderr
    assert 'Traceback' not in out.stderr
    out = run_cli('simulate', '--period', '-1')
    assert out.returncode == 2 and 'Traceback' not in out.stderr
    out = run_cli('simulate', '--config', str(tmp_path / 'missing.yaml'))
    assert out.returncode == 2 and 'missing.yaml' in out.stderr
    out = run_cli('simulate', '--set', 'controller.mode=fast', '--quiet')
    assert out.returncode == 2 and 'fast' in out.stderr


def test_divergence_exits_nonzero_with_message(tmp_path, monkeypatch, capsys):
    import tractor_hosm_ros.core.simulate as sim
    from tractor_hosm_ros.cli.main import main

    monkeypatch.setattr(sim, 'MAX_ABS_YAW_RATE_RPS', 0.1)
    code = main(
        [
            'simulate',
            '--controller',
            'pi',
            '--quiet',
            '--csv',
            str(tmp_path / 'div.csv'),
            '--set',
            'controller.limits.yaw_moment_max_nm=1e6',
            '--set',
            'controller.limits.yaw_moment_rate_max_nm_s=1e9',
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert 'diverged at t =' in err and 'Traceback' not in err
    assert (tmp_path / 'div.csv').stat().st_size > 0
