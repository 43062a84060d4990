# Copyright 2025 collision_detector maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Build the package with colcon and run the installed node end to end."""

import glob
import importlib.util
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import WrenchStamped
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'collision_detector'
# static weight of base part + links 1-3 (config/paper_robot.yaml), N
STATIC_WEIGHT = (1.598 + 1.686 + 2.489 + 3.201) * 9.80665
COPY_IGNORE = shutil.ignore_patterns(
    '.venv', '.venv.lock', 'build', 'install', 'log', '.git', '__pycache__',
    '.pytest_cache', '.hypothesis', '*.egg-info')


def _dds_env(domain_id):
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


def _colcon_build(ws, env):
    shutil.copytree(REPO_ROOT, ws / 'src' / PACKAGE, ignore=COPY_IGNORE)
    # colcon_core has no __main__; call its entry point with this interpreter
    # so the installed scripts get it as their shebang.
    cmd = [
        sys.executable, '-c',
        'import sys; from colcon_core.command import main; sys.exit(main())',
        'build',
        '--base-paths', 'src',
        '--event-handlers', 'console_cohesion+', 'console_direct-',
    ]
    result = subprocess.run(
        cmd, cwd=ws, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, timeout=300)
    assert result.returncode == 0, 'colcon build failed:\n' + result.stdout
    return ws / 'install' / PACKAGE


def _spin_until(executor, predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        executor.spin_once(timeout_sec=0.05)
    return predicate()


@pytest.mark.slow
def test_colcon_build_and_run(tmp_path, monkeypatch):
    if importlib.util.find_spec('colcon_core') is None:
        pytest.skip('colcon is not installed (colcon_core not importable)')

    domain_id = 100 + os.getpid() % 100
    env = _dds_env(domain_id)
    env['COLCON_HOME'] = str(tmp_path / 'colcon_home')  # ignore user defaults
    prefix = _colcon_build(tmp_path / 'ws', env)

    executable = prefix / 'lib' / PACKAGE / 'collision_detector_node'
    params = prefix / 'share' / PACKAGE / 'config' / 'paper_robot.yaml'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert executable.is_file(), executable
    assert params.is_file(), params
    assert marker.is_file(), marker
    # Only written when colcon identifies the package as ros.ament_python,
    # i.e. catkin_pkg accepted package.xml (otherwise it silently falls back
    # to a plain python build and setup.py still installs the marker above).
    hook = prefix / 'share' / PACKAGE / 'hook' / 'ament_prefix_path.dsv'
    assert hook.is_file(), '%s missing: package.xml rejected by catkin_pkg?' % hook

    site_packages = glob.glob(str(prefix / 'lib' / 'python3*' / 'site-packages'))
    assert len(site_packages) == 1, site_packages
    node_env = dict(env)
    node_env['PYTHONPATH'] = os.pathsep.join(
        p for p in [site_packages[0], os.environ.get('PYTHONPATH', '')] if p)
    node_env['PYTHONUNBUFFERED'] = '1'

    # The test's own DDS participant must use the same isolated domain.
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))

    # Run the installed script as `ros2 run` would (its shebang is the
    # interpreter colcon built with, i.e. this test's interpreter).
    proc = subprocess.Popen(
        [str(executable), '--ros-args', '--params-file', str(params)],
        env=node_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = None
    executor = None
    received = []
    try:
        node = rclpy.create_node('test_colcon_build_driver', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        joint_pub = node.create_publisher(JointState, 'joint_states', 10)
        wrench_pub = node.create_publisher(WrenchStamped, 'wrench', 10)
        node.create_subscription(
            Bool, '/collision_detector/collision', received.append,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

        def publish():
            stamp = node.get_clock().now().to_msg()
            joints = JointState()
            joints.header.stamp = stamp
            joints.name = ['joint1', 'joint2', 'joint3']
            joints.position = [0.0, 0.0, 0.0]
            joints.velocity = [0.0, 0.0, 0.0]
            joint_pub.publish(joints)
            wrench = WrenchStamped()
            wrench.header.stamp = stamp
            wrench.header.frame_id = 'ft_sensor'
            wrench.wrench.force.z = -STATIC_WEIGHT
            wrench_pub.publish(wrench)

        node.create_timer(1.0 / 200.0, publish)

        got_message = _spin_until(
            executor, lambda: bool(received) or proc.poll() is not None, 20.0)
        got_message = got_message and bool(received)
        if not got_message:
            _stop(proc)
            out, err = proc.communicate(timeout=10)
            pytest.fail(
                'no message on /collision_detector/collision within 20 s '
                '(node returncode %s)\nstdout:\n%s\nstderr:\n%s' % (proc.returncode, out, err))

        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            pytest.fail('node did not exit within 10 s of SIGINT\nstderr:\n%s' % err)
        assert proc.returncode == 0, \
            'node exited with %s after SIGINT\nstdout:\n%s\nstderr:\n%s' % (
                proc.returncode, out, err)
    finally:
        _stop(proc)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)


def _stop(proc):
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
