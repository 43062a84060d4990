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

Beyond its axes, the immediate check judges a sample against the set of wrenches that its
q̈ error can put on the sensor (:func:`set_excess`): the per-axis widening is that set's
box hull, and on a robot with fewer joints than the wrench has axes (or where the wrench
needs a q̈ error beyond its bound) a wrench inside the box can still lie outside the set.

The pipeline judges each sample twice (at once, and settled 10 ms later), so the decision
takes two streams, each tested on its own stamps: a collision starts when either has
gathered enough evidence, and ends when both have been calm long enough.
"""

from dataclasses import dataclass, field
import functools
import itertools
import math
from typing import Callable, Optional, Tuple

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
    set_margin : float
        The immediate check asks for the q̈-error set (:func:`set_excess`) only when its
        axes' excess lies within this many nominal thresholds below zero: further out,
        the set would have to lie that much inside its box hull along the wrench. One:
        the most the set gained over its box on the paper robot's 1 N pushes was 0.7,
        while on the 6-DOF arm's free motion, where the axes' excess stays below -1 in
        99 % of the samples beyond the nominal box, evaluating the set at every one of
        them cost seven times the rest of the sample.

    """

    force_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.4923))
    torque_threshold: np.ndarray = field(default_factory=lambda: np.full(3, 0.05))
    debounce_time: float = 0.002
    release_time: float = 0.05
    release_ratio: float = 0.5
    excess_scale: float = 0.5
    set_margin: float = 1.0

    @property
    def thresholds(self) -> np.ndarray:
        """Return the (6,) thresholds [δ_f, δ_m] per axis, N and N m."""
        return np.concatenate((self.force_threshold, self.torque_threshold))


def judge(compensated: np.ndarray, thresholds: np.ndarray, nominal: np.ndarray,
          release_ratio: float,
          error_set: Optional[Callable[[], Optional['ErrorSet']]] = None,
          margin: float = 1.0) -> Tuple[float, bool]:
    """
    Judge one compensated wrench against per-axis thresholds, and its q̈-error set.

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
    error_set : callable or None
        Gives the :class:`ErrorSet` whose box hull widened ``thresholds`` (None: no set,
        or none known). Asked only when no axis exceeds but some lies beyond its nominal
        threshold: within the nominal box every wrench is inside the set, beyond the
        widened thresholds none is, so free motion at rest and clear pushes cost nothing.
    margin : float
        Nor when the axes' excess is at or below -``margin``
        (:attr:`DetectionConfig.set_margin`).

    Returns
    -------
    (float, bool)
        The excess: the larger of max_i (|c_i| - thresholds_i) / nominal_i and the set's
        (:func:`set_excess`), positive when the wrench is no contact-free one (with the
        axes alone, the seed's S = 1); and whether every axis lies inside the release band
        ±release_ratio × thresholds.

    """
    excess, calm, outside = _judged(compensated.tolist(), thresholds.tolist(),
                                    nominal.tolist(), release_ratio)
    if outside and error_set is not None and -margin < excess <= 0.0:
        found = error_set()
        if found is not None:
            beyond = set_excess(compensated, nominal, found)
            if beyond > excess:
                excess = beyond
    return excess, calm


def _judged(values: list, limits: list, units: list, release_ratio: float
            ) -> Tuple[float, bool, bool]:
    """:func:`judge`'s axes on lists of six floats; also whether some exceeds its unit."""
    excess, calm, outside = -math.inf, True, False
    # A plain loop over six floats costs less than numpy's calls on so small arrays.
    for value, threshold, unit in zip(values, limits, units):
        magnitude = abs(value)
        beyond = (magnitude - threshold) / unit
        if beyond > excess:
            excess = beyond
        if not magnitude / threshold < release_ratio:
            calm = False
        if magnitude > unit:
            outside = True
    return excess, calm, outside


