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


# --------------------------------------------------------------------------------------------
# anc_msgs_py.cdr: the one CDR module of the codec, the nodes and the bag reader

TS = get_typestore(Stores.ROS2_KILTED)
labels = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'), max_size=12)
uint32 = st.integers(0, 2**32 - 1)
layouts = st.lists(st.tuples(labels, uint32, uint32), max_size=4)


def _rosbags_msg(dims, data, offset=0):
    dim = TS.types['std_msgs/msg/MultiArrayDimension']
    layout = TS.types['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label=a, size=b, stride=c) for a, b, c in dims], data_offset=offset)
    return TS.types[am.MSG_TYPE](layout=layout, data=np.asarray(data, dtype=np.float64))


def _rclpy_msg(dims, data, offset=0):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    msg = Float64MultiArray()
    msg.layout.data_offset = offset
    msg.layout.dim = [MultiArrayDimension(label=a, size=b, stride=c) for a, b, c in dims]
    msg.data = [float(x) for x in data]
    return msg


def _zero_padding(buf: bytes) -> bytes:
    """rclpy's serialize_message leaves whatever was in memory in the alignment padding: zero it
    (walking the layout independently of anc_msgs_py.cdr)."""
    import struct
    b = bytearray(buf)

    def align(off, n):
        end = off + (-(off - 4)) % n
        b[off:end] = bytes(end - off)
        return end
    off = 8
    for _ in range(struct.unpack_from('<I', b, 4)[0]):
        off = align(off, 4)
        off = align(off + 4 + struct.unpack_from('<I', b, off)[0], 4) + 8
    off = align(off, 4) + 4
    align(off + 4, 8)          # Fast CDR aligns an empty float64 sequence too (trailing padding)
    return bytes(b)


def _same_as_rclpy(raw: bytes, rclpy_raw: bytes, count: int) -> bool:
    """Our bytes equal rclpy's, padding zeroed; for an empty data sequence rclpy may add the
    alignment padding of its (absent) first value at the end, which readers ignore."""
    ref = _zero_padding(rclpy_raw)
    padded = count == 0 and len(ref) - len(raw) in range(8)
    return ref == raw or (padded and ref == raw.ljust(len(ref), b'\0'))


class TestCdr:
    @given(dims=layouts, data=st.lists(floats, max_size=9), offset=uint32)
    @settings(max_examples=300, deadline=None)
    def test_serialize_equals_rosbags_and_round_trips_both_byte_orders(self, dims, data, offset):
        msg = _rosbags_msg(dims, data, offset)
        raw = am.cdr.serialize(dims, data, offset)
        assert raw == bytes(TS.serialize_cdr(msg, am.MSG_TYPE))
        for buf in (raw, bytes(TS.serialize_cdr(msg, am.MSG_TYPE, little_endian=False))):
            got_dims, got_offset, got = am.cdr.deserialize(buf)
            assert got_dims == [tuple(d) for d in dims] and got_offset == offset
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got, np.asarray(data, dtype=np.float64))

    @given(dims=layouts, data=st.lists(floats, max_size=9), offset=uint32)
    @settings(max_examples=100, deadline=None)
    def test_serialize_equals_rclpy_serialize_message(self, dims, data, offset):
        from rclpy.serialization import serialize_message
        raw = am.cdr.serialize(dims, data, offset)
        assert _same_as_rclpy(raw, serialize_message(_rclpy_msg(dims, data, offset)), len(data))

    @given(k0=st.integers(0, am.MAX_INDEX), values=st.lists(floats, max_size=20))
    @settings(max_examples=200, deadline=None)
    def test_frames_equal_the_codec_messages_and_decode_back(self, k0, values):
        from rclpy.serialization import serialize_message
        arr = np.asarray(values, dtype=np.float64)
        raw = am.encode_bytes(k0, arr)
        assert _same_as_rclpy(raw, serialize_message(am.encode(k0, arr)), arr.size)
        assert raw == bytes(TS.serialize_cdr(am.encode_typestore(k0, arr, TS), am.MSG_TYPE))
        assert am.cdr.FrameEncoder().frame(k0, arr) == raw
        k, got = am.decode_bytes(raw)
        assert k == k0
        np.testing.assert_array_equal(got, arr)
        if arr.size == 1:
            assert am.cdr.FrameEncoder().scalar(k0, float(arr[0])) == raw
            k, v = am.cdr.decode_scalar(raw)
            assert k == k0 and (v == arr[0] or (np.isnan(v) and np.isnan(arr[0])))

    @pytest.mark.parametrize('n,m', [(11, 11), (1, 31), (2, 1), (0, 1)])
    def test_model_frames_equal_the_codec_messages(self, n, m):
        from rclpy.serialization import serialize_message
        rng = np.random.default_rng(n + m)
        enc = am.cdr.FrameEncoder.model(n, m)
        for k in (0, 9, 10, 54321, am.MAX_INDEX):
            theta = rng.standard_normal(n + m)
            raw = am.encode_model_bytes(k, n, m, theta)
            assert _same_as_rclpy(raw, serialize_message(am.encode_model(k, n, m, theta)), n + m)
            assert enc.frame(k, theta) == raw
            frame = am.decode_model_bytes(raw)
            assert (frame.k, frame.n, frame.m) == (k, n, m)
            np.testing.assert_array_equal(frame.theta, theta)
            with pytest.raises(ValueError, match='one layout dimension'):
                am.decode_bytes(raw)

    @given(dims=st.lists(st.tuples(st.sampled_from(['k0=3', 'k0=03', 'k0=-1', 'k=3', '', 'n', 'm',
                                                    'k0=99999999999999999999', 'k0=0']),
                                   st.integers(0, 4), st.integers(0, 4)), max_size=3),
           data=st.lists(floats, max_size=4), offset=st.integers(0, 2))
    @settings(max_examples=300, deadline=None)
    def test_bytes_and_messages_accept_and_refuse_alike(self, dims, data, offset):
        """decode_bytes ≡ decode(deserialize_message(…)), decode_model_bytes ≡ decode_model(…):
        the same result or a ValueError with the same message."""
        from rclpy.serialization import deserialize_message, serialize_message
        from std_msgs.msg import Float64MultiArray
        raw = serialize_message(_rclpy_msg(dims, data, offset))
        msg = deserialize_message(raw, Float64MultiArray)
        for by_bytes, by_msg in ((am.decode_bytes, am.decode), (am.decode_model_bytes, am.decode_model)):
            try:
                want = by_msg(msg)
            except ValueError as exc:
                with pytest.raises(ValueError) as got:
                    by_bytes(raw)
                assert str(got.value) == str(exc)
                continue
            got = by_bytes(raw)
            if by_bytes is am.decode_bytes:
                assert got[0] == want[0]
                np.testing.assert_array_equal(got[1], want[1])
            else:
                assert (got.k, got.n, got.m) == (want.k, want.n, want.m)
                np.testing.assert_array_equal(got.theta, want.theta)

    @given(k0=st.integers(0, 10**6), values=st.lists(floats, min_size=0, max_size=5),
           cut=st.integers(0, 80), flips=st.lists(st.tuples(st.integers(0, 80), st.integers(0, 255)),
                                                  max_size=3), tail=st.binary(max_size=9))
    @settings(max_examples=400, deadline=None)
    def test_damaged_bytes_are_a_value_error_or_what_rosbags_reads(self, k0, values, cut, flips, tail):
        """Truncated, altered or extended bytes never raise anything but ValueError; what decodes
        is what rosbags' deserializer (trailing bytes aside) and the codec make of the bytes."""
        buf = bytearray(am.encode_bytes(k0, values))
        for pos, byte in flips:
            if pos < len(buf):
                buf[pos] = byte
        buf = bytes(buf[:cut] if cut < len(buf) else buf + tail)
        for fn in (am.decode_bytes, am.cdr.decode_scalar, am.decode_model_bytes, am.cdr.deserialize):
            try:
                fn(buf)
            except ValueError:
                pass
        try:
            dims, offset, data = am.cdr.deserialize(buf)
        except ValueError:
            return
        trimmed = buf[:len(am.cdr.serialize(dims, data, offset))]
        ref = TS.deserialize_cdr(trimmed, am.MSG_TYPE)
        assert [(d.label, d.size, d.stride) for d in ref.layout.dim] == dims
        assert ref.layout.data_offset == offset
        np.testing.assert_array_equal(ref.data, data)

    def test_not_cdr_and_truncated(self):
        raw = am.encode_bytes(5, [1.0, 2.0])
        for bad in (b'', b'\x00', raw[:-1], raw[:12], b'\x01' + raw[1:], b'\x00\x02' + raw[2:]):
            with pytest.raises(am.cdr.CdrError):
                am.decode_bytes(bad)
        huge = bytearray(raw)
        huge[4:8] = (2**31).to_bytes(4, 'little')      # a dimension count no buffer holds
        with pytest.raises(am.cdr.CdrError, match='do not fit'):
            am.cdr.deserialize(bytes(huge))
        big = am.cdr.FrameEncoder().scalar(10**19 - 1, 1.0)   # 19 digits > 2**63 - 1
        with pytest.raises(ValueError, match='exceeds'):
            am.cdr.decode_scalar(big)
        lead = bytearray(am.cdr.FrameEncoder().scalar(10, 1.0))
        lead[15:17] = b'03'
        with pytest.raises(ValueError, match='label'):
            am.cdr.decode_scalar(bytes(lead))
        with pytest.raises(ValueError, match='one sample'):
            am.cdr.decode_scalar(raw)
