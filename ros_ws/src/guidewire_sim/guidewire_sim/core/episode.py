"""Episode outcome, the same definition everywhere (ARCHITECTURE.md "Episode outcome").

**Success** when the tip is within the vessel radius of the target point while inside the target's branch;
**failure** when the tip is more than one vessel diameter (of the wrong branch, at its start) past a bifurcation
into a branch not on the path to the target (the continuation of a path branch beyond the junction of the next
path branch counts as such a branch), or the wire leaves the vessel; **timeout** after a time limit derived from
the path length (:data:`TIMEOUT_S_PER_MM`, at least :data:`MIN_TIMEOUT_S`): 3x the time at 20 mm/s. A wire the
simulator cannot move (:data:`MAX_JAMMED_STEPS` non-converged steps in a row) is a timeout reached early
(:func:`jammed_verdict`): the training environment and the simulator node end such an episode at once.

The judge works on the current centerline points (the moving vessels) without building a tree each step.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.anatomy.tree import _closest_on_polyline as closest_on_polyline

TIMEOUT_S_PER_MM = 0.15
MIN_TIMEOUT_S = 5.0
#: non-converged simulator steps in a row after which an episode ends early as a timeout: the solver finds no
#: equilibrium from the wire's last state (a hold and the driver's pull-back included), so the wire cannot move,
#: and each such step costs about 1.5 s of Newton iterations (running on to the time limit froze evaluations)
MAX_JAMMED_STEPS = 50


def _closest_on_polyline(points: np.ndarray, q: np.ndarray) -> tuple[int, float, float]:
    """(segment index, fraction, distance) of the point of polyline ``points`` closest to ``q``."""
    k, t, d, _ = closest_on_polyline(points, q)
    return k, t, d


@dataclass(frozen=True)
class Verdict:
    outcome: str     # running | success | failure | timeout
    reason: str = ''


def jammed_verdict(jammed_steps: int, dt_s: float) -> Verdict:
    """The early timeout of a jammed wire: ``jammed_steps`` non-converged steps of ``dt_s`` in a row."""
    return Verdict('timeout', f'wire jammed: no converged simulator step for {jammed_steps} steps '
                              f'({jammed_steps * dt_s:.2f} s); ended early')


class JamWatch:
    """Counts the non-converged simulator steps in a row of one episode (``steps``) and, after ``max_steps`` of
    them, turns a running verdict into :func:`jammed_verdict` (the training environment and the simulator node
    both use it)."""

    def __init__(self, max_steps: int = MAX_JAMMED_STEPS) -> None:
        if max_steps < 1:
            raise ValueError(f'max_steps must be >= 1, got {max_steps}')
        self.max_steps = int(max_steps)
        self.steps = 0

    def update(self, verdict: Verdict, converged: bool, dt_s: float) -> Verdict:
        """The step's verdict, given the judge's ``verdict`` and whether the step converged."""
        self.steps = 0 if converged else self.steps + 1
        if verdict.outcome == 'running' and self.steps >= self.max_steps:
            return jammed_verdict(self.steps, dt_s)
        return verdict


class EpisodeJudge:
    """The episode outcome of ARCHITECTURE.md for one target, evaluated on (possibly moved) centerline points.

    ROS-free: takes the rest :class:`~guidewire_sim.core.anatomy.tree.VesselTree` for topology and radii, and at each
    evaluation the current centerline points in ``all_points()`` order (the simulator's moving vessels).
    """

    def __init__(self, tree, target: str | None, time_limit_s: float = 0.0) -> None:
        self.tree = tree
        self.ids = [b.id for b in tree.branches]
        sizes = [len(b.points) for b in tree.branches]
        self._splits = np.cumsum(sizes)[:-1]
        # the segments of every branch in all_points() order, for one vectorised closest-point pass a step:
        # segment i runs from point seg_start[i] to seg_start[i] + 1; branch b owns segments seg_bounds[b]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._seg_start = np.concatenate([np.arange(s, s + n - 1) for s, n in zip(starts, sizes)])
        seg_counts = np.array(sizes) - 1
        seg_ends = np.cumsum(seg_counts)
        self._seg_bounds = list(zip(self.ids, (seg_ends - seg_counts).tolist(), seg_ends.tolist()))
        self._radius = {b.id: b.radius for b in tree.branches}
        self._parent = {b.id: b.parent for b in tree.branches}
        self._junction = {j.child: j for j in tree.junctions}
        self.target = tree.target(target) if target else None
        if self.target is not None:
            self.path = tree.target_path(self.target.name)
            b = tree.branch(self.target.branch)
            k, t, _ = _closest_on_polyline(b.points, self.target.point)
            self._target_kt = (k, t, self.target.point - ((1 - t) * b.points[k] + t * b.points[k + 1]))
            self.target_radius_mm = float((1 - t) * b.radius[k] + t * b.radius[k + 1])
            self.path_length_mm = self._path_length()
        else:
            self.path = [0]
            self.target_radius_mm = float('nan')
            self.path_length_mm = float(sum(b.length for b in tree.branches))
        self.time_limit_s = float(time_limit_s) if time_limit_s > 0 else max(
            MIN_TIMEOUT_S, TIMEOUT_S_PER_MM * self.path_length_mm)

    def _closest_per_branch(self, points: np.ndarray, q: np.ndarray) -> dict[int, tuple[int, float, float]]:
        """``{branch id: (segment index, fraction, distance)}`` of the point of each branch closest to ``q``: the
        arithmetic of :func:`_closest_on_polyline`, for all branches in one pass."""
        a = points[self._seg_start]
        ab = points[self._seg_start + 1] - a
        denom = np.einsum('ij,ij->i', ab, ab)
        t = np.clip(np.einsum('ij,ij->i', q - a, ab) / denom, 0.0, 1.0)
        d = np.linalg.norm(a + ab * t[:, None] - q, axis=1)
        out = {}
        for bid, lo, hi in self._seg_bounds:
            k = int(np.argmin(d[lo:hi]))
            out[bid] = (k, float(t[lo + k]), float(d[lo + k]))
        return out

    def _path_length(self) -> float:
        total = 0.0
        for pos, bid in enumerate(self.path):
            b = self.tree.branch(bid)
            arc = b.arc_length
            if pos == 0:
                k, t, _ = _closest_on_polyline(b.points, self.tree.insertion.point)
                s0 = arc[k] + t * (arc[k + 1] - arc[k])
            else:
                s0 = 0.0
            if pos + 1 < len(self.path):
                j = self._junction[self.path[pos + 1]]
                s1 = arc[j.index] + j.t * (arc[j.index + 1] - arc[j.index])
            else:
                k, t, _ = _closest_on_polyline(b.points, self.target.point)
                s1 = arc[k] + t * (arc[k + 1] - arc[k])
            total += max(0.0, s1 - s0)
        return float(total)

    def branches_at(self, points: np.ndarray) -> dict[int, np.ndarray]:
        return dict(zip(self.ids, np.split(np.asarray(points, float), self._splits)))

    def target_point_mm(self, points: np.ndarray | None = None) -> np.ndarray | None:
        """The target point moved with its branch (same segment and fraction, same offset)."""
        if self.target is None:
            return None
        if points is None:
            return np.asarray(self.target.point, float)
        pts = self.branches_at(points)[self.target.branch]
        k, t, off = self._target_kt
        return (1 - t) * pts[k] + t * pts[k + 1] + off

    def _junction_point(self, child: int, by_id: dict[int, np.ndarray]) -> np.ndarray:
        j = self._junction[child]
        par = by_id[j.parent]
        return (1 - j.t) * par[j.index] + j.t * par[j.index + 1]

    def evaluate(self, tip_mm: np.ndarray, out_of_vessel: bool, elapsed_s: float,
                 points: np.ndarray | None = None) -> Verdict:
        """Outcome now; ``points``: current centerline points (None: the rest tree)."""
        tip = np.asarray(tip_mm, float)
        pts = np.asarray(self.tree.all_points() if points is None else points, float)
        by_id = self.branches_at(pts)
        if out_of_vessel:
            return Verdict('failure', 'the wire left the vessel')
        closest = self._closest_per_branch(pts, tip)
        if self.target is not None:
            k, t, d = closest[self.target.branch]
            rad = self._radius[self.target.branch]
            inside = d <= (1 - t) * rad[k] + t * rad[k + 1]
            if inside and np.linalg.norm(tip - self.target_point_mm(points)) <= self.target_radius_mm:
                return Verdict('success', f'tip within {self.target_radius_mm:.2f} mm of target {self.target.name}')
            bid = min(closest, key=lambda b: closest[b][2])
            if bid not in self.path:
                wrong = bid
                while self._parent[wrong] not in self.path:
                    wrong = self._parent[wrong]
                past = float(np.linalg.norm(tip - self._junction_point(wrong, by_id)))
                diameter = 2.0 * float(self._radius[wrong][0])
                if past > diameter:
                    return Verdict('failure', f'tip {past:.1f} mm into branch {bid} (off the path to '
                                              f'{self.target.name}; limit {diameter:.1f} mm)')
            else:
                pos = self.path.index(bid)
                if pos + 1 < len(self.path):
                    j = self._junction[self.path[pos + 1]]
                    k, t, _ = closest[bid]
                    if k + t > j.index + j.t + 1e-9:
                        past = float(np.linalg.norm(tip - self._junction_point(j.child, by_id)))
                        diameter = 2.0 * float(self._radius[bid][min(j.index + 1, len(self._radius[bid]) - 1)])
                        if past > diameter:
                            return Verdict('failure', f'tip {past:.1f} mm along branch {bid} past the junction of '
                                                      f'branch {j.child} (limit {diameter:.1f} mm)')
        if elapsed_s >= self.time_limit_s:
            return Verdict('timeout', f'no outcome within {self.time_limit_s:.1f} s')
        return Verdict('running')
