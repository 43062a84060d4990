"""Tests of collision_detector.model: parameter validation and the robot description."""

import math
import warnings

from collision_detector.model.description import description_from_params
from collision_detector.model.geometry import rpy_matrix
from collision_detector.model.validation import load_params_file
from collision_detector.model.validation import ParameterError
from collision_detector.model.validation import PhysicsWarning
import numpy as np
import pytest


def _error(params):
    with pytest.raises(ParameterError) as info:
        description_from_params(params)
    return info.value


def _assert_names(params, name):
    error = _error(params)
    assert error.name == name
    assert repr(name) in str(error)


# (parameter, values per joint or fixed length): every array of the contract.
PER_JOINT = {'dh.a': 1, 'dh.alpha': 1, 'dh.d': 1, 'dh.theta_offset': 1, 'links.mass': 1,
             'links.com': 3, 'links.inertia': 6}
FIXED = {'base.com': 3, 'gravity': 3, 'sensor.position': 3, 'sensor.rpy': 3,
         'skeleton.tip': 3}
ARRAYS = sorted(PER_JOINT) + sorted(FIXED)
REQUIRED_ARRAYS = ('dh.a', 'dh.alpha', 'dh.d', 'links.mass', 'links.com', 'links.inertia')


def _valid(params):
    """Fill in the optional arrays so every one of them can be broken."""
    params = dict(params)
    params.setdefault('skeleton.tip', [0.2, 0.0, 0.0])
    return params


@pytest.mark.parametrize('name', ARRAYS)
@pytest.mark.parametrize('change', ('short', 'long', 'empty'))
def test_wrong_length_names_the_array(paper_params, name, change):
    params = _valid(paper_params)
    length = PER_JOINT.get(name, 0) * 3 or FIXED[name]
    assert len(params[name]) == length
    value = {'short': list(params[name])[:-1], 'long': list(params[name]) + [0.0],
             'empty': []}[change]
    params[name] = value
    if name not in REQUIRED_ARRAYS and change == 'empty':
        # An optional array given empty means "use the default": a ROS params file's []
        # arrives as "not set" (ROS cannot leave an array undeclared).
        description_from_params(params)
        return
    _assert_names(params, name)


@pytest.mark.parametrize('bad', (math.nan, math.inf, -math.inf))
@pytest.mark.parametrize('name', ARRAYS)
def test_non_finite_names_the_array(paper_params, name, bad):
    params = _valid(paper_params)
    value = list(params[name])
    value[-1] = bad
    params[name] = value
    _assert_names(params, name)


@pytest.mark.parametrize('name', ARRAYS)
@pytest.mark.parametrize('bad', ('1.0', True, False, None, [1.0]))
def test_non_number_element_names_the_array(paper_params, name, bad):
    params = _valid(paper_params)
    value = list(params[name])
    value[0] = bad
    params[name] = value
    _assert_names(params, name)


@pytest.mark.parametrize('name', ARRAYS)
@pytest.mark.parametrize('bad', ('0.0, 0.0, 0.0', True, 1.0))
def test_non_list_names_the_array(paper_params, name, bad):
    params = _valid(paper_params)
    params[name] = bad
    _assert_names(params, name)


@pytest.mark.parametrize('name', ('dh.a', 'dh.alpha', 'dh.d', 'links.mass', 'links.com',
                                  'links.inertia'))
def test_missing_required_array_names_it(paper_params, name):
    del paper_params[name]
    _assert_names(paper_params, name)


@pytest.mark.parametrize('mass', (0.0, -1.0, -1e-12))
def test_non_positive_link_mass(paper_params, mass):
    paper_params['links.mass'] = [1.686, mass, 3.201]
    error = _error(paper_params)
    assert error.name == 'links.mass'
    assert 'link 2' in str(error)


@pytest.mark.parametrize('bad', (-0.1, math.nan, math.inf, '1.598', True, [1.598]))
def test_bad_base_mass(paper_params, bad):
    paper_params['base.mass'] = bad
    _assert_names(paper_params, 'base.mass')


def test_massless_base_part_is_accepted(paper_params):
    paper_params['base.mass'] = 0.0
    assert description_from_params(paper_params).total_mass == pytest.approx(7.376)


