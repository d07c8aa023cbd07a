"""The calibrations of the sensors one can buy, and the reconstruction presets, for a system without the simulator.

``calibration_for(name)`` gives the :class:`~.fibre.FibreCalibration` of a sensor preset: the same fibre as the
simulator's ``guidewire_sim.core.sensors.models`` preset of that name (the test checks they agree; the README
cites the datasheet figures):

- ``fbg-array``: 7-core fibre (six outer cores at 0, 60, ..., 300 deg, 35 um off the axis, a centre core),
  4 mm draw-tower gratings;
- ``ofdr``: 4-core fibre (three outer cores at 0, 120, 240 deg, 35 um, a centre core), distributed Rayleigh
  sensing in 0.65 mm gauges (the interrogator's spectral shift given as the equivalent wavelength shift at
  1550 nm, so the same strain_to_pm);
- ``legacy-dense``: the 4-core fibre with 1 mm gratings of the first evaluation.

The grating or gauge positions (arc lengths) come with every sample (``fbg/strain``), not from here.
``reconstruction_config(method, wire)`` builds the :class:`~.reconstruct.ReconstructionConfig` of a method
(:data:`~.reconstruct.METHODS`) for a wire preset (``mechanics.WIRES``: heart, liver).
"""
from __future__ import annotations

import math

from .fibre import FibreCalibration
from .mechanics import WireMechanics, wire_mechanics
from .reconstruct import METHODS, ReconstructionConfig

#: silica at 1550 nm: lambda_B (1 - p_e) pm per unit strain (the simulator's default optics)
STRAIN_TO_PM = 1550.0e3 * (1.0 - 0.22)
SENSORS = ('fbg-array', 'ofdr', 'legacy-dense')


def _angles(step_deg: float, n: int) -> tuple[float, ...]:
    return tuple(math.radians(step_deg * k) for k in range(n))


CALIBRATIONS = {
    'fbg-array': FibreCalibration(_angles(60.0, 6), 0.035, True, 0.0, STRAIN_TO_PM, 4.0),
    'ofdr': FibreCalibration(_angles(120.0, 3), 0.035, True, 0.0, STRAIN_TO_PM, 0.65),
    'legacy-dense': FibreCalibration(_angles(120.0, 3), 0.035, True, 0.0, STRAIN_TO_PM, 1.0),
}


def calibration_for(name: str) -> FibreCalibration:
    """The fibre calibration of a sensor preset (:data:`SENSORS`)."""
    if name not in CALIBRATIONS:
        raise ValueError(f'unknown sensor {name!r}; choose from {SENSORS}')
    return CALIBRATIONS[name]


def reconstruction_config(method: str = 'mechanics', wire: str | WireMechanics = 'heart',
                          **overrides) -> ReconstructionConfig:
    """The reconstruction of ``method`` (:data:`~.reconstruct.METHODS`); 'mechanics' with the wire preset (or
    :class:`~.mechanics.WireMechanics`) ``wire``; other ``ReconstructionConfig`` fields in ``overrides``."""
    if method not in METHODS:
        raise ValueError(f'unknown reconstruction {method!r}; choose from {METHODS}')
    if method == 'interpolation':
        return ReconstructionConfig(method=method, **overrides)
    mech = wire if isinstance(wire, WireMechanics) else wire_mechanics(wire)
    return ReconstructionConfig(method=method, wire=mech, **overrides)
