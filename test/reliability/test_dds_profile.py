"""Guarantee 6 (its mechanism): the console scripts stay off Fast DDS's shared-memory transport
and stay discoverable in every range.

A process SIGKILLed while it held the mutex of a shared-memory port leaves it locked and every
later send to that port blocks its sender for a 1 s lock timeout (the plant published no
``plant/u`` for 3-4 s, in CI more than 6 s, after its controller was killed). ``anc_suite.ros.dds``
selects the package's profiles before ``rclpy.init``; these tests check the selection, that the
default profile leaves discovery alone, and that a running node maps no Fast DDS shared-memory
file at all while a default participant discovers it.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from anc_suite.ros import dds
from anc_suite.ros.shm import shm_used_by

from .conftest import start


def _env(**kw):
    return {k: v for k, v in kw.items() if v is not None}


def test_localhost_uses_the_udp_only_localhost_profile():
    env = _env(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    path = dds.use_package_profile(env)
    assert path is not None and Path(path).name == dds.LOCALHOST_PROFILE and Path(path).is_file()
    assert env == {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                   'FASTDDS_DEFAULT_PROFILES_FILE': path}


@pytest.mark.parametrize('env', [
    {}, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'OFF'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'},
    {'ROS_STATIC_PEERS': '192.0.2.7'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': 'host-a;host-b'},
    {'ROS_LOCALHOST_ONLY': '1'},        # gone from rcl: changes nothing
    {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}])
def test_other_ranges_use_udp_as_the_only_transport_and_keep_their_discovery(env):
    before = dict(env)
    path = dds.use_package_profile(env)
    assert path is not None and Path(path).name == dds.PROFILE and Path(path).is_file()
    assert env == {**before, 'FASTDDS_DEFAULT_PROFILES_FILE': path}


def test_localhost_with_static_peers_receives_on_udp_only():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'ROS_STATIC_PEERS': '192.0.2.7'}
    path = dds.use_package_profile(env)
    assert path is not None and Path(path).name == dds.RECEIVE_PROFILE
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_a_range_rcl_does_not_know_is_taken_as_localhost_as_rcl_does():
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'localhost'}
    path = dds.use_package_profile(env)
    assert Path(path).name == dds.LOCALHOST_PROFILE
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'


def test_the_default_profile_sets_transports_and_no_locator():
    """A discovery or user-data locator in the profile would remove Fast DDS's default multicast
    discovery locator: two suite processes would then never meet under SUBNET."""
    import xml.etree.ElementTree as ET

    root = ET.parse(dds.profile_path(dds.PROFILE)).getroot()
    ns = {'f': 'http://www.eprosima.com'}
    (part,) = [p for p in root.iterfind('f:profiles/f:participant', ns)
               if p.get('is_default_profile') == 'true']
    assert part.find('f:rtps/f:useBuiltinTransports', ns).text == 'false'
    ids = [t.text for t in part.iterfind('f:rtps/f:userTransports/f:transport_id', ns)]
    kinds = {d.find('f:transport_id', ns).text: d.find('f:type', ns).text
             for d in root.iterfind('f:profiles/f:transport_descriptors/f:transport_descriptor', ns)}
    assert [kinds[i] for i in ids] == ['UDPv4']
    assert not [e.tag for e in part.iter() if 'LocatorList' in e.tag or 'initialPeers' in e.tag]


@pytest.mark.parametrize('env', [
    {'FASTDDS_DEFAULT_PROFILES_FILE': '/etc/mine.xml'},
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/mine.xml'},
    {'RMW_FASTRTPS_USE_QOS_FROM_XML': '1'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'ANC_FASTDDS_PROFILE': '0', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}])
def test_the_users_own_middleware_configuration_is_left_alone(env):
    before = dict(env)
    assert dds.use_package_profile(env) is None
    assert env == before


def _fastdds_shm(pid: int) -> set[str]:
    """Fast DDS files in /dev/shm that process ``pid`` maps or holds open."""
    return {n for n in shm_used_by(pid) if 'fastdds' in n or 'fastrtps' in n}


@pytest.mark.parametrize('discovery_range', ['default', 'LOCALHOST', 'SYSTEM_DEFAULT'])
def test_a_running_node_uses_no_shared_memory_and_is_discovered(ros, procs, tmp_path,
                                                                 discovery_range):
    p = start('dither_generator', None, log_path=tmp_path / 'dither.log')
    procs.append(p)
    node = ros.raw_node('probe')
    # the harness (a default-configured participant, with shared memory) discovers the node
    assert ros.spin_until(lambda: 'dither' in node.get_node_names(), 60.0), 'dither not discovered'
    assert p.poll() is None
    assert _fastdds_shm(p.pid) == set()
    # the harness itself does use shared memory: the check above can fail
    assert _fastdds_shm(os.getpid())


@pytest.mark.parametrize('name', ['fastdds_localhost.xml', 'fastdds_profile.xml',
                                  'fastdds_udp_receive.xml'])
def test_profiles_set_a_50_ms_writer_heartbeat(name):
    """Both profiles give reliable writers a 50 ms heartbeat (Fast DDS default 3 s): with the
    default, every reliable remote reader of a 2 kHz topic stalled the realtime plant's sample
    clock 1-3 ms about twice a second (docs/benchmarks.md). A typo in the XML would make Fast DDS
    drop the element silently, so the parsed value is checked here and the effect in the bench."""
    import xml.etree.ElementTree as ET

    root = ET.parse(dds.profile_path().parent / name).getroot()
    ns = {'f': 'http://www.eprosima.com'}
    writers = [w for w in root.iterfind('f:profiles/f:data_writer', ns)
               if w.get('is_default_profile') == 'true']
    assert len(writers) == 1
    hb = writers[0].find('f:times/f:heartbeat_period', ns)
    seconds = int(hb.find('f:sec', ns).text) + int(hb.find('f:nanosec', ns).text) * 1e-9
    assert seconds == pytest.approx(0.05)


@pytest.mark.parametrize('name', ['fastdds_localhost.xml', 'fastdds_profile.xml',
                                  'fastdds_udp_receive.xml'])
def test_profiles_announce_the_participant_every_half_second(name):
    """A new participant loses the immediate reply of a peer that discovers it (it announces
    itself before it receives) and waits for that peer's next announcement: these processes
    announce every 0.5 s instead of Fast DDS's 3 s. A misplaced element would be dropped
    silently by Fast DDS, so the parsed value is checked."""
    import xml.etree.ElementTree as ET

    root = ET.parse(dds.profile_path().parent / name).getroot()
    ns = {'f': 'http://www.eprosima.com'}
    (part,) = [p for p in root.iterfind('f:profiles/f:participant', ns)
               if p.get('is_default_profile') == 'true']
    lease = part.find('f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement', ns)
    seconds = int(lease.find('f:sec', ns).text) + int(lease.find('f:nanosec', ns).text) * 1e-9
    assert seconds == pytest.approx(0.5)
