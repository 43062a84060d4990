"""
Calibration: identification from a recording, then the detector on held-out motion.

Headline, per robot: a prior whose link masses, centres of mass and inertias (and base
part) are off by ±20 %, a sensor bias, the cell's noise; the cell runs the trajectory the
``excitation`` tool writes with its defaults (a Fourier series optimised for the
identification's condition number within ±1.5 rad, 1 rad/s, 2 rad/s^2, 120 s), and the
links and the bias are identified from it as ``identify`` does. The detector then runs over
long held-out free motion (the robot's seed-like cycle, other noise) at the params file's
(the seed's) thresholds, with the prior, the identified and the exact model. Then
``tune_thresholds`` (the tool itself, on a bag) tunes the thresholds for 1 false event per
hour from one held-out recording; they are judged on another one and on pushes of a few
newtons. Below the headline, the same identification from ±1/5/10/20 % prior error,
against the recording's length and the sensor noise, on shorter held-out motion.
"""

import contextlib
import dataclasses
import io
from pathlib import Path
import tempfile
import time

from collision_detector import config
from collision_detector.bag import write_bag
from collision_detector.identification import identify_links, offline_states, one_blas_thread
from collision_detector.identification import inertia_values
from collision_detector.joint_state import JointStateConfig
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import CellConfig, Push, SimulatedCell
from collision_detector.sim.model_error import perturbed_params
from collision_detector.tools import cli, excitation as excitation_tool, tune_thresholds
import numpy as np

from . import common

BIAS = (0.3, -0.2, 1.5, 0.02, -0.03, 0.01)
LEVELS = (0.01, 0.05, 0.10, 0.20)
LENGTHS = (10.0, 60.0, 300.0)
NOISES = (0.02, 0.2)  # σ_f, N (0.05 is the prior-error sweep's); σ_m = σ_f / 25 N m
SIGMA_F = 0.05
HEADLINE_LEVEL = 0.20
RECORDING = 120.0     # s, the headline's identification recording
LONG = 3600.0         # s, the headline's held-out free motion with the identified model
FLOOR = 300.0         # s, the exact model on the same motion (its first FLOOR seconds)
BEFORE = 60.0         # s, the prior on it
TUNE = 300.0          # s, the recording tune_thresholds tunes on
JUDGE = 600.0         # s, the other recording the tuned thresholds are judged on
TARGET_RATE = 1.0     # false events per hour asked of tune_thresholds
PUSH_FORCES = (2.0, 3.0, 5.0)  # N
PUSHES = 8            # per force: half at the tip link, half at the middle link
SWEEP_HELD_OUT = 20.0
GOAL = 1.1            # free-motion RMS within 10 % of the floor
# The blended bang-bang cycle's jerk is 2 a / blend at its middle step; a careful integrator
# runs a program within the jerk the detector is told (joint_state_max_jerk, default 20
# rad/s^3): a cycle above it gets blends that bring its jerk to 80 % of it.
JERK_SHARE = 0.8
EPOCH = 1000.0


def held_out_cycle(robot: str):
    """Return the held-out motion: the robot's cycle, blended to stay within the jerk bound."""
    cycle = common.cycle(robot)
    if cycle_jerk(cycle) <= JointStateConfig().max_jerk:
        return cycle
    blend = 2.0 * max(cycle.accelerations) / (JERK_SHARE * JointStateConfig().max_jerk)
    return dataclasses.replace(cycle, blend=blend)


def cycle_jerk(cycle) -> float:
    """Return a blended cycle's largest joint jerk, rad/s^3."""
    return 2.0 * max(cycle.accelerations) / cycle.blend


def excitation(robot: str):
    """
    Run the ``excitation`` tool's optimisation with its default arguments.

    Returns
    -------
    (ExcitationTrajectory, float)
        The trajectory a user would send, and its condition number.

    """
    one_blas_thread()
    args = excitation_tool.parser().parse_args(
        ['--params', str(common.CONFIGS[robot]), '--out', 'unused'])
    found, condition, _ = excitation_tool.trajectory(args)
    return found, condition


