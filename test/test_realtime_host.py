"""The realtime host (anc_suite.ros.host, realtime_host): controllers composed into the plant's
sample clock. Driven in lockstep it gives the samples of simulate; a swap and a retune take
effect at a sample boundary without the clock waiting; topics reach a recorder in another
process with every index once; a SIGKILL of that recorder does not disturb the clock."""
from __future__ import annotations

import copy
import functools
import signal
import threading
import time

import numpy as np
import pytest

from anc_compose.registry import CONTROLLERS, SECTIONS, driver_codes
from anc_compose.simulate import resolve_config, simulate
from anc_control.blas import single_blas_thread
from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    fifo_thread,
    host_lockstep,
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros


def _config(experiment: str, controller: str, samples: int) -> dict:
    """The resolved configuration (a copy: resolving takes ≈ 1 s, so it is done once)."""
    return copy.deepcopy(_resolved(experiment, controller, samples))


@functools.lru_cache(maxsize=None)
def _resolved(experiment: str, controller: str, samples: int) -> dict:
    topic = CONTROLLERS[controller].topic
    return resolve_config({'experiment': experiment, 'controller': controller, 'samples': samples,
                           'plant': {'max_samples': samples, 'actuation_topic': topic}})


def _overrides(cfg: dict) -> dict:
    return {name: dict(v) for name, v in cfg.items() if name in SECTIONS and isinstance(v, dict)}


def _host(ros_context, cfg: dict, **plant):
    from anc_suite.nodes.realtime_host import build_host

    over = _overrides(cfg)
    over['plant'].update(plant)
    return build_host(over, context=ros_context, namespace=unique_namespace())


@pytest.mark.parametrize('experiment, controller', [('duct', 'str'), ('magnetostrictive', 'pdc'),
                                                    ('duct', 'fxlms')])