def judge_axes(compensated: np.ndarray, thresholds: np.ndarray, nominal: np.ndarray,
               release_ratio: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Judge wrenches (k, 6) against per-axis thresholds (k, 6) at once, as :func:`judge` does.

    The same operations as :func:`judge`'s axes on each row, so the same numbers bit for
    bit (a NaN axis is passed over there: ``fmax`` from -inf here); the q̈-error set is
    the caller's, for the rows that ask for it (some magnitude beyond its nominal
    threshold, excess in (-margin, 0]).

    Parameters
    ----------
    compensated : numpy.ndarray
        (k, 6) N and N m.
    thresholds : numpy.ndarray
        (k, 6) or (6,) thresholds the check uses, N and N m.
    nominal : numpy.ndarray
        (6,) nominal thresholds, the unit of the excess, N and N m.
    release_ratio : float
        Release band as a fraction of ``thresholds``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        (k,) excess of the axes, (k,) inside the release band, (k, 6) the magnitudes
        |compensated|.

    """
    magnitude = np.abs(compensated)
    excess = np.fmax.reduce((magnitude - thresholds) / nominal, axis=1, initial=-math.inf)
    return excess, (magnitude / thresholds < release_ratio).all(axis=1), magnitude


@functools.lru_cache(maxsize=None)
def _vertex_indices(joints: int, free: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Index arrays of every choice of ``free`` joints and ``free + 1`` axes, for the minors.

    Returns the joints (k, free) and the axes (k, free + 1) of the k choices, and the axes
    of each cofactor's minor (k, free + 1, free): the chosen ones but the i-th.
    """
    pairs = [(chosen, axes) for chosen in itertools.combinations(range(joints), free)
             for axes in itertools.combinations(range(6), free + 1)]
    chosen = np.array([c for c, _ in pairs], dtype=int).reshape(len(pairs), free)
    axes = np.array([a for _, a in pairs], dtype=int)
    minor_axes = np.stack([np.delete(axes, i, axis=1) for i in range(free + 1)], axis=1)
    return chosen, axes, minor_axes


@functools.lru_cache(maxsize=None)
def _levels(joints: int) -> tuple:
    """
    Return the numbers of free joints :func:`error_directions` takes, and their rows.

    Returns ((free, flat indices into the (k, 6) directions of its cofactors), ...) and,
    last, (None, k); empty when there is none.
    """
    levels, count = [], 0
    for free in range(1, min(joints, 5) + 1):
        _, axes, _ = _vertex_indices(joints, free)
        if count + len(axes) > _MAX_DIRECTIONS:
            break
        rows = count + np.arange(len(axes))
        levels.append((free, (6 * rows[:, None] + axes).reshape(-1)))
        count += len(axes)
    return (*levels, (None, count)) if levels else ()


def _cofactors(scaled: np.ndarray, free: int) -> np.ndarray:
    """
    Return every direction orthogonal to ``free`` columns of ``scaled`` on ``free + 1`` axes.

    The generalized cross product: c_i = (-1)^i det(the columns without row i), whose
    product with each column is a determinant with a repeated column. Returns the
    components (k, free + 1), on the axes of :func:`_vertex_indices`.
    """
    chosen, _, minor_axes = _vertex_indices(scaled.shape[1], free)
    # (k, free + 1, free, free): each cofactor's minor.
    minors = scaled[minor_axes[..., None], chosen[:, None, None, :]]
    if free == 1:
        values = minors[:, :, 0, 0]
    elif free == 2:
        # Written out: numpy's batched determinant costs several times more on 2 x 2.
        values = minors[:, :, 0, 0] * minors[:, :, 1, 1] - minors[:, :, 0, 1] * minors[:, :, 1, 0]
    else:
        values = np.linalg.det(minors)
    values[:, 1::2] *= -1.0
    return values


# Most directions kept per prediction: all of them up to four joints (246), on larger arms
# those with up to two free joints (5 and 6 joints: 275, 390) or one (7 joints: 105).
_MAX_DIRECTIONS = 400


