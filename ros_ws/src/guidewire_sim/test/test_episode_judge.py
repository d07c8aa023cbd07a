"""The episode judge's failure distance (ARCHITECTURE.md "Episode outcome"), probed just inside and just beyond it.

Failure when the tip is more than one vessel diameter past a bifurcation into a branch off the path (the diameter of
the wrong branch at its start, measured from where that branch leaves the path), or more than one diameter (of the
path branch just past the junction) along a path branch beyond the junction of the next path branch.

The tree has every diameter different, so a limit taken from the wrong vessel (or a radius for a diameter) moves:

    branch 0  root, along +z to the origin, radius 2.0
    branch 1  path, from the origin at 30 deg in x-z, radius tapering 1.6 -> 1.2 over its 40 mm
    branch 2  wrong daughter at the origin, at -40 deg in x-z, radius 1.0
    branch 3  target branch, leaving branch 1 at 15.5 mm (mid-segment), 45 deg out of plane, radius 0.8 (target T3)
    branch 4  child of branch 2 leaving it at 1 mm, radius 0.9 (a wrong subtree entered near its root)
"""
import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree
from guidewire_sim.core.episode import EpisodeJudge

#: relative distance either side of a limit at which the verdict must be the one of that side
SIDE = 0.02

D1 = np.array([math.sin(math.radians(30)), 0.0, math.cos(math.radians(30))])
D2 = np.array([-math.sin(math.radians(40)), 0.0, math.cos(math.radians(40))])
D3 = (D1 + np.array([0.0, 1.0, 0.0])) / math.sqrt(2.0)
D4 = np.array([0.0, 1.0, 0.0])
J3_ARC = 15.5                 # branch 3 leaves branch 1 here (segment 15, t = 0.5)
J4_ARC = 1.0                  # branch 4 leaves branch 2 here
R1 = np.linspace(1.6, 1.2, 41)


def _line(start, direction, length, step=1.0):
    return np.asarray(start, float) + np.outer(np.arange(0.0, length + 1e-9, step), direction)


@pytest.fixture(scope='module')
def tree():
    j3 = J3_ARC * D1
    j4 = J4_ARC * D2
    branches = (Branch(0, None, _line([0, 0, -40], [0, 0, 1], 40.0), 2.0),
                Branch(1, 0, _line([0, 0, 0], D1, 40.0), R1),
                Branch(2, 0, _line([0, 0, 0], D2, 30.0), 1.0),
                Branch(3, 1, _line(j3, D3, 20.0), 0.8),
                Branch(4, 2, _line(j4, D4, 10.0), 0.9))
    return VesselTree('judge', Insertion([0, 0, -35], [0, 0, 1]), branches,
                      (Target('T3', 3, j3 + 12.0 * D3), Target('T2', 2, 20.0 * D2)))


@pytest.fixture(scope='module')
def judge(tree):
    j = EpisodeJudge(tree, 'T3', 0.0)
    assert j.path == [0, 1, 3]
    return j


def _verdict(judge, tip, shift=np.zeros(3)):
    points = judge.tree.all_points() + shift
    return judge.evaluate(np.asarray(tip, float) + shift, False, 1.0, points)


@pytest.mark.unit
@pytest.mark.parametrize('shift', [(0.0, 0.0, 0.0), (3.0, -2.0, 1.5)], ids=['rest', 'moved'])
def test_entering_a_wrong_branch_fails_one_wrong_branch_diameter_past_the_junction(judge, shift):
    limit = 2.0 * 1.0                                   # branch 2's diameter at its start
    shift = np.asarray(shift)
    assert _verdict(judge, (1 - SIDE) * limit * D2, shift).outcome == 'running'
    v = _verdict(judge, (1 + SIDE) * limit * D2, shift)
    assert v.outcome == 'failure'
    assert v.reason == f'tip {(1 + SIDE) * limit:.1f} mm into branch 2 (off the path to T3; limit {limit:.1f} mm)'


@pytest.mark.unit
def test_a_wrong_subtree_is_measured_from_where_it_leaves_the_path(judge):
    """A tip in branch 4 (child of the wrong branch 2): the distance and limit are those of branch 2 at the path
    junction (the origin, 2.0 mm), not of branch 4 at its own junction (0.9 mm radius)."""
    j4 = J4_ARC * D2
    # along branch 4: |tip| = sqrt(1 + a^2); beyond 2.0 mm from the origin but only 1.5 mm along branch 4
    a = math.sqrt(((1 + SIDE) * 2.0) ** 2 - J4_ARC ** 2)
    assert a < 2.0 * 0.9
    v = _verdict(judge, j4 + a * D4)
    assert v.outcome == 'failure' and 'into branch 4' in v.reason and 'limit 2.0 mm' in v.reason
    b = math.sqrt(((1 - SIDE) * 2.0) ** 2 - J4_ARC ** 2)
    assert _verdict(judge, j4 + b * D4).outcome == 'running'


