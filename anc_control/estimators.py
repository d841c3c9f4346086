"""Recursive parameter estimators over an arbitrary regressor: RLS (eqs 4–5) and projection (eq 18).

Both estimate θ in the linear-in-parameters model ``y(t) = φ(t−1)ᵀ θ + e(t)`` one sample at a
time. An update is one call of a kernel of :mod:`anc_core.kernels` (numba-compiled, or its numpy
reference with ``ANC_KERNELS=python``: the same arithmetic, bit for bit) on a Fortran-ordered
covariance kept whole and exactly symmetric; forgetting and the windup guard scale P through one
scalar factor, so an update of 200 parameters costs one pass over P for pφ and one for the
rank-one term. The results equal the textbook formulas to rounding (``test/test_bench.py``).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas

from anc_control.schema import COUNT
from anc_core import kernels as _K

__all__ = ['ChangeDetector', 'RLS', 'Projection', 'make_estimator', 'RESET_THRESHOLD_RECOMMENDED',
           'variance_memory']

#: recommended ``reset_threshold`` of the change detector: a squared a-priori error above 25 times
#: the running error variance (a 5σ error) — a Gaussian prediction error exceeds it with
#: probability 6e-7 per sample (``test/test_estimators.py`` measures no reset on a stationary
#: system)
RESET_THRESHOLD_RECOMMENDED = 25.0


def variance_memory(n_params: int) -> int:
    """Memory (samples) of the change detector's running a-priori error variance: max(100,
    10·n_params), long against the n_params samples the estimate needs to re-converge."""
    return max(100, 10 * n_params)


def _check_finite_vector(phi, n: int) -> np.ndarray:
    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != (n,):
        raise ValueError(f'regressor phi must have shape ({n},), got {phi.shape}')
    return phi



class ChangeDetector:
    """Covariance resetting on a detected change, for the RLS estimators (:class:`RLS`,
    :class:`anc_control.tracking.ConstantTraceRLS`): the squared a-priori error against
    ``reset_threshold`` × the running variance of the errors before it (memory
    :func:`variance_memory`), after a hold-off of n updates. The estimator provides ``n``,
    ``delta``, ``P``, the counters ``resets`` and ``change_resets``, and how its covariance
    restarts (:meth:`_restart_covariance`)."""

    n: int
    delta: float
    resets: int
    change_resets: int
    reset_threshold: float = 0.0
    reset_value: float | None = None

    def set_resetting(self, reset_threshold: float = 0.0, reset_value: float | None = None) -> None:
        """Set the change detector (see the class parameters); switching it on starts its error
        variance afresh, with the hold-off. ValueError (nothing changed) outside the domains."""
        thr = float(reset_threshold)
        if not (thr >= 0.0 and math.isfinite(thr)):
            raise ValueError(f'reset_threshold must be in [0, inf), got {reset_threshold!r}')
        if reset_value is not None:
            value = float(reset_value)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f'reset_value must be in (0, inf) or None, got {reset_value!r}')
            reset_value = value
        if thr > 0.0 and not self.reset_threshold > 0.0:
            self._clear_detector()
        self.reset_threshold = thr
        self.reset_value = reset_value

    def _clear_detector(self) -> None:
        self._nu = 1.0 - 1.0 / variance_memory(self.n)
        self._e2_sum = 0.0         # Σ ν^i e²: the running error variance is _e2_sum / _e2_weight
        self._e2_weight = 0.0
        # updates since the last reset (the hold-off); a fresh estimate starts at −n: its first n
        # errors are not predictions yet and stay out of the variance
        self._since_reset = -self.n

    def _detect(self, err: float) -> None:
        """Change detection on the a-priori error ``err``: the covariance restarts
        (:meth:`_restart_covariance`) when err² exceeds reset_threshold × the running variance
        of the errors before it (after the hold-off)."""
        self._since_reset += 1
        if self._since_reset <= 0:
            return
        e2 = err * err
        w = self._e2_weight
        if (self._since_reset > self.n and w > 0.0
                and e2 > self.reset_threshold * (self._e2_sum / w)):
            self._restart_covariance()
            self.resets += 1
            self.change_resets += 1
            self._since_reset = 0
        nu = self._nu
        self._e2_sum = nu * self._e2_sum + e2
        self._e2_weight = nu * w + 1.0

    def _restart_covariance(self) -> None:
        """P ← reset_value·I (δ·I when reset_value is None)."""
        value = self.delta if self.reset_value is None else self.reset_value
        self.P = np.eye(self.n) * value


class RLS(ChangeDetector):
    """Recursive least squares, eqs (4)–(5) of the paper, with optional exponential forgetting.

    Parameters
    ----------
    n_params : int
        Number of parameters (≥ 1).
    delta : float
        Initial covariance P(−1) = δ·I, 0 < δ < ∞ (dimensionless; large δ = little prior
        confidence in θ(0) = 0).
    forgetting : float
        Forgetting factor λ ∈ (0, 1]; 1 is the paper's algorithm, < 1 tracks time variation with
        an effective memory of 1/(1 − λ) samples.
    trace_max : float or None
        Covariance windup guard: when trace(P) exceeds this bound, P is scaled back to it (the
        direction information is kept). Default ``1e4 · n_params · max(δ, 1)``; None disables.
    theta0 : array_like, optional
        Initial parameters (default zeros, as in the paper).
    reset_threshold : float
        Tracking by covariance resetting on a detected change, ≥ 0 (0 = off, the default: the
        paper's algorithm, bit for bit). In multiples of the running a-priori error variance:
        an update whose squared a-priori error exceeds ``reset_threshold`` times the variance of
        the errors before it is a detected change, and P ← ``reset_value``·I before the update
        is made (so it already takes the large gain). Recommended:
        :data:`RESET_THRESHOLD_RECOMMENDED` = 25.
    reset_value : float or None
        P ← reset_value·I on a detection, in (0, inf); None → δ.

    Notes
    -----
    *Change detection.* The running error variance is an exponentially weighted mean of the
    squared a-priori errors with a memory of :func:`variance_memory` samples, bias-corrected
    (a plain mean while fewer samples have been seen), kept only while resetting is on. After a
    reset no detection is made for n_params updates: the hold-off in which the estimate
    re-converges. A fresh estimate (start, :meth:`reset`, resetting switched on) leaves its first
    n_params errors out of the variance and detects from update 2·n_params + 1 on. With white
    Gaussian prediction errors the recommended threshold 25 fires about 0.1 times per 10⁵
    samples (measured on 5·10⁶ samples, for memories 100 to 1000). Detections are counted in ``change_resets``
    and, with the overflow resets, in ``resets``. Forgetting (λ < 1) is the other tracking
    method: it discounts the past all the time, resetting only when the data say the model
    changed.

    With λ < 1 and a regressor that stops exciting some direction (e.g. a converged cancelling
    loop), P grows as λ^(−t) in that direction: the trace bound caps it. ``windup_events`` counts
    how often the guard acted; ``skipped`` counts updates refused (state untouched) for a
    non-positive or non-finite innovation variance, or because a finite φ, y gave a non-finite
    a-priori error or gain (overflow: |φᵀθ| or the step beyond the float range).

    No finite φ, y makes the estimate non-finite: should θ or P overflow in an update, θ is
    restored to its value before that update and P reset to δ·I (covariance resetting), counted
    in ``resets``. With a tiny λ (e.g. 5e-324) and a finite ``trace_max``, P/λ overflows at every
    update and the trace guard sets trace(P) = trace_max instead (no inf·0).
    """

    def __init__(self, n_params: int, delta: float = 1000.0, forgetting: float = 1.0,
                 trace_max: float | None = None, theta0=None, reset_threshold: float = 0.0,
                 reset_value: float | None = None):
        self.n = COUNT.check('n_params', n_params)
        delta = float(delta)
        if not (delta > 0.0 and math.isfinite(delta)):
            raise ValueError(f'delta must be in (0, inf), got {delta!r}')
        forgetting = float(forgetting)
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f'forgetting must be in (0, 1], got {forgetting!r}')
        if trace_max is None:
            trace_max = 1e4 * self.n * max(delta, 1.0)
        elif not (float(trace_max) > 0.0):
            raise ValueError(f'trace_max must be > 0 or None, got {trace_max!r}')
        self.delta = delta
        self.forgetting = forgetting
        self.trace_max = float(trace_max) if trace_max is not None else math.inf
        self._theta0 = (np.zeros(self.n) if theta0 is None
                        else _check_finite_vector(theta0, self.n).copy())
        self.windup_events = 0
        self.skipped = 0
        self.resets = 0
        self.change_resets = 0
        self.reset_threshold = 0.0
        self.reset_value: float | None = None
        self.set_resetting(reset_threshold, reset_value)
        self.reset()
        _K.ready()                 # the kernels loaded before the first sample, not at it

    def reset(self) -> None:
        """Back to θ = θ0, P = δ·I (and a fresh change detector)."""
        self._clear_detector()
        self.theta = self._theta0.copy()
        self._theta_prev = np.empty(self.n)
        self.P = np.eye(self.n) * self.delta
        self._diag = np.arange(self.n) * (self.n + 1)

    def _reset_covariance(self) -> None:
        self.P = np.eye(self.n) * self.delta
        self.resets += 1

    # The covariance is kept as ``P = _scale · _P`` so that forgetting (P ← P/λ) and the windup
    # guard (P ← P·c) cost one scalar multiply instead of a pass over the n×n matrix. ``P`` (the
    # property) folds the scale back in, so readers and writers of ``P`` see the true matrix.
    @property
    def P(self) -> np.ndarray:
        """The covariance (Fortran order, whole and symmetric)."""
        if self._scale != 1.0:
            self._fold()
        return self._P

    @P.setter
    def P(self, value) -> None:
        value = np.asarray(value, dtype=np.float64)
        if value.shape != (self.n, self.n):
            raise ValueError(f'P must have shape ({self.n}, {self.n}), got {value.shape}')
        # the kernel reads the whole matrix: the upper triangle given, mirrored (a copy)
        upper = np.triu(value)
        self._P = np.asfortranarray(upper + np.triu(upper, 1).T)
        self._Pflat = self._P.ravel(order='F')      # a view: the diagonal is every (n+1)-th entry
        self._ones = np.ones(self.n)
        self._pphi = np.empty(self.n)
        self._scale = 1.0

    def _fold(self) -> None:
        blas.dscal(self._scale, self._Pflat)
        self._scale = 1.0

    def _diag_sum(self, k: int | None = None) -> float:
        """The sum of the stored matrix's first k (all n) diagonal entries, unscaled."""
        n = self.n if k is None else k
        return blas.ddot(self._Pflat, self._ones, n, 0, self.n + 1)   # n, offx, incx

    def predict(self, phi) -> float:
        """One-step prediction ŷ = φᵀθ."""
        return float(np.dot(phi, self.theta))

    def trace(self) -> float:
        """trace(P)."""
        return self._scale * self._diag_sum()

    def trace_of(self, k: int) -> float:
        """The trace of P's leading k × k block (0 < k ≤ n): the summed variances of the first k
        parameters, up to the noise variance."""
        if not 0 < k <= self.n:
            raise ValueError(f'k must be in 1..{self.n}, got {k}')
        return self._scale * self._diag_sum(k)

    def covariance(self) -> np.ndarray:
        """The full symmetric covariance (a copy, from the upper triangle)."""
        upper = np.triu(self.P)
        return upper + np.triu(upper, 1).T

    def update(self, phi, y: float) -> float:
        """Update with regressor φ(t−1) and measurement y(t); returns the a-priori error y − φᵀθ.

        Raises ValueError (state untouched) for a non-finite φ or y. A finite φ, y never raise
        (an overflow skips the update or resets P, see the class notes).
        """
        n = self.n
        phi = np.asarray(phi, dtype=np.float64)     # _check_finite_vector, inlined
        if phi.shape != (n,):
            raise ValueError(f'regressor phi must have shape ({n},), got {phi.shape}')
        return self._update_kernel(phi, float(y))

    def _update_kernel(self, phi: np.ndarray, y: float) -> float:
        """:meth:`update` after the shape check: one call of the kernel, then its status."""
        have_err = self.reset_threshold > 0.0
        err = 0.0
        if have_err:               # the detector may reset P before the update
            err = y - _K.dot(phi, self.theta)
            if not math.isfinite(err):
                return self._non_finite(phi, y, err)
            self._detect(err)
        code, err, s, windup = _K.rls_update(self._P, self.theta, self._theta_prev, self._pphi, phi,
                                             y, err, have_err, self.forgetting, self._scale,
                                             self.trace_max)
        return self.take_status(code, err, s, windup, phi, y)

    def take_status(self, code: int, err: float, s: float, windup: bool, phi: np.ndarray,
                    y: float) -> float:
        """Book the result of a kernel's update (:func:`anc_core.kernels.rls_update`, or a
        fused kernel that ran it on this estimator's arrays): the new scale, the counters, the
        covariance reset; ValueError for non-finite data. Returns the a-priori error."""
        if windup:
            self.windup_events += 1
        if code == _K.RLS_OK:
            self._scale = s
            if not (1e-100 < s < 1e100):
                self._fold()
        elif code == _K.RLS_BAD_ERROR:
            return self._non_finite(phi, y, err)
        elif code == _K.RLS_SKIPPED:
            self.skipped += 1
        else:                      # θ overflowed (restored) or P lost: P = δ·I
            self._reset_covariance()
        return err

    def _non_finite(self, phi: np.ndarray, y: float, err: float) -> float:
        if math.isfinite(y) and np.isfinite(phi).all():
            self.skipped += 1          # finite data, overflow of φᵀθ: no update
            return err
        raise ValueError('RLS.update: non-finite regressor or measurement')


class Projection:
    """Projection (normalised gradient) algorithm, eq (18).

    ``θ(t) = θ(t−1) + η φ(t−1) / (c + φᵀφ) · (y(t) − φ(t−1)ᵀθ(t−1))``

    Parameters
    ----------
    n_params : int
        Number of parameters (≥ 1).
    eta : float
        Step size η ∈ (0, 2); the a-posteriori error contracts for any η in that range.
    c : float
        Regularisation constant of the denominator (the paper uses 1), > 0.
    theta0 : array_like, optional
        Initial parameters (default zeros).

    Notes
    -----
    *Tracking.* The projection algorithm has no covariance to reset and no memory to forget:
    its gain η/(c + φᵀφ) does not shrink with time, so it tracks a changing θ as it converged
    in the first place, at a rate set by its step η. It needs no tracking knob besides η (the
    RLS's ``reset_threshold`` / ``reset_value`` are ignored by it).
    """

    def __init__(self, n_params: int, eta: float = 0.5, c: float = 1.0, theta0=None):
        self.n = COUNT.check('n_params', n_params)
        eta = float(eta)
        if not (0.0 < eta < 2.0):
            raise ValueError(f'eta must be in (0, 2), got {eta!r}')
        c = float(c)
        if not (c > 0.0 and math.isfinite(c)):
            raise ValueError(f'c must be in (0, inf), got {c!r}')
        self.eta = eta
        self.c = c
        self._theta0 = (np.zeros(self.n) if theta0 is None
                        else _check_finite_vector(theta0, self.n).copy())
        self.skipped = 0
        self.windup_events = 0
        self.resets = 0
        self.reset()
        _K.ready()

    def reset(self) -> None:
        self.theta = self._theta0.copy()
        self._scratch = np.empty(self.n)

    def predict(self, phi) -> float:
        return float(np.dot(phi, self.theta))

    def update(self, phi, y: float) -> float:
        """Update with φ(t−1) and y(t); returns the a-priori error. ValueError on non-finite input;
        a finite φ, y whose error or step overflows skip the update (counted in ``skipped``)."""
        phi = _check_finite_vector(phi, self.n)
        y = float(y)
        code, err = _K.projection_update(self.theta, self._scratch, phi, y, self.eta, self.c)
        if code == 1:                   # finite φᵀθ ⇒ finite φ (see RLS.update)
            if math.isfinite(y) and np.isfinite(phi).all():
                self.skipped += 1
                return err
            raise ValueError('Projection.update: non-finite regressor or measurement')
        if code == 2:
            self.skipped += 1
        return err

def make_estimator(algorithm: str, n_params: int, *, delta: float = 1000.0, forgetting: float = 1.0,
                   eta: float = 0.5, trace_max: float | None = None):
    """``'rls'`` → :class:`RLS`, ``'projection'`` → :class:`Projection`."""
    if algorithm == 'rls':
        return RLS(n_params, delta=delta, forgetting=forgetting, trace_max=trace_max)
    if algorithm == 'projection':
        return Projection(n_params, eta=eta)
    raise ValueError(f"algorithm must be 'rls' or 'projection', got {algorithm!r}")
