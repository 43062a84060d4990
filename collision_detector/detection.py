"""
Collision decision: the seed's per-axis thresholds, with debounce and release hysteresis.

The seed flags a collision (S = 1) as soon as any compensated force component leaves
[-δ_f, δ_f] or any moment component leaves [-δ_m, δ_m]. Alone, that makes the flag chatter
around the threshold while a push builds up or fades, and a single spike raises it. Here a
collision starts once some axis has exceeded its threshold for ``debounce_time`` without a
break, and ends once every axis has stayed below ``release_ratio`` times its threshold for
``release_time``.

The pipeline judges each sample twice (at once, and settled 10 ms later), so the decision
takes two streams, each debounced on its own stamps: a collision starts when either has
exceeded long enough, and ends when both have been calm long enough.
"""

from dataclasses import dataclass, field
import math
from typing import Tuple

import numpy as np


@dataclass(frozen=True)
class DetectionConfig:
    """
    Thresholds and timing of the collision decision.

    Attributes
    ----------
    force_threshold : numpy.ndarray
        (3,) δ_f per axis, N.
    torque_threshold : numpy.ndarray
        (3,) δ_m per axis, N m.
    debounce_time : float
        s; an exceedance must last this long to start a collision (0: at once).
    release_time : float
        s; every axis must stay below the release band this long to end it.
    release_ratio : float
        Release band as a fraction of the thresholds, in (0, 1]: half the threshold keeps
        a fading push from chattering the flag while staying well above the sensor noise.

    """

    force_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.4923))
    torque_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.05))
    debounce_time: float = 0.002
    release_time: float = 0.05
    release_ratio: float = 0.5

    @property
    def thresholds(self) -> np.ndarray:
        """Return the (6,) thresholds [δ_f, δ_m] per axis, N and N m."""
        return np.concatenate((self.force_threshold, self.torque_threshold))


def judge(compensated: np.ndarray, thresholds: np.ndarray, release_ratio: float
          ) -> Tuple[bool, bool]:
    """
    Judge one compensated wrench against per-axis thresholds.

    Returns
    -------
    (bool, bool)
        Whether some axis lies outside ±thresholds (the seed's S = 1), and whether every
        axis lies inside the release band ±release_ratio × thresholds.

    """
    magnitude = np.abs(compensated)
    return (bool((magnitude > thresholds).any()),
            bool((magnitude < release_ratio * thresholds).all()))


class _Stream:
    """How long one stream of samples has been exceeding, and calm, on its own stamps."""

    def __init__(self):
        self.exceed_since = math.nan
        self.calm_since = -math.inf
        self.stamp = -math.inf

    def update(self, stamp: float, exceeded: bool, calm: bool):
        if not exceeded:
            self.exceed_since = math.nan
        elif math.isnan(self.exceed_since):
            self.exceed_since = stamp
        if not calm:
            self.calm_since = math.nan
        elif math.isnan(self.calm_since):
            self.calm_since = stamp
        self.stamp = stamp

    def exceeding(self, duration: float) -> bool:
        """Whether it has exceeded for at least ``duration`` (s), up to its last stamp."""
        return self.stamp - self.exceed_since >= duration - 1e-9

    def calm(self, duration: float) -> bool:
        """Whether it has been calm for at least ``duration`` (s); a stream not fed is."""
        if self.calm_since == -math.inf:
            return True
        return self.stamp - self.calm_since >= duration - 1e-9


class CollisionDetector:
    """Debounced, hysteretic collision state: the only state of the decision."""

    def __init__(self, config: DetectionConfig):
        self.config = config
        self.reset()

    def reset(self):
        """Back to "no collision", forgetting partial exceedances."""
        self.active = False
        self._immediate = _Stream()
        self._settled = _Stream()

    def update_settled(self, stamp: float, exceeded: bool, calm: bool):
        """
        Take one sample of the settled stream (its own, older, stamps).

        It counts at the next :meth:`update`, which makes the decision.
        """
        self._settled.update(stamp, exceeded, calm)

    def update(self, stamp: float, exceeded: bool, calm: bool) -> bool:
        """
        Take one sample of the immediate stream and decide.

        Parameters
        ----------
        stamp : float
            s.
        exceeded : bool
            Some axis is outside its threshold.
        calm : bool
            Every axis is inside the release band.

        Returns
        -------
        bool
            Whether a collision is active after this sample.

        """
        config = self.config
        self._immediate.update(stamp, exceeded, calm)
        streams = (self._immediate, self._settled)
        if not self.active:
            self.active = any(s.exceeding(config.debounce_time) for s in streams)
        elif all(s.calm(config.release_time) for s in streams):
            self.active = False
        return self.active
