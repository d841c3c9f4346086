"""The suite across two hosts: the plant on host a, the controller, the recorder and a plain rclpy
watcher on host b — two network namespaces joined by a veth pair (:mod:`anc_suite.testing.netns`),
ROS 2's default discovery range (multicast over the link) and the package's Fast DDS profile on,
as users run it. Needs root (CI has it); skips with the reason otherwise."""
from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_suite import bag as bagio
from anc_suite.testing import stop_process
from anc_suite.testing.netns import TwoHosts, netns_skip_reason

pytestmark = pytest.mark.ros

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
PARAMS = str(ROOT / 'config' / 'isolator.yaml')


class _Watcher:
    """``hosts_watch.py`` on a host: the last index of plant/u it saw, and the last one with
    u ≠ 0 (the last sample a controller drove)."""

    def __init__(self, hosts, side, env):
        self.proc = hosts.popen(side, [sys.executable, str(ROOT / 'test' / 'hosts_watch.py')],
                                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
        self.k = self.driven = -1
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        for line in self.proc.stdout:
            m = re.match(r'k=(-?\d+) driven=(-?\d+)', line)
            if m:
                self.k, self.driven = int(m.group(1)), int(m.group(2))

    def until(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end or self.proc.poll() is not None:
                return False
            time.sleep(0.02)
        return True

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


class _Run:
    """Processes of one test on the two hosts, each stopped in :meth:`close`."""

    def __init__(self, hosts: TwoHosts, log_dir: Path):
        self.hosts, self.log_dir = hosts, log_dir
        env = {k: v for k, v in os.environ.items()
               if k not in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')}
        env.update(ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)),
                   PYTHONUNBUFFERED='1', OPENBLAS_NUM_THREADS='1')
        self.env = env
        self.procs: list[subprocess.Popen] = []
        self.watchers: list[_Watcher] = []

    def start(self, side: str, exe: str, *params: str) -> subprocess.Popen:
        args = [str(BIN / exe), '--ros-args', '--params-file', PARAMS]
        for p in params:
            args += ['-p', p]
        log = open(self.log_dir / f'{exe}-{len(self.procs)}.log', 'wb')
        proc = self.hosts.popen(side, args, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        proc.log_path = log.name
        log.close()
        self.procs.append(proc)
        return proc

    def watch(self, side: str) -> _Watcher:
        w = _Watcher(self.hosts, side, self.env)
        self.watchers.append(w)
        return w

    @staticmethod
    def output(proc) -> str:
        return Path(proc.log_path).read_text(errors='replace')

    @staticmethod
    def stop(proc, sig=signal.SIGINT, timeout=20.0) -> int | None:
        return stop_process(proc, sig, timeout)

    def close(self):
        for w in self.watchers:
            w.close()
        for proc in reversed(self.procs):
            self.stop(proc)


@pytest.fixture
def run(tmp_path):
    reason = netns_skip_reason()
    if reason is not None:
        pytest.skip(reason)
    hosts = TwoHosts()
    r = _Run(hosts, tmp_path)
    try:
        yield r
    finally:
        r.close()
        hosts.close()
    assert not any(n in (os.listdir('/run/netns') if os.path.isdir('/run/netns') else [])
                   for n in hosts.names.values()), 'test namespaces left behind'


def _contiguous(series, last):
    idx = np.asarray(series.indices)
    assert series.gaps == 0, (series.topic, series.first_gaps)
    assert idx.size and idx[-1] in last and idx.size == idx[-1] - idx[0] + 1, \
        (series.topic, idx[:3], idx[-3:])
    return idx


def test_lockstep_across_two_hosts_equals_simulate(run, tmp_path):
    n = 8000          # the recorder may join a topic up to ~1.5 s (a few thousand samples) late
    rec = run.start('b', 'bag_recorder', f'output:={tmp_path / "bag"}')
    str_p = run.start('b', 'str_controller')
    plant = run.start('a', 'plant_simulator', f'max_samples:={n}', 'start_delay_s:=30.0')
    assert plant.wait(120) == 0, run.output(plant)[-2000:]
    assert f'plant: {n} samples, 0 timeouts' in run.output(plant), run.output(plant)[-2000:]
    assert run.stop(str_p) == 0 and run.stop(rec) == 0, run.output(rec)[-2000:]
    series = bagio.read_bag(tmp_path / 'bag').series
    ref = simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n},
                   with_reference=False)
    iy = _contiguous(series['/plant/y'], (n - 1, n))
    iu = _contiguous(series['/plant/u'], (n - 1,))
    assert iy[0] < n // 2 and iu[0] < n // 2       # the recorder joined early in the run
    y = np.asarray(series['/plant/y'].values)[iy < n]
    u = np.asarray(series['/plant/u'].values)
    assert np.max(np.abs(y - ref.y[iy[iy < n]])) == 0.0
    assert np.max(np.abs(u - ref.u[iu])) == 0.0


