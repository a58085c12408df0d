"""rosbag2 bags (MCAP storage, metadata version 9) without rclpy: open, read, recover, rows.

The recorder writes with ``rosbags``; everything here reads with it too, except a bag whose
recorder was killed (no ``metadata.yaml``, no MCAP summary), which :func:`read_partial` streams
with the ``mcap`` reader up to the last complete record and :func:`recover` turns back into a
complete bag.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from typing import Any, Iterator

from .core.errors import TractorHosmError


class BagError(TractorHosmError):
    """A bag that is missing, empty, truncated, foreign or otherwise unreadable."""


TYPESTORE_NAME = 'ROS2_JAZZY'


def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(getattr(Stores, TYPESTORE_NAME))


# --- QoS: rclpy-like profile <-> rosbags Qos --------------------------------------------------


def qos_from_profile(profile: Any) -> Any:
    """rosbags ``Qos`` from an rclpy ``QoSProfile`` (attribute access only; enums by value)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def t(duration: Any) -> QosTime:
        ns = int(duration.nanoseconds)
        return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=t(profile.deadline), lifespan=t(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=t(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


# --- reading ---------------------------------------------------------------------------------


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    qos: list[Any] = field(default_factory=list)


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
            raise BagError(f'{p}: no metadata.yaml - the recorder did not close this bag '
                           f'(killed?); recover what it flushed with: '
                           f'tractor-hosm bag recover {p} {p}_recovered')
        raise BagError(f'{p}: not a rosbag2 bag (no metadata.yaml, no .mcap file)')
    return p


def open_reader(path: str | pathlib.Path) -> Any:
    """An opened rosbags ``AnyReader`` on a complete bag, with errors made readable."""
    from rosbags.highlevel import AnyReader

    p = bag_dir(path)
    reader = AnyReader([p], default_typestore=typestore())
    try:
        reader.open()
    except Exception as err:  # rosbags raises ReaderError and friends, yaml errors, OSError
        raise BagError(f'{p}: cannot read this bag: {err}') from err
    return reader


def _offered_qos(conn: Any) -> list[Any]:
    from rosbags.rosbag2.metadata import parse_qos

    qos = list(getattr(conn.ext, 'offered_qos_profiles', []) or [])
    if qos and not hasattr(qos[0], 'reliability'):
        qos = parse_qos(qos)
    return qos


def iter_messages(path: str | pathlib.Path, topics: set[str] | None = None
                  ) -> Iterator[BagMessage]:
    """Every message of a complete bag in log-time order (raw CDR, with offered QoS)."""
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        qos_of = {c.id: _offered_qos(c) for c in conns}
        try:
            for conn, log_time, data in reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, log_time, bytes(data), qos_of[conn.id])
        except Exception as err:
            raise BagError(f'{reader.paths[0]}: bag is damaged or truncated: {err}') from err
    finally:
        reader.close()


def info(path: str | pathlib.Path) -> dict[str, Any]:
    """Topics, types, counts, start and duration of a complete bag."""
    reader = open_reader(path)
    try:
        topics: dict[str, dict[str, Any]] = {}
        for c in reader.connections:
            t = topics.setdefault(c.topic, {'type': c.msgtype, 'count': 0,
                                            'qos': _offered_qos(c)})
            t['count'] += c.msgcount
        return {'path': str(bag_dir(path)), 'message_count': reader.message_count,
                'start_ns': reader.start_time, 'end_ns': reader.end_time,
                'duration_s': (reader.end_time - reader.start_time) * 1e-9
                if reader.message_count else 0.0,
                'topics': topics}
    finally:
        reader.close()


def read_partial(path: str | pathlib.Path) -> tuple[list[BagMessage], dict[str, Any]]:
    """Stream a killed recorder's ``.mcap`` up to its last complete record.

    Returns the messages and ``{'complete': bool, 'error': str | None}``: a missing footer or
    a record cut in the middle ends the stream; everything before it is returned.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    p = pathlib.Path(path)
    files = [p] if p.is_file() else sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p}: no .mcap file')
    out: list[BagMessage] = []
    status: dict[str, Any] = {'complete': True, 'error': None}
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str, str]] = {}
    with files[0].open('rb') as fh:
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ''),
                                           record.metadata.get('offered_qos_profiles', ''))
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, msgtype, _ = channels[record.channel_id]
                    out.append(BagMessage(topic, msgtype, record.log_time, bytes(record.data)))
        except Exception as err:  # EndOfFile, truncated record, bad magic, CRC
            status = {'complete': False, 'error': f'{type(err).__name__}: {err}'}
    if not channels and not out:
        raise BagError(f'{files[0]}: no readable MCAP records ({status["error"]})')
    out.sort(key=lambda m: m.log_time_ns)  # stable: per-topic order is kept
    status['qos'] = {t: q for t, _, q in channels.values()}
    return out, status


def recover(src: str | pathlib.Path, dst: str | pathlib.Path) -> dict[str, int]:
    """Write what a killed recorder flushed to ``src`` as a complete bag ``dst``.

    Returns the per-topic message counts of the recovered bag.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos
    import yaml

    messages, status = read_partial(src)
    if pathlib.Path(dst).exists():
        raise BagError(f'{dst} exists already; not overwriting')
    store = typestore()
    writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns: dict[str, Any] = {}
    counts: dict[str, int] = {}
    try:
        for m in messages:
            if m.topic not in conns:
                raw = status['qos'].get(m.topic) or ''
                qos = parse_qos(yaml.safe_load(raw)) if raw else []
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=store,
                                                       offered_qos_profiles=qos)
                counts[m.topic] = 0
            writer.write(conns[m.topic], m.log_time_ns, m.data)
            counts[m.topic] += 1
    finally:
        writer.close()
    return counts


