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
from collision_detector.sim.model_error import perturbed_params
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


# A grasp during a fast motion: 2 rad/s² on every joint with ramps of 0.2 s, a jerk of
# 2 a / blend = 20 rad/s³ (the default bound: the causal q̈ estimate lags as far as it may),
# the payload taken mid-ramp. HEAVY is a UR5e-class arm's rated payload, 12 cm off the flange.
HEAVY = RigidBody(5.0, np.array([0.0, 0.0, 0.12]), np.diag([0.02, 0.02, 0.01]))
GRASP = 0.3009  # s, mid-ramp; a wrench sample of the newest joint state is judged before it


def _fast(n):
    return MotionCycle(targets=tuple(0.8 * (-1) ** i for i in range(n)),
                       accelerations=(2.0,) * n, blend=0.2, hold=0.2)


def _grasp_events(truth, lag, seed=3, t_end=GRASP + 0.15):
    """Return the cell's events, joint states ``lag`` (s) ahead, the payload told after GRASP."""
    cell = SimulatedCell(truth, _fast(truth.n), config=CellConfig(seed=seed),
                         payloads=[(GRASP, HEAVY)])
    keyed = [(event[1] - (lag if event[0] == 'joint_state' else 0.0), event)
             for event in cell.run(t_end=t_end, t_start=0.001)]
    keyed.append((GRASP + 1e-9, ('payload',)))
    keyed.sort(key=lambda entry: entry[0])
    return [event for _, event in keyed]


def _judge(dynamics, events, carried, payload=HEAVY):
    """
    Feed the events to a pipeline on ``dynamics``, told of the payload or not.

    ``carried``: 'told' (``payload`` set at the event), 'never' (no payload) or 'always'
    (``payload`` from the start).

    Returns its results, the settled stage's judgements (stamp, compensated, widening,
    whether the payload event had passed), the q̈-error set after each sample, and the
    settled predictions' reach when the payload event passed (s).
    """
    if carried == 'always':
        dynamics.set_payload(payload)
    pipeline = Pipeline(dynamics, PipelineConfig())
    settled, sets, results = [], [], []
    passed = [False, None]
    pipeline.settled.listener = lambda stamp, row, widening: settled.append(
        (stamp, row, widening, passed[0]))
    nominal = pipeline.config.detection.thresholds
    for event in events:
        if event[0] == 'payload':
            if carried == 'told':
                pipeline.set_payload(payload)
            passed[:] = True, pipeline.predictor.settled_until
        elif event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
        else:
            results.append(pipeline.process(event[1], event[2]))
            sets.append(None if results[-1].fault else
                        pipeline.predictor.error_set(event[1], nominal))
    return results, settled, sets, passed[1]


def _close(got, expected, scale):
    """Equal to round-off: 1e-9 of the values' scale."""
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-9 * scale)


@pytest.mark.parametrize('name, lag', [('six_dof_arm', 0.0), ('six_dof_arm', 0.04),
                                       ('panda_urdf', 0.02), ('paper_robot', 0.0)])
