"""
Joint states at a wrench's stamp: name matching, a bounded buffer, interpolation, q̈.

Joint states (50 Hz to 1 kHz) and wrenches (1-7 kHz) come from different drivers with
unrelated stamps, and JointState carries no acceleration, so the inertial part of the
predicted load needs q̈ estimated from the stream of q̇ (measured, or the difference of
successive positions stamped at their midpoint, where it is exact for a quadratic motion).
Two estimates are offered:

* ``causal``, at the newest joint state, from the samples up to it: a least-squares
  polynomial fit of q̇ over the newest samples, differentiated there. Its error bound is
  exact, not statistical, for the motion's part: the error of any linear estimate exact for
  linear q̇ is the integral of the jerk against the estimate's Peano kernel K, so a jerk
  within ``max_jerk`` J errs by at most J ∫|K|; the encoder noise adds 3σ‖w‖ (w the
  estimate's weights, σ the noise measured on the stream). The window length and the
  polynomial order are those that make this bound smallest for the stream's rate and noise.
* ``centred``, at any stamp the joint states reach ``lookahead`` past: a quadratic fit of
  q̇ over a window centred on the stamp, exact while the jerk is constant across it (a
  causal fit lags a constant jerk); the look-ahead is the shortest that brings its noise
  down to ``settled_noise``. Its bound is measured, not assumed: for every time t0 in
  the window a step of the jerk (a corner of an acceleration ramp) may lie there, of any
  size, seen or not; its evidence in the residual says how large the q̈ error it causes
  can be (:func:`step_shapes`), over the window or, tighter, against one quadratic over
  three look-aheads more of the past. A corner of a ramp errs by up to about 0.2 ΔJ L
  (ΔJ the step, L the look-ahead), 0.19 rad/s² for 48 rad/s³ over ±20 ms: many times the
  noise, which is why the settled check, judging near the nominal thresholds, needs it;
  a corner too faint to stand out of the noise still errs by several times the noise's
  3σ‖w‖, which is why no step is taken as absent.

Past the newest joint state q̈ is held: its error grows by at most J × age.
"""

from dataclasses import dataclass, replace
import functools
import math
from typing import Dict, Optional, Sequence, Tuple

import numpy as np


@dataclass(frozen=True)
class JointStateConfig:
    """
    Settings of the joint-state buffer.

    Attributes
    ----------
    timeout : float
        s; joint states older than this, relative to the wrench stamp, are unusable.
    capacity : int
        Samples kept (bounded memory).
    max_jerk : float
        rad/s^3; bound on |d q̈ / dt| of the robot's motion (its controller's jerk limit),
        the only assumption the causal error bound rests on.
    delay : float
        s; constant offset between the two clocks, subtracted from every joint-state stamp
        (positive: joint states stamped late, e.g. driver latency; negative: wrenches
        stamped late, e.g. the sensor's filter delay).
    settled_noise : float
        rad/s^2; 1σ noise of the centred q̈ the look-ahead is chosen for. A longer window
        is quieter but smears a step of the jerk (a corner of the acceleration profile)
        over more of it, and the settled check judges at the nominal thresholds: 0.0036
        keeps a UR5-class arm's compensation near 0.011 N m RMS on a multi-sine motion
        (0.004: 0.0123) and its error at a jerk corner of 5 rad/s^3 within the moment
        threshold; with q̇ noise of 2e-4 rad/s the look-ahead is then 22 ms at 500 Hz,
        17 ms at 1 kHz.
    min_side_samples : int
        Velocity samples the centred window needs on each side of its stamp (2: a quadratic
        fit over five samples, the least that leaves its residual a measure of misfit).
    max_lookahead : float
        s; longest look-ahead chosen for noise (the settled stage's delay); a slow stream
        may still need ``min_side_samples`` periods.
    max_causal_samples : int
        Longest causal window considered, in samples.
    history_lookaheads : float
        Past, in look-aheads, before the centred window over which the evidence of a jerk
        step is also sought against one quadratic (the history scan, :func:`step_shapes`).
        Longer pins the quadratic better: a step at the stamp stands out more and the q̈
        error its evidence allows is less noisy (at 1, 2, 3 look-aheads, 2.3, 1.6, 1.2 times
        the estimate's own noise), but the scan holds only while the jerk is constant
        over it (ramps longer than 2 + this many look-aheads: 110 ms at 500 Hz) and a
        smooth motion's snap bends q̇ more over it (at 5, the 6-DOF arm's multi-sine
        motion exceeded the bound).
    history_evidence : float
        Evidence (in σ of the noise) of a step among the history scan's older samples from
        which it is not used for that joint (the estimate's own scan bounds the error
        alone): a second step there would bend its quadratic (the 6-DOF arm's 50 ms ramps:
        errors up to 4.4 times the bound without this test).

    """

    timeout: float = 0.05
    capacity: int = 256
    max_jerk: float = 20.0
    delay: float = 0.0
    settled_noise: float = 0.0036
    min_side_samples: int = 2
    max_lookahead: float = 0.04
    max_causal_samples: int = 32
    history_lookaheads: float = 3.0
    history_evidence: float = 3.0


