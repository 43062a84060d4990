"""The simulated cell: motion cycle, sensor physics, pushes, noise, clocks and the ROS node."""

from dataclasses import replace
import os
import time

from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.sim.cell import CellConfig
from collision_detector.sim.cell import contact_distance
from collision_detector.sim.cell import Push
from collision_detector.sim.cell import SimulatedCell
from collision_detector.sim.cell import SURFACE_RADIUS
from collision_detector.sim.cell import table2_pushes
from collision_detector.sim.trajectory import faster_cycle
from collision_detector.sim.trajectory import MotionCycle
from collision_detector.sim.trajectory import multi_sine
from collision_detector.sim.trajectory import peak_jerk
import numpy as np
import pytest

NOISELESS = CellConfig(force_noise=0.0, moment_noise=0.0, position_noise=0.0,
                       velocity_noise=0.0)


@pytest.fixture(scope='module')
def dynamics():
    """Return the paper robot's dynamics."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return RobotDynamics(description_from_params(
        load_params_file(os.path.join(root, 'config', 'paper_robot.yaml'))))


@pytest.fixture(scope='module')
def cycle():
    """Return the seed's motion cycle."""
    return MotionCycle()


@pytest.fixture(scope='module')
def pushes(dynamics, cycle):
    """Return the ten benchmark pushes."""
    return table2_pushes(dynamics, cycle)


def _segment_distance(point, skeleton):
    """Return the distance (m) of a point from a polyline, and the nearest polyline point."""
    best = (np.inf, None)
    for start, end in zip(skeleton[:-1], skeleton[1:]):
        axis = end - start
        s = start + np.clip((point - start) @ axis / (axis @ axis), 0.0, 1.0) * axis
        best = min(best, (float(np.linalg.norm(point - s)), s), key=lambda x: x[0])
    return best


@pytest.mark.parametrize('motion', [
    MotionCycle(),
    MotionCycle(targets=(0.4, 0.0, -1.2, 0.25, -0.1), accelerations=(0.5, 1.0, 0.8, 0.3, 2.0),
                blend=0.03, hold=0.5),
])
def test_trajectory_is_exact_and_consistent(motion):
    targets = np.array(motion.targets)
    a = np.array(motion.accelerations)
    q, dq, ddq = motion.state(motion.move_duration)
    np.testing.assert_allclose(q, targets, atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-12)
    q_hold, _, _ = motion.state(np.linspace(motion.move_duration, motion.return_start, 7))
    np.testing.assert_allclose(q_hold, np.tile(targets, (7, 1)), atol=1e-12)
    for t in (motion.period - 1e-9, motion.period, 4 * motion.period - motion.hold / 2):
        q, dq, ddq = motion.state(t)
        np.testing.assert_allclose(q, 0.0, atol=1e-12)
        np.testing.assert_allclose(dq, 0.0, atol=1e-12)

    step = 1e-4
    t = np.arange(0.0, motion.period + step / 2, step)
    q, dq, ddq = motion.state(t)
    # dq is the integral of ddq and q of dq (trapezoid error: step^2 jump of jerk per kink).
    dq_int = np.vstack((np.zeros(motion.n),
                        np.cumsum(0.5 * (ddq[1:] + ddq[:-1]) * step, axis=0)))
    q_int = np.vstack((np.zeros(motion.n), np.cumsum(0.5 * (dq[1:] + dq[:-1]) * step, axis=0)))
    np.testing.assert_allclose(dq_int, dq, rtol=0.0, atol=2e-7)
    np.testing.assert_allclose(q_int, q, rtol=0.0, atol=2e-7)
    moving = targets != 0.0
    np.testing.assert_allclose(np.abs(ddq).max(axis=0)[moving], a[moving], rtol=1e-12)
    np.testing.assert_allclose(np.abs(ddq).max(axis=0)[~moving], 0.0)
    jerk = np.abs(np.diff(ddq, axis=0)).max(axis=0) / step
    assert np.all(jerk <= 2.0 * a / motion.blend * (1.0 + 1e-6))
    assert np.all(jerk[moving] > 0.99 * 2.0 * a[moving] / motion.blend)
    # scalar and vector evaluation agree
    np.testing.assert_allclose(motion.state(t[1234])[2], ddq[1234])


def test_trajectory_rejects_bad_cycles():
    with pytest.raises(ValueError):
        MotionCycle(targets=(0.1, 0.2), accelerations=(1.0,))
    with pytest.raises(ValueError):
        MotionCycle(targets=(0.1,), accelerations=(-1.0,))
    with pytest.raises(ValueError):
        MotionCycle(targets=(1e-5,), accelerations=(1.0,))


