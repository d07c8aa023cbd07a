"""nav_policy_node: its message conversions (no graph), the node in-process with malformed input, and the closed
loop guidewire_sim_node -> nav_policy_node -> guidewire_sim_node over real DDS (subprocesses, own domain)."""
import math
import time

import numpy as np
import pytest
from ros_helpers import spin_until, wait_for_publisher_count, wait_for_subscription_count

#: a node's first publisher can take long to appear in a fresh clone on a loaded 2-core machine (numba's first
#: compilation of the simulator; the policy's torch import): test_guidewire_sim_node.NODE_START_TIMEOUT_S
NODE_START_TIMEOUT_S = 120.0
REMAPS = ['-r', 'guidewire/tip_shape:=guidewire/shape_truth', '-r', 'vessels/centerlines:=vessels/centerlines_truth']


def _ybif():
    from guidewire_sim.core.anatomy.ct_trees import build_anatomy
    return build_anatomy('ybif')


def _markers(tree, points_by_branch=None, t_s=1.0):
    from guidewire_common.ros.conversions import centerline_markers

    class B:
        def __init__(self, b, pts):
            self.id, self.points, self.radius = b.id, pts, b.radius
    pts = points_by_branch or {b.id: b.points for b in tree.branches}
    return centerline_markers(t_s, [B(b, pts[b.id]) for b in tree.branches])


def _node_io(ros_node):
    """The test's side of nav_policy_node's topics: (commands received, their subscription, publishers of the
    tip shape, centerlines and target)."""
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Path
    from std_msgs.msg import Float64MultiArray
    from visualization_msgs.msg import MarkerArray

    from guidewire_common.ros import qos
    commands = []
    sub = ros_node.create_subscription(Float64MultiArray, 'guidewire_controller/commands', commands.append,
                                       qos.COMMANDS)
    return (commands, sub, ros_node.create_publisher(Path, 'guidewire/tip_shape', qos.SHAPE),
            ros_node.create_publisher(MarkerArray, 'vessels/centerlines', qos.CENTERLINES),
            ros_node.create_publisher(PointStamped, 'navigation/target', qos.TARGET))


# ------------------------------------------------------------------------------------------------ conversions
@pytest.mark.unit
def test_centerline_markers_to_points_round_trip_and_errors():
    from nav_policy.ros.conversions import InputError, centerline_points_mm
    tree = _ybif()
    np.testing.assert_allclose(centerline_points_mm(_markers(tree), tree), tree.all_points(), atol=1e-9)
    msg = _markers(tree)
    msg.markers = msg.markers[::-1]                 # any order of the markers
    np.testing.assert_allclose(centerline_points_mm(msg, tree), tree.all_points(), atol=1e-9)
    missing = _markers(tree)
    missing.markers.pop(1)
    with pytest.raises(InputError, match='lack branch'):
        centerline_points_mm(missing, tree)
    short = _markers(tree)
    short.markers[0].points.pop()
    with pytest.raises(InputError, match='points, the anatomy'):
        centerline_points_mm(short, tree)
    bad = _markers(tree)
    bad.markers[0].points[3].y = math.nan
    with pytest.raises(InputError, match='NaN'):
        centerline_points_mm(bad, tree)
    frame = _markers(tree)
    frame.markers[0].header.frame_id = 'map'
    with pytest.raises(InputError, match='frame'):
        centerline_points_mm(frame, tree)


@pytest.mark.unit
def test_branch_slices_split_a_flat_point_array_into_the_markers_the_decoder_reads_back():
    """What fluoro_motion_node publishes (a ``BranchLine`` per ``branch_slices``) decodes to the same points."""
    from guidewire_common.ros.conversions import BranchLine, branch_slices, centerline_markers
    from nav_policy.ros.conversions import centerline_points_mm
    tree = _ybif()
    pts = tree.all_points() + np.array([1.0, -2.0, 3.0])
    slices = branch_slices(tree)
    assert [bid for bid, _ in slices] == [b.id for b in tree.branches]
    assert [sl.stop - sl.start for _, sl in slices] == [len(b.points) for b in tree.branches]
    assert slices[0][1].start == 0 and slices[-1][1].stop == len(pts)
    msg = centerline_markers(0.5, [BranchLine(bid, pts[sl], 1.0) for bid, sl in slices])
    np.testing.assert_allclose(centerline_points_mm(msg, tree), pts, atol=1e-9)


