"""
Identification from recorded bags: links, payload and bias of the simulated cell's robots.

Bags are written with rosbags from the simulated cell (its truth: the shipped robot, a
sensor bias, noise), the prior is the robot perturbed ±20 %; the oracles are the truth
itself (the identified model's residual on held-out motion, at the true states, against the
cell's noise), the structure of the robot (which parameters no motion can determine) and
the payload the cell carried.
"""

import dataclasses
import os
import subprocess
import sys

from collision_detector import identification as ident
from collision_detector.bag import write_bag
from collision_detector.config import read_description, read_params_file
from collision_detector.excitation import random_trajectory, symmetric_limits
from collision_detector.model.description import RigidBody
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import dump_params_file
from collision_detector.sim.cell import CellConfig, Push, SimulatedCell
from collision_detector.sim.model_error import perturbed_params
from collision_detector.sim.trajectory import MotionCycle
from collision_detector.tools import identify
import numpy as np
import pinocchio as pin
import pytest

BIAS = (0.3, -0.2, 1.5, 0.02, -0.03, 0.01)
CELL = CellConfig(bias=BIAS)
NOISE = np.repeat([CELL.force_noise, CELL.moment_noise], 3)
EPOCH = 1000.0  # s added to the cell's stamps (a real clock's; stamp 0 is invalid)
SIX_DOF_CYCLE = MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                            accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2))


def _dynamics(params, payload=None) -> RobotDynamics:
    dynamics = RobotDynamics(read_description(params))
    if payload is not None:
        dynamics.set_payload(payload)
    return dynamics


def record(path, params, duration, storage='mcap', payload=None, pushes=(), seed=0,
           config=CELL):
    """Write a bag of the cell running a random excitation; return the cell."""
    dynamics = _dynamics(params, payload)
    motion = random_trajectory(symmetric_limits(dynamics.n, 2.0, 1.5, 3.0),
                               duration=duration, seed=seed)
    cell = SimulatedCell(dynamics, motion, pushes, dataclasses.replace(config, seed=seed))
    write_bag(path, cell.run(duration), storage, time_offset=EPOCH)
    return cell


def write_params(path, flat):
    path.write_text(dump_params_file(flat), encoding='utf-8')
    return path


def held_out_rms(truth: RobotDynamics, model: RobotDynamics, bias, cycle, seconds=20.0):
    """RMS per axis of measured - model - bias on seed-like motion, at the true states."""
    cell = SimulatedCell(truth, cycle, config=dataclasses.replace(CELL, seed=99))
    s = cell.samples(0.0, seconds)
    predicted = np.array([model.sensor_wrench(*state) for state in zip(s.q, s.dq, s.ddq)])
    return np.sqrt(np.mean((s.wrenches - predicted - bias) ** 2, axis=0))


def test_regressor_is_the_dynamics_load(paper_params, six_dof_params):
    """Y θ + constant load equals the dynamics' RNEA prediction, payload and sensor pose too."""
    from conftest import REPO_ROOT
    from collision_detector import config
    urdf = RobotDynamics(config.read_robot_model(read_params_file(
        REPO_ROOT / 'config' / 'panda_urdf.yaml')))
    regressor = ident.SensorRegressor(urdf)
    q, dq, ddq = np.random.default_rng(5).normal(0.0, 1.0, (3, 10, urdf.n))
    np.testing.assert_allclose(
        regressor.matrix(q, dq, ddq) @ regressor.parameters() + regressor.constant_load(),
        [urdf.sensor_wrench(*s) for s in zip(q, dq, ddq)], atol=1e-9)
    rng = np.random.default_rng(4)
    payload = RigidBody(1.7, np.array([0.02, -0.01, 0.05]), np.diag([0.004, 0.003, 0.002]))
    for params in (paper_params, six_dof_params):
        dynamics = _dynamics(params, payload)
        regressor = ident.SensorRegressor(dynamics)
        q, dq, ddq = rng.normal(0.0, 1.0, (3, 20, dynamics.n))
        predicted = regressor.matrix(q, dq, ddq) @ regressor.parameters() \
            + regressor.constant_load()
        expected = np.array([dynamics.sensor_wrench(*s) for s in zip(q, dq, ddq)])
        np.testing.assert_allclose(predicted, expected, atol=1e-10)
        # The constant load is the base part's weight, [m g, c x m g] moved to the sensor.
        base = dynamics.description.base
        weight = base.mass * np.asarray(dynamics.description.gravity)
        sensor_M_base = pin.SE3(dynamics.description.base_M_sensor).inverse()
        np.testing.assert_allclose(
            regressor.constant_load(),
            sensor_M_base.act(pin.Force(weight, np.cross(base.com, weight))).vector,
            atol=1e-12)


