"""
``Pipeline.process_batch`` against ``Pipeline.process``: the same results, bit for bit.

Each stream (the simulated cell's joint states and wrenches, pushes while moving, with
faults, saturated readings, gaps, tares and payload changes put in) is fed to two fresh
pipelines: one sample at a time through ``process``, and with every run of wrench samples
between two other calls cut into random batches (1 to 30 samples) through
``process_batch``. Every field of every result must be equal (arrays bit for bit, not
close), and so must every later answer: the state the batches leave is the same.
"""

from dataclasses import fields, is_dataclass, replace
import math
from pathlib import Path

from collision_detector.detection import DetectionConfig
from collision_detector.localization import LocalizationConfig
from collision_detector.model.description import description_from_params, RigidBody
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.pipeline import Pipeline, PipelineConfig
from collision_detector.sim.cell import CellConfig, SimulatedCell, surface_push, TABLE2_FORCES
from collision_detector.sim.trajectory import MotionCycle
import numpy as np
import pytest

CONFIG = Path(__file__).resolve().parent.parent / 'config'
ROBOTS = {
    'paper': ('paper_robot.yaml', MotionCycle(), (2, 1, TABLE2_FORCES[4])),
    'six_dof': ('six_dof_arm.yaml',
                MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                            accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2)),
                (2, 1, TABLE2_FORCES[1])),
    'seven_dof': ('seven_dof_arm.yaml',
                  MotionCycle(targets=(0.5, -0.4, 0.6, -0.7, 0.5, 0.8, -0.6),
                              accelerations=(0.6, 0.4, 0.6, 0.8, 1.0, 1.0, 1.2)),
                  (4, 1, TABLE2_FORCES[1])),
}
FRAME = 'ft_sensor'
TOOL = RigidBody(2.0, np.array((0.02, -0.01, 0.08)), np.diag((4e-3, 5e-3, 3e-3)))


def _dynamics(robot):
    return RobotDynamics(description_from_params(load_params_file(CONFIG / ROBOTS[robot][0])))


def _config(robot, method='least_squares', **fields_):
    flat = load_params_file(CONFIG / ROBOTS[robot][0])
    detection = DetectionConfig(
        force_threshold=np.asarray(flat['detection.force_threshold'], dtype=float),
        torque_threshold=np.asarray(flat['detection.torque_threshold'], dtype=float))
    # Every batch in numpy, a single sample's too (the default leaves short ones to process).
    fields_.setdefault('batched_from', 1)
    return PipelineConfig(detection=detection, localization=LocalizationConfig(method=method),
                          sensor_frame_id=FRAME, **fields_)


def _stream(robot, seconds, cell=CellConfig(), pushes=((0.25, 0.2, 8.0), (0.6, 0.25, 1.5)),
            lag=0.0, gap=None, payload=None, tares=()):
    """
    Return the cell's events as the node would take them.

    ``('joint_state', stamp, names, q, dq)``, ``('wrench', stamp, wrench, frame)``,
    ``('payload', body)`` and ``('tare',)``. ``pushes``: (onset (s), duration (s), N);
    ``lag``: joint states delivered that long (s) before the wrenches of their stamp;
    ``gap``: (start, end) s without joint states; ``payload``, ``tares``: when (s).
    """
    dynamics = _dynamics(robot)
    _, cycle, (link, segment, direction) = ROBOTS[robot]
    made = tuple(surface_push(dynamics, cycle, link, segment, 0.5, direction, onset,
                              duration=duration, magnitude=magnitude, wander_deg=5.0)
                 for onset, duration, magnitude in pushes)
    payloads = () if payload is None else ((payload, TOOL),)
    keyed = []
    for event in SimulatedCell(dynamics, cycle, made, cell, payloads=payloads).run(seconds):
        if event[0] == 'joint_state':
            if gap is None or not gap[0] <= event[1] < gap[1]:
                keyed.append((event[1] - lag, event))
        else:
            keyed.append((event[1], ('wrench', event[1], np.array(event[2]), FRAME)))
    if payload is not None:
        keyed.append((payload + 1e-9, ('payload', TOOL)))
    keyed += [(stamp, ('tare',)) for stamp in tares]
    keyed.sort(key=lambda entry: entry[0])
    return [event for _, event in keyed]


