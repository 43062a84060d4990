"""
Tests of collision_detector.joint_state: name matching, interpolation and the q̈ estimates.

Every motion here is analytic (polynomials, sinusoids, q̇ integrated exactly from a
piecewise-constant jerk), so the state the buffer should answer is known exactly at any
stamp. The causal bound is checked against the truth (it must never be exceeded by a
motion within the jerk bound) and shown tight (a jerk shaped against the estimate's kernel
attains it); the noise figures come from least-squares theory.
"""

import math

from collision_detector import joint_state
from collision_detector.joint_state import derive_windows
from collision_detector.joint_state import fit_weights
from collision_detector.joint_state import jerk_gain
from collision_detector.joint_state import JointStateBuffer
from collision_detector.joint_state import JointStateConfig
from collision_detector.joint_state import step_shapes
from collision_detector.joint_state import velocity_noise
from collision_detector.sim.trajectory import faster_cycle
import numpy as np
import pytest

NAMES = ('j1', 'j2', 'j3')
T0 = 100.0
EPOCH = 1.8e9  # a wall-clock stamp of 2027: float64 resolves 2.4e-7 s there
H = 0.002  # 500 Hz
V0 = np.array([0.3, -0.2, 0.05])
Q0 = np.array([0.1, -0.4, 1.2])
A = np.array([0.3491, 0.1746, -0.4363])
HISTORY = 25
WARM_UP_REASON = 'joint-state history warming up (q̈ not yet bounded)'


def _quadratic(t, start=T0):
    tau = t - start
    return Q0 + V0 * tau + 0.5 * A * tau * tau, V0 + A * tau


def _feed(buffer, motion, count, velocities=True, start=T0, period=H):
    stamps = start + period * np.arange(count)
    for t in stamps:
        q, dq = motion(t)
        assert buffer.add(t, NAMES, q, dq if velocities else ()) is None
    return stamps


