"""Plant disturbance canceler core (anc_control.pdc, anc_control.poles): blocks, validation, retuning,
bad samples, determinism, and short closed-loop runs on known plants."""
import math

import numpy as np
import pdc_reference
import pytest
from scipy.signal import lfilter

from anc_compose import simulate
from anc_control.armax import ArxModel
from anc_control.delayline import DelayLine
from anc_control.dither import Dither
from anc_control.pdc import PlantDisturbanceCanceler
from anc_control.poles import pole_radius, poles_inside, stabilise


class ArxPlant:
    """A known ARX plant y(k) = Σ a_i y(k−i) + Σ b_j u(k−j) + tone + noise (a real plant model,
    small enough to know the right answer)."""

    def __init__(self, a, b, tone=0.0, omega=0.3, noise=0.0, seed=0):
        self.a, self.b = np.asarray(a, float), np.asarray(b, float)
        self.tone, self.omega, self.noise = tone, omega, noise
        self.rng = np.random.default_rng(seed)
        self.yh = np.zeros(len(a))
        self.uh = np.zeros(len(b))
        self.k = 0

    def step(self, u):
        self.uh = np.roll(self.uh, 1)
        self.uh[0] = u
        clean = float(self.a @ self.yh + self.b @ self.uh)
        self.yh = np.roll(self.yh, 1)
        self.yh[0] = clean
        self.k += 1
        return clean + self.tone * math.sin(self.omega * self.k) + self.noise * self.rng.standard_normal()


def _loop(ctrl, plant, n, dither):
    y = plant.step(0.0)
    ys = np.empty(n)
    for k in range(n):
        ys[k] = y
        y = plant.step(ctrl.step(y, dither=dither.sample()))
    return ys


# ---------------------------------------------------------------- building blocks
def test_delay_line_view_is_newest_first_and_contiguous():
    r = DelayLine(4)
    for v in range(1, 11):
        r.push(float(v))
        view = r.view(4)
        assert view.flags['C_CONTIGUOUS']
        expect = [max(0, v - i) for i in range(4)]
        np.testing.assert_array_equal(view, expect)
        assert r.last() == v and r.at(3) == max(0, v - 3)
        np.testing.assert_array_equal(r.view(2), expect[:2])


def test_model_copy_equals_lfilter():
    rng = np.random.default_rng(3)
    theta = np.array([1.2, -0.5, 0.3, 0.2, -0.1])
    w = rng.standard_normal(300)
    cp = ArxModel(2, 3)
    out = np.empty(300)
    w_prev = 0.0
    for k in range(300):
        out[k] = cp.step(theta, w_prev)     # uses w up to k−1
        w_prev = w[k]
    ref = lfilter(np.r_[0.0, theta[2:]], np.r_[1.0, -theta[:2]], w)
    np.testing.assert_allclose(out, ref, atol=1e-12)


def test_pole_guard_projects_and_detects():
    rng = np.random.default_rng(5)
    for _ in range(200):
        a = rng.standard_normal(rng.integers(1, 12)) * rng.uniform(0.2, 1.5)
        r = pole_radius(a)
        for radius in (0.9, 0.999):
            if abs(r - radius) > 1e-6:
                assert poles_inside(a, radius) == (r < radius)
        a2, changed, rmax = stabilise(a, 0.95)
        assert rmax == pytest.approx(r)
        assert changed == (r >= 0.95)
        assert pole_radius(a2) <= 0.95 + 1e-6


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize('kw,name', [
    ({'n': 0}, 'n'), ({'m': 0}, 'm'), ({'fir_length': 0}, 'fir_length'),
    ({'delta': 0.0}, 'delta'), ({'delta': -1.0}, 'delta'), ({'delta': math.inf}, 'delta'),
    ({'eta': 0.0}, 'eta'), ({'eta': -1e-3}, 'eta'), ({'eta': math.nan}, 'eta'),
    ({'eta': 2.5, 'normalized': True}, 'eta'),
    ({'scheme': 'D'}, 'scheme'), ({'tuning': 'batch'}, 'tuning'),
    ({'regressor': 'magic'}, 'regressor'), ({'modelling_delay': 0}, 'modelling_delay'),
    ({'modelling_delay': 151}, 'modelling_delay'), ({'u_min': 1.0, 'u_max': 0.0}, 'u_min'),
    ({'guard_radius': 1.0}, 'guard_radius'), ({'loop_gain': 0.0}, 'loop_gain'),
    ({'forgetting': 1.5}, 'forgetting'), ({'n': 2.5}, 'n'), ({'seed': -1}, 'seed'),
])
def test_invalid_settings_raise_naming_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        PlantDisturbanceCanceler(**kw)


def test_configure_validates_everything_first():
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20, dither_amplitude=0.5, seed=1)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    _loop(pdc, plant, 200, Dither(0.5, seed=2))
    before = (pdc.settings, pdc.theta, pdc.weights, pdc.diagnostics())
    with pytest.raises(ValueError, match='fir_length'):
        pdc.configure(eta=1e-3, fir_length=0)
    with pytest.raises(ValueError, match='unknown'):
        pdc.configure(etaa=1e-3)
    after = (pdc.settings, pdc.theta, pdc.weights, pdc.diagnostics())
    assert before[0] == after[0] and before[3] == after[3]
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(before[2], after[2])


