"""anc_msgs_py: exact frame round trips, rejection of malformed messages, and bag round trips."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import anc_msgs_py as am

floats = st.floats(allow_nan=False, allow_infinity=True, width=64)


class TestFrameRoundTrip:
    @given(k0=st.integers(0, 2**53 - 1), values=st.lists(floats, max_size=50))
    @settings(max_examples=200, deadline=None)
    def test_exact(self, k0, values):
        k, out = am.decode(am.encode(k0, values))
        assert k == k0
        assert out.dtype == np.float64
        np.testing.assert_array_equal(out, np.asarray(values, dtype=np.float64))

    def test_nan_survives_bitwise(self):
        k, out = am.decode(am.encode(3, [np.nan, -0.0]))
        assert np.isnan(out[0]) and np.signbit(out[1])

    def test_largest_exact_index_and_beyond(self):
        for k0 in (2**53 - 1, 2**53 + 1, am.MAX_INDEX):
            assert am.decode(am.encode(k0, [1.0]))[0] == k0

    def test_empty_and_long_frames(self):
        assert am.decode(am.encode(7, []))[1].size == 0
        long = np.random.default_rng(1).normal(size=100_000)
        k, out = am.decode(am.encode(11, long))
        assert k == 11
        np.testing.assert_array_equal(out, long)

    def test_scalar_is_frame_of_one(self):
        assert am.decode(am.encode(0, 2.5))[1].tolist() == [2.5]

    @pytest.mark.parametrize('k0', [-1, 1.5, '3', True, am.MAX_INDEX + 1])
    def test_bad_index_rejected(self, k0):
        with pytest.raises(ValueError, match='k0'):
            am.encode(k0, [1.0])

    def test_bad_values_rejected(self):
        with pytest.raises(ValueError, match='one-dimensional'):
            am.encode(0, np.zeros((2, 2)))


class TestMalformedMessages:
    def _msg(self, label='k0=5', size=2, data=(1.0, 2.0), offset=0, extra_dims=0):
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension
        msg = Float64MultiArray()
        msg.layout.data_offset = offset
        msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size)]
        msg.layout.dim += [MultiArrayDimension(label='x', size=1, stride=1)] * extra_dims
        msg.data = list(data)
        return msg

    def test_good(self):
        assert am.decode(self._msg())[0] == 5

    @pytest.mark.parametrize('kwargs,match', [
        ({'label': 'k=5'}, 'label'),
        ({'label': 'k0=-5'}, 'label'),
        ({'label': 'k0=05'}, 'label'),
        ({'label': ''}, 'label'),
        ({'size': 3}, 'size'),
        ({'offset': 1}, 'data_offset'),
        ({'extra_dims': 1}, 'one layout dimension'),
    ])
    def test_rejected(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            am.decode(self._msg(**kwargs))

    def test_no_dims(self):
        from std_msgs.msg import Float64MultiArray
        with pytest.raises(ValueError, match='no layout dimension'):
            am.decode(Float64MultiArray())

    def test_wrong_type(self):
        from std_msgs.msg import Float64
        with pytest.raises(ValueError, match='not a Float64MultiArray'):
            am.decode(Float64(data=1.0))


class TestModelFrames:
    def test_round_trip(self):
        theta = np.arange(5, dtype=float) / 7
        frame = am.decode_model(am.encode_model(42, 2, 3, theta))
        assert (frame.k, frame.n, frame.m) == (42, 2, 3)
        np.testing.assert_array_equal(frame.theta, theta)

    def test_inconsistent_orders(self):
        with pytest.raises(ValueError, match='n'):
            am.encode_model(0, 2, 2, np.zeros(5))
        msg = am.encode_model(0, 2, 3, np.zeros(5))
        msg.layout.dim[1].size = 3
        with pytest.raises(ValueError, match='does not match'):
            am.decode_model(msg)

    def test_sample_frame_is_not_a_model(self):
        with pytest.raises(ValueError, match='model frame'):
            am.decode_model(am.encode(0, [1.0, 2.0]))


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_bag_round_trip(tmp_path, storage):
    """Frames written with rosbags' stock Kilted typestore read back exactly through AnyReader."""
    typestore = get_typestore(Stores.ROS2_KILTED)
    rng = np.random.default_rng(3)
    frames = [(k * 8, rng.normal(size=8)) for k in range(50)] + [(2**53 - 1, np.array([np.inf]))]
    path = tmp_path / 'bag'
    with Writer(path, version=9, storage_plugin=storage) as writer:
        conn = writer.add_connection('/plant/y', am.MSG_TYPE, typestore=typestore)
        for i, (k0, vals) in enumerate(frames):
            msg = am.encode_typestore(k0, vals, typestore)
            writer.write(conn, i * 1000, typestore.serialize_cdr(msg, am.MSG_TYPE))
    got = []
    with AnyReader([path], default_typestore=typestore) as reader:
        assert [c.topic for c in reader.connections] == ['/plant/y']
        for conn, _t, raw in reader.messages():
            got.append(am.decode(reader.deserialize(raw, conn.msgtype)))
    assert len(got) == len(frames)
    for (k_in, v_in), (k_out, v_out) in zip(frames, got, strict=True):
        assert k_in == k_out
        np.testing.assert_array_equal(v_in, v_out)


def test_rclpy_serialized_message_decodes_with_rosbags():
    """A message serialized by rclpy (what the recorder stores) deserializes in rosbags."""
    from rclpy.serialization import serialize_message
    typestore = get_typestore(Stores.ROS2_KILTED)
    raw = serialize_message(am.encode(123, [1.0, -2.0, 3.5]))
    k, vals = am.decode(typestore.deserialize_cdr(raw, am.MSG_TYPE))
    assert k == 123 and vals.tolist() == [1.0, -2.0, 3.5]
