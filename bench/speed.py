"""
Speed of the core alone: time per wrench sample and per joint state, and where it goes.

The cell's events are generated first (not timed), then fed to a fresh :class:`Pipeline`
one call at a time, each call timed with ``time.perf_counter_ns``. A second pass wraps the
Pinocchio-backed methods of the pipeline's :class:`RobotDynamics` (``load_terms``,
``sensor_wrench``, ``sensor_M_links``; a baseline tree's ``acceleration_map`` and
``sensor_wrench_and_payload_map``) in timers to split the time between them and the
Python around them; a third runs under cProfile for the top functions. Beside it, one
predicted wrench by ``RobotDynamics.sensor_wrench`` against the plain numpy transcription of
the seed's Newton-Euler recursion (``test/seed_oracle.py``).
"""

import cProfile
import functools
import importlib.util
import io
import json
from pathlib import Path
import pstats
import subprocess
import sys
import time
from typing import Optional

from collision_detector import config
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import CellConfig, SimulatedCell, surface_push, TABLE2_FORCES
import numpy as np
import pinocchio as pin

from . import common

PINOCCHIO_METHODS = ('load_terms', 'sensor_wrench', 'sensor_wrench_and_payload_map',
                     'acceleration_map', 'sensor_M_links')
# Where the timing push goes: (link, skeleton segment, direction); onset and duration below.
PUSHES = {'paper': (2, 1, TABLE2_FORCES[4]), 'six_dof': (2, 1, TABLE2_FORCES[1]),
          'seven_dof': (4, 1, TABLE2_FORCES[1])}
ROBOTS = ('paper', 'six_dof', 'seven_dof')
FULL = {'free': 1.0, 'push': 1.2, 'repeats': 3, 'micro': 5000, 'jittered': 2.0}
QUICK = {'free': 0.15, 'push': 0.1, 'repeats': 1, 'micro': 50, 'jittered': 0.5}
BATCH_SIZES = (1, 5, 10, 20)  # wrench samples per joint state
JITTERS = (0.0, 5e-6, 20e-6, 50e-6)  # s; 1σ of the joint-state stamps' jitter
JITTER_SKIP = 0.2  # s; joint states before this (the history filling) are not timed


def _pushed_cell(robot: str, plan: dict, wrench_rate: float = 1000.0):
    """Return the cell with free motion then one push while moving, and the push."""
    dynamics = common.dynamics(robot)
    motion = common.cycle(robot)
    link, segment, direction = PUSHES[robot]
    push = surface_push(dynamics, motion, link, segment, 0.5, direction, plan['free'],
                        duration=plan['push'], wander_deg=5.0)
    return SimulatedCell(dynamics, motion, (push,), CellConfig(wrench_rate=wrench_rate)), push


def _events(robot: str, plan: dict):
    """Return the cell's events over free motion then one push (all while moving)."""
    cell, push = _pushed_cell(robot, plan)
    return list(cell.run(push.release)), push


def _timed_pass(robot: str, events, wrap: bool):
    """Feed the events one by one; return per-call times (ns) by phase, and method times."""
    dynamics = common.dynamics(robot)
    pipeline = Pipeline(dynamics, common.pipeline_config(robot))
    method_ns = {'free': dict.fromkeys(PINOCCHIO_METHODS, 0),
                 'collision': dict.fromkeys(PINOCCHIO_METHODS, 0),
                 'calls': {'free': dict.fromkeys(PINOCCHIO_METHODS, 0),
                           'collision': dict.fromkeys(PINOCCHIO_METHODS, 0)}}
    phase = ['free']
    if wrap:
        depth = [0]
        for name in PINOCCHIO_METHODS:
            if hasattr(dynamics, name):  # an older tree (a baseline) may lack one
                setattr(dynamics, name, _wrapped(getattr(dynamics, name), name, method_ns,
                                                 phase, depth))
    times = {('free', 'wrench'): [], ('free', 'joint_state'): [],
             ('collision', 'wrench'): [], ('collision', 'joint_state'): []}
    clock = time.perf_counter_ns
    for event in events:
        phase[0] = 'collision' if pipeline.collision else 'free'
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            start = clock()
            pipeline.add_joint_state(stamp, names, q, dq)
            elapsed = clock() - start
            times[(phase[0], 'joint_state')].append(elapsed)
        else:
            _, stamp, wrench, _ = event
            start = clock()
            result = pipeline.process(stamp, wrench)
            elapsed = clock() - start
            if result.fault is None:
                times[(phase[0], 'wrench')].append(elapsed)
    return times, method_ns


def _wrapped(method, name, totals, phase, depth):
    """Time ``method``, counting a call made from another wrapped one in the outer only."""
    clock = time.perf_counter_ns

    @functools.wraps(method)
    def timed(*args):
        depth[0] += 1
        start = clock()
        try:
            return method(*args)
        finally:
            depth[0] -= 1
            totals['calls'][phase[0]][name] += 1
            if depth[0] == 0:
                totals[phase[0]][name] += clock() - start
    return timed


