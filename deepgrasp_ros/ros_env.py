"""Loopback-only DDS environment, shared by the CLI, the demo, scripts and tests.

Every process that may start DDS gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, its own ROS_DOMAIN_ID and the Fast DDS
profile that whitelists 127.0.0.1 (and enlarges the shared-memory segment). Nothing may leave the machine.
"""
from __future__ import annotations

import os
import random

from deepgrasp_ros.resources import config_path

PROFILE_NAME = 'fastdds_localhost.xml'


def loopback_environment(domain_id: int | None = None, base: dict | None = None) -> dict:
    """A copy of `base` (default os.environ) with the loopback DDS settings applied.

    An already-set FASTRTPS_DEFAULT_PROFILES_FILE or ROS_DOMAIN_ID is kept unless domain_id is given, so that a user
    who points at their own (loopback) profile keeps it.
    """
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_STATIC_PEERS', None)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    if not env.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(config_path(PROFILE_NAME))
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    elif not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(random_domain_id())
    return env


def apply_loopback_environment(domain_id: int | None = None) -> dict:
    """Apply loopback_environment() to this process (call before rclpy.init)."""
    env = loopback_environment(domain_id)
    for key in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                'ROS_DOMAIN_ID'):
        os.environ[key] = env[key]
    os.environ.pop('ROS_STATIC_PEERS', None)
    return env


def random_domain_id() -> int:
    """A domain id in 1..100 (valid for Fast DDS port mapping on Linux) unlikely to collide with other runs."""
    return random.SystemRandom().randint(1, 100)