def test_configure_resizes_and_retunes():
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    _loop(pdc, plant, 100, Dither(0.5, seed=2))
    theta = pdc.theta
    pdc.configure(eta=5e-3, scheme='C')          # takes effect, keeps the model
    assert pdc.scheme == 'C' and pdc.settings['eta'] == 5e-3
    np.testing.assert_array_equal(pdc.theta, theta)
    pdc.configure(fir_length=7)
    assert pdc.weights.shape == (7,) and not pdc.weights.any()
    np.testing.assert_array_equal(pdc.theta, theta)
    pdc.configure(n=2, m=5)
    assert pdc.theta.shape == (7,) and not pdc.theta.any()
    _loop(pdc, plant, 50, Dither(0.5, seed=3))
    assert np.isfinite(pdc.theta).all()


# ---------------------------------------------------------------- contract details
def test_internal_dither_matches_the_dither_generator_and_u_is_c_plus_dither():
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=8, dither_amplitude=0.7, seed=11)
    ref = Dither(0.7, 'uniform', 11)
    plant = ArxPlant([0.3], [1.0], tone=2.0)
    y = plant.step(0.0)
    for _ in range(300):
        u = pdc.step(y)
        assert u == pytest.approx(pdc.c + ref.sample(), abs=1e-12)
        y = plant.step(u)
    assert np.any(np.abs(pdc.weights) > 0)     # the controller did adapt


def test_deterministic_given_inputs():
    def run():
        pdc = PlantDisturbanceCanceler(n=4, m=4, fir_length=30, tuning='offline', scheme='C',
                                       seed=4)
        plant = ArxPlant([0.6, -0.2], [1.0, 0.4], tone=1.0, noise=0.01, seed=9)
        return _loop(pdc, plant, 500, Dither(1.0, seed=5)), pdc.theta, pdc.weights
    a, b = run(), run()
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize('tuning,scheme', [('online', 'A'), ('online', 'B'), ('online', 'C'),
                                           ('offline', 'C')])
def test_non_finite_y_is_counted_and_leaves_the_state_alone(tuning, scheme):
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20, tuning=tuning, scheme=scheme,
                                   u_min=-5.0, u_max=5.0)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    _loop(pdc, plant, 300, Dither(0.5, seed=2))
    theta, P, g, q = pdc.theta, pdc.rls.P.copy(), pdc.g.copy(), pdc.q.copy()
    for bad in (math.nan, math.inf, -math.inf):
        u = pdc.step(bad, dither=0.25)
        assert u == 0.25 and pdc.c == 0.0
    np.testing.assert_array_equal(pdc.theta, theta)
    np.testing.assert_array_equal(pdc.rls.P, P)
    np.testing.assert_array_equal(pdc.g, g)
    np.testing.assert_array_equal(pdc.q, q)
    assert pdc.diagnostics()['bad_samples'] == 3
    # and it goes on controlling afterwards
    u = pdc.step(plant.step(0.0), dither=0.0)
    assert math.isfinite(u)


def test_saturation_is_counted_and_c_is_the_sent_share():
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=10, u_min=-0.1, u_max=0.1)
    u = pdc.step(1.0, dither=0.5)
    assert u == 0.1 and pdc.c == pytest.approx(-0.4)
    assert pdc.diagnostics()['saturated'] == 1


# ---------------------------------------------------------------- identification & tuning
@pytest.mark.parametrize('scheme', ['A', 'B', 'C'])
def test_plant_model_identified_from_the_dither(scheme):
    """No disturbance, tiny η: the RLS model converges to the true ARX plant."""
    a, b = [0.9, -0.4], [0.5, 0.25]
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=10, scheme=scheme, eta=1e-9,
                                   regressor='equation_error')
    _loop(pdc, ArxPlant(a, b, noise=1e-4, seed=1), 2000, Dither(1.0, seed=3))
    np.testing.assert_allclose(pdc.theta, a + b, atol=5e-3)
    np.testing.assert_allclose(pdc.theta_model, a + b, atol=5e-3)


def test_prewhitened_regressor_ignores_the_tone():
    """A tone 20 dB above the dither response: the prewhitened model still finds the plant,
    the paper-literal equation-error one absorbs the tone in its AR part."""
    a, b = [0.5], [1.0, 0.5]
    fits = {}
    for reg in ('prewhitened', 'equation_error'):
        pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=10, scheme='B', eta=1e-12,
                                       regressor=reg)
        _loop(pdc, ArxPlant(a, b, tone=10.0, omega=0.4, noise=1e-3, seed=2), 4000,
              Dither(1.0, seed=4))
        th = pdc.theta_model
        # frequency response of the guarded model at the tone vs the truth
        z = np.exp(-1j * 0.4)
        model = np.polyval(th[3:][::-1], z) * z / (1 - np.polyval(th[:3][::-1], z) * z)
        true = (1.0 + 0.5 * z) * z / (1 - 0.5 * z)
        fits[reg] = abs(model - true) / abs(true)
    assert fits['prewhitened'] < 0.1
    assert fits['equation_error'] > 3 * fits['prewhitened']


