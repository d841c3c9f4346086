"""In-process node graph: the public, launch-free API.

Build the plant, the controller(s), the dither generator, the identifier and the bag recorder of
one experiment as real rclpy nodes in one process on ONE ``EventsExecutor``, spin it for N
lockstep samples with bounded waits, and read back the samples and counters::

    from anc_suite.ros.graph import NodeGraph

    with NodeGraph('isolator', controller='pdc', samples=10000, record='bags/iso-pdc',
                   overrides={'pdc': {'scheme': 'B', 'eta': 1e-4}}) as graph:
        graph.set_parameters('pdc', {'scheme': 'C'}, at_sample=5000)   # a live retune
        result = graph.run()
    print(result.attenuation_db(), result.counters['plant'])

Messages travel over the ROS topics exactly as between processes; the arrays are collected from
the plant and PDC nodes themselves (no extra subscriber). In lockstep the run is sample for
sample :func:`anc_compose.simulate` with the same configuration.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from anc_compose import registry
from anc_control.blas import single_blas_thread
from anc_suite.registry import node_class

if TYPE_CHECKING:
    from rclpy.executors import Executor
    from rclpy.task import Future

__all__ = ['NodeGraph', 'GraphResult', 'CONTROLLERS', 'to_parameters']

#: ``controller`` choices: which controller nodes exist — one of the registry's, ``both`` (every
#: controller of the registry; the plant's ``actuation_topic`` picks the driving one) or ``none``
#: (the plant alone in open loop, u = 0 — the uncontrolled reference run)
CONTROLLERS = (*registry.CONTROLLERS, 'both', 'none')
#: the identifier's ``intake_period_s`` in a graph without the split form (s)
IDENTIFIER_INTAKE_S = 0.005


def to_parameters(section: dict) -> list:
    """``{name: value}`` → a list of :class:`rclpy.parameter.Parameter` (ints in float lists
    become floats; nested values are refused)."""
    from rclpy.parameter import Parameter

    out = []
    for name, value in section.items():
        if isinstance(value, tuple):
            value = list(value)
        if isinstance(value, list) and any(isinstance(v, float) for v in value):
            value = [float(v) for v in value]
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, dict) or value is None:
            raise ValueError(f'parameter {name}: {value!r} is not a ROS parameter value')
        out.append(Parameter(name, value=value))
    return out


@dataclass
class GraphResult:
    """Arrays of one graph run (length ``samples``; NaN where a sample was not processed) and
    the counters of every node."""

    config: dict
    dt: float
    y: np.ndarray
    d: np.ndarray
    u: np.ndarray            # actuation the plant applied
    u_cmd: np.ndarray        # actuation received from the driving controller (0 after a timeout)
    dither: np.ndarray       # δ(k) used by the PDC (zeros without a PDC)
    c: np.ndarray            # PDC output without dither; the STR's u where the STR drove
    driver: np.ndarray       # the registry's driver codes: 1 = str/u, 2 = pdc/u, 0 = none (timeout)
    counters: dict = field(default_factory=dict)
    changes: dict = field(default_factory=dict)
    wall_s: float = 0.0
    x: np.ndarray | None = None   # the plant's reference x(k) (plant/x)

    @property
    def samples(self) -> int:
        return int(self.y.size)

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.y.size) * self.dt

    def y_uncontrolled(self) -> np.ndarray:
        """The same plant with u ≡ 0 (same seeds), computed in-process (no ROS)."""
        from anc_compose.simulate import simulate

        cfg = dict(self.config)
        cfg['controller'] = 'none'
        return simulate(cfg, with_reference=False).y

    def attenuation_db(self, fraction: float = 0.1, start: int = 0, stop: int | None = None) -> float:
        """20·log10(RMS uncontrolled / RMS controlled) over the final ``fraction`` of
        ``y[start:stop]`` (the study's metrics with the defaults)."""
        from anc_control.metrics import attenuation_db

        yu = self.y_uncontrolled()[start:stop]
        return attenuation_db(yu, self.y[start:stop], fraction)


def _graph_config(experiment, controller: str, samples: int, overrides: dict | None,
                  split: bool) -> dict:
    """The resolved configuration of a graph (what :func:`anc_compose.simulate` would run)."""
    from anc_compose.simulate import resolve_config

    if controller not in CONTROLLERS:
        raise ValueError(f'controller must be one of {CONTROLLERS}, got {controller!r}')
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f'samples must be an integer >= 1, got {samples!r}')
    overrides = {k: dict(v) for k, v in (overrides or {}).items()}
    for section in overrides:
        if section not in registry.SECTIONS:
            raise ValueError(f'overrides: unknown node section {section!r}')
    plant_over = overrides.setdefault('plant', {})
    plant_over['max_samples'] = int(samples)
    if controller in registry.CONTROLLERS and 'actuation_topic' not in plant_over:
        plant_over['actuation_topic'] = registry.CONTROLLERS[controller].topic
    if controller == 'none':
        plant_over['actuation_topic'] = 'none'
    split_form = [c for c, entry in registry.CONTROLLERS.items() if entry.split] if split else []
    for name in split_form:
        overrides.setdefault(name, {}).setdefault('model_source', 'topic')
    run_as = next(iter(registry.CONTROLLERS)) if controller == 'both' else controller
    cfg = resolve_config({'experiment': str(experiment), **overrides, 'controller': run_as,
                          'samples': int(samples)})
    for name in split_form:
        every = cfg.get('identifier', {}).get('publish_every', 1)
        cfg[name].setdefault('model_every', every)
    return cfg


