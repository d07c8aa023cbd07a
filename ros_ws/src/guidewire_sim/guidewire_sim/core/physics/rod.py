"""A discrete elastic rod solved quasi-statically, one implicit over-damped step at a time.

The rod is Lagrangian: nodes carry fixed arc lengths. Nodes 0..c and edges 0..c-1 are prescribed
(a clamp, or the part of the wire still inside the introducer); everything distal is solved.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.physics import rod_solver as rs
from guidewire_sim.core.physics.contact import LumenGrid
from guidewire_sim.core.physics.rod_kernels import all_strains, compute_frames, node_strains
from guidewire_sim.core.physics.wire import GuidewireConfig, RodDiscretization


@dataclass(frozen=True)
class SolverConfig:
    """Numerical parameters of the quasi-static step (mm, N, rad)."""

    max_iterations: int = 80              # hard steps (snaps, tortuous vessels) converge; cheaper than substeps
    tolerance_n: float = 2e-4            # max |gradient| (N, N mm) to call a step converged (~1 % of a wall force)
    max_move_mm: float = 0.5             # per Newton iteration, so no iteration jumps through a wall
    max_turn_rad: float = 0.5
    drag_n_per_mm: float = 1e-4          # viscous regularisation per node per step (c_x)
    drag_twist_nmm_per_rad: float = 1e-6  # per edge per step (c_th)
    contact_stiffness_n_per_mm: float = 500.0  # wall penalty; penetration = force / stiffness
    friction_coefficient: float = 0.1   # Coulomb, wire on vessel wall
    slip_regularization_mm: float = 1e-3  # Huber smoothing of |slip| per step
    wall_smoothing_mm: float = 0.005     # smooth-min blend of consecutive capsules (rounds centerline kinks)

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise ValueError('SolverConfig.max_iterations must be >= 1')
        for name in ('tolerance_n', 'max_move_mm', 'max_turn_rad', 'contact_stiffness_n_per_mm',
                     'slip_regularization_mm'):
            if not getattr(self, name) > 0:
                raise ValueError(f'SolverConfig.{name} must be > 0')
        for name in ('drag_n_per_mm', 'drag_twist_nmm_per_rad', 'friction_coefficient', 'wall_smoothing_mm'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'SolverConfig.{name} must be >= 0')


_EMPTY_GRID = None


def _empty_grid() -> LumenGrid:
    global _EMPTY_GRID
    if _EMPTY_GRID is None:
        z3 = np.zeros((1, 3))
        _EMPTY_GRID = LumenGrid(z3.copy(), z3 + [0, 0, 1], np.ones((1, 2)), np.zeros(2, np.int64),
                                np.zeros(1, np.int64), np.zeros(3), 1.0, np.ones(3, np.int64),
                                np.zeros((1, 2), np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64))
    return _EMPTY_GRID


class Rod:
    """State and solve of one discretised guidewire.

    ``x`` (n+1, 3) node positions mm, ``theta`` (n,) edge material angles rad relative to the
    reference directors ``a1`` (n, 3) (time-parallel transported along ``t_ref`` (n, 3))."""

    def __init__(self, wire: GuidewireConfig, solver: SolverConfig = SolverConfig(),
                 disc: RodDiscretization | None = None) -> None:
        self.wire = wire
        self.solver = solver
        self.disc = disc or wire.discretize()
        n = self.disc.n_edges
        self.n = n
        self.x = np.zeros((n + 1, 3))
        self.theta = np.zeros(n)
        self.a1_ref = np.zeros((n, 3))
        self.t_ref = np.zeros((n, 3))
        self.c = 1
        # scratch filled by the kernels
        self.tang = np.zeros((n, 3))
        self.length = np.zeros(n)
        self.a1 = np.zeros((n, 3))
        self.m1 = np.zeros((n, 3))
        self.m2 = np.zeros((n, 3))
        self.sd = np.full(n + 1, -1.0)
        # exact union distance at the last evaluation: nodes, then edge middles (2n+1,)
        self.sd_hard = np.full(2 * n + 1, -1.0)
        self.nrm = np.zeros((n + 1, 3))
        self.seg = np.full(n + 1, -1, np.int64)
        self.segt = np.zeros(n + 1)
        self.normal_force = np.zeros(n + 1)
        self.friction_normal = np.zeros((n + 1, 3))
        self.stats = np.zeros(rs.N_STATS)
        self.prm = np.zeros(rs.N_PRM)

    # ------------------------------------------------------------------ set-up
    def set_configuration(self, x: np.ndarray, theta: np.ndarray, a1_first: np.ndarray) -> None:
        """Set positions and angles; reference directors by space-parallel transport from ``a1_first``."""
        from guidewire_sim.core.physics.wire import bishop_frames
        self.x[:] = x
        self.theta[:] = theta
        t, a1 = bishop_frames(self.x, a1_first)
        self.t_ref[:] = t
        self.a1_ref[:] = a1
        self.refresh_frames()

    def refresh_frames(self) -> None:
        compute_frames(self.x, self.theta, self.a1_ref, self.t_ref, 0, self.tang, self.length, self.a1,
                       self.m1, self.m2)

    def accept_frames(self) -> None:
        """After a converged step: the step's frames become the reference for the next one."""
        self.refresh_frames()
        self.a1_ref[:] = self.a1
        self.t_ref[:] = self.tang

    # ------------------------------------------------------------------ solve
    def solve(self, x0: np.ndarray, theta0: np.ndarray, grid: LumenGrid | None,
              wall_disp: np.ndarray | None = None, tip_force_n=(0.0, 0.0, 0.0), tip_torque_nmm: float = 0.0,
              friction: bool = True, max_iterations: int | None = None, drag_scale: float = 1.0) -> bool:
        """Minimise the step's incremental potential from the current (x, theta) as initial guess;
        ``x0``/``theta0`` are the positions at the start of the step (drag and friction). Returns
        the converged flag; ``stats`` holds iterations, max |gradient|, energy and failure code.
        ``drag_scale`` multiplies the viscous drag (the simulator's last resort for a snap-through)."""
        s = self.solver
        prm = self.prm
        prm[rs.P_DRAG_X] = s.drag_n_per_mm * drag_scale
        prm[rs.P_DRAG_TH] = s.drag_twist_nmm_per_rad * drag_scale
        prm[rs.P_KC] = s.contact_stiffness_n_per_mm
        prm[rs.P_MU] = s.friction_coefficient if friction else 0.0
        prm[rs.P_EPS] = s.slip_regularization_mm
        prm[rs.P_RW] = self.wire.radius_mm
        prm[rs.P_FX:rs.P_FZ + 1] = tip_force_n
        prm[rs.P_TTIP] = tip_torque_nmm
        prm[rs.P_CONTACT] = 1.0 if grid is not None else 0.0
        prm[rs.P_TAU] = s.wall_smoothing_mm
        g = grid if grid is not None else _empty_grid()
        if wall_disp is None:
            wall_disp = np.zeros((self.n + 1, 3))
        d = self.disc
        rs.newton(self.x, self.theta, self.c, x0, theta0, self.a1_ref, self.t_ref, d.lbar, d.vor, d.EI, d.GJ,
                  d.EA, d.kbar, prm, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin, g.h,
                  g.dims, self.normal_force, self.friction_normal, wall_disp, max_iterations or s.max_iterations,
                  s.tolerance_n, s.max_move_mm, s.max_turn_rad, self.stats, self.tang, self.length, self.a1, self.m1,
                  self.m2, self.sd, self.nrm, self.seg, self.segt, self.sd_hard)
        return bool(self.stats[rs.S_CONVERGED] > 0.5)

    # ------------------------------------------------------------------ outputs
    def strains(self) -> tuple[np.ndarray, np.ndarray]:
        """Material curvature (n+1, 2) 1/mm (components along m1, m2 of kb / V... DER: kb . m2, -kb . m1)
        and twist rate (n+1,) rad/mm at the nodes (0 at the ends): integrated strains over Voronoi length."""
        kappa = np.empty((self.n + 1, 2))
        twist = np.empty(self.n + 1)
        all_strains(self.tang, self.length, self.a1, self.m1, self.m2, self.theta, kappa, twist)
        return kappa / self.disc.vor[:, None], twist / self.disc.vor

    def frames(self) -> np.ndarray:
        """(n, 3, 3) material frames per edge, columns (m1, m2, t)."""
        return np.stack([self.m1, self.m2, self.tang], axis=2)

    def axial_force_n(self, edge: int) -> float:
        """Tension (> 0) or compression (< 0) of an edge, N."""
        d = self.disc
        return float(d.EA[edge] * (self.length[edge] / d.lbar[edge] - 1.0))

    def twist_moment_nmm(self, node: int) -> float:
        """Twisting moment at an interior node, N mm."""
        _, _, _, _, m = node_strains(node, self.tang, self.length, self.a1, self.m1, self.m2, self.theta)
        return float(self.disc.GJ[node] * m / self.disc.vor[node])

    def tip_bend_direction(self) -> np.ndarray:
        """Unit m1 director of the middle of the pre-curved tip (the direction the tip curls to)."""
        d = self.disc
        s_mid = d.s[-1] - 0.5 * self.wire.tip_length_mm
        j = int(np.clip(np.searchsorted(d.s, s_mid) - 1, 0, self.n - 1))
        return self.m1[j].copy()


def circle_fit_curvature(points: np.ndarray) -> float:
    """Curvature 1/mm of the least-squares circle through 3D points (K, 3) (plane fit, then Kasa fit)."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c)
    uv = (points - c) @ vt[:2].T
    A = np.column_stack([2 * uv[:, 0], 2 * uv[:, 1], np.ones(len(uv))])
    b = (uv ** 2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = math.sqrt(sol[2] + sol[0] ** 2 + sol[1] ** 2)
    return 1.0 / r
