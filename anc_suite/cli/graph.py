"""``anc topic list | echo | hz`` and ``anc node list``: what ``ros2 topic`` and ``ros2 node``
give, for a machine without the ``ros2`` command (the PyPI wheels have none). Same spellings,
same output forms (``echo`` prints each message as YAML followed by ``---``; ``hz`` prints
``average rate`` with min, max, std dev and window), exit status 0, 1 when a topic or node is not
there (with where it looked), 130 on Ctrl-C. There is no daemon: each command discovers the
graph for ``--spin-time`` seconds first.
"""
from __future__ import annotations

import math
import os
import sys
import time

__all__ = ['register']


def register(subparsers) -> None:
    """Add ``topic`` and ``node`` to the ``anc`` dispatcher."""
    topic = subparsers.add_parser('topic', help='list, echo and measure the rate of topics',
                                  description='Topics of the running graph (as ros2 topic).')
    tsub = topic.add_subparsers(dest='verb', metavar='VERB')
    tsub.required = True
    t_list = tsub.add_parser('list', help='print the topics (one per line)')
    t_list.add_argument('-t', '--show-types', action='store_true', help='also print the types')
    t_echo = tsub.add_parser('echo', help="print a topic's messages as YAML")
    t_echo.add_argument('topic_name')
    t_echo.add_argument('--once', action='store_true', help='print one message and exit')
    t_echo.add_argument('--times', type=int, default=0, metavar='N',
                        help='print N messages and exit (0: until Ctrl-C)')
    t_echo.add_argument('--timeout', type=float, default=0.0, metavar='S',
                        help='exit 1 if no message arrived within S seconds (0: wait)')
    t_hz = tsub.add_parser('hz', help="print a topic's message rate")
    t_hz.add_argument('topic_name')
    t_hz.add_argument('-w', '--window', type=int, default=10000, metavar='N',
                      help='messages the statistics are over (default 10000)')
    t_hz.add_argument('--duration', type=float, default=0.0, metavar='S',
                      help='measure for S seconds, print once and exit (0: every second until '
                           'Ctrl-C)')
    node = subparsers.add_parser('node', help='list the running nodes',
                                 description='Nodes of the running graph (as ros2 node).')
    nsub = node.add_subparsers(dest='verb', metavar='VERB')
    nsub.required = True
    nsub.add_parser('list', help='print the nodes (fully qualified names, one per line)')
    for p in (t_list, t_echo, t_hz, *nsub.choices.values()):
        p.add_argument('--spin-time', type=float, default=2.0, metavar='S',
                       help='seconds to discover the graph first (default 2)')
    for p in (t_list, t_echo, t_hz):
        p.set_defaults(func=main_topic)
    for p in nsub.choices.values():
        p.set_defaults(func=main_node)


class _Graph:
    """A short-lived node of its own context, to look at the graph and subscribe."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=['anc', '--ros-args', '--disable-rosout-logs'])
        self.node = rclpy.create_node(f'anc_cli_{os.getpid()}', context=self.ctx,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin(self, seconds: float, until=None) -> None:
        end = time.monotonic() + max(0.0, seconds)
        while time.monotonic() < end:
            if until is not None and until():
                return
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def topics(self) -> list[tuple[str, list[str]]]:
        me = self.node.get_fully_qualified_name()
        return sorted((name, types) for name, types in self.node.get_topic_names_and_types()
                      if not name.startswith(me))

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self.rclpy.try_shutdown(context=self.ctx)


def _where() -> str:
    from anc_suite.cli.ros import discovery_settings

    return f'ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}, {discovery_settings()}'


def _resolve(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def main_node(args) -> int:
    g = _Graph()
    try:
        g.spin(args.spin_time)
        me = g.node.get_fully_qualified_name()
        names = sorted({f'{ns.rstrip("/")}/{n}' for n, ns in g.node.get_node_names_and_namespaces()}
                       - {me})
        for n in names:
            print(n)
        return 0
    finally:
        g.close()


def _yaml_float(v: float) -> str:
    if math.isfinite(v):
        return repr(v)
    return '.nan' if v != v else ('.inf' if v > 0 else '-.inf')


def _yaml_of(dims, offset, values) -> str:
    """A Float64MultiArray as ``ros2 topic echo`` prints it."""
    lines = ['layout:', '  dim:']
    if not dims:
        lines[-1] = '  dim: []'
    for label, size, stride in dims:
        lines += [f"  - label: {label}", f'    size: {size}', f'    stride: {stride}']
    lines.append(f'  data_offset: {offset}')
    if len(values):
        lines.append('data:')
        lines += [f'- {_yaml_float(float(v))}' for v in values]
    else:
        lines.append('data: []')
    return '\n'.join(lines) + '\n---'


def _wait_topic(g: _Graph, name: str, spin_time: float):
    """The topic's types once it is on the graph (None after ``spin_time``)."""
    found: list = []

    def seen():
        found[:] = [t for n, t in g.topics() if n == name]
        return bool(found)
    g.spin(spin_time, until=seen)
    return found[0] if found else None


