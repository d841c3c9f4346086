"""Guarantee 6: faults, with every node in its own process (the console scripts of .venv/bin).

* SIGKILL of the driving controller: the plant applies u = 0 after ``actuation_timeout_s`` and
  keeps running; a restarted controller re-engages (re-engage time and re-convergence measured).
* SIGKILL of the identifier under the split-form STR (``model_source: topic``): the STR holds the
  last model (``model_fallback: hold``) or falls back to its own estimator (``internal``), as
  documented in ``anc_suite/nodes/str_controller.py``; the plant stays driven and attenuated.
* SIGKILL of the recorder mid-run: the bag opens and holds everything up to at most the last
  second before the kill (data lost measured).
* SIGINT of every node: clean exit (status 0); the bag is closed with its metadata.

An in-process monitor on this test's domain watches the topics; waits are bounded.
"""
from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from anc_suite import bag as bagio
from anc_suite.registry import executable

from .conftest import ROOT, start, stop
from .graphs import Collector

PARAMS = ['--params-file', str(ROOT / 'config' / 'isolator.yaml')]


def _start(procs, name, params=None, tmp_path=None):
    log = None if tmp_path is None else tmp_path / f'{name}-{len(procs)}.log'
    p = start(name, params, log_path=log, extra=PARAMS)
    procs.append(p)
    return p


