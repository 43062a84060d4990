"""
The node's ROS parameters: names, types, defaults, descriptors and validation.

This is the only module that knows the parameter names. It declares them on a node, reads
the robot description and the pipeline settings from them (raising
:class:`~collision_detector.robot.ParameterError` naming the parameter) and validates a
run-time change before it is accepted.

rclpy behaviour this module relies on (Jazzy):

* A parameter declared with a type only (``Parameter.Type.DOUBLE_ARRAY``) and absent from
  the params file stays uninitialized (type NOT_SET); reading it with ``get_parameter``
  raises ``ParameterUninitializedException``. Such parameters are read here as missing.
* An empty list in a params file (``[]``) has no type and arrives as NOT_SET too, so an
  optional array given as ``[]`` means "not given".
* A value of another type than declared (``[0, 0, 1]`` for a double[], ``1`` for a double,
  a string for a number) raises ``InvalidParameterTypeException`` at declaration; it is
  turned into a ParameterError naming the parameter and the expected type.
* A run-time change to NOT_SET would undeclare the parameter; it is refused.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple, Union

import numpy as np
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from .detection import DetectionConfig
from .joint_state import JointStateConfig
from .localization import LocalizationConfig
from .pipeline import LOCALIZERS, PipelineConfig
from .robot import description_from_params, ParameterError, RobotDescription
from .robot import STANDARD_GRAVITY

_T = Parameter.Type
_TYPE_WORDS = {
    _T.BOOL: 'true or false',
    _T.INTEGER: 'an integer',
    _T.DOUBLE: 'a floating-point number (write 1.0, not 1)',
    _T.STRING: 'a string',
    _T.DOUBLE_ARRAY: 'a list of floating-point numbers (write 1.0, not 1)',
    _T.STRING_ARRAY: 'a list of strings',
}


@dataclass(frozen=True)
class Spec:
    """
    One declared parameter.

    Attributes
    ----------
    name : str
        Its params-file name.
    default : object
        Its default value, or a ``Parameter.Type`` when it has none (uninitialized until set).
    description : str
        What it means, with its unit.
    read_only : bool
        Fixed once the node runs (the robot model and what is built from it).
    at_least, at_most : float or None
        Range of a scalar, published in the descriptor (validation does the rest).

    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    at_least: Optional[float] = None
    at_most: Optional[float] = None

    @property
    def value_type(self) -> Parameter.Type:
        """Return the declared type."""
        if isinstance(self.default, Parameter.Type):
            return self.default
        return Parameter.Type.from_parameter_value(self.default)

    def descriptor(self) -> ParameterDescriptor:
        """Build the ROS parameter descriptor: description, read-only flag and range."""
        descriptor = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.at_least is not None:
            if self.value_type == _T.INTEGER:
                descriptor.integer_range = [IntegerRange(
                    from_value=int(self.at_least), to_value=int(self.at_most), step=1)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.at_least), to_value=float(self.at_most), step=0.0)]
        return descriptor


