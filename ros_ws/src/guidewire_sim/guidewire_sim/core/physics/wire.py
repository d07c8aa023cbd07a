"""Guidewire description and its discretisation into a discrete elastic rod.

Units: mm, N, MPa (= N/mm^2), rad. Arc length ``s`` runs from the proximal end (s = 0) to the tip
(s = length). The distal ``soft_length_mm`` is softer (tapered core), the last ``tip_length_mm`` is
pre-curved with curvature ``tip_curvature_per_mm`` towards the material director m1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.physics.rod_kernels import node_strains


@dataclass(frozen=True)
class GuidewireConfig:
    """A guidewire. Defaults: a 0.014" (0.36 mm) nitinol wire with the paper's heart tip."""

    length_mm: float = 300.0            # modelled length (the part that can enter the vessels, and more)
    diameter_mm: float = 0.36
    young_modulus_mpa: float = 60_000.0  # nitinol core
    poisson_ratio: float = 0.33          # G = E / (2 (1 + nu))
    soft_length_mm: float = 30.0         # distal softer segment (tapered core + coil)
    soft_young_modulus_mpa: float = 6_000.0
    tip_length_mm: float = 4.5           # pre-curved tip (paper III: 4.5 mm, 0.38 1/mm for the heart)
    tip_curvature_per_mm: float = 0.38
    fine_length_mm: float = 16.0         # distal part with fine elements (the part that turns into a branch)
    fine_element_mm: float = 0.75
    #: elements of the rest of the soft segment (behind the fine part; None: the coarse elements). The soft
    #: segment buckles when the tip is caught: with 3 mm elements there, a wire prolapsing at a liver junction
    #: folded to 180 degrees at one node, where the discrete curvature is singular, and no later step converged.
    #: 1.5 mm cost 2-23 % of the Y bench's steps/s (interleaved runs); 0.75 mm there doubled its Newton iterations
    soft_element_mm: float | None = 1.5
    coarse_element_mm: float = 3.0
    axial_stiffness_factor: float = 1.0  # scales EA (1 = the real cross-section)

    def __post_init__(self) -> None:
        positive = ('length_mm', 'diameter_mm', 'young_modulus_mpa', 'soft_young_modulus_mpa',
                    'fine_element_mm', 'coarse_element_mm', 'axial_stiffness_factor')
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'GuidewireConfig.{name} must be finite and > 0, got {v}')
        if self.soft_element_mm is not None and not (math.isfinite(self.soft_element_mm)
                                                     and self.soft_element_mm > 0):
            raise ValueError(f'GuidewireConfig.soft_element_mm must be None or finite and > 0, '
                             f'got {self.soft_element_mm}')
        if not 0 <= self.poisson_ratio < 0.5:
            raise ValueError('GuidewireConfig.poisson_ratio must be in [0, 0.5)')
        for name in ('soft_length_mm', 'tip_length_mm', 'fine_length_mm', 'tip_curvature_per_mm'):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f'GuidewireConfig.{name} must be finite and >= 0')
        if self.tip_length_mm > self.fine_length_mm or self.fine_length_mm > self.length_mm:
            raise ValueError('need tip_length_mm <= fine_length_mm <= length_mm')
        if self.tip_curvature_per_mm * self.tip_length_mm > math.pi:
            raise ValueError('pre-curved tip bends more than 180 degrees')

    @property
    def radius_mm(self) -> float:
        return 0.5 * self.diameter_mm

    def discretize(self) -> RodDiscretization:
        return RodDiscretization.from_wire(self)


#: The paper's two wires (section III): heart 4.5 mm tip at 0.38 1/mm, liver 6.5 mm at 0.26 1/mm.
HEART_WIRE = GuidewireConfig()
LIVER_WIRE = GuidewireConfig(tip_length_mm=6.5, tip_curvature_per_mm=0.26)


def _edge_lengths(w: GuidewireConfig) -> np.ndarray:
    """(n,) rest edge lengths, proximal -> distal: coarse, then the soft segment behind the fine part in
    ``soft_element_mm`` elements (if set and that part is not empty), then the fine distal part; each zone
    split into equal elements no longer than its size."""
    soft_end = (min(max(w.soft_length_mm, w.fine_length_mm), w.length_mm) if w.soft_element_mm is not None
                else w.fine_length_mm)
    zones = ((w.length_mm - soft_end, w.coarse_element_mm),
             (soft_end - w.fine_length_mm, w.soft_element_mm or w.coarse_element_mm),
             (w.fine_length_mm, w.fine_element_mm))
    parts = []
    for zone_mm, element_mm in zones:
        if zone_mm > 1e-9:
            n = max(1, int(math.ceil(zone_mm / element_mm)))
            parts.append(np.full(n, zone_mm / n))
    return np.concatenate(parts)


