"""A live change in two halves: ``prepare`` (validation, off the sample clock) then
``apply_prepared`` (on the clock) gives the same core as ``configure``, sample for sample; a
prepared change whose base settings changed is refused, and the node validates it again."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anc_control.feedforward import FeedforwardFxLMS
from anc_control.pdc import PlantDisturbanceCanceler
from anc_control.schema import StaleChange
from anc_control.str import SelfTuningRegulator
from anc_suite.testing import (
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

#: per core: a factory and the live changes drawn from (one or more at once)
CORES = {
    'pdc': (lambda: PlantDisturbanceCanceler(n=2, m=2, fir_length=8, eta=1e-3, seed=3), {
        'eta': [2e-3, 5e-4], 'scheme': ['A', 'C'], 'freeze': [True], 'delta': [100.0],
        'fir_length': [5, 12], 'n': [3], 'dither_amplitude': [0.5], 'forgetting': [0.999],
        'tuning': ['offline'], 'reset_threshold': [25.0], 'u_max': [0.5],
        'notch_radius': [0.9]}),
    'str': (lambda: SelfTuningRegulator(n=2, m=3, beta1_min=0.05), {
        'forgetting': [0.999, 0.99], 'delta': [10.0], 'n': [3], 'estimator': ['projection'],
        'freeze': [True], 'delay': [2], 'u_max': [0.5], 'beta1_min': [0.1],
        'reset_threshold': [25.0], 'y_limit': [5.0]}),
    'fxlms': (lambda: FeedforwardFxLMS(fir_length=6, model_n=2, model_m=2, seed=4), {
        'mu': [0.02, 0.005], 'fir_length': [4], 'model_n': [3], 'model_delta': [100.0],
        'freeze': [True], 'normalized': [False], 'dither_amplitude': [0.3],
        'feedback_model': ['online'], 'notch_radius': [0.95], 'u_max': [0.5]}),
}


def _run(kind, core, ys):
    out = np.empty(len(ys))
    for i, (y, x) in enumerate(ys):
        out[i] = core.step(y, x=x)
    return out


def _settings(core):
    return core.settings


def _inputs(seed, n):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    return np.column_stack([np.sin(0.3 * t) + 0.1 * rng.normal(size=n), rng.normal(size=n)])


@st.composite
def _change(draw, kind):
    options = CORES[kind][1]
    names = draw(st.lists(st.sampled_from(sorted(options)), min_size=1, max_size=3, unique=True))
    return {n: draw(st.sampled_from(options[n])) for n in names}


@pytest.mark.parametrize('kind', sorted(CORES))
@settings(max_examples=30, deadline=None)
@given(data=st.data(), seed=st.integers(0, 1000))
def test_prepared_path_equals_configure_sample_for_sample(kind, data, seed):
    change = data.draw(_change(kind))
    make = CORES[kind][0]
    ys = _inputs(seed, 300)
    a, b, untouched = make(), make(), make()
    for core in (a, b, untouched):
        _run(kind, core, ys[:150])
    a.configure(**change)
    prepared = b.prepare(**change)
    untouched.prepare(**change)                    # pure: touches nothing
    b.apply_prepared(prepared)
    assert _settings(a) == _settings(b)
    out_a, out_b = _run(kind, a, ys[150:]), _run(kind, b, ys[150:])
    np.testing.assert_array_equal(out_a, out_b)
    reference = make()
    _run(kind, reference, ys[:150])
    np.testing.assert_array_equal(_run(kind, untouched, ys[150:]), _run(kind, reference, ys[150:]))


@pytest.mark.parametrize('kind, name, first, second', [
    ('pdc', 'eta', 2e-3, 5e-4), ('str', 'forgetting', 0.999, 0.99), ('fxlms', 'mu', 0.02, 0.005)])
def test_a_stale_prepared_change_is_refused_and_changes_nothing(kind, name, first, second):
    core = CORES[kind][0]()
    stale = core.prepare(**{name: first})
    core.configure(**{name: second})            # the base changed after the prepare
    before = _settings(core)
    with pytest.raises(StaleChange, match='prepared against other settings'):
        core.apply_prepared(stale)
    assert _settings(core) == before
    applied = core.prepare(**{name: first})
    core.apply_prepared(applied)
    assert _settings(core)[name] == first
    with pytest.raises(StaleChange):            # once applied, it is stale itself
        core.apply_prepared(applied)


def test_prepare_refuses_what_configure_refuses():
    pdc = CORES['pdc'][0]()
    with pytest.raises(ValueError, match='eta'):
        pdc.prepare(eta=-1.0)
    with pytest.raises(ValueError, match='unknown PDC'):
        pdc.prepare(bogus=1)
    with pytest.raises(ValueError, match='u_max'):
        SelfTuningRegulator().prepare(u_max=-20.0)
    assert not pdc.prepare(eta=1e-4).rebuilds and pdc.prepare(fir_length=9).rebuilds


@pytest.mark.ros
def test_the_node_applies_the_prepared_change_and_validates_a_stale_one_again(ros_context):
    from rclpy.parameter import Parameter

    from anc_suite.nodes.pdc_controller import PdcController

    node = PdcController(context=ros_context)
    try:
        twin = PlantDisturbanceCanceler(**node.core_params())
        # two changes queued: the second is prepared against the first (the queued result)
        assert node.set_parameters([Parameter('eta', value=2e-7)])[0].successful
        assert node.set_parameters([Parameter('scheme', value='C')])[0].successful
        assert node.prepared.changes == {'eta': 2e-7, 'scheme': 'C'}
        node.apply_pending(10)
        twin.configure(eta=2e-7, scheme='C')
        assert node.reprepared == 0
        assert node.core.settings == twin.settings
        # the core's settings change between the validation and the boundary: not applied
        # blindly, validated again on the clock (and counted)
        assert node.set_parameters([Parameter('eta', value=3e-7)])[0].successful
        node.core.configure(scheme='A')
        twin.configure(scheme='A')
        node.apply_pending(11)
        twin.configure(eta=3e-7)
        assert node.reprepared == 1
        assert node.core.settings == twin.settings
        assert node.changes[-1] == (11, {'eta': 3e-7})
    finally:
        node.destroy_node()