def test_online_fxlms_cancels_a_tone_on_a_known_plant():
    plant = ArxPlant([0.5], [1.0, 0.5], tone=1.0, omega=0.3, noise=1e-3, seed=1)
    pdc = PlantDisturbanceCanceler(n=2, m=3, fir_length=20, scheme='B', eta=1e-4, seed=0,
                                   u_min=-10.0, u_max=10.0)
    ys = _loop(pdc, plant, 6000, Dither(0.05, seed=8))
    assert np.isfinite(ys).all()
    after = np.sqrt(np.mean(ys[-600:] ** 2))
    assert 20 * math.log10(math.sqrt(0.5) / after) > 20.0     # the tone alone: 0.707 rms


def test_offline_inverse_model_learns_the_delayed_inverse():
    """Figure 2's offline process: Q·P̂ ≈ z^−Δ once the model has converged."""
    a, b = [0.5], [1.0, 0.5]
    pdc = PlantDisturbanceCanceler(n=1, m=2, fir_length=40, tuning='offline', scheme='C',
                                   modelling_delay=3, mu_inverse=0.05, loop_gain=1e-6)
    _loop(pdc, ArxPlant(a, b, noise=1e-4), 6000, Dither(1.0, seed=1))
    w = np.linspace(0.05, 1.2, 20)     # where s = P̂[δ₂] has its power
    z = np.exp(-1j * w)
    p_true = (1.0 + 0.5 * z) * z / (1 - 0.5 * z)
    q = np.polyval(pdc.q[::-1], z)
    np.testing.assert_allclose(q * p_true, z ** 3, atol=0.05)


def test_guard_projects_marginal_and_rejects_wild_estimates():
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=10, guard_every=5, guard_radius=0.99)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    y = plant.step(0.0)
    for _ in range(20):
        y = plant.step(pdc.step(y, dither=0.1))
    accepted = pdc.theta_model
    # a marginally unstable estimate (poles 1.005, 0.5) is projected onto the guard circle
    pdc.rls.theta[:] = [1.505, -0.5025, 1.0, 0.0]
    pdc._guard(pdc.rls.theta)
    assert pole_radius(pdc.theta_model[:2]) <= 0.99 + 1e-9
    assert pdc.diagnostics()['guard_actions'] == 1
    # a wild one (pole at 6) is rejected: the copies keep the last accepted model
    before = pdc.theta_model
    pdc.rls.theta[:] = [6.0, 0.0, 1.0, 0.0]
    pdc._guard(pdc.rls.theta)
    np.testing.assert_array_equal(pdc.theta_model, before)
    assert pdc.diagnostics()['guard_reverts'] == 1
    assert not np.array_equal(accepted, before)


def test_guard_keeps_the_paper_literal_regressor_bounded_on_the_isolator():
    """Equation-error RLS absorbs the first-mode tone (poles at the unit circle): the guard
    acts and every model copy stays finite."""
    res = simulate({'experiment': 'isolator', 'controller': 'pdc', 'dither': {'amplitude': 1.0},
                    'pdc': {'regressor': 'equation_error', 'eta': 1e-12}})
    assert res.diagnostics['guard_actions'] > 0
    assert res.diagnostics['max_pole_radius'] > 0.99
    assert np.isfinite(res.y).all() and np.isfinite(res.c).all()
    assert np.max(np.abs(res.c)) < 1.0          # with η ≈ 0 the controller stays ≈ silent


def test_simulate_runs_the_pdc_from_the_config():
    res = simulate({'experiment': 'isolator', 'controller': 'pdc', 'samples': 2000,
                    'pdc': {'scheme': 'C'}})
    assert res.y.size == 2000 and np.isfinite(res.y).all()
    assert res.diagnostics['samples'] == 2000
    assert res.theta_final.shape == (22,)
    np.testing.assert_allclose(res.u_cmd, res.c + res.dither, atol=1e-12)