_INF = math.inf
# The pipeline's settings default to the core's own defaults.
_DETECTION, _JOINT_STATE = DetectionConfig(), JointStateConfig()
_LOCALIZATION, _PIPELINE = LocalizationConfig(), PipelineConfig()
SPECS: Tuple[Spec, ...] = (
    # The robot model (read-only: the dynamic model is built from it once).
    Spec('joint_names', _T.STRING_ARRAY, 'the n moving joints, base to tip', True),
    Spec('dh.convention', 'modified', "D-H convention: 'modified' (Craig) or 'standard'", True),
    Spec('dh.a', _T.DOUBLE_ARRAY, 'D-H link lengths a, m (n values)', True),
    Spec('dh.alpha', _T.DOUBLE_ARRAY, 'D-H link twists alpha, rad (n values)', True),
    Spec('dh.d', _T.DOUBLE_ARRAY, 'D-H link offsets d, m (n values)', True),
    Spec('dh.theta_offset', _T.DOUBLE_ARRAY,
         'D-H joint-angle offsets, rad (n values; theta_i = offset_i + q_i); default zeros',
         True),
    Spec('links.mass', _T.DOUBLE_ARRAY, 'mass of each moving link, kg (n values)', True),
    Spec('links.com', _T.DOUBLE_ARRAY,
         'centre of mass of each link in its D-H frame, m (3n values: x, y, z per link)', True),
    Spec('links.inertia', _T.DOUBLE_ARRAY,
         'inertia about each centre of mass, link-frame axes, kg m^2 (6n values: ixx, ixy, '
         'ixz, iyy, iyz, izz per link)', True),
    Spec('base.mass', _T.DOUBLE,
         'mass of the part between the sensor and joint 1, kg; default 0.0', True),
    Spec('base.com', _T.DOUBLE_ARRAY,
         'centre of mass of the base part in frame {0}, m (3 values); default zeros', True),
    Spec('gravity', [0.0, 0.0, -STANDARD_GRAVITY], 'gravity in frame {0}, m/s^2', True),
    Spec('sensor.position', [0.0, 0.0, 0.0], 'sensor frame origin in frame {0}, m', True),
    Spec('sensor.rpy', [0.0, 0.0, 0.0],
         'sensor frame orientation in frame {0}: roll, pitch, yaw about fixed x, y, z, rad',
         True),
    Spec('skeleton.tip', _T.DOUBLE_ARRAY,
         'far end of the last link in its D-H frame, m (3 values); closes the kinematic '
         'skeleton used by the localization; not given: twice the last link centre of mass',
         True),
    Spec('skeleton.radius', _T.DOUBLE_ARRAY,
         'approximate radius of the base part and of each link around its skeleton, m '
         '(n + 1 values, base first); places a contact the frames leave undetermined on the '
         'surface where the line of action enters it; not given: zeros (the point of the '
         'line nearest the skeleton)', True),
    Spec('localization.method', _LOCALIZATION.method,
         "contact-point method: 'least_squares' or 'projection' (the seed's)", True),
    # The sensor input.
    Spec('sensor.frame_id', '',
         "the sensor frame's name; empty: take the input's header.frame_id; when set, a "
         'wrench in another frame is refused (a fault)'),
    Spec('sensor.bias', _T.DOUBLE_ARRAY,
         'sensor bias subtracted from every reading, N and N m (6 values); not given: '
         'zeros. ~/tare replaces it; setting it replaces a tare. For a sensor whose '
         'unloaded offset exceeds the thresholds (a tare is refused during a collision), '
         'read ~/compensated_wrench with nothing touching the robot and set it here'),
    Spec('sensor.saturation', _T.DOUBLE_ARRAY,
         'sensor range per axis, N and N m (6 values: fx, fy, fz, mx, my, mz); a reading at '
         'or beyond it is a collision; not given: no saturation check'),
    # Detection.
    Spec('detection.force_threshold', _DETECTION.force_threshold.tolist(),
         'collision threshold on each compensated force axis, N (3 values, > 0)'),
    Spec('detection.torque_threshold', _DETECTION.torque_threshold.tolist(),
         'collision threshold on each compensated moment axis, N m (3 values, > 0)'),
    Spec('detection.debounce_time', _DETECTION.debounce_time,
         'an exceedance must last this long to start a collision, s', at_least=0.0,
         at_most=_INF),
    Spec('detection.release_time', _DETECTION.release_time,
         'every axis must stay within the release band this long to end a collision, s',
         at_least=0.0, at_most=_INF),
    Spec('detection.release_ratio', _DETECTION.release_ratio,
         'release band as a fraction of the thresholds, in (0, 1]', at_least=0.0, at_most=1.0),
    # Joint states.
    Spec('joint_state_timeout', _JOINT_STATE.timeout,
         'joint states older than this, relative to the wrench stamp, cannot be used, s',
         at_least=0.0, at_most=_INF),
    Spec('joint_state.accel_window', _JOINT_STATE.accel_window,
         'window over which the joint accelerations are fitted from the velocities, s',
         at_least=0.0, at_most=_INF),
    Spec('joint_state.lookahead', _JOINT_STATE.lookahead,
         'how far past a wrench stamp joint states are awaited for the settled check, s',
         at_least=0.0, at_most=_INF),
    Spec('joint_state.uncertainty_gain', _JOINT_STATE.uncertainty_gain,
         'factor on the recent change of the causal acceleration estimate, taken as its '
         'error bound (widens the immediate thresholds)', at_least=0.0, at_most=_INF),
    Spec('joint_state.max_jerk', _JOINT_STATE.max_jerk,
         "bound on the robot's joint jerk |d(q̈)/dt|, rad/s^3 (its controller's limit): "
         'the causal acceleration estimate lags half a window, so its error is at most '
         'max_jerk x that lag (widens the immediate thresholds)', at_least=0.0, at_most=_INF),
    Spec('fail_safe', _PIPELINE.fail_safe,
         'report a collision while the robot state is unknown (no, stale or invalid joint '
         'states)'),
    # Localization.
    Spec('localization.moment_noise', _LOCALIZATION.moment_noise,
         'floor of the moment residual per frame, N m', at_least=0.0, at_most=_INF),
    Spec('localization.max_line_uncertainty', _LOCALIZATION.max_line_uncertainty,
         'largest standard error along the line of action of a well-conditioned contact '
         'point, m', at_least=0.0, at_most=_INF),
    Spec('localization.correlation_time', _LOCALIZATION.correlation_time,
         'compensation errors stay correlated this long, s', at_least=0.0, at_most=_INF),
    Spec('localization.link_margin', _LOCALIZATION.link_margin,
         'how far from its skeleton a contact may lie and still count as on that link, m',
         at_least=0.0, at_most=_INF),
    # Node services and outputs.
    Spec('tare.samples', _PIPELINE.tare_samples, 'wrench samples averaged by ~/tare', at_least=1,
         at_most=1_000_000),
    Spec('tare.timeout', 5.0, 'a tare fails when it has not completed within this time, s',
         at_least=0.0, at_most=_INF),
    Spec('input.take_all', True,
         'take every queued input message at each executor wake-up (false: one message '
         "per wake-up, rclpy's default; slower at kHz rates, kept for benchmarks)", True),
    Spec('diagnostics.period', 1.0, 'period of the /diagnostics status, s', True,
         at_least=0.0, at_most=_INF),
    Spec('marker.scale', 0.002,
         'arrow length of ~/contact_marker per newton of contact force, m/N', at_least=0.0,
         at_most=_INF),
)
SPEC_BY_NAME: Dict[str, Spec] = {spec.name: spec for spec in SPECS}
REQUIRED = ('joint_names', 'dh.a', 'dh.alpha', 'dh.d', 'links.mass', 'links.com',
            'links.inertia')
