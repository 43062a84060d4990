"""
Time in the core, through Pipeline and the simulated cell: rates, wall-clock stamps, lag.

The cell gives the truth (the robot's load, the pushes); the tests hold the pipeline to it
at joint-state rates from 50 Hz to 1 kHz, with stamps of the wall clock (1.8e9 s, where
float64 resolves 2.4e-7 s), with joint states that arrive 30 ms late, and with joint states
stamped 30 ms late and ``joint_state_delay`` set. They assert physics (the bound covers
the error, the published wrench is the external one) and behaviour (no false event, the
latency of a push), never the machine's timing.
"""

from dataclasses import replace

from collision_detector.joint_state import JointStateConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline, PipelineConfig
from collision_detector.sim.cell import CellConfig, SimulatedCell, surface_push
from collision_detector.sim.trajectory import MotionCycle, multi_sine
import numpy as np
import pytest

EPOCH = 1.8e9  # s
# Onsets across the seed's cycle: accelerating, cruising, braking, holding (s).
ONSETS = (0.75, 1.5, 2.6, 3.9)
WARM_UP = 0.3  # s of joint states before the first judged sample counts


def _events(cell, t_end, offset=0.0, lag=0.0, stamp_late=0.0):
    """
    Return the cell's events, stamps moved by ``offset`` (s), in their order of arrival.

    Joint states arrive ``lag`` s after their time; ``stamp_late`` s is added to their
    stamps (a driver that stamps late), without changing when they arrive.
    """
    timed = []
    for event in cell.run(t_end):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            timed.append((stamp + lag, 0, ('joint_state', stamp + offset + stamp_late, names,
                                           q, dq)))
        else:
            _, stamp, wrench, truth = event
            timed.append((stamp, 1, ('wrench', stamp + offset, wrench, truth)))
    timed.sort(key=lambda item: (item[0], item[1]))
    return [event for _, _, event in timed]


def _run(pipeline, events):
    """Feed events; return per wrench (stamp, result, truth) and the published wrenches."""
    judged, published = [], []
    for event in events:
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, () if dq is None else dq)
            published.extend(pipeline.settle())
        else:
            _, stamp, wrench, truth = event
            result = pipeline.process(stamp, wrench)
            judged.append((stamp, result, truth))
            published.extend(result.settled)
    return judged, published


def _robot(params):
    return RobotDynamics(description_from_params(params))


def _pipeline(params, dynamics, **joint_state):
    detection = PipelineConfig().detection
    detection = replace(
        detection,
        force_threshold=np.asarray(params['detection.force_threshold'], dtype=float),
        torque_threshold=np.asarray(params['detection.torque_threshold'], dtype=float))
    return Pipeline(dynamics, PipelineConfig(detection=detection,
                                             joint_state=JointStateConfig(**joint_state)))


def _latencies(judged, pushes, offset):
    """Per push: from its onset to the first collision flag within it (s; None: missed)."""
    latencies = []
    for push in pushes:
        flagged = [stamp - offset - push.onset for stamp, result, _ in judged
                   if result.collision and push.onset <= stamp - offset <= push.release]
        latencies.append(flagged[0] if flagged else None)
    return latencies


