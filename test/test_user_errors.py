"""Every mistake a user can make on the command line gets one line, never a Python traceback:
each executable of the registry and each ``anc`` verb, with ``--help``, ``--ros-args --help``,
missing, malformed and misspelt parameters files, unknown ``-p`` names, non-bags, and a closed
pipe on stdout. Strict configuration: a misspelt key or section names the nearest valid one
(exit 1), ``strict:=false`` keeps rclpy's leniency, and a namespaced node reads the shipped
``/**/node:`` sections."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from anc_suite import registry
from anc_suite.testing import find_executable

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
#: every executable of the registry (console scripts), and the command line
EXECUTABLES = sorted(registry.EXECUTABLES)


def _run_all(cmds, cwd, timeout=60.0, parallel=4) -> list[subprocess.CompletedProcess]:
    """Run ``cmds`` (argument lists), ``parallel`` at a time; each bounded by ``timeout``."""
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    results: list = [None] * len(cmds)
    running: list = []
    todo = list(enumerate(cmds))
    while todo or running:
        while todo and len(running) < parallel:
            i, cmd = todo.pop(0)
            p = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True, start_new_session=True)
            running.append((i, cmd, p, time.monotonic()))
        for entry in list(running):
            i, cmd, p, t0 = entry
            if p.poll() is None and time.monotonic() - t0 < timeout:
                continue
            if p.poll() is None:
                p.kill()
            out, err = p.communicate(timeout=10)
            results[i] = subprocess.CompletedProcess(cmd, p.returncode, out, err)
            running.remove(entry)
        time.sleep(0.02)
    return results


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp('bad')
    (d / 'malformed.yaml').write_text('/**/pdc:\n  ros__parameters: [eta: 1\n')
    (d / 'flat.yaml').write_text('eta: 1.0\n')
    (d / 'empty').mkdir()
    (d / 'notabag.txt').write_text('hello\n')
    return d


def _exe(name: str) -> list[str]:
    return [find_executable(name)]


def _bad_inputs(d: Path) -> list[tuple[list[str], int]]:
    return [(['--ros-args', '--help'], 0),
            (['--ros-args', '--params-file', str(d / 'missing.yaml')], 1),
            (['--ros-args', '--params-file', str(d / 'malformed.yaml')], 1),
            (['--ros-args', '--params-file', str(d / 'flat.yaml')], 1),
            (['--ros-args', '--params-file', str(d / 'empty')], 1)]


@pytest.mark.parametrize('full', [False, pytest.param(True, marks=pytest.mark.slow)])
def test_every_executable_prints_its_help_and_refuses_bad_files_in_one_line(bad_files, full):
    """``--help`` on every executable; each bad input on every executable (slow), or, in the
    quick run, each executable one of them in turn (all of them covered)."""
    bad = _bad_inputs(bad_files)
    cases = []
    for i, exe in enumerate(EXECUTABLES):
        cases.append((exe, ['--help'], 0))
        cases += [(exe, a, c) for a, c in (bad if full else [bad[i % len(bad)]])]
    results = _run_all([_exe(exe) + args for exe, args, _ in cases], cwd=bad_files, timeout=30)
    for (exe, args, code), res in zip(cases, results, strict=True):
        text = res.stdout + res.stderr
        assert 'Traceback' not in text, (exe, args, text[-3000:])
        assert res.returncode == code, (exe, args, res.returncode, text[-2000:])
        if code == 0:
            assert res.stdout.startswith(f'usage: {exe}'), (exe, args, res.stdout[:300])
            assert 'Parameters' in res.stdout
        else:
            lines = res.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f'{exe}: '), (exe, args, res.stderr)
            assert 'parameters file' in lines[0]


def test_every_anc_verb_answers_bad_input_with_one_line(bad_files):
    anc = _exe('anc')
    cases = [
        (['bag', 'info', str(ROOT / 'config')], 2),
        (['bag', 'info', str(bad_files / 'empty')], 2),
        (['bag', 'info', str(bad_files / 'notabag.txt')], 2),
        (['bag', 'info', str(bad_files / 'nothing-here')], 2),
        (['bag', 'analyze', str(bad_files / 'empty')], 2),
        (['bag', 'plot', str(bad_files / 'empty'), '--out', str(bad_files / 'figs')], 2),
        (['bag', 'plot', str(bad_files / 'notabag.txt')], 2),
        (['run', 'no_such_node'], 2),
        (['run', 'plant_simulator', '--ros-args', '--params-file', 'missing.yaml'], 1),
        (['param', 'list', '/no_such_node', '--timeout', '0.5'], 1),
        (['param', 'get', '/no_such_node', 'eta', '--timeout', '0.5'], 1),
        (['param', 'set', '/no_such_node', 'eta', '1', '--timeout', '0.5'], 1),
        (['param', 'dump', '/no_such_node', '--timeout', '0.5'], 1),
        (['topic', 'echo', '/no/such/topic', '--spin-time', '0.3'], 1),
        (['topic', 'hz', '/no/such/topic', '--spin-time', '0.3'], 1),
    ]
    results = _run_all([anc + args for args, _ in cases], cwd=bad_files, timeout=30)
    for (args, code), res in zip(cases, results, strict=True):
        text = res.stdout + res.stderr
        assert 'Traceback' not in text, (args, text[-3000:])
        assert res.returncode == code, (args, res.returncode, text[-2000:])
        first = res.stderr.strip().splitlines()[0]
        assert first.startswith(('anc: ', 'plant_simulator: ')), (args, res.stderr)
    # the help of every verb prints and exits 0
    from anc_suite import cli

    verbs = [['--help'], ['param', 'list', '--help'], ['topic', 'echo', '--help'],
             *([v, '--help'] for v in cli.SUBCOMMANDS)]       # every verb of the dispatcher
    for args, res in zip(verbs, _run_all([anc + v for v in verbs], cwd=bad_files), strict=True):
        assert res.returncode == 0 and 'usage: anc' in res.stdout, (args, res.stderr[-2000:])


def test_a_closed_pipe_ends_quietly():
    """``… --help | head -1``: the reader goes away before the writer is done."""
    for cmd in (_exe('plant_simulator') + ['--help'], _exe('anc') + ['run', 'pdc_controller',
                                                                      '--help']):
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert p.stdout is not None
        p.stdout.close()                    # nobody reads: the first write gets EPIPE
        _, err = p.communicate(timeout=60)
        assert b'Traceback' not in err and b'BrokenPipe' not in err, err.decode()[-2000:]
        assert p.returncode in (0, 120), (cmd, p.returncode, err.decode()[-2000:])


def _params(tmp_path, text: str) -> str:
    f = tmp_path / 'p.yaml'
    f.write_text(text)
    return str(f)


def test_strict_configuration_names_the_mistake_and_the_nearest_name(tmp_path):
    pdc = _exe('pdc_controller')
    bad_key = _params(tmp_path, '/**/pdc:\n  ros__parameters:\n    etta: 1.0e-8\n')
    cases = [
        (['--ros-args', '--params-file', bad_key], "'etta'", "'eta'"),
        (['--ros-args', '-p', 'etaa:=1.0e-8'], "'etaa'", "'eta'"),
    ]
    misspelt = tmp_path / 'sec.yaml'
    misspelt.write_text('pcd:\n  ros__parameters:\n    eta: 1.0e-8\n')
    cases.append((['--ros-args', '--params-file', str(misspelt)], "'pcd'", "'pdc'"))
    results = _run_all([pdc + a for a, _, _ in cases], cwd=tmp_path, timeout=60)
    for (args, wrong, near), res in zip(cases, results, strict=True):
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 1, (args, res.returncode, res.stderr[-2000:])
        assert len(lines) == 1 and wrong in lines[0] and f'did you mean {near}' in lines[0], \
            (args, res.stderr)
        assert 'Traceback' not in res.stdout + res.stderr


def _wait_line(proc, pattern: str, timeout: float) -> str:
    """Read ``proc``'s merged output until a line contains ``pattern`` (bounded)."""
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    seen = ''
    end = time.monotonic() + timeout
    while time.monotonic() < end and pattern not in seen and proc.poll() is None:
        if sel.select(timeout=0.2):
            chunk = os.read(proc.stdout.fileno(), 65536).decode(errors='replace')
            if not chunk:
                break
            seen += chunk
    return seen


