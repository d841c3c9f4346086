"""Self-tuning regulator: control law, constraints, split form, validation, and the paper's
experiments through :func:`anc_compose.simulate` (issue 3, STR acceptance)."""
import math
import time

import numpy as np
import pytest

from anc_control.armax import ArxIdentifier, ArxModel
from anc_control.str import STR_PARAMETERS, SelfTuningRegulator

# known minimum-phase ARX plant: A = 1 − 1.5q⁻¹ + 0.7q⁻², B = q⁻¹(1 + 0.5q⁻¹) (zero at −0.5)
PLANT = np.array([1.5, -0.7, 1.0, 0.5])
W_TONE = 0.3                                   # rad/sample


class ArxLoop:
    """Closed loop: y(k) = B/A u + (tone through b1/A), the tone entering with the actuation."""

    def __init__(self, theta=PLANT, tone=1.0, phase=0.4, u_limit=math.inf):
        self.theta = np.asarray(theta, dtype=float)
        self.plant = ArxModel(2, 2)
        self.dist = ArxModel(2, 2)
        self.th_d = np.array([theta[0], theta[1], theta[2], 0.0])
        self.tone, self.phase, self.u_limit = tone, phase, u_limit
        self.k = 0
        self.u_applied = 0.0

    def output(self, u_prev):
        """y(k) given the command u(k−1); applies the actuator limit first."""
        self.u_applied = min(max(u_prev, -self.u_limit), self.u_limit)
        w = self.tone * math.sin(W_TONE * (self.k - 1) + self.phase) if self.k else 0.0
        d = self.dist.step(self.th_d, w)
        x = self.plant.step(self.theta, self.u_applied)
        self.k += 1
        return x + d, d


def run_loop(ctrl, samples, loop=None, pass_applied=True):
    loop = loop or ArxLoop()
    y = np.empty(samples)
    d = np.empty(samples)
    u = np.empty(samples)
    uk = 0.0
    for k in range(samples):
        y[k], d[k] = loop.output(uk)
        uk = ctrl.step(y[k], u_prev=loop.u_applied if pass_applied else None)
        u[k] = uk
    return y, d, u


def tail_db(d, y, frac=0.1):
    n = int(len(y) * frac)
    return 20 * math.log10(np.sqrt(np.mean(d[-n:] ** 2)) / np.sqrt(np.mean(y[-n:] ** 2)))


def test_plant_is_minimum_phase():
    assert np.all(np.abs(np.roots(PLANT[2:])) < 1)
    assert np.all(np.abs(np.roots([1, -PLANT[0], -PLANT[1]])) < 1)


def test_str_rls_cancels_tone_by_60_db():
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-50, u_max=50)
    y, d, _ = run_loop(ctrl, 2000)
    att = tail_db(d, y)
    assert att >= 60.0, att
    assert ctrl.diagnostics()['non_finite_output'] == 0


def test_str_projection_cancels_tone():
    ctrl = SelfTuningRegulator(n=4, m=4, estimator='projection', eta=0.5, beta1_min=0.1,
                               u_min=-50, u_max=50)
    y, d, _ = run_loop(ctrl, 5000)
    assert tail_db(d, y) >= 60.0


def test_underparameterised_str_does_not_cancel():
    """n = m = 3 cannot hold plant (2) + tone (2) dynamics: the 60 dB above is not a given."""
    ctrl = SelfTuningRegulator(n=3, m=3, beta1_min=0.1, u_min=-50, u_max=50)
    y, d, _ = run_loop(ctrl, 2000)
    assert tail_db(d, y) < 40.0


