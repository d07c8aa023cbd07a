"""Digitally reconstructed radiographs (DRRs) of the diffdrr CT, static or deformed (paper II-B, eq. 4).

Image model (eq. 4): the pixel value is the line integral of the linear attenuation along the ray from the source
to the pixel, ``p(q) = int mu(x) dl`` (dimensionless; the detector intensity is ``I0 exp(-p)``, see
:mod:`guidewire_sim.core.imaging.fluoro_image` for the quantum noise). Attenuation from HU:
``mu = mu_water (1 + HU / 1000)``, clipped at 0 (air), with ``mu_water`` = 0.0206 / mm (water at ~60 keV, NIST).

Contrast modes. The CT is contrast-enhanced (aorta ~400 HU, portal vein ~150 HU, SVC > 1,000 HU). In the
non-contrast mode (the fluoroscopy the paper assumes) the voxels of the blood-pool labels (:data:`VESSEL_STRUCTURES`)
are set to native blood, 40 HU, and a one-voxel rim around them is clamped to at most 40 HU where it is unlabelled
(partial-volume voxels), so vessels vanish and motion has to be read from organ boundaries, the diaphragm and so on.
The contrast mode renders the CT as it is.

Deformation convention (everywhere in the project): a displacement field ``u`` (mm, ``patient`` frame, on a
regular grid, :class:`DisplacementGrid`) is Lagrangian: the tissue at ``x`` of the preoperative CT moves to
``x + u(x)``. The deformed attenuation is ``mu_def(y) = mu(phi^-1(y))`` with ``phi(x) = x + u(x)``.

Two renderers:

* :func:`render_reference`: ray marching, every sample mapped back through ``phi^-1`` by a fixed-point iteration
  ``x <- y - u(x)`` and the CT sampled trilinearly at full resolution. Slow; the ground truth of the tests.
* :class:`SlabProjector`: for a fixed C-arm pose. Once: the CT is integrated along the rays in slabs (12 mm) of camera
  depth (``planes[k](q)`` = line integral through slab k at pixel q, margin around the detector so tissue can move
  in from outside the field of view). Per frame: each slab is moved by the projection of the displacement of its
  points (a 2-D warp per slab, inverted by a fixed-point iteration on a coarse pixel grid) and weighted by its
  stretch along the ray, ``dz_def / dz``; then one 2-D ``grid_sample`` over all slabs and a sum:
  ``p_def(q) = sum_k s_k(q') planes[k](q')`` with ``q' + delta_k(q') = q``. This is the change of variables of
  the deformed line integral slab by slab; its error (vs :func:`render_reference`) comes from taking the warp
  constant over a slab's depth and from the coarse warp grid, measured in ``test_drr.py``.
"""
from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from guidewire_sim.core.imaging.carm import CArm

log = logging.getLogger(__name__)

#: Blood-pool labels of the TotalSegmentator map set to native blood in the non-contrast mode.
VESSEL_STRUCTURES = ('heart', 'aorta', 'pulmonary_vein', 'brachiocephalic_trunk', 'subclavian_artery_right',
                     'subclavian_artery_left', 'common_carotid_artery_right', 'common_carotid_artery_left',
                     'brachiocephalic_vein_left', 'brachiocephalic_vein_right', 'atrial_appendage_left',
                     'superior_vena_cava', 'inferior_vena_cava', 'portal_vein_and_splenic_vein',
                     'iliac_artery_left', 'iliac_artery_right', 'iliac_vena_left', 'iliac_vena_right')


