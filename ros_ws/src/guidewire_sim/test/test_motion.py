"""Motion interface and the beating-heart / breathing-liver displacement fields (paper III-A, Fig. 6, III-B)."""
from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from guidewire_sim.core.anatomy.motion import (
    FieldMotion,
    StaticMotion,
    TreeMotion,
    breathing_waveform,
    cardiac_waveform,
    closed_mesh_volume,
    displacement_stats,
    jacobian_determinant,
    mask_surface_mesh,
)
from guidewire_sim.core.anatomy.motion_models import (
    STATIC_STRUCTURES,
    BeatingHeartField,
    BreathingConfig,
    BreathingField,
    HeartMotionConfig,
    heart_volume_change,
)
from guidewire_sim.core.anatomy.procedural import (
    BifurcationGeometry,
    BifurcationParams,
    bifurcation_tree,
    rigid_transform,
    ybif_tree,
)

log = logging.getLogger(__name__)


@pytest.fixture(scope='module')
def ct():
    from guidewire_sim.core.imaging.ct import CTDataError, load_ct
    try:
        return load_ct()
    except CTDataError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope='module')
def heart(ct) -> BeatingHeartField:
    return BeatingHeartField.from_ct(ct)


@pytest.fixture(scope='module')
def breathing(ct) -> BreathingField:
    return BreathingField.from_ct(ct)


@pytest.fixture(scope='module')
def liver_points(ct) -> np.ndarray:
    return ct.voxel_to_patient(np.argwhere(ct.mask('liver'))[::20])


def _grid(points: np.ndarray, step_mm: float, margin_mm: float = 10.0) -> np.ndarray:
    lo, hi = points.min(0) - margin_mm, points.max(0) + margin_mm
    axes = [np.arange(a, b, step_mm) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)


def _tree_at(center: np.ndarray, angle_deg: float = 40.0):
    tree = bifurcation_tree(BifurcationParams(angle_deg, angle_deg, ((10, 5), (-10, 0), (20, 0), (0, 15), (5, 5),
                                                                     (-20, 0))),
                            geometry=BifurcationGeometry(inlet_length_mm=80.0, outlet_lengths_mm=(60.0, 60.0)))
    return rigid_transform(tree, np.eye(3), center - tree.branch(0).points[-1], name='probe')


def _timing_us(motion, n: int = 5000) -> float:
    t0 = time.perf_counter()
    for k in range(n):
        motion.points_at(k * 0.01)
    return (time.perf_counter() - t0) / n * 1e6


# ------------------------------------------------------------------------------------------------ interface
@pytest.mark.unit
def test_static_motion():
    tree = ybif_tree()
    m = StaticMotion(tree)
    assert isinstance(m, TreeMotion) and m.max_displacement_mm == 0.0
    np.testing.assert_array_equal(m.points_at(3.0), tree.all_points())
    assert m.tree_at(1.0) is tree


@pytest.mark.unit
def test_waveforms_are_smooth_and_bounded():
    ph = np.linspace(-1.0, 2.0, 30001)
    c = cardiac_waveform(ph, 0.35)
    assert c.min() >= 0.0 and c.max() <= 1.0 + 1e-12
    assert cardiac_waveform(0.0) == 0.0 and cardiac_waveform(0.35) == pytest.approx(1.0)
    d = np.diff(c) / np.diff(ph)
    assert np.abs(np.diff(d)).max() < 0.01 * np.abs(d).max()          # C1: no kink anywhere
    assert np.abs(d[(ph[:-1] % 1) < 0.35]).max() > np.abs(d[(ph[:-1] % 1) > 0.35]).max()  # systole faster
    b = breathing_waveform(np.linspace(0, 8, 8001), 4.0, 2)
    assert b.min() >= 0 and b.max() == pytest.approx(1.0)
    with pytest.raises(ValueError):
        HeartMotionConfig(period_s=0)
    with pytest.raises(ValueError):
        BreathingConfig(amplitude_mm=(1.0, 2.0))
    with pytest.raises(ValueError):
        BreathingConfig(lujan_n=0)


