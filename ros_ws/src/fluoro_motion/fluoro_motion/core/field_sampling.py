"""CT-space voxel grids and displacement fields on them: layout converters and trilinear sampling at mm points.

Conventions (shared by the back-projection, the loss, the metrics and the centerline update):

* A :class:`VoxelGrid` is an axis-aligned box of voxel *centres* in the ``patient`` frame (mm):
  voxel ``(i, j, k)`` (indices along x, y, z) sits at ``origin_mm + (i, j, k) * spacing_mm``;
  ``shape = (nx, ny, nz)``.
* A displacement field ``u`` (mm, deformed position = ``x + u(x)``) on a grid is stored in one of two layouts:

  - **torch layout** ``(3, nz, ny, nx)`` (or batched ``(B, 3, nz, ny, nx)``): channel ``c`` is the x, y or z
    component; spatial axes in (z, y, x) order, i.e. the ``(C, D, H, W)`` of ``torch.nn.Conv3d`` and
    ``torch.nn.functional.grid_sample``, whose sampling-grid last axis is (x, y, z) = (W, H, D);
  - **xyz layout** ``(nx, ny, nz, 3)`` (numpy): ``u[i, j, k]`` is the vector at voxel ``(i, j, k)``.

  :func:`field_xyz_to_torch` and :func:`field_torch_to_xyz` convert (exact, copies).
* Sampling uses ``grid_sample(..., align_corners=True)``: normalised coordinate -1 / +1 is the centre of the
  first / last voxel, so a field that is linear in x is reproduced exactly inside the grid (trilinear).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

log = logging.getLogger(__name__)

#: How points outside the grid's box of voxel centres are treated by :func:`sample_field`.
Outside = Literal['error', 'border', 'zeros']

#: Points this far (mm) outside the box of voxel centres still count as inside for ``outside='error'``
#: (round-off of points that lie on the boundary).
BOUNDARY_SLACK_MM = 1e-6


@dataclass(frozen=True)
class VoxelGrid:
    """Axis-aligned grid of voxel centres in the ``patient`` frame.

    ``origin_mm`` (3,): centre of voxel (0, 0, 0); ``spacing_mm`` (3,) > 0; ``shape`` (nx, ny, nz), each >= 1.
    """

    origin_mm: tuple[float, float, float]
    spacing_mm: tuple[float, float, float]
    shape: tuple[int, int, int]

    def __post_init__(self):
        origin = tuple(float(v) for v in np.asarray(self.origin_mm, float).ravel())
        spacing = tuple(float(v) for v in np.asarray(self.spacing_mm, float).ravel())
        shape_arr = np.asarray(self.shape).ravel()
        if len(origin) != 3 or len(spacing) != 3 or shape_arr.size != 3:
            raise ValueError('VoxelGrid needs 3 values each for origin_mm, spacing_mm and shape (x, y, z)')
        if not all(np.isfinite(origin)) or not all(np.isfinite(spacing)) or min(spacing) <= 0:
            raise ValueError(f'VoxelGrid spacing_mm must be finite and > 0 and origin_mm finite, got '
                             f'{spacing} / {origin}')
        if not all(float(n).is_integer() and n >= 1 for n in shape_arr):
            raise ValueError(f'VoxelGrid shape must be 3 integers >= 1, got {tuple(self.shape)}')
        object.__setattr__(self, 'origin_mm', origin)
        object.__setattr__(self, 'spacing_mm', spacing)
        object.__setattr__(self, 'shape', tuple(int(n) for n in shape_arr))

    @classmethod
    def from_bounds(cls, lower_mm, upper_mm, shape) -> VoxelGrid:
        """Grid whose first / last voxel centres lie at ``lower_mm`` / ``upper_mm`` (3,) (each shape entry >= 2)."""
        lower, upper = np.asarray(lower_mm, float), np.asarray(upper_mm, float)
        n = np.asarray(shape)
        if lower.shape != (3,) or upper.shape != (3,) or n.shape != (3,) or np.any(n < 2) or np.any(upper <= lower):
            raise ValueError('from_bounds needs lower < upper (3,) and shape (3,) entries >= 2')
        return cls(tuple(lower), tuple((upper - lower) / (n - 1)), tuple(int(v) for v in n))

    @classmethod
    def from_dict(cls, d: dict) -> VoxelGrid:
        """From ``{'origin_mm', 'spacing_mm'}`` plus ``'shape_zyx'`` (as the dataset manifest writes it) or
        ``'shape_xyz'`` / ``'shape'`` (x, y, z order)."""
        if 'shape_zyx' in d:
            shape = tuple(d['shape_zyx'])[::-1]
        elif 'shape_xyz' in d or 'shape' in d:
            shape = tuple(d.get('shape_xyz', d.get('shape')))
        else:
            raise ValueError("grid dict needs 'shape_zyx' or 'shape_xyz'")
        return cls(tuple(d['origin_mm']), tuple(d['spacing_mm']), shape)

    def to_dict(self) -> dict:
        """JSON-ready description (both shape orders spelled out)."""
        return {'origin_mm': list(self.origin_mm), 'spacing_mm': list(self.spacing_mm),
                'shape_xyz': list(self.shape), 'shape_zyx': list(self.torch_shape),
                'layout': 'field[c, k, j, i] = component c (x, y, z) at origin + (i, j, k) * spacing'}

    @property
    def torch_shape(self) -> tuple[int, int, int]:
        """Spatial shape in torch layout, (nz, ny, nx)."""
        nx, ny, nz = self.shape
        return nz, ny, nx

    @property
    def num_voxels(self) -> int:
        return int(np.prod(self.shape))

    @property
    def lower_mm(self) -> np.ndarray:
        """(3,) centre of the first voxel."""
        return np.asarray(self.origin_mm)

    @property
    def upper_mm(self) -> np.ndarray:
        """(3,) centre of the last voxel."""
        return np.asarray(self.origin_mm) + (np.asarray(self.shape) - 1) * np.asarray(self.spacing_mm)

    def centers_mm(self) -> np.ndarray:
        """(nz, ny, nx, 3) float64 voxel centres, spatial axes in torch layout, last axis (x, y, z)."""
        axes = [self.origin_mm[a] + self.spacing_mm[a] * np.arange(self.shape[a]) for a in range(3)]
        z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing='ij')
        return np.stack([x, y, z], axis=-1)

    def corners_mm(self) -> np.ndarray:
        """(8, 3) corners of the box covered by the voxels (centres +- half a voxel)."""
        half = 0.5 * np.asarray(self.spacing_mm)
        lo, hi = self.lower_mm - half, self.upper_mm + half
        return np.array([[(lo, hi)[bx][0], (lo, hi)[by][1], (lo, hi)[bz][2]]
                         for bx in (0, 1) for by in (0, 1) for bz in (0, 1)])

    def coarsened(self, factor: int) -> VoxelGrid:
        """Grid with ``factor`` x fewer voxels per axis covering the same cells: coarse voxel ``i`` is the block of
        fine voxels ``factor*i .. factor*i + factor - 1`` (what ``factor`` = 2**n stride-2 up-samplings such as
        ``ConvTranspose3d(kernel_size=2, stride=2)`` undo), so its centre is the mean of theirs."""
        if int(factor) != factor or factor < 1 or any(n % factor for n in self.shape):
            raise ValueError(f'coarsening factor {factor} must be an integer >= 1 dividing the grid shape {self.shape}')
        spacing = np.asarray(self.spacing_mm)
        origin = np.asarray(self.origin_mm) + 0.5 * (factor - 1) * spacing
        return VoxelGrid(tuple(origin), tuple(spacing * factor), tuple(n // factor for n in self.shape))

    def normalized(self, points_mm: np.ndarray) -> np.ndarray:
        """(..., 3) mm -> (..., 3) grid_sample coordinates (align_corners=True: -1 / +1 at first / last centre).

        An axis with a single voxel maps every point to 0 (that voxel)."""
        pts = np.asarray(points_mm, float)
        span = (np.asarray(self.shape) - 1) * np.asarray(self.spacing_mm)
        safe = np.where(span > 0, span, 1.0)
        return np.where(span > 0, 2.0 * (pts - np.asarray(self.origin_mm)) / safe - 1.0, 0.0)

    def contains(self, points_mm: np.ndarray, slack_mm: float = BOUNDARY_SLACK_MM) -> np.ndarray:
        """(...,) bool: point inside the box of voxel centres (where trilinear sampling needs no padding)."""
        pts = np.asarray(points_mm, float)
        return np.all((pts >= self.lower_mm - slack_mm) & (pts <= self.upper_mm + slack_mm), axis=-1)


# ------------------------------------------------------------------------------------------------ layouts
def field_xyz_to_torch(field_xyz: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(nx, ny, nz, 3) numpy -> (3, nz, ny, nx) torch (a copy)."""
    arr = np.asarray(field_xyz)
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f'xyz-layout field must have shape (nx, ny, nz, 3), got {arr.shape}')
    return torch.from_numpy(np.ascontiguousarray(arr.transpose(3, 2, 1, 0))).to(dtype)


