"""Tracking estimators for slow changes: constant-trace RLS beside covariance resetting.

Covariance resetting (:class:`anc_control.estimators.RLS` with ``reset_threshold``) catches a
jump: one large prediction error makes P large again. A slow drift never makes one, and a
converged RLS with λ = 1 has a P so small that it barely follows. The constant-trace algorithm
(Åström & Wittenmark, *Adaptive Control*, §11.5) keeps the estimator alert all the time::

    K  = P φ / (λ + φᵀ P φ)
    θ ← θ + K (y − φᵀ θ)
    P̄  = (P − P φ φᵀ P / (λ + φᵀ P φ)) / λ
    P ← c₁ · P̄ / trace(P̄) + c₂ · I,        c₁ + n·c₂ = ``trace``,  c₂ = ``floor``·trace / n

so trace(P) is ``trace`` after every update: the information the data bring shrinks P along the
directions they excite, the normalisation hands the trace back, and the floor c₂·I keeps every
direction's gain from vanishing (a random-walk model of θ of variance c₂ per sample, as in a
Kalman filter) and P positive definite. P never winds up (its trace is fixed) and never goes to
zero. Only the upper triangle of P is kept and updated (symmetric rank-one update, ``dsyr``), so
P stays exactly symmetric over any number of updates: the plain textbook update
P − K φᵀ P drifts from symmetry by rounding and diverged over 10⁵ samples at λ = 0.999.

:class:`ConstantTraceRLS` has the interface of :class:`~anc_control.estimators.RLS` (``update``,
``predict``, ``reset``, ``theta``, ``P``, ``trace``, ``covariance``, ``set_resetting`` and the
counters) so that any user of an RLS can take it; :class:`TrackingIdentifier` is the ARX
identifier that builds it (the STR's estimator when ``tracking`` is ``constant_trace``).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas

from anc_control.armax import ArxIdentifier
from anc_control.estimators import ChangeDetector
from anc_control.schema import COUNT, Param

__all__ = ['TRACKING_MODES', 'TRACKING_PARAM', 'TRACE_PARAM', 'TRACE_FLOOR', 'ConstantTraceRLS',
           'TrackingIdentifier', 'make_identifier']

#: the STR's tracking methods: covariance resetting on a detected change (the RLS of
#: :mod:`anc_control.estimators`, ``reset_threshold``), or the constant-trace RLS
TRACKING_MODES = ('reset', 'constant_trace')

#: share of the trace that the floor c₂·I holds (c₁/c₂ per direction ≈ n/1e-2: the ratio of
#: 10⁴ that Åström & Wittenmark recommend, for the tens to hundreds of parameters here)
TRACE_FLOOR = 1e-2

TRACKING_PARAM = Param('reset', kind=str, choices=TRACKING_MODES, read_only=True,
                       doc='RLS tracking: reset = covariance resetting on a detected change '
                           '(reset_threshold); constant_trace = trace(P) held at `trace` after '
                           'every update (slow drifts; with estimator rls only); fixed at start')
TRACE_PARAM = Param(None, 0.0, 1e12, lo_open=True, unit='1', read_only=True,
                    doc='constant_trace: trace(P) after every update, in the squared units of '
                        'θ over those of y (unset: the number of parameters n + m); fixed at '
                        'start')


class ConstantTraceRLS(ChangeDetector):
    """RLS whose covariance is normalised to a constant trace after every update (module notes).

    Parameters
    ----------
    n_params : int
        Number of parameters (≥ 1).
    trace : float
        trace(P) after every update, in (0, 1e12].
    delta : float
        P(−1) = δ·I before the first update, δ ∈ (0, ∞) (the first update normalises it).
    forgetting : float
        λ ∈ (0, 1] of the gain's denominator (the normalisation makes it the weight of the new
        sample against the prior, not a memory).
    floor : float
        Share of the trace in the floor c₂·I, in (0, 1) (default :data:`TRACE_FLOOR`).
    theta0 : array_like, optional
        Initial parameters (default zeros).
    reset_threshold, reset_value : float
        As for :class:`~anc_control.estimators.RLS`: on a detected change (squared a-priori
        error above ``reset_threshold`` × the running error variance; 0 = off) P ← the
        isotropic (trace / n)·I before the update (``reset_value`` is accepted and not used:
        the trace is fixed).

    Counters as the RLS's: ``skipped`` (a non-positive or non-finite innovation variance, or
    an overflow of the a-priori error or the gain: state untouched), ``resets`` (P lost, or
    θ overflowed and was put back: P ← (trace / n)·I), ``change_resets``, ``windup_events``
    (always 0: the trace cannot wind up).
    """

    def __init__(self, n_params: int, trace: float, delta: float = 1000.0,
                 forgetting: float = 1.0, floor: float = TRACE_FLOOR, theta0=None,
                 reset_threshold: float = 0.0, reset_value: float | None = None):
        self.n = COUNT.check('n_params', n_params)
        self.trace_target = Param(1.0, 0.0, 1e12, lo_open=True).check('trace', trace)
        self.delta = Param(1.0, 0.0, math.inf, lo_open=True).check('delta', delta)
        self.forgetting = Param(1.0, 0.0, 1.0, lo_open=True).check('forgetting', forgetting)
        self.floor = Param(0.1, 0.0, 1.0, lo_open=True, hi_open=True).check('floor', floor)
        self.trace_max = math.inf       # the RLS's windup bound: none needed
        if theta0 is None:
            self._theta0 = np.zeros(self.n)
        else:
            th = np.asarray(theta0, dtype=np.float64)
            if th.shape != (self.n,) or not np.isfinite(th).all():
                raise ValueError(f'theta0 must be finite with shape ({self.n},), got {th.shape}')
            self._theta0 = th.copy()
        self.windup_events = 0
        self.skipped = 0
        self.resets = 0
        self.change_resets = 0
        self.reset_threshold = 0.0
        self.reset_value: float | None = None
        self.set_resetting(reset_threshold, reset_value)
        self.reset()

    # -- the RLS's interface ------------------------------------------------------------------
    def reset(self) -> None:
        """θ = θ0, P = δ·I, a fresh change detector."""
        self._clear_detector()
        self.theta = self._theta0.copy()
        self._theta_prev = np.empty(self.n)
        self.P = np.eye(self.n) * self.delta

    @property
    def P(self) -> np.ndarray:
        """The covariance (Fortran order; only the upper triangle is maintained)."""
        return self._P

    @P.setter
    def P(self, value) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (self.n, self.n):
            raise ValueError(f'P must have shape ({self.n}, {self.n}), got {value.shape}')
        self._P = np.array(value, dtype=np.float64, order='F', copy=True)
        self._diag = self._P.ravel(order='K')[::self.n + 1]       # a view of the diagonal

    def _isotropic(self) -> None:
        self.P = np.eye(self.n) * (self.trace_target / self.n)

    def predict(self, phi) -> float:
        """One-step prediction ŷ = φᵀθ."""
        return float(np.dot(phi, self.theta))

    def trace(self) -> float:
        """trace(P)."""
        return float(np.sum(self._diag))

    def covariance(self) -> np.ndarray:
        """The full symmetric covariance (a copy)."""
        upper = np.triu(self._P)
        return upper + np.triu(upper, 1).T

    def _restart_covariance(self) -> None:
        """On a detected change: the isotropic (trace / n)·I (the trace is fixed)."""
        self._isotropic()

    def update(self, phi, y: float) -> float:
        """Update with regressor φ(t−1) and measurement y(t); returns the a-priori error.

        ValueError (state untouched) for a non-finite φ or y or a wrongly shaped φ; a finite φ,
        y never raise and never make θ or P non-finite (see the class notes)."""
        n = self.n
        phi = np.asarray(phi, dtype=np.float64)
        if phi.shape != (n,):
            raise ValueError(f'regressor phi must have shape ({n},), got {phi.shape}')
        theta = self.theta
        err = float(y) - blas.ddot(phi, theta)
        if not math.isfinite(err):
            if math.isfinite(float(y)) and np.isfinite(phi).all():
                self.skipped += 1
                return err
            raise ValueError('ConstantTraceRLS.update: non-finite regressor or measurement')
        if self.reset_threshold > 0.0:
            self._detect(err)
        lam = self.forgetting
        P = self._P
        pphi = blas.dsymv(1.0, P, phi)                  # upper triangle
        denom = lam + blas.ddot(phi, pphi)
        gain = err / denom if denom > 0.0 and math.isfinite(denom) else math.nan
        if not math.isfinite(gain):
            self.skipped += 1
            return err
        prev = self._theta_prev
        prev[:] = theta
        theta += gain * pphi
        if not np.isfinite(theta).all():
            theta[:] = prev                              # overflow: θ back, P isotropic
            self._isotropic()
            self.resets += 1
            return err
        blas.dsyr(-1.0 / denom, pphi, 0, 1, 0, n, P, 1)  # P − PφφᵀP/denom, upper triangle
        tr = float(np.sum(self._diag))
        if not (tr > 0.0 and math.isfinite(tr)):
            self._isotropic()                            # P lost its positive diagonal
            self.resets += 1
            return err
        c2 = self.floor * self.trace_target / n
        c1 = self.trace_target - n * c2
        P *= c1 / tr                                     # the 1/λ of P̄ cancels here
        self._diag += c2
        return err


class TrackingIdentifier(ArxIdentifier):
    """The ARX identifier with the constant-trace RLS as its estimator (``algorithm`` 'rls';
    :func:`make_identifier` refuses another). ``trace`` None → n + m. Live changes of
    ``forgetting``, ``reset_threshold``, ``delta`` reach the estimator as they reach an RLS."""

    def __init__(self, *args, trace: float | None = None, **kwargs):
        self._trace = trace
        super().__init__(*args, **kwargs)

    def trace_target(self) -> float:
        return float(self.n + self.m) if self._trace is None else float(self._trace)

    def _build(self) -> None:
        super()._build()
        s = self._p
        if s['algorithm'] == 'rls':
            self.estimator = ConstantTraceRLS(             # type: ignore[assignment]
                self.n + self.m, self.trace_target(), delta=s['delta'],
                forgetting=s['forgetting'], reset_threshold=s['reset_threshold'],
                reset_value=s['reset_value'])

    def _apply(self, old: dict, new: dict, parts: frozenset) -> bool:
        rebuilt = super()._apply(old, new, parts)
        est = self.estimator
        if not rebuilt and isinstance(est, ConstantTraceRLS):
            est.forgetting = new['forgetting']
            est.set_resetting(new['reset_threshold'], new['reset_value'])
            if 'covariance' in parts:
                est.delta = new['delta']
                est._isotropic()
        return rebuilt


def check_tracking(tracking: str, algorithm: str) -> None:
    """ValueError for a tracking mode the estimator ``algorithm`` cannot take: the constant
    trace is the RLS's (the projection estimator keeps no covariance, and needs none to stay
    alert)."""
    if tracking == 'constant_trace' and algorithm != 'rls':
        raise ValueError(f'tracking: constant_trace needs estimator: rls, got estimator: '
                         f'{algorithm} (the projection estimator keeps no covariance and does '
                         f'not fall asleep: use it with tracking: reset)')


def make_identifier(tracking: str, trace: float | None, **kwargs) -> ArxIdentifier:
    """The STR's identifier for ``tracking`` ('reset': the plain :class:`ArxIdentifier`, bit
    for bit the paper's RLS with covariance resetting; 'constant_trace':
    :class:`TrackingIdentifier`, an RLS only: ValueError with another ``algorithm``);
    ``kwargs`` are the identifier's."""
    tracking = TRACKING_PARAM.check('tracking', tracking)
    if tracking == 'reset':
        return ArxIdentifier(**kwargs)
    check_tracking(tracking, kwargs.get('algorithm', 'rls'))
    return TrackingIdentifier(trace=TRACE_PARAM.check('trace', trace), **kwargs)
