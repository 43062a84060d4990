"""
A simulated robot cell: joint states and base-sensor wrenches, with pushes, noise and truth.

The robot runs a :class:`~collision_detector.sim.trajectory.MotionCycle` (the seed's motion)
or any other motion with ``n`` and ``state(t)``, such as an
:class:`~collision_detector.excitation.ExcitationTrajectory` (identification). Joint states are
sampled at ``joint_state_rate`` (500 Hz) at stamps k / rate; wrenches at ``wrench_rate``
(1 kHz) on an unrelated clock: stamps ``wrench_phase`` + k / (rate (1 + rate_error)), so no
wrench shares a stamp with a joint state. Stamps are the true sample times, s since the
start of the first cycle.

The sensor reads the load the robot puts on it (the package's sign convention): the robot's
own gravity and inertial load, :meth:`RobotDynamics.sensor_wrench` at the true state, plus,
during a push, the external wrench [F, P x F] of the force F (on the robot, sensor frame) at
the contact point P (sensor frame, fixed to the pushed link), plus Gaussian noise. Joint
states carry Gaussian encoder noise on positions and velocities (velocities optional).

Everything here is pure numpy on top of the dynamics; no ROS.
"""

from dataclasses import dataclass
from typing import Iterator, Optional, Tuple

import numpy as np

from .trajectory import MotionCycle
from ..model.dynamics import RobotDynamics

SURFACE_RADIUS = 0.04

# The seed's Table 2 "Force Components" (N); the ten benchmark pushes use their directions.
TABLE2_FORCES = (
    (92.687, 10.349, 36.083), (62.349, 73.948, 25.383), (-82.944, 48.673, -27.411),
    (76.894, 14.688, -62.222), (-16.483, 84.678, -50.576), (-45.017, -62.864, 63.416),
    (-86.035, 32.186, 39.523), (72.189, 30.161, -62.282), (-80.793, 52.879, 26.004),
    (-68.494, -24.679, -68.553),
)
# The seed's Table 2 "Collision Position" distances from the sensor, m.
TABLE2_DISTANCES = (0.15335, 0.17141, 0.19002, 0.27433, 0.31783, 0.32822, 0.47058, 0.54554,
                    0.57255, 0.59861)
# Where the ten pushes go: (link, skeleton segment, onset within its cycle (s)). Push i
# happens in cycle i; the point on the segment is the one nearest the seed's distance i.
# Onsets on the paper robot's cycle (move 3.513 s, hold 1 s): moving out (0.5, 1.5, 2.6,
# 3.0 s: the seed's 3-second mark), holding at the target (3.6, 3.8, 4.0 s), moving back
# (5.0, 6.0 s), holding at zero (8.4 s).
TABLE2_LAYOUT = (
    (0, 1, 0.5), (0, 1, 8.4), (1, 0, 1.5), (2, 0, 6.0), (2, 1, 3.0),
    (2, 1, 3.8), (3, 0, 5.0), (3, 1, 2.6), (3, 1, 4.0), (3, 1, 3.6),
)


@dataclass(frozen=True)
class CellConfig:
    """
    Sampling and noise of the simulated cell.

    Attributes
    ----------
    joint_state_rate : float
        Joint-state rate, Hz.
    wrench_rate : float
        Nominal wrench rate, Hz.
    wrench_phase : float
        Time of wrench sample 0, s (non-integer in joint-state periods: unrelated clocks).
    wrench_rate_error : float
        Relative error of the sensor's clock (the wrenches come at
        wrench_rate (1 + wrench_rate_error) Hz), dimensionless.
    force_noise, moment_noise : float
        Standard deviation of the sensor noise per axis, N and N m.
    position_noise, velocity_noise : float
        Standard deviation of the encoder noise per joint, rad and rad/s.
    velocities : bool
        Whether joint states carry velocities (else positions only).
    seed : int
        Seed of the noise (non-negative).
    bias : tuple of float
        (6,) the sensor's own offset [N, N m] added to every reading (the identification's
        unknown; the detector's ``sensor.bias``).

    """

    joint_state_rate: float = 500.0
    wrench_rate: float = 1000.0
    wrench_phase: float = 0.37e-3
    wrench_rate_error: float = 0.0
    force_noise: float = 0.05
    moment_noise: float = 0.002
    position_noise: float = 1e-6
    velocity_noise: float = 2e-4
    velocities: bool = True
    seed: int = 0
    bias: Tuple[float, ...] = (0.0,) * 6


