"""Shared machinery of the anc_suite nodes: parameters, live changes at sample boundaries, fast
sample I/O, and the ``main()`` runner.

Parameters
----------
Every node declares its parameters from its section's schema (:mod:`anc_control.registry`: the
node's own parameters and its core's, each a :class:`~anc_control.schema.Param`): the
description names the unit and the domain (the valid choices as ``a | b``), the descriptor
carries ``FloatingPointRange`` / ``IntegerRange`` and ``read_only`` (:func:`descriptor`). A set
request is

1. coerced (an integer sent for a double parameter becomes a double — pre-set callback);
2. checked in the on-set callback against its parameter's domain, then validated against the
   current state *plus* the changes still queued (the core's own ``configure`` is tried on a
   deep copy, so the core's ValueError message is the reason returned to the caller; no state
   changes on refusal);
3. queued in the post-set callback and applied by :meth:`SampleNode.apply_pending` right before
   the node processes its next sample. The sample index at which a change took effect is logged
   (``parameter change at k=…``, visible on ``/rosout`` and in a bag that records it) and kept in
   :attr:`SampleNode.changes`.

Samples
-------
Sample streams are ``std_msgs/msg/Float64MultiArray`` frames of :mod:`anc_msgs_py`. For speed the
nodes subscribe *raw* (serialized CDR) and decode the bytes with :mod:`anc_msgs_py.cdr`
(:func:`decode_raw`, :func:`decode_raw_scalar`): the accepted messages and the errors are exactly
those of :func:`anc_msgs_py.decode`, and bytes that are no ``Float64MultiArray`` at all are a
ValueError too. Publishers send the serialized bytes directly (:class:`RawFrames`: the CDR of
:func:`anc_msgs_py.encode`'s message, byte for byte).
"""
from __future__ import annotations

import copy
import math
import signal
import sys
import time
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import RCLError
from std_msgs.msg import Float64MultiArray

import anc_msgs_py
from anc_control.blas import single_blas_thread
from anc_control.node_params import RT_PRIORITY  # noqa: F401  (re-exported)
from anc_control.schema import MAX_ORDER, Param
from anc_msgs_py import MSG_TYPE, TOPICS, cdr, encode, sample_qos  # noqa: F401  (re-exported)

__all__ = ['MAX_ORDER', 'RT_PRIORITY', 'SampleNode', 'ScalarPublisher', 'FramedSamples',
           'RawFrames', 'decode_raw', 'decode_raw_scalar', 'declare_param', 'descriptor',
           'describe', 'plain_value', 'run_node', 'Float64MultiArray', 'TOPICS', 'reader_node',
           'take_subscription', 'take_waiting']

# --------------------------------------------------------------------------------------------
# sample frames on the wire: one CDR module (anc_msgs_py.cdr) for the codec, the nodes and bags
#: ``(k0, values)`` of a serialized sample frame, exactly as :func:`anc_msgs_py.decode`
#: (ValueError for a malformed frame or bytes that are no ``Float64MultiArray``)
decode_raw = cdr.decode_frame
#: ``(k0, value)`` of a serialized one-value frame; ValueError if malformed or not one value
decode_raw_scalar = cdr.decode_scalar
#: serialized frames without a message object (:class:`anc_msgs_py.cdr.FrameEncoder`)
RawFrames = cdr.FrameEncoder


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
    """Publishes one-sample frames as serialized bytes (:class:`RawFrames`: no message object,
    no per-sample conversion). A publish the middleware refuses is counted in :attr:`failures`
    (see :class:`PublishFailures`)."""

    __slots__ = ('pub', '_raw', 'active', 'failures')

    def __init__(self, node: Node, topic: str, qos=None):
        self.pub = node.create_publisher(Float64MultiArray, topic, qos or sample_qos())
        self._raw = RawFrames()
        #: for :meth:`publish_if_heard`: whether anyone subscribes (see :meth:`refresh`)
        self.active = True
        self.failures = PublishFailures(node, topic)

    def publish(self, k: int, value: float) -> None:
        try:
            self.pub.publish(self._raw.scalar(k, value))
        except RCLError as exc:
            self.failures(exc)

    def publish_frame(self, k0: int, values: np.ndarray) -> None:
        """Publish ``values`` (float64) as one frame starting at sample ``k0``."""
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
        from rclpy.duration import Duration

        return self.pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))


