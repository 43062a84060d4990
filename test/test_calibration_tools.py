"""
The offline tools after identification: replay (equal to the node), thresholds, excitation.

Bags are written with rosbags from the simulated cell. Oracles: the node itself over DDS
(replay must publish what it publishes, sample by sample), the cell's truth (which samples a
push is on), the limits an excitation trajectory was asked to respect and its closed form.
"""

import csv
import math
from pathlib import Path
import subprocess
import sys
import time

from collision_detector.bag import JointStateSample, read_bag, write_bag
from collision_detector.config import read_description, read_params_file
from collision_detector.excitation import ConditionObjective, ExcitationTrajectory, Limits
from collision_detector.excitation import optimise, random_trajectory, symmetric_limits
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import dump_params_file, load_params_file
from collision_detector.replay import csv_rows, events, JOINTS_AHEAD, replay
from collision_detector.ros.node import CollisionDetectorNode
from collision_detector.ros.overload import Budget, Lag
from collision_detector.sim.cell import CellConfig, Push, SimulatedCell
from collision_detector.sim.trajectory import MotionCycle
from collision_detector.thresholds import smallest_detected_force
from collision_detector.tools import cli, excitation, replay as replay_tool, tune_thresholds
from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
PAPER = REPO_ROOT / 'config' / 'paper_robot.yaml'
EPOCH = 1000.0
DOMAIN = rh.domain_id(12)


def _record(path, params, motion, duration, pushes=(), seed=0, start=0.0):
    cell = SimulatedCell(RobotDynamics(read_description(params)), motion, pushes,
                         CellConfig(seed=seed))
    write_bag(path, cell.run(start + duration, t_start=start), 'mcap', time_offset=EPOCH)
    return cell


@pytest.fixture(scope='module')
def paper_params():
    return load_params_file(PAPER)


# -- replay equals the node --------------------------------------------------------------

