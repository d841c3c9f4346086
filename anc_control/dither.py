"""Dither generator δ(k) for plant identification (PDC, Figures 2–5 of the paper).

A :class:`Dither` draws a reproducible white sequence from its own seeded
``numpy.random.Generator`` (PCG64). A frame of ``n`` values is exactly the next ``n`` values that
``n`` successive :meth:`Dither.sample` calls would return, so a node that publishes frames ahead of
time and an in-process loop that draws one sample per step see the same sequence.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['Dither', 'DISTRIBUTIONS']

DISTRIBUTIONS = ('uniform', 'gaussian')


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
        amplitude = float(amplitude)
        if not (amplitude >= 0.0 and math.isfinite(amplitude)):
            raise ValueError(f'amplitude must be a finite float >= 0, got {amplitude!r}')
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f'distribution must be one of {DISTRIBUTIONS}, got {distribution!r}')
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or int(seed) < 0):
            raise ValueError(f'seed must be an integer >= 0 or None, got {seed!r}')
        self.amplitude = amplitude
        self.distribution = distribution
        self.seed = None if seed is None else int(seed)
        self._entropy = (self.seed if self.seed is not None
                         else np.random.SeedSequence().entropy)
        self.reset()

    def reset(self) -> None:
        """Restart the sequence from its first value (same seed)."""
        self._rng = np.random.default_rng(self._entropy)
        self.position = 0

    def _draw(self, size):
        a = self.amplitude
        if self.distribution == 'uniform':
            # -a + 2a·r with r ~ U[0, 1): elementwise identical for scalar and block draws
            return a * (2.0 * self._rng.random(size) - 1.0)
        return a * self._rng.standard_normal(size)

    def sample(self) -> float:
        """The next value δ(k)."""
        self.position += 1
        return float(self._draw(None))

    def frame(self, n: int) -> np.ndarray:
        """The next ``n`` ≥ 0 values δ(k)…δ(k+n−1) as a new float64 array."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or int(n) < 0:
            raise ValueError(f'n must be an integer >= 0, got {n!r}')
        n = int(n)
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
