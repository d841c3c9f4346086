"""CDR (the ROS 2 wire format) of ``std_msgs/msg/Float64MultiArray``, without rclpy or rosbags.

One module serializes and parses the suite's frames for the codec (:mod:`anc_msgs_py.codec`), the
nodes (raw subscriptions and publishers) and the bag reader. Its bytes equal rosbags'
``serialize_cdr`` and, padding aside, rclpy's ``serialize_message`` (``test_msgs.py``).

Layout (plain CDR, XCDR1): a 4-byte encapsulation header (``00 01`` little-endian, ``00 00``
big-endian, two option bytes), then, aligned relative to byte 4::

    uint32 ndims; per dimension: uint32 len(label) + 1, label, NUL, pad to 4, uint32 size, stride
    uint32 data_offset
    uint32 ndata, pad to 8, float64 × ndata

Writing always produces little-endian CDR with zeroed padding. Reading accepts both byte orders
and, like rclpy, ignores bytes after the data; anything truncated or inconsistent raises
:class:`CdrError` (a ValueError).

A *frame* is the suite's message: the first dimension is labelled ``k0=<index>`` (decimal, no
leading zero, at most :data:`MAX_INDEX`), its size is the number of values, ``data_offset`` is 0.
A sample frame has that one dimension; a model frame two more, ``n`` and ``m``.
:func:`check_frame`, :func:`check_sample` and :func:`check_model` are the rules, shared with the
codec's decoding of message objects, so both paths accept the same frames and refuse the rest
with the same message.
"""
from __future__ import annotations

import re
import struct

import numpy as np

__all__ = [
    'MAX_INDEX', 'CdrError', 'serialize', 'deserialize', 'check_frame', 'check_model', 'check_sample',
    'sample_frame', 'decode_frame', 'decode_scalar', 'decode_model', 'FrameEncoder',
]

#: largest sample index accepted (int64 range keeps numpy arrays of indices exact)
MAX_INDEX = 2**63 - 1

LABEL = re.compile(r'k0=(0|[1-9][0-9]*)\Z')
_LABEL_BYTES = re.compile(rb'k0=(0|[1-9][0-9]*)\Z')
_HEADER_LE = b'\x00\x01\x00\x00'
_U32 = {'<': struct.Struct('<I'), '>': struct.Struct('>I')}
_U32X2 = {'<': struct.Struct('<II'), '>': struct.Struct('>II')}
_U32X4 = struct.Struct('<IIII').unpack_from
_U32LE = struct.Struct('<I').unpack_from
_F64 = struct.Struct('<d')


class CdrError(ValueError):
    """Bytes that are not the CDR of a ``Float64MultiArray`` (truncated, bad header, bad string)."""


def _align(pos: int, n: int) -> int:
    """``pos`` rounded up to a multiple of ``n`` counted from byte 4 (after the header)."""
    return pos + (-(pos - 4)) % n


# --------------------------------------------------------------------------------------------
# the general message

def serialize(dims, data, data_offset: int = 0) -> bytes:
    """Little-endian CDR of a ``Float64MultiArray``.

    Parameters
    ----------
    dims : sequence of (label, size, stride)
        The layout's dimensions (label: str; size, stride: uint32).
    data : array_like of float
        The values (serialized as float64).
    data_offset : int
        The layout's ``data_offset`` (uint32).
    """
    out = bytearray(_HEADER_LE)
    out += _U32['<'].pack(len(dims))
    for label, size, stride in dims:
        text = label.encode('utf-8')
        out += bytes(_align(len(out), 4) - len(out))
        out += _U32['<'].pack(len(text) + 1) + text + b'\x00'
        out += bytes(_align(len(out), 4) - len(out))
        out += _U32X2['<'].pack(size, stride)
    values = np.ascontiguousarray(data, dtype='<f8').reshape(-1)
    out += bytes(_align(len(out), 4) - len(out))
    out += _U32X2['<'].pack(data_offset, values.size)
    if values.size:
        out += bytes(_align(len(out), 8) - len(out))
        out += values.tobytes()
    return bytes(out)


