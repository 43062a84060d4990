"""
The immediate check against its q̈-error set: sound, tight, and no new false events.

A contact-free compensated wrench is r = B e + s: B the load's sensitivity to q̈, e the q̈
error within its bound (motion part per joint, noise part in quadrature), s within the
nominal thresholds per axis. The oracles: residuals built from that model inside their
bounds (never an excess), the least excess itself as scipy's linear program (the
Chebyshev distance of r / δ from B / δ times the box of e), the per-axis test written
out as the seed's widened thresholds, and the simulated cell (truth) against the
detector's exact and perturbed models.
"""

from collision_detector import config
from collision_detector import detection
from collision_detector.detection import DetectionConfig
from collision_detector.detection import ErrorModel
from collision_detector.detection import ErrorSet
from collision_detector.detection import judge
from collision_detector.detection import set_excess
from collision_detector.joint_state import JointStateConfig
from collision_detector.model.description import description_from_params
from collision_detector.model.description import RigidBody
from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.pipeline import PipelineConfig
from collision_detector.sim.cell import CellConfig
from collision_detector.sim.cell import SimulatedCell
from collision_detector.sim.cell import surface_push
from collision_detector.sim.model_error import perturbed_params
from collision_detector.sim.trajectory import faster_cycle
from collision_detector.sim.trajectory import MotionCycle
from collision_detector.sim.trajectory import peak_jerk
import numpy as np
import pytest
from scipy.optimize import linprog
import test_settled_bound as settled_bound_test

WARM_UP = 0.3  # s: the noise estimate and the first windows
SIX_DOF_CYCLE = MotionCycle(targets=(0.6, -0.5, 0.7, -0.6, 0.5, 0.8),
                            accelerations=(0.6, 0.4, 0.6, 1.0, 1.0, 1.2))


def _least_excess(r, nominal, acceleration, reach, other=None):
    """
    Return the least x with r = B e + s, |e_j| <= reach_j, |s_k| <= δ_k (1 + x) + o_k: an LP.

    Variables (e, x): minimise x subject to ±(r - B e)_k / δ_k - o_k / δ_k - 1 <= x.
    """
    scaled, ratio = acceleration / nominal[:, None], r / nominal
    offset = np.zeros(6) if other is None else other / nominal
    n = scaled.shape[1]
    column = -np.ones((6, 1))
    bounds = [(-b, b) for b in reach] + [(None, None)]
    found = linprog(np.r_[np.zeros(n), 1.0],
                    A_ub=np.vstack((np.hstack((-scaled, column)), np.hstack((scaled, column)))),
                    b_ub=np.concatenate((1.0 + offset - ratio, 1.0 + offset + ratio)),
                    bounds=bounds, method='highs')
    assert found.status == 0
    return found.fun


def _axis_excess(r, nominal, acceleration, motion, noise, held=0.0, other=None):
    """Return the per-axis excess, thresholds δ + Σ|B|(m + held) + 3 sqrt(Σ B² σ²) + o."""
    widening = (np.abs(acceleration) @ (motion + held)
                + 3.0 * np.sqrt((acceleration ** 2) @ (noise ** 2)))
    if other is not None:
        widening = widening + other
    return float(np.max((np.abs(r) - nominal - widening) / nominal))


def _random_case(rng, n):
    acceleration = rng.normal(size=(6, n)) * rng.uniform(0.2, 3.0, (6, 1))
    nominal = np.concatenate((rng.uniform(0.3, 0.8, 3), rng.uniform(0.03, 0.08, 3)))
    motion = rng.uniform(0.0, 0.2, n)
    noise = rng.uniform(0.0, 0.03, n)
    return acceleration, nominal, motion, noise


def _inside(rng, acceleration, nominal, motion, noise, held=0.0, other=None):
    """Return a residual the model allows: e within m + held and 3σ, s within δ + o."""
    n = len(motion)
    e_motion = rng.uniform(-1.0, 1.0, n) * (motion + held)
    direction = rng.normal(size=n)
    # The noise part on the 3σ ellipsoid's surface or inside it.
    e_noise = 3.0 * noise * direction / np.linalg.norm(direction) * rng.uniform(0.0, 1.0)
    corner = rng.choice((-1.0, 1.0), 6) * rng.uniform(0.9, 1.0, 6)
    s = corner * (nominal + (0.0 if other is None else other))
    return acceleration @ (e_motion + e_noise) + s


