"""
The parameters: names, types, defaults and meanings, and their reading into the core's settings.

This is the only module that knows the parameter names beyond the robot description's own
(:mod:`collision_detector.model.description`). It knows no ROS: the node declares
:data:`SPECS` with ROS descriptors (:mod:`collision_detector.ros.parameters`), and the
offline tools read the same params file through :func:`read_pipeline_config` and
:func:`read_description`, so a file the node would refuse is refused by them too.

Internal knobs of the core (fit windows, release band, localization tolerances) are not
parameters: they are the defaults of the core's config dataclasses, each explained there.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from .detection import DetectionConfig
from .joint_state import JointStateConfig
from .localization import LocalizationConfig
from .model import dh
from .model.description import description_from_params, payload_from_params, read_links
from .model.description import RigidBody, RobotDescription
from .model.description import STANDARD_GRAVITY
from .model.robot import expressed_in, RobotModel
from .model.urdf import robot_model_from_urdf
from .model.validation import given, ParameterError, read_bool, read_int, read_number
from .model.validation import load_params_file, read_string, read_vector
from .pipeline import LOCALIZERS, PipelineConfig

# Value types of the parameters (the ROS layer maps them to its own).
BOOL, INTEGER, DOUBLE, STRING = 'bool', 'integer', 'double', 'string'
DOUBLE_ARRAY, STRING_ARRAY = 'double[]', 'string[]'


@dataclass(frozen=True)
class Spec:
    """
    One parameter.

    Attributes
    ----------
    name : str
        Its params-file name.
    value_type : str
        One of :data:`BOOL`, :data:`INTEGER`, :data:`DOUBLE`, :data:`STRING`,
        :data:`DOUBLE_ARRAY`, :data:`STRING_ARRAY`.
    default : object
        Its default value; None when it has none (not given until set).
    description : str
        What it means, with its unit.
    read_only : bool
        Fixed once the node runs (the robot model and what is built from it, and the
        safety settings no participant of the graph may weaken).
    at_least, at_most : float or None
        Range of a scalar, published in the ROS descriptor (validation does the rest).

    """

    name: str
    value_type: str
    default: Any
    description: str
    read_only: bool = False
    at_least: Optional[float] = None
    at_most: Optional[float] = None


_INF = math.inf
_DETECTION, _JOINT_STATE, _PIPELINE = DetectionConfig(), JointStateConfig(), PipelineConfig()
SPECS: Tuple[Spec, ...] = (
    # The robot model (read-only: the dynamic model is built from it once).
    Spec('model.source', STRING, 'dh',
         "where the robot model comes from: 'dh' (the D-H parameters) or 'urdf'", True),
    Spec('model.urdf_file', STRING, '',
         "with 'urdf': path of the URDF file (xacro expanded; package://pkg/... resolved in "
         "the package's share directory); empty: read from the robot_description topic",
         True),
    Spec('model.sensor_link', STRING, '',
         "with 'urdf': the link whose frame is the sensor's; every link below it loads it",
         True),
    Spec('joint_names', STRING_ARRAY, None,
         "the n moving joints, base to tip; with 'urdf' optional (default: every movable "
         'joint below model.sensor_link that is no mimic joint, depth-first)', True),
    Spec('dh.convention', STRING, 'modified',
         "D-H convention: 'modified' (Craig) or 'standard'", True),
    Spec('dh.a', DOUBLE_ARRAY, None, 'D-H link lengths a, m (n values)', True),
    Spec('dh.alpha', DOUBLE_ARRAY, None, 'D-H link twists alpha, rad (n values)', True),
    Spec('dh.d', DOUBLE_ARRAY, None, 'D-H link offsets d, m (n values)', True),
    Spec('dh.theta_offset', DOUBLE_ARRAY, None,
         'D-H joint-angle offsets, rad (n values; theta_i = offset_i + q_i); default zeros',
         True),
    Spec('links.mass', DOUBLE_ARRAY, None, 'mass of each moving link, kg (n values)', True),
    Spec('links.com', DOUBLE_ARRAY, None,
         'centre of mass of each link in its D-H frame, m (3n values: x, y, z per link)', True),
    Spec('links.inertia', DOUBLE_ARRAY, None,
         'inertia about each centre of mass, link-frame axes, kg m^2 (6n values: ixx, ixy, '
         'ixz, iyy, iyz, izz per link)', True),
    Spec('base.mass', DOUBLE, None,
         'mass of the part between the sensor and joint 1, kg; default 0.0', True),
    Spec('base.com', DOUBLE_ARRAY, None,
         'centre of mass of the base part in frame {0}, m (3 values); default zeros', True),
    Spec('gravity', DOUBLE_ARRAY, [0.0, 0.0, -STANDARD_GRAVITY],
         'gravity in frame {0}, m/s^2', True),
    Spec('sensor.position', DOUBLE_ARRAY, [0.0, 0.0, 0.0],
         'sensor frame origin in frame {0}, m', True),
    Spec('sensor.rpy', DOUBLE_ARRAY, [0.0, 0.0, 0.0],
         'sensor frame orientation in frame {0}: roll, pitch, yaw about fixed x, y, z, rad',
         True),
    Spec('skeleton.tip', DOUBLE_ARRAY, None,
         'far end of the last link in its D-H frame, m (3 values); closes the kinematic '
         'skeleton used by the localization; not given: twice the last link centre of mass',
         True),
    Spec('skeleton.radius', DOUBLE_ARRAY, None,
         'approximate radius of the base part and of each link around its skeleton, m '
         '(n + 1 values, base first); places a contact the frames leave undetermined on the '
         'surface where the line of action enters it; not given: zeros (the point of the '
         'line nearest the skeleton)', True),
    Spec('localization.method', STRING, 'least_squares',
         "contact-point method: 'least_squares' or 'projection' (the seed's)", True),
    # The payload (changeable at run time).
    Spec('payload.mass', DOUBLE, 0.0,
         'tool and workpiece carried by the last moving link, kg', at_least=0.0, at_most=_INF),
    Spec('payload.frame', STRING, '',
         "with 'urdf': the link fixed to the last moving link that payload.com and "
         "payload.inertia are given in (e.g. tool0); empty: the last moving link's frame. "
         "With 'dh' always the last link's D-H frame"),
    Spec('payload.com', DOUBLE_ARRAY, [0.0, 0.0, 0.0],
         "the payload's centre of mass in payload.frame, m (3 values)"),
    Spec('payload.inertia', DOUBLE_ARRAY, [0.0] * 6,
         "the payload's inertia about its centre of mass, that frame's axes, kg m^2 "
         '(ixx, ixy, ixz, iyy, iyz, izz; zeros: a point mass)'),
    # The sensor input.
    Spec('sensor.frame_id', STRING, '',
         "the sensor frame's name; empty: take the input's header.frame_id; when set, a "
         'wrench in another frame is refused (a fault)'),
    Spec('sensor.bias', DOUBLE_ARRAY, None,
         'sensor bias subtracted from every reading, N and N m (6 values); not given: '
         'zeros. ~/tare replaces it; setting it replaces a tare. For a sensor whose '
         'unloaded offset exceeds the thresholds (a tare is refused during a collision), '
         'read ~/compensated_wrench with nothing touching the robot and set it here'),
    Spec('sensor.saturation', DOUBLE_ARRAY, None,
         'sensor range per axis, N and N m (6 values: fx, fy, fz, mx, my, mz); a reading at '
         'or beyond it is a collision; not given: no saturation check', True),
    # Detection.
    Spec('detection.force_threshold', DOUBLE_ARRAY, _DETECTION.force_threshold.tolist(),
         'collision threshold on each compensated force axis, N (3 values, > 0)'),
    Spec('detection.torque_threshold', DOUBLE_ARRAY, _DETECTION.torque_threshold.tolist(),
         'collision threshold on each compensated moment axis, N m (3 values, > 0)'),
    Spec('detection.debounce_time', DOUBLE, _DETECTION.debounce_time,
         'an exceedance just over the thresholds must last this long to start a collision, '
         's; a larger one less, never fewer than two samples', at_least=0.0, at_most=_INF),
    Spec('detection.release_time', DOUBLE, _DETECTION.release_time,
         'every axis must stay within the release band this long to end a collision, s',
         at_least=0.0, at_most=_INF),
    # Joint states.
    Spec('joint_state_timeout', DOUBLE, _JOINT_STATE.timeout,
         'joint states older than this, relative to the wrench stamp, cannot be used, s',
         at_least=0.0, at_most=_INF),
    Spec('joint_state_max_jerk', DOUBLE, _JOINT_STATE.max_jerk,
         "bound on the robot's joint jerk |d(q̈)/dt|, rad/s^3 (its controller's limit): "
         'bounds the error of the causal acceleration estimate (widens the immediate '
         'thresholds)', at_least=0.0, at_most=_INF),
    Spec('joint_state_delay', DOUBLE, _JOINT_STATE.delay,
         'constant offset between the joint-state and wrench clocks, subtracted from every '
         'joint-state stamp, s: positive when joint states are stamped late (driver '
         "latency), negative when wrenches are (the sensor filter's delay)",
         at_least=-1.0, at_most=1.0),
    Spec('fail_safe', BOOL, _PIPELINE.fail_safe,
         'report a collision while the robot state is unknown (no, stale or invalid joint '
         'states)', True),
    # The node's service and status.
    Spec('tare.samples', INTEGER, _PIPELINE.tare_samples, 'wrench samples averaged by ~/tare',
         at_least=1, at_most=1_000_000),
    Spec('tare.timeout', DOUBLE, 5.0,
         'a tare fails when it has not completed within this time, s',
         at_least=0.0, at_most=_INF),
    Spec('diagnostics.period', DOUBLE, 1.0, 'period of the /diagnostics status, s', True,
         at_least=0.0, at_most=_INF),
)
SPEC_BY_NAME: Dict[str, Spec] = {spec.name: spec for spec in SPECS}
REQUIRED = ('joint_names', 'dh.a', 'dh.alpha', 'dh.d', 'links.mass', 'links.com',
            'links.inertia')
PAYLOAD = ('payload.mass', 'payload.frame', 'payload.com', 'payload.inertia')
SOURCES = ('dh', 'urdf')
# Changeable at run time and deciding what counts as a collision: a change is logged loudly.
SAFETY = ('detection.force_threshold', 'detection.torque_threshold', 'detection.debounce_time',
          'detection.release_time', 'joint_state_timeout', 'joint_state_max_jerk',
          'sensor.bias', 'sensor.frame_id')
# What the robot description is read from.
MODEL = ('joint_names', 'dh.convention', 'dh.a', 'dh.alpha', 'dh.d', 'dh.theta_offset',
         'links.mass', 'links.com', 'links.inertia', 'base.mass', 'base.com', 'gravity',
         'sensor.position', 'sensor.rpy', 'skeleton.tip', 'skeleton.radius', 'payload.mass',
         'payload.com', 'payload.inertia')
LINKS = ('links.mass', 'links.com', 'links.inertia')


def with_defaults(params: Mapping[str, Any]) -> Dict[str, Any]:
    """Return ``params`` for every spec, the spec's default where absent or not given."""
    return {spec.name: params[spec.name] if given(params, spec.name) else spec.default
            for spec in SPECS}


