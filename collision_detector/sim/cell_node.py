"""
The simulated robot cell as a ROS 2 node: ``ros2 run collision_detector simulated_cell``.

Node ``simulated_cell`` plays a :class:`~collision_detector.sim.cell.SimulatedCell` in real
time (paced by the wall clock on a thread of its own; stamps are the node's clock at start
plus the simulated time).

Publications (reliable, depth 100, as a sensor driver's):

- ``joint_states`` (sensor_msgs/JointState, ``joint_state_rate`` Hz): measured joint
  positions (rad) and, unless ``velocities`` is false, velocities (rad/s).
- ``wrench`` (geometry_msgs/WrenchStamped, ``wrench_rate`` Hz, frame ``frame_id``): the
  sensor reading, N and N m about the sensor origin; stamps unrelated to the joint states'.
- ``~/ground_truth`` (geometry_msgs/WrenchStamped): the true external wrench [F, P x F] at
  every wrench stamp of a push, and a zero one at the first stamp after it; same frame.
- ``~/true_contact_point`` (geometry_msgs/PointStamped): the true contact point (m, sensor
  frame) at every wrench stamp while a push is on.

Parameters: ``robot_file`` (params file of the robot; default the installed
``config/paper_robot.yaml``), ``pushes`` (``'table2'``: the ten benchmark pushes, one per
cycle; ``'none'``), ``cycles`` (motion cycles to play, then the node exits; 0 = forever),
``targets`` (rad) and ``accelerations`` (rad/s^2) of the motion cycle, one per joint
(default the seed's), ``wrench_rate`` (Hz, 1000), ``joint_state_rate`` (Hz, 500),
``joint_state_lag`` (s, 0: each joint state is published this long after its stamp, as a
driver that stamps at the measurement and publishes late), ``velocities`` (bool, true),
``seed`` (noise and wander seed, 0), ``frame_id`` (``'ft_sensor'``).
"""

from collections import deque
from pathlib import Path
import threading
import time

from ament_index_python.packages import get_package_share_directory
from ament_index_python.packages import PackageNotFoundError
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState

from .cell import CellConfig
from .cell import SimulatedCell
from .cell import table2_pushes
from .trajectory import MotionCycle
from .trajectory import SEED_ACCELERATIONS
from .trajectory import SEED_TARGETS
from ..config import read_robot_model
from ..model.dynamics import RobotDynamics
from ..model.validation import load_params_file

PUSH_SETS = ('table2', 'none')


def default_robot_file() -> str:
    """Return the installed ``config/paper_robot.yaml`` (else the source tree's)."""
    try:
        share = Path(get_package_share_directory('collision_detector'))
    except (PackageNotFoundError, OSError):  # not installed, or no ament environment
        share = Path(__file__).resolve().parents[2]
    return str(share / 'config' / 'paper_robot.yaml')


