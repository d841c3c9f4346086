"""Data-defined plants: your own secondary and primary paths, from arrays or files (no ROS).

``make_plant('fir', secondary_path=..., primary_path=..., dt=...)`` — impulse responses;
``make_plant('lti', secondary_num=..., secondary_den=..., dt=...)`` (or, in Python,
``secondary_tf=[num, den]`` / ``secondary_ss=[A, B, C, D]``) — discrete-time transfer
functions / state space. Both::

    w(k)  = the disturbance signal: A·sin(2πf·k·dt + φ) ('tone'), A·white Gaussian ('noise') or
            A·a recorded signal (a file; looped or followed by zeros)
    d(k)  = (primary path * w)(k)          the noise-free disturbance at y (ground truth)
    y(k)  = (secondary path * u)(k) + d(k) + noise(k)

The secondary path must be strictly proper (h(0) = 0, D = 0: u(k) first affects y(k+1), the
streaming API's ZOH convention); the primary path may have a direct term (the default primary
path is a unit impulse: d = w). ``steady_start`` fills the paths' past with the disturbance's
continuation before k = 0 (the tone, noise, the looped file's tail; zeros for an unlooped file).

Files (:func:`load_signal`): ``.npy``; ``.csv`` (one column, or two ``t, h`` columns whose
spacing must be dt; a header line is skipped); ``.wav`` (``scipy.io.wavfile``, integer formats
scaled to ±1 full scale; mono); ``.mat`` (``scipy.io.loadmat``: the single numeric vector
variable, or the one named by ``path.mat:var``). A file's sample rate (wav, csv with t) must be
1/dt unless ``resample`` is true: then :func:`scipy.signal.resample_poly` converts it (an impulse
response is also scaled by the ratio of the sample periods, so that it describes the same
continuous system). Bad input raises ValueError naming the parameter and the file.
"""
from __future__ import annotations

import math
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from anc_core import kernels as _K

from .base import LinearModelMixin, Param, Plant
from .disturbance import DisturbanceSource

__all__ = ['FirPlant', 'LtiPlant', 'load_signal', 'MAX_TAPS']

#: longest impulse response / recorded disturbance accepted (samples)
MAX_TAPS = 10**7

_ARRAY = '<array>'      # the params value of a path given as an array (Python only)
_SR_RTOL = 1e-9         # sample rates "match" within this relative tolerance


def _split_var(text: str) -> tuple[str, str | None]:
    """``file.mat:var`` → (``file.mat``, ``var``); anything else → (text, None)."""
    head, sep, var = text.rpartition(':')
    if sep and head.lower().endswith('.mat') and var:
        return head, var
    return text, None


def _read_csv(path: Path) -> tuple[np.ndarray, float | None]:
    try:
        data = np.loadtxt(path, delimiter=',', ndmin=2)
    except ValueError:
        data = np.loadtxt(path, delimiter=',', ndmin=2, skiprows=1)   # a header line
    if data.shape[1] == 1:
        return data[:, 0], None
    if data.shape[1] != 2:
        raise ValueError(f'must have one column (h) or two (t, h), got {data.shape[1]}')
    t = data[:, 0]
    if t.size < 2:
        return data[:, 1], None
    step = np.diff(t)
    if not (np.isfinite(step).all() and step[0] > 0
            and np.allclose(step, step[0], rtol=1e-6, atol=0.0)):
        raise ValueError('its t column must be increasing with a uniform spacing')
    return data[:, 1], 1.0 / float(np.mean(step))


def _read_wav(path: Path) -> tuple[np.ndarray, float]:
    from scipy.io import wavfile

    rate, data = wavfile.read(path)
    if data.ndim != 1:
        raise ValueError(f'must be mono (one channel), got shape {data.shape}')
    if data.dtype.kind == 'i':
        data = data / float(2 ** (8 * data.dtype.itemsize - 1))
    elif data.dtype.kind == 'u':            # 8-bit wav: offset binary
        data = (data.astype(np.float64) - 128.0) / 128.0
    return np.asarray(data, dtype=np.float64), float(rate)


