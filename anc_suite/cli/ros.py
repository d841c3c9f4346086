"""``anc run`` and ``anc param``: start a node executable; list, get and set the
parameters of a running node over the standard ``rcl_interfaces`` parameter services (so they
work against any ROS 2 node, and ``ros2 param`` works against ours).

Values given to ``anc param set`` are parsed as one YAML scalar or flow list with
``yaml.safe_load`` (no code is evaluated): ``3`` int, ``0.5`` / ``1e-4`` float, ``true`` bool,
``[1.0, 2.0]`` list, anything else text. A text-typed parameter always gets the text as typed
(``scheme C``, ``scheme yes``), and an integer given for a double parameter is sent as a double.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from anc_suite import registry

__all__ = ['register', 'EXECUTABLES', 'parse_value', 'main_run', 'main_param']

#: the executables (console scripts): the node registry's
EXECUTABLES = tuple(registry.EXECUTABLES)

_NUMBER = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')

_TYPE_NAMES = {1: 'bool', 2: 'integer', 3: 'double', 4: 'string', 5: 'byte[]', 6: 'bool[]',
               7: 'integer[]', 8: 'double[]', 9: 'string[]'}


def register(subparsers) -> None:
    """Add ``run`` and ``param`` to the ``anc`` dispatcher."""
    run = subparsers.add_parser('run', help='run a node executable: anc run <executable> [--ros-args …]',
                                description='Run one of the anc_suite executables '
                                f'({", ".join(EXECUTABLES)}); everything after the name is passed '
                                'to it unchanged (e.g. --ros-args --params-file config/isolator.yaml).')
    run.add_argument('executable', help='executable name')
    run.set_defaults(func=main_run)

    param = subparsers.add_parser('param', help='list/get/set/describe/dump/load parameters of a '
                                  'running node',
                                  description='Parameters of a running node over the standard '
                                  'rcl_interfaces services.')
    psub = param.add_subparsers(dest='verb', metavar='VERB')
    psub.required = True
    p_list = psub.add_parser('list', help='list the parameters of <node> with values and descriptions')
    p_list.add_argument('node')
    p_get = psub.add_parser('get', help='print one parameter')
    p_get.add_argument('node')
    p_get.add_argument('name')
    p_set = psub.add_parser('set', help='set one parameter (value parsed as a YAML scalar)')
    p_set.add_argument('node')
    p_set.add_argument('name')
    p_set.add_argument('value')
    p_desc = psub.add_parser('describe', help='print the type, description and constraints of '
                             'parameters (as ros2 param describe)')
    p_desc.add_argument('node')
    p_desc.add_argument('names', nargs='+', metavar='name')
    p_dump = psub.add_parser('dump', help="print the node's parameters as a --params-file YAML "
                             '(as ros2 param dump)')
    p_dump.add_argument('node')
    p_dump.add_argument('--output', metavar='FILE', help='write the YAML to FILE instead of stdout')
    p_load = psub.add_parser('load', help='set the parameters of a --params-file YAML on a running '
                             'node (as ros2 param load)')
    p_load.add_argument('node')
    p_load.add_argument('parameter_file')
    for p in (p_list, p_get, p_set, p_desc, p_dump, p_load):
        p.add_argument('--timeout', type=float, default=10.0,
                       help='seconds to wait for the node and for each reply (default 10)')
        p.set_defaults(func=main_param)


# --------------------------------------------------------------------------------------------
# anc run
def _find(executable: str) -> str | None:
    here = Path(sys.executable).parent / executable
    if here.is_file() and os.access(here, os.X_OK):
        return str(here)
    for prefix in [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]:
        if prefix:
            cand = Path(prefix) / 'lib' / 'anc_suite' / executable
            if cand.is_file() and os.access(cand, os.X_OK):
                return str(cand)
    return shutil.which(executable)


def main_run(args) -> int:
    from anc_suite.cli import CliError

    exe = args.executable
    if exe not in EXECUTABLES:
        raise CliError(f'unknown executable {exe!r}; choose one of: {", ".join(EXECUTABLES)}')
    path = _find(exe)
    if path is None:
        raise CliError(f'executable {exe!r} is not installed (pip install -e . or colcon build)')
    rest = list(getattr(args, 'rest', []))
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(path, [path, *rest])
    return 0  # pragma: no cover - execv does not return


# --------------------------------------------------------------------------------------------
# values
def parse_value(text: str):
    """Parse a command-line value as one YAML scalar or flat list, never evaluating it.

    Returns bool, int, float, str or a homogeneous list of them; ValueError for mappings,
    nested or mixed lists, and null.
    """
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if value is None:
        raise ValueError(f'{text!r}: a parameter value cannot be null')
    if isinstance(value, dict):
        raise ValueError(f'{text!r}: a mapping is not a parameter value')
    if isinstance(value, list):
        if not value:
            raise ValueError(f'{text!r}: the type of an empty list is unknown')
        kinds = {type(v) for v in value}
        value = [float(v) if isinstance(v, str) and _NUMBER.fullmatch(v.strip()) else v
                 for v in value]
        kinds = {type(v) for v in value}
        if kinds == {int, float}:
            return [float(v) for v in value]
        if len(kinds) != 1 or kinds.pop() not in (bool, int, float, str):
            raise ValueError(f'{text!r}: lists must be flat and of one type (bool, int, float, str)')
        return value
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        return float(value)        # YAML 1.1 reads 1e-4 as text; a user means the number
    if isinstance(value, (bool, int, float, str)):
        return value
    return text   # dates, timestamps, …: keep the text as typed


def _coerce(text: str, value, ptype: int):
    """Adapt the parsed value to the node's declared type where that is lossless."""
    if ptype == 4:           # string: exactly the text the user typed
        return text
    if ptype == 3 and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if ptype == 8 and isinstance(value, list) and all(isinstance(v, (int, float)) and
                                                      not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    if ptype == 9 and isinstance(value, list):
        return [str(v) for v in value]
    return value


def _show(value) -> str:
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)) or type(value).__name__ == 'array':
        return '[' + ', '.join(_show(v) for v in value) + ']'
    return str(value)


