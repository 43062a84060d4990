"""
The jerk-bound check: the two q̈ estimates of a joint state disagree beyond their bounds.

The causal q̈ bound holds while |jerk| <= ``max_jerk``; the centred estimate of the same
joint state has its own. If both held, the estimates could differ by at most the sum of the
bounds (triangle inequality), so a difference beyond it proves one estimate broke its bound.
The oracles: the 6-DOF arm's bang-bang cycle, whose 50 ms ramps have jerk steps of exactly
2 a / blend (up to 48 rad/s³), flagged at the default 20 rad/s³ only where the true jerk
exceeds it and the causal estimate truly errs beyond its bound; never flagged with a
bound above the motion's peak jerk, nor on a smooth motion within the default.
"""

from collision_detector.joint_state import JointStateConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import JerkReport
from collision_detector.pipeline import Pipeline
from collision_detector.pipeline import PipelineConfig
from collision_detector.ros.diagnostics import Diagnostics
from collision_detector.sim.cell import CellConfig
from collision_detector.sim.cell import SimulatedCell
from collision_detector.sim.trajectory import MotionCycle
from collision_detector.sim.trajectory import multi_sine
from collision_detector.sim.trajectory import peak_jerk
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np

# Every joint moves (bang-bang, blended over 50 ms): jerk steps of 2 a / 0.05 s.
CYCLE = MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                    accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2))


def _pipeline(params, max_jerk):
    dynamics = RobotDynamics(description_from_params(params))
    config = PipelineConfig(joint_state=JointStateConfig(max_jerk=max_jerk))
    return Pipeline(dynamics, config)


def _joint_states(pipeline, motion, seconds, seed=3):
    """Feed the cell's joint states (encoder noise on); yield each one's report."""
    cell = SimulatedCell(pipeline.dynamics, motion, (), CellConfig(seed=seed))
    for event in cell.run(seconds):
        if event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
            yield pipeline.jerk_check.take()


def _true_jerk(motion, stamps, step=1e-4):
    """|d q̈ / dt| (rad/s³) of the motion at each stamp, by central differences of q̈."""
    _, _, ahead = motion.state(np.asarray(stamps) + step)
    _, _, behind = motion.state(np.asarray(stamps) - step)
    return np.abs(ahead - behind) / (2.0 * step)


def test_motion_beyond_the_declared_jerk_bound_is_flagged_where_the_jerk_is(six_dof_params):
    assert peak_jerk(CYCLE) > 2.0 * JointStateConfig().max_jerk
    pipeline = _pipeline(six_dof_params, JointStateConfig().max_jerk)
    predictor = pipeline.predictor
    flagged = []
    checked = 0
    for report in _joint_states(pipeline, CYCLE, CYCLE.period + 0.5):
        checked += report.checked
        if report.beyond:
            # One settled joint state per joint state once the look-ahead is reached.
            assert report.checked == 1
            prediction, = predictor.settled_after(predictor.settled_until - 1e-9)
            flagged.append((prediction, report))
    assert checked > 3000
    assert flagged, 'a motion at 48 rad/s³ against a bound of 20 was never flagged'
    windows = predictor.windows
    window = windows.causal_samples * windows.period + predictor.lookahead
    for prediction, report in flagged:
        stamp = prediction.stamp
        joint = report.worst_joint
        assert report.worst_ratio > 1.0
        assert report.counts[joint] == 1
        # Where the causal estimate truly errs beyond its bound (its jerk assumption
        # broken): the centred one is within its own there.
        _, _, truth = CYCLE.state(stamp)
        causal, settled = prediction.twin.state, prediction.state
        assert abs(causal.ddq[joint] - truth[joint]) > causal.ddq_uncertainty[joint]
        assert abs(settled.ddq[joint] - truth[joint]) <= settled.ddq_uncertainty[joint]
        # And only where the true jerk of that joint broke the bound within the window.
        recent = np.linspace(stamp - window, stamp + predictor.lookahead, 200)
        assert np.max(_true_jerk(CYCLE, recent)[:, joint]) > JointStateConfig().max_jerk


def test_motion_within_the_declared_jerk_bound_is_never_flagged(six_dof_params):
    honest = _pipeline(six_dof_params, 1.05 * peak_jerk(CYCLE))
    reports = list(_joint_states(honest, CYCLE, CYCLE.period + 0.5))
    assert sum(r.checked for r in reports) > 3000
    assert not any(r.beyond for r in reports)
    assert max(r.worst_ratio for r in reports) < 1.0
    # A smooth motion within the default bound: never flagged at the default either.
    sine = multi_sine((0.0, -1.0, 1.0, 0.0, 0.5, 0.0), seed=1)
    assert sine.jerk_bound() < JointStateConfig().max_jerk
    smooth = _pipeline(six_dof_params, JointStateConfig().max_jerk)
    reports = list(_joint_states(smooth, sine, CYCLE.period, seed=5))
    assert sum(r.checked for r in reports) > 3000
    assert not any(r.beyond for r in reports)


def test_the_check_resumes_after_time_jumps_back(six_dof_params):
    pipeline = _pipeline(six_dof_params, JointStateConfig().max_jerk)
    assert sum(r.checked for r in _joint_states(pipeline, CYCLE, 0.5)) > 100
    pipeline.reset()
    assert sum(r.checked for r in _joint_states(pipeline, CYCLE, 0.5, seed=4)) > 100


def test_diagnostics_warn_with_the_count_ratio_joint_and_advice():
    diagnostics = Diagnostics()
    diagnostics.joint_names = ('shoulder', 'elbow')
    diagnostics.wrench(1.0, 'ft_sensor', None)
    quiet = JerkReport(counts=np.zeros(2, dtype=int), worst_ratio=0.4, worst_joint=0,
                       checked=500)
    status = diagnostics.report(False, np.zeros(6), 'ft', jerk=quiet).status[0]
    assert status.level == DiagnosticStatus.OK
    values = {v.key: v.value for v in status.values}
    assert values['joint states beyond the jerk bound'] == '0'
    assert values['worst joint acceleration disagreement / bound (period)'] == '0.4'
    diagnostics.wrench(1.001, 'ft_sensor', None)
    broken = JerkReport(counts=np.array([0, 7]), worst_ratio=2.5, worst_joint=1, beyond=7,
                        checked=500)
    status = diagnostics.report(False, np.zeros(6), 'ft', jerk=broken).status[0]
    assert status.level == DiagnosticStatus.WARN
    for part in ('7 of 500 joint states', 'elbow', '2.50', 'joint_state_max_jerk',
                 'encoder noise'):
        assert part in status.message
    values = {v.key: v.value for v in status.values}
    assert values['joint states beyond the jerk bound'] == '7'
