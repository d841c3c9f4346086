"""Shared pytest configuration: slow-test opt-in and per-session ROS isolation."""
import os
import random

import pytest

# Every test run gets its own DDS domain on the loopback interface only (set before rclpy loads).
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(1, 101)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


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
