"""``dither_generator`` [dither]: the PDC's identification dither δ(k) as a ROS 2 node.

Publishes ``dither/delta`` in frames of ``frame_size`` samples, each carrying the index of its
first sample, ahead of time: it follows the plant's progress on ``plant/y`` and keeps between
``lookahead - 1`` and ``lookahead`` frames ahead of the plant (bounded look-ahead). δ(k) is the
k-th value of :class:`anc_control.dither.Dither` with the node's ``seed`` whatever the framing,
so a lockstep run equals :func:`anc_compose.simulate`; a dither node started while the plant
runs at sample K starts its frames at K with the K-th value.

When the plant re-sends a y(k) (it is waiting for someone), the frames from k on are published
again (the receivers drop duplicates by index). A change of ``amplitude``, ``distribution`` or
``seed`` takes effect at the first sample of the next frame (the index is logged); the new
sequence is the one of the new settings from that index on.
"""
from __future__ import annotations

import sys
import threading
from collections import deque
from typing import Any

from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray

from anc_compose.registry import SECTIONS
from anc_control.dither import Dither
from anc_msgs_py import TOPICS, encode, sample_qos
from anc_msgs_py.cdr import decode_scalar
from anc_suite.ros.host import apply_at_boundary
from anc_suite.ros.params import SampleNode
from anc_suite.ros.publish import PublishFailures, publish_counted, wait_acked
from anc_suite.ros.runner import run_node

__all__ = ['DitherGenerator', 'main', 'DITHER_SPECS']

#: on its first y(k) the node starts its frames at k − LOOKBACK (samples), not at k
LOOKBACK = 1000

#: every parameter of the node: the registry's ``dither`` section (the generator's
#: :data:`anc_control.dither.DITHER_SCHEMA`, seed 7, and the node's own)
DITHER_SPECS = SECTIONS['dither'].node_schema()


class _FramePublisher:
    """The face of a :class:`anc_suite.ros.publish.ScalarPublisher` that the host needs of a
    framed stream's publisher, over the dither node's own publishing (whole frames, kept for
    re-sends)."""

    def __init__(self, node: DitherGenerator):
        self.node = node
        self.pub = node._pub

    def publish_frame(self, k0: int, values) -> None:
        self.node.send_frame(k0, values)

    def subscription_count(self) -> int:
        return self.pub.get_subscription_count()

    def wait_acked(self, timeout_s: float) -> bool:
        return wait_acked(self.pub, timeout_s)


