"""Feedback neutralisation for a reference microphone that hears the secondary speaker
(x = x_p + F[u]): the model F̂ (given, or identified online by RLS on the notch-prewhitened
regression H[x] ← H[u]) and x̃ = x − F̂[u] (see :mod:`anc_control.feedforward`)."""
from __future__ import annotations

import math

import numpy as np

from anc_control.delayline import DelayLine
from anc_control.estimators import RLS
from anc_control.tone import notch

__all__ = ['FeedbackNeutraliser']


class FeedbackNeutraliser:
    """The feedback neutralisation: the u history, the model F̂ (given or online RLS on the
    notch-prewhitened H[x] ← H[u]) and x̃ = x − F̂[u]."""

    def __init__(self, p: dict):
        self.mode = p['feedback_model']
        L = self.L = p['feedback_taps']
        self.u = DelayLine(max(L, 3))            # u(k−1), u(k−2), … (applied)
        self.uf = DelayLine(max(L, 2))           # H[u](k−1), …
        self.x_in = DelayLine(3)                 # x(k), x(k−1), x(k−2) (a bad x held)
        self.xf = DelayLine(2)                   # H[x]
        self.rls = RLS(L, delta=p['feedback_delta'])
        if p['feedback_theta']:
            self.rls.theta[:] = np.asarray(p['feedback_theta'], dtype=np.float64)
        self.resets = 0

    @property
    def f(self) -> np.ndarray:
        return self.rls.theta

    def neutralise(self, u_prev: float, x: float) -> float:
        """Push u(k−1); x̃(k) = x(k) − Σ f̂_i u(k−i) (x itself without a model, or when F̂ gives
        a non-finite value: then F̂ restarts from zero, counted)."""
        self.u.push(u_prev)
        if self.mode == 'none':
            return x
        xt = x - float(np.dot(self.rls.theta, self.u.view(self.L)))
        if not math.isfinite(xt):
            self.rls.theta[:] = 0.0
            self.rls.P = np.asfortranarray(np.eye(self.L) * self.rls.delta)
            self.resets += 1
            return x
        return xt

    def identify(self, x: float, good: bool, h: float, rho: float, adapt: bool) -> None:
        """The online model's half of a sample: H[u](k−1), H[x](k) and the RLS update."""
        if self.mode != 'online':
            return
        self.uf.push(notch(self.u.view(3), self.uf.view(2), h, rho))
        self.x_in.push(x if good else self.x_in.last())
        target = notch(self.x_in.view(), self.xf.view(2), h, rho)
        if adapt and good:
            try:
                self.rls.update(self.uf.view(self.L), target)
            except ValueError:
                self.rls.skipped += 1
        self.xf.push(target)
