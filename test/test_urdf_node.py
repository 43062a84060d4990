"""
The node with a URDF robot: from a file or the robot_description topic, bad input, payloads.

Bad input is run as a user runs the node (a subprocess, isolated DDS domain): one line
naming the parameter, exit 1, no traceback. The topic route and run-time payload changes
run the node in-process.
"""

from pathlib import Path

from collision_detector import config
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.ros.node import CollisionDetectorNode
from collision_detector.ros.robot_description import LATCHED_QOS
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
import ros_helpers as rh
from std_msgs.msg import String

REPO_ROOT = Path(__file__).resolve().parent.parent
PANDA_URDF = REPO_ROOT / 'config' / 'panda.urdf'
PANDA = REPO_ROOT / 'config' / 'panda_urdf.yaml'
DOMAIN = rh.domain_id(3)
NO_INERTIALS = ('<robot name="x"><link name="ft_sensor"/><link name="a"/><joint name="j" '
                'type="continuous"><parent link="ft_sensor"/><child link="a"/></joint></robot>')


def _start(*parameters):
    args = []
    for parameter in parameters:
        args += ['-p', parameter]
    return rh.start_node(DOMAIN, args, cwd=str(REPO_ROOT))


def _bad_cases(folder):
    unparsable = folder / 'unparsable.urdf'
    unparsable.write_text('<robot name="x"><link name="ft_sensor">')
    bare = folder / 'bare.urdf'
    bare.write_text(NO_INERTIALS)
    panda = f'model.urdf_file:={PANDA_URDF}'
    return {
        'missing file': ['model.urdf_file:=/nonexistent/robot.urdf'],
        'unparsable XML': [f'model.urdf_file:={unparsable}'],
        'sensor link absent': [panda, 'model.sensor_link:=wrist_sensor'],
        'joint names do not match': [panda, 'joint_names:=[panda_joint1,elbow]'],
        'no inertials': [f'model.urdf_file:={bare}'],
        'no robot_description': [],
    }


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Start the node on every bad input at once; return case -> (returncode, stderr)."""
    cases = _bad_cases(tmp_path_factory.mktemp('urdf'))
    procs = {case: _start('model.source:=urdf', 'model.sensor_link:=ft_sensor', *given)
             for case, given in cases.items()}
    return rh.outcomes(procs)


BAD = {'missing file': 'model.urdf_file', 'unparsable XML': 'model.urdf_file',
       'sensor link absent': 'model.sensor_link', 'joint names do not match': 'joint_names',
       'no inertials': 'model.urdf_file', 'no robot_description': 'model.urdf_file'}


@pytest.mark.parametrize('case, name', BAD.items(), ids=list(BAD))
def test_bad_urdf_input_is_one_line_naming_the_parameter(runs, case, name):
    rh.assert_refused(runs[case], name)
    if case == 'no robot_description':
        assert 'waiting' in runs[case][1]  # it said that it waits


def test_urdf_robot_from_a_fresh_clone_with_three_parameters():
    proc = _start('model.source:=urdf', f'model.urdf_file:={PANDA_URDF}',
                  'model.sensor_link:=ft_sensor')
    line = rh.start_line_then_sigint(proc, 'robot with')
    # Every movable joint below the sensor that is no mimic joint: 7 + 1 finger.
    assert 'robot with 8 joints' in line and 'panda_finger_joint1' in line, line


@pytest.fixture(scope='module')
def context():
    """Give the module an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


def _panda_overrides(**changes):
    values = load_params_file(PANDA)
    values.update(changes)
    return [Parameter(name, value=value) for name, value in values.items()]


def test_urdf_from_the_robot_description_topic(context):
    publisher_node = rclpy.create_node('robot_state_publisher', context=context,
                                       namespace='/topic_route')
    publisher = publisher_node.create_publisher(String, 'robot_description', LATCHED_QOS)
    publisher.publish(String(data=PANDA_URDF.read_text()))
    node = CollisionDetectorNode(context=context, namespace='/topic_route',
                                 parameter_overrides=_panda_overrides(
                                     **{'model.urdf_file': ''}))
    try:
        expected = RobotDynamics(config.read_robot_model(load_params_file(PANDA)))
        dynamics = node.pipeline.dynamics
        assert dynamics.description.joint_names == expected.description.joint_names
        rng = np.random.default_rng(0)
        for q, dq, ddq in rng.uniform(-2.0, 2.0, (5, 3, 7)):
            np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq),
                                       expected.sensor_wrench(q, dq, ddq), atol=1e-12)
    finally:
        node.destroy_node()
        publisher_node.destroy_node()


def _payload(mass, com, inertia=(0.0,) * 6, frame=None):
    parameters = [Parameter('payload.mass', value=mass),
                  Parameter('payload.com', value=list(com)),
                  Parameter('payload.inertia', value=list(inertia))]
    if frame is not None:
        parameters.append(Parameter('payload.frame', value=frame))
    return parameters


def _payload_in_use(node):
    report = node._diagnostics.report(False, np.zeros(6), '')
    return {v.key: v.value for v in report.status[0].values}['payload in use']


def test_payload_parameters_at_run_time(context):
    node = CollisionDetectorNode(context=context, namespace='/payload',
                                 parameter_overrides=_panda_overrides())
    try:
        pipeline = node.pipeline
        changes = []
        set_payload = pipeline.set_payload
        pipeline.set_payload = lambda payload: (changes.append(payload), set_payload(payload))
        assert _payload_in_use(node) == 'none'

        result = node.set_parameters_atomically(_payload(2.0, (0.0, 0.0, 0.05),
                                                         (1e-3, 0.0, 0.0, 1e-3, 0.0, 1e-3)))
        assert result.successful, result.reason
        assert len(changes) == 1  # the three together are one change
        # Given in panda_hand_tcp: 0.05 m further along link 7's z than the tcp (0.2104 m).
        np.testing.assert_allclose(pipeline.dynamics.payload.com, [0.0, 0.0, 0.2604],
                                   atol=1e-12)
        assert pipeline.dynamics.payload.mass == 2.0
        assert '2 kg' in _payload_in_use(node) and 'panda_hand_tcp' in _payload_in_use(node)

        for bad, reason in ((_payload(-1.0, (0.0, 0.0, 0.0)), 'payload.mass'),
                            (_payload(1.0, (0.0, 0.0, 0.0), (1e-3, 0.0, 0.0, -1e-3, 0.0, 1e-3)),
                             'payload.inertia'),
                            (_payload(1.0, (0.0, 0.0, 0.0), frame='panda_link3'),
                             'payload.frame')):
            result = node.set_parameters_atomically(bad)
            assert not result.successful and reason in result.reason, result.reason
        assert len(changes) == 1  # refused: the old payload kept
        assert pipeline.dynamics.payload.mass == 2.0
        assert node.get_parameter('payload.mass').value == 2.0

        result = node.set_parameters_atomically([Parameter('payload.frame', value='')])
        assert result.successful, result.reason
        np.testing.assert_allclose(pipeline.dynamics.payload.com, [0.0, 0.0, 0.05], atol=1e-12)
        result = node.set_parameters_atomically([Parameter('payload.mass', value=0.0)])
        assert result.successful and _payload_in_use(node) == 'none'
    finally:
        node.destroy_node()
