"""
Property-based tests of the numerical core on random robots (hypothesis).

Robots: 1 to 6 joints, D-H tables of both conventions, masses 0.2-10 kg, inertias of
solid boxes turned at random (positive definite, triangle inequality), a base part and a
sensor pose at random. On them, with exact readings:

* the pipeline's compensated wrench equals the injected external wrench [F, P × F], still
  or moving at constant joint velocities;
* the least-squares localizer recovers a contact point from frames at distinct poses or
  with force directions 20° apart, on the right link (or one rigidly attached to it);
* the static load equals the total weight at the composite centre of mass, worked out from
  the link frames and centres of mass (test_pipeline.py's hand computation), not from the
  dynamics.

Examples are derandomized (reproducible in CI) and few enough to run in seconds.
"""

import math

from collision_detector.localization import LeastSquaresLocalizer
from collision_detector.localization import LocalizationConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.pipeline import PipelineConfig
from hypothesis import assume
from hypothesis import event
from hypothesis import given
from hypothesis import HealthCheck
from hypothesis import settings
from hypothesis import strategies as st
import numpy as np
from test_pipeline import _static_load

SETTINGS = settings(deadline=None, max_examples=50, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
JOINT_PERIOD = 0.002  # s
WARM_UP = 0.06  # s of joint states before the first judged wrench (> 2 accel windows)


def _rotation(rng):
    """Return a uniformly random rotation matrix."""
    quaternion = rng.normal(size=4)
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _box_inertia(rng, mass):
    """Return (ixx, ixy, ixz, iyy, iyz, izz) of a solid box of ``mass``, turned at random."""
    x, y, z = rng.uniform(0.02, 0.3, 3)
    principal = mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
    rotation = _rotation(rng)
    tensor = rotation @ np.diag(principal) @ rotation.T
    return [tensor[0, 0], tensor[0, 1], tensor[0, 2], tensor[1, 1], tensor[1, 2],
            tensor[2, 2]]


@st.composite
def robots(draw):
    """Draw a random valid robot as a flat parameter dict."""
    n = draw(st.integers(1, 6))
    convention = draw(st.sampled_from(['modified', 'standard']))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    twists = [0.0, math.pi / 2, -math.pi / 2, math.pi]

    def length():
        # D-H lengths of a real arm: zero or a few centimetres to 0.4 m, either sign.
        return 0.0 if rng.random() < 0.3 else float(rng.choice([-1, 1]) * rng.uniform(0.05, 0.4))

    masses = rng.uniform(0.2, 10.0, n)
    params = {
        'joint_names': [f'j{i + 1}' for i in range(n)],
        'dh.convention': convention,
        'dh.a': [length() for _ in range(n)],
        'dh.d': [length() for _ in range(n)],
        'dh.alpha': [float(rng.choice(twists)) if rng.random() < 0.5
                     else float(rng.uniform(-math.pi, math.pi)) for _ in range(n)],
        'dh.theta_offset': rng.uniform(-math.pi, math.pi, n).tolist(),
        'links.mass': masses.tolist(),
        'links.com': rng.uniform(-0.2, 0.2, 3 * n).tolist(),
        'links.inertia': [v for mass in masses for v in _box_inertia(rng, mass)],
        'base.mass': float(rng.uniform(0.0, 5.0)),
        'base.com': rng.uniform(-0.1, 0.1, 3).tolist(),
        'gravity': [0.0, 0.0, -9.80665],
        'sensor.position': rng.uniform(-0.2, 0.2, 3).tolist(),
        'sensor.rpy': rng.uniform(-math.pi, math.pi, 3).tolist(),
    }
    return params


def _dynamics(params):
    return RobotDynamics(description_from_params(params))


def _point_near_link(rng, dynamics, link):
    """Return a point (link frame) at most 5 cm from a random point of the link's skeleton."""
    skeleton = dynamics.skeletons[link]
    segment = rng.integers(len(skeleton) - 1)
    on = skeleton[segment] + rng.uniform() * (skeleton[segment + 1] - skeleton[segment])
    offset = rng.normal(size=3)
    return on + rng.uniform(0.0, 0.05) * offset / np.linalg.norm(offset)


def _unit(rng):
    vector = rng.normal(size=3)
    return vector / np.linalg.norm(vector)


def _at(pose, point):
    return pose[:3, :3] @ point + pose[:3, 3]


@SETTINGS
@given(params=robots(), moving=st.booleans(), seed=st.integers(0, 2 ** 32 - 1))
def test_compensated_wrench_equals_the_injected_external_wrench(params, moving, seed):
    dynamics = _dynamics(params)
    n = dynamics.n
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-math.pi, math.pi, n)
    # Constant joint velocities: q̈ = 0 exactly, which the slope of q̇ recovers exactly.
    dq = rng.uniform(-0.3, 0.3, n) if moving else np.zeros(n)
    link = int(rng.integers(n + 1))
    local = _point_near_link(rng, dynamics, link)
    force = _unit(rng) * rng.uniform(1.0, 100.0)
    pipeline = Pipeline(dynamics, PipelineConfig())
    names = dynamics.description.joint_names
    start = 10.0

    def q_at(t):
        return q0 + dq * (t - start)

    # A moving robot's load is not linear between two joint states: its wrenches are
    # stamped with the joint states (exact); a still robot's anywhere between them.
    offset = 0.0 if moving else 0.00037
    checked = 0
    for k in range(int((WARM_UP + 0.1) / JOINT_PERIOD)):
        t = start + k * JOINT_PERIOD
        assert pipeline.add_joint_state(t, names, q_at(t), dq) is None
        if t < start + WARM_UP:
            continue
        stamp = t + offset
        point = _at(dynamics.sensor_M_links(q_at(stamp))[link], local)
        external = np.concatenate((force, np.cross(point, force)))
        measured = dynamics.sensor_wrench(q_at(stamp), dq, np.zeros(n)) + external
        result = pipeline.process(stamp, measured)
        assert result.fault is None, result.fault
        np.testing.assert_allclose(result.compensated, external, rtol=0.0, atol=1e-6)
        checked += 1
    assert checked >= 40


