"""The multichannel FIR plant (K actuators × M sensors) and the single-channel plant beside it."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anc_plants import make_plant
from anc_plants.data import FirPlant
from anc_plants.multichannel import MultichannelFirPlant

DATA = Path(__file__).resolve().parent / 'data'
ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / 'examples' / 'room'


def _paths(seed: int, M: int = 2, K: int = 3, L: int = 12, Lp: int = 6):
    rng = np.random.default_rng(seed)
    S = rng.standard_normal((M, K, L)) * np.exp(-0.3 * np.arange(L))
    S[:, :, 0] = 0.0
    P = rng.standard_normal((M, Lp))
    return S, P


def test_single_channel_plant_equals_the_saved_outputs():
    """The outputs (y, d, x) of the single-channel fir plant saved before the multichannel plant
    existed (a room tone with sensor noise; arrays with a noise disturbance). They were summed
    by BLAS; the FIR paths now sum in the compiled kernels' fixed order (the same order with
    ANC_KERNELS=python), so they agree to rounding (2e-13 relative measured), not bit for bit."""
    ref = np.load(DATA / 'fir_single_channel_reference.npz')
    u = np.random.default_rng(123).uniform(-1, 1, 300)
    cases = {
        'room_tone': dict(secondary_path=str(ROOM / 'secondary.npy'),
                          primary_path=str(ROOM / 'primary.npy'), dt=1 / 2000,
                          disturbance_frequency_hz=120.0, noise_std=0.005, seed=4, u_min=-5.0,
                          u_max=5.0, steady_start=True),
        'arrays_noise': dict(secondary_path=np.array([0.0, 0.5, -0.2, 0.1]),
                             primary_path=np.array([1.0, 0.3]), disturbance='noise',
                             noise_std=0.01, steady_start=True, seed=9),
    }
    for name, kw in cases.items():
        p = make_plant('fir', **kw)
        assert type(p) is FirPlant
        y = [p.reset()]
        x, d = [p.x], [p.d]
        for v in u:
            y.append(p.step(v))
            x.append(p.x)
            d.append(p.d)
        assert isinstance(y[-1], float)
        np.testing.assert_allclose(np.array([y, d, x]), ref[name], rtol=1e-12, atol=1e-15,
                                   err_msg=name)


def test_one_by_one_multichannel_plant_equals_the_single_channel_plant():
    S, P = _paths(1, 1, 1, 10, 5)
    kw = dict(noise_std=0.02, seed=3, steady_start=True, disturbance_frequency_hz=37.0)
    single = make_plant('fir', secondary_path=S[0, 0], primary_path=P[0], **kw)
    multi = make_plant('fir', secondary_path=S, primary_path=P, **kw)
    assert isinstance(multi, MultichannelFirPlant)
    u = np.random.default_rng(5).standard_normal(200)
    ys = [single.reset()] + [single.step(v) for v in u]
    ym = [multi.reset()[0]] + [multi.step([v])[0] for v in u]
    np.testing.assert_allclose(ym, ys, rtol=1e-12, atol=1e-12)
    assert multi.x == single.x


def test_multichannel_output_is_the_convolution_of_every_path():
    """y_m = Σ_k S_mk * u_k + P_m * w, checked against numpy's convolution (from rest)."""
    S, P = _paths(2)
    M, K, _ = S.shape
    p = make_plant('fir', secondary_path=S, primary_path=P, disturbance='noise',
                   steady_start=False, seed=11, disturbance_amplitude=0.7)
    N = 150
    u = np.random.default_rng(8).standard_normal((N, K))
    y = np.vstack([p.reset(), p.run(u)])
    w = 0.7 * np.random.default_rng((11, 1)).standard_normal(N + 1)
    want = np.zeros((N + 1, M))
    for m in range(M):
        want[:, m] = np.convolve(P[m], w)[:N + 1]
        for k in range(K):
            uk = np.concatenate([u[:, k], [0.0]])
            want[:, m] += np.convolve(S[m, k], uk)[:N + 1]
    np.testing.assert_allclose(y, want, rtol=1e-10, atol=1e-12)
    assert y.shape == (N + 1, M) and p.u_applied.shape == (K,)


def test_steady_start_continues_the_tone_in_every_primary_path():
    S, P = _paths(3)
    p = make_plant('fir', secondary_path=S, primary_path=P, disturbance_frequency_hz=40.0,
                   steady_start=True)
    N = 50
    d = [p.reset()] + [p.step(np.zeros(3)) for _ in range(N)]
    k = np.arange(-P.shape[1], N + 1)
    w = np.sin(2 * np.pi * 40.0 * 1e-3 * k)
    want = np.array([[np.dot(P[m], w[j + P.shape[1] - np.arange(P.shape[1])])
                      for m in range(2)] for j in range(N + 1)])
    np.testing.assert_allclose(np.array(d), want, atol=1e-12)


