"""
``excitation --params IN.yaml --out PREFIX``: a joint trajectory that makes identification work.

Writes ``PREFIX.yaml``, a ``trajectory_msgs/msg/JointTrajectory`` (the params file's joint
names; points with positions, velocities and accelerations), and ``PREFIX.csv`` (t, q, q̇,
q̈ per joint at 100 Hz): a finite Fourier series per joint, optimised for the condition
number of the base-sensor identification within the given limits, starting and ending at
rest at the middle of the position limits (move the robot there first).
"""

import sys

import numpy as np
import yaml

from . import cli
from .. import config
from .. import excitation as core
from ..model.dynamics import RobotDynamics

DESCRIPTION = 'Write an excitation trajectory (JointTrajectory YAML and CSV) for identify.'


def _per_joint(values, n: int, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.size == 1:
        array = np.full(n, float(array[0]))
    if array.shape != (n,) or not np.all(np.isfinite(array)):
        raise cli.ToolError(f'{name} needs 1 or {n} finite values, got {list(values)}')
    return array


def trajectory(args):
    """
    Return the optimised trajectory, its condition number and the robot of parsed arguments.

    Returns
    -------
    (ExcitationTrajectory, float, RobotModel)

    """
    params = cli.read_params(args.params)
    robot = cli.read_robot(params)
    n = robot.n
    lower = _per_joint(args.lower, n, '--lower')
    upper = _per_joint(args.upper, n, '--upper')
    velocity = _per_joint(args.max_velocity, n, '--max-velocity')
    acceleration = _per_joint(args.max_acceleration, n, '--max-acceleration')
    if np.any(upper <= lower) or np.any(velocity <= 0.0) or np.any(acceleration <= 0.0):
        raise cli.ToolError('limits must have --upper > --lower and positive velocity and '
                            'acceleration limits')
    if not args.duration > 2.0 * args.ramp or not args.period > 0.0 or args.harmonics < 1:
        raise cli.ToolError('--duration must exceed twice --ramp; --period and --harmonics '
                            'must be positive')
    limits = core.Limits(lower=lower, upper=upper, velocity=velocity,
                         acceleration=acceleration)
    found, condition = core.optimise(
        RobotDynamics(robot), limits, config_thresholds(params), harmonics=args.harmonics,
        period=args.period, duration=args.duration, ramp=args.ramp, starts=args.starts,
        iterations=args.iterations, seed=args.seed)
    return found, condition, robot


def excitation(args):
    """Do the work of the tool (raises the tools' expected errors on bad input)."""
    found, condition, robot = trajectory(args)
    reach, speed, accel = found.peaks()
    message = core.joint_trajectory(found, robot.joint_names, rate=args.rate)
    with cli.atomic_stream(f'{args.out}.yaml') as stream:
        stream.write(f'# excitation for identify: {args.duration:g} s, condition number '
                     f'{condition:.3g}; starts and ends at rest at '
                     f'{found.center.tolist()} rad\n')
        yaml.safe_dump(message, stream, default_flow_style=None, sort_keys=False, width=120)
    with cli.atomic_stream(f'{args.out}.csv') as stream:
        core.write_csv(stream, found, robot.joint_names)
    print(f'excitation trajectory: {args.duration:g} s, period {args.period:g} s, '
          f'{args.harmonics} harmonics; condition number {condition:.3g}')
    for name, r, v, a in zip(robot.joint_names, reach, speed, accel):
        print(f'  {name}: ±{r:.3f} rad about the centre, |q̇| ≤ {v:.3f} rad/s, '
              f'|q̈| ≤ {a:.3f} rad/s^2')
    print(f'wrote {args.out}.yaml and {args.out}.csv')


def config_thresholds(params) -> np.ndarray:
    """Return the params file's detection thresholds (the axes' relative weights)."""
    return config.read_pipeline_config(params).detection.thresholds


def parser():
    """Build the command line: its defaults are the limits and shape a user gets."""
    import argparse

    arguments = argparse.ArgumentParser(prog='excitation', description=DESCRIPTION)
    arguments.add_argument('--params', required=True, metavar='IN.yaml',
                           help="the node's params file (the robot)")
    arguments.add_argument('--out', required=True, metavar='PREFIX',
                           help='writes PREFIX.yaml and PREFIX.csv')
    arguments.add_argument('--lower', type=float, nargs='+', default=[-1.5],
                           help='position lower limit(s), rad (one, or one per joint)')
    arguments.add_argument('--upper', type=float, nargs='+', default=[1.5],
                           help='position upper limit(s), rad')
    arguments.add_argument('--max-velocity', type=float, nargs='+', default=[1.0],
                           help='velocity limit(s), rad/s')
    arguments.add_argument('--max-acceleration', type=float, nargs='+', default=[2.0],
                           help='acceleration limit(s), rad/s^2')
    arguments.add_argument('--duration', type=float, default=120.0, help='s (default 120)')
    arguments.add_argument('--period', type=float, default=10.0,
                           help='period of the fundamental, s (default 10)')
    arguments.add_argument('--harmonics', type=int, default=5, help='default 5')
    arguments.add_argument('--ramp', type=float, default=2.0,
                           help='start and stop ramps, s (default 2)')
    arguments.add_argument('--rate', type=float, default=10.0,
                           help='JointTrajectory points per second (default 10)')
    arguments.add_argument('--starts', type=int, default=3, help='optimiser restarts')
    arguments.add_argument('--iterations', type=int, default=40, help='per restart')
    arguments.add_argument('--seed', type=int, default=0)
    return arguments


def main(argv=None) -> int:
    """Entry point of ``ros2 run collision_detector excitation``."""
    return cli.run('excitation', excitation, parser(), argv)


if __name__ == '__main__':
    sys.exit(main())
