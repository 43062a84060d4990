"""
The robot's predicted load on the sensor, evaluated at the joint-state rate.

The information about the robot's motion arrives with the joint states (e.g. 500 Hz), not
with the wrenches (1-7 kHz), so the dynamics are evaluated once per joint state and the
result is interpolated to each wrench stamp. The load is smooth between two joint states
(2 ms), so a straight line between them is exact to well below the sensor noise, and the
cost per wrench sample no longer depends on the robot. The load is affine in q̈, L = b(q, q̇)
+ B(q) q̈ (:meth:`RobotDynamics.load_terms`): one evaluation per joint state gives both the
immediate load and the widening's B.

Two predictions are kept, as :mod:`joint_state` explains:

* ``immediate``: at each new joint state, from the causal q̈ estimate, with the threshold
  widening |B| u that its bound u calls for (B the load's sensitivity to q̈). A wrench stamp
  past the newest joint state (the usual case, and every sample when joint states lag) is
  predicted along the motion that holds q̈: q + q̇ a + q̈ a²/2 at age a, the load there
  interpolated from three evaluations over the timeout. The widening is held and grows by
  what holding q̈ can miss under the jerk bound J: |B| J a on q̈, plus, once the drift
  matters, |∂L/∂q̇| J a²/2 and |∂L/∂q| J a³/6 for the drift of q̇ and q.
* ``settled``: at each joint-state stamp once joint states reach the look-ahead past it,
  from the centred q̈ estimate; interpolated between the two around a wrench stamp.

A payload set at run time applies to the wrench samples stamped after the last one judged
before the change: the buffered predictions are moved to the new payload at once (the load
is linear in the payload's parameters, and each prediction's linear map is evaluated then,
at the state it was predicted from), and so is their widening (B depends on the payload's
inertia: it is evaluated again at each immediate prediction's state, and everything made
from it, the held path, its growth and the q̈-error set, after it), so that a sample after
the change gets what a detector that always carried the new payload would. A sample stamped
at or before the change, still waiting for its settled prediction, is judged with the
payload it was measured with: its load and its widening (kept, or for a settled prediction
made after the change, evaluated with the payload before it when such a sample asks).
"""

import bisect
from collections import deque
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from .detection import ErrorModel, ErrorSet
from .joint_state import JointStateBuffer, JointStateConfig, KinematicState
from .model.description import RigidBody
from .model.dynamics import RobotDynamics


@dataclass(slots=True)
class Prediction:
    """
    Predicted sensor load at one joint-state stamp.

    Attributes
    ----------
    stamp : float
        s.
    load : numpy.ndarray
        (6,) predicted [force (N), moment about the sensor origin (N m)], sensor frame.
    widening : numpy.ndarray
        (6,) threshold widening for the q̈ uncertainty, N and N m.
    state : KinematicState
        The state it was predicted from (causal for immediate, centred for settled ones);
        its ``q`` (rad) is where the poses are.
    payload_map : numpy.ndarray or None
        (6, 10) sensitivity of ``load`` to the payload's dynamic parameters
        (:meth:`RobotDynamics.sensor_wrench_and_payload_map`; the load is linear in them),
        computed when first asked for (a payload change).
    poses : numpy.ndarray or None
        (n + 1, 4, 4) link placements in the sensor frame, computed when first asked for.
    sensitivity : numpy.ndarray or None
        (6, n) |B|, N and N m per rad/s^2 (immediate predictions only).
    path : numpy.ndarray or None
        (4, 12) coefficients of 1, age, age² and jerk bound × age: of the load (N, N/s,
        N/s², 0; N m likewise) along the held-q̈ motion (a parabola through the load, at
        half the timeout and at the timeout), then of the widening before the drift of q̇
        and q (``widening``, 0, 0, ``growth``); computed when first asked for, so that a
        wrench sample's load and widening are one product.
    growth : numpy.ndarray or None
        (6,) row sums of |B| (``sensitivity``), the widening's growth per rad/s³ of jerk
        and s of age, computed when first asked for.
    drift : tuple or None
        (6, n) |∂L/∂q̇| (N s/rad) and |∂L/∂q| (N/rad), computed when first asked for.
    twin : Prediction or None
        The immediate prediction at the same joint state (settled predictions only): the
        same q, so the same poses, evaluated once for both.
    acceleration : numpy.ndarray or None
        (6, n) B signed, N and N m per rad/s^2 (immediate predictions only).
    error_model : tuple or None
        (δ (6,), :class:`~.detection.ErrorModel`) for :meth:`LoadPredictor.error_set`,
        computed when first asked for at these thresholds (immediate predictions only).
    source : Prediction or None
        The immediate prediction whose |B| the widening takes (settled predictions only:
        the newest when it was made).
    earlier : tuple
        ((payload change, (6,) widening), ...): the widening with the payload before each
        change still buffered, for the samples stamped at or before it (N and N m).

    """

    stamp: float
    load: np.ndarray
    widening: np.ndarray
    state: KinematicState
    payload_map: Optional[np.ndarray] = None
    poses: Optional[np.ndarray] = None
    sensitivity: Optional[np.ndarray] = None
    path: Optional[np.ndarray] = None
    growth: Optional[np.ndarray] = None
    drift: Optional[tuple] = None
    twin: Optional['Prediction'] = None
    acceleration: Optional[np.ndarray] = None
    error_model: Optional[tuple] = None
    source: Optional['Prediction'] = None
    earlier: tuple = ()


