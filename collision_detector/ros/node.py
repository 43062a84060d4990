"""
The collision detector's ROS 2 node: messages, parameters and services to and from the core.

All the numbers live in :class:`~collision_detector.pipeline.Pipeline`; this node turns
``WrenchStamped`` and ``JointState`` messages into its calls and its results into messages:
one ``~/collision`` Bool per wrench sample, the compensated wrench, the contact point and
an RViz arrow (:mod:`.marker`) while a collision is active, ``/diagnostics``
(:mod:`.diagnostics`) every ``diagnostics.period`` and the ``~/tare`` service
(:mod:`.tare_service`).

Failure behaviour: an unexpected exception while handling a message is caught at the
callback boundary (:mod:`.guard`): that sample's flag is ``true``, the error is logged and
counted, and the node carries on; one that keeps recurring makes :func:`main` exit non-zero
for a supervisor to restart the node. A wake-up's work is bounded (:mod:`.overload`) so that
a flood of input never starves the services and timers, and ``~/collision`` offers a
deadline and a liveliness lease (:mod:`.qos`) so that a silent node is detectable.

The per-sample traffic skips rclpy's Python message objects: both inputs are taken serialized
and parsed by :mod:`.cdr`, and ``~/collision``, ``~/compensated_wrench`` and
``~/contact_point`` (one per sample while a collision is active) are published as bytes
serialized there, those of a wake-up's samples in a row (the rare outputs, marker and
diagnostics, are ordinary messages). A node behind its input judges the queued samples that
need no joint state between them in one ``Pipeline.process_batch`` call, whose results are
those of judging them one by one.
"""

from collections import deque
import math
import signal
import sys
import threading
import time
from typing import Callable, Optional
import warnings

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from visualization_msgs.msg import Marker

from . import cdr
from . import parameters
from .diagnostics import Diagnostics, Load, payload_text
from .guard import ErrorGuard
from .marker import ContactMarker
from .overload import Budget, Lag, serve
from .qos import COLLISION_OVERRIDES, COLLISION_QOS, EVENT_QOS, SENSOR_QOS
from .rclpy_private import InputWait, take, take_with_arrival
from .robot_description import wait_for_robot_description
from .tare_service import TareService
from .. import config
from ..model.dynamics import RobotDynamics
from ..model.validation import load_params_file, ParameterError, PhysicsWarning
from ..pipeline import Pipeline
# s; joint states are taken up to this far past the wrench being judged (the replay of a
# backlog models it with the same value).
from ..replay import JOINTS_AHEAD

