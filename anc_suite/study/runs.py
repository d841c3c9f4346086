"""``anc study``: the paper's comparison end to end through the node graph.

Every run of the paper's comparison (and one uncontrolled reference run per plant) goes through
the node graph in one process, lockstep, and is recorded to a bag. The metrics are computed from
the bags, then ``DIR/report.md``, ``DIR/figures/*.png`` and ``DIR/study.json`` are written. The non-stationary
runs of :mod:`anc_suite.study.scenarios` (the disturbance changes mid-run) go in-process only.
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from anc_compose.experiment import EXPERIMENTS, load_experiment
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import model_snapshot, reset_count, resolve_config, superposition_floor, tail_start
from anc_control.metrics import run_metrics
from anc_plants import plant_class

__all__ = ['RUNS', 'RunSpec', 'SAMPLES', 'QUICK_SAMPLES', 'SENSITIVITY_SEEDS', 'DEFAULT_SEEDS',
           'DIVERGED_RULE', 'CONVERGED_RULE', 'FLOOR_RULE', 'VERDICT_RULE', 'floor_errors',
           'seed_metrics', 'model_at_tone', 'run_seed_group', 'seed_runs', 'comparisons']


@dataclass(frozen=True)
class RunSpec:
    """One row of the study."""

    id: str
    plant: str             # an experiment (a plant of the registry)
    controller: str        # a controller of the registry
    architecture: str      # the paper's figure of the architecture: fig1 … fig5, or what it is
    paper_db: float | None  # None: a row beyond the paper
    overrides: dict = field(default_factory=dict)
    paper_pp: tuple | None = None      # (initial, final) peak-to-peak the paper reports
    #: the paper's dB is a ratio of peak-to-peak amplitudes (verified against its amplitudes):
    #: the comparison to the paper then uses our peak-to-peak measure
    paper_pp_ratio: bool = False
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


#: the architecture of the rows beyond the paper: feedback IMC-FxLMS (one sensor, d̂ = y − Ŝ[u])
_IMC = 'imc (beyond the paper)'

#: the runs of the comparison, in the paper's order; each plant's rows beyond the paper last
RUNS = (
    RunSpec('isolator/str', 'isolator', 'str', 'fig1', 40.0),
    RunSpec('isolator/pdc-offline-C', 'isolator', 'pdc', 'fig2', 4.07, _pdc('offline', 'C')),
    RunSpec('isolator/pdc-online-A', 'isolator', 'pdc', 'fig3', 12.58, _pdc('online', 'A')),
    RunSpec('isolator/pdc-online-B', 'isolator', 'pdc', 'fig4', 22.16, _pdc('online', 'B')),
    RunSpec('isolator/pdc-online-C', 'isolator', 'pdc', 'fig5', 18.56, _pdc('online', 'C')),
    RunSpec('isolator/imc', 'isolator', 'imc', _IMC, None),
    RunSpec('magnetostrictive/str', 'magnetostrictive', 'str', 'fig1', 21.2, paper_pp=(34.56, 3.0),
            paper_pp_ratio=True),
    RunSpec('magnetostrictive/pdc-online-B', 'magnetostrictive', 'pdc', 'fig4', 5.66,
            _pdc('online', 'B'), paper_pp=(34.56, 18.0), paper_pp_ratio=True),
    RunSpec('magnetostrictive/imc', 'magnetostrictive', 'imc', _IMC, None),
    RunSpec('duct/str', 'duct', 'str', 'fig1', 32.7, paper_pp=(2 * 1.125, 2 * 0.0625),
            paper_note='the paper says 32.7 dB; its amplitudes 1.125 → 0.0625 V imply '
                       f'{20 * math.log10(1.125 / 0.0625):.1f} dB'),
    RunSpec('duct/pdc-online-B', 'duct', 'pdc', 'fig4', 17.0, _pdc('online', 'B'),
            paper_pp=(2 * 0.86, 2 * 0.14),
            paper_note='the paper says 17 dB; its amplitudes 0.86 → 0.14 V imply '
                       f'{20 * math.log10(0.86 / 0.14):.1f} dB'),
    RunSpec('duct/imc', 'duct', 'imc', _IMC, None),
)

#: the paper's figure numbers of each run's time response (none for a row beyond the paper)
PAPER_FIGURE = {
    'isolator/str': 7, 'isolator/pdc-offline-C': 8, 'isolator/pdc-online-A': 9,
    'isolator/pdc-online-B': 10, 'isolator/pdc-online-C': 11, 'magnetostrictive/str': 13,
    'magnetostrictive/pdc-online-B': 14, 'duct/str': 16, 'duct/pdc-online-B': 17,
}

#: units of y and u of each experiment (its plant class's ``y_unit``, ``u_unit``)
UNITS = {p: (plant_class(p).y_unit, plant_class(p).u_unit) for p in EXPERIMENTS}


def _time_unit(plant: str) -> str:
    """The time unit of a plant's figures (the isolator of the paper is non-dimensional)."""
    return plant_class(plant).time_unit