class _JerkMotion:
    """
    One joint whose jerk is piecewise constant on a fine grid: q, q̇, q̈ integrated exactly.

    Parameters
    ----------
    jerks : numpy.ndarray
        (m,) jerk on each cell of ``step`` s from ``start``, rad/s^3.

    """

    def __init__(self, jerks, step, start, q0=0.2, v0=0.1, a0=-0.3):
        self.jerks, self.step, self.start = np.asarray(jerks, dtype=float), step, start
        # State at each cell's start, integrated cell by cell in closed form.
        a = a0 + np.concatenate(([0.0], np.cumsum(self.jerks * step)))
        v = np.empty_like(a)
        q = np.empty_like(a)
        v[0], q[0] = v0, q0
        for k, jerk in enumerate(self.jerks):
            v[k + 1] = v[k] + a[k] * step + 0.5 * jerk * step ** 2
            q[k + 1] = q[k] + v[k] * step + 0.5 * a[k] * step ** 2 + jerk * step ** 3 / 6.0
        self.q, self.v, self.a = q, v, a

    def __call__(self, t):
        k = min(max(int((t - self.start) // self.step), 0), len(self.jerks) - 1)
        u, jerk = (t - self.start) - k * self.step, self.jerks[k]
        return (self.q[k] + self.v[k] * u + 0.5 * self.a[k] * u * u + jerk * u ** 3 / 6.0,
                self.v[k] + self.a[k] * u + 0.5 * jerk * u * u,
                self.a[k] + jerk * u)


def _run_one_joint(motion, stamps, noise=0.0, seed=0, config=JointStateConfig()):
    """Feed one joint live; return the truth, the causal estimate and its bound per sample."""
    rng = np.random.default_rng(seed)
    buffer = JointStateBuffer(['j'], config)
    rows = []
    for t in stamps:
        q, dq, ddq = motion(t)
        assert buffer.add(t, ['j'], [q], [dq + noise * rng.standard_normal()]) is None
        state, _ = buffer.causal()
        if state is not None:
            rows.append((ddq, state.ddq[0], state.ddq_uncertainty[0]))
    return buffer, np.array(rows)


def test_names_in_any_order_and_extra_joints_map_by_name():
    buffer = JointStateBuffer(NAMES)
    rng = np.random.default_rng(1)
    for k in range(HISTORY):
        t = T0 + H * k
        q, dq = _quadratic(t)
        names = ['extra_a', 'j1', 'j2', 'j3', 'extra_b']
        values = {'extra_a': (99.0, -7.0), 'extra_b': (-5.0, 3.0)}
        values.update({name: (q[i], dq[i]) for i, name in enumerate(NAMES)})
        order = rng.permutation(len(names))
        names = [names[i] for i in order]
        assert buffer.add(t, names, [values[n][0] for n in names],
                          [values[n][1] for n in names]) is None
    stamp = T0 + H * (HISTORY - 1)
    state, reason = buffer.state_at(stamp)
    assert reason is None
    q, dq = _quadratic(stamp)
    np.testing.assert_allclose(state.q, q, atol=1e-12)
    np.testing.assert_allclose(state.dq, dq, atol=1e-12)
    np.testing.assert_allclose(state.ddq, A, atol=1e-6)


def test_weights_and_jerk_gain_match_hand_worked_cases():
    # Three samples h apart ending at 0: the least-squares slope is (v0 - v_-2h) / 2h.
    h = 0.01
    offsets = np.array([-2 * h, -h, 0.0])
    weights = fit_weights(offsets, 1)
    np.testing.assert_allclose(weights[1], [-1 / (2 * h), 0.0, 1 / (2 * h)], atol=1e-9)
    # Its kernel K(s) = -(s + 2h) / 2h on [-2h, 0] (the middle weight is zero): ∫|K| = h,
    # the lag of a slope centred h back under a constant jerk.
    assert jerk_gain(offsets, weights[1]) == pytest.approx(h, rel=1e-12)
    # Centred symmetric slope over -h, 0, h: K = (s + h) / 2h on [-h, 0] and its mirror,
    # ∫|K| = h / 2.
    offsets = np.array([-h, 0.0, h])
    assert jerk_gain(offsets, fit_weights(offsets, 2)[1]) == pytest.approx(h / 2, rel=1e-12)


@pytest.mark.parametrize('order', [1, 2])
def test_jerk_bound_is_attained_by_the_jerk_shaped_against_the_kernel(order):
    # The jerk J sign K(s) (K the causal estimate's Peano kernel) makes the estimate err by
    # exactly J ∫|K|; integrated here on a grid 200 times finer than the samples.
    h, count, jerk_bound = 0.002, 7, 20.0
    offsets = -h * np.arange(count)[::-1]
    weights = fit_weights(offsets, order)[1]
    fine = 200
    cells = (np.arange((count - 1) * fine) + 0.5) * (h / fine) - (count - 1) * h
    kernel = np.array([np.sum(weights * np.maximum(s - offsets, 0.0)) for s in cells])
    motion = _JerkMotion(jerk_bound * np.sign(kernel), h / fine, -(count - 1) * h)
    samples = np.array([motion(t)[1] for t in offsets])
    error = weights @ samples - motion(0.0)[2]
    assert abs(error) == pytest.approx(jerk_bound * jerk_gain(offsets, weights), rel=1e-3)


@pytest.mark.parametrize('start', [T0, EPOCH])
@pytest.mark.parametrize('rate', [50.0, 125.0, 500.0, 1000.0])
def test_causal_bound_is_never_exceeded_by_motions_within_the_jerk_bound(start, rate):
    # Random jerk, piecewise constant over 1-20 ms cells, within ±max_jerk; encoder-grade
    # noise. The bound (J ∫|K| + 3σ‖w‖) must hold at every sample.
    config = JointStateConfig()
    rng = np.random.default_rng(int(rate))
    cells = rng.uniform(0.001, 0.02, 400)
    jerks = np.repeat(rng.uniform(-1.0, 1.0, 400) * config.max_jerk,
                      np.maximum((cells / 1e-4).astype(int), 1))
    motion = _JerkMotion(jerks, 1e-4, start)
    stamps = start + np.arange(int(3.0 * rate)) / rate
    stamps = stamps[stamps < start + jerks.size * 1e-4]
    buffer, rows = _run_one_joint(motion, stamps, noise=2e-5, seed=int(rate))
    truth, estimate, bound = rows.T
    error = np.abs(estimate - truth)
    assert np.all(error <= bound), (np.max(error - bound), buffer.windows)
    # Not vacuous: the motion uses a fair part of the bound.
    assert np.max(error / bound) > 0.3


def test_causal_estimate_is_exact_for_constant_acceleration_and_lags_a_constant_jerk():
    config = JointStateConfig()
    jerk = 0.7 * config.max_jerk
    motion = _JerkMotion(np.full(2000, jerk), 1e-4, T0)
    buffer, rows = _run_one_joint(motion, T0 + H * np.arange(90))
    windows = buffer.windows
    truth, estimate, bound = rows.T
    # A linear fit of q̇ over n samples h apart is q̈ at the window's centre: the jerk's
    # lag of (n - 1) h / 2; the quadratic fit has none.
    lag = 0.0 if windows.causal_order == 2 else 0.5 * (windows.causal_samples - 1) * H
    np.testing.assert_allclose(truth - estimate, jerk * lag, atol=1e-9)
    assert np.all(np.abs(truth - estimate) <= bound)
    buffer, rows = _run_one_joint(_JerkMotion(np.zeros(2000), 1e-4, T0), T0 + H * np.arange(60))
    np.testing.assert_allclose(rows[:, 1], rows[:, 0], atol=1e-9)


def test_derived_windows_follow_the_rate_and_the_noise():
    config = JointStateConfig()
    windows = {rate: derive_windows(1.0 / rate, np.full(3, 2e-4), config)
               for rate in (50.0, 100.0, 125.0, 250.0, 500.0, 1000.0)}
    # A slow stream needs a longer look-ahead: at least two samples on each side.
    assert windows[50.0].lookahead == pytest.approx(0.04)
    assert windows[100.0].lookahead > windows[500.0].lookahead > windows[1000.0].lookahead
    assert windows[1000.0].lookahead < 0.02
    for rate, chosen in windows.items():
        assert chosen.lookahead * rate >= config.min_side_samples - 1e-9
        # Its noise (least squares) is within the target, unless the limit stopped it.
        offsets = np.arange(-round(chosen.lookahead * rate), round(chosen.lookahead * rate) + 1)
        slope = fit_weights(offsets / rate, 2)[1]
        stopped = chosen.lookahead + 1.0 / rate > config.max_lookahead + 1e-9
        assert 2e-4 * np.linalg.norm(slope) <= config.settled_noise or stopped
    # More noise: longer windows, a larger bound; more jerk: a shorter causal window.
    quiet = derive_windows(0.002, np.full(3, 2e-5), config)
    noisy = derive_windows(0.002, np.full(3, 2e-3), config)
    assert quiet.causal_samples < windows[500.0].causal_samples < noisy.causal_samples
    assert quiet.lookahead < windows[500.0].lookahead < noisy.lookahead
    assert quiet.causal_bound < windows[500.0].causal_bound < noisy.causal_bound
    jerky = derive_windows(0.002, np.full(3, 2e-4), JointStateConfig(max_jerk=200.0))
    assert jerky.causal_samples < windows[500.0].causal_samples
    # The chosen causal window's bound is the least among all candidate windows.
    for order in (1, 2):
        for count in range(order + 2, config.max_causal_samples + 1):
            offsets = -0.002 * np.arange(count)[::-1]
            slope = fit_weights(offsets, order)[1]
            bound = (config.max_jerk * jerk_gain(offsets, slope)
                     + 3.0 * 2e-4 * np.linalg.norm(slope))
            assert bound >= windows[500.0].causal_bound - 1e-12


@pytest.mark.parametrize('midpoint', [False, True])
def test_velocity_noise_is_measured_through_the_motion(midpoint):
    rng = np.random.default_rng(7)
    t = np.arange(400) * H
    smooth = 0.8 * np.sin(2.4 * t)[:, None] * np.ones(3)
    if midpoint:
        sigma_q = np.array([1e-6, 3e-6, 1e-5])
        positions = -0.8 / 2.4 * np.cos(2.4 * t)[:, None] + sigma_q * rng.standard_normal((400, 3))
        values = np.diff(positions, axis=0) / H
        expected = math.sqrt(2.0) * sigma_q / H
    else:
        expected = np.array([1e-4, 2e-4, 1e-3])
        values = smooth + expected * rng.standard_normal((400, 3))
    np.testing.assert_allclose(velocity_noise(values, midpoint), expected, rtol=0.2)


@pytest.mark.parametrize('start', [T0, EPOCH])
def test_centred_estimate_is_exact_for_a_constant_jerk_and_its_noise_matches_theory(start):
    # q cubic (constant jerk): the centred quadratic fit of q̇ is exact at its centre.
    coefficients = np.array([[0.1, 0.3, 0.2, -2.5], [-0.4, -0.2, 0.1, 3.0],
                             [1.2, 0.05, -0.2, 1.6]])

    def cubic(t):
        tau = t - start
        powers = tau ** np.arange(4)
        q = coefficients @ powers
        dq = coefficients[:, 1:] @ (np.arange(1, 4) * powers[:3])
        ddq = coefficients[:, 2:] @ (np.array([2.0, 6.0]) * powers[:2])
        return q, dq, ddq

    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=512))
    stamps = start + H * np.arange(200)
    for t in stamps:
        q, dq, _ = cubic(t)
        assert buffer.add(t, NAMES, q, dq) is None
    tolerance = 1e-6 if start == T0 else 2e-3  # epoch: stamp rounding on a moving q̇
    for t in stamps[20:-20:7]:
        state, reason = buffer.state_at(float(t), centred=True)
        assert reason is None
        np.testing.assert_allclose(state.ddq, cubic(t)[2], atol=tolerance)
        assert np.all(np.abs(state.ddq - cubic(t)[2]) <= state.ddq_uncertainty + 1e-9)

    sigma = 2e-4
    rng = np.random.default_rng(5)
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=4000))
    stamps = start + H * np.arange(2500)
    for t in stamps:
        q, dq = _quadratic(t, start)
        assert buffer.add(t, NAMES, q, dq + sigma * rng.standard_normal(3)) is None
    lookahead = buffer.lookahead
    side = round(lookahead / H)
    theory = sigma * np.linalg.norm(fit_weights(H * np.arange(-side, side + 1), 2)[1])
    assert theory <= JointStateConfig().settled_noise
    errors = np.array([buffer.state_at(float(t), centred=True)[0].ddq - A
                       for t in stamps[40:-40]])
    measured = np.std(errors, axis=0)
    assert np.all(measured < 1.3 * theory) and np.all(measured > theory / 1.3)
    assert np.all(np.abs(np.mean(errors, axis=0)) < 0.2 * theory)
    # Smooth motion: no step is proven absent, so the bound covers at every stamp the
    # largest step the noise could hide: about 1.5 times the noise's 3σ‖w‖, and it holds.
    bounds = np.array([buffer.state_at(float(t), centred=True)[0].ddq_uncertainty
                       for t in stamps[40:-40]])
    ratio = np.median(bounds, axis=0) / (3.0 * theory)
    assert np.all(ratio > 1.2) and np.all(ratio < 1.9)
    assert np.mean(np.abs(errors) > bounds) < 0.003


