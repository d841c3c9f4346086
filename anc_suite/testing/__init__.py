"""pytest fixtures and helpers for launch-free tests of anc_suite graphs.

Use them from a test module (no conftest needed)::

    from anc_suite.testing import ros_context, console  # noqa: F401

    def test_my_graph(ros_context):
        with NodeGraph('isolator', samples=500, context=ros_context) as graph:
            assert graph.run().counters['plant']['timeouts'] == 0

    # (or, lint-clean: ``from anc_suite.testing import ros_context_fixture  # noqa: F401``)

    def test_my_process(console):
        plant = console.start('plant_simulator', '--ros-args', '-p', 'max_samples:=100')
        ...

    @pytest.mark.parametrize('discovery_range', ['default', 'LOCALHOST'])
    def test_under_both_ranges(console, discovery_range):
        ...                      # console and ros_context use the test's discovery range

The helpers live by concept in :mod:`~anc_suite.testing.discovery` (domain, discovery range,
private network), :mod:`~anc_suite.testing.processes` (console scripts) and
:mod:`~anc_suite.testing.collector`; this package gives them all, and the fixtures.

Isolation: every test run should use its own ``ROS_DOMAIN_ID`` (set it before rclpy is imported,
e.g. in ``conftest.py``; subprocesses inherit the environment); :func:`isolate_environment` picks
one. The discovery range stays the environment's (ROS 2's default, SUBNET, when unset), as users
run the nodes. So that default-range discovery (multicast) stays on this machine, the suite's own
``conftest.py`` calls :func:`enter_private_network` first: as root, the test session then runs in a
network namespace of its own with only a loopback interface.
"""
from __future__ import annotations

import contextlib
import os
import time

import pytest

from anc_suite.ros.shm import SHM, clean_shm, shm_files  # noqa: F401  (re-exported)
from anc_suite.testing.collector import SampleCollector
from anc_suite.testing.discovery import (
    DISCOVERY_RANGES,
    PRIVATE_NETWORK_ENV,
    EnvPatch,
    apply_discovery_range,
    default_range_skip_reason,
    enter_private_network,
    isolate_environment,
    private_network,
    requested_range,
    unique_namespace,
)
from anc_suite.testing.processes import (
    Console,
    ConsoleProcess,
    cleanup_shm,
    executable_command,
    find_executable,
    stop_process,
)

__all__ = ['unique_namespace', 'ros_context', 'console', 'ros_context_fixture', 'console_fixture', 'Console',
           'ConsoleProcess', 'isolate_environment', 'find_executable', 'executable_command',
           'wait_for', 'shm_files',
           'cleanup_shm', 'SampleCollector', 'DISCOVERY_RANGES', 'apply_discovery_range',
           'enter_private_network', 'private_network', 'default_range_skip_reason', 'requested_range',
           'stop_process', 'PRIVATE_NETWORK_ENV', 'fifo_thread', 'host_lockstep']


def wait_for(predicate, timeout: float, interval: float = 0.02, spin=None) -> bool:
    """Poll ``predicate()`` (calling ``spin()`` between polls) until true or ``timeout`` s."""
    end = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        if spin is not None:
            spin()
        else:
            time.sleep(interval)


def host_lockstep(plant, n: int) -> None:
    """Drive a realtime host's plant (:func:`anc_suite.nodes.realtime_host.build_host`) n
    samples in lockstep, as fast as they go and without a wall clock (one BLAS thread): the
    samples of :func:`anc_compose.simulate`. Started at the first call; later calls go on."""
    from anc_control.blas import single_blas_thread

    plant.host_start(clock=False)
    with single_blas_thread():
        for _ in range(n):
            plant.host_tick()


@contextlib.contextmanager
def fifo_thread(priority: int):
    """SCHED_FIFO ``priority`` for the calling thread while the block runs, as a console script
    gives the thread that spins its executor (one below its sample clock); normal scheduling
    afterwards. Yields whether it was granted (it needs CAP_SYS_NICE or an rtprio limit)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted = True
    except (AttributeError, PermissionError, OSError):
        granted = False
    try:
        yield granted
    finally:
        if granted:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


@pytest.fixture(name='ros_context')
def ros_context_fixture(request):
    """An initialised, private :class:`rclpy.Context`, shut down after the test (under the test's
    ``discovery_range`` when it has that argument)."""
    import rclpy

    patch = EnvPatch(requested_range(request))
    ctx = rclpy.Context()
    try:
        rclpy.init(context=ctx)
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        patch.restore()


@pytest.fixture(name='console')
def console_fixture(tmp_path, request):
    """A :class:`Console` whose processes are stopped (and /dev/shm cleaned) after the test (under
    the test's ``discovery_range`` when it has that argument)."""
    con = Console(tmp_path / 'logs', discovery_range=requested_range(request))
    try:
        yield con
    finally:
        con.close()


#: the fixtures under their pytest names (``from anc_suite.testing import ros_context``)
ros_context = ros_context_fixture
console = console_fixture