@pytest.mark.parametrize('n', [3, 6, 7])
def test_residuals_the_model_allows_never_exceed(n):
    rng = np.random.default_rng(n)
    for _ in range(300):
        acceleration, nominal, motion, noise = _random_case(rng, n)
        held = rng.choice((0.0, rng.uniform(0.0, 0.3)))
        other = rng.uniform(0.0, 0.2, 6) * nominal if rng.uniform() < 0.5 else None
        model = ErrorModel(acceleration, nominal, motion, noise)
        r = _inside(rng, acceleration, nominal, motion, noise, held, other)
        assert set_excess(r, nominal, ErrorSet(model, held, other)) <= 1e-9


@pytest.mark.parametrize('n', [3, 6, 7])
def test_the_bound_lies_between_the_axes_and_the_least_excess(n):
    rng = np.random.default_rng(10 + n)
    gains = []
    for _ in range(200):
        acceleration, nominal, motion, noise = _random_case(rng, n)
        held = rng.choice((0.0, rng.uniform(0.0, 0.3)))
        other = rng.uniform(0.0, 0.2, 6) * nominal if rng.uniform() < 0.5 else None
        reach = motion + held
        # Wrenches a contact may add: inside the box hull often, outside the set often.
        r = (acceleration @ (rng.uniform(-2.0, 2.0, n) * reach)
             + rng.uniform(-1.5, 1.5, 6) * nominal)
        model = ErrorModel(acceleration, nominal, motion, noise)
        axes = _axis_excess(r, nominal, acceleration, motion, noise, held, other)
        found = ErrorSet(model, held, other)
        judged, _ = judge(r, nominal + _widening(acceleration, motion, noise, held, other),
                          nominal, 0.5, lambda: found, margin=np.inf)
        bound = set_excess(r, nominal, found)
        # The set's noise part (3σ in quadrature) contains the box of 3σ / sqrt(n) and
        # lies in the box of 3σ: the LP over those brackets the least excess.
        inner = _least_excess(r, nominal, acceleration, reach + 3.0 * noise / np.sqrt(n),
                              other)
        outer = _least_excess(r, nominal, acceleration, reach + 3.0 * noise, other)
        assert axes - 1e-12 <= judged <= inner + 1e-9
        assert bound <= inner + 1e-9
        if axes <= 0.0 and np.any(np.abs(r) > nominal):  # else the set is not asked
            assert judged == pytest.approx(max(axes, bound), abs=1e-12)
        if bound == -np.inf:
            assert outer <= 1e-9  # said inside: the least excess is not positive
        gains.append(max(axes, bound) - axes)
    # The set is tighter than its box hull in a good share of these wrenches.
    assert np.mean(np.array(gains) > 0.05) > 0.2


def _widening(acceleration, motion, noise, held=0.0, other=None):
    widening = (np.abs(acceleration) @ (motion + held)
                + 3.0 * np.sqrt((acceleration ** 2) @ (noise ** 2)))
    return widening if other is None else widening + other


def test_on_three_joints_without_noise_the_bound_is_the_least_excess():
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(300):
        acceleration, nominal, motion, _ = _random_case(rng, 3)
        r = (acceleration @ (rng.uniform(-2.0, 2.0, 3) * motion)
             + rng.uniform(-1.5, 1.5, 6) * nominal)
        bound = set_excess(r, nominal, ErrorSet(ErrorModel(acceleration, nominal, motion,
                                                           np.zeros(3))))
        axes = _axis_excess(r, nominal, acceleration, motion, np.zeros(3))
        exact = _least_excess(r, nominal, acceleration, motion)
        if bound > -np.inf:
            # Every vertex of the dual is among the directions or the axes: the optimum.
            assert max(axes, bound) == pytest.approx(exact, abs=1e-9)
            checked += 1
        else:
            assert exact <= 1e-9
    assert checked > 100


def test_a_wrench_outside_range_b_is_flagged_where_the_axes_are_not():
    # 3 joints: range(B) is 3 of the wrench's 6 directions. Along a direction c orthogonal
    # to it (four axes K, c·B = 0), the wrench r = t δ sign(c) on K lies at Chebyshev
    # distance t from range(B) in δ units (c·r / Σ|c_k| δ_k = t, and e = 0 leaves t), so
    # at t = 1.4 it is 0.4 thresholds outside the set whatever the q̈ bound, while a q̈
    # bound of 0.3 rad/s² widens its axes by more than 0.4 thresholds.
    rng = np.random.default_rng(7)
    tried = 0
    for _ in range(100):
        acceleration, nominal, _, noise = _random_case(rng, 3)
        motion = np.full(3, 0.3)
        axes = np.sort(rng.choice(6, 4, replace=False))
        scaled = acceleration / nominal[:, None]
        normal = np.linalg.svd(scaled[axes].T)[2][-1]
        r = np.zeros(6)
        r[axes] = 1.4 * nominal[axes] * np.sign(normal)
        widened = nominal + _widening(acceleration, motion, noise)
        if not np.all(np.abs(r) < widened):
            continue
        tried += 1
        found = ErrorSet(ErrorModel(acceleration, nominal, motion, noise))
        axes_only, _ = judge(r, widened, nominal, 0.5)
        # Asked however far inside the widened box (the default margin asks within 1).
        with_set, _ = judge(r, widened, nominal, 0.5, lambda: found, margin=np.inf)
        assert axes_only <= 0.0
        assert with_set == pytest.approx(0.4, abs=1e-9)
    assert tried > 20


