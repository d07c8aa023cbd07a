"""Back-projection (paper Fig. 5) against geometry computed independently from the projection matrix."""
import numpy as np
import pytest
import torch

from fluoro_motion.core.backproject import (
    BackProjection,
    RaySpace,
    camera_center_mm,
    frustum_mask,
    normalize_projection,
    project_points,
    ray_directions,
)
from fluoro_motion.core.field_sampling import VoxelGrid

torch.set_num_threads(1)

# Tolerances (one place). Geometry is float64; the sampling grid is stored float32 (|coords| <= ~1).
GEOMETRY_ATOL = 1e-9            # float64 projection identities (mm or px)
SAMPLE_ATOL = 2e-5              # float32 trilinear weights of grid_sample vs the float64 expectation


def pinhole(f_px, cx, cy, R, source_mm):
    """P = K R [I | -C]: camera z (viewing direction) = R[2], image columns along R[0], rows along R[1]."""
    K = np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    return K @ R @ np.hstack([np.eye(3), -np.asarray(source_mm, float)[:, None]])


def rotation(lao_deg, cranial_deg):
    """AP view (camera looking anterior, +y, image rows towards -z) turned about z then about x."""
    base = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    a, b = np.radians(lao_deg), np.radians(cranial_deg)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return base @ (rz @ rx).T


def oblique_setup(image_hw=(24, 32), f_px=400.0, source_distance_mm=500.0):
    H, W = image_hw
    R = rotation(25.0, -10.0)
    source = -source_distance_mm * R[2]                   # source on the far side of the isocentre (origin)
    P = pinhole(f_px, (W - 1) / 2 + 1.3, (H - 1) / 2 - 0.7, R, source)
    # anisotropic, non-cubic grid around the isocentre: (nx, ny, nz) = (26, 22, 18)
    grid = VoxelGrid((-25.0, -26.25, -12.75), (2.0, 2.5, 1.5), (26, 22, 18))
    return P, grid


def null_space_source(P):
    """Camera centre from the SVD null space of P (independent of camera_center_mm)."""
    vh = np.linalg.svd(P)[2]
    c = vh[-1]
    return c[:3] / c[3]


def test_projection_helpers_match_pinhole():
    P, grid = oblique_setup()
    P5 = 5.0 * P                                               # any positive scale is the same camera
    C = null_space_source(P)
    assert np.allclose(camera_center_mm(P5), C, atol=GEOMETRY_ATOL)
    assert np.allclose(normalize_projection(P5) @ np.append(C, 1.0), 0.0, atol=GEOMETRY_ATOL)
    R = rotation(25.0, -10.0)
    pts = grid.centers_mm().reshape(-1, 3)
    cam = (pts - C) @ R.T                                      # camera-frame coordinates, mm
    uv, w = project_points(P5, pts)
    assert np.allclose(w, cam[:, 2], atol=GEOMETRY_ATOL)      # depth along the principal axis in mm
    assert np.allclose(uv[:, 0], 400.0 * cam[:, 0] / cam[:, 2] + (32 - 1) / 2 + 1.3, atol=GEOMETRY_ATOL)
    assert np.allclose(uv[:, 1], 400.0 * cam[:, 1] / cam[:, 2] + (24 - 1) / 2 - 0.7, atol=GEOMETRY_ATOL)
    rays = ray_directions(P5, pts)
    assert np.allclose(rays, (pts - C) / np.linalg.norm(pts - C, axis=1, keepdims=True), atol=GEOMETRY_ATOL)


def expected_one_hot(P, grid, ray_space, near, far, row, col, k):
    """Trilinear weight of a one-hot ray-space cell at every voxel, from the documented conventions (float64)."""
    M = P / np.linalg.norm(P[2, :3])
    X = grid.centers_mm()
    uvw = X @ M[:, :3].T + M[:, 3]
    u, v, w = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2], uvw[..., 2]
    s, off, c0 = ray_space.feature_stride, ray_space.feature_offset_px, ray_space.pixel_center_offset_px
    H, W = ray_space.image_hw
    dcol = (u - c0 - off) / s - col
    drow = (v - c0 - off) / s - row
    dbin = (w - near) / (far - near) * ray_space.depth_bins - 0.5 - k
    hat = np.clip(1 - np.abs(dcol), 0, None) * np.clip(1 - np.abs(drow), 0, None) * np.clip(1 - np.abs(dbin), 0, None)
    inside = (u >= c0 - 0.5) & (u <= c0 + W - 0.5) & (v >= c0 - 0.5) & (v <= c0 + H - 0.5) & (w >= near) & (w <= far)
    return hat * inside


