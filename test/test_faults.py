"""
Fault injection over real topics on localhost: each bad input the README lists, on a real node.

Each test starts a fresh in-process :class:`CollisionDetectorNode` with the paper's robot
(the :class:`test_node.Cell` harness: a driver node publishes wrenches and joint states on
an isolated DDS domain and records every output), injects one fault and checks what the
README's "Fault behaviour" section promises:

* the per-sample ``~/collision`` value (``true`` while the robot's state is unknown, with
  ``fail_safe``), and no compensated wrench for a sample that could not be judged;
* ``/diagnostics``: the level, and a message or value naming the problem;
* that the node keeps running: valid input afterwards is judged normally again (no
  collision, compensated wrench zero to 1e-6 on the still robot).

Cases already covered elsewhere are not repeated here: a wrench in another frame than
``sensor.frame_id``, no joint states at all, ``~/tare`` during a collision and without data
(test_node.py); broken params files at start (test_params_file.py).
"""

import math
import time

from collision_detector import config
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import ros_helpers as rh
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
import test_node as tn

DOMAIN = rh.domain_id(3)
T0, DT, JOINT_LEAD, NAMES = tn.T0, tn.DT, tn.JOINT_LEAD, tn.NAMES
TIMEOUT = 0.05  # s, joint_state_timeout (the paper robot's file)
Q = (0.3, -0.4, 0.5)  # rad, the still robot's pose (not zero: joint order matters)
ZERO3 = (0.0, 0.0, 0.0)
EXACT = 1e-6  # N and N m: compensation of a still robot with exact readings

# The harness of test_node.py, on this module's own domain (the fixtures resolve
# ``context`` here).
make_cell = tn.make_cell
dynamics = tn.dynamics


@pytest.fixture(scope='module')
def context():
    """Give the module an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


@pytest.fixture(scope='module')
def load(dynamics):
    """Return the still robot's load at ``Q`` (what a perfect sensor reads)."""
    return dynamics.sensor_wrench(np.array(Q), np.zeros(3), np.zeros(3))


def good_joints(stamp):
    """Return a valid joint state of the still robot at ``Q``."""
    return rh.joint_state_msg(stamp, NAMES, Q, ZERO3)


def feed(cell, start, count, wrench, joints=good_joints, frame_id='ft_sensor'):
    """
    Publish ``count`` wrench samples from ``start`` (s), 1 kHz, and joint states.

    ``joints(stamp)`` gives the joint-state message published every 2 ms, ``JOINT_LEAD``
    ahead of the wrench stamps (None: no joint states). Returns the next wrench stamp.
    """
    for k in range(count):
        stamp = start + k * DT
        if joints is not None and k % 2 == 0:
            cell.joint_pub.publish(joints(stamp + JOINT_LEAD))
        cell.wrench(stamp, wrench, frame_id)
    return start + count * DT


def start(cell, load, count=60):
    """Preroll joint states at ``Q``, then ``count`` normal samples; return the next stamp."""
    tn.preroll(cell, T0, lambda stamp: Q)
    following = feed(cell, T0, count, load)
    assert not any(cell.drain()), 'false collision on normal input'
    return following


def compensated_after(cell, stamp):
    """Return the compensated wrenches (k, 6) with stamps at or after ``stamp`` (s)."""
    rows = []
    for msg in list(cell.compensated):
        if rh.stamp_of(msg) >= stamp - 1e-9:
            f, m = msg.wrench.force, msg.wrench.torque
            rows.append((f.x, f.y, f.z, m.x, m.y, m.z))
    return np.array(rows).reshape(-1, 6)


def assert_judged_normally(cell, load, start_stamp, count=60):
    """Feed ``count`` valid samples from ``start_stamp``: no collision, compensated ≈ 0."""
    first = cell.sent
    end = feed(cell, start_stamp, count, load)
    flags = cell.drain()[first:]
    assert not any(flags), f'valid input afterwards still flagged: {flags}'
    assert rh.wait_for(lambda: len(compensated_after(cell, start_stamp)) == count, 2.0), \
        'valid input afterwards not compensated'
    assert np.abs(compensated_after(cell, start_stamp)).max() < EXACT
    return end


