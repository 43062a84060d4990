"""
The core's failure behaviour under real timing, without ROS: each case injects one fault.

* a tare during a bang-bang motion takes the settled samples (centred q̈), so the q̈ lag of
  the immediate estimate at each switch does not go into the bias;
* setting the configured bias replaces the bias, also to the value it already has;
* a saturated reading is a collision at once, with the detector's state agreeing, and its
  stamp is judged like any other (a repeat is refused);
* one wrench stamped far in the past is a stray, refused without a reset; only a sustained
  jump back resets the buffers;
* so is a joint state: a lone one, or a stray source interleaved with the real stream, is
  refused and changes nothing (the judgement bit for bit that of a twin that never saw
  it); a real time loop, whichever stream jumps first, resets once, and the new timeline
  is judged as a fresh pipeline fed only the new timeline from the reset judges it;
* the localizer sees each frame at the pose of its own stamp, not the nearest joint
  state's; the projection method says when two frames do not fix the point.

Oracles: a twin pipeline fed the same stream without the strays, a fresh pipeline; the
robot's exact load from RobotDynamics at the analytic trajectory's q, q̇, q̈;
the poses from forward kinematics at the exact q of each stamp; contacts added as
[F, P × F] at a known point.
"""

import math

from collision_detector.detection import DetectionConfig
from collision_detector.localization import LocalizationConfig
from collision_detector.localization import ProjectionLocalizer
from collision_detector.pipeline import Pipeline, PipelineConfig
from collision_detector.sim.cell import CellConfig
import numpy as np
import pytest
import test_batch as tb
import test_pipeline as tp

OFFSET = np.array([0.3, -0.2, 0.15, 0.02, -0.015, 0.01])  # N and N m, a sensor's offset


def _feed(pipelines, dynamics, motion, start, count, load_offset, tare_at=None,
          noisy=False):
    """
    Feed ``pipelines`` in real-time order from ``start`` (s); return results and outcome.

    Joint states at 500 Hz, each as soon as it is stamped, and wrenches at 1 kHz (the
    robot's exact load plus ``load_offset``); a tare starts on the first pipeline at
    ``tare_at`` (s). ``noisy``: the joint states carry the simulated cell's encoder and
    velocity noise (the q̈ windows then have a realistic length). Returns the results of
    each pipeline and the tare's outcome.
    """
    names = dynamics.description.joint_names
    results = [[] for _ in pipelines]
    outcome = None
    rng = np.random.default_rng(11)
    for k in range(count):
        t = start + 0.001 * k
        if k % 2 == 0:
            q, dq, _ = motion(t + 0.00037)
            if noisy:
                q = q + rng.normal(0.0, 1e-6, len(q))
                dq = dq + rng.normal(0.0, 2e-4, len(dq))
            for pipeline in pipelines:
                pipeline.add_joint_state(t + 0.00037, names, q, dq)
        if tare_at is not None and abs(t - tare_at) < 1e-6:
            assert pipelines[0].start_tare() is None
        q, dq, ddq = motion(t)
        wrench = dynamics.sensor_wrench(q, dq, ddq) + load_offset
        for pipeline, kept in zip(pipelines, results):
            kept.append(pipeline.process(t, wrench))
        if results[0][-1].tare is not None:
            outcome = results[0][-1].tare
    return results, outcome


def _tare(pipeline, dynamics, motion, start, load_offset, count):
    """Tare while ``motion`` plays from ``start`` (s); return the new bias."""
    _, outcome = _feed([pipeline], dynamics, motion, start, count, load_offset, start)
    assert outcome is not None and outcome[0], outcome
    return pipeline.bias.copy()


def _bang_bang(n, acceleration, period):
    """Return q, q̇, q̈ at t of a bang-bang motion: q̈ = ±a, switching every ``period`` s."""
    a = np.asarray(acceleration, dtype=float)
    centre = np.array([0.2, -0.5, 0.7])[:n]

    def motion(t):
        phase = (t % (2.0 * period)) / period  # in [0, 2)
        # q̇ swings between ∓a P / 2; q comes back to the centre after each half period.
        if phase < 1.0:
            tau = phase * period
            return (centre - 0.5 * a * period * tau + 0.5 * a * tau * tau,
                    a * tau - 0.5 * a * period, a)
        tau = (phase - 1.0) * period
        return (centre + 0.5 * a * period * tau - 0.5 * a * tau * tau,
                0.5 * a * period - a * tau, -a)
    return motion


