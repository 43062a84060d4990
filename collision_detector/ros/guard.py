"""
The error boundary of the node's callbacks: an unexpected exception is contained, not fatal.

An exception escaping a callback would end rclpy's spin, and with it every output: a
consumer of ``~/collision`` would see the flag simply stop. The node instead catches it where
a message is handled, judges that sample unsafe, and carries on. :class:`ErrorGuard` keeps
the account: it logs each kind of error with its traceback once (then throttled), counts it
for ``/diagnostics``, and declares the node broken when the same error keeps recurring for
longer than :attr:`ErrorGuard.fatal_after`: the fault is then lasting (a bad model, a bug hit
by every sample), every flag would be ``true`` anyway, and a restart by a supervisor is the
better remedy (``main`` exits non-zero).
"""

from dataclasses import dataclass
import time
import traceback
from typing import Callable, Dict, Optional, Tuple


@dataclass
class _Streak:
    """One kind of error recurring: when it began, when it was last seen, how often."""

    first: float
    last: float
    count: int


class ErrorGuard:
    """
    Counts and judges the unexpected exceptions caught at the callback boundary.

    Parameters
    ----------
    logger : rclpy logger
        Receives the error with its traceback (ERROR), once per kind, then throttled.
    clock : callable
        Returns monotonic seconds (injectable for tests).

    Attributes
    ----------
    fatal_after : float
        s; the same error recurring for longer than this is lasting: :attr:`fatal` is set.
        Long enough for a transient (a degenerate frame or two, a burst of odd input) to
        pass, short against a supervisor's restart (a few seconds of ``true`` flags).
    gap : float
        s; an error not seen for this long ends its streak (the fault was transient).
    errors : int
        Errors caught since the start.
    last : str
        The latest error, one line.
    fatal : str or None
        Why the node should exit, once a streak outlasted :attr:`fatal_after`.

    """

    fatal_after = 5.0
    gap = 1.0
    log_every = 5.0  # s, between two log lines of the same kind of error

    def __init__(self, logger, clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self._clock = clock
        self._streaks: Dict[Tuple[str, str, int], _Streak] = {}
        self._logged: Dict[Tuple[str, str, int], float] = {}
        self.errors = 0
        self.last = ''
        self.fatal: Optional[str] = None

    def caught(self, where: str, error: BaseException):
        """Account for ``error`` raised while handling ``where`` (e.g. 'wrench sample')."""
        now = self._clock()
        key = _kind(error)
        self.errors += 1
        self.last = f'{type(error).__name__} in {where}: {error}'
        streak = self._streaks.get(key)
        if streak is None or now - streak.last > self.gap:
            streak = self._streaks[key] = _Streak(first=now, last=now, count=0)
        streak.last = now
        streak.count += 1
        logged = self._logged.get(key)
        if logged is None:
            self._logger.error(
                f'unexpected {self.last} (sample judged unsafe; the node carries on):\n'
                + ''.join(traceback.format_exception(error)).rstrip())
            self._logged[key] = now
        elif now - logged >= self.log_every:
            self._logger.error(f'unexpected {self.last} again ({streak.count} times in '
                               f'{now - streak.first:.1f} s)')
            self._logged[key] = now
        lasting = now - streak.first
        if self.fatal is None and lasting > self.fatal_after:
            self.fatal = (f'{self.last}: recurring for {lasting:.1f} s ({streak.count} '
                          'times); exiting for a restart')
            self._logger.fatal(self.fatal)


def _kind(error: BaseException) -> Tuple[str, str, int]:
    """Identify an error by its type and the line that raised it (messages carry numbers)."""
    frames = traceback.extract_tb(error.__traceback__)
    origin = frames[-1] if frames else None
    return (type(error).__name__, origin.filename if origin else '',
            origin.lineno if origin else 0)
