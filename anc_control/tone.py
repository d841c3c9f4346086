"""The reference's tone: its frequency fitted sample by sample (:class:`ToneFit`) and the
pole-zero notch at it (:func:`notch`) that the FxLMS family's online models prewhiten their
regressions with (:mod:`anc_control.feedforward`, :mod:`anc_control.neutraliser`,
:mod:`anc_control.multichannel`)."""
from __future__ import annotations

import math

import numpy as np

from anc_control.delayline import DelayLine

__all__ = ['ToneFit', 'notch', 'unit_basis', 'block_phasor', 'TONE_FORGETTING', 'WARMUP']

#: forgetting factor of the reference-frequency fit (a memory of 1000 samples: follows a
#: drifting tachometer)
TONE_FORGETTING = 0.999

#: samples before the model regression starts: the fit of the notch frequency (from a clean x,
#: at quadrature lag, ≈ 4 quarter periods) and the notch's own transient settle first
WARMUP = 200

#: longest lag of the reference-frequency fit (samples): tones down to π/(2·MAX_LAG) rad/sample
#: are fitted at quadrature
_MAX_LAG = 5000


class ToneFit:
    """The reference's frequency ω̂ (rad/sample) by least squares on
    ``x(k) + x(k−2L) = 2cos(Lω)·x(k−L)`` with forgetting: first L = 1, then the lag L ≈ π/(2ω̂)
    that puts Lω near quadrature, where a noisy x biases the fit least and ω is L times better
    resolved than with L = 1 (at the isolator's 0.045 rad/sample, L = 1 leaves ω̂ ≈ 15 % off with
    a 0.01 reference noise; L = 35 about 0.02 %)."""

    def __init__(self, forgetting: float = TONE_FORGETTING):
        self.lam = forgetting
        self.hist = DelayLine(2 * _MAX_LAG + 1)
        self.lag = 1
        self.num = self.den = 0.0
        self.count = 0
        self.w = math.nan

    def update(self, x: float) -> None:
        hist = self.hist
        hist.push(x)
        self.count += 1
        L = self.lag
        if self.count <= 2 * L:
            return
        a, b, c = hist.at(0), hist.at(L), hist.at(2 * L)
        self.num = self.lam * self.num + (a + c) * b
        self.den = self.lam * self.den + b * b
        if self.den <= 0.0:
            return
        cl = min(2.0, max(-2.0, self.num / self.den))
        self.w = math.acos(0.5 * cl) / L
        want = min(_MAX_LAG, max(1, int(round(0.5 * math.pi / self.w)))) if self.w > 0 else L
        if self.count > 4 * L + 20 and abs(want - L) > max(1, L // 10):
            self.lag, self.num, self.den = want, 0.0, 0.0     # refit at the better lag

    @property
    def h(self) -> float:
        """2 cos ω̂ (0.0 before a fit: no notch frequency yet)."""
        return 2.0 * math.cos(self.w) if math.isfinite(self.w) else 0.0


def notch(v: np.ndarray, f: np.ndarray, h: float, rho: float) -> float:
    """One output of the pole-zero notch H = (1 − h q⁻¹ + q⁻²) / (1 − ρh q⁻¹ + ρ² q⁻²):
    ``v`` = [v(k), v(k−1), v(k−2)], ``f`` = [f(k−1), f(k−2)] (its past outputs)."""
    out = v[0] - h * v[1] + v[2]
    if rho > 0.0:
        out += rho * h * f[0] - rho * rho * f[1]
    return float(out)


def unit_basis(x: float, x_prev: float, w: float) -> tuple[float, float, float] | None:
    """The reference's unit sinusoid at sample k, its quadrature and its envelope,
    (c, s, e) = (x/e, x_q/e, e) with x_q = (x(k−1) − x(k)·cos ω̂)/sin ω̂ and e = √(x² + x_q²),
    from x(k), x(k−1) and ω̂ (rad/sample, the caller checks it is inside (0, π)); None when e
    is not positive."""
    xq = (x_prev - x * math.cos(w)) / math.sin(w)
    e = math.hypot(x, xq)
    if not e > 0.0:
        return None
    return x / e, xq / e, e


def block_phasor(cc: float, ss: float, cs: float, vc, vs):
    """The phasor α − jβ of the least-squares fit v ≈ α c + β s over a block, from the sums
    Σc², Σs², Σcs, Σv·c, Σv·s (``vc``, ``vs`` scalars or arrays: one fit per channel); None
    when the basis is degenerate over the block (det ≤ 1e-9·Σc²Σs²)."""
    det = cc * ss - cs * cs
    if not det > 1e-9 * max(cc * ss, 1e-300):
        return None
    a = (ss * vc - cs * vs) / det
    b = (cc * vs - cs * vc) / det
    if np.ndim(a) == 0:
        return complex(a, -b)
    out = np.empty(np.shape(a), dtype=complex)
    out.real, out.imag = a, -b
    return out
