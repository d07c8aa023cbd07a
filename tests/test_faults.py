"""Faults (issue 39): each node of the running graph is killed (SIGKILL) mid-episode and restarted; the rest keeps
running and the graph recovers. The device stops safely while the controller is gone (watchdog), the controller
holds while its perception is gone (stale shape or centerlines) and navigates again when it returns, and after a
restart of the simulator itself episodes run again."""
from __future__ import annotations

import os
import signal
import time

import pytest
import yaml
from ros_helpers import VENV_BIN, spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def graph(start_process, ros_node, tmp_path):
    """The five nodes on the Y (static, predicted centerlines) started like run_graph.sh, plus an observer."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from guidewire_bringup.core.graph_scenario import GraphOptions, plan_graph
    from guidewire_common.ros import conversions as conv
    from guidewire_common.ros import qos
    plan = plan_graph(GraphOptions(anatomy='ybif', condition='static', centerlines='predicted', seed=5))
    plan.params['guidewire_sim_node']['max_episode_time'] = 120.0      # one long episode: faults land mid-episode
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(plan.params_file()))
    got = {'joints': [], 'commands': [], 'nav': [], 'device': [], 'episodes': []}
    ros_node.create_subscription(JointState, '/joint_states', got['joints'].append, qos.JOINT_STATES)
    ros_node.create_subscription(Float64MultiArray, 'guidewire_controller/commands', got['commands'].append,
                                 qos.COMMANDS)
    ros_node.create_subscription(DiagnosticArray, 'nav_policy/diagnostics', got['nav'].append, qos.DIAGNOSTICS)
    ros_node.create_subscription(DiagnosticArray, 'device/diagnostics', got['device'].append, qos.DIAGNOSTICS)
    ros_node.create_subscription(DiagnosticArray, 'navigation/episode', got['episodes'].append, qos.EPISODE)
    procs = {}

    def start(name):
        proc = start_process(plan.command(name, VENV_BIN, params), name=name)
        proc.wait_for_output(rf'{name} ready', timeout_s=180)
        procs[name] = proc
        return proc
    for name in plan.nodes:
        start(name)

    class Graph:
        pass
    g = Graph()
    g.got, g.procs, g.start, g.node, g.conv = got, procs, start, ros_node, conv
    return g


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _values(msgs, key='state'):
    return [kv.value for m in msgs for s in m.status for kv in s.values if kv.key == key]


def _moving(g, n_from):
    return [c for c in g.got['commands'][n_from:] if abs(c.data[0]) > 0]


def _kill(g, name):
    proc = g.procs[name]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout_s=10)
    assert all(p.alive for n, p in g.procs.items() if n != name), f'another node died with {name}'


def test_every_node_killed_and_restarted_mid_episode(graph):
    g = graph
    spin_until(lambda: len(_moving(g, 0)) > 30, timeout_s=120, node=g.node, what='the controller navigating')

    # the controller: the device stops within its command timeout, and moves again when it is back
    _kill(g, 'nav_policy_node')
    n = len(g.got['device'])
    spin_until(lambda: 'watchdog' in _values(g.got['device'][n:]), timeout_s=20, node=g.node,
               what='the device watchdog while the controller is gone')
    # judged by the stamps (sim time): joint states published before the watchdog may still be in flight
    # (a loaded machine delivers them after the diagnostic); every step after it has zero velocity
    watchdog_s = min(_stamp_s(m) for m in g.got['device'][n:] if 'watchdog' in _values([m]))
    spin_until(lambda: sum(_stamp_s(js) > watchdog_s for js in g.got['joints']) > 20, timeout_s=10, node=g.node,
               what='joint states after the watchdog')
    after = [js for js in g.got['joints'] if _stamp_s(js) > watchdog_s]
    assert all(js.velocity[0] == 0.0 and js.velocity[1] == 0.0 for js in after), \
        'the wire moved without a controller'
    c = len(g.got['commands'])
    g.start('nav_policy_node')
    spin_until(lambda: len(_moving(g, c)) > 20, timeout_s=60, node=g.node, what='commands after the restart')

    # each perception node and the C-arm: the controller holds (zero commands) and resumes after the restart
    for name, why in (('fbg_shape_node', 'tip shape'), ('fluoro_motion_node', 'centerlines'),
                      ('carm_sim_node', 'centerlines')):
        k = len(g.got['nav'])
        _kill(g, name)
        # wait for the stale report that names the missing input: a transient one from load (tip shape) may
        # come first and be cleared (a CI run asserted on that one)
        spin_until(lambda k=k, why=why: any(why in r for r in _values(g.got['nav'][k:], 'reason')), timeout_s=30,
                   node=g.node, what=f'the controller holding without {name} ({why} stale)')
        assert 'stale' in _values(g.got['nav'][k:])
        # held: five zero commands in a row while the node is gone (a transient stale report from load just
        # before the kill may be followed by a few moving commands, so the newest five are judged)
        c = len(g.got['commands'])
        spin_until(lambda c=c: len(g.got['commands']) >= c + 5 and all(
            cmd.data[0] == 0.0 and cmd.data[1] == 0.0 for cmd in g.got['commands'][-5:]), timeout_s=15,
            node=g.node, what=f'zero commands while {name} is gone')
        g.start(name)
        spin_until(lambda k=k, c=c: _values(g.got['nav'][k:])[-1:] == ['ok'] and len(_moving(g, c)) > 10,
                   timeout_s=90,
                   node=g.node, what=f'navigation after {name} restarted')

    # the simulator (the clock): after its restart the graph runs episodes again
    _kill(g, 'guidewire_sim_node')
    e = len(g.got['episodes'])
    t0 = time.monotonic()
    g.start('guidewire_sim_node')
    spin_until(lambda: [m for m in g.got['episodes'][e:] if _values([m], 'outcome')[0] != 'running'],
               timeout_s=180, node=g.node, what='an episode outcome after the simulator restarted')
    assert all(p.alive for p in g.procs.values())
    assert time.monotonic() - t0 < 180