# Velocity drift (rad/s) from which the drift of q̇ and q is bounded too, and the position
# step (rad) of the finite difference that measures the load's sensitivity to q.
_DRIFT_FLOOR = 1e-4
_POSITION_STEP = 1e-6


def _stamp_of(prediction: Prediction) -> float:
    return prediction.stamp


_BEFORE_BUFFER = 'wrench is older than the buffered joint states'


def _too_old(age: float) -> str:
    """Say that the joint states are ``age`` s older than the wrench."""
    return f'joint states are {age * 1e3:.1f} ms older than the wrench'


def _bound_parts(state: KinematicState) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """
    Split a state's q̈ bound u (rad/s², per joint) into its motion part and its noise's 1σ.

    u = motion + 3σ; the noise part is None where the state has none (u is all motion).
    """
    noise = state.ddq_noise
    if noise is None:
        return state.ddq_uncertainty, None
    return state.ddq_uncertainty - 3.0 * noise, noise


def _widening_parts(state: KinematicState) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    """Return a state's q̈ bound's motion part and its noise's variance (or None), per joint."""
    motion, noise = _bound_parts(state)
    return motion, (None if noise is None else noise * noise)


def _widening(sensitivity: np.ndarray, squared: np.ndarray,
              parts: Tuple[np.ndarray, Optional[np.ndarray]]) -> np.ndarray:
    """
    Return what a state's q̈ error can put on each axis of the load, N and N m.

    The motion's part of the bound adds up over the joints at its worst, |B| u; the noise,
    independent between the joints' encoders, adds in quadrature: 3 sqrt(B² σ²).

    Parameters
    ----------
    sensitivity, squared : numpy.ndarray
        (6, n) |B| and B², N (N m) per rad/s² and its square.
    parts : tuple
        :func:`_widening_parts` of the state: (n,) rad/s² and (n,) (rad/s²)² or None.

    """
    motion, variance = parts
    # np.dot: the BLAS products @ makes, with less dispatch for these small ones.
    if variance is None:
        return np.dot(sensitivity, motion)
    return np.dot(sensitivity, motion) + 3.0 * np.sqrt(np.dot(squared, variance))


def _widening_of(sensitivity: np.ndarray, state: KinematicState) -> np.ndarray:
    """:func:`_widening` from |B| (6, n) alone, at ``state``, N and N m (off the hot path)."""
    return _widening(sensitivity, sensitivity * sensitivity, _widening_parts(state))


def _held_nodes(span: float) -> Tuple[np.ndarray, np.ndarray]:
    """
    Weights of the held-q̈ path's nodes at ages T/2 and T (T = ``span``, s).

    Returns the map (4, 3) from (q, q̇, q̈) to q + q̇ a + q̈ a²/2 at both ages, then
    q̇ + q̈ a at both, and the Lagrange parabola on the loads at 0, T/2, T as c1 a + c2 a²
    ((2, 3): rows c1, c2).
    """
    ages = np.array((0.5 * span, span))
    ones = np.ones(2)
    return (np.vstack((np.column_stack((ones, ages, 0.5 * ages * ages)),
                       np.column_stack((np.zeros(2), ones, ages)))),
            np.array(((-3.0 / span, 4.0 / span, -1.0 / span),
                      (2.0 / span ** 2, -4.0 / span ** 2, 2.0 / span ** 2))))


