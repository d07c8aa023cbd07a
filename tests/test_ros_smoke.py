"""The ROS test fixtures over real DDS: a publisher in a subprocess, a subscriber in the test, domain isolation,
and process teardown."""
import os
import signal
import sys
import time

import numpy as np
import pytest
from ros_helpers import (
    spin_until,
    wait_for_message,
    wait_for_messages,
    wait_for_publisher_count,
    wait_for_subscription_count,
)
from ros_helpers import (
    start_process as start_unmanaged,
)

# A tiny publisher node: `python -c PUBLISHER {string|image} TOPIC` publishes at 20 Hz until SIGINT.
PUBLISHER = r'''
import sys
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

kind, topic = sys.argv[1], sys.argv[2]
rclpy.init()
node = Node('gwnav_smoke_publisher')
count = [0]
if kind == 'string':
    from std_msgs.msg import String
    pub = node.create_publisher(String, topic, 10)
    def tick():
        count[0] += 1
        pub.publish(String(data=f'hello {count[0]}'))
else:
    import numpy as np
    from sensor_msgs.msg import Image
    pub = node.create_publisher(Image, topic, 10)
    pixels = (np.arange(256 * 256, dtype=np.uint32) * 7 % 65536).astype('<u2').reshape(256, 256)
    def tick():
        count[0] += 1
        msg = Image(height=256, width=256, encoding='mono16', is_bigendian=0, step=512)
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = 'fluoro_optical'
        msg.data = pixels.tobytes()
        pub.publish(msg)
node.create_timer(0.05, tick)
print('publisher ready', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
except _rclpy.RCLError:
    # SIGINT's handler shuts the context down while the executor builds its next wait set: rclpy raises
    # "context is not valid" there (as guidewire_sim_node's main handles it); only an error with the context
    # still up is a real one
    if rclpy.ok():
        raise
finally:
    print(f'published {count[0]}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
'''


def expected_pixels():
    return (np.arange(256 * 256, dtype=np.uint32) * 7 % 65536).astype('<u2').reshape(256, 256)


#: how long a graph count must stay at its expected value: a second participant started with the first is
#: discovered well within it on localhost
SETTLE_S = 1.0


def assert_count_stays(count, expected: int, node) -> None:
    """``count()`` (a publisher or subscription count) is ``expected`` at every spin for SETTLE_S."""
    seen, end = set(), time.monotonic() + SETTLE_S

    def settled():
        seen.add(count())
        return time.monotonic() >= end
    spin_until(settled, SETTLE_S + 5.0, node=node, what='the graph count to settle')
    assert seen == {expected}, f'counts seen {sorted(seen)}, expected only {expected}'


@pytest.mark.ros
def test_environment_is_isolated(ros_domain_id):
    assert os.environ['ROS_DOMAIN_ID'] == str(ros_domain_id) and 1 <= ros_domain_id <= 101
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


@pytest.mark.ros
def test_string_from_subprocess_publisher(start_process, ros_node):
    from std_msgs.msg import String

    pub = start_process(['python', '-c', PUBLISHER, 'string', 'gwnav_smoke/chatter'], name='string_pub')
    pub.wait_for_output('publisher ready', timeout_s=20)
    sub = ros_node.create_subscription(String, 'gwnav_smoke/chatter', lambda msg: None, 10)
    # exactly the subprocess's publisher: the test domain holds nothing else (a stray one would be a leak)
    assert wait_for_publisher_count(sub, 1, timeout_s=10) == 1
    msgs = wait_for_messages(ros_node, 'gwnav_smoke/chatter', String, 3, timeout_s=10)
    assert all(m.data.startswith('hello ') for m in msgs)
    numbers = [int(m.data.split()[1]) for m in msgs]
    assert numbers == sorted(numbers)
    assert_count_stays(sub.get_publisher_count, 1, ros_node)
    assert pub.stop() == 0, pub.output()   # SIGINT -> clean rclpy shutdown
    assert 'published ' in pub.output()
    spin_until(lambda: sub.get_publisher_count() == 0, 10.0, node=ros_node, what='the stopped publisher to leave')