@pytest.mark.numerical
@pytest.mark.parametrize('stride, offset, row, col, k', [(1, 0.0, 7, 20, 2), (2, 0.0, 4, 9, 3), (2, 0.5, 6, 5, 1),
                                                          (4, 1.5, 2, 3, 4)])
def test_one_hot_feature_lands_on_its_ray(stride, offset, row, col, k):
    P, grid = oblique_setup()
    rs = RaySpace(image_hw=(24, 32), depth_bins=6, feature_stride=stride, feature_offset_px=offset)
    bp = BackProjection(P, grid, rs, features=2)
    h, w = rs.feature_hw
    feats = torch.zeros(1, 6 * 2, h, w, dtype=torch.float64)
    feats[0, k * 2 + 1, row, col] = 1.0                    # depth-major channels: bin k, feature 1
    out = bp(feats)[0].numpy()
    assert out.shape == (2, 18, 22, 26)                     # (features, nz, ny, nx)
    assert np.all(out[0] == 0)                             # the other feature channel stays empty
    vol = out[1]
    near, far = rs.depth_limits_mm(P, grid)
    # default depth range = depth extent of the grid's box (independent: corners projected here)
    corners = grid.corners_mm()
    depth_axis = normalize_projection(P)[2, :3]
    C = null_space_source(P)
    assert np.isclose(near, ((corners - C) @ depth_axis).min()) and np.isclose(far, ((corners - C) @ depth_axis).max())

    # exact trilinear weights from the documented conventions
    expect = expected_one_hot(P, grid, rs, near, far, row, col, k)
    assert np.abs(vol - expect).max() < SAMPLE_ATOL
    nonzero = vol > SAMPLE_ATOL
    assert nonzero.sum() >= 3, 'the one-hot cell must reach several voxels'

    # independent geometry: ray from the SVD camera centre through the cell's pixel centre
    uv, depth_c = rs.cell_center(P, grid, row, col, k)
    base = offset                                          # pixel-centre offset 0
    assert np.allclose(uv, [base + stride * col, base + stride * row])
    assert np.isclose(depth_c, near + (k + 0.5) * (far - near) / 6)
    Pn = P / np.linalg.norm(P[2, :3])
    d = np.linalg.solve(Pn[:, :3], [uv[0], uv[1], 1.0])    # direction with unit depth
    d *= np.sign(d @ Pn[2, :3])
    X = grid.centers_mm()[nonzero]
    t = (X - C) @ d / (d @ d)
    dist = np.linalg.norm(X - C - t[:, None] * d, axis=1)
    # exactly: within the trilinear support of one feature cell (+- stride px) at that depth ...
    depth = (X - C) @ Pn[2, :3]
    support_mm = np.sqrt(2) * stride * depth / 400.0
    assert np.all(dist <= support_mm * (1 + 1e-6))
    # ... which is within a voxel diagonal wherever a feature cell is no wider than the voxels
    voxel_diagonal = np.linalg.norm(grid.spacing_mm)
    small = support_mm <= voxel_diagonal
    assert np.all(dist[small] <= voxel_diagonal)
    bin_mm = (far - near) / 6
    assert np.all(np.abs(depth - depth_c) < bin_mm)
    # the value-weighted depth sits at the bin centre (within half a bin)
    assert abs(np.average(depth, weights=vol[nonzero]) - depth_c) < 0.5 * bin_mm


