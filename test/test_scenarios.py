"""Scenarios as data (config/scenarios.yaml, anc_plants.scenarios): every scenario of every plant
leaves the nominal run untouched before its onset and changes it from the stated sample; the
source generators have the stated spectrum and level; the duct's sound speed moves its modes; a
run branched at the onset is the run that starts with the scenario; the node graph runs every
scenario sample for sample like simulate; the scenario study writes its rows and its section."""
import json
import math

import numpy as np
import pytest

from anc_compose.experiment import EXPERIMENTS
from anc_compose.simulate import Lockstep, resolve_config, simulate
from anc_plants import make_plant
from anc_plants.scenarios import SCENARIO_NAMES, load_scenarios, make_source
from anc_suite.testing import ros_context_fixture  # noqa: F401  (the ros_context fixture)

PLANTS = tuple(EXPERIMENTS)
#: a short onset per plant (samples) for the cheap runs
K0 = {'isolator': 300, 'duct': 300, 'magnetostrictive': 300}


def _onset(plant: str) -> float:
    return K0[plant] * make_plant(plant).dt


def _open_loop(plant: str, n: int, **params) -> tuple[np.ndarray, np.ndarray]:
    p = make_plant(plant, seed=3, **params)
    y, x = [p.reset()], [p.x]
    for _ in range(n - 1):
        y.append(p.step(0.0))
        x.append(p.x)
    return np.array(y), np.array(x)


def test_every_plant_defines_every_scenario():
    doc = load_scenarios()
    for plant in PLANTS:
        assert set(SCENARIO_NAMES) <= set(doc[plant]), plant
        assert doc[plant]['onset_s'] > 0 and doc[plant]['after_s'] > 0


@pytest.mark.parametrize('plant', PLANTS)
def test_scenarios_act_from_the_onset_and_not_before(plant):
    k0 = K0[plant]
    n = 3 * k0
    y_nom, x_nom = _open_loop(plant, n)
    for name in SCENARIO_NAMES:
        y, x = _open_loop(plant, n, scenario=name, scenario_onset_s=_onset(plant))
        assert np.array_equal(y[:k0], y_nom[:k0]), name     # bit for bit before the onset
        assert np.array_equal(x[:k0 - 1], x_nom[:k0 - 1]), name
        changed = np.flatnonzero(y != y_nom)
        if name == 'secondary-change':
            # the actuator's sign alone: nothing changes in open loop (u = 0)
            assert np.array_equal(y, y_nom) and np.array_equal(x, x_nom), name
            continue
        if plant == 'magnetostrictive' and name in ('jump', 'drift'):
            # the control actuator's gain: no change in open loop (u = 0) but the rounding of
            # the rebuilt matrix exponential
            assert np.max(np.abs(y - y_nom)) <= 1e-9 * np.max(np.abs(y_nom))
            continue
        assert changed.size > 0 and changed[0] >= k0, name
        # the change shows within the primary path's delay (the duct: 15 sections, 1 sample)
        assert changed[0] <= k0 + 20, (name, changed[0])


def test_a_plant_refuses_unknown_or_late_scenarios():
    with pytest.raises(ValueError, match='scenario must be one of'):
        make_plant('isolator', scenario='earthquake')
    p = make_plant('isolator', scenario_onset_s=1.0)        # k0 = 20
    for _ in range(19):
        p.step(0.0)
    with pytest.raises(ValueError, match='not after the current sample'):
        p.select_scenario('jump', 0.5)                      # k0 = 10 is past
    assert p.params['scenario'] == 'none'                   # refused: nothing changed
    p.select_scenario('jump')                               # the file's onset (sample 20000)
    assert p.scenario_onset_sample == 20000
    q = make_plant('isolator', scenario='jump', scenario_onset_s=1.0)
    for _ in range(19):
        q.step(0.0)
    with pytest.raises(ValueError, match='has started'):
        q.select_scenario('sweep')


def test_param_scenarios_reach_their_values():
    p = make_plant('isolator', scenario='jump', scenario_onset_s=1.0)
    for _ in range(25):
        p.step(0.0)
    assert p.params['k1'] == pytest.approx(0.8)
    dt = make_plant('duct').dt
    d = make_plant('duct', scenario='drift', scenario_onset_s=0.01)
    block = load_scenarios()['duct']
    span = block['drift']['path'][-1][0]
    half = int(round(0.01 / dt + span / 2 / dt))
    for _ in range(half):
        d.step(0.0)
    assert 343.0 * 1.01 < d.params['sound_speed_m_per_s'] < 343.0 * 1.02    # a slow drift
    for _ in range(half + 10):
        d.step(0.0)
    assert d.params['sound_speed_m_per_s'] == pytest.approx(343.0 * 1.03)
    s = make_plant('magnetostrictive', scenario='sweep', scenario_onset_s=0.01)
    f = []
    for _ in range(int(round((0.01 + 1.25) / s.dt)) + 5):
        s.step(0.0)
        f.append(s.params['disturbance_frequency_hz'])
    assert max(f) == pytest.approx(60.0 * 1.15, rel=5e-3)     # a staircase of midpoints
    assert f[-1] == pytest.approx(60.0 * 0.85)


