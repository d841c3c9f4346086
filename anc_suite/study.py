"""``anc study``: the paper's comparison end to end through the node graph.

Every run of the paper's comparison (and one uncontrolled reference run per plant) goes through
the node graph in one process, lockstep, and is recorded to a bag. The metrics are computed from
the bags, then ``DIR/report.md``, ``DIR/figures/*.png`` and ``DIR/study.json`` are written. The non-stationary
runs of :mod:`anc_suite.scenarios` (the disturbance changes mid-run) go in-process only.
"""
from __future__ import annotations

import hashlib
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from anc_control.experiment import EXPERIMENTS, load_experiment
from anc_control.metrics import run_metrics
from anc_control.registry import CONTROLLERS, SECTIONS
from anc_control.simulate import floor_response, resolve_config

__all__ = ['RUNS', 'RunSpec', 'run_study', 'register']


@dataclass(frozen=True)
class RunSpec:
    """One row of the study."""

    id: str
    plant: str             # an experiment (a plant of the registry)
    controller: str        # a controller of the registry: 'str' | 'pdc'
    architecture: str      # the paper's figure of the architecture: fig1 … fig5
    paper_db: float
    overrides: dict = field(default_factory=dict)
    paper_pp: tuple | None = None      # (initial, final) peak-to-peak the paper reports
    paper_note: str = ''

    def __post_init__(self):
        if self.plant not in EXPERIMENTS or self.controller not in CONTROLLERS:
            raise ValueError(f'{self.id}: plant must be one of {EXPERIMENTS} and controller one '
                             f'of {tuple(CONTROLLERS)}, got {self.plant!r}, {self.controller!r}')

    @property
    def slug(self) -> str:
        return self.id.replace('/', '-')


def _pdc(tuning: str, scheme: str) -> dict:
    return {'pdc': {'tuning': tuning, 'scheme': scheme}}


#: the runs of the comparison, in the paper's order
RUNS = (
    RunSpec('isolator/str', 'isolator', 'str', 'fig1', 40.0),
    RunSpec('isolator/pdc-offline-C', 'isolator', 'pdc', 'fig2', 4.07, _pdc('offline', 'C')),
    RunSpec('isolator/pdc-online-A', 'isolator', 'pdc', 'fig3', 12.58, _pdc('online', 'A')),
    RunSpec('isolator/pdc-online-B', 'isolator', 'pdc', 'fig4', 22.16, _pdc('online', 'B')),
    RunSpec('isolator/pdc-online-C', 'isolator', 'pdc', 'fig5', 18.56, _pdc('online', 'C')),
    RunSpec('magnetostrictive/str', 'magnetostrictive', 'str', 'fig1', 21.2, paper_pp=(34.56, 3.0)),
    RunSpec('magnetostrictive/pdc-online-B', 'magnetostrictive', 'pdc', 'fig4', 5.66,
            _pdc('online', 'B'), paper_pp=(34.56, 18.0)),
    RunSpec('duct/str', 'duct', 'str', 'fig1', 32.7, paper_pp=(2 * 1.125, 2 * 0.0625),
            paper_note='the paper says 32.7 dB; its amplitudes 1.125 → 0.0625 V imply '
                       f'{20 * math.log10(1.125 / 0.0625):.1f} dB'),
    RunSpec('duct/pdc-online-B', 'duct', 'pdc', 'fig4', 17.0, _pdc('online', 'B'),
            paper_pp=(2 * 0.86, 2 * 0.14),
            paper_note='the paper says 17 dB; its amplitudes 0.86 → 0.14 V imply '
                       f'{20 * math.log10(0.86 / 0.14):.1f} dB'),
)

#: the paper's figure numbers of each run's time response
PAPER_FIGURE = {
    'isolator/str': 7, 'isolator/pdc-offline-C': 8, 'isolator/pdc-online-A': 9,
    'isolator/pdc-online-B': 10, 'isolator/pdc-online-C': 11, 'magnetostrictive/str': 13,
    'magnetostrictive/pdc-online-B': 14, 'duct/str': 16, 'duct/pdc-online-B': 17,
}

UNITS = {'isolator': ('', ''), 'magnetostrictive': ('µm', 'V'), 'duct': ('V', 'V')}


def _time_unit(plant: str) -> str:
    """The isolator of the paper is non-dimensional (ΔT = 0.05 time units)."""
    return 'non-dimensional' if plant == 'isolator' else 's'

#: samples of each plant in the full and in the quick study
SAMPLES = {'isolator': 20000, 'magnetostrictive': 10000, 'duct': 12000}
QUICK_SAMPLES = {'isolator': 3000, 'magnetostrictive': 2000, 'duct': 2400}


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------

def _overrides(plant: str, overrides: dict, seed_offset: int) -> dict:
    """Node-section overrides of one run (seed offsets for ``--seeds``)."""
    out = {section: dict(values) for section, values in overrides.items()}
    if seed_offset:
        base = load_experiment(plant)
        out.setdefault('plant', {})['seed'] = int(base['plant'].get('seed', 0)) + seed_offset
        out.setdefault('dither', {})['seed'] = int(base.get('dither', {}).get('seed', 0)) + seed_offset
    return out


def _config(plant: str, controller: str, samples: int, overrides: dict) -> dict:
    """The resolved configuration of a run (what :func:`anc_control.simulate` would run)."""
    return resolve_config({'experiment': plant, 'controller': controller, 'samples': samples,
                           **overrides})


def _graph_run(plant: str, controller: str, samples: int, overrides: dict, bag: Path, run_id: str,
               progress) -> dict:
    """Run one configuration through the node graph (one process, lockstep) into ``bag``."""
    from anc_suite.graph import NodeGraph

    with NodeGraph(plant, controller=controller, samples=samples, record=bag, overrides=overrides,
                   run_id=run_id) as graph:
        graph.plant.on_boundary(lambda k: progress(k) if k % 250 == 0 else None)
        result = graph.run()
    timeouts = result.counters.get('plant', {}).get('timeouts', 0)
    if timeouts:
        raise RuntimeError(f'{run_id}: {timeouts} lockstep timeouts (the plant applied u = 0): '
                           f'{result.counters}')
    return result.counters


def _load(bag: Path) -> dict:
    from anc_suite.bagio import read_bag

    data = read_bag(bag, models=True)
    out = {}
    for name, series in data.series.items():
        out[name.strip('/').split('/', 1)[-1] if name.count('/') > 2 else name.strip('/')] = series
    return {'series': out, 'summary': data.summary, 'models': data.models}


def _dense(series, n: int) -> np.ndarray:
    return series.dense(0, n)


class Progress:
    """One status line per run: samples done, samples/s, time left."""

    def __init__(self, label: str, total: int, stream=None):
        self.label = label
        self.total = total
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()

    def __call__(self, done: int, total: int | None = None) -> None:
        now = time.perf_counter()
        if now - self.last < 0.5 and done < self.total:
            return
        self.last = now
        elapsed = max(now - self.start, 1e-9)
        rate = done / elapsed
        left = (self.total - done) / rate if rate > 0 else math.nan
        line = (f'{self.label:34s} {done:6d}/{self.total} samples  {rate:8.0f} samples/s  '
                f'{left:5.1f} s left')
        if self.tty:
            self.stream.write('\r' + line)
        elif done >= self.total:
            self.stream.write(line + '\n')
        self.stream.flush()

    def finish(self) -> float:
        elapsed = time.perf_counter() - self.start
        rate = self.total / max(elapsed, 1e-9)
        line = f'{self.label:34s} {self.total:6d} samples  {rate:8.0f} samples/s  {elapsed:5.1f} s'
        self.stream.write(('\r' if self.tty else '') + line + '\n')
        self.stream.flush()
        return rate