def _profile(robot: str, events, top: int = 10) -> str:
    """Profile a pass (cProfile); return the top functions by own time, as markdown rows."""
    pipeline = Pipeline(common.dynamics(robot), common.pipeline_config(robot))
    profiler = cProfile.Profile()
    profiler.enable()
    for event in events:
        if event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
        else:
            pipeline.process(event[1], event[2])
    profiler.disable()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = sum(row[2] for row in stats.stats.values())
    rows = []
    for (path, line, function), (_, calls, own, cumulative, _) in sorted(
            stats.stats.items(), key=lambda item: -item[1][2])[:top]:
        where = path.split('collision_detector/')[-1] if 'collision_detector' in path else (
            path.rsplit('/', 1)[-1])
        rows.append([f'`{function}` ({where}:{line})', calls, f'{1e3 * own:.0f}',
                     f'{100 * own / total:.1f} %', f'{1e3 * cumulative:.0f}'])
    return common.md_table(['function', 'calls', 'own (ms)', 'own share', 'cumulative (ms)'],
                           rows)


def _seed_module(name: str):
    path = common.REPO_ROOT / 'test' / 'seed_oracle.py'
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _NumpyWithInlineCross:
    """Numpy, but with a plain 3-vector cross product (numpy's is slow on tiny arrays)."""

    def __getattr__(self, name):
        return getattr(np, name)

    @staticmethod
    def cross(a, b):
        return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                         a[0] * b[1] - a[1] * b[0]])


def _micro(robot: str, count: int) -> dict:
    """Time one predicted wrench: Pinocchio against the numpy seed transcription."""
    dynamics = common.dynamics(robot)
    flat = common.params(robot)
    rng = np.random.default_rng(3)
    n = dynamics.n
    states = [(rng.uniform(-np.pi, np.pi, n), rng.uniform(-1, 1, n), rng.uniform(-3, 3, n))
              for _ in range(count)]
    seed = _seed_module('seed_oracle_as_is')
    fast = _seed_module('seed_oracle_unpacked_once')
    unpacked = fast._model(flat)
    fast._model = lambda _params: unpacked
    transform = fast.sensor_transform(flat)
    inline = _seed_module('seed_oracle_inline_cross')
    inline._model = lambda _params: unpacked
    inline.np = _NumpyWithInlineCross()
    model, data = dynamics.model, dynamics.data
    candidates = {
        'RobotDynamics.sensor_wrench (Pinocchio rnea + frame change)':
            lambda s: dynamics.sensor_wrench(*s),
        'pin.rnea alone (the floor)': lambda s: pin.rnea(model, data, *s),
        'seed numpy, as transcribed (re-reads the params each call)':
            lambda s: seed.seed_sensor_wrench(flat, *s),
        'seed numpy, params unpacked once': lambda s: transform @ fast.base_wrench(flat, *s),
        'seed numpy, unpacked once, np.cross inlined':
            lambda s: transform @ inline.base_wrench(flat, *s),
        'RobotDynamics.load_terms (per joint state: b and B of L = b + B q̈)':
            lambda s: dynamics.load_terms(s[0], s[1]),
        'RobotDynamics.sensor_wrench_and_payload_map (at a payload change)':
            lambda s: dynamics.sensor_wrench_and_payload_map(*s),
        'RobotDynamics.acceleration_map (at a payload change)':
            lambda s: dynamics.acceleration_map(s[0]),
        'RobotDynamics.sensor_M_links (per joint state while localizing)':
            lambda s: dynamics.sensor_M_links(s[0]),
    }
    clock = time.perf_counter_ns
    result = {}
    for label, function in candidates.items():
        for state in states[:50]:
            function(state)
        samples = np.empty(count)
        for k, state in enumerate(states):
            start = clock()
            function(state)
            samples[k] = clock() - start
        result[label] = {'median': float(np.median(samples)) / 1e3,
                         'p99': float(np.percentile(samples, 99)) / 1e3}
    difference = max(float(np.max(np.abs(dynamics.sensor_wrench(*s)
                                         - seed.seed_sensor_wrench(flat, *s))))
                     for s in states[:200])
    return {'timings': result, 'max_difference': difference}


def _urdf_twin(robot: str, folder: Path):
    """Build the robot's dynamics from a URDF written from its D-H table (urdf_helpers)."""
    sys.path.insert(0, str(common.REPO_ROOT / 'test'))
    try:
        import urdf_helpers
    finally:
        sys.path.pop(0)
    xml, gravity = urdf_helpers.dh_urdf(common.params(robot))
    path = folder / f'{robot}.urdf'
    path.write_text(xml)
    return RobotDynamics(config.read_robot_model(
        {'model.source': 'urdf', 'model.urdf_file': str(path), 'model.sensor_link': 'ft_sensor',
         'gravity': gravity.tolist()}))


def _source_pass(dynamics, motion, plan: dict) -> dict:
    """Per-call times (µs) of a pipeline on the cell's free motion, and of the dynamics."""
    cell = SimulatedCell(dynamics, motion, (), CellConfig())
    events = list(cell.run(plan['free'] + plan['push'], t_start=0.001))
    clock = time.perf_counter_ns
    joint, wrench = [], []
    for _ in range(plan['repeats']):
        pipeline = Pipeline(dynamics, common.pipeline_config('paper'))
        for event in events:
            start = clock()
            if event[0] == 'joint_state':
                pipeline.add_joint_state(*event[1:])
                joint.append(clock() - start)
            else:
                pipeline.process(event[1], event[2])
                wrench.append(clock() - start)
    rng = np.random.default_rng(5)
    states = rng.uniform(-1.0, 1.0, (plan['micro'], 3, dynamics.n))
    calls = {'load_terms': lambda s: dynamics.load_terms(s[0], s[1]),
             'sensor_wrench': lambda s: dynamics.sensor_wrench(*s),
             'sensor_M_links': lambda s: dynamics.sensor_M_links(s[0])}
    result = {'joint_state': _stats(joint)['median'], 'wrench': _stats(wrench)['median']}
    for name, function in calls.items():
        samples = []
        for state in states:
            start = clock()
            function(state)
            samples.append(clock() - start)
        result[name] = _stats(samples)['median']
    result['per_sample'] = result['wrench'] + 0.5 * result['joint_state']
    return result


