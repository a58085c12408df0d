"""The node graph: real processes on an isolated DDS domain, always torn down.

Each test gets its own ROS_DOMAIN_ID and localhost-only discovery; a final check scans /proc
for any process of ours left on that domain.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.simulate import COLUMNS, read_csv, simulate
from tractor_hosm_ros.resources import config_path

pytest.importorskip('rclpy')

from graph_tools import assert_no_orphans, graph_env, launch, our_processes  # noqa: E402


DURATION = '1.6'  # covers the start of the double step at 1 s and its ramp


@pytest.fixture(scope='module')
def offline():
    cfg = with_overrides(load_config(config_path('double_step.yaml')),
                         {'scenario.duration_s': float(DURATION)})
    return simulate(cfg)


@pytest.mark.parametrize('single', [False, True], ids=['multi-process', 'single-process'])
def test_graph_equals_offline_simulator_and_is_deterministic(tmp_path, offline, single):
    runs = []
    for i in range(2):
        env = graph_env()
        csv_path = tmp_path / f'graph{i}.csv'
        out = launch('--duration', DURATION, '--csv', str(csv_path),
                     *(['--single-process'] if single else []), env=env)
        assert out.returncode == 0, out.stdout + out.stderr
        assert 'over the ROS graph' in out.stdout
        assert_no_orphans(env)
        runs.append(read_csv(csv_path))
    for name in COLUMNS:
        # Same trajectory as the offline simulator (heading via a quaternion: 1e-15 level).
        np.testing.assert_allclose(runs[0][name], offline[name], rtol=0, atol=1e-9,
                                   err_msg=name)
        # Two graph runs are identical.
        np.testing.assert_array_equal(runs[0][name], runs[1][name], err_msg=name)
    assert np.max(np.abs(offline['yaw_moment_nm'])) > 100.0  # the controller did act


def test_bad_parameter_refuses_to_start_and_names_it(tmp_path):
    env = graph_env()
    bad = tmp_path / 'bad.yaml'
    text = config_path('double_step.yaml').read_text()
    bad.write_text(text.replace('k_p_y: 10.0', 'k_p_y: -3.0'))
    out = launch('--config', str(bad), env=env, timeout=60)
    assert out.returncode != 0
    assert 'k_p_y' in out.stderr and 'Traceback' not in out.stderr
    assert_no_orphans(env)


def test_node_refuses_a_bad_node_parameter_by_name():
    """A node-specific option out of its allowed set: refusal naming it, exit status 2."""
    env = graph_env()
    proc = subprocess.run(
        [sys.executable, '-m', 'tractor_hosm_ros.sim_node', '--ros-args', '--params-file',
         str(config_path('double_step.yaml')), '-p', 'mode:=turbo'],
        env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'mode' in proc.stderr and 'turbo' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_node_that_dies_early_stops_the_rest(tmp_path):
    env = graph_env()
    proc = subprocess.Popen([sys.executable, '-m', 'tractor_hosm_ros.launch', '--duration',
                             '30', '--log-dir', str(tmp_path)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        victim = None
        while victim is None and time.monotonic() < deadline:
            time.sleep(0.5)
            log = tmp_path / 'sim_node.log'
            started = log.exists()
            for pid, cmd in our_processes(env['ROS_DOMAIN_ID']):
                if 'tractor_hosm_ros.controller_node' in cmd and started:
                    victim = pid
        assert victim is not None, 'controller_node never started'
        time.sleep(2.0)  # let it run a while
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1
    assert 'controller_node exited early' in stderr
    assert_no_orphans(env)
