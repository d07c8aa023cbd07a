"""The centerline of the path to a target as one polyline, rebuilt cheaply from moving centerline points.

The controller is given centerlines (preoperative, true current, or predicted) as the points of a
``guidewire-anatomy/1`` tree in ``VesselTree.all_points()`` order. For one target, the path branches
``[b_0, ..., b_m]`` are joined into a single polyline: branch ``b_p`` up to its junction with ``b_{p+1}``
(interpolated junction point included), then ``b_{p+1}`` from its second point on. The topology (which points,
which interpolation weights) is fixed per tree and target, so each new set of points costs one weighted gather.

Millimetres; arrays in, arrays out. ROS-free (numpy only).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.anatomy.tree import _closest_on_polyline as closest_on_polyline


@dataclass(frozen=True)
class PathJunction:
    """One bifurcation on the path: where path branch ``child`` leaves ``parent``; ``sibling`` is the wrong branch
    (the other daughter, or the parent's continuation when the path turns off it)."""

    parent: int
    child: int
    sibling_points: np.ndarray      # indices into all_points of the wrong branch, from the junction outwards
    sibling_weights: np.ndarray     # (K, 2) interpolation weights of the first point (junction) and the rest
    vertex: int                     # index of the junction point in the path polyline
    diameter_mm: float              # diameter of the path child at its start


def _junction_gather(tree, child: int, offsets: dict[int, int]) -> tuple[int, int, float]:
    j = tree.junction_of(child)
    o = offsets[j.parent]
    return o + j.index, o + j.index + 1, float(j.t)


class PathPolyline:
    """Gather plan of the path polyline for one (tree, target); :meth:`update` applies it to new points.

    After :meth:`update`: ``points`` (V, 3), ``arc_mm`` (V,), ``radius_mm`` (V,), ``junctions`` (the path's
    bifurcations, in order), ``junction_arc_mm`` (J,), ``junction_points`` (J, 3), ``sibling_dir`` (J, 3) unit
    directions of the wrong branch from each junction (chord over its first ``sibling_chord_diameters`` diameters).
    """

    def __init__(self, tree, target: str, sibling_chord_diameters: float = 1.5) -> None:
        self.tree = tree
        self.sibling_chord_diameters = float(sibling_chord_diameters)
        self.target = tree.target(target)
        self.path = tree.target_path(target)
        sizes = [len(b.points) for b in tree.branches]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._offsets = {b.id: int(s) for b, s in zip(tree.branches, starts)}
        self.n_points = int(sum(sizes))
        i0, i1, w = [], [], []
        radius = []
        junction_vertex = []
        junctions = []
        for pos, bid in enumerate(self.path):
            b = tree.branch(bid)
            o = self._offsets[bid]
            first = 0 if pos == 0 else 1
            if pos + 1 < len(self.path):
                nxt = self.path[pos + 1]
                j = tree.junction_of(nxt)
                last = j.index
                idx = np.arange(first, last + 1)
                i0 += list(o + idx)
                i1 += list(o + idx)
                w += [0.0] * len(idx)
                radius += list(b.radius[idx])
                a, c, t = _junction_gather(tree, nxt, self._offsets)
                i0.append(a)
                i1.append(c)
                w.append(t)
                radius.append(float((1 - t) * b.radius[j.index] + t * b.radius[j.index + 1]))
                junction_vertex.append(len(i0) - 1)
                junctions.append((bid, nxt, j))
            else:
                idx = np.arange(first, len(b.points))
                i0 += list(o + idx)
                i1 += list(o + idx)
                w += [0.0] * len(idx)
                radius += list(b.radius[idx])
        self._i0 = np.asarray(i0, np.intp)
        self._i1 = np.asarray(i1, np.intp)
        self._w = np.asarray(w, float)[:, None]
        self.radius_mm = np.asarray(radius, float)
        self.junctions: list[PathJunction] = []
        for (parent, child, j), vertex in zip(junctions, junction_vertex):
            diameter = 2.0 * float(tree.branch(child).radius[0])
            sib, sib_first = self._sibling(parent, child, j, sibling_chord_diameters * diameter)
            self.junctions.append(PathJunction(parent, child, sib, sib_first, vertex, diameter))
        # target: fixed vertex fraction on the last path branch
        pts0 = self._gather(tree.all_points())
        arc0 = _arc(pts0)
        k, t, _, _ = closest_on_polyline(pts0, self.target.point)
        self.target_arc_rest_mm = float(arc0[k] + t * (arc0[k + 1] - arc0[k]))
        self._target_kt = (k, t, self.target.point - ((1 - t) * pts0[k] + t * pts0[k + 1]))
        self.points = pts0
        self.arc_mm = arc0
        self.update(tree.all_points())

    def _sibling(self, parent: int, child: int, j, chord_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """Gather of two points of the wrong branch: the junction and a point ``chord_mm`` along it."""
        tree = self.tree
        others = [c for c in tree.children(parent) if c != child and abs(tree.junction_of(c).s_mm - j.s_mm) < 1.5]
        if others:
            sib = tree.branch(others[0])
            s = sib.arc_length
            k = int(min(np.searchsorted(s, chord_mm), len(s) - 1))
            o = self._offsets[sib.id]
            return np.array([o, o + k], np.intp), np.zeros((2, 2))
        # no sibling daughter: the wrong way is the parent's continuation past the junction
        par = tree.branch(parent)
        s = par.arc_length
        s_j = s[j.index] + j.t * (s[j.index + 1] - s[j.index])
        k = int(min(np.searchsorted(s, s_j + chord_mm), len(s) - 1))
        o = self._offsets[parent]
        return np.array([o + j.index, o + k], np.intp), np.array([[1 - j.t, j.t], [1.0, 0.0]])

    def _gather(self, points: np.ndarray) -> np.ndarray:
        return (1.0 - self._w) * points[self._i0] + self._w * points[self._i1]

    def update(self, points: np.ndarray) -> None:
        """New centerline points (P, 3) in ``all_points()`` order."""
        points = np.asarray(points, float)
        if points.shape != (self.n_points, 3):
            raise ValueError(f'centerline points must have shape ({self.n_points}, 3), got {points.shape}')
        self.points = self._gather(points)
        self.arc_mm = _arc(self.points)
        jv = [j.vertex for j in self.junctions]
        self.junction_arc_mm = self.arc_mm[jv] if jv else np.zeros(0)
        self.junction_points = self.points[jv] if jv else np.zeros((0, 3))
        dirs = []
        for pj in self.junctions:
            a, b = pj.sibling_points
            if pj.sibling_weights.any():      # parent continuation: junction point interpolated
                w = pj.sibling_weights[0]
                start = w[0] * points[a] + w[1] * points[a + 1]
            else:
                start = points[a]
            d = points[b] - start
            dirs.append(d / max(np.linalg.norm(d), 1e-12))
        self.sibling_dir = np.asarray(dirs).reshape(-1, 3)
        k, t, off = self._target_kt
        self.target_mm = (1 - t) * self.points[k] + t * self.points[k + 1] + off
        self.target_arc_mm = float(self.arc_mm[k] + t * (self.arc_mm[k + 1] - self.arc_mm[k]))

    # ------------------------------------------------------------------ queries
    def project(self, q: np.ndarray, near_arc_mm: np.ndarray | None = None, window_mm: float = 15.0
                ) -> tuple[np.ndarray, np.ndarray]:
        """Closest points of the polyline to ``q`` (K, 3): (arc lengths (K,), distances (K,)).

        ``near_arc_mm`` (K,): search only segments within ``window_mm`` of these arc lengths (the projection then
        follows the wire continuously and cannot jump to another part of a tortuous path)."""
        q = np.atleast_2d(np.asarray(q, float))
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        ab2 = np.maximum((ab * ab).sum(1), 1e-12)
        t = np.clip(((q[:, None, :] - a[None]) * ab[None]).sum(2) / ab2[None], 0.0, 1.0)     # (K, S)
        p = a[None] + t[..., None] * ab[None]
        d2 = ((q[:, None, :] - p) ** 2).sum(2)
        if near_arc_mm is not None:
            s_mid = 0.5 * (self.arc_mm[:-1] + self.arc_mm[1:])
            far = np.abs(s_mid[None] - np.asarray(near_arc_mm, float)[:, None]) > window_mm
            d2 = np.where(far, np.inf, d2)
            bad = ~np.isfinite(d2).any(1)
            if bad.any():
                d2[bad] = ((q[bad, None, :] - p[bad]) ** 2).sum(2)
        k = np.argmin(d2, axis=1)
        rows = np.arange(len(q))
        arc = self.arc_mm[k] + t[rows, k] * (self.arc_mm[k + 1] - self.arc_mm[k])
        return arc, np.sqrt(d2[rows, k])

    def point_at(self, arc_mm: np.ndarray) -> np.ndarray:
        """Points (K, 3) at arc lengths (K,) (clamped to the polyline)."""
        s = np.clip(np.asarray(arc_mm, float), 0.0, self.arc_mm[-1])
        return np.stack([np.interp(s, self.arc_mm, self.points[:, c]) for c in range(3)], axis=-1)

    def tangent_at(self, arc_mm: np.ndarray, half_width_mm: float = 1.0) -> np.ndarray:
        """Unit tangents (K, 3) at arc lengths (K,): chord over +-``half_width_mm`` (smooths the polyline's kinks)."""
        s = np.asarray(arc_mm, float)
        total = self.arc_mm[-1]
        lo = np.clip(s - half_width_mm, 0.0, total - 2 * half_width_mm)
        hi = np.clip(s + half_width_mm, 2 * half_width_mm, total)
        d = self.point_at(hi) - self.point_at(lo)
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)

    def radius_at(self, arc_mm: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(arc_mm, float), self.arc_mm, self.radius_mm)


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def wire_arc(shape_mm: np.ndarray) -> np.ndarray:
    """Arc lengths (K,) along a wire polyline (K, 3) ordered proximal -> distal."""
    return _arc(np.asarray(shape_mm, float))


def wire_point_from_tip(shape_mm: np.ndarray, arc_mm: np.ndarray, from_tip_mm: np.ndarray) -> np.ndarray:
    """Points (J, 3) of the wire polyline at ``from_tip_mm`` (J,) back from the distal end."""
    s = np.clip(arc_mm[-1] - np.asarray(from_tip_mm, float), 0.0, arc_mm[-1])
    return np.stack([np.interp(s, arc_mm, shape_mm[:, c]) for c in range(3)], axis=-1)
