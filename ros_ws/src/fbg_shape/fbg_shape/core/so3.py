"""Batched rotation helpers (numpy): skew matrices, the exponential map (Rodrigues) and its inverse."""
from __future__ import annotations

import numpy as np

#: below this angle (rad) the series forms of the Rodrigues coefficients are used
SMALL_ANGLE = 1e-4


def hat(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) skew matrices [v]x of vectors (N, 3), so that [v]x w = v x w."""
    v = np.asarray(v, float)
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1),
                     np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def exp_map(v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations exp([v]x) of rotation vectors (N, 3) (Rodrigues' formula)."""
    v = np.asarray(v, float)
    th = np.linalg.norm(v, axis=1)
    small = th < SMALL_ANGLE
    ths = np.where(small, 1.0, th)
    th2 = th * th
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    k = hat(v)
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


def exp_map_tangent(v: np.ndarray) -> np.ndarray:
    """(N, 3) third columns exp([v]x) e3 of the rotations of rotation vectors (N, 3) (Rodrigues, only the column
    the tangent needs: e3 + a v x e3 + b v x (v x e3))."""
    v = np.asarray(v, float)
    th2 = (v * v).sum(1)
    th = np.sqrt(th2)
    small = th < SMALL_ANGLE
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return np.column_stack([a * y + b * x * z, -a * x + b * y * z, 1.0 + b * (z * z - th2)])


def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross`` of (..., 3) arrays (broadcast), without its axis handling: several times faster on the
    small arrays of one reconstruction."""
    u1, u2, u3 = u[..., 0], u[..., 1], u[..., 2]
    v1, v2, v3 = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([u2 * v3 - u3 * v2, u3 * v1 - u1 * v3, u1 * v2 - u2 * v1], axis=-1)


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (w, x, y, z) of rotation vectors (N, 3)."""
    v = np.asarray(v, float)
    th = np.sqrt((v * v).sum(1))
    half = 0.5 * th
    small = th < SMALL_ANGLE
    s = np.where(small, 0.5 - th * th / 48.0, np.sin(half) / np.where(small, 1.0, th))
    return np.column_stack([np.cos(half), s[:, None] * v])


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, 4) Hamilton products p q (the rotation of p, then of q in p's frame: R(pq) = R(p) R(q))."""
    pw, px, py, pz = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack([pw * qw - px * qx - py * qy - pz * qz,
                            pw * qx + px * qw + py * qz - pz * qy,
                            pw * qy - px * qz + py * qw + pz * qx,
                            pw * qz + px * qy - py * qx + pz * qw])


def quat_prefix_products(q: np.ndarray) -> np.ndarray:
    """(N, 4) inclusive prefix products q0 q1 ... qk (a log-depth Hillis-Steele scan), renormalised."""
    out = np.array(q, float, copy=True)
    d = 1
    while d < len(out):
        out[d:] = quat_multiply(out[:-d], out[d:])
        d *= 2
    return out / np.sqrt((out * out).sum(1))[:, None]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of unit quaternions (N, 4)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)], 1)


def log_map(rot: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors of rotations (N, 3, 3) with angles below pi."""
    rot = np.asarray(rot, float)
    v = 0.5 * np.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], 1)
    s = np.linalg.norm(v, axis=1)
    c = 0.5 * (np.trace(rot, axis1=1, axis2=2) - 1.0)
    ang = np.arctan2(s, c)
    scale = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0)
    return v * scale[:, None]


def angle_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angles (rad) between vectors (..., 3), robust near 0 and pi (atan2 of cross and dot)."""
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))
