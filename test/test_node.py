"""
The detector node over real topics on localhost, with the paper's robot.

Each test starts a fresh :class:`CollisionDetectorNode` (in-process, parameters from
config/paper_robot.yaml) in a namespace of its own, with ``/diagnostics`` remapped into it,
and a driver node that publishes wrenches and joint states and records every output.
Stamps are synthetic (they start at ``T0``); the driver paces itself on the node's
``~/collision`` replies so no sample is lost.
"""

import array
import itertools
import math
from pathlib import Path
import time

from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.ros.node import CollisionDetectorNode
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import serialize_message
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

DOMAIN = rh.domain_id(1)
PAPER_ROBOT = Path(__file__).resolve().parent.parent / 'config' / 'paper_robot.yaml'
T0 = 1000.0  # s, first wrench stamp
DT = 0.001  # s, wrench period
JOINT_LEAD = 0.012  # s, joint states run this far ahead of the wrenches
G = 9.80665  # m/s^2
NAMES = ('joint1', 'joint2', 'joint3')
# paper robot: base part 1.598 kg, links 1.686, 2.489, 3.201 kg
MASSES = (1.598, 1.686, 2.489, 3.201)
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
_namespaces = itertools.count()


def static_load_at_zero():
    """
    Work out by hand the paper robot's load on the sensor at q = 0, [N, N m].

    At q = 0 every centre of mass lies in the x-z plane of {0} (= sensor frame): base part
    and link 1 on the z axis, link 2 at x = 0.084685 m, link 3 at x = 0.16937 + 0.104684 m.
    Each weight w = m g pulls along -z, so F = (0, 0, -Σw) and M = Σ c × w = (0, Σ w x, 0).
    """
    weights = [mass * G for mass in MASSES]
    moment_y = weights[2] * 0.084685 + weights[3] * (0.16937 + 0.104684)
    assert abs(sum(MASSES) - 8.974) < 1e-12
    return np.array([0.0, 0.0, -sum(weights), 0.0, moment_y, 0.0])


@pytest.fixture(scope='module')
def context():
    """Give the module an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


class Cell:
    """A detector node plus a driver node that feeds it and records its outputs."""

    def __init__(self, context, values, **overrides):
        self.namespace = f'/cell{next(_namespaces)}'
        merged = dict(values)
        merged.update(overrides)
        self.detector = CollisionDetectorNode(
            context=context, namespace=self.namespace,
            parameter_overrides=[Parameter(name, value=value) for name, value in merged.items()],
            cli_args=['--ros-args', '-r', f'/diagnostics:={self.namespace}/diagnostics'])
        self.driver = rclpy.create_node('driver', namespace=self.namespace, context=context)
        self.collisions, self.compensated, self.points = [], [], []
        self.markers, self.diagnostics = [], []
        prefix = 'collision_detector/'
        for topic, msg_type, store in (
                ('collision', Bool, self.collisions),
                ('compensated_wrench', WrenchStamped, self.compensated),
                ('contact_point', PointStamped, self.points),
                ('contact_marker', Marker, self.markers)):
            self.driver.create_subscription(msg_type, prefix + topic, store.append, RELIABLE)
        self.driver.create_subscription(DiagnosticArray, 'diagnostics',
                                        self.diagnostics.append, RELIABLE)
        self.wrench_pub = self.driver.create_publisher(WrenchStamped, 'wrench', 1000)
        self.joint_pub = self.driver.create_publisher(JointState, 'joint_states', 1000)
        self.tare_client = self.driver.create_client(Trigger, prefix + 'tare')
        self.parameters = AsyncParameterClient(self.driver, f'{self.namespace}/collision_detector')
        self.spinner = rh.Spinner(context, [self.detector, self.driver])
        self.sent = 0
        assert rh.wait_for(lambda: (self.wrench_pub.get_subscription_count() > 0
                                    and self.joint_pub.get_subscription_count() > 0
                                    and self.driver.count_publishers(
                                        f'{self.namespace}/{prefix}collision') > 0), 10.0)
        assert self.tare_client.wait_for_service(timeout_sec=10.0)
        assert self.parameters.wait_for_services(timeout_sec=10.0)
        time.sleep(0.2)  # let the reliable output readers match too

    def joints(self, stamp, q, dq=(0.0, 0.0, 0.0)):
        """Publish a joint state (rad, rad/s) at ``stamp`` (s)."""
        self.joint_pub.publish(rh.joint_state_msg(stamp, NAMES, q, dq))

    def wrench(self, stamp, wrench, frame_id='ft_sensor'):
        """Publish a wrench sample, waiting while the node lags by more than 20 samples."""
        self.wrench_pub.publish(rh.wrench_msg(stamp, wrench, frame_id))
        self.sent += 1
        assert rh.wait_for(lambda: self.sent - len(self.collisions) <= 20, 5.0, 0.0005)

    def drain(self):
        """Wait until every sent wrench has its ~/collision reply; return the flags."""
        assert rh.wait_for(lambda: len(self.collisions) >= self.sent, 5.0), \
            f'{len(self.collisions)} replies to {self.sent} wrenches'
        time.sleep(0.05)
        assert len(self.collisions) == self.sent, 'more than one reply per wrench'
        return [msg.data for msg in self.collisions]

    def set_params(self, **values):
        """Set parameters (dots written as __) through the node's parameter service."""
        future = self.parameters.set_parameters([
            Parameter(name.replace('__', '.'), value=value) for name, value in values.items()])
        assert rh.wait_for(future.done, 5.0)
        return future.result().results

    def get_param(self, name):
        """Read one parameter's value through the node's parameter service."""
        future = self.parameters.get_parameters([name])
        assert rh.wait_for(future.done, 5.0)
        value = parameter_value_to_python(future.result().values[0])
        return list(value) if isinstance(value, array.array) else value

    def tare(self, feed=None, timeout=10.0):
        """Call ~/tare, calling ``feed()`` meanwhile (to keep samples coming)."""
        future = self.tare_client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            if feed is None:
                time.sleep(0.01)
            else:
                feed()
        assert future.done(), 'no answer from ~/tare'
        return future.result()

    def diagnostic_after(self, moment, timeout=3.0):
        """Wait for a /diagnostics status received after ``len(diagnostics) == moment``."""
        assert rh.wait_for(lambda: len(self.diagnostics) > moment, timeout)
        status = self.diagnostics[-1].status[0]
        return status, {entry.key: entry.value for entry in status.values}

    def close(self):
        self.spinner.shutdown()


