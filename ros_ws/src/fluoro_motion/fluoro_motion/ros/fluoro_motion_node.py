"""``fluoro_motion_node``: the motion network on the graph (paper II-B; Table I f).

For every ``fluoro/image`` it predicts the 3D displacement field of the anatomy from that one frame
(:class:`~fluoro_motion.core.frame_update.CenterlineUpdater`, the shipped network by default), moves the
preoperative centerlines by it and publishes them on ``vessels/centerlines``, stamped with the frame's stamp. The
frame's C-arm (``fluoro/camera_info`` + ``fluoro/extrinsics``, matched by stamp; the newest pair is used when
they stop changing) must be the one the network was trained for: any other gets a throttled error and no
prediction (a wrong pose would move the vessels wrongly, silently).

Parameters (read-only after start):

================  ====================  =============================================================
name              default               meaning
================  ====================  =============================================================
``anatomy``       ``liver``             the preoperative tree (``ybif`` | ``heart`` | ``liver`` | JSON)
``seed``          0                     construction seed of the named anatomies
``model``         the shipped network   motion network file (``.pt`` with its provenance)
``threads``       1                     torch threads (the graph shares the machine's cores)
================  ====================  =============================================================

Topics (QoS :mod:`guidewire_common.ros.qos`): subscribes ``fluoro/image``, ``fluoro/camera_info``,
``fluoro/extrinsics``; publishes ``vessels/centerlines`` (``visualization_msgs/MarkerArray``, one ``LINE_STRIP``
per branch, ``id`` = branch id, metres, latched) and ``fluoro_motion/diagnostics``
(``diagnostic_msgs/DiagnosticArray``, one status ``fluoro_motion: frame`` per frame, stamped like the frame,
values ``latency_ms`` (wall time from the frame's arrival to the centerlines' publication), ``inference_ms``,
``frames``, ``dropped``). A malformed message is dropped with a throttled warning; the last centerlines stay.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node

from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fluoro_msgs, qos
from guidewire_common.ros.node_util import descriptor, run_node

THROTTLE_S = 2.0
DIAGNOSTIC_NAME = 'fluoro_motion: frame'


class FluoroMotionNode(Node):
    """The motion-network node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fluoro_motion_node', **kwargs)
        from fluoro_motion.core.model_io import SHIPPED_MODEL
        S, N = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER
        self.declare_parameter('anatomy', 'liver', descriptor(
            'preoperative tree: ybif | heart | liver, or a guidewire-anatomy/1 JSON file', S))
        self.declare_parameter('seed', 0, descriptor('construction seed of the named anatomies', N,
                                                      int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('model', str(SHIPPED_MODEL), descriptor('motion network file (.pt)', S))
        self.declare_parameter('threads', 1, descriptor('torch threads', N, int_range=(1, 64)))
        p = {name: self.get_parameter(name).value for name in ('anatomy', 'seed', 'model', 'threads')}
        self.params = p

        import torch

        from fluoro_motion.core.frame_update import CenterlineUpdater
        from fluoro_motion.core.model_io import MotionPredictor
        from guidewire_sim.core.scenes import build_tree
        torch.set_num_threads(int(p['threads']))
        tree = build_tree(p['anatomy'], int(p['seed']))
        self.updater = CenterlineUpdater(MotionPredictor.load(p['model']), tree)
        self._radii = {b.id: np.asarray(b.radius, float) * np.ones(len(b.points)) for b in tree.branches}
        self._slices = conv.branch_slices(tree)

        self._K = None              # (K, width, height) of the newest camera_info
        self._RT = None             # (R, t) of the newest extrinsics
        self._camera_ok: tuple | None = None
        self.frames = 0
        self.dropped = 0
        self.pub_centerlines = self.create_publisher(conv.MarkerArray, 'vessels/centerlines', qos.CENTERLINES)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'fluoro_motion/diagnostics', qos.DIAGNOSTICS)
        self.create_subscription(fluoro_msgs.CameraInfo, 'fluoro/camera_info', self._on_info, qos.FLUORO)
        self.create_subscription(fluoro_msgs.TransformStamped, 'fluoro/extrinsics', self._on_extrinsics, qos.FLUORO)
        self.create_subscription(fluoro_msgs.Image, 'fluoro/image', self._on_image, qos.FLUORO)
        h, w = self.updater.predictor.image_hw
        self.get_logger().info(f"fluoro_motion_node ready: anatomy={tree.name} ({len(tree.branches)} branches), "
                               f"network input {w}x{h} ({self.updater.predictor.precision}), model {p['model']}")

    def _drop(self, topic: str, exc: Exception) -> None:
        self.dropped += 1
        self.get_logger().warning(f'dropping a message on {topic}: {exc} ({self.dropped} dropped so far)',
                                  throttle_duration_sec=THROTTLE_S)

    def _on_info(self, msg) -> None:
        try:
            self._K = fluoro_msgs.intrinsics(msg)
        except ValueError as exc:
            self._drop('fluoro/camera_info', exc)

    def _on_extrinsics(self, msg) -> None:
        try:
            self._RT = fluoro_msgs.extrinsic_rt(msg)
        except ValueError as exc:
            self._drop('fluoro/extrinsics', exc)

    def _camera(self) -> bool:
        if self._K is None or self._RT is None:
            self.get_logger().info('waiting for fluoro/camera_info and fluoro/extrinsics',
                                   throttle_duration_sec=THROTTLE_S)
            return False
        key = (self._K[0].tobytes(), self._K[1], self._K[2], self._RT[0].tobytes(), self._RT[1].tobytes())
        if self._camera_ok != key:
            try:
                self.updater.check_camera(self._K[0], self._K[1], self._K[2], *self._RT)
            except ValueError as exc:
                self.get_logger().error(f'no prediction: {exc}', throttle_duration_sec=THROTTLE_S)
                return False
            self._camera_ok = key
        return True

    def _on_image(self, msg) -> None:
        arrived = time.perf_counter()
        try:
            image = fluoro_msgs.image_array(msg)
            t_s = conv.input_stamp_s(msg.header.stamp, 'frame')
        except ValueError as exc:
            self._drop('fluoro/image', exc)
            return
        if not self._camera():
            return
        if image.shape != (self._K[2], self._K[1]):
            self._drop('fluoro/image', ValueError(f'{image.shape[1]}x{image.shape[0]} frame, camera_info says '
                                                  f'{self._K[1]}x{self._K[2]}'))
            return
        t0 = time.perf_counter()
        try:
            points = self.updater.update(image)
        except ValueError as exc:
            self._drop('fluoro/image', exc)
            return
        inference_ms = (time.perf_counter() - t0) * 1e3
        branches = [conv.BranchLine(bid, points[sl], self._radii[bid]) for bid, sl in self._slices]
        self.pub_centerlines.publish(conv.centerline_markers(t_s, branches, color=(0.1, 0.6, 0.95, 1.0)))
        self.frames += 1
        latency_ms = (time.perf_counter() - arrived) * 1e3
        values = {'latency_ms': f'{latency_ms:.3f}', 'inference_ms': f'{inference_ms:.3f}',
                  'frames': str(self.frames), 'dropped': str(self.dropped)}
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=DIAGNOSTIC_NAME, message='centerlines updated',
                                  hardware_id='fluoro_motion_node',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.pub_diag.publish(DiagnosticArray(header=conv.header(t_s, ''), status=[status]))


def main(args=None) -> int:
    return run_node(FluoroMotionNode, 'fluoro_motion_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
