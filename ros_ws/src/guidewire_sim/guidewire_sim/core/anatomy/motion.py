"""Anatomy motion: the interface the physics uses every control step, and displacement-field tools.

Paper II-A.3 (continuous shape variation during training), III-A (beating heart, Fig. 6) and III-B
(breathing liver). Millimetres, seconds, ``patient`` frame.

Two kinds of motion share one interface, :class:`TreeMotion`:

* motions that produce the tree's centerline points directly (:class:`StaticMotion`, and the procedural
  :class:`guidewire_sim.core.anatomy.procedural.ShapeVariation`);
* displacement fields ``u(x, t)`` (``x`` (N, 3) mm -> (N, 3) mm, smooth in space and time, applicable to any
  point set: centerlines, mesh vertices, CT voxels), wrapped as a tree motion by :class:`FieldMotion`.

The fields of :mod:`guidewire_sim.core.anatomy.motion_models` are *separable*: ``u(x, t) = sum_k w_k(t) U_k(x)``
(:class:`SeparableField`). :class:`FieldMotion` evaluates the spatial modes ``U_k`` once on the rest tree, so
``points_at`` is one (K,) x (K, 3P) product (a few microseconds) however costly the spatial part is.
"""
from __future__ import annotations

import logging
import math
from typing import Protocol, runtime_checkable

import numpy as np

from guidewire_sim.core.anatomy.tree import VesselTree

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------------- interfaces
@runtime_checkable
class TreeMotion(Protocol):
    """Moving vessel tree sampled by the simulator every control step (0.01 s)."""

    tree: VesselTree              #: rest (preoperative) tree
    max_displacement_mm: float    #: bound on |points_at(t) - tree.all_points()| over all t and points

    def points_at(self, t_s: float) -> np.ndarray:
        """(P, 3) current centerline points, same order as ``tree.all_points()``."""
        ...

    def tree_at(self, t_s: float) -> VesselTree:
        """``tree.with_points(points_at(t_s))``."""
        ...


@runtime_checkable
class DisplacementField(Protocol):
    """``u(x, t)``: (N, 3) mm points, time s -> (N, 3) mm displacement (vectorised over large N)."""

    max_displacement_mm: float    #: bound on |u(x, t)| over all x and t

    def displacement(self, points: np.ndarray, t_s: float) -> np.ndarray:
        ...


