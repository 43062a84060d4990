"""
The node's work per wake-up, bounded, and how far it runs behind its input.

The node takes queued samples itself, many per executor wake-up (the executor costs more
per wake-up than the core per sample). Taking "until the queue is empty" is unbounded when
the input outpaces the node: the timers, the parameter services and ``~/tare`` would then
never be served. :class:`Budget` bounds a wake-up in time (the work, and the waits for
more input the node makes itself once the queues are empty); what is still queued is taken
at the next wake-up, after the executor has served everything else that is ready.
:func:`serve` is a wake-up: the queued input handled, then the next wrench waited for.

:class:`Lag` measures how far behind the node is: from a message's arrival (the time the
middleware received it, on the system clock) to its judgement. That is the node's own
backlog, whatever clock the stamps come from and however the input is paced. A sample that
waited longer than :attr:`Lag.stale_after` is stale: the node flags it unsafe unjudged, which
costs next to nothing, and so catches up with its input instead of judging ever older
samples (whose verdict would come too late to stop anything).
"""

import math
import time
from typing import Callable, Optional

# s; the longest a wake-up waits for input itself once the queues are empty (within its
# budget): the executor's own wake-up, 200-400 µs, is then paid about once per this time
# under a steady stream instead of once per message.
LINGER = 0.01
# s; the shortest time between two wake-ups for a stream faster than one sample per this
# (a 5 kHz sensor): its samples are then taken a few at a time, each at most this much
# later than one by one, and what a wake-up costs of its own (the thread's switch, the wait
# set, and a lone publication of each output, about three times a publication in a burst)
# is paid once per few samples. A slower stream (1 kHz) is taken one sample per wake-up.
COALESCE = 0.0005


class Budget:
    """
    A time allowance for one wake-up's work.

    Parameters
    ----------
    seconds : float
        s per wake-up, working or waiting for input: at 1 kHz input, 10 ms is ten samples'
        worth of input but about a hundred samples' worth of work, so the node keeps up
        with margin, and a service request or a timer waits at most this long behind the
        input.
    clock : callable
        Returns monotonic seconds.

    """

    def __init__(self, seconds: float = 0.01, clock: Callable[[], float] = time.monotonic):
        self.seconds = seconds
        self._clock = clock
        self._until = 0.0
        self.cut_short = 0  # wake-ups that ended with input still queued

    def start(self):
        """Begin a wake-up's work."""
        self._until = self._clock() + self.seconds

    def left(self) -> bool:
        """Whether there is time for another message in this wake-up."""
        return self._clock() < self._until

    def remaining(self) -> float:
        """Return the time left in this wake-up, s (negative once it is over)."""
        return self._until - self._clock()

    def exhausted(self):
        """Note that the wake-up ended on the budget, input left queued."""
        self.cut_short += 1