def test_free_motion_reads_the_robot_load(dynamics, cycle):
    cell = SimulatedCell(dynamics, cycle, (), NOISELESS)
    s = cell.samples(0.0, cycle.period)
    assert np.all(s.push_index == -1) and np.all(s.force == 0.0)
    for i in range(0, s.wrench_stamps.size, 37):
        np.testing.assert_allclose(s.wrenches[i], dynamics.sensor_wrench(s.q[i], s.dq[i],
                                                                         s.ddq[i]), atol=1e-12)
    q, dq, _ = cycle.state(s.joint_stamps)
    np.testing.assert_array_equal(s.joint_positions, q)
    np.testing.assert_array_equal(s.joint_velocities, dq)
    # the motion loads the sensor: the reading changes with the state
    assert np.ptp(s.wrenches[:, 3:], axis=0).max() > 0.5


def test_pushes_add_the_external_wrench_into_the_surface(dynamics, cycle, pushes):
    cell = SimulatedCell(dynamics, cycle, pushes, NOISELESS)
    for index, push in enumerate(pushes):
        s = cell.samples(push.onset - 0.01, push.release + 0.01)
        on = s.push_index == index
        assert np.all(on == push.active(s.wrench_stamps))
        assert np.all(s.link[on] == push.link) and np.all(s.link[~on] == -1)
        for i in np.flatnonzero(on):
            external = s.wrenches[i] - dynamics.sensor_wrench(s.q[i], s.dq[i], s.ddq[i])
            force, point = s.force[i], s.point[i]
            np.testing.assert_allclose(external, np.concatenate((force, np.cross(point, force))),
                                       atol=1e-10)
            np.testing.assert_allclose(np.linalg.norm(external[:3]), np.linalg.norm(force),
                                       rtol=0.0, atol=1e-10)
            # the contact stays on the link's surface, 0.04 m from its skeleton
            placement = dynamics.sensor_M_links(s.q[i])[push.link]
            in_link = placement[:3, :3].T @ (point - placement[:3, 3])
            np.testing.assert_allclose(in_link, push.point, atol=1e-12)
        np.testing.assert_allclose(s.wrenches[~on], [dynamics.sensor_wrench(*x) for x in zip(
            s.q[~on], s.dq[~on], s.ddq[~on])], atol=1e-12)
        distance, nearest = _segment_distance(push.point, dynamics.skeletons[push.link])
        assert distance == pytest.approx(SURFACE_RADIUS, abs=1e-12)
        # into the surface at the start of the push: F . outward normal < 0
        first = np.flatnonzero(on)[0]
        placement = dynamics.sensor_M_links(s.q[first])[push.link]
        outward = placement[:3, :3] @ (push.point - nearest) / SURFACE_RADIUS
        assert s.force[first] @ outward < -0.3 * np.linalg.norm(s.force[first])
        # full magnitude between rise and fall, smooth rise from zero
        magnitudes = np.linalg.norm(s.force[on], axis=1)
        middle = (s.wrench_stamps[on] > push.onset + push.rise) & (
            s.wrench_stamps[on] < push.release - push.rise)
        np.testing.assert_allclose(magnitudes[middle], 100.0, rtol=1e-12)
        assert magnitudes[0] < 5.0 and np.all(np.diff(magnitudes[:15]) > 0.0)


def test_table2_pushes(dynamics, cycle, pushes):
    assert len(pushes) == 10
    distances = np.array([contact_distance(dynamics, cycle, p) for p in pushes])
    assert np.all((distances >= 0.15) & (distances <= 0.6))
    assert distances.min() < 0.16 and distances.max() > 0.57
    assert np.all(np.diff(distances) > 0.0)
    assert {p.link for p in pushes} == {0, 1, 2, 3}
    assert all(p.magnitude == 100.0 for p in pushes)
    for i, push in enumerate(pushes):
        assert i * cycle.period < push.onset and push.release < (i + 1) * cycle.period
    phases = [cycle.phase(p.onset) for p in pushes]
    assert {'moving out', 'moving back', 'holding at target', 'holding at zero'} <= set(phases)
    # some pushes come while joints accelerate, some while they decelerate
    signs = set()
    for push in pushes:
        _, dq, ddq = cycle.state(push.onset)
        signs.update(np.sign(dq * ddq)[(np.abs(dq) > 1e-9) & (np.abs(ddq) > 1e-9)])
    assert signs == {-1.0, 1.0}
    # directions are Table 2's
    np.testing.assert_allclose(pushes[0].direction, (92.687, 10.349, 36.083))


