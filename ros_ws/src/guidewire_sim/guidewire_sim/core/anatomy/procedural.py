"""Procedural training bifurcations (paper II-A.3, Fig. 1 and 2).

A Y bifurcation's centerline ``C(phi_1, phi_2, nu_1..nu_6)``: one inlet and two outlets meeting at the
bifurcation point, each branch a cubic Hermite curve between its endpoints. ``phi_i`` is the angle between the
inlet chord and outlet ``i``'s chord (outlet 1 on one side, outlet 2 on the other); ``nu_j`` is the deviation
of the tangent at an endpoint from its branch's chord, in the order (inlet start, inlet end, outlet 1 start,
outlet 1 end, outlet 2 start, outlet 2 end). Each ``nu_j`` is a 2-vector of angles (in-plane, out-of-plane)
in degrees: its norm is the deviation angle, its direction the side it leans to (exponential map, smooth at 0;
``nu = 0`` is the straight Y). Positive in-plane deviation of an outlet opens its angle. The tree is extruded
at constant diameter (4 mm as in the paper).

The set B (:class:`BifurcationSet`) is a smooth path in parameter space from the straight Y towards large
deformations, discretised into M shapes and split into N contiguous subsets B_k of random length with
``union B_k = B``. :class:`ShapeVariation` moves a tree's shape smoothly in time through one B_k during an
episode (a :class:`~guidewire_sim.core.anatomy.motion.TreeMotion`, fixed topology and points).

Millimetres, degrees in names ``*_deg``. Local frame: inlet along +z ending at the origin (the bifurcation),
bifurcation plane x-z, out-of-plane direction +y (use :func:`rigid_transform` to place it elsewhere).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from guidewire_sim.core.anatomy.motion import MotionBase
from guidewire_sim.core.anatomy.tree import Branch, Insertion, Target, VesselTree

log = logging.getLogger(__name__)

N_TANGENTS = 6
#: order of the 14 entries of :meth:`BifurcationParams.as_vector`
VECTOR_LAYOUT = ('phi1', 'phi2') + tuple(f'nu{j}_{c}' for j in range(1, 7) for c in ('in', 'out'))


@dataclass(frozen=True)
class BifurcationParams:
    """``C(phi_1, phi_2, nu_1..nu_6)`` (paper Fig. 1a). ``nu_deg``: 6 (in-plane, out-of-plane) pairs, degrees
    (6 plain numbers are accepted as in-plane deviations)."""

    phi1_deg: float
    phi2_deg: float
    nu_deg: tuple = ((0.0, 0.0),) * N_TANGENTS

    def __post_init__(self) -> None:
        nu = np.asarray(self.nu_deg, float)
        if nu.shape == (N_TANGENTS,):
            nu = np.stack([nu, np.zeros(N_TANGENTS)], axis=1)
        if nu.shape != (N_TANGENTS, 2) or not np.all(np.isfinite(nu)):
            raise ValueError(f'nu_deg must be 6 finite (in-plane, out-of-plane) pairs, got shape {nu.shape}')
        if np.any(np.linalg.norm(nu, axis=1) >= 90.0):
            raise ValueError('each tangent deviation |nu_j| must be < 90 deg')
        for name in ('phi1_deg', 'phi2_deg'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and 0.0 < v < 180.0):
                raise ValueError(f'{name} must be in (0, 180), got {v}')
            object.__setattr__(self, name, v)
        object.__setattr__(self, 'nu_deg', tuple((float(a), float(b)) for a, b in nu))

    @classmethod
    def straight(cls, angle_deg: float = 35.0) -> BifurcationParams:
        """The straight symmetric Y (nu = 0)."""
        return cls(angle_deg, angle_deg)

    @classmethod
    def from_polar(cls, phi1_deg: float, phi2_deg: float, magnitude_deg, direction_deg) -> BifurcationParams:
        """From 6 deviation magnitudes and 6 directions (0 = in-plane opening, 90 = out of plane +y)."""
        m = np.asarray(magnitude_deg, float)
        d = np.radians(np.asarray(direction_deg, float))
        return cls(phi1_deg, phi2_deg, tuple(zip(m * np.cos(d), m * np.sin(d))))

    @classmethod
    def from_vector(cls, v: np.ndarray) -> BifurcationParams:
        v = np.asarray(v, float)
        return cls(float(v[0]), float(v[1]), tuple(map(tuple, v[2:].reshape(N_TANGENTS, 2))))

    def as_vector(self) -> np.ndarray:
        """(14,) = phi1, phi2, nu1 (in, out), ..., nu6 (in, out) in degrees (``VECTOR_LAYOUT``)."""
        return np.concatenate([[self.phi1_deg, self.phi2_deg], np.asarray(self.nu_deg).ravel()])

    @property
    def nu_magnitude_deg(self) -> np.ndarray:
        """(6,) deviation angles of the endpoint tangents from their chords."""
        return np.linalg.norm(np.asarray(self.nu_deg), axis=1)


@dataclass(frozen=True)
class BifurcationGeometry:
    """Sizes of the procedural Y: chord lengths, diameter, point spacing, insertion and target offsets (mm)."""

    inlet_length_mm: float = 40.0
    outlet_lengths_mm: tuple[float, float] = (35.0, 35.0)
    diameter_mm: float = 4.0
    spacing_mm: float = 1.0
    insertion_depth_mm: float = 3.0     #: insertion point this far (arc length) inside the inlet's start
    #: targets this far (arc length) before the outlets' ends (a J tip leads with its bend: a target at the
    #: very end of a branch is unreachable)
    target_offset_mm: float = 8.0
    tangent_scale: float = 1.0          #: Hermite tangent magnitude / chord length

    def __post_init__(self) -> None:
        lengths = (self.inlet_length_mm, *self.outlet_lengths_mm)
        if len(self.outlet_lengths_mm) != 2:
            raise ValueError('outlet_lengths_mm needs 2 values')
        if not all(math.isfinite(v) and v > 0 for v in lengths + (self.diameter_mm, self.spacing_mm)):
            raise ValueError('lengths, diameter_mm and spacing_mm must be > 0')
        if not 0 <= self.insertion_depth_mm < 0.5 * self.inlet_length_mm:
            raise ValueError('insertion_depth_mm must be in [0, inlet_length_mm / 2)')
        if not 0 <= self.target_offset_mm < 0.5 * min(self.outlet_lengths_mm):
            raise ValueError('target_offset_mm must be in [0, outlet length / 2)')
        if not 0.2 <= self.tangent_scale <= 2.0:
            raise ValueError('tangent_scale must be in [0.2, 2]')


# ------------------------------------------------------------------------------------------------ geometry
def _frames(p: BifurcationParams) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per branch: chord direction c, in-plane normal n (opening side), out-of-plane normal q = +y."""
    q = np.array([0.0, 1.0, 0.0])
    f1, f2 = math.radians(p.phi1_deg), math.radians(p.phi2_deg)
    inlet = (np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), q)
    out1 = (np.array([math.sin(f1), 0.0, math.cos(f1)]), np.array([math.cos(f1), 0.0, -math.sin(f1)]), q)
    out2 = (np.array([-math.sin(f2), 0.0, math.cos(f2)]), np.array([-math.cos(f2), 0.0, -math.sin(f2)]), q)
    return [inlet, out1, out2]


