"""``anc bench [--quick] [--json FILE]``: the benchmark suite.

Cases (median µs per sample over ≥ 2000 timed samples after warm-up; peers on the same data in the
same run; everything with one BLAS thread, via threadpoolctl):

* ``rls-200``, ``numpy-naive-rls-200``, ``padasip-rls-200`` — one RLS update, 200 parameters.
* ``str-duct``, ``str-duct-rls``, ``pdc-duct``, ``str-isolator``, ``pdc-isolator-B``,
  ``str-magnetostrictive`` — one controller step including its estimator, on recorded plant data.
* ``kernel-*`` — each compiled kernel of :mod:`anc_core.kernels` against its numpy reference
  (``ratio_vs_python``); ``kernels-jit`` — their first-call compile time in a fresh process and
  the load from the cache; ``simulate-*-kernels`` — ``simulate`` with the kernels against
  ``ANC_KERNELS=python`` in alternated processes (:mod:`anc_bench.kernels`).
* ``rclpy-pingpong``, ``graph-isolator-str`` — round trips/s of a bare two-node ping-pong and
  samples/s through the in-process node graph, on the same executor kind.
* ``realtime-2khz``, ``realtime-3khz`` — late fraction, plant and STR in separate processes.
* ``realtime-host-*`` — late fraction, y → u latency and the bag's completeness with the
  controllers inside the plant's sample clock (``realtime_host``), the recorder in its own
  process; the swap case also the late ticks after live swaps and retunes.

Every realtime case also reports two physical references measured right before it at its
rate: ``bare_clock_late_fraction`` (the sample clock alone) and ``pingpong_late_fraction`` (a
bare cross-process rclpy ping-pong driven by that clock; :mod:`anc_bench.rtref`).

A case whose component is unavailable (e.g. rclpy) records ``"skipped"`` with the reason, a case that fails
records ``"error"``; neither ever carries a number. The JSON also holds the machine (CPU, cores,
BLAS and its threads, versions, load average at start and end) and every target with whether it
was met.
"""
from __future__ import annotations

import fnmatch
import json
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from anc_bench.cases import CONTROLLER_CASES, BenchSettings, run_controller_case, run_rls_group
from anc_bench.config import bench_cases
from anc_bench.kernels import KERNEL_CASES, SIMULATE_CASES, run_jit_case, run_kernel_group, run_simulate_case
from anc_bench.timing import SkipCase, load_average, machine_info

__all__ = ['CASE_NAMES', 'TARGETS', 'register', 'run_bench', 'evaluate_targets']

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
    (('discovery-parameters',), _discovery),
    (('discovery-first-sample',), _first_sample),
]

CASE_NAMES: tuple[str, ...] = tuple(n for names, _ in GROUPS for n in names)

