"""Shared helpers for the CT-derived test anatomies (``liver_anatomy``, ``heart_anatomy``).

Distance fields on a cropped CT grid (looked up in patient mm), centerline growth helpers
(bounded turning, smoothing, spline resampling), territory splitting and the geometric checks
(bifurcation angles, branch lengths, tube clearance, straight approaches, kinks) that both
builders and the tests use. All lengths in millimetres, points in the ``patient`` frame.

Straight approaches: a guidewire's stiff shaft hugs the outer wall of a bend, so a parent that still
turns just before a bifurcation sends the wire into the outer daughter whatever the orientation of
its tip. Parents are therefore grown without steering over their last few diameters
(:func:`grow_centerline` ``straight_end_mm``) and checked with :func:`approach_turns`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage as ndi
from scipy.interpolate import make_interp_spline
from scipy.spatial import cKDTree

from guidewire_sim.core.anatomy.tree import VesselTree
from guidewire_sim.core.imaging.ct import CTVolume


@dataclass(frozen=True)
class DistanceField:
    """A scalar field (mm) on a cropped voxel grid of the CT, trilinear lookup in patient mm.

    ``values`` (I, J, K) float32, ``origin_ijk`` (3,) full-volume voxel index of ``values[0, 0, 0]``,
    ``inv_affine`` (4, 4) patient -> full-volume voxel.
    """

    values: np.ndarray
    origin_ijk: np.ndarray
    inv_affine: np.ndarray

    def __call__(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) or (3,) patient mm -> (N,) or scalar field value (edge value outside the crop)."""
        xyz = np.asarray(xyz, float)
        single = xyz.ndim == 1
        pts = np.atleast_2d(xyz)
        ijk = pts @ self.inv_affine[:3, :3].T + self.inv_affine[:3, 3] - self.origin_ijk
        out = ndi.map_coordinates(self.values, ijk.T, order=1, mode='nearest')
        return float(out[0]) if single else out

    def gradient(self, xyz: np.ndarray, h_mm: float = 0.6) -> np.ndarray:
        """Central-difference gradient (3,) of the field at one point (per mm)."""
        p = np.asarray(xyz, float)
        offs = np.vstack([np.eye(3) * h_mm, -np.eye(3) * h_mm]) + p
        v = self(offs)
        return (v[:3] - v[3:]) / (2 * h_mm)


def crop_slices(mask: np.ndarray, ct: CTVolume, margin_mm: float) -> tuple[slice, slice, slice]:
    """Bounding box of ``mask`` (I, J, K) grown by ``margin_mm``, clipped to the volume."""
    idx = np.argwhere(mask)
    if len(idx) == 0:
        raise ValueError('empty mask')
    pad = np.ceil(margin_mm / ct.spacing_mm).astype(int)
    lo = np.maximum(idx.min(0) - pad, 0)
    hi = np.minimum(idx.max(0) + pad + 1, np.array(mask.shape))
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))


def make_field(values: np.ndarray, box: tuple[slice, slice, slice], ct: CTVolume) -> DistanceField:
    origin = np.array([s.start for s in box], float)
    return DistanceField(np.ascontiguousarray(values, np.float32), origin, np.linalg.inv(ct.affine))


def inside_distance(mask: np.ndarray, spacing_mm: np.ndarray) -> np.ndarray:
    """Distance (mm) from each voxel inside ``mask`` to the nearest voxel outside (0 outside)."""
    return ndi.distance_transform_edt(mask, sampling=spacing_mm)


def signed_distance(mask: np.ndarray, spacing_mm: np.ndarray) -> np.ndarray:
    """Signed distance (mm) to the mask surface: positive outside, negative inside.

    Half a voxel is removed on both sides so that the zero level lies between voxel centres.
    """
    out = ndi.distance_transform_edt(~mask, sampling=spacing_mm)
    inn = ndi.distance_transform_edt(mask, sampling=spacing_mm)
    half = 0.5 * float(np.min(spacing_mm))
    return np.where(mask, -(inn - half), out - half)