def test_bang_bang_motion_is_continuous():
    motion = _bang_bang(3, (6.0, -8.0, 10.0), 0.05)
    for t in np.arange(0.0, 0.3, 0.0001):
        q0, dq0, ddq0 = motion(t)
        q1, dq1, _ = motion(t + 1e-6)
        assert np.abs((q1 - q0) / 1e-6 - dq0).max() < 1e-4
        if (t + 1e-6) % 0.05 > 1e-6:  # not across a switch of q̈
            assert np.abs((dq1 - dq0) / 1e-6 - ddq0).max() < 1e-6


def test_tare_during_bang_bang_motion_takes_the_settled_samples(paper_params):
    # q̈ switches every 100 ms between ±(6, 8, 10) rad/s^2: at each switch the causal q̈
    # estimate lags by its window, the centred one does not. The tare's 100 samples hold
    # one switch (over a whole cycle the lag's errors would cancel).
    # A step of q̈ is beyond any jerk bound, so the immediate check may flag it: thresholds
    # far above the lag keep the tare from being cancelled (it is the bias that counts).
    loose = DetectionConfig(force_threshold=np.full(3, 50.0), torque_threshold=np.full(3, 5.0))
    dynamics, pipeline = tp._setup(paper_params, tare_samples=100, detection=loose)
    _, reference = tp._setup(paper_params, detection=loose)
    motion = _bang_bang(3, (6.0, -8.0, 10.0), 0.1)
    start, tare_at = 1.0, 1.13
    (_, untared), outcome = _feed([pipeline, reference], dynamics, motion, start, 400,
                                  OFFSET, tare_at, noisy=True)
    assert outcome is not None and outcome[0], outcome
    error = np.abs(pipeline.bias - OFFSET)
    # What the immediate (causal) load would have put into the bias over the same
    # samples: the mean of measured - immediate prediction, less the true offset.
    immediate = [r.compensated for r in untared if r.stamp >= tare_at - 1e-9][:100]
    immediate_error = np.abs(np.mean(immediate, axis=0) - OFFSET)
    assert immediate_error[3:].max() > 0.05, 'the motion does not exercise the q̈ lag'
    # The settled samples' error: the centred estimate's, about a tenth of the lag's.
    assert np.all(error < 0.2 * immediate_error), (error, immediate_error)


def test_setting_the_bias_replaces_it_also_to_its_current_value(paper_params):
    dynamics, pipeline, q, _ = tp._still_paper(paper_params, tare_samples=20)
    bias = _tare(pipeline, dynamics, tp._still(q), 1.0, OFFSET, 200)
    np.testing.assert_allclose(bias, OFFSET, atol=1e-9)
    # The configured bias is zeros (not given); setting it again to zeros undoes the tare.
    assert not pipeline.config.bias.any()
    pipeline.reconfigure(pipeline.config, bias_changed=True)
    np.testing.assert_array_equal(pipeline.bias, np.zeros(6))
    # Another change (a threshold) keeps the tare's bias.
    pipeline.bias = bias.copy()
    pipeline.reconfigure(pipeline.config)
    np.testing.assert_array_equal(pipeline.bias, bias)


# -- saturation ---------------------------------------------------------------------------


def test_a_saturated_reading_is_a_collision_at_once_and_its_stamp_judged(paper_params):
    saturation = np.array([200.0, 200.0, 200.0, 20.0, 20.0, 20.0])
    dynamics, pipeline, q, _ = tp._still_paper(paper_params, saturation=saturation)
    results = tp._run(pipeline, dynamics, tp._still(q), 1.0, 1.1)
    assert not any(r.collision for r in results)
    wrench = tp._static_wrench(dynamics, q)
    clipped = wrench.copy()
    clipped[2] = -saturation[2]
    stamp = results[-1].stamp + 0.001
    result = pipeline.process(stamp, clipped)
    # One sample, no debounce: the flag, the detector's state and the onset agree.
    assert result.collision and pipeline.collision and result.onset
    assert result.fault == 'sensor saturated'
    assert result.compensated is None
    # The same stamp again is refused like any repeated stamp (no new decision).
    repeated = pipeline.process(stamp, clipped)
    assert repeated.collision and 'does not advance' in repeated.fault
    # The collision holds through the release time, then ends on good readings.
    release = pipeline.config.detection.release_time
    flags = []
    names = dynamics.description.joint_names
    for k in range(1, 120):
        t = stamp + 0.001 * k
        if k % 2 == 0:
            pipeline.add_joint_state(t + 0.012, names, q, np.zeros(3))
        flags.append(pipeline.process(t, wrench).collision)
    held = int(release / 0.001)
    assert all(flags[:held - 2]), 'released before the release time'
    assert not any(flags[held + 5:]), 'not released on good readings'
    assert not pipeline.collision


