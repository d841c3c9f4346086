"""ArxIdentifier y_limit: a non-finite or implausible y is a bad sample exactly as in the STR
(θ, P untouched, counted, the prediction fills the output history); implausible inputs are
replaced by 0 like non-finite ones."""
import math

import numpy as np
import pytest

from anc_control import armax
from anc_control import str as str_core
from anc_control.armax import ArxIdentifier
from anc_control.str import SelfTuningRegulator

THETA = np.array([0.6, -0.2, 1.0, 0.4])    # y(k) = 0.6 y(k−1) − 0.2 y(k−2) + u(k−1) + 0.4 u(k−2)
BAD_AT = (150, 400, 401, 700)


def _data(n_samples=1500, seed=3, noise=1e-3):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n_samples)
    y = np.zeros(n_samples)
    for k in range(n_samples):
        y[k] = (THETA[0] * (y[k - 1] if k >= 1 else 0.0) + THETA[1] * (y[k - 2] if k >= 2 else 0.0)
                + THETA[2] * (u[k - 1] if k >= 1 else 0.0) + THETA[3] * (u[k - 2] if k >= 2 else 0.0)
                + noise * rng.standard_normal())
    return y, u


def _run(ident, y, u):
    for k in range(y.size):
        ident.update(y[k], u[k - 1] if k else 0.0)


@pytest.mark.parametrize('bad', [1e300, -1e300, math.nan, 2e12])
def test_bad_sample_leaves_theta_and_p_and_is_counted(bad):
    y, u = _data(300)
    ident = ArxIdentifier(2, 2, delta=1e3)
    _run(ident, y[:200], u)
    th, P = ident.theta, ident.estimator.covariance()
    expected = ident.predict(u[199])                # the model's y(200): fills the history
    d0 = ident.diagnostics()
    assert math.isnan(ident.update(bad, u[199]))
    np.testing.assert_array_equal(ident.theta, th)
    np.testing.assert_array_equal(ident.estimator.covariance(), P)
    assert ident.model.y_history[0] == pytest.approx(expected, abs=1e-12)
    d = ident.diagnostics()
    assert d['bad_samples'] == d0['bad_samples'] + 1 and d['updates'] == d0['updates']
    # observe() (the split form's path) treats it the same way
    ident.observe(bad, u[200])
    np.testing.assert_array_equal(ident.theta, th)
    assert ident.diagnostics()['bad_samples'] == d0['bad_samples'] + 2
    assert np.isfinite(ident.model.regressor()).all()


def test_identification_converges_after_bad_samples_and_1e300_equals_nan():
    y, u = _data()
    runs = {}
    for bad in (1e300, math.nan):
        yb = y.copy()
        yb[list(BAD_AT)] = bad
        ident = ArxIdentifier(2, 2, delta=1e3)
        _run(ident, yb, u)
        assert ident.diagnostics()['bad_samples'] == len(BAD_AT)
        assert ident.diagnostics()['updates'] == y.size - len(BAD_AT)
        np.testing.assert_allclose(ident.theta, THETA, atol=5e-3)
        runs[bad] = ident.theta
    np.testing.assert_array_equal(runs[1e300], runs[math.nan])   # 1e300 is exactly a NaN


def test_without_the_limit_1e300_poisons_theta():
    """The default limit is what keeps the estimate: with y_limit = inf a 1e300 is used."""
    y, u = _data(600)
    y[300] = 1e300
    ident = ArxIdentifier(2, 2, delta=1e3, y_limit=math.inf)
    _run(ident, y, u)
    assert ident.diagnostics()['bad_samples'] == 0
    assert not np.allclose(ident.theta, THETA, atol=0.05)


