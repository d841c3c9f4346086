"""encode/decode between sample frames and ``std_msgs/msg/Float64MultiArray``."""
from __future__ import annotations

import array
from dataclasses import dataclass

import numpy as np

from anc_msgs_py import cdr
from anc_msgs_py.cdr import MAX_INDEX


def _check_index(k0) -> int:
    if isinstance(k0, bool) or not isinstance(k0, (int, np.integer)):
        raise ValueError(f'k0 must be an integer sample index, got {type(k0).__name__}')
    k0 = int(k0)
    if not 0 <= k0 <= MAX_INDEX:
        raise ValueError(f'k0 must be in [0, {MAX_INDEX}], got {k0}')
    return k0


def _as_values(values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f'values must be one-dimensional, got shape {arr.shape}')
    return arr


def _as_array(arr: np.ndarray) -> array.array:
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return out


def _fill(msg, dims, dim_cls):
    msg.layout.data_offset = 0
    msg.layout.dim = [dim_cls(label=label, size=size, stride=stride) for label, size, stride in dims]
    return msg


def _frame_layout(k0, values) -> tuple[list, np.ndarray]:
    """The checked layout ``[(label, size, stride)]`` and values of a sample frame."""
    k0 = _check_index(k0)
    arr = _as_values(values)
    return [(f'k0={k0}', arr.size, arr.size)], arr


def _model_layout(k, n, m, theta) -> tuple[list, np.ndarray]:
    """The checked layout and coefficients of a model frame."""
    k = _check_index(k)
    arr = _as_values(theta)
    n, m = int(n), int(m)
    if n < 0 or m < 1 or arr.size != n + m:
        raise ValueError(f'model needs n >= 0, m >= 1 and n + m coefficients; got n={n}, m={m}, '
                         f'{arr.size} values')
    return [(f'k0={k}', arr.size, arr.size), ('n', n, n), ('m', m, m)], arr


def _rclpy_message(dims, arr):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    _fill(msg, dims, MultiArrayDimension)
    msg.data = _as_array(arr)
    return msg


def encode(k0: int, values) -> object:
    """Encode a frame of samples starting at index ``k0`` as an rclpy ``Float64MultiArray``.

    Parameters
    ----------
    k0 : int
        Index of the first sample (0 ≤ k0 ≤ 2**63 − 1).
    values : array_like of float
        The samples, float64, one-dimensional (a scalar is a frame of one).
    """
    return _rclpy_message(*_frame_layout(k0, values))


def encode_model(k: int, n: int, m: int, theta) -> object:
    """Encode ARMAX coefficients ``[a_1..a_n, b_1..b_m]`` valid from sample ``k``."""
    return _rclpy_message(*_model_layout(k, n, m, theta))


def encode_bytes(k0: int, values) -> bytes:
    """The CDR (little-endian, padding zeroed) of :func:`encode`'s message, without rclpy."""
    return cdr.serialize(*_frame_layout(k0, values))


def encode_model_bytes(k: int, n: int, m: int, theta) -> bytes:
    """The CDR of :func:`encode_model`'s message, without rclpy."""
    return cdr.serialize(*_model_layout(k, n, m, theta))


def encode_typestore(k0: int, values, typestore) -> object:
    """Encode a frame as a rosbags message of ``typestore`` (for writing bags without ROS)."""
    dims, arr = _frame_layout(k0, values)
    cls = typestore.types['std_msgs/msg/Float64MultiArray']
    dim_cls = typestore.types['std_msgs/msg/MultiArrayDimension']
    layout_cls = typestore.types['std_msgs/msg/MultiArrayLayout']
    layout = layout_cls(dim=[dim_cls(label=a, size=b, stride=c) for a, b, c in dims], data_offset=0)
    return cls(layout=layout, data=arr.copy())


