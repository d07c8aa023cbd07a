"""Valid messages of the graph's types, the starting points of the fuzzer's malformed variants when no real
message of a topic was seen on the graph (ROS message types only)."""
from __future__ import annotations

import math

import numpy as np

from guidewire_bringup.reliability.malformed import message_class

PATIENT = 'patient'


def _stamp(t_s: float):
    from builtin_interfaces.msg import Time
    ns = max(0, int(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(t_s: float, frame: str = PATIENT):
    from std_msgs.msg import Header
    return Header(stamp=_stamp(t_s), frame_id=frame)


def default_base(type_name: str, t_s: float = 1.0, rng: np.random.Generator | None = None):
    """A plausible valid message of ``type_name`` stamped ``t_s`` (a default-constructed one for other types)."""
    rng = rng or np.random.default_rng(0)
    cls = message_class(type_name)
    m = cls()
    if type_name == 'std_msgs/msg/Float64MultiArray':
        m.data = [0.005, 0.5]
    elif type_name == 'sensor_msgs/msg/JointState':
        m.header = _header(t_s, '')
        m.name, m.position, m.velocity, m.effort = ['insertion', 'rotation'], [0.01, 0.2], [0.005, 0.5], [0.1, 1e-4]
    elif type_name == 'nav_msgs/msg/Path':
        from geometry_msgs.msg import PoseStamped
        m.header = _header(t_s)
        for k in range(30):
            ps = PoseStamped(header=_header(t_s))
            ps.pose.position.z = 0.001 * k
            ps.pose.orientation.w = 1.0
            m.poses.append(ps)
    elif type_name == 'visualization_msgs/msg/MarkerArray':
        from geometry_msgs.msg import Point
        from visualization_msgs.msg import Marker
        for i in range(3):
            mk = Marker(header=_header(t_s), ns='centerlines', id=i, type=Marker.LINE_STRIP, action=Marker.ADD)
            mk.pose.orientation.w = 1.0
            mk.scale.x = 0.004
            mk.color.a = 1.0
            mk.points = [Point(x=0.001 * i * k, y=0.0, z=0.001 * k) for k in range(20)]
            m.markers.append(mk)
    elif type_name == 'geometry_msgs/msg/PointStamped':
        m.header = _header(t_s)
        m.point.z = 0.05
    elif type_name == 'sensor_msgs/msg/Image':
        m.header = _header(t_s, 'fluoro_optical')
        m.height = m.width = 256
        m.encoding, m.step = 'mono16', 512
        m.data = rng.integers(0, 65535, 256 * 256, dtype=np.uint16).tobytes()
    elif type_name == 'sensor_msgs/msg/CameraInfo':
        m.header = _header(t_s, 'fluoro_optical')
        m.height = m.width = 256
        m.distortion_model = 'plumb_bob'
        m.d = [0.0] * 5
        m.k = np.array([1000.0, 0, 128, 0, 1000.0, 128, 0, 0, 1])
        m.r = np.eye(3).ravel()
        m.p = np.array([1000.0, 0, 128, 0, 0, 1000.0, 128, 0, 0, 0, 1, 0])
    elif type_name == 'geometry_msgs/msg/TransformStamped':
        m.header = _header(t_s)
        m.child_frame_id = 'fluoro_optical'
        m.transform.translation.z = -0.5
        m.transform.rotation.w = 1.0
    elif type_name == 'sensor_msgs/msg/PointCloud2':
        from sensor_msgs.msg import PointField
        m.header = _header(t_s)
        names = ('arc_length', 'strain_0', 'strain_1', 'strain_2')
        m.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(names)]
        n = 40
        m.height, m.width, m.point_step, m.row_step = 1, n, 16, 16 * n
        arr = np.column_stack([np.linspace(0, 0.05, n), 1e-4 * rng.normal(size=(n, 3))]).astype(np.float32)
        m.data = arr.tobytes()
        m.is_dense = True
    elif type_name == 'rosgraph_msgs/msg/Clock':
        m.clock = _stamp(t_s)
    elif hasattr(m, 'header'):
        m.header = _header(t_s)
    return m


def restamp(msg, t_s: float) -> None:
    """Set every ``header.stamp`` (top level and in sequences of stamped messages) and a Clock's time to ``t_s``."""
    if not math.isfinite(t_s):
        return
    st = _stamp(t_s)
    if hasattr(msg, 'header'):
        msg.header.stamp = st
    if type(msg).__name__ == 'Clock':
        msg.clock = st
    for name in ('poses', 'markers'):
        for item in getattr(msg, name, ()):
            if hasattr(item, 'header'):
                item.header.stamp = st