# -- time jumping back --------------------------------------------------------------------


def test_one_wrench_stamped_far_in_the_past_is_a_stray_not_a_time_loop(paper_params):
    dynamics, pipeline = tp._setup(paper_params)
    motion = tp._sinusoids(3, seed=7)
    before = tp._run(pipeline, dynamics, motion, 2.0, 2.3)
    assert all(r.fault is None and not r.collision for r in before)
    last = before[-1].stamp
    q, dq, ddq = motion(last - 1.0)
    stray = pipeline.process(last - 1.0, dynamics.sensor_wrench(q, dq, ddq))
    assert stray.collision, 'a stray sample is not judged unsafe (fail-safe)'
    assert stray.fault and 'before the last' in stray.fault
    assert pipeline.predictor.latest_stamp > last, 'the buffers were reset by one stray'
    # The next good sample is judged as if the stray had not come.
    t = last + 0.001
    q, dq, ddq = motion(t)
    good = pipeline.process(t, dynamics.sensor_wrench(q, dq, ddq))
    assert good.fault is None and not good.collision
    assert np.abs(good.compensated).max() < 0.05


def test_strays_interleaved_with_good_samples_never_reset(paper_params):
    dynamics, pipeline = tp._setup(paper_params)
    motion = tp._sinusoids(3, seed=8)
    tp._run(pipeline, dynamics, motion, 2.0, 2.2)
    names = dynamics.description.joint_names
    t = 2.2
    for k in range(200):
        t += 0.001
        q, dq, ddq = motion(t)
        if k % 2 == 0:
            pipeline.add_joint_state(t + 0.0004, names, q, dq)
        good = pipeline.process(t, dynamics.sensor_wrench(q, dq, ddq))
        assert good.fault is None and not good.collision, good.fault
        if k % 3 == 0:  # a second publisher replaying a recording from a second ago
            q, dq, ddq = motion(t - 1.0)
            assert pipeline.process(t - 1.0, dynamics.sensor_wrench(q, dq, ddq)).fault


def test_a_sustained_jump_back_of_the_wrenches_resets(paper_params):
    dynamics, pipeline = tp._setup(paper_params)
    motion = tp._sinusoids(3, seed=9)
    before = tp._run(pipeline, dynamics, motion, 2.0, 2.3)
    restart = before[-1].stamp - 1.0
    count = pipeline.config.jump_back_samples
    results = []
    for k in range(count):
        q, dq, ddq = motion(restart + 0.001 * k)
        results.append(pipeline.process(restart + 0.001 * k, dynamics.sensor_wrench(q, dq, ddq)))
    assert all(r.collision for r in results)
    assert all('before the last' in r.fault for r in results[:-1])
    # The last one of the run reset the buffers: the old timeline's joint states are gone.
    assert pipeline.predictor.latest_stamp == -math.inf
    # The joint states follow onto the new timeline, and the samples are judged again.
    after = tp._run(pipeline, dynamics, motion, restart + 0.01, restart + 0.2)
    assert not any(r.collision for r in after[-50:])


def _replay(pipeline, events):
    """
    Feed the cell's ``events`` one by one; return each one's answers and the resets.

    The answers as :func:`test_batch._apply` gives them, a wrench's as
    ``[('wrench', result)]``; the resets as the indices of the events that made them.
    A wrench that resets must have been foreseen by :meth:`Pipeline.could_reset`.
    """
    calls = []
    reset = pipeline.reset

    def counted():
        calls.append(None)
        reset()

    pipeline.reset = counted
    answers, resets = [], []
    for i, event in enumerate(events):
        before = len(calls)
        if event[0] == 'wrench':
            foreseen = pipeline.could_reset([event[1]])
            answers.append([('wrench', pipeline.process(event[1], event[2], event[3]))])
            assert foreseen or len(calls) == before, 'a reset could_reset did not foresee'
        else:
            answers.append(tb._apply(pipeline, event))
        if len(calls) > before:
            resets.append(i)
    return answers, resets


