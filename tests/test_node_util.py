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


def test_timers_services_coroutines_and_late_entities_run_as_in_rclpy(tolerant_node, ros_node):
    """The executor keeps its wait set between spins: a timer, the node's parameter services (answered to a
    client in another node), a coroutine callback and a subscription created after spinning began all run."""
    from rcl_interfaces.srv import GetParameters
    from std_msgs.msg import String

    node, executor = tolerant_node('gwnav_test_tolerant_all')
    node.declare_parameter('answer', 42)
    ticks, received = [], []
    node.create_timer(0.01, lambda: ticks.append(1))
    spin_until(lambda: len(ticks) >= 3, timeout_s=10.0, node=node, what='three timer ticks')

    async def on_message(msg):
        received.append(msg.data)

    node.create_subscription(String, TOPIC + '_late', on_message, 10)   # after the wait set was built
    pub = ros_node.create_publisher(String, TOPIC + '_late', 10)
    wait_for_subscription_count(pub, 1, timeout_s=10.0)
    pub.publish(String(data='late'))
    spin_until(lambda: received, timeout_s=10.0, node=node, what='the late subscription')
    assert received == ['late']

    client = ros_node.create_client(GetParameters, '/gwnav_test_tolerant_all/get_parameters')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(GetParameters.Request(names=['answer']))
    deadline_spins = 0
    while not future.done() and deadline_spins < 500:       # both nodes spin in this thread
        executor.spin_once(timeout_sec=0.01)
        ros_node.executor.spin_once(timeout_sec=0.01)
        deadline_spins += 1
    assert future.done(), 'the parameter service did not answer'
    assert future.result().values[0].integer_value == 42
    assert executor.failed_takes == {}


def test_spin_once_returns_after_shutdown(tolerant_node):
    node, executor = tolerant_node('gwnav_test_tolerant_down')
    executor.spin_once(timeout_sec=0.01)
    executor.shutdown(timeout_sec=1.0)
    executor.spin_once(timeout_sec=5.0)        # returns at once: nothing to wait on


def test_an_executor_interrupted_in_its_constructor_is_collected_silently():
    """SIGINT inside rclpy's ``Executor.__init__`` (a node stopped right after it was ready) leaves an object
    whose ``__del__`` reads ``_sigint_gc``: it must not raise (a CI run printed that AttributeError)."""
    from guidewire_common.ros.executor import TolerantExecutor
    partial = TolerantExecutor.__new__(TolerantExecutor)
    partial.__del__()
