"""
Per-axis thresholds for a target false-alarm rate, from collision-free motion.

The node judges each sample twice, at once (against the threshold widened by what the
acceleration estimate's uncertainty can put on the axis) and settled (:mod:`.settled`), and
starts a collision when a run of exceeding samples of either stream has gathered
``debounce_time`` of evidence (:mod:`.detection`): a run of samples just over the threshold
must last ``debounce_time``; two consecutive samples suffice when both lie far enough
beyond it. Per axis, with the margin m = |c| - widening of each sample, a run crosses a
threshold δ when

    y(t) = max( min of m over the last debounce_time,
                min of m over the last two samples / (1 + excess_scale (D / dt - 1)) )

exceeds δ (the second term: the two-sample run, whose one interval dt weighs
1 + excess / excess_scale). y is the decision statistic, per stream; its largest values
over blocks of ``block`` seconds (both streams together) follow an extreme-value law. For
the light-tailed residual of a good model (Gaussian noise, small model error) that is the
Gumbel law, fitted here by maximum likelihood to the block maxima (a free-shape GEV fitted
to a few minutes of data extrapolates its shape's noise into the rare quantiles the target
needs). Each axis' threshold is the quantile at which the expected number of blocks
exceeding it per hour is its share of the target rate, R / 6; a block with a crossing makes
at most one event, so blocks bound events, and the axes' shares add up to R.

A collision ends once every axis of both streams has stayed inside ``release_ratio`` times
its threshold for ``release_time``. Thresholds so tight that the noise leaves that band now
and then would hold a collision forever, so each threshold is also at least the value
that keeps an axis inside the band, sample by sample, with probability 1 - ln 2 /
(6 release_time / dt) (the empirical quantile of the calm statistic, (|c| - r w) / r): a
collision-free stretch of ``release_time`` is then calm on all six axes at least half the
time, and a collision ends within a few ``release_time`` of the contact's end.
"""

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np


@dataclass(frozen=True)
class AxisFit:
    """
    The extreme-value fit of one axis.

    Attributes
    ----------
    location, scale : float
        Gumbel parameters of the block maxima of the decision statistic, N or N m.
    threshold : float
        The threshold found, N or N m.
    rate : float
        Expected false events per hour from this axis at that threshold.
    largest : float
        Largest decision statistic seen in the recording, N or N m.
    release_floor : float
        Smallest threshold that lets a collision end (see the module docstring), N or N m.

    """

    location: float
    scale: float
    threshold: float
    rate: float
    largest: float
    release_floor: float


@dataclass(frozen=True)
class Tuning:
    """
    Thresholds for a target rate.

    Attributes
    ----------
    thresholds : numpy.ndarray
        (6,) δ_f (N) and δ_m (N m) per axis.
    rate : float
        Expected false events per hour with them, every axis together.
    axes : tuple of AxisFit
        Per axis.
    blocks : int
        Blocks of the fit.
    block : float
        Block length, s.
    duration : float
        Judged time, s.

    """

    thresholds: np.ndarray
    rate: float
    axes: Tuple[AxisFit, ...]
    blocks: int
    block: float
    duration: float


def _running_min(stamps: np.ndarray, values: np.ndarray, count: int, span: float
                 ) -> np.ndarray:
    """Minimum over the last ``count`` samples; -inf where they span more than ``span`` s."""
    if count <= 1:
        return values
    if count > len(values):
        return np.full_like(values, -np.inf)
    lowest = np.lib.stride_tricks.sliding_window_view(values, count, axis=0).min(axis=-1)
    lowest[stamps[count - 1:] - stamps[:len(stamps) - count + 1] > span] = -np.inf
    return np.vstack((np.full((count - 1, values.shape[1]), -np.inf), lowest))


