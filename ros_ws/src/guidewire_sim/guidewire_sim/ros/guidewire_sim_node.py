"""``guidewire_sim_node``: the guidewire physics (:class:`~guidewire_sim.core.physics.simulator.Simulator`)
on the ROS graph.

The node steps the simulator on a wall (steady) timer of ``dt / rate_factor`` seconds, so ``rate_factor`` 1.0 is
real time and 4.0 four times faster, and publishes the simulated time on ``/clock``; every header stamp is that
sim time (it keeps running across episodes, so it is monotonic). Everything else in the graph runs with
``use_sim_time:=true``. This node itself always times on the steady clock (it is the clock's source).
The node is the robot with the wire in the vessels and the FBG interrogator reading the fibre inside the wire
(:mod:`guidewire_sim.core.sensors.fbg`); the C-arm is a device of its own (``carm_sim_node``).

Parameters (read-only after start):

======================  =========  ==========================================================================
name                    default    meaning
======================  =========  ==========================================================================
``anatomy``             ``ybif``   ``ybif`` | ``heart`` | ``liver`` or a path to a ``guidewire-anatomy/1`` JSON
``motion``              ``none``   ``none`` | ``heart`` (beating heart field) | ``breathing`` (respiratory field)
``wire``                ``auto``   ``heart`` | ``liver`` | ``auto`` (the scene's wire; a file's by its root diameter)
``dt``                  0.01       control step, s of sim time [1e-4, 0.1]
``rate_factor``         1.0        sim seconds per wall second [0.01, 100]
``max_catch_up_steps``  0          extra steps one timer tick may take to make up for late ticks, so sim time
                                   keeps to ``rate_factor`` x wall time on a loaded machine; 0 = a late tick's
                                   steps are lost (sim time falls behind) [0, 100]
``max_catch_up_backlog`` 0.5       s of wall time the catch-up may owe; an older backlog is given up (counted in
                                   the shutdown line) [0, 10]
``target``              ``''``     target name; ``''`` = the anatomy's first target; ``random`` = one per episode
``seed``                0          seeds the generator of initial rotations (and random targets)
``initial_rotation``    NaN        rad; NaN = random in [-pi, pi) per episode from the seeded generator
``max_episode_time``    0.0        s of sim time; 0 = derived from the path length: 0.15 s per mm from the
                                   insertion point to the target (3x the time at 20 mm/s), at least 5 s
``command_timeout``     0.5        s of sim time without a command -> zero velocities [0, 60]
``max_push_force``      1.9        N of proximal push above which insertion stops and the wire retracts
                                   ``retract_mm`` (2 mm at 5 mm/s), then holds until a new command; 0 = off
``max_insertion_speed`` 0.05       m/s; faster commands are rejected [0.001, 1]
``max_rotation_speed``  12.566     rad/s; faster commands are rejected [0.01, 100]
``max_jammed_steps``    50         non-converged steps in a row that end the episode early as a timeout
                                   (``wire jammed``: the wire cannot move) [1, 100000]
``fbg``                 true       publish ``fbg/strain`` and ``guidewire/introducer_pose`` every step
``fbg_sensor``          legacy-    the shape sensor in the wire (:mod:`guidewire_sim.core.sensors.models`):
                        dense      ``legacy-dense`` (4 cores, 1 mm gratings every 1 mm over 150 mm),
                                   ``fbg-array`` (7 cores, 4 mm gratings every 5 mm), ``ofdr`` (distributed)
``fbg_noise``           NaN        noise override: pm for the arrays, microstrain for ``ofdr``; NaN = preset's
======================  =========  ==========================================================================

Topics (QoS in :mod:`guidewire_common.ros.qos`; SI units; geometry in frame ``patient``):

- subscribes ``guidewire_controller/commands`` (``std_msgs/Float64MultiArray`` ``[insertion m/s, rotation
  rad/s]``, reliable keep-last 10) through the device's safety layer
  (:mod:`guidewire_common.core.device_safety`): anything but two finite numbers within the speed limits gets a
  throttled warning and is ignored; the last valid command is held until ``command_timeout`` of sim time passes
  without one, then zero from the next step on (a message
  rclpy cannot take at all is lost with a throttled warning: ``node_util.TolerantExecutor``).
- ``device/diagnostics`` (``diagnostic_msgs/DiagnosticArray``, reliable keep-last 10): one status ``device:
  safety`` at every change of the safety state (``ok`` | ``watchdog`` | ``force_limit`` | ``hold``) and every
  second of sim time; level WARN unless ``ok``; values ``state``, ``reason``, ``bad_commands``.
- ``/clock`` (``rosgraph_msgs/Clock``, reliable keep-last 1) every step.
- ``/joint_states`` (``sensor_msgs/JointState``, reliable keep-last 10) every step: joints ``insertion`` (m of
  wire beyond the insertion point) and ``rotation`` (rad); velocity = the applied velocities (m/s, rad/s);
  effort = proximal axial force (N, push > 0) and torque (N m). All three arrays are always filled.
- ``guidewire/shape_truth`` (``nav_msgs/Path``, best effort keep-last 5) every step: one pose per inserted node,
  proximal to tip, metres, orientation = the material frame (m1, m2, tangent) as a quaternion.
- ``fbg/strain`` (``sensor_msgs/PointCloud2``, reliable keep-last 10) every step: one point per grating (or
  OFDR gauge), ``tip_distance`` (m) and the Bragg shift of each core ``shift_0..`` (m) (layout:
  :mod:`guidewire_common.ros.fbg_msgs`), from the simulated fibre of ``fbg_sensor`` (body temperature step,
  drift and noise; a slower sensor's last sample is repeated until its next update), seeded per episode.
- ``guidewire/introducer_pose`` (``geometry_msgs/PoseStamped``, reliable keep-last 10) every step: where the wire
  leaves the introducer and the wire's frame there (f1, f2, tangent; the introducer follows the root vessel's
  motion), what a real system knows from the registered introducer and the rotation encoder.
- ``vessels/centerlines_truth`` (``visualization_msgs/MarkerArray``, transient local): one ``LINE_STRIP`` per
  branch, ``id`` = branch id, metres, ``scale.x`` = mean diameter; published at start and again only when the
  vessels have moved by more than 0.05 mm (at most every 0.05 s of sim time).
- ``navigation/target`` (``geometry_msgs/PointStamped``, transient local): the episode's target point, at every
  episode start (and with the centerlines while the vessels move).
- ``navigation/episode``: **``diagnostic_msgs/DiagnosticArray``** (a standard stamped status type; transient
  local, keep-last 10) with one ``DiagnosticStatus`` named ``guidewire_sim: episode``; ``message`` = outcome and
  ``values`` = ``episode`` (index from 0), ``target``, ``outcome`` (``running`` | ``success`` | ``failure`` |
  ``timeout``), ``reason``, ``time_s`` (episode duration), ``insertion_m``. Published when an episode starts
  (``running``) and when it ends (the outcome); the next episode starts at once.

Episode outcome (ARCHITECTURE.md): **success** when the tip is within the vessel radius of the target point while
inside the target's branch; **failure** when the tip is more than one vessel diameter (of the wrong branch, at its
start) past a bifurcation into a branch not on the path to the target (the continuation of a path branch beyond
the junction of the next path branch counts as such a branch), or the wire leaves the vessel
(``state.out_of_vessel``); **timeout** after ``max_episode_time``, or early after ``max_jammed_steps``
non-converged steps in a row (reason ``wire jammed: ...``). After an outcome the wire is reset to the
insertion point with a new initial rotation (sim time keeps running, so the vessels' motion stays continuous).
"""
from __future__ import annotations

