"""In-process reference run of plant + controller, no ROS.

The loop below *is* the lockstep contract that the node graph reproduces sample for sample:

* k = 0: ``y(0) = plant.reset(seed)``.
* each k: the plant publishes ``y(k)`` (and the disturbance-only ``d(k)``, the reference
  ``x(k)``); the dither generator provides ``δ(k)`` (controllers that take the dither, unless
  their section says ``dither_source: internal``: then the core draws its own δ(k)); the
  controller computes ``u(k) = controller.step(y(k), x=x(k), u_prev=u_applied(k−1), dither=δ(k))``
  (x passed to the controllers that declare it among their ``inputs``); the plant applies it
  (after its amplifier limits) as ``u_applied(k)`` over one sample period and yields ``y(k+1)``.

Every controlled run is paired with an uncontrolled one (u ≡ 0, same seeds) and with its exact
*floor* by superposition (:func:`superposition_floor`): a second copy of the plant, same seeds
(same disturbance and noise), driven by the controller's output c without the dither δ, out of
the loop; y_floor = (y − y_copy) + noise = (P[H[c+δ]] − P[H[c]]) + noise is what the sensor
noise and the dither leave at the output, through the plant's nonlinearities as they are.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

from anc_compose.experiment import load_experiment
from anc_compose.registry import CONTROLLERS, SECTIONS, controller
from anc_control.blas import single_blas_thread
from anc_control.metrics import run_metrics

__all__ = ['SimResult', 'simulate', 'floor_response', 'superposition_floor', 'reset_count',
           'tail_start', 'make_controller', 'make_dither', 'resolve_config',
           'check_sections', 'CONTROLLER_KINDS', 'model_snapshot', 'Lockstep']

#: ``controller`` choices of a run: 'none' (open loop) or a controller of the registry
CONTROLLER_KINDS = ('none', *CONTROLLERS)


def make_controller(kind: str, params: dict):
    """The core controller object of the registry's controller ``kind`` (``'str'``, ``'pdc'``,
    …) from its node section: every key is checked against the section's parameters (the
    node's own ones, ``realtime_priority`` or ``model_source``, are accepted and not passed on);
    ValueError names the parameter."""
    return controller(kind).make_core(params)


def make_dither(params: dict):
    """The dither generator core of a ``dither`` node section (checked like the node's)."""
    return SECTIONS['dither'].make_core(params)


def check_sections(config: dict) -> None:
    """Check every registry section of ``config`` (``{section: {parameter: value}}``) against
    the parameters its node declares: ValueError naming the section and the parameter. Other
    keys (``controller``, ``samples``) and sections the registry does not know are left alone."""
    for name, values in config.items():
        if name in SECTIONS and isinstance(values, dict):
            try:
                SECTIONS[name].check(values)
            except ValueError as exc:
                raise ValueError(f'{name}: {exc}') from None


@dataclass
class SimResult:
    """Arrays of one in-process run (length ``samples``) and its metrics."""

    config: dict
    dt: float
    y: np.ndarray              # measured output y(k), controlled
    d: np.ndarray              # disturbance-only output response d(k)
    x: np.ndarray              # the plant's reference x(k) (plant/x)
    u: np.ndarray              # actuation the plant applied u(k)
    u_cmd: np.ndarray          # actuation the controller asked for
    dither: np.ndarray         # δ(k) (zeros for STR / uncontrolled)
    c: np.ndarray              # PDC controller output without dither (= u_cmd for the STR)
    y_uncontrolled: np.ndarray
    y_floor: np.ndarray
    metrics: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)
    theta_final: np.ndarray | None = None
    d_hat: np.ndarray | None = None    # the PDC's disturbance estimate d̂(k) (None otherwise)
    model_history: list = field(default_factory=list)   # [(samples, θ)] (``model_every``)
    resets_in_tail: int = 0     # controller resets (FIR, plant model) over the metrics' tail

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.y.size) * self.dt


