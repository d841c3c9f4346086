"""The commands of the README, the docs and the examples work as printed, from a shell with
nothing activated: the test reads their fenced ``sh`` / ``console`` blocks, and in a plain shell
(PATH without the virtual environment, no ROS variable but the domain) runs what each file tells
the reader to run before its commands (``. .venv/bin/activate``), then checks that every command
of the suite they name (``anc`` and the node executables) is found; and it starts the README's
first node command as printed, asks it for a parameter with ``anc param``, and stops it with
Ctrl-C. A file that uses ``anc`` or a node without an activation step before (or a
``.venv/bin/`` path) fails."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from anc_suite import registry
from anc_suite.testing import find_executable

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / 'README.md', *(ROOT / 'docs').glob('*.md'),
               *(ROOT / 'examples').glob('*/README.md')])
#: the suite's commands a reader types
OURS = {'anc', *registry.EXECUTABLES}
_FENCE = re.compile(r'^```(sh|console|bash|shell)[ \t]*\n(.*?)^```', re.S | re.M)
_PROMPT = re.compile(r'^(?:[\w.-]*\$)\s+(.*)$')
_ACTIVATE = re.compile(r'^(?:\.|source)\s+(\S*\.venv/bin/activate)\b')


def blocks(text: str) -> list[list[str]]:
    """The commands of ``text``'s fenced shell blocks, in order, each block a list (``console``:
    the prompted lines; ``sh``: every line that is not a comment), continuations joined."""
    out = []
    for kind, body in _FENCE.findall(text):
        cmds: list[str] = []
        pending = None
        for raw in body.splitlines():
            line = raw.rstrip()
            if pending is not None:
                pending += ' ' + line.strip()
            elif kind == 'console':
                m = _PROMPT.match(line)
                if not m:
                    continue
                pending = m.group(1).strip()
            else:
                if not line.strip() or line.lstrip().startswith('#'):
                    continue
                pending = line.strip()
            if pending.endswith('\\'):
                pending = pending[:-1].rstrip()
                continue
            cmds.append(pending)
            pending = None
        out.append(cmds)
    return out


def first_word(cmd: str) -> str:
    words = cmd.split()
    while words and re.fullmatch(r'[A-Za-z_]\w*=\S*', words[0]):   # VAR=value cmd
        words.pop(0)
    return words[0] if words else ''


def plain_env() -> dict[str, str]:
    """A new terminal: system PATH only, nothing of this virtual environment, the test's
    ROS domain and discovery range."""
    venv_bin = str(Path(find_executable('anc')).parent)
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(('ROS_', 'VIRTUAL_ENV', 'PYTHON', 'AMENT_', 'CONDA'))}
    env['PATH'] = os.pathsep.join(p for p in os.environ.get('PATH', '/usr/bin:/bin').split(os.pathsep)
                                  if p and Path(p).resolve() != Path(venv_bin).resolve())
    for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS'):
        if k in os.environ:
            env[k] = os.environ[k]
    return env


def steps(path: Path) -> list[tuple[list[str], str]]:
    """Each command of ours in ``path`` with the activation lines the file had the reader run
    before it (a ``.venv/bin/x`` path needs none)."""
    active: list[str] = []
    out = []
    for cmds in blocks(path.read_text(encoding='utf-8')):
        for cmd in cmds:
            if _ACTIVATE.match(cmd):
                active.append(_ACTIVATE.match(cmd).group(0))
                continue
            word = first_word(cmd)
            if word in OURS or word.endswith(tuple(f'/{w}' for w in OURS)):
                out.append((list(active), cmd))
    return out


def test_blocks_are_read_as_a_reader_types_them():
    text = ('```console\n$ . .venv/bin/activate\n$ anc run plant_simulator --ros-args \\\n'
            '      -p max_samples:=0\nplant: 0 samples\n```\n\n```sh\n# a comment\n'
            'ROS_DOMAIN_ID=3 anc bag info bags/x   # trailing\n```\n')
    assert blocks(text) == [['. .venv/bin/activate',
                             'anc run plant_simulator --ros-args -p max_samples:=0'],
                            ['ROS_DOMAIN_ID=3 anc bag info bags/x   # trailing']]
    assert first_word('ROS_DOMAIN_ID=3 anc bag info') == 'anc'


def _workdir(tmp_path: Path) -> Path:
    """A directory that looks like the repository after ``make study``: its .venv (a link),
    config and examples."""
    work = tmp_path / 'repo'
    work.mkdir()
    venv = ROOT / '.venv'
    if not venv.is_dir():
        pytest.skip('no .venv in the repository (run make venv)')
    (work / '.venv').symlink_to(venv)
    for d in ('config', 'examples'):
        (work / d).symlink_to(ROOT / d)
    return work


def test_every_command_of_ours_in_the_docs_is_found_as_printed(tmp_path):
    work = _workdir(tmp_path)
    env = plain_env()
    checked = 0
    missing = []
    for path in DOCS:
        for active, cmd in steps(path):
            word = first_word(cmd)
            script = '; '.join([*active, f'command -v {word} >/dev/null'])
            res = subprocess.run(['bash', '--noprofile', '--norc', '-c', script], cwd=work, env=env,
                                 capture_output=True, text=True, timeout=30)
            checked += 1
            if res.returncode != 0:
                missing.append(f'{path.relative_to(ROOT)}: {cmd[:90]} ({word}: not found '
                               f'{"after " + "; ".join(active) if active else "in a plain shell"})')
    assert checked >= 10
    assert not missing, '\n'.join(missing)


def test_the_readmes_first_node_command_starts_the_node(tmp_path):
    """The acceptance: in a new shell, after the README's own steps, its first node command
    starts the node; ``anc param get`` answers; Ctrl-C stops it with status 0."""
    readme = steps(ROOT / 'README.md')
    runs = [(a, c) for a, c in readme if c.split()[:2] == ['anc', 'run'] or
            first_word(c) in registry.EXECUTABLES]
    assert runs, 'the README runs no node'
    active, cmd = runs[0]
    work = _workdir(tmp_path)
    env = plain_env()
    exe = cmd.split()[2] if cmd.startswith('anc run') else first_word(cmd)
    section = next(s for s, n in registry.NODES.items() if n.executable == exe)
    log = tmp_path / 'node.log'
    with open(log, 'wb') as fh:
        proc = subprocess.Popen(['bash', '--noprofile', '--norc', '-c',
                                 '; '.join([*active, f'exec {cmd}'])], cwd=work, env=env,
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        ask = '; '.join([*active, f'anc param get {section} use_sim_time --timeout 30'])
        res = subprocess.run(['bash', '--noprofile', '--norc', '-c', ask], cwd=work, env=env,
                             capture_output=True, text=True, timeout=90)
        assert proc.poll() is None, log.read_text(errors='replace')[-2000:]
        assert res.returncode == 0 and res.stdout.strip() == 'use_sim_time = False', \
            (cmd, res.stdout, res.stderr, log.read_text(errors='replace')[-2000:])
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            end = time.monotonic() + 20
            while proc.poll() is None and time.monotonic() < end:
                time.sleep(0.05)
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
    assert proc.returncode == 0, log.read_text(errors='replace')[-2000:]
    assert 'Traceback' not in log.read_text(errors='replace')


def test_the_readme_is_a_users_guide_of_at_most_250_lines_with_no_dates():
    """Dated measurements belong in docs/ and the CHANGELOG, not in the README (issue 26)."""
    lines = (ROOT / 'README.md').read_text(encoding='utf-8').splitlines()
    assert len(lines) <= 250, len(lines)
    dated = [ln for ln in lines if re.search(r'\b20\d\d-\d\d-\d\d\b', ln)]
    assert not dated, dated
