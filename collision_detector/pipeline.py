"""
One wrench sample in, one result out: compensation, detection and localization.

The flow of a sample at stamp t:

1. *Immediate stage.* Joint state at t from the causal window; predicted load;
   compensated = measured - predicted - bias; compared with thresholds widened by what the
   q̈ uncertainty can put on each axis (|B| u, B the load's sensitivity to q̈), and, where
   it lies inside them but beyond the nominal ones, with the set of wrenches that q̈ error
   can make (:func:`~.detection.set_excess`). A real push crosses them at once.
2. *Settled stage.* Samples wait in a short queue until joint states reach ``lookahead``
   past their stamp; then q̈ comes from a window centred on the stamp, precise even where q̈
   changes, and the sample is compared with the nominal thresholds. A small contact is thus
   caught ``lookahead`` later instead of never, and the localizer is fed only settled
   samples.
3. The detector (a sequential test on each stage's exceedance, hysteresis) takes both
   stages' judgements; while a collision is active the localizer gives the contact point.

Everything here is plain numpy and Pinocchio, so the same object replays recorded arrays
offline (tests, benchmarks) as fast as the machine allows.
"""

from collections import deque
from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .detection import CollisionDetector, DetectionConfig, judge, judge_axes, set_excess
from .joint_state import JointStateConfig
from .localization import (ContactEstimate, LeastSquaresLocalizer, LocalizationConfig,
                           ProjectionLocalizer)
from .model.description import RigidBody
from .model.dynamics import RobotDynamics
from .prediction import LoadPredictor
from .settled import SettledStage
from .tare import Tare

LOCALIZERS = {'least_squares': LeastSquaresLocalizer, 'projection': ProjectionLocalizer}


@dataclass(frozen=True)
class PipelineConfig:
    """
    Everything the pipeline needs besides the robot.

    Attributes
    ----------
    detection, joint_state, localization
        Settings of the three stages.
    fail_safe : bool
        Report a collision while the robot's state is unknown.
    sensor_frame_id : str
        When not empty, wrenches in another frame are refused.
    saturation : numpy.ndarray or None
        (6,) sensor range per axis, N and N m; a reading at or beyond it is a collision.
    bias : numpy.ndarray
        (6,) configured sensor bias [N, N m], subtracted until a tare replaces it (e.g.
        the offset of a sensor that reads more than the thresholds when unloaded, which
        a tare, refused during a collision, could not remove).
    tare_samples : int
        Samples averaged by a tare.
    max_pending : int
        Samples waiting for the settled stage at most (bounded memory).
    jump_back_samples : int
        Consecutive wrench samples stamped more than ``joint_state.timeout`` before the
        last one judged that mean time itself jumped back (simulated time looping) and
        reset the buffers; fewer are strays (a second publisher, a bag played on the
        side), each refused as a fault. Ten: 10 ms at 1 kHz, a delay a loop's restart
        does not notice, far more strays in a row than a second source interleaves.
    joint_jump_back_samples : int
        The same for joint states: consecutive ones (none stored between) stamped more
        than ``joint_state.timeout`` before the newest buffered one that mean time jumped
        back; fewer are strays, each refused (not stored, the buffers untouched). Five,
        fewer than the wrenches' ten, for a stream at a tenth to a half of their rate:
        10 ms at 500 Hz, 50 ms at 100 Hz, about half the warm-up that follows the reset
        anyway (the simulated cell's: 18 ms at 500 Hz, 90 ms at 100 Hz), and the wrenches
        of the new timeline, refused meanwhile, reset at their tenth if that comes first.
        A stray source interleaved with the real stream brings one in a row while no
        faster than it, five only beyond four times its rate. A joint state stamped more
        than the timeout after the newest buffered one and after the last wrench taken
        is held instead (see :meth:`Pipeline.add_joint_state`).
    batched_from : int
        :meth:`Pipeline.process_batch` judges runs of at least this many samples in numpy,
        shorter ones one by one through :meth:`Pipeline.process`. Five: below, a batch's
        numpy calls cost about what process's plain Python does (bench/speed.py's batch
        table); the results are the same either way.

    """

    detection: DetectionConfig = field(default_factory=DetectionConfig)
    joint_state: JointStateConfig = field(default_factory=JointStateConfig)
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    fail_safe: bool = True
    sensor_frame_id: str = ''
    saturation: Optional[np.ndarray] = None
    bias: np.ndarray = field(default_factory=lambda: np.zeros(6))
    tare_samples: int = 100
    max_pending: int = 200
    jump_back_samples: int = 10
    joint_jump_back_samples: int = 5
    batched_from: int = 5


