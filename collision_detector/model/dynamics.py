"""
The robot's predicted load on the base sensor, and its link frames, from Pinocchio.

The dynamics work on a :class:`~.robot.RobotModel`, whichever source built it (a D-H table,
:mod:`.dh`, or a URDF, :mod:`.urdf`). Their inputs are the followed joints' q, q̇, q̈; the
model's own configuration (joints held at zero, mimic joints following their leader) is
assembled from them (:meth:`RobotDynamics.configuration`).
"""

from typing import Tuple, Union

import numpy as np
import pinocchio as pin

from . import dh
from .description import RigidBody, RobotDescription
from .geometry import skew
from .robot import rigid_inertia, RobotModel


class RobotDynamics:
    """
    Predicted sensor load and link frames of one robot; owns a Pinocchio model and data.

    Not thread-safe: one instance per thread (it reuses one ``pinocchio.Data``).

    Parameters
    ----------
    robot : RobotModel or RobotDescription
        The robot; a D-H description is turned into its model by :func:`.dh.robot_model`.

    Attributes
    ----------
    description : RobotModel
        The robot (joint names, skeletons, radii, base part, payload).
    model : pinocchio.Model
        This instance's copy of the moving chain, carrying the current payload.
    link_inertias : tuple of pinocchio.Inertia
        The followed links' own inertias, without a payload, in Pinocchio joint frames.

    """

    def __init__(self, robot: Union[RobotModel, RobotDescription]):
        if isinstance(robot, RobotDescription):
            robot = dh.robot_model(robot)
        self.description = robot
        self.model = pin.Model(robot.model)
        self.data = self.model.createData()
        self._nv = self.model.nv
        # The data's members the per-joint-state calls read, looked up once: each lookup
        # makes a new wrapper (a numpy view, or a proxy of a std::vector, of the same
        # memory, which the algorithms overwrite in place).
        data = self.data
        self._centroidal, self._variation, self._com = data.Ag, data.dAg, data.com
        self._liMi, self._forces = data.liMi, data.f
        self.n = robot.n
        self.link_joints = robot.link_joints
        self._last = robot.link_joints[-1]
        self._selection = np.asarray(robot.selection, dtype=float)
        self._offset = np.asarray(robot.offset, dtype=float)
        # Every D-H model and most URDF ones: the model's joints are the followed ones.
        self._direct = (self.model.nv == self.n and self.model.nq == self.n
                        and np.array_equal(self._selection, np.eye(self.n))
                        and not self._offset.any())
        self._roots = tuple(j for j in range(1, self.model.njoints) if self.model.parents[j] == 0)
        base_M_sensor = pin.SE3(np.asarray(robot.base_M_sensor[:3, :3], dtype=float),
                                np.asarray(robot.base_M_sensor[:3, 3], dtype=float))
        self.sensor_M_base = base_M_sensor.inverse()
        self._sensor_R_base = self.sensor_M_base.rotation.copy()
        self._sensor_p_base_skew = skew(self.sensor_M_base.translation)
        base = robot.base
        weight = base.mass * np.asarray(robot.gravity, dtype=float)
        # The base part's weight loads the sensor as a constant wrench about the base origin.
        self._base_load = self.sensor_M_base.act(
            pin.Force(weight, np.cross(base.com, weight))).vector.copy()
        self.link_inertias = tuple(self.model.inertias[j].copy() for j in self.link_joints)
        self.skeletons = robot.skeletons
        # For load_terms: the frame at the centre of mass with the base's axes.
        self._base_M_com = pin.SE3.Identity()
        # For sensor_M_links: the chain's kinematics with the sensor as the world frame (its
        # root joints placed from the sensor), so oMi is already sensor_M_i.
        self._kinematics = pin.Model(robot.model)
        for root in self._roots:
            self._kinematics.jointPlacements[root] = (
                self.sensor_M_base * self._kinematics.jointPlacements[root])
        self._kinematics_data = self._kinematics.createData()
        self._sensor_M_base_matrix = self.sensor_M_base.homogeneous
        self.set_payload(robot.payload)

    def set_payload(self, payload: RigidBody):
        """
        Carry ``payload`` on the last link from the next prediction on (replaces the last).

        Parameters
        ----------
        payload : RigidBody
            Tool and workpiece in the last link's ``links.*`` frame (its D-H frame, or the
            URDF joint's child link): kg, m, kg m^2.

        """
        carried = self.description.joint_M_links[-1].act(rigid_inertia(payload))
        self.model.inertias[self._last] = self.link_inertias[-1] + carried
        self.payload = payload
        self.payload_parameters = np.array(carried.toDynamicParameters())
        # The chain's weight, world axes: the rate of momentum the base supports at rest.
        self._weight = np.concatenate((pin.computeTotalMass(self.model)
                                       * self.model.gravity.linear, np.zeros(3)))

    def payload_parameters_of(self, payload: RigidBody) -> np.ndarray:
        """
        Dynamic parameters of a payload, the vector :meth:`sensor_wrench_and_payload_map` maps.

        Returns
        -------
        numpy.ndarray
            (10,) [m, m c, inertia about the joint origin] in the last link's Pinocchio
            joint frame (Pinocchio's order: xx, xy, yy, xz, yz, zz), kg, kg m, kg m^2.

        """
        carried = self.description.joint_M_links[-1].act(rigid_inertia(payload))
        return np.array(carried.toDynamicParameters())

    def configuration(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
                      ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Assemble the model's q, v and a from the followed joints' q, q̇, q̈ (n each).

        Joints not followed are held at zero; a mimic joint is multiplier q_leader + offset,
        and its velocity and acceleration the multiplier times its leader's.
        """
        if self._direct:
            return q, dq, ddq
        selection = self._selection
        return selection @ q + self._offset, selection @ dq, selection @ ddq

    def sensor_wrench(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """
        Load the robot puts on the sensor, without external contact.

        Parameters
        ----------
        q, dq, ddq : numpy.ndarray
            (n,) joint positions (rad or m), velocities (per s), accelerations (per s^2).

        Returns
        -------
        numpy.ndarray
            (6,) [force (N), moment about the sensor origin (N m)] in the sensor frame.

        """
        if not self._direct:
            q, dq, ddq = self.configuration(q, dq, ddq)
        pin.rnea(self.model, self.data, q, dq, ddq)
        # data.f[j] is what joint j's parent exerts on its subtree, in joint j's frame; the
        # sensor carries the opposite of the sum over the base's children. liMi (updated by
        # rnea) brings each to the base frame.
        liMi, forces = self._liMi, self._forces
        first = self._roots[0]
        on_chain = liMi[first].act(forces[first])
        for child in self._roots[1:]:
            on_chain += liMi[child].act(forces[child])
        return self._base_load - self.sensor_M_base.act(on_chain).vector

    def load_terms(self, q: np.ndarray, dq: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Split the load at one (q, q̇) into its q̈-free part and its sensitivity to q̈.

        The load is affine in q̈: ``sensor_wrench(q, dq, ddq) = bias + accel @ ddq`` for
        every ddq, so one evaluation per joint state serves any q̈ estimate at that state,
        and ``accel`` is :meth:`acceleration_map`. Both come from one Pinocchio call: the
        base exerts on the chain the rate of its momentum less its weight, dh/dt - m g =
        Ag q̈ + dAg q̇ - m g at the centre of mass (world axes); the sensor reads the
        opposite, moved to its origin and axes.

        Parameters
        ----------
        q, dq : numpy.ndarray
            (n,) joint positions (rad or m), velocities (per s).

        Returns
        -------
        bias : numpy.ndarray
            (6,) :meth:`sensor_wrench` at q̈ = 0, N and N m, sensor frame.
        accel : numpy.ndarray
            (6, n) N (N m) per rad/s^2 (per m/s^2 for a prismatic joint).

        """
        if not self._direct:
            q, dq = self._selection @ q + self._offset, self._selection @ dq
        pin.computeCentroidalMapTimeVariation(self.model, self.data, q, dq)
        centroidal, variation = self._centroidal, self._variation
        if self._nv == 1:  # Pinocchio returns a flat (6,) for a single joint
            centroidal, variation = centroidal.reshape(6, 1), variation.reshape(6, 1)
        # A wrench at the centre of mass (base axes) about the sensor origin: rotated, its
        # moment gains p x force, p the centre of mass in the sensor frame (the dual action
        # matrix [[R, 0], [[p]x R, R]] of sensor_M_com); the sensor reads minus it.
        com_frame = self._base_M_com
        com_frame.translation = self._com[0]
        transform = (self.sensor_M_base * com_frame).toDualActionMatrix()
        np.negative(transform, out=transform)
        # np.dot: the BLAS products @ makes, with less dispatch for these small ones.
        accel = np.dot(transform, centroidal)
        if not self._direct:
            accel = accel @ self._selection
        return self._base_load + np.dot(transform, np.dot(variation, dq) - self._weight), accel

    def load_terms_carrying(self, payload: RigidBody, q: np.ndarray, dq: np.ndarray
                            ) -> Tuple[np.ndarray, np.ndarray]:
        """
        :meth:`load_terms` as with ``payload`` carried instead; the current one is kept.

        The very numbers an instance carrying ``payload`` gives (e.g. the q̈ sensitivity with
        the payload before a change, for samples measured with it).
        """
        current = self.payload
        self.set_payload(payload)
        try:
            return self.load_terms(q, dq)
        finally:
            self.set_payload(current)

    def sensor_wrench_and_payload_map(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
                                      ) -> Tuple[np.ndarray, np.ndarray]:
        """
        :meth:`sensor_wrench` and its sensitivity to the payload's dynamic parameters.

        The load is linear in the payload's parameters: with any other payload it is
        ``load + payload_map @ (payload_parameters_of(other) - payload_parameters)``.

        Returns
        -------
        load : numpy.ndarray
            (6,) as :meth:`sensor_wrench`, with the current payload.
        payload_map : numpy.ndarray
            (6, 10) N (N m) per unit of each parameter of :meth:`payload_parameters_of`.

        """
        load = self.sensor_wrench(q, dq, ddq)
        data = self.data
        last = self._last
        # The last body's force is bodyRegressor(v, a - g) @ parameters in its joint frame
        # (rnea leaves a - g in a_gf); it reaches the sensor through the chain's placements.
        regressor = pin.bodyRegressor(data.v[last], data.a_gf[last])
        pin.updateGlobalPlacements(self.model, data)  # oMi from the liMi rnea left
        sensor_M_last = self.sensor_M_base * data.oMi[last]
        return load, -sensor_M_last.toDualActionMatrix() @ regressor

    def acceleration_map(self, q: np.ndarray) -> np.ndarray:
        """
        Sensitivity of :meth:`sensor_wrench` to the joint accelerations.

        Returns
        -------
        numpy.ndarray
            (6, n) matrix B with sensor_wrench(q, dq, ddq + e) = sensor_wrench(q, dq, ddq) + B e,
            N/(rad/s^2) and N m/(rad/s^2) (per m/s^2 for a prismatic joint), sensor frame.

        """
        q_model = q if self._direct else self._selection @ q + self._offset
        # (6, nv); Pinocchio returns a flat (6,) for a single joint.
        centroidal = np.asarray(pin.computeCentroidalMap(self.model, self.data, q_model)
                                ).reshape(6, self.model.nv)
        if not self._direct:
            centroidal = centroidal @ self._selection
        # Ag maps ddq to the rate of momentum at the centre of mass, world axes; move the
        # angular part to the base origin, then to the sensor; the sensor reads minus it.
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
            (n + 1, 4, 4): index 0 the base frame, index i Pinocchio joint frame of
            followed joint i, the frame fixed to link i in which :attr:`skeletons` are given.

        """
        q_model = q if self._direct else self._selection @ q + self._offset
        data = self._kinematics_data
        pin.forwardKinematics(self._kinematics, data, q_model)
        oMi = data.oMi
        return np.array([self._sensor_M_base_matrix]
                        + [oMi[j].homogeneous for j in self.link_joints])
