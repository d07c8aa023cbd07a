"""Messages of the FBG interrogator and the introducer: ``fbg/strain`` and ``guidewire/introducer_pose``.

``fbg/strain`` (``sensor_msgs/PointCloud2``, a standard stamped type; frame ``''``: the readings are not points in
space): one point per grating, ``height`` 1, ``width`` = number of gratings, little-endian float64 fields

- ``tip_distance`` (m): the grating's centre, measured along the fibre from its distal end (the tip) backwards;
- ``shift_0`` .. ``shift_{C-1}`` (m): the Bragg wavelength shift of each core (outer cores in the fibre's core
  order, then the centre core if it has one); NaN = a peak the interrogator lost.

Gratings come ordered from the most proximal to the tip (decreasing ``tip_distance``). The interrogator knows nothing
of the wire's pose: the reconstruction takes the fibre's known proximal pose from ``guidewire/introducer_pose``
(``geometry_msgs/PoseStamped``, ``patient``): the point where the wire leaves the introducer (the insertion point)
and the wire's material frame there (columns f1, f2, tangent as a quaternion), which a real system reads off the
registered introducer and the rotation encoder. The arc length there is the ``insertion`` joint back from the tip.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import PointCloud2, PointField

from guidewire_common.ros.conversions import (
    MM,
    PATIENT_FRAME,
    header,
    quaternions_from_frames,
    rotation_from_quaternion,
)

PM = 1e-12                      # metres per picometre
TIP_FIELD = 'tip_distance'
SHIFT_PREFIX = 'shift_'
MAX_GRATINGS = 100_000
MAX_CORES = 16


class FbgMessageError(ValueError):
    """An ``fbg/strain`` or introducer message that cannot be used (the text says why)."""


def strain_cloud(t_s: float, tip_distance_mm: np.ndarray, shift_pm: np.ndarray) -> PointCloud2:
    """``fbg/strain`` of G gratings: ``tip_distance_mm`` (G,) and Bragg shifts ``shift_pm`` (G, C)."""
    d = np.asarray(tip_distance_mm, float).reshape(-1)
    s = np.asarray(shift_pm, float)
    if s.ndim != 2 or s.shape[0] != len(d):
        raise ValueError(f'shift_pm must be (G={len(d)}, C), got {s.shape}')
    names = [TIP_FIELD] + [f'{SHIFT_PREFIX}{k}' for k in range(s.shape[1])]
    fields = [PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64, count=1) for i, n in enumerate(names)]
    rows = np.column_stack([d * MM, s * PM]).astype('<f8')
    return PointCloud2(header=header(t_s, ''), height=1, width=len(d), fields=fields, is_bigendian=False,
                       point_step=8 * len(names), row_step=8 * len(names) * len(d), is_dense=False,
                       data=np.ascontiguousarray(rows).tobytes())


def parse_strain(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray]:
    """``(tip_distance_mm (G,), shift_pm (G, C))`` of an ``fbg/strain`` message; :class:`FbgMessageError` if it
    is not the layout above (field names, float64, sizes), a tip distance is not finite, or a shift is inf."""
    fields = list(msg.fields)
    names = [f.name for f in fields]
    if not names or names[0] != TIP_FIELD:
        raise FbgMessageError(f'fbg/strain fields must start with {TIP_FIELD!r}, got {names}')
    c = len(names) - 1
    if not 3 <= c <= MAX_CORES or names[1:] != [f'{SHIFT_PREFIX}{k}' for k in range(c)]:
        raise FbgMessageError(f'fbg/strain needs fields shift_0..shift_C-1 (3 <= C <= {MAX_CORES}), got {names}')
    for i, f in enumerate(fields):
        if f.datatype != PointField.FLOAT64 or f.count != 1 or f.offset != 8 * i:
            raise FbgMessageError(f'fbg/strain field {f.name!r} must be one float64 at offset {8 * i}')
    g = int(msg.width) * int(msg.height)
    if not 1 <= g <= MAX_GRATINGS:
        raise FbgMessageError(f'fbg/strain has {g} gratings (1..{MAX_GRATINGS})')
    step = 8 * (c + 1)
    if int(msg.point_step) != step or len(msg.data) != g * step:
        raise FbgMessageError(f'fbg/strain has {len(msg.data)} bytes / point_step {msg.point_step}; '
                              f'{g} gratings x {c + 1} float64 need {g * step} / {step}')
    rows = np.frombuffer(bytes(msg.data), dtype='>f8' if msg.is_bigendian else '<f8').reshape(g, c + 1)
    d, s = rows[:, 0] / MM, rows[:, 1:] / PM
    if not np.all(np.isfinite(d)):
        raise FbgMessageError('fbg/strain tip distances contain NaN or inf')
    if np.any(np.isinf(s)):
        raise FbgMessageError('fbg/strain shifts contain inf (NaN marks a lost peak; inf is not a reading)')
    return d.astype(float), s.astype(float)


def introducer_pose(t_s: float, position_mm: np.ndarray, frame: np.ndarray) -> PoseStamped:
    """``guidewire/introducer_pose``: the insertion point (mm -> m) and the wire's frame (3, 3) there."""
    msg = PoseStamped(header=header(t_s, PATIENT_FRAME))
    p = np.asarray(position_mm, float) * MM
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    qx, qy, qz, qw = quaternions_from_frames(np.asarray(frame, float)).tolist()
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    return msg


def parse_introducer(msg: PoseStamped) -> tuple[np.ndarray, np.ndarray]:
    """``(position_mm (3,), frame (3, 3))`` of a ``guidewire/introducer_pose`` message."""
    if msg.header.frame_id not in ('', PATIENT_FRAME):
        raise FbgMessageError(f"introducer pose is in frame {msg.header.frame_id!r}, expected '{PATIENT_FRAME}'")
    p, o = msg.pose.position, msg.pose.orientation
    pos = np.array([p.x, p.y, p.z], float) / MM
    q = np.array([o.x, o.y, o.z, o.w], float)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q))):
        raise FbgMessageError('introducer pose contains NaN or inf')
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise FbgMessageError(f'introducer orientation is not a unit quaternion (|q| = {n:.4f})')
    return pos, rotation_from_quaternion(q / n)
