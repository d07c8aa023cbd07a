"""Coulomb friction against a moving vessel wall (rod_solver.evaluate's sliding-friction term).

The friction acts on the slip of a wire node relative to the wall, ``u = P_t (dx - w)``: ``dx`` the node's motion
in the step, ``w`` the wall's motion at the node's contact point, ``P_t`` the projection on the tangent plane of
the lagged contact normal. Sliding (``|u| >= eps``) the force on the node is ``-mu N u / |u|`` (magnitude mu N,
against the slip); sticking it is ``-mu N u / eps``. A vessel that translates rigidly carries a wire resting in it
with no relative slip at all.

Set-up: a straight wire lying along the axis of a straight vessel (z) with a lagged normal force N at every free
node and the outward normal +x (the wall the wire rests on), so friction acts; the wire is inside the lumen (no
penalty force), which isolates the friction term.
"""
import numpy as np
import pytest

from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
from guidewire_sim.core.harness.verify import clamped_rod
from guidewire_sim.core.physics import rod_solver as rs
from guidewire_sim.core.physics.contact import LumenGrid
from guidewire_sim.core.physics.rod import SolverConfig
from guidewire_sim.core.physics.rod_kernels import MAX_CANDIDATES
from guidewire_sim.core.physics.simulator import Simulator
from guidewire_sim.core.physics.wire import HEART_WIRE

# ---- tolerances (one place)
#: the friction force equals -mu N u/|u| up to round-off of the gradient difference (N)
FORCE_ATOL_N = 1e-12
#: central differences (h = 1e-7 mm) of the friction energy vs its gradient: round-off ~1e-9 N, a wrong factor in
#: the energy ~mu N = 1e-2 N
FD_ATOL_N = 1e-6
#: relative slip left by a rigid carry: the drag's pull (1e-4 N/mm x 0.2 mm) over the sticking stiffness
#: (mu N / eps = 10 N/mm) is ~2e-6 mm; a wire that ignored the wall's motion would slip the whole 0.2 mm
CARRY_SLIP_MM = 1e-4
#: the same in the simulator, after 20 steps (1 mm) of translation: measured 8e-5 mm (the drag); a friction
#: against the wall's motion reversed leaves 0.1 mm
SIM_CARRY_SLIP_MM = 1e-3

MU = 0.1                 # SolverConfig's default Coulomb coefficient
EPS = 1e-3               # and Huber slip regularisation (mm)
NORMAL_N = 0.1           # lagged normal force per free node (N)
WALL_NORMAL = np.array([1.0, 0.0, 0.0])


def _straight_vessel(radius_mm: float = 2.0) -> VesselTree:
    pts = np.stack([np.zeros(31), np.zeros(31), np.linspace(-20.0, 40.0, 31)], axis=1)
    return VesselTree('tube', Insertion([0, 0, -10], [0, 0, 1]), (Branch(0, None, pts, radius_mm),),
                      (Target('T1', 0, [0, 0, 30]),))


def _rod_in_vessel():
    """A 20 mm wire (20 elements) clamped at the origin along +z, inside the tube, resting on the +x wall."""
    solver = SolverConfig(friction_coefficient=MU, slip_regularization_mm=EPS)
    rod = clamped_rod(20.0, 20, solver=solver)
    grid = LumenGrid.build(_straight_vessel(), rod.wire.radius_mm)
    rod.normal_force[:] = 0.0
    rod.normal_force[rod.c + 1:] = NORMAL_N
    rod.friction_normal[:] = WALL_NORMAL
    return rod, grid


def _gradient(rod, grid, x, x0, wall_disp, mu):
    """Gradient of the step's incremental potential over the free DOFs at ``x`` (the material angles at the step
    start), with friction coefficient ``mu``; per free node (n - c, 3) for the positions."""
    return _evaluate(rod, grid, x, x0, wall_disp, mu)[1]


def _energy(rod, grid, x, x0, wall_disp, mu):
    return _evaluate(rod, grid, x, x0, wall_disp, mu)[0]


