"""
What the node relies on of rclpy's private API, pinned (collision_detector.ros.rclpy_private).

A Jazzy point release that changes either piece breaks these tests, not the node in the field.
"""

from collision_detector.ros import rclpy_private
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
import ros_helpers as rh

DOMAIN = rh.domain_id(10)


def test_parameter_overrides_are_seen_before_declaration():
    with rh.ros_context(DOMAIN) as context:
        node = Node('overrides', context=context, parameter_overrides=[
            Parameter('detection.debounce_time', value=0.004), Parameter('typo', value=1)])
        try:
            overrides = rclpy_private.parameter_overrides(node)
            assert overrides['detection.debounce_time'].value == 0.004
            assert overrides['typo'].value == 1
            assert not node.has_parameter('typo')  # seen, yet not declared
        finally:
            node.destroy_node()


def test_take_returns_queued_raw_messages_in_order_then_none():
    with rh.ros_context(DOMAIN) as context:
        node = Node('take', context=context)
        try:
            qos = QoSProfile(depth=10)
            subscription = node.create_subscription(WrenchStamped, 'w', lambda _: None, qos,
                                                    raw=True)
            publisher = node.create_publisher(WrenchStamped, 'w', qos)
            assert rh.wait_for(lambda: publisher.get_subscription_count() == 1, 5.0)
            assert rclpy_private.take(subscription) is None
            for k in range(3):
                msg = WrenchStamped()
                msg.wrench.force.x = float(k)
                publisher.publish(msg)
            data = []

            def three_taken():
                taken = rclpy_private.take(subscription)
                if taken is not None:
                    data.append(taken)
                return len(data) == 3

            assert rh.wait_for(three_taken, 5.0)
            assert all(isinstance(d, bytes) for d in data)
            assert [deserialize_message(d, WrenchStamped).wrench.force.x for d in data] \
                == [0.0, 1.0, 2.0]
            assert rclpy_private.take(subscription) is None
            node.destroy_subscription(subscription)
        finally:
            node.destroy_node()
