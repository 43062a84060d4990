"""
The robot's predicted load on the base sensor, and its link frames, from Pinocchio.

A :class:`RobotDescription` becomes a Pinocchio model with one revolute joint per D-H row.
Pinocchio's joint frame i is the frame whose z axis is joint i's axis: D-H frame {i} in the
modified convention, D-H frame {i-1} turned by theta_i in the standard one. The universe
frame is D-H frame {0}, fixed to the base part that sits on the sensor.
"""

from typing import Tuple

import numpy as np
import pinocchio as pin

from .description import RigidBody, RobotDescription
from .geometry import rot_x, rot_z, skew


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
        One ``JointModelRZ`` per D-H row, gravity from the description. The base part is
        not in it: it never moves, so its load is a constant added by the caller.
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
        link = description.links[i]
        model.appendBodyToJoint(parent, tail.act(pin.Inertia(link.mass, link.com,
                                                             link.inertia)),
                                pin.SE3.Identity())
        joint_M_dh.append(tail)
        previous_tail = tail
    return model, tuple(joint_M_dh)


class RobotDynamics:
    """
    Predicted sensor load and link frames of one robot; owns a Pinocchio model and data.

    Not thread-safe: one instance per thread (it reuses one ``pinocchio.Data``).
    """

    def __init__(self, description: RobotDescription):
        self.description = description
        self.model, self._joint_M_dh = build_model(description)
        self.data = self.model.createData()
        self.n = description.n
        base_M_sensor = _se3(description.base_M_sensor[:3, :3],
                             description.base_M_sensor[:3, 3])
        self.sensor_M_base = base_M_sensor.inverse()
        self._sensor_R_base = self.sensor_M_base.rotation.copy()
        self._sensor_p_base_skew = skew(self.sensor_M_base.translation)
        base = description.base
        weight = base.mass * np.asarray(description.gravity, dtype=float)
        # The base part's weight loads the sensor as a constant wrench about the origin of {0}.
        self._base_load = self.sensor_M_base.act(
            pin.Force(weight, np.cross(base.com, weight))).vector.copy()
        # The links' own inertias, without a payload (in Pinocchio joint frames).
        self.link_inertias = tuple(self.model.inertias[i].copy() for i in range(1, self.n + 1))
        self.skeletons = self._skeletons()
        self.payload = description.payload
        self.set_payload(description.payload)

    def set_payload(self, payload: RigidBody):
        """
        Carry ``payload`` on the last link from the next prediction on (replaces the last).

        Parameters
        ----------
        payload : RigidBody
            Tool and workpiece in the last link's frame (its D-H frame): kg, m, kg m^2.

        """
        carried = self._joint_M_dh[-1].act(
            pin.Inertia(payload.mass, np.asarray(payload.com, dtype=float),
                        np.asarray(payload.inertia, dtype=float)))
        self.model.inertias[self.n] = self.link_inertias[-1] + carried
        self.payload = payload

    def sensor_wrench(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """
        Load the robot puts on the sensor, without external contact.

        Parameters
        ----------
        q, dq, ddq : numpy.ndarray
            (n,) joint positions (rad), velocities (rad/s), accelerations (rad/s^2).

        Returns
        -------
        numpy.ndarray
            (6,) [force (N), moment about the sensor origin (N m)] in the sensor frame.

        """
        pin.rnea(self.model, self.data, q, dq, ddq)
        # data.f[1] is what the base exerts on the moving chain, in joint 1's frame; the
        # sensor carries the opposite. liMi[1] (updated by rnea) brings it to frame {0}.
        on_chain = self.sensor_M_base.act(self.data.liMi[1].act(self.data.f[1]))
        return self._base_load - on_chain.vector

    def acceleration_map(self, q: np.ndarray) -> np.ndarray:
        """
        Sensitivity of :meth:`sensor_wrench` to the joint accelerations.

        Returns
        -------
        numpy.ndarray
            (6, n) matrix B with sensor_wrench(q, dq, ddq + e) = sensor_wrench(q, dq, ddq) + B e,
            N/(rad/s^2) and N m/(rad/s^2), sensor frame.

        """
        # (6, n); Pinocchio returns a flat (6,) for a single joint.
        centroidal = np.asarray(pin.computeCentroidalMap(self.model, self.data, q)).reshape(
            6, self.n)
        # Ag maps ddq to the rate of momentum at the centre of mass, world axes; move the
        # angular part to the origin of {0}, then to the sensor; the sensor reads minus it.
        linear = centroidal[:3]
        angular = centroidal[3:] + skew(self.data.com[0]) @ linear
        force = self._sensor_R_base @ linear
        moment = self._sensor_R_base @ angular + self._sensor_p_base_skew @ force
        return -np.vstack((force, moment))

    def sensor_M_links(self, q: np.ndarray) -> np.ndarray:
        """
        Placements of the link frames in the sensor frame.

        Returns
        -------
        numpy.ndarray
            (n + 1, 4, 4): index 0 the base (D-H frame {0}), index i Pinocchio joint frame i,
            the frame fixed to link i in which :attr:`skeletons` are given.

        """
        pin.forwardKinematics(self.model, self.data, q)
        return np.array([(self.sensor_M_base * self.data.oMi[i]).homogeneous
                         for i in range(self.n + 1)])

    def _skeletons(self) -> Tuple[np.ndarray, ...]:
        """
        Kinematic skeleton of each link (0 = base) as a polyline in its link frame, m.

        Each link runs from its joint's origin through its centre of mass to the next joint's
        origin (the last link to the description's tip); the base from the origin of {0}
        through its centre of mass to joint 1.
        """
        placements = self.model.jointPlacements
        description = self.description
        skeletons = [np.array([np.zeros(3), description.base.com, placements[1].translation])]
        for i in range(1, self.n + 1):
            com = self.link_inertias[i - 1].lever
            if i < self.n:
                end = placements[i + 1].translation
            else:
                end = self._joint_M_dh[-1].act(np.asarray(description.tip, dtype=float))
            skeletons.append(np.array([np.zeros(3), com, end]))
        return tuple(skeletons)
