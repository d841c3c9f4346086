"""Node suite in one process (one EventsExecutor): lockstep equals anc_compose.simulate, live
parameters at sample boundaries, refused values, the controller swap, timeouts."""
import math
import time

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_suite.ros.graph import NodeGraph
from anc_suite.testing import (
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros


def _sim(controller, n, overrides=None):
    cfg = {'experiment': 'isolator', 'controller': controller, 'samples': n}
    for k, v in (overrides or {}).items():
        cfg[k] = v
    return simulate(cfg, with_reference=False)


def _maxdiff(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def test_str_lockstep_reproduces_simulate(ros_context):
    n = 2000
    with NodeGraph('isolator', controller='str', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        res = graph.run()
    ref = _sim('str', n)
    assert _maxdiff(res.y, ref.y) <= 1e-12
    assert _maxdiff(res.u, ref.u) <= 1e-12
    assert _maxdiff(res.dither, ref.dither) <= 1e-12
    assert _maxdiff(res.c, ref.c) <= 1e-12
    c = res.counters['plant']
    assert c['samples'] == n and c['timeouts'] == 0
    assert res.counters['str']['processed'] == n and res.counters['str']['gaps'] == 0
    assert (res.driver == 1).all()


def test_pdc_online_b_lockstep_reproduces_simulate(ros_context):
    n = 1500
    over = {'pdc': {'tuning': 'online', 'scheme': 'B'}}
    with NodeGraph('isolator', controller='pdc', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert 'dither' in graph.nodes          # δ comes from the dither node over dither/delta
        res = graph.run()
    ref = _sim('pdc', n, over)
    assert _maxdiff(res.y, ref.y) <= 1e-12
    assert _maxdiff(res.u, ref.u) <= 1e-12
    assert _maxdiff(res.dither, ref.dither) <= 1e-12
    assert _maxdiff(res.c, ref.c) <= 1e-12
    assert np.std(res.dither) > 0.3             # a real U(±1) dither went through
    assert res.counters['pdc']['dither_missing'] == 0


@pytest.mark.parametrize('experiment, controller, section, n', [
    ('isolator', 'pdc', {'tuning': 'offline', 'scheme': 'C'}, 600),
    ('isolator', 'pdc', {'tuning': 'online', 'scheme': 'A'}, 600),
    ('isolator', 'pdc', {'tuning': 'online', 'scheme': 'C'}, 600),
    ('magnetostrictive', 'pdc', {}, 1300),      # adapt_after = 1000 in the file
    ('magnetostrictive', 'str', {}, 1300),
])
def test_every_architecture_reproduces_simulate(ros_context, experiment, controller, section, n):
    """Every parameter of the file reaches the node (none silently ignored): same samples."""
    over = {controller: section} if section else {}
    with NodeGraph(experiment, controller=controller, samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        res = graph.run()
        d_hat = graph.nodes['pdc'].history['d_hat'] if controller == 'pdc' else None
    cfg = {'experiment': experiment, 'controller': controller, 'samples': n, **over}
    ref = simulate(cfg, with_reference=False)
    assert _maxdiff(res.y, ref.y) <= 1e-12
    assert _maxdiff(res.u, ref.u) <= 1e-12
    assert _maxdiff(res.dither, ref.dither) <= 1e-12
    if controller == 'pdc':            # the disturbance estimate the node publishes, too
        assert _maxdiff(d_hat, ref.d_hat) <= 1e-12


@pytest.mark.parametrize('over', [{}, {'fxlms': {'dither_source': 'topic'}}],
                         ids=['internal-dither', 'dither-node'])
def test_fxlms_lockstep_reproduces_simulate(ros_context, over):
    """The feedforward FxLMS on plant/x (the file's section: its own dither; or the dither
    node's δ over dither/delta): sample for sample simulate, max |Δ| = 0."""
    n = 1500
    with NodeGraph('isolator', controller='fxlms', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert ('dither' in graph.nodes) == bool(over)
        res = graph.run()
    ref = _sim('fxlms', n, over)
    assert _maxdiff(res.y, ref.y) == 0.0
    assert _maxdiff(res.u, ref.u) == 0.0
    assert _maxdiff(res.dither, ref.dither) == 0.0
    assert _maxdiff(res.c, ref.c) == 0.0
    assert _maxdiff(res.x, ref.x) == 0.0
    assert np.std(res.dither) > 0.0
    c = res.counters['fxlms']
    assert c['processed'] == n and c['reference_missing'] == 0 and c['core_bad_samples'] == 0
    assert (res.driver == 3).all() and res.counters['plant']['timeouts'] == 0


def _duct_feedback_taps(taps):
    from anc_plants import make_plant
    return [float(v) for v in make_plant('duct').feedback_impulse_response(taps + 1)[1:]]


@pytest.mark.parametrize('over', [
    {'fxlms': {'feedback_model': 'online', 'feedback_taps': 32}},
    {'fxlms': {'feedback_model': 'given', 'feedback_taps': 24, 'feedback_theta': 'duct'},
     'plant': {'scenario': 'broadband', 'scenario_onset_s': 0.0}},
], ids=['tone-online-neutralisation', 'broadband-given-neutralisation'])
def test_fxlms_on_the_duct_reference_microphone_reproduces_simulate(ros_context, over):
    """The duct's reference microphone with the acoustic feedback on (x = x_p + F[u]) and the
    controller's feedback neutralisation, which runs on the applied u (plant/u): the node graph
    in lockstep is simulate sample for sample, max |Δ| = 0."""
    n = 1200
    over = {k: dict(v) for k, v in over.items()}
    if over['fxlms'].get('feedback_theta') == 'duct':
        over['fxlms']['feedback_theta'] = _duct_feedback_taps(over['fxlms']['feedback_taps'])
    with NodeGraph('duct', controller='fxlms', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        res = graph.run()
    ref = simulate({'experiment': 'duct', 'controller': 'fxlms', 'samples': n, **over},
                   with_reference=False)
    for name in ('y', 'u', 'x', 'dither', 'c'):
        assert _maxdiff(getattr(res, name), getattr(ref, name)) == 0.0, name
    assert np.abs(res.u).max() > 0.05                 # the controller acted
    c = res.counters['fxlms']
    assert c['processed'] == n and c['reference_missing'] == 0 and c['core_bad_samples'] == 0
    assert (res.driver == 3).all() and res.counters['plant']['timeouts'] == 0


def test_fxlms_feedback_settings_are_live_and_refused_with_a_reason(ros_context):
    """A list parameter with an empty default (feedback_theta, like model_theta) is declared
    when given at start-up; then every feedback setting is live and checked together."""
    from rclpy.parameter import Parameter

    from anc_suite.nodes.fxlms_controller import FxlmsController

    start = {'feedback_model': 'given', 'feedback_taps': 2, 'feedback_theta': [0.1, 0.2]}
    node = FxlmsController(context=ros_context,
                           parameter_overrides=[Parameter(k, value=v) for k, v in start.items()])
    try:
        for change in ({'feedback_theta': [0.1, 0.2, 0.3]}, {'feedback_taps': 3},
                       {'feedback_model': 'guess'}, {'feedback_taps': 0},
                       {'feedback_delta': -1.0}):
            res = node.set_parameters_atomically([Parameter(k, value=v) for k, v in change.items()])
            assert not res.successful and next(iter(change)) in res.reason, (change, res.reason)
        assert list(node.get_parameter('feedback_theta').value) == [0.1, 0.2]
        np.testing.assert_array_equal(node.core.feedback_path, [0.1, 0.2])
        res = node.set_parameters_atomically([Parameter('feedback_taps', value=3),
                                              Parameter('feedback_theta', value=[0.3, 0.2, 0.1])])
        assert res.successful, res.reason
    finally:
        node.destroy_node()


def test_live_swap_str_to_fxlms_at_boundary(ros_context):
    n, k_swap = 2000, 800
    over = {'plant': {'actuation_topic': 'str/u'}}
    with NodeGraph('isolator', controller='both', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert {'str', 'pdc', 'fxlms'} <= set(graph.nodes)
        graph.set_parameters('plant', {'actuation_topic': 'fxlms/u'}, at_sample=k_swap)
        res = graph.run()
    assert (res.driver[:k_swap] == 1).all() and (res.driver[k_swap:] == 3).all()
    assert res.counters['plant']['timeouts'] == 0
    assert res.counters['fxlms']['processed'] == n
    assert np.isfinite(res.y).all()


def test_pdc_with_identifier_model_equals_own_model(ros_context):
    """PDC model_source: topic — the identifier (scheme B, the PDC's delta, equation-error
    regression) supplies the plant model; the run equals the PDC with its own model."""
    n = 1200
    pdc = {'scheme': 'B', 'regressor': 'equation_error'}
    over = {'pdc': {**pdc, 'model_source': 'topic'}, 'identifier': {'scheme': 'B', 'delta': 1e4}}
    with NodeGraph('isolator', controller='pdc', samples=n, identifier=True, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        res = graph.run()
    ref = _sim('pdc', n, {'pdc': pdc})
    assert _maxdiff(res.u, ref.u) <= 1e-12
    assert _maxdiff(res.y, ref.y) <= 1e-12
    assert res.counters['pdc']['models'] == n and res.counters['pdc']['model_timeouts'] == 0


def test_split_form_str_equals_direct_form(ros_context):
    n = 1500
    with NodeGraph('isolator', controller='str', samples=n, split=True,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert graph['str'].model_source == 'topic'
        res = graph.run()
    ref = _sim('str', n)
    assert _maxdiff(res.y, ref.y) <= 1e-12
    assert _maxdiff(res.u, ref.u) <= 1e-12
    assert res.counters['str']['models'] >= n - 1
    assert res.counters['str']['model_timeouts'] == 0


def test_str_attenuates_as_core_predicts(ros_context):
    n = 2000
    with NodeGraph('isolator', controller='str', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        res = graph.run()
    ref = simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n})
    att = res.attenuation_db()
    assert att == pytest.approx(ref.metrics['attenuation_db'], abs=1e-9)
    assert att > 30.0


def test_live_change_takes_effect_at_requested_sample(ros_context):
    n, k_change = 1200, 600
    over = {'pdc': {'scheme': 'B'}}
    with NodeGraph('isolator', controller='pdc', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        graph.set_parameters('pdc', {'scheme': 'C', 'eta': 2e-4}, at_sample=k_change)
        res = graph.run()
        assert graph['pdc'].get_parameter('scheme').value == 'C'
        assert graph['pdc'].core.scheme == 'C'
    assert res.changes['pdc'] == [(k_change, {'scheme': 'C', 'eta': 2e-4})]
    ref = _sim('pdc', n, over)
    # identical up to and including the sample before the change, different after it
    assert _maxdiff(res.u[:k_change], ref.u[:k_change]) == 0.0
    assert _maxdiff(res.u[k_change:k_change + 50], ref.u[k_change:k_change + 50]) > 1e-9


@pytest.mark.parametrize('name, value, fragment', [
    ('scheme', 'D', 'scheme'),
    ('eta', -1.0, 'eta'),
    ('fir_length', 0, 'fir_length'),
    ('eta', 'fast', 'type'),
    ('tuning', 'sometimes', 'tuning'),
    ('modelling_delay', 1000, 'modelling_delay'),
])
def test_invalid_values_refused_with_reason_and_no_change(ros_context, name, value, fragment):
    from rclpy.parameter import Parameter

    from anc_suite.nodes.pdc_controller import PdcController

    node = PdcController(context=ros_context)
    try:
        before = {p: node.get_parameter(p).value for p in ('scheme', 'eta', 'fir_length', 'tuning')}
        core_before = (node.core.scheme, node.core.fir_length, node.core.settings['eta'])
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful
        assert fragment.lower() in res.reason.lower()
        after = {p: node.get_parameter(p).value for p in before}
        assert after == before
        assert not node.has_pending
        assert (node.core.scheme, node.core.fir_length, node.core.settings['eta']) == core_before
    finally:
        node.destroy_node()


def test_order_change_resizes_estimator_at_boundary(ros_context):
    n = 800
    with NodeGraph('isolator', controller='str', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        graph.set_parameters('str', {'n': 4, 'm': 6}, at_sample=400)
        res = graph.run()
        assert graph['str'].core.theta.size == 10
    assert res.changes['str'][0][0] == 400
    assert np.isfinite(res.y).all()


def test_live_swap_pdc_to_str_at_boundary_improves_attenuation(ros_context):
    n, k_swap = 3000, 1000
    over = {'plant': {'actuation_topic': 'pdc/u'}}
    with NodeGraph('isolator', controller='both', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        graph.set_parameters('plant', {'actuation_topic': 'str/u'}, at_sample=k_swap)
        res = graph.run()
    # no lost or duplicated sample: every index driven exactly once, by PDC then by STR
    assert (res.driver[:k_swap] == 2).all() and (res.driver[k_swap:] == 1).all()
    assert res.counters['plant']['timeouts'] == 0
    assert res.counters['str']['processed'] == n and res.counters['pdc']['processed'] == n
    yu = res.y_uncontrolled()
    before = 20 * math.log10(np.std(yu[k_swap - 300:k_swap]) / np.std(res.y[k_swap - 300:k_swap]))
    after = 20 * math.log10(np.std(yu[-300:]) / np.std(res.y[-300:]))
    assert after > before + 10.0


def test_node_that_stops_driving_times_out_and_restart_reengages(ros_context):
    """The driving STR disappears mid-run: the plant applies u = 0 after actuation_timeout_s,
    warns and continues; a new STR node re-engages."""
    from anc_suite.nodes.str_controller import StrController

    n = 400
    over = {'plant': {'actuation_timeout_s': 0.05, 'resend_period_s': 0.01}}
    with NodeGraph('isolator', controller='str', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        state = {}

        def kill_at(k):
            if k == 100 and 'killed' not in state:
                state['killed'] = True
                node = graph.nodes.pop('str')
                graph.executor.remove_node(node)
                node.destroy_node()
            if k == 110 and 'restarted' not in state:
                state['restarted'] = True
                new = StrController(context=ros_context, parameter_overrides=[],
                                    namespace=graph.plant.get_namespace())
                graph.nodes['str'] = new
                graph.executor.add_node(new)

        graph.plant.on_boundary(kill_at)
        res = graph.run()
        c = graph.plant.counters()
    assert c['timeouts'] >= 10                        # samples 100…109 at least
    assert (res.driver[100:110] == 0).all() and (res.u[100:110] == 0.0).all()
    assert (res.driver[-100:] == 1).all()             # the new STR drives again
    assert np.isfinite(res.y).all()


@pytest.mark.serial
def test_realtime_plant_counts_late_ticks(ros_context):
    """Realtime in one process: 2 kHz magnetostrictive plant + STR for 1.5 s."""
    n = 3000
    over = {'plant': {'mode': 'realtime'}, 'str': {'n': 1, 'm': 31}}
    with NodeGraph('magnetostrictive', controller='str', samples=n, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        res = graph.run(timeout_s=30.0)
        c = res.counters['plant']
    assert c['ticks'] == n
    assert 0.0 <= c['late_fraction'] <= 1.0
    # the wall clock paces the plant: never faster than real time
    assert res.wall_s >= 0.95 * n / 2000.0
    assert res.wall_s < 4.0 * n / 2000.0 + 2.0
    # the sample clock takes the STR's u itself: after start-up the STR drives every tick
    # (late ticks hold its previous u), nothing is malformed, the latency is measured
    assert (res.driver[n // 2:] == 1).all()
    assert np.isfinite(res.u).all() and np.count_nonzero(res.u[n // 2:]) > 0.9 * (n - n // 2)
    assert c['bad_messages'] == 0
    # the clock started with u(0) back: no tick ran before the controller answered
    assert c['held'] == 0 and res.driver[0] == 1
    assert 0.0 < c['u_latency_p50_us'] < 1e6
    # runs of late ticks: consistent with the late count
    assert c['late_runs'] <= c['late_ticks'] and c['late_run_max'] <= c['late_ticks']
    assert (c['late_runs'] > 0) == (c['late_ticks'] > 0)
    assert (c['late_run_max_at'] >= 0) == (c['late_ticks'] > 0)
    print('in-process realtime late fraction', c['late_fraction'])


def test_realtime_clock_starts_without_controller_after_start_delay(ros_context):
    """Realtime with no controller on actuation_topic: the clock still starts (after
    start_delay_s waiting for u(0)); every tick applies u = 0 and counts as held."""
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    from anc_suite.nodes.plant import PlantSimulator

    n = 400
    params = [Parameter('plant', value='magnetostrictive'), Parameter('mode', value='realtime'),
              Parameter('max_samples', value=n), Parameter('start_delay_s', value=0.3),
              Parameter('realtime_priority', value=0)]
    plant = PlantSimulator(parameter_overrides=params, context=ros_context,
                           namespace=unique_namespace())
    ex = EventsExecutor(context=ros_context)
    ex.add_node(plant)
    try:
        t0 = time.monotonic()
        while not plant.finished and time.monotonic() - t0 < 10.0:
            ex.spin_once(timeout_sec=0.05)
        c = plant.counters()
    finally:
        ex.shutdown()
        plant.destroy_node()
    assert plant.finished
    assert time.monotonic() - t0 >= 0.55          # 0.3 s to start + 0.3 s armed, 0.2 s of ticks
    assert c['ticks'] == n and c['held'] == n and c['late_ticks'] == 0
    assert c['resends'] >= 3                      # y(0) re-sent while waiting for u(0)


def test_realtime_plant_counts_malformed_u(ros_context):
    """Realtime: a malformed message on the driving topic is counted and skipped by the sample
    clock's take; the plant keeps ticking and the controller keeps driving."""
    from std_msgs.msg import Float64MultiArray

    n = 2000
    ns = unique_namespace()
    over = {'plant': {'mode': 'realtime'}, 'str': {'n': 1, 'm': 31}}
    with NodeGraph('magnetostrictive', controller='str', samples=n, overrides=over,
                   context=ros_context, namespace=ns) as graph:
        bad = Float64MultiArray()
        bad.data = [1.0, 2.0]                  # no k0 label: not a sample frame
        pub = graph.plant.create_publisher(Float64MultiArray, 'str/u', 10)
        sent = []

        def inject(k):
            if k in (500, 1000, 1500):
                pub.publish(bad)
                sent.append(k)
        graph.plant.on_boundary(inject)
        res = graph.run(timeout_s=30.0)
        c = res.counters['plant']
    assert sent == [500, 1000, 1500]
    assert c['ticks'] == n and c['bad_messages'] == 3
    assert (res.driver[n // 2:] == 1).all() and np.isfinite(res.u).all()


def test_every_parameter_has_a_descriptor(ros_context):
    from anc_suite.nodes.dither import DitherGenerator
    from anc_suite.nodes.fxlms_controller import FxlmsController
    from anc_suite.nodes.identifier import SystemIdentifier
    from anc_suite.nodes.pdc_controller import PdcController
    from anc_suite.nodes.plant import PlantSimulator
    from anc_suite.nodes.str_controller import StrController

    for cls in (PlantSimulator, SystemIdentifier, StrController, PdcController, FxlmsController,
                DitherGenerator):
        node = cls(context=ros_context)
        try:
            for name in node._specs:
                if not node.has_parameter(name):
                    continue
                d = node.describe_parameter(name)
                assert d.description, (cls.__name__, name)
            if cls is PlantSimulator:
                assert node.describe_parameter('plant').read_only
                assert 'str/u | pdc/u' in node.describe_parameter('actuation_topic').description
                assert node.describe_parameter('actuation_timeout_s').floating_point_range
            if cls is PdcController:
                assert 'A | B | C' in node.describe_parameter('scheme').description
                assert node.describe_parameter('fir_length').integer_range[0].from_value == 1
        finally:
            node.destroy_node()


def test_consumer_ordering_gaps_duplicates_and_losses(ros_context):
    """Feed a (non-driving) STR raw frames directly: in-order processing, duplicates dropped,
    lost samples skipped as gaps, and no stall when an applied-u message and a y are lost."""
    from rclpy.serialization import serialize_message

    import anc_msgs_py
    from anc_suite.nodes.str_controller import StrController

    node = StrController(context=ros_context)
    try:
        def y(k):
            node._on_y(serialize_message(anc_msgs_py.encode(k, [0.1 * (k + 1)])))

        def u(k):
            node._on_ua(serialize_message(anc_msgs_py.encode(k, [0.0])))

        y(0)
        assert node.processed == 1 and node.k_next == 1
        y(1)                                   # waits for u_applied(0)
        assert node.processed == 1
        u(0)
        assert node.processed == 2
        y(1)                                   # a re-sent y: dropped
        assert node.input_counters()['duplicates'] == 1 and node.processed == 2
        # u_applied(1) and y(2) lost; y(3), y(4) arrive: sample 2 is a gap, 3 and 4 processed
        u(2)
        y(3)
        u(3)
        y(4)
        c = node.input_counters()
        assert node.processed == 4 and node.k_next == 5, c
        assert c['gaps'] == 1
        # y(5) arrives but u_applied(4) is lost; y(6) arrives: 5 goes on without it
        y(5)
        assert node.processed == 4
        y(6)
        assert node.processed == 5 and node.input_counters()['u_prev_missing'] >= 1
        u(5)
        assert node.processed == 6
    finally:
        node.destroy_node()


@pytest.mark.parametrize('fallback', ['hold', 'internal'])
def test_split_form_survives_the_identifier(ros_context, fallback):
    """The identifier disappears mid-run: after input_timeout_s the split-form STR holds the
    last model (or falls back to its own estimator) and keeps the plant attenuated."""
    n, k_kill = 1500, 500
    over = {'str': {'input_timeout_s': 0.05, 'model_fallback': fallback}}
    stopped = []
    with NodeGraph('isolator', controller='str', samples=n, split=True, overrides=over,
                   context=ros_context, namespace=unique_namespace()) as graph:
        def kill(k):
            # out of the executor here: no callback of it runs after this sample; destroyed
            # after the run, since a callback the executor already took from this wait (its
            # watchdog timer) would otherwise find its publisher destroyed under it
            if k == k_kill and 'identifier' in graph.nodes:
                node = graph.nodes.pop('identifier')
                graph.executor.remove_node(node)
                stopped.append(node)

        graph.plant.on_boundary(kill)
        try:
            res = graph.run()
        finally:
            for node in stopped:
                node.destroy_node()
    c = res.counters['str']
    assert c['model_timeouts'] == 1
    assert res.counters['plant']['timeouts'] == 0
    assert (res.driver == 1).all()
    ref = _sim('str', n)
    assert _maxdiff(res.u[:k_kill], ref.u[:k_kill]) == 0.0      # split form == direct form
    assert res.attenuation_db() > 25.0


def test_tuning_change_online_to_offline_while_running(ros_context):
    n, k = 800, 400
    with NodeGraph('isolator', controller='pdc', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        change = {'tuning': 'offline', 'fir_length': 120}
        graph.set_parameters('pdc', change, at_sample=k)
        res = graph.run()
        core = graph['pdc'].core
        assert core.tuning == 'offline' and core.fir_length == 120
    assert res.changes['pdc'] == [(k, change)]
    ref = _sim('pdc', n)
    assert _maxdiff(res.u[:k], ref.u[:k]) == 0.0
    assert np.isfinite(res.u).all()


def test_startup_values_are_checked(ros_context):
    from rclpy.parameter import Parameter

    from anc_suite.nodes.plant import PlantSimulator
    from anc_suite.nodes.str_controller import StrController

    with pytest.raises(ValueError, match='mode must be one of lockstep'):
        PlantSimulator(context=ros_context, parameter_overrides=[Parameter('mode', value='x')])
    with pytest.raises(ValueError, match='model_source'):
        StrController(context=ros_context, parameter_overrides=[Parameter('model_source', value='x')])
    with pytest.raises(ValueError, match='n'):
        StrController(context=ros_context, parameter_overrides=[Parameter('n', value=10**5)])


def test_a_publish_the_middleware_refuses_is_counted_not_raised(ros_context):
    """Fast DDS refuses a sample it cannot take within its blocking time (seen under a busy loop
    on each core); rclpy raises RCLError. The node counts and logs it and goes on."""
    from rclpy.node import Node
    from rclpy.subscription import RCLError

    from anc_suite.ros.publish import ScalarPublisher

    node = Node('refusal_probe', context=ros_context, namespace=unique_namespace())
    try:
        pub = ScalarPublisher(node, 'plant/y')

        class Refusing:
            def publish(self, data):
                raise RCLError('Failed to publish: cannot publish data')

        real, pub.pub = pub.pub, Refusing()
        pub.publish(3, 1.0)
        pub.publish_frame(4, np.array([1.0, 2.0]))
        assert pub.failures.count == 2
        pub.pub = real
        pub.publish(5, 1.0)                  # the real publisher works as before
        assert pub.failures.count == 2
    finally:
        node.destroy_node()
