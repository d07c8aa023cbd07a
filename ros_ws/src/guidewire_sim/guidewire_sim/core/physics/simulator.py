"""The guidewire simulator: a discrete elastic rod pushed and turned through an introducer into a
(moving) vessel tree, with wall contact and Coulomb friction. One :meth:`Simulator.step` is one control
step of ``dt_s`` (0.01 s in the paper).

This is the API the gymnasium environment and the ROS node share::

    sim = Simulator(motion_or_tree, wire=HEART_WIRE)
    state = sim.reset(initial_rotation_rad=0.3)
    result = sim.step(insertion_mm_s=20.0, rotation_rad_s=1.0)
    result.state.positions_mm, result.state.curvature_per_mm, sim.vessels_now()

Units: mm, N, N mm, rad, s (the ROS node converts to SI at its boundary).
"""
from __future__ import annotations

import bisect
import functools
import logging
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from guidewire_sim.core.anatomy.motion import StaticMotion
from guidewire_sim.core.anatomy.tree import VesselTree, _closest_on_polyline
from guidewire_sim.core.physics.contact import LumenGrid
from guidewire_sim.core.physics.rod import Rod, SolverConfig
from guidewire_sim.core.physics.rod_kernels import all_strains, hard_wall_distance, transport
from guidewire_sim.core.physics.step_kernels import finish_step, prepare_step, rebase_reference
from guidewire_sim.core.physics.wire import HEART_WIRE, GuidewireConfig

log = logging.getLogger(__name__)


#: drag multiplier of the last-resort retry of a step (a snap-through spread over several steps)
SNAP_DRAG_SCALE = 1000.0
#: the velocity warm start is not used when it would move a node further than this in one solve
MAX_PREDICTED_MOVE_MM = 0.5


class TreeMotionLike(Protocol):
    tree: VesselTree
    max_displacement_mm: float

    def points_at(self, t_s: float) -> np.ndarray: ...


@dataclass(frozen=True)
class SimConfig:
    dt_s: float = 0.01
    max_insertion_mm_s: float = 50.0       # commands beyond +-this are clamped (and reported)
    max_rotation_rad_s: float = 3.0 * math.pi
    substeps_on_failure: tuple[int, ...] = (4, 16)  # retry a non-converged step with these substeps
    out_of_vessel_mm: float = 0.3          # a node this far outside the lumen: the wire left the vessel
    friction: bool = True
    min_free_length_mm: float = 0.5       # at least this much wire beyond the introducer
    predictor: str = 'velocity'           # Newton warm start: 'velocity' (last step's motion) or 'follow'
    max_push_force_n: float = 2.0         # the driver stalls instead of pushing (pulling) the wire harder
    #: Newton iterations of an over-damped retry in one substep (the plain solve has SolverConfig.max_iterations):
    #: a snap-through past many wall contacts needs hundreds of short iterations (each stops at a new contact),
    #: and more substeps do not shorten that path; without this budget a wire caught at a junction could fail
    #: every step from its own last state (a hold included) and freeze until the episode's timeout
    retry_max_iterations: int = 400

    def __post_init__(self) -> None:
        if not (self.dt_s > 0 and self.max_insertion_mm_s > 0 and self.max_rotation_rad_s > 0
                and self.max_push_force_n > 0):
            raise ValueError('SimConfig: dt_s, max_insertion_mm_s, max_rotation_rad_s, max_push_force_n must be > 0')
        if self.predictor not in ('velocity', 'follow'):
            raise ValueError("SimConfig.predictor must be 'velocity' or 'follow'")
        if any(k < 2 for k in self.substeps_on_failure):
            raise ValueError('SimConfig.substeps_on_failure entries must be >= 2')
        if self.retry_max_iterations < 1:
            raise ValueError('SimConfig.retry_max_iterations must be >= 1')