def next_status(cell, timeout=3.0):
    """Wait for the next /diagnostics status; return it and its values as a dict."""
    return cell.diagnostic_after(len(cell.diagnostics), timeout)


def status_while(cell, stamp, wrench, joints, frame_id='ft_sensor'):
    """Feed until a status covers only samples fed meanwhile; return it, values, next stamp."""
    moment = len(cell.diagnostics)
    deadline = time.monotonic() + 5.0
    while len(cell.diagnostics) < moment + 2:
        assert time.monotonic() < deadline, 'no /diagnostics while feeding'
        stamp = feed(cell, stamp, 10, wrench, joints, frame_id)
    status = cell.diagnostics[-1].status[0]
    return status, {entry.key: entry.value for entry in status.values}, stamp


# -- JointState ---------------------------------------------------------------------------


def _joints(names, positions, velocities=()):
    return lambda stamp: rh.joint_state_msg(stamp, names, positions, velocities)


def _permuted(stamp):
    """Names in another order, with extra joints at other positions."""
    return rh.joint_state_msg(stamp, ('gripper', 'joint3', 'joint1', 'extra', 'joint2'),
                              (0.7, Q[2], Q[0], -1.2, Q[1]), (0.3, 0.0, 0.0, -0.5, 0.0))


# (case, message factory, problem named in diagnostics or None, level)
USABLE = [
    ('any order and extra joints', _permuted, None, DiagnosticStatus.OK),
    ('velocities absent', _joints(NAMES, Q), None, DiagnosticStatus.OK),
    ('velocities of the wrong length', _joints(NAMES, Q, (0.0, 0.0)),
     'has 2 velocities for 3 names', DiagnosticStatus.WARN),
    ('NaN velocity', _joints(NAMES, Q, (0.0, math.nan, 0.0)), 'velocities are not finite',
     DiagnosticStatus.WARN),
    ('Inf velocity', _joints(NAMES, Q, (0.0, 0.0, -math.inf)), 'velocities are not finite',
     DiagnosticStatus.WARN),
]


@pytest.mark.parametrize('case, joints, problem, level', USABLE,
                         ids=[case[0] for case in USABLE])
def test_usable_joint_states_are_used(make_cell, load, case, joints, problem, level):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    first = cell.sent
    status, values, stamp = status_while(cell, stamp, load, joints)
    flags = cell.drain()[first:]
    assert not any(flags), f'{case}: flagged {sum(flags)} of {len(flags)} samples'
    compensated = compensated_after(cell, T0 + first * DT)
    assert len(compensated) == len(flags), f'{case}: samples not judged'
    assert np.abs(compensated).max() < EXACT, f'{case}: joints mismatched'
    assert status.level == level, (case, status.message)
    assert values['state'] == 'clear'
    if problem is None:
        assert values['last joint_states problem'] == 'none'
    else:
        assert problem in status.message, status.message
        assert problem in values['last joint_states problem']
    assert_judged_normally(cell, load, stamp)


# (case, message factory, problem named in diagnostics)
REJECTED = [
    ('configured joint missing', _joints(('joint1', 'joint3'), (Q[0], Q[2])),
     'lacks configured joints: joint2'),
    ('names and positions of different lengths', _joints(NAMES, Q[:2], ZERO3),
     'has 3 names but 2 positions'),
    ('NaN position', _joints(NAMES, (Q[0], math.nan, Q[2]), ZERO3),
     'positions are not finite: joint2'),
    ('Inf position', _joints(NAMES, (Q[0], Q[1], math.inf), ZERO3),
     'positions are not finite: joint3'),
    ('duplicate names', _joints(('joint1', 'joint2', 'joint2', 'joint3'),
                                (Q[0], Q[1], Q[1], Q[2]), (0.0,) * 4),
     'duplicate names: joint2'),
    ('empty message', lambda stamp: rh.stamp_msg(JointState(), stamp),
     'lacks configured joints: joint1, joint2, joint3'),
]


