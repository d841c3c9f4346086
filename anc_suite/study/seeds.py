"""The study's seeds 2 … N (and the sensitivity grid and the scenarios) as jobs: in-process runs
grouped per plant and seed, for local processes or a Dask cluster."""
from __future__ import annotations

import json

import numpy as np

from anc_compose.experiment import load_experiment
from anc_compose.registry import CONTROLLERS
from anc_compose.simulate import model_snapshot, reset_count, superposition_floor, tail_start
from anc_suite.study.measures import _impulse, seed_metrics
from anc_suite.study.runs import RUNS, _config, _overrides, _pdc, _plant_of

__all__ = ['run_seed_group', 'seed_runs', 'SENSITIVITY_SEEDS']


def _plant_key(cfg: dict) -> str:
    section = {k: v for k, v in cfg['plant'].items() if k != 'actuation_topic'}
    return json.dumps(section, sort_keys=True, default=str)


def _simulate_marked(cfg: dict, marks) -> tuple:
    """:func:`anc_compose.simulate` (without the reference runs) that also notes, at each sample
    of ``marks`` and at the end, the controller's reset count and the model it runs:
    ``(result, {k: (resets, θ or None)})``."""
    from anc_compose.simulate import Lockstep

    loop = Lockstep(cfg)
    n = cfg['samples']
    seen = {}
    for k in sorted({int(m) for m in marks if 0 <= int(m) <= n} | {n}):
        loop.advance(k)
        ctrl = loop.ctrl
        seen[k] = (reset_count(ctrl), None if ctrl is None else model_snapshot(ctrl))
    res = loop.result(False)
    res.resets_in_tail = seen[n][0] - seen[tail_start(n)][0] if tail_start(n) in seen else 0
    return res, seen


def run_seed_group(job: dict) -> list[dict]:
    """Run one group of seed runs in-process (:func:`anc_compose.simulate`, no ROS).

    ``job`` = ``{'plant', 'samples', 'seed', 'runs': [{'key', 'controller', 'overrides'}]}``.
    Every run gets its exact floor (:func:`anc_compose.simulate.superposition_floor`: a plant
    copy driven by the controller's output without the dither) and the controller's resets over
    the tail and final model (for the diverged rule). The runs of a group share the plant's
    seeds, so their uncontrolled reference is computed once. A scenario run
    (:mod:`anc_suite.study.scenarios`) also has ``'scenario'`` (its id), ``'samples'`` (its own
    length) and ``'change_sample'``, optionally ``'prefix'``: ``{'key', 'overrides'}`` of the
    study run it repeats up to the change, whose metrics then come from the scenario run's
    samples before the change (the same samples: the plant's schedule has not acted yet), and
    ``'curve': True`` (also return its running attenuation, for the figure). Returns one
    ``{'key', 'seed', 'metrics'}`` per run (a scenario run with a prefix: two). A pure function
    of ``job``: the local process pool and a Dask cluster give the same numbers.
    """
    from anc_control.blas import single_blas_thread

    # one BLAS thread for the whole job (the metrics too, not only the runs): idle OpenBLAS
    # threads spin, and two workers on two cores then slowed each other by ~1.4x here
    with single_blas_thread():
        return _run_seed_group(job)


