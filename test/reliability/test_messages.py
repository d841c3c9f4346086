"""Guarantees 2 and 3: malformed messages, and sample order.

2. Wrong layout, wrong length, out-of-range index labels, and model messages whose n, m do not
   match (their data, or the controller's orders) are rejected and counted by every node that
   consumes them, and the node keeps running (it then runs a real lockstep graph to the end).
3. Duplicate, out-of-order and missing indices: the controller processes each index once, in
   order, drops duplicates and counts gaps; a recorded bag with such a stream shows the gaps and
   duplicates in ``anc bag info`` and ``anc bag analyze``.
"""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import anc_msgs_py
from anc_suite.testing import unique_namespace

from .conftest import BIN
from .graphs import Collector, section


def _msg(labels_sizes, data, offset=0):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    m = Float64MultiArray()
    m.layout.data_offset = offset
    m.layout.dim = [MultiArrayDimension(label=lab, size=size, stride=size) for lab, size in labels_sizes]
    m.data = [float(x) for x in data]
    return m


#: malformed one-sample frames (what a broken driver or a hand-written publisher may send)
MALFORMED = {
    'no_dims': _msg([], [1.0]),
    'bad_label': _msg([('k=3', 1)], [1.0]),
    'negative_index': _msg([('k0=-1', 1)], [1.0]),
    'index_overflow': _msg([('k0=99999999999999999999999', 1)], [1.0]),
    'leading_zero': _msg([('k0=007', 1)], [1.0]),
    'two_dims': _msg([('k0=3', 1), ('x', 1)], [1.0]),
    'size_mismatch': _msg([('k0=3', 2)], [1.0]),
    'data_offset': _msg([('k0=3', 1)], [1.0], offset=1),
    'empty': _msg([('k0=3', 0)], []),
}
#: well-formed frames of the wrong length for a per-sample topic
WRONG_LENGTH = {'two_values': _msg([('k0=3', 2)], [1.0, 2.0])}
#: model messages that must be rejected (layout) or ignored (orders ≠ the controller's)
BAD_MODELS = {
    'nm_vs_data': _msg([('k0=0', 20), ('n', 11), ('m', 11)], np.zeros(20)),
    'no_nm_dims': _msg([('k0=0', 22)], np.zeros(22)),
    'm_zero': _msg([('k0=0', 3), ('n', 3), ('m', 0)], np.zeros(3)),
}


def _feed(ros, topic, msgs, sub_node, timeout_s=10.0):
    from std_msgs.msg import Float64MultiArray

    feeder = ros.raw_node(f'feeder_{topic.replace("/", "_")}')
    qos = anc_msgs_py.model_qos() if topic.endswith('model') else anc_msgs_py.sample_qos()
    pub = feeder.create_publisher(Float64MultiArray, topic, qos)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0, timeout_s), f'no subscriber on {topic}'
    for m in msgs:
        pub.publish(m)
    return pub


def _run_plant(ros, actuation, samples=300, **plant_over):
    from anc_suite.nodes.plant import PlantSimulator

    plant = ros.node(PlantSimulator, params=section('plant', actuation_topic=actuation,
                                                    max_samples=samples, start_delay_s=10.0,
                                                    **plant_over))
    assert ros.spin_until(lambda: plant.finished, 60.0), f'plant stopped at k={plant.k}'
    return plant