@dataclass(frozen=True)
class DRRConfig:
    """Attenuation model and renderer resolution."""

    mu_water_per_mm: float = 0.0206   #: water at ~60 keV (NIST XCOM 0.206 cm^2/g)
    contrast: bool = False            #: True: CT as it is; False: blood pools at ``native_blood_hu``
    native_blood_hu: float = 40.0
    step_mm: float = 1.0              #: depth step of the ray integration (precompute and reference)
    slab_mm: float = 12.0             #: slab thickness (camera depth) of the fast renderer
    margin_mm: float = 30.0           #: extra field of view around the detector, at the isocenter (largest motion)
    coarse_mm: float = 8.0            #: node spacing of the coarse warp grid, mm at the isocenter
    inverse_iterations: int = 3       #: fixed-point iterations inverting each slab's warp
    oversample: int = 1               #: sub-rays per pixel and axis in the precompute (anti-aliasing)

    def __post_init__(self) -> None:
        for name in ('mu_water_per_mm', 'step_mm', 'slab_mm', 'coarse_mm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be > 0, got {v}')
        if not (math.isfinite(self.margin_mm) and self.margin_mm >= 0):
            raise ValueError(f'margin_mm must be >= 0, got {self.margin_mm}')
        if not -1000.0 <= self.native_blood_hu <= 200.0:
            raise ValueError(f'native_blood_hu must be in [-1000, 200], got {self.native_blood_hu}')
        if self.step_mm > self.slab_mm:
            raise ValueError('step_mm must not exceed slab_mm')
        if not (isinstance(self.inverse_iterations, int) and 0 <= self.inverse_iterations <= 20):
            raise ValueError('inverse_iterations must be an integer in [0, 20]')
        if not (isinstance(self.oversample, int) and 1 <= self.oversample <= 4):
            raise ValueError('oversample must be an integer in [1, 4]')


# ============================================================================================ volumes and grids
def attenuation_from_hu(hu: np.ndarray, mu_water_per_mm: float) -> np.ndarray:
    """Linear attenuation (1/mm, float32) from HU: ``mu_water (1 + HU / 1000)``, clipped at 0."""
    return (mu_water_per_mm * np.clip(1.0 + np.asarray(hu, np.float32) / 1000.0, 0.0, None)).astype(np.float32)


def non_contrast_hu(ct, native_blood_hu: float = 40.0) -> np.ndarray:
    """HU volume (I, J, K) float32 with the blood pools (and their unlabelled partial-volume rim) at native blood."""
    from scipy import ndimage
    hu = ct.hu.astype(np.float32)
    ids = [ct.structures[n] for n in VESSEL_STRUCTURES if n in ct.structures]
    vessels = np.isin(ct.labels, ids)
    rim = ndimage.binary_dilation(vessels, iterations=1) & ~vessels & (ct.labels == 0)
    hu[vessels] = native_blood_hu
    hu[rim] = np.minimum(hu[rim], native_blood_hu)
    return hu


@dataclass(frozen=True)
class AttenuationVolume:
    """``mu`` (1, 1, K, J, I) float32 torch (``grid_sample`` layout of the CT's (I, J, K) voxels), the CT
    ``affine`` (4, 4) voxel -> patient, and ``normalize_mm`` (3, 4): patient mm -> ``grid_sample`` coordinates
    (align_corners=True, voxel centres at the integer indices)."""

    mu: torch.Tensor
    affine: np.ndarray
    normalize_mm: torch.Tensor

    @classmethod
    def from_array(cls, mu_ijk: np.ndarray, affine: np.ndarray) -> AttenuationVolume:
        mu_ijk = np.asarray(mu_ijk, np.float32)
        if mu_ijk.ndim != 3 or min(mu_ijk.shape) < 2:
            raise ValueError(f'attenuation volume must be 3-D with >= 2 voxels per axis, got {mu_ijk.shape}')
        n = np.array(mu_ijk.shape, float)
        norm = np.diag(np.append(2.0 / (n - 1.0), 1.0))
        norm[:3, 3] = -1.0
        m = (norm @ np.linalg.inv(np.asarray(affine, float)))[:3]
        mu = torch.from_numpy(np.ascontiguousarray(mu_ijk.transpose(2, 1, 0)))[None, None]
        return cls(mu, np.asarray(affine, float), torch.tensor(m, dtype=torch.float32))

    @property
    def shape_ijk(self) -> tuple[int, int, int]:
        k, j, i = self.mu.shape[2:]
        return i, j, k

    def corners_mm(self) -> np.ndarray:
        """(8, 3) patient coordinates of the outer voxel centres."""
        n = np.array(self.shape_ijk) - 1
        ijk = np.array([[a, b, c] for a in (0, n[0]) for b in (0, n[1]) for c in (0, n[2])], float)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def sample(self, points_mm: torch.Tensor) -> torch.Tensor:
        """Trilinear attenuation (...,) at patient points (..., 3); 0 outside the CT."""
        shape = points_mm.shape[:-1]
        g = points_mm.reshape(-1, 3) @ self.normalize_mm[:, :3].T + self.normalize_mm[:, 3]
        out = F.grid_sample(self.mu, g.view(1, 1, 1, -1, 3), mode='bilinear', padding_mode='zeros',
                            align_corners=True)
        return out.view(shape)

    def with_marker(self, center_mm: np.ndarray, mu_per_mm: float, radius_vox: int = 0) -> AttenuationVolume:
        """Copy with the voxels within ``radius_vox`` (Chebyshev) of the voxel nearest ``center_mm`` set to
        ``mu_per_mm`` (a high-density marker for geometry checks)."""
        inv = np.linalg.inv(self.affine)
        ijk = np.rint(inv[:3, :3] @ np.asarray(center_mm, float) + inv[:3, 3]).astype(int)
        n = np.array(self.shape_ijk)
        if np.any(ijk - radius_vox < 0) or np.any(ijk + radius_vox >= n):
            raise ValueError(f'marker at {center_mm} lies outside the volume')
        mu = self.mu.clone()
        i, j, k = ijk
        r = radius_vox
        mu[0, 0, k - r:k + r + 1, j - r:j + r + 1, i - r:i + r + 1] = mu_per_mm
        return AttenuationVolume(mu, self.affine, self.normalize_mm)

    def marker_center_mm(self, center_mm: np.ndarray) -> np.ndarray:
        """Patient position of the voxel :meth:`with_marker` uses for ``center_mm``."""
        inv = np.linalg.inv(self.affine)
        ijk = np.rint(inv[:3, :3] @ np.asarray(center_mm, float) + inv[:3, 3])
        return self.affine[:3, :3] @ ijk + self.affine[:3, 3]