def test_push_direction_wanders_within_its_bound():
    push = Push(link=3, point=np.zeros(3), direction=np.array([0.0, 3.0, 4.0]), onset=1.0,
                duration=2.0, wander_deg=8.0, wander_seed=3)
    t = np.linspace(1.05, 2.95, 2000)
    force = push.force(t)
    np.testing.assert_allclose(np.linalg.norm(force, axis=1), 100.0, rtol=1e-12)
    angles = np.degrees(np.arccos(np.clip(force @ np.array([0.0, 0.6, 0.8]) / 100.0, -1, 1)))
    assert angles.max() <= 8.0 + 1e-9 and angles.max() > 2.0
    np.testing.assert_array_equal(push.force(np.array([0.5, 1.0, 3.0, 3.5])), 0.0)


def test_overlapping_pushes_are_refused(dynamics, cycle):
    first = Push(link=1, point=np.zeros(3), direction=np.ones(3), onset=1.0)
    with pytest.raises(ValueError):
        SimulatedCell(dynamics, cycle, (first, replace(first, onset=1.2)))
    with pytest.raises(ValueError):
        SimulatedCell(dynamics, cycle, (replace(first, link=4),))


def test_noise_statistics(dynamics, cycle):
    config = CellConfig(seed=7)
    s = SimulatedCell(dynamics, cycle, (), config).samples(0.0, 20.0)
    truth = np.array([dynamics.sensor_wrench(*x) for x in zip(s.q, s.dq, s.ddq)])
    np.testing.assert_allclose(np.std(s.wrenches - truth, axis=0),
                               [0.05] * 3 + [0.002] * 3, rtol=0.1)
    assert np.abs(np.mean(s.wrenches - truth, axis=0)[:3]).max() < 0.005
    q, dq, _ = cycle.state(s.joint_stamps)
    np.testing.assert_allclose(np.std(s.joint_positions - q, axis=0), 1e-6, rtol=0.1)
    np.testing.assert_allclose(np.std(s.joint_velocities - dq, axis=0), 2e-4, rtol=0.1)
    # reproducible, and the seed matters
    again = SimulatedCell(dynamics, cycle, (), config).samples(0.0, 20.0)
    np.testing.assert_array_equal(again.wrenches, s.wrenches)
    other = SimulatedCell(dynamics, cycle, (), replace(config, seed=8)).samples(0.0, 1.0)
    assert not np.allclose(other.wrenches, s.wrenches[:other.wrenches.shape[0]])


@pytest.mark.parametrize('rate_error', [0.0, 2e-5])
def test_clocks_are_unrelated(dynamics, cycle, rate_error):
    config = replace(NOISELESS, wrench_rate_error=rate_error)
    s = SimulatedCell(dynamics, cycle, (), config).samples(0.0, 30.0)
    np.testing.assert_allclose(np.diff(s.joint_stamps), 1.0 / 500.0, rtol=1e-9)
    np.testing.assert_allclose(np.diff(s.wrench_stamps), 1.0 / (1000.0 * (1.0 + rate_error)),
                               rtol=1e-9)
    assert s.wrench_stamps.size == pytest.approx(2 * s.joint_stamps.size, abs=2)
    assert not set(s.wrench_stamps.tolist()) & set(s.joint_stamps.tolist())
    # offset of the wrench clock from the joint-state clock's 1 ms grid: 0.37 ms, constant
    # on a true clock, drifting by 30 s * rate_error (s) with the rate error
    offset = s.wrench_stamps - 1e-3 * np.arange(s.wrench_stamps.size)
    np.testing.assert_allclose(offset[0], 0.37e-3, atol=1e-12)
    assert np.ptp(offset) == pytest.approx(30.0 * rate_error, rel=1e-3, abs=1e-12)


def test_run_yields_time_ordered_events(dynamics, cycle, pushes):
    cell = SimulatedCell(dynamics, cycle, pushes[:1], replace(CellConfig(), velocities=False))
    events = list(cell.run(1.5, chunk=0.4))
    stamps = [e[1] for e in events]
    assert stamps == sorted(stamps)
    joints = [e for e in events if e[0] == 'joint_state']
    wrenches = [e for e in events if e[0] == 'wrench']
    assert len(joints) == 750 and len(wrenches) == 1500
    assert all(e[2] == ('joint1', 'joint2', 'joint3') and e[4] is None for e in joints)
    contact = [e[3] for e in wrenches if e[3].in_contact]
    assert len(contact) == 400 and all(t.push_index == 0 and t.link == 0 for t in contact)
    truth = contact[200]
    np.testing.assert_allclose(truth.wrench, np.concatenate(
        (truth.force, np.cross(truth.point, truth.force))))
    assert not wrenches[0][3].in_contact and np.all(wrenches[0][3].wrench == 0.0)
    # chunking does not change the streams' samples
    whole = cell.samples(0.0, 1.5)
    np.testing.assert_array_equal([e[1] for e in wrenches], whole.wrench_stamps)


