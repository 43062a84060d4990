"""Shared fixtures: the repository root and the shipped robots' flat parameter dicts."""

import os
from pathlib import Path

import pytest

# DDS tests must not see other hosts' or other runs' participants.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(50 + os.getpid() % 50))

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def repo_root():
    """Return the repository root directory."""
    return REPO_ROOT


@pytest.fixture
def paper_params():
    """Return the seed paper's 3-DOF robot (config/paper_robot.yaml) as a fresh flat dict."""
    from collision_detector.model.validation import load_params_file
    return load_params_file(REPO_ROOT / 'config' / 'paper_robot.yaml')


@pytest.fixture
def six_dof_params():
    """Return the UR5e-like 6-DOF arm (config/six_dof_arm.yaml) as a fresh flat dict."""
    from collision_detector.model.validation import load_params_file
    return load_params_file(REPO_ROOT / 'config' / 'six_dof_arm.yaml')
