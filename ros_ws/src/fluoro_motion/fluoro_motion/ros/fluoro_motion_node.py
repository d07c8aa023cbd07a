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
``model_biplane`` empty                 biplane network (issue 40): used for a frame that has a
                                        ``fluoro_b/image`` of the same stamp (a second C-arm)
``biplane_timeout`` 0.5                 sim s without a ``fluoro_b`` frame before one view is used again
``threads``       1                     torch threads (the graph shares the machine's cores)
``silence_warn``  5.0                   wall s without an image from a matched C-arm before a warning
================  ====================  =============================================================

Topics (QoS :mod:`guidewire_common.ros.qos`): subscribes ``fluoro/image``, ``fluoro/camera_info``,
``fluoro/extrinsics``; publishes ``vessels/centerlines`` (``visualization_msgs/MarkerArray``, one ``LINE_STRIP``
per branch, ``id`` = branch id, metres, latched) and ``fluoro_motion/diagnostics``
(``diagnostic_msgs/DiagnosticArray``, one status ``fluoro_motion: frame`` per frame, stamped like the frame,
values ``latency_ms`` (wall time from the frame's arrival to the centerlines' publication), ``inference_ms``,
``frames``, ``dropped``, ``views`` (1 or 2), ``biplane_frames``, ``unpaired``). A malformed message is dropped
with a throttled warning; the last centerlines stay. An image topic whose C-arm is matched but sends nothing for
``silence_warn`` wall seconds gets one warning (the C-arm paused, or the transport to it failed; an info line if
no frame ever came, as at a graph's start, or in a restarted node that DDS matched but never served), and one
note when frames return; the exit line gives the frames received per view beside those predicted.

Biplane: with ``model_biplane`` the node also subscribes ``fluoro_b/image``, ``fluoro_b/camera_info`` and
``fluoro_b/extrinsics`` (a second ``carm_sim_node`` remapped there, ``run_graph.sh --biplane``). While that C-arm
sends frames, each ``fluoro/image`` waits for the ``fluoro_b/image`` of its stamp and both go to the biplane
network (a frame replaced before its partner came is counted ``unpaired``); when the second C-arm stops for
``biplane_timeout``, frames are predicted from the first view alone by ``model``.
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from guidewire_common.core.input_watch import SilenceConfig, SilenceWatch
from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fluoro_msgs, qos
from guidewire_common.ros.node_util import descriptor, run_node

THROTTLE_S = 2.0
DIAGNOSTIC_NAME = 'fluoro_motion: frame'


class _Camera:
    """The newest intrinsics and pose of one C-arm, and whether an updater has accepted them."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.K = None               # (K, width, height) of the newest camera_info
        self.RT = None              # (R, t) of the newest extrinsics
        self.accepted: dict[int, tuple] = {}     # id(updater) -> the key it accepted
        self.watch: SilenceWatch | None = None    # receipts of {prefix}/image against its matched C-arms
        self.image_sub = None

    def key(self) -> tuple:
        return (self.K[0].tobytes(), self.K[1], self.K[2], self.RT[0].tobytes(), self.RT[1].tobytes())


class FluoroMotionNode(Node):
    """The motion-network node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('fluoro_motion_node', **kwargs)
        from fluoro_motion.core.model_io import SHIPPED_MODEL
        S, N, D = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE
        self.declare_parameter('anatomy', 'liver', descriptor(
            'preoperative tree: ybif | heart | liver, or a guidewire-anatomy/1 JSON file', S))
        self.declare_parameter('seed', 0, descriptor('construction seed of the named anatomies', N,
                                                      int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('model', str(SHIPPED_MODEL), descriptor('motion network file (.pt)', S))
        self.declare_parameter('model_biplane', '', descriptor(
            'biplane motion network file (.pt): used for the frames that come with a fluoro_b frame of the same '
            'stamp; empty: one view only', S))
        self.declare_parameter('biplane_timeout', 0.5, descriptor(
            'sim seconds without a fluoro_b frame after which the frames are predicted from one view', D,
            fp_range=(0.01, 60.0)))
        self.declare_parameter('threads', 1, descriptor('torch threads', N, int_range=(1, 64)))
        self.declare_parameter('silence_warn', 5.0, descriptor(
            'wall seconds without an image from a matched C-arm before a warning', D, fp_range=(0.1, 3600.0)))
        p = {name: self.get_parameter(name).value for name in ('anatomy', 'seed', 'model', 'model_biplane',
                                                                 'biplane_timeout', 'threads', 'silence_warn')}
        self.params = p

        import torch

        from fluoro_motion.core.frame_update import CenterlineUpdater
        from fluoro_motion.core.model_io import MotionPredictor
        from guidewire_sim.core.scenes import build_tree
        torch.set_num_threads(int(p['threads']))
        tree = build_tree(p['anatomy'], int(p['seed']))
        self.updater = CenterlineUpdater(MotionPredictor.load(p['model']), tree)
        if self.updater.predictor.views != 1:
            raise ValueError(f"model {p['model']}: a biplane network; give it as model_biplane")
        self.biplane = None
        if p['model_biplane']:
            self.biplane = CenterlineUpdater(MotionPredictor.load(p['model_biplane']), tree)
            if self.biplane.predictor.views != 2:
                raise ValueError(f"model_biplane {p['model_biplane']}: a single-view network")
        self._radii = {b.id: np.asarray(b.radius, float) * np.ones(len(b.points)) for b in tree.branches}
        self._slices = conv.branch_slices(tree)

        self._cams = [_Camera('fluoro')] + ([_Camera('fluoro_b')] if self.biplane else [])
        self._pending = None        # (t_s, image, arrival) of a first-view frame waiting for its fluoro_b partner
        self._latest_b = None       # (t_s, image) of the newest fluoro_b frame
        self.frames = 0
        self.biplane_frames = 0
        self.unpaired = 0           # first-view frames replaced before their fluoro_b partner came
        self.dropped = 0
        self.pub_centerlines = self.create_publisher(conv.MarkerArray, 'vessels/centerlines', qos.CENTERLINES)
        self.pub_diag = self.create_publisher(DiagnosticArray, 'fluoro_motion/diagnostics', qos.DIAGNOSTICS)
        silence = SilenceConfig(warn_after_s=float(p['silence_warn']))
        for view, cam in enumerate(self._cams):
            self.create_subscription(fluoro_msgs.CameraInfo, f'{cam.prefix}/camera_info',
                                     lambda m, c=cam: self._on_info(c, m), qos.FLUORO)
            self.create_subscription(fluoro_msgs.TransformStamped, f'{cam.prefix}/extrinsics',
                                     lambda m, c=cam: self._on_extrinsics(c, m), qos.FLUORO)
            cam.image_sub = self.create_subscription(fluoro_msgs.Image, f'{cam.prefix}/image',
                                                     self._on_image if view == 0 else self._on_image_b, qos.FLUORO)
            cam.watch = SilenceWatch(f'{cam.prefix}/image', silence, time.monotonic())
        # wall time: a silence must be seen also when no clock drives anything
        self.create_timer(min(1.0, silence.warn_after_s / 2), self._watch_inputs,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        if self.updater.outside_points:
            self.get_logger().warning(
                f'{self.updater.outside_points} of {len(self.updater.rest_mm)} centerline points of {tree.name} lie '
                'outside the motion network\'s grid: they are not moved (the network knows nothing there)')
        h, w = self.updater.predictor.image_hw
        self.get_logger().info(f"fluoro_motion_node ready: anatomy={tree.name} ({len(tree.branches)} branches), "
                               f"network input {w}x{h} ({self.updater.predictor.precision}), model {p['model']}"
                               + (f", biplane model {p['model_biplane']} (fluoro_b/*)" if self.biplane else ''))

    def _watch_inputs(self) -> None:
        now = time.monotonic()
        for cam in self._cams:
            silence = cam.watch.check(now, cam.image_sub.get_publisher_count())
            if silence and cam.watch.received:
                self.get_logger().warning(silence)
            elif silence:       # nothing yet: at a graph's start the C-arm waits for the simulator's clock
                self.get_logger().info(silence)

    def _received(self, cam: _Camera) -> None:
        note = cam.watch.on_message(time.monotonic())
        if note:
            self.get_logger().info(note)

    def _drop(self, topic: str, exc: Exception) -> None:
        self.dropped += 1
        self.get_logger().warning(f'dropping a message on {topic}: {exc} ({self.dropped} dropped so far)',
                                  throttle_duration_sec=THROTTLE_S)

    def _on_info(self, cam: _Camera, msg) -> None:
        try:
            cam.K = fluoro_msgs.intrinsics(msg)
        except ValueError as exc:
            self._drop(f'{cam.prefix}/camera_info', exc)

    def _on_extrinsics(self, cam: _Camera, msg) -> None:
        try:
            cam.RT = fluoro_msgs.extrinsic_rt(msg)
        except ValueError as exc:
            self._drop(f'{cam.prefix}/extrinsics', exc)

    def _camera(self, updater, view: int) -> bool:
        """Whether ``view``'s newest C-arm is known and is the one ``updater``'s network was trained for."""
        cam = self._cams[view]
        if cam.K is None or cam.RT is None:
            self.get_logger().info(f'waiting for {cam.prefix}/camera_info and {cam.prefix}/extrinsics',
                                   throttle_duration_sec=THROTTLE_S)
            return False
        key = cam.key()
        if cam.accepted.get(id(updater)) != key:
            try:
                updater.check_camera(cam.K[0], cam.K[1], cam.K[2], *cam.RT, view=view)
            except ValueError as exc:
                self.get_logger().error(f'no prediction: {exc}', throttle_duration_sec=THROTTLE_S)
                return False
            cam.accepted[id(updater)] = key
        return True

    def _frame(self, msg, view: int):
        """(t_s, image) of a well-formed frame of ``view``'s C-arm, else None (dropped, counted)."""
        cam = self._cams[view]
        try:
            image = fluoro_msgs.image_array(msg)
            t_s = conv.input_stamp_s(msg.header.stamp, 'frame')
        except ValueError as exc:
            self._drop(f'{cam.prefix}/image', exc)
            return None
        if cam.K is not None and image.shape != (cam.K[2], cam.K[1]):
            self._drop(f'{cam.prefix}/image', ValueError(f'{image.shape[1]}x{image.shape[0]} frame, camera_info '
                                                         f'says {cam.K[1]}x{cam.K[2]}'))
            return None
        return t_s, image

    def _on_image(self, msg) -> None:
        arrived = time.perf_counter()
        self._received(self._cams[0])
        frame = self._frame(msg, 0)
        if frame is None:
            return
        t_s, image = frame
        b = self._latest_b
        if self.biplane is not None and b is not None and t_s - b[0] <= float(self.params['biplane_timeout']):
            # the second C-arm is live: wait for its frame of this instant (it may come before or after this one)
            if self._pending is not None:
                self.unpaired += 1
            self._pending = (t_s, image, arrived)
            self._pair()
            return
        self._pending = None
        self._predict(t_s, image, None, arrived)

    def _on_image_b(self, msg) -> None:
        self._received(self._cams[1])
        frame = self._frame(msg, 1)
        if frame is None:
            return
        self._latest_b = frame
        self._pair()

    def _pair(self) -> None:
        a, b = self._pending, self._latest_b
        if a is not None and b is not None and a[0] == b[0]:
            self._pending = None
            self._predict(a[0], a[1], b[1], a[2])

    def _predict(self, t_s: float, image, image_b, arrived: float) -> None:
        updater = self.updater if image_b is None else self.biplane
        if not self._camera(updater, 0) or (image_b is not None and not self._camera(updater, 1)):
            return
        t0 = time.perf_counter()
        try:
            points = updater.update(image, image_b)
        except ValueError as exc:
            self._drop('fluoro/image', exc)
            return
        inference_ms = (time.perf_counter() - t0) * 1e3
        branches = [conv.BranchLine(bid, points[sl], self._radii[bid]) for bid, sl in self._slices]
        self.pub_centerlines.publish(conv.centerline_markers(t_s, branches, color=(0.1, 0.6, 0.95, 1.0)))
        self.frames += 1
        self.biplane_frames += image_b is not None
        latency_ms = (time.perf_counter() - arrived) * 1e3
        values = {'latency_ms': f'{latency_ms:.3f}', 'inference_ms': f'{inference_ms:.3f}',
                  'frames': str(self.frames), 'dropped': str(self.dropped),
                  'views': '2' if image_b is not None else '1',
                  'biplane_frames': str(self.biplane_frames), 'unpaired': str(self.unpaired)}
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=DIAGNOSTIC_NAME, message='centerlines updated',
                                  hardware_id='fluoro_motion_node',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.pub_diag.publish(DiagnosticArray(header=conv.header(t_s, ''), status=[status]))

    def destroy_node(self) -> None:
        received = ', '.join(f'{c.watch.received} on {c.prefix}/image' for c in self._cams)
        self.get_logger().info(f'fluoro_motion_node: {self.frames} frames predicted ({self.biplane_frames} from two '
                               f'views, {self.unpaired} unpaired) of {received}, {self.dropped} messages dropped')
        super().destroy_node()


def main(args=None) -> int:
    return run_node(FluoroMotionNode, 'fluoro_motion_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
