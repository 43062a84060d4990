"""
Payloads at run time: taken from the next sample, no alarm from the switch, both sources.

The simulated cell carries a payload from a stamp on (its truth is independent of the
detector's setting); the detector is told at that moment, as a node is when a driver sets
``payload.*``. References: the payload's static load worked by hand, and the detector that
is not told (it must alarm: the test can fail).
"""

import math
from pathlib import Path

from collision_detector import config
from collision_detector.model.description import description_from_params, RigidBody
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file, ParameterError
from collision_detector.pipeline import Pipeline, PipelineConfig
from collision_detector.sim.cell import CellConfig, Push, SimulatedCell
from collision_detector.sim.trajectory import MotionCycle
import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
G = 9.80665
TOOL = RigidBody(2.0, np.array([0.02, -0.01, 0.08]), np.diag([4e-3, 5e-3, 3e-3]))
JOINT_PERIOD = 1.0 / CellConfig().joint_state_rate


def _robot(name):
    params = load_params_file(REPO_ROOT / 'config' / f'{name}.yaml')
    if name == 'panda_urdf':
        return RobotDynamics(config.read_robot_model(params))
    return RobotDynamics(description_from_params(params))


def _cycle(n):
    targets = tuple(0.6 * (-1) ** i for i in range(n))
    return MotionCycle(targets=targets, accelerations=(0.3,) * n, blend=0.3, hold=0.3)


def _run(dynamics, cell, switch=None, tell=True, t_end=2.5):
    """Feed the cell to a pipeline; at ``switch`` (s) set the payload. Return the results."""
    pipeline = Pipeline(dynamics, PipelineConfig())
    told = False
    results = []
    for event in cell.run(t_end=t_end, t_start=0.001):
        if switch is not None and not told and event[1] > switch:
            if tell:
                pipeline.set_payload(TOOL)
            told = True
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, dq)
        else:
            results.append(pipeline.process(event[1], event[2]))
    return pipeline, results


@pytest.mark.parametrize('name', ['paper_robot', 'six_dof_arm', 'panda_urdf'])
def test_payload_set_while_moving_raises_no_alarm_and_compensates_it(name):
    dynamics = _robot(name)
    cycle = _cycle(dynamics.n)
    switch = 1.2003  # s, mid-move, between samples of both streams
    cell = SimulatedCell(dynamics, cycle, config=CellConfig(seed=5), payloads=[(switch, TOOL)])
    _, results = _run(dynamics, cell, switch)
    after = [r for r in results if r.stamp > switch]
    assert not any(r.collision for r in results[100:])
    assert all(r.fault is None for r in after)
    # From the first sample after the switch the tool's load is compensated: what is left
    # is what the same motion leaves without any tool (q̈ estimation, noise).
    unloaded = SimulatedCell(dynamics, cycle, config=CellConfig(seed=5))
    _, reference = _run(dynamics, unloaded)
    for first in (0, 200):  # the first 0.2 s after the switch, and everything after it
        got = np.array([r.compensated for r in after[first:first + 200]])
        expected = np.array([r.compensated for r in reference if r.stamp > switch][
            first:first + 200])
        rms = np.sqrt(np.mean(got ** 2, axis=0))
        limit = np.sqrt(np.mean(expected ** 2, axis=0))
        assert np.all(rms <= 1.1 * limit + np.repeat([0.005, 0.0005], 3)), (rms, limit)
    # The tool is no small thing: a detector not told alarms within a joint-state period.
    _, untold = _run(dynamics, cell, switch, tell=False)
    alarms = [r.stamp for r in untold if r.collision and r.stamp > switch]
    assert alarms and alarms[0] - switch < 2 * JOINT_PERIOD


def test_pending_samples_keep_the_payload_they_were_measured_with():
    """Samples before the switch still waiting for the settled stage are judged unloaded."""
    dynamics = _robot('paper_robot')
    cycle = _cycle(3)
    switch = 1.0
    cell = SimulatedCell(dynamics, cycle, config=CellConfig(seed=1), payloads=[(switch, TOOL)])
    pipeline, results = _run(dynamics, cell, switch, t_end=1.3)
    assert not any(r.collision for r in results[100:])
    # The settled predictions moved to the tool: the samples before the switch were
    # judged on the old payload, or the settled stage would have flagged them (20 N).
    q, dq, ddq = cycle.state(switch - 0.003)
    unloaded = RobotDynamics(description_from_params(load_params_file(
        REPO_ROOT / 'config' / 'paper_robot.yaml'))).sensor_wrench(q, dq, ddq)
    assert np.linalg.norm(dynamics.sensor_wrench(q, dq, ddq) - unloaded) > 15.0


