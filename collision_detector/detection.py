"""
Collision decision: the seed's thresholds, a sequential test on the exceedance, hysteresis.

The seed flags a collision (S = 1) as soon as any compensated force component leaves
[-δ_f, δ_f] or any moment component leaves [-δ_m, δ_m]. Alone, that makes the flag chatter
around the threshold while a push builds up or fades, and a single spike raises it. Here a
collision starts once a run of consecutive exceeding samples has gathered enough evidence,
and ends once every axis has stayed below ``release_ratio`` times its threshold for
``release_time``.

The evidence is a sequential test on the size of the exceedance. Each sample's excess x is
how far its worst axis lies beyond that axis's threshold, in units of the nominal threshold
(x > 0: the seed's S = 1). Each interval between two consecutive exceeding samples counts
its duration weighted by 1 + min(x_before, x_after) / ``excess_scale``; the run starts a
collision when the sum reaches ``debounce_time``. So an exceedance just over the threshold
must last ``debounce_time``, as with a plain debounce, and a larger one proportionally less,
but never fewer than two samples: a run of one sample has no interval. Weighting an
interval by the smaller of its two ends makes a single sample count no more than its
neighbours, so a spike of any size (a glitch of the sensor's bus) adds at most what a
sample at its neighbours' level would, and an isolated one nothing; more exceedance never
delays the decision.

The pipeline judges each sample twice (at once, and settled 10 ms later), so the decision
takes two streams, each tested on its own stamps: a collision starts when either has
gathered enough evidence, and ends when both have been calm long enough.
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
        s; an exceedance just over the thresholds must last this long to start a collision,
        a larger one less (0: at once).
    release_time : float
        s; every axis must stay below the release band this long to end it.
    release_ratio : float
        Release band as a fraction of the thresholds, in (0, 1]: half the threshold keeps
        a fading push from chattering the flag while staying well above the sensor noise.
    excess_scale : float
        Excess (in nominal thresholds) at which an interval counts twice its duration. At
        0.5 two samples at 1 kHz suffice once both lie half a threshold beyond it: sensor
        noise that still leaves the false-alarm rate free of it does not reach that twice
        in a row (at σ = δ / 2.5, 3.7σ per sample), while a push of 20 N or more does
        within a millisecond of crossing.

    """

    force_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.4923))
    torque_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.05))
    debounce_time: float = 0.002
    release_time: float = 0.05
    release_ratio: float = 0.5
    excess_scale: float = 0.5

    @property
    def thresholds(self) -> np.ndarray:
        """Return the (6,) thresholds [δ_f, δ_m] per axis, N and N m."""
        return np.concatenate((self.force_threshold, self.torque_threshold))


def judge(compensated: np.ndarray, thresholds: np.ndarray, nominal: np.ndarray,
          release_ratio: float) -> Tuple[float, bool]:
    """
    Judge one compensated wrench against per-axis thresholds.

    Parameters
    ----------
    compensated : numpy.ndarray
        (6,) N and N m.
    thresholds : numpy.ndarray
        (6,) thresholds this check uses (the nominal ones, possibly widened), N and N m.
    nominal : numpy.ndarray
        (6,) nominal thresholds, the unit of the excess, N and N m.
    release_ratio : float
        Release band as a fraction of ``thresholds``.

    Returns
    -------
    (float, bool)
        The excess max_i (|c_i| - thresholds_i) / nominal_i, positive when some axis lies
        outside ±thresholds (the seed's S = 1); and whether every axis lies inside the
        release band ±release_ratio × thresholds.

    """
    return _judged(compensated.tolist(), thresholds.tolist(), nominal.tolist(), release_ratio)


def _judged(values: list, limits: list, units: list, release_ratio: float
            ) -> Tuple[float, bool]:
    """:func:`judge` on lists of six floats."""
    excess, calm = -math.inf, True
    # A plain loop over six floats costs less than numpy's calls on so small arrays.
    for value, threshold, unit in zip(values, limits, units):
        magnitude = abs(value)
        beyond = (magnitude - threshold) / unit
        if beyond > excess:
            excess = beyond
        if not magnitude / threshold < release_ratio:
            calm = False
    return excess, calm


