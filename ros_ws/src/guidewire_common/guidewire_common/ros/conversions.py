"""Pure conversions between the simulator's numpy state (mm, N, N mm) and ROS messages (SI: m, N, N m).

Nothing here touches a node or the graph: numpy in, messages out (and the command message back to numbers), so
everything is unit-testable without DDS. Frames: everything geometric is in ``patient`` (ARCHITECTURE.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PointStamped, Pose, PoseStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from guidewire_common.ros.path_cdr import DecodedPath, decode_path, encode_path

MM = 1e-3                     # metres per millimetre
PATIENT_FRAME = 'patient'
JOINT_NAMES = ('insertion', 'rotation')
CENTERLINE_NS = 'centerlines'

OUTCOMES = ('running', 'success', 'failure', 'timeout')
EPISODE_STATUS_NAME = 'guidewire_sim: episode'


class CommandError(ValueError):
    """A malformed ``guidewire_controller/commands`` message (the message says what is wrong)."""


# ------------------------------------------------------------------------------------------------ time
#: a stamp's seconds are an int32: times from 0 up to (not including) this many seconds can be stamped
MAX_STAMP_S = 2.0 ** 31 - 1


def stamp(t_s: float) -> Time:
    """``builtin_interfaces/Time`` for ``t_s`` seconds in [0, :data:`MAX_STAMP_S`), rounded to the nanosecond;
    ValueError for a negative, non-finite or too large time."""
    t = float(t_s)
    if not math.isfinite(t) or t >= MAX_STAMP_S:
        raise ValueError(f'time {t_s} cannot be stamped (0 <= t < {MAX_STAMP_S:.0f} s)')
    ns = int(round(t * 1e9))
    if ns < 0:
        raise ValueError(f'negative time {t_s}')
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def to_seconds(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def input_stamp_s(t: Time, what: str = 'message') -> float:
    """The seconds of an input message's stamp; ValueError unless it is a time this graph can use again
    (0 <= t < :data:`MAX_STAMP_S`, nanoseconds below one second): a node re-stamps its outputs with it."""
    return input_stamp_parts_s(t.sec, t.nanosec, what)


def input_stamp_parts_s(sec: int, nanosec: int, what: str = 'message') -> float:
    """:func:`input_stamp_s` of a stamp given as its two fields (a message decoded without rclpy)."""
    if sec < 0 or nanosec >= 1_000_000_000:
        raise ValueError(f'{what} has an invalid stamp (sec {sec}, nanosec {nanosec})')
    s = sec + nanosec * 1e-9
    if s >= MAX_STAMP_S:
        raise ValueError(f'{what} is stamped {s:.0f} s, beyond what this graph can stamp')
    return s


def header(t_s: float, frame_id: str = '') -> Header:
    return Header(stamp=stamp(t_s), frame_id=frame_id)


def clock(t_s: float) -> Clock:
    return Clock(clock=stamp(t_s))


# ------------------------------------------------------------------------------------------------ commands
def parse_command(msg) -> tuple[float, float]:
    """``std_msgs/Float64MultiArray`` ``[insertion m/s, rotation rad/s]`` -> ``(insertion mm/s, rotation rad/s)``.

    Raises :class:`CommandError` unless it holds exactly two finite numbers.
    """
    data = list(msg.data)
    if len(data) != 2:
        raise CommandError(f'expected 2 values [insertion m/s, rotation rad/s], got {len(data)}')
    v, w = float(data[0]), float(data[1])
    if not (math.isfinite(v) and math.isfinite(w)):
        raise CommandError(f'non-finite command [{v}, {w}]')
    if not math.isfinite(v / MM):
        raise CommandError(f'insertion {v} m/s overflows in mm/s')
    return v / MM, w


# ------------------------------------------------------------------------------------------------ joints
def joint_state(t_s: float, insertion_mm: float, rotation_rad: float, velocity: Sequence[float],
                proximal_force_n: float, proximal_torque_nmm: float) -> JointState:
    """``/joint_states``: joints ``insertion`` (m) and ``rotation`` (rad); ``velocity`` = (insertion mm/s,
    rotation rad/s) as applied; effort = (proximal force N, torque N m). All three arrays are always filled."""
    msg = JointState(header=header(t_s, ''))
    msg.name = list(JOINT_NAMES)
    msg.position = [float(insertion_mm) * MM, float(rotation_rad)]
    msg.velocity = [float(velocity[0]) * MM, float(velocity[1])]
    msg.effort = [float(proximal_force_n), float(proximal_torque_nmm) * MM]
    return msg


# ------------------------------------------------------------------------------------------------ geometry
def _quaternion_from_frame(r: np.ndarray) -> np.ndarray:
    """:func:`quaternions_from_frames` of one (3, 3) matrix in scalar arithmetic (the introducer pose, 100 Hz:
    ~10x faster than the batch path's masks for one frame: 0.003 vs 0.027 ms)."""
    m = r.tolist()
    diag = (m[0][0], m[1][1], m[2][2], m[0][0] + m[1][1] + m[2][2])
    k = max(range(4), key=diag.__getitem__)          # first largest, as np.argmax
    if k == 3:
        s = 2.0 * math.sqrt(1.0 + diag[3])
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
    else:
        i, j, kk = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i][i] - m[j][j] - m[kk][kk], 1e-300))
        q = [0.0] * 4
        q[i] = 0.25 * s
        q[j] = (m[j][i] + m[i][j]) / s
        q[kk] = (m[kk][i] + m[i][kk]) / s
        q[3] = (m[kk][j] - m[j][kk]) / s
    out = np.array(q)
    out /= np.linalg.norm(out)
    if out[3] < 0:
        out *= -1.0
    return out


