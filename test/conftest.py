"""Shared pytest configuration: slow-test opt-in and per-session ROS isolation.

Before anything starts a thread or loads rclpy, the session moves into a private network namespace
(as root; :func:`anc_suite.testing.enter_private_network`) and then runs under ROS 2's default
discovery range, as users run the nodes, on its own random domain id. Without root it stays on
the host's network under LOCALHOST, and the tests that ask for the default range skip with the
reason (``ANC_TEST_NETWORK=host`` runs them on the host's network; ``ANC_TEST_NETWORK=localhost``
keeps the host's network and LOCALHOST even as root).
"""
import os
import random

import pytest

from anc_suite.testing import apply_discovery_range, default_range_skip_reason, enter_private_network

NETWORK_NOTE = ('' if os.environ.get('ANC_TEST_NETWORK') in ('host', 'localhost')
                else enter_private_network())
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(1, 101)))
# pytest-xdist workers (make test runs two) inherit the session's domain and network namespace;
# each worker moves to its own domain so that their nodes never meet
_WORKER = os.environ.get('PYTEST_XDIST_WORKER', '')
if _WORKER.startswith('gw') and _WORKER[2:].isdigit():
    _shift = 41 * (int(_WORKER[2:]) + 1)          # 101 is prime: distinct for up to 100 workers
    os.environ['ROS_DOMAIN_ID'] = str(1 + (int(os.environ['ROS_DOMAIN_ID']) - 1 + _shift) % 101)
apply_discovery_range(os.environ, 'LOCALHOST' if default_range_skip_reason() else 'default')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


def pytest_report_header(config):
    from anc_suite.testing import private_network

    where = private_network() or 'host network'
    rng = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default (SUBNET)')
    lines = [f'anc_suite: ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}, discovery range {rng}, {where}']
    if NETWORK_NOTE:
        lines.append(f'anc_suite: no private network namespace ({NETWORK_NOTE}); tests under the '
                     'default discovery range are skipped')
    return lines


def pytest_sessionstart(session):
    from anc_suite.testing import shm_files

    session.config.anc_shm_before = shm_files()


def pytest_sessionfinish(session, exitstatus):
    """Remove the Fast DDS /dev/shm files this session's tests left (killed participants' segments,
    which their peers kept mapped until they exited); files of other live processes stay."""
    from anc_suite.testing import cleanup_shm

    before = getattr(session.config, 'anc_shm_before', None)
    if before is not None:
        cleanup_shm(before, ignore_pids=(os.getpid(),))


def pytest_addoption(parser):
    parser.addoption('--run-slow', action='store_true', default=False, help='run tests marked slow')


def pytest_collection_modifyitems(config, items):
    if config.getoption('--run-slow'):
        return
    skip = pytest.mark.skip(reason='slow: run with --run-slow (make test-slow)')
    for item in items:
        if 'slow' in item.keywords:
            item.add_marker(skip)
