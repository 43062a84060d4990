"""
Geometry tests of collision_detector.localization.

Oracles: the relation M = P × F itself, brute-force sampling of polylines and lines, and
the seed's projection method (optimal plane by its θ formulas, crossing of the projected
lines, back-projection, midpoint, error factor ζ) transcribed here from the paper.
"""

import math

from collision_detector.localization import _cross
from collision_detector.localization import _norms
from collision_detector.localization import LeastSquaresLocalizer
from collision_detector.localization import line_of_action
from collision_detector.localization import lines_nearest_polylines
from collision_detector.localization import LocalizationConfig
from collision_detector.localization import nearest_on_polylines
from collision_detector.localization import projected_angle
from collision_detector.localization import ProjectionLocalizer
from collision_detector.localization import seed_projection
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
import numpy as np
import pytest

SEED_PLANES = {'XOY': (0, 1), 'XOZ': (0, 2), 'YOZ': (2, 1)}  # (denominator, numerator)


def _unit(vector):
    return vector / np.linalg.norm(vector)


def _transform(pose, point):
    return pose[:3, :3] @ point + pose[:3, 3]


def _inverse_transform(pose, point):
    return pose[:3, :3].T @ (point - pose[:3, 3])


# ---------------------------------------------------------------------------------------
# Line of action and polylines.

def test_line_of_action_is_nearest_point_and_explains_the_moment():
    rng = np.random.default_rng(1)
    for _ in range(200):
        force = rng.normal(0.0, 50.0, 3)
        point = rng.uniform(-0.6, 0.6, 3)
        moment = np.cross(point, force)
        foot = line_of_action(force, moment)
        np.testing.assert_allclose(np.cross(foot, force), moment, atol=1e-10)
        assert abs(foot @ force) < 1e-10 * np.linalg.norm(force)
        # Foot of the perpendicular from the origin onto the line through point along force.
        expected = point - (point @ force) / (force @ force) * force
        np.testing.assert_allclose(foot, expected, atol=1e-12)
        # Any other point of the line is farther from the origin.
        for s in (-0.1, 0.01, 0.3):
            assert np.linalg.norm(foot) <= np.linalg.norm(foot + s * _unit(force)) + 1e-15


def _segment_samples(polyline, count=20001):
    u = np.linspace(0.0, 1.0, count)[:, None]
    return np.vstack([a + u * (b - a) for a, b in zip(polyline[:-1], polyline[1:])])


def _on_polyline(polyline, point, tolerance=1e-9):
    for a, b in zip(polyline[:-1], polyline[1:]):
        segment = b - a
        if np.linalg.norm(np.cross(point - a, segment)) <= tolerance * max(
                1.0, np.linalg.norm(segment)):
            u = (point - a) @ segment / max(segment @ segment, 1e-30)
            if -1e-9 <= u <= 1.0 + 1e-9:
                return True
        if np.linalg.norm(point - a) <= tolerance:
            return True
    return False


def test_nearest_on_polyline_against_brute_force():
    rng = np.random.default_rng(2)
    for trial in range(60):
        polyline = rng.uniform(-0.4, 0.4, (rng.integers(2, 5), 3))
        if trial % 10 == 0:
            polyline = np.vstack([polyline[:1], polyline])  # a zero-length segment
        point = rng.uniform(-0.8, 0.8, 3)
        samples = _segment_samples(polyline)
        distances = np.linalg.norm(samples - point, axis=1)
        nearest, distance = nearest_on_polylines(polyline, point)
        assert distance == pytest.approx(distances.min(), abs=1e-6)
        assert distance == pytest.approx(np.linalg.norm(nearest - point), abs=1e-12)
        assert _on_polyline(polyline, nearest)
        assert np.linalg.norm(nearest - samples[np.argmin(distances)]) < 1e-3


