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
    :func:`anc_control.simulate` on the same configuration (``max_abs_diff_vs_simulate``; the
    lockstep contract says 0).
    """
    _ros_env()
    import rclpy

    import anc_suite.ros.graph as graph_mod
    from anc_control.simulate import simulate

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
    module = {n.executable: n.module for n in registry.NODES.values()}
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


def run_realtime(name: str, rate_hz: int, duration_s: float) -> dict:
    """Late fraction with ``plant_simulator`` (``mode:=realtime``) and ``str_controller`` in two
    processes for ``duration_s`` at ``rate_hz`` (2 kHz: the magnetostrictive experiment, STR
    n = 1, m = 31, RLS; 3 kHz: the duct, STR n = 50, m = 150, projection), each with its
    experiment's parameter file. The plant counts a tick at which u(k) has not arrived as late and
    prints the count at exit; the fraction is late ticks / live ticks (ticks with a controller).

    At 2 kHz both processes are pinned to one CPU (:func:`realtime_cpu`, :data:`REALTIME_PINNED`),
    as ``taskset -c N`` would: on this machine (a VM) waking a thread on the other CPU costs
    ≈ 28 µs against ≈ 4 µs on the same one (a pipe ping-pong between two processes: 55.7 µs
    round trip across CPUs, 7.4 µs on one), and a y(k) → u(k) round trip involves several such
    wake-ups. At 3 kHz the loop needs both CPUs.
    """
    from anc_control.experiment import config_dir, load_experiment

    experiment = REALTIME_EXPERIMENTS[rate_hz]
    str_params = {k: v for k, v in load_experiment(experiment).get('str', {}).items()
                  if k in ('n', 'm', 'estimator')}
    params_file = config_dir() / f'{experiment}.yaml'
    samples = int(round(duration_s * rate_hz))
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(private_domain_id()), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'PYTHONUNBUFFERED': '1'})
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    str_cmd = [*_executable(registry.executable('str')), '--ros-args', '--params-file', str(params_file)]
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
    detail = {}
    d = _DETAIL.search(outputs['plant'], m.end())
    if d is not None:
        detail = {'clock_overruns': int(d.group(1)), 'u_latency_p50_us': float(d.group(2)),
                  'u_latency_p99_us': float(d.group(3))}
        if d.group(4) is not None:
            detail.update(late_runs=int(d.group(4)), late_run_max=int(d.group(5)))
    str_report = [ln for ln in outputs.get('str', '').splitlines() if ln.startswith('str:')]
    return {'late_fraction': float(m.group(3)), 'ticks': int(m.group(1)),
            'late_ticks': int(m.group(2)), 'held_ticks': int(m.group(4)), **detail,
            'str_report': str_report[-1] if str_report else None}


#: per node: a live parameter that a discovery probe reads and writes back unchanged (so the
#: node's behaviour does not change); a controller not listed: ``input_timeout_s``
_PROBED = {'plant': 'actuation_timeout_s', 'identifier': 'forgetting', 'str': 'forgetting',
           'pdc': 'eta', 'dither': 'amplitude', 'recorder': 'split_every_s'}


def _probe_parameters() -> dict:
    return {node.executable: (section, _PROBED.get(section, 'input_timeout_s'))
            for section, node in registry.NODES.items()}


#: per executable of the registry: its node name and the parameter its probe reads and writes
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
        if self.executable == registry.executable('plant'):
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
    from anc_control.experiment import config_dir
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
