"""Guidewire shape from FBG readings: per-grating curvature, interpolation along arc length, frame integration.

1. Per grating (``fibre.fit_gratings``): common mode removed, least-squares curvature vector (and twist if the
   fibre measures it) in the fibre frame ``F = [f1 f2 t]``.
2. The body Darboux vector ``omega = (-kappa2, kappa1, omega3)`` (``dF/ds = F [omega]x``) is interpolated
   along arc length between the gratings that were read (linear, natural cubic spline or nearest grating; held
   constant beyond the first and last grating). The span starts at the reference, where the wire leaves the
   straight introducer and its curvature may jump: gratings wholly behind the reference are not used, and one
   reaching into the introducer read the bend only over its part beyond the reference, so its reading is
   scaled up by the inverse of that fraction and placed at that part's middle (``start_at_reference``).
3. ``F`` is integrated from the known proximal pose to the tip on a grid of at most ``step_mm`` that contains
   every grating, with the rotation exponential map (Rodrigues) of the 4th-order Magnus increment
   ``Theta = h/2 (w1 + w2) + sqrt(3)/12 h^2 (w1 x w2)`` (w1, w2: omega at the two Gauss points of the step), which
   is exact for a constant omega (circle, helix) and keeps every frame orthonormal; positions follow from the
   2-point Gauss rule on ``dx/ds = t``.

Arc lengths are the wire's rest arc length from its proximal end (any consistent origin works); gratings must be
given in increasing arc length. Units mm, rad, pm.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .fibre import FibreCalibration, GratingFit, fit_gratings
from .kernels import GAUSS_POINTS as _GAUSS
from .kernels import MAGNUS_COMMUTATOR as _MAGNUS_COMMUTATOR
from .kernels import frame_scan, magnus_scan
from .lumen import Lumen, LumenConfig, LumenFit, refine_in_lumen
from .mechanics import MechanicsField, WireMechanics
from .so3 import cross, exp_map, exp_map_tangent, quat_from_rotvec, quat_prefix_products, quat_to_matrix

log = logging.getLogger(__name__)

#: the reference frame must be a rotation to this accuracy (|F^T F - I|, det F > 0)
FRAME_ORTHONORMAL_TOL = 1e-6
INTERPOLATIONS = ('linear', 'cubic', 'nearest')
#: what fills the wire between the gratings: 'interpolation' of the curvature (``interpolation``), or
#: 'mechanics': the rod's rest shape and stiffness profile with a moment linear between gratings, zero at the
#: free tip (:mod:`.mechanics`; needs ``ReconstructionConfig.wire``)
METHODS = ('interpolation', 'mechanics')
#: a grating reaching into the introducer is used when at least this fraction of it lies beyond the reference
MIN_STRADDLE_FRACTION = 0.25
#: largest |Bragg shift| (pm) taken as a reading: 1 um, two thirds of a 1550 nm Bragg wavelength and ~80 % strain
#: at ~1.2 pm/microstrain, far past the ~5 % at which silica fibre breaks (and ~1e4 pm for a 1000 K swing); a
#: larger finite value is a corrupt reading (huge values would also overflow the fit into NaN positions)
MAX_ABS_SHIFT_PM = 1.0e6


@dataclass(frozen=True)
class ReferencePose:
    """The fibre's known pose at ``arc_length_mm``: position (3,) mm and frame (3, 3), columns f1, f2, t."""

    arc_length_mm: float
    position_mm: np.ndarray
    frame: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.position_mm, float)
        f = np.asarray(self.frame, float)
        if not math.isfinite(self.arc_length_mm):
            raise ValueError('ReferencePose.arc_length_mm must be finite')
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f'ReferencePose.position_mm must be 3 finite numbers, got shape {p.shape}')
        if f.shape != (3, 3) or not np.all(np.isfinite(f)):
            raise ValueError(f'ReferencePose.frame must be a finite 3x3 matrix, got shape {f.shape}')
        if np.abs(f.T @ f - np.eye(3)).max() > FRAME_ORTHONORMAL_TOL or np.linalg.det(f) <= 0:
            raise ValueError('ReferencePose.frame is not a rotation (orthonormal columns f1, f2, t, det +1)')
        object.__setattr__(self, 'position_mm', p)
        object.__setattr__(self, 'frame', f)


