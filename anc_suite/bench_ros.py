"""ROS cases of ``anc bench``: the rclpy ping-pong baseline, the in-process node graph, and the
realtime runs across processes.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
import time

import numpy as np

from anc_suite.bench_timing import SkipCase, summarize

__all__ = ['private_domain_id', 'run_pingpong']


def private_domain_id() -> int:
    """A random ROS domain id for one bench context (1 … 101, the portable range)."""
    return random.SystemRandom().randint(1, 101)


def _ros_env() -> None:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def run_pingpong(round_trips: int, warmup: int = 200, timeout_s: float = 60.0) -> dict:
    """``rclpy-pingpong``: two nodes bounce a one-sample ``Float64MultiArray`` frame (encoded and
    decoded by :mod:`anc_msgs_py`, QoS :func:`anc_msgs_py.sample_qos`) on one
    ``rclpy.experimental.EventsExecutor`` driven by ``spin_once`` loops.

    Returns the round-trip rate and per-round-trip statistics (µs, median = ``us_per_sample``).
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
    return {'name': 'rclpy-pingpong', **summarize(per_rt),
            'round_trips': round_trips, 'round_trips_per_s': round_trips / elapsed_s,
            'executor': 'rclpy.experimental.EventsExecutor (spin_once loop)',
            'message': 'std_msgs/Float64MultiArray, one sample, anc_msgs_py encode/decode',
            'unit_note': 'us_per_sample = median µs per round trip (ping -> pong -> ping)'}


def _require_graph():
    try:
        import anc_suite.graph as graph
    except ModuleNotFoundError as exc:
        if exc.name in ('anc_suite.graph',):
            raise SkipCase('anc_suite.graph has not landed yet (issue 4)') from None
        raise
    return graph


def _placeholder(module: str) -> bool:
    """True while a node module is still the 'not implemented yet' placeholder."""
    import importlib
    mod = importlib.import_module(module)
    return hasattr(mod, 'not_implemented')


def run_graph(samples: int) -> dict:
    """``graph-isolator-str``: samples/s through plant + identifier + STR + recorder in one process."""
    _require_graph()
    raise SkipCase('anc_suite.graph landed but its bench adapter is not written yet')


def run_realtime(name: str, rate_hz: int, duration_s: float) -> dict:
    """Late fraction with ``plant_simulator`` and ``str_controller`` in separate processes."""
    for module in ('anc_suite.nodes.plant', 'anc_suite.nodes.str_controller'):
        if _placeholder(module):
            raise SkipCase(f'{module} is still a placeholder (issue 4)')
    raise SkipCase('realtime nodes landed but the bench adapter is not written yet')