def model_sources(plan: dict) -> str:
    """
    Return the markdown of the dynamics' cost by model source: D-H against URDF.

    The same robots from their D-H table and from a URDF written from it, and the Panda
    from example-robot-data's URDF (its fingers held and mimicking: 9 joints in the model)
    beside the Panda-like 7-DOF D-H arm.
    """
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as folder:
        cases = [(common.ROBOT_LABELS[robot], source, make, common.cycle(robot))
                 for robot in ('paper', 'six_dof')
                 for source, make in (('D-H', lambda r=robot: common.dynamics(r)),
                                      ('URDF', lambda r=robot: _urdf_twin(r, Path(folder))))]
        panda = common.REPO_ROOT / 'config' / 'panda_urdf.yaml'
        cases += [(common.ROBOT_LABELS['seven_dof'], 'D-H',
                   lambda: common.dynamics('seven_dof'), common.SEVEN_DOF_CYCLE),
                  ('Panda (example-robot-data)', 'URDF',
                   lambda: RobotDynamics(config.read_robot_model(load_params_file(panda))),
                   common.SEVEN_DOF_CYCLE)]
        for label, source, make, motion in cases:
            dynamics = make()
            timing = _source_pass(dynamics, motion, plan)
            rows.append([label, source, dynamics.model.nv, common.fmt(timing['per_sample'], 1),
                         common.fmt(timing['joint_state'], 1), common.fmt(timing['wrench'], 1)]
                        + [common.fmt(timing[name], 2) for name in (
                            'load_terms', 'sensor_wrench', 'sensor_M_links')])
    return '\n'.join([
        '## Speed: the dynamics by model source (D-H or URDF)\n',
        'Medians, µs. Per sample = `Pipeline.process` + ½ `Pipeline.add_joint_state` on the '
        "cell's free motion (1 kHz wrenches, 500 Hz joint states); then the dynamics' "
        'calls alone on random states (per joint state the predictor calls `load_terms` '
        'once and `sensor_wrench` three times: the settled load and the two nodes of the '
        'held-q̈ path; `sensor_M_links` once while localizing). A URDF twin is written from '
        'the D-H table (`test/urdf_helpers.py`); the Panda is `config/panda_urdf.yaml`, its '
        'model holding the two finger joints (held, mimic) beside the seven followed ones.\n',
        common.md_table(['robot', 'source', 'model joints', 'per sample', 'add_joint_state',
                         'process', '`load_terms`', '`sensor_wrench`', '`sensor_M_links`'],
                        rows)])


def _stats(samples) -> dict:
    samples = np.asarray(samples, dtype=float) / 1e3
    if samples.size == 0:
        return {'median': float('nan'), 'p99': float('nan'), 'mean': float('nan'), 'count': 0}
    return {'median': float(np.median(samples)), 'p99': float(np.percentile(samples, 99)),
            'mean': float(np.mean(samples)), 'count': int(samples.size)}


