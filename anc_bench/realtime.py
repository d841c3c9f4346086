"""Realtime cases of ``anc bench``: a plant and a controller in separate processes on the wall
clock (late ticks, latency), and the bare-thread and C references of the same machine.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from anc_bench.ros import _case_env, _executable, _stop, private_domain_id
from anc_suite import registry
from anc_suite.ros.shm import clean_shm
from anc_suite.ros.shm import shm_files as _shm_files

#: rate -> (experiment whose plant runs at that rate, what is measured)
REALTIME_EXPERIMENTS = {2000: 'magnetostrictive', 3000: 'duct'}


#: rate -> pin both processes to one CPU? At 2 kHz the loop fits one CPU and pinning saves the
#: cross-CPU wake-ups (late 1.1-1.9 % pinned vs 2.2-4.2 % not, before the 50 ms heartbeat); at
#: 3 kHz the duct loop (STR n = 50, m = 150) nearly fills one CPU and a disturbance leaves a
#: backlog of hundreds of late ticks (pinned 10.6 %, 30.4 %, 50.8 %; not pinned 11.9 %, 10.7 %)
REALTIME_PINNED = {2000: True, 3000: False}


_REPORT = re.compile(r'realtime: (\d+) ticks, (\d+) late \(late fraction ([0-9.eE+-]+)\), (\d+) held')


#: the rest of the plant's exit report: clock overruns, latency, runs of late ticks
_DETAIL = re.compile(r'(\d+) clock overruns, y\(k\) -> u\(k\) latency p50 (\S+) us, p99 (\S+) us'
                     r'(?:, (\d+) runs of late ticks \(longest (\d+) from)?')


def realtime_cpu() -> int | None:
    """The CPU both realtime processes are pinned to: the last one this process may use (None
    where affinity cannot be set)."""
    try:
        return max(os.sched_getaffinity(0))
    except (AttributeError, OSError, ValueError):
        return None


def run_realtime(name: str, rate_hz: int, duration_s: float, skip_late_u: bool = True) -> dict:
    """Late fraction with ``plant_simulator`` (``mode:=realtime``) and ``str_controller`` in two
    processes for ``duration_s`` at ``rate_hz`` (2 kHz: the magnetostrictive experiment, STR
    n = 1, m = 31, RLS; 3 kHz: the duct, STR n = 50, m = 150, projection), each with its
    experiment's parameter file. The plant counts a tick at which u(k) has not arrived as late and
    prints the count at exit; the fraction is late ticks / live ticks (ticks with a controller).

    At 2 kHz both processes are pinned to one CPU (:func:`realtime_cpu`, :data:`REALTIME_PINNED`),
    as ``taskset -c N`` would: on this machine (a VM) waking a thread on the other CPU costs
    ≈ 28 µs against ≈ 4 µs on the same one (a pipe ping-pong between two processes: 55.7 µs
    round trip across CPUs, 7.4 µs on one), and a y(k) → u(k) round trip involves several such
    wake-ups. At 3 kHz the loop needs both CPUs. ``skip_late_u``: the STR's (see
    docs/realtime.md, the cross-process backlog).
    """
    from anc_compose.experiment import config_dir, load_experiment

    experiment = REALTIME_EXPERIMENTS[rate_hz]
    str_params = {k: v for k, v in load_experiment(experiment).get('str', {}).items()
                  if k in ('n', 'm', 'estimator')}
    params_file = config_dir() / f'{experiment}.yaml'
    samples = int(round(duration_s * rate_hz))
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(private_domain_id()), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'PYTHONUNBUFFERED': '1'})
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    str_cmd = [*_executable(registry.executable('str')), '--ros-args', '--params-file', str(params_file),
               '-p', f'skip_late_u:={str(skip_late_u).lower()}']
    plant_cmd = [*_executable(registry.executable('plant')), '--ros-args', '--params-file', str(params_file),
                 '-p', 'mode:=realtime', '-p', f'max_samples:={samples}', '-p', 'start_delay_s:=20.0']
    cpu = realtime_cpu() if REALTIME_PINNED.get(rate_hz, True) else None

    def pin():                      # in the child, before exec
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})

    shm_before = _shm_files()
    procs: list[subprocess.Popen] = []
    outputs = {}
    try:
        with tempfile.TemporaryDirectory(prefix='anc-bench-') as tmp:
            logs = {k: open(Path(tmp) / f'{k}.log', 'w+', encoding='utf-8') for k in ('str', 'plant')}
            try:
                procs.append(subprocess.Popen(str_cmd, env=env, stdout=logs['str'], stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL, preexec_fn=pin))
                procs.append(subprocess.Popen(plant_cmd, env=env, stdout=logs['plant'],
                                              stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                              preexec_fn=pin))
                t0 = time.monotonic()
                bound = 30.0 + 3.0 * duration_s          # discovery + start gate + the run itself
                try:
                    procs[1].wait(timeout=bound)
                except subprocess.TimeoutExpired:
                    raise RuntimeError(f'plant_simulator did not finish {samples} realtime samples '
                                       f'within {bound:.0f} s') from None
                wall_s = time.monotonic() - t0
                _stop(procs[0])
            finally:
                for proc in procs:
                    _stop(proc, grace_s=2.0)
                for key, fh in logs.items():
                    fh.seek(0)
                    outputs[key] = fh.read()
                    fh.close()
    finally:
        removed = clean_shm(shm_before)
    result = _realtime_report(outputs, procs[1].returncode)
    return {'name': name, 'us_per_sample': None, 'rate_hz': rate_hz, 'duration_s': duration_s,
            'experiment': experiment, 'params': str_params, **result,
            'cpu_affinity': None if cpu is None else [cpu],
            'plant_exit_code': procs[1].returncode, 'wall_s': round(wall_s, 2),
            'commands': [' '.join(str_cmd), ' '.join(plant_cmd)],
            'shm_files_removed': len(removed),
            'unit_note': 'late_fraction = late ticks / (ticks - held); us_per_sample not applicable'}


def _realtime_report(outputs: dict, plant_exit: int | None) -> dict:
    """The plant's exit report (ticks, late and held ticks, latency detail) and the STR's last
    report line, parsed from the two processes' output."""
    reports = list(_REPORT.finditer(outputs.get('plant', '')))
    m = reports[-1] if reports else None                  # the last report is the exit report
    if m is None:
        tail = outputs.get('plant', '')[-600:]
        raise RuntimeError(f'no realtime report in plant_simulator output (exit {plant_exit}): '
                           f'{tail!r}')
    detail: dict = {}
    d = _DETAIL.search(outputs['plant'], m.end())
    if d is not None:
        detail = {'clock_overruns': int(d.group(1)), 'u_latency_p50_us': float(d.group(2)),
                  'u_latency_p99_us': float(d.group(3))}
        if d.group(4) is not None:
            detail.update(late_runs=int(d.group(4)), late_run_max=int(d.group(5)))
    str_report = [ln for ln in outputs.get('str', '').splitlines() if ln.startswith('str:')]
    hist = re.findall(r'timing histograms \(json\): (\{.*\})', outputs['plant'])
    if hist:
        import json
        detail['histograms'] = {**json.loads(hist[-1]), 'source': "the plant's exit report"}
    skips = re.search(r'(\d+) late u skipped', str_report[-1]) if str_report else None
    if skips is not None:
        detail['skipped_late_u'] = int(skips.group(1))
    return {'late_fraction': float(m.group(3)), 'ticks': int(m.group(1)),
            'late_ticks': int(m.group(2)), 'held_ticks': int(m.group(4)), **detail,
            'str_report': str_report[-1] if str_report else None}


