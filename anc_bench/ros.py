"""ROS cases of ``anc bench``: the rclpy ping-pong baseline and the in-process node graph, and what
the other ROS cases share (a private domain, the executables, stopping a process). The realtime
runs across processes are :mod:`anc_bench.realtime`, the realtime host's
:mod:`anc_bench.host_cases`, discovery and first-sample times :mod:`anc_bench.discovery`.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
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


def _case_env() -> dict:
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(private_domain_id()),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'})
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    return env