def _fig(results, micro, facts, path, settings):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.8),
                                   gridspec_kw={'width_ratios': [1.1, 1]})
    fig.subplots_adjust(bottom=0.2, wspace=0.3)
    labels, pin_part, py_part, p99 = [], [], [], []
    for robot in results:
        for phase in ('free', 'collision'):
            entry = results[robot][phase]
            labels.append(f'{common.dynamics(robot).n}-DOF\n{phase}')
            total = entry['per_sample_median']
            pin_part.append(total * entry['pinocchio_share'])
            py_part.append(total * (1 - entry['pinocchio_share']))
            p99.append(entry['per_sample_p99'])
    x = np.arange(len(labels))
    ax1.bar(x, pin_part, color='tab:purple', label='in Pinocchio-backed methods')
    ax1.bar(x, py_part, bottom=pin_part, color='tab:gray', label='Python around them')
    ax1.plot(x, p99, 'kv', label='p99 per sample')
    ax1.set_xticks(x)
    ax1.set_xticklabels(labels)
    ax1.set_ylabel('µs per 1 kHz wrench sample (incl. ½ joint state)')
    ax1.set_title('Core per wrench sample: median (bars, split by share) and p99', fontsize=9)
    ax1.legend(fontsize=7)
    ax1.grid(True, axis='y', alpha=0.3)
    names = list(next(iter(micro.values()))['timings'])[:5]
    width = 0.8 / len(micro)
    for k, robot in enumerate(micro):
        values = [micro[robot]['timings'][name]['median'] for name in names]
        errors = [micro[robot]['timings'][name]['p99'] - v for name, v in zip(names, values)]
        ax2.bar(np.arange(len(names)) + (k - 0.5 * (len(micro) - 1)) * width, values, width,
                yerr=[
            [0] * len(values), errors], capsize=2,
            label=f'{common.dynamics(robot).n}-DOF (median, bar to p99)')
    ax2.set_xticks(np.arange(len(names)))
    ax2.set_xticklabels(['Pinocchio\nsensor_wrench', 'pin.rnea\nalone', 'seed numpy\nas is',
                         'seed numpy\nunpacked once', 'seed numpy\ninline cross'], fontsize=7)
    ax2.set_yscale('log')
    ax2.set_ylabel('µs per predicted wrench')
    ax2.set_title('One compensation: Pinocchio against the numpy seed', fontsize=9)
    ax2.legend(fontsize=7)
    ax2.grid(True, axis='y', which='both', alpha=0.3)
    fig.text(0.005, 0.005, f'{common.machine_line(facts)}\n{settings}', fontsize=6.5,
             va='bottom', ha='left', color='0.3')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def core(robot: str, plan: dict) -> dict:
    """Time the core on one robot: per phase, wrench and joint-state call statistics."""
    events, _ = _events(robot, plan)
    runs = [_timed_pass(robot, events, wrap=False) for _ in range(plan['repeats'])]
    wrapped = [_timed_pass(robot, events, wrap=True) for _ in range(plan['repeats'])]
    result = {}
    for phase in ('free', 'collision'):
        wrench = sum((times[(phase, 'wrench')] for times, _ in runs), [])
        joint = sum((times[(phase, 'joint_state')] for times, _ in runs), [])
        w, j = _stats(wrench), _stats(joint)
        # Pinocchio share from the wrapped passes: its time over all calls' time.
        total_wrapped = sum(sum(times[(phase, 'wrench')]) + sum(times[(phase, 'joint_state')])
                            for times, _ in wrapped)
        in_pin = {name: sum(ns[phase][name] for _, ns in wrapped)
                  for name in PINOCCHIO_METHODS}
        share = sum(in_pin.values()) / max(total_wrapped, 1)
        ratio = 500.0 / 1000.0
        mean_js = j['mean'] if j['count'] else 0.0
        result[phase] = {
            'wrench': w, 'joint_state': j, 'pinocchio_share': share,
            'method_share': {k: v / max(total_wrapped, 1) for k, v in in_pin.items()},
            'per_sample_median': w['median'] + ratio * j['median'],
            'calls_per_sample': {name: sum(ns['calls'][phase][name] for _, ns in wrapped)
                                 / max(w['count'], 1) for name in PINOCCHIO_METHODS},
            'per_sample_p99': w['p99'] + ratio * j['p99'],
            'throughput': (1.0 - 500.0 * mean_js * 1e-6) / (w['mean'] * 1e-6)}
    return result


def _batch_events(robot: str, plan: dict, size: int, lag: float) -> list:
    """
    Return the cell's events as runs: (joint state or None, stamps, (k, 6) wrenches).

    ``size`` wrench samples per joint state (500 Hz joint states, 500 ``size`` Hz
    wrenches); ``lag``: joint states taken that long (s) before the wrenches of their
    stamp, as a node that lags takes them.
    """
    cell, push = _pushed_cell(robot, plan, 500.0 * size)
    # The joint states run ``lag`` past the last wrench, as they would go on.
    events = sorted((event for event in cell.run(push.release + lag)
                     if event[0] == 'joint_state' or event[1] < push.release),
                    key=lambda event: event[1] - (lag if event[0] == 'joint_state' else 0.0))
    runs, joint_state, wrenches = [], None, []
    for event in events + [('joint_state',)]:
        if event[0] != 'joint_state':
            wrenches.append(event)
            continue
        if wrenches or joint_state is not None:
            runs.append((joint_state, [w[1] for w in wrenches],
                         np.array([w[2] for w in wrenches]).reshape(-1, 6)))
        joint_state, wrenches = event, []
    return runs


def _batch_pass(robot: str, runs: list, batched: bool) -> dict:
    """
    Feed the runs, each at once (``process_batch``) or one sample at a time (``process``).

    Returns per phase (as the run starts) the µs per wrench sample of each run, without
    and with the joint state before it (``add_joint_state`` + ``settle``); runs with a
    fault (warming up) are left out.
    """
    pipeline = Pipeline(common.dynamics(robot), common.pipeline_config(robot))
    times = {(phase, part): [] for phase in ('free', 'collision')
             for part in ('wrench', 'with_joint_state')}
    clock = time.perf_counter_ns
    for joint_state, stamps, wrenches in runs:
        joint_ns = 0
        if joint_state is not None:
            start = clock()
            pipeline.add_joint_state(*joint_state[1:])
            pipeline.settle()
            joint_ns = clock() - start
        if not stamps:
            continue
        phase = 'collision' if pipeline.collision else 'free'
        start = clock()
        if batched:
            results = pipeline.process_batch(stamps, wrenches)
        else:
            results = [pipeline.process(stamp, wrench) for stamp, wrench in zip(stamps, wrenches)]
        elapsed = clock() - start
        if any(result.fault for result in results):
            continue
        times[(phase, 'wrench')].append(elapsed / len(stamps))
        times[(phase, 'with_joint_state')].append((elapsed + joint_ns) / len(stamps))
    return times


