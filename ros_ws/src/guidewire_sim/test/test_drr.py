"""DRRs (paper II-B, eq. 4): the fast slab renderer against diffdrr 0.6.1 and the reference ray marcher, the
projection geometry seen in the image (markers), deformation consistency, contrast modes, wire and noise."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from guidewire_sim.core.imaging.carm import CArm, CArmConfig
from guidewire_sim.core.imaging.drr import (
    VESSEL_STRUCTURES,
    AttenuationVolume,
    DisplacementGrid,
    DRRConfig,
    GridSpec,
    SeparableFieldOnGrid,
    SlabProjector,
    ct_attenuation,
    ct_field_grid,
    non_contrast_hu,
    relative_mad,
    render_diffdrr,
    render_reference,
)
from guidewire_sim.core.imaging.fluoro_image import WireImageConfig, quantum_noise, wire_line_integral

# ---- tolerances (fractions of the reference image's dynamic range unless stated)
DIFFDRR_MAD = 0.01          #: issue bar: mean absolute difference < 1 % of the dynamic range
REFERENCE_STATIC_MAD = 2e-3  #: fast vs reference ray marcher, no motion (same sampling model)
DEFORMED_MAD = 0.01          #: fast vs reference on deformed anatomy
RIGID_MAD = 5e-3             #: rigid shift vs the C-arm moved the other way
MARKER_PX = 0.5              #: issue bar: a marker appears within half a pixel of its projection


@pytest.fixture(scope='module')
def volume():
    torch.set_num_threads(1)
    return ct_attenuation(DRRConfig())


@pytest.fixture(scope='module')
def small():
    return CArm(CArmConfig().binned(4))           # 64 x 64, 4.8 mm pixels


@pytest.fixture(scope='module')
def projector(small, volume):
    return SlabProjector(small, volume)


@pytest.fixture(scope='module')
def field_grid(volume):
    return ct_field_grid(volume, 8.0)


def gaussian_field(grid: GridSpec, center, sigma_mm, amp_mm) -> DisplacementGrid:
    def fn(x):
        d = x - np.asarray(center, float)
        return np.exp(-0.5 * (d ** 2).sum(1) / sigma_mm ** 2)[:, None] * np.asarray(amp_mm, float)
    return DisplacementGrid.from_function(fn, grid)


@pytest.mark.numerical
def test_static_drr_matches_diffdrr(small, volume, projector):
    dd = render_diffdrr(small, volume, 'siddon')
    fast = projector.render()
    err = relative_mad(fast, dd)
    assert err < DIFFDRR_MAD, err
    # the comparison is sensitive: the image mirrored either way is far off
    assert relative_mad(fast.flip(0), dd) > 10 * DIFFDRR_MAD
    assert relative_mad(fast.flip(1), dd) > 10 * DIFFDRR_MAD
    assert relative_mad(render_reference(small, volume), fast) < REFERENCE_STATIC_MAD


@pytest.mark.numerical
def test_static_drr_matches_diffdrr_oblique(volume):
    carm = CArm(CArmConfig(lao_deg=30.0, cranial_deg=15.0).binned(8))      # 32 x 32
    dd = render_diffdrr(carm, volume, 'siddon')
    assert relative_mad(SlabProjector(carm, volume).render(), dd) < DIFFDRR_MAD


@pytest.mark.numerical
def test_deformed_fast_matches_reference(small, volume, projector, field_grid):
    from guidewire_sim.core.anatomy.motion_models import BreathingField
    breathing = SeparableFieldOnGrid(BreathingField.from_ct(), field_grid)
    fields = {'exhale': breathing.at(2.0), 'inhale': breathing.at(0.0),
              'gaussian': gaussian_field(field_grid, (30, 10, -240), 30.0, (12.0, 8.0, -18.0))}
    static = projector.render()
    for name, dvf in fields.items():
        ref = render_reference(small, volume, dvf)
        err = relative_mad(projector.render(dvf), ref)
        motion = relative_mad(static, ref)
        assert err < DEFORMED_MAD, (name, err)
        assert motion > 3 * err, (name, motion, err)      # the motion is visible well above the error


@pytest.mark.numerical
def test_rigid_shift_equals_moving_the_carm(small, volume, projector, field_grid):
    """Tissue shifted by c is what a C-arm moved by -c sees (an independent route through the geometry)."""
    shift = np.array([6.0, -9.0, 12.0])
    dvf = DisplacementGrid(torch.tensor(shift, dtype=torch.float32)[:, None, None, None].expand(
        3, *field_grid.shape_zyx).contiguous(), field_grid)
    moved = CArm(small.config.posed(isocenter_mm=tuple(np.array(small.config.isocenter_mm) - shift)))
    err = relative_mad(projector.render(dvf), render_reference(moved, volume))
    assert err < RIGID_MAD, err
    assert relative_mad(projector.render(), render_reference(moved, volume)) > 5 * err


def marker_centroid(image: np.ndarray, near: np.ndarray, half_px: int = 8) -> np.ndarray:
    """(u, v) centroid of a marker's difference image in a window around ``near``."""
    u0, v0 = np.rint(near).astype(int)
    w = np.clip(image[v0 - half_px:v0 + half_px + 1, u0 - half_px:u0 + half_px + 1], 0, None)
    v, u = np.mgrid[v0 - half_px:v0 + half_px + 1, u0 - half_px:u0 + half_px + 1]
    return np.array([(w * u).sum(), (w * v).sum()]) / w.sum()


