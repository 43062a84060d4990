"""
The settled check on a heavy arm's blended bang-bang cycle: honest at the ramps' corners.

The 6-DOF arm's cycle has acceleration ramps of 50 ms (jerk steps of up to 48 rad/s³ at
their corners), where the centred q̈ errs by up to 0.2 rad/s² and the load by tenths of a
newton metre, beyond the nominal moment threshold. With the exact model (the simulated
cell and the detector share it) nothing but that error can raise the flag: its bound must
cover it, and stay narrow enough elsewhere that a 1 N push, below what the immediate check
sees, is still caught after the look-ahead.
"""

from collision_detector.detection import DetectionConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.pipeline import PipelineConfig
from collision_detector.sim.cell import CellConfig
from collision_detector.sim.cell import SimulatedCell
from collision_detector.sim.cell import surface_push
from collision_detector.sim.trajectory import MotionCycle
import numpy as np

# Every joint moves (bang-bang, blended over 50 ms): the benchmark's cycle of the arm.
CYCLE = MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                    accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2))
WARM_UP = 0.3  # s: the noise estimate and the first windows


def _pipeline(params):
    dynamics = RobotDynamics(description_from_params(params))
    detection = DetectionConfig(
        force_threshold=np.asarray(params['detection.force_threshold'], dtype=float),
        torque_threshold=np.asarray(params['detection.torque_threshold'], dtype=float))
    return dynamics, Pipeline(dynamics, PipelineConfig(detection=detection))


def _run(pipeline, cell, seconds):
    """Feed the cell's streams; return (stamp, result, immediate exceeded) and the widenings."""
    widenings = []
    pipeline.settled.listener = lambda stamp, compensated, widening: widenings.append(
        (stamp, widening.copy()))
    judged = []
    for event in cell.run(seconds):
        if event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
            pipeline.settle()
        else:
            _, stamp, wrench, _ = event
            result = pipeline.process(stamp, wrench)
            exceeded = result.compensated is not None and bool(
                np.any(np.abs(result.compensated) > result.thresholds))
            judged.append((stamp, result, exceeded))
    return judged, widenings


def test_no_false_event_on_the_six_dof_cycle_with_the_exact_model(six_dof_params):
    dynamics, pipeline = _pipeline(six_dof_params)
    cell = SimulatedCell(dynamics, CYCLE, (), CellConfig(seed=3))
    judged, widenings = _run(pipeline, cell, CYCLE.period + 0.5)
    flagged = [round(stamp, 3) for stamp, result, _ in judged
               if stamp > WARM_UP and result.collision]
    assert not flagged, f'{len(flagged)} samples flagged, from {flagged[0]} s'
    assert all(result.fault is None for stamp, result, _ in judged if stamp > WARM_UP)
    # The settled widening rose where the corners are and only there: its median stays
    # near the noise's (moment axes within 0.1 N m: about 1.5 times the noise's 3σ, the
    # faintest step the noise could hide), its peaks are several times that.
    moments = np.array([widening[3:] for stamp, widening in widenings if stamp > WARM_UP])
    median = np.median(moments, axis=0)
    assert np.all(median < 0.1)
    assert np.max(moments) > 4.0 * np.max(median)
    assert np.mean(np.any(moments > 2.0 * median, axis=1)) < 0.3


def test_small_push_on_the_six_dof_cycle_is_caught_by_the_settled_stage(six_dof_params):
    # 1 N into link 2 while every joint accelerates between the ramps: below what the
    # immediate check sees at any sample, above the settled check's thresholds.
    dynamics, pipeline = _pipeline(six_dof_params)
    push = surface_push(dynamics, CYCLE, 2, 0, 0.5, (0.3, 0.8, -0.5), 0.35, magnitude=1.0,
                        duration=0.25)
    cell = SimulatedCell(dynamics, CYCLE, (push,), CellConfig(seed=4))
    judged, _ = _run(pipeline, cell, 0.7)
    assert not any(result.collision for stamp, result, _ in judged
                   if WARM_UP < stamp < push.onset)
    assert not any(exceeded for stamp, _, exceeded in judged
                   if push.onset <= stamp <= push.release)
    lookahead = pipeline.predictor.lookahead
    detected = [stamp for stamp, result, _ in judged
                if result.collision and stamp >= push.onset]
    # Flagged once the force has risen (20 ms) and the look-ahead passed, and held.
    assert detected and detected[0] - push.onset <= push.rise + lookahead + 0.01
    assert all(result.collision for stamp, result, _ in judged
               if detected[0] + 0.01 < stamp < push.release)