class NodeUnderTest:
    """
    The detector node (in-process) and a driver that records what it publishes.

    ``backlog`` False: the node spins in its own executor thread, as in production, and is
    fed one message at a time. True: the test spins it, only once a burst of messages is
    queued in its subscriptions, so it drains a backlog.
    """

    def __init__(self, context, params, backlog=False):
        self.node = CollisionDetectorNode(
            context=context, namespace='/replayed',
            parameter_overrides=[Parameter(name, value=value) for name, value in params.items()],
            cli_args=['--ros-args', '-r', '/diagnostics:=/replayed/diagnostics'])
        self.driver = rclpy.create_node('driver', namespace='/replayed', context=context)
        self.flags, self.wrenches, self.points = [], [], []
        reliable = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, kind, store in (('collision', Bool, self.flags),
                                   ('compensated_wrench', WrenchStamped, self.wrenches),
                                   ('contact_point', PointStamped, self.points)):
            self.driver.create_subscription(kind, 'collision_detector/' + topic, store.append,
                                            reliable)
        self.wrench_pub = self.driver.create_publisher(WrenchStamped, 'wrench', reliable)
        self.joint_pub = self.driver.create_publisher(JointState, 'joint_states', reliable)
        self.executor = None
        if backlog:
            # The node's wall-clock limits (a wake-up's work budget, the stale limit) are
            # what a replay does not model: out of reach here, a burst is one wake-up.
            self.node._budget = Budget(seconds=60.0)
            self.node._lag = Lag(stale_after=math.inf)
            self.executor = SingleThreadedExecutor(context=context)
            self.executor.add_node(self.node)
        self.spinner = rh.Spinner(context, [self.driver] if backlog else [self.node, self.driver])
        assert rh.wait_for(lambda: self.wrench_pub.get_subscription_count() > 0
                           and self.joint_pub.get_subscription_count() > 0
                           and self.driver.count_publishers(
                               '/replayed/collision_detector/collision') > 0, 10.0)
        time.sleep(0.3)

    def _publish(self, message):
        """Publish one of the bag's messages; return whether it was a wrench."""
        if isinstance(message, JointStateSample):
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = message.sec, message.nanosec
            msg.name = list(message.names)
            msg.position = message.positions.tolist()
            msg.velocity = message.velocities.tolist()
            self.joint_pub.publish(msg)
            return False
        msg = WrenchStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = message.sec, message.nanosec
        msg.header.frame_id = message.frame_id
        w = message.wrench.tolist()
        (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z, msg.wrench.torque.x,
         msg.wrench.torque.y, msg.wrench.torque.z) = w
        self.wrench_pub.publish(msg)
        return True

    def feed(self, recording):
        """Publish the bag's messages in order, each wrench after the last one's reply."""
        sent = 0
        for message in recording.messages:
            if not self._publish(message):
                time.sleep(0.002)  # taken before the next wrench (another topic)
                continue
            sent += 1
            assert rh.wait_for(lambda: len(self.flags) >= sent, 5.0, 0.0002), sent
        time.sleep(0.3)
        return sent

    def feed_backlog(self, recording, burst):
        """
        Queue the bag in bursts of ``burst`` wrenches, then let the node drain each burst.

        A burst holds the joint states its wrenches find queued in a node that is behind:
        up to JOINTS_AHEAD past its last wrench. The node spins only once the burst is
        delivered; the next burst's first joint state is one its first wrench needs (so
        that the order in which the executor serves the two topics does not matter).
        """
        wrenches = [m for m in recording.messages if not isinstance(m, JointStateSample)]
        joint_states = [m for m in recording.messages if isinstance(m, JointStateSample)]
        j = 0
        for first in range(0, len(wrenches), burst):
            chunk = wrenches[first:first + burst]
            assert j == len(joint_states) or joint_states[j].stamp <= (chunk[0].stamp
                                                                       + JOINTS_AHEAD)
            for message in chunk:
                self._publish(message)
            while j < len(joint_states) and (joint_states[j].stamp
                                             <= chunk[-1].stamp + JOINTS_AHEAD):
                self._publish(joint_states[j])
                j += 1
            for publisher in (self.wrench_pub, self.joint_pub):
                assert publisher.wait_for_all_acked(Duration(seconds=10.0))
            sent = first + len(chunk)
            deadline = time.monotonic() + 10.0
            while len(self.flags) < sent and time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.005)
            assert len(self.flags) == sent, (len(self.flags), sent)
        for message in joint_states[j:]:
            self._publish(message)
        self.joint_pub.wait_for_all_acked(Duration(seconds=10.0))
        for _ in range(20):  # the last joint states and what they settle
            self.executor.spin_once(timeout_sec=0.01)
        time.sleep(0.3)
        return len(wrenches)

    def close(self):
        self.spinner.shutdown()
        if self.executor is not None:
            self.node.destroy_node()
            self.executor.shutdown(timeout_sec=0.0)


def _published(node):
    """Return the flags, stamped compensated wrenches and stamped points a node published."""
    wrenches = [(rh.stamp_of(msg), [msg.wrench.force.x, msg.wrench.force.y,
                                    msg.wrench.force.z, msg.wrench.torque.x,
                                    msg.wrench.torque.y, msg.wrench.torque.z])
                for msg in node.wrenches]
    points = [(rh.stamp_of(msg), [msg.point.x, msg.point.y, msg.point.z])
              for msg in node.points]
    return [msg.data for msg in node.flags], wrenches, points


def _expected(rows):
    """Return what a replay says the node publishes, as :func:`_published` does."""
    return ([row.result.collision for row in rows],
            [(row.stamp, row.compensated.tolist()) for row in rows
             if row.compensated is not None],
            [(row.stamp, row.result.contact.point.tolist()) for row in rows
             if row.result.contact is not None])


def _pushed_bag(paper_params, path):
    push = Push(link=3, point=np.array([0.15, 0.0, 0.04]), direction=np.array([0.2, 1.0, 0.3]),
                onset=1.2, magnitude=15.0, duration=0.4)
    _record(path, paper_params, MotionCycle(), 2.4, [push], seed=5)
    return read_bag(path)


