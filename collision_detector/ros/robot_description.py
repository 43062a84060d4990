"""
Waiting for the URDF on the ``robot_description`` topic at start-up.

robot_state_publisher publishes the URDF once, transient local (latched): a subscriber with
the same durability gets it whenever it joins. The node cannot build its model, hence cannot
judge anything, before it has it, so it waits here, saying so, and gives up after
:data:`TIMEOUT` with a :class:`ParameterError` naming ``model.urdf_file``.
"""

import time
from typing import Callable, Optional

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import String

from ..model.validation import ParameterError

TOPIC = 'robot_description'
# s; long enough for a launch file to start robot_state_publisher after the detector.
TIMEOUT = 10.0
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def wait_for_robot_description(node: Node, timeout: float = TIMEOUT,
                               cancelled: Optional[Callable[[], bool]] = None) -> str:
    """
    Spin ``node`` until a URDF arrives on ``robot_description``; return it.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (not yet added to another executor).
    timeout : float
        s to wait at most.
    cancelled : callable, optional
        Polled while waiting; true stops the wait (a signal asked the node to stop).

    Raises
    ------
    ParameterError
        Naming ``model.urdf_file``: nothing arrived in time (or the wait was cancelled).

    """
    received = []
    subscription = node.create_subscription(String, TOPIC, lambda msg: received.append(
        msg.data), LATCHED_QOS)
    topic = node.resolve_topic_name(TOPIC)
    node.get_logger().info(f'model.urdf_file is empty: waiting up to {timeout:g} s for the '
                           f'URDF on {topic} (transient local)')
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not received and time.monotonic() < deadline and not (cancelled and cancelled()):
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_subscription(subscription)
    if not received:
        raise ParameterError('model.urdf_file', f'is empty and no URDF arrived on {topic} '
                                                f'within {timeout:g} s')
    node.get_logger().info(f'URDF received on {topic} ({len(received[-1])} characters)')
    return received[-1]