def decision_statistic(stamps: np.ndarray, compensated: np.ndarray, widening: np.ndarray,
                       debounce_time: float, excess_scale: float) -> np.ndarray:
    """
    Return the node's decision statistic y per axis for one stream (module docstring).

    Parameters
    ----------
    stamps : numpy.ndarray
        (m,) s, increasing, of judged samples.
    compensated, widening : numpy.ndarray
        (m, 6) compensated wrench and that stream's widening, N and N m.
    debounce_time, excess_scale : float
        The detector's (s; in thresholds).

    Returns
    -------
    numpy.ndarray
        (m, 6): a collision starts at t when a value exceeds its axis' threshold.

    """
    margin = np.abs(compensated) - widening
    if stamps.size < 2:
        return margin
    period = float(np.median(np.diff(stamps)))
    intervals = debounce_time / period
    # A gap in the stamps (unjudged samples) breaks a run.
    plain = _running_min(stamps, margin, int(np.ceil(intervals - 1e-6)) + 1,
                         debounce_time + 1.5 * period)
    if intervals <= 1.0 + 1e-6:
        return plain
    pair = _running_min(stamps, margin, 2, 1.5 * period) / (
        1.0 + excess_scale * (intervals - 1.0))
    return np.maximum(plain, pair)


def block_maxima(stamps: np.ndarray, values: np.ndarray, block: float, origin: float,
                 coverage: float = 0.9) -> dict:
    """
    Per-axis maxima over consecutive blocks of ``block`` seconds from ``origin``.

    Blocks with fewer than ``coverage`` of the typical sample count are left out.

    Returns
    -------
    dict
        Block index to its (6,) maxima.

    """
    index = np.floor((stamps - origin) / block).astype(int)
    counts = np.bincount(index)
    typical = np.median(counts[counts > 0])
    found = {}
    for k in np.flatnonzero(counts >= coverage * typical):
        chosen = values[index == k]
        found[int(k)] = np.where(np.isfinite(chosen), chosen, -np.inf).max(axis=0)
    return found


def calm_statistic(compensated: np.ndarray, widening: np.ndarray,
                   release_ratio: float) -> np.ndarray:
    """Per axis, the threshold below which a sample leaves the release band: (|c| - r w) / r."""
    return (np.abs(compensated) - release_ratio * widening) / release_ratio


def tune(streams: Sequence[Tuple[np.ndarray, np.ndarray, np.ndarray]], rate_per_hour: float,
         release_samples: float, block: float = 1.0, min_blocks: int = 30) -> Tuning:
    """
    Thresholds for at most ``rate_per_hour`` false events per hour on motion like this.

    Parameters
    ----------
    streams : sequence of (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        Per stream of collision-free motion, its stamps (m,) s, decision statistic (m, 6)
        (:func:`decision_statistic`) and calm statistic (m, 6) (:func:`calm_statistic`),
        N and N m.
    rate_per_hour : float
        Target false events per hour (> 0).
    release_samples : float
        Samples in ``release_time``.
    block : float
        Block length, s.
    min_blocks : int
        Fewer blocks than this: too little data for a fit.

    Raises
    ------
    ValueError
        Too little data, or a rate that is not positive.

    """
    from scipy.stats import gumbel_r

    if not rate_per_hour > 0.0:
        raise ValueError(f'the false-alarm rate must be > 0 per hour, got {rate_per_hour}')
    origin = min(float(stamps[0]) for stamps, _, _ in streams if stamps.size)
    per_stream = [block_maxima(stamps, values, block, origin) for stamps, values, _ in streams
                  if stamps.size]
    blocks = sorted(set.intersection(*[set(found) for found in per_stream]))
    if len(blocks) < min_blocks:
        raise ValueError(f'too little data: {len(blocks)} blocks of {block:g} s of judged '
                         f'samples (at least {min_blocks} needed)')
    maxima = np.array([np.max([found[k] for found in per_stream], axis=0) for k in blocks])
    blocks_per_hour = 3600.0 / block
    share = rate_per_hour / maxima.shape[1]
    quantile = 1.0 - np.log(2.0) / (maxima.shape[1] * max(release_samples, 1.0))
    floors = np.max([np.quantile(calm, quantile, axis=0) for _, _, calm in streams
                     if len(calm)], axis=0)
    axes = []
    for a in range(maxima.shape[1]):
        sample = maxima[:, a][np.isfinite(maxima[:, a])]
        location, scale = gumbel_r.fit(sample)
        threshold = float(gumbel_r.isf(share / blocks_per_hour, location, scale))
        # Never below what the recording itself exceeded (the fit is for the tail), nor
        # below what lets a collision end.
        threshold = max(threshold, float(sample.max()), float(floors[a]), 1e-9)
        rate = blocks_per_hour * float(gumbel_r.sf(threshold, location, scale))
        axes.append(AxisFit(location=float(location), scale=float(scale),
                            threshold=threshold, rate=rate, largest=float(sample.max()),
                            release_floor=float(floors[a])))
    duration = max(float(stamps[-1]) for stamps, _, _ in streams if stamps.size) - origin
    return Tuning(thresholds=np.array([axis.threshold for axis in axes]),
                  rate=sum(axis.rate for axis in axes), axes=tuple(axes), blocks=len(blocks),
                  block=block, duration=duration)


