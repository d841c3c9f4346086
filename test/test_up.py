"""``anc up``: the README walk-through's five processes from examples/walkthrough.yaml; Ctrl-C
stops them all and the bag has every sample from 0 to the plant's last; a bad file is one line."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from anc_suite import bag as bagio
from anc_suite.cli.up import load_system
from anc_suite.testing import SampleCollector, find_executable, ros_context_fixture  # noqa: F401

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]


def test_the_walkthrough_file_names_the_readme_processes_in_order():
    system = load_system(ROOT / 'examples' / 'walkthrough.yaml')
    procs = system['processes']
    assert [p['executable'] for p in procs] == ['dither_generator', 'pdc_controller',
                                               'str_controller', 'bag_recorder', 'plant_simulator']
    plant = procs[-1]['args']
    assert plant[plant.index('-p') + 1:] == ['actuation_topic:=pdc/u', '-p', 'max_samples:=0']
    assert all(any(a.endswith('config/isolator.yaml') for a in p['args']) for p in procs)
    assert procs[3]['ready'] == {'node': 'recorder', 'delay_s': 1.0}


@pytest.mark.parametrize('text, message', [
    ('processes: []', 'needs a list "processes"'),
    ('processes: [{executable: nope}]', "executable 'nope' is not one of"),
    ('processes: [{executable: str_controller, prams: {}}]', "unknown field(s) ['prams']"),
    ('processes: [{executable: str_controller, params_files: [missing.yaml]}]',
     'params file missing.yaml not found'),
])
def test_a_bad_system_file_is_one_line_and_status_2(tmp_path, capsys, text, message):
    from anc_suite.cli import main

    f = tmp_path / 'system.yaml'
    f.write_text(text, encoding='utf-8')
    assert main(['up', str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and message in err, err


def test_anc_up_runs_the_walkthrough_and_ctrl_c_loses_nothing(ros_context, tmp_path):
    cwd = tmp_path / 'repo'
    (cwd / 'examples').mkdir(parents=True)
    shutil.copytree(ROOT / 'config', cwd / 'config')
    shutil.copy(ROOT / 'examples' / 'walkthrough.yaml', cwd / 'examples')
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    out = open(tmp_path / 'up.out', 'wb')
    up = subprocess.Popen([find_executable('anc'), 'up', 'examples/walkthrough.yaml',
                           '--log-dir', 'logs'], cwd=cwd, env=env, stdout=out,
                          stderr=subprocess.STDOUT, start_new_session=True)
    col = SampleCollector(ros_context, ['plant/u'], namespace='').start()

    def text():
        if not out.closed:
            out.flush()
        return (tmp_path / 'up.out').read_text(errors='replace')

    try:
        end = time.monotonic() + 90.0
        while time.monotonic() < end and text().count(' up (pid ') < 5 and up.poll() is None:
            time.sleep(0.1)
        assert text().count(' up (pid ') == 5, text()
        assert col.spin_until(lambda: col.last_index('plant/u') >= 1500, 60.0), text()
        up.send_signal(signal.SIGINT)                      # Ctrl-C
        assert up.wait(60.0) == 0, text()
    finally:
        col.close()
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait(10.0)
        out.close()
    lines = text().splitlines()
    for name in ('dither', 'pdc', 'str', 'recorder', 'plant'):
        assert f'anc up: {name}: stopped, status 0' in lines, lines
    # the plant was stopped first: the order of the stop lines is the reverse of the start
    stops = [ln.split(':')[1].strip() for ln in lines if ln.endswith('stopped, status 0')]
    assert stops == ['plant', 'recorder', 'str', 'pdc', 'dither']
    plant_log = (cwd / 'logs' / 'plant.log').read_text(errors='replace')
    n = int(re.search(r'plant: (\d+) samples, 0 timeouts', plant_log).group(1))
    series = bagio.read_bag(cwd / 'bags' / 'swap').series
    for topic in ('/plant/y', '/plant/u', '/pdc/u'):
        s = series[topic]
        idx = list(s.indices)
        assert idx[0] == 0 and s.gaps == 0, (topic, idx[:5], s.gaps)
        assert idx[-1] >= n - 1 and sorted(set(idx)) == list(range(idx[-1] + 1)), topic