def _with_bias(params: dict, bias) -> dict:
    out = dict(params)
    out['sensor.bias'] = [float(v) for v in bias]
    return out


def _free_motion(robot: str, model_params: dict, cell_config: CellConfig, seconds: float,
                 pushes=()) -> dict:
    """
    Held-out motion through the detector with a model (its ``sensor.bias`` included).

    Returns
    -------
    dict
        ``rms`` (6,) of what ``~/compensated_wrench`` publishes (the settled compensated
        wrench), N and N m; ``onsets`` the stamps of collision onsets, s; ``seconds``.

    """
    truth = common.dynamics(robot)
    cycle = held_out_cycle(robot)
    cell = SimulatedCell(truth, cycle, pushes, config=cell_config)
    settings = config.read_pipeline_config(model_params)
    pipeline = Pipeline(RobotDynamics(config.read_description(model_params)), settings)
    start = 2.0 * cycle.period  # other states than the identification's
    squares, count, onsets = np.zeros(6), 0, []
    for event in cell.run(start + seconds, t_start=start):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, () if dq is None else dq)
            settled = pipeline.settle()
        else:
            result = pipeline.process(event[1], event[2])
            settled = result.settled
            if result.onset:
                onsets.append(event[1])
        for _, compensated in settled:
            squares += np.square(compensated)
            count += 1
    return {'rms': np.sqrt(squares / max(count, 1)), 'onsets': onsets, 'seconds': seconds,
            'start': start}


def _identify(robot: str, level: float, trajectory, noise: CellConfig, seed: int):
    """Identify from the cell running ``trajectory``; return (params, fit, seconds)."""
    params = dict(common.params(robot))
    truth = common.dynamics(robot)
    cell = dataclasses.replace(noise, bias=BIAS, seed=seed)
    samples = SimulatedCell(truth, trajectory, config=cell).samples(0.0, trajectory.duration)
    prior = perturbed_params(params, level, seed)
    prior_dynamics = RobotDynamics(config.read_description(prior))
    started = time.perf_counter()
    motion = offline_states(samples.joint_stamps, samples.joint_positions,
                            samples.wrench_stamps, samples.wrenches)
    fit, links = identify_links(prior_dynamics, motion, np.zeros(6))
    seconds = time.perf_counter() - started
    identified = _with_bias(prior, fit.bias)
    identified['links.mass'] = [link.mass for link in links]
    identified['links.com'] = [float(v) for link in links for v in link.com]
    identified['links.inertia'] = [v for link in links for v in inertia_values(link.inertia)]
    return prior, identified, fit, seconds


def _sigma(noise: CellConfig) -> np.ndarray:
    return np.repeat([noise.force_noise, noise.moment_noise], 3)


def case(robot: str, level: float, length: float, sigma_f: float, seed: int, trajectory,
         held_out: float) -> dict:
    """One identification of the sweeps and its before/after figures."""
    noise = CellConfig(force_noise=sigma_f, moment_noise=sigma_f / 25.0)
    one_blas_thread()
    prior, identified, fit, seconds = _identify(
        robot, level, dataclasses.replace(trajectory, duration=length), noise, seed)
    cell = dataclasses.replace(noise, bias=BIAS, seed=seed + 1000)
    runs = {name: _free_motion(robot, model, cell, held_out) for name, model in (
        ('before', _with_bias(prior, BIAS)), ('after', identified),
        ('exact', _with_bias(common.params(robot), BIAS)))}
    sigma = _sigma(noise)
    out = {'robot': robot, 'level': level, 'length': length, 'sigma_f': sigma_f,
           'seconds': seconds, 'identified': fit.identified,
           'parameters': int(fit.determined.size), 'condition': fit.condition,
           'held_out': held_out}
    for name, run in runs.items():
        out[name] = (run['rms'] / sigma).tolist()
        out[f'{name}_events'] = len(run['onsets'])
    return out


