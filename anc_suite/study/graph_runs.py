"""Seed 1 of the study through the node graph: one run in one process, lockstep, recorded to
a bag, and its metrics from the bags."""
from __future__ import annotations

import math
import os
import secrets
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import model_snapshot, reset_count, superposition_floor, tail_start
from anc_suite.study.measures import seed_metrics
from anc_suite.study.runs import RunSpec, _plant_of

#: bag segment length of the study's own runs, s: they are written in the study's process, so a
#: crash loses the study anyway, and a bag of few segments opens faster for the metrics (the
#: configured 0.5 s bounds what a killed recorder loses)
STUDY_SPLIT_S = 10.0


def graph_namespace() -> str:
    """A namespace no one else uses for one graph run of the study: its nodes and topics are
    relative, so another study on the same DDS domain, or a user's nodes in the default namespace
    (a plant publishing ``/plant/y``), can neither feed the run's controller nor be recorded in
    its bag."""
    return f'/anc_study_{os.getpid()}_{secrets.token_hex(4)}'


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
                   run_id=run_id, namespace=graph_namespace()) as graph:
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


def _metric_topics(controller: str) -> tuple:
    """What the study reads from a run's bag (the other recorded topics are for the user): y,
    the applied u, the dither, the controller's c(k) and disturbance estimate (``…/d_hat``) if
    it publishes them, and the true d."""
    entry = CONTROLLERS[controller]
    own = (entry.c_topic, *(t for t in entry.topics if t.endswith('/d_hat')))
    return ('plant/y', 'plant/u', 'dither/delta', *(t for t in own if t), 'plant/d')


def _load(bag: Path, topics: tuple) -> dict:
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
    run = _load(run_bag, _metric_topics(spec.controller))['series']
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
    d_hat = next((t for t in run if t.endswith('/d_hat')), None)
    if d_hat is not None and 'plant/d' in run:
        from anc_suite.bag.analysis import series_error

        err = series_error(run[d_hat], run['plant/d'])
        if err is not None:
            metrics['d_hat_error_db'] = err['error_db']
    arrays = {'y': y, 'y_ref': y_ref, 'u': u, 'dither': dither, 'dt': plant.dt,
              'period': plant.period_samples}
    return metrics, arrays
