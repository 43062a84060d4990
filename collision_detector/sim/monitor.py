"""
The demo's watcher: a node that reads the detector's and the cell's topics, as a user would.

It pairs the detector's stamped outputs (``~/compensated_wrench``, ``~/contact_point``) with
the cell's ground truth by stamp, times each push's detection on the wall clock from the
arrival of the first true contact sample to the first ``true`` on ``~/collision`` (so the
latency includes DDS transport both ways), and counts the rising edges of the flag away from
any push as false alarms.
"""

import math
import time

from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

from .cell import Push, table2_pushes
from .trajectory import MotionCycle
from ..model.dynamics import RobotDynamics

SETTLE_TIME = 0.3


def _key(header) -> tuple:
    return header.stamp.sec, header.stamp.nanosec


def _vector(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


class Monitor(Node):
    """Collects what the demo prints; all state of the watch lives here."""

    def __init__(self):
        super().__init__('collision_demo_monitor')
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(WrenchStamped, '/simulated_cell/ground_truth', self._truth,
                                 qos)
        self.create_subscription(PointStamped, '/simulated_cell/true_contact_point',
                                 self._true_point, qos)
        self.create_subscription(Bool, '/collision_detector/collision', self._collision, qos)
        self.create_subscription(PointStamped, '/collision_detector/contact_point',
                                 self._point, qos)
        self.create_subscription(WrenchStamped, '/collision_detector/compensated_wrench',
                                 self._compensated, qos)
        self.rows = []
        self.false_alarms = 0
        self.samples = 0
        self._ready = False
        self._flag = False
        self._push = -1
        self._in_push = False
        self._push_wall = math.nan
        self._detected_wall = math.nan
        self._released_wall = -math.inf
        self._true_force, self._true_point, self._force, self._point = {}, {}, {}, {}

    def _truth(self, msg: WrenchStamped):
        force = _vector(msg.wrench.force)
        in_contact = bool(np.any(force != 0.0))
        if in_contact and not self._in_push:
            self._push += 1
            self._push_wall = time.monotonic()
            self._detected_wall = math.nan
            self._true_force, self._true_point, self._force, self._point = {}, {}, {}, {}
        elif not in_contact and self._in_push:
            self._released_wall = time.monotonic()
            self._finish_push()
        self._in_push = in_contact
        if in_contact:
            self._true_force[_key(msg.header)] = force

    def _true_point(self, msg: PointStamped):
        self._true_point[_key(msg.header)] = _vector(msg.point)

    def _point(self, msg: PointStamped):
        if self._in_push:
            self._point[_key(msg.header)] = _vector(msg.point)

    def _compensated(self, msg: WrenchStamped):
        if self._in_push:
            self._force[_key(msg.header)] = _vector(msg.wrench.force)

    def _collision(self, msg: Bool):
        self.samples += 1
        if not msg.data:
            # Fail-safe "true" before the first joint state is not an alarm: start counting
            # once the detector has said "clear" at least once.
            self._ready = True
        rising = msg.data and not self._flag and self._ready
        self._flag = msg.data
        if not rising:
            return
        now = time.monotonic()
        if self._in_push:
            if math.isnan(self._detected_wall):
                self._detected_wall = now
        elif now - self._released_wall > SETTLE_TIME:
            self.false_alarms += 1

    def _finish_push(self):
        """Score the push just released at its last full-force sample with an estimate."""
        full = [key for key, force in self._true_force.items()
                if np.linalg.norm(force) >= 99.0 and key in self._point and key in self._force
                and key in self._true_point]
        if not full:
            self.rows.append((self._push, None))
            return
        key = max(full)
        self.rows.append((self._push, {
            'latency': self._detected_wall - self._push_wall, 'force': self._force[key],
            'true_force': self._true_force[key], 'point': self._point[key],
            'true_point': self._true_point[key]}))


def watch(cell_process, config, cycles: int, row, header: str) -> int:
    """
    Spin a :class:`Monitor` until the cell process ends; print each push as it is scored.

    Parameters
    ----------
    cell_process : subprocess.Popen
        The running simulated cell (it exits after its cycles).
    config : pathlib.Path
        The robot's params file (the cell's and the detector's).
    cycles : int
        Cycles the cell plays (one push each).
    row : callable
        Formats one line of the table (``demo._row``).
    header : str
        The table's header.

    Returns
    -------
    int
        0 when every push was detected and located and no false alarm was seen.

    """
    from ..config import read_robot_model
    from ..model.validation import load_params_file
    dynamics = RobotDynamics(read_robot_model(load_params_file(config)))
    pushes: tuple = table2_pushes(dynamics, MotionCycle())[:cycles]
    rclpy.init()
    monitor = Monitor()
    executor = SingleThreadedExecutor()
    executor.add_node(monitor)
    print(f'watching {cycles} motion cycles of the simulated cell '
          f'({cycles * MotionCycle().period:.0f} s), one 100 N push each ...', flush=True)
    print(header, flush=True)
    printed = 0
    try:
        while cell_process.poll() is None or printed < len(monitor.rows):
            executor.spin_once(timeout_sec=0.05)
            while printed < len(monitor.rows):
                index, values = monitor.rows[printed]
                printed += 1
                push: Push = pushes[index] if index < len(pushes) else None
                if values is None or push is None:
                    print(f'{index + 1:>4}  not located (no estimate at full force)',
                          flush=True)
                    continue
                distance = float(np.linalg.norm(values['true_point']))
                print(row(index, None, push.link, distance, values['latency'],
                          values['force'], values['true_force'], values['point'],
                          values['true_point'], None), flush=True)
            if cell_process.poll() is not None and printed >= len(monitor.rows):
                break
    finally:
        executor.shutdown()
        monitor.destroy_node()
        rclpy.try_shutdown()
    located = sum(values is not None for _, values in monitor.rows)
    print(f'{located}/{len(pushes)} pushes detected and located; false alarms between '
          f'pushes: {monitor.false_alarms}; {monitor.samples} collision messages received')
    return 0 if located == len(pushes) and monitor.false_alarms == 0 else 1
