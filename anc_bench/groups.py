"""The cases of ``anc bench`` in run order: each group of case names with the runner that
measures them (:data:`GROUPS`), and every case name (:data:`CASE_NAMES`)."""
from __future__ import annotations

import traceback
from collections.abc import Callable

from anc_bench.cases import CONTROLLER_CASES, BenchSettings, run_controller_case, run_rls_group
from anc_bench.config import bench_cases
from anc_bench.kernels import KERNEL_CASES, SIMULATE_CASES, run_jit_case, run_kernel_group, run_simulate_case
from anc_bench.timing import SkipCase

__all__ = ['GROUPS', 'CASE_NAMES']

#: (group of case names, runner(settings) -> list of case dicts), in run order
GROUPS: list[tuple[tuple[str, ...], Callable[[BenchSettings], list[dict]]]] = [
    (('rls-200', 'numpy-naive-rls-200', 'padasip-rls-200'), run_rls_group),
]


def _controller(name: str) -> Callable[[BenchSettings], list[dict]]:
    return lambda s: [run_controller_case(name, s)]


for _name in CONTROLLER_CASES:
    GROUPS.append(((_name,), _controller(_name)))

GROUPS.append((tuple(KERNEL_CASES), run_kernel_group))
GROUPS.append((('kernels-jit',), run_jit_case))


def _simulate(name: str) -> Callable[[BenchSettings], list[dict]]:
    return lambda s: [run_simulate_case(name, s)]


for _name in SIMULATE_CASES:
    GROUPS.append(((_name,), _simulate(_name)))


def _pingpong_and_graph(s: BenchSettings) -> list[dict]:
    """The ping-pong baseline brackets the graph run (half before, half after)."""
    from anc_bench.ros import run_graph, run_pingpong_around

    def graph() -> dict:
        try:
            return run_graph(s.graph_samples)
        except SkipCase as exc:
            return {'name': 'graph-isolator-str', 'us_per_sample': None, 'skipped': str(exc)}
        except Exception as exc:  # noqa: BLE001 - recorded; the baseline still completes
            return {'name': 'graph-isolator-str', 'us_per_sample': None,
                    'error': f'{type(exc).__name__}: {exc}', 'traceback': traceback.format_exc(limit=3)}

    pingpong, graph_case = run_pingpong_around(s.pingpong_round_trips, graph)
    return [pingpong, graph_case]


#: quick runs only: the references per (rate, seconds), measured once per bench run
_QUICK_REFS: dict[tuple[int, float], dict] = {}


def _references(rate_hz: int, s: BenchSettings) -> dict:
    """The two physical references at ``rate_hz`` (each case measures its own; a quick run
    shares them between the cases of one rate)."""
    from anc_bench.realtime import run_references

    key = (rate_hz, s.reference_s)
    if s.quick and key in _QUICK_REFS:
        return _QUICK_REFS[key]
    refs = run_references(rate_hz, s.reference_s)
    if s.quick:
        _QUICK_REFS[key] = refs
    return refs


def _realtime(rate_hz: int) -> Callable[[BenchSettings], list[dict]]:
    def run(s: BenchSettings) -> list[dict]:
        from anc_bench.realtime import run_realtime
        refs = _references(rate_hz, s)
        return [{**run_realtime(f'realtime-{rate_hz // 1000}khz', rate_hz, s.realtime_s), **refs}]
    return run


def _host(name: str) -> Callable[[BenchSettings], list[dict]]:
    def run(s: BenchSettings) -> list[dict]:
        from anc_bench.host_cases import HOST_CASES, HOST_EVENTS, run_realtime_host
        seconds = max(s.host_s, 3.0) if name in HOST_EVENTS else s.host_s
        return [run_realtime_host(name, seconds, _references(HOST_CASES[name][3], s))]
    return run


def _audio(name: str) -> Callable[[BenchSettings], list[dict]]:
    def run(s: BenchSettings) -> list[dict]:
        from anc_bench.audio_cases import run_audio_case
        return [run_audio_case(name, s.audio_s)]
    return run


def _discovery(s: BenchSettings) -> list[dict]:
    from anc_bench.discovery import run_discovery
    return [run_discovery(s.discovery_starts)]


def _first_sample(s: BenchSettings) -> list[dict]:
    from anc_bench.discovery import run_first_sample
    return [run_first_sample(max(1, s.discovery_starts // 4))]


GROUPS += [
    (('rclpy-pingpong', 'graph-isolator-str'), _pingpong_and_graph),
    (('realtime-2khz',), _realtime(2000)),
    (('realtime-3khz',), _realtime(3000)),
    *(((_name,), _host(_name)) for _name in bench_cases()['hosts']),
    *(((_name,), _audio(_name)) for _name in bench_cases()['audio']),
    (('discovery-parameters',), _discovery),
    (('discovery-first-sample',), _first_sample),
]

CASE_NAMES: tuple[str, ...] = tuple(n for names, _ in GROUPS for n in names)
