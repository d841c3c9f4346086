"""Scenarios beyond the paper: named changes of the plant or the disturbance, as data.

The entries live in ``config/scenarios.yaml`` (one block per plant; see its header). A plant
built with ``scenario=NAME`` (and optionally ``scenario_onset_s``) runs its nominal run up to the
onset sample k0 = round(onset_s / dt), sample for sample, and from there:

* ``param`` scenarios (``jump``, ``drift``, ``freq-step``, ``sweep``, ``secondary-change``,
  ``secondary-primary-change``) become events of the plant's ``schedule`` (a staircase of
  ``steps`` events for a slow change), the first of them acting over the interval
  (k0 − 1, k0], so that y(k0) is the first output with the new value;
* source scenarios (``two-tone``, ``narrowband``, ``broadband``) drive the primary path with a
  source signal s(k) from a :class:`Source`, held over each sample interval like u (zero-order
  hold), from s(k0 − 1) on; ``narrowband`` and ``broadband`` switch the tone off at the same
  interval (its response rings down through the plant).

A ``param`` entry may list further parameters that change at the same onset under ``with``
(``[{param, path[, steps]}, …]``, each a factor path of its own configured value): the
secondary path and the primary path changing together.

The source's random numbers come from a Generator of their own,
``default_rng((seed, SOURCE_STREAM))``, so the sensor noise, the reference noise and the data
plants' streams are unchanged by a scenario.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from anc_core.paths import config_dir

__all__ = ['SCENARIO_NAMES', 'SOURCE_STREAM', 'Source', 'ToneSource', 'NoiseSource',
           'load_scenarios', 'scenario_spec', 'scenario_changes', 'scenario_events', 'make_source',
           'onset_sample']

#: the scenario names, in the order of the study's table
SCENARIO_NAMES = ('jump', 'drift', 'freq-step', 'sweep', 'two-tone', 'narrowband', 'broadband',
                  'secondary-change', 'secondary-primary-change')

#: the source's noise Generator is ``default_rng((seed, SOURCE_STREAM))``
SOURCE_STREAM = 4

_BLOCK = 4096


@lru_cache(maxsize=4)
def _load(path: str) -> dict:
    import yaml

    with open(path, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: the scenario file must map plant names to scenario blocks')
    return doc


def load_scenarios(path=None) -> dict:
    """``{plant: {'onset_s', 'after_s', NAME: entry, …}}`` from ``config/scenarios.yaml`` (or
    ``path``)."""
    if path is None:
        path = config_dir() / 'scenarios.yaml'
    return _load(str(path))


def scenario_spec(plant: str, name: str, path=None) -> dict:
    """The entry of scenario ``name`` for ``plant`` plus the plant's ``onset_s`` and ``after_s``
    (ValueError naming what is missing)."""
    if name not in SCENARIO_NAMES:
        raise ValueError(f"scenario must be 'none' or one of {SCENARIO_NAMES}, got {name!r}")
    block = load_scenarios(path).get(plant)
    if not isinstance(block, dict) or name not in block:
        raise ValueError(f'scenario {name!r} is not defined for plant {plant!r} '
                         f'(config/scenarios.yaml)')
    entry = dict(block[name])
    entry.setdefault('onset_s', float(block['onset_s']))
    entry.setdefault('after_s', float(block['after_s']))
    return entry


def onset_sample(onset_s: float, dt: float) -> int:
    """k0 = round(onset_s / dt), at least 1 (y(k0) is the first output the scenario changes)."""
    return max(1, int(round(float(onset_s) / dt)))


def _path_value(path: list, t: float) -> float:
    """The factor of a piecewise-linear ``[[t, factor], …]`` path at time ``t`` (held outside)."""
    ts = [float(p[0]) for p in path]
    fs = [float(p[1]) for p in path]
    if t <= ts[0]:
        return fs[0]
    for i in range(1, len(ts)):
        t0, t1, f0, f1 = ts[i - 1], ts[i], fs[i - 1], fs[i]
        if t <= t1:
            return f0 if t1 == t0 else f0 + (f1 - f0) * (t - t0) / (t1 - t0)
    return fs[-1]


def scenario_changes(entry: dict) -> list[dict]:
    """The parameter changes of a ``param`` entry: ``{param, path, steps}`` of the entry itself,
    then one per item of its ``with`` list (ValueError for a malformed item)."""
    first = {'param': entry['param'], 'path': entry['path'], 'steps': entry.get('steps', 1)}
    out = [first]
    extra = entry.get('with', [])
    if not isinstance(extra, list):
        raise ValueError("a param scenario's `with` must be a list of {param, path[, steps]}")
    for i, item in enumerate(extra):
        if not isinstance(item, dict) or not {'param', 'path'} <= set(item) \
                or set(item) - {'param', 'path', 'steps'}:
            raise ValueError(f'with[{i}] of a param scenario must have keys param, path and '
                             f'optionally steps, got {item!r}')
        out.append({'param': item['param'], 'path': item['path'], 'steps': item.get('steps', 1)})
    return out


def scenario_events(entry: dict, base_value: float, k0: int, dt: float) -> list[dict]:
    """The schedule events of a ``param`` scenario: absolute values (``factor`` × the configured
    ``base_value``) at absolute times, the first acting over (k0 − 1, k0].

    One event per path point when ``steps`` is 1 (default: a step at each point); with
    ``steps`` = N > 1, a staircase: N equal intervals over the path's span, each holding the
    path's value at its middle, and a last event at the path's end to its last value."""
    path = entry['path']
    if not path or any(len(p) != 2 for p in path):
        raise ValueError('a param scenario needs path: [[t, factor], ...]')
    t_first = (k0 - 1) * dt
    steps = int(entry.get('steps', 1))
    if steps <= 1:
        return [{'t': t_first + float(t), 'param': entry['param'],
                 'value': base_value * float(f), 'ramp_s': 0.0} for t, f in path]
    t0, t1 = float(path[0][0]), float(path[-1][0])
    span = t1 - t0
    out = [{'t': t_first + t0 + span * i / steps, 'param': entry['param'],
            'value': base_value * _path_value(path, t0 + span * (i + 0.5) / steps), 'ramp_s': 0.0}
           for i in range(steps)]
    out.append({'t': t_first + t1, 'param': entry['param'],
                'value': base_value * _path_value(path, t1), 'ramp_s': 0.0})
    return out


class Source:
    """A source signal s(k) for the primary path, one sample per call.

    ``sample(f_hz) -> (s, r)``: the source value s(k) (disturbance units, held over the sample
    interval [k, k+1)) and its part r(k) of the plant's reference x(k) (unit scale); ``f_hz``
    is the disturbance frequency at k (a tone source follows it). ``replaces_tone``: the plant's
    own tone is switched off at the onset.
    """

    replaces_tone = False

    def sample(self, f_hz: float) -> tuple[float, float]:
        raise NotImplementedError


class ToneSource(Source):
    """A second tone a·sin(φ₂(k)), φ₂ advancing by 2π·ratio·f·dt per sample (phase continuous,
    following the disturbance frequency f); its reference part is the unit sine sin(φ₂)."""

    def __init__(self, amplitude: float, ratio: float, dt: float, phase: float = 0.0):
        self.amplitude = float(amplitude)
        self.ratio = float(ratio)
        self.dt = float(dt)
        self.phase = float(phase)

    def sample(self, f_hz: float) -> tuple[float, float]:
        r = math.sin(self.phase)
        ph = self.phase + 2.0 * math.pi * self.ratio * f_hz * self.dt
        self.phase = ph - 2.0 * math.pi if ph > math.pi else ph
        return self.amplitude * r, r


class NoiseSource(Source):
    """Seeded white Gaussian noise through a filter (second-order sections ``sos``), scaled so
    that s has the rms ``rms``; its reference part is s / rms (unit rms). The filter starts at
    rest at the onset; blocks of :data:`_BLOCK` samples."""

    replaces_tone = True

    def __init__(self, sos: np.ndarray, rms: float, rng: np.random.Generator):
        from scipy.signal import sosfilt, sosfilt_zi

        self._sosfilt = sosfilt
        self.sos = np.asarray(sos, dtype=np.float64)
        self.rms = float(rms)
        self.gain = self.rms / _noise_gain(self.sos)
        self._rng = rng
        self._zi = np.zeros_like(sosfilt_zi(self.sos))
        self._buf = np.zeros(0)
        self._i = 0

    def _refill(self) -> None:
        w = self._rng.standard_normal(_BLOCK)
        self._buf, self._zi = self._sosfilt(self.sos, w, zi=self._zi)
        self._buf = self._buf * self.gain
        self._i = 0

    def sample(self, f_hz: float) -> tuple[float, float]:
        if self._i >= self._buf.size:
            self._refill()
        s = float(self._buf[self._i])
        self._i += 1
        return s, (s / self.rms if self.rms > 0.0 else 0.0)


def _noise_gain(sos: np.ndarray, n: int = 1 << 16) -> float:
    """rms of the filter's output for unit white noise: the 2-norm of its impulse response."""
    from scipy.signal import sosfilt

    imp = np.zeros(n)
    imp[0] = 1.0
    return float(np.sqrt(np.sum(sosfilt(sos, imp) ** 2)))


