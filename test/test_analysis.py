"""``tractor-hosm analyze`` and the analysis module: files, metrics, geometry, bad input."""

from __future__ import annotations

import json
import math
import shutil
import struct
import subprocess
import sys
import types

import numpy as np
import pytest

from tractor_hosm_ros import analysis
from tractor_hosm_ros.cli.main import main
from tractor_hosm_ros.core.errors import ExitCode, TractorHosmError
from tractor_hosm_ros.core.metrics import metrics_of_columns
from tractor_hosm_ros.core.params import load_config, to_mapping
from tractor_hosm_ros.core.plant import hitch_and_implement
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import COLUMNS, read_csv, write_csv

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
ESTIMATOR_FIGURES = {s.filename for s in analysis.FIGURES if s.needs_estimator}
ALL_FIGURES = {s.filename for s in analysis.FIGURES}


def simulate_run(tmp_path_factory, name, *args):
    d = tmp_path_factory.mktemp(name)
    csv_path, json_path = d / f'{name}.csv', d / f'{name}.json'
    assert (
        main(['simulate', '--quiet', '--csv', str(csv_path), '--json', str(json_path), *args]) == 0
    )
    return csv_path, json_path


@pytest.fixture(scope='module')
def hosm_run(tmp_path_factory):
    return simulate_run(tmp_path_factory, 'hosm', '--controller', 'hosm', '--duration', '3')


@pytest.fixture(scope='module')
def open_loop_run(tmp_path_factory):
    return simulate_run(tmp_path_factory, 'open', '--controller', 'none', '--duration', '3')


@pytest.fixture(scope='module')
def analysed(hosm_run, tmp_path_factory):
    """``tractor-hosm analyze`` of the HOSM run, with the summary found next to the CSV."""
    csv_path, _ = hosm_run
    out = tmp_path_factory.mktemp('hosm_out')
    code = main(['analyze', str(csv_path), '--out', str(out), '--quiet'])
    return code, out


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path
    assert data[12:16] == b'IHDR'
    width, height = struct.unpack('>II', data[16:24])
    return width, height, len(data)


@pytest.mark.slow
def test_analyze_writes_every_figure_metrics_and_report(analysed, capsys):
    code, out = analysed
    assert code == 0
    for name in ALL_FIGURES:
        width, height, size = png_size(out / name)
        assert width >= 600 and height >= 300, (name, width, height)
        assert size > 20_000, (name, size)  # a drawn figure, not an empty canvas
    for report in ('report.md', 'report.html'):
        text = (out / report).read_text(encoding='utf-8')
        for name in ALL_FIGURES:
            assert name in text, (report, name)
        assert 'rms_e_y_mps' not in text  # metrics are labelled for people
        assert 'RMS lateral-velocity error' in text
        assert 'vehicle.l_p_m' in text and '2.1' in text  # the configuration table
    html = (out / 'report.html').read_text(encoding='utf-8')
    for name in ALL_FIGURES:
        assert f'<img src="{name}"' in html


def test_metrics_json_equals_metrics_of_the_columns(analysed, hosm_run):
    _, out = analysed
    csv_path, json_path = hosm_run
    doc = json.loads((out / 'metrics.json').read_text())
    run_info = doc.pop('run')
    assert doc == metrics_of_columns(read_csv(csv_path), estimator=True)
    assert run_info['controller'] == 'hosm' and run_info['estimator'] is True
    assert run_info['config_source'] == str(json_path)  # found next to the CSV
    assert run_info['ticks'] == 3000 and run_info['period_s'] == pytest.approx(1e-3)
    assert run_info['summary']['success'] is True


def test_cli_prints_where_it_wrote(hosm_run, tmp_path, capsys):
    csv_path, _ = hosm_run
    out = tmp_path / 'report'
    assert main(['analyze', str(csv_path), '--out', str(out), '--report', 'md', '--dpi', '50']) == 0
    captured = capsys.readouterr()
    assert str(out / 'metrics.json') in captured.out
    assert str(out / 'report.md') in captured.out
    assert 'field_view.png' in captured.out
    assert 'Figure 5' in captured.err  # progress, one line per figure
    assert not (out / 'report.html').exists()


