"""The paper's observation space Omega and reward (section II-A.4 and II-A.5), from a wire shape and centerlines.

    Omega = {zeta_t, zeta_{t-n dt}, lambda_t, lambda_{t-n dt}, a_t, omega, d_v}

computed only from what a real system has: the guidewire shape (simulator truth, or the FBG reconstruction) as a
polyline ordered proximal -> distal, and the centerlines the controller is given (preoperative, true current or
predicted) as the points of the anatomy tree. Never from hidden simulator state.

**Local to the next bifurcation on the path.** The path to the target is one polyline (:mod:`path_geometry`).
The tip's arc position ``s_tip`` on it (its projection, tracked continuously) decides which bifurcation is next:
the first path junction the tip has not passed by more than one (child) diameter -- the same distance at which
the episode judge calls a wrong-branch entry a failure. So a tree of any depth is, for the policy, a sequence of
Y bifurcations like the training shapes.

Choices the paper leaves open (all in :class:`ObservationConfig`):

* ``N = 3`` tip points (paper Fig. 3 draws three), at ``0, L/2, L`` back from the distal end, ``L`` the length of
  the pre-curved tip; ``t_i`` the wire's unit tangent there (chord over +-0.5 mm of wire).
* ``h``: downstream along the path centerline, ``look_ahead_diameters = 1`` local vessel diameter from the
  projection of ``x_i`` (a fixed fraction of the diameter keeps ``zeta`` comparable across vessel sizes);
  ``c_i`` the unit centerline tangent there.
* ``n = 10`` steps (0.1 s at dt = 0.01 s) for the delayed terms.
* ``lambda = |tip - g| / lambda_0``, ``g`` the local goal: the path point ``goal_diameters = 2`` child diameters
  past the next bifurcation (the target itself once no bifurcation is left, or if it is closer); ``lambda_0`` the
  tip-to-goal distance when the tip entered this bifurcation's region (episode start, or passing the previous
  bifurcation). Clipped to [0, 2].
* ``omega = k_p . w_p``: ``k`` the radial curvature direction at the middle of the curved tip, from the shape
  (``x(0) + x(L) - 2 x(L/2)``, unit; it points to the centre of curvature, i.e. to where the tip bends);
  ``w`` the wrong branch: the chord from the bifurcation centre over its first 1.5 diameters. The paper scales
  ``|w|`` with the diameter d and ``|n_Gamma|`` with d^2 so that the term is comparable across vessel sizes; we
  divide ``w`` by ``d`` (``|w| = 1``) and project both vectors on the plane Gamma whose normal is the path tangent
  at the projection of the distal end (a vector projection only depends on the normal's direction; the d^2 origin
  offset of Gamma does not change it). So ``omega`` is in [-1, 1], negative when the tip bends away from the
  wrong branch, and shrinks when the wrong branch is still nearly parallel to the local centerline.
  With no bifurcation left, ``omega = 0``.
* ``d_v = v . c / v_max``: the tip's velocity (finite difference over one step) on the path tangent at the tip,
  divided by ``speed_scale_mm_s`` (20 mm/s) and clipped to [-2, 2].
* ``a_t``: the last action in [-1, 1].

Reward (paper eq. in II-A.5): ``r = [2 / (1 + exp(5 (omega - 0.1))) - 1] + 0.5 (1 - lambda_t) - 0.2 |a_t|``.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .path_geometry import PathPolyline, wire_arc, wire_point_from_tip


@dataclass(frozen=True)
class ObservationConfig:
    n_tip_points: int = 3
    look_ahead_diameters: float = 1.0
    history_steps: int = 10
    goal_diameters: float = 2.0
    lambda_clip: float = 2.0
    speed_scale_mm_s: float = 20.0
    tangent_half_width_mm: float = 0.5
    projection_window_mm: float = 15.0

    def __post_init__(self) -> None:
        if self.n_tip_points < 2:
            raise ValueError('n_tip_points must be >= 2')
        if self.history_steps < 1:
            raise ValueError('history_steps must be >= 1')
        for name in ('look_ahead_diameters', 'goal_diameters', 'lambda_clip', 'speed_scale_mm_s',
                     'tangent_half_width_mm', 'projection_window_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'ObservationConfig.{name} must be finite and > 0, got {v}')

    @property
    def size(self) -> int:
        return 2 * self.n_tip_points + 5

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 of the observation vector."""
        n = self.n_tip_points
        low = np.concatenate([-np.ones(2 * n), [0.0, 0.0, -1.0, -1.0, -2.0]]).astype(np.float32)
        high = np.concatenate([np.ones(2 * n), [self.lambda_clip, self.lambda_clip, 1.0, 1.0, 2.0]]).astype(np.float32)
        return low, high

    def names(self) -> list[str]:
        n = self.n_tip_points
        return ([f'zeta_t[{i}]' for i in range(n)] + [f'zeta_t-n[{i}]' for i in range(n)]
                + ['lambda_t', 'lambda_t-n', 'a_t', 'omega', 'd_v'])


