"""guidewire_sim_node: message conversions and the episode judge (no graph), and the node over real DDS
(a subprocess in the session's own domain, localhost only, via the shared fixtures)."""
import math
import time

import numpy as np
import pytest
from ros_helpers import spin_until, wait_for_publisher_count, wait_for_subscription_count

NODE_CMD = ['guidewire_sim_node', '--ros-args', '-p', 'anatomy:=ybif', '-p', 'rate_factor:=4.0']
SPEED_M_S = 0.02
#: the node's first publisher once took over 30 s to appear in a fresh clone on a loaded 2-core machine (CI,
#: 2026-12-14; probably numba's first compilation of the simulator, with no cache yet): allow this long
NODE_START_TIMEOUT_S = 120.0


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _ybif():
    from guidewire_sim.core.anatomy.ct_trees import build_anatomy
    return build_anatomy('ybif')


# ------------------------------------------------------------------------------------------------ conversions
@pytest.mark.unit
def test_quaternion_from_frame_known_rotations():
    from guidewire_common.ros.conversions import quaternions_from_frames
    np.testing.assert_allclose(quaternions_from_frames(np.eye(3)), [0, 0, 0, 1], atol=1e-12)
    # 90 deg about z: m1 = y, m2 = -x, t = z
    q = quaternions_from_frames(_rot([0, 0, 1], math.pi / 2))
    np.testing.assert_allclose(q, [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)], atol=1e-12)
    # 180 deg about x (trace -1: the branch that is unstable for the naive formula)
    q = quaternions_from_frames(np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(np.abs(q), [1, 0, 0, 0], atol=1e-12)


@pytest.mark.unit
def test_quaternion_round_trip_many_frames():
    from guidewire_common.ros.conversions import quaternions_from_frames, rotation_from_quaternion
    rng = np.random.default_rng(3)
    frames = np.array([_rot(rng.normal(size=3), a) for a in rng.uniform(-math.pi, math.pi, 200)]
                      + [_rot(rng.normal(size=3), math.pi) for _ in range(20)])
    q = quaternions_from_frames(frames)
    assert q.shape == (len(frames), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 3] >= 0)
    for f, qq in zip(frames, q):
        np.testing.assert_allclose(rotation_from_quaternion(qq), f, atol=1e-9)
    # one frame takes the scalar path: the same quaternion as the batch's, bit for bit
    np.testing.assert_array_equal(np.array([quaternions_from_frames(f) for f in frames]), q)


@pytest.mark.unit
def test_shape_path_in_metres_with_material_frames():
    from guidewire_common.ros.conversions import path_positions_m, quaternions_from_frames, shape_path, to_seconds
    n = 6
    pos_mm = np.stack([np.zeros(n + 1), np.zeros(n + 1), np.arange(n + 1) * 2.0 - 5.0], axis=1)
    frames = np.array([_rot([0, 0, 1], 0.1 * i) for i in range(n)])
    path = shape_path(1.25, pos_mm, frames, first_free_node=2)
    assert path.header.frame_id == 'patient' and to_seconds(path.header.stamp) == pytest.approx(1.25)
    assert len(path.poses) == n + 1 - 2
    np.testing.assert_allclose(path_positions_m(path), pos_mm[2:] * 1e-3, atol=1e-15)
    quats = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                      for p in path.poses])
    np.testing.assert_allclose(quats[:-1], quaternions_from_frames(frames[2:]), atol=1e-12)
    np.testing.assert_allclose(quats[-1], quaternions_from_frames(frames[-1]), atol=1e-12)   # tip: last edge
    assert all(p.header.frame_id == 'patient' for p in path.poses)
    with pytest.raises(ValueError):
        shape_path(0.0, pos_mm, frames[:-1])