_REGULAR = H * np.arange(-10.0, 11.0)
# Stamps jittered by up to a fifth of a period, one sample dropped, the stamp on a sample.
_JITTERED = np.delete(np.where(np.arange(21) == 10, 0.0, _REGULAR + H * np.random.default_rng(
    3).uniform(-0.2, 0.2, 21)), 13)


@pytest.mark.parametrize('offsets, used', [
    (_REGULAR, slice(None)), (H * np.arange(-9.5, 10.0), slice(None)),
    (_JITTERED, slice(None)),
    (H * np.arange(-20.0, 11.0), slice(10, None))])
def test_jerk_step_shapes_cover_the_error_of_a_step_anywhere_in_the_window(offsets, used):
    # q̇ = ½ (t - t0)₊² (a unit step of the jerk at t0; the quadratic part is fitted
    # exactly): the centred slope errs by w·v - (-t0)₊, and the largest single-step
    # explanation of the residual must reach it wherever t0 lies. Last case: the steps
    # seen over a look-ahead more of the past than the estimate's window.
    slope = np.zeros(offsets.size)
    slope[used] = fit_weights(offsets[used], 2)[1]
    shapes, gains = step_shapes(offsets, slope)
    np.testing.assert_allclose(shapes @ np.vander(offsets, 3, increasing=True), 0.0,
                               atol=1e-13)
    inside = offsets[used]
    covered = []
    for t0 in np.linspace(inside.min(), inside.max(), 1601):
        samples = 0.5 * np.maximum(offsets - t0, 0.0) ** 2
        error = slope @ samples - max(-t0, 0.0)
        explained = np.max(np.abs(gains * (shapes @ samples)))
        assert explained >= abs(error) * (1.0 - 1e-9) - 1e-15
        covered.append(explained / abs(error) if abs(error) > 1e-12 else 1.0)
    assert min(covered) < 1.0 + 1e-6  # attained: not a loose bound
    # A constant snap (q̇ cubic) is covered as well.
    cubic = offsets ** 3 / 6.0
    assert np.max(np.abs(gains * (shapes @ cubic))) >= abs(slope @ cubic)


