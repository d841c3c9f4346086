"""`anc bag info|analyze|plot` and the bag reader and writer (anc_suite.bag), on bags built with
rosbags directly."""
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import anc_msgs_py
from anc_suite import bag as bagio
from anc_suite import cli
from anc_suite.bag import analysis
from anc_suite.bag.analysis import analyze_bag, bag_info, period_from_spectrum, plot_bag

TS = get_typestore(Stores.ROS2_KILTED)
F64MA = 'std_msgs/msg/Float64MultiArray'


def _frame(k0, values):
    return TS.serialize_cdr(anc_msgs_py.encode_typestore(k0, values, TS), F64MA)


def write_bag(path, streams, *, storage='mcap', custom=None, frame=1):
    """streams: {topic: (indices, values)} written frame by frame (interleaved by position)."""
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for key, value in (custom or {}).items():
            w.set_custom_data(key, value)
        conns = {t: w.add_connection(t, F64MA, typestore=TS) for t in streams}
        longest = max(len(ix) for ix, _ in streams.values())
        for pos in range(0, longest, frame):
            for topic, (ix, vals) in streams.items():
                if pos < len(ix):
                    w.write(conns[topic], 10**9 + pos * 10**6, _frame(int(ix[pos]), vals[pos:pos + frame]))
    return Path(path)


