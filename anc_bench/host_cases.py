"""The realtime host cases of ``anc bench``: plant and controllers in one process on the sample
clock, live parameter changes and a switch while it runs, the bag checked sample for sample.

Every ROS context here is private: its own random domain id, discovery on localhost only.
"""
from __future__ import annotations

import os
import random
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from anc_bench.config import bench_cases
from anc_bench.ros import _case_env, _executable, _stop
from anc_compose.registry import CONTROLLERS
from anc_suite import registry
from anc_suite.ros.shm import clean_shm
from anc_suite.ros.shm import shm_files as _shm_files

#: host case → (experiment, controllers composed, driving topic, rate): the ``hosts`` of
#: ``config/bench.yaml`` (the first controller drives the plant); a case with ``params`` (a
#: parameter file, relative to the source tree) runs that file, its experiment is the file's name
HOST_CASES = {n: (c.get('experiment') or Path(c['params']).stem, list(c['controllers']),
                  CONTROLLERS[c['controllers'][0]].topic, int(c['rate_hz']))
              for n, c in bench_cases()['hosts'].items()}

#: host case → (its parameter file, the channels of a synthetic square plant or 0): the cases
#: with ``params`` (a multichannel plant's; ``channels: N`` replaces its paths by N × N random
#: decaying paths of the same length, written next to the bag)
HOST_PARAMS = {n: (c['params'], int(c.get('channels', 0)))
               for n, c in bench_cases()['hosts'].items() if c.get('params')}

#: the topics of a multichannel host that carry channels × samples frames
MULTICHANNEL_TOPICS = ('plant/y', 'plant/d', 'plant/u', 'fxlms/u')


#: host case → its live changes: (fraction of the run, node, parameter, value); value None: × 2
HOST_EVENTS = {n: [tuple(e) for e in c['events']]
               for n, c in bench_cases()['hosts'].items() if c.get('events')}


_HOST_REPORT = re.compile(
    r'realtime: (\d+) ticks, (\d+) late \(late fraction ([0-9.eE+-]+)\), (\d+) held \(no controller\), '
    r'(\d+) clock overruns, y\(k\) -> u\(k\) latency p50 (\S+) us, p99 (\S+) us, tick lateness '
    r'p50 (\S+) us, p99 (\S+) us, (\d+) runs of late ticks \(longest (\d+)')


_CHANGE = re.compile(r'\[(?:[^\]]*[./])?(\w+)\]: parameter change at k=(\d+): (\w+)=')


def _host_report(text: str) -> dict:
    reports = list(_HOST_REPORT.finditer(text))
    if not reports:
        raise RuntimeError(f'no realtime host report in its output: {text[-600:]!r}')
    m = reports[-1]
    return {'ticks': int(m.group(1)), 'late_ticks': int(m.group(2)),
            'late_fraction': float(m.group(3)), 'held_ticks': int(m.group(4)),
            'clock_overruns': int(m.group(5)), 'u_latency_p50_us': float(m.group(6)),
            'u_latency_p99_us': float(m.group(7)), 'tick_lateness_p50_us': float(m.group(8)),
            'tick_lateness_p99_us': float(m.group(9)), 'late_runs': int(m.group(10)),
            'late_run_max': int(m.group(11))}


def _expected_topics(controllers: list[str]) -> list[str]:
    from anc_compose.registry import CONTROLLERS
    from anc_msgs_py import TOPICS

    out = [TOPICS[k] for k in ('y', 'u_applied', 'd', 'x', 'tick_lateness', 'u_latency')]
    for c in controllers:
        out += CONTROLLERS[c].topics
        if CONTROLLERS[c].dither:
            out.append(TOPICS['dither'])
    return out


def _channel_series(bag: Path, topics) -> dict:
    """The multichannel topics of a bag as the checks read a series (samples, indices, gaps,
    duplicates); the channels in ``channels``."""
    from types import SimpleNamespace

    from anc_suite.bag import analysis, reader

    names = reader.open_summary(bag).topics
    out = {}
    for rel in topics:
        name = next((n for n in names if n.lstrip('/').endswith(rel)), None)
        if name is None:
            continue
        r = analysis.read_channels(bag, name)
        out[rel] = SimpleNamespace(samples=int(r['indices'].size), indices=r['indices'],
                                   gaps=r['gaps'], duplicates=r['duplicates'],
                                   channels=int(r['values'].shape[1]))
    return out