@pytest.fixture
def make_cell(context):
    """Build cells with the paper robot and parameter overrides; close them afterwards."""
    values = load_params_file(PAPER_ROBOT)
    cells = []

    def make(**overrides):
        dotted = {name.replace('__', '.'): value for name, value in overrides.items()}
        cells.append(Cell(context, values, **dotted))
        return cells[-1]

    yield make
    for cell in cells:
        cell.close()


@pytest.fixture(scope='module')
def dynamics():
    """Return the paper robot's dynamics, to synthesize the sensor readings."""
    values = load_params_file(PAPER_ROBOT)
    return RobotDynamics(description_from_params(values))


def feed_static(cell, start, count, wrench, frame_id='ft_sensor'):
    """Feed a still robot at q = 0: joint states every 2 ms ahead, wrenches every 1 ms."""
    zero = (0.0, 0.0, 0.0)
    for k in range(count):
        stamp = start + k * DT
        if k % 2 == 0:
            cell.joints(stamp + JOINT_LEAD, zero)
        cell.wrench(stamp, wrench, frame_id)
    return start + count * DT


def preroll(cell, start, q_at=lambda stamp: (0.0, 0.0, 0.0), dq=(0.0, 0.0, 0.0)):
    """Publish 60 ms of joint states up to ``JOINT_LEAD`` past ``start`` (s), before wrenches."""
    for k in range(-60, int(round(JOINT_LEAD / DT)), 2):
        cell.joints(start + k * DT, q_at(start + k * DT), dq)
    time.sleep(0.05)