def test_control_law_is_eq_9_with_known_theta():
    n, m = 3, 4
    theta = np.array([0.4, -0.2, 0.1, 2.0, 0.3, -0.6, 0.25])
    ctrl = SelfTuningRegulator(n=n, m=m, u_min=-1e6, u_max=1e6)
    ys = [0.5, -1.0, 2.0, 0.7]
    us = [0.0, 1.5, -0.5, 3.0]           # u_prev at each step
    for y, up in zip(ys, us, strict=True):
        u = ctrl.step(y, u_prev=up, theta=theta)
    # φ(k) = [y(k), y(k−1), y(k−2), u(k), u(k−1), u(k−2), u(k−3)]; solve φᵀθ = 0 for u(k)
    expected = -(theta[0] * 0.7 + theta[1] * 2.0 + theta[2] * -1.0
                 + theta[4] * 3.0 + theta[5] * -0.5 + theta[6] * 1.5) / theta[3]
    assert u == pytest.approx(expected, rel=1e-14)


def test_beta1_constraint_eqs_11_12():
    theta = np.array([0.5, -0.01, 0.0])      # n=1, m=2: b1 = −0.01 has the wrong sign
    ctrl = SelfTuningRegulator(n=1, m=2, beta1_min=0.2, beta1_sign=1, u_min=-100, u_max=100)
    u = ctrl.step(1.0, u_prev=0.0, theta=theta)
    assert u == pytest.approx(-0.5 / 0.2)
    assert ctrl.diagnostics()['beta1_clamped'] == 1
    neg = SelfTuningRegulator(n=1, m=2, beta1_min=0.2, beta1_sign=-1, u_min=-100, u_max=100)
    assert neg.step(1.0, u_prev=0.0, theta=np.array([0.5, -0.5, 0.0])) == pytest.approx(1.0)
    assert neg.diagnostics()['beta1_clamped'] == 0
    assert neg.step(1.0, u_prev=0.0, theta=np.array([0.5, -0.1, 0.0])) == pytest.approx(2.5)
    assert neg.diagnostics()['beta1_clamped'] == 1
    # zero initial θ (the paper): b1 = 0 is clamped, the first output is 0
    fresh = SelfTuningRegulator(n=2, m=2)
    assert fresh.step(3.0) == 0.0
    assert fresh.diagnostics()['beta1_clamped'] == 1


def test_saturation_and_dither():
    ctrl = SelfTuningRegulator(n=1, m=1, u_min=-2.0, u_max=3.0)
    theta = np.array([1.0, 1.0])
    assert ctrl.step(-10.0, theta=theta) == 3.0
    assert ctrl.step(10.0, theta=theta) == -2.0
    assert ctrl.diagnostics()['saturated'] == 2
    assert ctrl.step(0.5, theta=theta, dither=0.25) == pytest.approx(-0.25)
    assert ctrl.step(0.5, theta=theta, dither=10.0) == 3.0
    assert ctrl.u_last == 3.0


def test_u_prev_none_means_own_saturated_output():
    a = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-5, u_max=5)
    b = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-5, u_max=5)
    loop_a, loop_b = ArxLoop(), ArxLoop()
    ua = ub = 0.0
    for _ in range(300):
        ya, _ = loop_a.output(ua)
        yb, _ = loop_b.output(ub)
        ua = a.step(ya)                          # own last (saturated) output
        ub = b.step(yb, u_prev=b.u_last)
        assert ua == ub
    assert a.diagnostics()['saturated'] > 0


def test_regresses_on_the_applied_actuation():
    """An actuator that clips harder than the STR's own limits: the estimator must see what was
    applied, and then still identifies B and cancels; with its own outputs it is misled."""
    good = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-50, u_max=50)
    loop = ArxLoop(tone=1.0, u_limit=1.0)
    y, d, u = run_loop(good, 3000, loop)
    assert np.abs(u).max() > 1.0                    # the actuator did clip
    assert good.identifier.model.u_history[0] == max(min(u[-2], 1.0), -1.0)
    bad = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-50, u_max=50)
    yb, db, _ = run_loop(bad, 3000, ArxLoop(tone=1.0, u_limit=1.0), pass_applied=False)
    assert tail_db(d, y) >= 40.0
    assert tail_db(d, y) > tail_db(db, yb) + 10.0