def test_line_nearest_polyline_against_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(60):
        polyline = rng.uniform(-0.4, 0.4, (rng.integers(2, 5), 3))
        origin = rng.uniform(-0.5, 0.5, 3)
        direction = rng.normal(size=3) * rng.uniform(0.1, 100.0)
        unit = _unit(direction)
        samples = _segment_samples(polyline)
        # Distance of every polyline sample to the line.
        offsets = samples - origin
        across = offsets - np.outer(offsets @ unit, unit)
        distances = np.linalg.norm(across, axis=1)
        point, distance = lines_nearest_polylines(origin, direction, polyline)
        assert distance == pytest.approx(distances.min(), abs=1e-6)
        # The point lies on the line, and the polyline is that far from it.
        assert np.linalg.norm(np.cross(point - origin, unit)) < 1e-9
        assert nearest_on_polylines(polyline, point)[1] == pytest.approx(distance, abs=1e-6)
        best = samples[np.argmin(distances)]
        foot = origin + ((best - origin) @ unit) * unit
        assert np.linalg.norm(point - foot) < 1e-3


# ---------------------------------------------------------------------------------------
# The seed's projection method.

def _seed_theta(force_1, force_2):
    """Return the seed's θ_XOY, θ_XOZ, θ_YOZ, as the paper writes them (no folding)."""
    f1x, f1y, f1z = force_1
    f2x, f2y, f2z = force_2
    return {'XOY': abs(math.atan(f1y / f1x) - math.atan(f2y / f2x)),
            'XOZ': abs(math.atan(f1z / f1x) - math.atan(f2z / f2x)),
            'YOZ': abs(math.atan(f1y / f1z) - math.atan(f2y / f2z))}


def _seed_zeta(point, force, moment):
    """Return the seed's error factor (ζ_Mx, ζ_My, ζ_Mz) at a point."""
    x, y, z = point
    fx, fy, fz = force
    return np.array([fz * y - fy * z - moment[0],
                     fx * z - fz * x - moment[1],
                     fy * x - fx * y - moment[2]])


def _base_point(force, moment):
    """Return the point of the line where its coordinate along F's largest axis is 0."""
    k = int(np.argmax(np.abs(force)))
    # [F]x P = -M together with P_k = 0 (consistent when M is perpendicular to F).
    skew = np.array([[0.0, -force[2], force[1]], [force[2], 0.0, -force[0]],
                     [-force[1], force[0], 0.0]])
    system = np.vstack([skew, np.eye(3)[k]])
    point, *_ = np.linalg.lstsq(system, np.append(-moment, 0.0), rcond=None)
    return point


def _seed_candidates(frame_1, frame_2, plane):
    """Return P1, P2 and their midpoint by the seed's construction in ``plane``."""
    (f1, m1), (f2, m2) = frame_1, frame_2
    a, b = SEED_PLANES[plane]
    b1, b2 = _base_point(f1, m1), _base_point(f2, m2)
    # Projected lines b_i + s_i f_i in (a, b); Cramer's rule for their crossing.
    det = f1[a] * (-f2[b]) - (-f2[a]) * f1[b]
    ra, rb = b2[a] - b1[a], b2[b] - b1[b]
    s1 = (ra * (-f2[b]) - (-f2[a]) * rb) / det
    s2 = (f1[a] * rb - f1[b] * ra) / det
    p1, p2 = b1 + s1 * f1, b2 + s2 * f2
    return p1, p2, 0.5 * (p1 + p2)


def _zeta_norm(point, frames):
    return math.sqrt(sum(float(_seed_zeta(point, f, m) @ _seed_zeta(point, f, m))
                         for f, m in frames))


def _forces_for_plane(rng, plane, margin=0.05):
    """Draw two 100 N forces for which the seed's θ picks ``plane`` unambiguously."""
    while True:
        f1, f2 = (100.0 * _unit(rng.normal(size=3)) for _ in range(2))
        theta = _seed_theta(f1, f2)
        others = [value for name, value in theta.items() if name != plane]
        if (theta[plane] > max(others) + margin
                and max(theta.values()) < math.pi / 2 - margin):
            return f1, f2