def smooth_mask(mask: np.ndarray, spacing_mm: np.ndarray, sigma_mm: float) -> np.ndarray:
    """Gaussian-smoothed, re-thresholded mask: removes the 2.5 mm slice staircase from surfaces."""
    blurred = ndi.gaussian_filter(mask.astype(np.float32), sigma=sigma_mm / np.asarray(spacing_mm))
    return blurred > 0.5


def unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ValueError('zero vector')
    return v / n


def rotate_towards(d: np.ndarray, want: np.ndarray, max_angle: float) -> np.ndarray:
    """Unit ``d`` turned towards unit ``want`` by at most ``max_angle`` rad (bounded curvature)."""
    c = float(np.clip(np.dot(d, want), -1.0, 1.0))
    ang = math.acos(c)
    if ang <= max_angle:
        return want
    axis = want - c * d
    if np.linalg.norm(axis) < 1e-12:
        return d
    axis = unit(axis)
    return math.cos(max_angle) * d + math.sin(max_angle) * axis


def smooth_polyline(points: np.ndarray, sigma_pts: float) -> np.ndarray:
    """Gaussian-smoothed polyline (K, 3) with both end points and end tangents kept.

    Both ends are mirrored oddly (``p0 - (p_i - p0)``), so a straight stretch stays straight, the
    smoothed curve still leaves the junction along its original tangent and still ends where (and
    along the direction in which) the original ended. (Padding the end by repeating the last point
    bunches the last samples up, and projecting those onto a surface bent the end into a hook.)
    """
    pts = np.asarray(points, float)
    if len(pts) < 3 or sigma_pts <= 0:
        return pts.copy()
    pad = min(len(pts) - 1, int(4.0 * sigma_pts + 0.5))     # the kernel radius of gaussian_filter1d
    ext = np.vstack([2 * pts[0] - pts[pad:0:-1], pts, 2 * pts[-1] - pts[-2:-pad - 2:-1]])
    sm = ndi.gaussian_filter1d(ext, sigma_pts, axis=0, mode='nearest')[pad:pad + len(pts)]
    sm[0], sm[-1] = pts[0], pts[-1]
    return sm


