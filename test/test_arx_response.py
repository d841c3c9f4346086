"""The one ARX frequency response (anc_control.armax.arx_frequency_response) that the cores'
model_at_tone, metrics.model_error_at and the bag plots use."""
import math

import numpy as np
import pytest
from scipy.signal import freqz

from anc_control.armax import arx_frequency_response
from anc_control.metrics import model_error_at
from anc_suite.bag.plots import model_frequency_response


@pytest.mark.parametrize('n, m', [(0, 1), (1, 3), (4, 4), (2, 6)])
def test_it_is_b_over_a_on_the_unit_circle(n, m):
    rng = np.random.default_rng(n * 10 + m)
    theta = rng.normal(scale=0.3, size=n + m)
    w = np.linspace(0.01, 3.1, 50)
    b = np.r_[0.0, theta[n:]]
    a = np.r_[1.0, -theta[:n]]
    _, ref = freqz(b, a, worN=w)
    np.testing.assert_allclose(arx_frequency_response(theta, n, m, w), ref, rtol=1e-12, atol=1e-14)
    one = arx_frequency_response(theta, n, m, float(w[7]))
    assert isinstance(one, complex) and one == pytest.approx(ref[7], rel=1e-12)


def test_a_zero_denominator_gives_nan_and_bad_shapes_are_refused():
    assert math.isnan(abs(arx_frequency_response([1.0, 0.5], 1, 1, 0.0)))   # A(1) = 1 − 1 = 0
    with pytest.raises(ValueError, match='n \\+ m coefficients'):
        arx_frequency_response([1.0, 2.0, 3.0], 1, 1, 0.1)
    with pytest.raises(ValueError, match='m >= 1'):
        arx_frequency_response([1.0], 1, 0, 0.1)


def test_the_users_agree():
    theta, n, m, dt, f = [0.9, 0.1, 0.05], 1, 2, 0.05, 1.3
    h = arx_frequency_response(theta, n, m, 2 * np.pi * f * dt)
    assert model_frequency_response(theta, n, m, [f], dt)[0] == h
    assert model_error_at(theta, n, m, h, f, dt) == pytest.approx((1.0, 0.0), abs=1e-12)
    gain, phase = model_error_at(theta, n, m, 2 * h * np.exp(1j * np.pi / 6), f, dt)
    assert gain == pytest.approx(0.5) and phase == pytest.approx(-30.0)
