"""
Estimation benchmark: q̈ estimators, the published compensated wrench at speed, rates, cost.

``python -m bench.run --only estimation`` writes the "Estimation" section. Everything runs
the ROS-free core on the simulated cell (true model; sensor noise 0.05 N and 0.002 N·m;
encoder noise 1e-6 rad and 2e-4 rad/s):

* the estimator table: the compensation error that each q̈ estimate alone leaves (the load
  at the estimated state minus the load at the true one, at the joint-state stamps) on the
  multi-sine motion, both robots, joint states at 100, 500 and 1000 Hz; the causal and
  centred slopes of the earlier code (20 ms, ±10 ms) beside the derived ones;
* the published compensated wrench (the settled stage's) on the multi-sine motion, on
  the seed's cycle at 1x, 2x and 3x its accelerations, on the 6-DOF arm's cycle and on the
  seed's robot at 2 rad/s² with 50 ms ramps (jerk steps at the ramps' corners), with the
  false events at the seed's thresholds;
* the latency of 100 N and 1 N pushes, the rates 50 Hz-1 kHz, and the estimator's cost.
"""

from dataclasses import replace
import time

from collision_detector.joint_state import fit_weights, JointStateBuffer, JointStateConfig
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import CellConfig, SimulatedCell, surface_push
from collision_detector.sim.trajectory import faster_cycle, MotionCycle, multi_sine, peak_jerk
import numpy as np

from . import common

ROBOTS = ('paper', 'six_dof')
RATES = (100.0, 500.0, 1000.0)
WARM_UP = 0.3  # s of each run left out (the noise estimate and the first windows)


def _motion(robot: str):
    """Return the multi-sine motion (three sinusoids per joint, 0.1-0.6 Hz, 1.2 rad/s)."""
    return multi_sine(np.zeros(common.dynamics(robot).n), seed=1)


def _slope_at(stamps, values, t, lo, hi, order):
    """Return value and slope at t of a polynomial fit to the samples in [lo, hi] (s)."""
    inside = slice(int(stamps.searchsorted(lo - 1e-9)),
                   int(stamps.searchsorted(hi + 1e-9, side='right')))
    weights = fit_weights(stamps[inside] - t, order)
    return weights[0] @ values[inside], weights[1] @ values[inside]


def _bound_before(stamps, values, t, window=0.02, gain=2.0):
    """
    Return the earlier code's causal bound on the worst joint at its newest sample, rad/s^2.

    Twice the change of the slope since the window before, 3σ of the fit, and max_jerk
    times half the window (the slope's lag).
    """
    inside = slice(int(stamps.searchsorted(t - window - 1e-9)), len(stamps))
    before = slice(int(stamps.searchsorted(t - 2.0 * window - 1e-9)),
                   int(stamps.searchsorted(t - window + 1e-9, side='right')))
    offsets = stamps[inside] - t
    weights = fit_weights(offsets, 1)
    slope = weights[1] @ values[inside]
    residual = values[inside] - (weights[0] @ values[inside] + offsets[:, None] * slope)
    spread = np.sqrt(np.sum(residual ** 2, axis=0) / (len(offsets) - 2)) \
        * np.linalg.norm(weights[1])
    previous = fit_weights(stamps[before] - t, 1)[1] @ values[before]
    bound = (gain * np.abs(slope - previous) + 3.0 * spread
             + JointStateConfig().max_jerk * 0.5 * window)
    return float(np.max(bound))


