"""
Joint states at a wrench's stamp: name matching, a bounded buffer, interpolation, q̈.

Joint states (e.g. 500 Hz) and wrenches (e.g. 1 kHz) come from different drivers with
unrelated stamps, and JointState carries no acceleration, so the inertial part of the
predicted load needs q̈ estimated from the stream. A least-squares slope of q̇ over a short
window is precise (encoder noise averages out) but lags when q̈ changes. Two estimates are
therefore offered at every stamp t:

* ``causal``: from the samples up to now, with an uncertainty bound that grows with how much
  q̈ has just changed, for an immediate decision with widened thresholds;
* ``centred``: from samples on both sides of t (the window reaches ``lookahead`` past t), for
  a decision at the nominal thresholds once the joint states have caught up.

Without velocities, q̇ is the backward difference of successive positions, stamped at the
midpoint of the two samples (where a difference is exact for a quadratic motion).
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple

import numpy as np


@dataclass(frozen=True)
class JointStateConfig:
    """
    Settings of the joint-state buffer.

    Attributes
    ----------
    timeout : float
        s; joint states older than this, relative to the wrench stamp, are unusable.
    accel_window : float
        s; length of the window over which q̈ is fitted.
    lookahead : float
        s; how far past the stamp the centred window reaches (its half length).
    capacity : int
        Samples kept (bounded memory).
    uncertainty_gain : float
        Factor on the recent change of the causal q̈ estimate, part of its error bound.
    max_jerk : float
        rad/s^3; bound on |d q̈ / dt| of the robot's motion (its controller's jerk limit).
        The causal slope is a weighted average of q̈ over the window, so its error at the
        window's centre is at most max_jerk |stamp - centre|: max_jerk (accel_window / 2 +
        age) for a stamp ``age`` past the newest velocity sample.

    """

    timeout: float = 0.05
    accel_window: float = 0.02
    lookahead: float = 0.01
    capacity: int = 256
    uncertainty_gain: float = 2.0
    max_jerk: float = 20.0


@dataclass(frozen=True)
class KinematicState:
    """
    Joint state at one stamp.

    Attributes
    ----------
    q, dq, ddq : numpy.ndarray
        (n,) rad, rad/s, rad/s^2.
    ddq_uncertainty : numpy.ndarray
        (n,) bound on the error of ``ddq``, rad/s^2.

    """

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ddq_uncertainty: np.ndarray


class _Series:
    """Time-ordered samples of an n-vector in a bounded, contiguous buffer."""

    def __init__(self, capacity: int, n: int):
        self._capacity = capacity
        self._stamps = np.empty(2 * capacity)
        self._values = np.empty((2 * capacity, n))
        self._count = 0

    def clear(self):
        self._count = 0

    def append(self, stamp: float, value: np.ndarray):
        if self._count == 2 * self._capacity:
            # Keep the newest half; amortized O(1) and the views stay contiguous.
            keep = self._capacity
            self._stamps[:keep] = self._stamps[self._count - keep:self._count]
            self._values[:keep] = self._values[self._count - keep:self._count]
            self._count = keep
        self._stamps[self._count] = stamp
        self._values[self._count] = value
        self._count += 1

    @property
    def stamps(self) -> np.ndarray:
        return self._stamps[:self._count]

    @property
    def values(self) -> np.ndarray:
        return self._values[:self._count]

    def __len__(self):
        return self._count


def _slope(stamps: np.ndarray, values: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Fit the least-squares slope of values (m, n) over stamps (m,), with its std error."""
    # Written with dot products and sums: on windows of ~10 samples numpy's per-call
    # overhead, not arithmetic, is the cost, and this runs several times per joint state.
    m = stamps.shape[0]
    tau = stamps - stamps.sum() / m
    spread = float(tau.dot(tau))
    slope = tau.dot(values) / spread
    if m > 2:
        residual = values - values.sum(axis=0) / m - tau[:, None] * slope
        sigma = np.sqrt(np.einsum('ij,ij->j', residual, residual) / ((m - 2) * spread))
    else:
        sigma = np.zeros(values.shape[1])
    return slope, sigma


def _window(stamps: np.ndarray, start: float, end: float) -> slice:
    """Select the samples with stamps in [start, end], at least the last three."""
    lo = int(stamps.searchsorted(start - 1e-9))
    hi = int(stamps.searchsorted(end + 1e-9, side='right'))
    if hi - lo < 3:
        lo, hi = max(0, len(stamps) - 3), len(stamps)
    return slice(lo, hi)


