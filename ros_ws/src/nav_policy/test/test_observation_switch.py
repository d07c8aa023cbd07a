"""Where the observation switches to the next bifurcation on the path, probed just before and just after it; and
lambda (distance to the local goal) and zeta's look-ahead against hand-computed geometry at the bifurcation.

observation.py: the next bifurcation is "the first path junction the tip has not passed by more than one (child)
diameter -- the same distance at which the episode judge calls a wrong-branch entry a failure". Trees with
diameters that differ between the root, the daughters and the next generation, so a switch at another fraction,
or at another vessel's diameter, is seen.
"""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
from guidewire_sim.core.episode import EpisodeJudge
from nav_policy.core.observation import ObservationBuilder

TIP_MM = 4.5
#: relative distance either side of the switch point at which the region must be the one of that side
SIDE = 0.02

UP = np.array([0.0, 0.0, 1.0])


def _dir(deg: float, y: float = 0.0) -> np.ndarray:
    d = np.array([math.sin(math.radians(deg)), y, math.cos(math.radians(deg))])
    return d / np.linalg.norm(d)


def _line(start, direction, length, step=1.0):
    return np.asarray(start, float) + np.outer(np.arange(0.0, length + 1e-9, step), direction)


def y_tree(root_r=2.5, daughter_r=1.5) -> VesselTree:
    """Root along +z to the origin (radius 2.5), two daughters at +-35 deg of the same radius (1.5)."""
    return VesselTree('y', Insertion([0, 0, -35], UP),
                      (Branch(0, None, _line([0, 0, -40], UP, 40.0), root_r),
                       Branch(1, 0, _line([0, 0, 0], _dir(35), 30.0), daughter_r),
                       Branch(2, 0, _line([0, 0, 0], _dir(-35), 30.0), daughter_r)),
                      (Target('T1', 1, 25.0 * _dir(35)), Target('T2', 2, 25.0 * _dir(-35))))


J2_ARC = 12.5          # in the chain, branch 3 leaves branch 1 this far along it (mid-segment)


def chain_tree() -> VesselTree:
    """The Y, and branch 3 (radius 0.8) leaving daughter 1 at 12.5 mm: two bifurcations on the path to T3."""
    y = y_tree()
    j = J2_ARC * _dir(35)
    b3 = Branch(3, 1, _line(j, _dir(35, 1.0), 20.0), 0.8)
    return VesselTree('chain', y.insertion, y.branches + (b3,),
                      y.targets + (Target('T3', 3, j + 15.0 * _dir(35, 1.0)),))


def observe(tree, target, s_tip):
    """Observation of a fresh builder for a wire lying on the path centerline with its tip at arc ``s_tip``."""
    b = ObservationBuilder(tree, target, TIP_MM, 0.01)
    s = np.concatenate([np.arange(s_tip - 20.0, s_tip, 0.25), [s_tip]])
    return b, b.update(b.path.point_at(s), None, 0.0)


@pytest.mark.unit
def test_the_observation_moves_on_one_child_diameter_past_the_bifurcation():
    tree = y_tree()
    b, _ = observe(tree, 'T1', 20.0)
    s_j, diameter = b.path.junction_arc_mm[0], b.path.junctions[0].diameter_mm
    assert s_j == pytest.approx(40.0) and diameter == pytest.approx(3.0)     # the daughter's, not the root's 5.0
    for frac in (0.0, 0.3, 0.6, 1 - SIDE):
        _, ob = observe(tree, 'T1', s_j + frac * diameter)
        assert ob.next_junction == 0, f'switched already {frac} diameters past the bifurcation'
        assert ob.past_junction_diameters == pytest.approx(frac, abs=1e-6)
    _, ob = observe(tree, 'T1', s_j + (1 + SIDE) * diameter)
    assert ob.next_junction == 1 and ob.omega == 0.0 and math.isnan(ob.past_junction_diameters)


