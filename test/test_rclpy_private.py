"""
What the node relies on of rclpy's private API, pinned (collision_detector.ros.rclpy_private).

A Jazzy point release that changes either piece breaks these tests, not the node in the field.
"""

import time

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


def _raw_loop(node, topic):
    """Return a raw subscription and a publisher on ``topic`` of ``node``, matched."""
    qos = QoSProfile(depth=10)
    subscription = node.create_subscription(WrenchStamped, topic, lambda _: None, qos,
                                            raw=True)
    publisher = node.create_publisher(WrenchStamped, topic, qos)
    assert rh.wait_for(lambda: publisher.get_subscription_count() == 1, 5.0)
    return subscription, publisher


def test_take_returns_queued_raw_messages_in_order_then_none():
    with rh.ros_context(DOMAIN) as context:
        node = Node('take', context=context)
        try:
            subscription, publisher = _raw_loop(node, 'w')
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


def test_take_with_arrival_gives_the_middleware_s_receipt_time():
    with rh.ros_context(DOMAIN) as context:
        node = Node('take_with_arrival', context=context)
        try:
            subscription, publisher = _raw_loop(node, 'a')
            assert rclpy_private.take_with_arrival(subscription) is None
            published = time.time()
            publisher.publish(rh.wrench_msg(1.5, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
            taken = None
            deadline = time.monotonic() + 5.0
            while taken is None and time.monotonic() < deadline:
                taken = rclpy_private.take_with_arrival(subscription)
            assert taken is not None
            data, arrival = taken
            assert deserialize_message(data, WrenchStamped).wrench.force.y == 2.0
            # On the system clock (time.time()'s), between publishing and taking.
            assert published - 1e-3 <= arrival <= time.time()
        finally:
            node.destroy_node()


def test_input_wait_returns_when_either_subscription_has_a_message():
    with rh.ros_context(DOMAIN) as context:
        node = Node('input_wait', context=context)
        try:
            first, first_out = _raw_loop(node, 'one')
            second, second_out = _raw_loop(node, 'two')
            waiting = rclpy_private.InputWait(node, (first, second))
            started = time.monotonic()
            assert not waiting.wait(0.05)  # nothing queued: the timeout
            assert time.monotonic() - started >= 0.04
            for out, subscription in ((second_out, second), (first_out, first)):
                out.publish(rh.wrench_msg(2.0, [1.0] * 6))
                assert waiting.wait(5.0)
                # Waiting took nothing: the message is still queued for take().
                data = rclpy_private.take(subscription)
                assert deserialize_message(data, WrenchStamped).header.stamp.sec == 2
            node.destroy_subscription(first)
            assert not waiting.wait(0.01)  # a subscription gone: no wait, no crash
        finally:
            node.destroy_node()