@dataclass(frozen=True)
class WireState:
    """Snapshot of the wire. Arrays cover the whole modelled wire (n+1 nodes, n edges); nodes
    ``first_free_node..n`` are beyond the introducer (``inserted`` selects them). ``frames``,
    ``curvature_per_mm`` and ``twist_per_mm`` are computed on first access (from copies taken at the step)."""

    time_s: float
    insertion_mm: float
    rotation_rad: float
    first_free_node: int
    arc_length_mm: np.ndarray      # (n+1,) from the proximal end (read-only)
    positions_mm: np.ndarray       # (n+1, 3)
    contact_force_n: np.ndarray    # (n+1,) wall normal force per node
    wall_distance_mm: np.ndarray   # (n+1,) signed distance outside the allowed lumen (> 0: penetration)
    proximal_force_n: float        # axial force the driver applies at the introducer (push > 0)
    proximal_torque_nmm: float     # torque transmitted at the introducer
    penetration_mm: float          # the deepest node or edge middle beyond the allowed lumen
    out_of_vessel: bool
    _frame_data: tuple = field(repr=False, default=())   # (m1, m2, tangent, a1, length, theta, voronoi) copies

    @functools.cached_property
    def frames(self) -> np.ndarray:
        """(n, 3, 3) material frames per edge, columns m1, m2, tangent."""
        m1, m2, tang = self._frame_data[:3]
        return np.stack([m1, m2, tang], axis=2)

    @functools.cached_property
    def _strains(self) -> tuple[np.ndarray, np.ndarray]:
        m1, m2, tang, a1, length, theta, vor = self._frame_data
        kappa = np.empty((len(vor), 2))
        twist = np.empty(len(vor))
        all_strains(tang, length, a1, m1, m2, theta, kappa, twist)
        return kappa / vor[:, None], twist / vor

    @property
    def curvature_per_mm(self) -> np.ndarray:
        """(n+1, 2) material curvature 1/mm at the nodes (components along m1, m2), 0 at the ends."""
        return self._strains[0]

    @property
    def twist_per_mm(self) -> np.ndarray:
        """(n+1,) twist rate rad/mm at the nodes, 0 at the ends."""
        return self._strains[1]

    @property
    def inserted(self) -> slice:
        return slice(self.first_free_node, None)

    @property
    def tip_mm(self) -> np.ndarray:
        return self.positions_mm[-1]

    @property
    def tip_tangent(self) -> np.ndarray:
        return self._frame_data[2][-1]


@dataclass(frozen=True)
class StepResult:
    state: WireState
    converged: bool
    iterations: int
    substeps: int
    clamped: bool
    commanded: tuple[float, float]
    applied: tuple[float, float]
    info: dict = field(default_factory=dict)