def test_str_rejects_and_counts_malformed_samples_and_models_then_runs(ros):
    from anc_suite.nodes.str_controller import StrController

    node = ros.node(StrController, params=section('str', model_source='topic', input_timeout_s=0.05))
    bad = list(MALFORMED.values()) + list(WRONG_LENGTH.values())
    _feed(ros, 'plant/y', bad, node)
    _feed(ros, 'plant/u', bad, node)
    _feed(ros, 'identifier/model', list(BAD_MODELS.values()), node)
    want = 2 * len(bad)
    assert ros.spin_until(lambda: node.counters()['bad_messages'] >= want
                          and node.counters()['bad_models'] >= len(BAD_MODELS), 10.0), node.counters()
    c = node.counters()
    assert c['bad_messages'] == want and c['bad_models'] == len(BAD_MODELS)
    assert c['processed'] == 0 and c['models'] == 0
    # a consistent model of the wrong orders (n = m = 3 for an n = m = 11 STR) is ignored, counted
    _feed(ros, 'identifier/model', [anc_msgs_py.encode_model(0, 3, 3, np.ones(6))], node)
    assert ros.spin_until(lambda: node.counters()['models'] >= 1, 10.0)
    # the node keeps running: a real plant drives it (own estimator after the model timeout)
    plant = _run_plant(ros, 'str/u', 300)
    c = node.counters()
    assert c['processed'] == 300 and c['model_mismatch'] == 1, c
    assert plant.counters()['timeouts'] == 0
    assert np.isfinite(plant.history['u'] if plant.history else [0.0]).all()


def test_plant_pdc_identifier_dither_reject_and_count_malformed_then_run(ros):
    from anc_suite.nodes.dither import DitherGenerator
    from anc_suite.nodes.identifier import SystemIdentifier
    from anc_suite.nodes.pdc_controller import PdcController

    ident = ros.node(SystemIdentifier, params=section('identifier', scheme='B'))
    pdc = ros.node(PdcController, params=section('pdc', model_source='topic', input_timeout_s=0.05))
    dith = ros.node(DitherGenerator, params=section('dither'))
    bad = list(MALFORMED.values()) + list(WRONG_LENGTH.values())
    # a dither frame may hold any number of values (an empty frame is well-formed)
    bad_frames = [m for name, m in MALFORMED.items() if name != 'empty']
    _feed(ros, 'plant/y', bad, ident)
    _feed(ros, 'dither/delta', bad_frames, pdc)
    _feed(ros, 'identifier/model', list(BAD_MODELS.values()), pdc)

    def counts():
        return (ident.counters()['bad_messages'], pdc.counters()['bad_messages'],
                dith.counters()['bad_messages'])
    # identifier: plant/y + dither/delta; pdc: plant/y + dither/delta; dither: plant/y
    want = (len(bad) + len(bad_frames), len(bad) + len(bad_frames), len(bad))
    assert ros.spin_until(lambda: counts() == want
                          and pdc.counters()['bad_models'] == len(BAD_MODELS), 10.0), (counts(), want)
    # the plant rejects malformed actuation on both actuation topics
    from anc_suite.nodes.plant import PlantSimulator

    plant = ros.node(PlantSimulator, params=section('plant', actuation_topic='pdc/u', max_samples=300,
                                                    start_delay_s=10.0))
    plant.keep_history(300)
    _feed(ros, 'str/u', bad, plant)
    assert ros.spin_until(lambda: plant.finished, 60.0), f'plant stopped at k={plant.k}'
    assert ros.spin_until(lambda: plant.counters()['bad_messages'] == len(bad), 5.0), plant.counters()
    assert counts() == want                        # nothing else was counted as malformed
    assert pdc.counters()['processed'] == 300 and ident.counters()['processed'] == 300
    # the real identifier's models (scheme B, n = m = 11) are then taken, the bad ones never were
    assert pdc.counters()['bad_models'] == len(BAD_MODELS) and pdc.counters()['model_mismatch'] == 0
    assert np.isfinite(plant.history['u']).all() and plant.counters()['timeouts'] == 0