def _file_value(experiment: str, section: str, name: str):
    doc = yaml.safe_load((ROOT / 'config' / f'{experiment}.yaml').read_text())
    return next(body['ros__parameters'][name] for key, body in doc.items()
                if str(key).split('/')[-1] == section)


def test_strict_false_is_lenient_and_a_namespaced_node_reads_the_shipped_file(tmp_path):
    """``-r __ns:=/rig1 --params-file config/isolator.yaml`` applies the file's pdc section (the
    η the file has); ``strict:=false`` starts despite an unknown -p name."""
    eta = float(_file_value('isolator', 'pdc', 'eta'))
    ns = f'/rig{os.getpid()}'
    cmd = _exe('pdc_controller') + ['--ros-args', '-r', f'__ns:={ns}', '--params-file',
                                    str(ROOT / 'config' / 'isolator.yaml'), '-p', 'etaa:=1.0',
                                    '-p', 'strict:=false', '-p', 'realtime_priority:=0']
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        seen = _wait_line(proc, 'ignoring parameter', 30.0)
        assert proc.poll() is None, seen
        assert 'etaa' in seen, seen
        got = subprocess.run(_exe('anc') + ['param', 'get', f'{ns}/pdc', 'eta', '--timeout', '20'],
                             capture_output=True, text=True, timeout=60)
        assert got.returncode == 0, got.stderr
        assert float(got.stdout.split('=', 1)[1]) == pytest.approx(eta, rel=1e-12), got.stdout
    finally:
        if proc.poll() is None:
            proc.send_signal(2)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    assert proc.returncode == 0


if __name__ == '__main__':      # pragma: no cover
    sys.exit(pytest.main([__file__, '-q']))
