"""
The collision detector's ROS 2 node: messages, parameters and services to and from the core.

All the numbers live in :class:`~collision_detector.pipeline.Pipeline`; this node turns
``WrenchStamped`` and ``JointState`` messages into its calls and its results into messages:
one ``~/collision`` Bool per wrench sample, the compensated wrench, the contact point and
an RViz arrow while a collision is active, ``/diagnostics`` every ``diagnostics.period`` and
the ``~/tare`` service.

The per-sample traffic skips rclpy's Python message objects: both inputs are taken serialized
and parsed by :mod:`~collision_detector.cdr`, and ``~/collision`` and
``~/compensated_wrench`` are published as bytes serialized there (the rare outputs, contact
point, marker and diagnostics, are ordinary messages).
"""

from collections import deque
import math
import signal
import sys
import threading
import time
from typing import Optional
import warnings

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import Point
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker

from . import cdr
from . import params
from .dynamics import RobotDynamics
from .pipeline import Pipeline
from .robot import load_params_file, ParameterError, PhysicsWarning

# Inputs: sensor-data QoS, deep enough to ride out a short stall at 1-5 kHz.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
DIAGNOSTIC_NAME = 'collision_detector: detector'
# s; the contact arrow is refreshed at most this often (of sample time): RViz needs no more.
MARKER_PERIOD = 0.02
# s; the wrench stream counts as stopped after max(this, 5 median sample periods).
WRENCH_STOP_AGE = 0.5
LOG_THROTTLE = 5.0
WELL_CONDITIONED_RGB = (0.1, 0.8, 0.1)
POORLY_CONDITIONED_RGB = (1.0, 0.6, 0.0)


