"""Wall contact of moving vessels: the candidate grid built on the rest tree stays exact while the vessels move by
up to the motion bound, and the lagged normal force (what friction and the contact-force output use) is the wall
penalty at the node's penetration."""
import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import ybif_tree
from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
from guidewire_sim.core.physics.contact import LumenGrid
from guidewire_sim.core.physics.simulator import Simulator
from guidewire_sim.core.physics.wire import HEART_WIRE

#: the grid search and the brute-force distance are the same arithmetic
DIST_ATOL_MM = 1e-9
#: N = k_c sd uses the smooth-min wall distance (tau = 0.005 mm), the check the exact one: they differ by at most
#: k_c tau log 2 = 1.7e-3 N where two capsules blend; a wrong stiffness factor changes N by ~0.1 N
FORCE_ATOL_N = 2e-3


@pytest.mark.unit
@pytest.mark.parametrize('shift', [(6.0, 0.0, 0.0), (0.0, -5.0, 4.0), (-4.0, 4.0, -3.0)])
def test_grid_stays_exact_when_the_vessels_move_by_up_to_the_bound(shift):
    tree = ybif_tree()
    shift = np.asarray(shift)
    grid = LumenGrid.build(tree, 0.18, max_displacement_mm=float(np.linalg.norm(shift)))
    grid.update_points(tree.all_points() + shift)
    rng = np.random.default_rng(1)
    pts = tree.all_points()[rng.integers(0, len(tree.all_points()), 400)] + shift + rng.normal(0.0, 1.5, (400, 3))
    checked = 0
    for p in pts:
        ref = grid.brute_signed_distance(p)
        if ref < 1.0:                       # where contact can happen
            checked += 1
            assert grid.signed_distance(p)[0] == pytest.approx(ref, abs=DIST_ATOL_MM), p
    assert checked > 200


def _tube(radius_mm: float = 1.2) -> VesselTree:
    pts = np.stack([np.zeros(31), np.zeros(31), np.linspace(-20.0, 40.0, 31)], axis=1)
    return VesselTree('tube', Insertion([0, 0, -10], [0, 0, 1]), (Branch(0, None, pts, radius_mm),),
                      (Target('T1', 0, [0, 0, 30]),))


@pytest.mark.unit
def test_the_lagged_normal_force_is_the_wall_penalty_at_the_penetration():
    """The J tip wedged across a tube: every node pressing on the wall carries N = k_c x its penetration."""
    sim = Simulator(_tube(), HEART_WIRE)
    sim.reset(initial_rotation_rad=0.0)
    for _ in range(60):
        assert sim.step(20.0, 0.0).converged
    st = sim.step(0.0, 0.0).state
    kc = sim.rod.solver.contact_stiffness_n_per_mm
    pressed = st.contact_force_n > 0
    assert pressed.sum() >= 2 and st.contact_force_n.sum() > 0.1
    np.testing.assert_allclose(st.contact_force_n[pressed], kc * st.wall_distance_mm[pressed], rtol=0,
                               atol=FORCE_ATOL_N)
    assert np.all(st.wall_distance_mm[~pressed][st.first_free_node + 1:] <= FORCE_ATOL_N / kc)
