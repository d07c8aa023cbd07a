"""Random diffeomorphic displacement fields, the training motions of the paper (II-B.2).

A stationary velocity field is a sum of Gaussian kernels (paper: "sum of Gaussian kernels at N control points",
i.i.d. weights, random covariances, a global scale)::

    v(x) = s A sum_k alpha_k exp(-(x - c_k)^T Sigma_k^-1 (x - c_k) / 2) / n

with ``N`` control points ``c_k`` drawn uniformly in a box and rejected when closer than ``min_distance_mm`` to an
accepted one, ``alpha_k ~ N(0, I_3)`` i.i.d., ``Sigma_k = Q diag(sigma^2) Q^T`` (``Q`` a uniformly random rotation,
``sigma`` uniform in ``sigma_mm``: symmetric positive definite by construction), the global scale ``s ~ U[-1, 1]``,
``A = max_amplitude_mm`` and ``n`` the largest ``|sum_k ...|`` over the box, so that ``max |v| = |s| A`` there.

The displacement is the flow of ``v`` at time 1, ``phi = exp(v)``, by scaling and squaring on the grid:
``u_0 = v / 2^n``, then ``n`` times ``u <- u + u o (id + u)`` (trilinear ``grid_sample``, border-extended).
Each field is checked: the minimum over the grid of ``det(I + grad u)`` (central differences) must exceed
``min_jacobian`` (> 0); otherwise it is drawn again, and after ``max_attempts`` the last draw is halved until it
passes. Both events are counted.

Convention (project-wide, see :mod:`guidewire_sim.core.imaging.drr`): ``u`` in mm on a :class:`GridSpec` of the
``patient`` frame, Lagrangian: the preoperative tissue at ``x`` moves to ``x + u(x)``.
Randomness only through the ``numpy.random.Generator`` passed in.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from guidewire_sim.core.imaging.drr import DisplacementGrid, GridSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RandomFieldConfig:
    """Distribution of the random fields. The default amplitude (25 mm, so |u| up to ~25 mm) covers the breathing
    test motion (liver points 8.7 +- 4.4 mm, at most ~20 mm)."""

    control_points: tuple[int, int] = (3, 10)      #: N uniform in this inclusive range
    min_distance_mm: float = 30.0
    sigma_mm: tuple[float, float] = (25.0, 80.0)   #: kernel standard deviations along its principal axes
    max_amplitude_mm: float = 25.0
    squaring_steps: int = 7                        #: 2^7 = 128 sub-steps of the flow
    min_jacobian: float = 0.05
    max_attempts: int = 8
    placement_tries: int = 2000                    #: candidate draws for the min-distance rejection

    def __post_init__(self) -> None:
        lo, hi = self.control_points
        if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi <= 200):
            raise ValueError(f'control_points must be integers 1 <= lo <= hi <= 200, got {self.control_points}')
        slo, shi = self.sigma_mm
        if not (math.isfinite(slo) and math.isfinite(shi) and 0 < slo <= shi):
            raise ValueError(f'sigma_mm must satisfy 0 < lo <= hi, got {self.sigma_mm}')
        if not (math.isfinite(self.min_distance_mm) and self.min_distance_mm >= 0):
            raise ValueError('min_distance_mm must be >= 0')
        if not (math.isfinite(self.max_amplitude_mm) and 0 < self.max_amplitude_mm <= 200):
            raise ValueError(f'max_amplitude_mm must be in (0, 200], got {self.max_amplitude_mm}')
        if not (isinstance(self.squaring_steps, int) and 0 <= self.squaring_steps <= 16):
            raise ValueError('squaring_steps must be an integer in [0, 16]')
        if not 0 < self.min_jacobian < 1:
            raise ValueError('min_jacobian must be in (0, 1)')
        if not (isinstance(self.max_attempts, int) and self.max_attempts >= 1):
            raise ValueError('max_attempts must be a positive integer')
        if not (isinstance(self.placement_tries, int) and self.placement_tries >= 1):
            raise ValueError('placement_tries must be a positive integer')

    def to_dict(self) -> dict:
        return {'control_points': list(self.control_points), 'min_distance_mm': self.min_distance_mm,
                'sigma_mm': list(self.sigma_mm), 'max_amplitude_mm': self.max_amplitude_mm,
                'squaring_steps': self.squaring_steps, 'min_jacobian': self.min_jacobian,
                'max_attempts': self.max_attempts, 'global_scale': [-1.0, 1.0], 'weights': 'N(0, I3) i.i.d.'}


@dataclass(frozen=True)
class KernelParameters:
    """One draw: ``centers_mm`` (N, 3), ``weights`` (N, 3), ``covariances_mm2`` (N, 3, 3), global ``scale``."""

    centers_mm: np.ndarray
    weights: np.ndarray
    covariances_mm2: np.ndarray
    scale: float


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed rotation (3, 3) (QR of a Gaussian matrix with the sign fix, det +1)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def place_control_points(n: int, lo_mm: np.ndarray, hi_mm: np.ndarray, min_distance_mm: float,
                         rng: np.random.Generator, tries: int) -> np.ndarray:
    """Up to ``n`` points uniform in the box [lo, hi], each at least ``min_distance_mm`` from the others
    (rejection sampling with ``tries`` candidates in all); (M, 3) with 1 <= M <= n."""
    pts: list[np.ndarray] = []
    for _ in range(tries):
        p = rng.uniform(lo_mm, hi_mm)
        if all(np.linalg.norm(p - q) >= min_distance_mm for q in pts):
            pts.append(p)
            if len(pts) == n:
                break
    return np.array(pts)


def sample_kernel_parameters(config: RandomFieldConfig, lo_mm, hi_mm, rng: np.random.Generator) -> KernelParameters:
    """Draw the control points, weights, covariances and global scale of one field."""
    lo, hi = np.asarray(lo_mm, float), np.asarray(hi_mm, float)
    n = int(rng.integers(config.control_points[0], config.control_points[1] + 1))
    centers = place_control_points(n, lo, hi, config.min_distance_mm, rng, config.placement_tries)
    m = len(centers)
    weights = rng.standard_normal((m, 3))
    covs = np.empty((m, 3, 3))
    for k in range(m):
        q = random_rotation(rng)
        sig = rng.uniform(config.sigma_mm[0], config.sigma_mm[1], size=3)
        covs[k] = (q * sig ** 2) @ q.T
    return KernelParameters(centers, weights, covs, float(rng.uniform(-1.0, 1.0)))


def kernel_sum(params: KernelParameters, points_mm: torch.Tensor) -> torch.Tensor:
    """Unscaled ``sum_k alpha_k exp(-d^T Sigma_k^-1 d / 2)`` (..., 3) at points (..., 3) (float32 torch)."""
    out = torch.zeros_like(points_mm)
    for c, a, cov in zip(params.centers_mm, params.weights, params.covariances_mm2):
        d = points_mm - torch.tensor(c, dtype=points_mm.dtype)
        prec = torch.tensor(np.linalg.inv(cov), dtype=points_mm.dtype)
        g = torch.exp(-0.5 * ((d @ prec) * d).sum(-1))
        out += g[..., None] * torch.tensor(a, dtype=points_mm.dtype)
    return out


class GridFlow:
    """Scaling and squaring and Jacobians on one :class:`GridSpec` (the normalised node grid is cached)."""

    def __init__(self, grid: GridSpec) -> None:
        self.grid = grid
        pts = torch.tensor(grid.points_mm(), dtype=torch.float32)
        self.points_mm = pts                                          # (nz, ny, nx, 3)
        self._base = grid.normalize(pts)[None]                        # (1, nz, ny, nx, 3)
        ext = [(n - 1) * s for n, s in zip(grid.shape_xyz, grid.spacing_mm)]
        self._to_norm = torch.tensor([2.0 / e for e in ext], dtype=torch.float32)

    def compose_self(self, u: torch.Tensor) -> torch.Tensor:
        """``u + u o (id + u)`` for u (3, nz, ny, nx): the displacement of ``phi o phi``."""
        g = self._base + (u.permute(1, 2, 3, 0) * self._to_norm)[None]
        return u + F.grid_sample(u[None], g, mode='bilinear', padding_mode='border', align_corners=True)[0]

    def exp(self, v: torch.Tensor, steps: int) -> torch.Tensor:
        """Displacement of the time-1 flow of the stationary velocity ``v`` (3, nz, ny, nx) mm (scaling and
        squaring with ``steps`` squarings)."""
        u = v / float(2 ** steps)
        for _ in range(steps):
            u = self.compose_self(u)
        return u

    def jacobian_determinant(self, u: torch.Tensor) -> torch.Tensor:
        """det(I + grad u) (nz, ny, nx), central differences (one-sided at the border)."""
        sx, sy, sz = self.grid.spacing_mm
        # j[c][a] = d(x_c + u_c) / d x_a; torch.gradient over the array axes (z, y, x)
        j = []
        for c in range(3):
            dz, dy, dx = torch.gradient(u[c], spacing=(sz, sy, sx))
            row = [dx, dy, dz]
            row[c] = row[c] + 1.0
            j.append(row)
        return (j[0][0] * (j[1][1] * j[2][2] - j[1][2] * j[2][1])
                - j[0][1] * (j[1][0] * j[2][2] - j[1][2] * j[2][0])
                + j[0][2] * (j[1][0] * j[2][1] - j[1][1] * j[2][0]))


@dataclass(frozen=True)
class RandomField:
    """A generated field: ``dvf`` on the generator's grid, its ``params``, ``min_jacobian``, and how many
    ``redraws`` (Jacobian failures redrawn) and ``halvings`` (amplitude halved) it took."""

    dvf: DisplacementGrid
    params: KernelParameters
    min_jacobian: float
    redraws: int
    halvings: int

    @property
    def max_displacement_mm(self) -> float:
        return float(self.dvf.values.norm(dim=0).max())


class RandomFieldGenerator:
    """Draws :class:`RandomField` s on ``grid``; control points in the box ``region_lo_mm``..``region_hi_mm``
    (also the box over which the velocity is normalised). ``velocity_weight`` (optional, (nz, ny, nx) in [0, 1]
    on ``grid``) multiplies the kernel sum before the normalisation: 0 where tissue must not move (bones)."""

    def __init__(self, grid: GridSpec, region_lo_mm, region_hi_mm, config: RandomFieldConfig = RandomFieldConfig(),
                 velocity_weight: np.ndarray | None = None) -> None:
        self.grid, self.config = grid, config
        self.velocity_weight = None
        if velocity_weight is not None:
            w = np.asarray(velocity_weight, np.float32)
            if w.shape != tuple(grid.shape_zyx) or not np.all(np.isfinite(w)) or w.min() < 0 or w.max() > 1:
                raise ValueError(f'velocity_weight must be {tuple(grid.shape_zyx)} values in [0, 1]')
            self.velocity_weight = torch.from_numpy(w)[..., None]
        self.region_lo = np.asarray(region_lo_mm, float)
        self.region_hi = np.asarray(region_hi_mm, float)
        if self.region_lo.shape != (3,) or self.region_hi.shape != (3,) or not np.all(self.region_hi > self.region_lo):
            raise ValueError('region needs lo < hi on every axis')
        self.flow = GridFlow(grid)
        p = self.flow.points_mm
        lo = torch.tensor(self.region_lo, dtype=torch.float32)
        hi = torch.tensor(self.region_hi, dtype=torch.float32)
        self._in_region = ((p >= lo) & (p <= hi)).all(-1)
        if not bool(self._in_region.any()):
            raise ValueError('the region contains no grid node')
        self.stats = {'fields': 0, 'redraws': 0, 'halvings': 0}

    def velocity(self, params: KernelParameters) -> torch.Tensor:
        """(3, nz, ny, nx) velocity mm of ``params`` (normalised over the region, times scale and amplitude)."""
        s = kernel_sum(params, self.flow.points_mm)
        if self.velocity_weight is not None:
            s = s * self.velocity_weight
        norm = float(s[self._in_region].norm(dim=-1).max())
        if not norm > 0:
            return torch.zeros(3, *self.grid.shape_zyx)
        return (s * (params.scale * self.config.max_amplitude_mm / norm)).permute(3, 0, 1, 2).contiguous()

    def sample(self, rng: np.random.Generator) -> RandomField:
        c = self.config
        redraws = 0
        for attempt in range(c.max_attempts):
            params = sample_kernel_parameters(c, self.region_lo, self.region_hi, rng)
            v = self.velocity(params)
            u = self.flow.exp(v, c.squaring_steps)
            jmin = float(self.flow.jacobian_determinant(u).min())
            if jmin >= c.min_jacobian:
                break
            if attempt < c.max_attempts - 1:
                redraws += 1               # the last failure is halved instead
        halvings = 0
        while jmin < c.min_jacobian:
            halvings += 1
            if halvings > 30:
                raise RuntimeError('random field: the Jacobian stays non-positive however small the amplitude')
            params = KernelParameters(params.centers_mm, params.weights, params.covariances_mm2, params.scale / 2)
            v = v / 2
            u = self.flow.exp(v, c.squaring_steps)
            jmin = float(self.flow.jacobian_determinant(u).min())
        self.stats['fields'] += 1
        self.stats['redraws'] += redraws
        self.stats['halvings'] += halvings
        if redraws or halvings:
            log.debug('random field: %d redraws, %d halvings, min Jacobian %.3f', redraws, halvings, jmin)
        return RandomField(DisplacementGrid(u, self.grid), params, jmin, redraws, halvings)
