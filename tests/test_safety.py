"""Fail-safe behaviour (issue 39): the device's safety layer (core) and, over real DDS, the command watchdog and
the force limit of ``guidewire_sim_node``, command validation, and the controller's hold on stale perception."""
from __future__ import annotations

import math

import numpy as np
import pytest
from ros_helpers import spin_until, wait_for_subscription_count

from guidewire_common.core.device_safety import DeviceSafety, SafetyConfig

# ------------------------------------------------------------------------------------------------ core


def test_watchdog_stops_from_the_first_step_after_the_timeout():
    s = DeviceSafety(SafetyConfig(command_timeout_s=0.5))
    assert s.apply(0.0, 0.0).state == 'watchdog'
    s.accept(1.0, 10.0, 1.0)
    assert (s.apply(1.5, 0.0).insertion_mm_s, s.state) == (10.0, 'ok')          # at the limit: still valid
    out = s.apply(1.51, 0.0)
    assert (out.insertion_mm_s, out.rotation_rad_s, out.state) == (0.0, 0.0, 'watchdog')
    s.accept(1.6, -5.0, 0.0)                                                   # commands again: follows them
    assert s.apply(1.61, 0.0).insertion_mm_s == -5.0


@pytest.mark.parametrize('v, w, match', [(math.nan, 0.0, 'non-finite'), (0.0, math.inf, 'non-finite'),
                                         (60.0, 0.0, 'insertion'), (0.0, -13.0, 'rotation')])
def test_invalid_commands_are_rejected_and_the_last_valid_one_expires(v, w, match):
    s = DeviceSafety(SafetyConfig(command_timeout_s=0.5))
    s.accept(0.0, 10.0, 0.5)
    with pytest.raises(ValueError, match=match):
        s.accept(0.1, v, w)
    assert s.apply(0.2, 0.0).insertion_mm_s == 10.0       # the valid one, until the watchdog ...
    assert s.apply(0.6, 0.0).state == 'watchdog'          # ... not replayed forever


def test_force_limit_retracts_then_holds_until_a_new_command():
    c = SafetyConfig(max_push_force_n=1.0, retract_mm=2.0, retract_speed_mm_s=5.0, command_timeout_s=10.0)
    s = DeviceSafety(c)
    s.accept(0.0, 20.0, 1.0)
    assert s.apply(0.01, 0.9).state == 'ok'
    out = s.apply(0.02, 1.2)
    assert (out.insertion_mm_s, out.rotation_rad_s, out.state) == (-5.0, 0.0, 'force_limit')
    t, retracted = 0.02, 0.0
    while s.apply(t, 0.0).state == 'force_limit':          # force gone: the retraction still completes
        retracted += 5.0 * 0.01
        t += 0.01
    assert retracted == pytest.approx(c.retract_mm, abs=0.06)
    assert s.apply(t + 0.5, 0.0).state == 'hold'           # the old command is not resumed
    s.accept(t + 0.6, 20.0, 0.0)
    assert s.apply(t + 0.61, 0.0).state == 'ok'
    assert s.apply(t + 0.62, 1.5).state == 'force_limit'   # pushing again trips it again
    s2 = DeviceSafety(c)
    s2.accept(0.0, -10.0, 0.0)
    assert s2.apply(0.01, 1.5).state == 'ok'               # pulling back is never blocked


# ------------------------------------------------------------------------------------------------ over DDS
SIM_CMD = ['guidewire_sim_node', '--ros-args', '-p', 'anatomy:=ybif', '-p', 'rate_factor:=2.0', '-p', 'fbg:=false',
           '-p', 'initial_rotation:=0.0', '-p', 'max_episode_time:=60.0']