@pytest.mark.parametrize('case, joints, problem', REJECTED, ids=[case[0] for case in REJECTED])
def test_invalid_joint_states_are_rejected_then_fail_safe(make_cell, load, case, joints,
                                                          problem):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    last_good = stamp - 2 * DT + JOINT_LEAD  # newest valid joint state
    first = cell.sent
    stamp = feed(cell, stamp, 120, load, joints)
    flags = cell.drain()[first:]
    stamps = [T0 + (first + k) * DT for k in range(len(flags))]
    # The valid history still covers the wrenches up to the timeout; beyond, unknown.
    for sample, flag in zip(stamps, flags):
        age = sample - last_good
        if age < TIMEOUT - 1e-4:
            assert not flag, f'{case}: flagged {age * 1e3:.1f} ms after the last valid state'
        elif age > TIMEOUT + 1e-4:
            assert flag, f'{case}: not fail-safe {age * 1e3:.1f} ms after the last valid state'
    unknown = [s for s, f in zip(stamps, flags) if f]
    assert not compensated_after(cell, unknown[0]).size, 'unknown state compensated'
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR, status.message
    assert values['state'] == 'fault'
    assert 'older than the wrench' in values['last fault']
    assert problem in values['last joint_states problem'], values['last joint_states problem']
    assert_judged_normally(cell, load, stamp)


STRAYS = {
    'empty, unstamped': lambda stamp: JointState(),
    'empty, stamped': lambda stamp: rh.stamp_msg(JointState(), stamp),
    # e.g. a gripper driver publishing on the same topic, its stamps 0.1 s old
    "another driver's joints, 0.1 s old": lambda stamp: rh.joint_state_msg(
        stamp - 0.1, ('gripper',), (0.01,)),
}


@pytest.mark.parametrize('stray', list(STRAYS))
def test_a_rejected_joint_state_amid_valid_ones_changes_nothing(make_cell, load, stray):
    """README: such a message is rejected; the valid ones keep the state known."""
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    first = cell.sent
    for _ in range(3):
        cell.joint_pub.publish(STRAYS[stray](stamp))
        stamp = feed(cell, stamp, 20, load)
    flags = cell.drain()[first:]
    assert not any(flags), (
        f'{sum(flags)} of {len(flags)} samples flagged after joint states ({stray}) amid '
        f'valid ones; last fault: {next_status(cell)[1]["last fault"]!r}')
    assert 'lacks configured joints' in next_status(cell)[1]['last joint_states problem']


# -- WrenchStamped ------------------------------------------------------------------------


def _one_bad_sample(cell, load, stamp, bad_stamp, bad_wrench, frame_id='ft_sensor'):
    """Send one bad sample at ``bad_stamp`` (joint states as usual); return its flag."""
    cell.joint_pub.publish(good_joints(stamp + JOINT_LEAD))
    index = cell.sent
    cell.wrench(bad_stamp, bad_wrench, frame_id)
    return cell.drain()[index]


@pytest.mark.parametrize('axis, value', [(0, -math.inf), (1, math.nan), (5, math.inf)],
                         ids=['-Inf force x', 'NaN force y', 'Inf moment z'])
def test_non_finite_wrench_is_a_fault_for_that_sample(make_cell, load, axis, value):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    bad = np.array(load)
    bad[axis] = value
    assert _one_bad_sample(cell, load, stamp, stamp, bad), 'non-finite reading not fail-safe'
    assert not compensated_after(cell, stamp).size
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR and 'not finite' in status.message
    assert values['last fault'] == 'wrench is not finite'
    # The very next sample is judged again: nothing was reset.
    assert_judged_normally(cell, load, stamp + DT)


