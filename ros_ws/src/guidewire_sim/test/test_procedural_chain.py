"""Two procedural Ys in series (ChainedVariation): topology, a rigid C1 join, the motion bound, clearance."""
from __future__ import annotations

import math

import numpy as np
import pytest

from guidewire_sim.core.anatomy.procedural import (
    BifurcationGeometry,
    BifurcationSet,
    ShapeVariation,
    ShapeVariationConfig,
)
from guidewire_sim.core.anatomy.procedural_chain import ChainedVariation

pytestmark = pytest.mark.unit


@pytest.fixture(scope='module')
def sets():
    return BifurcationSet(), BifurcationSet(geometry=BifurcationGeometry(inlet_length_mm=12.0))


def _chain(sets, outlet=1, roll=0.7, subsets=(3, 8), period_s=3.0):
    first = ShapeVariation(sets[0].subsets[subsets[0]], ShapeVariationConfig(period_s=period_s, seed=1))
    second = ShapeVariation(sets[1].subsets[subsets[1]], ShapeVariationConfig(period_s=period_s, seed=2))
    return first, second, ChainedVariation(first, second, outlet, roll)


@pytest.mark.parametrize('outlet', [1, 2])
def test_topology_and_targets(sets, outlet):
    _, _, chain = _chain(sets, outlet)
    tree = chain.tree
    assert [b.parent for b in tree.branches] == [None, 0, 0, outlet, outlet]
    assert {t.name: t.branch for t in tree.targets} == {'T1': 3 - outlet, 'T2': 3, 'T3': 4}
    assert tree.bifurcations_to('T1') == 1
    assert tree.bifurcations_to('T2') == tree.bifurcations_to('T3') == 2
    assert tree.target_path('T3') == [0, outlet, 4]
    # the rest shape is the motion at t = 0, point for point
    np.testing.assert_allclose(chain.points_at(0.0), tree.all_points(), atol=1e-12)


@pytest.mark.parametrize('t_s', [0.0, 0.37, 1.9])
def test_second_y_is_placed_rigidly_with_a_c1_join(sets, t_s):
    first, second, chain = _chain(sets, outlet=2, roll=-1.3)
    parts = np.split(chain.points_at(t_s), np.cumsum(chain.counts)[:-1])
    y1 = np.split(first.points_at(t_s), np.cumsum(first.counts)[:-1])
    y2 = np.split(second.points_at(t_s), np.cumsum(second.counts)[:-1])
    # Y1 is untouched; outlet 2 continues with Y2's inlet (its first point dropped, it is the join)
    np.testing.assert_allclose(parts[0], y1[0], atol=1e-12)
    np.testing.assert_allclose(parts[1], y1[1], atol=1e-12)
    np.testing.assert_allclose(parts[2][:len(y1[2])], y1[2], atol=1e-12)
    placed = np.vstack([parts[2][len(y1[2]) - 1:], parts[3], parts[4]])
    local = np.vstack([y2[0], y2[1], y2[2]])
    # rigid: every pairwise distance of Y2 is kept
    d_placed = np.linalg.norm(placed[:, None] - placed[None], axis=2)
    d_local = np.linalg.norm(local[:, None] - local[None], axis=2)
    np.testing.assert_allclose(d_placed, d_local, atol=1e-9)
    # C1: the segment before the join and the one after it turn by no more than the shape's own segments do
    join = len(y1[2]) - 1
    seg = np.diff(parts[2], axis=0)
    seg /= np.linalg.norm(seg, axis=1)[:, None]
    turn = np.degrees(np.arccos(np.clip(np.sum(seg[1:] * seg[:-1], axis=1), -1, 1)))
    assert turn[join - 1] <= max(1.5 * float(np.max(np.delete(turn, join - 1))), 1.0)


def test_displacement_bound_holds_between_samples(sets):
    _, _, chain = _chain(sets)
    rest = chain.tree.all_points()
    rng = np.random.default_rng(0)
    worst = max(float(np.linalg.norm(chain.points_at(t) - rest, axis=1).max()) for t in rng.uniform(0, 6.0, 200))
    assert 0.0 < worst <= chain.max_displacement_mm


def test_clearance_is_the_closest_approach_of_the_second_y(sets):
    """Brute force over the same instants: the second Y's outlets never come closer to Y1's other outlet (past
    the junction zone) than the reported clearance."""
    for roll in np.linspace(-math.pi, math.pi, 5):
        _, _, chain = _chain(sets, outlet=1, roll=roll)
        closest = math.inf
        for t in np.linspace(0.0, 3.0, 16, endpoint=False):
            parts = np.split(chain.points_at(t), np.cumsum(chain.counts)[:-1])
            other = parts[2]
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(other, axis=0), axis=1))])
            y2 = np.vstack([parts[3], parts[4]])
            closest = min(closest, float(np.linalg.norm(y2[:, None] - other[s > 15.0][None], axis=2).min()))
        assert 0.0 < chain.clearance_mm <= closest + 1e-9


def test_inputs_are_checked(sets):
    first, second, _ = _chain(sets)
    with pytest.raises(ValueError, match='outlet'):
        ChainedVariation(first, second, 3, 0.0)
    other = ShapeVariation(sets[1].subsets[0], ShapeVariationConfig(period_s=5.0, seed=2))
    with pytest.raises(ValueError, match='period'):
        ChainedVariation(first, other, 1, 0.0)
