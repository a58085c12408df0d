"""``tractor-hosm montecarlo``: options, outputs, reproducibility and errors (subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def run_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', 'montecarlo', *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_help_explains_every_option():
    out = run_cli('--help')
    assert out.returncode == 0
    for opt in (
        '--samples',
        '--spread',
        '--controller',
        '--seed',
        '--config',
        '--period',
        '--sampled-period',
        '--duration',
        '--set',
        '--json',
        '--png',
        '--no-png',
        '--quiet',
    ):
        assert opt in out.stdout
    text = ' '.join(out.stdout.split())
    assert 'uniformly in [1 - spread, 1 + spread]' in text and 'diverged' in text


def test_study_prints_table_and_writes_json_and_png(tmp_path):
    js, png = tmp_path / 'mc.json', tmp_path / 'mc.png'
    out = run_cli(
        '--samples',
        '3',
        '--duration',
        '0.5',
        '--controller',
        'hosm',
        '--controller',
        'none,pi',
        '--seed',
        '4',
        '--json',
        str(js),
        '--png',
        str(png),
    )
    assert out.returncode == 0, out.stderr
    assert 'Traceback' not in out.stderr
    assert '%' in out.stderr  # progress goes to stderr
    for text in (
        'hosm at 1 ms: 3 plants, 0 diverged',
        'none at 1 ms',
        'pi at 1 ms',
        'RMS e_y (m/s)',
        'max |e_z| (rad/s)',
        'peak yaw moment (N m)',
        'median',
        'p95',
        'worst',
    ):
        assert text in out.stdout, text
    doc = json.loads(js.read_text())
    assert doc['study']['samples'] == 3 and doc['study']['seed'] == 4
    assert [c['controller'] for c in doc['controllers']] == ['hosm', 'none', 'pi']
    assert len(doc['factors']) == 3 and len(doc['factors'][0]) == len(doc['factor_names']) == 7
    assert all(0.9 <= f <= 1.1 for row in doc['factors'] for f in row)
    hosm = doc['controllers'][0]
    assert hosm['diverged'] == 0 and hosm['diverged_share'] == 0.0
    stats = hosm['metrics']['rms_e_y_mps']
    assert stats['unit'] == 'm/s'
    per = sorted(hosm['per_sample']['rms_e_y_mps'])
    assert stats['median'] == pytest.approx(per[1]) and stats['worst'] == pytest.approx(per[2])
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_same_seed_same_numbers(tmp_path):
    docs = []
    for name in ('a', 'b'):
        path = tmp_path / f'{name}.json'
        out = run_cli(
            '--samples',
            '2',
            '--duration',
            '0.3',
            '--controller',
            'sampled',
            '--seed',
            '9',
            '--json',
            str(path),
            '--no-png',
            '--quiet',
        )
        assert out.returncode == 0, out.stderr
        assert out.stderr == ''
        docs.append(json.loads(path.read_text()))
    a, b = (d['controllers'][0] for d in docs)
    assert docs[0]['factors'] == docs[1]['factors']
    assert a['per_sample'] == b['per_sample'] and a['metrics'] == b['metrics']


@pytest.mark.parametrize(
    'args, needle',
    [
        (('--samples', '0'), "argument --samples: '0' must be an integer >= 1"),
        (('--samples', 'many'), "argument --samples: 'many' is not an integer"),
        (('--spread', '1.5'), "argument --spread: '1.5' must be a fraction in [0, 1)"),
        (('--controller', 'hosm,fast'), 'unknown controller fast'),
        (('--seed', '-1'), "argument --seed: '-1' must be an integer >= 0"),
        (('--period', '0'), 'argument --period'),
        (('--config', 'missing.yaml'), 'missing.yaml'),
        (('--set', 'controller.k_p_y=-3'), 'k_p_y'),
    ],
)
def test_bad_arguments_give_a_message_not_a_traceback(tmp_path, args, needle):
    rest = ['--duration', '0.1', '--no-png', '--quiet', '--json', str(tmp_path / 'x.json')]
    if '--samples' not in args:
        rest += ['--samples', '2']
    out = run_cli(*args, *rest)
    assert out.returncode == 2
    assert needle in out.stderr, out.stderr
    assert 'Traceback' not in out.stderr
