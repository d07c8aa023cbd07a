"""Synthetic physiological motion fields: beating heart (paper III-A, Fig. 6) and breathing liver (III-B).

Both are :class:`~guidewire_sim.core.anatomy.motion.SeparableField`: ``u(x, t) = sum_k w_k(t) U_k(x)`` with smooth
spatial modes, so they apply to any point set (centerlines, meshes, the CT grid) and, through
:class:`~guidewire_sim.core.anatomy.motion.FieldMotion`, cost a few microseconds per physics step.

Millimetres, seconds, ``patient`` frame (the diffdrr CT's NIfTI world frame, see ``ct.py``).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from guidewire_sim.core.anatomy.motion import (
    SeparableField,
    breathing_waveform,
    cardiac_level,
    cardiac_waveform,
    smootherstep,
    smoothstep,
)

log = logging.getLogger(__name__)


# ============================================================================================ beating heart
@dataclass(frozen=True)
class HeartMotionConfig:
    """Beating heart: contraction towards the long axis, base-to-apex shortening, twist (paper Fig. 6).

    Strains are the end-systolic values at the heart (inside its ellipsoid). The default strains give a
    heart-mask volume change of about 12 % over the 1 s cycle (measured in ``test_motion.py``).
    """

    period_s: float = 1.0
    phase_s: float = 0.0
    systole_fraction: float = 0.35      #: share of the cycle spent contracting (systole faster than diastole)
    radial_strain: float = 0.0505       #: end-systolic shortening of the distance to the long axis
    longitudinal_strain: float = 0.0255 #: end-systolic base-to-apex shortening (apex fixed)
    twist_deg: float = 3.0              #: end-systolic rotation about the long axis at the ends (opposite signs)
    inner_radius: float = 1.1           #: full motion inside this normalised ellipsoid radius
    outer_radius: float = 2.0           #: no motion beyond it (smooth C2 decay between)

    def __post_init__(self) -> None:
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ValueError(f'period_s must be > 0, got {self.period_s}')
        if not math.isfinite(self.phase_s):
            raise ValueError('phase_s must be finite')
        if not 0.05 <= self.systole_fraction <= 0.95:
            raise ValueError(f'systole_fraction must be in [0.05, 0.95], got {self.systole_fraction}')
        for name in ('radial_strain', 'longitudinal_strain'):
            v = getattr(self, name)
            if not -0.5 < v < 0.5:
                raise ValueError(f'{name} must be in (-0.5, 0.5), got {v}')
        if not abs(self.twist_deg) < 30:
            raise ValueError(f'twist_deg must be in (-30, 30), got {self.twist_deg}')
        if not 0 < self.inner_radius < self.outer_radius:
            raise ValueError('need 0 < inner_radius < outer_radius')


@dataclass(frozen=True)
class HeartGeometry:
    """Heart ellipsoid: ``center`` (3,) mm, ``axes`` (3, 3) rows = unit axes (row 0 = long axis, base->apex),
    ``semi_axes_mm`` (3,), ``apex_mm``: position of the apex along the long axis from the center."""

    center: np.ndarray
    axes: np.ndarray
    semi_axes_mm: np.ndarray
    apex_mm: float

    @classmethod
    def from_mask_points(cls, points: np.ndarray) -> HeartGeometry:
        """Principal axes of the heart voxels (N, 3) mm; long axis oriented to the apex (anterior-inferior)."""
        pts = np.asarray(points, float)
        center = pts.mean(0)
        evals, evecs = np.linalg.eigh(np.cov((pts - center).T))
        order = np.argsort(evals)[::-1]
        evals, axes = evals[order], evecs[:, order].T.copy()
        # apex is anterior (+y) and inferior (-z) of the base in the patient (RAS) frame
        if axes[0] @ np.array([0.0, 1.0, -1.0]) < 0:
            axes[0] = -axes[0]
        axes[2] = np.cross(axes[0], axes[1])
        semi = np.sqrt(5.0 * evals)            # uniform ellipsoid: variance = a^2 / 5
        s = (pts - center) @ axes[0]
        return cls(center, axes, semi, float(np.percentile(s, 99.5)))


class BeatingHeartField(SeparableField):
    """``u(x, t) = c(t) U(x)``, c the cardiac waveform in [0, 1], 0 at end-diastole (the rest shape).

    With ``r`` the offset from the center, ``s = r . a`` along the long axis ``a`` and ``r_p = r - s a``:
    ``U = f(rho) [-eps_r r_p - eps_l (s - s_apex) a + theta (s / a_long) (a x r_p)]``, where rho is the
    normalised ellipsoid radius and f a C2 envelope (1 inside ``inner_radius``, 0 beyond ``outer_radius``).
    """

    def __init__(self, geometry: HeartGeometry, config: HeartMotionConfig = HeartMotionConfig()) -> None:
        self.geometry = geometry
        self.config = config
        g, c = geometry, config
        # |r_p| <= rho rp_max, |s| <= rho a_long, so |U| <= f(rho) [rho (eps_r rp_max + eps_l a_long)
        # + eps_l |s_apex| + theta rho^2 rp_max]: maximised over a dense rho grid (+1 % for the sampling)
        rp_max = float(max(g.semi_axes_mm[1], g.semi_axes_mm[2]))
        theta = math.radians(abs(c.twist_deg))
        rho = np.linspace(0.0, c.outer_radius, 20001)
        f = 1.0 - smootherstep((rho - c.inner_radius) / (c.outer_radius - c.inner_radius))
        per_rho = f * (rho * (abs(c.radial_strain) * rp_max + abs(c.longitudinal_strain) * float(g.semi_axes_mm[0]))
                       + abs(c.longitudinal_strain) * abs(g.apex_mm) + theta * rho ** 2 * rp_max)
        self.max_displacement_mm = 1.01 * float(per_rho.max())

    @classmethod
    def from_ct(cls, ct=None, config: HeartMotionConfig = HeartMotionConfig()) -> BeatingHeartField:
        """Geometry from the CT heart mask (``load_ct()`` by default)."""
        if ct is None:
            from guidewire_sim.core.imaging.ct import load_ct
            ct = load_ct()
        return cls(HeartGeometry.from_mask_points(ct.voxel_to_patient(np.argwhere(ct.mask('heart')))), config)

    @property
    def weight_bounds(self) -> np.ndarray:
        return np.ones(1)

    def weights(self, t_s: float) -> np.ndarray:
        c = self.config
        return np.array([cardiac_level(t_s, c.period_s, c.phase_s, c.systole_fraction)])

    def contraction(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Contraction level c(t) in [0, 1] (vectorised)."""
        c = self.config
        return cardiac_waveform((np.asarray(t_s, float) + c.phase_s) / c.period_s, c.systole_fraction)

    def modes(self, points: np.ndarray) -> np.ndarray:
        g, c = self.geometry, self.config
        r = np.asarray(points, float).reshape(-1, 3) - g.center
        local = r @ g.axes.T                                     # (N, 3) in the ellipsoid frame
        rho = np.sqrt(np.sum((local / g.semi_axes_mm) ** 2, axis=1))
        f = 1.0 - smootherstep((rho - c.inner_radius) / (c.outer_radius - c.inner_radius))
        a = g.axes[0]
        s = local[:, 0]
        rp = r - s[:, None] * a
        theta = math.radians(c.twist_deg)
        u = (-c.radial_strain * rp - c.longitudinal_strain * (s - g.apex_mm)[:, None] * a
             + theta * (s / g.semi_axes_mm[0])[:, None] * np.cross(a, rp))
        return (f[:, None] * u)[None]


