"""``nav_msgs/Path`` straight to and from its serialized form (little-endian CDR, as rmw_fastrtps and rosbag2
carry it), with numpy instead of one Python message object per pose.

Why: a wire shape is a Path of 100-500 ``PoseStamped`` and travels at 100 Hz on ``guidewire/shape_truth`` and
``guidewire/tip_shape``. Building those objects (and converting them to C and back) cost a third of the CPU of
``fbg_shape_node`` and ``nav_policy_node`` on the 2-core reference machine; encoding the bytes with numpy costs a
few tens of microseconds. ``rclpy`` publishes ``bytes`` as a serialized message (``Publisher.publish``) and hands
them to a ``raw=True`` subscription unchanged, so nothing else in the graph sees a difference: the bytes are
those of ``rclpy.serialization.serialize_message`` (the tests compare them).

Layout (XCDR1, alignment counted from the byte after the 4-byte encapsulation header)::

    Header  int32 sec, uint32 nanosec, string frame_id (uint32 length incl. NUL, bytes, NUL)
    uint32  number of poses
    per pose: Header (as above, aligned to 4), then 7 float64 (position x y z, orientation x y z w) aligned to 8

:func:`decode_path` is strict: every length is checked against the buffer, so a truncated or malformed message
raises :class:`PathCdrError` (a ``ValueError``) instead of reading garbage; a Path whose poses do not all share
the first pose's frame id length is decoded by rclpy instead (``fallback``), so any valid message decodes.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

ENCAPSULATION_LE = b'\x00\x01\x00\x00'     # CDR, little endian
_HEADER_LEN = 4
_POSE_DOUBLES = 7


class PathCdrError(ValueError):
    """A serialized ``nav_msgs/Path`` that is not one (truncated, impossible lengths, big-endian)."""


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) // n * n


def _string(frame_id: str) -> bytes:
    raw = frame_id.encode('utf-8')
    return struct.pack('<I', len(raw) + 1) + raw + b'\x00'


def _pose_layout(start: int, frame_len: int) -> tuple[int, int]:
    """(offset of the 7 doubles, end) of one PoseStamped starting at ``start`` (payload offset) whose frame id
    takes ``frame_len`` bytes with its NUL."""
    pos = _align(start, 4) + 8 + 4 + frame_len
    doubles = _align(pos, 8)
    return doubles, doubles + 8 * _POSE_DOUBLES


def encode_path(sec: int, nanosec: int, frame_id: str, positions_m: np.ndarray, quaternions_xyzw: np.ndarray,
                pose_frame_id: str | None = None) -> bytes:
    """Serialized ``nav_msgs/Path``: header (``sec``, ``nanosec``, ``frame_id``) and one pose per row of
    ``positions_m`` (N, 3) m and ``quaternions_xyzw`` (N, 4); every pose's header is the Path's stamp and
    ``pose_frame_id`` (default: ``frame_id``), as :func:`guidewire_common.ros.conversions.shape_path` builds it."""
    pos = np.asarray(positions_m, dtype='<f8').reshape(-1, 3)
    quat = np.asarray(quaternions_xyzw, dtype='<f8').reshape(-1, 4)
    if len(pos) != len(quat):
        raise ValueError(f'{len(pos)} positions but {len(quat)} orientations')
    n = len(pos)
    head = struct.pack('<iI', int(sec), int(nanosec)) + _string(frame_id)
    head += b'\x00' * (_align(len(head), 4) - len(head)) + struct.pack('<I', n)
    if n == 0:
        return ENCAPSULATION_LE + head
    stamp_and_frame = struct.pack('<iI', int(sec), int(nanosec)) + _string(
        frame_id if pose_frame_id is None else pose_frame_id)
    flen = len(stamp_and_frame) - 8 - 4
    first = _align(len(head), 4)
    d0, end0 = _pose_layout(first, flen)
    # every pose after the first starts 8-aligned (the doubles end there), so they share one stride
    d1, end1 = _pose_layout(end0, flen)
    stride = end1 - end0
    total = end0 + (n - 1) * stride
    buf = np.zeros(total, dtype=np.uint8)
    buf[:len(head)] = np.frombuffer(head, np.uint8)
    record = np.frombuffer(stamp_and_frame, np.uint8)
    buf[first:first + len(record)] = record
    values = np.concatenate([pos, quat], axis=1).view(np.uint8).reshape(n, 8 * _POSE_DOUBLES)
    buf[d0:end0] = values[0]
    if n > 1:
        rows = buf[end0:].reshape(n - 1, stride)
        rows[:, :len(record)] = record
        rows[:, d1 - end0:] = values[1:]
    return ENCAPSULATION_LE + buf.tobytes()


@dataclass(frozen=True)
class DecodedPath:
    """A decoded Path: stamp, the Path's frame id, every pose's frame id that differs from it (None: all equal),
    positions (N, 3) m and orientations (N, 4) xyzw."""

    sec: int
    nanosec: int
    frame_id: str
    positions_m: np.ndarray
    quaternions_xyzw: np.ndarray
    other_pose_frame_id: str | None = None


def _read_string(data: bytes, pos: int) -> tuple[str, int]:
    pos = _align(pos, 4)
    if pos + 4 > len(data):
        raise PathCdrError('serialized Path ends inside a string length')
    (length,) = struct.unpack_from('<I', data, pos)
    pos += 4
    if length < 1 or pos + length > len(data):
        raise PathCdrError(f'serialized Path has a string of {length} bytes beyond its end')
    raw = bytes(data[pos:pos + length - 1])
    try:
        return raw.decode('utf-8'), pos + length
    except UnicodeDecodeError as exc:
        raise PathCdrError(f'serialized Path has a frame id that is not UTF-8: {exc}') from None


def decode_path(data: bytes, fallback=None) -> DecodedPath:
    """Decode the serialized ``nav_msgs/Path`` ``data`` (what a ``raw=True`` subscription receives).

    ``fallback``: ``data -> DecodedPath`` (decoding with rclpy), used when the poses' frame ids differ (a valid
    message this fast path does not stride over); without it such a message raises :class:`PathCdrError`."""
    payload = memoryview(data)[_HEADER_LEN:]          # a view: the doubles are read in place
    if len(data) < _HEADER_LEN + 12:
        raise PathCdrError(f'serialized Path of {len(data)} bytes is too short')
    if bytes(data[:2]) != ENCAPSULATION_LE[:2]:
        raise PathCdrError(f'serialized Path is not little-endian CDR (encapsulation {bytes(data[:4])!r})')
    sec, nanosec = struct.unpack_from('<iI', payload, 0)
    frame_id, pos = _read_string(payload, 8)
    pos = _align(pos, 4)
    if pos + 4 > len(payload):
        raise PathCdrError('serialized Path ends before its pose count')
    (n,) = struct.unpack_from('<I', payload, pos)
    pos += 4
    if n == 0:
        return DecodedPath(sec, nanosec, frame_id, np.zeros((0, 3)), np.zeros((0, 4)))
    first = _align(pos, 4)
    if first + 12 > len(payload):
        raise PathCdrError('serialized Path ends inside its first pose')
    pose_frame, after = _read_string(payload, first + 8)
    flen = after - (first + 12)
    d0, end0 = _pose_layout(first, flen)
    d1, end1 = _pose_layout(end0, flen)
    stride = end1 - end0
    if n > (len(payload) - end0) // stride + 1:
        raise PathCdrError(f'serialized Path claims {n} poses but holds at most '
                           f'{(len(payload) - end0) // stride + 1}')
    if end0 + (n - 1) * stride != len(payload):
        return _fallback(data, fallback, 'its poses differ in frame id length or it has trailing bytes')
    buf = np.frombuffer(payload, dtype=np.uint8)
    values = np.empty((n, _POSE_DOUBLES))
    values[0] = buf[d0:end0].view('<f8')
    if n > 1:
        rows = buf[end0:].reshape(n - 1, stride)
        values[1:] = np.ascontiguousarray(rows[:, d1 - end0:]).view('<f8').reshape(n - 1, _POSE_DOUBLES)
        # equal lengths need not mean equal names: compare every pose's frame id bytes with the first's
        ref = buf[first + 8:first + 12 + flen]
        if not np.array_equal(rows[:, 8:12 + flen], np.broadcast_to(ref, (n - 1, len(ref)))):
            return _fallback(data, fallback, 'its poses have different frame ids')
    other = None if pose_frame == frame_id else pose_frame
    return DecodedPath(sec, nanosec, frame_id, values[:, :3].copy(), values[:, 3:].copy(), other)


def _fallback(data: bytes, fallback, why: str) -> DecodedPath:
    if fallback is None:
        raise PathCdrError(f'serialized Path cannot be strided: {why}')
    return fallback(data)