MODEL = ('joint_names', 'dh.convention', 'dh.a', 'dh.alpha', 'dh.d', 'dh.theta_offset',
         'links.mass', 'links.com', 'links.inertia', 'base.mass', 'base.com', 'gravity',
         'sensor.position', 'sensor.rpy', 'skeleton.tip', 'skeleton.radius')


@dataclass(frozen=True)
class NodeSettings:
    """
    Settings of the node itself (not of the numerical pipeline).

    Attributes
    ----------
    tare_timeout : float
        s; a tare not complete by then fails.
    diagnostics_period : float
        s; period of the /diagnostics status.
    marker_scale : float
        m/N; arrow length of the contact marker per newton.
    take_all : bool
        Take every queued input message per executor wake-up.

    """

    tare_timeout: float
    diagnostics_period: float
    marker_scale: float
    take_all: bool = True


def declare(node: Node) -> None:
    """
    Declare every parameter on ``node`` with its descriptor.

    Raises
    ------
    ParameterError
        A params file gives a parameter a value of the wrong type or out of its range.

    """
    overrides = getattr(node, '_parameter_overrides', {})
    for name in sorted(set(overrides) - set(SPEC_BY_NAME)):
        # rclpy's own parameters (use_sim_time, qos_overrides...) are not ours to judge.
        if name != 'use_sim_time' and not name.startswith(('qos_overrides.', 'start_type')):
            node.get_logger().warning(f'unknown parameter {name!r} ignored (a typo?)')
    for spec in SPECS:
        try:
            node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except InvalidParameterTypeException:
            given = overrides.get(spec.name)
            got = '' if given is None else f', got {given.value!r} ({given.type_.name})'
            words = _TYPE_WORDS[spec.value_type]
            raise ParameterError(spec.name, f'must be {words}{got}') from None
        except InvalidParameterValueException:
            given = overrides.get(spec.name)
            got = '' if given is None else f', got {given.value!r}'
            raise ParameterError(spec.name, f'must be in [{spec.at_least}, {spec.at_most}]'
                                            f'{got}') from None


