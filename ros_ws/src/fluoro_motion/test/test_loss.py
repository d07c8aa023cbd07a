"""In-plane loss (paper II-B), trilinear field sampling and TRE metrics, against exact analytic values."""
import numpy as np
import pytest
import torch

from fluoro_motion.core.backproject import RaySpace, frustum_mask
from fluoro_motion.core.field_sampling import (
    VoxelGrid,
    displace_points,
    field_torch_to_xyz,
    field_xyz_to_torch,
    sample_field,
)
from fluoro_motion.core.loss import InPlaneMSELoss, point_errors, target_registration_error

torch.set_num_threads(1)

# Tolerances (one place)
EXACT_ATOL = 1e-10          # float64 computations that are exact up to round-off (mm, mm^2)
RAY_FLOAT32_RTOL = 1e-6     # rays are stored float32: relative error of a projected-out component


def pinhole(f_px, cx, cy, R, source_mm):
    K = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    return K @ R @ np.hstack([np.eye(3), -np.asarray(source_mm, float)[:, None]])


def setup():
    """Lateral-ish oblique view of a (nx, ny, nz) = (7, 6, 5) anisotropic grid; source 400 mm from the isocentre."""
    a = np.radians(70.0)
    R = np.array([[np.cos(a), np.sin(a), 0], [0, 0, -1], [-np.sin(a), np.cos(a), 0]])
    R = np.array([R[0], R[1], np.cross(R[0], R[1])])
    source = -400.0 * R[2]
    P = pinhole(300.0, 15.5, 11.5, R, source)
    grid = VoxelGrid((-30.0, -20.0, -16.0), (10.0, 8.0, 8.0), (7, 6, 5))
    return P, grid, source


def rays_and_normal(grid, source):
    """Independent unit rays r (nz, ny, nx, 3) from the source and a unit vector n perpendicular to each."""
    X = grid.centers_mm()
    r = (X - source) / np.linalg.norm(X - source, axis=-1, keepdims=True)
    n = np.cross(r, [0.3, -0.2, 1.0])
    return r, n / np.linalg.norm(n, axis=-1, keepdims=True)


def to_torch(vec_field):
    """(nz, ny, nx, 3) -> (1, 3, nz, ny, nx) float64."""
    return torch.from_numpy(np.ascontiguousarray(vec_field.transpose(3, 0, 1, 2)))[None]


@pytest.mark.numerical
def test_error_along_the_rays_is_free_and_in_plane_error_is_not():
    P, grid, source = setup()
    loss = InPlaneMSELoss(5.0 * P, grid)                  # scale of P is irrelevant
    r, n = rays_and_normal(grid, source)
    rng = np.random.default_rng(0)
    a = rng.uniform(-20, 20, size=grid.torch_shape)[..., None]
    b = rng.uniform(-3, 3, size=grid.torch_shape)[..., None]
    truth = to_torch(rng.normal(0, 5, size=grid.torch_shape + (3,)))
    along = truth + to_torch(a * r)
    in_plane = truth + to_torch(b * n)
    both = truth + to_torch(a * r + b * n)
    scale = float(np.abs(a).max()) ** 2
    assert float(loss(along, truth)) < RAY_FLOAT32_RTOL * scale
    assert float(loss(in_plane, truth)) == pytest.approx(float(np.mean(b ** 2)), rel=RAY_FLOAT32_RTOL)
    assert float(loss(both, truth)) == pytest.approx(float(np.mean(b ** 2)), abs=RAY_FLOAT32_RTOL * scale)
    # the gradient w.r.t. the prediction has no component along the rays
    pred = both.clone().requires_grad_(True)
    loss(pred, truth).backward()
    g = pred.grad[0].numpy().transpose(1, 2, 3, 0)
    assert np.abs((g * r).sum(-1)).max() < RAY_FLOAT32_RTOL * np.abs(g).max()
    assert np.abs(g).max() > 0


