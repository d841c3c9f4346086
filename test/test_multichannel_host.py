"""A multichannel plant (K actuators × M sensors) in the realtime host: the multichannel FxLMS
composed into the plant's sample clock. Driven in lockstep it gives the samples of
simulate_multichannel bit for bit; its streams are channels × samples frames; what it cannot
take is refused with the reason."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate_multichannel import simulate_multichannel
from anc_msgs_py import codec
from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    host_lockstep,
    ros_context_fixture,  # noqa: F401  (the ros_context fixture)
    unique_namespace,
)

pytestmark = pytest.mark.ros


def _paths(tmp_path, M=2, K=3, L=12, seed=0):
    """Random decaying paths (u(k) first reaches y(k+1)) in .npy files, as a user gives them."""
    rng = np.random.default_rng(seed)
    S = rng.standard_normal((M, K, L)) * np.exp(-0.4 * np.arange(L))
    S[:, :, :2] = 0.0
    P = rng.standard_normal((M, 6)) * np.exp(-0.3 * np.arange(6))
    np.save(tmp_path / 's.npy', S)
    np.save(tmp_path / 'p.npy', P)
    return str(tmp_path / 's.npy'), str(tmp_path / 'p.npy')


PLANT = {'plant': 'fir', 'dt': 1 / 2000, 'disturbance_frequency_hz': 110.0, 'noise_std': 0.001,
         'u_min': -5.0, 'u_max': 5.0}
CONTROLLER = {'model_taps': 12, 'dither_amplitude': 0.02, 'adapt_after': 1500, 'mu': 0.05,
              'fir_length': 4}


def _host(ros_context, s, p, n, seed, **ctl):
    from anc_suite.nodes.realtime_host import build_host

    over = {'plant': {**PLANT, 'secondary_path': s, 'primary_path': p, 'seed': seed,
                      'actuation_topic': 'fxlms/u', 'max_samples': n, 'host_frame_s': 0.005},
            'fxlms': {**CONTROLLER, 'seed': seed + 1, **ctl}}
    return build_host(over, context=ros_context, namespace=unique_namespace())


def _topic(stream) -> str:
    """A host stream's topic without the test's namespace (``plant/y``)."""
    return '/'.join(stream.topic.split('/')[-2:])


def _assert_simulate(h: dict, s: str, p: str, n: int, seed: int):
    """The host's history is simulate_multichannel's run of the same plant and seeds, bit for
    bit; returns that run."""
    ref = simulate_multichannel({**PLANT, 'secondary_path': s, 'primary_path': p},
                                CONTROLLER, n, seed=seed)
    np.testing.assert_array_equal(h['y'], ref.y)
    np.testing.assert_array_equal(h['u'], ref.u)
    return ref


def test_multichannel_host_in_lockstep_equals_simulate_multichannel(ros_context, tmp_path):
    s, p = _paths(tmp_path)
    n, seed = 3000, 4
    plant = _host(ros_context, s, p, n, seed)
    try:
        assert plant.channels == (2, 3)
        ctrl = plant.host_nodes[0]
        assert ctrl.get_name() == 'fxlms' and (ctrl.core.M, ctrl.core.K) == (2, 3)
        plant.keep_history(n)
        sent = {}
        for st in plant.host.streams.streams:
            st.pub.pub = _Sent(st.pub.pub, sent.setdefault(_topic(st), []))
        host_lockstep(plant, n)
        h = plant.history
        counters = ctrl.counters()
    finally:
        plant.destroy_node()
    ref = _assert_simulate(h, s, p, n, seed)
    assert counters['processed'] == n
    assert float(np.mean(ref.attenuation_db)) > 10.0, ref.attenuation_db   # it controls
    # every index once, as channels × samples frames: y and d 2 channels, u 3, x 1
    for topic, width, want in (('plant/y', 2, h['y']), ('plant/d', 2, h['d']),
                               ('plant/u', 3, h['u']), ('fxlms/u', 3, h['u_cmd']),
                               ('plant/x', 1, h['x'])):
        frames = [codec.decode_channels_bytes(raw) for raw in sent[topic]]
        assert [k0 for k0, _ in frames] == list(range(0, n, 10)), topic       # 5 ms frames
        got = np.concatenate([v for _, v in frames], axis=1)
        assert got.shape == (width, n), topic
        np.testing.assert_array_equal(got, want.T if width > 1 else want[None, :])


class _Sent:
    """A stream's rclpy publisher that keeps the bytes of every message it sends."""

    def __init__(self, pub, out: list):
        self._pub, self._out = pub, out
        self.topic_name = pub.topic_name

    def publish(self, raw):
        self._out.append(bytes(raw))
        self._pub.publish(raw)

    def __getattr__(self, name):
        return getattr(self._pub, name)


