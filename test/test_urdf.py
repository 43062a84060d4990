"""
The robot model from a URDF: the same physics as the D-H form, and what only a URDF has.

References: the shipped D-H robots rewritten as URDFs (``urdf_helpers``, from the contract's
D-H definitions) must predict what their D-H form predicts; Pinocchio's own mimic joints
(a separate implementation) for mimic and held joints; hand-worked static loads; a
manufacturer's URDF (the Panda) in the simulated cell.
"""

import math
from pathlib import Path
import xml.etree.ElementTree as ElementTree

from collision_detector import config
from collision_detector.model.description import description_from_params, RigidBody
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file, ParameterError
from collision_detector.pipeline import Pipeline, PipelineConfig
from collision_detector.sim.cell import CellConfig, SimulatedCell
from collision_detector.sim.trajectory import MotionCycle
import numpy as np
import pinocchio as pin
import pytest
import urdf_helpers as uh

REPO_ROOT = Path(__file__).resolve().parent.parent
PANDA = REPO_ROOT / 'config' / 'panda_urdf.yaml'
PANDA_URDF = REPO_ROOT / 'config' / 'panda.urdf'
ARM = [f'panda_joint{i}' for i in range(1, 8)]
TOOL = RigidBody(2.0, np.array([0.01, -0.02, 0.05]),
                 np.array([[4e-3, 1e-4, 0.0], [1e-4, 5e-3, 2e-4], [0.0, 2e-4, 3e-3]]))


def _random_states(n, count, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-math.pi, math.pi, (count, 3, n)) * np.array([1.0, 2.0, 5.0])[:, None]


def _dh_params(name, convention, seed):
    params = load_params_file(REPO_ROOT / 'config' / f'{name}.yaml')
    rng = np.random.default_rng(seed)
    n = len(params['joint_names'])
    params['dh.convention'] = convention
    params['dh.theta_offset'] = rng.uniform(-math.pi, math.pi, n).tolist()
    params['sensor.position'] = rng.uniform(-0.2, 0.2, 3).tolist()
    params['sensor.rpy'] = rng.uniform(-math.pi, math.pi, 3).tolist()
    direction = rng.normal(size=3)
    params['gravity'] = (uh.G * direction / np.linalg.norm(direction)).tolist()
    return params


def _mount(seed):
    rng = np.random.default_rng(seed)
    pose = np.eye(4)
    pose[:3, :3] = uh.rpy_to_matrix(rng.uniform(-math.pi, math.pi, 3))
    pose[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    return pose


def _urdf_params(tmp_path, xml, gravity, **extra):
    path = tmp_path / 'robot.urdf'
    path.write_text(xml)
    params = {'model.source': 'urdf', 'model.urdf_file': str(path),
              'model.sensor_link': 'ft_sensor', 'gravity': list(gravity)}
    params.update(extra)
    return params


def _assert_same_robot(reference, dynamics, states, payload_check=True):
    n = reference.n
    for q, dq, ddq in states:
        np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq),
                                   reference.sensor_wrench(q, dq, ddq), rtol=0, atol=1e-9)
        np.testing.assert_allclose(dynamics.acceleration_map(q), reference.acceleration_map(q),
                                   rtol=0, atol=1e-9)
        # Link frames 1..n are the joints' frames in both; 0 is the base frame of each.
        np.testing.assert_allclose(dynamics.sensor_M_links(q)[1:],
                                   reference.sensor_M_links(q)[1:], rtol=0, atol=1e-9)
    assert dynamics.n == n