def resolve_config(config) -> dict:
    """Normalise ``config``: an experiment name, a parameter-file path, or a dict.

    A dict may be a loaded experiment (``{node: params}``) plus the keys ``controller``
    ('none' or a controller of the registry: 'str', 'pdc'), ``samples`` and ``experiment`` (a
    name whose file supplies the defaults that the dict's sections override key by key; a plant
    section naming another ``plant`` keeps only the file's plant parameters the new plant
    declares too — the node's, the disturbance, noise, limits, seed). Every
    section of the registry is checked against its node's parameters (:func:`check_sections`):
    a file valid for the nodes is valid here, and the other way round.
    """
    if isinstance(config, (str, bytes)) or hasattr(config, '__fspath__'):
        config = {'experiment': str(config)}
    config = copy.deepcopy(dict(config))
    base = load_experiment(config.pop('experiment')) if 'experiment' in config else {}
    for section, values in config.items():
        if isinstance(values, dict):
            merged = dict(base.get(section, {}))
            if section == 'plant' and values.get('plant', merged.get('plant')) != merged.get('plant'):
                # another plant: keep what the new one declares too (the node's parameters, the
                # common disturbance, noise, limits, seed); drop the old plant's physics
                keep = SECTIONS['plant'].node_schema({'plant': values['plant']})
                merged = {k: v for k, v in merged.items() if k in keep}
            merged.update(values)
            base[section] = merged
        else:
            base[section] = values
    base.setdefault('controller', next(iter(CONTROLLERS)))
    if base['controller'] not in CONTROLLER_KINDS:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {base['controller']!r}")
    if 'plant' not in base:
        raise ValueError('config has no plant section')
    check_sections(base)
    samples = base.get('samples', base['plant'].get('max_samples', 0))
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f'samples must be an integer >= 1, got {samples!r}')
    base['samples'] = int(samples)
    return base


def _plant(cfg: dict, **override):
    return SECTIONS['plant'].make_core({**cfg['plant'], **override})


def _open_loop(cfg: dict, inputs: np.ndarray | None, **override) -> np.ndarray:
    plant = _plant(cfg, **override)
    n = cfg['samples']
    y = np.empty(n)
    y[0] = plant.reset(cfg['plant'].get('seed', 0))
    if n > 1:
        y[1:] = plant.step_block(np.zeros(n - 1) if inputs is None else inputs[:n - 1])
    return y


def floor_response(config, dither=None) -> np.ndarray:
    """Output of the *floor* run: no disturbance, u = ``dither`` (or 0), same seeds — what sensor
    noise and the dither's own response leave at the output at best."""
    cfg = resolve_config(config)
    return _open_loop(cfg, None if dither is None else np.asarray(dither, dtype=float),
                      disturbance_amplitude=0.0)