@pytest.mark.numerical
def test_markers_appear_at_their_projection(volume):
    """High-density voxels placed in the CT appear where P projects them (static, and moved by a rigid shift)."""
    carm = CArm(CArmConfig().binned(2))                     # 128 x 128
    cfg = DRRConfig(oversample=2)
    base = SlabProjector(carm, volume, cfg)
    iso = np.array(carm.config.isocenter_mm)
    shift = np.array([5.0, 7.0, -8.0])
    grid = GridSpec.around(iso - 150, iso + 150, 10.0)
    dvf = DisplacementGrid(torch.tensor(shift, dtype=torch.float32)[:, None, None, None].expand(
        3, *grid.shape_zyx).contiguous(), grid)
    targets = [volume.marker_center_mm(iso + np.array(o)) for o in
               ([0.0, 0.0, 0.0], [60.0, -40.0, 50.0], [-70.0, 30.0, -60.0], [45.0, 60.0, -70.0])]
    marked_volume = volume
    for t in targets:
        marked_volume = marked_volume.with_marker(t, 2.0, radius_vox=1)
    marked = SlabProjector(carm, marked_volume, cfg)
    for u, moved in ((None, np.zeros(3)), (dvf, shift)):
        diff = (marked.render(u) - base.render(u)).numpy()
        for t in targets:
            want = carm.project((t + moved)[None])[0][0]
            got = marker_centroid(diff, want)
            assert np.linalg.norm(got - want) < MARKER_PX, (t, u is not None, got, want)


@pytest.mark.unit
def test_non_contrast_mode(volume):
    from guidewire_sim.core.imaging.ct import load_ct
    ct = load_ct()
    hu = non_contrast_hu(ct, 40.0)
    ids = [ct.structures[n] for n in VESSEL_STRUCTURES if n in ct.structures]
    vessels = np.isin(ct.labels, ids)
    assert vessels.sum() > 100_000 and np.all(hu[vessels] == 40.0)
    changed = hu != ct.hu
    # outside the vessels only unlabelled rim voxels change, and only downwards to 40 HU
    assert np.all(ct.labels[changed & ~vessels] == 0)
    assert np.all(hu[changed & ~vessels] == 40.0) and np.all(ct.hu[changed & ~vessels] > 40)
    carm = CArm(CArmConfig(isocenter_mm=(0.0, 20.0, -150.0)).binned(4))    # over the heart and aorta
    diff = (SlabProjector(carm, ct_attenuation(DRRConfig(contrast=True))).render()
            - SlabProjector(carm, volume).render()).numpy()
    assert float(diff.max()) > 0.3        # the vessels were visible (mu_water x ~15 mm of +400 HU)
    # rays that miss the vessels (and their rim, and the trilinear reach) see no difference
    from scipy import ndimage
    reach = ndimage.binary_dilation(vessels, iterations=3).astype(np.float32)
    hit = SlabProjector(carm, AttenuationVolume.from_array(reach, ct.affine)).render().numpy()
    miss = hit < 1e-6
    assert miss.mean() > 0.2
    assert float(np.abs(diff[miss]).max()) < 1e-5


