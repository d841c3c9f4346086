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

Isolation: every test run should use its own ``ROS_DOMAIN_ID`` (set it before rclpy is imported,
e.g. in ``conftest.py``; subprocesses inherit the environment); :func:`isolate_environment` picks
one. The discovery range stays the environment's (ROS 2's default, SUBNET, when unset), as users
run the nodes. So that default-range discovery (multicast) stays on this machine, the suite's own
``conftest.py`` calls :func:`enter_private_network` first: as root, the test session then runs in a
network namespace of its own with only a loopback interface.
"""
from __future__ import annotations

import ctypes
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from anc_suite.ros.shm import SHM, clean_shm, shm_files  # noqa: F401  (re-exported)

__all__ = ['unique_namespace', 'ros_context', 'console', 'ros_context_fixture', 'console_fixture', 'Console',
           'ConsoleProcess', 'isolate_environment', 'find_executable', 'executable_command',
           'wait_for', 'shm_files',
           'cleanup_shm', 'SampleCollector', 'DISCOVERY_RANGES', 'apply_discovery_range',
           'enter_private_network', 'private_network', 'default_range_skip_reason', 'requested_range',
           'stop_process']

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


class _EnvPatch:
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


@pytest.fixture(name='ros_context')
def ros_context_fixture(request):
    """An initialised, private :class:`rclpy.Context`, shut down after the test (under the test's
    ``discovery_range`` when it has that argument)."""
    import rclpy

    patch = _EnvPatch(requested_range(request))
    ctx = rclpy.Context()
    try:
        rclpy.init(context=ctx)
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
        patch.restore()


# --------------------------------------------------------------------------------------------
# subprocesses (console scripts)
def find_executable(name: str) -> str:
    """Path of a console script: next to the running interpreter, else on PATH."""
    cand = Path(sys.executable).parent / name
    if cand.is_file() and os.access(cand, os.X_OK):
        return str(cand)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f'executable {name!r} not found next to {sys.executable} or on PATH')
    return found


def executable_command(name: str) -> list[str]:
    """The command of a console script: :func:`find_executable`, else, for an executable of
    the registry not installed as a script yet (a checkout newer than its install),
    ``python -m`` its module."""
    from anc_suite import registry

    try:
        return [find_executable(name)]
    except FileNotFoundError:
        target = registry.EXECUTABLES.get(name)
        if target is None:
            raise
        return [sys.executable, '-m', target.partition(':')[0]]


def cleanup_shm(before: set[str], ignore_pids=()) -> list[str]:
    """Remove Fast DDS files created since ``before`` that no live process uses (what a killed
    process left behind; a killed participant's segment stays mapped by its peers until they
    exit, so the end of a test session is the place to sweep, ignoring the session's own
    process). Returns the names removed. See :mod:`anc_suite.ros.shm`."""
    return clean_shm(before, ignore_pids)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT,
                 timeout_s: float = 15.0) -> int | None:
    """Send ``sig`` and wait up to ``timeout_s``; SIGKILL and reap (bounded) if the process is
    still alive. Returns its exit status, None when it had to be killed."""
    if proc.poll() is not None:
        return proc.returncode
    proc.send_signal(sig)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            pass
        return None


class ConsoleProcess:
    """A console script started by :class:`Console`; output goes to files (no pipe deadlock)."""

    def __init__(self, name: str, args, env, log_dir: Path, module: str | None = None):
        self.name = name
        self.args = list(args)
        self.log_dir = log_dir
        stem = f'{name}-{int(time.monotonic() * 1000) % 10**8}'
        self.stdout_path = log_dir / f'{stem}.out'
        self.stderr_path = log_dir / f'{stem}.err'
        self._out = open(self.stdout_path, 'wb')
        self._err = open(self.stderr_path, 'wb')
        head = [sys.executable, '-m', module] if module else executable_command(name)
        self.popen = subprocess.Popen([*head, *self.args], env=env,
                                      stdout=self._out, stderr=self._err,
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self):
        return self.popen.poll()

    def output(self) -> str:
        """stdout + stderr so far."""
        self._out.flush()
        self._err.flush()
        return (self.stdout_path.read_text(errors='replace') + self.stderr_path.read_text(errors='replace'))

    def wait(self, timeout: float) -> int:
        """Wait for the exit (bounded); raises subprocess.TimeoutExpired."""
        return self.popen.wait(timeout=timeout)

    def interrupt(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait up to ``timeout``; SIGKILL if still alive. Returns the exit status."""
        stop_process(self.popen, signal.SIGINT, timeout)
        return self.popen.returncode

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.popen.poll() is None:
            self.popen.kill()
            try:
                self.popen.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                pass

    def close(self) -> None:
        self.interrupt()
        for fh in (self._out, self._err):
            try:
                fh.close()
            except OSError:
                pass