# (case, bad stamp relative to the next regular one, fault named)
STAMPS = [
    ('goes back 5 ms', -0.006, 'does not advance'),
    # README: only a jump back by more than joint_state_timeout (50 ms) resets.
    ('goes back 40 ms', -0.041, 'does not advance'),
    ('repeats', -DT, 'does not advance'),
    ('is zero', None, 'is not a valid time'),
]


@pytest.mark.parametrize('case, offset, fault', STAMPS, ids=[case[0] for case in STAMPS])
def test_bad_wrench_stamp_is_refused_without_a_reset(make_cell, load, case, offset, fault):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    bad_stamp = 0.0 if offset is None else stamp + offset
    assert _one_bad_sample(cell, load, stamp, bad_stamp, load), f'stamp {case}: not fail-safe'
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR, status.message
    assert fault in values['last fault'] and fault in status.message
    # No reset (a reset would need a new joint-state warm-up): judged at once.
    assert_judged_normally(cell, load, stamp + DT)


def test_wrench_stamp_jumping_ahead_is_a_fault_then_recovers(make_cell, load):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    assert _one_bad_sample(cell, load, stamp, stamp + 1.0, load), 'jump ahead not fail-safe'
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR
    assert 'older than the wrench' in values['last fault']
    # Back on the regular clock. The node takes that for time jumping back: it resets and
    # needs a new joint-state warm-up (2 accel windows, plus the joint states it had
    # queued ahead), unknown meanwhile; then it judges normally again.
    first = cell.sent
    stamp = feed(cell, stamp + DT, 120, load)
    flags = cell.drain()[first:]
    assert not any(flags[-30:]), 'not judged again after the stamps came back'
    assert_judged_normally(cell, load, stamp)


def test_saturated_reading_is_a_collision(make_cell, load):
    saturation = [60.0, 60.0, 100.0, 10.0, 10.0, 10.0]
    cell = make_cell(diagnostics__period=0.2, sensor__saturation=saturation)
    stamp = start(cell, load)
    # One sample at the range: a collision at once (an ordinary exceedance of one sample
    # is not, under the debounce), and no compensated wrench (no number to trust).
    first = cell.sent
    clipped = np.array(load)
    clipped[2] = -100.0
    stamp = feed(cell, stamp, 1, clipped)
    stamp = feed(cell, stamp, 79, load)
    flags = cell.drain()[first:]
    assert flags[0], 'a reading at the range is not a collision'
    saturated_at = T0 + first * DT
    assert not [m for m in cell.compensated if abs(rh.stamp_of(m) - saturated_at) < 1e-7], \
        'a saturated sample was compensated'
    assert not flags[-1], 'no release after the saturated sample'
    status, values = next_status(cell)
    assert values['last fault'] == 'sensor saturated'
    stamp = feed(cell, stamp, 80, load)  # past the release time
    assert_judged_normally(cell, load, stamp)
    # A range below the robot's own load: every reading saturates, even an exact one.
    low = make_cell(diagnostics__period=0.2,
                    sensor__saturation=[60.0, 60.0, 80.0, 10.0, 10.0, 10.0])
    tn.preroll(low, T0, lambda stamp: Q)
    feed(low, T0, 20, load)
    assert all(low.drain()), 'readings at the range are not collisions'
    status, values = next_status(low)
    assert status.level == DiagnosticStatus.ERROR and 'sensor saturated' in status.message


# -- Timing -------------------------------------------------------------------------------


def test_joint_states_stop_is_fail_safe_within_the_timeout(make_cell, load):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    last_joint = stamp - 2 * DT + JOINT_LEAD
    first = cell.sent
    stamp = feed(cell, stamp, 100, load, joints=None)
    flags = cell.drain()[first:]
    stamps = [T0 + (first + k) * DT for k in range(len(flags))]
    onset = stamps[flags.index(True)]
    assert TIMEOUT - 1e-4 <= onset - last_joint <= TIMEOUT + 0.003, \
        f'fail-safe {(onset - last_joint) * 1e3:.1f} ms after the last joint state'
    assert all(flags[flags.index(True):]), 'flag dropped while joint states are missing'
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR and 'older than the wrench' in status.message
    assert values['state'] == 'fault'
    # Joint states resume: judged again.
    assert_judged_normally(cell, load, stamp)