def test_static_robot_compensates_to_zero(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    load = static_load_at_zero()
    preroll(cell, T0)
    feed_static(cell, T0, 300, load)
    flags = cell.drain()
    assert len(flags) == 300 and not any(flags)
    assert rh.wait_for(lambda: len(cell.compensated) == 300, 2.0)
    for msg in cell.compensated:
        force, torque = msg.wrench.force, msg.wrench.torque
        assert math.hypot(force.x, force.y, force.z) < 1e-6
        assert math.hypot(torque.x, torque.y, torque.z) < 1e-6
        assert msg.header.frame_id == 'ft_sensor'
    assert [rh.stamp_of(m) for m in cell.compensated] == pytest.approx(
        [T0 + k * DT for k in range(300)], abs=1e-9)
    assert not cell.points


def test_push_on_rotating_robot_is_detected_and_located(make_cell, dynamics):
    cell = make_cell(diagnostics__period=0.2)
    omega = 0.5  # rad/s, joint 1
    force = np.array([12.0, 16.0, 0.0])  # N, sensor frame, |F| = 20 N
    on_link3 = np.array([0.12, 0.03, 0.0, 1.0])  # m, in link 3's frame (homogeneous)

    def q_at(stamp):
        return np.array([omega * (stamp - T0), -math.pi / 6, -math.pi / 4])

    def contact_at(stamp):
        return (dynamics.sensor_M_links(q_at(stamp))[3] @ on_link3)[:3]

    dq = np.array([omega, 0.0, 0.0])
    preroll(cell, T0, q_at, dq)
    free, pushed, after = 200, 500, 200
    push_start, push_end = T0 + free * DT, T0 + (free + pushed) * DT
    for k in range(free + pushed + after):
        stamp = T0 + k * DT
        if k % 2 == 0:
            cell.joints(stamp + JOINT_LEAD, q_at(stamp + JOINT_LEAD), dq)
        wrench = dynamics.sensor_wrench(q_at(stamp), dq, np.zeros(3))
        if push_start <= stamp < push_end:
            wrench = wrench + np.concatenate((force, np.cross(contact_at(stamp), force)))
        cell.wrench(stamp, wrench)
    flags = cell.drain()

    assert not any(flags[:free]), 'false alarm during free motion'
    onset = flags.index(True)
    assert free <= onset <= free + 4, f'detected {onset - free} samples after the push'
    assert all(flags[onset:free + pushed])
    release = flags.index(False, free + pushed)
    assert (release - (free + pushed)) * DT <= 0.05 + 0.01 + 0.005
    assert not any(flags[release:])

    assert rh.wait_for(lambda: cell.points, 2.0)
    during = [p for p in cell.points if push_start <= rh.stamp_of(p) < push_end]
    late = during[-1]
    estimate = np.array([late.point.x, late.point.y, late.point.z])
    error = np.linalg.norm(estimate - contact_at(rh.stamp_of(late)))
    assert error < 0.005, f'contact point {error * 1e3:.1f} mm off'
    assert late.header.frame_id == 'ft_sensor'

    assert rh.wait_for(lambda: any(m.action == Marker.DELETE for m in cell.markers), 2.0)
    arrows = [m for m in cell.markers if m.action == Marker.ADD]
    assert arrows and cell.markers[-1].action == Marker.DELETE
    arrow = arrows[-1]
    assert (arrow.header.frame_id, arrow.ns, arrow.id, arrow.type) == \
        ('ft_sensor', 'contact', 0, Marker.ARROW)
    head = np.array([arrow.points[1].x, arrow.points[1].y, arrow.points[1].z])
    tail = np.array([arrow.points[0].x, arrow.points[0].y, arrow.points[0].z])
    assert np.linalg.norm(head - contact_at(rh.stamp_of(arrow))) < 0.005
    # the arrow points along the force, 0.002 m per newton
    assert head - tail == pytest.approx(force * 0.002, abs=2e-4)


def test_fail_safe_without_joint_states(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    load = static_load_at_zero()
    for k in range(50):
        cell.wrench(T0 + k * DT, load)
    assert cell.drain() == [True] * 50

    # fail_safe is read-only: no participant of the graph may weaken it at run time.
    refused = cell.set_params(fail_safe=False)[0]
    assert not refused.successful and 'read-only' in refused.reason
    assert cell.get_param('fail_safe') is True
    unsafe = make_cell(diagnostics__period=0.2, fail_safe=False)
    for k in range(50):
        unsafe.wrench(T0 + k * DT, load)
    assert unsafe.drain() == [False] * 50
    cell = unsafe
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert status.level == DiagnosticStatus.ERROR
    assert 'no joint states' in status.message
    assert values['state'] == 'fault'
    assert values['last fault'] == 'no joint states yet'
    assert not cell.compensated


def test_stale_joint_states_are_unsafe(make_cell):
    cell = make_cell()
    load = static_load_at_zero()
    for k in range(10):
        cell.joints(T0 + 2 * k * DT, (0.0, 0.0, 0.0))
    time.sleep(0.05)
    # the newest joint state is at T0 + 18 ms; the timeout is 50 ms
    for k in range(50):
        cell.wrench(T0 + 0.1 + k * DT, load)
    assert cell.drain() == [True] * 50


def test_tare_removes_a_bias(make_cell):
    cell = make_cell(tare__samples=50)
    bias = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.05])
    reading = static_load_at_zero() + bias
    clock = {'t': T0}

    def feed(count=1):
        clock['t'] = feed_static(cell, clock['t'], count, reading)

    preroll(cell, T0)
    feed(50)
    assert all(cell.drain()[5:]), 'the bias exceeds the thresholds: a collision'
    refused = cell.tare()
    assert not refused.success and 'collision' in refused.message

    # the user's way out: widen the thresholds, tare, restore them
    widened = cell.set_params(detection__force_threshold=[5.0] * 3,
                              detection__torque_threshold=[0.5] * 3)
    assert all(result.successful for result in widened)
    feed(80)  # past the release time
    assert not cell.drain()[-1]
    done = cell.tare(feed=feed)
    assert done.success, done.message
    restored = cell.set_params(detection__force_threshold=[0.4923] * 3,
                               detection__torque_threshold=[0.05] * 3)
    assert all(result.successful for result in restored)
    sent = cell.sent
    feed(100)
    assert not any(cell.drain()[sent:])
    assert rh.wait_for(lambda: len(cell.compensated) == cell.sent, 2.0)
    for msg in cell.compensated[sent:]:
        force, torque = msg.wrench.force, msg.wrench.torque
        assert math.hypot(force.x, force.y, force.z) < 1e-6
        assert math.hypot(torque.x, torque.y, torque.z) < 1e-6