class Console:
    """Starts console scripts and guarantees their end (SIGINT → SIGKILL) and the removal of
    the /dev/shm files they leave."""

    def __init__(self, log_dir: Path, env=None, discovery_range: str | None = None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        isolate_environment(self.env, discovery_range)
        self.env.setdefault('OPENBLAS_NUM_THREADS', '1')
        self.env['PYTHONUNBUFFERED'] = '1'
        self.procs: list[ConsoleProcess] = []
        self._shm_before = shm_files()
        #: every node started through :meth:`ros_args` lives under this namespace
        self.namespace = unique_namespace()

    def ros_args(self, *params: str, params_file=None) -> list[str]:
        """``--ros-args`` putting the node under :attr:`namespace`, with ``--params-file`` and
        ``-p name:=value`` for each of ``params``."""
        args = ['--ros-args', '-r', f'__ns:={self.namespace}']
        if params_file is not None:
            args += ['--params-file', str(params_file)]
        for p in params:
            args += ['-p', p]
        return args

    def params_file(self, experiment) -> str:
        """A copy of an experiment's parameter file whose sections (``plant:`` …) match the
        nodes in any namespace (``/**/plant:``), for use with :meth:`ros_args`."""
        import yaml

        from anc_control.experiment import config_dir

        src = Path(experiment)
        if not src.is_file():
            src = config_dir() / f'{experiment}.yaml'
        doc = yaml.safe_load(src.read_text(encoding='utf-8'))
        out = {(k if str(k).startswith('/') else f'/**/{k}'): v for k, v in doc.items()}
        dst = self.log_dir / f'params-{src.stem}.yaml'
        dst.write_text(yaml.safe_dump(out, sort_keys=False), encoding='utf-8')
        return str(dst)

    def node(self, name: str) -> str:
        """Fully qualified name of node ``name`` under :attr:`namespace` (for ``anc param``)."""
        return f'{self.namespace}/{name}'

    def start(self, name: str, *args, env=None, module: str | None = None) -> ConsoleProcess:
        """Start the console script ``name`` (or ``python -m module``, e.g. an executable that
        has no console script in this environment yet) with ``args``."""
        e = dict(self.env)
        if env:
            e.update(env)
        proc = ConsoleProcess(name, args, e, self.log_dir, module=module)
        self.procs.append(proc)
        return proc

    def close(self) -> list[str]:
        for proc in reversed(self.procs):
            proc.close()
        return cleanup_shm(self._shm_before)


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


class SampleCollector:
    """Collects sample frames of some topics by index (duplicates dropped) in a private node on
    its own EventsExecutor — for checking what other processes publish.

    Parameters
    ----------
    context : rclpy.Context
        An initialised context (e.g. the ``ros_context`` fixture).
    topics : iterable of str
        Relative topic names (``plant/y``, ``plant/u``, …).
    namespace : str
        Namespace of the collector node.
    """

    def __init__(self, context, topics, namespace: str = ''):
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray

        from anc_msgs_py import sample_qos
        from anc_msgs_py.cdr import decode_frame

        self.node = Node(f'collector_{os.getpid()}', context=context, namespace=namespace)
        self.data: dict[str, dict[int, float]] = {t: {} for t in topics}
        self.duplicates = {t: 0 for t in topics}
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)

        def make(topic):
            store = self.data[topic]

            def cb(raw):
                k0, values = decode_frame(raw)
                # (runs under self._lock when spun by the background thread)
                for i, v in enumerate(values.tolist()):
                    if k0 + i in store:
                        self.duplicates[topic] += 1
                    else:
                        store[k0 + i] = v
            return cb

        self._subs = [self.node.create_subscription(Float64MultiArray, t, make(t), sample_qos(),
                                                    raw=True) for t in topics]
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = False

    def start(self) -> SampleCollector:
        """Spin in a background thread (so nothing is lost while the test blocks, e.g. on a
        subprocess); :meth:`close` stops it."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name='collector', daemon=True)
            self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop:
            try:
                with self._lock:
                    self.executor.spin_once(timeout_sec=0.01)
            except Exception:          # context shut down under us
                return

    def _spin_once(self, timeout: float) -> None:
        if self._thread is not None:
            time.sleep(timeout)
        else:
            self.executor.spin_once(timeout_sec=timeout)

    def spin(self, seconds: float = 0.05) -> None:
        end = time.monotonic() + seconds
        while True:
            self._spin_once(max(0.0, min(0.02, end - time.monotonic())))
            if time.monotonic() >= end:
                return

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin (or, with :meth:`start`, wait) until ``predicate()`` or ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            with self._lock:
                if predicate():
                    return True
            if time.monotonic() >= end:
                return False
            self._spin_once(0.02)

    def count(self, topic: str) -> int:
        with self._lock:
            return len(self.data[topic])

    def last_index(self, topic: str) -> int:
        with self._lock:
            d = self.data[topic]
            return max(d) if d else -1


    def array(self, topic: str, n: int | None = None):
        """Values of indices 0 … n−1 (NaN where missing)."""
        import numpy as np

        with self._lock:
            items = list(self.data[topic].items())
        n = (max(k for k, _ in items) + 1 if items else 0) if n is None else n
        out = np.full(n, np.nan)
        for k, v in items:
            if k < n:
                out[k] = v
        return out

    def close(self) -> None:
        self._stop = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()

    def matched(self, topics=None) -> bool:
        """True when the subscriptions of ``topics`` (default: all) have a matched publisher."""
        with self._lock:
            return all(s.get_publisher_count() > 0 for t, s in zip(self.data, self._subs, strict=True)
                       if topics is None or t in topics)
