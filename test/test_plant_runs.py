"""Runs that restart: a second plant process against the controller that served the first. The
controller sees plant/y back at k = 0, logs the new run and (``on_new_run: reset``) starts from
its start state, so the second run completes like the first — sample for sample the same — and
with ``follow`` it keeps what it learned. The recorder writes each run into a bag of its own."""
from __future__ import annotations

import os
import re

import numpy as np
import pytest

from anc_suite import bag as bagio
from anc_suite.testing import (
    SampleCollector,
    console_fixture,  # noqa: F401  (the console fixture)
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
)

pytestmark = pytest.mark.ros

N = 3000


def _plant_run(console, ros, col, tag):
    # the controller and the recorder: a 3,000-sample lockstep run can end before discovery has
    # matched the recorder to a new plant process (docs/bags.md); its history leaves with it
    plant = console.start('plant_simulator', *ros, '-p', f'max_samples:={N}',
                          '-p', 'wait_for_subscribers:=2')
    assert plant.wait(120.0) == 0, (tag, plant.output()[-2000:])
    m = re.search(r'plant: (\d+) samples, (\d+) timeouts', plant.output())
    assert m, plant.output()[-2000:]
    return int(m.group(1)), int(m.group(2))


def test_a_second_plant_run_against_a_running_str_completes_like_the_first(ros_context, console,
                                                                          tmp_path):
    ros = console.ros_args(params_file=console.params_file('isolator'))
    col = SampleCollector(ros_context, [], namespace=console.namespace)
    try:
        ctrl = console.start('str_controller', *ros)
        rec = console.start('bag_recorder', *ros, '-p', f'output:={tmp_path / "runs"}')
        assert col.spin_until(lambda: all(n in col.node.get_node_names()
                                          for n in ('str', 'recorder')), 30.0), ctrl.output()
        runs = []
        for tag in ('first', 'second'):
            runs.append(_plant_run(console, ros, col, tag))
        # lockstep: the controller leaves real-time priority alone (as root too)
        policies = {os.sched_getscheduler(int(t)) for t in os.listdir(f'/proc/{ctrl.pid}/task')}
        assert os.SCHED_FIFO not in policies
        assert rec.interrupt(20.0) == 0, rec.output()[-2000:]
        assert ctrl.interrupt(10.0) == 0
    finally:
        col.close()
    for samples, timeouts in runs:
        assert samples == N and timeouts <= 3, runs
    assert 'new plant run 2 (plant/y back at k=0 after k=2999): reset' in ctrl.output(), \
        ctrl.output()[-2000:]
    assert re.search(r'str: \d+ samples, 0 gaps', ctrl.output()), ctrl.output()[-1000:]
    # reset: the second run is the first again, sample for sample (both from y(0) at rest)
    ns = console.namespace
    first = bagio.read_bag(tmp_path / 'runs').series
    second = bagio.read_bag(tmp_path / 'runs-run2').series
    for topic in ('plant/y', 'plant/u', 'str/u'):
        missing = [i for i, bag in enumerate((first, second), 1) if f'{ns}/{topic}' not in bag]
        assert not missing, (topic, missing, sorted(first), sorted(second), rec.output()[-3000:])
        a, b = first[f'{ns}/{topic}'], second[f'{ns}/{topic}']
        assert a.index_range == (0, N - 1 if topic != 'plant/y' else a.index_range[1]), topic
        assert b.index_range[0] == 0 and a.gaps == 0 and b.gaps == 0, topic
        n = min(a.samples, b.samples)
        assert n >= N - 1
        assert np.array_equal(a.dense(0, n), b.dense(0, n)), topic
