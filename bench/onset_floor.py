"""
The latency from onset that the q̈ bound leaves: the floor of a sound immediate check.

``python -m bench.onset_floor [--quick] [--replay]`` prints, for the DDS benchmark's 1 kHz
push case (:func:`bench.dds_publisher.push_schedule`, the plan :data:`bench.dds.FULL`), the
latency from onset of each push size, median and max, at the floors of
:func:`bounded_floors`; with ``--replay``, per 1 N push, where the time goes in the case's
own streams replayed in-process with the node's timing (:func:`replay_case`). ROS-free:
the cell's streams are computed as the driver computes them.
"""

import argparse
import sys

import numpy as np

from . import common

# ms; the contract relay's median latency (driver -> relay -> receiver, both DDS hops) in
# the DDS section's "Floors" table: what any node adds to the stamp-to-flag latency.
TRANSPORT_MS = 0.56
WARM = 0.5  # s of joint states before each push: the estimator's windows and noise


def _least_excess(ratio: np.ndarray, scaled: np.ndarray, reach: np.ndarray) -> float:
    """
    Least x with r / δ = (B / δ) e + s, |e_j| <= reach_j, |s_k| <= 1 + x (a linear program).

    Variables (e, x); minimise x subject to ±(r / δ - (B / δ) e) <= 1 + x.
    """
    from scipy.optimize import linprog

    n = scaled.shape[1]
    ones = np.ones((6, 1))
    constraints = np.vstack((np.hstack((-scaled, -ones)), np.hstack((scaled, -ones))))
    limits = np.concatenate((1.0 - ratio, 1.0 + ratio))
    found = linprog(np.r_[np.zeros(n), 1.0], A_ub=constraints, b_ub=limits,
                    bounds=[(-b, b) for b in reach] + [(None, None)], method='highs')
    if not found.success:
        raise RuntimeError(f'least excess: {found.message}')
    return float(found.x[-1])


