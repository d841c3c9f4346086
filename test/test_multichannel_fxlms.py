"""The multichannel feedforward FxLMS with online path models, on plants built here by hand."""
from __future__ import annotations

import numpy as np
import pytest

from anc_compose.simulate import make_controller
from anc_control.feedforward import FeedforwardFxLMS
from anc_control.multichannel import MultichannelFxLMS
from anc_control.tone import WARMUP


def _plant_2x2(seed: int):
    """Cross-coupled 2 × 2 paths with dead time (direct paths from lag 2, cross paths from lag 3,
    0.6 of the direct gain), decaying random shapes; primary paths of one and two samples of
    delay with a random tail. S[m, k, i] is the response at lag i (S[..., 0] = 0)."""
    rng = np.random.default_rng(seed)
    L = 12
    S = np.zeros((2, 2, L))
    for m in range(2):
        for k in range(2):
            dead = 2 if m == k else 3
            gain = 1.0 if m == k else 0.6
            S[m, k, dead:] = gain * rng.standard_normal(L - dead) * np.exp(
                -0.4 * np.arange(L - dead))
    P = 0.3 * rng.standard_normal((2, 8)) * np.exp(-0.3 * np.arange(8))
    P[0, 1] += 1.0
    P[1, 2] += 1.0
    return S, P


def _run_2x2(seed: int, N: int, controller):
    """The loop sample by sample: y(k) = Σ S[u](k) + P[w](k) + noise, u(k) = step(y(k), x(k)).
    Returns the disturbance d and the measured y, (N, 2) each."""
    S, P = _plant_2x2(seed)
    f = 0.05 + 0.02 * (seed % 3)                       # cycles per sample
    rng = np.random.default_rng((seed, 1))
    uh = np.zeros((S.shape[2] - 1, 2))                 # u(k−1), u(k−2), …
    wh = np.zeros(P.shape[1])
    Y = np.zeros((N, 2))
    D = np.zeros((N, 2))
    for k in range(N):
        wh = np.roll(wh, 1)
        wh[0] = np.sin(2 * np.pi * f * k)
        d = P @ wh
        y = np.einsum('mkl,lk->m', S[:, :, 1:], uh) + d + 1e-3 * rng.standard_normal(2)
        x = np.sin(2 * np.pi * f * k + 0.7)            # the tachometer: the tone's reference
        u = controller.step(y, x=x)
        assert u.shape == (2,)
        uh = np.roll(uh, 1, axis=0)
        uh[0] = u
        Y[k], D[k] = y, d
    return D, Y


SETTINGS = {'sensors': 2, 'actuators': 2, 'secondary_model': 'online', 'model_taps': 16,
            'dither_amplitude': 0.01, 'adapt_after': 2000, 'mu': 0.05}


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_attenuates_20_db_at_both_sensors_of_a_2x2_plant(seed):
    """The defaults (dithers 0.03, W held for 2000 samples). Measured (10000 samples, the last
    4000): 37.8/39.1, 32.3/31.7, 29.7/25.8 dB."""
    ctl = make_controller('fxlms', {'sensors': 2, 'actuators': 2, 'secondary_model': 'online',
                                    'seed': seed})
    assert isinstance(ctl, MultichannelFxLMS)
    D, Y = _run_2x2(seed, 10000, ctl)
    tail = slice(6000, None)
    att = 10 * np.log10(np.mean(D[tail] ** 2, axis=0) / np.mean(Y[tail] ** 2, axis=0))
    assert np.all(att >= 20.0), att
    assert ctl.diagnostics()['fir_resets'] == 0


@pytest.mark.parametrize('seed', [0, pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(2, marks=pytest.mark.slow)])
def test_smaller_dithers_and_shorter_models_find_the_paths(seed):
    """Dithers 0.01, 16-tap models. Measured (10000 samples, the last 4000): 47.2/48.6,
    41.7/41.2, 39.2/35.4 dB."""
    ctl = make_controller('fxlms', {**SETTINGS, 'seed': seed})
    D, Y = _run_2x2(seed, 10000, ctl)
    tail = slice(6000, None)
    att = 10 * np.log10(np.mean(D[tail] ** 2, axis=0) / np.mean(Y[tail] ** 2, axis=0))
    assert np.all(att >= 20.0), att
    S, _ = _plant_2x2(seed)
    err = np.linalg.norm(ctl.secondary_paths[:, :, :11] - S[:, :, 1:]) / np.linalg.norm(S)
    assert err < 0.1, err                # the online models found the paths
    assert ctl.diagnostics()['fir_resets'] == 0


