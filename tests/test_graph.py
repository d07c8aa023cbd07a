"""The whole graph over real DDS (issue 36): the five nodes close the loop, every node exits cleanly on SIGINT, a
bad parameter ends a node with exit code 2, and ``scripts/run_graph.sh`` stops every process it started and
reports a node that died instead of hanging."""
from __future__ import annotations

import json
import os
import re
import signal
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN_GRAPH = ROOT / 'scripts' / 'run_graph.sh'
FIVE_NODES = {'guidewire_sim_node', 'carm_sim_node', 'fbg_shape_node', 'fluoro_motion_node', 'nav_policy_node'}

pytestmark = pytest.mark.ros


def _pids(output: str) -> dict[str, int]:
    return {m.group(1): int(m.group(2)) for m in re.finditer(r'run_graph: (\w+) up \(pid (\d+)\)', output)}


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@pytest.mark.slow
def test_five_nodes_reach_a_target_on_the_y(start_process, tmp_path):
    out = tmp_path / 'run'
    proc = start_process(['bash', str(RUN_GRAPH), '--anatomy', 'ybif', '--condition', 'static', '--centerlines',
                          'predicted', '--episodes', '2', '--seed', '3', '--out', str(out)], name='run_graph')
    assert proc.wait(timeout_s=500) == 0, proc.output()[-3000:]
    s = json.loads((out / 'summary.json').read_text())
    assert set(s['options']['nodes']) == FIVE_NODES
    assert s['options']['device_nice'] == -5
    if os.geteuid() == 0:           # raising a priority needs root (or CAP_SYS_NICE); otherwise a warning
        assert s['options']['device_nice_applied'] is True
    # two episodes, one success at least: the controller's own misses (a few %) and a hold on perception that
    # arrived late on a loaded machine are not wiring faults; a broken loop reaches no target at all
    assert s['episodes'] == 2 and s['outcomes']['success'] >= 1, s['misses']
    hz = s['topic_hz']
    # the devices at their rates (sim time), the perception and the controller in the loop
    assert hz['/joint_states'] == pytest.approx(100.0, rel=0.02)
    assert hz['fbg/strain'] == pytest.approx(100.0, rel=0.02)
    assert hz['guidewire/tip_shape'] == pytest.approx(100.0, rel=0.1)
    assert hz['fluoro/image'] > 5.0 and hz['vessels/centerlines'] > 5.0
    assert s['commands'] > 50 and s['frames_matched'] > 5
    # about one command a device step; the first second (before the target, shape and centerlines arrived) has
    # none, and a stale spell holds on both inputs
    assert 0.5 < s['commands_per_step'] <= 1.5
    assert s['loss']['/joint_states']['lost'] == 0 and s['loss']['fbg/strain']['lost'] == 0
    assert (out / 'run.png').stat().st_size > 10_000
    assert re.search(r'episode \d: success', proc.output())
    assert all(_gone(pid) for pid in _pids(proc.output()).values())


def _start_until_up(start_process, tmp_path, extra=()):
    proc = start_process(['bash', str(RUN_GRAPH), '--anatomy', 'ybif', '--condition', 'static', '--shape', 'truth',
                          '--episodes', '0', '--out', str(tmp_path / 'run'), *extra], name='run_graph')
    proc.wait_for_output(r'guidewire_sim_node up \(pid \d+\)', timeout_s=240)
    proc.wait_for_output(r'episode \d+: ', timeout_s=60)
    pids = _pids(proc.output())
    assert set(pids) == {'carm_sim_node', 'nav_policy_node', 'guidewire_sim_node'}
    return proc, pids


@pytest.mark.slow
def test_run_graph_stops_every_node_on_sigint(start_process, tmp_path):
    proc, pids = _start_until_up(start_process, tmp_path)
    os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(timeout_s=30) == 0, proc.output()[-2000:]
    assert all(_gone(pid) for pid in pids.values()), pids
    s = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert s['interrupted'] is True and s['episodes'] >= 1


@pytest.mark.slow
def test_run_graph_reports_a_node_that_died(start_process, tmp_path):
    proc, pids = _start_until_up(start_process, tmp_path)
    os.kill(pids['nav_policy_node'], signal.SIGKILL)
    assert proc.wait(timeout_s=30) == 1
    assert re.search(r'nav_policy_node \(pid \d+\) died', proc.output()), proc.output()[-2000:]
    assert all(_gone(pid) for pid in pids.values())


NODE_ARGS = {
    'guidewire_sim_node': ['-p', 'anatomy:=ybif'],
    'carm_sim_node': ['-p', 'anatomy:=ybif', '-p', 'use_sim_time:=true'],
    'fbg_shape_node': [],
    'fluoro_motion_node': ['-p', 'anatomy:=ybif'],
    'nav_policy_node': ['-p', 'anatomy:=ybif'],
}


@pytest.mark.slow
@pytest.mark.parametrize('node', sorted(NODE_ARGS))
def test_node_exits_cleanly_on_sigint(start_process, node):
    proc = start_process([node, '--ros-args', *NODE_ARGS[node]], name=node)
    proc.wait_for_output(rf'{node} ready', timeout_s=180)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout_s=15) == 0, proc.output()[-2000:]
    assert 'Traceback' not in proc.output()


@pytest.mark.parametrize('node, args', [
    ('carm_sim_node', ['-p', 'encoding:=rgb8']),
    ('fbg_shape_node', ['-p', 'reconstruction:=quadratic']),
    ('fbg_shape_node', ['-p', 'core_offset_um:=-5.0']),
    ('fbg_shape_node', ['-p', 'lumen_constraint:=true']),      # the lumen refines 'mechanics' only
    ('guidewire_sim_node', ['-p', 'fbg_sensor:=magic']),
    ('fluoro_motion_node', ['-p', 'model:=/nonexistent/motion_net.pt']),
])
def test_bad_parameter_is_one_line_and_exit_2(start_process, node, args):
    proc = start_process([node, '--ros-args', *args], name=node)
    assert proc.wait(timeout_s=120) == 2, proc.output()[-2000:]
    assert 'cannot start' in proc.output() and 'Traceback' not in proc.output()