@pytest.mark.unit
def test_shape_target_joint_and_command_conversions():
    from sensor_msgs.msg import JointState

    from guidewire_common.ros.conversions import parse_command, point_stamped, shape_path
    from nav_policy.ros.conversions import InputError, command, insertion_mm, point_mm, shape_mm
    pos = np.stack([np.zeros(5), np.zeros(5), np.arange(5) * 2.0], axis=1)
    path = shape_path(0.5, pos, np.repeat(np.eye(3)[None], 4, axis=0))
    np.testing.assert_allclose(shape_mm(path), pos, atol=1e-9)
    path.poses[2].pose.position.x = math.inf
    with pytest.raises(InputError, match='NaN'):
        shape_mm(path)
    path.poses = []
    with pytest.raises(InputError, match='no poses'):
        shape_mm(path)
    np.testing.assert_allclose(point_mm(point_stamped(0.0, [1.0, -2.0, 30.0])), [1.0, -2.0, 30.0], atol=1e-9)
    js = JointState(name=['rotation', 'insertion'], position=[0.3, 0.042])
    assert insertion_mm(js) == pytest.approx(42.0)
    with pytest.raises(InputError, match="no 'insertion'"):
        insertion_mm(JointState(name=['rotation'], position=[0.0]))
    with pytest.raises(InputError, match='fewer positions'):
        insertion_mm(JointState(name=['insertion'], position=[]))
    v, w = parse_command(command(12.5, -3.0))          # the simulator reads what the controller writes
    assert v == pytest.approx(12.5) and w == pytest.approx(-3.0)


# ------------------------------------------------------------------------------------------------ node in-process
@pytest.mark.ros
def test_node_commands_from_its_inputs_and_drops_malformed_ones(ros_context, ros_node):
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import MarkerArray

    from guidewire_common.ros.conversions import point_stamped, shape_path
    from nav_policy.ros.nav_policy_node import NavPolicyNode

    tree = _ybif()
    commands, sub, pub_shape, pub_cl, pub_target = _node_io(ros_node)
    node = NavPolicyNode(context=ros_context, parameter_overrides=[
        Parameter('anatomy', value='ybif'), Parameter('policy', value='rule:-0.15')])
    try:
        ros_node.executor.add_node(node)
        wait_for_publisher_count(sub, 1, timeout_s=NODE_START_TIMEOUT_S)
        for pub in (pub_shape, pub_cl, pub_target):
            wait_for_subscription_count(pub, 1, timeout_s=10)
        p0, d = tree.insertion.point, tree.insertion.direction
        step, inserted_mm = [0], [10.0]

        def shape(nan=False):      # a straight wire 1 mm further in at every message, 0.01 s apart
            step[0] += 1
            inserted_mm[0] += 1.0
            pos = p0 + np.outer(np.linspace(0.0, inserted_mm[0], 6), d)
            if nan:
                pos[2, 0] = math.nan
            return shape_path(0.01 * step[0], pos, np.repeat(np.eye(3)[None], 5, axis=0))

        # no target yet: nothing is commanded
        pub_shape.publish(shape())
        spin_until(lambda: node.steps == 0 and node._last_tip_mm is not None, 10, ros_node, 'the first shape')
        assert not commands
        pub_cl.publish(_markers(tree))
        pub_target.publish(point_stamped(0.0, tree.targets[1].point))
        spin_until(lambda: node._target_name == tree.targets[1].name, 10, ros_node, 'the target')

        def command_after(msg):
            n = len(commands)
            pub_shape.publish(msg)
            return spin_until(lambda: len(commands) > n, 10, ros_node, 'a command')

        command_after(shape())
        v, w = commands[-1].data
        assert len(commands[-1].data) == 2 and 0.0 < v < 0.1 and math.isfinite(w)      # m/s forward
        # malformed input: dropped with a warning, the node keeps going on the next good message
        for bad in (lambda: pub_shape.publish(shape(nan=True)),
                    lambda: pub_cl.publish(MarkerArray()),
                    lambda: pub_target.publish(point_stamped(0.0, [500.0, 0.0, 0.0]))):
            before = node.dropped
            bad()
            spin_until(lambda before=before: node.dropped > before, 10, ros_node, "a dropped message")
        assert node._target_name == tree.targets[1].name and node.controller.target == tree.targets[1].name
        for _ in range(11):
            command_after(shape())
        assert node.episodes == 1 and node.controller.steps == 12
        # the wire back at the insertion point (a new episode in the simulator): the controller restarts
        inserted_mm[0] = 3.0
        for _ in range(3):
            command_after(shape())
        assert node.episodes == 2 and node.controller.steps == 3
    finally:
        if node.executor is not None:
            node.executor.remove_node(node)
        node.destroy_node()