def bounded_floors(plan: dict, rate: int = 1000, magnitudes=(1.0,)) -> dict:
    """
    Return the earliest latency from onset at which a sound immediate check can flag.

    The pushes are the DDS case's own (``plan``, ``rate``; 20 ms raised-cosine rise), as
    :func:`bench.dds.onset_floors` takes them: without sensor noise and exactly predicted,
    so the compensated wrench is the push's [F, P x F] alone, sampled at the driver's
    stamps, judged when it comes with the joint states stamped up to it (the node's
    timing: the newest one t0 at age a = t - t0 <= 2 ms).

    Derivation. The immediate check must not flag a contact-free wrench while the q̈ bound
    holds (its soundness: free motion gives no false event). A contact-free compensated
    wrench is r = B e + s: B = ∂L/∂q̈ at the newest joint state (6 × n), e the q̈ error of
    the causal estimate held to the wrench's stamp, s what sensor and model leave per axis,
    |s_k| <= δ_k (the nominal thresholds). The estimator guarantees e = e_m + e_n with
    |e_m,j| <= m_j + J a (m_j = J ∫|K|: ``joint_state_max_jerk`` J times the integral of
    its Peano kernel, exact since a jerk of ±J attains it; J a for holding q̈ over the age
    a) and the noise within 3σ_j‖w‖ in quadrature over the joints (σ_j‖w‖ its 1σ), an
    ellipsoid that holds the box |e_n,j| <= 3σ_j‖w‖ / sqrt(n). So every r in
    S = {B e + s : |e_j| <= m_j + J a + 3σ_j‖w‖ / sqrt(n), |s_k| <= δ_k} is contact-free
    for some motion within the bound, and no sound check may flag it: a sample is
    flaggable only where its least excess over S,
    x = min {x : r = B e + s, |e_j| <= m_j + J a + 3σ_j‖w‖ / sqrt(n), |s_k| <= δ_k (1 + x)}
    (a linear program, :func:`_least_excess`), is positive. S lies inside the detector's
    own set (which also has the held path's drift of q̇ and q), so this floor is never
    later than what the detector can do. m_j, σ_j‖w‖ and the window are the estimator's
    own on the driver's joint-state stream (encoder noise 2e-4 rad/s; the window has the
    least J ∫|K| + 3σ‖w‖, and the least-squares slope is within 4 % of the best linear
    causal weights there): the floor of this estimator's guarantee.

    A single sample never raises the flag, so the floor is the second sample of the first
    run of positive x (``two``: any decision rule that needs two samples), and with the
    detector's own sequential test on x (``rule``: its debounce and noise margin). Beside
    them ``detector``: the detector's own judgement of the same noise-free wrenches (its
    widened thresholds and q̈-error set), and ``nominal_rule``: the rule at the nominal
    thresholds with no q̈ bound at all (:func:`bench.dds.onset_floors`). The settled check
    cannot come sooner: it judges a sample once joint states reach its look-ahead L past
    it, so it flags no earlier than ``nominal_rule`` plus L (``settled``; L 22 ms on this
    stream). Over DDS add the transport (:data:`TRANSPORT_MS`).

    Parameters
    ----------
    plan : dict
        The DDS benchmark's plan (``warm``, ``gap``, ``measure``, ``push_measure``).
    rate : int
        Wrench rate, Hz.
    magnitudes : sequence of float
        Push sizes to evaluate, N.

    Returns
    -------
    dict
        magnitude (N) -> {'two', 'rule', 'detector', 'nominal_rule', 'settled': (k,) s from
        onset, per push in the schedule's order; 'onsets': (k,) s}; and 'lookahead' (s),
        'motion_bound' ((n,) m_j, the median over the joint states, rad/s²).

    """
    from collision_detector import config
    from collision_detector.detection import CollisionDetector, ErrorModel, ErrorSet, judge
    from collision_detector.joint_state import JointStateBuffer
    from collision_detector.model.description import description_from_params
    from collision_detector.model.dynamics import RobotDynamics
    from collision_detector.model.validation import load_params_file
    from collision_detector.sim.cell import CellConfig, SimulatedCell
    from collision_detector.sim.trajectory import MotionCycle

    from .dds_publisher import JOINT_STATE_RATE, push_schedule

    params = load_params_file(common.CONFIGS['paper'])
    dynamics = RobotDynamics(description_from_params(params))
    pipeline = config.read_pipeline_config(params)
    detection, jerk = pipeline.detection, pipeline.joint_state.max_jerk
    nominal = detection.thresholds
    names = dynamics.description.joint_names
    start = plan['warm'] + plan['gap']
    pushes = push_schedule(dynamics, MotionCycle(), start + 0.3,
                           start + plan['push_measure'].get(rate, plan['measure']))
    cell = SimulatedCell(dynamics, MotionCycle(), pushes,
                         CellConfig(wrench_rate=rate, joint_state_rate=JOINT_STATE_RATE))
    inscribed = 3.0 / np.sqrt(dynamics.n)
    floors: dict = {}
    lookaheads, motions = [], []
    for k, push in enumerate(pushes):
        if push.magnitude not in magnitudes:
            continue
        samples = cell.samples(push.onset - WARM, push.onset + 2.0 * push.rise)
        buffer = JointStateBuffer(names, pipeline.joint_state)
        bounds = []  # (t0, B, m, σ‖w‖) at each joint state from the onset's on
        for stamp, q, dq in zip(samples.joint_stamps.tolist(), samples.joint_positions,
                                samples.joint_velocities):
            buffer.add(stamp, names, q, dq)
            if stamp < push.onset - 1.0 / JOINT_STATE_RATE:
                continue
            state, why = buffer.causal()
            if state is None:
                raise RuntimeError(f'push {k}: {why}')
            motion = state.ddq_uncertainty - 3.0 * state.ddq_noise
            bounds.append((stamp, dynamics.acceleration_map(state.q), motion,
                           state.ddq_noise))
            motions.append(motion)
        lookaheads.append(buffer.lookahead)
        joint_stamps = np.array([b[0] for b in bounds])
        after = samples.wrench_stamps >= push.onset
        stamps = samples.wrench_stamps[after]
        force, point = samples.force[after], samples.point[after]
        on = samples.push_index[after] == k
        wrench = np.zeros((stamps.size, 6))
        wrench[on, :3] = force[on]
        wrench[on, 3:] = np.cross(point[on], force[on])
        excess, judged = [], []
        for stamp, sample in zip(stamps.tolist(), wrench):
            newest = int(joint_stamps.searchsorted(stamp, side='right')) - 1
            t0, acceleration, motion, noise = bounds[newest]
            held = jerk * (stamp - t0)
            # The noise's 3σ ellipsoid holds the box |n_j| <= 3σ_j / sqrt(n).
            excess.append(_least_excess(sample / nominal, acceleration / nominal[:, None],
                                        motion + held + inscribed * noise))
            # The detector's own judgement of it: thresholds widened by the whole bound
            # (the noise's 3σ in quadrature), its q̈-error set.
            sensitivity = np.abs(acceleration)
            widening = sensitivity @ (motion + held) + 3.0 * np.sqrt(
                (sensitivity * sensitivity) @ (noise * noise))
            model = ErrorModel(acceleration, nominal, motion, noise)
            judged.append(judge(sample, nominal + widening, nominal, detection.release_ratio,
                                lambda: ErrorSet(model, held=held), detection.set_margin)[0])
        excess = np.array(excess)
        beyond = np.flatnonzero((excess[:-1] > 0.0) & (excess[1:] > 0.0))
        two = stamps[beyond[0] + 1] - push.onset if beyond.size else np.nan
        entry = floors.setdefault(push.magnitude, {key: [] for key in (
            'two', 'rule', 'detector', 'nominal_rule', 'settled', 'onsets')})
        for key, values in (('rule', excess), ('nominal_rule', None), ('detector', judged)):
            detector, flagged = CollisionDetector(detection), np.nan
            for i, stamp in enumerate(stamps.tolist()):
                x = values[i] if values is not None else judge(
                    wrench[i], nominal, nominal, detection.release_ratio)[0]
                if detector.update(stamp, x, False):
                    flagged = stamp - push.onset
                    break
            entry[key].append(flagged)
        entry['two'].append(two)
        entry['settled'].append(entry['nominal_rule'][-1] + buffer.lookahead)
        entry['onsets'].append(push.onset)
    result = {m: {key: np.array(v) for key, v in entry.items()} for m, entry in floors.items()}
    result['lookahead'] = float(np.median(lookaheads))
    result['motion_bound'] = np.median(np.array(motions), axis=0)
    return result


