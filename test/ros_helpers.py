"""
Shared utilities of the DDS tests: isolation, a spinning harness, message builders.

Every process touching DDS must stay on this host and on a domain of its own:
:func:`isolate` sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_DOMAIN_ID`` in
``os.environ`` (for this process and its subprocesses) before any ``rclpy.init``.
"""

from contextlib import contextmanager
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

REPO_ROOT = str(Path(__file__).resolve().parent.parent)


def domain_id(offset: int) -> int:
    """
    Return a domain id for one test module: ``offset`` (0-19) plus a per-run base.

    The base is ``COLLISION_DETECTOR_TEST_DOMAIN_BASE`` when set (runs side by side on one
    machine then pick bases 20 apart), else one of five derived from the process id.
    """
    base = os.environ.get('COLLISION_DETECTOR_TEST_DOMAIN_BASE')
    return (int(base) if base else 120 + (os.getpid() % 5) * 20) + offset


def isolate(domain: int) -> dict:
    """Confine DDS to localhost and ``domain`` in ``os.environ``; return a copy of it."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    return dict(os.environ)


@contextmanager
def ros_context(domain: int, args=None):
    """Initialize rclpy (with ``args``) in a context of its own on an isolated domain."""
    isolate(domain)
    context = rclpy.Context()
    rclpy.init(args=args, context=context, domain_id=domain)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class Spinner:
    """
    Spin nodes in background threads, one SingleThreadedExecutor per node.

    A node under test then serves its callbacks as it does in production (one thread),
    whatever the test's own node is doing. Each thread spins with ``spin_once`` until told
    to stop, as the node's ``main`` does: ``shutdown`` then joins the threads *before* it
    shuts an executor down or destroys a node, so no entity is destroyed while a wait set
    holds it (destroying them under a spinning executor crashed rclpy in ``destroy_node``).
    """

    POLL = 0.02  # s: the longest a thread waits before it sees the stop request

    def __init__(self, context, nodes):
        self.nodes = list(nodes)
        self.errors = []
        self._stop = threading.Event()
        self._executors = []
        self._threads = []
        for node in self.nodes:
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            thread = threading.Thread(target=self._spin, args=(executor,), daemon=True)
            self._executors.append(executor)
            self._threads.append(thread)
            thread.start()

    def _spin(self, executor):
        try:
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=self.POLL)
        except ExternalShutdownException:
            pass
        except Exception as error:  # a callback raised: the test must fail
            self.errors.append(error)

    def shutdown(self, timeout: float = 60.0):
        """Stop and join the threads, then destroy the nodes and executors; re-raise errors."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=timeout)
        alive = [thread for thread in self._threads if thread.is_alive()]
        if alive:  # destroying the nodes under a running callback would crash the process
            raise RuntimeError(f'{len(alive)} executor thread(s) still in a callback after '
                               f'{timeout:g} s; nodes left alive')
        # Executors first, as the node's main does: a node destroyed while its executor
        # still has a guard condition triggers it (Node._wake_executor), and that trigger
        # crashed the process now and then after a flood.
        for executor in self._executors:
            executor.shutdown(timeout_sec=0.0)
        for node in self.nodes:
            node.destroy_node()
        if self.errors:
            raise self.errors[0]


def wait_for(predicate, timeout: float, period: float = 0.01) -> bool:
    """Poll ``predicate`` until it is true or ``timeout`` (s) passes; return its last value."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return bool(predicate())
        time.sleep(period)
    return True


def stamp_msg(msg, stamp: float, frame_id: str = ''):
    """Set ``msg.header`` to a stamp in seconds and a frame; return ``msg``."""
    sec = int(stamp // 1)
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = int(round((stamp - sec) * 1e9))
    if msg.header.stamp.nanosec >= 1_000_000_000:
        msg.header.stamp.sec += 1
        msg.header.stamp.nanosec -= 1_000_000_000
    msg.header.frame_id = frame_id
    return msg


def stamp_of(msg) -> float:
    """Return a message's header stamp in seconds."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def wrench_msg(stamp: float, wrench, frame_id: str = 'ft_sensor') -> WrenchStamped:
    """Build a WrenchStamped from a (6,) [force (N), moment (N m)] sequence."""
    msg = stamp_msg(WrenchStamped(), stamp, frame_id)
    (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z, msg.wrench.torque.x,
     msg.wrench.torque.y, msg.wrench.torque.z) = [float(v) for v in wrench]
    return msg


def joint_state_msg(stamp: float, names, positions, velocities=()) -> JointState:
    """Build a JointState: names, positions (rad) and, optionally, velocities (rad/s)."""
    msg = stamp_msg(JointState(), stamp)
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    msg.velocity = [float(v) for v in velocities]
    return msg


def start_node(domain: int, args, cwd=None) -> subprocess.Popen:
    """Start the detector node as a user does (``python -m``), ``--ros-args`` + ``args``."""
    env = isolate(domain)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (REPO_ROOT, env.get('PYTHONPATH', '')) if p)
    env['PYTHONUNBUFFERED'] = '1'
    return subprocess.Popen(
        [sys.executable, '-m', 'collision_detector.ros.node', '--ros-args', *args],
        env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def outcomes(procs: dict, timeout: float = 90.0) -> dict:
    """Wait for started nodes (name -> Popen); return name -> (returncode, stderr)."""
    results = {}
    deadline = time.monotonic() + timeout
    for case, proc in procs.items():
        try:
            _, err = proc.communicate(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            err = f'still running after {timeout:g} s\n' + err
        results[case] = (proc.returncode, err)
    return results


def assert_refused(outcome, name: str):
    """Check a node's exit: status 1, no traceback, one line naming parameter ``name``."""
    returncode, err = outcome
    assert returncode == 1, err
    assert 'Traceback' not in err, err
    lines = [line for line in err.splitlines() if line.startswith('collision_detector:')]
    assert len(lines) == 1, err
    assert f"invalid parameter '{name}'" in lines[0], err


def start_line_then_sigint(proc: subprocess.Popen, text: str, timeout: float = 60.0) -> str:
    """Wait for the node's stderr line containing ``text``, stop it by SIGINT; return it."""
    try:
        started = time.monotonic()
        line = ''
        while text not in line:
            line = proc.stderr.readline()
            assert line and time.monotonic() - started < timeout, 'the node did not start'
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20.0)
        assert proc.returncode == 0, err
        assert 'Traceback' not in err, err
        return line
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
