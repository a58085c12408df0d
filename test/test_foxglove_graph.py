"""The live Foxglove view of a graph run: real processes on an isolated DDS domain, real
WebSocket clients in their own processes, always torn down.

A client subscribes to every channel at once and decodes each payload from the advertised
``ros2msg`` schema; another leaves after a second. The run must still equal the offline
simulator, and the view must be on the simulated clock (by wire: the tractor's wall clock).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.simulate import COLUMNS, read_csv, simulate

pytest.importorskip('rclpy')
pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from graph_tools import assert_no_orphans, graph_env, launch, our_processes  # noqa: E402

DURATION = '1.6'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _client(url: str, out, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.bag.foxglove_client',
            url,
            '--json',
            str(out),
            '--connect-timeout',
            '120',
            '--seconds',
            '600',
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _launch_with_clients(
    tmp_path, env, *args: str
) -> tuple[subprocess.CompletedProcess, dict, dict]:
    port = free_port()
    url = f'ws://127.0.0.1:{port}'
    stayer = _client(url, tmp_path / 'all.json')
    leaver = _client(url, tmp_path / 'leaver.json', '--disconnect-after', '1')
    try:
        out = launch('--foxglove', '--foxglove-port', str(port), *args, env=env)
    finally:
        for c in (stayer, leaver):
            try:
                c.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                c.kill()
                c.communicate()
    seen = json.loads((tmp_path / 'all.json').read_text())
    left = json.loads((tmp_path / 'leaver.json').read_text())
    return out, seen, left


@pytest.mark.slow
def test_live_view_of_a_simulated_run(tmp_path):
    env = graph_env()
    csv_path = tmp_path / 'graph.csv'
    out, seen, left = _launch_with_clients(
        tmp_path, env, '--duration', DURATION, '--csv', str(csv_path)
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    assert 'Foxglove: open a connection to ws://127.0.0.1:' in out.stdout
    # The run with the server on, two clients, one leaving early, equals the offline run.
    cfg = with_overrides(
        load_config(config_path('double_step.yaml')), {'scenario.duration_s': float(DURATION)}
    )
    offline = simulate(cfg)
    graph = read_csv(csv_path)
    for name in COLUMNS:
        np.testing.assert_allclose(graph[name], offline[name], rtol=0, atol=1e-9, err_msg=name)
    assert not left['closed_by_server']  # it left on its own, during the run
    assert seen['closed_by_server']  # the stayer saw the server stop at the end
    topics = seen['topics']
    for name in (
        '/tractor/twist',
        '/controller/tracking_error',
        '/afs/steer_angle_cmd',
        '/rtv/yaw_moment_cmd',
        '/estimator/chi2',
        '/ground_truth/delta',
        '/odom',
        '/clock',
    ):
        t = topics[name]
        assert (t['encoding'], t['schema_encoding']) == ('cdr', 'ros2msg'), name
        assert t['count'] > 0 and t['errors'] == 0, name
        # On the simulated clock: log times inside the run's 1.6 s.
        assert 0 <= t['first_ns'] <= t['last_ns'] <= 1.6e9, name
    # Decoded from the advertised schema: a stamped message's header is its log time.
    twist = topics['/tractor/twist']
    stamp = twist['last']['header']['stamp']
    assert stamp['sec'] * 10**9 + stamp['nanosec'] == twist['last_ns']
    assert twist['last']['twist']['linear']['x'] > 1.0  # driving forward
    # Simulated time advances on the server's clock.
    times = seen['times_ns']
    assert times == sorted(times) and times[-1] - times[0] > 0.5e9 and times[-1] <= 1.6e9
    # Thinned: 1600 ticks, at most 50 per wall second of the run and the latched config.
    assert twist['count'] <= 50 * seen['wall_s'] + 5
    assert twist['count'] < 1600
    assert (
        topics['/controller/config']['last']['data'].startswith('#')
        or 'controller' in topics['/controller/config']['last']['data']
    )


@pytest.mark.slow
def test_live_view_by_wire_is_on_the_wall_clock(tmp_path):
    env = graph_env()
    t0 = time.time_ns()
    out, seen, _ = _launch_with_clients(tmp_path, env, '--stand-in', '--duration', '4')
    t1 = time.time_ns()
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    topics = seen['topics']
    for name in ('/controller/command_stamped', '/afs/steer_angle_cmd', '/diagnostics'):
        t = topics[name]
        assert t['count'] > 0 and t['errors'] == 0, name
        assert t0 <= t['first_ns'] <= t['last_ns'] <= t1, name  # the wall clock
    assert t0 <= seen['times_ns'][0] <= seen['times_ns'][-1] <= t1
    gate = topics['/diagnostics']['last']['status']
    assert any(s['name'] == 'controller_node: safety gate' for s in gate)


def test_port_in_use_starts_nothing(tmp_path):
    env = graph_env()
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        out = launch(
            '--foxglove',
            '--foxglove-port',
            str(port),
            '--log-dir',
            str(tmp_path / 'logs'),
            env=env,
            timeout=120,
        )
    assert out.returncode == 2, out.stdout + out.stderr
    assert out.stderr.strip().count('\n') == 0 and 'is in use' in out.stderr, out.stderr
    assert out.stdout == ''
    assert our_processes(env['ROS_DOMAIN_ID']) == []
    assert not (tmp_path / 'logs').exists()
