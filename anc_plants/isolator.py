"""The paper's 2-DOF active vibration isolator (Shaw, §4, Figure 6), non-dimensional.

Main mass m1 on the ground through spring k1 and damper b1; secondary mass m2 on m1 through
k2, b2; the actuator force u acts between the masses (+u on m2, −u on m1); the disturbance force
d(t) = A·sin(ωt + φ) acts on m1; the output is the displacement of m2::

    m1 x1'' = −k1 x1 − b1 x1' + k2 (x2 − x1) + b2 (x2' − x1') + d(t) − u
    m2 x2'' = −k2 (x2 − x1) − b2 (x2' − x1') + u
    y = x2 + noise

u is held constant over each sample (ZOH) and the discretisation is exact (matrix exponential).
The sinusoidal disturbance is integrated exactly too: the state is augmented with the harmonic
oscillator s = [sin(ωt+φ), cos(ωt+φ)], s' = [[0, ω], [−ω, 0]] s, d = A·s₁, and the augmented
autonomous system is discretised once with the matrix exponential.
"""
from __future__ import annotations

import math

import numpy as np

from .base import LinearPlant, Param

__all__ = ['IsolatorPlant', 'isolator_matrices', 'natural_frequencies']


def isolator_matrices(m1=1.0, m2=0.2, k1=1.0, k2=1.0, b1=0.1, b2=0.1):
    """Continuous-time model ``x' = A x + Bu u + Bd d``, ``y = C x`` with x = [x1, x1', x2, x2']."""
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-(k1 + k2) / m1, -(b1 + b2) / m1, k2 / m1, b2 / m1],
                  [0.0, 0.0, 0.0, 1.0],
                  [k2 / m2, b2 / m2, -k2 / m2, -b2 / m2]])
    Bu = np.array([0.0, -1.0 / m1, 0.0, 1.0 / m2])
    Bd = np.array([0.0, 1.0 / m1, 0.0, 0.0])
    C = np.array([0.0, 0.0, 1.0, 0.0])
    return A, Bu, Bd, C


def natural_frequencies(m1=1.0, m2=0.2, k1=1.0, k2=1.0) -> np.ndarray:
    """Undamped natural frequencies (rad per time unit), ascending: √eig(M⁻¹K)."""
    K = np.array([[k1 + k2, -k2], [-k2, k2]])
    lam = np.linalg.eigvals(np.linalg.solve(np.diag([m1, m2]), K))
    return np.sqrt(np.sort(lam.real))