def _layout(msg) -> tuple[list, int, np.ndarray]:
    """``(dims as (label, size, stride), data_offset, values)`` of a message object."""
    try:
        layout = msg.layout
        dims = [(d.label, d.size, d.stride) for d in layout.dim]
        offset = layout.data_offset
        data = msg.data
    except AttributeError as exc:
        raise ValueError(f'not a Float64MultiArray frame: {type(msg).__name__}') from exc
    values = np.array(data, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError('frame data must be one-dimensional')
    return dims, offset, values


def decode(msg) -> tuple[int, np.ndarray]:
    """Decode a frame: returns ``(k0, values)``; raises ValueError for a malformed message."""
    dims, offset, values = _layout(msg)
    return cdr.check_sample(dims, offset, values.size), values


@dataclass(frozen=True)
class ModelFrame:
    """Plant-model coefficients: A(q) = 1 − Σ a_i q^-i, B(q) = Σ b_j q^-j (see anc_control.armax)."""

    k: int
    n: int
    m: int
    theta: np.ndarray


def decode_model(msg) -> ModelFrame:
    """Decode an ``identifier/model`` message; raises ValueError if n, m and the data disagree."""
    dims, offset, values = _layout(msg)
    k = cdr.check_frame(dims, offset, values.size)
    n, m = cdr.check_model(dims, values.size)
    return ModelFrame(k=k, n=n, m=m, theta=values)


def decode_bytes(buf) -> tuple[int, np.ndarray]:
    """:func:`decode` of a serialized (CDR) message, without deserializing it first."""
    return cdr.decode_frame(buf)


def decode_model_bytes(buf) -> ModelFrame:
    """:func:`decode_model` of a serialized (CDR) message, without deserializing it first."""
    return ModelFrame(*cdr.decode_model(buf))


# --------------------------------------------------------------------------------------------
# multichannel frames: C channels × N samples, row-major (channel 0's N samples first)
#: label of a multichannel frame's second dimension
SAMPLES_LABEL = 'samples'


def _channels_layout(k0, values) -> tuple[list, np.ndarray]:
    """The checked layout ``[('k0=…', C, C·N), ('samples', N, N)]`` and the values (C·N)."""
    k0 = _check_index(k0)
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(f'values must be two-dimensional (channels × samples), got shape '
                         f'{arr.shape}')
    c, n = arr.shape
    return [(f'k0={k0}', c, c * n), (SAMPLES_LABEL, n, n)], np.ascontiguousarray(arr).reshape(-1)


def encode_channels(k0: int, values) -> object:
    """Encode a multichannel frame (``values``: channels × samples, float64) whose first sample
    has index ``k0``: ``layout.dim[0]`` = the channels (labelled ``k0=<index>`` as every frame),
    ``dim[1]`` = the samples (labelled ``samples``), ``data`` row-major. A single-channel stream
    keeps :func:`encode`'s one-dimension frames."""
    return _rclpy_message(*_channels_layout(k0, values))


def encode_channels_bytes(k0: int, values) -> bytes:
    """The CDR of :func:`encode_channels`' message, without rclpy."""
    return cdr.serialize(*_channels_layout(k0, values))


def encode_channels_typestore(k0: int, values, typestore) -> object:
    """:func:`encode_channels` as a rosbags message of ``typestore``."""
    dims, arr = _channels_layout(k0, values)
    cls = typestore.types['std_msgs/msg/Float64MultiArray']
    dim_cls = typestore.types['std_msgs/msg/MultiArrayDimension']
    layout_cls = typestore.types['std_msgs/msg/MultiArrayLayout']
    layout = layout_cls(dim=[dim_cls(label=a, size=b, stride=c) for a, b, c in dims], data_offset=0)
    return cls(layout=layout, data=arr.copy())


def _check_channels(dims, offset: int, count: int) -> tuple[int, int, int]:
    """``(k0, channels, samples)`` of a multichannel layout; a one-dimension sample frame is one
    channel. ValueError naming the rule a malformed frame breaks."""
    if len(dims) == 1:
        return cdr.check_sample(dims, offset, count), 1, count
    if len(dims) != 2 or dims[1][0] != SAMPLES_LABEL:
        raise ValueError(f'multichannel frame must have dimensions [k0=…, {SAMPLES_LABEL}], got '
                         f'{[d[0] for d in dims]}')
    c, n = int(dims[0][1]), int(dims[1][1])
    if c < 1 or c * n != count:
        raise ValueError(f'multichannel frame: {c} channels × {n} samples does not match '
                         f'{count} data values')
    k0 = cdr.check_frame([(dims[0][0], count)], offset, count)
    return k0, c, n


def decode_channels(msg) -> tuple[int, np.ndarray]:
    """Decode a multichannel frame: ``(k0, values)`` with values of shape (channels, samples);
    a single-channel frame gives one row. ValueError for a malformed message."""
    dims, offset, values = _layout(msg)
    k0, c, n = _check_channels(dims, offset, values.size)
    return k0, values.reshape(c, n)


def decode_channels_bytes(buf) -> tuple[int, np.ndarray]:
    """:func:`decode_channels` of a serialized (CDR) message."""
    dims, offset, values = cdr.deserialize(buf)       # CdrError is a ValueError
    k0, c, n = _check_channels(dims, offset, values.size)
    return k0, values.reshape(c, n)