@pytest.mark.parametrize('convention', ['modified', 'standard'])
@pytest.mark.parametrize('robot', ['paper_robot', 'six_dof_arm'])
def test_urdf_predicts_the_same_sensor_wrench_as_the_dh_form(tmp_path, robot, convention):
    params = _dh_params(robot, convention, seed=7)
    reference = RobotDynamics(description_from_params(params))
    xml, gravity = uh.dh_urdf(params, _mount(3), seed=5)
    n = reference.n
    last = f'link{n}' if convention == 'modified' else f'dh{n}'
    urdf = _urdf_params(tmp_path, xml, gravity, **{'payload.frame': last})
    dynamics = RobotDynamics(config.read_robot_model(urdf))
    assert dynamics.description.joint_names == reference.description.joint_names
    assert dynamics.description.total_mass == pytest.approx(
        reference.description.total_mass, abs=1e-9)
    states = _random_states(n, 30, seed=11)
    _assert_same_robot(reference, dynamics, states)
    # The gravity load is large: agreeing to 1e-9 is not agreeing on nothing.
    assert np.linalg.norm(reference.sensor_wrench(*states[0])[:3]) > 50.0

    # A payload in the last link's D-H frame, given in the URDF's link of that frame.
    reference.set_payload(TOOL)
    dynamics.set_payload(config.read_payload(
        {'payload.mass': TOOL.mass, 'payload.com': TOOL.com.tolist(),
         'payload.inertia': TOOL.inertia[np.triu_indices(3)].tolist(), 'payload.frame': last},
        dynamics.description))
    _assert_same_robot(reference, dynamics, states[:10])


@pytest.mark.parametrize('convention', ['modified', 'standard'])
def test_links_parameters_replace_the_urdf_inertials(tmp_path, convention):
    params = _dh_params('six_dof_arm', convention, seed=2)
    reference = RobotDynamics(description_from_params(params))
    wrong = dict(params)
    wrong['links.mass'] = [1.3 * m for m in params['links.mass']]
    wrong['links.com'] = [c + 0.01 for c in params['links.com']]
    xml, gravity = uh.dh_urdf(wrong, _mount(1))
    states = _random_states(6, 10, seed=3)
    as_written = RobotDynamics(config.read_robot_model(_urdf_params(tmp_path, xml, gravity)))
    gap = max(np.abs(as_written.sensor_wrench(*s) - reference.sensor_wrench(*s)).max()
              for s in states)
    assert gap > 1.0  # the perturbed URDF is another robot
    # links.* in each link's URDF frame (the joint's child link): the D-H values moved there.
    links = reference.description.links
    if convention == 'standard':
        links = [reference.description.joint_M_links[i].act(pin.Inertia(
            link.mass, link.com, link.inertia)) for i, link in enumerate(links)]
        links = [RigidBody(i.mass, np.array(i.lever), np.array(i.inertia)) for i in links]
    given = {'links.mass': [link.mass for link in links],
             'links.com': np.concatenate([link.com for link in links]).tolist(),
             'links.inertia': np.concatenate([
                 link.inertia[np.triu_indices(3)] for link in links]).tolist()}
    replaced = RobotDynamics(config.read_robot_model(_urdf_params(tmp_path, xml, gravity,
                                                                  **given)))
    # The base part is the URDF's (base.* is D-H only): compare the moving chain's load.
    for dynamics in (replaced, reference):
        dynamics._base_load = np.zeros(6)
    _assert_same_robot(reference, replaced, states)


def _reference_model(xml):
    """Pinocchio's own model of a URDF rooted at the sensor, its mimic joints its own."""
    model = pin.buildModelFromXML(xml, True)
    model.gravity = pin.Motion(np.array([0.0, 0.0, -uh.G]), np.zeros(3))
    return model, model.createData()


def _reference_wrench(model, data, values, dq_values, ddq_values):
    """Sensor load (universe = sensor frame) from Pinocchio's mimic model, by joint name."""
    q, v, a = pin.neutral(model), np.zeros(model.nv), np.zeros(model.nv)
    for name, value in values.items():
        j = model.getJointId(name)
        if model.nqs[j] == 2:  # continuous: (cos, sin)
            q[model.idx_qs[j]:model.idx_qs[j] + 2] = math.cos(value), math.sin(value)
        else:
            q[model.idx_qs[j]] = value
        v[model.idx_vs[j]], a[model.idx_vs[j]] = dq_values[name], ddq_values[name]
    pin.rnea(model, data, q, v, a)
    on_chain = pin.Force.Zero()
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            on_chain += data.liMi[j].act(data.f[j])
    base = model.inertias[0]
    weight = base.mass * model.gravity.linear
    return np.concatenate((weight, np.cross(base.lever, weight))) - on_chain.vector