def test_ten_cycles_generate_fast(dynamics, cycle, pushes):
    cell = SimulatedCell(dynamics, cycle, pushes)
    start = time.perf_counter()
    s = cell.samples(0.0, 10 * cycle.period)
    elapsed = time.perf_counter() - start
    assert s.wrench_stamps.size > 90000
    assert set(np.unique(s.push_index)) == set(range(-1, 10))
    assert elapsed < 20.0


def test_cell_node_publishes_both_streams(monkeypatch):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    import rclpy
    from geometry_msgs.msg import PointStamped
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from collision_detector.sim.cell_node import SimulatedCellNode

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        cell_node = SimulatedCellNode(context=context, parameter_overrides=[
            Parameter('seed', value=3)])
        listener = rclpy.create_node('sim_listener', context=context)
        received = {'wrench': [], 'joint_states': [], 'truth': [], 'point': []}
        listener.create_subscription(WrenchStamped, 'wrench', received['wrench'].append, 1000)
        listener.create_subscription(JointState, 'joint_states', received['joint_states'].append,
                                     1000)
        listener.create_subscription(WrenchStamped, 'simulated_cell/ground_truth',
                                     received['truth'].append, 1000)
        listener.create_subscription(PointStamped, 'simulated_cell/true_contact_point',
                                     received['point'].append, 1000)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(cell_node)
        executor.add_node(listener)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(received['joint_states']) < 1000:
            executor.spin_once(timeout_sec=0.01)
        executor.shutdown()
        cell_node.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)

    joints, wrenches = received['joint_states'], received['wrench']
    assert len(joints) >= 1000

    def period(messages):
        stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                           for m in messages])
        return float(np.median(np.diff(stamps)))

    # The cell's rates, from the stamps (a busy machine may drop some of either stream).
    assert period(wrenches) == pytest.approx(0.001, rel=1e-3)
    assert period(joints) == pytest.approx(0.002, rel=1e-3)
    assert wrenches[-1].header.frame_id == 'ft_sensor'
    assert joints[-1].name == ['joint1', 'joint2', 'joint3'] and len(joints[-1].velocity) == 3
    assert len(received['truth']) > 0
    # the first push (at 0.5 s) has come and gone: its true contact point was published
    assert len(received['point']) > 100
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in joints}
    assert not stamps & {(m.header.stamp.sec, m.header.stamp.nanosec) for m in wrenches}


def test_multi_sine_is_consistent_and_within_its_band_and_speed():
    motion = multi_sine(np.linspace(-0.5, 0.5, 6), seed=2)
    frequencies = np.asarray(motion.frequencies)
    assert frequencies.shape == (6, 3)
    assert np.all((frequencies >= 0.1) & (frequencies <= 0.6))
    t = np.linspace(0.0, 12.0, 120001)
    q, dq, ddq = motion.state(t)
    step = t[1] - t[0]
    # Each is the derivative of the one before (central differences).
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * step), dq[1:-1], atol=1e-7)
    np.testing.assert_allclose((dq[2:] - dq[:-2]) / (2 * step), ddq[1:-1], atol=1e-6)
    assert np.max(np.abs(dq)) <= 1.2 + 1e-12
    assert np.max(np.abs(dq)) > 0.9  # the three sinusoids do line up now and then
    jerk = np.diff(ddq, axis=0) / step
    assert np.max(np.abs(jerk)) <= motion.jerk_bound()
    np.testing.assert_allclose(q.mean(axis=0), motion.centre, atol=0.2)
    q0, dq0, ddq0 = motion.state(3.0)
    np.testing.assert_allclose(q0, q[30000], atol=1e-12)


@pytest.mark.parametrize('factor', [2.0, 3.0])
def test_faster_cycle_scales_accelerations_and_jerk_and_still_reaches_its_targets(factor):
    seed = MotionCycle()
    fast = faster_cycle(factor)
    np.testing.assert_allclose(fast.accelerations, factor * np.asarray(seed.accelerations))
    assert fast.move_duration < seed.move_duration
    t = np.linspace(0.0, fast.period, 200001)
    q, dq, ddq = fast.state(t)
    np.testing.assert_allclose(np.max(np.abs(ddq), axis=0), fast.accelerations, rtol=1e-3)
    jerk = np.diff(ddq, axis=0) / (t[1] - t[0])
    assert np.max(np.abs(jerk)) == pytest.approx(peak_jerk(fast), rel=1e-3)
    assert peak_jerk(fast) == pytest.approx(factor * peak_jerk(seed))
    hold = int(np.searchsorted(t, fast.move_duration + 0.5 * fast.hold))
    np.testing.assert_allclose(q[hold], fast.targets, atol=1e-12)
    np.testing.assert_allclose(dq[hold], 0.0, atol=1e-12)
