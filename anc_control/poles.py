"""Pole tests and the pole guard of ARX models (the PDC's model copies).

* :func:`poles_inside` — whether every root of ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` lies inside
  a radius, without eigenvalues in the common case (two sufficient tests, then Schur–Cohn).
* :func:`guarded` — the pole guard of the model copies: an estimate is taken when every pole is
  inside the guard circle; a marginal one of a low-order model is projected (:func:`stabilise`),
  of a high-order model refused without eigenvalues; else the last accepted one is kept.
* :func:`stabilise` — pull every root outside ``radius`` back onto it, keeping its angle, and
  check the rebuilt polynomial (refused when it fails the pole test).
* :func:`pole_radius` — the largest root modulus.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from anc_core import kernels as _K

__all__ = ['pole_radius', 'poles_inside', 'stabilise', 'guarded', 'refused']


def _companion_roots(a: np.ndarray) -> np.ndarray:
    return np.roots(np.concatenate(([1.0], -np.asarray(a, dtype=np.float64))))


def pole_radius(a) -> float:
    """Largest |root| of ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` (0 for an all-zero ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    if not np.any(a):
        return 0.0
    r = _companion_roots(a)
    return float(np.max(np.abs(r))) if r.size else 0.0


#: Below this AR order the Schur–Cohn step-down costs about as much as the frequency-domain
#: certificate (≈ 20 µs), so :func:`poles_inside` goes straight to the exact test.
_CERT_MIN_ORDER = 16
#: Slack of the two sufficient tests: they accept only with this margin (absolute, in the
#: scale of the monic polynomial), far above their rounding error and the step-down's, so an
#: accepted polynomial is one the exact test also accepts.
_CERT_SLACK = 1e-9


def poles_inside(a, radius: float = 1.0) -> bool:
    """True when every root of ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` has modulus < ``radius``.

    With ``c_i = −a_i / radius^i`` this is the stability of ``c(z) = 1 + c_1 z^-1 + … + c_n z^-n``.
    Two cheap *sufficient* tests run first (they can only answer True; when they are
    inconclusive the exact Schur–Cohn step-down decides, so the result is the exact test's):

    1. ``Σ|c_i| < 1`` (O(n)): then ``|c(z) − 1| < 1`` on and outside the unit circle.
    2. for n ≥ 16, a certified winding number of ``c(e^{jω})`` from two FFTs (see
       :func:`_winding_certificate`): O(N log N) with N ≈ 8 n instead of the step-down's O(n²)
       Python-level loop; it accepts resonant models (poles near the circle) that the sum bound
       cannot, e.g. the converged duct model (n = 100, Σ|c_i| ≈ 1.75).
    """
    a = np.asarray(a, dtype=np.float64)
    n = a.size
    if n == 0:
        return True
    scale = _powers(float(radius), n)
    if _K.active() == 'numba':           # the whole test in one compiled call
        return bool(_K.poles_inside_scaled(np.ascontiguousarray(a), scale))
    # c(z) = 1 + c_1 z^-1 + … + c_n z^-n with c_i = −a_i / r^i (roots scaled by 1/r)
    c = -a / scale
    if not np.isfinite(c).all():
        return False
    with np.errstate(over='ignore', invalid='ignore'):   # huge c: the tests just fail
        if _sum_bound(c):
            return True
        # the certificate saves the reference step-down's Python loop; compiled, the exact
        # step-down is cheaper than the certificate (≈ 10 µs at n = 100). Either way the answer
        # is the exact test's
        if n >= _CERT_MIN_ORDER and _K.active() == 'python' and _winding_certificate(c):
            return True
    return _schur_cohn_inside(c)


@functools.lru_cache(maxsize=64)
def _powers(radius: float, n: int) -> np.ndarray:
    """[r, r², …, rⁿ] (shared: not to be written; a guard's radius and order change rarely)."""
    return radius ** np.arange(1, n + 1)


def _sum_bound(c: np.ndarray) -> bool:
    """Sufficient stability test ``Σ|c_i| < 1``: for |z| ≥ 1, |Σ c_i z^-i| ≤ Σ|c_i| < 1, so
    c(z) ≠ 0. The step-down keeps it: c' = (c − k c̃)/(1 − k²) has Σ|c'| ≤ (S − |k|)/(1 − |k|) ≤ S,
    so every reflection coefficient the exact test meets has |k| ≤ S < 1."""
    return float(np.sum(np.abs(c))) < 1.0 - _CERT_SLACK


def _winding_certificate(c: np.ndarray) -> bool:
    """Sufficient stability test: c(e^{jω}) provably never vanishes and winds 0 times round 0.

    ``c(e^{jω}) = e^{−jnω} Π (e^{jω} − p_i)``, so its winding number is (#poles inside) − n: 0
    exactly when the polynomial is stable. On a grid ω_k = 2πk/N (rfft; the coefficients are
    real, so [0, π] suffices) with values F_k and derivative magnitudes |D_k| = |Σ i c_i e^{−jiω_k}|,
    Taylor's bound gives, for ω_k ≤ ω ≤ ω_k + h, |c(e^{jω}) − F_k| ≤ |D_k| h + L₂ h²/2 with
    L₂ = Σ i²|c_i|, h = 2π/N. When that radius plus a rounding slack is below |F_k| for every k,
    the curve stays in a disc around F_k that excludes 0 (so c ≠ 0 on the circle, with margin)
    and its argument changes by less than π/2 on each step — the winding number is the sum of
    the principal angles of F_{k+1}/F_k, exactly. Inconclusive (False) otherwise. N is the
    power of two ≥ 8(n + 1) (≥ 256): 1024 for n = 100, about 60 µs.
    """
    n = c.size
    N = 256
    while N < 8 * (n + 1):
        N *= 2
    i = np.arange(1, n + 1, dtype=np.float64)
    v = np.empty(n + 1)
    v[0] = 1.0
    v[1:] = c
    F = np.fft.rfft(v, N)
    v[0] = 0.0
    v[1:] = i * c
    D = np.fft.rfft(v, N)
    h = 2.0 * np.pi / N
    ac = np.abs(c)
    slack = _CERT_SLACK * (1.0 + float(ac.sum()) + float(np.dot(i, ac)))
    reach = np.abs(D[:-1]) * h + (0.5 * h * h * float(np.dot(i * i, ac)))
    if not (np.abs(F[:-1]) > reach + slack).all():
        return False
    turn = float(np.sum(np.angle(F[1:] * np.conj(F[:-1]))))   # arg change over [0, π]
    return abs(turn) < 0.5 * np.pi                               # winding = turn/π = 0


def _schur_cohn_inside(c: np.ndarray) -> bool:
    """The exact test: Schur–Cohn step-down (reflection coefficients) of the finite
    ``c(z) = 1 + c_1 z^-1 + … + c_n z^-n``; True when every root has modulus < 1. O(n²), no
    eigenvalues: the kernel :func:`anc_core.kernels.schur_cohn` (compiled, or its reference
    on Python floats)."""
    return bool(_K.schur_cohn(np.ascontiguousarray(c, dtype=np.float64)))


def _check_limit(radius: float) -> float:
    """The pole test a projection onto ``radius`` must pass: every root of the rebuilt
    polynomial inside halfway between the guard circle and the unit circle (radius < 1), or
    within a relative 1e-6 of ``radius`` (radius ≥ 1: rounding only)."""
    return 0.5 * (1.0 + radius) if radius < 1.0 else radius * (1.0 + 1e-6)


def stabilise(a, radius: float) -> tuple[np.ndarray | None, bool, float]:
    """Project the poles of the AR part inside ``radius``.

    Parameters
    ----------
    a : array_like
        AR coefficients a_1…a_n (sign convention ``ŷ(k) = Σ a_i ŷ(k−i) + …``).
    radius : float
        Largest pole modulus allowed, 0 < radius (< 1 for a model copy's guard).

    Returns
    -------
    (a_stable, changed, max_radius)
        ``a_stable`` equals ``a`` when every pole is inside ``radius`` (``changed`` False);
        otherwise the offending roots are scaled onto ``radius`` keeping their angle (conjugate
        pairs stay pairs, so the coefficients stay real) and the polynomial is rebuilt from
        them. The rebuilt polynomial is checked with :func:`poles_inside` (every root inside
        halfway between ``radius`` and the unit circle): rebuilding a high-order polynomial from
        clustered roots can lose every digit (roots pushed back outside the unit circle,
        coefficients of 1e8), and such a projection is refused — ``a_stable`` is then None and
        the caller keeps its last accepted model. ``max_radius`` is the largest pole modulus
        *before* projection. A non-finite ``a`` gives ``(zeros, True, inf)``; one whose roots
        cannot be computed ``(None, True, inf)``.
    """
    a = np.asarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        return np.zeros_like(a), True, float('inf')
    if not np.any(a):
        return a.copy(), False, 0.0
    try:
        r = _companion_roots(a)
    except np.linalg.LinAlgError:            # eigenvalues did not converge (wild coefficients)
        return None, True, float('inf')
    mod = np.abs(r)
    rmax = float(mod.max()) if r.size else 0.0
    if not np.isfinite(rmax):
        return None, True, float('inf')
    if rmax < radius:
        return a.copy(), False, rmax
    big = mod >= radius
    r = r.copy()
    r[big] *= radius / mod[big]
    a_new = -np.real(np.poly(r))[1:].astype(np.float64)
    if not poles_inside(a_new, _check_limit(radius)):
        return None, True, rmax
    return a_new, True, rmax


#: the highest AR order whose marginally unstable estimates the guard projects. The projection
#: needs the roots (np.roots, O(n³): ≈ 5 ms at n = 100 on a 2-core machine, longer than a
#: sample clock can wait — 15 periods at 3 kHz) and rebuilds the polynomial from them, which
#: loses the digits of a high-order model with roots clustered near the circle (the duct's
#: n = 100 model: 109 of 118 projections refused by the pole test in 30,000 samples).
#: Above this order a marginal estimate is refused without eigenvalues.
PROJECT_MAX_ORDER = 16
#: halvings of the bisection that bounds the largest pole modulus of a marginally unstable
#: estimate above PROJECT_MAX_ORDER, from [radius, 1/radius]: within (1/radius − radius) / 2^6
#: (3e-5 at radius 0.999)
BOUND_HALVINGS = 6
#: halvings for an estimate far outside, from [1/radius, Cauchy's bound 1 + max|a_i|]
FAR_HALVINGS = 12


def guarded(a: np.ndarray, radius: float) -> tuple[np.ndarray | None, float | None]:
    """What a model copy may take from a finite AR estimate ``a`` (the pole guard of the PDC and
    the feedforward controller).

    Returns ``(a, None)`` when every pole is inside ``radius`` (< 1; checked without
    eigenvalues). Otherwise, up to order :data:`PROJECT_MAX_ORDER`: ``(projection,
    max_radius)`` when the estimate is marginally unstable (max |pole| ≤ 1/radius) and its
    projection (:func:`stabilise`, poles scaled onto ``radius``) passes the pole test, ``(None,
    max_radius)`` otherwise — keep the last accepted model: the estimate is far outside
    (projecting a wild estimate would pile many poles onto the guard circle), or its projection
    failed the test (see :func:`refused`); ``max_radius`` is the largest pole modulus of ``a``.
    Above that order no eigenvalues: ``(None, bound)``, the last accepted model kept, with an
    upper bound of the largest pole modulus from a bisection of pole tests — within (1/radius −
    radius) / 2^BOUND_HALVINGS for a marginal estimate (a refusal), coarser (2^FAR_HALVINGS
    steps up to Cauchy's bound) for one far outside, ``inf`` for an overflowing one.
    """
    if poles_inside(a, radius):
        return a, None
    if np.size(a) <= PROJECT_MAX_ORDER:
        a_new, _, rmax = stabilise(a, radius)
        return (None if rmax > 1.0 / radius else a_new), rmax
    a = np.ascontiguousarray(a, dtype=np.float64)
    outer = 1.0 / radius
    if radius < 1.0:
        # the bisection assumes every pole inside 1/radius; when it is not so, it never moves
        # its upper end, and a pole test at 1/radius tells the far estimate apart
        bound = float(_K.pole_bound(a, radius, outer, BOUND_HALVINGS))
        if bound < outer or poles_inside(a, outer):
            return None, bound
    cauchy = 1.0 + float(np.max(np.abs(a)))              # every root has |z| < 1 + max|a_i|
    if not math.isfinite(cauchy):
        return None, math.inf
    return None, float(_K.pole_bound(a, outer, max(cauchy, outer), FAR_HALVINGS))


def refused(a_new, rmax: float | None, radius: float) -> bool:
    """Whether a :func:`guarded` answer ``(a_new, rmax)`` is a refused estimate: a marginally
    unstable one (max |pole|, or its bound, ≤ 1/radius) whose projection failed the pole test
    or that was too high an order to project — as opposed to one far outside."""
    return a_new is None and rmax is not None and rmax <= 1.0 / radius
