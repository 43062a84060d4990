"""
Equality of two trees' outputs: the same simulated events through both pipelines.

A change meant to make the core faster must not change what it concludes. The cell's
events are generated once here (this tree's simulator), then replayed through this tree's
:class:`Pipeline` and through another tree's (a git worktree of a reference commit, its
``collision_detector`` imported in a subprocess), and every field of every
:class:`SampleResult` (the contact estimate's included), every joint state's answer and
every tare's outcome are compared::

    python -m bench.equality --baseline 95c9c1e [--quick] [--batch]

With ``--batch`` this tree takes each run of wrench samples between two other calls in
random batches (1 to 30 samples) through :meth:`Pipeline.process_batch`, all of them in
numpy (``batched_from`` 1), the baseline one sample at a time through
:meth:`Pipeline.process`: the batches must change nothing.

The scenarios: the 3-, 6- and 7-DOF robots with both localizers and pushes while moving;
positions only; 100 and 250 Hz joint states; wrenches delivered late (behind the joint
states); a payload change during the motion; a tare during the motion.
"""

import argparse
from dataclasses import fields, replace
from pathlib import Path
import pickle
import subprocess
import sys
import tempfile
from typing import Optional

import numpy as np

from . import common

_ROBOTS = ('paper', 'six_dof', 'seven_dof')
_PUSH = {'paper': (2, 1), 'six_dof': (2, 1), 'seven_dof': (4, 1)}
_TOOL = (2.0, (0.02, -0.01, 0.08), (4e-3, 5e-3, 3e-3))  # kg, m, kg m^2 (diagonal)


def scenarios(quick: bool):
    """Yield (name, robot, method, cell settings, options) of every scenario."""
    length = 1.2 if quick else 2.4
    for robot in _ROBOTS:
        for method in common.METHODS:
            yield f'{robot}/{method}', robot, method, {}, {'length': length}
        yield f'{robot}/positions only', robot, 'least_squares', {'velocities': False}, {
            'length': length}
        for rate in (100.0, 250.0):
            yield f'{robot}/{rate:.0f} Hz', robot, 'least_squares', {
                'joint_state_rate': rate}, {'length': length}
        yield f'{robot}/late wrenches', robot, 'projection', {}, {'length': length,
                                                                  'late': 0.012}
        yield f'{robot}/payload change', robot, 'least_squares', {}, {
            'length': length, 'payload': 0.5 * length}
        yield f'{robot}/tare', robot, 'least_squares', {}, {'length': length, 'tare': 0.1}


def events(robot: str, cell_fields: dict, options: dict) -> list:
    """Return the scenario's events: ('joint_state' | 'wrench' | 'payload' | 'tare', ...)."""
    from collision_detector.model.description import RigidBody
    from collision_detector.sim.cell import (CellConfig, SimulatedCell, surface_push,
                                             TABLE2_FORCES)
    dynamics = common.dynamics(robot)
    motion = common.cycle(robot)
    link, segment = _PUSH[robot]
    length = options['length']
    pushes = (surface_push(dynamics, motion, link, segment, 0.5, TABLE2_FORCES[1],
                           0.25 * length, duration=0.25 * length, wander_deg=5.0),
              surface_push(dynamics, motion, link, segment, 0.3, TABLE2_FORCES[4],
                           0.65 * length, duration=0.2 * length, magnitude=8.0))
    payloads = ()
    tool = RigidBody(_TOOL[0], np.array(_TOOL[1]), np.diag(_TOOL[2]))
    if 'payload' in options:
        payloads = ((options['payload'], tool),)
    cell = SimulatedCell(dynamics, motion, pushes, CellConfig(seed=3, **cell_fields),
                         payloads=payloads)
    stream = []
    for event in cell.run(length):
        if event[0] == 'joint_state':
            stream.append((event[1], event))
        else:
            stream.append((event[1] + options.get('late', 0.0), event[:3]))
    if 'payload' in options:
        stream.append((options['payload'] + 1e-9, ('payload', _TOOL)))
    if 'tare' in options:
        stream.append((options['tare'], ('tare',)))
    stream.sort(key=lambda entry: entry[0])
    return [event for _, event in stream]


def replay(robot: str, method: str, stream: list, batch_seed: Optional[int] = None) -> list:
    """
    Feed a stream to this interpreter's pipeline; return everything it answered.

    With ``batch_seed``, the wrench samples between two other calls go through
    ``process_batch`` in batches of random sizes (1 to 30, drawn from that seed).
    """
    from collision_detector.model.description import RigidBody
    from collision_detector.pipeline import Pipeline
    config = common.pipeline_config(robot, method)
    if batch_seed is not None:
        config = replace(config, batched_from=1)  # every batch in numpy, however short
    pipeline = Pipeline(common.dynamics(robot), config)
    answers = []
    rng = None if batch_seed is None else np.random.default_rng(batch_seed)
    run = []

    def flush():
        while run:
            size = int(rng.integers(1, 31))
            batch, run[:size] = run[:size], []
            for result in pipeline.process_batch([event[1] for event in batch],
                                                 np.array([event[2] for event in batch])):
                answers.append(('wrench', {f.name: getattr(result, f.name)
                                           for f in fields(result)}))

    for event in stream:
        kind = event[0]
        if kind == 'wrench' and rng is not None:
            run.append(event)
            continue
        flush()
        if kind == 'joint_state':
            _, stamp, names, q, dq = event
            answers.append(('joint_state', pipeline.add_joint_state(
                stamp, names, q, () if dq is None else dq)))
            answers.append(('settle', pipeline.settle()))
        elif kind == 'wrench':
            result = pipeline.process(event[1], event[2])
            answers.append(('wrench', {f.name: getattr(result, f.name) for f in fields(result)}))
        elif kind == 'payload':
            mass, com, inertia = event[1]
            pipeline.set_payload(RigidBody(mass, np.array(com), np.diag(inertia)))
        else:
            answers.append(('tare', pipeline.start_tare()))
    flush()
    return answers