def quaternions_from_frames(frames: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(x, y, z, w)`` (N, 4), ``w >= 0``, of rotation matrices (N, 3, 3) whose columns are
    the material frame (m1, m2, tangent): the rotation takes the ``patient`` axes to (m1, m2, t).

    Shepperd's method (branch on the largest diagonal term), so it is stable for every rotation; a slightly
    non-orthonormal input gives the nearest-ish rotation after normalisation.
    """
    r = np.asarray(frames, dtype=float)
    single = r.ndim == 2
    if single and r.shape == (3, 3):
        return _quaternion_from_frame(r)
    r = r.reshape(-1, 3, 3)
    q = np.empty((len(r), 4))
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    diag = np.stack([r[:, 0, 0], r[:, 1, 1], r[:, 2, 2], tr], axis=1)
    pick = np.argmax(diag, axis=1)
    for k in range(4):
        m = pick == k
        if not np.any(m):
            continue
        a = r[m]
        if k == 3:   # trace largest
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / s, (a[:, 0, 2] - a[:, 2, 0]) / s,
                             (a[:, 1, 0] - a[:, 0, 1]) / s, 0.25 * s], axis=1)
        else:
            i, j, kk = k, (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(np.maximum(1.0 + a[:, i, i] - a[:, j, j] - a[:, kk, kk], 1e-300))
            qq = np.empty((len(a), 4))
            qq[:, i] = 0.25 * s
            qq[:, j] = (a[:, j, i] + a[:, i, j]) / s
            qq[:, kk] = (a[:, kk, i] + a[:, i, kk]) / s
            qq[:, 3] = (a[:, kk, j] - a[:, j, kk]) / s
            q[m] = qq
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q[0] if single else q


def rotation_from_quaternion(q: Sequence[float]) -> np.ndarray:
    """Inverse of :func:`quaternions_from_frames` for one ``(x, y, z, w)`` quaternion (for tests and consumers)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def node_frames(frames: np.ndarray) -> np.ndarray:
    """Per-node frames (n+1, 3, 3) from per-edge frames (n, 3, 3): node i takes edge i's frame, the tip node the
    last edge's."""
    frames = np.asarray(frames, dtype=float)
    return np.concatenate([frames, frames[-1:]], axis=0)


def _shape_arrays(positions_mm: np.ndarray, frames: np.ndarray, first_free_node: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions (K, 3) m, quaternions (K, 4) xyzw) of the nodes ``first_free_node..n`` (:func:`shape_path`)."""
    positions_mm = np.asarray(positions_mm, dtype=float)
    if positions_mm.ndim != 2 or positions_mm.shape[1] != 3:
        raise ValueError(f'positions_mm must be (n+1, 3), got {positions_mm.shape}')
    frames = np.asarray(frames, dtype=float)
    if frames.shape != (len(positions_mm) - 1, 3, 3):
        raise ValueError(f'frames must be ({len(positions_mm) - 1}, 3, 3), got {frames.shape}')
    first = int(np.clip(first_free_node, 0, len(positions_mm) - 1))
    return positions_mm[first:] * MM, quaternions_from_frames(node_frames(frames)[first:])


def shape_path(t_s: float, positions_mm: np.ndarray, frames: np.ndarray, first_free_node: int = 0,
               frame_id: str = PATIENT_FRAME) -> Path:
    """``nav_msgs/Path`` of the inserted wire: one pose per node ``first_free_node..n`` (proximal to tip), position
    in metres, orientation = the material frame (m1, m2, t) of the edge leaving the node (the tip node takes the
    last edge's frame). The nodes publish :func:`shape_path_bytes`, the same message serialized."""
    pos, quat = _shape_arrays(positions_mm, frames, first_free_node)
    hdr = header(t_s, frame_id)
    poses = []
    for (x, y, z), (qx, qy, qz, qw) in zip(pos.tolist(), quat.tolist()):
        ps = PoseStamped(header=hdr)
        p, o = ps.pose.position, ps.pose.orientation
        p.x, p.y, p.z = x, y, z
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        poses.append(ps)
    return Path(header=hdr, poses=poses)


def shape_path_bytes(t_s: float, positions_mm: np.ndarray, frames: np.ndarray, first_free_node: int = 0,
                     frame_id: str = PATIENT_FRAME) -> bytes:
    """:func:`shape_path` already serialized (``Publisher.publish`` sends bytes as they are), encoded with numpy
    (:mod:`guidewire_common.ros.path_cdr`): 300 poses take ~0.01 ms instead of ~2.3 ms."""
    pos, quat = _shape_arrays(positions_mm, frames, first_free_node)
    t = stamp(t_s)
    return encode_path(t.sec, t.nanosec, frame_id, pos, quat)


def decode_shape_path(data: bytes) -> DecodedPath:
    """A serialized ``nav_msgs/Path`` (a ``raw=True`` subscription's message) -> :class:`DecodedPath`; any valid
    Path decodes (unusual ones through rclpy), a malformed one raises ``ValueError``."""
    return decode_path(data, fallback=lambda b: _decoded(deserialize_message(b, Path)))


def _decoded(msg: Path) -> DecodedPath:
    """A ``nav_msgs/Path`` message as :class:`DecodedPath` (the first pose frame id that differs from the Path's)."""
    quat = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                     for p in msg.poses]).reshape(-1, 4)
    others = sorted({p.header.frame_id for p in msg.poses} - {msg.header.frame_id})
    return DecodedPath(msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id, path_positions_m(msg),
                       quat, others[0] if others else None)


