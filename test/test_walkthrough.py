"""The README's walk-through, exactly as written: the commands of its two console blocks run as
separate processes in a fresh environment (only ``ROS_DOMAIN_ID`` set), under ROS 2's default
discovery range and under LOCALHOST. The test reads the block from README.md, so the two cannot
drift apart."""
from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from anc_suite import bag as bagio
from anc_suite.testing import (
    SampleCollector,
    apply_discovery_range,
    find_executable,
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = '<!-- walk-through:start -->', '<!-- walk-through:end -->'
#: the nodes the five long-running commands start, in the README's order
NODES = ('dither', 'pdc', 'str', 'recorder', 'plant')


def console_blocks(text: str) -> list[list[str]]:
    """The ``console`` code blocks of ``text``, each as its lines."""
    return [b.splitlines() for b in re.findall(r'```console\n(.*?)```', text, flags=re.S)]


def commands(lines: list[str]) -> list[tuple[str, list[str]]]:
    """``$ command`` lines (with ``\\`` continuations) and the output lines that follow each."""
    out: list[tuple[str, list[str]]] = []
    pending = None
    for line in lines:
        if pending is not None:
            pending += ' ' + line.strip()
            if not pending.endswith('\\'):
                out.append((pending, []))
                pending = None
            else:
                pending = pending[:-1].rstrip()
            continue
        if line.startswith('$ '):
            cmd = line[2:].strip()
            if cmd.endswith('\\'):
                pending = cmd[:-1].rstrip()
            else:
                out.append((cmd, []))
        elif out:
            out[-1][1].append(line)
    assert pending is None, 'unterminated continuation line'
    return out


def walkthrough() -> tuple[list[str], list[tuple[str, list[str]]]]:
    text = (ROOT / 'README.md').read_text(encoding='utf-8')
    assert text.count(BEGIN) == 1 and text.count(END) == 1, 'walk-through markers missing'
    section = text[text.index(BEGIN):text.index(END)]
    blocks = console_blocks(section)
    assert len(blocks) == 2, 'the walk-through has two console blocks: the nodes, then anc param'
    starts = [cmd for cmd, _ in commands(blocks[0])]
    return starts, commands(blocks[1])


def test_the_readme_block_parses_into_the_commands_the_test_runs():
    starts, calls = walkthrough()
    assert [shlex.split(c)[:3] for c in starts] == [
        ['anc', 'run', 'dither_generator'], ['anc', 'run', 'pdc_controller'],
        ['anc', 'run', 'str_controller'], ['anc', 'run', 'bag_recorder'],
        ['anc', 'run', 'plant_simulator']]
    assert starts[-1].endswith('-p actuation_topic:=pdc/u -p max_samples:=0')
    assert all(c.startswith('anc param ') for c, _ in calls) and len(calls) == 5
    assert all(len(out) == 1 for _, out in calls)


def _fresh_environment(discovery_range: str) -> dict[str, str]:
    """A shell as a user opens it: no ROS_* variable of this session but the domain id."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(('ROS_', 'FASTDDS_', 'RMW_'))}
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env['PATH'] = f'{Path(find_executable("anc")).parent}{os.pathsep}{env.get("PATH", "")}'
    env['PYTHONUNBUFFERED'] = '1'
    apply_discovery_range(env, discovery_range)
    return env


def _wait(predicate, timeout: float, step: float = 0.05) -> bool:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(step)
    return True


class _Terminal:
    """One long-running command, its output in a file."""

    def __init__(self, cmd: str, cwd: Path, env: dict, log: Path):
        self.cmd = cmd
        self.log = log
        self._fh = open(log, 'wb')
        self.popen = subprocess.Popen(shlex.split(cmd), cwd=cwd, env=env, stdout=self._fh,
                                      stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text(errors='replace')

    def ctrl_c(self, timeout: float = 20.0) -> int | None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                return self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=10)
                return None
        return self.popen.returncode

    def close(self):
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(timeout=10)
        self._fh.close()


@pytest.mark.parametrize('discovery_range', ['default', pytest.param('LOCALHOST', marks=pytest.mark.slow)])
def test_walkthrough_as_written(ros_context, tmp_path, discovery_range):
    starts, calls = walkthrough()
    cwd = tmp_path / 'repo'
    cwd.mkdir()
    shutil.copytree(ROOT / 'config', cwd / 'config')
    env = _fresh_environment(discovery_range)
    assert not (cwd / 'bags').exists()
    col = SampleCollector(ros_context, ['plant/u'], namespace='').start()
    terms: dict[str, _Terminal] = {}
    try:
        for node, cmd in zip(NODES, starts, strict=True):
            terms[node] = _Terminal(cmd, cwd, env, tmp_path / f'{node}.log')
            # a user starts the next terminal once this one is up: its node is on the graph
            up = _wait(lambda n=node: n in col.node.get_node_names() or
                       terms[n].popen.poll() is not None, 30.0)
            assert up and terms[node].popen.poll() is None, (node, terms[node].output()[-2000:])
        assert col.spin_until(lambda: col.count('plant/u') >= 500, 60.0), \
            terms['plant'].output()[-2000:]

        for cmd, expected in calls:
            proc = subprocess.run(shlex.split(cmd), cwd=cwd, env=env, capture_output=True,
                                  text=True, timeout=60)
            answer = (proc.stdout + proc.stderr).strip().splitlines()
            assert answer == expected, (cmd, proc.stdout, proc.stderr)
            refused = expected[0].startswith('anc: ')
            assert proc.returncode == (1 if refused else 0), (cmd, proc.returncode)

        m = re.search(r"parameter change at k=(\d+): scheme='C'", terms['pdc'].output())
        assert m, terms['pdc'].output()[-2000:]
        k_scheme = int(m.group(1))
        assert _wait(lambda: re.search(r"parameter change at k=(\d+): actuation_topic='str/u'",
                                       terms['plant'].output()), 15.0)
        k_swap = int(re.search(r"parameter change at k=(\d+): actuation_topic='str/u'",
                               terms['plant'].output()).group(1))
        assert k_scheme < k_swap
        assert col.spin_until(lambda: col.last_index('plant/u') >= k_swap + 1000, 60.0)
        # Ctrl-C in every terminal: the plant first, the recorder last
        for node in ('plant', 'pdc', 'str', 'dither', 'recorder'):
            assert terms[node].ctrl_c() == 0, (node, terms[node].output()[-2000:])
    finally:
        col.close()
        for t in terms.values():
            t.close()

    plant_out = terms['plant'].output()
    m = re.search(r'plant: (\d+) samples, 0 timeouts, (\d+) resends', plant_out)
    assert m, plant_out[-2000:]
    n, resends = int(m.group(1)), int(m.group(2))
    assert n > k_swap + 1000
    info = subprocess.run(['anc', 'bag', 'info', 'bags/swap'], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    # the recorder took the time axis from the plant section of the file it was started with
    from anc_plants import make_plant

    assert f"dt: {make_plant('isolator').dt:g} s" in info.stdout, info.stdout[:500]
    assert 'LATE START' not in info.stdout, info.stdout
    # the dither generator says what it does at start, and what it did at exit, once each
    dither_out = terms['dither'].output()
    assert dither_out.count('dither: uniform amplitude') == 1, dither_out[-2000:]
    assert len(re.findall(r'^dither: \d+ frames', dither_out, flags=re.M)) == 1, dither_out[-2000:]
    assert plant_out.count('plant: ') == 1, plant_out[-2000:]     # the exit line once
    series = bagio.read_bag(cwd / 'bags' / 'swap').series
    # every sample from the recorder's first to the plant's last, each once. The plant starts
    # once the PDC is there; a recorder that the plant has not discovered yet by then (its
    # discovery can take seconds) begins a few hundred samples in, before the changes.
    # The only repeated messages come from the plant's re-sends of y(k) (and u(k-1), for
    # k > 0) while u(k) had not come yet, which a controller answers by sending u(k) again.
    for topic in ('/plant/y', '/plant/u', '/plant/d', '/pdc/u', '/str/u'):
        s = series[topic]
        assert s.gaps == 0, (topic, s.gaps, s.first_gaps)
        limit = 0 if topic == '/plant/d' else resends
        assert s.duplicates <= limit, (topic, s.duplicates, resends)
    # (y(n) may be in the bag too: published, its u(n) never came before Ctrl-C)
    for topic, last in (('/plant/y', (n - 1, n)), ('/plant/u', (n - 1,))):
        idx = np.asarray(series[topic].indices)
        assert idx[0] < k_scheme and idx[-1] in last and len(idx) == idx[-1] - idx[0] + 1, \
            (topic, idx[:3], idx[-3:], n)
