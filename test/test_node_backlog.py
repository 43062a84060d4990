"""
A node behind its input: the backlog it drains is answered as the samples fed one by one.

The node under test finds each burst of messages queued in its subscriptions (it is spun
only once the burst is delivered) and judges the runs of wrenches that need no joint state
between them together (``Pipeline.process_batch``). A twin node is handed the same messages
one at a time, in the order a node draining a backlog takes them (each wrench after the
joint states stamped up to ``JOINTS_AHEAD`` past it): every flag, compensated wrench and
contact point must be the same bytes, in the same order, and the RViz markers and the
collision's start and end the same.
"""

import copy
import math
import time

from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.replay import JOINTS_AHEAD
from collision_detector.ros import cdr
from collision_detector.ros.node import CollisionDetectorNode
from collision_detector.ros.overload import Budget, Lag
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
import ros_helpers as rh
import test_node as tn

DOMAIN = rh.domain_id(13)
WRENCH_DT = 0.0002  # s: a 5 kHz sensor
JOINT_DT = 0.002  # s: 500 Hz joint states
BURST = 100  # wrenches queued before the node is spun


@pytest.fixture(scope='module')
def context():
    """Give the module an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


@pytest.fixture(scope='module')
def dynamics():
    """Return the paper robot's dynamics, to synthesize the sensor readings."""
    return RobotDynamics(description_from_params(tn.load_params_file(tn.PAPER_ROBOT)))


class Recorder:
    """
    Stands in for a publisher: keeps the messages published, in order.

    Serialized ones as they are; a message object as a copy (the marker reuses its own),
    compared field by field (its serialization's padding bytes are not set).
    """

    def __init__(self):
        self.published = []

    def publish(self, data):
        self.published.append(data if isinstance(data, bytes) else copy.deepcopy(data))


def _node(context, namespace):
    """Return a detector with the paper robot whose per-sample outputs are recorded."""
    values = tn.load_params_file(tn.PAPER_ROBOT)
    node = CollisionDetectorNode(
        context=context, namespace=namespace,
        parameter_overrides=[Parameter(name, value=value) for name, value in values.items()],
        cli_args=['--ros-args', '-r', f'/diagnostics:={namespace}/diagnostics'])
    node._collision_pub, node._compensated_pub, node._point_pub, node._marker_pub = (
        Recorder(), Recorder(), Recorder(), Recorder())
    node.edges = []  # (active, stamp s) at each start and end of a collision (logged)
    on_edge = node._on_collision_edge

    def edge(active, stamp, *header):
        node.edges.append((active, stamp))
        on_edge(active, stamp, *header)

    node._on_collision_edge = edge
    return node


def _outputs(node):
    """Return the flags, compensated wrenches, points, markers and collision edges."""
    return (node._collision_pub.published, node._compensated_pub.published,
            node._point_pub.published, node._marker_pub.published, node.edges)


def _stream(dynamics, seconds=0.6):
    """
    Return the messages of a rotating robot pushed for 0.2 s: joint states, wrenches.

    Each as (stamp s, message), joint states from 60 ms before the first wrench.
    """
    omega = 0.5  # rad/s, joint 1
    dq = np.array([omega, 0.0, 0.0])
    force = np.array([12.0, 16.0, 0.0])  # N, sensor frame
    on_link3 = np.array([0.12, 0.03, 0.0, 1.0])  # m, link 3's frame (homogeneous)
    t0 = tn.T0

    def q_at(stamp):
        return np.array([omega * (stamp - t0), -math.pi / 6, -math.pi / 4])

    joint_states = [(stamp, rh.joint_state_msg(stamp, tn.NAMES, q_at(stamp), dq))
                    for stamp in t0 + JOINT_DT * np.arange(-30, round(seconds / JOINT_DT)
                                                           + 60)]
    wrenches = []
    for k in range(round(seconds / WRENCH_DT)):
        stamp = t0 + k * WRENCH_DT
        wrench = dynamics.sensor_wrench(q_at(stamp), dq, np.zeros(3))
        if 0.2011 <= stamp - t0 < 0.4013:  # neither edge on a joint state's turn
            point = (dynamics.sensor_M_links(q_at(stamp))[3] @ on_link3)[:3]
            wrench = wrench + np.concatenate((force, np.cross(point, force)))
        wrenches.append((stamp, rh.wrench_msg(stamp, wrench)))
    return joint_states, wrenches


def _one_by_one(node, joint_states, wrenches):
    """Hand the messages to ``node`` one at a time, as a node draining a backlog takes them."""
    j = 0
    for stamp, msg in wrenches:
        while j < len(joint_states) and joint_states[j][0] <= stamp + JOINTS_AHEAD:
            node._handle_joint_state(serialize_message(joint_states[j][1]))
            j += 1
        node._handle_wrench(serialize_message(msg))
    for _, msg in joint_states[j:]:
        node._handle_joint_state(serialize_message(msg))
    node._flush()