def test_without_control_the_models_still_converge_and_nothing_is_cancelled():
    ctl = make_controller('fxlms', {**SETTINGS, 'adapt_after': 10**9, 'seed': 3})
    D, Y = _run_2x2(0, 5000, ctl)
    att = 10 * np.log10(np.mean(D[-2000:] ** 2, axis=0) / np.mean(Y[-2000:] ** 2, axis=0))
    assert np.all(np.abs(att) < 0.5), att
    S, _ = _plant_2x2(0)
    err = np.linalg.norm(ctl.secondary_paths[:, :, :11] - S[:, :, 1:]) / np.linalg.norm(S)
    assert err < 0.1, err


def test_one_sensor_one_actuator_is_the_single_channel_fxlms():
    assert type(make_controller('fxlms', {'sensors': 1, 'actuators': 1})) is FeedforwardFxLMS
    assert type(make_controller('fxlms', {})) is FeedforwardFxLMS


def test_dithers_are_independent_per_actuator_and_reproducible():
    a = MultichannelFxLMS(sensors=1, actuators=3, seed=5, dither_amplitude=1.0)
    b = MultichannelFxLMS(sensors=1, actuators=3, seed=5, dither_amplitude=1.0)
    da = np.array([a.step([0.0], x=0.0) for _ in range(3000)])
    db = np.array([b.step([0.0], x=0.0) for _ in range(3000)])
    np.testing.assert_array_equal(da, db)
    corr = np.corrcoef(da.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.06)
    assert np.all(np.abs(da) <= 1.0) and np.all(da.std(axis=0) > 0.5)


def test_bad_samples_and_bad_settings():
    ctl = MultichannelFxLMS(sensors=2, actuators=2, seed=1, dither_amplitude=0.1)
    u = ctl.step([np.nan, 0.0], x=0.5)
    np.testing.assert_array_equal(u, ctl.dither)
    assert ctl.diagnostics()['bad_samples'] == 1
    with pytest.raises(ValueError, match='y must have 2 values'):
        ctl.step([0.0], x=0.0)
    with pytest.raises(ValueError, match='mu'):
        make_controller('fxlms', {'sensors': 2, 'actuators': 2, 'mu': 3.0})
    with pytest.raises(ValueError, match='model_paths'):
        make_controller('fxlms', {'sensors': 2, 'actuators': 2, 'secondary_model': 'given'})
    with pytest.raises(ValueError, match='unknown'):
        make_controller('fxlms', {'sensors': 2, 'actuators': 2, 'no_such': 1})


class _Internal:
    """The loop's controller call for the feedback form: no reference, u_prev = u(k−1)."""

    def __init__(self, ctl):
        self.ctl, self.u = ctl, np.zeros(2)

    def step(self, y, x):
        self.u = self.ctl.step(y, u_prev=self.u)
        return self.u


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_feedback_imc_form_on_the_2x2_plant(seed):
    """``reference: internal``: x = d̂ = y − Ŝ[u] (no tachometer), the models held back to a slow
    step once W adapts. Measured (10000 samples, the last 4000): 34.0/37.3, 41.6/41.1,
    36.1/35.4 dB."""
    ctl = make_controller('fxlms', {**SETTINGS, 'seed': seed, 'reference': 'internal',
                                    'references': 2, 'adapt_after': 4000, 'mu': 0.03,
                                    'model_mu_after': 0.005})
    D, Y = _run_2x2(seed, 10000, _Internal(ctl))
    att = 10 * np.log10(np.mean(D[6000:] ** 2, axis=0) / np.mean(Y[6000:] ** 2, axis=0))
    assert np.all(att >= 20.0), att
    assert ctl.diagnostics()['bad_samples'] == 0
    with pytest.raises(ValueError, match='references must equal sensors'):
        make_controller('fxlms', {'sensors': 2, 'actuators': 2, 'reference': 'internal'})


def test_reference_canceller_instead_of_the_notch_identifies_the_paths():
    """``model_notch: false`` with Bao's filter on the reference (W held): the models converge
    with the tone in y, as with the notch."""
    ctl = make_controller('fxlms', {**SETTINGS, 'adapt_after': 10**9, 'seed': 3,
                                    'model_notch': False, 'canceller_taps': 2,
                                    'canceller_mu': 0.2})
    _run_2x2(0, 6000, ctl)
    S, _ = _plant_2x2(0)
    err = np.linalg.norm(ctl.secondary_paths[:, :, :11] - S[:, :, 1:]) / np.linalg.norm(S)
    bare = make_controller('fxlms', {**SETTINGS, 'adapt_after': 10**9, 'seed': 3,
                                     'model_notch': False})
    _run_2x2(0, 6000, bare)
    err_bare = np.linalg.norm(bare.secondary_paths[:, :, :11] - S[:, :, 1:]) / np.linalg.norm(S)
    assert err < 0.1 and err_bare > 3 * err, (err, err_bare)


