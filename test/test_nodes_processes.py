"""Each node in its own process (console scripts): lockstep equals the in-process graph / simulate,
SIGKILL of the driving controller (timeout → u = 0, restart re-engages), realtime late fraction."""
import re
import signal

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros



def _ros(console, *params, file='isolator'):
    """``--ros-args`` under the test's own namespace (no clash with anyone sharing the domain)."""
    return console.ros_args(*params, params_file=console.params_file(file))


def _collector(ros_context, console, topics):
    return SampleCollector(ros_context, topics, namespace=console.namespace)


def test_separate_processes_lockstep_equal_in_process(ros_context, console):
    n = 1500
    col = _collector(ros_context, console, ['plant/y', 'plant/u', 'str/u'])
    try:
        # the plant first (it waits for a controller), then the observer matches, then the
        # controllers: the test sees every sample from y(0) on
        plant = console.start('plant_simulator',
                              *_ros(console, f'max_samples:={n}', 'start_delay_s:=60.0'))
        assert col.spin_until(lambda: col.matched(['plant/y', 'plant/u']), 20.0), plant.output()
        str_p = console.start('str_controller', *_ros(console))
        ident = console.start('system_identifier', *_ros(console))
        # (both topics: the executor may have taken every u(k) while some y(k) still wait)
        ok = col.spin_until(lambda: min(col.count('plant/u'), col.count('plant/y')) >= n, 60.0)
        assert ok, (col.count('plant/u'), plant.output()[-2000:], str_p.output()[-2000:])
        assert plant.wait(20.0) == 0            # the plant exits cleanly after max_samples
        assert str_p.poll() is None and ident.poll() is None
    finally:
        col.close()
    ref = simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n},
                   with_reference=False)
    y = col.array('plant/y', n)
    u = col.array('plant/u', n)
    assert np.isfinite(y).all() and np.isfinite(u).all()   # every index arrived
    assert float(np.max(np.abs(y - ref.y))) <= 1e-12
    assert float(np.max(np.abs(u - ref.u))) <= 1e-12
    assert 'plant: 1500 samples, 0 timeouts' in plant.output()
    # SIGINT → clean exit 0 for the controllers
    assert str_p.interrupt(10.0) == 0
    assert ident.interrupt(10.0) == 0


def test_separate_processes_pdc_with_dither_node_equal_simulate(ros_context, console):
    """PDC-online-B with the dither generator in its own process: δ comes over dither/delta in
    frames ahead of time; the run is sample for sample simulate's."""
    n = 1500
    col = _collector(ros_context, console, ['plant/y', 'plant/u', 'pdc/u'])
    try:
        plant = console.start('plant_simulator', *_ros(console, f'max_samples:={n}',
                                                       'start_delay_s:=60.0',
                                                       'actuation_topic:=pdc/u'))
        assert col.spin_until(lambda: col.matched(['plant/y', 'plant/u']), 20.0), plant.output()
        dither = console.start('dither_generator', *_ros(console))
        assert col.spin_until(lambda: col.node.count_publishers('dither/delta') > 0, 20.0)
        pdc = console.start('pdc_controller', *_ros(console, 'input_timeout_s:=3.0'))
        ok = col.spin_until(lambda: min(col.count('plant/u'), col.count('plant/y')) >= n, 90.0)
        assert ok, (col.count('plant/u'), plant.output()[-1500:], pdc.output()[-1500:])
        assert plant.wait(20.0) == 0
        assert pdc.interrupt(10.0) == 0 and dither.interrupt(10.0) == 0
    finally:
        col.close()
    ref = simulate({'experiment': 'isolator', 'controller': 'pdc', 'samples': n},
                   with_reference=False)
    y, u = col.array('plant/y', n), col.array('plant/u', n)
    assert np.isfinite(y).all() and np.isfinite(u).all()
    assert float(np.max(np.abs(y - ref.y))) <= 1e-12
    assert float(np.max(np.abs(u - ref.u))) <= 1e-12
    assert re.search(r'pdc: 1500 samples, 0 gaps, \d+ duplicates, 0 missing dither', pdc.output())


@pytest.mark.slow   # make test-slow: make test has the same kill and restart, with the gaps
#                    measured, in reliability/test_faults.py (test_controller_sigkill_…)
@pytest.mark.parametrize('discovery_range', ['default', 'LOCALHOST'])
def test_sigkill_of_driving_controller_times_out_and_restart_reengages(ros_context, console,
                                                                       discovery_range):
    col = _collector(ros_context, console, ['plant/y', 'plant/u'])
    try:
        plant = console.start('plant_simulator', *_ros(console, 'max_samples:=0',
                                                       'actuation_timeout_s:=0.3',
                                                       'start_delay_s:=60.0'))
        assert col.spin_until(lambda: col.matched(['plant/y', 'plant/u']), 20.0), plant.output()
        str_p = console.start('str_controller', *_ros(console))
        assert col.spin_until(lambda: col.count('plant/u') >= 300, 30.0), plant.output()[-2000:]
        str_p.popen.send_signal(signal.SIGKILL)
        str_p.wait(10.0)

        def last_driven() -> int:
            # the STR drove every sample up to its death; the collector may still be receiving
            # those (in lockstep the plant runs thousands of samples a second), so the kill is
            # located in the data, not by what the collector had seen when the signal was sent
            u = col.array('plant/u')
            return int(np.nonzero(np.isfinite(u) & (u != 0.0))[0][-1])

        # the plant goes on at one sample per actuation_timeout_s, applying u = 0
        assert col.spin_until(lambda: col.last_index('plant/u') >= last_driven() + 4, 10.0)
        k_kill = last_driven()
        k_dead = col.last_index('plant/u')
        u = col.array('plant/u')
        assert k_dead >= k_kill + 4 and (u[k_kill + 1:k_dead + 1] == 0.0).all()
        assert plant.poll() is None
        # a restarted controller re-engages: the plant runs at full speed again, u ≠ 0
        console.start('str_controller', *_ros(console))
        assert col.spin_until(lambda: col.last_index('plant/u') >= k_dead + 300, 30.0)
        u = col.array('plant/u')
        tail = u[-200:]
        assert np.isfinite(tail).all() and np.count_nonzero(tail) > 150
        assert plant.interrupt(10.0) == 0
    finally:
        col.close()
    out = plant.output()
    assert 'applying u = 0' in out
    timeouts = int(re.search(r'(\d+) timeouts', out.split('plant: ')[-1]).group(1))
    assert timeouts >= 4


