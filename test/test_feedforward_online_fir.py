"""The feedforward FxLMS's ``secondary_model: online_fir``: the secondary path identified online
from the dither, jointly with the reference's path, for broadband disturbances."""
from __future__ import annotations

import numpy as np
import pytest

from anc_control.feedforward import FeedforwardFxLMS

#: a secondary path u → y with a one-sample delay and a decaying ring (taps 1..16)
_K = np.arange(16)
S_TRUE = 0.8 * np.exp(-_K / 4.0) * np.cos(0.9 * _K + 0.3)
#: the primary path reference → y (taps 0..23, four samples of lead over S: causal control)
P_TRUE = np.r_[np.zeros(6), 0.6 * np.exp(-np.arange(18) / 6.0) * np.sin(0.5 * np.arange(18) + 1.0)]


def _loop(ctrl, n=20000, seed=0, noise=0.01):
    """y(k) = Σ S_i u(k−i) + Σ P_j x(k−j) + noise, x white (the reference is the noise source
    itself: fully coherent). Returns y, the uncontrolled y and the controller."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n)
    d = np.convolve(x, P_TRUE)[:n] + noise * rng.standard_normal(n)
    y = np.zeros(n)
    u = np.zeros(n + 1)
    uh = np.zeros(S_TRUE.size)                  # u(k−1) … u(k−16)
    for k in range(n):
        y[k] = d[k] + float(S_TRUE @ uh)
        u[k] = ctrl.step(y[k], x=x[k], u_prev=u[k - 1] if k else 0.0)
        uh[1:] = uh[:-1]
        uh[0] = u[k]
    return y, d


def _ctrl(**kw):
    base = dict(secondary_model='online_fir', model_n=1, model_m=16, model_reference_taps=64,
                model_delta=100.0, model_forgetting=0.9995, dither_amplitude=0.1, seed=3,
                fir_length=32, mu=0.05, adapt_after=4000, u_min=-20.0, u_max=20.0)
    return FeedforwardFxLMS(**{**base, **kw})


def _nmse_db(ctrl):
    b = ctrl.theta[ctrl.n:]
    return 10 * np.log10(np.sum((b - S_TRUE) ** 2) / np.sum(S_TRUE ** 2))


def test_it_identifies_the_path_under_a_broadband_disturbance_and_cancels_it():
    """W adapting, the model identified from the dither all along: the path to −25 dB NMSE
    (measured −37.5 to −38.9 on seeds 0–3) and the disturbance down by 20 dB (24)."""
    ctrl = _ctrl()
    y, d = _loop(ctrl)
    assert np.allclose(ctrl.theta[:ctrl.n], 0.0)            # a FIR: no poles
    assert _nmse_db(ctrl) < -25.0, _nmse_db(ctrl)
    tail = slice(16000, 20000)
    db = 20 * np.log10(np.std(d[tail]) / np.std(y[tail]))
    assert db > 20.0, db


def test_the_reference_taps_take_the_disturbance_out_of_the_models_error():
    """The same samples before W starts (W held: the loop is open but for the dither): with
    the reference's taps the model is ≥ 10 dB closer to the path than from the dither alone,
    whose error holds the whole broadband disturbance."""
    joint, alone = _ctrl(adapt_after=10 ** 9), _ctrl(adapt_after=10 ** 9, model_reference_taps=0)
    _loop(joint, n=4000)
    _loop(alone, n=4000)
    assert _nmse_db(joint) < _nmse_db(alone) - 10.0, (_nmse_db(joint), _nmse_db(alone))


def test_the_online_notch_model_is_not_the_one_for_broadband():
    """The notch-prewhitened ``online`` model (for a tonal reference) on the same loop: it has
    no tone to take out and ends far from the path, where ``online_fir`` is within −20 dB."""
    notch = _ctrl(secondary_model='online', model_n=1, model_m=16, adapt_after=10 ** 9)
    _loop(notch, n=8000)
    assert _nmse_db(notch) > -10.0


@pytest.mark.parametrize('bad', [-1, 4097, 2.5, 'x'])
def test_model_reference_taps_is_refused_outside_its_domain(bad):
    with pytest.raises(ValueError, match='model_reference_taps'):
        _ctrl(model_reference_taps=bad)


def test_a_live_change_of_the_reference_taps_rebuilds_the_model():
    ctrl = _ctrl()
    _loop(ctrl, n=3000)
    assert np.any(ctrl.theta != 0.0)
    ctrl.configure(model_reference_taps=8)
    assert not np.any(ctrl.theta) and ctrl.settings['model_reference_taps'] == 8
    _loop(ctrl, n=500)                          # and it steps with the new size
    assert np.isfinite(ctrl.theta).all()
