"""
The node's ROS parameters: declaration with descriptors, reading, and run-time validation.

Names, defaults and meanings are :mod:`collision_detector.config`'s; this module turns them
into ``declare_parameter`` calls with a ``ParameterDescriptor`` (description, read-only flag,
range) and judges a run-time change before rclpy accepts it.

rclpy behaviour this module relies on (Jazzy):

* A parameter declared with a type only (``Parameter.Type.DOUBLE_ARRAY``) and absent from
  the params file stays uninitialized (type NOT_SET); it is read here as not given.
* An empty list in a params file (``[]``) has no type and arrives as NOT_SET too, so an
  optional array given as ``[]`` means "not given".
* A value of another type than declared (``[0, 0, 1]`` for a double[], ``1`` for a double,
  a string for a number) raises ``InvalidParameterTypeException`` at declaration; it is
  turned into a ParameterError naming the parameter and the expected type.
* A run-time change to NOT_SET would undeclare the parameter; it is refused.
"""

from dataclasses import dataclass
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple

from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from . import rclpy_private
from .. import config
from ..model.robot import RobotModel
from ..model.validation import ParameterError, read_number

_T = Parameter.Type
_TYPES = {
    config.BOOL: (_T.BOOL, 'true or false'),
    config.INTEGER: (_T.INTEGER, 'an integer'),
    config.DOUBLE: (_T.DOUBLE, 'a floating-point number (write 1.0, not 1)'),
    config.STRING: (_T.STRING, 'a string'),
    config.DOUBLE_ARRAY: (_T.DOUBLE_ARRAY, 'a list of floating-point numbers (write 1.0, not 1)'),
    config.STRING_ARRAY: (_T.STRING_ARRAY, 'a list of strings'),
}
# Parameters rclpy itself declares or reads; not ours to judge.
_RCLPY_OWN = ('use_sim_time', 'qos_overrides.', 'start_type_description_service')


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

    """

    tare_timeout: float
    diagnostics_period: float


def descriptor(spec: config.Spec) -> ParameterDescriptor:
    """Build the ROS parameter descriptor of a spec: description, read-only flag and range."""
    result = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.at_least is not None:
        if spec.value_type == config.INTEGER:
            result.integer_range = [IntegerRange(
                from_value=int(spec.at_least), to_value=int(spec.at_most), step=1)]
        else:
            result.floating_point_range = [FloatingPointRange(
                from_value=float(spec.at_least), to_value=float(spec.at_most), step=0.0)]
    return result


def declare(node: Node) -> None:
    """
    Declare every parameter on ``node`` with its descriptor.

    Raises
    ------
    ParameterError
        A params file gives a parameter a value of the wrong type or out of its range.

    """
    overrides = rclpy_private.parameter_overrides(node)
    for name in sorted(set(overrides) - set(config.SPEC_BY_NAME)):
        if not name.startswith(_RCLPY_OWN):
            node.get_logger().warning(f'unknown parameter {name!r} ignored (a typo?)')
    for spec in config.SPECS:
        value_type, words = _TYPES[spec.value_type]
        default = value_type if spec.default is None else spec.default
        try:
            node.declare_parameter(spec.name, default, descriptor(spec))
        except InvalidParameterTypeException:
            given = overrides.get(spec.name)
            got = '' if given is None else f', got {given.value!r} ({given.type_.name})'
            raise ParameterError(spec.name, f'must be {words}{got}') from None
        except InvalidParameterValueException:
            given = overrides.get(spec.name)
            got = '' if given is None else f', got {given.value!r}'
            raise ParameterError(spec.name, f'must be in [{spec.at_least}, {spec.at_most}]'
                                            f'{got}') from None


def values(node: Node) -> Dict[str, Any]:
    """Return the current value of every declared parameter; None for uninitialized ones."""
    return {spec.name: node.get_parameter_or(spec.name).value for spec in config.SPECS}


def read_node_settings(current: Mapping[str, Any]) -> NodeSettings:
    """
    Read and validate the node's own settings.

    Raises
    ------
    ParameterError
        Naming the first invalid parameter.

    """
    current = config.with_defaults(current)
    return NodeSettings(
        tare_timeout=read_number(current, 'tare.timeout', positive=True),
        diagnostics_period=read_number(current, 'diagnostics.period', positive=True))


def describe_changes(old: Mapping[str, Any], new: Mapping[str, Any], names: Iterable[str]
                     ) -> Tuple[str, str]:
    """
    Describe applied parameter changes as ``name: old -> new``.

    Returns
    -------
    (str, str)
        The changes of :data:`~collision_detector.config.SAFETY` settings (to be logged at
        WARN: they decide what counts as a collision), and of the others; empty if none.

    """
    safety, others = [], []
    for name in sorted(names):
        if name in config.SPEC_BY_NAME:
            line = f'{name}: {_shown(old.get(name))} -> {_shown(new.get(name))}'
            (safety if name in config.SAFETY else others).append(line)
    return ', '.join(safety), ', '.join(others)


def _shown(value) -> str:
    if value is None:
        return 'not set'
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return '[' + ', '.join(str(v) for v in list(value)) + ']'
    return repr(value) if isinstance(value, str) else str(value)


def validate_change(current: Mapping[str, Any], changed: Iterable[Parameter],
                    robot: Optional[RobotModel] = None) -> SetParametersResult:
    """
    Judge a run-time parameter change without applying it.

    Parameters
    ----------
    current : mapping
        The current values (:func:`values`).
    changed : iterable of rclpy.parameter.Parameter
        The requested changes (types and read-only flags are already checked by rclpy).
    robot : RobotModel, optional
        The running model, against which a payload change is judged (its frame).

    Returns
    -------
    rcl_interfaces.msg.SetParametersResult
        Unsuccessful, with a reason naming the parameter, when the resulting settings
        would be invalid.

    """
    would_be = dict(current)
    for parameter in changed:
        if parameter.name not in config.SPEC_BY_NAME:
            continue
        if parameter.type_ == Parameter.Type.NOT_SET:
            return SetParametersResult(
                successful=False, reason=f'parameter {parameter.name!r} cannot be unset')
        would_be[parameter.name] = parameter.value
    try:
        config.read_pipeline_config(would_be)
        config.read_payload(would_be, robot)
        read_node_settings(would_be)
    except ParameterError as error:
        return SetParametersResult(successful=False, reason=str(error))
    return SetParametersResult(successful=True)