def test_payload_change_during_a_collision_keeps_it_and_it_ends_with_the_push():
    dynamics = _robot('paper_robot')
    cycle = _cycle(3)
    push = Push(link=3, point=np.array([0.15, 0.0, 0.03]), direction=np.array([0.3, 1.0, 0.2]),
                onset=1.0, magnitude=40.0, duration=0.5, rise=0.02)
    switch = 1.25
    cell = SimulatedCell(dynamics, cycle, pushes=[push], config=CellConfig(seed=2),
                         payloads=[(switch, TOOL)])
    _, results = _run(dynamics, cell, switch)
    during = [r.collision for r in results if 1.05 < r.stamp < push.release]
    assert all(during)
    after = [r.collision for r in results if r.stamp > push.release + 0.1]
    assert after and not any(after)


def test_cell_carries_the_payload_it_is_given_whatever_the_detector_sets():
    dynamics = _robot('paper_robot')
    still = MotionCycle(targets=(0.0, 0.0, 0.0), accelerations=(1.0, 1.0, 1.0), hold=1.0)
    quiet = CellConfig(force_noise=0.0, moment_noise=0.0, position_noise=0.0,
                       velocity_noise=0.0)
    cell = SimulatedCell(dynamics, still, config=quiet, payloads=[(0.5, TOOL)])
    dynamics.set_payload(RigidBody(5.0, np.zeros(3), np.zeros((3, 3))))  # the detector's
    samples = cell.samples(0.4, 0.6)
    before = samples.wrenches[samples.wrench_stamps <= 0.5]
    after = samples.wrenches[samples.wrench_stamps > 0.5]
    # At q = 0 the paper robot's last D-H frame {3} is frame {0} moved 0.16937 m along x
    # and 0.26 m up, turned by alpha_1 = -pi/2 about x: (x, y, z) in {3} is (x, z, -y) in
    # {0}. The tool's weight acts at its centre of mass there.
    x, y, z = TOOL.com
    com = np.array([0.16937, 0.0, 0.26]) + np.array([x, z, -y])
    weight = np.array([0.0, 0.0, -TOOL.mass * G])
    np.testing.assert_allclose(after[0] - before[0],
                               np.concatenate((weight, np.cross(com, weight))), atol=1e-9)
    np.testing.assert_allclose(before - before[0], 0.0, atol=1e-9)


@pytest.mark.parametrize('values, name', [
    ({'payload.mass': -1.0}, 'payload.mass'),
    ({'payload.mass': math.inf}, 'payload.mass'),
    ({'payload.com': [0.0, math.nan, 0.0]}, 'payload.com'),
    ({'payload.inertia': [1e-3, 0.0, 0.0, -1e-3, 0.0, 1e-3]}, 'payload.inertia'),
    ({'payload.inertia': [1e-3, 2e-3, 0.0, 1e-3, 0.0, 1e-3]}, 'payload.inertia'),
    ({'payload.frame': 'panda_link5'}, 'payload.frame'),
])
def test_invalid_payload_names_the_parameter(values, name):
    robot = config.read_robot_model(load_params_file(REPO_ROOT / 'config' / 'panda_urdf.yaml'))
    with pytest.raises(ParameterError) as raised:
        config.read_payload(values, robot)
    assert raised.value.name == name


def test_settled_loads_taken_together_are_those_taken_one_by_one():
    """The settled stage's batch form equals the per-sample one, across a payload change."""
    dynamics = _robot('six_dof_arm')
    switch = 1.2003
    cell = SimulatedCell(dynamics, _cycle(6), config=CellConfig(seed=2), payloads=[(switch, TOOL)])
    events = list(cell.run(t_end=switch + 0.04, t_start=0.001))
    pipelines = [Pipeline(_robot('six_dof_arm'), PipelineConfig()) for _ in range(2)]
    for pipeline in pipelines:
        for event in events:
            if event[0] == 'joint_state':
                pipeline.add_joint_state(*event[1:])
            elif event[1] < switch + 0.005:  # later samples not judged: predictions pile up
                if event[1] > switch and pipeline.predictor.settled_until < switch:
                    pipeline.set_payload(TOOL)  # once: the same payload again changes nothing
                pipeline.process(event[1], event[2])
    batch, single = (pipeline.predictor for pipeline in pipelines)
    stamps = np.linspace(switch - 0.008, batch.settled_until, 23)
    assert stamps[-1] > switch + 0.01
    inside, loads, widenings = batch.settled_many(stamps)
    assert inside.all()
    for stamp, load, widening in zip(stamps, loads, widenings):
        one, expected_loads, expected_widenings = single.settled_many([stamp])
        assert one.all()
        expected_load, expected_widening = expected_loads[0], expected_widenings[0]
        np.testing.assert_allclose(load, expected_load, rtol=0, atol=1e-12)
        np.testing.assert_allclose(widening, expected_widening, rtol=0, atol=1e-12)
    # The payload change is in it: samples before it are predicted without the tool.
    before = loads[stamps < switch - 0.001]
    assert len(before) and np.all(np.abs(before[:, 2] - loads[-1, 2]) > 10.0)
