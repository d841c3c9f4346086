"""The secondary path's response at the reference's tone, tracked in the phasor domain
(:class:`ToneTracker`), and the least-norm corrections that put it into an ARX model copy
(:func:`correct_arx_at`) or rotate an FIR's response there (:func:`rotate_fir_at`).

A notch-prewhitened online model (:mod:`anc_control.feedforward`) is identified from a dither
that carries nothing at exactly the tone, the one frequency a tonal FxLMS needs: its response
there is interpolation. The tracker measures it. In blocks of B samples it fits the sensor y and
the applied actuation u to the unit sinusoid of the reference, c = x/e and its quadrature
s = x_q/e (x_q = (x(k−1) − x(k)cos ω̂)/sin ω̂, e = √(x² + x_q²)), over the block's last B/2
samples (the path's transient after the block's start): y ≈ α c + β s gives the block phasor
Y_b = α − jβ, and U_b the same way. Then Y_b = D + S(ω̂)·U_b, D the disturbance's phasor (constant
relative to the reference); the differences of consecutive blocks leave D out, and a complex
recursive least squares with forgetting per block estimates S(ω̂) from them. D is the primary
path's ratio times the reference's level, so a pair of blocks whose levels differ by more than
5 % (narrowband noise) is left out: its difference holds D's change. A small probe can
keep the regression excited when W has converged (U_b constant): the unit sinusoid times
``probe`` with the sign alternating block by block, added to u.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.tone import block_phasor, unit_basis

__all__ = ['ToneTracker', 'correct_arx_at', 'rotate_fir_at']

#: the tracker's RLS: initial covariance δ (phasor units), also its cap (no wind-up while the
#: probe is the only excitation)
_DELTA = 1e4
#: blocks before the first estimate is used (its covariance and the a priori errors decide after;
#: with 4, the duct's tracker from rest was once ready 94° off the path and the loop amplified)
_MIN_BLOCKS = 8
#: a block whose reference envelope e varies by more than this (std/mean over the fit window) is
#: no tone's: left out
_MAX_ENVELOPE_CV = 0.25
#: consecutive outlying block differences (error > 4σ + 1.5·|S·ΔU|) that are a change of the
#: path; fewer, followed by a normal one, were a step of the disturbance D and are left out
_CONFIRM = 2
#: forgetting per block of the noise level σ² of the outlier test and of ``ready``
_ERR_MEMORY = 0.8
#: a pair of blocks whose reference levels (mean envelopes) differ by more than this fraction
#: is left out: the disturbance's phasor moved with the level, so their difference does not cancel
#: it (narrowband noise; a tone's level moves by < 1 % from block to block on the duct)
_MAX_LEVEL_STEP = 0.05


class ToneTracker:
    """S(ω̂) of the path u → y (one-sample delay included, the ARX convention) from block phasors.

    Parameters: ``probe`` (amplitude of the sign-alternating tonal probe, actuation units),
    ``block`` (samples per block; the fit uses its last ``block // 2``), ``forgetting`` (per block).
    Call :meth:`observe` once a sample; it returns the probe's value to add to u(k)."""

    def __init__(self, probe: float, block: int, forgetting: float):
        self.amp, self.block, self.lam = float(probe), int(block), float(forgetting)
        self.settle = self.block // 2
        self._s = 0j                                    # S(ω̂)
        self.p = _DELTA                                 # its RLS covariance
        self._d = complex(math.nan, math.nan)           # D: the last block's Y − S·U
        self.blocks = 0                                 # blocks used
        self.skipped = 0                                # blocks left out (a bad sample, no tone)
        self.err2 = math.nan                            # EW mean of |a posteriori error|²
        self._i = 0
        self._bad = False
        self._acc = np.zeros(10)   # Σc², Σs², Σcs, Σy c, Σy s, then u's: Σc², Σs², Σcs, Σu c, Σu s
        self._env = np.zeros(3)    # count, Σe, Σe² of the reference's envelope
        self._x1 = math.nan        # x(k−1)
        self._c1 = self._s1 = math.nan                  # the basis at k−1 (for u(k−1))
        self._last: tuple[complex, complex, float] | None = None   # the last block's (U, Y, e)
        self._held: list[tuple[complex, complex]] = []      # outlying differences, held
        self.discarded = 0                              # outliers left out (steps of D)
        self.changes = 0                                # changes of the path seen (RLS restarted)
        self.level_steps = 0                            # block pairs left out: the level moved
        self.sign = 1.0

    @property
    def ready(self) -> bool:
        """Enough blocks, and S's standard error (√(σ²·p/(1+λ)), σ² the a posteriori errors'
        mean square) below a quarter of |S|."""
        if self.blocks < _MIN_BLOCKS or not math.isfinite(self.err2):
            return False
        var = self.err2 * self.p / (1.0 + self.lam)
        return bool(abs(self._s) > 0.0 and var < (0.25 * abs(self._s)) ** 2)

    @property
    def S(self) -> complex:
        """The estimate of S(ω̂) (0 before the first block pair)."""
        return self._s

    @property
    def D(self) -> complex:
        """The disturbance's phasor: the last block's Y − S·U (NaN before a block)."""
        return self._d

    def observe(self, y: float, x: float, u_prev: float, w: float, good: bool) -> tuple[float, bool]:
        """Sample k: y(k), the reference x(k), u applied at k−1, ω̂ (rad/sample), whether the
        sample is usable. Returns (the probe to add to u(k), whether a block ended here)."""
        i = self._i
        c = s = e = math.nan
        if good and math.isfinite(w) and 1e-3 < w < math.pi - 1e-3 and math.isfinite(self._x1):
            basis = unit_basis(x, self._x1, w)
            if basis is not None:
                c, s, e = basis
        if not (math.isfinite(c) and math.isfinite(u_prev)):
            self._bad = True
        elif i >= self.settle and math.isfinite(self._c1):
            a, c1, s1 = self._acc, self._c1, self._s1
            a[0] += c * c
            a[1] += s * s
            a[2] += c * s
            a[3] += y * c
            a[4] += y * s
            a[5] += c1 * c1
            a[6] += s1 * s1
            a[7] += c1 * s1
            a[8] += u_prev * c1
            a[9] += u_prev * s1
            self._env += (1.0, e, e * e)
        self._x1 = x if good else math.nan
        self._c1, self._s1 = c, s
        ended = i == self.block - 1
        if ended:
            self._end_block()
            self._i = 0
            self.sign = -self.sign           # u(k) is in the next block's regression
        else:
            self._i = i + 1
        return (self.amp * self.sign * c if math.isfinite(c) else 0.0), ended

    def _end_block(self) -> None:
        a = self._acc
        Y = block_phasor(*a[:5])
        U = block_phasor(*a[5:])
        a[:] = 0.0
        cnt, se, se2 = self._env
        self._env[:] = 0.0
        bad, self._bad = self._bad, False
        mean = se / cnt if cnt > 0 else math.nan
        if mean > 0.0:                       # the reference no tone: its envelope not constant
            bad = bad or bool(math.sqrt(max(se2 / cnt - mean * mean, 0.0)) > _MAX_ENVELOPE_CV * mean)
        else:
            bad = True
        if bad or Y is None or U is None:
            self.skipped += 1
            self._last = None                # no difference across a gap
            return
        self.update(U, Y, mean)

    def update(self, U: complex, Y: complex, envelope: float = 1.0) -> None:
        """One block's phasors and the reference's mean envelope ē over its fit window. The
        regression is on the differences of consecutive blocks,
        Y_b − Y_{b−1} = S·(U_b − U_{b−1}), which the constant D leaves. D is the primary path's
        ratio at ω̂ times the reference's level, so a pair whose levels differ by more than
        ``_MAX_LEVEL_STEP`` (narrowband noise, whose envelope wanders from block to block) is
        left out (``level_steps``): its difference holds the change of D. (Scaling the previous
        block by the ratio of the levels instead biased the duct's estimate by 2.5× in gain:
        its reference also hears the speaker, the probe included.) A step of D is one
        block's error with a regressor (U's change) near zero, so it barely moves S (with D as an
        intercept, old blocks and new ones fitted one line with two intercepts: a step of D
        while W re-converged read as S turned round, measured). A difference whose error exceeds
        4σ + 1.5·|Ŝ·ΔU| is held: followed by a normal one it was a step of D (the block W
        reacted in) and is left out (``discarded``); ``_CONFIRM`` in a row are the path
        changing and all go in."""
        last, self._last = self._last, (U, Y, float(envelope))
        if last is None:
            return
        self._d = Y - self._s * U
        r = float(envelope) / last[2] if last[2] > 0.0 else math.inf
        if not abs(r - 1.0) <= _MAX_LEVEL_STEP:  # the reference's level moved: so did D's
            self.level_steps += 1
            return
        du, dy = U - last[0], Y - last[1]
        err = abs(dy - self._s * du)
        if math.isfinite(self.err2) and err > 4.0 * math.sqrt(self.err2) + 1.5 * abs(self._s * du):
            self._held.append((du, dy))          # an outlier: held until the next blocks tell
            if len(self._held) < _CONFIRM:
                return
        elif self._held:                         # an outlier, then none: a step of D, left out
            self.discarded += len(self._held)
            self._held.clear()
        if len(self._held) >= _CONFIRM:          # outliers in a row: the path changed. The RLS
            self.p = _DELTA                      # starts afresh from the latest (the first
            self.changes += 1                    # spans the change)
        self._held.clear()
        self._rls(du, dy)
        self._d = Y - self._s * U

    def _rls(self, du: complex, dy: complex) -> None:
        p, lam = self.p, self.lam
        err = dy - self._s * du
        den = lam + p * (du.real * du.real + du.imag * du.imag)
        s_new = self._s + p * du.conjugate() / den * err
        p_new = min(p / den, _DELTA)             # no wind-up without excitation
        if not (math.isfinite(abs(s_new)) and math.isfinite(p_new)):
            self.skipped += 1
            return
        self._s, self.p = s_new, p_new
        e2 = abs(dy - s_new * du) ** 2           # a posteriori: the noise's level, with a short
        if not math.isfinite(self.err2):         # memory and each block's share at most 4σ²
            self.err2 = e2                       # (the start's transient fades in ~20 blocks,
        else:                                    # a burst raises it by 1.6× a block at most)
            self.err2 = _ERR_MEMORY * self.err2 + (1 - _ERR_MEMORY) * min(e2, 4.0 * self.err2)
        self.blocks += 1


def _sinusoid_rows(w: float, lags: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(w * lags), -np.sin(w * lags)])