def _sim_topics(ros_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros import qos
    got = {'joints': [], 'device': []}
    ros_node.create_subscription(JointState, '/joint_states', got['joints'].append, qos.JOINT_STATES)
    ros_node.create_subscription(DiagnosticArray, 'device/diagnostics', got['device'].append, qos.DIAGNOSTICS)
    pub = ros_node.create_publisher(Float64MultiArray, 'guidewire_controller/commands', qos.COMMANDS)
    return got, pub, Float64MultiArray


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def _device_states(got) -> list[str]:
    return [kv.value for m in got['device'] for s in m.status for kv in s.values if kv.key == 'state']


@pytest.mark.ros
def test_watchdog_over_dds_stops_the_wire_within_one_step_and_reports_it(start_process, ros_node):
    proc = start_process(SIM_CMD, name='guidewire_sim_node')
    got, pub, F64 = _sim_topics(ros_node)
    wait_for_subscription_count(pub, 1, timeout_s=120)
    spin_until(lambda: len(got['joints']) > 5, timeout_s=60, node=ros_node, what='joint states')
    sent = []
    for _ in range(30):                                    # 0.01 m/s for a while ...
        pub.publish(F64(data=[0.01, 0.0]))
        spin_until(lambda: True, timeout_s=0.05, node=ros_node)
        sent.append(_stamp(got['joints'][-1]))
    moving = spin_until(lambda: [j for j in got['joints'] if j.velocity[0] > 0.0], timeout_s=10, node=ros_node,
                        what='the wire advancing')
    last_moving = len(got['joints'])
    # ... then nothing: the first joint state with zero velocity comes at most one step after the timeout
    stopped = spin_until(lambda: [j for j in got['joints'][last_moving:] if j.velocity[0] == 0.0], timeout_s=10,
                         node=ros_node, what='the wire stopping')[0]
    moving_after = [j for j in got['joints'] if j.velocity[0] > 0.0]
    last_cmd_s = max(_stamp(j) for j in moving_after)      # the last step that still applied a command
    assert _stamp(stopped) - last_cmd_s == pytest.approx(0.01, abs=1e-6)
    assert moving and _stamp(stopped) <= sent[-1] + 0.5 + 0.01 + 0.05   # timeout + one step (+ delivery)
    spin_until(lambda: 'watchdog' in _device_states(got)[1:], timeout_s=10, node=ros_node,
               what='device/diagnostics: watchdog')
    assert proc.alive


@pytest.mark.ros
def test_invalid_commands_over_dds_are_ignored_and_warned(start_process, ros_node):
    proc = start_process(SIM_CMD, name='guidewire_sim_node')
    got, pub, F64 = _sim_topics(ros_node)
    wait_for_subscription_count(pub, 1, timeout_s=120)
    spin_until(lambda: len(got['joints']) > 5, timeout_s=60, node=ros_node, what='joint states')
    for data in ([math.nan, 0.0], [0.01], [0.01, 0.0, 1.0], [0.5, 0.0], [0.0, 50.0], []):
        pub.publish(F64(data=data))
    n = len(got['joints'])
    spin_until(lambda: len(got['joints']) > n + 60, timeout_s=20, node=ros_node, what='joint states after')
    assert all(j.velocity[0] == 0.0 and j.velocity[1] == 0.0 for j in got['joints'][n:])
    proc.wait_for_output(r'ignoring command on guidewire_controller/commands', timeout_s=10)
    assert proc.alive


def _dead_end_tree(path):
    """A 60 mm vessel tapering from 4 mm to 0.4 mm over its last 20 mm, its target just beyond the closed end: a
    wire pushed straight in reaches the end and can only push harder (measured in the simulator: ~1.4 N at the
    cap, while free navigation stays below 0.3 N)."""
    import json
    z = np.linspace(0.0, 60.0, 61)
    r = np.where(z < 40.0, 2.0, 2.0 - (z - 40.0) / 20.0 * 1.8)
    path.write_text(json.dumps({
        'format': 'guidewire-anatomy/1', 'name': 'dead-end',
        'insertion': {'point': [0, 0, 1.0], 'direction': [0, 0, 1]},
        'branches': [{'id': 0, 'parent': None, 'points': [[0.0, 0.0, float(v)] for v in z],
                      'radius': [float(v) for v in r]}],
        'targets': [{'name': 'END', 'branch': 0, 'point': [0.0, 0.0, 60.6]}]}))
    return path


@pytest.mark.ros
@pytest.mark.slow
def test_force_limit_over_dds_retracts_a_wire_pushed_into_a_dead_end(start_process, ros_node, tmp_path):
    tree = _dead_end_tree(tmp_path / 'dead_end.json')
    proc = start_process(['guidewire_sim_node', '--ros-args', '-p', f'anatomy:={tree}', '-p', 'fbg:=false',
                          '-p', 'max_push_force:=1.0',
                          '-p', 'rate_factor:=2.0', '-p', 'initial_rotation:=0.0', '-p', 'max_episode_time:=600.0'],
                         name='guidewire_sim_node')
    got, pub, F64 = _sim_topics(ros_node)
    wait_for_subscription_count(pub, 1, timeout_s=120)

    def pushed():
        pub.publish(F64(data=[0.02, 0.0]))
        return 'force_limit' in _device_states(got)
    spin_until(pushed, timeout_s=120, node=ros_node, what='the force limit')
    trip = next(m for m in got['device'] if any(kv.value == 'force_limit' for s in m.status for kv in s.values))
    t_trip = _stamp(trip)
    # the controller stops pushing: the device completes the retraction and holds
    spin_until(lambda: _stamp(got['joints'][-1]) > t_trip + 0.8, timeout_s=30, node=ros_node,
               what='the retraction')
    ins = np.array([(_stamp(j), j.position[0], j.effort[0]) for j in got['joints']])
    before = ins[ins[:, 0] <= t_trip + 1e-9]                             # the state the device judged ...
    after = ins[(ins[:, 0] > t_trip + 1e-9) & (ins[:, 0] <= t_trip + 0.8)]
    assert before[-1, 2] > 1.0                                           # ... pushed harder than the limit
    assert before[-1, 1] - after[:, 1].min() == pytest.approx(0.002, abs=0.0003)   # 2 mm back (m)
    assert _device_states(got)[-1] == 'hold'
    assert proc.alive


@pytest.mark.ros
def test_controller_holds_on_stale_perception_and_resumes(start_process, ros_node):
    """nav_policy_node gets a Y tip shape, the target and joint states; when the shapes stop (joint states go on)
    it commands zero and says so; when they come back it navigates again."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros import conversions as conv
    from guidewire_common.ros import qos
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    proc = start_process(['nav_policy_node', '--ros-args', '-p', 'anatomy:=ybif',
                          '-r', 'vessels/centerlines:=vessels/none'], name='nav_policy_node')
    cmds, diag = [], []
    ros_node.create_subscription(Float64MultiArray, 'guidewire_controller/commands', cmds.append, qos.COMMANDS)
    ros_node.create_subscription(DiagnosticArray, 'nav_policy/diagnostics', diag.append, qos.DIAGNOSTICS)
    p_shape = ros_node.create_publisher(Path, 'guidewire/tip_shape', qos.SHAPE)
    p_joint = ros_node.create_publisher(JointState, '/joint_states', qos.JOINT_STATES)
    p_target = ros_node.create_publisher(conv.PointStamped, 'navigation/target', qos.TARGET)
    scene = build_scene('ybif', moving=False)
    sim = Simulator(scene.motion, wire=scene.wire)
    state = sim.reset(0.0)
    wait_for_subscription_count(p_shape, 1, timeout_s=120)
    wait_for_subscription_count(p_joint, 1, timeout_s=30)
    p_target.publish(conv.point_stamped(0.0, scene.tree.targets[0].point))
    t = [0.0]

    def tick(with_shape: bool):
        t[0] += 0.01
        p_joint.publish(conv.joint_state(t[0], state.insertion_mm, 0.0, (0.0, 0.0), 0.0, 0.0))
        if with_shape:
            p_shape.publish(conv.shape_path(t[0], state.positions_mm, state.frames, state.first_free_node))
        return False

    def states():
        return [kv.value for m in diag for s in m.status for kv in s.values if kv.key == 'state']
    spin_until(lambda: tick(True) or len(cmds) > 20 and abs(cmds[-1].data[0]) > 0, timeout_s=60, node=ros_node,
               what='commands while the shape is fresh')
    k = len(states())        # (a 'stale' before the first shape came is not this one)
    spin_until(lambda: tick(False) or 'stale' in states()[k:], timeout_s=30, node=ros_node, what='the stale hold')
    n = len(cmds)            # commands computed before the hold may still be on their way: judge the last ten
    spin_until(lambda: tick(False) or len(cmds) > n + 20, timeout_s=30, node=ros_node, what='hold commands')
    assert all(c.data[0] == 0.0 and c.data[1] == 0.0 for c in cmds[-10:])
    spin_until(lambda: tick(True) or states()[-1] == 'ok', timeout_s=30, node=ros_node, what='fresh again')
    m = len(cmds)
    spin_until(lambda: tick(True) or len(cmds) > m + 10, timeout_s=30, node=ros_node, what='navigating again')
    assert any(abs(c.data[0]) > 0 for c in cmds[m:])
    reasons = [kv.value for m in diag for s in m.status for kv in s.values if kv.key == 'reason']
    assert any(r.startswith('tip shape') and r.endswith('s old') for r in reasons), reasons   # says why
    proc.wait_for_output(r'holding the wire \(zero command\)', timeout_s=5)


@pytest.mark.ros
def test_the_stale_report_names_the_input_the_controller_waits_for(start_process, ros_node):
    """Shape and centerlines stop together: the report names the tip shape (checked first); when only the shape
    comes back, a second report names the centerlines (no 'ok' between), and 'ok' when both are fresh."""
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros import conversions as conv
    from guidewire_common.ros import qos
    from guidewire_sim.core.physics.simulator import Simulator
    from guidewire_sim.core.scenes import build_scene
    proc = start_process(['nav_policy_node', '--ros-args', '-p', 'anatomy:=ybif', '-p', 'max_centerlines_age:=0.3'],
                         name='nav_policy_node')
    diag, cmds = [], []
    ros_node.create_subscription(DiagnosticArray, 'nav_policy/diagnostics', diag.append, qos.DIAGNOSTICS)
    ros_node.create_subscription(Float64MultiArray, 'guidewire_controller/commands', cmds.append, qos.COMMANDS)
    p_shape = ros_node.create_publisher(Path, 'guidewire/tip_shape', qos.SHAPE)
    p_joint = ros_node.create_publisher(JointState, '/joint_states', qos.JOINT_STATES)
    p_target = ros_node.create_publisher(conv.PointStamped, 'navigation/target', qos.TARGET)
    p_lines = ros_node.create_publisher(conv.MarkerArray, 'vessels/centerlines', qos.CENTERLINES)
    scene = build_scene('ybif', moving=False)
    sim = Simulator(scene.motion, wire=scene.wire)
    state = sim.reset(0.0)
    lines = [conv.BranchLine(b.id, np.asarray(b.points, float), float(np.mean(b.radius))) for b in scene.tree.branches]
    wait_for_subscription_count(p_shape, 1, timeout_s=120)
    wait_for_subscription_count(p_lines, 1, timeout_s=30)
    p_target.publish(conv.point_stamped(0.0, scene.tree.targets[0].point))
    t = [0.0]

    def tick(shape: bool, centerlines: bool):
        t[0] += 0.01
        p_joint.publish(conv.joint_state(t[0], state.insertion_mm, 0.0, (0.0, 0.0), 0.0, 0.0))
        if shape:
            p_shape.publish(conv.shape_path(t[0], state.positions_mm, state.frames, state.first_free_node))
        if centerlines and round(t[0] * 100) % 10 == 0:
            p_lines.publish(conv.centerline_markers(t[0], lines))
        return False

    def reports():
        return [{kv.key: kv.value for kv in s.values} for m in diag for s in m.status]
    # navigating (a 'no tip shape yet' report, if one came before the first shape, is followed by 'ok')
    spin_until(lambda: tick(True, True) or len(cmds) > 20 and abs(cmds[-1].data[0]) > 0, timeout_s=60,
               node=ros_node, what='commands while the perception is fresh')
    assert not reports() or reports()[-1]['state'] == 'ok', reports()
    k = len(reports())
    spin_until(lambda: tick(False, False) or len(reports()) > k, timeout_s=30, node=ros_node, what='a stale report')
    assert reports()[k]['state'] == 'stale' and reports()[k]['reason'].startswith('tip shape'), reports()[k:]
    t_stale = t[0]          # both stay away until the centerlines are older than their limit too
    spin_until(lambda: tick(False, False) or t[0] > t_stale + 0.5, timeout_s=30, node=ros_node, what='0.5 s more')
    spin_until(lambda: tick(True, False) or len(reports()) > k + 1, timeout_s=30, node=ros_node,
               what='the report naming the centerlines')
    assert reports()[k + 1]['state'] == 'stale' and reports()[k + 1]['reason'].startswith('centerlines'), reports()
    spin_until(lambda: tick(True, True) or reports()[-1]['state'] == 'ok', timeout_s=30, node=ros_node,
               what='fresh again')
    assert len(reports()) == k + 3, reports()[k:]          # one report per change, none repeated
    assert proc.alive
