"""A recorder started before the plant has every sample from k = 0, every time: each node in its
own process, in the walk-through's order (controller, recorder, plant), under the session's
discovery range (the default one where the machine allows). The sample streams are
transient-local, so a recorder matched a moment after the start still gets the writers' history;
but a 2,000-sample run can end before discovery has matched the recorder at all (1 bag of 10 had
str/u only, without wait_for_subscribers), so the plant is told to wait for its two subscribers
(``wait_for_subscribers:=2``, as docs/bags.md says). One run in the quick suite, ten in the slow
one."""
from __future__ import annotations

import pytest

from anc_suite import bag as bagio
from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros

N = 2000


def _one_run(ros_context, console, out) -> dict:
    ros = console.ros_args(params_file=console.params_file('isolator'))
    col = SampleCollector(ros_context, [], namespace=console.namespace)
    try:
        ctrl = console.start('str_controller', *ros)
        rec = console.start('bag_recorder', *ros, '-p', f'output:={out}')
        names = ('str', 'recorder')
        assert col.spin_until(lambda: all(n in col.node.get_node_names() for n in names), 30.0), \
            (ctrl.output()[-1500:], rec.output()[-1500:])
        plant = console.start('plant_simulator', *ros, '-p', f'max_samples:={N}',
                              '-p', 'wait_for_subscribers:=2')
        assert plant.wait(90.0) == 0, plant.output()[-2000:]
        assert rec.interrupt(20.0) == 0, rec.output()[-2000:]
        assert ctrl.interrupt(10.0) == 0
    finally:
        col.close()
    series = bagio.read_bag(out).series
    print("KEYS", sorted(series))
    ns = console.namespace
    return {t: (int(series[f'{ns}/{t}'].indices[0]), series[f'{ns}/{t}'].samples, series[f'{ns}/{t}'].gaps)
            for t in ('plant/y', 'plant/u', 'plant/d', 'str/u')}


@pytest.mark.parametrize('runs', [1, pytest.param(10, marks=pytest.mark.slow)])
def test_a_recorder_started_before_the_plant_has_every_sample_from_y0(ros_context, console,
                                                                      tmp_path, runs):
    starts = []
    for i in range(runs):
        got = _one_run(ros_context, console, tmp_path / f'bag{i}')
        starts.append(got)
        for topic, (first, samples, gaps) in got.items():
            assert first == 0 and gaps == 0, (i, topic, got)
            assert samples >= N - 1, (i, topic, got)
    print(f'\nbags beginning at k = 0: {sum(all(f == 0 for f, _, _ in g.values()) for g in starts)}'
          f' of {runs}')