class SimulatedCellNode(Node):
    """Publishes a simulated cell's joint states, wrenches and ground truth in real time."""

    def __init__(self, **kwargs):
        super().__init__('simulated_cell', **kwargs)
        robot_file = self.declare_parameter('robot_file', default_robot_file()).value
        push_set = self.declare_parameter('pushes', 'table2').value
        cycles = self.declare_parameter('cycles', 0).value
        cycle = MotionCycle(
            targets=tuple(self.declare_parameter('targets', list(SEED_TARGETS)).value),
            accelerations=tuple(self.declare_parameter(
                'accelerations', list(SEED_ACCELERATIONS)).value))
        config = CellConfig(
            wrench_rate=float(self.declare_parameter('wrench_rate', 1000.0).value),
            joint_state_rate=float(self.declare_parameter('joint_state_rate', 500.0).value),
            velocities=self.declare_parameter('velocities', True).value,
            seed=self.declare_parameter('seed', 0).value)
        self.frame_id = self.declare_parameter('frame_id', 'ft_sensor').value
        self.joint_state_lag = float(self.declare_parameter('joint_state_lag', 0.0).value)
        if self.joint_state_lag < 0.0:
            raise ValueError(f'parameter joint_state_lag must be >= 0, got '
                             f'{self.joint_state_lag}')
        if push_set not in PUSH_SETS:
            raise ValueError(f'parameter pushes must be one of {PUSH_SETS}, got {push_set!r}')
        if cycles < 0:
            raise ValueError(f'parameter cycles must be >= 0, got {cycles}')

        dynamics = RobotDynamics(read_robot_model(load_params_file(robot_file)))
        pushes = table2_pushes(dynamics, cycle, seed=config.seed) if push_set == 'table2' \
            else ()
        self.cell = SimulatedCell(dynamics, cycle, pushes, config)
        self.t_end = cycles * cycle.period if cycles else None

        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.joint_pub = self.create_publisher(JointState, 'joint_states', qos)
        self.wrench_pub = self.create_publisher(WrenchStamped, 'wrench', qos)
        self.truth_pub = self.create_publisher(WrenchStamped, '~/ground_truth', qos)
        self.point_pub = self.create_publisher(PointStamped, '~/true_contact_point', qos)
        self.get_logger().info(
            f'robot {robot_file}: {len(pushes)} pushes, cycle {cycle.period:.3f} s, '
            f'{cycles or "endless"} cycles')
        self._was_in_contact = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, daemon=True)
        self._thread.start()

    def _play(self):
        """Publish every event once its time has come; shut down after the last cycle."""
        start_stamp = self.get_clock().now()
        start_wall = time.monotonic()
        lagging = deque()  # joint-state events waiting for their lag to pass

        def due(event):
            return event[1] + (self.joint_state_lag if event[0] == 'joint_state' else 0.0)

        def publish(event):
            stamp = (start_stamp + Duration(nanoseconds=int(round(event[1] * 1e9)))).to_msg()
            if event[0] == 'joint_state':
                self._publish_joint_state(stamp, *event[2:])
            else:
                self._publish_wrench(stamp, *event[2:])

        for event in self.cell.run(self.t_end, chunk=0.2):
            if event[0] == 'joint_state' and self.joint_state_lag > 0.0:
                lagging.append(event)
                continue
            ready = []
            while lagging and due(lagging[0]) <= event[1]:
                ready.append(lagging.popleft())
            for item in ready + [event]:
                delay = due(item) - (time.monotonic() - start_wall)
                if delay > 0.0 and self._stop.wait(delay):
                    return
                try:
                    publish(item)
                except RuntimeError:
                    if self.context.ok():
                        raise
                    return  # shut down (Ctrl-C) while publishing
        self.get_logger().info('all cycles played')
        self.context.try_shutdown()

    def _publish_joint_state(self, stamp, names, q, dq):
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = list(names)
        msg.position = q.tolist()
        if dq is not None:
            msg.velocity = dq.tolist()
        self.joint_pub.publish(msg)

    def _publish_wrench(self, stamp, wrench, truth):
        self.wrench_pub.publish(self._wrench_msg(stamp, wrench))
        # Truth while in contact and at the first sample after (half the cell's traffic
        # otherwise, on a machine that also runs the detector).
        if truth.in_contact or self._was_in_contact:
            self.truth_pub.publish(self._wrench_msg(stamp, truth.wrench))
        self._was_in_contact = truth.in_contact
        if truth.in_contact:
            msg = PointStamped()
            msg.header.stamp = stamp
            msg.header.frame_id = self.frame_id
            msg.point.x, msg.point.y, msg.point.z = truth.point.tolist()
            self.point_pub.publish(msg)

    def _wrench_msg(self, stamp, wrench) -> WrenchStamped:
        msg = WrenchStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        force, torque = msg.wrench.force, msg.wrench.torque
        force.x, force.y, force.z, torque.x, torque.y, torque.z = wrench.tolist()
        return msg

    def destroy_node(self):
        """Stop the publishing thread, then destroy the node."""
        self._stop.set()
        self._thread.join()
        super().destroy_node()


def main(args=None):
    """Run the ``simulated_cell`` node until Ctrl-C or the last cycle."""
    rclpy.init(args=args)
    node = None
    try:
        node = SimulatedCellNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as error:  # a bad parameter or robot file: say which, exit non-zero
        rclpy.logging.get_logger('simulated_cell').fatal(str(error))
        raise SystemExit(1)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