def _push_runs(robot: str, params: dict, noise: CellConfig, seed: int) -> dict:
    """Pushes of a few newtons at the tip link and the middle link: how many are found."""
    n = len(params['joint_names'])
    rng = np.random.default_rng([seed, 31])
    start = 2.0 * held_out_cycle(robot).period
    found = {}
    for force in PUSH_FORCES:
        pushes = tuple(Push(link=n if k % 2 == 0 else (n + 1) // 2, point=np.zeros(3),
                            direction=rng.normal(size=3), onset=start + 1.0 + 2.3 * k,
                            magnitude=force, duration=0.5)
                       for k in range(PUSHES))
        run = _free_motion(robot, params, dataclasses.replace(noise, seed=seed + int(force)),
                           2.3 * PUSHES + 1.0, pushes)
        onsets = np.asarray(run['onsets'])
        hits = [bool(np.any((onsets >= p.onset) & (onsets <= p.onset + p.duration)))
                for p in pushes]
        found[force] = {'tip': sum(hits[0::2]), 'middle': sum(hits[1::2]),
                        'each': PUSHES // 2}
    return found


def _tune(robot: str, identified: dict, noise: CellConfig, seed: int, seconds: float):
    """Run tune_thresholds on a bag of held-out motion; return its results and output."""
    cycle = held_out_cycle(robot)
    start = 2.0 * cycle.period
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / 'identified.yaml').write_text(cli.dump_params(identified, 'identified'),
                                             encoding='utf-8')
        cell = SimulatedCell(common.dynamics(robot), cycle, config=noise)
        write_bag(tmp / 'tune', cell.run(start + seconds, t_start=start), 'mcap',
                  time_offset=EPOCH)
        args = tune_thresholds.parser().parse_args(
            [str(tmp / 'tune'), '--params', str(tmp / 'identified.yaml'), '--out',
             str(tmp / 'tuned.yaml'), '--false-alarms-per-hour', str(TARGET_RATE)])
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            tuning, forces = tune_thresholds.tune(args)
        tuned = cli.read_params(tmp / 'tuned.yaml')
    return tuned, tuning, forces, printed.getvalue()


def headline(robot: str, trajectory, condition: float, long: float, tune: float,
             judge: float, seed: int = 1) -> dict:
    """Run a robot's headline case: identification, long held-out, thresholds tuned."""
    one_blas_thread()
    noise = CellConfig(force_noise=SIGMA_F, moment_noise=SIGMA_F / 25.0)
    prior, identified, fit, seconds = _identify(robot, HEADLINE_LEVEL, trajectory, noise,
                                                seed)
    held = dataclasses.replace(noise, bias=BIAS, seed=seed + 1000)
    after = _free_motion(robot, identified, held, long)
    exact = _free_motion(robot, _with_bias(common.params(robot), BIAS), held,
                         min(FLOOR, long))
    before = _free_motion(robot, _with_bias(prior, BIAS), held, min(BEFORE, long))
    tuned, tuning, forces, printed = _tune(
        robot, identified, dataclasses.replace(noise, bias=BIAS, seed=seed + 2000), seed, tune)
    judged = _free_motion(robot, tuned, dataclasses.replace(noise, bias=BIAS, seed=seed + 3000),
                          judge)
    pushes = _push_runs(robot, tuned, dataclasses.replace(noise, bias=BIAS), seed + 4000)
    sigma = _sigma(noise)
    cycle = held_out_cycle(robot)
    return {'robot': robot, 'condition': condition, 'fit_condition': fit.condition,
            'seconds': seconds, 'identified': fit.identified,
            'parameters': int(fit.determined.size), 'samples': fit.samples,
            'before': (before['rms'] / sigma).tolist(), 'after': (after['rms'] / sigma).tolist(),
            'exact': (exact['rms'] / sigma).tolist(),
            'before_events': len(before['onsets']), 'after_events': len(after['onsets']),
            'exact_events': len(exact['onsets']), 'long': long,
            'floor_seconds': exact['seconds'], 'before_seconds': before['seconds'],
            'blend': cycle.blend, 'jerk': cycle_jerk(cycle),
            'thresholds': tuning.thresholds.tolist(), 'expected_rate': tuning.rate,
            'tune_seconds': tune, 'judge_seconds': judge,
            'judged_events': len(judged['onsets']),
            'judged_rms': (judged['rms'] / sigma).tolist(),
            'forces': {where: list(values) for where, values in forces.items()},
            'pushes': pushes, 'tool_output': printed}