class ErrorModel:
    """
    What one prediction's q̈ error can put on the compensated wrench, in nominal units.

    The model: a wrench free of contact is r = B e + s, B the load's sensitivity to q̈,
    e = e_m + e_n the q̈ error (its motion part |e_m,j| <= m_j, its noise part of 1σ σ_j
    per joint, independent between the joints, bounded at 3σ in quadrature as the
    per-axis widening bounds it), and s what is left on each axis: at most the nominal
    threshold δ_k, plus what else the prediction can miss there. Kept in δ-normalised
    coordinates (r / δ, B / δ), where the thresholds are the unit box.

    Parameters
    ----------
    acceleration : numpy.ndarray
        (6, n) B signed, N and N m per rad/s².
    nominal : numpy.ndarray
        (6,) δ, N and N m.
    motion, noise : numpy.ndarray
        (n,) m and σ per joint, rad/s².

    Attributes
    ----------
    scaled : numpy.ndarray
        (6, n) B / δ.
    inverse : numpy.ndarray
        (n, 6) its pseudo-inverse: the least-squares q̈ error of a normalised wrench.
    motion, noise : numpy.ndarray
        As given.

    """

    __slots__ = ('scaled', 'inverse', 'motion', 'noise', '_directions')

    def __init__(self, acceleration: np.ndarray, nominal: np.ndarray, motion: np.ndarray,
                 noise: np.ndarray):
        self.scaled = acceleration / nominal[:, None]
        self.inverse = np.linalg.pinv(self.scaled)
        self.motion = motion
        self.noise = noise
        self._directions: Optional[ErrorDirections] = None

    def directions(self) -> 'ErrorDirections':
        """Return the set's :func:`error_directions`, evaluated when first asked for."""
        if self._directions is None:
            self._directions = error_directions(self.scaled, self.motion, self.noise)
        return self._directions


@dataclass(frozen=True)
class ErrorDirections:
    """
    The directions a prediction's q̈-error set is judged along, and its reach along each.

    In the δ-normalised coordinates of :class:`ErrorModel`.

    Attributes
    ----------
    directions : numpy.ndarray
        (k, 6) directions c in δ-normalised coordinates, Σ_k |c_k| = 1: c·(r / δ) is a
        wrench's component along each, in nominal thresholds.
    magnitudes : numpy.ndarray
        (k, 6) |c|, for what the prediction misses per axis.
    reach : numpy.ndarray
        (k,) how far the q̈ error can reach along each: Σ_j m_j |c·B_j / δ| +
        3 sqrt(Σ_j (c·B_j / δ)² σ_j²), in nominal thresholds.
    growth : numpy.ndarray
        (k,) Σ_j |c·B_j / δ|: the reach's growth per rad/s² added to every joint's bound.

    """

    directions: np.ndarray
    magnitudes: np.ndarray
    reach: np.ndarray
    growth: np.ndarray


def error_directions(scaled: np.ndarray, motion: np.ndarray, noise: np.ndarray
                     ) -> ErrorDirections:
    """
    Return the directions that judge a prediction's wrench against its q̈-error set.

    The least excess of a wrench over the set is a linear program's optimum for the
    motion's part of the bound (the noise's quadrature makes it a second-order cone
    program), and its dual's optimum lies at a vertex: a direction c orthogonal to the
    columns B_j of some p "free" joints (c·B_j = 0: their q̈ error cannot help along c)
    with at most p + 1 non-zero components, which makes c the generalized cross product of
    those columns on those p + 1 axes. p = 0 gives the axes (the per-axis test, left out
    here: the caller makes it); p = n, on a robot with fewer than six joints, the
    directions outside range(B), along which no q̈ error reaches at all. Every vertex is
    taken up to four joints (so the test is exact on the motion's part of the bound);
    beyond, the vertices with the fewest free joints, at most ``_MAX_DIRECTIONS`` of them.

    Parameters
    ----------
    scaled : numpy.ndarray
        (6, n) B / δ, per rad/s².
    motion, noise : numpy.ndarray
        (n,) m and σ per joint, rad/s².

    """
    joints = scaled.shape[1]
    levels = _levels(joints)
    if not levels:
        empty = np.zeros((0, 6))
        return ErrorDirections(empty, empty, np.zeros(0), np.zeros(0))
    directions = np.zeros((levels[-1][1], 6))
    flat = directions.reshape(-1)
    for free, places in levels[:-1]:
        flat[places] = _cofactors(scaled, free).reshape(-1)
    sizes = np.abs(directions).sum(axis=1)
    # A choice of joints dependent on those axes (a singular pose) gives no direction.
    directions = directions[sizes > 1e-9 * sizes.max()]
    directions /= np.abs(directions).sum(axis=1)[:, None]
    along = np.abs(directions @ scaled)
    spread = along * noise
    return ErrorDirections(
        directions=directions, magnitudes=np.abs(directions),
        reach=along @ motion + 3.0 * np.sqrt(np.einsum('ij,ij->i', spread, spread)),
        growth=along.sum(axis=1))


