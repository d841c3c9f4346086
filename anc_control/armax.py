"""ARX regressor bookkeeping shared by the STR, the identifier node and the PDC plant model.

Coefficient convention (used by every model message, ``identifier/model``, and by ``theta``
everywhere in ``anc_control``)::

    θ = [a_1 … a_n, b_1 … b_m]          y(t) = Σ_{i=1..n} a_i y(t−i) + Σ_{j=1..m} b_j u(t−j) + e(t)

i.e. eq (6) of the paper with α_i = a_i, β_j = b_j and the c-terms removed (eq 10). The regressor
is eq (7) without the prediction terms:

    φ(t−1) = [y(t−1) … y(t−n), u(t−1) … u(t−m)]            ŷ(t) = φ(t−1)ᵀ θ

As transfer function: ``y = B(q⁻¹)/A(q⁻¹) u`` with ``A = 1 − a_1 q⁻¹ − … − a_n q⁻ⁿ`` and
``B = b_1 q⁻¹ + … + b_m q⁻ᵐ`` (see :func:`arx_polynomials`).

Histories are :class:`anc_control.delayline.DelayLine` doubled ring buffers, so the newest-first
history is always one contiguous slice and a step allocates nothing but the estimator's own work
vector.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from anc_control.delayline import DelayLine
from anc_control.estimators import RESET_THRESHOLD_RECOMMENDED, RLS, Projection
from anc_control.schema import MAX_ORDER, Param, Schema
from anc_core import kernels as _K
from anc_core.core import Core

__all__ = ['ArxModel', 'ArxIdentifier', 'ALGORITHMS', 'Y_LIMIT', 'Y_LIMIT_PARAM', 'IDENTIFIER_SCHEMA',
           'arx_polynomials', 'arx_response', 'arx_frequency_response',
           'arx_frequency_responses_at', 'check_y_limit',
           'RESET_THRESHOLD_PARAM', 'RESET_VALUE_PARAM']

ALGORITHMS = ('rls', 'projection')

#: default plausibility bound on |y| and |u| of :class:`ArxIdentifier` — also the STR's and the
#: PDC's default (:mod:`anc_control.str` and :mod:`anc_control.pdc` import it from here)
Y_LIMIT = 1e12

#: the plausibility bound of the identifier, the STR and the PDC
Y_LIMIT_PARAM = Param(Y_LIMIT, 0.0, math.inf, lo_open=True, finite=False, unit='output units',
                      doc='plausibility bound: a |y| above it is a bad sample (like a non-finite '
                          'y), a |u(k−1)| above it is replaced; inf = only non-finite values')

#: RLS tracking by covariance resetting on a detected change (the identifier's, the STR's and the
#: PDC plant model's; :class:`anc_control.estimators.RLS`)
RESET_THRESHOLD_PARAM = Param(
    0.0, 0.0, math.inf, unit='multiples of the running prediction-error variance',
    doc=f'RLS tracking: P ← reset_value·I when a squared prediction error exceeds this many '
        f'times the running error variance (hold-off n + m samples); 0 = off (the paper); '
        f'recommended {RESET_THRESHOLD_RECOMMENDED:g}')
RESET_VALUE_PARAM = Param(
    1000.0, 0.0, math.inf, lo_open=True, unit='1',
    doc='RLS tracking: P ← reset_value·I on a detected change (reset_threshold); the default is '
        'that of δ')

#: an ARX order of a model copy or a regressor (any size)
_ORDER = Param(1, 1, kind=int, unit='samples')

#: the parameters of :class:`ArxIdentifier` (also the estimator part of the STR's)
IDENTIFIER_SCHEMA = Schema({
    'n': Param(11, 1, MAX_ORDER, kind=int, unit='samples', rebuilds=('estimator',),
               doc='ARX order of the past outputs y(k−1) … y(k−n); a change re-sizes and resets'),
    'm': Param(11, 1, MAX_ORDER, kind=int, unit='samples', rebuilds=('estimator',),
               doc='ARX order of the past inputs u(k−1) … u(k−m); a change re-sizes and resets'),
    'algorithm': Param('rls', kind=str, choices=ALGORITHMS, rebuilds=('estimator',),
                       doc='estimator: RLS, eqs (4)–(5), or projection, eq (18); a change resets it'),
    'delta': Param(1000.0, 0.0, math.inf, lo_open=True, unit='1', rebuilds=('covariance',),
                   doc='RLS initial covariance P(−1) = δ·I; a change re-initialises P (θ kept)'),
    'forgetting': Param(1.0, 0.0, 1.0, lo_open=True, unit='1', rebuilds=('tuning',),
                        doc='RLS forgetting factor λ (1 = the paper)'),
    'eta': Param(0.5, 0.0, 2.0, lo_open=True, hi_open=True, unit='1', rebuilds=('tuning',),
                 doc='projection step η'),
    'c': Param(1.0, 0.0, math.inf, lo_open=True, unit='1', rebuilds=('tuning',),
               doc='projection denominator constant (the paper: 1)'),
    'trace_max': Param(None, 0.0, math.inf, lo_open=True, finite=False, unit='1',
                       rebuilds=('trace_max',),
                       doc='RLS covariance windup bound on trace(P); unset: 1e4·(n + m)·max(δ, 1); '
                           'inf: none'),
    'reset_threshold': replace(RESET_THRESHOLD_PARAM, rebuilds=('tuning',)),
    'reset_value': replace(RESET_VALUE_PARAM, rebuilds=('tuning',)),
    'y_limit': Y_LIMIT_PARAM,
}, label='identifier')


def check_y_limit(y_limit) -> float:
    """``y_limit`` as a float in (0, inf]; ValueError naming it otherwise."""
    return Y_LIMIT_PARAM.check('y_limit', y_limit)


class ArxModel:
    """Past outputs and inputs of an ARX model of orders ``n``, ``m`` (zero initial histories).

    Parameters
    ----------
    n : int
        Auto-regressive order (number of past outputs), ≥ 1.
    m : int
        Moving-average order (number of past inputs), ≥ 1.

    Notes
    -----
    After ``push_u(u(t−1))`` with outputs up to ``y(t−1)`` pushed, :meth:`regressor` is φ(t−1).
    :meth:`push` pushes an output and an input of the *same* time index t; then the regressor is
    φ(t) = the one that predicts y(t+1).
    """

    def __init__(self, n: int, m: int):
        self.n = _ORDER.check('n', n)
        self.m = _ORDER.check('m', m)
        self._y = DelayLine(self.n)
        self._u = DelayLine(self.m)
        self._phi = np.zeros(self.n + self.m)
        self._th: np.ndarray | None = None      # step: the last theta and its views
        self._th_a = self._th_b = self._phi

    def reset(self) -> None:
        """Zero both histories."""
        self._y.clear()
        self._u.clear()

    def push_y(self, y: float) -> None:
        """Shift a new output into the history (it becomes y(t−1) of the next regressor)."""
        self._y.push(y)

    def push_u(self, u: float) -> None:
        """Shift a new input into the history (it becomes u(t−1) of the next regressor)."""
        self._u.push(u)

    def push(self, y: float, u: float) -> None:
        """Push the output and the input of the same time index."""
        self._y.push(y)
        self._u.push(u)

    @property
    def y_history(self) -> np.ndarray:
        """[y(t−1) … y(t−n)], newest first (a read-only view, valid until the next push)."""
        v = self._y.view()
        v.flags.writeable = False
        return v

    @property
    def u_history(self) -> np.ndarray:
        """[u(t−1) … u(t−m)], newest first (a read-only view, valid until the next push)."""
        v = self._u.view()
        v.flags.writeable = False
        return v

    def regressor(self) -> np.ndarray:
        """φ = [y history, u history] (shape (n+m,)). An internal array: copy it to keep it."""
        phi = self._phi
        phi[:self.n] = self._y.view()
        phi[self.n:] = self._u.view()
        return phi

    def predict(self, theta) -> float:
        """φᵀθ for a parameter vector of shape (n+m,) in the module's convention."""
        theta = np.asarray(theta, dtype=np.float64)
        return float(np.dot(theta[:self.n], self._y.view()) + np.dot(theta[self.n:], self._u.view()))

    def step(self, theta, u_prev: float) -> float:
        """Run the model as a simulator: push ``u(t−1)``, return ŷ(t) = φ(t−1)ᵀθ and push it as
        the next past output (an output-error model copy, e.g. the PDC's plant-model copies).
        ``theta``: a float64 array of shape (n+m,) (not checked here: a per-sample path)."""
        # the DelayLine pushes and views inlined (a per-sample path; same operations)
        if theta is not self._th:
            # theta's views, kept while the same array comes (a list: sliced every time)
            if isinstance(theta, np.ndarray):
                self._th = theta
            else:
                self._th, theta = None, np.asarray(theta, dtype=np.float64)
            self._th_a, self._th_b = theta[:self.n], theta[self.n:]
        ul = self._u
        Lu = ul.length
        p = ul._p - 1
        if p < 0:
            p = Lu - 1
        buf = ul._buf
        buf[p] = u_prev
        buf[p + Lu] = u_prev
        ul._p = p
        yl = self._y
        ybuf = yl._buf
        Ly = yl.length
        q = yl._p
        # ndarray.dot is np.dot without its __array_function__ dispatch (the same routine)
        yhat = float(self._th_a.dot(ybuf[q:q + Ly]) + self._th_b.dot(buf[p:p + Lu]))
        q -= 1
        if q < 0:
            q = Ly - 1
        ybuf[q] = yhat
        ybuf[q + Ly] = yhat
        yl._p = q
        return yhat

    def peek(self, theta) -> float:
        """ŷ(t) = φ(t−1)ᵀθ without pushing anything (the output the next :meth:`step` would
        give for an unchanged input history)."""
        n = self.n
        return float(np.dot(theta[:n], self._y.view()) + np.dot(theta[n:], self._u.view()))


