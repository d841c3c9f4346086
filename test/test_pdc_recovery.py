"""A hostile model or an overflow never leaves the PDC dead: the pole guard refuses projections
that fail the pole test and models too large for the applied inputs; an overflow in a model copy
or in the controller restarts the copies, the filtered-x lines and the weights, and the canceler
attenuates again afterwards. Plus the adaptation gate and the projection estimator."""
from __future__ import annotations

import math

import numpy as np
import pytest

from anc_compose.registry import SECTIONS
from anc_compose.simulate import Lockstep, make_controller, make_dither, resolve_config
from anc_control import poles
from anc_control.pdc import PlantDisturbanceCanceler


def _run(n: int, hook=None, pdc=None):
    """The shipped isolator PDC (from rest) in a plain loop; ``hook(k, ctrl, y)`` may replace
    y(k) or tamper with the controller. Returns (y, d, controller)."""
    cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': n,
                          'pdc': pdc or {}})
    plant = SECTIONS['plant'].make_core(cfg['plant'])
    ctrl = make_controller('pdc', cfg['pdc'])
    dith = make_dither(cfg['dither'])
    y = plant.reset(cfg['plant']['seed'])
    ys, ds = np.empty(n), np.empty(n)
    u_prev = None
    with np.errstate(all='ignore'):
        for k in range(n):
            if hook is not None:
                y = hook(k, ctrl, y)
            ys[k], ds[k] = y, plant.d
            u = ctrl.step(y, u_prev=u_prev, dither=dith.sample())
            y = plant.step(u)
            u_prev = plant.u_applied
    return ys, ds, ctrl


def _db(y, d, start, stop) -> float:
    """Attenuation over samples [start, stop): rms of the disturbance response over rms of y."""
    return 20.0 * math.log10(np.sqrt(np.mean(d[start:stop] ** 2))
                             / np.sqrt(np.mean(y[start:stop] ** 2)))


N, AT = 24000, 12000
TAIL = (20000, 24000)


@pytest.fixture(scope='module')
def clean():
    y, d, _ = _run(N)
    return _db(y, d, *TAIL)


def test_the_undisturbed_run_attenuates(clean):
    assert clean > 15.0


def test_an_unstable_model_in_the_copies_restarts_them_and_the_canceler_recovers(clean):
    def hook(k, ctrl, y):
        if k == AT:       # what an unchecked projection used to install: a pole at 2.5
            ctrl._theta_g[0] = 2.5
            ctrl._fx.set_secondary_path(arx=(ctrl._theta_g, ctrl.n, ctrl.m))
        return y

    y, d, ctrl = _run(N, hook)
    diag = ctrl.diagnostics()
    assert diag['model_resets'] >= 1
    assert np.isfinite(y).all()
    assert _db(y, d, *TAIL) > clean - 3.0 and _db(y, d, *TAIL) > 15.0


@pytest.mark.parametrize('burst, limit', [(1e11, None), (1e200, math.inf)])
def test_a_burst_of_huge_y_overflows_and_the_canceler_attenuates_again(clean, burst, limit):
    """1e11 is plausible under the default y_limit (1e12) and drives the weights far beyond the
    actuator's reach; 1e200 with y_limit = inf overflows the filtered-x and the tone fit."""
    def hook(k, ctrl, y):
        return burst if AT <= k < AT + 50 else y

    y, d, ctrl = _run(N, hook, None if limit is None else {'y_limit': limit})
    assert ctrl.diagnostics()['fir_resets'] >= 1
    assert np.isfinite(ctrl.g).all() and np.isfinite(ctrl.theta_model).all()
    assert _db(y, d, *TAIL) > 15.0


@pytest.mark.parametrize('kind', ['huge', 'unstable'])
def test_a_hostile_loaded_model_is_refused_and_the_canceler_keeps_attenuating(clean, kind):
    def hook(k, ctrl, y):
        if k == AT:
            th = ctrl.theta
            if kind == 'huge':
                th[ctrl.n:] = 1e150
            else:
                th[:ctrl.n] = 0.0
                th[0] = 1.5                  # a pole at 1.5
            ctrl.load_model(th)
        return y

    y, d, ctrl = _run(N, hook)
    diag = ctrl.diagnostics()
    assert diag['guard_reverts'] + diag['guard_refusals'] >= 1
    assert poles.poles_inside(ctrl.theta_model[:ctrl.n], 1.0)
    assert np.max(np.abs(ctrl.theta_model[ctrl.n:])) < 1e3
    assert _db(y, d, *TAIL) > clean - 3.0


def test_a_malformed_or_nan_model_is_refused_with_a_reason():
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=8)
    with pytest.raises(ValueError, match='theta'):
        pdc.load_model([1.0, 2.0])
    with pytest.raises(ValueError, match='finite'):
        pdc.load_model([math.nan, 0.0, 0.0, 0.0])
    before = pdc.theta_model
    for _ in range(30):
        pdc.step(0.1, dither=0.5, theta=[math.nan, 0.0, 1.0, 0.0])
    assert pdc.diagnostics()['bad_theta'] > 0
    np.testing.assert_array_equal(pdc.theta_model, before)


