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


def _loop(ctrl, n=20000, seed=0):
    """y(k) = Σ S_i u(k−i) + Σ P_j x(k−j) + noise, x white (the reference is the noise source
    itself: fully coherent). Returns y and the uncontrolled y (:func:`_flip_loop` without a
    flip)."""
    y, d, _, _ = _flip_loop(ctrl, n, seed=seed)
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


def _flip_loop(ctrl, n, k_flip=None, seed=0):
    """The loop of :func:`_loop` (sensor noise 0.01) whose path S turns sign at ``k_flip``
    (None: never); returns y, d and the model's NMSE against the path of the time (true) and
    its own estimate, each every 1000 samples."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n)
    d = np.convolve(x, P_TRUE)[:n] + 0.01 * rng.standard_normal(n)
    y, u, uh = np.zeros(n), np.zeros(n), np.zeros(S_TRUE.size)     # uh: u(k−1) … u(k−16)
    true, est = {}, {}
    for k in range(n):
        s = S_TRUE if k_flip is None or k < k_flip else -S_TRUE
        y[k] = d[k] + float(s @ uh)
        u[k] = ctrl.step(y[k], x=x[k], u_prev=u[k - 1] if k else 0.0)
        uh[1:] = uh[:-1]
        uh[0] = u[k]
        if k % 1000 == 999:
            b = ctrl.theta[ctrl.n:]
            true[k + 1] = 10 * np.log10(np.sum((b - s) ** 2) / np.sum(s ** 2))
            est[k + 1] = ctrl.diagnostics().get('model_nmse_est_db', np.nan)
    return y, d, true, est


def _db(d, y, a, b):
    return 20 * np.log10(np.std(d[a:b]) / np.std(y[a:b]))


def test_the_models_own_error_estimate_follows_its_true_error_without_ground_truth():
    """``model_nmse_est_db`` (the joint regression's a-priori error times b's variances in P,
    over ‖b‖²) against the NMSE from the true path, every 1000 samples from 2000 on, W adapting
    from 4000: never more than 2 dB optimistic, at most 10 dB pessimistic."""
    _, _, true, est = _flip_loop(_ctrl(), 20000)
    for k in range(2000, 20001, 1000):
        assert true[k] - 2.0 <= est[k] <= true[k] + 10.0, (k, true[k], est[k])


def test_the_scheduled_dither_falls_once_the_model_is_good_and_costs_less():
    fixed, sched = _ctrl(), _ctrl(dither_schedule=True, dither_target_nmse_db=-25.0)
    y0, d, true0, _ = _flip_loop(fixed, 20000)
    y1, _, true1, _ = _flip_loop(sched, 20000)
    assert sched.diagnostics()['dither_scale'] < 0.7 and fixed.diagnostics()['dither_scale'] == 1.0
    assert true1[20000] < -25.0
    assert _db(d, y1, 16000, 20000) > _db(d, y0, 16000, 20000) + 2.0    # measured 28.2 vs 24.1


def test_the_schedule_is_off_by_default_and_refused_without_online_fir():
    ctrl = _ctrl()
    y, _, _, _ = _flip_loop(ctrl, 3000)
    assert ctrl.diagnostics()['dither_scale'] == 1.0
    with pytest.raises(ValueError, match='dither_schedule'):
        FeedforwardFxLMS(secondary_model='online', dither_schedule=True)
    with pytest.raises(ValueError, match='dither_target_nmse_db'):
        _ctrl(dither_target_nmse_db=5.0)


def test_supervised_it_re_identifies_a_flipped_path_and_attenuates_again():
    """The path turns sign at 12,000. Alone, W adapting on the wrong model correlates the
    control with the dither and the model never follows (it amplifies to the end); supervised,
    the fade re-identifies the path with W held, and the loop is back within 3 dB of its level
    before the flip by 6,000 samples after it, the model within −20 dB of the flipped path by
    8,000 (measured: −25 dB; 23.8 dB against 22.9 before, 29 dB at the end)."""
    kw = dict(dither_schedule=True, dither_target_nmse_db=-25.0)
    alone, sup = _ctrl(**kw), _ctrl(supervisor=True, **kw)
    ya, d, true_a, _ = _flip_loop(alone, 24000, k_flip=12000)
    ys, _, true_s, _ = _flip_loop(sup, 24000, k_flip=12000)
    before = _db(d, ys, 11000, 12000)
    assert before > 15.0
    assert _db(d, ya, 23000, 24000) < 0.0 and true_a[24000] > 0.0
    assert _db(d, ys, 17000, 18000) > before - 3.0
    assert true_s[20000] < -20.0
    assert sup.diagnostics()['supervisor_trips'] >= 1


def test_a_live_switch_to_and_from_online_fir_rebuilds_the_model_and_online_to_given_keeps_it():
    ctrl = _ctrl(secondary_model='online', adapt_after=10 ** 9)
    _loop(ctrl, n=2000)
    held = ctrl.theta.copy()
    ctrl.configure(secondary_model='given')          # the online estimate, now held (as before)
    np.testing.assert_array_equal(ctrl.theta, held)
    ctrl.configure(secondary_model='online_fir')     # the joint regression starts afresh
    assert not np.any(ctrl.theta)
    _loop(ctrl, n=2000)
    assert _nmse_db(ctrl) < -20.0
    ctrl.configure(secondary_model='online')
    assert not np.any(ctrl.theta)