@pytest.mark.parametrize('followed', [ARM + ['panda_finger_joint1'], ARM])
def test_panda_fingers_mimic_and_held_match_pinocchios_mimic_model(followed):
    xml = PANDA_URDF.read_text()
    robot = config.read_robot_model({'model.source': 'urdf', 'model.urdf_file': str(PANDA_URDF),
                                     'model.sensor_link': 'ft_sensor', 'joint_names': followed})
    dynamics = RobotDynamics(robot)
    model, data = _reference_model(xml)
    rng = np.random.default_rng(4)
    for _ in range(20):
        q, dq, ddq = rng.uniform(-2.0, 2.0, (3, len(followed)))
        if 'panda_finger_joint1' in followed:
            q[-1] = rng.uniform(0.0, 0.04)
        expected = _reference_wrench(model, data, dict(zip(followed, q)),
                                     dict(zip(followed, dq)), dict(zip(followed, ddq)))
        np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq), expected,
                                   rtol=0, atol=1e-9)
        # The split the predictor uses (held and mimic joints through the selection).
        bias, accel = dynamics.load_terms(q, dq)
        np.testing.assert_allclose(bias + accel @ ddq, expected, rtol=0, atol=1e-9)
    # The finger (held at zero, or followed) carries mass: the robot weighs all of it.
    assert robot.total_mass == pytest.approx(sum(
        model.inertias[j].mass for j in range(model.njoints)), abs=1e-12)


def _link(name, mass, com, geometry=''):
    return (f'<link name="{name}">{geometry}'
            + (uh.inertial(mass, com, 1e-3 * np.eye(3)) if mass else '') + '</link>')


MIMIC_URDF = '\n'.join([
    '<robot name="mimic">', '<link name="ft_sensor"/>', _link('base', 1.0, [0, 0, 0.05]),
    uh.joint('fix', 'fixed', 'ft_sensor', 'base', uh.rpy_to_matrix_h([0.1, 0.2, 0.3])),
    _link('l1', 2.0, [0.1, 0.02, 0.0]), _link('l2', 1.5, [0.0, 0.1, 0.03]),
    _link('l3', 0.7, [0.05, 0.0, 0.02]), _link('l4', 0.4, [0.0, 0.0, 0.1]),
    uh.joint('j1', 'continuous', 'base', 'l1', np.eye(4), '0 0 1'),
    uh.joint('j2', 'prismatic', 'l1', 'l2', uh.rpy_to_matrix_h([0.5, 0, 0]), '0.6 0 0.8'),
    uh.joint('j3', 'revolute', 'l1', 'l3', uh.rpy_to_matrix_h([0, 0.4, 0]), '0 1 1',
             '<mimic joint="j2" multiplier="-2.0" offset="0.1"/>'),
    uh.joint('j4', 'continuous', 'l3', 'l4', uh.rpy_to_matrix_h([0, 0, 0.7]), '1 1 0'),
    '</robot>'])


@pytest.mark.parametrize('followed', [None, ['j1', 'j4']])
def test_continuous_prismatic_and_mimic_joints_match_pinocchios_mimic_model(followed):
    robot = config.read_robot_model({'model.source': 'urdf', 'model.sensor_link': 'ft_sensor',
                                     'model.urdf_file': '', 'joint_names': followed},
                                    robot_description=MIMIC_URDF)
    # Default: depth-first, the mimic left out. Else j2 is held at 0, its mimic j3 at 0.1.
    assert robot.joint_names == tuple(followed or ('j1', 'j2', 'j4'))
    n = robot.n
    dynamics = RobotDynamics(robot)
    model, data = _reference_model(MIMIC_URDF)
    rng = np.random.default_rng(8)
    for q, dq, ddq in rng.uniform(-2.0, 2.0, (20, 3, n)):
        expected = _reference_wrench(model, data, dict(zip(robot.joint_names, q)),
                                     dict(zip(robot.joint_names, dq)),
                                     dict(zip(robot.joint_names, ddq)))
        np.testing.assert_allclose(dynamics.sensor_wrench(q, dq, ddq), expected,
                                   rtol=0, atol=1e-9)
        # B is the load's derivative in q̈ (the mimic joint's q̈ follows its leader's).
        step = np.zeros(n)
        step[1] = 1.0
        np.testing.assert_allclose(
            dynamics.sensor_wrench(q, dq, ddq + step) - dynamics.sensor_wrench(q, dq, ddq),
            dynamics.acceleration_map(q)[:, 1], rtol=0, atol=1e-9)


