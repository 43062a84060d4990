"""
Offline tests of collision_detector.pipeline: compensation, detection, localization, faults.

No ROS: joint states (500 Hz) and wrenches (1 kHz, unrelated stamps) are fed in stamp
order, as they would arrive. The static load is worked by hand (total weight at the
composite centre of mass); the moving robot's load comes from RobotDynamics at the exact
q, q̇, q̈ of an analytic trajectory; contacts add [F, P × F] at a known point.
"""

import math

from collision_detector.detection import DetectionConfig
from collision_detector.joint_state import JointStateConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.pipeline import PipelineConfig
import numpy as np
import pytest

JOINT_PERIOD = 0.002
JOINT_OFFSET = 0.00037
WRENCH_PERIOD = 0.001
WRENCH_OFFSET = 0.00011


# The joint-state buffer measures the stream's noise over its first eight samples.
WARM_UP = 0.03


def _rx(angle):
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    return m


def _trans(x, y, z):
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _transform(pose, point):
    return pose[:3, :3] @ point + pose[:3, 3]


def _static_load(params, dynamics, q):
    """Weight of everything on the sensor at its composite centre of mass, by hand."""
    n = len(params['joint_names'])
    poses = dynamics.sensor_M_links(q)
    coms = np.asarray(params['links.com'], dtype=float).reshape(n, 3)
    masses = np.asarray(params['links.mass'], dtype=float)
    base_mass = float(params.get('base.mass', 0.0))
    first_moment = base_mass * _transform(poses[0], np.asarray(params['base.com'], float))
    for i in range(n):
        frame = poses[i + 1]
        if params.get('dh.convention', 'modified') == 'standard':
            # Link i's D-H frame sits Tz(d) Tx(a) Rx(alpha) past its joint frame.
            frame = frame @ _trans(0.0, 0.0, params['dh.d'][i]) \
                @ _trans(params['dh.a'][i], 0.0, 0.0) @ _rx(params['dh.alpha'][i])
        first_moment = first_moment + masses[i] * _transform(frame, coms[i])
    total = base_mass + masses.sum()
    centre = first_moment / total
    weight = total * (poses[0][:3, :3] @ np.asarray(params['gravity'], dtype=float))
    return np.concatenate((weight, np.cross(centre, weight)))


def _sinusoids(n, seed, amplitude=(0.2, 0.3), omega=(0.6, 1.0)):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-0.8, 0.8, n)
    a = rng.uniform(*amplitude, n)
    w = rng.uniform(*omega, n)
    phase = rng.uniform(0.0, 2.0 * math.pi, n)

    def motion(t):
        angle = w * t + phase
        return (centre + a * np.sin(angle), a * w * np.cos(angle),
                -a * w * w * np.sin(angle))
    return motion


def _still(q):
    q = np.asarray(q, dtype=float)
    return lambda t: (q, np.zeros_like(q), np.zeros_like(q))


def _run(pipeline, dynamics, motion, start, end, extra=None, load=None,
         joint_period=JOINT_PERIOD, strict=True):
    """Feed joint states and wrenches from ``start`` to ``end``; return the wrench results."""
    names = dynamics.description.joint_names
    joints = start + JOINT_OFFSET + joint_period * np.arange(
        int((end - start) / joint_period) + 1)
    # Wrenches start after the joint-state warm-up (two q̈ windows: before, the causal q̈
    # error has no bound and the state is unknown).
    wrenches = start + WARM_UP + WRENCH_OFFSET + WRENCH_PERIOD * np.arange(
        int((end - start - WARM_UP) / WRENCH_PERIOD))
    events = sorted([(t, 0) for t in joints] + [(t, 1) for t in wrenches])
    results = []
    for t, kind in events:
        q, dq, ddq = motion(t)
        if kind == 0:
            problem = pipeline.add_joint_state(t, names, q, dq)
            assert problem is None or not strict, problem
            continue
        wrench = dynamics.sensor_wrench(q, dq, ddq) if load is None else load(q).copy()
        if extra is not None:
            wrench = wrench + extra(t, q)
        results.append(pipeline.process(t, wrench))
    return results


