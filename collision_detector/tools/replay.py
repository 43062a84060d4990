"""
``replay BAG --params IN.yaml [--csv FILE] [--plot FILE.png] [--queued]``: the detector offline.

Runs the node's pipeline over the bag's messages in the bag's order (the node keeping up),
or with ``--queued`` as a node draining a backlog takes them (each wrench after the joint
states up to 0.1 s past it; see :mod:`collision_detector.replay`), faster than real time,
and prints one line per collision event (start and end stamp, peak force, contact point)
and a summary. ``--csv`` writes the contract's CSV (one row per wrench sample: what the
node publishes for it), ``--plot`` the trace picture (compensated wrench with the
threshold bands, the flag, the contact points).
"""

import sys

import numpy as np

from . import cli
from .. import replay as core

DESCRIPTION = __doc__.strip().splitlines()[0]


def _point(point) -> str:
    if point is None:
        return 'none'
    return '(' + ', '.join(f'{v:.3f}' for v in point) + ') m'


def replay(args):
    """Do the work of the tool (raises the tools' expected errors on bad input)."""
    params = cli.read_params(args.params)
    robot = cli.read_robot(params)
    recording = cli.read_recording(args)
    recording.joint_arrays(robot.joint_names)  # a recording of another robot: say so
    rows = core.replay(recording, cli.pipeline(params, robot), queued=args.queued)
    found = core.events(rows)
    print(f'{len(found)} collision event(s) in {args.bag}')
    for k, event in enumerate(found, 1):
        end = f'{event.end:.6f} s' if event.end is not None else 'still active at the end'
        print(f'  {k:3d}  start {event.start:.6f} s  end {end}  peak force '
              f'{event.peak_force:.2f} N  contact point {_point(event.point)}')
    judged = [row.compensated for row in rows if row.compensated is not None]
    faults = sum(row.result.fault is not None for row in rows)
    flagged = sum(row.result.collision for row in rows)
    duration = rows[-1].stamp - rows[0].stamp if len(rows) > 1 else 0.0
    print(f'{len(rows)} wrench samples over {duration:.1f} s: {len(judged)} compensated, '
          f'{faults} with a fault, {flagged} flagged')
    if judged:
        rms = np.sqrt(np.mean(np.square(judged), axis=0))
        print('compensated wrench RMS (N, N m): ' + ', '.join(
            f'{axis} {value:.4f}' for axis, value in zip(('fx', 'fy', 'fz', 'mx', 'my', 'mz'),
                                                         rms)))
    if args.csv:
        with cli.atomic_stream(args.csv) as stream:
            core.write_csv(stream, rows)
        print(f'wrote {args.csv}')
    if args.plot:
        with cli.atomic_path(args.plot) as path:
            core.plot(path, rows, title=f'{args.bag}: {len(found)} collision event(s)')
        print(f'wrote {args.plot}')


def main(argv=None) -> int:
    """Entry point of ``ros2 run collision_detector replay``."""
    arguments = cli.parser('replay', DESCRIPTION)
    arguments.add_argument('--csv', metavar='FILE', help='write one row per wrench sample')
    arguments.add_argument('--plot', metavar='FILE.png', help='write the trace picture')
    arguments.add_argument('--queued', action='store_true',
                           help='judge as a node draining a backlog does (default: as one '
                                "keeping up, in the bag's order)")
    return cli.run('replay', replay, arguments, argv)


if __name__ == '__main__':
    sys.exit(main())
