"""ROS cases of ``anc bench``: the rclpy ping-pong baseline, the in-process node graph, and the
realtime runs across processes.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from anc_bench.timing import SkipCase, summarize
from anc_suite import registry
from anc_suite.ros.shm import clean_shm
from anc_suite.ros.shm import shm_files as _shm_files

__all__ = ['private_domain_id', 'run_pingpong']

_T = TypeVar('_T')


def private_domain_id() -> int:
    """A random ROS domain id for one bench context (1 … 101, the portable range)."""
    return random.SystemRandom().randint(1, 101)


def _ros_env() -> None:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def run_pingpong(round_trips: int, warmup: int = 200, timeout_s: float = 60.0,
                 raw: bool = False) -> dict:
    """``rclpy-pingpong``: two nodes bounce a one-sample ``Float64MultiArray`` frame (encoded and
    decoded by :mod:`anc_msgs_py`, QoS :func:`anc_msgs_py.sample_qos`) on one
    ``rclpy.experimental.EventsExecutor`` driven by ``spin_once`` loops.

    Returns the round-trip rate and per-round-trip statistics (µs, median = ``us_per_sample``);
    with ``raw`` also the per-round-trip ns (``_ns``) and the elapsed seconds (``_elapsed_s``).
    """
    _ros_env()
    try:
        import rclpy
        from rclpy.experimental import EventsExecutor
        from std_msgs.msg import Float64MultiArray
    except ImportError as exc:
        raise SkipCase(f'rclpy not importable: {exc}') from None
    from anc_msgs_py import decode, encode, sample_qos

    total = warmup + round_trips
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=private_domain_id())
    nodes = []
    executor = None
    try:
        ping = rclpy.create_node('bench_ping', context=ctx, start_parameter_services=False)
        pong = rclpy.create_node('bench_pong', context=ctx, start_parameter_services=False)
        nodes = [ping, pong]
        qos = sample_qos()
        pub_ping = ping.create_publisher(Float64MultiArray, 'bench/ping', qos)
        pub_pong = pong.create_publisher(Float64MultiArray, 'bench/pong', qos)
        stamps = np.zeros(total + 1, dtype=np.int64)
        state = {'k': 0}
        clock = time.perf_counter_ns

        def on_ping(msg):
            k, values = decode(msg)
            pub_pong.publish(encode(k, values))

        def on_pong(msg):
            k, values = decode(msg)
            k += 1
            stamps[k] = clock()
            state['k'] = k
            if k < total:
                pub_ping.publish(encode(k, values))

        pong.create_subscription(Float64MultiArray, 'bench/ping', on_ping, qos)
        ping.create_subscription(Float64MultiArray, 'bench/pong', on_pong, qos)
        executor = EventsExecutor(context=ctx)
        for node in nodes:
            executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while pub_ping.get_subscription_count() < 1 or pub_pong.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise RuntimeError('ping-pong endpoints did not match within 10 s')
            executor.spin_once(timeout_sec=0.01)
        stamps[0] = clock()
        pub_ping.publish(encode(0, [0.5]))
        deadline = time.monotonic() + timeout_s
        while state['k'] < total:
            if time.monotonic() > deadline:
                raise RuntimeError(f'ping-pong stalled after {state["k"]} of {total} round trips '
                                   f'({timeout_s} s bound)')
            executor.spin_once(timeout_sec=0.1)
    finally:
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=ctx)
    per_rt = np.diff(stamps[warmup:total + 1])
    elapsed_s = (stamps[total] - stamps[warmup]) / 1e9
    extra = {'_ns': per_rt, '_elapsed_s': elapsed_s} if raw else {}
    return {'name': 'rclpy-pingpong', **summarize(per_rt), **extra,
            'round_trips': round_trips, 'round_trips_per_s': round_trips / elapsed_s,
            'executor': 'rclpy.experimental.EventsExecutor (spin_once loop)',
            'message': 'std_msgs/Float64MultiArray, one sample, anc_msgs_py encode/decode',
            'unit_note': 'us_per_sample = median µs per round trip (ping -> pong -> ping)'}


def run_pingpong_around(round_trips: int, middle: Callable[[], _T]) -> tuple[dict, _T]:
    """Half the ping-pong round trips before ``middle()`` and half after, pooled: the baseline
    then sees the same load drift as the case it is compared with. Returns (pingpong, middle())."""
    shm_before = _shm_files()
    try:
        first = run_pingpong(max(round_trips // 2, 1), raw=True)
        try:
            result = middle()
        finally:
            second = run_pingpong(max(round_trips - round_trips // 2, 1), raw=True)
    finally:
        removed = clean_shm(shm_before)
    ns = np.concatenate([first.pop('_ns'), second.pop('_ns')])
    elapsed = first.pop('_elapsed_s') + second.pop('_elapsed_s')
    merged = {**first, **summarize(ns), 'round_trips': int(ns.size), 'round_trips_per_s': ns.size / elapsed,
              'round_trips_per_s_before_after': [first['round_trips_per_s'], second['round_trips_per_s']],
              'note': 'half of the round trips before graph-isolator-str, half after (pooled)',
              'shm_files_removed': len(removed)}
    return merged, result


#: samples of ``graph-isolator-str`` excluded from its rate: the first lockstep samples also pay
#: for discovery still settling, the middleware's pools growing and the recorder's first segment
#: (measured: the first 2,000 of a run at 60–70 % of the later rate)
GRAPH_WARMUP = 2000


def run_graph(samples: int, experiment: str = 'isolator', name: str = 'graph-isolator-str') -> dict:
    """``graph-isolator-str``: samples/s through plant + identifier + STR + recorder, lockstep, all
    nodes in one process on one EventsExecutor (:class:`anc_suite.ros.graph.NodeGraph`), recording a
    bag to a temporary directory. ``samples_per_s`` counts the samples after the first
    :data:`GRAPH_WARMUP` (wall clock at the plant's sample boundaries); ``samples_per_s_whole_run``
    is the run's samples over its whole wall time. The y it produced is compared with
    :func:`anc_compose.simulate` on the same configuration (``max_abs_diff_vs_simulate``; the
    lockstep contract says 0).
    """
    _ros_env()
    import rclpy

    import anc_suite.ros.graph as graph_mod
    from anc_compose.simulate import simulate

    warmup = min(GRAPH_WARMUP, samples // 4)
    marks = {}

    def mark(k: int) -> None:
        if k == warmup or k == samples - 1:
            marks[k] = time.monotonic()

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=private_domain_id())
    try:
        with tempfile.TemporaryDirectory(prefix='anc-bench-graph-') as tmp:
            t_build = time.monotonic()
            with graph_mod.NodeGraph(experiment, controller='str', samples=samples, identifier=True,
                                     record=str(Path(tmp) / 'bag'), context=ctx) as graph:
                build_s = time.monotonic() - t_build
                nodes = sorted(graph.nodes)
                graph.plant.on_boundary(mark)
                result = graph.run()
    finally:
        rclpy.try_shutdown(context=ctx)
    ref = simulate(result.config, with_reference=False)
    plant = result.counters.get('plant', {})
    whole = result.samples_per_s
    timed = samples - 1 - warmup
    if timed > 0 and len(marks) == 2 and marks[samples - 1] > marks[warmup]:
        rate = timed / (marks[samples - 1] - marks[warmup])
    else:
        rate, timed = whole, samples
    return {'name': name, 'us_per_sample': 1e6 / rate, 'samples_per_s': rate,
            'samples_per_s_whole_run': whole, 'samples': result.samples, 'warmup_samples': warmup,
            'rate_samples': timed, 'wall_s': round(result.wall_s, 3), 'build_s': round(build_s, 3),
            'nodes': nodes, 'experiment': experiment, 'controller': 'str',
            'timeouts': plant.get('timeouts'), 'resends': plant.get('resends'),
            'max_abs_diff_vs_simulate': float(np.nanmax(np.abs(result.y - ref.y))),
            'executor': 'rclpy.experimental.EventsExecutor (NodeGraph.run)',
            'unit_note': f'us_per_sample = wall time / samples after the first {warmup} (mean, '
                         'lockstep, recorder writing a bag)'}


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


def _executable(name: str) -> list[str]:
    """The console script ``name`` next to this interpreter (venv), else on PATH, else ``-m``."""
    cand = Path(sys.executable).parent / name
    if cand.is_file() and os.access(cand, os.X_OK):
        return [str(cand)]
    found = shutil.which(name)
    if found:
        return [found]
    module = {n.executable: n.module for n in (*registry.NODES.values(), *registry.COMPOSED.values())}
    return [sys.executable, '-m', module[name]]


def _stop(proc: subprocess.Popen, grace_s: float = 5.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5.0)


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


#: per node: a live parameter that a discovery probe reads and writes back unchanged (so the
#: node's behaviour does not change); a controller not listed: ``input_timeout_s``
_PROBED = {'plant': 'actuation_timeout_s', 'identifier': 'forgetting', 'str': 'forgetting',
           'pdc': 'eta', 'dither': 'amplitude', 'recorder': 'split_every_s'}


def _probe_parameters() -> dict:
    out = {node.executable: (section, _PROBED.get(section, 'input_timeout_s'))
           for section, node in registry.NODES.items() if not node.needs}
    out.update({exe: ('plant', _PROBED['plant']) for exe in registry.COMPOSED})   # the host's plant
    return out


#: per executable of the registry that starts on any machine (not those that need an audio
#: server or hardware, ``Node.needs``): its node name and the parameter its probe reads and writes
PROBE_PARAMETERS = _probe_parameters()


class ParameterProbe:
    """A participant's parameter client for one executable's node, made once and kept (a
    supervisor that waits for the node): :meth:`time_start` starts the executable and returns the
    seconds until the client has read one of its parameters and set it back
    (:data:`PROBE_PARAMETERS`); the process is then stopped (SIGINT) and its services gone.
    """

    def __init__(self, context, executable: str, out_dir: Path, timeout_s: float = 20.0):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter_client import AsyncParameterClient

        self.executable = executable
        self.node_name, self.parameter = PROBE_PARAMETERS[executable]
        self.out_dir = Path(out_dir)
        self.timeout_s = float(timeout_s)
        self.ns = f'/disc{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
        self.node = Node(f'probe{os.getpid()}', namespace=self.ns + '_probe', context=context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.client = AsyncParameterClient(self.node, f'{self.ns}/{self.node_name}')
        self.starts = 0
        #: the executable runs on the probe's domain, whatever this process's environment says
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(context.get_domain_id()))

    def _wait(self, done, proc, end, what):
        while not done():
            if time.monotonic() > end or (proc is not None and proc.poll() is not None):
                raise TimeoutError(f'{self.executable}: {what} within {self.timeout_s:g} s '
                                   f'(exit status {None if proc is None else proc.poll()})')
            self.executor.spin_once(timeout_sec=0.01)

    def time_start(self) -> float:
        from rclpy.parameter import Parameter, parameter_value_to_python

        self.starts += 1
        stem = f'{self.ns.strip("/")}_{self.starts}'
        args = [*_executable(self.executable), '--ros-args', '-r', f'__ns:={self.ns}']
        if self.executable == registry.executable('recorder'):
            args += ['-p', f'output:={self.out_dir / stem}']
        if self.executable in (registry.executable('plant'), *registry.COMPOSED):
            args += ['-p', 'max_samples:=0', '-p', 'start_delay_s:=60.0']
        log = open(self.out_dir / f'{stem}.log', 'wb')
        t0 = time.monotonic()
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                start_new_session=True)
        try:
            end = t0 + self.timeout_s
            self._wait(self.client.services_are_ready, proc, end, 'no parameter services')
            fut = self.client.get_parameters([self.parameter])
            self._wait(fut.done, proc, end, 'no get_parameters answer')
            got = fut.result()
            assert got is not None                    # done (waited for above)
            value = parameter_value_to_python(got.values[0])
            fut = self.client.set_parameters([Parameter(self.parameter, value=value)])
            self._wait(fut.done, proc, end, 'no set_parameters answer')
            answer = fut.result()
            assert answer is not None
            if not answer.results[0].successful:
                raise RuntimeError(f'{self.executable}: set {self.parameter} refused: '
                                   f'{answer.results[0].reason}')
            return time.monotonic() - t0
        finally:
            _stop(proc)
            log.close()
            # the next start is timed from a graph without this node
            self._wait(lambda: not self.client.services_are_ready(), None,
                       time.monotonic() + self.timeout_s, 'services still listed after the exit')

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def run_parameter_discovery(context, out_dir: Path, starts: int = 10,
                            executables=tuple(PROBE_PARAMETERS)) -> dict:
    """:meth:`ParameterProbe.time_start` ``starts`` times for each executable; per executable
    the list of seconds, its median and max."""
    out = {}
    for exe in executables:
        probe = ParameterProbe(context, exe, Path(out_dir))
        try:
            times = [probe.time_start() for _ in range(starts)]
        finally:
            probe.close()
        out[exe] = {'seconds': times, 'median_s': float(np.median(times)), 'max_s': float(max(times))}
    return out


def _in_bench_context(tag: str, work):
    """``work(context, tmp_dir)`` with a private rclpy context and a temporary directory, both
    removed afterwards with the Fast DDS files the case left."""
    import rclpy

    _ros_env()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=private_domain_id())
    before = _shm_files()
    try:
        with tempfile.TemporaryDirectory(prefix=f'anc-bench-{tag}-') as tmp:
            return work(ctx, Path(tmp))
    finally:
        rclpy.try_shutdown(context=ctx)
        clean_shm(before, ignore_pids=(os.getpid(),))


def run_discovery(starts: int) -> dict:
    """``discovery-parameters``: :func:`run_parameter_discovery` from a participant with default
    settings on a private domain; the median and max over every start of every executable, and
    per executable."""
    per = _in_bench_context('discovery', lambda ctx, tmp: run_parameter_discovery(ctx, tmp,
                                                                                  starts=starts))
    every = [t for r in per.values() for t in r['seconds']]
    return {'name': 'discovery-parameters', 'us_per_sample': None,
            'starts_per_executable': starts,
            'median_s': float(np.median(every)), 'max_s': float(max(every)),
            'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default'),
            'per_executable': {e: {'median_s': r['median_s'], 'max_s': r['max_s']}
                               for e, r in per.items()}}


FOUR_NODES = tuple(registry.executable(s) for s in ('plant', 'str', 'identifier', 'recorder'))


def time_to_first_sample(context, out_dir: Path, timeout_s: float = 30.0) -> float:
    """Start the plant, the STR, the identifier and the recorder at once (the isolator's
    parameter file) and return the seconds until a participant with default settings has
    received the first applied u (``plant/u``); the four are stopped (SIGINT) afterwards."""
    from anc_compose.experiment import config_dir
    from anc_suite.testing import SampleCollector

    ns = f'/first{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
    col = SampleCollector(context, ['plant/u'], namespace=ns).start()
    env = dict(os.environ, ROS_DOMAIN_ID=str(context.get_domain_id()))
    params = str(config_dir() / 'isolator.yaml')
    procs = []
    try:
        t0 = time.monotonic()
        for exe in FOUR_NODES:
            args = [*_executable(exe), '--ros-args', '-r', f'__ns:={ns}', '--params-file', params]
            if exe == registry.executable('recorder'):
                args += ['-p', f'output:={Path(out_dir) / ns.strip("/")}']
            if exe == registry.executable('plant'):
                args += ['-p', 'max_samples:=0', '-p', 'start_delay_s:=60.0']
            procs.append(subprocess.Popen(args, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, env=env,
                                          start_new_session=True))
        if not col.spin_until(lambda: col.count('plant/u') > 0, timeout_s):
            raise TimeoutError(f'no plant/u sample within {timeout_s:g} s of a four-node start')
        return time.monotonic() - t0
    finally:
        col.close()
        for p in procs:
            _stop(p)


def run_first_sample(starts: int) -> dict:
    """``discovery-first-sample``: :func:`time_to_first_sample` ``starts`` times."""
    times = _in_bench_context('first', lambda ctx, tmp: [time_to_first_sample(ctx, tmp)
                                                         for _ in range(starts)])
    return {'name': 'discovery-first-sample', 'us_per_sample': None, 'starts': starts,
            'seconds': times, 'median_s': float(np.median(times)), 'max_s': float(max(times)),
            'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default')}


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


def _case_env() -> dict:
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(private_domain_id()),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'})
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    return env


#: host case → (experiment, controllers composed, driving topic, rate)
HOST_CASES = {
    'realtime-host-duct-str-3khz': ('duct', ['str'], 'str/u', 3000),
    'realtime-host-magnetostrictive-str-2khz': ('magnetostrictive', ['str'], 'str/u', 2000),
    'realtime-host-duct-pdc-3khz': ('duct', ['pdc'], 'pdc/u', 3000),
    'realtime-host-swap-magnetostrictive-2khz': ('magnetostrictive', ['str', 'pdc'], 'str/u', 2000),
}

#: the swap case: (fraction of the run, node, parameter, value); value None: η × 2
HOST_EVENTS = [(0.3, 'plant', 'actuation_topic', 'pdc/u'), (0.5, 'pdc', 'eta', None),
               (0.7, 'plant', 'actuation_topic', 'str/u'), (0.85, 'str', 'forgetting', 0.9995)]

_HOST_REPORT = re.compile(
    r'realtime: (\d+) ticks, (\d+) late \(late fraction ([0-9.eE+-]+)\), (\d+) held \(no controller\), '
    r'(\d+) clock overruns, y\(k\) -> u\(k\) latency p50 (\S+) us, p99 (\S+) us, tick lateness '
    r'p50 (\S+) us, p99 (\S+) us, (\d+) runs of late ticks \(longest (\d+)')
_CHANGE = re.compile(r'\[(?:[^\]]*[./])?(\w+)\]: parameter change at k=(\d+): (\w+)=')


def _host_report(text: str) -> dict:
    reports = list(_HOST_REPORT.finditer(text))
    if not reports:
        raise RuntimeError(f'no realtime host report in its output: {text[-600:]!r}')
    m = reports[-1]
    return {'ticks': int(m.group(1)), 'late_ticks': int(m.group(2)),
            'late_fraction': float(m.group(3)), 'held_ticks': int(m.group(4)),
            'clock_overruns': int(m.group(5)), 'u_latency_p50_us': float(m.group(6)),
            'u_latency_p99_us': float(m.group(7)), 'tick_lateness_p50_us': float(m.group(8)),
            'tick_lateness_p99_us': float(m.group(9)), 'late_runs': int(m.group(10)),
            'late_run_max': int(m.group(11))}


def _expected_topics(controllers: list[str]) -> list[str]:
    from anc_compose.registry import CONTROLLERS
    from anc_msgs_py import TOPICS

    out = [TOPICS[k] for k in ('y', 'u_applied', 'd', 'x', 'tick_lateness', 'u_latency')]
    for c in controllers:
        out += CONTROLLERS[c].topics
        if CONTROLLERS[c].dither:
            out.append(TOPICS['dither'])
    return out


def _bag_check(bag: Path, samples: int, controllers: list[str], dt: float) -> dict:
    """Every expected topic has indices 0 … samples−1 (at least) exactly once; the late ticks
    and the histograms from the timing topics."""
    from anc_suite.bag import reader
    from anc_suite.ros.host import HIST_EDGES_US

    data = reader.read_bag(bag)
    by_rel = {name.split('/', 2)[-1] if name.count('/') > 2 else name.lstrip('/'): s
              for name, s in data.series.items()}
    topics, complete = {}, True
    for rel in _expected_topics(controllers):
        s = by_rel.get(rel)
        ok = (s is not None and s.samples > 0 and s.duplicates == 0 and s.gaps == 0
              and int(s.indices[0]) == 0 and int(s.indices[-1]) >= samples - 1)
        complete = complete and ok
        topics[rel] = None if s is None else {
            'samples': s.samples, 'first': int(s.indices[0]) if s.samples else None,
            'last': int(s.indices[-1]) if s.samples else None, 'gaps': s.gaps,
            'duplicates': s.duplicates, 'complete': ok}
    out: dict = {'bag_complete': complete, 'bag_topics': topics}
    late_s, lat_s = by_rel.get('plant/tick_lateness_us'), by_rel.get('plant/u_latency_us')
    if late_s is not None and lat_s is not None and late_s.samples == lat_s.samples:
        edges = [*HIST_EDGES_US, float('inf')]
        out['histograms'] = {'edges_us': list(HIST_EDGES_US),
                             'tick_lateness': np.histogram(late_s.values, edges)[0].tolist(),
                             'u_latency': np.histogram(lat_s.values, edges)[0].tolist(),
                             'source': 'the bag (plant/tick_lateness_us, plant/u_latency_us)'}
        out['_late_k'] = late_s.indices[(late_s.values + lat_s.values) > dt * 1e6]
    return out


class _ParameterSetter:
    """Sets parameters of the host's nodes from this process (a private context on the case's
    domain), as ``ros2 param set`` would."""

    def __init__(self, domain_id: int, ns: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node(f'bench_setter{os.getpid()}', context=self.ctx,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.ns = ns
        self.clients: dict = {}

    def _wait(self, fut, timeout_s: float = 10.0):
        end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > end:
                raise TimeoutError('no answer from the parameter service within 10 s')
            self.executor.spin_once(timeout_sec=0.01)
        return fut.result()

    def client(self, node: str):
        from rclpy.parameter_client import AsyncParameterClient

        if node not in self.clients:
            cl = AsyncParameterClient(self.node, f'{self.ns}/{node}')
            end = time.monotonic() + 20.0
            while not cl.services_are_ready():
                if time.monotonic() > end:
                    raise TimeoutError(f'{node}: no parameter services within 20 s')
                self.executor.spin_once(timeout_sec=0.02)
            self.clients[node] = cl
        return self.clients[node]

    def get(self, node: str, name: str):
        from rclpy.parameter import parameter_value_to_python

        return parameter_value_to_python(self._wait(self.client(node).get_parameters([name])).values[0])

    def set(self, node: str, name: str, value) -> None:
        from rclpy.parameter import Parameter

        res = self._wait(self.client(node).set_parameters([Parameter(name, value=value)]))
        if not res.results[0].successful:
            raise RuntimeError(f'{node}.{name}={value!r} refused: {res.results[0].reason}')

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _host_commands(name: str, ns: str, samples: int, bag: Path) -> tuple[list[str], list[str]]:
    """The recorder's and the host's command lines, with the experiment's parameter file copied
    next to the bag with sections that match the nodes under the namespace (``/**/plant:``) and
    the host's settings in its ``plant`` section."""
    import yaml

    from anc_compose.experiment import config_dir

    experiment, ctrls, topic, _rate = HOST_CASES[name]
    doc = {str(k).split('/')[-1]: v for k, v in yaml.safe_load(
        (config_dir() / f'{experiment}.yaml').read_text(encoding='utf-8')).items()}
    doc['plant']['ros__parameters'].update(
        mode='realtime', max_samples=samples, start_delay_s=30.0, host_controllers=list(ctrls),
        actuation_topic=topic)
    pf = bag.parent / f'{experiment}-host.yaml'
    pf.write_text(yaml.safe_dump({f'/**/{k}': v for k, v in doc.items()}, sort_keys=False),
                  encoding='utf-8')
    common = ['--ros-args', '-r', f'__ns:={ns}', '--params-file', str(pf)]
    rec = [*_executable(registry.executable('recorder')), *common, '-p', f'output:={bag}']
    host = [*_executable('realtime_host'), *common]
    return rec, host


