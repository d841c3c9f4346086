"""``anc study``: every run, the metrics, the report, from one command."""
from __future__ import annotations

import json
import shutil
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from anc_compose.registry import CONTROLLERS
from anc_suite.study.aggregate import _aggregate, _sensitivity_rows, comparisons, floor_errors
from anc_suite.study.figures import _figures, _scenario_figures
from anc_suite.study.graph_runs import _metrics_from_bags, _quiet_nodes, _reference_from_bag, _run_recorded
from anc_suite.study.measures import model_every, model_metrics
from anc_suite.study.report import _report, update_readme
from anc_suite.study.runs import (
    CONVERGED_RULE,
    DEFAULT_SEEDS,
    DIVERGED_RULE,
    FLOOR_RULE,
    QUICK_SAMPLES,
    RUNS,
    SAMPLES,
    SCENARIO_SEEDS,
    VERDICT_RULE,
    _config,
    _overrides,
    _plant_of,
)
from anc_suite.study.seeds import _job_runner, _scenarios_of, _seed_jobs
from anc_suite.study.tables import results_table

__all__ = ['run_study', 'register']



def run_study(out: Path, *, quick: bool = False, seeds: int = 10, runs=None, quiet: bool = False,
              scheduler: str | None = None, workers: int | None = None,
              sensitivity: bool = True, scenarios: bool = True) -> dict:
    """Run the study into ``out``; returns the ``study.json`` document.

    Seed 1 of every run goes through the node graph and is recorded to a bag (figures and the
    seed-1 fields come from the bags). Seeds 2 … ``seeds`` shift the plant's and the dither's
    seeds by 1 … seeds − 1 and run in-process (:func:`anc_compose.simulate`, sample for sample
    identical to the graph) as independent jobs: on ``workers`` local processes, or on the Dask
    cluster at ``scheduler``. They run while the graph runs. ``sensitivity`` adds the STR
    sensitivity grid (isolator, in-process, every seed); ``scenarios`` the non-stationary runs
    of :mod:`anc_suite.study.scenarios` whose base runs are among ``runs`` (in-process, every seed;
    ``doc['scenarios']``).
    """
    from anc_control.blas import single_blas_thread

    with single_blas_thread():          # beside the seed workers (see seeds.run_seed_group)
        return _run_study(out, quick, seeds, runs, quiet, scheduler, workers, sensitivity,
                          scenarios)


def _run_study(out, quick, seeds, runs, quiet, scheduler, workers, sensitivity,
               scenarios) -> dict:
    _quiet_nodes()
    out = Path(out)
    bags = out / 'bags'
    figures = out / 'figures'
    for d in (bags, figures):
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
    specs = [s for s in RUNS if runs is None or s.id in runs]
    samples = QUICK_SAMPLES if quick else SAMPLES
    started = time.perf_counter()
    sensitivity = sensitivity and any(s.id == 'isolator/str' for s in specs)
    scens = _scenarios_of(specs) if scenarios else []
    jobs = _seed_jobs(specs, samples, seeds, sensitivity, scens, quick)
    runner = _job_runner(scheduler, workers) if jobs else None
    try:
        # longest first: the last jobs to finish are short ones, so the workers end together
        ordered = sorted(jobs, key=_job_cost, reverse=True)
        futures = [runner.submit(job) for job in ordered] if runner is not None else []
        per_seed, arrays = _graph_runs(specs, samples, out, quiet)
        graph_s = time.perf_counter() - started
        if futures:
            assert runner is not None
            wait0 = time.perf_counter()
            for fut in futures:
                for item in runner.result(fut):
                    per_seed[(item['key'], item['seed'])] = item['metrics']
            if not quiet:
                sys.stderr.write(f'{"seeds 2-" + str(seeds) + " (simulate)":34s} {len(jobs)} jobs on '
                                 f'{runner.where}; waited {time.perf_counter() - wait0:.1f} s after '
                                 f'the graph runs ({graph_s:.1f} s)\n')
    finally:
        if runner is not None:
            runner.close()
    from anc_suite.study.scenarios import RECONVERGENCE_RULE, scenario_rows

    rows = _aggregate(specs, per_seed, seeds)
    curves = {k: m.pop('curve') for (k, s), m in per_seed.items() if 'curve' in m}
    sens_rows = _sensitivity_rows(per_seed, seeds, rows) if sensitivity else []
    doc = {'start': _start(specs, samples),
           'errors': floor_errors(rows) + floor_errors(sens_rows),
           'runs': rows,
           'comparisons': comparisons(rows),
           'str_sensitivity': sens_rows,
           'scenarios': scenario_rows(per_seed, seeds, quick),
           'quick': quick, 'seeds': seeds,
           'seed_rule': ('seed i (1 … N) shifts every seed of the configuration by i − 1 together: '
                         'the plant\'s noise/disturbance seed, the dither node\'s and the controller '
                         'cores\' own (internal dither, second dither); seed 1 = the configuration\'s '
                         'seeds, run through the node graph; seeds 2 … N in-process '
                         '(anc_compose.simulate)'),
           'diverged_rule': DIVERGED_RULE, 'converged_rule': CONVERGED_RULE, 'floor_rule': FLOOR_RULE,
           'verdict_rule': VERDICT_RULE, 'reconvergence_rule': RECONVERGENCE_RULE,
           'created': datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
           'elapsed_s': round(time.perf_counter() - started, 1),
           'command': ('anc study' + (' --quick' if quick else '')
                       + (f' --seeds {seeds}' if seeds != DEFAULT_SEEDS else ''))}
    figs = _figures(doc, arrays, figures)
    figs.update(_scenario_figures(doc, curves, figures))
    (out / 'study.json').write_text(json.dumps(doc, indent=2, allow_nan=True) + '\n', encoding='utf-8')
    (out / 'report.md').write_text(_report(doc, figs, out), encoding='utf-8')
    (out / 'table.md').write_text(results_table(doc) + '\n', encoding='utf-8')
    return doc