@pytest.mark.slow
def test_default_output_directory_is_next_to_the_run(hosm_run, tmp_path):
    csv_path, json_path = hosm_run
    local = tmp_path / 'run.csv'
    shutil.copy(csv_path, local)
    assert (
        main(
            [
                'analyze',
                str(local),
                '--json',
                str(json_path),
                '--quiet',
                '--dpi',
                '40',
                '--report',
                'md',
            ]
        )
        == 0
    )
    assert (tmp_path / 'run_analysis' / 'metrics.json').exists()


def test_run_without_estimator_skips_estimator_figures_with_a_note(open_loop_run, tmp_path, capsys):
    csv_path, _ = open_loop_run
    out = tmp_path / 'out'
    assert main(['analyze', str(csv_path), '--out', str(out), '--quiet', '--dpi', '50']) == 0
    written = {p.name for p in out.glob('*.png')}
    assert written == ALL_FIGURES - ESTIMATOR_FIGURES
    assert 'note:' in capsys.readouterr().out
    report = (out / 'report.md').read_text(encoding='utf-8')
    assert 'Figures 8 and 9' in report and 'no estimator' in report
    for name in ESTIMATOR_FIGURES:
        assert f']({name})' not in report
    doc = json.loads((out / 'metrics.json').read_text())
    assert doc['rms_chi2_minus_delta_y_after_1s'] is None
    assert doc['rms_delta_y_true_after_1s'] > 0.0  # the uncertainty is there all the same


def test_without_configuration_estimator_and_speed_come_from_the_columns(hosm_run, open_loop_run):
    for (csv_path, _), expected in ((hosm_run, True), (open_loop_run, False)):
        columns, _ = analysis.read_run_csv(csv_path)
        run = analysis.Run(columns=columns, config=None, source=str(csv_path))
        assert analysis.has_estimator(run, None) is expected
        m = analysis.run_metrics(run)
        assert m['run']['v_x_kmh'] == pytest.approx(7.0, rel=1e-6)
        assert m['run']['controller'] is None


def test_run_without_configuration_is_analysed_with_a_note(hosm_run, tmp_path):
    csv_path, _ = hosm_run
    columns, _ = analysis.read_run_csv(csv_path)
    run = analysis.Run(columns=columns, config=None, source=str(csv_path))
    result = analysis.analyze(run, tmp_path, dpi=40, reports=('md',))
    assert set(result.figures) == {s.name for s in analysis.FIGURES}
    assert any('no configuration' in n for n in result.notes)
    assert 'carries no configuration' in (tmp_path / 'report.md').read_text(encoding='utf-8')


def test_config_option_wins_over_the_summary(hosm_run, tmp_path):
    csv_path, json_path = hosm_run
    cfg_file = config_path('double_step.yaml')
    run = analysis.load_run(csv_path, summary_path=json_path, config_file=cfg_file)
    assert run.info['config_source'] == str(cfg_file)
    assert run.config == to_mapping(load_config(cfg_file))


def test_csv_reader_agrees_with_the_simulator_reader(hosm_run):
    csv_path, _ = hosm_run
    ours, ignored = analysis.read_run_csv(csv_path)
    theirs = read_csv(csv_path)
    assert ignored == [] and list(ours) == list(COLUMNS)
    for name in COLUMNS:
        np.testing.assert_array_equal(ours[name], theirs[name])