def _deviate(c: np.ndarray, n: np.ndarray, q: np.ndarray, nu_deg: tuple[float, float]) -> np.ndarray:
    """Unit tangent at angle |nu| from chord c, leaning towards nu_in n + nu_out q (exponential map)."""
    a, b = math.radians(nu_deg[0]), math.radians(nu_deg[1])
    m = math.hypot(a, b)
    if m < 1e-15:
        return c.copy()
    return math.cos(m) * c + math.sin(m) * (a * n + b * q) / m


@dataclass(frozen=True)
class HermiteBranch:
    """Cubic Hermite curve ``p(u), u in [0, 1]`` from ``p0`` to ``p1`` with unit end tangents ``t0``, ``t1``
    scaled by ``scale_mm`` (the derivative at the ends is ``scale_mm * t``)."""

    p0: np.ndarray
    p1: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    scale_mm: float

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """(n,) -> (n, 3) points."""
        u = np.asarray(u, float)[:, None]
        u2, u3 = u * u, u * u * u
        h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
        m0, m1 = self.scale_mm * self.t0, self.scale_mm * self.t1
        return h00 * self.p0 + h10 * m0 + h01 * self.p1 + h11 * m1

    def resample(self, n_points: int, dense: int = 512) -> np.ndarray:
        """(n_points, 3) points at equal arc-length steps (exact endpoints)."""
        u = np.linspace(0.0, 1.0, dense)
        pts = self(u)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        ut = np.interp(np.linspace(0.0, s[-1], n_points), s, u)
        out = self(ut)
        out[0], out[-1] = self.p0, self.p1
        return out

    def arc_length_mm(self, dense: int = 512) -> float:
        pts = self(np.linspace(0.0, 1.0, dense))
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def branch_curves(params: BifurcationParams, geometry: BifurcationGeometry = BifurcationGeometry()
                  ) -> list[HermiteBranch]:
    """The three Hermite curves (inlet, outlet 1, outlet 2) of ``C(phi, nu)``; outlets start at the inlet's end."""
    lengths = (geometry.inlet_length_mm, *geometry.outlet_lengths_mm)
    bif = np.zeros(3)
    curves = []
    for b, ((c, n, q), length) in enumerate(zip(_frames(params), lengths)):
        p0, p1 = (bif - length * c, bif) if b == 0 else (bif, bif + length * c)
        t0 = _deviate(c, n, q, params.nu_deg[2 * b])
        t1 = _deviate(c, n, q, params.nu_deg[2 * b + 1])
        curves.append(HermiteBranch(p0, p1, t0, t1, geometry.tangent_scale * length))
    return curves


