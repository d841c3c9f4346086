"""The registry (anc_compose.registry): the sections of a parameter file and the controllers;
simulate's configuration check reads it, so what a node declares is accepted by simulate, and
what no node declares is refused by both."""
import numpy as np
import pytest

from anc_compose import registry
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_compose.simulate import CONTROLLER_KINDS, make_controller, make_dither, resolve_config
from anc_plants import PLANTS


def test_sections_and_controllers():
    """The order of the docs: the plant, the identifier, the controllers, then the rest; the
    lists that name controllers are the registry's."""
    assert list(SECTIONS)[:2] == ['plant', 'identifier']
    assert list(SECTIONS)[2:2 + len(CONTROLLERS)] == list(CONTROLLERS)
    assert list(SECTIONS)[2 + len(CONTROLLERS):] == ['dither', 'recorder', 'audio_io']
    assert list(CONTROLLERS)[:3] == ['str', 'pdc', 'fxlms']
    assert CONTROLLER_KINDS == ('none', *CONTROLLERS)
    assert registry.actuation_topics() == tuple(f'{c}/u' for c in CONTROLLERS)
    # the paper's controllers' codes in recorded bags never change
    assert {t: registry.driver_codes()[t] for t in ('str/u', 'pdc/u', 'fxlms/u')} == {
        'str/u': 1, 'pdc/u': 2, 'fxlms/u': 3}
    assert CONTROLLERS['fxlms'].reference and not CONTROLLERS['str'].reference
    plant = SECTIONS['plant'].full_schema()
    assert plant['actuation_topic'].choices == (*registry.actuation_topics(), 'none')
    assert plant['plant'].choices == tuple(PLANTS)
    for name, sec in SECTIONS.items():
        own = sec.node_params
        assert own and all(p.node for p in own.values()), name
        assert not any(p.node for p in sec.core_schema().values()), name
    assert SECTIONS['dither'].full_schema()['seed'].default == 7      # the node's, not the core's 0


@pytest.mark.parametrize('kind', list(CONTROLLERS))
def test_make_controller_accepts_every_node_parameter(kind):
    """The nodes' own parameters (realtime_priority, model_source, …) are accepted by
    declaration and not passed to the core."""
    own = CONTROLLERS[kind].full_schema().where(node=True)
    assert 'realtime_priority' in own
    ctrl = make_controller(kind, {**own.defaults(), 'realtime_priority': 10})
    assert type(ctrl) is CONTROLLERS[kind].core_class()


def test_driver_codes_are_the_entries_own():
    """A controller's code is a field of its entry: reordering the registry (or adding a
    controller anywhere) keeps the meaning of the codes in recorded bags."""
    codes = registry.driver_codes()
    assert codes == {None: 0, **{c.topic: c.code for c in CONTROLLERS.values()}}
    moved = dict(reversed(list(CONTROLLERS.items())))
    assert {c.topic: c.code for c in moved.values()} == {t: k for t, k in codes.items() if t}
    assert len(set(codes.values())) == len(codes)


def test_the_registry_breaks_on_a_reused_driver_code(monkeypatch):
    twin = {**CONTROLLERS, 'twin': CONTROLLERS['str'].__class__(
        'twin', CONTROLLERS['str'].core, CONTROLLERS['str'].schema, CONTROLLERS['str'].node_params,
        topic='twin/u', code=CONTROLLERS['pdc'].code)}
    monkeypatch.setattr(registry, 'CONTROLLERS', twin)
    with pytest.raises(ValueError, match='driver codes must be unique'):
        registry.driver_codes()


def test_job_cost_reads_the_entries():
    assert registry.job_cost('none') == 1
    assert all(registry.job_cost(k) == c.cost >= 1 for k, c in CONTROLLERS.items())
    with pytest.raises(ValueError, match='controller must be one of'):
        registry.job_cost('lqg')