def test_given_models_and_configure():
    S, _ = _plant_2x2(1)
    paths = np.zeros((2, 2, 16))
    paths[:, :, :11] = S[:, :, 1:]
    ctl = make_controller('fxlms', {**SETTINGS, 'secondary_model': 'given', 'adapt_after': 0,
                                    'model_paths': paths.ravel().tolist(), 'seed': 1})
    D, Y = _run_2x2(1, 4000, ctl)
    att = 10 * np.log10(np.mean(D[-1000:] ** 2, axis=0) / np.mean(Y[-1000:] ** 2, axis=0))
    assert np.all(att >= 20.0), att
    np.testing.assert_array_equal(ctl.secondary_paths, paths)     # given: not adapted
    w = ctl.weights.copy()
    ctl.configure(mu=0.01, freeze=True)
    ctl.step([0.1, 0.2], x=0.5)
    np.testing.assert_array_equal(ctl.weights, w)                 # frozen: W held
    with pytest.raises(ValueError, match='mu'):
        ctl.configure(mu=5.0)
    assert ctl.settings['mu'] == 0.01                               # nothing changed
    ctl.configure(fir_length=8)                                   # a structural change resets
    assert ctl.weights.shape == (2, 1, 8) and not ctl.weights.any()


def test_prepared_changes_apply_once_and_go_stale():
    from anc_control.schema import StaleChange

    ctl = MultichannelFxLMS(sensors=2, actuators=2)
    a = ctl.prepare(mu=0.02)
    b = ctl.prepare(mu=0.03)
    assert not a.rebuilds and ctl.prepare(model_taps=8).rebuilds
    ctl.apply_prepared(a)
    assert ctl.settings['mu'] == 0.02
    with pytest.raises(StaleChange):
        ctl.apply_prepared(b)
    assert ctl.settings['mu'] == 0.02


def test_the_supervisor_stops_a_loop_on_wrong_models_from_amplifying():
    """Given path models of the wrong sign (every path −S): unsupervised the FxLMS makes both
    sensors louder than uncontrolled; supervised (the running rms over the sensors against the
    level measured with W held) it trips, restarts once with W = 0, trips again and gives up
    (``supervisor_max_restarts: 1``): u back to the dithers, y the uncontrolled y."""
    S, _ = _plant_2x2(0)
    model = np.zeros((2, 2, 16))
    model[:, :, :S.shape[2] - 1] = -S[:, :, 1:]
    base = {'sensors': 2, 'actuators': 2, 'secondary_model': 'given', 'model_taps': 16,
            'model_paths': model.ravel().tolist(), 'adapt_after': 1000, 'mu': 0.05,
            'dither_amplitude': 0.01, 'u_min': -50.0, 'u_max': 50.0, 'seed': 0}
    tail = slice(8000, None)

    def level_db(settings):
        ctl = make_controller('fxlms', settings)
        D, Y = _run_2x2(0, 12000, ctl)
        att = 10 * np.log10(np.mean(D[tail] ** 2, axis=0) / np.mean(Y[tail] ** 2, axis=0))
        return att, ctl.diagnostics()

    att, _ = level_db(base)
    assert np.all(att < -3.0), att                      # amplifies at both sensors
    att, diag = level_db({**base, 'supervisor': True, 'supervisor_max_restarts': 1})
    assert diag['supervisor_trips'] == 2 and diag['supervisor_restarts'] == 1, diag
    assert diag['supervisor_state'] == 3, diag          # given up: u held at the dithers
    assert np.all(att > -0.5), att


def _at(paths: np.ndarray, w: float, first_lag: int) -> np.ndarray:
    """The responses Σ_i s_i e^{−jω(i + first_lag)} of FIR paths (…, L) at ω (rad/sample)."""
    lags = np.arange(first_lag, first_lag + paths.shape[-1])
    return paths @ np.exp(-1j * w * lags)


@pytest.mark.parametrize('seed', [0, 1])
def test_the_tone_probe_measures_the_paths_at_the_tone_and_corrects_the_models_there(seed):
    """W held (adapt_after 2000): the probe's blocks measure S(ω₀) within 5 %; when W starts
    the models' response at ω₀ is exactly that measurement, and their taps moved by the least
    that does it (a sinusoid at ω₀: at a frequency far from ω₀ the response is unchanged)."""
    S, _ = _plant_2x2(seed)
    w0 = 2 * np.pi * (0.05 + 0.02 * (seed % 3))
    ctl = make_controller('fxlms', {**SETTINGS, 'seed': seed, 'tone_probe': 0.02,
                                    'tone_probe_block': 64, 'model_mu_after': 0.0})
    _run_2x2(seed, 2000, ctl)
    assert ctl.diagnostics()['tone_corrections'] == 0 and ctl.tone_paths is None
    before = ctl.secondary_paths
    ctl.step(np.zeros(2), x=0.0)                        # the sample W starts at
    assert ctl.diagnostics()['tone_corrections'] == 1
    true = _at(S, w0, 0)
    assert np.linalg.norm(ctl.tone_paths - true) < 0.05 * np.linalg.norm(true)
    after = ctl.secondary_paths
    np.testing.assert_allclose(_at(after, w0, 1), ctl.tone_paths, atol=1e-12)
    change = after - before
    np.testing.assert_allclose(_at(change, w0 + 1.0, 1), 0.0, atol=0.3 * np.abs(
        ctl.tone_paths - _at(before, w0, 1)).max())