def superposition_floor(config, y, c) -> np.ndarray:
    """The exact floor of a run by superposition: ``y`` (the run's output) minus a second copy
    of its plant (same configuration and seeds: the same disturbance and sensor noise) driven
    open loop by ``c`` (the controller's output without the dither, :attr:`SimResult.c`), plus
    that copy's sensor noise: y_floor(k) = (P[H[c+δ]] − P[H[c]])(k) + noise(k), the part of y
    that the dither and the noise leave whatever the controller does — exact for every plant,
    the magnetostrictive stack's hysteresis included (the dither rides on c through it). The
    copy is not in the loop: the run itself is unchanged. For a controller without a dither
    (c = u) it is the sensor noise alone."""
    cfg = resolve_config(config)
    y = np.asarray(y, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    n = y.size
    if c.size < n - 1:
        raise ValueError(f'superposition_floor: {c.size} controller samples for {n} outputs')
    plant = _plant(cfg)
    yc = np.empty(n)
    noise = np.empty(n)
    if n == 0:
        return yc
    yc[0] = plant.reset(cfg['plant'].get('seed', 0))
    noise[0] = plant.noise
    if n > 1:
        yc[1:] = plant.step_block(c[:n - 1], noise=noise[1:])
    return (y - yc) + noise


#: the diagnostics counters that are not a restart of a controller's FIR or plant model (the
#: STR's covariance resets, and the change resets that ``rls_resets`` already counts)
_NOT_RESETS = frozenset({'covariance_resets', 'change_resets', 'rls_change_resets'})


def reset_count(ctrl) -> int:
    """How often a controller core has restarted its FIR or its plant model so far: the sum of
    its ``diagnostics()`` counters named ``*_resets`` (``fir_resets``, ``rls_resets``, …),
    except the covariance and change resets, and ``*_restarts`` (a supervisor's restarts from
    zero weights); 0 for no controller."""
    diag = getattr(ctrl, 'diagnostics', None)
    if diag is None:
        return 0
    return int(sum(int(v) for k, v in diag().items()
                   if k.endswith(('resets', 'restarts')) and k not in _NOT_RESETS
                   and isinstance(v, (int, np.integer))))


def tail_start(samples: int, fraction: float = 0.1) -> int:
    """The first sample of the metrics' tail (:func:`anc_control.metrics.tail`) of a run of
    ``samples`` samples."""
    return int(samples) - max(1, int(round(fraction * int(samples))))


def model_snapshot(ctrl) -> np.ndarray:
    """A copy of the plant model a controller runs, as :attr:`SimResult.model_history` keeps
    it: the guarded model copies' θ (``theta_model``) where the controller has them, else its
    estimate ``theta``."""
    th = getattr(ctrl, 'theta_model', None)
    return np.array(ctrl.theta if th is None else th, dtype=np.float64)


def simulate(config, *, with_reference: bool = True, progress=None,
             model_every: int | None = None) -> SimResult:
    """Run plant + controller for ``samples`` samples in one process and compute the metrics.

    Parameters
    ----------
    config : str, path or dict
        See :func:`resolve_config`.
    with_reference : bool
        Also run the uncontrolled and floor runs (needed for the metrics).
    progress : callable(k, n), optional
        Called every 1000 samples.
    model_every : int, optional
        Keep the controller's plant model (the PDC's guarded model copies' θ, the STR's
        estimate) after every this many samples ≥ 1 in :attr:`SimResult.model_history`.
    """
    if model_every is not None and (isinstance(model_every, bool) or int(model_every) < 1):
        raise ValueError(f'model_every must be an integer >= 1, got {model_every!r}')
    with single_blas_thread():
        return _simulate(resolve_config(config), with_reference, progress, model_every)


def _simulate(cfg: dict, with_reference: bool, progress, model_every=None) -> SimResult:
    loop = Lockstep(cfg, model_every=model_every)
    n = cfg['samples']
    loop.advance(tail_start(n), progress)
    before = reset_count(loop.ctrl)          # the controller's resets before the tail
    loop.advance(n, progress)
    res = loop.result(with_reference)
    res.resets_in_tail = reset_count(loop.ctrl) - before
    return res


def _copy_array(arr: np.ndarray, memo: dict) -> np.ndarray:
    base = arr.base
    if not isinstance(base, np.ndarray) or base.base is not None:
        return arr.__deepcopy__(memo)
    new_base = copy.deepcopy(base, memo)
    offset = arr.__array_interface__['data'][0] - base.__array_interface__['data'][0]
    out = np.ndarray(arr.shape, arr.dtype, buffer=new_base, offset=offset, strides=arr.strides)
    memo[id(arr)] = out
    return out


def deepcopy_with_views(obj):
    """``copy.deepcopy(obj)``, except that an array that is a view of another array stays a
    view of that array's copy: the cores keep views as attributes (the PDC's model halves
    ``_a``/``_b`` of its guarded θ, the ARX models' parameter halves), which a plain deepcopy
    would turn into independent arrays. Not thread-safe (it swaps the ndarray copier of
    :mod:`copy` for the duration of the call)."""
    dispatch = copy._deepcopy_dispatch          # type: ignore[attr-defined]
    old = dispatch.get(np.ndarray)
    dispatch[np.ndarray] = _copy_array
    try:
        return copy.deepcopy(obj)
    finally:
        if old is None:
            del dispatch[np.ndarray]
        else:
            dispatch[np.ndarray] = old


class Lockstep:
    """The lockstep loop of :func:`simulate`, resumable between samples: ``advance(k)`` runs the
    samples up to k (exclusive), ``branch()`` copies the whole run (plant, controller, dither,
    arrays) so that two continuations can differ from a common past, ``result()`` makes the
    :class:`SimResult`. ``simulate(cfg)`` is ``Lockstep(cfg).advance(n)`` then ``result()``.

    A branch at sample k continues from the same state; changing its plant's scenario there
    (:meth:`anc_plants.base.Plant.select_scenario`, before the onset) or freezing its controller
    (``controller.configure(freeze=True)``, the fixed baseline) gives the run that starts with
    that scenario, or that freezes then, sample for sample.
    """

    def __init__(self, cfg: dict, model_every: int | None = None):
        n = cfg['samples']
        self.cfg = cfg
        self.kind = kind = cfg['controller']
        self.plant = _plant(cfg)
        self.dt = float(self.plant.dt)
        entry = CONTROLLERS.get(kind)
        self.ctrl = make_controller(kind, cfg.get(kind, {})) if entry is not None else None
        self.dithered = entry is not None and entry.dither
        own_dither = self.dithered and cfg.get(kind, {}).get('dither_source') == 'internal'
        self.dither_gen = make_dither(cfg.get('dither', {})) if self.dithered and not own_dither else None
        self.model_every = model_every
        self.y = np.empty(n)
        self.d = np.empty(n)
        self.x = np.empty(n)
        self.u = np.empty(n)
        self.u_cmd = np.empty(n)
        self.dith = np.zeros(n)
        self.c = np.zeros(n)
        self.d_hat = np.full(n, math.nan) if hasattr(self.ctrl, 'd_hat') else None
        self.models: list = []
        self.yk = self.plant.reset(cfg['plant'].get('seed', 0))
        self.u_prev: float | None = None
        self.k = 0

    def branch(self) -> Lockstep:
        """An independent copy of the run at its current sample (:func:`deepcopy_with_views`)."""
        return deepcopy_with_views(self)

    def advance(self, k_end: int, progress=None) -> Lockstep:
        """Run samples ``self.k`` … ``k_end − 1`` (BLAS on one thread, as in :func:`simulate`:
        its threads would round the larger products differently)."""
        with single_blas_thread():
            return self._advance(k_end, progress)

    def _advance(self, k_end: int, progress=None) -> Lockstep:
        plant, ctrl, dither_gen = self.plant, self.ctrl, self.dither_gen
        if ctrl is not None:
            step = ctrl.step           # step(y, *, x, u_prev, dither, theta): every core's
        y, d, x, u, u_cmd, dith, c, d_hat = (self.y, self.d, self.x, self.u, self.u_cmd, self.dith,
                                             self.c, self.d_hat)
        dithered, model_every, n = self.dithered, self.model_every, y.size
        models = self.models
        yk, u_prev = self.yk, self.u_prev
        for k in range(self.k, int(k_end)):
            y[k] = yk
            d[k] = plant.d
            x[k] = xk = plant.x
            if ctrl is None:
                uk = 0.0
            elif dithered:
                delta = None if dither_gen is None else dither_gen.sample()
                uk = step(yk, x=xk, u_prev=u_prev, dither=delta)
                dith[k] = ctrl.dither
                c[k] = ctrl.c
                if d_hat is not None:
                    d_hat[k] = ctrl.d_hat
            else:
                uk = step(yk, x=xk, u_prev=u_prev)
                c[k] = uk
            u_cmd[k] = uk
            yk = plant.step(uk)
            u[k] = u_prev = plant.u_applied
            if progress is not None and k % 1000 == 0:
                progress(k, n)
            if model_every and ctrl is not None and (k + 1) % model_every == 0:
                models.append((k + 1, model_snapshot(ctrl)))
        self.yk, self.u_prev = yk, u_prev
        self.k = max(self.k, int(k_end))
        return self

    def result(self, with_reference: bool = False) -> SimResult:
        """The :class:`SimResult` of the samples run so far (the whole run once it ended)."""
        cfg, ctrl, kind, dt = self.cfg, self.ctrl, self.kind, self.dt
        y = self.y
        n = y.size
        res = SimResult(config=cfg, dt=dt, y=y, d=self.d, x=self.x, u=self.u, u_cmd=self.u_cmd,
                        dither=self.dith, c=self.c, y_uncontrolled=np.full(n, math.nan),
                        y_floor=np.full(n, math.nan), d_hat=self.d_hat, model_history=self.models)
        if ctrl is not None:
            res.diagnostics = dict(getattr(ctrl, 'diagnostics', lambda: {})())
            theta = getattr(ctrl, 'theta', None)
            res.theta_final = None if theta is None else np.array(theta, dtype=float)
        if with_reference:
            res.y_uncontrolled = y if kind == 'none' else _open_loop(cfg, None)
            res.y_floor = superposition_floor(cfg, y, self.c)
            res.metrics = run_metrics(res.y_uncontrolled, y, res.y_floor, dt,
                                      self.plant.period_samples)
        return res