def test_offline_states_are_the_true_states(paper_params):
    """Centred differentiation of noisy encoders gives q̇, q̈ close to the closed form."""
    dynamics = _dynamics(paper_params)
    motion = random_trajectory(symmetric_limits(3, 2.0, 1.5, 3.0), duration=20.0, seed=2)
    s = SimulatedCell(dynamics, motion, config=CELL).samples(0.0, 20.0)
    m = ident.offline_states(s.joint_stamps, s.joint_positions, s.wrench_stamps, s.wrenches)
    q, dq, ddq = motion.state(m.stamps)
    assert np.sqrt(np.mean((m.q - q) ** 2)) < 1e-5
    assert np.sqrt(np.mean((m.dq - dq) ** 2)) < 1e-4
    assert np.sqrt(np.mean((m.ddq - ddq) ** 2)) < 2e-3
    assert m.duration > 17.0  # only the filter's edges are dropped


@pytest.fixture(scope='module')
def paper_case(tmp_path_factory):
    """Record the paper robot, 60 s of excitation with a brief 40 N contact; a ±20 % prior."""
    from collision_detector.model.validation import load_params_file
    from conftest import REPO_ROOT
    params = load_params_file(REPO_ROOT / 'config' / 'paper_robot.yaml')
    root = tmp_path_factory.mktemp('paper')
    contact = Push(link=3, point=np.array([0.15, 0.0, 0.04]), direction=np.array([1.0, 0.5, 0.2]),
                   onset=31.0, magnitude=40.0, duration=0.3)
    record(root / 'bag', params, 60.0, 'mcap', pushes=[contact], seed=1)
    prior = write_params(root / 'prior.yaml', perturbed_params(params, 0.2, seed=1))
    return params, root, prior


