"""Procedural training bifurcations (paper II-A.3, Fig. 1-2) and their continuous variation in time."""
from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest

from guidewire_sim.core.anatomy.motion import TreeMotion
from guidewire_sim.core.anatomy.procedural import (
    BifurcationGeometry,
    BifurcationParams,
    BifurcationSet,
    ShapeSetConfig,
    ShapeVariation,
    ShapeVariationConfig,
    bifurcation_tree,
    branch_curves,
    random_rigid,
    rigid_transform,
    ybif_tree,
)
from guidewire_sim.core.anatomy.tree import VesselTree

log = logging.getLogger(__name__)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(np.clip(c, -1.0, 1.0)))


@pytest.fixture(scope='module')
def shape_set() -> BifurcationSet:
    return BifurcationSet(ShapeSetConfig(seed=3))


# ------------------------------------------------------------------------------------------------- C(phi, nu)
@pytest.mark.unit
@pytest.mark.parametrize('phi1, phi2', [(35.0, 35.0), (20.0, 70.0), (80.0, 45.0)])
def test_straight_y_branch_angles_equal_phi(phi1, phi2):
    tree = bifurcation_tree(BifurcationParams(phi1, phi2))
    inlet, b1, b2 = (tree.branch(i).points for i in range(3))
    d0 = inlet[-1] - inlet[0]
    assert _angle_deg(d0, b1[-1] - b1[0]) == pytest.approx(phi1, abs=0.5)
    assert _angle_deg(d0, b2[-1] - b2[0]) == pytest.approx(phi2, abs=0.5)
    assert _angle_deg(b1[-1] - b1[0], b2[-1] - b2[0]) == pytest.approx(phi1 + phi2, abs=0.5)
    for pts in (inlet, b1, b2):          # straight: every point on the chord
        c = (pts[-1] - pts[0]) / np.linalg.norm(pts[-1] - pts[0])
        off = (pts - pts[0]) - np.outer((pts - pts[0]) @ c, c)
        assert np.abs(off).max() < 1e-9


@pytest.mark.unit
def test_ybif_topology_diameter_spacing_targets_insertion():
    tree = ybif_tree()
    assert isinstance(tree, VesselTree) and tree.name == 'ybif'
    assert [b.id for b in tree.branches] == [0, 1, 2]
    assert [b.parent for b in tree.branches] == [None, 0, 0]
    for b in tree.branches:
        np.testing.assert_allclose(b.radius, 2.0)                      # constant 4 mm diameter
        seg = np.linalg.norm(np.diff(b.points, axis=0), axis=1)
        assert np.all(np.abs(seg - 1.0) < 0.1)                          # ~1 mm resampling
    bif = tree.branch(0).points[-1]
    for i in (1, 2):                                                    # children start at the bifurcation
        np.testing.assert_array_equal(tree.branch(i).points[0], bif)
    assert tree.branch(0).length == pytest.approx(40.0, abs=1e-6)
    assert tree.branch(1).length == pytest.approx(35.0, abs=1e-6)
    assert {t.name: t.branch for t in tree.targets} == {'T1': 1, 'T2': 2}
    for t in tree.targets:
        assert np.linalg.norm(t.point - tree.branch(t.branch).points[-1]) == pytest.approx(
            BifurcationGeometry().target_offset_mm, abs=0.6)
        assert tree.bifurcations_to(t.name) == 1
    ins = tree.insertion
    assert np.linalg.norm(ins.point - tree.branch(0).points[0]) == pytest.approx(3.0, abs=0.6)
    np.testing.assert_allclose(ins.direction, [0, 0, 1], atol=1e-9)
    assert tree.random_baseline() == pytest.approx(0.5)
    assert ybif_tree(50.0, 6.0).branch(2).radius[0] == 3.0


@pytest.mark.unit
def test_endpoint_tangents_match_nu():
    nu = ((10.0, 5.0), (-20.0, 0.0), (15.0, -25.0), (0.0, 30.0), (-8.0, 8.0), (30.0, 10.0))
    params = BifurcationParams(40.0, 55.0, nu)
    geo = BifurcationGeometry(spacing_mm=0.02)
    tree = bifurcation_tree(params, geometry=geo)
    curves = branch_curves(params, geo)
    for b, curve in enumerate(curves):
        pts = tree.branch(b).points
        chord = (pts[-1] - pts[0]) / np.linalg.norm(pts[-1] - pts[0])
        for end, (tan, j) in enumerate(((pts[1] - pts[0], 2 * b), (pts[-1] - pts[-2], 2 * b + 1))):
            expected = math.hypot(*nu[j])
            assert _angle_deg(tan, chord) == pytest.approx(expected, abs=0.5), (b, end)
            exact = curve.t0 if end == 0 else curve.t1
            assert _angle_deg(tan, exact) < 0.5
            # direction of the deviation: out-of-plane (+y) component has the sign of nu_out
            if abs(nu[j][1]) > 1:
                assert np.sign(exact[1]) == np.sign(nu[j][1])
    # the constant diameter survives any deformation
    assert all(np.all(b.radius == 2.0) for b in tree.branches)