def _run_recorded(run_id: str, plant: str, controller: str, samples: int, overrides: dict,
                  bag: Path, quiet: bool) -> float:
    prog = Progress(run_id, samples, stream=sys.stderr if not quiet else _Null())
    _graph_run(plant, controller, samples, overrides, bag, run_id, prog)
    return prog.finish()


class _Null:
    def write(self, _s):
        pass

    def flush(self):
        pass


def _quiet_nodes() -> None:
    """Node INFO lines (recording started, run summary) would interleave with the progress display;
    warnings and errors still show."""
    import rclpy.logging

    for name in SECTIONS:
        rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)


def _plant_of(cfg: dict):
    return SECTIONS['plant'].make_core(cfg['plant'])


def _dithered(controller: str) -> bool:
    """The controller takes the dither (its floor run is driven by it)."""
    return controller in CONTROLLERS and CONTROLLERS[controller].dither


def _dither_variance(cfg: dict) -> float:
    from anc_control.simulate import make_dither
    return make_dither(cfg.get('dither', {})).variance()


def seed_metrics(controller: str, cfg: dict, y_ref, y, u, y_floor, plant=None,
                 impulse=None) -> dict:
    """The metrics of one seed of one run, from its arrays (a bag's or :func:`simulate`'s).

    The metrics of :func:`anc_control.metrics.run_metrics`, plus ``diverged``
    (:func:`~anc_control.metrics.is_diverged`), ``converged`` (the running attenuation has
    flattened, :func:`~anc_control.metrics.has_flattened`), ``floor_db_expected`` (the analytic
    floor of the sensor noise and, for the PDC, the dither through the plant's u→y impulse
    response) and ``u_saturated_fraction`` (tail samples with u on an actuator limit).
    """
    from anc_control.metrics import (
        expected_floor_db,
        flat_trend,
        has_flattened,
        is_diverged,
        running_attenuation_db,
        tail,
    )

    plant = plant if plant is not None else _plant_of(cfg)
    n = int(np.asarray(y).size)
    m = run_metrics(y_ref, y, y_floor, plant.dt, plant.period_samples)
    window = max(int(plant.period_samples) * 4, n // 100, 1)
    centres, db = running_attenuation_db(y_ref, y, window)
    m['diverged'] = bool(is_diverged(y_ref, y, u))
    m['trend_db'], m['trend_db_ci95'] = flat_trend(centres, db, n)
    m['converged'] = bool(has_flattened(centres, db, n)) and not m['diverged']
    h = impulse if impulse is not None else _impulse(plant, n)
    var = _dither_variance(cfg) if _dithered(controller) else 0.0
    m['floor_db_expected'] = expected_floor_db(y_ref, h, var, float(plant.params['noise_std']))
    # the magnetostrictive stack's input goes through a hysteresis operator: its floor is the
    # linearised one (unit major-loop gain), which overstates a small dither's response
    m['floor_expected_linearised'] = bool(plant.params.get('hysteresis', False))
    ut = tail(u)
    lim = min(abs(float(plant.params['u_min'])), abs(float(plant.params['u_max'])))
    m['u_saturated_fraction'] = float(np.mean(np.abs(ut) >= lim * (1 - 1e-12))) if ut.size else 0.0
    return m


#: seed 1's PDC models are kept at this many evenly spaced points of the run
#: (``model_at_tone_history``)
MODEL_SNAPSHOTS = 5


def model_at_tone(cfg: dict, plant, theta) -> dict:
    """The PDC's final plant model against the true plant at the disturbance frequency:
    ``model_gain_ratio_at_tone`` (|Ĝ| / |G|) and ``model_phase_error_deg_at_tone``."""
    from anc_control.metrics import model_error_at

    pdc = cfg.get('pdc', {})
    f = float(plant.params['disturbance_frequency_hz'])
    if theta is None:
        ratio, phase = math.nan, math.nan
    else:
        ratio, phase = model_error_at(theta, int(pdc['n']), int(pdc['m']),
                                      complex(plant.frequency_response(f)[0]), f, plant.dt)
    return {'model_gain_ratio_at_tone': ratio, 'model_phase_error_deg_at_tone': phase}


def _impulse(plant, n: int) -> np.ndarray:
    return plant.impulse_response(n) if hasattr(plant, 'impulse_response') else np.zeros(n)


def _metrics_from_bags(spec: RunSpec, cfg: dict, run_bag: Path, ref_bag: Path) -> tuple[dict, dict]:
    n = cfg['samples']
    run = _load(run_bag)['series']
    ref = _load(ref_bag)['series']
    y = _dense(run['plant/y'], n)
    y_ref = _dense(ref['plant/y'], n)
    u = _dense(run['plant/u'], n)
    if np.isnan(y).any() or np.isnan(y_ref).any():
        raise RuntimeError(f'{run_bag}: samples missing from the recorded output')
    dither = _dense(run['dither/delta'], n) if 'dither/delta' in run else np.zeros(n)
    dither = np.nan_to_num(dither)
    plant = _plant_of(cfg)
    y_floor = floor_response(cfg, dither if _dithered(spec.controller) else None)
    metrics = seed_metrics(spec.controller, cfg, y_ref, y, u, y_floor, plant=plant)
    if 'pdc/d_hat' in run and 'plant/d' in run:
        from anc_suite.bag import series_error

        err = series_error(run['pdc/d_hat'], run['plant/d'])
        if err is not None:
            metrics['d_hat_error_db'] = err['error_db']
    arrays = {'y': y, 'y_ref': y_ref, 'u': u, 'dither': dither, 'dt': plant.dt,
              'period': plant.period_samples}
    return metrics, arrays


def _plant_key(cfg: dict) -> str:
    section = {k: v for k, v in cfg['plant'].items() if k != 'actuation_topic'}
    return json.dumps(section, sort_keys=True, default=str)


def run_seed_group(job: dict) -> list[dict]:
    """Run one group of seed runs in-process (:func:`anc_control.simulate`, no ROS).

    ``job`` = ``{'plant', 'samples', 'seed', 'runs': [{'key', 'controller', 'overrides'}]}``
    and optionally ``'floors': True`` (also run the sampled floor runs; the study reports the
    sampled floor of seed 1 only, and the analytic expected floor of every seed, so by default
    they are skipped and ``floor_db`` is NaN). The runs of a group share the plant's seeds, so
    their uncontrolled reference (and the PDC runs' floor run, whose dither is the same
    sequence) is computed once. A scenario run (:mod:`anc_suite.scenarios`) also has
    ``'scenario'`` (its id), ``'samples'`` (its own length) and ``'change_sample'``, optionally
    ``'prefix'``: ``{'key', 'overrides'}`` of the study run it repeats up to the change, whose
    metrics then come from the scenario run's samples before the change (the same samples: the
    plant's schedule has not acted yet), and ``'curve': True`` (also return its running
    attenuation, for the figure). Returns one ``{'key', 'seed', 'metrics'}`` per run (a
    scenario run with a prefix: two). A pure function of ``job``: the local process pool and a
    Dask cluster give the same numbers.
    """
    from anc_control.simulate import _open_loop, simulate

    plant_name, n = job['plant'], int(job['samples'])
    refs, floors, plants, out = {}, {}, {}, []

    def reference(cfg):
        pkey = (_plant_key(cfg), cfg['samples'])
        if pkey not in refs:
            refs[pkey] = _open_loop(cfg, None)
            plant = _plant_of(cfg)
            plants[pkey] = (plant, _impulse(plant, cfg['samples']))
        return pkey

    def metrics(key, controller, cfg, y, u, dith):
        pkey = reference(cfg)
        fkey = (pkey, None if dith is None else hashlib.sha1(dith.tobytes()).hexdigest())
        if job.get('floors') and fkey not in floors:
            floors[fkey] = floor_response(cfg, dith)
        plant, h = plants[pkey]
        m = seed_metrics(controller, cfg, refs[pkey], y, u, floors.get(fkey), plant=plant,
                         impulse=h)
        return {'key': key, 'seed': job['seed'], 'metrics': m}

    for run in job['runs']:
        cfg = _config(plant_name, run['controller'], int(run.get('samples', n)), run['overrides'])
        model_only = bool(job.get('model_only'))
        res = simulate(cfg, with_reference=False,
                       model_every=max(1, cfg['samples'] // MODEL_SNAPSHOTS) if model_only else None)
        if model_only:
            plant = _plant_of(cfg)
            m = model_at_tone(cfg, plant, res.theta_final)
            m['model_at_tone_history'] = [
                [k, *model_at_tone(cfg, plant, th).values()] for k, th in res.model_history]
            out.append({'key': run['key'], 'seed': 'model', 'metrics': m})
            continue
        dith = res.dither if _dithered(run['controller']) else None
        if 'scenario' not in run:
            out.append(metrics(run['key'], run['controller'], cfg, res.y, res.u, dith))
            continue
        k0 = int(run['change_sample'])
        if run.get('prefix'):
            base = _config(plant_name, run['controller'], k0, run['prefix']['overrides'])
            out.append(metrics(run['prefix']['key'], run['controller'], base, res.y[:k0],
                               res.u[:k0], None if dith is None else dith[:k0]))
        out.append(_scenario_item(run, cfg, res, refs[reference(cfg)], job['seed']))
    return out


def _scenario_item(run: dict, cfg: dict, res, y_ref, seed) -> dict:
    from anc_control.metrics import running_attenuation_db
    from anc_suite.scenarios import scenario_metrics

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
    """The seed groups' runner (:mod:`anc_suite.jobs`): the Dask cluster at ``scheduler``, else
    ``workers`` local processes at nice 19."""
    from anc_suite.jobs import job_runner

    return job_runner(run_seed_group, scheduler, workers, initializer=_lower_priority)


#: the STR sensitivity grid of the report: isolator sensor noise_std × u limits (±), over the
#: first SENSITIVITY_SEEDS seeds (the STR's seed-to-seed spread is ≈ 0.5 dB; the grid's 5 new
#: cells over 10 seeds would add ≈ 70 s of CPU to the study)
SENSITIVITY_NOISE = (0.005, 0.05, 0.5)
SENSITIVITY_LIMITS = (10.0, 100.0)
SENSITIVITY_SEEDS = 5


def _sensitivity_overrides(noise: float, limit: float) -> dict:
    return {'plant': {'noise_std': noise, 'u_min': -limit, 'u_max': limit},
            'str': {'u_min': -limit, 'u_max': limit}}


def _is_base_sensitivity_cell(noise: float, limit: float) -> bool:
    cfg = load_experiment('isolator')
    return (float(cfg['plant']['noise_std']) == noise and float(cfg['plant']['u_max']) == limit
            and float(cfg['str']['u_max']) == limit)


def _scenarios_of(specs) -> list:
    """The scenarios the study runs: those with a base run among ``specs``."""
    from anc_suite.scenarios import SCENARIOS

    ids = {s.id for s in specs}
    return [sc for sc in SCENARIOS if any(sc.base(scheme) in ids for scheme in sc.schemes)]


def _scenario_run(scen, scheme: str, seed: int, quick: bool) -> dict:
    """The job entry of one seed of one scheme of a scenario (see :func:`run_seed_group`)."""
    from anc_suite.scenarios import scenario_overrides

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
            runs = []
            for spec in (s for s in specs if s.plant == plant):
                over = _overrides(plant, spec.overrides, seed)
                over.setdefault('plant', {})['actuation_topic'] = CONTROLLERS[spec.controller].topic
                runs.append({'key': spec.id, 'controller': spec.controller, 'overrides': over})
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
        # seed 1's PDC models at the end of the run: simulate gives the graph's samples, and
        # its controller's final θ (the graph's bag does not hold the PDC's model)
        pdc_runs = []
        for spec in (s for s in specs if s.plant == plant and s.controller == 'pdc'):
            over = _overrides(plant, spec.overrides, 0)
            over.setdefault('plant', {})['actuation_topic'] = CONTROLLERS['pdc'].topic
            pdc_runs.append({'key': spec.id, 'controller': 'pdc', 'overrides': over})
        if pdc_runs:
            jobs.append({'plant': plant, 'samples': samples[plant], 'seed': 0, 'runs': pdc_runs,
                         'model_only': True})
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


def run_study(out: Path, *, quick: bool = False, seeds: int = 10, runs=None, quiet: bool = False,
              scheduler: str | None = None, workers: int | None = None,
              sensitivity: bool = True, scenarios: bool = True) -> dict:
    """Run the study into ``out``; returns the ``study.json`` document.

    Seed 1 of every run goes through the node graph and is recorded to a bag (figures and the
    seed-1 fields come from the bags). Seeds 2 … ``seeds`` shift the plant's and the dither's
    seeds by 1 … seeds − 1 and run in-process (:func:`anc_control.simulate`, sample for sample
    identical to the graph) as independent jobs: on ``workers`` local processes, or on the Dask
    cluster at ``scheduler``. They run while the graph runs. ``sensitivity`` adds the STR
    sensitivity grid (isolator, in-process, every seed); ``scenarios`` the non-stationary runs
    of :mod:`anc_suite.scenarios` whose base runs are among ``runs`` (in-process, every seed;
    ``doc['scenarios']``).
    """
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
        futures = [runner.submit(job) for job in jobs]
        per_seed, arrays = {}, {}
        for plant in dict.fromkeys(s.plant for s in specs):
            n = samples[plant]
            ref_bag = bags / f'{plant}-uncontrolled'
            _run_recorded(f'{plant}/uncontrolled', plant, 'none', n, _overrides(plant, {}, 0),
                          ref_bag, quiet)
            for spec in (s for s in specs if s.plant == plant):
                overrides = _overrides(plant, spec.overrides, 0)
                overrides.setdefault('plant', {})['actuation_topic'] = CONTROLLERS[spec.controller].topic
                bag = bags / spec.slug
                rate = _run_recorded(spec.id, plant, spec.controller, n, overrides, bag, quiet)
                cfg = _config(plant, spec.controller, n, overrides)
                metrics, arr = _metrics_from_bags(spec, cfg, bag, ref_bag)
                metrics.update(samples_per_s=rate, bag=str(bag.relative_to(out)))
                per_seed[(spec.id, 0)] = metrics
                arrays[spec.id] = arr
        graph_s = time.perf_counter() - started
        if futures:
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
    from anc_suite.scenarios import RECONVERGENCE_RULE, scenario_rows

    rows = _aggregate(specs, per_seed, seeds)
    curves = {k: m.pop('curve') for (k, s), m in per_seed.items() if 'curve' in m}
    doc = {'runs': rows,
           'comparisons': comparisons(rows),
           'str_sensitivity': _sensitivity_rows(per_seed, seeds, rows) if sensitivity else [],
           'scenarios': scenario_rows(per_seed, seeds, quick),
           'quick': quick, 'seeds': seeds,
           'seed_rule': ('seed i (1 … N) shifts the plant\'s noise/disturbance seed and the dither '
                         'seed of the configuration by i − 1; seed 1 = the configuration\'s seeds, '
                         'run through the node graph; seeds 2 … N in-process (anc_control.simulate)'),
           'diverged_rule': DIVERGED_RULE, 'converged_rule': CONVERGED_RULE,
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


DEFAULT_SEEDS = 10

DIVERGED_RULE = ('a run has diverged if any y or u sample is non-finite or if its output RMS over the '
                 'final 10 % is at or above the uncontrolled run\'s (attenuation <= 0 dB); a diverged '
                 'run is counted, never averaged into a dB figure (actuator saturation alone is not '
                 'divergence: the STR on its ±10 limits still attenuates)')

CONVERGED_RULE = ('a run has converged unless the least-squares line through its running attenuation '
                  '(windows of >= 4 disturbance periods) over the second half of the run changes by more '
                  'than 1 dB across that half, beyond the window-to-window scatter (95 % interval of the '
                  'change wholly above +1 dB: still improving, or below -1 dB: falling); a diverged run '
                  'has not converged; judged on seed 1 (converged_seeds counts every seed)')

VERDICT_RULE = ('paired differences over the same seeds (seeds where either run diverged are left '
                'out), 95 % Student-t interval: agree = the interval lies on the paper\'s side of 0; '
                'disagree = it lies on the other side, or inside ±0.5 dB (no difference); otherwise '
                'not resolved')


def _seed_values(per_seed: dict, key: str, seeds: int, field_: str) -> list:
    return [per_seed[(key, s)][field_] if (key, s) in per_seed else math.nan for s in range(seeds)]


def _att_or_nan(per_seed: dict, key: str, seeds: int) -> list[float]:
    """Attenuation per seed, NaN where the run diverged or is missing."""
    out = []
    for s in range(seeds):
        m = per_seed.get((key, s))
        out.append(math.nan if m is None or m['diverged'] else float(m['attenuation_db']))
    return out


def _stats_fields(per_seed: dict, key: str, seeds: int) -> dict:
    from anc_control.stats import mean_ci

    att = _att_or_nan(per_seed, key, seeds)
    finite = [a for a in att if math.isfinite(a)]
    ms = [per_seed[(key, s)] for s in range(seeds) if (key, s) in per_seed]
    mean, ci = mean_ci(finite)
    beaten = [s + 1 for s in range(seeds) if (key, s) in per_seed
              and not per_seed[(key, s)]['diverged']
              and per_seed[(key, s)]['attenuation_db'] > per_seed[(key, s)]['floor_db_expected'] + 1.0]
    return {'seeds': len(ms), 'attenuation_db_mean': mean, 'attenuation_db_ci95': ci,
            'diverged': sum(1 for m in ms if m['diverged']),
            'diverged_seeds': [s + 1 for s in range(seeds)
                               if (key, s) in per_seed and per_seed[(key, s)]['diverged']],
            'converged_seeds': sum(1 for m in ms if m['converged']),
            'beats_expected_floor_seeds': beaten,
            'attenuation_db_seeds': [round(float(m['attenuation_db']), 4) for m in ms]}


def _aggregate(specs, per_seed: dict, seeds: int) -> list:
    from anc_control.stats import mean_ci

    rows = []
    for spec in specs:
        first = per_seed[(spec.id, 0)]
        row = {'id': spec.id, 'plant': spec.plant, 'controller': spec.controller,
               'architecture': spec.architecture, 'paper_db': spec.paper_db}
        for key in ('attenuation_db', 'pp_initial', 'pp_final', 'convergence_s', 'floor_db',
                    'floor_db_expected', 'u_saturated_fraction', 'trend_db'):
            row[key] = float(first[key])
        row['converged'] = bool(first['converged'])
        row['trend_db_ci95'] = list(first['trend_db_ci95'])
        row['floor_expected_linearised'] = bool(first.get('floor_expected_linearised', False))
        if 'd_hat_error_db' in first:
            row['d_hat_error_db'] = float(first['d_hat_error_db'])
        if (spec.id, 'model') in per_seed:
            model = dict(per_seed[(spec.id, 'model')])
            row['model_at_tone_history'] = model.pop('model_at_tone_history', [])
            row.update({k: float(v) for k, v in model.items()})
        row.update(_stats_fields(per_seed, spec.id, seeds))
        conv = [v for v, d in zip(_seed_values(per_seed, spec.id, seeds, 'convergence_s'),
                                  _seed_values(per_seed, spec.id, seeds, 'diverged'), strict=True)
                if d is False and math.isfinite(v)]
        row['convergence_s_mean'], row['convergence_s_ci95'] = mean_ci(conv)
        row['floor_db_expected_mean'] = float(np.mean(
            _seed_values(per_seed, spec.id, seeds, 'floor_db_expected')))
        row['samples'] = first['samples']
        row['bag'] = first['bag']
        row['samples_per_s'] = round(float(first['samples_per_s']), 1)
        if spec.paper_note:
            row['paper_note'] = spec.paper_note
        if spec.paper_pp:
            row['paper_pp'] = list(spec.paper_pp)
        rows.append(row)
    return rows


def _sensitivity_rows(per_seed: dict, seeds: int, rows: list) -> list:
    out = []
    base = next((r for r in rows if r['id'] == 'isolator/str'), None)
    for noise in SENSITIVITY_NOISE:
        for lim in SENSITIVITY_LIMITS:
            key = ('isolator/str' if _is_base_sensitivity_cell(noise, lim)
                   else f'sensitivity/{noise:g}/{lim:g}')
            if key == 'isolator/str' and base is None:
                continue
            nseeds = min(seeds, SENSITIVITY_SEEDS)
            fields = _stats_fields(per_seed, key, nseeds)
            ms = [per_seed[(key, s)] for s in range(nseeds) if (key, s) in per_seed]
            out.append({'plant': 'isolator', 'controller': 'str', 'noise_std': noise,
                        'u_limit': lim, 'run': key, **fields,
                        'floor_db_expected_mean': float(np.mean([m['floor_db_expected'] for m in ms])),
                        'u_saturated_fraction_mean': float(np.mean([m['u_saturated_fraction']
                                                                    for m in ms]))})
    return out


def _paired(rows: list, a: str, b: str, claim: str, paper_diff: float | None) -> dict | None:
    from anc_control.stats import paired_difference, verdict

    by = {r['id']: r for r in rows}
    if a not in by or b not in by:
        return None
    va = _masked(by[a])
    vb = _masked(by[b])
    n = min(len(va), len(vb))
    d = paired_difference(va[:n], vb[:n])
    return {'a': a, 'b': b, 'claim': claim, 'mean_db': d['mean_db'], 'ci95': d['ci95'],
            'seeds': d['seeds'], 'excluded_diverged': d['excluded'],
            'paper_db': paper_diff, 'verdict': verdict(d['ci95'], 1)}


def _masked(row: dict) -> list[float]:
    """Attenuation per seed of a row, NaN for its diverged seeds."""
    bad = set(row.get('diverged_seeds', []))
    return [math.nan if i + 1 in bad else float(v) for i, v in enumerate(row['attenuation_db_seeds'])]


def comparisons(rows: list) -> list:
    """The paired comparisons of the study, each claim with the paper's sign (a − b > 0)."""
    by = {r['id']: r for r in rows}
    out = []

    def paper(a, b):
        return round(by[a]['paper_db'] - by[b]['paper_db'], 2) if a in by and b in by else None

    iso = 'isolator/pdc-online-'
    for a, b in ((iso + 'B', iso + 'A'), (iso + 'C', iso + 'A'), (iso + 'B', iso + 'C')):
        claim = f'scheme {a[-1]} improves on scheme {b[-1]} (isolator, online FxLMS)'
        out.append(_paired(rows, a, b, claim, paper(a, b)))
    out.append(_paired(rows, iso + 'B', 'isolator/pdc-offline-C',
                       'online FxLMS tuning beats offline tuning (isolator)',
                       paper(iso + 'B', 'isolator/pdc-offline-C')))
    for plant in ('isolator', 'magnetostrictive', 'duct'):
        s = f'{plant}/str'
        pdcs = [r for r in rows if r['id'].startswith(plant + '/pdc')]
        if s not in by or not pdcs:
            continue
        best = max(pdcs, key=lambda r: (-math.inf if not math.isfinite(r['attenuation_db_mean'])
                                        else r['attenuation_db_mean']))
        out.append(_paired(rows, s, best['id'], f'the STR attenuates more than the best PDC ({plant})',
                           paper(s, best['id'])))
    return [c for c in out if c is not None]


# ----------------------------------------------------------------------------------------------
# figures and report
# ----------------------------------------------------------------------------------------------

def _figures(doc: dict, arrays: dict, figures: Path) -> dict:
    from anc_control.metrics import running_attenuation_db
    from anc_suite import plots

    made = {}
    rows = {r['id']: r for r in doc['runs']}
    for run_id, arr in arrays.items():
        plant = run_id.split('/')[0]
        y_unit, u_unit = UNITS[plant]
        t = np.arange(arr['y'].size) * arr['dt']
        fig_no = PAPER_FIGURE[run_id]
        path = figures / f'fig{fig_no:02d}-{run_id.replace("/", "-")}.png'
        plots.plot_time_response(
            t, arr['y'], path, y_reference=arr['y_ref'], u=arr['u'],
            title=f'{run_id}: time response (cf. paper Fig. {fig_no}); '
                  f'{rows[run_id]["attenuation_db"]:.1f} dB',
            y_unit=y_unit, u_unit=u_unit, time_unit=_time_unit(plant))
        made[run_id] = [path]
    for plant in dict.fromkeys(r.split('/')[0] for r in arrays):
        ids = [r for r in arrays if r.startswith(plant + '/')]
        made[f'{plant}/convergence'] = [_convergence_figure(plant, ids, arrays, rows, figures,
                                                            running_attenuation_db)]
        first = arrays[ids[0]]
        half = first['y_ref'].size // 2
        signals = {'uncontrolled': first['y_ref'][half:]}
        for r in ids:
            signals[r.split('/', 1)[1]] = arrays[r]['y'][half:]
        y_unit = UNITS[plant][0]
        made[f'{plant}/spectra'] = [plots.plot_spectrum(
            signals, first['dt'], figures / f'spectra-{plant}.png',
            title=f'{plant}: output spectrum before and after control (second half of each run)',
            y_unit=y_unit, freq_unit='Hz' if plant != 'isolator' else 'cycles per time unit',
            nperseg=min(2048, half))]
    return made


def _convergence_figure(plant, ids, arrays, rows, figures, running):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.8))
    for i, r in enumerate(ids):
        arr = arrays[r]
        window = max(arr['period'] * 4, arr['y'].size // 100, 1)
        centres, db = running(arr['y_ref'], arr['y'], window)
        ax.plot(centres * arr['dt'], db, lw=1.2, color=f'C{i}',
                label=f'{r.split("/", 1)[1]} (final {rows[r]["attenuation_db"]:.1f} dB)')
    return _save_running_figure(fig, ax, plant, f'{plant}: convergence — running attenuation over '
                                'windows of ≥ 4 disturbance periods',
                                figures / f'convergence-{plant}.png')


def _save_running_figure(fig, ax, plant: str, title: str, path: Path) -> Path:
    """Label, finish and write a running-attenuation figure; returns its path."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(f'time ({_time_unit(plant)})')
    ax.set_ylabel('running attenuation (dB)')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _scenario_figures(doc: dict, curves: dict, figures: Path) -> dict:
    """Seed 1's running attenuation of each scenario's runs, with the change marked."""
    made = {}
    for scen in doc.get('scenarios') or []:
        ids = [r['id'] for r in scen['runs'] if r['id'] in curves]
        if not ids:
            continue
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt

        dt = scen['change']['time'] / scen['change']['sample']
        fig, ax = plt.subplots(figsize=(9, 3.8))
        for i, rid in enumerate(ids):
            c = curves[rid]
            ax.plot(np.asarray(c['centres']) * dt, c['db'], lw=1.2, color=f'C{i}',
                    label=f'scheme {rid.rsplit("-", 1)[1]}')
        ax.axvline(scen['change']['time'], color='k', lw=0.8, ls='--', label='the change')
        path = _save_running_figure(
            fig, ax, scen['plant'], f'{scen["id"]}: {scen["change"]["param"]} × '
            f'{scen["change"]["factor"]:g} at sample {scen["change"]["sample"]} (seed 1)',
            figures / f'scenario-{scen["id"].replace("/", "-")}.png')
        made[f'{scen["id"]} (running attenuation, seed 1)'] = [path]
    return made


def _fmt(v, digits=1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    return f'{v:.{digits}f}'


def _pp(v) -> str:
    if v is None or not math.isfinite(v):
        return '—'
    return f'{v:.3g}'


def _ci(v, digits: int = 1) -> str:
    if not v or any(x is None or not math.isfinite(x) for x in v):
        return ''
    return f' [{v[0]:.{digits}f}, {v[1]:.{digits}f}]'


def _mean_cell(r: dict) -> str:
    """Mean [95 % CI] of a row over its non-diverged seeds; 'diverged k/N' where any diverged."""
    n, k = r.get('seeds', 1), r.get('diverged', 0)
    if n and k >= n:
        return f'diverged {k}/{n}'
    mean = r['attenuation_db_mean'] if 'attenuation_db_mean' in r else r['attenuation_db']
    cell = _fmt(mean) + _ci(r.get('attenuation_db_ci95'))
    if k:
        cell += f'; diverged {k}/{n}'
    return cell


def _converged_cell(r: dict) -> str:
    if 'converged' not in r:
        return '—'
    if r['converged']:
        return 'yes'
    if 1 in r.get('diverged_seeds', []):
        return 'no: diverged'
    trend = r.get('trend_db')
    if trend is not None and math.isfinite(trend):
        ci = r.get('trend_db_ci95') or [math.nan, math.nan]
        return (f'no: {"still improving" if trend > 0 else "falling"} ({trend:+.1f} dB'
                f'{_ci(ci)} over the second half)')
    return 'no'


def results_table(doc: dict) -> str:
    """The markdown results table of a study document."""
    lines = ['| run | architecture | paper dB | our dB, mean [95 % CI] | seeds | seed 1 dB | '
             'floor dB sampled / expected | converged (seed 1) | convergence (s, seed 1) | '
             'peak-to-peak initial → final | paper p-p |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for r in doc['runs']:
        paper = _fmt(r['paper_db'], 2)
        if r.get('paper_note'):
            paper += '*'
        pp_paper = (f'{r["paper_pp"][0]:.3g} → {r["paper_pp"][1]:.3g}' if r.get('paper_pp') else '—')
        seed1 = 'diverged' if 1 in r.get('diverged_seeds', []) else _fmt(r['attenuation_db'])
        floor = _fmt(r['floor_db']) + ' / ' + _fmt(r.get('floor_db_expected'))
        if r.get('floor_expected_linearised'):
            floor += ' (linearised)'
        if r.get('beats_expected_floor_seeds'):
            floor += ' (beaten!)'
        lines.append(f'| `{r["id"]}` | {r["architecture"]} | {paper} | {_mean_cell(r)} | '
                     f'{r.get("seeds", 1)} | {seed1} | {floor} | {_converged_cell(r)} | '
                     f'{_fmt(r["convergence_s"], 2)} | {_pp(r["pp_initial"])} → {_pp(r["pp_final"])} | '
                     f'{pp_paper} |')
    return '\n'.join(lines)


def model_table(doc: dict) -> str:
    """Markdown table of the PDC runs' model gain ratio and phase error at the tone ('' when
    no run has them)."""
    rows = [r for r in doc['runs'] if 'model_gain_ratio_at_tone' in r]
    if not rows:
        return ''
    lines = ['| run | model gain / true gain at the tone | phase error (deg) | '
             'd̂ − d (dB re d) |', '|---|---|---|---|']
    for r in rows:
        lines.append(f'| `{r["id"]}` | {_fmt(r["model_gain_ratio_at_tone"], 3)} | '
                     f'{_fmt(r["model_phase_error_deg_at_tone"], 1)} | '
                     f'{_fmt(r.get("d_hat_error_db", math.nan), 1)} |')
    return '\n'.join(lines)


def comparisons_table(doc: dict) -> str:
    """The paired comparisons of a study document as a markdown table."""
    lines = ['| claim (paper) | a − b | paper dB | ours dB, mean [95 % CI] | seeds | verdict |',
             '|---|---|---|---|---|---|']
    for c in doc.get('comparisons', []):
        seeds = f'{c["seeds"]}' + (f' ({c["excluded_diverged"]} left out: diverged)'
                                   if c.get('excluded_diverged') else '')
        lines.append(f'| {c["claim"]} | `{c["a"]}` − `{c["b"]}` | {_fmt(c.get("paper_db"), 2)} | '
                     f'{_fmt(c["mean_db"], 2)}{_ci(c["ci95"], 2)} | {seeds} | **{c["verdict"]}** |')
    return '\n'.join(lines)


def sensitivity_table(doc: dict) -> str:
    """The STR sensitivity grid (isolator): dB against sensor noise_std and u limits."""
    cells = doc.get('str_sensitivity') or []
    if not cells:
        return ''
    limits = sorted({c['u_limit'] for c in cells})
    noises = sorted({c['noise_std'] for c in cells})
    by = {(c['noise_std'], c['u_limit']): c for c in cells}
    lines = ['| sensor noise_std | ' + ' | '.join(f'u limits ±{lim:g}' for lim in limits)
             + ' | expected floor dB |',
             '|---|' + '---|' * (len(limits) + 1)]
    for ns in noises:
        row = [f'{ns:g}']
        floor = math.nan
        for lim in limits:
            c = by.get((ns, lim))
            if c is None:
                row.append('—')
                continue
            floor = c['floor_db_expected_mean']
            row.append(f'{_mean_cell(c)} (n = {c["seeds"]}; u on a limit '
                       f'{100 * c["u_saturated_fraction_mean"]:.0f} % of the tail)')
        row.append(_fmt(floor))
        lines.append('| ' + ' | '.join(row) + ' |')
    return '\n'.join(lines)


def _sensitivity_summary(doc: dict) -> str:
    """One generated sentence on the grid: the gap to the noise floor, the cost of tight limits."""
    cells = {(c['noise_std'], c['u_limit']): c for c in doc.get('str_sensitivity') or []}
    if not cells:
        return ''
    wide, tight = max(c[1] for c in cells), min(c[1] for c in cells)
    gaps, costs = [], []
    for (ns, lim), c in cells.items():
        if lim == wide and math.isfinite(c['attenuation_db_mean']):
            gaps.append((ns, c['floor_db_expected_mean'] - c['attenuation_db_mean']))
            t = cells.get((ns, tight))
            if t is not None and math.isfinite(t['attenuation_db_mean']):
                costs.append((ns, c['attenuation_db_mean'] - t['attenuation_db_mean']))
    text = ''
    if gaps:
        text += (f'With u limits ±{wide:g} the STR stays '
                 + ', '.join(f'{g:.1f} dB (noise_std {ns:g})' for ns, g in sorted(gaps))
                 + ' below the floor the sensor noise sets')
    if costs and tight != wide:
        text += (f'; limits of ±{tight:g} cost a further '
                 + ', '.join(f'{c:.1f} dB' for _ns, c in sorted(costs)) + ' in the same order')
    return text + '.' if text else ''


def _by_id(doc):
    return {r['id']: r for r in doc['runs']}


def _combine(verdicts: list[str]) -> str:
    if not verdicts:
        return 'not run'
    if len(set(verdicts)) == 1:
        return verdicts[0]
    return 'in part: ' + ', '.join(verdicts)


def _cmp_text(c: dict) -> str:
    short = f'{c["a"].split("/", 1)[1]} − {c["b"].split("/", 1)[1]}'
    if c['a'].split('/')[0] != 'isolator' or 'str' in c['a']:
        short = f'{c["a"].split("/")[0]}: ' + short
    paper = f', paper {c["paper_db"]:+.2f} dB' if c.get('paper_db') is not None else ''
    out = (f'{short} = {c["mean_db"]:+.2f} dB{_ci(c["ci95"], 2)} over {c["seeds"]} paired seeds'
           f'{paper} ({c["verdict"]})')
    if c.get('excluded_diverged'):
        out += f', {c["excluded_diverged"]} seed(s) left out as diverged'
    return out


def conclusions(doc: dict) -> list[tuple[str, str, str]]:
    """(conclusion, verdict, evidence) for each of the paper's four conclusions.

    Each verdict comes from the paired comparisons of ``doc['comparisons']`` (their 95 %
    intervals, see :func:`anc_control.stats.verdict`); a conclusion resting on several
    comparisons agrees (disagrees) only if all of them do, else it is "in part".
    """
    comps = doc.get('comparisons')
    if comps is None:
        comps = comparisons(doc['runs'])
    rows = _by_id(doc)
    iso = 'isolator/pdc-online-'

    def find(a=None, b=None, prefix=None):
        return [c for c in comps if (a is None or c['a'] == a) and (b is None or c['b'] == b)
                and (prefix is None or c['a'].startswith(prefix))]

    out = []
    sel = [c for c in comps if c['a'].endswith('/str')]
    ev = []
    for c in sel:
        s, p = rows.get(c['a']), rows.get(c['b'])
        text = _cmp_text(c)
        if s and p:
            text += (f'; convergence (mean over seeds) STR {_fmt(s.get("convergence_s_mean"), 2)} '
                     f'vs {p["id"].split("/", 1)[1]} {_fmt(p.get("convergence_s_mean"), 2)} '
                     f'{_time_unit(s["plant"])}')
        ev.append(text)
    out.append(('1. The STR outperforms the PDC: more attenuation and faster convergence in every example.',
                _combine([c['verdict'] for c in sel]), '; '.join(ev) or 'no runs'))
    sel = find(iso + 'B', 'isolator/pdc-offline-C')
    out.append(('2. Online FxLMS tuning beats offline tuning by the direct LMS (Fig. 10 vs Fig. 8).',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    sel = find(iso + 'B', iso + 'A') + find(iso + 'C', iso + 'A')
    out.append(('3. Dithering schemes B and C improve on scheme A.',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    sel = find(iso + 'B', iso + 'A') + find(iso + 'B', iso + 'C') + find(iso + 'B', 'isolator/pdc-offline-C')
    out.append(('4. On the isolator, the PDC of Fig. 4 (online FxLMS, scheme B) is the best PDC.',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    return out


def _model_drift(row: dict | None) -> tuple[float, float, float, float] | None:
    """(first, last, min, max) of a PDC run's model gain ratio at the tone over its run."""
    hist = [h for h in (row or {}).get('model_at_tone_history', []) if math.isfinite(h[1])]
    if not hist:
        return None
    ratios = [h[1] for h in hist]
    return ratios[0], ratios[-1], min(ratios), max(ratios)


def _mechanism_str(rows: dict, comps: list) -> str:
    best = [c['b'] for c in comps if c['a'] == 'isolator/str']
    s, b = rows.get('isolator/str'), rows.get(best[0]) if best else None
    if not (s and b):
        return ''
    return ('the STR\'s one-step minimum-variance law cancels the predicted output at every '
            'sample, so only the sensor noise limits it (isolator: expected floor '
            f'{_fmt(s.get("floor_db_expected_mean"))} dB), while a PDC must inject a dither that '
            'reaches y and adapts its filter by small gradient steps: the best isolator PDC '
            f'({b["id"].split("/", 1)[1]}) ends at {_fmt(b.get("attenuation_db_mean"))} dB '
            f'against its dither floor of {_fmt(b.get("floor_db_expected_mean"))} dB')


def _mechanism_offline(rows: dict) -> str:
    off, b = rows.get('isolator/pdc-offline-C'), rows.get('isolator/pdc-online-B')
    if not (off and b and 'model_gain_ratio_at_tone' in off):
        return ''
    kappa = load_experiment('isolator').get('pdc', {}).get('loop_gain', 1.0)
    return ('offline tuning copies an inverse model learned on the plant model, and its model '
            '(identified with the FIR notch, which offline tuning keeps) has '
            f'{_fmt(off["model_gain_ratio_at_tone"], 2)}× the true gain at the tone with '
            f'{_fmt(off["model_phase_error_deg_at_tone"], 0)}° phase error (seed 1), so the copy '
            f'is mis-scaled and needs the reduced loop gain κ = {kappa:g} to stay stable; online '
            'FxLMS adapts on the measured y itself, where a model error costs speed, not the '
            f'final level (scheme B\'s model: {_fmt(b.get("model_gain_ratio_at_tone"), 2)}×, '
            f'{_fmt(b.get("model_phase_error_deg_at_tone"), 0)}°)')


def _mechanism_schemes(rows: dict) -> str:
    a = _model_drift(rows.get('isolator/pdc-online-A'))
    b = _model_drift(rows.get('isolator/pdc-online-B'))
    if a is None or b is None:
        return ''
    if abs(a[1] - 1.0) > abs(b[1] - 1.0):
        return ('scheme A regresses on u = c + δ, and c is built from d̂, so it is correlated '
                'with the disturbance left in y: as c grows, A\'s model gain at the tone goes '
                f'from {a[0]:.2f}× to {a[1]:.2f}× the true plant\'s over the run (seed 1), '
                f'while B\'s, regressing on the dither alone, stays within {b[2]:.2f}–{b[3]:.2f}×; '
                'the worse model gives a worse disturbance estimate and a worse filtered-x')
    return ('the models at the tone do not explain the difference here: A\'s gain ratio ends at '
            f'{a[1]:.2f}×, B\'s at {b[1]:.2f}× (seed 1)')


def _mechanism_best(rows: dict, comps: list) -> str:
    def find(a, b):
        return [c for c in comps if c['a'] == 'isolator/pdc-' + a and c['b'] == 'isolator/pdc-' + b]
    bc = find('online-B', 'online-C')
    if not bc:
        return ''
    out = ('B and C identify on the same dither; under a stationary tone they differ only by C\'s '
           'copy of the controller output\'s response, which changes little '
           f'({bc[0]["mean_db"]:+.2f} dB B − C)')
    others = find('online-B', 'online-A') + find('online-B', 'offline-C')
    if others and all(c['verdict'] == 'agree' for c in others):
        out += '; B beats A and offline C for the reasons of conclusions 2 and 3'
    return out


def mechanisms(doc: dict) -> list[str]:
    """One sentence per conclusion of :func:`conclusions`: the mechanism behind its verdict,
    with the study's own numbers ('' where the runs that show it are missing)."""
    rows = _by_id(doc)
    comps = doc.get('comparisons') or comparisons(doc['runs'])
    return [_mechanism_str(rows, comps), _mechanism_offline(rows), _mechanism_schemes(rows),
            _mechanism_best(rows, comps)]


def conclusions_markdown(doc: dict) -> str:
    """The verdict list of the report and the README, with the rule that produced it and the
    mechanism behind each verdict."""
    rule = doc.get('verdict_rule', VERDICT_RULE)
    command = doc.get('command', 'anc study')
    lines = [f'Verdicts from {rule}; produced by '
             f'`{command}`:', '']
    for (text, verdict, evidence), why in zip(conclusions(doc), mechanisms(doc), strict=True):
        lines.append(f'- {text} — **{verdict}**: {evidence}.')
        if why:
            lines.append(f'  *Mechanism:* {why[0].upper() + why[1:]}.')
    return '\n'.join(lines)


def _parameters_section() -> str:
    lines = []
    for plant in ('isolator', 'magnetostrictive', 'duct'):
        cfg = load_experiment(plant)
        lines.append(f'**{plant}** (`config/{plant}.yaml`):\n')
        for node in ('plant', *CONTROLLERS, 'dither'):
            params = cfg.get(node, {})
            text = ', '.join(f'{k}={v}' for k, v in params.items())
            lines.append(f'- `{node}`: {text}')
        lines.append('')
    sweep = Path(__file__).resolve().parent.parent / 'docs' / 'sweep' / 'README.md'
    if sweep.is_file():
        lines.append('The PDC defaults come from the sensitivity sweep in `docs/sweep/` '
                     '(`scripts/sweep_pdc.py`); its summary:\n')
        lines.append(sweep.read_text(encoding='utf-8').strip())
    return '\n'.join(lines)


def _report(doc: dict, figs: dict, out: Path) -> str:
    from anc_suite.scenarios import scenarios_section

    rows = _by_id(doc)
    parts = ['# anc_suite study: STR vs PDC (J. Shaw), reproduced through the node graph\n',
             f'Created {doc["created"]} by `{doc["command"]}` in {doc["elapsed_s"]} s '
             f'({"quick, shortened runs" if doc["quick"] else "full-length runs"}; {doc["seeds"]} seed(s)). '
             'Seed 1 of every run went through the ROS 2 node graph (plant, controller, dither, '
             'recorder in one process, lockstep); its numbers and the figures were computed from its '
             'bag. The other seeds ran in-process (`anc_control.simulate`, sample for sample '
             'identical to the graph) as independent jobs.\n',
             '## Results\n', results_table(doc), '',
             'our dB = mean over the seeds that did not diverge of 20·log10(RMS y uncontrolled / RMS y '
             'controlled) over the final 10 % of the run (uncontrolled run with the same seeds), with its '
             '95 % Student-t interval. seed 1 dB = the node-graph run, the one in the bag. floor dB: '
             'sampled = the attenuation a run with no disturbance and u = the dither alone (0 for the STR) '
             'leaves; expected = its analytic expectation, the sensor-noise variance plus the dither '
             'variance through the plant\'s u→y impulse response, over the tail window (for the '
             'magnetostrictive stack through its linear model, unit hysteresis gain: a small dither '
             'sees a smaller gain, so there the sampled floor lies above the expected one); "beaten!" '
             'marks a row where a seed beats its expected floor by more than 1 dB. Convergence = '
             'time after which the running attenuation stays within 3 dB of its final value. '
             'Peak-to-peak over the first and last disturbance period.\n',
             f'- Seeds: {doc.get("seed_rule", "")}.',
             f'- Diverged: {doc.get("diverged_rule", DIVERGED_RULE)}.',
             f'- Converged: {doc.get("converged_rule", CONVERGED_RULE)}.', '']
    beaten = [r for r in doc['runs'] if r.get('beats_expected_floor_seeds')]
    for r in beaten:
        parts.append(f'- `{r["id"]}` beats its expected floor by more than 1 dB on seed(s) '
                     f'{", ".join(map(str, r["beats_expected_floor_seeds"]))}.')
    if beaten:
        parts.append('')
    notes = [r for r in doc['runs'] if r.get('paper_note')]
    if notes:
        parts.append('## The duct figures of the paper\n')
        for r in notes:
            parts.append(f'- `{r["id"]}`: {r["paper_note"]}; we measured (dB, mean [95 % CI]) '
                         f'{_mean_cell(r)}.')
        parts.append('')
    models = model_table(doc)
    if models:
        parts.append('## The PDC\'s plant model at the disturbance frequency\n')
        parts.append('Seed 1, at the end of the run: the gain of the PDC\'s identified plant model '
                     'at the disturbance tone divided by the true plant\'s, and the phase error. The '
                     'controller needs the model right at the tone; a model with the wrong gain or '
                     'phase there mistunes the FxLMS and mis-estimates the disturbance. The last '
                     'column is that estimate against the truth: 20·log10(rms(d̂ − d) / rms(d)) over '
                     'the last 10 % of the run, from the bag\'s `pdc/d_hat` and `plant/d` '
                     '(`anc bag info` prints it too); it includes the sensor noise, which d̂ '
                     'contains and d does not.\n')
        parts.append(models)
        parts.append('')
    parts.append('## Paired comparisons\n')
    parts.append(comparisons_table(doc))
    parts.append('')
    parts.append('## The paper\'s conclusions against our numbers\n')
    parts.append(conclusions_markdown(doc))
    parts.append('')
    scen = scenarios_section(doc)
    if scen:
        parts.append(scen)
    sens = sensitivity_table(doc)
    if sens:
        parts.append('## STR sensitivity: what sets the isolator\'s 40 dB\n')
        parts.append('The STR on the isolator against the sensor noise (`plant.noise_std`) and the u '
                     'limits (`plant.u_min/u_max` = `str.u_min/u_max`), every other setting as '
                     '`config/isolator.yaml`, in-process, over the first '
                     f'{min(doc["seeds"], SENSITIVITY_SEEDS)} seeds (each cell its own uncontrolled '
                     'run with the same noise_std). ' + _sensitivity_summary(doc) + '\n')
        parts.append(sens)
        parts.append('')
    parts.append('## Figures\n')
    for key, paths in figs.items():
        for p in paths:
            rel = Path(p).relative_to(out)
            caption = key
            if key in rows:
                caption = f'{key} — paper Fig. {PAPER_FIGURE[key]}'
            parts.append(f'![{caption}]({rel})\n')
    parts.append('## Parameters and their justification\n')
    parts.append(_parameters_section())
    return '\n'.join(parts) + '\n'


README_BEGIN = '<!-- study-table:begin -->'
README_END = '<!-- study-table:end -->'
README_CONCLUSIONS_BEGIN = '<!-- study-conclusions:begin -->'
README_CONCLUSIONS_END = '<!-- study-conclusions:end -->'


def _replace_block(text: str, begin: str, end: str, body: str) -> str:
    head, rest = text.split(begin, 1)
    _old, tail = rest.split(end, 1)
    return f'{head}{begin}\n{body}\n{end}{tail}'


def update_readme(readme: Path, doc: dict) -> None:
    """Replace the results between the study markers of ``readme`` (and the verdicts between the
    conclusions markers, where the README has them)."""
    text = readme.read_text(encoding='utf-8')
    if README_BEGIN not in text or README_END not in text:
        raise ValueError(f'{readme}: no {README_BEGIN} … {README_END} markers')
    body = (f'Produced by `{doc["command"]}` on {doc["created"]} '
            f'({doc["elapsed_s"]} s on this 2-core machine):\n\n{results_table(doc)}\n\n'
            f'our dB = mean over the seeds that did not diverge, with its 95 % Student-t interval; '
            f'seed 1 dB = the node-graph run in the bag. Seeds: {doc.get("seed_rule", "")}. '
            f'Diverged: {doc.get("diverged_rule", DIVERGED_RULE)}. Converged: '
            f'{doc.get("converged_rule", CONVERGED_RULE)}. Expected floor: the sensor-noise variance '
            f'plus the dither variance through the plant\'s u→y impulse response over the tail '
            f'window (linearised where the plant has hysteresis); "beaten!" = a seed beats it by '
            f'more than 1 dB.')
    if doc.get('comparisons'):
        body += '\n\nPaired comparisons (the same seeds):\n\n' + comparisons_table(doc)
    sens = sensitivity_table(doc)
    if sens:
        body += ('\n\nSTR sensitivity on the isolator (sensor noise_std × u limits, every other '
                 'setting as `config/isolator.yaml`):\n\n' + sens)
    text = _replace_block(text, README_BEGIN, README_END, body)
    if README_CONCLUSIONS_BEGIN in text and README_CONCLUSIONS_END in text:
        text = _replace_block(text, README_CONCLUSIONS_BEGIN, README_CONCLUSIONS_END,
                              conclusions_markdown(doc))
    readme.write_text(text, encoding='utf-8')


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------

def register(sub) -> None:
    p = sub.add_parser('study', help='run the paper\'s comparison through the node graph')
    p.add_argument('--quick', action='store_true', help='shortened runs (every run id kept), for CI')
    p.add_argument('--out', default='results', help='output directory (default: results)')
    p.add_argument('--json', default=None, help='also write study.json to this file')
    p.add_argument('--seeds', type=int, default=DEFAULT_SEEDS,
                   help=f'seeds per run (default {DEFAULT_SEEDS}; seed 1 through the node graph, the '
                        'others in-process; mean and 95 %% interval reported)')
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

    if args.seeds < 1:
        raise CliError('--seeds must be >= 1')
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