def read_description(params: Mapping[str, Any]) -> RobotDescription:
    """
    Read and validate the D-H robot model parameters (payload included).

    Raises
    ------
    ParameterError
        Naming the first missing or invalid parameter.

    """
    for name in REQUIRED:
        if not given(params, name):
            raise ParameterError(name, 'is missing (or an empty list)')
    return description_from_params({name: params[name] for name in MODEL
                                    if given(params, name)})


def model_source(params: Mapping[str, Any]) -> str:
    """Return ``model.source`` (``'dh'`` or ``'urdf'``), validated."""
    return read_string(with_defaults(params), 'model.source', choices=SOURCES)


def urdf_from_topic(params: Mapping[str, Any]) -> bool:
    """Whether the URDF is to be read from the ``robot_description`` topic."""
    return model_source(params) == 'urdf' and not read_string(with_defaults(params),
                                                              'model.urdf_file')


def read_robot_model(params: Mapping[str, Any], robot_description: Optional[str] = None
                     ) -> RobotModel:
    """
    Read and validate the robot model parameters and build the model, from either source.

    Parameters
    ----------
    params : mapping
        Parameter name to value.
    robot_description : str, optional
        The URDF received on the ``robot_description`` topic, used with ``model.source``
        ``urdf`` and an empty ``model.urdf_file``.

    Raises
    ------
    ParameterError
        Naming the first missing or invalid parameter.

    """
    current = with_defaults(params)
    frame = read_string(current, 'payload.frame')
    if model_source(params) == 'dh':
        if frame:
            raise ParameterError('payload.frame', "is only used with model.source 'urdf' "
                                 "(with 'dh' the payload is in the last link's D-H frame)")
        return dh.robot_model(read_description(params))
    sensor_link = read_string(current, 'model.sensor_link')
    if not sensor_link:
        raise ParameterError('model.sensor_link', "is required with model.source 'urdf'")
    path = read_string(current, 'model.urdf_file')
    if path:
        xml = read_urdf_file(path)
    elif robot_description is None:
        raise ParameterError('model.urdf_file', 'is empty and no URDF arrived on the '
                                                'robot_description topic')
    else:
        xml = robot_description
    names = current.get('joint_names')
    if names is not None and (isinstance(names, (str, bytes)) or not all(
            isinstance(x, str) and x for x in names)):
        raise ParameterError('joint_names', f'must be a list of names, got {names!r}')
    options = {'joint_names': names, 'gravity': read_vector(current, 'gravity', 3),
               'payload': payload_from_params(current), 'payload_frame': frame}
    try:
        return _urdf_model(xml, sensor_link, current, options)
    except ParameterError as error:
        if path or error.name != 'model.urdf_file':
            raise
        raise ParameterError('model.urdf_file', 'is empty, and the URDF received on '
                             f'robot_description {error.message}') from None


