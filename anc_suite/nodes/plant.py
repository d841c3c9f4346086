"""``plant_simulator`` [plant]: one of the paper's plants as a ROS 2 node.

Publishes ``plant/y`` (y(k)), ``plant/x`` (the reference x(k), a tachometer-like sine at the
disturbance frequency, one-sample frames with y's index, re-sent with y), ``plant/d``
(disturbance-only response d(k)) and ``plant/u`` (the actuation actually applied at k, after the
amplifier limits, the swap and the timeout), and takes u(k) from ``actuation_topic`` (the
registry's controller topics, ``str/u``, ``pdc/u``, ``fxlms/u``; all are subscribed all the time
so a swap needs no discovery and loses no sample).

Modes
-----
``lockstep`` (default): publish y(k), wait for u(k), apply, publish plant/u(k) and y(k+1) — the
loop of :func:`anc_compose.simulate`. While waiting, y(k) (and plant/u(k−1)) are re-sent every
``resend_period_s`` (a subscriber that matched late, or a restarted controller, gets them; the
receivers drop duplicates by index). After ``actuation_timeout_s`` without u(k) the plant applies
u = 0, warns (throttled) and goes on. Before y(0) the plant waits, at most ``start_delay_s``, for
a publisher on ``actuation_topic`` and a subscriber on ``plant/y`` (``wait_for_subscribers``
of them: with a recorder, 2); u(0) itself may take up to
``max(actuation_timeout_s, start_delay_s)`` (the rest of the graph may still be discovering).

``realtime``: a wall-clock timer at the plant's sample rate, started once u(0) came back for the
y(0) published at the start (re-sent every ``resend_period_s``; at most ``start_delay_s``); each
tick applies the latest u
received on ``actuation_topic`` (zero-order hold) for the current sample. A tick at which u(k)
has not arrived counts as *late*; the late fraction is logged every 5 s, available from
:meth:`PlantSimulator.counters` and printed at exit. The sample clock (its own thread) takes the
u messages itself at each tick, from subscriptions on an internal node that is in no executor —
like a DAC latched by the sample clock: no executor wake-up, callback or interpreter-lock hand-over
between the tick thread and the executor thread lies on the y(k) → u(k) path.

Parameter changes take effect at a sample boundary: after u(k) was applied and before y(k+1) is
published (the change is logged with that index k+1).
"""
from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray

from anc_compose.node_params import OPEN_LOOP
from anc_compose.registry import SECTIONS, actuation_topics, driver_codes
from anc_msgs_py import TOPICS, sample_qos
from anc_msgs_py.cdr import decode_scalar
from anc_plants.multichannel import multichannel_class
from anc_suite.ros.consumer import reader_node, take_subscription, take_waiting
from anc_suite.ros.host import HIST_EDGES_US, Histogram, SampleClock, format_histogram
from anc_suite.ros.params import SampleNode
from anc_suite.ros.publish import FramedSamples, ScalarPublisher
from anc_suite.ros.runner import run_node
from anc_suite.ros.switch import ControllerSwitch

__all__ = ['PlantSimulator', 'main', 'PLANT_SPECS', 'DRIVERS', 'histogram_report']

#: lockstep: the plant waits while a running non-driving controller is this many samples behind
#: (below the QoS depth, so that it never loses samples; a controller silent for
#: actuation_timeout_s is not waited for)
LAG_LIMIT = 500

#: open loop, lockstep: samples advanced per timer callback (the executor serves the recorder and
#: other subscribers between batches, so nothing overflows their queues)
OPEN_LOOP_BATCH = 20

#: plant/d (ground truth outside the control loop) goes out in frames of at most this many
#: samples, and a frame is sent once its first sample is this old (s): one publish per frame
#: instead of one per sample
D_FRAME = 50
D_FRAME_S = 0.1

#: realtime: the last this many y(k) → u(k) latencies are kept for the counters (power of 2)
LAT_KEEP = 1 << 16


#: the topics a controller drives the plant on (the registry's, all subscribed all the time)
ACTUATION_TOPICS = actuation_topics()

#: codes of the per-sample ``driver`` record: which topic's u was applied (0 = none: timeout/hold)
DRIVERS = driver_codes()

