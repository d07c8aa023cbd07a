"""Shape sensors one can buy, as configurations of the multi-core fibre model of :mod:`.fbg`.

Two sensor families, each a frozen config with a ``name`` (the ``--sensor`` / node-parameter selector):

- :class:`FbgArrayConfig` (``'fbg-array'``): a multi-core fibre with draw-tower gratings (DTG) written in every
  core at the same positions, read by a wavelength-division (WDM) interrogator. Defaults: the 7-core geometry
  of the commercial shape-sensing multi-core fibre (six outer cores at 60 deg and a centre core, 35 um core
  pitch: Fibercore SM-7C1500 class fibre, used in FBGS multi-core DTG arrays), 4 mm gratings every 5 mm over
  the distal 150 mm (1 mm gaps; the first from 0.5 to 4.5 mm from the tip) and every 10 mm beyond, to 250 mm
  from the tip; 1 pm interrogator noise (FBGS FBG-Scan /
  Luna si155-class interrogators: ~1 pm repeatability, typical published figure) at up to 1 kHz.
- :class:`OfdrConfig` (``'ofdr'``): distributed Rayleigh-backscatter sensing by optical frequency-domain
  reflectometry (Luna ODiSI 6000 class): contiguous gauges every ``gauge_pitch_mm`` (0.65 mm, the
  high-definition gauge pitch; 1.3 and 2.6 mm are the other options), strain noise ``noise_ue`` per gauge and
  core (2 microstrain: the ODiSI strain repeatability is +-1 to +-5 microstrain depending on gauge and rate,
  typical published figure), a measurement rate of 62.5 Hz (the ODiSI rates go up to 250 Hz on short sensors;
  62.5 Hz is the pessimistic end, typical published figure) and a sensing length of 250 mm of the wire; the
  distal 1 mm is the fibre's termination (no gauge). The
  fibre is a 4-core shape-sensing fibre (three outer cores at 120 deg, 35 um off the axis, a centre core).
  The interrogator reports a spectral shift per gauge; it is carried as the equivalent wavelength shift at
  1550 nm (``dlambda / lambda = -dnu / nu``), so both sensors feed the same reconstruction
  (:attr:`~.fbg.FbgSample.wavelength_shift_pm`; ``strain_ue`` = shift / (lambda_B (1 - p_e))).

Both keep the environment of :class:`.fbg.SensorConfig`: the +15 K body temperature step at the insertion
point, the slow common drift and the wire's axial strain, all common to the cores of a grating or gauge (the
reconstruction removes them as the common mode). A sensor slower than the caller holds its last sample
(sample-and-hold at ``update_rate_hz``).

Units: mm, pm, microstrain (ue), Hz. ``make_sensor(config, wire, seed)`` builds the sensor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from guidewire_sim.core.physics.wire import GuidewireConfig

from .fbg import FbgSample, FbgSensor, FibreLayout, SensorConfig

#: selectors of :func:`sensor_config` (``legacy-dense`` is the 1 mm / 150 mm design of the first evaluation,
#: ~600 gratings: no array on the market offers it in a 0.36 mm wire; kept for comparison)
SENSORS = ('fbg-array', 'ofdr', 'legacy-dense')
#: a sample is held while the time since the last update is below the sensor period minus this (s)
HOLD_TIME_TOL_S = 1e-9
SEVEN_CORE_ANGLES_DEG = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
FOUR_CORE_ANGLES_DEG = (0.0, 120.0, 240.0)


def _check_positive(obj, names) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f'{type(obj).__name__}.{name} must be finite and > 0, got {v!r}')


def _check_nonneg(obj, names) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f'{type(obj).__name__}.{name} must be finite and >= 0, got {v!r}')


@dataclass(frozen=True)
class FbgArrayConfig:
    """A multi-core FBG array (module docstring): gratings every ``spacing_mm`` from ``first_mm`` (centre, from
    the tip) to ``dense_length_mm``, then every ``proximal_spacing_mm`` to ``sensed_length_mm``."""

    name: str = 'fbg-array'
    spacing_mm: float = 5.0
    dense_length_mm: float = 150.0
    proximal_spacing_mm: float = 10.0
    sensed_length_mm: float = 250.0
    first_mm: float = 2.5               # the distal grating spans 0.5-4.5 mm from the tip (0.5 mm termination)
    grating_length_mm: float = 4.0
    core_angles_deg: tuple[float, ...] = SEVEN_CORE_ANGLES_DEG
    core_offset_um: float = 35.0
    centre_core: bool = True
    noise_pm: float = 1.0
    update_rate_hz: float = 1000.0
    twist_coupling: float = 0.0     # the fibre is free to turn in a lumen of the wire (fbg.SensorConfig)

    def __post_init__(self) -> None:
        if self.name not in ('fbg-array', 'legacy-dense'):
            raise ValueError(f"FbgArrayConfig.name must be 'fbg-array' or 'legacy-dense', got {self.name!r}")
        _check_positive(self, ('spacing_mm', 'dense_length_mm', 'proximal_spacing_mm', 'sensed_length_mm',
                               'core_offset_um', 'update_rate_hz'))
        _check_nonneg(self, ('first_mm', 'grating_length_mm', 'noise_pm'))
        if not self.first_mm < self.dense_length_mm <= self.sensed_length_mm:
            raise ValueError('FbgArrayConfig: need first_mm < dense_length_mm <= sensed_length_mm')
        if self.grating_length_mm > self.spacing_mm:
            raise ValueError('FbgArrayConfig: gratings longer than their spacing overlap')
        if not 0.0 <= self.twist_coupling <= 1.0:
            raise ValueError('FbgArrayConfig.twist_coupling must be in [0, 1]')

    def layout(self) -> FibreLayout:
        return FibreLayout.graded(self.spacing_mm, self.proximal_spacing_mm, self.dense_length_mm,
                                  self.sensed_length_mm, self.first_mm, core_angles_deg=tuple(self.core_angles_deg),
                                  core_offset_um=self.core_offset_um, centre_core=self.centre_core,
                                  grating_length_mm=self.grating_length_mm)

    def sensor_config(self, seed: int | None = 0) -> SensorConfig:
        return SensorConfig(noise_pm=self.noise_pm, twist_coupling=self.twist_coupling, seed=seed)

    @property
    def noise_ue(self) -> float:
        """The interrogator noise as strain per core reading (microstrain)."""
        return self.noise_pm / self.layout().strain_to_pm * 1e6


@dataclass(frozen=True)
class OfdrConfig:
    """Distributed OFDR sensing (module docstring): contiguous gauges of ``gauge_pitch_mm`` from the tip over
    ``sensing_length_mm``; ``noise_ue`` white strain noise per gauge and core; ``update_rate_hz``."""

    name: str = 'ofdr'
    gauge_pitch_mm: float = 0.65
    sensing_length_mm: float = 250.0
    #: the fibre's distal end is its termination (angle-cleaved / index-matched end, no usable backscatter):
    #: the first gauge starts this far from the tip
    end_dead_zone_mm: float = 1.0
    noise_ue: float = 2.0
    update_rate_hz: float = 62.5
    core_angles_deg: tuple[float, ...] = FOUR_CORE_ANGLES_DEG
    core_offset_um: float = 35.0
    centre_core: bool = True
    twist_coupling: float = 0.0

    def __post_init__(self) -> None:
        if self.name != 'ofdr':
            raise ValueError(f"OfdrConfig.name must be 'ofdr', got {self.name!r}")
        _check_positive(self, ('gauge_pitch_mm', 'sensing_length_mm', 'core_offset_um', 'update_rate_hz'))
        _check_nonneg(self, ('noise_ue', 'end_dead_zone_mm'))
        if self.sensing_length_mm < self.end_dead_zone_mm + 2 * self.gauge_pitch_mm:
            raise ValueError('OfdrConfig: the sensing length must hold at least 2 gauges')
        if not 0.0 <= self.twist_coupling <= 1.0:
            raise ValueError('OfdrConfig.twist_coupling must be in [0, 1]')

    def layout(self) -> FibreLayout:
        """Gauge centres at dead zone + (k + 1/2) pitch from the tip, each averaging over its pitch (contiguous
        gauges)."""
        p = self.gauge_pitch_mm
        d = np.arange(self.end_dead_zone_mm + 0.5 * p, self.sensing_length_mm - 0.5 * p + 1e-9, p)
        return FibreLayout(tuple(float(round(v, 9)) for v in d), core_angles_deg=tuple(self.core_angles_deg),
                           core_offset_um=self.core_offset_um, centre_core=self.centre_core, grating_length_mm=p)

    @property
    def noise_pm(self) -> float:
        """The strain noise as the equivalent wavelength shift at 1550 nm (pm)."""
        return self.noise_ue * 1e-6 * FibreLayout((0.0, 1.0)).strain_to_pm

    def sensor_config(self, seed: int | None = 0) -> SensorConfig:
        return SensorConfig(noise_pm=self.noise_pm, twist_coupling=self.twist_coupling, seed=seed)


SensorModel = FbgArrayConfig | OfdrConfig
#: ``fbg_array_at``: gratings keep at least this gap between them, and this margin from the fibre's end (mm)
GRATING_GAP_MM = 1.0
END_MARGIN_MM = 0.5


def fbg_array_at(spacing_mm: float, **overrides) -> FbgArrayConfig:
    """The fbg-array preset at another grating spacing: gratings as long as the preset's but leaving a
    :data:`GRATING_GAP_MM` gap (1 mm at 2 mm spacing, 4 mm from 5 mm on), the first :data:`END_MARGIN_MM` from the
    tip; the sparse part beyond the dense one no denser than the dense part."""
    base = FbgArrayConfig()
    length = min(base.grating_length_mm, spacing_mm - GRATING_GAP_MM)
    if not length > 0:
        raise ValueError(f'fbg-array: a {spacing_mm:g} mm spacing leaves no room for a grating and a '
                         f'{GRATING_GAP_MM:g} mm gap')
    kw = dict(spacing_mm=spacing_mm, grating_length_mm=length, first_mm=END_MARGIN_MM + 0.5 * length,
              proximal_spacing_mm=max(base.proximal_spacing_mm, spacing_mm))
    return FbgArrayConfig(**{**kw, **overrides})


def sensor_config(name: str, **overrides) -> SensorModel:
    """The preset of a sensor by ``name`` (:data:`SENSORS`), with fields overridden (``spacing_mm=10``)."""
    if name == 'fbg-array':
        return FbgArrayConfig(**overrides)
    if name == 'ofdr':
        return OfdrConfig(**overrides)
    if name == 'legacy-dense':
        base = dict(name='legacy-dense', spacing_mm=1.0, first_mm=1.0, grating_length_mm=1.0,
                    core_angles_deg=FOUR_CORE_ANGLES_DEG, update_rate_hz=1000.0)
        return FbgArrayConfig(**{**base, **overrides})
    raise ValueError(f'unknown sensor {name!r}; choose from {SENSORS}')


class ShapeSensor:
    """A sensor of a :data:`SensorModel` in one wire: :meth:`measure` gives an :class:`~.fbg.FbgSample` (held
    between updates when the sensor is slower than the caller). ``layout``, ``config`` (the model) and
    :meth:`shape` (the fibre curve it samples) as :class:`~.fbg.FbgSensor`."""

    def __init__(self, model: SensorModel, wire: GuidewireConfig, seed: int | None = 0) -> None:
        self.model = model
        self.fibre = FbgSensor(model.layout(), wire, model.sensor_config(seed))
        self.layout = self.fibre.layout
        self.config = self.fibre.config
        self._period_s = 1.0 / model.update_rate_hz
        self._last: FbgSample | None = None

    def reset(self, seed: int | None = None) -> None:
        self.fibre.reset(seed)
        self._last = None

    def shape(self, state):
        return self.fibre.shape(state)

    def measure(self, state) -> FbgSample:
        """The sample of the most recent update at or before ``state.time_s`` (a new one once a sensor period
        has passed since the last; a time going backwards starts over)."""
        t = float(state.time_s)
        last = self._last
        if last is not None and 0.0 <= t - last.time_s < self._period_s - HOLD_TIME_TOL_S:
            return last
        self._last = self.fibre.measure(state)
        return self._last

    @property
    def tip_distance_mm(self) -> np.ndarray:
        return self.fibre.tip_distance_mm


def make_sensor(model: SensorModel | str, wire: GuidewireConfig, seed: int | None = 0) -> ShapeSensor:
    """A :class:`ShapeSensor` from a config or a preset name."""
    if isinstance(model, str):
        model = sensor_config(model)
    return ShapeSensor(model, wire, seed)


def with_noise(model: SensorModel, noise: float) -> SensorModel:
    """The model at another noise level: pm for an FBG array, microstrain for OFDR."""
    return replace(model, noise_ue=noise) if isinstance(model, OfdrConfig) else replace(model, noise_pm=noise)


def strain_ue(sample: FbgSample, layout: FibreLayout) -> np.ndarray:
    """(G, C) the interrogator's strain reading in microstrain (temperature and axial strain included):
    what an OFDR instrument reports, from the sample's wavelength-equivalent shift."""
    return np.asarray(sample.wavelength_shift_pm) / layout.strain_to_pm * 1e6
