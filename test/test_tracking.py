"""The constant-trace RLS (anc_control.tracking): trace(P) fixed and P symmetric positive
definite over long runs, a slow parameter drift followed where the paper's RLS lags, a fixed
system identified, bad input refused or survived; the STR takes it by its `tracking` parameter
and is the paper's STR without it."""
import math

import numpy as np
import pytest

from anc_control.estimators import RLS
from anc_control.str import SelfTuningRegulator
from anc_control.tracking import ConstantTraceRLS, TrackingIdentifier, make_identifier


def _full(est) -> np.ndarray:
    return est.covariance()


def test_the_trace_stays_constant_and_P_symmetric_positive_definite_over_long_runs():
    """10⁵ updates at λ = 0.999 on a regressor that stops exciting most directions (a tone):
    the trace is the target after every update, P stays positive definite with every
    eigenvalue at least the floor, θ stays finite."""
    rng = np.random.default_rng(3)
    n = 6
    est = ConstantTraceRLS(n, trace=2.0, forgetting=0.999)
    c2 = est.floor * 2.0 / n
    k = np.arange(100_000 + n)
    u = np.sin(0.3 * k) + 1e-3 * rng.standard_normal(k.size)
    theta = np.array([0.5, -0.2, 0.1, 0.05, 0.0, 0.3])
    worst = 0.0
    for t in range(100_000):
        phi = u[t:t + n][::-1]
        est.update(phi, float(phi @ theta) + 1e-3 * rng.standard_normal())
        if t % 5000 == 0:
            worst = max(worst, abs(est.trace() - 2.0))
            ev = np.linalg.eigvalsh(_full(est))
            assert ev.min() >= c2 * (1 - 1e-9), t
    assert worst < 1e-12
    assert abs(est.trace() - 2.0) < 1e-12
    assert np.isfinite(est.theta).all() and est.skipped == 0 and est.resets == 0
    # the excited part of θ is identified: the prediction error is at the noise level
    phi = u[-n:][::-1]
    assert abs(est.predict(phi) - phi @ theta) < 0.02


def _drift_error(est, rng, n_samples=20000) -> float:
    """Mean |θ̂ − θ| over the last quarter of a run whose θ drifts by 30 % in its second half."""
    th0 = np.array([1.0, -0.5])
    errs = []
    for t in range(n_samples):
        frac = min(1.0, max(0.0, (t - n_samples / 2) / (n_samples / 4)))
        th = th0 * (1.0 + 0.3 * frac)
        phi = rng.standard_normal(2)
        est.update(phi, float(phi @ th) + 0.05 * rng.standard_normal())
        if t >= 3 * n_samples // 4:
            errs.append(np.linalg.norm(est.theta - th))
    return float(np.mean(errs))


def test_it_follows_a_slow_drift_that_the_papers_rls_lags():
    err_ct = _drift_error(ConstantTraceRLS(2, trace=0.05), np.random.default_rng(1))
    err_rls = _drift_error(RLS(2), np.random.default_rng(1))
    err_reset = _drift_error(RLS(2, reset_threshold=25.0), np.random.default_rng(1))
    assert err_ct < 0.03                       # within a few % of |θ| ≈ 1.1
    assert err_rls > 5 * err_ct and err_reset > 5 * err_ct


def test_identifies_a_fixed_system_like_the_rls():
    rng = np.random.default_rng(7)
    th = np.array([0.8, -0.3, 0.2])
    ct, rls = ConstantTraceRLS(3, trace=0.01), RLS(3)
    for _ in range(5000):
        phi = rng.standard_normal(3)
        y = float(phi @ th) + 0.01 * rng.standard_normal()
        ct.update(phi, y)
        rls.update(phi, y)
    assert np.allclose(ct.theta, th, atol=5e-3)
    assert np.allclose(rls.theta, th, atol=5e-3)


