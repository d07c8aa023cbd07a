"""Back-projection of 2D encoder features into CT space (paper II-B, Fig. 5), and the projection helpers.

Projection matrix ``P`` (3, 4), float64: homogeneous ``patient`` mm points ``X = (x, y, z, 1)`` -> ``(u, v, w)``,
pixel = ``(u / w, v / w)``; ``u`` along image columns (width), ``v`` along rows (height). :func:`normalize_projection`
rescales ``P`` so that ``|P[2, :3]| = 1``: then ``w`` is the depth in mm of the point along the principal axis,
measured from the X-ray source (the camera centre ``C``, ``P [C, 1] = 0``). Pixel convention: the centre of pixel
(column 0, row 0) is at ``(u, v) = (pixel_center_offset_px, pixel_center_offset_px)`` (0 by default: OpenCV and
``sensor_msgs/CameraInfo``), so the image covers ``u`` in ``[c0 - 0.5, c0 + W - 0.5]``.

Ray space (the volume ``F`` of Fig. 5). The encoder output ``(B, C, h, w)`` is read as ``C = depth_bins * features``
channels, **depth-major**: channel ``c = k * features + j`` is feature ``j`` of depth bin ``k``. It is viewed as
``(B, features, depth_bins, h, w)``: for each feature ``j`` a single-channel volume over (depth, row, column).

* Column ``m`` of the feature map is centred on image column ``c0 + feature_offset_px + feature_stride * m``
  (rows alike). A stack of ``kernel 3, stride 2, padding 1`` convolutions has offset 0 (its output ``m`` is centred
  on input ``2 m``); cells that tile the image (pooling, even kernels) have offset ``(stride - 1) / 2``.
* Depth bin ``k`` covers depths ``[near + k * s, near + (k + 1) * s]``, ``s = (far - near) / depth_bins``
  (centre at ``near + (k + 0.5) s``); by default ``near``/``far`` are the smallest/largest depth of the CT box.

For every voxel centre ``X`` of the output grid, ``G_u = P X`` gives (column, row, depth) -> ray-space indices ->
``grid_sample`` coordinates in [-1, 1]^3 (``align_corners=False`` convention: -1 / +1 is the outer edge of the first
/ last cell; between cell centres trilinear, beyond the outermost centres the border value). Voxels whose centre
projects outside the image or whose depth lies outside ``[near, far]`` are set to zero (outside the frustum).

Depth x features: the paper back-projects a single-channel ``F`` to a single-channel ``F_3D`` and then splits
``F_3D``'s depth dimension into depth x features. With ``features = 1`` this module is exactly that single-channel
back-projection. With ``features = f > 1`` the split is done on the ray-space side instead: each output voxel
receives the ``f`` channels of the depth bin it lies in. For a depth axis aligned with the rays this is the paper's
split of a ``f``-times finer depth axis into (depth, feature) with the feature index varying fastest (hence the
depth-major channel order), but it stays geometrically exact for oblique rays (every feature is sampled at the
voxel's own ray-space position) and costs ``f`` samples per voxel of the coarse grid.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fluoro_motion.core.field_sampling import VoxelGrid

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------- projection
def normalize_projection(P: np.ndarray) -> np.ndarray:
    """(3, 4) projection matrix scaled so that ``|P[2, :3]| = 1`` (then ``w`` = depth along the principal axis, mm)."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise ValueError(f'projection matrix must be a finite (3, 4) array, got shape {P.shape}')
    M = P[:, :3]
    if abs(np.linalg.det(M)) <= 1e-12 * np.linalg.norm(M) ** 3:
        raise ValueError('projection matrix P[:, :3] is singular (no finite X-ray source)')
    return P / np.linalg.norm(P[2, :3])


def camera_center_mm(P: np.ndarray) -> np.ndarray:
    """(3,) X-ray source position: the null space of ``P`` (``P [C, 1] = 0``), ``C = -P[:, :3]^-1 P[:, 3]``."""
    P = normalize_projection(P)
    return -np.linalg.solve(P[:, :3], P[:, 3])


def project_points(P: np.ndarray, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) mm -> pixel coordinates (..., 2) as (u = column, v = row), depth ``w`` (...,) mm."""
    P = normalize_projection(P)
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.shape[-1] != 3:
        raise ValueError(f'points must have shape (..., 3), got {pts.shape}')
    uvw = pts @ P[:, :3].T + P[:, 3]
    w = uvw[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        uv = uvw[..., :2] / w[..., None]
    return uv, w


def ray_directions(P: np.ndarray, points_mm: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors from the X-ray source through each point (the unobservable direction of eq. 4)."""
    pts = np.asarray(points_mm, dtype=np.float64)
    d = pts - camera_center_mm(P)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    if np.any(n <= 0):
        raise ValueError('a point coincides with the X-ray source; its ray direction is undefined')
    return d / n


