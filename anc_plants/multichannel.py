"""Multichannel FIR plant: K actuators, M sensors, one disturbance source (no ROS).

``make_plant('fir', secondary_path=S, primary_path=P, ...)`` with S of shape (M, K, L) builds a
:class:`MultichannelFirPlant`::

    w(k)    = the disturbance signal (tone, noise or a file, as for the single-channel plant)
    d_m(k)  = (P_m * w)(k)                                  m = 0..M−1
    y_m(k)  = Σ_k' (S_mk' * u_k')(k) + d_m(k) + noise_m(k)

S[m, k, :] is the impulse response from actuator k to sensor m (S[:, :, 0] = 0: u(k) first
affects y(k+1)); P[m, :] from the disturbance source to sensor m ('' → a unit impulse at every
sensor). Either may be an array, a ``.npy`` file of that shape, or an index file (``.json``,
``.yaml``/``.yml``) listing one file per path — S as a nested list M × K of file names, P as a
list of M, both relative to the index file (each file read as the single-channel plant reads a
path: ``.npy``, ``.csv``, ``.wav``, ``.mat``); responses of unequal length are zero-padded.

``step(u)`` takes a length-K array and returns the length-M array y(k+1); ``d``, ``noise`` are
length-M arrays, ``u_applied`` a length-K array, ``x`` the reference (a scalar: the tachometer
sine at the disturbance frequency with its own noise stream, as every plant's). The sensor noise
of sensor m is the column m of blocks drawn from ``default_rng(seed)``; the disturbance and the
reference streams are the single-channel plant's. A schedule and the scenarios are
single-channel features: a multichannel plant refuses them.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from anc_core.schema import Schema

from .base import REFERENCE_STREAM
from .disturbance import DisturbanceSource

#: samples of sensor and reference noise drawn at a time: the same streams as one draw of the
#: disturbance module's BLOCK (a generator's values come in order whatever the chunks), in
#: pieces a sample clock absorbs (4096 × 4 normals took ≈ 300 µs, a late tick every 2 s at 2 kHz)
_DRAW = 256

__all__ = ['multichannel_class', 'MultichannelFirPlant', 'MultichannelLtiPlant', 'is_multichannel',
           'is_multichannel_ss', 'load_paths']

_INDEX_EXT = ('.json', '.yaml', '.yml')
#: parameters of the single-channel plant a multichannel plant does not take
_SINGLE_ONLY = ('scenario', 'scenario_onset_s')
_SCHEDULE_KEYS = ('schedule', 'schedule_param', 'schedule_time_s', 'schedule_value',
                  'schedule_ramp_s')


def _read_index(path: Path):
    text = path.read_text()
    if path.suffix.lower() == '.json':
        return json.loads(text)
    import yaml

    return yaml.safe_load(text)


def _is_file_of(value, exts) -> bool:
    return (isinstance(value, (str, os.PathLike))
            and Path(os.fspath(value)).suffix.lower() in exts)


def is_multichannel(secondary_path) -> bool:
    """Whether a ``secondary_path`` value describes a multichannel plant: a 3-D array, a 3-D
    ``.npy`` file or an index file (``.json``/``.yaml``) of paths."""
    if secondary_path is None or isinstance(secondary_path, str) and secondary_path == '':
        return False
    if _is_file_of(secondary_path, _INDEX_EXT):
        return True
    if _is_file_of(secondary_path, ('.npy',)):
        path = Path(os.fspath(secondary_path)).expanduser()
        if not path.is_file():
            return False            # the single-channel plant names the missing file
        try:
            return np.load(path, mmap_mode='r', allow_pickle=False).ndim == 3
        except (ValueError, OSError, EOFError):
            return False
    if isinstance(secondary_path, (str, os.PathLike)):
        return False
    try:
        return np.ndim(secondary_path) == 3
    except (TypeError, ValueError):
        return False


def _stack(rows: list, shape: tuple) -> np.ndarray:
    """Responses (1-D arrays) in a nested list of ``shape`` → one array (…, L), zero-padded."""
    flat = [r for row in rows for r in row] if len(shape) == 2 else rows
    n = max(r.size for r in flat)
    out = np.zeros((*shape, n))
    for idx in np.ndindex(*shape):
        r = rows[idx[0]][idx[1]] if len(shape) == 2 else rows[idx[0]]
        out[idx][:r.size] = r
    return out


def load_paths(name: str, value, ndim: int, dt: float | None = None,
               resample: bool = False) -> np.ndarray:
    """The paths of parameter ``name`` as a float64 array of ``ndim`` dimensions (the last the
    taps): an array, a ``.npy`` file or an index file (see the module docstring). ValueError
    naming the parameter (and the file) otherwise."""
    from .data import load_signal

    where = name
    if _is_file_of(value, _INDEX_EXT):
        path = Path(os.fspath(value)).expanduser()
        where = f'{name} ({os.fspath(value)})'
        if not path.is_file():
            raise ValueError(f'{where}: no such file')
        try:
            index = _read_index(path)
        except Exception as exc:            # a parser's own error class: one clear line
            raise ValueError(f'{where}: cannot be read as an index file: {exc}') from None
        if isinstance(index, dict):
            index = index.get('paths')
        want = 'a nested list M × K of file names' if ndim == 3 else 'a list of M file names'
        rows = index if isinstance(index, list) and index else None
        if ndim == 3 and rows is not None and not all(
                isinstance(r, list) and r and len(r) == len(rows[0]) for r in rows):
            rows = None
        if rows is None:
            raise ValueError(f'{where}: must list {want} (or a mapping with "paths": that list)')
        base = path.parent

        def one(i, f):
            if not isinstance(f, str):
                raise ValueError(f'{where}: entry {i} must be a file name, got {f!r}')
            p = Path(f).expanduser()
            return load_signal(f'{name}[{i}]', p if p.is_absolute() else base / p, dt,
                               resample=resample)[0]

        if ndim == 3:
            loaded = [[one(f'{m}][{k}', f) for k, f in enumerate(r)] for m, r in enumerate(rows)]
            return _stack(loaded, (len(rows), len(rows[0])))
        return _stack([one(m, f) for m, f in enumerate(rows)], (len(rows),))
    if _is_file_of(value, ('.npy',)):
        path = Path(os.fspath(value)).expanduser()
        where = f'{name} ({os.fspath(value)})'
        if not path.is_file():
            raise ValueError(f'{where}: no such file')
        try:
            value = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise ValueError(f'{where}: {exc}') from None
    elif isinstance(value, (str, os.PathLike)):
        raise ValueError(f'{name} ({os.fspath(value)}): a multichannel path must be a .npy file '
                         f'or an index file (.json, .yaml) of one file per path')
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'{where}: must be an array of numbers') from None
    if arr.ndim != ndim or arr.shape[-1] == 0 or 0 in arr.shape:
        shape = '(M, K, L)' if ndim == 3 else '(M, L)'
        raise ValueError(f'{where}: must have shape {shape}, got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{where}: is not finite')
    return arr


class MultichannelFirPlant(DisturbanceSource):
    """K-input, M-output FIR plant (see the module docstring). Parameters as for
    :class:`anc_plants.data.FirPlant` with ``secondary_path`` of shape (M, K, L) and
    ``primary_path`` of shape (M, Lp) (or '': d_m = w at every sensor); ``u_min``/``u_max``
    limit every actuator."""

    name = 'fir'

    # set by reset / step; declared for the type checker, no values
    _noise_i: int
    _noise_buf: np.ndarray
    _ref_i: int
    _ref_rng: np.random.Generator
    _ref_buf: np.ndarray
    _ref_phase: float
    _wpos: int
    _wbuf: np.ndarray

    def __init__(self, secondary_path, primary_path='', **params):
        from .data import FirPlant

        values = self._common(params, FirPlant, ('secondary_path', 'primary_path'), 'fir')
        S = load_paths('secondary_path', secondary_path, 3, self.dt, values['resample'])
        M, K, L = S.shape
        if np.any(S[:, :, 0] != 0.0):
            scale = float(np.max(np.abs(S)))
            if np.all(np.abs(S[:, :, 0]) <= 1e-9 * scale):
                S = S.copy()
                S[:, :, 0] = 0.0
            else:
                m, k = (int(i) for i in np.argwhere(S[:, :, 0] != 0.0)[0])
                raise ValueError(f'secondary_path: every path must be strictly proper (u(k) first '
                                 f'affects y(k+1)): S[{m}, {k}, 0] = {S[m, k, 0]!r}, not 0')
        if L < 2:
            S = np.zeros((M, K, 2))
        if isinstance(primary_path, str) and primary_path == '':
            P = np.ones((M, 1))
        else:
            P = load_paths('primary_path', primary_path, 2, self.dt, values['resample'])
        if P.shape[0] != M:
            raise ValueError(f'primary_path: must have one path per sensor (M = {M} from '
                             f'secondary_path), got {P.shape[0]}')
        self.params = values
        self.sensors, self.actuators = M, K
        self._S = S
        self._P = P
        # y_u(k+1) = Σ_k' Σ_{i≥1} S[m,k',i] u_k'(k+1−i): the taps 1..L−1 against a time-major
        # doubled ring of u (newest first), one matvec (M × (L−1)K) per sample
        self._n = S.shape[2] - 1
        self._Sflat = np.ascontiguousarray(S[:, :, 1:].transpose(0, 2, 1).reshape(M, -1))
        self._np = P.shape[1]
        self._Pc = np.ascontiguousarray(P)
        self.reset()

    def _common(self, params: dict, single: Any, paths: tuple, name: str) -> dict:
        """The checked parameters other than the paths (the single-channel plant ``single``'s
        without a schedule or a scenario); sets dt, the disturbance file, the amplitude, the
        tone's phase step and the seed."""
        for key in _SCHEDULE_KEYS:
            if params.get(key) not in (None, [], ()):
                raise ValueError(f'{key}: a multichannel plant takes no schedule')
        for key in _SCHEDULE_KEYS:
            params.pop(key, None)
        if params.get('scenario', 'none') != 'none':
            raise ValueError('scenario: a multichannel plant takes no scenario (none only)')
        params.pop('scenario', None)
        params.pop('scenario_onset_s', None)
        specs = {n: s for n, s in single.param_specs().items()
                 if n not in (*_SINGLE_ONLY, *paths)}
        schema = Schema(specs, label=f"plant '{name}' (multichannel)")
        disturbance = params.get('disturbance', 'tone')
        w_array = None
        if not isinstance(disturbance, (str, os.PathLike)):
            w_array, params['disturbance'] = disturbance, '<array>'
        elif isinstance(disturbance, os.PathLike):
            params['disturbance'] = os.fspath(disturbance)
        values = schema.complete(params)
        dt = values['dt']
        if dt is None:
            dt = values['dt'] = 1e-3
        self.dt = float(dt)
        if values['disturbance'] not in ('tone', 'noise'):
            from .data import load_signal
            src = w_array if w_array is not None else values['disturbance']
            self._w_file = load_signal('disturbance', src, self.dt, resample=values['resample'],
                                       response=False)[0]
        else:
            self._w_file = np.zeros(0)
        if values['disturbance_frequency_hz'] is None:
            values['disturbance_frequency_hz'] = 1.0 / (30.0 * self.dt)
        f = values['disturbance_frequency_hz']
        if not 0.0 < f < 0.5 / self.dt:
            raise ValueError(f'disturbance_frequency_hz must be in (0, {0.5 / self.dt:g}) (below '
                             f'the Nyquist frequency), got {f!r}')
        if values['u_min'] >= values['u_max']:
            raise ValueError(f"u_min must be < u_max, got u_min={values['u_min']!r}, "
                             f"u_max={values['u_max']!r}")
        self._amp = float(values['disturbance_amplitude'])
        self._dphase = 2.0 * math.pi * f * self.dt
        self.seed = int(values['seed'])
        return values

    # ------------------------------------------------------------------ the plant's API
    @property
    def period_samples(self) -> int:
        return max(1, int(round(1.0 / (self.params['disturbance_frequency_hz'] * self.dt))))

    @property
    def fs(self) -> float:
        return 1.0 / self.dt

    def impulse_response(self, n: int) -> np.ndarray:
        """The secondary paths S (M, K, n), zero-padded or truncated to n taps."""
        out = np.zeros((self.sensors, self.actuators, int(n)))
        m = min(int(n), self._S.shape[2])
        out[:, :, :m] = self._S[:, :, :m]
        return out

    def primary_impulse_response(self, n: int) -> np.ndarray:
        """The primary paths P (M, n), zero-padded or truncated to n taps."""
        out = np.zeros((self.sensors, int(n)))
        m = min(int(n), self._np)
        out[:, :m] = self._P[:, :m]
        return out

    def frequency_response(self, f) -> np.ndarray:
        """Complex u→y responses S_mk(e^{j2πf·dt}) at frequencies ``f`` (Hz): shape (F, M, K)."""
        f = np.atleast_1d(np.asarray(f, dtype=float))
        i = np.arange(self._S.shape[2])
        return np.einsum('fi,mki->fmk', np.exp(-2j * np.pi * np.outer(f * self.dt, i)), self._S)

    def _draw_noise(self) -> np.ndarray:
        i = self._noise_i
        if i >= _DRAW:
            self._noise_buf = self._rng.standard_normal((_DRAW, self.sensors))
            i = 0
        self._noise_i = i + 1
        return self.params['noise_std'] * self._noise_buf[i]

    def _reference(self) -> float:
        i = self._ref_i
        if i >= _DRAW:
            self._ref_buf = self._ref_rng.standard_normal(_DRAW)
            i = 0
        self._ref_i = i + 1
        return math.sin(self._ref_phase) + self.params['reference_noise_std'] * float(
            self._ref_buf[i])

    def _push_w(self, w: float) -> np.ndarray:
        n = self._np
        p = self._wpos - 1
        if p < 0:
            p = n - 1
        self._wpos = p
        self._wbuf[p] = w
        self._wbuf[p + n] = w
        return self._Pc @ self._wbuf[p:p + n]

    def _reset_paths(self) -> None:
        """The u history at rest; the w history with the steady start's past."""
        self._ubuf = np.zeros((2 * self._n, self.actuators))
        self._upos = 0
        n = self._np
        self._wbuf = np.zeros(2 * n)
        self._wpos = 0
        past = self._w_past(n - 1)
        if past.size:              # after the next push at n−1 the window is buf[n−1 : 2n−1]
            self._wbuf[n:n + past.size] = past
            self._wbuf[:past.size] = past

    def _u_response(self, u: np.ndarray) -> np.ndarray:
        """Push u(k); the response to u at k+1 (M values)."""
        n = self._n
        q = self._upos - 1
        if q < 0:
            q = n - 1
        self._upos = q
        self._ubuf[q] = u
        self._ubuf[q + n] = u
        return self._Sflat @ self._ubuf[q:q + n].reshape(-1)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every state and stream; return y(0) (length M)."""
        if seed is not None:
            seed = int(seed)
            if seed < 0:
                raise ValueError(f'seed must be >= 0, got {seed}')
            self.seed = seed
        p = self.params
        M, K = self.sensors, self.actuators
        self._rng = np.random.default_rng(self.seed)
        self._noise_buf = self._rng.standard_normal((_DRAW, M))
        self._noise_i = 0
        self._reset_source()
        self._reset_paths()
        self.k = 0
        self._kw = 0
        self.u_applied = np.zeros(K)
        self.bad_inputs = 0
        self.d = self._push_w(self._amp * self._w_unit(0))
        self.noise = self._draw_noise()
        self._ref_rng = np.random.default_rng((self.seed, REFERENCE_STREAM))
        self._ref_buf = self._ref_rng.standard_normal(_DRAW)
        self._ref_i = 0
        self._ref_phase = math.remainder(p['reference_phase'], 2.0 * math.pi)
        self.x = self._reference()
        return self.d + self.noise

    def step(self, u) -> np.ndarray:
        """Apply u(k) (length K; clipped to [u_min, u_max], a non-finite entry → 0, counted in
        ``bad_inputs``) over one sample and return y(k+1) (length M)."""
        u = np.array(u, dtype=np.float64).reshape(-1)
        if u.size != self.actuators:
            raise ValueError(f'u must have {self.actuators} values (one per actuator), '
                             f'got {u.size}')
        bad = ~np.isfinite(u)
        if bad.any():
            u[bad] = 0.0
            self.bad_inputs += int(bad.sum())
        p = self.params
        np.clip(u, p['u_min'], p['u_max'], out=u)
        self.u_applied = u
        yu = self._u_response(u)
        self._kw += 1
        self.d = self._push_w(self._amp * self._w_unit(self._kw))
        self.k += 1
        self.noise = self._draw_noise()
        ph = self._ref_phase + 2.0 * math.pi * p['disturbance_frequency_hz'] * self.dt
        self._ref_phase = ph - 2.0 * math.pi if ph > math.pi else ph
        self.x = self._reference()
        return yu + self.d + self.noise

    def run(self, u) -> np.ndarray:
        """Batch helper (no reset): y(k+1..k+N) (N, M) for the inputs ``u`` (N, K)."""
        return np.array([self.step(v) for v in np.asarray(u, dtype=float)])

    def describe(self) -> dict:
        return {'name': self.name, 'dt': self.dt, 'sensors': self.sensors,
                'actuators': self.actuators, **self.params}


def is_multichannel_ss(secondary_ss) -> bool:
    """Whether ``secondary_ss = [A, B, C, D]`` has more than one input (B: n × K, K > 1) or more
    than one output (C: M × n, M > 1)."""
    try:
        _A, B, C, _D = secondary_ss
        B, C = np.asarray(B, dtype=float), np.asarray(C, dtype=float)
    except (TypeError, ValueError):
        return False
    return (B.ndim == 2 and B.shape[1] > 1) or (C.ndim == 2 and C.shape[0] > 1)


def _mimo_ss(name: str, value, inputs: int | None = None):
    """[A, B, C, D] → float64 (A n×n, B n×K, C M×n, D M×K) checked, finite, stable."""
    try:
        A, B, C, D = (np.asarray(v, dtype=np.float64) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: must be [A, B, C, D] of numbers') from None
    A = np.atleast_2d(A)
    n = A.shape[0]
    B = B.reshape(n, -1) if B.size else np.zeros((n, inputs or 1))
    C = np.atleast_2d(C)
    if A.shape != (n, n) or C.shape[1] != n:
        raise ValueError(f'{name}: A must be n × n, B n × K, C M × n; got A {A.shape}, '
                         f'B {B.shape}, C {C.shape}')
    M, K = C.shape[0], B.shape[1]
    if D.size == 1:
        D = np.full((M, K), float(D.reshape(-1)[0]))
    elif D.size == M * K:
        D = D.reshape(M, K)
    else:
        raise ValueError(f'{name}: D must be M × K = {M} × {K} (or a scalar), got {D.shape}')
    for part, arr in zip('ABCD', (A, B, C, D), strict=True):
        if not np.isfinite(arr).all():
            raise ValueError(f'{name}: {part} is not finite')
    if n:
        r = float(np.max(np.abs(np.linalg.eigvals(A))))
        if not r < 1.0:
            raise ValueError(f'{name}: the path is not stable (largest pole magnitude {r:.6g} ≥ 1)')
    return A, B, C, D


class MultichannelLtiPlant(MultichannelFirPlant):
    """K-input, M-output discrete state-space plant (Python only)::

        x(k+1) = A x(k) + B u(k),   y_u(k) = C x(k)            (D = 0: strictly proper)
        z(k+1) = Ap z(k) + Bp w(k), d(k)   = Cp z(k) + Dp w(k)  (one source, M outputs)

    ``secondary_ss = [A, B, C, D]`` (B n × K, C M × n, D = 0), ``primary_ss = [Ap, Bp, Cp, Dp]``
    (Bp a vector, Cp M × n_p, Dp M values; None: d = w at every sensor); the other parameters
    as for :class:`MultichannelFirPlant` (and :class:`anc_plants.data.LtiPlant`). The steady
    start of a tone is the primary path's periodic steady state."""

    name = 'lti'

    def __init__(self, secondary_ss, primary_ss=None, **params):
        from .data import LtiPlant

        for key in ('secondary_tf', 'primary_tf', 'secondary_num', 'secondary_den',
                    'primary_num', 'primary_den'):
            if params.get(key) is not None:
                raise ValueError(f'{key}: a multichannel lti plant takes secondary_ss and '
                                 f'primary_ss (state space)')
            params.pop(key, None)
        values = self._common(params, LtiPlant, ('secondary_num', 'secondary_den',
                                                 'primary_num', 'primary_den'), 'lti')
        A, B, C, D = _mimo_ss('secondary_ss', secondary_ss)
        if np.any(D != 0.0):
            raise ValueError('secondary_ss: D must be 0 (strictly proper: u(k) first affects '
                             'y(k+1))')
        M, K = C.shape[0], B.shape[1]
        if primary_ss is None:
            Ap, Bp, Cp, Dp = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((M, 0)), np.ones((M, 1))
        else:
            Ap, Bp, Cp, Dp = _mimo_ss('primary_ss', primary_ss, inputs=1)
            if Bp.shape[1] != 1 or Cp.shape[0] != M:
                raise ValueError(f'primary_ss: one input (the source) and M = {M} outputs, got '
                                 f'{Bp.shape[1]} and {Cp.shape[0]}')
        self.params = values
        self.sensors, self.actuators = M, K
        self._Au, self._Bu, self._Cu = A, B, C
        self._Ap, self._Bp, self._Cp, self._Dp = Ap, Bp[:, 0], Cp, Dp[:, 0]
        self.reset()

    def _reset_paths(self) -> None:
        self._xu = np.zeros(self._Au.shape[0])
        p = self.params
        n = self._Ap.shape[0]
        z: np.ndarray = np.zeros(n)
        if n and p['steady_start']:
            if p['disturbance'] == 'tone':
                zz = complex(math.cos(self._dphase), math.sin(self._dphase))
                X = np.linalg.solve(zz * np.eye(n) - self._Ap, self._Bp.astype(complex))
                z = (self._amp * X * complex(math.cos(p['disturbance_phase']),
                                             math.sin(p['disturbance_phase']))).imag
            else:
                past = self._w_past(8192 if p['disturbance'] == 'noise'
                                    else min(self._w_file.size, 8192))
                for w in past[::-1]:
                    z = self._Ap @ z + self._Bp * w
        self._z = z

    def _u_response(self, u: np.ndarray) -> np.ndarray:
        self._xu = self._Au @ self._xu + self._Bu @ u
        return self._Cu @ self._xu

    def _push_w(self, w: float) -> np.ndarray:
        d = self._Cp @ self._z + self._Dp * w
        self._z = self._Ap @ self._z + self._Bp * w
        return d

    def impulse_response(self, n: int) -> np.ndarray:
        """The u→y responses (M, K, n): h(0) = 0, h(i) = C A^{i−1} B."""
        out = np.zeros((self.sensors, self.actuators, int(n)))
        X = self._Bu.copy()
        for i in range(1, int(n)):
            out[:, :, i] = self._Cu @ X
            X = self._Au @ X
        return out

    def primary_impulse_response(self, n: int) -> np.ndarray:
        """The source→d responses (M, n): Dp, then Cp Ap^{i−1} Bp."""
        out = np.zeros((self.sensors, int(n)))
        if n:
            out[:, 0] = self._Dp
        x = self._Bp.copy()
        for i in range(1, int(n)):
            out[:, i] = self._Cp @ x
            x = self._Ap @ x
        return out

    def frequency_response(self, f) -> np.ndarray:
        """C (zI − A)⁻¹ B at z = e^{j2πf·dt}: shape (F, M, K)."""
        f = np.atleast_1d(np.asarray(f, dtype=float))
        n = self._Au.shape[0]
        return np.array([self._Cu @ np.linalg.solve(np.exp(2j * np.pi * fi * self.dt) * np.eye(n)
                                                     - self._Au, self._Bu) for fi in f])


def multichannel_class(name: str, params: dict) -> type | None:
    """The multichannel class of the data plant ``name`` when ``params`` give paths of several
    actuators or sensors (``fir``: ``secondary_path`` of shape (M, K, L); ``lti``:
    ``secondary_ss`` with K > 1 inputs or M > 1 outputs); None for a single-channel plant."""
    if name == 'fir' and is_multichannel(params.get('secondary_path')):
        return MultichannelFirPlant
    ss = params.get('secondary_ss')
    if name == 'lti' and ss is not None and is_multichannel_ss(ss):
        return MultichannelLtiPlant
    return None
