"""RLS / projection estimators and the ARX regressor bookkeeping (issue 3, items 1–2)."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from anc_control.armax import ArxIdentifier, ArxModel, arx_polynomials, arx_response
from anc_control.estimators import RESET_THRESHOLD_RECOMMENDED, RLS, Projection, make_estimator

# a stable ARX system, n = 2, m = 3: poles 0.75 ± 0.37j, zeros of B inside the unit circle
THETA = np.array([1.5, -0.7, 1.0, 0.5, 0.2])
N_, M_ = 2, 3


def arx_data(theta, n, m, samples, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(samples)
    y = arx_response(theta, n, m, u) + noise * rng.standard_normal(samples)
    return y, u


def identify(ident, y, u):
    errs = np.empty(y.size)
    for k in range(y.size):
        errs[k] = ident.update(y[k], u[k - 1] if k else 0.0)
    return errs


# -- reference implementation (textbook eqs 4–5 with forgetting, full matrices) -------------

def rls_reference(phis, ys, delta, lam):
    p = phis.shape[1]
    theta = np.zeros(p)
    P = delta * np.eye(p)
    for phi, y in zip(phis, ys, strict=True):
        Pphi = P @ phi
        den = lam + phi @ Pphi
        theta = theta + Pphi * (y - phi @ theta) / den
        P = (P - np.outer(Pphi, Pphi) / den) / lam
    return theta, P


@settings(max_examples=60, deadline=None)
@given(p=st.integers(1, 12), samples=st.integers(1, 80), seed=st.integers(0, 2**32 - 1),
       lam=st.floats(0.9, 1.0), delta=st.floats(0.1, 1e4), scale=st.floats(1e-2, 1e2))
def test_rls_fast_path_matches_numpy_reference(p, samples, seed, lam, delta, scale):
    # The covariance update P − PφφᵀP/(λ + φᵀPφ) cancels digits: any float64 RLS carries a
    # relative error ~ ε·δ·‖φ‖² per step, so both implementations agree to 1e-9 only where
    # δ·p·scale² ≲ 1e5 (δ = 1000 with unit-scale regressors, the suite's setting, is inside).
    assume(delta * p * scale ** 2 <= 1e5)
    rng = np.random.default_rng(seed)
    phis = scale * rng.standard_normal((samples, p))
    ys = scale * rng.standard_normal(samples)
    rls = RLS(p, delta=delta, forgetting=lam, trace_max=math.inf)
    for phi, y in zip(phis, ys, strict=True):
        rls.update(phi, y)
    theta_ref, P_ref = rls_reference(phis, ys, delta, lam)
    tscale = max(1.0, np.abs(theta_ref).max())
    pscale = max(1.0, np.abs(P_ref).max())
    np.testing.assert_allclose(rls.theta, theta_ref, rtol=0, atol=1e-9 * tscale)
    np.testing.assert_allclose(rls.covariance(), P_ref, rtol=0, atol=1e-9 * pscale)


def test_rls_recovers_noise_free_arx_to_1e8():
    y, u = arx_data(THETA, N_, M_, 3000, seed=1)
    ident = ArxIdentifier(N_, M_, algorithm='rls', delta=1e6)
    errs = identify(ident, y, u)
    np.testing.assert_allclose(ident.theta, THETA, rtol=0, atol=1e-8)
    assert np.abs(errs[-100:]).max() < 1e-7


def test_rls_with_forgetting_tracks_parameter_jump():
    theta2 = np.array([1.2, -0.5, 0.6, -0.3, 0.1])
    y1, u1 = arx_data(THETA, N_, M_, 1500, seed=2)
    ident = ArxIdentifier(N_, M_, delta=1e6, forgetting=0.98)
    identify(ident, y1, u1)
    np.testing.assert_allclose(ident.theta, THETA, atol=1e-8)
    # continue with the jumped system from the same state: simulate it with matching history
    rng = np.random.default_rng(3)
    u2 = rng.standard_normal(1500)
    u = np.concatenate((u1, u2))
    y = y1.tolist()
    for k in range(1500, 3000):
        y.append(sum(theta2[i] * y[k - 1 - i] for i in range(N_))
                 + sum(theta2[N_ + j] * u[k - 1 - j] for j in range(M_)))
    for k in range(1500, 3000):
        ident.update(y[k], u[k - 1])
    np.testing.assert_allclose(ident.theta, theta2, atol=1e-6)
    # the paper's λ = 1 does not track: it keeps a visible bias after the same time
    frozen = ArxIdentifier(N_, M_, delta=1e6, forgetting=1.0)
    for k in range(3000):
        frozen.update(y[k], u[k - 1] if k else 0.0)
    assert np.abs(frozen.theta - theta2).max() > 1e-2


def test_trace_guard_caps_windup_without_excitation():
    p = 4
    phi = np.array([1.0, 0.0, 0.0, 0.0])          # excites one direction only
    guarded = RLS(p, delta=10.0, forgetting=0.98, trace_max=1e4)
    free = RLS(p, delta=10.0, forgetting=0.98, trace_max=math.inf)
    for _ in range(2000):
        guarded.update(phi, 0.5)
        free.update(phi, 0.5)
    assert free.trace() > 1e15                      # λ^(−t) blow-up without the guard
    assert guarded.trace() <= 1e4 * (1 + 1e-12)
    assert guarded.windup_events > 1000
    assert np.isfinite(guarded.covariance()).all()
    # the excited direction still converges (the uniform rescaling slows it to ~1/t there)
    assert guarded.theta[0] == pytest.approx(0.5, abs=1e-6)
    # the guarded estimator still identifies once excitation returns
    rng = np.random.default_rng(0)
    true = np.array([0.3, -0.2, 0.7, 0.1])
    for _ in range(1500):         # the stale θ0 = 0.5 is forgotten at the rate λ^t
        ph = rng.standard_normal(p)
        guarded.update(ph, ph @ true)
    np.testing.assert_allclose(guarded.theta, true, atol=1e-8)


def test_trace_guard_default_active():
    rls = RLS(3, delta=1.0, forgetting=0.95)
    for _ in range(3000):
        rls.update(np.zeros(3), 0.0)
    assert rls.trace() <= rls.trace_max * (1 + 1e-12)
    assert rls.windup_events > 0


def test_projection_converges():
    y, u = arx_data(THETA, N_, M_, 20000, seed=4)
    ident = ArxIdentifier(N_, M_, algorithm='projection', eta=0.5)
    errs = identify(ident, y, u)
    np.testing.assert_allclose(ident.theta, THETA, atol=1e-6)
    assert np.abs(errs[-200:]).max() < 1e-5
    assert np.abs(errs[:200]).max() > 0.1


def test_projection_a_posteriori_error_contracts():
    rng = np.random.default_rng(5)
    est = Projection(6, eta=1.0, c=1.0)
    for _ in range(50):
        phi = rng.standard_normal(6)
        y = rng.standard_normal()
        before = y - phi @ est.theta
        est.update(phi, y)
        after = y - phi @ est.theta
        assert abs(after) <= abs(before) * (1 - (phi @ phi) / (1 + phi @ phi)) + 1e-12


def test_rls_noisy_is_consistent():
    y, u = arx_data(THETA, N_, M_, 20000, seed=6, noise=0.0)
    rng = np.random.default_rng(7)
    # equation-error noise keeps least squares unbiased: y(t) = φᵀθ + e(t)
    e = 0.05 * rng.standard_normal(y.size)
    b, a = arx_polynomials(THETA, N_, M_)
    from scipy.signal import lfilter
    y = lfilter(b, a, u) + lfilter([1.0], a, e)
    ident = ArxIdentifier(N_, M_, delta=100.0)
    identify(ident, y, u)
    np.testing.assert_allclose(ident.theta, THETA, atol=0.01)


# -- ARX bookkeeping ------------------------------------------------------------------------

def test_arx_model_regressor_order_and_wraparound():
    mdl = ArxModel(3, 2)
    for t in range(1, 8):
        mdl.push(10.0 * t, -float(t))
    np.testing.assert_array_equal(mdl.regressor(), [70, 60, 50, -7, -6])
    np.testing.assert_array_equal(mdl.y_history, [70, 60, 50])
    with pytest.raises(ValueError):
        mdl.y_history[0] = 1.0
    mdl.reset()
    assert not mdl.regressor().any()


def test_arx_model_step_equals_lfilter_response():
    theta = THETA
    u = np.random.default_rng(8).standard_normal(200)
    mdl = ArxModel(N_, M_)
    y = np.empty(u.size)
    for t in range(u.size):
        y[t] = mdl.step(theta, u[t - 1] if t else 0.0)
    np.testing.assert_allclose(y, arx_response(theta, N_, M_, u), rtol=0, atol=1e-12)


def test_identifier_histories_after_update():
    ident = ArxIdentifier(2, 3)
    for y, u in ([(1.0, 0.0), (2.0, 10.0), (3.0, 20.0), (4.0, 30.0)]):
        ident.update(y, u)
    # after update at k=3: y(3), y(2) and u(2), u(1), u(0)
    np.testing.assert_array_equal(ident.model.y_history, [4.0, 3.0])
    np.testing.assert_array_equal(ident.model.u_history, [30.0, 20.0, 10.0])
    assert ident.predict(5.0) == pytest.approx(
        ident.theta @ np.array([4.0, 3.0, 5.0, 30.0, 20.0]))


def test_identifier_update_uses_phi_k_minus_1():
    """Same numbers as feeding the raw estimator with φ(k−1), y(k) by hand."""
    y, u = arx_data(THETA, N_, M_, 300, seed=9)
    ident = ArxIdentifier(N_, M_, delta=50.0)
    est = RLS(N_ + M_, delta=50.0)
    for k in range(y.size):
        phi = np.array([y[k - 1 - i] if k - 1 - i >= 0 else 0.0 for i in range(N_)]
                       + [u[k - 1 - j] if k - 1 - j >= 0 else 0.0 for j in range(M_)])
        e1 = est.update(phi, y[k])
        e2 = ident.update(y[k], u[k - 1] if k else 0.0)
        assert e1 == e2
    np.testing.assert_array_equal(est.theta, ident.theta)


def test_identifier_non_finite_sample_leaves_state():
    y, u = arx_data(THETA, N_, M_, 200, seed=10)
    ident = ArxIdentifier(N_, M_, delta=1e6)
    identify(ident, y, u)
    th, P = ident.theta, ident.estimator.covariance()
    expected = ident.predict(u[-1])                  # what the model says y(200) is
    assert math.isnan(ident.update(float('nan'), u[-1]))
    np.testing.assert_array_equal(ident.theta, th)
    np.testing.assert_array_equal(ident.estimator.covariance(), P)
    # the NaN was replaced by the prediction, so the histories stay finite and aligned in time
    assert ident.model.y_history[0] == pytest.approx(expected, abs=1e-12)
    assert np.isfinite(ident.model.regressor()).all()
    ident.update(1.0, float('inf'))
    assert ident.model.u_history[0] == 0.0
    d = ident.diagnostics()
    assert (d['bad_samples'], d['bad_inputs'], d['updates']) == (1, 1, 201)


def test_identifier_configure():
    ident = ArxIdentifier(2, 2, delta=10.0)
    y, u = arx_data(np.array([0.5, -0.1, 1.0, 0.2]), 2, 2, 100)
    identify(ident, y, u)
    th = ident.theta
    assert ident.configure(forgetting=0.99) is False
    np.testing.assert_array_equal(ident.theta, th)
    assert ident.estimator.forgetting == 0.99
    assert ident.configure(delta=5.0) is False           # covariance reset, θ kept
    np.testing.assert_array_equal(ident.estimator.covariance(), 5.0 * np.eye(4))
    np.testing.assert_array_equal(ident.theta, th)
    with pytest.raises(ValueError, match='forgetting'):
        ident.configure(n=4, forgetting=1.5)             # nothing applied
    assert ident.n == 2 and ident.estimator.forgetting == 0.99
    assert ident.configure(n=4) is True
    assert ident.theta.shape == (6,) and not ident.theta.any()
    assert ident.configure(algorithm='projection', eta=0.3) is True
    assert isinstance(ident.estimator, Projection) and ident.estimator.eta == 0.3
    assert ident.configure(eta=0.1) is False and ident.estimator.eta == 0.1


@pytest.mark.parametrize('kwargs, name', [
    ({'n': 0}, 'n'), ({'m': -1}, 'm'), ({'n': 2.0}, 'n'), ({'m': True}, 'm'),
    ({'algorithm': 'lms'}, 'algorithm'), ({'delta': 0.0}, 'delta'), ({'delta': -1.0}, 'delta'),
    ({'delta': math.inf}, 'delta'), ({'forgetting': 0.0}, 'forgetting'),
    ({'forgetting': 1.01}, 'forgetting'), ({'eta': 0.0}, 'eta'), ({'eta': 2.0}, 'eta'),
    ({'c': 0.0}, 'c'), ({'trace_max': -1.0}, 'trace_max'), ({'delta': 'x'}, 'delta'),
])
def test_identifier_invalid_settings(kwargs, name):
    args = {'n': 2, 'm': 2, **kwargs}
    with pytest.raises(ValueError, match=name):
        ArxIdentifier(**args)


@pytest.mark.parametrize('factory, name', [
    (lambda: RLS(0), 'n_params'), (lambda: RLS(3, delta=0.0), 'delta'),
    (lambda: RLS(3, forgetting=0.0), 'forgetting'), (lambda: RLS(3, trace_max=0.0), 'trace_max'),
    (lambda: Projection(3, eta=2.5), 'eta'), (lambda: Projection(3, c=-1.0), 'c'),
    (lambda: make_estimator('kalman', 3), 'algorithm'),
])
def test_estimator_invalid_settings(factory, name):
    with pytest.raises(ValueError, match=name):
        factory()


@pytest.mark.parametrize('est', [RLS(3), Projection(3)])
def test_estimators_reject_non_finite_and_keep_state(est):
    est.update(np.array([1.0, 2.0, 3.0]), 1.0)
    th = est.theta.copy()
    with pytest.raises(ValueError):
        est.update(np.array([1.0, np.nan, 0.0]), 1.0)
    with pytest.raises(ValueError):
        est.update(np.array([1.0, 0.0, 0.0]), np.inf)
    with pytest.raises(ValueError):
        est.update(np.zeros(2), 1.0)
    np.testing.assert_array_equal(est.theta, th)


@settings(max_examples=40, deadline=None)
@given(p=st.integers(1, 30), samples=st.integers(1, 80), seed=st.integers(0, 2**32 - 1),
       eta=st.floats(0.01, 1.99), c=st.floats(0.01, 10.0))
def test_projection_matches_numpy_reference(p, samples, seed, eta, c):
    rng = np.random.default_rng(seed)
    phis = rng.standard_normal((samples, p))
    ys = rng.standard_normal(samples)
    est = Projection(p, eta=eta, c=c)
    theta = np.zeros(p)
    for phi, y in zip(phis, ys, strict=True):
        est.update(phi, y)
        theta = theta + eta * phi * (y - phi @ theta) / (c + phi @ phi)
    np.testing.assert_allclose(est.theta, theta, rtol=0, atol=1e-9 * max(1.0, np.abs(theta).max()))


# ---------------------------------------------------------------- overflow and extreme settings
@pytest.mark.parametrize('make', [lambda: RLS(3, delta=1e6), lambda: Projection(3)])
def test_finite_data_never_raise_and_keep_theta_finite(make):
    """Finite but absurd φ, y (up to 1e300): never a ValueError, θ (and P) stay finite; what
    overflows is skipped or resets the covariance, counted."""
    est = make()
    rng = np.random.default_rng(1)
    for _ in range(300):
        scale = 10.0 ** rng.integers(-300, 301)
        phi = rng.standard_normal(3) * scale
        est.update(phi, float(rng.standard_normal() * 10.0 ** rng.integers(-300, 301)))
        assert np.isfinite(est.theta).all()
        if isinstance(est, RLS):
            assert np.isfinite(est.P).all() and est.trace() > 0.0
    assert est.skipped + getattr(est, 'resets', 0) > 0


def test_rls_theta_overflow_restores_theta_and_resets_p():
    est = RLS(2, delta=10.0)
    est.theta[:] = [1e308, -1e308]
    before = est.theta.copy()
    est.update(np.array([1e-300, 1e-300]), 1e300)   # the step overflows θ
    np.testing.assert_array_equal(est.theta, before)
    np.testing.assert_array_equal(est.P, 10.0 * np.eye(2))
    assert est.resets == 1


@pytest.mark.parametrize('lam, trace_max', [(5e-324, None), (1e-300, None), (5e-324, math.inf),
                                            (0.5, None)])
def test_rls_tiny_forgetting_stays_finite_and_alive(lam, trace_max):
    """λ at the bottom of (0, 1]: P/λ overflows each update; the trace guard (or, without one, a
    covariance reset) keeps P finite and positive, and θ still identifies the model."""
    rng = np.random.default_rng(2)
    theta_true = np.array([0.5, -0.3, 1.0])
    est = RLS(3, delta=100.0, forgetting=lam, trace_max=trace_max)
    for _ in range(500):
        phi = rng.standard_normal(3)
        est.update(phi, float(phi @ theta_true))
        assert np.isfinite(est.theta).all() and np.isfinite(est.P).all()
        assert 0.0 < est.trace() <= est.trace_max * (1 + 1e-12) or trace_max == math.inf
    np.testing.assert_allclose(est.theta, theta_true, atol=1e-6)
    if trace_max is None and lam < 1e-100:
        assert est.windup_events > 0     # the trace set directly, not inf·0 = NaN


def test_identifier_prediction_fill_is_finite():
    """A bad y replaced by a non-finite prediction pushes 0.0, so the next regressor is finite."""
    ident = ArxIdentifier(2, 2)
    ident.estimator.theta[:] = [1e308, 1e308, 0.0, 0.0]
    ident.model.push(1e10, 0.0)
    ident.model.push(1e10, 0.0)
    ident.update(math.nan, 0.0)
    assert np.isfinite(ident.model.regressor()).all()
    ident.update(1.0, 0.0)              # no ValueError
    assert np.isfinite(ident.theta).all()
    assert 'covariance_resets' in ident.diagnostics()


# -- tracking: covariance resetting on a detected change ----------------------------------------

THETA_JUMP = np.array([1.2, -0.5, 0.6, -0.3, 0.1])    # THETA after the jump (also stable)


def jumped_arx(samples, k_jump, seed=0, noise=0.01):
    """Equation-error ARX data y(k) = φ(k−1)ᵀθ + e(k), θ = THETA before ``k_jump`` and
    THETA_JUMP from it on (white e of standard deviation ``noise``)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(samples)
    e = noise * rng.standard_normal(samples)
    y = np.zeros(samples)
    for k in range(samples):
        th = THETA if k < k_jump else THETA_JUMP
        past_y = [y[k - 1 - i] if k - 1 - i >= 0 else 0.0 for i in range(N_)]
        past_u = [u[k - 1 - j] if k - 1 - j >= 0 else 0.0 for j in range(M_)]
        y[k] = th @ np.array(past_y + past_u) + e[k]
    return y, u


