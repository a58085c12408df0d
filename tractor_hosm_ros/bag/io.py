"""rosbag2 bags (MCAP storage, metadata version 9) without rclpy: open, read, check, recover.

Bags are written by :mod:`bag_writer` (the recorder, ``bag recover``) and read here with the
``mcap`` package's reader, whatever their chunk compression (none, zstd, lz4), with every chunk
CRC verified as it is read. A bag whose recorder was killed (no ``metadata.yaml``, no MCAP
summary) is read by :func:`read_partial` chunk by chunk with :mod:`bag_check`, up to its last
complete record, keeping only chunks whose CRC holds; :func:`recover` writes that out as a
complete bag.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from typing import Any, Iterator

from ..core.errors import InputError


class BagError(InputError):
    """A bag that is missing, empty, truncated, foreign or otherwise unreadable."""


TYPESTORE_NAME = 'ROS2_JAZZY'


def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(getattr(Stores, TYPESTORE_NAME))


# --- QoS: rclpy-like profile -> rosbag2's version-9 dict ------------------------------------


def qos_from_profile(profile: Any) -> dict[str, Any]:
    """rosbag2's version-9 QoS dict of an rclpy ``QoSProfile`` (attribute access only: policy
    enums by name, durations by ``nanoseconds``)."""
    from .writer import qos_dict

    def name(policy: Any) -> str:
        return str(getattr(policy, 'name', policy)).lower()

    return qos_dict(
        history=name(profile.history),
        depth=int(profile.depth),
        reliability=name(profile.reliability),
        durability=name(profile.durability),
        deadline_ns=int(profile.deadline.nanoseconds),
        lifespan_ns=int(profile.lifespan.nanoseconds),
        liveliness=name(profile.liveliness),
        liveliness_lease_duration_ns=int(profile.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


# --- reading ---------------------------------------------------------------------------------


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    qos: list[dict[str, Any]] = field(default_factory=list)
    publish_time_ns: int = 0


def bag_dir(path: str | pathlib.Path) -> pathlib.Path:
    """The bag directory of ``path`` (a bag directory or its ``.mcap`` file), checked."""
    p = pathlib.Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag (directory or .mcap file)')
    if p.is_file():
        if p.suffix != '.mcap':
            raise BagError(f'{p}: not a rosbag2 bag (expected a bag directory or a .mcap file)')
        p = p.parent
    if not (p / 'metadata.yaml').exists():
        mcaps = sorted(p.glob('*.mcap'))
        if mcaps:
            raise BagError(
                f'{p}: no metadata.yaml - the recorder did not close this bag '
                f'(killed?); recover what it flushed with: '
                f'tractor-hosm bag recover {p} {p}_recovered'
            )
        raise BagError(f'{p}: not a rosbag2 bag (no metadata.yaml, no .mcap file)')
    return p


def mcap_file(path: str | pathlib.Path) -> pathlib.Path:
    """The ``.mcap`` file of a complete bag, as ``metadata.yaml`` names it."""
    import yaml

    p = bag_dir(path)
    try:
        doc = yaml.safe_load((p / 'metadata.yaml').read_text())
        info_ = doc['rosbag2_bagfile_information']
        if info_['storage_identifier'] != 'mcap':
            raise BagError(f'{p}: storage {info_["storage_identifier"]!r} is not mcap')
        files = [p / f for f in info_['relative_file_paths']]
    except BagError:
        raise
    except Exception as err:  # yaml errors, missing keys, wrong types
        raise BagError(
            f"{p}: cannot read this bag: metadata.yaml is not rosbag2's "
            f'({type(err).__name__}: {err})'
        ) from err
    if len(files) != 1:
        raise BagError(
            f'{p}: cannot read this bag: {len(files)} storage files (split bags are not supported)'
        )
    if not files[0].is_file():
        raise BagError(f'{p}: cannot read this bag: {files[0].name} is missing')
    return files[0]


@dataclass
class _Opened:
    path: pathlib.Path
    reader: Any
    summary: Any
    fh: Any

    def close(self) -> None:
        self.fh.close()


def _open(path: str | pathlib.Path) -> _Opened:
    from mcap.reader import make_reader

    f = mcap_file(path)
    fh = f.open('rb')
    try:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
    except Exception as err:  # bad magic, cut off, bad footer or summary, CRC
        fh.close()
        raise BagError(
            f'{f.parent}: cannot read this bag: {type(err).__name__}: {err} '
            f'(tractor-hosm bag check {f.parent} tells more)'
        ) from err
    if summary is None or summary.statistics is None:
        fh.close()
        raise BagError(f'{f.parent}: cannot read this bag: its MCAP file has no summary')
    return _Opened(f.parent, reader, summary, fh)


def _qos_of(channel: Any) -> list[dict[str, Any]]:
    import yaml

    text = channel.metadata.get('offered_qos_profiles', '')
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return [q for q in value if isinstance(q, dict)] if isinstance(value, list) else []


def iter_messages(path: str | pathlib.Path, topics: set[str] | None = None) -> Iterator[BagMessage]:
    """Every message of a complete bag in log-time order (raw CDR, with offered QoS); every
    chunk read is CRC-checked."""
    bag = _open(path)
    try:
        schemas = bag.summary.schemas
        qos_of = {cid: _qos_of(c) for cid, c in bag.summary.channels.items()}
        try:
            for schema, channel, message in bag.reader.iter_messages(
                topics=sorted(topics) if topics is not None else None, log_time_order=True
            ):
                msgtype = schema.name if schema is not None else schemas.get(channel.schema_id).name
                yield BagMessage(
                    channel.topic,
                    msgtype,
                    message.log_time,
                    bytes(message.data),
                    qos_of[channel.id],
                    message.publish_time,
                )
        except Exception as err:
            raise BagError(
                f'{bag.path}: bag is damaged or truncated: '
                f'{type(err).__name__}: {err} '
                f'(tractor-hosm bag check {bag.path} names the bad chunk)'
            ) from err
    finally:
        bag.close()


def info(path: str | pathlib.Path) -> dict[str, Any]:
    """Topics, types, counts, QoS, start, duration, compression and chunks of a complete bag."""
    bag = _open(path)
    try:
        s = bag.summary
        stats = s.statistics
        topics: dict[str, dict[str, Any]] = {}
        for cid, c in s.channels.items():
            schema = s.schemas.get(c.schema_id)
            t = topics.setdefault(
                c.topic,
                {
                    'type': schema.name if schema is not None else '',
                    'count': 0,
                    'qos': _qos_of(c),
                    'type_hash': c.metadata.get('topic_type_hash', ''),
                    'definition': bytes(schema.data).decode() if schema is not None else '',
                },
            )
            t['count'] += stats.channel_message_counts.get(cid, 0)
        n = stats.message_count
        header = bag.reader.get_header()
        compressions = sorted({ci.compression or 'none' for ci in s.chunk_indexes})
        return {
            'path': str(bag.path),
            'message_count': n,
            'start_ns': stats.message_start_time,
            'end_ns': stats.message_end_time,
            'duration_s': (stats.message_end_time - stats.message_start_time) * 1e-9 if n else 0.0,
            'topics': topics,
            'chunks': len(s.chunk_indexes),
            'compression': ','.join(compressions) or 'none',
            'profile': header.profile,
            'library': header.library,
            'size_bytes': mcap_file(path).stat().st_size,
        }
    finally:
        bag.close()


def check(path: str | pathlib.Path) -> Any:
    """:func:`bag_check.scan` of a bag's ``.mcap`` file (complete or not), messages not kept."""
    from .check import scan

    f = _storage_file(path)
    try:
        return scan(f, keep_messages=False)
    except (OSError, ValueError) as err:
        raise BagError(f'{f}: {err}') from err


