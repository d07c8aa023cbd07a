"""Training fields drawn from a physiological breathing prior (issue 40), beside the paper's random fields.

The paper's random fields (:mod:`fluoro_motion.core.random_fields`) relate no axis to another, so nothing can be
learned about the motion a single view cannot see, and their amplitude rarely reaches the organ-scale IS shift of
a deep breath (the CT is taken beyond tidal inhale: displacements reach 1.55 times the breathing amplitude).
This prior is the simulator's respiratory model (:class:`~guidewire_sim.core.anatomy.motion_models.BreathingField`:
the liver sliding under a still rib cage and spine, ``u(x) = w(x) g(z) sum_k (b_k - ct_level) A_k e_k``) with its
parameters drawn per sample:

* the amplitudes ``A`` (LR either sign, AP, IS) over ranges wider than the held-out patients'
  (:mod:`fluoro_motion.core.patients` is never used here), the breathing phase uniform over the cycle, each of
  LR and AP lagging IS by a random fraction of the cycle (hysteresis), the waveform exponent;
* the spatial part: the dome and inferior gains, the superior falloff, and one of ``weight_maps`` sliding maps
  with their own bone/skin margins, falloffs and anisotropy (drawn once per generator, seeded);
* optionally a small random field on top (``perturbation_probability``) so that the network does not learn that
  all motion is one spatial mode.

A sample's target is the whole 3D field: the training loss for these samples covers the along-ray component too
(:class:`~fluoro_motion.core.loss.InPlaneMSELoss` with ``full``). With the LR amplitude drawn independently of
the others (as the held-out patients' is) one view learns nothing along its rays from this (measured on the
validation shards, :mod:`fluoro_motion.core.model_io`); what the prior buys one view is the organ-scale IS and AP
motion the random fields rarely have. A second view (biplane) sees the rest.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np
import torch

from guidewire_sim.core.anatomy.motion_models import BreathingConfig, BreathingField, breathing_waveform
from guidewire_sim.core.imaging.drr import DisplacementGrid, GridSpec

from .config_checks import finite_range


@dataclass(frozen=True)
class BreathingPriorConfig:
    """Ranges of the breathing prior (uniform draws). ``probability``: share of a dataset's samples drawn from it
    (0: the paper's random fields only, as stages 1-3 of the shipped weights)."""

    probability: float = 0.0
    amplitude_lr_mm: tuple[float, float] = (0.0, 5.0)      #: |LR|, the sign drawn too
    amplitude_ap_mm: tuple[float, float] = (0.0, 15.0)
    amplitude_is_mm: tuple[float, float] = (4.0, 30.0)     #: inhale moves inferior (-z)
    lag_fraction: tuple[float, float] = (-0.2, 0.2)        #: LR and AP phase behind IS, in cycles (each drawn)
    lujan_n: tuple[int, ...] = (1, 2, 3)
    inferior_gain: tuple[float, float] = (0.4, 1.0)
    superior_gain: tuple[float, float] = (0.1, 0.5)
    superior_falloff_mm: tuple[float, float] = (60.0, 140.0)
    weight_maps: int = 4                                   #: sliding maps per generator (1.4 s each to build)
    bone_falloff_mm: tuple[float, float] = (10.0, 25.0)
    skin_falloff_mm: tuple[float, float] = (10.0, 25.0)
    anisotropy_lr: tuple[float, float] = (0.3, 0.6)        #: the x scale of the falloffs (sliding is a shear)
    perturbation_probability: float = 0.5
    perturbation_scale: tuple[float, float] = (0.1, 0.3)   #: times a random field of the dataset's generator
    min_jacobian: float = 0.05                             #: a perturbation that folds the field is dropped

    def __post_init__(self) -> None:
        for name in ('probability', 'perturbation_probability'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f'{name} must be in [0, 1], got {v!r}')
        for name, lo, hi in (('amplitude_lr_mm', 0, 50), ('amplitude_ap_mm', 0, 50), ('amplitude_is_mm', 0, 60),
                             ('lag_fraction', -0.5, 0.5), ('inferior_gain', 0, 2), ('superior_gain', 0, 2),
                             ('superior_falloff_mm', 1, 1000), ('bone_falloff_mm', 1, 200),
                             ('skin_falloff_mm', 1, 200), ('anisotropy_lr', 0.05, 10),
                             ('perturbation_scale', 0, 1)):
            object.__setattr__(self, name, finite_range(name, getattr(self, name), lo, hi))
        if (not isinstance(self.lujan_n, (tuple, list)) or not self.lujan_n
                or not all(isinstance(n, int) and 1 <= n <= 6 for n in self.lujan_n)):
            raise ValueError(f'lujan_n must be integers in [1, 6], got {self.lujan_n!r}')
        object.__setattr__(self, 'lujan_n', tuple(self.lujan_n))
        if not (isinstance(self.weight_maps, int) and 1 <= self.weight_maps <= 64):
            raise ValueError(f'weight_maps must be an integer in [1, 64], got {self.weight_maps!r}')
        if not (math.isfinite(self.min_jacobian) and 0 < self.min_jacobian < 1):
            raise ValueError('min_jacobian must be in (0, 1)')

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


class BreathingPrior:
    """Draws breathing displacement fields on ``grid`` (the dataset's field grid). ``perturb``: optional
    ``(rng) -> (DisplacementGrid, min_jacobian)`` random fields (the dataset's generator) for the perturbation;
    ``jacobian``: ``(values (3, nz, ny, nx)) -> min det(I + grad u)`` used to drop folding perturbations."""

    def __init__(self, grid: GridSpec, config: BreathingPriorConfig, seed: int, ct=None, perturb=None,
                 jacobian=None) -> None:
        from guidewire_sim.core.anatomy.motion_models import sliding_weight_map
        if ct is None:
            from guidewire_sim.core.imaging.ct import load_ct
            ct = load_ct()
        self.grid, self.config, self.perturb, self.jacobian = grid, config, perturb, jacobian
        c = config
        rng = np.random.default_rng([seed, 40])
        base = BreathingField.from_ct(ct)
        self.dome_z_mm, self.inferior_z_mm = base.dome_z_mm, base.inferior_z_mm
        points = grid.points_mm().reshape(-1, 3)
        self.map_configs, self._weights = [], []
        for _ in range(c.weight_maps):
            mc = BreathingConfig(bone_falloff_mm=float(rng.uniform(*c.bone_falloff_mm)),
                                 skin_falloff_mm=float(rng.uniform(*c.skin_falloff_mm)),
                                 anisotropy=(float(rng.uniform(*c.anisotropy_lr)), 0.8, 0.4))
            self.map_configs.append(mc)
            self._weights.append(np.clip(sliding_weight_map(ct, mc)(points), 0.0, 1.0))
        self._points = points

    def sample(self, rng: np.random.Generator) -> tuple[DisplacementGrid, dict]:
        """(field on the grid, record of the draw: amplitude, weights, map, perturbation)."""
        c = self.config
        amp = np.array([rng.uniform(*c.amplitude_lr_mm) * rng.choice((-1.0, 1.0)), rng.uniform(*c.amplitude_ap_mm),
                        -rng.uniform(*c.amplitude_is_mm)])
        n = int(c.lujan_n[int(rng.integers(len(c.lujan_n)))])
        phase = rng.uniform(0.0, 1.0)
        lags = np.array([rng.uniform(*c.lag_fraction), rng.uniform(*c.lag_fraction), 0.0])
        level = np.array([breathing_waveform(phase - lag, 1.0, n, 0.0) for lag in lags], float)
        k = int(rng.integers(len(self._weights)))
        cfg = dataclasses.replace(self.map_configs[k], inferior_gain=float(rng.uniform(*c.inferior_gain)),
                                  superior_gain=float(rng.uniform(*c.superior_gain)),
                                  superior_falloff_mm=float(rng.uniform(*c.superior_falloff_mm)))
        # u(x) = w(x) g(z) sum_k (b_k - ct_level) A_k e_k: the BreathingField's modes with these weights
        field = BreathingField(_Fixed(self._weights[k], self._points), self.dome_z_mm, self.inferior_z_mm, cfg)
        phi = self._weights[k] * field.gain(self._points[:, 2])                   # (N,)
        d = (level - cfg.ct_level) * amp                                          # (3,) at the dome
        u = (phi[:, None] * d[None]).astype(np.float32).reshape(*self.grid.shape_zyx, 3)
        values = torch.from_numpy(np.ascontiguousarray(np.moveaxis(u, -1, 0)))
        record = {'amplitude_mm': amp.tolist(), 'dome_displacement_mm': d.tolist(), 'map': k, 'perturbed': 0.0,
                  'min_jacobian': self.jacobian(values) if self.jacobian is not None else float('nan')}
        if self.perturb is not None and rng.random() < c.perturbation_probability:
            scale = float(rng.uniform(*c.perturbation_scale))
            combined = values + scale * self.perturb(rng).values
            jmin = self.jacobian(combined) if self.jacobian is not None else float('nan')
            if not jmin < c.min_jacobian:
                values, record['perturbed'], record['min_jacobian'] = combined, scale, jmin
        return DisplacementGrid(values.contiguous(), self.grid), record


class _Fixed:
    """A weight map already evaluated at the grid's points (BreathingField asks it only for ``bound``)."""

    def __init__(self, values: np.ndarray, points: np.ndarray) -> None:
        self.values, self.points = values, points
        self.bound = float(values.max()) if len(values) else 1.0

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        if pts.shape == self.points.shape and np.shares_memory(pts, self.points):
            return self.values
        raise ValueError('this weight map is known only at the grid points')
