"""
Identification of the links' inertial parameters, a payload and the sensor bias from motion.

The load on the base sensor is linear in every body's ten inertial parameters
θ = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz) (Pinocchio's order; first
moment and inertia about the body's joint origin, joint-frame axes):

    w(t) = Y(q, q̇, q̈) θ + w_0 + b

with Y from Pinocchio (:class:`SensorRegressor`: the model with a free-flyer root at the
sensor, whose first six torque-regressor rows are the root wrench), w_0 the constant load of
the base part and b the sensor bias.

What the fit does (:func:`identify`):

1. *Offline states.* Joint positions resampled on a uniform grid, low-passed without phase
   lag (a zero-phase Butterworth filter, forwards and backwards), differentiated by centred
   differences, interpolated to the wrench stamps (:func:`offline_states`).
2. *Constant loads.* On a fixed base, the bias, the base part's weight and every load that
   does not change with the motion (the mass of a link whose centre of mass stays on a
   vertical axis through the sensor...) add to one constant: only the sum is observable. The
   bias is fitted freely; every parameter keeps its prior value in the directions that only
   shift that constant, so the tool keeps ``base.*`` (and such link parameters) at the prior
   and puts the whole constant into ``sensor.bias``. The predicted reading is the same
   for any split.
3. *Identifiable directions, regularized toward the prior.* The parameters are scaled by
   the prior's magnitudes (kg, kg m, kg m^2 of each body) and the rows by the per-axis
   noise, so the reduced information matrix (the bias eliminated) has unit-variance noise:
   along a singular direction with singular value s the data determine the parameters to
   ±1/s of their scale. The prior counts as a measurement of every parameter to
   ±``prior_std`` of its scale (a Gaussian prior: ridge regression toward it), so each
   direction's correction is shrunk by s^2 / (s^2 + 1/prior_std^2): where the motion says
   nothing (s = 0: the SVD's null space) the prior is kept exactly, where it says much the
   data decide. A direction counts as identified when the data outweigh the prior
   (s > 1/prior_std); the summary names the parameters that lie outside those.
4. *Robust weights.* Iteratively reweighted least squares with Huber weights on each axis'
   residual, the scale from the median absolute deviation: a few outliers or a brief
   contact in the recording are down-weighted (their influence is bounded) instead of
   bending the model.
5. *Physical consistency.* When a body's estimate is not physically realizable (its 4x4
   pseudo-inertia not positive definite: a negative mass, an inertia breaking the triangle
   inequality), the fit is redone over log-Cholesky parameters (Pinocchio's
   ``LogCholeskyParameters``, realizable by construction): the identified directions as
   the data say, the unidentified ones pulled to the prior, moving only as far as
   realizability needs (the summary says when this happened).

The fit's products (a 72 000 x 60 normal equation for two minutes of a 6-DOF arm) are large
enough for OpenBLAS to split them over threads; on a machine whose cores are busy with
other work those threads wait for each other, and the same fit took from 1.5 s to minutes.
The offline tools therefore run OpenBLAS on one thread (:func:`one_blas_thread`).
"""

from dataclasses import dataclass
import math
from typing import Sequence, Tuple

import numpy as np
import pinocchio as pin

from .model.description import RigidBody
from .model.dynamics import RobotDynamics

PARAMETER_NAMES = ('mass', 'm c_x', 'm c_y', 'm c_z', 'I_xx', 'I_xy', 'I_yy', 'I_xz', 'I_yz',
                   'I_zz')
BODY_PARAMETERS = len(PARAMETER_NAMES)
AXES = ('fx', 'fy', 'fz', 'mx', 'my', 'mz')


def one_blas_thread():
    """
    Make numpy's and scipy's BLAS use one thread in this process (offline tools only).

    On a machine with other load, OpenBLAS's threads spin waiting for each other: measured
    here at a load of 2 on 2 cores, the fit's 72 000 x 60 weighted product took 286 ms on 2
    threads against 46 ms on one, a 60 x 60 ``eigh`` 24 ms against 0.5 ms. One thread
    gives up at most a second core's speed-up on an idle machine. threadpoolctl finds every
    BLAS the process has loaded (scipy's own included once imported) and sets it.
    """
    import scipy.linalg  # noqa: F401 (loads scipy's own BLAS, so that it is limited too)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api='blas')