def run_anc(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def scenario(n=4000, period=40, decay=400.0, seed=3):
    """Disturbance d (sinusoid, period samples), controlled y = d·exp(−k/decay) + small noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    d = np.sin(2 * np.pi * k / period)
    y = d * np.exp(-k / decay) + 1e-3 * rng.standard_normal(n)
    u = -d * (1 - np.exp(-k / decay))
    return k, d, y, u


@pytest.fixture
def suite_bag(tmp_path):
    k, d, y, u = scenario()
    custom = bagio.suite_metadata(dt=0.05, plant='isolator')
    return write_bag(tmp_path / 'run', {'/plant/y': (k, y), '/plant/d': (k, d), '/plant/u': (k, u)},
                     custom=custom), (k, d, y, u)


def test_analyze_matches_direct_metric_computation(suite_bag, tmp_path, capsys):
    bag, (k, d, y, u) = suite_bag
    from anc_control.metrics import run_metrics
    expected = run_metrics(d, y, None, 0.05, 40)
    out_json = tmp_path / 'a.json'
    code, out, err = run_anc(['bag', 'analyze', str(bag), '--json', str(out_json)], capsys)
    assert code == 0, err
    res = json.loads(out_json.read_text())
    tail = slice(int(0.9 * k.size), None)
    direct_db = 20 * math.log10(np.sqrt(np.mean(d[tail] ** 2)) / np.sqrt(np.mean(y[tail] ** 2)))
    assert res['attenuation_db'] == pytest.approx(direct_db, abs=1e-9)
    assert res['attenuation_db'] == pytest.approx(expected['attenuation_db'], abs=1e-9)
    assert res['period_samples'] == 40 and res['period_source'].startswith('reference')
    assert res['dt'] == 0.05 and res['dt_source'] == 'bag metadata'
    assert res['pp_initial'] == pytest.approx(np.ptp(y[:40]), rel=1e-12)
    assert res['pp_final'] == pytest.approx(np.ptp(y[-40:]), rel=1e-12)
    assert res['convergence_s'] == pytest.approx(expected['convergence_s'])
    assert res['floor_db'] is None
    assert res['samples'] == k.size and res['gaps'] == 0
    assert 'attenuation_db' in out and f"{res['attenuation_db']:.2f} dB" in out


def test_analyze_with_reference_and_floor_bags(tmp_path, capsys):
    k, d, y, _u = scenario()
    rng = np.random.default_rng(9)
    y_unc = d + 1e-3 * rng.standard_normal(k.size)
    y_floor = 1e-3 * rng.standard_normal(k.size)
    ctl = write_bag(tmp_path / 'ctl', {'/plant/y': (k, y)})
    ref = write_bag(tmp_path / 'unc', {'/plant/y': (k, y_unc)}, storage='sqlite3')
    flo = write_bag(tmp_path / 'floor', {'/plant/y': (k, y_floor)})
    code, _out, err = run_anc(['bag', 'analyze', str(ctl), '--reference', str(ref), '--floor', str(flo),
                               '--dt', '0.01', '--json', str(tmp_path / 'r.json')], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / 'r.json').read_text())
    tail = slice(int(0.9 * k.size), None)

    def rms(x):
        return np.sqrt(np.mean(x[tail] ** 2))
    assert res['attenuation_db'] == pytest.approx(20 * math.log10(rms(y_unc) / rms(y)), abs=1e-9)
    assert res['floor_db'] == pytest.approx(20 * math.log10(rms(y_unc) / rms(y_floor)), abs=1e-9)
    assert res['reference']['source'] == 'reference bag' and res['dt_source'] == '--dt'
    # without dt in the metadata and without --dt, analysis refuses instead of guessing
    code, _out, err = run_anc(['bag', 'analyze', str(ctl), '--reference', str(ref)], capsys)
    assert code != 0 and '--dt' in err


def test_a_duplicate_conflicts_only_when_its_value_differs_from_the_sample_kept(tmp_path):
    """Index 5 four times (1.0 kept, then 2.0, 2.0, 1.0) and index 7 twice (NaN, NaN): four
    duplicates, two of them with another value than the sample kept (a re-send is the same)."""
    idx = np.array([0, 5, 5, 5, 5, 7, 7])
    vals = np.array([0.0, 1.0, 2.0, 2.0, 1.0, np.nan, np.nan])
    bag = write_bag(tmp_path / 'c', {'/plant/y': (idx, vals)},
                    custom=bagio.suite_metadata(dt=0.001))
    s = bagio.read_bag(bag).series['/plant/y']
    assert (s.duplicates, s.conflicts) == (4, 2)
    assert list(s.indices) == [0, 5, 7] and s.values[1] == 1.0


def test_info_counts_gaps_duplicates_first_wins(tmp_path, capsys):
    k = np.arange(1000)
    keep = (k < 100) | (k >= 110)           # 10 missing samples in one run
    idx = list(k[keep])
    vals = list(np.asarray(idx, dtype=float))
    # five duplicated frames arriving later with different values: the first must win
    idx += [200, 201, 202, 203, 204]
    vals += [-1.0] * 5
    bag = write_bag(tmp_path / 'g', {'/plant/y': (np.array(idx), np.array(vals))},
                    custom=bagio.suite_metadata(dt=0.001))
    code, out, err = run_anc(['bag', 'info', str(bag), '--json', str(tmp_path / 'i.json')], capsys)
    assert code == 0, err
    info = json.loads((tmp_path / 'i.json').read_text())
    row = info['topics'][0]
    assert row['topic'] == '/plant/y' and row['type'] == F64MA
    assert row['messages'] == 995 and row['samples'] == 990
    assert row['gaps'] == 10 and row['gap_runs'] == 1 and row['first_gaps'] == [[100, 109]]
    assert row['duplicates'] == 5 and row['conflicting_duplicates'] == 5
    assert row['index_first'] == 0 and row['index_last'] == 999
    span = (len(idx) - 1) * 1e-3                     # writer stamps: 1 ms apart
    assert row['rate_recording_hz'] == pytest.approx(990 / span, rel=1e-6)
    assert row['sample_time_s'] == pytest.approx(0.99)
    assert 'missing indices: 100-109' in out
    assert '5 of the duplicates carry another value' in out
    series = bagio.read_bag(bag).series['/plant/y']
    assert np.all(series.values[np.isin(series.indices, [200, 201, 202, 203, 204])] >= 0)  # first won


@pytest.mark.parametrize('msgtype', ['std_msgs/msg/Float64', 'std_msgs/msg/Float32'])
def test_foreign_scalar_float_bag_uses_message_order(tmp_path, capsys, msgtype):
    cls = TS.types[msgtype]
    n = 2000
    k = np.arange(n)
    d = np.sin(2 * np.pi * k / 50)
    y = 0.5 * d
    for name, x in (('ctl', y), ('unc', d)):
        with Writer(tmp_path / name, version=9) as w:
            c = w.add_connection('/sensor/accel', msgtype, typestore=TS)
            for i, v in enumerate(x):
                w.write(c, 5 + i, TS.serialize_cdr(cls(data=float(v)), msgtype))
    code, out, err = run_anc(['bag', 'info', str(tmp_path / 'ctl')], capsys)
    assert code == 0, err and '/sensor/accel' in out
    code, out, err = run_anc(['bag', 'analyze', str(tmp_path / 'ctl'), '--topic', 'sensor/accel',
                              '--reference', str(tmp_path / 'unc'), '--dt', '0.001',
                              '--json', str(tmp_path / 'f.json')], capsys)
    assert code == 0, err
    res = json.loads((tmp_path / 'f.json').read_text())
    assert res['attenuation_db'] == pytest.approx(20 * math.log10(2.0), abs=1e-5)
    assert res['period_samples'] == 50 and res['samples'] == n


def test_unlabelled_multiarray_samples_follow_message_order(tmp_path):
    cls = TS.types[F64MA]
    layout = TS.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    with Writer(tmp_path / 'u', version=9) as w:
        c = w.add_connection('/x', F64MA, typestore=TS)
        for i in range(10):
            w.write(c, i, TS.serialize_cdr(cls(layout=layout, data=np.arange(3.0) + 3 * i), F64MA))
    s = bagio.read_bag(tmp_path / 'u').series['/x']
    assert not s.labelled and s.samples == 30
    np.testing.assert_array_equal(s.indices, np.arange(30))
    np.testing.assert_array_equal(s.values, np.arange(30.0))


def test_missing_topic_lists_the_bags_topics(suite_bag, capsys):
    bag, _ = suite_bag
    code, _out, err = run_anc(['bag', 'analyze', str(bag), '--topic', 'str/u'], capsys)
    assert code != 0
    assert err.count('\n') == 1
    for t in ('/plant/y', '/plant/d', '/plant/u'):
        assert t in err
    assert "'str/u'" in err


def _cli_subprocess(*args):
    anc = Path(sys.executable).with_name('anc')      # the console script, as a user runs it
    return subprocess.run([str(anc), *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_truncated_storage_file_is_a_one_line_error(tmp_path, storage):
    k, d, y, _u = scenario(n=3000)
    bag = write_bag(tmp_path / 'bad', {'/plant/y': (k, y), '/plant/d': (k, d)}, storage=storage)
    store = next(p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))
    size = store.stat().st_size
    with open(store, 'r+b') as fh:
        fh.truncate(size // 2)
    proc = _cli_subprocess('bag', 'analyze', str(bag))
    assert proc.returncode != 0
    assert 'Traceback' not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(store) in lines[0]


def test_corrupt_metadata_and_missing_files_are_named(tmp_path, capsys):
    k, d, y, _u = scenario(n=500)
    bag = write_bag(tmp_path / 'b', {'/plant/y': (k, y)})
    meta = bag / 'metadata.yaml'
    good = meta.read_text()
    meta.write_text('rosbag2_bagfile_information: [unclosed\n')
    code, _out, err = run_anc(['bag', 'info', str(bag)], capsys)
    assert code != 0 and str(meta) in err and err.count('\n') == 1
    meta.write_text(good)
    store = next(bag.glob('*.mcap'))
    store.rename(bag / 'moved.bin')
    code, _out, err = run_anc(['bag', 'info', str(bag)], capsys)
    assert code != 0 and store.name in err and err.count('\n') == 1
    code, _out, err = run_anc(['bag', 'info', str(tmp_path / 'nope')], capsys)
    assert code != 0 and 'nope' in err


def test_plot_writes_labelled_figures_including_model_vs_true_plant(suite_bag, tmp_path, capsys):
    bag, (k, _d, _y, _u) = suite_bag
    # add an identified model (n=1, m=2) to a copy of the bag
    k, d, y, u = scenario()
    cls = TS.types[F64MA]
    dim = TS.types['std_msgs/msg/MultiArrayDimension']
    lay = TS.types['std_msgs/msg/MultiArrayLayout']
    model = cls(layout=lay(dim=[dim(label='k0=3999', size=3, stride=3), dim(label='n', size=1, stride=1),
                                dim(label='m', size=2, stride=2)], data_offset=0),
                data=np.array([0.9, 0.1, 0.05]))
    path = tmp_path / 'withmodel'
    with Writer(path, version=9) as w:
        for key, value in bagio.suite_metadata(dt=0.05, plant='isolator').items():
            w.set_custom_data(key, value)
        conns = {t: w.add_connection(t, F64MA, typestore=TS)
                 for t in ('/plant/y', '/plant/d', '/plant/u', '/identifier/model')}
        for i in range(k.size):
            for t, x in (('/plant/y', y), ('/plant/d', d), ('/plant/u', u)):
                w.write(conns[t], i, _frame(i, [x[i]]))
        w.write(conns['/identifier/model'], k.size, TS.serialize_cdr(model, F64MA))
    out = tmp_path / 'figs'
    code, stdout, err = run_anc(['bag', 'plot', str(path), '--out', str(out), '--json',
                                 str(tmp_path / 'p.json')], capsys)
    assert code == 0, err
    names = sorted(p.name for p in out.glob('*.png'))
    assert names == ['model_response.png', 'running_attenuation.png', 'spectrum.png', 'time_response.png']
    for p in out.glob('*.png'):
        assert p.stat().st_size > 10_000
    assert json.loads((tmp_path / 'p.json').read_text())['figures']
    # the functions are reusable with arrays: the model curve is B/A of theta
    from anc_suite.bag.plots import model_frequency_response
    h = model_frequency_response([0.9, 0.1, 0.05], 1, 2, [0.0], 0.05)
    assert h[0] == pytest.approx((0.1 + 0.05) / (1 - 0.9))


def test_plot_without_reference_still_writes_time_and_spectrum(tmp_path):
    k, _d, y, _u = scenario(n=800)
    bag = write_bag(tmp_path / 'only_y', {'/plant/y': (k, y)})
    paths = plot_bag(bag, tmp_path / 'f')
    assert sorted(p.name for p in paths) == ['spectrum.png', 'time_response.png']


def test_plot_draws_the_timing_histograms_when_the_bag_holds_the_timing_topics(tmp_path):
    k, _d, y, _u = scenario(n=800)
    rng = np.random.default_rng(3)
    late = rng.gamma(2.0, 10.0, k.size)
    lat = 40.0 + rng.gamma(2.0, 5.0, k.size)
    bag = write_bag(tmp_path / 'host', {'/plant/y': (k, y), '/plant/tick_lateness_us': (k, late),
                                        '/plant/u_latency_us': (k, lat)},
                    custom=bagio.suite_metadata(dt=1 / 3000), frame=30)
    paths = plot_bag(bag, tmp_path / 'f')
    assert 'timing_histograms.png' in [p.name for p in paths]
    assert (tmp_path / 'f' / 'timing_histograms.png').stat().st_size > 10_000
    only_one = write_bag(tmp_path / 'half', {'/plant/y': (k, y), '/plant/tick_lateness_us': (k, late)})
    assert 'timing_histograms.png' not in [p.name for p in plot_bag(only_one, tmp_path / 'g')]


def test_period_from_spectrum():
    k = np.arange(6000)
    assert period_from_spectrum(np.sin(2 * np.pi * k / 33.3)) == 33
    assert period_from_spectrum(3 + np.cos(2 * np.pi * k / 100)) == 100


def test_segmented_writer_split_bag_reads_in_anyreader(tmp_path):
    w = bagio.SegmentedBagWriter(tmp_path / 'split', storage='sqlite3',
                                 custom_data=bagio.suite_metadata(dt=0.5, plant='duct'))
    w.add_topic(bagio.TopicSpec('/plant/y', F64MA))
    w.add_topic(bagio.TopicSpec('/str/u', F64MA))
    for seg in range(3):
        for i in range(100):
            k = seg * 100 + i
            w.write('/plant/y', 10**9 + k, _frame(k, [k]))
            if i % 2 == 0:
                w.write('/str/u', 10**9 + k, _frame(k, [-k]))
        assert w.split()
    w.close()
    with AnyReader([tmp_path / 'split'], default_typestore=TS) as r:
        assert r.topics['/plant/y'].msgcount == 300 and r.topics['/str/u'].msgcount == 150
        assert sum(1 for _ in r.messages()) == 450
        assert r.duration == 299 + 1
    info = bagio.open_summary(tmp_path / 'split')
    assert info.files == ['split_0.db3', 'split_1.db3', 'split_2.db3']
    assert info.dt == 0.5 and info.plant == 'duct' and info.storage == 'sqlite3'
    assert not (tmp_path / 'split' / '.staging').exists()


def test_segmented_writer_survives_sigkill_mid_segment(tmp_path):
    """A process killed while a segment is open leaves every closed segment readable."""
    script = textwrap.dedent(f'''
        import os, signal
        from rosbags.typesys import Stores, get_typestore
        import anc_msgs_py
        from anc_suite import bag as bagio
        ts = get_typestore(Stores.ROS2_KILTED)
        w = bagio.SegmentedBagWriter({str(tmp_path / "k")!r})
        w.add_topic(bagio.TopicSpec('/plant/y', {F64MA!r}))
        for k in range(2500):
            msg = anc_msgs_py.encode_typestore(k, [k], ts)
            w.write('/plant/y', 10**9 + k, ts.serialize_cdr(msg, {F64MA!r}))
            if k % 1000 == 999:
                w.split()
        os.kill(os.getpid(), signal.SIGKILL)
    ''')
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    s = bagio.read_bag(tmp_path / 'k').series['/plant/y']
    np.testing.assert_array_equal(s.indices, np.arange(2000))      # 2 closed segments, nothing else
    with AnyReader([tmp_path / 'k'], default_typestore=TS) as r:
        assert r.message_count == 2000


def test_check_output_path_never_replaces_what_is_not_a_bag(tmp_path):
    (tmp_path / 'precious').mkdir()
    (tmp_path / 'precious' / 'thesis.tex').write_text('x')
    with pytest.raises(ValueError, match='exists'):
        bagio.check_output_path(tmp_path / 'precious')
    with pytest.raises(ValueError, match='not a rosbag2 bag'):
        bagio.check_output_path(tmp_path / 'precious', overwrite=True)
    assert (tmp_path / 'precious' / 'thesis.tex').exists()
    bag = write_bag(tmp_path / 'old', {'/plant/y': (np.arange(5), np.zeros(5))})
    with pytest.raises(ValueError, match='refusing'):
        bagio.SegmentedBagWriter(bag)
    w = bagio.SegmentedBagWriter(bag, overwrite=True)
    w.close()
    assert bagio.open_summary(bag).message_count == 0
    for bad in ('', 'a b', '$(rm -rf x)', 'x;y'):
        with pytest.raises(ValueError, match='output'):
            bagio.check_output_path(tmp_path / bad if bad else bad)
    assert not os.path.exists(tmp_path / 'a b')


def test_missing_parents_are_created_but_never_through_a_file(tmp_path):
    nested = tmp_path / 'bags' / 'today' / 'swap'
    assert bagio.check_output_path(nested) == nested
    assert not (tmp_path / 'bags').exists()          # checking creates nothing
    bagio.SegmentedBagWriter(nested).close()
    assert bagio.open_summary(nested).message_count == 0
    (tmp_path / 'file').write_text('x')
    with pytest.raises(ValueError, match='is not a directory'):
        bagio.check_output_path(tmp_path / 'file' / 'sub' / 'bag')


def test_an_unwritable_place_is_refused(tmp_path):
    locked = tmp_path / 'locked'
    locked.mkdir(mode=0o555)
    if os.access(locked, os.W_OK):                   # root writes anywhere: nothing to refuse
        pytest.skip('running as root: a read-only directory is writable')
    with pytest.raises(ValueError, match='not writable'):
        bagio.check_output_path(locked / 'new' / 'bag')


def test_analyze_api_equals_cli(suite_bag, tmp_path, capsys):
    bag, _ = suite_bag
    api = analyze_bag(bag)
    code, _out, _err = run_anc(['bag', 'analyze', str(bag), '--json', str(tmp_path / 'c.json')], capsys)
    assert code == 0
    assert json.loads((tmp_path / 'c.json').read_text())['attenuation_db'] == api['attenuation_db']


def _content(path):
    """What a reader sees in a bag (directory or storage file): connections (topic, type,
    message definition, serialization and offered QoS), messages in order, times and count."""
    with AnyReader([Path(path)], default_typestore=TS) as r:
        conns = sorted((c.topic, c.msgtype, c.msgdef.data, c.ext) for c in r.connections)
        msgs = [(c.topic, ts, bytes(raw)) for c, ts, raw in r.messages()]
        return conns, msgs, (r.start_time, r.end_time, r.message_count)


def _embedded_metadata(store: Path) -> dict:
    """The rosbag2 metadata a storage file carries (mcap: the 'rosbag2' metadata record;
    sqlite3: the metadata table), parsed."""
    import yaml
    if store.suffix == '.mcap':
        from mcap.reader import make_reader
        with open(store, 'rb') as fh:
            texts = [m.metadata['serialized_metadata'] for m in make_reader(fh).iter_metadata()
                     if m.name == 'rosbag2']
    else:
        import sqlite3
        with sqlite3.connect(store) as c:
            texts = [row[0] for row in c.execute('SELECT metadata FROM metadata')]
    assert len(texts) == 1
    return yaml.safe_load(texts[0])


def _mcap_check(store: Path) -> int:
    """Read a file with the mcap package's own reader, checking every CRC and the summary;
    returns its number of chunks."""
    from mcap.reader import make_reader
    with open(store, 'rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        messages = sum(1 for _ in reader.iter_messages())
    assert summary.statistics.message_count == messages
    assert all(ch.message_encoding == 'cdr' for ch in summary.channels.values())
    assert all(sc.encoding == 'ros2msg' for sc in summary.schemas.values())
    return len(summary.chunk_indexes)


def _sqlite_tables(store: Path) -> dict:
    import sqlite3
    with sqlite3.connect(store) as c:
        return {'messages': sorted(c.execute('SELECT topic_id, timestamp, data FROM messages')),
                'topics': [row[:4] + row[5:] for row in c.execute('SELECT * FROM topics')],
                'definitions': list(c.execute('SELECT * FROM message_definitions')),
                'schema': list(c.execute('SELECT * FROM schema'))}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_batched_write_equals_rosbags_public_writer(tmp_path, storage):
    """SegmentedBagWriter writes segments with the mcap package's record classes (or Python's
    sqlite3) in batches; what any reader sees must be what rosbags' own Writer.write produces message by
    message: connections, every message in order, times, the metadata the file embeds (mcap:
    several 1 MiB chunks, every CRC checked by the mcap package's reader; sqlite3: the same rows).
    The mcap bytes differ (library name, record order of the summary), so content is compared."""
    rng = np.random.default_rng(5)
    topics = ['/plant/y', '/plant/u']
    msgs = []
    for k in range(40000):
        t = topics[k % 2]
        stamp = 10**9 + 1000 * k + int(rng.integers(0, 5000))
        msgs.append((t, stamp, bytes(_frame(k, rng.standard_normal(3)))))
    plan = []                                    # uneven batches per topic, like the recorder's drain
    pos = 0
    while pos < len(msgs):
        step = int(rng.integers(1, 700))
        block = msgs[pos:pos + step]
        for t in topics:
            plan.append((t, [(ts, raw) for tt, ts, raw in block if tt == t]))
        pos += step
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    ref_dir = tmp_path / 'ref' / 'seg_0'
    (tmp_path / 'ref').mkdir()
    with Writer(ref_dir, version=9, storage_plugin=plugin) as w:
        conns = {t: w.add_connection(t, F64MA, typestore=TS) for t in topics}
        for t, items in plan:
            for ts, raw in items:
                w.write(conns[t], ts, raw)
    (tmp_path / 'new').mkdir()
    sw = bagio.SegmentedBagWriter(tmp_path / 'new' / 'seg', storage=storage)
    for t in topics:
        sw.add_topic(bagio.TopicSpec(t, F64MA))
    for t, items in plan:
        sw.write_batch(t, items)
    sw.close()
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    new_file = tmp_path / 'new' / 'seg' / f'seg_0{suffix}'
    ref_file = ref_dir / f'seg_0{suffix}'
    assert _content(new_file) == _content(ref_file)
    assert _content(tmp_path / 'new' / 'seg') == _content(ref_dir)
    assert _embedded_metadata(new_file) == _embedded_metadata(ref_file)
    if storage == 'mcap':
        assert _mcap_check(new_file) > 1
    else:
        assert _sqlite_tables(new_file) == _sqlite_tables(ref_file)
    got = sorted(m for m in _content(tmp_path / 'new' / 'seg')[1])
    assert got == sorted(msgs)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.parametrize('bag_name', ['seg', 'iso-str_2026.run+1', '1abc'])
def test_every_segment_equals_rosbags_public_writer(tmp_path, bag_name, storage):
    """Every segment file holds what rosbags' own Writer (add_connection, write, close) produces
    for that segment's messages — connections with their offered QoS profiles, messages, times
    and the embedded metadata with its counts and custom data — with several topics, counts and
    times that differ per segment (a topic empty in one); the whole bag reads as their union."""
    from anc_suite.nodes.recorder import _to_rosbags_qos

    qos = (_to_rosbags_qos(anc_msgs_py.sample_qos()), _to_rosbags_qos(anc_msgs_py.model_qos()))
    topics = ['/ns/plant/y', '/ns/plant/u', '/ns/identifier/model']
    rng = np.random.default_rng(8)
    plans = []
    ts = 1_700_000_000_000_000_000
    for seg in range(4):
        plan = []
        for i, t in enumerate(topics):
            if seg == 2 and i == 1:
                continue                       # no message of this topic in this segment
            count = int(rng.integers(1, 60)) * (10 ** seg if i == 0 else 1)
            items = [(ts + int(rng.integers(0, 10**9)), bytes(_frame(k, rng.standard_normal(i + 1))))
                     for k in range(count)]
            plan.append((t, items))
        ts += 10**10
        plans.append(plan)
    custom = bagio.suite_metadata(dt=0.05, plant='isolator')
    (tmp_path / 'new').mkdir()
    sw = bagio.SegmentedBagWriter(tmp_path / 'new' / bag_name, storage=storage, custom_data=custom)
    for t in topics:
        sw.add_topic(bagio.TopicSpec(t, F64MA, qos))
    for plan in plans:
        for t, items in plan:
            sw.write_batch(t, items)
        assert sw.split()
    sw.close()
    (tmp_path / 'ref').mkdir()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    everything = []
    for seg, plan in enumerate(plans):
        name = f'{bag_name}_{seg}'
        with Writer(tmp_path / 'ref' / name, version=9, storage_plugin=plugin) as w:
            for key, value in custom.items():
                w.set_custom_data(key, value)
            conns = {t: w.add_connection(t, F64MA, typestore=TS, serialization_format='cdr',
                                         offered_qos_profiles=list(qos)) for t in topics}
            for t, items in plan:
                for stamp, raw in items:
                    w.write(conns[t], stamp, raw)
        new = tmp_path / 'new' / bag_name / f'{name}{suffix}'
        ref = tmp_path / 'ref' / name / f'{name}{suffix}'
        assert _content(new) == _content(ref), seg
        assert _embedded_metadata(new) == _embedded_metadata(ref), seg
        everything += _content(ref)[1]
        if storage == 'mcap':
            _mcap_check(new)
    conns, msgs, _times = _content(tmp_path / 'new' / bag_name)
    assert sorted(msgs) == sorted(everything)
    assert {c[0]: c[3].offered_qos_profiles for c in conns} == {t: list(qos) for t in topics}


def _interleaved(topics, n, seed):
    """n messages cycling through ``topics`` with strictly increasing stamps, cut into uneven
    per-topic batches (like the recorder's drain): (messages, [(topic, items)])."""
    rng = np.random.default_rng(seed)
    msgs = [(topics[k % len(topics)], 10**18 + 1000 * k, bytes(_frame(k, rng.standard_normal(1 + k % 4))))
            for k in range(n)]
    plan, pos = [], 0
    while pos < n:
        step = int(rng.integers(1, 300))
        block = msgs[pos:pos + step]
        plan += [(t, [(ts, raw) for tt, ts, raw in block if tt == t]) for t in topics]
        pos += step
    return msgs, [(t, items) for t, items in plan if items]


def test_multi_chunk_segment_reads_back_with_the_mcap_reader(tmp_path):
    """A segment of several 1 MiB chunks with interleaved topics: the mcap package's reader
    returns every message once, in order, with its channel, times and data; the summary's
    statistics count them; the chunk indexes and message indexes point at them; every CRC
    (chunks, summary) holds; rosbags' AnyReader reads the same messages."""
    import io
    import zlib

    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Footer, Message, MessageIndex
    from mcap.stream_reader import StreamReader, breakup_chunk

    topics = ['/plant/y', '/plant/u', '/str/u']
    msgs, plan = _interleaved(topics, 30000, seed=11)
    sw = bagio.SegmentedBagWriter(tmp_path / 'seg', fsync=False)
    for t in topics:
        sw.add_topic(bagio.TopicSpec(t, F64MA))
    for t, items in plan:
        sw.write_batch(t, items)
    sw.close()
    store = tmp_path / 'seg' / 'seg_0.mcap'
    with open(store, 'rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        got = [(ch.topic, m.log_time, m.publish_time, m.data) for _s, ch, m in reader.iter_messages()]
        summary = reader.get_summary()
    assert got == [(t, ts, ts, raw) for t, ts, raw in msgs]
    stats, chunks = summary.statistics, summary.chunk_indexes
    ids = {ch.topic: i for i, ch in summary.channels.items()}
    assert stats.message_count == len(msgs) and len(chunks) == stats.chunk_count >= 3
    assert stats.channel_message_counts == {ids[t]: len(msgs[i::3]) for i, t in enumerate(topics)}
    assert (stats.message_start_time, stats.message_end_time) == (msgs[0][1], msgs[-1][1])
    assert (stats.channel_count, stats.schema_count, stats.metadata_count) == (3, 1, 1)
    data = store.read_bytes()
    seen = []
    for ci in chunks:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[ci.chunk_start_offset + 9:])))
        stamps = [r.log_time for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        assert (ci.message_start_time, ci.message_end_time) == (min(stamps), max(stamps))
        assert ci.chunk_length == 9 + 8 * 3 + 4 + 4 + 8 + ci.uncompressed_size
        indexed = []
        for channel, offset in ci.message_index_offsets.items():
            index = next(StreamReader(io.BytesIO(data[offset:]), skip_magic=True).records)
            assert isinstance(index, MessageIndex)
            assert index.channel_id == channel
            for stamp, at in index.records:       # each entry points at its message in the chunk
                assert chunk.data[at] == 0x05
                assert int.from_bytes(chunk.data[at + 15:at + 23], 'little') == stamp
                assert int.from_bytes(chunk.data[at + 9:at + 11], 'little') == channel
                indexed.append(stamp)
        assert sorted(indexed) == sorted(stamps)
        seen += stamps
    assert seen == [ts for _t, items in plan for ts, _r in items]   # each once, in write order
    footer = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)[-1]
    assert isinstance(footer, Footer)            # the mcap reader does not check the summary CRC
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start:-8 - 4])
    _conns, messages, _times = _content(tmp_path / 'seg')
    assert messages == [(t, ts, raw) for t, ts, raw in msgs]


