"""Each node in its own process (console scripts): lockstep equals the in-process graph / simulate,
SIGKILL of the driving controller (timeout → u = 0, restart re-engages), realtime late fraction."""
import re
import signal

import numpy as np
import pytest

from anc_control.experiment import config_dir
from anc_control.simulate import simulate
from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros

ISOLATOR = str(config_dir() / 'isolator.yaml')
MAGNETO = str(config_dir() / 'magnetostrictive.yaml')


def _ros(*params, file=ISOLATOR):
    args = ['--ros-args', '--params-file', file]
    for p in params:
        args += ['-p', p]
    return args


def test_separate_processes_lockstep_equal_in_process(ros_context, console):
    n = 1500
    col = SampleCollector(ros_context, ['plant/y', 'plant/u', 'str/u'])
    try:
        str_p = console.start('str_controller', *_ros())
        ident = console.start('system_identifier', *_ros())
        col.spin_until(lambda: col.node.count_publishers('str/u') > 0, 20.0)
        plant = console.start('plant_simulator', *_ros(f'max_samples:={n}'))
        ok = col.spin_until(lambda: col.count('plant/u') >= n, 60.0)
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


def test_sigkill_of_driving_controller_times_out_and_restart_reengages(ros_context, console):
    col = SampleCollector(ros_context, ['plant/y', 'plant/u'])
    try:
        str_p = console.start('str_controller', *_ros())
        col.spin_until(lambda: col.node.count_publishers('str/u') > 0, 20.0)
        plant = console.start('plant_simulator', *_ros('max_samples:=0', 'actuation_timeout_s:=0.3'))
        assert col.spin_until(lambda: col.count('plant/u') >= 300, 30.0), plant.output()[-2000:]
        str_p.popen.send_signal(signal.SIGKILL)
        str_p.wait(10.0)
        k_kill = col.last_index('plant/u')
        # the plant goes on at one sample per actuation_timeout_s, applying u = 0
        assert col.spin_until(lambda: col.last_index('plant/u') >= k_kill + 4, 10.0)
        k_dead = col.last_index('plant/u')
        u = col.array('plant/u')
        assert (u[k_kill + 3:k_dead + 1] == 0.0).all()
        assert plant.poll() is None
        # a restarted controller re-engages: the plant runs at full speed again, u ≠ 0
        console.start('str_controller', *_ros())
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
    col = SampleCollector(ros_context, ['plant/y'])
    try:
        str_p = console.start('str_controller', *_ros('n:=1', 'm:=31', file=MAGNETO))
        col.spin_until(lambda: col.node.count_publishers('str/u') > 0, 20.0)
        plant = console.start('plant_simulator',
                              *_ros('mode:=realtime', f'max_samples:={n}', file=MAGNETO))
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


def test_realtime_separate_processes_quick(ros_context, console):
    frac = _realtime(console, ros_context, 3.0)
    assert frac < 0.9        # a loose bound: the STR answers most ticks in time


@pytest.mark.slow
def test_realtime_separate_processes_10s(ros_context, console):
    frac = _realtime(console, ros_context, 10.0)
    assert frac < 0.9