@dataclass(frozen=True)
class SampleResult:
    """
    What the pipeline concluded from one wrench sample.

    Attributes
    ----------
    stamp : float
        s, the sample's stamp.
    collision : bool
        The safety flag (true also for unknown state when fail-safe).
    compensated : numpy.ndarray or None
        (6,) external wrench [N, N m] about the sensor origin, sensor frame; None when the
        robot's state or the reading is unknown.
    thresholds : numpy.ndarray or None
        (6,) thresholds the immediate stage used, N and N m.
    contact : ContactEstimate or None
        While a collision is active and an estimate exists.
    fault : str or None
        Why this sample could not be judged, or what was wrong with it.
    onset : bool
        A collision started at this sample.
    tare : tuple of (bool, str) or None
        Outcome of a tare that finished at this sample.
    settled : tuple of (float, numpy.ndarray)
        (stamp (s), (6,) compensated wrench [N, N m]) of the earlier samples (this one
        included) that the centred q̈ estimate covered at this sample, oldest first: the
        accurate compensated wrench, the one ``~/compensated_wrench`` publishes.

    """

    stamp: float
    collision: bool
    compensated: Optional[np.ndarray] = None
    thresholds: Optional[np.ndarray] = None
    contact: Optional[ContactEstimate] = None
    fault: Optional[str] = None
    onset: bool = False
    tare: Optional[Tuple[bool, str]] = None
    settled: Tuple[Tuple[float, np.ndarray], ...] = ()


@dataclass(frozen=True)
class JerkReport:
    """
    Joint states whose two q̈ estimates disagree beyond their bounds, over one period.

    The causal q̈ bound assumes |jerk| <= ``max_jerk`` (and the measured encoder noise);
    the centred estimate of the same joint state, a look-ahead later, has its own bound.
    Where the two differ by more than both bounds together, an assumption was broken:
    the motion was harsher than ``max_jerk`` (or the encoders noisier than measured), and
    the immediate check's widening was too narrow at that joint state.

    Attributes
    ----------
    counts : numpy.ndarray
        (n,) per joint, the joint states beyond the bounds in the period.
    worst_ratio : float
        Largest |q̈ centred - q̈ causal| / (causal bound + centred bound) in the period,
        over the joints (above 1: beyond); 0 when no joint state was compared.
    worst_joint : int
        Index of the joint where ``worst_ratio`` was seen (-1: none).
    beyond : int
        Joint states beyond the bounds at some joint in the period.
    checked : int
        Joint states compared in the period.

    """

    counts: np.ndarray
    worst_ratio: float = 0.0
    worst_joint: int = -1
    beyond: int = 0
    checked: int = 0


# Settled joint states compared together: numpy over the batch, not a few calls for each.
_JERK_BATCH = 32


class JerkBoundCheck:
    """
    Compares each settled joint state's q̈ with its immediate twin's; counts the breaches.

    It observes only: no judgement of the pipeline depends on it, so the comparisons wait
    for a batch, or for the report (:meth:`take`).

    Parameters
    ----------
    n : int
        Number of joints.

    """

    def __init__(self, n: int):
        self._n = n
        self._checked_until = -math.inf  # s; newest settled stamp taken
        self._waiting = []  # settled predictions with a twin, not compared yet
        self._start_period()

    def _start_period(self):
        self._counts = np.zeros(self._n, dtype=int)
        self._worst_ratio = 0.0
        self._worst_joint = -1
        self._beyond = self._checked = 0

    def restart(self):
        """Forget where the comparison was (the joint states were forgotten)."""
        self._checked_until = -math.inf

    def update(self, predictor: LoadPredictor):
        """Take the settled predictions made since the last call, to compare with their twins."""
        waiting = self._waiting
        for prediction in predictor.settled_after(self._checked_until):
            self._checked_until = prediction.stamp
            if prediction.twin is not None:
                waiting.append(prediction)
        if len(waiting) >= _JERK_BATCH:
            self._compare()

    def _compare(self):
        """Compare the waiting predictions' q̈ with their twins', one row per joint state."""
        waiting = self._waiting
        if not waiting:
            return
        self._waiting = []
        settled = np.array([prediction.state.ddq for prediction in waiting])
        causal = np.array([prediction.twin.state.ddq for prediction in waiting])
        bound = (np.array([prediction.state.ddq_uncertainty for prediction in waiting])
                 + np.array([prediction.twin.state.ddq_uncertainty for prediction in waiting]))
        ratio = np.abs(settled - causal) / np.maximum(bound, 1e-12)
        self._checked += len(waiting)
        worst = np.maximum.reduce(ratio, axis=1)
        beyond = worst > 1.0
        if beyond.any():  # the rare case: the per-joint counts only then
            self._counts += np.count_nonzero(ratio[beyond] > 1.0, axis=0)
            self._beyond += int(np.count_nonzero(beyond))
        # The first of the largest, as comparing one joint state after the other finds it.
        first = int(worst.argmax())
        if worst[first] > self._worst_ratio:
            self._worst_ratio = float(worst[first])
            self._worst_joint = int(ratio[first].argmax())

    def take(self) -> JerkReport:
        """Return the period's report and start a new period."""
        self._compare()
        report = JerkReport(counts=self._counts, worst_ratio=self._worst_ratio,
                            worst_joint=self._worst_joint, beyond=self._beyond,
                            checked=self._checked)
        self._start_period()
        return report