def test_split_form_bit_identical_to_direct_form():
    """Identifier (as the identifier node runs it) → θ → STR(theta=…) gives exactly the direct u."""
    kw = dict(n=4, m=4, beta1_min=0.1, u_min=-2.0, u_max=2.0)
    direct = SelfTuningRegulator(**kw)
    split = SelfTuningRegulator(**kw)
    ident = ArxIdentifier(4, 4, algorithm='rls', delta=1000.0)
    loop = ArxLoop(u_limit=1.5)
    uk = 0.0
    for _ in range(1500):
        yk, _ = loop.output(uk)
        up = loop.u_applied
        ident.update(yk, up)
        u_split = split.step(yk, u_prev=up, theta=ident.theta)
        uk = direct.step(yk, u_prev=up)
        assert u_split == uk                       # bit-identical, not approximately
    np.testing.assert_array_equal(direct.theta, ident.theta)
    assert not split.theta.any()                   # split form: internal estimator untouched
    dd, ds = direct.diagnostics(), split.diagnostics()
    assert dd['saturated'] == ds['saturated'] > 0
    assert dd['beta1_clamped'] == ds['beta1_clamped'] > 0


@pytest.mark.parametrize('algorithm', ['rls', 'projection'])
def test_split_form_projection_too(algorithm):
    direct = SelfTuningRegulator(n=3, m=5, estimator=algorithm, eta=0.7, beta1_min=0.05)
    split = SelfTuningRegulator(n=3, m=5, estimator=algorithm, eta=0.7, beta1_min=0.05)
    ident = ArxIdentifier(3, 5, algorithm=algorithm, eta=0.7)
    loop = ArxLoop()
    uk = 0.0
    for _ in range(500):
        yk, _ = loop.output(uk)
        ident.update(yk, loop.u_applied)
        assert split.step(yk, u_prev=loop.u_applied, theta=ident.theta) == \
            (uk := direct.step(yk, u_prev=loop.u_applied))


def test_non_finite_y_is_safe_and_leaves_estimate():
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1)
    run_loop(ctrl, 400)
    th, P = ctrl.theta, ctrl.identifier.estimator.covariance()
    for bad in (float('nan'), float('inf'), -float('inf')):
        assert ctrl.step(bad, u_prev=0.3) == 0.0
        assert ctrl.u_last == 0.0
    np.testing.assert_array_equal(ctrl.theta, th)
    np.testing.assert_array_equal(ctrl.identifier.estimator.covariance(), P)
    assert ctrl.diagnostics()['bad_samples'] == 3
    assert np.isfinite(ctrl.step(0.1, u_prev=0.0))
    assert np.isfinite(ctrl.identifier.model.regressor()).all()


def test_non_finite_or_misshaped_external_theta():
    ctrl = SelfTuningRegulator(n=2, m=2)
    assert ctrl.step(1.0, theta=np.array([0.1, np.nan, 1.0, 0.0])) == 0.0
    assert ctrl.diagnostics()['bad_theta'] == 1
    with pytest.raises(ValueError, match='theta'):
        ctrl.step(1.0, theta=np.zeros(3))


def test_windup_guard_in_converged_loop_with_forgetting():
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, forgetting=0.98, trace_max=1e3)
    y, d, _ = run_loop(ctrl, 4000)
    assert ctrl.diagnostics()['trace_P'] <= 1e3 * (1 + 1e-9)
    assert ctrl.diagnostics()['windup_events'] > 0
    assert tail_db(d, y) >= 40.0


@pytest.mark.parametrize('kwargs, name', [
    ({'n': 0}, 'n'), ({'m': 0}, 'm'), ({'n': 1.5}, 'n'), ({'estimator': 'lms'}, 'estimator'),
    ({'delta': 0.0}, 'delta'), ({'delta': -3.0}, 'delta'), ({'eta': 0.0}, 'eta'),
    ({'eta': 2.0}, 'eta'), ({'forgetting': 0.0}, 'forgetting'), ({'forgetting': 1.1}, 'forgetting'),
    ({'beta1_min': 0.0}, 'beta1_min'), ({'beta1_min': -1.0}, 'beta1_min'),
    ({'beta1_sign': 0}, 'beta1_sign'), ({'beta1_sign': 2}, 'beta1_sign'),
    ({'beta1_sign': True}, 'beta1_sign'), ({'u_min': 1.0, 'u_max': 1.0}, 'u_min'),
    ({'u_min': 2.0, 'u_max': -1.0}, 'u_min'), ({'u_min': float('nan')}, 'u_min'),
])
def test_invalid_settings_raise_naming_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        SelfTuningRegulator(**kwargs)
    ctrl = SelfTuningRegulator(n=2, m=2)
    before = ctrl.settings
    with pytest.raises(ValueError, match=name):
        ctrl.configure(**kwargs)
    assert ctrl.settings == before