class JointStateBuffer:
    """
    Buffer of one robot's joint states; answers "what was the state at stamp t?".

    Parameters
    ----------
    joint_names : sequence of str
        The configured joints, in model order.
    config : JointStateConfig
        Windows, timeout and capacity.

    """

    def __init__(self, joint_names: Sequence[str], config: JointStateConfig = JointStateConfig()):
        self.joint_names = tuple(joint_names)
        self.config = config
        n = len(self.joint_names)
        self._positions = _Series(config.capacity, n)
        self._velocities = _Series(config.capacity, n)
        self._causal: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._fits: dict = {}
        self.version = 0
        self._order_cache: Tuple[Tuple[str, ...], Optional[np.ndarray]] = ((), None)

    def reset(self):
        """Forget every sample (e.g. simulated time jumped back)."""
        self._positions.clear()
        self._velocities.clear()
        self._causal = None
        self._fits.clear()
        self.version += 1

    @property
    def stamps(self) -> np.ndarray:
        """Stamps of the buffered joint states, oldest first, s (a view: do not keep)."""
        return self._positions.stamps

    @property
    def latest_stamp(self) -> float:
        """Stamp of the newest joint state, s; -inf when there is none."""
        return float(self._positions.stamps[-1]) if len(self._positions) else -math.inf

    def add(self, stamp: float, names: Sequence[str], positions: Sequence[float],
            velocities: Sequence[float] = ()) -> Optional[str]:
        """
        Store one JointState message.

        Returns
        -------
        str or None
            None when stored as it is; otherwise what was wrong. Velocities of the wrong
            length or not finite are dropped (positions still used, problem reported);
            anything else wrong rejects the whole message.

        """
        names = tuple(names)
        checked = self._positions_of(names, positions)
        if isinstance(checked, str):
            return checked
        if not math.isfinite(stamp) or stamp <= 0.0:
            return f'joint state stamp {stamp} is not a valid time'
        order, position = checked
        problem = None
        velocity = None
        if len(velocities):
            if len(velocities) != len(names):
                problem = (f'joint state has {len(velocities)} velocities for {len(names)} '
                           'names; velocities ignored, derived from positions')
            else:
                velocity = np.asarray(velocities, dtype=float)[order]
                if not np.all(np.isfinite(velocity)):
                    problem = 'joint state velocities are not finite; derived from positions'
                    velocity = None
        latest = self.latest_stamp
        if stamp <= latest:
            return (f'joint state stamp {stamp:.6f} s is not after the previous one '
                    f'({latest:.6f} s); sample dropped')
        if velocity is None and len(self._positions):
            previous = self._positions.values[-1]
            velocity_stamp = 0.5 * (stamp + latest)
            self._velocities.append(velocity_stamp, (position - previous) / (stamp - latest))
        elif velocity is not None:
            self._velocities.append(stamp, velocity)
        self._positions.append(stamp, position)
        self._causal = None
        self._fits.clear()
        self.version += 1
        return problem

    def check(self, names: Sequence[str], positions: Sequence[float]) -> Optional[str]:
        """Say what would make a message with these names and positions rejected, if any."""
        checked = self._positions_of(tuple(names), positions)
        return checked if isinstance(checked, str) else None

    def _positions_of(self, names: Tuple[str, ...], positions: Sequence[float]):
        """Return (order, positions in model order), or a problem string."""
        if len(names) != len(positions):
            return f'joint state has {len(names)} names but {len(positions)} positions'
        order = self._order(names)
        if isinstance(order, str):
            return order
        position = np.asarray(positions, dtype=float)[order]
        if not np.all(np.isfinite(position)):
            return 'joint state positions are not finite: ' + ', '.join(
                name for name, value in zip(self.joint_names, position)
                if not math.isfinite(value))
        return order, position

    def _order(self, names: Tuple[str, ...]):
        """Map a message's names to model order (indices), or say what is wrong."""
        cached_names, cached_order = self._order_cache
        if names == cached_names:
            return cached_order
        if len(set(names)) != len(names):
            return 'joint state has duplicate names: ' + ', '.join(
                sorted({name for name in names if names.count(name) > 1}))
        index = {name: i for i, name in enumerate(names)}
        missing = [name for name in self.joint_names if name not in index]
        if missing:
            return 'joint state lacks configured joints: ' + ', '.join(missing)
        order = np.array([index[name] for name in self.joint_names], dtype=int)
        self._order_cache = (names, order)
        return order

    def state_at(self, stamp: float, centred: bool = False):
        """
        Joint state at ``stamp``.

        Parameters
        ----------
        stamp : float
            s, in the joint states' clock.
        centred : bool
            Fit q̈ over a window centred on the stamp (joint states must reach
            ``lookahead`` past it) instead of the causal window ending at the newest sample.

        Returns
        -------
        (KinematicState or None, str or None)
            The state, or None with the reason it is unknown.

        """
        positions, velocities = self._positions, self._velocities
        if len(velocities) < 3:
            return None, 'no joint states yet'
        latest = self.latest_stamp
        age = stamp - latest
        if age > self.config.timeout:
            return None, f'joint states are {age * 1e3:.1f} ms older than the wrench'
        first = positions.stamps[0]
        if stamp < first:
            return None, 'wrench is older than every buffered joint state'
        if centred:
            v_stamps = velocities.stamps
            window = _window(v_stamps, stamp - self.config.lookahead,
                             stamp + self.config.lookahead)
            ddq, sigma = self._fit(window)
            uncertainty = 3.0 * sigma
        else:
            fit = self._causal_fit()
            if fit is None:
                return None, 'joint-state history too short to bound q̈'
            ddq, uncertainty = fit
            # The slope is a q̈ average centred mid-window: the jerk bound grows with the
            # distance from that centre (velocity samples, which lag half a sample when
            # derived from positions).
            lag = stamp - (float(velocities.stamps[-1]) - 0.5 * self.config.accel_window)
            uncertainty = uncertainty + self.config.max_jerk * abs(lag)
        q = self._interpolate(positions, stamp, ddq, positions_series=True)
        dq = self._interpolate(velocities, stamp, ddq, positions_series=False)
        return KinematicState(q=q, dq=dq, ddq=ddq, ddq_uncertainty=uncertainty), None

    def _fit(self, window: slice) -> Tuple[np.ndarray, np.ndarray]:
        """
        Fit q̈ over a window of the velocity samples, once per window and sample set.

        With ``lookahead`` = ``accel_window`` / 2, the centred window of the stamp
        ``lookahead`` before the newest sample is the causal window of the newest sample:
        one fit per joint state then serves both predictions.
        """
        key = (window.start, window.stop)
        fit = self._fits.get(key)
        if fit is None:
            velocities = self._velocities
            fit = _slope(velocities.stamps[window], velocities.values[window])
            self._fits[key] = fit
        return fit

    def _causal_fit(self) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """
        Fit q̈ over the newest ``accel_window`` of q̇, with its error bound at the window end.

        The slope lags q̈ by half a window; :meth:`state_at` bounds that by max_jerk times
        the lag. The bound returned here is the part that does not depend on the stamp:
        for motions beyond max_jerk, the change since the fit one window ago (times
        ``uncertainty_gain``), plus 3σ of the fit. None until the buffer holds most of two
        windows: before, nothing bounds the error.
        """
        if self._causal is None:
            v_stamps = self._velocities.stamps
            window = self.config.accel_window
            end = float(v_stamps[-1])
            if v_stamps[0] > end - 2.0 * window + 0.5 * window:
                return None
            ddq, sigma = self._fit(_window(v_stamps, end - window, end))
            previous, _ = self._fit(_window(v_stamps, end - 2.0 * window, end - window))
            config = self.config
            self._causal = (ddq, config.uncertainty_gain * np.abs(ddq - previous)
                            + 3.0 * sigma)
        return self._causal

    def _interpolate(self, series: _Series, stamp: float, ddq: np.ndarray,
                     positions_series: bool) -> np.ndarray:
        """Linear interpolation inside the buffer; beyond it, extrapolation with q̈."""
        stamps, values = series.stamps, series.values
        k = int(np.searchsorted(stamps, stamp))
        if 0 < k < len(stamps):
            weight = (stamp - stamps[k - 1]) / (stamps[k] - stamps[k - 1])
            return values[k - 1] + weight * (values[k] - values[k - 1])
        k = min(k, len(stamps) - 1)
        dt = stamp - stamps[k]
        if positions_series:
            dq = self._interpolate(self._velocities, stamps[k], ddq, positions_series=False)
            return values[k] + dq * dt + 0.5 * ddq * dt * dt
        return values[k] + ddq * dt
