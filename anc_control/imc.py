"""Feedback FxLMS by internal model control (IMC): the standard single-sensor feedback ANC.

Without a reference sensor the controller regenerates one: it runs a model Ŝ of the secondary
path (plant u → y, with its one-sample delay) on the actuation it applied and subtracts the
model's output from the measurement,

    d̂(k) = y(k) − Ŝ[u](k),    Ŝ[u](k) = Σ_{i=1..n} a_i Ŝ[u](k−i) + Σ_{j=1..m} b_j u(k−j),

which is the disturbance's part of y when Ŝ is the plant. d̂ is then the reference of a
filtered-x LMS exactly as in :class:`~anc_control.feedforward.FeedforwardFxLMS` (FIR W on d̂,
w ← w − μ·y·Ŝ[d̂], normalised step, u = W[d̂] + δ within [u_min, u_max]). With Ŝ = S the loop
is the feedforward one on a perfect reference, so it is stable whatever W; the PDC of the paper
estimates d̂ the same way but cancels it with an inverse model instead of an adaptive FIR.

The secondary-path model is the FxLMS core's: ``secondary_model: online`` identifies it while
controlling from the dither alone (notch-prewhitened RLS at the fitted frequency of d̂, scheme
B of the PDC), ``given`` takes ``model_theta`` (or :meth:`FeedbackImcFxLMS.load_model`, or
an identifier's θ in the split form); either way Ŝ[u] and the filtered reference run the
coefficients that passed the pole guard. The bad-sample policy and the counters are the FxLMS
core's: a non-finite or implausible y (|y| > ``y_limit``) gives u = δ and adapts nothing.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from anc_control.delayline import DelayLine
from anc_control.feedforward import FEEDFORWARD_SCHEMA, FeedforwardFxLMS
from anc_control.schema import Schema

__all__ = ['FeedbackImcFxLMS', 'IMC_SCHEMA']

#: the parameters of :class:`FeedbackImcFxLMS`: the FxLMS core's, without the reference
#: microphone's feedback neutralisation (the IMC's reference is its own d̂)
IMC_SCHEMA = Schema({
    **{k: p for k, p in FEEDFORWARD_SCHEMA.items() if not k.startswith('feedback_')},
    'fir_length': replace(FEEDFORWARD_SCHEMA['fir_length'],
                          doc='length ℓ of the FIR W on d̂; a change re-sizes and resets W'),
    'notch_radius': replace(FEEDFORWARD_SCHEMA['notch_radius'],
                            doc='pole radius ρ of the prewhitening notch at the frequency of d̂ '
                                '(0 = the FIR notch); a change resets the model'),
}, label='IMC')


#: the feedback neutralisation the IMC runs without: its reference is its own d̂, which no
#: reference microphone hears (the FxLMS core's defaults, ``feedback_model: none``)
_NO_FEEDBACK = {k: p.default for k, p in FEEDFORWARD_SCHEMA.items() if k.startswith('feedback_')}


class FeedbackImcFxLMS(FeedforwardFxLMS):
    """Feedback IMC-FxLMS (see the module docstring): the FxLMS core of
    :class:`~anc_control.feedforward.FeedforwardFxLMS` on the regenerated d̂; the parameters and
    their domains are :data:`IMC_SCHEMA`'s, checked as the FxLMS core's (ValueError naming the
    parameter), and what each change rebuilds is the FxLMS core's (a change of the model orders
    also zeroes Ŝ[u]'s histories).

    Notes
    -----
    ``step(y, *, x=None, u_prev=None, dither=None, theta=None)`` at sample k: y(k), u applied at
    k−1 (None, non-finite or beyond ``y_limit`` → the own last u), δ(k) (None → the internal
    dither), an external model θ (split form). ``x`` is accepted and ignored: the reference is
    d̂(k). Returns u(k); ``self.c`` = u − δ, ``self.d_hat`` = d̂(k) (NaN on a bad sample).
    """

    #: the signals it steps on: y(k) only (its reference is the regenerated d̂)
    inputs = ('y',)

    SCHEMA = IMC_SCHEMA

    @classmethod
    def _validate(cls, raw) -> dict:
        return super()._validate({**_NO_FEEDBACK, **raw})

    def _build(self) -> None:
        super()._build()
        self._build_history()

    def _build_history(self) -> None:
        self._u_in = DelayLine(max(self._m, 1))      # u(k−1), u(k−2), … (applied)
        self._s_out = DelayLine(max(self._n, 1))     # Ŝ[u](k−1), Ŝ[u](k−2), …
        self.d_hat = 0.0

    @property
    def settings(self) -> dict:
        """The current (validated) settings, a copy."""
        return {k: v for k, v in self._p.items() if k in IMC_SCHEMA}

    def _apply(self, old: dict, new: dict, parts: frozenset) -> None:
        orders = (self._n, self._m)
        super()._apply(old, new, parts)
        if (self._n, self._m) != orders:
            self._build_history()

    # ------------------------------------------------------------------ the sample step
    def _model_output(self, u_prev) -> float:
        """Ŝ[u](k) from the applied u(k−1) (the own last u when it is missing or implausible)."""
        u_last = self.u
        if u_prev is not None:
            up = float(u_prev)
            if math.isfinite(up) and abs(up) <= self._p['y_limit']:
                u_last = up
        self._u_in.push(u_last)
        th, n, m = self._theta_g, self._n, self._m     # the guarded model the FxLMS core runs
        s = float(np.dot(th[:n], self._s_out.view(n)) + np.dot(th[n:], self._u_in.view(m)))
        if not math.isfinite(s):
            s = 0.0                                 # cannot happen with a guarded model
            self._s_out.clear()
        self._s_out.push(s)
        return s

    def step(self, y: float, *, x: float | None = None, u_prev: float | None = None,
             dither: float | None = None, theta=None) -> float:
        """One sample (see the class notes); returns u(k)."""
        s = self._model_output(u_prev)
        y = float(y)
        d_hat = y - s if math.isfinite(y) else math.nan
        self.d_hat = d_hat
        return super().step(y, x=d_hat, u_prev=u_prev, dither=dither, theta=theta)

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> dict:
        """The FxLMS core's counters (``samples``, ``bad_samples`` (y non-finite or beyond
        y_limit, or d̂ beyond it), ``bad_inputs``, ``saturated``, ``fir_resets``, the guard's
        and the RLS's) and its model at the fitted frequency of d̂ (``tone_rad``,
        ``model_gain_at_tone``, ``model_phase_deg_at_tone``)."""
        out = super().diagnostics()
        for key in ('feedback_resets', 'feedback_rls_skipped'):
            out.pop(key, None)
        return out
