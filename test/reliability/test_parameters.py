"""Guarantee 4: a table-driven test over every declared parameter of every node.

The table is not hard-coded: each node class is constructed once at collection time and its
declared parameters and descriptors (type, ``integer_range`` / ``floating_point_range``, choices
from ``additional_constraints`` or the description, ``read_only``) generate the cases, so a new
parameter is covered automatically:

* ``wrong_type`` — a value of another ROS type;
* ``below`` / ``above`` — just outside a declared finite range bound; ``nan`` for doubles;
* ``bad_choice`` — a value outside the declared choices;
* ``low`` / ``high`` — the valid extremes: the declared bound, or, where the bound is open (the
  core refuses it, with a reason), the nearest representable value inside it.

Live parameters are set through ``set_parameters_atomically`` (what the parameter service calls):
a refusal must come with a reason and leave every parameter, the node's attributes and its core's
settings unchanged; an accepted extreme is applied at a sample boundary and the node then
processes samples with finite outputs ("stable"); it is then restored. Read-only parameters must
refuse every set, and their extremes are tried as start-up overrides (the node must construct,
or refuse with a reason, and run).
"""
from __future__ import annotations

import copy
import math
import re
import resource
import sys

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType as PT

from .conftest import fresh_domain


def _node_kinds() -> list:
    """Every node of the registry (the plant once per paper plant) that starts on any machine
    (``audio_io``, which needs an audio server, has its own tests: test_audio_io.py)."""
    from anc_compose.experiment import EXPERIMENTS
    from anc_suite.registry import NODES

    out = []
    for section in (s for s, node in NODES.items() if not node.needs):
        out += ([f'plant:{p}' for p in EXPERIMENTS]
                if section == 'plant' else [section])
    return out


NODE_KINDS = _node_kinds()
_BAG_COUNTER = [0]


def _factory(kind: str, tmp_dir):
    from anc_suite.registry import node_class

    name, _, plant = kind.partition(':')
    if name == 'plant':
        return node_class('plant'), {'plant': plant}
    if name == 'recorder':
        _BAG_COUNTER[0] += 1
        return node_class('recorder'), {'output': f'{tmp_dir}/bag{_BAG_COUNTER[0]}'}
    return node_class(name), {}


def _make(ctx, kind, tmp_dir, **over):
    from rclpy.parameter import Parameter

    cls, base = _factory(kind, tmp_dir)
    base.update(over)
    return cls(parameter_overrides=[Parameter(k, value=v) for k, v in base.items()], context=ctx)


def _choices(desc) -> list[str] | None:
    text = desc.additional_constraints or ''
    if text.startswith('one of:'):
        return [c.strip() for c in text[len('one of:'):].split(',')]
    m = re.search(r"((?:''|[\w/.\-]+)(?: \| (?:''|[\w/.\-]+))+)", desc.description or '')
    if m:
        return ['' if c == "''" else c for c in m.group(1).split(' | ')]
    return None


def _typed(ptype, text):
    if ptype == PT.PARAMETER_INTEGER:
        return int(text)
    return float(text) if ptype == PT.PARAMETER_DOUBLE else text