def point_counts(params: BifurcationParams, geometry: BifurcationGeometry = BifurcationGeometry()
                 ) -> tuple[int, int, int]:
    """Points per branch for a ~``spacing_mm`` resampling of this shape."""
    return tuple(max(3, int(round(c.arc_length_mm() / geometry.spacing_mm)) + 1)
                 for c in branch_curves(params, geometry))


def bifurcation_points(params: BifurcationParams, geometry: BifurcationGeometry = BifurcationGeometry(),
                       counts: tuple[int, int, int] | None = None) -> list[np.ndarray]:
    """Resampled centerlines [(K0, 3), (K1, 3), (K2, 3)]; ``counts`` fixes the number of points per branch."""
    counts = counts or point_counts(params, geometry)
    return [c.resample(k) for c, k in zip(branch_curves(params, geometry), counts)]


def _tree_from_points(chunks: list[np.ndarray], geometry: BifurcationGeometry, name: str) -> VesselTree:
    r = 0.5 * geometry.diameter_mm
    branches = tuple(Branch(i, None if i == 0 else 0, pts, r) for i, pts in enumerate(chunks))
    inlet = chunks[0]
    spacing0 = np.linalg.norm(np.diff(inlet, axis=0), axis=1).mean()
    k = int(round(geometry.insertion_depth_mm / spacing0))
    k = min(max(k, 0), len(inlet) - 2)
    insertion = Insertion(inlet[k], inlet[k + 1] - inlet[k])
    targets = []
    for i in (1, 2):
        pts = chunks[i]
        sp = np.linalg.norm(np.diff(pts, axis=0), axis=1).mean()
        j = len(pts) - 1 - int(round(geometry.target_offset_mm / sp))
        targets.append(Target(f'T{i}', i, pts[max(j, 1)]))
    return VesselTree(name, insertion, branches, tuple(targets))


def bifurcation_tree(params: BifurcationParams, diameter_mm: float = 4.0,
                     geometry: BifurcationGeometry | None = None, name: str = 'procedural-bifurcation',
                     counts: tuple[int, int, int] | None = None) -> VesselTree:
    """Extruded Y (constant diameter): root 0 = inlet, 1 and 2 = outlets, targets T1, T2 near the outlet ends,
    insertion ``insertion_depth_mm`` inside the inlet, along it. Points every ~``spacing_mm``."""
    geometry = geometry or BifurcationGeometry(diameter_mm=diameter_mm)
    if geometry.diameter_mm != diameter_mm:
        geometry = BifurcationGeometry(**{**geometry.__dict__, 'diameter_mm': diameter_mm})
    return _tree_from_points(bifurcation_points(params, geometry, counts), geometry, name)


def ybif_tree(angle_deg: float = 35.0, diameter_mm: float = 4.0) -> VesselTree:
    """The straight symmetric Y with +-``angle_deg`` outlets (physics benchmark, oracle tests)."""
    return bifurcation_tree(BifurcationParams.straight(angle_deg), diameter_mm, name='ybif')


# ------------------------------------------------------------------------------------------------- the set B
def _soft_radial(z: np.ndarray, limit: np.ndarray | float) -> np.ndarray:
    """Smooth map R^2 -> disc of radius ``limit``: ``limit tanh(|z|) z / |z|`` (rows of (..., 2))."""
    r = np.linalg.norm(z, axis=-1, keepdims=True)
    ratio = np.where(r > 1e-12, np.tanh(r) / np.maximum(r, 1e-12), 1.0 - r * r / 3.0)
    return np.asarray(limit)[..., None] * ratio * z