def judge_many(compensated: np.ndarray, thresholds: np.ndarray, nominal: np.ndarray,
               release_ratio: float) -> Tuple[list, list]:
    """
    Judge wrenches (k, 6) against per-axis thresholds (k, 6) at once, as :func:`judge`.

    Returns
    -------
    (list of float, list of bool)
        Per wrench, the excess and whether it lies inside the release band.

    """
    units = nominal.tolist()
    # A few wrenches per joint state: the loop costs less than numpy's reductions on them.
    judged = [_judged(values, limits, units, release_ratio)
              for values, limits in zip(compensated.tolist(), thresholds.tolist())]
    return [excess for excess, _ in judged], [calm for _, calm in judged]


class _Stream:
    """The evidence of one stream's current run of exceeding samples, and its calm."""

    def __init__(self):
        self.evidence = math.nan  # s; NaN: the last sample did not exceed
        self.excess = 0.0
        self.calm_since = -math.inf
        self.stamp = -math.inf

    def update(self, stamp: float, excess: float, calm: bool, scale: float):
        if not excess > 0.0:
            self.evidence = math.nan
        elif self.evidence != self.evidence:  # NaN: a run begins, no interval yet
            self.evidence = 0.0
            self.excess = excess
        else:
            # The interval since the run's last sample, weighted by its weaker end.
            weaker = excess if excess < self.excess else self.excess
            self.evidence += (stamp - self.stamp) * (1.0 + weaker / scale)
            self.excess = excess
        if not calm:
            self.calm_since = math.nan
        elif math.isnan(self.calm_since):
            self.calm_since = stamp
        self.stamp = stamp

    def exceeding(self, duration: float) -> bool:
        """Whether the current run's evidence reaches ``duration`` (s)."""
        return self.evidence >= duration - 1e-9

    def calm(self, duration: float) -> bool:
        """Whether it has been calm for at least ``duration`` (s); a stream not fed is."""
        if self.calm_since == -math.inf:
            return True
        return self.stamp - self.calm_since >= duration - 1e-9


class CollisionDetector:
    """Sequential, hysteretic collision state: the only state of the decision."""

    def __init__(self, config: DetectionConfig):
        self.config = config
        self.reset()

    def reset(self):
        """Back to "no collision", forgetting partial exceedances."""
        self.active = False
        self._immediate = _Stream()
        self._settled = _Stream()

    def update_settled(self, stamp: float, excess: float, calm: bool):
        """
        Take one sample of the settled stream (its own, older, stamps).

        It counts at the next :meth:`update`, which makes the decision.
        """
        self._settled.update(stamp, excess, calm, self.config.excess_scale)

    def beyond_range(self, stamp: float):
        """
        Take a reading beyond the sensor's range at ``stamp`` (s): a collision at once.

        No debounce (a clipped reading is no number to weigh against noise), and the
        release time counts from the next reading within range.
        """
        self._immediate.update(stamp, math.inf, False, self.config.excess_scale)
        self.active = True

    def update(self, stamp: float, excess: float, calm: bool) -> bool:
        """
        Take one sample of the immediate stream and decide.

        Parameters
        ----------
        stamp : float
            s.
        excess : float
            The sample's excess (:func:`judge`); positive: some axis is outside its
            threshold; infinite for a reading known to be beyond every threshold.
        calm : bool
            Every axis is inside the release band.

        Returns
        -------
        bool
            Whether a collision is active after this sample.

        """
        config = self.config
        self._immediate.update(stamp, excess, calm, config.excess_scale)
        if not self.active:
            debounce = config.debounce_time
            self.active = (self._immediate.exceeding(debounce)
                           or self._settled.exceeding(debounce))
        elif (self._immediate.calm(config.release_time)
              and self._settled.calm(config.release_time)):
            self.active = False
        return self.active