#: samples of each plant in the full and in the quick study (its plant class's
#: ``study_samples`` and ``quick_samples``)
def _length(plant: str, attr: str) -> int:
    n = getattr(plant_class(plant), attr)
    if n is None:
        raise ValueError(f'experiment {plant!r}: its plant class sets no {attr}')
    return int(n)


SAMPLES = {p: _length(p, 'study_samples') for p in EXPERIMENTS}
QUICK_SAMPLES = {p: _length(p, 'quick_samples') for p in EXPERIMENTS}


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------

def _section_seed(base: dict, out: dict, section: str) -> int | None:
    """The seed a run's ``section`` has before the seed shift: the override's, the file's, else
    the section's default (None: the section has no seed, or draws from OS entropy)."""
    if 'seed' in out.get(section, {}):
        return out[section]['seed']
    if 'seed' in base.get(section, {}):
        return base[section]['seed']
    schema = SECTIONS[section].node_schema(base.get(section, {}))
    return schema['seed'].default if 'seed' in schema else None


def _overrides(plant: str, overrides: dict, seed_offset: int) -> dict:
    """Node-section overrides of one run, seed ``seed_offset`` (0-based) of ``--seeds``: every
    seed of the run shifted together by the offset — the plant's (its disturbance and noise),
    the dither node's, and each controller core's own (the PDC's internal dither and its
    offline second dither, the FxLMS's) — so that the seeds of a multi-seed figure are
    independent draws of everything random in the loop, not one dither draw repeated."""
    out = {section: dict(values) for section, values in overrides.items()}
    if seed_offset:
        base = load_experiment(plant)
        for section in ('plant', 'dither', *CONTROLLERS):
            seed = _section_seed(base, out, section)
            if seed is not None:
                out.setdefault(section, {})['seed'] = int(seed) + int(seed_offset)
    return out


def _config(plant: str, controller: str, samples: int, overrides: dict) -> dict:
    """The resolved configuration of a run (what :func:`anc_compose.simulate` would run)."""
    return resolve_config({'experiment': plant, 'controller': controller, 'samples': samples,
                           **overrides})


#: bag segment length of the study's own runs, s: they are written in the study's process, so a
#: crash loses the study anyway, and a bag of few segments opens faster for the metrics (the
#: configured 0.5 s bounds what a killed recorder loses)
STUDY_SPLIT_S = 10.0