def _bag_check(bag: Path, samples: int, controllers: list[str], dt: float,
               channels: int = 1) -> dict:
    """Every expected topic has indices 0 … samples−1 (at least) exactly once; the late ticks
    and the histograms from the timing topics. ``channels`` > 1: a multichannel host's bag
    (:data:`MULTICHANNEL_TOPICS` read as channels, no dither topic)."""
    from anc_suite.bag import reader
    from anc_suite.ros.host import HIST_EDGES_US

    multi = channels > 1
    data = reader.read_bag(bag, topics=None if not multi else [
        t for t in reader.open_summary(bag).topics
        if not any(t.lstrip('/').endswith(m) for m in MULTICHANNEL_TOPICS)])
    by_rel = {name.split('/', 2)[-1] if name.count('/') > 2 else name.lstrip('/'): s
              for name, s in data.series.items()}
    expected = _expected_topics(controllers)
    if multi:
        by_rel.update(_channel_series(bag, MULTICHANNEL_TOPICS))
        expected = [t for t in expected if not t.endswith('dither/delta')]
    topics, complete = {}, True
    for rel in expected:
        s = by_rel.get(rel)
        ok = (s is not None and s.samples > 0 and s.duplicates == 0 and s.gaps == 0
              and int(s.indices[0]) == 0 and int(s.indices[-1]) >= samples - 1)
        complete = complete and ok
        topics[rel] = None if s is None else {
            'samples': s.samples, 'first': int(s.indices[0]) if s.samples else None,
            'last': int(s.indices[-1]) if s.samples else None, 'gaps': s.gaps,
            'duplicates': s.duplicates, 'complete': ok}
    out: dict = {'bag_complete': complete, 'bag_topics': topics}
    late_s, lat_s = by_rel.get('plant/tick_lateness_us'), by_rel.get('plant/u_latency_us')
    if late_s is not None and lat_s is not None and late_s.samples == lat_s.samples:
        edges = [*HIST_EDGES_US, float('inf')]
        out['histograms'] = {'edges_us': list(HIST_EDGES_US),
                             'tick_lateness': np.histogram(late_s.values, edges)[0].tolist(),
                             'u_latency': np.histogram(lat_s.values, edges)[0].tolist(),
                             'source': 'the bag (plant/tick_lateness_us, plant/u_latency_us)'}
        out['_late_k'] = late_s.indices[(late_s.values + lat_s.values) > dt * 1e6]
    return out


