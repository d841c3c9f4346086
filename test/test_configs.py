"""Every shipped parameter file is valid for simulate / anc study and for every node, key by key,
the nodes' own parameters (realtime_priority, timeouts, topics) included; and the generated
parameter docs are the schemas'."""
from pathlib import Path

import pytest

from anc_compose.experiment import EXPERIMENTS, config_dir, load_experiment
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import CONTROLLER_KINDS, resolve_config, simulate
from anc_suite.registry import NODES, node_class
from anc_suite.testing import ros_context_fixture  # noqa: F401  (the ros_context fixture)

#: the parameter files (config/scenarios.yaml is the scenarios' data, not a parameter file)
CONFIGS = sorted(p for p in config_dir().glob('*.yaml') if p.stem in EXPERIMENTS)


def test_configs_shipped():
    assert [p.name for p in CONFIGS] == ['duct.yaml', 'isolator.yaml', 'magnetostrictive.yaml']
    assert (config_dir() / 'scenarios.yaml').is_file()


def _with_node_parameters(doc: dict) -> dict:
    """The file's sections plus every node-only parameter of each at its default (so a key like
    ``realtime_priority`` is tried even where the file does not set it)."""
    out = {}
    for name, values in doc.items():
        own = SECTIONS[name].node_params.defaults()
        out[name] = {**{k: v for k, v in own.items() if v not in (None, [])}, **values}
    return out


@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.stem)
@pytest.mark.parametrize('controller', CONTROLLER_KINDS)
def test_config_is_valid_for_simulate(path, controller):
    doc = load_experiment(path)
    assert set(doc) <= set(SECTIONS), sorted(set(doc) - set(SECTIONS))
    for sections in (doc, _with_node_parameters(doc)):
        cfg = resolve_config({**sections, 'controller': controller, 'samples': 20})
        res = simulate(cfg, with_reference=False)
        assert res.y.size == 20


@pytest.mark.ros
@pytest.mark.parametrize('path', CONFIGS, ids=lambda p: p.stem)
def test_config_is_valid_for_every_node(path, ros_context, tmp_path):
    """Each section as the parameter overrides of its node, built in-process: every key is
    declared by the node (none left unused), its value accepted, the core's settings those of
    simulate's core."""
    from anc_suite.ros.graph import to_parameters

    doc = _with_node_parameters(load_experiment(path))
    doc['recorder']['output'] = str(tmp_path / 'bag')
    for name, values in doc.items():
        node = node_class(name)(parameter_overrides=to_parameters(values), context=ros_context)
        try:
            declared = set(node._parameters)
            assert set(values) <= declared, (name, sorted(set(values) - declared))
            for key, value in values.items():
                got = node.get_parameter(key).value
                got = list(got) if not isinstance(got, (str, bool, int, float)) else got
                assert got == value, (name, key)
            if name in CONTROLLERS:
                simulated = CONTROLLERS[name].make_core(values)
                assert _settings(node.core) == _settings(simulated), name
        finally:
            close = getattr(node, 'close', None)
            if close:
                close()
            node.destroy_node()


def _settings(core) -> dict:
    return dict(getattr(core, 'settings', None) or core.params)


def test_every_section_has_a_node_and_the_nodes_their_sections():
    assert list(NODES) == list(SECTIONS)
    # the executables users and launch files know keep their names (a new node adds its own)
    assert {n.executable for n in NODES.values()} >= {
        'plant_simulator', 'system_identifier', 'str_controller', 'pdc_controller',
        'fxlms_controller', 'dither_generator', 'bag_recorder', 'audio_io'}
    assert len({n.executable for n in NODES.values()}) == len(NODES)


def test_parameter_docs_are_the_schemas():
    from anc_suite.docs import default_path, parameters_markdown

    assert default_path().read_text(encoding='utf-8') == parameters_markdown(), \
        'docs/parameters.md is stale: run python -m anc_suite.docs'


def test_docs_check_fails_when_stale(tmp_path):
    from anc_suite.docs import main

    stale = tmp_path / 'parameters.md'
    stale.write_text('# old\n', encoding='utf-8')
    assert main(['--check', '--out', str(stale)]) == 1
    assert main(['--out', str(stale)]) == 0 and main(['--check', '--out', str(stale)]) == 0


def _every_schema():
    for name, section in SECTIONS.items():
        if section.selector is None:
            yield name, section.full_schema()
        else:
            for choice in section.node_params[section.selector].choices:
                yield f'{name}:{choice}', section.full_schema({section.selector: choice})


@pytest.mark.parametrize('label, schema', list(_every_schema()),
                         ids=lambda x: x if isinstance(x, str) else '')
def test_every_parameter_has_doc_unit_domain_and_is_in_the_docs(label, schema):
    text = Path(__file__).resolve().parent.parent.joinpath('docs', 'parameters.md').read_text()
    section = text.split(f'## `{label.split(":")[0]}`', 1)[1].split('\n## ', 1)[0]
    for name, p in schema.items():
        assert p.doc and p.domain(), (label, name)
        assert ' | ' not in p.doc, (label, name)          # the choices' separator in descriptors
        if p.numeric:
            assert p.unit, (label, name)
        assert p.check(name, p.default) == p.default, (label, name)
        if name != 'use_sim_time':
            assert f'| `{name}` |' in section, (label, name)


def test_a_parameter_file_is_read_again_once_it_changed(tmp_path):
    """load_experiment keeps a parsed file (many in-process seeds parse it once) and gives each
    caller its own copy; an edited file is read again."""
    import os

    from anc_compose.experiment import load_experiment

    path = tmp_path / 'exp.yaml'
    path.write_text('/**/plant:\n  ros__parameters:\n    plant: isolator\n    seed: 1\n')
    first = load_experiment(path)
    first['plant']['seed'] = 5
    assert load_experiment(path)['plant']['seed'] == 1
    path.write_text('/**/plant:\n  ros__parameters:\n    plant: isolator\n    seed: 22\n')
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert load_experiment(path)['plant']['seed'] == 22
    path.write_text('/**/plant: [unclosed\n')
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 2 * 10**9))
    with pytest.raises(ValueError, match=f'{path}: not valid YAML'):
        load_experiment(path)
