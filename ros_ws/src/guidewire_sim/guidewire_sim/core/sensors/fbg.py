"""Simulated multi-core Fibre Bragg Grating (FBG) fibre along the guidewire's axis (paper II-A.4, conclusion).

The fibre runs along the wire's centreline from the proximal end to the tip. It has ``len(core_angles_deg)``
outer cores at ``core_offset_um`` from its axis (optionally a centre core) and gratings at fixed distances from
its distal end (:attr:`FibreLayout.grating_tip_distance_mm`, measured **from the tip backwards**).

Conventions (shared with ``fbg_shape``, which inverts this model):

- **Fibre frame** ``F = [f1 f2 t]`` (columns): ``t`` the wire's tangent; ``(f1, f2)`` the fibre's cross-section
  axes. ``SensorConfig.twist_coupling`` says how the fibre turns relative to the wire: 1 = bonded (``F`` is the
  wire's material frame ``[m1 m2 t]``), 0 = free to turn in its lumen (torsion-free: ``F`` is the wire's
  parallel-transport (Bishop) frame, anchored to the material frame in the straight introducer), in between:
  it follows that fraction of the wire's material twist.
- **Darboux vector** ``omega`` (body components in ``F``): ``dF/ds = F [omega]x``. The **curvature vector**
  ``dt/ds = kappa1 f1 + kappa2 f2`` has ``kappa1 = omega2``, ``kappa2 = -omega1`` (for a bonded fibre exactly
  the simulator's ``curvature_per_mm``, whose pre-curved tip bends towards +m1); ``omega3`` is the fibre's
  twist rate.
- **Core angle** ``theta_k`` from f1 towards f2. Helically spun outer cores (``spin_rad_per_mm`` > 0) sit at
  ``theta_k(d) = theta_k0 - spin * d`` at tip distance ``d`` (they wind at +spin rad/mm going towards the tip).
- **Strain** of outer core k (the length change of the core line: exact for bending, ``(1 - r kappa_theta)`` per
  unit length, and to first order in ``r omega3`` for the helix; the test checks it against the core's length)::

      eps_k = eps_axial - r (kappa1 cos theta_k + kappa2 sin theta_k) + r^2 spin omega3

  (a core on the inside of a bend, towards the centre of curvature, is compressed); the centre core reads
  ``eps_axial``. Axial strain and temperature are common to all cores of a grating.
- **Bragg shift** ``dlambda = lambda_B [(1 - p_e) eps + (alpha + xi) dT]`` (pm), plus the interrogator's
  white noise (``noise_pm``, a seeded ``numpy.random.Generator``) and a slow temperature drift
  (Ornstein-Uhlenbeck, common to all gratings) on top of a body-vs-room temperature step at the insertion point.

How the discrete rod becomes the continuous curve the fibre samples: the simulator's wire is a polyline whose
edges carry frames; the fibre frame at each edge middle is taken exactly, and between two edge middles (the
Voronoi cell of node i, ``[(s[i-1]+s[i])/2, (s[i]+s[i+1])/2]`` in rest arc length) the frame turns at the constant
body rate ``omega_i = log(F[i-1]^T F[i]) / cell_length``. Integrating that curve reproduces the edge frames
exactly at the edge middles (the tip's last half edge is straight, as in the simulator) and its positions stay
within the discretisation floor of the node polyline (``fbg_shape`` evaluation reports it). This is DER's own
reading of its curvature, an integrated quantity spread over the Voronoi cell. Edges behind the reference lie
in the straight introducer and take its frame. A grating of length ``grating_length_mm`` reads the mean of
``omega`` over its length (exact for the piecewise-constant field).

The known proximal pose (what a real system gets from the registered introducer and the insertion and rotation
encoders): the frame and middle of the last wire edge still inside the introducer (edge ``first_free_node - 1``).

Units: mm, rad, K, pm, strain (dimensionless). Shapes: G gratings, C cores (outer cores in ``core_angles_deg``
order, then the centre core if present).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from guidewire_sim.core.physics.wire import GuidewireConfig

log = logging.getLogger(__name__)

#: silica fibre defaults: effective photo-elastic coefficient, thermal expansion and thermo-optic coefficients
#: (1.2 pm per microstrain and ~11 pm/K at 1550 nm)
SILICA_PHOTOELASTIC = 0.22
SILICA_EXPANSION_PER_K = 0.55e-6
SILICA_THERMO_OPTIC_PER_K = 6.7e-6


@dataclass(frozen=True)
class FibreLayout:
    """Geometry and optics of the multi-core fibre and where its gratings are.

    ``grating_tip_distance_mm``: strictly increasing distances of the grating centres from the fibre's distal end
    (the fibre ends at the wire's tip), i.e. listed from the tip backwards. Use :meth:`graded` for the usual
    dense-distal, sparse-proximal array."""

    grating_tip_distance_mm: tuple[float, ...]
    core_angles_deg: tuple[float, ...] = (0.0, 120.0, 240.0)
    core_offset_um: float = 35.0
    centre_core: bool = True
    spin_rad_per_mm: float = 0.0
    grating_length_mm: float = 1.0
    bragg_wavelength_nm: float = 1550.0
    photoelastic_coefficient: float = SILICA_PHOTOELASTIC
    thermal_expansion_per_k: float = SILICA_EXPANSION_PER_K
    thermo_optic_per_k: float = SILICA_THERMO_OPTIC_PER_K

    def __post_init__(self) -> None:
        d = np.asarray(self.grating_tip_distance_mm, float)
        if d.ndim != 1 or len(d) < 2:
            raise ValueError('FibreLayout.grating_tip_distance_mm needs at least 2 gratings')
        if not np.all(np.isfinite(d)) or d[0] < 0 or np.any(np.diff(d) <= 0):
            raise ValueError('FibreLayout.grating_tip_distance_mm must be finite, >= 0 and strictly increasing '
                             '(listed from the tip backwards)')
        a = np.asarray(self.core_angles_deg, float)
        if a.ndim != 1 or len(a) < 3 or not np.all(np.isfinite(a)):
            raise ValueError('FibreLayout needs at least 3 outer cores with finite angles')
        # the outer cores must span the cross-section: the bending fit is singular for collinear cores
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        if np.linalg.matrix_rank(np.column_stack([np.ones_like(c), c, s]), tol=1e-6) < 3:
            raise ValueError('FibreLayout.core_angles_deg: the outer cores cannot resolve a bending direction')
        for name in ('core_offset_um', 'bragg_wavelength_nm'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'FibreLayout.{name} must be finite and > 0, got {v}')
        for name in ('spin_rad_per_mm', 'grating_length_mm', 'thermal_expansion_per_k', 'thermo_optic_per_k'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'FibreLayout.{name} must be finite and >= 0, got {v}')
        if not 0 <= self.photoelastic_coefficient < 1:
            raise ValueError('FibreLayout.photoelastic_coefficient must be in [0, 1)')

    @classmethod
    def graded(cls, distal_spacing_mm: float = 1.0, proximal_spacing_mm: float = 5.0, distal_length_mm: float = 30.0,
               sensed_length_mm: float = 200.0, first_mm: float = 0.5, **kwargs) -> FibreLayout:
        """Gratings every ``distal_spacing_mm`` from ``first_mm`` to ``distal_length_mm`` from the tip, then every
        ``proximal_spacing_mm`` up to ``sensed_length_mm`` (as commercial arrays: dense where the wire turns)."""
        if not (0 < distal_spacing_mm and 0 < proximal_spacing_mm and 0 <= first_mm < distal_length_mm
                <= sensed_length_mm):
            raise ValueError('graded layout: need spacings > 0 and 0 <= first_mm < distal_length_mm <= '
                             'sensed_length_mm')
        distal = np.arange(first_mm, distal_length_mm + 1e-9, distal_spacing_mm)
        proximal = np.arange(distal[-1] + proximal_spacing_mm, sensed_length_mm + 1e-9, proximal_spacing_mm)
        d = np.concatenate([distal, proximal])
        return cls(tuple(float(round(v, 9)) for v in d), **kwargs)

    @property
    def n_gratings(self) -> int:
        return len(self.grating_tip_distance_mm)

    @property
    def n_outer(self) -> int:
        return len(self.core_angles_deg)

    @property
    def n_cores(self) -> int:
        return self.n_outer + int(self.centre_core)

    @property
    def core_offset_mm(self) -> float:
        return self.core_offset_um * 1e-3

    def core_angles_rad(self, tip_distance_mm: np.ndarray) -> np.ndarray:
        """(G, n_outer) angle of each outer core from f1 at the given tip distances (helical spin included)."""
        d = np.asarray(tip_distance_mm, float)
        return np.radians(np.asarray(self.core_angles_deg))[None, :] - self.spin_rad_per_mm * d[:, None]

    @property
    def strain_to_pm(self) -> float:
        """Bragg shift per unit strain, pm: lambda_B (1 - p_e)."""
        return self.bragg_wavelength_nm * 1e3 * (1.0 - self.photoelastic_coefficient)

    @property
    def kelvin_to_pm(self) -> float:
        """Bragg shift per kelvin, pm: lambda_B (alpha + xi)."""
        return self.bragg_wavelength_nm * 1e3 * (self.thermal_expansion_per_k + self.thermo_optic_per_k)


def core_strain(curvature_per_mm: np.ndarray, twist_per_mm: np.ndarray, axial_strain: np.ndarray,
                tip_distance_mm: np.ndarray, layout: FibreLayout) -> np.ndarray:
    """(G, C) mechanical strain of every core (module docstring): curvature (G, 2) in the fibre frame,
    fibre twist rate (G,), axial strain (G,) and tip distance (G,) of each grating."""
    kappa = np.asarray(curvature_per_mm, float)
    theta = layout.core_angles_rad(tip_distance_mm)
    r = layout.core_offset_mm
    outer = (np.asarray(axial_strain, float)[:, None]
             - r * (kappa[:, :1] * np.cos(theta) + kappa[:, 1:] * np.sin(theta))
             + r * r * layout.spin_rad_per_mm * np.asarray(twist_per_mm, float)[:, None])
    if layout.centre_core:
        return np.column_stack([outer, axial_strain])
    return outer


def bragg_shift_pm(strain: np.ndarray, temperature_delta_k: np.ndarray, layout: FibreLayout) -> np.ndarray:
    """(G, C) Bragg wavelength shift pm: lambda_B [(1 - p_e) eps + (alpha + xi) dT], dT (G,) per grating."""
    return layout.strain_to_pm * np.asarray(strain, float) + layout.kelvin_to_pm * np.asarray(
        temperature_delta_k, float)[:, None]


# --------------------------------------------------------------------------- rotations
def rotation_log(rot: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors of rotation matrices (N, 3, 3) (angles below pi)."""
    v = 0.5 * np.stack([rot[:, 2, 1] - rot[:, 1, 2], rot[:, 0, 2] - rot[:, 2, 0], rot[:, 1, 0] - rot[:, 0, 1]], 1)
    s = np.linalg.norm(v, axis=1)
    c = 0.5 * (np.trace(rot, axis1=1, axis2=2) - 1.0)
    ang = np.arctan2(s, c)
    scale = np.where(s > 1e-12, ang / np.maximum(s, 1e-300), 1.0)
    return v * scale[:, None]


@dataclass(frozen=True)
class FibreShape:
    """The continuous fibre curve of one simulator state (module docstring).

    ``cell_bounds_mm`` (n+2,): node i's Voronoi cell is ``[cell_bounds_mm[i], cell_bounds_mm[i+1]]`` (rest arc
    length from the proximal end; inner bounds are the edge middles); ``darboux_per_mm`` (n+1, 3) the constant
    body rate of the fibre frame in each cell; ``frames`` (n, 3, 3) fibre frames per edge (columns f1, f2, t);
    ``reference_*`` the known proximal pose (middle of the last edge inside the introducer, ``reference_edge``)."""

    cell_bounds_mm: np.ndarray
    darboux_per_mm: np.ndarray
    frames: np.ndarray
    reference_arc_length_mm: float
    reference_position_mm: np.ndarray
    reference_frame: np.ndarray
    reference_edge: int

    def darboux_at(self, arc_length_mm: np.ndarray) -> np.ndarray:
        """(M, 3) body Darboux vector at arc lengths (M,) (the value of the cell each lies in)."""
        s = np.asarray(arc_length_mm, float)
        idx = np.clip(np.searchsorted(self.cell_bounds_mm, s, side='right') - 1, 0, len(self.darboux_per_mm) - 1)
        return self.darboux_per_mm[idx]

    def window_average(self, centres_mm: np.ndarray, length_mm: float) -> np.ndarray:
        """(G, 3) mean body Darboux vector over windows ``[c - L/2, c + L/2]`` (clipped to the wire), exact for
        the piecewise-constant field; point values when L = 0."""
        return piecewise_constant_average(self.cell_bounds_mm, self.darboux_per_mm, centres_mm, length_mm)


def fibre_frames(state, twist_coupling: float, vor_mm: np.ndarray) -> np.ndarray:
    """(n, 3, 3) fibre frames per edge of a simulator :class:`WireState`: the material frames turned back about
    the tangent by ``(1 - twist_coupling)`` times the material twist accumulated from the reference edge
    (``first_free_node - 1``); ``vor_mm`` (n+1,) the rod's Voronoi lengths (the twist is integrated over them)."""
    frames = state.frames
    n = frames.shape[0]
    ref = state.first_free_node - 1
    mtw = np.asarray(state.twist_per_mm) * vor_mm            # material twist integrated at each node (rad)
    alpha = np.zeros(n)
    # alpha[j] = sum of mtw over the nodes between the reference edge and edge j (node j joins edges j-1, j)
    alpha[ref + 1:] = np.cumsum(mtw[ref + 1:n])
    if ref > 0:
        alpha[:ref] = -np.cumsum(mtw[ref:0:-1])[::-1]
    delta = (1.0 - twist_coupling) * alpha
    c, s = np.cos(delta)[:, None], np.sin(delta)[:, None]
    m1, m2, t = frames[:, :, 0], frames[:, :, 1], frames[:, :, 2]
    return np.stack([c * m1 - s * m2, s * m1 + c * m2, t], axis=2)


def fibre_shape(state, twist_coupling: float, vor_mm: np.ndarray) -> FibreShape:
    """The continuous fibre curve (:class:`FibreShape`) of a simulator state: in the Voronoi cell of interior node
    i the constant body rate that turns edge frame i-1 into edge frame i, ``log(F[i-1]^T F[i]) / cell length``
    (DER's curvature is an integrated quantity over that cell); 0 in the end cells (the introducer, and the
    tip's last half edge, which is straight in the simulator)."""
    s = np.asarray(state.arc_length_mm, float)
    ref = state.first_free_node - 1
    frames = fibre_frames(state, twist_coupling, vor_mm)
    # the introducer is straight and holds the wire at the commanded rotation: every edge behind the reference
    # has its frame (WireState only refreshes the frames from the reference edge on; deeper ones can be stale)
    frames[:ref] = frames[ref]
    n = frames.shape[0]
    bounds = np.concatenate([[s[0]], 0.5 * (s[:-1] + s[1:]), [s[-1]]])
    omega = np.zeros((n + 1, 3))
    rel = np.einsum('nji,njk->nik', frames[ref:-1], frames[ref + 1:])   # F[i-1]^T F[i], i = ref+1..n-1
    omega[ref + 1:n] = rotation_log(rel) / np.diff(bounds)[ref + 1:n, None]
    x = np.asarray(state.positions_mm, float)
    return FibreShape(bounds, omega, frames, float(0.5 * (s[ref] + s[ref + 1])), 0.5 * (x[ref] + x[ref + 1]),
                      frames[ref].copy(), ref)


def piecewise_constant_average(bounds: np.ndarray, values: np.ndarray, centres: np.ndarray,
                               length_mm: float) -> np.ndarray:
    """Mean over ``[c - L/2, c + L/2]`` (clipped) of a piecewise-constant field: ``values`` (M, k) on the cells
    ``[bounds[i], bounds[i+1]]`` (M+1 bounds); point values when L = 0."""
    values = np.asarray(values, float)
    centres = np.asarray(centres, float)
    idx = np.clip(np.searchsorted(bounds, centres, side='right') - 1, 0, len(values) - 1)
    if length_mm <= 0.0:
        return values[idx]
    cum = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(values * np.diff(bounds)[:, None], 0)])
    lo = np.clip(centres - 0.5 * length_mm, bounds[0], bounds[-1])
    hi = np.clip(centres + 0.5 * length_mm, bounds[0], bounds[-1])
    width = hi - lo
    out = np.empty((len(centres), values.shape[1]))
    for k in range(values.shape[1]):
        out[:, k] = np.interp(hi, bounds, cum[:, k]) - np.interp(lo, bounds, cum[:, k])
    return np.where((width > 1e-9)[:, None], out / np.maximum(width, 1e-12)[:, None], values[idx])