def heart_volume_change(field: BeatingHeartField, mask: np.ndarray, affine: np.ndarray, n_phases: int = 21,
                        stride: int = 1) -> dict[str, float]:
    """Relative heart volume change over one cycle, ``1 - V_min / V_max``, measured two ways.

    ``jacobian``: the integral of det(I + grad u) over the mask voxels (every ``stride``-th voxel along i, j);
    ``mesh``: the volume of the closed voxel-face surface of the mask with its vertices displaced.
    Also returns the phase (s) of minimum volume.
    """
    from guidewire_sim.core.anatomy.motion import closed_mesh_volume, jacobian_determinant, mask_surface_mesh
    c = field.config
    end_systole = (c.systole_fraction * c.period_s - c.phase_s) % c.period_s
    times = np.unique(np.append(np.linspace(0.0, c.period_s, n_phases), end_systole))
    sub = np.zeros_like(mask, bool)
    sub[::stride, ::stride, :] = mask[::stride, ::stride, :]
    vox = np.argwhere(sub).astype(float)
    pts = vox @ affine[:3, :3].T + affine[:3, 3]
    verts, faces = mask_surface_mesh(mask, affine)
    jac, mesh = [], []
    for t in times:
        jac.append(float(jacobian_determinant(field, pts, float(t)).mean()))
        mesh.append(closed_mesh_volume(verts + field.displacement(verts, float(t)), faces))
    jac, mesh = np.array(jac), np.array(mesh)
    k = int(np.argmin(mesh))
    return {'jacobian': float(1.0 - jac.min() / jac.max()), 'mesh': float(1.0 - mesh.min() / mesh.max()),
            'rest_volume_ml': float(mesh[0] / 1000.0), 'min_phase_s': float(times[k])}


