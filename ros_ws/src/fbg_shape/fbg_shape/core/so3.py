"""Batched rotation helpers (numpy): skew matrices, the exponential map (Rodrigues) and its inverse."""
from __future__ import annotations

import numpy as np

#: below this angle (rad) the series forms of the Rodrigues coefficients are used
_SMALL_ANGLE = 1e-4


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
    small = th < _SMALL_ANGLE
    ths = np.where(small, 1.0, th)
    th2 = th * th
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    k = hat(v)
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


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
