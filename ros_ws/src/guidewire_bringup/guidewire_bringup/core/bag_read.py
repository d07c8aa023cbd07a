"""Read a rosbag2 directory, intact or cut short by a killed recorder, ROS-free.

:func:`open_bag` returns a :class:`Bag`: its topics (type, count, offered QoS profiles, message definition) and an
iterator over ``(topic, timestamp_ns, serialized bytes)`` in time order. An intact bag (metadata.yaml present, MCAP
file with its footer) is read with ``rosbags``. A bag whose recorder was killed (no metadata.yaml, or an MCAP file
without summary and footer) is *recovered*: the MCAP records are streamed from the start with the ``mcap`` library,
every complete chunk (CRC checked) is kept, and reading stops at the first incomplete record; ``Bag.truncated`` is
then true. Nothing is decoded: the bytes are what the recorder received.

Errors that a user can cause (no such directory, not a bag, nothing recoverable, an unknown topic) raise
:class:`~.bag_write.BagError` with a one-line message.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos

from .bag_write import BagError, jazzy_typestore

MCAP_MAGIC = b'\x89MCAP0\r\n'
FOOTER_BYTES = 1 + 8 + 8 + 8 + 4 + len(MCAP_MAGIC)   # opcode, length, summary start, summary offset start, crc


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag. ``qos_profiles``: the publishers' offered profiles as recorded; ``msgdef``: the
    message definition (``ros2msg`` text with its dependencies); ``rihs01``: the type hash ('' if unknown)."""

    name: str
    msgtype: str
    count: int
    qos_profiles: tuple[Qos, ...]
    msgdef: str
    rihs01: str = ''
    serialization_format: str = 'cdr'


