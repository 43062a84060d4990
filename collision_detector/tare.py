"""
Taring: the mean of measured - predicted over a number of samples becomes the sensor bias.

A tare removes a constant offset of the sensor. It is no substitute for a payload: a
payload's load changes with the pose and the motion (set or identify ``payload.*``).
"""

from typing import List, Optional, Tuple

import numpy as np

# (success, message) of a finished tare.
Outcome = Tuple[bool, str]


class Tare:
    """
    One tare at a time: started, fed samples, finished or cancelled.

    Parameters
    ----------
    samples : int
        Samples averaged.

    """

    def __init__(self, samples: int):
        self.samples = samples
        self._offsets: Optional[List[np.ndarray]] = None

    @property
    def running(self) -> bool:
        """Whether a tare is collecting samples."""
        return self._offsets is not None

    def start(self) -> Optional[str]:
        """Start collecting; returns why not (one already runs), else None."""
        if self.running:
            return 'a tare is already in progress'
        self._offsets = []
        return None

    def cancel(self, reason: str) -> Optional[Outcome]:
        """Abandon a tare in progress; returns its (failed) outcome, None if none ran."""
        if not self.running:
            return None
        self._offsets = None
        return False, reason

    def add(self, offset: np.ndarray) -> Optional[Tuple[Outcome, np.ndarray]]:
        """
        Take one sample of measured - predicted, (6,) N and N m in the sensor frame.

        Returns
        -------
        ((bool, str), numpy.ndarray) or None
            Once enough samples are in: the outcome and the new (6,) bias.

        """
        offsets = self._offsets
        offsets.append(offset)
        if len(offsets) < self.samples:
            return None
        bias = np.mean(offsets, axis=0)
        self._offsets = None
        message = 'bias set from {} samples: force [{:.3f} {:.3f} {:.3f}] N, ' \
            'moment [{:.4f} {:.4f} {:.4f}] N m'.format(self.samples, *bias)
        return (True, message), bias
