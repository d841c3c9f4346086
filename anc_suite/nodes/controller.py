"""The shared controller node: a controller of the registry (:data:`anc_compose.registry.CONTROLLERS`)
as a ROS 2 node.

A controller node subscribes ``plant/y``, ``plant/u`` (the applied actuation), with
``model_source: topic`` ``identifier/model`` and, for a controller that takes the dither,
``dither/delta`` (``dither_source: topic``); it publishes u(k) on its registry topic
(``<name>/u``). Sample k is computed when y(k), u_applied(k−1) (k > 0) and the awaited inputs
of k are in — the order of :func:`anc_compose.simulate`, so lockstep runs are sample for sample
identical to it. The core's ``step(y, u_prev=…, dither=…, theta=…)`` does the work.

Split form (``model_source: topic``): the model of sample k is awaited when
``k % model_every == 0``; if it does not arrive within ``input_timeout_s`` the node holds the
last model (``model_fallback: hold``) or falls back to the core's own estimator started from it
(``internal``, the core's ``load_model``), warns, and re-engages as soon as the identifier
publishes again. A missing dither sample is replaced by 0 after ``input_timeout_s`` (counted in
``dither_missing``).

A controller that is not driving the plant keeps running: it sees y and the u that was actually
applied, so it stays identified and can take over at a swap. A subclass sets :attr:`kind` (the
registry name) and adds what its core publishes besides u (:meth:`setup_outputs`,
:meth:`published`).
"""
from __future__ import annotations

import threading
from typing import Any

import numpy as np
from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray

from anc_compose.registry import CONTROLLERS
from anc_control.schema import Schema
from anc_msgs_py import TOPICS, decode_model, model_qos, sample_qos
from anc_suite.ros.consumer import SampleConsumer
from anc_suite.ros.host import apply_at_boundary
from anc_suite.ros.lifecycle import LIFECYCLE_PARAMS, ManagedNode
from anc_suite.ros.publish import ScalarPublisher

__all__ = ['ControllerNode', 'ModelInput']


class ModelInput:
    """The ``identifier/model`` input of a controller: buffering, awaiting, hold and fallback."""

    def __init__(self, node: SampleConsumer, n_params):
        self.node = node
        self.n_params = n_params      # callable → current n + m expected
        self.buf: dict[int, np.ndarray] = {}
        self.held: np.ndarray | None = None
        self.lost = False
        self.counts = {'models': 0, 'model_mismatch': 0, 'model_timeouts': 0, 'bad_models': 0}
        self.sub: Subscription[Any] | None = None

    def ensure(self) -> None:
        """Subscribe to identifier/model (only when the split form is used: no cost otherwise)."""
        if self.sub is None:
            self.sub = self.node.create_subscription(Float64MultiArray, TOPICS['model'],
                                                     self._on_model, model_qos())

    def _on_model(self, msg) -> None:
        try:
            frame = decode_model(msg)
        except ValueError:
            self.counts['bad_models'] += 1
            return
        node = self.node
        kn = node.k_next
        if kn is not None and frame.k < kn:
            return
        self.counts['models'] += 1
        self.buf[frame.k] = frame.theta
        if len(self.buf) > 1000:
            for old in sorted(self.buf)[:500]:
                del self.buf[old]
        if self.lost:
            self.lost = False
            node.get_logger().info(f'identifier/model back at k={frame.k}: using the identifier again')
        node.on_extra_input()

    def awaited(self, k: int, every: int) -> bool:
        return not self.lost and k % every == 0

    def ready(self, k: int, every: int) -> bool:
        return not self.awaited(k, every) or k in self.buf

    def take(self, k: int) -> np.ndarray | None:
        """The model to use at k (the awaited one, else the held one); None → none yet."""
        th = self.buf.pop(k, None)
        if th is not None:
            if th.size != self.n_params():
                self.counts['model_mismatch'] += 1
                self.node.get_logger().warning(
                    f'identifier/model has {th.size} coefficients, this node needs '
                    f'{self.n_params()} (n + m): ignored', throttle_duration_sec=5.0)
            else:
                self.held = th
        for old in [j for j in self.buf if j < k]:
            del self.buf[old]
        return self.held

    def timeout(self, k: int, fallback: str) -> None:
        self.lost = True
        self.counts['model_timeouts'] += 1
        what = ('holding the last model' if fallback == 'hold' or self.held is None
                else 'falling back to the own estimator')
        if self.held is None:
            what = 'no model received yet: using the own estimator'
        self.node.get_logger().warning(f'no identifier/model for k={k} within '
                                    f'{self.node.input_timeout_s:g} s: {what}')