def _task(kind: str, *args):
    """Dispatch a pool task (the headline cases and the sweeps share one pool)."""
    return headline(*args) if kind == 'headline' else case(*args)


def _ratio(values, floor) -> float:
    return float(max(np.asarray(values) / np.asarray(floor)))


def _groups(values) -> str:
    """Worst force axis and worst moment axis of per-axis ratios: 'F / M'."""
    values = np.asarray(values)
    return f'{values[:3].max():.2f} / {values[3:].max():.2f}'


def _rate(events: int, seconds: float) -> str:
    """Events per hour; with none, the 95 % upper bound 3 / T."""
    if events == 0:
        bound = 3.0 * 3600.0 / seconds
        return f'0 (< {bound:.0f} at 95 %)' if bound >= 10 else f'0 (< {bound:.2g} at 95 %)'
    return f'{3600.0 * events / seconds:.0f} ({events} in {_span(seconds)})'


def _span(seconds: float) -> str:
    return f'{seconds:.0f} s' if seconds < 120.0 else f'{seconds / 60.0:.0f} min'


def _headline_markdown(results) -> list:
    rows = []
    for r in results:
        rows.append([common.ROBOT_LABELS[r['robot']], f"{r['condition']:.3g}",
                     f"{r['identified']} / {r['parameters']}", f"{r['seconds']:.1f}",
                     _groups(r['before']), _groups(r['after']), _groups(r['exact']),
                     f"{_ratio(r['after'], r['exact']):.2f}",
                     _span(r['long']), _rate(r['after_events'], r['long']),
                     _rate(r['exact_events'], r['floor_seconds']),
                     _rate(r['before_events'], r['before_seconds'])])
    lines = [common.md_table(
        ['robot', 'excitation cond.', 'directions identified', 'identification, s',
         'RMS / σ before (F / M)', 'RMS / σ after (F / M)', 'RMS / σ exact model (F / M)',
         'RMS after / exact (worst axis)', 'held-out', 'false events/h after',
         'false events/h exact model', 'false events/h before'], rows)]
    lines.append('\nHeld-out motion: ' + '; '.join(
        f"{common.ROBOT_LABELS[r['robot']]}: its cycle with {1e3 * r['blend']:.0f} ms "
        f"blends (peak jerk {r['jerk']:.1f} rad/s³, within the default "
        f'`joint_state_max_jerk` {JointStateConfig().max_jerk:g})' for r in results)
        + '; default configuration otherwise. The exact model ran over the first '
        f'{_span(results[0]["floor_seconds"])} of it, the prior over the first '
        f'{_span(results[0]["before_seconds"])}.')
    rows = []
    for r in results:
        t = r['thresholds']
        pushes = ', '.join(f"{force:g} N {p['tip']}/{p['each']} + {p['middle']}/{p['each']}"
                           for force, p in sorted(r['pushes'].items(), key=lambda i: float(i[0])))
        rows.append([common.ROBOT_LABELS[r['robot']],
                     ', '.join(f'{v:.3f}' for v in t[:3]), ', '.join(f'{v:.4f}' for v in t[3:]),
                     f"{r['expected_rate']:.2g}",
                     f"{_span(r['judge_seconds'])}: "
                     + _rate(r['judged_events'], r['judge_seconds']),
                     '{:.2f} / {:.2f}'.format(*r['forces']['tip']),
                     '{:.2f} / {:.2f}'.format(*r['forces']['middle of the arm']), pushes])
    lines += [f'\n### Thresholds tuned for {TARGET_RATE:g} false event per hour\n',
              '`tune_thresholds BAG --params identified.yaml --out tuned.yaml '
              f'--false-alarms-per-hour {TARGET_RATE:g}` on a bag of '
              f"{_span(results[0]['tune_seconds'])} of held-out motion (other noise), "
              'judged on another recording and on pushes during the cycle (half at the tip '
              "link's origin, half at the middle link's, random directions, 0.5 s each): "
              "found at tip + middle. Smallest force flagged (the tool's figures, the "
              "recording's middle pose): easiest direction / any direction.\n",
              common.md_table(['robot', 'δ_f (x, y, z), N', 'δ_m (x, y, z), N m',
                               'expected /h', 'false events on the other recording',
                               'smallest at tip, N', 'smallest mid-arm, N', 'pushes found'],
                              rows)]
    for r in results:
        lines += [f"\n`tune_thresholds` output, {common.ROBOT_LABELS[r['robot']]}:\n",
                  '```', r['tool_output'].strip().split('\nwrote ')[0], '```']
    return lines