@pytest.mark.unit
def test_the_switch_is_where_the_judge_fails_a_wrong_branch_entry():
    """The same distance past the bifurcation: the observation moves on along the path exactly where the judge,
    for the tip gone that far into the wrong daughter instead, calls the episode a failure."""
    tree = y_tree()
    judge = EpisodeJudge(tree, 'T1', 0.0)
    b, _ = observe(tree, 'T1', 20.0)
    s_j, diameter = b.path.junction_arc_mm[0], b.path.junctions[0].diameter_mm
    wrong = _dir(-35)
    for frac in (1 - SIDE, 1 + SIDE):
        _, ob = observe(tree, 'T1', s_j + frac * diameter)
        verdict = judge.evaluate(frac * diameter * wrong, False, 1.0)
        assert (ob.next_junction == 1) == (verdict.outcome == 'failure'), (frac, ob.next_junction, verdict)
        assert verdict.outcome == ('failure' if frac > 1 else 'running')


@pytest.mark.unit
def test_the_switch_at_the_second_bifurcation_uses_its_own_child_diameter():
    tree = chain_tree()
    b, _ = observe(tree, 'T3', 20.0)
    assert len(b.path.junctions) == 2
    s1, s2 = b.path.junction_arc_mm
    d1, d2 = (j.diameter_mm for j in b.path.junctions)
    assert (d1, d2) == (pytest.approx(3.0), pytest.approx(1.6))
    assert s2 - s1 == pytest.approx(J2_ARC)
    _, ob = observe(tree, 'T3', s1 + (1 + SIDE) * d1)
    assert ob.next_junction == 1
    assert ob.past_junction_diameters == pytest.approx((s1 + (1 + SIDE) * d1 - s2) / d2, abs=1e-6)
    _, ob = observe(tree, 'T3', s2 + (1 - SIDE) * d2)
    assert ob.next_junction == 1 and ob.past_junction_diameters == pytest.approx(1 - SIDE, abs=1e-6)
    _, ob = observe(tree, 'T3', s2 + (1 + SIDE) * d2)
    assert ob.next_junction == 2


# ---------------------------------------------------------------------------------------- lambda and zeta
#: the path polyline and the straight wires here are exact: only round-off
ATOL = 1e-9
#: zeta's tangents are chords (+-0.5 mm of wire, +-1 mm of centerline) of straight pieces here: exact up to round-off
ZETA_ATOL = 1e-6


def _straight_wire(tip_z: float) -> np.ndarray:
    return np.stack([np.zeros(81), np.zeros(81), tip_z + np.linspace(-20.0, 0.0, 81)], axis=1)


@pytest.mark.unit
def test_lambda_is_the_distance_to_a_goal_two_daughter_diameters_past_the_bifurcation():
    tree = y_tree()
    goal = 2.0 * 3.0 * _dir(35)                     # 6 mm along daughter 1 from the origin (the bifurcation)
    b = ObservationBuilder(tree, 'T1', TIP_MM, 0.01)
    first = b.update(_straight_wire(-8.0), None, 0.0)
    lam0 = np.linalg.norm(np.array([0.0, 0.0, -8.0]) - goal)
    assert first.lambda_t == pytest.approx(1.0)
    ob = b.update(_straight_wire(-3.0), None, 0.0)
    assert ob.lambda_t == pytest.approx(np.linalg.norm(np.array([0.0, 0.0, -3.0]) - goal) / lam0, abs=ATOL)
    # drawn far back: the distance grows past twice the entrance distance, lambda stays at its clip (2)
    far = b.update(_straight_wire(-33.0), None, 0.0)
    assert np.linalg.norm(np.array([0.0, 0.0, -33.0]) - goal) / lam0 > 2.0
    assert far.lambda_t == 2.0 and far.vector[6] == pytest.approx(2.0)


@pytest.mark.unit
def test_zeta_looks_one_local_diameter_downstream():
    """A straight wire up the root, tip 3 mm before the bifurcation: one root diameter (5 mm) downstream is 2 mm
    into daughter 1, so the tip's zeta is cos 35 deg; the points L/2 and L back look at the root still (zeta 1)."""
    tree = y_tree()
    b = ObservationBuilder(tree, 'T1', TIP_MM, 0.01)
    ob = b.update(_straight_wire(-3.0), None, 0.0)
    n = b.config.n_tip_points
    zeta = ob.vector[:n]
    assert zeta[0] == pytest.approx(math.cos(math.radians(35)), abs=ZETA_ATOL)
    assert zeta[2] == pytest.approx(1.0, abs=ZETA_ATOL)