def test_mcap_segment_bytes_equal_the_mcap_writers(tmp_path):
    """The segment file is byte for byte what the mcap package's own Writer (uncompressed,
    its default 1 MiB chunks, same library name) writes for the same calls: schemas and channels
    (one added mid-segment), messages, the rosbag2 metadata record, summary and footer."""
    from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
    from mcap.writer import Writer as McapWriter

    from anc_suite.bag import writer as bagwriter

    specs = [bagio.TopicSpec('/plant/y', F64MA), bagio.TopicSpec('/plant/u', F64MA),
             bagio.TopicSpec('/ctl/f', 'std_msgs/msg/Float64')]
    topics = [bagwriter._Topic.derive(spec, TS) for spec in specs]
    msgs, plan = _interleaved([spec.name for spec in specs[:2]], 25000, seed=4)
    f64 = TS.types['std_msgs/msg/Float64']
    late = [(10**18 + 7 + k, bytes(TS.serialize_cdr(f64(data=k), f64.__msgtype__))) for k in range(500)]
    half = len(plan) // 2
    plan = plan[:half] + [('/ctl/f', late)] + plan[half:]
    info = {'version': 9, 'message_count': len(msgs) + len(late)}
    seg = bagwriter._McapSegment(tmp_path / 'mine')
    ref = open(tmp_path / 'ref.mcap', 'wb')
    mw = McapWriter(ref, compression=CompressionType.NONE)
    mw.start(profile='ros2', library=f'anc_suite, {LIBRARY_IDENTIFIER}')
    ids, schemas = {}, {}
    for pos, (topic, items) in enumerate(plan):
        new = topics[:2] if pos == 0 else [topics[2]] if topic == '/ctl/f' else []
        for t in new:                         # the third topic joins in the middle
            ids[t.spec.name] = seg.add_topic(t)
            if t.spec.msgtype not in schemas:
                schemas[t.spec.msgtype] = mw.register_schema(t.spec.msgtype, t.encoding, t.msgdef.encode())
            assert ids[t.spec.name] == mw.register_channel(
                t.spec.name, 'cdr', schemas[t.spec.msgtype],
                {'offered_qos_profiles': t.qos_yaml, 'topic_type_hash': t.rihs01})
        seg.write_batch(ids[topic], items)
        for stamp, data in items:
            mw.add_message(ids[topic], stamp, data, stamp)
    seg.close(info)
    mw.add_metadata('rosbag2', {'serialized_metadata': bagwriter._metadata_text(info)})
    mw.finish()
    ref.close()
    assert _mcap_check(seg.file) >= 3
    assert seg.file.read_bytes() == (tmp_path / 'ref.mcap').read_bytes()


