"""
What every offline tool shares: the bag and params arguments, one-line errors, safe output.

A tool's ``main`` parses its arguments with :func:`parser`, does its work in a function
that raises :class:`ToolError` (or the core's bag, parameter and identification errors) on
bad input, and is wrapped by :func:`run`: one line on stderr naming the problem, exit
status 1, no traceback. Results go through :func:`write_atomically`: the file appears
complete or not at all.
"""

import argparse
from contextlib import contextmanager
import os
from pathlib import Path
import sys
import tempfile
from typing import Callable, Optional, Sequence
import warnings

from .. import config
from ..bag import BagError, JOINT_STATES_TOPIC, read_bag, Recording, WRENCH_TOPIC
from ..identification import IdentificationError, one_blas_thread
from ..model.dynamics import RobotDynamics
from ..model.robot import RobotModel
from ..model.validation import dump_params_file, ParameterError, PhysicsWarning
from ..pipeline import Pipeline, PipelineConfig


class ToolError(ValueError):
    """Bad input to a tool; the message says what, in one line."""


EXPECTED = (ToolError, BagError, ParameterError, IdentificationError)


def parser(prog: str, description: str, out: bool = False) -> argparse.ArgumentParser:
    """Return a parser with ``BAG``, ``--params``, the topic options and maybe ``--out``."""
    result = argparse.ArgumentParser(prog=prog, description=description)
    result.add_argument('bag', metavar='BAG', help='rosbag2 directory (mcap or sqlite3)')
    result.add_argument('--params', required=True, metavar='IN.yaml',
                        help="the node's params file")
    if out:
        result.add_argument('--out', required=True, metavar='OUT.yaml',
                            help='params file to write (IN.yaml with the results)')
    result.add_argument('--wrench-topic', default=WRENCH_TOPIC,
                        help=f'geometry_msgs/msg/WrenchStamped topic (default {WRENCH_TOPIC})')
    result.add_argument('--joint-states-topic', default=JOINT_STATES_TOPIC,
                        help='sensor_msgs/msg/JointState topic (default '
                             f'{JOINT_STATES_TOPIC})')
    return result


def read_params(path) -> dict:
    """Read a params file as the node does (refusing what it refuses)."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', PhysicsWarning)
        return config.read_params_file(path)


def read_robot(params) -> RobotModel:
    """
    Return the robot model of validated params, either source (physics doubts: the node's).

    Raises
    ------
    ToolError
        ``model.source`` ``urdf`` without ``model.urdf_file``: offline, no topic delivers it.

    """
    if config.urdf_from_topic(params):
        raise ToolError('model.urdf_file is empty: offline tools cannot read the URDF from '
                        'the robot_description topic; give its file')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', PhysicsWarning)
        return config.read_robot_model(params)


def pipeline(params, robot: RobotModel, pipeline_config: Optional[PipelineConfig] = None
             ) -> Pipeline:
    """Return the detector the node would build from ``params`` (the same classes)."""
    return Pipeline(RobotDynamics(robot), pipeline_config or config.read_pipeline_config(params))


def read_recording(args) -> Recording:
    """Read the bag named by the parsed arguments."""
    return read_bag(args.bag, args.wrench_topic, args.joint_states_topic)


def dump_params(flat, comment: str) -> str:
    """Return a params file's text: the parameters (floats as floats) under a comment block."""
    def plain(value):
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, float):
            return float(value)
        return value.item() if hasattr(value, 'item') else value

    return dump_params_file({name: plain(value) for name, value in flat.items()}, comment)


@contextmanager
def atomic_path(path):
    """
    Yield a temporary path beside ``path`` that replaces it when the block succeeds.

    On any error the temporary file is removed and ``path`` is left as it was: a file
    appears complete or not at all.
    """
    path = Path(path)
    try:
        handle, temporary = tempfile.mkstemp(prefix=f'.{path.name}.', suffix=path.suffix,
                                             dir=path.parent)
    except OSError as error:
        raise ToolError(f'{path}: cannot write ({error.strerror})') from None
    os.close(handle)
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


@contextmanager
def atomic_stream(path):
    """Yield a text stream whose content replaces ``path`` when the block succeeds."""
    with atomic_path(path) as temporary:
        with open(temporary, 'w', encoding='utf-8') as stream:
            yield stream


def write_atomically(path, text: str, check: Optional[Callable[[Path], None]] = None):
    """
    Write ``text`` to ``path`` through a temporary file in the same directory.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    text : str
        Its content.
    check : callable, optional
        Called with the temporary file's path before it replaces ``path``; raising stops
        the write (the temporary file is removed, ``path`` untouched).

    """
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding='utf-8')
        if check is not None:
            check(temporary)


def run(prog: str, work: Callable[[argparse.Namespace], None],
        arguments: argparse.ArgumentParser, argv: Optional[Sequence[str]] = None) -> int:
    """Parse, do the work (OpenBLAS on one thread), turn expected errors into one line, exit 1."""
    args = arguments.parse_args(argv)
    one_blas_thread()
    try:
        work(args)
    except EXPECTED as error:
        print(f'{prog}: {error}', file=sys.stderr)
        return 1
    except OSError as error:
        print(f'{prog}: {error.filename or ""}: {error.strerror}'.replace(': : ', ': '),
              file=sys.stderr)
        return 1
    return 0