def test_after_a_payload_change_the_widening_is_the_new_payloads(name, lag):
    """
    After the change, each sample is judged as by a twin that always carried the payload.

    Immediate and settled load and widening, the q̈-error set; at or before it, settled
    load and widening as by a twin that never carried it (twins on the same joint states).
    """
    events = _grasp_events(_robot(name), lag)
    told, always, never = (_judge(_robot(name), events, carried)
                           for carried in ('told', 'always', 'never'))
    results, settled, sets, _ = told
    after = [k for k, r in enumerate(results) if r.stamp > GRASP and r.fault is None]
    assert len(after) > 100
    for k in after:
        assert results[k].stamp == always[0][k].stamp
        _close(results[k].thresholds, always[0][k].thresholds, 10.0)
        _close(results[k].compensated, always[0][k].compensated, 100.0)
    # The payload's share is no small part of the widening.
    nominal = PipelineConfig().detection.thresholds
    unloaded = np.array([never[0][k].thresholds - nominal for k in after])
    grown = np.array([results[k].thresholds for k in after]) - nominal - unloaded
    assert grown.max() > 0.3 * unloaded.max()
    # The q̈-error set, from the same B (past the newest joint state: on time).
    asked = [k for k in after if sets[k] is not None]
    assert len(asked) > 50 or lag > 0.0
    for k in asked:
        theirs = always[2][k]
        _close(sets[k].model.scaled, theirs.model.scaled, 100.0)
        _close(sets[k].held, theirs.held, 1.0)
        for ours, twin in ((sets[k].model.motion, theirs.model.motion),
                           (sets[k].model.noise, theirs.model.noise)):
            np.testing.assert_array_equal(ours, twin)
    # The settled stage: after the change as the twin carrying it, at or before it as the
    # twin never told, load and widening, also for the samples that waited across it.
    for twin, side in ((always[1], lambda stamp: stamp > GRASP),
                       (never[1], lambda stamp: stamp <= GRASP)):
        ours = [entry for entry in settled if side(entry[0])]
        theirs = [entry for entry in twin if side(entry[0])]
        assert [e[0] for e in ours] == [e[0] for e in theirs] and len(ours) > 20
        for (_, row, widening, _), (_, expected_row, expected_widening, _) in zip(ours, theirs):
            _close(widening, expected_widening, 10.0)
            _close(row, expected_row, 100.0)
    # On time, samples stamped before the change wait across it, some of them between
    # settled predictions made after it (their old widening evaluated when asked for).
    waited = [entry[0] for entry in settled if entry[0] <= GRASP and entry[3]]
    if lag == 0.0:
        assert len(waited) >= 3 and max(waited) > told[3], (waited, told[3])


def _six_dof(error):
    """Return the six-DOF arm as the detector knows it, and the payload it is told."""
    params = load_params_file(REPO_ROOT / 'config' / 'six_dof_arm.yaml')
    if error == 'exact':
        return RobotDynamics(description_from_params(params)), HEAVY
    # Links' inertias off by up to 50 %, masses and centres of mass by up to 0.3 % (what
    # the settled check tolerates in free motion); the payload's inertia 30 % high, its
    # mass 0.2 % and its centre of mass 0.3 mm off (a static error of a fifth of the
    # thresholds: 0.1 N, 0.015 N m).
    wrong = perturbed_params(params, 0.003, 7, base=False)
    wrong['links.inertia'] = perturbed_params(params, 0.5, 8, base=False)['links.inertia']
    told = RigidBody(1.002 * HEAVY.mass, HEAVY.com + np.array([0.0, 3e-4, 0.0]),
                     1.3 * HEAVY.inertia)
    return RobotDynamics(description_from_params(wrong)), told


@pytest.mark.parametrize('error', ['exact', 'perturbed'])
def test_a_heavy_payload_grasped_in_a_fast_motion_raises_no_alarm(error):
    """
    A 5 kg grasp mid-ramp, joint states 40 ms ahead: the margin of a detector carrying it.

    A UR5e-class arm takes its rated 5 kg mid-ramp while its joint states run 40 ms ahead
    of the wrenches (a node that lags): the samples judged after the grasp are predicted
    from joint states buffered before it, over the whole 40 ms. Their thresholds are those
    of a detector that carried the payload all along, the grasp raises no alarm, and the
    residual keeps the margin that detector leaves it: with the widening the buffered
    predictions had before (the unloaded arm's), it would use twice as much of the
    threshold on the wrist's moment.
    """
    lag = 0.04
    truth = _robot('six_dof_arm')
    events = _grasp_events(truth, lag)
    told = _six_dof(error)[1]
    results = {carried: _judge(_six_dof(error)[0], events, carried, told)[0]
               for carried in ('told', 'always', 'never')}
    ours = results['told']
    assert not any(r.collision for r in ours if r.stamp > 0.1)
    span = [k for k, r in enumerate(ours) if GRASP < r.stamp <= GRASP + lag]
    assert len(span) >= 39 and all(ours[k].fault is None for k in span)
    residual = np.array([np.abs(ours[k].compensated) for k in span])
    used = {carried: np.max(residual / np.array([results[carried][k].thresholds
                                                 for k in span]), axis=0)
            for carried in results}
    _close(used['told'], used['always'], 1.0)
    assert np.all(used['told'] < 0.5), used
    assert np.max(used['never'] / used['told']) > 1.5, used


