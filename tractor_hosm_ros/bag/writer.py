"""Write rosbag2 bags (MCAP storage, metadata version 9) as ``ros2 bag record`` does, ROS-free.

One writer path for the recorder and for ``tractor-hosm bag recover``: the ``mcap`` package's
``Writer`` produces the ``.mcap`` file, this module adds what rosbag2's MCAP storage plugin
(``rosbag2_storage_mcap``, Jazzy) puts around it, and writes ``metadata.yaml`` itself, field for
field as rosbag2's ``metadata_io`` does. doc/bags.md compares the layout with rosbag2's, field
by field.

What is written (a bag directory ``NAME/`` holding ``NAME_0.mcap`` and ``metadata.yaml``):

* MCAP header: profile ``ros2``; library ``tractor_hosm_ros <version>, mcap-python <version>``.
* One schema per message type: name ``pkg/msg/Type``, encoding ``ros2msg``, data the full
  message definition (see :mod:`msgdefs`).
* One channel per topic: message encoding ``cdr``, metadata ``offered_qos_profiles`` (the
  publishers' offered QoS as a YAML list, version 9 names) and ``topic_type_hash`` (RIHS01).
* Messages with ``sequence`` 0, ``log_time`` and ``publish_time`` as the caller gives them.
* Chunks of at most :data:`DEFAULT_CHUNK_SIZE` uncompressed bytes, compressed with ``zstd``,
  ``lz4`` or not at all, each with the CRC-32 of its uncompressed records; a data-section CRC in
  *DataEnd*; a summary (schemas, channels, statistics, chunk and metadata indexes) with its CRC.
* A metadata record ``rosbag2`` with ``serialized_metadata`` (the bag's metadata as YAML, as
  ``metadata.yaml`` without its top-level key) and ``ROS_DISTRO``.

Durability: :meth:`BagWriter.flush` closes the open chunk and hands it to the operating system,
so a process killed after it leaves a file whose every chunk up to the flush is complete and
CRC-checked (``tractor-hosm bag recover``).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from typing import Any, Iterable

import yaml

# MCAP profile and rosbag2 layout constants (rosbag2_storage_mcap/src/mcap_storage.cpp, Jazzy).
PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
METADATA_RECORD = 'rosbag2'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
# The MCAP C++ library's default chunk size, which rosbag2 keeps (768 KiB, mcap writer.hpp).
DEFAULT_CHUNK_SIZE = 768 * 1024
COMPRESSIONS = ('none', 'zstd', 'lz4')
# What the recorder uses unless told otherwise (doc/bags.md: sizes and rates measured).
DEFAULT_COMPRESSION = 'zstd'


class BagWriteError(Exception):
    """A bag that cannot be created or written (existing path, disk error, bad option)."""


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version

    def v(dist: str) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return 'unknown'

    return f'tractor_hosm_ros {v("tractor_hosm_ros")}, mcap-python {v("mcap")}'


# --- QoS as rosbag2 writes it (metadata version 9) ---------------------------------------


def qos_dict(
    history: str,
    depth: int,
    reliability: str,
    durability: str,
    deadline_ns: int,
    lifespan_ns: int,
    liveliness: str,
    liveliness_lease_duration_ns: int,
    avoid_ros_namespace_conventions: bool,
) -> dict[str, Any]:
    """One offered QoS profile in rosbag2's version-9 form (policy names, durations sec/nsec).

    Policy names are rmw's (``keep_last``, ``reliable``, ``transient_local``, ``automatic``,
    ...); the key order is rosbag2's (``rosbag2_storage/src/rosbag2_storage/qos.cpp``).
    """

    def t(ns: int) -> dict[str, int]:
        ns = int(ns)
        return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': t(deadline_ns),
        'lifespan': t(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': t(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def dump_yaml(data: Any) -> str:
    """Block-style YAML with the keys in the given order (rosbag2's yaml-cpp output, modulo
    indentation of sequences)."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 16)


# --- the writer ---------------------------------------------------------------------------


@dataclass
class Topic:
    """A channel of the bag: what ``metadata.yaml`` says of it, and its message count."""

    name: str
    msgtype: str
    type_description_hash: str
    offered_qos_profiles: list[dict[str, Any]]
    channel_id: int = 0
    message_count: int = 0

    def metadata(self) -> dict[str, Any]:
        return {
            'name': self.name,
            'type': self.msgtype,
            'serialization_format': MESSAGE_ENCODING,
            'offered_qos_profiles': self.offered_qos_profiles,
            'type_description_hash': self.type_description_hash,
        }


@dataclass
class WriteStats:
    """Counts of a bag written so far."""

    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    bytes_in: int = 0
    chunk_flushes: int = 0
    topics: dict[str, Topic] = field(default_factory=dict)


