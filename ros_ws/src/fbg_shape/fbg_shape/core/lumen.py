"""The wire lies inside the vessel lumen: a constraint on the 'mechanics' reconstruction (issue 41, optional).

Between sparse gratings the moment model leaves the wire's bend in the gaps undetermined; integrated over tens
of millimetres, a wrong guess there moves the tip by a millimetre or more, often through a vessel wall the real
wire cannot cross. Given the vessels at the sample's time (centerline polylines with their radii: the C-arm's
predicted centerlines on the graph, the simulator's in the evaluation), the reconstruction is refined so that
the wire stays inside:

1. the moment's knots (the grating centres, :mod:`.mechanics`) get one more knot between every two gratings;
   the readings fix the field's mean over every grating (G linear equations), which leaves a null space ``Z``
   of the knot values (orthonormal basis, per curvature component);
2. over ``z`` (the knot values ``q = q0 + Z z``, ``q0`` the unconstrained field, so ``z = 0`` changes nothing)
   Gauss-Newton minimises::

       sum_j max(0, d(p_j) + margin)^2  +  regularization * |z|^2

   with ``d`` the signed distance of the wire's points ``p_j`` (every ``check_step_mm`` beyond the reference)
   outside the allowed lumen (vessel radius minus the wire's radius: > 0 outside). Every reading stays exactly
   matched; only what the gratings cannot see moves. The Jacobian is analytic: a rotation ``dtheta_i`` of step
   ``i`` moves every point beyond it by ``dtheta_i x (p_j - p_i)``;
3. a wire already inside is not touched (no iteration).

The lumen is a union of capsules (segments with radii linear along them), as the simulator's contact model.
Units mm.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kernels import capsule_distances, lumen_jacobian
from .so3 import cross

#: prefilter: only segments whose box, grown by this much beyond their radius, holds a checked point
_SEARCH_PAD_MM = 5.0
#: the refinement keeps the segments whose lumen lies within this distance of the unrefined wire
_REACH_MM = 3.0
#: points this close to the wall enter the linearised problem (they may touch it after a step)
_NEAR_WALL_MM = 1.0
_HINGE_ITERATIONS = 10


@dataclass(frozen=True)
class LumenConfig:
    """How the lumen constraint refines a 'mechanics' reconstruction."""

    regularization: float = 1e3     #: per (1/mm)^2 of knot change in the null space (against 1 per mm^2 outside)
    margin_mm: float = 0.0          #: points closer than this to the wall count as outside
    max_iterations: int = 4
    tolerance_mm: float = 0.02      #: done when no checked point lies further outside
    #: a free reconstruction further outside than this is too far off for a local refinement: left as it is
    max_outside_mm: float = 3.0
    check_step_mm: float = 1.0      #: spacing of the wire points checked against the lumen

    def __post_init__(self) -> None:
        if not (math.isfinite(self.regularization) and self.regularization > 0):
            raise ValueError(f'LumenConfig.regularization must be finite and > 0, got {self.regularization}')
        if not (math.isfinite(self.margin_mm) and 0 <= self.margin_mm < 5):
            raise ValueError(f'LumenConfig.margin_mm must be in [0, 5), got {self.margin_mm}')
        if not (math.isfinite(self.tolerance_mm) and 0 <= self.tolerance_mm < 1):
            raise ValueError(f'LumenConfig.tolerance_mm must be in [0, 1), got {self.tolerance_mm}')
        if not self.max_outside_mm > 0:
            raise ValueError(f'LumenConfig.max_outside_mm must be > 0, got {self.max_outside_mm}')
        if not 1 <= self.max_iterations <= 100:
            raise ValueError(f'LumenConfig.max_iterations must be in [1, 100], got {self.max_iterations}')
        if not (math.isfinite(self.check_step_mm) and 0.1 <= self.check_step_mm <= 10):
            raise ValueError(f'LumenConfig.check_step_mm must be in [0.1, 10], got {self.check_step_mm}')


class Lumen:
    """The allowed lumen: capsules from ``a`` (S, 3) to ``b`` (S, 3) mm with allowed radii ``ra``, ``rb`` (S,)
    (vessel radius minus the wire's) at their ends."""

    def __init__(self, a, b, ra, rb) -> None:
        a, b = np.asarray(a, float), np.asarray(b, float)
        ra, rb = np.asarray(ra, float).ravel(), np.asarray(rb, float).ravel()
        if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape or len(a) < 1:
            raise ValueError(f'lumen segments must be (S, 3) start and end points, got {a.shape} and {b.shape}')
        if ra.shape != (len(a),) or rb.shape != (len(a),):
            raise ValueError(f'lumen radii must be (S,) = ({len(a)},), got {ra.shape} and {rb.shape}')
        if not all(np.all(np.isfinite(v)) for v in (a, b, ra, rb)):
            raise ValueError('lumen segments and radii must be finite')
        if np.any(ra <= 0) or np.any(rb <= 0):
            raise ValueError('lumen radii (vessel radius minus the wire radius) must be > 0')
        self.a, self.b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        self.ra, self.rb = np.ascontiguousarray(ra), np.ascontiguousarray(rb)
        self._ab = self.b - self.a
        self._len2 = np.maximum(np.einsum('ij,ij->i', self._ab, self._ab), 1e-12)
        self._lo = np.minimum(a, b) - np.maximum(ra, rb)[:, None]
        self._hi = np.maximum(a, b) + np.maximum(ra, rb)[:, None]

    @classmethod
    def from_polylines(cls, polylines, wire_radius_mm: float) -> Lumen:
        """From centerlines ``[(points (K, 3) mm, radius (K,) or one number mm), ...]`` and the wire's radius."""
        if not (math.isfinite(wire_radius_mm) and wire_radius_mm >= 0):
            raise ValueError(f'wire radius must be finite and >= 0, got {wire_radius_mm}')
        a, b, ra, rb = [], [], [], []
        for points, radius in polylines:
            p = np.asarray(points, float)
            if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
                raise ValueError(f'a centerline must be (K >= 2, 3) points, got {p.shape}')
            r = np.broadcast_to(np.asarray(radius, float), (len(p),)) - wire_radius_mm
            a.append(p[:-1])
            b.append(p[1:])
            ra.append(r[:-1])
            rb.append(r[1:])
        if not a:
            raise ValueError('a lumen needs at least one centerline')
        return cls(np.concatenate(a), np.concatenate(b), np.concatenate(ra), np.concatenate(rb))

    def near(self, points, within_mm: float) -> Lumen:
        """The lumen of the segments whose surface lies within ``within_mm`` of one of ``points`` (N, 3)."""
        return self.signed_distance(points, near_mm=within_mm)[2]

    def _subset(self, keep: np.ndarray) -> Lumen:
        return Lumen(self.a[keep], self.b[keep], self.ra[keep], self.rb[keep]) if len(keep) else self

    def _all_distances(self, p: np.ndarray, idx: np.ndarray):
        a, ab = self.a[idx], self._ab[idx]
        t = np.clip(np.einsum('nsk,sk->ns', p[:, None, :] - a[None], ab) / self._len2[idx], 0.0, 1.0)
        d = p[:, None, :] - (a[None] + t[..., None] * ab[None])
        dist = np.linalg.norm(d, axis=2)
        return dist - ((1.0 - t) * self.ra[idx] + t * self.rb[idx]), d, dist

    def signed_distance(self, points, near_mm: float | None = None):
        """Signed distances (N,) mm of points (N, 3) outside the lumen (< 0 inside) and the outward directions
        (N, 3) (unit; the gradient, the taper of the radius neglected); with ``near_mm`` also the lumen of the
        segments whose surface lies within that distance of a point (:meth:`near`). Every segment is measured
        (compiled: :func:`.kernels.capsule_distances`); :meth:`signed_distance_numpy` is the same in numpy."""
        p = np.ascontiguousarray(points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f'points must be (N, 3), got {p.shape}')
        sd, normal, per_segment = capsule_distances(p, self.a, self._ab, self._len2, self.ra, self.rb)
        if near_mm is None:
            return sd, normal
        return sd, normal, self._subset(np.flatnonzero(per_segment < near_mm))

    def signed_distance_numpy(self, points, near_mm: float | None = None):
        """:meth:`signed_distance` in numpy, with a box prefilter: the reference the tests compare it with."""
        p = np.asarray(points, float)
        near = np.all((self._lo - _SEARCH_PAD_MM <= p.max(0)) & (self._hi + _SEARCH_PAD_MM >= p.min(0)), axis=1)
        idx = np.flatnonzero(near)
        if not len(idx):
            idx = np.arange(len(self.a))
        sd, d, dist = self._all_distances(p, idx)
        best = np.argmin(sd, axis=1)
        rows = np.arange(len(p))
        normal = d[rows, best] / np.maximum(dist[rows, best], 1e-12)[:, None]
        if near_mm is None:
            return sd[rows, best], normal
        return sd[rows, best], normal, self._subset(idx[(sd < near_mm).any(axis=0)])


@dataclass(frozen=True)
class LumenFit:
    """What the refinement did: iterations, the largest distance outside before and after (mm), the points
    checked."""

    iterations: int
    outside_before_mm: float
    outside_after_mm: float
    checked_points: int


def _hat_weights(knots: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    j = np.clip(np.searchsorted(knots, s, side='right') - 1, 0, len(knots) - 2)
    w = np.clip((s - knots[j]) / (knots[j + 1] - knots[j]), 0.0, 1.0)
    return j, w


def _hinge_step(jac: np.ndarray, distance: np.ndarray, z: np.ndarray, regularization: float) -> np.ndarray:
    """The step ``dz`` minimising ``sum max(0, distance + jac dz)^2 + regularization |z + dz|^2`` (the
    linearised problem; its active set found by iterating: a few small solves, no integration)."""
    active = distance > 0
    step = np.zeros_like(z)
    eye = regularization * np.eye(len(z))
    for _ in range(_HINGE_ITERATIONS):
        ja = jac[active]
        step = -np.linalg.solve(ja.T @ ja + eye, ja.T @ distance[active] + regularization * z)
        now = distance + jac @ step > 0
        if np.array_equal(now, active):
            break
        active = now
    return step


def lumen_jacobian_numpy(b: np.ndarray, frames: np.ndarray, pos: np.ndarray, rows: np.ndarray,
                         normal: np.ndarray) -> np.ndarray:
    """:func:`.kernels.lumen_jacobian` in numpy (cumulative sums): the reference the tests compare it with."""
    pm = 0.5 * (pos[1:] + pos[:-1])
    jac = []
    for axis, sign in ((1, 1.0), (0, -1.0)):        # kappa1 turns about f2, kappa2 about -f1 (omega = (-k2, k1))
        v = sign * frames[:-1, :, axis]                                      # (N-1, 3)
        s1 = np.concatenate([np.zeros((1, b.shape[1], 3)), np.cumsum(b[:, :, None] * v[:, None, :], axis=0)])
        s2 = np.concatenate([np.zeros((1, b.shape[1], 3)), np.cumsum(
            b[:, :, None] * cross(v, pm)[:, None, :], axis=0)])
        dp = cross(s1[rows], pos[rows][:, None, :]) - s2[rows]           # (M, nz, 3)
        jac.append(np.einsum('mzk,mk->mz', dp, normal))
    return np.concatenate(jac, axis=1)


def refine_in_lumen(field, reference, grid: np.ndarray, lumen: Lumen, integrate,
                    config: LumenConfig = LumenConfig(), check_from_mm: float | None = None):
    """The 'mechanics' ``field`` (a :class:`~.mechanics.MechanicsField`) refined so that the wire integrated
    from ``reference`` on ``grid`` (increasing arc lengths from the reference to the tip) stays inside
    ``lumen`` (module docstring); ``integrate(field, grid, reference) -> (positions, frames)``. Points are
    checked beyond ``check_from_mm`` (default: the reference; the introducer's exit when the reference lies
    inside it). Returns the new field (the same object when nothing was outside) and a :class:`LumenFit`."""
    from scipy.linalg import null_space
    grid = np.asarray(grid, float)
    s0, tip = float(grid[0]), float(grid[-1])
    first = s0 if check_from_mm is None else min(max(float(check_from_mm), s0), tip)
    n_check = max(1, int(math.floor((tip - first) / config.check_step_mm)))
    check_arcs = first + config.check_step_mm * np.arange(1, n_check + 1)
    check_arcs = np.unique(np.append(check_arcs[check_arcs < tip - 1e-9], tip))
    centres = field.grating_arc_mm
    mids = 0.5 * (centres[1:] + centres[:-1])
    knots = np.unique(np.concatenate([field.s, mids]))
    # everything here integrates on the checked points, knots and breakpoints (steps <= check_step_mm: the
    # 4th-order Magnus steps are exact to ~1e-3 mm there); the caller integrates the result on its own grid
    grid = np.unique(np.concatenate([[s0, tip], check_arcs, knots[(knots > s0) & (knots < tip)],
                                     [b for b in field.fixed_breakpoints if s0 < b < tip]]))
    check = np.searchsorted(grid, check_arcs - 1e-9)
    pos, frames = integrate(field, grid, reference)
    sd, normal, reachable = lumen.signed_distance(pos[check], near_mm=_REACH_MM)
    before = float(sd.max())
    if before + config.margin_mm <= config.tolerance_mm or before > config.max_outside_mm:
        return field, LumenFit(0, before, before, len(check))
    # the refinement moves the wire by about a millimetre: the segments near it now are the ones it can reach
    lumen = reachable

    # 1. knots between the gratings; the readings' equations and their null space
    q0 = np.column_stack([np.interp(knots, field.s, field.mu[:, k]) for k in range(2)])
    # the free end's knot stays at 0 (no moment at the free tip)
    free = knots < field.s_tip - 1e-9 if field.s_tip > centres[-1] + 1e-9 else np.ones(len(knots), bool)
    work = field.with_knots(knots, q0)
    basis = null_space(work.window_hat_means(centres)[:, free])             # (K_free, nz)
    nz = basis.shape[1]
    if nz == 0:
        return field, LumenFit(0, before, before, len(check))
    h = np.diff(grid)
    mid = 0.5 * (grid[1:] + grid[:-1])
    comp = np.where(mid >= field.soft_start, field.soft_compliance, 1.0)
    j, w = _hat_weights(knots, mid)
    # b[i, k]: how much knot k's value turns step i (compliance x hat function x step length)
    b = np.zeros((len(mid), len(knots)))
    b[np.arange(len(mid)), j] += comp * h * (1.0 - w)
    b[np.arange(len(mid)), j + 1] += comp * h * w
    b = b[:, free] @ basis                                                  # (N-1, nz)

    def evaluate(z):
        q = q0.copy()
        q[free] += basis @ z
        work.mu = q
        p, f = integrate(work, grid, reference)
        d, n = lumen.signed_distance(p[check])
        excess = np.maximum(d + config.margin_mm, 0.0)
        return p, f, d, n, excess, float(excess @ excess + config.regularization * np.sum(z * z))

    z = np.zeros((nz, 2))            # the unrefined field: its wire is the one integrated above
    excess = np.maximum(sd + config.margin_mm, 0.0)
    cost = float(excess @ excess)
    iterations = 0
    while iterations < config.max_iterations and excess.max() > config.tolerance_mm:
        iterations += 1
        # the points that may touch the wall after the step (not only those outside now)
        close = sd + config.margin_mm > -_NEAR_WALL_MM
        # 2. d(d_j)/dz: a rotation of step i (world vector v_i per unit curvature) moves p_j by v_i x (p_j - pm_i)
        jac = lumen_jacobian(b, frames, pos, check[close], np.ascontiguousarray(normal[close]))   # (M, 2 nz)
        zf = np.concatenate([z[:, 0], z[:, 1]])
        step = _hinge_step(jac, sd[close] + config.margin_mm, zf, config.regularization)
        for _ in range(4):                  # backtrack if the linear model was too optimistic
            cand = zf + step
            trial = evaluate(np.column_stack([cand[:nz], cand[nz:]]))
            if trial[-1] < cost:
                break
            step *= 0.5
        else:
            break
        z = np.column_stack([cand[:nz], cand[nz:]])
        pos, frames, sd, normal, excess, cost = trial
    q = q0.copy()
    q[free] += basis @ z
    return field.with_knots(knots, q), LumenFit(iterations, before, float(sd.max()), len(check))