def main_topic(args) -> int:
    from std_msgs.msg import Float64MultiArray

    from anc_msgs_py import MSG_TYPE, cdr, sample_qos

    g = _Graph()
    try:
        if args.verb == 'list':
            g.spin(args.spin_time)
            for name, types in g.topics():
                print(f'{name} [{", ".join(types)}]' if args.show_types else name)
            return 0
        name = _resolve(args.topic_name)
        types = _wait_topic(g, name, args.spin_time)
        if types is None:
            print(f'anc: topic {name} not found (no publisher within {args.spin_time:g} s) in '
                  f'{_where()}', file=sys.stderr)
            return 1
        if MSG_TYPE not in types:
            print(f'anc: topic {name} is {", ".join(types)}; anc topic reads {MSG_TYPE} only',
                  file=sys.stderr)
            return 1
        got: list = []
        g.node.create_subscription(Float64MultiArray, name,
                                   lambda raw: got.append((time.monotonic(), raw)), sample_qos(),
                                   raw=True)
        if args.verb == 'echo':
            want = 1 if args.once else int(args.times)
            shown = 0
            t0 = time.monotonic()
            while want == 0 or shown < want:
                g.spin(0.1)
                while got and (want == 0 or shown < want):
                    _t, raw = got.pop(0)
                    try:
                        dims, offset, values = cdr.deserialize(raw)
                    except ValueError as exc:
                        print(f'# malformed message: {exc}\n---')
                        continue
                    print(_yaml_of(dims, offset, values), flush=True)
                    shown += 1
                if args.timeout and not shown and time.monotonic() - t0 > args.timeout:
                    print(f'anc: no message on {name} within {args.timeout:g} s', file=sys.stderr)
                    return 1
            return 0
        return _hz(g, got, name, args)
    finally:
        g.close()


def _hz(g: _Graph, got: list, name: str, args) -> int:
    """``ros2 topic hz``: the rate over the last ``window`` messages, every second (or once
    after ``duration``)."""
    import numpy as np

    from anc_msgs_py import cdr

    stamps: list[float] = []
    samples = 0
    t0 = time.monotonic()
    next_print = t0 + (args.duration if args.duration > 0 else 1.0)
    while True:
        g.spin(0.05)
        for t, raw in got:
            stamps.append(t)
            frame = cdr.sample_frame(raw)
            samples += frame[2] if frame is not None else 1
        got.clear()
        del stamps[:-max(2, int(args.window))]
        now = time.monotonic()
        if now < next_print:
            continue
        if len(stamps) < 2:
            print(f'no new messages on {name}' if args.duration <= 0 else
                  f'anc: fewer than 2 messages on {name} in {args.duration:g} s', flush=True,
                  file=sys.stdout if args.duration <= 0 else sys.stderr)
            if args.duration > 0:
                return 1
        else:
            d = np.diff(stamps)
            rate = 1.0 / float(np.mean(d))
            print(f'average rate: {rate:.3f}\n\tmin: {d.min():.6f}s max: {d.max():.6f}s std dev: '
                  f'{d.std():.5f}s window: {len(stamps)}'
                  + (f'\n\tsamples/s: {samples / (now - t0):.1f}' if samples != len(stamps) else ''),
                  flush=True)
        if args.duration > 0:
            return 0
        next_print = now + 1.0