def _perpendicular(moment, force):
    return moment - (moment @ force) / (force @ force) * force


@pytest.mark.parametrize('plane', ['XOY', 'XOZ', 'YOZ'])
def test_seed_projection_exact_data_returns_the_point(plane):
    rng = np.random.default_rng({'XOY': 4, 'XOZ': 5, 'YOZ': 6}[plane])
    for _ in range(20):
        point = rng.uniform(-0.6, 0.6, 3)
        f1, f2 = _forces_for_plane(rng, plane)
        w1 = np.concatenate((f1, np.cross(point, f1)))
        w2 = np.concatenate((f2, np.cross(point, f2)))
        estimate, zeta = seed_projection(w1, w2)
        np.testing.assert_allclose(estimate, point, atol=1e-9)
        assert zeta < 1e-9
        # Each plane's construction also gives it; the seed's θ says which plane is used.
        for candidate in _seed_candidates((f1, w1[3:]), (f2, w2[3:]), plane):
            np.testing.assert_allclose(candidate, point, atol=1e-9)


@pytest.mark.parametrize('plane', ['XOY', 'XOZ', 'YOZ'])
def test_seed_projection_with_noise_uses_the_seed_plane_and_least_zeta(plane):
    rng = np.random.default_rng({'XOY': 7, 'XOZ': 8, 'YOZ': 9}[plane])
    discriminating = 0
    for _ in range(30):
        point = rng.uniform(-0.6, 0.6, 3)
        f1, f2 = _forces_for_plane(rng, plane)
        frames = []
        for force in (f1, f2):
            moment = np.cross(point, force) + rng.normal(0.0, 0.5, 3)
            # Noise across F only, so every form of the line of action agrees.
            frames.append((force, _perpendicular(moment, force)))
        w1, w2 = (np.concatenate(frame) for frame in frames)
        estimate, zeta = seed_projection(w1, w2)
        candidates = _seed_candidates(frames[0], frames[1], plane)
        zetas = [_zeta_norm(c, frames) for c in candidates]
        expected = candidates[int(np.argmin(zetas))]
        np.testing.assert_allclose(estimate, expected, atol=1e-9)
        assert _zeta_norm(estimate, frames) <= min(zetas) + 1e-12
        # The returned ζ is the RMS over the two frames of the seed's |ζ| at the point.
        assert zeta == pytest.approx(_zeta_norm(estimate, frames) / math.sqrt(2.0), rel=1e-9)
        # Other planes give other points: the result really tells the plane apart.
        other = [min(_seed_candidates(frames[0], frames[1], name),
                     key=lambda c: _zeta_norm(c, frames))
                 for name in SEED_PLANES if name != plane]
        if all(np.linalg.norm(o - expected) > 1e-6 for o in other):
            discriminating += 1
    assert discriminating >= 20


def test_projected_angle_folds_to_the_acute_angle_between_projected_lines():
    rng = np.random.default_rng(10)
    for _ in range(500):
        f1, f2 = rng.normal(size=3), rng.normal(size=3)
        seed = _seed_theta(f1, f2)
        for plane, (a, b) in SEED_PLANES.items():
            angle = projected_angle(f1, f2, plane)
            assert 0.0 <= angle <= math.pi / 2 + 1e-12
            u, v = np.array([f1[a], f1[b]]), np.array([f2[a], f2[b]])
            cosine = min(1.0, abs(u @ v) / (np.linalg.norm(u) * np.linalg.norm(v)))
            assert angle == pytest.approx(math.acos(cosine), abs=1e-9)
            # Lines, not arrows: reversing a force changes nothing.
            assert projected_angle(-f1, f2, plane) == pytest.approx(angle, abs=1e-9)
            assert projected_angle(f1, -f2, plane) == pytest.approx(angle, abs=1e-9)
            expected = seed[plane] if seed[plane] <= math.pi / 2 else math.pi - seed[plane]
            assert angle == pytest.approx(expected, abs=1e-9)