def test_npy_and_index_files(tmp_path):
    S, P = _paths(4, 2, 2, 8, 4)
    np.save(tmp_path / 'S.npy', S)
    np.save(tmp_path / 'P.npy', P)
    names = [[f's{m}{k}.npy' for k in range(2)] for m in range(2)]
    for m in range(2):
        np.save(tmp_path / f'p{m}.csv', P[m])
        np.savetxt(tmp_path / f'p{m}.csv', P[m], delimiter=',')
        for k in range(2):
            np.save(tmp_path / names[m][k], S[m, k, :5 + k])      # unequal lengths: padded
    (tmp_path / 'S.yaml').write_text('paths:\n' + ''.join(
        f'  - [{r[0]}, {r[1]}]\n' for r in names))
    (tmp_path / 'P.json').write_text(json.dumps(['p0.csv', 'p1.csv']))
    u = np.random.default_rng(0).standard_normal((40, 2))
    a = make_plant('fir', secondary_path=tmp_path / 'S.npy', primary_path=str(tmp_path / 'P.npy'))
    ya = np.vstack([a.reset(), a.run(u)])
    Sc = S.copy()
    for k in range(2):
        Sc[:, k, 5 + k:] = 0.0
    b = make_plant('fir', secondary_path=str(tmp_path / 'S.yaml'),
                   primary_path=str(tmp_path / 'P.json'))
    c = make_plant('fir', secondary_path=Sc, primary_path=P)
    assert b.impulse_response(8).shape == (2, 2, 8)
    np.testing.assert_array_equal(b.impulse_response(8), Sc)
    np.testing.assert_allclose(np.vstack([b.reset(), b.run(u)]),
                               np.vstack([c.reset(), c.run(u)]), rtol=1e-12, atol=1e-12)
    assert ya.shape == (41, 2)


@pytest.mark.parametrize('S, P, match', [
    (np.ones((2, 2, 4)), np.ones((2, 3)), 'strictly proper'),
    (np.zeros((2, 2, 4)), np.ones((3, 3)), 'one path per sensor'),
    (np.zeros((2, 2, 4)), np.ones(3), r'shape \(M, L\)'),
    (np.full((2, 2, 4), np.nan), '', 'strictly proper|not finite'),
])
def test_bad_paths_give_one_clear_error(S, P, match):
    with pytest.raises(ValueError, match=match):
        make_plant('fir', secondary_path=S, primary_path=P)


def test_bad_files_and_inputs(tmp_path):
    (tmp_path / 'bad.yaml').write_text('just a string\n')
    with pytest.raises(ValueError, match='nested list'):
        make_plant('fir', secondary_path=str(tmp_path / 'bad.yaml'))
    with pytest.raises(ValueError, match='no such file'):
        make_plant('fir', secondary_path=str(tmp_path / 'missing.yaml'))
    S, P = _paths(5)
    with pytest.raises(ValueError, match='no schedule'):
        make_plant('fir', secondary_path=S, primary_path=P,
                   schedule=[{'t': 0.1, 'param': 'noise_std', 'value': 0.1}])
    p = make_plant('fir', secondary_path=S, primary_path=P)
    with pytest.raises(ValueError, match='3 values'):
        p.step([0.0, 1.0])
    y = p.step([np.nan, 1e9, 0.0])
    assert np.isfinite(y).all() and p.bad_inputs == 1
    np.testing.assert_array_equal(p.u_applied, [0.0, 1e6, 0.0])


def _ss(seed: int, n: int, inputs: int, outputs: int, radius: float = 0.8):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, inputs)), rng.standard_normal((outputs, n))


@pytest.mark.parametrize('disturbance', ['tone', 'noise'])
def test_state_space_plant_equals_the_fir_plant_of_its_impulse_responses(disturbance):
    """K = 2 inputs, M = 3 outputs: the lti plant against the fir plant built from its impulse
    responses (200 taps: the poles at 0.8 have decayed to 1e-19), steady start included."""
    A, B, C = _ss(1, 4, 2, 3)
    Ap, Bp, Cp = _ss(2, 3, 1, 3, radius=0.7)
    Dp = np.array([0.5, 0.0, -0.2])
    kw = dict(disturbance=disturbance, steady_start=True, seed=4, noise_std=0.01,
              disturbance_frequency_hz=30.0)
    lti = make_plant('lti', secondary_ss=[A, B, C, 0.0], primary_ss=[Ap, Bp[:, 0], Cp, Dp], **kw)
    assert (lti.sensors, lti.actuators) == (3, 2)
    fir = make_plant('fir', secondary_path=lti.impulse_response(200),
                     primary_path=lti.primary_impulse_response(200), **kw)
    u = np.random.default_rng(3).standard_normal((300, 2))
    ya = np.vstack([lti.reset(), lti.run(u)])
    yb = np.vstack([fir.reset(), fir.run(u)])
    tol = 1e-9 if disturbance == 'tone' else 1e-6      # noise: the fir's past is 199 samples
    np.testing.assert_allclose(ya, yb, atol=tol)
    np.testing.assert_allclose(lti.frequency_response([30.0])[0],
                               fir.frequency_response([30.0])[0], atol=1e-12)


def test_state_space_plant_refuses_a_direct_term_and_an_unstable_path():
    A, B, C = _ss(1, 3, 2, 2)
    with pytest.raises(ValueError, match='D must be 0'):
        make_plant('lti', secondary_ss=[A, B, C, np.ones((2, 2))])
    with pytest.raises(ValueError, match='not stable'):
        make_plant('lti', secondary_ss=[2 * A / 0.8, B, C, 0.0])
    with pytest.raises(ValueError, match='M = 2 outputs'):
        make_plant('lti', secondary_ss=[A, B, C, 0.0], primary_ss=[[[0.5]], [1.0], [[1.0]], [0.0]])
