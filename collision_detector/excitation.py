"""
Excitation trajectories for identification: a finite Fourier series per joint.

Joint j follows

    q_j(t) = c_j + e(t) Σ_l [ a_jl / (l ω) sin(l ω t) - b_jl / (l ω) cos(l ω t) ]

with ω = 2 π / period and an envelope e(t) that rises from 0 to 1 over ``ramp`` seconds at
the start and falls back at the end (a septic smoothstep: position, velocity, acceleration
and jerk are continuous, so the trajectory starts and ends at rest at c, and a jerk step
neither shakes the robot nor smears the offline acceleration estimate). Everything is
in closed form, so q̇ and q̈ are exact derivatives.

:func:`optimise` picks the coefficients for the identification's condition number (the
base-sensor regressor over the parameter directions the robot's structure allows at all)
within position, velocity and acceleration limits. A joint's position, velocity and
acceleration are linear in its coefficients, so every candidate is scaled, joint by joint,
to just meet the limits and the search itself is unconstrained.
"""

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np

from .identification import _scales, SensorRegressor
from .model.dynamics import RobotDynamics


@dataclass(frozen=True)
class ExcitationTrajectory:
    """
    A finite Fourier series per joint inside a start and stop envelope (module docstring).

    Attributes
    ----------
    center : numpy.ndarray
        (n,) c, rad: where the trajectory starts and ends at rest.
    sine, cosine : numpy.ndarray
        (n, L) a and b, rad/s.
    period : float
        Period of the series' fundamental, s.
    duration : float
        Length of the trajectory, s (state(t) repeats with this period).
    ramp : float
        Rise and fall time of the envelope, s.

    """

    center: np.ndarray
    sine: np.ndarray
    cosine: np.ndarray
    period: float = 10.0
    duration: float = 120.0
    ramp: float = 2.0

    @property
    def n(self) -> int:
        """Return the number of joints."""
        return len(self.center)

    def _series(self, t: np.ndarray):
        """Return the Fourier part and its two derivatives at times t (m,): (m, n) each."""
        harmonics = np.arange(1, self.sine.shape[1] + 1)
        omega = 2.0 * np.pi / self.period * harmonics                  # (L,)
        angle = t[:, None] * omega                                      # (m, L)
        sin, cos = np.sin(angle), np.cos(angle)
        f = (sin / omega) @ self.sine.T - (cos / omega) @ self.cosine.T
        df = cos @ self.sine.T + sin @ self.cosine.T
        ddf = (-sin * omega) @ self.sine.T + (cos * omega) @ self.cosine.T
        return f, df, ddf

    def _envelope(self, t: np.ndarray):
        """Return the envelope e, e', e'' (septic rise over [0, ramp], fall at the end)."""
        ramp = self.ramp
        rising = np.clip(t / ramp, 0.0, 1.0)
        falling = np.clip((self.duration - t) / ramp, 0.0, 1.0)
        use_fall = falling < rising
        s = np.where(use_fall, falling, rising)
        sign = np.where(use_fall, -1.0, 1.0)
        inside = (s > 0.0) & (s < 1.0)
        e = s ** 4 * (35.0 - 84.0 * s + 70.0 * s ** 2 - 20.0 * s ** 3)
        de = np.where(inside, sign * 140.0 * s ** 3 * (1.0 - s) ** 3 / ramp, 0.0)
        dde = np.where(inside, 420.0 * s ** 2 * (1.0 - s) ** 2 * (1.0 - 2.0 * s) / ramp ** 2,
                       0.0)
        return e[:, None], de[:, None], dde[:, None]

    def state(self, t) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Joint positions, velocities and accelerations at time(s) t.

        Parameters
        ----------
        t : float or numpy.ndarray
            s; the trajectory repeats every ``duration``.

        Returns
        -------
        q, dq, ddq : numpy.ndarray
            (n,) for a scalar t, else (m, n): rad, rad/s, rad/s^2.

        """
        scalar = np.ndim(t) == 0
        t = np.mod(np.atleast_1d(np.asarray(t, dtype=float)), self.duration)
        f, df, ddf = self._series(t)
        e, de, dde = self._envelope(t)
        q = self.center + e * f
        dq = de * f + e * df
        ddq = dde * f + 2.0 * de * df + e * ddf
        if scalar:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def peaks(self, rate: float = 50.0) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the largest |q - c|, |q̇|, |q̈| per joint (a grid of ``rate`` Hz)."""
        edge = self.ramp + self.period
        if self.duration > 2.0 * edge:
            # Between the ramps the series repeats: one period after each ramp covers it.
            t = np.concatenate((np.arange(0.0, edge, 1.0 / rate),
                                np.arange(self.duration - edge, self.duration, 1.0 / rate)))
        else:
            t = np.arange(0.0, self.duration, 1.0 / rate)
        q, dq, ddq = self.state(t)
        return (np.abs(q - self.center).max(axis=0), np.abs(dq).max(axis=0),
                np.abs(ddq).max(axis=0))


