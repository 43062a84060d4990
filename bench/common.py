"""
Shared pieces of the benchmarks: robots, the cell's event stream, machine facts, a pool.

Everything here runs the ROS-free core (``collision_detector`` without ``node.py``), so the
benchmarks need neither a ROS install nor DDS.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
import datetime
import functools
import os
from pathlib import Path
import platform
import sys
from typing import Optional, Sequence

from collision_detector.detection import DetectionConfig
from collision_detector.localization import LocalizationConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.model.validation import load_params_file
from collision_detector.pipeline import PipelineConfig
from collision_detector.sim.trajectory import MotionCycle
import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIGS = {'paper': REPO_ROOT / 'config' / 'paper_robot.yaml',
           'six_dof': REPO_ROOT / 'config' / 'six_dof_arm.yaml',
           'seven_dof': REPO_ROOT / 'config' / 'seven_dof_arm.yaml'}
ROBOT_LABELS = {'paper': '3-DOF paper robot', 'six_dof': '6-DOF arm (UR5e-like)',
                'seven_dof': '7-DOF arm (Panda-like)'}
# A motion cycle for the 6-DOF arm: every joint moves (bang-bang, blended), as the seed's.
SIX_DOF_CYCLE = MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                            accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2))
SEVEN_DOF_CYCLE = MotionCycle(targets=(0.5, -0.4, 0.6, -0.7, 0.5, 0.8, -0.6),
                              accelerations=(0.6, 0.4, 0.6, 0.8, 1.0, 1.0, 1.2))
METHODS = ('least_squares', 'projection')


@functools.lru_cache(maxsize=None)
def params(robot: str) -> dict:
    """Return the flat parameter dict of a shipped robot (a key of :data:`CONFIGS`)."""
    return load_params_file(CONFIGS[robot])


@functools.lru_cache(maxsize=None)
def description(robot: str):
    """Return the validated description of a shipped robot."""
    return description_from_params(params(robot))


def dynamics(robot: str) -> RobotDynamics:
    """Return a fresh dynamics object (one per pipeline: it owns a Pinocchio data)."""
    return RobotDynamics(description(robot))


def cycle(robot: str) -> MotionCycle:
    """Return the motion cycle used for a robot."""
    return {'paper': MotionCycle(), 'six_dof': SIX_DOF_CYCLE,
            'seven_dof': SEVEN_DOF_CYCLE}[robot]


def pipeline_config(robot: str, method: str = 'least_squares') -> PipelineConfig:
    """Return the pipeline settings: the params file's thresholds, the given localizer."""
    flat = params(robot)
    detection = DetectionConfig(
        force_threshold=np.asarray(flat['detection.force_threshold'], dtype=float),
        torque_threshold=np.asarray(flat['detection.torque_threshold'], dtype=float))
    return PipelineConfig(detection=detection,
                          localization=LocalizationConfig(method=method))


def perturbed_description(robot: str, level: float, seed: int):
    """
    Return the robot's description with its link masses and centres of mass off.

    Every moving link's mass and each component of its centre of mass are scaled by
    (1 + u), u drawn uniformly from [-level, level] (seeded); inertias and the base part
    are kept (the base part's load is constant: a tare removes its error).
    """
    true = description(robot)
    rng = np.random.default_rng([seed, 7919])
    links = []
    for link in true.links:
        mass = link.mass * (1.0 + rng.uniform(-level, level))
        com = link.com * (1.0 + rng.uniform(-level, level, 3))
        links.append(replace(link, mass=float(mass), com=com))
    return replace(true, links=tuple(links))


def cpu_model() -> str:
    """Return the CPU model name from /proc/cpuinfo (or the platform's guess)."""
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as stream:
            for line in stream:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown CPU'


def machine() -> dict:
    """Return the facts about this machine that the report and every figure quote."""
    import matplotlib
    import pinocchio

    try:
        load = '{:.2f} {:.2f} {:.2f}'.format(*os.getloadavg())
    except OSError:
        load = 'n/a'
    return {
        'cpu': cpu_model(),
        'cores': os.cpu_count(),
        'python': platform.python_version(),
        'numpy': np.__version__,
        'pinocchio': pinocchio.__version__,
        'matplotlib': matplotlib.__version__,
        'os': f'{platform.system()} {platform.release()}',
        'load': load,
        'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
        'command': ' '.join(['python -m bench.run'] + sys.argv[1:]),
    }


def machine_line(facts: dict) -> str:
    """Return a one-line machine summary for figure captions."""
    return (f"{facts['cpu']}, {facts['cores']} cores, Python {facts['python']}, "
            f"numpy {facts['numpy']}, pinocchio {facts['pinocchio']}, {facts['date']}")


def run_tasks(function, tasks: Sequence[tuple], jobs: int) -> list:
    """Run ``function(*task)`` for every task, on ``jobs`` processes; results in order."""
    if jobs <= 1 or len(tasks) <= 1:
        return [function(*task) for task in tasks]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(function, *task) for task in tasks]
        return [future.result() for future in futures]


def percentile(values, q: float) -> float:
    """Return the q-th percentile of the finite values (NaN when there are none)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.percentile(values, q)) if values.size else float('nan')


def finite_max(values) -> float:
    """Return the largest finite value (NaN when there is none)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(values.max()) if values.size else float('nan')


def md_table(header: Sequence[str], rows: Sequence[Sequence], align: Optional[str] = None
             ) -> str:
    """Format a markdown table; ``align`` one character per column ('l' or 'r')."""
    align = align or 'l' + 'r' * (len(header) - 1)
    marks = [':---' if a == 'l' else '---:' for a in align]
    lines = ['| ' + ' | '.join(str(h) for h in header) + ' |',
             '| ' + ' | '.join(marks) + ' |']
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines)


def fmt(value: float, digits: int = 2) -> str:
    """Format a number for a table; NaN becomes a dash."""
    if value is None or not np.isfinite(value):
        return '–'
    return f'{value:.{digits}f}'