def _storage_file(path: str | pathlib.Path) -> pathlib.Path:
    p = pathlib.Path(path)
    if not p.exists():
        raise BagError(f'{p}: no such bag (directory or .mcap file)')
    files = [p] if p.is_file() else sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p}: no .mcap file')
    return files[0]


def read_partial(path: str | pathlib.Path) -> tuple[list[BagMessage], dict[str, Any]]:
    """Read a (possibly killed recorder's) ``.mcap`` up to its last complete record.

    Only chunks whose CRC holds are kept. Returns the messages in log-time order (per-topic
    order kept) and a status: ``complete`` (DataEnd and footer read), ``error`` (why the read
    stopped, or None), ``chunks`` and ``dropped_chunks`` (CRC mismatch or undecodable),
    ``dropped_messages`` (messages of channels defined only in a dropped chunk), ``qos`` and
    ``channels`` (per topic), ``schemas`` (per type: encoding, definition) and ``compression``.
    """
    from .check import scan

    f = _storage_file(path)
    try:
        result = scan(f)
    except (OSError, ValueError) as err:
        raise BagError(f'{f}: {err}') from err
    if not result.channels and not result.messages:
        why = result.end_error or (
            f'all {len(result.chunks)} chunks damaged' if result.chunks else 'no chunks'
        )
        raise BagError(f'{f}: no readable MCAP records ({why})')
    by_id = {
        cid: (c.topic, result.schemas[c.schema_id].name if c.schema_id in result.schemas else '', c)
        for cid, c in result.channels.items()
    }
    out = [
        BagMessage(
            by_id[m.channel_id][0],
            by_id[m.channel_id][1],
            m.log_time_ns,
            m.data,
            publish_time_ns=m.publish_time_ns,
        )
        for m in result.messages
    ]
    out.sort(key=lambda m: m.log_time_ns)  # stable: per-topic order is kept
    bad = result.bad_chunks
    status: dict[str, Any] = {
        'complete': result.complete,
        'error': result.end_error,
        'chunks': len(result.chunks),
        'dropped_chunks': len(bad),
        'first_bad_chunk': bad[0] if bad else None,
        'dropped_messages': result.orphans,
        'qos': {t: _qos_of(c) for t, _, c in by_id.values()},
        'channels': {t: c for t, _, c in by_id.values()},
        'schemas': {s.name: (s.encoding, s.data.decode()) for s in result.schemas.values()},
        'compression': result.compressions()[0] if len(result.compressions()) == 1 else None,
        'scan': result,
    }
    return out, status