@pytest.mark.numerical
def test_displacement_grid_sampling_and_inverse(field_grid):
    a = np.array([[0.05, -0.02, 0.01], [0.03, 0.04, -0.06], [-0.01, 0.02, 0.03]])
    lin = DisplacementGrid.from_function(lambda x: (x - [0.0, 0.0, -200.0]) @ a.T, field_grid)
    pts = torch.tensor(np.random.default_rng(0).uniform([-150, -150, -300], [150, 150, -50], (500, 3)),
                       dtype=torch.float32)
    want = (pts.double() - torch.tensor([0.0, 0.0, -200.0], dtype=torch.float64)) @ torch.tensor(a).T
    assert float((lin.sample(pts).double() - want).abs().max()) < 2e-4     # trilinear is exact for linear fields
    g = gaussian_field(field_grid, (20, 0, -200), 30.0, (8.0, -6.0, 12.0))
    x = g.inverse_points(pts, 8)
    assert float((x + g.sample(x) - pts).norm(dim=1).max()) < 1e-3


@pytest.mark.numerical
def test_wire_line_integral_is_its_cross_section():
    carm = CArm()
    cfg = WireImageConfig(tip_length_mm=20.0)
    iso = np.array(carm.config.isocenter_mm)
    length = 80.0
    wire = iso + np.linspace(-length / 2, length / 2, 41)[:, None] * np.array([1.0, 0.0, 0.0])
    img = wire_line_integral(carm, wire, cfg).numpy().astype(float)
    m = carm.config.magnification
    pitch = carm.config.pixel_spacing_mm[0]
    per_px = math.pi * cfg.radius_mm ** 2 * m / pitch           # cross-section integral per mu, per pixel
    want = (length - cfg.tip_length_mm) * m / pitch * per_px * cfg.mu_per_mm \
        + cfg.tip_length_mm * m / pitch * per_px * cfg.tip_mu_per_mm
    assert img.sum() == pytest.approx(want, rel=1e-3)
    # the drawn line lies on the projected wire, the dense tip at the far (+x) end
    q, _ = carm.project(wire)
    rows = np.nonzero(img.sum(1) > 0.01 * img.sum(1).max())[0]
    assert abs(rows.mean() - q[0, 1]) < 1.0
    cols = img.sum(0)
    assert cols[int(q[-1, 0]) - 3] > 3 * cols[int(q[0, 0]) + 3]


@pytest.mark.numerical
def test_quantum_noise_statistics():
    p = torch.full((200, 200), 3.0)
    photons = 2.0e4
    a = quantum_noise(p, photons, torch.Generator().manual_seed(7))
    b = quantum_noise(p, photons, torch.Generator().manual_seed(7))
    assert torch.equal(a, b)
    counts = photons * math.exp(-3.0)
    assert float(a.mean()) == pytest.approx(3.0, abs=0.01)
    assert float(a.std()) == pytest.approx(1.0 / math.sqrt(counts), rel=0.03)   # Var(-log N) ~ 1 / E[N]


@pytest.mark.unit
def test_bad_inputs_raise(volume, field_grid):
    with pytest.raises(ValueError):
        DRRConfig(slab_mm=-1.0)
    with pytest.raises(ValueError):
        DRRConfig(step_mm=20.0)
    with pytest.raises(ValueError):
        GridSpec((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (1, 4, 4))
    with pytest.raises(ValueError):
        DisplacementGrid(torch.zeros(3, 2, 2, 2), field_grid)
    with pytest.raises(ValueError):
        volume.with_marker(np.array([1e4, 0.0, 0.0]), 1.0)
    with pytest.raises(ValueError):
        AttenuationVolume.from_array(np.zeros((4, 4)), np.eye(4))
    with pytest.raises(ValueError):
        wire_line_integral(CArm(), np.zeros((1, 3)))
    with pytest.raises(ValueError):
        quantum_noise(torch.zeros(2, 2), 0.0, torch.Generator())


@pytest.mark.unit
def test_cli_fluoro_bench_and_render(tmp_path, capsys, volume):
    import json

    from guidewire_bringup.cli import main
    assert main(['fluoro', 'bench', '--size', '64', '--frames', '3', '--no-accuracy', '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['ms_per_frame'] > 0 and res['resolution'] == [64, 64] and res['threads'] == 1
    sheet = tmp_path / 'sheet.png'
    assert main(['fluoro', 'render', '--size', '64', '--frames', '2', '--frames-dir', str(tmp_path / 'frames'),
                 '--out', str(sheet), '--json']) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['files'] == 4 and sheet.stat().st_size > 1000
    assert len(list((tmp_path / 'frames').glob('*.png'))) == 4
    assert main(['fluoro', 'render', '--size', '100']) == 2
    assert 'gwnav: error:' in capsys.readouterr().err
