"""``main()`` of every executable: rclpy set-up, the spin loop, signals, and a clean stop."""
from __future__ import annotations

import signal
import sys
import time
from typing import Callable

import rclpy
from rclpy.node import Node

from anc_control.blas import single_blas_thread
from anc_suite.ros.diagnostics import attach_diagnostics
from anc_suite.ros.publish import flush_publishers


def set_realtime_priority(node: Node, priority: int) -> bool:
    """Linux: SCHED_FIFO ``priority`` for every thread of this process (the middleware's
    receive threads too; threads started later inherit it from their creator). Best effort:
    logs and returns False when not permitted."""
    import os

    if priority <= 0 or not hasattr(os, 'sched_setscheduler'):
        return False
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    param = os.sched_param(int(priority))
    done = 0
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            done += 1
        except (PermissionError, ProcessLookupError, OSError):
            pass
    if done == 0:
        node.get_logger().info(f'realtime_priority {priority}: not permitted (no CAP_SYS_NICE); '
                               'normal scheduling')
        return False
    node.get_logger().info(f'realtime_priority: SCHED_FIFO {priority} for {done} threads')
    return True


#: seconds a stopped executable waits for its readers to acknowledge what it published
STOP_FLUSH_S = 3.0


def _flush_on_stop(node: Node) -> None:
    """The frames still held go out and the readers acknowledge what was published (bounded),
    for the node and a realtime host's composed nodes."""
    flush_frames = getattr(node, 'flush_frames', None)
    if flush_frames is not None:
        flush_frames()
    flush_publishers(node, STOP_FLUSH_S)
    for extra in getattr(node, 'host_nodes', ()):
        flush_publishers(extra, 1.0)


def _make_node(factory: Callable[[], Node], name: str) -> Node | None:
    """The node, or None after one line on stderr (a configuration error, or a node the
    middleware cannot create, e.g. DDS security asked of a Fast DDS without it)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    try:
        return factory()
    except (ValueError, TypeError) as exc:
        print(f'{name}: {exc}', file=sys.stderr)
    except _rclpy.RCLError as exc:
        print(f'{name}: cannot create the node: {" ".join(str(exc).split())}', file=sys.stderr)
    return None


def run_node(factory: Callable[[], Node], argv=None, *, name: str = 'node') -> int:
    """``main()`` of every executable: init with ``argv`` (``--ros-args`` …), build the node,
    spin an EventsExecutor with ``spin_once`` until shutdown / SIGINT / the node's ``finished``.

    Returns the exit status (0 clean, 1 for a configuration error).
    """
    from anc_suite.ros.dds import use_package_profile

    use_package_profile()   # before rclpy.init: no Fast DDS shared-memory transport
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    args = sys.argv if argv is None else list(argv)
    # SIGINT/SIGTERM end the loop between callbacks (rclpy's own handler would shut the context
    # down under a running callback); an external shutdown still ends it too.
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node, executor, status = None, None, 0
    blas = single_blas_thread()     # per-sample BLAS work is fastest on one thread
    blas.__enter__()
    try:
        node = _make_node(factory, name)
        if node is None:
            return 1
        attach_diagnostics(node)    # /diagnostics: one status per node of this process
        executor = EventsExecutor()
        for each in (node, *getattr(node, 'host_nodes', ())):   # + a realtime host's nodes
            executor.add_node(each)
        prio = getattr(node, 'realtime_priority', None)
        if prio is not None:
            set_realtime_priority(node, int(prio()))
        grace_until = None
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
            if getattr(node, 'finished', False):
                if grace_until is None:
                    flush = getattr(node, 'flush', None)
                    if flush is not None:
                        flush(5.0)       # every subscriber has the last samples (bounded)
                    grace_until = time.monotonic() + float(getattr(node, 'exit_grace_s', 0.2))
                elif time.monotonic() > grace_until:
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and stop and rclpy.ok():
            # Ctrl-C / SIGTERM: the frames still held go out, and what was published reaches
            # its readers (a recorder in another process may lag by a few hundred samples)
            # before the writers go away (bounded)
            _flush_on_stop(node)
        if node is not None:
            status = int(getattr(node, 'exit_status', 0) or 0)   # e.g. the audio server died
            report = getattr(node, 'exit_report', None)
            if report is not None:
                try:
                    print(report(), flush=True)
                except Exception as exc:  # the report must not mask the exit
                    print(f'{name}: exit report failed: {exc}', file=sys.stderr)
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        blas.__exit__(None, None, None)
    return status