def _urdf_model(xml: str, sensor_link: str, current: Mapping[str, Any],
                options: Dict[str, Any]) -> RobotModel:
    """Build the URDF model, with what the parameters replace (links, radii, tip)."""
    robot = robot_model_from_urdf(xml, sensor_link, **options)
    # What replaces the URDF's values has one entry per followed joint: known only now.
    n = robot.n
    replaced = {}
    if any(given(current, name) for name in LINKS):
        replaced['links'] = read_links(current, n)
    if given(current, 'skeleton.radius'):
        replaced['radii'] = read_vector(current, 'skeleton.radius', n + 1, non_negative=True)
    if given(current, 'skeleton.tip'):
        replaced['tip'] = read_vector(current, 'skeleton.tip', 3)
    return robot_model_from_urdf(xml, sensor_link, **options, **replaced) if replaced \
        else robot


def read_urdf_file(path: str) -> str:
    """
    Read a URDF file; ``package://<package>/<path>`` is in that package's share directory.

    This package's own files are taken from the source tree when run from it.

    Raises
    ------
    ParameterError
        Naming ``model.urdf_file``: the file cannot be read.

    """
    resolved = Path(path)
    if path.startswith('package://'):
        package, _, relative = path[len('package://'):].partition('/')
        source_tree = Path(__file__).resolve().parents[1]
        if package == 'collision_detector' and (source_tree / relative).exists():
            resolved = source_tree / relative
        else:
            try:
                from ament_index_python.packages import get_package_share_directory
                resolved = Path(get_package_share_directory(package)) / relative
            except (ImportError, LookupError, ValueError) as error:
                raise ParameterError('model.urdf_file', f'{path!r}: package {package!r} not '
                                     f'found ({type(error).__name__})') from None
    try:
        return resolved.read_text(encoding='utf-8')
    except OSError as error:
        raise ParameterError('model.urdf_file', f'{path!r} cannot be read: '
                                                f'{error.strerror}') from None
    except UnicodeDecodeError:
        raise ParameterError('model.urdf_file', f'{path!r} is not a text file') from None


