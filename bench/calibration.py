"""
Calibration: the model-error sweep again, with identification from a recording.

For each robot, a prior whose link masses, centres of mass and inertias (and base part) are
off by ±1/5/10/20 % identifies the links and the sensor bias from collision-free excitation
of the simulated cell (random Fourier motion within limits, a sensor bias, the cell's
noise); the detector then runs over 20 s of held-out free motion (the robot's seed-like
cycle, other noise) with the prior and with the identified model, at the params file's
(the seed's) thresholds: free-motion RMS of the compensated wrench the node publishes
against its floor (the same detector with the exact model: sensor noise plus what the
acceleration estimate leaves), and false collision events per hour. Then the same from
±20 % against the recording's length and the sensor noise, and the identification's time
(offline states and fit).
"""

import dataclasses
import time

from collision_detector import config
from collision_detector.excitation import random_trajectory, symmetric_limits
from collision_detector.identification import identify_links, offline_states
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import CellConfig, SimulatedCell
from collision_detector.sim.model_error import perturbed_params
import numpy as np

from . import common

BIAS = (0.3, -0.2, 1.5, 0.02, -0.03, 0.01)
LEVELS = (0.01, 0.05, 0.10, 0.20)
LENGTHS = (10.0, 60.0, 300.0)
NOISES = (0.02, 0.2)  # σ_f, N (0.05 is the prior-error sweep's); σ_m = σ_f / 25 N m
HELD_OUT = 20.0
GOAL = 1.1  # free-motion RMS within 10 % of the floor


def _free_motion(robot: str, model_params: dict, bias, cell_config: CellConfig,
                 seconds: float) -> tuple:
    """
    Held-out free motion through the detector with a model.

    Returns
    -------
    (numpy.ndarray, float)
        RMS (6,) of what ``~/compensated_wrench`` publishes (the settled compensated
        wrench), N and N m, and the false collision events per hour.

    """
    truth = common.dynamics(robot)
    cell = SimulatedCell(truth, common.cycle(robot), config=cell_config)
    settings = dataclasses.replace(config.read_pipeline_config(model_params),
                                   bias=np.asarray(bias, dtype=float))
    pipeline = Pipeline(RobotDynamics(config.read_description(model_params)), settings)
    start = 2.0 * common.cycle(robot).period  # other states than the identification's
    published, onsets = [], 0
    for event in cell.run(start + seconds, t_start=start):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, () if dq is None else dq)
            published.extend(c for _, c in pipeline.settle())
        else:
            result = pipeline.process(event[1], event[2])
            published.extend(c for _, c in result.settled)
            onsets += result.onset
    rms = np.sqrt(np.mean(np.square(published), axis=0))
    return rms, 3600.0 * onsets / seconds


def case(robot: str, level: float, length: float, sigma_f: float, seed: int) -> dict:
    """One identification and its before/after figures."""
    params = dict(common.params(robot))
    n = len(params['joint_names'])
    noise = CellConfig(force_noise=sigma_f, moment_noise=sigma_f / 25.0)
    identification_cell = dataclasses.replace(noise, bias=BIAS, seed=seed)
    truth = common.dynamics(robot)
    motion = random_trajectory(symmetric_limits(n, 1.5, 1.0, 2.0), duration=length,
                               seed=seed)
    samples = SimulatedCell(truth, motion, config=identification_cell).samples(0.0, length)
    prior = perturbed_params(params, level, seed)
    prior_dynamics = RobotDynamics(config.read_description(prior))
    started = time.perf_counter()
    motion_states = offline_states(samples.joint_stamps, samples.joint_positions,
                                   samples.wrench_stamps, samples.wrenches)
    fit, links = identify_links(prior_dynamics, motion_states, np.zeros(6))
    seconds = time.perf_counter() - started
    identified = dict(prior)
    identified['links.mass'] = [link.mass for link in links]
    identified['links.com'] = [float(v) for link in links for v in link.com]
    identified['links.inertia'] = [float(v) for link in links
                                   for v in (link.inertia[0, 0], link.inertia[0, 1],
                                             link.inertia[0, 2], link.inertia[1, 1],
                                             link.inertia[1, 2], link.inertia[2, 2])]
    held_out = dataclasses.replace(noise, bias=BIAS, seed=seed + 1000)
    floor = np.repeat([noise.force_noise, noise.moment_noise], 3)
    # Before: the prior as a user has it, its constant offset tared away (a tare is what
    # the node offers without identification).
    before_rms, before_fa = _free_motion(robot, prior, BIAS, held_out, HELD_OUT)
    after_rms, after_fa = _free_motion(robot, identified, fit.bias, held_out, HELD_OUT)
    exact_rms, exact_fa = _free_motion(robot, params, BIAS, held_out, HELD_OUT)
    return {'robot': robot, 'level': level, 'length': length, 'sigma_f': sigma_f,
            'before': (before_rms / floor).tolist(), 'after': (after_rms / floor).tolist(),
            'exact': (exact_rms / floor).tolist(),
            'before_fa': before_fa, 'after_fa': after_fa, 'exact_fa': exact_fa,
            'seconds': seconds,
            'identified': fit.identified, 'parameters': int(fit.determined.size),
            'condition': fit.condition}


