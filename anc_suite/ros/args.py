"""What an executable's command line asks for, checked before and after the node is built.

rclpy reads ``--ros-args`` itself, leniently: a parameter the node does not have is ignored, a
section of a parameters file that names no node is skipped silently, a missing file ends in a
traceback. The console scripts read the same arguments here first (:func:`parse_ros_args`) so
that every mistake gets one line naming it and the nearest valid name (:func:`strict_problems`),
and ``--help`` prints what the executable does and takes (:func:`help_text`) without starting
anything. ``-p strict:=false`` (or ``strict: false`` in the node's section) keeps rclpy's
lenient behaviour.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ['RosArgs', 'ArgsError', 'parse_ros_args', 'section_matches', 'strict_problems',
           'help_text', 'STRICT']

#: the reserved parameter name that switches the strict checks off (``-p strict:=false``)
STRICT = 'strict'


class ArgsError(ValueError):
    """A command-line or parameters-file mistake: one line for the user."""


@dataclass
class RosArgs:
    """The parts of ``--ros-args`` the checks need."""

    params_files: list[str] = field(default_factory=list)
    #: ``-p name:=value`` (and ``-p node:name:=value``): (node or '', name, value text)
    params: list[tuple[str, str, str]] = field(default_factory=list)
    #: the loaded files: path -> {section key: {name: value}}
    sections: dict[str, dict[str, dict]] = field(default_factory=dict)
    help: bool = False
    ros_help: bool = False


def _split(argv: list[str]) -> tuple[list[str], list[list[str]]]:
    """(the arguments before any ``--ros-args``, the groups of ROS arguments)."""
    plain: list[str] = []
    groups: list[list[str]] = []
    cur: list[str] | None = None
    for a in argv:
        if a == '--ros-args':
            cur = []
            groups.append(cur)
        elif a == '--' and cur is not None:
            cur = None
        elif cur is not None:
            cur.append(a)
        else:
            plain.append(a)
    return plain, groups


def _load(path: str) -> dict[str, dict]:
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ArgsError(f'parameters file {path} not found' if not p.exists()
                        else f'parameters file {path} is not a file')
    try:
        data = yaml.safe_load(p.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        where = getattr(exc, 'problem_mark', None)
        line = f' (line {where.line + 1})' if where is not None else ''
        raise ArgsError(f'parameters file {path} is not valid YAML{line}') from None
    except OSError as exc:
        raise ArgsError(f'parameters file {path}: {exc.strerror}') from None
    if not isinstance(data, dict):
        raise ArgsError(f'parameters file {path}: expected sections of the form '
                        "'<node>: {ros__parameters: {...}}'")
    out: dict[str, dict] = {}
    for key, body in data.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ArgsError(f"parameters file {path}: section {key!r} has no 'ros__parameters:' "
                            'mapping')
        out[str(key)] = dict(body['ros__parameters'])
    return out


def parse_ros_args(argv: list[str]) -> RosArgs:
    """Read ``argv`` (without the program name): ``--help`` before ``--ros-args``, and in it
    ``--params-file`` (each loaded and checked: ArgsError), ``-p`` and ``--help``."""
    plain, groups = _split(list(argv))
    out = RosArgs(help=any(a in ('-h', '--help') for a in plain))
    for g in groups:
        i = 0
        while i < len(g):
            a = g[i]
            if a in ('-h', '--help'):
                out.ros_help = True
            elif a == '--params-file':
                if i + 1 >= len(g):
                    raise ArgsError('--params-file needs a file name')
                i += 1
                out.params_files.append(g[i])
            elif a in ('-p', '--param'):
                if i + 1 >= len(g):
                    raise ArgsError(f'{a} needs name:=value')
                i += 1
                text = g[i]
                if ':=' not in text:
                    raise ArgsError(f'{a} {text}: expected name:=value')
                name, value = text.split(':=', 1)
                node = ''
                if ':' in name:
                    node, name = name.rsplit(':', 1)
                out.params.append((node, name, value))
            elif a in ('-r', '--remap', '-e', '--enclave', '--log-level', '--log-config-file'):
                i += 1
            i += 1
    for path in out.params_files:
        out.sections[path] = _load(path)
    return out


def _pattern(key: str) -> re.Pattern[str]:
    """The node names a section key applies to, as rcl matches them (``*`` one name token,
    ``**`` any number of them; a key without a leading ``/`` is taken from the root)."""
    if not key.startswith('/'):
        key = '/' + key
    rx = ''
    for part in key.split('/')[1:]:
        if part == '**':
            rx += '(/[^/]+)*'
        else:
            rx += '/' + ''.join('[^/]*' if c == '*' else re.escape(c) for c in part)
    return re.compile(rx + '$')


def section_matches(key: str, fqn: str) -> bool:
    """Whether section ``key`` of a parameters file applies to the node named ``fqn``."""
    return bool(_pattern(key).match(fqn))


def _nearest(name: str, valid) -> str:
    near = difflib.get_close_matches(name, sorted(valid), n=1, cutoff=0.5)
    return f"; did you mean '{near[0]}'?" if near else ''


def strict_enabled(args: RosArgs, fqn: str) -> bool:
    """False when ``-p strict:=false`` or ``strict: false`` in a section of this node."""
    value = True
    for secs in args.sections.values():
        for key, body in secs.items():
            if STRICT in body and section_matches(key, fqn):
                value = bool(body[STRICT])
    for node, name, text in args.params:
        if name == STRICT and (not node or section_matches(node, fqn)):
            value = text.strip().lower() not in ('false', '0', 'no', 'off')
    return value


def strict_problems(args: RosArgs, fqn: str, declared, known_sections=()) -> list[str]:
    """The mistakes in ``args`` for the node ``fqn`` with parameters ``declared`` (a line each):
    a key of a section naming this node (not the ``/**`` catch-all, which is shared by every
    node) that the node does not have; a section that names no node of ``known_sections`` and
    is close to this node's name; a ``-p`` name the node does not have. Empty with strict off."""
    if not strict_enabled(args, fqn):
        return []
    valid = set(declared) | {STRICT}
    base = fqn.rsplit('/', 1)[-1]
    known = set(known_sections) | {base}
    out = []
    for path, secs in args.sections.items():
        for key, body in secs.items():
            last = key.rstrip('/').rsplit('/', 1)[-1]
            if section_matches(key, fqn):
                if last in ('**', '*'):
                    continue          # shared by every node: keys for the others are fine
                for name in body:
                    if name not in valid:
                        out.append(f'{path}: section {key}: {fqn} has no parameter '
                                   f"'{name}'{_nearest(name, valid)}")
            elif '*' not in last and last not in known:
                if difflib.get_close_matches(last, sorted(known), n=1, cutoff=0.6) == [base]:
                    out.append(f"{path}: section '{key}' names no node; did you mean '{base}' "
                               f'(this node, {fqn})?')
    for node, name, _ in args.params:
        if node and not section_matches(node, fqn):
            continue
        if name not in valid:
            out.append(f"-p {name}: {fqn} has no parameter '{name}'{_nearest(name, valid)}")
    return out


def help_text(executable: str, description: str, specs) -> str:
    """``<executable> --help``: what it does, how it is started and its parameters."""
    lines = [f'usage: {executable} [--help] [--ros-args [--params-file FILE] [-p NAME:=VALUE] '
             '[-r __ns:=/NS] [-r __node:=NAME] ...]', '']
    if description:
        lines += [description.strip(), '']
    lines.append('Parameters (set with -p NAME:=VALUE or in a --params-file section '
                 "'/**/<node>:'; an unknown name is refused, -p strict:=false accepts it):")
    for name, p in specs.items():
        try:
            from anc_suite.ros.params import describe

            text = describe(p)
        except Exception:          # a parameter without a schema entry: its name only
            text = ''
        default = getattr(p, 'default', None)
        lines.append(f'  {name} (default {default!r}): {text}' if default not in (None, [])
                     else f'  {name}: {text}')
    return '\n'.join(lines)


def _describe_executable(executable: str) -> tuple[str, dict]:
    """The first paragraph of the executable's module docstring and its parameters (the
    registry's section; a composed executable: the plant's)."""
    import importlib

    from anc_compose.registry import SECTIONS
    from anc_suite import registry

    section = next((s for s, n in registry.NODES.items() if n.executable == executable), None)
    node = registry.NODES.get(section) if section else registry.COMPOSED.get(executable)
    doc = ''
    if node is not None:
        mod = importlib.import_module(node.module)
        doc = (mod.__doc__ or '').strip().split('\n\n', 1)[0]
    specs = {}
    sec = SECTIONS.get(section or 'plant')
    if sec is not None:
        try:
            specs = dict(sec.full_schema().items())
        except (KeyError, TypeError, ValueError):
            specs = dict(sec.node_schema().items())
    return doc, specs


def preflight(executable: str, argv: list[str]) -> tuple[int | None, RosArgs | None]:
    """Before rclpy reads ``argv`` (without the program name): ``--help`` (and
    ``--ros-args --help``) prints the help, a missing or malformed parameters file or a bad
    ``-p`` one line. Returns (exit status to stop with, or None to go on; the arguments read)."""
    import sys

    try:
        args = parse_ros_args(argv)
    except ArgsError as exc:
        print(f'{executable}: {exc}', file=sys.stderr)
        return 1, None
    if args.help or args.ros_help:
        doc, specs = _describe_executable(executable)
        try:
            print(help_text(executable, doc, specs), flush=True)
        except BrokenPipeError:
            pass
        return 0, args
    return None, args


def node_problems(args: RosArgs, nodes, known_sections=()) -> list[str]:
    """:func:`strict_problems` of every node of a process (a ``-p`` without a node prefix
    applies to all of them: it is a mistake only when none has the name)."""
    nodes = list(nodes)
    if not nodes:
        return []
    out: list[str] = []
    declared_any: set[str] = set()
    for n in nodes:
        declared_any |= set(n._parameters)
    nodes = [n for n in nodes if strict_enabled(args, n.get_fully_qualified_name())]
    if not nodes:
        return []
    for n in nodes:
        fqn = n.get_fully_qualified_name()
        own = RosArgs(params_files=args.params_files, sections=args.sections,
                      params=[p for p in args.params if p[0]])
        out += strict_problems(own, fqn, n._parameters, known_sections)
    shared = RosArgs(params=[p for p in args.params if not p[0]])
    fqn0 = nodes[0].get_fully_qualified_name()
    out += strict_problems(shared, fqn0, declared_any, known_sections)
    return out