# --------------------------------------------------------------------------- the sensor
@dataclass(frozen=True)
class SensorConfig:
    """Mounting, environment and interrogator of the simulated FBG fibre."""

    noise_pm: float = 1.0                   # interrogator white noise, standard deviation per reading
    twist_coupling: float = 0.0             # fraction of the wire's twist the fibre follows (module docstring)
    body_temperature_delta_k: float = 15.0  # gratings inside the body vs the calibration temperature
    temperature_transition_mm: float = 5.0  # width of the temperature step at the insertion point
    drift_std_k: float = 0.5                # stationary std of the slow, common temperature drift
    drift_time_constant_s: float = 60.0
    axial_strain: bool = True               # the wire's stretch / compression strains all cores alike
    seed: int | None = 0

    def __post_init__(self) -> None:
        for name in ('noise_pm', 'temperature_transition_mm', 'drift_std_k'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'SensorConfig.{name} must be finite and >= 0, got {v}')
        if not (math.isfinite(self.drift_time_constant_s) and self.drift_time_constant_s > 0):
            raise ValueError('SensorConfig.drift_time_constant_s must be finite and > 0')
        if not math.isfinite(self.body_temperature_delta_k):
            raise ValueError('SensorConfig.body_temperature_delta_k must be finite')
        if not 0.0 <= self.twist_coupling <= 1.0:
            raise ValueError('SensorConfig.twist_coupling must be in [0, 1]')