def _estimator_errors(robot: str, rate: float, seconds: float) -> dict:
    """Compensation error (6,) per estimator at the joint-state stamps, multi-sine motion."""
    dynamics = common.dynamics(robot)
    motion = _motion(robot)
    cell = SimulatedCell(dynamics, motion, (), CellConfig(joint_state_rate=rate))
    samples = cell.samples(0.0, seconds)
    stamps, q, dq = samples.joint_stamps, samples.joint_positions, samples.joint_velocities
    names = dynamics.description.joint_names
    buffer = JointStateBuffer(names, JointStateConfig(capacity=int(rate * seconds) + 8))
    errors = {key: [] for key in ('causal_before', 'causal', 'centred_before', 'centred')}
    bounds, bounds_before = [], []
    for k, t in enumerate(stamps):
        buffer.add(float(t), names, q[k], dq[k])
        if t < WARM_UP:
            continue
        truth = dynamics.sensor_wrench(*motion.state(float(t))).copy()
        state, _ = buffer.causal()
        errors['causal'].append(dynamics.sensor_wrench(state.q, state.dq, state.ddq) - truth)
        bounds.append(float(np.max(state.ddq_uncertainty)))
        value, slope = _slope_at(stamps[:k + 1], dq[:k + 1], t, t - 0.02, t, 1)
        errors['causal_before'].append(dynamics.sensor_wrench(q[k], value, slope) - truth)
        bounds_before.append(_bound_before(stamps[:k + 1], dq[:k + 1], t))
    lookahead = buffer.lookahead
    for k, t in enumerate(stamps):
        if t < WARM_UP or t + max(lookahead, 0.01) > stamps[-1]:
            continue
        truth = dynamics.sensor_wrench(*motion.state(float(t))).copy()
        state, _ = buffer.state_at(float(t), centred=True)
        errors['centred'].append(dynamics.sensor_wrench(state.q, state.dq, state.ddq) - truth)
        value, slope = _slope_at(stamps, dq, t, t - 0.01, t + 0.01, 2)
        errors['centred_before'].append(dynamics.sensor_wrench(q[k], value, slope) - truth)
    result = {key: np.array(value) for key, value in errors.items()}
    result['bound'] = float(np.median(bounds))
    result['bound_before'] = float(np.median(bounds_before))
    result['windows'] = buffer.windows
    return result


def _rms_max(errors: np.ndarray):
    """Worst axis RMS and max of force and moment: (F rms, F max, M rms, M max)."""
    rms = np.sqrt(np.mean(errors ** 2, axis=0))
    peak = np.max(np.abs(errors), axis=0)
    return float(rms[:3].max()), float(peak[:3].max()), float(rms[3:].max()), \
        float(peak[3:].max())


def _run(robot: str, motion, seconds: float, rate: float = 500.0, pushes=(),
         max_jerk: float = JointStateConfig().max_jerk):
    """Run the pipeline over a cell; return the judged samples, published wrenches, truth."""
    dynamics = common.dynamics(robot)
    config = common.pipeline_config(robot)
    config = replace(config, joint_state=JointStateConfig(max_jerk=max_jerk))
    pipeline = Pipeline(dynamics, config)
    nominal = np.concatenate((config.detection.force_threshold,
                              config.detection.torque_threshold))
    beyond = []
    # The settled check's own exceedances (beyond its widened thresholds), counted apart.
    pipeline.settled.listener = lambda stamp, compensated, widening: beyond.append(
        stamp) if stamp > WARM_UP and np.any(np.abs(compensated) > nominal + widening) else None
    cell = SimulatedCell(dynamics, motion, pushes, CellConfig(joint_state_rate=rate))
    judged, published, truth = [], [], {}
    joint_times, wrench_times = [], []
    for event in cell.run(seconds):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            started = time.perf_counter_ns()
            pipeline.add_joint_state(stamp, names, q, dq)
            settled = pipeline.settle()
            joint_times.append(time.perf_counter_ns() - started)
            published.extend(settled)
        else:
            _, stamp, wrench, sample_truth = event
            started = time.perf_counter_ns()
            result = pipeline.process(stamp, wrench)
            wrench_times.append(time.perf_counter_ns() - started)
            judged.append((stamp, result))
            published.extend(result.settled)
            truth[stamp] = sample_truth.wrench
    return {'judged': judged, 'published': published, 'truth': truth, 'pipeline': pipeline,
            'settled_beyond': len(beyond),
            'joint_us': np.array(joint_times) / 1e3, 'wrench_us': np.array(wrench_times) / 1e3}


def _published_errors(run) -> np.ndarray:
    """Return the published (settled) compensated wrench minus the true one, (k, 6)."""
    truth = run['truth']
    return np.array([wrench - truth[stamp] for stamp, wrench in run['published']
                     if stamp > WARM_UP])