def _results(answers):
    return [answer[0][1] for answer in answers if answer[0][0] == 'wrench']


def _assert_judged(results, start):
    """Assert the simulated push (8 N from 0.25 s for 0.2 s) flagged, free motion not."""
    free = [r for r in results if start < r.stamp < 0.25]
    pushed = [r for r in results if 0.26 < r.stamp < 0.44]
    assert free and all(r.fault is None and not r.collision for r in free)
    assert pushed and all(r.collision and r.compensated is not None for r in pushed)


@pytest.mark.parametrize('at', (0.23, 0.3))  # s: in free motion, during the push
def test_one_joint_state_stamped_far_in_the_past_is_refused_and_changes_nothing(at):
    events = tb._stream('paper', 0.6)
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    i = next(i for i in joints if events[i][1] > at)
    # The driver sends a message of 0.2 s ago again (a reconnect, a latched message).
    stale = next(events[k] for k in joints if events[k][1] >= events[i][1] - 0.2)
    strayed = events[:i + 1] + [stale] + events[i + 1:]
    twin, twin_resets = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), events)
    pipeline = Pipeline(tb._dynamics('paper'), tb._config('paper'))
    ours, resets = _replay(pipeline, strayed)
    assert resets == [] and twin_resets == []
    (kind, problem), settled = ours[i + 1]
    assert kind == 'joint_state' and 'before the newest (1 in a row' in problem, problem
    assert 'sample dropped' in problem and settled == ('settle', ())
    # Every answer before and after it is the twin's, bit for bit.
    tb._assert_same(ours[:i + 1] + ours[i + 2:], twin)
    _assert_judged(_results(twin), 0.05)


@pytest.mark.parametrize('every, back, burst', [
    (10, 0.2, 1),  # every 10th joint state followed by one of 0.2 s ago
    (50, 0.5, 1),  # a bag played on the side, half a second late: a 10 Hz stray source
    (25, 0.3, PipelineConfig().joint_jump_back_samples - 1),  # bursts: one short of a loop
])
def test_far_past_joint_states_interleaved_with_the_stream_never_reset(every, back, burst):
    events = tb._stream('paper', 2.0)
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    strayed, strays = [], 0
    for i, event in enumerate(events):
        strayed.append(event)
        if event[0] == 'joint_state' and event[1] > back and joints.index(i) % every == 0:
            earlier = [events[k] for k in joints if events[k][1] >= event[1] - back][:burst]
            strayed += earlier
            strays += len(earlier)
    twin, _ = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), events)
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), strayed)
    assert resets == [], f'{len(resets)} resets'
    problems = [answer[0][1] for answer in ours if answer[0][0] == 'joint_state']
    refused = [problem for problem in problems if problem and 'before the newest' in problem]
    assert len(refused) == strays >= 10, 'a stray not reported'
    assert any(f'({burst} in a row' in problem for problem in refused)
    # No sample unknown after the warm-up, each judged as the twin judges it.
    results = _results(ours)
    assert not [r for r in results if r.stamp > 0.05 and r.compensated is None]
    tb._assert_same(results, _results(twin))
    _assert_judged(results, 0.05)


def _played_twice(lag, rate, first=0.35, second=0.6):
    """
    Return the cell's recording played for ``first`` s, then again from its start.

    The events as they are delivered (joint states at ``rate`` Hz, ``lag`` s before the
    wrenches of their stamp; the second play ``first`` s after the first), and for each
    event its play (0 or 1).
    """
    keyed = []
    for play, length in enumerate((first, second)):
        for event in tb._stream('paper', length, CellConfig(joint_state_rate=rate), lag=lag):
            delivered = event[1] - lag if event[0] == 'joint_state' else event[1]
            keyed.append((play * first + delivered, len(keyed), play, event))
    keyed.sort(key=lambda entry: entry[:2])
    return [entry[3] for entry in keyed], [entry[2] for entry in keyed]