class IdentificationError(ValueError):
    """The recording cannot identify what was asked; the message says why, in one line."""


@dataclass(frozen=True)
class IdentificationConfig:
    """
    Knobs of the fit (internal; the defaults suit 0.5-5 min recordings of arm motion).

    Attributes
    ----------
    cutoff : float
        Low-pass cut-off on the joint positions before differentiation, Hz: well above the
        motion's content (an excitation trajectory has a few Hz), well below the encoder
        noise's.
    rate : float
        Wrench samples used per second (every k-th sample), Hz: the information grows with
        the motion's length more than with the rate.
    trim : float
        Time dropped at both ends of the recording, s (the filter's edges).
    max_gap : float
        A wrench sample farther than this from the joint states around it is not used
        (a dropout), in joint-state periods.
    min_duration : float
        Shortest usable recording, s.
    prior_std : float
        Uncertainty of the prior links' parameters, as a fraction of their scale (CAD
        values of real arms are off by 5-20 %; 0.5 leaves the data the last word wherever
        they determine a direction to better than half its scale).
    payload_prior_std : float
        The same for a payload (a prior of none says little: a tool of several kg is as
        likely).
    huber : float
        Huber threshold, in robust standard deviations (1.345: 95 % efficiency on Gaussian
        noise).
    iterations : int
        Reweighting iterations at most.

    """

    cutoff: float = 8.0
    rate: float = 100.0
    trim: float = 1.0
    max_gap: float = 5.0
    min_duration: float = 5.0
    prior_std: float = 0.5
    payload_prior_std: float = 5.0
    huber: float = 1.345
    iterations: int = 10


@dataclass(frozen=True)
class Motion:
    """
    The recording at the used wrench samples.

    Attributes
    ----------
    stamps : numpy.ndarray
        (m,) s.
    wrenches : numpy.ndarray
        (m, 6) measured [N, N m], sensor frame.
    q, dq, ddq : numpy.ndarray
        (m, n) offline joint states: rad, rad/s, rad/s^2.
    noise : numpy.ndarray
        (6,) the sensor's noise per axis, N and N m, from the second differences of all
        the recording's readings (the motion hardly changes from one sample to the next;
        white noise's second difference has 6 times its variance).

    """

    stamps: np.ndarray
    wrenches: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    noise: np.ndarray

    @property
    def duration(self) -> float:
        """Time spanned, s."""
        return float(self.stamps[-1] - self.stamps[0]) if self.stamps.size else 0.0