def _ramps_run(velocity_noise_, config, seed=1, velocities=True):
    """Run the seed's cycle at 3x (ramps of 50 ms, jerk up to 52 rad/s^3); errors, bounds."""
    cycle = faster_cycle(3.0)
    rng = np.random.default_rng(seed)
    buffer = JointStateBuffer(NAMES, config)
    stamps = T0 + H * np.arange(int(cycle.period / H) + 40)
    for t in stamps:
        q, dq, _ = cycle.state(t - T0)
        noisy = dq + velocity_noise_ * rng.standard_normal(3)
        assert buffer.add(t, NAMES, q, noisy if velocities else ()) is None
    truth, states = [], []
    for t in stamps[60:-30]:
        state, reason = buffer.state_at(float(t), centred=True)
        assert reason is None
        truth.append(cycle.state(t - T0)[2])
        states.append(state)
    errors = np.abs(np.array([s.ddq for s in states]) - np.array(truth))
    return errors, np.array([s.ddq_uncertainty for s in states])


@pytest.mark.parametrize('side, velocities', [(2, True), (10, True), (10, False)])
def test_centred_bound_holds_at_every_stamp_through_acceleration_ramps(side, velocities):
    # Exact q̇ (or positions), so the bound is all systematic: a jerk step at every ramp
    # corner errs by up to 0.2 rad/s² over ±20 ms, and the bound must cover it at every
    # stamp (the oracle: the cycle's analytic q̈) while staying tight.
    config = JointStateConfig(capacity=4096, min_side_samples=side)
    errors, bounds = _ramps_run(0.0, config, velocities=velocities)
    assert errors.max() > (0.15 if side == 10 else 0.03)
    assert np.all(errors <= bounds + 1e-9)
    assert np.max(errors / (bounds + 1e-12)) > 0.75


