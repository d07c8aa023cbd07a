"""The numpy ``nav_msgs/Path`` codec against rclpy's own serializer (guidewire_common.ros.path_cdr)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from guidewire_common.ros import conversions as conv
from guidewire_common.ros.path_cdr import PathCdrError, decode_path, encode_path


def _rclpy_path(t_s: float, frame_id: str, pos: np.ndarray, quat: np.ndarray, pose_frames=None) -> Path:
    msg = Path(header=conv.header(t_s, frame_id))
    for i in range(len(pos)):
        ps = conv.PoseStamped(header=conv.header(t_s, frame_id if pose_frames is None else pose_frames[i]))
        p, o = ps.pose.position, ps.pose.orientation
        p.x, p.y, p.z = (float(v) for v in pos[i])
        o.x, o.y, o.z, o.w = (float(v) for v in quat[i])
        msg.poses.append(ps)
    return msg


FRAME_IDS = ['', 'a', 'ab', 'abc', 'abcd', 'abcde', 'patient', 'abcdefgh', 'x' * 13, 'pätient']


@pytest.mark.parametrize('n', [0, 1, 2, 3, 57, 300])
@pytest.mark.parametrize('frame_id', FRAME_IDS)
def test_encoding_is_the_message_rclpy_serializes(n, frame_id):
    rng = np.random.default_rng(n)
    pos, quat = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    ref_msg = _rclpy_path(12.345678901, frame_id, pos, quat)
    stamp = ref_msg.header.stamp
    data = encode_path(stamp.sec, stamp.nanosec, frame_id, pos, quat)
    ref = serialize_message(ref_msg)
    # the padding bytes of rclpy's serializer are not zeroed, so compare lengths and the message they carry
    assert len(data) == len(ref)
    assert deserialize_message(data, Path) == ref_msg
    d = decode_path(ref)
    assert (d.sec, d.nanosec, d.frame_id, d.other_pose_frame_id) == (stamp.sec, stamp.nanosec, frame_id, None)
    np.testing.assert_array_equal(d.positions_m, pos.reshape(-1, 3))
    np.testing.assert_array_equal(d.quaternions_xyzw, quat.reshape(-1, 4))


def test_shape_path_bytes_is_shape_path_serialized():
    rng = np.random.default_rng(1)
    positions = rng.normal(size=(41, 3)) * 50.0
    frames = np.linalg.qr(rng.normal(size=(40, 3, 3)))[0]
    for first in (0, 7, 40):
        data = conv.shape_path_bytes(3.21, positions, frames, first)
        assert deserialize_message(data, Path) == conv.shape_path(3.21, positions, frames, first)


def test_poses_with_other_frame_ids_decode_through_rclpy():
    pos, quat = np.arange(9.0).reshape(3, 3), np.ones((3, 4))
    for frames in (['patient', 'patient', 'camera'], ['patient', 'xyzabcd', 'patient'], ['b', 'b', 'b']):
        data = serialize_message(_rclpy_path(1.0, 'patient', pos, quat, frames))
        if len({len(f) for f in frames}) > 1 or len(set(frames)) > 1:
            with pytest.raises(PathCdrError):
                decode_path(data)
        d = conv.decode_shape_path(data)
        np.testing.assert_array_equal(d.positions_m, pos)
        others = sorted(set(frames) - {'patient'})
        assert d.other_pose_frame_id == (others[0] if others else None)


def test_truncated_and_big_endian_messages_raise():
    data = conv.shape_path_bytes(1.0, np.zeros((5, 3)), np.tile(np.eye(3), (4, 1, 1)))
    for cut in range(len(data)):
        with pytest.raises(ValueError):
            conv.decode_shape_path(data[:cut])
    with pytest.raises(PathCdrError, match='little-endian'):
        decode_path(b'\x00\x00' + data[2:])
    huge_count = bytearray(data)
    huge_count[4 + 8 + 4 + 8:4 + 8 + 4 + 8 + 4] = (10 ** 9).to_bytes(4, 'little')
    with pytest.raises(ValueError):
        conv.decode_shape_path(bytes(huge_count))


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes_decode_as_rclpy_does_or_raise_value_error(data):
    try:
        ref = deserialize_message(data, Path)
    except Exception:       # noqa: BLE001 - rclpy raises several kinds on garbage
        ref = None
    try:
        d = conv.decode_shape_path(data)
    except ValueError:
        return
    assert ref is not None, 'decoded bytes that rclpy rejects'
    assert len(d.positions_m) == len(ref.poses)
    np.testing.assert_array_equal(d.positions_m, conv.path_positions_m(ref))


@settings(max_examples=100, deadline=None)
@given(n=st.integers(0, 40), frame_id=st.text(max_size=12).filter(lambda s: '\x00' not in s),
       sec=st.integers(0, 2 ** 31 - 1), nanosec=st.integers(0, 999_999_999))
def test_round_trip(n, frame_id, sec, nanosec):
    rng = np.random.default_rng(n)
    pos, quat = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    d = decode_path(encode_path(sec, nanosec, frame_id, pos, quat))
    assert (d.sec, d.nanosec, d.frame_id) == (sec, nanosec, frame_id)
    np.testing.assert_array_equal(d.positions_m, pos.reshape(-1, 3))
    np.testing.assert_array_equal(d.quaternions_xyzw, quat.reshape(-1, 4))
