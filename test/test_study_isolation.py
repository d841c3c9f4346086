"""The study's graph runs are its own: a user's plant in the default namespace on the same DDS
domain publishes ``plant/y`` and ``plant/u`` too, and two studies at once did read each other's
topics (lockstep timeouts, foreign samples in the bag). Each graph run of the study has a
namespace of its own (:func:`anc_suite.study.graph_runs.graph_namespace`)."""
from __future__ import annotations

import numpy as np
import pytest

from anc_suite.testing import console_fixture  # noqa: F401  (the console fixture)

pytestmark = pytest.mark.ros


def test_a_study_graph_run_beside_a_users_plant_records_only_its_own_samples(console, tmp_path):
    from anc_compose.simulate import simulate
    from anc_suite.bag.reader import read_bag
    from anc_suite.study import graph_runs, runs

    # a user's plant in the default namespace (no -r __ns): open loop, running until stopped
    foreign = console.start('plant_simulator', '--ros-args', '-p', 'plant:=isolator',
                            '-p', 'actuation_topic:=none', '-p', 'max_samples:=0',
                            '-p', 'start_delay_s:=0.0')
    try:
        n = 800
        over = runs._overrides('isolator', {}, 0)
        over.setdefault('plant', {})['actuation_topic'] = 'str/u'
        counters, _ = graph_runs._graph_run('isolator', 'str', n, over, tmp_path / 'bag',
                                            'iso-str', lambda k: None)
        assert foreign.poll() is None, foreign.output()[-2000:]       # it ran beside
    finally:
        foreign.interrupt(10.0)
    assert counters['plant']['timeouts'] == 0 and counters['plant']['samples'] == n
    data = read_bag(tmp_path / 'bag', topics=('plant/y', 'plant/u'))
    assert all('/anc_study_' in name for name in data.series), list(data.series)
    ys = next(s for name, s in data.series.items() if name.endswith('/plant/y'))
    assert ys.conflicts == 0 and ys.gaps == 0      # re-sends (the same value) may be there
    ref = simulate(runs._config('isolator', 'str', n, over), with_reference=False)
    np.testing.assert_array_equal(ys.dense(0, n), ref.y)