def test_the_set_is_not_asked_for_inside_the_nominal_box_nor_beyond_the_thresholds():
    asked = []

    def error_set():
        asked.append(True)
        return None

    nominal = np.array([0.5, 0.5, 0.5, 0.05, 0.05, 0.05])
    widened = 3.0 * nominal
    for r in (0.9 * nominal, 3.5 * nominal):
        judge(r, widened, nominal, 0.5, error_set)
    assert not asked
    judge(2.5 * nominal, widened, nominal, 0.5, error_set)  # excess -0.5
    assert asked


def _paper_pipeline(params, cycle, model_params=None, **detection):
    truth = RobotDynamics(description_from_params(params))
    model = truth if model_params is None else RobotDynamics(
        config.read_description(model_params))
    thresholds = DetectionConfig(
        force_threshold=np.asarray(params['detection.force_threshold'], dtype=float),
        torque_threshold=np.asarray(params['detection.torque_threshold'], dtype=float),
        **detection)
    jerk = max(JointStateConfig().max_jerk, 1.05 * peak_jerk(cycle))
    pipeline = Pipeline(model, PipelineConfig(detection=thresholds,
                                              joint_state=JointStateConfig(max_jerk=jerk)))
    return truth, pipeline


def _run(pipeline, cell, seconds):
    """Feed the cell's streams; return (stamp, result) per wrench sample."""
    judged, _ = settled_bound_test._run(pipeline, cell, seconds)
    return [(stamp, result) for stamp, result, _ in judged]


def test_the_slow_one_newton_pushes_are_flagged_sooner(paper_params):
    # 1 N into link 2 on the seed's cycle, where the moment waits for thresholds widened
    # by the q̈ bound: the set test never later, and sooner where the push's wrench needs
    # more q̈ error than the bound allows.
    cycle = MotionCycle()
    onsets = (0.5, 1.5, 2.6, 3.9)
    latencies = {}
    for margin in (0.0, 1.0):  # no set test, the default
        truth, pipeline = _paper_pipeline(paper_params, cycle, set_margin=margin)
        pushes = [surface_push(truth, cycle, 2, 1, 0.5, (0.3, 0.8, -0.5), onset,
                               magnitude=1.0, duration=0.15) for onset in onsets]
        judged = _run(pipeline, SimulatedCell(truth, cycle, pushes), onsets[-1] + 0.2)
        latencies[margin] = np.array([
            min(stamp for stamp, result in judged
                if result.collision and push.onset <= stamp <= push.release) - push.onset
            for push in pushes])
        assert not any(result.onset for stamp, result in judged
                       if stamp > WARM_UP and not any(p.onset <= stamp <= p.release
                                                      for p in pushes))
    assert np.all(latencies[1.0] <= latencies[0.0] + 1e-9)
    assert np.max(latencies[0.0] - latencies[1.0]) >= 0.0015


def _inertias_off(params, level, seed):
    """Return the params with only the links' inertias off: a model error in motion alone."""
    wrong = perturbed_params(params, level, seed, base=False)
    return {**wrong, 'links.mass': params['links.mass'], 'links.com': params['links.com']}


def _no_false_event(pipeline, truth, cycle, seconds, seed, monkeypatch):
    """Run free motion; return how often the set was judged and the largest set excess."""
    judged_sets = []

    def counted(*args):
        value = set_excess_before(*args)
        judged_sets.append(value)
        return value

    set_excess_before = detection.set_excess
    monkeypatch.setattr(detection, 'set_excess', counted)
    judged = _run(pipeline, SimulatedCell(truth, cycle, (), CellConfig(seed=seed)), seconds)
    monkeypatch.setattr(detection, 'set_excess', set_excess_before)
    flagged = [round(stamp, 3) for stamp, result in judged
               if stamp > WARM_UP and result.collision]
    assert not flagged, f'{len(flagged)} samples flagged, from {flagged[0]} s'
    return len(judged_sets), max(judged_sets, default=-np.inf)