@pytest.mark.parametrize('rate', [50.0, 100.0, 125.0, 250.0, 500.0, 1000.0])
def test_every_rate_at_wall_clock_stamps_detects_within_5_ms_and_never_falsely(
        paper_params, rate):
    dynamics = _robot(paper_params)
    cycle = MotionCycle()
    # 20 N and 100 N hits (5 ms rise) on link 2 at the four phases of the move.
    pushes = [surface_push(dynamics, cycle, 2, 1, 0.5, (0.3, 0.8, -0.5), onset,
                           magnitude=magnitude, rise=0.005, duration=0.1)
              for onset, magnitude in zip(ONSETS, (20.0, 100.0, 20.0, 20.0))]
    cell = SimulatedCell(dynamics, cycle, pushes, CellConfig(joint_state_rate=rate))
    pipeline = _pipeline(paper_params, dynamics)
    judged, published = _run(pipeline, _events(cell, 4.2, offset=EPOCH))
    late = [(stamp, result) for stamp, result, _ in judged if stamp > EPOCH + WARM_UP]
    assert all(result.fault is None for _, result in late)
    latencies = _latencies(judged, pushes, EPOCH)
    assert all(latency is not None and latency <= 0.005 for latency in latencies), latencies
    # One event per push, none elsewhere: a release within the push's end plus the
    # settled stage's look-ahead and the release time.
    slack = pipeline.predictor.lookahead + 0.1
    onsets = [stamp - EPOCH for stamp, result in late if result.onset]
    assert len(onsets) == len(pushes), onsets
    assert all(any(p.onset <= t <= p.onset + 0.005 for p in pushes) for t in onsets)
    assert not any(result.collision for stamp, result in late
                   if not any(p.onset <= stamp - EPOCH <= p.release + slack for p in pushes))
    # The settled stage waits only as long as it must: two samples a side at the slow
    # rates, less than 30 ms from 500 Hz on.
    lookahead = pipeline.predictor.lookahead
    assert lookahead <= max(2.0 / rate, 0.04) + 1e-9
    if rate >= 500.0:
        assert lookahead < 0.03
    # Every judged sample is published once, at its own stamp, in order (the last ones
    # wait for joint states past the end).
    stamps = [stamp for stamp, _ in published]
    judged_stamps = [stamp for stamp, result, _ in judged if result.compensated is not None]
    assert stamps == judged_stamps[:len(stamps)]
    assert len(stamps) >= len(judged_stamps) - (lookahead + 2.0 / rate) * 1000.0 - 2


def _free_run(params, dynamics, motion, duration, rate=500.0, noise_free_sensor=True,
              **events):
    config = CellConfig(joint_state_rate=rate, force_noise=0.0 if noise_free_sensor else 0.05,
                        moment_noise=0.0 if noise_free_sensor else 0.002)
    cell = SimulatedCell(dynamics, motion, (), config)
    pipeline = _pipeline(params, dynamics, **events.pop('joint_state', {}))
    return pipeline, *_run(pipeline, _events(cell, duration, **events))


@pytest.mark.parametrize('lag', [0.0, 0.03])
def test_the_immediate_bound_covers_the_compensation_error_also_past_the_joint_states(
        paper_params, lag):
    # Noise-free sensor: the immediate compensated wrench is the prediction's error alone,
    # and the widening (the causal bound, held and grown past the newest joint state by
    # |B| J a and the drift of q̇ and q) must cover it on every axis, every sample. At 30 ms
    # of lag every sample is judged 30 ms past the newest joint state.
    dynamics = _robot(paper_params)
    pipeline, judged, _ = _free_run(paper_params, dynamics, MotionCycle(), 4.0, lag=lag)
    nominal = pipeline.config.detection.thresholds
    rows = [(result.compensated, result.thresholds - nominal)
            for stamp, result, _ in judged if stamp > WARM_UP + lag]
    assert len(rows) > 3000
    error = np.abs(np.array([row[0] for row in rows]))
    widening = np.array([row[1] for row in rows])
    assert np.all(widening > 0.0) and np.all(np.isfinite(widening))
    assert np.all(error <= widening), np.max(error - widening)
    assert not any(result.collision for stamp, result, _ in judged if stamp > WARM_UP + lag)
    if lag:
        # Holding q̈ 30 ms costs |B| J a on top of the causal bound: visibly wider, not blind.
        assert nominal[0] < np.median(widening[:, 0]) < 20.0 * nominal[0]