def test_history_policy_matches_the_str():
    """The STR's internal identifier and a stand-alone one fed the same y, u_prev (with 1e300
    and NaN samples) hold bit-identical θ and histories."""
    y, _ = _data(800)
    y[[100, 300, 301]] = [1e300, math.nan, -1e300]
    reg = SelfTuningRegulator(n=2, m=2, beta1_min=0.1, u_min=-5.0, u_max=5.0)
    ident = ArxIdentifier(2, 2)
    rng = np.random.default_rng(1)
    u_prev = 0.0
    for k in range(y.size):
        reg.step(y[k], u_prev=u_prev)
        ident.update(y[k], u_prev)
        u_prev = float(rng.uniform(-1, 1))      # an applied u other than the law's
    np.testing.assert_array_equal(reg.theta, ident.theta)
    np.testing.assert_array_equal(reg.identifier.model.y_history, ident.model.y_history)
    assert reg.diagnostics()['bad_samples'] == ident.diagnostics()['bad_samples'] == 3


def test_implausible_input_is_replaced_by_zero_and_counted():
    ident = ArxIdentifier(2, 2, y_limit=100.0)
    ident.update(1.0, 500.0)
    ident.update(1.0, -math.inf)
    ident.update(1.0, 100.0)                    # at the limit: plausible
    np.testing.assert_array_equal(ident.model.u_history, [100.0, 0.0])
    assert ident.diagnostics()['bad_inputs'] == 2


def test_y_limit_default_setting_and_validation():
    assert armax.Y_LIMIT == str_core.STR_SCHEMA['y_limit'].default == 1e12
    assert ArxIdentifier(2, 2).y_limit == SelfTuningRegulator().y_limit
    ident = ArxIdentifier(2, 2)
    assert ident.settings['y_limit'] == 1e12
    for bad in (0.0, -1.0, math.nan, 'x', True, None):
        with pytest.raises(ValueError, match='y_limit'):
            ArxIdentifier(2, 2, y_limit=bad)
        with pytest.raises(ValueError, match='y_limit'):
            ident.configure(y_limit=bad, forgetting=0.9)
    assert ident.y_limit == 1e12 and ident.estimator.forgetting == 1.0   # nothing applied
    assert ident.configure(y_limit=10.0) is False                         # no reset
    assert ident.y_limit == 10.0
    ident.update(11.0, 0.0)
    ident.update(-10.0, 0.0)
    assert ident.diagnostics()['bad_samples'] == 1 and ident.diagnostics()['updates'] == 1
    assert ArxIdentifier(2, 2, y_limit=math.inf).y_limit == math.inf


def test_identifier_node_declares_y_limit_like_the_str_node():
    from anc_compose.registry import SECTIONS
    ident = SECTIONS['identifier'].node_schema()['y_limit']
    strs = SECTIONS['str'].node_schema()['y_limit']
    assert ident.core and ident.default == strs.default == 1e12
    assert (ident.lo, ident.hi, ident.kind, ident.read_only) == (strs.lo, strs.hi, strs.kind,
                                                                 strs.read_only)


class TestStrIdentifierLimit:
    """The STR's internal identifier refuses exactly the samples the STR counts as bad."""

    def test_str_y_limit_reaches_its_identifier(self):
        from anc_control.str import SelfTuningRegulator

        stre = SelfTuningRegulator(n=1, m=1, y_limit=float('inf'))
        assert stre.identifier.y_limit == float('inf')
        for y in (0.1, 1e13, 0.2):              # 1e13 > the 1e12 default, < inf: a good sample
            stre.step(y, u_prev=0.0)
        assert stre.identifier.bad_samples == 0
        assert stre.diagnostics()['bad_samples'] == 0

    def test_configure_y_limit_reaches_its_identifier(self):
        from anc_control.str import SelfTuningRegulator

        stre = SelfTuningRegulator(n=1, m=1)
        stre.configure(y_limit=10.0)
        assert stre.identifier.y_limit == 10.0
        theta = stre.theta
        assert stre.step(50.0, u_prev=0.0) == 0.0       # bad for both: safe output, no update
        np.testing.assert_array_equal(stre.theta, theta)
        assert stre.identifier.bad_samples == 1
