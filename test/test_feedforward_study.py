"""anc_suite.study.feedforward: the coherent band, the band attenuation, the offline models of
the duct's secondary and feedback paths, one case end to end (short)."""
import math

import numpy as np
import pytest

from anc_plants import make_plant
from anc_suite.study import feedforward as ff


def test_coherent_band_is_where_x_follows_d():
    """x = d plus noise only above 600 Hz: the coherent band of a 50–1000 Hz search is
    50–600 Hz (to the Welch resolution, 2.9 Hz, and the leakage of the segments)."""
    rng = np.random.default_rng(1)
    d = rng.standard_normal(30000)
    spec = np.fft.rfft(rng.standard_normal(30000))
    spec[np.fft.rfftfreq(30000, 1.0 / ff.FS) < 600.0] = 0.0
    x = d + 5.0 * np.fft.irfft(spec, 30000) + 0.01 * rng.standard_normal(30000)
    c = ff.coherent_band(x, d, [50.0, 1000.0])
    lo, top = c['band_hz']
    assert lo == pytest.approx(50.0, abs=3.0) and 560.0 < top < 600.0
    assert c['coherence_min'] >= ff.COHERENCE_MIN
    assert ff.coherent_band(rng.standard_normal(30000), d, [50.0, 400.0])['band_hz'] is None


def test_band_attenuation_is_the_power_ratio_in_the_band():
    rng = np.random.default_rng(2)
    y0 = rng.standard_normal(30000)
    assert ff.band_attenuation_db(y0, 0.1 * y0, [50.0, 400.0]) == pytest.approx(20.0, abs=1e-9)
    # a controlled output that is quieter only above 450 Hz: 0 dB in a band below
    spec = np.fft.rfft(y0)
    spec[np.fft.rfftfreq(y0.size, 1.0 / ff.FS) > 450.0] *= 0.1
    y1 = np.fft.irfft(spec, y0.size)
    assert abs(ff.band_attenuation_db(y0, y1, [50.0, 300.0])) < 0.1
    assert ff.band_attenuation_db(y0, y1, [600.0, 1400.0]) == pytest.approx(20.0, abs=0.5)


def test_offline_models_match_the_duct_paths():
    m = ff.offline_models(samples=8000)
    plant = make_plant('duct')
    f_true = plant.feedback_impulse_response(m['feedback_taps'] + 1)[1:]
    err = np.linalg.norm(np.asarray(m['feedback_theta']) - f_true) / np.linalg.norm(f_true)
    assert err < 0.15                         # the 0.7 % of its energy beyond 128 taps, noise
    # the ARX(50, 50) u → y model against the plant's response over the control band
    n, k = m['model_n'], np.arange(1, 51)
    th = np.asarray(m['model_theta'])
    for f in (60.0, 120.0, 250.0, 380.0):
        z = np.exp(-2j * math.pi * f / ff.FS * k)
        model = (th[n:] @ z) / (1.0 - th[:n] @ z)
        truth = complex(plant.frequency_response(f)[0])
        assert abs(model / truth) == pytest.approx(1.0, abs=0.1), f
        assert abs(math.degrees(np.angle(model / truth))) < 6.0, f


def test_a_broadband_case_runs_and_reports_the_band(monkeypatch):
    monkeypatch.setitem(ff.SAMPLES, 'broadband', 6000)
    models = ff.offline_models(samples=8000)
    row = ff.run_case(('broadband', 'fxlms', 'given', 1, models, [60.0, 390.0]))
    assert set(row) >= {'scenario', 'controller', 'neutralisation', 'seed', 'diverged',
                        'attenuation_db', 'band_db'}
    assert not row['diverged'] and row['band_db'] > 3.0       # 2 s: still converging


def test_the_online_fir_case_identifies_the_secondary_path_and_attenuates(monkeypatch):
    """The broadband case with the secondary path identified online (no offline model used)."""
    monkeypatch.setitem(ff.SAMPLES, 'broadband', 12000)
    row = ff.run_case(('broadband', 'fxlms', 'online_fir', 1, None, [60.0, 390.0]))
    assert row['neutralisation'] == 'online_fir'
    assert not row['diverged'] and row['band_db'] > 10.0      # 4 s (W held for the first 1): 13.0
