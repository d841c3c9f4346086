"""The FxLMS's tone tracker (``tone_track``, :mod:`anc_control.tone_track`): S(ω₀) of a known FIR
path from block phasors, the least-norm corrections, recovery after the path's sign flips on a
small FIR plant built here, the refusals, and off = the controller bit for bit."""
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from anc_compose.experiment import load_experiment
from anc_compose.registry import CONTROLLERS
from anc_control.armax import arx_frequency_response
from anc_control.feedforward import FeedforwardFxLMS
from anc_control.tone_track import _MIN_BLOCKS, ToneTracker, correct_arx_at, rotate_fir_at

W0 = 2 * math.pi * 0.05          # the tone, rad/sample (20 samples a period)
#: a FIR path u(k−1−i) → y(k): a 2-sample dead time, then a decaying resonance near the tone
PATH = np.concatenate([np.zeros(2), np.exp(-np.arange(24) / 6.0) * np.sin(1.2 * W0 * np.arange(24))])
PATH *= 0.4 / abs(np.sum(PATH * np.exp(-1j * W0 * np.arange(1, PATH.size + 1))))


def _at(path, w):
    """The path's response in the ARX convention (path[i] on u(k−1−i))."""
    return complex(np.sum(path * np.exp(-1j * w * np.arange(1, path.size + 1))))


def _loop(ctrl, n, *, flip_at=None, seed=0, noise=0.002, w=W0, am=0.0):
    """y = PATH[u] + d + noise, d = 0.5 a(k) sin(w k + 1), x = a(k) sin(w k), a(k) = 1 + am
    sin(2π k / 97) (amplitude modulation); the path's sign flips at ``flip_at`` (the controller
    is told the u it sent). Returns y, d."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    a = 1.0 + am * np.sin(2 * math.pi * k / 97.0)
    d = 0.5 * a * np.sin(w * k + 1.0)
    x = a * np.sin(w * k)
    u_hist = np.zeros(PATH.size)        # u(k−1), u(k−2), …
    y = np.zeros(n)
    u = 0.0
    for i in range(n):
        sign = -1.0 if flip_at is not None and i >= flip_at else 1.0
        y[i] = sign * float(PATH @ u_hist) + d[i] + noise * rng.standard_normal()
        u = ctrl.step(y[i], x=x[i], u_prev=u if i else None)
        u_hist = np.roll(u_hist, 1)
        u_hist[0] = u
    return y, d


def _db(d, y, lo, hi):
    return 10 * math.log10(np.mean(d[lo:hi] ** 2) / np.mean(y[lo:hi] ** 2))


GIVEN = {'secondary_model': 'given', 'model_n': 1, 'model_m': PATH.size,
         'model_theta': [0.0, *PATH], 'fir_length': 8, 'mu': 0.01, 'dither_amplitude': 0.0,
         'seed': 1}


def test_the_tracker_measures_a_known_fir_path_at_the_tone_open_loop():
    """A fixed tone in u plus the probe, a disturbance tone and noise at y: S(ω₀) within 2 %
    (gain) and 1° after 40 blocks, with the disturbance's phasor as the intercept."""
    rng = np.random.default_rng(3)
    tr = ToneTracker(0.05, 128, 0.95)
    n = 128 * 40
    k = np.arange(n)
    x = np.sin(W0 * k)
    d = 0.5 * np.sin(W0 * k + 1.0)
    u_hist = np.zeros(PATH.size)
    u = 0.0
    for i in range(n):
        y = float(PATH @ u_hist) + d[i] + 0.01 * rng.standard_normal()
        probe, _ = tr.observe(y, x[i], u, W0, True)
        u = 0.8 * math.cos(W0 * i + 0.3) + probe + 0.02 * rng.standard_normal()
        u_hist = np.roll(u_hist, 1)
        u_hist[0] = u
    truth = _at(PATH, W0)
    assert tr.blocks >= 38 and tr.ready
    assert abs(tr.S) == pytest.approx(abs(truth), rel=0.02)
    assert math.degrees(abs(np.angle(tr.S / truth))) < 1.0
    # d = 0.5 sin(W0 k + 1) = Re(0.5 e^{j(W0 k + 1 − π/2)}) against x = sin(W0 k) = Re(e^{j(W0 k − π/2)})
    assert abs(tr.D - 0.5 * np.exp(1j)) < 0.03


