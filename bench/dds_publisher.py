"""
Processes of the DDS benchmark (``bench/dds.py``): the cell's driver, a receiver, a relay.

``python -m bench.dds_publisher publish --rate HZ --warm S --gap S --measure S --out F``
    The simulated cell as a driver would publish it: ``wrench`` (WrenchStamped, frame
    ``ft_sensor``) at ``--rate`` Hz and ``joint_states`` at 500 Hz, reliable, depth 100. The
    streams are computed first (the paper robot's motion cycle; with ``--pushes 1`` pushes of
    20, 5 and 1 N in turn during the measurement, :func:`push_schedule`), then published on
    an absolute schedule: sleep until shortly before an event is due, spin the rest. Every
    header stamp is the wall-clock time (``time.time_ns``) the sample is due, i.e. its
    acquisition time, so the detector's timeouts see real clocks and a late publication
    never pairs a sample with a later stamp; the wall-clock time of each wrench's
    publication is recorded apart. Wrenches stop for ``--gap`` s between the warm-up and the
    measurement (joint states go on), so what the node outputs after the gap's middle
    belongs to the measured wrenches. Writes stamps and publication times to ``--out`` (npz).
``python -m bench.dds_publisher receive --stamped TOPIC [--count TOPIC] --out F``
    Takes every message of a stamped topic (stamp and wall-clock arrival time) and of an
    optional Bool topic (arrival times and values) until SIGINT: raw (serialized) takes from a wait
    set of its own, no executor, the stamp read straight from the CDR bytes, so the
    receiver costs little and adds little latency.
``python -m bench.dds_publisher relay``
    The baseline: a minimal rclpy node, ``wrench`` in, the same WrenchStamped out on
    ``~/out``, default SingleThreadedExecutor via ``rclpy.spin``.
``python -m bench.dds_publisher contract``
    The floor of any node meeting the public contract, without its computation: node
    ``contract_relay`` takes ``wrench`` and ``joint_states`` as the detector does (raw,
    the detector's QoS, executor, spin loop and wake-ups: ``ros.overload.serve``, the
    outputs in the detector's bursts) and publishes, per wrench, one
    ``~/collision`` Bool (false) and one ``~/compensated_wrench`` (the reading itself, same
    stamp and frame), parsed and serialized with ``collision_detector.ros.cdr`` and the
    detector's QoS.
``python -m bench.dds_publisher framework --params FILE``
    The detector node itself with its core replaced by a stub (every sample judged free
    and settled at once with a zero compensated wrench, joint states ignored): the node's
    own cost without the judgement, between the contract relay's and the detector's.
"""

import argparse
from contextlib import ExitStack
import os
from pathlib import Path
import signal
import struct
import sys
import threading
import time
from typing import Optional

import numpy as np

JOINT_STATE_RATE = 500.0
PUSH_MAGNITUDES = (20.0, 5.0, 1.0)  # N, in turn
PUSH_DURATION = 0.3  # s
PUSH_PERIOD = 0.45  # s from onset to onset: the flag (release time 50 ms) is down between
SPIN_NS = 60_000  # spin the last 60 µs before an event instead of sleeping through them
WRENCH_FRAME = 'ft_sensor'


def _qos(reliable: bool, depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)


def push_schedule(dynamics, cycle, start: float, end: float):
    """
    Pushes of 20, 5 and 1 N in turn from ``start`` to ``end`` (s), one every PUSH_PERIOD.

    Each has the Table 2 rise (20 ms raised cosine), lasts PUSH_DURATION and goes into the
    surface of the links in the order of the seed's Table 2 layout, at the middle of the
    segment, in the direction of Table 2's forces in turn (the next one where a direction
    runs along the segment).
    """
    from collision_detector.sim.cell import surface_push, TABLE2_FORCES, TABLE2_LAYOUT

    pushes, k = [], 0
    onset = start
    while onset + PUSH_DURATION < end:
        link, segment, _ = TABLE2_LAYOUT[k % len(TABLE2_LAYOUT)]
        for turn in range(len(TABLE2_FORCES)):
            direction = TABLE2_FORCES[(k + turn) % len(TABLE2_FORCES)]
            try:
                push = surface_push(dynamics, cycle, link, segment, 0.5, direction, onset,
                                    magnitude=PUSH_MAGNITUDES[k % len(PUSH_MAGNITUDES)],
                                    duration=PUSH_DURATION, wander_deg=5.0, wander_seed=k)
            except ValueError:
                continue
            pushes.append(push)
            break
        k += 1
        onset += PUSH_PERIOD
    return tuple(pushes)


