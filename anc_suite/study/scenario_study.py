"""``anc study --scenarios``: the scenarios of ``config/scenarios.yaml`` × the controllers.

Each plant of the paper runs its nominal run (the configuration file's settings) up to the
scenario onset k0 (the end of the study's nominal run: the controllers have converged), then
every scenario of the plant from there (:mod:`anc_plants.scenarios`). The controllers:

* ``str`` — the STR, adapting throughout; ``pdc-B`` — the PDC, online FxLMS, dither scheme B;
  ``fxlms`` — the feedforward FxLMS on the plant's reference ``plant/x``;
* ``fixed`` — the PDC-B frozen at the end of its nominal run (``freeze`` on two samples before
  the first changed output; it holds its plant model, its disturbance-model filter and its FIR
  weights): a narrowband design made on the nominal plant;
* ``fixed-str`` — the STR frozen the same way (its minimum-variance law on the nominal model).

The nominal part before the onset is the same for every scenario, so each seed of a controller
runs it once and branches there (:class:`anc_compose.simulate.Lockstep`): the branch with
scenario X is the run that starts with ``scenario: X`` (test_scenarios.py checks it against
:func:`anc_compose.simulate`, and that run against the node graph). The seeds run as jobs of the
study's job runner (:mod:`anc_suite.study.jobs`).
"""
from __future__ import annotations

import json
import math
import sys
import time
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path

import numpy as np

from anc_compose.experiment import EXPERIMENTS
from anc_suite.study.runs import QUICK_SAMPLES, SAMPLES, SCENARIO_SEEDS
from anc_suite.study.scenario_configs import CONTROLLERS, FROZEN_OF, JUDGED

__all__ = ['CONTROLLERS', 'FROZEN_OF', 'JUDGED', 'FAMILIES', 'ROW_FIELDS', 'scenario_job',
           'seed_metrics', 'rows', 'run_scenario_study', 'RECONVERGENCE', 'PEAK_RULE']

def _families() -> dict:
    """The configurations that share a nominal part — one registry controller with the same
    section settings (an adapting configuration and its frozen copies) — by the name of the
    first of them."""
    groups: dict = {}
    for name, (kind, sections, _frozen) in CONTROLLERS.items():
        key = (kind, repr(sorted((k, sorted(v.items())) for k, v in sections.items())))
        groups.setdefault(key, []).append(name)
    return {'none': ('none',), **{names[0]: tuple(names) for names in groups.values()}}


#: the runs that share a nominal part: one job per (plant, seed, family)
FAMILIES = _families()

#: the fields of every row of results/scenarios.json, in order
ROW_FIELDS = ('scenario', 'plant', 'controller', 'seeds', 'db_before_mean', 'db_after_mean',
              'db_after_ci95', 'y_rms_before_mean', 'y_rms_after_mean', 'reconvergence_s',
              'peak_excursion', 'diverged', 'model_error_db_mean', 'aux_rms_mean', 'actions')

#: the controllers' counters of their adaptive actions, counted after the change (a row's
#: ``actions``: their sum over the seeds, those the controller has)
ACTIONS = ('supervisor_trips', 'supervisor_restarts', 'supervisor_dropped', 'sign_flips',
           'tone_track_jumps', 'change_resets')