def fibonacci_directions(count: int = 400) -> np.ndarray:
    """Return (count, 3) unit vectors spread evenly over the sphere."""
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    r = np.sqrt(1.0 - z ** 2)
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def smallest_detected_force(point: np.ndarray, thresholds: np.ndarray,
                            directions: np.ndarray = None) -> Tuple[float, float]:
    """
    Return the force a push at ``point`` needs to be flagged, best and worst direction.

    A force F at P (sensor frame) compensates to [F, P x F]; it is flagged when some axis'
    component exceeds its threshold: |F| > min_a δ_a / |(A u)_a|, A = [I; [P]x], u = F/|F|.
    The directions are sampled over the sphere and the worst one refined by a local search.

    Returns
    -------
    (float, float)
        N: in the easiest direction, and the largest over all directions (a push of at
        least this is flagged whichever way it points).

    """
    from scipy.optimize import minimize

    if directions is None:
        directions = fibonacci_directions(4000)
    p = np.asarray(point, dtype=float)
    thresholds = np.asarray(thresholds, dtype=float)

    def needed(u):
        u = np.atleast_2d(u)
        u = u / np.linalg.norm(u, axis=1, keepdims=True)
        per_unit = np.hstack((u, np.cross(p, u)))
        return 1.0 / np.max(np.abs(per_unit) / thresholds, axis=1)

    sampled = needed(directions)
    start = directions[int(np.argmax(sampled))]
    worst = minimize(lambda u: -needed(u)[0], start, method='Nelder-Mead',
                     options={'xatol': 1e-9, 'fatol': 1e-12, 'maxiter': 2000})
    return float(sampled.min()), float(max(sampled.max(), -worst.fun))


def arm_points(sensor_M_links: np.ndarray, skeletons: Sequence[np.ndarray]
               ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the tip and the point halfway along the arm (its skeleton), sensor frame, m.

    Parameters
    ----------
    sensor_M_links : numpy.ndarray
        (n + 1, 4, 4) link placements at a pose (:meth:`RobotDynamics.sensor_M_links`).
    skeletons : sequence of numpy.ndarray
        Per link, its polyline in its frame.

    """
    polyline = np.vstack([(placement[:3, :3] @ np.asarray(skeleton, dtype=float).T
                           + placement[:3, 3:4]).T
                          for placement, skeleton in zip(sensor_M_links, skeletons)])
    lengths = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    along = np.concatenate(([0.0], np.cumsum(lengths)))
    half = 0.5 * along[-1]
    mid = np.array([np.interp(half, along, polyline[:, k]) for k in range(3)])
    return polyline[-1], mid