def _read_mat(path: Path, var: str | None) -> np.ndarray:
    from scipy.io import loadmat

    doc = loadmat(path)
    names = sorted(k for k, v in doc.items() if not k.startswith('__')
                   and isinstance(v, np.ndarray) and v.dtype.kind in 'iuf')
    if var is not None:
        if var not in doc or var.startswith('__'):
            raise ValueError(f'has no variable {var!r}; numeric variables: {names}')
        return np.asarray(doc[var])
    if len(names) != 1:
        raise ValueError(f'must hold exactly one numeric variable (or name one as '
                         f'file.mat:var), got {names}')
    return np.asarray(doc[names[0]])


def _rate_ratio(target: float, source: float) -> tuple[int, int]:
    frac = Fraction(target / source).limit_denominator(10000)
    return frac.numerator, frac.denominator


def load_signal(name: str, value, dt: float | None, *, resample: bool = False,
                response: bool = True) -> tuple[np.ndarray, float | None]:
    """A 1-D float64 signal from an array or a file, and the file's sample rate (None: unknown).

    Parameters
    ----------
    name : str
        The parameter's name (for messages).
    value : array_like, str or path
        The samples, or a file (see the module docstring).
    dt : float or None
        The plant's sample period (None: not yet known — a rate-carrying file then sets it).
    resample : bool
        Convert a file of another rate to 1/dt (else a ValueError).
    response : bool
        The signal is an impulse response (a resampled one is scaled by dt_new/dt_file).
    """
    where = name
    rate = None
    if isinstance(value, (str, os.PathLike)):
        text, var = _split_var(os.fspath(value))
        path = Path(text).expanduser()
        where = f'{name} ({text})'
        if not path.is_file():
            raise ValueError(f'{where}: no such file')
        ext = path.suffix.lower()
        try:
            if ext == '.npy':
                data = np.load(path, allow_pickle=False)
            elif ext == '.csv':
                data, rate = _read_csv(path)
            elif ext == '.wav':
                data, rate = _read_wav(path)
            elif ext == '.mat':
                data = _read_mat(path, var)
            else:
                raise ValueError(f'unknown file type {ext!r}; use .npy, .csv, .wav or .mat')
        except (ValueError, OSError, EOFError, TypeError, NotImplementedError) as exc:
            msg = str(exc)
            if msg.startswith(where):
                raise
            raise ValueError(f'{where}: {msg}') from None
    else:
        data = value
    try:
        arr = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f'{where}: must be a vector of numbers') from None
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise ValueError(f'{where}: must be a vector (one column), got shape {arr.shape}')
    if arr.size == 0:
        raise ValueError(f'{where}: is empty')
    if arr.size > MAX_TAPS:
        raise ValueError(f'{where}: has {arr.size} samples, more than {MAX_TAPS}')
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f'{where}: is not finite (sample {bad} is {float(arr[bad])!r})')
    if rate is not None and dt is not None and not math.isclose(rate * dt, 1.0, rel_tol=_SR_RTOL):
        if not resample:
            raise ValueError(f'{where}: sample rate {rate:g} Hz does not match 1/dt = '
                             f'{1.0 / dt:g} Hz (set resample: true to convert it)')
        from scipy.signal import resample_poly

        up, down = _rate_ratio(1.0 / dt, rate)
        arr = resample_poly(arr, up, down)
        if response:
            arr = arr * (rate * dt)
        rate = 1.0 / dt
    return np.ascontiguousarray(arr), rate


def _first(h: np.ndarray, n: int) -> np.ndarray:
    """h(0..n−1): the response zero-padded or truncated to n ≥ 1 samples (ValueError else)."""
    n = Param(1, 1, 10**8, kind=int).check('n', n)
    out = np.zeros(n)
    m = min(n, h.size)
    out[:m] = h[:m]
    return out

class _Taps:
    """y = h · [x(k), x(k−1), …] over a doubled ring buffer (one contiguous dot per sample)."""

    def __init__(self, h: np.ndarray):
        self.h = np.ascontiguousarray(h, dtype=np.float64)
        self.n = self.h.size
        self.buf = np.zeros(2 * self.n)
        self.pos = 0
        _K.ready()                 # the FIR kernel loaded before the first sample

    def reset(self, past: np.ndarray) -> None:
        """``past`` = [x(−1), x(−2), …] (newest first; shorter → zeros before it)."""
        self.buf[:] = 0.0
        self.pos = 0      # the next push writes at n−1: x(−j) sits at j−1 and n−1+j
        m = min(self.n, past.size)
        if m:
            # after the next push at pos n−1 the window is buf[n−1 : 2n−1]
            self.buf[self.n:self.n + m] = past[:m]
            self.buf[:m] = past[:m]

    def push(self, x: float) -> float:
        self.pos, y = _K.fir_push(self.h, self.buf, self.pos, self.n, x)
        return y


