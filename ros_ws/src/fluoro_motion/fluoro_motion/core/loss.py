"""Training loss on the observable (in-plane) displacement components, and target-registration-error metrics.

Paper II-B: a displacement along the projection ray ``l_u`` leaves the line integral of eq. 4 unchanged, so it is
unobservable in a single frame; the network is trained with an MSE "only on the prediction components parallel to
the image plane". Per voxel ``x`` of the DVF grid we take the unit ray ``r(x)`` from the X-ray source ``C`` through
the voxel centre and drop the error's component along it:

    e = u_pred(x) - u_true(x),     e_perp = e - (e . r) r,     loss = sum_x m(x) |e_perp(x)|^2 / sum_x m(x)

(mm^2 per voxel: ``sqrt(loss)`` is the RMS in-plane error in mm; ``m`` an optional voxel weight / mask).
Fields are in torch layout (B, 3, nz, ny, nx) (see :mod:`fluoro_motion.core.field_sampling`).

Metrics: :func:`target_registration_error` moves points by a predicted field (``p -> p + u(p)``, trilinear) and
compares them with their true positions; per-axis errors are named by the ``patient`` frame (RAS+): x = LR,
y = AP, z = IS.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fluoro_motion.core.backproject import ray_directions
from fluoro_motion.core.field_sampling import Outside, VoxelGrid, check_field, displace_points

log = logging.getLogger(__name__)

#: patient-frame axis names of the x, y, z components (RAS+: x right, y anterior, z superior).
AXIS_NAMES = ('LR', 'AP', 'IS')


class InPlaneMSELoss(nn.Module):
    """Masked MSE of the displacement error perpendicular to each voxel's projection ray (mm^2 per voxel).

    ``P`` (3, 4) projection matrix, ``grid`` the DVF grid; ``mask`` optional, in **torch layout** (nz, ny, nx)
    (or (B, 1, nz, ny, nx)), bool or non-negative float weights, e.g. the in-view voxels of
    :func:`fluoro_motion.core.backproject.frustum_mask`; ``None`` weighs every voxel. The unit rays
    (1, 3, nz, ny, nx) and the mask (1, 1, nz, ny, nx) are non-persistent buffers.
    """

    def __init__(self, P: np.ndarray, grid: VoxelGrid, mask: np.ndarray | torch.Tensor | None = None):
        super().__init__()
        self.grid = grid
        rays = ray_directions(P, grid.centers_mm())                               # (nz, ny, nx, 3)
        self.register_buffer('rays', torch.from_numpy(np.ascontiguousarray(rays.transpose(3, 0, 1, 2))[None]).float(),
                             persistent=False)
        self.register_buffer('mask', _as_weights(mask, grid), persistent=False)

    def in_plane(self, field: torch.Tensor) -> torch.Tensor:
        """(B, 3, nz, ny, nx) -> its component perpendicular to the rays, ``v - (v . r) r``."""
        rays = self.rays.to(field.dtype)
        return field - (field * rays).sum(dim=1, keepdim=True) * rays

    def forward(self, predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None,
                full: torch.Tensor | None = None) -> torch.Tensor:
        """Scalar loss; ``mask`` (optional) overrides the constructor's, broadcastable to (B, 1, nz, ny, nx).
        ``full`` (optional, (B,) bool): samples whose whole error counts, along the rays too (targets from the
        breathing prior, every sample of a biplane dataset); the others' in-plane error only."""
        predicted = check_field(predicted, self.grid)
        target = check_field(target, self.grid)
        if predicted.shape != target.shape:
            raise ValueError(f'predicted {tuple(predicted.shape)} and target {tuple(target.shape)} shapes differ')
        weights = self.mask if mask is None else _as_weights(mask, self.grid).to(predicted.device)
        weights = weights.to(predicted.dtype)
        err = predicted - target
        if full is None or not bool(torch.all(full)):
            in_plane = self.in_plane(err)
            err = in_plane if full is None else torch.where(full.view(-1, 1, 1, 1, 1).to(err.device), err, in_plane)
        per_voxel = (err * err).sum(dim=1, keepdim=True)                          # |e_perp|^2, (B, 1, nz, ny, nx)
        total = (weights.expand_as(per_voxel)).sum()
        if total <= 0:
            raise ValueError('the loss mask selects no voxel')
        return (per_voxel * weights).sum() / total


def _as_weights(mask, grid: VoxelGrid) -> torch.Tensor:
    """None / (nz, ny, nx) / (B or 1, 1, nz, ny, nx) mask -> float tensor broadcastable to (B, 1, nz, ny, nx)."""
    if mask is None:
        return torch.ones((1, 1) + grid.torch_shape)
    m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).float()
    if m.dim() == 3:
        m = m[None, None]
    if m.dim() != 5 or m.shape[1] != 1 or tuple(m.shape[2:]) != grid.torch_shape:
        raise ValueError(f'mask must be (nz, ny, nx) = {grid.torch_shape} or (B, 1, nz, ny, nx), got {tuple(m.shape)}')
    if torch.any(m < 0) or not torch.all(torch.isfinite(m)):
        raise ValueError('mask weights must be finite and >= 0')
    return m


# ------------------------------------------------------------------------------------------------ metrics
@dataclass(frozen=True)
class PointErrors:
    """Errors of N points: ``per_point_mm`` (N,) Euclidean, ``per_axis_mm`` (N, 3) absolute per component."""

    per_point_mm: np.ndarray
    per_axis_mm: np.ndarray

    @property
    def mean_mm(self) -> float:
        return float(self.per_point_mm.mean())

    @property
    def std_mm(self) -> float:
        return float(self.per_point_mm.std())

    @property
    def axis_mean_mm(self) -> dict[str, float]:
        """Mean absolute error per patient axis, ``{'LR': .., 'AP': .., 'IS': ..}``."""
        return {name: float(v) for name, v in zip(AXIS_NAMES, self.per_axis_mm.mean(axis=0))}

    def summary(self) -> dict:
        """JSON-ready ``{'mean', 'std', 'axis': {'LR', 'AP', 'IS'}}`` (mm)."""
        return {'mean': self.mean_mm, 'std': self.std_mm, 'axis': self.axis_mean_mm}


def point_errors(predicted_mm: np.ndarray, true_mm: np.ndarray) -> PointErrors:
    """Errors between (N, 3) predicted and true point positions (mm)."""
    pred, true = np.asarray(predicted_mm, float), np.asarray(true_mm, float)
    if pred.ndim != 2 or pred.shape[1] != 3 or pred.shape != true.shape or len(pred) == 0:
        raise ValueError(f'point sets must both be (N, 3) with N >= 1, got {pred.shape} and {true.shape}')
    diff = pred - true
    return PointErrors(np.linalg.norm(diff, axis=1), np.abs(diff))


def target_registration_error(field: torch.Tensor | np.ndarray, grid: VoxelGrid, points_mm: np.ndarray,
                              true_points_mm: np.ndarray, outside: Outside = 'error') -> PointErrors:
    """TRE of preoperative points ``points_mm`` (N, 3) moved by ``field`` (3, nz, ny, nx) against their true
    deformed positions (N, 3). A zero field gives the uncorrected error (= the true displacement)."""
    if isinstance(field, torch.Tensor):
        field = field.detach().cpu().double().numpy()
    moved = displace_points(np.asarray(field, np.float64), grid, np.asarray(points_mm, float), outside)
    return point_errors(moved, true_points_mm)