def _phasor_run(tr, levels, S, H, told=True):
    """Block phasors straight into :meth:`ToneTracker.update`: U = W·E plus a sign-alternating
    probe, Y = S·U + H·E (the disturbance's phasor moves with the reference's level E). Returns
    the largest relative error of the estimate while it was ready."""
    worst = 0.0
    for b, e in enumerate(levels):
        U = (0.5 + 0.2j) * e + 0.05 * (-1) ** b
        tr.update(U, S * U + H * e, e if told else 1.0)
        if tr.ready:
            worst = max(worst, abs(tr.S - S) / abs(S))
    return worst


def test_a_pair_of_blocks_whose_reference_level_moved_is_left_out():
    """Narrowband noise: the reference's level, and the disturbance's phasor with it, moves from
    block to block (here in every other stretch of 6 blocks). The pairs across a > 5 % step are
    left out and the estimate stays S whenever it is ready; told nothing of the level, the
    same blocks turn the estimate away from S (consecutive outliers read as a new path)."""
    rng = np.random.default_rng(4)
    S, H = 0.4 * np.exp(-1j * 1.0), 0.8 * np.exp(0.7j)
    levels = [1.0 if (b // 6) % 2 == 0 else 1.1 + 0.1 * (b % 2) + 0.02 * rng.uniform()
              for b in range(60)]          # in the moving stretches every step is > 5 %
    steps = sum(1 for a, b in zip(levels[:-1], levels[1:], strict=True) if abs(b / a - 1.0) > 0.05)
    tr = ToneTracker(0.05, 128, 0.9)
    assert _phasor_run(tr, levels, S, H) < 0.01
    assert tr.level_steps == steps > 10 and tr.ready
    blind = ToneTracker(0.05, 128, 0.9)
    assert _phasor_run(blind, levels, S, H, told=False) > 0.1
    assert blind.level_steps == 0 and blind.changes > 0


def test_the_estimate_is_not_ready_before_its_minimum_of_blocks():
    """Noiseless phasors: within 1 % already, but not ready before ``_MIN_BLOCKS`` differences."""
    S = 0.3 - 0.2j
    tr = ToneTracker(0.05, 128, 0.9)
    _phasor_run(tr, [1.0] * _MIN_BLOCKS, S, 0.5)        # _MIN_BLOCKS − 1 differences
    assert tr.blocks == _MIN_BLOCKS - 1 and not tr.ready
    assert abs(tr.S - S) < 1e-2 * abs(S)
    _phasor_run(tr, [1.0] * 2, S, 0.5)
    assert tr.ready


def test_when_the_tone_moves_unmeasured_the_correction_is_dropped_then_measured_again():
    """A tracked model of the wrong sign, W held. A tone 5 % higher whose level wanders (every
    block left out: the tracker cannot measure there): the correction made at the first tone is
    dropped (counted) and the copy is the given model at the new tone, not the old tone's S.
    A steady tone there again: the copy's response is the path's (3 %, 2°)."""
    given = -PATH
    ctrl = FeedforwardFxLMS(**{**GIVEN, 'model_theta': [0.0, *given], 'adapt_after': 10 ** 6,
                               'tone_track': True, 'tone_track_probe': 0.05})
    _loop(ctrl, 128 * 30)
    first = ctrl.diagnostics()
    assert first['tone_track_uses'] > 0 and first['tone_track_dropped'] == 0
    w1 = 1.05 * W0
    _loop(ctrl, 128 * 30, w=w1, seed=1, am=0.9)
    blind = ctrl.diagnostics()
    assert blind['tone_track_dropped'] == 1
    assert blind['tone_track_blocks'] == first['tone_track_blocks']
    model = _at(given, blind['tone_rad'])
    assert blind['model_gain_at_tone'] == pytest.approx(abs(model), rel=1e-9)
    assert blind['model_phase_deg_at_tone'] == pytest.approx(math.degrees(np.angle(model)),
                                                            abs=1e-6)
    _loop(ctrl, 128 * 30, w=w1, seed=2)
    diag = ctrl.diagnostics()
    assert diag['tone_rad'] == pytest.approx(w1, rel=1e-3)
    truth = _at(PATH, diag['tone_rad'])
    assert diag['model_gain_at_tone'] == pytest.approx(abs(truth), rel=0.03)
    assert abs(diag['model_phase_deg_at_tone'] - math.degrees(np.angle(truth))) < 2.0


def test_the_corrections_are_exact_at_the_tone_and_least_norm():
    rng = np.random.default_rng(0)
    theta = np.array([0.5, -0.2, 0.3, 0.1, -0.05, 0.02])     # n = 2, m = 4
    before = theta.copy()
    target = 0.7 * np.exp(-2.0j)
    assert correct_arx_at(theta, 2, 4, W0, target)
    assert arx_frequency_response(theta, 2, 4, W0) == pytest.approx(target, abs=1e-12)
    np.testing.assert_array_equal(theta[:2], before[:2])     # the poles stay
    db = theta[2:] - before[2:]                              # a sinusoid at ω₀ in the lags
    lags = np.arange(1, 5)
    basis = np.stack([np.cos(W0 * lags), np.sin(W0 * lags)]).T
    np.testing.assert_allclose(basis @ np.linalg.lstsq(basis, db, rcond=None)[0], db, atol=1e-12)
    g = rng.standard_normal(8)
    G = complex(np.sum(g * np.exp(-1j * W0 * np.arange(8))))
    rotate_fir_at(g, W0, -1.0)
    assert complex(np.sum(g * np.exp(-1j * W0 * np.arange(8)))) == pytest.approx(-G, abs=1e-12)


def test_in_the_controller_with_w_held_the_estimate_is_the_path_and_the_model_takes_it():
    """W held (adapt_after beyond the run) on a given model of the wrong sign: the tracker's
    S(ω₀) is within 3 % of the path, and the model copy's response at the tone is it."""
    ctrl = FeedforwardFxLMS(**{**GIVEN, 'model_theta': [0.0, *(-PATH)], 'adapt_after': 10 ** 6,
                               'tone_track': True, 'tone_track_probe': 0.05})
    _loop(ctrl, 128 * 30)
    diag = ctrl.diagnostics()
    truth = _at(PATH, W0)
    assert diag['tone_track_ready'] == 1 and diag['tone_track_uses'] > 0
    assert diag['tone_track_gain'] == pytest.approx(abs(truth), rel=0.03)
    assert abs(diag['tone_track_phase_deg'] - math.degrees(np.angle(truth))) < 2.0
    assert diag['model_gain_at_tone'] == pytest.approx(diag['tone_track_gain'], rel=1e-9)
    assert diag['model_phase_deg_at_tone'] == pytest.approx(diag['tone_track_phase_deg'],
                                                           abs=1e-6)


def test_after_the_path_flips_sign_the_tracked_fxlms_recovers_and_the_plain_one_does_not():
    """A right given model, the path reversed at sample 6000: without the tracker the FxLMS
    runs against the flipped path for good (louder than uncontrolled); with it, one jump, W
    turned round, > 25 dB again 2000 samples after the flip, and before the flip it costs
    < 3 dB."""
    n, k0 = 10000, 6000
    off = FeedforwardFxLMS(**GIVEN)
    y, d = _loop(off, n, flip_at=k0)
    assert _db(d, y, k0 - 1000, k0) > 30.0
    assert _db(d, y, n - 1000, n) < 0.0
    on = FeedforwardFxLMS(**GIVEN, tone_track=True)
    y2, d2 = _loop(on, n, flip_at=k0)
    assert _db(d2, y2, k0 - 1000, k0) > _db(d, y, k0 - 1000, k0) - 3.0
    assert _db(d2, y2, k0 + 1000, k0 + 2000) > 25.0
    assert _db(d2, y2, n - 1000, n) > 25.0
    assert on.diagnostics()['tone_track_jumps'] == 1
    assert on.diagnostics()['tone_track_phase_deg'] == pytest.approx(
        math.degrees(np.angle(-_at(PATH, W0))), abs=10.0)


def test_the_tone_tracker_refuses_what_it_cannot_do():
    with pytest.raises(ValueError, match='tone_track needs model_m >= 2'):
        FeedforwardFxLMS(tone_track=True, model_n=2, model_m=1)
    with pytest.raises(ValueError, match='tone_track_jump rotate needs fir_length >= 2'):
        FeedforwardFxLMS(tone_track=True, fir_length=1)
    FeedforwardFxLMS(tone_track=True, fir_length=1, tone_track_jump='keep')
    FeedforwardFxLMS(tone_track=False, model_m=1)


def test_a_reference_that_is_no_tone_gives_the_tracker_nothing():
    """A broadband reference: every block is left out (its envelope is no sinusoid's), the
    model copy is never corrected."""
    rng = np.random.default_rng(1)
    ctrl = FeedforwardFxLMS(**GIVEN, tone_track=True)
    for _ in range(128 * 10):
        ctrl.step(0.1 * rng.standard_normal(), x=rng.standard_normal())
    diag = ctrl.diagnostics()
    assert diag['tone_track_blocks'] == 0 and diag['tone_track_skipped'] >= 9
    assert diag['tone_track_uses'] == 0


def test_off_is_the_controller_bit_for_bit_and_a_live_change_turns_it_on():
    base = dict(GIVEN, secondary_model='online', model_n=2, model_m=2, model_theta=[],
                dither_amplitude=0.03)
    a = FeedforwardFxLMS(**base)
    b = FeedforwardFxLMS(**base, tone_track=False, tone_track_probe=0.3, tone_track_block=64,
                         tone_track_forgetting=0.7, tone_track_jump='zero')
    ya, _ = _loop(a, 3000)
    yb, _ = _loop(b, 3000)
    np.testing.assert_array_equal(ya, yb)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert 'tone_track_jumps' not in a.diagnostics()
    b.configure(tone_track=True)
    _loop(b, 128 * 8)
    assert b.diagnostics()['tone_track_blocks'] >= 6


def _fir_flip_module():
    path = Path(__file__).resolve().parent.parent / 'scripts' / 'fir_flip.py'
    spec = importlib.util.spec_from_file_location('fir_flip', path)
    assert spec is not None and spec.loader is not None
    ff = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ff)
    return ff


