"""``nav_policy_node``: the trained policy and the insertion driver (:mod:`nav_policy.core.controller`) on the graph.

It sees only what a robot has: the sensed wire shape, the centerlines it is given, the target and the joint
states, and commands the device with ``[insertion m/s, rotation rad/s]``; so it runs unchanged against
``guidewire_sim_node`` or a real robot driver. **One control step per ``guidewire/tip_shape`` message** (the
shape sensor sets the rate; the policy was trained at 0.01 s, the simulator's step): if the shape stops, so do
the commands, and the device's command timeout stops the wire (``guidewire_sim_node``: ``command_timeout``).

Episodes: the controller (re)starts towards the target of ``navigation/target`` (matched by name to the nearest
target of the anatomy, moved with the newest centerlines) when that target changes, and when the wire is back at
the insertion point: the ``insertion`` joint or the tip jumps back by more than ``reset_jump`` mm between two
messages (the simulator resets the wire after every outcome), or the stamps go back in time (a replay restarted).

Parameters (read-only after start):

=================  ======================  ===================================================================
name               default                 meaning
=================  ======================  ===================================================================
``anatomy``        ``ybif``                ``ybif`` | ``heart`` | ``liver`` or a ``guidewire-anatomy/1`` JSON:
                                           the topology and radii (the centerlines' points come on the topic)
``anatomy_seed``   0                       seed of the named anatomies' construction (as the simulator's
                                           ``seed``)
``wire``           ``auto``                ``heart`` | ``liver`` | ``auto`` (the liver wire for ``liver``):
                                           the curved tip length the observation uses
``policy``         the shipped policy      SB3 ``.zip``, or ``rule[:THRESHOLD[,ZETA[,ZETA_RATE]]]``, or
                                           ``A+B+...`` of those (the mean of their actions)
``driver``         the main job's          insertion driver (``gwnav policy eval --driver``), by default
                                           ``retry-search-short-transit`` (``controller.DEFAULT_DRIVER``);
                                           unused for a learned-insertion policy (``gwnav policy learn``),
                                           which commands insertion itself
``dt``             0.01                    control period (s) the observation history and the driver count in
``max_rotation``   2 pi                    rad/s of action 1 (the training's)
``seed``           0                       seeds the driver's random insertion speeds (per episode: seed + k)
``reset_jump``     5.0                     mm back in one message that mean a new episode
``threads``        1                       torch threads of the policy (a small MLP: one is fastest)
``max_shape_age``  0.1                     s of device time; an older tip shape (or none for that long)
                                           -> zero command (hold), until a fresh one arrives
``max_centerlines_age`` 0.0                s; centerlines older than this -> hold; 0 = off (static
                                           anatomy publishes its centerlines once)
=================  ======================  ===================================================================

Stale perception (safety): the device's time is the newest ``/joint_states`` stamp; when the newest tip shape is
older than ``max_shape_age`` by that time, or the newest centerlines older than ``max_centerlines_age``, the node
commands zero insertion and rotation (at every joint state and shape), says why (a throttled warning and
``nav_policy/diagnostics``, one ``nav_policy: perception`` status per change of the stale input: ``ok`` |
``stale`` with the ``reason``, tip shape before centerlines), and resumes
when fresh data returns; the controller's state does not advance while it holds.

Topics (QoS of :mod:`guidewire_common.ros.qos`, so it matches the simulator and the bag tools): subscribes
``guidewire/tip_shape`` (``nav_msgs/Path``, best effort), ``vessels/centerlines`` (``MarkerArray``, latched),
``navigation/target`` (``PointStamped``, latched), ``/joint_states``; publishes ``guidewire_controller/commands``
(reliable keep-last 10). In simulation remap the first two to ``guidewire/shape_truth`` and
``vessels/centerlines_truth`` for the true shape and vessels. A malformed message gets a throttled warning and
is dropped (the last good centerlines stay in use), and one rclpy cannot take at all is lost with a throttled
warning (``node_util.TolerantExecutor``), not the node; nothing is commanded before a target and a shape arrived.
"""
from __future__ import annotations

import math

import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node

