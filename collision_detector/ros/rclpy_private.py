"""
The pieces of rclpy's private API the node relies on, behind one small adapter.

Jazzy's rclpy offers no public way to (1) see the parameter overrides a params file gave
before they are declared (needed to warn about unknown names and to name a wrongly typed
value), nor (2) take a queued message without an executor wake-up per message (needed to
keep up at kHz rates: the executor costs more per wake-up than the core per sample), with
the time it arrived (needed to see how far behind its input the node runs), nor (3) wait
for the next message of a few subscriptions without the executor (:class:`InputWait`: its
wake-up rebuilds a wait set of every entity in Python, some 200-400 µs, against tens of µs
for a wait set of two subscriptions).
``test/test_rclpy_private.py`` pins them, so a point release that changes them breaks that
test, not the node.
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
    Block until a message is queued on one of some subscriptions, without an executor.

    The wait releases the GIL (other threads run meanwhile) and returns as soon as a
    message arrives; the messages stay queued for :func:`take`.

    Parameters
    ----------
    node : rclpy.node.Node
        Owner of the subscriptions (its context is waited in).
    subscriptions : sequence of Subscription
        Waited for together.

    """

    def __init__(self, node: Node, subscriptions: Sequence[Subscription]):
        self._subscriptions = tuple(subscriptions)
        self._context = node.context

    def wait(self, timeout: float) -> bool:
        """
        Wait up to ``timeout`` s for a message on any of the subscriptions.

        Returns
        -------
        bool
            True when one is queued; False after the timeout, or when a subscription or
            the context is gone (shutting down).

        """
        try:
            with ExitStack() as held:
                context = self._context.handle
                held.enter_context(context)
                handles = [s.handle for s in self._subscriptions]
                for handle in handles:
                    held.enter_context(handle)
                # Made anew per wait as the executor does (a few µs): none outlives its
                # entities or the context.
                wait_set = _rclpy.WaitSet(len(handles), 0, 0, 0, 0, 0, context)
                wait_set.clear_entities()
                for handle in handles:
                    wait_set.add_subscription(handle)
                wait_set.wait(max(int(timeout * 1e9), 0))
                return bool(wait_set.get_ready_entities('subscription'))
        except (InvalidHandle, RuntimeError):  # destroyed or shut down meanwhile
            return False
