"""Discovery cases of ``anc bench``: how long a node takes to be found and to answer a parameter
call, and the time from four node starts to the first sample.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from anc_bench.ros import _executable, _ros_env, _stop, private_domain_id
from anc_suite import registry
from anc_suite.ros.shm import clean_shm
from anc_suite.ros.shm import shm_files as _shm_files

#: per node: a live parameter that a discovery probe reads and writes back unchanged (so the
#: node's behaviour does not change); a section not listed (every controller):
#: ``input_timeout_s``
_PROBED = {'plant': 'actuation_timeout_s', 'identifier': 'forgetting', 'dither': 'amplitude',
           'recorder': 'split_every_s'}


def _probe_parameters() -> dict:
    out = {node.executable: (section, _PROBED.get(section, 'input_timeout_s'))
           for section, node in registry.NODES.items() if not node.needs}
    out.update({exe: ('plant', _PROBED['plant']) for exe in registry.COMPOSED})   # the host's plant
    return out


#: per executable of the registry that starts on any machine (not those that need an audio
#: server or hardware, ``Node.needs``): its node name and the parameter its probe reads and writes
PROBE_PARAMETERS = _probe_parameters()


class ParameterProbe:
    """A participant's parameter client for one executable's node, made once and kept (a
    supervisor that waits for the node): :meth:`time_start` starts the executable and returns the
    seconds until the client has read one of its parameters and set it back
    (:data:`PROBE_PARAMETERS`); the process is then stopped (SIGINT) and its services gone.
    """

    def __init__(self, context, executable: str, out_dir: Path, timeout_s: float = 20.0):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter_client import AsyncParameterClient

        self.executable = executable
        self.node_name, self.parameter = PROBE_PARAMETERS[executable]
        self.out_dir = Path(out_dir)
        self.timeout_s = float(timeout_s)
        self.ns = f'/disc{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
        self.node = Node(f'probe{os.getpid()}', namespace=self.ns + '_probe', context=context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.client = AsyncParameterClient(self.node, f'{self.ns}/{self.node_name}')
        self.starts = 0
        #: the executable runs on the probe's domain, whatever this process's environment says
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(context.get_domain_id()))

    def _wait(self, done, proc, end, what):
        while not done():
            if time.monotonic() > end or (proc is not None and proc.poll() is not None):
                raise TimeoutError(f'{self.executable}: {what} within {self.timeout_s:g} s '
                                   f'(exit status {None if proc is None else proc.poll()})')
            self.executor.spin_once(timeout_sec=0.01)

    def time_start(self) -> float:
        from rclpy.parameter import Parameter, parameter_value_to_python

        self.starts += 1
        stem = f'{self.ns.strip("/")}_{self.starts}'
        args = [*_executable(self.executable), '--ros-args', '-r', f'__ns:={self.ns}']
        if self.executable == registry.executable('recorder'):
            args += ['-p', f'output:={self.out_dir / stem}']
        if self.executable in (registry.executable('plant'), *registry.COMPOSED):
            args += ['-p', 'max_samples:=0', '-p', 'start_delay_s:=60.0']
        log = open(self.out_dir / f'{stem}.log', 'wb')
        t0 = time.monotonic()
        proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                start_new_session=True)
        try:
            end = t0 + self.timeout_s
            self._wait(self.client.services_are_ready, proc, end, 'no parameter services')
            fut = self.client.get_parameters([self.parameter])
            self._wait(fut.done, proc, end, 'no get_parameters answer')
            got = fut.result()
            assert got is not None                    # done (waited for above)
            value = parameter_value_to_python(got.values[0])
            fut = self.client.set_parameters([Parameter(self.parameter, value=value)])
            self._wait(fut.done, proc, end, 'no set_parameters answer')
            answer = fut.result()
            assert answer is not None
            if not answer.results[0].successful:
                raise RuntimeError(f'{self.executable}: set {self.parameter} refused: '
                                   f'{answer.results[0].reason}')
            return time.monotonic() - t0
        finally:
            _stop(proc)
            log.close()
            # the next start is timed from a graph without this node
            self._wait(lambda: not self.client.services_are_ready(), None,
                       time.monotonic() + self.timeout_s, 'services still listed after the exit')

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def run_parameter_discovery(context, out_dir: Path, starts: int = 10,
                            executables=tuple(PROBE_PARAMETERS)) -> dict:
    """:meth:`ParameterProbe.time_start` ``starts`` times for each executable; per executable
    the list of seconds, its median and max."""
    out = {}
    for exe in executables:
        probe = ParameterProbe(context, exe, Path(out_dir))
        try:
            times = [probe.time_start() for _ in range(starts)]
        finally:
            probe.close()
        out[exe] = {'seconds': times, 'median_s': float(np.median(times)), 'max_s': float(max(times))}
    return out


def _in_bench_context(tag: str, work):
    """``work(context, tmp_dir)`` with a private rclpy context and a temporary directory, both
    removed afterwards with the Fast DDS files the case left."""
    import rclpy

    _ros_env()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=private_domain_id())
    before = _shm_files()
    try:
        with tempfile.TemporaryDirectory(prefix=f'anc-bench-{tag}-') as tmp:
            return work(ctx, Path(tmp))
    finally:
        rclpy.try_shutdown(context=ctx)
        clean_shm(before, ignore_pids=(os.getpid(),))


def run_discovery(starts: int) -> dict:
    """``discovery-parameters``: :func:`run_parameter_discovery` from a participant with default
    settings on a private domain; the median and max over every start of every executable, and
    per executable."""
    per = _in_bench_context('discovery', lambda ctx, tmp: run_parameter_discovery(ctx, tmp,
                                                                                  starts=starts))
    every = [t for r in per.values() for t in r['seconds']]
    return {'name': 'discovery-parameters', 'us_per_sample': None,
            'starts_per_executable': starts,
            'median_s': float(np.median(every)), 'max_s': float(max(every)),
            'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default'),
            'per_executable': {e: {'median_s': r['median_s'], 'max_s': r['max_s']}
                               for e, r in per.items()}}


FOUR_NODES = tuple(registry.executable(s) for s in ('plant', 'str', 'identifier', 'recorder'))


def time_to_first_sample(context, out_dir: Path, timeout_s: float = 30.0) -> float:
    """Start the plant, the STR, the identifier and the recorder at once (the isolator's
    parameter file) and return the seconds until a participant with default settings has
    received the first applied u (``plant/u``); the four are stopped (SIGINT) afterwards."""
    from anc_compose.experiment import config_dir
    from anc_suite.testing import SampleCollector

    ns = f'/first{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
    col = SampleCollector(context, ['plant/u'], namespace=ns).start()
    env = dict(os.environ, ROS_DOMAIN_ID=str(context.get_domain_id()))
    params = str(config_dir() / 'isolator.yaml')
    procs = []
    try:
        t0 = time.monotonic()
        for exe in FOUR_NODES:
            args = [*_executable(exe), '--ros-args', '-r', f'__ns:={ns}', '--params-file', params]
            if exe == registry.executable('recorder'):
                args += ['-p', f'output:={Path(out_dir) / ns.strip("/")}']
            if exe == registry.executable('plant'):
                args += ['-p', 'max_samples:=0', '-p', 'start_delay_s:=60.0']
            procs.append(subprocess.Popen(args, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, env=env,
                                          start_new_session=True))
        if not col.spin_until(lambda: col.count('plant/u') > 0, timeout_s):
            raise TimeoutError(f'no plant/u sample within {timeout_s:g} s of a four-node start')
        return time.monotonic() - t0
    finally:
        col.close()
        for p in procs:
            _stop(p)


def run_first_sample(starts: int) -> dict:
    """``discovery-first-sample``: :func:`time_to_first_sample` ``starts`` times."""
    times = _in_bench_context('first', lambda ctx, tmp: [time_to_first_sample(ctx, tmp)
                                                         for _ in range(starts)])
    return {'name': 'discovery-first-sample', 'us_per_sample': None, 'starts': starts,
            'seconds': times, 'median_s': float(np.median(times)), 'max_s': float(max(times)),
            'discovery_range': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'default')}