@pytest.mark.numerical
def test_mask_selects_voxels():
    P, grid, source = setup()
    _, n = rays_and_normal(grid, source)
    b = np.zeros(grid.torch_shape)
    b[:, :, :3] = 2.0                                      # in-plane error of 2 mm where x index < 3
    truth = torch.zeros((1, 3) + grid.torch_shape, dtype=torch.float64)
    pred = to_torch(b[..., None] * n)
    mask = np.ones(grid.torch_shape, bool)
    mask[:, :, :3] = False
    assert float(InPlaneMSELoss(P, grid, mask=mask)(pred, truth)) < EXACT_ATOL
    assert float(InPlaneMSELoss(P, grid)(pred, truth)) == pytest.approx(4.0 * 3 / 7, rel=RAY_FLOAT32_RTOL)
    weights = np.where(mask, 1.0, 3.0)                     # weighted: 3 * 4 * 3 / (3 * 3 + 4)
    assert float(InPlaneMSELoss(P, grid)(pred, truth, mask=torch.from_numpy(weights))) == pytest.approx(
        36 / 13, rel=RAY_FLOAT32_RTOL)
    # the frustum mask of the back-projection plugs in directly
    fm = frustum_mask(P, grid, RaySpace(image_hw=(24, 32), depth_bins=4))
    assert 0 < fm.sum() < fm.size
    InPlaneMSELoss(P, grid, mask=fm)(pred, truth)
    with pytest.raises(ValueError, match='selects no voxel'):
        InPlaneMSELoss(P, grid, mask=np.zeros(grid.torch_shape))(pred, truth)
    with pytest.raises(ValueError, match='mask must be'):
        InPlaneMSELoss(P, grid, mask=np.ones(grid.shape))      # xyz-layout shape is refused
    with pytest.raises(ValueError, match='>= 0'):
        InPlaneMSELoss(P, grid, mask=-np.ones(grid.torch_shape))
    with pytest.raises(ValueError, match='does not match'):
        InPlaneMSELoss(P, grid)(pred[:, :, :-1], truth[:, :, :-1])


def linear_field(grid, A, c):
    """u(x) = A x + c on the grid, (3, nz, ny, nx) float64, and the analytic function."""
    X = grid.centers_mm()
    u = X @ A.T + c
    return torch.from_numpy(np.ascontiguousarray(u.transpose(3, 0, 1, 2))), lambda p: p @ A.T + c


@pytest.mark.numerical
def test_trilinear_sampling_reproduces_a_linear_field():
    grid = VoxelGrid((-30.0, -20.0, 5.0), (10.0, 8.0, 4.0), (7, 6, 5))
    rng = np.random.default_rng(1)
    A, c = rng.normal(0, 0.1, (3, 3)), rng.normal(0, 5, 3)
    field, u = linear_field(grid, A, c)
    pts = rng.uniform(grid.lower_mm, grid.upper_mm, size=(200, 3))
    pts[:3] = [grid.lower_mm, grid.upper_mm, grid.centers_mm()[2, 3, 4]]   # corners and a voxel centre
    got = sample_field(field, grid, pts)                                   # torch float64 in -> torch out
    assert isinstance(got, torch.Tensor) and got.shape == (200, 3)
    assert np.abs(got.numpy() - u(pts)).max() < EXACT_ATOL
    got_np = sample_field(field.numpy(), grid, pts)                        # numpy in -> numpy float64 out
    assert isinstance(got_np, np.ndarray) and np.abs(got_np - u(pts)).max() < EXACT_ATOL
    assert np.abs(displace_points(field.numpy(), grid, pts) - (pts + u(pts))).max() < EXACT_ATOL
    # batched: two fields, two point sets
    batch = torch.stack([field, 2 * field])
    got_b = sample_field(batch, grid, torch.from_numpy(np.stack([pts, pts[::-1].copy()])))
    assert got_b.shape == (2, 200, 3)
    assert np.abs(got_b[1].numpy() - 2 * u(pts[::-1])).max() < EXACT_ATOL
    # float32 fields give float32 results and gradients w.r.t. the field
    f32 = field.float().requires_grad_(True)
    sample_field(f32, grid, pts).sum().backward()
    assert f32.grad is not None and torch.isclose(f32.grad.sum(), torch.tensor(600.0))


