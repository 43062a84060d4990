"""
The cell's motions: the seed's cycle (also sped up) and a multi-sine identification motion.

The seed's motion cycle: blended bang-bang moves out to a target pose and back, repeated.

Each joint j moves from 0 to its target with a symmetric bang-bang acceleration profile of
level a_j: accelerate to the midpoint, decelerate to the target, ideal move time
T_j = 2 sqrt(|target_j| / a_j). Every step of the acceleration is blended into a linear ramp
of ``blend`` seconds (finite jerk, as a real controller has). The blended profile is the
ideal one convolved with a boxcar of width ``blend``, delayed by ``blend / 2``; convolution
commutes with integration, so the blended move ends exactly at the target with zero
velocity, ``blend`` seconds after the ideal one would, and its peak acceleration is still
a_j. Positions, velocities and accelerations are evaluated in closed form (piecewise cubic,
quadratic and linear), so each is exactly the integral of the next.

The cycle: all joints start together and move out (the move lasts max_j T_j + blend), hold
``hold`` seconds at the target, move back to 0 the same way, hold ``hold`` seconds at 0;
repeated with period 2 (max_j T_j + blend + hold). :func:`faster_cycle` scales its
accelerations (the blend kept: the jerk, 2 a_j / blend at the middle step, scales too).

:class:`MultiSine` is the motion an identification run (or a busy cell) makes: three
sinusoids per joint, seeded frequencies and phases, every joint always moving.
"""

from dataclasses import dataclass, replace
from typing import Tuple

import numpy as np

SEED_TARGETS = (-np.pi / 6.0, -np.pi / 6.0, -np.pi / 4.0)
SEED_ACCELERATIONS = (0.3491, 0.1746, 0.4363)

PHASES = ('moving out', 'holding at target', 'moving back', 'holding at zero')


