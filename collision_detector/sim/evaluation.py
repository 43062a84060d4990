"""
Score the detector on the simulated cell: per push, and over the collision-free motion.

The same scoring serves the offline replay (:func:`replay`, the pipeline fed directly with
the cell's arrays, many times faster than real time) and the live demo (the node over DDS),
so the figures quoted in the README, the benchmarks and the acceptance tests are computed
one way.

The seed's error measures are kept beside ours: its force error is the difference of the
magnitudes, ||F_C| - |F_D|| / |F_C|, and its position error the sum of the absolute
component errors over the distance, (ΔP_x + ΔP_y + ΔP_z) / |P_C|. Ours are the Euclidean
norms of the error vectors over |F_C| and |P_C|. Ours is the stricter for the force (a
wrong direction counts), the seed's for the position (a 1-norm is at least the 2-norm);
the acceptance figures use the stricter of each.
"""

from dataclasses import dataclass
import math
from typing import Iterable, Iterator, List, Optional, Sequence

import numpy as np

from .cell import Push
from ..pipeline import Pipeline

# The seed's Table 2 errors, per push: force relative error (%) and position relative
# error (%), its own definitions.
SEED_FORCE_ERROR = (1.896, 2.380, 1.946, 2.648, 1.528, 0.876, 2.250, 0.580, 4.893, 1.886)
SEED_POSITION_ERROR = (1.547, 1.786, 2.392, 2.854, 3.968, 4.826, 7.578, 7.779, 8.526, 8.712)


@dataclass(frozen=True)
class PushScore:
    """
    How one push was detected and located.

    Attributes
    ----------
    index : int
        Push index.
    onset : float
        Push onset, s.
    latency : float
        From onset to the first collision flag, s (NaN: missed).
    true_link, link : int
        Pushed link and estimated link (-1: no estimate).
    true_force, force : numpy.ndarray
        (3,) true and estimated external force, sensor frame, N, at the last sample of the
        push at full force (before its release ramp) with an estimate.
    true_point, point : numpy.ndarray
        (3,) true and estimated contact point, sensor frame, m, same sample.
    well_conditioned : bool
        The estimate was fixed by the frames (else nearest the skeleton).
    conditioning : float
        The estimate's conditioning figure.

    """

    index: int
    onset: float
    latency: float
    true_link: int
    link: int
    true_force: np.ndarray
    force: np.ndarray
    true_point: np.ndarray
    point: np.ndarray
    well_conditioned: bool
    conditioning: float

    @property
    def distance(self) -> float:
        """Distance of the contact from the sensor, m."""
        return float(np.linalg.norm(self.true_point))

    @property
    def force_error(self) -> float:
        """|F_est - F_true| / |F_true|, %."""
        return 100.0 * float(np.linalg.norm(self.force - self.true_force)
                             / np.linalg.norm(self.true_force))

    @property
    def position_error(self) -> float:
        """|P_est - P_true| / |P_true|, %."""
        return 100.0 * float(np.linalg.norm(self.point - self.true_point)) / self.distance

    @property
    def position_error_m(self) -> float:
        """|P_est - P_true|, m."""
        return float(np.linalg.norm(self.point - self.true_point))

    @property
    def seed_force_error(self) -> float:
        """Give the seed's ΔF_D: abs(|F_true| - |F_est|) / |F_true|, %."""
        true = float(np.linalg.norm(self.true_force))
        return 100.0 * abs(true - float(np.linalg.norm(self.force))) / true

    @property
    def seed_position_error(self) -> float:
        """Give the seed's ΔP_D: sum of abs(component errors) / |P_true|, %."""
        return 100.0 * float(np.sum(np.abs(self.point - self.true_point))) / self.distance


@dataclass(frozen=True)
class RunScore:
    """
    Score of one run.

    Attributes
    ----------
    pushes : tuple of PushScore
        One per push, in order.
    false_events : tuple of float
        Stamps of the collision onsets outside every push, s.
    free_rms, free_max : numpy.ndarray
        (6,) RMS and largest |compensated wrench| during collision-free motion, N and N m.
    free_time : float
        Collision-free time scored, s.
    samples : int
        Wrench samples processed.
    faults : int
        Samples the pipeline could not judge.

    """

    pushes: tuple
    false_events: tuple
    free_rms: np.ndarray
    free_max: np.ndarray
    free_time: float
    samples: int
    faults: int