@pytest.mark.unit
def test_joint_state_command_and_stamp_conversions():
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros.conversions import CommandError, joint_state, parse_command, stamp
    js = joint_state(2.5, 40.0, 1.5, (20.0, -0.5), 0.25, 3.0)
    assert list(js.name) == ['insertion', 'rotation']
    np.testing.assert_allclose(js.position, [0.04, 1.5])
    np.testing.assert_allclose(js.velocity, [0.02, -0.5])
    np.testing.assert_allclose(js.effort, [0.25, 0.003])
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (2, 500_000_000)
    assert (stamp(0.01).sec, stamp(0.01).nanosec) == (0, 10_000_000)
    assert parse_command(Float64MultiArray(data=[0.02, -1.0])) == (pytest.approx(20.0), -1.0)
    for bad in ([0.02], [0.02, 0.0, 1.0], [float('nan'), 0.0], [0.0, float('inf')], []):
        with pytest.raises(CommandError):
            parse_command(Float64MultiArray(data=bad))


@pytest.mark.unit
def test_centerline_markers_target_and_episode_messages():
    from visualization_msgs.msg import Marker

    from guidewire_common.ros.conversions import centerline_markers, episode_fields, episode_status, point_stamped
    tree = _ybif()
    ma = centerline_markers(0.0, tree.branches)
    assert [m.id for m in ma.markers] == [b.id for b in tree.branches]
    for m, b in zip(ma.markers, tree.branches):
        assert m.type == Marker.LINE_STRIP and m.header.frame_id == 'patient'
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in m.points], b.points * 1e-3, atol=1e-15)
        assert m.scale.x == pytest.approx(2 * b.radius.mean() * 1e-3)
    ps = point_stamped(0.0, tree.targets[0].point)
    np.testing.assert_allclose([ps.point.x, ps.point.y, ps.point.z], tree.targets[0].point * 1e-3)
    msg = episode_status(3.0, 4, 'T2', 'failure', reason='wrong branch', extra={'time_s': 1.5})
    assert msg.status[0].message == 'failure'
    assert episode_fields(msg) == {'episode': '4', 'target': 'T2', 'outcome': 'failure', 'reason': 'wrong branch',
                                   'time_s': '1.5'}
    with pytest.raises(ValueError):
        episode_status(0.0, 0, 'T1', 'crashed')


@pytest.mark.unit
def test_a_jammed_wire_is_an_early_timeout_that_says_why():
    from guidewire_sim.core.episode import MAX_JAMMED_STEPS, jammed_verdict
    v = jammed_verdict(MAX_JAMMED_STEPS, 0.01)
    assert v.outcome == 'timeout'
    assert v.reason == 'wire jammed: no converged simulator step for 50 steps (0.50 s); ended early'


@pytest.mark.unit
def test_episode_judge_outcomes_on_ybif():
    from guidewire_sim.core.episode import EpisodeJudge
    tree = _ybif()
    t1, t2 = tree.target('T1'), tree.target('T2')
    judge = EpisodeJudge(tree, 'T1', 0.0)
    assert judge.path == [0, 1] and judge.time_limit_s >= 5.0
    assert judge.evaluate(tree.insertion.point, False, 0.0).outcome == 'running'
    assert judge.evaluate(t1.point, False, 1.0).outcome == 'success'
    assert judge.evaluate(t2.point, False, 1.0).outcome == 'failure'          # deep in the other branch
    b2 = tree.branch(2).points
    junction = b2[0]
    just_in = junction + 0.5 * (b2[1] - b2[0]) / np.linalg.norm(b2[1] - b2[0])
    assert judge.evaluate(just_in, False, 1.0).outcome == 'running'           # within one diameter: no verdict
    assert judge.evaluate(tree.insertion.point, True, 1.0).outcome == 'failure'   # left the vessel
    assert judge.evaluate(tree.insertion.point, False, judge.time_limit_s).outcome == 'timeout'
    # moved vessels: the target moves with its branch
    shifted = tree.all_points() + np.array([3.0, 0.0, 0.0])
    assert judge.evaluate(t1.point + [3.0, 0.0, 0.0], False, 1.0, shifted).outcome == 'success'


