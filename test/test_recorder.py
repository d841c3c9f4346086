"""bag_recorder: raw subscriptions → crash-safe rosbag2 split bags (in process and as a process)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.interfaces import QosReliability  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

import anc_msgs_py  # noqa: E402
from anc_suite import bag as bagio  # noqa: E402
from anc_suite.nodes.recorder import BagRecorder  # noqa: E402

pytestmark = pytest.mark.ros
TS = get_typestore(Stores.ROS2_KILTED)
SHM = Path('/dev/shm')


@pytest.fixture
def ctx():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


def _spin_until(ex, cond, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.005)
    return cond()


def _recorded(rec):
    return sum(rec.received().values())


def _publish_paced(ex, rec, pubs, n, frame=1, batch=100, k_start=0):
    """Publish n samples per topic in frames, letting the recorder catch up every ``batch`` samples
    (a reliable keep-last history overwrites what a slower reader has not taken yet)."""
    sent = 0
    base = _recorded(rec)
    for k0 in range(k_start, k_start + n, frame):
        msg = anc_msgs_py.encode(k0, np.arange(k0, k0 + frame, dtype=float))
        for p in pubs:
            p.publish(msg)
        sent += len(pubs)
        if (k0 - k_start) % batch < frame:
            want = sent - len(pubs) * batch
            assert _spin_until(ex, lambda w=want: _recorded(rec) - base >= w, 10.0)
    assert _spin_until(ex, lambda: _recorded(rec) - base >= sent, 10.0)
    return sent


def _closed_segments(out):
    """How many segments of the bag at ``out`` are closed (listed in its metadata) so far."""
    try:
        return len(bagio.open_summary(out).files)
    except bagio.BagError:                      # no metadata yet: no segment closed
        return 0


def _node_graph(ctx, rec, topics):
    pub_node = rclpy.create_node('test_publisher', context=ctx)
    pubs = [pub_node.create_publisher(Float64MultiArray, t, anc_msgs_py.sample_qos()) for t in topics]
    ex = EventsExecutor(context=ctx)
    ex.add_node(rec)
    ex.add_node(pub_node)
    assert _spin_until(ex, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 10.0)
    return pub_node, pubs, ex


@pytest.mark.parametrize('storage, writer_thread', [('mcap', True), ('sqlite3', True),
                                                    ('mcap', False)])
def test_records_every_sample_once_with_correct_metadata(ctx, tmp_path, storage, writer_thread):
    out = tmp_path / f'bag_{storage}'
    topics = ['plant/y', 'plant/u', 'str/u']
    rec = BagRecorder(parameter_overrides=[
        Parameter('writer_thread', value=writer_thread),
        Parameter('output', value=str(out)), Parameter('storage', value=storage),
        Parameter('split_every_s', value=0.2), Parameter('sample_period_s', value=0.05),
        Parameter('plant', value='isolator'), Parameter('run_id', value='isolator/str'),
        Parameter('period_samples', value=126),
        Parameter('topics', value=topics)], context=ctx)
    pub_node, pubs, ex = _node_graph(ctx, rec, topics)
    try:
        t0 = time.time_ns()
        n = 0
        # several split periods: at least 0.7 s and two closed segments (bounded at 20 s)
        while (time.time_ns() - t0 < 0.7e9 or _closed_segments(out) < 2) \
                and time.time_ns() - t0 < 20e9:
            _publish_paced(ex, rec, pubs, 200, frame=5, k_start=n)
            n += 200
        t1 = time.time_ns()
        rec.close()
    finally:
        ex.remove_node(rec)
        ex.remove_node(pub_node)
        rec.destroy_node()
        pub_node.destroy_node()
    with AnyReader([out], default_typestore=TS) as reader:
        assert set(reader.topics) == {'/plant/y', '/plant/u', '/str/u'}
        for info in reader.topics.values():
            assert info.msgtype == anc_msgs_py.MSG_TYPE
            assert info.msgcount == n // 5
            conn = info.connections[0]
            assert conn.ext.serialization_format == 'cdr'
            assert conn.ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        stamps = [t for _c, t, _raw in reader.messages()]
        assert len(stamps) == reader.message_count == 3 * n // 5
        assert reader.start_time == min(stamps) and reader.end_time == max(stamps) + 1
        assert t0 <= min(stamps) and max(stamps) <= t1 + 10**9
        first = next(reader.messages())
        k0, values = anc_msgs_py.decode(reader.deserialize(first[2], first[0].msgtype))
        assert values.size == 5
    summary = bagio.open_summary(out)
    assert len(summary.files) >= 2, summary.files       # a split bag: one storage file per period
    assert all(f.startswith(out.name + '_') for f in summary.files)
    assert summary.dt == 0.05 and summary.plant == 'isolator'
    assert summary.suite['run_id'] == 'isolator/str' and summary.period_samples == 126
    for s in bagio.read_bag(out).series.values():
        np.testing.assert_array_equal(s.indices, np.arange(n))   # every index exactly once
        np.testing.assert_array_equal(s.values, np.arange(n, dtype=float))
        assert s.duplicates == 0 and s.gaps == 0
    assert not (out / '.staging').exists()


def test_parameters_are_validated_and_read_only_where_fixed(ctx, tmp_path):
    out = tmp_path / 'p'
    bad = [('storage', 'zip'), ('split_every_s', 0.0), ('split_every_s', 'fast'), ('plant', 'moon'),
           ('run_id', 'two\nlines'), ('topics', ['plant/y', 'bad topic']), ('sample_period_s', -1.0)]
    for name, value in bad:
        with pytest.raises(ParameterException):
            BagRecorder(parameter_overrides=[Parameter('output', value=str(out)),
                                             Parameter(name, value=value)], context=ctx)
        assert not out.exists(), name             # nothing created for a refused configuration
    rec = BagRecorder(parameter_overrides=[Parameter('output', value=str(out))], context=ctx)
    try:
        res = rec.set_parameters([Parameter('split_every_s', value=-1.0)])[0]
        assert not res.successful and 'split_every_s' in res.reason
        assert rec.get_parameter('split_every_s').value == 0.5
        res = rec.set_parameters([Parameter('storage', value='sqlite3')])[0]
        assert not res.successful and 'read-only' in res.reason
        res = rec.set_parameters([Parameter('split_every_s', value=0.25)])[0]
        assert res.successful and rec.get_parameter('split_every_s').value == 0.25
        for name in ('topics', 'output', 'storage', 'split_every_s', 'overwrite', 'writer_thread'):
            desc = rec.describe_parameter(name)
            assert desc.description, name
        assert rec.describe_parameter('split_every_s').floating_point_range[0].from_value == 0.05
    finally:
        rec.destroy_node()
    # an existing bag is never overwritten unless told to
    with pytest.raises(ValueError, match='refusing to overwrite'):
        BagRecorder(parameter_overrides=[Parameter('output', value=str(out))], context=ctx)
    rec = BagRecorder(parameter_overrides=[Parameter('output', value=str(out)),
                                           Parameter('overwrite', value=True)], context=ctx)
    rec.destroy_node()
    assert bagio.open_summary(out).message_count == 0


def test_a_bag_writer_package_of_another_version_stops_the_recorder_at_start(ctx, tmp_path,
                                                                              monkeypatch):
    from anc_suite.bag import writer

    monkeypatch.setattr(writer, '_installed_version', {'mcap': '1.2.0', 'rosbags': '0.11.9'}.get)
    with pytest.raises(ValueError, match=r'recorder: writing mcap bags needs mcap>=1\.6,<2\.0 '
                                         r'\(found mcap 1\.2\.0\)'):
        BagRecorder(parameter_overrides=[Parameter('output', value=str(tmp_path / 'v'))], context=ctx)
    assert not (tmp_path / 'v').exists()


def test_topics_resolve_against_the_namespace(ctx, tmp_path):
    rec = BagRecorder(namespace='rig2', parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'ns')), Parameter('topics', value=['plant/y', '/abs/x'])],
        context=ctx)
    try:
        assert sorted(rec.stats()['recorded']) == ['/abs/x', '/rig2/plant/y']
        assert sorted(BagRecorder.__init__.__code__.co_varnames[:2]) == ['node_name', 'self']
    finally:
        rec.destroy_node()
    defaults = BagRecorder(parameter_overrides=[Parameter('output', value=str(tmp_path / 'd'))], context=ctx)
    try:
        from anc_compose.registry import CONTROLLERS

        every = {*anc_msgs_py.TOPICS.values(), *(t for c in CONTROLLERS.values() for t in c.topics)}
        assert sorted(defaults.stats()['recorded']) == sorted('/' + t for t in every)
    finally:
        defaults.destroy_node()


def test_throughput_six_topics_in_one_executor(ctx, tmp_path, record_property):
    """The recorder keeps up with six per-sample topics published from the same executor."""
    topics = ['plant/y', 'plant/d', 'plant/u', 'str/u', 'pdc/u', 'pdc/c']
    out = tmp_path / 'tp'
    rec = BagRecorder(parameter_overrides=[Parameter('output', value=str(out)),
                                           Parameter('topics', value=topics)], context=ctx)
    pub_node, pubs, ex = _node_graph(ctx, rec, topics)
    n = 6000
    try:
        t0 = time.perf_counter()
        _publish_paced(ex, rec, pubs, n, frame=1, batch=200)
        elapsed = time.perf_counter() - t0
        rec.close()
    finally:
        ex.remove_node(rec)
        ex.remove_node(pub_node)
        rec.destroy_node()
        pub_node.destroy_node()
    rate = n / elapsed
    record_property('samples_per_s_per_topic', rate)
    print(f'\nrecorder throughput: {rate:.0f} samples/s per topic x 6 topics (one message per sample, '
          f'publisher in the same executor)')
    for s in bagio.read_bag(out).series.values():
        assert s.samples == n and s.gaps == 0 and s.duplicates == 0


# --------------------------------------------------------------------------------------------
# the console script as a process: SIGKILL and SIGINT
# --------------------------------------------------------------------------------------------

def _shm_mapped(pid) -> set:
    try:
        with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as fh:
            return {line.split()[-1] for line in fh if '/dev/shm/' in line and 'lttng' not in line}
    except OSError:
        return set()


def _live_mapped() -> set:
    """/dev/shm files mapped by other live processes (this one has shut its context down; Fast
    DDS keeps peers' segments mapped until exit, which unlinking does not disturb)."""
    live = set()
    me = str(os.getpid())
    for d in os.listdir('/proc'):
        if d.isdigit() and d != me:
            live |= _shm_mapped(d)
    return live


def _cleanup_shm(before: set, child_maps: set) -> None:
    """Remove the Fast DDS shared-memory files a killed child left (only new ones, only its own,
    only where no live process maps them)."""
    live = _live_mapped()
    for path in child_maps:
        base = Path(path).name
        if base.startswith('sem.'):
            base = base[len('sem.'):].removesuffix('_mutex')
        for name in (base, base + '_el', f'sem.{base}_mutex'):
            f = SHM / name
            if name in before or str(f) in live or not f.exists():
                continue
            try:
                f.unlink()
            except OSError:
                pass


def _start_recorder(out, *extra):
    exe = Path(sys.executable).with_name('bag_recorder')
    cmd = [str(exe), '--ros-args', '-p', f'output:={out}', '-p', 'split_every_s:=0.5',
           '-p', 'topics:=[plant/y,plant/u]', '-p', 'sample_period_s:=0.0001', *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _publisher(ctx):
    node = rclpy.create_node('test_feeder', context=ctx)
    pubs = [node.create_publisher(Float64MultiArray, t, anc_msgs_py.sample_qos())
            for t in ('plant/y', 'plant/u')]
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    return node, pubs, ex


def _feed(ex, pubs, seconds, frame=10, period_s=0.001):
    """~frame/period_s samples/s per topic; returns [(wall time after publish, last index)]."""
    sent = []
    k = 0
    t_end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        msg = anc_msgs_py.encode(k, np.arange(k, k + frame, dtype=float))
        for p in pubs:
            p.publish(msg)
        k += frame
        sent.append((time.time(), k - 1))
        next_t += period_s
        ex.spin_once(timeout_sec=max(0.0, next_t - time.monotonic()))
    return sent


@pytest.mark.serial
@pytest.mark.parametrize('writer_thread', ['true', 'false'])
def test_sigkill_loses_at_most_the_last_split_period(tmp_path, record_property, writer_thread):
    out = tmp_path / 'killed'
    before = set(os.listdir(SHM))
    proc = _start_recorder(out, '-p', f'writer_thread:={writer_thread}')
    maps = set()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node, pubs, ex = _publisher(ctx)
    try:
        assert _spin_until(ex, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30.0), \
            'recorder did not subscribe'
        sent = _feed(ex, pubs, 3.0)
        maps = _shm_mapped(proc.pid)
        t_kill = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        ex.remove_node(node)
        node.destroy_node()
        del ex
        ctx.try_shutdown()
        ctx.destroy()                 # finalises the DDS participant, which maps the child's segments
        _cleanup_shm(before, maps)
    assert proc.returncode == -signal.SIGKILL
    with AnyReader([out], default_typestore=TS) as reader:       # readable after a kill
        assert reader.message_count > 0
    data = bagio.read_bag(out)
    last_sent = sent[-1][1]
    for name in ('/plant/y', '/plant/u'):
        s = data.series[name]
        assert s.index_range[0] == 0 and s.gaps == 0 and s.duplicates == 0   # a complete prefix
        np.testing.assert_array_equal(s.values, s.indices.astype(float))      # what was published
        last = s.index_range[1]
        t_last = next(t for t, k in sent if k >= last)
        lost_s = t_kill - t_last
        record_property(f'lost_s{name}', lost_s)
        print(f'\nSIGKILL after {sent[-1][0] - sent[0][0]:.1f} s at 10k samples/s: {name} kept '
              f'{last + 1} of {last_sent + 1} samples, lost the last {lost_s:.2f} s (split_every_s 0.5)')
        assert lost_s <= 0.5 + 0.6, lost_s        # one split period + poll/close/delivery slack
        assert last + 1 >= 0.3 * (last_sent + 1)
    left = (set(os.listdir(SHM)) - before) & {Path(m).name for m in maps}
    assert not left - {Path(m).name for m in _live_mapped()}, left     # nothing of the child's left


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_close_a_complete_bag(tmp_path, sig):
    out = tmp_path / 'clean'
    before = set(os.listdir(SHM))
    proc = _start_recorder(out, '-p', 'storage:=sqlite3')
    maps = set()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node, pubs, ex = _publisher(ctx)
    try:
        assert _spin_until(ex, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30.0)
        sent = _feed(ex, pubs, 1.2, frame=10, period_s=0.002)
        _spin_until(ex, lambda: False, 1.0)      # let reliable delivery finish
        maps = _shm_mapped(proc.pid)
        proc.send_signal(sig)
        _stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        ex.remove_node(node)
        node.destroy_node()
        del ex
        ctx.try_shutdown()
        ctx.destroy()                 # finalises the DDS participant, which maps the child's segments
        _cleanup_shm(before, maps)
    assert proc.returncode == 0, stderr
    assert 'Traceback' not in stderr
    n = sent[-1][1] + 1
    data = bagio.read_bag(out)
    assert data.summary.message_count == 2 * len(sent)
    for s in data.series.values():
        np.testing.assert_array_equal(s.indices, np.arange(n))
    assert not (out / '.staging').exists()


def test_console_script_refuses_bad_parameters(tmp_path):
    proc = _start_recorder(tmp_path / 'x', '-p', 'storage:=zip')
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2
    assert 'storage must be one of' in err and 'Traceback' not in err
    assert not (tmp_path / 'x').exists()


def _proc_cpu_s(pid) -> float:
    with open(f'/proc/{pid}/stat', encoding='ascii') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


@pytest.mark.serial
@pytest.mark.parametrize('seconds', [pytest.param(1.5, id='quick'),
                                     pytest.param(10.0, id='10s', marks=pytest.mark.slow)])
def test_recorder_process_keeps_up_with_six_topics_at_10k_samples_per_s(tmp_path, seconds):
    """Six topics at 10,000 samples/s each (frames of 10 samples) into the console script: every
    sample recorded; prints the recorder's CPU load."""
    topics = ['plant/y', 'plant/d', 'plant/u', 'str/u', 'pdc/u', 'pdc/c']
    out = tmp_path / 'rate'
    exe = Path(sys.executable).with_name('bag_recorder')
    before = set(os.listdir(SHM))
    proc = subprocess.Popen([str(exe), '--ros-args', '-p', f'output:={out}',
                             '-p', 'topics:=[' + ','.join(topics) + ']'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('rate_feeder', context=ctx)
    pubs = [node.create_publisher(Float64MultiArray, t, anc_msgs_py.sample_qos()) for t in topics]
    ex = EventsExecutor(context=ctx)
    ex.add_node(node)
    maps = set()
    frame, rate = 10, 10_000.0
    n = int(rate * seconds) // frame * frame
    try:
        assert _spin_until(ex, lambda: all(p.get_subscription_count() >= 1 for p in pubs), 30.0)
        msgs = [anc_msgs_py.encode(k, np.arange(k, k + frame, dtype=float)) for k in range(0, n, frame)]
        c0, t0 = _proc_cpu_s(proc.pid), time.monotonic()
        for j, msg in enumerate(msgs):
            for p in pubs:
                p.publish(msg)
            if j % 10 == 9:
                lag = t0 + (j + 1) * frame / rate - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        elapsed = time.monotonic() - t0
        _spin_until(ex, lambda: False, 1.0)
        load = (_proc_cpu_s(proc.pid) - c0) / (elapsed + 1.0)
        maps = _shm_mapped(proc.pid)
        proc.send_signal(signal.SIGINT)
        _o, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        ex.remove_node(node)
        node.destroy_node()
        del ex
        ctx.try_shutdown()
        ctx.destroy()
        _cleanup_shm(before, maps)
    print(f'\nrecorder process: 6 topics x {n / elapsed:.0f} samples/s (frames of {frame}) for '
          f'{elapsed:.1f} s, CPU load {100 * load:.0f} % of one core')
    assert proc.returncode == 0, err
    data = bagio.read_bag(out)
    for s in data.series.values():
        assert s.samples == n and s.gaps == 0, (s.topic, s.samples, n)
    assert n / elapsed > 0.5 * rate, n / elapsed   # the feeder really offered several kHz per topic
