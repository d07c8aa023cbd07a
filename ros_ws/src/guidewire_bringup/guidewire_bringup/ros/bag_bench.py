"""Test traffic for the bag tools, and ``gwnav bag bench`` (record and play throughput on this machine).

``python -m guidewire_bringup.ros.bag_bench publish [--duration S | --images N] [--burst] [--wait-subscribers]``
publishes the graph-like test streams of :data:`STREAMS` (256x256 mono16 ``/fluoro/image`` at 15 Hz,
``/joint_states`` 100 Hz, a best-effort ``nav_msgs/Path``, a latched ``MarkerArray``, ``/clock``). Message *k* of
each stream is a pure function of *k* (:func:`make_message`), so a test can rebuild and serialize the exact bytes
that must come back from a bag; the header stamp of message *k* is ``k / rate`` seconds. On exit the publisher
prints one JSON line: the count per topic.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from guidewire_common.ros import qos as graph_qos
from guidewire_common.ros.conversions import stamp

IMAGE_SIZE = 256


@dataclass(frozen=True)
class Stream:
    topic: str
    msgtype: str
    rate_hz: float
    qos: object


STREAMS = (
    Stream('/fluoro/image', 'sensor_msgs/msg/Image', 15.0, graph_qos.JOINT_STATES),
    Stream('/joint_states', 'sensor_msgs/msg/JointState', 100.0, graph_qos.JOINT_STATES),
    Stream('/guidewire/shape_truth', 'nav_msgs/msg/Path', 30.0, graph_qos.SHAPE),
    Stream('/vessels/centerlines_truth', 'visualization_msgs/msg/MarkerArray', 1.0, graph_qos.LATCHED),
    Stream('/clock', 'rosgraph_msgs/msg/Clock', 100.0, graph_qos.CLOCK),
)
BY_TOPIC = {s.topic: s for s in STREAMS}
BURST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
_CLASSES = {'/fluoro/image': Image, '/joint_states': JointState, '/guidewire/shape_truth': PathMsg,
            '/vessels/centerlines_truth': MarkerArray, '/clock': Clock}


def message_type(topic: str):
    return _CLASSES[topic]


def make_message(topic: str, k: int):
    """Message ``k`` of the test stream ``topic`` (deterministic; stamps ``k / rate`` s)."""
    t = k / BY_TOPIC[topic].rate_hz
    hdr = Header(stamp=stamp(t), frame_id='patient')
    if topic == '/fluoro/image':
        pixels = ((np.arange(IMAGE_SIZE * IMAGE_SIZE, dtype=np.uint32) * 7 + k * 131) % 65536).astype('<u2')
        msg = Image(header=Header(stamp=stamp(t), frame_id='fluoro_optical'), height=IMAGE_SIZE, width=IMAGE_SIZE,
                    encoding='mono16', is_bigendian=0, step=2 * IMAGE_SIZE)
        msg.data = pixels.tobytes()
        return msg
    if topic == '/joint_states':
        return JointState(header=Header(stamp=stamp(t)), name=['insertion', 'rotation'],
                          position=[1e-4 * k, 0.01 * k], velocity=[0.01, 0.1], effort=[0.2, 0.001])
    if topic == '/guidewire/shape_truth':
        poses = []
        for i in range(40):
            p = PoseStamped(header=hdr)
            p.pose.position.x, p.pose.position.y, p.pose.position.z = 1e-3 * i, 1e-4 * k, 0.0
            p.pose.orientation.w = 1.0
            poses.append(p)
        return PathMsg(header=hdr, poses=poses)
    if topic == '/vessels/centerlines_truth':
        out = MarkerArray()
        for b in range(8):
            m = Marker(header=hdr, ns='centerlines', id=b, type=Marker.LINE_STRIP, action=Marker.ADD)
            m.pose.orientation.w = 1.0
            m.scale.x = 0.004
            m.color.r, m.color.a = 0.85, 1.0
            m.points = [Point(x=1e-3 * i, y=1e-3 * b, z=1e-5 * k) for i in range(30)]
            out.markers.append(m)
        return out
    if topic == '/clock':
        return Clock(clock=stamp(t))
    raise KeyError(topic)


# ---------------------------------------------------------------------------------------------- publisher
def publish_main(argv=None) -> int:
    """The test publisher (a separate process: ``python -m guidewire_bringup.ros.bag_bench publish``)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    p = argparse.ArgumentParser(prog='bag_bench publish')
    p.add_argument('--images', type=int, default=None, help='stop after this many images')
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    p.add_argument('--burst', action='store_true', help='images only, as fast as possible (reliable)')
    p.add_argument('--wait-subscribers', type=float, default=0.0, metavar='S',
                   help='wait up to S s for a subscriber on every topic before publishing')
    p.add_argument('--min-subscribers', type=int, default=1, help='subscribers per topic to wait for (default 1)')
    p.add_argument('--topics', nargs='+', default=[s.topic for s in STREAMS])
    a = p.parse_args(argv)
    rclpy.init()
    node = Node('gwnav_bag_test_publisher')
    topics = ['/fluoro/image'] if a.burst else a.topics
    # the burst's publisher keeps 1000 samples so that a loss is the receiver's, not its own queue's
    pubs = {t: node.create_publisher(message_type(t), t, BURST_QOS if a.burst else BY_TOPIC[t].qos) for t in topics}
    counts = {t: 0 for t in topics}
    try:
        deadline = time.monotonic() + a.wait_subscribers
        while a.wait_subscribers and time.monotonic() < deadline and \
                any(pub.get_subscription_count() < a.min_subscribers for pub in pubs.values()):
            time.sleep(0.02)
        print('publishing', flush=True)
        t0 = time.monotonic()
        image = BY_TOPIC['/fluoro/image']
        while rclpy.ok():
            elapsed = time.monotonic() - t0
            if a.duration is not None and elapsed >= a.duration:
                break
            if a.images is not None and counts.get('/fluoro/image', 0) >= a.images:
                break
            if a.burst:
                pubs[image.topic].publish(make_message(image.topic, counts[image.topic]))
                counts[image.topic] += 1
                continue
            due = []
            for t in topics:
                k = counts[t]
                when = k / BY_TOPIC[t].rate_hz
                due.append(when)
                if when <= elapsed:
                    pubs[t].publish(make_message(t, k))
                    counts[t] += 1
            next_due = min(k / BY_TOPIC[t].rate_hz for t, k in counts.items())
            time.sleep(max(0.0, min(0.01, next_due - (time.monotonic() - t0))))
        for pub in pubs.values():
            pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps({'published': counts}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ---------------------------------------------------------------------------------------------- bench
@dataclass(frozen=True)
class BenchConfig:
    duration_s: float = 10.0
    burst: int = 300

    def __post_init__(self) -> None:
        if not 1.0 <= self.duration_s <= 600.0:
            raise ValueError(f'--duration must be in [1, 600] s, got {self.duration_s}')
        if not 10 <= self.burst <= 100_000:
            raise ValueError(f'--burst must be in [10, 100000], got {self.burst}')


def _gwnav() -> list[str]:
    return [sys.executable, '-m', 'guidewire_bringup.cli']


def _publisher(*args: str) -> list[str]:
    return [sys.executable, '-m', 'guidewire_bringup.ros.bag_bench', 'publish', *args]


def _run_recording(out: Path, topics: list[str], publisher_args: list[str],
                   queue_depth: int = 100) -> tuple[dict, dict]:
    """Recorder and publisher processes; returns (recorder JSON, publisher JSON)."""
    rec = subprocess.Popen([*_gwnav(), 'bag', 'record', '--out', str(out), '--topics', *topics, '--json',
                            '--queue-depth', str(queue_depth)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        pub = subprocess.run(_publisher('--wait-subscribers', '15', '--topics', *topics, *publisher_args),
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, timeout=900)
        published = json.loads(pub.stdout.strip().splitlines()[-1])['published']
        time.sleep(0.5)   # the last best-effort samples in flight
    finally:
        os.killpg(rec.pid, signal.SIGINT)
        out_text, _ = rec.communicate(timeout=60)
    return json.loads(out_text.strip().splitlines()[-1]), published


def _play_into_counter(bag: Path, rate: float, queue_depth: int = 100) -> dict:
    """Play ``bag`` at ``rate`` into a raw subscriber of every topic in this process: counts, bytes, spans."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from ..core.bag_read import open_bag
    from .bag_qos import subscription_qos
    with open_bag(bag) as b:
        topics = {n: t for n, t in b.topics.items()}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node('gwnav_bag_bench_counter', context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    got = {'messages': 0, 'bytes': 0, 'first': None, 'last': None}

    def on(data, _info=None):
        now = time.monotonic()
        got['messages'] += 1
        got['bytes'] += len(data)
        got['first'] = got['first'] or now
        got['last'] = now
    subs = [node.create_subscription(message_type(n), n, on, subscription_qos([BY_TOPIC[n].qos], 1000), raw=True)
            for n in topics if n in BY_TOPIC]
    player = subprocess.Popen([*_gwnav(), 'bag', 'play', str(bag), '--rate', str(rate), '--wait-for-subscribers',
                               '--queue-depth', str(queue_depth), '--json'],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        while player.poll() is None:
            ex.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        played = json.loads(player.stdout.read().strip().splitlines()[-1])
    finally:
        if player.poll() is None:
            player.kill()
        for s in subs:
            node.destroy_subscription(s)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    span = (got['last'] - got['first']) if got['first'] else 0.0
    return {'played': played['messages'], 'received': got['messages'], 'received_mb': got['bytes'] / 1e6,
            'player_elapsed_s': played['elapsed_s'], 'receive_span_s': round(span, 3)}


def run(config: BenchConfig) -> dict:
    """Record the streaming load and a burst, play both back; the measured figures as one dict."""
    from tqdm import tqdm

    from ..core.bag_read import open_bag
    out: dict = {'machine_cpus': os.cpu_count()}
    topics = [s.topic for s in STREAMS]
    with tempfile.TemporaryDirectory(prefix='gwnav-bag-bench-') as tmp, \
            tqdm(total=4, desc='bag bench', file=sys.stderr, disable=None) as bar:
        stream_bag = Path(tmp) / 'stream'
        rec, published = _run_recording(stream_bag, topics, ['--duration', str(config.duration_s)])
        bar.update()
        with open_bag(stream_bag) as b:
            recorded = {n: t.count for n, t in b.topics.items()}
            span = b.duration_ns * 1e-9
        out['stream'] = {'duration_s': config.duration_s, 'published': published, 'recorded': recorded,
                         'file_mb': round(rec['file_bytes'] / 1e6, 3),
                         'record_mb_per_s': round(rec['payload_bytes'] / 1e6 / span, 3) if span else 0.0,
                         'record_msgs_per_s': round(rec['messages'] / span, 1) if span else 0.0}
        burst_bag = Path(tmp) / 'burst'
        rec, published = _run_recording(burst_bag, ['/fluoro/image'], ['--burst', '--images', str(config.burst)],
                                        queue_depth=1000)
        bar.update()
        with open_bag(burst_bag) as b:
            n = b.topics['/fluoro/image'].count
            span = b.duration_ns * 1e-9
        out['burst'] = {'published': published['/fluoro/image'], 'recorded': n,
                        'record_msgs_per_s': round((n - 1) / span, 1) if span else 0.0,
                        'record_mb_per_s': round(rec['payload_bytes'] / 1e6 / span, 2) if span else 0.0}
        play1 = _play_into_counter(stream_bag, 1.0)
        bar.update()
        out['play_rate_1'] = {**play1, 'bag_span_s': round(out['stream']['duration_s'], 3)}
        fast = _play_into_counter(burst_bag, 1000.0, queue_depth=1000)
        bar.update()
        el, span = fast['player_elapsed_s'], fast['receive_span_s']
        out['play_burst_max'] = {
            **fast,
            'publish_msgs_per_s': round(fast['played'] / el, 1) if el else 0.0,       # the player's own pace
            'delivered_msgs_per_s': round((fast['received'] - 1) / span, 1) if span else 0.0,  # at the subscriber
            'delivered_mb_per_s': round(fast['received_mb'] * (fast['received'] - 1) / fast['received'] / span, 2)
            if span and fast['received'] else 0.0}
    return out


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'publish':
        sys.exit(publish_main(sys.argv[2:]))
    print('usage: python -m guidewire_bringup.ros.bag_bench publish [...]  (the bench: gwnav bag bench)',
          file=sys.stderr)
    sys.exit(2)