def test_prismatic_joint_static_load_by_hand():
    xml = '\n'.join(['<robot name="slide">', '<link name="ft_sensor"/>',
                     _link('carriage', 3.0, [0.1, 0.0, 0.2]),
                     uh.joint('slide', 'prismatic', 'ft_sensor', 'carriage',
                              uh.translation(0.0, 0.0, 0.5), '1 0 0'), '</robot>'])
    dynamics = RobotDynamics(config.read_robot_model(
        {'model.source': 'urdf', 'model.sensor_link': 'ft_sensor'}, robot_description=xml))
    for x in (-0.3, 0.0, 0.4):
        weight = np.array([0.0, 0.0, -3.0 * uh.G])
        com = np.array([x + 0.1, 0.0, 0.7])
        np.testing.assert_allclose(dynamics.sensor_wrench(np.array([x]), np.zeros(1),
                                                          np.zeros(1)),
                                   np.concatenate((weight, np.cross(com, weight))), atol=1e-9)
    # Accelerating the carriage along x: the sensor feels -m a (and its moment).
    load = dynamics.sensor_wrench(np.zeros(1), np.zeros(1), np.array([2.0])) \
        - dynamics.sensor_wrench(np.zeros(1), np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(load, np.concatenate((
        [-6.0, 0.0, 0.0], np.cross([0.1, 0.0, 0.7], [-6.0, 0.0, 0.0]))), atol=1e-9)


def test_collision_primitives_give_radii_and_skeletons():
    box = ('<collision><origin xyz="0 0 -0.2"/><geometry><box size="0.1 0.3 0.2"/></geometry>'
           '</collision>')
    cylinder = ('<collision><origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/><geometry>'
                '<cylinder radius="0.05" length="0.4"/></geometry></collision>'
                '<collision><origin xyz="0.4 0 0"/><geometry><sphere radius="0.07"/>'
                '</geometry></collision>')
    mesh = '<collision><geometry><mesh filename="x.stl"/></geometry></collision>'
    xml = '\n'.join(['<robot name="shapes">', '<link name="ft_sensor"/>',
                     _link('base', 1.0, [0, 0, 0.05], box),
                     _link('l1', 2.0, [0.2, 0, 0], cylinder),
                     _link('l2', 1.0, [0.1, 0, 0], mesh),
                     uh.joint('fix', 'fixed', 'ft_sensor', 'base', uh.translation(0, 0, 0.3)),
                     uh.joint('j1', 'revolute', 'base', 'l1', np.eye(4)),
                     uh.joint('j2', 'revolute', 'l1', 'l2', uh.translation(0.5, 0, 0)),
                     '</robot>'])
    robot = config.read_robot_model({'model.source': 'urdf', 'model.sensor_link': 'ft_sensor'},
                                    robot_description=xml)
    # Base: the box's middle side / 2; link 1: the larger of cylinder and sphere; the mesh:
    # ignored (0, the point nearest the skeleton).
    np.testing.assert_allclose(robot.radii, [0.1, 0.07, 0.0])
    # Link 1 runs from its joint along the cylinder's axis (x) to the next joint.
    skeleton = robot.skeletons[1]
    assert np.allclose(skeleton[:, 1:], 0.0, atol=1e-12)
    assert skeleton[0, 0] == pytest.approx(0.0) and skeleton[-1, 0] == pytest.approx(0.5)
    # The base runs from the sensor through the box's long axis (y) to joint 1's origin.
    base = robot.skeletons[0]
    assert base[:, 1].min() == pytest.approx(-0.15) and base[:, 1].max() == pytest.approx(0.15)
    given = config.read_robot_model({'model.source': 'urdf', 'model.sensor_link': 'ft_sensor',
                                     'skeleton.radius': [0.2, 0.2, 0.2]},
                                    robot_description=xml)
    np.testing.assert_allclose(given.radii, [0.2, 0.2, 0.2])


def test_panda_config_loads_and_its_payload_frame_is_the_tool_centre_point():
    params = load_params_file(PANDA)
    robot = config.read_robot_model(params)
    assert robot.joint_names == tuple(ARM)
    assert robot.total_mass == pytest.approx(17.451901, abs=1e-6)  # the URDF's masses
    dynamics = RobotDynamics(robot)
    load = dynamics.sensor_wrench(np.zeros(7), np.zeros(7), np.zeros(7))
    assert load[2] == pytest.approx(-robot.total_mass * uh.G)
    # 1 kg at the tool centre point, 0.107 m + 0.1034 m along link 7's z axis.
    params.update({'payload.mass': 1.0})
    dynamics.set_payload(config.read_payload(params, robot))
    np.testing.assert_allclose(dynamics.payload.com, [0.0, 0.0, 0.2104], atol=1e-12)
    q = np.array([0.0, 0.0, 0.0, -math.pi / 2, 0.0, math.pi / 2, 0.0])
    rest = np.zeros(7)
    extra = dynamics.sensor_wrench(q, rest, rest) - RobotDynamics(robot).sensor_wrench(
        q, rest, rest)
    # Pinocchio's own frame placement of panda_hand_tcp gives the point the weight acts at.
    model = pin.buildModelFromXML(PANDA_URDF.read_text())
    data = model.createData()
    q_full = np.zeros(model.nq)
    q_full[:7] = q
    pin.framesForwardKinematics(model, data, q_full)
    tcp = data.oMf[model.getFrameId('panda_hand_tcp')].translation
    weight = np.array([0.0, 0.0, -uh.G])
    np.testing.assert_allclose(extra, np.concatenate((weight, np.cross(tcp, weight))),
                               atol=1e-9)


def _free_motion_residual(dynamics, cell):
    """RMS per axis of the compensated wrench over the cell's run, and whether it flagged."""
    pipeline = Pipeline(dynamics, PipelineConfig())
    compensated, flags = [], []
    for event in cell.run(t_end=4.0, t_start=0.001):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            assert pipeline.add_joint_state(stamp, names, q, dq) is None
        else:
            result = pipeline.process(event[1], event[2])
            if event[1] > 0.2:
                compensated.append(result.compensated)
                flags.append(result.collision)
    return np.sqrt(np.mean(np.array(compensated) ** 2, axis=0)), any(flags)


def test_panda_free_motion_compensates_to_noise_in_the_simulated_cell():
    dynamics = RobotDynamics(config.read_robot_model(load_params_file(PANDA)))
    cycle = MotionCycle(targets=(0.5, -0.4, 0.3, -0.6, 0.4, 0.5, -0.5),
                        accelerations=(0.1, 0.1, 0.1, 0.1, 0.15, 0.15, 0.15), blend=1.5,
                        hold=0.2)
    # Exact encoders: what is left is the sensor's noise, if the URDF model is right.
    noise = CellConfig(seed=3, position_noise=0.0, velocity_noise=0.0)
    rms, flagged = _free_motion_residual(dynamics, SimulatedCell(dynamics, cycle, config=noise))
    assert not flagged
    assert np.all(rms[:3] < 1.2 * noise.force_noise), rms
    # The moments keep a few mN m of the causal q̈ estimate's lag (a 17 kg arm turning).
    assert np.all(rms[3:] < 2.5 * noise.moment_noise), rms
    # A model that is wrong by a 0.2 kg tool the cell carries is far from noise.
    tool = RigidBody(0.2, np.array([0.0, 0.0, 0.1]), np.zeros((3, 3)))
    rms, _ = _free_motion_residual(dynamics, SimulatedCell(dynamics, cycle, config=noise,
                                                           payloads=[(0.0, tool)]))
    assert np.max(rms[:3]) > 10.0 * noise.force_noise, rms


def test_example_robot_data_ur5_with_a_sensor_link_added():
    """A manufacturer's URDF as installed, the sensor link added as doc/urdf.md says."""
    xml = uh.with_sensor_link(uh.example_robot_data('ur_description/urdf/ur5_robot.urdf')
                              .read_text(), 'base_link')
    robot = config.read_robot_model({'model.source': 'urdf', 'model.sensor_link': 'ft_sensor'},
                                    robot_description=xml)
    assert robot.joint_names == ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                                 'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')
    # Everything of the UR5 loads the sensor: its masses, read from the XML here.
    masses = [float(mass.get('value')) for mass in
              ElementTree.fromstring(xml).iter('mass')]
    assert robot.total_mass == pytest.approx(sum(masses), abs=1e-9)
    # At rest the load is the weight at the centre of mass, which Pinocchio's own model of
    # the whole URDF gives (its root is world, where the sensor is: 0.02 m under base_link).
    dynamics = RobotDynamics(robot)
    model = pin.buildModelFromXML(xml)
    data = model.createData()
    rng = np.random.default_rng(6)
    weight = np.array([0.0, 0.0, -sum(masses) * uh.G])
    for q in rng.uniform(-math.pi, math.pi, (5, 6)):
        pin.forwardKinematics(model, data, q)
        # Every body's centre of mass, the universe's (base_link, fixed to world) included.
        com = sum(model.inertias[j].mass * data.oMi[j].act(model.inertias[j].lever)
                  for j in range(model.njoints)) / sum(masses)
        np.testing.assert_allclose(dynamics.sensor_wrench(q, np.zeros(6), np.zeros(6)),
                                   np.concatenate((weight, np.cross(com, weight))), atol=1e-9)