#: the final fraction of the post-change segment the "after" figures are measured over
AFTER_FRACTION = 0.25
#: the fraction of the nominal part before the onset the "before" figures are measured over
BEFORE_FRACTION = 0.1
#: the quick form (CI): samples before the onset and after it, per plant: the plant's quick
#: study length, then half of it
QUICK = {p: (n, n // 2) for p, n in QUICK_SAMPLES.items()}

RECONVERGENCE = ('re-convergence time = from the change to the start of the first running window '
                 '(windows laid from the change on) whose attenuation is within 1 dB of the '
                 'after-change attenuation, when the post-change curve has flattened (the study\'s '
                 'converged rule); mean over the seeds that re-converged, "—" when none did')
PEAK_RULE = ('peak excursion = the largest rms of y over one running window after the change, '
             'in dB against y\'s rms before the change (mean over the seeds)')


def _family_of(controller: str) -> str:
    return next(f for f, names in FAMILIES.items() if controller in names)


def _lengths(plant: str, quick: bool) -> tuple[int, int, float]:
    """(k0, samples, dt) of a plant's scenario runs."""
    from anc_plants import plant_class
    from anc_plants.scenarios import load_scenarios, onset_sample

    dt = float(plant_class(plant).dt)
    if quick:
        k0, after = QUICK[plant]
        return k0, k0 + after, dt
    block = load_scenarios()[plant]
    k0 = onset_sample(block['onset_s'], dt)
    return k0, k0 + int(round(float(block['after_s']) / dt)), dt


def _study_sections(kind: str) -> dict:
    """The scenario study's settings of controller ``kind`` (``study.settings`` of
    config/scenarios.yaml)."""
    from anc_plants.scenarios import load_scenarios

    return dict(((load_scenarios().get('study') or {}).get('settings') or {}).get(kind) or {})


@lru_cache(maxsize=None)
def window_of(plant: str, samples: int) -> int:
    """The running-attenuation window: the study's (4 periods, at least samples / 100)."""
    from anc_compose.simulate import resolve_config
    from anc_suite.study.runs import _plant_of

    p = _plant_of(resolve_config({'experiment': plant, 'controller': 'none', 'samples': 10}))
    return max(int(p.period_samples) * 4, samples // 100, 1)


def scenario_job(job: dict) -> dict:
    """:func:`_scenario_job` with one BLAS thread (as :func:`anc_compose.simulate`): the jobs
    are the parallelism."""
    from anc_control.blas import single_blas_thread

    with single_blas_thread():
        return _scenario_job(job)


def _scenario_job(job: dict) -> dict:
    """One seed of one family of controllers on one plant, every scenario of ``job``.

    ``job`` = ``{'plant', 'seed' (0-based), 'family', 'scenarios', 'quick'}``. Returns
    ``{'plant', 'seed', 'family', 'k0', 'samples', 'runs': {(scenario, controller): {'y':
    y[k0 − before:], 'finite': bool}}}``: only the part the metrics and figures need. A pure
    function of ``job``."""
    from anc_compose.simulate import Lockstep, resolve_config
    from anc_suite.study.runs import _overrides

    cpu0 = time.process_time()
    plant, seed, fam = job['plant'], int(job['seed']), job['family']
    k0, n, dt = _lengths(plant, bool(job['quick']))
    onset = k0 * dt
    first = max(0, k0 - int(round(BEFORE_FRACTION * k0)))
    out: dict = {'plant': plant, 'seed': seed, 'family': fam, 'k0': k0, 'samples': n,
                 'first': first, 'runs': {}}
    kind, sections, _ = CONTROLLERS[FAMILIES[fam][0]] if fam != 'none' else ('none', {}, False)
    sections = {name: dict(v) for name, v in sections.items()}
    if kind != 'none':
        sections.setdefault(kind, {}).update(_study_sections(kind))
    over = _overrides(plant, sections, seed)
    over.setdefault('plant', {})['scenario_onset_s'] = onset
    base = Lockstep(resolve_config({'experiment': plant, 'controller': kind, 'samples': n,
                                    **over}))
    base.advance(k0 - 2)
    pre = _action_counts(base.ctrl)
    for scen in job['scenarios']:
        for name in FAMILIES[fam]:
            run = base.branch()
            run.plant.select_scenario(scen, onset)
            if name != 'none' and CONTROLLERS[name][2]:
                assert run.ctrl is not None
                run.ctrl.configure(freeze=True)
            run.advance(n)
            out['runs'][(scen, name)] = {
                'y': run.y[first:].copy(),
                'finite': bool(np.isfinite(run.y).all() and np.isfinite(run.u).all()),
                **_run_extras(run, k0, pre)}
    out['cpu_s'] = time.process_time() - cpu0
    return out


def _action_counts(ctrl) -> dict:
    """The :data:`ACTIONS` counters the controller has, now."""
    diag = ctrl.diagnostics() if ctrl is not None and hasattr(ctrl, 'diagnostics') else {}
    return {k: int(diag[k]) for k in ACTIONS if k in diag}


def model_error_db(ctrl, plant) -> float | None:
    """The controller's secondary-path model against the plant's u → y response at the
    controller's own tone estimate, 10·log10(|Ŝ − S|² / |S|²) (dB; None for a controller
    without such a model, or a plant without a response, or no tone estimate)."""
    if not (hasattr(ctrl, 'model_at_tone') and hasattr(plant, 'frequency_response')):
        return None
    w, gain, phase = ctrl.model_at_tone()
    if not all(math.isfinite(v) for v in (w, gain, phase)):
        return None
    s = complex(plant.frequency_response(w / (2.0 * math.pi * plant.dt))[0])
    model = gain * complex(math.cos(math.radians(phase)), math.sin(math.radians(phase)))
    err = abs(model - s) ** 2 / abs(s) ** 2 if abs(s) > 0.0 else math.inf
    return float(10.0 * math.log10(err)) if 0.0 < err < math.inf else None


def _run_extras(run, k0: int, pre: dict) -> dict:
    """Of one run after its change: the actions the controller took (its :data:`ACTIONS`
    counters' increase), the rms of what it added to its own output (the dither and probes:
    the commanded u less c), and its model's error at the tone at the end."""
    end = _action_counts(run.ctrl)
    seg = slice(k0, run.k)
    aux = run.u_cmd[seg] - run.c[seg]
    return {'actions': {k: v - pre.get(k, 0) for k, v in end.items()},
            'aux_rms': float(np.sqrt(np.mean(aux * aux))) if aux.size else math.nan,
            'model_error_db': model_error_db(run.ctrl, run.plant)}


def seed_metrics(y_ref, y, finite: bool, k0: int, window: int, dt: float) -> dict:
    """The figures of one seed: ``y_ref``, ``y`` start ``k0_rel`` samples before the change
    (the before window) — passed as the arrays from the before window on, with ``k0`` their
    index of the change."""
    from anc_control.metrics import attenuation_db, reconvergence, rms, running_attenuation_db

    y_ref = np.asarray(y_ref, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    pre_ref, pre = y_ref[:k0], y[:k0]
    post_ref, post = y_ref[k0:], y[k0:]
    n_after = post.size
    tail = max(1, int(round(AFTER_FRACTION * n_after)))
    y_before = rms(pre)
    y_after = rms(post[-tail:])
    diverged = (not finite or not math.isfinite(y_after)
                or y_after >= rms(post_ref[-tail:]) or y_before >= rms(pre_ref))
    db_before = float(20.0 * math.log10(rms(pre_ref) / y_before)) if y_before > 0 else math.nan
    db_after = attenuation_db(post_ref, post, AFTER_FRACTION)
    _c, db_run = running_attenuation_db(post_ref, post, window)
    rec = reconvergence(db_run, db_after, window, n_after)
    count = n_after // window
    win_rms = np.sqrt(np.mean(post[:count * window].reshape(count, window) ** 2, axis=1))
    peak = float(20.0 * math.log10(float(np.max(win_rms)) / y_before)) if count and y_before > 0 \
        else math.nan
    return {'db_before': db_before, 'db_after': float(db_after), 'y_rms_before': float(y_before),
            'y_rms_after': float(y_after), 'peak_excursion': peak, 'diverged': bool(diverged),
            'reconvergence_s': (rec['samples'] * dt if rec['reconverged'] and not diverged
                                else None)}


def _mean(values) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _r(v, digits: int = 4):
    return None if v is None or not math.isfinite(v) else round(float(v), digits)


def _sum_actions(ms: list) -> dict:
    """The :data:`ACTIONS` counters summed over every seed (diverged ones too: what the
    controller did is counted either way)."""
    out: dict = {}
    for m in ms:
        for k, v in (m.get('actions') or {}).items():
            out[k] = out.get(k, 0) + int(v)
    return out


def rows(per_seed: dict, seeds: int) -> list[dict]:
    """The rows of results/scenarios.json from ``per_seed[(plant, scenario, controller)]`` = the
    list of :func:`seed_metrics` over the seeds (diverged seeds counted, never averaged)."""
    from anc_control.stats import mean_ci

    out = []
    for (plant, scen, ctrl), ms in per_seed.items():
        ok = [m for m in ms if not m['diverged']]
        after = [m['db_after'] for m in ok if math.isfinite(m['db_after'])]
        mean_after, ci = mean_ci(after)
        row = {'scenario': scen, 'plant': plant, 'controller': ctrl, 'seeds': len(ms),
               'db_before_mean': _r(_mean(m['db_before'] for m in ok)),
               'db_after_mean': _r(mean_after),
               'db_after_ci95': [_r(ci[0]), _r(ci[1])],
               'y_rms_before_mean': _r(_mean(m['y_rms_before'] for m in ok), 6),
               'y_rms_after_mean': _r(_mean(m['y_rms_after'] for m in ok), 6),
               'reconvergence_s': _r(_mean(m['reconvergence_s'] for m in ok)),
               'peak_excursion': _r(_mean(m['peak_excursion'] for m in ok)),
               'diverged': sum(1 for m in ms if m['diverged']),
               'model_error_db_mean': _r(_mean(m.get('model_error_db') for m in ok), 2),
               'aux_rms_mean': _r(_mean(m.get('aux_rms') for m in ok), 6),
               'actions': _sum_actions(ms)}
        assert tuple(row) == ROW_FIELDS
        out.append(row)
    return out


def _jobs(plants, scenarios, seeds: int, quick: bool) -> list[dict]:
    jobs = [{'plant': p, 'seed': s, 'family': f, 'scenarios': list(scenarios), 'quick': quick}
            for p in plants for s in range(seeds) for f in FAMILIES]
    from anc_compose.registry import job_cost

    # a plant's relative cost: its study length
    def kind(fam: str) -> str:
        return 'none' if fam == 'none' else CONTROLLERS[FAMILIES[fam][0]][0]

    return sorted(jobs, key=lambda j: job_cost(kind(j['family'])) * SAMPLES.get(j['plant'], 1),
                  reverse=True)


def _collect(results: list[dict], seeds: int) -> tuple[dict, dict, dict]:
    """Per-seed metrics, the mean running attenuation curves (figure) and the uncontrolled
    level change of each scenario, from the jobs' results."""
    from anc_control.metrics import rms, running_attenuation_db

    by = {(r['plant'], r['seed'], r['family']): r for r in results}
    per_seed: dict = {}
    curves: dict = {}
    plain: dict = {}
    for (plant, seed, fam), res in sorted(by.items()):
        if fam == 'none':
            continue
        ref = by[(plant, seed, 'none')]
        k0, first, n = res['k0'], res['first'], res['samples']
        dt = _lengths(plant, False)[2]
        window = window_of(plant, n)
        for (scen, ctrl), run in res['runs'].items():
            y_ref = ref['runs'][(scen, 'none')]['y']
            m = seed_metrics(y_ref, run['y'], run['finite'], k0 - first, window, dt)
            m.update({k: run[k] for k in ('actions', 'aux_rms', 'model_error_db') if k in run})
            per_seed.setdefault((plant, scen, ctrl), []).append(m)
            if not m['diverged']:
                c, db = running_attenuation_db(y_ref, run['y'], window)
                curves.setdefault((plant, scen, ctrl), []).append(((c + first) * dt, db))
            if (plant, scen) not in plain:
                pre, post = y_ref[:k0 - first], y_ref[k0 - first:]
                tail = post[-max(1, int(round(AFTER_FRACTION * post.size))):]
                plain[(plant, scen)] = {'uncontrolled_change_db': 20 * math.log10(rms(tail) / rms(pre)),
                                        'change_s': k0 * dt, 'window': window}
    order = {p: i for i, p in enumerate(EXPERIMENTS)}
    from anc_plants.scenarios import SCENARIO_NAMES

    ctrl_order = list(CONTROLLERS)

    def key(k):
        return order.get(k[0], 9), SCENARIO_NAMES.index(k[1]), ctrl_order.index(k[2])

    per_seed = {k: per_seed[k] for k in sorted(per_seed, key=key)}
    return per_seed, curves, plain


def run_scenario_study(out: Path, *, seeds: int = SCENARIO_SEEDS, scenarios=None, plants=None,
                       quick: bool = False, workers: int | None = None,
                       scheduler: str | None = None, quiet: bool = False) -> dict:
    """Run the scenario study into ``out``: ``scenarios.json`` (the rows), ``scenario_study.json``
    (rows, per-seed figures, rules), figures, and its section of ``report.md``."""
    from anc_plants.scenarios import SCENARIO_NAMES
    from anc_suite.study.jobs import job_runner
    from anc_suite.study.scenario_report import scenario_study_figures, write_scenario_study_section

    started = time.perf_counter()
    out = Path(out)
    figures = out / 'figures-scenarios'        # `anc study` clears out/figures
    figures.mkdir(parents=True, exist_ok=True)
    scenarios = list(scenarios or SCENARIO_NAMES)
    plants = list(plants or EXPERIMENTS)
    jobs = _jobs(plants, scenarios, seeds, quick)
    # no graph runs alongside: the workers keep the caller's priority
    with job_runner(scenario_job, scheduler, workers) as runner:
        futures = [runner.submit(j) for j in jobs]
        results = [runner.result(f) for f in futures]
        where = runner.where
    per_seed, curves, plain = _collect(results, seeds)
    table = rows(per_seed, seeds)
    elapsed = round(time.perf_counter() - started, 1)
    command = ('anc study --scenarios' + (' --quick' if quick else '')
               + (f' --seeds {seeds}' if seeds != SCENARIO_SEEDS else '')
               + ''.join(f' --scenario {s}' for s in scenarios if len(scenarios) < len(SCENARIO_NAMES)))
    doc = {'rows': table, 'seeds': seeds, 'quick': quick, 'command': command,
           'seed_rule': ('seed i (1 … N) shifts every seed of the configuration by i − 1 together: '
                         'the plant\'s, the dither node\'s and the controller cores\' own'),
           'elapsed_s': elapsed, 'where': where,
           'cpu_s': round(sum(r['cpu_s'] for r in results), 1),
           'created': datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
           'uncontrolled': [{'plant': p, 'scenario': s, **v} for (p, s), v in plain.items()],
           'per_seed': [{'plant': p, 'scenario': s, 'controller': c,
                         'seeds': [{k: (_r(v) if isinstance(v, float) else v) for k, v in m.items()}
                                   for m in ms]} for (p, s, c), ms in per_seed.items()],
           'reconvergence_rule': RECONVERGENCE, 'peak_rule': PEAK_RULE,
           'after_fraction': AFTER_FRACTION, 'before_fraction': BEFORE_FRACTION}
    doc['figures'] = scenario_study_figures(doc, curves, figures)
    (out / 'scenarios.json').write_text(json.dumps(table, indent=2) + '\n', encoding='utf-8')
    (out / 'scenario_study.json').write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    write_scenario_study_section(out, doc)
    if not quiet:
        sys.stderr.write(f'scenario study: {len(jobs)} jobs on {where}, {elapsed} s\n')
    return doc