@dataclass(frozen=True)
class FbgSample:
    """One interrogator sample (what ``fbg/strain`` carries, plus the truth for evaluation).

    Grating arrays are ordered by increasing wire arc length (proximal first, the reverse of the layout's
    tip-distance order). ``wavelength_shift_pm`` (G, C) is the measurement; ``strain`` (G, C) the noise-free
    mechanical strain, ``temperature_delta_k`` (G,), ``curvature_per_mm`` (G, 2) and ``twist_per_mm`` (G,) the true
    grating-averaged values in the fibre frame."""

    time_s: float
    arc_length_mm: np.ndarray
    tip_distance_mm: np.ndarray
    wavelength_shift_pm: np.ndarray
    strain: np.ndarray
    temperature_delta_k: np.ndarray
    curvature_per_mm: np.ndarray
    twist_per_mm: np.ndarray
    tip_arc_length_mm: float
    reference_arc_length_mm: float
    reference_position_mm: np.ndarray
    reference_frame: np.ndarray

    def stamped_array(self) -> np.ndarray:
        """(G, 1 + C) float32 rows ``[arc_length_mm, shift_pm of each core]`` (the ``fbg/strain`` payload)."""
        return np.column_stack([self.arc_length_mm, self.wavelength_shift_pm]).astype(np.float32)