def _sweep_module():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parent.parent / 'scripts' / 'sweep_pdc.py'
    spec = importlib.util.spec_from_file_location('sweep_pdc', path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sweep_seed(att, diverged=False, converged=True):
    return {'attenuation_db': att, 'diverged': diverged, 'converged': converged and not diverged,
            'trend_db': 0.0, 'trend_db_ci95': [-0.5, 0.5], 'convergence_s': 10.0,
            'floor_db_expected': 22.0, 'u_saturated_fraction': 0.0, 'pp_final': 1.0}


def test_sweep_rule_picks_the_smallest_eta_tied_with_the_best_admissible_cell(tmp_path):
    """The rule: admissible = no scheme diverged, every seed converged; the best = the largest
    scheme-B mean; tied = paired interval to the best reaches 0; pick = the smallest tied η."""
    mod = _sweep_module()
    etas, amps, seeds = (1e-9, 1e-8, 1e-7), (1.0, 3.0), 4
    wiggle = np.array([0.3, -0.2, 0.1, -0.2])
    b = {(1e-9, 1.0): (5.0, False), (1e-9, 3.0): (6.0, False),      # slow: not converged
         (1e-8, 1.0): (18.0, True), (1e-8, 3.0): (20.0, True),
         (1e-7, 1.0): (20.2, True), (1e-7, 3.0): (21.0, True)}
    per_seed = {}
    for (eta, amp), (mean, ok) in b.items():
        for s in range(seeds):
            for scheme in 'ABC':
                att = mean + (wiggle[s] if (eta, amp) != (1e-8, 3.0) else -wiggle[s])
                # C diverges on one seed of the cell with the largest B mean
                div = scheme == 'C' and (eta, amp) == (1e-7, 3.0) and s == 2
                per_seed[((scheme, eta, amp), s)] = _sweep_seed(att, div, converged=ok)
    rows = mod.summarise_grid(per_seed, etas, amps, 'ABC', seeds)
    bad = next(r for r in rows if (r['scheme'], r['eta'], r['amplitude']) == ('C', 1e-7, 3.0))
    assert bad['diverged'] == 1 and bad['diverged_seeds'] == [3]
    assert math.isclose(bad['attenuation_db_mean'], 21.0 + (0.3 - 0.2 - 0.2) / 3)
    pick = mod.pick_defaults(per_seed, rows, seeds)
    assert (pick['best']['eta'], pick['best']['amplitude']) == (1e-7, 1.0)
    assert [(c['eta'], c['amplitude']) for c in pick['tied']] == [(1e-8, 3.0), (1e-7, 1.0)]
    assert (pick['eta'], pick['amplitude']) == (1e-8, 3.0)
    assert sorted(map(tuple, pick['admissible'])) == [(1e-8, 1.0), (1e-8, 3.0), (1e-7, 1.0)]
    # without the convergence condition the slow cells are admissible too; they lose on the mean
    loose = mod.pick_defaults(per_seed, rows, seeds, require_converged=False)
    assert len(loose['admissible']) == 5 and (loose['eta'], loose['amplitude']) == (1e-8, 3.0)
    h = mod.highlights(rows, etas, amps, 'ABC')
    assert h['C']['onset'] == {'1': None, '3': 1e-7} and h['A']['onset'] == {'1': None, '3': None}
    assert (h['C']['best']['eta'], h['C']['best']['amplitude']) == (1e-7, 1.0)
    assert (h['A']['best']['eta'], h['A']['best']['amplitude']) == (1e-7, 3.0)
    doc = {'meta': {'command': 'python scripts/sweep_pdc.py', 'seeds': seeds, 'samples': 100,
                    'runs': len(per_seed), 'where': 'here', 'wall_s': 1.0,
                    'defaults': {**mod._defaults(), 'eta': 1e-8, 'amplitude': 3.0},
                    'etas': list(etas), 'amplitudes': list(amps), 'schemes': list('ABC'),
                    'rule': mod.RULE},
           'pick': pick, 'cells': rows, 'runs': mod._runs(per_seed, ('scheme', 'eta', 'amplitude')),
           'pick_without_convergence': loose, 'highlights': mod.highlights(rows, etas, amps, 'ABC')}
    text = mod.grid_markdown(doc)
    assert 'Picked: **η = 1e-08, dither U(±3)**' in text and 'It is the picked cell.' in text
    assert '| 1e-07 | 20.2 [' in text and ' ✗1' in text and ' ~0' in text
    assert 'Smallest η with a diverged seed: U(±1) none, U(±3) 1e-07.' in text
    assert len(doc['runs']) == 3 * len(b) * seeds and doc['runs'][0]['seed'] == 1
    readme = tmp_path / 'README.md'
    readme.write_text(f'# head\n{mod.README_BEGIN}\nold\n{mod.README_END}\n## tail\n')
    assert mod.update_readme(readme, doc)
    text = readme.read_text()
    assert text.startswith('# head\n') and text.endswith(f'{mod.README_END}\n## tail\n')
    assert 'old' not in text and '### The defaults the rule picks' in text
    assert not mod.update_readme(tmp_path / 'missing.md', doc)


def test_sweep_jobs_follow_the_study_seed_rule():
    mod = _sweep_module()
    jobs = mod.grid_jobs((7e-9,), (0.5, 3.0), 'ABC', 2, 500)
    assert len(jobs) == 4 and [len(j['runs']) for j in jobs] == [3] * 4
    seed0, seed1 = jobs[2], jobs[3]           # U(±3), seed offsets 0 and 1
    assert seed0['runs'][1]['key'] == ('B', 7e-9, 3.0)
    over = seed0['runs'][1]['overrides']
    assert over['pdc'] == {'tuning': 'online', 'scheme': 'B', 'eta': 7e-9}
    assert over['dither'] == {'amplitude': 3.0} and 'seed' not in over['plant']
    assert seed1['runs'][0]['overrides']['plant']['seed'] == 2      # config seed 1, shifted by 1
    assert seed1['runs'][0]['overrides']['dither'] == {'amplitude': 3.0, 'seed': 8}
    axes = mod.axes_jobs(('loop_gain',), 1, 500)
    assert [j['runs'][0]['overrides']['pdc'] for j in axes][-1] == {
        'tuning': 'offline', 'scheme': 'C', 'loop_gain': 1.0}


def test_reset_gives_the_same_run_as_a_fresh_controller():
    def drive(pdc):
        plant = ArxPlant([0.6], [1.0, 0.3], tone=1.0, noise=0.01, seed=3)
        return _loop(pdc, plant, 400, Dither(0.5, seed=6))
    pdc = PlantDisturbanceCanceler(n=2, m=3, fir_length=16, scheme='C', seed=2)
    first = drive(pdc)
    pdc.reset()
    assert pdc.diagnostics()['samples'] == 0 and not pdc.theta.any() and not pdc.weights.any()
    np.testing.assert_array_equal(drive(pdc), first)


def test_switching_offline_to_online_starts_fxlms_from_the_offline_controller():
    pdc = PlantDisturbanceCanceler(n=1, m=2, fir_length=20, tuning='offline', scheme='C',
                                   loop_gain=0.5)
    _loop(pdc, ArxPlant([0.5], [1.0, 0.5], tone=0.5), 1500, Dither(0.5, seed=1))
    offline_weights = pdc.weights
    assert np.any(offline_weights)
    pdc.configure(tuning='online')
    np.testing.assert_allclose(pdc.weights, offline_weights)


# ---------------------------------------------------------------- plausibility bound, no raise
@pytest.mark.parametrize('huge', [1e300, -1e300, 2e12])
def test_implausible_y_is_a_bad_sample(huge):
    """|y| > y_limit (default 1e12): exactly like a non-finite y (safe output, state untouched)."""
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20, u_min=-5.0, u_max=5.0)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    _loop(pdc, plant, 300, Dither(0.5, seed=2))
    theta, P, g = pdc.theta, pdc.rls.P.copy(), pdc.g.copy()
    assert pdc.step(huge, dither=0.25) == 0.25 and pdc.c == 0.0
    np.testing.assert_array_equal(pdc.theta, theta)
    np.testing.assert_array_equal(pdc.rls.P, P)
    np.testing.assert_array_equal(pdc.g, g)
    assert pdc.diagnostics()['bad_samples'] == 1
    u = pdc.step(plant.step(0.25), dither=0.1)
    assert math.isfinite(u) and not np.array_equal(pdc.theta, theta)