def test_configure():
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1)
    run_loop(ctrl, 300)
    th = ctrl.theta
    with pytest.raises(ValueError, match='eta'):
        ctrl.configure(n=6, u_max=3.0, eta=5.0)           # validated first: nothing applied
    assert ctrl.n == 4 and ctrl.settings['u_max'] == 10.0
    np.testing.assert_array_equal(ctrl.theta, th)
    with pytest.raises(ValueError, match='unknown'):
        ctrl.configure(fir_length=3)
    assert ctrl.configure(u_max=3.0, beta1_min=0.2, forgetting=0.99) is False
    assert (ctrl.settings['u_max'], ctrl.settings['beta1_min']) == (3.0, 0.2)
    assert ctrl.identifier.estimator.forgetting == 0.99
    np.testing.assert_array_equal(ctrl.theta, th)
    assert ctrl.configure(n=6, m=5) is True               # re-sized and reset
    assert ctrl.theta.shape == (11,) and not ctrl.theta.any()
    assert ctrl.configure(estimator='projection') is True
    assert ctrl.settings['estimator'] == 'projection'
    y, d, _ = run_loop(ctrl, 100)
    assert np.isfinite(y).all()
    assert set(ctrl.settings) == set(STR_PARAMETERS)


def test_reset_restores_initial_behaviour():
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1)
    _, _, u1 = run_loop(ctrl, 200)
    ctrl.reset()
    assert ctrl.diagnostics()['samples'] == 0
    _, _, u2 = run_loop(ctrl, 200)
    np.testing.assert_array_equal(u1, u2)


# -- the paper's experiments through simulate ------------------------------------------------

def _simulate(experiment, samples, **sections):
    from anc_compose import simulate
    t0 = time.perf_counter()
    res = simulate({'experiment': experiment, 'controller': 'str', 'samples': samples, **sections})
    return res, time.perf_counter() - t0


def test_isolator_str_reaches_paper_level():
    # the steady start: the first period's peak-to-peak is then the full uncontrolled one
    res, _ = _simulate('isolator', 10000, plant={'steady_start': True})
    m = res.metrics
    assert m['attenuation_db'] >= 30.0, m
    assert m['attenuation_db'] >= m['floor_db'] - 10.0, m
    assert m['pp_final'] < 0.1 * m['pp_initial']
    assert res.diagnostics['non_finite_output'] == 0


@pytest.mark.slow
def test_isolator_str_stable_10x_longer():
    res, _ = _simulate('isolator', 100000)
    m = res.metrics
    assert m['attenuation_db'] >= 30.0, m
    _assert_stays_attenuated(res, 30.0)