def replay_case(plan: dict, rate: int = 1000, magnitudes=(1.0,)) -> list:
    """
    Replay the DDS push case's exact streams in-process with the node's timing, per push.

    The driver's streams (:func:`bench.dds_publisher.cell_streams`, noise included) go to a
    :class:`~collision_detector.pipeline.Pipeline` with the node's settings, in the order
    the driver publishes them, as the node handles them while it keeps up: each joint state
    when it comes (then :meth:`~collision_detector.pipeline.Pipeline.settle`), each wrench
    when it comes, judged with the joint states stamped up to it. Stamps are the offsets
    from the run's start (the wall clock's rounding of the node's stamps changes no flag).
    Besides the pipeline, two detectors take one stream each, the immediate excesses and
    the settled ones (when the settled stage judges them), to tell which stage flags.

    Returns
    -------
    list of dict
        Per push of the given sizes: 'magnitude' (N), 'onset' (s), 'flag' (ms from onset to
        the stamp of the first flagged sample), 'stage' ('immediate' or 'settled'),
        'settled' (ms at which the settled stream alone would flag: the wrench stamp after
        its evidence is complete), 'nominal' and 'widened' (ms: the first sample of the
        run ending at the flag whose compensated wrench lies beyond the nominal thresholds,
        and beyond the immediate check's widened ones or its q̈-error set).

    """
    import math

    from collision_detector import config
    from collision_detector.detection import CollisionDetector, judge
    from collision_detector.model.description import description_from_params
    from collision_detector.model.dynamics import RobotDynamics
    from collision_detector.model.validation import load_params_file
    from collision_detector.pipeline import Pipeline

    from .dds_publisher import cell_streams

    measure = plan['push_measure'].get(rate, plan['measure'])
    samples, offsets, kinds, index, keep, pushes, names = cell_streams(
        rate, plan['warm'], plan['gap'], measure, pushes=True)
    params = load_params_file(common.CONFIGS['paper'])
    settings = config.read_pipeline_config(params)
    detection = settings.detection
    nominal, ratio = detection.thresholds, detection.release_ratio
    pipeline = Pipeline(RobotDynamics(description_from_params(params)), settings)
    immediate_only, settled_only = CollisionDetector(detection), CollisionDetector(detection)

    def listener(stamp, compensated, widening):
        settled_only.update_settled(stamp, *judge(compensated, nominal + widening, nominal,
                                                  ratio))

    pipeline.settled.listener = listener
    stamps, wrenches = samples.wrench_stamps[keep], samples.wrenches[keep]
    judged = []  # (stamp, flag, immediate-only flag, settled-only flag, nominal, widened)
    for offset, kind, i in zip((offsets * 1e-9).tolist(), kinds.tolist(), index.tolist()):
        if kind == 0:
            pipeline.add_joint_state(offset, names, samples.joint_positions[i],
                                     samples.joint_velocities[i])
            pipeline.settle()
            continue
        stamp = float(stamps[i])
        result = pipeline.process(stamp, wrenches[i])
        if result.compensated is None:
            judged.append((stamp, result.collision, False, False, -math.inf, -math.inf))
            continue
        # Its immediate excess again, the q̈-error set included (the pipeline's state is
        # that of its judgement until the next joint state).
        widened, calm = judge(result.compensated, result.thresholds, nominal, ratio,
                              lambda: pipeline.predictor.error_set(stamp, nominal),
                              detection.set_margin)
        judged.append((stamp, result.collision, immediate_only.update(stamp, widened, calm),
                       settled_only.update(stamp, -math.inf, True),
                       judge(result.compensated, nominal, nominal, ratio)[0], widened))
    times = np.array([row[0] for row in judged])
    found = []
    for push in pushes:
        if push.magnitude not in magnitudes:
            continue
        first = int(times.searchsorted(push.onset))
        end = int(times.searchsorted(push.release))
        flag = next(j for j in range(first, end) if judged[j][1])
        alone = next((j for j in range(first, len(judged)) if judged[j][3]), None)
        runs = {}
        for column, key in ((4, 'nominal'), (5, 'widened')):
            j = flag
            while j > first and judged[j - 1][column] > 0.0:
                j -= 1
            runs[key] = 1e3 * (times[j] - push.onset)
        found.append(dict(magnitude=push.magnitude, onset=push.onset,
                          flag=1e3 * (times[flag] - push.onset),
                          stage='immediate' if judged[flag][2] else 'settled',
                          settled=(math.nan if alone is None
                                   else 1e3 * (times[alone] - push.onset)), **runs))
    return found