def test_centred_bound_through_acceleration_ramps_with_encoder_noise():
    # σ 2e-4 rad/s: every corner is covered whether its evidence stands out of the noise
    # or not (the earlier bound, noise only below 2.5σ of evidence: exceeded at 0.2 % of
    # the stamps, by up to 1.5 times; noise only: at 60 % near a corner, up to 7 times).
    errors, bounds = _ramps_run(2e-4, JointStateConfig(capacity=4096))
    ratio = errors / bounds
    assert np.mean(ratio > 1.0) < 0.001
    assert 0.5 < ratio.max() < 1.2


def _corners_run(jerk, ramp, seed, config, seconds=6.0):
    """
    One joint, q̈ ramps of ``ramp`` s at ±``jerk`` between holds as long, σ 2e-4 rad/s.

    Every corner is a step of the jerk by ``jerk`` rad/s³, a third of a sample off the
    stamps; returns |error| / bound of the centred estimate at every settled stamp.
    """
    cells = int(round(ramp / 1e-4))
    pattern = np.concatenate([np.full(cells, jerk), np.zeros(cells), np.full(cells, -jerk),
                              np.zeros(cells)])
    motion = _JerkMotion(np.tile(pattern, int(seconds / (4.0 * ramp)) + 1), 1e-4,
                         T0 - H / 3.0, a0=0.0)
    rng = np.random.default_rng(seed)
    buffer = JointStateBuffer(['j'], config)
    stamps = T0 + H * np.arange(int(seconds / H))
    for t in stamps:
        q, dq, _ = motion(t)
        assert buffer.add(t, ['j'], [q], [dq + 2e-4 * rng.standard_normal()]) is None
    ratios = []
    for t in stamps[100:-30]:
        state, reason = buffer.state_at(float(t), centred=True)
        assert reason is None
        ratios.append(abs(state.ddq[0] - motion(t)[2]) / state.ddq_uncertainty[0])
    return np.array(ratios)


@pytest.mark.parametrize('jerk, ramp', [(4.0, 0.15), (8.0, 0.15), (12.0, 0.15), (8.0, 0.05),
                                        (40.0, 0.05)])
def test_centred_bound_covers_faint_corners_the_noise_hides(jerk, ramp):
    # Corners of 4-12 rad/s³ stand only 1-6σ out of the encoder noise: a bound that takes
    # a step only once its evidence is seen (the earlier one, from 2.5σ) was exceeded at
    # 1-5 % of the stamps, by up to 2.9 times. The oracle: the motion's analytic q̈.
    config = JointStateConfig(capacity=4096)
    ratios = np.concatenate([_corners_run(jerk, ramp, seed, config) for seed in range(2)])
    assert np.mean(ratios > 1.0) < 0.003
    assert 0.5 < ratios.max() < 1.2


def test_history_scan_is_not_trusted_across_a_second_corner():
    # 50 ms ramps: the history scan's older samples span the ramp's other corner, and its
    # quadratic no longer holds there. Trusted anyway, its bound falls short by up to 4.6
    # times; the older samples' own step evidence is what sets it aside.
    trusting = JointStateConfig(capacity=4096, history_evidence=math.inf)
    ratios = _corners_run(40.0, 0.05, 0, trusting)
    assert np.mean(ratios > 1.0) > 0.02 and ratios.max() > 2.0
    assert _corners_run(40.0, 0.05, 0, JointStateConfig(capacity=4096)).max() < 1.2


def test_causal_estimate_waits_for_the_noise_estimate_and_its_window():
    for velocities in (True, False):
        buffer = JointStateBuffer(NAMES)
        ready = None
        for k in range(30):
            t = T0 + H * k
            q, dq = _quadratic(t)
            assert buffer.add(t, NAMES, q, dq if velocities else ()) is None
            state, reason = buffer.state_at(t)
            if k < (2 if velocities else 3):
                assert reason == 'no joint states yet'
            elif buffer.windows is None:
                assert reason == WARM_UP_REASON
            elif reason is None and ready is None:
                ready = k
                np.testing.assert_allclose(state.ddq, A, atol=1e-6)
        # Eight q̇ samples measure the noise (zero here: the shortest window serves).
        assert ready == (7 if velocities else 8)


@pytest.mark.parametrize('velocities', [True, False])
def test_constant_acceleration_extrapolation_and_both_ddq_estimates(velocities):
    config = JointStateConfig()
    buffer = JointStateBuffer(NAMES, config)
    stamps = _feed(buffer, _quadratic, 60, velocities=velocities)
    for ahead in (0.0003, 0.0011, 0.004, 0.6 * config.timeout):
        stamp = stamps[-1] + ahead
        state, reason = buffer.state_at(stamp)
        assert reason is None
        q, dq = _quadratic(stamp)
        np.testing.assert_allclose(state.ddq, A, atol=1e-6)
        np.testing.assert_allclose(state.dq, dq, atol=1e-8)
        np.testing.assert_allclose(state.q, q, atol=1e-9)
        # Holding q̈ errs by at most max_jerk × age: the bound says so.
        assert np.all(state.ddq_uncertainty >= config.max_jerk * ahead)
    stamp = stamps[30] + 0.0007
    assert buffer.covers(stamp)
    state, reason = buffer.state_at(stamp, centred=True)
    assert reason is None
    np.testing.assert_allclose(state.ddq, A, atol=1e-6)
    np.testing.assert_allclose(state.dq, _quadratic(stamp)[1], atol=1e-9)
    np.testing.assert_allclose(state.q, _quadratic(stamp)[0], atol=1e-12)
    late = stamps[-1] - 0.5 * buffer.lookahead
    assert not buffer.covers(late)
    assert buffer.state_at(late, centred=True)[0] is None


