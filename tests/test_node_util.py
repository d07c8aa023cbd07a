"""``node_util.TolerantExecutor`` over real DDS: a message rclpy cannot take costs that message, not the node;
an exception in a callback still ends the spin."""
import pytest
from ros_helpers import spin_until, wait_for_subscription_count

pytestmark = pytest.mark.ros
TOPIC = 'gwnav_test/tolerant'


@pytest.fixture
def poisoned_string(monkeypatch):
    """``std_msgs/String`` whose ``data`` setter refuses ``'poison'``: rclpy's C-to-Python conversion of such a
    message fails inside ``take_message`` exactly as the CI failure did (``Unable to convert call argument``)."""
    from std_msgs.msg import String
    original = String.data

    def refusing_setter(self, value):
        if value == 'poison':
            raise ValueError('poisoned')
        original.fset(self, value)

    monkeypatch.setattr(String, 'data', property(original.fget, refusing_setter))
    return String


@pytest.fixture
def tolerant_node(ros_context):
    """``make(name, logger=None)``: a node spun by its own ``TolerantExecutor``; both torn down after."""
    from rclpy.node import Node

    from guidewire_common.ros.node_util import TolerantExecutor
    made = []

    def make(name, logger=None):
        node = Node(name, context=ros_context)
        executor = TolerantExecutor(context=ros_context, logger=logger)
        executor.add_node(node)
        made.append((node, executor))
        return node, executor

    yield make
    for node, executor in made:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()


class RecordingLogger:
    def __init__(self):
        self.warnings = []

    def warning(self, text, **kwargs):
        self.warnings.append(text)


def _message(cls, text):
    msg = cls()
    msg._data = text            # past the refusing setter: the publisher side only reads the field
    return msg


def test_a_message_rclpy_cannot_take_is_lost_and_the_next_ones_arrive(tolerant_node, ros_node, poisoned_string):
    received, logger = [], RecordingLogger()
    node, executor = tolerant_node('gwnav_test_tolerant_sub', logger=logger)
    node.create_subscription(poisoned_string, TOPIC, lambda m: received.append(m.data), 10)
    pub = ros_node.create_publisher(poisoned_string, TOPIC, 10)
    wait_for_subscription_count(pub, 1, timeout_s=10.0)
    pub.publish(_message(poisoned_string, 'poison'))
    pub.publish(_message(poisoned_string, 'good 1'))
    pub.publish(_message(poisoned_string, 'good 2'))
    spin_until(lambda: len(received) >= 2, timeout_s=10.0, node=node, what='the two good messages')
    assert received == ['good 1', 'good 2']
    assert executor.failed_takes == {'/' + TOPIC: 1}
    assert len(logger.warnings) == 1 and f'lost a message on /{TOPIC}' in logger.warnings[0]


def test_an_exception_in_a_callback_still_ends_the_spin(tolerant_node, ros_node):
    from std_msgs.msg import String

    def callback(msg):
        raise ZeroDivisionError(msg.data)

    node, executor = tolerant_node('gwnav_test_tolerant_cb')
    node.create_subscription(String, TOPIC + '_cb', callback, 10)
    pub = ros_node.create_publisher(String, TOPIC + '_cb', 10)
    wait_for_subscription_count(pub, 1, timeout_s=10.0)
    pub.publish(String(data='boom'))
    with pytest.raises(ZeroDivisionError, match='boom'):
        spin_until(lambda: False, timeout_s=10.0, node=node, what='the callback to raise')
    assert executor.failed_takes == {}