# ========================================================================================= breathing liver
#: Structures that stay still while the organs slide against them (paper III-B: "sliding motion of the
#: organs against the thoracic cage").
STATIC_STRUCTURES = (tuple(f'rib_{s}_{i}' for s in ('left', 'right') for i in range(1, 13))
                     + tuple(f'vertebrae_{v}' for v in ('C1', 'C2', 'C3', 'C4', 'C5', 'C6', 'C7')
                             + tuple(f'T{i}' for i in range(1, 13)) + ('L1', 'L2', 'L3', 'L4', 'L5', 'S1'))
                     + ('sternum', 'costal_cartilages', 'sacrum', 'scapula_left', 'scapula_right',
                        'clavicula_left', 'clavicula_right', 'humerus_left', 'humerus_right', 'spinal_cord'))


@dataclass(frozen=True)
class BreathingConfig:
    """Breathing: ``u(x, t) = w(x) g(z) sum_k (b(t + phase_k) - ct_level) A_k e_k``.

    ``amplitude_mm`` (LR = x, AP = y, IS = z) is the displacement from end-exhale to end-inhale at the dome
    (inhale: inferior and anterior). ``b`` is the Lujan waveform (0 exhale, 1 inhale); ``ct_level`` is the
    breathing level at which the CT (the rest shape) was taken (> 1: a deeper breath hold than tidal inhale).
    ``g`` is 1 at the liver dome, ``inferior_gain`` at its inferior tip, ``superior_gain`` far above the dome;
    ``w`` in [0, 1] is 0 at the static bones and outside the body, 1 deep inside the cavity.
    The defaults give 8.7 +- 4 mm over the liver (paper: 8.74 +- 4.06 mm over the hepatic veins).
    """

    period_s: float = 4.0
    phase_s: float = 0.0
    amplitude_mm: tuple[float, float, float] = (1.0, 4.15, -9.4)
    axis_phase_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lujan_n: int = 2
    ct_level: float = 1.55
    inferior_gain: float = 0.7
    superior_gain: float = 0.3
    superior_falloff_mm: float = 100.0
    bone_margin_mm: float = 5.0          #: w = 0 within this distance of a static bone
    bone_falloff_mm: float = 15.0        #: w rises smoothly to 1 over this (scaled) distance beyond the margin
    skin_margin_mm: float = 5.0          #: w = 0 within this depth under the skin (body wall)
    skin_falloff_mm: float = 15.0
    #: distance scale per axis (x, y, z): along axis k the falloffs are ``falloff / anisotropy_k`` mm. The map's
    #: Jacobian is ``1 + a(t) . grad(w g)``, so the falloff along the main motion (IS) must be long compared
    #: with the amplitude (about > 1.5 |a_k|), while across it (LR) it may be short: sliding is a shear.
    anisotropy: tuple[float, float, float] = (1.0, 0.8, 0.4)
    grid_mm: float = 4.0                 #: weight-map grid spacing
    smoothing_mm: float = 4.0            #: Gaussian smoothing of the weight map
    interpolation_order: int = 3         #: 3: C2 cubic B-spline; 1: trilinear (faster on huge point sets)

    def __post_init__(self) -> None:
        for name in ('period_s', 'superior_falloff_mm', 'bone_falloff_mm', 'skin_falloff_mm', 'grid_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v}')
        for name in ('bone_margin_mm', 'skin_margin_mm', 'smoothing_mm'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'{name} must be >= 0')
        if len(self.anisotropy) != 3 or not all(0 < a <= 10 for a in self.anisotropy):
            raise ValueError('anisotropy needs 3 values in (0, 10]')
        if len(self.amplitude_mm) != 3 or len(self.axis_phase_s) != 3:
            raise ValueError('amplitude_mm and axis_phase_s need 3 values (LR x, AP y, IS z)')
        if not all(math.isfinite(v) for v in (*self.amplitude_mm, *self.axis_phase_s, self.phase_s, self.ct_level)):
            raise ValueError('amplitudes, phases and ct_level must be finite')
        if not (isinstance(self.lujan_n, int) and 1 <= self.lujan_n <= 6):
            raise ValueError(f'lujan_n must be an integer in [1, 6], got {self.lujan_n}')
        for name in ('inferior_gain', 'superior_gain'):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f'{name} must be in [0, 1]')
        if self.interpolation_order not in (1, 3):
            raise ValueError('interpolation_order must be 1 or 3')

    def scaled(self, factor: float) -> BreathingConfig:
        """Same motion with every amplitude multiplied by ``factor``."""
        return replace(self, amplitude_mm=tuple(float(a) * factor for a in self.amplitude_mm))