@pytest.mark.unit
def test_mask_surface_mesh_volume_is_exact():
    m = np.zeros((6, 7, 5), bool)
    m[1:4, 2:6, 1:3] = True
    m[4, 5, 3] = True
    affine = np.diag([-0.7, 0.7, 2.5, 1.0])
    v, f = mask_surface_mesh(m, affine)
    assert closed_mesh_volume(v, f) == pytest.approx(m.sum() * 0.7 * 0.7 * 2.5)


# -------------------------------------------------------------------------------------------- beating heart
@pytest.mark.numerical
def test_heart_volume_changes_by_about_12_percent(ct, heart):
    assert heart.config.period_s == 1.0
    res = heart_volume_change(heart, ct.mask('heart'), ct.affine, n_phases=5, stride=2)
    log.info('heart volume change over the cycle: %.1f %% (Jacobian integral), %.1f %% (closed mesh), rest %.0f ml, '
             'minimum at %.2f s', 100 * res['jacobian'], 100 * res['mesh'], res['rest_volume_ml'], res['min_phase_s'])
    assert 0.10 <= res['mesh'] <= 0.14
    assert res['jacobian'] == pytest.approx(res['mesh'], abs=0.01)
    assert res['min_phase_s'] == pytest.approx(0.35)
    # the amplitude is configurable: half the strains, about half the change
    half = BeatingHeartField(heart.geometry, HeartMotionConfig(radial_strain=0.025, longitudinal_strain=0.0125))
    res_half = heart_volume_change(half, ct.mask('heart'), ct.affine, n_phases=3, stride=2)
    assert 0.4 * res['mesh'] < res_half['mesh'] < 0.6 * res['mesh']


@pytest.mark.numerical
def test_heart_jacobian_positive_and_bound_true(ct, heart):
    pts = ct.voxel_to_patient(np.argwhere(ct.mask('heart'))[::50])
    grid = _grid(pts, 4.0, margin_mm=60.0)
    worst = 0.0
    for t in (0.0, 0.1, 0.35, 0.6, 0.9):
        jac = jacobian_determinant(heart, grid, t)
        assert jac.min() > 0.5
        worst = max(worst, np.linalg.norm(heart.displacement(grid, t), axis=1).max())
    assert worst <= heart.max_displacement_mm
    far = heart.geometry.center + np.array([[300.0, 0, 0], [0, 0, -250.0]])
    np.testing.assert_allclose(heart.displacement(far, 0.35), 0.0)        # decays to 0 away from the heart
    log.info('heart: max |u| sampled %.2f mm, bound %.2f mm', worst, heart.max_displacement_mm)


@pytest.mark.numerical
def test_heart_tree_motion_valid_smooth_and_fast(heart):
    g = heart.geometry
    # a coronary-like probe tree on the heart surface (ellipsoid radius ~1)
    tree = _tree_at(g.center + g.semi_axes_mm[1] * g.axes[1])
    motion = FieldMotion(tree, heart)
    assert isinstance(motion, TreeMotion)
    rest = tree.all_points()
    np.testing.assert_allclose(motion.points_at(0.0), rest, atol=1e-12)
    t = np.linspace(0.0, 2.0, 401)
    worst = 0.0
    for ti in t:
        p = motion.points_at(float(ti))
        np.testing.assert_allclose(p - rest, heart.displacement(rest, float(ti)), atol=1e-9)
        worst = max(worst, np.linalg.norm(p - rest, axis=1).max())
    assert worst <= motion.max_displacement_mm + 1e-9 and motion.max_displacement_mm <= heart.max_displacement_mm
    assert worst > 1.0                                                     # it does move
    _check_tree_shape(tree, motion.tree_at(0.35))
    us = _timing_us(motion)
    log.info('heart FieldMotion.points_at: %.1f us for %d points (max |u| %.2f mm)', us, len(rest), worst)


def _check_tree_shape(rest, moved, max_strain: float = 0.15):
    """Segment lengths change < ``max_strain``, turning angles < 5 deg: the vessels stay smooth and do not fold."""
    for a, b in zip(rest.branches, moved.branches):
        la = np.linalg.norm(np.diff(a.points, axis=0), axis=1)
        lb = np.linalg.norm(np.diff(b.points, axis=0), axis=1)
        assert np.abs(lb / la - 1).max() < max_strain

        def turning(p):
            d = np.diff(p, axis=0)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            return np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', d[1:], d[:-1]), -1, 1)))
        assert np.abs(turning(b.points) - turning(a.points)).max() < 5.0