def _ratio(values, floor) -> str:
    return f'{max(np.asarray(values) / np.asarray(floor)):.2f}'


def run(out, figures, facts: dict, quick: bool = False, jobs: int = 2) -> dict:
    """Run the sweeps; return the section's markdown and headline figures."""
    robots = ('paper', 'six_dof')
    levels = (0.05, 0.20) if quick else LEVELS
    lengths = (10.0, 30.0) if quick else LENGTHS
    noises = (0.05,) if quick else NOISES
    default_length = 30.0 if quick else 120.0
    tasks = [(robot, level, default_length, 0.05, 1) for robot in robots for level in levels]
    tasks += [(robot, 0.20, length, 0.05, 2) for robot in robots for length in lengths]
    tasks += [(robot, 0.20, default_length, sigma, 3) for robot in robots for sigma in noises]
    results = common.run_tasks(case, tasks, jobs)
    by_level = list(results[:len(robots) * len(levels)])
    by_length = results[len(by_level):len(by_level) + len(robots) * len(lengths)]
    by_noise = results[len(by_level) + len(by_length):]

    def row(r, key):
        return [common.ROBOT_LABELS[r['robot']], key(r), f"{max(r['exact']):.2f}",
                common.fmt(r['exact_fa'], 0),
                _ratio(r['before'], r['exact']), common.fmt(r['before_fa'], 0),
                _ratio(r['after'], r['exact']), common.fmt(r['after_fa'], 0),
                f"{r['identified']} / {r['parameters']}", f"{r['seconds']:.1f}"]

    header = ['robot', '', 'floor / σ', 'false events/h, exact model',
              'RMS / floor before', 'false events/h before',
              'RMS / floor after', 'false events/h after', 'directions identified',
              'identification, s']
    lines = ['## Calibration\n',
             __doc__.strip().split('\n\n', 1)[1].replace('\n', ' ') + '\n',
             'RMS / floor: the free-motion RMS of the published compensated wrench divided by '
             "the exact model's, the worst of the six axes (1.00: as good as the exact "
             "model); floor / σ: the exact model's RMS over the sensor noise σ, worst axis. "
             "Thresholds: the params file's (δ_f 0.4923 N, δ_m 0.05 N m). Held-out motion "
             f"{HELD_OUT:.0f} s per case; 'before' is the prior with the sensor's true bias "
             '(its own offset tared away).\n',
             f'### Prior error ({default_length:.0f} s recording, σ_f 0.05 N)\n',
             common.md_table(['robot', 'prior error'] + header[2:],
                             [row(r, lambda r: f"±{100 * r['level']:.0f} %") for r in by_level]),
             '\n### Recording length (±20 % prior, σ_f 0.05 N)\n',
             common.md_table(['robot', 'recording'] + header[2:],
                             [row(r, lambda r: f"{r['length']:.0f} s") for r in by_length]),
             f'\n### Sensor noise (±20 % prior, {default_length:.0f} s recording)\n',
             common.md_table(['robot', 'σ_f, N'] + header[2:],
                             [row(r, lambda r: f"{r['sigma_f']:.2f}") for r in by_noise])]
    goal = [r for r in by_level if r['level'] == 0.20]
    met = all(max(np.divide(r['after'], r['exact'])) <= GOAL and r['after_fa'] == 0.0
              for r in goal)
    lines.append(f'\nGoal (±20 % prior, {default_length:.0f} s: RMS within 10 % of the floor, '
                 f"0 false events per hour at the seed's thresholds): "
                 f"{'met' if met else 'NOT met'} on " + ', '.join(
                     f"{common.ROBOT_LABELS[r['robot']]} ({_ratio(r['after'], r['exact'])}, "
                     f"{common.fmt(r['after_fa'], 0)}/h; the exact model "
                     f"{common.fmt(r['exact_fa'], 0)}/h)" for r in goal)
                 + '. Where the exact model itself raises false events at these thresholds '
                 "the floor is the detector's (its acceleration estimate on that motion), "
                 'not the model: no identification removes them; tune_thresholds does.\n')
    headline = {'goal_met': met,
                'after_ratio': {r['robot']: max(np.divide(r['after'], r['exact']))
                                for r in goal},
                'before_ratio': {r['robot']: max(np.divide(r['before'], r['exact']))
                                 for r in goal},
                'seconds': {r['robot']: r['seconds'] for r in goal}}
    return {'markdown': '\n'.join(lines) + '\n', 'headline': headline, 'results': results}