@dataclass(frozen=True)
class ReconstructionConfig:
    """How the shape is reconstructed. ``method`` selects :data:`METHODS` (the node's ``reconstruction``
    parameter): 'interpolation' (default; ``interpolation`` says how) or 'mechanics' (``wire`` required)."""

    interpolation: str = 'linear'   # of the Darboux vector between gratings: 'linear' or 'cubic' (natural spline)
    step_mm: float = 0.25           # largest integration step
    twist: bool = False             # fit the fibre's twist (needs a centre core and spun outer cores)
    start_at_reference: bool = True  # interpolate only gratings lying wholly beyond the reference (module doc)
    gap_warning_mm: float = 15.0    # log a warning when the used gratings leave a longer stretch uncovered
    method: str = 'interpolation'   # METHODS
    wire: WireMechanics | None = None   # the wire's rest shape and stiffness (method 'mechanics')
    #: 'mechanics' from the reference to the first grating: the moment 'linear' (the first interval's slope)
    #: or 'hold' (constant, as the interpolation)
    proximal_moment: str = 'linear'
    #: 'mechanics': between gratings closer than this the curvature readings are interpolated (mechanics.py, 5)
    mechanics_min_gap_mm: float = 2.0
    #: 'mechanics': gratings at least this long get knot values that reproduce their means (mechanics.py, 3);
    #: shorter ones read nearly point values, and matching their means amplified the wire's sub-millimetre
    #: pattern (validation states, 1 mm gratings 2 mm apart: tip p95 1.08 -> 1.37 mm; 2 and 4 mm gratings gained)
    mechanics_match_means_from_mm: float = 2.0
    #: how a lumen given to ``reconstruct_shape`` refines 'mechanics' (:mod:`.lumen`)
    lumen: LumenConfig = field(default_factory=LumenConfig)

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f'ReconstructionConfig.interpolation must be one of {INTERPOLATIONS}')
        if self.method not in METHODS:
            raise ValueError(f'ReconstructionConfig.method must be one of {METHODS}, got {self.method!r}')
        if not (math.isfinite(self.mechanics_min_gap_mm) and self.mechanics_min_gap_mm >= 0):
            raise ValueError('ReconstructionConfig.mechanics_min_gap_mm must be finite and >= 0')
        if not self.mechanics_match_means_from_mm >= 0:
            raise ValueError('ReconstructionConfig.mechanics_match_means_from_mm must be >= 0')
        if self.proximal_moment not in ('linear', 'hold'):
            raise ValueError("ReconstructionConfig.proximal_moment must be 'linear' or 'hold'")
        if self.method != 'interpolation' and not isinstance(self.wire, WireMechanics):
            raise ValueError(f"ReconstructionConfig: method {self.method!r} needs wire=WireMechanics(...)")
        if self.method != 'interpolation' and self.twist:
            raise ValueError(f"ReconstructionConfig: method {self.method!r} is for a torsion-free fibre (twist=False)")
        if not (math.isfinite(self.step_mm) and self.step_mm > 0):
            raise ValueError('ReconstructionConfig.step_mm must be finite and > 0')
        if not self.gap_warning_mm > 0:
            raise ValueError('ReconstructionConfig.gap_warning_mm must be > 0')
        if not isinstance(self.lumen, LumenConfig):
            raise ValueError('ReconstructionConfig.lumen must be a LumenConfig')


