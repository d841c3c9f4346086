"""Lockstep sample intake: a node that processes sample k once its inputs for k are in, in
index order (:class:`SampleConsumer`), and messages taken without an executor
(:func:`reader_node`, :func:`take_subscription`, :func:`take_waiting`).


Samples arrive as ``std_msgs/msg/Float64MultiArray`` frames of :mod:`anc_msgs_py`, subscribed
*raw* (serialized CDR) and decoded by :mod:`anc_msgs_py.cdr`: the accepted messages and the
errors are exactly those of :func:`anc_msgs_py.decode`, and bytes that are no
``Float64MultiArray`` at all are a malformed message too.
"""
from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node
from rclpy.subscription import MessageInfo, Subscription
from std_msgs.msg import Float64MultiArray

import anc_msgs_py
from anc_msgs_py import TOPICS, cdr, sample_qos
from anc_suite.ros.params import SampleNode


def _never_dispatched(_msg):
    raise AssertionError('a subscription of a reader node (in no executor) was dispatched: its '
                         'messages are taken by its owner')


def reader_node(owner: Node, suffix: str) -> Node:
    """An internal node of ``owner``'s context that is in no executor: its owner takes the
    messages of its subscriptions itself (``sub.handle.take_message``, ≈3 µs each, no executor
    wake-up or callback). Topic names given to :func:`take_subscription` are absolute (resolve
    them with ``owner.resolve_topic_name``); destroy it with its owner."""
    return Node(f'_{owner.get_name()}_{suffix}', context=owner.context, namespace='/',
                use_global_arguments=False, enable_rosout=False, start_parameter_services=False)


def take_subscription(reader: Node, topic: str, qos) -> Subscription[Any]:
    """A raw ``Float64MultiArray`` subscription of a :func:`reader_node`, taken, never
    dispatched."""
    return reader.create_subscription(Float64MultiArray, topic, _never_dispatched, qos, raw=True)


#: :func:`take_waiting`'s default bound: the per-sample topics' history depth, so a round never
#: leaves a message of those topics behind
TAKE_LIMIT = anc_msgs_py.SAMPLE_QOS_DEPTH


def take_waiting(sub: Subscription[Any], limit: int = TAKE_LIMIT) -> list[tuple[bytes, MessageInfo]]:
    """The messages waiting in a :func:`take_subscription` (at most ``limit``, oldest first) as
    rclpy's ``(serialized bytes, message info)`` pairs."""
    out: list[tuple[bytes, MessageInfo]] = []
    append = out.append
    with sub.handle:
        take = sub.handle.take_message
        for _ in range(limit):
            # rclpy's stub says tuple[MsgT, MessageInfo]: it is None when nothing waits, and
            # the message is bytes under raw=True
            got: tuple[bytes, MessageInfo] | None = take(Float64MultiArray, True)
            if got is None:
                break
            append(got)
    return out



