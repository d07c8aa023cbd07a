"""Live shape sensing: one interrogator sample + the introducer's pose -> the wire's shape (``fbg_shape_node``).

Arc lengths here are measured from the fibre's distal end (the wire's tip) at 0, negative towards the proximal
end: a grating at ``tip_distance`` d sits at ``-d`` and the insertion point at ``-insertion``. The fibre's known
pose is taken ``reference_depth_mm`` inside the introducer, where the wire surely lies straight along the
introducer's axis (a few rod elements behind the insertion point: the simulator's wire can start to bend at the
last node behind it, up to one element, 3 mm, inside: telling the reconstruction the wire is straight up to the
exit, ``straight_until_mm``, raised the replayed tip error from 0.14 to 1.1 mm max); from there
:func:`~fbg_shape.core.reconstruct.reconstruct_shape` integrates the curvature the gratings read up to the tip.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .fibre import FibreCalibration
from .reconstruct import ReconstructionConfig, ReferencePose, reconstruct_shape


@dataclass(frozen=True)
class StreamConfig:
    """How the live shape is taken and sampled."""

    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    reference_depth_mm: float = 6.0   #: the reference pose this far inside the introducer (two 3 mm elements)
    step_mm: float = 0.5              #: spacing of the published shape over its distal ``fine_length_mm`` ...
    fine_length_mm: float = 40.0      #: ... (more than the controller's 30 mm sensed length) ...
    coarse_step_mm: float = 2.0       #: ... and behind it, back to the insertion point (fewer poses to send)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.reference_depth_mm) and 0.0 <= self.reference_depth_mm <= 100.0):
            raise ValueError(f'reference_depth_mm must be in [0, 100], got {self.reference_depth_mm}')
        for name in ('step_mm', 'coarse_step_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.05 <= v <= 10.0):
                raise ValueError(f'{name} must be in [0.05, 10], got {v}')
        if not (math.isfinite(self.fine_length_mm) and self.fine_length_mm >= 0.0):
            raise ValueError(f'fine_length_mm must be >= 0, got {self.fine_length_mm}')


class StrainToShape:
    """``shape(...)``: positions (K, 3) mm and frames (K, 3, 3) (columns f1, f2, t) from the insertion point to
    the tip: every ``coarse_step_mm`` up to ``fine_length_mm`` before the tip, every ``step_mm`` from there."""

    def __init__(self, calibration: FibreCalibration, config: StreamConfig = StreamConfig()) -> None:
        self.calibration = calibration
        self.config = config
        self.last_lumen_fit = None      #: what the lumen constraint did to the last shape (None: no lumen)

    def shape(self, tip_distance_mm: np.ndarray, shift_pm: np.ndarray, insertion_mm: float,
              introducer_point_mm: np.ndarray, introducer_frame: np.ndarray,
              lumen=None) -> tuple[np.ndarray, np.ndarray]:
        """``lumen``: the vessels now (:class:`~fbg_shape.core.lumen.Lumen`), for the 'mechanics' reconstruction
        to keep the wire inside (None: no constraint)."""
        d = np.asarray(tip_distance_mm, float)
        shift = np.asarray(shift_pm, float)
        if shift.ndim != 2 or shift.shape != (len(d), self.calibration.n_cores):
            raise ValueError(f'shifts must be (G={len(d)}, C={self.calibration.n_cores}), got {shift.shape}')
        if not (math.isfinite(insertion_mm) and insertion_mm > 0):
            raise ValueError(f'insertion must be finite and > 0 mm, got {insertion_mm}')
        frame = np.asarray(introducer_frame, float)
        depth = self.config.reference_depth_mm
        ref = ReferencePose(-float(insertion_mm) - depth,
                            np.asarray(introducer_point_mm, float) - depth * frame[:, 2], frame)
        order = np.argsort(-d)                     # proximal first: increasing arc length
        # the lumen holds the wire beyond the insertion point (the reference lies inside the introducer)
        est = reconstruct_shape(shift[order], -d[order], self.calibration, ref, 0.0, self.config.reconstruction,
                                lumen=lumen, lumen_from_mm=-float(insertion_mm))
        self.last_lumen_fit = est.lumen_fit
        return est.pose_at(sample_arcs(-float(insertion_mm), self.config))


def sample_arcs(start_mm: float, config: StreamConfig) -> np.ndarray:
    """Increasing arc lengths from ``start_mm`` (< 0) to the tip (0): coarse, then fine over the distal part."""
    split = max(start_mm, -config.fine_length_mm)
    fine = np.linspace(split, 0.0, max(2, int(math.ceil(-split / config.step_mm)) + 1))
    if split <= start_mm + 1e-9:
        return fine
    coarse = np.linspace(start_mm, split, max(2, int(math.ceil((split - start_mm) / config.coarse_step_mm)) + 1))
    return np.concatenate([coarse[:-1], fine])