def recover(
    src: str | pathlib.Path, dst: str | pathlib.Path, compression: str | None = None
) -> dict[str, Any]:
    """Write what ``src`` holds in chunks whose CRC holds as a complete bag ``dst``.

    ``compression`` defaults to that of the source's chunks. Returns ``{'counts': per-topic
    message counts written, 'status': read_partial's status}``.
    """
    from .msgdefs import type_hash
    from .writer import DEFAULT_COMPRESSION, BagWriteError, BagWriter

    messages, status = read_partial(src)
    if pathlib.Path(dst).exists():
        raise BagError(f'{dst} exists already; not overwriting')
    store = typestore()
    chosen = compression or status['compression'] or DEFAULT_COMPRESSION
    try:
        writer = BagWriter(dst, compression=chosen)
    except BagWriteError as err:
        raise BagError(str(err)) from err
    topics: dict[str, Any] = {}
    counts: dict[str, int] = {}
    try:
        for m in messages:
            if m.topic not in topics:
                channel = status['channels'][m.topic]
                encoding, definition = status['schemas'].get(m.msgtype, ('ros2msg', ''))
                rihs01 = channel.metadata.get('topic_type_hash') or type_hash(m.msgtype, store)
                topics[m.topic] = writer.add_topic(
                    m.topic,
                    m.msgtype,
                    definition,
                    rihs01,
                    status['qos'][m.topic],
                    schema_encoding=encoding,
                )
                counts[m.topic] = 0
            writer.write(topics[m.topic], m.log_time_ns, m.data, m.publish_time_ns)
            counts[m.topic] += 1
    finally:
        writer.close()
    return {'counts': counts, 'status': status}


def decode(msgtype: str, data: bytes, store: Any | None = None) -> Any:
    """Deserialise CDR ``data`` of ``msgtype`` with the Jazzy typestore."""
    return (store or typestore()).deserialize_cdr(data, msgtype)


# --- a recorded run as the simulator's rows -------------------------------------------------


