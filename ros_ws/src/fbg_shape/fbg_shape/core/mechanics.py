"""What is known between the sensors: the wire's mechanics (``ReconstructionConfig(method='mechanics')``).

A quasi-static rod's material curvature is its rest curvature plus the elastic part (Kirchhoff rod, isotropic
section)::

    kappa(s) = kappa_rest(s) + M(s) / EI(s)                                    (1)

with ``M`` the bending moment (2-vector in the cross-section). Between the points where the vessel wall pushes
on the wire no load acts, so ``dM/ds = -t x n`` with a constant internal force ``n``: the moment changes
linearly along the wire (exactly so for small deflections), it is continuous where the stiffness jumps, and
it vanishes at the free tip::

    M(s_tip) = 0                                                              (2)

The rest curvature is the pre-curved tip, in a direction ``u`` (the wire's m1 seen in the fibre frame, which
the free fibre does not know: the wire twists between introducer and tip): its magnitude is the wire's rest
profile, piecewise constant over cells counted from the tip (``WireMechanics.rest_cells``: what the fibre reads
on the unloaded wire, a calibration a real system records once; for the simulator's wires
``WireMechanics.from_wire`` takes it from the discrete rod), or, without a profile, ``tip_curvature_per_mm``
over the distal ``tip_length_mm``. ``EI`` drops by ``soft_stiffness_ratio`` over the distal ``soft_length_mm``.

Reconstruction (all 2-vectors in the fibre frame; ``mu = M / EI_shaft`` in 1/mm, ``c(s) = EI_shaft / EI(s)``):

1. each grating g (centre s_g, length L) reads ``kappa_g = f_g k0 u + cbar_g mu_g`` with ``f_g k0`` the mean
   rest curvature over it (``k0`` the profile's largest value, ``f_g`` in [0, 1]) and ``cbar_g`` its mean
   compliance (the means of (1) over the grating, ``mu`` ~ constant over it; astride the stiffness step a
   sloped moment reads a little more on the soft side, which is not corrected: the discrete rod's moment is
   not continuous across the step at its elements' scale);
2. ``u``: the direction of ``sum_g f_g (kappa_g - cbar_g mu_lin(s_g))`` over the gratings on the tip, with
   ``mu_lin`` the moment of (2) interpolated linearly from the last grating behind the tip (0 when there is
   none) to the free end: the part of the tip gratings' reading that the moment does not explain;
3. ``mu`` is linear between knots at the grating centres, ``mu = 0`` at the tip (2), and keeps the first
   interval's slope back to the reference. A grating reads the *mean* of (1) over its length, and the mean of a
   piecewise-linear field over a window is not its value at the centre where the slope changes (under a peak
   the tent is lower: the knots set to the readings lost 17-25 % of a peak's bend over 4 mm gratings 5 mm
   apart, and that rotation, integrated, was the largest tip error). So the knot values solve the G x G linear
   system "mean of ``c(s) mu(s)`` over grating g = ``kappa_g - f_g k0 u``" (diagonally dominant for gratings
   longer than half their spacing; exact means of the hat functions over each window). Every reading is then
   reproduced exactly (:meth:`MechanicsField.window_means`);
4. ``kappa(s) = k_rest(s) u + c(s) mu(s)`` (1) is integrated like the interpolated field;
5. except between gratings closer than ``min_gap_mm`` (distributed sensing): there the readings resolve the
   wire, and their curvature is interpolated linearly as by the plain method (the discrete rod's moment is not
   continuous across a stiffness step at the scale of its elements, so (1) would overshoot there).

So an unloaded tip between the last grating and the end keeps its rest circle (the tip is right when no
grating sits on it), and the curvature jumps by the stiffness ratio at the soft segment's start.
Units mm, 1/mm. The presets ``heart`` and ``liver`` are the simulator's wires (``guidewire_sim`` HEART_WIRE,
LIVER_WIRE: nitinol 60 GPa shaft, 6 GPa over the distal 30 mm, tips 4.5 mm at 0.38 /mm and 6.5 mm at 0.26 /mm).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from .kernels import hat_integrals, mechanics_curvature

#: a tip-grating residual below this (1/mm) leaves the tip's bend direction undetermined: +f1 is taken
MIN_DIRECTION_PER_MM = 1e-9


@dataclass(frozen=True)
class WireMechanics:
    """The wire as the reconstruction knows it: its pre-curved tip (length, curvature) and stiffness profile
    (``soft_stiffness_ratio`` = EI of the distal ``soft_length_mm`` / EI of the shaft). ``name`` names a preset
    (:data:`WIRES`) or ``'custom'``."""

    name: str = 'heart'
    tip_length_mm: float = 4.5
    tip_curvature_per_mm: float = 0.38
    soft_length_mm: float = 30.0
    soft_stiffness_ratio: float = 0.1
    #: the rest profile (optional): cell bounds (M+1,) mm back from the tip, increasing, and the rest curvature
    #: (M,) 1/mm on each cell; empty: ``tip_curvature_per_mm`` over the distal ``tip_length_mm``
    rest_bounds_from_tip_mm: tuple[float, ...] = ()
    rest_curvature_per_mm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for k in ('tip_length_mm', 'tip_curvature_per_mm', 'soft_length_mm'):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'WireMechanics.{k} must be finite and >= 0, got {v}')
        if not (math.isfinite(self.soft_stiffness_ratio) and self.soft_stiffness_ratio > 0):
            raise ValueError('WireMechanics.soft_stiffness_ratio must be finite and > 0')
        b = np.asarray(self.rest_bounds_from_tip_mm, float)
        k = np.asarray(self.rest_curvature_per_mm, float)
        if len(b) or len(k):
            if b.ndim != 1 or len(b) < 2 or k.shape != (len(b) - 1,):
                raise ValueError('WireMechanics: the rest profile needs M+1 >= 2 bounds and M curvatures, got '
                                 f'{len(b)} and {len(k)}')
            if not (np.all(np.isfinite(b)) and np.all(np.isfinite(k)) and b[0] >= 0 and np.all(np.diff(b) > 0)
                    and np.all(k >= 0)):
                raise ValueError('WireMechanics: rest profile bounds must be finite, >= 0 and increasing, its '
                                 'curvatures finite and >= 0')

    def rest_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """The rest profile: bounds (M+1,) mm back from the tip, increasing, and curvature (M,) 1/mm per cell."""
        if self.rest_bounds_from_tip_mm:
            return np.asarray(self.rest_bounds_from_tip_mm, float), np.asarray(self.rest_curvature_per_mm, float)
        return np.array([0.0, self.tip_length_mm]), np.array([self.tip_curvature_per_mm])

    @classmethod
    def from_wire(cls, wire, name: str = 'custom') -> WireMechanics:
        """From a ``guidewire_sim`` ``GuidewireConfig`` (or anything with its attributes). With the wire's
        discretisation (``wire.discretize()``), the soft segment starts where the rod model's stiffness does:
        at the lower Voronoi bound of the first soft node (the discrete rod's EI lives on its nodes' cells), and
        the rest profile is what the fibre reads on the unloaded rod (:func:`rest_profile_of_polyline`)."""
        soft = float(wire.soft_length_mm)
        disc = getattr(wire, 'discretize', None)
        bounds, curvature = (), ()
        if disc is not None:
            d = disc()
            ei = np.asarray(d.EI, float)
            first = int(np.argmax(ei <= ei.min() * (1 + 1e-12)))
            if wire.soft_length_mm > 0 and first > 0:
                soft = float(d.s[-1] - 0.5 * (d.s[first - 1] + d.s[first]))
            b, k = rest_profile_of_polyline(np.asarray(d.s, float), np.asarray(d.rest_x, float))
            bounds, curvature = tuple(float(v) for v in b), tuple(float(v) for v in k)
        return cls(name, float(wire.tip_length_mm), float(wire.tip_curvature_per_mm), soft,
                   float(wire.soft_young_modulus_mpa) / float(wire.young_modulus_mpa), bounds, curvature)


def rest_profile_of_polyline(s_mm: np.ndarray, points_mm: np.ndarray, min_curvature_per_mm: float = 1e-6):
    """The rest profile of a discrete rod (nodes at arc lengths ``s_mm`` (n+1,), rest positions (n+1, 3)) as a
    fibre in it reads it: node i's turn (the angle between its two edges) spread over its cell between the
    edge middles; the free tip's last half edge is straight. Returns bounds (M+1,) mm back from the tip and
    curvatures (M,) over the contiguous cells from the first to the last bent node."""
    e = np.diff(points_mm, axis=0)
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    turn = np.arccos(np.clip(np.einsum('ij,ij->i', e[:-1], e[1:]), -1.0, 1.0))     # nodes 1 .. n-1
    mids = 0.5 * (s_mm[:-1] + s_mm[1:])
    curvature = turn / np.diff(mids)
    bent = np.flatnonzero(curvature > min_curvature_per_mm)
    if not len(bent):
        return np.zeros(0), np.zeros(0)
    lo, hi = int(bent[0]), int(bent[-1])
    bounds_from_tip = s_mm[-1] - mids[lo:hi + 2][::-1]
    return bounds_from_tip, curvature[lo:hi + 1][::-1]


def _uniform_cells(first_mm: float, pitch_mm: float, curvature: tuple[float, ...]) -> dict:
    bounds = tuple(first_mm + pitch_mm * i for i in range(len(curvature) + 1))
    return {'rest_bounds_from_tip_mm': bounds, 'rest_curvature_per_mm': curvature}


#: the simulator's two wires (soft segment 30 mm; its stiffness starts 1.5 mm further back, at the Voronoi bound
#: of the discrete rod's first soft node; the rest profile on its 8/11 mm cells, the last half edge straight:
#: ``WireMechanics.from_wire``; the test checks these against it)
WIRES = {'heart': WireMechanics('heart', 4.5, 0.38, 31.5, 0.1,
                                **_uniform_cells(4.0 / 11.0, 8.0 / 11.0, (0.38,) * 5 + (0.2546, 0.0067))),
         'liver': WireMechanics('liver', 6.5, 0.26, 31.5, 0.1,
                                **_uniform_cells(4.0 / 11.0, 8.0 / 11.0, (0.26,) * 7 + (0.2595, 0.1143)))}


def wire_mechanics(name: str) -> WireMechanics:
    if name not in WIRES:
        raise ValueError(f'unknown wire {name!r}; choose from {sorted(WIRES)}')
    return WIRES[name]


def hat_integrals_numpy(knots: np.ndarray, x: np.ndarray) -> np.ndarray:
    """:func:`.kernels.hat_integrals` in numpy (the reference the tests compare it with): (N, K) integrals
    from ``knots[0]`` to ``x`` (N,) of the hat functions of increasing ``knots`` (K >= 2): ``phi_k`` is 1 at
    knot k, linear to 0 at its neighbours, and the end ones stay 1 beyond the ends."""
    knots = np.asarray(knots, float)
    x = np.asarray(x, float)
    h = np.diff(knots)
    n_k = len(knots)
    # the whole segments before x: segment i adds h_i / 2 to knots i and i + 1
    seg = np.zeros((n_k - 1, n_k))
    seg[np.arange(n_k - 1), np.arange(n_k - 1)] = 0.5 * h
    seg[np.arange(n_k - 1), np.arange(1, n_k)] = 0.5 * h
    before = np.vstack([np.zeros((1, n_k)), np.cumsum(seg, axis=0)])          # (K, K): up to knot j
    j = np.clip(np.searchsorted(knots, x, side='right') - 1, 0, n_k - 2)
    u = np.clip((x - knots[j]) / h[j], 0.0, 1.0)
    rows = np.arange(len(x))
    out = before[j].copy()
    out[rows, j] += h[j] * (u - 0.5 * u * u)
    out[rows, j + 1] += 0.5 * h[j] * u * u
    out[:, 0] += np.minimum(x - knots[0], 0.0)           # constant 1 before the first knot
    out[:, -1] += np.maximum(x - knots[-1], 0.0)         # and after the last
    return out


def _overlap(lo: np.ndarray, hi: np.ndarray, a: float, b: float) -> np.ndarray:
    return np.clip(np.minimum(hi, b) - np.maximum(lo, a), 0.0, None)


class MechanicsField:
    """The body Darboux vector (N, 3) of (1) from grating readings: ``arc_length_mm`` (G,) increasing grating
    centres, ``curvature_per_mm`` (G, 2) their fitted curvature (fibre frame), the gratings ``length_mm`` long
    (a number, or (G,): a grating partly inside the introducer reads over its part beyond);
    ``tip_arc_length_mm`` the free end. Same interface as ``reconstruct.DarbouxField``."""

    def __init__(self, arc_length_mm: np.ndarray, curvature_per_mm: np.ndarray, length_mm,
                 tip_arc_length_mm: float, wire: WireMechanics, kind: str = 'linear',
                 start_mm: float | None = None, min_gap_mm: float = 0.0, match_means: bool = True) -> None:
        s = np.asarray(arc_length_mm, float)
        kap = np.asarray(curvature_per_mm, float)
        if len(s) < 1 or kap.shape != (len(s), 2):
            raise ValueError('MechanicsField needs grating arc lengths (G,) and curvatures (G, 2), G >= 1')
        self.wire = wire
        self.s_tip = float(tip_arc_length_mm)
        bounds, rest = wire.rest_cells()
        # the rest profile's cells in arc length (increasing) and its running integral there
        self.rest_arc_mm = self.s_tip - bounds[::-1]
        self._rest = np.ascontiguousarray(rest[::-1])
        self._rest_integral = np.concatenate([[0.0], np.cumsum(self._rest * np.diff(self.rest_arc_mm))])
        self.soft_start = self.s_tip - wire.soft_length_mm
        self.k0 = float(rest.max())
        self.soft_compliance = 1.0 / wire.soft_stiffness_ratio
        length = np.broadcast_to(np.asarray(length_mm, float), (len(s),)).copy()
        if not np.all(np.isfinite(length) & (length >= 0)):
            raise ValueError('MechanicsField: grating lengths must be finite and >= 0')
        self._half = 0.5 * length
        lo, hi = s - self._half, s + self._half
        point = length <= 0
        safe = np.where(point, 1.0, length)
        # the mean rest curvature over each grating, as a fraction of k0
        rest_mean = np.where(point, self.rest_curvature(s),
                             (np.interp(hi, self.rest_arc_mm, self._rest_integral)
                              - np.interp(lo, self.rest_arc_mm, self._rest_integral)) / safe)
        f = rest_mean / self.k0 if self.k0 > 0 else np.zeros(len(s))
        soft = np.where(point, (s >= self.soft_start).astype(float),
                        _overlap(lo, hi, self.soft_start, math.inf) / safe)
        cbar = 1.0 + (self.soft_compliance - 1.0) * soft        # mean compliance over each grating
        on_tip = f > 0
        # step 2: the tip's bend direction from what the moment interpolated to the free end leaves unexplained
        behind = np.flatnonzero(~on_tip)
        mu_lin = np.zeros((len(s), 2))
        if len(behind):
            p = behind[-1]
            mu_p = kap[p] / cbar[p]
            w = np.clip((self.s_tip - s) / max(self.s_tip - s[p], 1e-12), 0.0, 1.0)
            mu_lin = w[:, None] * mu_p[None, :]
        r = ((kap - cbar[:, None] * mu_lin) * f[:, None])[on_tip].sum(0)
        norm = float(np.linalg.norm(r))
        self.tip_direction = r / norm if norm > MIN_DIRECTION_PER_MM else np.array([1.0, 0.0])
        # step 3: the moment at every grating (first guess: its reading), 0 at the free end
        target = kap - f[:, None] * self.k0 * self.tip_direction[None, :]
        n_g = len(s)
        # knot values = T @ (grating knot values): the tip knot is 0, a start knot extrapolates the first interval
        T = np.eye(n_g)
        if self.s_tip > s[-1] + 1e-9:
            s = np.append(s, self.s_tip)
            T = np.vstack([T, np.zeros((1, n_g))])
        # between gratings closer than min_gap_mm the readings resolve the wire: their curvature is interpolated
        # linearly (step 5); the model fills the longer gaps, the free end and the span from the reference
        self._gs = np.asarray(arc_length_mm, float)
        self._gk = kap.copy()
        self._dense = np.diff(self._gs) < min_gap_mm if len(self._gs) > 1 else np.zeros(0, bool)
        # the span from the reference (start_mm) to the first grating: the moment keeps the slope of the first
        # interval (no load between the introducer's exit and the first grating; the exit may hold a moment)
        if start_mm is not None and start_mm < s[0] - 1e-9 and len(s) >= 2:
            a = (start_mm - s[0]) / (s[1] - s[0])
            T = np.vstack([(1.0 - a) * T[0] + a * T[1], T])
            s = np.insert(s, 0, start_mm)
        self.s = s
        if match_means and kind == 'linear' and not self._dense.any() and np.all(self._half > 0):
            knot_values = np.linalg.solve(self.window_hat_means(self._gs) @ T, target)
        else:                   # point readings, the spline, dense gauges: the knots take the readings
            knot_values = target / cbar[:, None]
        self.mu = T @ knot_values
        self.kind = kind
        self._spline = None
        if kind == 'cubic' and len(s) >= 3:
            from scipy.interpolate import CubicSpline
            self._spline = CubicSpline(s, self.mu, axis=0, bc_type='natural')
        self.grating_arc_mm = np.asarray(arc_length_mm, float)

    def window_hat_means(self, centres: np.ndarray) -> np.ndarray:
        """(G, K) mean of ``c(s) phi_k(s)`` over each grating's window (``phi_k`` the hat function of knot k of
        ``self.s``, held constant beyond the end knots as the field is), exact: the compliance is constant on
        each side of the stiffness step, so every window is one or two differences of the hat functions'
        antiderivatives (:func:`.kernels.hat_integrals`)."""
        lo, hi = centres - self._half, centres + self._half
        cut = np.clip(self.soft_start, lo, hi)                 # the window's part before / after the step
        knots = np.ascontiguousarray(self.s, dtype=float)
        stiff = hat_integrals(knots, cut) - hat_integrals(knots, np.ascontiguousarray(lo))
        soft = hat_integrals(knots, np.ascontiguousarray(hi)) - hat_integrals(knots, cut)
        return (stiff + self.soft_compliance * soft) / (2.0 * self._half)[:, None]

    @property
    def dense(self) -> bool:
        """Whether some gratings are close enough for their readings to be interpolated (step 5)."""
        return bool(self._dense.any())

    def with_knots(self, knots: np.ndarray, mu: np.ndarray) -> MechanicsField:
        """The same field (rest tip, stiffness, gratings) with the moment ``mu`` (K, 2) at ``knots`` (K,)."""
        out = copy.copy(self)
        out.s, out.mu, out._spline = np.asarray(knots, float), np.asarray(mu, float), None
        return out

    def window_means(self, centres_mm) -> np.ndarray:
        """(G, 2) mean curvature of the field over the gratings' windows (what each grating would read)."""
        c = np.asarray(centres_mm, float)
        out = []
        for g in range(len(c)):
            x = np.linspace(c[g] - self._half[g], c[g] + self._half[g], 2001)
            out.append(self.curvature(0.5 * (x[1:] + x[:-1])).mean(0))
        return np.array(out)

    @property
    def breakpoints(self) -> np.ndarray:
        """Where the field or its slope jumps: the knots, the tip's start and the soft segment's start."""
        return np.concatenate([self.s, self.fixed_breakpoints])

    @property
    def fixed_breakpoints(self) -> np.ndarray:
        """Where the wire's own field jumps whatever the moment: the rest profile's cells, the soft segment's
        start."""
        return np.append(self.rest_arc_mm, self.soft_start)

    def rest_curvature(self, s) -> np.ndarray:
        """(N,) magnitude of the rest curvature at arc lengths (N,) (the profile's cell value, 0 outside; the
        last cell includes its end)."""
        s = np.asarray(s, float)
        j = np.searchsorted(self.rest_arc_mm, s, side='right') - 1
        j = np.where((j == len(self._rest)) & (s <= self.rest_arc_mm[-1] + 1e-9), len(self._rest) - 1, j)
        inside = (j >= 0) & (j < len(self._rest))
        return np.where(inside, self._rest[np.clip(j, 0, len(self._rest) - 1)], 0.0)

    def moment_per_mm(self, s) -> np.ndarray:
        """(N, 2) mu = M / EI_shaft at arc lengths (N,) (linear between knots, constant before the first)."""
        s = np.asarray(s, float)
        if self._spline is not None:
            return self._spline(np.clip(s, self.s[0], self.s[-1]))
        return np.column_stack([np.interp(s, self.s, self.mu[:, k]) for k in range(2)])

    def curvature(self, s) -> np.ndarray:
        """(N, 2) curvature (kappa1, kappa2) in the fibre frame, equation (1) (compiled,
        :func:`.kernels.mechanics_curvature`, but with the spline or dense gauges; :meth:`curvature_numpy` is
        the same in numpy)."""
        if self._spline is not None or self._dense.any():
            return self.curvature_numpy(s)
        return mechanics_curvature(np.ascontiguousarray(s, dtype=float), np.ascontiguousarray(self.s, dtype=float),
                                   np.ascontiguousarray(self.mu, dtype=float), self.rest_arc_mm, self._rest,
                                   np.ascontiguousarray(self.tip_direction, dtype=float), float(self.soft_start),
                                   float(self.soft_compliance))

    def curvature_numpy(self, s) -> np.ndarray:
        """:meth:`curvature` in numpy."""
        s = np.asarray(s, float)
        comp = np.where(s >= self.soft_start, self.soft_compliance, 1.0)
        tip = self.rest_curvature(s)
        k = tip[:, None] * self.tip_direction[None, :] + comp[:, None] * self.moment_per_mm(s)
        if self._dense.any():
            j = np.searchsorted(self._gs, s, side='right') - 1
            inside = (j >= 0) & (j < len(self._dense))
            sel = np.flatnonzero(inside)[self._dense[j[inside]]]
            if len(sel):
                k[sel] = np.column_stack([np.interp(s[sel], self._gs, self._gk[:, c]) for c in range(2)])
        return k

    def __call__(self, s) -> np.ndarray:
        k = self.curvature(s)
        return np.column_stack([-k[:, 1], k[:, 0], np.zeros(len(k))])