def test_identify_paper_robot(paper_case, capsys):
    """±20 % prior, bias, noise and a contact: residual back to the noise, file complete."""
    params, root, prior = paper_case
    out = root / 'out.yaml'
    assert identify.main([str(root / 'bag'), '--params', str(prior), '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'condition number' in printed and 'stayed at the prior' in printed
    identified = read_params_file(out)
    for name in ('dh.a', 'detection.force_threshold', 'base.mass', 'joint_names'):
        assert identified[name] == read_params_file(prior)[name]
    truth, model = _dynamics(params), _dynamics(identified)
    before = held_out_rms(truth, _dynamics(read_params_file(prior)), np.zeros(6), MotionCycle())
    after = held_out_rms(truth, model, np.array(identified['sensor.bias']), MotionCycle())
    assert np.all(before > 3.0 * NOISE)   # the prior is far off
    assert np.all(after < 1.1 * NOISE), after


def test_unidentifiable_parameters_stay_at_the_prior(paper_case):
    """
    Keep what no motion can see at the prior.

    Joint 1 is vertical through the sensor, joint 2's origin on its axis: no motion sees
    link 1's mass, m c_z, I_xx, I_xy, I_yy, nor link 2's mass.

    (Up to what physical consistency needs: this robot's link 1 is nearly a rod along
    joint 1, I_xx close to I_yy + I_zz about its joint origin; the data's I_zz with the
    prior's I_xx, I_yy may break that triangle inequality, and the fit repairs it by the
    smallest move of the unseen parameters, reported as a projection.)
    """
    _, root, prior_path = paper_case
    from collision_detector.bag import read_bag
    prior = _dynamics(read_params_file(prior_path))
    recording = read_bag(root / 'bag')
    motion = ident.offline_states(*recording.joint_arrays(prior.description.joint_names),
                                  *recording.wrench_arrays())
    fit, links = ident.identify_links(prior, motion, np.zeros(6))
    labels = ident.parameter_labels(['link 1', 'link 2', 'link 3'])
    stayed, _ = ident.at_prior(fit, labels)
    structural = ('link 1 mass', 'link 1 m c_z', 'link 1 I_xx', 'link 1 I_xy', 'link 1 I_yy',
                  'link 2 mass')
    assert set(structural) <= set(stayed)
    scales = ident._scales(fit.prior, 1e-6)
    for label in structural:
        j = labels.index(label)
        moved = abs(fit.parameters[j] - fit.prior[j]) / scales[j]
        assert moved < (0.05 if fit.physical_projection else 1e-9), label
    # ... and everything else of this motion is determined: 19 of 30 directions.
    assert fit.identified == 19
    # The links written are physically consistent (the node takes them).
    for link in links:
        assert link.mass > 0.0
        a, b, c = np.linalg.eigvalsh(link.inertia)
        assert a > 0.0 and a + b >= c


def test_identify_six_dof_arm(six_dof_params, tmp_path):
    """The 6-DOF arm (standard D-H, a turned and offset sensor), sqlite3 storage."""
    record(tmp_path / 'bag', six_dof_params, 90.0, 'sqlite3', seed=2)
    prior = write_params(tmp_path / 'prior.yaml', perturbed_params(six_dof_params, 0.2, 2))
    out = tmp_path / 'out.yaml'
    assert identify.main([str(tmp_path / 'bag'), '--params', str(prior), '--out', str(out)]) == 0
    identified = read_params_file(out)
    truth = _dynamics(six_dof_params)
    after = held_out_rms(truth, _dynamics(identified), np.array(identified['sensor.bias']),
                         SIX_DOF_CYCLE)
    assert np.all(after < 1.1 * NOISE), after


def test_payload_only_recovers_a_tool(paper_params, tmp_path, capsys):
    """A 2.2 kg tool on the last link and a sensor bias; the robot's own model held fixed."""
    tool = RigidBody(2.2, np.array([0.06, 0.02, -0.03]), np.diag([0.006, 0.005, 0.004]))
    record(tmp_path / 'bag', paper_params, 40.0, 'mcap', payload=tool, seed=3)
    prior = write_params(tmp_path / 'prior.yaml', paper_params)
    out = tmp_path / 'out.yaml'
    assert identify.main([str(tmp_path / 'bag'), '--params', str(prior), '--out', str(out),
                          '--payload-only']) == 0
    assert 'payload' in capsys.readouterr().out
    identified = read_params_file(out)
    assert identified['links.mass'] == paper_params['links.mass']
    assert identified['payload.mass'] == pytest.approx(2.2, rel=0.01)
    np.testing.assert_allclose(identified['payload.com'], tool.com, atol=0.003)
    # Links and base exact: the constant is the sensor's own offset and the tool's weight
    # (whose split the tool's motion determines less well than their sum).
    error = np.array(identified['sensor.bias']) - BIAS
    error[2] -= 9.80665 * (identified['payload.mass'] - 2.2)
    assert np.all(np.abs(error) < [0.02] * 3 + [0.002] * 3), error
    truth = _dynamics(paper_params, tool)
    model = _dynamics(identified)
    after = held_out_rms(truth, model, np.array(identified['sensor.bias']), MotionCycle())
    assert np.all(after < 1.1 * NOISE), after


@pytest.fixture(scope='module')
def short_bags(tmp_path_factory):
    """Record a usable 12 s bag in both storages, a 3 s one, and the paper robot's params file."""
    from collision_detector.model.validation import load_params_file
    from conftest import REPO_ROOT
    params = load_params_file(REPO_ROOT / 'config' / 'paper_robot.yaml')
    root = tmp_path_factory.mktemp('bad')
    record(root / 'mcap', params, 12.0, 'mcap')
    record(root / 'sqlite3', params, 12.0, 'sqlite3')
    record(root / 'short', params, 3.0, 'mcap')
    return params, root


def _run_tool(args):
    """Run identify as a user does (a process): status, stdout, stderr."""
    done = subprocess.run([sys.executable, '-m', 'collision_detector.tools.identify', *args],
                          capture_output=True, text=True, timeout=120)
    return done.returncode, done.stdout, done.stderr


def _cut(source, target, storage):
    """Copy a bag and cut its data file in half, as a crash leaves it."""
    import shutil
    shutil.copytree(source, target)
    data = next(p for p in target.iterdir() if p.suffix in ('.mcap', '.db3'))
    size = data.stat().st_size
    with open(data, 'r+b') as stream:
        stream.truncate(size // 2)
    return data


@pytest.mark.parametrize('case', ['missing topic', 'too little data', 'joint names',
                                  'refused params', 'cut mcap', 'cut sqlite3',
                                  'cut, metadata kept', 'no bag'])
def test_bad_input_is_one_line_and_nothing_written(short_bags, tmp_path, case):
    params, root = short_bags
    bag = root / 'mcap'
    good = write_params(tmp_path / 'in.yaml', params)
    extra = []
    if case == 'missing topic':
        extra = ['--wrench-topic', '/ft_sensor/wrench']
        expect = '/ft_sensor/wrench'
    elif case == 'too little data':
        bag, expect = root / 'short', 'too little data'
    elif case == 'joint names':
        good = write_params(tmp_path / 'in.yaml',
                            dict(params, joint_names=['j1', 'j2', 'joint3']))
        expect = "['j1', 'j2']"
    elif case == 'refused params':
        refused = dict(params, **{'links.mass': [1.0, -2.0, 3.0]})
        good = write_params(tmp_path / 'in.yaml', refused)
        expect = 'links.mass'
    elif case in ('cut mcap', 'cut sqlite3'):
        storage = case.split()[1]
        bag = tmp_path / 'cut'
        _cut(root / storage, bag, storage)
        (bag / 'metadata.yaml').unlink()
        expect = 'metadata.yaml'
    elif case == 'cut, metadata kept':
        bag = tmp_path / 'cut'
        _cut(root / 'mcap', bag, 'mcap')
        expect = 'cannot be read'
    else:
        bag, expect = tmp_path / 'nothing', 'no such bag'
    out = tmp_path / 'out.yaml'
    out.write_text('previous\n', encoding='utf-8')
    status, stdout, stderr = _run_tool([str(bag), '--params', str(good), '--out', str(out),
                                        *extra])
    assert status == 1
    assert 'Traceback' not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert expect in stderr, stderr
    assert out.read_text(encoding='utf-8') == 'previous\n'
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith('.out')) == []


def test_both_storages_read_alike(short_bags):
    """The mcap and sqlite3 bags of one run hold the same messages in the same order."""
    from collision_detector.bag import read_bag
    _, root = short_bags
    a, b = read_bag(root / 'mcap'), read_bag(root / 'sqlite3')
    assert len(a.messages) == len(b.messages) > 15000
    for x, y in zip(a.messages[::97], b.messages[::97]):
        assert type(x) is type(y)
        assert x.stamp == y.stamp
    stamps, wrenches = a.wrench_arrays()
    assert stamps[0] > EPOCH and wrenches.shape == (stamps.size, 6)


ONE_THREAD_PROBE = """
import numpy as np
from threadpoolctl import threadpool_info
from collision_detector.identification import one_blas_thread
one_blas_thread()
assert np.allclose(np.ones((300, 300)) @ np.ones((300, 300)), 300.0)  # still right
for pool in threadpool_info():
    if pool['user_api'] == 'blas':
        print(pool['internal_api'], pool['num_threads'])
"""


def test_offline_tools_run_blas_on_one_thread():
    """Every BLAS the process loaded (numpy's, scipy's) reports one thread afterwards."""
    probe = subprocess.run([sys.executable, '-c', ONE_THREAD_PROBE], capture_output=True,
                           text=True, check=True,
                           env=dict(os.environ, OPENBLAS_NUM_THREADS='2'))
    pools = [line.split() for line in probe.stdout.splitlines()]
    assert pools, 'no BLAS found in the process'
    assert [int(threads) for _, threads in pools] == [1] * len(pools)
