"""``gwnav viz``: a Foxglove WebSocket server (foxglove-sdk) bridging the live graph's topics.

Each bridged topic keeps its ROS name, so the shipped layout (``config/foxglove_layout.json``) works for the live
bridge and for a recorded bag opened in Foxglove (which shows the ROS messages themselves):

==============================  =========================  ====================================================
ROS topic (type)                Foxglove channel            what
==============================  =========================  ====================================================
``/fluoro/image`` (Image)       ``foxglove.RawImage``      the fluoroscopy frame (mono16 / 32FC1 as is)
``/guidewire/tip_shape``,       ``foxglove.SceneUpdate``   a line strip in ``patient`` per message
``/guidewire/shape_truth``
(Path)
``/vessels/centerlines``,       ``foxglove.SceneUpdate``   one line strip per branch (marker id), marker colour
``/vessels/centerlines_truth``
(MarkerArray)
``/navigation/target``          ``foxglove.SceneUpdate``   a 4 mm sphere
(PointStamped)
``/navigation/episode``         JSON                       ``episode``, ``target``, ``outcome``, ``reason``, ...
(DiagnosticArray)
==============================  =========================  ====================================================

The conversions (:func:`image_message`, :func:`path_update`, :func:`markers_update`, :func:`target_update`,
:func:`episode_json`) are plain functions of the ROS message, testable without a server.
"""
from __future__ import annotations

from dataclasses import dataclass

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.channels import RawImageChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from visualization_msgs.msg import MarkerArray

from .bag_qos import subscription_qos

FRAME = 'patient'
IMAGE_TOPIC = '/fluoro/image'
SHAPE_TOPICS = ('/guidewire/tip_shape', '/guidewire/shape_truth')
CENTERLINE_TOPICS = ('/vessels/centerlines', '/vessels/centerlines_truth')
TARGET_TOPIC = '/navigation/target'
EPISODE_TOPIC = '/navigation/episode'
SHAPE_COLORS = {'/guidewire/tip_shape': (0.1, 0.6, 1.0, 1.0), '/guidewire/shape_truth': (0.2, 0.9, 0.2, 1.0)}
# Best effort matches reliable and best-effort publishers; images: only the newest frames matter.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


def _ts(stamp) -> Timestamp:
    return Timestamp(int(stamp.sec), int(stamp.nanosec))


def _identity() -> Pose:
    return Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def image_message(msg: Image) -> RawImage:
    return RawImage(timestamp=_ts(msg.header.stamp), frame_id=msg.header.frame_id, width=int(msg.width),
                    height=int(msg.height), encoding=msg.encoding, step=int(msg.step), data=bytes(msg.data))


def path_update(msg: Path, topic: str, thickness_m: float = 0.0008) -> SceneUpdate:
    r, g, b, a = SHAPE_COLORS.get(topic, (1.0, 1.0, 1.0, 1.0))
    points = [Point3(x=p.pose.position.x, y=p.pose.position.y, z=p.pose.position.z) for p in msg.poses]
    line = LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_identity(), thickness=thickness_m,
                         points=points, color=Color(r=r, g=g, b=b, a=a))
    entity = SceneEntity(timestamp=_ts(msg.header.stamp), frame_id=msg.header.frame_id or FRAME, id=topic,
                         lines=[line])
    return SceneUpdate(entities=[entity])


def markers_update(msg: MarkerArray, topic: str) -> SceneUpdate:
    """One entity (id = topic) holding one line strip per marker; width = the marker's ``scale.x``."""
    lines = []
    stamp = None
    frame = FRAME
    for m in msg.markers:
        stamp = stamp or m.header.stamp
        frame = m.header.frame_id or frame
        c = m.color
        lines.append(LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_identity(),
                                   thickness=float(m.scale.x) or 0.001,
                                   points=[Point3(x=p.x, y=p.y, z=p.z) for p in m.points],
                                   color=Color(r=c.r, g=c.g, b=c.b, a=c.a if c.a > 0 else 1.0)))
    entity = SceneEntity(timestamp=_ts(stamp) if stamp is not None else None, frame_id=frame, id=topic,
                         lines=lines)
    return SceneUpdate(entities=[entity])