@dataclass(frozen=True)
class RodDiscretization:
    """Rest state of the rod: ``s`` (n+1,) node arc lengths, ``lbar`` (n,), Voronoi ``vor`` (n+1,),
    bending ``EI`` (n+1,) N mm^2, twist ``GJ`` (n+1,) N mm^2, axial ``EA`` (n,) N, rest material
    curvature ``kbar`` (n+1, 2) 1/mm, and the rest shape ``rest_x`` (n+1, 3) along +z bending to +x."""

    s: np.ndarray
    lbar: np.ndarray
    vor: np.ndarray
    EI: np.ndarray
    GJ: np.ndarray
    EA: np.ndarray
    kbar: np.ndarray
    rest_x: np.ndarray

    @property
    def n_edges(self) -> int:
        return len(self.lbar)

    @classmethod
    def from_wire(cls, w: GuidewireConfig) -> RodDiscretization:
        lbar = _edge_lengths(w)
        n = len(lbar)
        s = np.concatenate([[0.0], np.cumsum(lbar)])
        s[-1] = w.length_mm
        vor = np.zeros(n + 1)
        vor[1:-1] = 0.5 * (lbar[:-1] + lbar[1:])
        vor[0], vor[-1] = 0.5 * lbar[0], 0.5 * lbar[-1]
        area = math.pi * w.radius_mm ** 2
        inertia = math.pi * w.diameter_mm ** 4 / 64.0
        polar = 2.0 * inertia
        soft_start = w.length_mm - w.soft_length_mm
        young = np.where(s >= soft_start - 1e-9, w.soft_young_modulus_mpa, w.young_modulus_mpa)
        shear = young / (2.0 * (1.0 + w.poisson_ratio))
        EI = young * inertia
        GJ = shear * polar
        s_mid = 0.5 * (s[:-1] + s[1:])
        young_e = np.where(s_mid >= soft_start, w.soft_young_modulus_mpa, w.young_modulus_mpa)
        EA = young_e * area * w.axial_stiffness_factor
        rest_x = _rest_shape(s, w.length_mm - w.tip_length_mm, w.tip_curvature_per_mm)
        kbar = rest_curvature(rest_x)
        # rest lengths are the chords of the rest polyline (on the curved tip slightly shorter than the
        # arc), so the unloaded rod is exactly its rest shape
        lbar = np.linalg.norm(np.diff(rest_x, axis=0), axis=1)
        vor[1:-1] = 0.5 * (lbar[:-1] + lbar[1:])
        vor[0], vor[-1] = 0.5 * lbar[0], 0.5 * lbar[-1]
        return cls(s, lbar, vor, EI, GJ, EA, kbar, rest_x)


def _rest_shape(s: np.ndarray, s_arc: float, kappa: float) -> np.ndarray:
    """Straight along +z up to ``s_arc``, then an exact circular arc of curvature kappa bending to +x."""
    x = np.zeros((len(s), 3))
    for i, si in enumerate(s):
        if si <= s_arc or kappa == 0.0:
            x[i] = (0.0, 0.0, si)
        else:
            phi = (si - s_arc) * kappa
            x[i] = ((1 - math.cos(phi)) / kappa, 0.0, s_arc + math.sin(phi) / kappa)
    return x


def bishop_frames(x: np.ndarray, a1_first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (n, 3) and space-parallel-transported reference directors (n, 3) of a polyline."""
    from guidewire_sim.core.anatomy.tree import parallel_transport
    e = np.diff(x, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    a1 = np.empty_like(t)
    a = np.asarray(a1_first, float) - np.dot(a1_first, t[0]) * t[0]
    a1[0] = a / np.linalg.norm(a)
    for j in range(1, len(t)):
        a = parallel_transport(a1[j - 1], t[j - 1], t[j])
        a -= np.dot(a, t[j]) * t[j]
        a1[j] = a / np.linalg.norm(a)
    return t, a1


def rest_curvature(rest_x: np.ndarray) -> np.ndarray:
    """Discrete material curvature (n+1, 2) of a rest polyline whose material frame is its Bishop
    frame starting with m1 = +x. Taking kbar from the exact rest shape (not kappa * V) makes the
    unloaded equilibrium exactly that shape, the circle of the pre-curved tip included."""
    t, a1 = bishop_frames(rest_x, np.array([1.0, 0.0, 0.0]))
    n = len(t)
    theta = np.zeros(n)
    m1 = a1.copy()
    m2 = np.cross(t, a1)
    length = np.linalg.norm(np.diff(rest_x, axis=0), axis=1)
    kbar = np.zeros((n + 1, 2))
    for i in range(1, n):
        _, _, k1, k2, _ = node_strains(i, t, length, a1, m1, m2, theta)
        kbar[i] = (k1, k2)
    return kbar
