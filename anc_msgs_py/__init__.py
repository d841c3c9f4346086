"""The message vocabulary of anc_suite (no rclpy needed).

Every sample stream travels as a standard ``std_msgs/msg/Float64MultiArray`` so that any ROS 2
tool, and rosbags' stock typestore, can read topics and bags. The layout carries the exact integer
index of the first sample in the label of its first dimension (``"k0=<index>"``); labels are text,
so indices are exact far beyond 2**53. ``data`` holds float64 values.

A plant-model message (``identifier/model``) is a frame whose first dimension is followed by two
more, labelled ``"n"`` and ``"m"``, whose sizes give the ARMAX orders; ``data`` is
``[a_1 … a_n, b_1 … b_m]``.

``decode`` accepts messages from rclpy and from rosbags' deserializer alike; ``decode_bytes`` and
``encode_bytes`` (and their ``_model`` twins) work on the serialized CDR directly
(:mod:`anc_msgs_py.cdr`, no rclpy needed).
"""
from anc_msgs_py import cdr
from anc_msgs_py.codec import (
    MAX_INDEX,
    ModelFrame,
    decode,
    decode_bytes,
    decode_model,
    decode_model_bytes,
    encode,
    encode_bytes,
    encode_model,
    encode_model_bytes,
    encode_typestore,
)
from anc_msgs_py.topics import (
    MODEL_QOS_DEPTH,
    MSG_TYPE,
    SAMPLE_QOS_DEPTH,
    TOPICS,
    model_qos,
    sample_qos,
)

__all__ = [
    'MAX_INDEX', 'MODEL_QOS_DEPTH', 'MSG_TYPE', 'ModelFrame', 'SAMPLE_QOS_DEPTH',
    'TOPICS', 'cdr', 'decode', 'decode_bytes', 'decode_model', 'decode_model_bytes', 'encode',
    'encode_bytes', 'encode_model', 'encode_model_bytes', 'encode_typestore', 'model_qos',
    'sample_qos',
]
