"""Publishing sample frames as serialized CDR: per-sample scalars (:class:`ScalarPublisher`),
framed streams outside the loop (:class:`FramedSamples`), refusals counted, never raised."""
from __future__ import annotations

import copy
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.subscription import RCLError
from std_msgs.msg import Float64MultiArray

from anc_msgs_py import cdr, codec, sample_qos


class PublishFailures:
    """Counts publishes the middleware refused (rclpy raises when Fast DDS cannot take a sample
    within its blocking time, e.g. a writer's history full of unsent samples while the machine
    is overloaded) and logs them, throttled: a refused publish loses that message — the
    lockstep loop re-sends what is missing — and never ends the node."""

    __slots__ = ('node', 'topic', 'count')

    def __init__(self, node: Node, topic: str):
        self.node, self.topic, self.count = node, topic, 0

    def __call__(self, exc: Exception) -> None:
        self.count += 1
        self.node.get_logger().warning(
            f'publish on {self.topic} refused by the middleware ({exc}); {self.count} so far',
            throttle_duration_sec=2.0)


def publish_counted(pub, data, failures: PublishFailures) -> bool:
    """``pub.publish(data)``; a refusal by the middleware is counted, not raised."""
    try:
        pub.publish(data)
        return True
    except RCLError as exc:
        failures(exc)
        return False


class ScalarPublisher:
    """Publishes one-sample frames as serialized bytes (:class:`~anc_msgs_py.cdr.FrameEncoder`: no
    message object,
    no per-sample conversion). A publish the middleware refuses is counted in :attr:`failures`
    (see :class:`PublishFailures`)."""

    __slots__ = ('pub', '_raw', 'active', 'failures')

    def __init__(self, node: Node, topic: str, qos=None):
        qos = copy.copy(qos) if qos is not None else sample_qos()
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL    # a late reader gets k = 0 on
        self.pub = node.create_publisher(Float64MultiArray, topic, qos)
        self._raw = cdr.FrameEncoder()
        #: for :meth:`publish_if_heard`: whether anyone subscribes (see :meth:`refresh`)
        self.active = True
        self.failures = PublishFailures(node, topic)

    def publish(self, k: int, value: float) -> None:
        try:
            self.pub.publish(self._raw.scalar(k, value))
        except RCLError as exc:
            self.failures(exc)

    def publish_frame(self, k0: int, values: np.ndarray) -> None:
        """Publish ``values`` (float64) as one frame starting at sample ``k0``: one
        dimension, a single-channel frame; (samples, channels), a channels × samples frame
        (:func:`anc_msgs_py.codec.encode_channels`)."""
        if values.ndim == 2:
            publish_counted(self.pub, codec.encode_channels_bytes(k0, values.T), self.failures)
            return
        publish_counted(self.pub, self._raw.frame(k0, values), self.failures)

    def publish_if_heard(self, k: int, value: float) -> None:
        """Publish unless nobody subscribed at the last :meth:`refresh` (for streams outside
        the control loop, e.g. plant/d: saves the cost of a message nobody takes)."""
        if self.active:
            self.publish(k, value)

    def refresh(self) -> None:
        self.active = self.pub.get_subscription_count() > 0

    def subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def wait_acked(self, timeout_s: float) -> bool:
        """Block until every reliable subscriber acknowledged what was published (bounded)."""
        return wait_acked(self.pub, timeout_s)


def wait_acked(publisher, timeout_s: float) -> bool:
    """Block until every reliable subscriber of the rclpy ``publisher`` acknowledged what it
    published, at most ``timeout_s``; False when the time ran out."""
    from rclpy.duration import Duration

    return publisher.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))



class FramedSamples:
    """A per-sample stream outside the control loop (``plant/d``, ``pdc/d_hat``) published in
    frames: one message per ``frame`` consecutive samples, or sooner once the frame's first
    sample is ``max_age_s`` old (call :meth:`flush_if_old` from a timer) or the index jumps.
    Nothing is sent while ``publisher.active`` is False (it is True unless the owner calls
    :meth:`ScalarPublisher.refresh`, which sets it to whether anyone subscribes; the suite's
    streams are always sent, so that a late transient-local reader gets them from k = 0). Call
    :meth:`flush` before the node stops."""

    __slots__ = ('pub', 'frame', 'max_age_s', 'sent', '_vals', '_n', '_k0', '_t0')

    def __init__(self, publisher: ScalarPublisher, frame: int = 50, max_age_s: float = 0.1):
        self.pub = publisher
        self.frame = int(frame)
        self.max_age_s = float(max_age_s)
        #: frames published so far
        self.sent = 0
        self._vals = np.empty(self.frame)
        self._n = 0
        self._k0 = 0
        self._t0 = 0.0

    def push(self, k: int, value: float, now: float) -> None:
        """Add sample k (monotonic time ``now``, s); sends the frame when full or old."""
        if not self.pub.active:
            return
        if self._n and k != self._k0 + self._n:
            self.flush()
        if not self._n:
            self._k0, self._t0 = k, now
        self._vals[self._n] = value
        self._n += 1
        if self._n == self.frame or now - self._t0 >= self.max_age_s:
            self.flush()

    def flush_if_old(self, now: float) -> None:
        if self._n and now - self._t0 >= self.max_age_s:
            self.flush()

    def flush(self) -> None:
        """Send the samples held (none: nothing)."""
        if self._n:
            self.pub.publish_frame(self._k0, self._vals[:self._n])
            self._n = 0
            self.sent += 1

    @property
    def topic(self) -> str:
        """The resolved topic name."""
        return self.pub.pub.topic_name


def flush_publishers(node: Node, timeout_s: float) -> bool:
    """Wait, at most ``timeout_s`` in all, until every reliable reader of every publisher of
    ``node`` acknowledged what was published; True when all did."""
    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    ok = True
    for pub in list(node.publishers):
        left = max(0.0, end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:      # noqa: BLE001 - a publisher already destroyed: nothing to wait for
            continue
    return ok
