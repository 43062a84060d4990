"""
The settled stage: each sample judged again once the centred q̈ estimate covers it.

The immediate check judges a sample at once, with thresholds widened by the causal q̈
estimate's error bound. Samples wait here until joint states reach past them, are judged
again with the centred estimate at the nominal thresholds (a small contact is thus caught a
little later instead of never), and feed the localizer: it sees only settled samples.
"""

from collections import deque
from dataclasses import replace
import math
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from .detection import CollisionDetector, judge_many
from .localization import ContactEstimate, LocalizationConfig
from .prediction import LoadPredictor


class SettledStage:
    """
    Samples waiting for the centred estimate, their judgement and the contact estimate.

    Parameters
    ----------
    predictor : LoadPredictor
        Gives the settled load at a stamp.
    detector : CollisionDetector
        Takes the settled stream's decisions.
    localizer : LeastSquaresLocalizer or ProjectionLocalizer
        Fed the settled compensated wrenches while a contact lasts.
    max_pending : int
        Samples waiting at most (bounded memory).

    """

    def __init__(self, predictor: LoadPredictor, detector: CollisionDetector, localizer,
                 max_pending: int):
        self._predictor = predictor
        self._detector = detector
        self.localizer = localizer
        self._pending: deque = deque(maxlen=max_pending)
        # Called with (stamp, compensated, widening) at every settled judgement: the
        # offline tools' view of the settled stream's statistic (None: nobody listens).
        self.listener: Optional[Callable[[float, np.ndarray, np.ndarray], None]] = None
        self.reset()

    def reconfigure(self, localization: LocalizationConfig):
        """Take new localizer settings (the method itself cannot change)."""
        self.localizer.config = localization

    def reset(self):
        """Forget waiting samples, the contact and its estimate."""
        self._pending.clear()
        self.localizer.reset()
        self.calm = True
        self._localizing = False
        self._estimate: Optional[ContactEstimate] = None
        self._estimated_at = -math.inf
        self._frames = 0  # fed to the localizer since the contact began
        self._estimated_frames = 0  # of them, those the estimate used
        self._placed: tuple = (None, -1, None)

    def add(self, stamp: float, wrench: np.ndarray):
        """Queue a sample (s; (6,) measured N, N m) for its settled judgement."""
        self._pending.append((stamp, wrench))

    @property
    def waiting(self) -> int:
        """Return how many samples wait for their settled judgement."""
        return len(self._pending)

    def run(self, bias: np.ndarray, thresholds: np.ndarray, release_ratio: float
            ) -> Tuple[Tuple[float, np.ndarray], ...]:
        """
        Judge the queued samples the settled predictions now cover; feed the localizer.

        Returns
        -------
        tuple of (float, numpy.ndarray)
            (stamp (s), (6,) settled compensated wrench [N, N m]) of each sample judged now,
            oldest first: what ``~/compensated_wrench`` publishes.

        """
        pending = self._pending
        until = self._predictor.settled_until
        if not pending or pending[0][0] > until:
            return ()
        batch = []
        while pending and pending[0][0] <= until:
            batch.append(pending.popleft())
        stamps, wrenches = zip(*batch)
        judged = self.judge(stamps, np.array(wrenches), bias, thresholds, release_ratio)
        return () if judged is None else self._feed(judged, range(len(stamps)))

    def judge(self, stamps: Sequence[float], wrenches: np.ndarray, bias: np.ndarray,
              thresholds: np.ndarray, release_ratio: float) -> Optional[tuple]:
        """
        Compensate and judge samples against their settled predictions, all at once.

        The numbers only (nothing is queued, fed or decided); each row does not depend on
        the others, so samples judged ahead together get what they would one at a time.

        Parameters
        ----------
        stamps : sequence of float
            (k,) ascending stamps, s, at most :attr:`LoadPredictor.settled_until`.
        wrenches : numpy.ndarray
            (k, 6) measured wrenches, N and N m.
        bias : numpy.ndarray
            (6,) sensor bias, N and N m.
        thresholds : numpy.ndarray
            (6,) nominal thresholds, N and N m.
        release_ratio : float
            Release band as a fraction of the thresholds.

        Returns
        -------
        tuple or None
            (stamps, (k,) inside the settled predictions, (k, 6) compensated [N, N m],
            (k, 6) widenings [N, N m], (k,) excesses, (k,) calm) for :meth:`feed`; None
            when no stamp is inside.

        """
        found = self._predictor.settled_many(stamps)
        if found is None:
            return None
        # Numpy over the samples that settled together (as many as wrench samples come
        # per joint state), Python only for the sequential parts.
        inside, load, widening = found
        compensated = wrenches - load - bias
        excesses, calms = judge_many(compensated, thresholds + widening, thresholds,
                                     release_ratio)
        return stamps, inside, compensated, widening, excesses, calms

    def feed(self, judged: Optional[tuple], row: int) -> Tuple[Tuple[float, np.ndarray], ...]:
        """
        As :meth:`run` for the newest queued sample, judged ahead by :meth:`judge`.

        For a sample due at once (joint states already past it) and alone in the queue:
        it leaves the queue and row ``row`` of ``judged`` is fed as :meth:`run` would.
        """
        self._pending.popleft()
        return () if judged is None else self._feed(judged, (row,))

    def _feed(self, judged: tuple, rows) -> Tuple[Tuple[float, np.ndarray], ...]:
        """Feed the detector and the localizer the judged samples' ``rows``, in order."""
        stamps, inside, compensated, widening, excesses, calms = judged
        predictor, detector = self._predictor, self._detector
        localizer, listener = self.localizer, self.listener
        added = None
        published = []
        for k in rows:
            if not inside[k]:
                continue
            stamp, row, excess = stamps[k], compensated[k], excesses[k]
            published.append((stamp, row))
            if listener is not None:
                listener(stamp, row, widening[k])
            self.calm = calms[k]
            detector.update_settled(stamp, excess, self.calm)
            if excess > 0.0 and not self._localizing:
                # A contact begins: localize from its first settled frame on.
                localizer.reset()
                self._localizing = True
                self._frames = 0
            if self._localizing:
                # At the sample's own stamp: between two joint states a link moves.
                localizer.add(stamp, row, predictor.settled_poses(stamp))
                self._frames += 1
                added = stamp
        if added is not None and (self._estimate is None
                                  or self._frames >= 2 * self._estimated_frames
                                  or added >= self._estimated_at
                                  + self.localizer.config.estimate_period - 1e-9):
            # At a bounded rate: the point is fixed to its link, and contact() moves it
            # with the link at every joint state. Early in a contact, where each estimate
            # still changes much, at every doubling of the frames too (a handful more).
            self._estimate = self.localizer.estimate()
            self._estimated_at = added
            self._estimated_frames = self._frames
        return tuple(published)

    def end_contact(self):
        """Drop the estimate once the collision is over and the settled stream calm."""
        if self.calm:
            self._localizing = False
            self._estimate = None

    @property
    def estimate(self) -> Optional[ContactEstimate]:
        """Return the latest estimate, its point at the pose of its latest frame."""
        return self._estimate

    def contact(self) -> Optional[ContactEstimate]:
        """
        Return the estimate with its point placed at the newest joint state's pose.

        The localizer's latest frame is the settled stage's delay old; the point is fixed
        to its link, so on a moving link it is moved to where the link is now.
        """
        estimate, version = self._estimate, self._predictor.version
        if self._placed[0] is not estimate or self._placed[1] != version:
            poses = self._predictor.current_poses()
            placed = estimate
            if estimate is not None and poses is not None:
                pose = poses[estimate.link]
                placed = replace(estimate,
                                 point=pose[:3, :3] @ estimate.link_point + pose[:3, 3])
            # Placed once per estimate and joint state, not once per wrench sample.
            self._placed = (estimate, version, placed)
        return self._placed[2]
