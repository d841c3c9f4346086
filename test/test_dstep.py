"""The STR's d-step-ahead minimum-variance law (``delay``, anc_control.dstep) on a plant with a
known dead time: u(k) first affects y(k+3)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_control.str import SelfTuningRegulator

#: resonant u→y path (poles 0.95·e^{±j2π·0.15}, 150 Hz at fs = 1 kHz) behind z⁻³: h(0..2) = 0;
#: its 3-step predictor's S = B·F has its zeros inside the unit circle (|z| = 0.59, 0.5)
R, TH = 0.95, 2 * math.pi * 0.15
DEN = [1.0, -2 * R * math.cos(TH), R * R]
TONE = 1.0
PLANT = {'plant': 'lti', 'secondary_num': [0.0, 0.0, 0.0, 0.2, 0.1], 'secondary_den': DEN,
         'dt': 1e-3, 'disturbance_frequency_hz': 120.0, 'disturbance_amplitude': TONE,
         # sensor noise 45 dB below the tone's rms (d = the tone: unit primary path)
         'noise_std': TONE / math.sqrt(2) * 10 ** (-45 / 20), 'u_min': -20.0, 'u_max': 20.0}


def _attenuation(delay: int, seed: int, samples: int = 6000) -> float:
    cfg = {'plant': {**PLANT, 'seed': seed}, 'controller': 'str', 'samples': samples,
           'str': {'n': 10, 'm': 10, 'estimator': 'rls', 'delay': delay, 'beta1_min': 0.01,
                   'u_min': -20.0, 'u_max': 20.0}}
    return simulate(cfg).metrics['attenuation_db']


@pytest.mark.parametrize('seed', [1, 2])
def test_delay_3_cancels_the_tone_behind_a_3_sample_dead_time(seed):
    """Measured (6000 samples, n = m = 10, RLS): delay 3 → 40.2, 39.9 dB (seeds 1, 2; floor
    ≈ 45 dB); delay 1 → −38.2 dB on both (b_1 = 0: the one-step law divides by the β1 floor and
    saturates u)."""
    att3 = _attenuation(3, seed)
    att1 = _attenuation(1, seed)
    assert att3 >= 30.0, att3
    assert att1 <= att3 - 20.0, (att1, att3)


def test_delay_parameter_domain_and_live_change():
    with pytest.raises(ValueError, match='delay must be an integer in'):
        SelfTuningRegulator(delay=0)
    s = SelfTuningRegulator(n=2, m=3)
    assert s.settings['delay'] == 1 and s._dstep is None
    assert s.configure(delay=4) is False
    assert s._dstep is not None and s._dstep.delay == 4
    s.configure(n=3)                    # re-sized: the tracker follows
    assert s._dstep._ring.shape == (3, 6)


def test_d_step_estimate_is_the_predictor_and_bad_samples_keep_alignment():
    """Open loop, noise-free ARX y(k) = 0.5 y(k−1) + u(k−3): the d = 3 estimate converges to the
    3-step predictor y(k+3) = 0.125 y(k) + u(k) + 0.5 u(k−1) + 0.25 u(k−2); a bad sample (NaN)
    in the middle leaves it there."""
    rng = np.random.default_rng(0)
    u = rng.standard_normal(600)
    y = np.zeros(600)
    for k in range(3, 600):
        y[k] = 0.5 * y[k - 1] + u[k - 3]
    s = SelfTuningRegulator(n=1, m=3, delay=3, delta=1e6)
    for k in range(600):
        yk = math.nan if k == 300 else y[k]
        s.step(yk, u_prev=u[k - 1] if k else 0.0)
    np.testing.assert_allclose(s.theta, [0.125, 1.0, 0.5, 0.25], atol=1e-6)
    assert s.diagnostics()['bad_samples'] == 1