@functools.lru_cache(maxsize=2)
def _ct_attenuation(contrast: bool, mu_water_per_mm: float, native_blood_hu: float) -> AttenuationVolume:
    from guidewire_sim.core.imaging.ct import load_ct
    ct = load_ct()
    hu = ct.hu if contrast else non_contrast_hu(ct, native_blood_hu)
    return AttenuationVolume.from_array(attenuation_from_hu(hu, mu_water_per_mm), ct.affine)


def ct_attenuation(config: DRRConfig = DRRConfig(), ct=None) -> AttenuationVolume:
    """Attenuation volume of the diffdrr CT (``ct``: a :class:`~guidewire_sim.core.imaging.ct.CTVolume`, default the
    cached ``load_ct()``; the two modes of the default CT are cached)."""
    if ct is None:
        return _ct_attenuation(bool(config.contrast), float(config.mu_water_per_mm), float(config.native_blood_hu))
    hu = ct.hu if config.contrast else non_contrast_hu(ct, config.native_blood_hu)
    return AttenuationVolume.from_array(attenuation_from_hu(hu, config.mu_water_per_mm), ct.affine)


@dataclass(frozen=True)
class GridSpec:
    """Regular axis-aligned grid in the patient frame: node ``(i, j, k)`` (along x, y, z) lies at
    ``origin_mm + (i, j, k) * spacing_mm``; arrays on it are stored ``(nz, ny, nx)`` (``shape_zyx``)."""

    origin_mm: tuple[float, float, float]
    spacing_mm: tuple[float, float, float]
    shape_zyx: tuple[int, int, int]

    def __post_init__(self) -> None:
        if len(self.origin_mm) != 3 or not all(math.isfinite(o) for o in self.origin_mm):
            raise ValueError('origin_mm needs 3 finite values')
        if len(self.spacing_mm) != 3 or not all(math.isfinite(s) and s > 0 for s in self.spacing_mm):
            raise ValueError('spacing_mm needs 3 positive values')
        if len(self.shape_zyx) != 3 or not all(isinstance(n, (int, np.integer)) and n >= 2 for n in self.shape_zyx):
            raise ValueError(f'shape_zyx needs 3 integers >= 2, got {self.shape_zyx}')

    @classmethod
    def around(cls, lo_mm, hi_mm, spacing_mm: float, anchor_mm=(0.0, 0.0, 0.0)) -> GridSpec:
        """Smallest grid of nodes on the lattice ``anchor + n * spacing`` covering the box [lo, hi]."""
        lo, hi, a = (np.asarray(v, float) for v in (lo_mm, hi_mm, anchor_mm))
        i0 = np.floor((lo - a) / spacing_mm + 1e-9)
        i1 = np.ceil((hi - a) / spacing_mm - 1e-9)
        n = (i1 - i0 + 1).astype(int)
        return cls(tuple(float(v) for v in a + i0 * spacing_mm), (float(spacing_mm),) * 3,
                   (int(n[2]), int(n[1]), int(n[0])))

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        return self.shape_zyx[::-1]

    def points_mm(self) -> np.ndarray:
        """(nz, ny, nx, 3) node coordinates (x, y, z) mm."""
        axes = [self.origin_mm[a] + self.spacing_mm[a] * np.arange(self.shape_xyz[a]) for a in range(3)]
        z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing='ij')
        return np.stack([x, y, z], axis=-1)

    def normalize(self, points_mm: torch.Tensor) -> torch.Tensor:
        """Patient mm (..., 3) -> ``grid_sample`` coordinates (align_corners=True)."""
        o = torch.tensor(self.origin_mm, dtype=points_mm.dtype)
        ext = torch.tensor([(n - 1) * s for n, s in zip(self.shape_xyz, self.spacing_mm)], dtype=points_mm.dtype)
        return 2.0 * (points_mm - o) / ext - 1.0

    def to_dict(self) -> dict:
        return {'origin_mm': list(map(float, self.origin_mm)), 'spacing_mm': list(map(float, self.spacing_mm)),
                'shape_zyx': list(map(int, self.shape_zyx)),
                'layout': 'values[c, k, j, i] = component c (x, y, z) at origin + (i, j, k) * spacing'}

    @classmethod
    def from_dict(cls, d: dict) -> GridSpec:
        return cls(tuple(d['origin_mm']), tuple(d['spacing_mm']), tuple(int(n) for n in d['shape_zyx']))