def test_host_in_lockstep_equals_simulate(ros_context, experiment, controller):
    n = 600
    cfg = _config(experiment, controller, n)
    plant = _host(ros_context, cfg)
    try:
        plant.keep_history(n)
        names = sorted(node.get_name() for node in plant.host_nodes)
        host_lockstep(plant, n)
        h = plant.history
        counters = plant.counters()
        ctrl = next(node for node in plant.host_nodes if node.get_name() == controller)
        processed = ctrl.counters()['processed']
        # a hosted dither's frames go out as one of the host's framed streams (after u(k)),
        # each once
        dither = [node for node in plant.host_nodes if node.get_name() == 'dither']
        frames = [(d.counts['frames'], d.frame_size, next(
            s for s in plant.host.streams.streams if s.topic.endswith('dither/delta'))) for d in dither]
        framed = [(f, size, s.sent + len(s.ready)) for f, size, s in frames]
    finally:
        plant.destroy_node()
    for f, size, queued in framed:
        assert f == -(-n // size) and queued == f
    assert plant.finished and counters['samples'] == n
    with single_blas_thread():
        ref = simulate(cfg, with_reference=False)
    assert np.max(np.abs(h['y'] - ref.y)) == 0.0
    assert np.max(np.abs(h['u'] - ref.u)) == 0.0
    assert processed == n
    entry = CONTROLLERS[controller]
    source = cfg[controller].get('dither_source', entry.full_schema()['dither_source'].default
                                 if entry.dither else None)
    dithered = entry.dither and source == 'topic'
    assert names == sorted([controller] + (['dither'] if dithered else []))
    assert len(framed) == int(dithered)


def test_swap_and_retune_take_effect_at_a_sample_boundary(ros_context):
    from rclpy.parameter import Parameter

    n = 1000
    cfg = _config('magnetostrictive', 'str', n)
    plant = _host(ros_context, cfg, host_controllers=['str', 'pdc'])
    try:
        plant.keep_history(n)
        pdc = next(node for node in plant.host_nodes if node.get_name() == 'pdc')
        host_lockstep(plant, 200)
        # a live swap, as `ros2 param set` does it (queued by the executor's callbacks)
        assert plant.set_parameters([Parameter('actuation_topic', value='pdc/u')])[0].successful
        host_lockstep(plant, 100)
        eta = float(pdc.core.settings['eta']) * 2.0
        assert pdc.set_parameters([Parameter('eta', value=eta)])[0].successful
        assert pdc.core.settings['eta'] != eta     # queued, not applied yet
        host_lockstep(plant, 100)
        refused = pdc.set_parameters([Parameter('eta', value=-1.0)])[0]
        driver = plant.history['driver'].copy()
        changes_plant, changes_pdc = list(plant.changes), list(pdc.changes)
        core_eta = float(pdc.core.settings['eta'])
        str_processed = next(x for x in plant.host_nodes if x.get_name() == 'str').processed
    finally:
        plant.destroy_node()
    codes = driver_codes()
    assert changes_plant == [(200, {'actuation_topic': 'pdc/u'})]
    assert (driver[:200] == codes['str/u']).all() and (driver[200:400] == codes['pdc/u']).all()
    assert changes_pdc == [(300, {'eta': eta})] and core_eta == eta
    assert not refused.successful and 'eta' in refused.reason
    assert str_processed == 400                # the non-driving STR kept running


def test_a_change_being_queued_never_blocks_the_clock(ros_context):
    """While the executor thread holds a node's queue lock, the tick goes on without the change;
    the change lands at the next boundary."""
    from rclpy.parameter import Parameter

    cfg = _config('magnetostrictive', 'str', 1000)
    plant = _host(ros_context, cfg, host_controllers=['str', 'pdc'])
    held, release = threading.Event(), threading.Event()

    def hold():
        with plant._lock:
            held.set()
            release.wait(10.0)

    try:
        plant.keep_history(1000)
        host_lockstep(plant, 50)
        assert plant.set_parameters([Parameter('actuation_topic', value='pdc/u')])[0].successful
        holder = threading.Thread(target=hold)
        holder.start()
        assert held.wait(10.0)
        done = threading.Event()
        ticker = threading.Thread(target=lambda: (host_lockstep(plant, 1), done.set()))
        ticker.start()
        ticked = done.wait(10.0)
        applied_while_held = list(plant.changes)
        release.set()
        holder.join(10.0)
        ticker.join(10.0)
        host_lockstep(plant, 1)
        changes = list(plant.changes)
    finally:
        release.set()
        plant.destroy_node()
    assert ticked, 'the tick waited for the lock'
    assert applied_while_held == []
    assert changes == [(51, {'actuation_topic': 'pdc/u'})]


def test_hosting_refuses_the_split_form_and_unknown_controllers(ros_context):
    cfg = _config('magnetostrictive', 'str', 1000)
    cfg['str']['model_source'] = 'topic'
    with pytest.raises(ValueError, match='split form'):
        _host(ros_context, cfg)
    cfg = _config('magnetostrictive', 'str', 1000)
    with pytest.raises(ValueError, match="host_controllers: unknown controller.*'lqg'"):
        _host(ros_context, cfg, host_controllers=['str', 'lqg'])


def test_frame_streams_publish_every_index_once_one_frame_per_call(ros_context):
    """Two streams pushed sample by sample, frames of 7, at most one frame published per call:
    a subscriber (raw CDR) gets every index once with its value."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from anc_msgs_py import cdr, sample_qos
    from anc_suite.ros.host import FrameStreams
    from anc_suite.ros.publish import ScalarPublisher

    node = Node('frames', context=ros_context, namespace=unique_namespace())
    ex = EventsExecutor(context=ros_context)
    got: dict[str, list] = {'a': [], 'b': []}
    try:
        qos = sample_qos()
        streams = FrameStreams(7)
        a, b = (streams.add(ScalarPublisher(node, f'{t}/s', qos)) for t in 'ab')
        for t in 'ab':
            node.create_subscription(Float64MultiArray, f'{t}/s',
                                     lambda raw, t=t: got[t].append(cdr.decode_frame(raw)), qos,
                                     raw=True)
        ex.add_node(node)
        end = time.monotonic() + 20.0
        while min(s.pub.subscription_count() for s in (a, b)) < 1 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
        published = 0
        for k in range(100):
            a.push(k, float(k))
            b.push(k, -float(k))
            published += streams.publish_one()
        sent = streams.flush()
        end = time.monotonic() + 20.0
        while sum(len(v) for v in got.values()) < sum(sent.values()) and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
    finally:
        ex.shutdown()
        node.destroy_node()
    assert published == 2 * (100 // 7)          # one frame per call at most, none lost
    for t, sign in (('a', 1.0), ('b', -1.0)):
        ks = np.concatenate([k0 + np.arange(v.size) for k0, v in got[t]])
        vals = np.concatenate([v for _, v in got[t]])
        assert list(ks) == list(range(100)) and np.array_equal(vals, sign * ks)
        assert max(v.size for _, v in got[t]) == 7


def _bag_indices(path):
    from anc_suite.bag import reader

    data = reader.read_bag(path)
    return {name.rsplit('/', 2)[-2] + '/' + name.rsplit('/', 1)[-1]: s
            for name, s in data.series.items()}


@pytest.mark.slow
def test_recorder_in_its_own_process_gets_every_index_once(ros_context, console, tmp_path):
    seconds = 3.0
    cfg = _config('magnetostrictive', 'str', int(2000 * seconds))
    bag = tmp_path / 'bag'
    rec = console.start('bag_recorder', *console.ros_args(f'output:={bag}'))
    plant, c = None, {}
    try:
        plant, c = _run_realtime_in(ros_context, cfg, seconds, console.namespace)
    finally:
        if plant is not None:
            plant.destroy_node()
        assert rec.interrupt(30.0) == 0
    series = _bag_indices(bag)
    n = int(2000 * seconds)
    for topic in ('plant/y', 'plant/u', 'plant/d', 'plant/x', 'str/u'):
        s = series[topic]
        assert s.duplicates == 0 and list(s.indices) == list(range(n)), topic
    print(f'host, 2 kHz, {seconds:g} s: late fraction {c["late_fraction"]:.4f}')


def _run_realtime_in(ros_context, cfg, seconds, namespace, during=None):
    """The host in realtime mode in this process, every node under ``namespace`` (a console's),
    the executor on this thread; ``during(plant)`` is called once the clock runs."""
    from rclpy.experimental import EventsExecutor

    from anc_suite.nodes.realtime_host import build_host

    over = _overrides(cfg)
    over['plant'].update(mode='realtime', start_delay_s=30.0)
    plant = build_host(over, context=ros_context, namespace=namespace)
    ex = EventsExecutor(context=ros_context)
    try:
        ex.add_node(plant)
        for node in plant.host_nodes:
            ex.add_node(node)
        end = time.monotonic() + 60.0 + 2 * seconds
        called = False
        # as the console script does: this thread (the executor's) SCHED_FIFO just below the
        # clock, so that a GIL it holds at a tick is handed over at once (restored below)
        with fifo_thread(9), single_blas_thread():
            while not plant.finished and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
                if during is not None and not called and plant._sclock is not None:
                    called = True
                    during(plant)
        plant.flush(5.0)
        return plant, plant.counters()
    finally:
        ex.shutdown()


@pytest.mark.slow
def test_sigkill_of_the_recorder_does_not_disturb_the_clock(ros_context, console, tmp_path):
    """Late ticks in the second after the recorder's SIGKILL ≤ 0.1 % (magnetostrictive STR,
    2 kHz; the recorder in its own process)."""
    rate, seconds = 2000, 5.0
    cfg = _config('magnetostrictive', 'str', int(rate * seconds))
    rec = console.start('bag_recorder', *console.ros_args(f'output:={tmp_path / "bag"}'))
    killed_at = []

    def kill_later(plant):
        def run():
            while plant.k < 2 * rate and not plant.finished:
                time.sleep(0.01)
            killed_at.append(plant.k)
            rec.popen.send_signal(signal.SIGKILL)
        threading.Thread(target=run, daemon=True).start()

    plant = None
    try:
        plant, c = _run_realtime_in(ros_context, cfg, seconds, console.namespace, during=kill_later)
        k = killed_at[0]
        late_after = plant.host.stats.late_between(k, k + rate)
        near = [j for j in plant.host.stats.late_at if k - rate <= j < k + rate]
    finally:
        if plant is not None:
            plant.destroy_node()
    print(f'SIGKILL of the recorder at k={k}: {late_after} late ticks in the next second; '
          f'run: {c["late_ticks"]} late of {c["ticks"]}; late ticks within 1 s: {near}')
    assert c['ticks'] == int(rate * seconds)
    assert late_after <= 0.001 * rate


def test_a_controller_that_fell_behind_skips_the_u_already_late(ros_context):
    """skip_late_u (separate processes, realtime plant): u(k) is not published when y(k+1) has
    arrived already; the others are, and the core still takes every sample."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from anc_msgs_py import cdr, sample_qos
    from anc_suite.nodes.str_controller import StrController
    from anc_suite.ros.graph import to_parameters

    ns = unique_namespace()
    ctrl = StrController(parameter_overrides=to_parameters({'skip_late_u': True}),
                         context=ros_context, namespace=ns)
    peer = Node('peer', context=ros_context, namespace=ns)
    ex = EventsExecutor(context=ros_context)
    got: list[int] = []
    try:
        qos = sample_qos()
        pub_y = peer.create_publisher(Float64MultiArray, 'plant/y', qos)
        pub_u = peer.create_publisher(Float64MultiArray, 'plant/u', qos)
        peer.create_subscription(Float64MultiArray, 'str/u',
                                 lambda raw: got.append(cdr.decode_scalar(raw)[0]), qos, raw=True)
        for node in (ctrl, peer):
            ex.add_node(node)
        enc = cdr.FrameEncoder()

        def spin_until(pred, timeout=20.0):
            end = time.monotonic() + timeout
            while not pred() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.02)
            return pred()

        assert spin_until(lambda: pub_y.get_subscription_count() >= 2
                          and pub_u.get_subscription_count() >= 1
                          and ctrl._pub.pub.get_subscription_count() >= 1)
        pub_y.publish(enc.scalar(0, 0.1))
        assert spin_until(lambda: got == [0])
        # the controller "fell behind": u(0), y(1), u(1), y(2) are all in before it runs again
        for j, (topic, v) in enumerate([(pub_u, 0.0), (pub_y, 0.2), (pub_u, 0.0), (pub_y, 0.3)]):
            topic.publish(enc.scalar((j + 1) // 2, v))
        time.sleep(0.5)
        assert spin_until(lambda: ctrl.processed == 3 and len(got) >= 2)
        counters = ctrl.counters()
    finally:
        ex.shutdown()
        ctrl.destroy_node()
        peer.destroy_node()
    assert got == [0, 2] and counters['skipped_late_u'] == 1 and counters['processed'] == 3


def test_the_executable_refuses_a_bad_configuration_with_the_reason(console):
    """``realtime_host`` (console script, or ``python -m`` before it is installed): a
    configuration error is a message and exit status 1, before any sample."""
    proc = console.start('realtime_host', *console.ros_args('host_controllers:=[str, lqg]',
                                                            params_file=console.params_file('duct')))
    assert proc.wait(60.0) == 1
    out = proc.output()
    assert "realtime_host: host_controllers: unknown controller(s) ['lqg']" in out, out


def test_the_executable_hosting_a_dithered_pdc_records_every_index_once(console, tmp_path):
    """``realtime_host`` (console script) with the PDC and its dither node at 2 kHz, a recorder
    in another process started first: exit 0 once its samples ran, and the bag has every index
    of plant/y, pdc/u and dither/delta once (the dither's frames go out as one of the host's
    framed streams, flushed at the end like the others)."""
    n = 3000
    bag = tmp_path / 'bag'
    rec = console.start('bag_recorder', *console.ros_args(f'output:={bag}'))
    try:
        proc = console.start('realtime_host', *console.ros_args(
            'host_controllers:=[pdc]', 'actuation_topic:=pdc/u', 'mode:=realtime',
            f'max_samples:={n}', 'wait_for_subscribers:=1', 'start_delay_s:=30.0',
            params_file=console.params_file('magnetostrictive')))
        assert proc.wait(90.0) == 0, proc.output()[-2000:]
    finally:
        assert rec.interrupt(30.0) == 0
    series = _bag_indices(bag)
    for topic in ('plant/y', 'pdc/u', 'dither/delta'):
        s = series[topic]
        assert s.duplicates == 0 and list(s.indices[:n]) == list(range(n)), topic


def test_a_block_clock_gets_what_the_sample_clock_gets(ros_context):
    """``ControlHost.block`` (an audio callback's per-block call) gives the same u, sample for
    sample, as ``control``/``finish`` per sample, on the same y and applied u."""
    from rclpy.node import Node

    from anc_suite.nodes.realtime_host import compose
    from anc_suite.ros.host import ControlHost

    rng = np.random.default_rng(5)
    y = np.sin(0.3 * np.arange(400)) + 0.05 * rng.standard_normal(400)
    clip = 0.5                                            # the "DAC" limits what is applied
    over = {'pdc': {'n': 2, 'm': 4, 'fir_length': 8}}
    outs, nodes = [], []
    try:
        for mode in ('sample', 'block'):
            owner = Node(f'src_{mode}', context=ros_context, namespace=unique_namespace())
            host = ControlHost(owner, 1e-3, frame=10)
            nodes += [owner, *compose(host, ['str', 'pdc'], over, context=ros_context,
                                      namespace=owner.get_namespace())]
            host.select('pdc/u')
            if mode == 'sample':
                u = np.empty(y.size)
                for k in range(y.size):
                    u[k] = host.control(k, float(y[k]))
                    host.finish(k, float(np.clip(u[k], -clip, clip)))
            else:
                u = np.concatenate([host.block(k0, y[k0:k0 + 64],
                                               lambda _k, v: float(np.clip(v, -clip, clip)))
                                    for k0 in range(0, y.size, 64)])
            outs.append(u)
            host.flush()
    finally:
        for node in nodes:
            node.destroy_node()
    assert np.array_equal(outs[0], outs[1]) and np.isfinite(outs[0]).all()
    assert np.abs(outs[0]).max() > 0.0


def test_tick_stats_count_late_ticks_runs_and_histograms():
    """A tick is late when lateness + latency exceeds the period; the histograms put each value
    in its bin (edges in µs, the last bin open) and the exit report's text lists them."""
    from anc_suite.ros.host import HIST_EDGES_US, TickStats, format_histogram

    dt = 1 / 3000
    stats = TickStats(dt)
    ticks = [(20e-6, 50e-6), (300e-6, 50e-6), (400e-6, 10e-6), (1e-6, 3e-6), (0.2, 1e-3)]
    for k, (late, lat) in enumerate(ticks):
        stats.record(k, late, lat)
    c = stats.counters()
    assert c['ticks'] == 5 and c['late_ticks'] == 3 and c['late_fraction'] == pytest.approx(0.6)
    assert c['late_runs'] == 2 and c['late_run_max'] == 2 and c['late_run_max_at'] == 1
    assert stats.late_between(0, 3) == 2 and list(stats.late_at) == [1, 2, 4]
    h = c['histograms']
    edges = list(HIST_EDGES_US)
    assert h['edges_us'] == edges and sum(h['tick_lateness']) == sum(h['u_latency']) == 5
    assert h['tick_lateness'][edges.index(20.0)] == 1 and h['tick_lateness'][edges.index(200.0)] == 1
    assert h['tick_lateness'][edges.index(333.0)] == 1 and h['tick_lateness'][-1] == 1
    assert h['u_latency'][edges.index(1000.0)] == 1
    text = format_histogram(edges, h['tick_lateness'], 'tick lateness')
    assert text.splitlines()[0] == 'tick lateness histogram (5 ticks):'
    assert '100000 -     inf us          1   20.000 %' in text


def test_a_tick_past_half_its_period_leaves_the_waiting_frame_for_a_later_tick():
    """ControlHost.finish on a sample clock publishes one waiting frame only while less than half
    the period has gone since the tick's deadline; the frame goes out at the next tick that has
    the time, none is lost."""
    from anc_suite.ros.host import ControlHost

    class Pub:
        sent: list = []

        def publish_frame(self, k0, values):
            self.sent.append((k0, list(values)))

    host = ControlHost(owner=None, dt=1e-3, frame=2)
    stream = host.stream(Pub())
    stream.push(0, 1.0)
    stream.push(1, 2.0)                        # a full frame waits
    host.finish(1, 0.0, deadline=time.monotonic() - 0.8e-3)     # 0.8 periods late: kept
    assert Pub.sent == [] and len(stream.ready) == 1
    host.finish(2, 0.0, deadline=time.monotonic())              # on time: published
    assert Pub.sent == [(0, [1.0, 2.0])] and not stream.ready