def _start(specs, samples: dict) -> str:
    """How the study's plants start: 'rest' (plant at rest, the disturbance switched on at
    k = 0, as the paper), 'steady' (every plant in its periodic steady state) or 'mixed'."""
    steady = {bool(_plant_of(_config(s.plant, s.controller, samples[s.plant],
                                     s.overrides)).params['steady_start']) for s in specs}
    return 'mixed' if len(steady) > 1 else ('steady' if steady == {True} else 'rest')


def _job_cost(job: dict) -> int:
    """A seed job's relative CPU cost: its samples, a run of a controller that takes the dither
    counted twice (about its cost per sample against the STR's)."""
    n = int(job['samples'])
    return sum(int(r.get('samples', n)) * (2 if _dithered(r['controller']) else 1)
               for r in job['runs'])


def _dithered(kind: str) -> bool:
    return kind in CONTROLLERS and CONTROLLERS[kind].dither

def _graph_runs(specs, samples: dict, out: Path, quiet: bool) -> tuple[dict, dict]:
    """Seed 1 of every run (and one uncontrolled run per plant) through the node graph, each
    recorded to ``out/bags``; returns the seed-1 metrics by ``(run id, 0)`` and the arrays of
    the figures by run id."""
    bags = out / 'bags'
    per_seed: dict[tuple, dict] = {}
    arrays: dict[str, dict] = {}
    for plant in dict.fromkeys(s.plant for s in specs):
        n = samples[plant]
        ref_bag = bags / f'{plant}-uncontrolled'
        _run_recorded(f'{plant}/uncontrolled', plant, 'none', n, _overrides(plant, {}, 0),
                      ref_bag, quiet)
        y_ref = _reference_from_bag(ref_bag, n)
        for spec in (s for s in specs if s.plant == plant):
            overrides = _overrides(plant, spec.overrides, 0)
            overrides.setdefault('plant', {})['actuation_topic'] = CONTROLLERS[spec.controller].topic
            bag = bags / spec.slug
            every = model_every(n) if CONTROLLERS[spec.controller].loop_model else None
            ends: dict = {}
            rate, models = _run_recorded(spec.id, plant, spec.controller, n, overrides, bag, quiet,
                                         every, ends)
            cfg = _config(plant, spec.controller, n, overrides)
            metrics, arr = _metrics_from_bags(spec, cfg, bag, y_ref, ends)
            metrics.update(samples_per_s=rate, bag=str(bag.relative_to(out)))
            per_seed[(spec.id, 0)] = metrics
            if models:
                per_seed[(spec.id, 'model')] = model_metrics(cfg, models)
            arrays[spec.id] = arr
    return per_seed, arrays