@dataclass(frozen=True)
class DisplacementGrid:
    """Lagrangian displacement ``u`` (mm) on a :class:`GridSpec`: ``values`` (3, nz, ny, nx) float32 torch,
    components (x, y, z); the tissue at ``x`` moves to ``x + u(x)``. Trilinear, border-extended outside."""

    values: torch.Tensor
    grid: GridSpec

    def __post_init__(self) -> None:
        if tuple(self.values.shape) != (3, *self.grid.shape_zyx):
            raise ValueError(f'values must have shape (3, {self.grid.shape_zyx}), got {tuple(self.values.shape)}')

    @classmethod
    def from_function(cls, fn, grid: GridSpec) -> DisplacementGrid:
        """``fn``: (N, 3) patient mm -> (N, 3) mm displacement, evaluated at the nodes."""
        pts = grid.points_mm().reshape(-1, 3)
        u = np.asarray(fn(pts), np.float32).reshape(*grid.shape_zyx, 3)
        return cls(torch.from_numpy(np.ascontiguousarray(np.moveaxis(u, -1, 0))), grid)

    @classmethod
    def zeros(cls, grid: GridSpec) -> DisplacementGrid:
        return cls(torch.zeros(3, *grid.shape_zyx), grid)

    def sample(self, points_mm: torch.Tensor) -> torch.Tensor:
        """Displacement (..., 3) at patient points (..., 3) (float32 torch)."""
        shape = points_mm.shape
        g = self.grid.normalize(points_mm.reshape(-1, 3).to(torch.float32))
        out = F.grid_sample(self.values[None], g.view(1, 1, 1, -1, 3), mode='bilinear', padding_mode='border',
                            align_corners=True)
        return out.view(3, -1).T.reshape(shape)

    def inverse_points(self, y_mm: torch.Tensor, iterations: int) -> torch.Tensor:
        """Pre-images ``x`` with ``x + u(x) = y`` by the fixed-point iteration ``x <- y - u(x)`` (a contraction
        while |grad u| < 1; the random and breathing fields stay well below)."""
        x = y_mm - self.sample(y_mm)
        for _ in range(iterations):
            x = y_mm - self.sample(x)
        return x


class SeparableFieldOnGrid:
    """A :class:`~guidewire_sim.core.anatomy.motion.SeparableField` (breathing, beating heart) on a :class:`GridSpec`:
    its spatial modes evaluated once, ``at(t)`` one (K,) x (K, 3 N) product per frame."""

    def __init__(self, field, grid: GridSpec) -> None:
        self.field, self.grid = field, grid
        modes = np.asarray(field.modes(grid.points_mm().reshape(-1, 3)), np.float32)      # (K, N, 3)
        k = len(modes)
        self._modes = torch.from_numpy(np.ascontiguousarray(
            np.moveaxis(modes.reshape(k, *grid.shape_zyx, 3), -1, 1))).reshape(k, -1)    # (K, 3 N)

    def at(self, t_s: float) -> DisplacementGrid:
        w = torch.tensor(np.asarray(self.field.weights(t_s), np.float32))
        return DisplacementGrid((w @ self._modes).view(3, *self.grid.shape_zyx), self.grid)