@pytest.mark.parametrize('kind', list(CONTROLLERS))
def test_every_controller_takes_the_one_keyword_step(kind):
    """``step(y, *, x=None, u_prev=None, dither=None, theta=None)`` on every core: a reference
    the core does not declare among its inputs changes nothing; positional inputs are refused."""
    entry = CONTROLLERS[kind]
    assert set(entry.inputs) <= {'y', 'x'} and entry.inputs[0] == 'y'
    a, b = make_controller(kind, {}), make_controller(kind, {})
    t = np.arange(300)
    ys, xs = np.sin(0.3 * t) + 0.1 * np.cos(1.7 * t), np.sin(0.3 * t)
    for k in range(t.size):
        kw = {'dither': 0.01 * (-1) ** k} if entry.dither else {}
        got = a.step(ys[k], x=xs[k], u_prev=None, **kw)
        other = b.step(ys[k], x=xs[k] if entry.reference else 123.0, **kw)
        assert got == other, k
    with pytest.raises(TypeError):
        a.step(0.0, 0.0)


def test_make_controller_refuses_naming_the_parameter():
    with pytest.raises(ValueError, match="unknown str parameter.*'bogus'"):
        make_controller('str', {'bogus': 1})
    with pytest.raises(ValueError, match='realtime_priority'):
        make_controller('str', {'realtime_priority': 100})
    with pytest.raises(ValueError, match=f'controller must be one of {", ".join(CONTROLLERS)}'):
        make_controller('lqg', {})


def test_make_dither_uses_the_node_default_seed():
    assert make_dither({}).seed == 7
    assert make_dither({'seed': 3, 'frame_size': 50}).seed == 3


@pytest.mark.parametrize('section, key, value', [
    ('plant', 'realtime_priority', 120), ('plant', 'mode', 'fast'), ('plant', 'k9', 1.0),
    ('str', 'model_every', 0), ('pdc', 'dither_source', 'air'), ('dither', 'frame_size', 0),
    ('identifier', 'scheme', 'D'), ('recorder', 'storage', 'zip'), ('recorder', 'bogus', 1),
    ('fxlms', 'secondary_model', 'guess'), ('fxlms', 'dither_source', 'air'),
])
def test_resolve_config_checks_every_section(section, key, value):
    with pytest.raises(ValueError, match=rf'^{section}: .*{key}'):
        resolve_config({'experiment': 'isolator', section: {key: value}})


def test_resolve_config_accepts_node_parameters():
    cfg = resolve_config({'experiment': 'duct', 'controller': 'pdc',
                          'plant': {'realtime_priority': 20, 'mode': 'realtime'},
                          'pdc': {'realtime_priority': 0, 'use_sim_time': False},
                          'recorder': {'writer_thread': False}})
    assert cfg['pdc']['realtime_priority'] == 0


@pytest.mark.parametrize('name', [n for n, s in SECTIONS.items() if s.core])
def test_section_defaults_build_the_core(name):
    sec = SECTIONS[name]
    # the audio adapter's core takes the card's rate from the server or device
    core = sec.make_core({'card_rate': 48000.0} if name == 'audio_io' else {})
    assert type(core) is sec.core_class()


def test_the_node_registry_names_every_section():
    from anc_suite import registry as nodes

    assert list(nodes.NODES) == list(SECTIONS)
    assert nodes.executable('fxlms') == 'fxlms_controller'
    assert nodes.EXECUTABLES['fxlms_controller'] == 'anc_suite.nodes.fxlms_controller:main'
    # composed executables come after the nodes' and name no section of their own
    assert list(nodes.EXECUTABLES)[len(SECTIONS):] == ['realtime_host']
    assert nodes.EXECUTABLES['realtime_host'] == 'anc_suite.nodes.realtime_host:main'


def test_each_core_documents_its_parameters_from_its_schema():
    """The class docstring of every controller core (and the identifier) lists each parameter
    of its schema once, in one Parameters section, with the schema's default."""
    from anc_control.armax import ArxIdentifier

    for cls in [*(c.core_class() for c in CONTROLLERS.values()), ArxIdentifier]:
        doc = cls.__doc__
        assert doc.count('\n    Parameters\n    ----------\n') == 1, cls.__name__
        section = doc.split('\n    Parameters\n    ----------\n')[1].split('\n    Notes\n')[0]
        for name, p in cls.SCHEMA.items():
            assert section.count(f'\n    {name} : ') + section.startswith(f'    {name} : ') == 1, \
                (cls.__name__, name)
            assert f'default {p.default!r}' in section, (cls.__name__, name)
