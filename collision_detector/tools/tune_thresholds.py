"""
``tune_thresholds BAG --params IN.yaml --out OUT.yaml [--false-alarms-per-hour R]``.

From collision-free motion, with IN.yaml's (identified) model: the per-axis
``detection.force_threshold`` and ``detection.torque_threshold`` for at most R false
collision events per hour (default 0.1) of the node's flag on motion like the recording's,
from an extreme-value fit of the node's own decision statistic
(:mod:`collision_detector.thresholds`), both of its streams; ``detection.debounce_time``
is the one the fit accounts for and is written with them. Prints the expected rate and the
smallest force the detector then flags at the tip and halfway along the arm.
"""

import dataclasses
import datetime
import sys

import numpy as np

from . import cli
from .. import config
from .. import replay
from .. import thresholds as core

DESCRIPTION = 'Per-axis collision thresholds for a target false-alarm rate, from a recording.'
# Thresholds of the replay that measures the statistic: nothing is ever flagged.
UNREACHABLE = 1e9


def report(tuning: core.Tuning, rate: float, bag: str, debounce: float,
           forces: dict) -> str:
    """Return the summary (printed, and the OUT file's comment block) as lines of text."""
    lines = [f'tuned detection.force_threshold and detection.torque_threshold from {bag} '
             f'({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC)',
             f'target {rate:g} false events per hour; expected {tuning.rate:.3g} per hour '
             f'(Gumbel fit of {tuning.blocks} block maxima of {tuning.block:g} s over '
             f'{tuning.duration:.0f} s, debounce {debounce * 1e3:g} ms)',
             'axis  threshold  largest seen  release floor  Gumbel location, scale']
    units = ('N', 'N', 'N', 'N m', 'N m', 'N m')
    for name, unit, axis in zip(('fx', 'fy', 'fz', 'mx', 'my', 'mz'), units, tuning.axes):
        lines.append(f'  {name}  {axis.threshold:9.4f}  {axis.largest:12.4f}  '
                     f'{axis.release_floor:13.4f}  {axis.location:8.4f}, {axis.scale:.4f} '
                     f'{unit}')
    for where, (best, worst) in forces.items():
        lines.append(f'smallest force flagged at the {where}: {best:.2f} N in the easiest '
                     f'direction, {worst:.2f} N in any direction')
    return '\n'.join(lines)


def tune(args):
    """
    Do the work of the tool (raises the tools' expected errors on bad input).

    Returns
    -------
    (Tuning, dict)
        The thresholds found and the smallest forces flagged: ``'tip'`` and ``'middle of
        the arm'`` to (easiest direction, any direction), N.

    """
    if not args.false_alarms_per_hour > 0.0:
        raise cli.ToolError(f'--false-alarms-per-hour must be > 0, got '
                            f'{args.false_alarms_per_hour}')
    params = cli.read_params(args.params)
    robot = cli.read_robot(params)
    recording = cli.read_recording(args)
    stamps, positions = recording.joint_arrays(robot.joint_names)
    settings = config.read_pipeline_config(params)
    detection = settings.detection
    never = dataclasses.replace(settings, detection=dataclasses.replace(
        detection, force_threshold=np.full(3, UNREACHABLE),
        torque_threshold=np.full(3, UNREACHABLE)))
    pipeline = cli.pipeline(params, robot, never)
    settled = []
    pipeline.settled.listener = lambda stamp, compensated, widening: settled.append(
        (stamp, compensated, widening))
    rows = [row for row in replay.replay(recording, pipeline)
            if row.result.compensated is not None]
    if not rows or not settled:
        raise cli.ToolError(f'{args.bag}: no wrench sample could be judged (joint states '
                            'missing or stale?)')
    immediate = (np.array([row.stamp for row in rows]),
                 np.array([row.result.compensated for row in rows]),
                 np.array([row.result.thresholds for row in rows]) - UNREACHABLE)
    late = (np.array([s[0] for s in settled]), np.array([s[1] for s in settled]),
            np.array([s[2] for s in settled]))
    streams = [(stamps_, core.decision_statistic(stamps_, compensated, widening,
                                                 detection.debounce_time,
                                                 detection.excess_scale),
                core.calm_statistic(compensated, widening, detection.release_ratio))
               for stamps_, compensated, widening in (immediate, late)]
    period = float(np.median(np.diff(immediate[0]))) if len(rows) > 1 else 1.0
    try:
        tuning = core.tune(streams, args.false_alarms_per_hour,
                           detection.release_time / period)
    except ValueError as error:
        raise cli.ToolError(f'{args.bag}: {error}') from None
    # The smallest force flagged, at the recording's middle pose.
    middle = positions[len(positions) // 2]
    tip, mid = core.arm_points(pipeline.dynamics.sensor_M_links(middle),
                               pipeline.dynamics.skeletons)
    forces = {'tip': core.smallest_detected_force(tip, tuning.thresholds),
              'middle of the arm': core.smallest_detected_force(mid, tuning.thresholds)}
    summary = report(tuning, args.false_alarms_per_hour, args.bag, detection.debounce_time,
                     forces)
    out = dict(params)
    out['detection.force_threshold'] = [float(v) for v in tuning.thresholds[:3]]
    out['detection.torque_threshold'] = [float(v) for v in tuning.thresholds[3:]]
    out['detection.debounce_time'] = float(detection.debounce_time)
    cli.write_atomically(args.out, cli.dump_params(out, summary + f'\nfrom: {args.params}'),
                         check=cli.read_params)
    print(summary)
    print(f'wrote {args.out}')
    return tuning, forces


def parser():
    """Return the tool's argument parser."""
    arguments = cli.parser('tune_thresholds', DESCRIPTION, out=True)
    arguments.add_argument('--false-alarms-per-hour', type=float, default=0.1, metavar='R',
                           help='target false collision events per hour (default 0.1)')
    return arguments


def main(argv=None) -> int:
    """Entry point of ``ros2 run collision_detector tune_thresholds``."""
    return cli.run('tune_thresholds', tune, parser(), argv)


if __name__ == '__main__':
    sys.exit(main())
