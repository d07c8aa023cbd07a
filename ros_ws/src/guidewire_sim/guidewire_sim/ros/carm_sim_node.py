"""``carm_sim_node``: the simulated C-arm (:class:`~guidewire_sim.core.imaging.carm_device.SimulatedCArm`), a
device of its own as in a real cath lab.

At ``rate_hz`` of sim time it renders the fluoroscopy frame of the preoperative CT moved by the scene's vessel
motion at that sim time (the motion is a deterministic function of time, computed here from ``/clock``: the node
needs nothing from the simulator but the time and the wire's shape), draws in the newest ``guidewire/shape_truth``
(the wire is radio-opaque), adds quantum noise, and publishes the frame with its intrinsics and pose, all stamped
with the frame's sim time. Run it with ``use_sim_time:=true`` (the run script does).

Parameters (read-only after start):

=================  ==========  =================================================================================
name               default     meaning
=================  ==========  =================================================================================
``anatomy``        ``liver``   as the simulator's (``ybif`` | ``heart`` | ``liver`` | a JSON file)
``seed``           0           the named anatomies' construction seed (the simulator's ``seed``)
``motion``         ``none``    as the simulator's: ``none`` | ``sway`` | ``heart`` | ``breathing``
``rate_hz``        15.0        frames per second of sim time [0.1, 100]
``lao_deg``        90.0        C-arm angulation (90: lateral, the motion network's view) [-180, 180]
``cranial_deg``    0.0         [-89, 89]
``binning``        1           detector binning: 1 = 256 x 256, 2 = 128 x 128, 4 = 64 x 64
``contrast``       false       true: contrast-enhanced CT (vessels visible); false: non-contrast (the paper's)
``encoding``       ``32FC1``   ``32FC1`` (float line integrals) | ``mono16`` (1/4096 per count)
``noise``          true        quantum noise at ``dose_per_mm2`` (photons/mm^2 on the bare detector)
``dose_per_mm2``   4e5
``noise_seed``     0           seed of the noise stream
``threads``        1           torch threads (one: the graph shares the machine's cores; two contend)
=================  ==========  =================================================================================

Topics (QoS :mod:`guidewire_common.ros.qos`): subscribes ``/clock`` (through ``use_sim_time``) and
``guidewire/shape_truth`` (``nav_msgs/Path``, best effort); publishes ``fluoro/image`` (``sensor_msgs/Image``,
frame ``fluoro_optical``, layout :mod:`guidewire_common.ros.fluoro_msgs`), ``fluoro/camera_info``
(``sensor_msgs/CameraInfo``) and ``fluoro/extrinsics`` (``geometry_msgs/TransformStamped``, ``patient`` ->
``fluoro_optical``), one of each per frame with the same stamp. A malformed wire shape is dropped with a
throttled warning (the frame shows the last good one); a frame that fails to render is skipped, logged.
"""
from __future__ import annotations

import time

import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node

from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fluoro_msgs, qos
from guidewire_common.ros.node_util import descriptor, run_node
from guidewire_sim.core.imaging.carm_device import BINNINGS, CArmDeviceConfig, SimulatedCArm
from guidewire_sim.core.scenes import MOTIONS, build_tree, make_motion

THROTTLE_S = 2.0


def device_from_parameters(p: dict) -> tuple[SimulatedCArm, object]:
    """The C-arm device and the anatomy tree the node builds from its parameters (also used by the tests that
    check the C-arm's vessels against the simulator's)."""
    if p['motion'] not in MOTIONS:
        raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, got {p['motion']!r}")
    if p['encoding'] not in fluoro_msgs.ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(fluoro_msgs.ENCODINGS)}, got {p['encoding']!r}")
    if int(p['binning']) not in BINNINGS:
        raise ValueError(f'binning must be one of {BINNINGS}, got {p["binning"]}')
    tree = build_tree(p['anatomy'], int(p['seed']))
    config = CArmDeviceConfig(rate_hz=float(p['rate_hz']), lao_deg=float(p['lao_deg']),
                              cranial_deg=float(p['cranial_deg']), binning=int(p['binning']),
                              contrast=bool(p['contrast']), noise=bool(p['noise']),
                              dose_per_mm2=float(p['dose_per_mm2']), seed=int(p['noise_seed']))
    return SimulatedCArm(config, make_motion(tree, p['motion'])), tree