def _softmin(a: np.ndarray, b: float, k: float = 3.0) -> np.ndarray:
    return -k * np.logaddexp(-np.asarray(a) / k, -b / k)


@dataclass(frozen=True)
class ShapeSetConfig:
    """Generation of B: ``n_shapes`` samples of a smooth random path from the straight Y (``base_phi_deg``, nu = 0)
    whose deformation grows along the path; ``phi`` stays in ``phi_range_deg``, each ``|nu_j| <= nu_max_deg``,
    and each outlet's opening angle at the bifurcation stays above ``min_opening_deg``."""

    n_shapes: int = 200
    n_subsets: int = 12
    base_phi_deg: float = 35.0
    phi_range_deg: tuple[float, float] = (20.0, 80.0)
    nu_max_deg: float = 40.0
    min_opening_deg: float = 10.0
    n_harmonics: int = 3
    growth: float = 2.5                 #: scale of the latent excursion of nu at the end of the path
    phi_growth: float = 4.0             #: same for phi
    subset_overlap: float = 0.25        #: subsets extend by up to this fraction of their length on each side
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.phi_range_deg
        if not (0 < lo < self.base_phi_deg < hi < 180):
            raise ValueError('need 0 < phi_range_deg[0] < base_phi_deg < phi_range_deg[1] < 180')
        if not 2 <= self.n_subsets <= self.n_shapes // 2:
            raise ValueError('need 2 <= n_subsets <= n_shapes / 2')
        if not 0 <= self.nu_max_deg < 80 or not 0 <= self.min_opening_deg < lo:
            raise ValueError('need 0 <= nu_max_deg < 80 and 0 <= min_opening_deg < phi_range_deg[0]')
        if self.n_harmonics < 1 or not (self.growth > 0 and self.phi_growth > 0) or not 0 <= self.subset_overlap <= 1:
            raise ValueError('need n_harmonics >= 1, growth > 0, phi_growth > 0, 0 <= subset_overlap <= 1')


class ShapePath:
    """The continuous path ``theta(s)``, s in [0, 1], of B (14 parameters, smooth in s; ``theta(0)`` = straight Y)."""

    def __init__(self, config: ShapeSetConfig) -> None:
        self.config = config
        rng = np.random.default_rng(config.seed)
        h = np.arange(1, config.n_harmonics + 1)
        # latent z_d(s) = growth * s * (b_d + sum_k c_dk sin(2 pi k s + psi_dk) / k), 14 dimensions
        self._b = rng.normal(0.0, 1.0, 14)
        self._c = rng.normal(0.0, 1.0, (14, len(h))) / h
        self._psi = rng.uniform(0.0, 2 * np.pi, (14, len(h)))
        self._h = h
        self._growth = np.full(14, config.growth)
        self._growth[:2] = config.phi_growth
        lo, hi = config.phi_range_deg
        self._logit0 = math.log((config.base_phi_deg - lo) / (hi - config.base_phi_deg))

    def latent(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, float)[..., None, None]
        wave = self._b + (self._c * np.sin(2 * np.pi * self._h * s + self._psi)).sum(-1)
        return self._growth * s[..., 0] * wave / math.sqrt(1 + len(self._h))

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        """(..., ) path positions -> (..., 14) parameter vectors (``VECTOR_LAYOUT``)."""
        c = self.config
        z = self.latent(s)
        lo, hi = c.phi_range_deg
        phi = lo + (hi - lo) / (1.0 + np.exp(-(self._logit0 + z[..., :2])))
        nu = z[..., 2:].reshape(z.shape[:-1] + (N_TANGENTS, 2)).copy()
        limit = np.full(z.shape[:-1] + (N_TANGENTS,), c.nu_max_deg)
        # outlet starts (nu_3, nu_5): keep the opening angle phi_i - |nu| above min_opening_deg (smooth min)
        limit[..., 2] = _softmin(phi[..., 0] - c.min_opening_deg, c.nu_max_deg)
        limit[..., 4] = _softmin(phi[..., 1] - c.min_opening_deg, c.nu_max_deg)
        limit = np.minimum(limit, c.nu_max_deg)
        nu = _soft_radial(nu, limit)
        return np.concatenate([phi, nu.reshape(z.shape[:-1] + (2 * N_TANGENTS,))], axis=-1)


