"""
The two pieces of rclpy's private API the node relies on, behind one small adapter.

Jazzy's rclpy offers no public way to (1) see the parameter overrides a params file gave
before they are declared (needed to warn about unknown names and to name a wrongly typed
value), nor (2) take a queued message without an executor wake-up per message (needed to
keep up at kHz rates: the executor costs more per wake-up than the core per sample), with
the time it arrived (needed to see how far behind its input the node runs).
``test/test_rclpy_private.py`` pins both, so a point release that changes them breaks that
test, not the node.
"""

from typing import Any, Dict, Optional, Tuple

from rclpy.exceptions import InvalidHandle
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
