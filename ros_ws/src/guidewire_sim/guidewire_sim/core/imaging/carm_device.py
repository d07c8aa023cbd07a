"""The simulated C-arm as a device: what ``carm_sim_node`` runs, without ROS.

It knows the patient (the preoperative CT and the vessel-motion model of the scene, a deterministic function of
time) and the guidewire it is shown, and produces at any sim time the fluoroscopy frame of the moving anatomy
(:class:`~guidewire_sim.core.imaging.frames.FrameRenderer`) with its intrinsics and pose. The motion is the same
object the simulator moves the vessels with (:func:`guidewire_sim.core.scenes.make_motion`), so at equal sim time
the C-arm and the simulator see the vessels in the same place (``test_carm_device``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.imaging.carm import CArm, CArmConfig
from guidewire_sim.core.imaging.drr import DRRConfig
from guidewire_sim.core.imaging.fluoro_image import DEFAULT_DOSE_PER_MM2, WireImageConfig
from guidewire_sim.core.imaging.frames import FrameRenderer

BINNINGS = (1, 2, 4)


@dataclass(frozen=True)
class CArmDeviceConfig:
    """Pose, detector and exposure of the simulated C-arm.

    The default is the view the shipped motion network was trained for: lateral (LAO 90 deg), the 256 x 256
    detector of 1.2 mm pixels (:class:`CArmConfig`), non-contrast, one ray per pixel (the network's 128 x 128
    training frames had 2 x 2 rays per pixel: the same rays), the default frame dose, quantum noise on."""

    rate_hz: float = 15.0
    lao_deg: float = 90.0
    cranial_deg: float = 0.0
    binning: int = 1                 #: detector read out in binning x binning pixels (1: 256 x 256)
    contrast: bool = False           #: True: the contrast-enhanced CT as it is (vessels visible)
    oversample: int = 1              #: rays per pixel and axis
    dose_per_mm2: float = DEFAULT_DOSE_PER_MM2
    noise: bool = True
    wire_visible: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.1 <= self.rate_hz <= 100.0):
            raise ValueError(f'rate_hz must be in [0.1, 100], got {self.rate_hz}')
        if self.binning not in BINNINGS:
            raise ValueError(f'binning must be one of {BINNINGS}, got {self.binning}')
        if not (isinstance(self.oversample, int) and 1 <= self.oversample <= 4):
            raise ValueError(f'oversample must be an integer in [1, 4], got {self.oversample}')
        if not (math.isfinite(self.dose_per_mm2) and self.dose_per_mm2 > 0):
            raise ValueError(f'dose_per_mm2 must be > 0, got {self.dose_per_mm2}')
        CArmConfig(lao_deg=self.lao_deg, cranial_deg=self.cranial_deg)   # validates the angles

    @property
    def carm_config(self) -> CArmConfig:
        return CArmConfig(lao_deg=float(self.lao_deg), cranial_deg=float(self.cranial_deg)).binned(self.binning)


class SimulatedCArm:
    """Frames of the CT moved by ``motion`` (a :class:`~guidewire_sim.core.anatomy.motion.FieldMotion` with a
    separable field, or a static motion: the undeformed CT)."""

    def __init__(self, config: CArmDeviceConfig, motion) -> None:
        self.config = config
        self.carm = CArm(config.carm_config)
        self.motion = motion
        field = getattr(motion, 'field', None)
        if field is not None and not (hasattr(field, 'modes') and hasattr(field, 'weights')):
            raise ValueError('the C-arm renders separable motion fields only (the scenes\' heart, breathing, sway)')
        self.renderer = FrameRenderer(
            self.carm, field, DRRConfig(contrast=bool(config.contrast), oversample=int(config.oversample)),
            dose_per_mm2=float(config.dose_per_mm2), wire=WireImageConfig() if config.wire_visible else None,
            seed=int(config.seed))
        self.frames = 0

    @property
    def period_s(self) -> float:
        return 1.0 / float(self.config.rate_hz)

    def frame(self, t_s: float, wire_points_mm: np.ndarray | None = None) -> np.ndarray:
        """(H, W) float32 line integrals at sim time ``t_s``, the wire polyline (K, 3) mm drawn in if given."""
        img = self.renderer.render(float(t_s), wire_points_mm, noise=bool(self.config.noise))
        self.frames += 1
        return img

    def vessel_points(self, t_s: float) -> np.ndarray:
        """(P, 3) mm: the centerline points the frame at ``t_s`` shows (the motion's, as the simulator's)."""
        return self.motion.points_at(float(t_s))