# ------------------------------------------------------------------------------------------------ closed loop
@pytest.mark.ros
def test_closed_loop_with_the_simulator_reaches_the_targets(start_process, ros_node):
    """The shipped policy, as a node on the simulator's truth topics, drives the simulated wire to random
    targets of the Y: three episodes in a row, each a success (15 of 15 when measured; a blind or
    mis-signed controller reaches the one target of the two that its initial roll gives it, about half)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros import qos
    from guidewire_common.ros.conversions import episode_fields
    episodes, commands = [], []
    sub_ep = ros_node.create_subscription(DiagnosticArray, 'navigation/episode', episodes.append, qos.EPISODE)
    sub_cmd = ros_node.create_subscription(Float64MultiArray, 'guidewire_controller/commands', commands.append,
                                           qos.COMMANDS)
    nav = start_process(['nav_policy_node', '--ros-args', '-p', 'anatomy:=ybif', *REMAPS], name='nav_policy_node')
    wait_for_publisher_count(sub_cmd, 1, timeout_s=NODE_START_TIMEOUT_S)
    nav.wait_for_output('nav_policy_node ready', timeout_s=NODE_START_TIMEOUT_S)
    sim = start_process(['guidewire_sim_node', '--ros-args', '-p', 'anatomy:=ybif', '-p', 'target:=random',
                         '-p', 'seed:=3'], name='guidewire_sim_node')
    wait_for_publisher_count(sub_ep, 1, timeout_s=NODE_START_TIMEOUT_S)
    t0 = time.monotonic()

    def ended():
        out = [f for f in map(episode_fields, episodes) if f['outcome'] != 'running']
        return out if len(out) >= 3 else None

    done = spin_until(ended, timeout_s=90, node=ros_node, what='three episode outcomes')
    outcomes = [(f['target'], f['outcome'], f['reason']) for f in done[:3]]
    assert all(o == 'success' for _, o, _ in outcomes), outcomes
    rot = np.array([c.data[1] for c in commands])
    assert np.any(np.abs(rot) > 0.5) and np.all(np.abs(rot) <= 2 * math.pi + 1e-9)
    assert nav.alive and sim.alive
    assert 'dropping' not in nav.output()
    assert nav.stop() == 0 and sim.stop() == 0
    assert time.monotonic() - t0 < 90


@pytest.mark.ros
def test_node_rejects_a_missing_policy_file(start_process, tmp_path):
    proc = start_process(['nav_policy_node', '--ros-args', '-p', f'policy:={tmp_path / "missing.zip"}'])
    assert proc.wait(60) == 2
    assert 'cannot start' in proc.output() and 'policy file not found' in proc.output()


def _learned_policy_file(path):
    """An (untrained) learned-insertion SAC policy saved as gwnav policy learn saves one (small networks)."""
    from nav_policy.core.env import EnvConfig, GuidewireNavEnv
    from nav_policy.core.learned_insertion import LearnedInsertion
    from nav_policy.core.policies import LEARNED_INTERFACE_ATTRIBUTE
    from nav_policy.core.training import SacConfig, make_sac
    env = GuidewireNavEnv(config=EnvConfig(learned=LearnedInsertion(action_repeat=4)))
    model = make_sac(SacConfig(net_arch=(16, 16), update='sb3', buffer_size=256, batch_size=32), env)
    setattr(model, LEARNED_INTERFACE_ATTRIBUTE, LearnedInsertion(action_repeat=4).to_dict())
    model.save(path)
    return path


@pytest.mark.ros
def test_node_runs_a_learned_insertion_policy(ros_context, ros_node, tmp_path):
    """A policy of gwnav policy learn commands insertion and rotation itself on the node (no driver): each
    decision held for its action repeat, within the interface's speed limits."""
    from rclpy.parameter import Parameter

    from guidewire_common.ros.conversions import point_stamped, shape_path
    from nav_policy.ros.nav_policy_node import NavPolicyNode

    tree = _ybif()
    policy = _learned_policy_file(tmp_path / 'learned.zip')
    commands, sub, pub_shape, pub_cl, pub_target = _node_io(ros_node)
    node = NavPolicyNode(context=ros_context, parameter_overrides=[
        Parameter('anatomy', value='ybif'), Parameter('policy', value=str(policy))])
    try:
        assert node.controller.config.learned is not None
        ros_node.executor.add_node(node)
        wait_for_publisher_count(sub, 1, timeout_s=NODE_START_TIMEOUT_S)
        for pub in (pub_shape, pub_cl, pub_target):
            wait_for_subscription_count(pub, 1, timeout_s=10)
        pub_cl.publish(_markers(tree))
        pub_target.publish(point_stamped(0.0, tree.targets[0].point))
        spin_until(lambda: node._target_name == tree.targets[0].name, 10, ros_node, 'the target')
        p0, d = tree.insertion.point, tree.insertion.direction
        for k in range(8):
            n = len(commands)
            pos = p0 + np.outer(np.linspace(0.0, 12.0 + 0.2 * k, 6), d)
            pub_shape.publish(shape_path(0.01 * (k + 1), pos, np.repeat(np.eye(3)[None], 5, axis=0)))
            spin_until(lambda n=n: len(commands) > n, 10, ros_node, 'a command')
        data = np.array([c.data for c in commands[-8:]])
        assert np.all(np.abs(data[:, 0]) <= 0.020 + 1e-12) and np.all(np.abs(data[:, 1]) <= 2 * math.pi + 1e-9)
        np.testing.assert_array_equal(data[0], data[3])      # one decision over 4 control periods
        np.testing.assert_array_equal(data[4], data[7])
    finally:
        if node.executor is not None:
            node.executor.remove_node(node)
        node.destroy_node()
