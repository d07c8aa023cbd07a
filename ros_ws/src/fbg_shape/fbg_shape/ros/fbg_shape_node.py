"""``fbg_shape_node``: FBG shape sensing on the graph, the real-system side (it never imports the simulator).

For every ``fbg/strain`` sample it reconstructs the wire from the introducer to the tip
(:class:`~fbg_shape.core.stream.StrainToShape`: per-grating curvature fit, Darboux interpolation and integration
from the fibre's known proximal pose) and publishes it on ``guidewire/tip_shape``, stamped like the sample. The
proximal pose comes from ``guidewire/introducer_pose`` and the arc length there from the ``insertion`` joint of
``/joint_states``; the newest of each at or before the sample's stamp is used (a sample older than both by more
than ``max_pose_age`` s of sim time waits for nothing: it is dropped with a throttled warning).

Parameters (read-only after start; the fibre's calibration, as a real interrogator's datasheet gives it):

========================  ===============  ==========================================================
name                      default          meaning
========================  ===============  ==========================================================
``core_angles_deg``       [0, 120, 240]    outer core angles at the tip (from f1 towards f2)
``core_offset_um``        35.0             outer cores' distance from the fibre axis
``centre_core``           true             the last core is a centre core
``spin_rad_per_mm``       0.0              helical spin of the outer cores
``bragg_wavelength_nm``   1550.0
``photoelastic``          0.22             effective photo-elastic coefficient p_e
``grating_length_mm``     1.0
``interpolation``         ``linear``       of the curvature between gratings: ``linear`` | ``cubic``
``reference_depth_mm``    6.0              the fibre's pose is taken this deep inside the introducer
``step_mm``               0.5              spacing of the published shape
``max_pose_age``          0.05             s of sim time a sample may be newer than the pose/joints
========================  ===============  ==========================================================

Topics (QoS :mod:`guidewire_bringup.ros.qos`): subscribes ``fbg/strain`` (``sensor_msgs/PointCloud2``, layout
:mod:`guidewire_bringup.ros.fbg_msgs`), ``guidewire/introducer_pose`` (``geometry_msgs/PoseStamped``) and
``/joint_states``; publishes ``guidewire/tip_shape`` (``nav_msgs/Path``, ``patient``, metres, proximal -> distal,
orientation = the fibre frame f1, f2, t) and ``fbg_shape/diagnostics`` (``diagnostic_msgs/DiagnosticArray``,
``reconstruction_ms`` and ``dropped`` every second of sim time).
"""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node

from guidewire_bringup.ros import conversions as conv
from guidewire_bringup.ros import fbg_msgs, qos
from guidewire_bringup.ros.node_util import descriptor, run_node

THROTTLE_S = 2.0
INTERPOLATIONS = ('linear', 'cubic')


def calibration_from_parameters(p: dict):
    """The :class:`~fbg_shape.core.fibre.FibreCalibration` of the node's parameters."""
    from fbg_shape.core.fibre import FibreCalibration
    angles = tuple(math.radians(float(a)) for a in p['core_angles_deg'])
    strain_to_pm = float(p['bragg_wavelength_nm']) * 1e3 * (1.0 - float(p['photoelastic']))
    return FibreCalibration(angles, float(p['core_offset_um']) * 1e-3, bool(p['centre_core']),
                            float(p['spin_rad_per_mm']), strain_to_pm, float(p['grating_length_mm']))


