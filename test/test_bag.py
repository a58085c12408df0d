"""Recording and replay: rosbag2 MCAP bags written by recorder_node, played by replay_node.

One recorded graph run (the session's shared ``paper_run``, test/conftest.py) is checked for
loss, readability by rosbags and by the mcap reader, and its metadata.yaml against the
rosbag2 version 9 layout; replay is checked in shadow mode (commands recomputed equal the
recorded ones) and bag to bag; killed and damaged bags give what they flushed or a clear
error (five recorders on one live graph).
"""

from __future__ import annotations

import json
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import NamedTuple

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')
pytest.importorskip('rosbags')

from graph_tools import assert_no_orphans, graph_env, launch, log_says, start_node, stop, wait_for  # noqa: E402

from tractor_hosm_ros.bag import io as bag_io  # noqa: E402
from tractor_hosm_ros.core.resources import config_path  # noqa: E402
from tractor_hosm_ros.core.simulate import read_csv  # noqa: E402

DURATION = '2'  # the shared paper run's (test/conftest.py, paper_run)
CONFIG = str(config_path('double_step.yaml'))
SENSORS = ('/tractor/twist', '/implement/twist', '/hitch_angle', '/driver/road_wheel_angle')
COMMANDS = ('/afs/steer_angle_cmd', '/rtv/yaw_moment_cmd', '/afs/lateral_force')


def published_counts(log_dir) -> dict[str, int]:
    """Sum of every node's reported per-topic publish counts (from the node logs)."""
    total: dict[str, int] = {}
    for log in log_dir.glob('*.log'):
        for m in re.finditer(r'\] published (\{.*\})', log.read_text()):
            for topic, n in json.loads(m.group(1)).items():
                total[topic] = total.get(topic, 0) + n
    return total


@pytest.fixture(scope='module')
def recorded(paper_run):
    """A recorded lockstep run of the paper graph: bag, node logs, logger CSV (the session's
    shared run, test/conftest.py; its 2 s are :data:`DURATION`)."""
    assert paper_run.duration_s == float(DURATION)
    return paper_run.root, paper_run.out


@pytest.mark.slow
def test_nothing_lost_and_every_message_decodes(recorded):
    root, out = recorded
    published = published_counts(root / 'logs')
    meta = bag_io.info(root / 'bag')
    in_bag = {t: v['count'] for t, v in meta['topics'].items()}
    graph_topics = {t for t in published if t not in ('/parameter_events', '/diagnostics')}
    assert graph_topics <= set(in_bag), graph_topics - set(in_bag)
    for topic in graph_topics:
        assert in_bag[topic] == published[topic], topic
    ticks = round(float(DURATION) / 1e-3)
    assert in_bag['/tractor/twist'] == ticks and in_bag['/afs/steer_angle_cmd'] == ticks
    assert '/clock' in in_bag and '/controller/config' in in_bag
    assert f'closed {root / "bag"}' in out.stdout  # per-topic report on close
    from rosbags.highlevel import AnyReader

    with AnyReader([root / 'bag'], default_typestore=bag_io.typestore()) as reader:
        n = 0
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
        assert n == reader.message_count == sum(in_bag.values())
        times = [
            t
            for _, t, _ in reader.messages(
                [c for c in reader.connections if c.topic == '/tractor/twist']
            )
        ]
        # log times on the simulated clock: within the run's simulated span
        assert 0 <= min(times) and max(times) <= int(float(DURATION) * 1e9)


def test_bag_reads_with_mcap_and_mcap_ros2(recorded):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    root, _ = recorded
    mcap_file = next((root / 'bag').glob('*.mcap'))
    counts: dict[str, int] = {}
    store = bag_io.typestore()
    with mcap_file.open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert reader.get_header().profile == 'ros2'
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in channel.metadata
            assert channel.metadata['topic_type_hash'] == store.hash_rihs01(schema.name)
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        assert records['rosbag2']['ROS_DISTRO'] == 'jazzy'
        assert 'serialized_metadata' in records['rosbag2']
        assert sum(counts.values()) == summary.statistics.message_count
    cmd = [m for m in counts if m == '/afs/steer_angle_cmd']
    assert cmd and counts['/tractor/twist'] == round(float(DURATION) / 1e-3)