# ------------------------------------------------------------------------------------------------ node over DDS
def _t(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def _moving_window(joint_states, span_s):
    """(first, last) JointStates of a stretch of >= span_s sim seconds with the wire advancing (no reset)."""
    start = None
    for prev, cur in zip(joint_states, joint_states[1:]):
        advancing = cur.velocity[0] > 0 and cur.position[0] >= prev.position[0]
        if not advancing:
            start = None
            continue
        if start is None:
            start = cur
        elif _t(cur.header.stamp) - _t(start.header.stamp) >= span_s:
            return start, cur
    return None


@pytest.mark.ros
def test_node_runs_publishes_si_and_survives_bad_commands(start_process, ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Path
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from visualization_msgs.msg import MarkerArray

    from guidewire_common.ros import qos

    tree = _ybif()
    proc = start_process(NODE_CMD, name='guidewire_sim_node')
    got = {k: [] for k in ('clock', 'joints', 'shape', 'centerlines', 'target', 'episode')}
    subs = [
        ros_node.create_subscription(Clock, '/clock', got['clock'].append, 50),
        ros_node.create_subscription(JointState, '/joint_states', got['joints'].append, qos.JOINT_STATES),
        ros_node.create_subscription(Path, 'guidewire/shape_truth', got['shape'].append, qos.SHAPE),
        ros_node.create_subscription(MarkerArray, 'vessels/centerlines_truth', got['centerlines'].append,
                                     qos.CENTERLINES),
        ros_node.create_subscription(PointStamped, 'navigation/target', got['target'].append, qos.TARGET),
        ros_node.create_subscription(DiagnosticArray, 'navigation/episode', got['episode'].append, qos.EPISODE),
    ]
    cmd_pub = ros_node.create_publisher(Float64MultiArray, 'guidewire_controller/commands', qos.COMMANDS)
    for sub in subs:
        wait_for_publisher_count(sub, 1, timeout_s=NODE_START_TIMEOUT_S)
    wait_for_subscription_count(cmd_pub, 1, timeout_s=10)
    # the rest of the test, once the node is up (its start has its own allowance above), must not drag
    t_start = time.monotonic()

    last_sent = [0.0]

    def command(data, period_s=0.02):
        now = time.monotonic()
        if now - last_sent[0] >= period_s:
            cmd_pub.publish(Float64MultiArray(data=list(data)))
            last_sent[0] = now

    def advanced():
        command([SPEED_M_S, 0.0])
        # /clock is its own stream: wait for it to span 0.5 s too (it may lag the joint states by a step)
        clocks = [_t(c.clock) for c in got['clock']]
        if not clocks or clocks[-1] - clocks[0] < 0.5:
            return None
        return _moving_window(got['joints'], 0.5)

    first, last = spin_until(advanced, timeout_s=20, node=ros_node, what='0.5 s of sim time with the wire advancing')
    dt = _t(last.header.stamp) - _t(first.header.stamp)
    slope = (last.position[0] - first.position[0]) / dt
    assert 0.7 * SPEED_M_S <= slope <= 1.02 * SPEED_M_S, (slope, dt)
    assert last.velocity[0] == pytest.approx(SPEED_M_S, rel=1e-6)
    assert len(last.position) == len(last.velocity) == len(last.effort) == 2
    assert list(last.name) == ['insertion', 'rotation']
    assert 0.0 < last.position[0] < 0.1                      # metres, not millimetres

    # /clock advances
    clocks = [_t(c.clock) for c in got['clock']]
    assert clocks[-1] - clocks[0] >= 0.5 and clocks == sorted(clocks)

    # shape in metres, inside the anatomy's bounds
    shape = got['shape'][-1]
    assert shape.header.frame_id == 'patient' and len(shape.poses) >= 2
    pts = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in shape.poses])
    lo, hi = (b * 1e-3 for b in tree.bounds())
    assert np.all(pts >= lo - 1e-3) and np.all(pts <= hi + 1e-3), (pts.min(0), pts.max(0), lo, hi)
    quats = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                      for p in shape.poses])
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)

    # latched: centerlines (one LINE_STRIP per branch), target, episode
    markers = got['centerlines'][-1].markers
    assert sorted(m.id for m in markers) == sorted(b.id for b in tree.branches)
    for m in markers:
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in m.points], tree.branch(m.id).points * 1e-3, atol=1e-12)
    target = got['target'][-1]
    assert target.header.frame_id == 'patient'
    np.testing.assert_allclose([target.point.x, target.point.y, target.point.z], tree.targets[0].point * 1e-3)
    from guidewire_common.ros.conversions import episode_fields
    fields = episode_fields(got['episode'][-1])
    assert fields['target'] == tree.targets[0].name and fields['outcome'] in ('running', 'success', 'failure',
                                                                                 'timeout')

    # malformed commands: warned about and ignored; the node keeps stepping and publishing
    for bad in ([0.01, 0.0, 0.0], [float('nan'), 0.0]):
        cmd_pub.publish(Float64MultiArray(data=bad))
    proc.wait_for_output('ignoring command', timeout_s=10)
    n_before, t_before = len(got['clock']), _t(got['clock'][-1].clock)
    spin_until(lambda: len(got['clock']) > n_before + 20, timeout_s=10, node=ros_node, what='/clock after bad input')
    assert _t(got['clock'][-1].clock) > t_before and proc.alive

    assert proc.stop() == 0, proc.output()   # SIGINT: clean shutdown
    assert time.monotonic() - t_start < 60