@pytest.mark.parametrize('lag, rate', [  # s, joint states delivered that early; Hz
    (0.02, 500.0),  # the joint states jump back first
    (0.0, 500.0),  # at once: the wrenches' tenth comes before the fifth joint state
    (-0.02, 500.0),  # the wrenches first, the old timeline's last joint states after it
    (-0.02, 100.0),
])
def test_a_time_loop_resets_once_and_the_new_timeline_is_judged_as_a_fresh_pipeline(
        lag, rate):
    # The recording played again from its start while a push is active.
    events, plays = _played_twice(lag, rate)
    config = tb._config('paper')
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), config), events)
    assert len(resets) == 1, resets
    at = resets[0]
    looped = plays.index(1)
    assert _results(ours[:looped])[-1].collision
    # Found by the first count to fill: the fifth joint state or the tenth wrench of the
    # second play (its first joint state, stamped 0, is no valid time).
    joints = [k for k in range(looped, len(events)) if plays[k] == 1
              and events[k][0] == 'joint_state' and events[k][1] > 0.0]
    wrenches = [k for k in range(looped, len(events))
                if plays[k] == 1 and events[k][0] == 'wrench']
    assert at == min(joints[config.joint_jump_back_samples - 1],
                     wrenches[config.jump_back_samples - 1])
    # Before it, the first play is judged as if the second had not begun (its samples
    # refused, unknown: unsafe; its joint states refused), ...
    first = [k for k in range(at) if plays[k] == 0]
    alone, _ = _replay(Pipeline(tb._dynamics('paper'), config),
                       [event for event, play in zip(events, plays) if play == 0])
    tb._assert_same([ours[k] for k in first], alone[:len(first)])
    early = [ours[k] for k in range(looped, at) if plays[k] == 1]
    assert all(r.collision and r.compensated is None for r in _results(early))
    problems = [answer[0][1] for answer in early if answer[0][0] == 'joint_state']
    assert all(problem is None or 'before the newest' in problem or 'stamp 0.0 is not' in problem
               for problem in problems)
    # ... after it, the first play's last samples on their way are unknown, its last joint
    # states refused, ...
    late = [ours[k] for k in range(at + 1, len(events)) if plays[k] == 0]
    assert all(r.collision and r.compensated is None for r in _results(late))
    assert all("the old timeline's" in answer[0][1] for answer in late
               if answer[0][0] == 'joint_state')
    # ... and the second play is judged as by a fresh pipeline fed it from there: the other
    # stream's new timeline taken at once, nothing judged against the old one.
    second = [k for k in range(at, len(events)) if plays[k] == 1]
    fresh, fresh_resets = _replay(Pipeline(tb._dynamics('paper'), config),
                                  [events[k] for k in second])
    assert fresh_resets == []
    if events[at][0] == 'joint_state':
        assert ours[at][0] == ('joint_state', 'joint state time jumped back; buffers reset')
        tb._assert_same(ours[at][1:], fresh[0][1:])
    else:
        tb._assert_same(ours[at], fresh[0])
    tb._assert_same([ours[k] for k in second[1:]], fresh[1:])
    _assert_judged(_results(fresh), 0.15)  # past the warm-up (100 ms at 100 Hz)


def test_when_the_wrenches_alone_jump_back_the_joint_states_wait_a_timeout_at_most():
    # Ten wrenches of 0.1 s ago in a row (the sensor's driver restarted on an old clock,
    # then caught up): the wrenches' count resets. The joint states never jumped: those
    # up to the timeout after the newest one forgotten are refused as the old timeline's
    # last, then the stream is taken again, judged as by a fresh pipeline from there.
    events = tb._stream('paper', 0.6)
    at = next(i for i, event in enumerate(events) if event[0] == 'wrench' and event[1] > 0.12)
    early = [event for event in events
             if event[0] == 'wrench' and event[1] >= events[at][1] - 0.1][:10]
    jumped = events[:at] + early + events[at:]
    config = tb._config('paper')
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), config), jumped)
    assert resets == [at + 9]
    forgotten = max(event[1] for event in events[:at] if event[0] == 'joint_state')
    refused = [k for k in range(at + 10, len(jumped)) if jumped[k][0] == 'joint_state'
               and ours[k][0][1] is not None]
    assert refused and all("the old timeline's" in ours[k][0][1] for k in refused)
    assert all(forgotten < jumped[k][1] <= forgotten + config.joint_state.timeout
               for k in refused)
    taken = refused[-1] + 1
    while jumped[taken][0] != 'joint_state':
        taken += 1
    assert all(r.collision for r in _results(ours[at:taken]))
    fresh, _ = _replay(Pipeline(tb._dynamics('paper'), config), jumped[taken:])
    tb._assert_same(ours[taken:], fresh)
    _assert_judged(_results(fresh), jumped[taken][1] + 0.03)


# -- time jumping forward -----------------------------------------------------------------