def batches(plan: dict, lag: float = 0.1) -> dict:
    """
    Time ``process_batch`` against ``process`` on runs of k wrench samples per joint state.

    Returns {(robot, k, lag): {(mode, phase, part): statistics}}, mode ``batch`` or
    ``process``; the two alternate pass by pass on the same events (the machine's load
    changes between passes, not between the two sides of one).
    """
    result = {}
    for robot in ROBOTS:
        for size in BATCH_SIZES:
            for delay in (0.0, lag):
                runs = _batch_events(robot, plan, size, delay)
                passes = {'batch': [], 'process': []}
                for _ in range(plan['repeats']):
                    for mode in passes:
                        passes[mode].append(_batch_pass(robot, runs, mode == 'batch'))
                result[(robot, size, delay)] = {
                    (mode, phase, part): _stats(sum((p[(phase, part)] for p in done), []))
                    for mode, done in passes.items() for phase in ('free', 'collision')
                    for part in ('wrench', 'with_joint_state')}
    return result


def batches_markdown(timed: dict, plan: dict) -> str:
    """Return the markdown of :func:`batches`: batch and sequential side by side."""
    md = ['## Speed: wrench samples in batches (`Pipeline.process_batch`)\n',
          f"Events: {plan['free']} s free motion then a {plan['push']} s push while moving, "
          f"x{plan['repeats']} passes of each side, alternating on the same events. k wrench "
          'samples per joint state (500 Hz joint states, 500·k Hz wrenches; 5 kHz gives '
          'k = 10), fed as the node takes them: a run of k at once through `process_batch` '
          '("batch"; runs shorter than `batched_from`, 5, it hands to `process`) or one at '
          'a time through `process` ("process"); "on time": each '
          'joint state before the wrenches of its period, "lagging": joint states 0.1 s '
          'ahead of the wrenches (every sample settles at once). µs per wrench sample: the '
          "run's time / k (median, p99 over the runs), then with the joint state before it "
          '(`add_joint_state` + `settle`) shared over the run. Goals: ≤ 40 µs median free, '
          '≤ 60 µs colliding.\n']
    rows = []
    for (robot, size, delay), stats in timed.items():
        for phase in ('free', 'collision'):
            cells = [common.ROBOT_LABELS[robot], size, 'lagging' if delay else 'on time',
                     phase, stats[('batch', phase, 'wrench')]['count']]
            for part in ('wrench', 'with_joint_state'):
                for mode in ('batch', 'process'):
                    entry = stats[(mode, phase, part)]
                    cells += [common.fmt(entry['median'], 1), common.fmt(entry['p99'], 1)]
            rows.append(cells)
    md.append(common.md_table(
        ['robot', 'k', 'joint states', 'phase', 'runs', 'batch median', 'batch p99',
         'process median', 'process p99', 'batch + joint state median', 'p99',
         'process + joint state median', 'p99'], rows))
    return '\n'.join(md)


def _jittered_events(robot: str, duration: float, jitter: float, seed: int = 7) -> list:
    """
    Return the cell's events over ``duration`` s of free motion, joint states jittered.

    Each joint state's stamp moves by a Gaussian draw of ``jitter`` s (1σ) and its
    positions and velocities by the motion's change over that time, their encoder noise
    kept: the stamps are right, only irregular, as a real driver's.
    """
    motion = common.cycle(robot)
    cell = SimulatedCell(common.dynamics(robot), motion, (), CellConfig())
    events = list(cell.run(duration))
    if jitter > 0.0:
        index = [i for i, event in enumerate(events) if event[0] == 'joint_state']
        grid = np.array([events[i][1] for i in index])
        true = grid + np.random.default_rng(seed).normal(0.0, jitter, grid.size)
        q_grid, dq_grid, _ = motion.state(grid)
        q_true, dq_true, _ = motion.state(true)
        for k, i in enumerate(index):
            _, _, names, q, dq = events[i]
            events[i] = ('joint_state', float(true[k]), names, q + (q_true[k] - q_grid[k]),
                         None if dq is None else dq + (dq_true[k] - dq_grid[k]))
        events.sort(key=lambda event: event[1])
    return events


def jitter_timings(plan: dict) -> dict:
    """
    Time ``add_joint_state`` on joint states stamped on the grid and with jitter.

    Returns {(robot, jitter): statistics} over the joint states after ``JITTER_SKIP``
    (µs); the wrenches are fed through ``process`` between them, untimed.
    """
    result = {}
    clock = time.perf_counter_ns
    for robot in ROBOTS:
        for jitter in JITTERS:
            events = _jittered_events(robot, plan['jittered'], jitter)
            times = []
            for _ in range(plan['repeats']):
                pipeline = Pipeline(common.dynamics(robot), common.pipeline_config(robot))
                for event in events:
                    if event[0] == 'joint_state':
                        start = clock()
                        pipeline.add_joint_state(*event[1:])
                        elapsed = clock() - start
                        if event[1] >= JITTER_SKIP:
                            times.append(elapsed)
                    else:
                        pipeline.process(event[1], event[2])
            result[(robot, jitter)] = _stats(times)
    return result


def jitter_markdown(timed: dict, plan: dict) -> str:
    """Return the markdown of :func:`jitter_timings`."""
    md = ['## Speed: joint-state stamps with jitter\n',
          f"Events: {plan['jittered']} s free motion, 1 kHz wrenches, 500 Hz joint states "
          'stamped on the grid or with Gaussian jitter (1σ), the positions and velocities '
          f"taken at the jittered (true) times, x{plan['repeats']}. µs per "
          f'`add_joint_state` (causal and settled estimates) after the first {JITTER_SKIP} s '
          '(the history filling).\n']
    rows = [[common.ROBOT_LABELS[robot], 'grid' if jitter == 0.0 else f'{jitter * 1e6:.0f} µs',
             stats['count'], common.fmt(stats['median'], 1), common.fmt(stats['p99'], 1)]
            for (robot, jitter), stats in timed.items()]
    md.append(common.md_table(['robot', 'stamps', 'joint states', 'median', 'p99'], rows))
    return '\n'.join(md)


