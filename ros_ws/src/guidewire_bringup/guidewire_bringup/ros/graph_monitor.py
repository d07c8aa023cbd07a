"""The run script's observer on the graph: episode outcomes, rates, loss, latency, freshness, and a few frames.

It subscribes like any other node (raw, serialized messages where it only counts, so watching costs little) and
measures from outside what a user of the graph would:

- **episodes** from ``navigation/episode`` (every outcome but ``running``);
- **real-time factor**: sim seconds per wall second, from the ``/joint_states`` stamps (one per step);
- **rate** of every topic (messages per sim second) and **loss** on the reliable per-step streams, from gaps in
  their header stamps (``/joint_states`` and ``fbg/strain`` every ``dt``; ``fluoro/image`` every frame period);
- **frame -> centerlines latency**: wall time from a ``fluoro/image`` arriving here to the ``vessels/centerlines``
  with the same stamp arriving here;
- **command freshness**: at every ``guidewire_controller/commands``, the wall time since the newest shape the
  controller steps on arrived here (an upper bound of the shape's age when the command was computed);
- the predicted centerlines' error against the true vessels at the frame's sim time (``truth_points(t)``);
- up to ``frames`` fluoroscopy frames of the first episode, with the wire and both centerlines, for ``run.png``.

Every subscriber of a 100 Hz stream costs its publisher a send per step, so the observer leaves out ``/clock`` and
drops ``guidewire/shape_truth`` (the wire in the pictures) once its frames are taken, unless the controller steps
on that shape.
"""
from __future__ import annotations

import math
import struct
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fbg_msgs, fluoro_msgs, qos
from nav_policy.ros.conversions import centerline_points_mm

#: the observer's own queue depth: it must never be the one that loses a message it then reports as lost
OBSERVER_DEPTH = 500


def deep(profile):
    """``profile`` with a keep-last depth of :data:`OBSERVER_DEPTH` (same reliability and durability)."""
    from rclpy.qos import QoSProfile
    return QoSProfile(history=profile.history, depth=max(OBSERVER_DEPTH, profile.depth),
                      reliability=profile.reliability, durability=profile.durability)


def raw_stamp_s(data: bytes, offset: int = 4) -> float:
    """The ``builtin_interfaces/Time`` at ``offset`` of a little-endian CDR message (a header's stamp is first)."""
    sec, nsec = struct.unpack_from('<iI', data, offset)
    return sec + nsec * 1e-9


def marker_array_stamp_s(data: bytes) -> float | None:
    """Stamp of the first marker of a serialized ``MarkerArray`` (None when it has none)."""
    (n,) = struct.unpack_from('<I', data, 4)
    return raw_stamp_s(data, 8) if n else None


@dataclass
class TopicStat:
    period_s: float | None = None        #: expected stamp step (loss is counted from gaps) or None
    count: int = 0
    first_stamp: float = math.nan
    last_stamp: float = math.nan
    lost: int = 0
    out_of_order: int = 0

    def add(self, stamp: float | None) -> None:
        self.count += 1
        if stamp is None:
            return
        if math.isnan(self.first_stamp):
            self.first_stamp = stamp
        elif stamp < self.last_stamp - 1e-9:
            self.out_of_order += 1
        elif self.period_s and stamp - self.last_stamp > 1.5 * self.period_s:
            self.lost += int(round((stamp - self.last_stamp) / self.period_s)) - 1
        self.last_stamp = stamp if math.isnan(self.last_stamp) else max(self.last_stamp, stamp)


@dataclass
class CapturedFrame:
    stamp: float
    image: np.ndarray
    wire_mm: np.ndarray | None
    truth_mm: np.ndarray | None
    predicted_mm: np.ndarray | None = None


@dataclass
class GraphStats:
    episodes: list[dict] = field(default_factory=list)
    topics: dict[str, TopicStat] = field(default_factory=dict)
    clock: list[tuple[float, float]] = field(default_factory=list)      # (wall, sim) samples, thinned
    latency_ms: list[float] = field(default_factory=list)
    command_age_ms: list[float] = field(default_factory=list)
    tre_mm: list[float] = field(default_factory=list)
    frames: list[CapturedFrame] = field(default_factory=list)
    camera: tuple | None = None        # (K, R, t)