class _Prepared:
    """
    What the regular samples of a batch need alone, computed for all of them at once.

    Valid while the pipeline's predictions are the ones it was computed from
    (:meth:`current`): a sample that :meth:`Pipeline.process` takes may reset them. The
    bias cannot change meanwhile: only a tare changes it, and while one runs every sample
    goes through :meth:`Pipeline.process`, so nothing is prepared before it ends.

    Parameters
    ----------
    pipeline : Pipeline
        The pipeline, as it is before sample ``start``.
    times, values : numpy.ndarray
        (k,) stamps (s) and (k, 6) wrenches (N, N m) of the batch.
    regular : list of bool
        (k,) the samples without an input fault, within range.
    start : int
        The first sample to prepare.

    Attributes
    ----------
    rows : list
        Per sample of the batch, its row in the arrays below (-1: not prepared).
    reasons : list
        Per row, None or why the robot's state is unknown at its stamp.
    compensated, thresholds : numpy.ndarray
        (m, 6) measured - predicted - bias and the widened thresholds, N and N m.
    excess, calm, ask_set : list
        Per row, the axes' excess and calm (:func:`~.detection.judge`) and whether the
        q̈-error set must be asked.
    due : list
        Per row, whether its stamp is settled at once (joint states already past it).
    settled : tuple or None
        :meth:`SettledStage.judge` of the due rows, in order of stamp.
    settled_rows : dict
        Sample index to its row in ``settled``.

    """

    def __init__(self, pipeline: 'Pipeline', times: np.ndarray, values: np.ndarray,
                 regular: list, start: int):
        predictor, config = pipeline.predictor, pipeline.config
        self.version = predictor.version
        if all(regular[start:]):
            # The usual case: views, and sample i at row i - start.
            indices = np.arange(start, len(times))
            self.rows = range(-start, len(times) - start)
            stamps, wrenches = times[start:], values[start:]
        else:
            indices = np.flatnonzero(regular[start:]) + start
            rows = np.full(len(times), -1)
            rows[indices] = np.arange(len(indices))
            self.rows = rows.tolist()
            stamps, wrenches = times[indices], values[indices]
        self.reasons, load, widening = predictor.immediate_many(stamps)
        nominal = pipeline._thresholds
        release_ratio = config.detection.release_ratio
        self.compensated = wrenches - load - pipeline.bias
        self.thresholds = nominal + widening
        excess, calm, magnitude = judge_axes(self.compensated, self.thresholds, nominal,
                                             release_ratio)
        self.excess, self.calm = excess.tolist(), calm.tolist()
        margin = config.detection.set_margin
        # Mostly none asks (free motion lies further inside): then two calls, not five.
        self.ask_set = [False] * len(stamps)
        if (excess > -margin).any():
            self.ask_set = ((magnitude > nominal).any(axis=1) & (-margin < excess)
                            & (excess <= 0.0)).tolist()
        until = predictor.settled_until
        self.due = [False] * len(stamps)
        self.settled, self.settled_rows = None, {}
        if stamps.min() <= until:
            self._judge_settled(pipeline, stamps, wrenches, indices, stamps <= until)

    def _judge_settled(self, pipeline: 'Pipeline', stamps: np.ndarray, wrenches: np.ndarray,
                       indices: np.ndarray, due: np.ndarray):
        """Judge ahead the rows ``due`` at once (the joint states are past them)."""
        self.due = due.tolist()
        if any(self.reasons):
            due &= np.array([reason is None for reason in self.reasons], dtype=bool)
        ahead = np.flatnonzero(due)
        times_due = stamps[ahead]
        if not (times_due[1:] > times_due[:-1]).all():
            # In order of stamp: a stray stamped before the one before it goes through
            # process (a fault there), the rest as if it were not there.
            newest = np.maximum.accumulate(times_due)
            later = times_due > np.concatenate(((-math.inf,), newest[:-1]))
            ahead, times_due = ahead[later], times_due[later]
        if len(ahead):
            self.settled = pipeline.settled.judge(
                times_due.tolist(), wrenches[ahead], pipeline.bias, pipeline._thresholds,
                pipeline.config.detection.release_ratio)
            self.settled_rows = dict(zip(indices[ahead].tolist(), range(len(ahead))))

    def current(self, pipeline: 'Pipeline') -> bool:
        """Whether the predictions are still the ones prepared from."""
        return self.version == pipeline.predictor.version


