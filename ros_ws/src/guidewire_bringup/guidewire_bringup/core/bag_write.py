"""Write a rosbag2 directory (metadata.yaml version 9, MCAP storage) from serialized CDR messages, ROS-free.

:class:`BagWriter` wraps ``rosbags``' writer (which writes what Jazzy's rosbag2 writes: ``offered_qos_profiles`` per
topic, RIHS01 type hashes, the message definitions as MCAP schemas) and adds what a recorder needs to survive being
killed: the open chunk is closed and flushed to the file at least every ``flush_interval_s`` (and whenever it reaches
``chunk_bytes``), so a ``SIGKILL`` loses at most that much; :mod:`.bag_read` recovers such a file without its
summary.

Messages are written as given (the bytes received from the middleware): nothing is decoded or re-encoded.
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_typestore

# rosbag2's "infinite" duration in metadata.yaml (rmw's RMW_DURATION_INFINITE as sec/nsec).
INFINITE = QosTime(sec=9223372036, nsec=854775807)
UNSET = QosTime(sec=0, nsec=0)

_typestore = None


class BagError(ValueError):
    """A bag that cannot be written or read as asked (bad directory, unknown topic or type, truncated file)."""


def jazzy_typestore():
    """The ``rosbags`` type store of ROS 2 Jazzy (message definitions and RIHS01 hashes), built once."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def qos_profile(*, reliable: bool = True, transient_local: bool = False, depth: int = 10,
                keep_all: bool = False) -> Qos:
    """A ``rosbags`` QoS profile with rosbag2's defaults for the durations and liveliness (for tests and tools)."""
    return Qos(history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST, depth=int(depth),
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               deadline=INFINITE, lifespan=INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=INFINITE, avoid_ros_namespace_conventions=False)


@dataclass(frozen=True)
class WriterConfig:
    """How often the recorder's data reach the file: a chunk is closed at ``chunk_bytes`` of messages or after
    ``flush_interval_s`` seconds, whichever comes first (a killed recorder loses at most the open chunk)."""

    chunk_bytes: int = 1 << 20
    flush_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if not 1024 <= self.chunk_bytes <= 1 << 30:
            raise ValueError(f'chunk_bytes must be in [1 KiB, 1 GiB], got {self.chunk_bytes}')
        if not 0.0 < self.flush_interval_s <= 3600.0:
            raise ValueError(f'--flush-interval (flush_interval_s) must be in (0, 3600], got {self.flush_interval_s}')


class BagWriter:
    """A new rosbag2 directory ``path`` (must not exist; its parent must). ``with BagWriter(path) as w:``.

    ``add_topic`` before the first ``write`` of that topic (topics can be added at any time); ``close`` writes the
    MCAP summary and metadata.yaml; ``abort`` removes the directory (nothing half-written is left behind)."""

    def __init__(self, path: Path | str, config: WriterConfig = WriterConfig()) -> None:
        self.path = Path(path)
        self.config = config
        if self.path.exists():
            raise BagError(f'{self.path} exists already (bags are never overwritten)')
        if not self.path.parent.is_dir():
            raise BagError(f'parent directory {self.path.parent} does not exist')
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._connections: dict[str, Connection] = {}
        self._storage = None
        self._last_flush = time.monotonic()
        self.message_count = 0
        self.payload_bytes = 0
        self.closed = False

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> BagWriter:
        try:
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise BagError(f'cannot create bag {self.path}: {exc}') from None
        storage = self._writer.storage
        # The periodic flush uses the MCAP storage's chunk API (rosbags 0.11): fail loudly if it ever changes.
        if not (hasattr(storage, 'close_chunk') and hasattr(storage, 'chunk') and hasattr(storage, 'bio')):
            self._writer.storage.abort()
            shutil.rmtree(self.path, ignore_errors=True)
            raise BagError('the installed rosbags MCAP writer has no chunk API (pinned rosbags 0.11.9 has)')
        self._storage = storage
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file (summary, footer) and write metadata.yaml. Idempotent."""
        if self.closed or self._storage is None:
            return
        self._writer.close()
        self.closed = True

    def abort(self) -> None:
        """Drop everything: the directory is removed."""
        if not self.closed and self._storage is not None:
            self._storage.abort()
        self.closed = True
        shutil.rmtree(self.path, ignore_errors=True)

    # ------------------------------------------------------------------ topics and messages
    @property
    def topics(self) -> dict[str, str]:
        return {t: c.msgtype for t, c in self._connections.items()}

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles: Sequence[Qos] = (), *,
                  msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Register ``topic`` of ``msgtype`` (``pkg/msg/Name``) with the publishers' offered QoS profiles.

        The definition and hash come from the Jazzy type store unless ``msgdef`` and ``rihs01`` are given (a
        copy from another bag); an unknown type is a :class:`BagError`."""
        if self._storage is None:
            raise BagError('bag not open')
        if topic in self._connections:
            raise BagError(f'topic {topic} added twice')
        kwargs = {'msgdef': msgdef, 'rihs01': rihs01} if msgdef and rihs01 else {'typestore': jazzy_typestore()}
        if 'typestore' in kwargs and msgtype not in jazzy_typestore().fielddefs:
            raise BagError(f'unknown message type {msgtype} (not a ROS 2 Jazzy type)')
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, serialization_format='cdr', offered_qos_profiles=list(offered_qos_profiles), **kwargs)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message stamped ``timestamp_ns`` (nanoseconds since the epoch)."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f'topic {topic} was not added') from None
        self._writer.write(connection, int(timestamp_ns), data)
        self.message_count += 1
        self.payload_bytes += len(data)
        if time.monotonic() - self._last_flush >= self.config.flush_interval_s:
            self.flush()
        elif self._storage.chunk.bio.tell() >= self.config.chunk_bytes:
            self._storage.close_chunk()

    def flush(self) -> None:
        """Close the open chunk (if it holds anything) and push the file's buffer to the OS."""
        if self._storage is None or self.closed:
            return
        if self._storage.chunk.msgs:      # schema/channel records alone wait for the first message
            self._storage.close_chunk()
        self._storage.bio.flush()
        self._last_flush = time.monotonic()

    @property
    def file_bytes(self) -> int:
        """Bytes in the MCAP file so far, including the open chunk (what ``--max-mb`` compares with)."""
        if self._storage is None:
            return 0
        return self._storage.bio.tell() + self._storage.chunk.bio.tell()
