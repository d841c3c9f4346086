"""The duct's reference microphone (plant/x): an upstream microphone that hears the primary
speaker and, with ``reference_feedback``, the secondary speaker too (x = x_p + F[u] + noise, by
superposition in the waveguide); its noise is its own stream, so y and d do not depend on any
reference setting."""
import math

import numpy as np
import pytest

from anc_plants import make_plant

N = 3000


def _run(u, **kw):
    p = make_plant('duct', seed=4, **kw)
    y, d, x = [p.reset()], [p.d], [p.x]
    for v in u[:-1]:
        y.append(p.step(v))
        d.append(p.d)
        x.append(p.x)
    return p, np.array(y), np.array(d), np.array(x)


@pytest.fixture(scope='module')
def u():
    return 0.5 * np.random.default_rng(9).standard_normal(N)


def test_reference_is_the_primary_part_plus_the_feedback_path(u):
    """x(k) = Σ h_ref(i) w(k−i) + Σ f(i) u(k−i) exactly (noise off): h_ref the primary drive →
    reference microphone, f the secondary speaker → reference microphone."""
    p, _, _, x = _run(u, reference_noise_std=0.0, steady_start=True)   # w from k = −∞
    taps = 4000                                  # the reflections have died out (0.45 per round trip)
    h = p.primary_impulse_response(taps, at='reference')
    f = p.feedback_impulse_response(taps)
    pp = p.params
    k = np.arange(-taps, N)
    w = pp['disturbance_amplitude'] * np.sin(2 * math.pi * pp['disturbance_frequency_hz'] * k * p.dt
                                             + pp['disturbance_phase'])
    xp = np.convolve(w, h)[taps:taps + N]
    xf = np.convolve(u, f)[:N]
    np.testing.assert_allclose(x, xp + xf, rtol=0, atol=1e-9 * np.abs(x).max())
    # the feedback is a real part of x: a 0.5 V white u gives 0.16 of the primary's rms
    # (H2 norm of f 0.25 V/V); the ~1.2 V cancelling tone at 120 Hz gives ≈ 0.6 of it
    assert np.std(xf) > 0.1 * np.std(xp)


def test_feedback_path_delay_is_the_travel_time_and_switches_off(u):
    p = make_plant('duct')
    f = p.feedback_impulse_response(200)
    gap = p.params['secondary_node'] - p.params['reference_node']     # 12 sections
    first = int(np.flatnonzero(np.abs(f) > 1e-12)[0])
    assert first == gap + 1                      # + the sample of the ZOH/speaker chain
    assert not make_plant('duct', reference_feedback=False).feedback_impulse_response(200).any()
    # feedback off: x does not depend on u at all
    _, _, _, x0 = _run(np.zeros(N), reference_feedback=False)
    _, _, _, x1 = _run(u, reference_feedback=False)
    assert np.array_equal(x0, x1)
    _, _, _, x2 = _run(u)
    assert np.abs(x2 - x1).max() > 0.1


def test_y_and_d_are_bit_identical_for_every_reference_setting(u):
    _, y0, d0, x0 = _run(u, reference_sensor='tachometer')
    for kw in ({}, {'reference_feedback': False}, {'reference_node': 20, 'reference_noise_std': 0.3},
               {'reference_sensitivity_v_per_pa': 2.0}):
        _, y, d, x = _run(u, **kw)
        assert np.array_equal(y, y0) and np.array_equal(d, d0), kw
        assert not np.array_equal(x, x0)


def test_reference_noise_is_its_own_seeded_stream(u):
    _, _, _, x0 = _run(u, reference_noise_std=0.0)
    _, _, _, x1 = _run(u, reference_noise_std=0.05)
    _, _, _, x2 = _run(u, reference_noise_std=0.05)
    assert np.array_equal(x1, x2)
    assert np.std(x1 - x0) == pytest.approx(0.05, rel=0.1)


def test_reference_parameters_are_checked():
    with pytest.raises(ValueError, match='reference_node'):
        make_plant('duct', reference_node=23)
    with pytest.raises(ValueError, match='reference_sensor'):
        make_plant('duct', reference_sensor='laser')
    with pytest.raises(ValueError, match='reference_sensitivity_v_per_pa'):
        make_plant('duct', reference_sensitivity_v_per_pa=0.0)
    with pytest.raises(ValueError, match='at must be'):
        make_plant('duct').primary_impulse_response(10, at='speaker')
    spec = make_plant('duct').param_specs()
    assert spec['reference_noise_std'].unit == 'V' and spec['reference_node'].unit == 'node'