def _backlog(context, node, joint_states, wrenches):
    """Queue the messages in bursts of BURST wrenches; spin ``node`` after each burst."""
    driver = rclpy.create_node('driver', namespace=node.get_namespace(), context=context)
    reliable = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
    wrench_pub = driver.create_publisher(type(wrenches[0][1]), 'wrench', reliable)
    joint_pub = driver.create_publisher(type(joint_states[0][1]), 'joint_states', reliable)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    flags = node._collision_pub.published
    try:
        assert rh.wait_for(lambda: wrench_pub.get_subscription_count() > 0
                           and joint_pub.get_subscription_count() > 0, 10.0)
        time.sleep(0.3)
        j = 0
        for first in range(0, len(wrenches), BURST):
            chunk = wrenches[first:first + BURST]
            # The burst's first wrench needs its first joint state: whichever topic the
            # executor serves first, the node takes them in the same order.
            assert j == len(joint_states) or joint_states[j][0] <= chunk[0][0] + JOINTS_AHEAD
            for _, msg in chunk:
                wrench_pub.publish(msg)
            while j < len(joint_states) and joint_states[j][0] <= chunk[-1][0] + JOINTS_AHEAD:
                joint_pub.publish(joint_states[j][1])
                j += 1
            time.sleep(0.1)  # delivered: a backlog
            deadline = time.monotonic() + 10.0
            while len(flags) < first + len(chunk) and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.005)
            assert len(flags) == first + len(chunk), (len(flags), first + len(chunk))
        for _, msg in joint_states[j:]:
            joint_pub.publish(msg)
        time.sleep(0.1)
        for _ in range(20):  # the last joint states and what they settle
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown(timeout_sec=0.0)
        driver.destroy_node()


def _compare(context, dynamics, seconds, wrap, name):
    """
    Feed a twin one by one and a lagging node a backlog of the same stream.

    ``wrap(process_batch)`` replaces the lagging node's ``Pipeline.process_batch``. The
    wall-clock limits (a wake-up's budget, the stale limit) are out of the lagging node's
    reach: a burst is drained in one wake-up, every sample judged. Returns the twin's
    outputs, the lagging node's, and the lagging node's error guard.
    """
    joint_states, wrenches = _stream(dynamics, seconds)
    twin = _node(context, f'/one_by_one_{name}')
    lagging = _node(context, f'/lagging_{name}')
    lagging._budget = Budget(seconds=60.0)
    lagging._lag = Lag(stale_after=math.inf)
    lagging.pipeline.process_batch = wrap(lagging.pipeline.process_batch)
    try:
        _one_by_one(twin, joint_states, wrenches)
        _backlog(context, lagging, joint_states, wrenches)
        return _outputs(twin), _outputs(lagging), lagging._guard
    finally:
        twin.destroy_node()
        lagging.destroy_node()


def test_a_lagging_node_answers_every_wrench_as_when_fed_one_by_one(context, dynamics):
    batches = []

    def recording(process_batch):
        def recorded(stamps, *args):
            batches.append(list(stamps))
            return process_batch(stamps, *args)
        return recorded

    expected, got, _ = _compare(context, dynamics, 0.6, recording, 'a')
    wrenches = round(0.6 / WRENCH_DT)
    flags, compensated, points, markers, edges = expected
    assert len(flags) == wrenches
    assert flags.count(cdr.BOOL_TRUE) > 0.2 * len(flags), 'the push was not detected'
    assert len(compensated) > 0.9 * wrenches and points and len(edges) == 2
    assert sum(map(len, batches)) > 0.5 * wrenches, 'the backlog was not judged in batches'
    for _, stamp in edges:  # each edge inside a batch, not at its first sample
        assert any(stamp in batch[1:] for batch in batches), stamp
    assert got[0] == flags, 'flags differ'
    assert got[1] == compensated, 'compensated wrenches differ'
    assert got[2] == points, 'contact points differ'
    # The collision's start and end (logged, the arrow deleted) at the same samples.
    assert got[3] == markers, 'markers differ'
    assert got[4] == edges, 'the collision starts or ends at another sample'


def test_an_error_in_a_batch_is_counted_and_its_samples_judged_one_by_one(context, dynamics):
    """A batch call that raises (once) is caught; its run is judged sample by sample."""
    calls = []

    def failing_once(process_batch):
        def failing(stamps, *args):
            calls.append(len(stamps))
            if len(calls) == 3:
                raise np.linalg.LinAlgError('injected')
            return process_batch(stamps, *args)
        return failing

    expected, got, guard = _compare(context, dynamics, 0.3, failing_once, 'b')
    assert len(calls) > 3
    assert guard.errors == 1 and 'LinAlgError in wrench batch' in guard.last
    # Raised before judging any sample: the samples judged one by one answer as the twin.
    assert got[:3] == expected[:3]