def test_positions_only_recover_velocity_and_acceleration_of_quadratic_motion():
    buffer = JointStateBuffer(NAMES)
    stamps = _feed(buffer, _quadratic, 40, velocities=False)
    for stamp in np.linspace(stamps[12], stamps[-1] + 0.003, 37):
        for centred in (False, True):
            if centred and not buffer.covers(stamp):
                continue
            state, reason = buffer.state_at(stamp, centred=centred)
            assert reason is None
            q, dq = _quadratic(stamp)
            np.testing.assert_allclose(state.dq, dq, atol=1e-8)
            np.testing.assert_allclose(state.ddq, A, atol=1e-6)
            if stamp > stamps[-1] or centred:
                np.testing.assert_allclose(state.q, q, atol=1e-9)


def test_q_interpolation_is_exact_for_linear_motion():
    buffer = JointStateBuffer(NAMES)
    rng = np.random.default_rng(2)
    stamps = T0 + np.cumsum(rng.uniform(0.001, 0.004, 40))

    def linear(t):
        return Q0 + V0 * (t - T0), V0

    for t in stamps:
        assert buffer.add(t, NAMES, *linear(t)) is None
    checked = 0
    for stamp in rng.uniform(stamps[0], stamps[-1], 80):
        for centred in (False, True):
            state, reason = buffer.state_at(stamp, centred=centred)
            if centred and reason is not None:
                continue  # too near an end for a centred window
            assert reason is None
            checked += centred
            np.testing.assert_allclose(state.q, linear(stamp)[0], atol=1e-12)
            np.testing.assert_allclose(state.dq, V0, atol=1e-12)
            np.testing.assert_allclose(state.ddq, 0.0, atol=1e-9)
    assert checked > 40


def _bad_messages(q, dq):
    return {
        'missing joint': (['j1', 'j3'], [q[0], q[2]], [dq[0], dq[2]]),
        'length mismatch': (list(NAMES), list(q[:2]), list(dq)),
        'duplicate names': (['j1', 'j2', 'j3', 'j2'], list(q) + [q[1]], list(dq) + [dq[1]]),
        'nan position': (list(NAMES), [q[0], math.nan, q[2]], list(dq)),
        'inf position': (list(NAMES), [q[0], q[1], math.inf], list(dq)),
        'no names': ([], [], []),
    }


@pytest.mark.parametrize('case', sorted(_bad_messages(Q0, V0)))
def test_bad_message_is_reported_and_not_stored(case):
    buffer = JointStateBuffer(NAMES)
    stamps = _feed(buffer, _quadratic, HISTORY)
    t = stamps[-1] + H
    q, dq = _quadratic(t)
    names, positions, velocities = _bad_messages(q, dq)[case]
    problem = buffer.add(t, names, positions, velocities)
    assert isinstance(problem, str) and problem
    assert buffer.latest_stamp == stamps[-1]
    # Not stored: the same stamp is still free, and the state there is still extrapolated
    # from the good samples (a stored NaN or wrong value would show).
    state, reason = buffer.state_at(t)
    assert reason is None
    np.testing.assert_allclose(state.q, q, atol=1e-12)
    assert buffer.add(t, NAMES, q, dq) is None
    assert buffer.latest_stamp == t


def test_an_empty_first_message_is_refused_and_the_next_good_one_stored():
    buffer = JointStateBuffer(NAMES)
    problem = buffer.add(T0, [], [], [])
    assert isinstance(problem, str) and 'j1' in problem
    assert buffer.latest_stamp == -math.inf
    q, dq = _quadratic(T0)
    assert buffer.add(T0, NAMES, q, dq) is None
    assert buffer.latest_stamp == T0


@pytest.mark.parametrize('bad', ['short', 'long', 'nan', 'inf'])
def test_bad_velocities_fall_back_to_positions(bad):
    buffer = JointStateBuffer(NAMES)
    for k in range(HISTORY):
        t = T0 + H * k
        q, dq = _quadratic(t)
        if k % 3 == 1:
            # Garbage velocities: must be ignored and replaced by the positions' derivative.
            velocities = {'short': [5.0, 5.0], 'long': [5.0] * 4,
                          'nan': [5.0, math.nan, 5.0], 'inf': [math.inf, 5.0, 5.0]}[bad]
            problem = buffer.add(t, NAMES, q, velocities)
            assert isinstance(problem, str) and problem
            assert buffer.latest_stamp == t  # positions used
        else:
            assert buffer.add(t, NAMES, q, dq) is None
    for stamp in T0 + np.linspace(3 * H, (HISTORY - 1) * H, 85):
        state, reason = buffer.state_at(stamp)
        assert reason is None
        np.testing.assert_allclose(state.dq, _quadratic(stamp)[1], atol=1e-9)
        assert np.all(np.abs(state.dq) < 1.0)