@dataclass(frozen=True)
class ShapeSubset:
    """B_k: shapes ``start`` .. ``stop - 1`` of a :class:`BifurcationSet` (a contiguous range of the path)."""

    shapes: BifurcationSet = field(repr=False)
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start

    @property
    def s_range(self) -> tuple[float, float]:
        """Path positions of the first and last shape."""
        return float(self.shapes.s[self.start]), float(self.shapes.s[self.stop - 1])

    @property
    def params(self) -> list[BifurcationParams]:
        return [self.shapes.params(i) for i in range(self.start, self.stop)]


class BifurcationSet:
    """B: M shapes along the smooth path of :class:`ShapePath`, and its split into N subsets B_k (paper Fig. 2)."""

    def __init__(self, config: ShapeSetConfig = ShapeSetConfig(),
                 geometry: BifurcationGeometry = BifurcationGeometry()) -> None:
        self.config = config
        self.geometry = geometry
        self.path = ShapePath(config)
        self.s = np.linspace(0.0, 1.0, config.n_shapes)
        self.vectors = self.path(self.s)                        # (M, 14)
        self.vectors.setflags(write=False)
        self.subsets = self._split(np.random.default_rng([config.seed, 1]))

    def __len__(self) -> int:
        return self.config.n_shapes

    def params(self, i: int) -> BifurcationParams:
        return BifurcationParams.from_vector(self.vectors[i])

    def tree(self, i: int) -> VesselTree:
        return bifurcation_tree(self.params(i), self.geometry.diameter_mm, self.geometry, name=f'procedural-{i}')

    def _split(self, rng: np.random.Generator) -> tuple[ShapeSubset, ...]:
        m, n = self.config.n_shapes, self.config.n_subsets
        min_len = max(2, m // (4 * n))
        # random piece lengths >= min_len summing to m (a random partition), then random overlaps
        extra = rng.dirichlet(np.ones(n)) * (m - n * min_len)
        lengths = min_len + np.floor(extra).astype(int)
        lengths[rng.integers(n)] += m - lengths.sum()
        edges = np.concatenate([[0], np.cumsum(lengths)])
        subsets = []
        for a, b in zip(edges[:-1], edges[1:]):
            ext = self.config.subset_overlap * (b - a)
            a2 = max(0, int(a - round(rng.uniform(0, ext))))
            b2 = min(m, int(b + round(rng.uniform(0, ext))))
            subsets.append(ShapeSubset(self, a2, max(b2, a2 + 2)))
        return tuple(subsets)

    def sample_subset(self, rng: np.random.Generator) -> ShapeSubset:
        """A random B_k (uniform over the N subsets), for one training episode."""
        return self.subsets[int(rng.integers(len(self.subsets)))]


# -------------------------------------------------------------------------------------- motion in an episode
@dataclass(frozen=True)
class ShapeVariationConfig:
    """Trajectory through a subset: the path position follows a random smooth periodic function of time
    (``n_harmonics`` harmonics of ``period_s``, rescaled to span the subset's range); ``keyframes`` shapes per
    period are precomputed and interpolated by C1 cubic (Catmull-Rom) splines in time."""

    period_s: float = 4.0
    n_harmonics: int = 2
    keyframes: int = 160
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError('period_s must be > 0')
        if self.n_harmonics < 1 or self.keyframes < 8:
            raise ValueError('need n_harmonics >= 1 and keyframes >= 8')


class ShapeVariation(MotionBase):
    """Continuous shape variation of a procedural Y within one subset B_k (paper II-A.3), as a ``TreeMotion``.

    Fixed topology and fixed points per branch: ``points_at(t)`` (P, 3) corresponds point to point with
    ``tree.all_points()`` (the shape at t = 0); C1 in time, periodic with ``period_s``.
    """

    def __init__(self, subset: ShapeSubset, config: ShapeVariationConfig = ShapeVariationConfig()) -> None:
        self.subset = subset
        self.config = config
        shapes = subset.shapes
        self.geometry = shapes.geometry
        rng = np.random.default_rng([config.seed, subset.start, subset.stop])
        h = np.arange(1, config.n_harmonics + 1)
        amp = rng.normal(0.0, 1.0, len(h)) / h
        psi = rng.uniform(0.0, 2 * np.pi, len(h))
        fine = np.linspace(0.0, 1.0, 4096, endpoint=False)
        raw = (amp[None] * np.sin(2 * np.pi * h[None] * fine[:, None] + psi[None])).sum(1)
        self._h, self._amp, self._psi = h, amp, psi
        self._raw_lo, self._raw_span = float(raw.min()), float(np.ptp(raw)) or 1.0
        s0, s1 = subset.s_range
        self._s0, self._s1 = s0, s1
        # keyframes
        k = config.keyframes
        self.dt_key_s = config.period_s / k
        s_key = self.path_position(np.arange(k) * self.dt_key_s)
        vecs = shapes.path(s_key)
        first = BifurcationParams.from_vector(vecs[0])
        self.counts = point_counts(first, self.geometry)
        frames = np.stack([np.concatenate(bifurcation_points(BifurcationParams.from_vector(v), self.geometry,
                                                             self.counts)) for v in vecs])   # (k, P, 3)
        self.tree = _tree_from_points(np.split(frames[0], np.cumsum(self.counts)[:-1]), self.geometry,
                                      f'procedural-variation-{subset.start}-{subset.stop}')
        # Catmull-Rom tangents (periodic) and per-interval cubic coefficients p = c0 + x (c1 + x (c2 + x c3))
        p0, p1 = frames, np.roll(frames, -1, axis=0)
        m0 = 0.5 * (np.roll(frames, -1, axis=0) - np.roll(frames, 1, axis=0))
        m1 = np.roll(m0, -1, axis=0)
        self._c = np.stack([p0, m0, -3 * p0 + 3 * p1 - 2 * m0 - m1, 2 * p0 - 2 * p1 + m0 + m1], axis=1)
        self._c = self._c.reshape(k, 4, -1)
        self._shape = frames.shape[1:]
        # bound: |p(x) - r| <= max(|p0 - r|, |p1 - r|) + 4/27 (|m0| + |m1|)  (Hermite basis bounds)
        rest = frames[0]
        d = np.linalg.norm(frames - rest, axis=2)
        mn = np.linalg.norm(m0, axis=2)
        bound = np.maximum(d, np.roll(d, -1, axis=0)) + (4.0 / 27.0) * (mn + np.roll(mn, -1, axis=0))
        self.max_displacement_mm = float(bound.max())
        log.debug('shape variation %s: %d keyframes, %d points, bound %.2f mm', subset, k, rest.shape[0],
                  self.max_displacement_mm)

    def path_position(self, t_s: np.ndarray | float) -> np.ndarray:
        """Position s(t) on B's path (within the subset's range), smooth and periodic in t."""
        x = np.asarray(t_s, float)[..., None] / self.config.period_s
        raw = (self._amp * np.sin(2 * np.pi * self._h * x + self._psi)).sum(-1)
        return self._s0 + (self._s1 - self._s0) * np.clip((raw - self._raw_lo) / self._raw_span, 0.0, 1.0)

    def params_at(self, t_s: float) -> BifurcationParams:
        """Exact shape parameters at t (the points are interpolated between keyframes of these)."""
        return BifurcationParams.from_vector(self.subset.shapes.path(self.path_position(t_s)))

    def points_at(self, t_s: float) -> np.ndarray:
        y = (t_s % self.config.period_s) / self.dt_key_s
        i = int(y)
        if i >= len(self._c):          # t_s % period rounding up to period
            i = 0
        x = y - i
        c = self._c[i]
        return (c[0] + x * (c[1] + x * (c[2] + x * c[3]))).reshape(self._shape)


# ------------------------------------------------------------------------------------------------- placement
def rigid_transform(tree: VesselTree, rotation: np.ndarray, translation_mm: np.ndarray = np.zeros(3),
                    name: str | None = None) -> VesselTree:
    """``R x + t`` applied to every point, the insertion (point and direction) and the targets."""
    r = np.asarray(rotation, float)
    t = np.asarray(translation_mm, float)
    if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
        raise ValueError('rotation must be a proper 3x3 rotation matrix')
    branches = tuple(Branch(b.id, b.parent, b.points @ r.T + t, b.radius) for b in tree.branches)
    targets = tuple(Target(g.name, g.branch, r @ g.point + t) for g in tree.targets)
    ins = Insertion(r @ tree.insertion.point + t, r @ tree.insertion.direction)
    return VesselTree(name or tree.name, ins, branches, targets)


def random_rigid(rng: np.random.Generator, max_translation_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Uniform random rotation (3, 3) (from a random unit quaternion) and a translation (3,) in a cube."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return r, rng.uniform(-max_translation_mm, max_translation_mm, 3)
