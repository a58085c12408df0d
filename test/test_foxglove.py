"""The Foxglove view without ROS: a bag streamed to a real WebSocket client in another process,
the port checks, the thinning, the stamps and the shipped layout.

The client (:mod:`tractor_hosm_ros.bag.foxglove_client`) speaks the Foxglove WebSocket
protocol with the ``websockets`` package and decodes every payload from the schema the server
advertised, starting from an empty type store.
"""

from __future__ import annotations

import json
import pathlib
import socket
import struct
import subprocess
import sys

import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')
pytest.importorskip('mcap')
pytest.importorskip('rosbags')

from tractor_hosm_ros.bag import foxglove as fx  # noqa: E402
from tractor_hosm_ros.bag.io import typestore  # noqa: E402
from tractor_hosm_ros.bag.msgdefs import message_definition  # noqa: E402
from tractor_hosm_ros.bag.writer import BagWriter  # noqa: E402
from tractor_hosm_ros.core.topics import DIAGNOSTICS, TOPIC_TYPES  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'config' / 'foxglove' / 'tractor_hosm.json'
TICK_NS = 1_000_000
TICKS = 1500  # 1.5 s of a 1 kHz run


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def _twist(store, t_ns: int, vy: float) -> bytes:
    T = store.types
    msg = T['geometry_msgs/msg/TwistStamped'](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
            frame_id='base_link',
        ),
        twist=T['geometry_msgs/msg/Twist'](
            linear=T['geometry_msgs/msg/Vector3'](x=5.0, y=vy, z=0.0),
            angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=-vy),
        ),
    )
    return bytes(store.serialize_cdr(msg, 'geometry_msgs/msg/TwistStamped'))


def _float(store, value: float) -> bytes:
    return bytes(
        store.serialize_cdr(store.types['std_msgs/msg/Float64'](data=value), 'std_msgs/msg/Float64')
    )


def _string(store, text: str) -> bytes:
    return bytes(
        store.serialize_cdr(store.types['std_msgs/msg/String'](data=text), 'std_msgs/msg/String')
    )


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A 1.5 s bag of a 1 kHz run: a stamped and an unstamped per-tick topic, a latched
    configuration (an event topic, sent whole)."""
    store = typestore()
    path = tmp_path_factory.mktemp('fox') / 'bag'
    w = BagWriter(path, compression='none')
    topics = {}
    for name, msgtype in (
        ('/tractor/twist', 'geometry_msgs/msg/TwistStamped'),
        ('/afs/steer_angle_cmd', 'std_msgs/msg/Float64'),
        ('/controller/config', 'std_msgs/msg/String'),
    ):
        topics[name] = w.add_topic(
            name,
            msgtype,
            message_definition(msgtype, store)[0],
            str(store.hash_rihs01(msgtype)),
            [],
        )
    t0 = 100 * 10**9
    w.write(topics['/controller/config'], t0, _string(store, 'controller: {mode: hosm}'), t0)
    for k in range(TICKS):
        t = t0 + k * TICK_NS
        w.write(topics['/tractor/twist'], t, _twist(store, t, 0.001 * k), t)
        w.write(topics['/afs/steer_angle_cmd'], t, _float(store, -0.002 * k), t)
    w.close()
    return path


def _client(url: str, out: pathlib.Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.bag.foxglove_client',
            url,
            '--json',
            str(out),
            '--connect-timeout',
            '60',
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _play_to_client(bag, tmp_path, rate: str) -> tuple[int, dict]:
    """``bag play --foxglove`` with one client subscribed to everything: (port, what the
    client received)."""
    port = free_port()
    seen_path = tmp_path / 'seen.json'
    client = _client(f'ws://127.0.0.1:{port}', seen_path, '--seconds', '60')
    player = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'bag',
            'play',
            str(bag),
            '--foxglove',
            '--foxglove-port',
            str(port),
            '--rate',
            rate,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    out, _ = client.communicate(timeout=120)
    assert player.returncode == 0, player.stdout + player.stderr
    assert client.returncode == 0, out
    assert f'ws://127.0.0.1:{port}' in player.stdout
    return port, json.loads(seen_path.read_text())


def test_bag_play_streams_the_bag_to_a_websocket_client(bag, tmp_path):
    _, seen = _play_to_client(bag, tmp_path, '1')
    assert seen['subprotocol'] in ('foxglove.sdk.v1', 'foxglove.websocket.v1')
    assert seen['closed_by_server']  # the player stops the server at the end of the bag
    topics = seen['topics']
    assert set(topics) == {'/tractor/twist', '/afs/steer_angle_cmd', '/controller/config'}
    for name, t in topics.items():
        assert (t['encoding'], t['schema_encoding']) == ('cdr', 'ros2msg'), name
        assert t['schema_name'] == TOPIC_TYPES[name.lstrip('/')], name
        assert t['errors'] == 0, name
    # Decoded against the advertised schema: the last message of the bag, field by field.
    twist = topics['/tractor/twist']
    last_t = 100 * 10**9 + (TICKS - 1) * TICK_NS
    assert twist['last']['header']['stamp'] == {'sec': last_t // 10**9, 'nanosec': last_t % 10**9}
    assert twist['last']['twist']['linear']['y'] == pytest.approx(0.001 * (TICKS - 1))
    assert twist['last']['twist']['angular']['z'] == pytest.approx(-0.001 * (TICKS - 1))
    assert topics['/afs/steer_angle_cmd']['last']['data'] == pytest.approx(-0.002 * (TICKS - 1))
    assert topics['/controller/config']['last']['data'] == 'controller: {mode: hosm}'
    # On the bag's clock: log times span the bag; the server's time advances with it.
    assert twist['first_ns'] == 100 * 10**9
    assert twist['last_ns'] == last_t
    times = seen['times_ns']
    assert times == sorted(times) and times[0] >= 100 * 10**9 and times[-1] == last_t
    assert times[-1] - times[0] > 10**9
    # Thinned to at most 50 per second of the bag at rate 1: bag times 0, 20, ..., 1480 ms
    # and the last message (the final state).
    for name in ('/tractor/twist', '/afs/steer_angle_cmd'):
        assert topics[name]['count'] == TICKS // 20 + 1, name


def test_bag_play_follows_the_rate(bag, tmp_path):
    """At rate 3 the 1.5 s bag plays in about 0.5 s of wall time, still at most 50 messages
    per wall second: every 60 ms of the bag."""
    _, seen = _play_to_client(bag, tmp_path, '3')
    count = seen['topics']['/tractor/twist']['count']
    assert count == TICKS // 60 + 1  # bag times 0, 60, ..., 1440 ms and the last one


def test_a_client_that_leaves_does_not_stop_the_play(bag, tmp_path):
    port = free_port()
    leaver = _client(
        f'ws://127.0.0.1:{port}',
        tmp_path / 'a.json',
        '--seconds',
        '60',
        '--disconnect-after',
        '0.6',
    )
    stayer = _client(f'ws://127.0.0.1:{port}', tmp_path / 'b.json', '--seconds', '60')
    player = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'bag',
            'play',
            str(bag),
            '--foxglove',
            '--foxglove-port',
            str(port),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    leaver.communicate(timeout=60)
    stayer.communicate(timeout=60)
    assert player.returncode == 0, player.stdout + player.stderr
    a = json.loads((tmp_path / 'a.json').read_text())
    b = json.loads((tmp_path / 'b.json').read_text())
    assert not a['closed_by_server'] and b['closed_by_server']
    last_t = 100 * 10**9 + (TICKS - 1) * TICK_NS
    assert b['topics']['/tractor/twist']['last_ns'] == last_t


def _with_taken_port(*args: str) -> tuple[int, subprocess.CompletedProcess]:
    """``tractor-hosm ARGS --foxglove --foxglove-port P`` while P is taken."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        out = subprocess.run(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.cli.main',
                *args,
                '--foxglove',
                '--foxglove-port',
                str(port),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    return port, out