class NodeGraph:
    """Plant + controller(s) + dither + identifier + recorder of one experiment in one process.

    Parameters
    ----------
    experiment : str or path
        ``isolator`` | ``magnetostrictive`` | ``duct`` or a parameter file (``config/*.yaml``
        form); the sections configure the nodes of the same name.
    controller : {'str', 'pdc', 'both', 'none'}
        Which controller node(s) to build: one of the registry's, or ``both`` (all of them; the
        plant's ``actuation_topic``, default the file's, chooses the driving one — the live
        swap), or ``none``: no controller, the plant runs open loop (u = 0) — the uncontrolled
        reference.
    samples : int
        Lockstep samples to run (the plant's ``max_samples``), ≥ 1.
    record : str or path, optional
        Write a bag there with the ``recorder`` node (rosbags; storage from the file's
        ``recorder`` section or ``overrides``).
    overrides : dict, optional
        ``{node: {parameter: value}}`` on top of the file.
    split : bool
        Figure 1's split form: an ``identifier`` node estimates, the controllers the registry
        marks ``split`` (the STR) take its model (``model_source: topic``).
    identifier : bool or None
        Build the identifier node even when not split (None → only when split).
    context : rclpy.Context, optional
        An initialised context to use; default: a new one, shut down by :meth:`close`.
    namespace : str
        Namespace of every node (topics are relative, so graphs in different namespaces of the
        same domain do not interfere).
    run_id : str, optional
        Label stored in the bag's metadata (with dt, disturbance period and plant name).
    """

    def __init__(self, experiment='isolator', controller: str = 'str', samples: int = 2000,
                 record=None, overrides: dict | None = None, split: bool = False,
                 identifier: bool | None = None, context=None, namespace: str = '',
                 run_id: str | None = None):
        import rclpy
        from rclpy.experimental import EventsExecutor

        self.config = _graph_config(experiment, controller, samples, overrides, split)
        self.controller = controller
        self.samples = int(samples)
        self.split = split
        #: the controller nodes built (registry names)
        self.controllers = [c for c in registry.CONTROLLERS if controller in (c, 'both')]
        self._own_context = context is None
        if context is None:
            context = rclpy.Context()
            rclpy.init(context=context)
        self.context = context
        self.nodes: dict = {}
        self.executor: Executor | None = None
        self.result: GraphResult | None = None
        kw = {'context': context, 'namespace': namespace}
        try:
            self._build(bool(split or identifier), record, run_id, kw)
            self.executor = EventsExecutor(context=context)
            for node in self.nodes.values():
                self.executor.add_node(node)
        except BaseException:
            self.close()
            raise

    def _add(self, section: str, values: dict, kw: dict) -> None:
        """Build the registry's node of ``section`` with the parameter values ``values``."""
        self.nodes[section] = node_class(section)(parameter_overrides=to_parameters(values), **kw)

    def _build(self, with_identifier: bool, record, run_id, kw: dict) -> None:
        cfg = self.config
        self._add('plant', cfg['plant'], kw)
        if with_identifier:
            ident = dict(cfg.get('identifier', {}))
            if not any(cfg.get(c, {}).get('model_source') == 'topic' for c in self.controllers):
                # no controller waits for its model each sample: take its inputs in batches
                # (two executor dispatches per sample less, see SampleConsumer.setup_inputs)
                ident.setdefault('intake_period_s', IDENTIFIER_INTAKE_S)
            self._add('identifier', ident, kw)
        for name in self.controllers:
            self._add(name, cfg.get(name, {}), kw)
        if any(self.nodes[c].dither_source == 'topic' for c in self.controllers):
            self._add('dither', cfg.get('dither', {}), kw)
        if record is not None:
            rec = dict(cfg.get('recorder', {}))
            rec['output'] = str(record)
            sim = self.nodes['plant'].plant
            rec.setdefault('sample_period_s', float(sim.dt))
            rec.setdefault('period_samples', int(sim.period_samples))
            rec.setdefault('plant', str(cfg['plant'].get('plant', '')))
            # in the graph's process: take and write between the graph's callbacks, not in a
            # second thread competing with them for the GIL (see anc_suite.nodes.recorder)
            rec.setdefault('writer_thread', False)
            if run_id:
                rec['run_id'] = str(run_id)
            self._add('recorder', rec, kw)

    # -- access ---------------------------------------------------------------------------------
    def __getitem__(self, name: str):
        return self.nodes[name]

    @property
    def plant(self):
        return self.nodes['plant']

    def __enter__(self) -> NodeGraph:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- live parameters ------------------------------------------------------------------------
    def set_parameters(self, node: str, params: dict, at_sample: int | None = None) -> None:
        """Change ``params`` of ``node``: at that node's next sample (``at_sample=None``) or
        exactly when it is about to process sample ``at_sample``. Refused values raise
        ValueError with the node's reason (and change nothing)."""
        target = self.nodes[node]
        if at_sample is None:
            results = target.set_parameters(to_parameters(params))
            reasons = [r.reason for r in results if not r.successful]
            if reasons:
                raise ValueError(f'{node}: ' + '; '.join(reasons))
            return
        plist = to_parameters(params)
        # the rclpy checks (type, range, read-only) first, then the node's own validation
        for p in plist:
            desc = target.describe_parameter(p.name)
            cur = target.get_parameter(p.name)
            if desc.read_only:
                raise ValueError(f'{node}: parameter {p.name} is read-only')
            if cur.type_ != p.type_ and not (cur.type_ == cur.Type.DOUBLE
                                             and p.type_ == cur.Type.INTEGER):
                raise ValueError(f'{node}: parameter {p.name} expects {cur.type_.name}, '
                                 f'got {p.type_.name}')
        target.schedule_parameters({p.name: p.value for p in plist}, int(at_sample))

    # -- running --------------------------------------------------------------------------------
    def spin(self, seconds: float) -> None:
        """Spin the executor for ``seconds`` (wall clock)."""
        end = time.monotonic() + seconds
        assert self.executor is not None, 'the graph is closed'
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def run(self, timeout_s: float | None = None, stall_s: float | None = None) -> GraphResult:
        """Spin until the plant has run ``samples`` samples; return the :class:`GraphResult`.

        Parameters
        ----------
        timeout_s : float, optional
            Overall wall-clock bound (default: 60 s + 5 ms per sample).
        stall_s : float, optional
            Raise TimeoutError if the plant makes no progress for this long (default:
            3 × the plant's ``actuation_timeout_s`` + 5 s).
        """
        from rclpy.task import Future

        plant = self.plant
        n = self.samples
        plant.keep_history(n)
        for name in self.controllers:
            if name in self.nodes:
                self.nodes[name].keep_history(n)
        done: Future[bool] = Future()
        plant.on_done(lambda: done.set_result(True))
        if timeout_s is None:
            timeout_s = 60.0 + 5e-3 * n
        if stall_s is None:
            stall_s = 3.0 * plant.timeout_s + 5.0
        with single_blas_thread():          # per-sample BLAS work is fastest on one thread
            return self._run(n, done, timeout_s, stall_s)

    def _run(self, n, done, timeout_s, stall_s) -> GraphResult:
        plant = self.plant
        t0 = time.monotonic()
        plant.start()
        last_k, last_t = -1, t0
        assert self.executor is not None, 'the graph is closed'
        while not done.done():
            self.executor.spin_until_future_complete(done, timeout_sec=0.25)
            now = time.monotonic()
            if plant.k != last_k:
                last_k, last_t = plant.k, now
            elif now - last_t > stall_s:
                raise TimeoutError(f'graph stalled at sample {plant.k}: {self.counters()}')
            if now - t0 > timeout_s:
                raise TimeoutError(f'graph did not finish {n} samples in {timeout_s:g} s '
                                   f'(at {plant.k}): {self.counters()}')
        wall = time.monotonic() - t0
        self._wait_recorded(n)
        h = plant.history
        dither, c = np.zeros(n), np.zeros(n)
        codes = registry.driver_codes()
        for name in self.controllers:
            entry = registry.CONTROLLERS[name]
            ch = getattr(self.nodes.get(name), 'history', None)   # None: a node put in later
            c = np.where(h['driver'] == codes[entry.topic], h['u_cmd'] if ch is None else ch['c'], c)
            if entry.dither and ch is not None:
                dither = np.where(np.isnan(ch['dither']), 0.0, ch['dither'])
        self.result = GraphResult(
            config=self.config, dt=plant.dt, y=h['y'].copy(), d=h['d'].copy(), u=h['u'].copy(),
            u_cmd=h['u_cmd'].copy(), dither=dither, c=c, driver=h['driver'].copy(),
            counters=self.counters(), changes=self.changes(), wall_s=wall, x=h['x'].copy())
        return self.result

    def _wait_recorded(self, n: int, timeout_s: float = 10.0) -> None:
        """Bounded wait until every sample consumer has processed the run's last sample (the
        identifier may take its inputs in batches) and the recorder has taken the last plant/y,
        plant/u and every model published (a bag closed earlier would miss the tail); without a
        recorder, a short spin so the last messages reach their subscribers. Streams sent in
        frames (plant/d, pdc/d_hat) are flushed first and waited for too."""
        end = time.monotonic() + timeout_s
        assert self.executor is not None, 'the graph is closed'
        consumers = [node for node in self.nodes.values() if hasattr(node, 'k_next')]
        seen, t_seen = None, time.monotonic()
        while time.monotonic() < end:
            behind = [c.k_next or 0 for c in consumers if (c.k_next or 0) < n]
            if not behind:
                break
            now = time.monotonic()
            if behind != seen:
                seen, t_seen = behind, now
            elif now - t_seen > 0.5:       # one that stopped (or never started) is not waited for
                break
            self.executor.spin_once(timeout_sec=0.005)
        framed = {}                           # streams sent in frames: the last, partial one
        for node in self.nodes.values():
            flush_frames = getattr(node, 'flush_frames', None)
            if flush_frames is not None:
                framed.update(flush_frames())
        rec = self.nodes.get('recorder')
        if rec is None:
            self.spin(0.05)
            return
        ident = self.nodes.get('identifier')
        while True:
            got = rec.received()
            tail = [v for topic, v in got.items() if topic.endswith(('/plant/y', '/plant/u'))]
            frames_ok = all(got[topic] >= sent for topic, sent in framed.items() if topic in got)
            models = [v for topic, v in got.items() if topic.endswith('/identifier/model')]
            models_ok = (ident is None or not models
                         or min(models) >= ident.extra.get('published', 0))
            if tail and min(tail) >= n and models_ok and frames_ok:
                return
            if time.monotonic() > end:
                rec.get_logger().warning(f'recorder has not taken every sample of the run after '
                                         f'{timeout_s:g} s: {got}')
                return
            self.executor.spin_once(timeout_sec=0.005)

    def counters(self) -> dict:
        """``{node: counters}`` (the recorder's ``stats()``)."""
        out = {}
        for name, node in self.nodes.items():
            fn = getattr(node, 'counters', None) or getattr(node, 'stats', None)
            if fn is not None:
                try:
                    out[name] = fn()
                except Exception as exc:  # counters must never break a run's result
                    out[name] = {'error': str(exc)}
        return out

    def changes(self) -> dict:
        """``{node: [(sample index, {parameter: value}), …]}`` of the applied live changes."""
        return {name: list(node.changes) for name, node in self.nodes.items()
                if getattr(node, 'changes', None)}

    def close(self) -> None:
        """Close the recorder (bag complete), destroy the nodes, shut the own context down."""
        import rclpy

        rec = self.nodes.get('recorder')
        if rec is not None:
            try:
                rec.close()
            except Exception as exc:   # report, but still tear the graph down
                print(f'anc_suite.ros.graph: closing the recorder failed: {exc}', file=sys.stderr)
        if self.executor is not None:
            try:
                self.executor.shutdown()
            except Exception:
                pass
            self.executor = None
        for node in self.nodes.values():
            try:
                node.destroy_node()
            except Exception:
                pass
        self.nodes = {}
        if self._own_context and self.context is not None:
            rclpy.try_shutdown(context=self.context)
            self.context = None