def test_y_limit_setting_and_validation():
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=5, y_limit=3.0)
    assert pdc.y_limit == 3.0 and pdc.settings['y_limit'] == 3.0
    assert pdc.step(4.0, dither=0.0) == 0.0 and pdc.diagnostics()['bad_samples'] == 1
    pdc.configure(y_limit=math.inf)
    pdc.step(math.inf, dither=0.0)
    assert pdc.diagnostics()['bad_samples'] == 2
    for bad in (0.0, -1.0, math.nan, 'x'):
        with pytest.raises(ValueError, match='y_limit'):
            PlantDisturbanceCanceler(y_limit=bad)
        with pytest.raises(ValueError, match='y_limit'):
            pdc.configure(y_limit=bad)
    assert pdc.y_limit == math.inf


@pytest.mark.parametrize('tuning,scheme', [('online', 'A'), ('online', 'B'), ('online', 'C'),
                                           ('offline', 'B')])
def test_no_input_makes_step_raise_or_poisons_the_state(tuning, scheme):
    """Any mix of huge, non-finite and normal y, u_prev, dither: no exception, u finite and
    within the limits, θ, the model copies and the weights finite; the loop still cancels."""
    rng = np.random.default_rng(5)
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e12, -1e12, 5e-324]
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20, tuning=tuning, scheme=scheme,
                                   eta=1e-3, u_min=-5.0, u_max=5.0, seed=1)
    plant = ArxPlant([0.5], [1.0], tone=1.0)
    dither = Dither(0.5, seed=2)
    y = plant.step(0.0)
    for k in range(3000):
        u_prev, d, yy = None, dither.sample(), y
        if k < 2000:
            r = rng.random()
            if r < 0.05:
                yy = specials[rng.integers(len(specials))]
            elif r < 0.1:
                u_prev = specials[rng.integers(len(specials))]
            elif r < 0.15:
                d = specials[rng.integers(len(specials))]
        u = pdc.step(yy, u_prev=u_prev, dither=d)
        assert -5.0 <= u <= 5.0, (k, u)
        y = plant.step(u)
    assert np.isfinite(pdc.theta).all() and np.isfinite(pdc.weights).all()
    for cp in (pdc._cp_u, pdc._cp_d, pdc._cp_c, pdc._fx._arx):
        assert np.isfinite(cp.y_history).all() and np.isfinite(cp.u_history).all()
    assert np.isfinite(pdc._fx.xbar_line.view()).all()
    diag = pdc.diagnostics()
    assert diag['bad_samples'] > 0 and diag['bad_inputs'] > 0 and 'rls_resets' in diag