def _run_seed_group(job: dict) -> list[dict]:
    from anc_compose.simulate import _open_loop

    plant_name, n = job['plant'], int(job['samples'])
    refs, plants, out = {}, {}, []

    def reference(cfg):
        pkey = (_plant_key(cfg), cfg['samples'])
        if pkey not in refs:
            refs[pkey] = _open_loop(cfg, None)
            plant = _plant_of(cfg)
            plants[pkey] = (plant, _impulse(plant, cfg['samples']))
        return pkey

    def metrics(key, controller, cfg, y, u, c, seen):
        pkey = reference(cfg)
        plant, h = plants[pkey]
        k_end = cfg['samples']
        resets = seen[k_end][0] - seen[tail_start(k_end)][0]
        y_floor = superposition_floor(cfg, y, c)
        with np.errstate(over='ignore', invalid='ignore'):   # a diverged run: counted, not warned
            m = seed_metrics(controller, cfg, refs[pkey], y, u, y_floor, plant=plant, impulse=h,
                             resets_in_tail=resets, theta_model=seen[k_end][1])
        return {'key': key, 'seed': job['seed'], 'metrics': m}

    for run in job['runs']:
        cfg = _config(plant_name, run['controller'], int(run.get('samples', n)), run['overrides'])
        k0 = int(run.get('change_sample', cfg['samples']))
        marks = [tail_start(cfg['samples'])]
        if run.get('prefix'):
            marks += [tail_start(k0), k0]
        with np.errstate(over='ignore', invalid='ignore'):   # a diverging seed: counted diverged
            res, seen = _simulate_marked(cfg, marks)
        if 'scenario' not in run:
            out.append(metrics(run['key'], run['controller'], cfg, res.y, res.u, res.c, seen))
            continue
        if run.get('prefix'):
            base = _config(plant_name, run['controller'], k0, run['prefix']['overrides'])
            out.append(metrics(run['prefix']['key'], run['controller'], base, res.y[:k0],
                               res.u[:k0], res.c[:k0], seen))
        out.append(_scenario_item(run, cfg, res, refs[reference(cfg)], job['seed']))
    return out