class MotionBase:
    """Shared ``tree_at`` of the tree motions."""

    tree: VesselTree
    max_displacement_mm: float

    def points_at(self, t_s: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def tree_at(self, t_s: float) -> VesselTree:
        return self.tree.with_points(self.points_at(t_s))


class StaticMotion(MotionBase):
    """No motion: ``points_at(t)`` is always the rest tree's points."""

    def __init__(self, tree: VesselTree) -> None:
        self.tree = tree
        self.max_displacement_mm = 0.0
        self._points = tree.all_points().copy()
        self._points.setflags(write=False)

    def points_at(self, t_s: float) -> np.ndarray:
        return self._points.copy()

    def tree_at(self, t_s: float) -> VesselTree:
        return self.tree


class SeparableField:
    """Base of fields ``u(x, t) = sum_k w_k(t) U_k(x)``; subclasses define :meth:`modes` and :meth:`weights`.

    ``weight_bounds`` (K,) must bound ``|w_k(t)|`` over all t (used for :attr:`max_displacement_mm` bounds).
    """

    max_displacement_mm: float = 0.0

    def modes(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """(N, 3) mm -> (K, N, 3) mm spatial modes ``U_k``."""
        raise NotImplementedError

    def weights(self, t_s: float) -> np.ndarray:  # pragma: no cover - abstract
        """(K,) time coefficients ``w_k(t)``."""
        raise NotImplementedError

    @property
    def weight_bounds(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def displacement(self, points: np.ndarray, t_s: float) -> np.ndarray:
        """(N, 3) mm -> (N, 3) mm displacement at time ``t_s``."""
        pts = np.asarray(points, float).reshape(-1, 3)
        return np.einsum('k,knj->nj', self.weights(t_s), self.modes(pts))

    def bound_on(self, points: np.ndarray) -> float:
        """Bound on |u(x, t)| over the given points and all t: ``max_x sum_k sup|w_k| |U_k(x)|``."""
        m = np.linalg.norm(self.modes(np.asarray(points, float).reshape(-1, 3)), axis=2)  # (K, N)
        return float(np.max(np.asarray(self.weight_bounds) @ m)) if m.size else 0.0


class FieldMotion(MotionBase):
    """A displacement field applied to a rest tree's centerline points (a :class:`TreeMotion`).

    For a :class:`SeparableField` the spatial modes are evaluated once here and ``points_at`` costs one small
    matrix product; any other field is evaluated on the points at every call.
    ``max_displacement_mm`` is the bound over this tree's points (tighter than the field's global bound).
    """

    def __init__(self, tree: VesselTree, field: DisplacementField) -> None:
        self.tree = tree
        self.field = field
        rest = tree.all_points()
        self._rest = rest.reshape(-1).copy()
        self._shape = rest.shape
        if isinstance(field, SeparableField):
            modes = field.modes(rest)                           # (K, P, 3)
            self._modes = modes.reshape(len(modes), -1).copy()  # (K, 3P)
            self._weights = field.weights
            self.max_displacement_mm = field.bound_on(rest)
        else:
            self._modes = None
            self.max_displacement_mm = float(field.max_displacement_mm)

    def points_at(self, t_s: float) -> np.ndarray:
        if self._modes is None:
            rest = self._rest.reshape(self._shape)
            return rest + self.field.displacement(rest, t_s)
        return (self._rest + self._weights(t_s) @ self._modes).reshape(self._shape)


# ------------------------------------------------------------------------------------------------ waveforms
def smoothstep(x: np.ndarray | float) -> np.ndarray:
    """C1 step 3x^2 - 2x^3 on [0, 1] (clamped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def smootherstep(x: np.ndarray | float) -> np.ndarray:
    """C2 step 6x^5 - 15x^4 + 10x^3 on [0, 1] (clamped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


def cardiac_waveform(phase: np.ndarray | float, systole_fraction: float = 0.35) -> np.ndarray | float:
    """Contraction level in [0, 1] at cycle phase (fraction of the period, any real; periodic).

    0 at end-diastole (phase 0), 1 at end-systole (phase ``systole_fraction``): half-cosine up during systole,
    slower half-cosine down during diastole. C1 (zero slope at both joins), not C2.
    """
    tau = np.mod(phase, 1.0)
    ts = systole_fraction
    up = 0.5 - 0.5 * np.cos(np.pi * np.minimum(tau, ts) / ts)
    down = 0.5 + 0.5 * np.cos(np.pi * np.maximum(tau - ts, 0.0) / (1.0 - ts))
    out = np.where(tau < ts, up, down)
    return float(out) if np.ndim(out) == 0 else out


def cardiac_level(t_s: float, period_s: float, phase_s: float, systole_fraction: float) -> float:
    """Scalar fast path of :func:`cardiac_waveform` (called every physics step)."""
    tau = ((t_s + phase_s) / period_s) % 1.0
    if tau < systole_fraction:
        return 0.5 - 0.5 * math.cos(math.pi * tau / systole_fraction)
    return 0.5 + 0.5 * math.cos(math.pi * (tau - systole_fraction) / (1.0 - systole_fraction))


def breathing_waveform(t_s: np.ndarray | float, period_s: float, n: int = 2,
                       phase_s: float = 0.0) -> np.ndarray | float:
    """Inhale level in [0, 1]: Lujan et al. (1999) ``cos^(2n)(pi (t + phase) / T)``.

    1 at end-inhale (a short peak), 0 at end-exhale (a longer plateau for larger ``n``); C-infinity.
    """
    return np.cos(np.pi * (np.asarray(t_s, float) + phase_s) / period_s) ** (2 * n)


# ------------------------------------------------------------------------------------ measurement helpers
def jacobian_determinant(field: DisplacementField, points: np.ndarray, t_s: float,
                         h_mm: float = 0.25) -> np.ndarray:
    """det(I + grad u) (N,) of the map x -> x + u(x, t), by central differences of step ``h_mm``."""
    pts = np.asarray(points, float).reshape(-1, 3)
    n = len(pts)
    offs = np.concatenate([np.eye(3) * h_mm, -np.eye(3) * h_mm])          # (6, 3)
    probe = (pts[None, :, :] + offs[:, None, :]).reshape(-1, 3)
    u = field.displacement(probe, t_s).reshape(6, n, 3)
    grad = (u[:3] - u[3:]) / (2.0 * h_mm)                                   # (3 = d/dx_j, N, 3 = u_i)
    jac = np.eye(3)[None] + np.transpose(grad, (1, 2, 0))                   # (N, i, j)
    return np.linalg.det(jac)


def displacement_stats(field: DisplacementField, points: np.ndarray, times_s: np.ndarray | None = None,
                       period_s: float | None = None) -> tuple[float, float]:
    """Mean and std (mm) of |u| over all given points and frames (paper III-B: 8.74 +- 4.06 mm).

    Default frames: 50 frames covering 5 periods (``period_s`` or ``field.config.period_s``), as in the paper.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    if times_s is None:
        period = period_s if period_s is not None else field.config.period_s  # type: ignore[attr-defined]
        times_s = np.arange(50) * (5.0 * period / 50.0)
    mags = np.concatenate([np.linalg.norm(field.displacement(pts, float(t)), axis=1) for t in times_s])
    return float(mags.mean()), float(mags.std())


def mask_surface_mesh(mask: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed, consistently oriented triangle surface of a voxel mask (voxel faces between in and out).

    Returns vertices (V, 3) in the affine's frame (voxel corners) and faces (F, 3). Independent of any
    marching-cubes library; the enclosed volume is exactly the voxel count times the voxel volume.
    """
    m = np.pad(np.asarray(mask, bool), 1)
    shape = np.array(m.shape) + 1                     # corner grid
    faces = []
    for axis in range(3):
        d = np.diff(m.astype(np.int8), axis=axis)     # +1: out->in along +axis, -1: in->out
        for sign in (1, -1):
            idx = np.argwhere(d == sign)              # face between cell idx and idx + e_axis
            if not len(idx):
                continue
            base = idx.copy()
            base[:, axis] += 1                        # corner plane index of the face
            a1, a2 = [a for a in range(3) if a != axis]
            e1 = np.zeros(3, int)
            e2 = np.zeros(3, int)
            e1[a1] = 1
            e2[a2] = 1
            c = [base, base + e1, base + e1 + e2, base + e2]
            quad = np.stack([np.ravel_multi_index(q.T, shape) for q in c], axis=1)
            # outward normal of the face is -sign * e_axis; (e1, e2, e_axis) is right-handed when
            # (a1, a2, axis) is a cyclic permutation of (0, 1, 2)
            right_handed = (a1, a2, axis) in ((1, 2, 0), (2, 0, 1), (0, 1, 2))
            flip = (sign > 0) == right_handed
            if flip:
                quad = quad[:, ::-1]
            faces.append(quad[:, [0, 1, 2]])
            faces.append(quad[:, [0, 2, 3]])
    faces = np.concatenate(faces)
    used, inv = np.unique(faces, return_inverse=True)
    corners = np.stack(np.unravel_index(used, shape), axis=1).astype(float) - 1.5  # corner of padded voxel
    verts = corners @ np.asarray(affine)[:3, :3].T + np.asarray(affine)[:3, 3]
    return verts, inv.reshape(-1, 3)


def closed_mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume (mm^3, absolute) of a closed triangle mesh by the divergence theorem."""
    v = np.asarray(vertices, float)[np.asarray(faces)]
    return abs(float(np.einsum('ij,ij->i', v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)
