"""FIR filter, direct LMS and filtered-x LMS (eqs 13–16)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anc_control.armax import arx_response
from anc_control.fir import LMS, DelayLine, FIRFilter, FxLMS

# strictly causal secondary path (one-sample delay, as every plant here has)
S_PATH = np.array([0.0, 0.6, 0.3, -0.2, 0.05])


def db(ref, res, frac=0.1):
    n = int(len(res) * frac)
    return 20 * math.log10(np.sqrt(np.mean(ref[-n:] ** 2)) / np.sqrt(np.mean(res[-n:] ** 2)))


@settings(max_examples=30, deadline=None)
@given(length=st.integers(1, 9), pushes=st.integers(0, 40), seed=st.integers(0, 1000))
def test_delay_line_matches_list(length, pushes, seed):
    xs = np.random.default_rng(seed).standard_normal(pushes)
    line = DelayLine(length)
    ref = [0.0] * length
    for x in xs:
        line.push(x)
        ref = [x] + ref[:-1]
        np.testing.assert_array_equal(line.view(), ref)
    other = DelayLine(length)
    other.extend(xs)
    np.testing.assert_array_equal(other.view(), line.view())


def test_fir_step_and_run_equal_convolution():
    rng = np.random.default_rng(1)
    w = rng.standard_normal(7)
    x = rng.standard_normal(300)
    ref = np.convolve(x, w)[:300]
    f = FIRFilter(7, w)
    np.testing.assert_allclose([f.step(v) for v in x], ref, rtol=0, atol=1e-12)
    g = FIRFilter(7, w)
    out = np.concatenate([g.run(x[:5]), g.run(x[5:123]), g.run(x[123:])])
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(g.line.view(), f.line.view())


def test_lms_identifies_fir_system():
    rng = np.random.default_rng(2)
    w_true = np.array([0.5, -0.3, 0.2, 0.1, -0.05])
    x = rng.standard_normal(4000)
    d = np.convolve(x, w_true)[:x.size]
    lms = LMS(5, mu=0.02)
    y, e = lms.filter(x, d)
    np.testing.assert_allclose(lms.w, w_true, atol=1e-8)
    assert np.abs(e[-100:]).max() < 1e-8
    nlms = LMS(5, mu=0.5, normalized=True)
    nlms.filter(x[:1000], d[:1000])
    np.testing.assert_allclose(nlms.w, w_true, atol=1e-8)


def test_lms_run_matches_padasip():
    padasip = pytest.importorskip('padasip')
    rng = np.random.default_rng(3)
    X = rng.standard_normal((500, 8))
    d = X @ rng.standard_normal(8) + 0.1 * rng.standard_normal(500)
    ours = LMS(8, mu=0.01)
    y, e, w = ours.run(d, X)
    ref = padasip.filters.FilterLMS(8, mu=0.01, w='zeros')
    y_r, e_r, w_hist = ref.run(d, X)
    np.testing.assert_allclose(y, y_r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e, e_r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(w, ref.w, rtol=0, atol=1e-12)


def test_lms_learns_delayed_inverse_model():
    """Figure 2 usage: LMS controller ≈ delayed inverse of a plant model driven by a dither."""
    rng = np.random.default_rng(4)
    plant = np.array([0.0, 1.0, 0.5])              # q⁻¹(1 + 0.5 q⁻¹), minimum phase
    delta = rng.uniform(-1, 1, 20000)
    x = np.convolve(delta, plant)[:delta.size]
    delay = 3
    d = np.concatenate((np.zeros(delay), delta[:-delay]))
    inv = LMS(30, mu=0.01)
    inv.filter(x, d)
    # the cascade plant * controller ≈ pure delay q^−delay
    cascade = np.convolve(plant, inv.w)
    target = np.zeros_like(cascade)
    target[delay] = 1.0
    assert np.abs(cascade - target).max() < 0.02


def _fxlms_loop(f, samples, s_true=S_PATH, w=2 * math.pi * 0.05, amp=1.3, phase=0.9):
    k = np.arange(samples)
    x = np.sin(w * k)
    d = amp * np.sin(w * k + phase)
    path = FIRFilter(s_true.size - 1, s_true[1:])  # y(k) = d(k) + Σ_{i≥1} s_i c(k−i)
    y = np.empty(samples)
    c = 0.0
    for i in range(samples):
        y[i] = d[i] + path.step(c)
        c = f.step(x[i], -y[i])                     # e = y* − y with y* = 0
    return d, y


@pytest.mark.parametrize('kwargs', [{'eta': 0.01}, {'eta': 0.2, 'normalized': True}])
def test_fxlms_cancels_tone_through_known_fir_path_by_40_db(kwargs):
    f = FxLMS(16, secondary_path=S_PATH, **kwargs)
    d, y = _fxlms_loop(f, 6000)
    assert db(d, y) >= 40.0


def test_fxlms_with_arx_secondary_path_model():
    """The PDC's case: x̄ from an ARX plant model (here the exact one)."""
    theta = np.array([0.6, -0.2, 0.5, 0.25])        # n = m = 2
    impulse = arx_response(theta, 2, 2, np.r_[1.0, np.zeros(99)])
    f = FxLMS(24, eta=0.01, secondary_arx=(theta, 2, 2))
    d, y = _fxlms_loop(f, 8000, s_true=impulse)
    assert db(d, y) >= 40.0