def _write_bad(tmp_path, kind):
    good = [','.join(COLUMNS)] + [','.join(['0.0'] * len(COLUMNS))] * 2
    lines = list(good)
    if kind == 'wrong header':
        lines[0] = lines[0].replace('yaw_rate_rps', 'yaw_rate')
    elif kind == 'truncated row':
        lines.append(','.join(['0.003'] * 7))
    elif kind == 'non-numeric':
        lines[2] = lines[2].replace('0.0', 'abc', 1)
    elif kind == 'non-finite':
        lines[2] = 'nan' + lines[2][3:]
    elif kind == 'empty':
        lines = []
    elif kind == 'header only':
        lines = lines[:1]
    elif kind == 'time not increasing':
        pass  # both rows at t = 0
    p = tmp_path / f'{kind.replace(" ", "_")}.csv'
    p.write_text('\n'.join(lines) + ('\n' if lines else ''), encoding='utf-8')
    return p


@pytest.mark.parametrize(
    'kind, message',
    [
        ('wrong header', r'missing column\(s\) yaw_rate_rps'),
        ('truncated row', rf':4: 7 values, the header has {len(COLUMNS)}'),
        ('non-numeric', r":3: column t_s: 'abc' is not a number"),
        ('non-finite', r':3: column t_s: value nan is not finite'),
        ('empty', r'empty file'),
        ('header only', r'no data rows'),
        ('time not increasing', r't_s does not increase at tick 1'),
    ],
)
def test_bad_csv_gives_a_clear_error_and_exit_status_2(tmp_path, capsys, kind, message):
    import re

    bad = _write_bad(tmp_path, kind)
    assert main(['analyze', str(bad), '--out', str(tmp_path / 'out'), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('error: ') and str(bad) in err
    assert re.search(message, err), err
    assert 'Traceback' not in err
    assert not (tmp_path / 'out' / 'metrics.json').exists()


@pytest.mark.parametrize(
    'case', ['missing run', 'unknown format', 'garbled summary', 'missing summary', 'bad config']
)
def test_bad_inputs_around_the_csv_exit_2(hosm_run, tmp_path, capsys, case):
    csv_path, _ = hosm_run
    args = ['analyze', str(csv_path), '--out', str(tmp_path / 'out'), '--quiet']
    expected = ''
    if case == 'missing run':
        args[1], expected = str(tmp_path / 'nope.csv'), 'does not exist'
    elif case == 'unknown format':
        other = tmp_path / 'run.txt'
        other.write_text('t_s\n0\n')
        args[1], expected = str(other), 'unknown run format'
    elif case == 'garbled summary':
        summary = tmp_path / 's.json'
        summary.write_text('{"config": {')
        args += ['--json', str(summary)]
        expected = 'not valid JSON'
    elif case == 'missing summary':
        args += ['--json', str(tmp_path / 'none.json')]
        expected = 'cannot read summary'
    elif case == 'bad config':
        summary = tmp_path / 's.json'
        summary.write_text(json.dumps({'config': {'vehicle': {'m_t_kg': -1.0}}}))
        local = tmp_path / 'r.csv'
        shutil.copy(csv_path, local)
        args[1] = str(local)
        args += ['--json', str(summary)]
        expected = 'm_t_kg'
    assert main(args) == 2
    err = capsys.readouterr().err
    assert expected in err and 'Traceback' not in err


def test_bad_csv_as_a_process_prints_no_traceback(tmp_path):
    bad = _write_bad(tmp_path, 'non-numeric')
    out = subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', 'analyze', str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert 'abc' in out.stderr and 'Traceback' not in out.stderr


def test_help_explains_the_command(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['analyze', '--help'])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for opt in ('--json', '--config', '--out', '--report', '--dpi', '--quiet', 'RUN'):
        assert opt in text
    for name in ALL_FIGURES | {'metrics.json', 'report.md', 'report.html'}:
        assert name in text
    with pytest.raises(SystemExit) as exit_info:
        main(['analyze', 'x.csv', '--dpi', '0'])
    assert exit_info.value.code == 2


# --- bags ------------------------------------------------------------------------------------


def test_bag_without_bag_reader_gives_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, 'tractor_hosm_ros.bag.io', None)
    bag = tmp_path / 'bag'
    bag.mkdir()
    with pytest.raises(analysis.RunDataError, match='cannot read rosbag2 bags'):
        analysis.load_run(bag)


def test_bag_directory_and_mcap_go_to_the_bag_reader(hosm_run, tmp_path, monkeypatch):
    csv_path, json_path = hosm_run
    columns = read_csv(csv_path)
    config = json.loads(json_path.read_text())['config']
    calls = []

    def read_columns(path):
        calls.append(path)
        return columns, config, {'path': str(path), 'topics': {'/tractor/twist': {'count': 17}}}

    monkeypatch.setitem(
        sys.modules, 'tractor_hosm_ros.bag.io', types.SimpleNamespace(read_columns=read_columns)
    )
    bag = tmp_path / 'bag'
    bag.mkdir()
    mcap = tmp_path / 'bag_0.mcap'
    mcap.write_bytes(b'')
    for path in (bag, mcap):
        run = analysis.load_run(path)
        assert run.info['config_source'] == 'rosbag2 (mcap)' and run.config == config
    assert calls == [bag, mcap]
    m = analysis.run_metrics(analysis.load_run(bag))
    assert m['run']['topics'] == {'/tractor/twist': 17}
    assert m['run']['format'] == 'rosbag2 (mcap)'
    assert analysis.default_out_dir(bag) == tmp_path / 'bag_analysis'


def test_bag_reader_errors_pass_through(tmp_path, monkeypatch):
    class BagError(TractorHosmError):
        exit_code = ExitCode.USAGE

    def read_columns(path):
        raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml)')

    monkeypatch.setitem(
        sys.modules, 'tractor_hosm_ros.bag.io', types.SimpleNamespace(read_columns=read_columns)
    )
    bag = tmp_path / 'bag'
    bag.mkdir()
    assert main(['analyze', str(bag), '--quiet']) == 2