@pytest.mark.parametrize('kind, entry', [
    ('narrowband', {'kind': 'narrowband', 'bandwidth': 0.05, 'amplitude': 1.0}),
    ('broadband', {'kind': 'broadband', 'band': [50.0, 400.0], 'order': 4, 'amplitude': 1.0}),
])
def test_noise_sources_have_their_level_and_band(kind, entry):
    from scipy.signal import welch

    dt = 1.0 / 3000.0
    src = make_source(entry, 2.0, 120.0, dt, seed=5)
    s = np.array([src.sample(120.0)[0] for _ in range(60000)])
    assert np.sqrt(np.mean(s ** 2)) == pytest.approx(2.0 / math.sqrt(2.0), rel=0.1)
    f, pxx = welch(s, fs=1 / dt, nperseg=4096)
    inside = (f >= 114.0) & (f <= 126.0) if kind == 'narrowband' else (f >= 50.0) & (f <= 400.0)
    # narrowband: most of the power within ±5 % of the tone; broadband: within the band
    assert pxx[inside].sum() / pxx.sum() > (0.6 if kind == 'narrowband' else 0.9)
    again = make_source(entry, 2.0, 120.0, dt, seed=5)
    assert [again.sample(120.0)[0] for _ in range(10)] == list(s[:10])     # seeded


def test_duct_sound_speed_moves_the_modes():
    def lowest_mode(c):
        ev = make_plant('duct', sound_speed_m_per_s=c).waveguide_eigenvalues()
        ang = np.angle(ev[np.abs(ev) > 0.5])
        return np.min(ang[ang > 1e-3]) * 3000.0 / (2 * math.pi)

    f0, f1 = lowest_mode(343.0), lowest_mode(343.0 * 1.03)
    assert f1 / f0 == pytest.approx(1.03, abs=0.003)
    assert lowest_mode(343.0 * 0.97) / f0 == pytest.approx(0.97, abs=0.003)


@pytest.mark.parametrize('plant, controller', [
    ('isolator', 'pdc'), ('duct', 'pdc'), ('duct', 'fxlms'), ('magnetostrictive', 'str')])
def test_a_run_branched_at_the_onset_is_the_run_with_the_scenario(plant, controller):
    """What the scenario study does: run the nominal part once, branch it before the onset,
    select the scenario on the branch."""
    k0 = K0[plant]
    n = 2 * k0
    cfg = {'experiment': plant, 'controller': controller, 'samples': n,
           'plant': {'scenario_onset_s': _onset(plant)}}
    base = Lockstep(resolve_config(cfg)).advance(k0 - 2)
    for name in ('jump', 'narrowband'):
        run = base.branch()
        run.plant.select_scenario(name, _onset(plant))
        run.advance(n)
        ref = simulate({**cfg, 'plant': {**cfg['plant'], 'scenario': name}},
                       with_reference=False)
        assert np.max(np.abs(run.y - ref.y)) == 0.0
        assert np.max(np.abs(run.u - ref.u)) == 0.0


def _graph_equals_simulate(ros_context, plant, names, controller, k0=150):
    """Each scenario in lockstep through the node graph (the plant node's ``scenario``
    parameter) against simulate: max |Δ| = 0 on y, u and x."""
    from anc_suite.ros.graph import NodeGraph
    from anc_suite.testing import unique_namespace

    n = 2 * k0
    onset = k0 * make_plant(plant).dt
    for name in names:
        over = {'plant': {'scenario': name, 'scenario_onset_s': onset}}
        with NodeGraph(plant, controller=controller, samples=n, overrides=over,
                       context=ros_context, namespace=unique_namespace()) as graph:
            res = graph.run()
        ref = simulate({'experiment': plant, 'controller': controller, 'samples': n, **over},
                       with_reference=False)
        assert np.max(np.abs(res.y - ref.y)) == 0.0, name
        assert np.max(np.abs(res.u - ref.u)) == 0.0, name
        assert np.max(np.abs(res.x - ref.x)) == 0.0, name
        assert res.counters['plant']['timeouts'] == 0


@pytest.mark.ros
@pytest.mark.parametrize('plant, name, controller', [
    ('isolator', 'sweep', 'str'), ('duct', 'broadband', 'fxlms'),
    ('magnetostrictive', 'two-tone', 'pdc'), ('duct', 'secondary-primary-change', 'fxlms')])
