"""C-arm geometry (paper II-B): the projection matrix against an independent ray/detector-plane computation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from guidewire_sim.core.imaging.carm import CArm, CArmConfig

#: pixel agreement between two exact computations (float64 round-off only)
EXACT_PX = 1e-7

POSES = [(0.0, 0.0), (30.0, 0.0), (-45.0, 0.0), (0.0, 25.0), (35.0, -20.0), (-60.0, 30.0), (120.0, 10.0)]


def independent_pixels(cfg: CArmConfig, points: np.ndarray) -> np.ndarray:
    """Pixels by intersecting the source->point rays with the detector plane, in detector axes built from the
    clinical conventions: beam d towards the detector, image up = patient superior projected on the detector."""
    a, b = math.radians(cfg.lao_deg), math.radians(cfg.cranial_deg)
    d = np.array([-math.sin(a) * math.cos(b), math.cos(a) * math.cos(b), math.sin(b)])
    iso = np.array(cfg.isocenter_mm)
    src = iso - cfg.source_to_isocenter_mm * d
    centre = src + cfg.source_to_detector_mm * d
    up = np.array([0.0, 0.0, 1.0]) - d[2] * d
    e_v = -up / np.linalg.norm(up)                 # image rows grow downwards (inferior)
    e_u = np.cross(e_v, d)                         # right-handed (u, v, beam)
    out = []
    for p in points:
        r = p - src
        hit = src + r * (cfg.source_to_detector_mm / (r @ d))
        off = hit - centre
        out.append([(cfg.width_px - 1) / 2 + cfg.principal_offset_px[0] + off @ e_u / cfg.pixel_spacing_mm[0],
                    (cfg.height_px - 1) / 2 + cfg.principal_offset_px[1] + off @ e_v / cfg.pixel_spacing_mm[1]])
    return np.array(out)


@pytest.mark.numerical
@pytest.mark.parametrize('lao,cra', POSES)
def test_projection_matches_independent_pinhole(lao, cra):
    cfg = CArmConfig(lao_deg=lao, cranial_deg=cra, width_px=300, height_px=200, pixel_spacing_mm=(1.1, 0.9),
                     principal_offset_px=(3.5, -2.0))
    carm = CArm(cfg)
    rng = np.random.default_rng(1)
    pts = np.array(cfg.isocenter_mm) + rng.uniform(-120, 120, size=(50, 3))
    q, depth = carm.project(pts)
    np.testing.assert_allclose(q, independent_pixels(cfg, pts), atol=EXACT_PX, rtol=0)
    # homogeneous P gives the same pixels, and w is the depth along the beam from the source
    h = np.c_[pts, np.ones(len(pts))] @ carm.P.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], q, atol=EXACT_PX, rtol=0)
    np.testing.assert_allclose(depth, (pts - carm.source_mm) @ carm.beam_direction, atol=1e-9)


@pytest.mark.unit
@pytest.mark.parametrize('lao,cra', POSES)
def test_pose_conventions(lao, cra):
    carm = CArm(CArmConfig(lao_deg=lao, cranial_deg=cra))
    c = carm.config
    R = carm.R
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    iso = np.array(c.isocenter_mm)
    assert np.linalg.norm(iso - carm.source_mm) == pytest.approx(c.source_to_isocenter_mm)
    assert np.linalg.norm(carm.detector_center_mm - carm.source_mm) == pytest.approx(c.source_to_detector_mm)
    # the isocenter and the detector centre project on the principal point, at their depths
    q, z = carm.project(np.stack([iso, carm.detector_center_mm]))
    np.testing.assert_allclose(q, [[(c.width_px - 1) / 2, (c.height_px - 1) / 2]] * 2, atol=1e-9)
    np.testing.assert_allclose(z, [c.source_to_isocenter_mm, c.source_to_detector_mm])
    # extrinsics: the source is the camera origin, the beam is camera +z
    np.testing.assert_allclose(carm.to_camera(carm.source_mm[None])[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(R @ carm.beam_direction, [0, 0, 1], atol=1e-12)
    # K [R | t] is exactly P, and the camera_info fields carry K
    np.testing.assert_allclose(carm.K @ np.c_[carm.R, carm.t], carm.P)
    info = carm.camera_info()
    np.testing.assert_allclose(np.reshape(info['k'], (3, 3)), carm.K)
    np.testing.assert_allclose(np.reshape(info['p'], (3, 4))[:, :3], carm.K)
    # the published transform (fluoro_optical pose in patient, metres) rotates camera axes to patient axes
    from scipy.spatial.transform import Rotation
    tf = carm.extrinsics_transform()
    np.testing.assert_allclose(Rotation.from_quat(tf['rotation']).as_matrix(), carm.R.T, atol=1e-12)
    np.testing.assert_allclose(np.array(tf['translation']) * 1000.0, carm.source_mm, atol=1e-9)


@pytest.mark.unit
def test_clinical_directions():
    """AP: beam posterior -> anterior, patient's right on the image right, superior up; LAO 90: detector on
    the patient's left; CRA: detector towards the head."""
    ap = CArm(CArmConfig())
    np.testing.assert_allclose(ap.beam_direction, [0, 1, 0], atol=1e-12)
    iso = np.array(ap.config.isocenter_mm)
    q, _ = ap.project(np.stack([iso, iso + [10, 0, 0], iso + [0, 0, 10]]))
    assert q[1, 0] > q[0, 0] and abs(q[1, 1] - q[0, 1]) < 1e-9     # patient right -> image right
    assert q[2, 1] < q[0, 1] and abs(q[2, 0] - q[0, 0]) < 1e-9     # superior -> image up
    lao90 = CArm(CArmConfig(lao_deg=90.0))
    np.testing.assert_allclose(lao90.detector_center_mm - iso, [-400.0, 0, 0], atol=1e-9)
    cra = CArm(CArmConfig(cranial_deg=30.0))
    assert cra.beam_direction[2] == pytest.approx(0.5)