@pytest.mark.unit
@pytest.mark.parametrize('shift', [(0.0, 0.0, 0.0), (-1.0, 2.5, 4.0)], ids=['rest', 'moved'])
def test_going_on_along_a_path_branch_past_the_next_junction_fails_one_diameter_beyond_it(judge, shift):
    """Path [0, 1, 3]: a tip that stays in branch 1 past the junction of branch 3 has passed the turn; the limit is
    branch 1's diameter at the point after the junction (2 x R1[16], the branch tapers)."""
    shift = np.asarray(shift)
    limit = 2.0 * R1[16]
    assert limit != pytest.approx(2.0 * R1[0]) and limit != pytest.approx(2.0 * 0.8)
    inside = _verdict(judge, (J3_ARC + (1 - SIDE) * limit) * D1, shift)
    assert inside.outcome == 'running'
    v = _verdict(judge, (J3_ARC + (1 + SIDE) * limit) * D1, shift)
    assert v.outcome == 'failure'
    assert v.reason == (f'tip {(1 + SIDE) * limit:.1f} mm along branch 1 past the junction of branch 3 '
                        f'(limit {limit:.1f} mm)')
    # before that junction nothing is judged, however far along branch 1 the tip is
    assert _verdict(judge, (J3_ARC - 0.2) * D1, shift).outcome == 'running'
    assert _verdict(judge, 5.0 * D1, shift).outcome == 'running'
    # the target branch itself is the path: deep in it, short of the target, is no failure
    assert _verdict(judge, J3_ARC * D1 + 6.0 * D3, shift).outcome == 'running'


@pytest.mark.unit
def test_the_last_path_branch_has_no_junction_limit(tree):
    """Past the last path junction (T2 is on branch 2): going on along branch 2 beyond branch 4's junction is the
    path, and the tip in branch 1 (off the path) fails one branch-1 diameter (3.2 mm) past the origin."""
    judge = EpisodeJudge(tree, 'T2', 0.0)
    assert judge.path == [0, 2]
    assert _verdict(judge, 10.0 * D2).outcome == 'running'
    assert _verdict(judge, (1 - SIDE) * 3.2 * D1).outcome == 'running'
    assert _verdict(judge, (1 + SIDE) * 3.2 * D1).outcome == 'failure'


@pytest.mark.unit
def test_the_time_limit_is_three_times_the_path_at_20_mm_s(judge, tree):
    """Path to T3: insertion (z = -35) to the origin, 15.5 mm along branch 1, 12 mm along branch 3: 62.5 mm, so
    3 x 62.5 / 20 = 9.375 s; a short path gets the 5 s floor."""
    assert judge.path_length_mm == pytest.approx(35.0 + J3_ARC + 12.0)
    assert judge.time_limit_s == pytest.approx(3.0 * judge.path_length_mm / 20.0)
    assert judge.evaluate(tree.insertion.point, False, judge.time_limit_s - 0.01).outcome == 'running'
    assert judge.evaluate(tree.insertion.point, False, judge.time_limit_s).outcome == 'timeout'
    near = VesselTree('short', Insertion([0, 0, -3], [0, 0, 1]), tree.branches, (Target('T0', 0, [0, 0, -1]),))
    assert EpisodeJudge(near, 'T0').time_limit_s == 5.0


@pytest.mark.unit
def test_a_jam_is_that_many_non_converged_steps_in_a_row():
    from guidewire_sim.core.episode import JamWatch, Verdict
    watch = JamWatch(3)
    running = Verdict('running')
    for converged in (False, False, True, False, False):           # a converged step starts the count again
        assert watch.update(running, converged, 0.01).outcome == 'running'
    v = watch.update(running, False, 0.01)
    assert v.outcome == 'timeout' and 'no converged simulator step for 3 steps' in v.reason
    assert watch.update(Verdict('success', 'done'), False, 0.01).outcome == 'success'   # a verdict stands


def test_vectorised_closest_points_equal_the_per_branch_ones_on_moved_vessels(tree):
    """The judge's one-pass closest point of every branch is the per-branch function's, bit for bit, on
    centerlines moved off the rest tree (the simulator's moving vessels)."""
    from guidewire_sim.core.anatomy.ct_trees import build_anatomy
    from guidewire_sim.core.episode import _closest_on_polyline
    rng = np.random.default_rng(7)
    for t in (build_anatomy('ybif'), tree):
        judge = EpisodeJudge(t, t.targets[0].name, 10.0)
        rest = t.all_points()
        for _ in range(50):
            pts = rest + rng.normal(0.0, 0.5, rest.shape)
            q = rng.uniform(rest.min(0) - 5.0, rest.max(0) + 5.0)
            got = judge._closest_per_branch(pts, q)
            for bid, branch_pts in judge.branches_at(pts).items():
                assert got[bid] == _closest_on_polyline(branch_pts, q)