def test_marginal_duct_models_are_refused_and_the_copies_stay_stable():
    """The duct model (n = 100) with the narrow notch: its marginally unstable estimates are
    refused (the copies keep the last accepted model; projecting their roots and rebuilding
    the polynomial with np.poly lost every digit here); the copies only ever run stable models,
    and nothing overflows (an unchecked projection reset the FIR hundreds of times on this
    run)."""
    cfg = resolve_config({'experiment': 'duct', 'controller': 'pdc', 'samples': 9000,
                          'pdc': {'notch_radius': 0.99, 'adapt_after': 10 ** 6}})
    loop = Lockstep(cfg)
    stable = True
    with np.errstate(all='ignore'):
        for k in range(300, 9001, 300):
            loop.advance(k)
            stable &= poles.poles_inside(loop.ctrl.theta_model[:100], 0.999)
    diag = loop.ctrl.diagnostics()
    assert stable
    assert diag['guard_refusals'] >= 10
    assert 0.999 < diag['max_pole_radius'] < 1.0 / 0.999
    assert diag['fir_resets'] == 0 and diag['model_resets'] == 0


@pytest.mark.parametrize('seed', range(6))
def test_above_the_projection_order_the_guard_keeps_out_and_bounds_without_roots(seed,
                                                                               monkeypatch):
    """Above PROJECT_MAX_ORDER, an estimate with a pole just outside the guard circle, and one
    far outside: both kept out, no eigenvalues computed; the bound the guard reports is above
    the largest modulus, within (1/r - r)/2^6 of it for the marginal one (a refusal), and the
    far one is told apart (not a refusal); a stable one is taken as it is."""
    rng = np.random.default_rng(seed)
    radius = 0.999
    n2 = int(rng.integers(poles.PROJECT_MAX_ORDER // 2 + 1, 30))
    roots = rng.uniform(0.3, 0.99, n2) * np.exp(1j * rng.uniform(0.05, np.pi - 0.05, n2))
    roots[0] = rng.uniform(radius + 1e-5, 1.0 / radius - 1e-5) * np.exp(1j * rng.uniform(0.1, 3.0))
    a = -np.real(np.poly(np.concatenate([roots, roots.conj()])))[1:]
    rmax = float(np.abs(roots).max())

    def no_roots(a):
        raise AssertionError('np.roots called above PROJECT_MAX_ORDER')

    monkeypatch.setattr(poles, '_companion_roots', no_roots)
    kept, bound = poles.guarded(a, radius)
    assert kept is None and rmax < bound <= rmax + (1.0 / radius - radius) / 2 ** 6
    assert poles.refused(kept, bound, radius)
    wild = -np.real(np.poly(np.concatenate([roots * 1.5, roots.conj() * 1.5])))[1:]
    kept, wild_bound = poles.guarded(wild, radius)
    assert kept is None and wild_bound > 1.5 * rmax
    assert not poles.refused(kept, wild_bound, radius)
    tame = -np.real(np.poly(np.concatenate([roots * 0.9, roots.conj() * 0.9])))[1:]
    taken, none = poles.guarded(tame, radius)
    assert taken is tame and none is None


def test_stabilise_checks_what_it_returns():
    rng = np.random.default_rng(3)
    for _ in range(20):
        roots = rng.uniform(0.5, 1.2, 6) * np.exp(1j * rng.uniform(0, np.pi, 6))
        a = -np.real(np.poly(np.concatenate([roots, roots.conj()])))[1:]
        a_new, changed, rmax = poles.stabilise(a, 0.95)
        assert changed == (rmax >= 0.95)
        assert a_new is None or poles.poles_inside(a_new, 0.5 * (1 + 0.95))


def test_a_refused_projection_is_told_apart_from_a_wild_estimate():
    assert poles.refused(None, 1.0005, 0.999)
    assert not poles.refused(None, 3.0, 0.999)
    assert not poles.refused(np.zeros(2), 1.0005, 0.999)


def test_the_gate_holds_fxlms_until_successive_models_agree_at_the_tone():
    res = {}
    for gate in (0.0, 30.0):
        cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': 4000,
                              'pdc': {'adapt_gate_deg': gate}})
        loop = Lockstep(cfg).advance(4000)
        res[gate] = loop.ctrl.diagnostics()
    assert res[0.0]['adapt_held'] == 0
    assert 100 < res[30.0]['adapt_held'] < 4000
    assert res[30.0]['model_phase_change_deg'] <= 30.0


def test_the_gate_off_is_the_paper_bit_for_bit():
    kw = dict(n=3, m=3, fir_length=8, eta=1e-3, seed=2)
    a = PlantDisturbanceCanceler(**kw)
    b = PlantDisturbanceCanceler(**kw, adapt_gate_deg=0.0, adapt_gate_span=50)
    rng = np.random.default_rng(0)
    for k in range(500):
        y = math.sin(0.3 * k) + 0.1 * rng.standard_normal()
        assert a.step(y) == b.step(y)


def test_the_projection_estimator_runs_and_resets_on_a_change():
    pdc = PlantDisturbanceCanceler(n=4, m=4, fir_length=8, estimator='projection',
                                   projection_eta=0.5)
    rng = np.random.default_rng(1)
    for k in range(300):
        pdc.step(math.sin(0.2 * k) + 0.05 * rng.standard_normal())
    assert np.isfinite(pdc.theta).all() and np.any(pdc.theta != 0.0)
    pdc.configure(estimator='rls')
    assert not np.any(pdc.theta)
    with pytest.raises(ValueError, match='projection_eta'):
        PlantDisturbanceCanceler(estimator='projection', projection_eta=2.5)