def _drive_events(host: subprocess.Popen, log: Path, events, duration_s: float, env: dict,
                  ns: str, bound_s: float) -> list[dict]:
    """Wait for the host to finish (bounded); with ``events``, set each parameter at its
    fraction of the run after the sample clock started (from the host's log)."""
    setter = _ParameterSetter(int(env['ROS_DOMAIN_ID']), ns) if events else None
    done: list[dict] = []
    t_clock = None
    end = time.monotonic() + bound_s
    try:
        if setter is not None:
            setter.client('plant')                 # discovered before the clock starts
        pending = list(events or [])
        while host.poll() is None:
            if time.monotonic() > end:
                raise RuntimeError(f'realtime_host did not finish within {bound_s:.0f} s')
            if t_clock is None and 'sample clock started' in log.read_text(errors='replace'):
                t_clock = time.monotonic()
            if setter is not None and t_clock is not None and pending:
                frac, node, pname, value = pending[0]
                if time.monotonic() - t_clock >= frac * duration_s:
                    pending.pop(0)
                    if value is None:
                        value = 2.0 * float(setter.get(node, pname))
                    setter.set(node, pname, value)
                    done.append({'node': node, 'parameter': pname, 'value': value,
                                 't_s': round(time.monotonic() - t_clock, 3)})
            time.sleep(0.02)
    finally:
        if setter is not None:
            setter.close()
    return done


