"""anc_control.feedforward.FeedforwardFxLMS and the plants' reference x (plant/x): convergence on a
tone through a known secondary path, the online (dither, scheme B) model, the isolator in
simulate, bad samples, freeze, the schema."""
import math

import numpy as np
import pytest

from anc_compose.experiment import EXPERIMENTS
from anc_compose.simulate import simulate
from anc_control.armax import arx_response
from anc_control.feedforward import FEEDFORWARD_SCHEMA, FeedforwardFxLMS
from anc_control.metrics import attenuation_db
from anc_plants import PLANTS, make_plant

#: a known, stable secondary path y = B/A u (one-sample delay): n = m = 2
S_THETA = np.array([1.2, -0.5, 0.4, 0.2])
W0 = 0.15                        # the tone, rad/sample


def _s_response(theta, w):
    n = 2
    z = np.exp(-1j * w)
    return (theta[n] * z + theta[n + 1] * z * z) / (1.0 - theta[0] * z - theta[1] * z * z)


def _loop(ctrl, n, *, dither_amp=0.0, bad=None, seed=3, freeze_at=None, snap=None, feedback=None):
    """Closed loop through S_THETA with d = 2 sin(W0 k + 1) at the output, x = sin(W0 k) (plus
    Σ f_i u(k−i) with ``feedback`` = [f_1..f_L]: a reference that hears the actuator)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    d = 2.0 * np.sin(W0 * k + 1.0)
    x = np.sin(W0 * k)
    dith = dither_amp * (2.0 * rng.random(n) - 1.0)
    noise = 0.01 * rng.standard_normal(n)
    u = np.zeros(n)
    y = np.zeros(n)
    yu_hist = np.zeros(2)           # past S-outputs (newest first)
    u_hist = np.zeros(2)            # past inputs
    fb = None if feedback is None else np.asarray(feedback, dtype=float)
    for i in range(n):
        yu = S_THETA[:2] @ yu_hist + S_THETA[2:] @ u_hist
        yu_hist = np.array([yu, yu_hist[0]])
        y[i] = yu + d[i] + noise[i]
        if fb is not None:
            past = u[max(0, i - fb.size):i][::-1]           # u(i−1), u(i−2), …
            x[i] += float(fb[:past.size] @ past)
        yk, xk = y[i], x[i]
        if bad is not None and i in bad:
            yk, xk = bad[i]
        if freeze_at is not None and i == freeze_at:
            ctrl.configure(freeze=True)
        if snap is not None and i in snap:
            snap[i] = (ctrl.weights.copy(), ctrl.theta.copy())
        u[i] = ctrl.step(yk, x=xk, u_prev=u[i - 1] if i else None, dither=dith[i])
        u_hist = np.array([u[i], u_hist[0]])
    return y, d, u, dith


def test_converges_on_a_tone_through_a_known_secondary_path():
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, secondary_model='given', model_n=2, model_m=2,
                            model_theta=list(S_THETA))
    y, d, _, _ = _loop(ctrl, 4000)
    att = attenuation_db(d, y, 0.25)
    print(f'given model: {att:.1f} dB')
    assert att > 30.0
    assert ctrl.diagnostics()['bad_samples'] == 0


def test_online_dither_model_identifies_the_secondary_path_and_cancels():
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2, adapt_after=500)
    y, d, _, dith = _loop(ctrl, 6000, dither_amp=0.2)
    truth = _s_response(S_THETA, W0)
    w, gain, phase = ctrl.model_at_tone()
    # measured: ω̂ = 0.15 exactly, gain 2.60 (truth 2.04), phase −22.4° (truth −17.6°): the
    # phase, what FxLMS needs, within 5°
    assert w == pytest.approx(W0, abs=1e-6)
    assert gain == pytest.approx(abs(truth), rel=0.35)
    assert phase == pytest.approx(math.degrees(np.angle(truth)), abs=8.0)
    # what is left is the dither's own response (the floor): measured 20.1 dB, floor 20.6 dB
    floor = arx_response(S_THETA, 2, 2, dith)
    att, att_floor = attenuation_db(d, y, 0.25), attenuation_db(d, floor, 0.25)
    print(f'online model: {att:.1f} dB (dither floor {att_floor:.1f} dB)')
    assert att > 18.0 and att > att_floor - 1.0


def test_isolator_with_the_tachometer_reference_in_simulate():
    """The isolator's config (fxlms section, online model from the dither U(±0.3)): measured
    39.8 dB, floor 40.6 dB (plant seed 1, 20,000 samples). At least 25 dB is the goal; the
    tolerance is the measured value less 3 dB, and within 3 dB of the floor."""
    res = simulate({'experiment': 'isolator', 'controller': 'fxlms', 'samples': 20000})
    att = res.metrics['attenuation_db']
    print(f'isolator fxlms: {att:.1f} dB, floor {res.metrics["floor_db"]:.1f} dB')
    assert att >= 36.8
    assert res.metrics['floor_db'] - att < 3.0
    assert res.diagnostics['bad_samples'] == 0 and res.diagnostics['fir_resets'] == 0


@pytest.mark.parametrize('y_bad, x_bad', [(math.nan, None), (None, math.inf), (1e300, None),
                                          (None, -1e300)])
def test_bad_sample_outputs_the_dither_and_touches_nothing(y_bad, x_bad):
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2)
    _loop(ctrl, 3000, dither_amp=0.2)
    w0, th0 = ctrl.weights.copy(), ctrl.theta.copy()
    P0 = ctrl.rls.P.copy()
    before = ctrl.diagnostics()['bad_samples']
    u = ctrl.step(0.1 if y_bad is None else y_bad, x=0.5 if x_bad is None else x_bad,
                  dither=0.125)
    assert u == 0.125 and ctrl.c == 0.0
    np.testing.assert_array_equal(ctrl.weights, w0)
    np.testing.assert_array_equal(ctrl.theta, th0)
    np.testing.assert_array_equal(ctrl.rls.P, P0)
    assert ctrl.diagnostics()['bad_samples'] == before + 1
    u1 = ctrl.step(0.1, x=0.5, dither=0.0)            # recovers on the next good sample
    assert math.isfinite(u1) and not np.array_equal(ctrl.weights, w0)


def test_bad_samples_in_a_run_are_counted_and_the_loop_recovers():
    ref = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2, adapt_after=500)
    y_ref, d, _, _ = _loop(ref, 6000, dither_amp=0.2)
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2, adapt_after=500)
    bad = {3001: (math.nan, 0.0), 4001: (0.0, math.nan), 5001: (1e300, 0.0)}
    y, _, _, _ = _loop(ctrl, 6000, dither_amp=0.2, bad=bad)
    assert ctrl.diagnostics()['bad_samples'] == 3
    assert np.isfinite(y).all()
    assert attenuation_db(d, y, 0.1) == pytest.approx(attenuation_db(d, y_ref, 0.1), abs=1.0)


def test_freeze_holds_weights_and_model_and_off_resumes():
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2)
    snap = {2999: None, 3999: None}
    y, d, u, _ = _loop(ctrl, 4000, dither_amp=0.2, freeze_at=2000, snap=snap)
    (w1, th1), (w2, th2) = snap[2999], snap[3999]
    np.testing.assert_array_equal(w1, w2)
    np.testing.assert_array_equal(th1, th2)
    np.testing.assert_array_equal(ctrl.weights, w2)
    assert np.abs(u[3000:] - 0.0).max() > 0.1             # still acting
    ctrl.configure(freeze=False)
    ctrl.step(0.5, x=0.3, dither=0.1)
    assert not np.array_equal(ctrl.weights, w2)


def test_external_theta_is_the_secondary_path_and_ignored_when_frozen():
    a = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2)
    for k in range(100):
        a.step(math.sin(0.3 * k), x=math.sin(W0 * k), dither=0.0, theta=S_THETA)
    np.testing.assert_array_equal(a.theta_model, S_THETA)
    assert not a.theta.any()                        # the own estimate was not updated
    with pytest.raises(ValueError, match='shape'):
        a.step(0.0, x=0.0, theta=[1.0])


def test_schema_and_cross_checks():
    for name in ('fir_length', 'mu', 'normalized', 'model_n', 'model_m', 'u_min', 'u_max',
                 'y_limit', 'freeze', 'secondary_model', 'model_theta'):
        assert name in FEEDFORWARD_SCHEMA
        assert FEEDFORWARD_SCHEMA[name].doc
    with pytest.raises(ValueError, match='mu'):
        FeedforwardFxLMS(mu=2.0)
    FeedforwardFxLMS(mu=2.0, normalized=False)
    with pytest.raises(ValueError, match='model_theta'):
        FeedforwardFxLMS(model_n=2, model_m=2, model_theta=[1.0, 2.0])
    with pytest.raises(ValueError, match='u_min'):
        FeedforwardFxLMS(u_min=1.0, u_max=1.0)
    with pytest.raises(ValueError, match='secondary_model'):
        FeedforwardFxLMS(secondary_model='guess')
    ctrl = FeedforwardFxLMS()
    with pytest.raises(ValueError, match='mu'):
        ctrl.configure(mu=5.0)
    assert ctrl.settings['mu'] == 0.01
    ctrl.configure(model_n=3)
    assert ctrl.n == 3 and ctrl.theta.shape == (7,)


# ---- the plants' reference -------------------------------------------------------------------
@pytest.mark.parametrize('name', list(EXPERIMENTS))
def test_reference_is_a_tachometer_at_the_disturbance_frequency(name):
    extra = {'reference_sensor': 'tachometer'} if name == 'duct' else {}    # duct: a microphone
    p = make_plant(name, reference_noise_std=0.0, reference_phase=0.3, **extra)
    f = p.params['disturbance_frequency_hz']
    xs = [p.x]
    for _ in range(999):
        p.step(0.0)
        xs.append(p.x)
    k = np.arange(1000)
    np.testing.assert_allclose(xs, np.sin(2 * math.pi * f * k * p.dt + 0.3), atol=1e-9)


def test_reference_noise_has_its_own_stream_and_y_is_unchanged():
    def run(**kw):
        p = make_plant('isolator', seed=5, **kw)
        y, x = [p.reset()], [p.x]
        for k in range(3000):
            y.append(p.step(math.sin(0.1 * k)))
            x.append(p.x)
        return np.array(y), np.array(x)

    y0, x0 = run(reference_noise_std=0.0)
    y1, x1 = run(reference_noise_std=0.5)
    y2, _ = run()
    assert np.array_equal(y0, y1) and np.array_equal(y0, y2)     # bit-identical
    assert np.std(x1 - x0) == pytest.approx(0.5, rel=0.05)
    _, x3 = run(reference_noise_std=0.5)
    assert np.array_equal(x1, x3)                                 # seeded


def test_reference_parameters_are_declared_and_checked():
    from anc_plants import plant_schema

    for name in PLANTS:
        schema = plant_schema(name)
        assert schema['reference_noise_std'].default == 0.01
        assert schema['reference_phase'].unit == 'rad'
    with pytest.raises(ValueError, match='reference_noise_std'):
        make_plant('isolator', reference_noise_std=-1.0)


def test_simulate_exposes_the_reference():
    res = simulate({'experiment': 'isolator', 'controller': 'none', 'samples': 200},
                   with_reference=False)
    assert res.x.shape == (200,) and np.abs(res.x).max() <= 1.2


# ---- feedback neutralisation -----------------------------------------------------------------
#: the actuator → reference path of the loops below: x = sin(W0 k) + Σ f_i u(k−i)
F_PATH = [0.0, 0.3, -0.2, 0.1]


def test_given_feedback_model_removes_the_feedback_from_the_reference():
    """With F̂ = F the controller sees x − F[u] = the primary reference: its actuation equals,
    to rounding, that of the same controller on a reference without feedback."""
    kw = dict(fir_length=4, mu=0.05, secondary_model='given', model_n=2, model_m=2,
              model_theta=list(S_THETA))
    clean = FeedforwardFxLMS(**kw)
    _, _, u0, _ = _loop(clean, 3000)
    neut = FeedforwardFxLMS(**kw, feedback_model='given', feedback_taps=4, feedback_theta=F_PATH)
    y1, d, u1, _ = _loop(neut, 3000, feedback=F_PATH)
    np.testing.assert_allclose(u1, u0, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(neut.feedback_path, F_PATH)
    assert attenuation_db(d, y1, 0.25) > 30.0


def test_online_feedback_model_identifies_the_path_with_the_dither():
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2, adapt_after=500,
                            feedback_model='online', feedback_taps=4)
    y, d, _, _ = _loop(ctrl, 6000, dither_amp=0.2, feedback=F_PATH)
    # measured: F̂ within 0.004 of F on every tap; 20.2 dB (20.1 dB on a reference without feedback)
    np.testing.assert_allclose(ctrl.feedback_path, F_PATH, rtol=0, atol=0.02)
    assert attenuation_db(d, y, 0.25) > 18.0
    assert ctrl.diagnostics()['feedback_resets'] == 0


def test_bad_sample_leaves_the_feedback_model_untouched():
    ctrl = FeedforwardFxLMS(fir_length=4, mu=0.05, model_n=2, model_m=2,
                            feedback_model='online', feedback_taps=4)
    _loop(ctrl, 3000, dither_amp=0.2, feedback=F_PATH)
    f0, P0 = ctrl.feedback_path, ctrl._fb.rls.P.copy()
    for y, x in ((math.nan, 0.5), (0.1, math.inf), (0.1, 1e300)):
        assert ctrl.step(y, x=x, u_prev=0.2, dither=0.125) == 0.125
        np.testing.assert_array_equal(ctrl.feedback_path, f0)
        np.testing.assert_array_equal(ctrl._fb.rls.P, P0)
    ctrl.step(0.1, x=0.5, u_prev=0.2, dither=0.0)
    assert not np.array_equal(ctrl.feedback_path, f0)          # a good sample adapts again


def test_feedback_settings_are_checked_and_a_change_rebuilds_the_model():
    with pytest.raises(ValueError, match='feedback_theta'):
        FeedforwardFxLMS(feedback_model='given', feedback_taps=3, feedback_theta=[1.0])
    with pytest.raises(ValueError, match='feedback_model'):
        FeedforwardFxLMS(feedback_model='guess')
    with pytest.raises(ValueError, match='feedback_taps'):
        FeedforwardFxLMS(feedback_taps=0)
    ctrl = FeedforwardFxLMS(feedback_model='given', feedback_taps=2, feedback_theta=[0.5, 0.1])
    with pytest.raises(ValueError, match='feedback_theta'):
        ctrl.configure(feedback_taps=3)                          # the given F̂ has 2 taps
    assert ctrl.settings['feedback_taps'] == 2
    ctrl.configure(feedback_taps=3, feedback_theta=[0.1, 0.2, 0.3])
    np.testing.assert_array_equal(ctrl.feedback_path, [0.1, 0.2, 0.3])
    ctrl.configure(feedback_model='none', feedback_theta=[])
    assert not ctrl.feedback_path.any()


def test_fit_fir_and_fit_arx_recover_known_paths():
    from anc_control.armax import arx_response
    from anc_control.feedforward import fit_arx, fit_fir

    rng = np.random.default_rng(5)
    u = rng.standard_normal(2000)
    x = np.convolve(u, [0.0, *F_PATH[1:]])[:u.size]           # x(k) = Σ_{i≥1} f_i u(k−i)
    np.testing.assert_allclose(fit_fir(u, x, 5), [*F_PATH[1:], 0.0, 0.0], atol=1e-12)
    y = arx_response(S_THETA, 2, 2, u)
    np.testing.assert_allclose(fit_arx(u, y, 2, 2), S_THETA, atol=1e-10)
    with pytest.raises(ValueError, match='length'):
        fit_fir(u[:8], x[:8], 5)
