"""
The node started with broken params files: one clear line naming the parameter, exit 1.

Each case is the paper robot's file with one mistake; the node runs as a user runs it
(``python -m collision_detector.ros.node --ros-args --params-file ...``) in a subprocess on an
isolated DDS domain.
"""

import copy
import math
from pathlib import Path

import pytest
import ros_helpers as rh
import yaml

REPO_ROOT = Path(__file__).resolve().parent.parent
PAPER_ROBOT = REPO_ROOT / 'config' / 'paper_robot.yaml'
DOMAIN = rh.domain_id(2)


def _edit(tree, name, value):
    """Set (or, with value None, delete) a dotted parameter in a ros__parameters tree."""
    *path, leaf = name.split('.')
    for key in path:
        tree = tree.setdefault(key, {})
    if value is None:
        del tree[leaf]
    else:
        tree[leaf] = value


PAPER_INERTIA = yaml.safe_load(PAPER_ROBOT.read_text())['/**']['ros__parameters'][
    'links']['inertia']
# (case, parameter, value written to the file; None removes it)
BROKEN = [
    ('negative mass', 'links.mass', [-1.686, 2.489, 3.201]),
    ('wrong-length D-H a', 'dh.a', [0.0, 0.16937]),
    ('unknown D-H convention', 'dh.convention', 'craig'),
    ('missing inertia', 'links.inertia', None),
    ('indefinite inertia', 'links.inertia', [-1e-3] + PAPER_INERTIA[1:]),
    # every moment positive, yet indefinite (ixx iyy < ixy^2): no diagonal check catches it
    ('indefinite inertia, positive diagonal', 'links.inertia',
     PAPER_INERTIA[:1] + [1e-3] + PAPER_INERTIA[2:]),
    ('zero threshold', 'detection.force_threshold', [0.0, 0.4923, 0.4923]),
    ('negative threshold', 'detection.torque_threshold', [0.05, -0.05, 0.05]),
    ('string for a number', 'base.mass', 'heavy'),
    ('integers for doubles', 'gravity', [0, 0, -10]),
    ('mixed list', 'sensor.position', [0.0, 0, 0.0]),
    ('not a number', 'dh.alpha', [math.nan, -1.5707963267948966, 0.0]),
    ('out of range', 'detection.debounce_time', -0.5),
    ('negative payload', 'payload.mass', -1.0),
    ('unknown method', 'localization.method', 'guess'),
]


def _start(params_file):
    return rh.start_node(DOMAIN, ['--params-file', str(params_file)])


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Start the node on every broken file at once; return case -> (returncode, stderr)."""
    document = yaml.safe_load(PAPER_ROBOT.read_text())
    folder = tmp_path_factory.mktemp('broken')
    procs = {}
    for case, name, value in BROKEN:
        broken = copy.deepcopy(document)
        _edit(broken['/**']['ros__parameters'], name, value)
        path = folder / (case.replace(' ', '_') + '.yaml')
        path.write_text(yaml.safe_dump(broken))
        procs[case] = _start(path)
    # Generous: the processes start side by side, each importing rclpy and Pinocchio, on a
    # machine that may be busy; only a node that never exits runs into it.
    return rh.outcomes(procs, timeout=90.0)


@pytest.mark.parametrize('case, name, value', BROKEN, ids=[case for case, _, _ in BROKEN])
def test_broken_params_file_is_refused(runs, case, name, value):
    rh.assert_refused(runs[case], name)


def test_valid_params_file_starts_and_stops_on_sigint():
    proc = _start(PAPER_ROBOT)
    rh.start_line_then_sigint(proc, 'robot with 3 joints')


def test_empty_optional_arrays_and_saturation_from_a_file(tmp_path):
    """An empty list in a file arrives untyped (NOT_SET): an optional array not given."""
    from collision_detector.ros.node import CollisionDetectorNode

    document = yaml.safe_load(PAPER_ROBOT.read_text())
    tree = document['/**']['ros__parameters']
    tree['skeleton'] = {'tip': []}
    tree['sensor']['saturation'] = []
    empty = tmp_path / 'empty.yaml'
    empty.write_text(yaml.safe_dump(document))
    tree['sensor']['saturation'] = [100.0, 100.0, 200.0, 5.0, 5.0, 5.0]
    tree['skeleton']['tip'] = [0.2, 0.0, 0.0]
    given = tmp_path / 'given.yaml'
    given.write_text(yaml.safe_dump(document))
    for path, saturation, tip in ((empty, None, [0.209368, 0.0, 0.0]),
                                  (given, [100.0, 100.0, 200.0, 5.0, 5.0, 5.0], [0.2, 0.0, 0.0])):
        with rh.ros_context(DOMAIN, ['--ros-args', '--params-file', str(path)]) as context:
            node = CollisionDetectorNode(context=context)
            try:
                config = node.pipeline.config
                assert (None if config.saturation is None else config.saturation.tolist()) \
                    == saturation
                # The tip closes the last link's skeleton.
                assert node.pipeline.dynamics.skeletons[-1][-1].tolist() == pytest.approx(tip)
            finally:
                node.destroy_node()


def test_defaults_match_the_core_and_changes_are_validated():
    from collision_detector import config as schema
    from collision_detector.pipeline import PipelineConfig
    from collision_detector.ros import parameters as params
    from rclpy.parameter import Parameter

    config = schema.read_pipeline_config({})
    core = PipelineConfig()
    assert config.detection.thresholds.tolist() == core.detection.thresholds.tolist()
    assert (config.joint_state, config.localization, config.fail_safe, config.tare_samples) \
        == (core.joint_state, core.localization, core.fail_safe, core.tare_samples)
    settings = params.read_node_settings({})
    assert (settings.tare_timeout, settings.diagnostics_period) == (5.0, 1.0)

    current = {'detection.force_threshold': [0.4923] * 3}
    assert params.validate_change(
        current, [Parameter('detection.force_threshold', value=[1.0, 2.0, 3.0])]).successful
    assert current == {'detection.force_threshold': [0.4923] * 3}  # no side effect
    for name, value in (('detection.debounce_time', -1.0), ('joint_state_timeout', -0.1),
                        ('sensor.saturation', [1.0] * 5), ('tare.timeout', 0.0),
                        ('tare.samples', 0), ('payload.mass', -2.0)):
        result = params.validate_change(current, [Parameter(name, value=value)])
        assert not result.successful and f"'{name}'" in result.reason
    unset = params.validate_change(current, [Parameter('fail_safe', Parameter.Type.NOT_SET)])
    assert not unset.successful
    assert params.validate_change(current, [Parameter('use_sim_time', value=True)]).successful
