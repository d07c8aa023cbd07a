"""The fibre's calibration and the per-grating inversion: Bragg shifts -> strain -> curvature (and twist).

Strain model (the one ``guidewire_sim.core.sensors.fbg`` simulates; see its docstring for the frames)::

    eps_k = c - r (kappa1 cos theta_k + kappa2 sin theta_k) + r^2 spin omega3     outer core k
    eps_0 = c                                                                   centre core (if any)

``c`` is the common mode of the grating: axial strain plus temperature, which both act on every core alike
(``dlambda / (lambda_B (1 - p_e)) = eps + (alpha + xi) dT / (1 - p_e)``). Per grating the unknowns
``(c, kappa1, kappa2[, omega3])`` are fitted by least squares over the cores that were read: fitting ``c``
jointly *is* the common-mode removal (for symmetric outer cores it equals subtracting their mean; with a centre
core the centre reading pins it). ``omega3`` (the fibre's twist) is only observable with a centre core and
helically spun outer cores. A reading marked NaN (a peak the interrogator lost) is left out of its grating's
fit; a grating whose remaining cores cannot determine the unknowns is dropped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: a grating's fit is accepted when the smallest singular value of its column-scaled design matrix is at least
#: this fraction of the largest (it stays ~0.5-1 for any working core set; it collapses to 0 when a core is lost
#: that the unknowns need)
MIN_DESIGN_CONDITION = 1e-6


@dataclass(frozen=True)
class FibreCalibration:
    """What the reconstruction knows about the fibre: outer core angles at the tip (rad, from f1 towards f2),
    their offset from the axis (mm), whether there is a centre core (last core), the helical spin (rad/mm, core
    angle ``theta_k(d) = theta_k0 - spin d`` at tip distance d), the Bragg shift per unit strain (pm) and the
    length of each grating (mm; a grating reads the mean strain over it)."""

    core_angles_rad: tuple[float, ...]
    core_offset_mm: float
    centre_core: bool = True
    spin_rad_per_mm: float = 0.0
    strain_to_pm: float = 1550.0e3 * (1 - 0.22)
    grating_length_mm: float = 0.0

    def __post_init__(self) -> None:
        a = np.asarray(self.core_angles_rad, float)
        if a.ndim != 1 or len(a) < 3 or not np.all(np.isfinite(a)):
            raise ValueError('FibreCalibration needs at least 3 outer cores with finite angles')
        for name in ('core_offset_mm', 'strain_to_pm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'FibreCalibration.{name} must be finite and > 0, got {v}')
        for name in ('spin_rad_per_mm', 'grating_length_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'FibreCalibration.{name} must be finite and >= 0, got {v}')

    @classmethod
    def from_layout(cls, layout) -> FibreCalibration:
        """From a ``guidewire_sim.core.sensors.fbg.FibreLayout`` (or anything with the same attributes)."""
        return cls(tuple(float(v) for v in np.radians(layout.core_angles_deg)), float(layout.core_offset_mm),
                   bool(layout.centre_core), float(layout.spin_rad_per_mm), float(layout.strain_to_pm),
                   float(layout.grating_length_mm))

    @property
    def n_outer(self) -> int:
        return len(self.core_angles_rad)

    @property
    def n_cores(self) -> int:
        return self.n_outer + int(self.centre_core)

    def design(self, tip_distance_mm: np.ndarray, twist: bool) -> np.ndarray:
        """(G, C, U) design matrices of the per-grating fit, unknowns ``(c, kappa1, kappa2[, omega3])``."""
        d = np.asarray(tip_distance_mm, float)
        theta = np.asarray(self.core_angles_rad)[None, :] - self.spin_rad_per_mm * d[:, None]
        r = self.core_offset_mm
        g = len(d)
        cols = [np.ones((g, self.n_outer)), -r * np.cos(theta), -r * np.sin(theta)]
        if twist:
            cols.append(np.full((g, self.n_outer), r * r * self.spin_rad_per_mm))
        a = np.stack(cols, axis=2)
        if self.centre_core:
            centre = np.zeros((g, 1, a.shape[2]))
            centre[:, 0, 0] = 1.0
            a = np.concatenate([a, centre], axis=1)
        return a

    def column_scale(self, twist: bool) -> np.ndarray:
        """Typical size of each design column (to judge the fit's conditioning independently of units)."""
        r = self.core_offset_mm
        scale = [1.0, r, r]
        if twist:
            scale.append(r * r * max(self.spin_rad_per_mm, 1e-300))
        return np.asarray(scale)


@dataclass(frozen=True)
class GratingFit:
    """Per-grating result: ``curvature_per_mm`` (G, 2), ``twist_per_mm`` (G,) (0 unless fitted), ``common_mode``
    (G,) strain-equivalent, ``residual_pm`` (G,) rms misfit of the cores used, ``valid`` (G,) fitted or dropped,
    ``cores_used`` (G,)."""

    curvature_per_mm: np.ndarray
    twist_per_mm: np.ndarray
    common_mode: np.ndarray
    residual_pm: np.ndarray
    valid: np.ndarray
    cores_used: np.ndarray


def fit_gratings(shift_pm: np.ndarray, tip_distance_mm: np.ndarray, calibration: FibreCalibration,
                 twist: bool = False) -> GratingFit:
    """Least-squares curvature (and twist) of every grating from its Bragg shifts (G, C) pm; NaN readings are
    left out. Rows that cannot be fitted come back with ``valid`` False and NaN values."""
    shift = np.asarray(shift_pm, float)
    if twist and not (calibration.centre_core and calibration.spin_rad_per_mm > 0):
        raise ValueError('twist can only be fitted with a centre core and helically spun outer cores (spin > 0)')
    strain = shift / calibration.strain_to_pm
    read = np.isfinite(strain)
    a = calibration.design(tip_distance_mm, twist) / calibration.column_scale(twist)
    w = read[:, :, None].astype(float)
    aw = a * w
    y = np.where(read, strain, 0.0)
    n_unknown = a.shape[2]
    if calibration.spin_rad_per_mm == 0.0 and read.all():
        # straight cores, every core read: one design for all gratings (the same test and solve, once)
        sv = np.repeat(np.linalg.svd(aw[:1], compute_uv=False), len(aw), axis=0)
    else:
        sv = np.linalg.svd(aw, compute_uv=False)
    ok = (read.sum(1) >= n_unknown) & (sv[:, -1] > MIN_DESIGN_CONDITION * sv[:, 0])
    u = np.full((len(strain), n_unknown), np.nan)
    resid = np.full(len(strain), np.nan)
    if ok.any():
        ata = np.einsum('gci,gcj->gij', aw[ok], aw[ok])
        aty = np.einsum('gci,gc->gi', aw[ok], y[ok])
        x = np.linalg.solve(ata, aty[:, :, None])[:, :, 0]
        u[ok] = x
        fit = np.einsum('gci,gi->gc', aw[ok], x)
        n_read = read[ok].sum(1)
        resid[ok] = np.sqrt(((fit - y[ok]) ** 2 * read[ok]).sum(1) / n_read) * calibration.strain_to_pm
    u = u / calibration.column_scale(twist)
    tw = u[:, 3] if twist else np.where(ok, 0.0, np.nan)
    return GratingFit(u[:, 1:3].copy(), tw, u[:, 0].copy(), resid, ok, read.sum(1))