# --------------------------------------------------------------------------------------------
# sample order
def test_str_orders_samples_drops_duplicates_counts_gaps(ros):
    from std_msgs.msg import Float64MultiArray

    from anc_suite.nodes.str_controller import StrController

    node = ros.node(StrController, params=section('str'))
    feeder = ros.raw_node('order_feeder')
    py = feeder.create_publisher(Float64MultiArray, 'plant/y', anc_msgs_py.sample_qos())
    pu = feeder.create_publisher(Float64MultiArray, 'plant/u', anc_msgs_py.sample_qos())
    out = Collector(feeder, 'str/u')
    assert ros.spin_until(lambda: py.get_subscription_count() and pu.get_subscription_count()
                          and node.count_publishers('/plant/y'), 10.0)
    assert ros.spin_until(lambda: node.count_subscribers('/str/u') > 0, 10.0)

    def y(k):
        py.publish(anc_msgs_py.encode(k, [np.sin(0.3 * k)]))

    def u(k):
        pu.publish(anc_msgs_py.encode(k, [0.01 * k]))

    def wait(n):
        assert ros.spin_until(lambda: node.counters()['processed'] >= n, 5.0), node.counters()
    y(0)
    wait(1)
    u(0)
    y(1)
    wait(2)
    y(1)                             # duplicates of processed samples (a y(0) now would be a
    y(1)                             # new plant run: see test_a_new_plant_run_is_started_over)
    assert ros.spin_until(lambda: node.counters()['duplicates'] >= 2, 5.0), node.counters()
    # out of order: y(3) overtakes y(2). Topics are reliable and ordered per publisher, so the
    # node takes y(3) as proof that y(2) was lost (a gap), processes 3 once u(2) is in, and
    # drops the late y(2) (counted)
    u(1)
    y(3)
    y(2)
    u(2)
    wait(3)
    y(3)                             # duplicate of a processed one
    u(3)
    u(4)
    y(5)                             # y(4) lost: a gap
    wait(4)
    y(5)                             # duplicates
    y(5)
    assert ros.spin_until(lambda: node.counters()['duplicates'] + node.counters()['late'] >= 6, 5.0)
    ros.spin_for(0.2)                # nothing more may arrive (a 7th duplicate would be a bug)
    c = node.counters()
    assert c['processed'] == 4 and c['k_next'] == 6, c
    assert c['gaps'] == 2, c
    # 5 duplicates + the late y(2) (today counted under 'duplicates': it arrived after k_next)
    assert c['duplicates'] + c['late'] == 6, c
    assert ros.spin_until(lambda: {k for k, _ in out.items} >= {0, 1, 3, 5}, 5.0)
    first = []
    for k, _ in out.items:
        if k not in first:
            first.append(k)
    assert first == [0, 1, 3, 5], first             # in order, each index computed once
    assert not {2, 4} & {k for k, _ in out.items}


@pytest.fixture
def disordered_bag(ros, tmp_path):
    """A bag recorded by the real recorder from a stream with gaps, duplicates and reordering,
    in a namespace of its own (a durable plant/y writer that another test of the worker left
    alive would otherwise hand the recorder its history). Returns the bag and the namespace."""
    from std_msgs.msg import Float64MultiArray

    from anc_suite.nodes.recorder import BagRecorder

    ns = unique_namespace()
    bag = tmp_path / 'disordered'
    rec = ros.node(BagRecorder, params={'output': str(bag), 'topics': ['plant/y', 'plant/d'],
                                        'sample_period_s': 0.05, 'plant': 'isolator'},
                   namespace=ns)
    feeder = ros.raw_node('bag_feeder', namespace=ns)
    py = feeder.create_publisher(Float64MultiArray, 'plant/y', anc_msgs_py.sample_qos())
    pd = feeder.create_publisher(Float64MultiArray, 'plant/d', anc_msgs_py.sample_qos())
    assert ros.spin_until(lambda: py.get_subscription_count() and pd.get_subscription_count(), 10.0)
    n = 600
    order = [k for k in range(n) if k not in (100, 101, 102, 400)]      # 2 gap runs, 4 missing
    i = order.index(200)
    order[i], order[i + 1] = order[i + 1], order[i]                       # 201 before 200
    order += [150, 150, 300]                                              # 3 duplicates, late
    for k in range(n):
        pd.publish(anc_msgs_py.encode(k, [np.sin(2 * np.pi * k / 30)]))
    for k in order:
        py.publish(anc_msgs_py.encode(k, [0.1 * np.sin(2 * np.pi * k / 30)]))
    assert ros.spin_until(lambda: sum(rec.stats()['recorded'].values()) >= n + len(order), 10.0), \
        rec.stats()
    rec.close()
    return bag, ns


