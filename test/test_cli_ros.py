"""``anc run`` and ``anc param`` against running node processes: live retuning, refused values,
the live controller swap PDC → STR."""
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_control.metrics import rms
from anc_suite.cli.ros import parse_value
from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    find_executable,
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)


def anc(console, *args, timeout=60.0):
    """Run ``anc …`` with the console's (isolated) environment; returns (status, stdout, stderr)."""
    proc = subprocess.run([find_executable('anc'), *args], env=console.env, capture_output=True,
                          text=True, timeout=timeout)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.parametrize('text, value', [
    ('3', 3), ('0.5', 0.5), ('1e-4', 1e-4), ('true', True), ('C', 'C'), ('str/u', 'str/u'),
    ('[1, 2.5]', [1.0, 2.5]), ('[a, b]', ['a', 'b']), ('-1', -1), ('.inf', float('inf')),
    ('__import__("os")', '__import__("os")'),
])
def test_parse_value_is_yaml_scalar_without_evaluation(text, value):
    assert parse_value(text) == value


@pytest.mark.parametrize('text', ['{a: 1}', '[[1], [2]]', '[1, a]', '~', '[]'])
def test_parse_value_refuses_non_parameter_values(text):
    with pytest.raises(ValueError):
        parse_value(text)


def test_anc_run_execs_the_console_script(console):
    status, out, err = anc(console, 'run', 'plant_simulator', '--ros-args', '-p', 'max_samples:=5',
                           '-p', 'start_delay_s:=0.1', '-p', 'actuation_timeout_s:=0.05')
    assert status == 0, err
    assert 'plant: 5 samples, 5 timeouts' in out      # no controller: u = 0 after each timeout
    status, _, err = anc(console, 'run', 'no_such_node')
    assert status != 0 and 'unknown executable' in err


def test_anc_param_node_not_found_says_where_it_looked_and_what_it_saw(console):
    status, _, err = anc(console, 'param', 'get', 'nobody', 'eta', '--timeout', '1')
    assert status == 1 and 'node /nobody not found' in err
    assert f'ROS_DOMAIN_ID={console.env["ROS_DOMAIN_ID"]}' in err
    rng = console.env.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    assert (f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng}' if rng else 'default discovery range') in err
    # a running node of that base name under another namespace is named
    dither = console.start('dither_generator', *console.ros_args())
    try:
        status, _, err = anc(console, 'param', 'get', 'dither', 'amplitude', '--timeout', '6')
        assert status == 1, err
        assert f'a node of that name runs as: {console.node("dither")}' in err, err
    finally:
        dither.interrupt()