def _realtime(console, ros_context, seconds):
    fs = 2000
    n = int(seconds * fs)
    col = _collector(ros_context, console, ['plant/y'])
    try:
        str_p = console.start('str_controller',
                              *_ros(console, 'n:=1', 'm:=31', file='magnetostrictive'))
        col.spin_until(lambda: col.node.count_publishers('str/u') > 0, 20.0)
        plant = console.start('plant_simulator',
                              *_ros(console, 'mode:=realtime', f'max_samples:={n}',
                                    file='magnetostrictive'))
        assert plant.wait(seconds + 30.0) == 0
    finally:
        col.close()
    out = plant.output()
    m = re.search(r'realtime: (\d+) ticks, (\d+) late \(late fraction ([0-9.]+)\)', out)
    assert m, out[-2000:]
    ticks, late, frac = int(m.group(1)), int(m.group(2)), float(m.group(3))
    assert ticks == n
    assert 0.0 <= frac <= 1.0 and late <= ticks
    assert str_p.interrupt(10.0) == 0
    print(f'realtime 2 kHz, {seconds:g} s, separate processes: late fraction {frac:.4f} '
          f'({late}/{ticks})')
    return frac


@pytest.mark.serial
def test_realtime_separate_processes_quick(ros_context, console):
    frac = _realtime(console, ros_context, 3.0)
    assert frac < 1.0        # a loose bound (shared 2-core machine): some u arrive in time


@pytest.mark.slow
def test_realtime_separate_processes_10s(ros_context, console):
    frac = _realtime(console, ros_context, 10.0)
    assert frac < 1.0


@pytest.mark.slow
@pytest.mark.parametrize('discovery_range', ['default'])
def test_a_default_participant_gets_and_sets_a_parameter_of_each_executable_quickly(
        ros_context, tmp_path, discovery_range):
    """From each executable's start until this process (a participant with default settings,
    its parameter client made before the start) has read a parameter and set it: median over
    10 starts ≤ 2 s, every start ≤ 10 s. (About 2 minutes: in ``make test-slow``.)"""
    from anc_bench.discovery import run_parameter_discovery

    res = run_parameter_discovery(ros_context, tmp_path, starts=10)
    summary = {e: (round(r['median_s'], 2), round(r['max_s'], 2)) for e, r in res.items()}
    print(f'time to a parameter answer (median s, max s) over 10 starts: {summary}')
    for exe, r in res.items():
        assert r['median_s'] <= 2.0, (exe, r['seconds'])
        assert r['max_s'] <= 10.0, (exe, r['seconds'])


def _busy_loops(n: int) -> list:
    """``n`` processes spinning the CPU (one per core: the machine under load)."""
    import subprocess
    import sys

    return [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]


def _recorder_under_load(console, tmp_path, n, at_least):
    import os

    from anc_suite import bag as bagio

    load = _busy_loops(os.cpu_count() or 2)
    try:
        rec = console.start('bag_recorder', *_ros(console, f'output:={tmp_path / "bag"}'))
        str_p = console.start('str_controller', *_ros(console))
        ident = console.start('system_identifier', *_ros(console))
        plant = console.start('plant_simulator',
                              *_ros(console, f'max_samples:={n}', 'start_delay_s:=60.0'))
        assert plant.wait(n / 100 + 120) == 0, plant.output()[-2000:]
        for p in (str_p, ident, rec):
            assert p.interrupt(30.0) == 0, p.output()[-2000:]
    finally:
        for p in load:
            p.kill()
            p.wait(10)
    m = re.search(r'plant: (\d+) samples, 0 timeouts, (\d+) resends', plant.output())
    assert m and int(m.group(1)) == n, plant.output()[-2000:]
    resends = int(m.group(2))
    series = bagio.read_bag(tmp_path / 'bag').series
    counts = {}
    for topic in ('plant/y', 'plant/u', 'plant/d', 'str/u'):
        s = series[f'{console.namespace}/{topic}']
        idx = np.asarray(s.indices)
        assert s.gaps == 0 and s.duplicates <= resends, (topic, s.gaps, s.first_gaps, s.duplicates)
        assert idx[-1] >= n - 1 and idx.size == idx[-1] - idx[0] + 1, (topic, idx[:3], idx[-3:])
        counts[topic] = int(idx.size)
    # once a topic reached the recorder, every later index did; under the load its discovery
    # of a publisher may take a few seconds (a few thousand samples)
    assert min(counts.values()) >= at_least, counts
    print(f'recorder in its own process, {len(load)} busy loops: {counts} samples, 0 gaps')


@pytest.mark.serial         # it makes its own load (a busy loop per core); not on top of a worker's
def test_recorder_in_its_own_process_loses_nothing_under_load(console, tmp_path):
    _recorder_under_load(console, tmp_path, 5_000, at_least=1)


@pytest.mark.slow
def test_recorder_in_its_own_process_loses_nothing_under_load_50k(console, tmp_path):
    _recorder_under_load(console, tmp_path, 56_000, at_least=50_000)