STRAY_Q = (0.4, -0.3, 0.2)  # rad: the stray publisher's robot is elsewhere


def _ahead(event, by):
    """Return a joint state like ``event`` stamped ``by`` s later, at another pose."""
    _, stamp, names, _, dq = event
    return ('joint_state', stamp + by, names, STRAY_Q, dq)


def _without_problems(answers):
    """Drop each joint state's problem string (the settle answer after it stays)."""
    return [[part for part in answer if part[0] != 'joint_state'] for answer in answers]


@pytest.mark.parametrize('at, by', [
    (0.23, 1.0),  # in free motion, a clock a second ahead
    (0.3, 1.7e9),  # during the push, a wall-clock publisher beside simulated time
    (0.3, 0.06),  # just beyond the timeout (0.05 s) ahead
])
def test_one_joint_state_stamped_far_ahead_is_held_refused_and_changes_nothing(at, by):
    events = tb._stream('paper', 0.6)
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    i = next(i for i in joints if events[i][1] > at)
    strayed = events[:i + 1] + [_ahead(events[i], by)] + events[i + 1:]
    twin, _ = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), events)
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), strayed)
    assert resets == []
    (kind, problem), settled = ours[i + 1]
    assert kind == 'joint_state' and 'held until the next one confirms it' in problem, problem
    assert settled == ('settle', ())
    # The next joint state continues the robot's stream: the held one was a stray.
    after = next(k for k in range(i + 2, len(strayed)) if strayed[k][0] == 'joint_state')
    assert 'a stray; sample dropped' in ours[after][0][1], ours[after][0][1]
    assert twin[after - 1][0] == ('joint_state', None)
    # Every answer is the twin's, bit for bit (the next joint state's but its problem).
    rest = ours[:i + 1] + ours[i + 2:]
    tb._assert_same(_without_problems(rest), _without_problems(twin))
    tb._assert_same([answer for k, answer in enumerate(rest) if k != after - 1],
                    [answer for k, answer in enumerate(twin) if k != after - 1])
    _assert_judged(_results(twin), 0.05)


@pytest.mark.parametrize('every, by', [
    (50, (1.7e9,)),  # a wall-clock publisher at 10 Hz beside the simulated robot at 500 Hz
    (10, (0.5,)),  # a driver whose clock runs half a second ahead, at 50 Hz
    (25, (0.5, 1.7e9)),  # both, one after the other: the second does not continue the first
])
def test_far_ahead_joint_states_interleaved_with_the_stream_never_reset(every, by):
    events = tb._stream('paper', 2.0)
    joints = [i for i, event in enumerate(events) if event[0] == 'joint_state']
    strayed, strays = [], 0
    for i, event in enumerate(events):
        strayed.append(event)
        if event[0] == 'joint_state' and joints.index(i) % every == every // 2:
            strayed += [_ahead(event, offset) for offset in by]
            strays += len(by)
    twin, _ = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), events)
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), strayed)
    assert resets == [], f'{len(resets)} resets'
    problems = [answer[0][1] for answer in ours if answer[0][0] == 'joint_state']
    assert sum('held until' in p for p in problems if p) == strays >= 20
    assert sum('a stray; sample dropped' in p for p in problems if p) == strays
    # The robot's own joint states are never refused (none looks far in the past).
    assert not [p for p in problems if p and 'before the newest' in p]
    results = _results(ours)
    assert not [r for r in results if r.stamp > 0.05 and r.compensated is None]
    tb._assert_same(results, _results(twin))
    _assert_judged(results, 0.05)


