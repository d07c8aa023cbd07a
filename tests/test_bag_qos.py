"""How the recorder and the player choose QoS from the offered / recorded profiles (rosbag2's rules)."""
import pytest
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability, QosReliability

from guidewire_bringup.core.bag_write import qos_profile
from guidewire_bringup.ros.bag_qos import message_class, publisher_qos, subscription_qos, to_bag_qos
from guidewire_common.ros import qos as graph_qos


@pytest.mark.unit
def test_recorder_request_matches_every_offer():
    both = subscription_qos([graph_qos.JOINT_STATES, graph_qos.SHAPE], depth=100)
    assert both.reliability == ReliabilityPolicy.BEST_EFFORT and both.depth == 100
    latched = subscription_qos([graph_qos.LATCHED, graph_qos.EPISODE], depth=7)
    assert latched.reliability == ReliabilityPolicy.RELIABLE
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    mixed = subscription_qos([graph_qos.LATCHED, graph_qos.JOINT_STATES], depth=7)
    assert mixed.durability == DurabilityPolicy.VOLATILE


@pytest.mark.unit
def test_player_offer_follows_the_recorded_profiles():
    latched = publisher_qos([qos_profile(transient_local=True, depth=3)])
    assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL and latched.depth == 3
    volatile = publisher_qos([qos_profile(depth=10)], min_volatile_depth=100)
    assert volatile.reliability == ReliabilityPolicy.RELIABLE and volatile.depth == 100
    mixed = publisher_qos([qos_profile(), qos_profile(reliable=False)])
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert publisher_qos([]).reliability == ReliabilityPolicy.RELIABLE


@pytest.mark.unit
def test_offered_profile_round_trips_into_metadata_form():
    offered = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL, deadline=Duration(seconds=2))
    q = to_bag_qos(offered)
    assert q.reliability == QosReliability.BEST_EFFORT and q.durability == QosDurability.TRANSIENT_LOCAL
    assert (q.deadline.sec, q.deadline.nsec) == (2, 0)
    assert (q.lifespan.sec, q.lifespan.nsec) == (9223372036, 854775807)     # unset = rosbag2's infinite
    assert publisher_qos([q]).deadline == Duration(seconds=2)
    assert message_class('sensor_msgs/msg/Image').__name__ == 'Image'
    with pytest.raises(ValueError):
        message_class('nope_msgs/msg/Nope')
