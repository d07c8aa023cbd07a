"""Fluoroscopy frames of the moving anatomy: the preoperative CT deformed by a vessel-motion field at time t.

:class:`FrameRenderer` is the simulated C-arm's image chain (the ``carm_sim_node`` device, and the closed-loop
evaluation of ``fluoro_motion``): the field's displacement on an 8 mm lattice (:func:`field_grid`, on the
lattice of the motion region of interest :func:`roi_grid`, the grid the motion network predicts on) warps the CT
attenuation (trilinear), the DRR integrates it along the C-arm's rays, the guidewire is drawn in, and quantum
noise is added. The motion is a deterministic function of time (a separable field: ``weights(t) . modes(x)``),
so a renderer built from the same motion as the simulator sees the vessels where the simulator has them.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from guidewire_sim.core.imaging.carm import CArm, CArmConfig
from guidewire_sim.core.imaging.drr import DisplacementGrid, DRRConfig, GridSpec, SlabProjector, ct_attenuation
from guidewire_sim.core.imaging.fluoro_image import (
    DEFAULT_DOSE_PER_MM2,
    WireImageConfig,
    photons_per_pixel,
    quantum_noise,
    wire_line_integral,
)

#: ROI of the network's displacement grid: 32^3 nodes, 8 mm, centred on the isocenter (see the module docstring)
ROI_SPACING_MM = 8.0
ROI_SHAPE_ZYX = (32, 32, 32)


def roi_grid(isocenter_mm=CArmConfig().isocenter_mm) -> GridSpec:
    """The network's displacement grid for a C-arm isocenter (default: (-84, -104, -359) mm origin)."""
    half = (np.array(ROI_SHAPE_ZYX[::-1]) - 1) / 2.0 * ROI_SPACING_MM
    return GridSpec(tuple(float(v) for v in np.asarray(isocenter_mm, float) - half), (ROI_SPACING_MM,) * 3,
                    ROI_SHAPE_ZYX)



def field_grid(ct_corners_mm: np.ndarray, roi: GridSpec) -> GridSpec:
    """8 mm grid on the ROI's lattice covering the CT and the ROI (where the random fields live)."""
    lo = np.minimum(ct_corners_mm.min(0), roi.origin_mm)
    hi = np.maximum(ct_corners_mm.max(0), np.asarray(roi.origin_mm) + (np.array(roi.shape_xyz) - 1) * roi.spacing_mm)
    return GridSpec.around(lo, hi, roi.spacing_mm[0], anchor_mm=roi.origin_mm)



class FrameRenderer:
    """Frames of the CT deformed by a ``SeparableField`` (``modes`` / ``weights``) at time t; ``field`` None: the
    undeformed CT (static anatomy). Non-contrast unless ``drr.contrast``."""

    def __init__(self, carm: CArm, field, drr: DRRConfig = DRRConfig(oversample=2),
                 dose_per_mm2: float = DEFAULT_DOSE_PER_MM2, wire: WireImageConfig | None = WireImageConfig(),
                 seed: int = 0) -> None:
        if field is not None and not (hasattr(field, 'modes') and hasattr(field, 'weights')):
            raise ValueError('FrameRenderer needs a separable motion field (modes and weights) or None')
        if not (math.isfinite(dose_per_mm2) and dose_per_mm2 > 0):
            raise ValueError('dose_per_mm2 must be > 0')
        self.carm, self.field, self.wire = carm, field, wire
        vol = ct_attenuation(drr)
        self.projector = SlabProjector(carm, vol, drr)
        self.grid = field_grid(vol.corners_mm(), roi_grid(carm.config.isocenter_mm))
        self._modes = None if field is None else field.modes(self.grid.points_mm().reshape(-1, 3))   # (K, N, 3)
        self._photons = photons_per_pixel(carm, dose_per_mm2)
        self._gen = torch.Generator()
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the quantum-noise stream from ``seed``."""
        self._gen.manual_seed(int(seed))

    def displacement(self, t_s: float) -> DisplacementGrid | None:
        """The field at ``t_s`` on the renderer's 8 mm lattice (None for static anatomy)."""
        if self._modes is None:
            return None
        u = np.einsum('k,knj->nj', self.field.weights(float(t_s)), self._modes).astype(np.float32)
        u = u.reshape(*self.grid.shape_zyx, 3)
        return DisplacementGrid(torch.from_numpy(np.ascontiguousarray(np.moveaxis(u, -1, 0))), self.grid)

    def render(self, t_s: float, wire_points_mm: np.ndarray | None = None, noise: bool = True) -> np.ndarray:
        """(H, W) float32 line integrals of the frame at ``t_s`` (mm polyline of the wire drawn in if given)."""
        img = self.projector.render(self.displacement(t_s))
        if wire_points_mm is not None and self.wire is not None:
            img = img + wire_line_integral(self.carm, np.asarray(wire_points_mm, float), self.wire)
        if noise:
            img = quantum_noise(img, self._photons, self._gen)
        return img.numpy().astype(np.float32)