import math
import time

import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from guidewire_common.core.device_safety import DeviceSafety, SafetyConfig
from guidewire_common.core.tick_clock import CatchUpClock
from guidewire_common.ros import conversions as conv
from guidewire_common.ros import fbg_msgs, qos
from guidewire_common.ros.node_util import descriptor, run_node
from guidewire_sim.core.episode import MAX_JAMMED_STEPS, EpisodeJudge, JamWatch, Verdict
from guidewire_sim.core.scenes import MOTIONS, WIRES, build_tree, choose_wire, make_motion

ANATOMY_NAMES = ('ybif', 'heart', 'liver')
WIRE_CHOICES = ('auto', 'heart', 'liver')
FBG_SENSORS = ('legacy-dense', 'fbg-array', 'ofdr')
CENTERLINE_MOVE_MM = 0.05
CENTERLINE_MIN_PERIOD_S = 0.05
THROTTLE_S = 2.0


# ------------------------------------------------------------------------------------------------ node
class GuidewireSimNode(Node):
    """The simulator node (see the module docstring for parameters, topics and episode rules)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('guidewire_sim_node', **kwargs)
        S, D, N = ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER
        self.declare_parameter('anatomy', 'ybif', descriptor(
            'ybif | heart | liver, or a path to a guidewire-anatomy/1 JSON file (mm, patient frame)', S,
            choices=ANATOMY_NAMES + ('FILE',)))
        self.declare_parameter('motion', 'none', descriptor('vessel motion: none | sway | heart | breathing', S,
                                                             choices=MOTIONS))
        self.declare_parameter('wire', 'auto', descriptor('guidewire: heart | liver | auto (by anatomy)', S,
                                                           choices=WIRE_CHOICES))
        self.declare_parameter('dt', 0.01, descriptor('control step (s of sim time)', D, fp_range=(1e-4, 0.1)))
        self.declare_parameter('rate_factor', 1.0, descriptor(
            'sim seconds per wall second (1.0 = real time); the node steps every dt/rate_factor wall seconds', D,
            fp_range=(0.01, 100.0)))
        self.declare_parameter('max_catch_up_steps', 0, descriptor(
            'extra steps a timer tick may take to make up for late ticks (0: late steps are lost, sim time falls '
            'behind the wall clock)', N, int_range=(0, 100)))
        self.declare_parameter('max_catch_up_backlog', 0.5, descriptor(
            'wall seconds of late steps the catch-up may owe; an older backlog is given up (a machine that cannot '
            'keep up on average would only queue work)', D, fp_range=(0.0, 10.0)))
        self.declare_parameter('target', '', descriptor(
            "target name; '' = the anatomy's first target; 'random' = a random target per episode", S))
        self.declare_parameter('seed', 0, descriptor('seed of the initial-rotation (and random-target) generator',
                                                      N, int_range=(0, 2 ** 31 - 1)))
        self.declare_parameter('initial_rotation', float('nan'), descriptor(
            'initial wire rotation (rad); NaN = random in [-pi, pi) per episode from the seeded generator', D))
        self.declare_parameter('max_episode_time', 0.0, descriptor(
            'episode time limit (s of sim time); 0 = 0.15 s per mm of path to the target, at least 5 s', D,
            fp_range=(0.0, 3600.0)))
        self.declare_parameter('command_timeout', 0.5, descriptor(
            'sim seconds without a command after which the velocities are zeroed', D, fp_range=(0.0, 60.0)))
        self.declare_parameter('max_push_force', 1.9, descriptor(
            'proximal push (N) above which insertion stops and the wire retracts; 0 = off', D,
            fp_range=(0.0, 100.0)))
        self.declare_parameter('max_insertion_speed', 0.05, descriptor(
            'fastest insertion command the device takes (m/s)', D, fp_range=(0.001, 1.0)))
        self.declare_parameter('max_rotation_speed', 4.0 * math.pi, descriptor(
            'fastest rotation command the device takes (rad/s)', D, fp_range=(0.01, 100.0)))
        self.declare_parameter('max_jammed_steps', MAX_JAMMED_STEPS, descriptor(
            'non-converged simulator steps in a row that end the episode early as a timeout (a jammed wire)', N,
            int_range=(1, 100_000)))

        self.declare_parameter('fbg', True, descriptor(
            'publish fbg/strain and guidewire/introducer_pose every step', ParameterType.PARAMETER_BOOL))
        self.declare_parameter('fbg_sensor', 'legacy-dense', descriptor(
            'shape sensor in the wire: legacy-dense | fbg-array | ofdr', S, choices=FBG_SENSORS))
        self.declare_parameter('fbg_noise', float('nan'), descriptor(
            "sensor noise override: pm (arrays) or microstrain (ofdr); NaN = the preset's", D))

        p = {name: self.get_parameter(name).value for name in (
            'anatomy', 'motion', 'wire', 'dt', 'rate_factor', 'max_catch_up_steps', 'max_catch_up_backlog',
            'target', 'seed',
            'initial_rotation',
            'max_episode_time', 'command_timeout', 'max_push_force', 'max_insertion_speed', 'max_rotation_speed',
            'max_jammed_steps', 'fbg', 'fbg_sensor', 'fbg_noise')}
        if p['motion'] not in MOTIONS:
            raise ValueError(f"motion must be one of {', '.join(MOTIONS)}, got {p['motion']!r}")
        if p['wire'] not in WIRE_CHOICES:
            raise ValueError(f"wire must be one of {', '.join(WIRE_CHOICES)}, got {p['wire']!r}")
        self.params = p

        from guidewire_sim.core.physics.simulator import SimConfig, Simulator
        self.tree = build_tree(p['anatomy'], int(p['seed']))
        wire_name, why = choose_wire(p['anatomy'], self.tree, p['wire'])
        wire = WIRES[wire_name]
        names = [t.name for t in self.tree.targets]
        if p['target'] not in ('', 'random') and p['target'] not in names:
            raise ValueError(f"target {p['target']!r} is not in the anatomy (targets: {names})")
        self.rng = np.random.default_rng(int(p['seed']))
        self.sim = Simulator(make_motion(self.tree, p['motion']), wire=wire, config=SimConfig(dt_s=float(p['dt'])))
        self.fbg = None
        if p['fbg']:
            from guidewire_sim.core.sensors.models import make_sensor, sensor_config, with_noise
            if p['fbg_sensor'] not in FBG_SENSORS:
                raise ValueError(f"fbg_sensor must be one of {', '.join(FBG_SENSORS)}, got {p['fbg_sensor']!r}")
            model = sensor_config(p['fbg_sensor'])
            if math.isfinite(float(p['fbg_noise'])):
                if float(p['fbg_noise']) < 0:
                    raise ValueError(f"fbg_noise must be >= 0, got {p['fbg_noise']}")
                model = with_noise(model, float(p['fbg_noise']))
            self.fbg = make_sensor(model, wire, int(p['seed']))
        self.moving = float(self.sim.motion.max_displacement_mm) > 0.0

        self.pub_clock = self.create_publisher(conv.Clock, '/clock', qos.CLOCK)
        self.pub_joints = self.create_publisher(conv.JointState, '/joint_states', qos.JOINT_STATES)
        self.pub_shape = self.create_publisher(conv.Path, 'guidewire/shape_truth', qos.SHAPE)
        self.pub_centerlines = self.create_publisher(conv.MarkerArray, 'vessels/centerlines_truth', qos.CENTERLINES)
        self.pub_target = self.create_publisher(conv.PointStamped, 'navigation/target', qos.TARGET)
        self.pub_episode = self.create_publisher(conv.DiagnosticArray, 'navigation/episode', qos.EPISODE)
        if self.fbg is not None:
            self.pub_strain = self.create_publisher(fbg_msgs.PointCloud2, 'fbg/strain', qos.FBG_STRAIN)
            self.pub_introducer = self.create_publisher(fbg_msgs.PoseStamped, 'guidewire/introducer_pose',
                                                        qos.INTRODUCER)
        self.sub_commands = self.create_subscription(Float64MultiArray, 'guidewire_controller/commands',
                                                     self._on_command, qos.COMMANDS)

        self.safety = DeviceSafety(SafetyConfig(
            command_timeout_s=float(p['command_timeout']), max_insertion_mm_s=float(p['max_insertion_speed']) / conv.MM,
            max_rotation_rad_s=float(p['max_rotation_speed']), max_push_force_n=float(p['max_push_force'])))
        self.pub_device = self.create_publisher(conv.DiagnosticArray, 'device/diagnostics', qos.DIAGNOSTICS)
        self._safety_state = None
        self._safety_report_s = -math.inf
        self.bad_commands = 0
        self.episode = -1
        self.judge: EpisodeJudge | None = None
        self.episode_start_s = 0.0
        self._centerlines_points = None
        self._centerlines_time_s = -math.inf
        self._start_episode(reset=False)

        period = float(p['dt']) / float(p['rate_factor'])
        self.tick_clock = CatchUpClock(period, int(p['max_catch_up_steps']),
                                       max_backlog_s=float(p['max_catch_up_backlog']))
        self.steps_taken = 0
        self.timer = self.create_timer(period, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"guidewire_sim_node ready: anatomy={self.tree.name} ({len(self.tree.branches)} branches), "
            f"motion={p['motion']}, wire={wire_name} ({why}), fbg={p['fbg_sensor'] if self.fbg else 'off'}, "
            f"dt={p['dt']} s, rate_factor={p['rate_factor']}, "
            f"step period {period * 1e3:.2f} ms wall, catch-up up to {self.tick_clock.max_catch_up} steps")

    # ---------------------------------------------------------------------------------- episodes
    def _pick_target(self) -> str | None:
        names = [t.name for t in self.tree.targets]
        if not names:
            return None
        if self.params['target'] == 'random':
            return names[int(self.rng.integers(len(names)))]
        return self.params['target'] or names[0]

    def _start_episode(self, reset: bool = True) -> None:
        rot = float(self.params['initial_rotation'])
        if not math.isfinite(rot):
            rot = float(self.rng.uniform(-math.pi, math.pi))
        target = self._pick_target()
        self.judge = EpisodeJudge(self.tree, target, float(self.params['max_episode_time']))
        state = self.sim.reset(initial_rotation_rad=rot, time_s=self.sim.time_s) if reset else \
            self.sim.reset(initial_rotation_rad=rot)
        self.episode += 1
        if reset:
            self.safety.release()
        if self.fbg is not None:    # an episode's FBG noise depends on its own seed only
            self.fbg.reset(int(self.params['seed']) * 1_000_003 + self.episode)
        self.episode_start_s = self.sim.time_s
        self.jam = JamWatch(int(self.params['max_jammed_steps']))
        t = self.sim.time_s
        self._publish_centerlines(t, force=True)
        self._publish_target(t)
        self.pub_episode.publish(conv.episode_status(
            t, self.episode, target or '', 'running', anatomy=self.tree.name,
            extra={'time_s': 0.0, 'insertion_m': state.insertion_mm * conv.MM, 'initial_rotation': rot,
                   'time_limit_s': self.judge.time_limit_s}))
        self.get_logger().info(f'episode {self.episode}: target {target}, initial rotation {rot:.3f} rad, '
                               f'time limit {self.judge.time_limit_s:.1f} s')

    def _publish_target(self, t_s: float) -> None:
        point = self.judge.target_point_mm(self.sim.centerline_points_now() if self.moving else None)
        if point is not None:
            self.pub_target.publish(conv.point_stamped(t_s, point))

    def _publish_centerlines(self, t_s: float, force: bool = False) -> bool:
        pts = self.sim.centerline_points_now()
        if not force:
            if t_s - self._centerlines_time_s < CENTERLINE_MIN_PERIOD_S:
                return False
            if float(np.abs(pts - self._centerlines_points).max()) <= CENTERLINE_MOVE_MM:
                return False
        by_id = self.judge.branches_at(pts)
        branches = [conv.BranchLine(b.id, by_id[b.id], b.radius) for b in self.tree.branches]
        self.pub_centerlines.publish(conv.centerline_markers(t_s, branches))
        self._centerlines_points = np.array(pts, copy=True)
        self._centerlines_time_s = t_s
        return True

    # ---------------------------------------------------------------------------------- callbacks
    def _on_command(self, msg: Float64MultiArray) -> None:
        try:
            self.safety.accept(self.sim.time_s, *conv.parse_command(msg))
        except (conv.CommandError, TypeError, ValueError) as exc:
            self.bad_commands += 1
            self.get_logger().warning(f'ignoring command on guidewire_controller/commands: {exc} '
                                      f'({self.bad_commands} ignored so far)', throttle_duration_sec=THROTTLE_S)
            return

    def _on_timer(self) -> None:
        """One step, plus up to ``max_catch_up_steps`` more while ticks are behind the wall clock (late ticks, an
        episode reset): :class:`~guidewire_common.core.tick_clock.CatchUpClock`."""
        for _ in range(self.tick_clock.steps_at(time.monotonic())):
            self._step_once()
            self.steps_taken += 1

    def destroy_node(self) -> None:
        self.get_logger().info(f'guidewire_sim_node: {self.steps_taken} steps to t={self.sim.time_s:.2f} s, '
                               f'{self.tick_clock.dropped_steps} steps dropped behind the wall clock')
        super().destroy_node()

    def _step_once(self) -> None:
        sim = self.sim
        state = sim.state
        safe = self.safety.apply(sim.time_s, state.proximal_force_n if state is not None else 0.0)
        self._report_safety(safe)
        v, w = safe.insertion_mm_s, safe.rotation_rad_s
        try:
            result = sim.step(v, w)
        except Exception as exc:   # noqa: BLE001 - a physics failure must never take the node down
            self.get_logger().error(f'simulator step failed at t={sim.time_s:.3f} s: {exc!r}',
                                    throttle_duration_sec=THROTTLE_S)
            return
        if not result.converged:
            self.get_logger().warning(f'step at t={sim.time_s:.3f} s did not converge (substeps {result.substeps}); '
                                      f'command not applied ({sim.failed_steps} so far this episode)',
                                      throttle_duration_sec=THROTTLE_S)
        state = result.state
        t = sim.time_s
        self.pub_clock.publish(conv.clock(t))
        self.pub_joints.publish(conv.joint_state(t, state.insertion_mm, state.rotation_rad, result.applied,
                                                 state.proximal_force_n, state.proximal_torque_nmm))
        self.pub_shape.publish(conv.shape_path_bytes(t, state.positions_mm, state.frames, state.first_free_node))
        if self.fbg is not None:
            self._publish_fbg(t, state)
        pts = sim.centerline_points_now() if self.moving else None
        if self.moving and self._publish_centerlines(t):
            self._publish_target(t)
        verdict = self.judge.evaluate(state.tip_mm, state.out_of_vessel, t - self.episode_start_s, pts)
        verdict = self.jam.update(verdict, result.converged, sim.config.dt_s)
        if verdict.outcome != 'running':
            self._end_episode(verdict, state, t)

    def _report_safety(self, safe) -> None:
        t = self.sim.time_s
        changed = safe.state != self._safety_state
        if changed and safe.state != 'ok':
            self.get_logger().warning(f'device safety: {safe.state} ({safe.reason})', throttle_duration_sec=0.5)
        elif changed and self._safety_state is not None:
            self.get_logger().info('device safety: ok (following commands)')
        if not (changed or t - self._safety_report_s >= 1.0):
            return
        self._safety_state, self._safety_report_s = safe.state, t
        level = conv.DiagnosticStatus.OK if safe.state == 'ok' else conv.DiagnosticStatus.WARN
        values = {'state': safe.state, 'reason': safe.reason, 'bad_commands': str(self.bad_commands)}
        status = conv.DiagnosticStatus(level=level, name='device: safety', message=safe.state,
                                       hardware_id='guidewire_sim_node',
                                       values=[conv.KeyValue(key=k, value=v) for k, v in values.items()])
        self.pub_device.publish(conv.DiagnosticArray(header=conv.header(t, ''), status=[status]))

    def _publish_fbg(self, t_s: float, state) -> None:
        sample = self.fbg.measure(state)
        self.pub_strain.publish(fbg_msgs.strain_cloud(t_s, sample.tip_distance_mm, sample.wavelength_shift_pm))
        # the fibre's known pose is the middle of the last edge inside the (straight) introducer: carried
        # along the introducer's axis to where the wire leaves it (the insertion point)
        frame = sample.reference_frame
        exit_arc_mm = sample.tip_arc_length_mm - state.insertion_mm
        exit_mm = sample.reference_position_mm + (exit_arc_mm - sample.reference_arc_length_mm) * frame[:, 2]
        self.pub_introducer.publish(fbg_msgs.introducer_pose(t_s, exit_mm, frame))

    def _end_episode(self, verdict: Verdict, state, t_s: float) -> None:
        target = self.judge.target.name if self.judge.target is not None else ''
        self.pub_episode.publish(conv.episode_status(
            t_s, self.episode, target, verdict.outcome, reason=verdict.reason, anatomy=self.tree.name,
            extra={'time_s': round(t_s - self.episode_start_s, 6), 'insertion_m': state.insertion_mm * conv.MM}))
        self.get_logger().info(f'episode {self.episode}: {verdict.outcome} after {t_s - self.episode_start_s:.2f} s '
                               f'({verdict.reason})')
        self._start_episode(reset=True)


def main(args=None) -> int:
    return run_node(GuidewireSimNode, 'guidewire_sim_node', args)


if __name__ == '__main__':
    raise SystemExit(main())