def ct_field_grid(volume: AttenuationVolume, spacing_mm: float = 8.0, anchor_mm=(0.0, 0.0, 0.0)) -> GridSpec:
    """Grid of ``spacing_mm`` covering the CT volume (for displacement fields that move it)."""
    c = volume.corners_mm()
    return GridSpec.around(c.min(0), c.max(0), spacing_mm, anchor_mm)


# ============================================================================================ renderers
def _camera_depth_range(carm: CArm, volume: AttenuationVolume) -> tuple[float, float]:
    z = carm.to_camera(volume.corners_mm())[:, 2]
    z0 = max(float(z.min()), 1.0)
    z1 = min(float(z.max()), carm.config.source_to_detector_mm)
    if not z1 > z0:
        raise ValueError('the CT is not between the X-ray source and the detector')
    return z0, z1


def _ray_directions(carm: CArm, oversample: int, margin_px: int) -> tuple[torch.Tensor, torch.Tensor]:
    uu, vv = carm.pixel_grid(oversample, margin_px)
    d = carm.pixel_rays(uu, vv)
    return torch.tensor(d, dtype=torch.float32), torch.tensor(np.linalg.norm(d, axis=-1), dtype=torch.float32)


def render_reference(carm: CArm, volume: AttenuationVolume, dvf: DisplacementGrid | None = None,
                     step_mm: float = 1.0, oversample: int = 1, inverse_iterations: int = 6,
                     depth_chunk: int = 16) -> torch.Tensor:
    """Line-integral image (H, W) by ray marching (midpoint rule, ``step_mm`` of camera depth) through the CT,
    deformed by ``dvf`` (every sample pulled back through ``phi^-1``)."""
    if not (step_mm > 0):
        raise ValueError('step_mm must be > 0')
    dirs, ell = _ray_directions(carm, oversample, 0)
    src = torch.tensor(carm.source_mm, dtype=torch.float32)
    z0, z1 = _camera_depth_range(carm, volume)
    n = int(math.ceil((z1 - z0) / step_mm))
    zs = z0 + (torch.arange(n, dtype=torch.float64) + 0.5) * ((z1 - z0) / n)
    acc = torch.zeros(dirs.shape[:2], dtype=torch.float64)
    for c0 in range(0, n, depth_chunk):
        z = zs[c0:c0 + depth_chunk].to(torch.float32)
        y = src + z[:, None, None, None] * dirs[None]
        x = y if dvf is None else dvf.inverse_points(y, inverse_iterations)
        acc += volume.sample(x).sum(0).double()
    img = (acc * ell.double() * ((z1 - z0) / n)).to(torch.float32)
    if oversample > 1:
        img = F.avg_pool2d(img[None, None], oversample)[0, 0]
    return img


