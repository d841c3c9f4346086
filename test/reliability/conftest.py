"""Fixtures of the reliability suite: ROS isolation, process and /dev/shm hygiene,
in-process node graphs and console-script subprocesses with bounded waits.

Hygiene (guarantee 8)
---------------------
* every test gets its own ROS domain id (``ROS_DOMAIN_ID`` for subprocesses, ``domain_id`` for
  in-process contexts) under the session's discovery range (``test/conftest.py``: the default
  range in a private network namespace, else LOCALHOST) or the test's ``discovery_range``;
* the session fixture :func:`_hygiene` snapshots ``/dev/shm`` (FastDDS files) and this process's
  children before the suite; afterwards it kills leftover children *it started* (by pid), removes
  only FastDDS files that appeared during the session and that no live process has mapped or open
  (left by a killed participant), and fails if any such file or child survives.
"""
from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from anc_suite.ros.shm import SHM, shm_files, shm_in_use  # noqa: F401  (used by the tests too)
from anc_suite.testing import stop_process

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / '.venv' / 'bin'

#: Popen objects started by this suite (killed at the end of the session if still alive)
SPAWNED: list[subprocess.Popen] = []
_USED_DOMAINS: set[int] = set()
_ALL_DOMAINS: set[int] = set()          # every domain handed out (the used set may be recycled)
#: the session's domain (set by test/conftest.py before this file is imported); tests use others
SESSION_DOMAIN = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)


# --------------------------------------------------------------------------------------------
# /dev/shm and process bookkeeping
def children_of(pid: int) -> list[int]:
    out = []
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / 'stat').read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(')', 1)[1].split()[1])
        if ppid == pid:
            out.append(int(proc.name))
    return out


def stale_new_shm(before: set[str]) -> list[str]:
    """FastDDS files created since ``before`` that no live process uses."""
    new = shm_files() - before
    if not new:
        return []
    used = shm_in_use()
    return sorted(n for n in new if n not in used)


def remove_shm(names) -> None:
    for n in names:
        try:
            (SHM / n).unlink()
        except FileNotFoundError:
            pass


def shm_domain(name: str) -> int | None:
    """The ROS domain of a FastDDS port file (ports 7400 + 250·D + …), else None."""
    m = re.search(r'port(\d+)', name)
    if not m:
        return None
    port = int(m.group(1))
    return (port - 7400) // 250 if port >= 7400 else None


def _ours(names) -> list[str]:
    mine = _USED_DOMAINS | {SESSION_DOMAIN} | _ALL_DOMAINS
    out = []
    for n in names:
        d = shm_domain(n)
        if d is None and not n.startswith(('fastdds_port', 'sem.')) or d in mine:
            out.append(n)
    return out


def _cmdline(pid: int) -> str:
    """The command line of process ``pid`` (its first 200 characters), or '?'."""
    try:
        raw = Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return '?'
    return raw.replace(b'\0', b' ').decode(errors='replace').strip()[:200]


@pytest.fixture(scope='session', autouse=True)
def _hygiene():
    before_shm = shm_files()
    before_children = set(children_of(os.getpid()))
    yield
    leftovers = []
    for p in SPAWNED:
        if p.poll() is None:
            leftovers.append(p.args if isinstance(p.args, str) else ' '.join(map(str, p.args[:2])))
            p.kill()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                pass
    # a child this suite did not record but that appeared during the session is ours too
    for pid in set(children_of(os.getpid())) - before_children:
        try:
            cmd = _cmdline(pid)
            if 'multiprocessing.resource_tracker' in cmd:
                continue        # multiprocessing's own helper (a job pool ran): ends with pytest
            os.kill(pid, signal.SIGKILL)
            leftovers.append(f'pid {pid} ({cmd})')
        except ProcessLookupError:
            pass
    # killed FastDDS participants leave their segments: remove only new, unused ones. Port files
    # (fastdds_port<N>, sem.fastdds_port<N>_mutex) name their domain; other sessions share this
    # machine, so only the ports of the domains this suite used count as ours in the final check
    # A file recreated under the same name by a live process (another inode) is not a leftover.
    first = {}
    for n in _ours(stale_new_shm(before_shm)):
        try:
            first[n] = (SHM / n).stat().st_ino
        except FileNotFoundError:
            pass
    remove_shm(first)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and _ours(stale_new_shm(before_shm)):
        time.sleep(0.1)
        remove_shm(_ours(stale_new_shm(before_shm)))
    remaining = []
    for n, ino in first.items():
        try:
            if (SHM / n).stat().st_ino == ino:
                remaining.append(n)
        except FileNotFoundError:
            pass
    assert not remaining, f'/dev/shm files left behind: {remaining}'
    assert not leftovers, f'processes left running by the reliability suite (killed): {leftovers}'