def _graph_run(plant: str, controller: str, samples: int, overrides: dict, bag: Path, run_id: str,
               progress, snapshot_every: int | None = None, ends: dict | None = None) -> tuple[dict, list]:
    """Run one configuration through the node graph (one process, lockstep) into ``bag``.

    Returns the node counters and, with ``snapshot_every``, the controller's plant model as
    :func:`anc_compose.simulate` keeps it: ``(k, θ)`` after every ``snapshot_every`` samples and
    ``('final', θ)`` at the end (in lockstep the controller has processed sample k − 1 when the
    plant reaches the boundary of sample k). ``ends``, a dict, receives ``resets_in_tail`` (the
    controller's resets over the metrics' tail, :func:`anc_compose.simulate.reset_count`) and
    ``theta_model`` (the model the controller runs at the end, :func:`model_snapshot`)."""
    from anc_suite.ros.graph import NodeGraph

    rec = {'split_every_s': STUDY_SPLIT_S, **overrides.get('recorder', {})}
    entry = CONTROLLERS.get(controller)
    if entry is None or not entry.reference:
        # the reference x is for feedforward control: not recorded (so not sent) otherwise
        rec.setdefault('topics', [t for t in SECTIONS['recorder'].node_schema()['topics'].default
                                  if t != 'plant/x'])
    overrides = {**overrides, 'recorder': rec}
    models: list = []
    with NodeGraph(plant, controller=controller, samples=samples, record=bag, overrides=overrides,
                   run_id=run_id) as graph:
        every = int(snapshot_every or 0)
        core: Any = graph[controller].core if controller in CONTROLLERS else None
        k_tail = tail_start(samples)
        before = [0]

        def boundary(k: int) -> None:
            if k % 250 == 0:
                progress(k)
            if every and k > 0 and k % every == 0:
                models.append((k, model_snapshot(core)))
            if k == k_tail:
                before[0] = reset_count(core)

        graph.plant.on_boundary(boundary)
        result = graph.run()
        if every:
            if samples % every == 0:          # the last snapshot: after the last sample
                models.append((samples, model_snapshot(core)))
            models.append(('final', np.array(core.theta, dtype=np.float64)))
        if ends is not None and core is not None:
            ends['resets_in_tail'] = reset_count(core) - before[0]
            ends['theta_model'] = model_snapshot(core)
    timeouts = result.counters.get('plant', {}).get('timeouts', 0)
    if timeouts:
        raise RuntimeError(f'{run_id}: {timeouts} lockstep timeouts (the plant applied u = 0): '
                           f'{result.counters}')
    return result.counters, models


#: what the study reads from a run's bag (the other recorded topics are for the user)
_METRIC_TOPICS = ('plant/y', 'plant/u', 'dither/delta', 'pdc/c', 'pdc/d_hat', 'plant/d')


def _load(bag: Path, topics=_METRIC_TOPICS) -> dict:
    """The sample series of ``topics`` that ``bag`` has, by their names without the namespace
    (``plant/y``)."""
    from anc_suite.bag.reader import read_bag

    data = read_bag(bag, topics=topics, models=False, skip_missing=True)
    out = {}
    for name, series in data.series.items():
        out[name.strip('/').split('/', 1)[-1] if name.count('/') > 2 else name.strip('/')] = series
    return {'series': out, 'summary': data.summary}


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
                  bag: Path, quiet: bool, snapshot_every: int | None = None,
                  ends: dict | None = None) -> tuple[float, list]:
    """One graph run recorded to ``bag``: its rate (samples/s) and the controller's model
    snapshots (see :func:`_graph_run`, also for ``ends``)."""
    prog = Progress(run_id, samples, stream=sys.stderr if not quiet else _Null())
    _counters, models = _graph_run(plant, controller, samples, overrides, bag, run_id, prog,
                                   snapshot_every, ends)
    return prog.finish(), models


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


def _dither_variance(cfg: dict, controller: str) -> float:
    """The variance of the dither the controller applies: its own (``dither_source:
    internal``, ``dither_amplitude``) or the dither node's."""
    from anc_compose.simulate import make_dither
    own = cfg.get(controller, {})
    if own.get('dither_source') == 'internal':
        amplitude = float(own.get('dither_amplitude', 0.0))
        if not amplitude > 0.0:
            return 0.0
        return make_dither({'amplitude': amplitude,
                            'distribution': own.get('dither_distribution', 'uniform')}).variance()
    return make_dither(cfg.get('dither', {})).variance()


