"""The study's non-stationary runs (anc_suite.study.scenarios): the change lands where it is stated, the
re-convergence metric, the job layout that shares samples with the study's runs, the statistics
over seeds. The runs inside a whole study are checked on the quick study in test_study.py."""
import math

import numpy as np
import pytest

from anc_control.metrics import reconvergence
from anc_suite import study
from anc_suite.study import runs, scenarios, seeds
from anc_suite.study.scenarios import Scenario

SCEN = scenarios.SCENARIOS[0]


def _curve(n_windows, change_dip, final, tau, noise=0.0, seed=0):
    """A post-change running attenuation: starts at ``change_dip`` dB, recovers exponentially
    (time constant ``tau`` windows) to ``final`` dB, plus white scatter."""
    k = np.arange(n_windows, dtype=float)
    rng = np.random.default_rng(seed)
    return final + (change_dip - final) * np.exp(-k / tau) + noise * rng.standard_normal(n_windows)


class TestReconvergence:
    """anc_control.metrics.reconvergence on synthetic running-attenuation curves."""

    W = 500

    def test_recovery_time_is_the_first_window_back_within_1_db(self):
        db = _curve(20, 8.0, 18.0, 2.0)
        # 18 − 10·exp(−k/2) >= 17 first at k = ceil(2·ln 10) = 5
        r = reconvergence(db, 18.0, self.W, 20 * self.W)
        assert r == {'reconverged': True, 'samples': 5 * self.W}
        # the tolerance is one-sided and 1 dB: with a 3 dB tolerance it comes back sooner
        assert reconvergence(db, 18.0, self.W, 20 * self.W, tolerance_db=3.0)['samples'] == 3 * self.W

    def test_a_run_that_falls_straight_to_its_new_level_took_no_time(self):
        db = np.full(16, 9.0)
        db[0] = 8.5                                    # less than 1 dB below the final level
        assert reconvergence(db, 9.0, self.W, 16 * self.W) == {'reconverged': True, 'samples': 0}

    def test_a_curve_still_rising_has_not_reconverged(self):
        db = np.linspace(5.0, 20.0, 16)                # +7.5 dB over the second half
        assert reconvergence(db, 19.0, self.W, 16 * self.W) == {'reconverged': False, 'samples': None}

    def test_scatter_does_not_make_a_plateau_a_trend(self):
        db = _curve(16, 10.0, 17.0, 1.5, noise=1.5, seed=3)
        r = reconvergence(db, 17.0, self.W, 16 * self.W)
        assert r['reconverged'] and 0 < r['samples'] <= 6 * self.W

    def test_no_level_or_no_windows(self):
        assert not reconvergence(np.full(10, 5.0), math.nan, self.W, 10 * self.W)['reconverged']
        assert not reconvergence(np.zeros(0), 5.0, self.W, 0)['reconverged']
        assert not reconvergence(np.full(10, -5.0), 5.0, self.W, 10 * self.W)['reconverged']


class TestTheChange:
    """The scenario's plant changes the disturbance at the stated sample, phase-continuously,
    to the stated frequency."""

    @staticmethod
    def _frequency(d, dt):
        from scipy.signal import hilbert

        phase = np.unwrap(np.angle(hilbert(d - d.mean())))
        inner = slice(d.size // 10, d.size - d.size // 10)  # the Hilbert transform's ends ring
        t = np.arange(d.size)[inner] * dt
        return np.polyfit(t, phase[inner], 1)[0] / (2 * np.pi)

    def test_disturbance_steps_at_the_change_sample(self):
        from anc_compose.simulate import resolve_config, simulate
        from anc_plants import make_plant

        k0, n = SCEN.lengths(quick=True)
        run = seeds._scenario_run(SCEN, 'B', 0, quick=True)
        res = simulate(resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': n,
                                       **run['overrides']}), with_reference=False)
        base = make_plant('isolator', noise_std=0.0)
        f0 = base.params['disturbance_frequency_hz']
        d0 = np.array([base.d] + [(base.step(0.0), base.d)[1] for _ in range(n - 1)])
        # the disturbance path does not depend on u: up to k0 − 1 the same samples; from k0 on
        # they part (smoothly: the force changes frequency, not value), by a lot within 7 periods
        np.testing.assert_array_equal(res.d[:k0], d0[:k0])
        assert res.d[k0] != d0[k0]
        assert np.max(np.abs(res.d[k0:k0 + 1000] - d0[k0:k0 + 1000])) > 1.0
        assert np.all(np.abs(np.diff(res.d[k0 - 5:k0 + 5])) < 0.5)  # no jump in d at the change
        assert self._frequency(res.d[k0 - 2000:k0], res.dt) == pytest.approx(f0, rel=2e-3)
        assert self._frequency(res.d[n - 2000:], res.dt) == pytest.approx(SCEN.factor * f0, rel=2e-3)


