"""
The node's own failure behaviour: errors contained, overload bounded, silence detectable.

Over real topics on localhost with the :class:`test_node.Cell` harness (an in-process
detector with the paper's robot, and a driver node recording every output):

* an unexpected exception (injected into the pipeline or the localizer) is contained at the
  callback boundary: the sample's flag is ``true``, the error is logged with its traceback
  once and counted in ``/diagnostics``; one that keeps recurring makes the process exit
  non-zero (a real process, so a supervisor can restart it);
* a flood of wrenches does not starve ``~/tare``, the parameter services or
  ``/diagnostics``, and the overload shows in the diagnostics;
* the example watcher of ``doc/integration.md``, run as written against a detector process,
  sees a missed deadline when the flags stop, and lost liveliness when the process freezes
  or dies;
* the safety settings are read-only, and a threshold or bias change is logged at WARN with
  the old and the new value;
* joint states stamped far in the past or far ahead from a second publisher (another
  clock) are refused with a warning, the samples judged as before: no flag, no reset.
"""

import math
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import time

from collision_detector.ros import overload
from collision_detector.ros.overload import Budget, COALESCE, Lag, LINGER, serve
from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from rcl_interfaces.msg import Log
import rclpy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
import test_node as tn

DOMAIN = rh.domain_id(5)
REPO_ROOT = Path(__file__).resolve().parent.parent
T0, DT, NAMES = tn.T0, tn.DT, tn.NAMES
ZERO3 = (0.0, 0.0, 0.0)
make_cell = tn.make_cell


@pytest.fixture(scope='module')
def context():
    """Give the module an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


class Rosout:
    """The /rosout lines of one node, recorded by the cell's driver."""

    def __init__(self, cell):
        self.name = cell.namespace.strip('/') + '.collision_detector'
        self.lines = []
        cell.driver.create_subscription(
            Log, '/rosout', self._log, QoSProfile(depth=1000,
                                                  reliability=ReliabilityPolicy.RELIABLE))
        time.sleep(0.3)  # the subscription matches the node's /rosout writer

    def _log(self, msg):
        if msg.name == self.name:
            self.lines.append((msg.level, msg.msg))

    def at(self, level, pattern):
        """Return the lines at ``level`` (a Log constant) whose text matches ``pattern``."""
        return [text for lvl, text in list(self.lines) if lvl == level
                and re.search(pattern, text, re.S)]


def _still(cell, start, count):
    """Feed the still robot at q = 0 (joint states ahead, wrench at its load)."""
    return tn.feed_static(cell, start, count, tn.static_load_at_zero())


# -- errors at the callback boundary ------------------------------------------------------