def test_joint_states_lagging_beyond_the_timeout_are_unusable(make_cell, load):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    first = cell.sent
    lag = TIMEOUT + 0.03

    def lagging(joint_stamp):
        return good_joints(joint_stamp - JOINT_LEAD - lag)
    # Joint states keep coming, but ``lag`` behind the wrenches.
    tn.preroll(cell, stamp + 1.0 - lag - JOINT_LEAD, lambda s: Q)  # history at the new clock
    stamp = feed(cell, stamp + 1.0, 100, load, joints=lagging)
    flags = cell.drain()[first:]
    assert all(flags), f'{flags.count(False)} samples judged with lagging joint states'
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR
    assert 'older than the wrench' in values['last fault'], values['last fault']
    tn.preroll(cell, stamp, lambda s: Q)
    assert_judged_normally(cell, load, stamp)


def test_wrench_stream_stopping_during_a_collision_is_an_error(make_cell, load):
    cell = make_cell(diagnostics__period=0.2)
    stamp = start(cell, load)
    push = np.array(load) + [0.0, 0.0, 5.0, 0.0, 0.0, 0.0]
    stamp = feed(cell, stamp, 20, push)
    assert cell.drain()[-1], 'the push is not detected'
    # No more wrenches: the last flag (true) must not stand for a live judgement.
    moment = len(cell.diagnostics)
    assert rh.wait_for(lambda: any(
        'wrench stream stopped' in array.status[0].message
        for array in cell.diagnostics[moment:]), 3.0)
    status, values = next_status(cell)
    assert status.level == DiagnosticStatus.ERROR
    assert 'wrench stream stopped' in status.message
    assert values['state'] == 'fault'
    assert status.message != 'clear' and values['state'] != 'clear'
    # The stream comes back (the push has ended): judged normally after the release.
    stamp = feed(cell, stamp, 80, load)
    assert_judged_normally(cell, load, stamp)