def _assert_stays_attenuated(res, min_db):
    from anc_control.metrics import running_attenuation_db
    n = res.y.size
    _, db = running_attenuation_db(res.y_uncontrolled, res.y, n // 50)
    assert np.isfinite(res.y).all()
    assert db[db.size // 2:].min() >= min_db, db


def test_magnetostrictive_str_5_s():
    res, _ = _simulate('magnetostrictive', 10000)
    assert (res.config['str']['n'], res.config['str']['m']) == (1, 31)
    m = res.metrics
    assert m['attenuation_db'] >= 15.0, m                    # paper: 21.2 dB
    assert m['attenuation_db'] >= m['floor_db'] - 10.0, m
    assert m['pp_final'] < 0.1 * m['pp_initial']


@pytest.mark.slow
def test_magnetostrictive_str_stable_10x_longer():
    res, _ = _simulate('magnetostrictive', 100000)
    assert res.metrics['attenuation_db'] >= 15.0, res.metrics
    _assert_stays_attenuated(res, 15.0)


def test_duct_str_projection_4_s():
    res, _ = _simulate('duct', 12000)
    cfg = res.config['str']
    assert (cfg['n'], cfg['m'], cfg['estimator']) == (50, 150, 'projection')
    m = res.metrics
    assert m['attenuation_db'] >= 15.0, m                    # paper: 32.7 dB
    assert m['attenuation_db'] >= m['floor_db'] - 10.0, m


def test_duct_with_second_order_smoothing_filter_defeats_the_str():
    """The documented reason for lowpass_order = 1: the non-minimum-phase sampling zero."""
    res, _ = _simulate('duct', 6000, plant={'lowpass_order': 2})
    assert res.metrics['attenuation_db'] < 0.0, res.metrics


@pytest.mark.slow
def test_duct_str_stable_10x_longer():
    res, _ = _simulate('duct', 120000)
    assert res.metrics['attenuation_db'] >= 15.0, res.metrics
    _assert_stays_attenuated(res, 15.0)


def test_run_replays_like_step():
    rng = np.random.default_rng(11)
    y = rng.standard_normal(300)
    ua = np.clip(rng.standard_normal(300) * 3, -2, 2)
    a = SelfTuningRegulator(n=3, m=3, u_min=-2, u_max=2)
    b = SelfTuningRegulator(n=3, m=3, u_min=-2, u_max=2)
    out = a.run(y, u_applied=ua)
    ref = [b.step(y[k], u_prev=ua[k - 1] if k else 0.0) for k in range(300)]
    np.testing.assert_array_equal(out, ref)
    with pytest.raises(ValueError, match='u_applied'):
        a.run(y, u_applied=ua[:10])


# ---------------------------------------------------------------- plausibility bound, no raise
@pytest.mark.parametrize('huge', [1e300, -1e300, 1e13, -2e12])
def test_implausible_y_is_a_bad_sample(huge):
    """|y| > y_limit (default 1e12) is handled exactly like a non-finite y."""
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1)
    run_loop(ctrl, 400)
    th, P = ctrl.theta, ctrl.identifier.estimator.covariance()
    assert ctrl.step(huge, u_prev=0.3) == 0.0
    np.testing.assert_array_equal(ctrl.theta, th)
    np.testing.assert_array_equal(ctrl.identifier.estimator.covariance(), P)
    assert ctrl.diagnostics()['bad_samples'] == 1
    assert np.abs(ctrl.identifier.model.regressor()).max() < 1e3   # the prediction stood in
    # the next good samples are used and the loop keeps cancelling
    assert math.isfinite(ctrl.step(0.1, u_prev=0.0))
    assert not np.array_equal(ctrl.theta, th)
    assert ctrl.diagnostics()['bad_samples'] == 1


def test_y_limit_is_a_setting():
    ctrl = SelfTuningRegulator(n=2, m=2, y_limit=5.0)
    assert ctrl.y_limit == 5.0 and ctrl.settings['y_limit'] == 5.0 and 'y_limit' in STR_PARAMETERS
    assert ctrl.step(6.0) == 0.0 and ctrl.diagnostics()['bad_samples'] == 1
    ctrl.step(4.0)
    assert ctrl.diagnostics()['bad_samples'] == 1
    ctrl.configure(y_limit=math.inf)             # inf: only non-finite values are bad
    ctrl.step(1e200)
    ctrl.step(math.inf)
    assert ctrl.diagnostics()['bad_samples'] == 2 and ctrl.y_limit == math.inf


@pytest.mark.parametrize('bad', [0.0, -1.0, math.nan, 'x', True, None])
def test_invalid_y_limit_refused(bad):
    with pytest.raises(ValueError, match='y_limit'):
        SelfTuningRegulator(y_limit=bad)
    ctrl = SelfTuningRegulator(n=2, m=2)
    with pytest.raises(ValueError, match='y_limit'):
        ctrl.configure(y_limit=bad)
    assert ctrl.y_limit == 1e12


@pytest.mark.parametrize('estimator', ['rls', 'projection'])
def test_no_input_makes_step_raise(estimator):
    """Any mix of huge, non-finite and normal y, u_prev, dither: step never raises (at that
    sample or later), the output stays finite and saturated, θ finite, histories plausible."""
    rng = np.random.default_rng(3)
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e12, -1e12, 1e11, 5e-324, 0.0]
    ctrl = SelfTuningRegulator(n=3, m=3, estimator=estimator, beta1_min=0.1, forgetting=0.95)
    loop = ArxLoop()
    u = 0.0
    for k in range(3000):
        y, _ = loop.output(u)
        u_prev = loop.u_applied
        dither = None
        r = rng.random()
        if r < 0.1:
            y = specials[rng.integers(len(specials))]
        elif r < 0.2:
            u_prev = specials[rng.integers(len(specials))]
        elif r < 0.25:
            dither = specials[rng.integers(len(specials))]
        u = ctrl.step(y, u_prev=u_prev, dither=dither)
        assert ctrl.settings['u_min'] <= u <= ctrl.settings['u_max'], (k, u)
    assert np.isfinite(ctrl.theta).all()
    reg = ctrl.identifier.model.regressor()
    assert np.isfinite(reg).all() and np.abs(reg).max() <= 1e12
    d = ctrl.diagnostics()
    assert d['bad_samples'] > 0 and d['bad_inputs'] > 0