def values(node: Node) -> Dict[str, Any]:
    """Return the current value of every declared parameter; None for uninitialized ones."""
    return {spec.name: node.get_parameter_or(spec.name).value for spec in SPECS}


def read_description(node: Node) -> RobotDescription:
    """
    Read and validate the robot model parameters.

    Raises
    ------
    ParameterError
        Naming the first missing or invalid parameter.

    """
    current = values(node)
    for name in REQUIRED:
        if current[name] is None:
            raise ParameterError(name, 'is missing (or an empty list)')
    return description_from_params(
        {name: current[name] for name in MODEL if current[name] is not None})


def _source(source: Union[Node, Mapping[str, Any]]) -> Mapping[str, Any]:
    return values(source) if isinstance(source, Node) else source


def _get(current: Mapping[str, Any], name: str) -> Any:
    """Return a parameter's value, the spec's default when absent."""
    value = current.get(name)
    if value is None and not isinstance(SPEC_BY_NAME[name].default, Parameter.Type):
        value = SPEC_BY_NAME[name].default
    return value


def _number(current: Mapping[str, Any], name: str, positive: bool = False) -> float:
    """Read a finite number, >= 0 (or > 0 when ``positive``)."""
    value = _get(current, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, f'must be a number, got {value!r}')
    if not math.isfinite(value) or value < 0.0 or (positive and value == 0.0):
        raise ParameterError(name, f"must be finite and {'> 0' if positive else '>= 0'}, "
                                   f'got {value!r}')
    return float(value)