class DarbouxField:
    """omega(s) (N, 3) interpolated from samples at increasing arc lengths (G,), constant beyond the ends."""

    def __init__(self, arc_length_mm: np.ndarray, omega_per_mm: np.ndarray, kind: str = 'linear') -> None:
        self.s = np.asarray(arc_length_mm, float)
        self.omega = np.asarray(omega_per_mm, float)
        self.kind = kind
        if len(self.s) < 1 or self.omega.shape != (len(self.s), 3):
            raise ValueError('DarbouxField needs samples (G,) and omega (G, 3), G >= 1')
        if kind not in INTERPOLATIONS:
            raise ValueError(f'unknown interpolation {kind!r}; choose from {INTERPOLATIONS}')
        if kind == 'cubic' and len(self.s) >= 3:
            from scipy.interpolate import CubicSpline
            self._spline = CubicSpline(self.s, self.omega, axis=0, bc_type='natural')
        self._mid = 0.5 * (self.s[1:] + self.s[:-1])

    @property
    def breakpoints(self) -> np.ndarray:
        """Arc lengths where the field or its slope jumps (they go on the integration grid)."""
        return self._mid if self.kind == 'nearest' else self.s

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.clip(np.asarray(s, float), self.s[0], self.s[-1])
        if len(self.s) == 1:
            return np.repeat(self.omega, len(s), axis=0)
        if self.kind == 'nearest':
            return self.omega[np.searchsorted(self._mid, s)]
        if self.kind == 'cubic' and len(self.s) >= 3:
            return self._spline(s)
        return np.column_stack([np.interp(s, self.s, self.omega[:, k]) for k in range(3)])