def test_dq_interpolation_is_exact_for_constant_acceleration():
    buffer = JointStateBuffer(NAMES)
    rng = np.random.default_rng(3)
    stamps = T0 + np.cumsum(rng.uniform(0.001, 0.004, 30))
    for t in stamps:
        assert buffer.add(t, NAMES, *_quadratic(t)) is None
    for stamp in rng.uniform(stamps[0], stamps[-1], 50):
        state, _ = buffer.state_at(stamp)
        np.testing.assert_allclose(state.dq, _quadratic(stamp)[1], atol=1e-12)
        # Linear interpolation of a parabola errs by at most a h² / 8 (h the gap).
        gap = np.max(np.diff(stamps))
        assert np.all(np.abs(state.q - _quadratic(stamp)[0]) <= np.abs(A) * gap ** 2 / 8 + 1e-12)


def test_timeout_and_stamps_before_the_buffer_are_unknown():
    config = JointStateConfig(timeout=0.05)
    buffer = JointStateBuffer(NAMES, config)
    state, reason = buffer.state_at(T0)
    assert state is None and reason
    stamps = _feed(buffer, _quadratic, 20)
    state, reason = buffer.state_at(stamps[-1] + config.timeout - 0.001)
    assert state is not None and reason is None
    state, reason = buffer.state_at(stamps[-1] + config.timeout + 0.001)
    assert state is None and isinstance(reason, str) and reason
    state, reason = buffer.state_at(stamps[0] - 0.001)
    assert state is None and isinstance(reason, str) and reason


def test_memory_is_bounded_and_answers_stay_right():
    capacity = 16
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=capacity))
    lengths = []
    for k in range(10 * capacity):
        t = T0 + H * k
        assert buffer.add(t, NAMES, *_quadratic(t)) is None
        lengths.append((len(buffer._positions.stamps), len(buffer._velocities.stamps),
                        buffer._positions._stamps.size))
        # From 17 samples on (also just after the buffer drops its older half) the
        # velocities reach 32 ms back, past the causal warm-up.
        if k >= 16:
            stamp = t - 0.0013
            state, reason = buffer.state_at(stamp)
            assert reason is None
            np.testing.assert_allclose(state.dq, _quadratic(stamp)[1], atol=1e-9)
            np.testing.assert_allclose(state.ddq, A, atol=1e-6)
            state, _ = buffer.state_at(t - 0.005, centred=True)
            np.testing.assert_allclose(state.ddq, A, atol=1e-6)
    assert max(max(entry) for entry in lengths) <= 2 * capacity
    # The oldest samples are gone: a stamp before what is kept is unknown.
    state, reason = buffer.state_at(T0 + H)
    assert state is None and reason


def test_stamps_that_do_not_increase_are_rejected():
    buffer = JointStateBuffer(NAMES)
    stamps = _feed(buffer, _quadratic, HISTORY)
    for stamp in (stamps[-1], stamps[-1] - 0.0005, stamps[0] - 1.0):
        problem = buffer.add(stamp, NAMES, Q0 + 10.0, V0 + 10.0)
        assert isinstance(problem, str) and problem
        assert buffer.latest_stamp == stamps[-1]
    state, reason = buffer.state_at(stamps[-1])
    assert reason is None
    np.testing.assert_allclose(state.q, _quadratic(stamps[-1])[0], atol=1e-12)
    assert isinstance(buffer.add(math.nan, NAMES, Q0, V0), str)


def test_reset_forgets_everything():
    buffer = JointStateBuffer(NAMES)
    stamps = _feed(buffer, _quadratic, HISTORY)
    assert buffer.state_at(stamps[-1])[1] is None
    buffer.reset()
    assert buffer.latest_stamp == -math.inf
    state, reason = buffer.state_at(stamps[-1])
    assert state is None and reason
    # Time may start over after a reset: earlier stamps are accepted again, and the history
    # before the reset does not count towards the causal warm-up.
    earlier = _feed(buffer, _quadratic, 5, start=T0 - 1.0)
    assert buffer.state_at(earlier[-1]) == (None, WARM_UP_REASON)
    earlier = _feed(buffer, _quadratic, HISTORY - 5, start=earlier[-1] + H)
    state, reason = buffer.state_at(earlier[-1])
    assert reason is None
    np.testing.assert_allclose(state.q, _quadratic(earlier[-1])[0], atol=1e-12)


