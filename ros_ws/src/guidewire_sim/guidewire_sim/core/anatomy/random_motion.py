"""A random smooth periodic motion for any vessel tree (the procedural trees' motion, issue 38).

    u(x, t) = p(x) sum_k s_k(t) A_k exp(-|x - c_k|^2 / (2 sigma_k^2)) e_k

``K`` Gaussian displacement modes centred on random points ``c_k`` of the tree, each with its own direction
``e_k`` (unit), amplitude ``A_k`` and width ``sigma_k``, driven by ``s_k(t) = sin(2 pi t / T + phase_k)``
(``waveform='sine'``) or by the cardiac waveform of :mod:`.motion` (``'cardiac'``, a beat of period ``T``);
``p(x) = 1 - exp(-|x - x_ins|^2 / (2 r_pin^2))`` keeps the introducer still (the wire enters a fixed sheath).
The field is C-infinity in space and time, so the tree moves without tearing; the amplitudes are small against
the widths (max |grad u| <= sum A_k / (sigma_k sqrt(e)) + the pin's term), so it does not fold (tested: det J > 0).
Millimetres, seconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .motion import FieldMotion, SeparableField, cardiac_waveform
from .tree import VesselTree

WAVEFORMS = ('sine', 'cardiac')


@dataclass(frozen=True)
class RandomMotionConfig:
    """Ranges the motion of one tree is drawn from (``(lo, hi)`` uniform)."""

    modes: tuple[int, int] = (1, 3)
    amplitude_mm: tuple[float, float] = (1.0, 5.0)
    width_mm: tuple[float, float] = (25.0, 60.0)
    period_s: tuple[float, float] = (0.7, 6.0)
    pin_radius_mm: float = 15.0
    cardiac_probability: float = 0.3

    def __post_init__(self) -> None:
        lo, hi = self.modes
        if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi <= 8):
            raise ValueError(f'RandomMotionConfig.modes must be ints 1 <= lo <= hi <= 8, got {self.modes}')
        for name in ('amplitude_mm', 'width_mm', 'period_s'):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f'RandomMotionConfig.{name} must be 0 < lo <= hi (finite), got {(lo, hi)}')
        if self.amplitude_mm[1] > 0.5 * self.width_mm[0]:
            raise ValueError('RandomMotionConfig: the largest amplitude must stay below half the smallest width '
                             '(the field would fold)')
        if not (math.isfinite(self.pin_radius_mm) and self.pin_radius_mm > 0):
            raise ValueError(f'RandomMotionConfig.pin_radius_mm must be > 0, got {self.pin_radius_mm}')
        if not 0 <= self.cardiac_probability <= 1:
            raise ValueError('RandomMotionConfig.cardiac_probability must be in [0, 1]')


class RandomSmoothField(SeparableField):
    """The field above, drawn for ``tree`` from ``rng``."""

    def __init__(self, tree: VesselTree, rng: np.random.Generator,
                 config: RandomMotionConfig = RandomMotionConfig()) -> None:
        self.config = config
        pts = tree.all_points()
        k = int(rng.integers(config.modes[0], config.modes[1] + 1))
        self.centres_mm = pts[rng.integers(0, len(pts), size=k)].copy()
        d = rng.normal(size=(k, 3))
        self.directions = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.amplitudes_mm = rng.uniform(*config.amplitude_mm, size=k)
        self.widths_mm = rng.uniform(*config.width_mm, size=k)
        self.phases = rng.uniform(0.0, 2.0 * math.pi, size=k)
        self.period_s = float(rng.uniform(*config.period_s))
        self.waveform = 'cardiac' if rng.random() < config.cardiac_probability else 'sine'
        self.pin_mm = np.asarray(tree.insertion.point, float).copy()
        self.max_displacement_mm = float(self.amplitudes_mm.sum())

    def modes(self, points: np.ndarray) -> np.ndarray:
        """(K, P, 3) the modes at ``points`` (P, 3)."""
        p = np.asarray(points, float)
        r2 = ((p[None, :, :] - self.centres_mm[:, None, :]) ** 2).sum(-1)
        g = np.exp(-0.5 * r2 / self.widths_mm[:, None] ** 2)
        pin = 1.0 - np.exp(-0.5 * ((p - self.pin_mm) ** 2).sum(-1) / self.config.pin_radius_mm ** 2)
        return (self.amplitudes_mm[:, None, None] * (g * pin[None, :])[:, :, None]
                * self.directions[:, None, :])

    def weights(self, t_s: float) -> np.ndarray:
        phase = 2.0 * math.pi * t_s / self.period_s + self.phases
        if self.waveform == 'sine':
            return np.sin(phase)
        # the beat's contraction level in [0, 1], mapped to [-1, 1], each mode at its own delay
        return 2.0 * np.asarray(cardiac_waveform(phase / (2.0 * math.pi)), float).reshape(-1) - 1.0

    @property
    def weight_bounds(self) -> np.ndarray:
        return np.ones(len(self.amplitudes_mm))


def random_motion(tree: VesselTree, rng: np.random.Generator,
                  config: RandomMotionConfig = RandomMotionConfig()) -> FieldMotion:
    """A :class:`~.motion.FieldMotion` of ``tree`` with a :class:`RandomSmoothField` drawn from ``rng``."""
    return FieldMotion(tree, RandomSmoothField(tree, rng, config))
