"""The reliability tools (``gwnav reliability``): the simulator soak's short form (CI), the malformed-message
builders, and the fuzzer's short form over real DDS against the graph's nodes (plus a deliberately fragile node
that shows the fuzzer reports a crash and the message that caused it)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from guidewire_bringup.reliability.soak import CONTACT_TOLERANCE_MM, CommandConfig, RandomCommands, soak_scene

SHORT_STEPS = 3000


# ------------------------------------------------------------------------------------------------ soak
@pytest.mark.unit
@pytest.mark.parametrize('scene', ['ybif', 'liver', 'heart'])
def test_soak_short_form_has_no_nan_no_wire_outside_and_lists_every_non_converged_step(scene):
    r = soak_scene(scene, SHORT_STEPS, seed=0)
    assert r['steps'] == SHORT_STEPS and r['episodes'] >= 2 and r['moving']
    assert r['nan_steps'] == 0 and not r['exceptions']
    assert r['steps_outside'] == 0 and r['nodes_outside'] == 0 and r['out_of_vessel_steps'] == 0, r['outside'][:5]
    assert 0.0 < r['max_penetration_mm'] <= CONTACT_TOLERANCE_MM    # the wire touches the wall, and stays in
    assert len(r['non_converged']) == r['non_converged_steps']
    assert all({'scene', 'episode', 'step', 'command'} <= set(nc) for nc in r['non_converged'])
    assert r['reversals'] > 10 and r['clamped_steps'] > 0
    assert r['steps_per_s'] > 0 and r['ok']


@pytest.mark.unit
def test_soak_reports_penetration_beyond_a_tighter_tolerance():
    """The outside-the-lumen check can fail: with a zero tolerance the wall contacts themselves count."""
    r = soak_scene('ybif', 400, seed=1, tolerance_mm=0.0)
    assert r['steps_outside'] > 0 and r['outside'] and not r['ok']
    first = r['outside'][0]
    assert first['penetration_mm'] > 0.0 and first['scene'] == 'ybif'


@pytest.mark.unit
def test_random_commands_hold_reverse_and_exceed_the_clamp():
    gen = RandomCommands(np.random.default_rng(0), CommandConfig())
    cmds = np.array([gen() for _ in range(20_000)])
    v = cmds[:, 0]
    assert np.all(np.isfinite(cmds))
    assert (v > 0).mean() > 0.4 and (v < 0).mean() > 0.2          # forward bias, with retractions
    assert np.any(np.abs(v) > 50.0) and np.any(np.abs(cmds[:, 1]) > 3 * math.pi)   # beyond the simulator's clamp
    changes = np.flatnonzero(np.any(np.diff(cmds, axis=0) != 0, axis=1))
    assert 20_000 / 60 < len(changes) < 20_000 / 5                  # held for 1-60 steps
    flips = np.sum(v[changes] * v[changes + 1] < 0)
    assert flips > 50


@pytest.mark.unit
def test_sim_soak_cli_json_and_bad_arguments(tmp_path):
    out = tmp_path / 'soak.json'
    run = subprocess.run([sys.executable, '-m', 'guidewire_bringup.reliability_cli', 'sim-soak', '--scenes', 'ybif',
                          '--steps', '300', '--json', '--quiet', '--out', str(out)], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    res = json.loads(run.stdout)
    assert res['steps'] == 300 and res['split'] == {'ybif': 300} and res['nan_steps'] == 0 and res['ok']
    assert json.loads(out.read_text())['steps'] == 300
    bad = subprocess.run([sys.executable, '-m', 'guidewire_bringup.reliability_cli', 'sim-soak', '--split',
                          'ybif=0'], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith('gwnav: error: --split') and 'Traceback' not in bad.stderr


# ------------------------------------------------------------------------------------------------ messages
@pytest.mark.unit
@pytest.mark.parametrize('type_name', [
    'sensor_msgs/msg/Image', 'sensor_msgs/msg/CameraInfo', 'geometry_msgs/msg/TransformStamped',
    'sensor_msgs/msg/PointCloud2', 'sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock', 'nav_msgs/msg/Path',
    'visualization_msgs/msg/MarkerArray', 'geometry_msgs/msg/PointStamped', 'std_msgs/msg/Float64MultiArray',
    'diagnostic_msgs/msg/DiagnosticArray'])
def test_every_malformed_case_builds_a_serializable_message(type_name):
    from rclpy.serialization import serialize_message

    from guidewire_bringup.reliability.bases import default_base
    from guidewire_bringup.reliability.malformed import cases
    rng = np.random.default_rng(0)
    base = default_base(type_name, 5.0, rng)
    cs = cases(type_name, base)
    names = [n for n, _ in cs]
    assert len(cs) >= 5 and len(set(names)) == len(names)
    for name, make in cs:
        msg = make(base, rng, base.header.stamp if hasattr(base, 'header') else None)
        assert type(msg) is type(base), name
        assert len(serialize_message(msg)) > 0, name
    joined = ' '.join(names)
    if hasattr(base, 'header'):
        assert 'back in time' in joined and 'duplicate' in joined and "'map'" in joined
    if type_name == 'sensor_msgs/msg/Image':
        assert "encoding 'bogus'" in joined and 'width 2x the data' in joined
    if type_name == 'std_msgs/msg/Float64MultiArray':
        assert 'data=[]' in joined and 'data=[0.01]' in joined and 'data=[nan, 0.0]' in joined


# ------------------------------------------------------------------------------------------------ fuzzer (DDS)
FRAGILE_NODE = textwrap.dedent('''
    import math, sys
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    class Fragile(Node):
        def __init__(self):
            super().__init__('fragile_node')
            self.pub = self.create_publisher(Float64MultiArray, 'fragile/out', 10)
            self.create_subscription(Float64MultiArray, 'fragile/in', self.on_msg, 10)
            self.create_timer(0.02, lambda: self.pub.publish(Float64MultiArray(data=[1.0])))

        def on_msg(self, msg):
            if any(math.isnan(v) for v in msg.data):
                raise RuntimeError('NaN!')     # a node without input validation

    rclpy.init()
    rclpy.spin(Fragile())
''')


@pytest.mark.ros
def test_fuzzer_reports_the_crash_of_a_fragile_node_and_the_message_that_caused_it(tmp_path, ros_domain_id):
    from guidewire_bringup.reliability.fuzz import FuzzConfig, run_fuzz
    script = tmp_path / 'fragile_node.py'
    script.write_text(FRAGILE_NODE)
    res = run_fuzz('fragile_node', FuzzConfig(count=60, rate_hz=50.0, isolate=4, check_s=1.5, start_timeout_s=60),
                   command=[sys.executable, str(script)], domain_id=ros_domain_id)
    assert res['verdict'] == 'crash' and res['crashes'] == 1
    assert res['alive'] is False or res['in_graph'] is False
    assert res['topics'] == {'/fragile/in': {'type': 'std_msgs/msg/Float64MultiArray', 'cases': res['cases_total'],
                                             'sent': res['messages_sent']}}
    assert res['culprit'] is not None and 'nan' in res['culprit']['message'], res['culprit']
    assert 'NaN!' in res['node_log_tail']


@pytest.mark.ros
def test_fuzzer_short_form_guidewire_sim_node_survives(ros_domain_id):
    """(Before the device safety layer of 73a32d5, Float64MultiArray(data=[1e+308, 0.5]) froze this node: parse_command
    made it inf mm/s and every step failed.)"""
    from guidewire_bringup.reliability.fuzz import FuzzConfig
    from guidewire_bringup.reliability.report import fuzz_preset
    res = _fuzz(fuzz_preset, 'guidewire_sim_node', FuzzConfig(count=200, isolate=0), ros_domain_id)
    assert res['verdict'] == 'ok', _why(res)
    assert res['messages_sent'] == 200 and '/guidewire_controller/commands' in res['topics']
    assert '/joint_states' in res['live_topics'] and res['after']['/joint_states'] > 0


#: the /clock cases that crash a node with use_sim_time:=true on rclpy's own executor: its
#: TimeSource.clock_callback raises ValueError('Seconds value must not be negative') on Clock(clock=Time(sec=-1))
NEGATIVE_CLOCK = ('clock: negative', 'clock.sec=-2147483648')


@pytest.mark.ros
def test_fuzzer_short_form_carm_sim_node_survives_a_negative_clock(ros_domain_id):
    """carm_sim_node is the scenario's node on sim time (the others stamp with their inputs' stamps)."""
    from guidewire_bringup.reliability.fuzz import FuzzConfig
    from guidewire_bringup.reliability.report import fuzz_preset
    res = _fuzz(fuzz_preset, 'carm_sim_node', FuzzConfig(count=200, isolate=0, topics=('/clock',)), ros_domain_id)
    assert res['verdict'] == 'ok' and res['crashes'] == 0, _why(res)


@pytest.mark.ros
def test_fuzzer_short_form_nav_policy_node_survives_and_keeps_commanding(ros_domain_id):
    """Every input topic but the negative clocks (their own test above)."""
    from guidewire_bringup.reliability.fuzz import FuzzConfig
    from guidewire_bringup.reliability.report import fuzz_preset
    res = _fuzz(fuzz_preset, 'nav_policy_node', FuzzConfig(count=200, isolate=0, exclude_cases=NEGATIVE_CLOCK),
                ros_domain_id)
    assert res['verdict'] == 'ok' and res['crashes'] == 0, _why(res)
    assert res['messages_sent'] == 200
    assert {'/guidewire/shape_truth', '/vessels/centerlines_truth', '/navigation/target',
            '/joint_states'} <= set(res['topics'])
    assert res['live_topics'] == ['/guidewire_controller/commands']
    assert res['after']['/guidewire_controller/commands'] > 0.3 * res['before']['/guidewire_controller/commands']
    assert res['warnings_logged'] >= 1


@pytest.mark.ros
def test_fbg_shape_node_drops_an_insertion_beyond_the_wire(ros_context):
    """The 10^4-message fuzz silenced fbg_shape_node with "insertion jumps 1 km": the joint state was taken and
    every sample then integrated a 1 km wire (minutes each). Beyond ``max_insertion_mm`` it is dropped."""
    from sensor_msgs.msg import JointState

    from fbg_shape.ros.fbg_shape_node import FbgShapeNode
    node = FbgShapeNode(context=ros_context)
    try:
        def joints(insertion_m: float, sec: int) -> JointState:
            msg = JointState(name=['insertion', 'rotation'], position=[insertion_m, 0.0])
            msg.header.stamp.sec = sec
            return msg
        node._on_joints(joints(0.05, 1))
        node._on_joints(joints(1000.0, 2))          # 1 km
        node._on_joints(joints(1.0 + 1e-9, 3))      # just beyond the default 1000 mm
        assert [round(t) for t, _ in node._insertions] == [1] and node.dropped == 2
        node._on_joints(joints(0.999, 4))
        assert [round(t) for t, _ in node._insertions] == [1, 4]
    finally:
        node.destroy_node()


def _fuzz(fuzz_preset, name, cfg, domain_id):
    return fuzz_preset(name, cfg, domain_id=domain_id)


def _why(res) -> str:
    return json.dumps({k: res.get(k) for k in ('verdict', 'failure', 'silent', 'before', 'after', 'last_messages',
                                               'node_log_tail')}, default=str)[:4000]