class LoadPredictor:
    """
    Joint states in, predicted sensor load at any wrench stamp out.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot.
    config : JointStateConfig
        Buffer, windows and timeout.

    """

    def __init__(self, dynamics: RobotDynamics, config: JointStateConfig):
        self.dynamics = dynamics
        self._joints = JointStateBuffer(dynamics.description.joint_names, config)
        # Enough to judge wrenches that lag the joint states by up to the timeout.
        self._immediate: deque = deque(maxlen=max(8, config.capacity // 2))
        self._settled: deque = deque(maxlen=max(8, config.capacity // 4))
        # (stamp, change of the payload's parameters, the payload before it): samples
        # stamped at or before a change were measured with the payload before it.
        self._payload_changes: deque = deque()
        # (timeout (s), the held path's weights): see _path.
        self._nodes: tuple = (None,)
        self._ones = np.ones(dynamics.n)  # sums |B| over the joints (the held path's growth)
        # (bound, noise, widening parts) of the newest causal state: successive causal
        # states share their bound's arrays while the stream's noise is not measured anew.
        self._causal_parts: tuple = (None, None, None)

    @property
    def config(self) -> JointStateConfig:
        """Return the joint-state settings."""
        return self._joints.config

    def reconfigure(self, config: JointStateConfig):
        """Take new joint-state settings at run time (the buffer's capacity is kept)."""
        self._joints.configure(config)

    @property
    def lookahead(self) -> float:
        """How far joint states must reach past a stamp to settle it, s (inf: not known yet)."""
        return self._joints.lookahead

    @property
    def windows(self):
        """Return the fit windows derived from the joint states (see :mod:`.joint_state`)."""
        return self._joints.windows

    @property
    def latest_stamp(self) -> float:
        """Stamp of the newest joint state, s; -inf when there is none."""
        return self._joints.latest_stamp

    @property
    def version(self) -> int:
        """Return a counter that changes whenever a joint state is stored or the buffer resets."""
        return self._joints.version

    def rejects(self, names: Sequence[str], positions: Sequence[float]) -> Optional[str]:
        """Say why a joint state with these names and positions would be refused, if so."""
        return self._joints.check(names, positions)

    def reset(self):
        """Forget every joint state and prediction."""
        self._joints.reset()
        self._immediate.clear()
        self._settled.clear()
        self._payload_changes.clear()

    def set_payload(self, payload: RigidBody, stamp: float):
        """
        Carry ``payload`` (last link's frame) on wrench samples stamped after ``stamp`` (s).

        Every buffered prediction moves to the new payload, its load and its widening;
        samples at or before ``stamp`` keep the old one (see the module's description).
        """
        dynamics = self.dynamics
        old, before = dynamics.payload, dynamics.payload_parameters
        dynamics.set_payload(payload)
        change = dynamics.payload_parameters - before
        if not change.any():
            return
        record = (stamp, change, old)
        kept = bool(np.isfinite(stamp))  # -inf: no sample judged yet, none can be before
        for prediction in (*self._immediate, *self._settled):
            prediction.load = prediction.load + self._payload_map(prediction) @ change
            if kept:
                prediction.earlier += ((record, prediction.widening),)
        done = set()
        for prediction in self._immediate:
            self._carry(prediction)
            done.add(id(prediction))
        for prediction in self._settled:
            source = prediction.source
            if id(source) not in done:  # left the immediate ones since
                self._carry(source)
                done.add(id(source))
            prediction.widening = _widening_of(source.sensitivity, prediction.state)
        if kept:
            self._payload_changes.append(record)

    def _carry(self, prediction: Prediction):
        """Evaluate again what of an immediate prediction B is in, after a payload change."""
        state = prediction.state
        # As add evaluates it: a detector that always carried this payload gets these.
        _, accel = self.dynamics.load_terms(state.q, state.dq)
        prediction.acceleration = accel
        prediction.sensitivity = sensitivity = np.abs(accel)
        prediction.widening = _widening_of(sensitivity, state)
        # The held-q̈ path, its growth, the drift sensitivities (the load's, which the
        # payload is in too) and the q̈-error set are evaluated again when needed.
        prediction.path = prediction.growth = prediction.drift = None
        prediction.error_model = None

    def _widening_before(self, prediction: Prediction, record: tuple) -> np.ndarray:
        """
        Return a prediction's widening with the payload before a change, N and N m.

        For the samples stamped at or before the change (``record``). Kept at the change
        for the predictions buffered then; one made after it (a settled prediction at a
        stamp before it, or the next one) takes its source's |B| (an immediate one its
        own) evaluated with that payload, as a detector that never changed it would.
        """
        for known, widening in prediction.earlier:
            if known is record:
                return widening
        source = prediction if prediction.source is None else prediction.source
        _, accel = self.dynamics.load_terms_carrying(record[2], source.state.q,
                                                     source.state.dq)
        widening = _widening_of(np.abs(accel), prediction.state)
        prediction.earlier += ((record, widening),)
        return widening

    def _payload_map(self, prediction: Prediction) -> np.ndarray:
        """Return the payload map at a prediction's state (it does not depend on the payload)."""
        if prediction.payload_map is None:
            state = prediction.state
            _, prediction.payload_map = self.dynamics.sensor_wrench_and_payload_map(
                state.q, state.dq, state.ddq)
        return prediction.payload_map

    def _current_changes(self) -> deque:
        """Return the payload changes a sample still judgeable may be stamped before."""
        changes = self._payload_changes
        if changes:
            oldest = min(p[0].stamp for p in (self._immediate, self._settled) if p)
            while changes and changes[0][0] < oldest:
                changes.popleft()  # no sample that old can be judged any more
        return changes

    def _between(self, before: Prediction, after: Prediction, stamp: float
                 ) -> Tuple[np.ndarray, np.ndarray]:
        """
        Load and widening on the line through two predictions, at ``stamp`` (s).

        At or before a payload change, both with the payload before it (the oldest such
        change's: the changes are in order of stamp).
        """
        weight = (stamp - before.stamp) / (after.stamp - before.stamp)
        load = before.load + weight * (after.load - before.load)
        widening = None
        for record in self._current_changes():
            if stamp <= record[0]:
                first = self._payload_map(before)
                payload_map = first + weight * (self._payload_map(after) - first)
                load = load - payload_map @ record[1]
                if widening is None:
                    first = self._widening_before(before, record)
                    widening = first + weight * (self._widening_before(after, record) - first)
        if widening is None:
            widening = before.widening + weight * (after.widening - before.widening)
        return load, widening

    @property
    def settled_until(self) -> float:
        """Newest stamp with a settled prediction, s (-inf: none)."""
        return self._settled[-1].stamp if self._settled else -np.inf

    def settled_after(self, stamp: float) -> Tuple[Prediction, ...]:
        """Return the settled predictions stamped after ``stamp`` (s), oldest first."""
        newer = []
        for prediction in reversed(self._settled):
            if prediction.stamp <= stamp:
                break
            newer.append(prediction)
        return tuple(reversed(newer))

    def add(self, stamp: float, names: Sequence[str], positions: Sequence[float],
            velocities: Sequence[float] = ()) -> Optional[str]:
        """Store a joint state and predict at it; returns what was wrong, if anything."""
        joints = self._joints
        problem = joints.add(stamp, names, positions, velocities)
        if joints.latest_stamp != stamp:
            return problem
        state, _ = joints.causal()
        if state is None:
            return problem
        bias, accel = self.dynamics.load_terms(state.q, state.dq)
        sensitivity = np.abs(accel)
        squared = sensitivity * sensitivity
        known = self._causal_parts
        if known[0] is not state.ddq_uncertainty or known[1] is not state.ddq_noise:
            known = self._causal_parts = (state.ddq_uncertainty, state.ddq_noise,
                                          _widening_parts(state))
        self._immediate.append(Prediction(
            stamp=stamp, load=bias + np.dot(accel, state.ddq),
            widening=_widening(sensitivity, squared, known[2]), state=state,
            sensitivity=sensitivity, acceleration=accel))
        self._settle_up_to(stamp - joints.lookahead + joints.tolerance, squared)
        return problem

    def _settle_up_to(self, horizon: float, squared: np.ndarray):
        """
        Make settled predictions at every joint-state stamp up to ``horizon`` (s).

        Their widening takes the newest immediate prediction's |B| (its ``sensitivity``,
        with its square ``squared``, (6, n)): it changes little over the look-ahead.
        """
        source = self._immediate[-1]
        sensitivity = source.sensitivity
        stamps = self._joints.stamps
        start, stop = stamps.searchsorted((self.settled_until, horizon), side='right').tolist()
        for index, stamp in enumerate(stamps[start:stop].tolist(), start):
            state, _ = self._joints.state_at(stamp, centred=True)
            if state is not None:
                # The load is evaluated anew: the centred q̇ differs from the causal one.
                self._settled.append(Prediction(
                    stamp=stamp, load=self.dynamics.sensor_wrench(state.q, state.dq, state.ddq),
                    widening=_widening(sensitivity, squared, _widening_parts(state)),
                    state=state, twin=self._immediate_at(stamp, len(stamps) - index),
                    source=source))

    def _immediate_at(self, stamp: float, back: int) -> Optional[Prediction]:
        """
        Return the immediate prediction made at ``stamp`` (s), if still buffered.

        ``back`` is how many joint states since are buffered, it included: where the
        prediction is when every one of them made one (the usual case).
        """
        immediate = self._immediate
        if back <= len(immediate) and immediate[-back].stamp == stamp:
            return immediate[-back]
        for prediction in reversed(immediate):
            if prediction.stamp <= stamp:
                return prediction if prediction.stamp == stamp else None
        return None

    def _not_yet(self) -> str:
        """Say why there is no immediate prediction yet (fewer than two)."""
        if len(self._joints.stamps):
            return 'joint-state history warming up (q̈ not yet bounded)'
        return 'no joint states yet'

    def immediate(self, stamp: float):
        """
        Predicted load and widening at a wrench stamp from the newest joint states.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray) or (None, str)
            (6,) load and (6,) widening, or None and why the robot's state is unknown.

        """
        immediate = self._immediate
        if len(immediate) < 2:
            return None, self._not_yet()
        joints = self._joints
        age = stamp - joints.latest_stamp
        if age > joints.config.timeout:
            return None, _too_old(age)
        newest = immediate[-1]
        if stamp > newest.stamp:
            return self._held_load(newest, stamp - newest.stamp)
        if stamp < immediate[0].stamp:
            return None, _BEFORE_BUFFER
        # A wrench that lags (a slow driver, a backlog) is interpolated between the two
        # predictions around it.
        k = len(immediate) - 1
        while k > 1 and immediate[k - 1].stamp > stamp:
            k -= 1
        return self._between(immediate[k - 1], immediate[k], stamp)

    def immediate_many(self, stamps: np.ndarray) -> Tuple[list, np.ndarray, np.ndarray]:
        """
        :meth:`immediate` at many wrench stamps at once, row by row the same numbers.

        Parameters
        ----------
        stamps : numpy.ndarray
            (m,) finite wrench stamps, s, in any order.

        Returns
        -------
        (list, numpy.ndarray, numpy.ndarray)
            Per stamp None, or why the robot's state is unknown there; (m, 6) loads and
            (m, 6) widenings (the rows of unknown stamps are meaningless).

        """
        count = len(stamps)
        immediate, joints = self._immediate, self._joints
        if len(immediate) < 2:
            return [self._not_yet()] * count, np.zeros((count, 6)), np.zeros((count, 6))
        newest = immediate[-1]
        earliest, latest = stamps.min(), stamps.max()
        if not latest - joints.latest_stamp > joints.config.timeout:
            # The usual cases: all past the newest joint state, or all between two (a
            # node that lags).
            if earliest > newest.stamp:
                return [None] * count, *self._held_many(newest, stamps - newest.stamp)
            if earliest >= immediate[0].stamp and latest <= newest.stamp:
                return [None] * count, *self._between_immediate(stamps)
        load, widening = np.zeros((count, 6)), np.zeros((count, 6))
        ages = stamps - joints.latest_stamp
        stale = ages > joints.config.timeout
        held = (stamps > newest.stamp) & ~stale
        older = (stamps < immediate[0].stamp) & ~(stale | held)
        reasons = [None] * count
        for k in np.flatnonzero(stale | older).tolist():
            reasons[k] = _too_old(ages[k]) if stale[k] else _BEFORE_BUFFER
        if held.any():
            load[held], widening[held] = self._held_many(newest, stamps[held] - newest.stamp)
        between = ~(stale | held | older)
        if between.any():
            load[between], widening[between] = self._between_immediate(stamps[between])
        return reasons, load, widening

    def _held_many(self, prediction: Prediction, ages: np.ndarray
                   ) -> Tuple[np.ndarray, np.ndarray]:
        """:meth:`_held_load` at (m,) ages (s): (m, 6) loads and widenings."""
        path = prediction.path
        if path is None:
            path = prediction.path = self._path(prediction)
        jerk = self.config.max_jerk
        powers = np.empty((len(ages), 1, 4))
        powers[:, 0, 0] = 1.0
        powers[:, 0, 1] = ages
        powers[:, 0, 2] = ages * ages
        powers[:, 0, 3] = jerk * ages
        # One vector-matrix product per age, stacked: numpy makes each the very product
        # _held_load makes (a matrix product of all the rows at once rounds differently).
        both = np.matmul(powers, path)[:, 0]
        oldest = float(ages.max())
        if 0.5 * jerk * oldest * oldest > _DRIFT_FLOOR:  # as for each age: it grows with it
            drifting = 0.5 * jerk * ages * ages > _DRIFT_FLOOR
            both[drifting, 6:] += self._drift(prediction, ages[drifting, None])
        return both[:, :6], both[:, 6:]

    def _between_immediate(self, stamps: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        :meth:`immediate`'s interpolation at (m,) stamps within the immediate predictions.

        Each between the last prediction at or before it and the next (the last two at
        the newest stamp), as :meth:`immediate` picks them; the stamps between the same
        two together (:meth:`_between_many`, row by row :meth:`_between`'s numbers).
        """
        immediate = self._immediate
        last = len(immediate) - 1
        earliest, latest = (min(bisect.bisect_right(immediate, stamp, key=_stamp_of), last)
                            for stamp in (stamps.min(), stamps.max()))
        if earliest == latest:
            # All of one joint-state period (a run that lags): the usual case.
            return self._between_many(immediate[earliest - 1], immediate[earliest], stamps)
        around = [immediate[j] for j in range(earliest - 1, latest + 1)]
        pairs = np.minimum(np.array([p.stamp for p in around]).searchsorted(
            stamps, side='right'), len(around) - 1)
        load, widening = np.empty((len(stamps), 6)), np.empty((len(stamps), 6))
        for pair in np.unique(pairs).tolist():
            rows = pairs == pair
            load[rows], widening[rows] = self._between_many(around[pair - 1], around[pair],
                                                            stamps[rows])
        return load, widening

    def error_set(self, stamp: float, nominal: np.ndarray) -> Optional[ErrorSet]:
        """
        Return the q̈-error set of :meth:`immediate`'s widening at a wrench stamp, if any.

        Past the newest joint state (the usual case) it is the newest prediction's, with
        the motion's bound per joint grown by J a at age a (the held path's |B| J a) and,
        once it matters, the drift of q̇ and q (:meth:`_drift`) per axis. A wrench between
        two joint states (one that lags) gets none: its load mixes two predictions' q̈
        errors, whose set is not one prediction's, and the per-axis test alone judges it.

        Parameters
        ----------
        stamp : float
            s, a stamp :meth:`immediate` judged.
        nominal : numpy.ndarray
            (6,) nominal thresholds δ, N and N m.

        """
        newest = self._immediate[-1]
        age = stamp - newest.stamp
        if age < 0.0:
            return None
        model = newest.error_model
        if model is None or model[0] is not nominal:
            motion, noise = _bound_parts(newest.state)
            if noise is None:
                noise = np.zeros(self.dynamics.n)
            model = newest.error_model = (
                nominal, ErrorModel(newest.acceleration, nominal, motion, noise))
        jerk = self.config.max_jerk
        return ErrorSet(model[1], held=jerk * age,
                        other=(self._drift(newest, age)
                               if 0.5 * jerk * age * age > _DRIFT_FLOOR else None))

    def _held_load(self, prediction: Prediction, age: float
                   ) -> Tuple[np.ndarray, np.ndarray]:
        """
        Load and widening ``age`` (s) past an immediate prediction, along the held-q̈ motion.

        The load along it is smooth: a parabola through three evaluations over the timeout
        (0, T/2, T) is within |L'''| T³ / 72 of it (micro-newtons for an arm's speeds).
        The widening is held and grows by what holding q̈ misses: |B| J a on q̈ (in the
        path) and, once it matters, the drift of q̇ and q (:meth:`_drift`).
        """
        path = prediction.path
        if path is None:
            path = prediction.path = self._path(prediction)
        jerk = self.config.max_jerk
        both = np.dot(np.array((1.0, age, age * age, jerk * age)), path)
        if 0.5 * jerk * age * age <= _DRIFT_FLOOR:
            return both[:6], both[6:]
        return both[:6], both[6:] + self._drift(prediction, age)

    def _path(self, prediction: Prediction) -> np.ndarray:
        """Evaluate a prediction's :attr:`Prediction.path` (three loads, one parabola)."""
        span = self.config.timeout
        nodes = self._nodes
        if nodes[0] != span:
            nodes = self._nodes = (span, *_held_nodes(span))
        state, wrench = prediction.state, self.dynamics.sensor_wrench
        ddq = state.ddq
        # q at T/2 and T, then q̇ there.
        held = np.dot(nodes[1], np.array((state.q, state.dq, ddq)))
        path = np.zeros((4, 12))
        path[0, :6] = prediction.load
        path[1:3, :6] = np.dot(nodes[2], np.array((prediction.load, wrench(held[0], held[2], ddq),
                                                   wrench(held[1], held[3], ddq))))
        if prediction.growth is None:
            prediction.growth = np.dot(prediction.sensitivity, self._ones)
        path[0, 6:] = prediction.widening
        path[3, 6:] = prediction.growth
        return path

    def _drift(self, prediction: Prediction, age) -> np.ndarray:
        """
        Bound on what holding q̈ for ``age`` (s) misses on the load through q̇ and q, N, N m.

        ``age`` a float gives (6,); a column (m, 1) of ages gives (m, 6), row by row the
        same numbers.

        With |jerk| <= J the held q̈ is off by at most J a (in the path's widening), q̇ by
        J a² / 2 and q by J a³ / 6; each times the load's sensitivity to it. The last two
        are evaluated once the drift of q̇ exceeds ``_DRIFT_FLOOR``: below, they stay under
        |∂L/∂q̇| × 1e-4 rad/s.
        """
        velocity_drift = 0.5 * self.config.max_jerk * age * age
        if prediction.drift is None:
            prediction.drift = self._sensitivities(prediction.state, prediction.load)
        to_velocity, to_position = prediction.drift
        return (to_velocity.sum(axis=1) * velocity_drift
                + to_position.sum(axis=1) * (velocity_drift * age / 3.0))

    def _sensitivities(self, state: KinematicState, load: np.ndarray) -> tuple:
        """|∂L/∂q̇| and |∂L/∂q| (6, n) at a state, by finite differences."""
        wrench, n = self.dynamics.sensor_wrench, self.dynamics.n
        to_velocity = np.empty((6, n))
        to_position = np.empty((6, n))
        for j in range(n):
            step = np.zeros(n)
            # L is quadratic in q̇: a central difference is exact at any step.
            step[j] = 1.0
            to_velocity[:, j] = 0.5 * (wrench(state.q, state.dq + step, state.ddq)
                                       - wrench(state.q, state.dq - step, state.ddq))
            step[j] = _POSITION_STEP
            to_position[:, j] = (wrench(state.q + step, state.dq, state.ddq)
                                 - load) / _POSITION_STEP
        return np.abs(to_velocity), np.abs(to_position)

    def settled_many(self, stamps: Sequence[float]
                     ) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """
        Settled loads and widenings at ascending wrench stamps.

        Each is interpolated between the last settled prediction at or before it and the
        next (or the last two, for the newest stamps). The stamps between the same two
        predictions (all of one joint-state period) are interpolated together. The
        predictions they need stay buffered
        (:meth:`settled_poses` is asked next).

        Returns
        -------
        tuple or None
            (k,) bool: the stamps inside the settled predictions; (k, 6) loads and (k, 6)
            widenings (rows outside are meaningless); None when no stamp is inside.

        """
        settled = self._settled
        if len(settled) < 2:
            return None
        self.forget_settled_before(stamps[0])
        count, last = len(stamps), len(settled) - 1
        low, high = settled[0].stamp, settled[last].stamp
        if stamps[-1] < low or stamps[0] > high:
            return None
        times = np.asarray(stamps, dtype=float)
        before, after = settled[last - 1], settled[last]
        if stamps[0] >= before.stamp:
            # All between the last two (the stamps of one joint-state period: the usual case).
            return (times <= after.stamp, *self._between_many(before, after, times))
        inside = np.zeros(count, dtype=bool)
        load, widening = np.empty((count, 6)), np.empty((count, 6))
        i = j = 0
        while i < count:
            stamp = stamps[i]
            if not low <= stamp <= high:
                i += 1
                continue
            # From the last prediction at or before the stamp (the last two for the newest
            # stamps), and every stamp before the next one.
            while j < last - 1 and settled[j + 1].stamp <= stamp:
                j += 1
            before, after = settled[j], settled[j + 1]
            end = (bisect.bisect_right if j == last - 1 else bisect.bisect_left)(
                stamps, after.stamp, i + 1)
            inside[i:end] = True
            load[i:end], widening[i:end] = self._between_many(before, after, times[i:end])
            i = end
        return (inside, load, widening) if inside.any() else None

    def forget_settled_before(self, stamp: float):
        """Drop the settled predictions no wrench stamped at or after ``stamp`` (s) needs."""
        settled = self._settled
        while len(settled) > 2 and settled[1].stamp <= stamp:
            settled.popleft()

    def _between_many(self, before: Prediction, after: Prediction, times: np.ndarray
                      ) -> Tuple[np.ndarray, np.ndarray]:
        """:meth:`_between` at (k,) stamps ``times`` (s): (k, 6) loads and widenings."""
        weight = ((times - before.stamp) / (after.stamp - before.stamp))[:, None]
        load = before.load + weight * (after.load - before.load)
        widening = before.widening + weight * (after.widening - before.widening)
        later = -np.inf  # the previous change's stamp: the rows after it are another's
        for record in self._current_changes():
            changed = record[0]
            earlier = np.flatnonzero(times <= changed)
            if earlier.size:
                first = self._payload_map(before)
                payload_map = first + weight[earlier, :, None] * (
                    self._payload_map(after) - first)
                load[earlier] -= payload_map @ record[1]
                rows = earlier[times[earlier] > later]
                if rows.size:
                    first = self._widening_before(before, record)
                    widening[rows] = first + weight[rows] * (
                        self._widening_before(after, record) - first)
            later = changed
        return load, widening

    def current_poses(self) -> Optional[np.ndarray]:
        """Link placements (n + 1, 4, 4) at the newest joint state, None before one."""
        return self.poses(self._immediate[-1]) if self._immediate else None

    def settled_poses(self, stamp: float) -> Optional[np.ndarray]:
        """
        Link placements (n + 1, 4, 4) at a wrench stamp among the settled predictions.

        The placements at the two predictions around ``stamp`` (s), evaluated once each,
        are interpolated linearly: off by at most |q̈| Δt² / 8 in each joint (0.1 mrad at
        10 rad/s² and 100 Hz joint states) as an interpolated q is, plus the chord's
        departure from the arc, r θ² / 8 for a link turning by θ between them (0.1 µm at
        0.5 m, 1 rad/s and 500 Hz), where the nearest one's pose is off by up to
        |q̇| Δt / 2 (5 mm at 1 m/s and 100 Hz). None outside them.
        """
        settled = self._settled
        k = 1
        while k < len(settled) and settled[k].stamp < stamp:
            k += 1
        if k >= len(settled) or settled[k - 1].stamp > stamp:
            return None
        before, after = settled[k - 1], settled[k]
        weight = (stamp - before.stamp) / (after.stamp - before.stamp)
        first = self.poses(before)
        return first + weight * (self.poses(after) - first)

    def poses(self, prediction: Prediction) -> np.ndarray:
        """Link placements (n + 1, 4, 4) in the sensor frame at a prediction's stamp."""
        if prediction.poses is None:
            prediction.poses = (self.dynamics.sensor_M_links(prediction.state.q)
                                if prediction.twin is None else self.poses(prediction.twin))
        return prediction.poses