class CollisionDetectorNode(Node):
    """
    Collision detection with a base force/torque sensor.

    Parameters
    ----------
    node_name : str
        Default ``collision_detector``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``namespace``,
        ``parameter_overrides``).

    Raises
    ------
    ParameterError
        A parameter is missing or invalid; the node must not be used.

    """

    def __init__(self, node_name: str = 'collision_detector', **kwargs):
        super().__init__(node_name, **kwargs)
        params.declare(self)
        with warnings.catch_warnings(record=True) as doubts:
            warnings.simplefilter('always', PhysicsWarning)
            description = params.read_description(self)
        for doubt in doubts:
            self.get_logger().warning(str(doubt.message))
        self._config = params.read_pipeline_config(self)
        self._settings = params.read_node_settings(self)
        self.pipeline = Pipeline(RobotDynamics(description), self._config)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._compensated_pub = self.create_publisher(
            WrenchStamped, '~/compensated_wrench', EVENT_QOS)
        self._collision_pub = self.create_publisher(Bool, '~/collision', EVENT_QOS)
        self._point_pub = self.create_publisher(PointStamped, '~/contact_point', EVENT_QOS)
        self._marker_pub = self.create_publisher(Marker, '~/contact_marker', EVENT_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # raw: the callbacks and _take get the serialized bytes, parsed by cdr.
        self._wrench_sub = self.create_subscription(WrenchStamped, 'wrench', self._on_wrench,
                                                    SENSOR_QOS, raw=True)
        self._joint_sub = self.create_subscription(JointState, 'joint_states',
                                                   self._on_joint_state, SENSOR_QOS, raw=True)
        # Reentrant: while a tare awaits its samples the inputs and timers stay served, and
        # a second request is answered at once (refused: a tare is in progress).
        self.create_service(Trigger, '~/tare', self._on_tare,
                            callback_group=ReentrantCallbackGroup())
        self.create_timer(self._settings.diagnostics_period, self._publish_diagnostics)

        # Reused output messages (publish serializes at once).
        self._point_msg = PointStamped()
        self._marker_msg = Marker(ns='contact', id=0, type=Marker.ARROW, action=Marker.ADD,
                                  points=[Point(), Point()])
        self._marker_msg.scale.x, self._marker_msg.scale.y = 0.01, 0.02
        self._marker_msg.color.a = 1.0
        self._marker_stamp = -np.inf
        self._tare_future: Optional[Future] = None

        # What /diagnostics reports.
        self._active = False
        self._collisions = 0
        self._samples = 0
        self._input_frame = ''
        self._wrench_stamps = deque(maxlen=65)
        self._wrench_received: Optional[float] = None
        self._joints_received: Optional[float] = None
        self._last_fault = ''
        self._faulted = False
        self._last_contact = None
        self._last_joint_problem = ''
        self._period_start = time.monotonic()
        self._period_wrenches = 0
        self._period_joints = 0
        self._period_faults = 0
        self._period_joint_problems = 0
        self._period_poor = False
        self.get_logger().info(
            f'robot with {description.n} joints ({", ".join(description.joint_names)}), '
            f'{description.total_mass:.3f} kg on the sensor; localization '
            f'{self._config.localization.method}; fail_safe {self._config.fail_safe}')

    # -- parameters ---------------------------------------------------------------------

    def _validate_parameters(self, changed):
        return params.validate_change(params.values(self), changed)

    def _apply_parameters(self, changed):
        self._config = params.read_pipeline_config(self)
        self._settings = params.read_node_settings(self)
        self.pipeline.reconfigure(self._config)
        self.get_logger().info('parameters set: ' + ', '.join(
            f'{parameter.name}={parameter.value}' for parameter in changed))

    # -- inputs -------------------------------------------------------------------------

    def _on_joint_state(self, msg: bytes):
        self._handle_joint_state(msg)
        if self._settings.take_all:
            self._drain()

    def _on_wrench(self, msg: bytes):
        if not self._settings.take_all:
            self._handle_wrench(msg)
            return
        # Joint states that arrived meanwhile come first: the wrench is judged with them.
        self._drain_joint_states()
        self._handle_wrench(msg)
        self._drain()

    def _drain(self):
        """
        Handle every message already queued, joint states first.

        rclpy's executor costs more per wake-up than the core costs per sample; taking a
        burst of queued samples in one wake-up is what lets the node keep up at kHz rates.
        """
        while True:
            self._drain_joint_states()
            msg = _take(self._wrench_sub)
            if msg is None:
                return
            self._handle_wrench(msg)

    def _drain_joint_states(self):
        msg = _take(self._joint_sub)
        while msg is not None:
            self._handle_joint_state(msg)
            msg = _take(self._joint_sub)

    def _handle_joint_state(self, data: bytes):
        try:
            sec, nanosec, _, names, position, velocity = cdr.parse_joint_state(data)
        except ValueError as error:
            problem = f'malformed joint state message ignored: {error}'
        else:
            problem = self.pipeline.add_joint_state(sec + nanosec * 1e-9, names, position,
                                                    velocity)
        self._joints_received = time.monotonic()
        self._period_joints += 1
        if problem is not None:
            self._last_joint_problem = problem
            self._period_joint_problems += 1
            self.get_logger().warning(problem, throttle_duration_sec=LOG_THROTTLE)

    def _handle_wrench(self, data: bytes):
        try:
            sec, nanosec, frame_id, wrench = cdr.parse_wrench_stamped(data)
        except ValueError as error:
            self._handle_malformed_wrench(error)
            return
        stamp = sec + nanosec * 1e-9
        result = self.pipeline.process(stamp, np.array(wrench), frame_id)
        frame = self._config.sensor_frame_id or frame_id

        self._collision_pub.publish(cdr.BOOL_TRUE if result.collision else cdr.BOOL_FALSE)
        if result.compensated is not None:
            self._compensated_pub.publish(cdr.serialize_wrench_stamped(
                sec, nanosec, frame, result.compensated.tolist()))

        active = self.pipeline.collision
        if active != self._active:
            self._active = active
            self._on_collision_edge(active, stamp, sec, nanosec, frame)
        if result.contact is not None:
            self._publish_contact(result.contact, stamp, sec, nanosec, frame)
        if result.tare is not None:
            self._finish_tare(result.tare)

        self._samples += 1
        self._period_wrenches += 1
        self._wrench_received = time.monotonic()
        self._wrench_stamps.append(stamp)
        self._input_frame = frame_id
        self._faulted = result.fault is not None
        if self._faulted:
            self._last_fault = result.fault
            self._period_faults += 1
            self.get_logger().warning(f'wrench sample at {stamp:.6f} s: {result.fault}',
                                      throttle_duration_sec=LOG_THROTTLE)

    def _handle_malformed_wrench(self, error: ValueError):
        """
        Judge a wrench message that cannot be parsed as a sample whose reading is unknown.

        The pipeline judges a non-finite reading without touching its state (fail-safe:
        a collision); the message has no usable stamp or frame, so no contact is published
        for it and the stamp history the stop check uses is left alone.
        """
        result = self.pipeline.process(math.nan, np.full(6, np.nan), self._config.sensor_frame_id)
        collision = result.collision
        if result.compensated is not None or result.fault is None:  # never: the core judged it
            collision = self._config.fail_safe or self.pipeline.collision
        self._collision_pub.publish(cdr.BOOL_TRUE if collision else cdr.BOOL_FALSE)
        fault = f'malformed wrench message: {error}'
        self._samples += 1
        self._period_wrenches += 1
        self._wrench_received = time.monotonic()
        self._faulted = True
        self._last_fault = fault
        self._period_faults += 1
        self.get_logger().warning(fault, throttle_duration_sec=LOG_THROTTLE)

    # -- outputs ------------------------------------------------------------------------

    def _on_collision_edge(self, active: bool, stamp: float, sec: int, nanosec: int,
                           frame: str):
        if active:
            self._collisions += 1
            self.get_logger().info(f'collision at {stamp:.6f} s')
            return
        self.get_logger().info(f'collision ended at {stamp:.6f} s')
        delete = Marker(ns='contact', id=0, action=Marker.DELETE)
        delete.header.stamp.sec, delete.header.stamp.nanosec = sec, nanosec
        delete.header.frame_id = frame
        self._marker_pub.publish(delete)
        self._marker_stamp = -np.inf

    def _publish_contact(self, contact, stamp: float, sec: int, nanosec: int, frame: str):
        self._last_contact = contact
        if not contact.well_conditioned:
            self._period_poor = True
        point = self._point_msg
        point.header.stamp.sec, point.header.stamp.nanosec = sec, nanosec
        point.header.frame_id = frame
        point.point.x, point.point.y, point.point.z = contact.point.tolist()
        self._point_pub.publish(point)
        if stamp - self._marker_stamp < MARKER_PERIOD:
            return
        self._marker_stamp = stamp
        marker = self._marker_msg
        marker.header.stamp.sec, marker.header.stamp.nanosec = sec, nanosec
        marker.header.frame_id = frame
        tail = contact.point - contact.force * self._settings.marker_scale
        marker.points[0].x, marker.points[0].y, marker.points[0].z = tail.tolist()
        marker.points[1].x, marker.points[1].y, marker.points[1].z = contact.point.tolist()
        marker.color.r, marker.color.g, marker.color.b = (
            WELL_CONDITIONED_RGB if contact.well_conditioned else POORLY_CONDITIONED_RGB)
        self._marker_pub.publish(marker)

    def _publish_diagnostics(self):
        now = time.monotonic()
        elapsed = max(now - self._period_start, 1e-9)
        status = DiagnosticStatus(name=DIAGNOSTIC_NAME,
                                  hardware_id=self._config.sensor_frame_id or self._input_frame)
        errors, doubts = [], []
        wrench_age = None if self._wrench_received is None else now - self._wrench_received
        stopped = False
        if wrench_age is not None:
            stop_age = WRENCH_STOP_AGE
            if len(self._wrench_stamps) >= 3:
                stop_age = max(stop_age, 5.0 * float(np.median(np.diff(self._wrench_stamps))))
            stopped = wrench_age > stop_age
            if stopped:
                errors.append(f'wrench stream stopped: no wrench for {wrench_age:.2f} s')
        if self._period_faults or self._faulted:
            errors.append(f'{self._period_faults} of {self._period_wrenches} wrench samples '
                          f'faulted in the last {elapsed:.1f} s, last: {self._last_fault}')
        if self._period_joint_problems:
            doubts.append(f'{self._period_joint_problems} joint states with problems, last: '
                          f'{self._last_joint_problem}')
        if self._period_poor:
            doubts.append('contact point poorly conditioned (not fixed along the line of '
                          'action)')
        if wrench_age is None:
            status.level, status.message = DiagnosticStatus.STALE, 'no wrench received yet'
        elif errors:
            status.level, status.message = DiagnosticStatus.ERROR, '; '.join(errors)
        elif doubts:
            status.level, status.message = DiagnosticStatus.WARN, '; '.join(doubts)
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'collision' if self._active else 'clear'
        if self._faulted or stopped:
            state = 'fault'
        else:
            state = 'collision' if self._active else 'clear'
        status.values = self._diagnostic_values(elapsed, now, wrench_age, state)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)
        self._period_start = now
        self._period_wrenches = self._period_joints = 0
        self._period_faults = self._period_joint_problems = 0
        self._period_poor = False

    def _diagnostic_values(self, elapsed, now, wrench_age, state):
        def age(value):
            return 'never' if value is None else f'{value:.3f}'

        contact = self._last_contact
        entries = [
            ('wrench rate (Hz)', f'{self._period_wrenches / elapsed:.1f}'),
            ('joint_states rate (Hz)', f'{self._period_joints / elapsed:.1f}'),
            ('wrench age (s)', age(wrench_age)),
            ('joint_states age (s)', age(
                None if self._joints_received is None else now - self._joints_received)),
            ('state', state),
            ('last fault', self._last_fault or 'none'),
            ('last joint_states problem', self._last_joint_problem or 'none'),
            ('collision count', str(self._collisions)),
            ('samples processed', str(self._samples)),
            ('bias (N, N m)', '[' + ', '.join(f'{v:.4f}' for v in self.pipeline.bias) + ']'),
        ]
        if contact is None:
            entries.append(('last contact point (m)', 'none'))
        else:
            entries += [
                ('last contact point (m)', '[' + ', '.join(
                    f'{v:.4f}' for v in contact.point) + ']'),
                ('last contact link', str(contact.link)),
                ('last contact residual (N m)', f'{contact.residual:.4g}'),
                ('last contact conditioning', f'{contact.conditioning:.4g}'),
                ('last contact well_conditioned', str(contact.well_conditioned).lower()),
            ]
        return [KeyValue(key=key, value=value) for key, value in entries]

    # -- tare ---------------------------------------------------------------------------

    async def _on_tare(self, request: Trigger.Request, response: Trigger.Response):
        refusal = self.pipeline.start_tare()
        if refusal is not None:
            response.success, response.message = False, f'tare refused: {refusal}'
            return response
        timeout = self._settings.tare_timeout
        future = Future()
        self._tare_future = future

        def expire():
            timer.cancel()
            self._finish_tare(self.pipeline.cancel_tare(
                f'fewer than {self._config.tare_samples} wrench samples with a known robot '
                f'state within {timeout} s'))

        timer = self.create_timer(timeout, expire)
        try:
            response.success, response.message = await future
        finally:
            self.destroy_timer(timer)
            self._tare_future = None
        log = self.get_logger().info if response.success else self.get_logger().warning
        log(f'tare: {response.message}')
        return response

    def _finish_tare(self, outcome):
        future = self._tare_future
        if outcome is not None and future is not None and not future.done():
            future.set_result(outcome)


