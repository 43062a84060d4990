"""
The robot description: D-H table, links' inertial data, base part and sensor pose.

This module only reads and validates numbers; it knows neither ROS nor Pinocchio. Every
check raises :class:`ParameterError` naming the parameter (with its params-file name), so a
user with a wrong file is told which line to fix. Turning the description into a dynamic
model is :mod:`collision_detector.dynamics`' job, so another model source (a URDF) can feed
the same description later.
"""

from dataclasses import dataclass
import math
from typing import Any, Mapping, Tuple
import warnings

import numpy as np

DH_CONVENTIONS = ('modified', 'standard')
STANDARD_GRAVITY = 9.80665


class ParameterError(ValueError):
    """A parameter is missing or invalid; ``name`` is its params-file name."""

    def __init__(self, name: str, message: str):
        super().__init__(f'parameter {name!r}: {message}')
        self.name = name


class PhysicsWarning(UserWarning):
    """A parameter is accepted but physically doubtful (e.g. triangle inequality)."""


@dataclass(frozen=True)
class DHTable:
    """
    Denavit-Hartenberg table of n revolute joints.

    Attributes
    ----------
    convention : str
        ``'modified'`` (Craig: Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i); row i holds
        a_{i-1}, alpha_{i-1}, d_i, theta_i) or ``'standard'`` (Rz(theta_i) Tz(d_i) Tx(a_i)
        Rx(alpha_i)).
    a, d : numpy.ndarray
        (n,) link lengths and offsets, m.
    alpha, theta_offset : numpy.ndarray
        (n,) twists and joint-angle offsets, rad; theta_i = theta_offset[i] + q_i.

    """

    convention: str
    a: np.ndarray
    alpha: np.ndarray
    d: np.ndarray
    theta_offset: np.ndarray

    @property
    def n(self) -> int:
        """Return the number of joints."""
        return len(self.a)


@dataclass(frozen=True)
class RigidBody:
    """
    Inertial data of one rigid body.

    Attributes
    ----------
    mass : float
        kg.
    com : numpy.ndarray
        (3,) centre of mass in the body's frame, m.
    inertia : numpy.ndarray
        (3, 3) inertia tensor about the centre of mass, body-frame axes, kg m^2.

    """

    mass: float
    com: np.ndarray
    inertia: np.ndarray


@dataclass(frozen=True)
class RobotDescription:
    """
    Everything the dynamics need to predict the robot's load on the base sensor.

    Attributes
    ----------
    joint_names : tuple of str
        The n moving joints, base to tip.
    dh : DHTable
        Kinematics.
    links : tuple of RigidBody
        The n moving links, each in its D-H frame {i}.
    base : RigidBody
        The part between the sensor and joint 1, in frame {0} (it never moves).
    gravity : numpy.ndarray
        (3,) gravity in frame {0}, m/s^2.
    base_M_sensor : numpy.ndarray
        (4, 4) pose of the sensor frame in frame {0}.
    tip : numpy.ndarray
        (3,) far end of the last link in its D-H frame, m: closes the kinematic skeleton
        (the D-H table does not say how long the last link is).
    radii : numpy.ndarray
        (n + 1,) approximate radius of the base part and of each link around its skeleton,
        m (0: unknown). Places a poorly conditioned contact on the surface.

    """

    joint_names: Tuple[str, ...]
    dh: DHTable
    links: Tuple[RigidBody, ...]
    base: RigidBody
    gravity: np.ndarray
    base_M_sensor: np.ndarray
    tip: np.ndarray
    radii: np.ndarray = None

    @property
    def n(self) -> int:
        """Return the number of moving joints."""
        return len(self.joint_names)

    @property
    def total_mass(self) -> float:
        """Mass of everything on the sensor, kg."""
        return self.base.mass + sum(link.mass for link in self.links)


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation of roll, pitch, yaw (rad) about fixed x, y, z: Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _array(params: Mapping[str, Any], name: str, length: int, default=None) -> np.ndarray:
    """Read a finite float array of the given length from ``params``."""
    value = params.get(name, default)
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
    return array


def load_params_file(path) -> dict:
    """
    Read a ROS 2 params file into a flat ``{'dh.a': [...], ...}`` mapping.

    Takes the parameters of the first node entry (``/**`` or a node name), so the offline
    tools (demo, benchmarks, tests) read the very file the node is started with.
    """
    import yaml

    with open(path, encoding='utf-8') as stream:
        document = yaml.safe_load(stream)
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


def _scalar(params: Mapping[str, Any], name: str, default=None) -> float:
    """Read a finite float scalar from ``params``."""
    value = params.get(name, default)
    if value is None:
        raise ParameterError(name, 'is missing')
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, (int, float)):
        raise ParameterError(name, f'must be a number, got {value!r}')
    if not math.isfinite(float(value)):
        raise ParameterError(name, f'must be finite, got {value!r}')
    return float(value)