def test_a_writer_package_of_another_version_is_a_clear_error(tmp_path, monkeypatch):
    """No silent fallback: a package the storage is written with that is missing or of a version
    outside the tested range stops the writer before it creates anything, naming the version."""
    from anc_suite.bag import writer as bagwriter  # the module (the package lacks its _names)

    versions = {'mcap': '1.5.0', 'rosbags': '0.11.9'}
    monkeypatch.setattr(bagwriter, '_installed_version', versions.get)
    with pytest.raises(bagio.BagError, match=r'writing mcap bags needs mcap>=1\.6,<2\.0 '
                                             r'\(found mcap 1\.5\.0\).*requirements\.txt'):
        bagio.SegmentedBagWriter(tmp_path / 'a')
    bagio.SegmentedBagWriter(tmp_path / 'b', storage='sqlite3').close()   # needs no mcap
    versions.update(mcap='2.1')
    with pytest.raises(bagio.BagError, match=r'found mcap 2\.1'):
        bagio.SegmentedBagWriter(tmp_path / 'c')
    versions.update(mcap='1.6.0', rosbags=None)
    for storage in bagio.STORAGES:
        with pytest.raises(bagio.BagError, match=r'needs rosbags>=0\.11,<0\.12 \(it is not installed\)'):
            bagio.SegmentedBagWriter(tmp_path / 'c', storage=storage)
    versions.update(rosbags='0.11.10', mcap='1.6.0')
    bagio.SegmentedBagWriter(tmp_path / 'd').close()
    # the right version number but not the public names this module uses: refused as well
    monkeypatch.setitem(bagwriter._PUBLIC_NAMES, 'mcap', (('mcap.records', ('Chunk', 'NoSuchName')),))
    with pytest.raises(bagio.BagError, match=r'mcap 1\.6\.0 is installed but lacks NoSuchName'):
        bagio.SegmentedBagWriter(tmp_path / 'e')
    assert not any((tmp_path / name).exists() for name in 'ace')