@dataclass
class Bag:
    """An opened bag. Use :meth:`messages`; ``close()`` (or ``with``) releases the files."""

    path: Path
    storage: str
    truncated: bool
    files: list[Path]
    topics: dict[str, TopicInfo]
    start_ns: int
    end_ns: int
    _reader: Reader | None = field(default=None, repr=False)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    @property
    def size_bytes(self) -> int:
        return sum(f.stat().st_size for f in self.files)

    def resolve_topics(self, requested: Iterable[str] | None) -> list[str]:
        """The bag's names of ``requested`` (``fluoro/image`` finds ``/fluoro/image``); all topics if None.
        An unknown name is a :class:`BagError` naming the bag's topics."""
        if requested is None:
            return sorted(self.topics)
        out = []
        for name in requested:
            full = name if name.startswith('/') else '/' + name
            if full not in self.topics:
                raise BagError(f'unknown topic {name} (the bag has: {", ".join(sorted(self.topics)) or "none"})')
            out.append(full)
        return out

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, timestamp_ns, serialized bytes)`` of the selected topics (default all), in time order
        (a recovered bag: in time order within each chunk, chunks in file order, which is the recorder's)."""
        wanted = set(self.resolve_topics(topics))
        if self._reader is not None:
            connections = [c for c in self._reader.connections if c.topic in wanted]
            for connection, timestamp, data in self._reader.messages(connections=connections):
                yield connection.topic, timestamp, bytes(data)
            return
        for chunk in _recover(self.files):
            for topic, timestamp, data in chunk:
                if topic in wanted:
                    yield topic, timestamp, data

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag(path: Path | str) -> Bag:
    """Open the rosbag2 directory ``path`` (see the module docstring for intact and recovered bags)."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'no such bag directory: {path}')
    if not path.is_dir():
        raise BagError(f'{path} is not a directory (a rosbag2 bag is a directory with metadata.yaml)')
    mcaps = sorted(path.glob('*.mcap'))
    has_metadata = (path / 'metadata.yaml').is_file()
    if not mcaps and not has_metadata:
        raise BagError(f'{path} is not a bag (no metadata.yaml, no .mcap file)')
    if mcaps and (not has_metadata or not all(mcap_is_complete(f) for f in mcaps)):
        return _open_recovered(path, mcaps)
    try:
        info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        raise BagError(f'cannot read bag {path}: {_one_line(exc)}') from None
    counts: dict[str, int] = {}
    for c in reader.connections:
        counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
    topics = {}
    for c in reader.connections:
        if c.topic in topics:
            continue
        topics[c.topic] = TopicInfo(c.topic, c.msgtype, counts[c.topic], tuple(c.ext.offered_qos_profiles),
                                    c.msgdef.data, c.digest or '', c.ext.serialization_format)
    storage = str(info.get('storage_identifier', '?'))
    files = [path / p for p in info.get('relative_file_paths', [])]
    return Bag(path, storage, False, [f for f in files if f.exists()], topics,
               reader.start_time if reader.message_count else 0, reader.end_time if reader.message_count else 0,
               _reader=reader)


def mcap_is_complete(file: Path) -> bool:
    """True if ``file`` starts and ends with the MCAP magic and has a footer record before the last one."""
    try:
        size = file.stat().st_size
        if size < 2 * len(MCAP_MAGIC) + FOOTER_BYTES:
            return False
        with open(file, 'rb') as f:
            head = f.read(len(MCAP_MAGIC))
            f.seek(size - FOOTER_BYTES)
            tail = f.read(FOOTER_BYTES)
    except OSError:
        return False
    return head == MCAP_MAGIC and tail[0] == 0x02 and tail.endswith(MCAP_MAGIC)


# ---------------------------------------------------------------------------------------------- recovery
def _open_recovered(path: Path, files: list[Path]) -> Bag:
    counts: dict[str, int] = {}
    start, end = 2**63 - 1, 0
    channels: dict[str, tuple[Channel, Schema | None]] = {}
    for chunk in _recover(files, channels_out=channels):
        for topic, timestamp, _ in chunk:
            counts[topic] = counts.get(topic, 0) + 1
            start, end = min(start, timestamp), max(end, timestamp)
    if not channels:
        raise BagError(f'bag {path} is truncated before its first complete chunk: nothing to recover')
    topics = {}
    store = jazzy_typestore()
    for topic, (channel, schema) in sorted(channels.items()):
        msgtype = schema.name if schema is not None else '?'
        qos_text = channel.metadata.get('offered_qos_profiles', '')
        try:
            qos = tuple(parse_qos(qos_text)) if qos_text else ()
        except ReaderError:
            qos = ()
        rihs01 = store.hash_rihs01(msgtype) if msgtype in store.fielddefs else ''
        msgdef = schema.data.decode('utf-8', 'replace') if schema is not None else ''
        topics[topic] = TopicInfo(topic, msgtype, counts.get(topic, 0), qos, msgdef, rihs01,
                                  channel.message_encoding)
    return Bag(path, 'mcap', True, files, topics, start if counts else 0, end if counts else 0)


def _recover(files: list[Path], channels_out: dict | None = None) -> Iterator[list[tuple[str, int, bytes]]]:
    """Every complete chunk of ``files`` as a time-sorted list of ``(topic, timestamp_ns, bytes)``; stops at the
    first record that is incomplete or fails its CRC. ``channels_out`` collects ``topic -> (Channel, Schema)``."""
    for file in files:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with open(file, 'rb') as stream:
            if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagError(f'{file} is not an MCAP file (bad magic)')
            stream.seek(0)
            records = StreamReader(stream, emit_chunks=True, validate_crcs=True).records
            while True:
                try:
                    record = next(records)
                    inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
                except StopIteration:
                    break
                except (McapError, EOFError, ValueError, OSError, IndexError, KeyError):
                    break            # the recorder died inside this record: everything before it is kept
                batch = []
                for rec in inner:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                        if channels_out is not None:
                            channels_out.setdefault(rec.topic, (rec, schemas.get(rec.schema_id)))
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        batch.append((channels[rec.channel_id].topic, rec.log_time, rec.data))
                    elif isinstance(rec, Footer):
                        break
                if batch:
                    batch.sort(key=lambda m: m[1])
                    yield batch


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__
