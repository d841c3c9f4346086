"""The feedback IMC-FxLMS controller (anc_control.imc, the registry's ``imc``): it cancels a
tone with the error sensor alone, through a dead time, with a given or an online secondary-path
model; its bad-sample policy is the other cores'; the node graph in lockstep gives simulate's
samples bit for bit."""
import math

import numpy as np
import pytest

from anc_compose.experiment import EXPERIMENTS
from anc_compose.registry import CONTROLLERS
from anc_compose.simulate import simulate
from anc_control.imc import IMC_SCHEMA, FeedbackImcFxLMS
from anc_control.schema import StaleChange
from anc_plants import make_plant
from anc_suite.testing import (
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

#: a FIR secondary path with a 4-sample dead time: u(k) first reaches y at k + 4
H = np.array([0.0, 0.0, 0.0, 0.0, 0.9, 0.4, -0.2])


def _run(ctrl, n, seed=1, plant=None):
    """y of a closed-loop run on the FIR plant (tone at fs/30, sensor noise 0.01) and of the
    same plant open loop."""
    out = []
    for c in (ctrl, None):
        p = plant or make_plant('fir', secondary_path=H, dt=1e-3, noise_std=0.01, seed=seed)
        y = np.empty(n)
        yk, u_prev = p.reset(seed), None
        for k in range(n):
            y[k] = yk
            u = 0.0 if c is None else c.step(yk, u_prev=u_prev)
            yk = p.step(u)
            u_prev = p.u_applied
        out.append(y)
        plant = None
    return out


def _db(y, y0):
    half = y.size // 2
    return 20 * math.log10(np.std(y0[half:]) / np.std(y[half:]))


@pytest.mark.parametrize('model', ['given', 'online'])
def test_imc_cancels_a_tone_through_a_dead_time(model):
    """≥ 20 dB on the second half of 20,000 samples (the sensor noise allows ≈ 37 dB), with the
    true FIR given (a_1 = 0, b = h(1..6)) or identified online from the core's own dither."""
    theta = [0.0, *H[1:]] if model == 'given' else []
    ctrl = FeedbackImcFxLMS(secondary_model=model, model_n=1, model_m=H.size - 1,
                            model_theta=theta, dither_amplitude=0.05, seed=2)
    y, y0 = _run(ctrl, 20000)
    assert _db(y, y0) >= 20.0
    d = ctrl.diagnostics()
    assert d['bad_samples'] == 0 and d['fir_resets'] == 0 and d['saturated'] == 0
    if model == 'online':              # the dither identified the path: b_4 within 10 %
        assert ctrl.theta_model[1 + 3] == pytest.approx(H[4], rel=0.1)


def test_d_hat_is_the_disturbance_with_the_true_model():
    """With Ŝ = S the regenerated d̂(k) = y(k) − Ŝ[u](k) is what the plant's disturbance and
    sensor noise put at the sensor, exactly (to rounding)."""
    plant = make_plant('fir', secondary_path=H, dt=1e-3, noise_std=0.0, seed=1)
    ctrl = FeedbackImcFxLMS(secondary_model='given', model_n=1, model_m=H.size - 1,
                            model_theta=[0.0, *H[1:]], dither_amplitude=0.1, seed=2)
    yk, u_prev, err = plant.reset(1), None, []
    for _ in range(3000):
        d = plant.d
        ctrl.step(yk, u_prev=u_prev)
        err.append(ctrl.d_hat - d)
        yk = plant.step(ctrl.u)
        u_prev = plant.u_applied
    assert np.max(np.abs(err)) < 1e-12


def test_bad_samples_give_the_dither_and_adapt_nothing():
    ctrl = FeedbackImcFxLMS(secondary_model='given', model_n=1, model_m=2, model_theta=[0, 1, 0.5],
                            dither_amplitude=0.1, seed=3, y_limit=100.0)
    for k in range(200):
        ctrl.step(math.sin(0.2 * k))
    w = ctrl.weights.copy()
    for bad in (math.nan, math.inf, 1e3):
        u = ctrl.step(bad, dither=0.05)
        assert u == 0.05 and ctrl.c == 0.0
        assert np.array_equal(ctrl.weights, w)
    assert math.isnan(ctrl.d_hat) or abs(ctrl.d_hat) > 100.0
    d = ctrl.diagnostics()
    assert d['bad_samples'] == 3 and d['samples'] == 203
    assert 'feedback_resets' not in d


def test_parameters_and_live_changes():
    assert 'feedback_model' not in IMC_SCHEMA and 'mu' in IMC_SCHEMA
    with pytest.raises(ValueError, match='feedback_model'):
        FeedbackImcFxLMS(feedback_model='online')
    with pytest.raises(ValueError, match='mu'):
        FeedbackImcFxLMS(mu=3.0)
    ctrl = FeedbackImcFxLMS(model_n=2, model_m=2)
    for k in range(50):
        ctrl.step(math.sin(0.3 * k))
    stale = ctrl.prepare(mu=0.02)
    ctrl.configure(model_n=3, model_m=5)          # re-sizes the model and Ŝ[u]'s histories
    assert (ctrl.n, ctrl.m) == (3, 5) and ctrl.theta_model.shape == (8,)
    with pytest.raises(StaleChange):
        ctrl.apply_prepared(stale)
    assert math.isfinite(ctrl.step(0.5))
    assert ctrl.settings['model_m'] == 5


def test_the_registry_entry_and_the_keyword_step():
    entry = CONTROLLERS['imc']
    assert entry.inputs == ('y',) and entry.dither and not entry.reference
    a, b = FeedbackImcFxLMS(seed=4), FeedbackImcFxLMS(seed=4)
    for k in range(100):
        assert a.step(math.sin(0.1 * k), x=123.0, u_prev=None) == b.step(math.sin(0.1 * k))


@pytest.mark.parametrize('experiment', list(EXPERIMENTS))
def test_the_experiment_sections_cancel(experiment):
    """The parameter files' ``imc`` sections (given models, see their comments): at least 25 dB
    over the second half of 6,000 samples (the files' comments give the 20,000-sample figures)."""
    res = simulate({'experiment': experiment, 'controller': 'imc', 'samples': 6000})
    assert res.metrics['attenuation_db'] >= 25.0, res.metrics
    assert res.diagnostics['bad_samples'] == 0


@pytest.mark.ros
def test_imc_lockstep_reproduces_simulate(ros_context):
    """The imc_controller node in the lockstep graph: simulate's samples, max |Δ| = 0."""
    from anc_suite.ros.graph import NodeGraph

    n = 1500
    with NodeGraph('duct', controller='imc', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        res = graph.run()
    ref = simulate({'experiment': 'duct', 'controller': 'imc', 'samples': n}, with_reference=False)
    for name in ('y', 'u', 'dither', 'c'):
        assert np.array_equal(getattr(res, name), getattr(ref, name)), name
    assert np.std(res.u) > 0.0
    c = res.counters['imc']
    assert c['processed'] == n and c['core_bad_samples'] == 0
    assert (res.driver == CONTROLLERS['imc'].code).all() and res.counters['plant']['timeouts'] == 0


def test_the_first_samples_from_rest_do_not_wind_the_weights_up():
    """The stack, seed 7 of the study (plant seed 7): y(1) = 0.26 while the filtered reference
    x̄ is still ~0 (the model's delay), and one normalised step with x̄ᵀx̄ ≈ 0 set |W| ≈ 50,
    u on its ±10 limits for good: −8.6 dB over the study's 10,000 samples. The normalised FxLMS
    waits until its x̄ line is full: the same seed attenuates like the others."""
    from anc_suite.study import runs

    over = runs._overrides('magnetostrictive', {}, 6)
    over.setdefault('plant', {})['actuation_topic'] = CONTROLLERS['imc'].topic
    r = simulate(runs._config('magnetostrictive', 'imc', 4000, over))
    db = 20 * math.log10(np.std(r.y_uncontrolled[-1000:]) / np.std(r.y[-1000:]))
    assert db > 40.0
    assert r.diagnostics['saturated'] == 0 and np.max(np.abs(r.u)) < 6.0
