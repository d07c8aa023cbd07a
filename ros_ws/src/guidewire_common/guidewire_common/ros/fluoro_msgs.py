"""Messages of the C-arm: ``fluoro/image``, ``fluoro/camera_info``, ``fluoro/extrinsics`` (no node: unit-testable).

- ``fluoro/image`` (``sensor_msgs/Image``, frame ``fluoro_optical``): the frame's line integrals of attenuation
  (dimensionless ``-ln(I / I0)``), row-major, ``height x width`` as the C-arm's detector. Encoding ``32FC1``
  (the float32 values, exact) or ``mono16`` (``round(value / MONO16_LINE_INTEGRAL_PER_COUNT)``, saturating at
  65535: 1/4096 per count, so line integrals up to 16 are represented to 2.4e-4). ``data`` is filled from bytes.
- ``fluoro/camera_info`` (``sensor_msgs/CameraInfo``): ``k`` the intrinsics in pixels (OpenCV convention, the
  centre of the top-left pixel at (0, 0)), ``p = [K | 0]``, no distortion.
- ``fluoro/extrinsics`` (``geometry_msgs/TransformStamped``): the pose of ``fluoro_optical`` in ``patient``
  (translation = the X-ray source in metres, rotation = the camera axes), so ``x_cam = R^T (x_patient - source)``.
  With ``k`` it gives the projection ``P = K [R | t]`` in millimetres that the motion network was trained with.
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, Image

from guidewire_common.ros.conversions import MM, PATIENT_FRAME, header, rotation_from_quaternion

OPTICAL_FRAME = 'fluoro_optical'
ENCODINGS = ('32FC1', 'mono16')
MONO16_LINE_INTEGRAL_PER_COUNT = 1.0 / 4096.0
#: a frame larger than this (either side) is refused as malformed
MAX_SIDE_PX = 4096


class FluoroMessageError(ValueError):
    """A C-arm message that cannot be used (the text says why)."""


# ------------------------------------------------------------------------------------------------ image
def image_msg(t_s: float, image: np.ndarray, encoding: str = '32FC1', frame_id: str = OPTICAL_FRAME) -> Image:
    """``sensor_msgs/Image`` of an (H, W) frame of line integrals."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f'image must be (H, W), got shape {img.shape}')
    msg = Image(header=header(t_s, frame_id), height=int(img.shape[0]), width=int(img.shape[1]),
                encoding=encoding, is_bigendian=0)
    if encoding == '32FC1':
        payload = np.ascontiguousarray(img, dtype='<f4')
        msg.step = 4 * msg.width
    elif encoding == 'mono16':
        counts = np.clip(np.rint(img / MONO16_LINE_INTEGRAL_PER_COUNT), 0, 65535)
        payload = np.ascontiguousarray(counts, dtype='<u2')
        msg.step = 2 * msg.width
    else:
        raise ValueError(f'encoding must be one of {ENCODINGS}, got {encoding!r}')
    msg.data = payload.tobytes()
    return msg


def image_array(msg: Image) -> np.ndarray:
    """(H, W) float32 line integrals of a ``fluoro/image`` message; :class:`FluoroMessageError` if malformed."""
    h, w, enc = int(msg.height), int(msg.width), str(msg.encoding)
    if enc not in ENCODINGS:
        raise FluoroMessageError(f'image encoding {enc!r} is not one of {ENCODINGS}')
    if not (1 <= h <= MAX_SIDE_PX and 1 <= w <= MAX_SIDE_PX):
        raise FluoroMessageError(f'image size {w}x{h} outside 1..{MAX_SIDE_PX}')
    itemsize = 4 if enc == '32FC1' else 2
    if int(msg.step) != itemsize * w:
        raise FluoroMessageError(f'image step {msg.step} != {itemsize} x width {w} (padded rows are not supported)')
    data = msg.data
    if len(data) != h * w * itemsize:
        raise FluoroMessageError(f'image has {len(data)} bytes, {h}x{w} {enc} needs {h * w * itemsize}')
    order = '>' if msg.is_bigendian else '<'
    raw = np.frombuffer(bytes(data), dtype=np.dtype(order + ('f4' if enc == '32FC1' else 'u2'))).reshape(h, w)
    img = raw.astype(np.float32) if enc == '32FC1' else raw.astype(np.float32) * MONO16_LINE_INTEGRAL_PER_COUNT
    if not np.all(np.isfinite(img)):
        raise FluoroMessageError('image contains NaN or inf')
    return img