class FbgShapeNode(Node):
    """The shape-sensing node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fbg_shape_node', **kwargs)
        from fbg_shape.core.reconstruct import ReconstructionConfig
        from fbg_shape.core.stream import StrainToShape, StreamConfig
        S, D, B = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_BOOL
        self.declare_parameter('core_angles_deg', [0.0, 120.0, 240.0], descriptor(
            'outer core angles at the tip (deg)', ParameterType.PARAMETER_DOUBLE_ARRAY))
        self.declare_parameter('core_offset_um', 35.0, descriptor('outer core offset from the axis (um)', D,
                                                                   fp_range=(1.0, 1000.0)))
        self.declare_parameter('centre_core', True, descriptor('the last core is a centre core', B))
        self.declare_parameter('spin_rad_per_mm', 0.0, descriptor('helical spin of the outer cores', D,
                                                                   fp_range=(0.0, 10.0)))
        self.declare_parameter('bragg_wavelength_nm', 1550.0, descriptor('Bragg wavelength', D,
                                                                          fp_range=(400.0, 2000.0)))
        self.declare_parameter('photoelastic', 0.22, descriptor('effective photo-elastic coefficient', D,
                                                                 fp_range=(0.0, 0.99)))
        self.declare_parameter('grating_length_mm', 1.0, descriptor('grating length', D, fp_range=(0.0, 50.0)))
        self.declare_parameter('interpolation', 'linear', descriptor('curvature interpolation between gratings', S,
                                                                     choices=INTERPOLATIONS))
        self.declare_parameter('reference_depth_mm', 6.0, descriptor(
            'depth inside the introducer where the fibre pose is taken', D, fp_range=(0.0, 100.0)))
        self.declare_parameter('step_mm', 0.5, descriptor('spacing of the published shape', D,
                                                           fp_range=(0.05, 10.0)))
        self.declare_parameter('max_pose_age', 0.05, descriptor(
            's of sim time a strain sample may be newer than the newest introducer pose and joint state', D,
            fp_range=(0.0, 10.0)))
        p = {name: self.get_parameter(name).value for name in (
            'core_angles_deg', 'core_offset_um', 'centre_core', 'spin_rad_per_mm', 'bragg_wavelength_nm',
            'photoelastic', 'grating_length_mm', 'interpolation', 'reference_depth_mm', 'step_mm', 'max_pose_age')}
        if p['interpolation'] not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {p['interpolation']!r}")
        self.params = p
        self.core = StrainToShape(calibration_from_parameters(p), StreamConfig(
            ReconstructionConfig(interpolation=p['interpolation']), float(p['reference_depth_mm']),
            float(p['step_mm'])))

        self._pose: tuple[float, np.ndarray, np.ndarray] | None = None     # (stamp, point mm, frame)
        self._insertion: tuple[float, float] | None = None                  # (stamp, mm)
        self.samples = 0
        self.dropped = 0
        self._recon_ms: list[float] = []
        self._last_diag_s = -math.inf
        self.pub_shape = self.create_publisher(conv.Path, 'guidewire/tip_shape', qos.TIP_SHAPE)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'fbg_shape/diagnostics', qos.DIAGNOSTICS)
        self.create_subscription(fbg_msgs.PoseStamped, 'guidewire/introducer_pose', self._on_pose, qos.INTRODUCER)
        self.create_subscription(conv.JointState, '/joint_states', self._on_joints, qos.JOINT_STATES)
        self.create_subscription(fbg_msgs.PointCloud2, 'fbg/strain', self._on_strain, qos.FBG_STRAIN)
        cal = self.core.calibration
        self.get_logger().info(f'fbg_shape_node ready: {cal.n_cores} cores ({cal.n_outer} outer at '
                               f"{p['core_offset_um']} um), {p['interpolation']} interpolation")

    def _drop(self, topic: str, exc: Exception) -> None:
        self.dropped += 1
        self.get_logger().warning(f'dropping a message on {topic}: {exc} ({self.dropped} dropped so far)',
                                  throttle_duration_sec=THROTTLE_S)

    def _on_pose(self, msg) -> None:
        try:
            point, frame = fbg_msgs.parse_introducer(msg)
        except ValueError as exc:
            self._drop('guidewire/introducer_pose', exc)
            return
        self._pose = (conv.to_seconds(msg.header.stamp), point, frame)

    def _on_joints(self, msg) -> None:
        try:
            names = list(msg.name)
            ins = float(msg.position[names.index('insertion')]) / conv.MM
            if not math.isfinite(ins):
                raise ValueError('non-finite insertion')
        except (ValueError, IndexError) as exc:
            self._drop('/joint_states', ValueError(f'no usable insertion joint ({exc})'))
            return
        self._insertion = (conv.to_seconds(msg.header.stamp), ins)

    def _on_strain(self, msg) -> None:
        try:
            tip_distance, shift = fbg_msgs.parse_strain(msg)
        except ValueError as exc:
            self._drop('fbg/strain', exc)
            return
        t_s = conv.to_seconds(msg.header.stamp)
        if self._pose is None or self._insertion is None:
            self.get_logger().info('waiting for guidewire/introducer_pose and /joint_states',
                                   throttle_duration_sec=THROTTLE_S)
            return
        age = t_s - min(self._pose[0], self._insertion[0])
        if age > float(self.params['max_pose_age']):
            self._drop('fbg/strain', ValueError(f'the introducer pose / joints are {age:.3f} s older than the sample'))
            return
        start = time.perf_counter()
        try:
            positions, frames = self.core.shape(tip_distance, shift, self._insertion[1], self._pose[1],
                                                self._pose[2])
        except ValueError as exc:
            self._drop('fbg/strain', exc)
            return
        self._recon_ms.append((time.perf_counter() - start) * 1e3)
        self.pub_shape.publish(conv.shape_path(t_s, positions, frames[:-1]))
        self.samples += 1
        if t_s - self._last_diag_s >= 1.0:
            self._publish_diagnostics(t_s)

    def _publish_diagnostics(self, t_s: float) -> None:
        ms = np.asarray(self._recon_ms or [math.nan])
        values = {'reconstruction_ms_p50': f'{np.median(ms):.3f}', 'reconstruction_ms_max': f'{ms.max():.3f}',
                  'samples': str(self.samples), 'dropped': str(self.dropped)}
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name='fbg_shape: reconstruction',
                                  hardware_id='fbg_shape_node',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.pub_diag.publish(DiagnosticArray(header=conv.header(t_s, ''), status=[status]))
        self._recon_ms.clear()
        self._last_diag_s = t_s


def main(args=None) -> int:
    return run_node(FbgShapeNode, 'fbg_shape_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