# --- derived quantities ------------------------------------------------------------------


def test_vehicle_geometry_matches_the_plant_pose_function(hosm_run):
    csv_path, json_path = hosm_run
    cfg = load_config(config_path('double_step.yaml'))
    cols = read_csv(csv_path)
    geo = analysis.vehicle_geometry(cols, cfg)
    for k in (0, 1500, 2000, 2999):
        x = tuple(
            cols[n][k]
            for n in (
                'v_y_mps',
                'yaw_rate_rps',
                'implement_yaw_rate_rps',
                'hitch_angle_rad',
                'heading_rad',
                'x_m',
                'y_m',
            )
        )
        hx, hy, ix, iy, psi_i = hitch_and_implement(x, cfg.vehicle)
        np.testing.assert_allclose(geo.hitch[k], (hx, hy), atol=1e-12)
        np.testing.assert_allclose(geo.implement_cg[k], (ix, iy), atol=1e-12)
        assert geo.implement_heading_rad[k] == pytest.approx(psi_i, abs=1e-15)
    v = cfg.vehicle
    dist = np.hypot(*(geo.implement_axle - geo.hitch).T)
    np.testing.assert_allclose(dist, v.l_f_i_m + v.l_r_i_m, rtol=1e-12)
    np.testing.assert_allclose(
        np.hypot(*(geo.front_axle - geo.rear_axle).T), v.l_f_t_m + v.l_r_t_m, rtol=1e-12
    )


def test_lateral_offset_on_a_circle():
    radius, offset = 50.0, 0.7
    phi = np.linspace(0.0, 1.5, 2000)  # counter-clockwise: the centre is on the left
    path = radius * np.column_stack([np.sin(phi), 1.0 - np.cos(phi)])
    lag = 4.0
    inside = (radius - offset) * np.column_stack(
        [np.sin(phi - lag / radius), 1.0 - np.cos(phi - lag / radius)]
    )
    inside[:, 1] += offset
    got = analysis.lateral_offset_m(path, inside, lag_m=lag)
    # Points whose foot is on the path (not on its straight extension before the start):
    on_path = phi - lag / radius > 0.01
    np.testing.assert_allclose(got[on_path], offset, atol=1e-4)
    right = analysis.lateral_offset_m(
        path, path + 0.3 * np.column_stack([np.sin(phi), -np.cos(phi)])
    )
    np.testing.assert_allclose(right, -0.3, atol=1e-4)