class Lag:
    """
    How long the node's judgements wait behind the input: arrival to judgement.

    Parameters
    ----------
    late_after : float
        s; a sample judged this long after its arrival is late: the node is falling behind
        (50 ms: past any jitter of a scheduler or a garbage collection, short against a
        stop's reaction budget).
    stale_after : float
        s; a sample that waited this long is not judged but flagged unsafe (half a second:
        a verdict that late is no use to a stop).
    queue_depth : int or None
        Samples the input queue holds. A sample is stale also once it waited half the
        time the queue spans at the input's rate (:attr:`stale_limit`): a node slower than
        its input then catches up before the queue overflows, at any rate (at 1 kHz and
        a 1000-deep queue, half a second; at 5 kHz, 100 ms). Without it samples would be
        lost in the queue, unflagged, once the backlog reaches the queue's span (200 ms at
        5 kHz), and the node would judge samples that old for as long as it stays behind.
        None: ``stale_after`` alone.

    Attributes
    ----------
    period : float
        s, the input's sample period: the shortest gap between the stamps of two samples
        taken one after the other, over the last :data:`PERIOD_SAMPLES` samples (0 before).
        Behind, the queue may lose samples between two taken ones, but never adds any,
        and while a node takes samples faster than they arrive some of them are
        consecutive; jitter of the stamps makes it shorter (the limit more cautious).
        Arrival times would not do: the middleware delivers in bursts.
    stale_limit : float
        s, the wait beyond which a sample is stale now: ``stale_after``, or half the
        queue's span at ``period`` when that is shorter, but never less than
        ``late_after``.

    """

    PERIOD_SAMPLES = 256

    def __init__(self, late_after: float = 0.05, stale_after: float = 0.5,
                 queue_depth: Optional[int] = None):
        self.late_after = late_after
        self.stale_after = stale_after
        self.queue_depth = queue_depth
        self.stale_limit = stale_after
        self.period = 0.0
        self._stamp = math.nan  # s, of the previous sample
        self._shortest = math.inf  # s, the shortest gap of the samples counted
        self._counted = 0  # samples towards the next period
        self.late = 0  # samples judged late since the start
        self.stale = 0  # samples flagged unsafe unjudged since the start
        self.worst = 0.0  # s, the largest lag since the last :meth:`take_worst`

    def sample(self, arrival: float, now: float, stamp: float = math.nan) -> float:
        """
        Take one sample from the queue: its arrival, the time now (s, system clock), its stamp.

        Returns
        -------
        float
            s, how long it waited; it is stale when that exceeds :attr:`stale_limit`.

        """
        if self.queue_depth:
            gap, self._stamp = stamp - self._stamp, stamp
            if 0.0 < gap < self._shortest:  # NaN (no stamp) and steps back fail
                self._shortest = gap
            self._counted += 1
            if self._counted >= self.PERIOD_SAMPLES:
                if self._shortest < self.stale_after:
                    self.period = self._shortest
                    self.stale_limit = min(self.stale_after, max(
                        self.late_after, 0.5 * self.queue_depth * self.period))
                self._shortest, self._counted = math.inf, 0
        lag = now - arrival
        if lag > self.late_after:
            self.late += 1
        if lag > self.stale_limit:
            self.stale += 1
        if lag > self.worst:
            self.worst = lag
        return lag

    def take_worst(self) -> float:
        """Return the largest lag since the last call (s) and start over."""
        worst, self.worst = self.worst, 0.0
        return worst


def serve(drain: Callable[[], bool], flush: Callable[[], None], budget: Budget, waiting,
          lag: Lag):
    """
    One wake-up: handle the input queued and the input that comes, until ``budget`` ends.

    Once the queues are empty the wake-up waits for the next wrench itself (``waiting``,
    an :class:`~.rclpy_private.InputWait` on the wrench subscription) instead of returning
    to the executor, whose wake-up costs several times the judgement of a sample: under a
    steady stream the executor then turns about once per :data:`LINGER`, serving the
    timers and services that are ready, instead of once per message. Joint states do not
    end that wait: a joint state serves the wrench samples after it, and each wrench's
    wake-up handles the joint states queued before it first; with no wrench coming, a
    joint state is handled at the executor's next turn, within :data:`LINGER`. That spares
    a wake-up per joint state. A stream faster than one sample per :data:`COALESCE` (its
    period from ``lag``) is waited for at most once per :data:`COALESCE`.

    Parameters
    ----------
    drain : callable
        Handles the messages queued within the budget; returns whether it emptied the
        queues.
    flush : callable
        Publishes the outputs queued.
    budget : Budget
        The wake-up's, started.
    waiting : InputWait
        ``wait(timeout s) -> bool``: whether a wrench is queued within the timeout.
    lag : Lag
        Its :attr:`Lag.period` is the wrench stream's.

    """
    woke = time.monotonic()
    while drain():
        flush()
        left = min(budget.remaining(), LINGER)
        if 0.0 < lag.period < COALESCE and left > 0.0:
            time.sleep(max(min(woke + COALESCE - time.monotonic(), left), 0.0))
            left = min(budget.remaining(), LINGER)
        if left <= 0.0 or not waiting.wait(left):
            return
        woke = time.monotonic()