def offline_states(joint_stamps: np.ndarray, positions: np.ndarray,
                   wrench_stamps: np.ndarray, wrenches: np.ndarray,
                   config: IdentificationConfig = IdentificationConfig()) -> Motion:
    """
    Joint positions, velocities and accelerations at (a subset of) the wrench stamps.

    Non-causal: the positions are low-passed forwards and backwards (no lag) and
    differentiated by centred differences, as only an offline tool can.

    Parameters
    ----------
    joint_stamps : numpy.ndarray
        (k,) s, increasing.
    positions : numpy.ndarray
        (k, n) rad.
    wrench_stamps, wrenches : numpy.ndarray
        (m,) s and (m, 6) N, N m.
    config : IdentificationConfig
        Filter, rate and trimming.

    Raises
    ------
    IdentificationError
        Too little data.

    """
    from scipy.signal import butter, sosfiltfilt

    if joint_stamps.size < 10:
        raise IdentificationError(f'only {joint_stamps.size} joint states')
    keep = np.concatenate(([True], np.diff(joint_stamps) > 0.0))
    joint_stamps, positions = joint_stamps[keep], positions[keep]
    period = float(np.median(np.diff(joint_stamps)))
    grid = np.arange(joint_stamps[0], joint_stamps[-1], period)
    if grid.size < 30:
        raise IdentificationError(f'joint states span only {grid.size * period:.2f} s')
    sampled = np.column_stack([np.interp(grid, joint_stamps, p) for p in positions.T])
    nyquist = 0.5 / period
    if config.cutoff < nyquist:
        sos = butter(4, config.cutoff / nyquist, output='sos')
        sampled = sosfiltfilt(sos, sampled, axis=0)
    velocity = np.gradient(sampled, period, axis=0)
    acceleration = np.gradient(velocity, period, axis=0)

    start, end = joint_stamps[0] + config.trim, joint_stamps[-1] - config.trim
    inside = (wrench_stamps >= start) & (wrench_stamps <= end)
    # No joint state near a wrench sample (a dropout): interpolation would invent motion.
    after = np.clip(np.searchsorted(joint_stamps, wrench_stamps), 1, joint_stamps.size - 1)
    gap = joint_stamps[after] - joint_stamps[after - 1]
    inside &= gap <= config.max_gap * period
    index = np.flatnonzero(inside)
    if index.size:
        wrench_period = float(np.median(np.diff(wrench_stamps))) if wrench_stamps.size > 1 \
            else 1.0
        step = max(1, int(round(1.0 / (config.rate * wrench_period))))
        index = index[::step]
    stamps = wrench_stamps[index]
    if index.size < 2 or stamps[-1] - stamps[0] < config.min_duration:
        span = stamps[-1] - stamps[0] if index.size > 1 else 0.0
        raise IdentificationError(
            f'too little data: {span:.1f} s of wrenches with joint states around them '
            f'(at least {config.min_duration:.0f} s needed)')

    def at(values):
        return np.column_stack([np.interp(stamps, grid, v) for v in values.T])

    wrenches = np.asarray(wrenches, dtype=float)
    second = np.diff(wrenches, 2, axis=0)
    noise = 1.4826 * np.median(np.abs(second - np.median(second, axis=0)), axis=0) \
        / np.sqrt(6.0)
    return Motion(stamps=stamps, wrenches=wrenches[index], q=at(sampled), dq=at(velocity),
                  ddq=at(acceleration), noise=noise)


def body_parameters(inertia: pin.Inertia) -> np.ndarray:
    """Return the (10,) dynamic parameters of a Pinocchio inertia (its frame's origin)."""
    return np.asarray(inertia.toDynamicParameters(), dtype=float).copy()