# --------------------------------------------------------------------------------------------
# anc param
def _qualify(node: str) -> str:
    return node if node.startswith('/') else '/' + node


def discovery_settings(environ=os.environ) -> str:
    """The discovery settings of this process as a user reads them: range and static peers."""
    rng = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip()
    text = f'ROS_AUTOMATIC_DISCOVERY_RANGE={rng}' if rng else 'the default discovery range (SUBNET)'
    peers = environ.get('ROS_STATIC_PEERS', '').strip()
    return text + (f', ROS_STATIC_PEERS={peers}' if peers else '')


def _not_found(target: str, timeout: float, ctx, node) -> str:
    """The message for a node whose parameter services did not appear: where it was searched
    and which nodes were seen there (those of the same base name first)."""
    seen = sorted({f'{ns.rstrip("/")}/{name}' for name, ns in node.get_node_names_and_namespaces()}
                  - {node.get_fully_qualified_name()})
    base = target.rsplit('/', 1)[-1]
    alike = [n for n in seen if n.rsplit('/', 1)[-1] == base]
    lines = [f'anc: node {target} not found (no parameter services within {timeout:g} s) in '
             f'ROS_DOMAIN_ID={ctx.get_domain_id()}, {discovery_settings()}']
    if alike:
        lines.append(f'  a node of that name runs as: {", ".join(alike)}')
    if seen:
        shown = ', '.join(seen[:20]) + (f', … ({len(seen)} in all)' if len(seen) > 20 else '')
        lines.append(f'  nodes seen: {shown}')
    else:
        lines.append('  no other node seen: is it running, with the same ROS_DOMAIN_ID and '
                     'discovery range?')
    return '\n'.join(lines)


class _ParamCall:
    """Blocking calls of one parameter client, each bounded by ``timeout`` s."""

    def __init__(self, client, executor, target: str, timeout: float):
        self.client, self.executor, self.target, self.timeout = client, executor, target, timeout

    def __call__(self, future, what: str):
        """The result of ``future``, or None (after saying so on stderr) when it timed out."""
        end = time.monotonic() + self.timeout
        while not future.done():
            if time.monotonic() > end:
                print(f'anc: node {self.target} did not answer {what} within {self.timeout:g} s',
                      file=sys.stderr)
                return None
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def wait_ready(self) -> bool:
        end = time.monotonic() + self.timeout
        while not self.client.services_are_ready():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True