def test_fxlms_caller_supplied_xbar_equals_internal_model():
    rng = np.random.default_rng(5)
    x = rng.standard_normal(400)
    e = rng.standard_normal(400)
    a = FxLMS(10, eta=0.05, secondary_path=S_PATH)
    b = FxLMS(10, eta=0.05)
    xbar = np.convolve(x, S_PATH)[:x.size]
    for i in range(x.size):
        ca = a.step(x[i], e[i])
        cb = b.step(x[i], e[i], xbar=xbar[i])
        assert ca == pytest.approx(cb, abs=1e-12)
    np.testing.assert_allclose(a.weights, b.weights, atol=1e-12)
    with pytest.raises(ValueError, match='xbar'):
        FxLMS(4, eta=0.1).step(1.0, 0.0)


def test_fxlms_eq_15_update():
    f = FxLMS(3, eta=0.5)
    f.step(1.0, None, xbar=2.0)
    f.step(0.0, None, xbar=-1.0)
    f.step(4.0, 0.1, xbar=3.0)                       # x̄ line [3, −1, 2]
    np.testing.assert_allclose(f.weights, 0.5 * 0.1 * np.array([3.0, -1.0, 2.0]))
    assert f.output() == pytest.approx(np.dot(f.weights, [4.0, 0.0, 1.0]))


def test_fxlms_wrong_secondary_path_sign_diverges():
    """Not a tautology: with the secondary path's sign wrong the same loop does not cancel."""
    f = FxLMS(16, eta=0.01, secondary_path=-S_PATH)
    d, y = _fxlms_loop(f, 3000)
    with np.errstate(all='ignore'):
        att = db(d, y) if np.isfinite(y).all() else -math.inf
    assert att < 0.0


@pytest.mark.parametrize('factory, name', [
    (lambda: FIRFilter(0), 'length'), (lambda: FIRFilter(3, [1.0, 2.0]), 'weights'),
    (lambda: LMS(3, mu=0.0), 'mu'), (lambda: LMS(3, mu=2.5, normalized=True), 'mu'),
    (lambda: LMS(3, mu=0.1, eps=0.0), 'eps'), (lambda: FxLMS(0, eta=0.1), 'length'),
    (lambda: FxLMS(3, eta=-1.0), 'eta'), (lambda: FxLMS(3, eta=0.1, leak=1.0), 'leak'),
    (lambda: FxLMS(3, eta=0.1, secondary_path=[]), 'secondary_path'),
    (lambda: FxLMS(3, eta=0.1, secondary_arx=(np.zeros(3), 2, 2)), 'secondary_arx'),
    (lambda: DelayLine(True), 'length'),
])
def test_invalid_parameters(factory, name):
    with pytest.raises(ValueError, match=name):
        factory()


def test_reset_and_non_finite_error():
    f = FxLMS(4, eta=0.1, secondary_path=S_PATH)
    for v in range(10):
        f.step(float(v), 0.5)
    assert f.weights.any()
    g = f.weights.copy()
    f.adapt(float('nan'))
    np.testing.assert_array_equal(f.weights, g)
    assert f.bad_samples == 1
    f.reset()
    assert not f.weights.any() and not f.x_line.view().any() and f.output() == 0.0


def test_the_normalised_fxlms_adapts_only_with_a_full_filtered_reference_line():
    """x̄ᵀx̄ of a line not yet full is no measure of the reference's power: no step until ℓ
    values of x̄ are in (after a reset too); the plain FxLMS adapts from the first sample."""
    from anc_control.fir import FxLMS

    for normalized in (True, False):
        f = FxLMS(4, 0.5, secondary_path=[0.0, 1.0], normalized=normalized)
        for _ in range(3):
            f.step(1e-6, e=1.0)
        assert (not f.g.any()) == normalized
        f.step(1e-6, e=1.0)
        assert f.g.any()
        f.reset()
        for _ in range(3):
            f.step(1.0, e=1.0)
        assert (not f.g.any()) == normalized