def field_torch_to_xyz(field: torch.Tensor | np.ndarray) -> np.ndarray:
    """(3, nz, ny, nx) or (B, 3, nz, ny, nx) torch/numpy -> (nx, ny, nz, 3) or (B, nx, ny, nz, 3) numpy."""
    arr = field.detach().cpu().numpy() if isinstance(field, torch.Tensor) else np.asarray(field)
    if arr.ndim == 4 and arr.shape[0] == 3:
        return np.ascontiguousarray(arr.transpose(3, 2, 1, 0))
    if arr.ndim == 5 and arr.shape[1] == 3:
        return np.ascontiguousarray(arr.transpose(0, 4, 3, 2, 1))
    raise ValueError(f'torch-layout field must have shape (3, nz, ny, nx) or (B, 3, nz, ny, nx), got {arr.shape}')


def check_field(field: torch.Tensor, grid: VoxelGrid) -> torch.Tensor:
    """Validate a torch-layout field against ``grid``; returns it batched, (B, 3, nz, ny, nx)."""
    if not isinstance(field, torch.Tensor):
        raise ValueError(f'field must be a torch.Tensor, got {type(field).__name__}')
    batched = field if field.dim() == 5 else field.unsqueeze(0) if field.dim() == 4 else None
    if batched is None or batched.shape[1] != 3 or tuple(batched.shape[2:]) != grid.torch_shape:
        nz, ny, nx = grid.torch_shape
        raise ValueError(f'field shape {tuple(field.shape)} does not match (B, 3, {nz}, {ny}, {nx}) of grid '
                         f'{grid.shape} (x, y, z)')
    return batched