def _cases(name, desc, value) -> list[tuple[str, object]]:
    """(case, value) for one parameter, from its descriptor only."""
    t = desc.type
    wrong = {PT.PARAMETER_BOOL: 'yes', PT.PARAMETER_INTEGER: 'x', PT.PARAMETER_DOUBLE: 'x',
             PT.PARAMETER_STRING: 3, PT.PARAMETER_STRING_ARRAY: 'x', PT.PARAMETER_DOUBLE_ARRAY: 'x',
             PT.PARAMETER_INTEGER_ARRAY: 'x', PT.PARAMETER_BOOL_ARRAY: 'x'}
    out = [('wrong_type', wrong.get(t, 'x'))]
    if t == PT.PARAMETER_INTEGER and desc.integer_range:
        r = desc.integer_range[0]
        if r.from_value > -2**63:
            out += [('below', r.from_value - 1), ('low', r.from_value)]
        if r.to_value < 2**63 - 1:
            out += [('above', r.to_value + 1), ('high', r.to_value)]
        else:
            out.append(('high', r.to_value))
    if t == PT.PARAMETER_DOUBLE:
        out.append(('nan', math.nan))
        if desc.floating_point_range:
            r = desc.floating_point_range[0]
            if math.isfinite(r.from_value):
                out += [('below', r.from_value - max(1.0, abs(r.from_value))), ('low', r.from_value)]
            if math.isfinite(r.to_value):
                out += [('above', r.to_value + max(1.0, abs(r.to_value))), ('high', r.to_value)]
    ch = _choices(desc)
    if ch:
        out.append(('bad_choice', {PT.PARAMETER_INTEGER: -7, PT.PARAMETER_DOUBLE: -7.0}.get(
            t, '__not_a_choice__')))
        out += [(f'choice_{c or "empty"}', _typed(t, c)) for c in ch]
    return out


#: cases the descriptor cannot give: a bool has no range, so both of its values are its ends
EXTRA_CASES = {'freeze': [('choice_true', True), ('choice_false', False)]}


def _introspect():
    """{kind: [(param, case, value, read_only)]} from freshly constructed nodes."""
    import tempfile

    import rclpy

    table = {}
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=fresh_domain())
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for kind in NODE_KINDS:
                node = _make(ctx, kind, tmp)
                try:
                    rows = []
                    for name in sorted(node._parameters):
                        desc = node.describe_parameter(name)
                        for case, v in _cases(name, desc, node.get_parameter(name).value):
                            rows.append((name, case, v, bool(desc.read_only)))
                        for case, v in EXTRA_CASES.get(name, []):
                            rows.append((name, case, v, bool(desc.read_only)))
                    table[kind] = rows
                finally:
                    close = getattr(node, 'close', None)
                    if close:
                        close()
                    node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return table


TABLE = _introspect()

# ---- behaviour that is truly missing (strict xfail: remove once fixed) ------------------------
KNOWN = {}


def _params():
    out = []
    for kind, rows in TABLE.items():
        for name, case, v, ro in rows:
            reason = KNOWN.get((kind.split(':')[0], name, case)) or KNOWN.get((kind, name, case))
            marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
            out.append(pytest.param(kind, name, case, v, ro, id=f'{kind}-{name}-{case}', marks=marks))
    return out


# ---- fixtures -------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def ctx():
    import rclpy

    c = rclpy.Context()
    rclpy.init(context=c, domain_id=fresh_domain())
    yield c
    rclpy.try_shutdown(context=c)


@pytest.fixture(scope='module')
def live(ctx, tmp_path_factory):
    tmp = tmp_path_factory.mktemp('param_bags')
    nodes = {}

    def get(kind):
        if kind not in nodes:
            nodes[kind] = _make(ctx, kind, tmp)
        return nodes[kind]
    get.tmp = tmp
    yield get
    for n in nodes.values():
        close = getattr(n, 'close', None)
        if close:
            close()
        n.destroy_node()