def test_what_a_multichannel_host_refuses(ros_context, tmp_path):
    from anc_suite.nodes.plant import PlantSimulator
    from anc_suite.nodes.realtime_host import build_host
    from anc_suite.ros.graph import to_parameters

    s, p = _paths(tmp_path)
    plant = {**PLANT, 'secondary_path': s, 'primary_path': p, 'actuation_topic': 'fxlms/u'}
    with pytest.raises(ValueError, match='runs in realtime_host'):
        PlantSimulator(parameter_overrides=to_parameters(plant), context=ros_context,
                       namespace=unique_namespace())
    with pytest.raises(ValueError, match=r"\['str'\] are single-channel"):
        build_host({'plant': {**plant, 'host_controllers': ['fxlms', 'str']}},
                   context=ros_context, namespace=unique_namespace())
    with pytest.raises(ValueError, match='sensors 3, actuators 3, but the plant has 2 sensors'):
        build_host({'plant': plant, 'fxlms': {'sensors': 3}}, context=ros_context,
                   namespace=unique_namespace())
    with pytest.raises(ValueError, match='dither node is single-channel'):
        build_host({'plant': plant, 'fxlms': {'dither_source': 'topic'}}, context=ros_context,
                   namespace=unique_namespace())


def test_the_executable_records_the_room_by_channels(console, tmp_path):
    """``realtime_host`` (console script) with examples/room/room4x4_host.yaml in lockstep, a
    recorder in another process started first: the bag holds plant/y (4 channels) and fxlms/u
    (4 channels) with every index once, equal to simulate_multichannel's samples bit for bit,
    and ``anc bag info --channels`` reads them."""
    import subprocess
    import sys

    import yaml

    from anc_suite.bag import analysis

    root = Path(__file__).resolve().parents[1]
    doc = yaml.safe_load((root / 'examples' / 'room' / 'room4x4_host.yaml').read_text())
    plant = doc['plant']['ros__parameters']
    for key in ('secondary_path', 'primary_path'):
        plant[key] = str(root / plant[key])
    n = 2000
    plant.update(mode='lockstep', max_samples=n, wait_for_subscribers=1, start_delay_s=30.0)
    pf = tmp_path / 'room.yaml'
    pf.write_text(yaml.safe_dump(doc))
    bag = tmp_path / 'bag'
    rec = console.start('bag_recorder', *console.ros_args(f'output:={bag}'))
    try:
        proc = console.start('realtime_host', *console.ros_args(
            params_file=console.params_file(pf)))
        assert proc.wait(120.0) == 0, proc.output()[-2000:]
    finally:
        assert rec.interrupt(30.0) == 0
    ctl = dict(doc['fxlms']['ros__parameters'])
    seed = plant['seed']
    assert ctl.pop('seed') == seed + 1          # simulate_multichannel's dither seed
    ref = simulate_multichannel({k: plant[k] for k in (
        'secondary_path', 'primary_path', 'dt', 'disturbance_frequency_hz', 'noise_std', 'u_min',
        'u_max')}, ctl, n, seed=seed)
    for topic, want in (('plant/y', ref.y), ('fxlms/u', ref.u)):
        name = next(t for t in analysis.bag_reader.open_summary(bag).topics if t.endswith(topic))
        r = analysis.read_channels(bag, name)
        assert r['duplicates'] == 0 and r['gaps'] == 0 and r['malformed'] == 0, topic
        assert list(r['indices']) == list(range(n)), topic
        np.testing.assert_array_equal(r['values'], want, err_msg=topic)
    out = subprocess.run([sys.executable, '-m', 'anc_suite.cli', 'bag', 'info', str(bag),
                          '--channels'], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert '4 channels × 2000 samples' in out.stdout and 'plant/y' in out.stdout, out.stdout
    figs = tmp_path / 'figs'
    out = subprocess.run([sys.executable, '-m', 'anc_suite.cli', 'bag', 'plot', str(bag),
                          '--channels', '--out', str(figs)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert (figs / 'channel_attenuation.png').stat().st_size > 10_000


def test_a_live_retune_of_the_multichannel_fxlms_lands_at_a_sample_boundary(ros_context, tmp_path):
    """``mu`` set on the hosted ``fxlms`` node as ``anc param set`` does it: queued, applied by
    the clock at the next boundary (logged with its k), the run going on; a value the core
    refuses is refused with the reason and changes nothing."""
    from rclpy.parameter import Parameter

    s, p = _paths(tmp_path)
    plant = _host(ros_context, s, p, 2000, 3)
    try:
        ctrl = plant.host_nodes[0]
        host_lockstep(plant, 300)
        assert ctrl.set_parameters([Parameter('mu', value=0.02)])[0].successful
        assert ctrl.core.settings['mu'] == CONTROLLER['mu']     # queued, not applied yet
        host_lockstep(plant, 100)
        refused = ctrl.set_parameters([Parameter('mu', value=3.0)])[0]
        host_lockstep(plant, 10)
        changes, mu, k = list(ctrl.changes), ctrl.core.settings['mu'], plant.k
    finally:
        plant.destroy_node()
    assert changes == [(300, {'mu': 0.02})] and mu == 0.02 and k == 410
    assert not refused.successful and 'mu' in refused.reason


def test_the_multichannel_host_runs_on_its_sample_clock(ros_context, tmp_path):
    """mode realtime, 1 s at 2 kHz in this process: every tick ran the multichannel FxLMS (its
    processed count), u stayed finite, and the channel streams went out (frames sent)."""
    import time

    from rclpy.experimental import EventsExecutor

    from anc_suite.nodes.realtime_host import build_host

    s, p = _paths(tmp_path)
    n = 2000
    over = {'plant': {**PLANT, 'secondary_path': s, 'primary_path': p, 'seed': 2,
                      'actuation_topic': 'fxlms/u', 'max_samples': n, 'mode': 'realtime',
                      'start_delay_s': 0.2},
            'fxlms': {**CONTROLLER, 'seed': 3}}
    plant = build_host(over, context=ros_context, namespace=unique_namespace())
    ex = EventsExecutor(context=ros_context)
    try:
        ex.add_node(plant)
        for node in plant.host_nodes:
            ex.add_node(node)
        end = time.monotonic() + 30.0
        while not plant.finished and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        c = plant.counters()
        processed = plant.host_nodes[0].counters()['processed']
        sent = {_topic(st): st.sent for st in plant.host.streams.streams}
        u_last = plant._last_ua
    finally:
        ex.shutdown()
        plant.destroy_node()
    assert plant.finished and c['ticks'] == n and processed == n
    assert np.isfinite(u_last).all() and u_last.shape == (3,)
    assert min(sent['plant/y'], sent['plant/u'], sent['fxlms/u']) > 0, sent


@pytest.mark.parametrize('M, K', [(2, 1), (1, 2)])
def test_one_sensor_or_one_actuator_is_still_a_multichannel_host(ros_context, tmp_path, M, K):
    """A plant of 2 sensors and 1 actuator (or 1 and 2): its one-channel side is an array too,
    its streams channels × samples frames, the lockstep run simulate_multichannel's."""
    s, p = _paths(tmp_path, M=M, K=K)
    n, seed = 2500, 6
    plant = _host(ros_context, s, p, n, seed)
    try:
        plant.keep_history(n)
        host_lockstep(plant, n)
        h = plant.history
        widths = {_topic(st): st._buf.shape[1:] for st in plant.host.streams.streams}
    finally:
        plant.destroy_node()
    _assert_simulate(h, s, p, n, seed)
    assert widths['plant/y'] == (M,) and widths['plant/u'] == (K,) and widths['fxlms/u'] == (K,)