def _event_windows(text: str, events: list[dict], late_k, rate_hz: int) -> list[dict]:
    """Each applied change (the host's log: node, k) with the late ticks in the 100 ms after it."""
    out = []
    window = rate_hz // 10
    for m in _CHANGE.finditer(text):
        node, k, pname = m.group(1), int(m.group(2)), m.group(3)
        if not any(e['node'] == node and e['parameter'] == pname for e in events):
            continue
        late = None if late_k is None else int(np.count_nonzero((late_k >= k) & (late_k < k + window)))
        out.append({'node': node, 'parameter': pname, 'k': k, 'late_ticks_100ms': late})
    return out


def run_realtime_host(name: str, duration_s: float, refs: dict) -> dict:
    """A ``realtime-host-*`` case (:data:`HOST_CASES`), with ``refs`` (:func:`run_references`
    at its rate) merged in: the recorder
    (its own process, every topic) and ``realtime_host`` for ``duration_s``; the host's exit
    report, the bag checked index by index, the timing histograms from the bag, and (the swap
    case) the late ticks in the 100 ms after each live change (:data:`HOST_EVENTS`)."""
    experiment, ctrls, topic, rate = HOST_CASES[name]
    samples = int(round(duration_s * rate))
    env = _case_env()
    ns = f'/rthost{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
    events = HOST_EVENTS if 'swap' in name else None
    shm_before = _shm_files()
    try:
        with tempfile.TemporaryDirectory(prefix='anc-bench-host-') as tmp:
            bag = Path(tmp) / 'bag'
            rec_cmd, host_cmd = _host_commands(name, ns, samples, bag)
            logs = {k: Path(tmp) / f'{k}.log' for k in ('recorder', 'host')}
            with open(logs['recorder'], 'w') as rlog, open(logs['host'], 'w') as hlog:
                rec = subprocess.Popen(rec_cmd, env=env, stdout=rlog, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL)
                host = subprocess.Popen(host_cmd, env=env, stdout=hlog, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)
                t0 = time.monotonic()
                try:
                    done = _drive_events(host, logs['host'], events, duration_s, env, ns,
                                         60.0 + 3.0 * duration_s)
                    wall_s = time.monotonic() - t0
                finally:
                    _stop(host, grace_s=10.0)
                    _stop(rec, grace_s=30.0)
            text = logs['host'].read_text(errors='replace')
            report = _host_report(text)
            check = _bag_check(bag, samples, ctrls, 1.0 / rate)
    finally:
        removed = clean_shm(shm_before)
    late_k = check.pop('_late_k', None)
    out = {'name': name, 'us_per_sample': None, 'rate_hz': rate, 'duration_s': duration_s,
           'experiment': experiment, 'controllers': ctrls, 'driving': topic, **report,
           **refs, **check, 'host_exit_code': host.returncode, 'recorder_exit_code': rec.returncode,
           'wall_s': round(wall_s, 2), 'commands': [' '.join(rec_cmd), ' '.join(host_cmd)],
           'shm_files_removed': len(removed),
           'unit_note': 'late_fraction = late ticks / ticks (u(k) out more than one period after '
                        "tick k's deadline); us_per_sample not applicable"}
    if late_k is not None:
        # the same count over every 100 ms window of the run: what a change is compared with
        window = rate // 10
        per = np.bincount(np.asarray(late_k, dtype=np.int64) // window, minlength=samples // window)
        out['late_ticks_100ms_windows'] = {'mean': float(per.mean()), 'p95': float(np.percentile(per, 95)),
                                           'max': int(per.max()), 'windows': int(per.size)}
    if events:
        out['events_requested'] = done
        out['events'] = _event_windows(text, done, late_k, rate)
        windows = [e['late_ticks_100ms'] for e in out['events']]
        out['event_late_ticks_max'] = max(windows) if windows and None not in windows else None
    return out
