"""The node graph: real processes on an isolated DDS domain, always torn down.

Each test gets its own ROS_DOMAIN_ID and localhost-only discovery; a final check scans /proc
for any process of ours left on that domain.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from tractor_hosm_ros.core.params import load_config, with_overrides
from tractor_hosm_ros.core.resources import config_path
from tractor_hosm_ros.core.scenarios import resolve
from tractor_hosm_ros.core.simulate import COLUMNS, read_csv, simulate

pytest.importorskip('rclpy')

from graph_tools import (
    assert_no_orphans,
    graph_env,
    launch,  # noqa: E402
    our_processes,
    wait_for,
)

DURATION = '1.2'  # covers the start of the double step at 1 s and its ramp (0.125 s)


@pytest.fixture(scope='module')
def offline(paper_run):
    """The offline simulator over the shared paper run's duration (test/conftest.py)."""
    cfg = with_overrides(
        load_config(config_path('double_step.yaml')), {'scenario.duration_s': paper_run.duration_s}
    )
    return simulate(cfg)


@pytest.mark.slow
@pytest.mark.parametrize('single', [False, True], ids=['multi-process', 'single-process'])
def test_graph_equals_offline_simulator_and_is_deterministic(tmp_path, paper_run, offline, single):
    """The session's shared paper run and one more run, multi- or single-process: each
    equals the offline simulator to 1e-9 on every CSV column, and the two are identical."""
    env = graph_env()
    csv_path = tmp_path / 'graph.csv'
    out = launch(
        '--duration',
        f'{paper_run.duration_s:g}',
        '--csv',
        str(csv_path),
        *(['--single-process'] if single else []),
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    runs = [read_csv(paper_run.csv), read_csv(csv_path)]
    for text in (paper_run.out.stdout, out.stdout):
        assert 'over the ROS graph' in text
    for name in COLUMNS:
        # Same trajectory as the offline simulator (heading via a quaternion: 1e-15 level).
        for run in runs:
            np.testing.assert_allclose(run[name], offline[name], rtol=0, atol=1e-9, err_msg=name)
        # Two graph runs are identical.
        np.testing.assert_array_equal(runs[0][name], runs[1][name], err_msg=name)
    assert np.max(np.abs(offline['yaw_moment_nm'])) > 100.0  # the controller did act


@pytest.mark.slow
@pytest.mark.parametrize(
    'scenario, controller',
    [
        ('paper_rtk', 'hosm'),
        ('side_slope_wet', 'sampled'),
        ('latency_stress', 'pi'),
        ('side_slope_wet', 'predictive'),
        ('transport_40kmh', 'predictive'),
    ],
)
def test_graph_equals_offline_with_sensors_actuators_and_ground(tmp_path, scenario, controller):
    """Noise, sensor rates and latencies, actuator lag and dead time, slope and friction: the
    nodes under test see only the measurements, and the graph still reproduces the offline
    run, seeded noise included."""
    period = '0.01' if controller in ('sampled', 'predictive') else '0.001'
    # The lane change starts at 2 s: moved into the run.
    extra = {'maneuver.t_start_s': 0.3} if scenario == 'transport_40kmh' else {}
    cfg = resolve(
        'double_step.yaml',
        scenario,
        {
            'scenario.duration_s': float(DURATION),
            'controller.mode': controller,
            'controller.period_s': float(period),
            **extra,
        },
    ).cfg
    offline = simulate(cfg)
    assert offline.success
    env = graph_env()
    csv_path = tmp_path / 'graph.csv'
    out = launch(
        '--scenario',
        scenario,
        '--controller',
        controller,
        '--period',
        period,
        '--duration',
        DURATION,
        '--csv',
        str(csv_path),
        *(a for k, v in extra.items() for a in ('--set', f'{k}={v}')),
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert_no_orphans(env)
    graph = read_csv(csv_path)
    for name in COLUMNS:
        np.testing.assert_allclose(graph[name], offline[name], rtol=1e-12, atol=1e-9, err_msg=name)
    # The measurements really differ from the truth, so the nodes did see them.
    assert np.max(np.abs(graph['yaw_rate_meas_rps'] - graph['yaw_rate_rps'])) > 1e-5
    assert np.max(np.abs(graph['delta_c_applied_rad'] - graph['delta_c_rad'])) > 0.0
    if controller == 'predictive':
        # The observer's estimate, not the GNSS measurement, is what the law used.
        assert np.max(np.abs(graph['v_y_est_mps'] - graph['v_y_meas_mps'])) > 1e-3


@pytest.mark.slow
def test_integer_values_are_accepted_for_float_parameters(tmp_path):
    """A YAML integer, ``--set NAME=10`` and ``-p NAME:=10`` all give the float parameter."""
    env = graph_env()
    cfg_file = tmp_path / 'ints.yaml'
    text = config_path('double_step.yaml').read_text()
    cfg_file.write_text(
        text.replace('k_i_y: 8.0', 'k_i_y: 8').replace('m_t_kg: 8639.7', 'm_t_kg: 8640')
    )
    csv_path = tmp_path / 'graph.csv'
    out = launch(
        '--config',
        str(cfg_file),
        '--set',
        'controller.k_p_y=10',
        '--duration',
        '0.3',
        '--csv',
        str(csv_path),
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    expected = simulate(load_config(cfg_file, {'controller.k_p_y': 10, 'scenario.duration_s': 0.3}))
    np.testing.assert_allclose(
        read_csv(csv_path)['yaw_moment_nm'], expected['yaw_moment_nm'], rtol=0, atol=1e-9
    )
    # A node started by hand with integers on the command line.
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.nodes.reference_node',
            '--ros-args',
            '--params-file',
            str(cfg_file),
            '-p',
            'controller.k_p_z:=12',
            '-p',
            'vehicle.m_i_kg:=2000',
            '-p',
            'timing:=bogus',
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    # It got past every numeric parameter and refused only the bad option, by name.
    assert proc.returncode == 2, proc.stderr
    assert 'timing' in proc.stderr and 'k_p_z' not in proc.stderr and 'm_i_kg' not in proc.stderr
    assert_no_orphans(env)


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
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.nodes.sim_node',
            '--ros-args',
            '--params-file',
            str(config_path('double_step.yaml')),
            '-p',
            'mode:=turbo',
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert 'mode' in proc.stderr and 'turbo' in proc.stderr
    assert 'Traceback' not in proc.stderr


@pytest.mark.slow
def test_node_that_dies_early_stops_the_rest(tmp_path):
    env = graph_env()
    out_path, err_path = tmp_path / 'launch.out', tmp_path / 'launch.err'
    with out_path.open('w') as out, err_path.open('w') as err:
        proc = subprocess.Popen(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.cli.main',
                'launch',
                '--duration',
                '30',
                '--log-dir',
                str(tmp_path / 'logs'),
            ],
            env=env,
            stdout=out,
            stderr=err,
            text=True,
        )
    try:
        # Mid-run: the launcher's progress line shows the graph ticking (its real-time
        # factor is measured from the first tick on).
        def simulated_s() -> float:
            found = re.findall(r't = +([0-9.]+) s of', err_path.read_text())
            return float(found[-1]) if found else 0.0

        wait_for(lambda: simulated_s() >= 0.1, 120.0, 'the graph to run 0.1 s')
        victim = next(
            pid
            for pid, cmd in our_processes(env['ROS_DOMAIN_ID'])
            if 'tractor_hosm_ros.nodes.controller_node' in cmd
        )
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = err_path.read_text()
    assert proc.returncode == 1, stderr
    assert 'controller_node exited early' in stderr
    assert_no_orphans(env)


@pytest.mark.parametrize(
    'options',
    [
        {},
        {'controller': 'pi'},
        {'by_wire': True},
        {'by_wire': True, 'controller': 'hosm'},
        {'stand_in': True, 'remap': ['tractor/twist:=/bus/motion']},
    ],
    ids=['hosm', 'pi', 'by-wire', 'by-wire-hosm', 'stand-in-remapped'],
)
def test_sim_node_waits_for_every_reader_of_the_tractor_twist(tmp_path, monkeypatch, options):
    """The launcher's count of tractor/twist readers (sim_node's start condition) equals the
    subscriptions its nodes make, so an extra reader (``--external-readers``, a recorder)
    is really waited for. Each node is built in its own context with the launcher's
    arguments; nothing is spun. In the default graph, each node reads exactly the topics
    the registry lists in ``subscribes`` and publishes only topics of its ``publishes``
    (doc/graph.png is drawn from them)."""
    import rclpy

    from tractor_hosm_ros.launcher.launch import Launch, LaunchOptions
    from tractor_hosm_ros.nodes.registry import NODES, node_class

    env = graph_env()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    launch = Launch(LaunchOptions(record_rows=False, log_dir=str(tmp_path), **options))
    topic = launch.remapped('tractor/twist')
    readers = {}
    absolute = lambda names: {'/' + t.lstrip('/') for t in names}  # noqa: E731
    for name, cmd in launch.commands():
        ctx = rclpy.Context()
        rclpy.init(args=cmd[2:], context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        try:
            node = node_class(name)(context=ctx)
            subscribed = {s.topic_name for s in node.subscriptions}
            published = {p.topic_name for p in node.publishers}
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
        if name != 'sim_node':
            readers[name] = sum(t == topic for t in subscribed)
        if not options:
            info = NODES[name]
            assert subscribed - {'/clock'} == absolute(info.subscribes), name
            assert published - {'/parameter_events', '/rosout'} <= absolute(info.publishes), name
    assert launch.tractor_readers() == sum(readers.values()), readers


@pytest.mark.parametrize('mode', ['hosm', 'none', 'sampled'])
def test_shadow_replay_waits_for_every_reader_of_each_sensor_topic(
    tmp_path, monkeypatch, paper_run, mode
):
    """Shadow mode's replay starts once each replayed topic has as many matched readers as
    its nodes make (``min_subscribers``): one too few counted, and a node matching a moment
    late misses the first ticks. Each node of the shadow run is built in its own context with
    the shadow's arguments; nothing is spun."""
    import rclpy

    from tractor_hosm_ros.launcher.shadow import SENSORS, Shadow, ShadowOptions, sensor_readers
    from tractor_hosm_ros.nodes.registry import node_class

    env = graph_env()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    shadow = Shadow(
        ShadowOptions(
            paper_run.root / 'bag', out=tmp_path / 'shadow', set=[('controller.mode', mode)]
        )
    )
    counted = dict.fromkeys(SENSORS, 0)
    for name in shadow.nodes:
        cmd = shadow.node_command(name)
        ctx = rclpy.Context()
        rclpy.init(args=cmd[2:], context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        try:
            node = node_class(name)(context=ctx)
            for s in node.subscriptions:
                if s.topic_name in counted:
                    counted[s.topic_name] += 1
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
    assert sensor_readers(shadow.nodes, mode) == counted
    wanted = dict(item.split('=') for item in _param(shadow.replay_command(), 'min_subscribers'))
    assert {t: int(n) for t, n in wanted.items()} == {t: n for t, n in counted.items() if n}


def _param(cmd: list[str], name: str) -> list[str]:
    value = next(a.split(':=', 1)[1] for a in cmd if a.startswith(f'{name}:='))
    return value.split(',')