def read_pipeline_config(params: Mapping[str, Any]) -> PipelineConfig:
    """
    Read and validate the pipeline's settings.

    Parameters
    ----------
    params : mapping
        Parameter name to value (absent or None: the default).

    Raises
    ------
    ParameterError
        Naming the first invalid parameter.

    """
    current = with_defaults(params)
    detection = DetectionConfig(
        force_threshold=read_vector(current, 'detection.force_threshold', 3, positive=True),
        torque_threshold=read_vector(current, 'detection.torque_threshold', 3, positive=True),
        debounce_time=read_number(current, 'detection.debounce_time', non_negative=True),
        release_time=read_number(current, 'detection.release_time', non_negative=True))
    delay = read_number(current, 'joint_state_delay', at_most=1.0)
    if delay < -1.0:
        raise ParameterError('joint_state_delay', f'must be >= -1.0, got {delay!r}')
    joint_state = JointStateConfig(
        timeout=read_number(current, 'joint_state_timeout', positive=True),
        max_jerk=read_number(current, 'joint_state_max_jerk', non_negative=True),
        delay=delay)
    saturation = None
    if given(current, 'sensor.saturation'):
        saturation = read_vector(current, 'sensor.saturation', 6, positive=True)
    return PipelineConfig(
        detection=detection, joint_state=joint_state,
        localization=LocalizationConfig(
            method=read_string(current, 'localization.method', choices=LOCALIZERS)),
        fail_safe=read_bool(current, 'fail_safe'),
        sensor_frame_id=read_string(current, 'sensor.frame_id'),
        saturation=saturation,
        bias=read_vector(current, 'sensor.bias', 6, default=np.zeros(6)),
        tare_samples=read_int(current, 'tare.samples', at_least=1))