def _setup(params, **config):
    dynamics = RobotDynamics(description_from_params(params))
    return dynamics, Pipeline(dynamics, PipelineConfig(**config))


@pytest.fixture(params=['paper', 'six_dof'])
def robot(request, paper_params, six_dof_params):
    """Return (params, dynamics) of one of the shipped robots."""
    params = paper_params if request.param == 'paper' else six_dof_params
    return params, RobotDynamics(description_from_params(params))


def test_still_robot_compensates_the_hand_worked_static_load(robot):
    params, dynamics = robot
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, dynamics.n)
        pipeline = Pipeline(dynamics, PipelineConfig())
        results = _run(pipeline, dynamics, _still(q), 1.0, 1.3,
                       load=lambda q: _static_load(params, dynamics, q))
        assert all(r.fault is None and not r.collision for r in results)
        compensated = np.array([r.compensated for r in results])
        np.testing.assert_allclose(compensated, 0.0, atol=1e-9)
        # The weight is not small: compensation removed something real.
        assert np.linalg.norm(_static_load(params, dynamics, q)[:3]) > 80.0


def test_smooth_motion_compensates_to_a_small_residual_without_collision(robot):
    params, dynamics = robot
    motion = _sinusoids(dynamics.n, seed=2)
    pipeline = Pipeline(dynamics, PipelineConfig())
    results = _run(pipeline, dynamics, motion, 1.0, 3.0)
    assert all(r.fault is None for r in results)
    assert not any(r.collision for r in results)
    compensated = np.array([r.compensated for r in results])
    rms = np.sqrt(np.mean(compensated ** 2, axis=0))
    assert np.all(rms[:3] < 0.02), rms
    assert np.all(rms[3:] < 0.005), rms
    # The inertial part was real: ignoring q̈ would leave more than that.
    inertial = np.array([dynamics.sensor_wrench(*motion(r.stamp))
                         - dynamics.sensor_wrench(*motion(r.stamp)[:2], np.zeros(dynamics.n))
                         for r in results])
    assert np.max(np.sqrt(np.mean(inertial ** 2, axis=0))[:3]) > 0.05