def test_metadata_follows_rosbag2_version_9(recorded):
    root, _ = recorded
    doc = yaml.safe_load((root / 'bag' / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    for key, kind in (
        ('duration', dict),
        ('starting_time', dict),
        ('message_count', int),
        ('topics_with_message_count', list),
        ('relative_file_paths', list),
        ('files', list),
        ('compression_format', str),
        ('compression_mode', str),
    ):
        assert isinstance(info[key], kind), key
    assert isinstance(info['duration']['nanoseconds'], int)
    assert isinstance(info['starting_time']['nanoseconds_since_epoch'], int)
    mcap_names = sorted(p.name for p in (root / 'bag').glob('*.mcap'))
    assert info['relative_file_paths'] == mcap_names
    assert [f['path'] for f in info['files']] == mcap_names
    assert info['files'][0]['message_count'] == info['message_count']
    assert info['files'][0]['duration'] == info['duration']
    total = 0
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        assert set(meta) >= {
            'name',
            'type',
            'serialization_format',
            'offered_qos_profiles',
            'type_description_hash',
        }
        assert meta['serialization_format'] == 'cdr'
        assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', meta['type_description_hash'])
        qos = meta['offered_qos_profiles']
        assert isinstance(qos, list) and qos, meta['name']  # v9: a list, not a YAML string
        for q in qos:
            assert q['reliability'] in ('reliable', 'best_effort')
            assert q['durability'] in ('transient_local', 'volatile')
            assert set(q['deadline']) == {'sec', 'nsec'}
        assert isinstance(entry['message_count'], int)
        total += entry['message_count']
    assert total == info['message_count']
    # the graph's tick topics are offered reliable and transient-local (TICK_QOS)
    tick = next(
        e
        for e in info['topics_with_message_count']
        if e['topic_metadata']['name'] == '/tractor/twist'
    )
    assert tick['topic_metadata']['offered_qos_profiles'][0]['durability'] == 'transient_local'
    # type hashes agree with the Jazzy type store
    store = bag_io.typestore()
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        assert meta['type_description_hash'] == store.hash_rihs01(meta['type'])


def test_log_time_is_the_tick_of_every_message(recorded):
    """|log time - tick time| <= one period on every message of the lockstep run.

    Tick time: the header stamp of a stamped message, the value of a /clock message, and tick
    n for the n-th message of an unstamped per-tick topic. The run's configuration, latched
    before tick 0, is logged at tick 0; /diagnostics (stamped with its publisher's own, possibly
    lagging, clock) never before its stamp.
    """
    root, _ = recorded
    store = bag_io.typestore()
    config = None
    by_topic: dict[str, list] = {}
    for m in bag_io.iter_messages(root / 'bag'):
        by_topic.setdefault(m.topic, []).append(m)
        if m.topic == '/controller/config':
            config = yaml.safe_load(bag_io.decode(m.msgtype, m.data, store).data)
    period_ns = round(config['controller']['period_s'] * 1e9)
    ticks = round(float(DURATION) / 1e-3)
    last_ns = (ticks - 1) * period_ns
    checked = 0
    worst: dict[str, int] = {}
    for topic, msgs in by_topic.items():
        if topic == '/controller/config':
            assert [m.log_time_ns for m in msgs] == [0]
            continue
        for n, m in enumerate(msgs):
            msg = bag_io.decode(m.msgtype, m.data, store)
            if topic == '/diagnostics':
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert stamp <= m.log_time_ns <= last_ns, (topic, n)
                continue
            if hasattr(msg, 'header'):
                tick_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            elif topic == '/clock':
                tick_ns = msg.clock.sec * 10**9 + msg.clock.nanosec
            else:
                tick_ns = n * period_ns
            error = m.log_time_ns - tick_ns
            worst[topic] = max(worst.get(topic, 0), abs(error))
            assert abs(error) <= period_ns, (topic, n, m.log_time_ns, tick_ns)
            checked += 1
    assert checked >= 17 * ticks  # every per-tick topic of the graph was checked
    # the simulator's own topics, /clock and the commands are placed exactly on their tick
    for topic in (
        '/clock',
        '/tractor/twist',
        '/implement/twist',
        '/hitch_angle',
        '/odom',
        '/afs/steer_angle_cmd',
        '/rtv/yaw_moment_cmd',
        '/afs/lateral_force',
    ):
        assert worst[topic] == 0, (topic, worst[topic])


def test_a_flipped_byte_in_a_recorded_chunk_is_named_and_dropped(recorded, tmp_path, capsys):
    from tractor_hosm_ros.bag.check import scan
    from tractor_hosm_ros.cli.main import main

    root, _ = recorded
    bag = tmp_path / 'bag'
    shutil.copytree(root / 'bag', bag)
    mcap = next(bag.glob('*.mcap'))
    chunks = scan(mcap).chunks
    assert len(chunks) > 3 and all(c.crc_ok for c in chunks)
    data = bytearray(mcap.read_bytes())
    data[chunks[2].offset + 200] ^= 0x01  # well inside chunk #2's compressed records
    mcap.write_bytes(bytes(data))
    assert main(['bag', 'check', str(bag)]) == 1
    out = capsys.readouterr().out
    assert re.search(r'first bad chunk: #2 at byte %d' % chunks[2].offset, out), out
    assert main(['bag', 'recover', str(bag), str(tmp_path / 'rescued')]) == 0
    out = capsys.readouterr().out
    assert f'kept {len(chunks) - 1} of {len(chunks)} chunks, dropped 1 whose CRC failed' in out
    total = bag_io.info(root / 'bag')['message_count']
    assert bag_io.info(tmp_path / 'rescued')['message_count'] == total - chunks[2].messages


def test_bag_rows_equal_the_live_run(recorded):
    root, _ = recorded
    cols, config, meta = bag_io.read_columns(root / 'bag')
    live = read_csv(root / 'run.csv')
    assert config['controller']['mode'] == 'hosm'
    assert meta['ticks'] == live['t_s'].size
    for name, values in live.items():
        np.testing.assert_array_equal(cols[name], values, err_msg=name)


def test_recorder_refuses_to_overwrite(tmp_path):
    env = graph_env()
    (tmp_path / 'bag').mkdir()
    out = subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.nodes.recorder_node',
            '--ros-args',
            '-p',
            f'bag_path:={tmp_path / "bag"}',
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert 'exists already; refusing to overwrite' in out.stderr
    assert 'Traceback' not in out.stderr
    lr = launch('--duration', '0.1', '--record', str(tmp_path / 'bag'), env=env)
    assert lr.returncode == 2 and 'refusing to overwrite' in lr.stderr


LIVE_RECORDERS = {
    'SIGINT': ('1.0', 'zstd'),
    'SIGTERM': ('1.0', 'zstd'),
    'none': ('0.2', 'none'),
    'zstd': ('0.2', 'zstd'),
    'lz4': ('0.2', 'lz4'),
}
"""The recorders of :func:`live_recorders`: ``{name: (flush period s, compression)}``. The
first two are stopped with their signal, the others killed (SIGKILL)."""


class Ended(NamedTuple):
    """A recorder of :func:`live_recorders` after it was ended."""

    bag: pathlib.Path
    log: pathlib.Path
    returncode: int


@pytest.fixture(scope='module')
def live_recorders(tmp_path_factory) -> dict[str, Ended]:
    """One live graph run in realtime mode (keeps publishing) and the recorders of
    :data:`LIVE_RECORDERS` on it, each into its own bag. sim_node's first tick waits for all
    of them (``--external-readers``), so every bag starts at tick 0. Each recorder is ended
    once what its test needs is flushed: more than 100 twists (signals), and three chunks
    (kills); the tests then read what each left."""
    root = tmp_path_factory.mktemp('live')
    env = graph_env()
    procs = {}
    for name, (flush_s, compression) in LIVE_RECORDERS.items():
        (root / name).mkdir()
        procs[name] = start_node(
            'recorder_node',
            '-p',
            f'bag_path:={root / name / "bag"}',
            '-p',
            f'flush_period_s:={flush_s}',
            '-p',
            'use_sim_time:=true',
            '-p',
            f'compression:={compression}',
            env=env,
            log=root / name / 'rec.log',
        )
    graph = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.cli.main',
            'launch',
            '--duration',
            '60',
            '--mode',
            'realtime',
            '--rate-factor',
            '0.5',
            '--no-rows',
            '--log-dir',
            str(root / 'logs'),
            '--external-readers',
            str(len(procs)),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    needs = {
        name: {'/tractor/twist': 101}
        if name.startswith('SIG')
        else {'chunks': 3, '/tractor/twist': 101}
        for name in procs
    }
    ended: dict[str, Ended] = {}

    def end_the_ready() -> bool:
        """End each recorder whose bag holds what its test needs (so every bag stays small);
        True once all are ended."""
        for name, rec in procs.items():
            bag = root / name / 'bag'
            if name in ended or not all(
                flushed_counts(bag).get(k, 0) >= n for k, n in needs[name].items()
            ):
                continue
            if name.startswith('SIG'):
                stop(rec, sig=getattr(signal, name))
            else:  # a prefix of several chunks with more than 100 twists is on disk: kill now
                rec.send_signal(signal.SIGKILL)
                rec.wait()
            ended[name] = Ended(bag, root / name / 'rec.log', rec.returncode)
        return len(ended) == len(procs)

    try:
        wait_for(
            end_the_ready,
            180.0,
            f'every recorder to flush what its test needs ({needs})',
            poll_s=0.3,
        )
    finally:
        stop(*procs.values())
        stop(graph)
    assert_no_orphans(env)
    return ended


def flushed_counts(bag) -> dict[str, int]:
    """Messages per topic in what the recorder has flushed to ``bag`` so far, plus
    ``'chunks'``: the number of complete chunks (empty while nothing is readable)."""
    mcap = sorted(bag.glob('*.mcap'))
    if not mcap:
        return {}
    try:
        messages, status = bag_io.read_partial(mcap[0])
    except bag_io.BagError:  # nothing complete yet
        return {}
    counts = {'chunks': status['chunks']}
    for m in messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return counts


def wait_until_flushed(bag, at_least: dict[str, int], what: str, timeout_s: float = 120.0) -> None:
    """Wait until the flushed part of ``bag`` holds ``at_least`` messages per topic (the key
    ``chunks``: complete chunks). Discovery and start-up take seconds on a busy machine; the
    timeout only guards against a hang."""
    wait_for(
        lambda: all(flushed_counts(bag).get(k, 0) >= n for k, n in at_least.items()),
        timeout_s,
        f'{what} ({at_least}) in {bag}',
        poll_s=0.3,
    )


def recorder_up(log) -> None:
    """Wait until the recorder node is up (it logs where it records once it is spinning
    up; it subscribes to each topic as its publisher appears)."""
    wait_for(lambda: log_says(log, 'recording into'), 60.0, f'the recorder to start ({log})')


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recorder_closes_the_bag_on_signal(live_recorders, sig):
    rec = live_recorders[sig.name]
    assert rec.returncode == 0, rec.log.read_text()
    meta = bag_io.info(rec.bag)  # complete: metadata.yaml and MCAP summary
    assert meta['topics']['/tractor/twist']['count'] > 0
    assert 'closed' in rec.log.read_text()


@pytest.mark.slow
@pytest.mark.parametrize('compression', ['none', 'zstd', 'lz4'])
def test_killed_recorder_leaves_a_readable_prefix(live_recorders, tmp_path, compression):
    bag = live_recorders[compression].bag
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(bag_io.BagError, match='did not close this bag'):
        bag_io.info(bag)
    messages, status = bag_io.read_partial(bag)
    assert not status['complete']
    assert status['dropped_chunks'] == 0 and status['chunks'] > 1  # every flushed chunk holds
    assert status['compression'] == compression
    store = bag_io.typestore()
    twists = [m for m in messages if m.topic == '/tractor/twist']
    assert len(twists) > 100
    for m in messages:
        bag_io.decode(m.msgtype, m.data, store)
    # per-topic order and tick continuity survive: stamps of the tractor twist are 1 ms apart
    stamps = [bag_io.decode(m.msgtype, m.data, store).header.stamp for m in twists]
    ticks = [round((s.sec + s.nanosec * 1e-9) / 1e-3) for s in stamps]
    assert ticks == list(range(len(ticks)))  # from tick 0: sim_node waited for the recorder
    counts = bag_io.recover(bag, tmp_path / 'recovered')['counts']
    assert counts['/tractor/twist'] == len(twists)
    recovered = bag_io.info(tmp_path / 'recovered')
    assert recovered['message_count'] == len(messages)
    assert recovered['compression'] == compression


@pytest.mark.slow
def test_shadow_mode_reproduces_the_recorded_commands(recorded, tmp_path):
    """Sensor topics of the bag into reference, estimator and controller, no simulator."""
    root, _ = recorded
    env = graph_env()
    nodes = [
        start_node(
            n,
            '--params-file',
            CONFIG,
            '-p',
            'use_sim_time:=true',
            env=env,
            log=tmp_path / f'{n}.log',
        )
        for n in ('reference_node', 'estimator_node', 'controller_node')
    ]
    rec = start_node(
        'recorder_node',
        '-p',
        f'bag_path:={tmp_path / "shadow"}',
        '-p',
        'use_sim_time:=true',
        '-p',
        'topics:=' + ','.join(COMMANDS),
        '-p',
        'flush_period_s:=0.2',
        env=env,
        log=tmp_path / 'rec.log',
    )
    ticks = round(float(DURATION) / 1e-3)
    from tractor_hosm_ros.launcher.shadow import sensor_readers

    readers = sensor_readers(('reference_node', 'estimator_node', 'controller_node'), 'hosm')
    try:
        out = subprocess.run(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.nodes.replay_node',
                '--ros-args',
                '-p',
                f'bag_path:={root / "bag"}',
                '-p',
                'topics:=' + ','.join(SENSORS),
                '-p',
                'pace_topic:=/afs/steer_angle_cmd',
                '-p',
                'pace_period_s:=0.001',
                '-p',
                'min_subscribers:=' + ','.join(f'{t}={n}' for t, n in readers.items() if n),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        # the commands answering the last ticks may still be on their way to the recorder
        wait_until_flushed(
            tmp_path / 'shadow',
            dict.fromkeys(COMMANDS, ticks),
            'every command of the replayed ticks',
        )
    finally:
        stop(rec)
        stop(*nodes)
    store = bag_io.typestore()

    def values(bag, topic):
        return [
            bag_io.decode(m.msgtype, m.data, store).data for m in bag_io.iter_messages(bag, {topic})
        ]

    for topic in COMMANDS:
        recorded_values = values(root / 'bag', topic)
        replayed = values(tmp_path / 'shadow', topic)
        assert len(recorded_values) == ticks
        assert replayed == recorded_values, topic
    assert_no_orphans(env)


@pytest.mark.slow
@pytest.mark.parametrize(
    'options, expect',
    [
        ({}, 'all'),
        # 0.5x: the bag holds ~17 000 messages per simulated second; the recorder keeps up with
        # ~20 000/s without loss (README, Benchmarks), so faster replays may lose messages.
        ({'rate_factor': '0.5', 'exclude': '/odom,/diagnostics'}, 'all but odom'),
        (
            {
                'start_offset_s': '0.5',
                'stop_offset_s': '0.9',
                'topics': '/tractor/twist,/hitch_angle',
            },
            'window',
        ),
    ],
    ids=['all', 'half-speed-exclude', 'offsets-topics'],
)
def test_replay_into_the_recorder_preserves_messages(recorded, tmp_path, options, expect):
    root, _ = recorded
    env = graph_env()
    rec = start_node(
        'recorder_node',
        '-p',
        f'bag_path:={tmp_path / "copy"}',
        '-p',
        'use_sim_time:=true',
        '-p',
        'exclude:=/rosout,/parameter_events,/diagnostics',
        env=env,
        log=tmp_path / 'rec.log',
    )
    args = [f'{k}:={v}' for k, v in options.items()]
    try:
        recorder_up(tmp_path / 'rec.log')  # the player then waits for its subscriptions
        out = subprocess.run(
            [
                sys.executable,
                '-m',
                'tractor_hosm_ros.nodes.replay_node',
                '--ros-args',
                '-p',
                f'bag_path:={root / "bag"}',
                *[x for a in args for x in ('-p', a)],
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        # The player exits once the recorder acknowledged every message: they are in the
        # recorder's queue, and it takes them all when it closes the bag on SIGINT.
        assert 'unacknowledged' not in out.stdout + out.stderr, out.stdout + out.stderr
    finally:
        stop(rec)
    src = list(bag_io.iter_messages(root / 'bag'))
    dst = list(bag_io.iter_messages(tmp_path / 'copy'))
    if expect == 'window':
        t0 = src[0].log_time_ns
        keep = {'/tractor/twist', '/hitch_angle'}
        src = [m for m in src if m.topic in keep and t0 + 0.5e9 <= m.log_time_ns <= t0 + 0.9e9]
    else:
        drop = {'/clock', '/diagnostics'} | ({'/odom'} if expect == 'all but odom' else set())
        src = [m for m in src if m.topic not in drop]
    dst = [m for m in dst if m.topic not in ('/clock', '/diagnostics')]

    def by_topic(ms: list) -> dict:
        return {t: [m.data for m in ms if m.topic == t] for t in {m.topic for m in ms}}

    got, want = by_topic(dst), by_topic(src)
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in want.items()}
    assert got == want  # every message, in order, byte for byte
    assert_no_orphans(env)


def test_the_player_keeps_a_whole_pass_for_resends(recorded, monkeypatch):
    """Each publisher of replay_node keeps one pass of its topic (at least 1000): a message
    the middleware dropped under load is resent at the writer's next heartbeat, seconds
    later; with the graph's 1000 the recorder lost consecutive messages in 8 of 24 loaded
    replays of this bag (doc/recording.md). Built in its own context, not spun."""
    import rclpy

    from tractor_hosm_ros.nodes.replay_node import ReplayNode, history_depth

    assert [history_depth(0, n) for n in (10, 1200, 10**7)] == [1000, 1200, 100_000]
    assert history_depth(50, 1200) == 50
    root, _ = recorded
    env = graph_env()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    ctx = rclpy.Context()
    rclpy.init(
        args=['--ros-args', '-p', f'bag_path:={root / "bag"}'],
        context=ctx,
        domain_id=int(env['ROS_DOMAIN_ID']),
    )
    try:
        node = ReplayNode(context=ctx)
        counts = {t: v['count'] for t, v in bag_io.info(root / 'bag')['topics'].items()}
        depths = {t: node.publisher_qos(t).depth for t in node.topics}
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert depths and all(depths[t] >= max(counts[t], 1000) for t in depths), depths
    assert depths['/tractor/twist'] == round(float(DURATION) / 1e-3)


def _late_clock_log_time_ns(tmp_path, env, grace: str | None) -> int:
    """Log time the recorder gives a message published after a /clock that reaches it 2 s
    late (a middleware resend), with the last-taken /clock two ticks older."""
    import struct

    import rclpy

    from tractor_hosm_ros.bag.log_time import Pending
    from tractor_hosm_ros.bag.msgdefs import message_definition, type_hash
    from tractor_hosm_ros.nodes.recorder_node import RecorderNode

    bag = tmp_path / f'grace_{grace}'
    args = ['--ros-args', '-p', f'bag_path:={bag}', '-p', 'use_sim_time:=true']
    ctx = rclpy.Context()
    rclpy.init(
        args=args + (['-p', f'clock_grace_s:={grace}'] if grace else []),
        context=ctx,
        domain_id=int(env['ROS_DOMAIN_ID']),
    )
    try:
        node = RecorderNode(context=ctx)  # not spun: the test hands it what it would take
        kind = 'std_msgs/msg/Float64'
        handle = node.writer.add_topic(
            '/x', kind, message_definition(kind, node.store)[0], type_hash(kind, node.store), []
        )
        node.counts['/x'] = 0
        ms = 1_000_000
        node.mapper.add_clock(1_000, 1197 * ms)  # source time (ns), simulated time (ns)
        node.mapper.add(
            Pending(
                3_000,
                3_100,
                handle,
                b'\x00\x01\x00\x00' + struct.pack('<d', 1.0),
                time.monotonic() - 2.0,
            )
        )
        node.flush()  # 2 s after the message was taken, its /clock still missing
        node.mapper.add_clock(2_000, 1198 * ms)  # the late /clock, published before it
        node.mapper.add_clock(4_000, 1199 * ms)
        node.flush()
        node.destroy_node()  # closes the bag
    finally:
        rclpy.try_shutdown(context=ctx)
    (m,) = list(bag_io.iter_messages(bag, {'/x'}))
    return m.log_time_ns


def test_a_late_clock_still_gives_the_messages_after_it_their_tick(tmp_path, monkeypatch):
    """The recorder takes the clock to have stopped only after ``clock_grace_s`` (6 s, longer
    than a resend at the writer's next heartbeat). With the flush period (1 s) as the grace,
    messages of a run's last ticks were logged two and three ticks early; shown here too."""
    env = graph_env()
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    assert _late_clock_log_time_ns(tmp_path, env, None) == 1198_000_000
    assert _late_clock_log_time_ns(tmp_path, env, '1.0') == 1197_000_000


def _replay(bag, env) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            sys.executable,
            '-m',
            'tractor_hosm_ros.nodes.replay_node',
            '--ros-args',
            '-p',
            f'bag_path:={bag}',
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_bad_bags_give_clear_errors(recorded, tmp_path):
    root, _ = recorded
    env = graph_env()
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'foreign').mkdir()
    (tmp_path / 'foreign' / 'metadata.yaml').write_text('hello: world\n')
    (tmp_path / 'run.csv').write_text('t_s\n0.0\n')
    truncated = tmp_path / 'truncated'
    shutil.copytree(root / 'bag', truncated)
    mcap = next(truncated.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    cases = {
        tmp_path / 'missing': 'no such bag',
        tmp_path / 'empty': 'not a rosbag2 bag',
        tmp_path / 'foreign': 'cannot read this bag',
        tmp_path / 'run.csv': 'not a rosbag2 bag',
        truncated: 'damaged or truncated|cannot read this bag',
    }
    for bag, message in cases.items():
        out = _replay(bag, env)
        assert out.returncode != 0, bag
        assert re.search(message, out.stderr), (bag, out.stderr)
        assert 'Traceback' not in out.stderr, out.stderr
    with pytest.raises(bag_io.BagError, match='damaged or truncated|cannot read'):
        list(bag_io.iter_messages(truncated))


def test_bag_cli_info_and_recover(recorded, tmp_path, capsys):
    from tractor_hosm_ros.cli.main import main

    root, _ = recorded
    assert main(['bag', 'info', str(root / 'bag')]) == 0
    out = capsys.readouterr().out
    assert '/tractor/twist' in out and 'geometry_msgs/msg/TwistStamped' in out
    assert 'reliable, transient_local' in out
    assert main(['bag', 'recover', str(root / 'bag'), str(tmp_path / 'copy')]) == 0
    assert 'complete' in capsys.readouterr().out
    assert (
        bag_io.info(tmp_path / 'copy')['message_count']
        == bag_io.info(root / 'bag')['message_count']
    )
    assert main(['bag', 'info', str(tmp_path / 'nothing')]) == 2
    assert 'no such bag' in capsys.readouterr().err


@pytest.mark.slow
def test_replay_loops_and_remaps(recorded, tmp_path):
    """loop:=true plays the bag again (clock still increasing), -r renames a topic."""
    root, _ = recorded
    env = graph_env()
    t_before_ns = time.time_ns()
    rec = start_node(
        'recorder_node',
        '-p',
        f'bag_path:={tmp_path / "looped"}',
        '-p',
        'topics:=/renamed/hitch_angle,/clock',
        '-p',
        'flush_period_s:=0.2',
        env=env,
        log=tmp_path / 'rec.log',
    )
    n = bag_io.info(root / 'bag')['topics']['/hitch_angle']['count']
    recorder_up(tmp_path / 'rec.log')
    player = start_node(
        'replay_node',
        '-p',
        f'bag_path:={root / "bag"}',
        '-p',
        'topics:=/hitch_angle',
        '-p',
        'loop:=true',
        '-p',
        'rate_factor:=2.0',
        '-r',
        '/hitch_angle:=/renamed/hitch_angle',
        env=env,
        log=tmp_path / 'player.log',
    )
    try:
        wait_until_flushed(
            tmp_path / 'looped', {'/renamed/hitch_angle': 2 * n}, 'two passes of the bag'
        )
    finally:
        stop(player)
        stop(rec)
    store = bag_io.typestore()
    original = [
        bag_io.decode(m.msgtype, m.data, store).data
        for m in bag_io.iter_messages(root / 'bag', {'/hitch_angle'})
    ]
    looped = [
        bag_io.decode(m.msgtype, m.data, store).data
        for m in bag_io.iter_messages(tmp_path / 'looped', {'/renamed/hitch_angle'})
    ]
    assert len(original) == n
    assert len(looped) >= 2 * n
    assert looped[:n] == original and looped[n : 2 * n] == original
    clock = [
        bag_io.decode(m.msgtype, m.data, store).clock
        for m in bag_io.iter_messages(tmp_path / 'looped', {'/clock'})
    ]
    t = [c.sec + c.nanosec * 1e-9 for c in clock]
    assert all(b > a for a, b in zip(t, t[1:]))  # the clock never goes back on a loop
    assert t[-1] > 2 * float(DURATION) * 0.9
    # a wall-clock recording (no use_sim_time) logs the receive time, as rosbag2 does; the
    # publish time is the source timestamp, never after it
    t_after_ns = time.time_ns()
    for m in bag_io.iter_messages(tmp_path / 'looped'):
        assert t_before_ns <= m.publish_time_ns <= m.log_time_ns <= t_after_ns
    assert_no_orphans(env)