# ---------------------------------------------------------------------------------------
# Least squares over many frames, in the link frames.

def _robot(params):
    return RobotDynamics(description_from_params(params))


def _contact_in_link(rng, dynamics, link):
    """Return a point fixed in ``link``'s frame, within 3 cm of its skeleton."""
    skeleton = dynamics.skeletons[link]
    segment = rng.integers(len(skeleton) - 1)
    a, b = skeleton[segment], skeleton[segment + 1]
    on = a + rng.uniform(0.2, 0.8) * (b - a)
    return on + _unit(rng.normal(size=3)) * rng.uniform(0.005, 0.03)


def _moving_frames(rng, dynamics, link, count=120, period=0.005, noise=(0.0, 0.0)):
    """Return stamps, wrenches, poses and the true sensor-frame points of a push."""
    n = dynamics.n
    centre = rng.uniform(-1.0, 1.0, n)
    amplitude = rng.uniform(0.2, 0.5, n)
    omega = rng.uniform(2.0, 6.0, n)
    phase = rng.uniform(0.0, 2.0 * math.pi, n)
    contact = _contact_in_link(rng, dynamics, link)
    mean_direction = _unit(rng.normal(size=3))
    e1 = _unit(np.cross(mean_direction, rng.normal(size=3)))
    e2 = np.cross(mean_direction, e1)
    stamps, wrenches, poses, truths = [], [], [], []
    for k in range(count):
        t = 1.0 + k * period
        q = centre + amplitude * np.sin(omega * t + phase)
        pose = dynamics.sensor_M_links(q)
        point = _transform(pose[link], contact)
        direction = _unit(mean_direction + 0.4 * math.sin(9.0 * t) * e1
                          + 0.4 * math.cos(7.0 * t) * e2)
        force = 100.0 * direction
        moment = np.cross(point, force)
        wrench = np.concatenate((force + noise[0] * rng.standard_normal(3),
                                 moment + noise[1] * rng.standard_normal(3)))
        stamps.append(t)
        wrenches.append(wrench)
        poses.append(pose)
        truths.append(point)
    return stamps, wrenches, poses, truths


def _feed(localizer, stamps, wrenches, poses):
    for stamp, wrench, pose in zip(stamps, wrenches, poses):
        localizer.add(stamp, wrench, pose)
    return localizer.estimate()


ROBOT_LINKS = [('paper', link) for link in (1, 2, 3)] + \
    [('six_dof', link) for link in (1, 2, 3, 4, 5, 6)]


@pytest.mark.parametrize('robot,link', ROBOT_LINKS)
def test_least_squares_recovers_a_contact_fixed_in_a_moving_link(robot, link, paper_params,
                                                                 six_dof_params):
    dynamics = _robot(paper_params if robot == 'paper' else six_dof_params)
    rng = np.random.default_rng(100 + 10 * link + (robot == 'paper'))
    for _ in range(3):
        localizer = LeastSquaresLocalizer(dynamics.skeletons, LocalizationConfig())
        stamps, wrenches, poses, truths = _moving_frames(rng, dynamics, link)
        estimate = _feed(localizer, stamps, wrenches, poses)
        assert estimate.link == link
        np.testing.assert_allclose(estimate.point, truths[-1], atol=1e-9)
        assert estimate.well_conditioned
        assert estimate.frames == len(stamps)
        np.testing.assert_allclose(estimate.force, wrenches[-1][:3], atol=1e-12)


def _direct_residual(estimate, wrenches, poses):
    """RMS over the frames of |M - P × F|, P the estimate carried by its link."""
    local = _inverse_transform(poses[-1][estimate.link], estimate.point)
    squares = [np.sum((w[3:] - np.cross(_transform(pose[estimate.link], local), w[:3])) ** 2)
               for w, pose in zip(wrenches, poses)]
    return math.sqrt(np.mean(squares))


