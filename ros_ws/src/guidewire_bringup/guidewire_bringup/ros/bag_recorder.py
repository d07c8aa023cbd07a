"""``gwnav bag record``: subscribe to topics of the running graph and write the bytes as received to a rosbag2 bag.

The recorder waits (up to ``discovery_timeout_s``) until every requested topic has a publisher, subscribes with
``raw=True`` and a QoS every offered profile matches (:mod:`.bag_qos`), and stores each message's serialized bytes
stamped with its receive time (the middleware's reception stamp, wall clock ns). With ``all_topics`` it keeps
looking for new topics every ``rescan_s``. It stops on SIGINT/SIGTERM, after ``duration_s`` or once the file holds
``max_bytes``, and always closes the bag so it stays readable; a ``SIGKILL`` loses at most the chunk not yet
flushed (``WriterConfig.flush_interval_s``), see :mod:`..core.bag_read`.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from ..core.bag_write import BagError, BagWriter, WriterConfig
from .bag_qos import message_class, subscription_qos, to_bag_qos

NOT_RECORDED_BY_ALL = ('/rosout', '/parameter_events')


@dataclass(frozen=True)
class RecordConfig:
    """What to record and when to stop. ``topics``: names (``fluoro/image`` = ``/fluoro/image``);
    ``all_topics``: every topic with a publisher except ``exclude``."""

    out: Path
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    duration_s: float | None = None
    max_bytes: int | None = None
    discovery_timeout_s: float = 10.0
    rescan_s: float = 0.5
    queue_depth: int = 100
    exclude: tuple[str, ...] = NOT_RECORDED_BY_ALL
    writer: WriterConfig = field(default_factory=WriterConfig)

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f'--duration must be > 0, got {self.duration_s}')
        if self.max_bytes is not None and not self.max_bytes > 0:
            raise ValueError(f'--max-mb must be > 0, got {self.max_bytes / 1e6}')
        if not self.discovery_timeout_s > 0:
            raise ValueError(f'--discovery-timeout must be > 0, got {self.discovery_timeout_s}')
        if not 1 <= self.queue_depth <= 100_000:
            raise ValueError(f'--queue-depth must be in [1, 100000], got {self.queue_depth}')
        if not self.topics and not self.all_topics:
            raise ValueError('give --topics T [T ...] or --all')
        object.__setattr__(self, 'topics', tuple(full_name(t) for t in self.topics))


def full_name(topic: str) -> str:
    topic = topic.strip()
    if not topic or topic == '/':
        raise ValueError(f'bad topic name {topic!r}')
    return topic if topic.startswith('/') else '/' + topic


@dataclass
class RecordResult:
    path: Path
    messages: int
    payload_bytes: int
    file_bytes: int
    elapsed_s: float
    stop_reason: str
    per_topic: dict[str, int]


class BagRecorder(Node):
    """The recording node. ``discover()`` once, then ``spin_until_done()``; ``close()`` always."""

    def __init__(self, config: RecordConfig, **node_kwargs) -> None:
        super().__init__('gwnav_bag_recorder', **node_kwargs)
        self.config = config
        self.writer: BagWriter | None = None
        self.per_topic: dict[str, int] = {}
        self.stop_reason = ''
        self._subs = []
        self._t_start = 0.0

    # ------------------------------------------------------------------ discovery
    def _publishing_topics(self) -> dict[str, str]:
        """topic -> type of every topic that has at least one publisher now (first type if several)."""
        found = {}
        for name, types in self.get_topic_names_and_types():
            if types and self.count_publishers(name) > 0:
                found[name] = types[0]
        return found

    def discover(self, executor) -> dict[str, str]:
        """Wait until the requested topics have publishers; the topics to record now (name -> type)."""
        cfg = self.config
        deadline = time.monotonic() + cfg.discovery_timeout_s
        while True:
            found = self._publishing_topics()
            missing = [t for t in cfg.topics if t not in found]
            wanted = {t: found[t] for t in cfg.topics if t in found}
            if cfg.all_topics:
                wanted.update({t: ty for t, ty in found.items() if t not in cfg.exclude})
            if not missing and wanted:
                return wanted
            if time.monotonic() >= deadline:
                if missing:
                    raise BagError(f'no publisher for topic(s) {", ".join(missing)} within '
                                   f'{cfg.discovery_timeout_s:g} s (seen: {", ".join(sorted(found)) or "none"})')
                raise BagError(f'no topic with a publisher within {cfg.discovery_timeout_s:g} s')
            executor.spin_once(timeout_sec=0.05)

    # ------------------------------------------------------------------ recording
    def start(self, topics: dict[str, str]) -> None:
        self.writer = BagWriter(self.config.out, self.config.writer).open()
        self._t_start = time.monotonic()
        for name, msgtype in sorted(topics.items()):
            self._subscribe(name, msgtype)
        if self.config.all_topics:
            self.create_timer(self.config.rescan_s, self._rescan)
        self.create_timer(0.1, self._check_limits)

    def _subscribe(self, name: str, msgtype: str) -> None:
        offers = [i.qos_profile for i in self.get_publishers_info_by_topic(name)]
        try:
            cls = message_class(msgtype)
            self.writer.add_topic(name, msgtype, [to_bag_qos(q) for q in offers])
        except (ValueError, BagError) as exc:
            self.get_logger().warning(f'not recording {name}: {exc}')
            self.per_topic.setdefault(name, -1)
            return
        self.per_topic[name] = 0
        qos = subscription_qos(offers, self.config.queue_depth)
        self._subs.append(self.create_subscription(cls, name, self._callback(name), qos, raw=True))

    def _callback(self, name: str):
        writer, per_topic = self.writer, self.per_topic
        max_bytes = self.config.max_bytes

        def on_message(data: bytes, info) -> None:
            if self.stop_reason:
                return
            stamp = info.get('received_timestamp', 0) if isinstance(info, dict) else 0
            writer.write(name, stamp if stamp > 0 else time.time_ns(), data)
            per_topic[name] += 1
            if max_bytes is not None and writer.file_bytes >= max_bytes:
                self.stop_reason = f'--max-mb reached ({writer.file_bytes / 1e6:.2f} MB)'
        return on_message

    def _rescan(self) -> None:
        for name, msgtype in self._publishing_topics().items():
            if name not in self.per_topic and name not in self.config.exclude:
                self._subscribe(name, msgtype)

    def _check_limits(self) -> None:
        if self.config.duration_s is not None and time.monotonic() - self._t_start >= self.config.duration_s:
            self.stop_reason = self.stop_reason or f'--duration {self.config.duration_s:g} s reached'

    def spin_until_done(self, executor) -> None:
        while not self.stop_reason and self.context.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except _rclpy.RCLError:
                # SIGINT/SIGTERM shut the context down between the check above and the executor's wait set
                # ("the given context is not valid"): a normal stop, not an error (seen once in CI)
                if self.context.ok():
                    raise
                return

    def close(self) -> RecordResult:
        """Stop receiving and finish the bag (summary, metadata.yaml)."""
        self.stop_reason = self.stop_reason or 'interrupted'
        for sub in self._subs:
            try:
                self.destroy_subscription(sub)
            except Exception:  # noqa: BLE001 - the context may be gone after a signal; the bag matters
                pass
        self._subs.clear()
        w = self.writer
        if w is None:
            return RecordResult(self.config.out, 0, 0, 0, 0.0, self.stop_reason or 'not started', {})
        w.close()
        size = sum(f.stat().st_size for f in self.config.out.glob('*.mcap'))
        return RecordResult(self.config.out, w.message_count, w.payload_bytes, size,
                            time.monotonic() - self._t_start, self.stop_reason,
                            {k: v for k, v in self.per_topic.items() if v >= 0})


def record(config: RecordConfig, args=None, on_started=None) -> RecordResult:
    """Run the recorder until a stop condition; SIGINT/SIGTERM end it cleanly. ``BagError``: bad input."""
    rclpy.init(args=args)
    node = None
    executor = None
    try:
        node = BagRecorder(config)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        topics = node.discover(executor)
        node.start(topics)
        if on_started is not None:
            on_started(node)
        try:
            node.spin_until_done(executor)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return node.close()
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None and node.writer is not None:
            return node.close()
        raise BagError('interrupted before recording started') from None
    except BaseException:
        if node is not None and node.writer is not None and not node.writer.closed:
            print(f'gwnav: bag record: closing {config.out} after an error', file=sys.stderr)
            node.close()
        raise
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