class SensorRegressor:
    """
    The sensor reading's regressor over the bodies' inertial parameters.

    Built from :attr:`RobotDynamics.model` (any joint types and tree, so either model
    source): the same bodies on joints below a free-flyer root placed at the sensor frame,
    gravity in the sensor frame. At rest on the root, Pinocchio's joint-torque regressor's
    first six rows are the wrench the root must receive, in the sensor frame; the sensor
    reads its opposite. Columns: 10 per joint of the model (Pinocchio's joint order); the
    followed links are at :attr:`link_columns`.
    """

    def __init__(self, dynamics: RobotDynamics):
        source = dynamics.model
        model = pin.Model()
        sensor_M_base = dynamics.sensor_M_base
        gravity = sensor_M_base.rotation @ np.asarray(source.gravity.linear, dtype=float)
        model.gravity = pin.Motion(gravity, np.zeros(3))
        root = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), 'sensor')
        ids = {0: root}
        for i in range(1, source.njoints):
            parent = source.parents[i]
            placement = source.jointPlacements[i]
            if parent == 0:
                placement = sensor_M_base * placement
            ids[i] = model.addJoint(ids[parent], source.joints[i], placement, source.names[i])
            model.appendBodyToJoint(ids[i], source.inertias[i], pin.SE3.Identity())
        self.model = model
        self.data = model.createData()
        self.bodies = source.njoints - 1
        self.dynamics = dynamics
        self._root = (np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), np.zeros(6))

    def columns(self, joint: int) -> slice:
        """Return the 10 columns of Pinocchio joint ``joint`` (1-based) of the dynamics' model."""
        return slice(BODY_PARAMETERS * (joint - 1), BODY_PARAMETERS * joint)

    @property
    def link_columns(self) -> np.ndarray:
        """Column indices of the followed links, link 1 first (10 each)."""
        return np.concatenate([np.arange(BODY_PARAMETERS * (j - 1), BODY_PARAMETERS * j)
                               for j in self.dynamics.link_joints])

    def matrix(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """
        Stack the regressor over samples.

        Parameters
        ----------
        q, dq, ddq : numpy.ndarray
            (m, n) the followed joints' states.

        Returns
        -------
        numpy.ndarray
            (m, 6, 10 bodies): reading [N, N m] = this @ θ (+ constant load + bias).

        """
        root_q, root_v = self._root
        out = np.empty((len(q), 6, BODY_PARAMETERS * self.bodies))
        for k in range(len(q)):
            q_model, v_model, a_model = self.dynamics.configuration(q[k], dq[k], ddq[k])
            y = pin.computeJointTorqueRegressor(
                self.model, self.data, np.concatenate((root_q, q_model)),
                np.concatenate((root_v, v_model)), np.concatenate((root_v, a_model)))
            out[k] = -y[:6, BODY_PARAMETERS:]
        return out

    def parameters(self) -> np.ndarray:
        """(10 bodies,) every body's parameters as the dynamics have them (payload included)."""
        inertias = self.dynamics.model.inertias
        return np.concatenate([body_parameters(inertias[j]) for j in range(1, self.bodies + 1)])

    def link_parameters(self) -> np.ndarray:
        """(10 n,) the followed links' own parameters (no payload), link 1 first."""
        return np.concatenate([body_parameters(i) for i in self.dynamics.link_inertias])

    def constant_load(self) -> np.ndarray:
        """(6,) what the dynamics add to the bodies' load: the base part's weight, N and N m."""
        n = self.dynamics.n
        zero = np.zeros(n)
        moving = self.matrix(zero[None], zero[None], zero[None])[0] @ self.parameters()
        return self.dynamics.sensor_wrench(zero, zero, zero) - moving


@dataclass(frozen=True)
class Fit:
    """
    Outcome of :func:`identify`.

    Attributes
    ----------
    parameters : numpy.ndarray
        (10 k,) the fitted bodies' parameters (the links, or the payload), joint frames.
    prior : numpy.ndarray
        (10 k,) their prior.
    bias : numpy.ndarray
        (6,) sensor bias, N and N m (the whole constant beyond the prior's base load).
    identified : int
        Parameter directions determined by the motion, of ``10 k``.
    condition : float
        Condition number of the scaled regressor over the identified directions.
    determined : numpy.ndarray
        (10 k,) fraction of each parameter's (scaled) direction that lies in the identified
        subspace: 0 stayed at the prior, 1 determined alone.
    rms_before, rms_after : numpy.ndarray
        (6,) RMS of the compensated wrench with the prior model and bias, and with the fit,
        over the used samples, N and N m.
    noise : numpy.ndarray
        (6,) robust standard deviation of the final residual per axis, N and N m.
    samples : int
        Samples used.
    physical_projection : bool
        Whether the least-squares estimate had to be projected onto realizable bodies.

    """

    parameters: np.ndarray
    prior: np.ndarray
    bias: np.ndarray
    identified: int
    condition: float
    determined: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    noise: np.ndarray
    samples: int
    physical_projection: bool


def _scales(parameters: np.ndarray, min_mass: float) -> np.ndarray:
    """Scale of each parameter: kg, kg m, kg m^2 from a body's mass and size (>= 0.1 m)."""
    scales = []
    for theta in parameters.reshape(-1, BODY_PARAMETERS):
        mass = max(theta[0], min_mass)
        length = max(0.1, float(np.linalg.norm(theta[1:4])) / mass)
        scales.append([mass] + [mass * length] * 3 + [mass * length ** 2] * 6)
    return np.concatenate(scales)


def _pseudo_inertia_margin(theta: np.ndarray) -> float:
    """Smallest eigenvalue of the body's pseudo-inertia over its mass (< 0: not realizable)."""
    matrix = pin.PseudoInertia.FromDynamicParameters(theta).toMatrix()
    return float(np.linalg.eigvalsh(matrix)[0]) / max(abs(theta[0]), 1e-12)


def _log_cholesky(theta: np.ndarray) -> np.ndarray:
    """Log-Cholesky parameters of a realizable body (nudged to definite when singular)."""
    matrix = pin.PseudoInertia.FromDynamicParameters(theta).toMatrix()
    scale = max(float(np.trace(matrix)), 1e-9)
    matrix = matrix + max(0.0, 1e-6 * scale - np.linalg.eigvalsh(matrix)[0]) * np.eye(4)
    exchange = np.eye(4)[::-1]
    upper = exchange @ np.linalg.cholesky(exchange @ matrix @ exchange) @ exchange
    alpha = math.log(upper[3, 3])
    u = upper / upper[3, 3]
    return np.array([alpha, *np.log(np.diag(u)[:3]), u[0, 1], u[1, 2], u[0, 2],
                     u[0, 3], u[1, 3], u[2, 3]])


def _from_log_cholesky(phi: np.ndarray) -> np.ndarray:
    return np.concatenate([pin.LogCholeskyParameters(p).toDynamicParameters()
                           for p in phi.reshape(-1, BODY_PARAMETERS)])


def identify(regressor: np.ndarray, wrenches: np.ndarray, known: np.ndarray,
             prior: np.ndarray, prior_bias: np.ndarray, noise: np.ndarray,
             prior_std: float, min_mass: float = 0.0,
             config: IdentificationConfig = IdentificationConfig()) -> Fit:
    """
    Fit body parameters and the bias to recorded wrenches, robustly, toward the prior.

    Parameters
    ----------
    regressor : numpy.ndarray
        (m, 6, p) regressor of the reading over the fitted parameters (p = 10 k).
    wrenches : numpy.ndarray
        (m, 6) measured, N and N m.
    known : numpy.ndarray
        (m, 6) the load of everything held fixed (the base part, bodies not fitted).
    prior : numpy.ndarray
        (p,) prior parameters.
    prior_bias : numpy.ndarray
        (6,) prior bias (for the "before" figures only: the fit's bias is free).
    noise : numpy.ndarray
        (6,) the sensor's noise, N and N m: the first weights, and the floor of the
        residual's scale (a residual below the noise is luck, not precision).
    prior_std : float
        The prior's uncertainty, fraction of the parameter scale.
    min_mass : float
        Mass scale floor, kg (a payload whose prior is none).
    config : IdentificationConfig
        Huber threshold, iterations.

    Raises
    ------
    IdentificationError
        The motion determines none of the parameters.

    """
    m, _, p = regressor.shape
    scales = _scales(prior, max(min_mass, 1e-6))
    scaled = regressor * scales                                   # (m, 6, p)
    target = wrenches - known - regressor @ prior                 # (m, 6): Y Δ + b
    before = target - prior_bias
    residual = target - np.median(target, axis=0)
    delta = np.zeros(p)
    noise = np.maximum(np.asarray(noise, dtype=float), 1e-9)
    sigma = noise
    stiffness = 1.0 / prior_std ** 2
    for _ in range(config.iterations):
        weights = _huber(residual, sigma, config.huber) / sigma ** 2   # (m, 6)
        new_delta, bias, basis, singular, information = _solve(scaled, target, weights,
                                                               stiffness)
        residual = target - scaled @ new_delta - bias
        converged = np.max(np.abs(new_delta - delta)) < 1e-5
        delta = new_delta
        sigma = np.maximum(_robust_sigma(residual), noise)
        if converged:
            break
    if basis.shape[1] == 0:
        raise IdentificationError('the motion determines none of the parameters (does the '
                                  'robot move?)')
    parameters = prior + scales * delta
    projected = any(_pseudo_inertia_margin(theta) < 1e-9
                    for theta in parameters.reshape(-1, BODY_PARAMETERS))
    if projected:
        parameters = _project(prior, scales, delta, information, stiffness)
        delta = (parameters - prior) / scales
        bias = _bias(scaled, target, weights, delta)
        residual = target - scaled @ delta - bias
    determined = np.sum(basis ** 2, axis=1)
    return Fit(parameters=parameters, prior=prior, bias=bias, identified=basis.shape[1],
               condition=float(singular.max() / singular.min()), determined=determined,
               rms_before=np.sqrt(np.mean(before ** 2, axis=0)),
               rms_after=np.sqrt(np.mean(residual ** 2, axis=0)),
               noise=_robust_sigma(residual), samples=m,
               physical_projection=projected)


def _robust_sigma(residual: np.ndarray) -> np.ndarray:
    """Per-axis standard deviation from the median absolute deviation (floored)."""
    centred = residual - np.median(residual, axis=0)
    sigma = 1.4826 * np.median(np.abs(centred), axis=0)
    return np.maximum(sigma, 1e-9 + 1e-6 * np.sqrt(np.mean(centred ** 2, axis=0)))


def _huber(residual: np.ndarray, sigma: np.ndarray, k: float) -> np.ndarray:
    magnitude = np.abs(residual) / sigma
    return np.where(magnitude <= k, 1.0, k / np.maximum(magnitude, 1e-300))


def _normal_equations(scaled, target, weights):
    """Weighted normal equations with the bias eliminated (its Schur complement)."""
    m, _, p = scaled.shape
    rows = scaled.reshape(m * 6, p)
    w = weights.reshape(-1)
    z = target.reshape(-1)
    # The bias columns: one per axis; their blocks of the normal equations are sums.
    w_axis = weights.sum(axis=0)                                   # (6,)
    cross = np.einsum('ka,kap->ap', weights, scaled)               # (6, p)
    nyy = rows.T @ (rows * w[:, None])
    ry = rows.T @ (w * z)
    rc = np.einsum('ka,ka->a', weights, target)
    information = nyy - cross.T @ (cross / w_axis[:, None])
    reduced = ry - cross.T @ (rc / w_axis)
    return information, reduced, w_axis, cross, rc


def _bias(scaled, target, weights, delta):
    """Return the best bias for given parameters: the per-axis weighted mean residual."""
    return np.einsum('ka,ka->a', weights, target - scaled @ delta) / weights.sum(axis=0)


def _solve(scaled, target, weights, stiffness):
    """Ridge step toward the prior; returns Δ, bias, identified basis and its singulars."""
    information, reduced, _, _, _ = _normal_equations(scaled, target, weights)
    eigenvalues, vectors = np.linalg.eigh(information)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    delta = vectors @ ((vectors.T @ reduced) / (eigenvalues + stiffness))
    bias = _bias(scaled, target, weights, delta)
    keep = eigenvalues > stiffness
    return (delta, bias, vectors[:, keep], np.sqrt(eigenvalues[keep]),
            (information, reduced))


def _project(prior, scales, delta, information, stiffness):
    """
    Refit over realizable bodies (log-Cholesky parameters), the same objective.

    Data and prior weigh as in the linear step, so what realizability needs moves where it
    costs least: mostly the directions the data leave to the prior.
    """
    from scipy.linalg import block_diag
    from scipy.optimize import least_squares

    matrix, reduced = information
    p = len(prior)
    # ||rows Δ - wanted||^2 = Δ' (N + k I) Δ - 2 r' Δ + const, N = matrix, k = stiffness.
    upper = np.linalg.cholesky(matrix + stiffness * np.eye(p)).T
    rows = upper / scales
    wanted = np.linalg.solve(upper.T, reduced)

    def residuals(phi):
        return rows @ (_from_log_cholesky(phi) - prior) - wanted

    def jacobian(phi):
        return rows @ block_diag(*[pin.LogCholeskyParameters(x).calculateJacobian()
                                   for x in phi.reshape(-1, BODY_PARAMETERS)])

    start = prior + scales * delta
    phi0 = np.concatenate([_log_cholesky(theta)
                           for theta in start.reshape(-1, BODY_PARAMETERS)])
    solution = least_squares(residuals, phi0, jac=jacobian, method='trf', max_nfev=500)
    return _from_log_cholesky(solution.x)


def body_in_link_frame(theta: np.ndarray, joint_M_link: pin.SE3) -> RigidBody:
    """
    Turn joint-frame parameters into a params file's body (its link frame, about its CoM).

    Parameters
    ----------
    theta : numpy.ndarray
        (10,) dynamic parameters in the joint frame.
    joint_M_link : pinocchio.SE3
        The link frame (the params file's) in the joint frame.

    """
    inertia = joint_M_link.actInv(pin.Inertia.FromDynamicParameters(theta))
    return RigidBody(mass=float(inertia.mass), com=np.asarray(inertia.lever).copy(),
                     inertia=np.asarray(inertia.inertia).copy())


def inertia_values(tensor: np.ndarray) -> list:
    """Return a 3x3 inertia as the params file's (ixx, ixy, ixz, iyy, iyz, izz)."""
    return [float(tensor[0, 0]), float(tensor[0, 1]), float(tensor[0, 2]),
            float(tensor[1, 1]), float(tensor[1, 2]), float(tensor[2, 2])]


def parameter_labels(bodies: Sequence[str]) -> Tuple[str, ...]:
    """Return a label per parameter, e.g. ``'link 2 m c_x'``, for the given body names."""
    return tuple(f'{body} {name}' for body in bodies for name in PARAMETER_NAMES)


def at_prior(fit: Fit, labels: Sequence[str], threshold: float = 0.05
             ) -> Tuple[Tuple[str, ...], Tuple[str, ...]]:
    """
    Split the parameters the motion left undetermined from those it determined in part.

    Returns
    -------
    (tuple of str, tuple of str)
        Labels of parameters that stayed at the prior (determined fraction below
        ``threshold``), and of those determined only in combination with others.

    """
    stayed = tuple(label for label, f in zip(labels, fit.determined) if f < threshold)
    partly = tuple(label for label, f in zip(labels, fit.determined)
                   if threshold <= f < 1.0 - threshold)
    return stayed, partly


def identify_links(dynamics: RobotDynamics, motion: Motion, prior_bias: np.ndarray,
                   config: IdentificationConfig = IdentificationConfig()
                   ) -> Tuple[Fit, Tuple[RigidBody, ...]]:
    """
    Identify every followed link's parameters and the bias; the payload held as given.

    Bodies the detector does not follow (a gripper's fingers held at zero) keep their
    values.

    Returns
    -------
    (Fit, tuple of RigidBody)
        The fit, and the links in their ``links.*`` frames (D-H frame {i}, or the URDF
        joint's child link).

    """
    regressor = SensorRegressor(dynamics)
    matrix = regressor.matrix(motion.q, motion.dq, motion.ddq)
    columns = regressor.link_columns
    own = regressor.link_parameters()
    known = regressor.constant_load() + matrix @ regressor.parameters() \
        - matrix[:, :, columns] @ own
    fit = identify(matrix[:, :, columns], motion.wrenches, known, own, prior_bias,
                   motion.noise, config.prior_std, config=config)
    links = tuple(body_in_link_frame(theta, frame) for theta, frame in zip(
        fit.parameters.reshape(-1, BODY_PARAMETERS), dynamics.description.joint_M_links))
    return fit, links


def identify_payload(dynamics: RobotDynamics, motion: Motion, prior_bias: np.ndarray,
                     config: IdentificationConfig = IdentificationConfig()
                     ) -> Tuple[Fit, RigidBody]:
    """
    Identify the payload and the bias; the robot's own links held as given.

    Returns
    -------
    (Fit, RigidBody)
        The fit, and the payload in the last link's ``links.*`` frame.

    """
    regressor = SensorRegressor(dynamics)
    matrix = regressor.matrix(motion.q, motion.dq, motion.ddq)
    columns = regressor.columns(dynamics.link_joints[-1])
    prior = np.asarray(dynamics.payload_parameters, dtype=float)
    known = regressor.constant_load() + matrix @ regressor.parameters() \
        - matrix[:, :, columns] @ prior
    fit = identify(matrix[:, :, columns], motion.wrenches, known, prior, prior_bias,
                   motion.noise, config.payload_prior_std, min_mass=1.0, config=config)
    return fit, body_in_link_frame(fit.parameters, dynamics.description.joint_M_links[-1])