def test_scenarios_through_the_node_graph_equal_simulate(ros_context, plant, name, controller):
    """A param scenario and two source scenarios, one per plant, and the flip of the duct's
    secondary path with its primary change (every one: the slow test)."""
    _graph_equals_simulate(ros_context, plant, [name], controller)


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('plant', PLANTS)
def test_every_scenario_through_the_node_graph_equals_simulate(ros_context, plant):
    """Every scenario of every plant, the STR (the duct: the FxLMS on plant/x)."""
    _graph_equals_simulate(ros_context, plant, SCENARIO_NAMES,
                           'fxlms' if plant == 'duct' else 'str')


def test_scenario_study_writes_its_rows_and_section(tmp_path):
    from anc_suite.study.scenario_configs import CONTROLLERS, DOCS
    from anc_suite.study.scenario_study import ROW_FIELDS, run_scenario_study

    (tmp_path / 'report.md').write_text('# a report\n\nsome text\n', encoding='utf-8')
    doc = run_scenario_study(tmp_path, seeds=2, scenarios=['jump', 'two-tone'], plants=['duct'],
                             quick=True, workers=1, quiet=True)
    rows = json.loads((tmp_path / 'scenarios.json').read_text(encoding='utf-8'))
    assert rows == doc['rows']
    assert {(r['scenario'], r['controller']) for r in rows} == {
        (s, c) for s in ('jump', 'two-tone') for c in CONTROLLERS}
    assert {'str', 'pdc-B', 'fixed', 'fixed-str', 'fxlms'} <= set(CONTROLLERS)
    section = (tmp_path / 'report.md').read_text(encoding='utf-8')
    assert all(f'`{c}` {DOCS[c]}' in section for c in CONTROLLERS), section[:2000]
    for r in rows:
        assert tuple(r) == ROW_FIELDS
        assert r['plant'] == 'duct' and r['seeds'] == 2
    by = {(r['scenario'], r['controller']): r for r in rows}
    # before the change the fixed baseline is the PDC-B (the same run, frozen at the onset)
    assert by[('jump', 'fixed')]['db_before_mean'] == by[('jump', 'pdc-B')]['db_before_mean']
    assert by[('jump', 'str')]['db_before_mean'] > 20.0      # the STR has converged on the tone
    # what each did after the change: the STR has no path model and adds nothing to its u;
    # the FxLMS adds its dither and has a model at the tone
    assert by[('jump', 'str')]['model_error_db_mean'] is None
    assert by[('jump', 'str')]['aux_rms_mean'] == 0.0 and 'sign_flips' in by[('jump', 'str')]['actions']
    assert by[('jump', 'fxlms')]['aux_rms_mean'] > 0.0
    assert isinstance(by[('jump', 'fxlms')]['model_error_db_mean'], float)
    assert all(v >= 0 for r in rows for v in r['actions'].values())
    text = (tmp_path / 'report.md').read_text(encoding='utf-8')
    assert text.startswith('# a report') and text.count('scenario-study:begin') == 1
    assert (tmp_path / 'figures-scenarios' / 'scenarios-duct.png').is_file()
    # a second run replaces its section
    from anc_suite.study.scenario_report import write_scenario_study_section

    write_scenario_study_section(tmp_path, doc)
    assert (tmp_path / 'report.md').read_text(encoding='utf-8').count('scenario-study:begin') == 1
    # `anc study` rewrites report.md and puts the saved section back in
    from anc_suite.study.scenario_report import saved_scenario_study_section

    assert 'scenarios-duct.png' in saved_scenario_study_section(tmp_path)


def test_cli_refuses_unknown_scenarios(capsys, tmp_path):
    from anc_suite.cli import main

    assert main(['study', '--scenario', 'earthquake', '--out', str(tmp_path)]) == 2
    assert 'unknown scenario' in capsys.readouterr().err
    assert main(['study', '--scenarios', '--run', 'isolator/str', '--out', str(tmp_path)]) == 2


def test_model_error_at_the_tone_is_the_models_distance_from_the_plants_response():
    """A model 10 % low at the tone is −20 dB from the plant's response; a controller without
    a model (or no tone estimate yet) has none."""
    import cmath

    from anc_suite.study.scenario_study import model_error_db

    plant = make_plant('duct')
    w = 2 * math.pi * 120.0 * plant.dt
    s = complex(plant.frequency_response(120.0)[0])

    class Model:
        def __init__(self, resp):
            self.resp = resp

        def model_at_tone(self):
            r = self.resp
            return (w, abs(r), math.degrees(cmath.phase(r))) if r is not None else (
                math.nan, math.nan, math.nan)

    assert model_error_db(Model(0.9 * s), plant) == pytest.approx(-20.0, abs=1e-9)
    assert model_error_db(Model(-s), plant) == pytest.approx(10 * math.log10(4.0), abs=1e-9)
    assert model_error_db(Model(None), plant) is None
    assert model_error_db(object(), plant) is None