def _ramp_integrals(u: np.ndarray, blend: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Evaluate a unit step blended over ``blend`` seconds, and its first two integrals.

    Parameters
    ----------
    u : numpy.ndarray
        Time since the ramp's start, s (the ramp and its integrals are 0 before it).
    blend : float
        Ramp duration, s (> 0).

    Returns
    -------
    step, integral, double_integral : numpy.ndarray
        The ramp (1 after ``blend``), its integral (s) and double integral (s^2).

    """
    late = u >= blend
    v = np.clip(u, 0.0, blend)
    step = np.where(late, 1.0, v / blend)
    integral = np.where(late, u - 0.5 * blend, v ** 2 / (2.0 * blend))
    double = np.where(late, 0.5 * u ** 2 - 0.5 * blend * u + blend ** 2 / 6.0,
                      v ** 3 / (6.0 * blend))
    return step, integral, double


@dataclass(frozen=True)
class MotionCycle:
    """
    The seed's repeated motion cycle (see the module docstring).

    Attributes
    ----------
    targets : tuple of float
        (n,) target joint positions, rad (the seed: -pi/6, -pi/6, -pi/4).
    accelerations : tuple of float
        (n,) acceleration levels a_j of the bang-bang profiles, rad/s^2, > 0 (the seed:
        0.3491, 0.1746, 0.4363).
    blend : float
        Duration of the linear ramp that replaces each step of acceleration, s; at most
        half the shortest ideal move time.
    hold : float
        Standstill at the target and at 0, s.

    """

    targets: Tuple[float, ...] = SEED_TARGETS
    accelerations: Tuple[float, ...] = SEED_ACCELERATIONS
    blend: float = 0.05
    hold: float = 1.0

    def __post_init__(self):
        """Check the shapes and that the ramps of a move cannot overlap."""
        targets = np.asarray(self.targets, dtype=float)
        accelerations = np.asarray(self.accelerations, dtype=float)
        if targets.ndim != 1 or targets.shape != accelerations.shape:
            raise ValueError(f'targets {targets.shape} and accelerations '
                             f'{accelerations.shape} must be vectors of one length')
        if np.any(accelerations <= 0.0) or self.blend <= 0.0 or self.hold < 0.0:
            raise ValueError('accelerations and blend must be > 0 and hold >= 0')
        moving = targets != 0.0
        if np.any(self.move_times[moving] < 2.0 * self.blend):
            raise ValueError(f'blend {self.blend} s is longer than half a move '
                             f'({self.move_times.tolist()} s)')

    @property
    def n(self) -> int:
        """Return the number of joints."""
        return len(self.targets)

    @property
    def move_times(self) -> np.ndarray:
        """(n,) ideal (unblended) move time of each joint, 2 sqrt(|target| / a), s."""
        return 2.0 * np.sqrt(np.abs(np.asarray(self.targets, dtype=float))
                             / np.asarray(self.accelerations, dtype=float))

    @property
    def move_duration(self) -> float:
        """Duration of one move (out or back), blended, s: max_j T_j + blend."""
        return float(np.max(self.move_times)) + self.blend

    @property
    def period(self) -> float:
        """Duration of one cycle (out, hold, back, hold), s."""
        return 2.0 * (self.move_duration + self.hold)

    @property
    def return_start(self) -> float:
        """Time within a cycle at which the move back to 0 starts, s."""
        return self.move_duration + self.hold

    def state(self, t) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Joint positions, velocities and accelerations at time(s) t.

        Parameters
        ----------
        t : float or numpy.ndarray
            Time(s) since the start of the first cycle, s; any shape (m,) or scalar. The
            cycle repeats for all t (t < 0 lies in the cycle before).

        Returns
        -------
        q, dq, ddq : numpy.ndarray
            (n,) for a scalar t, else (m, n): rad, rad/s, rad/s^2.

        """
        scalar = np.ndim(t) == 0
        phase = np.mod(np.atleast_1d(np.asarray(t, dtype=float)), self.period)[:, None]
        targets = np.asarray(self.targets, dtype=float)
        signed_a = np.sign(targets) * np.asarray(self.accelerations, dtype=float)
        half = 0.5 * self.move_times
        q = np.zeros((phase.shape[0], self.n))
        dq = np.zeros_like(q)
        ddq = np.zeros_like(q)
        # Steps of acceleration (+a at 0, -2a at T/2, +a at T) of the move out, then the
        # same negated for the move back; each step becomes a ramp starting at its time.
        for start, sign in ((0.0, 1.0), (self.return_start, -1.0)):
            for offset, weight in ((0.0, 1.0), (half, -2.0), (2.0 * half, 1.0)):
                step, integral, double = _ramp_integrals(phase - start - offset, self.blend)
                scale = sign * weight * signed_a
                ddq += scale * step
                dq += scale * integral
                q += scale * double
        if scalar:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def phase(self, t: float) -> str:
        """Name of the part of the cycle that time t lies in: one of :data:`PHASES`."""
        within = float(np.mod(t, self.period))
        bounds = np.cumsum([self.move_duration, self.hold, self.move_duration])
        return PHASES[int(np.searchsorted(bounds, within, side='right'))]


def faster_cycle(factor: float, cycle: MotionCycle = MotionCycle()) -> MotionCycle:
    """
    Return ``cycle`` with its accelerations times ``factor`` (targets, blend, hold kept).

    The moves take 1 / sqrt(factor) as long; the peak jerk, 2 max_j a_j / blend, grows by
    ``factor`` (the seed's: 17.5 rad/s^3; at 2x 34.9, at 3x 52.4).
    """
    return replace(cycle, accelerations=tuple(factor * a for a in cycle.accelerations))


def peak_jerk(cycle: MotionCycle) -> float:
    """Largest |d q̈ / dt| of a cycle, rad/s^3: the middle step of a move, 2 a / blend."""
    return 2.0 * float(np.max(cycle.accelerations)) / cycle.blend


@dataclass(frozen=True)
class MultiSine:
    """
    Every joint a sum of three sinusoids: q_j = c_j + sum_k A_jk sin(2 pi f_jk t + phi_jk).

    Attributes
    ----------
    centre : tuple of float
        (n,) c_j, rad.
    frequencies : tuple of tuple of float
        (n, 3) f_jk, Hz.
    speeds : tuple of tuple of float
        (n, 3) velocity amplitudes 2 pi f_jk A_jk, rad/s (their sum bounds |q̇_j|).
    phases : tuple of tuple of float
        (n, 3) phi_jk, rad.
    period : float
        s; the length the cell's push layouts and runs take as one "cycle" (the motion
        itself does not repeat).

    """

    centre: Tuple[float, ...]
    frequencies: Tuple[Tuple[float, ...], ...]
    speeds: Tuple[Tuple[float, ...], ...]
    phases: Tuple[Tuple[float, ...], ...]
    period: float = 10.0

    @property
    def n(self) -> int:
        """Return the number of joints."""
        return len(self.centre)

    def state(self, t) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint positions, velocities and accelerations at time(s) t (as MotionCycle's)."""
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, dtype=float))[:, None, None]
        omega = 2.0 * np.pi * np.asarray(self.frequencies, dtype=float)
        speed = np.asarray(self.speeds, dtype=float)
        angle = omega * t + np.asarray(self.phases, dtype=float)
        sine, cosine = np.sin(angle), np.cos(angle)
        q = np.asarray(self.centre, dtype=float) + np.sum(speed / omega * sine, axis=2)
        dq = np.sum(speed * cosine, axis=2)
        ddq = -np.sum(speed * omega * sine, axis=2)
        if scalar:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def jerk_bound(self) -> float:
        """Largest possible |d q̈ / dt| of any joint, sum_k A_jk (2 pi f_jk)^3, rad/s^3."""
        omega = 2.0 * np.pi * np.asarray(self.frequencies, dtype=float)
        return float(np.max(np.sum(np.asarray(self.speeds) * omega ** 2, axis=1)))

    def phase(self, t: float) -> str:
        """Name of the part of the motion t lies in: always moving."""
        return PHASES[0]


def multi_sine(centre, seed: int = 0, low: float = 0.1, high: float = 0.6,
               max_speed: float = 1.2) -> MultiSine:
    """
    Draw a multi-sine motion: per joint three frequencies in [low, high] Hz, random phases.

    Parameters
    ----------
    centre : sequence of float
        (n,) the joints' mean positions, rad.
    seed : int
        Seed of the frequencies and phases.
    low, high : float
        Frequency band, Hz.
    max_speed : float
        Largest joint speed, rad/s: each sinusoid gets a third of it.

    """
    centre = tuple(float(c) for c in centre)
    rng = np.random.default_rng([seed, 1201])
    shape = (len(centre), 3)
    return MultiSine(centre=centre, frequencies=_rows(rng.uniform(low, high, shape)),
                     speeds=_rows(np.full(shape, max_speed / 3.0)),
                     phases=_rows(rng.uniform(0.0, 2.0 * np.pi, shape)))


def _rows(values: np.ndarray) -> Tuple[Tuple[float, ...], ...]:
    return tuple(tuple(row) for row in values.tolist())