def _push(dynamics, link, local_point, start, duration, magnitude, direction, wander=0.3):
    """Return the extra wrench of a push on ``link`` at ``local_point`` and its truth."""
    direction = direction / np.linalg.norm(direction)
    e1 = np.cross(direction, [0.3, -0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(direction, e1)

    def force_at(t):
        tau = t - start
        d = direction + wander * (math.sin(20.0 * tau) * e1 + (1.0 - math.cos(15.0 * tau)) * e2)
        return magnitude * d / np.linalg.norm(d)

    def point_at(q):
        return _transform(dynamics.sensor_M_links(q)[link], local_point)

    def extra(t, q):
        if not start <= t < start + duration:
            return np.zeros(6)
        force = force_at(t)
        return np.concatenate((force, np.cross(point_at(q), force)))
    return extra, point_at


def _local_point(dynamics, link, offset):
    skeleton = dynamics.skeletons[link]
    return 0.5 * (skeleton[-2] + skeleton[-1]) + np.asarray(offset)


def test_push_during_motion_is_detected_at_once_and_located(robot):
    params, dynamics = robot
    motion = _sinusoids(dynamics.n, seed=3)
    link = 2
    local = _local_point(dynamics, link, [0.0, 0.03, 0.02])
    start, duration = 1.5005, 0.3
    extra, point_at = _push(dynamics, link, local, start, duration, 100.0,
                            np.array([0.3, 1.0, -0.4]))
    pipeline = Pipeline(dynamics, PipelineConfig())
    results = _run(pipeline, dynamics, motion, 1.0, 2.0, extra=extra)
    stamps = np.array([r.stamp for r in results])
    first_push = int(np.argmax(stamps >= start))
    assert not any(r.collision for r in results[:first_push])
    onsets = [i for i, r in enumerate(results) if r.onset]
    assert onsets and onsets[0] - first_push <= 3
    during = [r for r in results if start + 0.05 <= r.stamp < start + duration]
    assert all(r.collision for r in results[onsets[0]:first_push + int(duration / 0.001)])
    errors = []
    for r in during:
        assert r.contact is not None
        assert r.contact.link == link
        errors.append(np.linalg.norm(r.contact.point - point_at(motion(r.stamp)[0])))
    assert max(errors) < 0.002, max(errors)
    # Released after the push.
    assert not results[-1].collision


def test_small_push_missed_by_the_immediate_stage_is_caught_after_the_lookahead(
        paper_params):
    # A very cautious jerk bound (the motion's jerk is up to 53 rad/s^3): the immediate
    # stage's thresholds widen by several N and N m.
    dynamics, pipeline = _setup(paper_params, joint_state=JointStateConfig(max_jerk=2000.0))
    motion = _sinusoids(dynamics.n, seed=4, amplitude=(0.03, 0.04), omega=(9.0, 11.0))
    # 2 N nearly along z on link 1, near the axis: little moment, so only the force channel
    # (nominal 0.49 N) can see it.
    link = 1
    local = np.array([0.01, 0.0, -0.05])
    start = 1.4685
    extra, _ = _push(dynamics, link, local, start, 0.2, 2.0, np.array([0.05, 0.0, 1.0]),
                     wander=0.0)
    results = _run(pipeline, dynamics, motion, 1.0, 1.7, extra=extra)
    stamps = np.array([r.stamp for r in results])
    first_push = int(np.argmax(stamps >= start))
    assert not any(r.collision for r in results[:first_push])
    # The scenario: the immediate stage alone does not see this push at its start.
    immediate = [bool(np.any(np.abs(r.compensated) > r.thresholds))
                 for r in results[first_push:first_push + 5]]
    assert not any(immediate)
    lookahead = pipeline.predictor.lookahead
    detected = [r.stamp for r in results[first_push:] if r.collision]
    assert detected and detected[0] - start <= lookahead + 0.005
    assert all(r.collision for r in results if start + lookahead + 0.005 < r.stamp
               < start + 0.2)


# The brisk sinusoids' jerk (A ω³, up to 165 rad/s^3): the bound the config must declare.
BRISK = JointStateConfig(max_jerk=170.0)


def test_brisk_motion_raises_no_false_collision(paper_params):
    # A smooth 2 Hz motion with q̈ up to ~12 rad/s² and no contact at all.
    dynamics, pipeline = _setup(paper_params, joint_state=BRISK)
    motion = _sinusoids(dynamics.n, seed=4, amplitude=(0.05, 0.06), omega=(12.0, 14.0))
    results = _run(pipeline, dynamics, motion, 1.0, 1.7)
    warm = [r for r in results if r.stamp > 1.1]  # leave out the start-up transient
    assert all(r.fault is None for r in warm)
    flagged = [round(r.stamp, 5) for r in warm if r.collision]
    assert not flagged, f'{len(flagged)} samples flagged, from {flagged[0]} s'


def _still_paper(paper_params, **config):
    dynamics, pipeline = _setup(paper_params, **config)
    q = np.array([-math.pi / 6, -math.pi / 6, -math.pi / 4])
    names = dynamics.description.joint_names
    return dynamics, pipeline, q, names


def _static_wrench(dynamics, q):
    return dynamics.sensor_wrench(q, np.zeros(len(q)), np.zeros(len(q)))


def test_no_joint_states_is_a_fail_safe_collision(paper_params):
    for fail_safe in (True, False):
        dynamics, pipeline, q, _ = _still_paper(paper_params, fail_safe=fail_safe)
        result = pipeline.process(1.0, _static_wrench(dynamics, q))
        assert result.collision is fail_safe
        assert isinstance(result.fault, str) and result.fault
        assert result.compensated is None


@pytest.mark.parametrize('fail_safe', [True, False])
def test_stale_joint_states_are_a_fail_safe_collision(paper_params, fail_safe):
    dynamics, pipeline, q, names = _still_paper(paper_params, fail_safe=fail_safe)
    timeout = pipeline.config.joint_state.timeout
    for k in range(20):
        assert pipeline.add_joint_state(1.0 + 0.002 * k, names, q, np.zeros(3)) is None
    latest = 1.0 + 0.002 * 19
    fresh = pipeline.process(latest + 0.5 * timeout, _static_wrench(dynamics, q))
    assert fresh.fault is None and not fresh.collision
    stale = pipeline.process(latest + timeout + 0.002, _static_wrench(dynamics, q))
    assert isinstance(stale.fault, str) and stale.fault
    assert stale.collision is fail_safe
    assert stale.compensated is None


@pytest.mark.parametrize('bad', [math.nan, math.inf])
def test_non_finite_wrench_is_a_fail_safe_collision(paper_params, bad):
    dynamics, pipeline, q, _ = _still_paper(paper_params)
    results = _run(pipeline, dynamics, _still(q), 1.0, 1.1)
    assert not results[-1].collision
    wrench = _static_wrench(dynamics, q)
    wrench[4] = bad
    result = pipeline.process(results[-1].stamp + 0.001, wrench)
    assert result.collision
    assert isinstance(result.fault, str) and result.fault


def test_saturated_reading_is_a_collision(paper_params):
    saturation = np.array([200.0, 200.0, 200.0, 20.0, 20.0, 20.0])
    dynamics, pipeline, q, _ = _still_paper(paper_params, saturation=saturation)
    results = _run(pipeline, dynamics, _still(q), 1.0, 1.1)
    assert not any(r.collision for r in results)
    wrench = _static_wrench(dynamics, q)
    wrench[2] = -saturation[2]
    result = pipeline.process(results[-1].stamp + 0.001, wrench)
    assert result.collision
    assert isinstance(result.fault, str) and result.fault


def test_wrench_in_another_frame_is_refused(paper_params):
    dynamics, pipeline, q, names = _still_paper(paper_params, sensor_frame_id='ft_sensor')
    for k in range(20):
        pipeline.add_joint_state(1.0 + 0.002 * k, names, q, np.zeros(3))
    wrench = _static_wrench(dynamics, q)
    good = pipeline.process(1.03, wrench, 'ft_sensor')
    assert good.fault is None and not good.collision
    bad = pipeline.process(1.031, wrench, 'base_link')
    assert isinstance(bad.fault, str) and 'base_link' in bad.fault
    assert bad.collision  # fail-safe: the reading cannot be judged
    assert pipeline.process(1.032, wrench, 'ft_sensor').fault is None


@pytest.mark.parametrize('back', [1.0, 0.3])
def test_time_jumping_back_resets_and_later_samples_are_judged(paper_params, back):
    dynamics, pipeline = _setup(paper_params)
    motion = _sinusoids(3, seed=5)
    before = _run(pipeline, dynamics, motion, 2.0, 2.3)
    assert all(r.fault is None and not r.collision for r in before)
    last = before[-1].stamp
    # Both streams start over `back` seconds earlier (a replayed bag, a restarted sim).
    restart = last - back
    after = _run(pipeline, dynamics, motion, restart, restart + 0.2, strict=False)
    settled = [r for r in after if r.stamp > restart + 0.02]
    assert all(r.fault is None for r in settled)
    assert not any(r.collision for r in settled)
    compensated = np.array([r.compensated for r in settled])
    assert np.all(np.sqrt(np.mean(compensated ** 2, axis=0)) < [0.02] * 3 + [0.005] * 3)


def test_time_jumping_back_by_more_than_the_timeout_resets(paper_params):
    dynamics, pipeline = _setup(paper_params)
    timeout = pipeline.config.joint_state.timeout
    motion = _sinusoids(3, seed=6)
    before = _run(pipeline, dynamics, motion, 2.0, 2.3)
    restart = before[-1].stamp - 1.5 * timeout
    names = dynamics.description.joint_names
    # The joint states' stream jumps back first, then the wrenches'.
    results = []
    for k in range(80):
        t = restart + 0.001 * k
        q, dq, ddq = motion(t)
        if k % 2 == 0:
            pipeline.add_joint_state(t, names, q, dq)
        results.append(pipeline.process(t + 0.0001, dynamics.sensor_wrench(q, dq, ddq)))
    # Unknown during the warm-up after the reset (fail-safe), judged normally after it.
    assert all(r.collision for r in results[:5])
    judged = results[int(WARM_UP / 0.001) + 2:]
    assert all(r.fault is None for r in judged), [r.fault for r in judged if r.fault][:1]
    assert not any(r.collision for r in judged)


def test_repeated_wrench_stamp_is_a_fault_not_a_crash(paper_params):
    dynamics, pipeline, q, _ = _still_paper(paper_params)
    results = _run(pipeline, dynamics, _still(q), 1.0, 1.1)
    stamp = results[-1].stamp
    wrench = _static_wrench(dynamics, q)
    repeated = pipeline.process(stamp, wrench)
    assert isinstance(repeated.fault, str) and repeated.fault
    following = pipeline.process(stamp + 0.001, wrench)
    assert following.fault is None and not following.collision
    np.testing.assert_allclose(following.compensated, 0.0, atol=1e-9)


def test_tare_removes_a_constant_bias(paper_params):
    tare_samples = 60
    dynamics, pipeline, q, names = _still_paper(paper_params, tare_samples=tare_samples)
    bias = np.array([0.2, -0.15, 0.3, 0.02, -0.03, 0.01])  # below the thresholds
    load = lambda q: _static_wrench(dynamics, q) + bias  # noqa: E731
    before = _run(pipeline, dynamics, _still(q), 1.0, 1.1, load=load)
    np.testing.assert_allclose(before[-1].compensated, bias, atol=1e-9)
    assert pipeline.start_tare() is None
    assert isinstance(pipeline.start_tare(), str)  # one at a time
    t = before[-1].stamp
    results = []
    for k in range(1, 3 * tare_samples):
        if k % 2 == 0:
            pipeline.add_joint_state(t + 0.001 * k - 0.0003, names, q, np.zeros(3))
        results.append(pipeline.process(t + 0.001 * k, load(q)))
    outcomes = [(i, r.tare) for i, r in enumerate(results) if r.tare is not None]
    assert len(outcomes) == 1
    index, (success, message) = outcomes[0]
    assert success and isinstance(message, str)
    # The samples count as they settle: the last one a look-ahead (10-20 ms) after it came.
    assert tare_samples - 1 <= index < tare_samples + 30
    np.testing.assert_allclose(pipeline.bias, bias, atol=1e-9)
    for r in results[index + 1:]:
        np.testing.assert_allclose(r.compensated, 0.0, atol=1e-9)
        assert not r.collision


def test_tare_is_refused_during_a_collision(paper_params):
    dynamics, pipeline, q, _ = _still_paper(paper_params)
    push = np.concatenate(([0.0, 30.0, 0.0], np.cross([0.1, 0.0, 0.3], [0.0, 30.0, 0.0])))
    results = _run(pipeline, dynamics, _still(q), 1.0, 1.1,
                   extra=lambda t, q: push if t > 1.05 else np.zeros(6))
    assert results[-1].collision
    reason = pipeline.start_tare()
    assert isinstance(reason, str) and reason
    assert not pipeline.tare.running
    np.testing.assert_allclose(pipeline.bias, 0.0)


def test_debounce_and_thresholds_come_from_the_config(paper_params):
    # Two 1 kHz samples of a force along z: 1.5 N lies about 1.7 nominal thresholds beyond
    # the immediate check's (widened, ~0.67 N at rest), so its one interval counts over the
    # 2 ms debounce and the flag rises; 0.6 N is under the immediate threshold and only
    # 0.2 thresholds over the settled one: 1.4 ms of evidence, no flag; with the debounce
    # at 0 it flags at once.
    for force, debounce, expected in ((1.5, 0.002, True), (0.6, 0.002, False),
                                      (0.6, 0.0, True)):
        detection = DetectionConfig(debounce_time=debounce)
        dynamics, pipeline, q, _ = _still_paper(
            paper_params, detection=detection, joint_state=JointStateConfig())
        start = 1.05

        def blip(t, q, start=start, force=force):
            if start <= t < start + 0.0015:
                return np.array([0.0, 0.0, force, 0.0, 0.0, 0.0])
            return np.zeros(6)
        results = _run(pipeline, dynamics, _still(q), 1.0, 1.1, extra=blip)
        assert sum(start <= r.stamp < start + 0.0015 for r in results) == 2
        assert any(r.collision for r in results) is expected, (force, debounce)


@pytest.mark.parametrize('joint_period', [0.002, 0.01])
def test_one_sample_spike_never_flags_whatever_its_phase(paper_params, joint_period):
    # A spike on one 1 kHz sample, a hundred thresholds high, must not raise the flag,
    # wherever it falls relative to the joint states (100 Hz joint states are within the
    # timeout).
    for phase in range(10):
        dynamics, pipeline, q, _ = _still_paper(paper_params)
        spike_at = 1.1 + 0.001 * phase + WRENCH_OFFSET

        def spike(t, q, spike_at=spike_at):
            if abs(t - spike_at) < 1e-6:
                return np.array([0.0, 50.0, 0.0, 0.0, 0.0, 0.0])
            return np.zeros(6)
        results = _run(pipeline, dynamics, _still(q), 1.0, 1.2, extra=spike,
                       joint_period=joint_period)
        # (at 100 Hz the noise of the first eight joint states is measured by 1.08 s)
        judged = [r for r in results if r.stamp > 1.09]
        assert all(r.fault is None for r in judged)
        assert any(abs(r.stamp - spike_at) < 1e-6 for r in judged)
        flagged = [r.stamp for r in judged if r.collision]
        assert not flagged, f'spike at {spike_at:.5f} s flagged {len(flagged)} samples'


def test_starting_while_the_robot_moves_briskly_raises_no_false_collision(paper_params):
    # The detector starts (or restarts) while the robot is already moving: every sample it
    # judges (no fault) must be judged right; samples it cannot judge are faults.
    dynamics, pipeline = _setup(paper_params, joint_state=BRISK)
    motion = _sinusoids(dynamics.n, seed=4, amplitude=(0.05, 0.06), omega=(12.0, 14.0))
    results = _run(pipeline, dynamics, motion, 1.0, 1.3)
    judged = [r for r in results if r.fault is None]
    assert len(judged) > 250
    flagged = [round(r.stamp, 5) for r in judged if r.collision]
    assert not flagged, f'{len(flagged)} judged samples flagged, from {flagged[0]} s'


def test_held_widening_grows_at_the_jerk_bound_set_at_run_time(paper_params):
    # Past the newest joint state the widening grows by |B| J per s of age (row sums of |B|,
    # B the load's sensitivity to q̈ at that state): a new jerk bound applies from the next
    # sample on, also to a joint state already held (its path evaluated before the change).
    dynamics, pipeline = _setup(paper_params)
    _, reference = _setup(paper_params)
    motion = _sinusoids(dynamics.n, seed=3)
    for each in (pipeline, reference):
        _run(each, dynamics, motion, 1.0, 1.2)
    newest = pipeline.predictor.latest_stamp
    first = newest + 0.0003
    for each in (pipeline, reference):
        each.process(first, dynamics.sensor_wrench(*motion(first)))
    jerk = JointStateConfig().max_jerk
    faster = PipelineConfig(joint_state=JointStateConfig(max_jerk=3.0 * jerk))
    pipeline.reconfigure(faster)
    stamp = newest + 0.0015
    widened, nominal = (each.process(stamp, dynamics.sensor_wrench(*motion(stamp))).thresholds
                        for each in (pipeline, reference))
    growth = np.abs(dynamics.acceleration_map(motion(newest)[0])).sum(axis=1)
    np.testing.assert_allclose(widened - nominal, growth * 2.0 * jerk * 0.0015, rtol=1e-9)
