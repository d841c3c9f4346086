"""Physical references of the realtime cases, measured in the same bench run as the case:

* ``clock`` — the bare sample clock (:class:`anc_suite.ros.host.SampleClock`, SCHED_FIFO as the
  host's) with no work at the case's rate: its own late fraction (a tick that wakes more than
  one period after its deadline);
* ``ping`` / ``pong`` — a bare cross-process rclpy ping-pong driven at that rate: at each tick the
  driver takes the pongs that arrived (from a subscription in no executor, as the plant does),
  counts the tick late when the pong of the previous tick is not among them, and publishes the
  next ping; the echo process answers from an EventsExecutor callback (as a controller node).

``python -m anc_bench.rtref clock RATE SECONDS`` / ``ping RATE SECONDS`` print one JSON line;
``pong`` echoes until SIGINT. Topics are relative (the caller's ``__ns`` remap isolates them).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time

#: the SCHED_FIFO priority of the references' clocks (the plant's realtime_priority default)
PRIORITY = 10


def _stats_out(stats, extra: dict) -> dict:
    c = stats.counters()
    return {'late_fraction': c['late_fraction'], 'ticks': c['ticks'], 'late_ticks': c['late_ticks'],
            'tick_lateness_p50_us': c['tick_lateness_p50_us'],
            'tick_lateness_p99_us': c['tick_lateness_p99_us'],
            'tick_lateness_max_us': c['tick_lateness_max_us'], 'histograms': c['histograms'], **extra}


def bare_clock(rate_hz: float, seconds: float, priority: int = PRIORITY) -> dict:
    """The clock alone: lateness of each tick (late: more than one period)."""
    from anc_suite.ros.host import SampleClock, TickStats

    dt = 1.0 / rate_hz
    stats = TickStats(dt)
    n = int(round(rate_hz * seconds))
    clock_ref: list = []

    def tick(k: int, deadline: float) -> None:
        stats.record(k, time.monotonic() - deadline, 0.0)
        if k + 1 >= n:
            clock_ref[0].stop_event.set()

    clock = SampleClock(dt, tick, priority, name='bare-clock')
    clock_ref.append(clock)
    clock.start()
    clock._thread.join(seconds * 3 + 10.0)
    return _stats_out(stats, {'overruns': clock.overruns, 'fifo': clock.messages})


def _wait_matched(pub, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while pub.get_subscription_count() < 1:
        if time.monotonic() > end:
            raise RuntimeError('ping-pong: no echo process matched within 20 s')
        time.sleep(0.01)


def pingpong(rate_hz: float, seconds: float, priority: int = PRIORITY) -> dict:
    """The driver of the cross-process ping-pong at ``rate_hz`` (see the module docstring)."""
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from anc_msgs_py import cdr, sample_qos
    from anc_suite.ros.consumer import reader_node, take_subscription, take_waiting
    from anc_suite.ros.dds import use_package_profile
    from anc_suite.ros.host import SampleClock, TickStats, set_fifo

    use_package_profile()
    rclpy.init(args=sys.argv)
    node = Node('rtref_ping')
    try:
        qos = sample_qos()
        pub = node.create_publisher(Float64MultiArray, 'bench/ping', qos)
        reader = reader_node(node, 'pong')
        sub = take_subscription(reader, node.resolve_topic_name('bench/pong'), qos)
        _wait_matched(pub)
        time.sleep(0.5)                          # the reverse direction matches too
        dt = 1.0 / rate_hz
        stats = TickStats(dt)
        enc = cdr.FrameEncoder()
        n = int(round(rate_hz * seconds))
        state = {'last': -1, 'late': 0}
        clock_ref: list = []

        def tick(k: int, deadline: float) -> None:
            t0 = time.monotonic()
            for raw, _info in take_waiting(sub):
                j, _ = cdr.decode_scalar(raw)
                state['last'] = max(state['last'], j)
            # late: the echo of the previous tick's ping is not back at this tick
            if k and state['last'] < k - 1:
                state['late'] += 1
            stats.record(k, t0 - deadline, 0.0)
            pub.publish(enc.scalar(k, 0.5))
            if k + 1 >= n:
                clock_ref[0].stop_event.set()

        fifo = set_fifo(priority - 1) if priority > 1 else ''
        clock = SampleClock(dt, tick, priority, name='pingpong-clock')
        clock_ref.append(clock)
        clock.start()
        clock._thread.join(seconds * 3 + 10.0)
        out = _stats_out(stats, {'overruns': clock.overruns, 'fifo': [fifo, *clock.messages],
                                 'clock_late_ticks': stats.n['late_ticks']})
        ticks = max(stats.n['ticks'] - 1, 1)
        out.update(late_ticks=state['late'], late_fraction=state['late'] / ticks)
        return out
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def pong(priority: int = PRIORITY) -> int:
    """The echo process: every ping goes straight back as a pong (raw bytes), until SIGINT."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray

    from anc_msgs_py import sample_qos
    from anc_suite.ros.dds import use_package_profile
    from anc_suite.ros.host import set_fifo

    use_package_profile()
    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop: list = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    set_fifo(priority)
    node = Node('rtref_pong')
    qos = sample_qos()
    pub = node.create_publisher(Float64MultiArray, 'bench/pong', qos)
    node.create_subscription(Float64MultiArray, 'bench/ping', pub.publish, qos, raw=True)
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        while not stop:
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str]) -> int:
    what = argv[0] if argv else ''
    if what == 'pong':
        return pong()
    if what not in ('clock', 'ping') or len(argv) < 3:
        print('usage: python -m anc_bench.rtref clock|ping RATE SECONDS | pong', file=sys.stderr)
        return 2
    rate, seconds = float(argv[1]), float(argv[2])
    out = bare_clock(rate, seconds) if what == 'clock' else pingpong(rate, seconds)
    print(json.dumps(out), flush=True)
    sys.stdout.flush()
    os._exit(0)                 # no interpreter teardown racing the middleware's threads


if __name__ == '__main__':
    args = sys.argv[1:]
    sys.exit(main(args[:args.index('--ros-args')] if '--ros-args' in args else args))