def test_replay_publishes_what_the_node_publishes(paper_params, tmp_path):
    """Same bag, same messages in the same order: flags, wrenches and points agree exactly."""
    recording = _pushed_bag(paper_params, tmp_path / 'bag')
    rows = replay(recording, cli.pipeline(paper_params, cli.read_robot(paper_params)))
    assert any(row.active for row in rows) and any(row.result.contact for row in rows)
    with rh.ros_context(DOMAIN) as context:
        node = NodeUnderTest(context, paper_params)
        try:
            sent = node.feed(recording)
        finally:
            node.close()
    assert sent == len(rows)
    assert _published(node) == _expected(rows)


def test_queued_replay_publishes_what_a_node_draining_a_backlog_publishes(
        paper_params, tmp_path):
    """
    A node that finds the messages queued judges each wrench after the joint states ahead.

    Its flags and contact points then differ from the bag-order replay's (the immediate
    prediction is interpolated, not extrapolated, and more samples have settled) and equal
    the queued replay's exactly; the settled compensated wrenches agree in both.
    """
    recording = _pushed_bag(paper_params, tmp_path / 'bag')
    robot = cli.read_robot(paper_params)
    live = replay(recording, cli.pipeline(paper_params, robot))
    queued = replay(recording, cli.pipeline(paper_params, robot), queued=True)
    live_flags, live_wrenches, live_points = _expected(live)
    flags, wrenches, points = _expected(queued)
    assert flags != live_flags and points != live_points
    assert sum(flags) > 0.1 * len(flags)
    both = dict(live_wrenches).keys() & dict(wrenches).keys()
    assert len(both) > 0.9 * len(wrenches)
    assert all(dict(live_wrenches)[k] == dict(wrenches)[k] for k in both)
    with rh.ros_context(DOMAIN) as context:
        node = NodeUnderTest(context, paper_params, backlog=True)
        try:
            sent = node.feed_backlog(recording, burst=100)
        finally:
            node.close()
    assert sent == len(queued)
    assert _published(node) == _expected(queued)