@dataclass(frozen=True)
class WeightMap:
    """Sliding weight w(x) in [0, 1] on a regular grid: ``coeffs`` (I, J, K) (B-spline coefficients for order 3,
    values for order 1), ``index_from_patient`` (4, 4) mm -> grid index, ``bound``: max |w| (a true bound)."""

    coeffs: np.ndarray
    index_from_patient: np.ndarray
    order: int
    bound: float

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) mm -> (N,) weights (C2 for order 3)."""
        from scipy import ndimage
        pts = np.asarray(points, float).reshape(-1, 3)
        idx = pts @ self.index_from_patient[:3, :3].T + self.index_from_patient[:3, 3]
        idx = np.clip(idx, 0.0, np.array(self.coeffs.shape) - 1.0)
        return ndimage.map_coordinates(self.coeffs, idx.T, order=self.order, mode='mirror', prefilter=False)


_WEIGHT_CACHE: dict[tuple, WeightMap] = {}


def sliding_weight_map(ct, config: BreathingConfig = BreathingConfig()) -> WeightMap:
    """w(x) from the CT (computed once per CT and config, cached): 0 at static bones and outside the body.

    On a ``grid_mm`` grid: bones = any static-structure voxel in a cell, body = cells of mean HU > -400 with
    the holes of each axial slice filled (lungs, trachea); ``w = S((d_bone - margin) / falloff) *
    S((d_skin - margin) / falloff)`` with S the C1 smoothstep and d Euclidean distances with the axes scaled by
    ``anisotropy``, then Gaussian-smoothed.
    """
    from scipy import ndimage
    c = config
    key = (id(ct), c.bone_margin_mm, c.bone_falloff_mm, c.skin_margin_mm, c.skin_falloff_mm, c.grid_mm,
           c.smoothing_mm, c.interpolation_order, tuple(c.anisotropy))
    if key in _WEIGHT_CACHE:
        return _WEIGHT_CACHE[key]
    spacing = np.asarray(ct.spacing_mm, float)
    f = np.maximum(1, np.round(c.grid_mm / spacing)).astype(int)
    shape = np.array(ct.shape)
    nb = -(-shape // f)
    pad = [(0, int(n * ff - s)) for n, ff, s in zip(nb, f, shape)]

    def blocks(a: np.ndarray, fill) -> np.ndarray:
        a = np.pad(a, pad, constant_values=fill)
        return a.reshape(nb[0], f[0], nb[1], f[1], nb[2], f[2])

    ids = [ct.structures[n] for n in STATIC_STRUCTURES if n in ct.structures]
    bone = blocks(np.isin(ct.labels, ids), False).any(axis=(1, 3, 5))
    hu = blocks(ct.hu.astype(np.float32), -1000.0).mean(axis=(1, 3, 5))
    body = hu > -400.0
    for k in range(body.shape[2]):
        body[:, :, k] = ndimage.binary_fill_holes(body[:, :, k])
    cell = f * spacing
    # anisotropic distances: grid axis i runs along the patient axis of the largest affine entry in column i
    axis_of = np.argmax(np.abs(np.asarray(ct.affine)[:3, :3]), axis=0)
    scaled = cell * np.asarray(c.anisotropy, float)[axis_of]
    d_bone = ndimage.distance_transform_edt(~bone, sampling=scaled) if bone.any() else np.full(bone.shape, 1e9)
    d_skin = ndimage.distance_transform_edt(body, sampling=scaled)
    w = (smoothstep((d_bone - c.bone_margin_mm) / c.bone_falloff_mm)
         * smoothstep((d_skin - c.skin_margin_mm) / c.skin_falloff_mm))
    if c.smoothing_mm > 0:
        w = ndimage.gaussian_filter(w, sigma=c.smoothing_mm / cell, mode='nearest')
    if c.interpolation_order == 3:
        coeffs = ndimage.spline_filter(w, order=3, mode='mirror')
        # a cubic B-spline is a convex combination of its coefficients: |w| <= max |coeffs|
        bound = float(np.abs(coeffs).max())
    else:
        coeffs, bound = w, float(np.abs(w).max())
    # grid index g <-> fine voxel index v = g * f + (f - 1) / 2
    fine_from_grid = np.eye(4)
    fine_from_grid[:3, :3] = np.diag(f)
    fine_from_grid[:3, 3] = (f - 1) / 2.0
    index_from_patient = np.linalg.inv(np.asarray(ct.affine) @ fine_from_grid)
    wm = WeightMap(coeffs.astype(float), index_from_patient, c.interpolation_order, bound)
    _WEIGHT_CACHE[key] = wm
    log.debug('sliding weight map %s cells of %s mm, bound %.3f', coeffs.shape, np.round(cell, 2), bound)
    return wm


class BreathingField(SeparableField):
    """Respiratory motion of the abdominal organs sliding under a static rib cage and spine (paper III-B).

    Three modes (one per axis) ``U_k(x) = w(x) g(z) A_k e_k`` with weights ``b(t + phase + phase_k) - ct_level``.
    The map's Jacobian is exactly ``1 + a(t) . grad(w g)`` (rank-one gradient), kept > 0 by the falloffs.
    """

    def __init__(self, weight: WeightMap, dome_z_mm: float, inferior_z_mm: float,
                 config: BreathingConfig = BreathingConfig()) -> None:
        if not dome_z_mm > inferior_z_mm:
            raise ValueError('dome_z_mm must be above inferior_z_mm')
        self.weight = weight
        self.dome_z_mm = float(dome_z_mm)
        self.inferior_z_mm = float(inferior_z_mm)
        self.config = config
        c = config
        self._amp = np.asarray(c.amplitude_mm, float)
        self._phases = np.asarray(c.axis_phase_s, float) + c.phase_s
        wb = self.weight_bounds
        self.max_displacement_mm = float(np.linalg.norm(wb * np.abs(self._amp)) * weight.bound)

    @classmethod
    def from_ct(cls, ct=None, config: BreathingConfig = BreathingConfig()) -> BreathingField:
        """Weight map from the CT, dome and inferior tip from the liver mask (``load_ct()`` by default)."""
        if ct is None:
            from guidewire_sim.core.imaging.ct import load_ct
            ct = load_ct()
        z = ct.voxel_to_patient(np.argwhere(ct.mask('liver')))[:, 2]
        return cls(sliding_weight_map(ct, config), float(np.percentile(z, 99.5)), float(np.percentile(z, 0.5)),
                   config)

    @property
    def weight_bounds(self) -> np.ndarray:
        lvl = self.config.ct_level
        return np.full(3, max(abs(1.0 - lvl), abs(lvl)))

    def level(self, t_s: np.ndarray | float) -> np.ndarray | float:
        """Breathing level b(t) in [0, 1] (0 end-exhale, 1 end-inhale), axis-independent phase."""
        c = self.config
        return breathing_waveform(t_s, c.period_s, c.lujan_n, c.phase_s)

    def weights(self, t_s: float) -> np.ndarray:
        c = self.config
        return np.cos((math.pi / c.period_s) * (t_s + self._phases)) ** (2 * c.lujan_n) - c.ct_level

    def gain(self, z_mm: np.ndarray) -> np.ndarray:
        """g(z): 1 at the dome, ``inferior_gain`` at the inferior tip and below, ``superior_gain`` far above (C1)."""
        c = self.config
        z = np.asarray(z_mm, float)
        below = c.inferior_gain + (1.0 - c.inferior_gain) * smoothstep(
            (z - self.inferior_z_mm) / (self.dome_z_mm - self.inferior_z_mm))
        above = 1.0 - (1.0 - c.superior_gain) * smoothstep((z - self.dome_z_mm) / c.superior_falloff_mm)
        return np.where(z <= self.dome_z_mm, below, above)

    def modes(self, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, 3)
        phi = self.weight(pts) * self.gain(pts[:, 2])          # (N,)
        out = np.zeros((3, len(pts), 3))
        for k in range(3):
            out[k, :, k] = phi * self._amp[k]
        return out

    def displacement(self, points: np.ndarray, t_s: float) -> np.ndarray:
        pts = np.asarray(points, float).reshape(-1, 3)
        phi = self.weight(pts) * self.gain(pts[:, 2])
        return phi[:, None] * (self.weights(t_s) * self._amp)[None, :]