class IsolatorPlant(LinearPlant):
    """2-DOF mass–spring–damper with an active isolator between the masses (paper §4).

    Parameters (all keyword; non-dimensional units)
    ----------
    m1, m2 : float in [1e-3, 1e6]
        Main and secondary masses (default 1, 0.2).
    k1, k2 : float in [1e-3, 1e6]
        Ground and isolator stiffnesses (default 1, 1).
    b1, b2 : float in [0, 1e6]
        Ground and isolator damping coefficients (default 0.1, 0.1).
    actuator_polarity : {1, -1}
        Sign of the actuator force (default 1; -1: reversed, the u path's phase moves 180°).
    disturbance_amplitude : float in [0, 1e9]
        Force amplitude A on m1 (default 1.0).
    disturbance_frequency_hz : float in [1e-4, 10)
        Disturbance frequency in cycles per time unit (ω/2π). Default (None): the first
        undamped natural frequency of the constructor's parameters, 0.89856 rad/unit
        (0.14301 cycles/unit, period ≈ 139.8 samples).
    disturbance_phase : float
        φ in rad (default 0).
    noise_std : float in [0, 1e9]
        Sensor-noise standard deviation on y (default 0.05 ≈ 45 dB below the 9.04 rms
        first-mode response).
    u_min, u_max : float
        Actuator force limits (default −100, 100).
    seed : int >= 0
        Noise seed (default 0).
    steady_start : bool
        False (default): the plant starts at rest and the disturbance is switched on at k = 0;
        True: at k = 0 the disturbance response is already in its periodic steady state.
    schedule, schedule_param, schedule_time_s, schedule_value, schedule_ramp_s
        Time-varying parameters (see :mod:`anc_plants.base`); schedulable: m1, m2, k1, k2, b1, b2,
        actuator_polarity, disturbance_amplitude, disturbance_frequency_hz, noise_std.
    """

    name = 'isolator'
    dt = 0.05
    study_samples = 20000
    quick_samples = 3000
    y_unit = ''
    u_unit = ''
    time_unit = 'non-dimensional'     # ΔT = 0.05 of the paper's time units
    PARAMS = {
        'm1': Param(1.0, 1e-3, 1e6, unit='1', doc='main mass'),
        'm2': Param(0.2, 1e-3, 1e6, unit='1', doc='secondary (isolated) mass'),
        'k1': Param(1.0, 1e-3, 1e6, unit='1', doc='stiffness main mass to ground'),
        'k2': Param(1.0, 1e-3, 1e6, unit='1', doc='isolator stiffness between the masses'),
        'b1': Param(0.1, 0.0, 1e6, unit='1', doc='damping main mass to ground'),
        'b2': Param(0.1, 0.0, 1e6, unit='1', doc='isolator damping between the masses'),
        'actuator_polarity': Param(1.0, kind=float, choices=(1.0, -1.0), unit='1',
                                   doc='sign of the actuator path: 1 as wired, -1 with '
                                       'the actuator force reversed (a polarity flip: 180 '
                                       'degrees at every frequency)'),
        'disturbance_frequency_hz': Param(None, 1e-4, math.inf, unit='cycles/time unit',
                                          doc='disturbance frequency, cycles per time unit '
                                              '(default: the first natural frequency / 2π)'),
    }
    COMMON_DEFAULTS = {'disturbance_amplitude': 1.0, 'noise_std': 0.05, 'u_min': -100.0,
                       'u_max': 100.0}

    def _derive_defaults(self, values: dict) -> dict:
        if values['disturbance_frequency_hz'] is None:
            w1 = natural_frequencies(values['m1'], values['m2'], values['k1'], values['k2'])[0]
            values['disturbance_frequency_hz'] = float(w1 / (2 * math.pi))
        return values

    def natural_frequencies(self) -> np.ndarray:
        """Undamped natural frequencies (rad/unit) at the current parameters."""
        p = self.params
        return natural_frequencies(p['m1'], p['m2'], p['k1'], p['k2'])

    def continuous_model(self):
        """(A, Bu, Bd, C) of the continuous model at the current parameters."""
        p = self.params
        return isolator_matrices(p['m1'], p['m2'], p['k1'], p['k2'], p['b1'], p['b2'])

    def _build_paths(self) -> None:
        p = self.params
        A, Bu, Bd, C = self.continuous_model()
        dt = self.dt
        # u path: exact ZOH, expm([[A, B], [0, 0]] dt)
        M = np.zeros((5, 5))
        M[:4, :4] = A
        M[:4, 4] = Bu
        E = self._expm(M * dt)
        self._Au = E[:4, :4]
        self._Bu = E[:4, 4].copy()
        if p['actuator_polarity'] != 1.0:       # the force reversed: the ZOH input vector negated
            self._Bu *= p['actuator_polarity']
        self._Cu = C.copy()
        # disturbance path: plant + harmonic oscillator, exact
        w = 2 * math.pi * p['disturbance_frequency_hz']
        Z = np.zeros((6, 6))
        Z[:4, :4] = A
        Z[:4, 4] = Bd * p['disturbance_amplitude']
        Z[4, 5] = w
        Z[5, 4] = -w
        self._Ad = self._expm(Z * dt)
        self._Ad[4:, :4] = 0.0
        self._Cd = np.concatenate([C, [0.0, 0.0]])
        # a scenario's source force s(k) on m1, held over the sample (exact ZOH)
        M[:4, 4] = Bd
        self._Bs = np.concatenate([self._expm(M * dt)[:4, 4], [0.0, 0.0]])
        self._z_plant = [0, 1, 2, 3]
        self._osc = [4, 5]