def test_joint_states_30_ms_late_still_detect_a_push_and_settle_every_sample(paper_params):
    dynamics = _robot(paper_params)
    cycle = MotionCycle()
    pushes = [surface_push(dynamics, cycle, 2, 1, 0.5, (0.3, 0.8, -0.5), onset,
                           magnitude=100.0, duration=0.1) for onset in (1.5, 2.6)]
    results = {}
    for lag in (0.0, 0.03):
        cell = SimulatedCell(dynamics, cycle, pushes, CellConfig())
        pipeline = _pipeline(paper_params, dynamics)
        results[lag] = _run(pipeline, _events(cell, 3.0, lag=lag))
    for lag, (judged, published) in results.items():
        latencies = _latencies(judged, pushes, 0.0)
        assert all(latency is not None and latency < 0.012 for latency in latencies), \
            (lag, latencies)
        free = [result for stamp, result, _ in judged if stamp > WARM_UP + lag
                and not any(p.onset <= stamp <= p.release + 0.2 for p in pushes)]
        assert free and not any(result.collision for result in free)
    # The settled wrench does not depend on when the joint states came: the same samples,
    # the same values.
    on_time = dict(results[0.0][1])
    late = dict(results[0.03][1])
    common = sorted(set(on_time) & set(late))
    assert len(common) > 2500
    np.testing.assert_allclose([late[t] for t in common], [on_time[t] for t in common],
                               atol=1e-9)


def test_joint_state_delay_undoes_joint_states_stamped_late(paper_params):
    dynamics = _robot(paper_params)
    reference = _free_run(paper_params, dynamics, MotionCycle(), 2.0,
                          noise_free_sensor=False)
    shifted = _free_run(paper_params, dynamics, MotionCycle(), 2.0, noise_free_sensor=False,
                        stamp_late=0.03, joint_state={'delay': 0.03})
    assert [r.collision for _, r, _ in shifted[1]] == [r.collision for _, r, _ in reference[1]]
    judged = [(r.compensated, s.compensated) for (_, r, _), (_, s, _)
              in zip(reference[1], shifted[1]) if r.compensated is not None]
    assert len(judged) > 1500
    # (the subtraction of the delay rounds the stamps by about 1e-16 s relative)
    np.testing.assert_allclose([b for _, b in judged], [a for a, _ in judged], atol=1e-6)
    # Without the setting the same stream is judged 30 ms in the past of its joint states:
    # the load of 30 ms later, off by several times the noise during the moves.
    unset = _free_run(paper_params, dynamics, MotionCycle(), 2.0, noise_free_sensor=False,
                      stamp_late=0.03)
    moving = [result.compensated for stamp, result, _ in unset[1]
              if 0.6 < stamp < 1.9 and result.compensated is not None]
    assert np.max(np.abs(moving)) > 2.0 * np.max(np.abs([a for a, _ in judged]))


@pytest.mark.parametrize('robot', ['paper', 'six_dof'])
def test_the_published_wrench_is_the_settled_one_and_far_more_accurate(
        paper_params, six_dof_params, robot):
    params = paper_params if robot == 'paper' else six_dof_params
    dynamics = _robot(params)
    motion = multi_sine(np.zeros(dynamics.n), seed=3)
    assert motion.jerk_bound() <= JointStateConfig().max_jerk
    pipeline, judged, published = _free_run(params, dynamics, motion, 3.0)
    immediate = np.array([result.compensated for stamp, result, _ in judged
                          if stamp > WARM_UP and result.compensated is not None])
    settled = np.array([wrench for stamp, wrench in published if stamp > WARM_UP])
    assert len(settled) > 0.95 * len(immediate)
    # Noise-free sensor: both are the compensation error alone (the multi-sine's jerk is
    # within the bound). The centred estimate is several times closer on every axis.
    immediate_rms = np.sqrt(np.mean(immediate ** 2, axis=0))
    settled_rms = np.sqrt(np.mean(settled ** 2, axis=0))
    assert np.all(settled_rms < immediate_rms / 3.0), (settled_rms, immediate_rms)
    # ... and within about what a q̈ noise of 0.004 rad/s² per joint puts on the load.
    assert np.all(settled_rms[:3] < 0.03) and np.all(settled_rms[3:] < 0.015), settled_rms
