"""No DDS traffic leaves loopback: the Fast DDS profile, the environment helper and this test session's own env."""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from deepgrasp_ros import resources
from deepgrasp_ros.ros_env import apply_loopback_environment, loopback_environment

REPO_PROFILE = Path(__file__).resolve().parent.parent / 'config' / 'fastdds_localhost.xml'
NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
ENV_KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'FASTRTPS_DEFAULT_PROFILES_FILE',
            'RMW_IMPLEMENTATION', 'ROS_STATIC_PEERS')


def parse_profile(path: Path) -> dict:
    root = ET.parse(path).getroot()
    assert root.tag == f'{{{NS["f"]}}}profiles', f'{path}: root element is {root.tag}, not Fast DDS <profiles>'
    descriptors = {}
    for descriptor in root.findall('f:transport_descriptors/f:transport_descriptor', NS):
        ident = descriptor.findtext('f:transport_id', namespaces=NS)
        descriptors[ident] = {
            'type': descriptor.findtext('f:type', namespaces=NS),
            'segment_size': descriptor.findtext('f:segment_size', namespaces=NS),
            'whitelist': [a.text.strip() for a in descriptor.findall('f:interfaceWhiteList/f:address', NS)],
        }
    participants = root.findall('f:participant', NS)
    return {'descriptors': descriptors, 'participants': participants}


def test_profile_uses_only_loopback_transports():
    profile = parse_profile(REPO_PROFILE)
    participants = profile['participants']
    assert participants, 'no participant profile'
    default = [p for p in participants if p.get('is_default_profile') == 'true']
    assert len(default) == 1, 'exactly one participant profile must be the default (it applies to every node)'
    for participant in participants:
        rtps = participant.find('f:rtps', NS)
        assert rtps.findtext('f:useBuiltinTransports', namespaces=NS).strip() == 'false'
        used = [t.text.strip() for t in rtps.findall('f:userTransports/f:transport_id', NS)]
        assert used, 'builtin transports off and no user transport: nodes could not talk at all'
        for ident in used:
            descriptor = profile['descriptors'][ident]  # KeyError = a transport that is not defined
            if descriptor['type'] in ('UDPv4', 'TCPv4'):
                assert descriptor['whitelist'] == ['127.0.0.1'], f'{ident} may leave loopback'
            else:
                assert descriptor['type'] == 'SHM', f'{ident}: unexpected transport type {descriptor["type"]}'
    assert not [d for d in profile['descriptors'].values() if d['type'] in ('UDPv6', 'TCPv6')]


def test_profile_shared_memory_segment_holds_a_640x480_frame():
    shm = [d for d in parse_profile(REPO_PROFILE)['descriptors'].values() if d['type'] == 'SHM']
    assert shm, 'no shared-memory transport: images would go over UDP loopback'
    for descriptor in shm:
        assert int(descriptor['segment_size']) >= 4 * 1024 * 1024  # 640x480 float32 depth is 1.2 MB


def test_packaged_profile_is_the_repository_profile():
    path = resources.config_path('fastdds_localhost.xml')
    assert path.read_bytes() == REPO_PROFILE.read_bytes()


def test_loopback_environment_sets_localhost_domain_and_profile():
    env = loopback_environment(base={'ROS_STATIC_PEERS': '192.168.1.20', 'PATH': '/usr/bin'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in env
    assert 0 <= int(env['ROS_DOMAIN_ID']) <= 101  # the valid range for Fast DDS port mapping on Linux
    assert Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).read_bytes() == REPO_PROFILE.read_bytes()
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert env['PATH'] == '/usr/bin'  # the rest of the environment is kept
    assert loopback_environment(domain_id=42, base={})['ROS_DOMAIN_ID'] == '42'
    # a user's own (loopback) profile and domain are respected
    kept = loopback_environment(base={'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/mine.xml', 'ROS_DOMAIN_ID': '9',
                                      'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert kept['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/etc/mine.xml' and kept['ROS_DOMAIN_ID'] == '9'
    assert kept['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'  # never widened


def test_apply_loopback_environment_changes_this_process(monkeypatch):
    for key in ENV_KEYS:
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv('ROS_STATIC_PEERS', '10.0.0.7')
    apply_loopback_environment(domain_id=17)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['ROS_DOMAIN_ID'] == '17'
    assert Path(os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']).is_file()
    assert 'ROS_STATIC_PEERS' not in os.environ


def test_this_test_session_is_loopback_only():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in os.environ
    assert os.environ['ROS_DOMAIN_ID'].isdigit()
    profile = Path(os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'])
    assert profile.is_file()
    parse_profile(profile)  # the session's profile is a valid Fast DDS profile file
    assert profile.read_bytes() == REPO_PROFILE.read_bytes()


@pytest.mark.parametrize('child_key', ['ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE'])
def test_child_processes_inherit_the_loopback_settings(child_key):
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-c', f'import os; print(os.environ.get({child_key!r}, ""))'],
                         capture_output=True, text=True, env=loopback_environment(), timeout=60)
    assert out.stdout.strip() == os.environ[child_key]