# ------------------------------------------------------------------------------------------------ ray space
@dataclass(frozen=True)
class RaySpace:
    """Geometry of the ray-space volume ``F``: image size, feature-map sampling, depth bins (see module docstring).

    ``image_hw`` (H, W) px; ``feature_stride`` image pixels per feature cell (must divide H and W);
    ``feature_offset_px``: image-pixel position of feature cell 0's centre relative to pixel 0's centre (``None``:
    ``(stride - 1) / 2``, cells tiling the image); ``depth_bins`` >= 1; ``depth_range_mm`` (near, far) with
    0 < near < far, or ``None`` for the grid's depth extent; ``pixel_center_offset_px``: ``u`` of pixel 0's centre.
    """

    image_hw: tuple[int, int]
    depth_bins: int
    feature_stride: int = 1
    feature_offset_px: float | None = None
    depth_range_mm: tuple[float, float] | None = None
    pixel_center_offset_px: float = 0.0

    def __post_init__(self):
        hw = tuple(int(v) for v in self.image_hw)
        if len(hw) != 2 or min(hw) < 1 or any(int(v) != v for v in self.image_hw):
            raise ValueError(f'image_hw must be two integers >= 1, got {self.image_hw}')
        object.__setattr__(self, 'image_hw', hw)
        if int(self.feature_stride) != self.feature_stride or self.feature_stride < 1 \
                or any(v % int(self.feature_stride) for v in hw):
            raise ValueError(f'feature_stride {self.feature_stride} must be an integer >= 1 dividing image_hw {hw}')
        if int(self.depth_bins) != self.depth_bins or self.depth_bins < 1:
            raise ValueError(f'depth_bins must be an integer >= 1, got {self.depth_bins}')
        if self.feature_offset_px is None:
            object.__setattr__(self, 'feature_offset_px', 0.5 * (self.feature_stride - 1))
        if not np.isfinite(self.feature_offset_px) or not np.isfinite(self.pixel_center_offset_px):
            raise ValueError('feature_offset_px and pixel_center_offset_px must be finite')
        if self.depth_range_mm is not None:
            near, far = (float(v) for v in self.depth_range_mm)
            if not (0 < near < far < np.inf):
                raise ValueError(f'depth_range_mm must be (near, far) with 0 < near < far, got {self.depth_range_mm}')
            object.__setattr__(self, 'depth_range_mm', (near, far))

    @property
    def feature_hw(self) -> tuple[int, int]:
        """(h, w) of the encoder feature map."""
        return self.image_hw[0] // self.feature_stride, self.image_hw[1] // self.feature_stride

    def depth_limits_mm(self, P: np.ndarray, grid: VoxelGrid) -> tuple[float, float]:
        """(near, far): ``depth_range_mm`` or the min / max depth of the corners of ``grid``'s box."""
        if self.depth_range_mm is not None:
            return self.depth_range_mm
        _, w = project_points(P, grid.corners_mm())
        if w.min() <= 0:
            raise ValueError(f'the voxel grid reaches behind the X-ray source (depth {w.min():.1f} mm <= 0); '
                             'give depth_range_mm or move the grid')
        return float(w.min()), float(w.max())

    def ray_space_coordinates(self, P: np.ndarray, grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
        """For every voxel centre of ``grid``: ``grid_sample`` coordinates (nz, ny, nx, 3) as (column, row, depth)
        in [-1, 1] (align_corners=False), and the in-frustum mask (nz, ny, nx) bool."""
        H, W = self.image_hw
        h, w = self.feature_hw
        near, far = self.depth_limits_mm(P, grid)
        uv, depth = project_points(P, grid.centers_mm())
        c0 = self.pixel_center_offset_px
        in_front = depth > 0
        uv = np.where(in_front[..., None], uv, 0.0)
        inside = (in_front & (uv[..., 0] >= c0 - 0.5) & (uv[..., 0] <= c0 + W - 0.5)
                  & (uv[..., 1] >= c0 - 0.5) & (uv[..., 1] <= c0 + H - 0.5)
                  & (depth >= near) & (depth <= far))
        col = (uv[..., 0] - c0 - self.feature_offset_px) / self.feature_stride     # feature-cell index, 0 = centre
        row = (uv[..., 1] - c0 - self.feature_offset_px) / self.feature_stride
        bin_ = (depth - near) / (far - near) * self.depth_bins - 0.5             # depth-bin index, 0 = centre
        # align_corners=False: index i <-> normalised (2 i + 1) / n - 1
        coords = np.stack([(2 * col + 1) / w - 1, (2 * row + 1) / h - 1, (2 * bin_ + 1) / self.depth_bins - 1],
                          axis=-1)
        coords = np.where(inside[..., None], coords, 0.0)                        # outside: masked anyway
        return coords, inside

    def cell_center(self, P: np.ndarray, grid: VoxelGrid, row: float, col: float, depth_bin: float
                    ) -> tuple[np.ndarray, float]:
        """Pixel (u, v) and depth (mm) of the centre of ray-space cell (depth_bin, row, col)."""
        near, far = self.depth_limits_mm(P, grid)
        base = self.pixel_center_offset_px + self.feature_offset_px
        uv = np.array([base + self.feature_stride * col, base + self.feature_stride * row])
        return uv, near + (depth_bin + 0.5) * (far - near) / self.depth_bins


def frustum_mask(P: np.ndarray, grid: VoxelGrid, ray_space: RaySpace) -> np.ndarray:
    """(nz, ny, nx) bool: voxel centres seen by the image and inside the depth range."""
    return ray_space.ray_space_coordinates(P, grid)[1]


class BackProjection(nn.Module):
    """Encoder features (B, depth_bins * features, h, w) -> CT-space features (B, features, nz, ny, nx).

    For a fixed C-arm pose ``P`` and output ``grid`` the sampling coordinates ``G_u`` (1, nz, ny, nx, 3) and the
    frustum mask (1, 1, nz, ny, nx) are precomputed (float64 geometry, stored float32) as non-persistent buffers:
    they follow ``.to()`` but are not in the ``state_dict`` (the geometry comes from the constructor).
    """

    def __init__(self, P: np.ndarray, grid: VoxelGrid, ray_space: RaySpace, features: int):
        super().__init__()
        if int(features) != features or features < 1:
            raise ValueError(f'features must be an integer >= 1, got {features}')
        self.P = normalize_projection(P)
        self.grid = grid
        self.ray_space = ray_space
        self.features = int(features)
        coords, inside = ray_space.ray_space_coordinates(self.P, grid)
        if not inside.any():
            raise ValueError('no voxel of the grid is inside the view frustum of P')
        log.debug('back-projection: %d of %d voxels in the frustum', int(inside.sum()), inside.size)
        self.register_buffer('sampling_grid', torch.from_numpy(coords[None]).float(), persistent=False)
        self.register_buffer('frustum', torch.from_numpy(inside[None, None]).float(), persistent=False)

    @property
    def in_channels(self) -> int:
        return self.ray_space.depth_bins * self.features

    def sample_volume(self, volume: torch.Tensor) -> torch.Tensor:
        """Ray-space volume (B, f, depth_bins, h, w) -> (B, f, nz, ny, nx), zero outside the frustum."""
        d, (h, w) = self.ray_space.depth_bins, self.ray_space.feature_hw
        if volume.dim() != 5 or tuple(volume.shape[2:]) != (d, h, w):
            raise ValueError(f'ray-space volume must be (B, f, {d}, {h}, {w}), got {tuple(volume.shape)}')
        B, f = volume.shape[:2]
        # one sampling grid for the whole batch: fold the batch into the channels
        out = F.grid_sample(volume.reshape(1, B * f, d, h, w), self.sampling_grid.to(volume.dtype),
                            mode='bilinear', padding_mode='border', align_corners=False)
        return out.view(B, f, *out.shape[2:]) * self.frustum.to(volume.dtype)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, depth_bins * features, h, w), channel ``k * features + j`` -> (B, features, nz, ny, nx)."""
        d, f, (h, w) = self.ray_space.depth_bins, self.features, self.ray_space.feature_hw
        if features.dim() != 4 or tuple(features.shape[1:]) != (d * f, h, w):
            raise ValueError(f'encoder features must be (B, {d * f}, {h}, {w}) (= depth_bins x features, h, w), '
                             f'got {tuple(features.shape)}')
        B = features.shape[0]
        return self.sample_volume(features.view(B, d, f, h, w).transpose(1, 2))