class _StateSpace:
    """x(k+1) = A x + B w(k), y(k) = C x(k) + D w(k)."""

    def __init__(self, A, B, C, D):
        self.A, self.B, self.C, self.D = A, B, C, float(D)
        self.x = np.zeros(A.shape[0])

    def reset(self, past: np.ndarray, x0: np.ndarray | None = None) -> None:
        self.x = np.zeros(self.A.shape[0]) if x0 is None else x0.copy()
        for w in past[::-1]:
            self.x = self.A @ self.x + self.B * w

    def push(self, w: float) -> float:
        """Take w(k), return y(k) and advance to x(k+1) (the primary path)."""
        y = float(self.C @ self.x) + self.D * w
        self.x = self.A @ self.x + self.B * w
        return y

    def advance(self, u: float) -> float:
        """Take u(k), advance to x(k+1) and return y(k+1) = C x(k+1) (the secondary path: D = 0)."""
        self.x = self.A @ self.x + self.B * u
        return float(self.C @ self.x)


_COMMON_UNITS = {'disturbance_amplitude': 'input units of the primary path',
                 'disturbance_frequency_hz': 'Hz', 'noise_std': 'output units',
                 'u_min': 'actuation units', 'u_max': 'actuation units'}

_SOURCE_PARAMS = {
    'dt': Param(None, 0.0, 1e6, lo_open=True, unit='s', schedulable=False,
                doc='sample period (None: the rate of a .wav or t,h .csv file, else 1e-3 s)'),
    'disturbance': Param('tone', kind=str, schedulable=False,
                         doc="disturbance signal w into the primary path: tone (A·sin), noise "
                             "(A·white Gaussian) or a file of a recorded signal (scaled by A)"),
    'disturbance_loop': Param(True, kind=bool, schedulable=False,
                              doc='a disturbance file is looped (true) or followed by zeros'),
    'resample': Param(False, kind=bool, schedulable=False,
                      doc='convert files of another sample rate to 1/dt (resample_poly) '
                          'instead of refusing them'),
}


class _DataPlant(DisturbanceSource, Plant):
    """The disturbance signal, the paths and the per-sample loop of :class:`FirPlant` and
    :class:`LtiPlant` (subclasses build ``self._sec`` and ``self._pri`` in ``_make_paths``)."""

    COMMON_DEFAULTS = {'disturbance_amplitude': 1.0, 'disturbance_frequency_hz': None,
                       'noise_std': 0.0, 'u_min': -1e6, 'u_max': 1e6}
    UNITS = _COMMON_UNITS
    #: Python-only keywords (arrays) that stand for a path parameter
    _ARRAY_KEYS: tuple[str, ...] = ('disturbance',)

    _sec: _Taps | _StateSpace
    _pri: _Taps | _StateSpace
    _file_rate: float | None
    _kw: int

    def __init__(self, **params):
        self._arrays = {}
        for key in self._ARRAY_KEYS:
            v = params.get(key)
            if v is not None and not isinstance(v, (str, os.PathLike)):
                self._arrays[key] = params[key]
                params[key] = _ARRAY
            elif isinstance(v, os.PathLike):
                params[key] = os.fspath(v)
        super().__init__(**params)

    def _derive_defaults(self, values: dict) -> dict:
        self._file_rate = None
        self._sig = {key: self._signal(key, values, response=key != 'disturbance')
                     for key in self._signal_keys(values)}
        dt = values['dt']
        if dt is None:                  # a .wav / t,h .csv file's rate, else 1 ms
            dt = 1.0 / self._file_rate if self._file_rate else 1e-3
            values['dt'] = dt
        self.dt = float(dt)
        self._w_file = self._sig.get('disturbance', np.zeros(0))
        self._make_paths(values)
        if values['disturbance_frequency_hz'] is None:
            values['disturbance_frequency_hz'] = 1.0 / (30.0 * self.dt)
        return values

    def _signal_keys(self, values: dict) -> list:
        """The parameters whose value is an array or a file to read."""
        return [] if values['disturbance'] in ('tone', 'noise') else ['disturbance']

    def _signal(self, name: str, values: dict, *, response: bool = True):
        """The array or file of parameter ``name``; notes a file's rate when dt is unset."""
        value = self._arrays.get(name, values[name])
        arr, rate = load_signal(name, value, values['dt'], resample=values['resample'],
                                response=response)
        if rate is not None and values['dt'] is None:
            if self._file_rate is not None and not math.isclose(rate, self._file_rate,
                                                                rel_tol=_SR_RTOL):
                raise ValueError(f'{name} ({value}): sample rate {rate:g} Hz differs from the '
                                 f"other file's {self._file_rate:g} Hz (set dt and resample)")
            self._file_rate = rate
        return arr

    def _make_paths(self, values: dict) -> None:
        raise NotImplementedError

    # -- the Plant hooks -------------------------------------------------------------------
    def _build(self) -> None:
        p = self.params
        self._amp = p['disturbance_amplitude']
        self._dphase = 2.0 * math.pi * p['disturbance_frequency_hz'] * self.dt

    def _past_length(self) -> int:
        return 0

    def _reset_state(self) -> None:
        self._reset_source()
        self._reset_paths(self._w_past(self._past_length()))
        self._kw = 0
        self.d = self._pri.push(self._amp * self._w_unit(0))

    def _reset_paths(self, past: np.ndarray) -> None:
        self._sec.reset(np.zeros(0))
        self._pri.reset(past)

    def _advance(self, u: float) -> tuple[float, float]:
        self._kw += 1
        yu = self._sec.push(u)
        d = self._pri.push(self._amp * self._w_unit(self._kw))
        return yu, d