@pytest.mark.parametrize('lam', [0.0, 5e-324, 0.1, 0.4999, 1.0000001])
def test_forgetting_below_its_usable_range_is_refused(lam):
    with pytest.raises(ValueError, match=r'forgetting must be in \[0.5, 1.0\]'):
        PlantDisturbanceCanceler(forgetting=lam)


@pytest.mark.parametrize('lam', [0.5, 0.9, 1.0])
def test_forgetting_extremes_keep_the_model_finite(lam):
    pdc = PlantDisturbanceCanceler(n=3, m=3, fir_length=20, forgetting=lam, u_min=-5.0, u_max=5.0)
    plant = ArxPlant([0.5], [1.0], tone=1.0, noise=0.01)
    ys = _loop(pdc, plant, 2000, Dither(0.5, seed=2))
    assert np.isfinite(ys).all() and np.isfinite(pdc.theta).all()
    assert np.isfinite(pdc.rls.P).all() and pdc.rls.trace() > 0.0


def test_rls_overflow_resets_the_model_and_is_counted():
    """An estimate pushed to overflow by absurd (but plausible-bounded) data: θ restored, P = δI,
    counted in rls_resets; the canceler goes on with a finite model."""
    pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=5, u_min=-5.0, u_max=5.0)
    pdc.rls.theta[:] = 1e307
    for k in range(50):
        pdc.step(1e12 if k % 2 else -1e12, dither=1e12 if k % 3 else -1e12)
    assert np.isfinite(pdc.theta).all() and np.isfinite(pdc.rls.P).all()
    d = pdc.diagnostics()
    assert d['rls_resets'] + d['rls_skipped'] > 0


class TestModellingAtTheTone:
    """The regression the schemes feed: with the pole-zero notch the plant model is right at the
    disturbance tone, and the scheme switch reaches it."""

    @staticmethod
    def _model_error(overrides):
        from anc_compose.simulate import simulate
        from anc_control.metrics import model_error_at
        from anc_plants import make_plant

        # from the steady-state start: from rest the model at the tone ends ~0.5 x, ~55 deg off
        # for every notch (docs/experiments.md); the comparison here is the notch's
        res = simulate({'experiment': 'isolator', 'controller': 'pdc', 'samples': 10000,
                        'plant': {'steady_start': True},
                        'pdc': {'eta': 7e-9, 'adapt_gate_deg': 0.0, **overrides}},
                       with_reference=False)
        cfg = res.config
        plant = make_plant('isolator')
        f = plant.params['disturbance_frequency_hz']
        return model_error_at(res.theta_final, cfg['pdc']['n'], cfg['pdc']['m'],
                              complex(plant.frequency_response(f)[0]), f, plant.dt)

    def test_scheme_b_model_is_right_at_the_tone(self):
        ratio, phase = self._model_error({'scheme': 'B'})
        assert abs(ratio - 1.0) <= 0.25 and abs(phase) <= 20.0, (ratio, phase)

    def test_the_fir_notch_alone_misses_the_gain_at_the_tone(self):
        ratio, _ = self._model_error({'scheme': 'B', 'notch_radius': 0.0, 'eta': 1.5e-7})
        assert ratio < 0.5, ratio

    def test_scheme_a_regressing_on_the_controller_output_is_further_off_than_b(self):
        """Scheme A regresses on u = c + δ: while the FxLMS adapts, c carries broadband content
        correlated with the disturbance (the filtered sensor noise and the dither's response),
        which biases A's model; B regresses on the dither alone."""
        err = {}
        for scheme in ('A', 'B'):
            ratio, phase = self._model_error({'scheme': scheme})
            err[scheme] = abs(np.log(ratio)) + abs(np.radians(phase))
        assert err['A'] > 2.0 * err['B'], err

    def test_offline_tuning_models_with_the_fir_notch_whatever_notch_radius_says(self):
        from anc_compose.simulate import simulate

        runs = [simulate({'experiment': 'isolator', 'controller': 'pdc', 'samples': 2000,
                          'pdc': {'tuning': 'offline', 'scheme': 'C', 'notch_radius': rho}},
                         with_reference=False) for rho in (0.0, 0.9)]
        assert np.array_equal(runs[0].u, runs[1].u)

    def test_notch_radius_is_checked(self):
        with pytest.raises(ValueError, match='notch_radius'):
            PlantDisturbanceCanceler(notch_radius=1.0)
        with pytest.raises(ValueError, match="noise_model 'notch'"):
            PlantDisturbanceCanceler(notch_radius=0.5, noise_model='ar')


