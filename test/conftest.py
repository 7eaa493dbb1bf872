"""Shared test set-up: loopback-only DDS for every test, the ../shared data location, and temp helpers."""
from __future__ import annotations

import os
import random
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_DIR = REPO_ROOT.parent / 'shared'
CORNELL_SAMPLES_DIR = SHARED_DIR / 'data' / 'cornell_samples'

# DDS stays on loopback: set before anything imports rclpy, inherited by every child process a test starts.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)
os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(REPO_ROOT / 'config' / 'fastdds_localhost.xml')
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 100)))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture
def cornell_samples_dir() -> Path:
    """The real Cornell frames in ../shared (present here and in CI, absent in users' clones)."""
    if not CORNELL_SAMPLES_DIR.is_dir():
        pytest.skip(f'real Cornell samples not available: {CORNELL_SAMPLES_DIR} is missing (only in the dev tree)')
    return CORNELL_SAMPLES_DIR
