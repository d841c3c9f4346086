"""The test session's network and discovery settings: a ROS domain of its own, the discovery
range a test asks for, and the private network namespace that keeps default-range discovery
(multicast) on this machine."""
from __future__ import annotations

import ctypes
import os
import random
import shutil
import subprocess
import sys

import pytest

__all__ = ['DISCOVERY_RANGES', 'PRIVATE_NETWORK_ENV', 'isolate_environment', 'apply_discovery_range',
           'enter_private_network', 'private_network', 'default_range_skip_reason',
           'requested_range', 'EnvPatch', 'unique_namespace']

#: the discovery ranges a test can ask for with ``@pytest.mark.parametrize('discovery_range', …)``:
#: 'default' is ROS 2's default (ROS_AUTOMATIC_DISCOVERY_RANGE unset, i.e. SUBNET)
DISCOVERY_RANGES = ('default', 'LOCALHOST', 'SUBNET', 'SYSTEM_DEFAULT')

_CLONE_NEWNET = 0x40000000
#: set by :func:`enter_private_network` when this process moved into a private network namespace
_PRIVATE_NETWORK: list[str] = []
#: set by :func:`enter_private_network` to the namespace it made, so that the processes it starts
#: (test workers among them) know they run in it and need not, or cannot, make their own
PRIVATE_NETWORK_ENV = 'ANC_TEST_PRIVATE_NETNS'


def isolate_environment(environ=os.environ, discovery_range: str | None = None) -> int:
    """Pick a random ``ROS_DOMAIN_ID`` (unless set); with ``discovery_range`` also set the range
    (see :func:`apply_discovery_range`). The range is otherwise left as the environment has it."""
    environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(1, 101)))
    if discovery_range is not None:
        apply_discovery_range(environ, discovery_range)
    return int(environ['ROS_DOMAIN_ID'])


def apply_discovery_range(environ, discovery_range: str) -> None:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE`` in ``environ`` to ``discovery_range``; 'default'
    removes it (and ``ROS_STATIC_PEERS``), as in a fresh shell."""
    if discovery_range not in DISCOVERY_RANGES:
        raise ValueError(f'discovery_range must be one of {" | ".join(DISCOVERY_RANGES)}, '
                         f'got {discovery_range!r}')
    if discovery_range == 'default':
        environ.pop('ROS_AUTOMATIC_DISCOVERY_RANGE', None)
        environ.pop('ROS_STATIC_PEERS', None)
    else:
        environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range


def enter_private_network() -> str:
    """Move this process, and every process and thread it starts from now on, into a new network
    namespace that has only a loopback interface, with multicast on (discovery under the default
    range stays on this machine). The namespace goes away with the last process in it.

    Call it before rclpy is imported, while the process has one thread. Returns '' on success,
    else why it could not be done (not root, no ``ip`` command, more than one thread …); the
    process then stays on the host's network.
    """
    if _PRIVATE_NETWORK:
        return ''
    if sys.platform != 'linux':
        return 'network namespaces need Linux'
    inherited = os.environ.get(PRIVATE_NETWORK_ENV)
    if inherited and inherited == _network_namespace_id():
        _PRIVATE_NETWORK.append(f'private network namespace (inherited, {inherited}), loopback only')
        return ''
    if os.geteuid() != 0:
        return 'a private network namespace needs root'
    ip = shutil.which('ip') or next((p for p in ('/usr/sbin/ip', '/sbin/ip') if os.path.exists(p)),
                                    None)
    if ip is None:
        return "no 'ip' command (iproute2)"
    if len(os.listdir('/proc/self/task')) != 1:
        return 'the process already runs more than one thread'
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(_CLONE_NEWNET) != 0:
        return f'unshare(CLONE_NEWNET) failed: {os.strerror(ctypes.get_errno())}'
    for cmd in ([ip, 'link', 'set', 'lo', 'up', 'multicast', 'on'],
                [ip, 'route', 'add', '224.0.0.0/4', 'dev', 'lo']):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=10)
        if proc.returncode != 0:
            raise RuntimeError(f'{" ".join(cmd)} failed in the new network namespace: '
                               f'{proc.stderr.strip()}')
    _PRIVATE_NETWORK.append(f'private network namespace (pid {os.getpid()}), loopback only')
    os.environ[PRIVATE_NETWORK_ENV] = _network_namespace_id()
    return ''


def _network_namespace_id() -> str:
    """The identity of this process's network namespace (the ``/proc/self/ns/net`` link)."""
    try:
        return os.readlink('/proc/self/ns/net')
    except OSError:
        return ''


def private_network() -> str | None:
    """A description of the private network namespace this process runs in, or None."""
    return _PRIVATE_NETWORK[0] if _PRIVATE_NETWORK else None


def default_range_skip_reason() -> str | None:
    """Why a test under the default (SUBNET) discovery range must not run here, or None.

    It runs in a private network namespace (:func:`enter_private_network`), or on the host's
    network when the user asks for that with ``ANC_TEST_NETWORK=host``.
    """
    if private_network() is not None or os.environ.get('ANC_TEST_NETWORK') == 'host':
        return None
    return ('default discovery range (multicast on the host network) not tested: this session has '
            'no private network namespace (run the tests as root, as CI does, or set '
            'ANC_TEST_NETWORK=host to use the host network)')


def requested_range(request) -> str | None:
    """The test's ``discovery_range`` argument (its parametrization), or None; skips the test
    when that range may not run here."""
    if 'discovery_range' not in request.fixturenames:
        return None
    rng = request.getfixturevalue('discovery_range')
    if rng in ('default', 'SUBNET', 'SYSTEM_DEFAULT'):
        reason = default_range_skip_reason()
        if reason is not None:
            pytest.skip(reason)
    return rng


class EnvPatch:
    """Set discovery variables in ``os.environ`` for one test and restore them afterwards."""

    NAMES = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS', 'ROS_DOMAIN_ID')

    def __init__(self, discovery_range):
        self.saved = {k: os.environ.get(k) for k in self.NAMES}
        isolate_environment(os.environ, discovery_range)

    def restore(self):
        for k, v in self.saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


_NS_COUNTER = [0]


def unique_namespace(prefix: str = 'anc_t') -> str:
    """A namespace no other test (or test session sharing the DDS domain) uses: relative topic
    and node names under it cannot collide with anyone else's."""
    _NS_COUNTER[0] += 1
    return f'/{prefix}{os.getpid()}_{_NS_COUNTER[0]}_{random.Random().randrange(16**6):06x}'