# --------------------------------------------------------------------------------------------
# parameters
_KINDS = {'double[]': Parameter.Type.DOUBLE_ARRAY, 'string[]': Parameter.Type.STRING_ARRAY,
          'integer[]': Parameter.Type.INTEGER_ARRAY, 'double': Parameter.Type.DOUBLE,
          'integer': Parameter.Type.INTEGER, 'string': Parameter.Type.STRING,
          'bool': Parameter.Type.BOOL}


def describe(p: Param) -> str:
    """The descriptor text of a parameter: its doc, its unit and its domain (the choices as
    ``a | b``)."""
    unit = f' ({p.unit})' if p.unit else ''
    return f'{p.doc[:1].upper()}{p.doc[1:]}{unit}; {p.domain()}.'


def descriptor(p: Param) -> ParameterDescriptor:
    """The ROS descriptor of a parameter: :func:`describe`, ``read_only``, the choices in
    ``additional_constraints`` (``one of: a, b``) and, for a number with a finite bound, an
    ``IntegerRange`` / ``FloatingPointRange`` (inclusive, as ROS defines them: an open bound
    is in the text and checked by the node)."""
    d = ParameterDescriptor(description=describe(p), read_only=p.read_only)
    if p.choices:
        d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in p.choices)
    if p.numeric and (math.isfinite(p.lo) or math.isfinite(p.hi)):
        if p.kind is int:
            d.integer_range = [IntegerRange(
                from_value=int(p.lo) if math.isfinite(p.lo) else -2**63,
                to_value=int(p.hi) if math.isfinite(p.hi) else 2**63 - 1, step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(p.lo),
                                                         to_value=float(p.hi), step=0.0)]
    return d


def plain_value(v):
    """A parameter value as Python data (ROS arrays become lists)."""
    if isinstance(v, (tuple, np.ndarray)) or type(v).__name__ == 'array':
        return list(v)
    return v


def declare_param(node: Node, name: str, p: Param) -> None:
    """Declare ``name`` on ``node`` from its :class:`~anc_control.schema.Param` and check the
    start value (an override) against it (ValueError naming the parameter; rclpy's own
    exceptions for a wrong type or a value the node's callbacks refuse). An integer override of
    a double (or a double list) becomes a double; a parameter without a default is declared only
    when given; one rclpy declared already (``use_sim_time``) is left to rclpy."""
    if node.has_parameter(name):
        return
    overrides = node._parameter_overrides
    over = overrides.get(name)
    if over is not None and p.kind is float and over.type_ == Parameter.Type.INTEGER:
        overrides[name] = Parameter(name, value=float(over.value))
    if (over is not None and p.kind is list and p.item is float
            and over.type_ == Parameter.Type.INTEGER_ARRAY):
        overrides[name] = Parameter(name, value=[float(v) for v in over.value])
    unset = p.default is None or p.default == []
    if unset and over is None:
        return     # an unset parameter would make every list/dump request of the service fail
    node.declare_parameter(name, _KINDS[p.ros_type] if unset else p.default, descriptor(p))
    p.check(name, plain_value(node.get_parameter(name).value))