def _magnus_points(s0: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(4N,) where a step's omega is needed: its two Gauss points, and the half-way points used for the
    tangents there."""
    return np.concatenate([s0 + _GAUSS[0] * h, s0 + _GAUSS[1] * h, s0 + 0.5 * _GAUSS[0] * h,
                           s0 + 0.5 * _GAUSS[1] * h])


def _magnus(darboux, s0: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Magnus rotation vectors (N, 3) and body-frame displacements (N, 3) of steps of length h (N,) from s0."""
    n = len(s0)
    w = darboux(_magnus_points(s0, h))            # omega at every point a step needs, in one call
    w1, w2, wh1, wh2 = w[:n], w[n:2 * n], w[2 * n:3 * n], w[3 * n:]
    hh = h[:, None]
    theta = 0.5 * hh * (w1 + w2) + _MAGNUS_COMMUTATOR * hh * hh * cross(w1, w2)
    # tangents at the Gauss points (2nd-order increments from the step start), then the Gauss rule on dx/ds = t
    t1 = exp_map_tangent((_GAUSS[0] * hh) * wh1)
    t2 = exp_map_tangent((_GAUSS[1] * hh) * wh2)
    return theta, 0.5 * hh * (t1 + t2)


def _increments(darboux, s0: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (N, 3, 3) and body-frame displacement (N, 3) of steps of length h (N,) starting at s0 (N,)."""
    theta, disp = _magnus(darboux, s0, h)
    return exp_map(theta), disp


def _check_grid(grid_mm, reference: ReferencePose) -> np.ndarray:
    grid = np.asarray(grid_mm, float)
    if grid.ndim != 1 or len(grid) < 2 or np.any(np.diff(grid) <= 0):
        raise ValueError('integration grid must be strictly increasing with at least 2 points')
    if abs(grid[0] - reference.arc_length_mm) > 1e-9:
        raise ValueError('integration grid must start at the reference arc length')
    return grid


def integrate_darboux(darboux, grid_mm: np.ndarray, reference: ReferencePose) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) and frames (N, 3, 3) on ``grid_mm`` (N,), increasing, starting at the reference arc
    length, for a body Darboux field ``darboux(s) -> (len(s), 3)``: the field once on every point the steps
    need, then the Magnus steps and the frame scan in one compiled pass (:func:`.kernels.magnus_scan`;
    :func:`integrate_darboux_numpy` is the same in numpy)."""
    grid = _check_grid(grid_mm, reference)
    h = np.diff(grid)
    w = np.ascontiguousarray(darboux(_magnus_points(grid[:-1], h)), dtype=float)
    frames, pos = magnus_scan(h, w, np.ascontiguousarray(reference.frame, dtype=float),
                              np.ascontiguousarray(reference.position_mm, dtype=float))
    return pos, frames


def integrate_darboux_numpy(darboux, grid_mm: np.ndarray, reference: ReferencePose) -> tuple[np.ndarray, np.ndarray]:
    """:func:`integrate_darboux` in numpy but for the frame scan: the reference the tests compare it with."""
    grid = _check_grid(grid_mm, reference)
    theta, disp = _magnus(darboux, grid[:-1], np.diff(grid))
    # F_k = F_ref R(theta_0) ... R(theta_{k-1}), x_{k+1} = x_k + F_k d_k: one compiled pass
    frames, pos = frame_scan(quat_from_rotvec(theta), np.ascontiguousarray(reference.frame, dtype=float),
                             np.ascontiguousarray(reference.position_mm, dtype=float), np.ascontiguousarray(disp))
    return pos, frames


def frame_scan_numpy(quaternions: np.ndarray, frame0: np.ndarray, position0: np.ndarray,
                     displacement: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`.kernels.frame_scan` in numpy (a log-depth quaternion scan): the reference the tests compare the
    compiled pass with."""
    frames = np.empty((len(quaternions) + 1, 3, 3))
    frames[0] = frame0
    frames[1:] = frame0 @ quat_to_matrix(quat_prefix_products(quaternions))
    pos = np.empty((len(quaternions) + 1, 3))
    pos[0] = position0
    pos[1:] = position0 + np.cumsum(np.einsum('nij,nj->ni', frames[:-1], displacement), axis=0)
    return frames, pos


@dataclass(frozen=True)
class ShapeEstimate:
    """Reconstructed wire from the reference to the tip: ``arc_length_mm`` (N,), ``positions_mm`` (N, 3),
    ``frames`` (N, 3, 3) (columns f1, f2, t: the fibre frame, the material frame for a bonded fibre),
    ``darboux_per_mm`` (N, 3) body rates; ``fit`` per grating; ``used_gratings`` indices (input order) of the
    gratings the shape was interpolated from; ``dropped_gratings`` those that could not be read; ``max_gap_mm``
    the longest interval between neighbouring used gratings (or a used grating and the reference or tip) over
    which the wire's curvature was interpolated or extrapolated; ``lumen_fit`` what the lumen constraint did
    (None without a lumen)."""

    arc_length_mm: np.ndarray
    positions_mm: np.ndarray
    frames: np.ndarray
    darboux_per_mm: np.ndarray
    fit: GratingFit
    used_gratings: tuple[int, ...]
    dropped_gratings: tuple[int, ...]
    max_gap_mm: float
    field: DarbouxField = field(repr=False)
    lumen_fit: LumenFit | None = None

    @property
    def tip_position_mm(self) -> np.ndarray:
        return self.positions_mm[-1]

    @property
    def tip_tangent(self) -> np.ndarray:
        return self.frames[-1][:, 2]

    @property
    def tip_curvature_vector_per_mm(self) -> np.ndarray:
        """dt/ds at the tip in world coordinates (1/mm; points to the centre of curvature)."""
        return self.curvature_vector_at([self.arc_length_mm[-1]])[0]

    def pose_at(self, arc_length_mm) -> tuple[np.ndarray, np.ndarray]:
        """Positions (M, 3) and frames (M, 3, 3) at arc lengths (M,) within [reference, tip]."""
        s = np.atleast_1d(np.asarray(arc_length_mm, float))
        grid = self.arc_length_mm
        if not np.all(np.isfinite(s)) or s.min() < grid[0] - 1e-9 or s.max() > grid[-1] + 1e-9:
            raise ValueError(f'arc lengths must lie within the reconstructed span [{grid[0]:.3f}, {grid[-1]:.3f}] mm')
        k = np.clip(np.searchsorted(grid, s, side='right') - 1, 0, len(grid) - 1)
        h = s - grid[k]
        rot, disp = _increments(self.field, grid[k], h)
        frames = self.frames[k] @ rot
        return self.positions_mm[k] + np.einsum('nij,nj->ni', self.frames[k], disp), frames

    def position_at(self, arc_length_mm) -> np.ndarray:
        return self.pose_at(arc_length_mm)[0]

    def tangent_at(self, arc_length_mm) -> np.ndarray:
        return self.pose_at(arc_length_mm)[1][:, :, 2]

    def curvature_vector_at(self, arc_length_mm) -> np.ndarray:
        """(M, 3) curvature vectors dt/ds in world coordinates (1/mm)."""
        s = np.atleast_1d(np.asarray(arc_length_mm, float))
        frames = self.pose_at(s)[1]
        w = self.field(s)
        return np.einsum('nij,nj->ni', frames[:, :, :2], np.column_stack([w[:, 1], -w[:, 0]]))


def _check_inputs(shift: np.ndarray, arc: np.ndarray, calibration: FibreCalibration, tip_arc_length_mm: float,
                  reference: ReferencePose) -> None:
    if shift.ndim != 2 or shift.shape[1] != calibration.n_cores:
        raise ValueError(f'wavelength shifts must be (gratings, {calibration.n_cores} cores), got shape {shift.shape}')
    if arc.ndim != 1 or len(arc) != shift.shape[0]:
        raise ValueError(f'{shift.shape[0]} gratings of shifts but arc lengths of shape {arc.shape}')
    if len(arc) < 2:
        raise ValueError('need at least 2 gratings')
    if not np.all(np.isfinite(arc)):
        raise ValueError('grating arc lengths must be finite')
    if np.any(np.diff(arc) <= 0):
        raise ValueError('grating arc lengths must be strictly increasing (proximal to distal)')
    if np.any(np.isinf(shift)):
        raise ValueError('wavelength shifts contain +-inf (mark a lost reading with NaN)')
    largest = float(np.nanmax(np.abs(shift), initial=0.0))
    if largest > MAX_ABS_SHIFT_PM:
        raise ValueError(f'a wavelength shift of {largest:.3g} pm is beyond +-{MAX_ABS_SHIFT_PM:.0e} pm: '
                         f'not a physical reading')
    if not math.isfinite(tip_arc_length_mm) or tip_arc_length_mm <= reference.arc_length_mm:
        raise ValueError(f'tip arc length {tip_arc_length_mm} must be finite and beyond the reference '
                         f'({reference.arc_length_mm})')
    if arc[-1] > tip_arc_length_mm + 1e-9:
        raise ValueError('a grating lies beyond the tip')


def _start_at_reference(readable: np.ndarray, arc: np.ndarray, omega: np.ndarray, s_ref: float,
                        length_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gratings for the span beyond the reference: the wire is straight (and untwisted) in the introducer, so a
    grating reaching into it read ``frac`` of its length bending: its reading over the part beyond the reference
    is ``reading / frac``, centred on that part. Gratings wholly behind, or less than
    :data:`MIN_STRADDLE_FRACTION` beyond, are not used (unless nothing else is: then the most distal one)."""
    half = 0.5 * length_mm
    where = arc.copy()
    omega = omega.copy()
    lo = arc - half
    frac = np.clip((arc + half - s_ref) / max(length_mm, 1e-12), 0.0, 1.0) if length_mm > 0 else (
        (arc >= s_ref).astype(float))
    keep = [i for i in readable if lo[i] >= s_ref - 1e-9 or frac[i] >= MIN_STRADDLE_FRACTION]
    for i in keep:
        if lo[i] < s_ref - 1e-9:
            omega[i] /= frac[i]
            where[i] = 0.5 * (s_ref + arc[i] + half)
    keep = np.asarray(keep, int)
    if len(keep) > 1 and np.any(np.diff(where[keep]) <= 0):     # gratings overlapping the straddler
        keep = keep[1:]
    if not len(keep):
        keep = readable[-1:]
        where[keep] = arc[keep]
    return keep, where, omega


class _StraightBefore:
    """A Darboux field that is 0 (straight wire) before ``start_mm``."""

    def __init__(self, inner, start_mm: float) -> None:
        self.inner, self.start_mm = inner, start_mm

    @property
    def breakpoints(self) -> np.ndarray:
        return np.append(np.asarray(self.inner.breakpoints), self.start_mm)

    def __call__(self, s) -> np.ndarray:
        s = np.asarray(s, float)
        w = self.inner(s)
        w[s < self.start_mm] = 0.0
        return w

    def __getattr__(self, name):
        return getattr(self.inner, name)


def _straight_then(shift, arc, calibration, reference, tip, config, output_arc_mm, exit_mm, lumen) -> ShapeEstimate:
    """``reconstruct_shape`` from the introducer's exit, the straight stretch from the reference prepended."""
    t = reference.frame[:, 2]
    ds = exit_mm - reference.arc_length_mm
    moved = ReferencePose(exit_mm, reference.position_mm + ds * t, reference.frame)
    est = reconstruct_shape(shift, arc, calibration, moved, tip, config, output_arc_mm, lumen=lumen)
    pre = np.linspace(reference.arc_length_mm, exit_mm, max(1, int(math.ceil(ds / config.step_mm))) + 1)[:-1]
    if output_arc_mm is not None:
        out = np.asarray(output_arc_mm, float).ravel()
        pre = np.unique(np.concatenate([pre, out[(out >= reference.arc_length_mm) & (out < exit_mm)]]))
    n = len(pre)
    return ShapeEstimate(np.concatenate([pre, est.arc_length_mm]),
                         np.concatenate([reference.position_mm + (pre - reference.arc_length_mm)[:, None] * t,
                                         est.positions_mm]),
                         np.concatenate([np.repeat(reference.frame[None], n, axis=0), est.frames]),
                         np.concatenate([np.zeros((n, 3)), est.darboux_per_mm]), est.fit, est.used_gratings,
                         est.dropped_gratings, est.max_gap_mm, _StraightBefore(est.field, exit_mm), est.lumen_fit)


def _grid(s0: float, tip: float, step_mm: float, extra: list) -> np.ndarray:
    n_steps = max(1, int(math.ceil((tip - s0) / step_mm)))
    grid = np.concatenate([np.linspace(s0, tip, n_steps + 1)] + extra)
    grid = np.unique(grid[(grid >= s0) & (grid <= tip)])
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]
    grid[0], grid[-1] = s0, tip
    return grid


def reconstruct_shape(shift_pm, arc_length_mm, calibration: FibreCalibration, reference: ReferencePose,
                      tip_arc_length_mm: float, config: ReconstructionConfig = ReconstructionConfig(),
                      output_arc_mm=None, straight_until_mm: float | None = None,
                      lumen: Lumen | None = None, lumen_from_mm: float | None = None) -> ShapeEstimate:
    """The wire from ``reference`` to ``tip_arc_length_mm`` from Bragg shifts (G, C) pm at gratings (G,).

    ``straight_until_mm``: the arc length up to which the introducer holds the wire straight (its exit, the
    insertion point), when the reference lies deeper inside: the wire runs straight from the reference to there,
    and the reconstruction (gratings, model) starts there, where the curvature may jump.

    NaN readings are lost peaks: left out of their grating's fit; a grating that cannot be fitted is dropped
    and listed in ``dropped_gratings`` (and logged). Everything else malformed raises ValueError.
    ``output_arc_mm``: extra arc lengths to put on the integration grid (exact values there).
    ``lumen``: the vessels at the sample's time (:class:`~.lumen.Lumen`): the 'mechanics' field is refined so
    that the wire stays inside them (``config.lumen``; not with dense gauges, which leave nothing to refine),
    checked beyond ``lumen_from_mm`` (default: the reference; give the introducer's exit when the reference lies
    inside the introducer, which the lumen does not hold)."""
    shift = np.asarray(shift_pm, float)
    arc = np.asarray(arc_length_mm, float)
    tip = float(tip_arc_length_mm)
    _check_inputs(shift, arc, calibration, tip, reference)
    if straight_until_mm is not None:
        exit_mm = float(straight_until_mm)
        if not (math.isfinite(exit_mm) and exit_mm < tip):
            raise ValueError(f'straight_until_mm {straight_until_mm} must be finite and before the tip ({tip})')
        if exit_mm > reference.arc_length_mm + 1e-9:
            return _straight_then(shift, arc, calibration, reference, tip, config, output_arc_mm, exit_mm, lumen)
    if lumen is not None and config.method != 'mechanics':
        raise ValueError(f"the lumen constraint refines the 'mechanics' reconstruction, not {config.method!r}")
    fit = fit_gratings(shift, tip - arc, calibration, twist=config.twist)
    readable = np.flatnonzero(fit.valid)
    dropped = tuple(int(i) for i in np.flatnonzero(~fit.valid))
    if len(readable) < 2:
        raise ValueError(f'only {len(readable)} of {len(arc)} gratings could be read: cannot reconstruct')
    omega = np.column_stack([-fit.curvature_per_mm[:, 1], fit.curvature_per_mm[:, 0], fit.twist_per_mm])
    where = arc.copy()
    used = readable
    if config.start_at_reference:
        used, where, omega = _start_at_reference(readable, arc, omega, reference.arc_length_mm,
                                                 calibration.grating_length_mm)
    if config.method != 'interpolation':
        kappa = np.column_stack([omega[:, 1], -omega[:, 0]])
        # a grating reaching into the introducer read over its part beyond the reference (centred at ``where``)
        length = np.full(len(arc), float(calibration.grating_length_mm))
        if config.start_at_reference:
            length = np.minimum(length, 2.0 * (arc + 0.5 * length - where))
        darboux = MechanicsField(where[used], kappa[used], length[used], tip, config.wire,
                                 config.interpolation,
                                 reference.arc_length_mm if config.proximal_moment == 'linear' else None,
                                 config.mechanics_min_gap_mm,
                                 calibration.grating_length_mm >= config.mechanics_match_means_from_mm - 1e-9)
    else:
        darboux = DarbouxField(where[used], omega[used], config.interpolation)
    s0 = reference.arc_length_mm
    extra = []
    if output_arc_mm is not None:
        out = np.asarray(output_arc_mm, float).ravel()
        if not np.all(np.isfinite(out)):
            raise ValueError('output arc lengths must be finite')
        extra.append(out)
    grid = _grid(s0, tip, config.step_mm, [darboux.breakpoints] + extra)
    lumen_fit = None
    if lumen is not None and not darboux.dense:
        darboux, lumen_fit = refine_in_lumen(darboux, reference, grid, lumen, integrate_darboux, config.lumen,
                                             lumen_from_mm)
        grid = _grid(s0, tip, config.step_mm, [darboux.breakpoints] + extra)
    pos, frames = integrate_darboux(darboux, grid, reference)
    behind = arc[used][arc[used] <= s0]
    marks = np.concatenate([[behind[-1] if len(behind) else s0], arc[used][(arc[used] > s0)], [tip]])
    max_gap = float(np.diff(marks).max())
    if dropped:
        log.warning('FBG reconstruction: %d grating(s) dropped (indices %s); largest uncovered stretch %.1f mm',
                    len(dropped), list(dropped), max_gap)
    if max_gap > config.gap_warning_mm:
        log.warning('FBG reconstruction: %.1f mm of the wire without a grating', max_gap)
    return ShapeEstimate(grid, pos, frames, darboux(grid), fit, tuple(int(i) for i in used), dropped, max_gap, darboux,
                         lumen_fit)