class BagWriter:
    """A rosbag2 bag directory being written (one ``.mcap`` file, ``metadata.yaml`` on close).

    Parameters
    ----------
    path
        Bag directory to create; it must not exist.
    compression
        Chunk compression: ``'none'``, ``'zstd'`` or ``'lz4'``.
    chunk_size
        Uncompressed bytes after which a chunk is closed (rosbag2: 768 KiB).

    Raises
    ------
    BagWriteError
        If ``path`` exists, cannot be created, or an option is invalid.
    """

    def __init__(
        self,
        path: str | pathlib.Path,
        compression: str = DEFAULT_COMPRESSION,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if compression not in COMPRESSIONS:
            raise BagWriteError(
                f'compression {compression!r}: must be one of {", ".join(COMPRESSIONS)}'
            )
        if chunk_size <= 0:
            raise BagWriteError(f'chunk_size {chunk_size}: must be > 0')
        self.path = pathlib.Path(path)
        if self.path.exists():
            raise BagWriteError(f'{self.path} exists already; refusing to overwrite a bag')
        self.compression = compression
        self.file_name = f'{self.path.name}_0.mcap'  # rosbag2: <bag name>_<split index>.mcap
        try:
            self.path.mkdir(parents=True)
            self._fh = (self.path / self.file_name).open('wb')
        except OSError as err:
            raise BagWriteError(f'cannot create {self.path}: {err}') from err
        kind = {
            'none': CompressionType.NONE,
            'zstd': CompressionType.ZSTD,
            'lz4': CompressionType.LZ4,
        }[compression]
        self._mcap = Writer(
            self._fh,
            chunk_size=chunk_size,
            compression=kind,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._mcap.start(profile=PROFILE, library=_library())
        self._schemas: dict[str, int] = {}
        self.stats = WriteStats()
        self.closed = False

    # --- topics and messages ------------------------------------------------------------

    def add_topic(
        self,
        name: str,
        msgtype: str,
        msgdef: str,
        type_description_hash: str,
        offered_qos_profiles: Iterable[dict[str, Any]],
        schema_encoding: str = SCHEMA_ENCODING,
    ) -> Topic:
        """Register a topic (channel, and its type's schema if new); returns its handle."""
        if name in self.stats.topics:
            raise BagWriteError(f'topic {name} added twice')
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                name=msgtype, encoding=schema_encoding, data=msgdef.encode()
            )
            self._schemas[msgtype] = schema_id
        topic = Topic(name, msgtype, type_description_hash, list(offered_qos_profiles))
        topic.channel_id = self._mcap.register_channel(
            topic=name,
            message_encoding=MESSAGE_ENCODING,
            schema_id=schema_id,
            metadata={
                'offered_qos_profiles': dump_yaml(topic.offered_qos_profiles),
                'topic_type_hash': type_description_hash,
            },
        )
        self.stats.topics[name] = topic
        return topic

    def write(
        self, topic: Topic, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one serialised message (``publish_time`` defaults to ``log_time``)."""
        log_time_ns = int(log_time_ns)
        self._mcap.add_message(
            channel_id=topic.channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=0,
        )
        topic.message_count += 1
        s = self.stats
        s.message_count += 1
        s.bytes_in += len(data)
        s.start_ns = log_time_ns if s.start_ns is None else min(s.start_ns, log_time_ns)
        s.end_ns = log_time_ns if s.end_ns is None else max(s.end_ns, log_time_ns)

    def flush(self) -> None:
        """Close the open chunk (if any) and push everything to the operating system."""
        self._mcap.flush()
        self.stats.chunk_flushes += 1

    # --- closing --------------------------------------------------------------------------

    def bag_metadata(self) -> dict[str, Any]:
        """The bag's metadata as rosbag2 serialises it (``rosbag2_storage/yaml.hpp``)."""
        s = self.stats
        start = s.start_ns or 0
        duration = {'nanoseconds': (s.end_ns - start) if s.end_ns is not None else 0}
        starting = {'nanoseconds_since_epoch': start}
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': duration,
            'starting_time': starting,
            'message_count': s.message_count,
            'topics_with_message_count': [
                {'topic_metadata': t.metadata(), 'message_count': t.message_count}
                for t in s.topics.values()
            ],
            # rosbag2's own file/message compression; MCAP chunk compression is not listed here
            # (it is a storage option), as with ros2 bag record --storage-config-file.
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [
                {
                    'path': self.file_name,
                    'starting_time': dict(starting),
                    'duration': dict(duration),
                    'message_count': s.message_count,
                }
            ],
            'custom_data': None,
            'ros_distro': ROS_DISTRO,
        }

    def close(self) -> dict[str, Any]:
        """Write the ``rosbag2`` metadata record, the summary and ``metadata.yaml``.

        Returns the bag metadata written.
        """
        if self.closed:
            return self.bag_metadata()
        self.closed = True
        meta = self.bag_metadata()
        try:
            self._mcap.add_metadata(
                METADATA_RECORD, {'serialized_metadata': dump_yaml(meta), 'ROS_DISTRO': ROS_DISTRO}
            )
            self._mcap.finish()
            self._fh.close()
            (self.path / 'metadata.yaml').write_text(
                dump_yaml({'rosbag2_bagfile_information': meta})
            )
        except OSError as err:
            raise BagWriteError(f'cannot finish {self.path}: {err}') from err
        return meta

    def abandon(self) -> None:
        """Close the file without a summary (what a killed writer leaves, for tests)."""
        self.closed = True
        self._mcap.flush()
        self._fh.close()

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
