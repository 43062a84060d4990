"""
Tests of collision_detector.joint_state: name matching, interpolation and the q̈ estimates.

Every motion here is analytic (linear, quadratic, a smooth q̈ ramp), so the state the buffer
should answer is known exactly at any stamp; the noise figures come from least-squares
theory.
"""

import math
from types import SimpleNamespace

from collision_detector.joint_state import JointStateBuffer
from collision_detector.joint_state import JointStateConfig
import numpy as np
import pytest

NAMES = ('j1', 'j2', 'j3')
T0 = 100.0
H = 0.002  # 500 Hz
V0 = np.array([0.3, -0.2, 0.05])
Q0 = np.array([0.1, -0.4, 1.2])
A = np.array([0.3491, 0.1746, -0.4363])
# Samples at 500 Hz that reach well past the causal warm-up (1.5 accel windows = 30 ms).
HISTORY = 25
WARM_UP_REASON = 'joint-state history too short to bound q̈'


def _quadratic(t):
    tau = t - T0
    return Q0 + V0 * tau + 0.5 * A * tau * tau, V0 + A * tau


def _feed(buffer, motion, count, velocities=True, start=T0, period=H):
    stamps = start + period * np.arange(count)
    for t in stamps:
        q, dq = motion(t)
        assert buffer.add(t, NAMES, q, dq if velocities else ()) is None
    return stamps


def _ramp(amplitude, duration, start):
    """Return a motion at rest until ``start``, q̈ rising as a cosine to ``amplitude``."""
    omega = math.pi / duration

    def motion(t):
        tau = t - start
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau <= duration:
            ddq = 0.5 * amplitude * (1.0 - math.cos(omega * tau))
            dq = 0.5 * amplitude * (tau - math.sin(omega * tau) / omega)
            q = 0.5 * amplitude * (0.5 * tau * tau + (math.cos(omega * tau) - 1.0) / omega ** 2)
            return q, dq, ddq
        q_end = 0.5 * amplitude * (0.5 * duration ** 2 - 2.0 / omega ** 2)
        dq_end = 0.5 * amplitude * duration
        rest = tau - duration
        return (q_end + dq_end * rest + 0.5 * amplitude * rest * rest,
                dq_end + amplitude * rest, amplitude)
    return motion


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