class SlabProjector:
    """Fast DRR renderer for one C-arm pose and one attenuation volume (see the module docstring).

    ``planes`` (S, 1, H + 2m, W + 2m): slab line integrals on the detector pixels extended by ``margin_px`` = m;
    ``slab_depth_mm`` (S,) slab centres (camera depth). ``render(dvf)`` -> (H, W) line-integral image.
    """

    def __init__(self, carm: CArm, volume: AttenuationVolume, config: DRRConfig = DRRConfig()) -> None:
        t0 = time.perf_counter()
        self.carm, self.config = carm, config
        c = carm.config
        h, w = carm.shape
        mag_px = c.magnification / min(c.pixel_spacing_mm)           # pixels per mm at the isocenter
        self.margin_px = m = int(math.ceil(config.margin_mm * mag_px))
        o = config.oversample
        dirs, ell = _ray_directions(carm, o, m)
        src = torch.tensor(carm.source_mm, dtype=torch.float32)
        z0, z1 = _camera_depth_range(carm, volume)
        thick = config.slab_mm
        n_slabs = int(math.ceil((z1 - z0) / thick))
        n_sub = int(math.ceil(thick / config.step_mm))
        sub = (torch.arange(n_sub, dtype=torch.float32) + 0.5) * (thick / n_sub)
        planes = []
        for k in range(n_slabs):
            z = z0 + k * thick + sub
            a = volume.sample(src + z[:, None, None, None] * dirs[None]).sum(0) * ell * (thick / n_sub)
            planes.append(F.avg_pool2d(a[None, None], o)[0, 0] if o > 1 else a)
        planes = torch.stack(planes)
        depth = z0 + (torch.arange(n_slabs, dtype=torch.float64) + 0.5) * thick
        # drop the empty slabs in front of and behind the body
        peak = planes.amax(dim=(1, 2))
        if not float(peak.max()) > 0:
            raise ValueError('no attenuation along any ray: the volume is empty or outside the view')
        keep = torch.nonzero(peak > 1e-7 * float(peak.max())).flatten()
        lo, hi = int(keep.min()), int(keep.max()) + 1
        self.planes = planes[lo:hi, None].contiguous()
        self.slab_depth_mm = depth[lo:hi].to(torch.float32)
        self.slab_mm = thick
        # coarse warp grids: forward nodes over the extended planes, output nodes over the detector
        coarse_px = config.coarse_mm * mag_px
        nfu = int(math.ceil((w - 1 + 2 * m) / coarse_px)) + 1
        nfv = int(math.ceil((h - 1 + 2 * m) / coarse_px)) + 1
        self._nu = int(math.ceil((w - 1) / coarse_px)) + 1
        self._nv = int(math.ceil((h - 1) / coarse_px)) + 1
        fu, fv = np.meshgrid(np.linspace(-m, w - 1 + m, nfu), np.linspace(-m, h - 1 + m, nfv))
        self._fwd_q = torch.tensor(np.stack([fu, fv], -1), dtype=torch.float32)         # (nfv, nfu, 2)
        d = torch.tensor(carm.pixel_rays(fu, fv), dtype=torch.float32)
        self._fwd_x = src + self.slab_depth_mm[:, None, None, None] * d[None]             # (S, nfv, nfu, 3)
        ou, ov = np.meshgrid(np.linspace(0, w - 1, self._nu), np.linspace(0, h - 1, self._nv))
        self._out_q = torch.tensor(np.stack([ou, ov], -1), dtype=torch.float32)          # (nv, nu, 2)
        self._ext = torch.tensor([w - 1 + 2 * m, h - 1 + 2 * m], dtype=torch.float32)
        self._P = torch.tensor(carm.P, dtype=torch.float32)
        self._static = self.planes[:, 0, m:m + h, m:m + w].sum(0)
        # bilinear upsampling coarse output nodes -> pixels as two matrix products (faster than F.interpolate)
        self._up_v = _linear_interpolation_matrix(h, self._nv)
        self._up_u_t = _linear_interpolation_matrix(w, self._nu).T.contiguous()
        self.precompute_s = time.perf_counter() - t0
        log.debug('slab projector: %d slabs of %.1f mm, %s px planes, margin %d px, %.2f s', len(self.planes),
                  thick, tuple(self.planes.shape[2:]), m, self.precompute_s)

    @property
    def shape(self) -> tuple[int, int]:
        return self.carm.shape

    def _to_grid(self, q_px: torch.Tensor) -> torch.Tensor:
        """Pixel coordinates (..., 2) -> grid_sample coordinates over the extended planes."""
        return 2.0 * (q_px + self.margin_px) / self._ext - 1.0

    def warp(self, dvf: DisplacementGrid) -> torch.Tensor:
        """Per-slab sampling grid and weight on the coarse output nodes: (S, 3, nv, nu) = (grid u, grid v, s)."""
        x = self._fwd_x
        y = x + dvf.sample(x)
        hom = y @ self._P[:, :3].T + self._P[:, 3]
        q_def = hom[..., :2] / hom[..., 2:3]
        delta = q_def - self._fwd_q                                         # forward pixel shift of each slab
        # stretch along the ray, dz_def / dz (central differences over the slabs, one-sided at the ends)
        stretch = torch.gradient(hom[..., 2], spacing=self.slab_mm, dim=0)[0]
        fwd = torch.cat([delta, stretch[..., None]], -1).permute(0, 3, 1, 2).contiguous()   # (S, 3, nfv, nfu)
        s = fwd.shape[0]
        q = self._out_q.expand(s, -1, -1, -1)
        vals = F.grid_sample(fwd, self._to_grid(q), mode='bilinear', padding_mode='border', align_corners=True)
        for _ in range(self.config.inverse_iterations):
            qp = q - vals[:, :2].permute(0, 2, 3, 1)
            vals = F.grid_sample(fwd, self._to_grid(qp), mode='bilinear', padding_mode='border', align_corners=True)
        qp = q - vals[:, :2].permute(0, 2, 3, 1)
        return torch.cat([self._to_grid(qp).permute(0, 3, 1, 2), vals[:, 2:3]], 1)

    def render(self, dvf: DisplacementGrid | None = None) -> torch.Tensor:
        """(H, W) line-integral image of the volume deformed by ``dvf`` (None: undeformed)."""
        if dvf is None:
            return self._static.clone()
        h, w = self.shape
        coarse = self.warp(dvf)
        s = coarse.shape[0]
        fine = (self._up_v @ coarse.reshape(3 * s, *coarse.shape[2:]) @ self._up_u_t).view(s, 3, h, w)
        img = F.grid_sample(self.planes, fine[:, :2].permute(0, 2, 3, 1), mode='bilinear', padding_mode='zeros',
                            align_corners=True)
        return (img[:, 0] * fine[:, 2]).sum(0)