class Pipeline:
    """
    The detector's whole numerical state for one robot and one sensor.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot.
    config : PipelineConfig
        Settings; replace with :meth:`reconfigure` (thresholds may change at run time).

    """

    def __init__(self, dynamics: RobotDynamics, config: PipelineConfig = PipelineConfig()):
        self.dynamics = dynamics
        self.config = config
        self.predictor = LoadPredictor(dynamics, config.joint_state)
        self.detector = CollisionDetector(config.detection)
        if config.localization.method == 'least_squares':
            localizer = LeastSquaresLocalizer(dynamics.skeletons, config.localization,
                                              radii=dynamics.description.radii)
        else:
            localizer = ProjectionLocalizer(dynamics.skeletons, config.localization)
        self.settled = SettledStage(self.predictor, self.detector, localizer,
                                    config.max_pending)
        self.tare = Tare(config.tare_samples)
        self.bias = np.array(config.bias, dtype=float)
        self._last_stamp = -math.inf
        self._jumped_back = 0  # consecutive wrench samples stamped far before the last
        self._joints_jumped_back = 0  # consecutive joint states stamped far before the newest
        # s; the newest joint state that a reset by the wrenches' count forgot, until a joint
        # state is stored again (None: no such reset pending).
        self._looped_from: Optional[float] = None
        # (stamp s, names, positions, velocities) of a joint state stamped far ahead of the
        # newest buffered one and of the wrenches, held until the next one (None: none held).
        self._held: Optional[tuple] = None
        self._wrench_clock = -math.inf  # s; stamp of the last wrench sample taken
        # (s, s) the last forward jump of the wrench stamps by more than the timeout: from
        # the stamp before it to the one after it (None: none since the last reset).
        self._wrench_jump: Optional[Tuple[float, float]] = None
        self._tare_since = -math.inf  # s; a tare takes the samples stamped after this
        # Samples settled by joint states alone while a tare runs, for the next wrench's turn.
        self._settled_for_tare: deque = deque(maxlen=config.max_pending)
        self._thresholds = config.detection.thresholds
        self.jerk_check = JerkBoundCheck(dynamics.n)

    def reconfigure(self, config: PipelineConfig, bias_changed: bool = False):
        """
        Take new settings at run time; the model, buffers and collision state are kept.

        Parameters
        ----------
        config : PipelineConfig
            The new settings. The localization method and the buffer capacity cannot
            change this way (they shape the state): build a new pipeline for that.
        bias_changed : bool
            The configured bias was set: it replaces the current one (a tare's included),
            also when it equals the configured value (zeros undo a tare).

        """
        if config.localization.method != self.config.localization.method:
            raise ValueError('the localization method cannot change at run time')
        if bias_changed:
            self.bias = np.array(config.bias, dtype=float)
        self.config = config
        self._thresholds = config.detection.thresholds
        self.detector.config = config.detection
        self.predictor.reconfigure(config.joint_state)
        self.settled.reconfigure(config.localization)
        self.tare.samples = config.tare_samples

    def set_payload(self, payload: RigidBody):
        """
        Carry ``payload`` (last link's frame) on every sample after the last one judged.

        Also while a collision is active (its state is kept). The buffered predictions
        move to it, load and threshold widening; a sample still waiting for its settled
        prediction is judged with the payload it was measured with (load and widening).
        """
        self.predictor.set_payload(payload, self._last_stamp)

    def reset(self):
        """Forget all time-dependent state (time jumped back); keep the bias."""
        self.predictor.reset()
        self.detector.reset()
        self.settled.reset()
        self._settled_for_tare.clear()
        self.jerk_check.restart()
        self._last_stamp = -math.inf
        self._jumped_back = self._joints_jumped_back = 0
        self._looped_from = self._held = self._wrench_jump = None
        self._wrench_clock = -math.inf

    def distrust_joint_states(self):
        """
        Forget the joint states and predictions, keeping the collision state and the bias.

        For when storing a joint state failed unexpectedly: the buffers may hold it half
        stored, so the robot's state is unknown until fresh joint states rebuild them.
        """
        self.predictor.reset()
        self.jerk_check.restart()
        self._held = None

    @property
    def collision(self) -> bool:
        """Whether a collision is active."""
        return self.detector.active

    def could_reset(self, stamps: Sequence[float]) -> bool:
        """
        Whether judging samples at ``stamps`` (s) in turn could make the pipeline reset.

        A reset (time jumping back) needs a sample stamped more than the joint states'
        timeout before the last one judged; the samples judged on the way count with their
        stamps (an upper bound on the last one judged: a sample the pipeline refuses does
        not move it). The joint states' own rules (time jumping back or forward) reset only
        in :meth:`add_joint_state`, a call between two runs, never within one.
        """
        timeout = self.config.joint_state.timeout
        latest = self._last_stamp
        for stamp in stamps:
            if stamp < latest - timeout:
                return True
            if stamp > latest:
                latest = stamp
        return False

    def _time_jumped_back(self, stamp: float, latest: float) -> bool:
        return stamp < latest - self.config.joint_state.timeout

    def add_joint_state(self, stamp: float, names: Sequence[str], positions: Sequence[float],
                        velocities: Sequence[float] = ()) -> Optional[str]:
        """
        Store a joint state (s, names, rad, rad/s); returns what was wrong, if anything.

        One stamped more than ``joint_state.timeout`` before the newest buffered one is a
        stray (a second publisher on another clock, a stale message sent again), refused
        with the buffers and the collision state untouched, until
        ``joint_jump_back_samples`` of them come in a row, none stored between: then time
        itself jumped back, and the pipeline resets and stores it. When the wrenches' count
        found the loop first, the new timeline's joint states are stored at once; until one
        is, those stamped after the newest one the reset forgot, by up to the timeout, are
        the old timeline's last ones, still on their way: refused, not stored into the
        emptied buffers (the new timeline's would then look like a second jump back). Up to
        the timeout only: should the wrenches alone have jumped, the joint states' own
        timeline is taken again after it.

        One stamped more than the timeout after the newest buffered one and after the last
        wrench sample taken is held, not stored: stored, it would make every joint state of
        the real stream look far in the past (refused, then a reset) and the wrenches before
        it be judged towards its state. The next joint state decides: stamped after it by up
        to the timeout, it confirms that time jumped forward ahead of the wrenches (a bag
        skipped ahead, both streams stopped and resumed): the pipeline resets, as the
        joint states before it cannot bridge the jump, and stores both in order (one
        joint-state period later than at once); any other shows it was a stray, refused,
        the buffers untouched. A stream resuming after a gap while the wrenches went on (they
        were unknown meanwhile, the joint states too old) is near the wrenches' clock:
        stored at once and judged across the gap as before, unless the wrenches jumped over
        the same gap (time skipped forward for both, the wrench first): then it resets. A
        stream leading the wrenches by more than the timeout that resumes after a gap is
        held and confirmed too: it resets (unknown through the warm-up, never judged across
        the gap). Two strays in a row, the second continuing the first (a stray source
        faster than the robot's), would be taken as a jump forward.
        """
        stamp = stamp - self.config.joint_state.delay  # into the wrenches' clock
        held = self._held
        if (held is None or not math.isfinite(stamp) or stamp <= 0.0
                or self.predictor.rejects(names, positions) is not None):
            return self._add_joint_state(stamp, names, positions, velocities)
        self._held = None
        if held[0] < stamp <= held[0] + self.config.joint_state.timeout:
            self.reset()  # time jumped forward: the joint states before it bridge nothing
            problems = ('joint state time jumped forward; buffers reset',
                        self._store(*held), self._add_joint_state(stamp, names, positions,
                                                                  velocities))
        else:
            latest = self.predictor.latest_stamp
            problems = (f'joint state stamp {held[0]:.6f} s, {held[0] - latest:.3f} s after '
                        'the newest, is not followed by one continuing from it: a stray; '
                        'sample dropped',
                        self._add_joint_state(stamp, names, positions, velocities))
        return '; '.join(problem for problem in problems if problem is not None)

    def _add_joint_state(self, stamp: float, names: Sequence[str], positions: Sequence[float],
                         velocities: Sequence[float]) -> Optional[str]:
        """:meth:`add_joint_state` for a stamp in the wrenches' clock, none held."""
        predictor = self.predictor
        problem = None
        timeout = self.config.joint_state.timeout
        latest = predictor.latest_stamp
        looped_from = self._looped_from
        if (looped_from is not None and looped_from < stamp <= looped_from + timeout
                and predictor.rejects(names, positions) is None):
            return (f'joint state stamp {stamp:.6f} s follows {looped_from:.6f} s, the newest '
                    "before the wrenches jumped back: the old timeline's; sample dropped")
        # Only a message that would be stored counts as time jumping: a stray one
        # (unstamped, another driver's joints) is rejected as it is, not counted.
        if (math.isfinite(stamp) and stamp > 0.0 and self._time_jumped_back(stamp, latest)
                and predictor.rejects(names, positions) is None):
            self._joints_jumped_back += 1
            count = self.config.joint_jump_back_samples
            if self._joints_jumped_back < count:
                return (f'joint state stamp {stamp:.6f} s is {latest - stamp:.3f} s before '
                        f'the newest ({self._joints_jumped_back} in a row; {count} mean time '
                        'jumped back); sample dropped')
            self.reset()  # simulated time looped (a bag replayed): start over
            problem = 'joint state time jumped back; buffers reset'
        elif (stamp - latest > timeout and math.isfinite(stamp) and latest != -math.inf
              and predictor.rejects(names, positions) is None):
            if stamp - self._wrench_clock > timeout:
                self._held = (stamp, tuple(names), tuple(positions), tuple(velocities))
                return (f'joint state stamp {stamp:.6f} s is {stamp - latest:.3f} s after the '
                        'newest, over the timeout after the last wrench too: held until the '
                        'next one confirms it')
            jump = self._wrench_jump
            if jump is not None and jump[0] <= latest + timeout and jump[1] >= stamp - timeout:
                # The wrenches jumped over the same gap: time skipped forward for both.
                self.reset()
                problem = 'joint state time jumped forward; buffers reset'
        return self._store(stamp, names, positions, velocities) or problem

    def _store(self, stamp: float, names: Sequence[str], positions: Sequence[float],
               velocities: Sequence[float]) -> Optional[str]:
        """Store a joint state (stamp in the wrenches' clock); returns what was wrong."""
        predictor = self.predictor
        version = predictor.version
        stored = predictor.add(stamp, names, positions, velocities)
        if predictor.version != version:  # stored: the row of strays, if any, has ended
            self._joints_jumped_back = 0
            self._looped_from = None
        self.jerk_check.update(predictor)
        return stored

    def _took(self, stamp: float):
        """Note a wrench sample taken (its stamp valid and advancing), judged or not."""
        self._jumped_back = 0  # it ends a row of strays stamped far before the last
        clock = self._wrench_clock
        if stamp - clock > self.config.joint_state.timeout and clock != -math.inf:
            self._wrench_jump = (clock, stamp)
        self._wrench_clock = stamp

    def settle(self) -> Tuple[Tuple[float, np.ndarray], ...]:
        """
        Judge the waiting samples that the joint states now cover (call after joint states).

        Returns
        -------
        tuple of (float, numpy.ndarray)
            As :attr:`SampleResult.settled`: the settled compensated wrenches made now.

        """
        settled = self.settled.run(self.bias, self._thresholds,
                                   self.config.detection.release_ratio)
        if self.tare.running:
            # The tare takes them at the next wrench sample, which reports its outcome.
            self._settled_for_tare.extend(settled)
        return settled

    def start_tare(self) -> Optional[str]:
        """
        Average the next samples of measured - predicted as the new bias.

        The samples are taken as they settle (predicted from the centred q̈ estimate), so a
        tare during motion does not take the causal estimate's lag into the bias.

        Returns
        -------
        str or None
            Why the tare is refused, or None when it started; the outcome comes in the
            ``tare`` field of a later :class:`SampleResult`.

        """
        if self.detector.active:
            return 'a collision is active'
        self._tare_since = self._last_stamp
        return self.tare.start()

    def cancel_tare(self, reason: str) -> Optional[Tuple[bool, str]]:
        """Abandon a tare in progress; returns its (failed) outcome, None if none ran."""
        return self.tare.cancel(reason)

    def process(self, stamp: float, wrench: np.ndarray, frame_id: str = '') -> SampleResult:
        """
        Judge one wrench sample.

        Parameters
        ----------
        stamp : float
            s, the sample's stamp, in the joint states' clock.
        wrench : numpy.ndarray
            (6,) measured [force (N), moment (N m)] in the sensor frame.
        frame_id : str
            The reading's frame, checked against ``sensor_frame_id`` when that is set.

        """
        config = self.config
        wrench = np.asarray(wrench, dtype=float)
        fault = self._input_fault(stamp, wrench, frame_id)
        if fault is None:
            fault = self._stamp_fault(stamp)
        if fault is not None:
            return self._unknown(stamp, fault)
        self._took(stamp)
        if config.saturation is not None and (np.abs(wrench) >= config.saturation).any():
            # The reading is clipped: the true load is unknown and at least this large, a
            # collision at once (no debounce: no number to weigh); its stamp is judged.
            was_active = self.detector.active
            self._last_stamp = stamp
            self.detector.beyond_range(stamp)
            return SampleResult(stamp=stamp, collision=True, contact=self.settled.contact(),
                                fault='sensor saturated', onset=not was_active)
        predicted, widening = self.predictor.immediate(stamp)
        if predicted is None:
            # Not judged: its stamp does not move the clock (a stamp far ahead would make
            # the next good one look like time jumping back).
            return self._unknown(stamp, widening)
        self._last_stamp = stamp
        compensated = wrench - predicted - self.bias
        thresholds = self._thresholds + widening
        release_ratio = config.detection.release_ratio
        nominal = self._thresholds
        excess, calm = judge(compensated, thresholds, nominal, release_ratio,
                             lambda: self.predictor.error_set(stamp, nominal),
                             config.detection.set_margin)
        return self._conclude(stamp, wrench, compensated, thresholds, excess, calm)

    def _conclude(self, stamp: float, wrench: np.ndarray, compensated: np.ndarray,
                  thresholds: np.ndarray, excess: float, calm: bool,
                  ahead: Optional[Tuple[tuple, int]] = None) -> SampleResult:
        """
        Settle, decide and report one judged sample (its stamp already taken as the last).

        ``ahead``: for a sample of a batch due at once, the settled stage's numbers made
        for it beforehand (:meth:`SettledStage.judge`) and its row there; None: the
        settled stage runs on what the joint states now cover.
        """
        was_active = self.detector.active
        self.settled.add(stamp, wrench)
        if ahead is None:
            settled = self.settled.run(self.bias, self._thresholds,
                                       self.config.detection.release_ratio)
        else:
            settled = self.settled.feed(*ahead)
        active = self.detector.update(stamp, excess, calm)
        if not active:
            self.settled.end_contact()
        tare = None
        if self.tare.running:
            tare = self._tare_step(tuple(self._settled_for_tare) + settled, active)
        self._settled_for_tare.clear()
        return SampleResult(stamp=stamp, collision=active, compensated=compensated,
                            thresholds=thresholds,
                            contact=self.settled.contact() if active else None,
                            onset=active and not was_active, tare=tare, settled=settled)

    def process_batch(self, stamps: Sequence[float], wrenches: np.ndarray,
                      frame_ids: Optional[Sequence[str]] = None) -> List[SampleResult]:
        """
        Judge the wrench samples taken together (e.g. in one wake-up of the node), in order.

        The contract: the results, and the pipeline's state afterwards, are exactly those
        of calling :meth:`process` on each sample in turn (every field of every
        :class:`SampleResult` bit for bit, whatever the samples hold: faults, saturation,
        a tare, unknown state, a collision starting or ending among them), so a caller
        may group any run of samples that no other call (a joint state, :meth:`settle`,
        a payload or tare request) separates.

        What each sample needs alone is computed for the run at once in numpy (the input
        checks, the immediate predictions, compensated wrenches, widened thresholds, the
        per-axis excess, and the settled compensation of the samples the joint states
        already cover, as when the node lags); a Python loop over those arrays keeps the
        sequential parts in order (stamps, the detector, the localizer). The rare samples
        go through :meth:`process` itself: a fault, a saturated reading, a tare running;
        so do runs shorter than :attr:`PipelineConfig.batched_from`.

        Parameters
        ----------
        stamps : sequence of float
            (k,) s, the samples' stamps, in the joint states' clock.
        wrenches : numpy.ndarray
            (k, 6) measured [force (N), moment (N m)] per sample, in the sensor frame.
        frame_ids : sequence of str or None
            (k,) each reading's frame (None: '' for all), as :meth:`process`'s.

        Returns
        -------
        list of SampleResult
            One per sample, in order.

        Raises
        ------
        ValueError
            When the shapes do not say k samples (the samples themselves are never an
            error: a bad one gets its fault as from :meth:`process`).

        """
        times = np.asarray(stamps, dtype=float)
        values = np.asarray(wrenches, dtype=float)
        count = len(times)
        if frame_ids is None:
            frame_ids = ('',) * count
        if times.shape != (count,) or values.shape != (count, 6) or len(frame_ids) != count:
            raise ValueError(f'{times.shape} stamps, {values.shape} wrenches and '
                             f'{len(frame_ids)} frames are not k, (k, 6) and k')
        if count < self.config.batched_from:
            return [self.process(stamp, wrench, frame_id)
                    for stamp, wrench, frame_id in zip(times.tolist(), values, frame_ids)]
        regular = self._regular(times, values, frame_ids).tolist()
        results = []
        prepared = None
        settled_until = -math.inf  # s; newest stamp due at once judged here, not in process
        # A tare starts only between two calls; one running can end only in process.
        tare_running = self.tare.running
        for i, stamp in enumerate(times.tolist()):
            result = None
            if regular[i] and not tare_running and stamp > self._last_stamp:
                if prepared is None:
                    prepared = _Prepared(self, times, values, regular, i)
                result = self._judge_prepared(prepared, i, stamp, values[i])
            if result is None:
                result = self.process(stamp, values[i], frame_ids[i])
                tare_running = self.tare.running
                if prepared is not None and not prepared.current(self):
                    prepared = None  # a reset: the next sample prepares again
            elif i in prepared.settled_rows:
                settled_until = stamp
            results.append(result)
        # The settled predictions process drops, settling one sample at a time.
        self.predictor.forget_settled_before(settled_until)
        return results

    def _regular(self, times: np.ndarray, values: np.ndarray, frame_ids: Sequence[str]
                 ) -> np.ndarray:
        """(k,) the readings without an input fault and within range (as process checks)."""
        config = self.config
        # The sum row by row, as _input_fault sums one reading.
        regular = np.isfinite(np.add.reduce(values, axis=1)) & np.isfinite(times) & (times > 0.0)
        if config.sensor_frame_id:
            regular &= np.array([frame == config.sensor_frame_id for frame in frame_ids])
        if config.saturation is not None:
            regular &= ~(np.abs(values) >= config.saturation).any(axis=1)
        return regular

    def _judge_prepared(self, prepared: '_Prepared', i: int, stamp: float,
                        wrench: np.ndarray) -> Optional[SampleResult]:
        """
        Judge sample ``i`` as :meth:`process` would, from the numbers prepared for it.

        The caller has checked what comes before (its input, that its stamp advances, no
        tare running); None when :meth:`process` must take it after all (nothing changed).
        """
        row = prepared.rows[i]
        reason = prepared.reasons[row]
        if reason is not None:
            self._took(stamp)
            return self._unknown(stamp, reason)
        ahead = None
        if prepared.due[row]:
            settled_row = prepared.settled_rows.get(i)
            if settled_row is None or self.settled.waiting:
                return None
            ahead = (prepared.settled, settled_row)
        self._took(stamp)
        self._last_stamp = stamp
        excess, calm = prepared.excess[row], prepared.calm[row]
        nominal = self._thresholds
        compensated = prepared.compensated[row]
        if prepared.ask_set[row]:
            found = self.predictor.error_set(stamp, nominal)
            if found is not None:
                beyond = set_excess(compensated, nominal, found)
                if beyond > excess:
                    excess = beyond
        return self._conclude(stamp, wrench, compensated, prepared.thresholds[row], excess,
                              calm, ahead)

    def _stamp_fault(self, stamp: float) -> Optional[str]:
        """
        Say what is wrong with a valid reading's stamp, if anything; reset on a time loop.

        A stamp far before the last one judged is a stray until ``jump_back_samples`` of
        them come in a row, or until the joint states' own count
        (:meth:`add_joint_state`) finds that time jumped back first: that reset forgets
        the last stamp judged, so the wrenches of the new timeline are taken at once (the
        old timeline's last ones, still on their way, then find the joint states more
        than the timeout before them: unknown, unjudged). Either reset clears both counts.
        """
        last = self._last_stamp
        if not self._time_jumped_back(stamp, last):
            self._jumped_back = 0
            if stamp <= last:
                return f'wrench stamp {stamp:.6f} s does not advance (last {last:.6f} s)'
            return None
        self._jumped_back += 1
        if self._jumped_back >= self.config.jump_back_samples:
            looped_from = self.predictor.latest_stamp
            self.reset()  # simulated time looped (a bag replayed): start over
            self._looped_from = looped_from
            return None
        return (f'wrench stamp {stamp:.6f} s is {last - stamp:.3f} s before the last '
                f'({self._jumped_back} in a row; {self.config.jump_back_samples} mean time '
                'jumped back)')

    def _input_fault(self, stamp: float, wrench: np.ndarray, frame_id: str) -> Optional[str]:
        """Say what makes a reading unusable in itself (frame, values, stamp), if anything."""
        expected = self.config.sensor_frame_id
        if expected and frame_id != expected:
            return f'wrench in frame {frame_id!r}, expected {expected!r}'
        # A NaN or an infinity anywhere makes the sum non-finite: one check, not six.
        if wrench.shape != (6,) or not math.isfinite(np.add.reduce(wrench)):
            return 'wrench is not finite'
        if not math.isfinite(stamp) or stamp <= 0.0:
            return f'wrench stamp {stamp} is not a valid time'
        return None

    def _unknown(self, stamp: float, fault: str) -> SampleResult:
        """Judge a sample whose state is unknown: unsafe when fail-safe."""
        active = self.detector.active
        return SampleResult(stamp=stamp, collision=self.config.fail_safe or active,
                            contact=self.settled.contact() if active else None, fault=fault)

    def _tare_step(self, settled: Tuple[Tuple[float, np.ndarray], ...], active: bool
                   ) -> Optional[Tuple[bool, str]]:
        """
        Feed the tare the samples settled now that were stamped after it started.

        Settled samples, not the immediate ones: their load comes from the centred q̈
        estimate, while the causal one lags by its window where q̈ changes, and that lag
        (tenths of a N m at a change of acceleration) would go into the bias. The tare
        thus ends a look-ahead later.
        """
        if active:
            return self.tare.cancel('a collision started during the tare')
        for stamp, compensated in settled:
            if stamp <= self._tare_since:
                continue
            finished = self.tare.add(compensated + self.bias)  # measured - predicted
            if finished is not None:
                outcome, self.bias = finished
                return outcome
        return None
