"""encode/decode between sample frames and ``std_msgs/msg/Float64MultiArray``."""
from __future__ import annotations

import array
import re
from dataclasses import dataclass

import numpy as np

#: largest sample index accepted (int64 range keeps numpy arrays of indices exact)
MAX_INDEX = 2**63 - 1

_LABEL = re.compile(r'k0=(0|[1-9][0-9]*)\Z')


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


def encode(k0: int, values) -> object:
    """Encode a frame of samples starting at index ``k0`` as an rclpy ``Float64MultiArray``.

    Parameters
    ----------
    k0 : int
        Index of the first sample (0 ≤ k0 ≤ 2**63 − 1).
    values : array_like of float
        The samples, float64, one-dimensional (a scalar is a frame of one).
    """
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    k0 = _check_index(k0)
    arr = _as_values(values)
    msg = Float64MultiArray()
    _fill(msg, [(f'k0={k0}', arr.size, arr.size)], MultiArrayDimension)
    msg.data = _as_array(arr)
    return msg


def encode_model(k: int, n: int, m: int, theta) -> object:
    """Encode ARMAX coefficients ``[a_1..a_n, b_1..b_m]`` valid from sample ``k``."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    k = _check_index(k)
    arr = _as_values(theta)
    n, m = int(n), int(m)
    if n < 0 or m < 1 or arr.size != n + m:
        raise ValueError(f'model needs n >= 0, m >= 1 and n + m coefficients; got n={n}, m={m}, '
                         f'{arr.size} values')
    msg = Float64MultiArray()
    _fill(msg, [(f'k0={k}', arr.size, arr.size), ('n', n, n), ('m', m, m)], MultiArrayDimension)
    msg.data = _as_array(arr)
    return msg


def encode_typestore(k0: int, values, typestore) -> object:
    """Encode a frame as a rosbags message of ``typestore`` (for writing bags without ROS)."""
    k0 = _check_index(k0)
    arr = _as_values(values)
    cls = typestore.types['std_msgs/msg/Float64MultiArray']
    dim_cls = typestore.types['std_msgs/msg/MultiArrayDimension']
    layout_cls = typestore.types['std_msgs/msg/MultiArrayLayout']
    layout = layout_cls(dim=[dim_cls(label=f'k0={k0}', size=arr.size, stride=arr.size)], data_offset=0)
    return cls(layout=layout, data=arr.copy())


def _header(msg):
    try:
        layout = msg.layout
        dims = list(layout.dim)
        offset = layout.data_offset
        data = msg.data
    except AttributeError as exc:
        raise ValueError(f'not a Float64MultiArray frame: {type(msg).__name__}') from exc
    if offset != 0:
        raise ValueError(f'frame data_offset must be 0, got {offset}')
    if not dims:
        raise ValueError('frame has no layout dimension (no k0 label)')
    match = _LABEL.match(str(dims[0].label))
    if match is None:
        raise ValueError(f'first dimension label must be "k0=<index>", got {dims[0].label!r}')
    k0 = int(match.group(1))
    if k0 > MAX_INDEX:
        raise ValueError(f'k0 {k0} exceeds {MAX_INDEX}')
    values = np.array(data, dtype=np.float64)
    if values.ndim != 1:
        raise ValueError('frame data must be one-dimensional')
    if int(dims[0].size) != values.size:
        raise ValueError(f'frame size {dims[0].size} does not match {values.size} data values')
    return k0, dims, values


def decode(msg) -> tuple[int, np.ndarray]:
    """Decode a frame: returns ``(k0, values)``; raises ValueError for a malformed message."""
    k0, dims, values = _header(msg)
    if len(dims) != 1:
        raise ValueError(f'sample frame must have one layout dimension, got {len(dims)}')
    return k0, values


@dataclass(frozen=True)
class ModelFrame:
    """Plant-model coefficients: A(q) = 1 − Σ a_i q^-i, B(q) = Σ b_j q^-j (see anc_control.armax)."""

    k: int
    n: int
    m: int
    theta: np.ndarray


def decode_model(msg) -> ModelFrame:
    """Decode an ``identifier/model`` message; raises ValueError if n, m and the data disagree."""
    k, dims, values = _header(msg)
    if len(dims) != 3 or dims[1].label != 'n' or dims[2].label != 'm':
        raise ValueError('model frame must have dimensions [k0=…, n, m]')
    n, m = int(dims[1].size), int(dims[2].size)
    if m < 1 or n + m != values.size:
        raise ValueError(f'model frame: n={n}, m={m} does not match {values.size} coefficients')
    return ModelFrame(k=k, n=n, m=m, theta=values)
