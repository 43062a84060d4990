"""
``identify BAG --params IN.yaml --out OUT.yaml [--payload-only]``: inertial parameters from motion.

Reads collision-free motion from a bag and writes IN.yaml with the identified ``links.*``
(or, with ``--payload-only``, ``payload.*``) and ``sensor.bias``; ``base.*`` keep their
values (their load is a constant that only adds to the bias; see
:mod:`collision_detector.identification`). Prints the compensated-wrench RMS per axis
before and after, the condition number, how many parameter directions the motion
determined and which parameters stayed at their prior.
"""

import datetime
import sys
import time

import numpy as np

from . import cli
from .. import config
from .. import identification as ident
from ..model.dynamics import RobotDynamics
from ..model.robot import expressed_in

DESCRIPTION = __doc__.strip().splitlines()[0]


def _wrap(prefix: str, items, width: int = 88) -> list:
    lines, line = [], prefix
    for item in items:
        piece = item if line.endswith(': ') or line == prefix else ', ' + item
        if len(line) + len(piece) > width:
            lines.append(line + ',')
            line = '    ' + item
        else:
            line += piece
    lines.append(line)
    return lines


def report(fit: ident.Fit, labels, bag: str, duration: float, what: str,
           seconds: float) -> str:
    """Return the summary (printed, and the OUT file's comment block) as lines of text."""
    stayed, partly = ident.at_prior(fit, labels)
    width = max(len(a) for a in ident.AXES)
    lines = [f'identified {what} and sensor.bias from {bag} '
             f'({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC)',
             f'{fit.samples} samples over {duration:.1f} s, fitted in {seconds:.1f} s; '
             f'{fit.identified} of {fit.determined.size} parameter directions identified, '
             f'condition number {fit.condition:.3g}',
             'compensated wrench RMS per axis (N, N m): before (IN.yaml) -> after; residual '
             'noise']
    for axis, before, after, noise in zip(ident.AXES, fit.rms_before, fit.rms_after,
                                          fit.noise):
        lines.append(f'  {axis:<{width}}  {before:10.4f} -> {after:8.4f}; {noise:8.4f}')
    if stayed:
        lines += _wrap('stayed at the prior (the motion does not determine them): ', stayed)
    if partly:
        lines += _wrap('determined only in combination with others: ', partly)
    lines.append('parameters per body: mass, first moment m c and inertia about its joint '
                 'origin, joint-frame axes')
    lines.append('constant loads (base.*, masses whose joint origins never move) keep their '
                 'prior; their error is in sensor.bias')
    if fit.physical_projection:
        lines.append('the least-squares estimate was projected onto physically consistent '
                     'bodies')
    return '\n'.join(lines)


def identify(args):
    """Do the work of the tool (raises the tools' expected errors on bad input)."""
    params = cli.read_params(args.params)
    robot = cli.read_robot(params)
    prior_bias = config.read_pipeline_config(params).bias
    dynamics = RobotDynamics(robot)
    recording = cli.read_recording(args)
    joint_stamps, positions = recording.joint_arrays(robot.joint_names)
    wrench_stamps, wrenches = recording.wrench_arrays()
    started = time.perf_counter()
    motion = ident.offline_states(joint_stamps, positions, wrench_stamps, wrenches)
    out = dict(params)
    if args.payload_only:
        fit, payload = ident.identify_payload(dynamics, motion, prior_bias)
        labels = ident.parameter_labels(['payload'])
        what = 'payload.*'
        # payload.* are given in payload.frame (the last link's links.* frame by default).
        links_M_frame = robot.payload_frames[params.get('payload.frame') or '']
        payload = expressed_in(payload, links_M_frame.inverse())
        out['payload.mass'] = payload.mass
        out['payload.com'] = payload.com.tolist()
        out['payload.inertia'] = ident.inertia_values(payload.inertia)
    else:
        fit, links = ident.identify_links(dynamics, motion, prior_bias)
        labels = ident.parameter_labels([f'link {i + 1}' for i in range(robot.n)])
        what = 'links.*'
        out['links.mass'] = [link.mass for link in links]
        out['links.com'] = [float(v) for link in links for v in link.com]
        out['links.inertia'] = [v for link in links for v in ident.inertia_values(link.inertia)]
        if config.model_source(params) == 'dh':
            out['base.mass'] = float(robot.base.mass)
            out['base.com'] = np.asarray(robot.base.com, dtype=float).tolist()
    out['sensor.bias'] = fit.bias.tolist()
    summary = report(fit, labels, args.bag, motion.duration, what,
                     time.perf_counter() - started)
    text = cli.dump_params(out, summary + f'\nprior: {args.params}')
    cli.write_atomically(args.out, text, check=cli.read_params)
    print(summary)
    print(f'wrote {args.out}')


def main(argv=None) -> int:
    """Entry point of ``ros2 run collision_detector identify``."""
    arguments = cli.parser('identify', DESCRIPTION, out=True)
    arguments.add_argument('--payload-only', action='store_true',
                           help='identify payload.* and sensor.bias only, the robot held fixed')
    return cli.run('identify', identify, arguments, argv)


if __name__ == '__main__':
    sys.exit(main())