def inertia_tensor(name: str, values: np.ndarray, which: str = '') -> np.ndarray:
    """
    Build a validated inertia tensor from (ixx, ixy, ixz, iyy, iyz, izz), kg m^2.

    Raises :class:`ParameterError` unless the tensor is positive definite; warns with
    :class:`PhysicsWarning` when its principal moments break the triangle inequality
    (no rigid body has such moments, but a rounded CAD export may).
    """
    ixx, ixy, ixz, iyy, iyz, izz = values
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    moments = np.linalg.eigvalsh(tensor)
    if moments[0] <= 0.0:
        raise ParameterError(name, f'{which} inertia is not positive definite (principal '
                                   f'moments {moments.tolist()} kg m^2)')
    a, b, c = moments
    if a + b < c * (1.0 - 1e-9):
        warnings.warn(f'parameter {name!r}: {which} principal moments {moments.tolist()} '
                      'break the triangle inequality; no rigid body has them', PhysicsWarning,
                      stacklevel=2)
    return tensor


def description_from_params(params: Mapping[str, Any]) -> RobotDescription:
    """
    Validate the contract's model parameters and build the robot description.

    Parameters
    ----------
    params : mapping
        Parameter name (as in a params file, e.g. ``'dh.a'``) to value. Missing optional
        ones take the contract's defaults.

    Returns
    -------
    RobotDescription
        The validated description.

    Raises
    ------
    ParameterError
        Naming the first offending parameter.

    """
    names = params.get('joint_names')
    if (names is None or isinstance(names, (str, bytes)) or not hasattr(names, '__len__')
            or len(names) == 0 or not all(isinstance(x, str) and x for x in names)):
        raise ParameterError('joint_names', f'must be a non-empty list of names, got {names!r}')
    names = tuple(names)
    if len(set(names)) != len(names):
        raise ParameterError('joint_names', f'has duplicates: {list(names)}')
    n = len(names)

    convention = params.get('dh.convention', 'modified')
    if convention not in DH_CONVENTIONS:
        raise ParameterError('dh.convention', f'must be one of {DH_CONVENTIONS}, '
                                              f'got {convention!r}')
    dh = DHTable(convention=convention,
                 a=_array(params, 'dh.a', n), alpha=_array(params, 'dh.alpha', n),
                 d=_array(params, 'dh.d', n),
                 theta_offset=_array(params, 'dh.theta_offset', n, default=[0.0] * n))

    masses = _array(params, 'links.mass', n)
    for i, mass in enumerate(masses):
        if mass <= 0.0:
            raise ParameterError('links.mass', f'link {i + 1} mass must be > 0 kg, got {mass}')
    coms = _array(params, 'links.com', 3 * n).reshape(n, 3)
    inertias = _array(params, 'links.inertia', 6 * n).reshape(n, 6)
    links = tuple(
        RigidBody(mass=float(masses[i]), com=coms[i],
                  inertia=inertia_tensor('links.inertia', inertias[i], f'link {i + 1}'))
        for i in range(n))

    base_mass = _scalar(params, 'base.mass', default=0.0)
    if base_mass < 0.0:
        raise ParameterError('base.mass', f'must be >= 0 kg, got {base_mass}')
    base = RigidBody(mass=base_mass, com=_array(params, 'base.com', 3, default=[0.0] * 3),
                     inertia=np.zeros((3, 3)))

    gravity = _array(params, 'gravity', 3, default=[0.0, 0.0, -STANDARD_GRAVITY])
    base_M_sensor = np.eye(4)
    base_M_sensor[:3, :3] = rpy_matrix(_array(params, 'sensor.rpy', 3, default=[0.0] * 3))
    base_M_sensor[:3, 3] = _array(params, 'sensor.position', 3, default=[0.0] * 3)

    tip = params.get('skeleton.tip')
    if tip is None or (isinstance(tip, (list, tuple)) and len(tip) == 0):
        tip = 2.0 * coms[-1]
    else:
        tip = _array(params, 'skeleton.tip', 3)
    radii = params.get('skeleton.radius')
    if radii is None or (isinstance(radii, (list, tuple)) and len(radii) == 0):
        radii = np.zeros(n + 1)
    else:
        radii = _array(params, 'skeleton.radius', n + 1)
        if np.any(radii < 0.0):
            raise ParameterError('skeleton.radius', f'must be >= 0 m, got {radii.tolist()}')

    return RobotDescription(joint_names=names, dh=dh, links=links, base=base, gravity=gravity,
                            base_M_sensor=base_M_sensor, tip=tip, radii=radii)
