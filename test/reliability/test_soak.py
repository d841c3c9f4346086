"""Guarantee 7: soak — isolator samples through the node graph in one process (plant + STR +
recorder, lockstep, one EventsExecutor): no NaN, RSS growth ≤ 50 MB, no unbounded queue, the bag
complete (every index exactly once on every recorded topic).

The default run does ``SOAK_QUICK`` samples; ``--run-slow`` adds the 1,000,000-sample soak.
The measured rate and RSS growth are printed (``-s``) and written to ``$ANC_RELIABILITY_JSON``
when that variable names a file (the figures of docs/reliability.md).
"""
from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from anc_suite import bag as bagio
from anc_suite.nodes.recorder import READER_DEPTH

from .conftest import rss_mb
from .graphs import isolator_graph

SOAK_QUICK = int(os.environ.get("ANC_SOAK_QUICK", 40_000))
SOAK_LONG = 1_000_000
TOPICS = ['plant/y', 'plant/u', 'str/u']
RSS_LIMIT_MB = 50.0
#: node input buffers hold a sample or two in lockstep
NODE_QUEUE_LIMIT = 100


def _queues(g) -> dict:
    """Everything that could queue up: the recorder's backlog (samples published but not yet
    written: it waits in its reader history, READER_DEPTH deep), the controller's and the
    plant's input buffers."""
    plant, ctrl, rec = g['plant'], g['ctrl'], g['recorder']
    got = rec.received()
    return {'recorder_backlog': plant.k - min((got.get('/' + t, 0) for t in TOPICS), default=0),
            'str_y': len(ctrl._ybuf), 'str_u': len(ctrl._uabuf),
            'plant_u': max(len(b) for b in plant._ubuf.values())}


def _report(name: str, result: dict) -> None:
    print(f'\nsoak {name}: ' + json.dumps(result))
    path = os.environ.get('ANC_RELIABILITY_JSON')
    if path:
        data = {}
        if os.path.exists(path):
            with open(path) as fh:
                data = json.load(fh)
        data[name] = result
        with open(path, 'w') as fh:
            json.dump(data, fh, indent=1)


def soak(ros, tmp_path, samples: int, name: str) -> dict:
    bag = tmp_path / 'soak'
    g = isolator_graph(ros, 'str', samples, plant_over={'actuation_timeout_s': 5.0},
                       recorder={'output': str(bag), 'topics': TOPICS, 'split_every_s': 1.0})
    plant, rec = g['plant'], g['recorder']
    # history arrays (allocated and filled now) are part of the baseline, not of the growth
    rss_start = rss_mb()
    warm = max(samples // 20, 2000)
    rss_warm = None
    qmax = {}
    spin = ros.executor.spin_once
    t0 = time.monotonic()
    deadline = t0 + max(120.0, samples / 500.0)
    i = 0
    while not plant.finished and time.monotonic() < deadline:
        spin(timeout_sec=0.1)
        i += 1
        if i % 2000 == 0:
            for key, v in _queues(g).items():
                qmax[key] = max(qmax.get(key, 0), v)
            if rss_warm is None and plant.k >= warm:
                rss_warm = rss_mb()
    elapsed = time.monotonic() - t0
    assert plant.finished, f'soak stopped at k={plant.k} of {samples} after {elapsed:.0f} s'
    # the last messages reach the recorder (bounded)
    assert ros.spin_until(lambda: len(rec.received()) == len(TOPICS)
                          and all(v >= samples for v in rec.received().values()), 30.0), rec.stats()
    rss_end = rss_mb()
    rec.close()
    h = plant.history
    result = {'samples': samples, 'seconds': round(elapsed, 2),
              'samples_per_s': round(samples / elapsed, 1), 'rss_start_mb': round(rss_start, 1),
              'rss_after_warmup_mb': round(rss_warm or rss_start, 1), 'rss_end_mb': round(rss_end, 1),
              'rss_growth_mb': round(rss_end - (rss_warm or rss_start), 1), 'max_queues': qmax,
              'timeouts': plant.counters()['timeouts'], 'segments': rec.stats()['segments']}
    # the bag, read back (the figures are reported before anything is asserted)
    t1 = time.monotonic()
    data = bagio.read_bag(bag, topics=TOPICS)
    result['bag_read_s'] = round(time.monotonic() - t1, 2)
    resends = plant.counters()['resends']
    result['resends'] = resends
    result['bag_duplicates'] = {t: data.series['/' + t].duplicates for t in TOPICS}
    dup_k = _duplicated_indices(data.series['/plant/y'], bag)
    result['plant_y_duplicated_indices'] = dup_k[:20]
    _report(name, result)
    # no NaN, no timeout, every sample processed once
    assert np.isfinite(h['y']).all() and np.isfinite(h['u']).all()
    c = g['ctrl'].counters()
    assert c['processed'] == samples and c['gaps'] == 0, c
    assert result['timeouts'] == 0
    # bounded memory and queues
    assert result['rss_growth_mb'] <= RSS_LIMIT_MB, result
    # the recorder's backlog stays within its reader history (beyond it, samples would be lost)
    assert qmax.get('recorder_backlog', 0) < READER_DEPTH, qmax
    assert all(v <= NODE_QUEUE_LIMIT for k, v in qmax.items() if k != 'recorder_backlog'), qmax
    # the bag: every index 0…N−1 on every topic, values equal to what the plant saw. A y(k) whose
    # u(k) takes > resend_period_s is re-sent by the plant (and the STR answers the copy): those
    # extra messages are the only duplicates allowed, each accounted for by a counted resend
    for topic in TOPICS:
        s = data.series['/' + topic]
        assert s.samples == samples and s.gaps == 0, (topic, s.gaps)
        np.testing.assert_array_equal(s.indices, np.arange(samples))
        assert s.duplicates <= resends, (topic, s.duplicates, resends, result)
    assert data.series['/plant/y'].duplicates == resends, result
    np.testing.assert_array_equal(data.series['/plant/y'].values, h['y'])
    np.testing.assert_array_equal(data.series['/plant/u'].values, h['u'])
    return result


def _duplicated_indices(series, bag) -> list:
    """Indices carried by more than one /plant/y message (re-read only when there are any)."""
    if not series.duplicates:
        return []
    from collections import Counter

    from rosbags.highlevel import AnyReader

    import anc_msgs_py

    counts = Counter()
    with AnyReader([bag], default_typestore=bagio._typestore()) as r:
        conns = [c for c in r.connections if c.topic == '/plant/y']
        for c, _t, raw in r.messages(connections=conns):
            counts[anc_msgs_py.decode(r.deserialize(raw, c.msgtype))[0]] += 1
    return sorted([k, n] for k, n in counts.items() if n > 1)


@pytest.mark.slow   # 20 s of make test's budget: make test-slow runs it
def test_soak_quick(ros, tmp_path):
    soak(ros, tmp_path, SOAK_QUICK, 'soak_quick')


@pytest.mark.slow
def test_soak_one_million_samples(ros, tmp_path):
    soak(ros, tmp_path, SOAK_LONG, 'soak_long')