def register(sub) -> None:
    p = sub.add_parser('study', help='run the paper\'s comparison through the node graph')
    p.add_argument('--quick', action='store_true', help='shortened runs (every run id kept), for CI')
    p.add_argument('--out', default='results', help='output directory (default: results)')
    p.add_argument('--json', default=None, help='also write study.json to this file')
    p.add_argument('--seeds', type=int, default=None,
                   help=f'seeds per run (default {DEFAULT_SEEDS}, --scenarios: {SCENARIO_SEEDS}; seed 1 '
                        'through the node graph, the others in-process; mean and 95 %% interval '
                        'reported)')
    p.add_argument('--scenarios', action='store_true',
                   help='run the scenario study instead (the scenarios x the configurations of '
                        'config/scenarios.yaml; in-process; writes scenarios.json and its '
                        'section of report.md)')
    p.add_argument('--multichannel', action='store_true',
                   help='run the multichannel row instead (the 4 x 4 room under the multichannel '
                        'FxLMS, seeds in-process; writes multichannel.json and multichannel.md)')
    p.add_argument('--scenario', action='append', default=None, metavar='NAME',
                   help='the scenario study on this scenario only (repeatable; implies --scenarios)')
    p.add_argument('--workers', type=int, default=None,
                   help='local processes for the in-process seeds (default: the CPUs available)')
    p.add_argument('--scheduler', default=None, metavar='ADDRESS',
                   help='run the in-process seeds on the Dask distributed cluster at ADDRESS')
    p.add_argument('--no-sensitivity', action='store_true',
                   help='skip the STR sensitivity grid (noise_std x u limits)')
    p.add_argument('--no-scenarios', action='store_true',
                   help='skip the non-stationary runs (the disturbance changes mid-run)')
    p.add_argument('--run', action='append', default=None, metavar='ID',
                   help='only this run id (repeatable); default all')
    p.add_argument('--update-readme', default=None, metavar='README',
                   help='replace the results table between the study markers of this README')
    p.set_defaults(func=_main)


def _main(args) -> int:
    from anc_suite.cli import CliError

    if args.seeds is not None and args.seeds < 1:
        raise CliError('--seeds must be >= 1')
    if args.scenarios or args.scenario:
        return _scenario_main(args)
    if args.multichannel:
        return _multichannel_main(args)
    args.seeds = args.seeds or DEFAULT_SEEDS
    known = {s.id for s in RUNS}
    for r in args.run or []:
        if r not in known:
            raise CliError(f'unknown run id {r!r}; known: {", ".join(sorted(known))}')
    out = Path(args.out)
    if args.workers is not None and args.workers < 1:
        raise CliError('--workers must be >= 1')
    if args.scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise CliError('--scheduler needs the `distributed` package (requirements.txt)') from None
    doc = run_study(out, quick=args.quick, seeds=args.seeds, runs=args.run, workers=args.workers,
                    scheduler=args.scheduler, sensitivity=not args.no_sensitivity,
                    scenarios=not args.no_scenarios)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    if args.update_readme:
        update_readme(Path(args.update_readme), doc)
    print(results_table(doc))
    print(f'\nreport: {out / "report.md"}  figures: {out / "figures"}  json: {out / "study.json"}')
    return 0


def _scenario_main(args) -> int:
    from anc_plants.scenarios import SCENARIO_NAMES
    from anc_suite.cli import CliError
    from anc_suite.study.scenario_report import scenario_study_table
    from anc_suite.study.scenario_study import run_scenario_study

    for name in args.scenario or []:
        if name not in SCENARIO_NAMES:
            raise CliError(f'unknown scenario {name!r}; known: {", ".join(SCENARIO_NAMES)}')
    _side_study_args(args, '--scenarios')
    out = Path(args.out)
    doc = run_scenario_study(out, seeds=args.seeds or SCENARIO_SEEDS, scenarios=args.scenario,
                             quick=args.quick, workers=args.workers, scheduler=args.scheduler)
    for plant in dict.fromkeys(r['plant'] for r in doc['rows']):
        print(f'{plant}\n{scenario_study_table(doc, plant)}\n')
    print(f'report: {out / "report.md"}  json: {out / "scenarios.json"}')
    return 0


def _multichannel_main(args) -> int:
    from anc_suite.study.multichannel import room_table, run_multichannel_study

    _side_study_args(args, '--multichannel')
    out = Path(args.out)
    doc = run_multichannel_study(out, seeds=args.seeds or DEFAULT_SEEDS, quick=args.quick,
                                 workers=args.workers, scheduler=args.scheduler)
    print(room_table(doc))
    print(f'\nreport: {out / "multichannel.md"}  json: {out / "multichannel.json"}')
    return 0


def _side_study_args(args, flag: str) -> None:
    """The checks of a study beside the nominal one (``flag``): no ``--run``, ``--workers`` >= 1."""
    from anc_suite.cli import CliError

    if args.run:
        raise CliError(f'--run selects runs of the nominal study, not of {flag}')
    if args.workers is not None and args.workers < 1:
        raise CliError('--workers must be >= 1')