@pytest.fixture
def memory_guard():
    """Cap the address space (current + 4 GB) so that an absurd but declared size fails with
    MemoryError instead of taking the shared machine down."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open('/proc/self/status') as fh:
        vm = next(int(line.split()[1]) for line in fh if line.startswith('VmSize:')) * 1024
    resource.setrlimit(resource.RLIMIT_AS, (vm + 4 * 2**30, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# ---- state, application, stability -----------------------------------------------------------
def _fingerprint(node) -> dict:
    out = {'params': {n: _norm(node.get_parameter(n).value) for n in node._parameters}}
    simple = (bool, int, float, str, type(None))
    out['attrs'] = {k: v for k, v in vars(node).items() if isinstance(v, simple)
                    and not k.startswith('_t') and k not in ('_ready',)}
    core = getattr(node, 'core', None)
    for attr in ('settings', 'params'):
        v = getattr(core, attr, None)
        if isinstance(v, dict):
            out['core'] = copy.deepcopy(v)
    if core is not None and 'core' not in out:
        out['core'] = repr(core)
    plant = getattr(node, 'plant', None)
    if plant is not None and hasattr(plant, 'dt'):
        out['plant_dt'] = plant.dt
    out['pending'] = dict(getattr(node, '_pending', {}) or {})
    return out


def _norm(v):
    if isinstance(v, float) and math.isnan(v):
        return 'nan'
    if isinstance(v, (list, tuple)) or type(v).__name__ == 'array':
        return [_norm(x) for x in v]
    return v


def _set(node, name, value):
    from rclpy.parameter import Parameter

    return node.set_parameters_atomically([Parameter(name, value=value)])


def _apply(node, k=0):
    if getattr(node, 'has_pending', False):
        node.apply_pending(k)


def _exercise(node, samples=200) -> None:
    """Process samples through the node's own per-sample code; outputs must stay finite."""
    rng = np.random.default_rng(0)
    t = np.arange(samples)
    y = np.sin(0.2 * t) + 0.05 * rng.standard_normal(samples)
    core = getattr(node, 'core', None)
    if hasattr(node, 'process'):
        base = getattr(node, 'k_next', None) or 10_000
        for i in range(samples):
            k = base + i
            if getattr(node, 'has_pending', False):
                node.apply_pending(k)
            node.process(k, float(y[i]), 0.0)
        last = getattr(node, '_last', None)
        if last is not None:
            assert all(math.isfinite(x) for x in last[1:]), last
        if core is not None and hasattr(core, 'theta'):
            assert np.isfinite(np.asarray(core.theta)).all()
    elif hasattr(node, 'publish_frame'):
        node.end = node.end or 0
        for _ in range(3):
            node.publish_frame()
        assert np.isfinite(node.core.frame(100)).all()
    elif hasattr(node, 'plant') and hasattr(node.plant, 'step'):
        p = node.plant
        p.reset(0)
        vals = [p.step(0.0) for _ in range(samples)]
        assert np.isfinite(vals).all()


def _refused(result) -> bool:
    return not result.successful and bool(result.reason.strip())


# ---- the table -------------------------------------------------------------------------------
VALID_CASES = ('low', 'high')


@pytest.mark.parametrize('kind, name, case, value, read_only', _params())
def test_parameter(kind, name, case, value, read_only, live, ctx, memory_guard):
    node = live(kind)
    before = _fingerprint(node)
    desc = node.describe_parameter(name)
    choices = _choices(desc) or []
    is_valid_choice = case.startswith('choice_')
    if read_only:
        res = _set(node, name, value)
        assert _refused(res), f'read-only {name} accepted {value!r}'
        assert _fingerprint(node) == before
        if case in VALID_CASES or is_valid_choice:
            _startup_ok(ctx, kind, name, value, desc, live.tmp)
        else:
            _startup_refused(ctx, kind, name, value, live.tmp)
        return
    if case in VALID_CASES or is_valid_choice:
        original = node.get_parameter(name).value
        res = _set(node, name, value)
        if not res.successful and case in VALID_CASES:
            # an open bound (the description says so; the core refuses with a reason): the
            # nearest value inside must be accepted
            assert res.reason.strip(), f'{name}={value!r} refused without a reason'
            assert _fingerprint(node) == before
            if _names_other(res.reason, name, node):
                return      # a cross-parameter constraint (u_min < u_max, Δ ≤ ℓ …), with its reason
            inward = math.nextafter(value, math.inf if case == 'low' else -math.inf) \
                if isinstance(value, float) else value + (1 if case == 'low' else -1)
            value = inward
            res = _set(node, name, value)
        assert res.successful, f'{name}={value!r} refused: {res.reason}'
        try:
            _apply(node)
            _exercise(node)
            assert _norm(node.get_parameter(name).value) == _norm(value)
        finally:
            r = _set(node, name, original)
            assert r.successful, f'restoring {name}={original!r} refused: {r.reason}'
            _apply(node)
        return
    # invalid: refused with a reason, nothing changed — live, and as a start-up override
    if case == 'bad_choice':
        assert choices, 'bad_choice case without choices'
    res = _set(node, name, value)
    assert _refused(res), f'{name}={value!r} ({case}) accepted'
    assert _fingerprint(node) == before, 'a refused set changed the node'
    _startup_refused(ctx, kind, name, value, live.tmp)


