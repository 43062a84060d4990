"""
Collision decision: the seed's per-axis thresholds, with debounce and release hysteresis.

The seed flags a collision (S = 1) as soon as any compensated force component leaves
[-δ_f, δ_f] or any moment component leaves [-δ_m, δ_m]. Alone, that makes the flag chatter
around the threshold while a push builds up or fades, and a single spike raises it. Here a
collision starts once some axis has exceeded its threshold for ``debounce_time`` without a
break, and ends once every axis has stayed below ``release_ratio`` times its threshold for
``release_time``.
"""

from dataclasses import dataclass, field
import math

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
        Release band as a fraction of the thresholds, in (0, 1].

    """

    force_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.4923))
    torque_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.05))
    debounce_time: float = 0.002
    release_time: float = 0.05
    release_ratio: float = 0.5

    @property
    def thresholds(self) -> np.ndarray:
        """(6,) thresholds [δ_f, δ_m] per axis, N and N m."""
        return np.concatenate((self.force_threshold, self.torque_threshold))


def exceeds(wrench: np.ndarray, thresholds: np.ndarray) -> bool:
    """Seed's S: whether any component of a (6,) wrench lies outside ±thresholds."""
    return bool(np.any(np.abs(wrench) > thresholds))


class CollisionDetector:
    """Debounced, hysteretic collision state; the only state of the decision."""

    def __init__(self, config: DetectionConfig):
        self.config = config
        self.active = False
        self._exceed_since = math.nan
        self._calm_since = math.nan

    def reset(self):
        """Back to "no collision", forgetting partial exceedances."""
        self.active = False
        self._exceed_since = math.nan
        self._calm_since = math.nan

    def update(self, stamp: float, exceeded: bool, calm: bool) -> bool:
        """
        Advance the state with one sample.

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
        if exceeded:
            if math.isnan(self._exceed_since):
                self._exceed_since = stamp
        else:
            self._exceed_since = math.nan
        if calm:
            if math.isnan(self._calm_since):
                self._calm_since = stamp
        else:
            self._calm_since = math.nan
        if not self.active:
            self.active = exceeded and stamp - self._exceed_since >= config.debounce_time - 1e-9
        elif calm and stamp - self._calm_since >= config.release_time - 1e-9:
            self.active = False
        return self.active
