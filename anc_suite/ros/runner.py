"""``main()`` of every executable: rclpy set-up, the spin loop, signals, and a clean stop."""
from __future__ import annotations

import signal
import sys
import time
from typing import Any, Callable

import rclpy
from rclpy.node import Node

from anc_control.blas import single_blas_thread
from anc_suite.ros.args import node_problems, preflight, strict_enabled
from anc_suite.ros.diagnostics import attach_diagnostics
from anc_suite.ros.publish import flush_publishers


def _without_program(args: list[str]) -> list[str]:
    """``args`` without the program name rclpy expects first (when there is one)."""
    return list(args[1:]) if args and args[0] != '--ros-args' else list(args)


def known_sections() -> tuple[str, ...]:
    """The node names of the registry: a parameters file's sections for the other nodes."""
    from anc_suite import registry

    return tuple(registry.NODES)


def init_or_say(name: str, args: list[str], **kwargs) -> bool:
    """``rclpy.init(args=args)``; an argument rcl refuses (a malformed parameters file, an
    unknown ROS argument) gets one line on stderr and False instead of a traceback."""
    try:
        rclpy.init(args=args, **kwargs)
    except Exception as exc:       # rcl's RCLError / UnknownROSArgsError: their first line
        text = str(exc).strip().split('\n')[0] or type(exc).__name__
        if type(exc).__name__ == 'UnknownROSArgsError':
            text = f'unknown ROS argument(s): {text}'
        print(f'{name}: {text}', file=sys.stderr)
        return False
    return True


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


class PlantModeProbe:
    """A controller's SCHED_FIFO waits for the plant: a lockstep plant paces the loop itself
    and a controller at real-time priority would only take the CPU from everything else (as
    root, every thread of the process). The plant of the node's namespace (``plant``) is asked
    for its ``mode`` (once its parameter services are up, checked every ``PERIOD_S``); realtime
    → the priority is set, lockstep → normal scheduling, logged either way."""

    PERIOD_S = 1.0

    def __init__(self, node: Node, priority: int):
        from rclpy.parameter_client import AsyncParameterClient

        self.node, self.priority = node, priority
        self.client = AsyncParameterClient(node, 'plant')
        self.future: Any = None
        self.next_check = 0.0

    def poll(self) -> bool:
        """True once decided (the probe can go)."""
        now = time.monotonic()
        if self.future is None:
            if now < self.next_check:
                return False
            self.next_check = now + self.PERIOD_S
            if not self.client.services_are_ready():
                return False
            self.future = self.client.get_parameters(['mode'])
            return False
        if not self.future.done():
            return False
        res = self.future.result()
        mode = res.values[0].string_value if res is not None and res.values else ''
        if mode == 'realtime':
            set_realtime_priority(self.node, self.priority)
        else:
            self.node.get_logger().info(f'realtime_priority {self.priority}: the plant runs in '
                                        f'{mode or "an unknown"} mode: normal scheduling')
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


def _spin(node: Node, executor, stop: list, probe) -> None:
    """Spin until shutdown, a signal (``stop``) or the node's ``finished``; a finished node's
    last samples are flushed to its subscribers (bounded) and it has ``exit_grace_s`` more."""
    grace_until = None
    while rclpy.ok() and not stop:
        executor.spin_once(timeout_sec=0.1)
        if probe is not None and probe.poll():
            probe = None
        if getattr(node, 'finished', False):
            if grace_until is None:
                flush = getattr(node, 'flush', None)
                if flush is not None and flush(5.0) is False:   # every subscriber has
                    # the last samples (bounded): say so when one had not acknowledged
                    node.get_logger().warning('a subscriber had not acknowledged every '
                                              'sample within 5 s of the end: it (a '
                                              'recorder) may lack the last samples')
                grace_until = time.monotonic() + float(getattr(node, 'exit_grace_s', 0.2))
            elif time.monotonic() > grace_until:
                break


def _report_and_close(node: Node, name: str) -> int:
    """The node's exit report (once) and close; its exit status (e.g. the audio server died)."""
    status = int(getattr(node, 'exit_status', 0) or 0)
    report = getattr(node, 'exit_report', None)
    if report is not None and not getattr(node, 'exit_reported', False):
        try:
            print(report(), flush=True)
        except Exception as exc:  # the report must not mask the exit
            print(f'{name}: exit report failed: {exc}', file=sys.stderr)
    close = getattr(node, 'close', None)
    if close is not None:
        close()
    return status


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
    done, ros_args = preflight(name, _without_program(args))
    if done is not None:
        return done
    # SIGINT/SIGTERM end the loop between callbacks (rclpy's own handler would shut the context
    # down under a running callback); an external shutdown still ends it too.
    from rclpy.signals import SignalHandlerOptions

    if not init_or_say(name, args, signal_handler_options=SignalHandlerOptions.NO):
        return 1
    from anc_suite.ros.params import SampleNode

    # the strict checks below name what rclpy would ignore (one line each, exit 1); lenient
    # (strict:=false), the nodes warn about it as they do in-process
    SampleNode.WARN_UNUSED = ros_args is None or not strict_enabled(ros_args, '/')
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
        problems = [] if ros_args is None else node_problems(
            ros_args, (node, *getattr(node, 'host_nodes', ())), known_sections())
        if problems:
            for line in problems:
                print(f'{name}: {line}', file=sys.stderr)
            node.exit_reported = True  # type: ignore[attr-defined]  # it never ran: no report
            return 1
        node.console_script = True  # type: ignore[attr-defined]  # the report: once, at exit
        attach_diagnostics(node)    # /diagnostics: one status per node of this process
        executor = EventsExecutor()
        for each in (node, *getattr(node, 'host_nodes', ())):   # + a realtime host's nodes
            executor.add_node(each)
        prio = getattr(node, 'realtime_priority', None)
        probe = None
        if prio is not None and int(prio()) > 0:
            if hasattr(node, 'mode'):       # the plant knows its own mode
                set_realtime_priority(node, int(prio()))
            else:                           # a controller: only beside a realtime plant
                probe = PlantModeProbe(node, int(prio()))
        _spin(node, executor, stop, probe)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and stop and rclpy.ok():
            # Ctrl-C / SIGTERM: the frames still held go out, and what was published reaches
            # its readers (a recorder in another process may lag by a few hundred samples)
            # before the writers go away (bounded)
            _flush_on_stop(node)
        if node is not None:
            status = _report_and_close(node, name)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        blas.__exit__(None, None, None)
    return status