def test_tare_refusals(make_cell):
    cell = make_cell(tare__timeout=0.5)
    started = time.monotonic()
    response = cell.tare()
    assert 0.45 <= time.monotonic() - started < 3.0
    assert not response.success
    assert 'within 0.5 s' in response.message

    preroll(cell, T0)
    feed_static(cell, T0, 50, static_load_at_zero() + [0.0, 0.0, 5.0, 0.0, 0.0, 0.0])
    assert cell.drain()[-1]
    response = cell.tare()
    assert not response.success and 'a collision is active' in response.message


def test_diagnostics(make_cell):
    cell = make_cell()
    assert rh.wait_for(lambda: cell.diagnostics, 2.5)
    assert cell.diagnostics[0].status[0].level == DiagnosticStatus.STALE
    preroll(cell, T0)
    clock = {'t': T0}
    first = len(cell.diagnostics)
    arrivals = []
    deadline = time.monotonic() + 10.0
    while len(cell.diagnostics) < first + 3 and time.monotonic() < deadline:
        clock['t'] = feed_static(cell, clock['t'], 5, static_load_at_zero())
        if len(arrivals) < len(cell.diagnostics) - first:
            arrivals.append(time.monotonic())
    assert len(arrivals) >= 3
    periods = np.diff(arrivals)
    assert np.all((periods > 0.7) & (periods < 1.3)), periods
    status = cell.diagnostics[-1].status[0]
    values = {entry.key: entry.value for entry in status.values}
    assert status.name == 'collision_detector: detector'
    assert status.hardware_id == 'ft_sensor'
    assert status.level == DiagnosticStatus.OK, status.message
    for key in ('wrench rate (Hz)', 'joint_states rate (Hz)', 'wrench age (s)',
                'joint_states age (s)', 'state', 'last fault', 'collision count',
                'last contact point (m)', 'bias (N, N m)', 'samples processed'):
        assert key in values
    assert values['state'] == 'clear'
    assert float(values['wrench rate (Hz)']) > 10.0
    assert float(values['wrench age (s)']) < 0.5
    assert int(values['samples processed']) > 0
    assert values['collision count'] == '0'

    # the wrench stream stops: error, not a silent last value
    moment = len(cell.diagnostics)
    status, values = cell.diagnostic_after(moment + 1, timeout=3.0)
    assert status.level == DiagnosticStatus.ERROR
    assert 'wrench stream stopped' in status.message
    assert values['state'] == 'fault'


