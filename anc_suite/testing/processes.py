"""Console scripts as subprocesses in tests: :class:`Console` starts them (under the test's
namespace and discovery range) and guarantees their end and the removal of the /dev/shm files
they leave."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from anc_suite.ros.shm import clean_shm, shm_files
from anc_suite.testing.discovery import isolate_environment, unique_namespace

__all__ = ['find_executable', 'executable_command', 'cleanup_shm', 'stop_process',
           'ConsoleProcess', 'Console']


def find_executable(name: str) -> str:
    """Path of a console script: next to the running interpreter, else on PATH."""
    cand = Path(sys.executable).parent / name
    if cand.is_file() and os.access(cand, os.X_OK):
        return str(cand)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f'executable {name!r} not found next to {sys.executable} or on PATH')
    return found


def executable_command(name: str) -> list[str]:
    """The command of a console script: :func:`find_executable`, else, for an executable of
    the registry not installed as a script yet (a checkout newer than its install),
    ``python -m`` its module."""
    from anc_suite import registry

    try:
        return [find_executable(name)]
    except FileNotFoundError:
        target = registry.EXECUTABLES.get(name)
        if target is None:
            raise
        return [sys.executable, '-m', target.partition(':')[0]]


def cleanup_shm(before: set[str], ignore_pids=()) -> list[str]:
    """Remove Fast DDS files created since ``before`` that no live process uses (what a killed
    process left behind; a killed participant's segment stays mapped by its peers until they
    exit, so the end of a test session is the place to sweep, ignoring the session's own
    process). Returns the names removed. See :mod:`anc_suite.ros.shm`."""
    return clean_shm(before, ignore_pids)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT,
                 timeout_s: float = 15.0) -> int | None:
    """Send ``sig`` and wait up to ``timeout_s``; SIGKILL and reap (bounded) if the process is
    still alive. Returns its exit status, None when it had to be killed."""
    if proc.poll() is not None:
        return proc.returncode
    proc.send_signal(sig)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            pass
        return None


class ConsoleProcess:
    """A console script started by :class:`Console`; output goes to files (no pipe deadlock)."""

    def __init__(self, name: str, args, env, log_dir: Path, module: str | None = None):
        self.name = name
        self.args = list(args)
        self.log_dir = log_dir
        stem = f'{name}-{int(time.monotonic() * 1000) % 10**8}'
        self.stdout_path = log_dir / f'{stem}.out'
        self.stderr_path = log_dir / f'{stem}.err'
        self._out = open(self.stdout_path, 'wb')
        self._err = open(self.stderr_path, 'wb')
        head = [sys.executable, '-m', module] if module else executable_command(name)
        self.popen = subprocess.Popen([*head, *self.args], env=env,
                                      stdout=self._out, stderr=self._err,
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self):
        return self.popen.poll()

    def output(self) -> str:
        """stdout + stderr so far."""
        self._out.flush()
        self._err.flush()
        return (self.stdout_path.read_text(errors='replace') + self.stderr_path.read_text(errors='replace'))

    def wait(self, timeout: float) -> int:
        """Wait for the exit (bounded); raises subprocess.TimeoutExpired."""
        return self.popen.wait(timeout=timeout)

    def interrupt(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait up to ``timeout``; SIGKILL if still alive. Returns the exit status."""
        stop_process(self.popen, signal.SIGINT, timeout)
        return self.popen.returncode

    def kill(self) -> None:
        """SIGKILL and reap."""
        if self.popen.poll() is None:
            self.popen.kill()
            try:
                self.popen.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                pass

    def close(self) -> None:
        self.interrupt()
        for fh in (self._out, self._err):
            try:
                fh.close()
            except OSError:
                pass


class Console:
    """Starts console scripts and guarantees their end (SIGINT → SIGKILL) and the removal of
    the /dev/shm files they leave."""

    def __init__(self, log_dir: Path, env=None, discovery_range: str | None = None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        isolate_environment(self.env, discovery_range)
        self.env.setdefault('OPENBLAS_NUM_THREADS', '1')
        self.env['PYTHONUNBUFFERED'] = '1'
        self.procs: list[ConsoleProcess] = []
        self._shm_before = shm_files()
        #: every node started through :meth:`ros_args` lives under this namespace
        self.namespace = unique_namespace()

    def ros_args(self, *params: str, params_file=None) -> list[str]:
        """``--ros-args`` putting the node under :attr:`namespace`, with ``--params-file`` and
        ``-p name:=value`` for each of ``params``."""
        args = ['--ros-args', '-r', f'__ns:={self.namespace}']
        if params_file is not None:
            args += ['--params-file', str(params_file)]
        for p in params:
            args += ['-p', p]
        return args

    def params_file(self, experiment) -> str:
        """A copy of an experiment's parameter file whose sections (``plant:`` …) match the
        nodes in any namespace (``/**/plant:``), for use with :meth:`ros_args`."""
        import yaml

        from anc_compose.experiment import config_dir

        src = Path(experiment)
        if not src.is_file():
            src = config_dir() / f'{experiment}.yaml'
        doc = yaml.safe_load(src.read_text(encoding='utf-8'))
        out = {(k if str(k).startswith('/') else f'/**/{k}'): v for k, v in doc.items()}
        dst = self.log_dir / f'params-{src.stem}.yaml'
        dst.write_text(yaml.safe_dump(out, sort_keys=False), encoding='utf-8')
        return str(dst)

    def node(self, name: str) -> str:
        """Fully qualified name of node ``name`` under :attr:`namespace` (for ``anc param``)."""
        return f'{self.namespace}/{name}'

    def start(self, name: str, *args, env=None, module: str | None = None) -> ConsoleProcess:
        """Start the console script ``name`` (or ``python -m module``, e.g. an executable that
        has no console script in this environment yet) with ``args``."""
        e = dict(self.env)
        if env:
            e.update(env)
        proc = ConsoleProcess(name, args, e, self.log_dir, module=module)
        self.procs.append(proc)
        return proc

    def close(self) -> list[str]:
        for proc in reversed(self.procs):
            proc.close()
        return cleanup_shm(self._shm_before)
