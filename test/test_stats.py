"""Study statistics: t intervals and paired differences against scipy.stats, the verdict rule,
divergence and flattening labels, the analytic dither floor, and the seed jobs."""
import math

import numpy as np
import pytest
from scipy import stats as sps

from anc_control.metrics import expected_floor_db, flat_trend, flat_trend_db, has_flattened, is_diverged
from anc_control.stats import mean_ci, paired_difference, verdict


class TestIntervals:
    def test_mean_ci_is_scipys_t_interval(self):
        rng = np.random.default_rng(3)
        for n in (2, 3, 10, 31):
            x = rng.normal(5.0, 2.0, n)
            mean, (lo, hi) = mean_ci(x)
            ref_lo, ref_hi = sps.t.interval(0.95, n - 1, loc=x.mean(), scale=sps.sem(x))
            assert mean == pytest.approx(x.mean(), abs=1e-12)
            assert lo == pytest.approx(ref_lo, abs=1e-12) and hi == pytest.approx(ref_hi, abs=1e-12)

    def test_paired_difference_is_scipys_paired_t(self):
        rng = np.random.default_rng(4)
        a = rng.normal(20.0, 1.5, 10)
        b = a - rng.normal(0.7, 0.4, 10)
        d = paired_difference(a, b)
        ci = sps.ttest_rel(a, b).confidence_interval(0.95)
        assert d['mean_db'] == pytest.approx(float(np.mean(a - b)), abs=1e-12)
        assert d['ci95'][0] == pytest.approx(ci.low, abs=1e-12)
        assert d['ci95'][1] == pytest.approx(ci.high, abs=1e-12)
        assert d['seeds'] == 10 and d['excluded'] == 0

    def test_diverged_seeds_are_left_out_of_the_pairs(self):
        a = np.array([10.0, 11.0, math.nan, 12.0, 10.5])
        b = np.array([9.0, 9.5, 9.0, math.nan, 9.8])
        d = paired_difference(a, b)
        keep = [0, 1, 4]
        ci = sps.ttest_rel(a[keep], b[keep]).confidence_interval(0.95)
        assert d['seeds'] == 3 and d['excluded'] == 2
        assert d['ci95'] == pytest.approx([ci.low, ci.high], abs=1e-12)

    def test_one_value_has_no_interval_and_nan_is_refused(self):
        mean, ci = mean_ci([3.0])
        assert mean == 3.0 and all(math.isnan(v) for v in ci)
        with pytest.raises(ValueError, match='non-finite'):
            mean_ci([1.0, math.nan])


class TestVerdict:
    def test_rule(self):
        assert verdict([0.2, 1.5]) == 'agree'
        assert verdict([-2.0, -0.1]) == 'disagree'
        assert verdict([-0.3, 0.4]) == 'disagree'           # inside ±0.5 dB: no difference
        assert verdict([-0.3, 0.6]) == 'not resolved'
        assert verdict([-3.0, 4.0]) == 'not resolved'
        assert verdict([math.nan, math.nan]) == 'not resolved'
        assert verdict([-1.5, -0.2], expected_sign=-1) == 'agree'