@dataclass(frozen=True)
class Windows:
    """
    The fit windows derived from the stream's rate and noise.

    Attributes
    ----------
    period : float
        s; median joint-state period.
    noise : numpy.ndarray
        (n,) rad/s; white-equivalent noise of the q̇ samples per joint.
    causal_samples, causal_order : int
        The causal fit: the newest ``causal_samples`` q̇ samples, polynomial order.
    causal_bound : float
        rad/s^2; its error bound on the worst joint for uniform sampling (what chose it).
    lookahead : float
        s; how far past a stamp the joint states must reach for its centred estimate.

    """

    period: float
    noise: np.ndarray
    causal_samples: int
    causal_order: int
    causal_bound: float
    lookahead: float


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
    ddq_noise : numpy.ndarray or None
        (n,) 1σ of the noise in ``ddq``, rad/s^2, independent between joints; the bound
        holds 3σ of it (the rest bounds the motion's part).

    """

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ddq_uncertainty: np.ndarray
    ddq_noise: Optional[np.ndarray] = None


def fit_weights(offsets: np.ndarray, order: int) -> np.ndarray:
    """
    Least-squares polynomial weights for the value and the slope at offset 0.

    Parameters
    ----------
    offsets : numpy.ndarray
        (m,) sample times relative to the evaluation time, s (m > order).
    order : int
        Polynomial order.

    Returns
    -------
    numpy.ndarray
        (order + 1, m): row 0 gives the value, row 1 the slope (per s), row k the k-th
        coefficient, each as a weighted sum of the samples.

    """
    scale = max(float(np.max(np.abs(offsets))), 1e-12)
    vander = np.vander(offsets / scale, order + 1, increasing=True)
    # Normal equations on offsets scaled to [-1, 1]: well conditioned for these orders.
    weights = np.linalg.solve(vander.T @ vander, vander.T)
    return weights / scale ** np.arange(order + 1)[:, None]


def _kernel_side(offsets: np.ndarray, weights: np.ndarray) -> float:
    """∫|K| over s < 0 of K(s) = Σ_{τ_i <= s} w_i (s - τ_i), for the samples τ_i < 0."""
    if offsets.size == 0:
        return 0.0
    breaks = np.append(np.sort(offsets), 0.0)
    kernel = np.maximum(breaks[:, None] - offsets[None, :], 0.0) @ weights
    a, b, width = kernel[:-1], kernel[1:], np.diff(breaks)
    same = a * b >= 0.0
    spread = np.where(same, 1.0, np.abs(a - b))
    # A linear piece crossing zero integrates to (a² + b²) / (2 |a - b|) times its width.
    pieces = np.where(same, 0.5 * (np.abs(a) + np.abs(b)), 0.5 * (a * a + b * b) / spread)
    return float(np.sum(pieces * width))


def jerk_gain(offsets: np.ndarray, weights: np.ndarray) -> float:
    """
    Worst error of a slope estimate per unit of jerk bound, s (Peano kernel theorem).

    For samples v(τ_i) of a function with |v''| <= J, an estimate Σ w_i v(τ_i) of v'(0)
    that is exact for linear v errs by Σ w_i ∫_0^τ_i (τ_i - s) v''(s) ds = ∫ K(s) v''(s)
    ds, at most J ∫|K| (attained by v'' = J sign K).

    Parameters
    ----------
    offsets : numpy.ndarray
        (m,) sample times relative to the evaluation time, s.
    weights : numpy.ndarray
        (m,) the estimate's weights (Σ w = 0, Σ w τ = 1).

    """
    past = offsets < 0.0
    future = offsets > 0.0
    return (_kernel_side(offsets[past], weights[past])
            + _kernel_side(-offsets[future], weights[future]))


def step_shapes(offsets: np.ndarray, slope: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Give the residual shapes of jerk steps in a window and the q̈ error each step causes.

    A quadratic fit of q̇ is exact while the jerk is constant; a step ΔJ of the jerk at t0
    (the corner of an acceleration ramp) adds ½ΔJ (t - t0)₊² to q̇. Everything is linear in
    ΔJ: the slope errs by ΔJ g(t0), g = Σ w_i ½(τ_i - t0)₊² - (-t0)₊ (w the estimate's
    slope weights), and the residual of a quadratic fit over the window gains ΔJ u(t0), u
    the part of the samples ½(τ_i - t0)₊² that no quadratic explains. Projected on the unit
    shape û = u / ‖u‖, the residual r measures ΔJ ‖u‖ (noise σ), so the q̈ error of a step
    at t0 that explains it is (g / ‖u‖) (û · r): the gain g / ‖u‖ converts the misfit into
    the q̈ error, and the error at a step of measured evidence S = û · r is
    (g / ‖u‖) S + (w - (g / ‖u‖) û) · n, n the noise: within |g / ‖u‖| |S| + 3σ c,
    c = ‖w - (g / ‖u‖) û‖, whatever the step's size (c = sqrt(‖w‖² + (g / ‖u‖)²) when the
    fit is the estimate's own, û being orthogonal to the quadratics and w among them).

    The step times t0 taken are the samples' interior times, the midpoints between them and
    the stamp itself: the largest |g / ‖u‖ (û · v)| over them is at least the q̈ error of a
    single step anywhere in the estimate's window (a step at one of them gives it exactly;
    tested over a fine grid of t0). A constant snap (q̇ cubic, the steps spread evenly)
    is covered too, overstated about 1.6 times.

    What the noise hides: the gain is largest for a step at the stamp, about 3.9 ‖w‖ for a
    centred window (any length), so a step whose q̈ error is k times the estimate's 1σ
    noise stands only k / 3.9 σ out of the residual's noise, and a bound that waits for
    the evidence misses it. Seen against a quadratic pinned by more of the past
    (``slope`` zero on the older samples) the same step stands out further and the error
    its evidence allows is less noisy: c is 4.0 ‖w‖ over the estimate's window alone, 2.3,
    1.6 and 1.2 ‖w‖ with one, two and three look-aheads more of the past.

    Parameters
    ----------
    offsets : numpy.ndarray
        (m,) sample times relative to the stamp, s (m > 3), of the window the quadratic
        is fitted over.
    slope : numpy.ndarray
        (m,) the estimate's slope weights on those samples (zero on samples it does not
        use); the steps are taken inside the span of the samples it uses.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        (k, m) unit shapes û and (k,) gains g / ‖u‖ (1/s), one per step time.

    """
    shapes, gains = _shapes_at(offsets, slope, _step_times(offsets[slope != 0.0]))
    keep = gains != 0.0
    return shapes[keep], gains[keep]


def _step_times(inside: np.ndarray) -> np.ndarray:
    """Return the step times scanned for samples ``inside`` (s): interior, midpoints, 0."""
    ordered = np.sort(inside)
    times = np.concatenate((ordered[1:-1], 0.5 * (ordered[:-1] + ordered[1:]), [0.0]))
    return times[(times > ordered[0]) & (times < ordered[-1])]


def _shapes_at(offsets: np.ndarray, slope: np.ndarray, times: np.ndarray
               ) -> Tuple[np.ndarray, np.ndarray]:
    """Return the unit shapes (k, m) and gains (k,) of jerk steps at ``times`` (s)."""
    samples = 0.5 * np.maximum(offsets[None, :] - times[:, None], 0.0) ** 2
    errors = samples @ slope - np.maximum(-times, 0.0)
    # What no quadratic explains, from the shorter side of the step (½(τ - t0)₊² and
    # -½(t0 - τ)₊² differ by a quadratic) and an orthonormal basis of the quadratics: no
    # cancellation for steps near the window's ends.
    shorter = np.where(times[:, None] < 0.0,
                       -0.5 * np.maximum(times[:, None] - offsets[None, :], 0.0) ** 2, samples)
    basis = np.linalg.qr(np.vander(offsets / np.max(np.abs(offsets)), 3, increasing=True))[0]
    unexplained = shorter - (shorter @ basis) @ basis.T
    size = np.linalg.norm(unexplained, axis=1)
    # A step that leaves no residual (none here: the times are inside) has no gain.
    seen = size > 1e-12 * np.max(size)
    size = np.where(seen, size, 1.0)
    return unexplained / size[:, None], np.where(seen, errors / size, 0.0)


@functools.lru_cache(maxsize=None)
def _unit_causal(count: int, order: int, midpoint: bool) -> Tuple[float, float]:
    """
    ∫|K| and ‖w‖ of the causal slope over ``count`` samples one unit of time apart.

    Both scale with the period h: ∫|K| as h, ‖w‖ as 1 / h.
    """
    offsets = -np.arange(count, dtype=float)[::-1] - (0.5 if midpoint else 0.0)
    slope = fit_weights(offsets, order)[1]
    return jerk_gain(offsets, slope), float(np.linalg.norm(slope))


@functools.lru_cache(maxsize=None)
def _unit_centred(side: int, midpoint: bool) -> float:
    """‖w‖ of the centred quadratic fit's slope with ``side`` samples a side, unit period."""
    half = side - 0.5 if midpoint else float(side)
    return float(np.linalg.norm(fit_weights(np.arange(-half, half + 0.5), 2)[1]))


def derive_windows(period: float, noise: np.ndarray, config: JointStateConfig,
                   midpoint_velocities: bool = False) -> Windows:
    """
    Choose the causal fit and the look-ahead for a stream's rate and noise.

    Parameters
    ----------
    period : float
        s; the joint-state period.
    noise : numpy.ndarray
        (n,) rad/s; noise of the q̇ samples.
    config : JointStateConfig
        The jerk bound and the limits.
    midpoint_velocities : bool
        The q̇ samples are differences of positions, stamped half a period before the
        newest joint state.

    Returns
    -------
    Windows
        The causal window (samples and order) with the smallest bound J ∫|K| + 3σ‖w‖
        at the newest joint state, and the shortest look-ahead whose centred quadratic fit
        has a noise (1σ) within ``settled_noise``.

    """
    sigma = float(np.max(noise)) if len(noise) else 0.0
    best = (math.inf, 3, 1)
    for order in (1, 2):
        rising = 0
        previous = math.inf
        for count in range(order + 2, max(config.max_causal_samples, order + 2) + 1):
            gain, norm = _unit_causal(count, order, midpoint_velocities)
            bound = config.max_jerk * gain * period + 3.0 * sigma * norm / period
            if bound < best[0]:
                best = (bound, count, order)
            # The jerk part grows with the window, the noise part falls: past the least
            # bound it only rises (three rises in a row end the search).
            rising = rising + 1 if bound > previous else 0
            previous = bound
            if rising == 3:
                break
    side = config.min_side_samples
    while (sigma * _unit_centred(side, midpoint_velocities) / period > config.settled_noise
           and (side + 1) * period <= config.max_lookahead * (1.0 + 1e-9)):
        side += 1
    return Windows(period=period, noise=np.asarray(noise, dtype=float),
                   causal_samples=best[1], causal_order=best[2], causal_bound=best[0],
                   lookahead=side * period)


def velocity_noise(values: np.ndarray, midpoint_velocities: bool = False) -> np.ndarray:
    """
    Noise of q̇ samples per joint, robust to the motion: from their third differences.

    A third difference removes any quadratic motion; of white noise σ it has variance 20σ²
    (binomial weights 1, 3, 3, 1). Velocities differenced from positions of white noise σ_q
    have variance 2σ_q² / h² and third differences of 35 times that. The median absolute
    difference (× 1.4826, a normal's) ignores the spikes a jerk step leaves.

    Parameters
    ----------
    values : numpy.ndarray
        (m, n) q̇ samples, rad/s, m >= 4.
    midpoint_velocities : bool
        The samples are differences of positions.

    Returns
    -------
    numpy.ndarray
        (n,) white-equivalent noise of one q̇ sample, rad/s.

    """
    third = np.diff(values, 3, axis=0)
    ratio = 35.0 if midpoint_velocities else 20.0
    return 1.4826 * _median(np.abs(third)) / math.sqrt(ratio)


def _median(values: np.ndarray) -> np.ndarray:
    """
    Median along the first axis of finite samples, as :func:`numpy.median` gives it.

    The same partition and the same mean of the two middle samples, without
    :func:`numpy.median`'s checks for NaN, which cost several times the partition on the
    128 samples the stream's rate and noise are measured from.
    """
    half = len(values) // 2
    if len(values) % 2:
        return np.partition(values, half, axis=0)[half]
    ordered = np.partition(values, (half - 1, half), axis=0)
    return 0.5 * (ordered[half - 1] + ordered[half])


class _Series:
    """Time-ordered samples of an n-vector in a bounded, contiguous buffer."""

    def __init__(self, capacity: int, n: int):
        self._capacity = capacity
        self._stamps = np.empty(2 * capacity)
        self._values = np.empty((2 * capacity, n))
        self._count = 0
        self.last_stamp = -math.inf  # of the newest sample, s (read per wrench sample)

    def clear(self):
        self._count = 0
        self.last_stamp = -math.inf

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
        self.last_stamp = float(stamp)

    @property
    def stamps(self) -> np.ndarray:
        return self._stamps[:self._count]

    @property
    def values(self) -> np.ndarray:
        return self._values[:self._count]

    def __len__(self):
        return self._count


# Samples the first noise estimate needs, and how often it is renewed (q̇ samples).
_FIRST_ESTIMATE = 8
_RENEW_EVERY = 32
_NOISE_SAMPLES = 128


# A window's samples within this many periods of the grid (whole periods from the stamp
# for q̇ measured at the stamps, and a half more for q̇ differenced from positions at their
# midpoints) share the fit built on the grid, the timing error bounded (:func:`_off_grid`);
# offsets within the geometry key's own rounding of the grid (a regular stream) keep their
# own fit. Only a stream whose spacings spread by at most _GRID_SPREAD periods (1.48 times
# their median absolute deviation: √2 times the stamps' jitter) is placed on the grid; a
# more irregular one (samples anywhere between the grid's points) keeps the exact fits,
# whose bounds the timing error would loosen.
_GRID_TOLERANCE = 0.4
_GRID_SPREAD = 0.1
_ON_GRID = 0.0005


def _pattern(offsets: np.ndarray, period: float) -> bytes:
    """Key of a window's geometry: offsets in thousandths of a period (their bytes)."""
    return np.rint(offsets * (1000.0 / period)).astype(np.int64).tobytes()


def _off_grid(offsets: np.ndarray, period: float
              ) -> Optional[Tuple[bytes, np.ndarray, np.ndarray, float]]:
    """
    Place a jittered window's samples on the nominal grid.

    A real driver's stamps jitter (by 10 µs or more), so the offsets of successive windows
    never repeat and a fit per exact geometry would be built at every joint state. The fit
    built on the grid is applied instead: the samples v(τ_i) differ from its v(τ̃_i) by
    δ_i q̈(ξ_i), ξ_i between τ̃_i and τ_i, and with |δ_i| known every row r of the fit errs
    by at most (|r| · |δ|) A, A a bound on |q̈| over the window (:func:`_timing_slack`).
    The value's error, (w_0 · δ) q̈ to first order (all of it for a stamp between the
    samples, every δ_i alike), is taken off with the estimated q̈.

    Parameters
    ----------
    offsets : numpy.ndarray
        (m,) sample times relative to the stamp, s.
    period : float
        s; the stream's period.

    Returns
    -------
    (bytes, numpy.ndarray, numpy.ndarray, float) or None
        The grid's key, the offsets on the grid τ̃ (s), δ = τ - τ̃ (s) and the span max |ξ|
        (s);
        None for offsets on the grid (within ``_ON_GRID`` periods), further off it than
        ``_GRID_TOLERANCE`` periods, or two on one point of it, and for no grid (period 0).

    """
    if period == 0.0:
        return None
    # The grid's phase, whole or half periods, is the oldest sample's.
    phase = 0.5 * (int(np.rint(offsets[0] * (2.0 / period))) % 2)
    units = np.rint(offsets * (1.0 / period) - phase) + phase
    nominal = units * period
    delta = offsets - nominal
    worst = float(np.maximum.reduce(np.abs(delta)))
    if (not _ON_GRID * period < worst <= _GRID_TOLERANCE * period
            or not np.logical_and.reduce(units[1:] > units[:-1])):
        return None
    span = max(-float(offsets[0]), float(offsets[-1])) + worst
    return (2.0 * units).astype(np.int64).tobytes(), nominal, delta, span


def _timing_slack(gain: float, ddq: np.ndarray, bound: np.ndarray, span: float,
                  max_jerk: float) -> np.ndarray:
    """
    Bound |q̈| over a jittered window, rad/s^2, per joint.

    Over the span s |q̈(ξ)| <= |q̈(0)| + J s, and |q̈(0)| <= |q̈̂| + E + K A with E the bound
    on the grid's samples and K A the timing error (K, ``gain``, the error per unit of the
    bound A on |q̈|, 0 <= K < 1), so A = (|q̈̂| + E + J s) / (1 - K).
    """
    return (np.abs(ddq) + bound + max_jerk * span) * (1.0 / (1.0 - gain))


@dataclass(frozen=True)
class _CentredWindow:
    """
    A centred window's fit and the jerk steps whose evidence bounds its error.

    Attributes
    ----------
    operator : numpy.ndarray
        (3 + m + k + [k + l], M) the window's M samples (the estimate's are the last m) to
        the fit's coefficients (value, slope, half the curvature), its residual, and the
        evidence of k jerk steps inside the estimate's window seen against its own fit;
        with older samples, then of the same steps against a quadratic over all M samples
        (the history scan) and of l steps among the older samples.
    steps : int
        Row of the first step's evidence (3 + m).
    count : int
        Steps k inside the estimate's window.
    norm : float
        ‖w‖ of the slope, 1/s.
    gains : numpy.ndarray
        (k,) or (2k,) |g / ‖u‖| of each step, own scan then history scan, 1/s.
    noise : numpy.ndarray
        (k,) or (2k,) c of each step: per unit σ, the noise of the q̈ error its measured
        evidence allows (the estimate's and the measurement's, correlated as they are), 1/s.
    scanned : int
        Steps with a gain (k or 2k); the evidence rows past them are the older samples'
        steps.

    """

    operator: np.ndarray
    steps: int
    count: int
    norm: float
    gains: np.ndarray
    noise: np.ndarray
    scanned: int


def _causal_weights(offsets: np.ndarray, order: int) -> Tuple[np.ndarray, float, float]:
    """Return the causal fit's weights (order + 1, m), ∫|K| (s) and ‖w‖ (1/s) of its slope."""
    weights = fit_weights(offsets, order)
    return weights, jerk_gain(offsets, weights[1]), float(np.linalg.norm(weights[1]))


def _centred_window(offsets: np.ndarray, older: int) -> _CentredWindow:
    """Fit the samples ``offsets[older:]`` (s) and find the jerk steps of the window."""
    inner = offsets[older:]
    weights = fit_weights(inner, 2)
    slope = weights[1]
    norm = float(np.linalg.norm(slope))
    times = _step_times(inner)
    shapes, gains = _shapes_at(inner, slope, times)
    residual = np.eye(len(inner)) - np.vander(inner, 3, increasing=True) @ weights
    rows = np.zeros((3 + len(inner) + len(times), len(offsets)))
    rows[:, older:] = np.concatenate((weights, residual, shapes))
    # With S measured, a step's error is g S plus the noise (w - g û)·n: for the own fit
    # (û ⟂ w) the two noises add in quadrature.
    noise = [np.sqrt(gains * gains + norm * norm)]
    scanned = [np.abs(gains)]
    blocks = [rows]
    if older > 1:
        # The same steps against a quadratic pinned by the older samples too: more evidence
        # for a step at the stamp, and the error it allows less noisy. It holds while no
        # other step lies among the older samples: their own steps' evidence says so.
        padded = np.concatenate((np.zeros(older), slope))
        # The scanned steps and the older samples' own steps, in one evaluation.
        both, both_gains = _shapes_at(offsets, padded,
                                      np.concatenate((times, offsets[1:older])))
        history, history_gains = both[:len(times)], both_gains[:len(times)]
        noise.append(np.linalg.norm(padded[None, :] - history_gains[:, None] * history,
                                    axis=1))
        scanned.append(np.abs(history_gains))
        blocks += [both]
    gains = np.concatenate(scanned)
    return _CentredWindow(operator=np.concatenate(blocks), steps=3 + len(inner),
                          count=len(times), norm=norm, gains=gains,
                          noise=np.concatenate(noise), scanned=len(gains))


def _step_bound(window: _CentredWindow, evidence: np.ndarray, sigma: np.ndarray,
                history_limit: float) -> np.ndarray:
    """
    Bound the centred q̈ error per joint from the evidence of jerk steps, rad/s^2.

    Every step time of the window is taken as a possible step of any size, seen or not:
    the error of a step of measured evidence S is g S plus the noise of both, so at most
    |g S| + 3σ c (c, ``window.noise``). The bound is the largest over the step times, each
    taken in whichever scan bounds it tighter; the history scan only where no step stands
    out (``history_limit`` σ) among the older samples, whose quadratic it assumes.

    Parameters
    ----------
    window : _CentredWindow
        The window's fit and steps.
    evidence : numpy.ndarray
        (n, 2k + l or k) |S| of every step, a joint a row: the rows of ``window.operator``
        applied to the window's q̇ samples past the residual, as magnitudes.
    sigma : numpy.ndarray
        (n,) noise of a q̇ sample, rad/s.
    history_limit : float
        Evidence (σ) of an older step from which the history scan is not used.

    """
    count, scanned = window.count, window.scanned
    totals = window.gains * evidence[:, :scanned] + window.noise * (3.0 * sigma)[:, None]
    own = totals[:, :count]
    holds = None
    if scanned > count:
        holds = np.maximum.reduce(evidence[:, scanned:], axis=1) <= history_limit * sigma
    # Each maximum only where it is taken (the history scan holds at every joint, usually);
    # a few flags are cheaper to test as a list than with the array methods.
    hold = () if holds is None else holds.tolist()
    if not any(hold):
        bound = np.maximum.reduce(own, axis=1)
    else:
        # Per step the tighter scan, where the history scan holds; else the own scan's.
        bound = np.maximum.reduce(np.minimum(own, totals[:, count:]), axis=1)
        if not all(hold):
            bound = np.where(holds, bound, np.maximum.reduce(own, axis=1))
    return np.maximum(bound, (3.0 * window.norm) * sigma)


class JointStateBuffer:
    """
    Buffer of one robot's joint states; answers "what was the state at stamp t?".

    Parameters
    ----------
    joint_names : sequence of str
        The configured joints, in model order.
    config : JointStateConfig
        Jerk bound, timeout and capacity.

    """

    def __init__(self, joint_names: Sequence[str], config: JointStateConfig = JointStateConfig()):
        self.joint_names = tuple(joint_names)
        self.config = config
        n = len(self.joint_names)
        self._positions = _Series(config.capacity, n)
        self._velocities = _Series(config.capacity, n)
        self._causal: Optional[tuple] = None
        # (key, terms) of the newest causal window: see _causal_terms.
        self._causal_memo: Optional[tuple] = None
        self._windows: Optional[Windows] = None
        self._windows_cache: Dict[tuple, Windows] = {}
        self._weights_cache: Dict[tuple, tuple] = {}
        # The fits built on the grid for jittered windows (see _off_grid), by grid period.
        self._grid_cache: Dict[tuple, tuple] = {}
        self._grid_period = 0.0
        self._velocity_total = 0
        self._derived_at = 0
        self._midpoint = False
        self.version = 0
        self._order_cache: Tuple[Tuple[str, ...], Optional[np.ndarray]] = ((), None)

    def reset(self):
        """
        Forget every sample (e.g. simulated time jumped back) and what was derived from them.

        The fits' caches too: the windows are then derived from the new stream's own rate
        and noise, as a new buffer derives them, not taken from the old stream's choice
        for the same rounded key (a reset buffer answers exactly as a new one).
        """
        self._positions.clear()
        self._velocities.clear()
        self._causal = None
        self._causal_memo = None
        self._windows = None
        self._windows_cache.clear()
        self._weights_cache.clear()
        self._grid_cache.clear()
        self._grid_period = 0.0
        self._velocity_total = 0
        self._derived_at = 0
        self.version += 1

    def configure(self, config: JointStateConfig):
        """Take new settings (the capacity is kept); the windows are derived again."""
        self.config = replace(config, capacity=self.config.capacity)
        self._windows_cache.clear()
        self._weights_cache.clear()
        self._grid_cache.clear()
        self._causal = None
        if self._windows is not None:
            self._derive()
        self.version += 1

    @property
    def windows(self) -> Optional[Windows]:
        """Return the fit windows derived from the stream (None until it has been measured)."""
        return self._windows

    @property
    def lookahead(self) -> float:
        """How far joint states must reach past a stamp for its centred estimate, s."""
        return self._windows.lookahead if self._windows is not None else math.inf

    @property
    def tolerance(self) -> float:
        """Slack on window edges for stamp jitter and rounding, s (a quarter period)."""
        return 0.25 * self._windows.period if self._windows is not None else 0.0

    @property
    def stamps(self) -> np.ndarray:
        """Stamps of the buffered joint states, oldest first, s (a view: do not keep)."""
        return self._positions.stamps

    @property
    def latest_stamp(self) -> float:
        """Stamp of the newest joint state, s; -inf when there is none."""
        return self._positions.last_stamp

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
                velocity = np.asarray(velocities, dtype=float)
                if order is not None:
                    velocity = velocity[order]
                if not all(map(math.isfinite, velocity.tolist())):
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
        if velocity is not None or len(self._positions) > 1:
            self._velocity_added(midpoint=velocity is None)
        self._causal = None
        self.version += 1
        return problem

    def _velocity_added(self, midpoint: bool):
        """Measure the stream's rate and noise now and then; derive the windows from them."""
        self._midpoint = midpoint
        self._velocity_total += 1
        due = _FIRST_ESTIMATE if self._windows is None else _RENEW_EVERY
        if (self._velocity_total - self._derived_at < due
                or len(self._velocities) < _FIRST_ESTIMATE):
            return
        self._derive()

    def _derive(self):
        midpoint = self._midpoint
        self._derived_at = self._velocity_total
        spacings = np.diff(self._positions.stamps[-_NOISE_SAMPLES:])
        period = float(_median(spacings))
        # The grid jittered windows are placed on (_off_grid): the mean of the regular
        # spacings, which jitter moves far less than their median (by 0.5 µs for 50 µs over
        # 128 samples, against 8 µs), kept while within a thousandth of it; none (0) for
        # an irregular stream.
        deviations = np.abs(spacings - period)
        if 1.4826 * float(_median(deviations)) > _GRID_SPREAD * period:
            self._grid_period = 0.0
        else:
            spacing = float(np.mean(spacings[deviations < 0.5 * period]))
            if abs(spacing - self._grid_period) > 1e-3 * spacing:
                self._grid_period = spacing
        noise = velocity_noise(self._velocities.values[-_NOISE_SAMPLES:], midpoint)
        # Windows change in steps of an eighth of an octave of rate or noise: the choice
        # does not chatter with the estimates' scatter, and each is derived once.
        floor = 1e-3 * self.config.settled_noise * period ** 1.5
        key = (round(8.0 * math.log2(period)), midpoint,
               round(8.0 * math.log2(max(float(np.max(noise)), floor))))
        windows = self._windows_cache.get(key)
        if windows is None:
            if len(self._windows_cache) > 64:
                self._windows_cache.clear()
            windows = derive_windows(period, noise, self.config, midpoint)
            self._windows_cache[key] = windows
        self._windows = windows
        self._noise = noise
        self._causal_memo = None

    def check(self, names: Sequence[str], positions: Sequence[float]) -> Optional[str]:
        """Say what would make a message with these names and positions rejected, if any."""
        checked = self._positions_of(tuple(names), positions)
        return checked if isinstance(checked, str) else None

    def _positions_of(self, names: Tuple[str, ...], positions: Sequence[float]):
        """Return (order or None, positions in model order), or a problem string."""
        if len(names) != len(positions):
            return f'joint state has {len(names)} names but {len(positions)} positions'
        order = self._order(names)
        if isinstance(order, str):
            return order
        position = np.asarray(positions, dtype=float)
        if order is not None:
            position = position[order]
        if not all(map(math.isfinite, position.tolist())):  # cheaper than numpy on a few
            return 'joint state positions are not finite: ' + ', '.join(
                name for name, value in zip(self.joint_names, position)
                if not math.isfinite(value))
        return order, position

    def _order(self, names: Tuple[str, ...]):
        """Map a message's names to model order (indices; None: in it), or say what is wrong."""
        cached_names, cached_order = self._order_cache
        if names == cached_names and names:
            return cached_order
        if len(set(names)) != len(names):
            return 'joint state has duplicate names: ' + ', '.join(
                sorted({name for name in names if names.count(name) > 1}))
        index = {name: i for i, name in enumerate(names)}
        missing = [name for name in self.joint_names if name not in index]
        if missing:
            return 'joint state lacks configured joints: ' + ', '.join(missing)
        order = np.array([index[name] for name in self.joint_names], dtype=int)
        if np.array_equal(order, np.arange(len(names))):
            order = None
        self._order_cache = (names, order)
        return order

    def _causal_terms(self, offsets: np.ndarray, order: int) -> tuple:
        """
        Return the causal fit's weights, noise and bound, and a jittered window's slack.

        The value and slope weights (2, m) of windows of one geometry (offsets to a
        thousandth of a period) are shared (cached); the noise ‖w‖σ and the bound
        J ∫|K| + 3‖w‖σ (rad/s², per joint) change only with σ, so the newest window's are
        kept until the stream is measured again, and successive causal states share those
        arrays (read only). A jittered window takes the fit built on the grid
        (:func:`_off_grid`), its slack (K, span in s) for :func:`_timing_slack` and the
        value's timing error per unit of q̈ (w_0 · δ, s); else None.
        """
        key = (order, _pattern(offsets, self._windows.period))
        memo = self._causal_memo
        if memo is not None and memo[0] == key:
            return memo[1], None
        cached = self._weights_cache.get(key)
        if cached is None:
            jittered = _off_grid(offsets, self._grid_period)
            if jittered is not None:
                on_grid = self._grid_causal(order, jittered)
                if on_grid is not None:
                    return on_grid
            if len(self._weights_cache) > 256:
                self._weights_cache.clear()
            cached = _causal_weights(offsets, order)
            self._weights_cache[key] = cached
        terms = self._causal_bounds(cached)
        self._causal_memo = (key, terms)
        return terms, None

    def _grid_causal(self, order: int, jittered: tuple) -> Optional[tuple]:
        """Return a jittered window's terms and slack from the fit on the grid (or None)."""
        grid_key, nominal, delta, span = jittered
        key = ('grid', order, grid_key, self._grid_period)
        memo = self._causal_memo
        if memo is None or memo[0] != key:
            cached = self._grid_cache.get(key)
            if cached is None:
                if len(self._grid_cache) > 256:
                    self._grid_cache.clear()
                cached = self._grid_cache[key] = _causal_weights(nominal, order)
            memo = self._causal_memo = (key, self._causal_bounds(cached))
        weights = memo[1][0]
        gain = float(np.dot(np.abs(weights[1]), np.abs(delta)))
        # A timing error near the bound itself is too much to bound this way.
        if gain >= 0.5:
            return None
        return memo[1], (gain, span, float(np.dot(weights[0], delta)))

    def _causal_bounds(self, cached: tuple) -> tuple:
        """Return the weights (2, m), the q̈ noise and bound (read only) of a causal fit."""
        weights, gain, norm = cached
        noise = norm * self._noise
        bound = self.config.max_jerk * gain + 3.0 * noise
        noise.setflags(write=False)
        bound.setflags(write=False)
        return weights[:2], noise, bound

    def _centred_window(self, offsets: np.ndarray, older: int
                        ) -> Tuple[_CentredWindow, Optional[tuple]]:
        """
        Return the centred fit over ``offsets[older:]`` and its steps' shapes; cached.

        A jittered window takes the fit built on the grid (:func:`_off_grid`), with its
        slack: |r| · |δ| per row r of the operator (s per unit of the bound on |q̈|), K of
        the own scan, the span (s) and the value's timing error per unit of q̈ (w_0 · δ,
        s); else None.
        """
        key = ('centred', older, _pattern(offsets, self._windows.period))
        cached = self._weights_cache.get(key)
        if cached is not None:
            return cached, None
        jittered = _off_grid(offsets, self._grid_period)
        if jittered is not None:
            grid_key, nominal, delta, span = jittered
            grid = ('centred', older, grid_key, self._grid_period)
            entry = self._grid_cache.get(grid)
            if entry is None:
                if len(self._grid_cache) > 256:
                    self._grid_cache.clear()
                window = _centred_window(nominal, older)
                entry = self._grid_cache[grid] = (window, np.abs(window.operator))
            window, magnitude = entry
            reach = np.dot(magnitude, np.abs(delta))
            steps, count = window.steps, window.count
            gain = float(reach[1]) + float(np.max(
                window.gains[:count] * reach[steps:steps + count], initial=0.0))
            if gain < 0.5:
                return window, (reach, gain, span, float(np.dot(window.operator[0], delta)))
        if len(self._weights_cache) > 256:
            self._weights_cache.clear()
        cached = _centred_window(offsets, older)
        self._weights_cache[key] = cached
        return cached, None

    def _jittered_bound(self, window: _CentredWindow, slack: tuple, evidence: np.ndarray,
                        sigma: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """
        Bound the centred q̈ error of a jittered window fitted on the grid, rad/s^2.

        The grid's samples would give every step evidence within |S| + (|r| · |δ|) A and
        the estimate within (|w| · |δ|) A of this one (:func:`_off_grid`); A rests on the
        own scan's bound, which the history scan only tightens.
        """
        reach, gain, span, _ = slack
        steps, count = window.steps, window.count
        noise = 3.0 * sigma
        own = np.maximum(np.maximum.reduce(window.gains[:count] * evidence[:, :count]
                                           + window.noise[:count] * noise[:, None], axis=1),
                         window.norm * noise)
        magnitude = _timing_slack(gain, ddq, own, span, self.config.max_jerk)
        inflated = evidence + reach[None, steps:] * magnitude[:, None]
        return (_step_bound(window, inflated, sigma, self.config.history_evidence)
                + reach[1] * magnitude)

    def causal(self) -> Tuple[Optional[KinematicState], Optional[str]]:
        """
        Joint state at the newest joint state's stamp, from the samples up to it.

        Returns
        -------
        (KinematicState or None, str or None)
            q the newest sample, q̇ and q̈ from the causal fit, ``ddq_uncertainty``
            J ∫|K| + 3σ‖w‖ per joint; or None with the reason it is unknown.

        """
        if self._causal is None:
            self._causal = self._causal_state()
        return self._causal

    def _causal_state(self):
        windows, velocities = self._windows, self._velocities
        if windows is None or len(velocities) < windows.causal_samples:
            return None, 'joint-state history warming up (q̈ not yet bounded)'
        count = windows.causal_samples
        offsets = velocities.stamps[-count:] - self.latest_stamp
        (weights, noise, bound), slack = self._causal_terms(offsets, windows.causal_order)
        # np.dot: the BLAS product @ makes, without the generalized ufunc's dispatch (a
        # third of the cost at this size).
        fitted = np.dot(weights, velocities.values[-count:])
        if slack is not None:
            gain, span, drift = slack
            bound = bound + gain * _timing_slack(gain, fitted[1], bound, span,
                                                 self.config.max_jerk)
            fitted[0] -= drift * fitted[1]
        return KinematicState(q=self._positions.values[-1].copy(), dq=fitted[0],
                              ddq=fitted[1], ddq_uncertainty=bound, ddq_noise=noise), None

    def state_at(self, stamp: float, centred: bool = False):
        """
        Joint state at ``stamp``.

        Parameters
        ----------
        stamp : float
            s, in the joint states' clock.
        centred : bool
            Fit q̈ over a window centred on the stamp (joint states must reach
            :attr:`lookahead` past it) instead of the causal fit at the newest sample.

        Returns
        -------
        (KinematicState or None, str or None)
            The state, or None with the reason it is unknown. The causal q̈ is the one at
            the newest joint state, its bound grown by max_jerk × the distance to it; q̇
            and q are interpolated between samples and, past the newest, extrapolated
            with that q̈.

        """
        if len(self._velocities) < 3:
            return None, 'no joint states yet'
        latest = self.latest_stamp
        age = stamp - latest
        if age > self.config.timeout:
            return None, f'joint states are {age * 1e3:.1f} ms older than the wrench'
        if stamp < self._positions.stamps[0]:
            return None, 'wrench is older than every buffered joint state'
        if centred:
            return self._centred(stamp)
        state, reason = self.causal()
        if state is None:
            return None, reason
        ddq = state.ddq
        uncertainty = state.ddq_uncertainty + self.config.max_jerk * abs(age)
        if age >= 0.0:
            return KinematicState(q=state.q + state.dq * age + 0.5 * ddq * age * age,
                                  dq=state.dq + ddq * age, ddq=ddq,
                                  ddq_uncertainty=uncertainty,
                                  ddq_noise=state.ddq_noise), None
        v_stamps = self._velocities.stamps
        if v_stamps[0] <= stamp <= v_stamps[-1]:
            dq = _interpolate(self._velocities, stamp)
        else:
            dq = state.dq + ddq * age
        return KinematicState(q=_interpolate(self._positions, stamp), dq=dq, ddq=ddq,
                              ddq_uncertainty=uncertainty, ddq_noise=state.ddq_noise), None

    def covers(self, stamp: float) -> bool:
        """Whether the joint states reach the look-ahead past ``stamp`` (s)."""
        return stamp + self.lookahead <= self.latest_stamp + self.tolerance

    def _centred(self, stamp: float):
        if self._windows is None:
            return None, 'joint-state history warming up (q̈ not yet bounded)'
        # covers(stamp) and tolerance, without their properties' calls.
        lookahead, slack = self._windows.lookahead, 0.25 * self._windows.period
        if not stamp + lookahead <= self._positions.last_stamp + slack:
            return None, 'joint states do not reach the look-ahead past the stamp yet'
        velocities = self._velocities
        v_stamps = velocities.stamps
        # The look-ahead's span, widened where an irregular stream leaves fewer than
        # min_side_samples on a side.
        side = self.config.min_side_samples
        # More of the past, where there is one, for the evidence of jerk steps.
        history = self.config.history_lookaheads
        # One search: the count of stamps at or before x is that before the next float.
        past, first, at, last, after = v_stamps.searchsorted(
            (stamp - (1.0 + history) * lookahead - slack, stamp - lookahead - slack, stamp,
             math.nextafter(stamp + lookahead + slack, math.inf),
             math.nextafter(stamp, math.inf))).tolist()
        lo = min(first, at - side)
        hi = max(last, after + side)
        if lo < 0:
            return None, 'joint-state history too short around the stamp'
        if hi > len(v_stamps):
            return None, 'joint states do not reach the look-ahead past the stamp yet'
        start = min(past, lo)
        window, slack = self._centred_window(v_stamps[start:hi] - stamp, lo - start)
        # One product gives the fit, its residual and the evidence of each jerk step (the
        # residual along the step's shape). The reductions are the ufuncs' own (the
        # array methods wrap them in Python); np.dot the BLAS product @ makes.
        result = np.dot(window.operator, velocities.values[start:hi])
        steps = window.steps
        residual = result[3:steps]
        # The evidence a joint a row (a C-ordered copy): its maxima over the steps then run
        # along contiguous memory, several times cheaper than down columns.
        evidence = np.abs(result[steps:].T, order='C')
        # The spread of what the likeliest step leaves measures the noise; the stream's
        # noise is the floor.
        likeliest = np.maximum.reduce(evidence[:, :window.count], axis=1)
        left = np.add.reduce(residual * residual, axis=0) - likeliest * likeliest
        dof = steps - 7
        spread = np.sqrt(np.maximum(left, 0.0) / dof) if dof > 0 else 0.0
        sigma = np.maximum(spread, self._noise)
        ddq = result[1]
        if slack is None:
            bound = _step_bound(window, evidence, sigma, self.config.history_evidence)
        else:
            bound = self._jittered_bound(window, slack, evidence, sigma, ddq)
            result[0] -= slack[3] * ddq
        noise = window.norm * sigma
        return KinematicState(q=_interpolate(self._positions, stamp, ddq), dq=result[0],
                              ddq=ddq, ddq_uncertainty=bound, ddq_noise=noise), None


def _interpolate(series: _Series, stamp: float, ddq: Optional[np.ndarray] = None
                 ) -> np.ndarray:
    """
    Interpolate a series at ``stamp`` inside it (s).

    Linear between the two samples around it, less ½ q̈ (t - t_a)(t_b - t) when q̈ is given
    (exact for a quadratic motion); at a sample's stamp (where the settled predictions are
    made) the sample itself, which the formula gives up to round-off.
    """
    stamps, values = series.stamps, series.values
    index = int(stamps.searchsorted(stamp))
    if index < len(stamps) and stamps[index] == stamp:
        return values[index].copy()
    k = min(max(index, 1), len(stamps) - 1)
    before, after = float(stamps[k - 1]), float(stamps[k])
    first = values[k - 1]
    value = first + ((stamp - before) / (after - before)) * (values[k] - first)
    if ddq is not None:
        value -= (0.5 * (stamp - before) * (after - stamp)) * ddq
    return value