class Simulator:
    """Guidewire in a (moving) vessel tree. ``motion``: a VesselTree (static) or a TreeMotion
    (``tree``, ``max_displacement_mm``, ``points_at(t_s)``)."""

    def __init__(self, motion: TreeMotionLike | VesselTree, wire: GuidewireConfig = HEART_WIRE,
                 solver: SolverConfig = SolverConfig(), config: SimConfig = SimConfig()) -> None:
        self.motion = StaticMotion(motion) if isinstance(motion, VesselTree) else motion
        self.tree = self.motion.tree
        self.wire = wire
        self.config = config
        self.rod = Rod(wire, solver)
        self.grid = LumenGrid.build(self.tree, wire.radius_mm, float(self.motion.max_displacement_mm))
        root = self.tree.branch(0).points
        k, t, _, p = _closest_on_polyline(root, self.tree.insertion.point)
        self._ins_k, self._ins_t = k, t
        self._ins_offset = self.tree.insertion.point - p
        self._ins_dir_rest = self.tree.insertion.direction.copy()
        seg = root[k + 1] - root[k]
        self._root_dir_rest = seg / np.linalg.norm(seg)
        ref = np.array([1.0, 0.0, 0.0]) if abs(self._ins_dir_rest[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        a = ref - np.dot(ref, self._ins_dir_rest) * self._ins_dir_rest
        self._ins_a1_rest = a / np.linalg.norm(a)
        self._s_list = [float(v) for v in self.rod.disc.s]
        self._insertion_range = (max(float(self.rod.disc.lbar[-1]), config.min_free_length_mm),
                                 self._s_list[-1] - self._s_list[2])
        self._arc_length = self.rod.disc.s.copy()
        self._arc_length.setflags(write=False)
        self._tip_start_mm = self.rod.disc.s[-1] - wire.tip_length_mm - 2 * wire.fine_element_mm
        self._points = self.motion.points_at(0.0).copy()
        self.time_s = 0.0
        self.insertion_mm = 0.0
        self.rotation_rad = 0.0
        self.failed_steps = 0
        self.steps = 0
        self._state: WireState | None = None
        self.reset()

    # ------------------------------------------------------------------ introducer
    def _introducer(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Introducer point, direction and reference director, following the root vessel's motion."""
        off = 0  # branch 0 comes first in all_points()
        k, t = self._ins_k, self._ins_t
        p = (1 - t) * points[off + k] + t * points[off + k + 1]
        seg = points[off + k + 1] - points[off + k]
        seg = seg / np.linalg.norm(seg)
        if self.motion.max_displacement_mm == 0.0:
            return p + self._ins_offset, self._ins_dir_rest, self._ins_a1_rest
        d = np.array(transport(tuple(self._ins_dir_rest), tuple(self._root_dir_rest), tuple(seg)))
        a1 = np.array(transport(tuple(self._ins_a1_rest), tuple(self._root_dir_rest), tuple(seg)))
        off_now = np.array(transport(tuple(self._ins_offset), tuple(self._root_dir_rest), tuple(seg)))
        return p + off_now, d, a1

    def _clamp_index(self, insertion_mm: float) -> int:
        """Last node still behind the insertion point (plain Python: this runs every solve)."""
        s_star = self._s_list[-1] - insertion_mm
        c = bisect.bisect_right(self._s_list, s_star) - 1
        return min(max(c, 1), self.rod.n - 1)

    # ------------------------------------------------------------------ API
    def reset(self, initial_rotation_rad: float = 0.0, time_s: float = 0.0,
              insertion_mm: float | None = None) -> WireState:
        """Wire straight in the introducer with its tip ``insertion_mm`` (default: one element)
        beyond the insertion point, turned by ``initial_rotation_rad``."""
        rod = self.rod
        ins = float(insertion_mm) if insertion_mm is not None else max(rod.disc.lbar[-1],
                                                                       self.config.min_free_length_mm)
        self.time_s = float(time_s)
        self.insertion_mm = ins
        self.rotation_rad = float(initial_rotation_rad)
        self._points = self.motion.points_at(self.time_s).copy()
        self.grid.update_points(self._points)
        p, d, a1 = self._introducer(self._points)
        s_star = rod.disc.s[-1] - ins
        x = p + (rod.disc.s[:, None] - s_star) * d
        rod.set_configuration(x, np.full(rod.n, self.rotation_rad), a1)
        rod.normal_force[:] = 0.0
        self._last_dx = np.zeros_like(rod.x)
        self._last_dth = np.zeros_like(rod.theta)
        self._last_dt = 0.0
        self._drag_scale = 1.0
        self._x0 = np.zeros_like(rod.x)
        self._th0 = np.zeros_like(rod.theta)
        self._wall = np.zeros_like(rod.x)
        rod.c = self._clamp_index(ins)
        # let the emerged part relax to its rest shape (quasi-static)
        self._solve_to(ins, self.rotation_rad, self.time_s, self._points, self._points)
        self.steps = 0
        self.failed_steps = 0
        self._state = self._snapshot()
        return self._state

    @property
    def state(self) -> WireState:
        return self._state

    def vessels_now(self) -> VesselTree:
        """The current (moved) vessel tree."""
        return self.tree.with_points(self._points)

    def centerline_points_now(self) -> np.ndarray:
        return self._points

    def step(self, insertion_mm_s: float, rotation_rad_s: float) -> StepResult:
        """Advance one control step with proximal insertion and rotation velocities (clamped)."""
        cfg = self.config
        cmd = (float(insertion_mm_s), float(rotation_rad_s))
        if not all(math.isfinite(v) for v in cmd):
            raise ValueError(f'non-finite command {cmd}')
        v = min(max(cmd[0], -cfg.max_insertion_mm_s), cfg.max_insertion_mm_s)
        w = min(max(cmd[1], -cfg.max_rotation_rad_s), cfg.max_rotation_rad_s)
        clamped = (v, w) != cmd
        if clamped:
            log.debug('command %s clamped to %s', cmd, (v, w))
        ins_min, ins_max = self._insertion_range
        target_ins = min(max(self.insertion_mm + v * cfg.dt_s, ins_min), ins_max)
        target_rot = self.rotation_rad + w * cfg.dt_s
        target_t = self.time_s + cfg.dt_s
        start = self._save()
        # one plain solve first; if it fails, the same command over-damped (with the substeps): a failing
        # quasi-static step is almost always a snap-through (a twisted J tip letting go, the shaft jumping
        # to the other wall), which has no nearby equilibrium; over-damped, it happens over a few steps, as
        # blood and the wire's inertia would slow a real whip. (Stalling the driver there instead stopped
        # the wire at ~0.4 N of push, a jam that was not physical, and retrying plain substeps first cost
        # ~1,700 Newton iterations per such step.)
        converged, iters, substeps = self._advance(start, target_ins, target_rot, target_t, restore_first=False,
                                                   substeps=())
        damped = False
        if not converged:
            converged, it2, substeps = self._advance(start, target_ins, target_rot, target_t,
                                                     drag_scale=SNAP_DRAG_SCALE,
                                                     max_iterations=cfg.retry_max_iterations)
            iters += it2
            damped = converged
        drag = SNAP_DRAG_SCALE if damped else 1.0
        stalled = ''
        if converged and target_ins != start['ins']:
            # the driver's force limit: it does not push (or pull) harder than max_push_force_n
            push = -self.rod.axial_force_n(self.rod.c) * math.copysign(1.0, target_ins - start['ins'])
            if push > cfg.max_push_force_n:
                ok, it2, sub2 = self._advance(start, start['ins'], target_rot, target_t, drag_scale=drag)
                iters += it2
                if ok:
                    converged, substeps, stalled = True, sub2, 'force limit'
                else:
                    converged, it3, substeps = self._advance(start, target_ins, target_rot, target_t, drag_scale=drag)
                    iters += it3
        # the wire cannot follow the command even over-damped (jammed against a branch end, caught while
        # turning): the driver stalls like a force/torque-limited robot: first the insertion is not applied,
        # then neither is the rotation; the vessels move on regardless
        for stall, (ins_k, rot_k) in (('insertion', (start['ins'], target_rot)),
                                       ('insertion+rotation', (start['ins'], start['rot']))):
            if converged or (ins_k, rot_k) == (target_ins, target_rot):
                continue
            converged, it2, substeps = self._advance(start, ins_k, rot_k, target_t, drag_scale=SNAP_DRAG_SCALE,
                                                     max_iterations=cfg.retry_max_iterations)
            iters += it2
            stalled = stall if converged else ''
            damped = converged
        if not converged:
            # never accept a non-converged state: keep the last converged configuration
            self._restore(start)
            self.time_s = target_t
            new_pts = self.motion.points_at(target_t).copy()
            self._points = new_pts
            self.grid.update_points(new_pts)
            self.failed_steps += 1
            # throttled: a wire jammed against a branch end can fail many steps in a row
            if self.failed_steps == 1 or self.failed_steps % 100 == 0:
                log.warning('step at t=%.3f s did not converge; command not applied (%d such steps so far)',
                            target_t, self.failed_steps)
        self.steps += 1
        self._state = self._snapshot(fresh=converged)
        applied = ((self.insertion_mm - start['ins']) / cfg.dt_s, (self.rotation_rad - start['rot']) / cfg.dt_s)
        return StepResult(self._state, converged, iters, substeps, clamped, cmd, applied,
                          {'stalled': stalled, 'damped': damped})

    def _advance(self, start: dict, target_ins: float, target_rot: float, target_t: float,
                 restore_first: bool = True, substeps: tuple[int, ...] | None = None,
                 drag_scale: float = 1.0, max_iterations: int | None = None) -> tuple[bool, int, int]:
        """Solve the step from ``start`` to the targets, in 1 substep or, failing that, more (``substeps``,
        default ``substeps_on_failure``), with the drag times ``drag_scale`` (``restore_first=False``: the
        simulator is still exactly at ``start``); the 1-substep solve may run ``max_iterations`` Newton
        iterations (default: the solver's), the substeps the solver's."""
        self._drag_scale = drag_scale
        try:
            return self._advance_substeps(start, target_ins, target_rot, target_t, restore_first,
                                          self.config.substeps_on_failure if substeps is None else substeps,
                                          max_iterations)
        finally:
            self._drag_scale = 1.0

    def _advance_substeps(self, start: dict, target_ins: float, target_rot: float, target_t: float,
                          restore_first: bool, substeps: tuple[int, ...],
                          max_iterations: int | None = None) -> tuple[bool, int, int]:
        iters, n_sub = 0, 1
        for attempt, n_sub in enumerate((1,) + tuple(substeps)):
            if attempt or restore_first:
                self._restore(start)
                # a retry starts from the last solution itself: the motion that just failed is no guess
                self._last_dt = 0.0
            ins0, rot0, t0 = self.insertion_mm, self.rotation_rad, self.time_s
            ok = True
            for k in range(1, n_sub + 1):
                f = k / n_sub
                tk = t0 + f * (target_t - t0)
                pts_old = self._points
                pts_new = self.motion.points_at(tk).copy() if self.motion.max_displacement_mm else pts_old
                ok, it = self._solve_to(ins0 + f * (target_ins - ins0), rot0 + f * (target_rot - rot0), tk,
                                        pts_old, pts_new, max_iterations if n_sub == 1 else None)
                iters += it
                if not ok:
                    break
            if ok:
                return True, iters, n_sub
        return False, iters, n_sub

    # ------------------------------------------------------------------ internals
    def _save(self) -> dict:
        r = self.rod
        return {'x': r.x.copy(), 'theta': r.theta.copy(), 'a1': r.a1_ref.copy(), 't': r.t_ref.copy(),
                'c': r.c, 'N': r.normal_force.copy(), 'Nn': r.friction_normal.copy(), 'seg': r.seg.copy(),
                'segt': r.segt.copy(),
                'sd': r.sd.copy(), 'nrm': r.nrm.copy(), 'ins': self.insertion_mm, 'rot': self.rotation_rad,
                'time': self.time_s, 'points': self._points, 'last_dx': self._last_dx.copy(),
                'last_dth': self._last_dth.copy(), 'last_dt': self._last_dt}

    def _restore(self, s: dict) -> None:
        r = self.rod
        r.x[:] = s['x']
        r.theta[:] = s['theta']
        r.a1_ref[:] = s['a1']
        r.t_ref[:] = s['t']
        r.c = s['c']
        r.normal_force[:] = s['N']
        r.friction_normal[:] = s['Nn']
        r.seg[:] = s['seg']
        r.segt[:] = s['segt']
        r.sd[:] = s['sd']
        r.nrm[:] = s['nrm']
        self.insertion_mm, self.rotation_rad, self.time_s = s['ins'], s['rot'], s['time']
        self._points = s['points']
        self._last_dx[:] = s['last_dx']
        self._last_dth[:] = s['last_dth']
        self._last_dt = s['last_dt']
        self.grid.update_points(self._points)
        r.refresh_frames()

    def _solve_to(self, insertion_mm: float, rotation_rad: float, time_s: float, pts_old: np.ndarray,
                  pts_new: np.ndarray, max_iterations: int | None = None) -> tuple[bool, int]:
        """One quasi-static solve from the current state to the given insertion, rotation and time."""
        rod, g = self.rod, self.grid
        x0, th0, wall = self._x0, self._th0, self._wall
        c_old = rod.c
        c = self._clamp_index(insertion_mm)
        p, d, a1 = self._introducer(pts_new)
        dt = time_s - self.time_s
        want_velocity = self.config.predictor == 'velocity' and self._last_dt > 0.0 and dt > 0.0
        use_velocity = prepare_step(
            rod.x, rod.theta, rod.a1_ref, rod.t_ref, x0, th0, c, rod.disc.s, rod.disc.s[-1] - insertion_mm,
            p, d, a1, rotation_rad, rod.seg, rod.segt, g.point_index, pts_old, pts_new, pts_new is not pts_old,
            g.seg_a, g.seg_b, wall, want_velocity, dt / self._last_dt if want_velocity else 0.0, self._last_dx,
            self._last_dth, MAX_PREDICTED_MOVE_MM)
        if not use_velocity:
            self._follow_the_leader(c_old, c, insertion_mm - self.insertion_mm, d)
            rod.theta[c_old:] += rotation_rad - self.rotation_rad
        rod.c = c
        ok = rod.solve(x0, th0, g, wall, friction=self.config.friction, drag_scale=self._drag_scale,
                       max_iterations=max_iterations)
        if ok:
            finish_step(rod.x, rod.theta, x0, th0, c, rod.sd, rod.nrm, rod.solver.contact_stiffness_n_per_mm,
                        rod.a1, rod.tang, rod.a1_ref, rod.t_ref, rod.normal_force, rod.friction_normal,
                        self._last_dx, self._last_dth)
            rebase_reference(rod.a1_ref, rod.t_ref, rod.theta, c)
            rod.refresh_frames()
            self._last_dt = dt
            self.insertion_mm, self.rotation_rad, self.time_s = insertion_mm, rotation_rad, time_s
            self._points = pts_new
        return ok, int(rod.stats[0])

    def _follow_the_leader(self, c_old: int, c: int, d_ins: float, d: np.ndarray) -> None:
        """Warm start without a motion history: each free edge of the shaft takes the direction the wire
        had d_ins further along, the pre-curved tip keeps its own shape, and the nodes are re-marched
        from the clamp with unchanged edge lengths (so the stiff stretch modes start at equilibrium)."""
        if d_ins == 0.0:
            return
        rod = self.rod
        s_mid = 0.5 * (rod.disc.s[:-1] + rod.disc.s[1:])
        q = s_mid[c:] + d_ins
        tang = rod.tang.copy()
        tang[:c_old] = d
        j = np.clip(np.searchsorted(s_mid, q) - 1, 0, rod.n - 2)
        f = np.clip((q - s_mid[j]) / (s_mid[j + 1] - s_mid[j]), 0.0, 1.0)[:, None]
        dirs = (1 - f) * tang[j] + f * tang[j + 1]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        keep = s_mid[c:] > self._tip_start_mm
        dirs[keep] = tang[c:][keep]
        rod.x[c + 1:] = rod.x[c] + np.cumsum(rod.length[c:, None] * dirs, axis=0)

    def _snapshot(self, fresh: bool = False) -> WireState:
        rod = self.rod
        c = rod.c
        n = rod.n
        if fresh:   # the last evaluation was at this very configuration
            hard = rod.sd_hard.copy()
        else:
            g = self.grid
            hard = np.full(2 * n + 1, -1.0)
            hard_wall_distance(rod.x, c + 1, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin,
                               g.h, g.dims, hard)
        hard[:c + 1] = 0.0
        hard[n + 1:n + 1 + c] = 0.0
        pen = float(max(0.0, hard.max()))
        return WireState(
            time_s=self.time_s, insertion_mm=self.insertion_mm, rotation_rad=self.rotation_rad,
            first_free_node=c, arc_length_mm=self._arc_length, positions_mm=rod.x.copy(),
            contact_force_n=rod.normal_force.copy(), wall_distance_mm=hard[:n + 1],
            proximal_force_n=-rod.axial_force_n(c), proximal_torque_nmm=rod.twist_moment_nmm(c) if c >= 1 else 0.0,
            penetration_mm=pen, out_of_vessel=pen > self.config.out_of_vessel_mm,
            _frame_data=(rod.m1.copy(), rod.m2.copy(), rod.tang.copy(), rod.a1.copy(), rod.length.copy(),
                         rod.theta.copy(), rod.disc.vor))
