"""
False collision events on long collision-free motion, and which check raised each.

The calibration section's held-out motion (the robot's cycle, blended within the jerk
bound) through the core with the exact model, at the params file's thresholds; one line per
collision onset: the immediate check's |compensated| / thresholds per axis at the onset and
the largest settled moment over δ_m among the samples just settled. Run:
``python -m bench.false_events six_dof 1200`` (robot key of ``bench.common.CONFIGS``, s).
"""

import argparse
import time

from collision_detector import config
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import CellConfig, SimulatedCell
import numpy as np

from . import common
from .calibration import held_out_cycle


def main(argv=None) -> int:
    """Run the motion; print every onset, the count and the rate per hour."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('robot', choices=sorted(common.CONFIGS))
    parser.add_argument('seconds', type=float)
    parser.add_argument('--seed', type=int, default=5)
    args = parser.parse_args(argv)
    params = common.params(args.robot)
    cycle = held_out_cycle(args.robot)
    cell = SimulatedCell(common.dynamics(args.robot), cycle, (), config=CellConfig(seed=args.seed))
    pipeline = Pipeline(RobotDynamics(config.read_description(params)),
                        config.read_pipeline_config(params))
    delta_m = pipeline.config.detection.torque_threshold
    start, onsets, began = 2.0 * cycle.period, 0, time.monotonic()
    settled = []
    for event in cell.run(start + args.seconds, t_start=start):
        if event[0] == 'joint_state':
            _, stamp, names, q, dq = event
            pipeline.add_joint_state(stamp, names, q, () if dq is None else dq)
            settled = [c for _, c in pipeline.settle()] or settled
            continue
        result = pipeline.process(event[1], event[2])
        settled = [c for _, c in result.settled] or settled
        if result.onset:
            onsets += 1
            immediate = np.abs(result.compensated) / result.thresholds
            worst = max(np.max(np.abs(c[3:]) / delta_m) for c in settled)
            print(f'onset at {event[1] - start:8.3f} s: immediate |c|/threshold '
                  f'{np.round(immediate, 2)}, settled max |m|/δ_m {worst:.2f}')
    rate = (f'{3600.0 * onsets / args.seconds:.1f}/h' if onsets else
            f'below {3.0 * 3600.0 / args.seconds:.0f}/h at 95 %')
    print(f'{args.robot}: {onsets} false events in {args.seconds:g} s ({rate}), '
          f'{time.monotonic() - began:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