def _immediate_errors(run) -> np.ndarray:
    truth = run['truth']
    return np.array([result.compensated - truth[stamp] for stamp, result in run['judged']
                     if stamp > WARM_UP and result.compensated is not None])


def _events(run, pushes=()) -> int:
    """Collision onsets after the warm-up outside every push (false events)."""
    return sum(1 for stamp, result in run['judged'] if stamp > WARM_UP and result.onset
               and not any(p.onset <= stamp <= p.release for p in pushes))


def _latencies(run, pushes):
    latencies = []
    for push in pushes:
        flagged = [stamp - push.onset for stamp, result in run['judged']
                   if result.collision and push.onset <= stamp <= push.release]
        latencies.append(flagged[0] if flagged else np.nan)
    return np.array(latencies)


def _estimator_table(quick: bool):
    rows, headline = [], {}
    seconds = 1.5 if quick else 10.0
    for robot in ROBOTS[:1] if quick else ROBOTS:
        for rate in RATES[1:2] if quick else RATES:
            result = _estimator_errors(robot, rate, seconds)
            windows = result['windows']
            labels = (
                ('causal_before', 'causal linear slope, 20 ms (before; its bound median '
                                  f'{common.fmt(result["bound_before"], 3)} rad/s²)'),
                ('causal', f'causal, derived: {windows.causal_samples} samples, order '
                           f'{windows.causal_order} (bound median '
                           f'{common.fmt(result["bound"], 3)} rad/s²)'),
                ('centred_before', 'centred, ±10 ms (before)'),
                ('centred', f'centred, derived: ±{1e3 * windows.lookahead:.0f} ms'))
            for key, label in labels:
                f_rms, f_max, m_rms, m_max = _rms_max(result[key])
                headline[f'{robot}/{rate:.0f}/{key}'] = (f_rms, m_rms)
                rows.append([common.ROBOT_LABELS[robot], f'{rate:.0f} Hz', label,
                             f'{common.fmt(f_rms, 3)} / {common.fmt(f_max, 2)}',
                             f'{common.fmt(m_rms, 4)} / {common.fmt(m_max, 3)}'])
    table = common.md_table(['robot', 'joint states', 'q̈ estimate',
                             'force RMS / max (N)', 'moment RMS / max (N·m)'], rows, 'lllrr')
    return table, headline


def _published_table(quick: bool):
    rows, headline = [], {}
    seconds = 2.0 if quick else 20.0
    default = JointStateConfig().max_jerk
    cases = [(robot, 'multi-sine', _motion(robot), default)
             for robot in (ROBOTS[:1] if quick else ROBOTS)]
    for factor in (1.0,) if quick else (1.0, 2.0, 3.0):
        cycle = faster_cycle(factor)
        # The jerk bound declared for the motion: its peak jerk, and not below the default.
        jerk = max(default, 1.05 * peak_jerk(cycle))
        cases.append(('paper', f"seed's cycle {factor:.0f}x", cycle, jerk))
    # Short ramps on a heavy arm (50 ms, jerk steps up to 48 rad/s³ at their corners), with
    # the default bound and with the motion's; the seed's robot at 2 rad/s² over 50 ms ramps.
    arm = common.SIX_DOF_CYCLE
    cases.append(('six_dof', "arm's cycle", arm, default))
    if not quick:
        cases.append(('six_dof', "arm's cycle", arm, 1.05 * peak_jerk(arm)))
        steep = MotionCycle(accelerations=(2.0, 2.0, 2.0))
        cases += [('paper', '2 rad/s², 0.05 s blend', steep, jerk)
                  for jerk in (default, 1.05 * peak_jerk(steep))]
    for robot, name, motion, jerk in cases:
        length = seconds if name in ('multi-sine', "arm's cycle") else (
            min(seconds, motion.period) if quick else 3 * motion.period)
        run = _run(robot, motion, length, max_jerk=jerk)
        published = _rms_max(_published_errors(run))
        immediate = _rms_max(_immediate_errors(run))
        events = _events(run)
        # The cases that differ by the bound alone name it in their key.
        key = name if name not in ("arm's cycle", '2 rad/s², 0.05 s blend') else (
            f'{name}, max_jerk {jerk:.0f}')
        headline[f'{robot}/{key}'] = {
            'published': published, 'immediate': immediate, 'events': events,
            'settled_beyond': run['settled_beyond'], 'seconds': length}
        rows.append([common.ROBOT_LABELS[robot], name, f'{length:.0f}', f'{jerk:.1f}',
                     f'{common.fmt(published[0], 3)} / {common.fmt(published[1], 2)}',
                     f'{common.fmt(published[2], 4)} / {common.fmt(published[3], 3)}',
                     f'{common.fmt(immediate[0], 3)} / {common.fmt(immediate[2], 4)}',
                     str(events), str(run['settled_beyond'])])
    table = common.md_table(
        ['robot', 'motion', 's', 'max_jerk', 'published F RMS / max (N)',
         'published M RMS / max (N·m)', 'immediate F / M RMS', 'false events',
         'settled samples beyond'], rows, 'llrrrrrrr')
    return table, headline