def seed_metrics(controller: str, cfg: dict, y_ref, y, u, y_floor, plant=None,
                 impulse=None, resets_in_tail: int = 0, theta_model=None) -> dict:
    """The metrics of one seed of one run, from its arrays (a bag's or :func:`simulate`'s).

    ``y_floor`` is the run's exact floor (:func:`anc_compose.simulate.superposition_floor`).
    The metrics of :func:`anc_control.metrics.run_metrics` (``floor_db`` from that floor), plus:

    - ``attenuation_db_pp``: the paper's measure, peak-to-peak over the last disturbance period
      (:func:`~anc_control.metrics.attenuation_db_pp`);
    - ``diverged_reasons`` (:func:`~anc_control.metrics.diverged_reasons`: non-finite, worse
      than uncontrolled, ``resets_in_tail`` > 0) and ``diverged`` (any reason);
    - ``model_off``: the PDC's final model ``theta_model`` is more than 90° off the true plant
      at the tone (:func:`~anc_control.metrics.model_off`);
    - ``trend_db``, ``trend_db_ci95`` (:func:`~anc_control.metrics.flat_trend`), ``label``
      ('diverged', else 'model off', else :func:`~anc_control.metrics.trend_label`) and
      ``converged`` (label 'converged');
    - ``floor_db_expected`` (the exact floor, = ``floor_db``), ``floor_db_linearised`` (the
      analytic floor: sensor noise plus the dither variance through the plant's linear u→y
      impulse response), ``floor_margin_db`` and its interval (by how much the run beats its
      exact floor, :func:`~anc_control.metrics.floor_margin`), ``beats_floor`` (beyond the
      interval: a bug, never a result);
    - ``u_saturated_fraction`` (tail samples with u on an actuator limit).
    """
    from anc_control.metrics import (
        attenuation_db_pp,
        diverged_reasons,
        expected_floor_db,
        flat_trend,
        floor_margin,
        model_off,
        running_attenuation_db,
        tail,
        trend_label,
    )

    plant = plant if plant is not None else _plant_of(cfg)
    n = int(np.asarray(y).size)
    m = run_metrics(y_ref, y, y_floor, plant.dt, plant.period_samples)
    m['attenuation_db_pp'] = attenuation_db_pp(y_ref, y, plant.period_samples)
    window = max(int(plant.period_samples) * 4, n // 100, 1)
    centres, db = running_attenuation_db(y_ref, y, window)
    phase = None
    entry = CONTROLLERS.get(controller)
    if entry is not None and entry.loop_model and theta_model is not None:
        m.update(model_at_tone(cfg, plant, theta_model))
        phase = m['model_phase_error_deg_at_tone']
    m['resets_in_tail'] = int(resets_in_tail)
    m['diverged_reasons'] = diverged_reasons(y_ref, y, u, resets_in_tail=int(resets_in_tail))
    m['diverged'] = bool(m['diverged_reasons'])
    m['model_off'] = model_off(phase)
    m['trend_db'], m['trend_db_ci95'] = flat_trend(centres, db, n)
    m['label'] = ('diverged' if m['diverged'] else 'model off' if m['model_off']
                  else trend_label(m['trend_db_ci95']))
    m['converged'] = m['label'] == 'converged'
    m['floor_db_expected'] = m['floor_db']
    h = impulse if impulse is not None else _impulse(plant, n)
    var = _dither_variance(cfg, controller) if _dithered(controller) else 0.0
    m['floor_db_linearised'] = expected_floor_db(y_ref, h, var, float(plant.params['noise_std']))
    m['floor_margin_db'], m['floor_margin_ci95'] = floor_margin(y, y_floor, plant.period_samples)
    m['beats_floor'] = bool(not m['diverged'] and m['floor_margin_ci95'][0] > 0.0)
    ut = tail(u)
    lim = min(abs(float(plant.params['u_min'])), abs(float(plant.params['u_max'])))
    m['u_saturated_fraction'] = float(np.mean(np.abs(ut) >= lim * (1 - 1e-12))) if ut.size else 0.0
    return m


#: seed 1's PDC models are kept at this many evenly spaced points of the run
#: (``model_at_tone_history``)
MODEL_SNAPSHOTS = 5


def model_every(samples: int) -> int:
    """The spacing of seed 1's model snapshots in a run of ``samples`` samples."""
    return max(1, samples // MODEL_SNAPSHOTS)


def model_metrics(cfg: dict, models: list) -> dict:
    """Seed 1's model fields from the snapshots of :func:`_graph_run`: the model at the tone
    at the end of the run and ``model_at_tone_history``."""
    plant = _plant_of(cfg)
    final = next(th for k, th in models if k == 'final')
    m = model_at_tone(cfg, plant, final)
    m['model_at_tone_history'] = [[k, *model_at_tone(cfg, plant, th).values()]
                                  for k, th in models if k != 'final']
    return m


def model_at_tone(cfg: dict, plant, theta) -> dict:
    """The final plant model of the run's controller (one whose loop runs on it, the PDC)
    against the true plant at the disturbance frequency: ``model_gain_ratio_at_tone``
    (|Ĝ| / |G|) and ``model_phase_error_deg_at_tone``."""
    from anc_control.metrics import model_error_at

    pdc = cfg.get(cfg['controller'], {})
    f = float(plant.params['disturbance_frequency_hz'])
    if theta is None:
        ratio, phase = math.nan, math.nan
    else:
        ratio, phase = model_error_at(theta, int(pdc['n']), int(pdc['m']),
                                      complex(plant.frequency_response(f)[0]), f, plant.dt)
    return {'model_gain_ratio_at_tone': ratio, 'model_phase_error_deg_at_tone': phase}


def _impulse(plant, n: int) -> np.ndarray:
    return plant.impulse_response(n) if hasattr(plant, 'impulse_response') else np.zeros(n)


def _reference_from_bag(ref_bag: Path, n: int) -> np.ndarray:
    """The uncontrolled run's y(0 … n−1), from its bag."""
    y_ref = _dense(_load(ref_bag, ('plant/y',))['series']['plant/y'], n)
    if np.isnan(y_ref).any():
        raise RuntimeError(f'{ref_bag}: samples missing from the recorded output')
    return y_ref


def _metrics_from_bags(spec: RunSpec, cfg: dict, run_bag: Path, y_ref: np.ndarray,
                       ends: dict | None = None) -> tuple[dict, dict]:
    """Seed 1's metrics of one run from its bag, against the uncontrolled y (from its bag,
    :func:`_reference_from_bag`); ``ends`` = what :func:`_graph_run` kept of the controller at
    the end (resets in the tail, its final model). The exact floor drives a plant copy with the
    controller's output without the dither: ``pdc/c`` where the bag has it, else u − δ."""
    n = cfg['samples']
    run = _load(run_bag)['series']
    y = _dense(run['plant/y'], n)
    u = _dense(run['plant/u'], n)
    if np.isnan(y).any():
        raise RuntimeError(f'{run_bag}: samples missing from the recorded output')
    dither = _dense(run['dither/delta'], n) if 'dither/delta' in run else np.zeros(n)
    dither = np.nan_to_num(dither)
    plant = _plant_of(cfg)
    c_topic = CONTROLLERS[spec.controller].c_topic
    c = _dense(run[c_topic], n) if c_topic in run else u - dither
    y_floor = superposition_floor(cfg, y, np.nan_to_num(c))
    ends = ends or {}
    metrics = seed_metrics(spec.controller, cfg, y_ref, y, u, y_floor, plant=plant,
                           resets_in_tail=ends.get('resets_in_tail', 0),
                           theta_model=ends.get('theta_model'))
    if 'pdc/d_hat' in run and 'plant/d' in run:
        from anc_suite.bag.analysis import series_error

        err = series_error(run['pdc/d_hat'], run['plant/d'])
        if err is not None:
            metrics['d_hat_error_db'] = err['error_db']
    arrays = {'y': y, 'y_ref': y_ref, 'u': u, 'dither': dither, 'dt': plant.dt,
              'period': plant.period_samples}
    return metrics, arrays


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


DEFAULT_SEEDS = 10

DIVERGED_RULE = ('a run has diverged if any y or u sample is non-finite, or its output RMS over the '
                 'final 10 % is at or above the uncontrolled run\'s (attenuation <= 0 dB), or its '
                 'controller restarted its FIR or its plant model during that final 10 %; a '
                 'diverged run is counted, never averaged into a dB figure (actuator saturation alone '
                 'is not divergence: the STR on its ±10 limits still attenuates). Model off: (PDC) the '
                 'final plant model is more than 90 deg off the true plant at the disturbance tone; '
                 'such a run is labelled model off, never converged, and counted (model off k/N), but '
                 'its attenuation is what the controller holds and is averaged (near the loop\'s fixed '
                 'point the FxLMS step does not depend on the model\'s phase: '
                 'anc_control.metrics.diverged_reasons)')

CONVERGED_RULE = ('the least-squares line through a run\'s running attenuation (windows of >= 4 '
                  'disturbance periods) over the second half of the run, and the 95 % interval of its '
                  'change across that half: converged = the interval lies inside ±1 dB (an equivalence '
                  'test); still improving = wholly above +1 dB; falling = wholly below -1 dB; otherwise '
                  'undetermined; a diverged run is labelled diverged, a model-off run model off; the '
                  'label column is seed 1\'s, converged_seeds counts every seed')

FLOOR_RULE = ('the exact floor of a run, by superposition: a second plant copy with the same seeds '
              '(the same disturbance and noise) driven by the controller\'s output c without the '
              'dither, out of the loop; y_floor = y - y_copy + noise = (P[H[c+dither]] - P[H[c]]) + '
              'noise over the final 10 %, for every plant (the hysteresis of the stack included); the '
              'linearised floor (dither variance through the linear u->y impulse response, unit '
              'hysteresis gain) is kept beside it; a seed whose attenuation exceeds its exact floor by '
              'more than the 95 % interval of that margin over the tail\'s disturbance periods is an '
              'error of the study (beats_expected_floor_seeds, errors), never a result')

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
    pp = [float(m.get('attenuation_db_pp', math.nan)) for m in ms if not m['diverged']]
    pp_mean, pp_ci = mean_ci([v for v in pp if math.isfinite(v)])
    beaten = [s + 1 for s in range(seeds) if (key, s) in per_seed
              and per_seed[(key, s)].get('beats_floor', False)]
    labels: dict[str, int] = {}
    for m in ms:
        label = m.get('label', 'converged' if m['converged'] else 'undetermined')
        labels[label] = labels.get(label, 0) + 1
    return {'seeds': len(ms), 'attenuation_db_mean': mean, 'attenuation_db_ci95': ci,
            'attenuation_db_pp_mean': pp_mean, 'attenuation_db_pp_ci95': pp_ci,
            'attenuation_db_pp_seeds': [round(float(m.get('attenuation_db_pp', math.nan)), 4)
                                        for m in ms],
            'label_counts': labels,
            'diverged_reasons_seeds': {str(s + 1): per_seed[(key, s)].get('diverged_reasons', [])
                                       for s in range(seeds) if (key, s) in per_seed
                                       and per_seed[(key, s)]['diverged']},
            'diverged': sum(1 for m in ms if m['diverged']),
            'diverged_seeds': [s + 1 for s in range(seeds)
                               if (key, s) in per_seed and per_seed[(key, s)]['diverged']],
            'converged_seeds': sum(1 for m in ms if m['converged']),
            'model_off': sum(1 for m in ms if m.get('model_off', False)),
            'model_off_seeds': [s + 1 for s in range(seeds) if (key, s) in per_seed
                                and per_seed[(key, s)].get('model_off', False)],
            'beats_expected_floor_seeds': beaten,
            'attenuation_db_seeds': [round(float(m['attenuation_db']), 4) for m in ms]}


def _aggregate(specs, per_seed: dict, seeds: int) -> list:
    from anc_control.stats import mean_ci

    rows = []
    for spec in specs:
        first = per_seed[(spec.id, 0)]
        row = {'id': spec.id, 'plant': spec.plant, 'controller': spec.controller,
               'architecture': spec.architecture, 'paper_db': spec.paper_db}
        for key in ('attenuation_db', 'attenuation_db_pp', 'pp_initial', 'pp_final',
                    'convergence_s', 'floor_db', 'floor_db_expected', 'floor_db_linearised',
                    'floor_margin_db', 'u_saturated_fraction', 'trend_db'):
            row[key] = float(first[key])
        row['converged'] = bool(first['converged'])
        row['label'] = first['label']
        row['diverged_reasons'] = list(first['diverged_reasons'])
        row['resets_in_tail'] = int(first['resets_in_tail'])
        row['floor_margin_ci95'] = list(first['floor_margin_ci95'])
        row['trend_db_ci95'] = list(first['trend_db_ci95'])
        row['floor_expected_linearised'] = bool(first.get('floor_expected_linearised', False))
        if 'd_hat_error_db' in first:
            row['d_hat_error_db'] = float(first['d_hat_error_db'])
        if (spec.id, 'model') in per_seed:
            model = dict(per_seed[(spec.id, 'model')])
            row['model_at_tone_history'] = model.pop('model_at_tone_history', [])
            row.update({k: float(v) for k, v in model.items()})
        for k in ('model_gain_ratio_at_tone', 'model_phase_error_deg_at_tone'):
            if k in first:      # the model the controller runs at the end (the diverged rule's)
                row[k] = float(first[k])
        row.update(_stats_fields(per_seed, spec.id, seeds))
        conv = [v for v, d in zip(_seed_values(per_seed, spec.id, seeds, 'convergence_s'),
                                  _seed_values(per_seed, spec.id, seeds, 'diverged'), strict=True)
                if d is False and math.isfinite(v)]
        row['convergence_s_mean'], row['convergence_s_ci95'] = mean_ci(conv)
        row['floor_db_expected_mean'] = float(np.mean(
            _seed_values(per_seed, spec.id, seeds, 'floor_db_expected')))
        row['floor_db_linearised_mean'] = float(np.mean(
            _seed_values(per_seed, spec.id, seeds, 'floor_db_linearised')))
        row['samples'] = first['samples']
        row['bag'] = first['bag']
        row['samples_per_s'] = round(float(first['samples_per_s']), 1)
        if spec.paper_note:
            row['paper_note'] = spec.paper_note
        if spec.paper_pp:
            row['paper_pp'] = list(spec.paper_pp)
            row['paper_db_pp'] = _db_ratio(*spec.paper_pp)
        row['paper_pp_ratio'] = bool(spec.paper_pp_ratio)
        rows.append(row)
    return rows


def _db_ratio(a: float, b: float) -> float:
    return 20.0 * math.log10(a / b)


def floor_errors(rows: list) -> list[str]:
    """The study's errors: one line per row with a seed that beats its exact floor by more than
    its interval (``beats_expected_floor_seeds``) — a controller cannot take out the part of y
    that the noise and its own dither put there, so such a seed is a bug to find."""
    return [f'{r.get("id", r.get("run"))}: seed(s) {", ".join(map(str, r["beats_expected_floor_seeds"]))} '
            'beat the exact floor by more than the interval of the margin'
            for r in rows if r.get('beats_expected_floor_seeds')]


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
    """The paired comparison a − b. Where both rows' paper figures are peak-to-peak ratios
    (``paper_pp_ratio``), in the paper's measure (our ``attenuation_db_pp`` per seed, the paper's
    difference from its peak-to-peak amplitudes); otherwise in rms dB."""
    from anc_control.stats import paired_difference, verdict

    by = {r['id']: r for r in rows}
    if a not in by or b not in by:
        return None
    pp = bool(by[a].get('paper_pp_ratio') and by[b].get('paper_pp_ratio')
              and 'attenuation_db_pp_seeds' in by[a] and 'attenuation_db_pp_seeds' in by[b])
    field_ = 'attenuation_db_pp_seeds' if pp else 'attenuation_db_seeds'
    va = _masked(by[a], field_)
    vb = _masked(by[b], field_)
    n = min(len(va), len(vb))
    d = paired_difference(va[:n], vb[:n])
    if pp and 'paper_db_pp' in by[a] and 'paper_db_pp' in by[b]:
        paper_diff = round(by[a]['paper_db_pp'] - by[b]['paper_db_pp'], 2)
    return {'a': a, 'b': b, 'claim': claim, 'measure': 'p-p' if pp else 'rms',
            'mean_db': d['mean_db'], 'ci95': d['ci95'],
            'seeds': d['seeds'], 'excluded_diverged': d['excluded'],
            'paper_db': paper_diff, 'verdict': verdict(d['ci95'], 1)}


def _masked(row: dict, field_: str = 'attenuation_db_seeds') -> list[float]:
    """Attenuation per seed of a row (``field_``: rms or p-p), NaN for its diverged seeds."""
    bad = set(row.get('diverged_seeds', []))
    return [math.nan if i + 1 in bad else float(v) for i, v in enumerate(row[field_])]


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
    for plant in EXPERIMENTS:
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