def _anc(*args, tmp_path):
    out = tmp_path / 'out.json'
    r = subprocess.run([str(BIN / 'anc'), 'bag', *args, '--json', str(out)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(out.read_text()), r.stdout


def test_bag_info_and_analyze_show_gaps_and_duplicates(disordered_bag, tmp_path):
    bag, ns = disordered_bag
    info, text = _anc('info', str(bag), tmp_path=tmp_path)
    row = next(t for t in info['topics'] if t['topic'] == f'{ns}/plant/y')
    assert row['gaps'] == 4 and row['gap_runs'] == 2 and row['duplicates'] == 3, row
    assert row['conflicting_duplicates'] == 0             # re-published: the same values
    assert row['samples'] == 596 and row['index_first'] == 0 and row['index_last'] == 599
    assert [list(g) for g in row['first_gaps']] == [[100, 102], [400, 400]]
    assert '100-102' in text                              # shown to the user, not only in JSON
    d = next(t for t in info['topics'] if t['topic'] == f'{ns}/plant/d')
    assert d['gaps'] == 0 and d['duplicates'] == 0
    res, text = _anc('analyze', str(bag), '--period-samples', '30', tmp_path=tmp_path)
    assert res['gaps'] == 4 and res['duplicates'] == 3, res
    assert res['aligned_samples'] == 596
    assert abs(res['attenuation_db'] - 20.0) < 0.5           # y = 0.1·d: exactly 20 dB
    assert 'gaps 4' in text and 'duplicates 3' in text and 'another value' not in text


def test_a_new_plant_run_is_started_over(ros):
    """y(0) after later samples (a real plant never re-sends y(0) once y(1) is out): a new plant
    run. With on_new_run reset the controller starts from its start state: the new run's u(k)
    are the first run's; with follow it keeps its learned state (other u)."""
    from std_msgs.msg import Float64MultiArray

    from anc_suite.nodes.str_controller import StrController

    feeder = ros.raw_node('run_feeder')
    py = feeder.create_publisher(Float64MultiArray, 'plant/y', anc_msgs_py.sample_qos())
    pu = feeder.create_publisher(Float64MultiArray, 'plant/u', anc_msgs_py.sample_qos())
    runs = {}
    for policy in ('reset', 'follow'):
        node = ros.node(StrController, f'str_{policy}',
                        params={**section('str'), 'on_new_run': policy})
        assert ros.spin_until(lambda: py.get_subscription_count() >= len(runs) + 1
                              and pu.get_subscription_count() >= len(runs) + 1, 10.0)
        got = []
        for run in range(2):
            for k in range(40):
                py.publish(anc_msgs_py.encode(k, [np.sin(0.3 * k) + 0.1 * run]))
                assert ros.spin_until(lambda n=node, j=k: n._last[0] == j, 5.0), (policy, run, k)
                got.append(node._last[1])
                pu.publish(anc_msgs_py.encode(k, [node._last[1]]))
        runs[policy] = got
        assert node.runs == 2 and node.counters()['gaps'] == 0
        ros.executor.remove_node(node)          # the next policy's node alone from here on
    reset, follow = np.array(runs['reset']), np.array(runs['follow'])
    assert np.array_equal(reset[:40], follow[:40])          # the first runs are the same
    # reset: run 2 differs from run 1 only by its (offset) data from the same start state
    # follow: the learned estimator goes on, so run 2 is not what reset gives
    assert not np.array_equal(reset[40:], follow[40:])
