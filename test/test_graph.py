"""The public in-process graph API: plant + identifier + STR + recorder on one EventsExecutor,
the bag it writes, parameter changes through the API, errors a user can make."""
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_suite.ros.graph import NodeGraph, to_parameters
from anc_suite.testing import (
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros


def _read_bag(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    import anc_msgs_py

    seen: dict[str, Counter] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_KILTED)) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            c = seen.setdefault(conn.topic.rsplit('/', 2)[-2] + '/' + conn.topic.rsplit('/', 1)[-1],
                                Counter())
            if conn.topic.endswith('identifier/model'):
                c[anc_msgs_py.decode_model(msg).k] += 1
            else:
                k0, values = anc_msgs_py.decode(msg)
                for i in range(values.size):
                    c[k0 + i] += 1
    return seen


def test_plant_identifier_str_recorder_one_executor(ros_context, tmp_path):
    n = 2000
    bag = tmp_path / 'iso-str'
    with NodeGraph('isolator', controller='str', samples=n, identifier=True, record=bag,
                   context=ros_context, namespace=unique_namespace()) as graph:
        assert set(graph.nodes) == {'plant', 'identifier', 'str', 'recorder'}
        res = graph.run()
        print(f'plant + identifier + STR + recorder: {res.samples_per_s:.0f} samples/s')
    # the bag is closed by the graph: every sample index exactly once per stream
    seen = _read_bag(bag)
    for topic in ('plant/y', 'plant/d', 'plant/u', 'str/u', 'identifier/model'):
        counts = seen[topic]
        assert sorted(counts) == list(range(n)), topic
        assert set(counts.values()) == {1}, topic
    assert res.counters['identifier']['processed'] == n
    ref = simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n})
    assert res.attenuation_db() == pytest.approx(ref.metrics['attenuation_db'], abs=1e-9)
    assert res.attenuation_db() > 30.0


def test_result_arrays_and_counters(ros_context):
    n = 300
    with NodeGraph('isolator', controller='str', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        res = graph.run()
        model = graph.plant.plant
    assert res.samples == n and res.y.shape == res.u.shape == res.d.shape == (n,)
    assert res.dt == pytest.approx(0.05)
    assert res.t[-1] == pytest.approx((n - 1) * 0.05)
    assert res.counters['plant']['samples'] == n
    assert res.counters['str']['processed'] == n
    assert res.samples_per_s > 100.0
    assert np.array_equal(res.u, res.u_cmd)      # no saturation at the plant in this run
    assert np.isfinite(res.y).all()
    # the plant reports the true u→y response at its tone (what a controller's model is judged by)
    truth = complex(model.frequency_response(model.params['disturbance_frequency_hz'])[0])
    assert res.counters['plant']['gain_at_tone'] == pytest.approx(abs(truth), rel=1e-12)
    assert res.counters['plant']['phase_deg_at_tone'] == pytest.approx(
        np.degrees(np.angle(truth)), abs=1e-9)


def test_live_swap_to_open_loop_and_back(ros_context):
    """actuation_topic 'none' mid-run: u = 0 (no driver) for exactly those samples, the STR keeps
    following; back to str/u it drives again. The 1 kHz open-loop timer only runs in between."""
    n, k_off, k_on = 1500, 500, 1000
    with NodeGraph('isolator', controller='str', samples=n, context=ros_context,
                   namespace=unique_namespace()) as graph:
        plant = graph.plant
        graph.set_parameters('plant', {'actuation_topic': 'none'}, at_sample=k_off)
        graph.set_parameters('plant', {'actuation_topic': 'str/u'}, at_sample=k_on)
        timer_running = {}

        def probe(k):
            if k in (1, k_off - 1, k_off + 1, k_on - 1, k_on + 1, n - 1):
                timer_running[k] = not plant._open_timer.is_canceled()
        plant.on_boundary(probe)
        res = graph.run()
    assert res.counters['plant']['samples'] == n and res.counters['plant']['timeouts'] == 0
    assert (res.driver[:k_off] == 1).all() and (res.driver[k_on:] == 1).all()
    assert (res.driver[k_off:k_on] == 0).all() and (res.u[k_off:k_on] == 0.0).all()
    assert np.abs(res.u[k_on:]).max() > 0.0 and np.isfinite(res.y).all()
    assert res.counters['str']['processed'] == n     # it followed the open-loop samples too
    assert timer_running == {1: False, k_off - 1: False, k_off + 1: True, k_on - 1: True,
                             k_on + 1: False, n - 1: False}


def test_set_parameters_errors_are_reported(ros_context):
    with NodeGraph('isolator', controller='pdc', samples=50, context=ros_context,
                   namespace=unique_namespace()) as graph:
        with pytest.raises(ValueError, match='scheme'):
            graph.set_parameters('pdc', {'scheme': 'D'}, at_sample=10)
        with pytest.raises(ValueError, match='read-only'):
            graph.set_parameters('plant', {'plant': 'duct'}, at_sample=10)
        with pytest.raises(ValueError, match='expects'):
            graph.set_parameters('pdc', {'eta': 'fast'}, at_sample=10)
        with pytest.raises(ValueError, match='eta'):
            graph.set_parameters('pdc', {'eta': -1.0})
        graph.set_parameters('pdc', {'eta': 2})         # an int for a double is fine
        res = graph.run()
        assert graph['pdc'].get_parameter('eta').value == 2.0
    assert res.changes['pdc'][0][1] == {'eta': 2.0}


def test_graph_arguments_are_checked(ros_context):
    with pytest.raises(ValueError, match='controller'):
        NodeGraph('isolator', controller='lqr', context=ros_context)
    with pytest.raises(ValueError, match='samples'):
        NodeGraph('isolator', samples=0, context=ros_context)
    with pytest.raises(ValueError, match='unknown node section'):
        NodeGraph('isolator', overrides={'plnt': {}}, context=ros_context)
    with pytest.raises(FileNotFoundError):
        NodeGraph('no-such-experiment', context=ros_context)
    with pytest.raises(ValueError, match='disturbance_amplitude'):
        NodeGraph('isolator', overrides={'plant': {'disturbance_amplitude': -1.0}},
                  context=ros_context)


def test_to_parameters_types():
    ps = {p.name: p for p in to_parameters({'a': 1, 'b': 0.5, 'c': 'x', 'd': [1, 2.5], 'e': True})}
    assert ps['a'].value == 1 and ps['b'].value == 0.5 and ps['c'].value == 'x'
    assert list(ps['d'].value) == [1.0, 2.5] and ps['e'].value is True
    with pytest.raises(ValueError):
        to_parameters({'x': {'nested': 1}})
