"""Guarantee 8: isolation and hygiene of the suite itself.

Every test runs in its own ROS domain on the loopback interface; a process killed by a test is
reaped, and the FastDDS files it leaves in /dev/shm are found and removed (only files created
during the test and used by no live process). The session fixture in ``conftest.py`` applies the
same check to the whole suite and fails if anything is left behind.
"""
from __future__ import annotations

import os
import signal

import pytest

from .conftest import _ours, remove_shm, shm_files, stale_new_shm, start


def test_each_test_has_its_own_domain_under_the_sessions_range(domain):
    from anc_suite.testing import default_range_skip_reason

    assert os.environ['ROS_DOMAIN_ID'] == str(domain)
    assert 1 <= domain <= 101
    # ROS 2's default range in a private network namespace (root), else LOCALHOST
    expected = 'LOCALHOST' if default_range_skip_reason() else None
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == expected


@pytest.mark.parametrize('discovery_range', ['LOCALHOST', 'default'])
def test_a_test_can_ask_for_its_discovery_range(domain, discovery_range):
    expected = None if discovery_range == 'default' else discovery_range
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == expected


def test_domains_differ_between_tests_and_from_the_session(domain):
    from .conftest import _USED_DOMAINS, SESSION_DOMAIN, fresh_domain

    a, b = fresh_domain(), fresh_domain()
    assert len({a, b, domain, SESSION_DOMAIN}) == 4
    assert {a, b, domain} <= _USED_DOMAINS


def test_sigkilled_participant_leftovers_are_found_and_removed(ros, procs, tmp_path):
    # the console scripts use no shared memory (anc_suite.ros.dds); with the package profile off the
    # node uses Fast DDS's default transports, shared memory included, like any rclpy program
    before = shm_files()
    p = start('dither_generator', None, log_path=tmp_path / 'dither.log',
              env_extra={'ANC_FASTDDS_PROFILE': '0'})
    procs.append(p)
    node = ros.raw_node('probe')
    assert ros.spin_until(lambda: 'dither' in node.get_node_names(), 60.0), 'dither did not start'
    created = shm_files() - before
    assert created, 'the shared-memory participant created no /dev/shm file'
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    # what the killed process created and nobody uses any more is stale; our own live
    # participant's files are not
    assert ros.spin_until(lambda: bool(stale_new_shm(before)) or not created, 5.0)
    stale = stale_new_shm(before)
    if created:
        assert stale, f'the killed participant left nothing detectable: created {sorted(created)}'
    remove_shm(_ours(stale))
    assert not _ours(stale_new_shm(before))
    assert p.poll() is not None