BAD_URDF = [
    ('missing file', {'model.urdf_file': '/nonexistent/robot.urdf'}, None, 'model.urdf_file'),
    ('unparsable XML', {}, '<robot name="x"><link name="ft_sensor">', 'model.urdf_file'),
    ('not a URDF', {}, '<html/>', 'model.urdf_file'),
    ('sensor link absent', {'model.sensor_link': 'wrist_sensor'}, MIMIC_URDF,
     'model.sensor_link'),
    ('sensor link moves', {'model.sensor_link': 'l2'}, MIMIC_URDF, 'model.sensor_link'),
    ('sensor link not given', {'model.sensor_link': ''}, MIMIC_URDF, 'model.sensor_link'),
    ('unknown joint name', {'joint_names': ['j1', 'elbow']}, MIMIC_URDF, 'joint_names'),
    ('mimic joint named', {'joint_names': ['j1', 'j3']}, MIMIC_URDF, 'joint_names'),
    ('no inertials', {}, '<robot name="x"><link name="ft_sensor"/><link name="a"/>'
     + uh.joint('j', 'continuous', 'ft_sensor', 'a', np.eye(4)) + '</robot>', 'model.urdf_file'),
    ('wrong links.mass length', {'links.mass': [1.0, 2.0]}, MIMIC_URDF, 'links.mass'),
    ('payload frame not on the last link', {'payload.frame': 'l1'}, MIMIC_URDF,
     'payload.frame'),
]


