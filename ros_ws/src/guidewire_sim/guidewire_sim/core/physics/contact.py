"""Lumen geometry for contact: the union of tapered capsules around every centerline segment, with a
uniform grid of candidate segments so a node's nearest-segment search costs O(1) in trees of any size.

The grid is built once on the rest tree, each segment's box inflated by the largest radius and by the
motion model's bound on displacement, so it stays a valid candidate superset while the vessels move:
if a moved segment is within r of a point, its rest position is within r + max_displacement.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.anatomy.tree import VesselTree


@dataclass
class LumenGrid:
    """Segments (current positions) and their candidate grid.

    ``seg_a``/``seg_b`` (S, 3) mm current segment ends, ``seg_r`` (S, 2) allowed radius (vessel radius
    minus wire radius) at both ends, ``cell_start`` (C+1,) / ``cell_items`` CSR lists of segments per
    cell, ``origin`` (3,), ``h`` cell size mm, ``dims`` (3,) cells per axis. ``point_index`` (S, 2)
    maps segment ends to rows of ``tree.all_points()``; ``branch``/``index`` identify each segment."""

    seg_a: np.ndarray
    seg_b: np.ndarray
    seg_r: np.ndarray
    cell_start: np.ndarray
    cell_items: np.ndarray
    origin: np.ndarray
    h: float
    dims: np.ndarray
    point_index: np.ndarray
    branch: np.ndarray
    index: np.ndarray

    @classmethod
    def build(cls, tree: VesselTree, wire_radius_mm: float, max_displacement_mm: float = 0.0,
              cell_mm: float | None = None) -> LumenGrid:
        segs = tree.segments()
        offsets = np.cumsum([0] + [len(b.points) for b in tree.branches])[:-1]
        offset_of = {b.id: off for b, off in zip(tree.branches, offsets)}
        start = np.array([offset_of[int(b)] for b in segs['branch']]) + segs['index']
        point_index = np.stack([start, start + 1], axis=1).astype(np.int64)
        seg_r = np.stack([segs['ra'], segs['rb']], axis=1) - wire_radius_mm
        if np.any(seg_r <= 0):
            raise ValueError(f'a vessel is narrower than the wire (radius {wire_radius_mm} mm)')
        r_max = float(np.max(segs['ra'].max()))
        pad = r_max + max_displacement_mm + 1.0
        h = float(cell_mm) if cell_mm else max(2.0 * r_max, 2.0)
        lo = np.minimum(segs['a'], segs['b']).min(0) - pad - h
        hi = np.maximum(segs['a'], segs['b']).max(0) + pad + h
        dims = np.maximum(1, np.ceil((hi - lo) / h)).astype(np.int64)
        if int(np.prod(dims)) > 20_000_000:
            raise ValueError('contact grid too large; use a coarser cell_mm')
        box_lo = np.floor((np.minimum(segs['a'], segs['b']) - pad - lo) / h).astype(np.int64)
        box_hi = np.floor((np.maximum(segs['a'], segs['b']) + pad - lo) / h).astype(np.int64)
        box_lo = np.clip(box_lo, 0, dims - 1)
        box_hi = np.clip(box_hi, 0, dims - 1)
        cells, items = [], []
        for s in range(len(segs['a'])):
            ii, jj, kk = np.meshgrid(*(np.arange(box_lo[s, d], box_hi[s, d] + 1) for d in range(3)),
                                     indexing='ij')
            flat = ((ii * dims[1] + jj) * dims[2] + kk).ravel()
            cells.append(flat)
            items.append(np.full(flat.shape, s))
        cells = np.concatenate(cells)
        items = np.concatenate(items)
        order = np.argsort(cells, kind='stable')
        cells, items = cells[order], items[order]
        ncell = int(np.prod(dims))
        cell_start = np.searchsorted(cells, np.arange(ncell + 1)).astype(np.int64)
        return cls(np.ascontiguousarray(segs['a']), np.ascontiguousarray(segs['b']),
                   np.ascontiguousarray(seg_r), cell_start, items.astype(np.int64), lo.astype(float), h,
                   dims, point_index, segs['branch'], segs['index'])

    def update_points(self, points: np.ndarray) -> None:
        """Move the segments to new centerline points (P, 3) in ``tree.all_points()`` order."""
        self.seg_a[:] = points[self.point_index[:, 0]]
        self.seg_b[:] = points[self.point_index[:, 1]]

    def signed_distance(self, p: np.ndarray, smoothing_mm: float = 0.0) -> tuple[float, np.ndarray, int, float]:
        """Signed distance (mm, > 0 outside) of one point (3,) to the lumen, its gradient, segment, t."""
        from guidewire_sim.core.physics.rod_kernels import lumen_distance
        sd, nrm, seg, t, _ = lumen_distance(np.asarray(p, float), self.seg_a, self.seg_b, self.seg_r,
                                            self.cell_start, self.cell_items, self.origin, self.h, self.dims,
                                            smoothing_mm)
        return float(sd), np.array(nrm), int(seg), float(t)

    def brute_signed_distance(self, p: np.ndarray) -> float:
        """Reference O(S) computation of :meth:`signed_distance` (for tests)."""
        ab = self.seg_b - self.seg_a
        t = np.clip(np.einsum('ij,ij->i', p - self.seg_a, ab) / np.einsum('ij,ij->i', ab, ab), 0, 1)
        d = np.linalg.norm(self.seg_a + ab * t[:, None] - p, axis=1)
        r = (1 - t) * self.seg_r[:, 0] + t * self.seg_r[:, 1]
        return float(np.min(d - r))