@dataclass(frozen=True)
class ErrorSet:
    """
    A wrench stamp's q̈-error set: a prediction's model, grown along the held path.

    Attributes
    ----------
    model : ErrorModel
        The prediction's.
    held : float
        rad/s² added to every joint's motion bound (J a at age a past the prediction).
    other : numpy.ndarray or None
        (6,) o, what the prediction can miss per axis besides B e, N and N m (the held
        path's drift of q̇ and q); None: nothing.

    """

    model: ErrorModel
    held: float = 0.0
    other: Optional[np.ndarray] = None


def set_excess(compensated: np.ndarray, nominal: np.ndarray, error_set: ErrorSet) -> float:
    """
    Return a lower bound on the excess of a wrench over its q̈-error set, in nominal units.

    The excess is the least x for which r = B e + s with e within its bounds and
    |s_k| <= δ_k (1 + x) + o_k (:class:`ErrorDirections`): positive, r is no contact-free
    wrench; the per-axis test, max_k (|r_k| - δ_k - w_k) / δ_k, is this with the set
    replaced by its box hull. For any direction c, c·r is at most what the set can put
    along c, so

        x >= (c·r - Σ_j m_j |c·B_j| - 3 sqrt(Σ_j (c·B_j)² σ_j²) - Σ_k |c_k| o_k)
             / Σ_k |c_k| δ_k - 1

    whatever c is (a unit axis gives the per-axis excess): the bound is sound for any
    choice of directions, and with the axes the largest over the dual's vertices
    (:func:`error_directions`; all of them up to four joints) is the least x itself, but
    for the noise's quadrature.
    First, as cheap as two products: r is inside the set (x <= 0, no direction can show
    more) when what its least-squares q̈ error, clipped to the motion's bounds, leaves
    lies within the nominal box; the directions are evaluated only otherwise.

    Parameters
    ----------
    compensated : numpy.ndarray
        (6,) r, N and N m.
    nominal : numpy.ndarray
        (6,) δ, N and N m.
    error_set : ErrorSet
        The set, from the same prediction as r.

    Returns
    -------
    float
        The bound; -inf where r is inside the set or no direction is known.

    """
    model, held, other = error_set.model, error_set.held, error_set.other
    ratio = compensated / nominal
    reach = model.motion + held
    explained = np.clip(model.inverse @ ratio, -reach, reach)
    if (np.abs(ratio - model.scaled @ explained)
            <= (1.0 if other is None else 1.0 + other / nominal)).all():
        return -math.inf
    directions = model.directions()
    if not len(directions.reach):
        return -math.inf
    along = np.abs(directions.directions @ ratio) - directions.reach
    if held:
        along -= held * directions.growth
    if other is not None:
        along -= directions.magnitudes @ (other / nominal)
    return float(along.max()) - 1.0


def judge_many(compensated: np.ndarray, thresholds: np.ndarray, nominal: np.ndarray,
               release_ratio: float) -> Tuple[list, list]:
    """
    Judge wrenches (k, 6) against per-axis thresholds (k, 6) at once, as :func:`judge`.

    Returns
    -------
    (list of float, list of bool)
        Per wrench, the excess and whether it lies inside the release band.

    """
    if len(compensated) > 4:
        # Many (a node that lags settles them in runs): numpy's calls cost less.
        excess, calm, _ = judge_axes(compensated, thresholds, nominal, release_ratio)
        return excess.tolist(), calm.tolist()
    units = nominal.tolist()
    # A few wrenches per joint state: the loop costs less than numpy's reductions on them.
    judged = [_judged(values, limits, units, release_ratio)
              for values, limits in zip(compensated.tolist(), thresholds.tolist())]
    return [excess for excess, _, _ in judged], [calm for _, calm, _ in judged]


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