def test_replay_tool_csv_and_plot(paper_params, tmp_path, capsys):
    """The CSV has the contract's columns, one row per wrench, empty fields where none."""
    push = Push(link=3, point=np.array([0.15, 0.0, 0.04]), direction=np.array([0.2, 1.0, 0.3]),
                onset=1.0, magnitude=30.0, duration=0.4)
    _record(tmp_path / 'bag', paper_params, MotionCycle(), 2.5, [push], seed=6)
    out_csv, out_png = tmp_path / 'replay.csv', tmp_path / 'replay.png'
    assert replay_tool.main([str(tmp_path / 'bag'), '--params', str(PAPER), '--csv',
                             str(out_csv), '--plot', str(out_png)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith('1 collision event(s)')
    with open(out_csv, encoding='utf-8') as stream:
        table = list(csv.reader(stream))
    assert table[0] == ['stamp', 'fx', 'fy', 'fz', 'mx', 'my', 'mz', 'collision', 'px', 'py',
                        'pz']
    recording = read_bag(tmp_path / 'bag')
    assert [float(r[0]) for r in table[1:]] == [w.stamp for w in recording.wrenches]
    assert table[1][1:7] == [''] * 6 and table[1][7] == '1'  # before joint states: unsafe
    flagged = [r for r in table[1:] if r[7] == '1' and r[1]]
    # The push (onset 1.0 s) is flagged, and its point is given while flagged.
    assert flagged and 1.0 + EPOCH < float(flagged[0][0]) < 1.02 + EPOCH
    during = [r for r in flagged if 1.05 + EPOCH < float(r[0]) < 1.4 + EPOCH]
    assert during and all(r[8] and r[9] and r[10] for r in during)
    assert out_png.stat().st_size > 10000 and out_png.read_bytes()[:4] == b'\x89PNG'
    # --queued: the rows of the queued replay (the node draining a backlog).
    queued_csv = tmp_path / 'queued.csv'
    assert replay_tool.main([str(tmp_path / 'bag'), '--params', str(PAPER), '--queued',
                             '--csv', str(queued_csv)]) == 0
    expected = replay(recording, cli.pipeline(paper_params, cli.read_robot(paper_params)),
                      queued=True)
    with open(queued_csv, encoding='utf-8') as stream:
        assert stream.read().splitlines()[1:] == list(csv_rows(expected))


# -- thresholds ------------------------------------------------------------------------

def test_tuned_thresholds_no_false_event_and_pushes_found(paper_params, tmp_path, capsys):
    """Tuned on 90 s of free motion; 60 s more of it (other noise) give no event, 3 N do."""
    _record(tmp_path / 'free', paper_params, MotionCycle(), 90.0, seed=11)
    out = tmp_path / 'tuned.yaml'
    assert tune_thresholds.main([str(tmp_path / 'free'), '--params', str(PAPER), '--out',
                                 str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'expected' in printed and 'smallest force flagged at the tip' in printed
    tuned = read_params_file(out)
    thresholds = np.array(tuned['detection.force_threshold'] + tuned['detection.torque_threshold'])
    # Above the noise (σ 0.05 N, 0.002 N m), well below the seed's hand-set values.
    assert np.all(thresholds[:3] > 4 * 0.05) and np.all(thresholds[:3] < 0.4923)
    _record(tmp_path / 'held_out', paper_params, MotionCycle(), 60.0, seed=12, start=90.0)
    rows = replay(read_bag(tmp_path / 'held_out'), cli.pipeline(tuned, cli.read_robot(tuned)))
    assert events(rows) == ()
    # Pushes of 3 N at the tip link and on link 2, in the cycle's every phase.
    pushes = [Push(link=link, point=point, direction=direction, onset=onset, magnitude=3.0,
                   duration=0.5)
              for link, point, direction, onset in (
                  (3, np.array([0.2, 0.0, 0.04]), np.array([0.3, 1.0, 0.2]), 1.3),
                  (2, np.array([0.08, 0.04, 0.0]), np.array([1.0, 0.0, 0.5]), 4.1),
                  (3, np.array([0.1, -0.04, 0.0]), np.array([-0.5, 0.3, 1.0]), 6.8))]
    cell = _record(tmp_path / 'pushed', paper_params, MotionCycle(), 9.0, pushes, seed=13)
    found = events(replay(read_bag(tmp_path / 'pushed'),
                          cli.pipeline(tuned, cli.read_robot(tuned))))
    assert len(found) == len(pushes)
    for event, push in zip(found, cell.pushes):
        assert push.onset + EPOCH < event.start < push.onset + EPOCH + 0.1
    # The smallest force flagged at the tip in any direction is below the pushes'.
    tip = np.array([0.0, 0.0, 0.6])
    assert smallest_detected_force(tip, thresholds)[1] < 3.0


def test_smallest_detected_force_analytic():
    """At the sensor origin only the forces count: the worst direction is (1, 1, 1)/√3."""
    thresholds = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])
    best, worst = smallest_detected_force(np.zeros(3), thresholds)
    assert best == pytest.approx(0.5, rel=0.01)  # 400 sampled directions
    assert worst == pytest.approx(0.5 * np.sqrt(3.0), rel=1e-4)


# -- excitation ------------------------------------------------------------------------

def test_excitation_trajectory_closed_form_and_rest():
    """q̇, q̈ are the derivatives of q; the trajectory starts and ends at rest at the centre."""
    limits = symmetric_limits(3, 1.0, 1.2, 2.5)
    trajectory = random_trajectory(limits, duration=30.0, seed=3)
    t = np.linspace(0.0, 30.0, 300001)
    q, dq, ddq = trajectory.state(t)
    assert np.abs(np.gradient(q, t, axis=0) - dq).max() < 1e-6
    assert np.abs(np.gradient(dq, t, axis=0) - ddq)[10:-10].max() < 1e-5
    for end in (0.0, 30.0 - 1e-9):
        q0, dq0, ddq0 = trajectory.state(end)
        np.testing.assert_allclose(q0, trajectory.center, atol=1e-9)
        np.testing.assert_allclose(np.concatenate((dq0, ddq0)), 0.0, atol=1e-8)
    # Each joint meets its tightest limit, none is exceeded.
    reach, speed, accel = trajectory.peaks(rate=1000.0)
    ratios = np.max([reach / 1.0, speed / 1.2, accel / 2.5], axis=0)
    np.testing.assert_allclose(ratios, 1.0, rtol=0.01)


def test_optimised_excitation_is_better_conditioned(paper_params):
    """The optimiser lowers the condition number of a random start, within the limits."""
    dynamics = RobotDynamics(read_description(paper_params))
    limits = Limits(lower=np.array([-1.0, -0.5, -1.5]), upper=np.array([1.0, 1.5, 1.5]),
                    velocity=np.full(3, 1.0), acceleration=np.full(3, 2.0))
    thresholds = np.array([0.4923] * 3 + [0.05] * 3)
    objective = ConditionObjective(dynamics, thresholds)
    start = random_trajectory(limits, duration=40.0, seed=0)
    best, condition = optimise(dynamics, limits, thresholds, duration=40.0, starts=1,
                               iterations=8, seed=0)
    assert condition < objective(start)
    assert condition == pytest.approx(objective(best))
    reach, speed, accel = best.peaks(rate=500.0)
    np.testing.assert_allclose(best.center, [0.0, 0.5, 0.0])
    assert np.all(reach <= 1.0 * 1.001) and reach[1] <= 1.001
    assert np.all(speed <= 1.001) and np.all(accel <= 2.002)


def test_excitation_tool_writes_a_joint_trajectory(tmp_path, capsys):
    """The YAML is a JointTrajectory message's fields; the CSV has q, q̇, q̈ per joint."""
    prefix = tmp_path / 'excite'
    assert excitation.main(['--params', str(PAPER), '--out', str(prefix), '--duration', '30',
                            '--starts', '1', '--iterations', '2']) == 0
    message = yaml.safe_load((tmp_path / 'excite.yaml').read_text(encoding='utf-8'))
    assert message['joint_names'] == ['joint1', 'joint2', 'joint3']
    points = message['points']
    assert len(points) == 301
    stamps = [p['time_from_start']['sec'] + p['time_from_start']['nanosec'] * 1e-9
              for p in points]
    assert np.all(np.diff(stamps) > 0) and stamps[-1] == pytest.approx(30.0)
    assert all(len(p[key]) == 3 for p in points
               for key in ('positions', 'velocities', 'accelerations'))
    # Every field is the message's own (what `ros2 topic pub` fills it from).
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory(joint_names=message['joint_names'], points=[
        JointTrajectoryPoint(**dict(p, time_from_start=Duration(**p['time_from_start'])))
        for p in points])
    assert msg.header.frame_id == message['header']['frame_id'] == ''
    assert len(msg.points) == 301
    rows = list(csv.reader(open(tmp_path / 'excite.csv', encoding='utf-8')))
    assert rows[0][:2] == ['t', 'q_joint1'] and len(rows[0]) == 10 and len(rows) == 3002


# -- bad input for the other tools -------------------------------------------------------

def _run(module, args):
    done = subprocess.run([sys.executable, '-m', f'collision_detector.tools.{module}', *args],
                          capture_output=True, text=True, timeout=300)
    return done.returncode, done.stderr


@pytest.mark.parametrize('module', ['replay', 'tune_thresholds'])
def test_bad_input_is_one_line(paper_params, tmp_path, module):
    _record(tmp_path / 'short', paper_params, MotionCycle(), 3.0, seed=1)
    bad = tmp_path / 'bad.yaml'
    bad.write_text(dump_params_file(dict(paper_params, **{'links.mass': [1.0, 0.0, 2.0]})),
                   encoding='utf-8')
    out = tmp_path / 'out.yaml'
    cases = [([str(tmp_path / 'short'), '--params', str(bad)], 'links.mass'),
             ([str(tmp_path / 'short'), '--params', str(PAPER), '--joint-states-topic',
               '/arm/joint_states'], '/arm/joint_states'),
             ([str(tmp_path / 'nowhere'), '--params', str(PAPER)], 'no such bag')]
    if module == 'tune_thresholds':
        cases.append(([str(tmp_path / 'short'), '--params', str(PAPER)], 'too little data'))
    for args, expect in cases:
        extra = ['--out', str(out)] if module == 'tune_thresholds' else \
            ['--csv', str(tmp_path / 'out.csv')]
        status, stderr = _run(module, args + extra)
        assert status == 1 and 'Traceback' not in stderr, stderr
        assert len(stderr.strip().splitlines()) == 1 and expect in stderr, stderr
        assert not out.exists() and not (tmp_path / 'out.csv').exists()


def test_excitation_bad_limits_are_one_line(tmp_path):
    status, stderr = _run('excitation', ['--params', str(PAPER), '--out', str(tmp_path / 'x'),
                                         '--lower', '1.0', '--upper', '0.5'])
    assert status == 1 and 'Traceback' not in stderr and '--upper' in stderr
    assert not list(tmp_path.iterdir())


def test_other_storage_and_cell_motion_share_one_reader(paper_params, tmp_path):
    """A sqlite3 bag of an excitation motion replays as its mcap twin does."""
    motion = random_trajectory(symmetric_limits(3, 1.0, 1.0, 2.0), duration=6.0, seed=2)
    cell = SimulatedCell(RobotDynamics(read_description(paper_params)), motion,
                         config=CellConfig(seed=2))
    write_bag(tmp_path / 'a', cell.run(3.0), 'mcap', time_offset=EPOCH)
    write_bag(tmp_path / 'b', cell.run(3.0), 'sqlite3', time_offset=EPOCH)
    a = replay(read_bag(tmp_path / 'a'), cli.pipeline(paper_params, cli.read_robot(paper_params)))
    b = replay(read_bag(tmp_path / 'b'), cli.pipeline(paper_params, cli.read_robot(paper_params)))
    assert [r.result.collision for r in a] == [r.result.collision for r in b]
    assert all((x.compensated is None and y.compensated is None)
               or np.array_equal(x.compensated, y.compensated) for x, y in zip(a, b))
    assert isinstance(motion, ExcitationTrajectory)


def test_extreme_value_thresholds_meet_the_rate_on_gaussian_noise():
    """
    White Gaussian residual: the exact onset rate at the tuned thresholds is within target.

    With debounce 2 ms at 1 kHz and excess_scale 0.5 an axis starts a collision when three
    consecutive samples exceed δ or two exceed 1.5 δ: at most fs (q(δ)^3 + q(1.5 δ)^2) onsets
    per second, q(x) = P(|c| > x) = 2 Q(x / σ). The Gumbel fit's extrapolation must not be
    optimistic (rate above the target), nor absurdly pessimistic.
    """
    from scipy.stats import norm
    from collision_detector.thresholds import calm_statistic, decision_statistic, tune

    rng = np.random.default_rng(0)
    stamps = EPOCH + np.arange(0.0, 300.0, 1e-3)
    sigma = np.array([0.05] * 3 + [0.002] * 3)
    residual = rng.normal(size=(stamps.size, 6)) * sigma
    no_widening = np.zeros_like(residual)
    statistic = decision_statistic(stamps, residual, no_widening, 0.002, 0.5)
    tuning = tune([(stamps, statistic, calm_statistic(residual, no_widening, 0.5))], 0.1, 1.0)
    q = 2.0 * norm.sf(tuning.thresholds / sigma)
    q_fast = 2.0 * norm.sf(1.5 * tuning.thresholds / sigma)
    exact = 3600.0 * 1000.0 * np.sum(q ** 3 + q_fast ** 2)
    assert tuning.rate == pytest.approx(0.1, rel=1e-6)
    assert 1e-4 < exact < 0.1, exact
    assert np.all(tuning.thresholds / sigma < 4.5)