@pytest.mark.unit
def test_points_outside_the_grid():
    grid = VoxelGrid((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (3, 3, 3))
    field, _ = linear_field(grid, np.eye(3), np.zeros(3))
    outside = np.array([[1.0, 1.0, 2.5], [1.0, 1.0, 9.0]])
    with pytest.raises(ValueError, match='outside the field grid'):
        sample_field(field, grid, outside)
    border = sample_field(field, grid, outside, outside='border').numpy()
    assert np.allclose(border, [[1, 1, 2], [1, 1, 2]], atol=EXACT_ATOL)      # clamped to the last voxel centre
    zeros = sample_field(field, grid, outside, outside='zeros').numpy()
    assert np.allclose(zeros[1], 0.0) and np.allclose(zeros[0], 0.5 * np.array([1, 1, 2]), atol=EXACT_ATOL)
    with pytest.raises(ValueError, match='outside must be'):
        sample_field(field, grid, outside, outside='clamp')
    with pytest.raises(ValueError, match='points_mm'):
        sample_field(field, grid, np.zeros((4, 2)))


@pytest.mark.unit
def test_layout_converters():
    grid = VoxelGrid((0.0, 0.0, 0.0), (1.0, 2.0, 3.0), (4, 3, 2))
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=grid.shape + (3,))
    t = field_xyz_to_torch(xyz, dtype=torch.float64)
    assert t.shape == (3, 2, 3, 4)
    assert t[1, 1, 2, 3] == xyz[3, 2, 1, 1]                 # component y of voxel (i, j, k) = (3, 2, 1)
    assert np.array_equal(field_torch_to_xyz(t), xyz)
    assert np.array_equal(field_torch_to_xyz(t[None]), xyz[None])
    with pytest.raises(ValueError, match='xyz-layout'):
        field_xyz_to_torch(xyz[..., :2])
    # centres: voxel (i, j, k) at origin + (i, j, k) * spacing, stored (k, j, i)
    assert np.allclose(grid.centers_mm()[1, 2, 3], [3.0, 4.0, 3.0])
    # the dataset manifest spells the shape (nz, ny, nx)
    assert VoxelGrid.from_dict({'origin_mm': [0, 0, 0], 'spacing_mm': [1, 2, 3], 'shape_zyx': [2, 3, 4]}) == grid
    assert VoxelGrid.from_dict(grid.to_dict()) == grid
    with pytest.raises(ValueError, match='shape_zyx'):
        VoxelGrid.from_dict({'origin_mm': [0, 0, 0], 'spacing_mm': [1, 2, 3]})


@pytest.mark.numerical
def test_target_registration_error():
    grid = VoxelGrid((-30.0, -20.0, 5.0), (10.0, 8.0, 4.0), (7, 6, 5))
    rng = np.random.default_rng(3)
    A, c = rng.normal(0, 0.05, (3, 3)), np.array([1.0, -2.0, 6.0])
    field, u = linear_field(grid, A, c)
    pts = rng.uniform(grid.lower_mm + 5, grid.upper_mm - 5, size=(50, 3))
    truth = pts + u(pts)
    perfect = target_registration_error(field, grid, pts, truth)
    assert perfect.mean_mm < EXACT_ATOL
    none = target_registration_error(torch.zeros_like(field), grid, pts, truth)   # uncorrected = displacement
    assert np.allclose(none.per_point_mm, np.linalg.norm(u(pts), axis=1), atol=EXACT_ATOL)
    # a prediction that is off by 2 mm along z only: IS error 2, LR / AP 0
    shifted = field.clone()
    shifted[2] += 2.0
    errs = target_registration_error(shifted, grid, pts, truth)
    assert errs.axis_mean_mm['IS'] == pytest.approx(2.0, abs=EXACT_ATOL)
    assert errs.axis_mean_mm['LR'] < EXACT_ATOL and errs.axis_mean_mm['AP'] < EXACT_ATOL
    assert errs.summary()['mean'] == pytest.approx(2.0) and errs.std_mm < EXACT_ATOL
    e = point_errors(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)))
    assert e.mean_mm == pytest.approx(2.5) and e.std_mm == pytest.approx(2.5)
    assert e.axis_mean_mm == pytest.approx({'LR': 1.5, 'AP': 2.0, 'IS': 0.0})
    with pytest.raises(ValueError, match='point sets'):
        point_errors(np.zeros((2, 3)), np.zeros((3, 3)))


@pytest.mark.numerical
def test_full_samples_count_the_error_along_the_rays_too():
    P, grid, source = setup()
    loss = InPlaneMSELoss(P, grid)
    r, n = rays_and_normal(grid, source)
    rng = np.random.default_rng(1)
    a = rng.uniform(-5, 5, size=grid.torch_shape)[..., None]
    b = rng.uniform(-3, 3, size=grid.torch_shape)[..., None]
    truth = torch.cat([to_torch(rng.normal(0, 5, size=grid.torch_shape + (3,))) for _ in range(2)])
    pred = truth + torch.cat([to_torch(a * r + b * n)] * 2)
    in_plane, whole = float(np.mean(b ** 2)), float(np.mean(a ** 2 + b ** 2))
    assert float(loss(pred, truth)) == pytest.approx(in_plane, rel=1e-5)
    assert float(loss(pred, truth, full=torch.tensor([True, True]))) == pytest.approx(whole, rel=1e-9)
    # one sample of each kind: the mean of the two per-sample losses
    assert float(loss(pred, truth, full=torch.tensor([True, False]))) == pytest.approx((in_plane + whole) / 2,
                                                                                        rel=1e-5)
    assert float(loss(pred, truth, full=torch.tensor([False, False]))) == pytest.approx(in_plane, rel=1e-5)