class _ParameterSetter:
    """Sets parameters of the host's nodes from this process (a private context on the case's
    domain), as ``ros2 param set`` would."""

    def __init__(self, domain_id: int, ns: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node(f'bench_setter{os.getpid()}', context=self.ctx,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.ns = ns
        self.clients: dict = {}

    def _wait(self, fut, timeout_s: float = 10.0):
        end = time.monotonic() + timeout_s
        while not fut.done():
            if time.monotonic() > end:
                raise TimeoutError('no answer from the parameter service within 10 s')
            self.executor.spin_once(timeout_sec=0.01)
        return fut.result()

    def client(self, node: str):
        from rclpy.parameter_client import AsyncParameterClient

        if node not in self.clients:
            cl = AsyncParameterClient(self.node, f'{self.ns}/{node}')
            end = time.monotonic() + 20.0
            while not cl.services_are_ready():
                if time.monotonic() > end:
                    raise TimeoutError(f'{node}: no parameter services within 20 s')
                self.executor.spin_once(timeout_sec=0.02)
            self.clients[node] = cl
        return self.clients[node]

    def get(self, node: str, name: str):
        from rclpy.parameter import parameter_value_to_python

        return parameter_value_to_python(self._wait(self.client(node).get_parameters([name])).values[0])

    def set(self, node: str, name: str, value) -> None:
        from rclpy.parameter import Parameter

        res = self._wait(self.client(node).set_parameters([Parameter(name, value=value)]))
        if not res.results[0].successful:
            raise RuntimeError(f'{node}.{name}={value!r} refused: {res.results[0].reason}')

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _host_commands(name: str, ns: str, samples: int, bag: Path) -> tuple[list[str], list[str]]:
    """The recorder's and the host's command lines, with the experiment's parameter file copied
    next to the bag with sections that match the nodes under the namespace (``/**/plant:``) and
    the host's settings in its ``plant`` section."""
    import yaml

    experiment, ctrls, topic, _rate = HOST_CASES[name]
    doc = _case_sections(name)
    channels = HOST_PARAMS.get(name, ('', 0))[1]
    if channels:
        plant = doc['plant']['ros__parameters']
        plant['secondary_path'], plant['primary_path'] = _synthetic_paths(
            bag.parent, channels, plant['secondary_path'])
    doc['plant']['ros__parameters'].update(
        mode='realtime', max_samples=samples, start_delay_s=30.0, host_controllers=list(ctrls),
        actuation_topic=topic)
    pf = bag.parent / f'{experiment}-host.yaml'
    pf.write_text(yaml.safe_dump({f'/**/{k}': v for k, v in doc.items()}, sort_keys=False),
                  encoding='utf-8')
    common = ['--ros-args', '-r', f'__ns:={ns}', '--params-file', str(pf)]
    rec = [*_executable(registry.executable('recorder')), *common, '-p', f'output:={bag}']
    host = [*_executable('realtime_host'), *common]
    return rec, host


def _synthetic_paths(where: Path, n: int, like: str) -> tuple[str, str]:
    """An n × n plant with paths as long as those of ``like`` (an (M, K, L) file): random,
    decaying over the length, a dead time of 3 + (m + k) mod 4 samples, and n primary paths,
    seeded; written to ``where`` (.npy). The cost of an n × n controller on a room's
    lengths, not a room."""
    L = int(np.load(like, mmap_mode='r').shape[2])
    rng = np.random.default_rng(8)
    S = rng.standard_normal((n, n, L)) * np.exp(-np.arange(L) / (0.2 * L))
    for m in range(n):
        for k in range(n):
            S[m, k, :3 + (m + k) % 4] = 0.0
    P = rng.standard_normal((n, L)) * np.exp(-np.arange(L) / (0.2 * L))
    s_path, p_path = where / f'synthetic{n}x{n}_secondary.npy', where / f'synthetic{n}_primary.npy'
    np.save(s_path, 0.3 * S)
    np.save(p_path, P)
    return str(s_path), str(p_path)


def _drive_events(host: subprocess.Popen, log: Path, events, duration_s: float, env: dict,
                  ns: str, bound_s: float) -> list[dict]:
    """Wait for the host to finish (bounded); with ``events``, set each parameter at its
    fraction of the run after the sample clock started (from the host's log)."""
    setter = _ParameterSetter(int(env['ROS_DOMAIN_ID']), ns) if events else None
    done: list[dict] = []
    t_clock = None
    end = time.monotonic() + bound_s
    try:
        if setter is not None:
            setter.client('plant')                 # discovered before the clock starts
        pending = list(events or [])
        while host.poll() is None:
            if time.monotonic() > end:
                raise RuntimeError(f'realtime_host did not finish within {bound_s:.0f} s')
            if t_clock is None and 'sample clock started' in log.read_text(errors='replace'):
                t_clock = time.monotonic()
            if setter is not None and t_clock is not None and pending:
                frac, node, pname, value = pending[0]
                if time.monotonic() - t_clock >= frac * duration_s:
                    pending.pop(0)
                    if value is None:
                        value = 2.0 * float(setter.get(node, pname))
                    setter.set(node, pname, value)
                    done.append({'node': node, 'parameter': pname, 'value': value,
                                 't_s': round(time.monotonic() - t_clock, 3)})
            time.sleep(0.02)
    finally:
        if setter is not None:
            setter.close()
    return done


def _event_windows(text: str, events: list[dict], late_k, rate_hz: int) -> list[dict]:
    """Each applied change (the host's log: node, k) with the late ticks in the 100 ms after it."""
    out = []
    window = rate_hz // 10
    for m in _CHANGE.finditer(text):
        node, k, pname = m.group(1), int(m.group(2)), m.group(3)
        if not any(e['node'] == node and e['parameter'] == pname for e in events):
            continue
        late = None if late_k is None else int(np.count_nonzero((late_k >= k) & (late_k < k + window)))
        out.append({'node': node, 'parameter': pname, 'k': k, 'late_ticks_100ms': late})
    return out


def _case_sections(name: str) -> dict:
    """A host case's parameter file by node name: its experiment's, or its own ``params`` file
    with the plant's paths made absolute (they are relative to the source tree)."""
    import yaml

    from anc_compose.experiment import config_dir

    experiment = HOST_CASES[name][0]
    params = HOST_PARAMS.get(name, ('', 0))[0]
    source = config_dir().parent / params if params else config_dir() / f'{experiment}.yaml'
    doc = {str(k).split('/')[-1]: v for k, v in yaml.safe_load(
        source.read_text(encoding='utf-8')).items()}
    if params:
        plant = doc['plant']['ros__parameters']
        for key in ('secondary_path', 'primary_path'):
            path = Path(plant[key])
            plant[key] = str(path if path.is_absolute() else config_dir().parent / path)
    return doc


def _plant_channels(name: str) -> int:
    """The sensors of a case's plant (1 for the paper's experiments)."""
    params, channels = HOST_PARAMS.get(name, ('', 0))
    if not params:
        return 1
    if channels:
        return channels
    path = _case_sections(name)['plant']['ros__parameters']['secondary_path']
    return int(np.load(path, mmap_mode='r').shape[0])


def run_realtime_host(name: str, duration_s: float, refs: dict) -> dict:
    """A ``realtime-host-*`` case (:data:`HOST_CASES`), with ``refs`` (:func:`run_references`
    at its rate) merged in: the recorder
    (its own process, every topic) and ``realtime_host`` for ``duration_s``; the host's exit
    report, the bag checked index by index, the timing histograms from the bag, and (the swap
    case) the late ticks in the 100 ms after each live change (:data:`HOST_EVENTS`)."""
    experiment, ctrls, topic, rate = HOST_CASES[name]
    samples = int(round(duration_s * rate))
    env = _case_env()
    ns = f'/rthost{os.getpid()}_{random.SystemRandom().randrange(16**6):06x}'
    events = HOST_EVENTS.get(name)
    shm_before = _shm_files()
    try:
        with tempfile.TemporaryDirectory(prefix='anc-bench-host-') as tmp:
            bag = Path(tmp) / 'bag'
            rec_cmd, host_cmd = _host_commands(name, ns, samples, bag)
            logs = {k: Path(tmp) / f'{k}.log' for k in ('recorder', 'host')}
            with open(logs['recorder'], 'w') as rlog, open(logs['host'], 'w') as hlog:
                rec = subprocess.Popen(rec_cmd, env=env, stdout=rlog, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL)
                host = subprocess.Popen(host_cmd, env=env, stdout=hlog, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)
                t0 = time.monotonic()
                try:
                    done = _drive_events(host, logs['host'], events, duration_s, env, ns,
                                         60.0 + 3.0 * duration_s)
                    wall_s = time.monotonic() - t0
                finally:
                    _stop(host, grace_s=10.0)
                    _stop(rec, grace_s=30.0)
            text = logs['host'].read_text(errors='replace')
            report = _host_report(text)
            channels = _plant_channels(name)
            check = _bag_check(bag, samples, ctrls, 1.0 / rate, channels)
    finally:
        removed = clean_shm(shm_before)
    late_k = check.pop('_late_k', None)
    out = {'name': name, 'us_per_sample': None, 'rate_hz': rate, 'duration_s': duration_s,
           'experiment': experiment, 'controllers': ctrls, 'driving': topic, **report,
           **refs, **check, 'host_exit_code': host.returncode, 'recorder_exit_code': rec.returncode,
           'wall_s': round(wall_s, 2), 'commands': [' '.join(rec_cmd), ' '.join(host_cmd)],
           'shm_files_removed': len(removed),
           'unit_note': 'late_fraction = late ticks / ticks (u(k) out more than one period after '
                        "tick k's deadline); us_per_sample not applicable"}
    if late_k is not None:
        # the same count over every 100 ms window of the run: what a change is compared with
        window = rate // 10
        per = np.bincount(np.asarray(late_k, dtype=np.int64) // window, minlength=samples // window)
        out['late_ticks_100ms_windows'] = {'mean': float(per.mean()), 'p95': float(np.percentile(per, 95)),
                                           'max': int(per.max()), 'windows': int(per.size)}
    if events:
        out['events_requested'] = done
        out['events'] = _event_windows(text, done, late_k, rate)
        windows = [e['late_ticks_100ms'] for e in out['events']]
        out['event_late_ticks_max'] = max(windows) if windows and None not in windows else None
    return out