def cell_streams(rate: float, warm: float, gap: float, measure: float, pushes: bool = False):
    """
    Return the driver's streams before they become messages (ROS-free).

    Returns
    -------
    (Samples, numpy.ndarray, numpy.ndarray, tuple, tuple)
        The cell's samples over the whole run, the offsets (ns, int) of every event in
        publication order, its kind (0 joint state, 1 wrench) and index (into the joint
        states, or into the kept wrenches: those outside the gap), the kept wrenches'
        mask over the samples' wrenches, the pushes, and the joint names.

    """
    from collision_detector.model.description import description_from_params
    from collision_detector.model.dynamics import RobotDynamics
    from collision_detector.model.validation import load_params_file
    from collision_detector.sim.cell import CellConfig, SimulatedCell
    from collision_detector.sim.trajectory import MotionCycle

    root = Path(__file__).resolve().parent.parent
    description = description_from_params(load_params_file(root / 'config' /
                                                           'paper_robot.yaml'))
    dynamics = RobotDynamics(description)
    schedule = push_schedule(dynamics, MotionCycle(), warm + gap + 0.3,
                             warm + gap + measure) if pushes else ()
    cell = SimulatedCell(dynamics, MotionCycle(), schedule,
                         CellConfig(wrench_rate=rate, joint_state_rate=JOINT_STATE_RATE))
    s = cell.samples(0.0, warm + gap + measure)
    keep = (s.wrench_stamps < warm) | (s.wrench_stamps >= warm + gap)
    wrench_t = s.wrench_stamps[keep]
    offsets = np.concatenate((s.joint_stamps, wrench_t))
    kinds = np.concatenate((np.zeros(s.joint_stamps.size, int), np.ones(wrench_t.size, int)))
    index = np.concatenate((np.arange(s.joint_stamps.size), np.arange(wrench_t.size)))
    order = np.argsort(offsets, kind='stable')
    return (s, (offsets[order] * 1e9).astype(np.int64), kinds[order], index[order], keep,
            schedule, tuple(description.joint_names))


