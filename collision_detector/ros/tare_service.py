"""
The ``~/tare`` service: start a tare in the pipeline, await its outcome, time it out.

The handler is a coroutine in a reentrant callback group: while it awaits the samples the
inputs and timers stay served, and a second request is answered at once (refused: a tare
is in progress).
"""

from typing import Optional

from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.task import Future
from std_srvs.srv import Trigger


class TareService:
    """
    ``~/tare`` on ``node``, driving ``pipeline``'s tare.

    Parameters
    ----------
    node : rclpy.node.Node
        Hosts the service and the timeout timer.
    pipeline : Pipeline
        Starts and cancels the tare; its results carry the outcome (pass them to
        :meth:`finish`).
    timeout : callable
        Returns the current timeout, s.

    """

    def __init__(self, node: Node, pipeline, timeout):
        self._node = node
        self._pipeline = pipeline
        self._timeout = timeout
        self._future: Optional[Future] = None
        node.create_service(Trigger, '~/tare', self._on_request,
                            callback_group=ReentrantCallbackGroup())

    async def _on_request(self, request: Trigger.Request, response: Trigger.Response):
        refusal = self._pipeline.start_tare()
        if refusal is not None:
            response.success, response.message = False, f'tare refused: {refusal}'
            return response
        timeout = self._timeout()
        future = Future()
        self._future = future

        def expire():
            timer.cancel()
            self.finish(self._pipeline.cancel_tare(
                f'fewer than {self._pipeline.config.tare_samples} wrench samples with a known '
                f'robot state within {timeout} s'))

        timer = self._node.create_timer(timeout, expire)
        try:
            response.success, response.message = await future
        finally:
            self._node.destroy_timer(timer)
            self._future = None
        # One call site per severity: rclpy refuses a call site whose severity changes.
        if response.success:
            self._node.get_logger().info(f'tare: {response.message}')
        else:
            self._node.get_logger().warning(f'tare: {response.message}')
        return response

    def finish(self, outcome):
        """Answer the waiting request with a tare's (success, message), if one waits."""
        future = self._future
        if outcome is not None and future is not None and not future.done():
            future.set_result(outcome)
