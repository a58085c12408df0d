"""Bag files without ROS: the writer's layout, CRCs, compressions, damage, recovery, log times.

Bags are written by ``bag_writer`` and read back by every reader the project supports (bag_io,
rosbags' AnyReader, mcap with mcap-ros2 decoding); one byte flipped inside a chunk, the data
section or the summary is found by ``bag check`` and a recovery keeps the other chunks.
"""

from __future__ import annotations

import pathlib
import re
import struct

import pytest
import yaml

pytest.importorskip('mcap')
pytest.importorskip('rosbags')

from tractor_hosm_ros.bag import io as bag_io  # noqa: E402
from tractor_hosm_ros.bag.check import scan  # noqa: E402
from tractor_hosm_ros.bag.log_time import Pending, SimTimeMapper, clock_ns_from_cdr  # noqa: E402
from tractor_hosm_ros.bag.msgdefs import (  # noqa: E402
    DELIMITER,
    installed_definition,
    message_definition,
    type_hash,
)
from tractor_hosm_ros.bag.writer import COMPRESSIONS, BagWriteError, BagWriter, qos_dict  # noqa: E402
from tractor_hosm_ros.cli.main import main  # noqa: E402

STORE = bag_io.typestore()
FLOAT = 'std_msgs/msg/Float64'
TWIST = 'geometry_msgs/msg/TwistStamped'
N = 3000
QOS = qos_dict('keep_last', 1000, 'reliable', 'transient_local', 0, 0, 'automatic', 0, False)


def _float(v: float) -> bytes:
    return bytes(STORE.serialize_cdr(STORE.types[FLOAT](data=v), FLOAT))


def _twist(t_ns: int, vy: float) -> bytes:
    T = STORE.types
    msg = T[TWIST](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
            frame_id='base_link',
        ),
        twist=T['geometry_msgs/msg/Twist'](
            linear=T['geometry_msgs/msg/Vector3'](x=5.0, y=vy, z=0.0),
            angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.1),
        ),
    )
    return bytes(STORE.serialize_cdr(msg, TWIST))


def write_bag(
    path: pathlib.Path, compression: str, close: bool = True, flush_every: int = 0
) -> BagWriter:
    """N ticks of two topics at 1 ms; small chunks so the file has many."""
    w = BagWriter(path, compression=compression, chunk_size=16 * 1024)
    topics = {}
    for name, kind in (('/hitch_angle', FLOAT), ('/tractor/twist', TWIST)):
        text, _ = message_definition(kind, STORE)
        topics[name] = w.add_topic(name, kind, text, type_hash(kind, STORE), [QOS])
    for k in range(N):
        t = k * 1_000_000
        w.write(topics['/tractor/twist'], t, _twist(t, 1e-3 * k), publish_time_ns=t + 7)
        w.write(topics['/hitch_angle'], t, _float(0.5 * k), publish_time_ns=t + 9)
        if flush_every and k % flush_every == flush_every - 1:
            w.flush()
    if close:
        w.close()
    return w


@pytest.fixture(params=COMPRESSIONS)
def bag(request, tmp_path):
    write_bag(tmp_path / 'bag', request.param)
    return tmp_path / 'bag', request.param


def _mcap(bag: pathlib.Path) -> pathlib.Path:
    return bag / f'{bag.name}_0.mcap'


def test_every_reader_reads_every_compression(bag):
    path, compression = bag
    meta = bag_io.info(path)
    assert meta['message_count'] == 2 * N and meta['compression'] == compression
    assert meta['chunks'] > 5
    msgs = list(bag_io.iter_messages(path, {'/hitch_angle'}))
    assert [bag_io.decode(m.msgtype, m.data, STORE).data for m in msgs] == [
        0.5 * k for k in range(N)
    ]
    assert [m.publish_time_ns - m.log_time_ns for m in msgs] == [9] * N
    from rosbags.highlevel import AnyReader

    with AnyReader([path], default_typestore=STORE) as reader:
        assert sum(1 for _ in reader.messages()) == 2 * N
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with _mcap(path).open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()], validate_crcs=True)
        ys = [d.twist.linear.y for _, c, _, d in reader.iter_decoded_messages(['/tractor/twist'])]
    assert ys == pytest.approx([1e-3 * k for k in range(N)])


def test_every_crc_is_written_and_holds(bag):
    path, compression = bag
    result = scan(_mcap(path))
    assert result.ok and result.complete
    assert all(c.crc_ok is True for c in result.chunks)  # a CRC in every chunk, holding
    assert {c.compression for c in result.chunks} == {compression}
    assert result.data_crc_ok is True and result.summary_crc_ok is True
    assert main(['bag', 'check', str(path)]) == 0


