"""
The robot description: D-H table, links' inertial data, base part and sensor pose.

This module only reads and validates numbers; it knows neither ROS nor Pinocchio. Every
check raises :class:`~collision_detector.model.validation.ParameterError` naming the
parameter, so a user with a wrong file is told which line to fix. Turning the description
into a dynamic model is :mod:`collision_detector.model.dynamics`' job.
"""

from dataclasses import dataclass
from typing import Any, Mapping, Tuple

import numpy as np

from .geometry import rpy_matrix
from .validation import inertia_tensor, ParameterError, read_number, read_vector

DH_CONVENTIONS = ('modified', 'standard')
STANDARD_GRAVITY = 9.80665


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
    payload : RigidBody
        Tool and workpiece carried by the last link, in its frame (mass 0: none).

    """

    joint_names: Tuple[str, ...]
    dh: DHTable
    links: Tuple[RigidBody, ...]
    base: RigidBody
    gravity: np.ndarray
    base_M_sensor: np.ndarray
    tip: np.ndarray
    radii: np.ndarray = None
    payload: RigidBody = RigidBody(0.0, np.zeros(3), np.zeros((3, 3)))

    @property
    def n(self) -> int:
        """Return the number of moving joints."""
        return len(self.joint_names)

    @property
    def total_mass(self) -> float:
        """Mass of everything on the sensor, kg."""
        return self.base.mass + sum(link.mass for link in self.links) + self.payload.mass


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
                 a=read_vector(params, 'dh.a', n), alpha=read_vector(params, 'dh.alpha', n),
                 d=read_vector(params, 'dh.d', n),
                 theta_offset=read_vector(params, 'dh.theta_offset', n, default=[0.0] * n))

    links = read_links(params, n)

    base = RigidBody(mass=read_number(params, 'base.mass', default=0.0, non_negative=True),
                     com=read_vector(params, 'base.com', 3, default=[0.0] * 3),
                     inertia=np.zeros((3, 3)))

    gravity = read_vector(params, 'gravity', 3, default=[0.0, 0.0, -STANDARD_GRAVITY])
    base_M_sensor = np.eye(4)
    base_M_sensor[:3, :3] = rpy_matrix(read_vector(params, 'sensor.rpy', 3, default=[0.0] * 3))
    base_M_sensor[:3, 3] = read_vector(params, 'sensor.position', 3, default=[0.0] * 3)

    tip = read_vector(params, 'skeleton.tip', 3, default=2.0 * links[-1].com)
    radii = read_vector(params, 'skeleton.radius', n + 1, default=np.zeros(n + 1),
                        non_negative=True)

    return RobotDescription(joint_names=names, dh=dh, links=links, base=base, gravity=gravity,
                            base_M_sensor=base_M_sensor, tip=tip, radii=radii,
                            payload=payload_from_params(params))


def read_links(params: Mapping[str, Any], n: int) -> Tuple[RigidBody, ...]:
    """
    Validate ``links.mass``, ``links.com`` and ``links.inertia`` of n links (all required).

    Returns
    -------
    tuple of RigidBody
        Each link in its own frame: kg (> 0), m, kg m^2 about the centre of mass.

    """
    masses = read_vector(params, 'links.mass', n)
    for i, mass in enumerate(masses):
        if mass <= 0.0:
            raise ParameterError('links.mass', f'link {i + 1} mass must be > 0 kg, got {mass}')
    coms = read_vector(params, 'links.com', 3 * n).reshape(n, 3)
    inertias = read_vector(params, 'links.inertia', 6 * n).reshape(n, 6)
    return tuple(
        RigidBody(mass=float(masses[i]), com=coms[i],
                  inertia=inertia_tensor('links.inertia', inertias[i], f'link {i + 1}'))
        for i in range(n))


def payload_from_params(params: Mapping[str, Any]) -> RigidBody:
    """
    Validate ``payload.mass``, ``payload.com`` and ``payload.inertia`` (defaults: none).

    Returns
    -------
    RigidBody
        The payload in the last link's frame: kg, m, kg m^2 about its centre of mass.

    Raises
    ------
    ParameterError
        A negative or non-finite mass, a non-finite centre of mass, an inertia that is not
        positive semi-definite.

    """
    mass = read_number(params, 'payload.mass', default=0.0, non_negative=True)
    com = read_vector(params, 'payload.com', 3, default=np.zeros(3))
    inertia = inertia_tensor('payload.inertia',
                             read_vector(params, 'payload.inertia', 6, default=np.zeros(6)),
                             semi_definite=True)
    return RigidBody(mass=mass, com=com, inertia=inertia)
