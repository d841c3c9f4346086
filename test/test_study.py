"""`anc study --quick`: every run id through the node graph, bags, report, figures, JSON; statistics
over seeds, paired comparisons and the verdicts drawn from them."""
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from anc_compose.experiment import EXPERIMENTS
from anc_suite import study

FIELDS = {'id', 'plant', 'controller', 'architecture', 'attenuation_db', 'paper_db', 'pp_initial',
          'pp_final', 'convergence_s', 'floor_db', 'samples', 'bag', 'seeds', 'attenuation_db_mean',
          'attenuation_db_ci95', 'diverged', 'converged', 'floor_db_expected', 'floor_db_linearised',
          'attenuation_db_pp', 'attenuation_db_pp_mean', 'attenuation_db_pp_ci95', 'label',
          'diverged_reasons', 'trend_db_ci95', 'beats_expected_floor_seeds'}
SEEDS = 3
#: every row of the study, in its order (the paper's rows, then a feedback IMC row per plant)
RUN_IDS = [spec.id for spec in study.RUNS]


def _anc(*args, timeout=300):
    return subprocess.run([sys.executable, '-m', 'anc_suite.cli', *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope='module')
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp('study')
    proc = _anc('study', '--quick', '--seeds', str(SEEDS), '--out', str(out),
                '--json', str(out / 'copy.json'))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads((out / 'study.json').read_text()), proc


def test_every_run_with_every_field(quick_study):
    _out, doc, _proc = quick_study
    assert [r['id'] for r in doc['runs']] == RUN_IDS
    assert {f'{p}/imc' for p in study.SAMPLES} <= set(RUN_IDS)
    for run in doc['runs']:
        assert FIELDS <= set(run), run['id']
        for key in ('attenuation_db', 'pp_initial', 'pp_final', 'convergence_s', 'floor_db'):
            assert math.isfinite(run[key]), (run['id'], key)
        assert run['samples'] == study.QUICK_SAMPLES[run['plant']]
        assert run['seeds'] == SEEDS and len(run['attenuation_db_seeds']) == SEEDS
        assert isinstance(run['converged'], bool) and 0 <= run['diverged'] <= SEEDS
        # seed 1 is the graph run (the bag); the mean is over the seeds that did not diverge
        assert run['attenuation_db_seeds'][0] == round(run['attenuation_db'], 4)
        kept = [v for i, v in enumerate(run['attenuation_db_seeds']) if i + 1 not in run['diverged_seeds']]
        if kept:
            assert run['attenuation_db_mean'] == pytest.approx(sum(kept) / len(kept), abs=1e-3)
        if len(kept) >= 2:
            lo, hi = run['attenuation_db_ci95']
            assert lo <= run['attenuation_db_mean'] <= hi
            lo, hi = run['attenuation_db_pp_ci95']
            assert lo <= run['attenuation_db_pp_mean'] <= hi
        # converged = an equivalence test: the trend interval inside ±1 dB
        assert run['label'] in ('converged', 'still improving', 'falling', 'undetermined', 'diverged',
                                'model off')
        assert run['converged'] == (run['label'] == 'converged')
        if run['converged']:
            lo, hi = run['trend_db_ci95']
            assert -1.0 < lo and hi < 1.0, run['id']
        assert (run['label'] == 'diverged') == bool(run['diverged_reasons'])
        # the exact floor: no run beats it (that would be an error of the study)
        assert run['beats_expected_floor_seeds'] == [], run['id']


def test_the_study_starts_from_rest_and_has_no_errors(quick_study):
    _out, doc, _proc = quick_study
    assert doc['start'] == 'rest'
    assert doc['errors'] == []
    assert 'superposition' in doc['floor_rule'] and 'inside ±1 dB' in doc['converged_rule']
    measures = {(c['a'], c['b']): c['measure'] for c in doc['comparisons']}
    assert measures[('magnetostrictive/str', 'magnetostrictive/pdc-online-B')] == 'p-p'
    assert all(m == 'rms' for (a, _b), m in measures.items() if a.startswith('isolator/'))


def test_pdc_runs_report_their_model_at_the_tone(quick_study):
    out, doc, _proc = quick_study
    for run in doc['runs']:
        has = 'model_gain_ratio_at_tone' in run and 'model_phase_error_deg_at_tone' in run
        assert has == (run['controller'] == 'pdc'), run['id']
        if has and math.isfinite(run['model_gain_ratio_at_tone']):
            assert run['model_gain_ratio_at_tone'] > 0
            assert -180.0 < run['model_phase_error_deg_at_tone'] <= 180.0
    assert "## The PDC's plant model at the disturbance frequency" in (out / 'report.md').read_text()


class TestModelErrorAt:
    """anc_control.metrics.model_error_at against scipy's frequency response of the same ARX
    model."""

    THETA = np.array([1.2, -0.5, 0.3, 0.2])      # a_1, a_2, b_1, b_2 (stable)

    def _true(self, theta, f, dt):
        from scipy.signal import freqz

        b = np.concatenate(([0.0], theta[2:]))
        a = np.concatenate(([1.0], -theta[:2]))
        _, h = freqz(b, a, worN=[2 * np.pi * f * dt])
        return complex(h[0])

    def test_the_true_model_has_no_error(self):
        from anc_control.metrics import model_error_at

        g = self._true(self.THETA, 0.07, 1.0)
        ratio, phase = model_error_at(self.THETA, 2, 2, g, 0.07, 1.0)
        assert ratio == pytest.approx(1.0, abs=1e-12) and phase == pytest.approx(0.0, abs=1e-9)

    def test_gain_and_phase_errors_are_measured(self):
        from anc_control.metrics import model_error_at

        f, dt = 0.07, 1.0
        g = self._true(self.THETA, f, dt)
        scaled = self.THETA.copy()
        scaled[2:] *= 0.5                              # half the gain at every frequency
        ratio, phase = model_error_at(scaled, 2, 2, g, f, dt)
        assert ratio == pytest.approx(0.5, abs=1e-12) and phase == pytest.approx(0.0, abs=1e-9)
        # a true plant with one more sample of delay: the model leads it by 2*pi*f*dt
        ratio, phase = model_error_at(self.THETA, 2, 2, g * np.exp(-2j * np.pi * f * dt), f, dt)
        assert ratio == pytest.approx(1.0, abs=1e-12)
        assert phase == pytest.approx(np.degrees(2 * np.pi * f * dt), abs=1e-9)

    def test_a_non_finite_model_gives_nan(self):
        from anc_control.metrics import model_error_at

        ratio, phase = model_error_at([np.nan, 0, 0, 0], 2, 2, 1.0 + 0j, 0.1, 1.0)
        assert math.isnan(ratio) and math.isnan(phase)


def test_comparisons_and_sensitivity(quick_study):
    _out, doc, _proc = quick_study
    pairs = [(c['a'], c['b']) for c in doc['comparisons']]
    iso = 'isolator/pdc-online-'
    for pair in ((iso + 'B', iso + 'A'), (iso + 'C', iso + 'A'), (iso + 'B', iso + 'C'),
                 (iso + 'B', 'isolator/pdc-offline-C')):
        assert pair in pairs
    for plant in EXPERIMENTS:
        assert any(a == f'{plant}/str' and b.startswith(f'{plant}/pdc') for a, b in pairs)
    for c in doc['comparisons']:
        assert {'a', 'b', 'mean_db', 'ci95', 'seeds', 'verdict'} <= set(c)
        assert c['verdict'] in ('agree', 'disagree', 'not resolved')
        assert c['seeds'] + c['excluded_diverged'] == SEEDS
    cells = {(c['noise_std'], c['u_limit']) for c in doc['str_sensitivity']}
    assert cells == {(ns, lim) for ns in (0.005, 0.05, 0.5) for lim in (10.0, 100.0)}
    assert all(c['seeds'] == min(SEEDS, study.SENSITIVITY_SEEDS) for c in doc['str_sensitivity'])


def test_json_copy_and_report(quick_study):
    out, doc, proc = quick_study
    assert json.loads((out / 'copy.json').read_text())['runs'] == doc['runs']
    report = (out / 'report.md').read_text()
    for run_id in RUN_IDS:
        assert f'`{run_id}`' in report
    verdicts = re.findall(r'^- ([1-4])\. .* — \*\*([^*]+)\*\*: ', report, flags=re.M)
    assert [n for n, _v in verdicts] == ['1', '2', '3', '4']            # the four conclusions
    assert '25.1 dB' in report                                         # the duct discrepancy
    assert ('| run | architecture | paper dB | our dB rms, mean [95 % CI] | '
            'our dB p-p, mean [95 % CI] | seeds |') in proc.stdout
    assert '## Paired comparisons' in report and '## STR sensitivity' in report


def test_figures_readable(quick_study):
    out, _doc, _proc = quick_study
    pngs = sorted((out / 'figures').glob('*.png'))
    assert len(pngs) >= 9
    for png in pngs:
        data = png.read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10_000, png.name


def test_attenuation_equals_bag_analyze(quick_study):
    """study.json's attenuation for each run is what `anc bag analyze` says of that run's bag."""
    out, doc, _proc = quick_study
    for run in doc['runs']:
        bag = out / run['bag']
        result = out / f'{run["id"].replace("/", "-")}.json'
        proc = _anc('bag', 'analyze', str(bag), '--json', str(result))
        assert proc.returncode == 0, proc.stderr
        analyzed = json.loads(result.read_text())
        # a lockstep plant re-sends y(k) while it waits for u(k) (resend_period_s): the same
        # sample again, which the reader drops; another value would be another source
        assert analyzed['gaps'] == 0 and analyzed['conflicting_duplicates'] == 0
        assert abs(analyzed['attenuation_db'] - run['attenuation_db']) <= 0.1, run['id']


def test_study_ordering_matches_paper_qualitatively(quick_study):
    """The STR beats every PDC architecture on each plant; even the shortened runs of the isolator
    and the stack PDCs attenuate. The duct PDC's quick run (2400 samples from rest) is shorter
    than its models take to settle, so the adaptation gate still holds its FxLMS: it must not
    run away (it reads the dither's own cost, within 1 dB of the uncontrolled level)."""
    _out, doc, _proc = quick_study
    rows = {r['id']: r for r in doc['runs']}
    for plant in EXPERIMENTS:
        pdcs = [r for i, r in rows.items() if i.startswith(plant + '/pdc')]
        assert rows[f'{plant}/str']['attenuation_db'] > max(r['attenuation_db'] for r in pdcs)
        if plant == 'duct':
            assert all(-1.0 < r['attenuation_db'] <= 0.5 for r in pdcs), [r['attenuation_db'] for r in pdcs]
        else:
            assert all(r['attenuation_db'] > 0 for r in pdcs)


def test_unknown_run_id_is_a_clear_error(tmp_path):
    proc = _anc('study', '--run', 'isolator/nope', '--out', str(tmp_path))
    assert proc.returncode == 2
    assert 'unknown run id' in proc.stderr and 'Traceback' not in proc.stderr


def test_update_readme_replaces_only_the_table(tmp_path):
    readme = tmp_path / 'README.md'
    readme.write_text(f'intro\n{study.README_BEGIN}\nold table\n{study.README_END}\noutro\n')
    doc = {'command': 'anc study', 'created': '2026-12-13 16:00 UTC', 'elapsed_s': 1.0,
           'runs': [{'id': 'isolator/str', 'architecture': 'fig1', 'paper_db': 40.0, 'attenuation_db': 39.0,
                     'attenuation_db_mean': 39.5, 'attenuation_db_ci95': [38.7, 40.3], 'seeds': 10,
                     'diverged': 0, 'diverged_seeds': [], 'floor_db_expected': 45.1, 'converged': True,
                     'floor_db': 45.0, 'convergence_s': 10.0, 'pp_initial': 1.0, 'pp_final': 0.01,
                     'attenuation_db_pp_mean': 33.0, 'attenuation_db_pp_ci95': [32.0, 34.0],
                     'floor_db_linearised': 45.2, 'label': 'converged', 'trend_db': 0.1,
                     'trend_db_ci95': [-0.5, 0.7]}]}
    study.update_readme(readme, doc)
    text = readme.read_text()
    assert text.startswith('intro\n') and text.endswith('outro\n') and 'old table' not in text
    assert ('| `isolator/str` | fig1 | 40.00 | 39.5 [38.7, 40.3] | 33.0 [32.0, 34.0] | 10 | 39.0 | '
            '45.1 / 45.2 | converged (+0.1 dB [-0.5, 0.7]) |') in text
    with pytest.raises(ValueError, match='markers'):
        study.update_readme(Path(tmp_path / 'x.md'), doc) if (tmp_path / 'x.md').write_text('no') else None


class TestConclusions:
    """The verdicts follow the paired intervals over the seeds, not single numbers."""

    IDS = {'str': 'isolator/str', 'off': 'isolator/pdc-offline-C', 'A': 'isolator/pdc-online-A',
           'B': 'isolator/pdc-online-B', 'C': 'isolator/pdc-online-C'}
    PAPER = {'str': 40.0, 'off': 4.07, 'A': 12.58, 'B': 22.16, 'C': 18.56}

    def _doc(self, jitter=0.3, diverged=None, **att):
        rng = __import__('numpy').random.default_rng(5)
        noise = rng.normal(0.0, 1.0, 10)                 # common to all rows: the seeds' realisation
        runs = []
        for k, v in att.items():
            seeds = [round(float(v + n + jitter * e), 4)
                     for n, e in zip(noise, rng.normal(0.0, 1.0, 10), strict=True)]
            bad = (diverged or {}).get(k, [])
            runs.append({'id': self.IDS[k], 'plant': 'isolator', 'paper_db': self.PAPER[k],
                         'attenuation_db': seeds[0], 'attenuation_db_seeds': seeds,
                         'attenuation_db_mean': sum(seeds) / 10, 'diverged_seeds': bad,
                         'convergence_s_mean': 10.0 if k == 'str' else 50.0})
        doc = {'runs': runs}
        doc['comparisons'] = study.comparisons(runs)
        return doc

    def test_paper_ordering_agrees(self):
        verdicts = [v for _c, v, _e in study.conclusions(self._doc(str=40, off=4, A=12, B=22, C=18))]
        assert verdicts == ['agree'] * 4

    def test_differences_inside_the_noise_are_not_resolved_or_no_difference(self):
        doc = self._doc(jitter=0.05, str=40, off=5.8, A=11.0, B=11.02, C=11.01)
        by = {(c['a'], c['b']): c for c in doc['comparisons']}
        assert by[(self.IDS['B'], self.IDS['A'])]['verdict'] == 'disagree'        # inside ±0.5 dB
        doc = self._doc(jitter=2.0, str=40, off=5.8, A=11.0, B=11.5, C=11.2)
        by = {(c['a'], c['b']): c for c in doc['comparisons']}
        assert by[(self.IDS['B'], self.IDS['A'])]['verdict'] == 'not resolved'
        verdicts = [v for _c, v, _e in study.conclusions(doc)]
        assert verdicts[0] == 'agree' and verdicts[1] == 'agree'

    def test_pdc_beating_str_is_a_disagreement(self):
        verdicts = [v for _c, v, _e in study.conclusions(self._doc(str=5, off=4, A=3, B=22, C=8))]
        assert verdicts[0] == 'disagree'

    def test_each_verdict_carries_its_mechanism_with_the_studys_numbers(self):
        doc = self._doc(str=40, off=4, A=12, B=22, C=18)
        rows = {r['id']: r for r in doc['runs']}
        rows[self.IDS['str']]['floor_db_expected_mean'] = 45.1
        rows[self.IDS['B']].update(floor_db_expected_mean=22.2, model_gain_ratio_at_tone=1.13,
                                   model_phase_error_deg_at_tone=5.5,
                                   model_at_tone_history=[[2000, 1.27, 1.2], [10000, 1.13, 5.5]])
        rows[self.IDS['A']]['model_at_tone_history'] = [[2000, 1.15, 2.4], [10000, 0.64, 12.6]]
        rows[self.IDS['off']].update(model_gain_ratio_at_tone=0.096,
                                     model_phase_error_deg_at_tone=50.2)
        why = study.mechanisms(doc)
        assert len(why) == 4 and all(why)
        assert 'expected floor 45.1 dB' in why[0] and 'dither floor of 22.2 dB' in why[0]
        assert '0.10× the true gain at the tone with 50° phase error' in why[1]
        assert 'from 1.15× to 0.64×' in why[2] and '1.13–1.27×' in why[2]
        assert 'B beats A and offline C' in why[3]
        text = study.conclusions_markdown(doc)
        assert text.count('*Mechanism:*') == 4
        # where the model does not explain a difference, the sentence says so
        rows[self.IDS['A']]['model_at_tone_history'] = [[2000, 1.15, 2.4], [10000, 1.05, 3.0]]
        assert 'do not explain' in study.mechanisms(doc)[2]
        # without the runs that show a mechanism, no sentence is made up
        assert study.mechanisms({'runs': [rows[self.IDS['str']]], 'comparisons': []}) == [''] * 4

    def test_diverged_seeds_are_left_out(self):
        doc = self._doc(str=40, off=4, A=12, B=22, C=18, diverged={'B': [2, 5]})
        c = next(c for c in doc['comparisons'] if c['a'] == self.IDS['B'] and c['b'] == self.IDS['A'])
        assert c['seeds'] == 8 and c['excluded_diverged'] == 2


class TestScenariosInTheStudy:
    """The quick study carries its non-stationary runs: study.json's ``scenarios``, the report's
    section, the figure."""

    def test_scenarios_with_intervals(self, quick_study):
        out, doc, _proc = quick_study
        from anc_suite.study.scenarios import SCENARIOS

        assert [s['id'] for s in doc['scenarios']] == [s.id for s in SCENARIOS]
        scen = doc['scenarios'][0]
        k0, n = SCENARIOS[0].lengths(quick=True)
        assert scen['change']['sample'] == k0 and scen['change']['samples'] == n
        assert scen['change']['quick'] is True and doc['reconvergence_rule']
        rows = {r['id']: r for r in doc['runs']}
        for run in scen['runs']:
            assert run['seeds'] == SEEDS
            # the samples before the change are the study run's (seed 1: its node-graph run)
            base = rows[run['base']]
            for a, b in zip(run['attenuation_before_db_seeds'], base['attenuation_db_seeds'], strict=True):
                assert a == pytest.approx(b, abs=1e-3), run['id']
            assert run['diverged'] + run['not_reconverged'] <= SEEDS
            for key in ('attenuation_before_db', 'attenuation_after_db', 'reconvergence_samples'):
                kept = [v for v in run[f'{key}_seeds'] if v is not None]
                assert len(run[f'{key}_ci95']) == 2
                if len(kept) >= 2:
                    lo, hi = run[f'{key}_ci95']
                    assert lo <= run[f'{key}_mean'] <= hi, (run['id'], key)
                    assert run[f'{key}_mean'] == pytest.approx(sum(kept) / len(kept), abs=1e-3)
        assert {(c['a'][-1], c['b'][-1], c['metric']) for c in scen['comparisons']} == {
            (a, b, m) for a, b in (('B', 'A'), ('C', 'A'), ('B', 'C'))
            for m in ('attenuation_after_db', 'reconvergence_samples')}
        for c in scen['comparisons']:
            assert c['verdict'] in ('agree', 'disagree', 'not resolved')
            assert c['seeds'] + c['excluded'] == SEEDS and len(c['ci95']) == 2
        report = (out / 'report.md').read_text()
        assert '## Conclusion 3 under its own condition' in report
        assert f'`{scen["runs"][0]["id"]}`' in report
        png = out / 'figures' / 'scenario-isolator-disturbance-step.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