#: id, description, how to compute the value from {name: case}, comparison, threshold
TARGETS = [
    ('rls-200-us', 'rls-200 <= 15 us per update', ('rls-200', 'us_per_sample'), '<=', 15.0),
    ('rls-200-vs-padasip', 'rls-200 >= 40x faster than padasip-rls-200',
     ('ratio', 'padasip-rls-200', 'rls-200'), '>=', 40.0),
    ('rls-200-vs-numpy-naive', 'rls-200 >= 4x faster than numpy-naive-rls-200',
     ('ratio', 'numpy-naive-rls-200', 'rls-200'), '>=', 4.0),
    ('str-duct-rls-us', 'str-duct-rls <= 30 us per sample', ('str-duct-rls', 'us_per_sample'), '<=', 30.0),
    ('pdc-duct-us', 'pdc-duct <= 60 us per sample', ('pdc-duct', 'us_per_sample'), '<=', 60.0),
    ('simulate-isolator-str-kernels-ratio', 'simulate of the isolator STR >= 5x faster with the '
     'compiled kernels than with ANC_KERNELS=python', ('simulate-isolator-str-kernels',
                                                        'ratio_vs_python'), '>=', 5.0),
    ('simulate-duct-pdc-B-kernels-ratio', 'simulate of the duct PDC-B >= 5x faster with the '
     'compiled kernels than with ANC_KERNELS=python', ('simulate-duct-pdc-B-kernels',
                                                      'ratio_vs_python'), '>=', 5.0),
    ('simulate-kernels-identical', 'simulate with the compiled kernels gives the samples of '
     'ANC_KERNELS=python', ('all', 'simulate-', 'outputs_identical'), '>=', 1.0),
    ('kernels-jit-measured', 'kernels-jit: first-call compile time measured and reported',
     ('kernels-jit', 'first_call_compile_s'), 'measured', None),
    ('graph-rate', 'graph-isolator-str >= 8000 samples/s',
     ('graph-isolator-str', 'samples_per_s'), '>=', 8000.0),
    ('graph-vs-pingpong', 'graph-isolator-str >= 0.2 x rclpy-pingpong round trips/s',
     ('rate_ratio', 'graph-isolator-str', 'rclpy-pingpong'), '>=', 0.2),
    ('realtime-2khz-late', 'realtime-2khz late fraction <= 0.5 %',
     ('realtime-2khz', 'late_fraction'), '<=', 0.005),
    ('realtime-3khz-measured', 'realtime-3khz late fraction measured and reported',
     ('realtime-3khz', 'late_fraction'), 'measured', None),
    ('realtime-host-duct-str-3khz-late', 'realtime-host-duct-str-3khz late fraction <= 0.1 %',
     ('realtime-host-duct-str-3khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-duct-str-3khz-latency', 'realtime-host-duct-str-3khz y->u latency p99 <= 100 us',
     ('realtime-host-duct-str-3khz', 'u_latency_p99_us'), '<=', 100.0),
    ('realtime-host-magnetostrictive-str-2khz-late',
     'realtime-host-magnetostrictive-str-2khz late fraction <= 0.1 %',
     ('realtime-host-magnetostrictive-str-2khz', 'late_fraction'), '<=', 0.001),
    ('realtime-host-duct-pdc-3khz-late', 'realtime-host-duct-pdc-3khz late fraction <= 0.5 %',
     ('realtime-host-duct-pdc-3khz', 'late_fraction'), '<=', 0.005),
    ('realtime-host-bags-complete', 'realtime-host-*: the recorder (own process) has every index '
     'of every topic once', ('all', 'realtime-host-', 'bag_complete'), '>=', 1.0),
    ('realtime-host-swap-late', 'realtime-host-swap: <= 2 late ticks in the 100 ms after each live '
     'swap / retune', ('realtime-host-swap-magnetostrictive-2khz', 'event_late_ticks_max'), '<=', 2.0),
    ('discovery-median', 'discovery-parameters: a default participant gets and sets a parameter '
     'within 2 s of an executable\'s start (median)', ('discovery-parameters', 'median_s'), '<=', 2.0),
    ('discovery-max', 'discovery-parameters: ... within 5 s (max)',
     ('discovery-parameters', 'max_s'), '<=', 5.0),
    ('first-sample-measured', 'discovery-first-sample: time to the first sample of a four-node '
     'start measured and reported', ('discovery-first-sample', 'median_s'), 'measured', None),
]


def _value(spec, cases: dict) -> float | None:
    def get(name, key):
        v = cases.get(name, {}).get(key)
        return None if v is None else float(v)
    if spec[0] == 'ratio':          # how many times faster: peer µs / ours µs
        a, b = get(spec[1], 'us_per_sample'), get(spec[2], 'us_per_sample')
        return None if a is None or b is None or b <= 0 else a / b
    if spec[0] == 'all':            # every case of a prefix: 1.0 when all have the flag set
        flags = [c.get(spec[2]) for n, c in cases.items() if n.startswith(spec[1])]
        if not flags or any(f is None for f in flags):
            return None
        return 1.0 if all(flags) else 0.0
    if spec[0] == 'rate_ratio':
        a, b = get(spec[1], 'samples_per_s'), get(spec[2], 'round_trips_per_s')
        return None if a is None or b is None or b <= 0 else a / b
    return get(*spec)


def evaluate_targets(case_list: list[dict]) -> list[dict]:
    """Each target with its measured value and ``met`` (None when a case it needs did not run)."""
    cases = {c['name']: c for c in case_list}
    out = []
    for tid, text, spec, op, threshold in TARGETS:
        value = _value(spec, cases)
        if value is None:
            met = None                      # the case did not run (not selected, skipped, error)
        elif op == 'measured':
            met = True
        else:
            assert threshold is not None      # only 'measured' targets have none
            met = bool(value <= threshold if op == '<=' else value >= threshold)
        out.append({'id': tid, 'target': text, 'op': op, 'threshold': threshold,
                    'value': value, 'met': met})
    return out


def _select(patterns: list[str] | None) -> list[str]:
    if not patterns:
        return list(CASE_NAMES)
    chosen = []
    for pat in patterns:
        hits = [n for n in CASE_NAMES if fnmatch.fnmatchcase(n, pat)]
        if not hits:
            from anc_suite.cli import CliError
            raise CliError(f'bench: no case matches {pat!r}; cases: {", ".join(CASE_NAMES)}')
        chosen += [h for h in hits if h not in chosen]
    return chosen


def _fmt(case: dict) -> str:
    name = case['name']
    if 'skipped' in case:
        return f'{name:24s} skipped: {case["skipped"]}'
    if 'error' in case:
        return f'{name:24s} ERROR: {case["error"]}'
    parts = []
    if case.get('us_per_sample') is not None:
        stat = 'mean' if 'timed_samples' not in case else 'median'
        parts.append(f'{case["us_per_sample"]:10.2f} us/sample ({stat})')
    for key, fmt in (('samples_per_s', '{:,.0f} samples/s'),
                     ('samples_per_s_whole_run', '{:,.0f} samples/s incl. warm-up'),
                     ('round_trips_per_s', '{:,.0f} round trips/s'),
                     ('late_fraction', 'late {:.3%}'), ('u_latency_p99_us', 'y->u p99 {:.0f} us'),
                     ('bare_clock_late_fraction', 'bare clock late {:.3%}'),
                     ('pingpong_late_fraction', 'ping-pong late {:.3%}'),
                     ('bag_complete', 'bag complete {}'), ('event_late_ticks_max',
                                                           'max late ticks after a change {}'),
                     ('realtime_factor', 'RT factor {:.0f}'),
                     ('median_s', 'median {:.2f} s'), ('max_s', 'max {:.2f} s'),
                     ('python_us_per_sample', 'ANC_KERNELS=python {:.2f} us/sample'),
                     ('ratio_vs_python', 'x{:.1f}'), ('cpu_ratio_vs_python', 'CPU x{:.1f}'),
                     ('outputs_identical', 'identical outputs {}'),
                     ('first_call_compile_s', 'compile {:.2f} s'),
                     ('first_call_cached_s', 'from the cache {:.2f} s'),
                     ('numba_import_s', 'numba import {:.2f} s')):
        if case.get(key) is not None:
            parts.append(fmt.format(case[key]))
    return f'{name:24s} ' + ', '.join(parts)


def run_bench(quick: bool = False, cases: list[str] | None = None, out=sys.stdout,
              settings: BenchSettings | None = None) -> dict:
    """Run the selected cases (default: all) and return the JSON document as a dict."""
    from threadpoolctl import threadpool_limits

    selected = _select(cases)
    s = settings or BenchSettings.make(quick)
    machine = machine_info()
    results: list[dict] = []
    t_start = time.monotonic()
    with threadpool_limits(limits=1):
        machine['blas_during_bench'] = [{'library': b['library'], 'num_threads': b['num_threads']}
                                        for b in machine_info()['blas']]
        for names, runner in GROUPS:
            wanted = [n for n in names if n in selected]
            if not wanted:
                continue
            load_before = load_average()
            try:
                group = runner(s)
            except SkipCase as exc:
                group = [{'name': n, 'us_per_sample': None, 'skipped': str(exc)} for n in names]
            except Exception as exc:  # noqa: BLE001 - a failing case is recorded, the rest still run
                tb = traceback.format_exc(limit=3)
                group = [{'name': n, 'us_per_sample': None,
                          'error': f'{type(exc).__name__}: {exc}', 'traceback': tb} for n in names]
            for case in group:
                case.setdefault('load_average_before', load_before)
                if case['name'] in wanted:
                    results.append(case)
                    print(_fmt(case), file=out, flush=True)
    machine['load_average_end'] = load_average()
    order = {n: i for i, n in enumerate(CASE_NAMES)}
    results.sort(key=lambda c: order[c['name']])
    doc = {'cases': results, 'targets': evaluate_targets(results), 'machine': machine,
           'settings': {'quick': s.quick, 'samples': s.samples, 'warmup': s.warmup,
                        'graph_samples': s.graph_samples, 'pingpong_round_trips': s.pingpong_round_trips,
                        'realtime_s': s.realtime_s, 'host_s': s.host_s,
                        'reference_s': s.reference_s, 'seed': s.seed, 'blas_threads': 1,
                        'statistic': 'median over timed samples; peers interleaved in blocks of 250'},
           'wall_time_s': round(time.monotonic() - t_start, 2),
           'command': 'anc bench' + (' --quick' if s.quick else '')}
    return doc


BEGIN_MARK = '<!-- bench:begin (generated by anc bench --markdown; do not edit by hand) -->'
END_MARK = '<!-- bench:end -->'


def _num(v, fmt='{:.2f}') -> str:
    return '—' if v is None else fmt.format(v)


def render_markdown(doc: dict) -> str:
    """The results table, targets and machine of one run, as Markdown (for docs/benchmarks.md)."""
    m = doc['machine']
    blas = ', '.join(f"{b.get('internal_api')} {b.get('version')} ({b.get('library')}, "
                     f"{b.get('num_threads')} threads by default)" for b in m.get('blas', [])) or 'unknown'
    lines = [f"Measured {m.get('date_utc')} with `{doc.get('command')}` at revision "
             f"`{m.get('git_revision')}` on: {m.get('cpu_model')}, {m.get('logical_cores')} logical cores "
             f"({m.get('usable_cores')} usable), {m.get('platform')}; Python {m.get('python')}, numpy "
             f"{m.get('numpy')}, scipy {m.get('scipy')}, padasip {m.get('padasip')}, rclpy {m.get('rclpy')}; "
             f"BLAS: {blas}; one BLAS thread during the bench"
             + (f"; environment {m['env']}" if m.get('env') else '') + '.',
             f"Load average (1, 5, 15 min) at start {m.get('load_average_start')}, at end "
             f"{m.get('load_average_end')}; wall time {doc.get('wall_time_s')} s.", '',
             '| case | median µs/sample | mean µs | p90 µs | max µs | other | notes |',
             '|---|---:|---:|---:|---:|---|---|']
    for c in doc['cases']:
        if 'skipped' in c or 'error' in c:
            note = ('skipped: ' + c['skipped']) if 'skipped' in c else ('error: ' + c['error'])
            lines.append(f"| `{c['name']}` | — | — | — | — | — | {note.replace('|', '/')} |")
            continue
        other = []
        if c.get('samples_per_s') is not None:
            other.append(f"{c['samples_per_s']:,.0f} samples/s")
        if c.get('samples_per_s_whole_run') is not None:
            other.append(f"{c['samples_per_s_whole_run']:,.0f} over the whole run incl. the first "
                         f"{c.get('warmup_samples', 0):,}")
        if c.get('round_trips_per_s') is not None:
            other.append(f"{c['round_trips_per_s']:,.0f} round trips/s")
        if c.get('late_fraction') is not None:
            live = c.get('ticks', 0) - c.get('held_ticks', 0)
            other.append(f"late fraction {c['late_fraction']:.3%} of {live} ticks")
        if c.get('realtime_factor') is not None and c.get('experiment') != 'isolator':
            other.append(f"real-time factor {c['realtime_factor']:.0f}")
        notes = []
        if c.get('params'):
            notes.append(', '.join(f'{k}={v}' for k, v in c['params'].items()
                                   if k not in ('model_source',)))
        if c.get('implementation'):
            notes.append(c['implementation'])
        if c.get('experiment') and c.get('rate_hz'):
            notes.append(f"{c['experiment']} plant at {c['rate_hz']} Hz for {c.get('duration_s')} s")
            if c.get('cpu_affinity'):
                notes.append(f"both processes on CPU {c['cpu_affinity'][0]}")
            if c.get('u_latency_p50_us') is not None:
                notes.append(f"y→u latency p50 {c['u_latency_p50_us']:.0f} µs")
            if c.get('bare_clock_late_fraction') is not None:
                notes.append(f"references: bare clock {c['bare_clock_late_fraction']:.3%}, "
                             f"cross-process ping-pong {c['pingpong_late_fraction']:.3%} late")
            if c.get('u_latency_p99_us') is not None:
                notes.append(f"y→u latency p99 {c['u_latency_p99_us']:.0f} µs")
            if c.get('bag_complete') is not None:
                notes.append('bag: every index once' if c['bag_complete'] else '**bag incomplete**')
            if c.get('late_runs') is not None:
                notes.append(f"{c['late_runs']} runs of late ticks (longest {c['late_run_max']}), "
                             f"{c.get('clock_overruns', 0)} clock overruns")
        lines.append(f"| `{c['name']}` | {_num(c.get('us_per_sample'))} | {_num(c.get('mean_us'))} | "
                     f"{_num(c.get('p90_us'))} | {_num(c.get('max_us'), '{:.0f}')} | "
                     f"{'; '.join(other) or '—'} | {'; '.join(notes).replace('|', '/')} |")
    lines += ['', 'Per-sample cases: median of individually timed samples; `graph-isolator-str`: wall time / '
              'samples after a warm-up (mean); `rclpy-pingpong`: median round trip.',
              '', '| target | measured | met |', '|---|---:|---|']
    for t in doc['targets']:
        met = {True: 'yes', False: '**no**', None: 'not measured'}[t['met']]
        lines.append(f"| {t['target']} | {_num(t['value'], '{:.4g}')} | {met} |")
    return '\n'.join(lines) + '\n'


def write_markdown(doc: dict, path: Path) -> None:
    """Replace the generated block of ``path`` (between the bench markers), or create the file."""
    block = f'{BEGIN_MARK}\n{render_markdown(doc)}{END_MARK}'
    text = path.read_text(encoding='utf-8') if path.exists() else ''
    if BEGIN_MARK in text and END_MARK in text:
        head, rest = text.split(BEGIN_MARK, 1)
        text = head + block + rest.split(END_MARK, 1)[1]
    else:
        text = (text.rstrip() + '\n\n' if text else '# Benchmarks\n\n') + block + '\n'
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding='utf-8')