def path_positions_m(path: Path) -> np.ndarray:
    """Positions (N, 3) in metres of a ``nav_msgs/Path`` (for consumers and tests)."""
    return np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses]).reshape(-1, 3)


def point_stamped(t_s: float, point_mm: Sequence[float], frame_id: str = PATIENT_FRAME) -> PointStamped:
    x, y, z = (float(v) * MM for v in point_mm)
    return PointStamped(header=header(t_s, frame_id), point=Point(x=x, y=y, z=z))


@dataclass(frozen=True)
class BranchLine:
    """One branch as :func:`centerline_markers` draws it: ``id``, ``points`` (K, 3) mm, ``radius`` (K,) or scalar mm."""

    id: int
    points: np.ndarray
    radius: np.ndarray | float


def branch_slices(tree) -> list[tuple[int, slice]]:
    """(branch id, slice of ``tree.all_points()``) per branch, in the tree's order (any object whose
    ``branches`` have ``id`` and ``points``): how a flat (P, 3) point array splits into branches."""
    out, start = [], 0
    for b in tree.branches:
        out.append((int(b.id), slice(start, start + len(b.points))))
        start += len(b.points)
    return out


def centerline_markers(t_s: float, branches: Iterable, frame_id: str = PATIENT_FRAME,
                       color: Sequence[float] = (0.85, 0.15, 0.15, 1.0)) -> MarkerArray:
    """``visualization_msgs/MarkerArray``: one ``LINE_STRIP`` per branch (``id`` = branch id, namespace
    ``centerlines``), points in metres; ``scale.x`` = the branch's mean diameter in metres (so RViz draws the
    lumen's width). ``branches``: objects with ``id``, ``points`` (K, 3) mm and ``radius`` (K,) mm."""
    hdr = header(t_s, frame_id)
    out = MarkerArray()
    rgba = ColorRGBA(r=float(color[0]), g=float(color[1]), b=float(color[2]), a=float(color[3]))
    for b in branches:
        m = Marker(header=hdr, ns=CENTERLINE_NS, id=int(b.id), type=Marker.LINE_STRIP, action=Marker.ADD)
        m.pose = Pose()
        m.pose.orientation.w = 1.0
        m.scale.x = 2.0 * float(np.mean(b.radius)) * MM
        m.color = rgba
        m.frame_locked = False
        m.points = [Point(x=x, y=y, z=z) for x, y, z in (np.asarray(b.points, float) * MM).tolist()]
        out.markers.append(m)
    return out


