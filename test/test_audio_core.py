"""The numerical core of the audio adapter (anc_plants.audio): rates, filters, calibration, the
actuator's hard limits, the fade to 0 on a fault, the latency estimate and the STR through a
simulated card loop (no ROS, no audio server)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from anc_control.str import SelfTuningRegulator
from anc_plants.audio import AUDIO_SCHEMA, AudioLoop, RigPath, estimate_delay

FS = 48000.0


def _rig_h(tau_s: float = 5e-4, delay: int = 24) -> np.ndarray:
    """A speaker 0.17 m away: 24 card samples of air, then a first-order decay (DC gain 1)."""
    h = np.zeros(4800)
    h[delay:] = np.exp(-np.arange(4800 - delay) / (tau_s * FS))
    return h / h.sum()


def _card_loop(loop: AudioLoop, rig: RigPath, seconds: float, period: int = 256) -> None:
    """JACK's order in a feedback loop: the adapter reads the rig's output of the previous
    cycle, the rig reads the adapter's output of this one (one period of latency)."""
    rig_out = np.zeros(period)
    out = np.zeros(period)
    for _ in range(int(seconds * FS / period)):
        loop.process(rig_out, out)
        rig_out = rig.process(out)


def test_schema_has_units_and_the_hard_limits_are_read_only():
    for name, p in AUDIO_SCHEMA.items():
        assert p.unit and p.doc, name
    fixed = {n for n, p in AUDIO_SCHEMA.items() if p.read_only}
    assert {'u_abs_max', 'slew_max', 'fade_s'} <= fixed
    assert not fixed & {'u_min', 'u_max', 'y_per_fs', 'u_per_fs'}     # live
    with pytest.raises(ValueError, match='card_rate / control_rate must be an integer'):
        AudioLoop(card_rate=44100.0, control_rate=2000.0)


def test_decimation_keeps_the_band_and_rejects_aliases():
    """A 120 Hz tone passes (gain 1 ± 1 %); 21.9 kHz, which sampling at 2 kHz would fold onto
    100 Hz, comes out at least 60 dB down."""
    ys = {}
    for f in (120.0, 21900.0):
        got: list = []
        loop = AudioLoop(applied=lambda k, y, u, got=got: got.append(y), card_rate=FS,
                         control_rate=2000.0)
        t = np.arange(int(FS)) / FS
        x = 0.5 * np.sin(2 * np.pi * f * t)
        out = np.zeros(256)
        for i in range(0, x.size - 255, 256):
            loop.process(x[i:i + 256], out)
        ys[f] = np.asarray(got[500:])
    assert np.std(ys[120.0]) * math.sqrt(2) == pytest.approx(0.5, rel=0.01)
    assert 20 * math.log10(0.5 / (np.std(ys[21900.0]) * math.sqrt(2))) >= 60.0


def test_calibration_scales_in_and_out():
    got = []
    loop = AudioLoop(control=lambda k, y: 0.2, applied=lambda k, y, u: got.append((y, u)),
                     card_rate=FS, control_rate=2000.0, y_per_fs=94.0, u_per_fs=2.0, u_abs_max=1.0)
    out = np.zeros(256)
    for _ in range(40):
        loop.process(np.full(256, 0.1), out)
    y, u = got[-1]
    assert y == pytest.approx(9.4, rel=1e-6)        # 0.1 full scale × 94 Pa/FS
    assert u == pytest.approx(0.2)
    assert out[-1] == pytest.approx(0.1, rel=1e-6)  # 0.2 V ÷ 2 V/FS


def test_hard_limits_hold_whatever_the_controller_asks():
    rng = np.random.default_rng(3)
    got = []
    loop = AudioLoop(control=lambda k, y: float(rng.normal(0.0, 10.0)),
                     applied=lambda k, y, u: got.append(u), card_rate=FS, control_rate=2000.0,
                     u_min=-100.0, u_max=100.0, u_abs_max=0.3, slew_max=200.0)
    out = np.zeros(256)
    for _ in range(100):
        loop.process(np.zeros(256), out)
    u = np.asarray(got)
    assert np.max(np.abs(u)) <= 0.3
    assert np.max(np.abs(np.diff(np.r_[0.0, u]))) <= 200.0 / 2000.0 + 1e-12
    c = loop.counts
    assert c['clipped_abs'] > 0 and c['clipped_slew'] > 0 and c['samples'] == u.size
    with pytest.raises(ValueError, match='u_abs_max cannot change while the loop runs'):
        loop.configure(u_abs_max=10.0)
    loop.configure(u_max=0.1)                       # the soft limits are live
    assert loop.params['u_max'] == 0.1