@pytest.mark.parametrize('robot,link', [('paper', 2), ('paper', 3), ('six_dof', 2),
                                        ('six_dof', 3), ('six_dof', 5)])
def test_least_squares_with_sensor_noise_is_within_a_millimetre(robot, link, paper_params,
                                                                six_dof_params):
    dynamics = _robot(paper_params if robot == 'paper' else six_dof_params)
    rng = np.random.default_rng(200 + link)
    for _ in range(3):
        localizer = LeastSquaresLocalizer(dynamics.skeletons, LocalizationConfig())
        stamps, wrenches, poses, truths = _moving_frames(rng, dynamics, link,
                                                         noise=(0.05, 0.002))
        estimate = _feed(localizer, stamps, wrenches, poses)
        assert estimate.link == link
        assert np.linalg.norm(estimate.point - truths[-1]) < 1e-3
        assert estimate.residual == pytest.approx(_direct_residual(estimate, wrenches, poses),
                                                  rel=1e-6)
        # The residual is the noise's size: σ_M and σ_F times the lever, per axis.
        assert 0.001 < estimate.residual < 0.2


def _distance_to_polyline(points, polyline):
    """Distances (m,) of points (m, 3) to a polyline, segment by segment in closed form."""
    best = np.full(len(points), math.inf)
    for a, b in zip(polyline[:-1], polyline[1:]):
        segment = b - a
        length2 = max(float(segment @ segment), 1e-30)
        u = np.clip((points - a) @ segment / length2, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - a - u[:, None] * segment, axis=1))
    return best


def _line_nearest_skeleton_brute(force, moment, skeleton_sensor):
    """Point of the line of action nearest a sensor-frame polyline, by dense sampling."""
    foot = line_of_action(force, moment)
    unit = _unit(force)
    s = np.linspace(-2.0, 2.0, 400001)  # 10 µm steps
    distances = _distance_to_polyline(foot + s[:, None] * unit, skeleton_sensor)
    i = int(np.argmin(distances))
    return foot + s[i] * unit, distances[i]


@pytest.mark.parametrize('robot', ['paper', 'six_dof'])
@pytest.mark.parametrize('noise', [(0.0, 0.0), (0.05, 0.002)])
def test_steady_push_on_still_robot_is_poorly_conditioned_on_line_nearest_skeleton(
        robot, noise, paper_params, six_dof_params):
    dynamics = _robot(paper_params if robot == 'paper' else six_dof_params)
    rng = np.random.default_rng(300 + int(noise[0] > 0))
    q = rng.uniform(-1.0, 1.0, dynamics.n)
    poses = dynamics.sensor_M_links(q)
    link = 2
    contact = _transform(poses[link], _contact_in_link(rng, dynamics, link))
    direction = _unit(rng.normal(size=3))
    localizer = LeastSquaresLocalizer(dynamics.skeletons, LocalizationConfig())
    wrenches = []
    for k in range(400):
        force = (100.0 + 5.0 * math.sin(0.05 * k)) * direction
        wrench = np.concatenate((force + noise[0] * rng.standard_normal(3),
                                 np.cross(contact, force) + noise[1] * rng.standard_normal(3)))
        wrenches.append(wrench)
        localizer.add(2.0 + 0.001 * k, wrench, poses)
    estimate = localizer.estimate()
    assert not estimate.well_conditioned
    assert estimate.conditioning < (1e-6 if noise[0] == 0.0 else 0.01)
    mean_force = np.mean([w[:3] for w in wrenches], axis=0)
    mean_moment = np.mean([w[3:] for w in wrenches], axis=0)
    # On the line of action, within noise.
    tolerance = 1e-9 if noise[0] == 0.0 else 0.01
    assert np.linalg.norm(np.cross(estimate.point, mean_force) - mean_moment) < tolerance
    # The point of that line nearest the chosen link's skeleton; that link is the one whose
    # skeleton comes nearest the line.
    distances = []
    for i, skeleton in enumerate(dynamics.skeletons):
        skeleton_sensor = np.array([_transform(poses[i], p) for p in skeleton])
        point, distance = _line_nearest_skeleton_brute(mean_force, mean_moment,
                                                       skeleton_sensor)
        distances.append(distance)
        if i == estimate.link:
            expected_point, expected_distance = point, distance
    assert np.linalg.norm(estimate.point - expected_point) < 1e-3
    assert estimate.distance_to_link == pytest.approx(expected_distance, abs=1e-3)
    assert estimate.link == int(np.argmin(distances))
    assert estimate.residual == pytest.approx(
        _direct_residual(estimate, wrenches, [poses] * len(wrenches)), rel=1e-6, abs=1e-6)


