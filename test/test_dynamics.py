"""
Physics tests of collision_detector.model.dynamics: the predicted sensor load and link frames.

Three independent references: the numpy transcription of the seed's Newton-Euler equations
(``seed_oracle``), static cases worked by hand from the D-H geometry, and finite
differences of the links' centres of mass along smooth trajectories.
"""

import math
import os
import subprocess
import sys
import textwrap

from collision_detector.model.description import description_from_params, RigidBody
from collision_detector.model.dynamics import RobotDynamics
import numpy as np
import pytest
import seed_oracle

G = 9.80665
PAPER_TOTAL_MASS = 1.598 + 1.686 + 2.489 + 3.201  # 8.974 kg
SEED_POSE = (-math.pi / 6, -math.pi / 6, -math.pi / 4)


# ---------------------------------------------------------------------------------------
# Hand-rolled kinematics (4x4 elementary transforms), independent of code and oracle.

def _rx(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    return m


def _ry(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, s, -s, c
    return m


def _rz(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[0:2, 0:2] = [[c, -s], [s, c]]
    return m


def _trans(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _thetas(params, q):
    n = len(params['joint_names'])
    return np.asarray(params.get('dh.theta_offset') or [0.0] * n) + np.asarray(q)


def _dh_chain(params, q):
    """Return [0_T_0, 0_T_1, ..., 0_T_n] D-H frames by multiplying elementary transforms."""
    frames = [np.eye(4)]
    for i, theta in enumerate(_thetas(params, q)):
        a, alpha, d = params['dh.a'][i], params['dh.alpha'][i], params['dh.d'][i]
        if params['dh.convention'] == 'modified':
            step = _rx(alpha) @ _trans(a, 0, 0) @ _rz(theta) @ _trans(0, 0, d)
        else:
            step = _rz(theta) @ _trans(0, 0, d) @ _trans(a, 0, 0) @ _rx(alpha)
        frames.append(frames[-1] @ step)
    return frames


def _sensor_from_base(params):
    """Return S_T_0 from sensor.position / sensor.rpy (pose of the sensor in {0})."""
    roll, pitch, yaw = params['sensor.rpy']
    base_from_sensor = _trans(*params['sensor.position']) @ _rz(yaw) @ _ry(pitch) @ _rx(roll)
    return np.linalg.inv(base_from_sensor)


def _point(matrix, p):
    return (matrix @ np.append(p, 1.0))[:3]


def _dynamics(params):
    return RobotDynamics(description_from_params(params))


def _with_sensor(params, position, rpy):
    params = dict(params)
    params['sensor.position'] = list(position)
    params['sensor.rpy'] = list(rpy)
    return params


def _static_expected(masses, coms, gravity=(0.0, 0.0, -G)):
    """Return force and moment about the origin of {0} of point masses at rest, in {0}."""
    gravity = np.asarray(gravity)
    force = sum(m * gravity for m in masses)
    moment = sum(np.cross(c, m * gravity) for m, c in zip(masses, coms))
    return np.concatenate((force, moment))


# ---------------------------------------------------------------------------------------
# Oracle comparison.

def _variant(params, variant, seed):
    """Return a modified copy of ``params`` for one test variant."""
    rng = np.random.default_rng(seed)
    params = dict(params)
    n = len(params['joint_names'])
    if variant in ('random_gravity', 'everything'):
        direction = rng.normal(size=3)
        params['gravity'] = (G * direction / np.linalg.norm(direction)).tolist()
    if variant in ('theta_offset', 'everything'):
        params['dh.theta_offset'] = rng.uniform(-math.pi, math.pi, n).tolist()
    if variant in ('sensor_pose', 'everything'):
        params['sensor.position'] = rng.uniform(-0.3, 0.3, 3).tolist()
        params['sensor.rpy'] = rng.uniform(-math.pi, math.pi, 3).tolist()
    return params


ROBOTS = ('paper_params', 'six_dof_params')
VARIANTS = ('nominal', 'random_gravity', 'theta_offset', 'sensor_pose', 'everything')


@pytest.mark.parametrize('variant', VARIANTS)
@pytest.mark.parametrize('robot', ROBOTS)
def test_sensor_wrench_matches_seed_oracle(request, robot, variant):
    params = _variant(request.getfixturevalue(robot), variant, seed=VARIANTS.index(variant))
    dynamics = _dynamics(params)
    n = dynamics.n
    rng = np.random.default_rng(12345)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, n)
        dq = rng.uniform(-2.0, 2.0, n)
        ddq = rng.uniform(-5.0, 5.0, n)
        expected = seed_oracle.seed_sensor_wrench(params, q, dq, ddq)
        actual = dynamics.sensor_wrench(q, dq, ddq)
        assert actual.shape == (6,)
        # Wrenches here are tens to hundreds of N (N m): 1e-9 absolute is ~1e-11 relative.
        np.testing.assert_allclose(actual, expected, rtol=0.0, atol=1e-9)
        worst = max(worst, float(np.max(np.abs(expected))))
    assert worst > 10.0  # the comparison was not between two near-zero vectors


def test_oracle_six_dof_sensor_is_really_offset_and_rotated(six_dof_params):
    matrix = seed_oracle.sensor_transform(six_dof_params)
    assert not np.allclose(matrix[:3, :3], np.eye(3))
    assert np.linalg.norm(matrix[3:, :3]) > 1e-3


# ---------------------------------------------------------------------------------------
# Static cases worked by hand.

def _paper_coms(q):
    """
    Centres of mass of the paper robot's base and links 1-3 in {0}, from its geometry.

    Joint 1 is vertical, joint 2 sits 0.26 m up, links 2 and 3 lie in the vertical plane at
    azimuth q1; link 2 points at elevation -q2, link 3 at elevation -(q2 + q3).
    """
    q1, q2, q3 = q
    u = np.array([math.cos(q1), math.sin(q1), 0.0])
    z = np.array([0.0, 0.0, 1.0])
    x2 = math.cos(q2) * u - math.sin(q2) * z
    x3 = math.cos(q2 + q3) * u - math.sin(q2 + q3) * z
    shoulder = 0.26 * z
    elbow = shoulder + 0.16937 * x2
    return [np.array([0.0, 0.0, 0.06]), np.array([0.0, 0.0, 0.26 - 0.069976]),
            shoulder + 0.084685 * x2, elbow + 0.104684 * x3]


PAPER_MASSES = (1.598, 1.686, 2.489, 3.201)


def test_paper_static_at_zero_by_hand(paper_params):
    coms = _paper_coms((0.0, 0.0, 0.0))
    np.testing.assert_allclose(coms[2], [0.084685, 0.0, 0.26], atol=1e-15)
    np.testing.assert_allclose(coms[3], [0.274054, 0.0, 0.26], atol=1e-15)
    # Written out: F = (0, 0, -8.974 g), M = (0, g (2.489 * 0.084685 + 3.201 * 0.274054), 0).
    expected = np.array([0.0, 0.0, -PAPER_TOTAL_MASS * G,
                         0.0, G * (2.489 * 0.084685 + 3.201 * 0.274054), 0.0])
    np.testing.assert_allclose(_static_expected(PAPER_MASSES, coms), expected, atol=1e-12)
    zero = np.zeros(3)
    np.testing.assert_allclose(_dynamics(paper_params).sensor_wrench(zero, zero, zero),
                               expected, rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(seed_oracle.seed_sensor_wrench(paper_params, zero, zero, zero),
                               expected, rtol=0.0, atol=1e-10)
    assert expected[4] == pytest.approx(10.66999, abs=1e-4)


def test_paper_static_at_seed_pose_by_hand(paper_params):
    expected = _static_expected(PAPER_MASSES, _paper_coms(SEED_POSE))
    zero = np.zeros(3)
    actual = _dynamics(paper_params).sensor_wrench(np.array(SEED_POSE), zero, zero)
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(
        seed_oracle.seed_sensor_wrench(paper_params, SEED_POSE, zero, zero), expected,
        rtol=0.0, atol=1e-10)
    assert np.linalg.norm(actual[:3]) == pytest.approx(PAPER_TOTAL_MASS * G, rel=1e-12)
    assert abs(actual[3]) > 0.1 and abs(actual[4]) > 0.1  # the arm leans at azimuth -30 deg


def test_paper_static_sensor_rotated_90_deg_about_z(paper_params):
    params = _with_sensor(paper_params, (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2))
    f0x, f0y, f0z, m0x, m0y, m0z = _static_expected(PAPER_MASSES, _paper_coms(SEED_POSE))
    # Sensor x = base y, sensor y = -base x: a vector (x, y, z) in {0} reads (y, -x, z).
    expected = np.array([f0y, -f0x, f0z, m0y, -m0x, m0z])
    zero = np.zeros(3)
    actual = _dynamics(params).sensor_wrench(np.array(SEED_POSE), zero, zero)
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=1e-10)


def test_paper_static_sensor_offset(paper_params):
    p = np.array([0.03, -0.02, -0.05])
    params = _with_sensor(paper_params, p, (0.0, 0.0, 0.0))
    base = _static_expected(PAPER_MASSES, _paper_coms(SEED_POSE))
    force, moment = base[:3], base[3:]
    zero = np.zeros(3)
    actual = _dynamics(params).sensor_wrench(np.array(SEED_POSE), zero, zero)
    np.testing.assert_allclose(actual[:3], force, rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(actual[3:], moment - np.cross(p, force), rtol=0.0, atol=1e-10)
    assert np.linalg.norm(np.cross(p, force)) > 0.1


# The UR5e-like arm at q = 0, walked by hand through the standard D-H table: x_i = x_0 for
# all frames; z_1 = z_2 = z_3 = -y_0, z_4 = -z_0, z_5 = z_6 = -y_0; origins (m):
# {1} (0, 0, .1625), {2} (-.425, 0, .1625), {3} (-.8172, 0, .1625),
# {4} (-.8172, -.1333, .1625), {5} (-.8172, -.1333, .0628), {6} (-.8172, -.2329, .0628).
SIX_DOF_MASSES = (4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
SIX_DOF_COMS_AT_ZERO = (
    (0.0, 0.0, 0.05),                 # base part
    (0.0, -0.00193, 0.13689),         # {1} + y1 (-0.02561) + z1 (0.00193)
    (-0.2125, -0.11336, 0.1625),      # {2} + x2 (0.2125) + z2 (0.11336)
    (-0.6672, -0.0265, 0.1625),       # {3} + x3 (0.15) + z3 (0.0265)
    (-0.8172, -0.1315, 0.14616),      # {4} + y4 (-0.0018) + z4 (0.01634)
    (-0.8172, -0.14964, 0.0646),      # {5} + y5 (0.0018) + z5 (0.01634)
    (-0.8172, -0.231741, 0.0628),     # {6} + z6 (-0.001159)
)


def test_six_dof_static_at_zero_by_hand(six_dof_params):
    base = _static_expected(SIX_DOF_MASSES, [np.array(c) for c in SIX_DOF_COMS_AT_ZERO])
    zero = np.zeros(6)
    at_origin = _with_sensor(six_dof_params, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(_dynamics(at_origin).sensor_wrench(zero, zero, zero), base,
                               rtol=0.0, atol=1e-10)
    # The shipped, offset and rotated sensor: rotate into it, move the moment to its origin.
    sensor_from_base = _sensor_from_base(six_dof_params)
    rotation = sensor_from_base[:3, :3]
    p = np.asarray(six_dof_params['sensor.position'])  # sensor origin in {0}
    force, moment = base[:3], base[3:]
    expected = np.concatenate((rotation @ force, rotation @ (moment - np.cross(p, force))))
    np.testing.assert_allclose(_dynamics(six_dof_params).sensor_wrench(zero, zero, zero),
                               expected, rtol=0.0, atol=1e-10)
    np.testing.assert_allclose(
        seed_oracle.seed_sensor_wrench(six_dof_params, zero, zero, zero), expected,
        rtol=0.0, atol=1e-10)


# ---------------------------------------------------------------------------------------
# Inertial part: physics checks.

def test_pure_rotation_about_vertical_axis_gives_no_horizontal_force(paper_params):
    dynamics = _dynamics(paper_params)
    # q2 = -pi/2, q3 = 0: links 2 and 3 point straight up, every centre of mass on joint 1.
    for q1, speed in ((0.0, 1.5), (0.7, -2.0), (-2.5, 3.0)):
        wrench = dynamics.sensor_wrench(np.array([q1, -math.pi / 2, 0.0]),
                                        np.array([speed, 0.0, 0.0]), np.zeros(3))
        np.testing.assert_allclose(wrench[:2], 0.0, atol=1e-10)
        assert wrench[2] == pytest.approx(-PAPER_TOTAL_MASS * G, rel=1e-12)


def test_centripetal_force_of_spinning_horizontal_arm(paper_params):
    # q = 0, constant speed w about the vertical joint 1: each centre of mass at radius r
    # pulls outwards (+x) with m w^2 r; nothing tangential.
    speed = 1.7
    wrench = _dynamics(paper_params).sensor_wrench(np.zeros(3), np.array([speed, 0.0, 0.0]),
                                                   np.zeros(3))
    outward = speed ** 2 * (2.489 * 0.084685 + 3.201 * 0.274054)
    np.testing.assert_allclose(wrench[:3], [outward, 0.0, -PAPER_TOTAL_MASS * G], atol=1e-10)


def _trajectory(n, seed):
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-math.pi, math.pi, n)
    amplitude = rng.uniform(0.3, 1.0, n)
    omega = rng.uniform(0.5, 2.0, n)
    phase = rng.uniform(-math.pi, math.pi, n)

    def state(t):
        angle = omega * t + phase
        return (q0 + amplitude * np.sin(angle), amplitude * omega * np.cos(angle),
                -amplitude * omega ** 2 * np.sin(angle))
    return state


def _com_positions(dynamics, q):
    """Return the links' centres of mass in the sensor frame from sensor_M_links."""
    frames = dynamics.sensor_M_links(q)
    return np.array([_point(frames[i], dynamics.skeletons[i][1])
                     for i in range(1, dynamics.n + 1)])


@pytest.mark.parametrize('robot', ROBOTS)
def test_force_equals_weight_minus_mass_times_com_acceleration(request, robot):
    params = request.getfixturevalue(robot)
    dynamics = _dynamics(params)
    masses = np.asarray(params['links.mass'])
    total = float(params['base.mass']) + masses.sum()
    gravity = _sensor_from_base(params)[:3, :3] @ np.asarray(params['gravity'])
    state = _trajectory(dynamics.n, seed=7)
    h = 1e-4
    for t in (0.0, 0.8, 2.1):
        q, dq, ddq = state(t)
        acceleration = (_com_positions(dynamics, state(t + h)[0])
                        - 2.0 * _com_positions(dynamics, q)
                        + _com_positions(dynamics, state(t - h)[0])) / h ** 2
        expected = total * gravity - masses @ acceleration
        inertial = masses @ acceleration
        assert np.linalg.norm(inertial) > 1.0  # the inertial part is really exercised
        np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq)[:3], expected,
                                   rtol=0.0, atol=2e-5)


def _angular_momentum(params, q_of_t, t, h):
    """Angular momentum about the sensor origin, sensor axes, by central differences."""
    sensor_from_base = _sensor_from_base(params)
    n = len(params['joint_names'])
    masses = params['links.mass']
    coms = np.asarray(params['links.com']).reshape(n, 3)
    inertias = []
    for ixx, ixy, ixz, iyy, iyz, izz in np.asarray(params['links.inertia']).reshape(n, 6):
        inertias.append(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))

    def frames(time):
        return [sensor_from_base @ f for f in _dh_chain(params, q_of_t(time))[1:]]
    now, ahead, behind = frames(t), frames(t + h), frames(t - h)
    total = np.zeros(3)
    for i in range(n):
        c = _point(now[i], coms[i])
        c_dot = (_point(ahead[i], coms[i]) - _point(behind[i], coms[i])) / (2.0 * h)
        rotation = now[i][:3, :3]
        spin = (ahead[i][:3, :3] - behind[i][:3, :3]) / (2.0 * h) @ rotation.T
        omega = np.array([spin[2, 1], spin[0, 2], spin[1, 0]])
        total += masses[i] * np.cross(c, c_dot) + rotation @ inertias[i] @ rotation.T @ omega
    return total


@pytest.mark.parametrize('robot', ROBOTS)
def test_moment_equals_gravity_moment_minus_angular_momentum_rate(request, robot):
    params = request.getfixturevalue(robot)
    dynamics = _dynamics(params)
    n = dynamics.n
    sensor_from_base = _sensor_from_base(params)
    gravity = sensor_from_base[:3, :3] @ np.asarray(params['gravity'])
    masses = [float(params['base.mass'])] + list(params['links.mass'])
    coms = np.asarray(params['links.com']).reshape(n, 3)
    state = _trajectory(n, seed=11)

    def q_of_t(time):
        return state(time)[0]
    for t in (0.0, 1.3):
        q, dq, ddq = state(t)
        chain = _dh_chain(params, q)
        points = [_point(sensor_from_base, params['base.com'])]
        points += [_point(sensor_from_base @ chain[i + 1], coms[i]) for i in range(n)]
        gravity_moment = sum(np.cross(c, m * gravity) for m, c in zip(masses, points))
        step = 1e-3
        rate = (_angular_momentum(params, q_of_t, t + step, 1e-5)
                - _angular_momentum(params, q_of_t, t - step, 1e-5)) / (2.0 * step)
        assert np.linalg.norm(rate) > 0.1
        np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq)[3:],
                                   gravity_moment - rate, rtol=0.0, atol=2e-5)