def _param_list(call: _ParamCall) -> int:
    from rcl_interfaces.msg import ParameterValue
    from rclpy.parameter import parameter_value_to_python

    client = call.client
    res = call(client.list_parameters([], 0), 'list_parameters')
    if res is None:
        return 1
    names = sorted(res.result.names)
    vals = call(client.get_parameters(names), 'get_parameters')
    descs = call(client.describe_parameters(names), 'describe_parameters')
    if vals is None or descs is None:
        return 1
    values = list(vals.values)
    if len(values) != len(names):     # one unset parameter empties the whole reply
        values = []
        for name in names:
            one = call(client.get_parameters([name]), 'get_parameters')
            values.append(one.values[0] if one is not None and one.values else ParameterValue())
    for name, v, d in zip(names, values, descs.descriptors, strict=True):
        flags = ' (read-only)' if d.read_only else ''
        ptype = _TYPE_NAMES.get(v.type, 'unset')
        text = _show(parameter_value_to_python(v)) if v.type else '(unset)'
        print(f'{name} [{ptype}]{flags} = {text}')
        if d.description:
            print(f'    {d.description}')
    return 0


def _param_get_set(call: _ParamCall, args) -> int:
    from rclpy.parameter import Parameter, parameter_value_to_python

    client, target = call.client, call.target
    descs = call(client.describe_parameters([args.name]), 'describe_parameters')
    if descs is None:
        return 1
    cur = call(client.get_parameters([args.name]), 'get_parameters')
    if cur is None:
        return 1
    ptype = cur.values[0].type if cur.values else 0
    known = bool(descs.descriptors) and (ptype != 0 or descs.descriptors[0].type != 0)
    if not known:
        print(f'anc: node {target} has no parameter {args.name!r}', file=sys.stderr)
        return 1
    if args.verb == 'get':
        value = parameter_value_to_python(cur.values[0]) if ptype else None
        print(f'{args.name} = {_show(value) if value is not None else "(unset)"}')
        return 0
    try:
        value = parse_value(args.value)
    except ValueError as exc:
        print(f'anc: {exc}', file=sys.stderr)
        return 2
    declared = ptype or descs.descriptors[0].type
    value = _coerce(args.value, value, declared)
    res = call(client.set_parameters([Parameter(args.name, value=value)]), 'set_parameters')
    if res is None:
        return 1
    result = res.results[0]
    if not result.successful:
        reason = result.reason or 'no reason given'
        sent = Parameter(args.name, value=value).type_.name.lower()
        hint = ''
        if 'Wrong parameter type' in reason:
            hint = f' ({args.name} is {_TYPE_NAMES.get(declared, "?")}, got {sent})'
        print(f'anc: {target} refused {args.name}={args.value}: {reason}{hint}', file=sys.stderr)
        return 1
    print(f'set {target} {args.name} = {_show(value)}')
    return 0


def _param_describe(call: _ParamCall, args) -> int:
    """``ros2 param describe``: name, type, description, constraints, for each name."""
    found = []
    for name in args.names:        # one unknown name empties the whole reply: one at a time
        res = call(call.client.describe_parameters([name]), 'describe_parameters')
        if res is None:
            return 1
        found.append(res.descriptors[0] if res.descriptors else None)
    status = 0
    for name, d in zip(args.names, found, strict=True):
        if d is None or d.type == 0:
            print(f'anc: node {call.target} has no parameter {name!r}', file=sys.stderr)
            status = 1
            continue
        print(f'Parameter name: {name}')
        print(f'  Type: {_TYPE_NAMES.get(d.type, "unset")}')
        if d.description:
            print(f'  Description: {d.description}')
        lines = []
        if d.read_only:
            lines.append('    Read only: true')
        for r in d.floating_point_range or d.integer_range:
            lines += [f'    Min value: {r.from_value}', f'    Max value: {r.to_value}']
            if r.step:
                lines.append(f'    Step: {r.step}')
        if d.additional_constraints:
            lines.append(f'    {d.additional_constraints}')
        if lines:
            print('  Constraints:')
            print('\n'.join(lines))
    return status