def test_implement_cuts_inside_a_left_turn_by_the_nearest_distance(tmp_path_factory):
    csv_path, _ = simulate_run(
        tmp_path_factory, 'turn', '--controller', 'none', '--period', '0.01', '--duration', '12'
    )
    cfg = load_config(config_path('double_step.yaml'))
    cols = read_csv(csv_path)
    geo = analysis.vehicle_geometry(cols, cfg)
    v = cfg.vehicle
    off = analysis.lateral_offset_m(geo.cg, geo.implement_axle, v.l_p_m + v.l_f_i_m + v.l_r_i_m)
    t = cols['t_s']
    late = (t > 8.0) & (t < 12.0)  # settled in the left turn of the double step
    assert np.all(off[late] > 0.0)
    # Brute force: the nearest distance to the densely sampled tractor path.
    for k in np.flatnonzero(late)[::40]:
        d = np.min(np.hypot(*(geo.cg - geo.implement_axle[k]).T))
        assert abs(off[k]) == pytest.approx(d, abs=2e-3)


def test_ideal_path_of_a_steady_turn_is_a_circle():
    t = np.linspace(0.0, 20.0, 4001)
    v_x, omega = 2.0, 0.1
    cols = {
        't_s': t,
        'yaw_rate_ref_rps': np.full_like(t, omega),
        'v_y_ref_mps': np.zeros_like(t),
        'heading_rad': np.zeros_like(t),
        'x_m': np.zeros_like(t),
        'y_m': np.zeros_like(t),
    }
    path = analysis.ideal_path(cols, v_x)
    r = v_x / omega
    np.testing.assert_allclose(path[:, 0], r * np.sin(omega * t), atol=1e-4)
    np.testing.assert_allclose(path[:, 1], r * (1.0 - np.cos(omega * t)), atol=1e-4)


@pytest.mark.parametrize(
    'peak, unit, factor, shown',
    [
        (5.4e-5, 'm/s', 1e6, 'µm/s'),
        (3.0e4, 'N m', 1e-3, 'kN m'),
        (4.5e-3, 'deg/s', 1e3, '10⁻³ deg/s'),
        (0.5, 'm/s', 1.0, 'm/s'),
        (0.0, 'deg', 1.0, 'deg'),
        (2.5e-17, 'deg', 1.0, 'deg'),  # round-off of a zero command: not magnified
    ],
)
def test_scaled_unit(peak, unit, factor, shown):
    got_factor, got_shown = analysis.scaled_unit([np.array([0.0, -peak])], unit)
    assert got_factor == pytest.approx(factor) and got_shown == shown


def test_columns_are_checked(hosm_run):
    cols = dict(read_csv(hosm_run[0]))
    with pytest.raises(analysis.RunDataError, match='differ in length'):
        analysis.check_columns({**cols, 'x_m': cols['x_m'][:-1]}, 'bag')
    bad = cols['y_m'].copy()
    bad[7] = math.inf
    with pytest.raises(analysis.RunDataError, match='y_m is not finite at tick 7'):
        analysis.check_columns({**cols, 'y_m': bad}, 'bag')
    del cols['chi2_z']
    with pytest.raises(analysis.RunDataError, match='missing column'):
        analysis.check_columns(cols, 'bag')


def test_extra_csv_columns_are_ignored(hosm_run, tmp_path):
    cols = read_csv(hosm_run[0])
    p = write_csv(
        tmp_path / 'extra.csv', {**cols, 'note_x': cols['t_s'] * 0.0}, list(COLUMNS) + ['note_x']
    )
    run = analysis.load_run(p)
    assert run.info['ignored_columns'] == ['note_x'] and set(run.columns) == set(COLUMNS)