def target_update(msg: PointStamped, diameter_m: float = 0.004) -> SceneUpdate:
    p = msg.point
    sphere = SpherePrimitive(pose=Pose(position=Vector3(x=p.x, y=p.y, z=p.z),
                                       orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                             size=Vector3(x=diameter_m, y=diameter_m, z=diameter_m),
                             color=Color(r=1.0, g=0.8, b=0.0, a=1.0))
    return SceneUpdate(entities=[SceneEntity(timestamp=_ts(msg.header.stamp), frame_id=msg.header.frame_id or FRAME,
                                             id=TARGET_TOPIC, spheres=[sphere])])


def episode_json(msg: DiagnosticArray) -> dict:
    """The first status of the array as a flat dict: ``name``, ``level``, ``message`` and its key/values."""
    out: dict = {'stamp_s': msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9}
    if msg.status:
        st = msg.status[0]
        level = st.level if isinstance(st.level, int) else int.from_bytes(bytes(st.level), 'little')
        out.update(name=st.name, level=level, message=st.message)
        out.update({kv.key: kv.value for kv in st.values})
    return out


@dataclass(frozen=True)
class VizConfig:
    host: str = '127.0.0.1'
    port: int = 8765

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f'--port must be in [0, 65535], got {self.port}')


class VizBridge(Node):
    """Subscribes to the graph's topics and logs each message on its Foxglove channel.

    A topic is subscribed once it has a publisher, with a QoS every offered profile matches (as the recorder
    does): reliable only if all publishers are, transient local (latched targets, episodes) only if all are. So
    the bridge matches whatever QoS the nodes choose and still gets the latched messages of the past."""

    def __init__(self, rescan_s: float = 0.5, **node_kwargs) -> None:
        super().__init__('gwnav_viz', **node_kwargs)
        self.forwarded: dict[str, int] = {}
        self._pending: dict[str, tuple] = {}           # topic -> (message class, convert)
        image_ch = RawImageChannel(IMAGE_TOPIC)
        self._bridge(Image, IMAGE_TOPIC, lambda m: image_ch.log(image_message(m)))
        channels = [image_ch]
        for topic in SHAPE_TOPICS:
            ch = SceneUpdateChannel(topic)
            self._bridge(Path, topic, lambda m, ch=ch, t=topic: ch.log(path_update(m, t)))
            channels.append(ch)
        for topic in CENTERLINE_TOPICS:
            ch = SceneUpdateChannel(topic)
            self._bridge(MarkerArray, topic, lambda m, ch=ch, t=topic: ch.log(markers_update(m, t)))
            channels.append(ch)
        target_ch = SceneUpdateChannel(TARGET_TOPIC)
        self._bridge(PointStamped, TARGET_TOPIC, lambda m: target_ch.log(target_update(m)))
        episode_ch = foxglove.Channel(EPISODE_TOPIC)   # JSON, any dict
        self._bridge(DiagnosticArray, EPISODE_TOPIC, lambda m: episode_ch.log(episode_json(m)))
        self._channels = (*channels, target_ch, episode_ch)
        self._subscribe_ready()
        self._timer = self.create_timer(rescan_s, self._subscribe_ready)

    def _bridge(self, cls, topic: str, convert) -> None:
        self.forwarded[topic] = 0
        self._pending[topic] = (cls, convert)

    def _subscribe_ready(self) -> None:
        for topic, (cls, convert) in list(self._pending.items()):
            offers = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            if not offers:
                continue
            qos = IMAGE_QOS if topic == IMAGE_TOPIC else subscription_qos(offers, depth=10)

            def on_message(msg, topic=topic, convert=convert) -> None:
                convert(msg)
                self.forwarded[topic] += 1
            self.create_subscription(cls, topic, on_message, qos)
            del self._pending[topic]
            self.get_logger().info(f'bridging {topic}')
        if not self._pending and getattr(self, '_timer', None) is not None:
            self._timer.cancel()
