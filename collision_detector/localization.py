"""
Contact-point localization from the compensated wrench: M = P × F.

One frame (F, M) fixes only the line of action of the external force: every P on
{(F × M) / |F|² + s F} explains it. The point needs more frames whose lines differ. Two
methods are offered:

* :class:`ProjectionLocalizer`, the seed's method: two frames' lines in the sensor frame,
  projected on the coordinate plane where they cross at the largest angle, intersected,
  mapped back onto both lines, averaged, refined by the error factor ζ.
* :class:`LeastSquaresLocalizer` (default): min over p of Σ_k |M_k − P_k × F_k|² (the seed's
  ζ summed over every frame of the collision), solved in each link's own frame: a contact on
  a moving link stays fixed in that link, not in the sensor frame, so the motion of the robot
  helps fix the point instead of blurring it. The link whose solution fits best and lies
  nearest its skeleton wins. Where the frames leave the point undetermined along the line
  (a steady push on a still robot), the estimate is the point of the line nearest the link's
  kinematic skeleton, marked as poorly conditioned.
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple

import numpy as np

from .model.geometry import skew


@dataclass(frozen=True)
class LocalizationConfig:
    """
    Settings of the localizers.

    Attributes
    ----------
    method : str
        ``'least_squares'`` or ``'projection'``.
    moment_noise : float
        N m; floor of the moment residual per frame (sensor noise and compensation error),
        used to judge whether the point is determined along the line of action.
    max_line_uncertainty : float
        m; largest standard error along the line of action for a well-conditioned estimate.
    correlation_time : float
        s; compensation errors (q̈ estimates) stay correlated this long, so frames closer
        than this do not count as independent evidence.
    link_margin : float
        m; how far from its surface (its skeleton, radius unknown) a link's solution may
        lie and still count as on it.
    residual_tolerance : float
        Links whose RMS residual is within this factor of the best are ties, settled by
        the distance to the skeleton.
    max_frames : int
        Frames kept by the projection method (bounded memory).
    estimate_period : float
        s of sample stamps between two estimates during a contact; early in it also at
        every doubling of its frames (the first at once), where each estimate still moves
        much. Frames are accumulated every sample; solving them costs far more than adding
        one (some 0.3-0.5 ms against a few µs), and a point fixed to its link moves with the
        link's pose, which is applied at every joint state, so 50 estimates per second bound
        the cost at any sensor rate (2-3 % of a core); the seed's Table 2 figures are those
        of 100 per second.

    """

    method: str = 'least_squares'
    moment_noise: float = 0.01
    max_line_uncertainty: float = 0.005
    correlation_time: float = 0.02
    link_margin: float = 0.1
    residual_tolerance: float = 1.5
    max_frames: int = 4000
    estimate_period: float = 0.02


@dataclass(frozen=True)
class ContactEstimate:
    """
    Estimated contact.

    Attributes
    ----------
    point : numpy.ndarray
        (3,) contact point in the sensor frame, m, at the pose of the latest frame used.
    link_point : numpy.ndarray
        (3,) the same point in its link's frame, m: fixed to the link, so it can be placed
        at any later pose.
    force : numpy.ndarray
        (3,) latest external force in the sensor frame, N.
    link : int
        0 for the base part, i for link i.
    residual : float
        N m; RMS over the frames used of |M - P × F| (the seed's |ζ|).
    conditioning : float
        In [0, 1]; ratio of the smallest to the largest singular value of the stacked
        frames' equations (0: one line of action, the point is not fixed along it).
    well_conditioned : bool
        The frames fix the point (else: nearest the skeleton on the line of action).
    distance_to_link : float
        m; from the point to its link's skeleton.
    frames : int
        Frames used.

    """

    point: np.ndarray
    link_point: np.ndarray
    force: np.ndarray
    link: int
    residual: float
    conditioning: float
    well_conditioned: bool
    distance_to_link: float
    frames: int


_DIAGONAL = np.arange(3)
# ε_ijk: (a × b)_i = ε_ijk a_j b_k, for cross products of stacked vectors.
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[[0, 1, 2], [1, 2, 0], [2, 0, 1]] = 1.0
_LEVI_CIVITA[[0, 1, 2], [2, 0, 1], [1, 2, 0]] = -1.0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Give a × b of two 3-vectors, or row by row of (k, 3) arrays (one 3-vector broadcast).

    :func:`numpy.cross`'s arithmetic (the same products and differences, so the same
    bits) without its axis handling, which costs some 20 times the arithmetic on one
    3-vector.
    """
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _norms(vectors: np.ndarray) -> np.ndarray:
    """
    Give the lengths of (k, 3) rows.

    :func:`numpy.linalg.norm` along the rows, summed in its order (so the same bits),
    column by column: a reduction along rows of three costs several times as much.
    """
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    return np.sqrt((x * x + y * y) + z * z)


def line_of_action(force: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """Point of the line of action nearest the origin: (F × M) / |F|², m."""
    return _cross(force, moment) / float(force @ force)


def _segments(polylines: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Split polylines (..., k, 3) into segment starts and spans (..., k - 1, 3)."""
    return polylines[..., :-1, :], polylines[..., 1:, :] - polylines[..., :-1, :]


def _pick(candidates: np.ndarray, distances: np.ndarray
          ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pick per polyline the candidate (..., k - 1, 3) of least distance (..., k - 1)."""
    best = distances.argmin(axis=-1)
    return (np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :],
            np.take_along_axis(distances, best[..., None], axis=-1)[..., 0], best)


def surface_entry(points: np.ndarray, upstream: np.ndarray, polylines: np.ndarray,
                  radii: np.ndarray) -> np.ndarray:
    """
    Move points on lines of action to where the lines enter tubes around polylines.

    A link is modelled as a tube of radius r around the skeleton segment nearest the point;
    the force pushes into the surface, so the contact is where its line, followed
    ``upstream`` (against the force) from the point nearest the skeleton, leaves the tube:
    the positive root s of |w0 + s w1| = r, with w0, w1 the parts of the offset and of the
    direction across the segment. Points whose line misses the tube, or with r = 0, stay.

    Parameters
    ----------
    points : numpy.ndarray
        (..., 3) points on the lines nearest the polylines, m.
    upstream : numpy.ndarray
        (..., 3) unit directions against the forces.
    polylines : numpy.ndarray
        (..., k, 3) skeletons, m.
    radii : numpy.ndarray
        (...,) tube radii, m.

    """
    starts, spans = _segments(polylines)
    _, _, nearest = _nearest_on_segments(polylines, points)
    start = np.take_along_axis(starts, nearest[..., None, None], axis=-2)[..., 0, :]
    span = np.take_along_axis(spans, nearest[..., None, None], axis=-2)[..., 0, :]
    norm = np.linalg.norm(span, axis=-1, keepdims=True)
    axis = np.where(norm > 1e-9, span / np.maximum(norm, 1e-9), 0.0)

    def across(vector):
        return vector - np.einsum('...i,...i->...', vector, axis)[..., None] * axis

    w0, w1 = across(points - start), across(upstream)
    a = np.einsum('...i,...i->...', w1, w1)
    b = np.einsum('...i,...i->...', w0, w1)
    c = np.einsum('...i,...i->...', w0, w0) - radii * radii
    root = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / np.maximum(a, 1e-18)
    move = (radii > 0.0) & (c < 0.0) & (a > 1e-12)
    return points + np.where(move, root, 0.0)[..., None] * upstream


def _nearest_on_segments(polylines: np.ndarray, points: np.ndarray
                         ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest point, its distance (m) and the index of the nearest segment, per polyline."""
    starts, spans = _segments(polylines)
    length2 = np.einsum('...i,...i->...', spans, spans)
    along = np.einsum('...i,...i->...', points[..., None, :] - starts, spans)
    u = (along / np.maximum(length2, 1e-18)).clip(0.0, 1.0)
    candidates = starts + u[..., None] * spans
    return _pick(candidates, np.linalg.norm(points[..., None, :] - candidates, axis=-1))


def nearest_on_polylines(polylines: np.ndarray, points: np.ndarray
                         ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Find the points of polylines (..., k, 3) nearest points (..., 3), and the distances, m.

    Vectorized over the leading axes (one polyline per link): the localizer asks this of
    every link at every estimate.
    """
    nearest, distances, _ = _nearest_on_segments(polylines, points)
    return nearest, distances


def lines_nearest_polylines(origins: np.ndarray, directions: np.ndarray,
                            polylines: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Find the points of lines origin + s direction (..., 3) nearest polylines (..., k, 3).

    Returns the points on the lines and their distances to the polylines, m. The distance²
    from a segment point a + u (b - a) to a line is |across (a + u (b - a) - origin)|², with
    ``across`` the projection perpendicular to the line: a quadratic in u, minimised on
    [0, 1].
    """
    directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    starts, spans = _segments(polylines)

    def across(vectors):
        return vectors - np.einsum('...si,...i->...s', vectors, directions)[..., None] \
            * directions[..., None, :]

    offset, span = across(starts - origins[..., None, :]), across(spans)
    span2 = np.einsum('...i,...i->...', span, span)
    u = (-np.einsum('...i,...i->...', offset, span) / np.maximum(span2, 1e-18)).clip(0.0, 1.0)
    on_segment = starts + u[..., None] * spans
    along = np.einsum('...si,...i->...s', on_segment - origins[..., None, :], directions)
    on_line = origins[..., None, :] + along[..., None] * directions[..., None, :]
    nearest, distances, _ = _pick(on_line, np.linalg.norm(on_segment - on_line, axis=-1))
    return nearest, distances


def _stack(polylines: Sequence[np.ndarray]) -> np.ndarray:
    """Stack polylines into one (links, k, 3) array, repeating end points to equal k."""
    k = max(len(p) for p in polylines)
    return np.array([np.vstack([p] + [p[-1:]] * (k - len(p))) for p in polylines])


def _to_sensor(sensor_M_link: np.ndarray, point: np.ndarray) -> np.ndarray:
    return sensor_M_link[:3, :3] @ point + sensor_M_link[:3, 3]


def nearest_link(stacked: np.ndarray, sensor_M_links: np.ndarray,
                 point: np.ndarray) -> Tuple[int, float]:
    """
    Link whose skeleton lies nearest a sensor-frame point, and the distance, m.

    ``stacked`` holds the skeletons in their links' frames as :func:`_stack` stacks them
    (links, k, 3).
    """
    placed = np.einsum('kij,ksj->ksi', sensor_M_links[:, :3, :3], stacked) \
        + sensor_M_links[:, None, :3, 3]
    _, distances = nearest_on_polylines(placed, np.broadcast_to(point, (len(stacked), 3)))
    link = int(np.argmin(distances))
    return link, float(distances[link])


class LeastSquaresLocalizer:
    """
    Least-squares contact point in each link's frame over the frames of one collision.

    For link i at pose (R_k, t_k) in frame k, the contact p (link frame) satisfies
    (R_k p + t_k) × F_k = M_k, i.e. A_k p = b_k with A_k = -[F_k]× R_k and
    b_k = M_k - t_k × F_k. The normal equations Σ A_kᵀA_k and Σ A_kᵀb_k (and Σ|b_k|² for the
    residual) are accumulated per link, so memory and cost per frame stay constant however
    long the collision lasts.

    Parameters
    ----------
    skeletons : sequence of numpy.ndarray
        Per link (0 = base), its skeleton polyline (k, 3) in its own frame, m.
    config : LocalizationConfig
        Tolerances.
    radii : sequence of float, optional
        Per link, its approximate radius around the skeleton, m (0: unknown): a poorly
        conditioned point is placed where the line of action enters that tube.

    """

    def __init__(self, skeletons: Sequence[np.ndarray], config: LocalizationConfig,
                 radii: Optional[Sequence[float]] = None):
        self.skeletons = tuple(np.asarray(s, dtype=float) for s in skeletons)
        self._skeletons = _stack(self.skeletons)
        self._radii = np.zeros(len(self.skeletons)) if radii is None else np.asarray(
            radii, dtype=float)
        self.config = config
        self.reset()

    def reset(self):
        """Forget every frame (a new collision begins)."""
        links = len(self.skeletons)
        self._normal = np.zeros((links, 3, 3))
        self._rhs = np.zeros((links, 3))
        self._b2 = np.zeros(links)
        self._frames = 0
        self._first_stamp = math.nan
        self._duration = 0.0
        self._last: Optional[Tuple[np.ndarray, np.ndarray]] = None
        self._buffer = np.empty((self.BUFFER, 6))
        self._buffered = 0
        self._starts: list = []
        self._poses: list = []

    # Frames buffered before they are folded into the normal equations (bounded memory).
    BUFFER = 256

    def add(self, stamp: float, wrench: np.ndarray, sensor_M_links: np.ndarray):
        """
        Add one frame: stamp (s), compensated (6,) wrench, (links, 4, 4) link poses.

        Only buffered here; frames are folded into the normal equations together (at the
        next estimate, or when the buffer is full), those sharing one poses array (the
        samples between two joint states) as one group.
        """
        if math.isnan(self._first_stamp):
            self._first_stamp = stamp
        self._duration = stamp - self._first_stamp
        if self._buffered == self.BUFFER:
            self._fold()
        if not self._poses or sensor_M_links is not self._poses[-1]:
            self._starts.append(self._buffered)
            self._poses.append(sensor_M_links)
        row = self._buffer[self._buffered]
        row[:] = wrench
        self._buffered += 1
        self._frames += 1
        self._last = (row.copy(), sensor_M_links)

    def _fold(self):
        """
        Fold the buffered frames into the per-link normal equations.

        For frames k sharing the link poses (R, t): Σ A_kᵀA_k = Rᵀ G R, Σ A_kᵀb_k =
        Rᵀ (C - G t) and Σ |b_k|² = S - 2 t·C + tᵀ G t, with G = Σ (|F_k|² I - F_k F_kᵀ),
        C = Σ F_k × M_k and S = Σ |M_k|² (since F × (t × F) = G t, M·(t × F) = t·(F × M)
        and |t × F|² = tᵀ (|F|² I - F Fᵀ) t): per frame only those sums, per group and link
        the products with the poses.
        """
        count = self._buffered
        if count == 0:
            return
        wrenches = self._buffer[:count]
        force, moment = wrenches[:, :3], wrenches[:, 3:]
        starts = np.array(self._starts)
        gram = -force[:, :, None] * force[:, None, :]
        gram[:, _DIAGONAL, _DIAGONAL] += np.einsum('ki,ki->k', force, force)[:, None]
        gram = np.add.reduceat(gram, starts, axis=0)
        cross = np.add.reduceat(np.einsum('ijk,mj,mk->mi', _LEVI_CIVITA, force, moment),
                                starts, axis=0)
        squares = np.add.reduceat(np.einsum('ki,ki->k', moment, moment), starts)
        poses = np.array(self._poses)
        rotations, translations = poses[..., :3, :3], poses[..., :3, 3]
        gram_t = np.einsum('gij,glj->gli', gram, translations)
        self._normal += (rotations.transpose(0, 1, 3, 2) @ (gram[:, None] @ rotations)).sum(0)
        self._rhs += np.einsum('glji,glj->li', rotations, cross[:, None, :] - gram_t)
        self._b2 += (squares[:, None] - 2.0 * np.einsum('gli,gi->gl', translations, cross)
                     + np.einsum('gli,gli->gl', translations, gram_t)).sum(0)
        self._buffered = 0
        self._starts.clear()
        self._poses.clear()

    def estimate(self) -> Optional[ContactEstimate]:
        """Estimate the contact from the frames so far (None before a frame with a force)."""
        if self._last is None:
            return None
        wrench, poses = self._last
        force = wrench[:3]
        if float(force @ force) < 1e-12:
            return None
        self._fold()
        config = self.config
        values, vectors = np.linalg.eigh(self._normal)
        frames = self._frames
        # Per link, solve in the two well-determined directions (eigenvectors 1, 2); the
        # weakest (0) is judged by its standard error: noise / sqrt(information), with the
        # information of correlated frames counted once per correlation time.
        coords = np.einsum('kji,kj->ki', vectors, self._rhs)
        partial = np.einsum('kij,kj->ki', vectors[:, :, 1:], coords[:, 1:] / values[:, 1:])
        usable = values[:, 0] > 1e-12 * values[:, 2]
        weak = np.where(usable, coords[:, 0] / np.where(usable, values[:, 0], 1.0), 0.0)
        full = partial + vectors[:, :, 0] * weak[:, None]
        independent = min(frames, 1.0 + self._duration / config.correlation_time)
        noise = np.maximum(self._rms(full), config.moment_noise)
        line_sigma = noise / np.sqrt(np.maximum(values[:, 0] / frames * independent, 1e-30))
        determined = line_sigma <= config.max_line_uncertainty
        on_line, line_distance = lines_nearest_polylines(partial, vectors[:, :, 0],
                                                         self._skeletons)
        if (self._radii > 0.0).any():
            # Against the latest force, in each link's frame.
            upstream = -np.einsum('kji,j->ki', poses[:, :3, :3], force) / np.linalg.norm(force)
            on_line = surface_entry(on_line, upstream, self._skeletons, self._radii)
            _, line_distance = nearest_on_polylines(self._skeletons, on_line)
        _, full_distance = nearest_on_polylines(self._skeletons, full)
        points = np.where(determined[:, None], full, on_line)
        distances = np.where(determined, full_distance, line_distance)
        rms = self._rms(points)
        conditioning = np.sqrt(np.maximum(values[:, 0], 0.0) / np.maximum(values[:, 2], 1e-300))

        link = self._choose(rms, distances)
        point = points[link]
        return ContactEstimate(point=_to_sensor(poses[link], point), link_point=point,
                               force=force.copy(), link=link, residual=float(rms[link]),
                               conditioning=float(conditioning[link]),
                               well_conditioned=bool(determined[link]),
                               distance_to_link=float(distances[link]), frames=frames)

    def _choose(self, rms: np.ndarray, distances: np.ndarray) -> int:
        """
        Pick the link: best fit, then the point nearest that link's surface.

        Links whose fit is as good as the best are ties (links that did not move relative
        to each other explain the frames equally, and a point on a joint's axis is still
        in both links' frames). Among them the one whose point lies nearest its surface
        wins: its distance to the skeleton nearest the link's radius (radius 0, unknown:
        nearest the skeleton), preferring those within ``link_margin`` of it.
        """
        config = self.config
        tied = rms <= rms.min() * config.residual_tolerance + 0.1 * config.moment_noise
        off_surface = np.abs(distances - self._radii)
        near = tied & (off_surface <= config.link_margin)
        pool = (near if near.any() else tied).nonzero()[0]
        return int(pool[np.argmin(off_surface[pool])])

    def _rms(self, points: np.ndarray) -> np.ndarray:
        """RMS over the frames of |M - P × F| for one point per link (links, 3), N m."""
        ssr = (self._b2 - 2.0 * np.einsum('ki,ki->k', points, self._rhs)
               + np.einsum('ki,kij,kj->k', points, self._normal, points))
        return np.sqrt(np.maximum(ssr, 0.0) / self._frames)


class ProjectionLocalizer:
    """
    The seed's two-frame optimal-plane method, on the frames of one collision.

    Of the frames seen, the one whose line of action crosses the latest frame's at the
    largest angle is paired with it (the seed leaves the choice of the two frames open; this
    pair carries the most information). Lines live in the sensor frame, as in the seed: a
    contact on a moving link is assumed still during the collision.
    """

    def __init__(self, skeletons: Sequence[np.ndarray], config: LocalizationConfig):
        self.skeletons = tuple(np.asarray(s, dtype=float) for s in skeletons)
        self._skeletons = _stack(self.skeletons)
        self.config = config
        self.reset()

    def reset(self):
        """Forget every frame."""
        self._wrenches = np.empty((self.config.max_frames, 6))
        self._count = 0
        self._poses = None

    def add(self, stamp: float, wrench: np.ndarray, sensor_M_links: np.ndarray):
        """Add one frame: stamp (s), compensated (6,) wrench, (links, 4, 4) link poses."""
        if self._count < self.config.max_frames:
            self._wrenches[self._count] = wrench
            self._count += 1
        else:
            self._wrenches[-1] = wrench
        self._poses = sensor_M_links

    def estimate(self) -> Optional[ContactEstimate]:
        """Estimate the contact (None until two frames with distinct lines exist)."""
        if self._count < 2:
            return None
        wrenches = self._wrenches[:self._count]
        latest = wrenches[-1]
        forces = wrenches[:, :3]
        norms = _norms(forces)
        if norms[-1] < 1e-9:
            return None
        unit = forces / np.maximum(norms, 1e-12)[:, None]
        sines = _norms(_cross(unit, unit[-1]))
        # Weak frames (the rise of a push) have directions made of noise: leave them out.
        sines[norms < 0.5 * norms[-1]] = 0.0
        first = int(np.argmax(sines))
        if sines[first] < 1e-9:
            return None
        point, zeta = seed_projection(wrenches[first], latest)
        link, distance = nearest_link(self._skeletons, self._poses, point)
        pose = self._poses[link]
        conditioning, well_conditioned = self._judge(wrenches[first], latest, zeta)
        return ContactEstimate(point=point, link_point=pose[:3, :3].T @ (point - pose[:3, 3]),
                               force=latest[:3].copy(), link=link, residual=zeta,
                               conditioning=conditioning, well_conditioned=well_conditioned,
                               distance_to_link=distance, frames=2)

    def _judge(self, wrench_1: np.ndarray, wrench_2: np.ndarray, zeta: float
               ) -> Tuple[float, bool]:
        """
        Conditioning of the two frames' equations and whether they fix the point.

        As the least-squares method judges its frames: the equations P × F_k = M_k stacked
        have the normal matrix N = Σ [F_k]×ᵀ [F_k]×; the point is fixed along the weakest
        direction to noise / sqrt(λ_min(N)), the noise being the larger of the frames' own
        residual ζ (lines that do not meet: the contact moved, or the model is off) and the
        moment noise floor. Well conditioned when that is within ``max_line_uncertainty``.
        """
        normal = sum(skew(f).T @ skew(f) for f in (wrench_1[:3], wrench_2[:3]))
        values = np.linalg.eigvalsh(normal)
        conditioning = math.sqrt(max(values[0], 0.0) / max(values[2], 1e-300))
        noise = max(zeta, self.config.moment_noise)
        line_sigma = noise / math.sqrt(max(values[0], 1e-30))
        return conditioning, line_sigma <= self.config.max_line_uncertainty


PLANES = {'XOY': (0, 1), 'XOZ': (0, 2), 'YOZ': (2, 1)}


def projected_angle(force_1: np.ndarray, force_2: np.ndarray, plane: str) -> float:
    """
    Compute the seed's θ for a plane: abs(atan(F_b1 / F_a1) - atan(F_b2 / F_a2)), rad.

    With (a, b) = (x, y), (x, z), (z, y) as the seed writes them. Folded to the acute angle
    between the projected lines ([0, π/2]): the seed's difference of arctangents can come
    out near π for nearly parallel lines, which would pick the worst plane.
    """
    a, b = PLANES[plane]
    angle = abs(math.atan2(force_1[b], force_1[a]) - math.atan2(force_2[b], force_2[a]))
    angle = math.fmod(angle, math.pi)
    return min(angle, math.pi - angle)


def seed_projection(wrench_1: np.ndarray, wrench_2: np.ndarray) -> Tuple[np.ndarray, float]:
    """
    Locate the contact from two frames by the seed's projection method.

    Returns
    -------
    point : numpy.ndarray
        (3,) m, sensor frame: of P1, P2 (the back-projections of the crossing of the
        projected lines onto both lines) and their midpoint, the one with the least
        |ζ| summed over both frames.
    zeta : float
        N m; that least |ζ|, as the RMS over the two frames.

    """
    f1, m1, f2, m2 = wrench_1[:3], wrench_1[3:], wrench_2[:3], wrench_2[3:]
    plane = max(PLANES, key=lambda name: projected_angle(f1, f2, name))
    a, b = PLANES[plane]
    o1, o2 = line_of_action(f1, m1), line_of_action(f2, m2)
    # Crossing of o1 + s1 f1 and o2 + s2 f2 in the (a, b) coordinates.
    matrix = np.array([[f1[a], -f2[a]], [f1[b], -f2[b]]])
    s1, s2 = np.linalg.solve(matrix, [o2[a] - o1[a], o2[b] - o1[b]])
    p1, p2 = o1 + s1 * f1, o2 + s2 * f2
    candidates = (p1, p2, 0.5 * (p1 + p2))

    def zeta(point):
        # ζ = P × F - M for each frame (the seed's ζ_Mx, ζ_My, ζ_Mz).
        return math.sqrt(sum(float(np.sum((_cross(point, f) - m) ** 2))
                             for f, m in ((f1, m1), (f2, m2))) / 2.0)

    zetas = [zeta(point) for point in candidates]
    best = zetas.index(min(zetas))  # the first of equal ones, as min(key=) picks
    return candidates[best], zetas[best]