def test_bad_input_is_refused_or_survived():
    est = ConstantTraceRLS(3, trace=1.0)
    est.update(np.ones(3), 1.0)
    th, P = est.theta.copy(), _full(est).copy()
    for phi, y in ((np.array([np.nan, 0.0, 0.0]), 1.0), (np.ones(3), math.inf)):
        with pytest.raises(ValueError, match='non-finite'):
            est.update(phi, y)
        assert np.array_equal(est.theta, th) and np.array_equal(_full(est), P)
    with pytest.raises(ValueError, match='shape'):
        est.update(np.ones(4), 0.0)
    est.update(np.full(3, 1e300), 1e300)        # overflow: skipped or θ put back, never inf
    est.update(np.array([1e200, 0.0, 0.0]), 0.0)
    assert np.isfinite(est.theta).all() and np.isfinite(_full(est)).all()
    assert est.trace() == pytest.approx(1.0)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match='trace must be'):
            ConstantTraceRLS(3, trace=bad)


def test_a_change_detector_reset_makes_P_isotropic_with_the_same_trace():
    rng = np.random.default_rng(2)
    est = ConstantTraceRLS(2, trace=0.5, reset_threshold=25.0)
    for t in range(3000):
        phi = rng.standard_normal(2)
        th = np.array([1.0, 0.0]) if t < 2000 else np.array([-1.0, 2.0])   # a jump
        est.update(phi, float(phi @ th) + 0.01 * rng.standard_normal())
    assert est.change_resets >= 1
    assert np.allclose(est.theta, [-1.0, 2.0], atol=0.02)
    assert est.trace() == pytest.approx(0.5)


def test_it_has_the_interface_of_the_rls():
    rls, ct = RLS(4), ConstantTraceRLS(4, trace=1.0)
    for name in ('update', 'predict', 'reset', 'trace', 'covariance', 'set_resetting', 'theta',
                 'P', 'n', 'delta', 'forgetting', 'trace_max', 'reset_threshold', 'reset_value',
                 'windup_events', 'skipped', 'resets', 'change_resets'):
        assert hasattr(rls, name) and hasattr(ct, name), name
    ct.update(np.ones(4), 2.0)
    ct.reset()
    assert np.array_equal(ct.theta, np.zeros(4)) and np.array_equal(_full(ct), np.eye(4) * 1000.0)


def test_the_str_takes_it_by_parameter_and_is_the_papers_without_it():
    plain = SelfTuningRegulator(n=2, m=3)
    assert type(plain.identifier.estimator) is RLS
    assert plain.settings['tracking'] == 'reset' and plain.settings['trace'] is None
    ct = SelfTuningRegulator(n=2, m=3, tracking='constant_trace', trace=0.5)
    assert isinstance(ct.identifier, TrackingIdentifier)
    assert isinstance(ct.identifier.estimator, ConstantTraceRLS)
    rng = np.random.default_rng(0)
    u_prev = 0.0
    for _ in range(200):
        u_prev = ct.step(rng.standard_normal(), u_prev=u_prev)
    assert ct.identifier.estimator.trace() == pytest.approx(0.5)
    assert ct.configure(n=3)                     # a re-size keeps the tracking estimator
    assert isinstance(ct.identifier.estimator, ConstantTraceRLS)
    ct.configure(forgetting=0.99, reset_threshold=25.0)
    assert ct.identifier.estimator.forgetting == 0.99
    assert ct.identifier.estimator.reset_threshold == 25.0
    with pytest.raises(ValueError, match='tracking is fixed at start'):
        ct.configure(tracking='reset')
    with pytest.raises(ValueError, match='tracking must be one of'):
        SelfTuningRegulator(tracking='kalman')
    with pytest.raises(ValueError, match='trace must be'):
        SelfTuningRegulator(tracking='constant_trace', trace=-1.0)
    # the constant trace is the RLS's: refused with the projection estimator, at construction
    # and as a live change (which then changes nothing)
    with pytest.raises(ValueError, match='constant_trace needs estimator: rls'):
        SelfTuningRegulator(tracking='constant_trace', estimator='projection')
    before = ct.settings
    with pytest.raises(ValueError, match='constant_trace needs estimator: rls'):
        ct.configure(estimator='projection')
    assert ct.settings == before and isinstance(ct.identifier.estimator, ConstantTraceRLS)
    # tracking 'reset' is the plain identifier: the same outputs, bit for bit
    a, b = SelfTuningRegulator(n=2, m=3), SelfTuningRegulator(n=2, m=3, tracking='reset')
    ys = rng.standard_normal(300)
    assert np.array_equal(a.run(ys), b.run(ys))
    assert type(make_identifier('reset', None, n=2, m=3)) is not TrackingIdentifier