def _flatten(value, path: str, out: dict):
    """Flatten nested results into {path: value} with arrays and scalars as leaves."""
    if value is None or isinstance(value, (str, bool, int, float, np.ndarray, np.generic)):
        out[path] = value
    elif isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f'{path}.{key}', out)
    elif isinstance(value, (tuple, list)):
        out[path + '#len'] = len(value)
        for k, item in enumerate(value):
            _flatten(item, f'{path}[{k}]', out)
    elif hasattr(value, '__dataclass_fields__'):
        for f in fields(value):
            _flatten(getattr(value, f.name), f'{path}.{f.name}', out)
    else:
        raise TypeError(f'{path}: {type(value)}')


def compare(ours: list, theirs: list) -> tuple:
    """Return (largest numeric difference, first mismatch or None, values compared)."""
    if len(ours) != len(theirs):
        return np.inf, f'{len(ours)} answers against {len(theirs)}', 0
    a, b = {}, {}
    _flatten(ours, '', a)
    _flatten(theirs, '', b)
    if a.keys() != b.keys():
        first = sorted(a.keys() ^ b.keys())[0]
        return np.inf, f'structure differs at {first}', 0
    worst, mismatch, count = 0.0, None, 0
    for key, x in a.items():
        y = b[key]
        if isinstance(x, (np.ndarray, float, np.floating)) and not isinstance(x, bool):
            x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
            if x.shape != y.shape or (np.isnan(x) != np.isnan(y)).any():
                return np.inf, f'{key}: shape or NaN differs', count
            finite = np.isfinite(x) & np.isfinite(y)
            if (x[~finite] != y[~finite]).any():
                return np.inf, f'{key}: infinities differ', count
            if finite.any():
                difference = float(np.max(np.abs(x[finite] - y[finite])))
                if difference > worst:
                    worst = difference
                    mismatch = mismatch or (key if difference > 1e-12 else None)
            count += x.size
        else:
            if x != y and not (isinstance(x, np.generic) and x == y):
                return np.inf, f'{key}: {x!r} against {y!r}', count
            count += 1
    return worst, mismatch, count


_CHILD = """
import pickle, sys
sys.path.insert(0, sys.argv[1])
import collision_detector
assert collision_detector.__file__.startswith(sys.argv[1]), collision_detector.__file__
sys.path.insert(0, sys.argv[2])
from bench import equality
with open(sys.argv[3], 'rb') as f:
    jobs = pickle.load(f)
out = [equality.replay(robot, method, stream, *extra) for robot, method, stream, *extra in jobs]
with open(sys.argv[4], 'wb') as f:
    pickle.dump(out, f)
"""


def run_tree(tree: Path, jobs: list) -> list:
    """Replay the jobs through the pipeline of another source tree (a subprocess)."""
    with tempfile.TemporaryDirectory() as folder:
        given, taken = Path(folder) / 'jobs.pkl', Path(folder) / 'out.pkl'
        with open(given, 'wb') as f:
            pickle.dump(jobs, f)
        subprocess.run([sys.executable, '-c', _CHILD, str(tree), str(common.REPO_ROOT),
                        str(given), str(taken)], check=True)
        with open(taken, 'rb') as f:
            return pickle.load(f)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--baseline', required=True, help='git ref to compare against')
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--batch', action='store_true',
                        help="this tree's wrench samples through process_batch, in random "
                        'batches')
    args = parser.parse_args(argv)
    listed = list(scenarios(args.quick))
    jobs = [(robot, method, events(robot, cell_fields, options))
            for _, robot, method, cell_fields, options in listed]
    ours_jobs = ([job + (seed,) for seed, job in enumerate(jobs)] if args.batch else jobs)
    with tempfile.TemporaryDirectory() as folder:
        tree = Path(folder) / 'baseline'
        subprocess.run(['git', '-C', str(common.REPO_ROOT), 'worktree', 'add', '--detach',
                        '-q', str(tree), args.baseline], check=True)
        try:
            theirs = run_tree(tree, jobs)
        finally:
            subprocess.run(['git', '-C', str(common.REPO_ROOT), 'worktree', 'remove',
                            '--force', str(tree)], check=True)
    ours = run_tree(common.REPO_ROOT, ours_jobs)
    # Batches must not change a bit; another tree may differ by rounding.
    tolerance = 0.0 if args.batch else 1e-12
    failed = 0
    for (name, *_), mine, reference in zip(listed, ours, theirs):
        worst, mismatch, count = compare(mine, reference)
        ok = mismatch is None and worst <= tolerance
        failed += not ok
        print(f'{name:32s} {count:9d} values  max |difference| {worst:.3g}'
              + ('' if ok else f'  MISMATCH {mismatch or "beyond the tolerance"}'))
    print(f'all equal within {tolerance:g}' if not failed
          else f'{failed} scenario(s) differ')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