class TestLabels:
    def test_output_above_uncontrolled_is_diverged(self):
        rng = np.random.default_rng(0)
        ref = np.sin(0.1 * np.arange(2000))
        assert not is_diverged(ref, 0.1 * ref + 0.01 * rng.standard_normal(2000))
        assert is_diverged(ref, 1.5 * ref)
        bad = 0.1 * ref
        bad[10] = math.nan
        assert is_diverged(ref, bad)
        assert is_diverged(ref, 0.1 * ref, u=np.r_[np.zeros(5), math.inf])

    def test_flattening(self):
        n = 10000
        centres = np.arange(50, n, 100.0)
        assert has_flattened(centres, 20.0 + 0.2 * np.sin(centres), n)
        rising = 5.0 + 4.0 * centres / n                       # +2 dB over the second half
        assert not has_flattened(centres, rising, n)
        assert flat_trend_db(centres, rising, n) == pytest.approx(2.0, rel=1e-6)
        assert has_flattened(centres, 5.0 + 1.6 * centres / n, n)   # +0.8 dB: flat enough
        assert not has_flattened(centres, 30.0 - 10.0 * centres / n, n)
        assert not has_flattened(centres[:2], np.zeros(2), n)

    def test_a_noisy_plateau_is_flat_and_a_noisy_rise_is_not(self):
        rng = np.random.default_rng(8)
        n = 10000
        centres = np.arange(280, n, 560.0)                     # the isolator's windows
        plateau = 20.0 + rng.normal(0.0, 2.0, centres.size)
        plateau[-1] += 2.0                                     # one high last window
        assert has_flattened(centres, plateau, n)
        rising = 6.0 + 4.4 * centres / n + rng.normal(0.0, 0.3, centres.size)   # +2.2 dB
        assert not has_flattened(centres, rising, n)
        trend, (lo, hi) = flat_trend(centres, rising, n)
        assert lo > 1.0 and lo < trend < hi

    def test_a_diverging_pdc_run_is_labelled_diverged(self):
        """The paper-literal PDC on the isolator from rest (the equation-error regressor, no
        adaptation gate, no supervisor) runs away with the shipped step: y above the uncontrolled level,
        controller restarts in the tail and a plant model more than 90° off at the tone. The seed
        job labels it diverged with its reasons, and the study row shows 'diverged 1/1' instead of
        a dB figure and leaves it out of the mean and the pairs. (With the shipped 30° gate the
        same regressor's models keep moving, so the gate holds the FxLMS and the run stays near
        0 dB.)"""
        from anc_suite import study
        from anc_suite.study import aggregate, tables

        over = {'pdc': {'regressor': 'equation_error', 'adapt_gate_deg': 0.0, 'supervisor': False},
                'plant': {'actuation_topic': 'pdc/u'}}
        good = {'plant': {'actuation_topic': 'pdc/u'}}
        supervised = {'pdc': {**over['pdc'], 'supervisor': True}, 'plant': over['plant']}
        job = {'plant': 'isolator', 'samples': 10000, 'seed': 0,
               'runs': [{'key': 'literal', 'controller': 'pdc', 'overrides': over},
                        {'key': 'default', 'controller': 'pdc', 'overrides': good},
                        {'key': 'supervised', 'controller': 'pdc', 'overrides': supervised}]}
        out = {r['key']: r['metrics'] for r in study.run_seed_group(job)}
        assert out['literal']['diverged'] and out['literal']['label'] == 'diverged'
        assert 'worse than uncontrolled' in out['literal']['diverged_reasons'], out['literal']
        assert out['literal']['model_off'], out['literal']
        assert not out['default']['diverged'] and out['default']['attenuation_db'] > 5
        # the same literal PDC supervised (the file's supervisor settings) does not run away
        assert not out['supervised']['diverged'] and out['supervised']['attenuation_db'] > 5
        per_seed = {}
        for key, m in out.items():
            per_seed[(key, 0)] = {**m, 'bag': '', 'samples_per_s': 0.0}
        fields = aggregate._stats_fields(per_seed, 'literal', 1)
        assert fields['diverged'] == 1 and math.isnan(fields['attenuation_db_mean'])
        row = {'id': 'isolator/x', 'attenuation_db': out['literal']['attenuation_db'], **fields}
        assert tables._mean_cell(row) == 'diverged 1/1'


