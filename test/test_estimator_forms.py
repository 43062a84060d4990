"""
Tests that the joint-state estimator's faster forms equal their definitions.

The estimator computes some quantities in a cheaper form than their definition (a median
without NaN checks, window keys as bytes, interpolation on Python floats and the sample
itself at its stamp, the centred bound's scan over the jerk steps as a few array
operations over every step and joint at once); here each is compared with the definition
on random data and on random irregular streams, where the windows differ from stamp to
stamp.
"""

import math

from collision_detector.joint_state import _median
from collision_detector.joint_state import _pattern
from collision_detector.joint_state import _shapes_at
from collision_detector.joint_state import _step_times
from collision_detector.joint_state import fit_weights
from collision_detector.joint_state import JointStateBuffer
from collision_detector.joint_state import JointStateConfig
import numpy as np
import pytest

NAMES = ('a', 'b', 'c')


@pytest.mark.parametrize('count', [4, 5, 64, 125, 127, 128])
def test_median_is_numpys_median(count):
    rng = np.random.default_rng(count)
    for shape in ((count,), (count, 6)):
        values = rng.standard_normal(shape) * 10.0 ** rng.uniform(-6, 2)
        np.testing.assert_array_equal(_median(values), np.median(values, axis=0))
        # Ties, as rounded stamps' differences have.
        rounded = np.round(values, 1)
        np.testing.assert_array_equal(_median(rounded), np.median(rounded, axis=0))


def test_window_keys_tell_geometries_apart_as_rounded_offsets_do():
    rng = np.random.default_rng(2)
    period = 0.002
    for _ in range(500):
        count = int(rng.integers(4, 40))
        first = -period * (np.arange(count)[::-1] + rng.uniform(-4e-4, 4e-4, count))
        second = first + period * rng.choice([0.0, 3e-4, 1e-3], count)
        if rng.uniform() < 0.2:
            second = second[1:]
        rounded = [tuple(np.rint(x * (1000.0 / period)).astype(int).tolist())
                   for x in (first, second)]
        same = _pattern(first, period) == _pattern(second, period)
        assert same == (rounded[0] == rounded[1])