@pytest.mark.parametrize('case, params, xml, name', BAD_URDF, ids=[c[0] for c in BAD_URDF])
def test_bad_urdf_input_names_the_parameter(tmp_path, case, params, xml, name):
    given = {'model.source': 'urdf', 'model.sensor_link': 'ft_sensor'}
    if xml is not None:
        path = tmp_path / 'robot.urdf'
        path.write_text(xml)
        given['model.urdf_file'] = str(path)
    given.update(params)
    with pytest.raises(ParameterError) as raised:
        config.read_robot_model(given)
    assert raised.value.name == name, str(raised.value)


def test_bad_urdf_from_the_topic_names_model_urdf_file():
    with pytest.raises(ParameterError) as raised:
        config.read_robot_model({'model.source': 'urdf', 'model.sensor_link': 'ft_sensor'},
                                robot_description='<robot name="x"><link name="ft_sensor">')
    assert raised.value.name == 'model.urdf_file'
    assert 'robot_description' in str(raised.value) and 'XML' in str(raised.value)


def test_payload_frame_is_refused_with_dh(paper_params):
    paper_params['payload.frame'] = 'tool0'
    with pytest.raises(ParameterError) as raised:
        config.read_robot_model(paper_params)
    assert raised.value.name == 'payload.frame'