def test_expected_floor_matches_a_long_sampled_floor():
    """The analytic floor (dither variance through h, plus the sensor noise) against the sampled
    response of the isolator to a long uniform dither."""
    from anc_plants import make_plant

    plant = make_plant('isolator')
    n = 200_000
    h = plant.impulse_response(4000)
    rng = np.random.default_rng(11)
    a, noise = 3.0, 0.05
    dith = rng.uniform(-a, a, n)
    y = np.convolve(dith, h)[:n] + noise * rng.standard_normal(n)
    ref = 9.0 * np.sqrt(2) * np.sin(0.3 * np.arange(n))            # rms 9
    sampled = 20 * math.log10(9.0 / np.sqrt(np.mean(y[n // 2:] ** 2)))
    expected = expected_floor_db(ref, h, a * a / 3.0, noise, fraction=0.5)
    assert expected == pytest.approx(sampled, abs=0.3)


def test_seed_group_equals_simulate():
    """Sharing the uncontrolled and floor runs inside a seed group changes no number."""
    from anc_compose.simulate import simulate
    from anc_suite import study
    from anc_suite.study import runs

    over = runs._overrides('duct', {'pdc': {'scheme': 'B'}}, 2)
    over['plant']['actuation_topic'] = 'pdc/u'
    job = {'plant': 'duct', 'samples': 1500, 'seed': 2, 'floors': True,
           'runs': [{'key': 'pdc', 'controller': 'pdc', 'overrides': over}]}
    m = study.run_seed_group(job)[0]['metrics']
    ref = simulate({'experiment': 'duct', 'controller': 'pdc', 'samples': 1500, **over}).metrics
    for key in ('attenuation_db', 'floor_db', 'pp_final', 'convergence_s'):
        assert m[key] == ref[key], key


def test_pdc_seeds_script(tmp_path):
    """scripts/pdc_seeds.py: schemes over seeds with a PDC setting changed, JSON out."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / 'scripts' / 'pdc_seeds.py'
    out = tmp_path / 'p.json'
    proc = subprocess.run([sys.executable, str(script), '--set', 'eta=3e-7', '--schemes', 'A', 'B',
                           '--seeds', '2', '--samples', '800', '--workers', '1', '--json', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert doc['pdc'] == {'eta': 3e-7} and set(doc['schemes']) == {'A', 'B'}
    assert [(p['a'], p['b']) for p in doc['pairs']] == [('B', 'A')] and doc['pairs'][0]['seeds'] <= 2


@pytest.mark.ros
def test_seed_one_models_from_the_graph_equal_simulate(tmp_path):
    """Seed 1's PDC model snapshots, taken from the controller in the node graph, are the ones
    simulate keeps (the study no longer re-runs seed 1 in-process for them)."""
    from anc_compose.simulate import simulate
    from anc_suite.study import graph_runs, measures, runs

    n, every = 1500, 300
    over = runs._overrides('isolator', {'pdc': {'scheme': 'B'}}, 0)
    over.setdefault('plant', {})['actuation_topic'] = 'pdc/u'
    ends: dict = {}
    _counters, models = graph_runs._graph_run('isolator', 'pdc', n, over, tmp_path / 'bag', 'iso-b',
                                        lambda k: None, every, ends)
    cfg = runs._config('isolator', 'pdc', n, over)
    res = simulate(cfg, with_reference=False, model_every=every)
    snaps = [(k, th) for k, th in models if k != 'final']
    assert [k for k, _ in snaps] == [k for k, _ in res.model_history] == [300, 600, 900, 1200, 1500]
    for (_, a), (_, b) in zip(snaps, res.model_history, strict=True):
        np.testing.assert_array_equal(a, b)
    final = next(th for k, th in models if k == 'final')
    np.testing.assert_array_equal(final, res.theta_final)
    m = measures.model_metrics(cfg, models)
    assert math.isfinite(m['model_gain_ratio_at_tone']) and len(m['model_at_tone_history']) == 5
    # what the diverged rule reads of the graph's controller: its running model, its tail resets
    np.testing.assert_array_equal(ends['theta_model'], res.model_history[-1][1])
    assert ends['resets_in_tail'] == simulate(cfg, with_reference=False).resets_in_tail == 0