from guidewire_common.ros import conversions as sim_conv
from guidewire_common.ros import qos
from guidewire_common.ros.node_util import descriptor, run_node
from nav_policy.core.controller import (
    DEFAULT_DRIVER,
    ControllerConfig,
    NavigationController,
    identify_target,
    sensed_shape,
)
from nav_policy.core.driver import DRIVERS, driver_config
from nav_policy.ros import conversions as conv

ANATOMY_NAMES = ('ybif', 'heart', 'liver')
WIRES = ('auto', 'heart', 'liver')
THROTTLE_S = 2.0
#: a target point farther than this from every target of the anatomy is not one of them
TARGET_MATCH_MM = 15.0


class NavPolicyNode(Node):
    """The controller node (see the module docstring for parameters, topics and episode rules)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('nav_policy_node', **kwargs)
        from nav_policy.core.policies import DEFAULT_POLICY
        S, D, N = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER
        self.declare_parameter('anatomy', 'ybif', descriptor(
            'ybif | heart | liver, or a guidewire-anatomy/1 JSON file: topology and radii', S,
            choices=ANATOMY_NAMES + ('FILE',)))
        self.declare_parameter('anatomy_seed', 0, descriptor('seed of the named anatomy (the simulator\'s seed)', N,
                                                              int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('wire', 'auto', descriptor('guidewire: heart | liver | auto (by anatomy)', S,
                                                           choices=WIRES))
        self.declare_parameter('policy', str(DEFAULT_POLICY), descriptor(
            'SB3 policy .zip, rule[:THRESHOLD[,ZETA[,ZETA_RATE]]] for the fixed omega rule, or A+B+... of those '
            'for the mean of their actions', S))
        self.declare_parameter('driver', DEFAULT_DRIVER, descriptor('insertion driver', S, choices=DRIVERS))
        self.declare_parameter('dt', 0.01, descriptor('control period (s)', D, fp_range=(1e-4, 0.1)))
        self.declare_parameter('max_rotation', 2.0 * math.pi, descriptor('rotation of action 1 (rad/s)', D,
                                                                          fp_range=(0.01, 100.0)))
        self.declare_parameter('seed', 0, descriptor('seed of the driver\'s insertion speeds', N,
                                                      int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('reset_jump', 5.0, descriptor(
            'mm the insertion or the tip goes back in one message that mean a new episode', D,
            fp_range=(0.5, 1000.0)))
        self.declare_parameter('threads', 1, descriptor('torch threads of the policy', N, int_range=(1, 64)))
        self.declare_parameter('max_shape_age', 0.1, descriptor(
            'device seconds after which a tip shape is stale (zero command)', D, fp_range=(0.001, 60.0)))
        self.declare_parameter('max_centerlines_age', 0.0, descriptor(
            'device seconds after which the centerlines are stale (zero command); 0 = off', D,
            fp_range=(0.0, 60.0)))
        p = {name: self.get_parameter(name).value for name in (
            'anatomy', 'anatomy_seed', 'wire', 'policy', 'driver', 'dt', 'max_rotation', 'seed', 'reset_jump',
            'threads', 'max_shape_age', 'max_centerlines_age')}
        if p['wire'] not in WIRES:
            raise ValueError(f"wire must be one of {', '.join(WIRES)}, got {p['wire']!r}")
        self.params = p

        import torch

        from guidewire_sim.core.scenes import WIRES as WIRE_CONFIGS
        from guidewire_sim.core.scenes import build_tree, choose_wire
        from nav_policy.core.policies import load_policy, policy_interface
        torch.set_num_threads(int(p['threads']))
        self.tree = build_tree(p['anatomy'], int(p['anatomy_seed']))
        if not self.tree.targets:
            raise ValueError(f'anatomy {self.tree.name!r} has no targets')
        wire_name, _ = choose_wire(p['anatomy'], self.tree, p['wire'])
        wire = WIRE_CONFIGS[wire_name]
        policy = load_policy(p['policy'])
        # a learned-insertion policy commands insertion itself (its interface is saved with it): no driver runs
        learned = policy_interface(policy)
        config = ControllerConfig(dt_s=float(p['dt']), max_rotation_rad_s=float(p['max_rotation']),
                                  driver=driver_config(p['driver']), learned=learned)
        self.controller = NavigationController(self.tree, wire.tip_length_mm, policy, config)
        self.insertion_direction = np.asarray(self.tree.insertion.direction, float)

        self._centerlines: np.ndarray | None = None      # newest valid centerlines (mm)
        self._centerlines_new = False                     # not yet given to the controller
        self._target_paths: dict = {}
        self._target_name: str | None = None
        self._restart = False
        self._last_insertion_mm: float | None = None
        self._last_tip_mm: np.ndarray | None = None
        self._last_stamp_s = -math.inf
        self._device_s = -math.inf           # newest /joint_states stamp: the device's time
        self._centerlines_stamp_s = -math.inf
        self._stale_kind: str | None = None        # 'tip shape' | 'centerlines' | None: what the last report named
        self.holds = 0
        self.episodes = 0
        self.steps = 0
        self.dropped = 0

        self.pub_commands = self.create_publisher(conv.Float64MultiArray, 'guidewire_controller/commands',
                                                  qos.COMMANDS)
        # raw: hundreds of poses at 100 Hz decode with numpy (conv.shape_from_cdr), not pose by pose
        self.create_subscription(sim_conv.Path, 'guidewire/tip_shape', self._on_shape, qos.SHAPE, raw=True)
        self.create_subscription(sim_conv.MarkerArray, 'vessels/centerlines', self._on_centerlines, qos.CENTERLINES)
        self.create_subscription(sim_conv.PointStamped, 'navigation/target', self._on_target, qos.TARGET)
        self.create_subscription(sim_conv.JointState, '/joint_states', self._on_joints, qos.JOINT_STATES)
        self.pub_diag = self.create_publisher(sim_conv.DiagnosticArray, 'nav_policy/diagnostics', qos.DIAGNOSTICS)
        self.get_logger().info(
            f"nav_policy_node ready: anatomy={self.tree.name} ({len(self.tree.branches)} branches, targets "
            f"{[t.name for t in self.tree.targets]}), wire={wire_name}, policy={p['policy']}, "
            + ('insertion: learned (no driver)' if learned is not None else f"driver={p['driver']}"))

    # ---------------------------------------------------------------------------------- inputs
    def _drop(self, topic: str, exc: Exception) -> None:
        self.dropped += 1
        self.get_logger().warning(f'dropping a message on {topic}: {exc} ({self.dropped} dropped so far)',
                                  throttle_duration_sec=THROTTLE_S)

    def _on_centerlines(self, msg) -> None:
        try:
            self._centerlines = conv.centerline_points_mm(msg, self.tree)
        except ValueError as exc:
            self._drop('vessels/centerlines', exc)
            return
        self._centerlines_new = True
        self._centerlines_stamp_s = max((sim_conv.to_seconds(m.header.stamp) for m in msg.markers
                                         if 0 <= m.header.stamp.sec), default=0.0)

    def _on_target(self, msg) -> None:
        try:
            name, dist = identify_target(self.tree, conv.point_mm(msg), self._centerlines, self._target_paths)
        except ValueError as exc:
            self._drop('navigation/target', exc)
            return
        if dist > TARGET_MATCH_MM:
            self._drop('navigation/target', ValueError(f'the point is {dist:.1f} mm from the nearest target '
                                                       f'({name}) of the anatomy'))
            return
        if name != self._target_name:
            self._target_name = name
            self._restart = True

    def _on_joints(self, msg) -> None:
        try:
            ins = conv.insertion_mm(msg)
            t = conv.stamp_s(msg)
        except ValueError as exc:
            self._drop('/joint_states', exc)
            return
        if self._last_insertion_mm is not None and self._last_insertion_mm - ins > float(self.params['reset_jump']):
            self._restart = True
        self._last_insertion_mm = ins
        if t < self._device_s:          # a replay restarted: the device's time went back
            self._last_stamp_s = self._centerlines_stamp_s = -math.inf
        self._device_s = t
        if self._target_name is not None and self._stale() is not None:
            self._hold()

    def _on_shape(self, data: bytes) -> None:
        try:
            t, shape_mm = conv.shape_from_cdr(data)
            shape = sensed_shape(shape_mm, self.insertion_direction, self.controller.config.sensed_length_mm)
        except ValueError as exc:
            self._drop('guidewire/tip_shape', exc)
            return
        tip = shape[-1]
        jump = float(self.params['reset_jump'])
        if t < self._last_stamp_s or (self._last_tip_mm is not None
                                      and np.linalg.norm(tip - self._last_tip_mm) > jump):
            self._restart = True
        self._last_stamp_s, self._last_tip_mm = t, tip
        if self._target_name is None:
            self.get_logger().info('waiting for navigation/target', throttle_duration_sec=THROTTLE_S)
            return
        if self._stale() is not None:
            self._hold()
            return
        if self._restart or not self.controller.running:
            self._start_episode()
        centerlines = self._centerlines if self._centerlines_new else None
        try:
            cmd = self.controller.step(shape, centerlines)
        except ValueError as exc:
            self._drop('guidewire/tip_shape', exc)
            return
        self._centerlines_new = False
        self.steps += 1
        try:
            self.pub_commands.publish(conv.command(cmd.insertion_mm_s, cmd.rotation_rad_s))
        except ValueError as exc:      # never send a non-finite command: hold instead
            self.get_logger().error(f'controller output not sent: {exc}; holding', throttle_duration_sec=THROTTLE_S)
            self._hold()

    def _stale(self) -> str | None:
        """Why the perception is stale now (None: fresh); reports each change of the stale input once (ok ->
        tip shape -> centerlines -> ok: a user sees what the controller waits for now, not only that it waits)."""
        reason, kind = None, None
        shape_age = self._device_s - self._last_stamp_s
        if shape_age > float(self.params['max_shape_age']):
            reason = (f'tip shape {shape_age:.3f} s old' if math.isfinite(shape_age) else 'no tip shape yet')
            kind = 'tip shape'
        limit = float(self.params['max_centerlines_age'])
        cl_age = self._device_s - self._centerlines_stamp_s
        if reason is None and limit > 0 and cl_age > limit:
            reason = (f'centerlines {cl_age:.3f} s old' if math.isfinite(cl_age) else 'no centerlines yet')
            kind = 'centerlines'
        if kind != self._stale_kind:
            level = sim_conv.DiagnosticStatus.OK if reason is None else sim_conv.DiagnosticStatus.WARN
            state = 'ok' if reason is None else 'stale'
            status = sim_conv.DiagnosticStatus(level=level, name='nav_policy: perception', message=state,
                                               hardware_id='nav_policy_node',
                                               values=[sim_conv.KeyValue(key='state', value=state),
                                                       sim_conv.KeyValue(key='reason', value=reason or '')])
            self.pub_diag.publish(sim_conv.DiagnosticArray(header=sim_conv.header(max(self._device_s, 0.0), ''),
                                                           status=[status]))
            if reason is None:
                self.get_logger().info('perception fresh again: navigating')
        if reason is not None:
            self.get_logger().warning(f'holding the wire (zero command): {reason}', throttle_duration_sec=THROTTLE_S)
        self._stale_kind = kind
        return reason

    def _hold(self) -> None:
        self.holds += 1
        self.pub_commands.publish(conv.command(0.0, 0.0))

    def _start_episode(self) -> None:
        # the wire's reset and the new target arrive on two topics, in either order: a restart within the
        # Omega history of the last start is that same episode, re-targeted (not a new one)
        same = self.controller.running and self.controller.steps <= self.controller.config.observation.history_steps
        episode = self.episodes - 1 if same else self.episodes
        rng = np.random.default_rng([int(self.params['seed']), episode])
        self.controller.start(self._target_name, rng)
        self._centerlines_new = self._centerlines is not None    # the new builder gets the newest ones
        self._restart = False
        self.get_logger().info(f'episode {episode}: navigating to {self._target_name}'
                               + (' (re-targeted)' if same else ''))
        self.episodes += 0 if same else 1


def main(args=None) -> int:
    return run_node(NavPolicyNode, 'nav_policy_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