def _wait_log(proc, pattern, timeout=15.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = re.search(pattern, proc.output())
        if m:
            return m
        time.sleep(0.05)
    return None


# 90 s of unthrottled lockstep with a dozen `anc param` processes: a slow test (make test-slow);
# make test keeps the live swap through the README walk-through and the refusals in-process
# (test/reliability/test_parameters.py)
@pytest.mark.slow
def test_live_retune_refusals_and_swap_while_plant_runs(ros_context, console):
    col = SampleCollector(ros_context, ['plant/y', 'plant/u', 'pdc/u'],
                          namespace=console.namespace).start()
    pdc_node, plant_node = console.node('pdc'), console.node('plant')
    try:
        # generous timeouts: this checks that nothing is lost, on a shared, loaded machine
        ros = console.ros_args('input_timeout_s:=3.0', params_file=console.params_file('isolator'))
        plant = console.start('plant_simulator', *ros, '-p', 'max_samples:=0',
                              '-p', 'actuation_timeout_s:=5.0',
                              '-p', 'actuation_topic:=pdc/u', '-p', 'start_delay_s:=60.0')
        assert col.spin_until(lambda: col.matched(['plant/y', 'plant/u']), 20.0), plant.output()
        console.start('dither_generator', *ros)
        pdc = console.start('pdc_controller', *ros)
        str_p = console.start('str_controller', *ros)
        assert col.spin_until(lambda: col.count('plant/u') >= 200, 30.0), plant.output()[-2000:]

        # -- accepted changes take effect at a logged sample index
        status, out, err = anc(console, 'param', 'set', pdc_node, 'scheme', 'C')
        assert status == 0, err
        m = _wait_log(pdc, r"parameter change at k=(\d+): scheme='C'")
        assert m, pdc.output()[-2000:]
        k_scheme = int(m.group(1))
        assert k_scheme > 0
        status, out, err = anc(console, 'param', 'set', pdc_node, 'eta', '5e-9')
        assert status == 0, err
        m = _wait_log(pdc, r'parameter change at k=(\d+): eta=5e-09')
        assert m and int(m.group(1)) > k_scheme
        status, out, _ = anc(console, 'param', 'get', pdc_node, 'scheme')
        assert status == 0 and out.strip() == 'scheme = C'

        # -- refused: reason printed, non-zero exit, node unchanged and still running
        refusals = [('scheme', 'D', 'scheme must be one of'), ('eta', '-1', 'eta'),
                    ('fir_length', '0', 'fir_length'), ('eta', 'fast', 'Wrong parameter type')]
        calls = [subprocess.Popen([find_executable('anc'), 'param', 'set', pdc_node, name, value],
                                  env=console.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True) for name, value, _ in refusals]
        for (name, value, reason), call in zip(refusals, calls, strict=True):
            _, err = call.communicate(timeout=60)
            assert call.returncode != 0, (name, value)
            assert reason in err, err
        for name, expect in [('scheme', 'C'), ('eta', '5e-09'), ('fir_length', '150')]:
            status, out, _ = anc(console, 'param', 'get', pdc_node, name)
            assert out.strip() == f'{name} = {expect}'
        k_now = col.last_index('pdc/u')
        assert col.spin_until(lambda: col.last_index('pdc/u') > k_now + 100, 10.0)
        assert pdc.poll() is None

        # -- list shows descriptions
        status, out, _ = anc(console, 'param', 'list', plant_node)
        assert status == 0 and 'actuation_topic [string] = pdc/u' in out
        assert 'plant [string] (read-only) = isolator' in out

        # -- the live swap PDC → STR
        status, _, err = anc(console, 'param', 'set', plant_node, 'actuation_topic', 'str/u')
        assert status == 0, err
        m = _wait_log(plant, r"parameter change at k=(\d+): actuation_topic='str/u'")
        assert m
        k_swap = int(m.group(1))
        assert col.spin_until(lambda: col.last_index('plant/u') >= k_swap + 1500, 60.0)
        assert plant.interrupt(10.0) == 0
        assert pdc.interrupt(10.0) == 0
        assert str_p.interrupt(10.0) == 0
    finally:
        col.close()
    # no lost or duplicated sample: the plant never timed out, neither controller saw a gap
    assert re.search(r'plant: \d+ samples, 0 timeouts', plant.output()), plant.output()[-1500:]
    assert re.search(r'str: \d+ samples, 0 gaps', str_p.output()), str_p.output()[-1500:]
    assert re.search(r'pdc: \d+ samples, 0 gaps', pdc.output()), pdc.output()[-1500:]
    # (the test's own observer is not in the lockstep loop: under load it may miss a few
    # samples of this unthrottled run, so the comparisons below skip what it missed)
    n = col.last_index('plant/u') + 1
    y = col.array('plant/y', n)
    u = col.array('plant/u', n)
    pdc_u = col.array('pdc/u', n)
    both = np.isfinite(u) & np.isfinite(pdc_u)
    pre = both.copy()
    pre[:k_swap - 300] = False
    pre[k_swap:] = False
    post = both.copy()
    post[:k_swap + 10] = False
    post[k_swap + 300:] = False
    assert pre.sum() > 10 and post.sum() > 10, (pre.sum(), post.sum())
    assert np.array_equal(u[pre], pdc_u[pre])           # the PDC drove up to the swap
    assert not np.allclose(u[post], pdc_u[post])        # then the STR (the PDC still runs)
    yu = simulate({'experiment': 'isolator', 'controller': 'none', 'samples': n},
                  with_reference=False).y
    w = 300

    def att(a, b):
        ok = np.isfinite(y[a:b])
        assert ok.sum() > w // 4, (a, b, ok.sum())
        return 20 * np.log10(rms(yu[a:b][ok]) / rms(y[a:b][ok]))

    before, after = att(k_swap - w, k_swap), att(n - w, n)
    # the STR, now driving, ends far above what the PDC (still converging) had reached
    assert after > 25.0 and after > before + 3.0, (before, after)


def test_anc_cli_module_runs():
    proc = subprocess.run([sys.executable, '-m', 'anc_suite.cli', 'param', '--help'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and 'list' in proc.stdout