def make_source(entry: dict, amplitude: float, f_hz: float, dt: float, seed: int) -> Source:
    """The :class:`Source` of a source scenario: ``amplitude`` is the plant's disturbance
    amplitude A (a tone's rms is A/√2), ``f_hz`` its frequency at the onset."""
    kind = entry['kind']
    scale = float(entry.get('amplitude', 1.0))
    if kind == 'two-tone':
        return ToneSource(scale * amplitude, float(entry.get('ratio', 2.0)), dt)
    from scipy.signal import butter, iirpeak, tf2sos

    rng = np.random.default_rng((int(seed), SOURCE_STREAM))
    fs = 1.0 / dt
    rms = scale * amplitude / math.sqrt(2.0)
    if kind == 'narrowband':
        bw = float(entry.get('bandwidth', 0.05))
        b, a = iirpeak(f_hz, 1.0 / bw, fs=fs)
        return NoiseSource(tf2sos(b, a), rms, rng)
    if kind == 'broadband':
        lo, hi = (float(v) for v in entry['band'])
        if not 0.0 < lo < hi < fs / 2:
            raise ValueError(f'broadband band must satisfy 0 < lo < hi < {fs / 2:g}, got {[lo, hi]}')
        sos = butter(int(entry.get('order', 4)), [lo, hi], btype='bandpass', fs=fs, output='sos')
        return NoiseSource(sos, rms, rng)
    raise ValueError(f'unknown scenario kind {kind!r} (param, two-tone, narrowband, broadband)')