def resample(points: np.ndarray, spacing_mm: float = 1.0) -> np.ndarray:
    """Cubic-spline resampling (K', 3) at ~``spacing_mm`` along the chord length, ends kept."""
    pts = np.asarray(points, float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    pts = pts[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    k = min(3, len(pts) - 1)
    spline = make_interp_spline(s, pts, k=k)
    n = max(2, int(round(s[-1] / spacing_mm)) + 1)
    return spline(np.linspace(0.0, s[-1], n))


def split_territory(points: np.ndarray, iters: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Split a point cloud (N, 3) in two by 2-means started from its principal axis (deterministic)."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    proj = (points - c) @ vt[0]
    lab = proj > 0
    for _ in range(iters):
        if lab.all() or not lab.any():
            break
        c1, c0 = points[lab].mean(0), points[~lab].mean(0)
        new = np.linalg.norm(points - c1, axis=1) < np.linalg.norm(points - c0, axis=1)
        if np.array_equal(new, lab):
            break
        lab = new
    return points[lab], points[~lab]


def end_tangent(points: np.ndarray, chord_mm: float = 3.0) -> np.ndarray:
    """Unit direction of the last ``chord_mm`` of a polyline."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    i = int(np.searchsorted(s, s[-1] - chord_mm))
    i = min(max(i, 0), len(points) - 2)
    return unit(points[-1] - points[i])


def start_tangent(points: np.ndarray, chord_mm: float = 3.0) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    i = int(np.searchsorted(s, chord_mm))
    i = min(max(i, 1), len(points) - 1)
    return unit(points[i] - points[0])


def point_at_arc(points: np.ndarray, s_mm: float) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    return np.array([np.interp(s_mm, s, points[:, a]) for a in range(3)])


def tail(points: np.ndarray, length_mm: float) -> np.ndarray:
    """The last ``length_mm`` of a polyline (K', 3), cut by interpolation (the whole polyline if shorter)."""
    pts = np.asarray(points, float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s0 = s[-1] - length_mm
    if s0 <= 0.0:
        return pts
    i = int(np.searchsorted(s, s0, side='right'))
    return np.vstack([point_at_arc(pts, s0)[None], pts[i:]])


def turning_deg(points: np.ndarray, normal: Callable[[np.ndarray], np.ndarray] | None = None) -> float:
    """Total turning (degrees) of a polyline (K, 3): the sum of the angles between consecutive segments.

    The discrete integral of |curvature| ds (a polygon of n chords inscribed in an arc of central
    angle A gives A (n - 1) / n), so an S-bend counts both of its arcs. With ``normal(p)`` (unit
    surface normal) both segments are first projected onto the tangent plane at their common point:
    only the geodesic (in-surface) turning counts, not the bending with the surface.
    """
    pts = np.asarray(points, float)
    seg = np.diff(pts, axis=0)
    keep = np.linalg.norm(seg, axis=1) > 1e-9
    seg, joints = seg[keep], pts[1:][keep]
    if len(seg) < 2:
        return 0.0
    a, b = seg[:-1], seg[1:]
    if normal is not None:
        nv = np.array([normal(p) for p in joints[:-1]])
        a = a - np.einsum('ij,ij->i', a, nv)[:, None] * nv
        b = b - np.einsum('ij,ij->i', b, nv)[:, None] * nv
    # atan2(|a x b|, a . b): accurate for the tiny angles of an almost straight line (arccos is not)
    return math.degrees(float(np.sum(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum('ij,ij->i', a, b)))))


def max_turning_deg(points: np.ndarray, window_mm: float) -> float:
    """Largest total turning (degrees) of a polyline (K, 3) over any stretch of at least ``window_mm`` (kinks)."""
    pts = np.asarray(points, float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    worst = 0.0
    for i in range(len(pts) - 2):
        j = int(np.searchsorted(s, s[i] + window_mm, side='left'))
        worst = max(worst, turning_deg(pts[i:max(j + 1, i + 3)]))
    return worst


# ----------------------------------------------------------------------------------------- checks
def bifurcation_angles(tree: VesselTree, chord_mm: float = 3.0) -> list[tuple[int, int, float]]:
    """(parent, child, angle in degrees) between the parent tangent at the junction and the child start."""
    out = []
    for j in tree.junctions:
        par = tree.branch(j.parent).points
        upto = np.vstack([par[:j.index + 1], j.point[None]])
        d_par = end_tangent(upto, chord_mm)
        d_child = start_tangent(tree.branch(j.child).points, chord_mm)
        out.append((j.parent, j.child, math.degrees(math.acos(float(np.clip(d_par @ d_child, -1, 1))))))
    return out


def approach_turns(tree: VesselTree, window_diameters: float,
                   normal: Callable[[np.ndarray], np.ndarray] | None = None) -> list[tuple[int, float, float]]:
    """(parent, window mm, total turning in degrees) of each parent just before its bifurcation(s).

    The window is ``window_diameters`` times the parent's diameter at the junction; for the root it is
    the whole stretch from the insertion point on (the insertion segment must be straight too).
    Children leaving at the same point of a parent count once. ``normal``: see :func:`turning_deg`.
    """
    out = []
    seen = set()
    ins = tree.closest(tree.insertion.point, branches=[0])
    for j in tree.junctions:
        key = (j.parent, j.index, round(j.t, 6))
        if key in seen:
            continue
        seen.add(key)
        par = tree.branch(j.parent)
        upto = np.vstack([par.points[:j.index + 1], j.point[None]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(upto, axis=0), axis=1))])
        if j.parent == 0:
            arc = par.arc_length
            window = float(s[-1] - (arc[ins.index] + ins.t * (arc[ins.index + 1] - arc[ins.index])))
        else:
            window = 2.0 * window_diameters * float(np.interp(j.index + j.t, np.arange(len(par.points)), par.radius))
        out.append((j.parent, window, turning_deg(tail(upto, window), normal)))
    return out


def _dense(points: np.ndarray, radius: np.ndarray, step_mm: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    n = max(2, int(math.ceil(s[-1] / step_mm)) + 1)
    q = np.linspace(0, s[-1], n)
    pts = np.stack([np.interp(q, s, points[:, a]) for a in range(3)], axis=1)
    return pts, np.interp(q, s, radius)


def tube_clearance(tree: VesselTree, junction_zone_mm: float, step_mm: float = 0.5) -> tuple[float, tuple[int, int]]:
    """Smallest gap (mm) between the tube surfaces of two branches, and that pair of branch ids.

    Gaps are measured between centerline samples (``step_mm`` apart) minus both radii. Adjacent
    branches (parent and child, or siblings) necessarily overlap at their junction, so for them
    samples closer than ``junction_zone_mm`` to the junction point are ignored.
    """
    pts, rad, bid = [], [], []
    for b in tree.branches:
        p, r = _dense(b.points, b.radius, step_mm)
        pts.append(p)
        rad.append(r)
        bid.append(np.full(len(p), b.id))
    pts, rad, bid = np.concatenate(pts), np.concatenate(rad), np.concatenate(bid)
    parent = {b.id: b.parent for b in tree.branches}
    start = {b.id: b.points[0] for b in tree.branches}
    parent_of = np.array([-1 if parent[i] is None else parent[i] for i in bid])
    kd = cKDTree(pts)
    pairs = kd.query_pairs(2 * float(rad.max()) + 5.0, output_type='ndarray')
    if len(pairs) == 0:
        return math.inf, (-1, -1)
    pairs = pairs[bid[pairs[:, 0]] != bid[pairs[:, 1]]]
    if len(pairs) == 0:
        return math.inf, (-1, -1)
    a, b = pairs[:, 0], pairs[:, 1]
    gap = np.linalg.norm(pts[a] - pts[b], axis=1) - rad[a] - rad[b]
    ba, bb = bid[a], bid[b]
    a_child_of_b = parent_of[a] == bb
    b_child_of_a = parent_of[b] == ba
    siblings = (parent_of[a] == parent_of[b]) & (parent_of[a] >= 0)
    child = np.where(b_child_of_a, bb, ba)
    jp = np.stack([start[int(c)] for c in child]) if len(child) else np.zeros((0, 3))
    near = np.minimum(np.linalg.norm(pts[a] - jp, axis=1), np.linalg.norm(pts[b] - jp, axis=1)) < junction_zone_mm
    keep = ~((a_child_of_b | b_child_of_a | siblings) & near)
    if not keep.any():
        return math.inf, (-1, -1)
    k = int(np.argmin(np.where(keep, gap, np.inf)))
    return float(gap[k]), (int(ba[k]), int(bb[k]))


@dataclass(frozen=True)
class GrowthParams:
    """How a centerline is grown: ``step_mm`` per step, turning bounded by ``max_curvature_per_mm``.

    ``goal_gain`` pulls towards the goal, ``avoid_gap_mm``/``avoid_gain`` push away from other
    vessels whose tube surface comes closer than that gap, ``smooth_sigma_pts`` smooths the result
    and, for surface-following growth, ``surface_sigma_pts`` smooths it again after it has been put
    back onto the surface (projecting onto a voxel-derived surface leaves a jagged curve).
    """

    step_mm: float = 1.0
    max_curvature_per_mm: float = 0.04
    goal_gain: float = 0.25
    avoid_gap_mm: float = 3.0
    avoid_gain: float = 1.5
    smooth_sigma_pts: float = 2.0
    surface_sigma_pts: float = 2.5

    def __post_init__(self) -> None:
        if not (self.step_mm > 0 and self.max_curvature_per_mm > 0):
            raise ValueError('step_mm and max_curvature_per_mm must be > 0')
        if min(self.goal_gain, self.avoid_gap_mm, self.avoid_gain, self.smooth_sigma_pts, self.surface_sigma_pts) < 0:
            raise ValueError('gains, avoid_gap_mm and smoothing widths must be >= 0')


def grow_centerline(start: np.ndarray, direction: np.ndarray, length_mm: float, goal: np.ndarray,
                    radius_mm: tuple[float, float], params: GrowthParams,
                    wall: Callable[[np.ndarray, float], np.ndarray] | None = None,
                    normal: Callable[[np.ndarray], np.ndarray] | None = None,
                    project: Callable[[np.ndarray, float], np.ndarray] | None = None,
                    obstacles: tuple[cKDTree, np.ndarray, np.ndarray] | None = None,
                    straight_end_mm: float = 0.0) -> np.ndarray:
    """Grow a centerline (K, 3) from ``start`` along ``direction`` for ``length_mm``, steered to ``goal``.

    ``wall(p, r)`` returns a push (3,) away from a wall; ``normal(p)`` a unit surface normal (the
    steering is then kept in the tangent plane) and ``project(p, r)`` moves a point back onto the
    surface at offset ``r`` (surface-following growth). ``obstacles`` = (kd-tree, points (M, 3),
    radii (M,)) of vessels to keep clear of. The last ``straight_end_mm`` are grown without any
    steering (on a surface: straight within the tangent plane, a geodesic), so that a bifurcation at
    the end is approached straight. The result is smoothed and resampled at 1 mm.
    """
    if not straight_end_mm >= 0:
        raise ValueError(f'straight_end_mm must be >= 0, got {straight_end_mm}')
    p = np.asarray(start, float).copy()
    d = unit(np.asarray(direction, float))
    n = max(2, int(round(length_mm / params.step_mm)))
    n_steered = n - int(round(straight_end_mm / params.step_mm))
    pts = [p.copy()]
    max_turn = params.max_curvature_per_mm * params.step_mm
    for i in range(n):
        r = radius_mm[0] + (radius_mm[1] - radius_mm[0]) * i / n
        want = d.copy()
        if i < n_steered:
            to_goal = goal - p
            if np.linalg.norm(to_goal) > 1e-6:
                want = want + params.goal_gain * unit(to_goal)
            if wall is not None:
                want = want + wall(p, r)
            if obstacles is not None:
                kd, opts, orad = obstacles
                dist, k = kd.query(p)
                gap = dist - r - orad[k]
                if gap < params.avoid_gap_mm and dist > 1e-9:
                    want = want + params.avoid_gain * (1 - gap / params.avoid_gap_mm) * (p - opts[k]) / dist
        if normal is not None:
            nv = normal(p)
            want = want - (want @ nv) * nv
            d = unit(d - (d @ nv) * nv)
        d = rotate_towards(d, unit(want), max_turn)
        q = p + params.step_mm * d
        if project is not None:
            q = project(q, r)
            d = unit(q - p)
        p = q
        pts.append(p.copy())
    out = smooth_polyline(np.array(pts), params.smooth_sigma_pts)
    if project is not None:
        # smoothing pulls a surface curve inwards: put it back (all but the junction point), then smooth
        # the projection's jitter away (the curve stays well within the surface tolerance)
        rr = np.linspace(radius_mm[0], radius_mm[1], len(out))
        out[1:] = np.array([project(q, r) for q, r in zip(out[1:], rr[1:])])
        out = smooth_polyline(resample(out, 1.0), params.surface_sigma_pts)
    return resample(out, 1.0)


@dataclass(frozen=True)
class TreeReport:
    """Geometric summary of a built tree (what the report and tests look at)."""

    entry_diameter_mm: float
    min_radius_mm: float
    min_branch_length_mm: float
    angle_range_deg: tuple[float, float]
    min_clearance_mm: float
    clearance_pair: tuple[int, int]
    depths: dict[str, int]
    random_baseline: float
    max_approach_turn_deg: float


def tree_report(tree: VesselTree, junction_zone_mm: float, approach_window_diameters: float = 2.5,
                normal: Callable[[np.ndarray], np.ndarray] | None = None) -> TreeReport:
    root = tree.branch(0)
    ins = tree.closest(tree.insertion.point, branches=[0])
    angles = [a for _, _, a in bifurcation_angles(tree)]
    clear, pair = tube_clearance(tree, junction_zone_mm)
    return TreeReport(
        entry_diameter_mm=2.0 * float(np.interp(ins.index + ins.t, np.arange(len(root.points)), root.radius)),
        min_radius_mm=min(float(b.radius.min()) for b in tree.branches),
        min_branch_length_mm=min(b.length for b in tree.branches),
        angle_range_deg=(min(angles), max(angles)),
        min_clearance_mm=clear,
        clearance_pair=pair,
        depths={t.name: tree.bifurcations_to(t.name) for t in tree.targets},
        random_baseline=tree.random_baseline(),
        max_approach_turn_deg=max((t for *_, t in approach_turns(tree, approach_window_diameters, normal)),
                                  default=0.0),
    )


def validate_tree(tree: VesselTree, n_targets: int, min_length_mm: float, min_radius_mm: float,
                  check_angle_deg: tuple[float, float], min_clearance_mm: float, junction_zone_mm: float,
                  branch_check: Callable[[object], str | None] | None = None,
                  depth_range: tuple[int, int] = (2, 4), approach: tuple[float, float] | None = None,
                  surface_normal: Callable[[np.ndarray], np.ndarray] | None = None,
                  kink: tuple[float, float] | None = None) -> list[str]:
    """The rules both CT trees share; returns the violated ones (empty list: valid).

    Target count and depths (bifurcations from the insertion), branch lengths and radii, children
    never wider than their parent, bifurcation angles, tube clearance; ``branch_check(branch)`` adds
    the organ's own per-branch rule (a reason string or None). ``approach`` = (window in diameters,
    max turning in degrees): every bifurcation, and the first one from the insertion point, is
    approached straight (:func:`approach_turns`, within the surface if ``surface_normal`` is given).
    ``kink`` = (window mm, max turning in degrees): no branch turns by more over any such window.
    """
    problems = []
    if len(tree.targets) != n_targets:
        problems.append(f'{len(tree.targets)} targets, want {n_targets}')
    for t in tree.targets:
        if not depth_range[0] <= tree.bifurcations_to(t.name) <= depth_range[1]:
            problems.append(f'target {t.name} is {tree.bifurcations_to(t.name)} bifurcations deep')
    for b in tree.branches:
        if b.length < min_length_mm:
            problems.append(f'branch {b.id} is {b.length:.1f} mm long')
        if b.radius.min() < min_radius_mm - 1e-9:
            problems.append(f'branch {b.id} radius {b.radius.min():.2f} mm')
        why = branch_check(b) if branch_check is not None else None
        if why:
            problems.append(why)
        if kink is not None and max_turning_deg(b.points, kink[0]) > kink[1]:
            problems.append(f'branch {b.id} turns {max_turning_deg(b.points, kink[0]):.0f} deg within {kink[0]} mm')
        if b.parent is not None and b.radius[0] > tree.branch(b.parent).radius[-1] + 1e-9:
            problems.append(f'branch {b.id} is wider than its parent')
    for p, c, a in bifurcation_angles(tree):
        if not check_angle_deg[0] <= a <= check_angle_deg[1]:
            problems.append(f'bifurcation {p}->{c} angle {a:.1f} deg')
    if approach is not None:
        for pid, window, turn in approach_turns(tree, approach[0], surface_normal):
            if turn > approach[1]:
                problems.append(f'branch {pid} turns {turn:.1f} deg over the {window:.1f} mm before its bifurcation')
    gap, pair = tube_clearance(tree, junction_zone_mm)
    if gap <= min_clearance_mm:
        problems.append(f'branches {pair} only {gap:.2f} mm apart')
    return problems


# ------------------------------------------------------------------------------- tree growth
class GrowthRejected(Exception):
    """A branch could not be grown within its attempts (the caller restarts the whole tree)."""


@dataclass(frozen=True)
class TreeRules:
    """Limits shared by the recursive builders (mm, degrees)."""

    angle_range_deg: tuple[float, float]
    check_angle_deg: tuple[float, float]
    min_clearance_mm: float
    junction_zone_mm: float
    min_radius_mm: float
    child_radius_factor: float
    branch_taper: float
    max_attempts: int
    target_before_end_mm: float
    twist_deg: float = 20.0
    #: a parent's last ``approach_window_diameters`` x its diameter before its bifurcation may turn by at
    #: most ``max_approach_turn_deg`` in total; it is grown straight over that plus ``approach_margin_mm``
    #: (the smoothing blurs the bend before the straight end into it)
    approach_window_diameters: float = 2.5
    max_approach_turn_deg: float = 10.0
    approach_margin_mm: float = 5.0
    #: no branch may turn by more than ``max_kink_deg`` over any ``kink_window_mm`` (a kink traps the tip)
    kink_window_mm: float = 4.0
    max_kink_deg: float = 180.0

    def straight_end_mm(self, end_radius_mm: float) -> float:
        """How much of a parent's end is grown without steering."""
        return 2.0 * end_radius_mm * self.approach_window_diameters + self.approach_margin_mm


@dataclass(frozen=True)
class GrowthHooks:
    """Organ-specific parts of :func:`grow_plan_tree`.

    ``length(parent_id, rng)`` -> mm; ``grow(start, d0, length, goal, (r0, r1), obstacles,
    straight_end_mm)`` -> (K, 3) (see :func:`grow_centerline`); ``check(points, radius)`` -> reason or
    None; ``side(p_end, d_parent, centroid_a, centroid_b)`` -> unit vector towards child a,
    perpendicular to ``d_parent``; ``split(parent_id, territory (N, 3), p_end)`` -> (territory a,
    territory b); optional ``goals(parent_id, territory a, territory b)`` -> (goal a, goal b)
    (default: the territory centroids); optional ``surface_normal(p)`` -> unit normal: a surface
    tree's approach turning is measured within the surface (see :func:`turning_deg`).
    """

    length: Callable
    grow: Callable
    check: Callable
    side: Callable
    split: Callable
    goals: Callable | None = None
    surface_normal: Callable | None = None


def _obstacles(branches: list, junction: np.ndarray, zone_mm: float) -> tuple | None:
    """Kd-tree over the existing centerline points, except those near the new branch's junction."""
    pts = np.concatenate([b.points for b in branches])
    rad = np.concatenate([b.radius for b in branches])
    keep = np.linalg.norm(pts - junction, axis=1) >= zone_mm
    if not keep.any():
        return None
    return cKDTree(pts[keep]), pts[keep], rad[keep]


def _shape_problem(pts: np.ndarray, d_par: np.ndarray, r_end: float, is_parent: bool, rules: TreeRules,
                   normal: Callable | None) -> str | None:
    """Why a grown child (K, 3) leaving a parent of end tangent ``d_par`` has the wrong shape (None: fine).

    The bifurcation angle (as :func:`bifurcation_angles`: the junction is the child's first point, at the
    parent's end), kinks and, for a parent-to-be, the straightness of its approach to its own bifurcation.
    """
    ang = math.degrees(math.acos(float(np.clip(d_par @ start_tangent(pts, 3.0), -1.0, 1.0))))
    if not rules.check_angle_deg[0] <= ang <= rules.check_angle_deg[1]:
        return f'angle {ang:.1f} deg'
    kink = max_turning_deg(pts, rules.kink_window_mm)
    if kink > rules.max_kink_deg:
        return f'kink of {kink:.0f} deg'
    if is_parent:
        turn = turning_deg(tail(pts, 2.0 * r_end * rules.approach_window_diameters), normal)
        if turn > rules.max_approach_turn_deg:
            return f'approach turns {turn:.1f} deg'
    return None


def grow_plan_tree(name: str, insertion, root, plan: tuple, territory: np.ndarray, rng: np.random.Generator,
                   rules: TreeRules, hooks: GrowthHooks) -> VesselTree:
    """Grow the binary tree ``plan`` (pairs of children; leaves 'T' = target, None) from ``root``.

    Breadth first: each parent's end gets two children, child a towards the centroid of its half of
    the parent's territory, bifurcation angle drawn from ``rules.angle_range_deg``. Each child is
    regrown up to ``rules.max_attempts`` times until ``hooks.check`` passes, its angle is within
    ``rules.check_angle_deg``, it has no kink, a parent-to-be approaches its own bifurcation
    straight (it is grown straight over its end, see :class:`TreeRules`) and it is clear of every
    other branch; else :class:`GrowthRejected`.
    Targets sit ``target_before_end_mm`` before the end of the 'T' leaves, named T1.. by depth.
    """
    from guidewire_sim.core.anatomy.tree import Branch, Target
    branches = [root]
    leaves: list[tuple[int, bool]] = []
    queue = [(0, plan, territory)]
    why = ''
    while queue:
        pid, node, terr = queue.pop(0)
        parent = branches[pid]
        p_end = parent.points[-1]
        d_par = end_tangent(parent.points)
        t_a, t_b = hooks.split(pid, terr, p_end)
        if len(t_a) < 5 or len(t_b) < 5:
            raise GrowthRejected(f'territory of branch {pid} exhausted')
        g_a, g_b = hooks.goals(pid, t_a, t_b) if hooks.goals is not None else (t_a.mean(0), t_b.mean(0))
        side = hooks.side(p_end, d_par, g_a, g_b)
        r_start = max(rules.min_radius_mm, float(parent.radius[-1]) * rules.child_radius_factor)
        r_end = max(rules.min_radius_mm, r_start * rules.branch_taper)
        for sign, sub, terr_c, goal in ((1.0, node[0], t_a, g_a), (-1.0, node[1], t_b, g_b)):
            cid = len(branches)
            is_parent = isinstance(sub, tuple)
            straight = rules.straight_end_mm(r_end) if is_parent else 0.0
            for _ in range(rules.max_attempts):
                ang = math.radians(rng.uniform(*rules.angle_range_deg))
                twist = math.radians(rng.uniform(-rules.twist_deg, rules.twist_deg))
                s_rot = math.cos(twist) * side + math.sin(twist) * np.cross(d_par, side)
                d0 = math.cos(ang) * d_par + sign * math.sin(ang) * s_rot
                length = hooks.length(pid, rng)
                pts = hooks.grow(p_end, d0, length, goal, (r_start, r_end),
                                 _obstacles(branches, p_end, rules.junction_zone_mm), straight)
                rad = np.linspace(r_start, r_end, len(pts))
                why = hooks.check(pts, rad) or _shape_problem(pts, d_par, r_end, is_parent, rules, hooks.surface_normal)
                if why is None:
                    cand = Branch(cid, pid, pts, rad)
                    gap, pair = tube_clearance(VesselTree(name, insertion, tuple(branches) + (cand,)),
                                               rules.junction_zone_mm)
                    if gap >= rules.min_clearance_mm + 0.2:
                        break
                    why = f'clearance {gap:.2f} mm {pair}'
            else:
                raise GrowthRejected(f'branch {cid} (parent {pid}) failed {rules.max_attempts} attempts: {why}')
            branches.append(cand)
            if isinstance(sub, tuple):
                queue.append((cid, sub, terr_c))
            else:
                leaves.append((cid, sub == 'T'))
    # name targets by depth (then branch id) so T1 is the shallowest
    tmp = VesselTree(name, insertion, tuple(branches),
                     tuple(Target(f'L{bid}', bid, branches[bid].points[-1]) for bid, is_t in leaves if is_t))
    order = sorted((tmp.bifurcations_to(t.name), t.branch) for t in tmp.targets)
    targets = tuple(Target(f'T{i + 1}', bid, point_at_arc(branches[bid].points,
                                                          branches[bid].length - rules.target_before_end_mm))
                    for i, (_, bid) in enumerate(order))
    return VesselTree(name, insertion, tuple(branches), targets)