def reward_terms(omega: float, lambda_t: float, action: float) -> dict[str, float]:
    """The paper's three reward terms: (a) tip away from the wrong branch, (b) progress, (c) rotation effort."""
    a = 2.0 / (1.0 + math.exp(5.0 * (omega - 0.1))) - 1.0
    b = 0.5 * (1.0 - lambda_t)
    c = -0.2 * abs(action)
    return {'r_direction': a, 'r_progress': b, 'r_action': c}


@dataclass
class Observation:
    vector: np.ndarray          # (2N + 5,) float32
    omega: float
    lambda_t: float
    s_tip_mm: float             # tip's arc position on the path polyline
    next_junction: int          # index of the next bifurcation on the path (len(junctions) when none is left)
    distance_to_centerline_mm: float
    #: how far the tip has gone into the next bifurcation's wrong branch, in that bifurcation's path-child
    #: diameters, on the controller's centerlines (0 while the tip is nearer the path): not part of Omega, it is
    #: what the retrying insertion driver watches (driver.DriverConfig.retry)
    wrong_branch_diameters: float = 0.0
    #: the tip's arc position relative to the next bifurcation, in its diameters (negative before it; NaN once
    #: none is left)
    past_junction_diameters: float = float('nan')


class ObservationBuilder:
    """Stateful (history, region) computation of Omega for one episode towards one target.

    ``tree``: the anatomy (topology and radii; a ``VesselTree``), ``target``: a target name, ``tip_length_mm``: the
    pre-curved tip length L of the wire in use."""

    def __init__(self, tree, target: str, tip_length_mm: float, dt_s: float,
                 config: ObservationConfig = ObservationConfig()) -> None:
        if not (math.isfinite(tip_length_mm) and tip_length_mm > 0):
            raise ValueError('tip_length_mm must be > 0')
        self.config = config
        self.dt_s = float(dt_s)
        self.tip_length_mm = float(tip_length_mm)
        self.path = PathPolyline(tree, target)
        self.from_tip_mm = np.linspace(0.0, tip_length_mm, config.n_tip_points)
        h = config.tangent_half_width_mm
        n = config.n_tip_points
        # every wire point one update needs, sampled in one pass: the N tip points, the distal and proximal
        # ends of their tangent chords, and the tip's start, middle and end (for the curvature direction k)
        self._samples_mm = np.concatenate([self.from_tip_mm, np.maximum(self.from_tip_mm - h, 0.0),
                                           self.from_tip_mm + h, [0.0, 0.5 * tip_length_mm, tip_length_mm]])
        self._split = (n, 2 * n, 3 * n)
        self.reset()

    def reset(self) -> None:
        self._s_prev: np.ndarray | None = None
        self._lambda0: dict[int, float] = {}
        self._history: deque = deque(maxlen=self.config.history_steps + 1)
        self._tip_prev: np.ndarray | None = None

    def update(self, shape_mm: np.ndarray, centerline_points_mm: np.ndarray | None, action: float) -> Observation:
        """Omega now. ``shape_mm`` (K, 3) the wire proximal -> distal (at least the curved tip);
        ``centerline_points_mm`` (P, 3) the controller's centerlines (None: unchanged since the last call);
        ``action`` the last action a_t (finite; clipped to [-1, 1]). Raises ValueError on a non-finite action
        (checked first, nothing changes then) or a malformed shape or centerlines."""
        cfg = self.config
        a = float(action)
        if not math.isfinite(a):
            raise ValueError(f'action must be finite, got {action!r}')
        a = min(max(a, -1.0), 1.0)
        shape = np.asarray(shape_mm, float)
        if shape.ndim != 2 or shape.shape[1] != 3 or len(shape) < 2:
            raise ValueError(f'wire shape must be (K >= 2, 3), got {shape.shape}')
        if not np.all(np.isfinite(shape)):
            raise ValueError('wire shape contains NaN or inf')
        if centerline_points_mm is not None:
            pts = np.asarray(centerline_points_mm, float)
            if not np.all(np.isfinite(pts)):
                raise ValueError('centerline points contain NaN or inf')
            self.path.update(pts)
        path = self.path
        arc = wire_arc(shape)
        if arc[-1] < self.tip_length_mm:
            raise ValueError(f'wire shape shorter ({arc[-1]:.2f} mm) than the curved tip ({self.tip_length_mm} mm)')
        x, t_hi, t_lo, p = np.split(wire_point_from_tip(shape, arc, self._samples_mm), self._split)  # x[0] = tip
        t = t_hi - t_lo
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
        near = None if self._s_prev is None else self._s_prev
        s, dist = path.project(x, near, cfg.projection_window_mm)
        self._s_prev = s
        s_tip = float(s[0])
        # next bifurcation: the first one not yet passed by more than a diameter
        k = 0
        njunc = len(path.junctions)
        while k < njunc and s_tip > path.junction_arc_mm[k] + path.junctions[k].diameter_mm:
            k += 1
        # zeta: wire tangents . centerline tangents one diameter downstream
        h = cfg.look_ahead_diameters * 2.0 * path.radius_at(s)
        c = path.tangent_at(s + h)
        zeta = (t * c).sum(1)
        # lambda: distance to the local goal, normalised at the entrance of this bifurcation region
        tip = x[0]
        if k < njunc:
            s_goal = min(path.junction_arc_mm[k] + cfg.goal_diameters * path.junctions[k].diameter_mm,
                         path.target_arc_mm)
            goal = path.point_at(np.array([s_goal]))[0] if s_goal < path.target_arc_mm else path.target_mm
        else:
            goal = path.target_mm
        dist_goal = float(np.linalg.norm(tip - goal))
        lam0 = self._lambda0.setdefault(k, max(dist_goal, 1e-6))
        lam = min(dist_goal / lam0, cfg.lambda_clip)
        # omega: tip curvature direction vs the wrong branch, both on the plane normal to the path at the tip
        n_gamma = path.tangent_at(np.array([s_tip]))[0]
        kvec = p[0] + p[2] - 2.0 * p[1]
        kn = np.linalg.norm(kvec)
        if k < njunc and kn > 1e-9:
            kvec = kvec / kn
            kp = kvec - np.dot(kvec, n_gamma) * n_gamma
            w = path.sibling_dir[k]
            wp = w - np.dot(w, n_gamma) * n_gamma
            omega = float(np.clip(np.dot(kp, wp), -1.0, 1.0))
        else:
            omega = 0.0
        # d_v: tip velocity along the centerline
        if self._tip_prev is None:
            dv = 0.0
        else:
            v = (tip - self._tip_prev) / self.dt_s
            dv = float(np.clip(np.dot(v, n_gamma) / cfg.speed_scale_mm_s, -2.0, 2.0))
        self._tip_prev = tip.copy()
        self._history.append((zeta, lam))
        zeta_old, lam_old = self._history[0]
        vec = np.concatenate([zeta, zeta_old, [lam, lam_old, a, omega, dv]]).astype(np.float32)
        if k < njunc:
            diameter = path.junctions[k].diameter_mm
            past = (s_tip - path.junction_arc_mm[k]) / diameter
            wrong = self._wrong_branch_depth_mm(tip, k, float(dist[0])) / diameter
        else:
            past, wrong = float('nan'), 0.0
        return Observation(vec, omega, lam, s_tip, k, float(dist[0]), wrong, float(past))

    def _wrong_branch_depth_mm(self, tip: np.ndarray, k: int, path_distance_mm: float) -> float:
        """How far ``tip`` lies along the wrong branch of path junction ``k`` (its chord of
        ``path.sibling_chord_diameters`` diameters from the junction), when it is nearer that chord than the path
        polyline; else 0."""
        path = self.path
        start, direction = path.junction_points[k], path.sibling_dir[k]
        along = float(np.dot(tip - start, direction))
        if along <= 0.0:
            return 0.0
        chord = path.sibling_chord_diameters * path.junctions[k].diameter_mm
        off = float(np.linalg.norm(tip - start - min(along, chord) * direction))
        return along if off < path_distance_mm else 0.0