@pytest.mark.numerical
def test_outside_the_frustum_is_zero():
    # narrow camera (long focal length) and a depth range inside the grid: parts of the grid are outside laterally
    # and in depth
    P, grid = oblique_setup(f_px=700.0)
    near_far = (480.0, 515.0)
    rs = RaySpace(image_hw=(24, 32), depth_bins=5, feature_stride=2, depth_range_mm=near_far)
    bp = BackProjection(P, grid, rs, features=3)
    h, w = rs.feature_hw
    out = bp(torch.ones(2, 15, h, w))
    assert out.shape == (2, 3, 18, 22, 26)
    Pn = P / np.linalg.norm(P[2, :3])
    X = grid.centers_mm()
    uvw = X @ Pn[:, :3].T + Pn[:, 3]
    u, v, depth = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2], uvw[..., 2]
    inside = (u >= -0.5) & (u <= 31.5) & (v >= -0.5) & (v <= 23.5) & (depth >= near_far[0]) & (depth <= near_far[1])
    assert 0.1 < inside.mean() < 0.9, 'the test geometry must have voxels on both sides of the frustum'
    expect = torch.from_numpy(inside.astype(np.float32)).expand_as(out)
    assert torch.allclose(out, expect, atol=1e-6)          # 1 inside (constant features, border padding), 0 outside
    assert np.array_equal(frustum_mask(P, grid, rs), inside)


@pytest.mark.unit
def test_gradient_reaches_the_features():
    P, grid = oblique_setup()
    rs = RaySpace(image_hw=(24, 32), depth_bins=4, feature_stride=4)
    bp = BackProjection(P, grid, rs, features=2)
    feats = torch.zeros(1, 8, 6, 8, requires_grad=True)
    bp(feats).sum().backward()
    # each voxel distributes weight 1 over its cells: total gradient = number of in-frustum voxels x features
    assert torch.isclose(feats.grad.sum(), bp.frustum.sum() * 2, rtol=1e-5)
    assert 'sampling_grid' not in bp.state_dict() and 'frustum' not in bp.state_dict()


@pytest.mark.unit
def test_coarsened_grid_keeps_the_box():
    grid = VoxelGrid((-24.0, -25.0, -12.0), (4.0, 5.0, 3.0), (12, 8, 4))
    coarse = grid.coarsened(4)
    assert coarse.shape == (3, 2, 1)
    fine = grid.centers_mm()                                # (nz, ny, nx, 3)
    block_mean = fine.reshape(1, 4, 2, 4, 3, 4, 3).mean(axis=(1, 3, 5))
    assert np.allclose(coarse.centers_mm(), block_mean, atol=GEOMETRY_ATOL)
    assert np.allclose(np.sort(coarse.corners_mm(), axis=0), np.sort(grid.corners_mm(), axis=0))


@pytest.mark.unit
def test_bad_input_is_refused():
    P, grid = oblique_setup()
    rs = RaySpace(image_hw=(24, 32), depth_bins=4, feature_stride=4)
    bp = BackProjection(P, grid, rs, features=2)
    with pytest.raises(ValueError, match='encoder features'):
        bp(torch.zeros(1, 7, 6, 8))
    with pytest.raises(ValueError, match='encoder features'):
        bp(torch.zeros(1, 8, 8, 6))
    with pytest.raises(ValueError, match='feature_stride'):
        RaySpace(image_hw=(24, 30), depth_bins=4, feature_stride=4)
    with pytest.raises(ValueError, match='depth_range_mm'):
        RaySpace(image_hw=(24, 32), depth_bins=4, depth_range_mm=(10.0, 5.0))
    with pytest.raises(ValueError, match='3, 4'):
        normalize_projection(np.zeros((3, 3)))
    with pytest.raises(ValueError, match='singular'):
        normalize_projection(np.zeros((3, 4)))
    behind = VoxelGrid((-24.0, -25.0, -12.0), (4.0, 5.0, 3.0), (13, 11, 9))
    R = rotation(25.0, -10.0)
    P_inside = pinhole(400.0, 16, 12, R, [0.0, 0.0, 0.0])   # source inside the grid
    with pytest.raises(ValueError, match='behind the X-ray source'):
        BackProjection(P_inside, behind, rs, features=2)
    P_away = pinhole(400.0, 16, 12, R, 500.0 * R[2])         # looking away from the grid
    with pytest.raises(ValueError, match='behind|frustum'):
        BackProjection(P_away, behind, rs, features=2)
    with pytest.raises(ValueError, match='VoxelGrid'):
        VoxelGrid((0, 0, 0), (1.0, -1.0, 1.0), (2, 2, 2))