@pytest.mark.parametrize('kwargs', [
    {'forgetting': 5e-324}, {'forgetting': 5e-324, 'trace_max': math.inf}, {'forgetting': 1.0},
    {'delta': 5e-324}, {'delta': 1e300}, {'estimator': 'projection', 'eta': 5e-324},
    {'estimator': 'projection', 'eta': math.nextafter(2.0, 0.0)}, {'c': 5e-324}, {'c': 1e300},
])
def test_estimator_setting_extremes_stay_finite(kwargs):
    """The valid extremes of forgetting, delta, eta, c: 1000 samples in the loop, finite output,
    θ and P, no exception (the estimator may not cancel, but never breaks)."""
    ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, **kwargs)
    _, _, u = run_loop(ctrl, 1000)
    assert np.isfinite(u).all() and np.isfinite(ctrl.theta).all()
    est = ctrl.identifier.estimator
    if hasattr(est, 'P'):
        assert np.isfinite(est.P).all() and est.trace() > 0.0
    assert ctrl.diagnostics()['updates'] == 1000


class TestFreeze:
    """``freeze``: the fixed baseline — the regulator keeps acting on y with the held θ and
    adapts nothing; off resumes from the held state; a live setting like any other."""

    @staticmethod
    def _converging():
        ctrl = SelfTuningRegulator(n=4, m=4, beta1_min=0.1, u_min=-50, u_max=50)
        loop = ArxLoop()
        run_loop(ctrl, 300, loop)
        return ctrl, loop

    def test_theta_is_held_bit_identical_while_u_follows_y(self):
        ctrl, loop = self._converging()
        ctrl.configure(freeze=True)
        th = ctrl.theta
        P = ctrl.identifier.estimator.P.copy()
        updates = ctrl.diagnostics()['updates']
        y, _, u = run_loop(ctrl, 500, loop)
        np.testing.assert_array_equal(ctrl.theta, th)
        np.testing.assert_array_equal(ctrl.identifier.estimator.P, P)
        assert ctrl.diagnostics()['updates'] == updates
        assert np.unique(u).size > 400                       # u keeps changing with y
        # and it is the law (9) with the held θ on the current histories
        yh, uh = ctrl.identifier.model.y_history.copy(), ctrl.identifier.model.u_history.copy()
        want = -(th[:4] @ np.r_[0.3, yh[:3]] + th[5:] @ np.r_[loop.u_applied, uh[:2]]) / th[4]
        assert th[4] > 0.1 and abs(want) < 50
        assert ctrl.step(0.3, u_prev=loop.u_applied) == pytest.approx(want, rel=1e-12)

    def test_unfreezing_resumes_from_the_held_state(self):
        ctrl, loop = self._converging()
        ctrl.configure(freeze=True)
        run_loop(ctrl, 100, loop)
        th = ctrl.theta
        P = ctrl.identifier.estimator.P.copy()
        assert ctrl.configure(freeze=False) is False
        np.testing.assert_array_equal(ctrl.theta, th)                 # nothing reset
        np.testing.assert_array_equal(ctrl.identifier.estimator.P, P)
        run_loop(ctrl, 50, loop)
        assert not np.array_equal(ctrl.theta, th)

    def test_freeze_at_k_leaves_the_trajectory_up_to_k(self):
        """simulate's stepping on the isolator: a run frozen at sample k is the unfrozen one
        (simulate's own) up to k, and departs from it afterwards."""
        from anc_compose.registry import SECTIONS
        from anc_compose.simulate import make_controller, resolve_config, simulate

        cfg = resolve_config({'experiment': 'isolator', 'controller': 'str', 'samples': 1500})
        ref = simulate(cfg, with_reference=False)
        k_freeze = 800
        plant = SECTIONS['plant'].make_core(cfg['plant'])
        ctrl = make_controller('str', cfg['str'])
        yk, u_prev = plant.reset(cfg['plant'].get('seed', 0)), None
        y = np.empty(cfg['samples'])
        for k in range(cfg['samples']):
            if k == k_freeze:
                ctrl.configure(freeze=True)
                th = ctrl.theta
            y[k] = yk
            yk = plant.step(ctrl.step(yk, u_prev=u_prev))
            u_prev = plant.u_applied
        np.testing.assert_array_equal(y[:k_freeze + 1], ref.y[:k_freeze + 1])
        assert not np.array_equal(y, ref.y)
        np.testing.assert_array_equal(ctrl.theta, th)

    def test_freeze_survives_configuring_other_parameters(self):
        ctrl, loop = self._converging()
        ctrl.configure(freeze=True)
        th = ctrl.theta
        ctrl.configure(beta1_min=0.05, forgetting=0.99, reset_threshold=25.0)
        assert ctrl.freeze and ctrl.settings['freeze'] is True
        run_loop(ctrl, 100, loop)
        np.testing.assert_array_equal(ctrl.theta, th)
        assert ctrl.configure(n=5) is True                 # re-sized: the new (zero) θ is held
        assert ctrl.freeze
        run_loop(ctrl, 20, ArxLoop())
        np.testing.assert_array_equal(ctrl.theta, np.zeros(9))

    def test_bad_samples_and_the_split_form_while_frozen(self):
        ctrl = SelfTuningRegulator(n=2, m=2, beta1_min=0.1)
        held = np.array([0.5, -0.2, 1.0, 0.3])
        ctrl.step(0.1, u_prev=0.0, theta=held)
        ctrl.configure(freeze=True)
        other = np.array([0.0, 0.0, 2.0, 0.0])
        a = SelfTuningRegulator(n=2, m=2, beta1_min=0.1)   # the law on the held model
        a.step(0.1, u_prev=0.0, theta=held)
        for y in (0.3, -0.2, 0.7):
            assert ctrl.step(y, u_prev=0.1, theta=other) == a.step(y, u_prev=0.1, theta=held)
        assert ctrl.step(math.nan, u_prev=0.1) == 0.0
        assert ctrl.diagnostics()['bad_samples'] == 1
        np.testing.assert_array_equal(ctrl.theta, np.zeros(4))      # own estimator untouched

    def test_reset_settings_reach_the_estimator(self):
        ctrl = SelfTuningRegulator(n=2, m=2, reset_threshold=25.0, reset_value=50.0)
        est = ctrl.identifier.estimator
        assert (est.reset_threshold, est.reset_value) == (25.0, 50.0)
        ctrl.configure(reset_threshold=0.0)
        assert est.reset_threshold == 0.0 and ctrl.settings['reset_value'] == 50.0
        assert ctrl.diagnostics()['covariance_resets'] == 0
        with pytest.raises(ValueError, match='reset_threshold'):
            ctrl.configure(reset_threshold=-1.0)