# ------------------------------------------------------------------------------------------------ geometry
def camera_info_msg(t_s: float, K: np.ndarray, width: int, height: int, frame_id: str = OPTICAL_FRAME) -> CameraInfo:
    """``sensor_msgs/CameraInfo`` (plumb bob, no distortion) of intrinsics ``K`` (3, 3) in pixels."""
    K = np.asarray(K, float)
    msg = CameraInfo(header=header(t_s, frame_id), width=int(width), height=int(height), distortion_model='plumb_bob')
    msg.d = [0.0] * 5
    msg.k = K.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    msg.p = np.hstack([K, np.zeros((3, 1))]).reshape(-1).tolist()
    return msg


def extrinsics_msg(t_s: float, source_mm: np.ndarray, camera_axes: np.ndarray) -> TransformStamped:
    """``geometry_msgs/TransformStamped`` ``patient`` -> ``fluoro_optical``: the source position (m) and the
    camera axes (3, 3; columns x, y, z in the patient frame) as a quaternion."""
    from guidewire_common.ros.conversions import quaternions_from_frames
    msg = TransformStamped(header=header(t_s, PATIENT_FRAME), child_frame_id=OPTICAL_FRAME)
    x, y, z = (float(v) * MM for v in np.asarray(source_mm, float))
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = x, y, z
    qx, qy, qz, qw = quaternions_from_frames(np.asarray(camera_axes, float)).tolist()
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = qx, qy, qz, qw
    return msg


def intrinsics(msg: CameraInfo) -> tuple[np.ndarray, int, int]:
    """``(K (3, 3), width, height)`` of a ``fluoro/camera_info`` message; :class:`FluoroMessageError` if malformed."""
    k = np.asarray(msg.k, float)
    if k.shape != (9,) or not np.all(np.isfinite(k)):
        raise FluoroMessageError('camera_info.k must hold 9 finite numbers')
    K = k.reshape(3, 3)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and abs(K[2, 2] - 1.0) < 1e-9 and K[2, 0] == 0 and K[2, 1] == 0):
        raise FluoroMessageError('camera_info.k is not a pinhole intrinsic matrix')
    w, h = int(msg.width), int(msg.height)
    if not (1 <= w <= MAX_SIDE_PX and 1 <= h <= MAX_SIDE_PX):
        raise FluoroMessageError(f'camera_info size {w}x{h} outside 1..{MAX_SIDE_PX}')
    return K, w, h


def extrinsic_rt(msg: TransformStamped) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` in mm with ``x_cam = R x_patient + t`` from a ``fluoro/extrinsics`` message."""
    if msg.header.frame_id not in ('', PATIENT_FRAME) or msg.child_frame_id not in ('', OPTICAL_FRAME):
        raise FluoroMessageError(f'extrinsics {msg.header.frame_id!r} -> {msg.child_frame_id!r}, expected '
                                 f'{PATIENT_FRAME!r} -> {OPTICAL_FRAME!r}')
    tr, q = msg.transform.translation, msg.transform.rotation
    src = np.array([tr.x, tr.y, tr.z], float) / MM
    quat = np.array([q.x, q.y, q.z, q.w], float)
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(quat))):
        raise FluoroMessageError('extrinsics contain NaN or inf')
    norm = float(np.linalg.norm(quat))
    if not math.isclose(norm, 1.0, abs_tol=1e-3):
        raise FluoroMessageError(f'extrinsics rotation is not a unit quaternion (|q| = {norm:.4f})')
    axes = rotation_from_quaternion(quat / norm)
    R = axes.T
    return R, -R @ src


def projection(K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``P = K [R | t]`` (3, 4), mm."""
    return np.asarray(K, float) @ np.hstack([np.asarray(R, float), np.asarray(t, float).reshape(3, 1)])
