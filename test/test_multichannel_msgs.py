"""Multichannel frames (channels × samples Float64MultiArray) and the single-channel ones."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from anc_msgs_py import codec, encode, encode_bytes

#: encode_bytes(123456789012, [1.5, -2.25, 3.0]) of the codec before multichannel frames existed
SINGLE_FRAME_HEX = ('0001000001000000100000006b303d3132333435363738393031320003000000030000000000'
                    '000003000000000000000000f83f00000000000002c00000000000000840')


def test_single_channel_frames_are_byte_identical():
    assert encode_bytes(123456789012, [1.5, -2.25, 3.0]).hex() == SINGLE_FRAME_HEX


@settings(max_examples=60, deadline=None)
@given(k0=st.integers(0, 2**63 - 1),
       values=arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(0, 9)),
                     elements=st.floats(allow_nan=False, allow_infinity=False)))
def test_bytes_round_trip(k0, values):
    buf = codec.encode_channels_bytes(k0, values)
    k, got = codec.decode_channels_bytes(buf)
    assert k == k0 and got.shape == values.shape
    np.testing.assert_array_equal(got, values)


def test_layout_is_channels_then_samples():
    from anc_msgs_py import cdr

    v = np.arange(12.0).reshape(3, 4)
    dims, offset, data = cdr.deserialize(codec.encode_channels_bytes(7, v))
    assert dims == [('k0=7', 3, 12), ('samples', 4, 4)] and offset == 0
    np.testing.assert_array_equal(data, v.ravel())      # channel 0's samples first


def test_rclpy_and_rosbags_messages_round_trip():
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    v = np.random.default_rng(0).standard_normal((4, 5))
    msg = codec.encode_channels(42, v)
    assert [d.label for d in msg.layout.dim] == ['k0=42', 'samples']
    k, got = codec.decode_channels(msg)
    assert k == 42
    np.testing.assert_array_equal(got, v)
    k1, got1 = codec.decode_channels_bytes(serialize_message(msg))    # rclpy's own CDR
    assert k1 == 42
    np.testing.assert_array_equal(got1, v)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    rb = codec.encode_channels_typestore(42, v, ts)
    raw = ts.serialize_cdr(rb, 'std_msgs/msg/Float64MultiArray')
    k2, got2 = codec.decode_channels_bytes(bytes(raw))
    assert k2 == 42
    np.testing.assert_array_equal(got2, v)


def test_a_single_channel_frame_decodes_as_one_row():
    k, got = codec.decode_channels_bytes(encode_bytes(3, [1.0, 2.0]))
    assert k == 3 and got.shape == (1, 2)
    k, got = codec.decode_channels(encode(3, [1.0, 2.0]))
    assert got.tolist() == [[1.0, 2.0]]


def test_malformed_multichannel_frames_are_refused():
    from anc_msgs_py import cdr

    bad = cdr.serialize([('k0=1', 2, 6), ('samples', 4, 4)], np.zeros(6))
    with pytest.raises(ValueError, match='does not match'):
        codec.decode_channels_bytes(bad)
    bad = cdr.serialize([('k0=1', 2, 6), ('time', 3, 3)], np.zeros(6))
    with pytest.raises(ValueError, match='samples'):
        codec.decode_channels_bytes(bad)
    with pytest.raises(ValueError, match='two-dimensional'):
        codec.encode_channels_bytes(0, [1.0, 2.0])
    with pytest.raises(ValueError, match='does not match'):      # not a single-channel frame
        codec.decode(codec.encode_channels(0, np.zeros((2, 2))))


def _write_channels_bag(path, streams, frame=50):
    """streams: {topic: (N, C) values from index 0}, written as multichannel frames."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_KILTED)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, 'std_msgs/msg/Float64MultiArray', typestore=ts)
                 for t in streams}
        n = max(v.shape[0] for v in streams.values())
        for pos in range(0, n, frame):
            for topic, v in streams.items():
                msg = codec.encode_channels_typestore(pos, v[pos:pos + frame].T, ts)
                w.write(conns[topic], 10**9 + pos * 10**6,
                        ts.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray'))
    return path


def test_bag_analysis_per_channel(tmp_path):
    """Four sensors attenuated by 10, 20, 30 and 40 dB: each read back, and the overall figure
    is the ratio of the summed powers."""
    from anc_suite.bag.analysis import analyze_channels, channels_info

    n = 2000
    k = np.arange(n)
    d = np.stack([np.sin(2 * np.pi * k / 40 + j) for j in range(4)], axis=1)
    gains = 10.0 ** (-np.array([10.0, 20.0, 30.0, 40.0]) / 20.0)
    y = d * gains
    bag = _write_channels_bag(tmp_path / 'run', {'/plant/y': y, '/plant/d': d})
    res = analyze_channels(bag)
    assert res['channels'] == 4 and res['aligned_samples'] == n
    np.testing.assert_allclose(res['attenuation_db'], [10.0, 20.0, 30.0, 40.0], atol=1e-9)
    tail = slice(n - 200, n)
    want = 10 * np.log10(np.sum(d[tail] ** 2) / np.sum(y[tail] ** 2))
    assert res['attenuation_overall_db'] == pytest.approx(want, abs=1e-9)
    info = channels_info(bag, 'plant/y')
    assert info['channels'] == 4 and info['samples'] == n and info['gaps'] == 0
    np.testing.assert_allclose(info['rms'], gains / np.sqrt(2), rtol=1e-2)


def test_anc_bag_analyze_channels_command(tmp_path, capsys):
    from anc_suite import cli

    n = 1000
    k = np.arange(n)
    d = np.stack([np.sin(2 * np.pi * k / 25), np.cos(2 * np.pi * k / 25)], axis=1)
    bag = _write_channels_bag(tmp_path / 'run', {'/plant/y': d * [0.1, 0.01], '/plant/d': d})
    assert cli.main(['bag', 'analyze', str(bag), '--channels']) == 0
    out = capsys.readouterr().out
    assert 'channel 0: attenuation 20.00 dB' in out and 'channel 1: attenuation 40.00 dB' in out
    assert cli.main(['bag', 'info', str(bag), '--channels', '--topic', 'plant/d']) == 0
    assert '2 channels × 1000 samples' in capsys.readouterr().out
    assert cli.main(['bag', 'plot', str(bag), '--channels']) != 0
    assert 'anc bag plot needs --out DIR' in capsys.readouterr().err
    assert cli.main(['bag', 'plot', str(bag), '--channels', '--out', str(tmp_path / 'f')]) == 0
    assert (tmp_path / 'f' / 'channel_attenuation.png').is_file()
    assert 'channel_attenuation.png' in capsys.readouterr().out