# --------------------------------------------------------------------------------------------
# ROS isolation
def fresh_domain() -> int:
    """A ROS domain id not used yet by this session (1..101; FastDDS port range safe)."""
    rng = random.Random()
    if len(_USED_DOMAINS) >= 90:          # sequential tests may reuse a domain once it is free
        _USED_DOMAINS.clear()
    while True:
        d = rng.randint(1, 101)
        if d != SESSION_DOMAIN and d not in _USED_DOMAINS:
            _USED_DOMAINS.add(d)
            _ALL_DOMAINS.add(d)
            return d


@pytest.fixture
def domain(monkeypatch, request) -> int:
    """This test's ROS domain (also exported as ROS_DOMAIN_ID for subprocesses), under the
    session's discovery range or the test's ``discovery_range`` argument."""
    from anc_suite.testing import apply_discovery_range, requested_range

    d = fresh_domain()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(d))
    rng = requested_range(request)
    if rng is not None:
        for name in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS'):
            monkeypatch.delenv(name, raising=False)
        env: dict[str, str] = {}
        apply_discovery_range(env, rng)
        for name, value in env.items():
            monkeypatch.setenv(name, value)
    return d


@pytest.fixture
def ros(domain):
    """An initialised rclpy context on this test's domain plus an EventsExecutor; every node
    created with ``ros.node(cls, ...)`` is destroyed and the context shut down in finally."""
    import rclpy
    from rclpy.experimental import EventsExecutor

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    h = RosHarness(ctx, EventsExecutor(context=ctx), domain)
    try:
        yield h
    finally:
        h.close()


class RosHarness:
    """One context, one executor, bounded spinning."""

    def __init__(self, ctx, executor, domain):
        self.ctx, self.executor, self.domain = ctx, executor, domain
        self.nodes = []

    def node(self, cls, *args, params=None, **kwargs):
        from rclpy.parameter import Parameter

        overrides = [Parameter(k, value=v) for k, v in (params or {}).items()]
        n = cls(*args, parameter_overrides=overrides, context=self.ctx, **kwargs)
        self.nodes.append(n)
        self.executor.add_node(n)
        return n

    def raw_node(self, name, namespace: str | None = None):
        from rclpy.node import Node

        n = Node(name, context=self.ctx, namespace=namespace)
        self.nodes.append(n)
        self.executor.add_node(n)
        return n

    def spin_until(self, cond, timeout_s: float, step: float = 0.05) -> bool:
        """Spin until ``cond()`` is true or ``timeout_s`` passed; returns ``cond()``."""
        now = time.monotonic()
        deadline = now + timeout_s
        if cond():
            return True
        checked = now
        spin = self.executor.spin_once
        while True:
            spin(timeout_sec=step)        # one event per call: keep the loop light
            now = time.monotonic()
            if now - checked >= 0.01:
                checked = now
                if cond():
                    return True
                if now > deadline:
                    return False

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        import rclpy

        for n in reversed(self.nodes):
            try:
                close = getattr(n, 'close', None)
                if close is not None:
                    close()
            except Exception:  # noqa: BLE001 - keep tearing down
                pass
        try:
            self.executor.shutdown()
        except Exception:  # noqa: BLE001
            pass
        for n in reversed(self.nodes):
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown(context=self.ctx)


# --------------------------------------------------------------------------------------------
# subprocesses (console scripts)
def script(name: str) -> str:
    return str(BIN / name)


def start(name: str, params: dict | None = None, *, log_path=None, extra=(),
          env_extra: dict | None = None) -> subprocess.Popen:
    """Start a console script of ``.venv/bin`` with ``--ros-args -p k:=v`` (recorded for cleanup;
    ``env_extra``: more environment variables)."""
    cmd = [script(name), '--ros-args'] + list(extra)      # e.g. --params-file first: -p wins
    for k, v in (params or {}).items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, (list, tuple)):
            v = '[' + ','.join(str(x) for x in v) + ']'
        cmd += ['-p', f'{k}:={v}']
    out = open(log_path, 'wb') if log_path else subprocess.DEVNULL
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', PYTHONUNBUFFERED='1', **(env_extra or {}))
    p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=str(ROOT))
    if log_path:
        out.close()
    SPAWNED.append(p)
    return p


stop = stop_process


@pytest.fixture
def procs():
    """Processes started in a test; all are stopped (SIGINT, then SIGKILL) in finally."""
    started: list[subprocess.Popen] = []
    try:
        yield started
    finally:
        for p in started:
            if p.poll() is None:
                stop(p, signal.SIGINT, 10.0)


def rss_mb() -> float:
    """Resident set size of this process (MB) from /proc/self/status."""
    for line in Path('/proc/self/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