def paced_timings(plan: dict) -> dict:
    """
    Time the core fed back to back and paced as the node's wake-ups pace it.

    The same events (free motion then a push), one pass fed in a loop, the next with each
    call made at its event's time on the wall clock (a wrench every 1 ms, a joint state
    every 2 ms: the thread sleeps between calls, as the node's does between wake-ups at
    1 kHz), alternately, ``plan['repeats']`` times each. CPU time of the calling thread
    (``time.thread_time_ns``). Returns {(robot, paced): {'process': stats, 'joint_state':
    stats, 'per_wrench': µs}}: ``add_joint_state`` with ``settle``, and the per-wrench
    mean of both.
    """
    result = {}
    clock = time.thread_time_ns
    for robot in ROBOTS:
        events, _ = _events(robot, plan)
        for _ in range(plan['repeats']):
            for paced in (False, True):
                pipeline = Pipeline(common.dynamics(robot), common.pipeline_config(robot))
                wrench, joint = [], []
                start = time.monotonic() + 0.01
                for event in events:
                    if paced:
                        pause = start + event[1] - events[0][1] - time.monotonic()
                        if pause > 0.0:
                            time.sleep(pause)
                    begin = clock()
                    if event[0] == 'joint_state':
                        pipeline.add_joint_state(*event[1:])
                        pipeline.settle()
                        joint.append(clock() - begin)
                    else:
                        pipeline.process(event[1], event[2])
                        wrench.append(clock() - begin)
                entry = result.setdefault((robot, paced), {'process': [], 'joint_state': [],
                                                           'total': 0, 'wrenches': 0})
                entry['process'] += wrench
                entry['joint_state'] += joint
                entry['total'] += sum(wrench) + sum(joint)
                entry['wrenches'] += len(wrench)
    return {key: {'process': _stats(entry['process']),
                  'joint_state': _stats(entry['joint_state']),
                  'per_wrench': 1e-3 * entry['total'] / max(entry['wrenches'], 1)}
            for key, entry in result.items()}


def paced_markdown(timed: dict, plan: dict) -> str:
    """Return the markdown of :func:`paced_timings`."""
    md = ['## Speed: the core paced as the node paces it\n',
          f"Events: {plan['free']} s free motion then a {plan['push']} s push while moving, "
          '1 kHz wrench / 500 Hz joint states, fed to a fresh pipeline back to back ("loop") '
          'or each call at its event\'s time on the wall clock ("paced": the thread sleeps '
          "between calls, as the node's main thread sleeps between its wake-ups at 1 kHz), "
          f"alternately x{plan['repeats']}. CPU time of the calling thread per call (µs): "
          'after a sleep the caches hold what other threads and processes left in them, '
          'and every call pays for reloading its own code and data.\n']
    rows = []
    for (robot, paced), stats in timed.items():
        rows.append([common.ROBOT_LABELS[robot], 'paced' if paced else 'loop',
                     common.fmt(stats['process']['median'], 0),
                     common.fmt(stats['process']['p99'], 0),
                     common.fmt(stats['joint_state']['median'], 0),
                     common.fmt(stats['joint_state']['p99'], 0),
                     common.fmt(stats['per_wrench'], 0)])
    md.append(common.md_table(['robot', 'fed', 'process median', 'p99',
                               'add_joint_state + settle median', 'p99',
                               'per wrench sample (mean)'], rows))
    return '\n'.join(md)


# Run in a subprocess with another tree's collision_detector (the baseline) imported first:
# its submodules then load from that tree, the benchmark's own code from this one.
_BASELINE_SCRIPT = """
import json, sys
sys.path.insert(0, sys.argv[1])
import collision_detector
sys.path[0] = sys.argv[2]
from bench import speed
print(json.dumps({robot: speed.core(robot, json.loads(sys.argv[3]))
                  for robot in json.loads(sys.argv[4])}))
"""


def baseline_core(tree: Path, plan: dict, robots) -> dict:
    """Run :func:`core` on the code of another source tree (a worktree of today's code)."""
    output = subprocess.run(
        [sys.executable, '-c', _BASELINE_SCRIPT, str(tree), str(common.REPO_ROOT),
         json.dumps(plan), json.dumps(list(robots))],
        check=True, capture_output=True, text=True).stdout
    return json.loads(output.strip().splitlines()[-1])