def test_least_squares_memory_does_not_grow(paper_params):
    dynamics = _robot(paper_params)
    rng = np.random.default_rng(11)
    localizer = LeastSquaresLocalizer(dynamics.skeletons, LocalizationConfig())
    shapes = (localizer._normal.shape, localizer._rhs.shape, localizer._b2.shape)
    stamps, wrenches, poses, truths = _moving_frames(rng, dynamics, 3, count=2000,
                                                     period=0.001)
    estimate = _feed(localizer, stamps, wrenches, poses)
    assert (localizer._normal.shape, localizer._rhs.shape, localizer._b2.shape) == shapes
    np.testing.assert_allclose(estimate.point, truths[-1], atol=1e-8)
    localizer.reset()
    assert localizer.estimate() is None


# ---------------------------------------------------------------------------------------
# The seed's method on a collision's frames.

def test_projection_localizer_recovers_the_point_on_a_static_robot(paper_params):
    dynamics = _robot(paper_params)
    rng = np.random.default_rng(12)
    for _ in range(10):
        q = rng.uniform(-1.0, 1.0, 3)
        poses = dynamics.sensor_M_links(q)
        point = _transform(poses[3], _contact_in_link(rng, dynamics, 3))
        f1, f2 = (100.0 * _unit(rng.normal(size=3)) for _ in range(2))
        localizer = ProjectionLocalizer(dynamics.skeletons, LocalizationConfig())
        assert localizer.estimate() is None
        # The rise of the push: weak frames whose direction is noise (not through the point).
        for k in range(5):
            localizer.add(1.0 + 0.001 * k, rng.normal(0.0, 5.0, 6), poses)
        for k, force in enumerate([f1] * 20 + [f2] * 20):
            localizer.add(1.01 + 0.001 * k, np.concatenate((force, np.cross(point, force))),
                          poses)
        estimate = localizer.estimate()
        np.testing.assert_allclose(estimate.point, point, atol=1e-9)
        assert estimate.residual < 1e-9
        np.testing.assert_allclose(estimate.force, f2, atol=1e-12)