def test_analyze_takes_dt_and_period_from_the_recorders_metadata(tmp_path):
    k, d, y, _u = scenario(n=2000, period=40)
    bag = write_bag(tmp_path / 'm', {'/plant/y': (k, y), '/plant/d': (k, d)},
                    custom=bagio.suite_metadata(dt=0.01, period_samples=50))
    res = analyze_bag(bag)
    assert res['period_samples'] == 50 and res['period_source'] == 'bag metadata'
    assert res['pp_initial'] == pytest.approx(np.ptp(y[:50]))
    assert res['dt'] == 0.01
    res = analyze_bag(bag, period_samples=40)
    assert res['period_samples'] == 40 and res['pp_final'] == pytest.approx(np.ptp(y[-40:]))


def test_info_shows_the_samples_the_plant_held(tmp_path):
    """plant/u = 0 where no controller's u was applied (timed out) is reported as held; a u = 0
    the controller itself sent is not."""
    k = np.arange(20)
    u = np.linspace(1.0, 2.0, 20)
    u[5:8] = 0.0                     # held: the STR's u for 5-7 is missing or different
    u[12] = 0.0                      # the STR sent 0 itself
    str_k = np.array([i for i in k if i not in (5, 6)])
    str_u = np.where(str_k == 7, 3.0, np.where(str_k == 12, 0.0, u[str_k]))
    bag = write_bag(tmp_path / 'held', {'/plant/u': (k, u), '/str/u': (str_k, str_u)})
    row = {r['topic']: r for r in bag_info(bag)['topics']}['/plant/u']
    assert row['held'] == 3 and row['first_held'] == [[5, 7]]
    # a recorder that joined str/u late knows nothing of the samples before: none judged held
    late = write_bag(tmp_path / 'late', {'/plant/u': (k, np.where(k < 3, 0.0, u)),
                                         '/str/u': (str_k[str_k >= 3], str_u[str_k >= 3])})
    row = {r['topic']: r for r in bag_info(late)['topics']}['/plant/u']
    assert row['held'] == 3 and row['first_held'] == [[5, 7]]
    assert 'held' not in {r['topic']: r for r in bag_info(bag)['topics']}['/str/u']