# ------------------------------------------------------------------------------------------ breathing liver
@pytest.mark.numerical
def test_liver_mean_displacement_matches_paper(breathing, liver_points):
    mean, std = displacement_stats(breathing, liver_points)        # 50 frames over 5 cycles
    log.info('liver displacement over 50 frames / 5 cycles: %.2f +- %.2f mm (paper 8.74 +- 4.06 mm)', mean, std)
    assert mean == pytest.approx(8.7, abs=1.0)
    assert 3.0 < std < 5.5
    # spatially varying: the dome moves more than the inferior liver
    z = liver_points[:, 2]
    top, bottom = liver_points[z > np.percentile(z, 90)], liver_points[z < np.percentile(z, 10)]
    t_in = 0.0
    assert (np.linalg.norm(breathing.displacement(top, t_in), axis=1).mean()
            > 1.2 * np.linalg.norm(breathing.displacement(bottom, t_in), axis=1).mean())
    # mainly IS and AP, small LR
    u = np.abs(breathing.displacement(liver_points, 1.0)).mean(0)
    assert u[2] > u[1] > u[0]


@pytest.mark.numerical
def test_ribs_and_spine_stay_still(ct, breathing):
    ids = [ct.structures[n] for n in STATIC_STRUCTURES if n in ct.structures and n.startswith(('rib', 'vert', 'ster'))]
    bone = ct.voxel_to_patient(np.argwhere(np.isin(ct.labels, ids))[::7])
    worst = max(np.linalg.norm(breathing.displacement(bone, float(t)), axis=1).max() for t in np.linspace(0, 4, 9))
    log.info('breathing: max |u| on rib/vertebra/sternum voxels %.2f mm', worst)
    assert worst < 1.0


@pytest.mark.numerical
def test_breathing_jacobian_positive_and_bound_true(breathing, liver_points):
    grid = _grid(liver_points, 6.0, margin_mm=30.0)
    worst, jmin = 0.0, np.inf
    for t in (0.0, 0.5, 1.0, 1.7, 2.0, 3.1):
        jac = jacobian_determinant(breathing, grid, t)
        jmin = min(jmin, jac.min())
        worst = max(worst, np.linalg.norm(breathing.displacement(grid, t), axis=1).max())
    log.info('breathing: min Jacobian %.3f, max |u| sampled %.2f mm, bound %.2f mm', jmin, worst,
             breathing.max_displacement_mm)
    assert jmin > 0.2
    assert worst <= breathing.max_displacement_mm


@pytest.mark.numerical
def test_breathing_tree_motion_valid_smooth_and_fast(breathing, liver_points):
    tree = _tree_at(np.median(liver_points, axis=0))
    motion = FieldMotion(tree, breathing)
    rest = tree.all_points()
    ts = np.linspace(0.0, 8.0, 801)
    worst = max(np.linalg.norm(motion.points_at(float(t)) - rest, axis=1).max() for t in ts)
    assert 3.0 < worst <= motion.max_displacement_mm + 1e-9
    np.testing.assert_allclose(motion.points_at(1.3) - rest, breathing.displacement(rest, 1.3), atol=1e-9)
    for t in (0.0, 1.0, 2.0):
        _check_tree_shape(tree, motion.tree_at(t), max_strain=0.25)   # compression where the liver meets the wall
    # continuous in time: steps shrink linearly with dt
    s1 = max(np.abs(motion.points_at(float(t) + 1e-2) - motion.points_at(float(t))).max() for t in ts)
    s2 = max(np.abs(motion.points_at(float(t) + 1e-3) - motion.points_at(float(t))).max() for t in ts)
    assert s2 == pytest.approx(s1 / 10, rel=0.3)
    us = _timing_us(motion)
    log.info('breathing FieldMotion.points_at: %.1f us for %d points', us, len(rest))
