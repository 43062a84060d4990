"""
The demo: the detector node against the simulated robot cell, with the seed's Table 2.

``python -m collision_detector.sim.demo`` (what ``scripts/demo.sh`` runs) starts two
processes, the detector (``collision_detector.ros.node`` with ``config/paper_robot.yaml``) and
the simulated cell (``collision_detector.sim.cell_node``: the paper robot running the
seed's motion cycle with sensor and encoder noise, pushed once per cycle by 100 N at the
ten points of the benchmark), then watches the topics like any user would and prints, for
each push, when it was detected and where the detector put it, next to the truth and to
the errors the seed reports in its Table 2. It ends with the false alarms seen in between.

``--offline`` feeds the same cell to the numerical core directly, without ROS, many times
faster than real time; its figures are exact to the sample (the live latency includes DDS
transport and is measured on the wall clock).
"""

import argparse
import math
import os
from pathlib import Path
import subprocess
import sys
import time

import numpy as np

from .cell import CellConfig, SimulatedCell, table2_pushes
from .evaluation import replay, SEED_FORCE_ERROR, SEED_POSITION_ERROR
from .trajectory import MotionCycle
from ..config import read_robot_model
from ..model.dynamics import RobotDynamics
from ..model.validation import load_params_file


def default_config() -> Path:
    """Return ``config/paper_robot.yaml``: the source tree's, else the installed one."""
    source = Path(__file__).resolve().parents[2] / 'config' / 'paper_robot.yaml'
    if source.exists():
        return source
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory('collision_detector')) / 'config' / \
        'paper_robot.yaml'


HEADER = ('push  link  dist   latency  |F| est/true    F err (seed)     '
          'P est (mm)               P true (mm)              P err (seed)   cond')


def _row(index, link, true_link, distance, latency, force, true_force, point, true_point,
         well_conditioned) -> str:
    """
    Format one push's line of the table (SI in, mm and % out).

    ``link`` and ``well_conditioned`` may be None where the source does not say (the live
    topics carry the point, not the link): the true link is then shown in brackets.
    """
    force_error = 100.0 * np.linalg.norm(force - true_force) / np.linalg.norm(true_force)
    position_error = 100.0 * np.linalg.norm(point - true_point) / distance
    if link is None:
        link_text = f'({true_link})'
    else:
        link_text = f'{link}' if link == true_link else f'{link}!={true_link}'
    quality = {None: '-', True: 'well', False: 'poor'}[well_conditioned]
    return (f'{index + 1:>4}  {link_text:>4}  {distance * 1e3:3.0f}mm  {latency * 1e3:5.1f}ms  '
            f'{np.linalg.norm(force):5.1f}/{np.linalg.norm(true_force):5.1f} N  '
            f'{force_error:5.2f}% ({SEED_FORCE_ERROR[index]:4.2f}%)  '
            f'({point[0] * 1e3:6.1f} {point[1] * 1e3:6.1f} {point[2] * 1e3:6.1f})  '
            f'({true_point[0] * 1e3:6.1f} {true_point[1] * 1e3:6.1f} '
            f'{true_point[2] * 1e3:6.1f})  '
            f'{position_error:5.2f}% ({SEED_POSITION_ERROR[index]:4.2f}%)  '
            f'{quality}')


def run_offline(config: Path, cycles: int, method: str) -> int:
    """Replay the cell through the core and print the table; return an exit status."""
    from ..localization import LocalizationConfig
    from ..pipeline import Pipeline, PipelineConfig

    description = read_robot_model(load_params_file(config))
    dynamics = RobotDynamics(description)
    cycle = MotionCycle()
    pushes = table2_pushes(dynamics, cycle)[:cycles]
    cell = SimulatedCell(dynamics, cycle, pushes, CellConfig())
    pipeline = Pipeline(RobotDynamics(description),
                        PipelineConfig(localization=LocalizationConfig(method=method)))
    started = time.perf_counter()
    score = replay(pipeline, cell.run(cycles * cycle.period), pushes)
    elapsed = time.perf_counter() - started
    print(f'offline replay, {method}: {score.samples} wrench samples '
          f'({cycles * cycle.period:.0f} s of robot time) in {elapsed:.1f} s')
    print(HEADER)
    for push in score.pushes:
        print(_row(push.index, push.link, push.true_link, push.distance, push.latency,
                   push.force, push.true_force, push.point, push.true_point,
                   push.well_conditioned))
    print(f'false collision events: {len(score.false_events)} over {score.free_time:.0f} s '
          f'of collision-free motion; compensated force RMS '
          f'{np.array2string(score.free_rms[:3], precision=3)} N, moment RMS '
          f'{np.array2string(score.free_rms[3:], precision=4)} N m')
    missed = sum(math.isnan(push.latency) for push in score.pushes)
    return 1 if missed or score.false_events else 0


def run_live(config: Path, cycles: int, method: str) -> int:
    """Run the detector and the cell as ROS 2 processes, watch them, print the table."""
    from .monitor import watch

    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(60 + os.getpid() % 40))
    os.environ.update(env)
    detector = subprocess.Popen(
        [sys.executable, '-m', 'collision_detector.ros.node', '--ros-args', '--params-file',
         str(config), '-p', f'localization.method:={method}'], env=env)
    cell = None
    try:
        cell = subprocess.Popen(
            [sys.executable, '-m', 'collision_detector.sim.cell_node', '--ros-args',
             '-p', f'robot_file:={config}', '-p', f'cycles:={cycles}', '-p',
             'pushes:=table2'], env=env)
        return watch(cell, config, cycles, _row, HEADER)
    finally:
        for process in (cell, detector):
            if process is not None and process.poll() is None:
                process.send_signal(2)
        for process in (cell, detector):
            if process is not None:
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()


def main(argv=None) -> int:
    """Parse the command line and run the demo."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--offline', action='store_true',
                        help='replay through the core without ROS (fast, exact stamps)')
    parser.add_argument('--cycles', type=int, default=10,
                        help='motion cycles, one push each (1-10, default 10)')
    parser.add_argument('--method', default='least_squares',
                        choices=('least_squares', 'projection'),
                        help='localization method')
    parser.add_argument('--config', type=Path, default=None,
                        help='robot params file (default: config/paper_robot.yaml)')
    args = parser.parse_args(argv)
    cycles = min(max(args.cycles, 1), 10)
    config = args.config or default_config()
    if args.offline:
        return run_offline(config, cycles, args.method)
    return run_live(config, cycles, args.method)


if __name__ == '__main__':
    sys.exit(main())