@pytest.mark.parametrize('seed', [1, 2, 3, 4, 5])
def test_the_shipped_duct_fxlms_recovers_on_the_fir_flip_plant(seed):
    """scripts/fir_flip.py's plant (a FIR plant built from arrays outside the plant models; its
    path reversed half-way) and config/duct.yaml's FxLMS as shipped (its tone tracker on): at
    least 15 dB and within 3 dB of the level before the flip 1.4 s and 5 s after it, with one
    jump (measured: 40.0-41.3 dB before, within 1.3 dB after, seeds 1-5)."""
    ff = _fir_flip_module()
    s, p = ff.paths(180.0, 30.0)
    schema = CONTROLLERS['fxlms'].core_schema()
    base = {k: v for k, v in load_experiment('duct')['fxlms'].items() if k in schema}
    assert base['tone_track'] is True
    section = dict(base, seed=int(base.get('seed', 0)) + seed - 1)
    n, k0, window = 30000, 15000, 1200
    y, y0, core = ff.run(section, s, p, seed, n, k0)
    before = ff._db(y, y0, k0, window)
    assert before > 30.0
    for after_s in (1.4, 5.0):
        after = ff._db(y, y0, k0 + int(after_s * ff.FS), window)
        assert after >= 15.0 and after > before - 3.0, (after_s, before, after)
    assert core.diagnostics()['tone_track_jumps'] == 1


def test_the_shipped_duct_fxlms_in_narrowband_noise_does_not_amplify():
    """The scenario study's duct narrowband row, seed 0 (the tone replaced by noise of 6 Hz
    bandwidth at the onset): with the tracker as shipped the FxLMS still attenuates at the end
    (measured 5.1 dB; the tracker before its level rule and its drop on a moved tone ran at
    −23.6 dB: two blocks across the onset turned its estimate by 240°, and stayed)."""
    from anc_suite.study.scenario_study import scenario_job, seed_metrics, window_of
    runs = {}
    for family in ('none', 'fxlms'):       # the benchmark's own job for one seed of its row
        job = scenario_job({'plant': 'duct', 'seed': 0, 'family': family,
                            'scenarios': ['narrowband'], 'quick': False})
        runs[family] = job['runs'][('narrowband', family)]
        assert runs[family]['finite']
    ctrl = runs['fxlms']
    m = seed_metrics(runs['none']['y'], ctrl['y'], ctrl['finite'], job['k0'] - job['first'],
                     window_of('duct', job['samples']), 1.0 / 3000.0)
    assert m['db_before'] > 30.0
    assert not m['diverged'] and m['db_after'] > 1.0, m
