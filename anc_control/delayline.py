"""Newest-first sample histories as doubled ring buffers.

Every sample is written twice, at position p and p + ℓ, so the newest-first window
[x(k), x(k−1), …, x(k−ℓ+1)] is always one contiguous slice of the buffer: an FIR output or a
regressor is one ``numpy.dot`` and a push allocates nothing. Every history in
:mod:`anc_control` (the FIR and LMS filters, the ARX regressors, the PDC's model inputs) is one.
"""
from __future__ import annotations

import numpy as np

from anc_control.schema import COUNT
from anc_core import kernels as _K

__all__ = ['DelayLine']


class DelayLine:
    """Newest-first history of ``length`` samples (zero initial state).

    Parameters
    ----------
    length : int
        Number of samples ℓ ≥ 1 kept.
    """

    __slots__ = ('length', '_buf', '_p')

    def __init__(self, length: int):
        self.length = COUNT.check('length', length)
        self._buf = np.zeros(2 * self.length)
        self._p = 0

    def push(self, x: float) -> None:
        """Shift in x(k); the oldest sample drops out."""
        p = self._p - 1
        L = self.length
        if p < 0:
            p = L - 1
        buf = self._buf
        buf[p] = x
        buf[p + L] = x
        self._p = p

    def extend(self, xs) -> None:
        """Push a block of samples, oldest first (equivalent to repeated :meth:`push`)."""
        xs = np.asarray(xs, dtype=np.float64).ravel()
        L = self.length
        if xs.size >= L:
            newest_first = xs[::-1][:L]
            self._buf[:L] = newest_first
            self._buf[L:] = newest_first
            self._p = 0
        elif xs.size:
            self._p = _K.delay_push_block(self._buf, self._p, L, xs)   # the pushes, one call

    def view(self, n: int | None = None) -> np.ndarray:
        """[x(k), x(k−1), …, x(k−n+1)] (n ≤ ℓ; all ℓ samples by default): a contiguous view,
        valid until the next push."""
        p = self._p
        return self._buf[p:p + (self.length if n is None else n)]

    def last(self) -> float:
        """x(k), the newest sample (0.0 before the first push)."""
        return float(self._buf[self._p])

    def at(self, j: int) -> float:
        """x(k − j) for 0 ≤ j < ℓ."""
        return float(self._buf[self._p + j])

    def clear(self) -> None:
        """Zero the history."""
        self._buf[:] = 0.0
        self._p = 0