def main(argv=None) -> int:
    """Print the floors of the DDS benchmark's 1 kHz push case, and per push the replay's."""
    from . import dds

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help="the quick plan's pushes")
    parser.add_argument('--replay', action='store_true',
                        help='also replay the case in-process: per 1 N push, where the time goes')
    args = parser.parse_args(argv)
    plan = dds.QUICK if args.quick else dds.FULL
    magnitudes = (20.0, 5.0, 1.0)
    found = bounded_floors(plan, magnitudes=magnitudes)
    print(f"look-ahead {found['lookahead'] * 1e3:.1f} ms; causal bound's motion part "
          f"J ∫|K| per joint (median) {np.array2string(found['motion_bound'], precision=3)} "
          f'rad/s²; transport {TRANSPORT_MS} ms')
    columns = (('two', 'bounded, two samples'), ('rule', 'bounded, rule'),
               ('detector', "detector's own judgement, rule"), ('nominal_rule', 'nominal, rule'),
               ('settled', 'settled (nominal rule + L)'))
    print('push | pushes | ' + ' | '.join(f'{label}: median / max (ms)' for _, label in columns)
          + ' | bounded two + transport | bounded rule + transport')
    for magnitude in magnitudes:
        entry = found.get(magnitude)
        if entry is None:
            continue  # none of that size in the plan's pushes
        cells = [f'{np.median(entry[key]) * 1e3:.2f} / {np.max(entry[key]) * 1e3:.2f}'
                 for key, _ in columns]
        for key in ('two', 'rule'):
            total = entry[key] * 1e3 + TRANSPORT_MS
            cells.append(f'{np.median(total):.2f} / {np.max(total):.2f}')
        print(f"{magnitude:.0f} N | {len(entry['two'])} | " + ' | '.join(cells))
    if not args.replay or 1.0 not in found:
        return 0
    print('\n1 N pushes replayed (ms from onset) | nominal, widened: the first sample of the '
          "run that flags beyond the nominal thresholds, beyond the immediate check's | "
          'flag, stage | settled alone | floors: nominal rule, bounded rule, detector')
    entry = found[1.0]
    rows = replay_case(plan)
    for k, row in enumerate(rows):
        print(f"{k:2d} | {row['nominal']:5.2f} | {row['widened']:5.2f} | {row['flag']:5.2f} "
              f"{row['stage']} | {row['settled']:5.2f} | {entry['nominal_rule'][k] * 1e3:5.2f} "
              f"| {entry['rule'][k] * 1e3:5.2f} | {entry['detector'][k] * 1e3:5.2f}")
    flags = np.array([row['flag'] for row in rows])
    print(f'replay: median {np.median(flags):.2f}, max {np.max(flags):.2f} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