def correct_arx_at(theta: np.ndarray, n: int, m: int, w: float, target: complex) -> bool:
    """In place: the least-norm change of b = θ[n:] that makes the ARX model's response
    B(e^{jω})/A(e^{jω}) equal ``target`` at ``w`` (A unchanged: the poles stay). Needs m ≥ 2;
    False (θ untouched) when A(e^{jω}) or the result is not finite."""
    lags = np.arange(1, m + 1)
    z = np.exp(-1j * w * np.arange(1, n + 1))
    A = 1.0 - complex(np.dot(theta[:n], z)) if n else 1.0 + 0j
    B = complex(np.dot(theta[n:], np.exp(-1j * w * lags)))
    E = target * A - B
    M = _sinusoid_rows(w, lags)
    try:
        coef = np.linalg.solve(M @ M.T, np.array([E.real, E.imag]))
    except np.linalg.LinAlgError:
        return False
    db = M.T @ coef
    if not (np.isfinite(db).all() and math.isfinite(abs(E))):
        return False
    theta[n:] += db
    return True


def rotate_fir_at(g: np.ndarray, w: float, r: complex) -> None:
    """In place: the least-norm change of the FIR g[0..ℓ−1] (g_i on x(k−i)) that multiplies its
    response at ``w`` by ``r`` (ℓ ≥ 2)."""
    lags = np.arange(g.size)
    G = complex(np.dot(g, np.exp(-1j * w * lags)))
    E = (r - 1.0) * G
    M = _sinusoid_rows(w, lags)
    coef = np.linalg.solve(M @ M.T, np.array([E.real, E.imag]))
    g += M.T @ coef