def read_columns(
    path: str | pathlib.Path,
) -> tuple[dict[str, Any], dict[str, Any] | None, dict[str, Any]]:
    """The per-tick columns of ``tractor-hosm simulate`` assembled from a recorded run.

    Returns ``(columns, config_mapping_or_None, info)``. The period comes from the recorded
    configuration (``controller/config``), so the bag needs it.
    """
    import yaml

    from ..core.rows import ROW_ORDERED, ROW_REQUIRED, ROW_STAMPED, RowAssembler
    from ..core.topics import RUN_CONFIG

    store = typestore()
    bag_info = info(path)
    present = {t.lstrip('/'): t for t in bag_info['topics']}
    config = None
    if RUN_CONFIG in present:
        for m in iter_messages(path, {present[RUN_CONFIG]}):
            config = yaml.safe_load(decode(m.msgtype, m.data, store).data)
    if config is None:
        raise BagError(
            f'{bag_info["path"]}: no {RUN_CONFIG} message, so the control period '
            'and the run configuration are unknown (was controller_node recorded?)'
        )
    missing = [t for t in ROW_REQUIRED if t not in present]
    if missing:
        raise BagError(f'{bag_info["path"]}: not a recorded tractor run: no {", ".join(missing)}')
    period_s = float(config['controller']['period_s'])
    row_topics = tuple(t for t in ROW_STAMPED + ROW_ORDERED if t in present)
    assembler = RowAssembler(period_s, row_topics)
    wanted = {present[t] for t in row_topics}
    for m in iter_messages(path, wanted):
        assembler.put(m.topic.lstrip('/'), decode(m.msgtype, m.data, store))
    cols = assembler.columns()
    if cols['t_s'].size == 0:
        raise BagError(
            f'{bag_info["path"]}: no complete tick (waiting for {", ".join(assembler.missing())})'
        )
    meta = {
        **bag_info,
        'ticks': int(cols['t_s'].size),
        'row_topics': list(row_topics),
        'incomplete_tail_missing': assembler.missing(),
    }
    return cols, config, meta


def tracking_from_bag(
    path: str | pathlib.Path,
    motion: str = '/tractor/twist',
    reference: str = '/reference/twist',
    engaged: str = '/controller/engaged',
    error: str = '/controller/tracking_error',
) -> dict[str, Any]:
    """Tracking errors of a by-wire run from its bag, from the first engagement on.

    Two measures: ``rms_e_*`` interpolates the reference onto the recorder's receive times
    of the motion messages (the two come from different clocks, the tractor's and the
    controller computer's, and the reference arrives a few ms later, which this measure
    counts as error); ``controller_rms_e_*`` is the error the controller itself measured,
    bus sample against the reference of the same period (``controller/tracking_error``).
    Also: max-abs values, the number of samples, the span and the fraction of it engaged.
    """
    import numpy as np

    store = typestore()

    def series(topic: str) -> Any:
        rows = []
        for m in iter_messages(path, {topic}):
            d = decode(m.msgtype, m.data, store)
            rows.append((m.log_time_ns * 1e-9, d.twist.linear.y, d.twist.angular.z))
        if not rows:
            raise BagError(f'{path}: no {topic} messages')
        return np.array(rows)

    x, r, e = series(motion), series(reference), series(error)
    changes = [
        (m.log_time_ns * 1e-9, bool(decode(m.msgtype, m.data, store).data))
        for m in iter_messages(path, {engaged})
    ]
    on = [t for t, v in changes if v]
    if not on:
        raise BagError(f'{path}: the controller never engaged ({engaged})')
    t0, t1 = on[0], min(x[-1, 0], r[-1, 0])
    keep = (x[:, 0] >= t0) & (x[:, 0] <= t1)
    e_y = x[keep, 1] - np.interp(x[keep, 0], r[:, 0], r[:, 1])
    e_z = x[keep, 2] - np.interp(x[keep, 0], r[:, 0], r[:, 2])
    engaged_s, state, t_prev = 0.0, False, t0
    for t, v in changes + [(t1, False)]:
        t = min(max(t, t0), t1)
        if state:
            engaged_s += t - t_prev
        state, t_prev = v, t
    ctl = e[(e[:, 0] >= t0) & (e[:, 0] <= t1)]
    return {
        'controller_rms_e_y_mps': float(np.sqrt(np.mean(ctl[:, 1] ** 2))),
        'controller_rms_e_z_rps': float(np.sqrt(np.mean(ctl[:, 2] ** 2))),
        'rms_e_y_mps': float(np.sqrt(np.mean(e_y**2))),
        'max_abs_e_y_mps': float(np.max(np.abs(e_y))),
        'rms_e_z_rps': float(np.sqrt(np.mean(e_z**2))),
        'max_abs_e_z_rps': float(np.max(np.abs(e_z))),
        'samples': int(keep.sum()),
        'span_s': float(t1 - t0),
        'engaged_fraction': engaged_s / (t1 - t0) if t1 > t0 else 0.0,
    }