def test_the_tone_probe_turns_wrong_models_round_and_measures_again_after_a_restart():
    """Path models of the wrong sign with a held W: the probe measures the paths and turns the
    models' response at the tone round before W adapts, so the loop attenuates where without
    the probe it made both sensors louder (the supervisor test above)."""
    S, _ = _plant_2x2(0)
    model = np.zeros((2, 2, 16))
    model[:, :, :S.shape[2] - 1] = -S[:, :, 1:]
    base = {'sensors': 2, 'actuators': 2, 'secondary_model': 'online', 'model_taps': 16,
            'model_paths': model.ravel().tolist(), 'model_mu': 1e-6, 'model_mu_after': 1e-6,
            'adapt_after': 1500, 'mu': 0.05, 'dither_amplitude': 0.01, 'u_min': -50.0,
            'u_max': 50.0, 'seed': 0, 'tone_probe': 0.02, 'tone_probe_block': 64}
    tail = slice(8000, None)
    ctl = make_controller('fxlms', base)
    D, Y = _run_2x2(0, 12000, ctl)
    att = 10 * np.log10(np.mean(D[tail] ** 2, axis=0) / np.mean(Y[tail] ** 2, axis=0))
    assert np.all(att > 20.0), att
    assert ctl.diagnostics()['tone_corrections'] == 1
    # a restart (the supervisor's, after its fade) opens a new phase: measured again
    ctl._restart()
    _run_2x2(0, 1502, ctl)
    assert ctl.diagnostics()['tone_corrections'] == 2


def test_the_tone_probe_refuses_what_it_cannot_do():
    base = {'sensors': 2, 'actuators': 2, 'model_taps': 16, 'tone_probe': 0.02,
            'tone_probe_block': 64, 'adapt_after': 2000}
    make_controller('fxlms', base)
    with pytest.raises(ValueError, match='external'):
        make_controller('fxlms', {**base, 'reference': 'internal', 'references': 2})
    with pytest.raises(ValueError, match='tone_probe_block must exceed model_taps'):
        make_controller('fxlms', {**base, 'tone_probe_block': 32})
    with pytest.raises(ValueError, match='adapt_after must be >= 456'):
        make_controller('fxlms', {**base, 'adapt_after': 400})
    off = make_controller('fxlms', {**base, 'tone_probe': 0.0, 'seed': 4})
    on = make_controller('fxlms', {**base, 'seed': 4})
    for k in range(WARMUP + 64):              # the probe starts after the tone fit's warm-up
        x = np.sin(0.3 * k)
        du = on.step([0.1, 0.2], x=x) - off.step([0.1, 0.2], x=x)
        if k < WARMUP - 1:
            np.testing.assert_array_equal(du, 0.0)
        else:                                 # ±0.02 × the unit carrier at the tone, 4 signs
            assert 0.0 < np.abs(du).max() <= 0.02 + 1e-9
    assert on.diagnostics()['tone_corrections'] == 0


def test_a_bad_sample_costs_the_tone_probe_its_block_not_its_measurement():
    """A NaN in y in the middle of a probe block: that block is left out (no probe sent at the
    bad sample, the paths' response to its gap in the next samples), the rest still give S(ω₀)
    within 5 %."""
    S, _ = _plant_2x2(0)
    w0 = 2 * np.pi * 0.05
    ctl = make_controller('fxlms', {**SETTINGS, 'seed': 0, 'tone_probe': 0.02,
                                    'tone_probe_block': 64})

    class _Glitch:
        k = 0

        def step(self, y, x):
            self.k += 1
            return ctl.step([np.nan, y[1]] if self.k == 700 else y, x=x)

    _run_2x2(0, 2002, _Glitch())
    diag = ctl.diagnostics()
    assert diag['bad_samples'] == 1 and diag['tone_corrections'] == 1
    true = _at(S, w0, 0)
    assert np.linalg.norm(ctl.tone_paths - true) < 0.05 * np.linalg.norm(true)