def _bad_messages(q, dq):
    return {
        'missing joint': (['j1', 'j3'], [q[0], q[2]], [dq[0], dq[2]]),
        'length mismatch': (list(NAMES), list(q[:2]), list(dq)),
        'duplicate names': (['j1', 'j2', 'j3', 'j2'], list(q) + [q[1]], list(dq) + [dq[1]]),
        'nan position': (list(NAMES), [q[0], math.nan, q[2]], list(dq)),
        'inf position': (list(NAMES), [q[0], q[1], math.inf], list(dq)),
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


def test_q_interpolation_is_exact_for_linear_motion():
    buffer = JointStateBuffer(NAMES)
    rng = np.random.default_rng(2)
    stamps = T0 + np.cumsum(rng.uniform(0.001, 0.004, 30))

    def linear(t):
        return Q0 + V0 * (t - T0), V0

    for t in stamps:
        assert buffer.add(t, NAMES, *linear(t)) is None
    for stamp in rng.uniform(stamps[0], stamps[-1], 50):
        for centred in (False, True):
            state, reason = buffer.state_at(stamp, centred=centred)
            assert reason is None
            np.testing.assert_allclose(state.q, linear(stamp)[0], atol=1e-12)
            np.testing.assert_allclose(state.dq, V0, atol=1e-12)
            np.testing.assert_allclose(state.ddq, 0.0, atol=1e-9)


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


@pytest.mark.parametrize('velocities', [True, False])
def test_constant_acceleration_extrapolation_and_both_ddq_estimates(velocities):
    config = JointStateConfig()
    buffer = JointStateBuffer(NAMES, config)
    stamps = _feed(buffer, _quadratic, 60, velocities=velocities)
    # Past the newest sample (still inside the timeout): extrapolated with q̈.
    for ahead in (0.0003, 0.0011, 0.004, 0.6 * config.timeout):
        stamp = stamps[-1] + ahead
        state, reason = buffer.state_at(stamp)
        assert reason is None
        q, dq = _quadratic(stamp)
        np.testing.assert_allclose(state.ddq, A, atol=1e-6)
        np.testing.assert_allclose(state.dq, dq, atol=1e-8)
        np.testing.assert_allclose(state.q, q, atol=1e-9)
    # Centred, where the joint states reach the look-ahead.
    stamp = stamps[30] + 0.0007
    assert buffer.latest_stamp >= stamp + config.lookahead
    state, reason = buffer.state_at(stamp, centred=True)
    assert reason is None
    np.testing.assert_allclose(state.ddq, A, atol=1e-6)
    np.testing.assert_allclose(state.dq, _quadratic(stamp)[1], atol=1e-9)


def test_positions_only_recover_velocity_and_acceleration_of_quadratic_motion():
    buffer = JointStateBuffer(NAMES)
    stamps = _feed(buffer, _quadratic, 40, velocities=False)
    for stamp in np.linspace(stamps[5], stamps[-1] + 0.003, 37):
        for centred in (False, True):
            state, reason = buffer.state_at(stamp, centred=centred)
            assert reason is None
            q, dq = _quadratic(stamp)
            np.testing.assert_allclose(state.dq, dq, atol=1e-8)
            np.testing.assert_allclose(state.ddq, A, atol=1e-6)
            if stamp > stamps[-1]:
                np.testing.assert_allclose(state.q, q, atol=1e-9)


def _ramp_run(noise, seed=4, duration=0.05, config=JointStateConfig()):
    """Feed a q̈ ramp live; return the truth, both estimates, the bound and the phases."""
    amplitude, start = 0.4363, T0 + 0.1
    motion = _ramp(amplitude, duration, start)
    rng = np.random.default_rng(seed)
    buffer = JointStateBuffer(['j'], config)
    joint_stamps = T0 + H * np.arange(150)
    # The wrenches start once the causal warm-up (30 ms of history) is over.
    wrench_stamps = T0 + 0.04 + 0.00031 + 0.001 * np.arange(210)
    causal = []
    causal_bound = []
    ages = []
    j = 0
    for stamp in wrench_stamps:
        while j < len(joint_stamps) and joint_stamps[j] <= stamp:
            q, dq, _ = motion(joint_stamps[j])
            assert buffer.add(joint_stamps[j], ['j'], [q],
                              [dq + noise * rng.standard_normal()]) is None
            j += 1
        state, reason = buffer.state_at(stamp)
        assert reason is None
        causal.append(state.ddq[0])
        causal_bound.append(state.ddq_uncertainty[0])
        ages.append(stamp - buffer.latest_stamp)
    # Centred estimates once every joint state is in.
    while j < len(joint_stamps):
        q, dq, _ = motion(joint_stamps[j])
        buffer.add(joint_stamps[j], ['j'], [q], [dq + noise * rng.standard_normal()])
        j += 1
    centred = []
    for stamp in wrench_stamps:
        assert buffer.latest_stamp >= stamp + config.lookahead
        state, _ = buffer.state_at(stamp, centred=True)
        centred.append(state.ddq[0])
    ages = np.array(ages)
    assert np.all((ages > 0.0) & (ages < H + 0.001))
    window = config.accel_window
    return SimpleNamespace(
        truth=np.array([motion(t)[2] for t in wrench_stamps]),
        causal=np.array(causal), bound=np.array(causal_bound), centred=np.array(centred),
        # What a jerk within max_jerk can make the causal slope err by (window lag + age).
        jerk_floor=config.max_jerk * (0.5 * window + ages),
        peak_jerk=0.5 * math.pi * amplitude / duration,
        in_ramp=(wrench_stamps > start) & (wrench_stamps < start + duration + 0.04),
        steady=((wrench_stamps < start - 0.001)
                | (wrench_stamps > start + duration + 2.0 * window + 0.001)))


def test_causal_estimate_waits_for_enough_history():
    # Dyadic times and window: the 1.5-window boundary is met exactly, without rounding.
    period = 2.0 ** -9
    config = JointStateConfig(accel_window=2.0 ** -6, lookahead=2.0 ** -7, timeout=1.0)
    first_ready = []
    for velocities in (True, False):
        buffer = JointStateBuffer(NAMES, config)
        ready = None
        # Velocities from positions are stamped between samples: one sample more needed.
        shift = 0.0 if velocities else 0.5 * period
        for k in range(40):
            t = 64.0 + period * k
            q, dq = _quadratic(t)
            assert buffer.add(t, NAMES, q, dq if velocities else ()) is None
            velocity_count = k + 1 if velocities else k
            # From the oldest velocity sample to the newest.
            history = (t - shift) - (64.0 + shift)
            causal, causal_reason = buffer.state_at(t)
            centred, centred_reason = buffer.state_at(t - config.lookahead, centred=True)
            if velocity_count < 3:
                assert causal is None and causal_reason == 'no joint states yet'
                assert centred is None and centred_reason == 'no joint states yet'
                continue
            if t - config.lookahead >= 64.0:
                # The centred estimate needs only three samples in its window.
                assert centred_reason is None
                np.testing.assert_allclose(centred.ddq, A, atol=1e-6)
            if history < 1.5 * config.accel_window:
                assert causal is None and causal_reason == WARM_UP_REASON, (velocities, k)
            else:
                assert causal_reason is None, (velocities, k)
                np.testing.assert_allclose(causal.ddq, A, atol=1e-6)
                ready = k if ready is None else ready
        first_ready.append(ready)
    # Ready exactly when the velocities reach 1.5 windows (12 periods) back: at the 13th
    # sample with velocities, at the 14th without.
    assert first_ready == [12, 13]


def test_centred_ddq_is_far_more_accurate_than_causal_during_a_jerk():
    run = _ramp_run(noise=0.0)
    causal_error = np.abs(run.causal - run.truth)
    centred_error = np.abs(run.centred - run.truth)
    in_ramp, steady = run.in_ramp, run.steady
    # Sanity of the scenario: the causal fit lags by half its window, ~ jerk * 10 ms.
    assert causal_error[in_ramp].max() > 0.03
    assert centred_error[in_ramp].max() < 0.2 * causal_error[in_ramp].max()
    assert np.sqrt(np.mean(centred_error[in_ramp] ** 2)) < \
        0.1 * np.sqrt(np.mean(causal_error[in_ramp] ** 2))
    # Constant-acceleration phases: both exact (the centred window then lies in one phase).
    assert np.all(causal_error[steady] < 1e-6)
    # (before the ramp, leave out the last 12 ms: the look-ahead reaches into it)
    assert np.all(centred_error[steady & (run.truth == 0.0)][:-12] < 1e-6)
    assert np.all(centred_error[steady & (run.truth != 0.0)] < 1e-6)


def _uncovered_message(error, bound, where):
    uncovered = where & (error > bound + 1e-9)
    if not np.any(uncovered):
        return ''
    worst = np.argmax(np.where(uncovered, error - bound, -np.inf))
    return (f'{np.count_nonzero(uncovered)} of {np.count_nonzero(where)} ramp samples '
            f'uncovered; worst error {error[worst]:.4f} rad/s^2 against a bound of '
            f'{bound[worst]:.4f}')


@pytest.mark.parametrize('duration, max_jerk', [(0.05, None), (0.01, 70.0)])
def test_causal_bound_covers_the_causal_error_during_a_jerk(duration, max_jerk):
    # The default 50 ms ramp peaks at 13.7 rad/s^3, within the default max_jerk (20); the
    # 10 ms ramp peaks at 68.5 rad/s^3, so the config declares a max_jerk above it.
    config = JointStateConfig() if max_jerk is None else JointStateConfig(max_jerk=max_jerk)
    run = _ramp_run(noise=0.0, duration=duration, config=config)
    assert run.peak_jerk <= config.max_jerk
    error = np.abs(run.causal - run.truth)
    # Within max_jerk the slope's lag alone is bounded: a guarantee, at every ramp sample.
    assert not _uncovered_message(error, run.jerk_floor, run.in_ramp), \
        _uncovered_message(error, run.jerk_floor, run.in_ramp)
    assert not _uncovered_message(error, run.bound, run.in_ramp), \
        _uncovered_message(error, run.bound, run.in_ramp)
    # Sanity: the ramp does make the causal estimate err, by a fair part of the floor.
    assert np.max(error[run.in_ramp] / run.jerk_floor[run.in_ramp]) > 0.5
    # Once both windows of the causal fit lie in the constant phase the change term and the
    # fit's 3 sigma vanish: the bound is the jerk floor.
    np.testing.assert_allclose(run.bound[run.steady], run.jerk_floor[run.steady], atol=1e-6)
    assert np.all(run.bound >= run.jerk_floor - 1e-12)


def test_causal_bound_beyond_max_jerk_relies_on_the_change_term():
    # A 20 ms ramp peaks at 34.3 rad/s^3, above the default max_jerk (20): the floor alone
    # no longer covers the lag, no guarantee is left, but the change term still catches it.
    config = JointStateConfig()
    run = _ramp_run(noise=0.0, duration=0.02, config=config)
    assert run.peak_jerk > config.max_jerk
    error = np.abs(run.causal - run.truth)
    assert np.any(run.in_ramp & (error > run.jerk_floor + 0.02))
    assert not _uncovered_message(error, run.bound, run.in_ramp), \
        _uncovered_message(error, run.bound, run.in_ramp)
    # Without the change term the same motion is not covered.
    blind = _ramp_run(noise=0.0, duration=0.02,
                      config=JointStateConfig(uncertainty_gain=0.0))
    np.testing.assert_allclose(blind.causal, run.causal, atol=1e-12)
    assert np.any(blind.in_ramp & (error > blind.bound + 0.01))


def test_causal_bound_with_encoder_noise_is_small_in_steady_phases():
    sigma = 2e-4
    run = _ramp_run(noise=sigma)
    config = JointStateConfig()
    steady = run.steady
    # Standard error of a least-squares slope over the causal window's samples.
    offsets = H * np.arange(round(config.accel_window / H) + 1)
    slope_sigma = sigma / math.sqrt(np.sum((offsets - offsets.mean()) ** 2))
    # Bound = jerk floor + gain * |change of two independent slopes| + 3 sigma: in the
    # constant phases the part above the floor is noise only, mean about 5.2 sigma.
    excess = run.bound[steady] - run.jerk_floor[steady]
    assert np.all(excess >= 0.0)
    assert 4.0 * slope_sigma < np.mean(excess) < 7.0 * slope_sigma
    # The noise itself is covered everywhere: the floor alone is ~20 slope sigmas.
    error = np.abs(run.causal - run.truth)
    assert np.all(error[steady] <= run.bound[steady])
    assert np.mean(error[steady] <= run.bound[steady] - run.jerk_floor[steady]) > 0.97


def test_centred_ddq_noise_matches_least_squares_theory():
    sigma = 2e-4
    config = JointStateConfig()
    rng = np.random.default_rng(5)
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=4000))
    count = 2500
    stamps = T0 + H * np.arange(count)
    for t in stamps:
        q, dq = _quadratic(t)
        assert buffer.add(t, NAMES, q, dq + sigma * rng.standard_normal(3)) is None
    wrench = np.arange(stamps[10], stamps[-10], 0.001) + 0.00023
    errors = np.array([buffer.state_at(t, centred=True)[0].ddq - A for t in wrench])
    window = 2.0 * config.lookahead
    samples = window / H + 1
    theory = sigma * math.sqrt(12.0 / samples) / window
    measured = np.std(errors, axis=0)
    assert np.all(measured < 1.5 * theory)
    assert np.all(measured > theory / 1.5)
    assert np.all(np.abs(np.mean(errors, axis=0)) < 0.2 * theory)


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
    earlier = _feed(buffer, _quadratic, 10, start=T0 - 1.0)
    assert buffer.state_at(earlier[-1]) == (None, WARM_UP_REASON)
    earlier = _feed(buffer, _quadratic, HISTORY - 10, start=earlier[-1] + H)
    state, reason = buffer.state_at(earlier[-1])
    assert reason is None
    np.testing.assert_allclose(state.q, _quadratic(earlier[-1])[0], atol=1e-12)