@pytest.mark.parametrize('values', (
    [1e-3, 0.0, 0.0, 1e-3, 0.0, -1e-3],     # negative moment
    [1e-3, 0.0, 0.0, 1e-3, 0.0, 0.0],       # zero moment: not positive definite
    [1e-3, 2e-3, 0.0, 1e-3, 0.0, 1e-3],     # positive diagonal, indefinite tensor
))
def test_indefinite_inertia_names_the_link(paper_params, values):
    inertia = list(paper_params['links.inertia'])
    inertia[6:12] = values
    paper_params['links.inertia'] = inertia
    error = _error(paper_params)
    # The name is the params-file name, qualified by the link.
    assert error.name.split(' ')[0] == 'links.inertia'
    assert 'link 2' in str(error)


def test_triangle_inequality_violation_warns_but_is_accepted(paper_params):
    inertia = list(paper_params['links.inertia'])
    inertia[12:18] = [1e-3, 0.0, 0.0, 1e-3, 0.0, 3e-3]  # 1 + 1 < 3
    paper_params['links.inertia'] = inertia
    with pytest.warns(PhysicsWarning, match='link 3'):
        description = description_from_params(paper_params)
    np.testing.assert_array_equal(description.links[2].inertia, np.diag([1e-3, 1e-3, 3e-3]))


def test_rod_on_the_triangle_limit_does_not_warn(paper_params):
    inertia = list(paper_params['links.inertia'])
    inertia[12:18] = [1e-9, 0.0, 0.0, 1e-3, 0.0, 1e-3]  # slender rod: a + b ~ c
    paper_params['links.inertia'] = inertia
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        description_from_params(paper_params)


@pytest.mark.parametrize('convention', ('craig', 'Modified', '', 'dh', 1, None))
def test_unknown_convention(paper_params, convention):
    paper_params['dh.convention'] = convention
    _assert_names(paper_params, 'dh.convention')


@pytest.mark.parametrize('names', (
    [], None, 'joint1', ['joint1', 'joint1', 'joint3'], ['joint1', '', 'joint3'],
    ['joint1', 2, 'joint3'], [True, 'joint2', 'joint3'],
))
def test_bad_joint_names(paper_params, names):
    paper_params['joint_names'] = names
    _assert_names(paper_params, 'joint_names')


def test_joint_count_is_taken_from_joint_names(paper_params):
    paper_params['joint_names'] = ['joint1', 'joint2']
    _assert_names(paper_params, 'dh.a')  # the D-H table has 3 rows for 2 joints


def test_paper_config_loads_without_warning(paper_params):
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        description = description_from_params(paper_params)
    assert description.joint_names == ('joint1', 'joint2', 'joint3')
    assert description.dh.convention == 'modified'
    assert description.total_mass == pytest.approx(8.974, abs=1e-12)
    assert description.base.mass == pytest.approx(1.598)
    for link in description.links:
        moments = np.linalg.eigvalsh(link.inertia)
        assert moments[0] > 0.0
        assert moments[0] + moments[1] >= moments[2]
        np.testing.assert_array_equal(link.inertia, link.inertia.T)
    # The seed's I_3 (link 2), off-diagonal entries negated (see the config's comment).
    np.testing.assert_allclose(description.links[1].inertia, 1e-5 * np.array(
        [[402.110, -515.403, 89.144], [-515.403, 700.313, 66.861], [89.144, 66.861, 1077.722]]))
    np.testing.assert_array_equal(description.gravity, [0.0, 0.0, -9.80665])
    np.testing.assert_array_equal(description.base_M_sensor, np.eye(4))


def test_six_dof_config_loads_without_warning(six_dof_params):
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        description = description_from_params(six_dof_params)
    assert description.n == 6
    assert description.joint_names[0] == 'shoulder_pan_joint'
    assert description.joint_names[-1] == 'wrist_3_joint'
    assert description.dh.convention == 'standard'
    assert description.total_mass == pytest.approx(4.0 + 17.7, abs=1e-12)
    rotation = description.base_M_sensor[:3, :3]
    assert not np.allclose(rotation, np.eye(3))
    np.testing.assert_allclose(description.base_M_sensor[:3, 3], [0.01, -0.02, -0.03])


