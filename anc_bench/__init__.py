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

The cases and their runners are :mod:`anc_bench.groups`, the targets :mod:`anc_bench.targets`,
the console lines and the Markdown block :mod:`anc_bench.report`. A case whose component is
unavailable (e.g. rclpy) records ``"skipped"`` with the reason, a case that fails records
``"error"``; neither ever carries a number. The JSON also holds the machine (CPU, cores,
BLAS and its threads, versions, load average at start and end) and every target with whether it
was met.
"""
from __future__ import annotations

import fnmatch
import json
import sys
import time
import traceback
from pathlib import Path

from anc_bench.cases import BenchSettings
from anc_bench.groups import CASE_NAMES, GROUPS
from anc_bench.report import case_line, write_markdown
from anc_bench.targets import TARGETS, evaluate_targets
from anc_bench.timing import SkipCase, load_average, machine_info

__all__ = ['CASE_NAMES', 'TARGETS', 'register', 'run_bench', 'evaluate_targets']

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
                    print(case_line(case), file=out, flush=True)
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