@pytest.mark.ros
def test_mono16_image_from_subprocess_publisher(start_process, ros_node):
    from sensor_msgs.msg import Image

    start_process(['python', '-c', PUBLISHER, 'image', 'fluoro/image'], name='image_pub')
    assert wait_for_publisher_count(ros_node, 1, timeout_s=20, topic='fluoro/image') == 1
    msg = wait_for_message(ros_node, 'fluoro/image', Image, timeout_s=10)
    assert (msg.height, msg.width, msg.encoding, msg.step) == (256, 256, 'mono16', 512)
    assert msg.header.frame_id == 'fluoro_optical'
    pixels = np.frombuffer(msg.data, dtype='<u2').reshape(msg.height, msg.width)
    np.testing.assert_array_equal(pixels, expected_pixels())
    assert_count_stays(lambda: ros_node.count_publishers('fluoro/image'), 1, ros_node)


@pytest.mark.ros
def test_subscription_count_from_publisher_side(ros_node, start_process):
    from std_msgs.msg import String

    pub = ros_node.create_publisher(String, 'gwnav_smoke/reverse', 10)
    listener = start_process(
        ['python', '-c', 'import sys; exec(sys.argv[1])',
         'import rclpy\nfrom rclpy.node import Node\nfrom std_msgs.msg import String\n'
         'from rclpy.executors import ExternalShutdownException\n'
         'rclpy.init(); n = Node("gwnav_smoke_listener")\n'
         'n.create_subscription(String, "gwnav_smoke/reverse", lambda m: print("got", m.data, flush=True), 10)\n'
         'try:\n  rclpy.spin(n)\nexcept (KeyboardInterrupt, ExternalShutdownException):\n  pass\n'],
        name='listener')
    assert wait_for_subscription_count(pub, 1, timeout_s=20) == 1

    def published_and_heard():
        pub.publish(String(data='ping'))
        return 'got ping' in listener.output()
    spin_until(published_and_heard, timeout_s=10, node=ros_node, what='the listener to print the message')
    assert_count_stays(pub.get_subscription_count, 1, ros_node)


@pytest.mark.ros
def test_other_domain_does_not_receive(start_process, ros_node, ros_node_factory, ros_domain_id, spare_domain_id):
    from std_msgs.msg import String

    assert spare_domain_id != ros_domain_id
    start_process(['python', '-c', PUBLISHER, 'string', 'gwnav_smoke/isolated'], name='string_pub')
    # The publisher is up and visible in its own domain ...
    wait_for_message(ros_node, 'gwnav_smoke/isolated', String, timeout_s=20)
    # ... but a node in another domain neither discovers it nor receives anything.
    outsider = ros_node_factory('gwnav_outsider', domain_id=spare_domain_id)
    assert outsider.context is not ros_node.context
    with pytest.raises(TimeoutError):
        wait_for_message(outsider, 'gwnav_smoke/isolated', String, timeout_s=2.0)
    assert outsider.count_publishers('gwnav_smoke/isolated') == 0


def test_stop_escalates_to_sigkill_and_kills_the_group(tmp_path, ros_domain_id):
    # A process that ignores SIGINT and SIGTERM, with a child of its own: stop() must still end both.
    script = ('import signal, subprocess, sys, time\n'
              'signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN)\n'
              'child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])\n'
              'print("child", child.pid, flush=True); time.sleep(60)\n')
    proc = start_unmanaged([sys.executable, '-c', script], domain_id=ros_domain_id, log_dir=tmp_path, name='stubborn')
    child_pid = int(proc.wait_for_output(r'child (\d+)', timeout_s=20).group(1))
    assert proc.stop(timeout_s=0.5) == -signal.SIGKILL
    assert not proc.alive
    # killed with its group (SIGKILL is delivered asynchronously; a zombie awaiting its reaper counts as dead)
    spin_until(lambda: not _running(child_pid), timeout_s=5, what=f'child {child_pid} to die')
    assert proc.output().startswith('child ')


def _running(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            state = f.read().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ('Z', 'X')


def test_start_process_resolves_venv_executables_and_passes_the_ros_env(start_process, ros_domain_id):
    from ros_helpers import VENV_BIN

    proc = start_process(['gwnav', '--version'])
    assert proc.cmd[0] == str(VENV_BIN / 'gwnav')
    assert proc.wait(60) == 0 and 'gwnav ' in proc.output()
    env = start_process(['python', '-c', 'import os; print(os.environ["ROS_DOMAIN_ID"], '
                         'os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"], os.getpgid(0) == os.getpid())'])
    assert env.wait(60) == 0
    assert env.output().split() == [str(ros_domain_id), 'LOCALHOST', 'True']