class TestBlocksEqualReference:
    """The PDC built from the delay line, LMS, FxLMS and ARX-copy blocks replays the trajectories
    recorded with the implementation it replaced (``test/data/pdc_reference.npz``)."""

    @pytest.mark.parametrize('case', sorted(pdc_reference.CASES))
    def test_trajectory_equals_reference(self, case):
        ref = np.load(pdc_reference.REFERENCE)
        params = pdc_reference.CASES[case]
        got = pdc_reference.closed_loop(params)
        # The one departure allowed: a recorded run that sat on its actuator limit (weights far
        # beyond the actuator's reach, a dead controller) for 100 samples and more may differ
        # from where the canceler now restarts its controller; before that, sample for sample.
        u_ref = ref[f'{case}/u']
        rail = np.abs(u_ref) >= params['u_max']
        end = u_ref.size
        diff = np.flatnonzero(np.abs(got['u'] - u_ref) > 1e-9)
        if diff.size and diff[0] >= 100 and rail[diff[0] - 100:diff[0]].all():
            end = int(diff[0])
            assert rail[end:].all(), case            # the recorded run never came back
        for key in ('u', 'd_hat', 'theta', 'weights'):
            want = ref[f'{case}/{key}']
            scale = max(1.0, float(np.max(np.abs(want))))
            cut = end if key in ('u', 'd_hat') else (want.shape[0] if end == u_ref.size else 0)
            if cut:
                np.testing.assert_allclose(got[key][:cut], want[:cut], rtol=0.0,
                                           atol=1e-12 * scale, err_msg=f'{case}: {key}')

    def test_reference_cases_exercise_the_controller(self):
        """The recorded runs are not trivial: the controller's weights moved in every case and
        the bad samples were met."""
        ref = np.load(pdc_reference.REFERENCE)
        for case in pdc_reference.CASES:
            assert np.abs(ref[f'{case}/weights']).max() > 1e-3, case
            assert ref[f'{case}/d_hat'][1000] == 0.0, case


class TestModelAtTone:
    """The core's model diagnostics at the notch's tone estimate."""

    def test_matches_the_model_response_at_the_estimated_tone(self):
        from anc_control.metrics import model_error_at
        pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=8, scheme='B', eta=1e-6,
                                       notch_radius=0.9, guard_every=1)
        assert all(math.isnan(v) for v in pdc.model_at_tone())        # no tone seen yet
        w0 = 0.3
        for k in range(400):                                          # a pure tone: ω̂ → w0
            pdc.step(math.sin(w0 * k), dither=0.0)
        theta = np.array([1.2, -0.6, 0.5, 0.2])
        pdc.load_model(theta)
        pdc._guard(pdc.rls.theta)
        w, gain, phase = pdc.model_at_tone()
        assert w == pytest.approx(w0, abs=1e-3)
        # the same model against itself at ω̂ through the study's independent arithmetic
        b, a = np.r_[0.0, theta[2:]], np.r_[1.0, -theta[:2]]
        z = np.exp(-1j * w)
        resp = np.polyval(b[::-1], z) / np.polyval(a[::-1], z)
        assert gain == pytest.approx(abs(resp), rel=1e-12)
        assert phase == pytest.approx(np.degrees(np.angle(resp)), abs=1e-9)
        ratio, err = model_error_at(theta, 2, 2, resp, w / (2 * np.pi), 1.0)
        assert ratio == pytest.approx(1.0, abs=1e-12) and err == pytest.approx(0.0, abs=1e-9)
        diag = pdc.diagnostics()
        assert diag['model_gain_at_tone'] == gain and diag['tone_rad'] == w

    def test_none_without_a_notch(self):
        pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=8, regressor='equation_error')
        for k in range(50):
            pdc.step(math.sin(0.3 * k), dither=0.1)
        assert all(math.isnan(v) for v in pdc.model_at_tone())


class TestExternalModel:
    """``step(theta=…)``: the model from outside replaces the own estimate, the RLS is not
    updated, and a non-finite model is ignored and counted."""

    def test_external_model_drives_the_copies_and_leaves_the_rls_alone(self):
        theta = np.array([0.5, 0.0, 1.0, 0.0])
        ext = PlantDisturbanceCanceler(n=2, m=2, fir_length=8, guard_every=1, eta=1e-4)
        rng = np.random.default_rng(2)
        for _ in range(100):
            ext.step(float(rng.standard_normal()), dither=0.1, theta=theta)
        np.testing.assert_array_equal(ext.theta, np.zeros(4))          # own RLS untouched
        np.testing.assert_array_equal(ext.theta_model, theta)           # copies run theta
        ext.step(0.5, dither=0.1, theta=np.array([np.nan, 0.0, 1.0, 0.0]))
        assert ext.diagnostics()['bad_theta'] == 1
        np.testing.assert_array_equal(ext.theta_model, theta)           # last accepted kept
        with pytest.raises(ValueError, match=r'shape \(n\+m,\)'):
            ext.step(0.5, theta=np.zeros(3))

    def test_load_model_seeds_the_own_estimator(self):
        pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=8)
        pdc.load_model([0.1, 0.2, 0.3, 0.4])
        np.testing.assert_array_equal(pdc.theta, [0.1, 0.2, 0.3, 0.4])
        with pytest.raises(ValueError, match='finite'):
            pdc.load_model([np.inf, 0, 0, 0])