@pytest.mark.parametrize('factor', [1.0, 2.0, 3.0])
def test_no_false_event_on_the_paper_robots_cycle_exact_and_perturbed(
        paper_params, factor, monkeypatch):
    cycle = faster_cycle(factor, MotionCycle())
    # Exact; inertias off by up to 50 % (a pure ΔB q̈ and velocity-term error, in no
    # direction the set can explain); masses and centres of mass off by up to 0.3 %
    # (the static error too, just below what the settled check tolerates at 0.5 %).
    models = (None, _inertias_off(paper_params, 0.5, 1),
              perturbed_params(paper_params, 0.003, 2, base=False))
    asked = 0
    for k, model in enumerate(models):
        truth, pipeline = _paper_pipeline(paper_params, cycle, model)
        count, largest = _no_false_event(pipeline, truth, cycle, 0.5 * cycle.period + 0.5,
                                         20 + k, monkeypatch)
        asked += count
        assert largest <= 0.0
    if factor > 1.0:
        assert asked > 0  # the set was judged: faster motion leaves the nominal box


@pytest.mark.parametrize('error', ['exact', 'inertias', 'masses'])
def test_no_false_event_on_the_six_dof_arms_cycle_exact_and_perturbed(
        six_dof_params, error, monkeypatch):
    model = {'exact': None, 'inertias': _inertias_off(six_dof_params, 0.5, 3),
             'masses': perturbed_params(six_dof_params, 0.005, 4, base=False)}[error]
    truth, pipeline = _paper_pipeline(six_dof_params, SIX_DOF_CYCLE, model)
    count, largest = _no_false_event(pipeline, truth, SIX_DOF_CYCLE,
                                     0.5 * SIX_DOF_CYCLE.period, 30, monkeypatch)
    assert count > 0 and largest <= 0.0


def test_the_predictors_set_is_its_widening_along_the_held_path(paper_params):
    # The set's box hull, written out from acceleration_map (the oracle for B) and the
    # state's bounds, is the widening the predictor gives at every age.
    truth, pipeline = _paper_pipeline(paper_params, MotionCycle())
    cell = SimulatedCell(truth, MotionCycle(), ())
    for event in cell.run(1.2):
        if event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
    predictor = pipeline.predictor
    nominal = pipeline.config.detection.thresholds
    newest = predictor.latest_stamp
    state = predictor._immediate[-1].state
    acceleration = truth.acceleration_map(state.q)
    for age in (0.0, 0.0005, 0.004, 0.02):
        _, widening = predictor.immediate(newest + age)
        found = predictor.error_set(newest + age, nominal)
        np.testing.assert_allclose(found.model.scaled * nominal[:, None], acceleration,
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(found.held, pipeline.config.joint_state.max_jerk * age)
        expected = _widening(acceleration, found.model.motion, found.model.noise, found.held,
                             found.other)
        np.testing.assert_allclose(widening, expected, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(found.model.motion + 3.0 * found.model.noise,
                                   state.ddq_uncertainty, rtol=1e-12)
    assert found.other is not None  # 20 ms: the drift of q̇ and q counts
    # Between two joint states (a lagging wrench) there is none: two predictions mix.
    assert predictor.error_set(newest - 0.001, nominal) is None


def test_a_changed_threshold_or_payload_gives_a_new_set(paper_params):
    truth, pipeline = _paper_pipeline(paper_params, MotionCycle())
    for event in SimulatedCell(truth, MotionCycle(), ()).run(0.5):
        if event[0] == 'joint_state':
            pipeline.add_joint_state(*event[1:])
    predictor, nominal = pipeline.predictor, pipeline.config.detection.thresholds
    stamp = predictor.latest_stamp
    first = predictor.error_set(stamp, nominal).model
    assert predictor.error_set(stamp, nominal).model is first
    doubled = 2.0 * nominal
    np.testing.assert_allclose(predictor.error_set(stamp, doubled).model.scaled,
                               0.5 * first.scaled)
    heavy = RigidBody(3.0, np.array([0.0, 0.0, 0.05]), 0.01 * np.eye(3))
    pipeline.set_payload(heavy)
    moved = predictor.error_set(stamp, doubled).model
    state = predictor._immediate[-1].state
    np.testing.assert_allclose(moved.scaled * doubled[:, None],
                               truth.acceleration_map(state.q), rtol=1e-9, atol=1e-12)