class TestJobs:
    """Seeds 2 … N of a scenario scheme whose study run has the change's length replace that
    run: the study run's metrics come from the scenario run's samples before the change."""

    def test_layout(self):
        specs = list(study.RUNS)
        jobs = seeds._seed_jobs(specs, study.SAMPLES, 3, False, seeds._scenarios_of(specs), False)
        first = jobs[0]
        assert first['seed'] == 0 and [r['key'] for r in first['runs']] == [
            SCEN.run_id(s) for s in SCEN.schemes]
        assert all(r['curve'] and 'prefix' not in r for r in first['runs'])
        for seed in (1, 2):
            job = next(j for j in jobs if j['plant'] == 'isolator' and j['seed'] == seed
                       and not j.get('model_only'))
            keys = [r['key'] for r in job['runs']]
            for s in SCEN.schemes:
                assert SCEN.base(s) not in keys and SCEN.run_id(s) in keys
                run = job['runs'][keys.index(SCEN.run_id(s))]
                assert run['prefix']['key'] == SCEN.base(s) and run['samples'] == SCEN.samples
                assert run['overrides']['plant']['seed'] == 1 + seed
                assert run['overrides']['plant']['schedule_time_s'] == [(SCEN.change_sample - 1) * 0.05]
        assert seeds._scenarios_of([s for s in specs if s.id == 'isolator/str']) == []

    def test_prefix_metrics_equal_the_separate_run(self):
        tiny = Scenario(id='isolator/tiny', plant='isolator', param='disturbance_frequency_hz',
                        factor=0.95, change_sample=1200, samples=1800, quick=(1200, 1800),
                        schemes=('B',), description='', why='')
        base = runs._overrides('isolator', runs._pdc('online', 'B'), 1)
        base['plant']['actuation_topic'] = 'pdc/u'
        alone = study.run_seed_group({'plant': 'isolator', 'samples': 1200, 'seed': 1, 'runs': [
            {'key': 'isolator/pdc-online-B', 'controller': 'pdc', 'overrides': base}]})
        run = seeds._scenario_run(tiny, 'B', 1, quick=False)
        assert run['base_overrides'] == base
        run['prefix'] = {'key': 'isolator/pdc-online-B', 'overrides': base}
        shared = study.run_seed_group({'plant': 'isolator', 'samples': 1200, 'seed': 1,
                                       'runs': [run]})
        assert [i['key'] for i in shared] == ['isolator/pdc-online-B', 'isolator/tiny/pdc-online-B']
        a, b = alone[0]['metrics'], shared[0]['metrics']
        assert set(a) == set(b)
        for key in a:
            assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key
        m = shared[1]['metrics']
        assert m['attenuation_before_db'] == a['attenuation_db']
        assert m['change_sample'] == 1200 and m['samples'] == 1800 and m['window'] == 560


class TestOverSeeds:
    """Means and intervals over the seeds; diverged and not re-converged seeds are counted."""

    @staticmethod
    def _m(before, after, rec, diverged=False):
        return {'attenuation_before_db': before, 'attenuation_after_db': after,
                'converged_before': not diverged, 'reconverged': rec is not None and not diverged,
                'reconvergence_samples': rec, 'diverged': diverged, 'samples': 18000,
                'change_sample': 10000, 'window': 560, 'dt': 0.05}

    def _per_seed(self):
        rng = np.random.default_rng(2)
        per = {}
        for s in range(10):
            common = rng.normal(0.0, 1.0)
            per[(SCEN.run_id('A'), s)] = self._m(12 + common, 9 + common, 0)
            per[(SCEN.run_id('B'), s)] = self._m(20 + common, 17 + common + rng.normal(0, 0.2),
                                                 2240 + 560 * (s % 3))
            per[(SCEN.run_id('C'), s)] = self._m(20 + common, 16.5 + common,
                                                 None if s == 4 else 2240, diverged=s == 7)
        return per

    def test_rows_and_comparisons(self):
        [row] = scenarios.scenario_rows(self._per_seed(), 10, quick=False)
        by = {r['scheme']: r for r in row['runs']}
        assert row['change']['sample'] == SCEN.change_sample
        assert row['change']['time'] == pytest.approx(SCEN.change_sample * 0.05)
        assert by['C']['diverged'] == 1 and by['C']['diverged_seeds'] == [8]
        assert by['C']['not_reconverged'] == 1 and by['C']['not_reconverged_seeds'] == [5]
        assert by['C']['attenuation_after_db_seeds'][7] is None
        assert by['C']['reconvergence_samples_seeds'][4] is None
        assert by['A']['reconvergence_samples_mean'] == 0.0
        assert by['B']['reconvergence_samples_mean'] == pytest.approx(2240 + 560 * 0.9)
        assert by['B']['reconvergence_s_mean'] == pytest.approx(by['B']['reconvergence_samples_mean']
                                                                * 0.05)
        lo, hi = by['B']['attenuation_after_db_ci95']
        assert lo < by['B']['attenuation_after_db_mean'] < hi
        cmp = {(c['a'][-1], c['b'][-1], c['metric']): c for c in row['comparisons']}
        assert len(cmp) == 6
        ba = cmp[('B', 'A', 'attenuation_after_db')]
        assert ba['mean_db'] == pytest.approx(8.0, abs=0.2) and ba['verdict'] == 'agree'
        assert ba['seeds'] == 10 and ba['excluded'] == 0
        # re-converging later is the wrong side for the claim "re-converges sooner"
        assert cmp[('B', 'A', 'reconvergence_samples')]['verdict'] == 'disagree'
        ca = cmp[('C', 'A', 'reconvergence_samples')]
        assert ca['seeds'] == 8 and ca['excluded'] == 2               # diverged + not re-converged
        text = scenarios.scenarios_section({'scenarios': [row]})
        assert text.startswith('## Conclusion 3 under its own condition')
        assert f'`{SCEN.run_id("B")}`' in text and '**agree**' in text