def test_parameters_at_run_time(make_cell):
    cell = make_cell()
    assert cell.set_params(detection__force_threshold=[1.0, 1.0, 1.0])[0].successful
    assert cell.get_param('detection.force_threshold') == [1.0, 1.0, 1.0]
    # 0.7 N exceeds the default 0.4923 N but not the new 1.0 N
    preroll(cell, T0)
    feed_static(cell, T0, 50, static_load_at_zero() + [0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not any(cell.drain())

    for bad in ([-1.0, 1.0, 1.0], [1.0, 1.0], [0.0, 1.0, 1.0], [math.nan, 1.0, 1.0]):
        result = cell.set_params(detection__force_threshold=bad)[0]
        assert not result.successful
        assert 'detection.force_threshold' in result.reason
    assert not cell.set_params(detection__force_threshold=[1, 1, 1])[0].successful  # integers
    assert not cell.set_params(detection__debounce_time=-1.0)[0].successful
    assert cell.get_param('detection.force_threshold') == [1.0, 1.0, 1.0]
    result = cell.set_params(links__mass=[1.0, 1.0, 1.0])[0]
    assert not result.successful and 'read-only' in result.reason
    assert cell.get_param('links.mass') == [1.686, 2.489, 3.201]


def test_wrench_in_another_frame_is_refused(make_cell):
    cell = make_cell(sensor__frame_id='ft_sensor', diagnostics__period=0.2)
    preroll(cell, T0)
    feed_static(cell, T0, 50, static_load_at_zero(), frame_id='elsewhere')
    assert cell.drain() == [True] * 50
    assert not cell.compensated
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert status.level == DiagnosticStatus.ERROR
    assert "'elsewhere'" in status.message
    assert values['last fault'] == "wrench in frame 'elsewhere', expected 'ft_sensor'"

    feed_static(cell, T0 + 0.05, 50, static_load_at_zero(), frame_id='ft_sensor')
    assert not any(cell.drain()[50:])
    assert rh.wait_for(lambda: len(cell.compensated) == 50, 2.0)


def test_a_changed_flag_is_published_before_the_next_sample_is_judged(context):
    """Within a burst, equal flags wait for the flush, the first unsafe one does not."""
    values = load_params_file(PAPER_ROBOT)
    node = CollisionDetectorNode(
        context=context, namespace=f'/cell{next(_namespaces)}',
        parameter_overrides=[Parameter(name, value=value) for name, value in values.items()])
    log = []

    class Recorder:
        def publish(self, data):
            log.append(('published', data))

    judge = node.pipeline.process

    def process(*args):
        result = judge(*args)
        log.append(('judged', result.collision))
        return result

    try:
        node._collision_pub, node._compensated_pub = Recorder(), Recorder()
        node.pipeline.process = process
        serialize = serialize_message
        for k in range(40):  # the robot at rest, joint states ahead of the wrenches
            node._handle_joint_state(serialize(rh.joint_state_msg(
                T0 - 0.02 + k * 0.002, NAMES, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))))
        load = static_load_at_zero()
        push = load + np.array([0.0, 100.0, 0.0, 0.0, 0.0, 0.0])
        for k in range(30):  # 20 samples free, then a 100 N push
            node._handle_wrench(serialize(rh.wrench_msg(T0 + k * DT, load if k < 20 else push)))
    finally:
        node.destroy_node()
    flags = [entry[1] for entry in log if entry[0] == 'judged']
    assert flags[:20] == [False] * 20 and flags[-1], 'the push was not detected'
    first = flags.index(True)
    # Every flag is published once, in order; the samples before the first unsafe one are
    # out by the time it is, and it is out before the next sample is judged.
    published = [entry[1] for entry in log if entry[0] == 'published' and len(entry[1]) == 8]
    assert published[:first + 1] == [b'\x00\x01\x00\x00' + (b'\x01' if f else b'\x00')
                                     + b'\x00\x00\x00' for f in flags[:first + 1]]
    judged_at = [i for i, entry in enumerate(log) if entry[0] == 'judged']
    out_at = [i for i, entry in enumerate(log) if entry[0] == 'published'
              and entry[1] == published[first]]
    assert judged_at[first] < out_at[0] < judged_at[first + 1]
    # The free samples' flags after the first waited for the burst: none was published
    # between its own judgement and the next.
    assert not any(entry[0] == 'published' for entry in log[judged_at[1]:judged_at[19]])
