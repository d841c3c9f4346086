"""The tables of config/ that choose what the study, the scenario study and the bench run: read,
checked with a clear message, and joined with the registry (a controller with ``study_row``
gets a study row on every plant without a line of its own)."""
from __future__ import annotations

import dataclasses

import pytest
import yaml

from anc_bench.config import bench_cases
from anc_compose import registry
from anc_compose.experiment import EXPERIMENTS, config_dir
from anc_suite.study import runs


def test_the_study_rows_are_the_files_runs_then_the_registrys_rows_per_plant():
    doc = yaml.safe_load((config_dir() / 'study.yaml').read_text(encoding='utf-8'))
    paper = [r['id'] for r in doc['runs']]
    beyond = [c for c, e in registry.CONTROLLERS.items() if e.study_row]
    assert beyond, 'no controller of the registry runs beyond the paper'
    want = []
    for plant in EXPERIMENTS:
        want += [i for i in paper if i.startswith(f'{plant}/')] + [f'{plant}/{c}' for c in beyond]
    assert [s.id for s in runs.RUNS] == want
    assert set(runs.PAPER_FIGURE) == set(paper)
    duct = next(s for s in runs.RUNS if s.id == 'duct/str')
    assert duct.paper_note.endswith('imply 25.1 dB')    # {pp_db} from paper_pp 2.25 → 0.125


def test_a_new_study_row_controller_reaches_every_plant(monkeypatch):
    entry = registry.CONTROLLERS['fxlms']
    monkeypatch.setitem(registry.CONTROLLERS, 'fxlms', dataclasses.replace(entry, study_row=True))
    specs, _ = runs.load_runs()
    assert {s.id for s in specs if s.controller == 'fxlms'} == {f'{p}/fxlms' for p in EXPERIMENTS}
    assert all(s.paper_db is None for s in specs if s.controller == 'fxlms')


@pytest.mark.parametrize('entry, message', [
    ({'id': 'x', 'plant': 'duct', 'controller': 'str', 'architecture': 'fig1', 'paper_db': 1.0,
      'paper_figure': 1, 'colour': 'red'}, "unknown keys ['colour']"),
    ({'id': 'x', 'plant': 'duct', 'controller': 'str'}, "missing keys ['architecture'"),
    ({'id': 'x', 'plant': 'duct', 'controller': 'lqg', 'architecture': 'fig1', 'paper_db': 1.0,
      'paper_figure': 1}, "got 'duct', 'lqg'"),
    ({'id': 'x', 'plant': 'duct', 'controller': 'str', 'architecture': 'fig1', 'paper_db': 1.0,
      'paper_figure': 1, 'paper_pp': [1.0]}, 'paper_pp must be [initial, final]'),
])
def test_a_bad_run_is_named_with_its_file(tmp_path, entry, message):
    path = tmp_path / 'study.yaml'
    path.write_text(yaml.safe_dump({'runs': [entry]}), encoding='utf-8')
    with pytest.raises(ValueError) as err:
        runs.load_runs(path)
    assert message in str(err.value) and str(err.value).startswith(f"{path}: run 'x'")


def test_the_bench_cases_name_experiments_and_controllers_of_the_registry(tmp_path):
    cases = bench_cases()
    assert cases['controllers'] and cases['simulate'] and cases['hosts']
    for c in cases['hosts'].values():
        assert all(k in registry.CONTROLLERS for k in c['controllers'])
    bad = yaml.safe_load((config_dir() / 'bench.yaml').read_text(encoding='utf-8'))
    bad['hosts']['realtime-host-duct-str-3khz']['controllers'] = ['lqg']
    path = tmp_path / 'bench.yaml'
    path.write_text(yaml.safe_dump(bad), encoding='utf-8')
    with pytest.raises(ValueError, match=r'hosts\.realtime-host-duct-str-3khz: experiment must be'):
        bench_cases(str(path))


def test_a_sound_card_case_needs_a_rate_a_power_of_two_period_and_a_parameter_file(tmp_path):
    cases = bench_cases()['audio']
    assert cases and all((config_dir().parent / c['params']).is_file() for c in cases.values())
    bad = yaml.safe_load((config_dir() / 'bench.yaml').read_text(encoding='utf-8'))
    bad['audio']['audio-jack-16khz']['period'] = 48
    path = tmp_path / 'bench.yaml'
    path.write_text(yaml.safe_dump(bad), encoding='utf-8')
    with pytest.raises(ValueError, match=r'audio\.audio-jack-16khz: rate_hz a positive integer, '
                                         r'period a power of two'):
        bench_cases(str(path))


def test_the_scenario_studys_frozen_configurations_have_an_adapting_twin():
    from anc_suite.study.scenario_configs import CONTROLLERS, FROZEN_OF, JUDGED

    assert FROZEN_OF and JUDGED
    for frozen, twin in FROZEN_OF.items():
        assert CONTROLLERS[frozen][2] and not CONTROLLERS[twin][2]
        assert CONTROLLERS[frozen][:2] == CONTROLLERS[twin][:2]