class SampleNode(Node):
    """Base of the sample-processing nodes: declared parameters with validation and queued,
    sample-boundary application; counters; in-process hooks.

    Subclasses pass their schema (:meth:`anc_control.registry.Section.full_schema`), implement
    :meth:`validate_changes` (raise ValueError to refuse) and :meth:`apply_changes` (called at a
    sample boundary with the queued changes and the sample index).
    """

    def __init__(self, node_name: str, specs: Mapping[str, Param], *, parameter_overrides=None,
                 **node_kwargs):
        super().__init__(node_name, parameter_overrides=parameter_overrides, **node_kwargs)
        self._specs = dict(specs)
        self._pending: dict[str, Any] = {}
        self._scheduled: list[tuple[int, dict]] = []
        #: every applied change: (sample index, {name: value})
        self.changes: list[tuple[int, dict]] = []
        self._ready = False          # declarations run the callbacks too: ignore them
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._declare(specs)

    def warn_unused_overrides(self) -> None:
        """Log the given parameters this node does not have (a typo, or a ``-p`` meant for
        another node): rclpy would ignore them silently."""
        unused = sorted(n for n in self._parameter_overrides
                        if n not in self._specs and not self.has_parameter(n))
        if unused:
            self.get_logger().warning(f'ignoring parameter(s) that this node does not have: '
                                      f'{", ".join(unused)}')

    def declare_specs(self, specs: Mapping[str, Param]) -> None:
        """Declare more parameters (e.g. the plant's physics, known once ``plant`` is read)."""
        ready, self._ready = self._ready, False
        try:
            self._specs.update(specs)
            self._declare(specs)
        finally:
            self._ready = ready

    def ready(self) -> None:
        """Start validating and queueing parameter changes (call once the core exists)."""
        self._ready = True
        self.warn_unused_overrides()

    # -- declaration --------------------------------------------------------------------------
    def _declare(self, specs: Mapping[str, Param]) -> None:
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

        for name, p in specs.items():
            try:
                declare_param(self, name, p)
            except InvalidParameterValueException as exc:
                raise ValueError(f'parameter {name}: {exc}') from None
            except InvalidParameterTypeException as exc:
                raise ValueError(f'parameter {name} must be of type {p.ros_type}: {exc}') from None

    def param(self, name: str):
        """Current value of a declared parameter (None when declared without a value)."""
        p = self._parameters.get(name)
        if p is None or p.type_ == Parameter.Type.NOT_SET:
            return None
        return plain_value(p.value)

    def params(self, names=None) -> dict:
        """``{name: value}`` of the declared parameters (those set), optionally only ``names``."""
        names = self._specs if names is None else names
        out = {}
        for n in names:
            v = self.param(n)
            if v is not None:
                out[n] = v
        return out

    def core_params(self) -> dict:
        return {n: v for n, v in self.params().items() if self._specs[n].core}

    # -- callbacks ------------------------------------------------------------------------------
    def _pre_set(self, parameters):
        out = []
        for p in parameters:
            s = self._specs.get(p.name)
            if s is not None and s.kind is float and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, value=float(p.value))
            out.append(p)
        return out

    def _on_set(self, parameters) -> SetParametersResult:
        if not self._ready:
            return SetParametersResult(successful=True)
        changes = {}
        for p in parameters:
            if p.name not in self._specs:
                continue  # use_sim_time and friends: rclpy's own
            if p.type_ == Parameter.Type.NOT_SET:
                return SetParametersResult(successful=False, reason=f'{p.name} cannot be unset')
            try:
                changes[p.name] = self._specs[p.name].check(p.name, plain_value(p.value))
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=f'{exc}')
        if not changes:
            return SetParametersResult(successful=True)
        try:
            self.validate_changes({**self._pending, **changes})
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=f'{exc}')
        except MemoryError:
            return SetParametersResult(successful=False, reason='not enough memory for '
                                       + ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return SetParametersResult(successful=True)

    def _post_set(self, parameters) -> None:
        if not self._ready:
            return
        for p in parameters:
            if p.name in self._specs:
                self._pending[p.name] = plain_value(p.value)

    # -- applied at a sample boundary -------------------------------------------------------------
    def schedule_parameters(self, changes: dict, at_sample: int) -> None:
        """In-process: set ``changes`` (validated now; ValueError if refused) so that they take
        effect exactly when this node is about to process sample ``at_sample``."""
        self.validate_changes({**self._pending, **changes})
        self._scheduled.append((int(at_sample), dict(changes)))
        self._scheduled.sort(key=lambda e: e[0])

    def apply_pending(self, k: int) -> None:
        """Apply queued changes before processing sample ``k`` (call only when something is
        pending: ``if self._pending or self._scheduled``)."""
        while self._scheduled and self._scheduled[0][0] <= k:
            _, changes = self._scheduled.pop(0)
            results = self.set_parameters([Parameter(n, value=v) for n, v in changes.items()])
            for r in results:
                if not r.successful:
                    self.get_logger().error(f'scheduled change at k={k} refused: {r.reason}')
        if not self._pending:
            return
        changes, self._pending = self._pending, {}
        self.apply_changes(changes, k)
        self.changes.append((k, dict(changes)))
        text = ', '.join(f'{n}={v!r}' for n, v in changes.items())
        self.get_logger().info(f'parameter change at k={k}: {text}')

    @property
    def has_pending(self) -> bool:
        return bool(self._pending or self._scheduled)

    def validate_changes(self, changes: dict) -> None:  # pragma: no cover - overridden
        """Raise ValueError (the reason) if ``changes`` cannot be applied."""

    def apply_changes(self, changes: dict, k: int) -> None:  # pragma: no cover - overridden
        """Apply validated ``changes`` at sample ``k``."""

    # -- helpers for subclasses -------------------------------------------------------------------
    @staticmethod
    def try_configure(core, changes: dict) -> None:
        """Validate core ``changes`` by applying them to a deep copy of ``core``."""
        if changes:
            copy.deepcopy(core).configure(**changes)

    def counters(self) -> dict:  # pragma: no cover - overridden
        return {}


# --------------------------------------------------------------------------------------------
# main()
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


def take_subscription(reader: Node, topic: str, qos):
    """A raw ``Float64MultiArray`` subscription of a :func:`reader_node`, taken, never
    dispatched."""
    return reader.create_subscription(Float64MultiArray, topic, _never_dispatched, qos, raw=True)


#: :func:`take_waiting`'s default bound: the per-sample topics' history depth, so a round never
#: leaves a message of those topics behind
TAKE_LIMIT = anc_msgs_py.SAMPLE_QOS_DEPTH


def take_waiting(sub, limit: int = TAKE_LIMIT) -> list:
    """The messages waiting in a :func:`take_subscription` (at most ``limit``, oldest first) as
    rclpy's ``(serialized bytes, message info)`` pairs."""
    out = []
    append = out.append
    with sub.handle:
        take = sub.handle.take_message
        for _ in range(limit):
            got = take(Float64MultiArray, True)
            if got is None:
                break
            append(got)
    return out


def set_realtime_priority(node: Node, priority: int) -> bool:
    """Linux: SCHED_FIFO ``priority`` for every thread of this process (the middleware's
    receive threads too; threads started later inherit it from their creator). Best effort:
    logs and returns False when not permitted."""
    import os

    if priority <= 0 or not hasattr(os, 'sched_setscheduler'):
        return False
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        tids = [0]
    param = os.sched_param(int(priority))
    done = 0
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            done += 1
        except (PermissionError, ProcessLookupError, OSError):
            pass
    if done == 0:
        node.get_logger().info(f'realtime_priority {priority}: not permitted (no CAP_SYS_NICE); '
                               'normal scheduling')
        return False
    node.get_logger().info(f'realtime_priority: SCHED_FIFO {priority} for {done} threads')
    return True


#: seconds a stopped executable waits for its readers to acknowledge what it published
STOP_FLUSH_S = 3.0


class FramedSamples:
    """A per-sample stream outside the control loop (``plant/d``, ``pdc/d_hat``) published in
    frames: one message per ``frame`` consecutive samples, or sooner once the frame's first
    sample is ``max_age_s`` old (call :meth:`flush_if_old` from a timer) or the index jumps.
    Nothing is sent while nobody subscribes (``publisher.active``, see
    :meth:`ScalarPublisher.refresh`). Call :meth:`flush` before the node stops."""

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


def run_node(factory: Callable[[], Node], argv=None, *, name: str = 'node') -> int:
    """``main()`` of every executable: init with ``argv`` (``--ros-args`` …), build the node,
    spin an EventsExecutor with ``spin_once`` until shutdown / SIGINT / the node's ``finished``.

    Returns the exit status (0 clean, 1 for a configuration error).
    """
    from anc_suite.dds import use_package_profile

    use_package_profile()   # before rclpy.init: no Fast DDS shared-memory transport
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    args = sys.argv if argv is None else list(argv)
    # SIGINT/SIGTERM end the loop between callbacks (rclpy's own handler would shut the context
    # down under a running callback); an external shutdown still ends it too.
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    status = 0
    blas = single_blas_thread()     # per-sample BLAS work is fastest on one thread
    blas.__enter__()
    try:
        try:
            node = factory()
        except (ValueError, TypeError) as exc:
            print(f'{name}: {exc}', file=sys.stderr)
            return 1
        executor = EventsExecutor()
        executor.add_node(node)
        prio = getattr(node, 'realtime_priority', None)
        if prio is not None:
            set_realtime_priority(node, int(prio()))
        grace_until = None
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
            if getattr(node, 'finished', False):
                if grace_until is None:
                    flush = getattr(node, 'flush', None)
                    if flush is not None:
                        flush(5.0)       # every subscriber has the last samples (bounded)
                    grace_until = time.monotonic() + float(getattr(node, 'exit_grace_s', 0.2))
                elif time.monotonic() > grace_until:
                    break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and stop and rclpy.ok():
            # Ctrl-C / SIGTERM: the frames still held go out, and what was published reaches
            # its readers (a recorder in another process may lag by a few hundred samples)
            # before the writers go away (bounded)
            flush_frames = getattr(node, 'flush_frames', None)
            if flush_frames is not None:
                flush_frames()
            flush_publishers(node, STOP_FLUSH_S)
        if node is not None:
            report = getattr(node, 'exit_report', None)
            if report is not None:
                try:
                    print(report(), flush=True)
                except Exception as exc:  # the report must not mask the exit
                    print(f'{name}: exit report failed: {exc}', file=sys.stderr)
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        blas.__exit__(None, None, None)
    return status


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

    def setup_inputs(self, qos=None, intake_period_s: float = 0.0) -> None:
        """Subscribe plant/y and plant/u (applied).

        ``intake_period_s`` = 0: one executor callback per message (what a node in the control
        loop needs: it answers each sample at once). > 0: the subscriptions are on an internal
        node in no executor and a timer takes everything waiting on this period, in the order
        u, y, u (a y(k) taken implies u(k−1) was published before it, so the second pass has it)
        and then processes in index order as usual — for a node that nobody waits for each sample
        (the identifier when no controller waits for its model): it saves two executor
        dispatches per sample.
        """
        qos = qos or sample_qos()
        self._ybuf: dict[int, float] = {}
        self._uabuf: dict[int, float] = {}
        self.k_next: int | None = None
        self.k_first: int | None = None
        self._blocked_k = None
        self._blocked_t = 0.0
        self.processed = 0
        self._cnt = {'gaps': 0, 'duplicates': 0, 'late': 0, 'bad_messages': 0,
                     'input_timeouts': 0, 'u_prev_missing': 0}
        self._batching = False
        self._intake_reader = None
        self._intake_timer = None
        if intake_period_s > 0.0:
            self._intake_reader = reader_node(self, 'intake')
            self._sub_y = take_subscription(self._intake_reader,
                                            self.resolve_topic_name(TOPICS['y']), qos)
            self._sub_ua = take_subscription(self._intake_reader,
                                             self.resolve_topic_name(TOPICS['u_applied']), qos)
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

    # -- inputs ---------------------------------------------------------------------------------
    def _on_y(self, raw) -> None:
        try:
            j, y = decode_raw_scalar(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return
        kn = self.k_next
        if kn is not None and j < kn:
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
            j, u = decode_raw_scalar(raw)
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
            k0, values = decode_raw(raw)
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

    # -- hooks ----------------------------------------------------------------------------------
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