def test_info_compares_the_disturbance_estimate_with_plant_d(tmp_path, capsys):
    """pdc/d_hat (in frames) is judged against plant/d over the last 10 % of their common
    indices: an estimate with a known error gives that error in dB."""
    k = np.arange(1000)
    d = np.sin(0.1 * k)
    err = 0.1 * np.cos(0.37 * k)                  # rms 0.1/√2 against rms(d) ≈ 1/√2: −20 dB
    bag = write_bag(tmp_path / 'dhat', {'/plant/d': (k, d), '/pdc/d_hat': (k[5:], (d + err)[5:])},
                    frame=50)
    row = {r['topic']: r for r in bag_info(bag)['topics']}['/pdc/d_hat']
    e = row['vs_plant_d']
    assert e['compared'] == 100
    want = 20 * np.log10(np.sqrt(np.mean(err[-100:] ** 2)) / np.sqrt(np.mean(d[-100:] ** 2)))
    assert e['error_db'] == pytest.approx(want, abs=1e-9) and -21.0 < e['error_db'] < -19.0
    code, out, _ = run_anc(['bag', 'info', str(bag)], capsys)
    assert code == 0 and 'vs plant/d over the last 100 samples: error -20.' in out
    # without plant/d nothing is claimed
    alone = write_bag(tmp_path / 'alone', {'/pdc/d_hat': (k, d)})
    assert 'vs_plant_d' not in {r['topic']: r for r in bag_info(alone)['topics']}['/pdc/d_hat']


