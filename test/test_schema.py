"""The parameter schema form (anc_control.schema) and the cores' schemas: every core checks its
arguments with one, its constructor's defaults are the schema's, every number has a unit."""
import inspect
import math

import numpy as np
import pytest

from anc_control.armax import IDENTIFIER_SCHEMA, ArxIdentifier
from anc_control.dither import DITHER_SCHEMA, Dither
from anc_control.pdc import PDC_SCHEMA, PlantDisturbanceCanceler
from anc_control.schema import Param, Schema
from anc_control.str import STR_SCHEMA, SelfTuningRegulator
from anc_plants import PLANTS, plant_class

CORES = [(ArxIdentifier, IDENTIFIER_SCHEMA), (SelfTuningRegulator, STR_SCHEMA),
         (PlantDisturbanceCanceler, PDC_SCHEMA), (Dither, DITHER_SCHEMA)]


@pytest.mark.parametrize('param, value, expected', [
    (Param(1.0, 0.0, 1.0), 1, 1.0),
    (Param(1.0, 0.0, 1.0), np.float32(0.5), 0.5),
    (Param(1, 1, 5, kind=int), np.int64(3), 3),
    (Param(None, 0.0, math.inf, lo_open=True, finite=False), None, None),
    (Param(1.0, 0.0, math.inf, lo_open=True, finite=False), math.inf, math.inf),
    (Param(True, kind=bool), np.bool_(False), False),
    (Param('a', kind=str, choices=('a', 'b')), 'b', 'b'),
    (Param(1, kind=int, choices=(1, -1)), -1, -1),
    (Param([], kind=list), [1, 2.5], [1.0, 2.5]),
    (Param([], kind=list, item=str), ('x',), ['x']),
])
def test_param_accepts_and_converts(param, value, expected):
    got = param.check('p', value)
    assert got == expected and type(got) is type(expected)


@pytest.mark.parametrize('param, value', [
    (Param(1.0, 0.0, 1.0, lo_open=True), 0.0), (Param(1.0, 0.0, 1.0, hi_open=True), 1.0),
    (Param(1.0, 0.0, 1.0), math.nan), (Param(1.0, 0.0, math.inf), math.inf),
    (Param(1.0), '0.5'), (Param(1.0), True), (Param(1, 1, kind=int), 2.0),
    (Param(1, 1, kind=int), True), (Param(1, 1, kind=int), 0), (Param(True, kind=bool), 1),
    (Param('a', kind=str, choices=('a', 'b')), 'c'), (Param(1, kind=int, choices=(1, -1)), True),
    (Param(1.0), None), (Param([], kind=list), ['x']), (Param([], kind=list), 'x'),
])
def test_param_refuses_naming_the_parameter(param, value):
    with pytest.raises(ValueError, match=r'^p must be '):
        param.check('p', value)


def test_domain_text():
    assert Param(1.0, 0.5, 1.0).domain() == 'in [0.5, 1.0]'
    assert Param(1.0, 0.0, math.inf, lo_open=True).domain() == 'in (0.0, inf)'
    assert Param(1.0, 0.0, math.inf, lo_open=True, finite=False).domain() == 'in (0.0, inf]'
    assert Param(11, 1, 2000, kind=int).domain() == 'an integer in [1, 2000]'
    assert Param(None, 1, kind=int).domain() == 'an integer in [1, inf) or None (unset)'
    assert Param('', kind=str, choices=('', 'x')).domain() == "one of '' | x"
    assert Param(1e12, 0.0, 1e12).domain() == 'in [0.0, 1e+12]'


def test_schema_check_complete_and_views():
    s = Schema({'a': Param(1.0, 0.0, 2.0, unit='s'), 'b': Param(2, 1, kind=int, node=True)},
               label='thing')
    assert s.complete({'a': 1}) == {'a': 1.0, 'b': 2}
    with pytest.raises(ValueError, match=r"unknown thing parameter\(s\) \['c'\]; valid: a, b"):
        s.check({'c': 1})
    assert list(s.where(node=True)) == ['b'] and list(s.where(node=False)) == ['a']
    assert all(p.read_only for p in s.updated(read_only=True).values())
    assert s.with_defaults({'b': 5})['b'].default == 5 and s['b'].default == 2
    assert list(s | {'c': Param(0.0)}) == ['a', 'b', 'c']


@pytest.mark.parametrize('cls, schema', CORES, ids=lambda x: getattr(x, '__name__', ''))
def test_core_constructor_defaults_are_the_schema(cls, schema):
    """The schema is the one list of a core's parameters: every keyword of its constructor is
    in it with the same default (n, m of the identifier have none: the schema's are the node's);
    a core that takes ``**supervision`` takes exactly the supervisor's parameters through it."""
    from anc_control.supervisor import SUPERVISOR_PARAMS
    from anc_core.core import Core
    if issubclass(cls, Core):      # the constructor is the schema's own (anc_core.core.Core)
        assert cls.SCHEMA is schema
        assert cls(**schema.defaults()).settings == cls().settings
        with pytest.raises(ValueError, match=r"unknown .*parameter\(s\): \['no_such'\]"):
            cls(no_such=1)
        return
    sig = inspect.signature(cls.__init__)
    keywords = [k for k, p in sig.parameters.items()
                if k != 'self' and p.kind is not inspect.Parameter.VAR_KEYWORD]
    extra = set(SUPERVISOR_PARAMS) if 'supervision' in sig.parameters else set()
    assert set(keywords) | extra == set(schema) and not set(keywords) & extra
    for name in keywords:
        default = sig.parameters[name].default
        if default is not inspect.Parameter.empty:
            assert schema[name].default == default, name


@pytest.mark.parametrize('name', list(PLANTS))
def test_plant_defaults_build_the_plant(name):
    cls = plant_class(name)
    values = {k: v for k, v in cls.schema().defaults().items() if v is not None and v != []}
    assert cls(**values).params == cls().params


def _all_schemas():
    out = [(cls.__name__, s) for cls, s in CORES]
    out += [(name, plant_class(name).schema()) for name in PLANTS]
    return out


@pytest.mark.parametrize('label, schema', _all_schemas(), ids=lambda x: x if isinstance(x, str) else '')
def test_every_parameter_has_a_doc_a_unit_and_a_default_in_its_domain(label, schema):
    for name, p in schema.items():
        assert p.doc and ' | ' not in p.doc, (label, name)
        if p.numeric:
            assert p.unit, (label, name)
        if p.kind is float and p.default is not None:
            assert isinstance(p.default, float), (label, name)
        assert p.check(name, p.default) == p.default, (label, name)


def test_cores_refuse_what_their_schema_refuses():
    for cls, schema in CORES:
        args = {'n': 2, 'm': 2} if cls is ArxIdentifier else {}
        for name, p in schema.items():
            bad = '__x__' if p.kind is not str else 7
            with pytest.raises(ValueError, match=name):
                cls(**{**args, name: bad})
