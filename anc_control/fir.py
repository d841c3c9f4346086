"""FIR filter, direct LMS and filtered-x LMS (eqs 13–16 of the paper) with streaming and batch APIs.

Tap-delay lines are :class:`anc_control.delayline.DelayLine` doubled ring buffers: the
newest-first regressor [x(k), x(k−1), …, x(k−ℓ+1)] is always one contiguous slice, and the weight
updates are in-place BLAS ``daxpy`` calls, so a streaming step allocates only numpy's scalar
results.

Conventions
-----------
* Weights ``w[j]`` multiply x(k−j), j = 0 … ℓ−1 (``w[0]`` is the zero-delay tap).
* Errors follow the paper: ``e = d − y`` for LMS (d = desired response) and, for FxLMS (eq 15),
  ``e(k) = y*(k) − y(k)`` measured at the plant output — pass ``e = −y(k)`` for disturbance
  rejection (y* = 0).
* Normalised variants (``normalized=True``) divide the step by ``eps + ‖regressor‖²`` (NLMS),
  which makes the step size dimensionless and stable for 0 < step < 2.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas

from anc_control.armax import ArxModel
from anc_control.delayline import DelayLine
from anc_control.schema import COUNT
from anc_core import kernels as _K

__all__ = ['DelayLine', 'FIRFilter', 'LMS', 'FxLMS']


def _step_size(value, name: str, normalized: bool) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a float, got {value!r}') from None
    if normalized:
        if not 0.0 < v < 2.0:
            raise ValueError(f'{name} must be in (0, 2) for the normalised algorithm, got {value!r}')
    elif not (0.0 < v < math.inf):
        raise ValueError(f'{name} must be in (0, inf), got {value!r}')
    return v


def _eps(value) -> float:
    v = float(value)
    if not (0.0 < v < math.inf):
        raise ValueError(f'eps must be in (0, inf), got {value!r}')
    return v


class FIRFilter:
    """Fixed FIR filter y(k) = Σ_j w[j] x(k−j) with its own delay line.

    Parameters
    ----------
    length : int
        Number of taps ℓ ≥ 1.
    weights : array_like, optional
        Initial weights (shape (ℓ,), finite; default zeros).
    """

    def __init__(self, length: int, weights=None):
        self.length = COUNT.check('length', length)
        self.line = DelayLine(self.length)
        self._w = np.zeros(self.length)
        if weights is not None:
            self.weights = weights

    @property
    def weights(self) -> np.ndarray:
        """The weights w[0…ℓ−1] (the live array; assign to replace, shape-checked)."""
        return self._w

    @weights.setter
    def weights(self, value) -> None:
        w = np.asarray(value, dtype=np.float64)
        if w.shape != (self.length,):
            raise ValueError(f'weights must have shape ({self.length},), got {w.shape}')
        if not np.isfinite(w).all():
            raise ValueError('weights must be finite')
        self._w[:] = w

    def reset(self) -> None:
        """Zero the delay line (the weights are kept)."""
        self.line.clear()

    def push(self, x: float) -> None:
        self.line.push(x)

    def output(self) -> float:
        """wᵀ[x(k)…x(k−ℓ+1)] for the samples pushed so far."""
        return float(np.dot(self._w, self.line.view()))

    def step(self, x: float) -> float:
        """Push x(k) and return y(k)."""
        self.line.push(x)
        return float(np.dot(self._w, self.line.view()))

    def run(self, x) -> np.ndarray:
        """Filter a block, continuing from (and updating) the current delay-line state."""
        x = np.asarray(x, dtype=np.float64).ravel()
        if x.size == 0:
            return np.zeros(0)
        past = self.line.view()[:self.length - 1][::-1]          # oldest first
        y = np.convolve(np.concatenate((past, x)), self._w, mode='valid')
        self.line.extend(x)
        return y


class LMS:
    """Direct LMS adaptive FIR filter (Widrow–Hoff): w ← w + μ e x, e = d − wᵀx.

    Used offline in Figure 2 to learn the controller as a (delayed) inverse plant model.

    Parameters
    ----------
    length : int
        Number of taps ℓ ≥ 1.
    mu : float
        Step size: μ ∈ (0, ∞) (stable for μ < 2/(ℓ·E[x²])), or μ ∈ (0, 2) when normalised.
    normalized : bool
        NLMS: w ← w + μ e x / (eps + xᵀx).
    eps : float
        Regularisation of the normalised step, ∈ (0, ∞).
    weights : array_like, optional
        Initial weights (default zeros, as in the paper).

    Notes
    -----
    Two interfaces: streaming :meth:`step` (the filter keeps its own delay line of x) and the
    padasip-like :meth:`predict` / :meth:`adapt` / :meth:`run` on explicit regressor vectors.
    """

    def __init__(self, length: int, mu: float, normalized: bool = False, eps: float = 1e-8,
                 weights=None):
        self.length = COUNT.check('length', length)
        self.normalized = bool(normalized)
        self.mu = _step_size(mu, 'mu', self.normalized)
        self.eps = _eps(eps)
        self.line = DelayLine(self.length)
        self._w0 = np.zeros(self.length) if weights is None else self._check_w(weights)
        self.w = self._w0.copy()
        self.bad_samples = 0

    def _check_w(self, w) -> np.ndarray:
        w = np.asarray(w, dtype=np.float64)
        if w.shape != (self.length,) or not np.isfinite(w).all():
            raise ValueError(f'weights must be finite with shape ({self.length},), got {w.shape}')
        return w.copy()

    def reset(self) -> None:
        """Initial weights, zero delay line."""
        self.w[:] = self._w0
        self.line.clear()

    # padasip-like ---------------------------------------------------------------------------
    def predict(self, x) -> float:
        """wᵀx for a regressor vector x (shape (ℓ,))."""
        return float(np.dot(self.w, x))

    def adapt(self, d: float, x) -> float:
        """One update with desired d and regressor x; returns the a-priori error e = d − wᵀx."""
        x = np.asarray(x, dtype=np.float64)
        e = float(d) - float(np.dot(self.w, x))
        self._apply(e, x)
        return e

    def _apply(self, e: float, x: np.ndarray) -> None:
        if not math.isfinite(e):
            self.bad_samples += 1
            return
        g = self.mu * e
        if self.normalized:
            g /= self.eps + float(np.dot(x, x))
        blas.daxpy(x, self.w, a=g)        # in place: w ← w + g·x

    def run(self, d, X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """padasip-style batch: rows of ``X`` (N, ℓ) are the regressors, ``d`` (N,) the desired
        responses. Returns ``(y, e, w)``: a-priori outputs, errors and the final weights."""
        X = np.asarray(X, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.length or d.shape != (X.shape[0],):
            raise ValueError(f'X must be (N, {self.length}) and d (N,), got {X.shape}, {d.shape}')
        y = np.empty(d.size)
        e = np.empty(d.size)
        for k in range(d.size):
            xk = X[k]
            y[k] = np.dot(self.w, xk)
            e[k] = self.adapt(d[k], xk)
        return y, e, self.w.copy()

    # streaming ------------------------------------------------------------------------------
    def step(self, x: float, d: float | None = None) -> float:
        """Push x(k), return y(k) = wᵀ[x(k)…]; with ``d`` given, then adapt on e = d − y(k)."""
        self.line.push(x)
        xv = self.line.view()
        y = float(np.dot(self.w, xv))
        if d is not None:
            self._apply(float(d) - y, xv)
        return y

    def filter(self, x, d) -> tuple[np.ndarray, np.ndarray]:
        """Streaming batch over input ``x`` and desired ``d`` (same length): ``(y, e)``."""
        x = np.asarray(x, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        if x.shape != d.shape or x.ndim != 1:
            raise ValueError(f'x and d must be 1-D of equal length, got {x.shape}, {d.shape}')
        y = np.empty(x.size)
        for k in range(x.size):
            y[k] = self.step(x[k], d[k])
        return y, d - y


class FxLMS:
    """Filtered-x LMS controller filter, eqs (13)–(16).

    The controller is an FIR filter of length ℓ on the reference x(k) (in the PDC: the
    disturbance estimate), c(k) = Σ_j g_j x(k−j). Its weights follow eq (15):
    ``g_j ← g_j + η e(k) x̄(k−j)``, with x̄ = the reference filtered by a model of the secondary
    path (plant u→y, including its delay), and e(k) = y*(k) − y(k) the error at the plant output.

    Parameters
    ----------
    length : int
        Controller length ℓ ≥ 1.
    eta : float
        Learning rate η ∈ (0, ∞); ∈ (0, 2) when ``normalized``.
    secondary_path : array_like, optional
        FIR model s[0…L−1] of the secondary path (s[i] multiplies x(k−i); s[0] = 0 for a plant
        with a one-sample delay). Exclusive with ``secondary_arx``.
    secondary_arx : tuple (theta, n, m), optional
        ARX model of the secondary path in the :mod:`anc_control.armax` convention (one-sample
        delay built in); x̄ is produced by an ARX model copy driven by x. Update it with
        :meth:`set_secondary_path` as the plant model changes.
    normalized : bool
        Normalised FxLMS: step η e x̄ / (eps + x̄ᵀx̄). It adapts only once ℓ values of x̄ have
        been pushed (after :meth:`reset` too): with the line partly empty x̄ᵀx̄ is no measure of
        the reference's power — at the first samples from rest it is ~0 while e is not, and
        one such step can set weights that saturate the actuator for good.
    eps : float
        Regularisation of the normalised step, ∈ (0, ∞).
    leak : float
        Leakage γ ∈ [0, 1): g ← (1 − γ)·g + step (0 = the paper's algorithm).

    Notes
    -----
    Without a secondary-path model, x̄(k) must be passed to :meth:`step` / :meth:`push_reference`
    by the caller. Order inside :meth:`step` at sample k: push x(k) → x̄(k) → adapt with e(k) and
    [x̄(k) … x̄(k−ℓ+1)] → return c(k). For a strictly causal secondary path (s[0] = 0), x̄(k−j)
    is exactly ∂y(k)/∂g_j of eq (15).
    """

    def __init__(self, length: int, eta: float, secondary_path=None, secondary_arx=None,
                 normalized: bool = False, eps: float = 1e-8, leak: float = 0.0):
        self.length = COUNT.check('length', length)
        self.normalized = bool(normalized)
        self.eta = _step_size(eta, 'eta', self.normalized)
        self.eps = _eps(eps)
        leak = float(leak)
        if not 0.0 <= leak < 1.0:
            raise ValueError(f'leak must be in [0, 1), got {leak!r}')
        self.leak = leak
        self.g = np.zeros(self.length)
        self.x_line = DelayLine(self.length)
        self.xbar_line = DelayLine(self.length)
        self._pushed = 0                  # x̄ values pushed since construction or reset (≤ ℓ)
        self._s: np.ndarray | None = None
        self._s_line: DelayLine | None = None
        self._arx: ArxModel | None = None
        self._arx_theta: np.ndarray | None = None
        self.bad_samples = 0
        if secondary_path is not None and secondary_arx is not None:
            raise ValueError('give secondary_path or secondary_arx, not both')
        if secondary_path is not None:
            self.set_secondary_path(fir=secondary_path)
        elif secondary_arx is not None:
            self.set_secondary_path(arx=secondary_arx)

    def set_secondary_path(self, fir=None, arx=None) -> None:
        """Replace the secondary-path model (the reference history is kept).

        ``fir``: impulse response s[0…L−1]; ``arx``: (theta, n, m). A new ARX θ with the same
        orders keeps the model copy's state (online plant-model updates)."""
        if (fir is None) == (arx is None):
            raise ValueError('give exactly one of fir, arx')
        if fir is not None:
            s = np.asarray(fir, dtype=np.float64).ravel()
            if s.size < 1 or not np.isfinite(s).all():
                raise ValueError('secondary_path must be a non-empty finite 1-D array')
            if self._s_line is None or self._s_line.length != s.size:
                old = self._s_line
                self._s_line = DelayLine(s.size)
                if old is not None:
                    hist = old.view()[:min(old.length, s.size)][::-1]
                    self._s_line.extend(hist)
            self._s = s.copy()
            self._arx = None
        else:
            theta, n, m = arx
            theta = np.asarray(theta, dtype=np.float64)
            if theta.shape != (int(n) + int(m),) or not np.isfinite(theta).all():
                raise ValueError(f'secondary_arx theta must be finite with shape (n+m,) = '
                                 f'({int(n) + int(m)},), got {theta.shape}')
            if self._arx is None or (self._arx.n, self._arx.m) != (int(n), int(m)):
                self._arx = ArxModel(int(n), int(m))
                self._arx_last_x = 0.0
                self._arx_theta = theta.copy()
            else:
                assert self._arx_theta is not None  # set together with _arx
                self._arx_theta[:] = theta
            self._s = None
            self._s_line = None

    def reset(self) -> None:
        """Zero weights and all delay lines (secondary-path model kept)."""
        self.g[:] = 0.0
        self.x_line.clear()
        self.xbar_line.clear()
        self._pushed = 0
        if self._s_line is not None:
            self._s_line.clear()
        if self._arx is not None:
            self._arx.reset()
            self._arx_last_x = 0.0

    @property
    def weights(self) -> np.ndarray:
        """Controller weights g[0…ℓ−1] (the live array)."""
        return self.g

    def output(self) -> float:
        """c(k) = Σ_j g_j x(k−j) with the references pushed so far."""
        return float(self.g.dot(self.x_line.view()))   # np.dot without its dispatch

    def push_reference(self, x: float, xbar: float | None = None) -> float:
        """Push x(k) and x̄(k) (given, or from the secondary-path model); returns x̄(k)."""
        self.x_line.push(x)
        if xbar is None:
            arx = self._arx
            if arx is not None and self._s is None:     # the common case first (PDC)
                xbar = arx.step(self._arx_theta, self._arx_last_x)
                self._arx_last_x = float(x)
            elif self._s is not None:
                s_line = self._s_line
                assert s_line is not None  # set together with _s
                s_line.push(x)
                xbar = float(np.dot(self._s, s_line.view()))
            else:
                raise ValueError('xbar is required: this FxLMS has no secondary-path model')
        self.xbar_line.push(xbar)
        if self._pushed < self.length:
            self._pushed += 1
        return float(xbar)

    @property
    def has_arx_path(self) -> bool:
        """The secondary-path model is an ARX copy (:meth:`step_arx` applies)."""
        return self._arx is not None and self._s is None

    def step_arx(self, x: float, e: float, adapt: bool) -> float:
        """``push_reference(x)``, ``adapt(e)`` if ``adapt``, then ``output()``, in one kernel call
        (:func:`anc_core.kernels.fxlms_arx_step`, one fixed summation order): for an FxLMS with
        an ARX secondary-path model (ValueError otherwise). Returns c(k)."""
        arx = self._arx
        if arx is None or self._s is not None:
            raise ValueError('step_arx needs an ARX secondary-path model')
        adapt = bool(adapt)
        e = float(e)
        if adapt and not math.isfinite(e):
            self.bad_samples += 1
            adapt = False
        x = float(x)
        xl, xbl, ay, au = self.x_line, self.xbar_line, arx._y, arx._u
        c, _xbar, xl._p, xbl._p, ay._p, au._p, self._pushed = _K.fxlms_arx_step(
            self.g, xl._buf, xl._p, xbl._buf, xbl._p, self._arx_theta, arx.n, ay._buf, ay._p,
            au._buf, au._p, x, self._arx_last_x, adapt, e, self.eta, self.normalized, self.eps,
            float(self.leak), self._pushed)
        self._arx_last_x = x
        return c

    def adapt(self, e: float) -> None:
        """Eq (15): g ← (1−γ)g + η e [x̄(k) … x̄(k−ℓ+1)] (normalised if configured)."""
        e = float(e)
        if not math.isfinite(e):
            self.bad_samples += 1
            return
        xb = self.xbar_line.view()
        mu = self.eta
        if self.normalized:
            if self._pushed < self.length:
                return                    # x̄ᵀx̄ of a line not yet full: no step
            mu = self.eta / (self.eps + float(xb.dot(xb)))
        if self.leak:
            self.g *= 1.0 - self.leak
        blas.daxpy(xb, self.g, self.length, mu * e)  # in place: g ← g + μ e x̄ (n, a positional)

    def step(self, x: float, e: float | None = None, xbar: float | None = None) -> float:
        """Push x(k) (and x̄(k)), adapt with e(k) = y*(k) − y(k) if given, return c(k)."""
        self.push_reference(x, xbar)
        if e is not None:
            self.adapt(e)
        return float(np.dot(self.g, self.x_line.view()))