@pytest.mark.parametrize('robot', ROBOTS)
def test_acceleration_map_is_the_linear_part(request, robot):
    params = _variant(request.getfixturevalue(robot), 'everything', seed=3)
    dynamics = _dynamics(params)
    n = dynamics.n
    rng = np.random.default_rng(99)
    for _ in range(50):
        q = rng.uniform(-math.pi, math.pi, n)
        dq = rng.uniform(-2.0, 2.0, n)
        ddq = rng.uniform(-5.0, 5.0, n)
        e = rng.uniform(-5.0, 5.0, n)
        matrix = dynamics.acceleration_map(q)
        assert matrix.shape == (6, n)
        difference = dynamics.sensor_wrench(q, dq, ddq + e) - dynamics.sensor_wrench(q, dq, ddq)
        np.testing.assert_allclose(matrix @ e, difference, rtol=0.0, atol=1e-9)
        # One evaluation per joint state serves every q̈: the seed's recursion at this one.
        bias, accel = dynamics.load_terms(q, dq)
        np.testing.assert_allclose(accel, matrix, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(bias + accel @ ddq,
                                   seed_oracle.seed_sensor_wrench(params, q, dq, ddq),
                                   rtol=0.0, atol=1e-9)
        # Column j is the oracle's response to a unit acceleration of joint j alone.
        zero = np.zeros(n)
        at_rest = seed_oracle.seed_sensor_wrench(params, q, zero, zero)
        for j, unit in enumerate(np.eye(n)):
            column = seed_oracle.seed_sensor_wrench(params, q, zero, unit) - at_rest
            np.testing.assert_allclose(matrix[:, j], column, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize('robot', ROBOTS)
def test_load_terms_with_a_payload_are_the_load_and_its_payload_map(request, robot):
    # The payload changes the weight and Ag; its share is what the payload map says.
    params = _variant(request.getfixturevalue(robot), 'everything', seed=5)
    dynamics, reference = _dynamics(params), _dynamics(params)
    dynamics.set_payload(RigidBody(2.5, np.array([0.03, -0.02, 0.07]),
                                   np.diag([6e-3, 5e-3, 4e-3])))
    change = dynamics.payload_parameters - reference.payload_parameters
    for q, dq, ddq in np.random.default_rng(17).uniform(-2.0, 2.0, (20, 3, dynamics.n)):
        bias, accel = dynamics.load_terms(q, dq)
        np.testing.assert_allclose(bias + accel @ ddq, dynamics.sensor_wrench(q, dq, ddq),
                                   rtol=0.0, atol=1e-9)
        load, payload_map = reference.sensor_wrench_and_payload_map(q, dq, ddq)
        np.testing.assert_allclose(bias + accel @ ddq, load + payload_map @ change,
                                   rtol=0.0, atol=1e-9)


# ---------------------------------------------------------------------------------------
# Link frames.

@pytest.mark.parametrize('variant', ('nominal', 'everything'))
@pytest.mark.parametrize('robot', ROBOTS)
def test_sensor_M_links_matches_dh_product(request, robot, variant):  # noqa: N802
    params = _variant(request.getfixturevalue(robot), variant, seed=5)
    dynamics = _dynamics(params)
    n = dynamics.n
    sensor_from_base = _sensor_from_base(params)
    rng = np.random.default_rng(21)
    coms = np.asarray(params['links.com']).reshape(n, 3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, n)
        frames = dynamics.sensor_M_links(q)
        assert frames.shape == (n + 1, 4, 4)
        chain = [sensor_from_base @ f for f in _dh_chain(params, q)]
        np.testing.assert_allclose(frames[0], chain[0], atol=1e-12)
        thetas = _thetas(params, q)
        for i in range(1, n + 1):
            if params['dh.convention'] == 'modified':
                expected = chain[i]  # joint i turns about z_i: frame {i} itself
            else:
                expected = chain[i - 1] @ _rz(thetas[i - 1])  # {i-1} turned by theta_i
            np.testing.assert_allclose(frames[i], expected, atol=1e-12)
            skeleton = dynamics.skeletons[i]
            # Skeleton: joint i's origin, the link's centre of mass, then the next joint.
            np.testing.assert_allclose(_point(frames[i], skeleton[0]), expected[:3, 3],
                                       atol=1e-12)
            np.testing.assert_allclose(_point(frames[i], skeleton[1]),
                                       _point(chain[i], coms[i - 1]), atol=1e-12)
        tip = 2.0 * coms[-1]
        np.testing.assert_allclose(_point(frames[n], dynamics.skeletons[n][-1]),
                                   _point(chain[n], tip), atol=1e-12)


def test_paper_tip_distance_at_seed_pose(paper_params):
    dynamics = _dynamics(paper_params)
    frames = dynamics.sensor_M_links(np.array(SEED_POSE))
    tip = _point(frames[3], dynamics.skeletons[3][-1])
    # By hand: the tip lies in the vertical plane at azimuth -30 deg, reach
    # r = 0.16937 cos 30 + 0.209368 cos 75, height z = 0.26 + 0.16937 sin 30 + 0.209368 sin 75.
    r = 0.16937 * math.cos(math.pi / 6) + 0.209368 * math.cos(5 * math.pi / 12)
    z = 0.26 + 0.16937 * math.sin(math.pi / 6) + 0.209368 * math.sin(5 * math.pi / 12)
    expected = np.array([r * math.cos(-math.pi / 6), r * math.sin(-math.pi / 6), z])
    np.testing.assert_allclose(tip, expected, atol=1e-12)
    np.testing.assert_allclose(_point(_dh_chain(paper_params, SEED_POSE)[3],
                                      [0.209368, 0.0, 0.0]), expected, atol=1e-12)
    assert np.linalg.norm(tip) == pytest.approx(0.583, abs=1e-3)


def test_six_dof_flange_at_zero(six_dof_params):
    # UR5e at q = 0 (standard D-H): the flange at (a2 + a3, -(d4 + d6), d1 - d5).
    flange = _point(_dh_chain(six_dof_params, np.zeros(6))[6], np.zeros(3))
    np.testing.assert_allclose(flange, [-0.8172, -0.2329, 0.0628], atol=1e-12)
    dynamics = _dynamics(six_dof_params)
    frames = dynamics.sensor_M_links(np.zeros(6))
    # Joint 6's frame sits on its axis at the origin of {5}; the last link reaches {6}.
    base_from_sensor = np.linalg.inv(_sensor_from_base(six_dof_params))
    np.testing.assert_allclose(_point(base_from_sensor @ frames[6], np.zeros(3)),
                               [-0.8172, -0.1333, 0.0628], atol=1e-12)
    np.testing.assert_allclose((base_from_sensor @ frames[6])[:3, 2], [0.0, -1.0, 0.0],
                               atol=1e-12)


# ---------------------------------------------------------------------------------------
# The numerical core without ROS.

# Every module that must import without ROS, by name: a module added to the core must be
# added here, and one deleted fails the test (the discovery below must find exactly these).
CORE_MODULES = (
    'bag', 'config', 'detection', 'excitation', 'identification', 'joint_state',
    'localization', 'pipeline', 'prediction', 'replay', 'settled', 'tare', 'thresholds',
    'model.description', 'model.dh', 'model.dynamics', 'model.geometry', 'model.robot',
    'model.urdf', 'model.validation',
    'sim.cell', 'sim.demo', 'sim.evaluation', 'sim.model_error', 'sim.trajectory',
    'tools.cli', 'tools.excitation', 'tools.identify', 'tools.replay', 'tools.tune_thresholds',
)
# The ROS side: the node and its units, and the simulated cell's own node and monitor.
ROS_MODULES = ('ros.', 'sim.cell_node', 'sim.monitor')


def _package_modules(repo_root):
    package = repo_root / 'collision_detector'
    return sorted('.'.join(path.relative_to(package).with_suffix('').parts)
                  for path in package.rglob('*.py') if path.name != '__init__.py')


BLOCKED_IMPORT_SCRIPT = textwrap.dedent("""
    import importlib
    import importlib.abc
    import sys


    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            top = name.split('.')[0]
            if top == 'rclpy' or top.endswith('_msgs'):
                raise ImportError('blocked: ' + name)
            return None


    sys.meta_path.insert(0, Blocker())
    for blocked in ('rclpy', 'std_msgs.msg', 'geometry_msgs'):
        try:
            importlib.import_module(blocked)
        except ImportError:
            pass
        else:
            raise SystemExit('blocker failed for ' + blocked)
    imported = []
    for module in sys.argv[1:]:
        name = 'collision_detector.' + module
        importlib.import_module(name)
        imported.append(module)
    assert 'rclpy' not in sys.modules, 'rclpy was imported'
    assert not [m for m in sys.modules if m.split('.')[0].endswith('_msgs')]
    print(' '.join(imported))
""")


def test_the_core_list_names_every_module_outside_ros(repo_root):
    core = [m for m in _package_modules(repo_root) if not m.startswith(ROS_MODULES)]
    assert sorted(core) == sorted(CORE_MODULES)


def test_numerical_core_imports_without_rclpy(repo_root):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(repo_root)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    result = subprocess.run([sys.executable, '-c', BLOCKED_IMPORT_SCRIPT, *CORE_MODULES],
                            cwd=str(repo_root), env=env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == list(CORE_MODULES)
