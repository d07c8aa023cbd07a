"""gwnav topic list / echo / hz: the summarising converter and the rate meter, then the commands on a live graph."""
import json
import subprocess
import sys

import numpy as np
import pytest

from guidewire_bringup.ros.bag_bench import make_message
from guidewire_bringup.ros.topic_tools import RateMeter, message_to_data, to_yaml_lines

GWNAV = [sys.executable, '-m', 'guidewire_bringup.cli']
PUBLISHER = [sys.executable, '-m', 'guidewire_bringup.ros.bag_bench', 'publish']


@pytest.mark.unit
def test_large_arrays_are_summarised_small_ones_kept():
    image = message_to_data(make_message('/fluoro/image', 2), max_items=8)
    summary = image['data']['<array>']
    assert summary['len'] == 256 * 256 * 2 and summary['dtype'] == 'uint8' and len(summary['first']) == 8
    assert image['encoding'] == 'mono16' and image['header']['frame_id'] == 'fluoro_optical'
    joints = message_to_data(make_message('/joint_states', 10))
    assert joints['name'] == ['insertion', 'rotation'] and joints['position'] == pytest.approx([1e-3, 0.1])
    path = message_to_data(make_message('/guidewire/shape_truth', 1), max_items=4)
    assert len(path['poses']) == 5 and path['poses'][-1].startswith('... 36 more')
    lines = to_yaml_lines(joints)
    assert 'name: [insertion, rotation]' in lines and 'header:' in lines and '  frame_id: \'\'' in lines
    json.dumps(image)   # JSON-able


@pytest.mark.unit
def test_rate_meter_statistics():
    meter = RateMeter(window=10)
    assert meter.stats() is None
    for i in range(50):
        meter.tick(i * 0.1 + (0.01 if i % 2 else 0.0))
    st = meter.stats()
    assert st.window == 10 and st.count == 50
    assert st.rate_hz == pytest.approx(10.0, rel=0.02)
    assert st.min_s == pytest.approx(0.09) and st.max_s == pytest.approx(0.11)
    assert st.std_s == pytest.approx(np.std([0.09, 0.11] * 5), rel=1e-6)
    with pytest.raises(ValueError):
        RateMeter(window=1)


def run(*args, timeout=60):
    return subprocess.run([*GWNAV, *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_list_echo_hz_on_a_live_publisher(start_process):
    pub = start_process([*PUBLISHER, '--duration', '60', '--topics', '/joint_states', '/fluoro/image'],
                        name='publisher')
    pub.wait_for_output('publishing', 20)
    listed = json.loads(run('topic', 'list', '--json', '--wait', '8').stdout)['topics']   # discovery under load
    by_name = {t['name']: t for t in listed}
    assert by_name['/fluoro/image']['types'] == ['sensor_msgs/msg/Image']
    assert by_name['/joint_states']['publishers'] == 1
    echo = run('topic', 'echo', 'joint_states', '--once', '--json')
    assert echo.returncode == 0, echo.stderr
    msg = json.loads(echo.stdout.strip())
    assert msg['name'] == ['insertion', 'rotation'] and len(msg['position']) == 2
    image = run('topic', 'echo', '/fluoro/image', '--count', '2').stdout
    assert image.count('---') == 2 and '    len: 131072' in image and 'encoding: mono16' in image
    hz = run('topic', 'hz', '/joint_states', '--count', '150', '--json')
    assert hz.returncode == 0, hz.stderr
    rate = json.loads(hz.stdout)
    assert rate['count'] >= 150 and rate['rate_hz'] == pytest.approx(100.0, rel=0.2) and rate['window'] == 100
    missing = run('topic', 'echo', '/no/such/topic', '--timeout', '0.5')
    err = [ln for ln in missing.stderr.splitlines() if not ln.startswith('gwnav: warning')]
    assert missing.returncode == 2 and len(err) == 1 and 'unknown topic /no/such/topic' in err[0]
    assert run('topic', 'hz', '/joint_states', '--window', '1').returncode == 2