# ----------------------------------------------------------------------------------------------- sampling
def sample_field(field: torch.Tensor | np.ndarray, grid: VoxelGrid, points_mm: torch.Tensor | np.ndarray,
                 outside: Outside = 'error') -> torch.Tensor | np.ndarray:
    """Trilinear value of a displacement field at arbitrary mm points.

    ``field``: torch layout (3, nz, ny, nx) or (B, 3, nz, ny, nx), or a numpy array in either torch layout;
    ``points_mm``: (N, 3), or (B, N, 3) for a batched field. Returns (N, 3) / (B, N, 3) mm, numpy float64 if
    ``field`` is numpy (computed in float64), else a tensor of the field's dtype (differentiable in the field).
    ``outside``: points outside the box of voxel centres raise (``'error'``), take the nearest boundary value
    (``'border'``) or get zero displacement (``'zeros'``; blended to zero within one voxel of the boundary).
    """
    if outside not in ('error', 'border', 'zeros'):
        raise ValueError(f"outside must be 'error', 'border' or 'zeros', got {outside!r}")
    as_numpy = not isinstance(field, torch.Tensor)
    fld = torch.from_numpy(np.asarray(field, np.float64)) if as_numpy else field
    batched_in = fld.dim() == 5
    fld = check_field(fld, grid)
    pts = torch.as_tensor(points_mm, dtype=torch.float64) if not isinstance(points_mm, torch.Tensor) else points_mm
    if pts.dim() == 2:
        pts = pts.unsqueeze(0).expand(fld.shape[0], -1, -1)
    if pts.dim() != 3 or pts.shape[-1] != 3 or pts.shape[0] != fld.shape[0]:
        raise ValueError(f'points_mm must be (N, 3) or (B, N, 3) matching the field batch, got {tuple(pts.shape)}')
    if outside == 'error':
        inside = grid.contains(pts.detach().cpu().numpy())
        if not inside.all():
            bad = pts.reshape(-1, 3)[np.flatnonzero(~inside.ravel())[0]].tolist()
            raise ValueError(f'{int((~inside).sum())} point(s) outside the field grid '
                             f'[{grid.lower_mm.round(3).tolist()}, {grid.upper_mm.round(3).tolist()}] mm, '
                             f'e.g. {np.round(bad, 3).tolist()} (use outside="border" or "zeros")')
    norm = _normalized_torch(grid, pts.to(torch.float64)).to(fld.dtype)
    # grid_sample wants (B, D_out, H_out, W_out, 3); the N points become a (N, 1, 1) output volume.
    out = F.grid_sample(fld, norm[:, :, None, None, :], mode='bilinear',
                        padding_mode='border' if outside == 'error' else outside, align_corners=True)
    out = out[:, :, :, 0, 0].transpose(1, 2)          # (B, N, 3)
    if not batched_in and not (isinstance(points_mm, torch.Tensor) and points_mm.dim() == 3):
        out = out[0]
    return out.numpy() if as_numpy else out


def displace_points(field: torch.Tensor | np.ndarray, grid: VoxelGrid, points_mm, outside: Outside = 'error'):
    """``p -> p + u(p)`` for (N, 3) points (same types and conventions as :func:`sample_field`)."""
    disp = sample_field(field, grid, points_mm, outside)
    if isinstance(disp, np.ndarray):
        return np.asarray(points_mm, float) + disp
    return torch.as_tensor(points_mm, dtype=disp.dtype, device=disp.device) + disp


def _normalized_torch(grid: VoxelGrid, pts: torch.Tensor) -> torch.Tensor:
    """Torch version of :meth:`VoxelGrid.normalized` (keeps gradients w.r.t. the points)."""
    origin = torch.tensor(grid.origin_mm, dtype=pts.dtype, device=pts.device)
    span = torch.tensor((np.asarray(grid.shape) - 1) * np.asarray(grid.spacing_mm), dtype=pts.dtype,
                        device=pts.device)
    safe = torch.where(span > 0, span, torch.ones_like(span))
    return torch.where(span > 0, 2.0 * (pts - origin) / safe - 1.0, torch.zeros_like(pts))
