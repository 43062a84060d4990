"""
The pieces of rclpy's private API the node relies on, behind one small adapter.

Jazzy's rclpy offers no public way to (1) see the parameter overrides a params file gave
before they are declared (needed to warn about unknown names and to name a wrongly typed
value), (2) take a queued message without an executor wake-up per message, with the
time it arrived (needed to see how far behind its input the node runs), nor (3) wait for
the sensor subscriptions alone (both needed to keep up at kHz rates: the executor costs
more per wake-up than the core per sample). ``test/test_rclpy_private.py`` pins them, so a
point release that changes them breaks that test, not the node.
"""

from contextlib import ExitStack
from typing import Any, Dict, Optional, Sequence, Tuple

from rclpy.exceptions import InvalidHandle
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription


def parameter_overrides(node: Node) -> Dict[str, Any]:
    """Return the parameters given to ``node`` (params files, ``-p``), name to Parameter."""
    return dict(getattr(node, '_parameter_overrides', {}))


def take(subscription: Subscription) -> Optional[Any]:
    """
    Take one queued message without waiting, None when none is queued.

    For a raw subscription the message is the serialized bytes.
    """
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except InvalidHandle:  # destroyed while shutting down
        return None
    return None if taken is None else taken[0]


def take_with_arrival(subscription: Subscription) -> Optional[Tuple[Any, float]]:
    """
    Take one queued message without waiting, with the time the middleware received it.

    Returns
    -------
    (message, float) or None
        The message (bytes for a raw subscription) and its arrival, s on the system clock
        (``time.time()``'s); None when none is queued.

    """
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except InvalidHandle:  # destroyed while shutting down
        return None
    if taken is None:
        return None
    return taken[0], taken[1]['received_timestamp'] * 1e-9


class InputWait:
    """
    Wait until one of a few subscriptions has a message, without the executor.

    The executor builds its wait set from every entity of the node (the publishers' event
    handlers, the parameter services, the timers: some twenty) and dispatches in Python on
    each wake-up, which costs several times a wait on the two sensor subscriptions alone.
    The handles stay in use until :meth:`close`, which must come before the node is
    destroyed.
    """

    def __init__(self, node: Node, subscriptions: Sequence[Subscription]):
        self._handles = tuple(subscription.handle for subscription in subscriptions)
        self._stack = ExitStack()
        for handle in self._handles + (node.context.handle,):
            self._stack.enter_context(handle)
        self._wait_set = _rclpy.WaitSet(len(self._handles), 0, 0, 0, 0, 0,
                                        node.context.handle)

    def wait(self, timeout: float) -> bool:
        """Wait at most ``timeout`` (s); return whether a subscription has a message."""
        wait_set = self._wait_set
        wait_set.clear_entities()
        for handle in self._handles:
            wait_set.add_subscription(handle)
        wait_set.wait(max(0, int(timeout * 1e9)))
        return bool(wait_set.get_ready_entities('subscription'))

    def close(self):
        """Release the handles."""
        self._stack.close()