@pytest.mark.parametrize('fault', ['raise', 'nan'])
def test_a_fault_fades_u_to_zero_within_fade_s(fault):
    def control(k, y):
        if k >= 400:
            if fault == 'raise':
                raise RuntimeError('lost')
            return math.nan
        return 0.25

    got = []
    loop = AudioLoop(control=control, applied=lambda k, y, u: got.append(u), card_rate=FS,
                     control_rate=2000.0, u_abs_max=1.0, fade_s=0.01)
    out = np.zeros(256)
    for _ in range(100):
        loop.process(np.zeros(256), out)
    u = np.asarray(got)
    n = loop.fade_samples
    assert n == 20                                  # 10 ms at 2 kHz
    assert u[399] == 0.25 and 0.0 < u[400] < 0.25
    assert np.all(np.diff(u[399:400 + n]) <= 0.0)   # monotone
    assert np.all(u[399 + n:] == 0.0) and loop.state == 'safe'
    assert loop.counts['faults'] == 1 and loop.fault
    assert np.max(np.abs(out)) < 1e-6               # the card's output settled at 0


def test_delay_estimate_and_the_str_through_the_card_loop():
    """Open loop with a white probe: the latency is one JACK period (256 frames = 10.7 control
    samples) + the rig's 0.5 ms of air + the filters ≈ 16 control samples. With delay = that,
    the d-step STR cancels the tone: measured 64.8 dB after 5 s (the first second: 2.6 dB)."""
    probe = np.random.default_rng(0).uniform(-0.05, 0.05, 10**5)
    rec = []
    loop = AudioLoop(control=lambda k, y: float(probe[k]),
                     applied=lambda k, y, u: rec.append((y, u)), card_rate=FS, control_rate=2000.0)
    _card_loop(loop, RigPath(_rig_h(), FS, 120.0, 0.1, 1e-4, seed=1), 2.0)
    r = np.asarray(rec)
    d = estimate_delay(r[:, 1], r[:, 0], 40)
    assert 14 <= d <= 18, d
    s = SelfTuningRegulator(n=10, m=20, delay=d, estimator='rls', beta1_min=1e-3, u_min=-0.5,
                            u_max=0.5)
    rec.clear()
    loop = AudioLoop(control=lambda k, y: s.step(y), applied=lambda k, y, u: rec.append((y, u)),
                     card_rate=FS, control_rate=2000.0, u_abs_max=0.5, u_min=-0.5, u_max=0.5)
    _card_loop(loop, RigPath(_rig_h(), FS, 120.0, 0.1, 1e-4, seed=1), 4.0)
    y = np.asarray(rec)[:, 0]
    att = 20 * math.log10(0.1 / math.sqrt(2) / np.std(y[-2000:]))
    assert att >= 40.0, att


def test_estimate_delay_refuses_a_silent_loop():
    with pytest.raises(ValueError, match='no response'):
        estimate_delay(np.ones(400), np.zeros(400), 10)


def test_at_the_cards_rate_every_frame_is_a_control_sample_unfiltered():
    """factor 1: the controller sees each frame × y_per_fs, the card gets each u(k) ÷ u_per_fs
    (no filter, no hold), the hard limits and the output clipping count as at any factor, and
    after ``end`` the output is 0 and the loop safe."""
    seen, applied = [], []
    loop = AudioLoop(control=lambda k, y: seen.append((k, y)) or 3.0 * y,
                     applied=lambda k, y, u: applied.append((k, y, u)), card_rate=16000.0,
                     control_rate=16000.0, y_per_fs=2.0, u_per_fs=0.5, u_abs_max=0.4,
                     slew_max=1e9, u_min=-1.0, u_max=1.0)
    x = np.array([0.01, -0.02, 0.05, 0.1, -0.1, 0.0, 0.03, 0.04])
    out = np.empty_like(x)
    loop.process(x, out)
    assert [k for k, _ in seen] == list(range(8)) and [y for _, y in seen] == list(2.0 * x)
    u = np.clip(6.0 * x, -0.4, 0.4)                       # 3 y, then |u| <= 0.4
    assert [a[2] for a in applied] == list(u)
    assert np.array_equal(out, np.clip(u / 0.5, -1.0, 1.0))
    assert loop.counts['clipped_abs'] == 2 and loop.counts['clipped_output'] == 0
    loop.end = 10
    out2 = np.empty(4)
    loop.process(np.full(4, 0.01), out2)
    assert loop.k == 10 and loop.state == 'safe' and list(out2[2:]) == [0.0, 0.0]
    assert loop.counts['samples'] == 10 and loop.counts['frames'] == 12