def test_port_in_use_is_one_line_and_exit_2(bag):
    port, out = _with_taken_port('bag', 'play', str(bag))
    assert out.returncode == 2
    assert out.stderr.strip().count('\n') == 0, out.stderr
    assert f'127.0.0.1:{port} is in use' in out.stderr and 'Traceback' not in out.stderr
    assert out.stdout == ''


def test_paper_with_a_taken_port_makes_no_folder(tmp_path):
    _, out = _with_taken_port('paper', '--out', str(tmp_path / 'out'))
    assert out.returncode == 2 and 'is in use' in out.stderr, out.stdout + out.stderr
    assert out.stderr.strip().count('\n') == 0 and out.stdout == ''
    assert not (tmp_path / 'out').exists()


def test_foxglove_options_need_foxglove(bag):
    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'bag',
            'play',
            str(bag),
            '--foxglove-port',
            '9999',
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and 'need --foxglove' in out.stderr


def test_stamps_and_stamped_types():
    store = typestore()
    data = _twist(store, 12 * 10**9 + 345, 0.5)
    assert fx.stamp_ns(data) == 12 * 10**9 + 345
    big_endian = data[:1] + b'\x00' + data[2:4] + struct.pack('>iI', 3, 7) + data[12:]
    assert fx.stamp_ns(big_endian) == 3 * 10**9 + 7
    for msgtype, stamped in (
        ('geometry_msgs/msg/TwistStamped', True),
        ('nav_msgs/msg/Odometry', True),
        ('rosgraph_msgs/msg/Clock', True),
        ('diagnostic_msgs/msg/DiagnosticArray', True),
        ('std_msgs/msg/Float64', False),
        ('std_msgs/msg/String', False),
        ('std_msgs/msg/Bool', False),
    ):
        assert fx.starts_with_stamp(message_definition(msgtype, store)[0]) is stamped, msgtype


