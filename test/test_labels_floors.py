"""The study's labels and floors: 'converged' by an equivalence test, 'diverged' for a dead
controller whatever its attenuation reads, exact floors by superposition, and every seed of a
multi-seed figure shifted together.

The label tests rebuild the three runs the old rules misclassified: a dead duct PDC (its FIR
reset thousands of times) that read +0.01 dB and "converged"; a duct run still gaining (+1.6 dB
over the second half, convergence time 3.96 s of 4.0 s) whose trend interval merely overlapped
±1 dB; and a run with a 139° model phase error at 1.6 dB.
"""
import math

import numpy as np
import pytest

from anc_compose.simulate import _open_loop, floor_response, resolve_config, simulate, superposition_floor
from anc_control.metrics import (
    MODEL_PHASE_LIMIT_DEG,
    attenuation_db_pp,
    diverged_reasons,
    flat_trend,
    floor_margin,
    model_off,
    running_attenuation_db,
    trend_label,
)


def _series(n, window, level_db, slope_db, scatter_db, seed):
    """Running-attenuation windows: a line ``level + slope·k/n`` plus white scatter."""
    rng = np.random.default_rng(seed)
    centres = np.arange(n // window) * window + window / 2.0
    return centres, level_db + slope_db * centres / n + scatter_db * rng.standard_normal(centres.size)


class TestTrendLabel:
    def test_a_plateau_inside_one_db_is_converged(self):
        n, w = 20000, 200
        centres, db = _series(n, w, 20.0, 0.0, 0.3, 1)
        _trend, interval = flat_trend(centres, db, n)
        assert -1.0 < interval[0] and interval[1] < 1.0
        assert trend_label(interval) == 'converged'

    def test_the_slow_duct_run_is_not_converged(self):
        """+1.6 dB across the second half with the duct's window scatter: the interval overlaps
        ±1 dB (the old rule said converged); it is not inside it."""
        n, w = 12000, 120
        centres, db = _series(n, w, 4.0, 3.2, 2.5, 3)    # 3.2 dB per run = +1.6 over the half
        trend, interval = flat_trend(centres, db, n)
        assert interval[0] < 1.0 < interval[1] and trend > 0.5
        assert trend_label(interval) == 'undetermined'

    def test_a_wide_interval_is_undetermined(self):
        """The isolator PDC-B of the old study.json: [-1.5, +3.5] was 'converged'."""
        assert trend_label([-1.5, 3.5]) == 'undetermined'
        assert trend_label([-0.9, 0.9]) == 'converged'

    def test_wholly_outside_is_improving_or_falling(self):
        n, w = 20000, 200
        centres, db = _series(n, w, 10.0, 12.0, 0.5, 5)
        assert trend_label(flat_trend(centres, db, n)[1]) == 'still improving'
        centres, db = _series(n, w, 30.0, -12.0, 0.5, 6)
        assert trend_label(flat_trend(centres, db, n)[1]) == 'falling'
        assert trend_label([math.nan, math.nan]) == 'undetermined'


class TestDivergedReasons:
    def _runs(self, gain=0.999):
        rng = np.random.default_rng(2)
        n = 4000
        y_ref = np.sin(0.25 * np.arange(n)) + 0.01 * rng.standard_normal(n)
        return y_ref, gain * y_ref

    def test_the_dead_pdc_at_plus_0_01_db_is_diverged(self):
        """Attenuation +0.01 dB: not worse than uncontrolled; its FIR reset in the tail: dead."""
        y_ref, y = self._runs()
        assert 0.0 < 20 * math.log10(1 / 0.999) < 0.02
        assert diverged_reasons(y_ref, y) == []
        assert diverged_reasons(y_ref, y, resets_in_tail=8858) == ['reset in the tail']

    def test_a_model_off_by_139_degrees_is_model_off_never_converged(self):
        """The run with a 139° model error at 1.6 dB: not a reason to call it dead (its output
        is finite and better than uncontrolled), but labelled model off, never converged."""
        y_ref, y = self._runs(gain=10 ** (-1.6 / 20))          # 1.6 dB
        assert diverged_reasons(y_ref, y) == []
        assert model_off(139.0) and model_off(-139.0) and model_off(math.nan)
        assert not model_off(MODEL_PHASE_LIMIT_DEG) and not model_off(-45.0)
        assert not model_off(None)

    def test_non_finite_and_worse(self):
        y_ref, y = self._runs()
        bad = y.copy()
        bad[10] = math.nan
        assert diverged_reasons(y_ref, bad) == ['non-finite']
        assert diverged_reasons(y_ref, 1.5 * y_ref) == ['worse than uncontrolled']


@pytest.mark.filterwarnings('ignore::RuntimeWarning')
def test_an_overflowing_pdc_is_labelled_diverged_by_its_resets():
    """A PDC whose FxLMS step overflows its weights resets its FIR over and over: the seed job
    counts the resets in the tail and labels the run diverged, with that reason."""
    from anc_suite import study
    from anc_suite.study import runs

    over = runs._overrides('isolator', {'pdc': {'eta': 1e300}}, 0)
    over.setdefault('plant', {})['actuation_topic'] = 'pdc/u'
    m = study.run_seed_group({'plant': 'isolator', 'samples': 2000, 'seed': 0,
                              'runs': [{'key': 'k', 'controller': 'pdc', 'overrides': over}]})[0]['metrics']
    assert m['resets_in_tail'] > 0
    assert 'reset in the tail' in m['diverged_reasons']
    assert m['label'] == 'diverged' and m['diverged'] and not m['converged']
    res = simulate(runs._config('isolator', 'pdc', 2000, over), with_reference=False)
    assert res.resets_in_tail == m['resets_in_tail']
    assert res.resets_in_tail <= res.diagnostics['fir_resets']


class TestSuperpositionFloor:
    def test_without_a_dither_the_floor_is_the_sensor_noise(self):
        cfg = resolve_config({'experiment': 'isolator', 'controller': 'str', 'samples': 1500})
        res = simulate(cfg)
        noise = _open_loop(cfg, None, disturbance_amplitude=0.0)    # from rest: y = the noise
        np.testing.assert_array_equal(res.y_floor, noise)

    def test_linear_plant_floor_is_the_dither_alone(self):
        """On a linear plant without saturation P[c+δ] − P[c] = P[δ]: the exact floor equals the
        run with no disturbance and u = the dither alone (to rounding)."""
        cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': 1500})
        res = simulate(cfg)
        assert np.max(np.abs(res.u_cmd)) < 100.0
        alone = floor_response(cfg, res.dither)
        np.testing.assert_allclose(res.y_floor, alone, atol=1e-9 * np.max(np.abs(res.y)))
        assert res.metrics['floor_db'] == pytest.approx(
            20 * math.log10(np.sqrt(np.mean(res.y_uncontrolled[-150:] ** 2))
                            / np.sqrt(np.mean(alone[-150:] ** 2))), abs=1e-6)

    def test_hysteresis_floor_differs_from_the_linearised_one_and_leaves_the_run_alone(self):
        cfg = resolve_config({'experiment': 'magnetostrictive', 'controller': 'pdc', 'samples': 1500})
        res = simulate(cfg)
        alone = floor_response(cfg, res.dither)
        assert np.max(np.abs(res.y_floor - alone)) > 1e-3 * np.max(np.abs(alone))
        again = simulate(cfg, with_reference=False)
        np.testing.assert_array_equal(again.y, res.y)
        np.testing.assert_array_equal(again.u, res.u)
        np.testing.assert_array_equal(superposition_floor(cfg, again.y, again.c), res.y_floor)

    def test_superposition_refuses_a_short_c(self):
        cfg = resolve_config({'experiment': 'isolator', 'controller': 'str', 'samples': 100})
        with pytest.raises(ValueError, match='controller samples'):
            superposition_floor(cfg, np.zeros(100), np.zeros(10))


class TestFloorMargin:
    def test_a_run_on_its_floor_does_not_beat_it_and_one_below_does(self):
        rng = np.random.default_rng(4)
        n, period = 20000, 140
        floor = rng.standard_normal(n)
        on = floor + 0.05 * rng.standard_normal(n)
        margin, (lo, hi) = floor_margin(on, floor, period)
        assert lo < 0.0 < hi or hi < 0.0
        margin, (lo, _hi) = floor_margin(0.5 * floor, floor, period)
        assert margin == pytest.approx(6.02, abs=0.01) and lo > 0.0

    def test_floor_errors_flag_a_beaten_floor(self):
        from anc_suite.study.aggregate import floor_errors

        assert floor_errors([{'id': 'a', 'beats_expected_floor_seeds': []}]) == []
        errs = floor_errors([{'id': 'a', 'beats_expected_floor_seeds': [2, 5]}])
        assert len(errs) == 1 and errs[0].startswith('a: seed(s) 2, 5')


def test_pp_attenuation_is_the_papers_ratio():
    """The paper's 21.2 dB: 34.56 µm peak-to-peak down to 3 µm, over the last period."""
    k = np.arange(330)
    y_ref = 17.28 * np.sin(2 * np.pi * k / 33)
    y = 1.5 * np.sin(2 * np.pi * k / 33 + 0.3)
    assert attenuation_db_pp(y_ref, y, 33) == pytest.approx(20 * math.log10(34.56 / 3.0), abs=0.05)


def test_every_seed_shifts_together():
    """Seed offset i shifts the plant's, the dither node's and each controller's own seed by i;
    the feedforward study's plant seeds do the same."""
    from anc_compose.experiment import load_experiment
    from anc_suite.study.feedforward import _seed_sections
    from anc_suite.study.runs import _overrides

    base = load_experiment('duct')
    over = _overrides('duct', {'pdc': {'scheme': 'B'}}, 3)
    assert over['plant']['seed'] == base['plant']['seed'] + 3
    assert over['dither']['seed'] == base['dither']['seed'] + 3
    assert over['fxlms']['seed'] == base['fxlms']['seed'] + 3
    assert over['pdc']['seed'] == base['pdc'].get('seed', 0) + 3 and over['pdc']['scheme'] == 'B'
    assert _overrides('duct', {}, 0) == {}
    ff = _seed_sections('tone', base['plant']['seed'] + 2)
    assert ff['dither']['seed'] == base['dither']['seed'] + 2
    assert ff['fxlms']['seed'] == base['fxlms']['seed'] + 2
    # two seeds draw different dithers (the old feedforward study drew one dither ten times)
    a = simulate({'experiment': 'duct', 'controller': 'pdc', 'samples': 200,
                  **_overrides('duct', {}, 1)}, with_reference=False)
    b = simulate({'experiment': 'duct', 'controller': 'pdc', 'samples': 200,
                  **_overrides('duct', {}, 2)}, with_reference=False)
    assert not np.array_equal(a.dither, b.dither)


def test_running_attenuation_of_a_constant_ratio():
    y_ref = np.sin(0.3 * np.arange(1000))
    centres, db = running_attenuation_db(y_ref, 0.1 * y_ref, 100)
    np.testing.assert_allclose(db, 20.0, atol=1e-9)


def test_a_model_off_run_is_counted_and_averaged_never_converged():
    """Scheme A's runs: finite, attenuating, no resets, the model 140° off at the tone. The row
    averages their attenuation (what the controller holds), counts them as model off, and no
    seed reads converged."""
    from anc_suite.study import aggregate, tables

    per_seed = {}
    for s, (db, phase) in enumerate([(13.0, 140.0), (13.4, 128.0), (20.0, 10.0)]):
        per_seed[('a', s)] = {'attenuation_db': db, 'attenuation_db_pp': db - 2.0,
                              'diverged': False, 'diverged_reasons': [],
                              'model_off': abs(phase) > MODEL_PHASE_LIMIT_DEG,
                              'label': 'model off' if abs(phase) > 90 else 'converged',
                              'converged': abs(phase) <= 90}
    fields = aggregate._stats_fields(per_seed, 'a', 3)
    assert fields['model_off'] == 2 and fields['model_off_seeds'] == [1, 2]
    assert fields['diverged'] == 0 and fields['converged_seeds'] == 1
    assert fields['attenuation_db_mean'] == pytest.approx((13.0 + 13.4 + 20.0) / 3)
    row = {'id': 'isolator/pdc-online-A', 'attenuation_db': 13.0, **fields}
    assert tables._mean_cell(row).endswith('; model off 2/3')
    cell = tables._converged_cell({**row, 'label': 'model off', 'converged': False,
                                   'model_phase_error_deg_at_tone': 140.0, 'trend_db': 0.3,
                                   'trend_db_ci95': [-0.2, 0.8]})
    assert cell.startswith('model off (+140° at the tone)') and '1/3 converged' in cell
