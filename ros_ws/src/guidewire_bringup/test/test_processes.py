"""Node processes' CPU priorities: a lowered child is lowered in its own autogroup too, a raised one where permitted."""
import os
import sys
import time

import pytest

from guidewire_bringup.core import processes
from guidewire_bringup.core.processes import NodeProcess, raise_priority, stop_all

HAS_AUTOGROUP = os.path.exists('/proc/self/autogroup')


def _sleeper(tmp_path, name, niceness):
    return NodeProcess(name, [sys.executable, '-c', 'import time; time.sleep(30)'], tmp_path / f'{name}.log',
                       niceness=niceness)


def _autogroup_nice(pid: int) -> int:
    # "/autogroup-42 nice 8"
    return int(open(f'/proc/{pid}/autogroup').read().split()[-1])


def test_lowered_child_is_lowered_in_its_session_and_autogroup(tmp_path):
    p = _sleeper(tmp_path, 'low', 7)
    p.start(dict(os.environ))
    try:
        assert os.getpriority(os.PRIO_PROCESS, p.pid) == os.getpriority(os.PRIO_PROCESS, 0) + 7
        assert os.getsid(p.pid) == p.pid                # its own session: its own autogroup on Linux
        if HAS_AUTOGROUP:
            assert _autogroup_nice(p.pid) == os.getpriority(os.PRIO_PROCESS, 0) + 7
        assert p.priority_error is None
    finally:
        stop_all([p])


@pytest.mark.skipif(os.geteuid() != 0, reason='raising a priority needs root or CAP_SYS_NICE')
def test_raised_child_gets_the_nice_value_and_its_autogroup(tmp_path):
    p = _sleeper(tmp_path, 'high', -3)
    p.start(dict(os.environ))
    try:
        assert p.priority_error is None
        assert os.getpriority(os.PRIO_PROCESS, p.pid) == -3
        if HAS_AUTOGROUP:
            assert _autogroup_nice(p.pid) == -3
    finally:
        stop_all([p])


def test_raise_priority_reports_why_not(monkeypatch, tmp_path):
    def refuse(*_args):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(processes.os, 'setpriority', refuse)
    why = raise_priority(os.getpid(), -5, autogroup_path=str(tmp_path / 'none'))
    assert why is not None and 'nice -5' in why and 'CAP_SYS_NICE' in why and '\n' not in why


def test_raise_priority_writes_the_autogroup_file(monkeypatch, tmp_path):
    calls = []
    monkeypatch.setattr(processes.os, 'setpriority', lambda *args: calls.append(args))
    group = tmp_path / 'autogroup'
    group.write_text('/autogroup-1 nice 0\n')
    assert raise_priority(1234, -5, autogroup_path=str(group)) is None
    assert calls == [(os.PRIO_PROCESS, 1234, -5)] and group.read_text() == '-5\n'


@pytest.mark.parametrize('nice', [0, 3, -21])
def test_raise_priority_takes_only_negative_values(nice):
    with pytest.raises(ValueError):
        raise_priority(os.getpid(), nice)


def test_failed_raise_leaves_the_child_running(monkeypatch, tmp_path):
    monkeypatch.setattr(processes, 'raise_priority', lambda pid, nice: 'could not set nice -5 on pid 1 (x)')
    p = _sleeper(tmp_path, 'refused', -5)
    p.start(dict(os.environ))
    try:
        time.sleep(0.05)
        assert p.alive() and p.priority_error.startswith('could not set nice -5')
    finally:
        stop_all([p])


def test_run_graph_gives_each_node_its_priority():
    from guidewire_bringup import run_graph
    a = run_graph.parse_args([])
    assert (a.device_nice, a.frame_nice) == (run_graph.DEFAULT_DEVICE_NICE, run_graph.DEFAULT_FRAME_NICE) == (-5, 8)
    assert run_graph._niceness('guidewire_sim_node', a) == -5
    assert run_graph._niceness('carm_sim_node', a) == run_graph._niceness('carm_b_sim_node', a) == 8
    assert {run_graph._niceness(n, a) for n in ('fbg_shape_node', 'nav_policy_node', 'fluoro_motion_node')} == {0}
    assert run_graph._niceness('guidewire_sim_node', run_graph.parse_args(['--device-nice', '0'])) == 0


@pytest.mark.parametrize('args', [['--device-nice', '1'], ['--device-nice', '-21'], ['--frame-nice', '-1']])
def test_run_graph_refuses_priorities_out_of_range(args, capsys):
    from guidewire_bringup import run_graph
    with pytest.raises(SystemExit) as exc:
        run_graph.parse_args(args)
    assert exc.value.code == 2
    assert 'nice must be in' in capsys.readouterr().err


def test_run_graph_takes_the_fibre_and_refuses_an_unknown_one(capsys):
    from guidewire_bringup import run_graph
    a = run_graph.parse_args(['--fbg-sensor', 'ofdr', '--fbg-reconstruction', 'interpolation'])
    assert (a.fbg_sensor, a.fbg_reconstruction) == ('ofdr', 'interpolation')
    assert run_graph.parse_args([]).fbg_sensor is None       # the scenario file's
    with pytest.raises(SystemExit) as exc:
        run_graph.parse_args(['--fbg-sensor', 'dense'])
    assert exc.value.code == 2 and 'invalid choice' in capsys.readouterr().err