def _values(call: _ParamCall) -> dict | None:
    """``{name: value}`` of every parameter that has a value (None: the node did not answer)."""
    from rclpy.parameter import parameter_value_to_python

    res = call(call.client.list_parameters([], 0), 'list_parameters')
    if res is None:
        return None
    names = sorted(res.result.names)
    out = {}
    for name in names:
        one = call(call.client.get_parameters([name]), 'get_parameters')
        if one is None:
            return None
        if one.values and one.values[0].type:
            v: Any = parameter_value_to_python(one.values[0])
            out[name] = list(v) if isinstance(v, (list, tuple)) or type(v).__name__ == 'array' else v
    return out


def _param_dump(call: _ParamCall, args) -> int:
    """``ros2 param dump``: ``<node>: {ros__parameters: {...}}``, which ``--params-file`` and
    ``anc param load`` read back."""
    import yaml

    values = _values(call)
    if values is None:
        return 1
    text = yaml.safe_dump({call.target: {'ros__parameters': values}}, sort_keys=False,
                          default_flow_style=False)
    if args.output:
        try:
            Path(args.output).write_text(text, encoding='utf-8')
        except OSError as exc:
            print(f'anc: cannot write {args.output}: {exc.strerror or exc}', file=sys.stderr)
            return 1
        print(f'wrote {len(values)} parameters of {call.target} to {args.output}')
    else:
        sys.stdout.write(text)
    return 0


def _param_load(call: _ParamCall, args) -> int:
    """``ros2 param load``: set the parameters of the file's sections that name this node
    (``/**``, ``/**/<name>``, the full name, …) one by one: ``Set parameter <name> successful``
    or ``… failed: <reason>``; read-only parameters that already have the file's value are
    left alone. Exit 1 when one failed or nothing in the file is for this node."""
    from rclpy.parameter import Parameter

    from anc_suite.ros.args import ArgsError, _load, section_matches

    try:
        sections = _load(args.parameter_file)
    except ArgsError as exc:
        print(f'anc: {exc}', file=sys.stderr)
        return 1
    wanted: dict = {}
    for key, body in sections.items():
        if section_matches(key, call.target):
            wanted.update(body)
    if not wanted:
        print(f'anc: {args.parameter_file} has no section for {call.target} (keys: '
              f'{", ".join(sections) or "none"})', file=sys.stderr)
        return 1
    current = _values(call)
    if current is None:
        return 1
    status = 0
    for name, value in wanted.items():
        res = call(call.client.describe_parameters([name]), 'describe_parameters')
        if res is None:
            return 1
        d = res.descriptors[0] if res.descriptors else None
        if d is not None and d.read_only and name in current and current[name] == value:
            continue
        if d is None or d.type == 0:
            print(f'Set parameter {name} failed: node {call.target} has no parameter {name!r}')
            status = 1
            continue
        value = _coerce(str(value), value, d.type)
        res = call(call.client.set_parameters([Parameter(name, value=value)]), 'set_parameters')
        if res is None:
            return 1
        r = res.results[0]
        if r.successful:
            print(f'Set parameter {name} successful')
        else:
            print(f'Set parameter {name} failed: {r.reason or "no reason given"}')
            status = 1
    return status


def main_param(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    target = _qualify(args.node)
    timeout = float(args.timeout)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=['anc_param', '--ros-args', '--disable-rosout-logs'])
    node = executor = None
    try:
        node = rclpy.create_node(f'anc_param_{os.getpid()}', context=ctx,
                                 start_parameter_services=False)
        # a one-shot client: the plain executor (the EventsExecutor was seen to segfault, exit
        # status -11, in the teardown of this short-lived process now and then)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        call = _ParamCall(AsyncParameterClient(node, target), executor, target, timeout)
        if not call.wait_ready():
            print(_not_found(target, timeout, ctx, node), file=sys.stderr)
            return 1
        if args.verb == 'list':
            return _param_list(call)
        verbs = {'describe': _param_describe, 'dump': _param_dump, 'load': _param_load}
        return verbs.get(args.verb, _param_get_set)(call, args)
    finally:
        if executor is not None and node is not None:
            executor.remove_node(node)
        if node is not None:
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown(context=ctx)