def test_thinning_keeps_events_whole():
    view = fx.FoxgloveView(port=0)
    try:
        store = typestore()
        for name, msgtype in (
            ('/tractor/twist', 'geometry_msgs/msg/TwistStamped'),
            ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
        ):
            view.add_topic(name, msgtype, message_definition(msgtype, store)[0])
        data = _twist(store, 0, 0.0)
        sent = [view.log('/tractor/twist', data, k * TICK_NS, k * TICK_NS) for k in range(100)]
        assert sum(sent) == 5 and all(sent[k] for k in (0, 20, 40, 60, 80))
        assert all(view.log('/diagnostics', data, k, k) for k in range(10))
        assert view.stats().offered == {'/tractor/twist': 100, '/diagnostics': 10}
    finally:
        view.close()


def test_check_port_and_exposure():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        with pytest.raises(fx.PortInUse, match=r'is in use.*--foxglove-port'):
            fx.check_port('127.0.0.1', s.getsockname()[1])
    fx.check_port('127.0.0.1', free_port())
    assert fx.exposure_warning('127.0.0.1') is None and fx.exposure_warning('::1') is None
    assert 'anyone who can reach this machine' in fx.exposure_warning('0.0.0.0')
    assert any('warning' in line for line in fx.foxglove_view_note('0.0.0.0', 8765))
    assert not any('warning' in line for line in fx.foxglove_view_note('127.0.0.1', 8765))


def test_launch_refuses_foxglove_options_without_foxglove():
    from tractor_hosm_ros.core.errors import ConfigError
    from tractor_hosm_ros.launcher.launch import LaunchOptions, check_options

    with pytest.raises(ConfigError, match='--foxglove-port: needs --foxglove'):
        check_options(LaunchOptions(foxglove_port=9000))
    with pytest.raises(ConfigError, match='--foxglove-host: needs --foxglove'):
        check_options(LaunchOptions(foxglove_host='0.0.0.0'))
    check_options(LaunchOptions(foxglove=True, foxglove_port=9000, by_wire=True))


def _layout_topics(node) -> set[str]:
    """Every topic a layout names (message paths start with the topic)."""
    found = set()
    if isinstance(node, dict):
        for key, value in node.items():
            if (
                key in ('value', 'topicPath', 'path')
                and isinstance(value, str)
                and value.startswith('/')
            ):
                found.add(value.split('.')[0].split('{')[0])
            else:
                found |= _layout_topics(value)
    elif isinstance(node, list):
        for item in node:
            found |= _layout_topics(item)
    return found


def test_shipped_layout_shows_what_a_tuner_watches():
    layout = json.loads(LAYOUT.read_text())
    topics = _layout_topics(layout['configById'])
    known = {'/' + t.lstrip('/') for t in TOPIC_TYPES} | {DIAGNOSTICS}
    assert topics <= known, topics - known
    must = {
        '/controller/tracking_error',
        '/afs/steer_angle_cmd',
        '/rtv/yaw_moment_cmd',
        '/diagnostics',
        '/estimator/chi2',
        '/ground_truth/delta',
        '/odom',
        '/ground_truth/reference',
    }
    assert must <= topics, must - topics
    text = LAYOUT.read_text()
    for path in (
        '/controller/tracking_error.twist.linear.y',
        '/controller/tracking_error.twist.angular.z',
    ):
        assert path in text


def test_a_missing_sdk_is_one_clear_error(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, 'find_spec', lambda name, *a: None if name == 'foxglove' else real(name, *a)
    )
    with pytest.raises(fx.InputError, match=r'needs the foxglove-sdk package.*\[live\]'):
        fx.check_view(None, None)


def _camel(name: str) -> str:
    head, *rest = name.split('_')
    return head + ''.join(p[:1].upper() + p[1:] for p in rest)


def test_shipped_layout_uses_the_panels_config_keys():
    """Every key of every panel's config (and of each plotted series) is one the Foxglove
    SDK's typed layout model of that panel writes, with values of its allowed literals."""
    import dataclasses

    fl = pytest.importorskip('foxglove.layouts')
    models = {
        'Plot': (fl.PlotConfig, fl.PlotSeries),
        'Gauge': (fl.GaugeConfig, None),
        'StateTransitions': (fl.StateTransitionsConfig, fl.StateTransitionsSeries),
        'RawMessages': (fl.RawMessagesConfig, None),
    }

    def keys(model) -> set[str]:
        return {_camel(f.name) for f in dataclasses.fields(model)}

    layout = json.loads(LAYOUT.read_text())
    assert layout['configById']
    for panel_id, config in layout['configById'].items():
        kind = panel_id.split('!')[0]
        config_model, series_model = models[kind]
        assert set(config) - {'foxglovePanelTitle'} <= keys(config_model), panel_id
        for series in config.get('paths', []):
            assert set(series) <= keys(series_model), panel_id
            assert series.get('timestampMethod', 'receiveTime') in (
                'receiveTime',
                'publishTime',
                'headerStamp',
                'customField',
            )
    mosaic = json.dumps(layout['layout'])
    assert all(f'"{panel_id}"' in mosaic for panel_id in layout['configById'])