class ControllerNode(SampleConsumer, ManagedNode):
    """A controller node over the core of the registry's controller :attr:`kind`.

    Parameters
    ----------
    node_name : str, optional
        Node name (default: the controller's name, ``str``, ``pdc``, …).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values (the section of a parameter file).
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    #: the registry name of the controller: its section, default node name and topics
    kind = ''

    def __init__(self, node_name: str | None = None, *, parameter_overrides=None, **node_kwargs):
        self.entry = CONTROLLERS[self.kind]
        self._host_lock = threading.RLock()
        super().__init__(node_name or self.entry.name, self.node_specs(),
                         parameter_overrides=parameter_overrides, **node_kwargs)
        self.core = self.make_core()
        self.dither_source = self.param('dither_source')    # None: the core takes no dither
        self.model_source = self.param('model_source')
        self.model_every = int(self.param('model_every'))
        self.model_fallback = self.param('model_fallback')
        self.input_timeout_s = float(self.param('input_timeout_s'))
        self.skip_late_u = bool(self.param('skip_late_u'))
        self.skipped_late_u = 0
        qos = sample_qos()
        self._pub = ScalarPublisher(self, self.entry.topic, qos)
        self.setup_outputs(qos)
        self._last = (-1, 0.0, 0.0)           # (k, u, c) of the last sample
        self.history: dict[str, np.ndarray] | None = None
        self._dbuf: dict[int, float] = {}
        self._sub_d: Subscription[Any] | None = None
        self._dither_lost = False
        self.extra = {'dither_missing': 0, 'dither_frames': 0} if self.entry.dither else {}
        self.model = ModelInput(self, lambda: self.core.n + self.core.m)
        #: in a realtime host (:meth:`join_host`): the topic the host knows this node by, the
        #: lock guarding the queue of parameter changes, the framed u stream
        self.host = None
        self.host_topic = self.entry.topic
        self._u_stream: Any = None
        self._inputs_for_sources()
        self.setup_inputs(wake_on_y=self.skip_late_u)
        self.start_watchdog()
        self.ready()
        self.start_lifecycle()          # autostart (default): active, as an unmanaged node

    #: values of u(k) per sample (the host's u stream): K for a multichannel core, whose u is
    #: an array (``u_vector``) even for one actuator
    u_channels = 1
    u_vector = False

    def node_specs(self) -> Schema:
        """The parameters the node declares: the registry section's and the lifecycle's."""
        return self.entry.node_schema() | LIFECYCLE_PARAMS

    def make_core(self):
        """A core from the current parameters."""
        return self.entry.core_class()(**self.core_params())

    # -- lifecycle (anc_suite.ros.lifecycle): inactive = no step, nothing published --------------
    def lifecycle_deactivate(self) -> None:
        """In a realtime host, the driving controller first hands the plant over to the switch's
        fade to 0 (open loop), as a switch that deactivates it does."""
        host = self.host
        switch = getattr(getattr(host, 'owner', None), 'switch', None)
        if host is not None and host.active is self and switch is not None:
            from anc_suite.ros.switch import BEST_EFFORT

            ok, reason = switch.switch([], [self.kind], BEST_EFFORT)
            self.get_logger().info(f'deactivated while driving: {reason}')

    def lifecycle_cleanup(self) -> None:
        """Back to unconfigured: a fresh core from the current parameters (what it learnt is
        gone), no buffered dither or model."""
        with self._host_lock:
            self.core = self.make_core()
            self._dbuf.clear()
            self.model.buf.clear()
            self.model.held = None
            self._last = (-1, 0.0, 0.0)

    # -- hooks of a controller with more outputs ---------------------------------------------
    def setup_outputs(self, qos) -> None:
        """Create the publishers of what the core gives besides u (none here)."""

    def published(self, k: int, u: float) -> None:
        """Sample k is done and u(k) published: publish the rest of its outputs."""

    def republish(self, j: int) -> None:
        """The plant re-sent y(j) of the last sample: send the rest of its outputs again."""

    def host_outputs(self, host) -> None:
        """In a realtime host: make the framed streams of what the core gives besides u."""

    def host_published(self, k: int, u: float) -> None:
        """In a realtime host: sample k is done; push the rest of its outputs."""

    # -- in a realtime host (anc_suite.ros.host) ------------------------------------------------
    def join_host(self, host) -> None:
        """Run inside ``host``'s sample clock: the y, u_applied and dither subscriptions go
        (the host passes y(k), u_applied(k−1) and δ(k) to :meth:`host_step`), u and the other
        outputs go out in the host's frames. The split form (``model_source: topic``) is not
        hosted: ValueError."""
        if self.model_source == 'topic':
            raise ValueError(f'{self.get_name()}: model_source topic (the split form) cannot run '
                             'in the realtime host; use model_source internal')
        reader, self._intake_reader = self._intake_reader, None
        if reader is not None:                 # skip_late_u: the taken intake goes with its node
            reader.destroy_node()
        for name in ('_sub_y', '_sub_ua', '_sub_d', '_wake'):
            sub = getattr(self, name, None)
            gone = reader is not None and name in ('_sub_y', '_sub_ua')     # the reader's
            if sub is not None and not gone:
                self.destroy_subscription(sub)
            setattr(self, name, None)
        self.host = host
        self.defer_change_log = True       # changes are applied on the host's clock
        self._u_stream = host.stream(self._pub, channels=self.u_channels, vector=self.u_vector)
        self.host_outputs(host)
        self.k_next = self.k_first = None

    def _post_set(self, parameters) -> None:
        with self._host_lock:              # the host's clock applies the queue (never waits)
            super()._post_set(parameters)

    def _watchdog(self) -> None:
        self.flush_change_log()
        super()._watchdog()

    def schedule_parameters(self, changes: dict, at_sample: int) -> None:
        with self._host_lock:
            super().schedule_parameters(changes, at_sample)

    def host_step(self, k: int, y: float, u_prev: float | None, delta: float | None,
                  x: float) -> float:
        """The host's clock thread: sample k → u(k) (queued parameter changes first, at the
        boundary), the same computation as :meth:`process` on topics."""
        if self._pending or self._scheduled:
            apply_at_boundary(self, self._host_lock, k)
        if not self.lifecycle_active:
            self.k_next = k + 1            # inactive: no step, nothing pushed
            return 0.0
        if self.k_first is None:
            self.k_first = k
        core = self.core
        if self.dither_source != 'topic':
            delta = None
        u = self.host_core_step(core, k, y, u_prev, delta, x)
        self._last = (k, u, core.c)
        self._u_stream.push(k, u)
        self.host_published(k, u)
        self.processed += 1
        self.k_next = k + 1
        self._record_history(k, core)
        return u

    def _record_history(self, k: int, core) -> None:
        """In-process (:meth:`keep_history`): c(k), δ(k) and d̂(k) of sample k."""
        h = self.history
        if h is not None and k < self._hn:
            h['c'][k] = core.c
            h['dither'][k] = getattr(core, 'dither', 0.0)
            if 'd_hat' in h:
                h['d_hat'][k] = core.d_hat

    def host_core_step(self, core, k: int, y: float, u_prev, delta, x: float) -> float:
        """The core's step in the host (a controller that takes the reference uses ``x``)."""
        return self.step_checked(core, k, y, u_prev=u_prev, dither=delta, theta=None)

    # -- inputs ---------------------------------------------------------------------------------
    def _inputs_for_sources(self) -> None:
        if self.dither_source == 'topic' and self._sub_d is None:
            self._sub_d = self.create_subscription(Float64MultiArray, TOPICS['dither'], self._on_d,
                                                   sample_qos(), raw=True)
        if self.model_source == 'topic':
            self.model.ensure()

    def _on_d(self, raw) -> None:
        k0 = self.buffer_frame(raw, self._dbuf, skip_past=True)
        if k0 is None:
            return
        self.extra['dither_frames'] += 1
        if self._dither_lost:
            self._dither_lost = False
            self.get_logger().info(f'dither/delta back at k={k0}')
        self.on_extra_input()

    def keep_history(self, n: int) -> None:
        """In-process: keep c(k) (the output without dither), δ(k) and, when the core
        estimates it, d̂(k) of the first ``n`` samples (NaN = not processed)."""
        names = ('dither', 'c', 'd_hat') if hasattr(self.core, 'd_hat') else ('dither', 'c')
        self.history = {name: np.full(n, np.nan) for name in names}
        self._hn = n

    # -- parameters -----------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        self.prepared = self.try_configure(self.core, core)

    def apply_changes(self, changes: dict, k: int) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        if core:
            self.configure_core(self.core, core, self.prepared)
            if 'n' in core or 'm' in core:
                self.model.held = None
        for name in ('dither_source', 'model_source', 'model_fallback'):
            if name in changes:
                setattr(self, name, changes[name])
        if 'model_every' in changes:
            self.model_every = int(changes['model_every'])
        if 'input_timeout_s' in changes:
            self.input_timeout_s = float(changes['input_timeout_s'])
        self._inputs_for_sources()

    # -- samples --------------------------------------------------------------------------------
    def extra_ready(self, k: int) -> bool:
        if self.dither_source == 'topic' and not self._dither_lost and k not in self._dbuf:
            return False
        if self.model_source == 'topic':
            return self.model.ready(k, self.model_every)
        return True

    def on_input_timeout(self, k: int) -> bool | None:
        if self.dither_source == 'topic' and k not in self._dbuf:
            if self.extra['dither_frames'] == 0 and self.count_publishers(TOPICS['dither']):
                # start-up: a dither node exists but has not reached us yet (discovery): wait
                self.get_logger().info(f'waiting for the first dither/delta frame (k={k})',
                                       throttle_duration_sec=2.0)
                return True
            self._dither_lost = True
            self.get_logger().warning(
                f'no dither/delta for k={k} within {self.input_timeout_s:g} s: using δ = 0 until it '
                f'is back ({self.extra["dither_frames"]} frames so far, '
                f'{self.count_publishers(TOPICS["dither"])} publishers)')
        if self.model_source == 'topic' and not self.model.ready(k, self.model_every):
            self.model.timeout(k, self.model_fallback)
            held = self.model.held
            if self.model_fallback == 'internal' and held is not None and np.isfinite(held).all():
                self.core.load_model(held)     # the own estimator resumes from it
        return None

    def _dither(self, k: int) -> float | None:
        """δ(k) from dither/delta (0 when it never came); None: no dither input."""
        if self.dither_source != 'topic':
            return None
        delta = self._dbuf.pop(k, None)
        if delta is None:
            self.extra['dither_missing'] += 1
            return 0.0
        return delta

    def process(self, k: int, y: float, u_prev) -> None:
        if not self.lifecycle_active:
            self._dbuf.pop(k, None)        # inactive: the sample is taken, nothing published
            return
        core = self.core
        delta = self._dither(k)
        theta = None
        if self.model_source == 'topic':
            theta = self.model.take(k)
            if self.model.lost and self.model_fallback == 'internal':
                theta = None                  # the own estimator until the identifier is back
        u = self.step_checked(core, k, y, u_prev=u_prev, dither=delta, theta=theta)
        self._last = (k, u, core.c)
        if self.skip_late_u and (k + 1) in self._ybuf:
            self.skipped_late_u += 1       # y(k+1) is in: the plant has moved on without u(k)
        else:
            self._pub.publish(k, u)
        self.published(k, u)
        self._record_history(k, core)

    def on_duplicate(self, j: int) -> None:
        if j == self._last[0] and self.lifecycle_active:
            self._pub.publish(j, self._last[1])
            self.republish(j)

    def on_new_run(self, policy: str) -> None:
        """A new plant run: with ``reset``, a fresh core from the current parameters (the
        state a start gives: a second run equals the first); the inputs of the old run go."""
        self._last = (-1, 0.0, 0.0)
        self._dbuf.clear()
        self.model.buf.clear()
        if policy == 'reset':
            self.core = self.entry.core_class()(**self.core_params())
            self.model.held = None

    def realtime_priority(self) -> int:
        """Console script: the SCHED_FIFO priority to run with."""
        return int(self.param('realtime_priority'))

    def counters(self) -> dict:
        out = self.input_counters()
        out.update(self.extra)
        out.update(self.model.counts)
        out.update(self.core_counters())
        out['skipped_late_u'] = self.skipped_late_u
        return out

    def exit_report(self) -> str:
        c = self.counters()
        tail = (f'{c["dither_missing"]} missing dither samples' if self.entry.dither
                else f'{c["model_timeouts"]} model timeouts')
        skipped = f', {c["skipped_late_u"]} late u skipped' if self.skip_late_u else ''
        return (f'{self.kind}: {c["processed"]} samples, {c["gaps"]} gaps, '
                f'{c["duplicates"]} duplicates, {tail}{skipped}')