class CArmSimNode(Node):
    """The C-arm node (see the module docstring for parameters and topics)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('carm_sim_node', **kwargs)
        S, D, N, B = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE,
                      ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_BOOL)
        self.declare_parameter('anatomy', 'liver', descriptor(
            'ybif | heart | liver, or a guidewire-anatomy/1 JSON file (as the simulator)', S))
        self.declare_parameter('seed', 0, descriptor('construction seed of the named anatomies', N,
                                                      int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('motion', 'none', descriptor('vessel motion (as the simulator)', S, choices=MOTIONS))
        self.declare_parameter('rate_hz', 15.0, descriptor('frames per second of sim time', D,
                                                            fp_range=(0.1, 100.0)))
        self.declare_parameter('lao_deg', 90.0, descriptor('C-arm LAO angle (90 = lateral)', D,
                                                            fp_range=(-180.0, 180.0)))
        self.declare_parameter('cranial_deg', 0.0, descriptor('C-arm cranial angle', D, fp_range=(-89.0, 89.0)))
        self.declare_parameter('binning', 1, descriptor('detector binning (1: 256 x 256)', N, int_range=(1, 4)))
        self.declare_parameter('contrast', False, descriptor('contrast-enhanced CT (vessels visible)', B))
        self.declare_parameter('encoding', '32FC1', descriptor('image encoding', S,
                                                               choices=fluoro_msgs.ENCODINGS))
        self.declare_parameter('noise', True, descriptor('quantum noise', B))
        self.declare_parameter('dose_per_mm2', 4.0e5, descriptor('photons per mm^2 on the bare detector', D,
                                                                 fp_range=(1.0, 1e9)))
        self.declare_parameter('noise_seed', 0, descriptor('seed of the noise stream', N,
                                                            int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('threads', 1, descriptor('torch threads', N, int_range=(1, 64)))
        p = {name: self.get_parameter(name).value for name in (
            'anatomy', 'seed', 'motion', 'rate_hz', 'lao_deg', 'cranial_deg', 'binning', 'contrast', 'encoding',
            'noise', 'dose_per_mm2', 'noise_seed', 'threads')}
        self.params = p
        import torch
        torch.set_num_threads(int(p['threads']))
        self.device, self.tree = device_from_parameters(p)
        carm = self.device.carm
        self._K, (self._h, self._w) = carm.K, carm.shape

        self.pub_image = self.create_publisher(fluoro_msgs.Image, 'fluoro/image', qos.FLUORO)
        self.pub_info = self.create_publisher(fluoro_msgs.CameraInfo, 'fluoro/camera_info', qos.FLUORO)
        self.pub_extrinsics = self.create_publisher(fluoro_msgs.TransformStamped, 'fluoro/extrinsics', qos.FLUORO)
        # raw: a shape of hundreds of poses decodes with numpy (conv.decode_shape_path), not pose by pose
        self.create_subscription(conv.Path, 'guidewire/shape_truth', self._on_shape, qos.SHAPE, raw=True)
        self._wire_mm: np.ndarray | None = None
        self.dropped = 0
        self.render_ms: list[float] = []
        self._last_frame_s: float | None = None
        self.skipped_frames = 0     # frame slots of the rate that were never taken (late ticks)
        self.timer = self.create_timer(self.device.period_s, self._on_timer)   # the node's clock: sim time
        self.get_logger().info(
            f"{self.get_name()} ready: anatomy={self.tree.name}, motion={p['motion']}, {self._w}x{self._h} "
            f"{p['encoding']}, LAO {p['lao_deg']:.0f} deg, {p['rate_hz']} Hz of sim time, "
            f"{'contrast' if p['contrast'] else 'non-contrast'}, noise {'on' if p['noise'] else 'off'}")

    def _on_shape(self, data: bytes) -> None:
        try:
            path = conv.decode_shape_path(data)
            pts = path.positions_m / conv.MM
            if len(pts) < 2 or not np.all(np.isfinite(pts)):
                raise ValueError(f'{len(pts)} poses or non-finite positions')
            if path.frame_id not in ('', conv.PATIENT_FRAME):
                raise ValueError(f'frame {path.frame_id!r}, expected {conv.PATIENT_FRAME!r}')
        except ValueError as exc:
            self.dropped += 1
            self.get_logger().warning(f'dropping a message on guidewire/shape_truth: {exc} '
                                      f'({self.dropped} dropped so far)', throttle_duration_sec=THROTTLE_S)
            return
        self._wire_mm = pts

    def _on_timer(self) -> None:
        now = self.get_clock().now()
        t_s = now.nanoseconds * 1e-9
        if t_s <= 0.0:
            return      # no /clock yet
        if self._last_frame_s is not None and t_s - self._last_frame_s > 1.5 * self.device.period_s:
            # a tick came late (the node was busy or /clock jumped): the frames between were never taken
            self.skipped_frames += round((t_s - self._last_frame_s) / self.device.period_s) - 1
        self._last_frame_s = t_s
        start = time.perf_counter()
        try:
            image = self.device.frame(t_s, self._wire_mm)
        except Exception as exc:   # noqa: BLE001 - one bad frame must never take the device down
            self.get_logger().error(f'frame at t={t_s:.3f} s failed: {exc!r}', throttle_duration_sec=THROTTLE_S)
            return
        self.render_ms.append((time.perf_counter() - start) * 1e3)
        try:
            msgs = (fluoro_msgs.image_msg(t_s, image, self.params['encoding']),
                    fluoro_msgs.camera_info_msg(t_s, self._K, self._w, self._h),
                    fluoro_msgs.extrinsics_msg(t_s, self.device.carm.source_mm, self.device.carm.camera_axes))
        except ValueError as exc:      # a clock this graph cannot stamp with
            self.get_logger().error(f'frame at t={t_s:.3f} s not sent: {exc}', throttle_duration_sec=THROTTLE_S)
            return
        for pub, msg in zip((self.pub_image, self.pub_info, self.pub_extrinsics), msgs):
            pub.publish(msg)
        if self.device.frames == 1:
            self.get_logger().info(f'first frame at t={t_s:.3f} s ({self.render_ms[-1]:.1f} ms to render)')


    def destroy_node(self) -> None:
        self.get_logger().info(f'{self.get_name()}: {self.device.frames} frames taken, {self.skipped_frames} frame '
                               f'slots skipped (late ticks), {self.dropped} wire shapes dropped')
        super().destroy_node()


def main(args=None) -> int:
    return run_node(CArmSimNode, 'carm_sim_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