# --------------------------------------------------------------------------------------------
# the realtime host and the physical references
def _rtref(args: list[str], env: dict, timeout_s: float) -> dict:
    """Run ``python -m anc_bench.rtref ARGS`` and return its JSON line."""
    import json

    proc = subprocess.run([sys.executable, '-m', 'anc_bench.rtref', *args], env=env,
                          capture_output=True, text=True, timeout=timeout_s)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith('{')]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f'anc_bench.rtref {args[0]} failed (exit {proc.returncode}): '
                           f'{(proc.stdout + proc.stderr)[-500:]!r}')
    return json.loads(lines[-1])


def run_references(rate_hz: int, seconds: float) -> dict:
    """The two physical references of a realtime case at ``rate_hz`` (:mod:`anc_bench.rtref`):
    the bare clock's late fraction and the bare cross-process rclpy ping-pong's, each run for
    ``seconds`` right before the case."""
    env = _case_env()
    ns = f'/rtref{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
    bound = 3 * seconds + 40.0
    clock = _rtref(['clock', str(rate_hz), str(seconds)], env, bound)
    pong = subprocess.Popen([sys.executable, '-m', 'anc_bench.rtref', 'pong', '--ros-args', '-r',
                             f'__ns:={ns}'], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        ping = _rtref(['ping', str(rate_hz), str(seconds), '--ros-args', '-r', f'__ns:={ns}'],
                      env, bound)
    finally:
        _stop(pong)
    return {'bare_clock_late_fraction': clock['late_fraction'],
            'pingpong_late_fraction': ping['late_fraction'],
            'references': {'seconds': seconds, 'bare_clock': clock, 'pingpong': ping}}
