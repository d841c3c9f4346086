"""PDC pole guard: the cheap sufficient stability tests in front of the Schur–Cohn step-down
(anc_control.poles.poles_inside) never change its decision, and they are what a converged
duct model (n = 100) goes through."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anc_compose.simulate import simulate
from anc_control import poles
from anc_control.pdc import PlantDisturbanceCanceler
from anc_control.poles import pole_radius, poles_inside


def _c(a, radius):
    a = np.asarray(a, dtype=np.float64)
    return -a / radius ** np.arange(1, a.size + 1)


def _exact(a, radius):
    """The step-down alone (what poles_inside returned before the bounds)."""
    c = _c(a, radius)
    if not np.isfinite(c).all():
        return False
    return poles._schur_cohn_inside(c)


def _ar_from_roots(roots):
    """a_1..a_n with A(z) = z^n − a_1 z^(n−1) − … − a_n = Π (z − p_i)."""
    return -np.real(np.poly(roots))[1:]


@st.composite
def pole_sets(draw):
    """Real AR models from conjugate pole pairs and real poles, moduli in [0, 1.05]: stable,
    unstable and near-marginal ones, orders 1..100."""
    pairs = draw(st.integers(0, 50))
    reals = draw(st.integers(0 if pairs else 1, min(10, 100 - 2 * pairs)))
    rmax = draw(st.sampled_from([0.5, 0.9, 0.99, 0.999, 0.9999, 1.0005, 1.05]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    mod = rmax * rng.uniform(0.0, 1.0, pairs + reals) ** draw(st.sampled_from([0.05, 0.3, 1.0]))
    ang = rng.uniform(0.0, np.pi, pairs)
    roots = np.concatenate([mod[:pairs] * np.exp(1j * ang), mod[:pairs] * np.exp(-1j * ang),
                            mod[pairs:] * rng.choice([-1.0, 1.0], reals)])
    return _ar_from_roots(roots)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(a=pole_sets(), radius=st.sampled_from([0.9, 0.999, 1.0]))
def test_guarded_test_equals_the_exact_test_on_pole_sets(a, radius):
    got = poles_inside(a, radius)
    assert got == _exact(a, radius)
    if a.size <= 12:   # np.roots as a reference only where the roots are well conditioned
        r = pole_radius(a)
        if abs(r - radius) > 1e-3:
            assert got == (r < radius)


@settings(max_examples=300, deadline=None)
@given(n=st.integers(1, 100), scale=st.floats(1e-3, 3.0), decay=st.floats(0.0, 0.1),
       seed=st.integers(0, 2**32 - 1), radius=st.sampled_from([0.5, 0.9, 0.999, 1.0]))
def test_guarded_test_equals_the_exact_test_on_random_coefficients(n, scale, decay, seed, radius):
    """Coefficient vectors around the sum bound's edge (Σ|c_i| ≈ 1) and beyond it."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal(n) * np.exp(-decay * np.arange(n))
    a *= scale / np.abs(a).sum()
    assert poles_inside(a, radius) == _exact(a, radius)


def test_each_sufficient_test_accepts_and_neither_ever_rejects():
    # the sum bound: Σ|c| = 0.99 (roots all inside but not by much: max modulus < 1)
    a = np.full(40, 0.99 / 40)
    assert poles._sum_bound(_c(a, 1.0)) and poles_inside(a, 1.0)
    # the winding certificate: a resonant AR(40), 20 pole pairs at 0.95, Σ|c| ≈ 9
    ang = np.linspace(0.1, 3.0, 20)
    a = _ar_from_roots(np.r_[0.95 * np.exp(1j * ang), 0.95 * np.exp(-1j * ang)])
    c = _c(a, 1.0)
    assert np.abs(c).sum() > 5.0
    assert not poles._sum_bound(c)
    assert poles._winding_certificate(c) and poles_inside(a, 1.0)
    # a pole just outside: both cheap tests are inconclusive, the exact test says no
    a_bad = _ar_from_roots(np.r_[0.95 * np.exp(1j * ang[:-1]), 0.95 * np.exp(-1j * ang[:-1])].tolist()
                           + [1.001 * np.exp(0.5j), 1.001 * np.exp(-0.5j)])
    c_bad = _c(a_bad, 1.0)
    assert not poles._sum_bound(c_bad) and not poles._winding_certificate(c_bad)
    assert not poles_inside(a_bad, 1.0) and pole_radius(a_bad) == pytest.approx(1.001)
    # non-finite or overflowing coefficients: unstable, as before
    for a in ([np.nan, 0.0], [np.inf] * 20, [1e300] * 20):
        assert poles_inside(a, 0.999) is False


@pytest.fixture(scope='module')
def duct_model():
    """The PDC's RLS estimate after 6000 samples (2 s) of the duct experiment (n = m = 100), from
    the steady-state start (a resonant model the winding certificate accepts)."""
    res = simulate({'experiment': 'duct', 'controller': 'pdc', 'samples': 6000,
                    'plant': {'steady_start': True}}, with_reference=False)
    assert res.theta_final.size == 200
    return res.theta_final


def test_converged_duct_model_needs_no_eigenvalues(duct_model, monkeypatch):
    """The converged duct model is accepted without np.roots: by the winding certificate on
    the reference kernels, by the compiled test (scaling, sum bound and exact step-down in one
    call, cheaper than the certificate) otherwise."""
    from anc_core import kernels
    # built first: building a core binds the kernel names again (kernels.ready)
    pdc = PlantDisturbanceCanceler(n=100, m=100, fir_length=150, regressor='prewhitened')
    calls = {'exact': 0, 'cert': 0, 'compiled': 0}
    exact, cert = poles._schur_cohn_inside, poles._winding_certificate
    whole = kernels.poles_inside_scaled

    def counting_whole(a, scale):
        calls['compiled'] += 1
        return whole(a, scale)

    def counting_exact(c):
        calls['exact'] += 1
        return exact(c)

    def counting_cert(c):
        calls['cert'] += 1
        return cert(c)

    def no_roots(a):
        raise AssertionError('np.roots called for a stable model')

    monkeypatch.setattr(poles, '_schur_cohn_inside', counting_exact)
    monkeypatch.setattr(poles, '_winding_certificate', counting_cert)
    monkeypatch.setattr(poles, '_companion_roots', no_roots)
    monkeypatch.setattr(kernels, 'poles_inside_scaled', counting_whole)
    pdc.rls.theta[:] = duct_model
    pdc._guard(pdc.rls.theta)
    if kernels.active() == 'python':
        assert calls == {'exact': 0, 'cert': 1, 'compiled': 0}
    else:
        assert calls == {'exact': 0, 'cert': 0, 'compiled': 1}
    np.testing.assert_array_equal(pdc.theta_model, duct_model)   # accepted unchanged
    d = pdc.diagnostics()
    assert d['guard_checks'] == 1 and d['guard_actions'] == 0
    # and the exact test agrees
    monkeypatch.undo()
    assert _exact(duct_model[:100], 0.999) is True
    assert pole_radius(duct_model[:100]) < 0.999