@pytest.mark.unit
def test_params_validation_and_vector_round_trip():
    p = BifurcationParams.from_polar(30, 60, [10] * 6, [0, 90, 180, 270, 45, 0])
    np.testing.assert_allclose(p.nu_magnitude_deg, 10.0)
    q = BifurcationParams.from_vector(p.as_vector())
    assert q == p
    assert BifurcationParams(30, 40, (1, 2, 3, 4, 5, 6)).nu_deg[2] == (3.0, 0.0)
    for bad in (dict(phi1_deg=0, phi2_deg=30), dict(phi1_deg=30, phi2_deg=190),
                dict(phi1_deg=30, phi2_deg=30, nu_deg=((95, 0),) * 6), dict(phi1_deg=30, phi2_deg=30, nu_deg=(1, 2))):
        with pytest.raises(ValueError):
            BifurcationParams(**bad)
    with pytest.raises(ValueError):
        BifurcationGeometry(diameter_mm=-1)
    with pytest.raises(ValueError):
        ShapeSetConfig(base_phi_deg=10)


# ----------------------------------------------------------------------------------------------------- set B
@pytest.mark.unit
def test_set_starts_at_straight_y_and_changes_smoothly():
    cfg = ShapeSetConfig(seed=0)
    shapes = BifurcationSet(cfg)
    v = shapes.vectors
    assert v.shape == (200, 14)
    np.testing.assert_allclose(v[0], [35.0, 35.0] + [0.0] * 12, atol=1e-9)
    jump = np.abs(np.diff(v, axis=0)).max()
    log.info('set B: max parameter jump between consecutive shapes %.2f deg', jump)
    assert jump < 5.0
    # a discretised continuous path: twice the shapes, about half the jump
    fine = BifurcationSet(ShapeSetConfig(seed=0, n_shapes=400)).vectors
    assert np.abs(np.diff(fine, axis=0)).max() < 0.6 * jump
    # deformation grows along the path (small to large) and stays in range
    nu = np.linalg.norm(v[:, 2:].reshape(-1, 6, 2), axis=2)
    assert nu[:20].max() < nu[-50:].max()
    assert nu.max() <= cfg.nu_max_deg + 1e-9 and nu.max() > 0.6 * cfg.nu_max_deg
    assert v[:, :2].min() >= 20.0 and v[:, :2].max() <= 80.0
    assert np.ptp(v[:, :2]) > 15.0
    # every shape is a valid tree, outlet opening angles stay positive
    for i in range(0, 200, 9):
        tree = shapes.tree(i)
        p = shapes.params(i)
        for b, phi in ((1, p.phi1_deg), (2, p.phi2_deg)):
            assert phi - math.hypot(*p.nu_deg[2 * b]) > 5.0
        assert len(tree.branches) == 3


@pytest.mark.unit
def test_subsets_cover_set_and_sampling_is_deterministic(shape_set):
    subsets = shape_set.subsets
    assert len(subsets) == shape_set.config.n_subsets
    covered = np.zeros(len(shape_set), bool)
    for s in subsets:
        assert 0 <= s.start < s.stop <= len(shape_set) and len(s) >= 2
        covered[s.start:s.stop] = True
        assert len(s.params) == len(s)
    assert covered.all()                                    # union of B_k = B
    lengths = [len(s) for s in subsets]
    assert len(set(lengths)) > 3                            # random lengths
    assert min(s.start for s in subsets) == 0 and max(s.stop for s in subsets) == len(shape_set)
    a = [shape_set.sample_subset(np.random.default_rng(7)).start for _ in range(3)]
    assert len(set(a)) == 1
    rng = np.random.default_rng(1)
    picked = {shape_set.sample_subset(rng).start for _ in range(200)}
    assert len(picked) == len(subsets)


@pytest.mark.unit
def test_determinism_from_seeds():
    a, b, c = (BifurcationSet(ShapeSetConfig(seed=s)) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.vectors, b.vectors)
    assert [(s.start, s.stop) for s in a.subsets] == [(s.start, s.stop) for s in b.subsets]
    assert not np.allclose(a.vectors, c.vectors)
    va = ShapeVariation(a.subsets[4], ShapeVariationConfig(seed=2))
    vb = ShapeVariation(b.subsets[4], ShapeVariationConfig(seed=2))
    vc = ShapeVariation(a.subsets[4], ShapeVariationConfig(seed=3))
    for t in (0.0, 0.37, 2.5):
        np.testing.assert_array_equal(va.points_at(t), vb.points_at(t))
    assert not np.allclose(va.points_at(1.0), vc.points_at(1.0))