def test_an_error_in_the_pipeline_is_contained_and_the_sample_unsafe(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    log = Rosout(cell)
    tn.preroll(cell, T0)
    stamp = _still(cell, T0, 60)
    assert not any(cell.drain())
    pipeline = cell.detector.pipeline
    judge = pipeline.process
    broken = set()

    def failing(stamp, wrench, frame_id=''):
        # Degenerate frames in a localizer raise this from np.linalg.solve.
        if len(broken) < 30:
            broken.add(stamp)
            raise np.linalg.LinAlgError('Singular matrix')
        return judge(stamp, wrench, frame_id)

    pipeline.process = failing
    first = cell.sent
    stamp = _still(cell, stamp, 100)
    flags = cell.drain()[first:]
    assert len(flags) == 100, 'not one flag per wrench'
    assert flags[:30] == [True] * 30, 'a sample that raised was not judged unsafe'
    assert not any(flags[40:]), 'not judged normally again after the error passed'
    assert rh.wait_for(lambda: log.at(Log.ERROR, r'LinAlgError.*Traceback'), 2.0)
    assert len(log.at(Log.ERROR, 'Traceback')) == 1, 'the traceback is not logged once'
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert values['unexpected errors'] == '30'
    assert 'LinAlgError' in values['last unexpected error']
    assert cell.detector.fatal is None
    # The ERROR level covers the period of the errors; by now a clear one followed.
    levels = [msg.status[0].level for msg in cell.diagnostics]
    assert DiagnosticStatus.ERROR in levels


def test_an_error_in_the_localizer_during_a_push_keeps_the_flag_true(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    tn.preroll(cell, T0)
    stamp = _still(cell, T0, 40)
    localizer = cell.detector.pipeline.settled.localizer

    def degenerate():
        raise np.linalg.LinAlgError('Singular matrix')

    localizer.estimate = degenerate
    push = tn.static_load_at_zero() + [0.0, 0.0, 20.0, 0.0, 0.0, 0.0]
    first = cell.sent
    stamp = tn.feed_static(cell, stamp, 80, push)
    flags = cell.drain()[first:]
    # The first 2 ms are the debounce; from then on the collision (or the error) holds.
    assert all(flags[5:]), 'a push with a failing localizer was not flagged throughout'
    assert cell.detector.fatal is None


def test_an_error_storing_a_joint_state_makes_the_state_unknown(make_cell):
    cell = make_cell()
    tn.preroll(cell, T0)
    stamp = _still(cell, T0, 40)
    pipeline = cell.detector.pipeline
    store = pipeline.add_joint_state
    calls = []

    def failing(*args):
        calls.append(args[0])
        if len(calls) == 1:
            raise ValueError('injected')
        return store(*args)

    pipeline.add_joint_state = failing
    first = cell.sent
    stamp = _still(cell, stamp, 100)
    flags = cell.drain()[first:]
    # The buffers are distrusted: unknown (fail-safe) until fresh joint states rebuild
    # them, then judged normally.
    assert any(flags), 'the state was not unknown after the failed joint state'
    assert not any(flags[-20:])


def test_a_recurring_error_ends_the_in_process_node_state(make_cell):
    cell = make_cell()
    guard = cell.detector._guard
    guard.fatal_after = 0.3

    def failing(stamp, wrench, frame_id=''):
        raise RuntimeError('always')

    cell.detector.pipeline.process = failing
    stamp = T0
    deadline = time.monotonic() + 5.0
    while cell.detector.fatal is None and time.monotonic() < deadline:
        stamp = _still(cell, stamp, 20)
    assert cell.detector.fatal is not None and 'RuntimeError' in cell.detector.fatal
    assert all(cell.drain())


def _env():
    env = rh.isolate(DOMAIN)
    env['PYTHONPATH'] = os.pathsep.join(
        p for p in (str(REPO_ROOT), env.get('PYTHONPATH', '')) if p)
    return env


def _patched_detector(process_body, namespace, log, *ros_args):
    """
    Start the detector's ``main`` in a process whose ``Pipeline.process`` is replaced.

    ``process_body`` is the body (Python source, 4-space indented) of
    ``process(self, *args, **kwargs)``; ``judge`` is the original method.
    """
    code = ('import os, sys, time\n'
            'import numpy\n'
            'from collision_detector import pipeline\n'
            'judge = pipeline.Pipeline.process\n'
            'def process(self, *args, **kwargs):\n'
            + process_body +
            'pipeline.Pipeline.process = process\n'
            'from collision_detector.ros import node\n'
            'sys.exit(node.main(sys.argv))\n')
    return subprocess.Popen(
        [sys.executable, '-c', code, '--ros-args', '-r', f'__ns:={namespace}', *ros_args,
         '--params-file', str(tn.PAPER_ROBOT)], env=_env(), stdout=log,
        stderr=subprocess.STDOUT)


def test_a_recurring_error_makes_the_process_exit_non_zero(tmp_path):
    log_path = tmp_path / 'detector.log'
    with open(log_path, 'w') as log, rh.ros_context(DOMAIN) as context:
        process = _patched_detector(
            "    raise numpy.linalg.LinAlgError('Singular matrix')\n", '/exit_test', log)
        node = rclpy.create_node('feeder', namespace='/exit_test', context=context)
        flags = []
        node.create_subscription(Bool, 'collision_detector/collision',
                                 lambda msg: flags.append(msg.data), 100)
        publisher = node.create_publisher(WrenchStamped, 'wrench', 100)
        spinner = rh.Spinner(context, [node])
        try:
            stamp = T0
            deadline = time.monotonic() + 40.0
            while process.poll() is None and time.monotonic() < deadline:
                publisher.publish(rh.wrench_msg(stamp, tn.static_load_at_zero()))
                stamp += DT
                time.sleep(DT)
            status = process.poll()
        finally:
            if process.poll() is None:
                process.kill()
            process.wait()
            spinner.shutdown()
    output = log_path.read_text(errors='replace')
    assert status == 3, f'exit status {status}:\n{output[-2000:]}'
    assert flags and all(flags), 'a flag of a failing sample was not true'
    assert output.count('Traceback') == 1, output[-2000:]
    assert 'exiting for a restart' in output


# -- overload -----------------------------------------------------------------------------


FLOOD = """
import signal, sys, time
import rclpy
from rclpy.signals import SignalHandlerOptions
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
sys.path.insert(0, sys.argv[1])
import ros_helpers as rh
import test_node as tn
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
node = rclpy.create_node('flood', namespace=sys.argv[2])
wrenches = node.create_publisher(WrenchStamped, 'wrench', 1000)
joints = node.create_publisher(JointState, 'joint_states', 1000)
while not wrenches.get_subscription_count() and not stop:
    time.sleep(0.01)
stamp, count, ends = tn.T0, 0, time.monotonic() + float(sys.argv[3])
load = tn.static_load_at_zero()
while time.monotonic() < ends and not stop:
    if count % 2 == 0:
        joints.publish(rh.joint_state_msg(stamp + tn.JOINT_LEAD, tn.NAMES, (0.0,) * 3))
    wrenches.publish(rh.wrench_msg(stamp, load))
    stamp, count = stamp + tn.DT, count + 1
node.destroy_node()
rclpy.try_shutdown()
"""


def _end_flood(flood, node, topic: str, others: int):
    """
    Stop a flood process cleanly and wait until ``node`` sees its writers gone.

    A killed writer leaves its readers matched until its lease runs out; destroying the
    flooded node meanwhile crashed the test process in rclpy's ``destroy_node`` now and then.
    ``others``: the writers on ``topic`` that stay (the test's own).
    """
    if flood.poll() is None:
        flood.terminate()
        try:
            flood.wait(10.0)
        except subprocess.TimeoutExpired:
            flood.kill()
            flood.wait()
    rh.wait_for(lambda: 'flood' not in node.get_node_names(), 10.0)
    rh.wait_for(lambda: node.count_publishers(topic) <= others, 10.0)


def test_a_flood_of_wrenches_does_not_starve_the_services(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    # The flood from a process of its own: as fast as one core publishes, far faster than
    # the node judges.
    flood = subprocess.Popen([sys.executable, '-c', FLOOD, str(REPO_ROOT / 'test'),
                              cell.namespace, '60'], env=_env())
    try:
        assert rh.wait_for(lambda: len(cell.collisions) > 200, 30.0), 'no flood arrived'
        moment = len(cell.diagnostics)
        # Each answer must come while the flood still runs (an unbounded drain answers
        # only once the input stops).
        threshold = cell.parameters.get_parameters(['detection.force_threshold'])
        assert rh.wait_for(threshold.done, 30.0) and flood.poll() is None, \
            'the parameter service was not answered during the flood'
        tare = cell.tare_client.call_async(Trigger.Request())
        assert rh.wait_for(tare.done, 30.0) and flood.poll() is None, \
            '~/tare was not answered during the flood'
        assert rh.wait_for(lambda: len(cell.diagnostics) >= moment + 3, 30.0) \
            and flood.poll() is None, '/diagnostics stopped during the flood'
        load = cell.diagnostics[-1].status[1]
    finally:
        _end_flood(flood, cell.driver, f'{cell.namespace}/wrench', others=1)
    assert load.name == 'collision_detector: load'
    values = {entry.key: entry.value for entry in load.values}
    # The overload is visible: wake-ups ended on the budget, samples lost in the queue.
    assert int(values['wake-ups cut short (input left queued)']) > 0, values
    assert int(values['dropped samples (stamp gaps)']) > 0, values
    assert cell.get_param('tare.samples') == 100


def test_a_flood_does_not_starve_the_services_of_the_node_s_main(tmp_path):
    # As the in-process flood test, against the process main runs (its own executor and
    # spin loop): ~/tare, twice, and /diagnostics keep being served.
    log_path = tmp_path / 'detector.log'
    namespace = '/flood_main'
    with open(log_path, 'w') as log, rh.ros_context(DOMAIN) as context:
        process = subprocess.Popen(
            [sys.executable, '-m', 'collision_detector.ros.node', '--ros-args', '-r',
             f'__ns:={namespace}', '-r', f'/diagnostics:={namespace}/diagnostics', '-p',
             'diagnostics.period:=0.2', '-p', 'tare.timeout:=1.0', '--params-file',
             str(tn.PAPER_ROBOT)], env=_env(), stdout=log, stderr=subprocess.STDOUT)
        node = rclpy.create_node('client', namespace=namespace, context=context)
        flags, diagnostics = [], []
        node.create_subscription(Bool, 'collision_detector/collision',
                                 lambda msg: flags.append(msg.data), 1000)
        node.create_subscription(DiagnosticArray, 'diagnostics', diagnostics.append, 100)
        tare = node.create_client(Trigger, 'collision_detector/tare')
        spinner = rh.Spinner(context, [node])
        flood = None
        try:
            assert tare.wait_for_service(timeout_sec=30.0), 'the detector did not start'
            flood = subprocess.Popen([sys.executable, '-c', FLOOD, str(REPO_ROOT / 'test'),
                                      namespace, '90'], env=_env())
            assert rh.wait_for(lambda: len(flags) > 1000, 30.0), 'no flood arrived'
            for attempt in (1, 2):  # answered (done, or timed out: the flood is lossy)
                answer = tare.call_async(Trigger.Request())
                assert rh.wait_for(answer.done, 30.0) and flood.poll() is None, \
                    f'~/tare ({attempt}) was not answered during the flood'
            moment = len(diagnostics)
            assert rh.wait_for(lambda: len(diagnostics) >= moment + 3, 30.0) \
                and flood.poll() is None, '/diagnostics stopped during the flood'
            process.send_signal(signal.SIGINT)
            status = process.wait(30.0)
        finally:
            if flood is not None:
                _end_flood(flood, node, f'{namespace}/wrench', others=0)
            if process.poll() is None:
                process.kill()
                process.wait()
            spinner.shutdown()
    assert status == 0, log_path.read_text(errors='replace')[-2000:]


# -- silence is detectable downstream -----------------------------------------------------


def _doc_watcher():
    """Run the example subscriber of doc/integration.md as written; return its class."""
    text = (REPO_ROOT / 'doc' / 'integration.md').read_text()
    blocks = re.findall(r'```python\n(.*?)```', text, re.S)
    example = [block for block in blocks if 'class CollisionWatch' in block]
    assert len(example) == 1
    namespace = {}
    exec(compile(example[0], 'doc/integration.md', 'exec'), namespace)
    return namespace['CollisionWatch']


def test_the_documented_watcher_sees_a_stall_and_a_death(tmp_path):
    # The detector in a process of its own: DDS asserts a writer's automatic liveliness
    # towards other participants (a process), which is what a consumer is.
    watch_class = _doc_watcher()
    log_path = tmp_path / 'detector.log'
    with open(log_path, 'w') as log, rh.ros_context(DOMAIN) as context:
        process = subprocess.Popen(
            [sys.executable, '-m', 'collision_detector.ros.node', '--ros-args', '-r',
             '__ns:=/watched', '--params-file', str(tn.PAPER_ROBOT)], env=_env(),
            stdout=log, stderr=subprocess.STDOUT)
        node = rclpy.create_node('bridge', namespace='/watched', context=context)
        watch = watch_class(node, topic='/watched/collision_detector/collision',
                            deadline=0.05, lease=0.5)
        wrenches = node.create_publisher(WrenchStamped, 'wrench', 100)
        joints = node.create_publisher(JointState, 'joint_states', 100)
        spinner = rh.Spinner(context, [node])
        clock = {'stamp': T0}

        def feed(seconds):
            """Feed the still robot in real time; return whether the watcher saw it safe."""
            safe = False
            ends = time.monotonic() + seconds
            while time.monotonic() < ends:
                stamp = clock['stamp']
                joints.publish(rh.joint_state_msg(stamp + tn.JOINT_LEAD, NAMES, ZERO3))
                wrenches.publish(rh.wrench_msg(stamp, tn.static_load_at_zero()))
                clock['stamp'] = stamp + DT
                time.sleep(DT)
                safe = safe or watch.safe
            return safe

        try:
            assert rh.wait_for(lambda: watch.alive, 30.0), \
                'liveliness never asserted:\n' + log_path.read_text()[-2000:]
            assert feed(1.0), 'the watcher never saw the clear flags'
            # The sensor stops, so does ~/collision: a missed deadline, unsafe.
            assert rh.wait_for(lambda: watch.deadlines_missed > 0 and not watch.safe, 2.0)
            assert watch.alive
            assert feed(0.5), 'not safe again once the flags came back'
            missed = watch.deadlines_missed
            # The node freezes (a stall of the whole process): deadline, then liveliness.
            process.send_signal(signal.SIGSTOP)
            feed(0.1)
            assert rh.wait_for(lambda: watch.deadlines_missed > missed and not watch.safe,
                               2.0), 'a frozen node was not seen'
            assert rh.wait_for(lambda: not watch.alive, 3.0), 'liveliness kept while frozen'
            process.send_signal(signal.SIGCONT)
            assert rh.wait_for(lambda: watch.alive, 5.0)
            # The node dies: liveliness lost for good.
            assert feed(0.5)
            process.kill()
            assert rh.wait_for(lambda: not watch.alive and not watch.safe, 3.0), \
                'the watcher did not see the detector die'
        finally:
            if process.poll() is None:
                process.send_signal(signal.SIGCONT)
                process.kill()
            process.wait()
            spinner.shutdown()


def test_the_collision_publisher_offers_deadline_and_liveliness(make_cell):
    cell = make_cell()
    topic = f'{cell.namespace}/collision_detector/collision'
    info = cell.driver.get_publishers_info_by_topic(topic)
    assert len(info) == 1
    qos = info[0].qos_profile
    assert 0 < qos.deadline.nanoseconds <= 20_000_000
    assert 0 < qos.liveliness_lease_duration.nanoseconds <= 500_000_000
    assert qos.liveliness == rclpy.qos.LivelinessPolicy.AUTOMATIC


# -- safety settings ----------------------------------------------------------------------


def test_safety_settings_are_read_only_and_changes_logged(make_cell):
    cell = make_cell()
    log = Rosout(cell)
    for name, value in (('fail_safe', False), ('sensor.saturation', [1e6] * 6)):
        result = cell.set_params(**{name.replace('.', '__'): value})[0]
        assert not result.successful and 'read-only' in result.reason, name
    assert cell.get_param('fail_safe') is True
    assert cell.set_params(detection__force_threshold=[1.0, 2.0, 3.0])[0].successful
    assert cell.set_params(sensor__bias=[0.5, 0.0, 0.0, 0.0, 0.0, 0.0])[0].successful
    assert rh.wait_for(lambda: len(log.at(Log.WARN, 'safety settings changed')) == 2, 2.0)
    threshold, bias = log.at(Log.WARN, 'safety settings changed')
    assert 'detection.force_threshold: [0.4923, 0.4923, 0.4923] -> [1.0, 2.0, 3.0]' \
        in threshold
    assert 'sensor.bias: not set -> [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]' in bias
    assert cell.set_params(payload__mass=0.5)[0].successful
    assert rh.wait_for(lambda: log.at(Log.INFO, r'payload\.mass: 0\.0 -> 0\.5'), 2.0)
    assert len(log.at(Log.WARN, 'safety settings changed')) == 2


def test_setting_the_bias_to_its_configured_value_undoes_a_tare(make_cell):
    cell = make_cell(tare__samples=50)
    offset = np.array([0.2, -0.1, 0.15, 0.01, 0.0, -0.02])  # below the thresholds
    reading = tn.static_load_at_zero() + offset
    clock = {'t': T0}

    def feed(count=1):
        clock['t'] = tn.feed_static(cell, clock['t'], count, reading)

    tn.preroll(cell, T0)
    feed(40)
    done = cell.tare(feed=feed)
    assert done.success, done.message
    # sensor.bias is not given (zeros): setting it to zeros is a change to its configured
    # value, and it must replace the tare's bias.
    assert cell.set_params(sensor__bias=[0.0] * 6)[0].successful
    sent = cell.sent
    feed(30)
    cell.drain()
    assert rh.wait_for(lambda: len(cell.compensated) == cell.sent, 2.0)
    for msg in cell.compensated[sent:]:
        force, torque = msg.wrench.force, msg.wrench.torque
        got = np.array([force.x, force.y, force.z, torque.x, torque.y, torque.z])
        np.testing.assert_allclose(got, offset, atol=1e-6)


def test_saturation_flag_edge_log_count_and_marker_agree(make_cell):
    saturation = [60.0, 60.0, 100.0, 20.0, 20.0, 20.0]  # at q = 0 the robot loads 88 N, 10.7 N m
    cell = make_cell(diagnostics__period=0.2, sensor__saturation=saturation)
    log = Rosout(cell)
    tn.preroll(cell, T0)
    stamp = _still(cell, T0, 40)
    clipped = tn.static_load_at_zero()
    clipped[2] = -100.0
    first = cell.sent
    stamp = tn.feed_static(cell, stamp, 1, clipped)
    stamp = _still(cell, stamp, 100)  # past the release time
    flags = cell.drain()[first:]
    assert flags[0], 'the saturated sample was not a collision'
    assert not any(flags[-20:])
    # The one saturated sample started a collision: the edge is logged, counted, and its
    # end clears the marker.
    saturated_at = f'{T0 + first * DT:.6f}'
    assert rh.wait_for(lambda: log.at(Log.INFO, f'collision at {saturated_at}'), 2.0), \
        log.lines[-5:]
    assert rh.wait_for(lambda: log.at(Log.INFO, 'collision ended'), 2.0)
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert values['collision count'] == '1'
    assert any(marker.action == marker.DELETE for marker in cell.markers)


def _judged_beside_strays(cell, strays, alone=()):
    """
    Feed 300 samples of the still robot with ``strays(k, stamp)`` (stamps, s) published too.

    A second publisher on joint_states: the same joints at another pose on its own clock,
    each of its stamps published after the robot's joint state of sample ``k`` (those
    offset by ``alone`` (s) from the first sample's stamp before the first one). Asserts
    every sample judged as without them (unflagged, compensated to zero at the robot's
    own pose: the stray's is 88 N away), no reset; returns the log and the diagnostics'
    values after.
    """
    log = Rosout(cell)
    tn.preroll(cell, T0)
    start = _still(cell, T0, 60)
    first = cell.sent
    load = tn.static_load_at_zero()
    stray = (0.4, -0.3, 0.2)
    for offset in alone:
        cell.joints(start + offset, stray)
    for k in range(300):
        stamp = start + k * DT
        if k % 2 == 0:
            cell.joints(stamp + tn.JOINT_LEAD, ZERO3)
        for stray_stamp in strays(k, stamp):
            cell.joints(stray_stamp, stray)
        cell.wrench(stamp, load)
    flags = cell.drain()[first:]
    assert len(flags) == 300 and not any(flags), f'{sum(flags)} of 300 samples flagged'
    assert rh.wait_for(lambda: len([m for m in cell.compensated
                                    if rh.stamp_of(m) >= start - 1e-9]) == 300, 2.0)
    for msg in cell.compensated:
        force, torque = msg.wrench.force, msg.wrench.torque
        assert math.hypot(force.x, force.y, force.z) < 1e-6
        assert math.hypot(torque.x, torque.y, torque.z) < 1e-6
    assert not log.at(Log.WARN, 'buffers reset')
    return log, cell.diagnostic_after(len(cell.diagnostics))[1]


def test_stray_joint_states_far_in_the_past_are_refused_and_judging_goes_on(make_cell):
    cell = make_cell(diagnostics__period=0.1)

    def strays(k, stamp):
        # A clock a second behind: one alone, then one after every 10th joint state of
        # the robot. And, in the first half, a clock a second ahead (held, then refused).
        return [stamp - 1.0] * (k % 20 == 0) + [stamp + 1.0] * (k % 20 == 10 and k < 150)

    log, values = _judged_beside_strays(cell, strays, alone=(-1.0,))
    assert rh.wait_for(lambda: log.at(Log.WARN, r'before the newest \(1 in a row'), 2.0)
    assert 'before the newest' in values['last joint_states problem']


def test_stray_joint_states_far_ahead_are_held_refused_and_judging_goes_on(make_cell):
    cell = make_cell(diagnostics__period=0.1)

    def strays(k, stamp):
        # The wall clock, far ahead of the robot's (simulated) time: one after every 10th
        # joint state of the robot.
        return [stamp + 1.7e9] * (k % 20 == 10)

    log, values = _judged_beside_strays(cell, strays)
    assert rh.wait_for(lambda: log.at(Log.WARN, 'after the newest.* held until the next'), 2.0)
    assert 'a stray; sample dropped' in values['last joint_states problem']


def _feed(lag, rate, count, start, waited):
    """
    Take ``count`` samples of a ``rate`` (Hz) stream from ``start`` (s), each ``waited`` s.

    Each arrives at its stamp.
    """
    for k in range(count):
        stamp = start + k / rate
        lag.sample(stamp, stamp + waited, stamp)


def test_a_sample_is_stale_once_it_waited_half_the_input_queue_s_span():
    # A 1000-deep queue at 5 kHz spans 200 ms: samples that waited over 100 ms are flagged
    # unsafe unjudged, so the node catches up before the queue overflows and loses samples
    # without a flag.
    lag = Lag(late_after=0.05, stale_after=0.5, queue_depth=1000)
    _feed(lag, 5000.0, Lag.PERIOD_SAMPLES - 1, 10.0, 0.001)
    assert lag.stale_limit == 0.5  # not yet a period's worth of samples
    _feed(lag, 5000.0, 1, 11.0, 0.001)
    assert lag.period == pytest.approx(2e-4) and lag.stale_limit == pytest.approx(0.1)
    assert lag.late == lag.stale == 0
    # Behind from the start: the queue lost two samples in three, but not between two of
    # those taken; 80 ms is late, not stale.
    behind = Lag(late_after=0.05, stale_after=0.5, queue_depth=1000)
    for k in range(Lag.PERIOD_SAMPLES):
        stamp = 20.0 + (k // 2 * 3 + k % 2) / 5000.0  # pairs of consecutive samples
        behind.sample(stamp, stamp + 0.08, stamp)
    assert behind.period == pytest.approx(2e-4) and behind.stale_limit == pytest.approx(0.1)
    assert (behind.late, behind.stale) == (Lag.PERIOD_SAMPLES, 0)
    _feed(behind, 5000.0, 10, 30.0, 0.15)
    assert (behind.late, behind.stale) == (Lag.PERIOD_SAMPLES + 10, 10)


def test_the_input_period_ignores_pauses_steps_back_and_missing_stamps():
    lag = Lag(late_after=0.05, stale_after=0.5, queue_depth=1000)
    for k in range(Lag.PERIOD_SAMPLES):
        stamp = 10.0 + k / 5000.0 + (1.0 if k > 100 else 0.0)  # a pause of a second
        lag.sample(stamp, stamp + 0.001, stamp if k % 7 else (math.nan, 1.0)[k % 2])
    assert lag.period == pytest.approx(2e-4)
    # Where the queue spans less than late_after, a sample is stale once it is late.
    fast = Lag(late_after=0.05, stale_after=0.5, queue_depth=1000)
    _feed(fast, 50000.0, Lag.PERIOD_SAMPLES, 10.0, 0.001)
    assert fast.stale_limit == 0.05


def test_at_1_khz_and_without_a_queue_depth_stale_means_half_a_second():
    for depth, rate in ((1000, 1000.0), (None, 5000.0)):
        lag = Lag(late_after=0.05, stale_after=0.5, queue_depth=depth)
        _feed(lag, rate, 2 * Lag.PERIOD_SAMPLES, 10.0, 0.001)
        assert lag.stale_limit == pytest.approx(0.5)
        _feed(lag, rate, 10, 20.0, 0.3)
        assert (lag.late, lag.stale) == (10, 0)


class _Clock:
    """A monotonic clock and a sleep that advances it: a wake-up's timeline, exactly."""

    def __init__(self):
        self.now = 100.0
        self.slept = []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float):
        assert seconds >= 0.0
        self.slept.append(seconds)
        self.now += seconds


def _wake_up(monkeypatch, period: float, arrivals, budget: float = 0.01, work: float = 5e-5):
    """
    Run one :func:`serve` on a fake clock.

    Returns the drains' times (s from the start), the waits' timeouts (s), the sleeps (s)
    and the wake-up's end (s from the start).

    A wrench arrives at each time in ``arrivals`` (s from the start); each drain takes
    ``work`` s. ``period`` (s) is the input period the node measured (0: not yet).
    """
    clock = _Clock()
    monkeypatch.setattr(overload, 'time', clock)
    start = clock.now
    pending = sorted(start + a for a in arrivals)
    drains, timeouts = [], []

    def drain() -> bool:
        drains.append(clock.now - start)
        while pending and pending[0] <= clock.now:
            pending.pop(0)
        clock.now += work
        return True

    class Waiting:
        def wait(self, timeout: float) -> bool:
            timeouts.append(timeout)
            if pending and pending[0] <= clock.now + timeout:
                clock.now = max(clock.now, pending[0])
                return True
            clock.now += timeout
            return False

    lag = Lag(queue_depth=1000)
    lag.period = period
    wake_up = Budget(budget, clock=clock.monotonic)
    wake_up.start()
    serve(drain, lambda: None, wake_up, Waiting(), lag)
    return drains, timeouts, clock.slept, clock.now - start


def test_a_fast_stream_is_taken_at_most_once_per_coalesce_a_slow_one_as_it_comes(monkeypatch):
    # 5 kHz: a wrench every 200 µs. The drains come no closer than COALESCE apart (a few
    # samples each), every sample is still taken within the wake-up, none later than
    # COALESCE after it arrived.
    arrivals = [k * 2e-4 for k in range(40)]
    drains, timeouts, slept, _ = _wake_up(monkeypatch, 2e-4, arrivals)
    gaps = np.diff(drains)
    assert gaps.min() >= COALESCE - 1e-12 and len(drains) <= 0.01 / COALESCE + 1
    assert max(timeouts) <= LINGER and slept
    taken = np.take(drains, np.searchsorted(drains, arrivals))  # the drain taking each
    assert (taken - np.array(arrivals)).max() <= COALESCE + 5e-5 + 1e-12
    # 1 kHz, and a stream whose period is not known yet: every wrench wakes a drain of
    # its own at once, and the wake-up never sleeps.
    for period in (1e-3, 0.0):
        arrivals = [k * 1e-3 for k in range(1, 9)]
        drains, _, slept, _ = _wake_up(monkeypatch, period, arrivals)
        assert not slept and drains[1:] == pytest.approx(arrivals)


def test_a_wake_up_ends_with_its_budget_or_when_no_wrench_comes(monkeypatch):
    # A steady 5 kHz stream: the wake-up ends on its budget (the executor then serves
    # timers and services), its sleeps never past it.
    drains, timeouts, slept, end = _wake_up(monkeypatch, 2e-4,
                                            [k * 2e-4 for k in range(500)], budget=0.0042)
    assert drains[-1] < 0.0042 and end <= 0.0042 + 5e-5 + 1e-12 and min(timeouts) > 0.0
    # The stream stops: the wake-up waits LINGER for a wrench, then returns.
    drains, timeouts, _, _ = _wake_up(monkeypatch, 1e-3, [0.001], budget=0.05)
    assert len(drains) == 2 and timeouts[-1] == pytest.approx(LINGER)


def _stale(loads):
    values = {entry.key: entry.value for entry in loads[-1].values} if loads else {}
    return int(values.get('stale samples (flagged unsafe unjudged)', 0))


def test_a_stall_s_backlog_is_flagged_unsafe_then_the_node_catches_up(tmp_path):
    # The detector (a process of its own) stalls for 0.8 s in one judgement, when told to,
    # while the sensor keeps streaming at 1 kHz: 800 wrenches and 400 joint states queue up
    # behind it and come as one burst.
    trigger = tmp_path / 'stall'
    log_path = tmp_path / 'detector.log'
    with open(log_path, 'w') as log, rh.ros_context(DOMAIN) as context:
        process = _patched_detector(
            f'    if os.path.exists({str(trigger)!r}):\n'
            f'        os.remove({str(trigger)!r})\n'
            '        time.sleep(0.8)\n'
            '    return judge(self, *args, **kwargs)\n', '/stalled', log,
            '-p', 'diagnostics.period:=0.2')
        node = rclpy.create_node('sensor', namespace='/stalled', context=context)
        flags, loads = [], []
        reliable = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(Bool, 'collision_detector/collision',
                                 lambda msg: flags.append(msg.data), reliable)
        node.create_subscription(
            DiagnosticArray, '/diagnostics',
            lambda msg: loads.extend(s for s in msg.status if s.name.endswith(': load')), 100)
        wrenches = node.create_publisher(WrenchStamped, 'wrench', 100)
        joints = node.create_publisher(JointState, 'joint_states', 100)
        spinner = rh.Spinner(context, [node])
        clock = {'sent': 0, 'start': time.monotonic()}

        def feed(seconds, until=None):
            """Stream in real time (stamps from the wall clock) for ``seconds``."""
            ends = time.monotonic() + seconds
            while time.monotonic() < ends and not (until and until()):
                stamp = T0 + round((time.monotonic() - clock['start']) / DT) * DT
                if stamp <= clock.get('last', 0.0):
                    time.sleep(0.0002)
                    continue
                clock['last'] = stamp
                if clock['sent'] % 2 == 0:
                    joints.publish(rh.joint_state_msg(stamp + tn.JOINT_LEAD, NAMES, ZERO3))
                wrenches.publish(rh.wrench_msg(stamp, tn.static_load_at_zero()))
                clock['sent'] += 1

        try:
            assert rh.wait_for(lambda: wrenches.get_subscription_count() > 0
                               and node.count_publishers('collision_detector/collision'), 30.0)
            # Until the node keeps up: clear flags for a whole second.
            feed(60.0, until=lambda: len(flags) > 1000 and not any(flags[-1000:]))
            assert not any(flags[-1000:]), 'the node never kept up:\n' + log_path.read_text()
            feed(0.5)
            stale_before = _stale(loads)
            trigger.touch()
            feed(2.5)
            assert not trigger.exists(), 'the node never stalled'
            rh.wait_for(lambda: len(flags) >= clock['sent'], 5.0)
            time.sleep(0.5)
        finally:
            if process.poll() is None:
                process.kill()
            process.wait()
            spinner.shutdown()
    values = {entry.key: entry.value for entry in loads[-1].values}
    stale = _stale(loads) - stale_before
    # The front of the backlog waited more than 500 ms: flagged unsafe unjudged (how many
    # depends on how fast this machine lets the node catch up; at least those queued in
    # the last 300 ms of the stall).
    assert stale > 100, values
    # Every stale sample's flag is true (counted from the start: the diagnostics and the
    # flags are not read at the same instant).
    assert sum(flags) >= _stale(loads), f'{sum(flags)} true flags, {_stale(loads)} stale'
    assert int(values['late samples']) >= stale