def _strictly_proper(where: str, h0: float) -> None:
    if h0 != 0.0:
        raise ValueError(f'{where}: the secondary path must be strictly proper (u(k) first '
                         f'affects y(k+1)): its direct term is {h0!r}, not 0; prepend a zero '
                         f'sample (one sample of delay) or drop it')


def _where(name: str, value) -> str:
    return name if value in ('', _ARRAY) else f'{name} ({value})'


class FirPlant(_DataPlant):
    """Plant of measured impulse responses (FIR paths), see the module docstring.

    Parameters (keyword)
    ----------
    secondary_path : array_like or file
        u→y impulse response h(0..L−1), h(0) = 0 (|h(0)| ≤ 1e-9·max|h| is taken as 0; '' → a
        one-sample delay, h = [0, 1]).
    primary_path : array_like or file
        w→d impulse response ('' → a unit impulse: d = w).
    dt : float or None
        Sample period, s (None: the rate of a .wav / t,h .csv file, else 1e-3 s).
    disturbance : 'tone' | 'noise' | file
        The disturbance signal w; ``disturbance_loop`` for a file (default true).
    disturbance_amplitude, disturbance_frequency_hz, disturbance_phase, noise_std, u_min,
    u_max, seed, steady_start, schedule…
        As for every plant (frequency default: fs/30; limits ±1e6; no sensor noise;
        ``steady_start`` false: from rest).
    resample : bool
        Convert files of another rate (default false: refuse them).
    """

    name = 'fir'
    PARAMS = {
        'secondary_path': Param('', kind=str, schedulable=False,
                                doc="u→y impulse response file (h(0) = 0; .npy, .csv, .wav, "
                                    ".mat[:var]); '' = a one-sample delay"),
        'primary_path': Param('', kind=str, schedulable=False,
                              doc="disturbance→y impulse response file; '' = a unit impulse "
                                  "(d = the disturbance signal)"),
        **_SOURCE_PARAMS,
    }
    _ARRAY_KEYS = ('secondary_path', 'primary_path', 'disturbance')

    def _signal_keys(self, values: dict) -> list:
        return [k for k in ('secondary_path', 'primary_path') if values[k] != ''] + \
            super()._signal_keys(values)

    def _make_paths(self, values: dict) -> None:
        sec = values['secondary_path']
        h = self._sig.get('secondary_path', np.array([0.0, 1.0]))
        if h[0] != 0.0 and abs(h[0]) <= 1e-9 * float(np.max(np.abs(h))):
            h = h.copy()
            h[0] = 0.0              # round-off (e.g. of resampling), not a direct term
        _strictly_proper(_where('secondary_path', sec), float(h[0]))
        if h.size < 2:
            h = np.zeros(2)
        hp = self._sig.get('primary_path', np.ones(1))
        self._h = h
        self._hp = hp
        self._sec = _Taps(h[1:])
        self._pri = _Taps(hp)

    def _past_length(self) -> int:
        return self._hp.size - 1

    # -- the linear-model helpers (the FIR itself) ------------------------------------------
    def impulse_response(self, n: int) -> np.ndarray:
        """u→y impulse response h(0..n−1) (the secondary path, zero-padded or truncated)."""
        return _first(self._h, n)

    def primary_impulse_response(self, n: int) -> np.ndarray:
        """w→d impulse response (the primary path, zero-padded or truncated)."""
        return _first(self._hp, n)

    def transfer_function(self) -> tuple[np.ndarray, np.ndarray]:
        """``(h, [1.0])``: the FIR in powers of z⁻¹."""
        return self._h.copy(), np.ones(1)

    def frequency_response(self, f) -> np.ndarray:
        """Complex u→y frequency response Σ h(i) e^{−j2πf·i·dt} at frequencies ``f`` (Hz)."""
        f = np.atleast_1d(np.asarray(f, dtype=float))
        i = np.arange(self._h.size)
        return np.exp(-2j * np.pi * np.outer(f * self.dt, i)) @ self._h

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A shift register (A, B, C) of size L−1 (D = 0) — large for long responses."""
        L = self._h.size - 1
        A = np.eye(L, k=-1)
        B = np.zeros(L)
        B[0] = 1.0
        return A, B, self._h[1:].copy()


def _tf_to_ss(name: str, num, den):
    import warnings

    from scipy.signal import BadCoefficients, tf2ss

    num = np.atleast_1d(np.asarray(num, dtype=np.float64))
    den = np.atleast_1d(np.asarray(den, dtype=np.float64))
    if num.ndim != 1 or den.ndim != 1 or num.size == 0 or den.size == 0:
        raise ValueError(f'{name}: num and den must be non-empty vectors')
    if not (np.isfinite(num).all() and np.isfinite(den).all()):
        raise ValueError(f'{name}: num and den must be finite, got {num.tolist()}, {den.tolist()}')
    if den[0] == 0.0:
        raise ValueError(f'{name}: den[0] must not be 0 (powers of z⁻¹, den[0] = 1 usually)')
    size = max(num.size, den.size)         # powers of z⁻¹ → equal-length z-polynomials
    num = np.pad(num, (0, size - num.size)) / den[0]
    den = np.pad(den, (0, size - den.size)) / den[0]
    if size == 1:
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[0])
    with warnings.catch_warnings():     # a leading zero of num (the delay) is intended
        warnings.simplefilter('ignore', BadCoefficients)
        A, B, C, D = tf2ss(num, den)
    return A, B[:, 0], C[0], float(D[0, 0])


def _ss(name: str, value):
    try:
        A, B, C, D = value
    except (TypeError, ValueError):
        raise ValueError(f'{name}: must be [A, B, C, D]') from None
    A = np.atleast_2d(np.asarray(A, dtype=np.float64))
    nx = A.shape[0]
    B = np.asarray(B, dtype=np.float64).reshape(-1)
    C = np.asarray(C, dtype=np.float64).reshape(-1)
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    if A.shape != (nx, nx) or B.size != nx or C.size != nx or D.size != 1:
        raise ValueError(f'{name}: A must be square (nx×nx), B nx×1, C 1×nx, D scalar; got '
                         f'{A.shape}, {B.size}, {C.size}, {D.size}')
    for part, arr in zip('ABCD', (A, B, C, D), strict=True):
        if not np.isfinite(arr).all():
            raise ValueError(f'{name}: {part} is not finite')
    return A, B, C, float(D[0])


def _check_stable(name: str, A: np.ndarray) -> None:
    if A.size:
        r = float(np.max(np.abs(np.linalg.eigvals(A))))
        if not r < 1.0:
            raise ValueError(f'{name}: the path is not stable (largest pole magnitude {r:.6g} '
                             f'≥ 1)')


class LtiPlant(LinearModelMixin, _DataPlant):
    """Plant of discrete-time transfer functions / state-space models, see the module docstring.

    Parameters (keyword)
    ----------
    secondary_num, secondary_den : list of float
        u→y transfer function in powers of z⁻¹, num[0] = 0 (default [0, 1] / [1]: one sample
        of delay). Python: ``secondary_tf=[num, den]`` or ``secondary_ss=[A, B, C, D]`` (D = 0).
    primary_num, primary_den : list of float
        w→d transfer function (default [1] / [1]: d = w); Python: ``primary_tf``, ``primary_ss``.
    dt, disturbance, disturbance_loop, resample and the common parameters
        As for :class:`FirPlant`.

    Both paths must be stable (poles inside the unit circle).
    """

    name = 'lti'
    _sec: _StateSpace
    _pri: _StateSpace
    PARAMS = {
        'secondary_num': Param([0.0, 1.0], kind=list, unit='1', schedulable=False,
                               doc='u→y numerator in powers of z⁻¹ (num[0] = 0)'),
        'secondary_den': Param([1.0], kind=list, unit='1', schedulable=False,
                               doc='u→y denominator in powers of z⁻¹'),
        'primary_num': Param([1.0], kind=list, unit='1', schedulable=False,
                             doc='disturbance→y numerator in powers of z⁻¹'),
        'primary_den': Param([1.0], kind=list, unit='1', schedulable=False,
                             doc='disturbance→y denominator in powers of z⁻¹'),
        **_SOURCE_PARAMS,
    }

    def __init__(self, secondary_tf=None, secondary_ss=None, primary_tf=None, primary_ss=None,
                 **params):
        self._ss_in = {}
        for path, tf, ss in (('secondary', secondary_tf, secondary_ss),
                             ('primary', primary_tf, primary_ss)):
            if tf is not None and ss is not None:
                raise ValueError(f'give {path}_tf or {path}_ss, not both')
            if tf is not None:
                if f'{path}_num' in params or f'{path}_den' in params:
                    raise ValueError(f'give {path}_tf or {path}_num/{path}_den, not both')
                try:
                    num, den = tf
                except (TypeError, ValueError):
                    raise ValueError(f'{path}_tf must be [num, den]') from None
                params[f'{path}_num'] = [float(v) for v in np.atleast_1d(num)]
                params[f'{path}_den'] = [float(v) for v in np.atleast_1d(den)]
            if ss is not None:
                self._ss_in[path] = _ss(f'{path}_ss', ss)
        super().__init__(**params)

    def _path(self, path: str, values: dict):
        if path in self._ss_in:
            name = f'{path}_ss'
            A, B, C, D = self._ss_in[path]
        else:
            name = f'{path}_num/{path}_den'
            A, B, C, D = _tf_to_ss(name, values[f'{path}_num'], values[f'{path}_den'])
        _check_stable(name, A)
        return name, (A, B, C, D)

    def _make_paths(self, values: dict) -> None:
        name, (A, B, C, D) = self._path('secondary', values)
        _strictly_proper(name, D)
        if A.size == 0:                      # a static zero: no dynamics
            A, B, C = np.zeros((1, 1)), np.zeros(1), np.zeros(1)
        self._Au, self._Bu, self._Cu = A, B, C
        _, (Ap, Bp, Cp, Dp) = self._path('primary', values)
        if Ap.size == 0:
            Ap, Bp, Cp = np.zeros((1, 1)), np.zeros(1), np.zeros(1)
        self._Ap, self._Bp, self._Cp, self._Dp = Ap, Bp, Cp, Dp
        self._sec = _StateSpace(A, B, C, 0.0)
        self._pri = _StateSpace(Ap, Bp, Cp, Dp)

    def _advance(self, u: float) -> tuple[float, float]:
        self._kw += 1
        yu = self._sec.advance(u)
        d = self._pri.push(self._amp * self._w_unit(self._kw))
        return yu, d

    def _reset_paths(self, past: np.ndarray) -> None:
        self._sec.reset(np.zeros(0))
        p = self.params
        if p['steady_start'] and p['disturbance'] == 'tone':
            # the periodic steady state of x(k+1) = A x + B w, w = A_d sin(θk): x(0) = Im{X}
            z = complex(math.cos(self._dphase), math.sin(self._dphase))
            n = self._Ap.shape[0]
            X = np.linalg.solve(z * np.eye(n) - self._Ap, self._Bp.astype(complex))
            x0 = (self._amp * X * complex(math.cos(p['disturbance_phase']),
                                          math.sin(p['disturbance_phase']))).imag
            self._pri.reset(np.zeros(0), x0)
        else:
            self._pri.reset(past)

    def _past_length(self) -> int:
        p = self.params
        if p['disturbance'] == 'tone':
            return 0
        if p['disturbance'] == 'noise':
            return 8192
        return min(self._w_file.size, 8192)