class Monitor:
    """Arrival-time log of plant/y and plant/u (index, value, wall time)."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.raw_node('monitor')
        self.y = Collector(self.node, 'plant/y')
        self.u = Collector(self.node, 'plant/u')

    @property
    def t_y(self) -> dict:
        return self.y.times

    @property
    def t_u(self) -> dict:
        return self.u.times

    def started(self, timeout_s: float = 90.0) -> int:
        """Wait until both topics deliver to the monitor; the first index it has of both (the
        graph may run before the monitor's subscriptions match)."""
        ok = self.ros.spin_until(lambda: self.y.last() >= 0 and self.u.last() >= 0, timeout_s)
        assert ok, 'the monitor receives nothing'
        return max(min(self.t_y), min(self.t_u))

    def last_u(self) -> int:
        return self.u.last()

    def wait_u(self, k: int, timeout_s: float) -> bool:
        return self.ros.spin_until(lambda: self.last_u() >= k, timeout_s)

    def u_values(self, lo: int, hi: int) -> np.ndarray:
        d = self.u.by_index()
        return np.array([d.get(k, np.nan) for k in range(lo, hi)])

    def y_values(self, lo: int, hi: int) -> np.ndarray:
        d = self.y.by_index()
        return np.array([d.get(k, np.nan) for k in range(lo, hi)])


def _rms(x) -> float:
    """RMS of the samples the monitor received (it is a test probe: ≥ 90 % must be there)."""
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    assert ok.mean() >= 0.9, f'the monitor missed {np.count_nonzero(~ok)} of {x.size} samples'
    return float(np.sqrt(np.mean(np.square(x[ok]))))


def _report(name, result):
    print(f'\n{name}: ' + json.dumps(result))
    path = os.environ.get('ANC_RELIABILITY_JSON')
    if path:
        data = json.load(open(path)) if os.path.exists(path) else {}
        data[name] = result
        with open(path, 'w') as fh:
            json.dump(data, fh, indent=1)


PLANT = {'max_samples': 0, 'actuation_timeout_s': 0.3, 'start_delay_s': 30.0}
#: largest gap between two new plant/u samples after the controller's kill (nominal 0.3 s:
#: actuation_timeout_s; measured ≤ 0.37 s under load; the defect gave 3-4 s)
U0_MAX_GAP_S = 1.0
PERIOD = 30          # isolator first-mode period, samples (ΔT = 0.05 s, ω ≈ 0.2 rad/s… rounded)


@pytest.mark.parametrize('discovery_range', [
    'default', pytest.param('LOCALHOST', marks=pytest.mark.slow)])   # LOCALHOST: make test-slow
def test_controller_sigkill_plant_safe_and_restart_resumes(ros, procs, tmp_path, discovery_range):
    mon = Monitor(ros)
    plant = _start(procs, 'plant_simulator', PLANT, tmp_path)
    ctrl = _start(procs, 'str_controller', None, tmp_path)
    b = max(mon.started(), 0)
    assert mon.wait_u(b + 1500, 90.0), f'graph did not run: last plant/u {mon.last_u()}'
    u_before = mon.u_values(b + 1000, b + 1500)
    assert np.all(np.isfinite(u_before)) and np.any(u_before != 0.0)
    y_ctrl = _rms(mon.y_values(b + 1200, b + 1500))
    # kill the driving controller
    k_at_kill = mon.last_u()
    ctrl.send_signal(signal.SIGKILL)
    ctrl.wait(10)
    t_kill = time.monotonic()
    # watch 3 s, then wait (bounded, 6 s from the kill) for 8 new samples: the plant applies
    # u = 0 one actuation_timeout_s (0.3 s) after each y it is not answered. It used to stall
    # 3-4 s (6+ s in CI): its sends to the dead controller's Fast DDS shared-memory port blocked
    # 1 s each (anc_suite/ros/dds.py); no two new samples may now be more than U0_MAX_GAP_S apart
    ros.spin_for(3.0)
    end = t_kill + 6.0
    while time.monotonic() < end and mon.last_u() < k_at_kill + 8:
        ros.spin_for(0.1)
    assert plant.poll() is None, 'the plant died with its controller'
    k_after = mon.last_u()
    t_new = np.array(sorted(t for k, t in mon.t_u.items() if k > k_at_kill))
    gaps = np.diff(np.concatenate(([t_kill], t_new)))
    assert t_new.size >= 8, f'{t_new.size} plant/u samples in {time.monotonic() - t_kill:.1f} s'
    assert gaps.max() <= U0_MAX_GAP_S, f'the plant published no plant/u for {gaps.max():.2f} s'
    # the controller drove until it was killed; since then the plant applies exactly u = 0,
    # one sample per actuation_timeout_s (0.3 s): the plant is safe and still running
    u = mon.u_values(b, k_after + 1)
    u = np.concatenate((np.full(b, np.nan), u))
    k_last_driven = int(np.nonzero((u != 0.0) & np.isfinite(u))[0][-1])
    assert np.all(u[k_last_driven + 1:] == 0.0)
    assert k_after - k_last_driven >= 6, f'plant stopped after the kill at k={k_last_driven}'
    k_kill = k_last_driven
    ros.spin_for(1.0)
    assert mon.last_u() > k_after, 'the plant stopped advancing without a controller'
    k_after = mon.last_u()
    # restart: the new controller re-engages
    t_restart = time.monotonic()
    ctrl2 = _start(procs, 'str_controller', None, tmp_path)
    ok = ros.spin_until(lambda: any(v != 0.0 for k, v in mon.u.items if k > k_after), 60.0)
    assert ok, 'the restarted controller did not re-engage'
    k_re = min(k for k, v in mon.u.items if k > k_after and v != 0.0)
    t_re = mon.t_u[k_re] - t_restart
    # re-convergence: one-period rms of y back below the pre-kill controlled level × 3
    assert mon.wait_u(k_re + 3000, 90.0)
    y = mon.y_values(k_re, k_re + 3000)
    win = np.sqrt(np.convolve(np.square(y), np.ones(PERIOD) / PERIOD, mode='valid'))
    below = np.nonzero(win <= max(3.0 * y_ctrl, 0.5))[0]
    assert below.size, f'no re-convergence within 3000 samples (window rms min {win.min():.3f})'
    k_conv = int(below[0]) + PERIOD
    t_conv = mon.t_u[k_re + k_conv] - t_restart
    assert ctrl2.poll() is None and plant.poll() is None
    for p in (ctrl2, plant):
        assert stop(p) == 0
    _report('controller_kill', {'samples_at_u0_after_kill': int(k_after - k_kill),
                                'max_gap_after_kill_s': round(float(gaps.max()), 3),
                                'reengage_s_after_restart': round(t_re, 2),
                                'reconverged_samples_after_reengage': k_conv,
                                'reconverged_s_after_restart': round(t_conv, 2),
                                'y_rms_controlled_before_kill': round(y_ctrl, 4),
                                'seconds_without_controller': round(t_restart - t_kill, 2)})


@pytest.mark.parametrize('fallback', ['hold', 'internal'])
def test_identifier_sigkill_split_form_str_holds_or_falls_back(ros, procs, tmp_path, fallback):
    mon = Monitor(ros)
    plant = _start(procs, 'plant_simulator', PLANT, tmp_path)
    ident = _start(procs, 'system_identifier', None, tmp_path)
    ctrl = _start(procs, 'str_controller', {'model_source': 'topic', 'model_fallback': fallback,
                                            'input_timeout_s': 0.1}, tmp_path)
    b = mon.started()
    assert mon.wait_u(b + 1500, 90.0), f'graph did not run: last plant/u {mon.last_u()}'
    y_before = _rms(mon.y_values(b + 1200, b + 1500))
    ident.send_signal(signal.SIGKILL)
    ident.wait(10)
    k_kill = mon.last_u()
    assert mon.wait_u(k_kill + 1500, 60.0), 'the plant stopped after the identifier was killed'
    u = mon.u_values(k_kill + 100, k_kill + 1500)
    assert np.all(np.isfinite(u)) and np.count_nonzero(u == 0.0) < 10, 'the STR stopped driving'
    y_after = _rms(mon.y_values(k_kill + 1200, k_kill + 1500))
    # the split-form STR keeps cancelling: no worse than 3 dB from before the kill
    assert y_after <= y_before * 10 ** (3 / 20) + 0.05, (y_before, y_after)
    for p in (ctrl, plant):
        assert p.poll() is None
        assert stop(p) == 0
    _report(f'identifier_kill_{fallback}', {'y_rms_before': round(y_before, 4),
                                            'y_rms_after': round(y_after, 4)})


#: the crash-safety setting under test: with the default 1.0 s the loss measured 0.52–1.05 s
#: (a split period plus the drain and segment-close time), so "at most the last second" needs
#: a shorter period
SPLIT_S = 0.5


@pytest.mark.serial
def test_recorder_sigkill_bag_readable_up_to_the_last_second(ros, procs, tmp_path):
    bag = tmp_path / 'killed'
    mon = Monitor(ros)
    _start(procs, 'plant_simulator', PLANT, tmp_path)
    _start(procs, 'str_controller', None, tmp_path)
    assert mon.wait_u(mon.started() + 200, 90.0)
    rec = _start(procs, 'bag_recorder', {'output': str(bag), 'topics': ['plant/y', 'plant/u'],
                                         'split_every_s': SPLIT_S}, tmp_path)
    assert ros.spin_until(lambda: (bag / 'metadata.yaml').exists(), 30.0), 'recorder did not start'
    ros.spin_for(3.7)
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    t_kill = time.monotonic()
    k_at_kill = max(k for k, t in mon.t_y.items() if t <= t_kill)
    data = bagio.read_bag(bag, topics=['plant/y', 'plant/u'])
    y = data.series['/plant/y']
    # started mid-run, it still has the run from y(0) (the writers' transient-local history),
    # and with it the plant's re-sends of y(k) while it waited for u(k) at the start
    assert y.samples > 0 and y.gaps == 0 and int(y.indices[0]) == 0
    assert y.duplicates <= 50, y.duplicates
    k_last = int(y.indices[-1])
    # what the bag holds equals what was published
    ref = mon.y.by_index()
    common = [i for i, k in enumerate(y.indices) if int(k) in ref]
    assert len(common) >= 0.9 * y.samples
    np.testing.assert_array_equal(y.values[common], [ref[int(y.indices[i])] for i in common])
    lost_s = t_kill - mon.t_y[k_last]
    _report('recorder_kill', {'k_last_in_bag': k_last, 'k_published_at_kill': k_at_kill,
                              'samples_lost': k_at_kill - k_last, 'seconds_lost': round(lost_s, 3),
                              'segments': len(list(bag.glob('*.mcap'))), 'split_every_s': SPLIT_S})
    assert lost_s <= 1.0, f'{lost_s:.3f} s of data lost (split_every_s = {SPLIT_S})'


NODES = [executable(s) for s in ('plant', 'identifier', 'str', 'pdc', 'dither', 'recorder')]


def test_sigint_every_node_exits_cleanly_and_closes_the_bag(ros, procs, tmp_path):
    bag = tmp_path / 'sigint'
    mon = Monitor(ros)
    ps = {}
    for name in NODES:
        params = dict(PLANT) if name == 'plant_simulator' else None
        if name == 'bag_recorder':
            params = {'output': str(bag)}
        ps[name] = _start(procs, name, params, tmp_path)
    assert mon.wait_u(mon.started() + 300, 90.0), 'graph did not run'
    assert ros.spin_until(lambda: (bag / 'metadata.yaml').exists(), 30.0)
    ros.spin_for(0.5)
    codes = {}
    for name in reversed(NODES):           # recorder first: it sees everything until its exit
        codes[name] = stop(ps[name], signal.SIGINT, 20.0)
    logs = {p.name: p.read_text(errors='replace')[-400:] for p in tmp_path.glob('*.log')}
    assert all(c == 0 for c in codes.values()), (codes, logs)
    meta = bagio.open_summary(bag)
    assert meta.topics and all(t.message_count > 0 for t in meta.topics.values()), meta
    data = bagio.read_bag(bag)
    for name, t in meta.topics.items():
        if name in data.series:
            assert data.series[name].messages == t.message_count, name
    assert not (bag / '.staging').exists() or not any((bag / '.staging').iterdir())
