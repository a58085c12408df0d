"""The launcher's start-up: what it waits for exists, and recording does not slow it down.

- Every topic the launcher waits for before sim_node's first tick is one its node really
  publishes in that controller mode, by wire or simulated (each node built in-process with
  the launcher's own arguments; nothing spun). A topic a node does not publish in the run's
  mode would never appear and hold the start-up until the launcher's timeout.
- A start-up that never completes is an error naming the node, topic and endpoint, after
  the launcher's timeout; the launcher does not go on as if nothing were missing.
- A recorded launch reaches its first tick within 3 x the unrecorded start-up measured in
  the same test, + 5 s: both runs are measured, launch to the console's first-tick line.
"""

from __future__ import annotations

import dataclasses
import io
import re
import subprocess
import sys
import threading
import time

import pytest
from graph_tools import assert_no_orphans, graph_env, wait_for

INFRASTRUCTURE = {'/rosout', '/parameter_events'}


@pytest.mark.slow
@pytest.mark.parametrize(
    'options',
    [{'controller': mode} for mode in ('none', 'pi', 'sampled', 'hosm', 'predictive')]
    + [
        {'by_wire': True, 'controller': 'hosm'},
        {'by_wire': True, 'controller': 'predictive'},
        {'stand_in': True, 'remap': ['tractor/twist:=/bus/motion', 'estimator/chi2:=/bus/chi2']},
    ],
    ids=[
        'none',
        'pi',
        'sampled',
        'hosm',
        'predictive',
        'by-wire-hosm',
        'by-wire-predictive',
        'stand-in-remapped',
    ],
)
def test_the_launcher_waits_only_for_what_its_nodes_publish(tmp_path, monkeypatch, options):
    import rclpy

    from tractor_hosm_ros.launcher.launch import Launch, LaunchOptions
    from tractor_hosm_ros.nodes.registry import NODES, node_class

    env = graph_env()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    launch = Launch(LaunchOptions(log_dir=str(tmp_path), **options))
    expected = launch.publishers()
    mode = launch.cfg.controller.mode
    for name, cmd in launch.commands():
        ctx = rclpy.Context()
        rclpy.init(args=cmd[2:], context=ctx, domain_id=int(env['ROS_DOMAIN_ID']))
        try:
            node = node_class(name)(context=ctx)
            published = {p.topic_name for p in node.publishers} - INFRASTRUCTURE
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
        topics = expected[name] if name != 'sim_node' else NODES[name].topics(mode, launch.by_wire)
        assert {launch.remapped(t) for t in topics} == published, name


@pytest.mark.slow
def test_a_start_up_that_never_completes_is_an_error_naming_what_is_missing(tmp_path, monkeypatch):
    """The launcher, in this process, expects a topic estimator_node never publishes."""
    import rclpy  # noqa: F401  (the launcher's own nodes)

    from tractor_hosm_ros.launcher import launch as launcher
    from tractor_hosm_ros.launcher.console import Console
    from tractor_hosm_ros.nodes import registry

    env = graph_env()
    for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        monkeypatch.setenv(key, env[key])
    info = registry.NODES['estimator_node']
    monkeypatch.setitem(
        registry.NODES,
        'estimator_node',
        dataclasses.replace(info, publishes=info.publishes + ('estimator/never',)),
    )
    monkeypatch.setattr(launcher, 'START_TIMEOUT_S', 30.0)
    out, err = io.StringIO(), io.StringIO()
    code = launcher.Launch(
        launcher.LaunchOptions(
            duration=0.2, record=tmp_path / 'bag', log_dir=str(tmp_path / 'logs')
        ),
        Console(out, err, tty=False),
    ).run()
    text = err.getvalue()
    assert code == 1, out.getvalue() + text
    m = re.search(r'^error: start-up: after 30 s still waiting for (.*)$', text, re.M)
    assert m, text[-3000:]
    print(m.group(0))
    assert re.search(
        r'estimator_node \((no writer yet on /estimator/never'
        r'|not in the graph yet)\)',
        m.group(1),
    ), m.group(1)
    assert 'running: first tick' not in out.getvalue()
    assert_no_orphans(env)


def _first_tick_s(args: list[str], env: dict[str, str], log: str) -> float:
    """Wall time from starting ``tractor-hosm launch ARGS`` to its first-tick line; the run
    must then complete."""
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, '-m', 'tractor_hosm_ros.cli.main', 'launch', *args],
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    seen: dict[str, float] = {}
    lines: list[str] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if 'first' not in seen and re.match(r'running: first tick', line):
                seen['first'] = time.monotonic()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        # A guard against a hang, not the bound under test.
        wait_for(
            lambda: 'first' in seen or proc.poll() is not None,
            300.0,
            f'the first tick of launch {" ".join(args)}',
        )
        assert proc.wait(timeout=120) == 0, ''.join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=10.0)
    assert 'first' in seen, ''.join(lines)[-3000:]
    with open(log, 'w', encoding='utf-8') as fh:
        fh.write(''.join(lines))
    return seen['first'] - t0


@pytest.mark.slow
def test_a_recorded_launch_starts_about_as_fast_as_an_unrecorded_one(tmp_path):
    """The paper graph (hosm, the default), 0.2 s simulated, without and with --record."""
    env = graph_env()
    common = ['--duration', '0.2']
    plain = _first_tick_s(
        common + ['--log-dir', str(tmp_path / 'plain')], env, str(tmp_path / 'plain.out')
    )
    recorded = _first_tick_s(
        common + ['--record', str(tmp_path / 'bag'), '--log-dir', str(tmp_path / 'recorded')],
        env,
        str(tmp_path / 'recorded.out'),
    )
    print(f'start-up: unrecorded {plain:.1f} s, recorded {recorded:.1f} s')
    assert recorded <= 3.0 * plain + 5.0, (
        f'recorded start-up {recorded:.1f} s, unrecorded {plain:.1f} s'
    )
    assert_no_orphans(env)
