"""``gwnav bag play``: publish a bag's serialized messages with the recorded QoS at the recorded timing.

Message *k* is published at ``start + (t_k - t_0) / rate`` (wall clock, ``time.monotonic``), its bytes unchanged
(``publish(bytes)``: no decode). With ``clock`` the player also publishes ``/clock`` (``rosgraph_msgs/Clock``) at
``clock_hz`` with the bag time of the moment (``t_0 + elapsed * rate``), so nodes with ``use_sim_time`` follow the
bag; a bag that has its own ``/clock`` plays that one instead (never two clocks). ``wait_for_subscribers`` holds the
start until every played topic has ``min_subscribers`` matched subscribers (or fails after ``wait_timeout_s``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from guidewire_common.ros.qos import CLOCK

from ..core.bag_read import Bag, open_bag
from ..core.bag_write import BagError
from .bag_qos import message_class, publisher_qos

CLOCK_TOPIC = '/clock'
MAX_SLEEP_S = 0.05          # the loop wakes at least this often (signals, clock ticks)


@dataclass(frozen=True)
class PlayConfig:
    bag: Path
    rate: float = 1.0
    topics: tuple[str, ...] | None = None
    clock: bool = False
    clock_hz: float = 100.0
    loop: bool = False
    wait_for_subscribers: bool = False
    min_subscribers: int = 1         # ... this many matched subscribers on every played topic ...
    min_subscribers_by_topic: tuple[tuple[str, int], ...] = ()     # ... or on these, this many
    wait_timeout_s: float = 10.0
    delay_s: float = 0.0
    recover: bool = False
    queue_depth: int = 100           # publisher depth of volatile topics (latched ones keep the recorded depth)
    ack_timeout_s: float = 5.0       # at the end, wait this long for reliable subscribers to acknowledge

    def __post_init__(self) -> None:
        if not 1 <= self.queue_depth <= 100_000:
            raise ValueError(f'--queue-depth must be in [1, 100000], got {self.queue_depth}')
        if not 0.0 < self.rate <= 1e6:
            raise ValueError(f'--rate must be in (0, 1e6], got {self.rate}')
        if not 0.0 < self.clock_hz <= 10_000:
            raise ValueError(f'--clock-hz must be in (0, 10000], got {self.clock_hz}')
        for topic, n in ((None, self.min_subscribers), *self.min_subscribers_by_topic):
            if not 1 <= n <= 1000:
                raise ValueError(f'--min-subscribers{" for " + topic if topic else ""} must be in [1, 1000], got {n}')
        if not self.wait_timeout_s > 0:
            raise ValueError(f'--wait-timeout must be > 0, got {self.wait_timeout_s}')
        if not self.delay_s >= 0:
            raise ValueError(f'--delay must be >= 0, got {self.delay_s}')


@dataclass
class PlayResult:
    messages: int
    payload_bytes: int
    elapsed_s: float
    loops: int              # passes through the bag begun, the interrupted one included
    clock_messages: int
    clock_source: str       # 'bag', 'generated' or 'none'
    interrupted: bool


def open_for_play(config: PlayConfig) -> tuple[Bag, list[str]]:
    """The bag and the played topics; a truncated bag only with ``recover`` (``BagError`` otherwise)."""
    bag = open_bag(config.bag)
    if bag.truncated and not config.recover:
        bag.close()
        raise BagError(f'bag {config.bag} is truncated (its recorder was killed?): play it with --recover, '
                       f'or rewrite it with `gwnav bag repair`')
    try:
        topics = bag.resolve_topics(config.topics)
    except BagError:
        bag.close()
        raise
    return bag, topics


class BagPlayer(Node):
    def __init__(self, config: PlayConfig, bag: Bag, topics: list[str], **node_kwargs) -> None:
        super().__init__('gwnav_bag_player', **node_kwargs)
        self.config, self.bag, self.topics = config, bag, topics
        unplayed = sorted({t for t, _ in config.min_subscribers_by_topic} - set(topics))
        if unplayed:
            raise BagError(f'--min-subscribers names topics that are not played: {", ".join(unplayed)}')
        self.publishers_by_topic = {}
        for name in topics:
            info = bag.topics[name]
            try:
                cls = message_class(info.msgtype)
            except ValueError as exc:
                raise BagError(f'cannot play {name}: {exc}') from None
            self.publishers_by_topic[name] = self.create_publisher(
                cls, name, publisher_qos(info.qos_profiles, config.queue_depth))
        self.clock_source = 'none'
        self.clock_pub = None
        if config.clock:
            if CLOCK_TOPIC in topics:
                self.clock_source = 'bag'
            else:
                self.clock_source = 'generated'
                self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, CLOCK)
        self.clock_messages = 0

    def wait_for_subscribers(self) -> None:
        deadline = time.monotonic() + self.config.wait_timeout_s
        while True:
            # the publisher's matched count (writer-side DDS matching): a reliable reader matched here gets every
            # message still in the queue even if its own side of the discovery completes later
            need = dict(self.config.min_subscribers_by_topic)
            missing = {t: (n, need.get(t, self.config.min_subscribers)) for t, p in self.publishers_by_topic.items()
                       if (n := p.get_subscription_count()) < need.get(t, self.config.min_subscribers)}
            if not missing:
                return
            if time.monotonic() >= deadline:
                found = ', '.join(f'{t} ({n} of {k})' for t, (n, k) in missing.items())
                raise TimeoutError(f'too few subscribers on {found} within {self.config.wait_timeout_s:g} s')
            if not self.context.ok():
                raise ExternalShutdownException()
            time.sleep(0.02)

    def wait_for_acks(self) -> None:
        """Let reliable subscribers take what is still in the queues before the process ends (bounded)."""
        deadline = time.monotonic() + self.config.ack_timeout_s
        for pub in self.publishers_by_topic.values():
            left = deadline - time.monotonic()
            if left <= 0 or not self.context.ok():
                return
            pub.wait_for_all_acked(Duration(seconds=left))

    def _publish_clock(self, bag_ns: int) -> None:
        self.clock_pub.publish(Clock(clock=Time(sec=bag_ns // 1_000_000_000, nanosec=bag_ns % 1_000_000_000)))
        self.clock_messages += 1

    def play_once(self, counters: list[int]) -> bool:
        """One pass over the bag; False if interrupted. ``counters``: [messages, bytes], updated in place."""
        rate = self.config.rate
        clock_period = 1.0 / self.config.clock_hz
        t0_bag = None
        t0 = time.monotonic()
        next_clock = t0
        for topic, stamp_ns, data in self.bag.messages(self.topics):
            if t0_bag is None:
                t0_bag = stamp_ns
                if self.clock_pub is not None:
                    self._publish_clock(t0_bag)
                    next_clock = t0 + clock_period
            target = t0 + (stamp_ns - t0_bag) * 1e-9 / rate
            while True:
                now = time.monotonic()
                if self.clock_pub is not None and now >= next_clock:
                    # the bag time of this moment, never past the next message's stamp
                    self._publish_clock(t0_bag + int(min(now - t0, target - t0) * rate * 1e9))
                    while next_clock <= now:
                        next_clock += clock_period
                if now >= target:
                    break
                if not self.context.ok():
                    return False
                wake = min(target, next_clock) if self.clock_pub is not None else target
                time.sleep(min(max(wake - now, 0.0), MAX_SLEEP_S))
            self.publishers_by_topic[topic].publish(data)
            counters[0] += 1
            counters[1] += len(data)
        return self.context.ok()


def play(config: PlayConfig, args=None) -> PlayResult:
    """Play the bag (until it ends, or forever with ``loop``); SIGINT/SIGTERM stop it. Errors: ``BagError``
    (bad bag or topic) and ``TimeoutError`` (``wait_for_subscribers``)."""
    bag, topics = open_for_play(config)
    rclpy.init(args=args)
    node = None
    counters = [0, 0]
    loops = 0
    interrupted = False
    t_start = time.monotonic()
    t_end = None
    try:
        node = BagPlayer(config, bag, topics)
        if config.wait_for_subscribers:
            node.wait_for_subscribers()
        if config.delay_s:
            time.sleep(config.delay_s)
        t_start = time.monotonic()
        while True:
            loops += 1          # counted before the pass: a signal may end it from inside play_once
            finished = node.play_once(counters)
            if not finished:
                interrupted = True
                break
            if not config.loop:
                break
        t_end = time.monotonic()        # the playing time, without the wait for acknowledgements
        if not interrupted:
            node.wait_for_acks()
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    except _rclpy.RCLError:
        # SIGINT/SIGTERM shut the context down while a message was being published: that publish fails with
        # "publisher's context is invalid"; only an error with the context still up is a real one
        if rclpy.ok():
            raise
        interrupted = True
    finally:
        elapsed = (t_end if t_end is not None else time.monotonic()) - t_start
        bag.close()
        result = PlayResult(counters[0], counters[1], elapsed, loops, node.clock_messages if node else 0,
                            node.clock_source if node else 'none', interrupted)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return result