def test_load_params_file_flattens_nested_names(paper_params):
    assert paper_params['dh.convention'] == 'modified'
    assert paper_params['detection.force_threshold'] == [0.4923] * 3
    assert paper_params['fail_safe'] is True
    assert 'dh' not in paper_params


def test_load_params_file_without_ros_parameters(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('node:\n  parameters:\n    joint_names: [a]\n')
    with pytest.raises(ParameterError):
        load_params_file(path)


def test_defaults_of_optional_parameters(paper_params):
    for name in ('dh.theta_offset', 'gravity', 'sensor.position', 'sensor.rpy', 'base.mass',
                 'base.com', 'dh.convention'):
        del paper_params[name]
    description = description_from_params(paper_params)
    assert description.dh.convention == 'modified'
    np.testing.assert_array_equal(description.dh.theta_offset, np.zeros(3))
    np.testing.assert_array_equal(description.gravity, [0.0, 0.0, -9.80665])
    np.testing.assert_array_equal(description.base_M_sensor, np.eye(4))
    assert description.base.mass == 0.0


def test_skeleton_tip_defaults_to_twice_the_last_com(paper_params, six_dof_params):
    paper = description_from_params(paper_params)
    np.testing.assert_allclose(paper.tip, [0.209368, 0.0, 0.0], atol=1e-15)
    six_dof = description_from_params(six_dof_params)
    np.testing.assert_allclose(six_dof.tip, [0.0, 0.0, -0.002318], atol=1e-15)
    paper_params['skeleton.tip'] = []
    np.testing.assert_allclose(description_from_params(paper_params).tip, paper.tip)
    paper_params['skeleton.tip'] = [0.25, 0.0, 0.01]
    np.testing.assert_array_equal(description_from_params(paper_params).tip, [0.25, 0.0, 0.01])


def test_sensor_pose_from_position_and_rpy(paper_params):
    paper_params['sensor.position'] = [0.1, -0.2, 0.3]
    paper_params['sensor.rpy'] = [0.0, 0.0, math.pi / 2]
    pose = description_from_params(paper_params).base_M_sensor
    np.testing.assert_allclose(pose[:3, 3], [0.1, -0.2, 0.3])
    # Yaw 90 deg: the sensor's x axis is the base's y axis, its y axis the base's -x.
    np.testing.assert_allclose(pose[:3, 0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(pose[:3, 1], [-1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_array_equal(pose[3], [0.0, 0.0, 0.0, 1.0])


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_rpy_matrix_is_fixed_axis_x_then_y_then_z():
    rng = np.random.default_rng(4)
    for roll, pitch, yaw in rng.uniform(-math.pi, math.pi, (50, 3)):
        matrix = rpy_matrix((roll, pitch, yaw))
        np.testing.assert_allclose(matrix, _rz(yaw) @ _ry(pitch) @ _rx(roll), atol=1e-15)
        np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(rpy_matrix((0.3, 0.0, 0.0)), _rx(0.3), atol=1e-15)
    np.testing.assert_allclose(rpy_matrix((0.0, 0.3, 0.0)), _ry(0.3), atol=1e-15)
    np.testing.assert_allclose(rpy_matrix((0.0, 0.0, 0.3)), _rz(0.3), atol=1e-15)
    # Roll first about fixed x, then pitch about fixed y: not the other order.
    assert not np.allclose(rpy_matrix((0.3, 0.4, 0.0)), _rx(0.3) @ _ry(0.4))


@pytest.mark.parametrize('radii, fragment', [([0.04] * 3, '4 values'),
                                             ([0.04, -0.01, 0.04, 0.04], '>= 0')])
def test_skeleton_radius_is_validated(paper_params, radii, fragment):
    with pytest.raises(ParameterError) as error:
        description_from_params(dict(paper_params, **{'skeleton.radius': radii}))
    assert error.value.name == 'skeleton.radius'
    assert fragment in str(error.value)


def test_skeleton_radius_defaults_to_zero(paper_params):
    params = {k: v for k, v in paper_params.items() if k != 'skeleton.radius'}
    description = description_from_params(params)
    np.testing.assert_array_equal(description.radii, np.zeros(4))