def _evaluate(rod, grid, x, x0, wall_disp, mu):
    s = rod.solver
    prm = np.zeros(rs.N_PRM)                  # as Rod.solve fills it, with contact on
    prm[rs.P_DRAG_X], prm[rs.P_DRAG_TH] = s.drag_n_per_mm, s.drag_twist_nmm_per_rad
    prm[rs.P_KC], prm[rs.P_MU], prm[rs.P_EPS] = s.contact_stiffness_n_per_mm, mu, s.slip_regularization_mm
    prm[rs.P_RW], prm[rs.P_CONTACT], prm[rs.P_TAU] = rod.wire.radius_mm, 1.0, s.wall_smoothing_mm
    n, c, d, g = rod.n, rod.c, rod.disc, grid
    g0 = 4 * c + 3
    nfree = 4 * n + 3 - g0
    grad = np.zeros(nfree)
    band = np.zeros((nfree, rs.BW + 1))
    theta = rod.theta.copy()
    energy = rs.evaluate(x.copy(), theta, c, x0, theta.copy(), rod.a1_ref.copy(), rod.t_ref.copy(), d.lbar, d.vor,
                         d.EI, d.GJ, d.EA, d.kbar, prm, g.seg_a, g.seg_b, g.seg_r, g.cell_start, g.cell_items, g.origin,
                         g.h, g.dims, rod.normal_force, rod.friction_normal, wall_disp, True, grad, band,
                         rod.tang, rod.length, rod.a1, rod.m1, rod.m2, rod.sd, rod.nrm, rod.seg, rod.segt,
                         np.empty((2 * n + 1, MAX_CANDIDATES), np.int64), np.full(2 * n + 1, -1, np.int64),
                         np.zeros((2 * n + 1, 3)), rod.sd_hard, np.zeros(n), True)
    nodes = np.arange(c + 1, n + 1)
    return energy, np.stack([grad[4 * nodes + k - g0] for k in range(3)], axis=1)


def _friction_force(rod, grid, dx, wall_disp):
    """Friction force (n - c, 3) on the free nodes moved by ``dx`` in a step whose wall moved by ``wall_disp``:
    minus the friction term's gradient (the gradient with friction less the gradient without)."""
    x0 = rod.x.copy()
    x = x0 + dx
    return -(_gradient(rod, grid, x, x0, wall_disp, MU) - _gradient(rod, grid, x, x0, wall_disp, 0.0))


@pytest.mark.numerical
@pytest.mark.parametrize('wall_dir,node_dir', [
    ((0.0, 1.0, 0.0), (0.0, 0.0, 0.0)),      # the wall slides along +y under a wire at rest
    ((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),      # the wire slides along +y on a wall at rest
    ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),     # both move, opposite ways, along the axis
    ((0.0, 0.7, 0.0), (0.0, 0.2, 0.0)),      # both along +y, the wall faster
])
def test_sliding_friction_opposes_the_slip_relative_to_the_wall_with_coulomb_magnitude(wall_dir, node_dir):
    rod, grid = _rod_in_vessel()
    amp = 0.05                                               # mm: sliding (|u| >> eps)
    wall_disp = np.zeros((rod.n + 1, 3))
    wall_disp[rod.c + 1:] = amp * np.asarray(wall_dir)
    dx = np.zeros((rod.n + 1, 3))
    dx[rod.c + 1:] = amp * np.asarray(node_dir)
    # a normal component of the slip is no slip: friction only sees the tangent plane of the lagged normal
    dx[rod.c + 1:] += 0.01 * WALL_NORMAL
    force = _friction_force(rod, grid, dx, wall_disp)
    slip = (dx - wall_disp)[rod.c + 1:]
    slip -= np.outer(slip @ WALL_NORMAL, WALL_NORMAL)
    expected = -MU * NORMAL_N * slip / np.linalg.norm(slip, axis=1, keepdims=True)
    np.testing.assert_allclose(force, expected, rtol=0, atol=FORCE_ATOL_N)


@pytest.mark.numerical
def test_sticking_friction_is_the_huber_spring_of_the_relative_slip():
    rod, grid = _rod_in_vessel()
    wall_disp = np.zeros((rod.n + 1, 3))
    wall_disp[rod.c + 1:] = [0.0, 0.3 * EPS, 0.0]
    force = _friction_force(rod, grid, np.zeros((rod.n + 1, 3)), wall_disp)
    expected = np.tile([0.0, MU * NORMAL_N * 0.3, 0.0], (rod.n - rod.c, 1))   # -mu N (0 - w) / eps
    np.testing.assert_allclose(force, expected, rtol=0, atol=FORCE_ATOL_N)


@pytest.mark.numerical
@pytest.mark.parametrize('direction', [(0.0, 1.0, 0.0), (0.0, 0.6, 0.8)])
def test_a_rigidly_translating_wall_carries_a_resting_wire_with_zero_relative_slip(direction):
    """The whole scene (wall, introducer, wire) moves by w in one step: the solve moves every free node by w."""
    w = 0.2 * np.asarray(direction)

    def carry(wall_moves: bool) -> np.ndarray:
        rod, grid = _rod_in_vessel()
        x0 = rod.x.copy()
        rod.x[: rod.c + 1] += w               # the introducer (prescribed nodes) moves with the vessel
        wall_disp = np.zeros((rod.n + 1, 3))
        if wall_moves:
            grid.update_points(_straight_vessel().all_points() + w)
            wall_disp[rod.c + 1:] = w
        assert rod.solve(x0, rod.theta.copy(), grid, wall_disp)
        return rod.x - x0

    moved = carry(True)
    slip = np.abs(moved - w).max()
    assert slip < CARRY_SLIP_MM, f'relative slip {slip:.2e} mm'
    # the scenario is friction-dominated: the same introducer motion over a wall at rest leaves the wire's
    # distal end held sideways by the wall (the cantilever bends instead; along the axis the stiff wire follows)
    held = carry(False)
    assert abs(held[-1, 1]) < 0.5 * abs(w[1])