def _scenario_item(run: dict, cfg: dict, res, y_ref, seed) -> dict:
    from anc_control.metrics import running_attenuation_db
    from anc_suite.study.scenarios import scenario_metrics

    plant = _plant_of(cfg)
    n = cfg['samples']
    window = max(int(plant.period_samples) * 4, n // 100, 1)
    m = scenario_metrics(y_ref, res.y, res.u, int(run['change_sample']), window)
    m['dt'] = float(plant.dt)
    if run.get('curve'):
        centres, db = running_attenuation_db(y_ref, res.y, window)
        m['curve'] = {'centres': centres.tolist(), 'db': db.tolist()}
    return {'key': run['key'], 'seed': seed, 'metrics': m}


def _lower_priority() -> None:
    """Worker initializer: the lowest CPU priority (nice 19), so the node graph running in the
    study's own process keeps its core. A starved lockstep graph re-sends y(k) after 50 ms
    without u(k), and the bag then records duplicates."""
    import os

    try:
        os.nice(19)
    except OSError:                     # pragma: no cover - not permitted
        pass


def _job_runner(scheduler: str | None, workers: int | None):
    """The seed groups' runner (:mod:`anc_suite.study.jobs`): the Dask cluster at ``scheduler``, else
    ``workers`` local processes at nice 19."""
    from anc_suite.study.jobs import job_runner

    return job_runner(run_seed_group, scheduler, workers, initializer=_lower_priority)


#: the STR sensitivity grid of the report: isolator sensor noise_std × u limits (±), over the
#: first SENSITIVITY_SEEDS seeds: the STR's seed-to-seed spread (≈ 0.5 dB) is small against the
#: cells' differences (≈ 13 and 19 dB per decade of noise_std), and each further seed of the 5
#: new cells costs 100,000 STR samples of CPU in a study that must stay within its time budget
SENSITIVITY_NOISE = (0.005, 0.05, 0.5)


SENSITIVITY_LIMITS = (10.0, 100.0)


SENSITIVITY_SEEDS = 3


def _sensitivity_overrides(noise: float, limit: float) -> dict:
    return {'plant': {'noise_std': noise, 'u_min': -limit, 'u_max': limit},
            'str': {'u_min': -limit, 'u_max': limit}}


def _is_base_sensitivity_cell(noise: float, limit: float) -> bool:
    cfg = load_experiment('isolator')
    return (float(cfg['plant']['noise_std']) == noise and float(cfg['plant']['u_max']) == limit
            and float(cfg['str']['u_max']) == limit)


def _scenarios_of(specs) -> list:
    """The scenarios the study runs: those with a base run among ``specs``."""
    from anc_suite.study.scenarios import SCENARIOS

    ids = {s.id for s in specs}
    return [sc for sc in SCENARIOS if any(sc.base(scheme) in ids for scheme in sc.schemes)]


def _scenario_run(scen, scheme: str, seed: int, quick: bool) -> dict:
    """The job entry of one seed of one scheme of a scenario (see :func:`run_seed_group`)."""
    from anc_suite.study.scenarios import scenario_overrides

    k0, n = scen.lengths(quick)
    spec = next((s for s in RUNS if s.id == scen.base(scheme)), None)
    base = spec.overrides if spec is not None else _pdc('online', scheme)
    over = _overrides(scen.plant, base, seed)
    over.setdefault('plant', {})['actuation_topic'] = 'pdc/u'
    plant = _plant_of(_config(scen.plant, 'pdc', k0, over))
    scenario_over = {section: dict(values) for section, values in over.items()}
    scenario_over['plant'].update(scenario_overrides(scen, plant.params, k0, plant.dt))
    return {'key': scen.run_id(scheme), 'controller': 'pdc', 'overrides': scenario_over,
            'scenario': scen.id, 'samples': n, 'change_sample': k0, 'base_overrides': over}


def seed_runs(plant: str, specs, seed: int) -> list[dict]:
    """The runs of :func:`run_seed_group` for seed offset ``seed`` (0-based) of every spec of
    ``plant`` in ``specs``: each with the study's seed shift (:func:`_overrides`) and its
    controller's actuation topic."""
    runs = []
    for spec in (s for s in specs if s.plant == plant):
        over = _overrides(plant, spec.overrides, seed)
        over.setdefault('plant', {})['actuation_topic'] = CONTROLLERS[spec.controller].topic
        runs.append({'key': spec.id, 'controller': spec.controller, 'overrides': over})
    return runs


def _seed_jobs(specs, samples: dict, seeds: int, sensitivity: bool, scenarios=(),
               quick: bool = False) -> list[dict]:
    """The in-process jobs of the study: seeds 2 … N of every run (one job per plant and seed),
    seed 1's PDC models, the scenarios' runs (seed 1 in a job of its own; seeds 2 … N in the
    plant's job of that seed, where a scenario run that repeats a study run up to the change
    also gives that run's metrics) and the STR sensitivity grid."""
    jobs = []
    for scen in scenarios:
        runs = [_scenario_run(scen, scheme, 0, quick) for scheme in scen.schemes]
        for run in runs:
            run['curve'] = True
            del run['base_overrides']
        jobs.append({'plant': scen.plant, 'samples': samples[scen.plant], 'seed': 0, 'runs': runs})
    for plant in dict.fromkeys(s.plant for s in specs):
        for seed in range(1, seeds):
            runs = seed_runs(plant, specs, seed)
            for scen in (sc for sc in scenarios if sc.plant == plant):
                for scheme in scen.schemes:
                    run = _scenario_run(scen, scheme, seed, quick)
                    base = next((r for r in runs if r['key'] == scen.base(scheme)), None)
                    if base is not None and run['change_sample'] == samples[plant] \
                            and base['overrides'] == run['base_overrides']:
                        runs.remove(base)
                        run['prefix'] = {'key': base['key'], 'overrides': base['overrides']}
                    del run['base_overrides']
                    runs.append(run)
            jobs.append({'plant': plant, 'samples': samples[plant], 'seed': seed, 'runs': runs})
    if sensitivity:
        for noise in SENSITIVITY_NOISE:
            cells = [lim for lim in SENSITIVITY_LIMITS if not _is_base_sensitivity_cell(noise, lim)]
            if not cells:
                continue
            for seed in range(min(seeds, SENSITIVITY_SEEDS)):
                runs = []
                for lim in cells:
                    over = _overrides('isolator', _sensitivity_overrides(noise, lim), seed)
                    over['plant']['actuation_topic'] = CONTROLLERS['str'].topic
                    runs.append({'key': f'sensitivity/{noise:g}/{lim:g}', 'controller': 'str',
                                 'overrides': over})
                jobs.append({'plant': 'isolator', 'samples': samples['isolator'], 'seed': seed,
                             'runs': runs})
    return jobs
