"""Check an MCAP file record by record: chunk, data-section and summary CRCs; salvage chunks.

The MCAP format (mcap.dev specification, version 0) guards its data with three CRC-32s (0 means
"not computed"):

* each *Chunk* carries the CRC of its uncompressed records,
* *DataEnd* carries the CRC of every byte from the file's magic up to DataEnd itself,
* the *Footer* carries the CRC of the summary section and of the footer's fields before it.

:func:`scan` walks the top-level records of a file (complete, or cut off by a killed writer),
decompresses every chunk (zstd, lz4 or none), checks each CRC it can and keeps the schemas,
channels and messages of every chunk whose CRC holds. A chunk that fails is reported with its
index, byte offset and time range, and its messages are dropped. No rclpy here.
"""

from __future__ import annotations

import pathlib
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Iterator

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
# Records only the summary section holds (chunk, attachment and metadata indexes,
# statistics, summary offsets).
OP_SUMMARY = {0x08, 0x0A, 0x0B, 0x0D, 0x0E}


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class Message:
    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class ChunkReport:
    index: int
    offset: int
    start_ns: int
    end_ns: int
    compression: str
    crc_ok: bool | None  # None: the chunk carries no CRC
    messages: int
    error: str | None = None


@dataclass
class ScanResult:
    """What :func:`scan` found in one file."""

    path: pathlib.Path
    size: int
    header: tuple[str, str] | None = None  # (profile, library)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    chunks: list[ChunkReport] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    data_crc_ok: bool | None = None
    summary_crc_ok: bool | None = None
    complete: bool = False  # DataEnd and Footer read, file ends with the magic
    end_error: str | None = None  # why the walk stopped early (cut off, bad record)
    orphans: int = 0  # messages on channels defined in no kept chunk

    @property
    def bad_chunks(self) -> list[ChunkReport]:
        return [c for c in self.chunks if c.crc_ok is False or c.error]

    @property
    def ok(self) -> bool:
        """Every CRC present holds and the file is complete."""
        return (
            self.complete
            and not self.bad_chunks
            and self.data_crc_ok is not False
            and self.summary_crc_ok is not False
        )

    def compressions(self) -> list[str]:
        return sorted({c.compression or 'none' for c in self.chunks})


