"""
Tests of collision_detector.detection: the seed's rule S, the sequential test and release.

The rule S is transcribed here from the seed paper: S = 0 iff every compensated force
component lies in [-δ_f, δ_f] and every moment component in [-δ_m, δ_m]. The sequential
test is checked against what it promises: its sample count for a held exceedance (the
evidence rule written out here), immunity to single-sample spikes of any size, that more
exceedance never delays it, and its false-event count on noise against a plain debounce's.
"""

import math

from collision_detector.detection import CollisionDetector
from collision_detector.detection import DetectionConfig
from collision_detector.detection import judge
from collision_detector.detection import judge_many
import numpy as np
import pytest

T0 = 10.0
DT = 0.001  # 1 kHz


def _seed_s(wrench, delta_f, delta_m):
    """Return the seed's S (0 or 1), bounds inclusive, axis by axis."""
    force, moment = wrench[:3], wrench[3:]
    inside = all(-df <= f <= df for f, df in zip(force, delta_f)) and \
        all(-dm <= m <= dm for m, dm in zip(moment, delta_m))
    return 0 if inside else 1


def _config(**kwargs):
    values = {'force_threshold': np.array([0.4923, 0.6, 0.8]),
              'torque_threshold': np.array([0.05, 0.04, 0.07]),
              'debounce_time': 0.002, 'release_time': 0.05, 'release_ratio': 0.5}
    values.update(kwargs)
    return DetectionConfig(**values)


def _feed(detector, levels, config, offset=0, dt=DT, axis=None):
    """
    Feed samples whose largest |component| / threshold is given; return the flags.

    ``levels`` scales every axis's threshold (``axis`` None) or one axis's only.
    """
    flags = []
    thresholds = config.thresholds
    for k, level in enumerate(levels):
        if axis is None:
            wrench = level * thresholds
        else:
            wrench = np.zeros(6)
            wrench[axis] = level * thresholds[axis]
        excess, calm = judge(wrench, thresholds, thresholds, config.release_ratio)
        flags.append(detector.update(T0 + (offset + k) * dt, excess, calm))
    return np.array(flags)


def _onset(flags) -> int:
    """Index of the first flagged sample (len(flags) if none)."""
    return int(np.argmax(flags)) if np.any(flags) else len(flags)


def test_judge_is_the_seed_rule_on_random_and_boundary_wrenches():
    config = _config()
    thresholds = config.thresholds
    rng = np.random.default_rng(1)
    for _ in range(3000):
        wrench = rng.uniform(-1.3, 1.3, 6) * thresholds
        # Put some components exactly on a bound (inclusive) or just beyond it.
        for axis in rng.choice(6, rng.integers(0, 4), replace=False):
            wrench[axis] = rng.choice([-1.0, 1.0]) * thresholds[axis] * rng.choice(
                [1.0, 1.0 + 1e-12, 1.0 - 1e-12])
        expected = _seed_s(wrench, config.force_threshold, config.torque_threshold)
        assert (judge(wrench, thresholds, thresholds, 0.5)[0] > 0.0) == bool(expected)


def test_judging_many_wrenches_at_once_is_judging_each():
    thresholds = _config().thresholds
    rng = np.random.default_rng(2)
    wrenches = rng.uniform(-1.5, 1.5, (500, 6)) * thresholds
    wrenches[::2] *= 0.3  # half of them near rest, mostly inside the release band
    widened = thresholds * rng.uniform(1.0, 2.0, (500, 6))
    # On the release band's edge and on the (widened) threshold itself.
    wrenches[::7, 2] = 0.5 * widened[::7, 2]
    wrenches[::11, 4] = -widened[::11, 4]
    excesses, calms = judge_many(wrenches, widened, thresholds, 0.5)
    assert calms.count(True) > 20 and calms.count(False) > 20
    for wrench, bound, excess, calm in zip(wrenches, widened, excesses, calms):
        assert (excess, calm) == judge(wrench, bound, thresholds, 0.5)
        # The definition: the worst axis beyond its bound, in nominal units.
        assert excess == pytest.approx(np.max((np.abs(wrench) - bound) / thresholds), abs=1e-15)
        assert calm == bool(np.all(np.abs(wrench) < 0.5 * bound))


def test_judge_axis_by_axis():
    config = _config()
    thresholds = config.thresholds
    assert not judge(np.zeros(6), thresholds, thresholds, 0.5)[0] > 0.0
    assert not judge(thresholds.copy(), thresholds, thresholds, 0.5)[0] > 0.0
    assert not judge(-thresholds, thresholds, thresholds, 0.5)[0] > 0.0
    for axis in range(6):
        for sign in (-1.0, 1.0):
            wrench = 0.99 * thresholds * sign
            wrench[axis] = sign * thresholds[axis] * 1.001
            assert judge(wrench, thresholds, thresholds, 0.5)[0] > 0.0
            # A value beyond another axis's (smaller) threshold but inside its own is fine.
            wrench = np.zeros(6)
            wrench[axis] = sign * thresholds[axis]
            assert not judge(wrench, thresholds, thresholds, 0.5)[0] > 0.0


def test_excess_is_the_worst_axis_beyond_its_threshold_in_nominal_units():
    config = _config()
    nominal = config.thresholds
    rng = np.random.default_rng(4)
    for _ in range(500):
        widened = nominal * rng.uniform(1.0, 3.0, 6)
        wrench = rng.uniform(-4.0, 4.0, 6) * nominal
        expected = max((abs(c) - t) / d for c, t, d in zip(wrench, widened, nominal))
        calm = all(abs(c) < 0.5 * t for c, t in zip(wrench, widened))
        excess, judged_calm = judge(wrench, widened, nominal, 0.5)
        assert excess == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert judged_calm == calm


def _samples_needed(level: float, config: DetectionConfig, dt: float) -> int:
    """
    Return the samples a held exceedance needs, from the rule as documented.

    Each interval between exceeding samples counts dt (1 + x / excess_scale), x the excess
    in thresholds; the flag rises once the sum reaches the debounce time; at least two
    samples (one interval) unless the debounce is 0.
    """
    if config.debounce_time == 0.0:
        return 1
    x = level - 1.0
    weight = dt * (1.0 + x / config.excess_scale)
    return 1 + max(1, math.ceil(config.debounce_time / weight - 1e-9))


@pytest.mark.parametrize('dt', [0.001, 0.0002])
@pytest.mark.parametrize('level', [1.0 + 1e-6, 1.2, 1.5, 1.8, 2.0, 3.0, 10.0, 1e6])
def test_held_exceedance_flags_after_the_samples_its_size_calls_for(level, dt):
    config = _config()
    start = 7
    for axis in range(6):
        flags = _feed(CollisionDetector(config), [0.0] * start + [level] * 30, config,
                      dt=dt, axis=axis)
        assert _onset(flags) == start + _samples_needed(level, config, dt) - 1, axis
        assert np.all(flags[_onset(flags):])


def test_just_over_the_threshold_needs_the_full_debounce_and_never_fewer_than_two():
    config = _config(debounce_time=0.002)
    start = 7
    # Just over: the plain debounce, samples at start, +1 ms, +2 ms.
    flags = _feed(CollisionDetector(config), [0.0] * start + [1.0 + 1e-9] * 10, config)
    assert _onset(flags) == start + 2
    # However large, the first exceeding sample alone never flags; the second may.
    for level in (5.0, 1e3, 1e12, math.inf):
        flags = _feed(CollisionDetector(config), [0.0] * start + [level] * 10, config)
        assert _onset(flags) == start + 1, level


@pytest.mark.parametrize('debounce', [0.005, 0.0105])
def test_flag_time_follows_other_debounce_times(debounce):
    config = _config(debounce_time=debounce)
    for level in (1.0 + 1e-9, 2.0, 4.0):
        flags = _feed(CollisionDetector(config), [0.0] * 3 + [level] * 40, config)
        assert _onset(flags) == 3 + _samples_needed(level, config, DT) - 1


def test_zero_debounce_flags_at_once():
    config = _config(debounce_time=0.0)
    flags = _feed(CollisionDetector(config), [0.0, 0.2, 1.01, 0.0], config)
    assert flags.tolist() == [False, False, True, True]


@pytest.mark.parametrize('size', [1.5, 10.0, 1e3, 1e9, math.inf])
def test_isolated_single_sample_spikes_of_any_size_never_flag(size):
    config = _config()
    detector = CollisionDetector(config)
    rng = np.random.default_rng(5)
    # Spikes on random axes, separated by at least one sample inside the thresholds, on a
    # background of noise a tenth of the thresholds.
    levels = []
    for _ in range(300):
        levels += [size] + list(rng.uniform(-0.1, 0.1, rng.integers(1, 6)))
    for axis in range(6):
        assert not np.any(_feed(detector, levels, config, offset=axis * len(levels),
                                axis=axis))
    # A held one does flag, on the second sample.
    flags = _feed(detector, [size] * 3, config, offset=len(levels) * 6)
    assert flags.tolist() == [False, True, True]


def test_a_spike_counts_no_more_than_its_neighbours():
    # Wherever one sample's value is at least its neighbours', making it larger (by any
    # amount) does not move the onset: a glitch adds no more evidence than a sample at the
    # level around it would.
    config = _config()
    rng = np.random.default_rng(6)
    for trial in range(300):
        levels = np.abs(rng.normal(0.9, 0.5, 40))
        k = int(rng.integers(1, 39))
        levels[k] = max(levels[k], levels[k - 1], levels[k + 1])
        reference = _onset(_feed(CollisionDetector(config), levels, config))
        for size in (2.0, 1e3, 1e12):
            spiked = levels.copy()
            spiked[k] = levels[k] * size
            assert _onset(_feed(CollisionDetector(config), spiked, config)) == reference, (
                trial, size)


def test_more_exceedance_never_delays_the_onset():
    config = _config()
    rng = np.random.default_rng(7)
    for trial in range(300):
        levels = np.abs(rng.normal(0.8, 0.6, 30))
        onset = _onset(_feed(CollisionDetector(config), levels, config))
        stronger = levels * np.where(rng.random(30) < 0.3, rng.uniform(1.0, 3.0, 30), 1.0)
        assert _onset(_feed(CollisionDetector(config), stronger, config)) <= onset, trial


def test_false_events_on_noise_are_the_plain_debounce_ones_plus_strong_pairs():
    # Gaussian noise with δ = 2σ on one axis, release at the first sample inside the
    # threshold: every flag onset is a run of exceeding samples. A plain 2 ms debounce
    # flags runs of three or more; the sequential test also runs of two whose samples both
    # lie an excess_scale beyond the threshold (3σ), and no others.
    config = _config(release_ratio=1.0, release_time=0.0)
    rng = np.random.default_rng(8)
    levels = rng.standard_normal(400_000) / 2.0
    flags = _feed(CollisionDetector(config), levels, config, axis=0)
    events = int(np.count_nonzero(np.diff(flags.astype(int)) == 1))
    exceeding = np.abs(levels) > 1.0
    strong = np.abs(levels) >= 1.0 + config.excess_scale
    edges = np.flatnonzero(np.diff(np.concatenate(([0], exceeding.astype(int), [0]))))
    runs = list(zip(edges[::2], edges[1::2]))
    long_runs = sum(stop - start >= 3 for start, stop in runs)
    strong_pairs = sum(stop - start == 2 and strong[start] and strong[start + 1]
                       for start, stop in runs)
    assert long_runs > 3  # the noise is strong enough for the comparison to mean something
    assert events == long_runs + strong_pairs
    # Expected share of the extra ones: q² / p³ = 8 % (p = P(|x| > 2σ), q = P(|x| > 3σ)).
    assert strong_pairs <= 0.25 * long_runs


def test_release_needs_calm_for_release_time():
    config = _config(release_time=0.05)
    detector = CollisionDetector(config)
    # Flag, then hover between the release band and the threshold: no release however long.
    levels = [2.0] * 10 + [0.8] * 200
    flags = _feed(detector, levels, config)
    assert np.all(flags[2:])
    flags = _feed(detector, [0.1] * 100, config, offset=len(levels))
    release_samples = round(config.release_time / DT)
    # Calm for less than release_time: still active; at release_time: released.
    assert np.all(flags[:release_samples])
    assert not np.any(flags[release_samples:])


def test_calm_gaps_shorter_than_release_time_do_not_chatter():
    config = _config(release_time=0.05)
    detector = CollisionDetector(config)
    burst = [2.0] * 5 + [0.0] * 30 + [1.5] * 3 + [0.1] * 45
    flags = _feed(detector, [0.0] * 5 + burst * 6, config)
    onsets = np.count_nonzero(np.diff(flags.astype(int)) == 1)
    releases = np.count_nonzero(np.diff(flags.astype(int)) == -1)
    assert onsets == 1 and releases == 0
    # And a long calm releases it once.
    more = _feed(detector, [0.0] * 80, config, offset=len(flags))
    assert more[0] and not more[-1]
    assert np.count_nonzero(np.diff(more.astype(int)) == -1) == 1


def test_noise_ten_sigma_below_thresholds_never_flags():
    config = _config()
    rng = np.random.default_rng(2)
    sigma = config.thresholds / 10.0
    detector = CollisionDetector(config)
    thresholds = config.thresholds
    for k in range(100000):
        wrench = sigma * rng.standard_normal(6)
        excess, calm = judge(wrench, thresholds, thresholds, config.release_ratio)
        assert not detector.update(T0 + k * DT, excess, calm)


def test_settled_stream_is_tested_on_its_own_stamps():
    # The settled stream's samples (older stamps, fed in a burst) gather evidence between
    # their own stamps: two settled samples 1 ms apart at 3 thresholds flag, whatever the
    # immediate stream's stamps.
    config = _config()
    detector = CollisionDetector(config)
    thresholds = config.thresholds
    calm_excess, calm = judge(np.zeros(6), thresholds, thresholds, 0.5)
    for k in range(5):
        assert not detector.update(T0 + k * DT, calm_excess, calm)
    strong, _ = judge(3.0 * thresholds, thresholds, thresholds, 0.5)
    detector.update_settled(T0 - 0.010, strong, False)
    assert not detector.update(T0 + 5 * DT, calm_excess, calm)  # one settled sample
    detector.update_settled(T0 - 0.009, strong, False)
    assert detector.update(T0 + 6 * DT, calm_excess, calm)


def test_reset_forgets_the_state():
    config = _config()
    detector = CollisionDetector(config)
    assert _feed(detector, [2.0] * 5, config)[-1]
    detector.reset()
    assert not detector.active
    # A partial exceedance before the reset does not count afterwards: one sample at 1.2
    # thresholds is alone again, and the next 1.2 one starts an interval of 1.4 ms.
    flags = _feed(detector, [1.2, 1.2], config, offset=5)
    assert not np.any(flags)