def run(out, figures, facts: dict, quick: bool = False, jobs: int = 1,
        baseline: Optional[dict] = None) -> dict:
    """
    Run the speed benchmarks (single process: timings must not share the cores).

    ``baseline`` ({'tree': path, 'ref': label}) also times another tree's core the same
    way, right after this one's, for the side-by-side table. Returns a dict with the
    ``markdown`` section and the ``headline`` figures.
    """
    plan = QUICK if quick else FULL
    results, micro, profiles = {}, {}, {}
    for robot in ROBOTS:
        results[robot] = core(robot, plan)
        micro[robot] = _micro(robot, plan['micro'])
        for entry in results[robot].values():
            entry['pinocchio_per_sample'] = _floor(entry['calls_per_sample'],
                                                   micro[robot]['timings'])
        events, _ = _events(robot, plan)
        profiles[robot] = _profile(robot, events)
    before = None
    if baseline is not None:
        before = baseline_core(Path(baseline['tree']), plan, ROBOTS)
    settings = (f"events: {plan['free']} s free motion then a {plan['push']} s push while "
                f"moving, 1 kHz wrench / 500 Hz joint states, x{plan['repeats']}; "
                f"{plan['micro']} random states for the compensation")
    _fig(results, micro, facts, figures / 'speed.png', settings)
    markdown = (_markdown(results, micro, profiles, plan, settings) + '\n\n'
                + batches_markdown(batches(plan), plan) + '\n\n'
                + jitter_markdown(jitter_timings(plan), plan) + '\n\n'
                + paced_markdown(paced_timings(plan), plan) + '\n\n' + model_sources(plan))
    if before is not None:
        markdown = _side_by_side(results, before, baseline['ref']) + '\n' + markdown
    headline = _headline(results, micro)
    if before is not None:
        headline['baseline'] = {'ref': baseline['ref'], 'results': before}
    return {'markdown': markdown, 'headline': headline}


def _floor(calls_per_sample: dict, timings: dict) -> float:
    """
    Return the Pinocchio calls' time per wrench sample, µs: the floor of this design.

    Calls per sample (as counted in the wrapped passes, a call from inside another wrapped
    method included) times each call's median alone (the one-call timings); nested calls
    are counted in their caller's timing, so only outer ones are summed.
    """
    label = {name: next((key for key in timings if key.startswith(f'RobotDynamics.{name} ')),
                        None) for name in PINOCCHIO_METHODS}
    outer = dict(calls_per_sample)
    # sensor_wrench_and_payload_map calls sensor_wrench once: that one is inside its time.
    outer['sensor_wrench'] = max(0.0, outer.get('sensor_wrench', 0.0)
                                 - outer.get('sensor_wrench_and_payload_map', 0.0))
    return sum(count * timings[label[name]]['median'] for name, count in outer.items()
               if label[name] is not None)


def _side_by_side(after: dict, before: dict, ref: str) -> str:
    """Return the goal rows: per sample and max rate, today's code and this, per DOF."""
    md = ["## Speed: the core, side by side with today's code\n",
          f'Both timed in the same run, the same events, one after the other: "today" is '
          f'`{ref}` (a git worktree of it, its `collision_detector` imported by this '
          'benchmark), "now" this tree. Per sample = `Pipeline.process` + ½ '
          '`add_joint_state` (1 kHz wrench, 500 Hz joint states). Goals: ≤ 40 µs median '
          'free, ≤ 60 µs colliding, p99 ≤ 150 µs.\n']
    rows = []
    for robot in after:
        n = common.dynamics(robot).n
        for phase in ('free', 'collision'):
            cells = [common.ROBOT_LABELS[robot], n, phase]
            for side in (before.get(robot), after[robot]):
                if side is None:
                    cells += ['–'] * 5
                    continue
                entry = side[phase]
                cells += [common.fmt(entry['per_sample_median'], 1),
                          common.fmt(entry['per_sample_p99'], 1),
                          common.fmt(entry['wrench']['median'], 1),
                          common.fmt(entry.get('pinocchio_per_sample', float('nan')), 1),
                          f"{entry['throughput'] / 1e3:.1f} kHz"]
            rows.append(cells)
    md.append(common.md_table(
        ['robot', 'DOF', 'phase', 'today: per sample median (µs)', 'today: p99 (µs)',
         'today: process median (µs)', 'today: in Pinocchio per sample (µs)',
         'today: max rate, one core', 'now: per sample median (µs)', 'now: p99 (µs)',
         'now: process median (µs)', 'now: in Pinocchio per sample (µs)',
         'now: max rate, one core'], rows))
    md.append('\n"in Pinocchio per sample": the Pinocchio-backed calls '
              "(`RobotDynamics.load_terms`, `sensor_wrench`, `sensor_M_links`; today's "
              '`sensor_wrench_and_payload_map` and `acceleration_map`; their few lines of glue '
              'included) a '
              'wrench sample costs: calls per sample as counted in the pass, times each '
              "call's median alone (the one-call table below); what the core would cost with "
              'no Python of its own around them, the floor of the calls this design makes '
              'per joint state.')
    return '\n'.join(md) + '\n'


def _headline(results, micro) -> dict:
    headline = {}
    for robot, phases in results.items():
        timings = micro[robot]['timings']
        pin_t = timings['RobotDynamics.sensor_wrench (Pinocchio rnea + frame change)']['median']
        seed_t = timings['seed numpy, params unpacked once']['median']
        seed_raw = timings['seed numpy, as transcribed (re-reads the params each call)'][
            'median']
        headline[robot] = {
            'free': {k: phases['free'][k] for k in ('per_sample_median', 'per_sample_p99',
                                                    'throughput')},
            'collision': {k: phases['collision'][k] for k in ('per_sample_median',
                                                              'per_sample_p99',
                                                              'throughput')},
            'wrench_median': phases['free']['wrench']['median'],
            'wrench_p99': phases['free']['wrench']['p99'],
            'collision_wrench_median': phases['collision']['wrench']['median'],
            'collision_wrench_p99': phases['collision']['wrench']['p99'],
            'seed_ratio': seed_t / pin_t, 'seed_raw_ratio': seed_raw / pin_t,
        }
    return headline