class DitherGenerator(SampleNode):
    """Dither node over :class:`anc_control.dither.Dither`.

    Parameters
    ----------
    node_name : str
        Node name (default ``dither``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = 'dither', *, parameter_overrides=None, **node_kwargs):
        self._host_lock = threading.RLock()
        super().__init__(node_name, DITHER_SPECS, parameter_overrides=parameter_overrides,
                         **node_kwargs)
        self.core = self._make(self.core_params())
        self.frame_size = int(self.param('frame_size'))
        self.lookahead = int(self.param('lookahead'))
        self._pub = self.create_publisher(Float64MultiArray, TOPICS['dither'],
                                          sample_qos(durable=True))
        self._pub_failures = PublishFailures(self, TOPICS['dither'])
        self._sub: Subscription[Any] | None = self.create_subscription(
            Float64MultiArray, TOPICS['y'], self._on_y, sample_qos(), raw=True)
        self.end: int | None = None  # index after the last sample published
        self._last_y = -1
        self._recent: deque[tuple[int, int, object]] = deque(maxlen=8)
        self._host_frames: Any = None        # hosted: the host's framed stream of the frames
        self._first = 0
        self.counts = {'frames': 0, 'republished': 0, 'restarts': 0, 'runs': 1, 'bad_messages': 0}
        self._vals = self.core.frame(0)       # the last frame published, from index _vals_k0
        self._vals_k0 = 0
        self.hosted = False
        self.ready()
        p = self.core_params()
        self.get_logger().info(
            f'dither: {p.get("distribution", "?")} amplitude {p.get("amplitude", "?")} seed '
            f'{p.get("seed", "?")}, frames of {self.frame_size} samples, {self.lookahead} ahead '
            f'of plant/y: waiting for the plant')

    @staticmethod
    def _make(params: dict) -> Dither:
        """The generator of the core parameters ``params``."""
        return Dither(**params)

    def validate_changes(self, changes: dict) -> None:
        core = {k: v for k, v in changes.items() if self._specs[k].core}
        if core:
            self._make({**self.core_params(), **core})

    def apply_changes(self, changes: dict, k: int) -> None:
        if any(self._specs[n].core for n in changes):
            core = self._make(self.core_params())
            if k:
                core.frame(k)        # the new sequence from index k on
            self.core = core
        if 'frame_size' in changes:
            self.frame_size = int(changes['frame_size'])
        if 'lookahead' in changes:
            self.lookahead = int(changes['lookahead'])

    def _on_y(self, raw) -> None:
        try:
            k, _ = decode_scalar(raw)
        except ValueError:
            self.counts['bad_messages'] += 1
            return
        if self.end is None:
            # joined a running plant (or saw y(0) late: discovery): start a little in the past
            # so that a PDC still waiting for an earlier δ gets it; older indices are dropped
            start = max(0, k - LOOKBACK)
            if start:
                self.core.frame(start)
            self.end = self._first = start
        if k == 0 and self._last_y > 0:
            # a new plant run (y(0) is never re-sent after a later y): the sequence from δ(0)
            self.core, self.end, self._first, self._last_y = self._make(self.core_params()), 0, 0, -1
            self._recent.clear()
            self.counts['runs'] += 1
            self.get_logger().info('new plant run (plant/y back at k=0): dither from δ(0) again')
        elif k < self._first:
            # the plant re-sends a y(k) before our first frame: someone waits for δ(k)
            # (we joined after missing the start): restart the sequence at k
            core = self._make(self.core_params())
            if k:
                core.frame(k)
            self.core, self.end, self._first, self._last_y = core, k, k, k - 1
            self._recent.clear()
            self.counts['restarts'] += 1
        elif k == self._last_y:
            self._republish(k)
        self._last_y = max(self._last_y, k)
        horizon = self._last_y + self.lookahead * self.frame_size
        while self.end < horizon:
            self.publish_frame()

    def publish_frame(self) -> None:
        """Publish the next frame δ(end) … δ(end + frame_size − 1)."""
        k0 = self.end
        assert k0 is not None        # set by the first y
        if self.has_pending:
            if self.hosted:
                apply_at_boundary(self, self._host_lock, k0)
            else:
                self.apply_pending(k0)
        values = self.core.frame(self.frame_size)
        self._vals, self._vals_k0 = values, k0
        if self._host_frames is not None:    # hosted: the host publishes it after u(k)
            self._host_frames.ready.append((k0, values))
        else:
            self.send_frame(k0, values)
        self.end = k0 + values.size
        self.counts['frames'] += 1

    def send_frame(self, k0: int, values) -> None:
        """Publish the frame δ(k0) … (and keep it for a re-send)."""
        msg = encode(k0, values)
        publish_counted(self._pub, msg, self._pub_failures)
        self._recent.append((k0, k0 + values.size, msg))

    # -- in a realtime host (anc_suite.ros.host) ------------------------------------------------
    def join_host(self, host) -> None:
        """Serve δ(k) to ``host``'s clock (:meth:`host_delta`) instead of following plant/y;
        the frames are still published on dither/delta, as one of the host's framed streams:
        generated on the clock thread, sent after u(k) like the others (a publish before u(k)
        cost the tick that generated a frame 100-150 µs, late at 3 kHz)."""
        if self._sub is not None:
            self.destroy_subscription(self._sub)
            self._sub = None
        self.hosted = True
        self._host_frames = host.stream(_FramePublisher(self))

    def host_delta(self, k: int) -> float:
        """δ(k), on the host's clock thread: a new frame is generated (and published) when k
        leaves the last one; a change of the settings takes effect at the next frame."""
        if self.end is None:
            if k:
                self.core.frame(k)
            self.end = self._first = k
        while k >= self.end:
            self.publish_frame()
        return float(self._vals[k - self._vals_k0])

    def _post_set(self, parameters) -> None:
        with self._host_lock:              # the host's clock applies the queue (never waits)
            super()._post_set(parameters)

    def _republish(self, k: int) -> None:
        for _k0, k1, msg in self._recent:
            if k1 > k:
                publish_counted(self._pub, msg, self._pub_failures)
                self.counts['republished'] += 1

    def exit_report(self) -> str:
        """The console script's exit line."""
        c = self.counters()
        upto = f'δ({self._first})…δ({c["end"] - 1})' if c['end'] > 0 else 'no samples'
        return (f'dither: {c["frames"]} frames ({upto}), {c["republished"]} re-sent, '
                f'{c["restarts"]} restarts, {c["runs"]} plant run(s), {c["bad_messages"]} bad '
                'plant/y messages')

    def counters(self) -> dict:
        out = dict(self.counts)
        out['end'] = -1 if self.end is None else self.end
        return out


def main(argv=None) -> int:
    """Console script ``dither_generator``."""
    return run_node(DitherGenerator, argv, name='dither_generator')


if __name__ == '__main__':
    sys.exit(main())