def _linear_interpolation_matrix(n_out: int, n_in: int) -> torch.Tensor:
    """(n_out, n_in) matrix of linear interpolation from ``n_in`` nodes spanning [0, n_out - 1] to the ``n_out``
    integer positions (``F.interpolate(..., align_corners=True)`` along one axis)."""
    x = torch.arange(n_out, dtype=torch.float64) * ((n_in - 1) / max(n_out - 1, 1))
    i0 = x.floor().long().clamp(max=max(n_in - 2, 0))
    f = (x - i0).to(torch.float64)
    a = torch.zeros(n_out, n_in, dtype=torch.float64)
    rows = torch.arange(n_out)
    a[rows, i0] = 1.0 - f
    if n_in > 1:
        a[rows, i0 + 1] += f
    return a.to(torch.float32)


def render_diffdrr(carm: CArm, volume: AttenuationVolume, renderer: str = 'siddon', **renderer_kwargs) -> torch.Tensor:
    """The same image with diffdrr 0.6.1 (an independent implementation of rays and sampling), in this module's
    pixel convention: (H, W) line integral of ``volume``. Slow (diffdrr's Siddon: ~2 s for 128^2 here)."""
    from diffdrr.drr import DRR
    from torchio import ScalarImage, Subject
    c = carm.config
    if abs(c.pixel_spacing_mm[0] - c.pixel_spacing_mm[1]) > 1e-12 or any(c.principal_offset_px):
        raise ValueError('render_diffdrr needs square pixels and a centred principal point')
    mu_ijk = volume.mu[0, 0].permute(2, 1, 0).contiguous()
    img = ScalarImage(tensor=mu_ijk[None], affine=volume.affine)
    subject = Subject(volume=img, density=img, mask=None, reorient=torch.eye(4), fiducials=None)
    drr = DRR(subject, sdd=c.source_to_detector_mm, height=c.height_px, width=c.width_px,
              delx=c.pixel_spacing_mm[0], reverse_x_axis=False, renderer=renderer)
    # diffdrr's camera: source at the origin, detector plane z = sdd, column c at x = (c - (W-1)/2) delx, row r at
    # y = ((H-1)/2 - r) dely; our rows run the other way, so render with our camera-to-patient pose, flip rows
    pose = np.eye(4)
    pose[:3, :3] = carm.camera_axes
    pose[:3, 3] = carm.source_mm
    from diffdrr.pose import RigidTransform
    with torch.no_grad():
        out = drr(RigidTransform(torch.tensor(pose, dtype=torch.float32)[None]), **renderer_kwargs)
    return out[0, 0].flip(0)


def relative_mad(image: torch.Tensor, reference: torch.Tensor) -> float:
    """Mean absolute difference divided by the reference's dynamic range (max - min)."""
    rng = float(reference.max() - reference.min())
    if not rng > 0:
        raise ValueError('reference image is constant')
    return float((image - reference).abs().mean()) / rng