def test_info_flags_a_late_start_as_loudly_as_a_gap(tmp_path, capsys):
    k = np.arange(500, 1000)
    bag = write_bag(tmp_path / 'late', {'/plant/y': (k, np.sin(k / 7.0)),
                                        '/plant/u': (np.arange(1000), np.zeros(1000))})
    code, out, _ = run_anc(['bag', 'info', str(bag)], capsys)
    assert code == 0
    assert 'LATE START: missing indices 0-499 (the bag begins at k=500' in out, out
    assert out.count('LATE START') == 1            # plant/u begins at 0: not flagged
    info = analysis.bag_info(bag)
    rows = {r['topic']: r for r in info['topics']}
    assert rows['/plant/y']['late_start'] == 500 and rows['/plant/u'].get('late_start') is None


def test_the_spectrum_compares_the_reference_with_the_last_controllers_tail(tmp_path):
    """A swap PDC → STR at k = 600: the after-curve is the STR's second half of its drive."""
    n, swap = 2000, 600
    k = np.arange(n)
    rng = np.random.default_rng(1)
    pdc, strc = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    applied = np.where(k < swap, pdc, strc)
    bag = write_bag(tmp_path / 'swap', {'/plant/y': (k, rng.standard_normal(n)),
                                        '/plant/d': (k, np.sin(k / 9.0)),
                                        '/plant/u': (k, applied), '/pdc/u': (k, pdc),
                                        '/str/u': (k, strc)})
    data, _name, others = analysis._load(bag, 'plant/y', extra=('plant/u', *analysis.CONTROL_TOPICS))
    assert analysis.driven_span(data, others) == ('str/u', swap, n - 1)
    paths = analysis.plot_bag(bag, tmp_path / 'figs', dt=0.01)
    assert (tmp_path / 'figs' / 'spectrum.png') in paths
