"""The paper's comparison (SPEC §6): STR vs every PDC architecture on the three plants.

Each run goes through :func:`anc_compose.simulate` with the experiment's parameter file, i.e.
the same settings the study and the node graph use, from rest (the plants' default). The
isolator runs cover the study's 20000 steps (from rest the online PDCs are still converging at
the paper's 10000), the magnetostrictive stack the paper's 5 s and the duct twice the study's
4 s (its shipped PDC, eta 1e-6 behind the adaptation gate, is slow from rest: 5.5 dB
[2.8, 8.2] over 10 seeds at 4 s, min 1.3; 11.4 [8.5, 14.4] at 8 s, min 4.3, 0 diverged); the
slow variants run 10× longer and check that nothing drifts off (bounded u, attenuation kept).
"""
import math

import numpy as np
import pytest

from anc_compose import simulate

#: the isolator's four PDC architectures (paper Figures 2–5): (tuning, scheme)
ARCHITECTURES = {
    'pdc-offline-C': ('offline', 'C'),
    'pdc-online-A': ('online', 'A'),
    'pdc-online-B': ('online', 'B'),
    'pdc-online-C': ('online', 'C'),
}
MIN_PDC_DB = 3.0


def _run(experiment, controller, samples=None, plant=None, **pdc):
    cfg = {'experiment': experiment, 'controller': controller}
    if plant:
        cfg['plant'] = plant
    if pdc:
        cfg['pdc'] = pdc
    if samples is not None:
        cfg['samples'] = samples
    return simulate(cfg)


def _bounded(res, limit):
    assert np.isfinite(res.y).all() and np.isfinite(res.u).all()
    assert np.max(np.abs(res.u_cmd)) <= limit + 1e-9


#: the isolator's comparison over the study's length from rest: the shipped PDCs (eta 3e-7 behind
#: the 30° adaptation gate) were chosen there; with the steady start that step is too large
#: (online B saturates u and amplifies by ~20 dB over the paper's 10000 steps)
ISOLATOR_SAMPLES = 20000
#: the duct PDC's run: twice the study's 12000 samples (see the module docstring)
DUCT_SAMPLES = 24000


@pytest.fixture(scope='module')
def isolator_runs():
    runs = {'str': _run('isolator', 'str', samples=ISOLATOR_SAMPLES)}
    for name, (tuning, scheme) in ARCHITECTURES.items():
        runs[name] = _run('isolator', 'pdc', samples=ISOLATOR_SAMPLES, tuning=tuning, scheme=scheme)
    return runs


@pytest.mark.parametrize('name', list(ARCHITECTURES))
def test_isolator_pdc_architecture_attenuates_without_divergence(isolator_runs, name):
    res = isolator_runs[name]
    assert res.y.size == ISOLATOR_SAMPLES
    _bounded(res, 100.0)
    att = res.metrics['attenuation_db']
    assert att >= MIN_PDC_DB, f'{name}: {att:.2f} dB'
    # the dither's own response bounds what the PDC can reach
    assert att <= res.metrics['floor_db'] + 1.0
    # u = c + δ is what the controller sent (no saturation in these runs)
    np.testing.assert_allclose(res.u_cmd, res.c + res.dither, atol=1e-12)


@pytest.mark.parametrize('name', list(ARCHITECTURES))
def test_isolator_str_beats_every_pdc_architecture(isolator_runs, name):
    str_db = isolator_runs['str'].metrics['attenuation_db']
    pdc_db = isolator_runs[name].metrics['attenuation_db']
    assert str_db > pdc_db + 3.0, f'STR {str_db:.2f} dB vs {name} {pdc_db:.2f} dB'


def test_isolator_online_beats_offline(isolator_runs):
    """The paper's conclusion 2: online FxLMS tuning beats the offline inverse-model copy."""
    off = isolator_runs['pdc-offline-C'].metrics['attenuation_db']
    for name in ('pdc-online-A', 'pdc-online-B', 'pdc-online-C'):
        assert isolator_runs[name].metrics['attenuation_db'] > off


@pytest.mark.parametrize('experiment,limit,samples', [('magnetostrictive', 10.0, None),
                                                      ('duct', 5.0, DUCT_SAMPLES)])
def test_experiment_pdc_online_b_attenuates_and_str_is_better(experiment, limit, samples):
    pdc = _run(experiment, 'pdc', samples=samples)
    stri = _run(experiment, 'str', samples=samples)
    _bounded(pdc, limit)
    _bounded(stri, limit)
    p_db, s_db = pdc.metrics['attenuation_db'], stri.metrics['attenuation_db']
    assert p_db >= MIN_PDC_DB, f'{experiment} PDC {p_db:.2f} dB'
    assert s_db > p_db, f'{experiment}: STR {s_db:.2f} dB vs PDC {p_db:.2f} dB'
    assert pdc.diagnostics['bad_samples'] == 0


@pytest.mark.slow
@pytest.mark.parametrize('experiment,limit', [('magnetostrictive', 10.0), ('duct', 5.0)])
@pytest.mark.parametrize('controller', ['str', 'pdc'])
def test_experiment_stable_over_ten_times_the_paper_run(experiment, limit, controller):
    from anc_compose.experiment import load_experiment
    n = 10 * int(load_experiment(experiment)['plant']['max_samples'])
    res = _run(experiment, controller, samples=n)
    _bounded(res, limit)
    att = res.metrics['attenuation_db']
    assert math.isfinite(att) and att >= MIN_PDC_DB
    # no late drift: the last tenth is at least as quiet as the last tenth of the paper's run
    short = _run(experiment, controller)
    assert att >= short.metrics['attenuation_db'] - 3.0


@pytest.mark.slow
@pytest.mark.parametrize('name', list(ARCHITECTURES))
def test_isolator_pdc_stable_over_ten_times_the_paper_run(name):
    tuning, scheme = ARCHITECTURES[name]
    res = _run('isolator', 'pdc', samples=100000, tuning=tuning, scheme=scheme)
    _bounded(res, 100.0)
    assert res.metrics['attenuation_db'] >= MIN_PDC_DB