def test_projection_localizer_memory_is_bounded(paper_params):
    dynamics = _robot(paper_params)
    rng = np.random.default_rng(13)
    poses = dynamics.sensor_M_links(np.array([0.3, -0.5, 0.8]))
    point = _transform(poses[2], _contact_in_link(rng, dynamics, 2))
    config = LocalizationConfig(method='projection', max_frames=8)
    localizer = ProjectionLocalizer(dynamics.skeletons, config)
    directions = [100.0 * _unit(rng.normal(size=3)) for _ in range(4)]
    for k in range(1000):
        force = directions[(k // 50) % 4]
        localizer.add(1.0 + 0.001 * k, np.concatenate((force, np.cross(point, force))), poses)
        assert localizer._wrenches.shape[0] <= config.max_frames
        assert localizer._count <= config.max_frames
    estimate = localizer.estimate()
    np.testing.assert_allclose(estimate.point, point, atol=1e-9)
    np.testing.assert_allclose(estimate.force, directions[(999 // 50) % 4], atol=1e-12)


@pytest.mark.parametrize('tangential', [0.0, 0.3, -0.6])
def test_steady_push_with_link_radii_lands_on_the_surface(paper_params, tangential):
    # A tube of radius r around link 2's skeleton (its x axis); a contact on its surface,
    # pushed into it (radially, or slanted: the line then misses the axis) on a still
    # robot: the frames fix only the line, the radius fixes the point where it enters.
    radius = 0.04
    params = dict(paper_params, **{'skeleton.radius': [radius] * 4})
    dynamics = RobotDynamics(description_from_params(params))
    poses = dynamics.sensor_M_links(np.array([0.3, -0.4, 0.5]))
    angle = 0.7
    normal = np.array([0.0, math.cos(angle), math.sin(angle)])
    link_point = np.array([0.1, 0.0, 0.0]) + radius * normal
    slant = np.array([0.0, -math.sin(angle), math.cos(angle)])
    link_force = 100.0 * (-normal + tangential * slant) / math.hypot(1.0, tangential)
    rotation, translation = poses[2][:3, :3], poses[2][:3, 3]
    point, force = rotation @ link_point + translation, rotation @ link_force
    config = LocalizationConfig()
    with_radii = LeastSquaresLocalizer(dynamics.skeletons, config,
                                       radii=dynamics.description.radii)
    without = LeastSquaresLocalizer(dynamics.skeletons, config)
    for k in range(200):
        wrench = np.concatenate((force, np.cross(point, force)))
        with_radii.add(0.001 * k, wrench, poses)
        without.add(0.001 * k, wrench, poses)
    estimate, bare = with_radii.estimate(), without.estimate()
    assert not estimate.well_conditioned and not bare.well_conditioned
    assert estimate.link == 2
    np.testing.assert_allclose(estimate.point, point, atol=1e-9)
    # Without radii the point is the line's nearest to the skeleton, inside the link.
    assert np.linalg.norm(bare.point - point) > 0.5 * radius * math.sqrt(
        1.0 - (tangential / math.hypot(1.0, tangential)) ** 2) - 1e-6


def test_cross_products_and_lengths_are_numpys_to_the_bit():
    # The localizer's cheaper forms of numpy.cross and numpy.linalg.norm along rows: the
    # same products and sums in the same order, so the same bits (the estimates they feed
    # are compared with an older tree's bit for bit), on vectors of every scale.
    rng = np.random.default_rng(7)
    for count in (1, 2, 3, 8, 100, 1000):
        a = rng.standard_normal((count, 3)) * 10.0 ** rng.uniform(-9, 4, (count, 3))
        b = rng.standard_normal((count, 3)) * 10.0 ** rng.uniform(-9, 4, (count, 3))
        np.testing.assert_array_equal(_cross(a, b), np.cross(a, b))
        np.testing.assert_array_equal(_cross(a, b[-1]), np.cross(a, b[-1]))
        np.testing.assert_array_equal(_cross(a[0], b[0]), np.cross(a[0], b[0]))
        np.testing.assert_array_equal(_norms(a), np.linalg.norm(a, axis=1))
    # And what they are: a × b is perpendicular to both, of length |a| |b| sin θ.
    a, b = rng.standard_normal((2, 50, 3))
    c = _cross(a, b)
    np.testing.assert_allclose(np.einsum('ki,ki->k', c, a), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum('ki,ki->k', c, b), 0.0, atol=1e-12)
    cosines = np.einsum('ki,ki->k', a, b) / (_norms(a) * _norms(b))
    np.testing.assert_allclose(_norms(c), _norms(a) * _norms(b) * np.sqrt(1.0 - cosines ** 2),
                               rtol=1e-9)
    np.testing.assert_allclose(_norms(a), np.sqrt(np.sum(a * a, axis=1)), rtol=1e-15)