def test_static_peers_alone_join_the_hosts(run):
    """LOCALHOST with ROS_STATIC_PEERS: no multicast at all (rmw_fastrtps turns it off under
    LOCALHOST), the hosts find each other only through the peer each names."""
    n = 1000
    env = dict(run.env, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    run.env = dict(env, ROS_STATIC_PEERS=run.hosts.addresses['a'])
    str_p = run.start('b', 'str_controller')
    run.env = dict(env, ROS_STATIC_PEERS=run.hosts.addresses['b'])
    plant = run.start('a', 'plant_simulator', f'max_samples:={n}', 'start_delay_s:=30.0')
    assert plant.wait(120) == 0, run.output(plant)[-2000:]
    assert f'plant: {n} samples, 0 timeouts' in run.output(plant), run.output(plant)[-2000:]
    assert run.stop(str_p) == 0


@pytest.mark.slow   # make test-slow: the kill and restart of a controller on the same host are in
#                    make test (reliability/test_faults.py), the link between hosts here by the
#                    lockstep run and (serial) the link going down
def test_remote_controller_sigkill_plant_safe_then_reengaged(run):
    plant = run.start('a', 'plant_simulator', 'max_samples:=0', 'actuation_timeout_s:=0.3',
                      'start_delay_s:=30.0')
    str_p = run.start('b', 'str_controller')
    w = run.watch('b')
    assert w.until(lambda: w.driven >= 300, 60.0), run.output(plant)[-2000:]
    str_p.send_signal(signal.SIGKILL)
    str_p.wait(10)
    # the plant goes on at one sample per actuation_timeout_s, applying u = 0; the watcher may
    # still be receiving the last samples the STR drove, so the run of zeros is read twice,
    # the second time after what was in flight has landed
    assert w.until(lambda: w.k >= w.driven + 5, 15.0), (w.k, w.driven)
    in_flight = time.monotonic() + 0.5
    assert w.until(lambda: time.monotonic() > in_flight and w.k >= w.driven + 5, 15.0), \
        (w.k, w.driven)
    k_dead = w.k
    assert plant.poll() is None
    run.start('b', 'str_controller')
    assert w.until(lambda: w.driven >= k_dead + 300, 60.0), (w.k, w.driven)
    assert run.stop(plant) == 0
    out = run.output(plant)
    assert 'applying u = 0' in out
    assert int(re.search(r'(\d+) timeouts', out.split('plant: ')[-1]).group(1)) >= 4


@pytest.mark.serial   # a 0.2 s actuation timeout: a worker's CPU-bound test beside it made the
#                       plant time out once before the outage in CI rehearsals
def test_link_down_for_2_s_plant_safe_and_nothing_lost(run, tmp_path):
    timeout_s = 0.2
    rec = run.start('b', 'bag_recorder', f'output:={tmp_path / "bag"}')
    str_p = run.start('b', 'str_controller')
    plant = run.start('a', 'plant_simulator', 'max_samples:=0',
                      f'actuation_timeout_s:={timeout_s}', 'start_delay_s:=30.0')
    w = run.watch('b')
    # (long enough before the outage for the recorder to have discovered every publisher: a
    # participant that misses its first discovery reply waits for the next announcement, 0.5 s,
    # and its endpoints for the next discovery heartbeat, 1 s)
    assert w.until(lambda: w.driven >= 10000, 60.0), run.output(plant)[-2000:]
    k_down = w.k
    run.hosts.link(up=False)
    time.sleep(2.0)                 # the outage itself
    run.hosts.link(up=True)
    # lockstep resumes: the STR drives again, well past the outage
    assert w.until(lambda: w.driven >= k_down + 2000, 60.0), (w.k, w.driven, k_down)
    assert run.stop(plant) == 0
    out = run.output(plant)
    m = re.search(r'plant: (\d+) samples, (\d+) timeouts, (\d+) resends', out)
    assert m, out[-2000:]
    samples, timeouts, resends = (int(g) for g in m.groups())
    # ~2 s / actuation_timeout_s samples applied u = 0 while the link was down
    assert 5 <= timeouts <= 2.0 / timeout_s + 5, timeouts
    assert run.stop(str_p) == 0 and run.stop(rec) == 0, run.output(rec)[-2000:]
    series = bagio.read_bag(tmp_path / 'bag').series
    iu = _contiguous(series['/plant/u'], (samples - 1,))
    _contiguous(series['/plant/y'], (samples - 1, samples))
    assert series['/plant/u'].duplicates <= resends
    # the held samples: u = 0 for the timed-out samples after the link went down
    u = np.asarray(series['/plant/u'].values)
    after = iu > k_down
    zeros = int(np.count_nonzero(u[after] == 0.0))
    assert zeros >= timeouts - 1, (zeros, timeouts)
    # anc bag info shows the outage: the samples the plant held at u = 0
    from anc_suite.bag.analysis import bag_info

    assert np.asarray(series['/str/u'].indices)[0] < k_down, 'the recorder joined str/u late'
    row = {r['topic']: r for r in bag_info(tmp_path / 'bag')['topics']}['/plant/u']
    assert row['held'] == timeouts, (row.get('held'), row.get('first_held'), timeouts)
    assert all(a > k_down for a, _ in row['first_held'])
    print(f'link down 2 s at k={k_down}: {timeouts} samples at u = 0, {samples} samples, '
          f'{len(iu)} of plant/u in the bag from k={iu[0]}, {resends} resends')