def test_layout_is_rosbag2s(bag, tmp_path):
    from mcap.reader import make_reader

    path, _ = bag
    with _mcap(path).open('rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert header.library.startswith('tractor_hosm_ros ')
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg'
        assert schema.data.decode() == installed_definition(schema.name)
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        schema = summary.schemas[channel.schema_id]
        assert channel.metadata['topic_type_hash'] == STORE.hash_rihs01(schema.name)
        assert yaml.safe_load(channel.metadata['offered_qos_profiles']) == [QOS]
    assert set(records) == {'rosbag2'}
    assert records['rosbag2']['ROS_DISTRO'] == 'jazzy'
    serialized = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    on_disk = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert serialized == on_disk
    assert on_disk['ros_distro'] == 'jazzy' and on_disk['version'] == 9
    assert list(on_disk) == [
        'version',
        'storage_identifier',
        'duration',
        'starting_time',
        'message_count',
        'topics_with_message_count',
        'compression_format',
        'compression_mode',
        'relative_file_paths',
        'files',
        'custom_data',
        'ros_distro',
    ]
    assert on_disk['relative_file_paths'] == [f'{path.name}_0.mcap']
    assert on_disk['duration']['nanoseconds'] == (N - 1) * 1_000_000


def test_message_definition_is_the_installed_files_as_rosbag2_joins_them():
    text = installed_definition(TWIST)
    sections = text.split(DELIMITER)
    # root first, then dependencies depth first in sorted order, each written once
    assert [s.split('\n', 1)[0] for s in sections[1:]] == [
        'MSG: geometry_msgs/Twist',
        'MSG: geometry_msgs/Vector3',
        'MSG: std_msgs/Header',
        'MSG: builtin_interfaces/Time',
    ]
    assert 'std_msgs/Header header' in sections[0] and sections[0].startswith('#')
    # every section is a .msg file verbatim (comments kept)
    assert '# This expresses velocity in free space' in sections[1]
    # a type whose files are not installed falls back to the type store's text
    fallback = message_definition('nosuch_msgs/msg/Thing', _FakeStore())
    assert fallback == ('generated', 'type store')


class _FakeStore:
    def generate_msgdef(self, msgtype, ros_version):
        return 'generated', 'msg'


@pytest.mark.parametrize('compression', COMPRESSIONS)
def test_a_flipped_byte_in_a_chunk_is_named_and_dropped(tmp_path, compression, capsys):
    path = tmp_path / 'bag'
    write_bag(path, compression)
    f = _mcap(path)
    good = scan(f)
    victim = good.chunks[3]
    data = bytearray(f.read_bytes())
    # inside the chunk's records (past its 9-byte record header and its fixed fields)
    at = (
        victim.offset
        + 9
        + 8
        + 8
        + 8
        + 4
        + 4
        + len(compression if compression != 'none' else '')
        + 8
        + 40
    )
    data[at] ^= 0x20
    f.write_bytes(bytes(data))
    result = scan(f)
    assert [c.index for c in result.bad_chunks] == [3]
    assert result.data_crc_ok is False  # the data-section CRC covers the chunk too
    assert main(['bag', 'check', str(path)]) == 1
    out = capsys.readouterr().out
    assert re.search(r'first bad chunk: #3 at byte \d+', out), out
    with pytest.raises(bag_io.BagError, match='damaged|cannot read'):
        list(bag_io.iter_messages(path))
    assert main(['bag', 'recover', str(path), str(tmp_path / 'rescued')]) == 0
    out = capsys.readouterr().out
    assert f'kept {len(good.chunks) - 1} of {len(good.chunks)} chunks, dropped 1' in out
    rescued = bag_io.info(tmp_path / 'rescued')
    assert rescued['message_count'] == 2 * N - victim.messages
    assert rescued['compression'] == compression
    assert scan(_mcap(tmp_path / 'rescued')).ok


def test_a_damaged_first_chunk_loses_only_its_messages(tmp_path, capsys):
    """The first chunk defines every channel; the summary section repeats the definitions, so
    the later chunks' messages are recovered (they were lost with a 'no readable MCAP
    records' error before)."""
    path = tmp_path / 'bag'
    write_bag(path, 'zstd')
    f = _mcap(path)
    good = scan(f)
    victim = good.chunks[0]
    data = bytearray(f.read_bytes())
    data[victim.offset + 200] ^= 0xFF
    f.write_bytes(bytes(data))
    assert [c.index for c in scan(f).bad_chunks] == [0]
    assert main(['bag', 'recover', str(path), str(tmp_path / 'rescued')]) == 0
    out = capsys.readouterr().out
    assert f'kept {len(good.chunks) - 1} of {len(good.chunks)} chunks, dropped 1' in out
    rescued = bag_io.info(tmp_path / 'rescued')
    assert rescued['message_count'] == 2 * N - victim.messages
    assert set(rescued['topics']) == {'/hitch_angle', '/tractor/twist'}


def test_flipped_bytes_in_summary_and_data_section_are_reported(tmp_path, capsys):
    path = tmp_path / 'bag'
    write_bag(path, 'zstd')
    f = _mcap(path)
    raw = f.read_bytes()
    summary_start = struct.unpack_from('<Q', raw, len(raw) - 8 - 29 + 9)[0]
    damaged = bytearray(raw)
    damaged[summary_start + 20] ^= 0x01
    f.write_bytes(bytes(damaged))
    result = scan(f)
    assert result.summary_crc_ok is False and not result.bad_chunks and not result.ok
    assert main(['bag', 'check', str(path)]) == 1
    assert 'summary CRC: MISMATCH' in capsys.readouterr().out
    damaged = bytearray(raw)
    damaged[8 + 9 + 4 + 4 + 4 + 2] ^= 0x01  # a character of the header's library string
    f.write_bytes(bytes(damaged))
    result = scan(f)
    assert result.data_crc_ok is False and not result.bad_chunks


@pytest.mark.parametrize('compression', COMPRESSIONS)
def test_a_killed_writer_leaves_every_flushed_chunk(tmp_path, compression):
    path = tmp_path / 'bag'
    w = write_bag(path, compression, close=False, flush_every=500)
    flushed = N // 500 * 500
    w.abandon()  # what SIGKILL leaves: chunks up to the last flush, no summary
    f = _mcap(path)
    data = f.read_bytes()
    f.write_bytes(data + b'\x05\xff\xff')  # and a record cut in the middle
    with pytest.raises(bag_io.BagError, match='did not close this bag'):
        bag_io.info(path)
    messages, status = bag_io.read_partial(path)
    assert not status['complete'] and status['dropped_chunks'] == 0
    assert sum(m.topic == '/hitch_angle' for m in messages) == flushed
    out = bag_io.recover(path, tmp_path / 'rescued')
    assert out['counts'] == {'/tractor/twist': flushed, '/hitch_angle': flushed}
    assert bag_io.info(tmp_path / 'rescued')['compression'] == compression
    assert scan(_mcap(tmp_path / 'rescued')).ok


def test_writer_refuses_bad_options(tmp_path):
    with pytest.raises(BagWriteError, match='must be one of'):
        BagWriter(tmp_path / 'a', compression='gzip')
    (tmp_path / 'b').mkdir()
    with pytest.raises(BagWriteError, match='exists already'):
        BagWriter(tmp_path / 'b')


# --- log time on the simulated clock ---------------------------------------------------------


def _clock_cdr(ns: int) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<iI', ns // 10**9, ns % 10**9)


def test_clock_cdr_is_decoded_in_both_byte_orders():
    assert clock_ns_from_cdr(_clock_cdr(3_250_000_001)) == 3_250_000_001
    big = b'\x00\x00\x00\x00' + struct.pack('>iI', 2, 5)
    assert clock_ns_from_cdr(big) == 2_000_000_005


def test_messages_get_the_clock_published_before_them_whatever_the_arrival_order():
    """Clock k published at source time 100 k + 10; message of tick k at 100 k + 30. The
    recorder takes the messages late and out of order; each must land on its tick."""
    m = SimTimeMapper()
    period = 1_000_000
    msgs = [Pending(100 * k + 30, 0, 'x', bytes([k])) for k in range(10)]
    early = Pending(5, 0, 'config', b'c')  # published before the first clock
    for msg in [msgs[3], msgs[0], early]:
        m.add(msg)
    assert m.resolve() == []  # no clock yet: nothing can be placed
    m.add_clock(10, 0)
    placed = m.resolve()
    assert [p[1] for p in placed] == [early]  # msg 0 still waits: no later clock yet
    for k in range(1, 6):
        m.add_clock(100 * k + 10, k * period)
    for msg in msgs[1:3] + msgs[4:8]:
        m.add(msg)
    placed += m.resolve()
    assert {p[1].data[0]: p[0] for p in placed if p[1] is not early} == {
        k: k * period for k in range(5)
    }
    assert [p[1].data for p in placed[1:]] == [bytes([k]) for k in range(5)]  # published order
    placed = m.resolve(all_pending=True)  # at close: the clock of tick 5 is the last
    assert [(p[1].data[0], p[0]) for p in placed] == [
        (5, 5 * period),
        (6, 5 * period),
        (7, 5 * period),
    ]
    assert m.placed_without_later_clock == 3


def test_a_stopped_clock_places_old_messages_at_its_last_value():
    m = SimTimeMapper()
    m.add_clock(0, 0)
    m.add_clock(100, 7)
    old, new = Pending(150, 0, 'x', b'a', taken_s=1.0), Pending(160, 0, 'x', b'b', taken_s=5.0)
    m.add(old)
    m.add(new)
    assert m.resolve(taken_before_s=2.0) == [(7, old)]
    assert m.pending == [new]
    assert m.resolve(taken_before_s=2.0) == []


def test_without_any_clock_the_receive_time_is_kept():
    m = SimTimeMapper()
    msg = Pending(10, 42, 'x', b'a')
    m.add(msg)
    assert m.resolve() == []
    assert m.resolve(all_pending=True) == [(42, msg)]