class FbgSensor:
    """The simulated fibre in one wire: ``measure(state)`` turns a simulator :class:`WireState` into an
    :class:`FbgSample`. Stateful only through the seeded noise generator and the temperature drift."""

    def __init__(self, layout: FibreLayout, wire: GuidewireConfig, config: SensorConfig = SensorConfig()) -> None:
        self.layout = layout
        self.config = config
        disc = wire.discretize()
        self._s = disc.s.copy()
        self._lbar = disc.lbar.copy()
        self._vor = disc.vor.copy()
        d = np.asarray(layout.grating_tip_distance_mm, float)[::-1]
        if d[0] > self._s[-1] - self._s[0]:
            raise ValueError(f'grating at {d[0]:g} mm from the tip lies beyond the wire ({self._s[-1]:g} mm)')
        self.tip_distance_mm = d
        self.arc_length_mm = self._s[-1] - d
        self.reset(config.seed)

    def reset(self, seed: int | None = None) -> None:
        """New noise stream; the drift restarts from its stationary distribution."""
        self.rng = np.random.default_rng(seed)
        self._drift_k = float(self.rng.normal(0.0, self.config.drift_std_k)) if self.config.drift_std_k else 0.0
        self._last_time_s: float | None = None

    def shape(self, state) -> FibreShape:
        """The continuous fibre curve the gratings sample (also the evaluation's truth)."""
        self._check(state)
        return fibre_shape(state, self.config.twist_coupling, self._vor)

    def _check(self, state) -> None:
        s = np.asarray(state.arc_length_mm)
        if s.shape != self._s.shape or not np.allclose(s, self._s):
            raise ValueError(f'state has {len(s)} nodes / arc lengths unlike the sensor\'s wire ({len(self._s)})')

    def _drift(self, time_s: float) -> float:
        cfg = self.config
        if self._last_time_s is not None and cfg.drift_std_k > 0:
            dt = max(0.0, time_s - self._last_time_s)
            a = math.exp(-dt / cfg.drift_time_constant_s)
            self._drift_k = a * self._drift_k + cfg.drift_std_k * math.sqrt(1 - a * a) * float(self.rng.normal())
        self._last_time_s = time_s
        return self._drift_k

    def measure(self, state) -> FbgSample:
        """One sample of every grating of the fibre for a simulator state."""
        cfg, lay = self.config, self.layout
        shp = self.shape(state)
        s = self.arc_length_mm
        omega = shp.window_average(s, lay.grating_length_mm)
        kappa = np.column_stack([omega[:, 1], -omega[:, 0]])
        twist = omega[:, 2]
        if cfg.axial_strain:
            x = np.asarray(state.positions_mm, float)
            edge_strain = np.linalg.norm(np.diff(x, axis=0), axis=1) / self._lbar - 1.0
            axial = piecewise_constant_average(self._s, edge_strain[:, None], s, lay.grating_length_mm)[:, 0]
        else:
            axial = np.zeros(len(s))
        strain = core_strain(kappa, twist, axial, self.tip_distance_mm, lay)
        s_ins = self._s[-1] - state.insertion_mm
        w = max(cfg.temperature_transition_mm, 1e-9)
        body = 0.5 * (1.0 + np.tanh((s - s_ins) / w))
        temp = cfg.body_temperature_delta_k * body + self._drift(float(state.time_s))
        shift = bragg_shift_pm(strain, temp, lay)
        if cfg.noise_pm > 0:
            shift = shift + self.rng.normal(0.0, cfg.noise_pm, shift.shape)
        return FbgSample(float(state.time_s), s.copy(), self.tip_distance_mm.copy(), shift, strain, temp, kappa,
                         twist, float(self._s[-1]), shp.reference_arc_length_mm, shp.reference_position_mm.copy(),
                         shp.reference_frame.copy())