def test_a_stream_resuming_after_a_gap_is_judged_again_and_never_against_a_stray():
    # No joint states for 200 ms while the wrenches go on (unknown: the joint states too
    # old); meanwhile a stray far ahead. The stream resumes near the wrenches' clock.
    pushes = ((0.36, 0.1, 8.0),)
    events = tb._stream('paper', 0.6, pushes=pushes, gap=(0.1, 0.3))
    at = next(i for i, event in enumerate(events) if event[0] == 'joint_state'
              and event[1] >= 0.3)
    middle = next(i for i, event in enumerate(events) if event[1] > 0.2)
    stray = _ahead(events[at], 0.7)
    strayed = events[:middle] + [stray] + events[middle:]
    gapped, _ = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), events)
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')), strayed)
    assert resets == []
    assert 'held until' in ours[middle][0][1]
    assert 'a stray; sample dropped' in ours[at + 1][0][1]
    # Never judged against the stray: every answer that of the stream without it.
    rest = ours[:middle] + ours[middle + 1:]
    tb._assert_same(_without_problems(rest), _without_problems(gapped))
    # Unknown (unsafe) from the timeout after the last joint state until the resumption,
    # judged again from it (its causal window across the gap, thresholds widened); once
    # the window is past the gap, compensated as if there had been no gap, bit for bit
    # (the thresholds within 0.03 N: the stream's noise is measured over the gap too).
    results = _results(ours)
    stale = [r for r in results if 0.15 < r.stamp < 0.3]
    assert stale and all(r.collision and r.compensated is None for r in stale)
    assert all(r.compensated is not None for r in results if r.stamp > 0.3)
    whole, _ = _replay(Pipeline(tb._dynamics('paper'), tb._config('paper')),
                       tb._stream('paper', 0.6, pushes=pushes))
    judged = {r.stamp: r for r in _results(whole)}
    later = [r for r in results if r.stamp > 0.31]
    tb._assert_same([r.compensated for r in later], [judged[r.stamp].compensated for r in later])
    assert max(np.abs(r.thresholds - judged[r.stamp].thresholds).max() for r in later) < 0.03
    assert all(r.collision for r in later if 0.365 < r.stamp < 0.46)
    assert not any(r.collision for r in results if 0.3 < r.stamp < 0.36)


def _skipped(lag, skip=0.5, first=0.2, length=1.2):
    """
    Return the cell's recording played to ``first`` s, then on from ``first + skip`` s.

    A bag skipped ahead: both streams' stamps jump by ``skip`` s while their delivery goes
    on (joint states delivered ``lag`` s before the wrenches of their stamp). The events
    in delivery order, and for each its part (0 before the skip, 1 after).
    """
    pushes = ((0.9, 0.15, 8.0),)
    keyed = []
    for event in tb._stream('paper', length, pushes=pushes, lag=lag):
        part = int(event[1] >= first + skip)
        if event[1] < first or part:
            delivered = event[1] - lag if event[0] == 'joint_state' else event[1]
            keyed.append((delivered - part * skip, len(keyed), part, event))
    keyed.sort(key=lambda entry: entry[:2])
    return [entry[3] for entry in keyed], [entry[2] for entry in keyed]


@pytest.mark.parametrize('lag', (0.02, 0.0, -0.02))  # s: the joint states first, together, last
def test_both_streams_skipping_ahead_reset_once_and_are_judged_as_a_fresh_pipeline(lag):
    events, parts = _skipped(lag)
    config = tb._config('paper')
    ours, resets = _replay(Pipeline(tb._dynamics('paper'), config), events)
    assert len(resets) == 1, resets
    at = resets[0]
    assert ours[at][0] == ('joint_state', 'joint state time jumped forward; buffers reset')
    first = next(k for k in range(len(events)) if parts[k] and events[k][0] == 'joint_state')
    # Held until the next confirmed it (ahead of the wrenches), or taken at once (the
    # wrenches jumped first).
    held = 'held until the next one confirms it' in ours[first][0][1]
    following = next(k for k in range(first + 1, len(events)) if events[k][0] == 'joint_state')
    assert at == (following if held else first)
    assert held == (lag > 0.0) or lag == 0.0
    # Before it, the first part judged as if the skip had not come; ...
    alone, _ = _replay(Pipeline(tb._dynamics('paper'), config),
                       [event for event, part in zip(events, parts) if not part])
    before = [k for k in range(at) if not parts[k]]
    tb._assert_same([ours[k] for k in before], alone[:len(before)])
    # ... every sample after the skip and before the reset, and every one of the first
    # part after it, unknown: unsafe, never judged across the skip; ...
    unjudged = [ours[k] for k in range(len(events)) if events[k][0] == 'wrench'
                and (parts[k] and k < at or not parts[k] and k > at)]
    assert all(r.collision and r.compensated is None for r in _results(unjudged))
    # ... from the skip on, judged as a fresh pipeline fed the second part judges it.
    second = [k for k in range(first, len(events)) if parts[k] and (k >= at or k == first)]
    fresh, fresh_resets = _replay(Pipeline(tb._dynamics('paper'), config),
                                  [events[k] for k in second])
    assert fresh_resets == []
    tb._assert_same(_without_problems([ours[k] for k in second]), _without_problems(fresh))
    tb._assert_same([ours[k] for k in second if k > at], fresh[second.index(at) + 1:])
    results = _results([ours[k] for k in second])
    assert all(r.collision for r in results if r.compensated is None)
    free = [r for r in results if 0.75 < r.stamp < 0.9]
    assert free and all(r.fault is None and not r.collision for r in free)
    assert all(r.collision for r in results if 0.91 < r.stamp < 1.04)