def _joint_axes(poses):
    """Return (origins, directions) (n, 3) of the joint axes in the sensor frame."""
    return poses[1:, :3, 3], poses[1:, :3, 2]


def _equivalent_links(link, moved, n):
    """Links rigidly attached to ``link`` over all frames: no joint between them moved."""
    equivalent = {link}
    for other in range(n + 1):
        low, high = sorted((link, other))
        if not any(moved[low:high]):  # joints low + 1 .. high (moved[j - 1] is joint j)
            equivalent.add(other)
    return equivalent


@SETTINGS
@given(params=robots(), frames=st.integers(3, 6), vary_force=st.booleans(),
       seed=st.integers(0, 2 ** 32 - 1))
def test_least_squares_recovers_the_contact_point_and_link(params, frames, vary_force,
                                                           seed):
    dynamics = _dynamics(params)
    n = dynamics.n
    rng = np.random.default_rng(seed)
    link = int(rng.integers(n + 1))
    local = _point_near_link(rng, dynamics, link)
    moved = rng.random(n) < 0.6
    if not vary_force:
        # A constant force: only the link's own motion (a joint up to it) fixes the point.
        assume(link > 0)
        moved[int(rng.integers(link))] = True
    q0 = rng.uniform(-math.pi, math.pi, n)
    steps = rng.uniform(0.3, 0.8, (frames, n)) * moved  # rad, positive: distinct poses
    steps[0] = 0.0
    poses = [dynamics.sensor_M_links(q) for q in q0 + np.cumsum(steps, axis=0)]
    # A point on a joint axis stays put when that joint turns: the links it joins would
    # be indistinguishable.
    origins, axes = _joint_axes(poses[0])
    point0 = _at(poses[0][link], local)
    assume(np.all(np.linalg.norm(np.cross(point0 - origins, axes), axis=1) > 0.02))
    if vary_force:
        directions = [_unit(rng) for _ in range(frames)]
        cosines = [abs(a @ b) for i, a in enumerate(directions) for b in directions[:i]]
        assume(max(cosines) < math.cos(math.radians(20.0)))
    else:
        directions = [_unit(rng)] * frames
    magnitudes = rng.uniform(20.0, 100.0, frames)

    localizer = LeastSquaresLocalizer(dynamics.skeletons, LocalizationConfig())
    for k, pose in enumerate(poses):
        point = _at(pose[link], local)
        force = directions[k] * magnitudes[k]
        localizer.add(1.0 + k, np.concatenate((force, np.cross(point, force))), pose)
    estimate = localizer.estimate()
    assert estimate is not None
    event(f'well conditioned: {estimate.well_conditioned}, forces varied: {vary_force}')
    if vary_force:
        # Lines of action 20° apart at |F| >= 20 N cross at one point within 5 mm.
        assert estimate.well_conditioned, estimate
    if not estimate.well_conditioned:
        return
    truth = _at(poses[-1][link], local)
    np.testing.assert_allclose(estimate.point, truth, rtol=0.0, atol=1e-6)
    assert estimate.link in _equivalent_links(link, moved, n), (estimate.link, link, moved)


@SETTINGS
@given(params=robots(), seed=st.integers(0, 2 ** 32 - 1))
def test_static_load_is_the_total_weight_at_the_composite_centre_of_mass(params, seed):
    dynamics = _dynamics(params)
    n = dynamics.n
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, n)
    weight = _static_load(params, dynamics, q)
    # Sanity of the hand computation: |F| is the total weight, in any sensor pose.
    total = params['base.mass'] + sum(params['links.mass'])
    assert abs(np.linalg.norm(weight[:3]) - total * 9.80665) < 1e-9
    pipeline = Pipeline(dynamics, PipelineConfig())
    names = dynamics.description.joint_names
    zero = np.zeros(n)
    for k in range(int((WARM_UP + 0.02) / JOINT_PERIOD)):
        t = 1.0 + k * JOINT_PERIOD
        assert pipeline.add_joint_state(t, names, q, zero) is None
        if t < 1.0 + WARM_UP:
            continue
        # An empty sensor reading: what is left is minus the robot's own load.
        result = pipeline.process(t + 0.00041, np.zeros(6))
        assert result.fault is None, result.fault
        np.testing.assert_allclose(result.compensated, -weight, rtol=0.0, atol=1e-8)