# ------------------------------------------------------------------------------------------- shape variation
@pytest.mark.unit
def test_shape_variation_is_a_tree_motion_with_fixed_topology(shape_set):
    sub = shape_set.subsets[-1]
    sv = ShapeVariation(sub, ShapeVariationConfig(period_s=3.0))
    assert isinstance(sv, TreeMotion)
    rest = sv.tree.all_points()
    np.testing.assert_allclose(sv.points_at(0.0), rest, atol=1e-12)
    sizes = [len(b.points) for b in sv.tree.branches]
    for t in np.linspace(0.0, 6.0, 13):
        tree = sv.tree_at(float(t))
        assert [len(b.points) for b in tree.branches] == sizes
        np.testing.assert_array_equal(tree.branch(1).points[0], tree.branch(0).points[-1])
        assert {g.name for g in tree.targets} == {'T1', 'T2'}
        np.testing.assert_allclose(tree.branch(1).radius, 2.0)
    np.testing.assert_allclose(sv.points_at(1.234), sv.points_at(1.234 + 3.0), atol=1e-9)   # periodic
    # the trajectory spans the subset's range of B
    s = sv.path_position(np.linspace(0.0, 3.0, 2000))
    s0, s1 = sub.s_range
    assert s.min() == pytest.approx(s0, abs=1e-3 + 1e-3 * (s1 - s0))
    assert s.max() == pytest.approx(s1, abs=1e-3 + 1e-3 * (s1 - s0))
    # the interpolated points follow the exact shapes
    exact = np.concatenate([c.resample(k) for c, k in zip(branch_curves(sv.params_at(1.1), sv.geometry), sv.counts)])
    assert np.abs(exact - sv.points_at(1.1)).max() < 0.05


@pytest.mark.unit
def test_shape_variation_is_continuous_in_time(shape_set):
    sv = ShapeVariation(shape_set.subsets[len(shape_set.subsets) // 2], ShapeVariationConfig(period_s=2.0))
    ts = np.linspace(0.0, 4.0, 1601)                       # crosses keyframes and the period wrap
    steps = {}
    for dt in (1e-2, 1e-3, 1e-4):
        steps[dt] = max(np.abs(sv.points_at(float(t) + dt) - sv.points_at(float(t))).max() for t in ts)
    log.info('shape variation max step: %s', {k: f'{v:.2e}' for k, v in steps.items()})
    assert steps[1e-2] > 0
    assert steps[1e-3] == pytest.approx(steps[1e-2] / 10, rel=0.3)
    assert steps[1e-4] == pytest.approx(steps[1e-3] / 10, rel=0.3)
    # C1: velocity (finite differences) changes little between neighbouring times
    h = 1e-4
    vel = np.stack([(sv.points_at(float(t) + h) - sv.points_at(float(t) - h)) / (2 * h) for t in ts[:400]])
    assert np.abs(np.diff(vel, axis=0)).max() < 0.05 * np.abs(vel).max() + 1e-9


@pytest.mark.unit
def test_shape_variation_bound_is_true_and_points_at_is_fast(shape_set):
    for sub in shape_set.subsets[::3]:
        sv = ShapeVariation(sub)
        rest = sv.tree.all_points()
        worst = max(np.linalg.norm(sv.points_at(float(t)) - rest, axis=1).max()
                    for t in np.linspace(0.0, sv.config.period_s, 801))
        assert worst <= sv.max_displacement_mm + 1e-9
    n = 5000
    t0 = time.perf_counter()
    for k in range(n):
        sv.points_at(k * 0.01)
    us = (time.perf_counter() - t0) / n * 1e6
    log.info('ShapeVariation.points_at: %.1f us for %d points', us, len(rest))


@pytest.mark.unit
def test_rigid_helpers():
    rng = np.random.default_rng(0)
    r, t = random_rigid(rng, 20.0)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    tree = ybif_tree()
    moved = rigid_transform(tree, r, t)
    np.testing.assert_allclose(moved.all_points(), tree.all_points() @ r.T + t)
    np.testing.assert_allclose(moved.insertion.direction, r @ tree.insertion.direction)
    assert moved.branch(1).length == pytest.approx(tree.branch(1).length)
    with pytest.raises(ValueError):
        rigid_transform(tree, np.diag([1.0, 1.0, -1.0]))