def decode(msgtype: str, data: bytes, store: Any | None = None) -> Any:
    """Deserialise CDR ``data`` of ``msgtype`` with the Jazzy typestore."""
    return (store or typestore()).deserialize_cdr(data, msgtype)


# --- a recorded run as the simulator's rows -------------------------------------------------


def read_columns(path: str | pathlib.Path) -> tuple[dict[str, Any], dict[str, Any] | None,
                                                    dict[str, Any]]:
    """The per-tick columns of ``tractor-hosm simulate`` assembled from a recorded run.

    Returns ``(columns, config_mapping_or_None, info)``. The period comes from the recorded
    configuration (``controller/config``), so the bag needs it.
    """
    import yaml

    from .rows import RUN_CONFIG, ROW_ORDERED, ROW_REQUIRED, ROW_STAMPED, RowAssembler

    store = typestore()
    bag_info = info(path)
    present = {t.lstrip('/'): t for t in bag_info['topics']}
    config = None
    if RUN_CONFIG in present:
        for m in iter_messages(path, {present[RUN_CONFIG]}):
            config = yaml.safe_load(decode(m.msgtype, m.data, store).data)
    if config is None:
        raise BagError(f'{bag_info["path"]}: no {RUN_CONFIG} message, so the control period '
                       'and the run configuration are unknown (was controller_node recorded?)')
    missing = [t for t in ROW_REQUIRED if t not in present]
    if missing:
        raise BagError(f'{bag_info["path"]}: not a recorded tractor run: no '
                       f'{", ".join(missing)}')
    period_s = float(config['controller']['period_s'])
    row_topics = tuple(t for t in ROW_STAMPED + ROW_ORDERED if t in present)
    assembler = RowAssembler(period_s, row_topics)
    wanted = {present[t] for t in row_topics}
    for m in iter_messages(path, wanted):
        assembler.put(m.topic.lstrip('/'), decode(m.msgtype, m.data, store))
    cols = assembler.columns()
    if cols['t_s'].size == 0:
        raise BagError(f'{bag_info["path"]}: no complete tick (waiting for '
                       f'{", ".join(assembler.missing())})')
    meta = {**bag_info, 'ticks': int(cols['t_s'].size), 'row_topics': list(row_topics),
            'incomplete_tail_missing': assembler.missing()}
    return cols, config, meta


def tracking_from_bag(path: str | pathlib.Path, motion: str = '/tractor/twist',
                      reference: str = '/reference/twist',
                      engaged: str = '/controller/engaged',
                      error: str = '/controller/tracking_error') -> dict[str, Any]:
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
    changes = [(m.log_time_ns * 1e-9, bool(decode(m.msgtype, m.data, store).data))
               for m in iter_messages(path, {engaged})]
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
    return {'controller_rms_e_y_mps': float(np.sqrt(np.mean(ctl[:, 1] ** 2))),
            'controller_rms_e_z_rps': float(np.sqrt(np.mean(ctl[:, 2] ** 2))),
            'rms_e_y_mps': float(np.sqrt(np.mean(e_y ** 2))),
            'max_abs_e_y_mps': float(np.max(np.abs(e_y))),
            'rms_e_z_rps': float(np.sqrt(np.mean(e_z ** 2))),
            'max_abs_e_z_rps': float(np.max(np.abs(e_z))),
            'samples': int(keep.sum()), 'span_s': float(t1 - t0),
            'engaged_fraction': engaged_s / (t1 - t0) if t1 > t0 else 0.0}


def read_run(path: str | pathlib.Path) -> Any:
    """A recorded run as an :class:`analysis.Run` (columns, configuration, bag details)."""
    from .analysis import Run

    cols, config, meta = read_columns(path)
    meta = {k: v for k, v in meta.items() if k != 'topics'} | {
        'format': 'rosbag2 (mcap)', 'topics': {t: v['count'] for t, v in meta['topics'].items()}}
    return Run(columns=cols, config=config, source=str(meta['path']), info=meta)