def test_a_payload_set_one_parameter_at_a_time_judges_each_sample_with_its_own():
    """
    A payload set in three steps: each sample judged with the payload of its stamp.

    ``ros2 param set`` three times (mass, centre of mass, inertia), a wrench sample judged
    between them: each settled sample gets the load and widening of the payload in force
    at its stamp, as a twin carrying that payload from the start gives them.
    """
    steps = (RigidBody(HEAVY.mass, np.zeros(3), np.zeros((3, 3))),
             RigidBody(HEAVY.mass, HEAVY.com, np.zeros((3, 3))), HEAVY)
    keyed = [(event[1], event) for event in SimulatedCell(
        _robot('six_dof_arm'), _fast(6), config=CellConfig(seed=4),
        payloads=[(GRASP, HEAVY)]).run(t_end=GRASP + 0.05, t_start=0.001)]
    keyed += [(GRASP + 0.001 * k + 1e-9, ('payload', step)) for k, step in enumerate(steps)]
    events = [event for _, event in sorted(keyed, key=lambda entry: entry[0])]

    def judged(carried):
        dynamics = _robot('six_dof_arm')
        if carried is not None:
            dynamics.set_payload(carried)
        pipeline = Pipeline(dynamics, PipelineConfig())
        settled, changes = {}, []
        pipeline.settled.listener = lambda stamp, row, widening: settled.setdefault(
            stamp, (row, widening))
        for event in events:
            if event[0] == 'payload':
                changes.append(pipeline._last_stamp)
                if carried is None:
                    pipeline.set_payload(event[1])
            elif event[0] == 'joint_state':
                pipeline.add_joint_state(*event[1:])
            else:
                pipeline.process(event[1], event[2])
        return settled, changes

    ours, changes = judged(None)
    assert changes[0] < changes[1] < changes[2]
    edges = (-math.inf, *changes, math.inf)
    checked = 0
    for k, carried in enumerate((RigidBody(0.0, np.zeros(3), np.zeros((3, 3))), *steps)):
        twin, _ = judged(carried)
        stamps = [stamp for stamp in ours if edges[k] < stamp <= edges[k + 1]]
        assert stamps
        for stamp in stamps:
            _close(ours[stamp][0], twin[stamp][0], 100.0)
            _close(ours[stamp][1], twin[stamp][1], 10.0)
        checked += len(stamps)
    assert checked == len(ours)


def test_the_predictor_asked_across_the_change_answers_with_each_stamps_payload():
    """Asked directly, at stamps before and after the change: each side's twin's answer."""
    events = _grasp_events(_robot('six_dof_arm'), 0.04)
    events = events[:events.index(('payload',)) + 1]
    predictors = {}
    for carried in ('told', 'always', 'never'):
        dynamics = _robot('six_dof_arm')
        if carried == 'always':
            dynamics.set_payload(HEAVY)
        pipeline = Pipeline(dynamics, PipelineConfig())
        for event in events:
            if event[0] == 'joint_state':
                pipeline.add_joint_state(*event[1:])
            elif event[0] == 'wrench':
                pipeline.process(event[1], event[2])
            elif carried == 'told':
                changed = pipeline._last_stamp
                pipeline.set_payload(HEAVY)
        predictors[carried] = pipeline.predictor
    stamps = np.linspace(changed - 0.02, changed + 0.03, 101)
    told = predictors['told']
    reasons, loads, widenings = told.immediate_many(stamps)
    assert not any(reasons)
    for stamp, load, widening in zip(stamps, loads, widenings):
        one = told.immediate(stamp)
        np.testing.assert_array_equal(load, one[0])
        np.testing.assert_array_equal(widening, one[1])
        twin = predictors['always' if stamp > changed else 'never'].immediate(stamp)
        _close(load, twin[0], 100.0)
        _close(widening, twin[1], 10.0)
    assert (stamps <= changed).sum() > 20 and (stamps > changed).sum() > 20
