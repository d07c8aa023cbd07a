"""Where the controller's wire shape comes from: the simulator's truth, or the FBG fibre as a real system reads it.

A shape source maps the simulator's :class:`~guidewire_sim.core.physics.simulator.WireState` to the polyline (K, 3),
proximal -> distal, that :class:`~nav_policy.core.observation.ObservationBuilder` consumes. ``FbgShapeSource``
goes through the whole sensing chain of issue 6: simulated Bragg shifts of a multi-core fibre (noise, drift) ->
``fbg_shape`` reconstruction from the fibre's known proximal pose -> positions along the distal wire. The sensor
(FBG array, distributed OFDR) and the reconstruction are chosen per source (issue 41).
"""
from __future__ import annotations

import numpy as np

#: the wire shape the controller sees: this much of the distal wire (what an FBG fibre senses)
SENSED_LENGTH_MM = 30.0


def distal_part(positions_mm: np.ndarray, arc_mm: np.ndarray, length_mm: float) -> np.ndarray:
    """The points of a polyline (K, 3) that cover its distal ``length_mm`` (the one point before it included),
    given its arc lengths ``arc_mm`` (K,)."""
    first = int(np.searchsorted(arc_mm, arc_mm[-1] - length_mm))
    return positions_mm[max(first - 1, 0):]


def wire_shape(state, sensed_length_mm: float = SENSED_LENGTH_MM) -> np.ndarray:
    """The distal ``sensed_length_mm`` of the simulated wire (K, 3), proximal -> distal (simulator truth)."""
    return distal_part(state.positions_mm, state.arc_length_mm, sensed_length_mm)


class TrueShapeSource:
    """The simulator's node polyline (what the paper's simulation gives its controller)."""

    name = 'truth'

    def __init__(self, sensed_length_mm: float = SENSED_LENGTH_MM) -> None:
        self.sensed_length_mm = sensed_length_mm

    def reset(self, seed: int) -> None:
        return None

    def __call__(self, state) -> np.ndarray:
        return wire_shape(state, self.sensed_length_mm)


#: sensor presets of ``guidewire_sim.core.sensors.models`` and ``fbg_shape`` reconstruction methods
FBG_SENSORS = ('legacy-dense', 'fbg-array', 'ofdr')
FBG_RECONSTRUCTIONS = ('interpolation', 'mechanics')
#: without a choice: the 1 mm / 150 mm 4-core design the FBG shape source was first evaluated with
DEFAULT_SENSOR = 'legacy-dense'
DEFAULT_RECONSTRUCTION = 'interpolation'


class FbgShapeSource:
    """The reconstructed FBG shape, resampled every ``step_mm`` over the distal ``sensed_length_mm``. Where the
    reconstructed span (reference pose at the introducer -> tip) is shorter, the introducer's straight line
    before the reference pose completes it (the wire lies on it there).

    ``sensor``: a preset of ``guidewire_sim.core.sensors.models`` (:data:`FBG_SENSORS`); ``noise_pm`` sets an FBG
    array's interrogator noise (an OFDR sensor keeps its datasheet noise in microstrain). ``reconstruction``: the
    ``fbg_shape`` method (:data:`FBG_RECONSTRUCTIONS`)."""

    name = 'fbg'

    def __init__(self, wire, noise_pm: float = 1.0, sensed_length_mm: float = SENSED_LENGTH_MM,
                 step_mm: float = 0.5, sensor: str = DEFAULT_SENSOR,
                 reconstruction: str = DEFAULT_RECONSTRUCTION) -> None:
        from fbg_shape.core.fibre import FibreCalibration
        from fbg_shape.core.mechanics import WireMechanics
        from fbg_shape.core.reconstruct import ReconstructionConfig
        from guidewire_sim.core.sensors.models import ShapeSensor, sensor_config
        if sensor not in FBG_SENSORS:
            raise ValueError(f'unknown FBG sensor {sensor!r}; choose from {FBG_SENSORS}')
        if reconstruction not in FBG_RECONSTRUCTIONS:
            raise ValueError(f'unknown FBG reconstruction {reconstruction!r}; choose from {FBG_RECONSTRUCTIONS}')
        method = reconstruction
        self.model = sensor_config(sensor) if sensor == 'ofdr' else sensor_config(sensor, noise_pm=noise_pm)
        self.config = (ReconstructionConfig(method=method, wire=WireMechanics.from_wire(wire))
                       if method != 'interpolation' else ReconstructionConfig(method=method))
        self.wire = wire
        self.sensed_length_mm, self.step_mm = sensed_length_mm, step_mm
        self._sensor_cls = ShapeSensor
        self.sensor = ShapeSensor(self.model, wire, 0)
        self.calibration = FibreCalibration.from_layout(self.sensor.layout)

    def reset(self, seed: int) -> None:
        self.sensor = self._sensor_cls(self.model, self.wire, int(seed))

    def __call__(self, state) -> np.ndarray:
        from fbg_shape.core.reconstruct import ReferencePose, reconstruct_shape
        meas = self.sensor.measure(state)
        ref = ReferencePose(meas.reference_arc_length_mm, meas.reference_position_mm, meas.reference_frame)
        est = reconstruct_shape(meas.wavelength_shift_pm, meas.arc_length_mm, self.calibration, ref,
                                meas.tip_arc_length_mm, self.config)
        s0, s1 = float(est.arc_length_mm[0]), float(est.arc_length_mm[-1])
        start = max(s0, s1 - self.sensed_length_mm)
        n = max(2, int(np.ceil((s1 - start) / self.step_mm)) + 1)
        pts = est.position_at(np.linspace(start, s1, n))
        missing = self.sensed_length_mm - (s1 - start)
        if missing > 1e-9:
            t_ref = est.frames[0][:, 2]
            back = np.arange(np.ceil(missing / self.step_mm), 0, -1) * self.step_mm
            pts = np.concatenate([est.positions_mm[0] - back[:, None] * t_ref, pts])
        return pts