@pytest.mark.ros
def test_node_rejects_a_missing_anatomy_file(start_process, tmp_path):
    proc = start_process(['guidewire_sim_node', '--ros-args', '-p', f'anatomy:={tmp_path / "missing.json"}'])
    assert proc.wait(30) == 2
    assert 'cannot start' in proc.output() and 'no such file' in proc.output()


@pytest.mark.ros
def test_node_ends_an_episode_early_when_the_wire_is_jammed(ros_context, ros_node):
    """A simulator that stops converging: after max_jammed_steps steps in a row the node publishes a timeout
    that says why and starts the next episode, instead of stepping a wire that cannot move until the limit."""
    import dataclasses

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.parameter import Parameter

    from guidewire_common.ros import qos
    from guidewire_common.ros.conversions import episode_fields
    from guidewire_sim.ros.guidewire_sim_node import GuidewireSimNode

    episodes = []
    sub = ros_node.create_subscription(DiagnosticArray, 'navigation/episode', episodes.append, qos.EPISODE)
    sim_node = GuidewireSimNode(context=ros_context, parameter_overrides=[
        Parameter('anatomy', value='ybif'), Parameter('rate_factor', value=10.0),
        Parameter('max_jammed_steps', value=5)])
    try:
        real_step = sim_node.sim.step
        sim_node.sim.step = lambda v, w: dataclasses.replace(real_step(v, w), converged=False)
        wait_for_publisher_count(sub, 1, timeout_s=NODE_START_TIMEOUT_S)   # matched before it steps at all
        ros_node.executor.add_node(sim_node)

        def ended():
            return [f for f in map(episode_fields, episodes) if f['outcome'] != 'running']

        first = spin_until(ended, timeout_s=30.0, node=ros_node, what='an episode outcome')[0]
    finally:
        if sim_node.executor is not None:
            sim_node.executor.remove_node(sim_node)
        sim_node.destroy_node()
    assert first['outcome'] == 'timeout' and first['episode'] == '0'
    assert first['reason'] == 'wire jammed: no converged simulator step for 5 steps (0.05 s); ended early'
    assert float(first['time_s']) == pytest.approx(0.05, abs=1e-6)
