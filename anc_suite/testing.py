"""pytest fixtures and helpers for launch-free tests of anc_suite graphs (SPEC §7).

Use them from a test module (no conftest needed)::

    from anc_suite.testing import ros_context, console  # noqa: F401

    def test_my_graph(ros_context):
        with NodeGraph('isolator', samples=500, context=ros_context) as graph:
            assert graph.run().counters['plant']['timeouts'] == 0

    # (or, lint-clean: ``from anc_suite.testing import ros_context_fixture  # noqa: F401``)

    def test_my_process(console):
        plant = console.start('plant_simulator', '--ros-args', '-p', 'max_samples:=100')
        ...

Isolation: every test run should use its own ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (set them before rclpy is imported, e.g. in
``conftest.py``; subprocesses inherit the environment). :func:`isolate_environment` does that.
"""
from __future__ import annotations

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

from anc_suite.shm import SHM, clean_shm, shm_files  # noqa: F401  (re-exported)

__all__ = ['unique_namespace', 'ros_context', 'console', 'ros_context_fixture', 'console_fixture', 'Console',
           'ConsoleProcess', 'isolate_environment', 'find_executable', 'wait_for', 'shm_files',
           'cleanup_shm', 'SampleCollector']



def isolate_environment(environ=os.environ) -> int:
    """Pick a random ``ROS_DOMAIN_ID`` (unless set) and restrict discovery to localhost."""
    environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(1, 101)))
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return int(environ['ROS_DOMAIN_ID'])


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
def ros_context_fixture():
    """An initialised, private :class:`rclpy.Context`, shut down after the test."""
    import rclpy

    isolate_environment()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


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


def cleanup_shm(before: set[str], ignore_pids=()) -> list[str]:
    """Remove Fast DDS files created since ``before`` that no live process uses (what a killed
    process left behind; a killed participant's segment stays mapped by its peers until they
    exit, so the end of a test session is the place to sweep, ignoring the session's own
    process). Returns the names removed. See :mod:`anc_suite.shm`."""
    return clean_shm(before, ignore_pids)


class ConsoleProcess:
    """A console script started by :class:`Console`; output goes to files (no pipe deadlock)."""

    def __init__(self, name: str, args, env, log_dir: Path):
        self.name = name
        self.args = list(args)
        self.log_dir = log_dir
        stem = f'{name}-{int(time.monotonic() * 1000) % 10**8}'
        self.stdout_path = log_dir / f'{stem}.out'
        self.stderr_path = log_dir / f'{stem}.err'
        self._out = open(self.stdout_path, 'wb')
        self._err = open(self.stderr_path, 'wb')
        self.popen = subprocess.Popen([find_executable(name), *self.args], env=env,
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
        if self.popen.poll() is None:
            try:
                self.popen.send_signal(signal.SIGINT)
                return self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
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

    def __init__(self, log_dir: Path, env=None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        isolate_environment(self.env)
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

    def start(self, name: str, *args, env=None) -> ConsoleProcess:
        e = dict(self.env)
        if env:
            e.update(env)
        proc = ConsoleProcess(name, args, e, self.log_dir)
        self.procs.append(proc)
        return proc

    def close(self) -> list[str]:
        for proc in reversed(self.procs):
            proc.close()
        return cleanup_shm(self._shm_before)


@pytest.fixture(name='console')
def console_fixture(tmp_path):
    """A :class:`Console` whose processes are stopped (and /dev/shm cleaned) after the test."""
    con = Console(tmp_path / 'logs')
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
        from anc_suite.nodes._base import decode_raw

        self.node = Node(f'collector_{os.getpid()}', context=context, namespace=namespace)
        self.data: dict[str, dict[int, float]] = {t: {} for t in topics}
        self.duplicates = {t: 0 for t in topics}
        self.executor = EventsExecutor(context=context)
        self.executor.add_node(self.node)

        def make(topic):
            store = self.data[topic]

            def cb(raw):
                k0, values = decode_raw(raw)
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
        self._thread = None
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