@dataclass(frozen=True)
class Push:
    """
    A hand's push on a link: a force at a point fixed to the link.

    Attributes
    ----------
    link : int
        Pushed link: 0 the base part, i the moving link i (as in
        :meth:`RobotDynamics.sensor_M_links`).
    point : numpy.ndarray
        (3,) contact point in that link's frame, m.
    direction : numpy.ndarray
        (3,) nominal direction of the force in the sensor frame (normalized here).
    onset : float
        Start of the push, s.
    magnitude : float
        Force, N.
    duration : float
        Time from onset to release, s (the force is nonzero strictly inside it).
    rise : float
        Raised-cosine rise (and fall) time, s; at most half the duration.
    wander_deg : float
        Largest deviation of the direction from the nominal one, degrees: the direction turns
        about two axes perpendicular to it by (wander_deg / 2) sin(2 pi f t + phi) each, with
        frequencies f in [1, 3] Hz, axes and phases drawn from ``wander_seed``.
    wander_seed : int
        Seed of the wander (non-negative).

    """

    link: int
    point: np.ndarray
    direction: np.ndarray
    onset: float
    magnitude: float = 100.0
    duration: float = 0.4
    rise: float = 0.02
    wander_deg: float = 0.0
    wander_seed: int = 0

    @property
    def release(self) -> float:
        """End of the push, s."""
        return self.onset + self.duration

    def active(self, t: np.ndarray) -> np.ndarray:
        """Whether the force is nonzero at time(s) t (s): onset < t < release."""
        return (t > self.onset) & (t < self.release)

    def force(self, t: np.ndarray) -> np.ndarray:
        """Force on the robot at times t (s), (m, 3) N in the sensor frame (0 outside)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        s = t - self.onset
        envelope = np.clip(np.minimum(s, self.duration - s) / self.rise, 0.0, 1.0)
        envelope = 0.5 * (1.0 - np.cos(np.pi * envelope))
        nominal = np.asarray(self.direction, dtype=float)
        nominal = nominal / np.linalg.norm(nominal)
        direction = np.broadcast_to(nominal, (t.size, 3))
        if self.wander_deg > 0.0:
            rng = np.random.default_rng(self.wander_seed)
            u, v = _perpendicular_basis(nominal)
            amplitude = 0.5 * np.radians(self.wander_deg)
            for psi, frequency, phi in zip(rng.uniform(0.0, np.pi, 2),
                                           rng.uniform(1.0, 3.0, 2),
                                           rng.uniform(0.0, 2.0 * np.pi, 2)):
                axis = np.cos(psi) * u + np.sin(psi) * v
                angle = amplitude * np.sin(2.0 * np.pi * frequency * s + phi)
                direction = _rotate(direction, axis, angle)
        return self.magnitude * envelope[:, None] * direction


def _perpendicular_basis(direction: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to the unit ``direction`` and to each other."""
    helper = np.eye(3)[int(np.argmin(np.abs(direction)))]
    u = np.cross(direction, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(direction, u)


def _rotate(vectors: np.ndarray, axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Rodrigues: rotate (m, 3) vectors about the unit axis by (m,) angles (rad)."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    return (vectors * c + np.cross(axis, vectors) * s
            + np.outer(vectors @ axis, axis) * (1.0 - c))


@dataclass(frozen=True)
class Truth:
    """
    Ground truth at one wrench sample.

    Attributes
    ----------
    stamp : float
        Sample time, s.
    q, dq, ddq : numpy.ndarray
        (n,) true joint positions (rad), velocities (rad/s), accelerations (rad/s^2).
    in_contact : bool
        Whether a push is on (its force nonzero).
    push_index : int
        Index of the push in the cell's pushes, -1 without contact.
    force : numpy.ndarray
        (3,) external force on the robot, sensor frame, N (zero without contact).
    point : numpy.ndarray
        (3,) contact point, sensor frame, m (NaN without contact).
    link : int
        Pushed link (0 the base part), -1 without contact.

    """

    stamp: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    in_contact: bool
    push_index: int
    force: np.ndarray
    point: np.ndarray
    link: int

    @property
    def wrench(self) -> np.ndarray:
        """(6,) true external wrench [F (N), P x F (N m)], sensor frame; zero without contact."""
        if not self.in_contact:
            return np.zeros(6)
        return np.concatenate((self.force, np.cross(self.point, self.force)))


@dataclass(frozen=True)
class Samples:
    """
    Both streams of the cell over a time interval, with truth at each wrench sample.

    Attributes
    ----------
    joint_stamps : numpy.ndarray
        (k,) joint-state times, s.
    joint_positions : numpy.ndarray
        (k, n) measured joint positions, rad.
    joint_velocities : numpy.ndarray or None
        (k, n) measured joint velocities, rad/s; None for positions-only joint states.
    wrench_stamps : numpy.ndarray
        (m,) wrench times, s.
    wrenches : numpy.ndarray
        (m, 6) measured wrenches [F (N), M (N m) about the sensor origin], sensor frame.
    q, dq, ddq : numpy.ndarray
        (m, n) true joint state at the wrench stamps, rad, rad/s, rad/s^2.
    push_index : numpy.ndarray
        (m,) index of the active push, -1 without contact.
    force : numpy.ndarray
        (m, 3) true external force, sensor frame, N.
    point : numpy.ndarray
        (m, 3) true contact point, sensor frame, m (NaN without contact).
    link : numpy.ndarray
        (m,) pushed link, -1 without contact.

    """

    joint_stamps: np.ndarray
    joint_positions: np.ndarray
    joint_velocities: Optional[np.ndarray]
    wrench_stamps: np.ndarray
    wrenches: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    push_index: np.ndarray
    force: np.ndarray
    point: np.ndarray
    link: np.ndarray

    def truth(self, i: int) -> Truth:
        """Ground truth of wrench sample i."""
        return Truth(stamp=float(self.wrench_stamps[i]), q=self.q[i], dq=self.dq[i],
                     ddq=self.ddq[i], in_contact=bool(self.push_index[i] >= 0),
                     push_index=int(self.push_index[i]), force=self.force[i],
                     point=self.point[i], link=int(self.link[i]))


class SimulatedCell:
    """
    A robot running a motion cycle on a base F/T sensor, pushed now and then.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot (its own load on the sensor and its link frames).
    cycle : MotionCycle or ExcitationTrajectory
        The motion (anything with ``n`` and ``state(t)``).
    pushes : sequence of Push
        External pushes, in time order, not overlapping.
    config : CellConfig
        Rates and noise.
    payloads : sequence of (float, RigidBody)
        Payloads the robot picks up: each carried on the samples stamped after its time
        (s), in the last link's frame; before the first, the payload ``dynamics`` carries
        when the cell is made. The truth uses these whatever payload ``dynamics`` is given
        later (a detector sharing it sets its own).

    """

    def __init__(self, dynamics: RobotDynamics, cycle: MotionCycle, pushes=(),
                 config: CellConfig = CellConfig(), payloads=()):
        if cycle.n != dynamics.n:
            raise ValueError(f'the cycle has {cycle.n} joints, the robot {dynamics.n}')
        pushes = tuple(pushes)
        for previous, push in zip(pushes, pushes[1:]):
            if push.onset < previous.release:
                raise ValueError(f'push at {push.onset} s starts before the one at '
                                 f'{previous.onset} s ends ({previous.release} s)')
        for push in pushes:
            if not 0 <= push.link <= dynamics.n:
                raise ValueError(f'push link {push.link} is not in 0..{dynamics.n}')
            if not 0.0 < push.rise <= 0.5 * push.duration:
                raise ValueError(f'push rise {push.rise} s must be in (0, duration / 2]')
        self.dynamics = dynamics
        self.cycle = cycle
        self.pushes = pushes
        self.config = config
        payloads = sorted(payloads, key=lambda entry: entry[0])
        self._payload_stamps = np.array([stamp for stamp, _ in payloads])
        self._payload_parameters = np.array(
            [dynamics.payload_parameters] + [dynamics.payload_parameters_of(payload)
                                             for _, payload in payloads])

    def _robot_loads(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray,
                     stamps: np.ndarray) -> np.ndarray:
        """(m, 6) true load of the robot and its payload at the samples' states."""
        dynamics = self.dynamics
        carried = self._payload_parameters[np.searchsorted(self._payload_stamps, stamps)]
        change = carried - dynamics.payload_parameters
        if not change.any():
            return np.array([dynamics.sensor_wrench(*state) for state in zip(q, dq, ddq)]
                            ).reshape(-1, 6)
        loads = np.zeros((len(stamps), 6))
        for i, state in enumerate(zip(q, dq, ddq)):
            load, payload_map = dynamics.sensor_wrench_and_payload_map(*state)
            loads[i] = load + payload_map @ change[i]
        return loads

    def _wrench_index(self, t: float) -> int:
        """Index of the first wrench sample at or after time t (s)."""
        config = self.config
        rate = config.wrench_rate * (1.0 + config.wrench_rate_error)
        return int(np.ceil((t - config.wrench_phase) * rate))

    def samples(self, t_start: float, t_end: float) -> Samples:
        """
        Both streams for stamps in [t_start, t_end) (s, t_start >= 0).

        The noise is drawn from a generator seeded by the config's seed and the first
        sample indices, so a given interval always gives the same samples.
        """
        config = self.config
        dynamics = self.dynamics
        joint_k = np.arange(int(np.ceil(t_start * config.joint_state_rate)),
                            int(np.ceil(t_end * config.joint_state_rate)))
        wrench_k = np.arange(max(self._wrench_index(t_start), 0), self._wrench_index(t_end))
        rng = np.random.default_rng(
            [config.seed, int(joint_k[0]) if joint_k.size else 0,
             int(wrench_k[0]) if wrench_k.size else 0])

        joint_stamps = joint_k / config.joint_state_rate
        q_joint, dq_joint, _ = self.cycle.state(joint_stamps)
        q_joint = q_joint + rng.normal(0.0, config.position_noise, q_joint.shape)
        dq_joint = dq_joint + rng.normal(0.0, config.velocity_noise, dq_joint.shape)

        wrench_stamps = config.wrench_phase + wrench_k / (
            config.wrench_rate * (1.0 + config.wrench_rate_error))
        q, dq, ddq = self.cycle.state(wrench_stamps)
        wrenches = self._robot_loads(q, dq, ddq, wrench_stamps)
        push_index = np.full(wrench_stamps.size, -1)
        force = np.zeros((wrench_stamps.size, 3))
        point = np.full((wrench_stamps.size, 3), np.nan)
        link = np.full(wrench_stamps.size, -1)
        for index, push in enumerate(self.pushes):
            on = np.flatnonzero(push.active(wrench_stamps))
            if on.size == 0:
                continue
            placements = np.array([dynamics.sensor_M_links(q[i])[push.link] for i in on])
            point[on] = placements[:, :3, :3] @ np.asarray(push.point, dtype=float) \
                + placements[:, :3, 3]
            force[on] = push.force(wrench_stamps[on])
            push_index[on] = index
            link[on] = push.link
        contact = push_index >= 0
        wrenches[contact, :3] += force[contact]
        wrenches[contact, 3:] += np.cross(point[contact], force[contact])
        sigma = np.repeat([config.force_noise, config.moment_noise], 3)
        wrenches = wrenches + rng.normal(0.0, 1.0, wrenches.shape) * sigma \
            + np.asarray(config.bias, dtype=float)

        return Samples(joint_stamps=joint_stamps, joint_positions=q_joint,
                       joint_velocities=dq_joint if config.velocities else None,
                       wrench_stamps=wrench_stamps, wrenches=wrenches, q=q, dq=dq, ddq=ddq,
                       push_index=push_index, force=force, point=point, link=link)

    def run(self, t_end: Optional[float] = None, chunk: float = 1.0,
            t_start: float = 0.0) -> Iterator[tuple]:
        """
        Yield the events of both streams in time order, from t_start to t_end (s).

        Parameters
        ----------
        t_end : float or None
            End time, s (exclusive); None runs forever.
        chunk : float
            Length of the intervals generated at once, s.
        t_start : float
            Start time, s (>= 0): a push can be replayed from shortly before its onset.

        Yields
        ------
        tuple
            ``('joint_state', stamp, names, q, dq)`` (dq None for positions only) or
            ``('wrench', stamp, wrench, truth)`` with wrench (6,) and truth a :class:`Truth`.

        """
        names = self.dynamics.description.joint_names
        start = t_start
        while t_end is None or start < t_end:
            stop = start + chunk if t_end is None else min(start + chunk, t_end)
            s = self.samples(start, stop)
            stamps = np.concatenate((s.joint_stamps, s.wrench_stamps))
            joint_count = s.joint_stamps.size
            for i in np.argsort(stamps, kind='stable'):
                if i < joint_count:
                    velocities = None if s.joint_velocities is None else s.joint_velocities[i]
                    yield ('joint_state', float(stamps[i]), names, s.joint_positions[i],
                           velocities)
                else:
                    j = i - joint_count
                    yield ('wrench', float(stamps[i]), s.wrenches[j], s.truth(j))
            start = stop


def surface_push(dynamics: RobotDynamics, cycle: MotionCycle, link: int, segment: int,
                 fraction: float, direction, onset: float, radius: float = SURFACE_RADIUS,
                 **push_fields) -> Push:
    """
    Make a push into the surface of a link modelled as a cylinder around its skeleton.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot.
    cycle : MotionCycle
        The motion (gives the pose at onset).
    link : int
        0 the base part, i the moving link i.
    segment : int
        Segment of the link's skeleton polyline (:attr:`RobotDynamics.skeletons`).
    fraction : float
        Position of the skeleton point s along the segment, 0 (start) to 1 (end).
    direction : array_like
        (3,) nominal force direction, sensor frame; not along the segment at onset.
    onset : float
        Start of the push, s.
    radius : float
        Radius of the link's cylinder, m.
    **push_fields
        Further :class:`Push` fields (magnitude, duration, rise, wander_deg, wander_seed).

    Returns
    -------
    Push
        Contact point s - radius n in the link frame, n the unit component of the
        direction perpendicular to the segment at the pose at onset: the force points
        into the surface.

    """
    skeleton = dynamics.skeletons[link]
    start, end = skeleton[segment], skeleton[segment + 1]
    axis = (end - start) / np.linalg.norm(end - start)
    rotation = dynamics.sensor_M_links(cycle.state(onset)[0])[link][:3, :3]
    along_link = rotation.T @ np.asarray(direction, dtype=float)
    normal = along_link - (along_link @ axis) * axis
    if np.linalg.norm(normal) < 1e-6 * np.linalg.norm(along_link):
        raise ValueError(f'push direction {direction} runs along link {link} segment '
                         f'{segment}')
    point = start + fraction * (end - start) - radius * normal / np.linalg.norm(normal)
    return Push(link=link, point=point, direction=np.asarray(direction, dtype=float),
                onset=onset, **push_fields)


def contact_distance(dynamics: RobotDynamics, cycle: MotionCycle, push: Push) -> float:
    """Distance of the push's contact point from the sensor origin at onset, m."""
    placement = dynamics.sensor_M_links(cycle.state(push.onset)[0])[push.link]
    return float(np.linalg.norm(placement[:3, :3] @ push.point + placement[:3, 3]))


def table2_pushes(dynamics: RobotDynamics, cycle: MotionCycle, wander_deg: float = 5.0,
                  seed: int = 0) -> Tuple[Push, ...]:
    """
    Build the ten benchmark pushes of the seed's Table 2, one per cycle.

    Push i (in cycle i, at the onset of :data:`TABLE2_LAYOUT`) has the direction of Table 2's
    force components i, 100 N, and its contact on the surface (radius
    :data:`SURFACE_RADIUS`) of the layout's link and skeleton segment, at the point of the
    segment's middle 90 % whose distance from the sensor at onset is nearest Table 2's
    distance i (so the distances spread from about 0.15 m to the robot's reach). Laid out
    for a 3-link robot such as the paper's.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot, with at least 3 links.
    cycle : MotionCycle
        The motion; its period must exceed every layout onset plus the push duration.
    wander_deg : float
        Wander of each push's direction, degrees.
    seed : int
        Base seed of the wanders (push i uses seed + i).

    Returns
    -------
    tuple of Push
        Ten pushes in time order.

    """
    latest = max(offset for _, _, offset in TABLE2_LAYOUT) + Push.duration
    if cycle.period < latest:
        raise ValueError(f'the Table 2 pushes need a cycle of at least {latest} s, '
                         f'got {cycle.period:.3f} s')
    pushes = []
    for i, ((link, segment, offset), force, distance) in enumerate(
            zip(TABLE2_LAYOUT, TABLE2_FORCES, TABLE2_DISTANCES)):
        onset = i * cycle.period + offset
        candidates = [surface_push(dynamics, cycle, link, segment, fraction, force, onset,
                                   wander_deg=wander_deg, wander_seed=seed + i)
                      for fraction in np.linspace(0.05, 0.95, 91)]
        errors = [abs(contact_distance(dynamics, cycle, push) - distance)
                  for push in candidates]
        pushes.append(candidates[int(np.argmin(errors))])
    return tuple(pushes)
