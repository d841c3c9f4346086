"""Common machinery of the plant simulators: parameter validation, schedule, noise, limits.

A plant is a discrete-time simulator with the streaming API of ``docs/design.md``::

    y0 = plant.reset(seed)          # y(0)
    y1 = plant.step(u0)             # applies u(0) (zero-order hold over one sample), returns y(1)

Its output is ``y(k) = (response to u) + d(k) + noise(k)`` where ``d`` is the noise-free
disturbance-only response and ``noise`` white Gaussian sensor noise.

Subclasses declare their physical parameters in ``PARAMS`` (a dict of :class:`Param`), override
the defaults of the common ones in ``COMMON_DEFAULTS`` and implement ``_build`` (derive the
discrete-time model from the current parameter values), ``_reset_state`` and ``_advance``.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from anc_core import kernels as _K
from anc_core.schema import Param, Schema

from .scenarios import (
    SCENARIO_NAMES,
    make_source,
    onset_sample,
    scenario_changes,
    scenario_events,
    scenario_spec,
)

__all__ = ['Param', 'Plant', 'LinearPlant', 'LinearModelMixin', 'COMMON_PARAMS', 'SCHEDULE_PARAMS',
           'parse_schedule']

_NOISE_BLOCK = 4096
#: read directly each sample; no model rebuild needed
_NO_REBUILD = frozenset({'noise_std', 'reference_noise_std'})

#: the reference's noise Generator is ``default_rng((seed, REFERENCE_STREAM))``: a stream of
#: its own, so the sensor noise (``default_rng(seed)``) and the data plants' disturbance
#: streams (``(seed, 1)``, ``(seed, 2)``) are the same with and without a reference
REFERENCE_STREAM = 3


#: parameters every plant accepts (plants override the defaults in ``COMMON_DEFAULTS`` and the
#: units in ``UNITS``; the base units are the isolator's non-dimensional ones)
COMMON_PARAMS = {
    'disturbance_amplitude': Param(1.0, 0.0, 1e9, unit='1',
                                   doc='amplitude of the sinusoidal disturbance'),
    'disturbance_frequency_hz': Param(1.0, 0.0, math.inf, lo_open=True, unit='cycles/time unit',
                                      doc='frequency of the disturbance'),
    'disturbance_phase': Param(0.0, -1e6, 1e6, unit='rad', schedulable=False,
                               doc='phase φ of the disturbance A·sin(ωt + φ) at t = 0'),
    'noise_std': Param(0.0, 0.0, 1e9, unit='1',
                       doc='standard deviation of the white Gaussian sensor noise'),
    'u_min': Param(-1.0, -1e12, 1e12, unit='1', schedulable=False,
                   doc='lower amplifier limit on u (< u_max)'),
    'u_max': Param(1.0, -1e12, 1e12, unit='1', schedulable=False,
                   doc='upper amplifier limit on u'),
    'seed': Param(0, 0, 2**63 - 1, kind=int, unit='1', schedulable=False,
                  doc='seed of the numpy Generator drawing the sensor noise'),
    'steady_start': Param(False, kind=bool, schedulable=False,
                          doc='start the disturbance response from rest (false, as the paper: the '
                              'disturbance switched on at k = 0) or in its periodic steady state '
                              '(true)'),
    'reference_noise_std': Param(0.01, 0.0, math.inf, unit='1',
                                 doc='standard deviation of the white Gaussian noise of the '
                                     'reference x (plant/x, a unit tachometer sine at the '
                                     'disturbance frequency; own seeded stream)'),
    'reference_phase': Param(0.0, -1e6, 1e6, unit='rad', schedulable=False,
                             doc='phase φ_x of the reference x(k) = sin(ω k dt + φ_x) + noise'),
    'scenario': Param('none', kind=str, choices=('none', *SCENARIO_NAMES), schedulable=False,
                      doc='a named change of the plant or the disturbance from '
                          'config/scenarios.yaml (none: the nominal run); see docs/plants.md'),
    'scenario_onset_s': Param(None, 0.0, 1e9, unit='s (isolator: time units)', schedulable=False,
                              doc='when the scenario starts: y(k0), k0 = round(onset/dt), is the '
                                  'first output it changes (default: the scenario file\'s onset '
                                  'for the plant)'),
}

#: the time-varying schedule in the flat form of ROS parameters (parallel lists)
SCHEDULE_PARAMS = {
    'schedule_param': Param([], kind=list, item=str, schedulable=False,
                            doc='time-varying plant: names of the scheduled parameters'),
    'schedule_time_s': Param([], kind=list, unit='s', schedulable=False,
                             doc='time-varying plant: event times'),
    'schedule_value': Param([], kind=list, unit='the parameter\'s', schedulable=False,
                            doc='time-varying plant: the new values'),
    'schedule_ramp_s': Param([], kind=list, unit='s', schedulable=False,
                             doc='time-varying plant: ramp durations (0 = step; empty = all 0)'),
}

_SCHEDULE_KEYS = ('schedule', 'schedule_param', 'schedule_time_s', 'schedule_value', 'schedule_ramp_s')


def parse_schedule(schedule=None, schedule_param=None, schedule_time_s=None, schedule_value=None,
                   schedule_ramp_s=None) -> list[dict]:
    """Normalise the two schedule forms to a list of ``{'t', 'param', 'value', 'ramp_s'}``.

    ``schedule`` is a list of dicts (``ramp_s`` optional, default 0); the flat ROS-parameter form
    gives parallel lists ``schedule_param`` (str), ``schedule_time_s``, ``schedule_value`` and
    optionally ``schedule_ramp_s`` (float; empty → all 0). Both forms may be given; the events
    are concatenated. Values are not range-checked here (the plant does that).
    """
    events = []
    if schedule is not None:
        if isinstance(schedule, dict) or isinstance(schedule, (str, bytes)):
            raise ValueError('schedule must be a list of {t, param, value, ramp_s} dicts')
        for i, ev in enumerate(schedule):
            if not isinstance(ev, dict):
                raise ValueError(f'schedule[{i}] must be a dict with keys t, param, value[, ramp_s]')
            unknown = set(ev) - {'t', 'param', 'value', 'ramp_s'}
            missing = {'t', 'param', 'value'} - set(ev)
            if unknown or missing:
                raise ValueError(f'schedule[{i}] must have keys t, param, value and optionally ramp_s; '
                                 f'missing {sorted(missing)}, unknown {sorted(unknown)}')
            events.append({'t': ev['t'], 'param': ev['param'], 'value': ev['value'],
                           'ramp_s': ev.get('ramp_s', 0.0)})
    flat = [schedule_param, schedule_time_s, schedule_value]
    if any(x is not None and len(x) > 0 for x in flat) or (schedule_ramp_s is not None
                                                            and len(schedule_ramp_s) > 0):
        names = list(schedule_param or [])
        times = list(schedule_time_s or [])
        values = list(schedule_value or [])
        ramps = list(schedule_ramp_s or [])
        if not (len(names) == len(times) == len(values)):
            raise ValueError('schedule_param, schedule_time_s and schedule_value must have equal lengths, '
                             f'got {len(names)}, {len(times)}, {len(values)}')
        if ramps and len(ramps) != len(names):
            raise ValueError(f'schedule_ramp_s must be empty or have {len(names)} entries, got {len(ramps)}')
        if not ramps:
            ramps = [0.0] * len(names)
        for p, t, v, r in zip(names, times, values, ramps, strict=True):
            events.append({'t': t, 'param': p, 'value': v, 'ramp_s': r})
    return events


class Plant:
    """Base class of the plant simulators (see the module docstring).

    Attributes
    ----------
    name : str
        ``'isolator'``, ``'magnetostrictive'`` or ``'duct'``.
    dt : float
        Sample period (s; non-dimensional time units for the isolator).
    k : int
        Index of the current sample (``y(k)`` was the last output returned).
    period_samples : int
        Samples per disturbance period, rounded to the nearest integer (at least 1).
    u_applied : float
        The last actuation applied (after the amplifier limits); 0.0 after reset.
    d : float
        Disturbance-only output at the current sample (noise-free; the output with u ≡ 0).
    noise : float
        Sensor-noise sample of the current output.
    x : float
        The reference at the current sample: a tachometer-like unit sine at the disturbance
        frequency, x(k) = sin(ω k dt + φ_x) + ``reference_noise_std``·n_x(k), with n_x from a
        Generator of its own (``default_rng((seed, REFERENCE_STREAM))``), so y is unchanged by
        it; the phase follows a scheduled frequency continuously. The duct overrides it with its
        upstream reference microphone (:mod:`anc_plants.duct`).
    params : dict
        Current values of all parameters (including scheduled changes).
    study_samples, quick_samples : int or None
        An experiment's run length in ``anc study`` and in ``anc study --quick`` (None: not a
        study experiment, e.g. a data plant).
    y_unit, u_unit, time_unit : str
        The units of y, of u and of time in reports and figures.
    """

    name = 'plant'
    dt = 1.0
    study_samples: int | None = None
    quick_samples: int | None = None
    y_unit = ''
    u_unit = ''
    time_unit = 's'
    PARAMS: dict[str, Param] = {}
    COMMON_DEFAULTS: dict[str, object] = {}
    #: units of the common parameters where they differ from COMMON_PARAMS'
    UNITS: dict[str, str] = {}
    #: closed lower bound of ``disturbance_frequency_hz`` (None: the open bound 0 of
    #: COMMON_PARAMS); a plant sets a realistic one (the period, in samples, stays bounded)
    FREQ_MIN: float | None = None

    # set by reset / step; declared for the type checker, no values
    k: int
    d: float
    x: float
    source: float
    _src_on: bool
    _src_ref: float
    _tach: float
    _source: Any

    def __init__(self, **params):
        sched_args = {key: params.pop(key) for key in _SCHEDULE_KEYS if key in params}
        values = self.param_specs().complete(params)    # None → the derived default
        values = self._derive_defaults(values)
        if values['u_min'] >= values['u_max']:
            raise ValueError(f"u_min must be < u_max, got u_min={values['u_min']!r}, "
                             f"u_max={values['u_max']!r}")
        self._validate(values)
        self._init_params = dict(values)
        self.params = dict(values)
        self.seed = int(values['seed'])
        self._user_schedule = self._check_schedule(parse_schedule(**sched_args))
        self._set_scenario(values['scenario'], values['scenario_onset_s'])
        self._rng = np.random.default_rng(self.seed)
        self._build()
        self._check_model()
        self.reset()
        if not (math.isfinite(self.d) and math.isfinite(self._y_u0)):
            raise ValueError(self._not_finite_message('initial disturbance response'))

    def _not_finite_message(self, what: str) -> str:
        phys = ', '.join(f'{n}={self.params[n]!r}' for n in self.PARAMS if n in self.params)
        return (f'the discretised {self.name} model ({what}) is not finite for {phys}: one of '
                f'these parameters is too extreme for the sample period {self.dt:g} s; choose '
                f'values nearer the defaults')

    def _check_model(self) -> None:
        """ValueError (naming the physics parameters) unless every array of the discretised
        model that :meth:`_build` made is finite."""
        for key, val in vars(self).items():
            if (isinstance(val, np.ndarray) and val.dtype.kind in 'fc' and key != '_noise_buf'
                    and not np.isfinite(val).all()):
                raise ValueError(self._not_finite_message(key.lstrip('_')))

    # ----------------------------------------------------------------------------------------
    # hooks for subclasses
    def _derive_defaults(self, values: dict) -> dict:
        """Fill parameters whose default is None from the others (e.g. frequency = a mode)."""
        return values

    def _validate(self, values: dict) -> None:
        """Cross-parameter checks (raise ValueError); called at construction and per event."""
        nyq = 0.5 / self.dt
        f = values['disturbance_frequency_hz']
        spec = self.param_specs()['disturbance_frequency_hz']
        left = '(' if spec.lo_open else '['
        if not (f < nyq and (f > spec.lo if spec.lo_open else f >= spec.lo)):
            raise ValueError(f'disturbance_frequency_hz must be in {left}{spec.lo:g}, {nyq:g}) '
                             f'(below the Nyquist frequency), got {f!r}')

    def _build(self) -> None:
        raise NotImplementedError

    def _expm(self, M: np.ndarray) -> np.ndarray:
        """``scipy.linalg.expm(M)`` (a fresh array), remembered for this plant: a schedule
        rebuilds the model at every event, and most of its exponentials (those that the
        scheduled parameter does not enter) are the same as before. The same input gives the
        same bits."""
        from scipy.linalg import expm

        cache = self.__dict__.setdefault('_expm_cache', {})
        key = (M.shape, M.tobytes())
        hit = cache.get(key)
        if hit is None:
            if len(cache) >= 64:
                cache.clear()
            hit = cache[key] = expm(M)
        return hit.copy()

    def _reset_state(self) -> None:
        raise NotImplementedError

    def _advance(self, u: float) -> tuple[float, float]:
        """Advance one sample with the held input u; return (response to u, d) at k+1."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------------
    @classmethod
    def param_specs(cls) -> Schema:
        """The plant's physical and common parameters (:class:`~anc_core.schema.Param`) with
        this plant's defaults and units (the schedule keys are :meth:`schema`'s)."""
        specs = {}
        for n, s in COMMON_PARAMS.items():
            changes: dict[str, Any] = {'unit': cls.UNITS.get(n, s.unit)}
            if n in cls.COMMON_DEFAULTS:
                changes['default'] = cls.COMMON_DEFAULTS[n]
            if n == 'disturbance_frequency_hz' and cls.FREQ_MIN is not None:
                changes.update(lo=float(cls.FREQ_MIN), lo_open=False)
            specs[n] = replace(s, **changes)
        specs.update(cls.PARAMS)
        return Schema(specs, label=f'plant {cls.name!r}')

    @classmethod
    def schema(cls) -> Schema:
        """Every parameter the plant takes in a parameter file: :meth:`param_specs` and the
        flat schedule (``schedule_param``, ``schedule_time_s``, …)."""
        return cls.param_specs() | SCHEDULE_PARAMS

    @classmethod
    def schedulable(cls) -> tuple[str, ...]:
        """Names of the parameters the schedule may change."""
        return tuple(n for n, s in cls.param_specs().items() if s.schedulable)

    def _check_schedule(self, events: list[dict]) -> list[dict]:
        specs = self.param_specs()
        ok = self.schedulable()
        out = []
        for i, ev in enumerate(events):
            p = ev['param']
            if p not in ok:
                raise ValueError(f'schedule event {i}: param must be one of {sorted(ok)}, got {p!r}')
            t = Param(0.0, 0.0).check(f'schedule event {i} t (s)', ev['t'])
            r = Param(0.0, 0.0).check(f'schedule event {i} ramp_s', ev['ramp_s'])
            v = specs[p].check(f'schedule event {i} value of {p}', ev['value'])
            trial = dict(self._init_params)
            trial[p] = v
            self._validate(trial)
            out.append({'t': t, 'param': p, 'value': v, 'ramp_s': r})
        out.sort(key=lambda e: e['t'])
        return out

    def _set_scenario(self, name: str, onset_s: float | None) -> None:
        """Make the schedule (the user's events plus a ``param`` scenario's) and the source
        entry of a source scenario (see :mod:`anc_plants.scenarios`)."""
        self._scn: dict | None = None
        self._src_k0: float = math.inf
        self.scenario_onset_sample: int | None = None
        events = list(self._user_schedule)
        if name != 'none':
            entry = scenario_spec(self.name, name)
            k0 = onset_sample(entry['onset_s'] if onset_s is None else onset_s, self.dt)
            self.scenario_onset_sample = k0
            for change in (scenario_changes(entry) if entry['kind'] == 'param' else []):
                if change['param'] not in self.schedulable():
                    raise ValueError(f'scenario {name!r}: {change["param"]!r} is not a schedulable '
                                     f'parameter of the {self.name} plant')
                base = float(self._init_params[change['param']])
                events += self._check_schedule(scenario_events(change, base, k0, self.dt))
            if entry['kind'] != 'param':
                self._scn = entry
                self._src_k0 = k0 - 1
        events.sort(key=lambda e: e['t'])
        self.schedule = events

    def select_scenario(self, name: str, onset_s: float | None = None) -> None:
        """Choose the scenario of a plant that has not reached the onset yet (``name``
        'none' or one of :data:`~anc_plants.scenarios.SCENARIO_NAMES`): from here the run is
        that of a plant built with ``scenario=name`` — the nominal run before the onset is the
        same for every scenario, so a run can branch there. ValueError once a scenario acted."""
        name = COMMON_PARAMS['scenario'].check('scenario', name)
        if onset_s is not None:
            onset_s = COMMON_PARAMS['scenario_onset_s'].check('scenario_onset_s', onset_s)
        k_acted = self.scenario_onset_sample
        if k_acted is not None and self.k >= k_acted - 1:
            raise ValueError(f'the scenario has started (sample {self.k}, onset {k_acted})')
        if name != 'none':
            entry = scenario_spec(self.name, name)
            k0 = onset_sample(entry['onset_s'] if onset_s is None else onset_s, self.dt)
            if self.k >= k0 - 1:
                raise ValueError(f'scenario onset sample {k0} is not after the current sample '
                                 f'{self.k}')
        self._set_scenario(name, onset_s)
        for values in (self._init_params, self.params):
            values['scenario'] = name
            values['scenario_onset_s'] = onset_s
        t = self.k * self.dt + 1e-9 * self.dt
        self._pending = [e for e in self.schedule if e['t'] > t]
        self._next_t = self._pending[0]['t'] if self._pending else math.inf
        self._source = (None if self._scn is None else
                        make_source(self._scn, self._init_params['disturbance_amplitude'],
                                    self._init_params['disturbance_frequency_hz'], self.dt,
                                    self.seed))

    def _tone_off(self) -> None:
        """Switch the plant's own tone off (from the current sample interval on)."""
        raise ValueError(f'the {self.name} plant cannot switch its tone off (no source scenarios)')

    def _next_source(self) -> None:
        """s(k) and its part of x(k) for the current sample k (once per sample, in order)."""
        if self.k < self._src_k0:
            return
        src = self._source
        assert src is not None
        if not self._src_on:
            self._src_on = True
            if src.replaces_tone:
                self._tach = 0.0
                self._tone_off()
        self.source, self._src_ref = src.sample(self.params['disturbance_frequency_hz'])

    @property
    def period_samples(self) -> int:
        return max(1, int(round(1.0 / (self.params['disturbance_frequency_hz'] * self.dt))))

    @property
    def fs(self) -> float:
        """Sampling rate (1/dt)."""
        return 1.0 / self.dt

    def reset(self, seed: int | None = None) -> float:
        """Reset all state, the schedule and the noise generator; return y(0).

        Parameters
        ----------
        seed : int >= 0 or None
            Seed of the sensor-noise Generator; None → the constructor's ``seed``.
        """
        if seed is not None:
            self.seed = COMMON_PARAMS['seed'].check('seed', seed)
        self._rng = np.random.default_rng(self.seed)
        self._noise_buf = self._rng.standard_normal(_NOISE_BLOCK)
        self._noise_i = 0
        if self.params != self._init_params:
            self.params = dict(self._init_params)
            self._build()
        self._pending = list(self.schedule)
        self._ramps: list[tuple[str, float, float, float, float]] = []
        self._next_t = self._pending[0]['t'] if self._pending else math.inf
        self.k = 0
        self.u_applied = 0.0
        self.bad_inputs = 0
        self._reset_state()
        self.noise = self._draw_noise()
        self._ref_rng = np.random.default_rng((self.seed, REFERENCE_STREAM))
        self._ref_buf = self._ref_rng.standard_normal(_NOISE_BLOCK)
        self._ref_i = 0
        self._ref_phase = math.remainder(self.params['reference_phase'], 2.0 * math.pi)
        self.source = 0.0          # s(k): the scenario's source over [k, k+1) (0: none)
        self._src_ref = 0.0
        self._src_on = False
        self._tach = 1.0
        self._source = (None if self._scn is None else
                        make_source(self._scn, self.params['disturbance_amplitude'],
                                    self.params['disturbance_frequency_hz'], self.dt, self.seed))
        self._next_source()
        self.x = self._reference()
        return self._y_u0 + self.d + self.noise

    _y_u0 = 0.0  # response to u at k = 0 (the state starts at rest)

    def _draw_noise(self) -> float:
        i = self._noise_i
        if i >= _NOISE_BLOCK:
            self._noise_buf = self._rng.standard_normal(_NOISE_BLOCK)
            i = 0
        self._noise_i = i + 1
        return self.params['noise_std'] * float(self._noise_buf[i])

    def _reference_noise(self) -> float:
        """The next sample of the reference's own noise stream (unit variance)."""
        i = self._ref_i
        if i >= _NOISE_BLOCK:
            self._ref_buf = self._ref_rng.standard_normal(_NOISE_BLOCK)
            i = 0
        self._ref_i = i + 1
        return float(self._ref_buf[i])

    def _reference(self) -> float:
        """x(k) at the current phase, with its noise sample: the tachometer (and, with a source
        scenario, the source's own part); a plant with another reference sensor, the duct's
        microphone, overrides this."""
        if self._scn is not None:
            return (self._tach * math.sin(self._ref_phase) + self._src_ref
                    + self.params['reference_noise_std'] * self._reference_noise())
        return math.sin(self._ref_phase) + self.params['reference_noise_std'] * self._reference_noise()

    def _apply_schedule(self) -> None:
        t = self.k * self.dt + 1e-9 * self.dt
        changed = False
        while self._pending and self._pending[0]['t'] <= t:
            ev = self._pending.pop(0)
            p = ev['param']
            self._ramps = [r for r in self._ramps if r[0] != p]
            if ev['ramp_s'] > 0.0:
                self._ramps.append((p, ev['t'], ev['ramp_s'], self.params[p], ev['value']))
            else:
                self.params[p] = ev['value']
                changed = changed or p not in _NO_REBUILD
        self._next_t = self._pending[0]['t'] if self._pending else math.inf
        if self._ramps:
            keep = []
            for p, t0, r, v0, v1 in self._ramps:
                frac = min(1.0, max(0.0, (self.k * self.dt - t0) / r))
                self.params[p] = v0 + (v1 - v0) * frac
                changed = changed or p not in _NO_REBUILD
                if frac < 1.0:
                    keep.append((p, t0, r, v0, v1))
            self._ramps = keep
        if changed:
            self._build()

    def step(self, u: float) -> float:
        """Apply u(k) over one sample period (zero-order hold) and return y(k+1).

        ``u`` is clipped to [u_min, u_max]; a non-finite u is replaced by 0.0 (safe) and counted
        in ``bad_inputs``. Schedule events with ``t <= k·dt`` take effect before this interval.
        """
        u = float(u)
        if not math.isfinite(u):
            u = 0.0
            self.bad_inputs += 1
        p = self.params
        if u > p['u_max']:
            u = p['u_max']
        elif u < p['u_min']:
            u = p['u_min']
        self.u_applied = u
        if self._ramps or self.k * self.dt + 1e-9 * self.dt >= self._next_t:
            self._apply_schedule()
        yu, d = self._advance(u)
        self.k += 1
        self.d = d
        # the sensor noise: _draw_noise inlined (a per-sample path; the same draws)
        i = self._noise_i
        if i >= _NOISE_BLOCK:
            self._noise_buf = self._rng.standard_normal(_NOISE_BLOCK)
            i = 0
        self._noise_i = i + 1
        self.noise = p['noise_std'] * float(self._noise_buf[i])
        ph = self._ref_phase + 2.0 * math.pi * p['disturbance_frequency_hz'] * self.dt
        self._ref_phase = ph - 2.0 * math.pi if ph > math.pi else ph     # kept in (−π, π]
        if self.k >= self._src_k0:
            self._next_source()
        self.x = self._reference()
        return yu + d + self.noise

    def step_block(self, u, noise: np.ndarray | None = None) -> np.ndarray:
        """:meth:`step` for each input of the block ``u`` (N values, applied in order): returns
        y(k+1..k+N), and fills ``noise`` (N values, if given) with each sample's sensor noise.
        The same samples as N calls of :meth:`step`, bit for bit (a linear plant runs the block
        in one kernel call where nothing but the inputs changes within it)."""
        u = np.asarray(u, dtype=np.float64)
        out = np.empty(u.shape[0])
        for i in range(u.shape[0]):
            out[i] = self.step(float(u[i]))
            if noise is not None:
                noise[i] = self.noise
        return out

    def run(self, u) -> np.ndarray:
        """Batch helper: reset is NOT called; returns y(k+1..k+N) for the inputs ``u``."""
        return self.step_block(u)

    def describe(self) -> dict:
        """Current parameter values plus dt and name (for logs and reports)."""
        return {'name': self.name, 'dt': self.dt, **self.params}