@dataclass(frozen=True)
class Limits:
    """
    Per-joint limits of an excitation trajectory.

    Attributes
    ----------
    lower, upper : numpy.ndarray
        (n,) position limits, rad (the centre is their middle).
    velocity, acceleration : numpy.ndarray
        (n,) |q̇| and |q̈| limits, rad/s and rad/s^2.

    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def fit_to_limits(trajectory: ExcitationTrajectory, limits: Limits) -> ExcitationTrajectory:
    """
    Scale each joint's excursions so that it just meets its tightest limit.

    A joint's position, velocity and acceleration are linear in its own coefficients, so
    each joint is scaled on its own: every joint uses its full range.
    """
    reach, velocity, acceleration = trajectory.peaks()
    half_range = 0.5 * (np.asarray(limits.upper) - np.asarray(limits.lower))
    ratios = np.min([half_range / np.maximum(reach, 1e-12),
                     np.asarray(limits.velocity) / np.maximum(velocity, 1e-12),
                     np.asarray(limits.acceleration) / np.maximum(acceleration, 1e-12)], axis=0)
    return ExcitationTrajectory(center=trajectory.center, sine=ratios[:, None] * trajectory.sine,
                                cosine=ratios[:, None] * trajectory.cosine,
                                period=trajectory.period, duration=trajectory.duration,
                                ramp=trajectory.ramp)


def random_trajectory(limits: Limits, harmonics: int = 5, period: float = 10.0,
                      duration: float = 120.0, ramp: float = 2.0,
                      seed: int = 0) -> ExcitationTrajectory:
    """Return random coefficients (falling with the harmonic) scaled to the limits."""
    rng = np.random.default_rng(seed)
    n = len(limits.lower)
    sine, cosine = rng.normal(0.0, 1.0, (2, n, harmonics)) / np.arange(1, harmonics + 1)
    center = 0.5 * (np.asarray(limits.lower, dtype=float) + np.asarray(limits.upper, dtype=float))
    return fit_to_limits(ExcitationTrajectory(center=center, sine=sine, cosine=cosine,
                                              period=period, duration=duration, ramp=ramp),
                         limits)


def symmetric_limits(n: int, position: float, velocity: float,
                     acceleration: float) -> Limits:
    """Return equal limits for n joints: ±position rad, ±velocity rad/s, ±acceleration rad/s^2."""
    return Limits(lower=np.full(n, -position), upper=np.full(n, position),
                  velocity=np.full(n, velocity), acceleration=np.full(n, acceleration))


class ConditionObjective:
    """
    The condition number of the identification's scaled regressor on a trajectory.

    Columns are scaled by the prior's parameter magnitudes and the moment rows by the ratio
    of the force and torque thresholds (the detector's own weighting of the axes); the bias
    is removed (columns centred); only the directions the robot's structure lets any motion
    identify count (found once, from random states).
    """

    def __init__(self, dynamics: RobotDynamics, thresholds: np.ndarray, samples: int = 120,
                 seed: int = 0):
        self.regressor = SensorRegressor(dynamics)
        self.columns = self.regressor.link_columns
        self.scales = _scales(self.regressor.link_parameters(), 1e-6)
        self.row_weights = 1.0 / np.asarray(thresholds, dtype=float)
        self.samples = samples
        rng = np.random.default_rng(seed)
        n = dynamics.n
        shape = (4 * samples, n)
        random = self._scaled_matrix(rng.uniform(-np.pi, np.pi, shape),
                                     rng.normal(0.0, 1.0, shape), rng.normal(0.0, 3.0, shape))
        _, singular, vt = np.linalg.svd(random, full_matrices=False)
        rank = int(np.sum(singular > 1e-8 * singular[0]))
        self.basis = vt[:rank].T

    def _scaled_matrix(self, q, dq, ddq) -> np.ndarray:
        matrix = self.regressor.matrix(q, dq, ddq)[:, :, self.columns] * self.scales
        matrix = matrix * self.row_weights[None, :, None]
        matrix = matrix - matrix.mean(axis=0)
        return matrix.reshape(-1, matrix.shape[-1])

    def __call__(self, trajectory: ExcitationTrajectory) -> float:
        """Return the condition number over the structurally identifiable directions."""
        t = trajectory.ramp + np.linspace(0.0, trajectory.period, self.samples,
                                          endpoint=False)
        singular = np.linalg.svd(self._scaled_matrix(*trajectory.state(t)) @ self.basis,
                                 compute_uv=False)
        return float(singular[0] / max(singular[-1], 1e-300))


def optimise(dynamics: RobotDynamics, limits: Limits, thresholds: Sequence[float],
             harmonics: int = 5, period: float = 10.0, duration: float = 120.0,
             ramp: float = 2.0, starts: int = 3, iterations: int = 40,
             seed: int = 0) -> Tuple[ExcitationTrajectory, float]:
    """
    Find Fourier coefficients with a small identification condition number within limits.

    Parameters
    ----------
    dynamics : RobotDynamics
        The robot (its prior model: the parameter scales).
    limits : Limits
        Per-joint position, velocity and acceleration limits.
    thresholds : sequence of float
        (6,) the detector's thresholds, N and N m: the axes' relative weights.
    harmonics, period, duration, ramp
        Shape of the series (L, s, s, s).
    starts, iterations : int
        Random starting points, and optimiser iterations from each.
    seed : int
        Seed of the starting points.

    Returns
    -------
    (ExcitationTrajectory, float)
        The best trajectory (meeting the limits) and its condition number.

    """
    from scipy.optimize import minimize

    n = dynamics.n
    center = 0.5 * (np.asarray(limits.lower, dtype=float) + np.asarray(limits.upper, dtype=float))
    objective = ConditionObjective(dynamics, thresholds, seed=seed)
    rng = np.random.default_rng(seed)

    def build(x):
        sine, cosine = x.reshape(2, n, harmonics)
        return fit_to_limits(ExcitationTrajectory(center=center, sine=sine, cosine=cosine,
                                                  period=period, duration=duration,
                                                  ramp=ramp), limits)

    def cost(x):
        if not np.any(x):
            return 1e12
        return float(np.log(objective(build(x))))

    best = None
    for _ in range(starts):
        # Amplitudes falling with the harmonic: a smooth start.
        x0 = (rng.normal(0.0, 1.0, (2, n, harmonics)) / np.arange(1, harmonics + 1)).ravel()
        result = minimize(cost, x0, method='L-BFGS-B',
                          options={'maxiter': iterations, 'eps': 1e-4})
        if best is None or result.fun < best.fun:
            best = result
    trajectory = build(best.x)
    return trajectory, objective(trajectory)


def write_csv(stream, trajectory: ExcitationTrajectory, joint_names: Sequence[str],
              rate: float = 100.0):
    """Write ``t, q..., dq..., ddq...`` rows at ``rate`` Hz (s, rad, rad/s, rad/s^2)."""
    t = np.arange(0.0, trajectory.duration + 0.5 / rate, 1.0 / rate)
    q, dq, ddq = trajectory.state(np.minimum(t, trajectory.duration - 1e-9))
    header = ['t'] + [f'{kind}_{name}' for kind in ('q', 'dq', 'ddq') for name in joint_names]
    stream.write(','.join(header) + '\n')
    for row in np.column_stack((t, q, dq, ddq)):
        stream.write(','.join(f'{v:.9g}' for v in row) + '\n')


def joint_trajectory(trajectory: ExcitationTrajectory, joint_names: Sequence[str],
                     rate: float = 10.0) -> dict:
    """
    Return the trajectory as a ``trajectory_msgs/msg/JointTrajectory`` in YAML form.

    Points every 1/rate s with positions, velocities and accelerations (a
    joint_trajectory_controller interpolates them with quintic splines).
    """
    t = np.arange(0.0, trajectory.duration + 0.5 / rate, 1.0 / rate)
    t[-1] = min(t[-1], trajectory.duration)
    q, dq, ddq = trajectory.state(np.minimum(t, trajectory.duration - 1e-9))
    points = []
    for k, stamp in enumerate(t):
        sec = int(np.floor(stamp))
        points.append({'positions': [round(float(v), 9) + 0.0 for v in q[k]],
                       'velocities': [round(float(v), 9) + 0.0 for v in dq[k]],
                       'accelerations': [round(float(v), 9) + 0.0 for v in ddq[k]],
                       'time_from_start': {'sec': sec,
                                           'nanosec': int(round((stamp - sec) * 1e9))}})
    return {'header': {'frame_id': ''}, 'joint_names': list(joint_names), 'points': points}