def _read_dims(mv, pos: int, order: str) -> tuple[list, int]:
    u32, u32x2 = _U32[order].unpack_from, _U32X2[order].unpack_from
    ndims = u32(mv, pos)[0]
    pos += 4
    if ndims > (len(mv) - pos) // 16:          # a dimension takes at least 16 bytes
        raise CdrError(f'CDR: {ndims} layout dimensions do not fit in {len(mv)} bytes')
    dims = []
    for _ in range(ndims):
        pos = _align(pos, 4)
        length = u32(mv, pos)[0]
        pos += 4
        end = pos + length
        if length == 0 or end > len(mv) or mv[end - 1] != 0:
            raise CdrError('CDR: a dimension label is not a NUL-terminated string in the buffer')
        try:
            label = bytes(mv[pos:end - 1]).decode('utf-8')
        except UnicodeDecodeError:
            raise CdrError('CDR: a dimension label is not UTF-8') from None
        pos = _align(end, 4)
        size, stride = u32x2(mv, pos)
        pos += 8
        dims.append((label, size, stride))
    return dims, pos


def deserialize(buf) -> tuple[list, int, np.ndarray]:
    """Parse the CDR of a ``Float64MultiArray``: ``(dims, data_offset, data)``.

    ``dims`` is a list of ``(label, size, stride)``; ``data`` a new float64 array. Raises
    :class:`CdrError` for anything that is not such a message.
    """
    mv = memoryview(buf).cast('B')
    if len(mv) < 16 or mv[0] != 0 or mv[1] not in (0, 1):
        raise CdrError('CDR: not a plain CDR message (encapsulation header 00 00 or 00 01)')
    order = '<' if mv[1] == 1 else '>'
    try:
        dims, pos = _read_dims(mv, 4, order)
        pos = _align(pos, 4)
        data_offset, count = _U32X2[order].unpack_from(mv, pos)
    except struct.error:
        raise CdrError(f'CDR: message truncated ({len(mv)} bytes)') from None
    pos += 8
    if count:
        pos = _align(pos, 8)
    if pos + 8 * count > len(mv):
        raise CdrError(f'CDR: {count} values do not fit in {len(mv)} bytes')
    data = np.frombuffer(mv, dtype=order + 'f8', count=count, offset=pos).astype(np.float64)
    return dims, data_offset, data


# --------------------------------------------------------------------------------------------
# frame rules (shared with the codec's decoding of message objects)

def check_frame(dims, data_offset: int, count: int) -> int:
    """The sample index ``k0`` of a frame with layout ``dims`` (sequence of (label, size, …)),
    ``data_offset`` and ``count`` values; ValueError naming the rule a malformed frame breaks."""
    if data_offset != 0:
        raise ValueError(f'frame data_offset must be 0, got {data_offset}')
    if not dims:
        raise ValueError('frame has no layout dimension (no k0 label)')
    label, size = dims[0][0], dims[0][1]
    match = LABEL.match(str(label))
    if match is None:
        raise ValueError(f'first dimension label must be "k0=<index>", got {label!r}')
    k0 = int(match.group(1))
    if k0 > MAX_INDEX:
        raise ValueError(f'k0 {k0} exceeds {MAX_INDEX}')
    if int(size) != count:
        raise ValueError(f'frame size {size} does not match {count} data values')
    return k0


def check_model(dims, count: int) -> tuple[int, int]:
    """``(n, m)`` of a model frame's layout (after :func:`check_frame`); ValueError if the
    dimensions are not ``[k0=…, n, m]`` or the orders do not match the ``count`` coefficients."""
    if len(dims) != 3 or dims[1][0] != 'n' or dims[2][0] != 'm':
        raise ValueError('model frame must have dimensions [k0=…, n, m]')
    n, m = int(dims[1][1]), int(dims[2][1])
    if m < 1 or n + m != count:
        raise ValueError(f'model frame: n={n}, m={m} does not match {count} coefficients')
    return n, m


def check_sample(dims, data_offset: int, count: int) -> int:
    """:func:`check_frame` for a sample frame, which has exactly one layout dimension."""
    k0 = check_frame(dims, data_offset, count)
    if len(dims) != 1:
        raise ValueError(f'sample frame must have one layout dimension, got {len(dims)}')
    return k0


# --------------------------------------------------------------------------------------------
# frames: fast paths

def sample_frame(buf) -> tuple[int, int, int] | None:
    """``(k0, data offset in buf, count)`` of a little-endian sample frame whose bytes end with
    its data, parsed without building objects; None when :func:`decode_frame`'s general path
    must decide (other byte order, trailing bytes, a malformed frame)."""
    try:
        if buf[0] != 0 or buf[1] != 1 or _U32LE(buf, 4)[0] != 1:
            return None
        ln = _U32LE(buf, 8)[0]
        if ln < 2 or 12 + ln > len(buf) or buf[11 + ln] != 0:
            return None
        match = _LABEL_BYTES.match(buf, 12, 11 + ln)
        if match is None:
            return None
        off = 12 + ln
        off += (4 - off) % 4
        size, _stride, data_offset, count = _U32X4(buf, off)
        off += 16
        if count:
            off += (4 - off) % 8
        if data_offset != 0 or size != count or off + 8 * count != len(buf):
            return None
        k0 = int(match.group(1))
    except (struct.error, IndexError, TypeError):
        return None
    return (k0, off, count) if k0 <= MAX_INDEX else None