def test_simulated_time_jumping_back_resets_without_a_stale_estimate(make_cell, dynamics):
    """
    Replay a bag in a loop with ``use_sim_time``: /clock and every stamp jump back.

    Before the jump a push on link 3 is active (contact points published); the loop then
    starts again from the bag's beginning: no contact point until a new collision, normal
    judgement, and the new push is located where it is, not where the old one was.
    """
    cell = make_cell(use_sim_time=True, diagnostics__period=0.05)
    clock_pub = cell.driver.create_publisher(
        Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    assert rh.wait_for(lambda: clock_pub.get_subscription_count() > 0, 5.0)
    omega = 0.5  # rad/s, joint 1
    dq = np.array([omega, 0.0, 0.0])
    force = np.array([0.0, 15.0, -10.0])  # N, sensor frame

    def q_at(stamp):
        return np.array([omega * (stamp - T0), -math.pi / 6, -math.pi / 4])

    def contact(stamp, local):
        return (dynamics.sensor_M_links(q_at(stamp))[3] @ local)[:3]

    def play(count, local):
        """Play the bag from ``T0``: free motion, then a push at ``local`` from sample 100."""
        tn.preroll(cell, T0, q_at, dq)
        for k in range(count):
            stamp = T0 + k * DT
            if k % 5 == 0:
                clock = Clock()
                clock.clock.sec = int(stamp)
                clock.clock.nanosec = int(round((stamp - int(stamp)) * 1e9))
                clock_pub.publish(clock)
            if k % 2 == 0:
                cell.joints(stamp + JOINT_LEAD, q_at(stamp + JOINT_LEAD), dq)
            wrench = dynamics.sensor_wrench(q_at(stamp), dq, np.zeros(3))
            if k >= 100:
                wrench = wrench + np.concatenate((force, np.cross(contact(stamp, local),
                                                                  force)))
            cell.wrench(stamp, wrench)

    # Points on link 3's skeleton (its x axis), 0.1 m apart.
    first_point, second_point = np.array([0.15, 0.0, 0.0, 1.0]), np.array([0.05, 0.0, 0.0, 1.0])
    play(250, first_point)
    flags = cell.drain()
    assert flags[-1] and not any(flags[:100]), 'the first push was not detected'
    assert rh.wait_for(lambda: cell.points, 2.0)
    assert cell.diagnostics, 'no /diagnostics on simulated time'

    # The bag loops: back to its start (0.25 s back), free motion, then another push.
    jump, points_before = len(cell.collisions), len(cell.points)
    compensated_before = len(cell.compensated)
    diagnostics_before = len(cell.diagnostics)
    play(350, second_point)
    flags = cell.drain()[jump:]
    assert not cell.spinner.errors, 'the node raised'
    assert not any(flags[:100]), \
        f'{sum(flags[:100])} of the first 100 samples after the jump flagged (stale state?)'
    assert all(flags[105:]), 'the push after the jump was not detected'
    onset = T0 + flags.index(True) * DT
    after = cell.points[points_before:]
    stale = [p for p in after if rh.stamp_of(p) < onset - 1e-9]
    assert not stale, f'{len(stale)} contact points after the jump before a new collision'
    assert after, 'no contact point for the push after the jump'
    late = after[-1]
    estimate = np.array([late.point.x, late.point.y, late.point.z])
    error = np.linalg.norm(estimate - contact(rh.stamp_of(late), second_point))
    stale_error = np.linalg.norm(estimate - contact(rh.stamp_of(late), first_point))
    # The two points are 0.1 m apart: an estimate mixing in the old frames lands between.
    assert error < 0.01 and stale_error > 0.08, \
        f'contact point {error * 1e3:.1f} mm off, {stale_error * 1e3:.1f} mm from the old one'
    free = [msg.wrench for msg in cell.compensated[compensated_before:]
            if rh.stamp_of(msg) < T0 + 100 * DT]
    free = np.array([(w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
                     for w in free])
    assert len(free) == 100 and np.abs(free).max() < 1e-4, 'free motion not compensated'
    # /diagnostics keep coming on the looped clock.
    assert len(cell.diagnostics) >= diagnostics_before + 2, \
        'no /diagnostics after simulated time jumped back'


# -- Parameters at run time ---------------------------------------------------------------

NAN = math.nan
# Every changeable parameter: (name, a valid value, invalid values).
CHANGEABLE = {
    'sensor.frame_id': ('ft_sensor', [1.0, ['ft_sensor']]),
    'sensor.bias': ([0.1] * 6, ['x', [0.0] * 5, [0.0] * 7, [NAN] + [0.0] * 5,
                                [math.inf] + [0.0] * 5, [0, 0, 0, 0, 0, 0]]),
    'detection.force_threshold': ([1.0] * 3, [1.0, [1.0] * 2, [1.0] * 4, [NAN] * 3,
                                              [0.0, 1.0, 1.0], [1.0, -1.0, 1.0], [1, 1, 1]]),
    'detection.torque_threshold': ([0.1] * 3, ['0.1', [0.1] * 2, [0.1, NAN, 0.1],
                                               [0.1, 0.1, 0.0], [-0.1] * 3]),
    'detection.debounce_time': (0.004, [[0.004], 1, NAN, -0.001, math.inf]),
    'detection.release_time': (0.1, ['long', NAN, -0.1]),
    'joint_state_timeout': (0.08, [[0.08], NAN, 0.0, -0.05, math.inf]),
    'joint_state_max_jerk': (30.0, ['x', NAN, -1.0, 30]),
    'joint_state_delay': (-0.002, ['x', NAN, [0.03], 1.5, -1.5]),
    'tare.samples': (50, [50.0, '50', 0, -5]),
    'tare.timeout': (2.0, [2, NAN, 0.0, -1.0]),
    'payload.mass': (0.0, ['x', NAN, -1.0, 1]),  # 0: the static input stays valid
    'payload.frame': ('', ['tool0', 1.0]),  # D-H: only its last link's frame
    'payload.com': ([0.0, 0.0, 0.05], [[0.0] * 2, [NAN] * 3, 0.05]),
    'payload.inertia': ([0.01, 0.0, 0.0, 0.01, 0.0, 0.01],
                        [[0.01] * 5, [-0.01, 0.0, 0.0, 0.01, 0.0, 0.01]]),
}


def test_every_changeable_parameter_has_a_case():
    changeable = {spec.name for spec in config.SPECS if not spec.read_only}
    assert changeable == set(CHANGEABLE)


def _shown(value):
    return value if not isinstance(value, float) or not math.isnan(value) else 'nan'


def test_invalid_run_time_changes_are_refused_and_the_old_value_kept(make_cell, load):
    cell = make_cell()
    refused_silently = []
    accepted = []
    for name, (valid, invalid) in CHANGEABLE.items():
        result = cell.set_params(**{name.replace('.', '__'): valid})[0]
        assert result.successful, f'{name}={valid!r} refused: {result.reason}'
        for value in invalid:
            result = cell.set_params(**{name.replace('.', '__'): value})[0]
            if result.successful:
                accepted.append(f'{name}={_shown(value)!r}')
                cell.set_params(**{name.replace('.', '__'): valid})
                continue
            if not result.reason:
                refused_silently.append(f'{name}={_shown(value)!r}')
            kept = cell.get_param(name)
            assert kept == valid, f'{name}: {kept!r} after refusing {_shown(value)!r}'
    assert not accepted, 'invalid values accepted: ' + ', '.join(accepted)
    assert not refused_silently, 'refused without a reason: ' + ', '.join(refused_silently)
    assert cell.set_params(sensor__bias=[0.0] * 6)[0].successful
    # The node still runs with the valid values it took (thresholds, timeout ...).
    stamp = start(cell, load)
    assert_judged_normally(cell, load, stamp)


def test_refusal_reasons_name_the_parameter(make_cell):
    # Type mismatches are refused by rclpy itself ("Wrong parameter type, expected
    # 'Type.BOOL' got 'Type.INTEGER'"), without the name: not checked here.
    cell = make_cell()
    for name, value in (('detection.force_threshold', [1.0, -1.0, 1.0]),
                        ('detection.force_threshold', [1.0]),
                        ('joint_state_timeout', NAN), ('detection.debounce_time', -1.0),
                        ('tare.samples', 0),
                        ('sensor.bias', [NAN] * 6)):
        result = cell.set_params(**{name.replace('.', '__'): value})[0]
        assert not result.successful
        assert name in result.reason, f'{name}={_shown(value)!r}: {result.reason!r}'


def test_sensor_bias_removes_an_offset_beyond_the_thresholds(make_cell, load):
    cell = make_cell(diagnostics__period=0.2)
    bias = np.array([3.0, -2.0, 1.5, 0.2, -0.15, 0.3])  # above every threshold
    reading = np.array(load) + bias
    tn.preroll(cell, T0, lambda stamp: Q)
    stamp = feed(cell, T0, 20, reading)
    assert all(cell.drain()[5:]), 'the offset exceeds the thresholds: a collision'
    assert cell.set_params(sensor__bias=bias.tolist())[0].successful
    assert cell.get_param('sensor.bias') == pytest.approx(bias.tolist())
    stamp = feed(cell, stamp, 80, reading)  # past the release time
    assert not cell.drain()[-1]
    first = cell.sent
    stamp = feed(cell, stamp, 60, reading)
    assert not any(cell.drain()[first:])
    assert np.abs(compensated_after(cell, T0 + first * DT)).max() < EXACT
    status, values = next_status(cell)
    assert values['bias (N, N m)'] == '[' + ', '.join(f'{v:.4f}' for v in bias) + ']'


# -- ~/tare -------------------------------------------------------------------------------


def _rotating(dynamics, bias):
    """Return q(t), q̇ and the reading of the paper robot turning joint 1 at 0.5 rad/s."""
    dq = np.array([0.5, 0.0, 0.0])

    def q_at(stamp):
        return np.array([0.5 * (stamp - T0), -math.pi / 6, -math.pi / 4])

    def reading(stamp):
        return dynamics.sensor_wrench(q_at(stamp), dq, np.zeros(3)) + bias
    return q_at, dq, reading


def test_tare_during_motion_removes_the_bias(make_cell, dynamics):
    cell = make_cell(tare__samples=100)
    bias = np.array([0.2, -0.1, 0.15, 0.01, -0.02, 0.015])  # below the thresholds
    q_at, dq, reading = _rotating(dynamics, bias)
    tn.preroll(cell, T0, q_at, dq)
    clock = {'k': 0}

    def step(count=1):
        for _ in range(count):
            stamp = T0 + clock['k'] * DT
            if clock['k'] % 2 == 0:
                cell.joints(stamp + JOINT_LEAD, q_at(stamp + JOINT_LEAD), dq)
            cell.wrench(stamp, reading(stamp))
            clock['k'] += 1

    step(100)
    assert not any(cell.drain())
    before = compensated_after(cell, T0 + 50 * DT)
    assert np.abs(before - bias).max() < 1e-4, 'the bias is not what is left'
    response = cell.tare(feed=step)
    assert response.success, response.message
    after_start = T0 + clock['k'] * DT
    step(200)
    assert not any(cell.drain())
    after = compensated_after(cell, after_start)
    assert len(after) == 200
    assert np.abs(after[:, :3]).max() < 1e-3 and np.abs(after[:, 3:]).max() < 1e-4, \
        f'after the tare in motion: {np.abs(after).max(axis=0)}'


def _feed_still(cell, load, clock):
    def step(count=1):
        clock['t'] = feed(cell, clock['t'], 2 * count, load)
    return step


def test_tare_twice_in_a_row_sequentially_succeeds_both_times(make_cell, load):
    cell = make_cell(tare__samples=40)
    clock = {'t': start(cell, load)}
    step = _feed_still(cell, load, clock)
    for attempt in (1, 2):
        response = cell.tare(feed=step)
        assert response.success, f'tare {attempt}: {response.message}'
    assert not any(cell.drain())


def test_a_tare_timing_out_after_one_that_succeeded_is_answered_and_logged(make_cell, load):
    # Both outcomes are logged (at INFO and WARN): rclpy refuses a call site whose
    # severity changes, which would end the service's callback with an exception.
    cell = make_cell(tare__samples=40, tare__timeout=0.3)
    clock = {'t': start(cell, load)}
    step = _feed_still(cell, load, clock)
    assert cell.tare(feed=step).success
    timed_out = cell.tare()  # no samples come
    assert not timed_out.success and 'within 0.3 s' in timed_out.message
    assert cell.tare(feed=step).success
    assert not cell.spinner.errors  # no callback raised


def test_second_tare_while_the_first_runs_is_refused(make_cell, load):
    """README: ``~/tare`` twice -> the second refused while the first runs."""
    cell = make_cell(tare__samples=200, tare__timeout=3.0)
    clock = {'t': start(cell, load)}
    step = _feed_still(cell, load, clock)
    first = cell.tare_client.call_async(Trigger.Request())
    time.sleep(0.2)  # the first tare has started and waits for samples
    second = cell.tare_client.call_async(Trigger.Request())
    step(20)  # 40 samples: not enough to finish the first
    answered = rh.wait_for(second.done, 1.0)
    first_done = first.done()
    deadline = time.monotonic() + 10.0
    while not (first.done() and second.done()) and time.monotonic() < deadline:
        step()
    assert first.done() and second.done(), 'no answer from ~/tare'
    assert first.result().success, first.result().message
    assert answered and not first_done, (
        'the second ~/tare was not answered while the first ran; it got '
        f'{second.result().success}, {second.result().message!r} after the first finished')
    assert not second.result().success
    assert 'already in progress' in second.result().message
