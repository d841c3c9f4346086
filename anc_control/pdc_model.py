"""Building blocks of the plant disturbance canceler: ring buffers, guarded ARMAX model copies.

These are the PDC's private helpers (``anc_control.pdc`` uses them); they are plain numpy, no
per-sample allocation in the hot paths.

* :class:`Ring` — a history buffer whose newest-first window is always one contiguous slice
  (every sample is written twice, at ``i`` and ``i + L``), so a regressor or an FIR tap vector is
  ``buf[i:i+n]`` and a filter output is one ``numpy.dot``.
* :class:`ModelCopy` — an output-error copy of the ARMAX plant model
  ``ŷ(k) = Σ a_i ŷ(k−i) + Σ b_j w(k−j)`` (the paper's eq. (1) without the C part), driven by one
  input ``w``; its coefficients are the *guarded* model shared by all copies.
* :func:`stabilise` — the pole guard: reflect nothing, just pull every root of
  ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` that lies outside ``radius`` back onto that radius.
"""
from __future__ import annotations

import numpy as np

__all__ = ['Ring', 'ModelCopy', 'pole_radius', 'poles_inside', 'stabilise']


class Ring:
    """Newest-first history of a scalar signal, ``length`` ≥ 1 samples, zeros initially.

    ``view(n)`` (n ≤ length) is ``[s(k), s(k−1), …, s(k−n+1)]`` where s(k) is the last value
    pushed — a view into the buffer, valid until the next :meth:`push`.
    """

    __slots__ = ('L', 'buf', 'i')

    def __init__(self, length: int):
        self.L = max(1, int(length))
        self.buf = np.zeros(2 * self.L)
        self.i = 0

    def reset(self) -> None:
        self.buf[:] = 0.0
        self.i = 0

    def push(self, value: float) -> None:
        i = self.i - 1
        if i < 0:
            i = self.L - 1
        self.i = i
        self.buf[i] = value
        self.buf[i + self.L] = value

    def view(self, n: int) -> np.ndarray:
        return self.buf[self.i:self.i + n]

    def last(self) -> float:
        return float(self.buf[self.i])


class ModelCopy:
    """Output-error copy of the ARMAX plant model driven by the input ``w``.

    ``out(k) = a·[out(k−1)…out(k−n)] + b·[w(k−1)…w(k−m)]``; call :meth:`output` once per sample
    *after* pushing ``w(k−1)`` into the input ring (which may be shared with other users).

    Parameters
    ----------
    n, m : int
        AR and input orders (≥ 1).
    a, b : numpy.ndarray
        Coefficient arrays (shared with the owner, read at every call; not copied).
    inputs : Ring
        History of the driving signal, length ≥ m.
    keep : int
        Length of the output history kept (≥ n; e.g. ℓ for the filtered-x signal).
    """

    __slots__ = ('n', 'm', 'a', 'b', 'inputs', 'out')

    def __init__(self, n: int, m: int, a: np.ndarray, b: np.ndarray, inputs: Ring, keep: int = 0):
        self.n, self.m, self.a, self.b, self.inputs = n, m, a, b, inputs
        self.out = Ring(max(n, keep))

    def reset(self) -> None:
        self.out.reset()

    def peek(self) -> float:
        """The output at this sample without storing it."""
        return float(np.dot(self.a, self.out.view(self.n)) + np.dot(self.b, self.inputs.view(self.m)))

    def output(self) -> float:
        """Compute the output at this sample, store it in the output history and return it."""
        v = float(np.dot(self.a, self.out.view(self.n)) + np.dot(self.b, self.inputs.view(self.m)))
        self.out.push(v)
        return v


def _companion_roots(a: np.ndarray) -> np.ndarray:
    return np.roots(np.concatenate(([1.0], -np.asarray(a, dtype=np.float64))))


def pole_radius(a) -> float:
    """Largest |root| of ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` (0 for an all-zero ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    if not np.any(a):
        return 0.0
    r = _companion_roots(a)
    return float(np.max(np.abs(r))) if r.size else 0.0


def poles_inside(a, radius: float = 1.0) -> bool:
    """True when every root of ``A(z) = z^n − a_1 z^(n−1) − … − a_n`` has modulus < ``radius``.

    Schur–Cohn step-down (reflection coefficients) on the polynomial scaled by ``radius``:
    O(n²) vector work, no eigenvalues — cheap enough to run every few samples for n = 100.
    """
    a = np.asarray(a, dtype=np.float64)
    n = a.size
    if n == 0:
        return True
    # c(z) = 1 + c_1 z^-1 + … + c_n z^-n with c_i = −a_i / r^i (roots scaled by 1/r)
    c = -a / radius ** np.arange(1, n + 1)
    if not np.isfinite(c).all():
        return False
    for i in range(n, 0, -1):
        k = c[i - 1]
        if not -1.0 < k < 1.0:
            return False
        if i > 1:
            head = c[:i - 1]
            c = (head - k * head[::-1]) / (1.0 - k * k)
    return True


def stabilise(a, radius: float) -> tuple[np.ndarray, bool, float]:
    """Project the poles of the AR part inside ``radius``.

    Parameters
    ----------
    a : array_like
        AR coefficients a_1…a_n (sign convention ``ŷ(k) = Σ a_i ŷ(k−i) + …``).
    radius : float
        Largest pole modulus allowed, 0 < radius < 1.

    Returns
    -------
    (a_stable, changed, max_radius)
        ``a_stable`` equals ``a`` when every pole is inside ``radius`` (``changed`` False);
        otherwise the offending roots are scaled onto ``radius`` keeping their angle (conjugate
        pairs stay pairs, so the coefficients stay real). ``max_radius`` is the largest pole
        modulus *before* projection. A non-finite ``a`` gives ``(zeros, True, inf)``.
    """
    a = np.asarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        return np.zeros_like(a), True, float('inf')
    if not np.any(a):
        return a.copy(), False, 0.0
    r = _companion_roots(a)
    mod = np.abs(r)
    rmax = float(mod.max()) if r.size else 0.0
    if rmax < radius:
        return a.copy(), False, rmax
    big = mod >= radius
    r = r.copy()
    r[big] *= radius / mod[big]
    poly = np.real(np.poly(r))
    return -poly[1:].astype(np.float64), True, rmax

