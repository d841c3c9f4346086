"""``anc up FILE``: start the processes of a system file, in order, each once the one before is
ready; one status line per process; Ctrl-C (SIGINT, or SIGTERM) is passed on to every process,
the last started first; the exit status is the first failure's.

A system file (YAML)::

    namespace: ''                     # default namespace of every process (optional)
    ready_timeout_s: 30               # how long a process may take to be ready
    stop_timeout_s: 20                # after SIGINT, then SIGKILL
    processes:
      - name: pdc                     # label of the status lines (default: the executable)
        executable: pdc_controller    # one of the suite's executables
        params_files: [../config/isolator.yaml]    # relative to the system file
        params: {input_timeout_s: 3.0}             # -p name:=value
        remaps: {plant/y: /rig/y}                   # -r from:=to
        namespace: /rig                             # -r __ns:=…
        args: []                                    # anything else after --ros-args
        ready: {node: pdc}            # ready once a node of that name is on the graph (default:
                                      # the executable's node); {delay_s: 2}; {} = at once
        required: false               # true: its exit (any status) stops everything

A process that fails (exits non-zero while the others run, or is not ready in time) stops the
others and ``anc up`` exits with its status (1 for a readiness timeout). A process's output goes
to the terminal, each line prefixed with its name, or with ``--log-dir DIR`` to ``DIR/NAME.log``.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ['register', 'load_system', 'main_up']

_FIELDS = {'name', 'executable', 'params_files', 'params', 'remaps', 'namespace', 'args', 'ready',
           'required'}


def register(subparsers) -> None:
    """Add ``up`` to the ``anc`` dispatcher."""
    p = subparsers.add_parser('up', help='start the processes of a system file (YAML); Ctrl-C '
                              'stops them all', description=__doc__.split('\n\n')[0])
    p.add_argument('file', help='the system file (see docs/ros2.md)')
    p.add_argument('--log-dir', default=None,
                   help="write each process's output to DIR/NAME.log instead of the terminal")
    p.set_defaults(func=main_up)


def _value(v: Any) -> str:
    import yaml

    if isinstance(v, str):
        return v
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()


def load_system(path: str | Path) -> dict:
    """The checked system file: ``{'processes': [{name, command, ready, required}], …}``
    (ValueError: one line naming the process and the field)."""
    import yaml

    from anc_suite import registry

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'{path} is not valid YAML: {exc}') from None
    if not isinstance(doc, dict) or not isinstance(doc.get('processes'), list) or not doc['processes']:
        raise ValueError(f'{path}: needs a list "processes" of at least one process')
    base = path.resolve().parent
    ns_default = doc.get('namespace', '') or ''
    procs: list[dict] = []
    out = {'ready_timeout_s': float(doc.get('ready_timeout_s', 30.0)),
           'stop_timeout_s': float(doc.get('stop_timeout_s', 20.0)), 'processes': procs}
    names = set()
    for i, proc in enumerate(doc['processes']):
        where = f'{path.name}: process {i + 1}'
        if not isinstance(proc, dict):
            raise ValueError(f'{where} must be a mapping')
        unknown = sorted(set(proc) - _FIELDS)
        if unknown:
            raise ValueError(f'{where}: unknown field(s) {unknown}; the fields are '
                             f'{", ".join(sorted(_FIELDS))}')
        exe = proc.get('executable')
        if exe not in registry.EXECUTABLES:
            raise ValueError(f'{where}: executable {exe!r} is not one of '
                             f'{", ".join(registry.EXECUTABLES)}')
        name = str(proc.get('name') or exe)
        if name in names:
            raise ValueError(f'{where}: name {name!r} used twice')
        names.add(name)
        args = ['--ros-args']
        ns = proc.get('namespace', ns_default) or ''
        if ns:
            args += ['-r', f'__ns:={ns}']
        for from_, to in (proc.get('remaps') or {}).items():
            args += ['-r', f'{from_}:={to}']
        for pf in proc.get('params_files') or []:
            f = (base / pf) if not Path(pf).is_absolute() else Path(pf)
            if not f.is_file():
                raise ValueError(f'{where}: params file {pf} not found (relative to {base})')
            args += ['--params-file', str(f)]
        for k, v in (proc.get('params') or {}).items():
            args += ['-p', f'{k}:={_value(v)}']
        args += [str(a) for a in proc.get('args') or []]
        ready = proc.get('ready', None)
        if ready is None:
            ready = {'node': _default_node(exe)}
        if not isinstance(ready, dict) or set(ready) - {'node', 'delay_s'}:
            raise ValueError(f'{where}: ready must be {{node: NAME}}, {{delay_s: S}} or {{}}')
        procs.append({'name': name, 'executable': exe, 'args': args, 'ready': ready,
                                 'namespace': ns, 'required': bool(proc.get('required', False))})
    return out


def _default_node(exe: str) -> str | None:
    from anc_suite import registry

    for key, node in {**registry.NODES, **registry.COMPOSED}.items():
        if node.executable == exe:
            return 'plant' if exe == 'realtime_host' else key
    return None


def _command(exe: str) -> list[str]:
    from anc_suite import registry

    cand = Path(sys.executable).parent / exe
    if cand.is_file() and os.access(cand, os.X_OK):
        return [str(cand)]
    return [sys.executable, '-m', registry.EXECUTABLES[exe].partition(':')[0]]


def _say(text: str) -> None:
    print(f'anc up: {text}', flush=True)


class _Proc:
    def __init__(self, spec: dict, log_dir: Path | None):
        self.spec = spec
        self.name = spec['name']
        self._log = None
        out: Any
        if log_dir is not None:
            self._log = open(log_dir / f'{self.name}.log', 'wb')
            out = self._log
        else:
            out = subprocess.PIPE
        # its own session: a terminal's Ctrl-C reaches anc up only, which passes it on in order
        self.popen = subprocess.Popen([*_command(spec['executable']), *spec['args']],
                                      stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        self._pump = None
        if log_dir is None:
            self._pump = threading.Thread(target=self._prefix, daemon=True)
            self._pump.start()

    def _prefix(self) -> None:
        assert self.popen.stdout is not None
        for line in iter(self.popen.stdout.readline, b''):
            sys.stdout.write(f'[{self.name}] {line.decode(errors="replace")}')
            sys.stdout.flush()

    def stop(self, timeout_s: float) -> int | None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(10.0)
                _say(f'{self.name}: did not stop within {timeout_s:g} s: killed')
        if self._pump is not None:
            self._pump.join(2.0)
        if self._log is not None:
            self._log.close()
        return self.popen.returncode


class _Graph:
    """A node of its own to see which nodes are up (readiness)."""

    def __init__(self):
        import rclpy

        from anc_suite.ros.dds import use_package_profile

        use_package_profile()
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=[])
        self.node = rclpy.create_node('_anc_up', context=self.ctx, enable_rosout=False,
                                      start_parameter_services=False)

    def has(self, name: str, namespace: str) -> bool:
        want_ns = '/' + namespace.strip('/') if namespace.strip('/') else '/'
        return any(n == name and (ns.rstrip('/') or '/') == want_ns
                   for n, ns in self.node.get_node_names_and_namespaces())

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def main_up(args) -> int:
    from anc_suite.cli import CliError

    try:
        system = load_system(args.file)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    log_dir = Path(args.log_dir) if args.log_dir else None
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: list[_Proc] = []
    status = 0
    graph = None
    try:
        graph = _Graph()
        for spec in system['processes']:
            if stop.is_set():
                break
            t0 = time.monotonic()
            proc = _Proc(spec, log_dir)
            procs.append(proc)
            why = _wait_ready(proc, graph, system['ready_timeout_s'], stop)
            if why is not None:
                code = proc.popen.poll()
                status = code if code else 1
                _say(f'{proc.name}: {why}')
                break
            _say(f'{proc.name}: {spec["executable"]} up (pid {proc.popen.pid}, ready after '
                 f'{time.monotonic() - t0:.1f} s)')
        while not stop.is_set() and status == 0:
            live = [p for p in procs if p.popen.poll() is None]
            for p in procs:
                code = p.popen.poll()
                if code is not None and not getattr(p, 'reported', False):
                    p.reported = True                  # type: ignore[attr-defined]
                    _say(f'{p.name}: exited with status {code}')
                    if code != 0:
                        status = code
                    elif p.spec['required']:
                        stop.set()
            if not live:
                break
            time.sleep(0.1)
    finally:
        if graph is not None:
            graph.close()
        for p in reversed(procs):                 # the last started (the sample source) first
            code = p.stop(system['stop_timeout_s'])
            if not getattr(p, 'reported', False):
                _say(f'{p.name}: stopped, status {code}')
            if code != 0 and status == 0:
                status = code if code is not None and code > 0 else 1
        for s, h in previous.items():
            signal.signal(s, h)
    return status


def _wait_ready(proc: _Proc, graph: _Graph, timeout_s: float, stop: threading.Event) -> str | None:
    """None when ready; otherwise what went wrong."""
    ready = proc.spec['ready']
    end = time.monotonic() + timeout_s
    delay_end = time.monotonic() + float(ready.get('delay_s', 0.0))
    node = ready.get('node')
    while True:
        code = proc.popen.poll()
        if code is not None:
            return f'exited with status {code} before it was ready'
        if stop.is_set():
            return None
        if time.monotonic() >= delay_end and (node is None or graph.has(node, proc.spec['namespace'])):
            return None
        if time.monotonic() >= end:
            return f'not ready within {timeout_s:g} s (node {node!r} not on the graph)'
        time.sleep(0.05)