def _latency_table(quick: bool):
    dynamics = common.dynamics('paper')
    cycle = MotionCycle()
    onsets = (0.75, 1.5, 2.6) if quick else (
        0.5, 0.75, 1.5, 2.0, 2.6, 3.0, 3.9, 5.0, 6.0, 8.4)
    rows, headline = [], {}
    for magnitude in (100.0, 20.0, 1.0):
        pushes = [surface_push(dynamics, cycle, 2 + (k % 2), 1, 0.5, (0.3, 0.8, -0.5), onset,
                               magnitude=magnitude, duration=0.15)
                  for k, onset in enumerate(onsets)]
        run = _run('paper', cycle, onsets[-1] + 0.3, pushes=pushes)
        latency = 1e3 * _latencies(run, pushes)
        headline[f'{magnitude:.0f}'] = (float(np.nanmedian(latency)),
                                        common.finite_max(latency),
                                        int(np.sum(np.isnan(latency))))
        rows.append([f'{magnitude:.0f} N', str(len(pushes)),
                     common.fmt(float(np.nanmedian(latency)), 1),
                     common.fmt(common.finite_max(latency), 1),
                     str(int(np.sum(np.isnan(latency)))), str(_events(run, pushes))])
    table = common.md_table(['push (20 ms rise)', 'pushes', 'latency median (ms)',
                             'max (ms)', 'missed', 'false events'], rows)
    return table, headline


def _rates_table(quick: bool):
    dynamics = common.dynamics('paper')
    cycle = MotionCycle()
    onsets = (0.75, 1.5, 2.6, 3.9)
    rows, headline = [], {}
    for rate in (100.0, 500.0) if quick else (50.0, 100.0, 125.0, 250.0, 500.0, 1000.0):
        pushes = [surface_push(dynamics, cycle, 2, 1, 0.5, (0.3, 0.8, -0.5), onset,
                               magnitude=20.0, rise=0.005, duration=0.1) for onset in onsets]
        run = _run('paper', cycle, 4.2, rate=rate, pushes=pushes)
        windows = run['pipeline'].predictor.windows
        latency = 1e3 * _latencies(run, pushes)
        median_threshold = np.median([result.thresholds for stamp, result in run['judged']
                                      if stamp > WARM_UP and result.thresholds is not None],
                                     axis=0)
        headline[f'{rate:.0f}'] = {'lookahead': windows.lookahead,
                                   'latency_max': common.finite_max(latency),
                                   'events': _events(run, pushes)}
        rows.append([f'{rate:.0f} Hz', f'{windows.causal_samples} (order '
                     f'{windows.causal_order})', common.fmt(windows.causal_bound, 3),
                     f'{1e3 * windows.lookahead:.0f}',
                     f'{common.fmt(median_threshold[0], 2)} / '
                     f'{common.fmt(median_threshold[3], 3)}',
                     common.fmt(common.finite_max(latency), 1), str(_events(run, pushes))])
    table = common.md_table(['joint states', 'causal window (samples)', 'bound u (rad/s²)',
                             'look-ahead (ms)', 'immediate thresholds median fx / mx',
                             '20 N latency max (ms)', 'false events'], rows)
    return table, headline