def decode_frame(buf) -> tuple[int, np.ndarray]:
    """``(k0, values)`` of a serialized sample frame (values: a new float64 array).

    Accepts and refuses exactly what ``anc_msgs_py.decode`` does for the deserialized message;
    raises ValueError (:class:`CdrError` for bytes that are no ``Float64MultiArray``).
    """
    head = sample_frame(buf)
    if head is not None:
        k0, off, count = head
        return k0, np.frombuffer(buf, dtype='<f8', count=count, offset=off).astype(np.float64)
    dims, data_offset, values = deserialize(buf)
    return check_sample(dims, data_offset, values.size), values


def decode_scalar(buf) -> tuple[int, float]:
    """``(k0, value)`` of a one-value sample frame; ValueError if malformed or not one value."""
    # fastest: the bytes FrameEncoder.scalar sends, compared with the template of that index width
    try:
        head, mid, nd = _SCALAR_TEMPLATES[buf[8]]
        if buf[:15] == head and buf[15 + nd:-8] == mid:
            digits = buf[15:15 + nd]
            if digits.isdigit() and (nd == 1 or digits[0] != 48):
                k0 = int(digits)
                if k0 <= MAX_INDEX:
                    return k0, _F64.unpack_from(buf, len(buf) - 8)[0]
    except (KeyError, IndexError, TypeError, AttributeError):
        pass
    k0, values = decode_frame(buf)
    if values.size != 1:
        raise ValueError(f'expected a frame of one sample, got {values.size}')
    return k0, float(values[0])


def decode_model(buf) -> tuple[int, int, int, np.ndarray]:
    """``(k, n, m, theta)`` of a serialized model frame; ValueError if malformed."""
    dims, data_offset, values = deserialize(buf)
    k = check_frame(dims, data_offset, values.size)
    n, m = check_model(dims, values.size)
    return k, n, m, values


class FrameEncoder:
    """Serialized frames of one layout: first dimension ``k0=<k>`` (size = stride = number of
    values), then the fixed ``extra_dims`` (``(label, size, stride)``; ``n`` and ``m`` for a
    model). For each (digits of k, number of values) the bytes around the digits are built once
    by :func:`serialize`; a frame is then prefix + digits + middle + values.

    No validation: the caller passes an index in [0, MAX_INDEX] and float64 values (the codec's
    ``encode`` functions check their arguments).
    """

    __slots__ = ('extra', '_parts')

    def __init__(self, extra_dims=()):
        self.extra = tuple((str(label), int(size), int(stride)) for label, size, stride in extra_dims)
        self._parts: dict[tuple[int, int], tuple[bytes, bytes]] = {}

    @classmethod
    def model(cls, n: int, m: int) -> FrameEncoder:
        """The encoder of model frames of orders ``n``, ``m``."""
        return cls((('n', n, n), ('m', m, m)))

    def _build(self, digits: int, count: int) -> tuple[bytes, bytes]:
        tpl = serialize((('k0=' + '0' * digits, count, count),) + self.extra, np.zeros(count))
        parts = (tpl[:15], tpl[15 + digits:len(tpl) - 8 * count])
        self._parts[(digits, count)] = parts
        return parts

    def scalar(self, k: int, value: float) -> bytes:
        s = str(k)
        parts = self._parts.get((len(s), 1)) or self._build(len(s), 1)
        return parts[0] + s.encode() + parts[1] + _F64.pack(value)

    def frame(self, k: int, values) -> bytes:
        """``values``: a float64 array."""
        s = str(k)
        key = (len(s), int(values.size))
        parts = self._parts.get(key) or self._build(*key)
        return parts[0] + s.encode() + parts[1] + np.ascontiguousarray(values, '<f8').tobytes()


def _scalar_templates() -> dict[int, tuple[bytes, bytes, int]]:
    """{label length byte: (bytes before the digits, bytes between digits and value, digits)}
    of one-value sample frames with k0 of 1 … 19 digits."""
    enc = FrameEncoder()
    out = {}
    for nd in range(1, 20):
        head, mid = enc._build(nd, 1)
        out[head[8]] = (head, mid, nd)
    return out


_SCALAR_TEMPLATES = _scalar_templates()