# -- localization -------------------------------------------------------------------------


def test_the_localizer_sees_each_frame_at_the_pose_of_its_stamp(paper_params):
    # Joint states at 100 Hz, the links sweeping at up to 1 m/s: between two joint states
    # a link moves up to 10 mm, so the nearest joint state's pose is up to 5 mm off.
    dynamics, pipeline = tp._setup(paper_params)
    motion = tp._sinusoids(3, seed=3, amplitude=(0.5, 0.6), omega=(2.5, 3.0))
    frames = []
    localizer = pipeline.settled.localizer
    add = localizer.add

    def recording(stamp, wrench, sensor_M_links):
        frames.append((stamp, sensor_M_links))
        add(stamp, wrench, sensor_M_links)

    localizer.add = recording
    link = 3
    local = tp._local_point(dynamics, link, [0.0, 0.02, 0.0])
    extra, _ = tp._push(dynamics, link, local, 2.1, 0.2, 40.0, np.array([0.0, 0.0, -1.0]))
    results = tp._run(pipeline, dynamics, motion, 2.0, 2.35, extra=extra, joint_period=0.01)
    assert any(r.collision for r in results)
    assert len(frames) > 100
    errors, moved = [], []
    for stamp, poses in frames:
        exact = dynamics.sensor_M_links(motion(stamp)[0])
        errors.append(np.linalg.norm(tp._transform(poses[link], local)
                                     - tp._transform(exact[link], local)))
        later = dynamics.sensor_M_links(motion(stamp + 0.005)[0])
        moved.append(np.linalg.norm(tp._transform(later[link], local)
                                    - tp._transform(exact[link], local)))
    assert max(moved) > 0.002, 'the motion is too slow to tell the poses apart'
    assert max(errors) < 2e-4, f'frame poses off by up to {max(errors) * 1e3:.2f} mm'


def _frame(point, force):
    return np.concatenate((force, np.cross(point, force)))


@pytest.fixture
def projection(paper_params):
    dynamics, _ = tp._setup(paper_params)
    q = np.array([0.3, -0.4, 0.5])
    poses = dynamics.sensor_M_links(q)
    point = tp._transform(poses[3], tp._local_point(dynamics, 3, [0.0, 0.0, 0.0]))

    def run(forces, points=None):
        localizer = ProjectionLocalizer(dynamics.skeletons, LocalizationConfig())
        for k, force in enumerate(forces):
            at = point if points is None else points[k]
            localizer.add(0.001 * k, _frame(at, np.asarray(force, dtype=float)), poses)
        return localizer.estimate()
    return run, point


def test_projection_with_crossing_lines_is_well_conditioned(projection):
    run, point = projection
    estimate = run([[30.0, 0.0, -20.0], [0.0, 25.0, -25.0]])
    np.testing.assert_allclose(estimate.point, point, atol=1e-9)
    assert estimate.well_conditioned
    assert 0.2 < estimate.conditioning <= 1.0


def test_projection_with_nearly_parallel_lines_is_not_well_conditioned(projection):
    run, point = projection
    force = np.array([20.0, 5.0, -30.0])
    axis = np.cross(force, [0.0, 0.0, 1.0])
    tilted = force + math.radians(0.5) * np.linalg.norm(force) * axis / np.linalg.norm(axis)
    estimate = run([force, tilted])
    assert estimate is not None
    # The exact frames meet at the point, but 0.5° apart they fix it along the line only
    # to noise / (|F| sin 0.5°): centimetres for the 0.01 N m moment-noise floor.
    assert not estimate.well_conditioned
    assert estimate.conditioning < 0.01


def test_projection_whose_lines_do_not_meet_is_not_well_conditioned(projection):
    run, point = projection
    # The contact moved 5 cm between the two frames (a sliding or a moving contact): the
    # lines are skew, the seed's point fits neither frame.
    moved = point + np.array([0.0, 0.05, 0.0])
    estimate = run([[30.0, 0.0, -20.0], [0.0, 25.0, -25.0]], points=[point, moved])
    assert estimate.residual > 0.5
    assert not estimate.well_conditioned
