"""The everyday ROS tools without ``ros2``: ``anc node list``, ``anc topic list | echo | hz``,
``anc param describe | dump | load`` against running node processes; a dump is a parameters
file that a node starts from (strict configuration accepts it) and that ``load`` sets back."""
from __future__ import annotations

import re
import subprocess

import pytest
import yaml

from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    find_executable,
    wait_for,
)

pytestmark = pytest.mark.ros


def anc(console, *args, timeout=60.0):
    proc = subprocess.run([find_executable('anc'), *args], env=console.env, capture_output=True,
                          text=True, timeout=timeout)
    assert 'Traceback' not in proc.stdout + proc.stderr, proc.stderr[-2000:]
    return proc.returncode, proc.stdout, proc.stderr


def test_node_topic_and_param_tools(console, tmp_path):
    ns = console.namespace
    plant = console.start('plant_simulator', *console.ros_args(
        'actuation_topic:=none', 'max_samples:=0', params_file=console.params_file('isolator')))
    dither = console.start('dither_generator', *console.ros_args(
        'amplitude:=2.5', params_file=console.params_file('isolator')))
    try:
        ok = wait_for(lambda: f'{ns}/plant' in anc(console, 'node', 'list', '--spin-time', '1')[1]
                      and plant.poll() is None, 30.0, interval=0.2)
        assert ok, plant.output()[-2000:]
        status, out, _ = anc(console, 'node', 'list', '--spin-time', '1.5')
        assert status == 0 and {f'{ns}/plant', f'{ns}/dither'} <= set(out.split()), out
        status, out, _ = anc(console, 'topic', 'list', '-t', '--spin-time', '1.5')
        assert status == 0 and f'{ns}/plant/y [std_msgs/msg/Float64MultiArray]' in out, out

        status, out, err = anc(console, 'topic', 'echo', f'{ns}/plant/y', '--once', '--timeout', '20')
        assert status == 0, err
        assert re.search(r'- label: k0=\d+\n    size: 1\n', out) and out.rstrip().endswith('---'), out
        status, out, err = anc(console, 'topic', 'hz', f'{ns}/plant/y', '--duration', '2')
        assert status == 0, err
        rate = float(re.search(r'average rate: ([\d.]+)', out).group(1))
        assert rate > 50.0, out            # open loop, lockstep: as fast as the plant steps
        status, _, err = anc(console, 'topic', 'echo', f'{ns}/no/such', '--spin-time', '0.5')
        assert status == 1 and err.startswith(f'anc: topic {ns}/no/such not found'), err

        status, out, err = anc(console, 'param', 'describe', f'{ns}/dither', 'amplitude', 'seed')
        assert status == 0, err
        assert 'Parameter name: amplitude\n  Type: double\n' in out and 'Parameter name: seed' in out
        status, out, err = anc(console, 'param', 'describe', f'{ns}/dither', 'amplitud')
        assert status == 1 and "no parameter 'amplitud'" in err

        # `anc param list … | head`: the reader goes away before anc is done
        p = subprocess.Popen([find_executable('anc'), 'param', 'list', f'{ns}/plant'],
                             env=console.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert p.stdout is not None
        p.stdout.close()
        _, err_b = p.communicate(timeout=60)
        assert p.returncode == 0 and b'Traceback' not in err_b, err_b.decode()[-2000:]

        dump = tmp_path / 'dither.yaml'
        status, out, err = anc(console, 'param', 'dump', f'{ns}/dither', '--output', str(dump))
        assert status == 0, err
        doc = yaml.safe_load(dump.read_text())
        assert doc[f'{ns}/dither']['ros__parameters']['amplitude'] == 2.5
        # the dump is a parameters file: a node starts from it (strict: every key is known)
        status, out, err = anc(console, 'param', 'set', f'{ns}/dither', 'amplitude', '1.0')
        assert status == 0, err
        status, out, err = anc(console, 'param', 'load', f'{ns}/dither', str(dump))
        assert status == 0, (out, err)
        assert 'Set parameter amplitude successful' in out
        assert anc(console, 'param', 'get', f'{ns}/dither', 'amplitude')[1].strip() == \
            'amplitude = 2.5'
        (tmp_path / 'dither2.yaml').write_text(dump.read_text().replace(f'{ns}/dither:',
                                                                        f'{ns}/dither2:'))
        started = console.start('dither_generator', '--ros-args', '-r', f'__ns:={ns}', '-r',
                                '__node:=dither2', '--params-file', str(tmp_path / 'dither2.yaml'))
        assert wait_for(lambda: anc(console, 'param', 'get', f'{ns}/dither2', 'amplitude',
                                    '--timeout', '2')[1].strip() == 'amplitude = 2.5', 30.0,
                        interval=0.5), started.output()[-2000:]
        assert started.interrupt(10.0) == 0
    finally:
        assert dither.interrupt(10.0) == 0
        assert plant.interrupt(10.0) == 0