def test_centred_estimate_across_a_gap_in_the_stream():
    # 14 ms without joint states: windows widen to two samples a side across the gap and
    # the extra look-ahead of the past may be shorter than the estimate's own window;
    # constant acceleration stays exact, with a finite bound.
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=512))
    stamps = np.concatenate((T0 + H * np.arange(60), T0 + H * 66 + H * np.arange(30)))
    for t in stamps:
        q, dq = _quadratic(t)
        assert buffer.add(t, NAMES, q, dq) is None
    for t in stamps[50:75]:
        state, reason = buffer.state_at(float(t), centred=True)
        if state is not None:
            np.testing.assert_allclose(state.ddq, A, atol=1e-6)
            assert np.all(np.isfinite(state.ddq_uncertainty))
        else:
            assert 'look-ahead' in reason


# A real driver's stamps jitter (its update loop, its clock): 1σ of 5, 20 and 50 µs here,
# q and q̇ taken at the jittered, true, times.
JITTERS = (5e-6, 20e-6, 50e-6)


def _jittered(count, jitter, seed, start=T0):
    """Return ``count`` stamps 2 ms apart from ``start``, each off by N(0, jitter) (s)."""
    return start + H * np.arange(count) + np.random.default_rng(seed).normal(0.0, jitter, count)


@pytest.mark.parametrize('jitter', JITTERS)
def test_causal_bound_holds_on_jittered_stamps(jitter):
    # Random jerk within ±max_jerk about a large q̈ (15 rad/s²): a window fitted for the
    # grid and applied to the jittered samples errs by δ q̈, which the bound must cover at
    # every sample (the oracle: the motion's analytic q̈).
    config = JointStateConfig()
    rng = np.random.default_rng(5)
    cells = rng.uniform(0.001, 0.02, 200)
    jerks = np.repeat(rng.uniform(-1.0, 1.0, 200) * config.max_jerk,
                      np.maximum((cells / 1e-4).astype(int), 1))
    motion = _JerkMotion(jerks, 1e-4, T0, a0=15.0)
    stamps = _jittered(int(jerks.size * 1e-4 / H) - 1, jitter, 6)
    buffer, rows = _run_one_joint(motion, stamps[stamps > T0], noise=2e-5, seed=7)
    truth, estimate, bound = rows.T
    error = np.abs(estimate - truth)
    assert np.all(error <= bound), (np.max(error / bound), jitter)
    assert np.max(error / bound) > 0.3


def _jittered_ramps_run(jitter, velocities, seed=2):
    """Run the seed's cycle at 3x on jittered stamps, exact q̇ (or positions); errors, bounds."""
    cycle = faster_cycle(3.0)
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=4096))
    stamps = _jittered(int(cycle.period / H) + 40, jitter, seed)
    for t in stamps:
        q, dq, _ = cycle.state(t - T0)
        assert buffer.add(t, NAMES, q, dq if velocities else ()) is None
    errors, bounds = [], []
    for t in stamps[60:-30]:
        state, reason = buffer.state_at(float(t), centred=True)
        assert reason is None
        errors.append(np.abs(state.ddq - cycle.state(t - T0)[2]))
        bounds.append(state.ddq_uncertainty)
    return np.array(errors), np.array(bounds)


@pytest.mark.parametrize('velocities', [True, False])
@pytest.mark.parametrize('jitter', JITTERS)
def test_centred_bound_holds_through_acceleration_ramps_on_jittered_stamps(jitter, velocities):
    # As on the grid (the ramp corners' jerk steps covered at every stamp), with the
    # timing error of the window fitted for the grid on top.
    errors, bounds = _jittered_ramps_run(jitter, velocities)
    assert np.all(errors <= bounds + 1e-9), (np.max(errors / bounds), jitter)
    assert np.max(errors / bounds) > 0.5


@pytest.mark.parametrize('jitter', (0.0,) + JITTERS)
def test_jittered_stamps_share_the_windows_built_on_the_grid(jitter, monkeypatch):
    # 2 s of 500 Hz joint states with encoder noise, the causal and the centred estimate at
    # every joint state as the predictor asks for them: the fits are built while the
    # history fills and when the stream is measured anew, not per joint state (a geometry
    # key to a thousandth of a period built 1.5 of them per jittered joint state).
    builds = []
    for name in ('fit_weights', '_centred_window'):
        built = getattr(joint_state, name)
        monkeypatch.setattr(joint_state, name,
                            lambda *args, built=built: builds.append(1) or built(*args))
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=4096))
    cycle = faster_cycle(1.0)
    rng = np.random.default_rng(3)
    stamps = _jittered(1000, jitter, 4)
    counted = 0
    for index, t in enumerate(stamps):
        q, dq, _ = cycle.state(t - T0)
        buffer.add(t, NAMES, q + 1e-6 * rng.standard_normal(3),
                   dq + 2e-4 * rng.standard_normal(3))
        state, _ = buffer.causal()
        settled, _ = buffer.state_at(float(stamps[max(index - 12, 0)]), centred=True)
        if index == 250:
            assert state is not None and settled is not None
            counted = len(builds)
    assert len(builds) - counted <= 20, len(builds) - counted