class _TranslatingFrom:
    """A vessel tree at rest until ``t0_s``, then translating rigidly at ``velocity_mm_s`` (the TreeMotion interface
    of the simulator)."""

    def __init__(self, tree: VesselTree, velocity_mm_s, t0_s: float) -> None:
        self.tree = tree
        self.velocity = np.asarray(velocity_mm_s, float)
        self.t0_s = float(t0_s)
        self.max_displacement_mm = 10.0
        self._rest = tree.all_points()

    def shift(self, t_s: float) -> np.ndarray:
        return self.velocity * max(0.0, t_s - self.t0_s)

    def points_at(self, t_s: float) -> np.ndarray:
        return self._rest + self.shift(t_s)


@pytest.mark.numerical
@pytest.mark.parametrize('velocity', [(0.0, 5.0, 0.0), (0.0, 3.0, 4.0)], ids=['sideways', 'oblique'])
def test_simulator_carries_a_wire_resting_on_the_wall_of_a_translating_vessel(velocity):
    """The J tip wedged across a tube (12 mm in, resting on both walls), held still; then the tube starts to
    translate (5 mm/s, 0.05 mm a step, tangential to the contacts). Seen from the tube, the wire must do exactly
    what it does in a tube at rest (it settles the same way): no slip relative to the moving wall. A friction
    that took the slip against the world, or against the wall's motion reversed, would bend the tip by ~0.1 mm."""
    tree = _straight_vessel(radius_mm=1.2)
    t0 = 0.65                                 # 60 insertion steps and 5 hold steps before the motion starts
    shapes = []
    for v in (np.zeros(3), np.asarray(velocity, float)):
        motion = _TranslatingFrom(tree, v, t0)
        sim = Simulator(motion, HEART_WIRE)
        sim.reset(initial_rotation_rad=0.0)
        for _ in range(60):
            assert sim.step(20.0, 0.0).converged
        for _ in range(25):
            assert sim.step(0.0, 0.0).converged
        st = sim.state
        assert st.contact_force_n[st.inserted].sum() > 0.1                 # resting on the walls: friction acts
        shapes.append(st.positions_mm - motion.shift(sim.time_s))
    offset = float(np.abs(shapes[1] - shapes[0]).max())
    assert offset < SIM_CARRY_SLIP_MM, f'wire slipped {offset:.2e} mm relative to the translating vessel'


@pytest.mark.numerical
def test_friction_energy_and_its_gradient_agree():
    """The friction potential (sticking and sliding nodes, wall moving) against central finite differences of the
    step's energy: the line search sees the energy, Newton the gradient."""
    rod, grid = _rod_in_vessel()
    rng = np.random.default_rng(3)
    x0 = rod.x.copy()
    wall_disp = np.zeros((rod.n + 1, 3))
    wall_disp[rod.c + 1:] = rng.normal(0.0, 0.02, (rod.n - rod.c, 3))
    dx = np.zeros((rod.n + 1, 3))
    dx[rod.c + 1:] = wall_disp[rod.c + 1:] + rng.normal(0.0, 0.02, (rod.n - rod.c, 3))
    dx[rod.c + 1::2] = wall_disp[rod.c + 1::2] + 2e-4          # every other node sticks (|slip| < eps)
    x = x0 + dx

    def energy(xe):
        return _energy(rod, grid, xe, x0, wall_disp, MU) - _energy(rod, grid, xe, x0, wall_disp, 0.0)

    grad = _gradient(rod, grid, x, x0, wall_disp, MU) - _gradient(rod, grid, x, x0, wall_disp, 0.0)
    h = 1e-7
    fd = np.zeros_like(grad)
    for r, i in enumerate(range(rod.c + 1, rod.n + 1)):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            fd[r, k] = (energy(xp) - energy(xm)) / (2 * h)
    assert np.abs(grad).max() > 0.5 * MU * NORMAL_N                 # friction acts
    np.testing.assert_allclose(fd, grad, rtol=0, atol=FD_ATOL_N)