def _refusals():
    from rclpy.exceptions import ParameterException
    return (ValueError, TypeError, ParameterException)


def _startup_ok(ctx, kind, name, value, desc, tmp):
    try:
        node = _make(ctx, kind, tmp, **{name: value})
    except _refusals() as exc:  # a refusal must carry a reason
        msg = str(exc).strip()
        assert msg, f'start-up with {name}={value!r} failed without a reason'
        if _names_other(msg, name, None, kind):
            return          # a cross-parameter constraint, refused with its reason
        inward = None
        if isinstance(value, float):
            inward = math.nextafter(value, math.inf if value == _bound(desc, 'lo') else -math.inf)
        elif isinstance(value, int) and not isinstance(value, bool):
            inward = value + (1 if value == _bound(desc, 'lo') else -1)
        if inward is None:
            raise
        node = _make(ctx, kind, tmp, **{name: inward})
    try:
        _exercise(node)
    finally:
        close = getattr(node, 'close', None)
        if close:
            close()
        node.destroy_node()


def _names_other(reason: str, name: str, node, kind=None) -> bool:
    """True when ``reason`` names a declared parameter other than ``name``."""
    if node is not None:
        names = set(node._parameters)
    else:
        names = {r[0] for r in TABLE[kind]}
    return any(re.search(rf'\b{re.escape(n)}\b', reason) for n in names - {name, 'plant'})


def _bound(desc, which):
    r = (desc.floating_point_range or desc.integer_range)
    if not r:
        return None
    return r[0].from_value if which == 'lo' else r[0].to_value


def _startup_refused(ctx, kind, name, value, tmp):
    try:
        node = _make(ctx, kind, tmp, **{name: value})
    except _refusals() as exc:  # rclpy or the core refuses: must say why
        assert str(exc).strip(), f'{name}={value!r} refused at start-up without a reason'
        return
    close = getattr(node, 'close', None)
    if close:
        close()
    node.destroy_node()
    pytest.fail(f'start-up override {name}={value!r} was accepted')


def test_table_covers_every_node_and_parameter():
    """The introspected table is not empty and covers the parameters of SPEC §4."""
    names = {kind: {r[0] for r in rows} for kind, rows in TABLE.items()}
    assert {'plant', 'mode', 'actuation_topic', 'actuation_timeout_s', 'max_samples', 'seed'} \
        <= names['plant:isolator']
    assert {'algorithm', 'n', 'm', 'delta', 'forgetting', 'eta', 'scheme', 'publish_every'} \
        <= names['identifier']
    assert {'n', 'm', 'beta1_min', 'beta1_sign', 'u_min', 'u_max', 'model_source'} <= names['str']
    assert {'tuning', 'scheme', 'fir_length', 'eta', 'u_min', 'u_max', 'model_source'} <= names['pdc']
    assert {'fir_length', 'mu', 'secondary_model', 'model_n', 'freeze', 'dither_source'} \
        <= names['fxlms']
    assert {'amplitude', 'distribution', 'seed', 'frame_size'} <= names['dither']
    assert {'topics', 'output', 'storage', 'split_every_s'} <= names['recorder']
    assert sum(len(r) for r in TABLE.values()) > 200


if __name__ == '__main__':  # pragma: no cover - print the table
    for kind, rows in TABLE.items():
        for r in rows:
            print(kind, *r, file=sys.stdout)