def _take(subscription):
    """Take one queued message (bytes for a raw subscription), None when none is queued."""
    try:
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
    except InvalidHandle:  # destroyed while shutting down
        return None
    return None if taken is None else taken[0]


def _mixed_list(argv) -> Optional[ParameterError]:
    """Find a list mixing integers and floats in the params files (rcl names no parameter)."""
    paths = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == '--params-file']
    for path in paths:
        try:
            flat = load_params_file(path)
        except Exception:  # the file is unreadable: rcl's message says so
            continue
        for name, value in flat.items():
            if isinstance(value, list) and len({type(v) for v in value}) > 1:
                return ParameterError(name, f'mixes types in {value!r} (write 1.0, not 1)')
    return None


def main(args=None) -> int:
    """Run the node until SIGINT or SIGTERM; return the exit status (1: bad parameters)."""
    argv = sys.argv if args is None else args
    try:
        # Signals set an event instead of raising KeyboardInterrupt inside rclpy's C calls.
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as error:  # rclpy's RCLError: unparsable arguments or params file
        mixed = _mixed_list(argv)
        detail = f'invalid {mixed}' if mixed else 'invalid arguments or parameter file: ' + \
            ' '.join(str(error).split())
        print(f'collision_detector: {detail}', file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        node = CollisionDetectorNode()
    except ParameterError as error:
        print(f'collision_detector: invalid {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