def _markdown(results, micro, profiles, plan, settings) -> str:
    md = ['## Speed: the core alone\n',
          f'{settings}. Every call timed alone (`time.perf_counter_ns`); single process, '
          'nothing else of the benchmark running. "per sample" = `Pipeline.process` + ½ '
          '`Pipeline.add_joint_state` (500 Hz joint states for 1 kHz wrenches): since the '
          'dynamics run once per joint state (`prediction.py`) and wrenches interpolate, a '
          'wrench sample alone is cheap and the joint state carries the Pinocchio calls. '
          '"collision": while the flag is up (the localizer is fed every settled sample '
          'and estimates at every doubling of its frames, then every '
          '`localization.estimate_period`, 20 ms of stamps). '
          'The throughput is the wrench rate one core '
          'sustains with 500 Hz joint states: (1 − 500 Hz × mean joint-state time) / mean '
          'wrench time (means, not medians: a sustained rate pays every slow call).\n']
    rows = []
    for robot, phases in results.items():
        for phase, entry in phases.items():
            w, j = entry['wrench'], entry['joint_state']
            rows.append([common.ROBOT_LABELS[robot], phase, w['count'],
                         common.fmt(w['median'], 1), common.fmt(w['p99'], 1), j['count'],
                         common.fmt(j['median'], 1), common.fmt(j['p99'], 1),
                         common.fmt(entry['per_sample_median'], 1),
                         common.fmt(entry['per_sample_p99'], 1),
                         f"{100 * entry['pinocchio_share']:.0f} %",
                         f"{entry['throughput'] / 1e3:.1f} kHz"])
    md.append(common.md_table(
        ['robot', 'phase', 'wrenches', 'process median (µs)', 'process p99 (µs)',
         'joint states', 'add_joint_state median (µs)', 'add_joint_state p99 (µs)',
         'per sample median (µs)', 'per sample p99 (µs)', 'in Pinocchio methods',
         'max wrench rate, one core'], rows))
    md.append('\nShare of the time (wrapped pass) per Pinocchio-backed method, the rest being '
              'the Python of the pipeline, joint-state buffer, predictor, detector and '
              'localizer (the methods include their own few lines of glue: SE3 products, '
              'array stacking):\n')
    rows = []
    for robot, phases in results.items():
        for phase, entry in phases.items():
            share = entry['method_share']
            rows.append([common.ROBOT_LABELS[robot], phase] + [
                f'{100 * share[name]:.1f} %' for name in PINOCCHIO_METHODS]
                + [f"{100 * (1 - entry['pinocchio_share']):.1f} %"])
    md.append(common.md_table(['robot', 'phase'] + [f'`{m}`' for m in PINOCCHIO_METHODS]
                              + ['Python around them'], rows))
    md.append('\n### One compensation: Pinocchio against the numpy seed transcription\n')
    md.append('`test/seed_oracle.py` (imported by path) is a plain numpy transcription of '
              'the seed\'s Newton-Euler recursion. "as transcribed" re-reads the parameter '
              'dict on each call (three times); "unpacked once" caches that, which is the '
              'fair comparison of the recursions. µs per predicted wrench, random states.\n')
    rows = []
    names = list(next(iter(micro.values()))['timings'])
    for name in names:
        rows.append([name] + sum(([common.fmt(micro[r]['timings'][name]['median'], 1),
                                   common.fmt(micro[r]['timings'][name]['p99'], 1)]
                                  for r in micro), []))
    header = ['call'] + sum(([f'{common.ROBOT_LABELS[r]} median', 'p99'] for r in micro), [])
    md.append(common.md_table(header, rows))
    for robot in micro:
        t = {name: value['median'] for name, value in micro[robot]['timings'].items()}
        pin_t = t['RobotDynamics.sensor_wrench (Pinocchio rnea + frame change)']
        as_is = t['seed numpy, as transcribed (re-reads the params each call)']
        inlined = t['seed numpy, unpacked once, np.cross inlined']
        md.append(f'\n{common.ROBOT_LABELS[robot]}: the numpy seed takes '
                  f"{t['seed numpy, params unpacked once'] / pin_t:.0f}× Pinocchio's time "
                  f'(as transcribed {as_is / pin_t:.0f}×, with a plain 3-vector cross '
                  f'product {inlined / pin_t:.0f}×); largest difference of the two wrenches '
                  f"{micro[robot]['max_difference']:.2e} (N, N m).")
    md.append('\n![speed](figures/speed.png)\n')
    for robot, table in profiles.items():
        md.append(f'\n### Profile, {common.ROBOT_LABELS[robot]} (one pass, free motion and '
                  'the push; cProfile, own time)\n')
        md.append(table)
    return '\n'.join(md)


if __name__ == '__main__':
    # The batch and jitter tables alone: python -m bench.speed [--quick] [--jitter]
    # (--jitter: the jitter table only; --paced: the paced table only).
    chosen = QUICK if '--quick' in sys.argv[1:] else FULL
    if '--paced' in sys.argv[1:]:
        print(paced_markdown(paced_timings(chosen), chosen))
        sys.exit()
    if '--jitter' not in sys.argv[1:]:
        print(batches_markdown(batches(chosen), chosen) + '\n')
    print(jitter_markdown(jitter_timings(chosen), chosen))