LOG_THROTTLE = 5.0
# Wrench samples judged between two flushes of the outputs within a wake-up: a burst of
# publications costs a third per message of publications spread between judgements (the
# reader is awake for the whole burst instead of woken for each), and ten samples' work
# (under a millisecond) is what a flag waits at most for it; a flag that changes (the
# first unsafe one of a collision) does not wait (see _queue_flag).
FLUSH_EVERY = 10
# s; a run of wrench samples is judged in one batch once the joint states stored reach
# this far past its newest sample, i.e. once the node is behind its input (the judgement
# and outputs are the same either way): a node that keeps up judges each sample on its
# own, its flag waiting for no other sample's judgement; one behind catches up at a lower
# cost per sample. Twice the settled look-ahead, the lag the node calls late.
BEHIND = 0.05
# Joint states a wrench already taken needs (stamped before it) that are handled beyond the
# wake-up's budget: all it needs in a steady stream of joint states at up to twice the
# wrench rate; the rest of a backlog's stay within the budget (see _drain_joint_states).
DUE_BEYOND_BUDGET = 2
# Exit status of main when an unexpected error kept recurring (see guard.ErrorGuard).
EXIT_RECURRING_ERROR = 3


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

    def __init__(self, node_name: str = 'collision_detector',
                 cancelled: Optional[Callable[[], bool]] = None, **kwargs):
        super().__init__(node_name, **kwargs)
        parameters.declare(self)
        current = parameters.values(self)
        urdf = None
        if config.urdf_from_topic(current):
            urdf = wait_for_robot_description(self, cancelled=cancelled)
        with warnings.catch_warnings(record=True) as doubts:
            warnings.simplefilter('always', PhysicsWarning)
            description = config.read_robot_model(current, urdf)
        for doubt in doubts:
            self.get_logger().warning(str(doubt.message))
        self._config = config.read_pipeline_config(current)
        self._settings = parameters.read_node_settings(current)
        self._values = current
        self.pipeline = Pipeline(RobotDynamics(description), self._config)
        self._guard = ErrorGuard(self.get_logger())
        self._budget = Budget()
        self._lag = Lag(queue_depth=SENSOR_QOS.depth)
        self._published = False  # the current wrench sample's flag is out (or queued)
        # Serialized outputs judged but not yet published (see _flush): flags, compensated
        # wrenches, contact points.
        self._flags: list = []
        self._compensated: list = []
        self._points: list = []
        self._last_flag = None  # the latest flag queued (serialized)
        # Wrench samples taken and parsed but not yet judged (see _drain): (stamp s, sec,
        # nanosec, frame_id, (6,) reading) each.
        self._run: list = []
        self._held_joint_state = None  # (stamp s, bytes) taken but not yet needed
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._compensated_pub = self.create_publisher(
            WrenchStamped, '~/compensated_wrench', EVENT_QOS)
        self._collision_pub = self.create_publisher(
            Bool, '~/collision', COLLISION_QOS, qos_overriding_options=COLLISION_OVERRIDES,
            event_callbacks=PublisherEventCallbacks(deadline=self._on_deadline_missed))
        self._point_pub = self.create_publisher(PointStamped, '~/contact_point', EVENT_QOS)
        self._marker_pub = self.create_publisher(Marker, '~/contact_marker', EVENT_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # raw: the callbacks and take() get the serialized bytes, parsed by cdr.
        self._wrench_sub = self.create_subscription(WrenchStamped, 'wrench', self._on_wrench,
                                                    SENSOR_QOS, raw=True)
        self._joint_sub = self.create_subscription(JointState, 'joint_states',
                                                   self._on_joint_state, SENSOR_QOS, raw=True)
        self._input = InputWait(self, (self._wrench_sub,))
        self._tare = TareService(self, self.pipeline, lambda: self._settings.tare_timeout)
        self.create_timer(self._settings.diagnostics_period, self._guarded_diagnostics)

        # Header of each judged sample until its settled compensated wrench is published.
        self._headers: deque = deque(maxlen=2 * self._config.max_pending)
        self._marker = ContactMarker()
        self._diagnostics = Diagnostics()
        self._diagnostics.joint_names = description.joint_names
        self._warn_after: dict = {}  # kind of warning -> monotonic s before which it is quiet
        self._diagnostics.payload = payload_text(config.read_payload(current),
                                                 current['payload.frame'])
        self._active = False
        self.get_logger().info(
            f'robot with {description.n} joints ({", ".join(description.joint_names)}), '
            f'{description.total_mass:.3f} kg on the sensor; localization '
            f'{self._config.localization.method}; fail_safe {self._config.fail_safe}')

    # -- parameters ---------------------------------------------------------------------

    def _validate_parameters(self, changed):
        return parameters.validate_change(parameters.values(self), changed,
                                          self.pipeline.dynamics.description)

    def _apply_parameters(self, changed):
        current = parameters.values(self)
        names = {parameter.name for parameter in changed}
        self._config = config.read_pipeline_config(current)
        self._settings = parameters.read_node_settings(current)
        self.pipeline.reconfigure(self._config, bias_changed='sensor.bias' in names)
        if names & set(config.PAYLOAD):
            # One change however many of payload.* were set together; validated already.
            self.pipeline.set_payload(config.read_payload(
                current, self.pipeline.dynamics.description))
            self._diagnostics.payload = payload_text(config.read_payload(current),
                                                     current['payload.frame'])
        safety, others = parameters.describe_changes(self._values, current, names)
        self._values = current
        if safety:
            self.get_logger().warning('safety settings changed at run time: ' + safety)
        if others:
            self.get_logger().info('parameters set: ' + others)

    # -- inputs -------------------------------------------------------------------------

    @property
    def fatal(self) -> Optional[str]:
        """Why the node should be restarted (an error kept recurring), None while sound."""
        return self._guard.fatal

    def _on_joint_state(self, msg: bytes):
        self._budget.start()
        try:
            held, self._held_joint_state = self._held_joint_state, None
            if held is not None:  # older than this one
                self._guarded_joint_state(held[1])
            self._guarded_joint_state(msg)
            self._serve()
        finally:
            self._flush()

    def _on_wrench(self, msg: bytes):
        self._budget.start()
        try:
            # Joint states that arrived meanwhile come first: the wrench is judged with them.
            self._joint_states_for(msg)
            self._guarded(self._handle_wrench, msg)
            self._serve()
        finally:
            self._flush()

    def _queue_flag(self, flag: bytes):
        """
        Queue one sample's serialized ``~/collision`` flag; publish at once when it changes.

        A flag that says what the previous one said may wait for the burst (see
        :meth:`_flush`); a change, above all the first unsafe flag, goes out without
        waiting for the rest of the wake-up's samples (in a batch, as soon as the batch's
        results are known: see :meth:`_judge_batch`).
        """
        self._flags.append(flag)
        if flag != self._last_flag:
            self._last_flag = flag
            self._flush()

    def _flush(self):
        """
        Publish the flags, compensated wrenches and contact points queued since the last flush.

        Each topic's messages go out in a row, in order: the middleware's cost per message
        is then that of a burst, not of a message alone.
        """
        for queued, publisher in ((self._flags, self._collision_pub),
                                  (self._compensated, self._compensated_pub),
                                  (self._points, self._point_pub)):
            if queued:
                publish = publisher.publish
                for data in queued:
                    publish(data)
                queued.clear()

    def _serve(self):
        """Handle the input queued and the input that comes, until the wake-up's budget ends."""
        serve(self._drain, self._flush, self._budget, self._input, self._lag)

    def _drain(self) -> bool:
        """
        Handle the messages already queued, joint states first, within the wake-up's budget.

        rclpy's executor costs more per wake-up than the core costs per sample; taking a
        burst of queued samples in one wake-up is what lets the node keep up at kHz rates.
        The budget bounds the burst: what is left is taken at the next wake-up, after the
        executor served the timers and services that are ready. Each wrench is parsed once;
        the samples taken in a row that need no joint state between them wait in a run and
        are judged together (:meth:`_judge_run`), before the next joint state, stale sample
        or flush. The outputs go out every :data:`FLUSH_EVERY` samples. Returns whether the
        queues were emptied.
        """
        budget, lag, run = self._budget, self._lag, self._run
        wrench_sub = self._wrench_sub
        taken = 0
        while budget.left():
            message = take_with_arrival(wrench_sub)
            if message is None:
                self._drain_joint_states()
                self._judge_run()
                return budget.left()
            data, arrival = message
            try:
                sec, nanosec, frame_id, wrench = cdr.parse_wrench_stamped(data)
            except ValueError:
                self._judge_run()
                self._malformed_in_queue(data, arrival)
            else:
                stamp = sec + nanosec * 1e-9
                until = stamp + JOINTS_AHEAD
                held = self._held_joint_state
                if held is None or held[0] <= until:  # some joint state may be needed
                    self._drain_joint_states(until, stamp)
                waited = self._waited(arrival, stamp)
                if waited > lag.stale_limit:
                    self._judge_run()
                    self._stale_wrench(stamp, frame_id, waited)
                else:
                    run.append((stamp, sec, nanosec, frame_id, wrench))
            taken += 1
            if taken % FLUSH_EVERY == 0:
                self._judge_run()
                self._flush()
        self._judge_run()
        self._budget.exhausted()
        return False

    def _malformed_in_queue(self, data: bytes, arrival: float):
        """Handle a queued wrench message that cannot be parsed (its header may be sound)."""
        waited = self._waited(arrival, self._joint_states_for(data))
        if waited > self._lag.stale_limit:
            self._stale_wrench(None, '', waited)
        else:
            self._guarded(self._handle_wrench, data)

    def _drain_joint_states(self, until: float = math.inf, due: float = -math.inf):
        """
        Handle the queued joint states stamped up to ``until`` (s), within the budget.

        The first one past it is held for a later wrench: after a backlog (a stall, a
        burst) the joint states then stay in step with the wrenches being judged instead
        of running ahead of them by the whole backlog, out of the buffers' reach. The run
        of wrenches taken before is judged before the first joint state handled here.
        Up to :data:`DUE_BEYOND_BUDGET` of those stamped up to ``due`` (s: the stamp of a
        wrench already taken) are handled whatever the budget says: the wrench is then
        judged with the joint states from before it, as a replay judges it, also when the
        budget ends between its take and theirs. More than that (a wrench after samples
        lost in a flood) stay within the budget: under overload the wrenches are judged,
        on older joint states if need be, rather than every joint state handled first.
        """
        needed = DUE_BEYOND_BUDGET
        while True:
            held = self._held_joint_state
            if held is None:
                msg = take(self._joint_sub)
                if msg is None:
                    return
                try:
                    held = (cdr.parse_stamp(msg), msg)
                except ValueError:
                    held = (-math.inf, msg)  # malformed: handled (and reported) at once
                self._held_joint_state = held
            if held[0] > until:
                return
            if held[0] <= due and needed > 0:
                needed -= 1
            elif not self._budget.left():
                return
            self._held_joint_state = None
            if self._run:
                self._judge_run()
            self._guarded_joint_state(held[1])

    def _joint_states_for(self, wrench: bytes) -> float:
        """
        Handle the queued joint states a wrench sample needs (up to JOINTS_AHEAD past it).

        Returns the sample's stamp, s (inf when it has none).
        """
        try:
            stamp = cdr.parse_stamp(wrench)
        except ValueError:  # malformed: its judgement needs no joint state
            self._drain_joint_states()
            return math.inf
        self._drain_joint_states(stamp + JOINTS_AHEAD, stamp)
        return stamp

    def _judge_run(self):
        """
        Judge the parsed wrench samples waiting in the run, in order, and empty it.

        Two or more are judged in one :meth:`~.Pipeline.process_batch` call, which gives
        exactly the results of :meth:`~.Pipeline.process` on each in turn, when the node is
        behind (:data:`BEHIND`) and none of them could reset the pipeline
        (:meth:`~.Pipeline.could_reset`: a reset sets the collision state without a
        judgement, which the results of a batch would not show, see :meth:`_judge_batch`).
        """
        run = self._run
        if not run:
            return
        # Behind: measured from the newest joint state stored (a stray refused or held
        # does not count), in the wrenches' clock.
        if (len(run) > 1 and self.pipeline.predictor.latest_stamp - run[-1][0] > BEHIND
                and not self.pipeline.could_reset([sample[0] for sample in run])):
            self._judge_batch(run)
        else:
            for sample in run:
                self._guarded(self._judge, *sample)
        run.clear()

    def _judge_batch(self, run):
        """
        Judge a run of two or more samples in one call and queue their outputs in order.

        The collision state after each sample follows from its result: a collision starts
        at an onset, a judged sample (one with a compensated wrench) carries it in its
        flag, and a sample that could not be judged leaves it as it was (no reset can
        come in a batch: :meth:`_judge_run`). A changed flag is published as soon as the
        batch's results are known: that is "before the next sample is judged", the later
        samples of the batch having been judged in the same call. Should the call raise,
        the error is counted and the run judged again one sample at a time (an error that
        recurs is then caught at the sample that raises it; samples the batch judged
        before it are refused as not advancing: unknown, unsafe).
        """
        pipeline = self.pipeline
        active = pipeline.collision
        try:
            results = pipeline.process_batch([sample[0] for sample in run],
                                             np.array([sample[4] for sample in run]),
                                             [sample[3] for sample in run])
        except Exception as error:  # the boundary: nothing unexpected ends the node
            self._caught('wrench batch', error)
            for sample in run:
                self._guarded(self._judge, *sample)
            return
        for (_, sec, nanosec, frame_id, _), result in zip(run, results):
            if result.onset:
                active = True
            elif result.compensated is not None:
                active = result.collision
            self._guarded(self._answer, result, sec, nanosec, frame_id, active)

    # -- the error boundary -------------------------------------------------------------

    def _guarded_joint_state(self, data: bytes):
        try:
            self._handle_joint_state(data)
        except Exception as error:  # the boundary: nothing unexpected ends the node
            self._caught('joint state', error)
            # The buffers may hold the message half-stored: the robot's state is unknown
            # until fresh joint states rebuild it (the collision state is kept).
            self.pipeline.distrust_joint_states()

    def _guarded(self, answer, *args):
        """
        Call ``answer(*args)``, which judges or answers one wrench sample, at the boundary.

        Should it raise, the error is counted and the sample, if its flag was not queued
        yet, is flagged unsafe (unknown).
        """
        self._published = False
        try:
            answer(*args)
        except Exception as error:  # the boundary: nothing unexpected ends the node
            self._caught('wrench sample', error)
            if not self._published:
                self._queue_flag(cdr.BOOL_TRUE)  # unknown: unsafe

    def _guarded_diagnostics(self):
        try:
            self._publish_diagnostics()
        except Exception as error:  # the boundary: nothing unexpected ends the node
            self._caught('diagnostics', error)

    def _caught(self, where: str, error: Exception):
        self._guard.caught(where, error)
        self._diagnostics.error(self._guard.last)

    def _on_deadline_missed(self, info):
        self._diagnostics.deadlines_missed += info.total_count_change

    def _handle_joint_state(self, data: bytes):
        try:
            sec, nanosec, _, names, position, velocity = cdr.parse_joint_state(data)
        except ValueError as error:
            problem = f'malformed joint state message ignored: {error}'
        else:
            problem = self.pipeline.add_joint_state(sec + nanosec * 1e-9, names, position,
                                                    velocity)
            # Samples waiting for this joint state are published now, not at the next wrench.
            self._publish_settled(self.pipeline.settle())
        self._diagnostics.joint_state(problem)
        if problem is not None:
            self._warn('joint state', problem)

    def _handle_wrench(self, data: bytes):
        try:
            sec, nanosec, frame_id, wrench = cdr.parse_wrench_stamped(data)
        except ValueError as error:
            self._handle_malformed_wrench(error)
            return
        self._judge(sec + nanosec * 1e-9, sec, nanosec, frame_id, wrench)

    def _judge(self, stamp: float, sec: int, nanosec: int, frame_id: str, wrench):
        """Judge one parsed sample (stamp s, its header's fields, the (6,) reading)."""
        result = self.pipeline.process(stamp, np.array(wrench), frame_id)
        self._answer(result, sec, nanosec, frame_id, self.pipeline.collision)

    def _answer(self, result, sec: int, nanosec: int, frame_id: str, active: bool):
        """
        Queue the outputs of one judged sample; ``active``: a collision is active after it.

        The flag first (a changed one is published at once), then the settled compensated
        wrenches, the collision's edges, the contact point, a tare's outcome, diagnostics.
        """
        stamp = result.stamp
        frame = self._config.sensor_frame_id or frame_id
        self._queue_flag(cdr.BOOL_TRUE if result.collision else cdr.BOOL_FALSE)
        self._published = True
        if result.compensated is not None:
            self._headers.append((stamp, sec, nanosec, frame))
        if result.settled:
            self._publish_settled(result.settled)
        if active != self._active:
            self._active = active
            self._on_collision_edge(active, stamp, sec, nanosec, frame)
        if result.contact is not None:
            self._publish_contact(result.contact, stamp, sec, nanosec, frame)
        if result.tare is not None:
            self._tare.finish(result.tare)
        self._diagnostics.wrench(stamp, frame_id, result.fault)
        if result.fault is not None:
            self._warn('wrench', f'wrench sample at {stamp:.6f} s: {result.fault}')

    def _stale_wrench(self, stamp: Optional[float], frame_id: str, waited: float):
        """
        Flag a sample that waited ``waited`` s unsafe without judging it (catch up).

        ``stamp`` (s) and ``frame_id`` are its header's; None and '' when unparsable.
        """
        self._queue_flag(cdr.BOOL_TRUE)
        self._diagnostics.wrench(stamp, frame_id, f'stale: waited {waited * 1e3:.0f} ms, '
                                                  'flagged unsafe unjudged')

    def _waited(self, arrival: float, stamp: float) -> float:
        """
        Return how long (s) a sample stamped ``stamp`` that arrived at ``arrival`` waited.

        A late one is logged (throttled).
        """
        lag = self._lag
        waited = lag.sample(arrival, time.time(), stamp)
        if waited > lag.late_after:
            stale = waited > lag.stale_limit
            self._warn('lag', f'falling behind the input: a wrench sample waited '
                              f'{waited * 1e3:.0f} ms for its judgement'
                       + (' (stale: flagged unsafe unjudged)' if stale else ''))
        return waited

    def _handle_malformed_wrench(self, error: ValueError):
        """
        Judge a wrench message that cannot be parsed as a sample whose reading is unknown.

        The pipeline judges a non-finite reading without touching its state (fail-safe:
        a collision); the message has no usable stamp or frame, so no contact is published
        for it and the stamp history the stop check uses is left alone.
        """
        result = self.pipeline.process(math.nan, np.full(6, np.nan), self._config.sensor_frame_id)
        self._queue_flag(cdr.BOOL_TRUE if result.collision else cdr.BOOL_FALSE)
        self._published = True
        fault = f'malformed wrench message: {error}'
        self._diagnostics.wrench(None, '', fault)
        self._warn('malformed wrench', fault)

    def _warn(self, kind: str, text: str):
        """
        Log a warning, at most one per ``kind`` every LOG_THROTTLE s.

        rclpy's own throttled call costs some hundred µs even when it prints nothing (it
        inspects the caller's frame), more than judging a sample: called for every late or
        faulty sample it made a node that had fallen behind fall further behind.
        """
        now = time.monotonic()
        if now >= self._warn_after.get(kind, -math.inf):
            self._warn_after[kind] = now + LOG_THROTTLE
            self.get_logger().warning(text)

    # -- outputs ------------------------------------------------------------------------

    def _publish_settled(self, settled):
        """Publish settled compensated wrenches with their own samples' stamp and frame."""
        headers = self._headers
        for stamp, compensated in settled:
            while headers and headers[0][0] < stamp:
                headers.popleft()  # judged, never settled (e.g. a reset came between)
            if headers and headers[0][0] == stamp:
                _, sec, nanosec, frame = headers.popleft()
                self._compensated.append(cdr.serialize_wrench_stamped(
                    sec, nanosec, frame, compensated.tolist()))

    def _on_collision_edge(self, active: bool, stamp: float, sec: int, nanosec: int,
                           frame: str):
        if active:
            self._diagnostics.collisions += 1
            self.get_logger().info(f'collision at {stamp:.6f} s')
            return
        self.get_logger().info(f'collision ended at {stamp:.6f} s')
        self._marker_pub.publish(self._marker.delete(sec, nanosec, frame))

    def _publish_contact(self, contact, stamp: float, sec: int, nanosec: int, frame: str):
        self._diagnostics.contact(contact)
        self._points.append(cdr.serialize_point_stamped(sec, nanosec, frame,
                                                        contact.point.tolist()))
        marker = self._marker.update(contact, stamp, sec, nanosec, frame)
        if marker is not None:
            self._marker_pub.publish(marker)

    def _publish_diagnostics(self):
        lag = self._lag
        load = Load(cut_short=self._budget.cut_short, late=lag.late, stale=lag.stale,
                    worst_lag=lag.take_worst(), late_after=lag.late_after)
        array = self._diagnostics.report(self._active, self.pipeline.bias,
                                         self._config.sensor_frame_id, load,
                                         self.pipeline.jerk_check.take())
        if self._diagnostics.jerk_doubt is not None:
            self._warn('jerk', self._diagnostics.jerk_doubt)
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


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


def spin(node: Node, done: Callable[[], bool]):
    """
    Serve ``node``'s callbacks on this thread until ``done()``, then destroy the node.

    The executor is shut down before the node is destroyed (no entity is destroyed while a
    wait set holds it); an rclpy shutdown from elsewhere ends the spinning too.
    """
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not done():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()


def main(args=None) -> int:
    """
    Run the node until SIGINT or SIGTERM; return the exit status.

    0 after a signal; 1 for bad arguments or parameters; :data:`EXIT_RECURRING_ERROR` when
    an unexpected error kept recurring (a supervisor restarts the node, e.g. a launch
    file's ``respawn=True``).
    """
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
        node = CollisionDetectorNode(cancelled=stop.is_set)
    except ParameterError as error:
        print(f'collision_detector: invalid {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    try:
        spin(node, lambda: stop.is_set() or node.fatal is not None)
    finally:
        rclpy.try_shutdown()
    if node.fatal is not None:
        print(f'collision_detector: {node.fatal}', file=sys.stderr)
        return EXIT_RECURRING_ERROR
    return 0


if __name__ == '__main__':
    sys.exit(main())