# --------------------------------------------------------------------------------------------
# lockstep consumers (identifier, STR, PDC)
class SampleConsumer(SampleNode):
    """A node that processes sample k once it has y(k) and (k = first or) u_applied(k−1), plus
    any extra input a subclass waits for (:meth:`extra_ready`), strictly in index order.

    Buffers by index; counts ``gaps`` (samples skipped because they never arrived),
    ``duplicates`` (dropped), ``late`` (inputs for samples already processed) and
    ``input_timeouts``. A node that starts (or restarts) while the plant runs synchronises on the
    first sample it can process.
    """

    #: subclasses that wait for extra inputs: seconds before :meth:`on_input_timeout`
    input_timeout_s = 0.5
    #: the subclass's core (an ``anc_control`` estimator or controller), set in its ``__init__``
    core: Any

    def setup_inputs(self, qos=None, intake_period_s: float = 0.0, wake_on_y: bool = False) -> None:
        """Subscribe plant/y and plant/u (applied).

        ``intake_period_s`` = 0: one executor callback per message (what a node in the control
        loop needs: it answers each sample at once). > 0: the subscriptions are on an internal
        node in no executor and a timer takes everything waiting on this period, in the order
        u, y, u (a y(k) taken implies u(k−1) was published before it, so the second pass has it)
        and then processes in index order as usual — for a node that nobody waits for each sample
        (the identifier when no controller waits for its model): it saves two executor
        dispatches per sample.

        ``wake_on_y``: the same taken intake, but run at once on every plant/y message (a
        subscription whose callback takes what waits): a node that fell behind then sees every
        y that has arrived, so it knows which of its outputs are late already (the controllers'
        ``skip_late_u``).
        """
        qos = qos or sample_qos()
        self._ybuf: dict[int, float] = {}
        self._uabuf: dict[int, float] = {}
        self.k_next: int | None = None
        self.k_first: int | None = None
        self._blocked_k: int | None = None
        self._blocked_t = 0.0
        self.processed = 0
        self._cnt = {'gaps': 0, 'duplicates': 0, 'late': 0, 'bad_messages': 0,
                     'input_timeouts': 0, 'u_prev_missing': 0}
        self._batching = False
        self._intake_reader = None
        self._intake_timer = None
        if intake_period_s > 0.0 or wake_on_y:
            self._intake_reader = reader_node(self, 'intake')
            self._sub_y = take_subscription(self._intake_reader,
                                            self.resolve_topic_name(TOPICS['y']), qos)
            self._sub_ua = take_subscription(self._intake_reader,
                                             self.resolve_topic_name(TOPICS['u_applied']), qos)
            if wake_on_y:
                self._wake = self.create_subscription(Float64MultiArray, TOPICS['y'],
                                                      lambda _raw: self._take_inputs(), qos, raw=True)
            else:
                self._intake_timer = self.create_timer(float(intake_period_s), self._take_inputs)
            return
        self._sub_y = self.create_subscription(Float64MultiArray, TOPICS['y'], self._on_y, qos,
                                               raw=True)
        self._sub_ua = self.create_subscription(Float64MultiArray, TOPICS['u_applied'], self._on_ua,
                                                qos, raw=True)

    def _take_inputs(self) -> None:
        """Batched intake (see :meth:`setup_inputs`): u, y, u, then process."""
        self._batching = True
        try:
            for sub, handler in ((self._sub_ua, self._on_ua), (self._sub_y, self._on_y),
                                 (self._sub_ua, self._on_ua)):
                for raw, _info in take_waiting(sub):
                    handler(raw)
        finally:
            self._batching = False
        self._try()

    def destroy_node(self):
        reader, self._intake_reader = getattr(self, '_intake_reader', None), None
        if reader is not None:
            try:
                reader.destroy_node()
            except Exception:  # noqa: BLE001 - the owner is going away anyway
                pass
        return super().destroy_node()

    def start_watchdog(self, period: float = 0.05) -> None:
        self._watch = self.create_timer(period, self._watchdog)

    def set_watchdog_period(self, period: float) -> None:
        """Run the watchdog every ``period`` s from now on (a realtime host slows it down)."""
        watch = getattr(self, '_watch', None)
        if watch is not None:
            watch.cancel()
        self._watch = self.create_timer(period, self._watchdog)

    # -- inputs ---------------------------------------------------------------------------------
    def _on_y(self, raw) -> None:
        try:
            j, y = cdr.decode_scalar(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return
        kn = self.k_next
        if kn is not None and j < kn:
            if j == 0 and kn >= 2:
                self.begin_new_run(kn)       # (a re-sent y(0) never follows y(1))
            else:
                self._cnt['duplicates'] += 1
                self.on_duplicate(j)
                return
        if j in self._ybuf:
            self._cnt['duplicates'] += 1
            return
        self._ybuf[j] = y
        self._try()

    def _on_ua(self, raw) -> None:
        try:
            j, u = cdr.decode_scalar(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return
        kn = self.k_next
        if kn is not None and j < kn - 1:
            return
        self._uabuf[j] = u
        if len(self._uabuf) > 4096:
            for old in sorted(self._uabuf)[:2048]:
                del self._uabuf[old]
        if kn is None or j == kn - 1:
            self._try()

    def buffer_frame(self, raw, buf: dict, skip_past: bool = False) -> int | None:
        """Decode a serialized frame into ``buf`` (sample index → value) and return its first
        index; a malformed frame is counted in ``bad_messages`` (None). ``skip_past`` leaves out
        the indices this node has already processed."""
        try:
            k0, values = cdr.decode_frame(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return None
        kn = self.k_next if skip_past else None
        for i, v in enumerate(values.tolist()):
            j = k0 + i
            if kn is None or j >= kn:
                buf[j] = v
        return k0

    def on_extra_input(self) -> None:
        """Subclasses call this when an extra input arrived."""
        self._try()

    # -- ordering -------------------------------------------------------------------------------
    def _try(self) -> None:
        if self._batching:
            return                        # batched intake: processed once the round is taken
        ybuf, uabuf = self._ybuf, self._uabuf
        while ybuf:
            k = self.k_next
            if k is None:
                start = None
                for j in sorted(ybuf):
                    if j == 0 or (j - 1) in uabuf:
                        start = j
                        break
                if start is None:
                    return
                for j in [j for j in ybuf if j < start]:
                    del ybuf[j]
                self.k_next = self.k_first = k = start
            y = ybuf.get(k)
            if y is None:
                lowest = min(ybuf)
                if lowest > k:            # y(k) was lost (a later one arrived on the same topic)
                    self._cnt['gaps'] += lowest - k
                    self.k_next = lowest
                    for j in [j for j in uabuf if j < lowest - 1]:
                        del uabuf[j]
                    self.on_gap(k, lowest)
                    continue
                for j in [j for j in ybuf if j < k]:
                    del ybuf[j]
                    self._cnt['late'] += 1
                continue
            if k > 0 and (k - 1) not in uabuf and len(ybuf) == 1:
                return                    # u_applied(k−1) still in flight (no later y yet)
            if not self.extra_ready(k):
                if self._blocked_k != k:
                    self._blocked_k = k
                    self._blocked_t = time.monotonic()
                return
            u_prev = uabuf.pop(k - 1, None) if k > 0 else None
            if u_prev is None and k > 0:
                self._cnt['u_prev_missing'] += 1
            del ybuf[k]
            if self._pending or self._scheduled:
                self.apply_pending(k)
            self.process(k, y, u_prev)
            self.processed += 1
            self.k_next = k + 1
        return

    def _watchdog(self) -> None:
        self.refresh_publishers()
        k = self.k_next
        if k is None or self._blocked_k != k or k not in self._ybuf:
            return
        now = time.monotonic()
        if now - self._blocked_t >= self.input_timeout_s:
            if self.on_input_timeout(k):
                self._blocked_t = now          # the subclass keeps waiting
                return
            self._cnt['input_timeouts'] += 1
            self._blocked_k = None
            self._try()

    def begin_new_run(self, k_was: int) -> None:
        """plant/y is back at k = 0 after this node processed up to ``k_was − 1``: a new plant
        run. The intake starts again from y(0) (what was buffered belongs to the old run) and
        :meth:`on_new_run` resets or keeps the core as ``on_new_run`` says (logged)."""
        self._ybuf.clear()
        self._uabuf.clear()
        self.k_next = self.k_first = None
        self._blocked_k = None
        self.runs = getattr(self, 'runs', 1) + 1
        policy = self.param('on_new_run') if 'on_new_run' in self._specs else 'follow'
        self.on_new_run(policy)
        what = ('reset to the start state' if policy == 'reset'
                else 'following it with the learned state')
        self.get_logger().info(f'new plant run {self.runs} (plant/y back at k=0 after '
                               f'k={k_was - 1}): {what}')

    # -- hooks ----------------------------------------------------------------------------------
    def on_new_run(self, policy: str) -> None:
        """A new plant run begins (:meth:`begin_new_run`): ``policy`` is reset or follow."""

    def refresh_publishers(self) -> None:
        """Called by the watchdog timer (~20 Hz): refresh cached subscriber counts."""

    def extra_ready(self, k: int) -> bool:
        return True

    def process(self, k: int, y: float, u_prev: float | None) -> None:  # pragma: no cover
        raise NotImplementedError

    def on_duplicate(self, j: int) -> None:
        """A y(j) for a processed sample arrived again (the plant re-sends while it waits)."""

    def on_gap(self, k_missing: int, k_next: int) -> None:
        """Samples k_missing … k_next−1 never arrived."""

    def on_input_timeout(self, k: int) -> bool | None:
        """An extra input for sample k did not arrive within :attr:`input_timeout_s`: fall back
        (return None), or return True to keep waiting another period."""

    #: |y| above this (or a non-finite y) makes :meth:`step_checked` compare the core's
    #: ``bad_samples`` counter before/after the step; below it the check is one comparison
    SUSPECT_Y = 1e6

    def step_checked(self, core, k: int, y: float, **kwargs) -> float:
        """``core.step(y, **kwargs)``, logging (throttled, 5 s) when the core counted y(k) as a
        bad sample. Cheap on the hot path: ``core.diagnostics()`` is only read for a non-finite
        or implausibly large y (|y| > :attr:`SUSPECT_Y`, or the core's ``y_limit`` if lower)."""
        bound = self.SUSPECT_Y
        if -bound <= y <= bound:
            lim = getattr(core, 'y_limit', None)
            if lim is None or not (abs(y) > lim):
                return core.step(y, **kwargs)
        before = core.diagnostics().get('bad_samples', 0)
        u = core.step(y, **kwargs)
        n = core.diagnostics().get('bad_samples', 0)
        if n > before:
            self.get_logger().warning(
                f'non-finite/implausible y({k}) = {y!r}: safe output, no update ({n} so far)',
                throttle_duration_sec=5.0)
        return u

    def input_counters(self) -> dict:
        out = dict(self._cnt)
        out['processed'] = self.processed
        out['k_next'] = -1 if self.k_next is None else self.k_next
        return out

    def core_counters(self) -> dict:
        """The core's ``diagnostics()`` prefixed ``core_`` (NaN entries, i.e. not yet known, left
        out)."""
        return {f'core_{n}': v for n, v in self.core.diagnostics().items()
                if not (isinstance(v, float) and math.isnan(v))}
