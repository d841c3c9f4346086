"""The unit disturbance source the data plants share (:mod:`anc_plants.data`,
:mod:`anc_plants.multichannel`)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ['DisturbanceSource', 'BLOCK']

#: white-noise samples drawn at a time
BLOCK = 4096


class DisturbanceSource:
    """The unit disturbance w(k) of the data plants (:class:`FirPlant`, :class:`LtiPlant` and
    the multichannel ones): ``disturbance`` 'tone' (sin, phase kept in (−π, π]), 'noise' (white,
    drawn in blocks from the seed's own generator) or a recorded signal (``_w_file``, looped or
    then 0). The plant sets ``params``, ``seed``, ``_amp``, ``_dphase`` (rad per sample) and
    ``_w_file``; :meth:`_reset_source` starts the source at k = 0."""

    params: dict
    seed: int
    _amp: float
    _dphase: float
    _w_file: np.ndarray             # the recorded disturbance (empty: tone or noise)
    _phase: float
    _wn_rng: np.random.Generator
    _wn_buf: np.ndarray
    _wn_i: int

    def _reset_source(self) -> None:
        self._phase = math.remainder(self.params['disturbance_phase'], 2.0 * math.pi)
        self._wn_rng = np.random.default_rng((self.seed, 1))
        self._wn_buf = self._wn_rng.standard_normal(BLOCK)
        self._wn_i = 0

    def _w_unit(self, k: int) -> float:
        """The unit disturbance signal at sample k ≥ 0 (before the amplitude)."""
        src = self.params['disturbance']
        if src == 'tone':
            th = self._phase
            nxt = th + self._dphase
            self._phase = nxt - 2.0 * math.pi if nxt > math.pi else nxt    # kept in (−π, π]
            return math.sin(th)
        if src == 'noise':
            i = self._wn_i
            if i >= BLOCK:
                self._wn_buf = self._wn_rng.standard_normal(BLOCK)
                i = 0
            self._wn_i = i + 1
            return float(self._wn_buf[i])
        f = self._w_file
        if k < f.size:
            return float(f[k])
        return float(f[k % f.size]) if self.params['disturbance_loop'] else 0.0

    def _w_past(self, n: int) -> np.ndarray:
        """[w(−1), w(−2), …, w(−n)] for the steady start (amplitude included)."""
        p = self.params
        if not p['steady_start'] or n == 0:
            return np.zeros(0)
        src = p['disturbance']
        j = np.arange(1, n + 1)
        if src == 'tone':
            w = np.sin(p['disturbance_phase'] - self._dphase * j)
        elif src == 'noise':
            w = np.random.default_rng((self.seed, 2)).standard_normal(n)
        elif p['disturbance_loop']:
            f = self._w_file
            w = f[(-j) % f.size]
        else:
            return np.zeros(0)
        return self._amp * w