class LinearModelMixin:
    """u→y model helpers for plants that set ``_Au, _Bu, _Cu`` (discrete, D = 0)."""

    # provided by the plant (its _build and Plant.dt); declared for the type checker, no values
    _Au: np.ndarray
    _Bu: np.ndarray
    _Cu: np.ndarray
    dt: float

    def impulse_response(self, n: int) -> np.ndarray:
        """u→y impulse response h(0..n−1) of the discrete model at the current parameters.

        h(0) = 0 (the plant is strictly proper: u(k) first affects y(k+1)).
        """
        n = Param(1, 1, 10**8, kind=int).check('n', n)
        h = np.zeros(n)
        if n > 1:
            # x(1) = B, h(i) = C x(i), x(i+1) = A x(i): the free response from B, one kernel call
            x = np.array(self._Bu, dtype=np.float64)
            c = np.ascontiguousarray(self._Cu, dtype=np.float64)
            h[1] = _K.dot(c, x)
            if n > 2:
                zeros = np.zeros(x.size)
                _K.linear_block(np.ascontiguousarray(np.asarray(self._Au, dtype=np.float64).T), x,
                                zeros, np.zeros(n - 2), c, zeros, h[2:], np.empty(n - 2), 0.0,
                                0.0, 2.0 * math.pi)
        return h

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """Discrete u→y transfer function ``(num, den)`` in powers of z⁻¹ (den[0] = 1).

        ``y(k) = Σ num[i] u(k−i) − Σ_{i≥1} den[i] y(k−i)``; num[0] = 0. The same arrays are the
        descending-power z-polynomials of ``scipy.signal.dlti(num, den, dt=plant.dt)``.
        """
        from scipy.signal import ss2tf
        num, den = ss2tf(self._Au, self._Bu[:, None], self._Cu[None, :], np.zeros((1, 1)))
        num = np.asarray(num[0], dtype=float).copy()
        num[0] = 0.0  # D = 0 exactly
        return num, np.asarray(den, dtype=float)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Discrete u→y state-space matrices (A, B, C) with D = 0."""
        return self._Au.copy(), self._Bu.copy(), self._Cu.copy()

    def frequency_response(self, f) -> np.ndarray:
        """Complex u→y frequency response at frequencies ``f`` (cycles per time unit)."""
        f = np.atleast_1d(np.asarray(f, dtype=float))
        n = self._Au.shape[0]
        out = np.empty(f.size, dtype=complex)
        for i, fi in enumerate(f):
            z = np.exp(2j * np.pi * fi * self.dt)
            out[i] = self._Cu @ np.linalg.solve(z * np.eye(n) - self._Au, self._Bu)
        return out


class LinearPlant(LinearModelMixin, Plant):
    """A plant whose u→y and disturbance paths are linear discrete state-space systems.

    Subclasses' ``_build`` must set ``self._Au, self._Bu, self._Cu`` (u path, state xu) and
    ``self._Ad, self._Cd`` (autonomous disturbance path, state z, including the harmonic
    oscillator that generates the disturbance) plus ``self._osc`` (indices of the oscillator's
    [sin, cos] states in z) and ``self._z_plant`` (indices of the plant states in z).
    The two paths are stacked into one block-diagonal system for a single matvec per sample.

    The source of a scenario (:mod:`anc_plants.scenarios`) enters the disturbance path as a
    second, zero-order-held input: ``self._Bs`` (set by ``_build_paths``) is its input vector
    into z for a unit source sample, z(k+1) = Ad z(k) + Bs s(k), the primary path's exact ZOH
    discretisation for the same input that the tone drives (the isolator's force on m1, the
    duct's primary speaker voltage). Without a source the update is the autonomous one.
    """

    # set by the subclass's _build_paths; declared for the type checker, no values
    _Ad: np.ndarray
    _Cd: np.ndarray
    _osc: list[int]
    _z_plant: list[int]
    _Bs: np.ndarray

    def _build(self) -> None:
        self._build_paths()
        nu = self._Au.shape[0]
        nd = self._Ad.shape[0]
        self._Bsrc = np.concatenate([np.zeros(nu), self._Bs])
        A = np.zeros((nu + nd, nu + nd))
        A[:nu, :nu] = self._Au
        A[nu:, nu:] = self._Ad
        B = np.zeros(nu + nd)
        B[:nu] = self._Bu
        self._A = A
        self._AT = np.ascontiguousarray(A.T)    # the compiled update runs down A's columns
        _K.ready()                              # kernels loaded before the first sample
        self._B = B
        self._cu = np.concatenate([self._Cu, np.zeros(nd)])
        self._cd = np.concatenate([np.zeros(nu), self._Cd])
        self._nu = nu

    def _build_paths(self) -> None:
        raise NotImplementedError

    def _steady_plant_state(self, s0: np.ndarray) -> np.ndarray:
        """Plant part of z in the periodic steady state for oscillator state ``s0``.

        With z = [x; s], x(k+1) = Φ x + Γ s, s(k+1) = Ψ s, the steady solution is x = T s with
        T Ψ = Φ T + Γ (a Sylvester equation).
        """
        from scipy.linalg import solve_sylvester
        ip, io = self._z_plant, self._osc
        Phi = self._Ad[np.ix_(ip, ip)]
        Gam = self._Ad[np.ix_(ip, io)]
        Psi = self._Ad[np.ix_(io, io)]
        T = solve_sylvester(Phi, -Psi, -Gam)
        return T @ s0

    def _reset_state(self) -> None:
        nd = self._Ad.shape[0]
        z = np.zeros(nd)
        phi = self.params['disturbance_phase']
        s0 = np.array([math.sin(phi), math.cos(phi)])
        z[self._osc] = s0
        if self.params['steady_start']:
            z[self._z_plant] = self._steady_plant_state(s0)
        self._x = np.concatenate([np.zeros(self._nu), z])
        self.d = float(self._cd @ self._x)

    def _tone_off(self) -> None:
        self._x[[self._nu + i for i in self._osc]] = 0.0

    def _advance(self, u: float) -> tuple[float, float]:
        # x ← A x + B u (+ Bsrc·s with a source) in place, one kernel call (anc_core.kernels)
        return _K.linear_advance(self._AT, self._x, self._B, u, self._Bsrc,
                                 self.source if self._src_on else 0.0, self._cu, self._cd)

    def _block_ok(self) -> bool:
        """The block path applies: nothing but the inputs changes within a block (no schedule,
        ramp or scenario), and neither the step nor the reference is a subclass's own."""
        cls = type(self)
        return (cls.step is Plant.step and cls._reference is Plant._reference
                and cls._advance is LinearPlant._advance and not self._ramps
                and self._next_t == math.inf and self._scn is None and not self._src_on
                and self._src_k0 == math.inf)

    def step_block(self, u, noise: np.ndarray | None = None) -> np.ndarray:
        u = np.array(u, dtype=np.float64)          # a copy: the limits are applied to it
        n = u.shape[0]
        if n == 0 or not self._block_ok():
            return super().step_block(u, noise)
        p = self.params
        bad = ~np.isfinite(u)
        if bad.any():
            u[bad] = 0.0
            self.bad_inputs += int(bad.sum())
        np.minimum(np.maximum(u, p['u_min']), p['u_max'], out=u)
        yu, d = np.empty(n), np.empty(n)
        inc = 2.0 * math.pi * p['disturbance_frequency_hz'] * self.dt
        self._ref_phase = _K.linear_block(self._AT, self._x, self._B, u, self._cu, self._cd, yu,
                                          d, self._ref_phase, inc, 2.0 * math.pi)
        draws = self._draws(n, 'noise')
        assert draws is not None
        nz = draws * p['noise_std']
        self._draws(n - 1, 'ref', keep=False)
        self.k += n
        self.u_applied = float(u[-1])
        self.d = float(d[-1])
        self.noise = float(nz[-1])
        self.x = self._reference()
        if noise is not None:
            noise[:] = nz
        return yu + d + nz

    def _draws(self, n: int, stream: str, keep: bool = True) -> np.ndarray | None:
        """The next ``n`` unit draws of the sensor noise (``stream`` 'noise') or of the
        reference's own noise ('ref'), the buffer refilled as :meth:`step` does; ``keep`` False
        only advances the stream."""
        buf_attr, idx_attr, rng = (('_noise_buf', '_noise_i', self._rng) if stream == 'noise'
                                   else ('_ref_buf', '_ref_i', self._ref_rng))
        out = np.empty(n) if keep else None
        buf, i, j = getattr(self, buf_attr), getattr(self, idx_attr), 0
        while j < n:
            if i >= _NOISE_BLOCK:
                buf = rng.standard_normal(_NOISE_BLOCK)
                setattr(self, buf_attr, buf)
                i = 0
            take = min(n - j, _NOISE_BLOCK - i)
            if out is not None:
                out[j:j + take] = buf[i:i + take]
            i += take
            j += take
        setattr(self, idx_attr, i)
        return out

