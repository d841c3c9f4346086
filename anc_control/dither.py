"""Dither generator δ(k) for plant identification (PDC, Figures 2–5 of the paper).

A :class:`Dither` draws a reproducible white sequence from its own seeded
``numpy.random.Generator`` (PCG64). A frame of ``n`` values is exactly the next ``n`` values that
``n`` successive :meth:`Dither.sample` calls would return, so a node that publishes frames ahead of
time and an in-process loop that draws one sample per step see the same sequence.
"""
from __future__ import annotations

import numpy as np

from anc_control.schema import Param, Schema

__all__ = ['Dither', 'DISTRIBUTIONS', 'DITHER_SCHEMA']

DISTRIBUTIONS = ('uniform', 'gaussian')

#: the parameters of :class:`Dither`
DITHER_SCHEMA = Schema({
    'amplitude': Param(1.0, 0.0, np.inf, unit='actuation units',
                       doc='dither scale a: uniform U(−a, a), gaussian N(0, a²)'),
    'distribution': Param('uniform', kind=str, choices=DISTRIBUTIONS, doc='distribution of δ(k)'),
    'seed': Param(0, 0, np.inf, kind=int, nullable=True, unit='1',
                  doc='seed of the dither generator; None: OS entropy (not reproducible)'),
}, label='dither')

_COUNT0 = Param(0, 0, kind=int, unit='samples')

#: how many values :meth:`Dither.sample` draws from the generator at once (block draws give the
#: values of single draws, in the same order)
_AHEAD = 256
_NONE = np.empty(0)


class Dither:
    """White dither sequence δ(k).

    Parameters
    ----------
    amplitude : float
        Scale ``a`` ≥ 0, in the unit of the actuation (V for the experiments, non-dimensional for
        the isolator). ``'uniform'``: δ ~ U(−a, a) (the paper's "uniformly distributed random
        signal between ±a"; variance a²/3). ``'gaussian'``: δ ~ N(0, a²), i.e. ``a`` is the
        standard deviation. ``a = 0`` gives an all-zero dither.
    distribution : {'uniform', 'gaussian'}
        Distribution of δ(k).
    seed : int or None
        Seed ≥ 0 of the generator; None draws fresh OS entropy (not reproducible). :meth:`reset`
        restarts the same sequence.

    Attributes
    ----------
    position : int
        Number of values drawn since construction / the last :meth:`reset` (= the sample index
        k of the next value).
    """

    def __init__(self, amplitude: float = 1.0, distribution: str = 'uniform', seed: int | None = 0):
        p = DITHER_SCHEMA.check({'amplitude': amplitude, 'distribution': distribution,
                                 'seed': seed})
        self.amplitude, self.distribution, self.seed = p['amplitude'], p['distribution'], p['seed']
        self._entropy = (self.seed if self.seed is not None
                         else np.random.SeedSequence().entropy)
        self.reset()

    def reset(self) -> None:
        """Restart the sequence from its first value (same seed)."""
        self._rng = np.random.default_rng(self._entropy)
        self.position = 0
        self._buf = _NONE          # values drawn ahead for sample(), in order: _buf[_i:]
        self._i = 0

    def _draw(self, size):
        a = self.amplitude
        if self.distribution == 'uniform':
            # -a + 2a·r with r ~ U[0, 1): elementwise identical for scalar and block draws
            return a * (2.0 * self._rng.random(size) - 1.0)
        return a * self._rng.standard_normal(size)

    def sample(self) -> float:
        """The next value δ(k)."""
        i = self._i
        buf = self._buf
        if i >= buf.shape[0]:      # the generator's next _AHEAD values, drawn at once
            buf = self._buf = self._draw(_AHEAD)
            i = 0
        self._i = i + 1
        self.position += 1
        return float(buf[i])

    def frame(self, n: int) -> np.ndarray:
        """The next ``n`` ≥ 0 values δ(k)…δ(k+n−1) as a new float64 array."""
        n = _COUNT0.check('n', n)
        i = self._i
        have = min(n, self._buf.shape[0] - i)       # the values sample() drew ahead come first
        if have:
            out = np.empty(n)
            out[:have] = self._buf[i:i + have]
            self._i = i + have
            if n > have:
                out[have:] = self._draw(n - have)
        else:
            out = np.asarray(self._draw(n), dtype=np.float64)
        self.position += n
        return out

    def variance(self) -> float:
        """Theoretical variance of δ: a²/3 (uniform) or a² (gaussian)."""
        a2 = self.amplitude ** 2
        return a2 / 3.0 if self.distribution == 'uniform' else a2

    def __repr__(self) -> str:
        return (f'Dither(amplitude={self.amplitude!r}, distribution={self.distribution!r}, '
                f'seed={self.seed!r})')