def arx_polynomials(theta, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(B, A)`` polynomial coefficients in q⁻¹ (``scipy.signal.lfilter`` form) of θ."""
    theta = np.asarray(theta, dtype=np.float64)
    n, m = _ORDER.check('n', n), _ORDER.check('m', m)
    if theta.shape != (n + m,):
        raise ValueError(f'theta must have shape ({n + m},), got {theta.shape}')
    b = np.concatenate(([0.0], theta[n:]))
    a = np.concatenate(([1.0], -theta[:n]))
    return b, a


def arx_frequency_response(theta, n: int, m: int, w):
    """Complex response B(e^{jω})/A(e^{jω}) of the ARX model θ = [a_1..a_n, b_1..b_m]
    (A = 1 − Σ a_i z⁻ⁱ, B = Σ b_j z⁻ʲ; n ≥ 0, m ≥ 1) at the angular frequencies ``w``
    (rad/sample, = 2π·f·dt; a number or an array): a complex for a number, an array otherwise;
    complex NaN where A vanishes. The one frequency response of the suite's models (the cores'
    ``model_at_tone``, :func:`anc_control.metrics.model_error_at`, the bag plots)."""
    theta = np.asarray(theta, dtype=np.float64)
    if n < 0 or m < 1 or theta.shape != (n + m,):
        raise ValueError(f'theta must hold n + m coefficients (n >= 0, m >= 1); got n={n}, m={m}, '
                         f'{theta.size} values')
    if np.ndim(w) == 0:     # one frequency (the cores' gates, every guard check): the kernel
        return arx_frequency_responses_at((theta,), n, m, w)[0]
    z1 = np.exp(-1j * np.asarray(w, dtype=np.float64))
    a = np.concatenate(([1.0], -theta[:n]))
    b = np.concatenate(([0.0], theta[n:]))
    den = np.polyval(a[::-1], z1)
    zero = den == 0
    out = np.where(zero, complex(math.nan, math.nan),
                   np.polyval(b[::-1], z1) / np.where(zero, 1.0, den))
    return complex(out) if out.ndim == 0 else out


def arx_frequency_responses_at(thetas, n: int, m: int, w: float) -> list[complex]:
    """:func:`arx_frequency_response` of each ARX model of ``thetas`` (arrays of n + m
    coefficients, not checked) at the one frequency ``w`` rad/sample, the same values by one
    kernel call (np.polyval's arithmetic and numpy's complex division); complex NaN where A
    vanishes (a core's per-guard path). e^{−jω} = cos ω − j sin ω: numpy's complex exp of the
    array path gives the same numbers (libm's cos and sin)."""
    w = float(w)
    ths = np.empty((len(thetas), n + m))
    for r, th in enumerate(thetas):
        ths[r] = th
    out = np.empty((len(thetas), 2))
    _K.arx_at(ths, n, m, math.cos(w), -math.sin(w), _K.NUMPY_CMUL_FUSED, out)
    return [complex(re, im) for re, im in out.tolist()]


def arx_response(theta, n: int, m: int, u) -> np.ndarray:
    """Zero-initial-state response y(t) = Σ a_i y(t−i) + Σ b_j u(t−j) of the ARX model to ``u``."""
    # imported here: scipy.signal takes ~1 s to import, and every node would pay it at start
    from scipy.signal import lfilter

    b, a = arx_polynomials(theta, n, m)
    return lfilter(b, a, np.asarray(u, dtype=np.float64))


class ArxIdentifier(Core):
    """Recursive identification of θ = [a_1…a_n, b_1…b_m] from y(k) and the applied u(k−1).

    RLS (with optional forgetting, eqs (4)–(5)) ignores ``eta`` and ``c``; projection (eq (18))
    ignores ``delta``, ``forgetting``, ``trace_max`` and the change detector (it tracks at the
    rate of its step η). ``trace_max`` None is the default bound of
    :class:`anc_control.estimators.RLS`, inf none; ``reset_threshold`` is that class's
    covariance resetting. ``y_limit`` is the STR's and the PDC's plausibility bound.

    The domains are those of :data:`IDENTIFIER_SCHEMA` (ValueError naming the parameter). The
    settings, :meth:`prepare` / :meth:`apply_prepared` / :meth:`configure` (True when the
    estimator was re-sized and reset) are :class:`~anc_core.core.Core`'s.

    Notes
    -----
    :meth:`update` at sample k: forms φ(k−1) from the histories and ``u_prev`` = u(k−1), updates θ
    with (φ(k−1), y(k)), then shifts y(k) into the output history. Afterwards the histories hold
    [y(k) … y(k−n+1)] and [u(k−1) … u(k−m)] — what the one-step-ahead law for u(k) needs.

    A non-finite or implausible (|y| > ``y_limit``) y(k) is a bad sample: θ and P stay untouched,
    and the model prediction φ(k−1)ᵀθ takes its place in the output history (so the histories stay
    aligned in time; 0.0 if the prediction itself is not finite) — what the STR does with a bad
    sample. A non-finite or implausible u(k−1) is replaced by 0.0. They are counted in
    :meth:`diagnostics` (``bad_samples``, ``bad_inputs``). The histories therefore only ever hold
    finite, plausible values, so the estimator is never given a non-finite regressor.
    """

    SCHEMA = IDENTIFIER_SCHEMA
    ALLOCATES = frozenset({'estimator'})

    def __init__(self, n: int = 11, m: int = 11, **values):
        super().__init__(n=n, m=m, **values)

    # -- construction / configuration -------------------------------------------------------
    def _build(self) -> None:
        s = self._p
        p = self.n + self.m
        if s['algorithm'] == 'rls':
            self.estimator: RLS | Projection = RLS(
                p, delta=s['delta'], forgetting=s['forgetting'], trace_max=s['trace_max'],
                reset_threshold=s['reset_threshold'], reset_value=s['reset_value'])
        else:
            self.estimator = Projection(p, eta=s['eta'], c=s['c'])
        self.model = ArxModel(self.n, self.m)
        self.updates = 0
        self.bad_samples = 0
        self.bad_inputs = 0

    @property
    def n(self) -> int:
        """ARX order of the past outputs."""
        return self._p['n']

    @property
    def m(self) -> int:
        """ARX order of the past inputs."""
        return self._p['m']

    @property
    def algorithm(self) -> str:
        return self._p['algorithm']

    def _apply(self, old: dict, new: dict, parts: frozenset) -> bool:
        """A change of ``n``, ``m`` or ``algorithm`` re-sizes and resets the estimator and the
        histories (True); ``delta`` re-initialises the RLS covariance to δ·I keeping θ
        (covariance resetting); ``forgetting``, ``eta``, ``c``, ``trace_max``,
        ``reset_threshold``, ``reset_value``, ``y_limit`` take effect from the next update
        (switching the change detector on starts its error variance and hold-off afresh)."""
        if 'estimator' in parts:
            self._build()
            return True
        est = self.estimator
        if isinstance(est, RLS):
            est.forgetting = new['forgetting']
            est.set_resetting(new['reset_threshold'], new['reset_value'])
            if 'trace_max' in parts:
                est.trace_max = (1e4 * est.n * max(new['delta'], 1.0) if new['trace_max'] is None
                                 else new['trace_max'])
            if 'covariance' in parts:
                est.delta = new['delta']
                est.P = np.asfortranarray(np.eye(est.n) * est.delta)
        else:
            est.eta, est.c = new['eta'], new['c']
        return False

    def reset(self) -> None:
        """θ = 0, P = δ·I, zero histories, counters kept."""
        self.estimator.reset()
        self.model.reset()

    # -- per sample -------------------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """Current estimate [a_1…a_n, b_1…b_m] (a copy)."""
        return self.estimator.theta.copy()

    def _clean_u(self, u_prev) -> float:
        u = float(u_prev)
        lim = self._p['y_limit']
        if not (math.isfinite(u) and -lim <= u <= lim):
            self.bad_inputs += 1
            return 0.0
        return u

    def update(self, y_k: float, u_prev: float) -> float:
        """Update θ with y(k) and the applied u(k−1); returns the a-priori error y(k) − φ(k−1)ᵀθ
        (NaN when y(k) was a bad sample — non-finite or |y| > ``y_limit`` — and no update was
        made)."""
        self.model.push_u(self._clean_u(u_prev))
        phi = self.model.regressor()
        y = float(y_k)
        lim = self._p['y_limit']
        if not (math.isfinite(y) and -lim <= y <= lim):
            self.bad_samples += 1
            self.model.push_y(self._finite_prediction(phi))
            return math.nan
        err = self.estimator.update(phi, y)
        self.updates += 1
        self.model.push_y(y)
        return err

    def observe(self, y_k: float, u_prev: float) -> None:
        """Shift y(k), u(k−1) into the histories without updating θ (a bad y(k) —
        non-finite or |y| > ``y_limit`` — is counted and replaced by the prediction, as in
        :meth:`update`)."""
        self.model.push_u(self._clean_u(u_prev))
        y = float(y_k)
        lim = self._p['y_limit']
        if not (math.isfinite(y) and -lim <= y <= lim):
            self.bad_samples += 1
            y = self._finite_prediction(self.model.regressor())
        self.model.push_y(y)

    def _finite_prediction(self, phi) -> float:
        yp = self.estimator.predict(phi)
        return yp if math.isfinite(yp) else 0.0

    def predict(self, u_next: float | None = None) -> float:
        """One-step prediction of the next output given the next input (default 0)."""
        th = self.estimator.theta
        yh = self.model._y.view()
        uh = self.model._u.view()
        u0 = 0.0 if u_next is None else float(u_next)
        return float(np.dot(th[:self.n], yh) + th[self.n] * u0
                     + np.dot(th[self.n + 1:], uh[:self.m - 1]))

    def diagnostics(self) -> dict:
        """Counters: updates, bad_samples, bad_inputs, windup_events, skipped_updates,
        covariance_resets (RLS: every reset of P — θ restored and P = δ·I after an overflow, or
        P = reset_value·I on a detected change), change_resets (those on a detected change)."""
        return {'updates': self.updates, 'bad_samples': self.bad_samples,
                'bad_inputs': self.bad_inputs,
                'windup_events': int(getattr(self.estimator, 'windup_events', 0)),
                'skipped_updates': int(getattr(self.estimator, 'skipped', 0)),
                'covariance_resets': int(getattr(self.estimator, 'resets', 0)),
                'change_resets': int(getattr(self.estimator, 'change_resets', 0))}
