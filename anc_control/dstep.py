"""Direct estimation of the d-step-ahead predictor of the self-tuning regulator (no ROS).

Åström & Wittenmark (Adaptive Control, 2nd ed., §4.3, direct self-tuning minimum-variance
control): for a plant with a dead time of d samples the minimum-variance law needs the d-step
predictor

    y(k+d) = r_1 y(k) + … + r_n y(k−n+1) + s_1 u(k) + … + s_m u(k−m+1) + ε(k+d)

(ε a moving average of order d−1 of the noise, uncorrelated with the regressor). Its parameters
θ = [r_1…r_n, s_1…s_m] are estimated directly by least squares / projection from the pairs
(φ(k−d), y(k)) — the one-step regressor, delayed by d−1 more samples — and the law chooses u(k)
so that the prediction is 0: u(k) = −(r_1 y(k) + … + s_2 u(k−1) + …)/s_1, the same expression as
the one-step law (9)–(10) with b → s. d = 1 is the paper's law.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.armax import ArxIdentifier

__all__ = ['DStepTracker']


class DStepTracker:
    """The identifier's :meth:`~ArxIdentifier.update` / :meth:`~ArxIdentifier.observe` for the
    d-step predictor: the same histories (so the law reads them unchanged), θ updated with the
    regressor of d−1 samples earlier.

    Parameters
    ----------
    ident : ArxIdentifier
        The STR's identifier (its estimator, histories and counters are used).
    delay : int
        d ≥ 2.
    """

    def __init__(self, ident: ArxIdentifier, delay: int):
        if delay < 2:
            raise ValueError(f'delay must be >= 2 for the d-step tracker, got {delay!r}')
        self.ident = ident
        self.delay = int(delay)
        self._ring = np.zeros((self.delay - 1, ident.n + ident.m))
        self._old = np.zeros(ident.n + ident.m)    # the regressor of d − 1 samples ago (kernel)
        self.reset()

    def reset(self) -> None:
        """Forget the stored regressors (the first d−1 samples after it make no update)."""
        self._filled = 0
        self._i = 0

    def _rotate(self, phi: np.ndarray) -> np.ndarray | None:
        """Store φ; return the one stored d−1 samples ago (None while the ring fills)."""
        ring = self._ring
        i = self._i
        old = ring[i].copy() if self._filled == ring.shape[0] else None
        ring[i] = phi
        self._i = (i + 1) % ring.shape[0]
        self._filled = min(self._filled + 1, ring.shape[0])
        return old

    def update(self, y_k: float, u_prev: float) -> float:
        """Push u(k−1), update θ with (φ(k−d), y(k)), push y(k); returns the a-priori error of
        the d-step prediction (NaN while the ring fills or for a bad y(k), as :meth:`observe`)."""
        ident = self.ident
        y = float(y_k)
        lim = ident.y_limit
        if not (math.isfinite(y) and -lim <= y <= lim):
            self.observe(y, u_prev)
            return math.nan
        model = ident.model
        model.push_u(ident._clean_u(u_prev))
        old = self._rotate(model.regressor())
        err = math.nan
        if old is not None:
            err = ident.estimator.update(old, y)
            ident.updates += 1
        model.push_y(y)
        return err

    def observe(self, y_k: float, u_prev: float) -> None:
        """Push u(k−1) and y(k) without updating θ; a bad y(k) (non-finite or |y| > y_limit) is
        counted and replaced by its d-step prediction θᵀφ(k−d) (0.0 if there is none)."""
        ident = self.ident
        model = ident.model
        model.push_u(ident._clean_u(u_prev))
        old = self._rotate(model.regressor())
        y = float(y_k)
        lim = ident.y_limit
        if not (math.isfinite(y) and -lim <= y <= lim):
            ident.bad_samples += 1
            y = 0.0
            if old is not None:
                yp = float(np.dot(ident.estimator.theta, old))
                y = yp if math.isfinite(yp) and -lim <= yp <= lim else 0.0
        model.push_y(y)