#: the registry's plant section: the node's own parameters, then (once ``plant`` is read) the
#: plant's physics and schedule, fixed at start
SECTION = SECTIONS['plant']
PLANT_SPECS = SECTION.node_params


def histogram_report(late: list, lat: list) -> str:
    """The tick-lateness and y → u latency histograms (counts in the bins of
    :data:`anc_suite.ros.host.HIST_EDGES_US`) as text and as one JSON line (for tools)."""
    import json

    return '\n'.join([format_histogram(HIST_EDGES_US, late, 'tick lateness'),
                      format_histogram(HIST_EDGES_US, lat, 'y(k) -> u(k) latency'),
                      'timing histograms (json): ' + json.dumps(
                          {'edges_us': list(HIST_EDGES_US), 'tick_lateness': list(late),
                           'u_latency': list(lat)})])


class PlantSimulator(SampleNode):
    """The plant node. See the module docstring for the protocol. A multichannel data plant
    (K actuators × M sensors) is refused here and taken by the realtime host's plant
    (:attr:`MULTICHANNEL`).

    Parameters
    ----------
    node_name : str
        Node name (default ``plant``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values (``--ros-args -p``/``--params-file`` work as usual).
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (``context=``, ``namespace=``, …).
    """

    #: whether this node runs a multichannel plant (the realtime host's does)
    MULTICHANNEL = False

    def __init__(self, node_name: str = 'plant', *, parameter_overrides=None, **node_kwargs):
        #: realtime: the tick thread and the executor thread (parameter changes) share state
        self._lock = threading.RLock()
        self._sclock: SampleClock | None = None     # realtime: the sample clock
        self._tick_stop = threading.Event()
        self._rt_reader: Node | None = None  # realtime: the node of the sample clock's u subscriptions
        self._rt_subs: dict[str, Subscription[Any]] = {}
        super().__init__(node_name, PLANT_SPECS, parameter_overrides=parameter_overrides,
                         **node_kwargs)
        self.plant = self._build_plant()
        #: (M sensors, K actuators): (1, 1) for the paper's plants
        self.channels = (int(getattr(self.plant, 'sensors', 1)),
                         int(getattr(self.plant, 'actuators', 1)))
        self.mode = self.param('mode')
        self.actuation_topic = self.param('actuation_topic')
        self.timeout_s = float(self.param('actuation_timeout_s'))
        self.resend_s = float(self.param('resend_period_s'))
        self.max_samples = int(self.param('max_samples'))
        self.dt = float(self.plant.dt)

        qos = sample_qos()
        self._pub_y = ScalarPublisher(self, TOPICS['y'], qos)
        self._pub_x = ScalarPublisher(self, TOPICS['x'], qos)
        self._pub_d = ScalarPublisher(self, TOPICS['d'], qos)
        self._pub_u = ScalarPublisher(self, TOPICS['u_applied'], qos)
        self._n = {'samples': 0, 'timeouts': 0, 'resends': 0, 'duplicates': 0, 'late': 0,
                   'bad_messages': 0, 'ticks': 0, 'late_ticks': 0, 'held': 0, 'held_back': 0,
                   'overruns': 0, 'late_runs': 0, 'late_run_max': 0, 'late_run_max_at': -1}
        self._late_run = 0          # realtime: consecutive late ticks so far

        self._ubuf: dict[str, dict[int, float]] = {t: {} for t in ACTUATION_TOPICS}
        self._latest = {t: (-1, 0.0, 0.0) for t in ACTUATION_TOPICS}  # (k, u, wall time)
        if self.mode == 'realtime':
            # taken by the sample clock at each tick (see the module docstring)
            self._rt_reader = reader_node(self, 'u_reader')
            self._rt_subs = {t: take_subscription(self._rt_reader, self.resolve_topic_name(t), qos)
                             for t in ACTUATION_TOPICS}
            self._subs = []
        else:
            self._subs = [self.create_subscription(Float64MultiArray, t, self._make_cb(t), qos,
                                                   raw=True) for t in ACTUATION_TOPICS]

        self.k = 0                  # index of the y published last (awaiting u(k))
        self.started = False
        self.finished = False
        self._yk = 0.0
        self._t_sent = 0.0          # wall time y(k) was first published
        self._t_resent = 0.0
        self._last_ua: float | None = None
        self._t_created = time.monotonic()
        self._done_callbacks: list[Callable[[], object]] = []
        self._boundary_hooks: list[Callable[[int], object]] = []
        self.history: dict[str, np.ndarray] | None = None
        self._t_start: float | None = None
        self._t_end: float | None = None
        self._timed_out: set[int] = set()
        self._rt_lat = np.full(LAT_KEEP, np.nan)   # realtime: y(k) sent → u(k) received (s)
        self._rt_sent = np.zeros(LAT_KEEP)          # realtime: when y(k) was published (epoch s)
        self._h_late, self._h_lat = Histogram(), Histogram()   # realtime: whole-run histograms
        self._d_frames = FramedSamples(self._pub_d, D_FRAME, D_FRAME_S)
        self._peer = {t: (-1, 0.0) for t in ACTUATION_TOPICS}   # non-driving progress (k, time)
        self._peer_live = False
        self._held = False
        self._t_held = 0.0
        #: the switch service (anc_suite.ros.switch) and, while a fade runs, u(k) → the u applied
        self._u_shape: Callable[[int, float], float] | None = None
        self.switch = ControllerSwitch(self)
        self.ready()
        if self.mode == 'lockstep':
            period = min(self.resend_s, self.timeout_s) / 2.0
            self._timer = self.create_timer(max(period, 1e-3), self._watchdog)
        else:
            self._timer = self.create_timer(0.01, self._watchdog)   # waits for the start gate
            self._t_report = 0.0

    def _build_plant(self):
        """The plant of the ``plant`` parameter, its physics declared first; a multichannel one
        only where :attr:`MULTICHANNEL` (ValueError naming where it runs)."""
        chosen = {'plant': self.param('plant')}
        self.declare_specs(SECTION.core_schema(chosen))
        values = self.core_params()
        multi = multichannel_class(chosen['plant'], values)
        if multi is not None and not self.MULTICHANNEL:
            raise ValueError(f"{chosen['plant']}: a multichannel plant (paths of several "
                             'actuators or sensors) runs in realtime_host; the per-sample topics '
                             'between processes carry one channel')
        return (multi or SECTION.core_class(chosen))(**values)

    # -- in-process API ---------------------------------------------------------------------------
    def keep_history(self, n: int) -> None:
        """Keep y, d, x, u (applied), u_cmd (received) and driver arrays of the first ``n``
        samples ((n, M) and (n, K) for a multichannel plant)."""
        M, K = self.channels
        ym, uk = ((n,), (n,)) if (M, K) == (1, 1) else ((n, M), (n, K))
        self.history = {'y': np.full(ym, np.nan), 'd': np.full(ym, np.nan),
                        'x': np.full(n, np.nan), 'u': np.full(uk, np.nan),
                        'u_cmd': np.full(uk, np.nan), 'driver': np.zeros(n, dtype=np.int8)}
        self._hn = n

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until every subscriber acknowledged the samples published so far."""
        end = time.monotonic() + timeout_s
        ok = True
        for pub in (self._pub_u, self._pub_y, self._pub_x, self._pub_d):
            ok = pub.wait_acked(max(0.0, end - time.monotonic())) and ok
        return ok

    def realtime_priority(self) -> int:
        """Console script: SCHED_FIFO priority to run with (realtime mode only)."""
        return int(self.param('realtime_priority')) if self.mode == 'realtime' else 0

    def on_done(self, callback) -> None:
        """Call ``callback()`` once the plant has run ``max_samples``."""
        self._done_callbacks.append(callback)

    def on_boundary(self, callback) -> None:
        """Call ``callback(k)`` at every sample boundary, before y(k) is published (in-process
        hooks such as :meth:`anc_suite.ros.graph.NodeGraph.set_parameters`)."""
        self._boundary_hooks.append(callback)

    def _response_at_tone(self) -> dict:
        """The true u→y response at the disturbance frequency now (``gain_at_tone``,
        ``phase_deg_at_tone``): the ground truth for a controller's model (the PDC's
        ``core_model_gain_at_tone``); empty for a plant without a tone or a linear model."""
        plant = self.plant
        f = getattr(plant, 'params', {}).get('disturbance_frequency_hz')
        if f is None or not hasattr(plant, 'frequency_response') or self.channels != (1, 1):
            return {}
        try:
            g = complex(plant.frequency_response(float(f))[0])
        except (ValueError, np.linalg.LinAlgError):
            return {}
        return {'gain_at_tone': abs(g), 'phase_deg_at_tone': float(np.degrees(np.angle(g)))}

    def counters(self) -> dict:
        """samples, timeouts, resends, duplicates, late (u for a past sample), bad_messages;
        realtime: ticks, late_ticks (u(k) missing at its tick), held (no u received yet /
        timed out: u = 0), late_fraction = late_ticks / (ticks − held), late_runs (runs of
        consecutive late ticks), late_run_max and late_run_max_at (the longest run and its first
        tick), overruns (the clock itself woke more than a period late); plus samples_per_s and
        the true response at the tone (gain_at_tone, phase_deg_at_tone)."""
        out: dict[str, float] = dict(self._n)
        out.update(self._response_at_tone())
        lat = self._rt_lat[np.isfinite(self._rt_lat)]
        out['u_latency_p50_us'] = float(np.percentile(lat, 50)) * 1e6 if lat.size else math.nan
        out['u_latency_p99_us'] = float(np.percentile(lat, 99)) * 1e6 if lat.size else math.nan
        live = self._n['ticks'] - self._n['held']
        out['late_fraction'] = (self._n['late_ticks'] / live) if live > 0 else 0.0
        if self._t_start is not None:
            end = self._t_end if self._t_end is not None else time.monotonic()
            out['samples_per_s'] = self._n['samples'] / max(end - self._t_start, 1e-9)
        return out

    def exit_report(self) -> str:
        c = self.counters()
        text = (f'plant: {c["samples"]} samples, {c["timeouts"]} timeouts, {c["resends"]} resends, '
                f'{c["duplicates"]} duplicate and {c["late"]} late u messages')
        if self.mode == 'realtime':
            text += (f'; realtime: {c["ticks"]} ticks, {c["late_ticks"]} late '
                     f'(late fraction {c["late_fraction"]:.4f}), {c["held"]} held (no u yet), '
                     f'{c["overruns"]} clock overruns, y(k) -> u(k) latency p50 '
                     f'{c["u_latency_p50_us"]:.0f} us, p99 {c["u_latency_p99_us"]:.0f} us, '
                     f'{c["late_runs"]} runs of late ticks (longest {c["late_run_max"]} from '
                     f'k={c["late_run_max_at"]})')
            text += '\n' + histogram_report(self._h_late.counts, self._h_lat.counts)
        return text

    # -- parameters -----------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        for name in changes:
            if self._specs[name].read_only:
                raise ValueError(f'{name} is read-only')

    def apply_changes(self, changes: dict, k: int) -> None:
        if 'actuation_topic' in changes:
            self.actuation_topic = changes['actuation_topic']
            self._sync_open_timer()
        if 'actuation_timeout_s' in changes:
            self.timeout_s = float(changes['actuation_timeout_s'])
        if 'resend_period_s' in changes:
            self.resend_s = float(changes['resend_period_s'])
        if 'max_samples' in changes:
            self.max_samples = int(changes['max_samples'])

    # -- start ----------------------------------------------------------------------------------
    def gate_open(self) -> bool:
        """True when a controller publishes on actuation_topic (open loop: none needed) and someone
        listens to plant/y."""
        return ((self.actuation_topic == OPEN_LOOP or self.count_publishers(self.actuation_topic) > 0)
                and self._pub_y.subscription_count() >= self._subscribers_wanted())

    def _subscribers_wanted(self) -> int:
        return max(1, int(self.param('wait_for_subscribers')))

    def begin_run(self) -> float | None:
        """Once per node: reset the plant to y(0) at sample 0 and start the run's wall time,
        which it returns; None when the run has begun already."""
        if self.started:
            return None
        self.started = True
        self._yk = self.plant.reset(int(self.param('seed')))
        self.k = 0
        self._t_start = t0 = time.monotonic()
        return t0

    def start(self) -> None:
        """Publish y(0) (lockstep) or start the sample clock (realtime)."""
        if self.begin_run() is None:
            return
        # plant/x and plant/d always go out (transient-local): a recorder that matches after the
        # start still gets them from k = 0
        if self.mode == 'realtime':
            self._t_report = time.monotonic()
            if self.actuation_topic == OPEN_LOOP:
                self._start_clock()
            else:
                # the clock starts once u(0) is back (see _watchdog): both directions of the loop
                # are matched and the controller is running, so it starts in step, not with a
                # backlog of samples published while the graph was still discovering
                self._t_armed = self._t_resent = time.monotonic()
        else:
            self._open_timer = self.create_timer(1e-3, self._open_loop)
            self._sync_open_timer()
        self._publish_sample()

    def _sync_open_timer(self) -> None:
        """Lockstep: the open-loop timer runs only while ``actuation_topic`` is ``none`` (closed
        loop it would fire 1000 times a second for nothing; the EventsExecutor alone spends
        ≈ 13 µs of ``inspect.signature`` on each timer call, ≈ 2 % of the graph's time)."""
        timer = getattr(self, '_open_timer', None)
        if timer is None:
            return
        if self.actuation_topic == OPEN_LOOP and not self.finished:
            if timer.is_canceled():
                timer.reset()
        elif not timer.is_canceled():
            timer.cancel()

    def _start_clock(self) -> None:
        """The sample clock (:class:`~anc_suite.ros.host.SampleClock`, its own thread): tick k
        at t_start + (k + 1)·dt, absolute deadlines, a missed period counted as an overrun; the
        garbage collector left as it is (the plant's own samples are its only load)."""
        self._timer.cancel()
        self._t_start = time.monotonic()
        self._sclock = SampleClock(self.dt, self._clock_tick, name='plant-tick', hold_gc=False)
        self._sclock.start()

    def _arm_clock(self, now: float) -> None:
        """Realtime, before the clock runs: start it when u(0) arrived (or after
        ``start_delay_s`` without it: the ticks are then counted as held until a u arrives);
        until then re-send y(0) every ``resend_period_s``."""
        with self._lock:
            self._take_u(now)
        if (self._latest.get(self.actuation_topic, (-1,))[0] >= 0
                or now - self._t_armed >= float(self.param('start_delay_s'))):
            self._start_clock()
        elif now - self._t_resent >= self.resend_s:
            self._n['resends'] += 1
            self._pub_y.publish(self.k, self._yk)
            self._pub_x.publish(self.k, self.plant.x)
            self._t_resent = now

    def _open_loop(self) -> None:
        """Lockstep with ``actuation_topic: none``: advance with u = 0, a batch per callback."""
        for _ in range(OPEN_LOOP_BATCH):
            if (self.finished or self._held or not self.started
                    or self.actuation_topic != OPEN_LOOP):
                return
            self._advance(0.0, None)

    def _publish_sample(self) -> None:
        k = self.k
        if self._boundary_hooks:
            for hook in self._boundary_hooks:
                hook(k)
        if self.has_pending:
            self.apply_pending(k)
        yk = self._yk
        h = self.history
        if h is not None and k < self._hn:
            h['y'][k] = yk
            h['d'][k] = self.plant.d
            h['x'][k] = self.plant.x
        self._pub_x.publish(k, self.plant.x)
        self._pub_y.publish(k, yk)
        now = time.monotonic()
        self._d_frames.push(k, self.plant.d, now)
        self._t_sent = self._t_resent = now
        if self.mode == 'realtime':
            self._rt_sent[k & (LAT_KEEP - 1)] = time.time()

    def flush_frames(self) -> dict:
        """Send the plant/d samples still held (the node is stopping); ``{topic: frames sent}``."""
        self._d_frames.flush()
        return {self._d_frames.topic: self._d_frames.sent}

    # -- lockstep -------------------------------------------------------------------------------
    def _make_cb(self, topic: str):
        """Lockstep: the executor callback of an actuation topic (realtime: see _take_u)."""
        buf = self._ubuf[topic]
        n = self._n

        def cb(raw):
            try:
                j, u = decode_scalar(raw)
            except ValueError:
                n['bad_messages'] += 1
                return
            if topic != self.actuation_topic:
                peer = self._peer
                if j > peer[topic][0]:
                    peer[topic] = (j, time.monotonic())
                if self._held and not self._lagging(self.k):
                    self._release()
            if j < self.k or j in buf:
                if topic == self.actuation_topic:
                    # a past sample: a re-sent reply (duplicate) or one after the timeout (late)
                    n['late' if j in self._timed_out else 'duplicates'] += 1
                return
            if topic == self.actuation_topic and j == self.k and self.started and not self.finished:
                self._advance(u, topic)
                self._drain()
            else:
                buf[j] = u
                if len(buf) > 4096:
                    for key in [key for key in buf if key < self.k]:
                        del buf[key]
        return cb

    def _drain(self) -> None:
        """After advancing, the (maybe new) driving topic may already hold u(k)."""
        while not self.finished:
            buf = self._ubuf.get(self.actuation_topic)     # None: open loop ('none')
            if not buf:
                return
            u = buf.pop(self.k, None)
            if u is None:
                return
            self._advance(u, self.actuation_topic)

    def _advance(self, u: float, topic) -> None:
        k = self.k
        if self._u_shape is not None:
            u = self._u_shape(k, u)
        plant = self.plant
        self._yk = plant.step(u)
        ua = plant.u_applied
        self._last_ua = ua
        h = self.history
        if h is not None and k < self._hn:
            h['u_cmd'][k] = u
            h['u'][k] = ua
            h['driver'][k] = DRIVERS.get(topic, 0)
        self._pub_u.publish(k, ua)
        self._n['samples'] += 1
        self.k = k + 1
        for buf in self._ubuf.values():
            if buf:
                buf.pop(k, None)
        if self.max_samples and self.k >= self.max_samples:
            self._finish()
            return
        if self._peer_live and self._lagging(self.k):
            self._held = True          # let a running, non-driving controller catch up
            self._t_held = time.monotonic()
            self._n['held_back'] += 1
            return
        self._publish_sample()

    def _lagging(self, k: int) -> bool:
        """A non-driving controller that answered within actuation_timeout_s is more than
        LAG_LIMIT samples behind sample k (it would start losing samples)."""
        now = None
        for topic, (j, t_rx) in self._peer.items():
            if topic == self.actuation_topic or j < 0 or k - j <= LAG_LIMIT:
                continue
            now = time.monotonic() if now is None else now
            if now - t_rx < self.timeout_s:
                return True
        return False

    def _release(self) -> None:
        self._held = False
        self._publish_sample()
        self._drain()

    def _finish(self) -> None:
        self.finished = True
        self._d_frames.flush()
        self._t_end = time.monotonic()
        self._timer.cancel()
        self._tick_stop.set()
        if getattr(self, '_open_timer', None) is not None:
            self._open_timer.cancel()
        if not getattr(self, 'console_script', False):   # (the console script prints it at exit)
            self.get_logger().info(self.exit_report())
        for cb in self._done_callbacks:
            cb()

    def _watchdog(self) -> None:
        now = time.monotonic()
        self._d_frames.flush_if_old(now)
        if not self.started:
            if self.gate_open():
                self.start()
            elif now - self._t_created >= float(self.param('start_delay_s')):
                have, want = self._pub_y.subscription_count(), self._subscribers_wanted()
                if have < want and int(self.param('wait_for_subscribers')) > 0:
                    self.get_logger().warning(
                        f'starting after start_delay_s with {have} of the {want} subscribers on '
                        'plant/y asked for (wait_for_subscribers): the missing ones may lack the '
                        'first samples')
                self.start()
            return
        if self.mode == 'realtime' and self._sclock is None and not self.finished:
            self._arm_clock(now)
            return
        if self.finished or self.mode != 'lockstep' or self.actuation_topic == OPEN_LOOP:
            return
        self._peer_live = any(j >= 0 and now - t < self.timeout_s
                              for topic, (j, t) in self._peer.items() if topic != self.actuation_topic)
        if self._held:
            if not self._lagging(self.k) or now - self._t_held >= self.timeout_s:
                self._release()
            return
        # u(0) may wait for the whole graph to be discovered: up to start_delay_s
        limit = self.timeout_s if self.k else max(self.timeout_s, float(self.param('start_delay_s')))
        if now - self._t_sent >= limit:
            self._n['timeouts'] += 1
            self.get_logger().warning(
                f'no u({self.k}) on {self.actuation_topic} within {self.timeout_s:g} s: applying u = 0 '
                f'({self._n["timeouts"]} timeouts so far)', throttle_duration_sec=2.0)
            self._timed_out.add(self.k)
            if len(self._timed_out) > 10000:
                self._timed_out.clear()
            self._advance(0.0, None)
            self._drain()
        elif now - self._t_resent >= self.resend_s:
            self._n['resends'] += 1
            if self.k > 0 and self._last_ua is not None:
                self._pub_u.publish(self.k - 1, self._last_ua)
            self._pub_x.publish(self.k, self.plant.x)
            self._pub_y.publish(self.k, self._yk)
            self._t_resent = now

    # -- realtime -------------------------------------------------------------------------------
    def _clock_tick(self, k: int, deadline: float) -> None:
        """One tick of the sample clock: its lateness, then the sample (under the lock the
        executor thread's parameter changes take too)."""
        clock = self._sclock
        assert clock is not None             # its own callback
        self._h_late.add(time.monotonic() - deadline)
        self._n['overruns'] = clock.overruns
        with self._lock:
            if self.finished or self._tick_stop.is_set():
                clock.stop_event.set()
                return
            self._tick()

    def _post_set(self, parameters) -> None:
        with self._lock:                   # the tick thread applies the queue
            super()._post_set(parameters)

    def schedule_parameters(self, changes: dict, at_sample: int) -> None:
        with self._lock:
            super().schedule_parameters(changes, at_sample)

    def destroy_node(self):
        switch = getattr(self, 'switch', None)       # (None: the node failed to build)
        if switch is not None:
            switch.close()
        self._tick_stop.set()
        if self._sclock is not None:
            self._sclock.stop()              # (a no-op join from the clock's own thread)
        if self._rt_reader is not None:
            with self._lock:
                self._rt_reader.destroy_node()
                self._rt_reader = None
                self._rt_subs = {}
        return super().destroy_node()

    def _take_u(self, now: float) -> None:
        """Realtime: take every u message that arrived since the last tick (all actuation topics,
        so a swap finds the other controller's latest u), keep the newest per topic, count past
        samples (late) and malformed messages, and note the y(k) → u(k) latency of the driving
        topic from the middleware's receive time stamp."""
        n = self._n
        latest = self._latest
        k = self.k
        for topic, sub in self._rt_subs.items():
            driving = topic == self.actuation_topic
            for raw, info in take_waiting(sub):
                try:
                    j, u = decode_scalar(raw)
                except ValueError:
                    n['bad_messages'] += 1
                    continue
                if j > latest[topic][0]:
                    latest[topic] = (j, u, now)
                    if driving and 0 <= k - j < LAT_KEEP:
                        rx = info.get('received_timestamp') or time.time_ns()
                        i = j & (LAT_KEEP - 1)
                        self._rt_lat[i] = lat = rx * 1e-9 - self._rt_sent[i]
                        self._h_lat.add(lat)
                if driving and j < k:
                    n['late'] += 1

    def _tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        self._take_u(now)
        n = self._n
        n['ticks'] += 1
        topic = self.actuation_topic
        j, u, t_rx = self._latest.get(topic, (-1, 0.0, 0.0))
        if topic == OPEN_LOOP:
            n['held'] += 1
            u, src = 0.0, None
        elif j < 0 or now - t_rx > self.timeout_s:
            if j >= 0:
                n['timeouts'] += 1
                self.get_logger().warning(f'no u on {topic} for {self.timeout_s:g} s: applying u = 0',
                                       throttle_duration_sec=2.0)
            n['held'] += 1
            u, src = 0.0, None
        else:
            src = topic
            if j != self.k:
                n['late_ticks'] += 1     # u(k) missed its tick: the last u is held
                self._late_run += 1
                if self._late_run == 1:
                    n['late_runs'] += 1
                if self._late_run > n['late_run_max']:
                    n['late_run_max'] = self._late_run
                    n['late_run_max_at'] = self.k - self._late_run + 1
            else:
                self._late_run = 0
        self._advance(u, src)
        if now - self._t_report >= 5.0 and not self.finished:
            self._t_report = now
            c = self.counters()
            self.get_logger().info(f'realtime: {c["ticks"]} ticks, late fraction {c["late_fraction"]:.4f}')


def main(argv=None) -> int:
    """Console script ``plant_simulator``."""
    return run_node(PlantSimulator, argv, name='plant_simulator')


if __name__ == '__main__':
    sys.exit(main())
