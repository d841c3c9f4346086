"""The sound-card cases of ``anc bench``: ``audio_io`` controlling at the card's own rate through
a JACK server (the dummy driver, no hardware), the simulated rig (:mod:`anc_suite.testing.jackrig`)
between its output and its input, a controller hosted in the adapter's process.

Each case (``audio`` in ``config/bench.yaml``: ``rate_hz``, ``period`` frames, ``params``, a
parameter file of the adapter and its controller) starts its own JACK server under a unique name,
the rig and the adapter with ``control_rate`` = the card's rate (no decimation: one control
sample per frame, the controller called per sample inside the card's callback), and reads the
adapter's exit report: xruns during the run, the callback's processing time (p50, p99, longest)
against the period, and the loop latency its probe measured. A machine without JACK skips the
cases with the reason.
"""
from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from anc_bench.config import bench_cases
from anc_bench.ros import _case_env, _executable, _stop
from anc_suite.ros.shm import clean_shm, shm_files

__all__ = ['AUDIO_CASES', 'run_audio_case']

#: audio case → its ``config/bench.yaml`` entry
AUDIO_CASES = bench_cases()['audio']

_REPORT = re.compile(
    r'audio_io: (\d+) samples at (\S+) Hz .*? (\d+) xruns \(at k = (\[[^\]]*\]).*?; loop latency '
    r'(\d+|not measured)'
    r'(?: control samples)?; end: .*?; callback p50 (\S+) us, p99 (\S+) us, longest (\S+) us '
    r'\(from k=-?\d+\) of a (\S+) us period')


def _report(text: str) -> dict:
    found = list(_REPORT.finditer(text))
    if not found:
        raise RuntimeError(f'no audio_io exit report in its output: {text[-800:]!r}')
    m = found[-1]
    rate = float(m.group(2))
    lat = None if m.group(5) == 'not measured' else int(m.group(5))
    period_us = float(m.group(9))
    p99 = float(m.group(7))
    slew = re.search(r'clipped: \|u\| (\d+), slew (\d+)', m.group(0))
    return {'clipped_abs': int(slew.group(1)) if slew else None,
            'clipped_slew': int(slew.group(2)) if slew else None,
            'samples': int(m.group(1)), 'control_rate_hz': rate, 'xruns': int(m.group(3)),
            'xrun_at': [int(v) for v in re.findall(r'-?\d+', m.group(4))],
            'latency_samples': lat, 'latency_ms': None if lat is None else 1e3 * lat / rate,
            'callback_p50_us': float(m.group(6)), 'callback_p99_us': p99,
            'callback_max_us': float(m.group(8)), 'period_us': period_us,
            'callback_p99_of_period': p99 / period_us}


def run_audio_case(name: str, seconds: float) -> dict:
    """One sound-card case for ``seconds`` of control after the adapter's probe and open-loop
    spans; a dict with the exit report's figures (``skipped`` without JACK)."""
    from anc_core.paths import config_dir
    from anc_suite.testing.jackrig import DummyServer, jack_missing

    case = AUDIO_CASES[name]
    rate, period = int(case['rate_hz']), int(case['period'])
    base = {'name': name, 'us_per_sample': None, 'rate_hz': rate, 'period': period}
    why = jack_missing()
    if why is not None:
        return {**base, 'skipped': why}
    params = Path(case['params'])
    if not params.is_absolute():                 # relative to the source tree
        params = config_dir().parent / params
    if not params.is_file():
        return {**base, 'error': f'{params}: no such parameter file'}
    samples = int(round(seconds * rate))
    shm_before = shm_files()
    with tempfile.TemporaryDirectory(prefix='anc-bench-audio-') as tmp:
        server = DummyServer(Path(tmp) / 'jackd.log', rate, period)
        env = {**_case_env(), **server.env}
        rig_cmd = [sys.executable, '-m', 'anc_suite.testing.jackrig', '--server', server.name]
        io_cmd = [*_executable('audio_io'), '--ros-args', '--params-file', str(params),
                  '-p', f'server:={server.name}', '-p', f'control_rate:={float(rate)}',
                  '-p', f'max_samples:={samples}', '-p', 'start_delay_s:=0.0']
        logs = {k: Path(tmp) / f'{k}.log' for k in ('rig', 'audio_io')}
        rig = io = None
        try:
            with open(logs['rig'], 'w') as rlog, open(logs['audio_io'], 'w') as alog:
                rig = subprocess.Popen(rig_cmd, env=env, stdout=rlog, stderr=subprocess.STDOUT,
                                       start_new_session=True)
                _wait_for(logs['rig'], 'jackrig: ', rig, 20.0)
                t0 = time.monotonic()
                io = subprocess.Popen(io_cmd, env=env, stdout=alog, stderr=subprocess.STDOUT,
                                      start_new_session=True)
                io.wait(timeout=70.0 + 3.0 * seconds)   # start-up, probe, open loop, run
                wall = time.monotonic() - t0
        finally:
            for proc in (io, rig):
                if proc is not None:
                    _stop(proc, grace_s=10.0)
            server.close()
            removed = clean_shm(shm_before)     # a killed process's DDS segments
        text = logs['audio_io'].read_text(errors='replace')
    out = {**base, **_report(text), 'exit_code': io.returncode, 'wall_s': round(wall, 2),
           'params_file': str(case['params']), 'shm_files_removed': len(removed),
           'commands': [' '.join(rig_cmd), ' '.join(io_cmd)],
           'unit_note': 'callback times: the adapter\'s processing of one period; latency: '
                        'u -> y through the card and the rig, measured by its probe'}
    if io.returncode != 0:
        out['error'] = f'audio_io exited with {io.returncode}: {text[-600:]}'
    return out


def _wait_for(log: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if text in log.read_text(errors='replace'):
            return
        if proc.poll() is not None:
            raise RuntimeError(f'{log.stem} exited with {proc.returncode}: '
                               f'{log.read_text(errors="replace")[-600:]}')
        time.sleep(0.05)
    raise RuntimeError(f'{log.stem}: no {text!r} within {timeout_s} s')