class Scorer:
    """
    Accumulates a run's score, one wrench sample at a time.

    Parameters
    ----------
    pushes : sequence of Push
        The run's pushes.
    settle_time : float
        s; after a push ends, this long is neither free motion nor a false event (the
        release hysteresis is still running).

    """

    def __init__(self, pushes: Sequence[Push], settle_time: float = 0.3):
        self.pushes = tuple(pushes)
        self.settle_time = settle_time
        self._detected = [math.nan] * len(self.pushes)
        self._last: List[Optional[tuple]] = [None] * len(self.pushes)
        # Scored at the last sample at full force (before the release ramp), squared N².
        self._full_force = [(0.99 * push.magnitude) ** 2 for push in self.pushes]
        self._free_sum = np.zeros(6)
        self._free_max = np.zeros(6)
        self._free_count = 0
        self._false_events: List[float] = []
        self._samples = 0
        self._faults = 0
        self._was_collision = False
        self._first_stamp = math.nan
        self._last_stamp = math.nan

    def _push_near(self, stamp: float) -> int:
        """Index of the push whose window (onset to release + settle) holds the stamp."""
        for i, push in enumerate(self.pushes):
            if push.onset <= stamp <= push.release + self.settle_time:
                return i
        return -1

    def add(self, stamp: float, collision: bool, compensated: Optional[np.ndarray],
            contact, truth, fault: Optional[str] = None):
        """
        Score one sample.

        Parameters
        ----------
        stamp : float
            s.
        collision : bool
            The published flag.
        compensated : numpy.ndarray or None
            (6,) compensated wrench, N and N m.
        contact : ContactEstimate or None
            The published estimate.
        truth : Truth
            The cell's ground truth at the sample.
        fault : str or None
            The pipeline's fault, if any.

        """
        self._samples += 1
        self._faults += fault is not None
        if math.isnan(self._first_stamp):
            self._first_stamp = stamp
        self._last_stamp = stamp
        near = self._push_near(stamp)
        onset = collision and not self._was_collision
        self._was_collision = collision
        # A fail-safe flag (state unknown, e.g. before the first joint state) is counted in
        # ``faults``, not as a false collision event.
        if onset and fault is None:
            if near >= 0 and math.isnan(self._detected[near]):
                self._detected[near] = stamp
            elif near < 0:
                self._false_events.append(stamp)
        if (truth.in_contact and contact is not None and compensated is not None
                and truth.force @ truth.force >= self._full_force[truth.push_index]):
            self._last[truth.push_index] = (truth, compensated[:3].copy(), contact)
        if near < 0 and compensated is not None:
            self._free_sum += compensated * compensated
            self._free_max = np.maximum(self._free_max, np.abs(compensated))
            self._free_count += 1

    def score(self) -> RunScore:
        """Return the score so far."""
        pushes = []
        for i, push in enumerate(self.pushes):
            last = self._last[i]
            nan3 = np.full(3, math.nan)
            if last is None:
                truth_force, truth_point, force, point = nan3, nan3, nan3, nan3
                link, well, conditioning, true_link = -1, False, 0.0, push.link
            else:
                truth, force, contact = last
                truth_force, truth_point, point = truth.force, truth.point, contact.point
                link, well = contact.link, contact.well_conditioned
                conditioning, true_link = contact.conditioning, truth.link
            pushes.append(PushScore(
                index=i, onset=push.onset, latency=self._detected[i] - push.onset,
                true_link=true_link, link=link, true_force=truth_force, force=force,
                true_point=truth_point, point=point, well_conditioned=well,
                conditioning=conditioning))
        count = max(self._free_count, 1)
        duration = self._last_stamp - self._first_stamp if self._samples else 0.0
        free_time = duration * self._free_count / max(self._samples, 1)
        return RunScore(pushes=tuple(pushes), false_events=tuple(self._false_events),
                        free_rms=np.sqrt(self._free_sum / count), free_max=self._free_max,
                        free_time=free_time, samples=self._samples, faults=self._faults)


def judge_events(pipeline: Pipeline, events: Iterable[tuple]) -> Iterator[tuple]:
    """
    Feed a cell's events (:meth:`SimulatedCell.run`) through a pipeline, in their order.

    Parameters
    ----------
    pipeline : Pipeline
        A fresh pipeline for the cell's robot.
    events : iterable of tuple
        ``('joint_state', stamp, names, q, dq)`` and ``('wrench', stamp, wrench, truth)``.

    Yields
    ------
    (float, SampleResult, Truth)
        Per wrench sample: its stamp (s), the pipeline's result and the cell's truth.

    """
    for event in events:
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, () if dq is None else dq)
        else:
            _, stamp, wrench, truth = event
            yield stamp, pipeline.process(stamp, wrench), truth


def replay(pipeline: Pipeline, events: Iterable[tuple], pushes: Sequence[Push]) -> RunScore:
    """Feed a cell's events through a pipeline (:func:`judge_events`) and score it."""
    scorer = Scorer(pushes)
    for stamp, result, truth in judge_events(pipeline, events):
        scorer.add(stamp, result.collision, result.compensated, result.contact, truth,
                   result.fault)
    return scorer.score()
