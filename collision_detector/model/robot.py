"""
The robot model both sources end in: what the dynamics and the localizer are built from.

A D-H table (:mod:`.dh`) and a URDF (:mod:`.urdf`) each become one :class:`RobotModel`; the
dynamics (:mod:`.dynamics`), the prediction and the localization only ever see this object,
so they cannot tell which source built it.

The Pinocchio model holds the moving chain below the sensor: its universe frame is the base
frame (D-H frame {0}, or the URDF's sensor link), fixed to the sensor. Its joints are the n
joints the detector follows, plus, with a URDF, joints it does not follow (held at zero) and
mimic joints (driven by their leader): the model's configuration is an affine function of
the followed joints' q, and its velocity and acceleration the same linear function of q̇ and
q̈ (:attr:`RobotModel.selection`).
"""

from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence, Tuple

import numpy as np
import pinocchio as pin

from .description import RigidBody


def rigid_inertia(body: RigidBody) -> pin.Inertia:
    """Return a body's Pinocchio inertia (mass, centre of mass, inertia about it)."""
    return pin.Inertia(float(body.mass), np.asarray(body.com, dtype=float),
                       np.asarray(body.inertia, dtype=float))


def rigid_body(inertia: pin.Inertia) -> RigidBody:
    """Return a Pinocchio inertia as a :class:`RigidBody` (kg, m, kg m^2 about the com)."""
    return RigidBody(mass=float(inertia.mass), com=np.array(inertia.lever),
                     inertia=np.array(inertia.inertia))


def expressed_in(body: RigidBody, a_M_b: pin.SE3) -> RigidBody:
    """Return a body given in frame b expressed in frame a (a_M_b: pose of b in a)."""
    return rigid_body(a_M_b.act(rigid_inertia(body)))


@dataclass(frozen=True)
class RobotModel:
    """
    The robot as the detector sees it, whatever it was built from.

    Attributes
    ----------
    joint_names : tuple of str
        The n joints the detector follows (link i moves with joint i).
    model : pinocchio.Model
        The moving chain, base frame as universe, links' inertias without a payload. Not to
        be modified (:class:`~.dynamics.RobotDynamics` works on a copy).
    link_joints : tuple of int
        Pinocchio joint index of each followed joint i.
    joint_M_links : tuple of pinocchio.SE3
        For each followed link, the placement in Pinocchio joint frame i of the frame in
        which its ``links.*`` values (and the payload of the last link) are given: D-H
        frame {i}, or the URDF joint's child link (identity).
    selection : numpy.ndarray
        (nv, n) the model's joint velocities from the followed ones: v = selection q̇ (a
        followed joint: 1; a mimic joint: its multiplier in its leader's column; a held one:
        zeros); the model's q is selection q + offset, its acceleration selection q̈.
    offset : numpy.ndarray
        (nq,) configuration offset (mimic joints' offsets), rad or m.
    base : RigidBody
        The part between the sensor and the first moving joint, in the base frame; it never
        moves, so its weight is a constant load.
    gravity : numpy.ndarray
        (3,) gravity in the base frame, m/s^2.
    base_M_sensor : numpy.ndarray
        (4, 4) pose of the sensor frame in the base frame.
    skeletons : tuple of numpy.ndarray
        Per link (0 the base part, i link i), a polyline (k, 3) through it in its frame
        (the base frame; Pinocchio joint frame i), m: what the localizer places contacts on.
    radii : numpy.ndarray
        (n + 1,) approximate radius of each link around its skeleton, m (0: unknown).
    payload : RigidBody
        Tool and workpiece carried by the last followed link, in its ``links.*`` frame.
    payload_frames : mapping of str to pinocchio.SE3
        Frames a payload may be given in (fixed to the last link), as their placement in
        that link's ``links.*`` frame; ``''`` is that frame itself.

    """

    joint_names: Tuple[str, ...]
    model: pin.Model
    link_joints: Tuple[int, ...]
    joint_M_links: Tuple[pin.SE3, ...]
    selection: np.ndarray
    offset: np.ndarray
    base: RigidBody
    gravity: np.ndarray
    base_M_sensor: np.ndarray
    skeletons: Tuple[np.ndarray, ...]
    radii: np.ndarray
    payload: RigidBody = RigidBody(0.0, np.zeros(3), np.zeros((3, 3)))
    payload_frames: Mapping[str, pin.SE3] = field(
        default_factory=lambda: {'': pin.SE3.Identity()})

    @property
    def n(self) -> int:
        """Return the number of followed joints."""
        return len(self.joint_names)

    @property
    def total_mass(self) -> float:
        """Mass of everything on the sensor, kg."""
        return self.base.mass + sum(self.model.inertias[i].mass
                                    for i in range(1, self.model.njoints)) + self.payload.mass

    @property
    def links(self) -> Tuple[RigidBody, ...]:
        """Return the followed links' inertial data, each in its ``links.*`` frame."""
        return tuple(expressed_in(rigid_body(self.model.inertias[j]), placement.inverse())
                     for j, placement in zip(self.link_joints, self.joint_M_links))

    def with_payload(self, payload: RigidBody) -> 'RobotModel':
        """Return this model carrying ``payload`` (last link's ``links.*`` frame)."""
        return replace(self, payload=payload)


def with_link_inertias(model: pin.Model, link_joints: Sequence[int],
                       joint_M_links: Sequence[pin.SE3], links: Sequence[RigidBody]
                       ) -> pin.Model:
    """
    Return a copy of ``model`` whose followed links have the given inertial data.

    Both sources put ``links.mass``, ``links.com`` and ``links.inertia`` into the model this
    way: each body, given in its link's ``links.*`` frame, replaces everything that moves
    rigidly with joint i.
    """
    model = pin.Model(model)
    for joint, placement, link in zip(link_joints, joint_M_links, links):
        model.inertias[joint] = placement.act(rigid_inertia(link))
    return model