class TestFreeze:
    """``freeze``: the fixed baseline — the canceler keeps acting (c follows d̂, the dither goes
    on) but holds its plant model, its copies, its noise model and its weights; off resumes from
    the held state; a live setting like any other."""

    @staticmethod
    def _state(pdc):
        return {'theta': pdc.theta, 'theta_model': pdc.theta_model, 'g': pdc.g.copy(),
                'q': pdc.q.copy(), 'h': pdc._h.copy(), 'notch': (pdc._nn, pdc._nd),
                'P': pdc.rls.P.copy()}

    def _assert_held(self, pdc, state):
        for key, value in self._state(pdc).items():
            np.testing.assert_array_equal(value, state[key], err_msg=key)

    @staticmethod
    def _running(tuning='online', samples=1500, **kw):
        pdc = PlantDisturbanceCanceler(n=2, m=2, fir_length=16, tuning=tuning, eta=1e-3,
                                       guard_every=5, notch_radius=0.0, **kw)
        plant = ArxPlant([1.2, -0.5], [0.8, 0.3], tone=1.0, omega=0.4, noise=0.01, seed=3)
        dither = Dither(0.3, seed=5)
        _loop(pdc, plant, samples, dither)
        return pdc, plant, dither

    @pytest.mark.parametrize('tuning', ['online', 'offline'])
    def test_everything_is_held_bit_identical_while_c_follows_the_disturbance(self, tuning):
        pdc, plant, dither = self._running(tuning)
        assert np.abs(pdc.weights).max() > 1e-3                    # it had adapted
        pdc.configure(freeze=True)
        state = self._state(pdc)
        cs = []
        for _ in range(20):
            _loop(pdc, plant, 50, dither)
            self._assert_held(pdc, state)
            cs.append(pdc.c)
        assert np.unique(cs).size == len(cs)                       # c keeps changing with y
        assert pdc.diagnostics()['samples'] == 1500 + 1000

    def test_unfreezing_resumes_from_the_held_state(self):
        pdc, plant, dither = self._running()
        pdc.configure(freeze=True)
        _loop(pdc, plant, 200, dither)
        state = self._state(pdc)
        pdc.configure(freeze=False)
        self._assert_held(pdc, state)                              # nothing reset
        _loop(pdc, plant, 200, dither)
        now = self._state(pdc)
        for key in ('theta', 'theta_model', 'g', 'P'):
            assert not np.array_equal(now[key], state[key]), key

    def test_freeze_at_k_leaves_the_trajectory_up_to_k(self):
        """simulate's stepping on the isolator: a run frozen at sample k is the unfrozen one
        (simulate's own) up to k, and departs from it afterwards."""
        from anc_compose.registry import SECTIONS
        from anc_compose.simulate import make_controller, make_dither, resolve_config

        cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': 1500})
        ref = simulate(cfg, with_reference=False)
        k_freeze = 900
        plant = SECTIONS['plant'].make_core(cfg['plant'])
        ctrl = make_controller('pdc', cfg['pdc'])
        gen = make_dither(cfg.get('dither', {}))
        yk, u_prev = plant.reset(cfg['plant'].get('seed', 0)), None
        y = np.empty(cfg['samples'])
        for k in range(cfg['samples']):
            if k == k_freeze:
                ctrl.configure(freeze=True)
                g = ctrl.g.copy()
            y[k] = yk
            yk = plant.step(ctrl.step(yk, u_prev=u_prev, dither=gen.sample()))
            u_prev = plant.u_applied
        np.testing.assert_array_equal(y[:k_freeze + 1], ref.y[:k_freeze + 1])
        assert not np.array_equal(y, ref.y)
        np.testing.assert_array_equal(ctrl.g, g)

    def test_freeze_survives_configuring_other_parameters(self):
        pdc, plant, dither = self._running()
        pdc.configure(freeze=True)
        pdc.configure(eta=2e-3, reset_threshold=25.0, delta=100.0)
        assert pdc.freeze and pdc.settings['freeze'] is True
        state = self._state(pdc)
        _loop(pdc, plant, 100, dither)
        self._assert_held(pdc, state)
        pdc.configure(n=3)                                  # re-built model, still frozen
        assert pdc.freeze
        _loop(pdc, plant, 100, dither)
        np.testing.assert_array_equal(pdc.theta, np.zeros(5))

    def test_bad_samples_and_an_external_model_while_frozen(self):
        pdc, plant, dither = self._running()
        pdc.configure(freeze=True)
        state = self._state(pdc)
        assert pdc.step(math.nan, dither=0.25) == 0.25                  # the safe output
        pdc.step(0.1, dither=0.0, theta=np.array([0.1, 0.0, 1.0, 0.0]))  # ignored
        for _ in range(10):
            pdc.step(0.1, dither=0.0)
        self._assert_held(pdc, state)
        assert pdc.diagnostics()['bad_samples'] == 1

    def test_reset_settings_reach_the_plant_model(self):
        pdc, plant, dither = self._running()
        th = pdc.theta
        pdc.configure(reset_threshold=25.0, reset_value=50.0)
        np.testing.assert_array_equal(pdc.theta, th)                   # nothing reset
        assert (pdc.rls.reset_threshold, pdc.rls.reset_value) == (25.0, 50.0)
        assert pdc.diagnostics()['rls_change_resets'] == 0
        with pytest.raises(ValueError, match='reset_value'):
            pdc.configure(reset_value=0.0)
        assert pdc.rls.reset_value == 50.0
