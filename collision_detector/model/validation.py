"""
Reading parameter values: one set of validators, each error naming the parameter.

Every check raises :class:`ParameterError` with the parameter's params-file name, so a user
with a wrong file is told which line to fix. The robot description, the pipeline settings and
the node all read their values through these functions.
"""

import math
from typing import Any, Iterable, Mapping, Optional
import warnings

import numpy as np


class ParameterError(ValueError):
    """A parameter is missing or invalid; ``name`` is its params-file name."""

    def __init__(self, name: str, message: str):
        super().__init__(f'parameter {name!r}: {message}')
        self.name = name
        self.message = message


class PhysicsWarning(UserWarning):
    """A parameter is accepted but physically doubtful (e.g. triangle inequality)."""


def given(params: Mapping[str, Any], name: str) -> bool:
    """Whether ``name`` has a value; None and an empty list (``[]`` in YAML) mean not given."""
    value = params.get(name)
    return value is not None and not (isinstance(value, (list, tuple)) and len(value) == 0)


def read_vector(params: Mapping[str, Any], name: str, length: int, default=None,
                positive: bool = False, non_negative: bool = False) -> np.ndarray:
    """
    Read a list of ``length`` finite numbers.

    Parameters
    ----------
    params : mapping
        Parameter name to value.
    name : str
        The parameter.
    length : int
        Number of values required.
    default : sequence of float, optional
        Used when the parameter is not given; without one it is required.
    positive, non_negative : bool
        Require every value > 0 (>= 0).

    """
    value = params.get(name) if given(params, name) else default
    if value is None:
        raise ParameterError(name, 'is missing')
    if isinstance(value, (str, bytes, bool)) or not hasattr(value, '__len__'):
        raise ParameterError(name, f'must be a list of {length} numbers, got {value!r}')
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ParameterError(name, f'must be a list of numbers, got {list(value)!r}')
    array = np.array([float(v) for v in value], dtype=float)
    if array.shape != (length,):
        raise ParameterError(name, f'must have {length} values, got {array.size}')
    if not np.all(np.isfinite(array)):
        raise ParameterError(name, f'must be finite, got {array.tolist()}')
    if positive and not np.all(array > 0.0):
        raise ParameterError(name, f'must be > 0 on every axis, got {array.tolist()}')
    if non_negative and not np.all(array >= 0.0):
        raise ParameterError(name, f'must be >= 0, got {array.tolist()}')
    return array


def read_number(params: Mapping[str, Any], name: str, default: Optional[float] = None,
                positive: bool = False, non_negative: bool = False,
                at_most: Optional[float] = None) -> float:
    """Read a finite number; optionally > 0, >= 0 or <= ``at_most``."""
    value = params.get(name, default)
    if value is None:
        value = default
    if value is None:
        raise ParameterError(name, 'is missing')
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, (int, float)):
        raise ParameterError(name, f'must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(name, f'must be finite, got {value!r}')
    if positive and value <= 0.0:
        raise ParameterError(name, f'must be > 0, got {value!r}')
    if non_negative and value < 0.0:
        raise ParameterError(name, f'must be >= 0, got {value!r}')
    if at_most is not None and value > at_most:
        raise ParameterError(name, f'must be <= {at_most}, got {value!r}')
    return value


def read_string(params: Mapping[str, Any], name: str, default: Optional[str] = None,
                choices: Iterable[str] = ()) -> str:
    """Read a string, optionally one of ``choices``."""
    value = params.get(name, default)
    if value is None:
        value = default
    choices = tuple(choices)
    if not isinstance(value, str) or (choices and value not in choices):
        wanted = f'one of {choices}' if choices else 'a string'
        raise ParameterError(name, f'must be {wanted}, got {value!r}')
    return value


def read_bool(params: Mapping[str, Any], name: str, default: Optional[bool] = None) -> bool:
    """Read true or false."""
    value = params.get(name, default)
    if value is None:
        value = default
    if not isinstance(value, bool):
        raise ParameterError(name, f'must be true or false, got {value!r}')
    return value


def read_int(params: Mapping[str, Any], name: str, default: Optional[int] = None,
             at_least: int = 0) -> int:
    """Read an integer >= ``at_least``."""
    value = params.get(name, default)
    if value is None:
        value = default
    if isinstance(value, bool) or not isinstance(value, int) or value < at_least:
        raise ParameterError(name, f'must be an integer >= {at_least}, got {value!r}')
    return value


def inertia_tensor(name: str, values: np.ndarray, which: str = '',
                   semi_definite: bool = False) -> np.ndarray:
    """
    Build a validated inertia tensor from (ixx, ixy, ixz, iyy, iyz, izz), kg m^2.

    Raises :class:`ParameterError` unless the tensor is positive definite (semi-definite
    when ``semi_definite``: a point mass has none); warns with :class:`PhysicsWarning` when
    its principal moments break the triangle inequality (no rigid body has such moments,
    but a rounded CAD export may).
    """
    ixx, ixy, ixz, iyy, iyz, izz = values
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    moments = np.linalg.eigvalsh(tensor)
    scale = max(float(np.abs(moments).max()), 1e-300)
    if moments[0] < (-1e-12 * scale if semi_definite else 1e-300):
        kind = 'semi-definite' if semi_definite else 'definite'
        raise ParameterError(name, f'{which} inertia is not positive {kind} (principal '
                                   f'moments {moments.tolist()} kg m^2)'.lstrip())
    a, b, c = moments
    if a + b < c * (1.0 - 1e-9):
        warnings.warn(f'parameter {name!r}: {which} principal moments {moments.tolist()} '
                      'break the triangle inequality; no rigid body has them', PhysicsWarning,
                      stacklevel=2)
    return tensor


def load_params_file(path) -> dict:
    """
    Read a ROS 2 params file into a flat ``{'dh.a': [...], ...}`` mapping.

    Takes the parameters of the first node entry (``/**`` or a node name), so the offline
    tools (demo, benchmarks, tests) read the very file the node is started with.
    """
    import yaml

    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ParameterError(str(path), f'cannot be read: {error.strerror}') from None
    except yaml.YAMLError as error:
        raise ParameterError(str(path), 'is not valid YAML: ' + ' '.join(str(error).split())
                             ) from None
    if isinstance(document, dict):
        for entry in document.values():
            if isinstance(entry, dict) and 'ros__parameters' in entry:
                return _flatten(entry['ros__parameters'])
    raise ParameterError(str(path), 'has no ros__parameters section')


def _flatten(tree: Mapping[str, Any], prefix: str = '') -> dict:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def dump_params_file(flat: Mapping[str, Any], comment: str = '') -> str:
    """
    Write flat parameters as a ROS 2 params file (``/**: ros__parameters:``), text.

    The inverse of :func:`load_params_file`; ``comment`` (lines) goes on top as ``#`` lines.
    """
    import yaml

    tree: dict = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split('.')
        for key in parents:
            node = node.setdefault(key, {})
        if isinstance(value, np.ndarray):
            value = value.tolist()
        node[leaf] = value
    header = ''.join(f'# {line}'.rstrip() + '\n' for line in comment.splitlines())
    body = yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False,
                          default_flow_style=None, width=95)
    return header + body