def centerline_polylines(msg: MarkerArray) -> list[tuple[int, np.ndarray, float]]:
    """The branches of a :func:`centerline_markers` message: ``(id, points (K, 3) mm, radius mm)`` per
    ``LINE_STRIP`` (its ``scale.x`` is the branch's mean diameter); other markers are ignored. ``ValueError``
    (one line) for another frame, fewer than 2 points, a non-finite point or a diameter that is not > 0."""
    out = []
    for m in msg.markers:
        if m.type != Marker.LINE_STRIP or m.action != Marker.ADD:
            continue
        if m.header.frame_id not in ('', PATIENT_FRAME):
            raise ValueError(f"centerline {m.id} is in frame {m.header.frame_id!r}, expected '{PATIENT_FRAME}'")
        pts = np.array([[q.x, q.y, q.z] for q in m.points], float).reshape(-1, 3) / MM
        if len(pts) < 2:
            raise ValueError(f'centerline {m.id} has {len(pts)} point(s), needs 2')
        if not np.all(np.isfinite(pts)):
            raise ValueError(f'centerline {m.id} contains NaN or inf')
        diameter = float(m.scale.x) / MM
        if not (math.isfinite(diameter) and diameter > 0):
            raise ValueError(f'centerline {m.id}: its diameter (scale.x) must be > 0, got {m.scale.x!r} m')
        out.append((int(m.id), pts, 0.5 * diameter))
    if not out:
        raise ValueError('the centerlines hold no LINE_STRIP')
    return out


# ------------------------------------------------------------------------------------------------ episode
def episode_status(t_s: float, episode: int, target: str, outcome: str, *, reason: str = '',
                   anatomy: str = '', extra: Mapping[str, object] | None = None) -> DiagnosticArray:
    """``navigation/episode``: a ``diagnostic_msgs/DiagnosticArray`` (stamped with sim time) holding one
    ``DiagnosticStatus`` named ``guidewire_sim: episode``; ``message`` = the outcome; ``values`` carry
    ``episode`` (index from 0), ``target``, ``outcome`` (running|success|failure|timeout), ``reason`` and any
    ``extra`` keys (as strings). Level: OK for running/success, WARN for failure/timeout."""
    if outcome not in OUTCOMES:
        raise ValueError(f'outcome must be one of {OUTCOMES}, got {outcome!r}')
    level = DiagnosticStatus.OK if outcome in ('running', 'success') else DiagnosticStatus.WARN
    values = {'episode': str(int(episode)), 'target': str(target), 'outcome': outcome, 'reason': reason}
    values.update({str(k): str(v) for k, v in (extra or {}).items()})
    status = DiagnosticStatus(level=level, name=EPISODE_STATUS_NAME, message=outcome, hardware_id=str(anatomy),
                              values=[KeyValue(key=k, value=v) for k, v in values.items()])
    return DiagnosticArray(header=header(t_s, ''), status=[status])


def episode_fields(msg: DiagnosticArray) -> dict[str, str]:
    """The key/value pairs of a ``navigation/episode`` message (for consumers and tests)."""
    for st in msg.status:
        if st.name == EPISODE_STATUS_NAME:
            return {kv.key: kv.value for kv in st.values}
    raise ValueError('not a navigation/episode message')