def _cost_table(quick: bool):
    rows, headline = [], {}
    for robot in ROBOTS[:1] if quick else ROBOTS:
        run = _run(robot, _motion(robot), 1.0 if quick else 5.0)
        joint, wrench = run['joint_us'], run['wrench_us']
        # Per 1 kHz wrench sample: its own processing plus half a 500 Hz joint state.
        per_sample = np.median(wrench) + 0.5 * np.median(joint)
        headline[robot] = {'joint_state': float(np.median(joint)),
                           'per_sample': float(per_sample)}
        rows.append([common.ROBOT_LABELS[robot], common.fmt(float(np.median(joint)), 0),
                     common.fmt(common.percentile(joint, 99), 0),
                     common.fmt(float(np.median(wrench)), 0),
                     common.fmt(float(per_sample), 0)])
    table = common.md_table(['robot', 'add_joint_state + settle median (µs)', 'p99 (µs)',
                             'process median (µs)', 'per wrench sample median (µs)'], rows)
    return table, headline


def run(out, figures, facts, quick: bool = False) -> dict:
    """Run the estimation benchmark; return its markdown and headline figures."""
    estimators, estimator_headline = _estimator_table(quick)
    published, published_headline = _published_table(quick)
    latency, latency_headline = _latency_table(quick)
    rates, rates_headline = _rates_table(quick)
    cost, cost_headline = _cost_table(quick)
    markdown = '\n'.join([
        '## Estimation: q̈, the published compensated wrench, rates and lag\n',
        'How q̈ is estimated and what is published when: `doc/estimation.md`. True model; '
        'sensor noise 0.05 N and 0.002 N·m per axis; encoder noise 1e-6 rad and 2e-4 rad/s; '
        'wrenches at 1 kHz; the first 0.3 s of each run left out. "RMS" and "max" are those '
        'of the worst axis.\n',
        '### The q̈ estimators: compensation error alone, multi-sine motion\n',
        'At every joint-state stamp: the load at the estimated state minus the load at the '
        "true state (no sensor noise in it). 'Before': the earlier code's least-squares "
        'slopes (causal over the newest 20 ms, centred over ±10 ms); "derived": the windows '
        "chosen from the stream's measured rate and noise.\n",
        estimators,
        '\n### The published compensated wrench\n',
        "`~/compensated_wrench` is the settled stage's: minus the true external wrench "
        "(zero here: no contact), sensor noise included. The issue's goal on the "
        'multi-sine motion: RMS ≤ 0.06 N and ≤ 0.012 N·m. "immediate": the causal '
        'compensation the immediate check judges. `max_jerk`: the jerk bound configured for '
        "the motion (the faster cycles' peak jerk is 2 a / blend, 2x and 3x the seed's "
        "17.5 rad/s³; the arm's cycle 48 rad/s³, the 2 rad/s² cycle 80 rad/s³). False events "
        "at the seed's thresholds (0.4923 N, 0.05 N·m, both robots); 'settled samples beyond': "
        'the samples the settled check found beyond its own widened thresholds (where it is '
        "0, every false event is the immediate check's: a motion beyond `max_jerk`).\n",
        published,
        "\n### Detection latency, paper robot, seed's cycle, 500 Hz\n",
        'Pushes into link 2 or 3 across the cycle (moving, braking, holding), raised-cosine '
        'rise of 20 ms; latency from onset to the flag.\n',
        latency,
        "\n### Joint-state rates, paper robot, seed's cycle\n",
        'Four 20 N hits (5 ms rise) per run; the windows as derived at the end of the run.\n',
        rates,
        '\n### Cost of the estimator\n',
        'Multi-sine motion at 500 Hz joint states; every call timed alone on this shared '
        'machine.\n',
        cost, ''])
    return {'markdown': markdown,
            'headline': {'estimators': estimator_headline, 'published': published_headline,
                         'latency': latency_headline, 'rates': rates_headline,
                         'cost': cost_headline}}