class TestCovarianceResetting:
    """RLS tracking by covariance resetting: off by default (the paper's algorithm, bit for bit),
    a parameter jump is detected and re-converged to, a stationary system is left alone."""

    K_JUMP = 2000
    AFTER = 100            # samples after the jump at which θ is compared

    def _error_after_jump(self, seed, **kw):
        y, u = jumped_arx(self.K_JUMP + self.AFTER, self.K_JUMP, seed=seed)
        ident = ArxIdentifier(N_, M_, delta=1e3, forgetting=1.0, **kw)
        identify(ident, y, u)
        return float(np.abs(ident.theta - THETA_JUMP).max()), ident.diagnostics()

    @pytest.mark.parametrize('seed', [0, 1, 2])
    def test_resetting_reconverges_after_a_jump_where_plain_rls_does_not(self, seed):
        """Measured (seeds 0–2, noise 0.01, 100 samples after the jump, max |θ − θ_new|):
        2.8e-3, 5.2e-3, 8.3e-3 with resetting at the recommended threshold, 0.73 … 0.75
        without (re-measure by calling ``_error_after_jump``)."""
        err_on, diag = self._error_after_jump(seed, reset_threshold=RESET_THRESHOLD_RECOMMENDED)
        err_off, diag_off = self._error_after_jump(seed)
        assert err_on < 0.02, err_on
        assert err_off > 0.5, err_off                 # the same bound fails without resetting
        assert diag['change_resets'] == 1 and diag['covariance_resets'] == 1
        assert diag_off['change_resets'] == 0

    def test_no_reset_on_a_stationary_system(self):
        for seed in range(3):
            y, u = jumped_arx(20_000, 10**9, seed=seed, noise=0.1)
            ident = ArxIdentifier(N_, M_, delta=1e3, reset_threshold=RESET_THRESHOLD_RECOMMENDED)
            identify(ident, y, u)
            assert ident.diagnostics()['change_resets'] == 0, seed
            np.testing.assert_allclose(ident.theta, THETA, atol=0.02)

    def test_off_is_the_plain_algorithm_bit_for_bit(self):
        y, u = jumped_arx(600, 300, seed=4)
        a = ArxIdentifier(N_, M_, delta=1e3)
        b = ArxIdentifier(N_, M_, delta=1e3, reset_threshold=0.0, reset_value=7.0)
        identify(a, y, u)
        identify(b, y, u)
        np.testing.assert_array_equal(a.theta, b.theta)
        np.testing.assert_array_equal(a.estimator.P, b.estimator.P)

    def test_hold_off_and_reset_value(self):
        """A threshold that every error exceeds: resets n+m+1 updates apart (the hold-off),
        the first after 2(n+m) updates (a fresh estimate's first n+m errors are no
        predictions); P ← reset_value·I before the update."""
        p = 4
        rls = RLS(p, delta=10.0, reset_threshold=1e-300, reset_value=3.0)
        rng = np.random.default_rng(0)
        at = []
        for k in range(60):
            before = rls.change_resets
            rls.update(rng.standard_normal(p), 1e6 * rng.standard_normal())
            if rls.change_resets > before:
                at.append(k)
        assert at[0] == 2 * p and np.all(np.diff(at) == p + 1), at
        assert rls.resets == rls.change_resets == len(at)
        rls = RLS(p, delta=10.0, reset_threshold=1e-300, reset_value=3.0)
        for _ in range(2 * p):
            rls.update(rng.standard_normal(p), rng.standard_normal())
        phi = rng.standard_normal(p)
        pphi = 3.0 * phi
        want = 3.0 * np.eye(p) - np.outer(pphi, pphi) / (1.0 + phi @ pphi)
        rls.update(phi, 1e6)
        assert rls.change_resets == 1
        np.testing.assert_allclose(rls.covariance(), want, rtol=1e-12, atol=1e-12)

    def test_reset_value_unset_is_delta(self):
        rls = RLS(2, delta=5.0, reset_threshold=1e-300)
        rng = np.random.default_rng(1)
        while not rls.change_resets:
            rls.update(rng.standard_normal(2), 1e6 * rng.standard_normal())
        assert rls.trace() <= 2 * 5.0

    def test_live_configuration_keeps_the_estimate(self):
        ident = ArxIdentifier(N_, M_, delta=1e3)
        y, u = jumped_arx(200, 10**9)
        identify(ident, y, u)
        th, P = ident.theta, ident.estimator.P.copy()
        assert ident.configure(reset_threshold=25.0, reset_value=100.0) is False
        np.testing.assert_array_equal(ident.theta, th)
        np.testing.assert_array_equal(ident.estimator.P, P)
        assert ident.estimator.reset_threshold == 25.0 and ident.estimator.reset_value == 100.0
        assert ident.settings['reset_threshold'] == 25.0

    @pytest.mark.parametrize('kw, name', [
        ({'reset_threshold': -1.0}, 'reset_threshold'), ({'reset_threshold': math.nan},
                                                         'reset_threshold'),
        ({'reset_threshold': math.inf}, 'reset_threshold'), ({'reset_value': 0.0}, 'reset_value'),
        ({'reset_value': -2.0}, 'reset_value'), ({'reset_value': math.inf}, 'reset_value'),
    ])
    def test_invalid_settings_name_the_parameter(self, kw, name):
        with pytest.raises(ValueError, match=name):
            ArxIdentifier(N_, M_, **kw)
        with pytest.raises(ValueError, match=name):
            RLS(3, **kw)
        ident = ArxIdentifier(N_, M_)
        with pytest.raises(ValueError, match=name):
            ident.configure(**kw)
        assert ident.settings['reset_threshold'] == 0.0

    def test_projection_ignores_the_resetting_settings(self):
        ident = ArxIdentifier(N_, M_, algorithm='projection', reset_threshold=25.0)
        y, u = jumped_arx(300, 150)
        identify(ident, y, u)
        assert ident.diagnostics()['change_resets'] == 0