@pytest.mark.unit
def test_binning_keeps_the_geometry():
    full = CArm(CArmConfig(principal_offset_px=(4.0, -2.0)))
    for f in (2, 4):
        b = CArm(full.config.binned(f))
        pts = np.array(full.config.isocenter_mm) + np.random.default_rng(f).uniform(-80, 80, (20, 3))
        # bin u' covers full pixels f u' .. f u' + f - 1: full coordinate = f u' + (f - 1) / 2
        np.testing.assert_allclose(full.project(pts)[0], f * b.project(pts)[0] + (f - 1) / 2, atol=1e-9)


@pytest.mark.unit
def test_pixel_rays_pass_through_their_pixels():
    carm = CArm(CArmConfig(lao_deg=20, cranial_deg=-10))
    uu, vv = carm.pixel_grid(oversample=2, margin_px=3)
    d = carm.pixel_rays(uu, vv)
    pts = carm.source_mm + 700.0 * d.reshape(-1, 3)
    q, z = carm.project(pts)
    np.testing.assert_allclose(q, np.stack([uu.ravel(), vv.ravel()], 1), atol=1e-8)
    np.testing.assert_allclose(z, 700.0)
    assert uu.shape == (2 * (256 + 6),) * 2 and uu[0, 0] == pytest.approx(-3.25)


@pytest.mark.unit
@pytest.mark.parametrize('kwargs', [dict(source_to_isocenter_mm=1300.0), dict(width_px=1), dict(height_px=2.5),
                                    dict(pixel_spacing_mm=(0.0, 1.0)), dict(cranial_deg=95.0),
                                    dict(lao_deg=float('nan')), dict(isocenter_mm=(0.0, 1.0))])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError):
        CArmConfig(**kwargs)


@pytest.mark.unit
def test_bad_input_raises():
    carm = CArm()
    with pytest.raises(ValueError, match='behind'):
        carm.project(carm.source_mm[None] - carm.beam_direction[None])
    with pytest.raises(ValueError):
        carm.config.binned(3)