def _streams(rate: float, warm: float, gap: float, measure: float, pushes: bool = False):
    """Return the merged schedule (offsets ns, kinds, indices), the messages and pushes."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    s, offsets, kinds, index, keep, schedule, names = cell_streams(rate, warm, gap, measure,
                                                                   pushes)
    wrench_t, wrenches = s.wrench_stamps[keep], s.wrenches[keep]
    wrench_msgs = []
    for w in wrenches.tolist():
        msg = WrenchStamped()
        msg.header.frame_id = WRENCH_FRAME
        force, torque = msg.wrench.force, msg.wrench.torque
        force.x, force.y, force.z, torque.x, torque.y, torque.z = w
        wrench_msgs.append(msg)
    joint_msgs = [JointState(name=list(names), position=q, velocity=dq) for q, dq in zip(
        s.joint_positions.tolist(), s.joint_velocities.tolist())]
    return (offsets.tolist(), kinds.tolist(), index.tolist(), joint_msgs, wrench_msgs,
            wrench_t >= warm + gap, schedule)


def publish(args) -> int:
    """Publish the cell's streams on the wall clock; save the publication stamps."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    offsets, kinds, index, joint_msgs, wrench_msgs, measured, pushes = _streams(
        args.rate, args.warm, args.gap, args.measure, bool(args.pushes))
    rclpy.init()
    node = rclpy.create_node('dds_bench_driver')
    qos = _qos(True, 100)
    wrench_pub = node.create_publisher(WrenchStamped, 'wrench', qos)
    joint_pub = node.create_publisher(JointState, 'joint_states', qos)
    deadline = time.monotonic() + args.match_timeout
    while (wrench_pub.get_subscription_count() < 1
           or (args.joints and joint_pub.get_subscription_count() < 1)):
        if time.monotonic() > deadline:
            print('dds_publisher: no subscriber matched', file=sys.stderr)
            return 2
        time.sleep(0.02)
    time.sleep(0.5)  # let the other side's matching settle too

    stamps = np.zeros(len(wrench_msgs), np.int64)
    due_wall = np.zeros(len(wrench_msgs), np.int64)
    clock, wall, sleep = time.monotonic_ns, time.time_ns, time.sleep
    cpu_start = os.times()
    start = clock() + 100_000_000
    wall_start = wall() + (start - clock())
    for offset, kind, i in zip(offsets, kinds, index):
        due = start + offset
        ahead = due - clock()
        if ahead > SPIN_NS:
            sleep((ahead - SPIN_NS) * 1e-9)
        while clock() < due:
            pass
        msg = wrench_msgs[i] if kind else joint_msgs[i]
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(wall_start + offset, 1_000_000_000)
        if kind:
            stamps[i] = wall()
            wrench_pub.publish(msg)
            due_wall[i] = wall_start + offset
        else:
            joint_pub.publish(msg)
    cpu_end = os.times()
    time.sleep(0.3)  # the last samples leave before the participant goes
    np.savez(args.out, published=stamps, due=due_wall, measured=measured,
             wall_start=wall_start, joints=len(joint_msgs),
             window=np.array([wall_start + int((args.warm + args.gap) * 1e9),
                              wall_start + int((args.warm + args.gap + args.measure) * 1e9)]),
             gap_middle=wall_start + int((args.warm + 0.5 * args.gap) * 1e9),
             push_onsets=np.array([wall_start + int(p.onset * 1e9) for p in pushes], np.int64),
             push_releases=np.array([wall_start + int(p.release * 1e9) for p in pushes],
                                    np.int64),
             push_magnitudes=np.array([p.magnitude for p in pushes]),
             cpu=(cpu_end.user + cpu_end.system) - (cpu_start.user + cpu_start.system))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _init_stoppable() -> threading.Event:
    """Initialize rclpy without its signal handlers; return the event SIGINT or SIGTERM set."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    return stop


def receive(args) -> int:
    """Take every message of the given topics until SIGINT; save stamps and arrivals."""
    from geometry_msgs.msg import WrenchStamped
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from std_msgs.msg import Bool

    stop = _init_stoppable()
    node = rclpy.create_node('dds_bench_receiver')
    qos = _qos(True, 1000)
    stamped = node.create_subscription(WrenchStamped, args.stamped, lambda _: None, qos,
                                       raw=True)
    count = (node.create_subscription(Bool, args.count, lambda _: None, qos, raw=True)
             if args.count else None)
    topics = [args.stamped] + ([args.count] if args.count else [])
    while not stop.is_set() and any(node.count_publishers(t) < 1 for t in topics):
        time.sleep(0.02)
    time.sleep(0.3)
    Path(args.ready).write_text('ready\n', encoding='utf-8')

    stamps, arrivals, counted, flags = [], [], [], []
    unpack, wall = struct.Struct('<iI').unpack_from, time.time_ns
    wait_set = _rclpy.WaitSet(2 if count else 1, 0, 0, 0, 0, 0, node.context.handle)
    with ExitStack() as stack:
        handles = [s.handle for s in (stamped, count) if s is not None]
        for handle in handles:
            stack.enter_context(handle)
        stack.enter_context(node.context.handle)
        take_stamped = handles[0].take_message
        take_count = handles[1].take_message if count else None
        while not stop.is_set():
            wait_set.clear_entities()
            for handle in handles:
                wait_set.add_subscription(handle)
            wait_set.wait(100_000_000)
            while True:
                taken = take_stamped(WrenchStamped, True)
                if taken is None:
                    break
                arrivals.append(wall())
                data = taken[0]
                sec, nanosec = unpack(data, 4)  # after the 4-byte CDR encapsulation header
                stamps.append(sec * 1_000_000_000 + nanosec)
            while take_count is not None:
                taken = take_count(Bool, True)
                if taken is None:
                    break
                counted.append(wall())
                flags.append(taken[0][4])  # the Bool's one byte, after the CDR header
    np.savez(args.out, stamps=np.array(stamps, np.int64),
             arrivals=np.array(arrivals, np.int64), counted=np.array(counted, np.int64),
             flags=np.array(flags, bool))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def relay(args) -> int:
    """Spin the minimal relay until SIGINT: WrenchStamped in, the same out."""
    from geometry_msgs.msg import WrenchStamped
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node('relay')
    out = node.create_publisher(WrenchStamped, '~/out', _qos(True, 100))
    node.create_subscription(WrenchStamped, 'wrench', out.publish, _qos(False, 200))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def contract(args) -> int:
    """Spin the contract relay until SIGINT or SIGTERM (see the module's docstring)."""
    from collision_detector.ros import cdr
    from collision_detector.ros.node import FLUSH_EVERY, spin
    from collision_detector.ros.overload import Budget, Lag, serve
    from collision_detector.ros.qos import COLLISION_QOS, EVENT_QOS, SENSOR_QOS
    from collision_detector.ros.rclpy_private import InputWait, take, take_with_arrival
    from geometry_msgs.msg import WrenchStamped
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    stop = _init_stoppable()
    node = rclpy.create_node('contract_relay')
    compensated = node.create_publisher(WrenchStamped, '~/compensated_wrench', EVENT_QOS)
    collision = node.create_publisher(Bool, '~/collision', COLLISION_QOS)
    parse, serialize = cdr.parse_wrench_stamped, cdr.serialize_wrench_stamped
    budget, lag = Budget(), Lag(queue_depth=SENSOR_QOS.depth)
    flags, readings = [], []

    def flush():
        # As the detector's: each topic's messages in a row.
        for queued, publisher in ((flags, collision), (readings, compensated)):
            for data in queued:
                publisher.publish(data)
            queued.clear()

    def drain() -> bool:
        # As the detector's, without the judgement: the queued joint states taken, each
        # wrench parsed and timed, one flag and one wrench out per wrench in bursts.
        taken = 0
        while budget.left():
            while take(joints) is not None:
                pass
            message = take_with_arrival(wrenches)
            if message is None:
                return True
            relay_wrench(*message)
            taken += 1
            if taken % FLUSH_EVERY == 0:
                flush()
        return False

    def relay_wrench(data: bytes, arrival: float):
        sec, nanosec, frame_id, wrench = parse(data)
        lag.sample(arrival, time.time(), sec + nanosec * 1e-9)
        flags.append(cdr.BOOL_FALSE)
        readings.append(serialize(sec, nanosec, frame_id, wrench))

    def on_input(wrench: Optional[bytes]):
        # The executor took the message that woke it: a wrench is relayed first.
        budget.start()
        try:
            if wrench is not None:
                relay_wrench(wrench, time.time())
            serve(drain, flush, budget, waiting, lag)
        finally:
            flush()

    wrenches = node.create_subscription(WrenchStamped, 'wrench', on_input, SENSOR_QOS,
                                        raw=True)
    joints = node.create_subscription(JointState, 'joint_states', lambda _: on_input(None),
                                      SENSOR_QOS, raw=True)
    waiting = InputWait(node, (wrenches,))
    try:
        spin(node, stop.is_set)  # as the detector's main spins
    finally:
        rclpy.try_shutdown()
    return 0


def framework(args) -> int:
    """Run the detector node with a stub for its core (see the module's docstring)."""
    from collision_detector import pipeline
    from collision_detector.ros import node

    zero = np.zeros(6)

    def process(self, stamp, wrench, frame_id=''):
        return pipeline.SampleResult(stamp, False, compensated=zero, settled=((stamp, zero),))

    pipeline.Pipeline.process = process
    pipeline.Pipeline.process_batch = lambda self, stamps, wrenches, frame_ids: [
        process(self, stamp, wrench) for stamp, wrench in zip(stamps, wrenches)]
    pipeline.Pipeline.add_joint_state = lambda self, *joint_state: None
    pipeline.Pipeline.settle = lambda self: ()
    return node.main(['collision_detector_node', '--ros-args', '--params-file', args.params])


def main(argv=None) -> int:
    """Parse the role and its options and run it."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    roles = parser.add_subparsers(dest='role', required=True)
    pub = roles.add_parser('publish')
    pub.add_argument('--rate', type=float, default=1000.0, help='wrench rate, Hz')
    pub.add_argument('--warm', type=float, default=2.0, help='warm-up, s')
    pub.add_argument('--gap', type=float, default=0.5, help='wrench pause after it, s')
    pub.add_argument('--measure', type=float, default=10.0, help='measured stream, s')
    pub.add_argument('--pushes', type=int, default=0,
                     help='1: pushes of 20, 5, 1 N in turn during the measurement')
    pub.add_argument('--joints', type=int, default=1,
                     help='1: wait for a joint_states subscriber too')
    pub.add_argument('--match-timeout', type=float, default=30.0)
    pub.add_argument('--out', required=True)
    rec = roles.add_parser('receive')
    rec.add_argument('--stamped', required=True)
    rec.add_argument('--count', default='')
    rec.add_argument('--ready', required=True, help='file written once matched')
    rec.add_argument('--out', required=True)
    roles.add_parser('relay')
    roles.add_parser('contract')
    stub = roles.add_parser('framework')
    stub.add_argument('--params', required=True, help="the detector's params file")
    args = parser.parse_args(argv)
    return {'publish': publish, 'receive': receive, 'relay': relay, 'contract': contract,
            'framework': framework}[args.role](args)


if __name__ == '__main__':
    sys.exit(main())