def test_a_wrench_taken_as_the_budget_ends_is_judged_with_the_joint_states_before_it(
        context, dynamics):
    """
    The wake-up's budget runs out between taking a wrench and its joint states.

    The joint state queued before it (stamped before it) is handled first all the same,
    as a replay has it: the budget bounds the wrenches a wake-up takes, not the joint
    states a wrench taken needs.
    """
    joint_states, wrenches = _stream(dynamics, 0.01)
    node = _node(context, '/budget_edge')
    driver = rclpy.create_node('driver', namespace='/budget_edge', context=context)
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    wrench_pub = driver.create_publisher(type(wrenches[0][1]), 'wrench', reliable)
    joint_pub = driver.create_publisher(type(joint_states[0][1]), 'joint_states', reliable)
    calls = []
    pipeline = node.pipeline
    for name in ('add_joint_state', 'process'):
        method = getattr(pipeline, name)
        setattr(pipeline, name, lambda stamp, *args, _m=method, _n=name: (
            calls.append((_n, stamp)), _m(stamp, *args))[1])
    try:
        assert rh.wait_for(lambda: wrench_pub.get_subscription_count() > 0
                           and joint_pub.get_subscription_count() > 0, 10.0)
        time.sleep(0.3)
        joint_stamp, joint_msg = joint_states[0]
        wrench_stamp, wrench_msg = wrenches[0]
        assert joint_stamp < wrench_stamp
        joint_pub.publish(joint_msg)
        wrench_pub.publish(wrench_msg)
        time.sleep(0.3)  # both queued in the node's subscriptions (it is not spun)
        # The budget allows one look: the wrench is taken, then the budget is over.
        node._budget = Budget(seconds=1.0, clock=iter([0.0, 0.5] + [2.0] * 100).__next__)
        node._budget.start()
        node._drain()
        assert calls == [('add_joint_state', joint_stamp), ('process', wrench_stamp)]
        assert len(node._collision_pub.published) == 1
    finally:
        driver.destroy_node()
        node.destroy_node()


def test_stray_joint_states_do_not_change_when_a_run_is_judged_in_one_batch(context, dynamics):
    """
    Whether the node is behind is measured from the newest joint state stored.

    A stray refused (stamped far in the past) or held (far ahead) does not count: the runs
    after it are batched as before it; a stored joint state does count.
    """
    joint_states, wrenches = _stream(dynamics, 0.2)
    node = _node(context, '/stray_batch')
    batches = []
    process_batch = node.pipeline.process_batch

    def recorded(stamps, *args):
        batches.append(len(stamps))
        return process_batch(stamps, *args)

    node.pipeline.process_batch = recorded

    def judge(run):
        for _, msg in run:
            sec, nanosec, frame_id, wrench = cdr.parse_wrench_stamped(serialize_message(msg))
            node._run.append((sec + nanosec * 1e-9, sec, nanosec, frame_id, wrench))
        node._judge_run()

    def handle(msg):
        node._handle_joint_state(serialize_message(msg))

    try:
        for _, msg in joint_states[:80]:
            handle(msg)
        newest = joint_states[79][0]  # t0 + 0.1 s
        # Every wrench of the runs is more than BEHIND (50 ms) before the newest.
        runs = [[(stamp, msg) for stamp, msg in wrenches if low <= stamp - tn.T0 < low + 0.004]
                for low in (0.02, 0.025, 0.03, 0.07)]
        judge(runs[0])
        assert batches == [len(runs[0])]
        stray = rh.joint_state_msg(newest - 1.0, tn.NAMES, (0.4, -0.3, 0.2), (0.0,) * 3)
        handle(stray)  # refused: stamped a second before the newest
        judge(runs[1])
        assert batches == [len(runs[0]), len(runs[1])]
        ahead = rh.joint_state_msg(newest + 1.0, tn.NAMES, (0.4, -0.3, 0.2), (0.0,) * 3)
        handle(ahead)  # held, then refused by the next
        handle(joint_states[80][1])
        judge(runs[2])
        assert batches == [len(runs[0]), len(runs[1]), len(runs[2])]
        # Within BEHIND of the newest stored: judged one by one.
        judge(runs[3])
        assert len(batches) == 3
        node._flush()
        # Each judged on the robot's own joint states: free motion, clear.
        assert node._collision_pub.published == [cdr.BOOL_FALSE] * sum(map(len, runs))
    finally:
        node.destroy_node()
