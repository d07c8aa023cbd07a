"""Messages in and out of ``nav_policy_node`` (SI on the wire, mm inside), without a node: unit-testable.

Inputs: ``guidewire/tip_shape`` (``nav_msgs/Path``), ``vessels/centerlines`` (``visualization_msgs/MarkerArray``,
one ``LINE_STRIP`` per branch, ``id`` = branch id), ``navigation/target`` (``geometry_msgs/PointStamped``),
``/joint_states`` (``sensor_msgs/JointState``). Output: ``guidewire_controller/commands``
(``std_msgs/Float64MultiArray`` ``[insertion m/s, rotation rad/s]``). Frame of everything geometric: ``patient``.
Every parser raises :class:`InputError` (a ``ValueError``) with a one-line reason on a malformed message.
"""
from __future__ import annotations

import math

import numpy as np
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

from guidewire_common.ros.conversions import (
    MM,
    PATIENT_FRAME,
    decode_shape_path,
    input_stamp_parts_s,
    input_stamp_s,
    path_positions_m,
)


class InputError(ValueError):
    """A message the controller cannot use (the text says why)."""


def _check_frame(frame_id: str, what: str) -> None:
    if frame_id not in ('', PATIENT_FRAME):
        raise InputError(f"{what} is in frame {frame_id!r}, expected '{PATIENT_FRAME}' (no tf here)")


def stamp_s(msg) -> float:
    """The header stamp in seconds; :class:`InputError` for a stamp the graph cannot use (negative, too large)."""
    try:
        return input_stamp_s(msg.header.stamp)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def shape_mm(msg) -> np.ndarray:
    """``nav_msgs/Path`` -> wire positions (K, 3) mm, proximal -> distal."""
    _check_frame(msg.header.frame_id, 'tip shape')
    if not msg.poses:
        raise InputError('tip shape has no poses')
    return _finite_shape(path_positions_m(msg) / MM)


def shape_from_cdr(data: bytes) -> tuple[float, np.ndarray]:
    """A serialized ``nav_msgs/Path`` (a ``raw=True`` subscription's message) -> ``(stamp s, positions (K, 3)
    mm)``, decoded with numpy (:func:`guidewire_common.ros.conversions.decode_shape_path`); the checks of
    :func:`shape_mm` and :func:`stamp_s`."""
    try:
        path = decode_shape_path(data)
    except ValueError as exc:
        raise InputError(f'tip shape is not a nav_msgs/Path: {exc}') from exc
    _check_frame(path.frame_id, 'tip shape')
    if not len(path.positions_m):
        raise InputError('tip shape has no poses')
    try:
        t = input_stamp_parts_s(path.sec, path.nanosec)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    return t, _finite_shape(path.positions_m / MM)


def _finite_shape(p: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(p)):
        raise InputError('tip shape contains NaN or inf')
    return p


def centerline_points_mm(msg, tree) -> np.ndarray:
    """``visualization_msgs/MarkerArray`` -> centerline points (P, 3) mm in ``tree.all_points()`` order.

    Every branch of ``tree`` must come as one ``LINE_STRIP`` (``id`` = branch id) with the branch's number of
    points (the anatomy's topology is fixed; only the points move). Markers of other types are ignored."""
    strips = {}
    for m in msg.markers:
        if m.type != Marker.LINE_STRIP or m.action != Marker.ADD:
            continue
        _check_frame(m.header.frame_id, f'centerline {m.id}')
        strips[int(m.id)] = m
    out = []
    for b in tree.branches:
        m = strips.get(int(b.id))
        if m is None:
            raise InputError(f'centerlines lack branch {b.id} (got ids {sorted(strips)})')
        if len(m.points) != len(b.points):
            raise InputError(f'centerline of branch {b.id} has {len(m.points)} points, the anatomy {len(b.points)}')
        out.append(np.array([[p.x, p.y, p.z] for p in m.points], float))
    pts = np.concatenate(out) / MM
    if not np.all(np.isfinite(pts)):
        raise InputError('centerlines contain NaN or inf')
    return pts


def point_mm(msg) -> np.ndarray:
    """``geometry_msgs/PointStamped`` -> (3,) mm."""
    _check_frame(msg.header.frame_id, 'target')
    p = np.array([msg.point.x, msg.point.y, msg.point.z], float) / MM
    if not np.all(np.isfinite(p)):
        raise InputError('target point contains NaN or inf')
    return p


def insertion_mm(msg) -> float:
    """``sensor_msgs/JointState`` -> the ``insertion`` joint's position (mm)."""
    names = list(msg.name)
    if 'insertion' not in names:
        raise InputError(f"joint state has no 'insertion' joint (joints {names})")
    i = names.index('insertion')
    if i >= len(msg.position):
        raise InputError('joint state has fewer positions than names')
    v = float(msg.position[i]) / MM
    if not math.isfinite(v):
        raise InputError('insertion position is NaN or inf')
    return v


def command(insertion_mm_s: float, rotation_rad_s: float) -> Float64MultiArray:
    """``[insertion m/s, rotation rad/s]`` (the ros2_control forward-velocity-controller convention)."""
    v, w = float(insertion_mm_s) * MM, float(rotation_rad_s)
    if not (math.isfinite(v) and math.isfinite(w)):
        raise ValueError(f'non-finite command [{insertion_mm_s} mm/s, {rotation_rad_s} rad/s]')
    return Float64MultiArray(data=[v, w])