def run(out, figures, facts: dict, quick: bool = False, jobs: int = 2) -> dict:
    """Run the headline and the sweeps; return the section's markdown and headline figures."""
    robots = ('paper', 'six_dof')
    levels = (0.05, 0.20) if quick else LEVELS
    lengths = (10.0, 30.0) if quick else LENGTHS
    noises = (SIGMA_F,) if quick else NOISES
    default_length = 30.0 if quick else RECORDING
    long, tune, judge = (60.0, 60.0, 60.0) if quick else (LONG, TUNE, JUDGE)
    held_out = SWEEP_HELD_OUT
    trajectories = {robot: excitation(robot) for robot in robots}

    def trajectory(robot, length=default_length):
        return dataclasses.replace(trajectories[robot][0], duration=length)

    tasks = [('headline', robot, trajectory(robot), trajectories[robot][1], long, tune, judge)
             for robot in robots]
    tasks += [('case', robot, level, default_length, SIGMA_F, 1, trajectory(robot), held_out)
              for robot in robots for level in levels]
    tasks += [('case', robot, HEADLINE_LEVEL, length, SIGMA_F, 2, trajectory(robot), held_out)
              for robot in robots for length in lengths]
    tasks += [('case', robot, HEADLINE_LEVEL, default_length, sigma, 3, trajectory(robot),
               held_out) for robot in robots for sigma in noises]
    results = common.run_tasks(_task, tasks, jobs)
    heads, results = results[:len(robots)], results[len(robots):]
    by_level = results[:len(robots) * len(levels)]
    by_length = results[len(by_level):len(by_level) + len(robots) * len(lengths)]
    by_noise = results[len(by_level) + len(by_length):]

    def row(r, key):
        return [common.ROBOT_LABELS[r['robot']], key(r), _groups(r['exact']),
                f"{_ratio(r['before'], r['exact']):.2f}", _rate(r['before_events'], held_out),
                f"{_ratio(r['after'], r['exact']):.2f}", _groups(r['after']),
                _rate(r['after_events'], held_out), _rate(r['exact_events'], held_out),
                f"{r['identified']} / {r['parameters']}", f"{r['seconds']:.1f}"]

    header = ['robot', '', 'RMS / σ exact model (F / M)', 'RMS / floor before',
              'false events/h before', 'RMS / floor after', 'RMS / σ after (F / M)',
              'false events/h after', 'false events/h exact model', 'directions identified',
              'identification, s']
    sigma_goal = {r['robot']: max(r['after']) <= GOAL for r in heads}
    floor_goal = {r['robot']: _ratio(r['after'], r['exact']) <= GOAL for r in heads}
    quiet = {r['robot']: r['after_events'] == 0 for r in heads}

    def verdict(met):
        return 'met' if met else 'NOT met'

    lines = ['## Calibration\n',
             __doc__.strip().split('\n\n', 1)[1].replace('\n', ' ') + '\n',
             'σ is the sensor noise per axis (σ_f for the forces, σ_m = σ_f / 25 for the '
             'moments); "F / M": the worst force axis and the worst moment axis of the '
             "published compensated wrench's free-motion RMS over σ. The floor is the exact "
             "model's RMS on the same motion (sensor noise plus what the acceleration "
             "estimate leaves); RMS / floor is the worst axis. Thresholds: the params file's "
             '(δ_f 0.4923 N, δ_m 0.05 N m); "before" is the prior with the sensor\'s true '
             'bias (its offset tared away). With no false event in T seconds the rate is '
             'given with its 95 % upper bound 3 / T.\n',
             f'### Headline: ±{100 * HEADLINE_LEVEL:.0f} % prior, {default_length:.0f} s of '
             f"the excitation tool's trajectory, σ_f {SIGMA_F:g} N\n"]
    lines += _headline_markdown(heads)
    lines.append('\n**Goals** (±20 % prior, 2-minute recording). Free-motion RMS within '
                 "10 % of the sensor noise σ (the issue's words): " + ', '.join(
                     f"{common.ROBOT_LABELS[r['robot']]} {verdict(sigma_goal[r['robot']])} "
                     f"(worst axis {max(r['after']):.2f} σ; the exact model itself "
                     f"{max(r['exact']):.2f} σ)" for r in heads)
                 + ". Within 10 % of the exact model's RMS (all identification can do): "
                 + ', '.join(f"{common.ROBOT_LABELS[r['robot']]} "
                             f"{verdict(floor_goal[r['robot']])} "
                             f"({_ratio(r['after'], r['exact']):.2f})" for r in heads)
                 + ". No false event at the seed's thresholds: " + ', '.join(
                     f"{common.ROBOT_LABELS[r['robot']]} {verdict(quiet[r['robot']])} "
                     f"({_rate(r['after_events'], r['long'])} over {_span(r['long'])})"
                     for r in heads)
                 + ". Where the exact model is above σ, the excess is the encoders' noise "
                 "through the settled q̇ and q̈ estimates times the arm's inertia (without "
                 'encoder noise the exact model is within 1.2 σ on both robots), not the '
                 'model: no identification removes it.\n')
    lines += [f'\n### Prior error ({default_length:.0f} s recording, σ_f {SIGMA_F:g} N)\n',
              f'Held-out motion {held_out:.0f} s per case (a rate of 0 is then below '
              f'{3.0 * 3600.0 / held_out:.0f} per hour at 95 %, no more).\n',
              common.md_table(['robot', 'prior error'] + header[2:],
                              [row(r, lambda r: f"±{100 * r['level']:.0f} %")
                               for r in by_level]),
              f'\n### Recording length (±{100 * HEADLINE_LEVEL:.0f} % prior, σ_f {SIGMA_F:g} N)\n',
              common.md_table(['robot', 'recording'] + header[2:],
                              [row(r, lambda r: f"{r['length']:.0f} s") for r in by_length]),
              f'\n### Sensor noise (±{100 * HEADLINE_LEVEL:.0f} % prior, {default_length:.0f} s '
              'recording)\n',
              common.md_table(['robot', 'σ_f, N'] + header[2:],
                              [row(r, lambda r: f"{r['sigma_f']:.2f}") for r in by_noise])]
    lines.append('\nIdentification time: offline states and the fit, OpenBLAS on one thread '
                 'as the tools run it (on this shared machine two OpenBLAS threads made the '
                 'same fits up to 20× slower; see doc/calibration.md).\n')
    headline_figures = {
        'goal_met': all(sigma_goal.values()) and all(quiet.values()),
        'after_ratio': {r['robot']: _ratio(r['after'], r['exact']) for r in heads},
        'before_ratio': {r['robot']: _ratio(r['before'], r['exact']) for r in heads},
        'seconds': {r['robot']: r['seconds'] for r in heads},
        # The raw figures, kept in sections/calibration.json.
        'results': heads + list(results)}
    return {'markdown': '\n'.join(lines) + '\n', 'headline': headline_figures,
            'results': heads + list(results)}