def read_params_file(path) -> Dict[str, Any]:
    """
    Read a node params file and check it as the node would.

    Returns
    -------
    dict
        The flat parameters (unknown names kept: the node ignores them with a warning).

    Raises
    ------
    ParameterError
        The file is unreadable, or names the first invalid parameter.

    """
    params = load_params_file(path)
    if not urdf_from_topic(params):
        read_robot_model(params)
    read_pipeline_config(params)
    return params


def read_payload(params: Mapping[str, Any], robot: Optional[RobotModel] = None
                 ) -> RigidBody:
    """
    Read and validate ``payload.*`` for a robot.

    Returns
    -------
    RigidBody
        The payload in the last link's ``links.*`` frame (what
        :meth:`~.model.dynamics.RobotDynamics.set_payload` takes): kg, m, kg m^2. Without
        ``robot``, only the values are checked and the payload is returned in its frame.

    Raises
    ------
    ParameterError
        An invalid value (see :func:`~.model.description.payload_from_params`), or a
        ``payload.frame`` that is not fixed to the last moving link.

    """
    current = with_defaults(params)
    frame = read_string(current, 'payload.frame')
    payload = payload_from_params(current)
    if robot is None:
        return payload
    frames = robot.payload_frames
    if frame not in frames:
        known = ', '.join(sorted(name for name in frames if name))
        raise ParameterError('payload.frame', f'{frame!r} is not a frame fixed to the last '
                                              f'moving link (those are: {known or "none"})')
    return expressed_in(payload, frames[frame])