def _irregular_stream(seed: int, count: int = 300, rate: float = 500.0):
    """Jittered stamps (±0.3 period), smooth random motion and encoder noise on q̇."""
    rng = np.random.default_rng(seed)
    stamps = 1.0 + (np.arange(count) + rng.uniform(-0.3, 0.3, count)) / rate
    frequencies = rng.uniform(0.2, 2.0, (1, len(NAMES)))
    phases = rng.uniform(0.0, 2.0 * np.pi, (1, len(NAMES)))
    angle = 2.0 * np.pi * frequencies * stamps[:, None] + phases
    q = 0.5 * np.sin(angle)
    dq = 0.5 * 2.0 * np.pi * frequencies * np.cos(angle) + rng.normal(0.0, 2e-4, q.shape)
    return stamps, q, dq


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_estimates_on_irregular_streams_are_their_definitions(seed):
    stamps, q, dq = _irregular_stream(seed)
    config = JointStateConfig(capacity=512)
    buffer = JointStateBuffer(NAMES, config)
    rng = np.random.default_rng(seed + 10)
    checked_causal = checked_centred = 0
    for k, t in enumerate(stamps):
        assert buffer.add(float(t), NAMES, q[k], dq[k]) is None
        state, _ = buffer.causal()
        if state is None:
            continue
        windows = buffer.windows
        count = windows.causal_samples
        weights = fit_weights(stamps[k + 1 - count:k + 1] - t, windows.causal_order)
        np.testing.assert_allclose(state.ddq, weights[1] @ dq[k + 1 - count:k + 1],
                                   rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(state.dq, weights[0] @ dq[k + 1 - count:k + 1],
                                   rtol=1e-12, atol=1e-12)
        checked_causal += 1
        # A stamp between two older samples, centred: the quadratic fit over the samples
        # within the look-ahead (at least two a side), and q interpolated with its q̈.
        j = int(rng.integers(1, k + 1))
        stamp = float(stamps[j - 1] + rng.uniform() * (stamps[j] - stamps[j - 1]))
        centred, _ = buffer.state_at(stamp, centred=True)
        if centred is None:
            continue
        reach = windows.lookahead + buffer.tolerance
        inside = np.flatnonzero(np.abs(stamps[:k + 1] - stamp) <= reach)
        lo = min(inside[0], int(np.searchsorted(stamps, stamp)) - config.min_side_samples)
        hi = max(inside[-1] + 1,
                 int(np.searchsorted(stamps, stamp, side='right')) + config.min_side_samples)
        weights = fit_weights(stamps[lo:hi] - stamp, 2)
        np.testing.assert_allclose(centred.ddq, weights[1] @ dq[lo:hi], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(centred.dq, weights[0] @ dq[lo:hi], rtol=1e-12, atol=1e-12)
        before, after = stamps[j - 1], stamps[j]
        weight = (stamp - before) / (after - before)
        expected = (q[j - 1] + weight * (q[j] - q[j - 1])
                    - 0.5 * centred.ddq * (stamp - before) * (after - stamp))
        np.testing.assert_allclose(centred.q, expected, rtol=0.0, atol=1e-14)
        # At a sample's stamp the formula gives the sample, up to round-off.
        at_sample, _ = buffer.state_at(float(stamps[j]), centred=True)
        if at_sample is not None:
            np.testing.assert_allclose(at_sample.q, q[j - 1] + 1.0 * (q[j] - q[j - 1]),
                                       rtol=0.0, atol=1e-15)
        checked_centred += 1
    assert checked_causal > 250 and checked_centred > 200


def _centred_bound_by_definition(stamps, dq, stamp, buffer):
    """
    Give the centred q̈ bound at ``stamp`` from its definition, joint by joint, step by step.

    Every step time of the window, taken against the estimate's own quadratic and (where
    the older samples show no step beyond ``history_evidence`` σ) against the quadratic
    over the history too: |g S| + 3σ c each, the tighter scan per step, the largest over
    the steps, at least 3σ‖w‖; σ the spread of the residual less the likeliest step,
    floored by the stream's noise.
    """
    config, windows = buffer.config, buffer.windows
    lookahead, slack = windows.lookahead, buffer.tolerance
    side = config.min_side_samples
    inside = np.flatnonzero(np.abs(stamps - stamp) <= lookahead + slack)
    lo = min(inside[0], int(np.searchsorted(stamps, stamp)) - side)
    hi = max(inside[-1] + 1, int(np.searchsorted(stamps, stamp, side='right')) + side)
    past = int(np.searchsorted(stamps, stamp - (1.0 + config.history_lookaheads) * lookahead
                               - slack))
    start = min(past, lo)
    older = lo - start
    offsets = stamps[start:hi] - stamp
    inner = offsets[older:]
    weights = fit_weights(inner, 2)
    slope = weights[1]
    norm = np.linalg.norm(slope)
    times = _step_times(inner)
    own_shapes, own_gains = _shapes_at(inner, slope, times)
    padded = np.concatenate((np.zeros(older), slope))
    if older > 1:
        history_shapes, history_gains = _shapes_at(offsets, padded, times)
        older_shapes = _shapes_at(offsets, padded, offsets[1:older])[0]
    bounds, noises = [], []
    for j in range(dq.shape[1]):
        v = dq[start:hi, j]
        residual = v[older:] - np.vander(inner, 3, increasing=True) @ (weights @ v[older:])
        own = [float(shape @ v[older:]) for shape in own_shapes]
        left = float(residual @ residual) - max(abs(s) for s in own) ** 2
        sigma = max(math.sqrt(max(left, 0.0) / (len(inner) - 4)), buffer._noise[j])
        history_holds = older > 1 and all(
            abs(float(shape @ v)) <= config.history_evidence * sigma for shape in older_shapes)
        bound = 3.0 * sigma * norm
        for k, (gain, evidence) in enumerate(zip(own_gains, own)):
            step = abs(gain) * abs(evidence) + 3.0 * sigma * math.hypot(gain, norm)
            if history_holds:
                gain_h = history_gains[k]
                c = np.linalg.norm(padded - gain_h * history_shapes[k])
                step = min(step, abs(gain_h) * abs(float(history_shapes[k] @ v))
                           + 3.0 * sigma * c)
            bound = max(bound, step)
        bounds.append(bound)
        noises.append(norm * sigma)
    return np.array(bounds), np.array(noises)


@pytest.mark.parametrize('seed, rate', [(4, 500.0), (5, 250.0), (6, 1000.0)])
def test_centred_bound_is_its_definition(seed, rate):
    # Irregular stamps (every window a geometry of its own) and acceleration ramps (steps
    # of the jerk, which the evidence must find): the bound of the vectorised scan against
    # the per-joint, per-step loop of its definition.
    stamps, q, dq = _irregular_stream(seed, count=400, rate=rate)
    ramp = np.clip(np.sin(7.0 * stamps), -0.5, 0.5)[:, None] * np.array([[1.0, -2.0, 0.5]])
    dq = dq + ramp
    buffer = JointStateBuffer(NAMES, JointStateConfig(capacity=1024))
    for k, t in enumerate(stamps):
        assert buffer.add(float(t), NAMES, q[k], dq[k]) is None
    checked = holds = 0
    for k in range(60, len(stamps) - 20, 3):
        state, reason = buffer.state_at(float(stamps[k]), centred=True)
        if state is None:
            continue
        bound, noise = _centred_bound_by_definition(stamps, dq, float(stamps[k]), buffer)
        np.testing.assert_allclose(state.ddq_uncertainty, bound, rtol=1e-12, atol=0.0)
        np.testing.assert_allclose(state.ddq_noise, noise, rtol=1e-12, atol=0.0)
        holds += bool(np.any(bound > 3.0 * noise * (1.0 + 1e-9)))
        checked += 1
    assert checked > 80 and holds > checked // 2