def _vector(current: Mapping[str, Any], name: str, length: int) -> np.ndarray:
    """Read a list of ``length`` finite numbers."""
    value = _get(current, name)
    if (value is None or isinstance(value, (str, bytes)) or not hasattr(value, '__len__')
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ParameterError(name, f'must be a list of {length} numbers, got {value!r}')
    array = np.array([float(v) for v in value])
    if array.shape != (length,):
        raise ParameterError(name, f'must have {length} values, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise ParameterError(name, f'must be finite, got {array.tolist()}')
    return array


def _positive_vector(current: Mapping[str, Any], name: str, length: int) -> np.ndarray:
    """Read a list of ``length`` finite numbers, each > 0."""
    array = _vector(current, name, length)
    if not np.all(array > 0.0):
        raise ParameterError(name, f'must be finite and > 0 on every axis, got {array.tolist()}')
    return array


def _string(current: Mapping[str, Any], name: str, choices: Iterable[str] = ()) -> str:
    value = _get(current, name)
    choices = tuple(choices)
    if not isinstance(value, str) or (choices and value not in choices):
        wanted = f'one of {choices}' if choices else 'a string'
        raise ParameterError(name, f'must be {wanted}, got {value!r}')
    return value


def read_pipeline_config(source: Union[Node, Mapping[str, Any]]) -> PipelineConfig:
    """
    Read and validate the pipeline's settings.

    Parameters
    ----------
    source : rclpy.node.Node or mapping
        A node with the parameters declared, or parameter name to value (absent or None:
        the default).

    Raises
    ------
    ParameterError
        Naming the first invalid parameter.

    """
    current = _source(source)
    release_ratio = _number(current, 'detection.release_ratio', positive=True)
    if release_ratio > 1.0:
        raise ParameterError('detection.release_ratio', f'must be in (0, 1], got {release_ratio}')
    detection = DetectionConfig(
        force_threshold=_positive_vector(current, 'detection.force_threshold', 3),
        torque_threshold=_positive_vector(current, 'detection.torque_threshold', 3),
        debounce_time=_number(current, 'detection.debounce_time'),
        release_time=_number(current, 'detection.release_time'),
        release_ratio=release_ratio)
    joint_state = JointStateConfig(
        timeout=_number(current, 'joint_state_timeout', positive=True),
        accel_window=_number(current, 'joint_state.accel_window', positive=True),
        lookahead=_number(current, 'joint_state.lookahead'),
        uncertainty_gain=_number(current, 'joint_state.uncertainty_gain'),
        max_jerk=_number(current, 'joint_state.max_jerk'))
    localization = LocalizationConfig(
        method=_string(current, 'localization.method', LOCALIZERS),
        moment_noise=_number(current, 'localization.moment_noise'),
        max_line_uncertainty=_number(current, 'localization.max_line_uncertainty',
                                     positive=True),
        correlation_time=_number(current, 'localization.correlation_time', positive=True),
        link_margin=_number(current, 'localization.link_margin'))
    fail_safe = _get(current, 'fail_safe')
    if not isinstance(fail_safe, bool):
        raise ParameterError('fail_safe', f'must be true or false, got {fail_safe!r}')
    saturation = current.get('sensor.saturation')
    if saturation is not None and len(saturation) == 0:
        saturation = None
    if saturation is not None:
        saturation = _positive_vector(current, 'sensor.saturation', 6)
    bias = current.get('sensor.bias')
    if bias is None or len(bias) == 0:
        bias = np.zeros(6)
    else:
        bias = _vector(current, 'sensor.bias', 6)
    samples = _get(current, 'tare.samples')
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ParameterError('tare.samples', f'must be an integer >= 1, got {samples!r}')
    return PipelineConfig(detection=detection, joint_state=joint_state,
                          localization=localization, fail_safe=fail_safe,
                          sensor_frame_id=_string(current, 'sensor.frame_id'),
                          saturation=saturation, bias=bias, tare_samples=samples)


def read_node_settings(source: Union[Node, Mapping[str, Any]]) -> NodeSettings:
    """
    Read and validate the node's own settings.

    Raises
    ------
    ParameterError
        Naming the first invalid parameter.

    """
    current = _source(source)
    return NodeSettings(tare_timeout=_number(current, 'tare.timeout', positive=True),
                        diagnostics_period=_number(current, 'diagnostics.period', positive=True),
                        marker_scale=_number(current, 'marker.scale', positive=True),
                        take_all=bool(_get(current, 'input.take_all')))


def validate_change(current: Mapping[str, Any], changed: Iterable[Parameter]
                    ) -> SetParametersResult:
    """
    Judge a run-time parameter change without applying it.

    Parameters
    ----------
    current : mapping
        The current values (:func:`values`).
    changed : iterable of rclpy.parameter.Parameter
        The requested changes (types and read-only flags are already checked by rclpy).

    Returns
    -------
    rcl_interfaces.msg.SetParametersResult
        Unsuccessful, with a reason naming the parameter, when the resulting settings
        would be invalid.

    """
    would_be = dict(current)
    for parameter in changed:
        if parameter.name not in SPEC_BY_NAME:
            continue
        if parameter.type_ == Parameter.Type.NOT_SET:
            return SetParametersResult(
                successful=False, reason=f'parameter {parameter.name!r} cannot be unset')
        would_be[parameter.name] = parameter.value
    try:
        read_pipeline_config(would_be)
        read_node_settings(would_be)
    except ParameterError as error:
        return SetParametersResult(successful=False, reason=str(error))
    return SetParametersResult(successful=True)