class _Bytes:
    """Little-endian field reader over a bytes object."""

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data, self.pos = data, pos

    def u16(self) -> int:
        v = struct.unpack_from('<H', self.data, self.pos)[0]
        self.pos += 2
        return int(v)

    def u32(self) -> int:
        v = struct.unpack_from('<I', self.data, self.pos)[0]
        self.pos += 4
        return int(v)

    def u64(self) -> int:
        v = struct.unpack_from('<Q', self.data, self.pos)[0]
        self.pos += 8
        return int(v)

    def raw(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise ValueError('field runs past its record')
        v = self.data[self.pos : self.pos + n]
        self.pos += n
        return v

    def string(self) -> str:
        return self.raw(self.u32()).decode()

    def map(self) -> dict[str, str]:
        end = self.pos + 4 + self.u32()
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == 'lz4':
        import lz4.frame

        return bytes(lz4.frame.decompress(data))
    raise ValueError(f'unknown chunk compression {compression!r}')


def _schema(b: _Bytes) -> Schema:
    sid = b.u16()
    name, encoding = b.string(), b.string()
    return Schema(sid, name, encoding, b.raw(b.u32()))


def _channel(b: _Bytes) -> Channel:
    cid, sid = b.u16(), b.u16()
    topic, encoding = b.string(), b.string()
    return Channel(cid, sid, topic, encoding, b.map())


def _message(body: bytes) -> Message:
    cid, seq, log, pub = struct.unpack_from('<HIQQ', body, 0)
    return Message(cid, seq, log, pub, body[22:])


def _records(data: bytes, pos: int, end: int, where: str) -> Iterator[tuple[int, bytes]]:
    """``(opcode, body)`` of the records of ``data[pos:end]`` in order; ``ValueError`` when one
    runs past ``end`` (``where``: what ends there, for the message)."""
    while pos < end:
        if pos + 9 > end:
            raise ValueError(f'record header runs past {where}')
        op, length = struct.unpack_from('<BQ', data, pos)
        body_at = pos + 9
        if body_at + length > end:
            raise ValueError(f'record runs past {where}')
        pos = body_at + length
        yield op, data[body_at:pos]


def _chunk_records(records: bytes, out: ScanResult, chunk_messages: list[Message]) -> None:
    for op, body in _records(records, 0, len(records), 'the chunk'):
        if op == OP_SCHEMA:
            s = _schema(_Bytes(body))
            out.schemas[s.id] = s
        elif op == OP_CHANNEL:
            c = _channel(_Bytes(body))
            out.channels[c.id] = c
        elif op == OP_MESSAGE:
            chunk_messages.append(_message(body))


def scan(path: str | pathlib.Path, keep_messages: bool = True) -> ScanResult:
    """Walk one ``.mcap`` file and check it; see the module docstring.

    Raises
    ------
    ValueError
        If the file does not start with the MCAP magic.
    OSError
        If it cannot be read.
    """
    p = pathlib.Path(path)
    with p.open('rb') as fh:
        return _scan(p, fh, keep_messages)


def _scan(p: pathlib.Path, fh: BinaryIO, keep: bool) -> ScanResult:
    data = fh.read()
    out = ScanResult(path=p, size=len(data))
    if data[:8] != MAGIC:
        raise ValueError(f'{p}: not an MCAP file (no MCAP magic)')
    pos = 8
    data_end_at = None
    while True:
        if pos + 9 > len(data):
            out.end_error = f'cut off at byte {pos} (no DataEnd record)'
            break
        op, length = struct.unpack_from('<BQ', data, pos)
        start, body_at = pos, pos + 9
        if body_at + length > len(data):
            out.end_error = f'cut off at byte {pos}: a record of {length} bytes is incomplete'
            break
        body = data[body_at : body_at + length]
        pos = body_at + length
        try:
            if op == OP_HEADER:
                b = _Bytes(body)
                out.header = (b.string(), b.string())
            elif op == OP_SCHEMA:
                s = _schema(_Bytes(body))
                out.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = _channel(_Bytes(body))
                out.channels[c.id] = c
            elif op == OP_MESSAGE:
                if keep:
                    out.messages.append(_message(body))
            elif op == OP_CHUNK:
                _chunk(out, body, start, keep)
            elif op == OP_METADATA:
                b = _Bytes(body)
                name = b.string()
                out.metadata[name] = b.map()
            elif op == OP_DATA_END:
                data_end_at = start
                crc = struct.unpack_from('<I', body, 0)[0]
                if crc:
                    out.data_crc_ok = zlib.crc32(data[:start]) == crc
                break
            elif op in OP_SUMMARY or op == OP_FOOTER:
                out.end_error = f'summary record 0x{op:02x} before DataEnd at byte {start}'
                break
        except (ValueError, struct.error, UnicodeDecodeError) as err:
            out.end_error = f'bad record 0x{op:02x} at byte {start}: {err}'
            break
    if data_end_at is not None:
        _footer(out, data)
        if out.summary_crc_ok is not False:
            _summary_definitions(out, data, pos)
    if keep:
        known = set(out.channels)
        out.orphans = sum(m.channel_id not in known for m in out.messages)
        if out.orphans:
            out.messages = [m for m in out.messages if m.channel_id in known]
    return out


def _chunk(out: ScanResult, body: bytes, offset: int, keep: bool) -> None:
    b = _Bytes(body)
    start_ns, end_ns, size, crc = b.u64(), b.u64(), b.u64(), b.u32()
    compression = b.string()
    records = b.raw(b.u64())
    report = ChunkReport(len(out.chunks), offset, start_ns, end_ns, compression or 'none', None, 0)
    out.chunks.append(report)
    try:
        plain = _decompress(compression, records, size)
    except Exception as err:  # zstd/lz4 raise their own error types on damaged frames
        report.error = f'cannot decompress ({compression}): {err}'
        return
    if len(plain) != size:
        report.error = f'uncompressed size {len(plain)}, header says {size}'
        return
    if crc:
        report.crc_ok = zlib.crc32(plain) == crc
        if not report.crc_ok:
            return
    messages: list[Message] = []
    try:
        _chunk_records(plain, out, messages)
    except (ValueError, struct.error, UnicodeDecodeError) as err:
        report.error = f'bad record inside: {err}'
        return
    report.messages = len(messages)
    if keep:
        out.messages.extend(messages)


def _summary_definitions(out: ScanResult, data: bytes, pos: int) -> None:
    """Schemas and channels of the summary section (after DataEnd) not seen in the data: a
    writer repeats them there, so the messages of good chunks stay readable when the chunk
    that first defined their channel is damaged."""
    try:
        for op, body in _records(data, pos, len(data) - 8 - 29, 'the footer'):
            if op == OP_SCHEMA:
                sch = _schema(_Bytes(body))
                out.schemas.setdefault(sch.id, sch)
            elif op == OP_CHANNEL:
                c = _channel(_Bytes(body))
                out.channels.setdefault(c.id, c)
    except (ValueError, struct.error, UnicodeDecodeError):
        return


def _footer(out: ScanResult, data: bytes) -> None:
    # Footer: opcode, length (20), summary_start, summary_offset_start, summary_crc; magic.
    if len(data) < 8 + 29 + 8 or data[-8:] != MAGIC:
        out.end_error = 'no footer after DataEnd (cut off)'
        return
    at = len(data) - 8 - 29
    op, length, summary_start, _, crc = struct.unpack_from('<BQQQI', data, at)
    if op != OP_FOOTER or length != 20:
        out.end_error = 'no footer record before the closing magic'
        return
    out.complete = True
    if crc:
        begin = summary_start if summary_start else at
        out.summary_crc_ok = zlib.crc32(data[begin : at + 1 + 8 + 8 + 8]) == crc


def describe(result: ScanResult) -> list[str]:
    """Lines telling what :func:`scan` found, the first bad chunk first."""
    r = result
    chunks = r.chunks
    with_crc = [c for c in chunks if c.crc_ok is not None]
    lines = [
        f'{r.path}: {r.size} bytes, {len(chunks)} chunks '
        f'({", ".join(r.compressions()) or "no chunks"}), '
        f'{len(with_crc)} with a CRC'
    ]
    bad = r.bad_chunks
    if bad:
        first = bad[0]
        why = first.error or 'CRC mismatch'
        lines.append(
            f'  first bad chunk: #{first.index} at byte {first.offset} '
            f'(log time {first.start_ns * 1e-9:.3f}-{first.end_ns * 1e-9:.3f} s): '
            f'{why}'
        )
        if len(bad) > 1:
            lines.append(
                f'  {len(bad)} bad chunks in all: '
                + ', '.join(f'#{c.index}' for c in bad[:20])
                + (' ...' if len(bad) > 20 else '')
            )
    else:
        lines.append(f'  chunk CRCs: {len(with_crc)} of {len(chunks)} checked, all hold')

    def word(ok: bool | None) -> str:
        return {True: 'holds', False: 'MISMATCH', None: 'not written'}[ok]

    lines.append(
        f'  data-section CRC: {word(r.data_crc_ok)}; '
        f'summary CRC: {word(r.summary_crc_ok) if r.complete else "no summary"}'
    )
    if not r.complete:
        lines.append(f'  incomplete: {r.end_error}')
    elif r.end_error:
        lines.append(f'  {r.end_error}')
    return lines


def channel_qos(channel: Channel) -> Any:
    """The ``offered_qos_profiles`` of a channel as a list of dicts (empty if absent)."""
    import yaml

    text = channel.metadata.get('offered_qos_profiles', '')
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []
