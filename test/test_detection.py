"""
Tests of collision_detector.detection: the seed's threshold rule S, debounce and release.

The rule S is transcribed here from the seed paper: S = 0 iff every compensated force
component lies in [-δ_f, δ_f] and every moment component in [-δ_m, δ_m].
"""

from collision_detector.detection import CollisionDetector
from collision_detector.detection import DetectionConfig
from collision_detector.detection import judge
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


def _run(detector, levels, config):
    """Feed 1 kHz samples whose largest |component| / threshold is given; return the flags."""
    flags = []
    for k, level in enumerate(levels):
        wrench = level * config.thresholds
        exceeded = bool(_seed_s(wrench, config.force_threshold, config.torque_threshold))
        calm = bool(np.all(np.abs(wrench) < config.release_ratio * config.thresholds))
        flags.append(detector.update(T0 + k * DT, exceeded, calm))
    return np.array(flags)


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
        assert judge(wrench, thresholds, 0.5)[0] == bool(expected)


def test_judge_axis_by_axis():
    config = _config()
    thresholds = config.thresholds
    assert not judge(np.zeros(6), thresholds, 0.5)[0]
    assert not judge(thresholds.copy(), thresholds, 0.5)[0]
    assert not judge(-thresholds, thresholds, 0.5)[0]
    for axis in range(6):
        for sign in (-1.0, 1.0):
            wrench = 0.99 * thresholds * sign
            wrench[axis] = sign * thresholds[axis] * 1.001
            assert judge(wrench, thresholds, 0.5)[0]
            # A value beyond another axis's (smaller) threshold but inside its own is fine.
            wrench = np.zeros(6)
            wrench[axis] = sign * thresholds[axis]
            assert not judge(wrench, thresholds, 0.5)[0]


@pytest.mark.parametrize('length', [1, 2])
def test_exceedance_shorter_than_debounce_never_flags(length):
    config = _config()
    detector = CollisionDetector(config)
    levels = [0.0] * 5 + ([3.0] * length + [0.0] * 10) * 20
    assert not np.any(_run(detector, levels, config))


def test_exceedance_flags_exactly_when_the_debounce_time_is_reached():
    config = _config(debounce_time=0.002)
    detector = CollisionDetector(config)
    start = 7
    flags = _run(detector, [0.0] * start + [1.5] * 10, config)
    # Samples at start, start + 1 ms, start + 2 ms: the third lasts 2 ms.
    assert not np.any(flags[:start + 2])
    assert flags[start + 2]
    assert np.all(flags[start + 2:])


@pytest.mark.parametrize('debounce', [0.005, 0.0105])
def test_flag_time_follows_other_debounce_times(debounce):
    config = _config(debounce_time=debounce)
    flags = _run(CollisionDetector(config), [0.0] * 3 + [2.0] * 30, config)
    first = int(np.argmax(flags))
    # First sample whose duration since the first exceeding one reaches the debounce time.
    expected = 3 + int(np.ceil(debounce / DT - 1e-6))
    assert first == expected


def test_zero_debounce_flags_at_once():
    config = _config(debounce_time=0.0)
    flags = _run(CollisionDetector(config), [0.0, 0.2, 1.01, 0.0], config)
    assert flags.tolist() == [False, False, True, True]


def test_release_needs_calm_for_release_time():
    config = _config(release_time=0.05)
    detector = CollisionDetector(config)
    # Flag, then hover between the release band and the threshold: no release however long.
    levels = [2.0] * 10 + [0.8] * 200
    flags = _run(detector, levels, config)
    assert np.all(flags[2:])
    calm_start = len(levels)
    flags = _run_continue(detector, [0.1] * 100, config, calm_start)
    release_samples = round(config.release_time / DT)
    # Calm for less than release_time: still active; at release_time: released.
    assert np.all(flags[:release_samples])
    assert not np.any(flags[release_samples:])


def _run_continue(detector, levels, config, offset):
    flags = []
    for k, level in enumerate(levels):
        wrench = level * config.thresholds
        exceeded = bool(_seed_s(wrench, config.force_threshold, config.torque_threshold))
        calm = bool(np.all(np.abs(wrench) < config.release_ratio * config.thresholds))
        flags.append(detector.update(T0 + (offset + k) * DT, exceeded, calm))
    return np.array(flags)


def test_calm_gaps_shorter_than_release_time_do_not_chatter():
    config = _config(release_time=0.05)
    detector = CollisionDetector(config)
    burst = [2.0] * 5 + [0.0] * 30 + [1.5] * 3 + [0.1] * 45
    flags = _run(detector, [0.0] * 5 + burst * 6, config)
    onsets = np.count_nonzero(np.diff(flags.astype(int)) == 1)
    releases = np.count_nonzero(np.diff(flags.astype(int)) == -1)
    assert onsets == 1 and releases == 0
    # And a long calm releases it once.
    more = _run_continue(detector, [0.0] * 80, config, len(flags))
    assert more[0] and not more[-1]
    assert np.count_nonzero(np.diff(more.astype(int)) == -1) == 1


def test_noise_ten_sigma_below_thresholds_never_flags():
    config = _config()
    rng = np.random.default_rng(2)
    sigma = config.thresholds / 10.0
    detector = CollisionDetector(config)
    for k in range(100000):
        wrench = sigma * rng.standard_normal(6)
        exceeded = judge(wrench, config.thresholds, 0.5)[0]
        calm = bool(np.all(np.abs(wrench) < config.release_ratio * config.thresholds))
        assert not detector.update(T0 + k * DT, exceeded, calm)


def test_isolated_spikes_never_flag_but_a_held_one_does():
    config = _config()
    detector = CollisionDetector(config)
    levels = ([50.0] + [0.0] * 9) * 100
    assert not np.any(_run(detector, levels, config))
    flags = _run_continue(detector, [50.0] * 3, config, len(levels))
    assert flags.tolist() == [False, False, True]


def test_reset_forgets_the_state():
    config = _config()
    detector = CollisionDetector(config)
    assert _run(detector, [2.0] * 5, config)[-1]
    detector.reset()
    assert not detector.active
    # A partial exceedance before the reset does not count afterwards.
    flags = _run_continue(detector, [2.0, 2.0], config, 5)
    assert not np.any(flags)
