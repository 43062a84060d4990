"""
The robot model from a D-H table (:class:`~.description.RobotDescription`).

One revolute joint per D-H row. Pinocchio's joint frame i is the frame whose z axis is
joint i's axis: D-H frame {i} in the modified convention, D-H frame {i-1} turned by theta_i
in the standard one. The universe frame is D-H frame {0}, fixed to the base part that sits
on the sensor.
"""

from typing import Tuple

import numpy as np
import pinocchio as pin

from .description import RobotDescription
from .geometry import rot_x, rot_z
from .robot import RobotModel, with_link_inertias


def _se3(rotation: np.ndarray, translation) -> pin.SE3:
    return pin.SE3(np.asarray(rotation, dtype=float), np.asarray(translation, dtype=float))


def _dh_tail(a: float, alpha: float, d: float) -> pin.SE3:
    """Tz(d) Tx(a) Rx(alpha): the part of a standard D-H transform after the joint."""
    return _se3(np.eye(3), [0.0, 0.0, d]) * _se3(np.eye(3), [a, 0.0, 0.0]) \
        * _se3(rot_x(alpha), np.zeros(3))


def build_model(description: RobotDescription) -> Tuple[pin.Model, Tuple[pin.SE3, ...]]:
    """
    Build the Pinocchio model of the moving links.

    Returns
    -------
    model : pinocchio.Model
        One ``JointModelRZ`` per D-H row, gravity from the description, the links'
        inertias (no payload). The base part is not in it: it never moves, so its load is
        a constant added by the dynamics.
    joint_M_dh : tuple of pinocchio.SE3
        For each link, the placement of its D-H frame {i} in Pinocchio joint frame i
        (identity in the modified convention).

    """
    dh = description.dh
    model = pin.Model()
    model.gravity = pin.Motion(np.asarray(description.gravity, dtype=float), np.zeros(3))
    parent = 0
    previous_tail = pin.SE3.Identity()
    joint_M_dh = []
    for i in range(dh.n):
        offset = rot_z(dh.theta_offset[i])
        if dh.convention == 'modified':
            # Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(offset) Tz(d_i); Rz(q_i) commutes with Tz(d_i).
            placement = _se3(rot_x(dh.alpha[i]), np.zeros(3)) \
                * _se3(np.eye(3), [dh.a[i], 0.0, 0.0]) * _se3(offset, [0.0, 0.0, dh.d[i]])
            tail = pin.SE3.Identity()
        else:
            placement = previous_tail * _se3(offset, np.zeros(3))
            tail = _dh_tail(dh.a[i], dh.alpha[i], dh.d[i])
        parent = model.addJoint(parent, pin.JointModelRZ(), placement,
                                description.joint_names[i])
        joint_M_dh.append(tail)
        previous_tail = tail
    joints = tuple(range(1, dh.n + 1))
    return with_link_inertias(model, joints, joint_M_dh, description.links), tuple(joint_M_dh)


def robot_model(description: RobotDescription) -> RobotModel:
    """
    Build the :class:`RobotModel` of a D-H description.

    Each link's skeleton runs from its joint's origin through its centre of mass to the next
    joint's origin (the last link to the description's tip); the base's from the origin of
    {0} through its centre of mass to joint 1.
    """
    model, joint_M_dh = build_model(description)
    n = description.n
    placements = model.jointPlacements
    skeletons = [np.array([np.zeros(3), description.base.com, placements[1].translation])]
    for i in range(1, n + 1):
        end = placements[i + 1].translation if i < n else joint_M_dh[-1].act(
            np.asarray(description.tip, dtype=float))
        skeletons.append(np.array([np.zeros(3), model.inertias[i].lever, end]))
    return RobotModel(
        joint_names=description.joint_names, model=model, link_joints=tuple(range(1, n + 1)),
        joint_M_links=joint_M_dh, selection=np.eye(n), offset=np.zeros(n),
        base=description.base, gravity=np.asarray(description.gravity, dtype=float),
        base_M_sensor=np.asarray(description.base_M_sensor, dtype=float),
        skeletons=tuple(skeletons),
        radii=np.zeros(n + 1) if description.radii is None else np.asarray(
            description.radii, dtype=float),
        payload=description.payload)