def _cmd(args) -> int:
    if args.list:
        for name in CASE_NAMES:
            print(name)
        return 0
    doc = run_bench(quick=args.quick, cases=args.case)
    if args.case:
        doc['command'] += ''.join(f" --case '{c}'" for c in args.case)
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc['command'] += f' --json {args.json}'
        path.write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    if args.markdown:
        doc['command'] += f' --markdown {args.markdown}'
        write_markdown(doc, Path(args.markdown))
    la = doc['machine'].get('load_average_start') or [0.0]
    if la[0] > 0.5 * (doc['machine'].get('usable_cores') or 1):
        print(f'note: the machine was busy (1-min load average {la[0]} on '
              f'{doc["machine"].get("usable_cores")} cores): figures are pessimistic')
    measured = [t for t in doc['targets'] if t['met'] is not None]
    met = sum(1 for t in measured if t['met'])
    print(f'targets met: {met}/{len(measured)} measured ({len(doc["targets"])} in all); '
          f'load average {doc["machine"]["load_average_start"]} -> {doc["machine"]["load_average_end"]}')
    for t in doc['targets']:
        if t['met'] is False:
            shown = 'nothing' if t['value'] is None else f'{t["value"]:.4g}'
            print(f'  NOT MET: {t["target"]} (measured {shown})')
    for f in (args.json, args.markdown):
        if f:
            print(f'wrote {f}')
    return 1 if any('error' in c for c in doc['cases']) else 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        'bench', help='run the benchmark suite (docs/benchmarks.md)',
        description='Benchmarks: per-sample cost of the estimators and controllers (against numpy and '
                    'padasip peers), node-graph throughput against an rclpy ping-pong, and realtime '
                    'late fractions across processes. Exit status 1 if a case failed.')
    p.add_argument('--quick', action='store_true',
                   help='fewer samples and 2 s realtime runs (a smoke test, not figures to quote)')
    p.add_argument('--json', metavar='FILE', help='write the results as JSON to FILE')
    p.add_argument('--markdown', metavar='FILE',
                   help='write the results table into FILE (docs/benchmarks.md: replaces its block)')
    p.add_argument('--case', action='append', metavar='PATTERN',
                   help='run only the cases matching this glob (repeatable); see --list')
    p.add_argument('--list', action='store_true', help='list the case names and exit')
    p.set_defaults(func=_cmd)