class GraphMonitor(Node):
    """See the module docstring. ``shape_topic``: the shape the controller steps on; ``truth_points``: t -> (P, 3)
    mm true centerline points (None: no error figure); ``tree``: the anatomy whose centerlines
    ``vessels/centerlines`` carries (decoded in ``tree.all_points()`` order)."""

    def __init__(self, *, tree, dt_s: float, frame_period_s: float, shape_topic: str, truth_points=None,
                 frames: int = 4, frame_spacing_s: float = 1.5, **kwargs) -> None:
        super().__init__('graph_monitor', **kwargs)
        self.tree = tree
        self.stats = GraphStats()
        self.truth_points = truth_points
        self._frames_wanted = frames
        self._frame_spacing_s = frame_spacing_s
        self._next_frame_s: float | None = None
        self._image_wall: OrderedDict[float, float] = OrderedDict()
        self._pending: dict[float, CapturedFrame] = {}
        self._shape_wall: float | None = None
        self._shape_raw: bytes | None = None
        self._camera_info = None
        self._last_clock_keep = -math.inf
        self._first_episode: int | None = None
        self._seen: set[int] = set()
        expected = {'/joint_states': dt_s, 'fbg/strain': dt_s, 'guidewire/introducer_pose': dt_s,
                    'fluoro/image': frame_period_s}
        streams = [('/joint_states', conv.JointState, qos.JOINT_STATES, 4),
                   ('fbg/strain', fbg_msgs.PointCloud2, qos.FBG_STRAIN, 4),
                   ('guidewire/introducer_pose', fbg_msgs.PoseStamped, qos.INTRODUCER, 4),
                   ('guidewire/shape_truth', conv.Path, qos.SHAPE, 4),
                   ('guidewire/tip_shape', conv.Path, qos.TIP_SHAPE, 4),
                   ('fluoro/camera_info', fluoro_msgs.CameraInfo, qos.FLUORO, 4),
                   ('fluoro/extrinsics', fluoro_msgs.TransformStamped, qos.FLUORO, 4),
                   ('vessels/centerlines_truth', conv.MarkerArray, qos.CENTERLINES, None),
                   ('fluoro_motion/diagnostics', DiagnosticArray, qos.DIAGNOSTICS, 4),
                   ('fbg_shape/diagnostics', DiagnosticArray, qos.DIAGNOSTICS, 4)]
        subs = {}
        for topic, mtype, profile, off in streams:
            self.stats.topics[topic] = TopicStat(expected.get(topic))
            subs[topic] = self.create_subscription(mtype, topic, self._counter(topic, off), deep(profile), raw=True)
        self._truth_shape_sub = subs['guidewire/shape_truth']
        self.stats.topics['fluoro/image'] = TopicStat(expected['fluoro/image'])
        self.create_subscription(fluoro_msgs.Image, 'fluoro/image', self._on_image, deep(qos.FLUORO), raw=True)
        self.stats.topics['vessels/centerlines'] = TopicStat()
        self.create_subscription(conv.MarkerArray, 'vessels/centerlines', self._on_centerlines,
                                 deep(qos.CENTERLINES), raw=True)
        self.stats.topics['guidewire_controller/commands'] = TopicStat()
        self.create_subscription(Float64MultiArray, 'guidewire_controller/commands', self._on_command,
                                 deep(qos.COMMANDS), raw=True)
        self.stats.topics['navigation/episode'] = TopicStat()
        self.create_subscription(DiagnosticArray, 'navigation/episode', self._on_episode, qos.EPISODE)
        self._shape_topic = shape_topic
        if shape_topic not in ('guidewire/tip_shape', 'guidewire/shape_truth'):
            raise ValueError(f'unknown shape topic {shape_topic!r}')

    # ---------------------------------------------------------------------------------- counting
    def _counter(self, topic: str, stamp_offset: int | None):
        stat = self.stats.topics[topic]

        def callback(data: bytes) -> None:
            stamp = raw_stamp_s(data, stamp_offset) if stamp_offset is not None else marker_array_stamp_s(data)
            stat.add(stamp)
            if topic == '/joint_states':
                self._clock_sample(stamp)
            if topic == self._shape_topic:
                self._shape_wall = time.perf_counter()
            if topic == 'guidewire/shape_truth':
                self._shape_raw = data
            if topic == 'fluoro/camera_info' and self.stats.camera is None:
                self._camera_info = deserialize_message(data, fluoro_msgs.CameraInfo)
            if topic == 'fluoro/extrinsics' and self.stats.camera is None and self._camera_info is not None:
                K, _, _ = fluoro_msgs.intrinsics(self._camera_info)
                R, t = fluoro_msgs.extrinsic_rt(deserialize_message(data, fluoro_msgs.TransformStamped))
                self.stats.camera = (K, R, t)
        return callback

    def _clock_sample(self, t: float) -> None:
        """Sim time from the device's joint states (one per step, stamped with the step's time): the real-time
        factor without a /clock subscription (each subscriber costs the simulator a send per step)."""
        wall = time.monotonic()
        if wall - self._last_clock_keep >= 0.05:
            self.stats.clock.append((wall, t))
            self._last_clock_keep = wall

    def _on_command(self, data: bytes) -> None:
        self.stats.topics['guidewire_controller/commands'].add(None)
        if self._shape_wall is not None:
            self.stats.command_age_ms.append((time.perf_counter() - self._shape_wall) * 1e3)

    def _on_episode(self, msg) -> None:
        self.stats.topics['navigation/episode'].add(conv.to_seconds(msg.header.stamp))
        try:
            f = conv.episode_fields(msg)
        except ValueError:
            return
        idx = int(f.get('episode', -1))
        if f['outcome'] == 'running':
            if self._first_episode is None:
                self._first_episode = idx
                self._next_frame_s = conv.to_seconds(msg.header.stamp) + 0.5
            return
        if idx in self._seen:
            return
        self._seen.add(idx)
        self.stats.episodes.append(dict(f, stamp_s=conv.to_seconds(msg.header.stamp)))
        if idx == self._first_episode:
            self._next_frame_s = None          # the pictures show the first episode only
            self._release_truth_shape()

    def _release_truth_shape(self) -> None:
        """Stop taking ``guidewire/shape_truth`` (100 Hz) once no picture needs the wire, unless it is the
        controller's shape (then it times the commands)."""
        if self._truth_shape_sub is not None and self._shape_topic != 'guidewire/shape_truth':
            self.destroy_subscription(self._truth_shape_sub)
            self._truth_shape_sub = None

    # ---------------------------------------------------------------------------------- frames
    def _on_image(self, data: bytes) -> None:
        stamp = raw_stamp_s(data)
        self.stats.topics['fluoro/image'].add(stamp)
        self._image_wall[stamp] = time.perf_counter()
        while len(self._image_wall) > 60:
            self._image_wall.popitem(last=False)
        if (self._next_frame_s is not None and stamp >= self._next_frame_s
                and len(self.stats.frames) + len(self._pending) < self._frames_wanted):
            image = fluoro_msgs.image_array(deserialize_message(data, fluoro_msgs.Image))
            wire = None
            if self._shape_raw is not None:
                wire = conv.path_positions_m(deserialize_message(self._shape_raw, conv.Path)) / conv.MM
            truth = self.truth_points(stamp) if self.truth_points is not None else None
            frame = CapturedFrame(stamp, image, wire, truth)
            self._pending[stamp] = frame
            self._next_frame_s = stamp + self._frame_spacing_s
            if len(self.stats.frames) + len(self._pending) >= self._frames_wanted:
                self._release_truth_shape()

    def _on_centerlines(self, data: bytes) -> None:
        stamp = marker_array_stamp_s(data)
        self.stats.topics['vessels/centerlines'].add(stamp)
        if stamp is None:
            return
        wall = self._image_wall.get(stamp)
        if wall is not None:
            self.stats.latency_ms.append((time.perf_counter() - wall) * 1e3)
        need_points = self.truth_points is not None or stamp in self._pending
        if not need_points:
            return
        try:
            pts = centerline_points_mm(deserialize_message(data, conv.MarkerArray), self.tree)
        except ValueError:
            return      # not this tree's centerlines: no error figure, no frame
        if self.truth_points is not None:
            truth = self.truth_points(stamp)
            if truth.shape == pts.shape:
                self.stats.tre_mm.append(float(np.linalg.norm(pts - truth, axis=1).mean()))
        frame = self._pending.pop(stamp, None)
        if frame is not None:
            frame.predicted_mm = pts
            self.stats.frames.append(frame)

    def finish_frames(self) -> None:
        """Frames whose centerlines never came (no motion node) are kept without a prediction."""
        self.stats.frames.extend(self._pending.values())
        self._pending.clear()
        self.stats.frames.sort(key=lambda f: f.stamp)

    def real_time_factor(self) -> float | None:
        c = self.stats.clock
        if len(c) < 2 or c[-1][0] - c[0][0] <= 0:
            return None
        return (c[-1][1] - c[0][1]) / (c[-1][0] - c[0][0])