def _wrench_indices(events):
    return [i for i, event in enumerate(events) if event[0] == 'wrench']


def _inject_faults(events, rng):
    """Put every kind of bad reading and stamp into a copy of the stream."""
    events = list(events)
    indices = _wrench_indices(events)
    picks = rng.choice(indices[len(indices) // 10:-10], size=66, replace=False)
    for number, i in enumerate(sorted(picks)):
        _, stamp, wrench, frame = events[i]
        wrench = wrench.copy()
        kind = number % 11
        if kind == 0:
            wrench[rng.integers(6)] = math.nan
        elif kind == 1:
            wrench[rng.integers(6)] = -math.inf
        elif kind == 2:
            stamp = math.nan
        elif kind == 3:
            stamp = -stamp if number % 20 else 0.0
        elif kind == 4:
            stamp = events[indices[indices.index(i) - 1]][1]  # does not advance
        elif kind == 5:
            frame = 'other_frame'
        elif kind == 6:
            stamp -= 0.2  # a stray far before the last
        elif kind == 7:
            stamp += 1.0  # far ahead of the joint states
        elif kind == 8:
            wrench[rng.integers(6)] = 900.0  # beyond the sensor's range
        elif kind == 9:
            wrench[:3] += 600.0
        else:
            wrench[:] = (1e308, 1e308, -1e308, -1e308, 1e308, -1e308)  # the sum overflows
        events[i] = ('wrench', stamp, wrench, frame)
    return events


def _strays(events, start, count, back=0.2):
    """Put ``count`` samples stamped ``back`` s early between the samples after ``start``."""
    events = list(events)
    at = next(i for i, event in enumerate(events) if event[0] == 'wrench' and event[1] > start)
    for _ in range(count):
        while events[at][0] != 'wrench':
            at += 1
        _, stamp, wrench, frame = events[at]
        events.insert(at + 1, ('wrench', stamp - back, wrench, frame))
        at += 2
    return events


def _time_loop(events, start, count):
    """
    Repeat ``count`` wrench samples from the stream's start after ``start`` (s).

    After the first sample of a run (one that follows a joint state): a batch can then
    hold a judged sample, the reset and the samples after it.
    """
    early = [event for event in events if event[0] == 'wrench'][:count]
    at = next(i for i, event in enumerate(events) if event[0] == 'wrench'
              and event[1] > start and events[i - 1][0] == 'joint_state') + 1
    return events[:at] + early + events[at:]


def _apply(pipeline, event):
    kind = event[0]
    if kind == 'joint_state':
        _, stamp, names, q, dq = event
        return [('joint_state', pipeline.add_joint_state(stamp, names, q,
                                                         () if dq is None else dq)),
                ('settle', pipeline.settle())]
    if kind == 'payload':
        pipeline.set_payload(event[1])
        return []
    return [('tare', pipeline.start_tare())]


def _sequential(pipeline, events):
    answers = []
    for event in events:
        if event[0] == 'wrench':
            answers.append(('wrench', pipeline.process(event[1], event[2], event[3])))
        else:
            answers += _apply(pipeline, event)
    return answers


def _state(pipeline):
    """Return what of a pipeline's state later samples depend on, as comparable text."""
    detector, settled, predictor = pipeline.detector, pipeline.settled, pipeline.predictor
    return repr((
        pipeline._last_stamp, pipeline._jumped_back, pipeline._joints_jumped_back,
        pipeline._looped_from, pipeline._held, pipeline._wrench_clock, pipeline._wrench_jump,
        pipeline.bias.tobytes(),
        len(pipeline._settled_for_tare), pipeline.tare.running, detector.active,
        vars(detector._immediate), vars(detector._settled),
        [stamp for stamp, _ in settled._pending], settled.calm, settled._localizing,
        settled._frames, settled._estimated_frames, settled._estimated_at,
        [prediction.stamp for prediction in predictor._settled],
        [prediction.stamp for prediction in predictor._immediate],
        [change[0] for change in predictor._payload_changes]))


def _batched(pipeline, events, rng, largest=30, twin=None):
    """
    Feed each run of wrench samples between other calls in random batches.

    With ``twin``, it takes every sample through ``process`` in step, and its state must
    be the batched pipeline's after every batch; returns both pipelines' answers.
    """
    answers, theirs, run = [], [], []

    def flush():
        while run:
            size = int(rng.integers(1, largest + 1))
            batch, run[:size] = run[:size], []
            frames = [event[3] for event in batch]
            results = pipeline.process_batch([event[1] for event in batch],
                                             np.array([event[2] for event in batch]),
                                             frames)
            assert len(results) == len(batch)
            answers.extend(('wrench', result) for result in results)
            if twin is not None:
                theirs.extend(('wrench', twin.process(*event[1:])) for event in batch)
                assert _state(pipeline) == _state(twin)

    for event in events:
        if event[0] == 'wrench':
            run.append(event)
        else:
            flush()
            answers += _apply(pipeline, event)
            if twin is not None:
                theirs += _apply(twin, event)
    flush()
    return answers, theirs


def _assert_same(ours, theirs, where=''):
    """Assert equality bit for bit: arrays by dtype, shape and bytes, floats by value."""
    if isinstance(theirs, np.ndarray):
        assert isinstance(ours, np.ndarray), where
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, where
        assert ours.tobytes() == theirs.tobytes(), f'{where}: {ours} != {theirs}'
    elif is_dataclass(theirs):
        assert type(ours) is type(theirs), where
        for f in fields(theirs):
            _assert_same(getattr(ours, f.name), getattr(theirs, f.name), f'{where}.{f.name}')
    elif isinstance(theirs, (tuple, list)):
        assert isinstance(ours, (tuple, list)) and len(ours) == len(theirs), where
        for k, (a, b) in enumerate(zip(ours, theirs)):
            _assert_same(a, b, f'{where}[{k}]')
    elif isinstance(theirs, float):
        assert isinstance(ours, float), where
        assert ours == theirs or math.isnan(ours) and math.isnan(theirs), where
    else:
        assert type(ours) is type(theirs) and ours == theirs, f'{where}: {ours!r} != {theirs!r}'


def _check(robot, events, config, seeds=(0, 1), largest=30, most_batched=0.9):
    """
    Run the stream both ways (one random split per seed); return the sequential run.

    Also that the batches judge at least ``most_batched`` of their samples themselves
    (the rest through ``process``): the comparison is the batch path's, not process's;
    and that the state after every batch is the sequential run's.
    """
    sequential = Pipeline(_dynamics(robot), config)
    expected = None
    for seed in seeds:
        batched = Pipeline(_dynamics(robot), config)
        alone = []
        single = batched.process

        def counted(*args):
            alone.append(args[0])
            return single(*args)

        batched.process = counted
        # The first split in step with the sequential run (the state compared after
        # every batch), the others against its answers.
        got, theirs = _batched(batched, events, np.random.default_rng(seed), largest,
                               sequential if expected is None else None)
        expected = expected or theirs
        judged = sum(1 for event in events if event[0] == 'wrench')
        assert len(alone) <= (1.0 - most_batched) * judged, (len(alone), judged)
        assert len(got) == len(expected)
        for k, (ours, theirs) in enumerate(zip(got, expected)):
            assert ours[0] == theirs[0]
            _assert_same(ours[1], theirs[1], f'answer {k} ({theirs[0]})')
        _assert_same(batched.bias, sequential.bias, 'bias')
        assert batched.collision == sequential.collision
        assert batched.tare.running == sequential.tare.running
    return [answer for kind, answer in expected if kind == 'wrench']


def _kinds(results):
    faults = {result.fault for result in results if result.fault}
    return faults, sum(result.onset for result in results)


@pytest.mark.parametrize('robot', sorted(ROBOTS))
@pytest.mark.parametrize('method', ('least_squares', 'projection'))
def test_pushes_while_moving_give_the_same_results(robot, method):
    results = _check(robot, _stream(robot, 0.9), _config(robot, method))
    _, onsets = _kinds(results)
    assert onsets >= 1  # the pushes are judged, not only free motion
    assert any(result.contact is not None for result in results)
    # Warming up, then judged: the stream's start is unknown state.
    assert results[0].fault == 'no joint states yet'


@pytest.mark.parametrize('robot', sorted(ROBOTS))
def test_a_lagging_node_with_joint_states_ahead_gives_the_same_results(robot):
    # 5 kHz wrenches, joint states taken 0.1 s before the wrenches of their stamp: every
    # sample is between two joint states and settles at once.
    cell = CellConfig(wrench_rate=5000.0, seed=2)
    results = _check(robot, _stream(robot, 0.6, cell, pushes=((0.3, 0.15, 8.0),), lag=0.1),
                     _config(robot))
    assert sum(len(result.settled) for result in results) > 0.9 * len(results)
    assert _kinds(results)[1] >= 1


@pytest.mark.parametrize('lag', (0.0, 0.1))
def test_wrenches_stamped_at_the_joint_states_stamps_give_the_same_results(lag):
    # Every tenth wrench sample on a joint state's stamp: the interpolation's ties (the
    # prediction at the stamp itself, from the pair after it; the newest from the last two).
    cell = CellConfig(wrench_rate=5000.0, wrench_phase=0.0, seed=6)
    events = _stream('six_dof', 0.5, cell, pushes=((0.25, 0.15, 8.0),), lag=lag)
    joint_stamps = {event[1] for event in events if event[0] == 'joint_state'}
    assert sum(event[1] in joint_stamps for event in events if event[0] == 'wrench') > 200
    _check('six_dof', events, _config('six_dof'), seeds=(0, 1, 2))


def test_long_runs_between_slow_joint_states_give_the_same_results():
    # 100 Hz joint states, 5 kHz wrenches: runs of 50 samples, cut into batches up to 30.
    cell = CellConfig(wrench_rate=5000.0, joint_state_rate=100.0, seed=4)
    _check('six_dof', _stream('six_dof', 0.6, cell, pushes=((0.3, 0.15, 8.0),)),
           _config('six_dof'), largest=30)


@pytest.mark.filterwarnings('ignore:overflow encountered in reduce')
@pytest.mark.parametrize('robot', ('paper', 'seven_dof'))
def test_faults_and_saturation_give_the_same_results(robot):
    rng = np.random.default_rng(7)
    events = _inject_faults(_stream(robot, 0.9), rng)
    config = _config(robot, saturation=np.full(6, 500.0))
    faults, _ = _kinds(_check(robot, events, config))
    for part in ('not finite', 'not a valid time', 'does not advance', 'before the last',
                 'frame', 'older than the wrench', 'sensor saturated'):
        assert any(part in fault for fault in faults), part


def test_time_looping_back_and_a_gap_in_the_joint_states_give_the_same_results():
    # Twelve samples from the start after 0.4 s (the first ten strays, then a reset); a
    # gap in the joint states makes them stale, then warming up again. Strays between
    # the samples, judged and stale ones: each good sample restarts their count, so
    # twelve of them never reset.
    events = _time_loop(_stream('paper', 0.9, gap=(0.55, 0.65)), 0.4, 12)
    events = _strays(_strays(events, 0.3, 12), 0.61, 12)
    results = _check('paper', events, _config('paper'), seeds=(0, 1, 2), largest=60)
    faults = [result.fault for result in results if result.fault]
    assert sum('(1 in a row' in fault for fault in faults) >= 24
    assert any('(9 in a row' in fault for fault in faults)
    assert any('older than the wrench' in fault for fault in faults)


def test_far_past_joint_states_and_a_loop_they_lead_give_the_same_results():
    # A stale joint state of 0.1 s ago after every 10th (refused, nothing changed), then
    # the recording played again with its joint states delivered ahead of the wrenches:
    # the joint states' count finds the loop, the new timeline's wrenches taken at once.
    events = _stream('paper', 0.5, lag=0.02)
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    strayed = []
    for i, event in enumerate(events):
        strayed.append(event)
        if event[0] == 'joint_state' and event[1] > 0.1 and joints.index(i) % 10 == 0:
            strayed.append(next(events[k] for k in joints if events[k][1] >= event[1] - 0.1))
    looped = strayed + _stream('paper', 0.4, lag=0.02)
    sequential = Pipeline(_dynamics('paper'), _config('paper'))
    problems = [answer for kind, answer in _sequential(sequential, looped)
                if kind == 'joint_state' and answer]
    assert sum('(1 in a row' in problem for problem in problems) >= 20
    assert 'joint state time jumped back; buffers reset' in problems
    results = _check('paper', looped, _config('paper'))
    assert not any(result.fault and 'before the last' in result.fault for result in results)


@pytest.mark.parametrize('robot', ('paper', 'six_dof'))
def test_tares_and_a_payload_change_give_the_same_results(robot):
    # A tare in free motion (finishes), one just before the push (a collision cancels
    # it), one during the push (refused); the tool taken up between two batches.
    events = _stream(robot, 0.9, pushes=((0.4, 0.2, 8.0),), payload=0.7,
                     tares=(0.1, 0.38, 0.5))
    sequential = Pipeline(_dynamics(robot), _config(robot))
    outcomes = [answer for kind, answer in _sequential(sequential, events) if kind == 'tare']
    results = _check(robot, events, _config(robot, tare_samples=50), most_batched=0.8)
    tares = [result.tare for result in results if result.tare is not None]
    assert len(tares) >= 2 and tares[0][0]  # the first one finished
    assert not outcomes[0] and outcomes[-1] == 'a collision is active'


def test_positions_only_and_a_dirty_reconfigured_pipeline_give_the_same_results():
    # Joint states without velocities, and thresholds set at run time between batches.
    cell = CellConfig(velocities=False, wrench_rate=2000.0, seed=5)
    events = _stream('seven_dof', 0.7, cell)
    config = _config('seven_dof')
    tighter = replace(config, detection=replace(
        config.detection, force_threshold=0.7 * config.detection.force_threshold))
    at = len(events) // 2
    expected = Pipeline(_dynamics('seven_dof'), config)
    batched = Pipeline(_dynamics('seven_dof'), config)
    rng = np.random.default_rng(3)
    got, first = _batched(batched, events[:at], rng, twin=expected)
    batched.reconfigure(tighter)
    expected.reconfigure(tighter)
    more, second = _batched(batched, events[at:], rng, twin=expected)
    _assert_same(got + more, first + second)


def test_frame_ids_default_to_empty_and_an_empty_batch_gives_nothing():
    # At the default batch size: runs of two samples (1 kHz) through process.
    events = _stream('paper', 0.3, pushes=())
    config = replace(_config('paper'), sensor_frame_id='',
                     batched_from=PipelineConfig().batched_from)
    expected = Pipeline(_dynamics('paper'), config)
    batched = Pipeline(_dynamics('paper'), config)
    assert batched.process_batch(np.zeros(0), np.zeros((0, 6))) == []
    run, answers, theirs = [], [], []
    for event in events + [('tare',)]:
        if event[0] == 'wrench':
            run.append(event)
            theirs.append(('wrench', expected.process(event[1], event[2])))
            continue
        if run:
            answers += [('wrench', result) for result in batched.process_batch(
                np.array([e[1] for e in run]), np.array([e[2] for e in run]))]
            run = []
        answers += _apply(batched, event)
        theirs += _apply(expected, event)
    _assert_same(answers, theirs)


def test_could_reset_foresees_a_time_loop_and_nothing_else():
    # The node batches only runs that cannot reset the pipeline: the forecast must hold
    # every sample that resets it (a sample stamped a timeout before the last judged),
    # and the ordinary stream none.
    loop_at, looped = 0.3, 12
    events = _time_loop(_stream('paper', 0.5, pushes=()), loop_at, looped)
    pipeline = Pipeline(_dynamics('paper'), _config('paper'))
    timeout = pipeline.config.joint_state.timeout
    foreseen, resets = [], []
    for event in events:
        if event[0] != 'wrench':
            _apply(pipeline, event)
            continue
        stamp, last = event[1], pipeline._last_stamp
        if pipeline.could_reset([stamp]):
            foreseen.append(stamp)
        # Samples judged on the way count: a later one moves the bound.
        assert pipeline.could_reset([last + 1e-3, stamp]) == (stamp < last + 1e-3 - timeout)
        pipeline.process(stamp, event[2], event[3])
        if pipeline._last_stamp < last - timeout:
            resets.append(stamp)
    assert len(resets) == 1 and resets[0] in foreseen
    # Only looped samples (stamped before the loop, judged after it), at least the ten
    # strays before the reset.
    assert all(stamp < loop_at for stamp in foreseen) and 10 <= len(foreseen) <= looped
    # At the edge: just inside the timeout nothing can reset, just beyond it ten do.
    last = pipeline._last_stamp
    wrench = next(event[2] for event in reversed(events) if event[0] == 'wrench')
    inside = [last - timeout + 1e-4 + k * 1e-6 for k in range(12)]
    beyond = [last - timeout - 1e-3 + k * 1e-5 for k in range(10)]
    assert not pipeline.could_reset(inside) and pipeline.could_reset(beyond)
    # A run's own judged samples move the bound: alone, the second could not reset.
    later = [last + 0.1, last + 0.1 - timeout - 1e-3]
    assert pipeline.could_reset(later) and not pipeline.could_reset(later[1:])
    for stamp in inside:
        pipeline.process(stamp, wrench, FRAME)
    assert pipeline._last_stamp == last, 'a sample inside the timeout moved the clock'
    for stamp in beyond:
        pipeline.process(stamp, wrench, FRAME)
    assert pipeline._last_stamp < last - timeout, 'ten samples beyond it did not reset'


def test_far_ahead_joint_states_a_gap_and_skips_ahead_give_the_same_results():
    # A joint state a second ahead after every 25th (held, then refused), a gap in the
    # joint states (the wrenches unknown, then judged across it), then both streams
    # skipping 0.2 s ahead, the joint states delivered first (held, confirmed: a reset),
    # and again, the wrenches delivered first (a reset at the first joint state).
    events = _stream('paper', 0.5, gap=(0.2, 0.3), pushes=((0.35, 0.1, 8.0),))
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    strayed = []
    for i, event in enumerate(events):
        strayed.append(event)
        if event[0] == 'joint_state' and joints.index(i) % 25 == 12:
            strayed.append(('joint_state', event[1] + 1.0) + event[2:])
    ahead = _stream('paper', 1.0, pushes=((0.8, 0.1, 8.0),), lag=0.02)
    behind = _stream('paper', 1.6, pushes=((1.4, 0.1, 8.0),), lag=-0.02)
    stream = (strayed + [event for event in ahead if event[1] >= 0.7]
              + [event for event in behind if event[1] >= 1.2])
    assert stream[len(strayed)][0] == 'joint_state'
    assert stream[-len([event for event in behind if event[1] >= 1.2])][0] == 'wrench'
    sequential = Pipeline(_dynamics('paper'), _config('paper'))
    problems = [answer for kind, answer in _sequential(sequential, stream)
                if kind == 'joint_state' and answer]
    assert sum('a stray; sample dropped' in problem for problem in problems) >= 8
    assert sum('time jumped forward; buffers reset' in problem for problem in problems) == 2
    results = _check('paper', stream, _config('paper'))
    assert any('older than the wrench' in result.fault for result in results if result.fault)
    assert sum(result.onset for result in results) >= 3
