"""The realtime host: controllers composed into the sample clock's loop, the ros2_control way.

One process holds the sample source (the plant simulator, later a hardware adapter) and the
controller and dither nodes. Each stays an rclpy node with its parameters, topics and counters,
but on the sample path the clock calls the active controller's core ``step`` directly (an
in-process shortcut in the spirit of rclcpp's intra-process communication); the topics are
published in frames for the recorder and monitors in other processes, which see every index once.

Clock-agnostic API (any clock calls it per sample or per block)::

    host = ControlHost(owner_node, dt, frame=30)
    host.add_controller(str_node)          # a node with host_topic / host_step (see HostedController)
    host.set_dither(dither_node.host_delta)
    y_stream = host.stream(plant_y_publisher)   # a ScalarPublisher → framed stream
    host.select('str/u')                    # the driving controller (a sample boundary)
    ...
    # per sample k, on the clock thread:
    u = host.control(k, y, x)               # the active controller's u(k) (None active: 0.0)
    ...apply u, read u_applied...
    host.finish(k, u_applied)               # the other controllers, then one frame published

Threading rules: only the clock thread calls :meth:`ControlHost.control`, :meth:`ControlHost.finish`,
:meth:`ControlHost.select` and pushes into streams. Parameter changes are validated on the
executor thread (rclpy's callbacks) and queued; the clock applies them at a sample boundary with
:func:`apply_at_boundary`, which only *tries* the node's lock: a change being queued at that
moment is applied one sample later, the clock never waits. At most one frame is published per
sample (:meth:`FrameStreams.publish_one`), so a tick's work stays bounded.

:class:`SampleClock` is the wall-clock thread (absolute deadlines, 1 µs timer slack, the GIL
switch interval lowered, the garbage collector frozen and disabled while it runs);
:func:`realtime_setup` does the process-wide hygiene (SCHED_FIFO, ``mlockall``, CPU pinning)
and says what it could and could not do. :class:`TickStats` counts late ticks and keeps
histograms of tick lateness and y → u latency.
"""
from __future__ import annotations

import bisect
import ctypes
import gc
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

__all__ = ['HostedController', 'FrameStream', 'FrameStreams', 'ControlHost', 'Histogram',
           'TickStats', 'SampleClock', 'apply_at_boundary', 'realtime_setup', 'HIST_EDGES_US']


class HostedController(Protocol):
    """What the host needs of a controller node (``ControllerNode.join_host`` provides it)."""

    host_topic: str

    def host_step(self, k: int, y: float, u_prev: float | None, delta: float | None,
                  x: float) -> float: ...


def apply_at_boundary(node: Any, lock: Any, k: int) -> bool:
    """On the clock thread, at the boundary before sample ``k``: apply ``node``'s queued parameter
    changes if its ``lock`` is free right now (the executor thread holds it only while queueing a
    change); True when something was applied. Never blocks."""
    if not node.has_pending:
        return False
    if not lock.acquire(blocking=False):
        return False                     # being queued at this instant: the next boundary
    try:
        node.apply_pending(k)
    finally:
        lock.release()
    return True


# --------------------------------------------------------------------------------------------
# framed publishing from the clock thread
class FrameStream:
    """One per-sample topic in frames of ``frame`` samples, pushed by the clock thread.

    ``publisher`` is an :class:`anc_suite.ros.publish.ScalarPublisher` (its ``publish_frame``).
    A frame is closed when full or when the index jumps; closed frames wait in a queue until
    :meth:`FrameStreams.publish_one` sends them (one message per frame). ``channels`` > 1: each
    sample is that many values, a frame is channels × samples."""

    __slots__ = ('pub', 'frame', 'channels', '_buf', '_n', '_k0', 'ready', 'sent')

    def __init__(self, publisher: Any, frame: int, channels: int = 1, vector: bool | None = None):
        if frame < 1:
            raise ValueError(f'frame must be >= 1 sample, got {frame}')
        if channels < 1:
            raise ValueError(f'channels must be >= 1, got {channels}')
        self.pub = publisher
        self.frame = int(frame)
        self.channels = int(channels)
        # vector: each sample an array of ``channels`` values (a multichannel plant's, one
        # channel included); else a scalar
        vector = channels > 1 if vector is None else vector
        self._buf = np.empty((self.frame, channels)) if vector else np.empty(self.frame)
        self._n = 0
        self._k0 = 0
        self.ready: deque[tuple[int, np.ndarray]] = deque()
        self.sent = 0

    def push(self, k: int, value) -> None:
        """Sample k's value (``channels`` values when > 1)."""
        n = self._n
        if n and k != self._k0 + n:
            self.close()
            n = 0
        if not n:
            self._k0 = k
        self._buf[n] = value
        self._n = n + 1
        if self._n == self.frame:
            self.close()

    def close(self) -> None:
        """Queue the samples held as a frame (none: nothing)."""
        if self._n:
            self.ready.append((self._k0, self._buf[:self._n].copy()))
            self._n = 0

    def publish_ready(self) -> int:
        """Publish every queued frame; returns how many."""
        n = 0
        while self.ready:
            k0, values = self.ready.popleft()
            self.pub.publish_frame(k0, values)
            self.sent += 1
            n += 1
        return n

    @property
    def topic(self) -> str:
        return self.pub.pub.topic_name


class FrameStreams:
    """The host's framed streams, published one frame per call of :meth:`publish_one` in turn."""

    def __init__(self, frame: int):
        self.frame = int(frame)
        self.streams: list[FrameStream] = []
        self._next = 0

    def add(self, publisher: Any, frame: int | None = None, channels: int = 1,
            vector: bool | None = None) -> FrameStream:
        s = FrameStream(publisher, self.frame if frame is None else frame, channels, vector)
        self.streams.append(s)
        return s

    def publish_one(self) -> bool:
        """Publish the oldest waiting frame of the next stream (round robin) that has one."""
        streams = self.streams
        n = len(streams)
        for i in range(n):
            s = streams[(self._next + i) % n]
            if s.ready:
                k0, values = s.ready.popleft()
                s.pub.publish_frame(k0, values)
                s.sent += 1
                self._next = (self._next + i + 1) % n
                return True
        return False

    def backlog(self) -> int:
        return sum(len(s.ready) for s in self.streams)

    def flush(self) -> dict:
        """Close and publish everything held (the run is over); ``{topic: frames sent}``."""
        for s in self.streams:
            s.close()
            s.publish_ready()
        return {s.topic: s.sent for s in self.streams}


# --------------------------------------------------------------------------------------------
# timing statistics
#: histogram bin edges (µs) of tick lateness and y → u latency; the last bin is open
HIST_EDGES_US = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0, 200.0, 333.0, 500.0,
                 1000.0, 2000.0, 5000.0, 10000.0, 100000.0)
#: the last this many per-tick values are kept for the percentiles (power of 2)
KEEP = 1 << 17


class Histogram:
    """Counts of values (s) in the bins of :data:`HIST_EDGES_US` (the last bin open; below 0:
    the first bin); :meth:`add` is one bisection and an increment."""

    __slots__ = ('_edges_s', 'counts')

    def __init__(self):
        self._edges_s = [e * 1e-6 for e in HIST_EDGES_US]
        self.counts = [0] * len(HIST_EDGES_US)

    def add(self, value_s: float) -> None:
        self.counts[max(bisect.bisect_right(self._edges_s, value_s) - 1, 0)] += 1


class TickStats:
    """Per-tick timing: lateness (wake-up − deadline), y → u latency (y(k) in hand → u(k) out),
    late ticks (u(k) out more than one period after its tick's deadline), runs of late ticks.

    :meth:`record` costs two bisections and a few stores (no allocation)."""

    def __init__(self, dt: float):
        self.dt = float(dt)
        self._h_late, self._h_lat = Histogram(), Histogram()
        self.hist_lateness = self._h_late.counts
        self.hist_latency = self._h_lat.counts
        self._lat = np.full(KEEP, np.nan)
        self._late_s = np.full(KEEP, np.nan)
        self.n = {'ticks': 0, 'late_ticks': 0, 'late_runs': 0, 'late_run_max': 0,
                  'late_run_max_at': -1, 'overruns': 0}
        self._run = 0
        self.late_at: deque[int] = deque(maxlen=100000)   # tick indices of late ticks

    def record(self, k: int, lateness_s: float, latency_s: float) -> None:
        n = self.n
        i = n['ticks'] & (KEEP - 1)
        n['ticks'] += 1
        self._lat[i] = latency_s
        self._late_s[i] = lateness_s
        self._h_late.add(lateness_s)
        self._h_lat.add(latency_s)
        if lateness_s + latency_s > self.dt:
            n['late_ticks'] += 1
            self.late_at.append(k)
            self._run += 1
            if self._run == 1:
                n['late_runs'] += 1
            if self._run > n['late_run_max']:
                n['late_run_max'] = self._run
                n['late_run_max_at'] = k - self._run + 1
        else:
            self._run = 0

    def late_between(self, k0: int, k1: int) -> int:
        """Late ticks with index in [k0, k1)."""
        return sum(1 for k in self.late_at if k0 <= k < k1)

    def counters(self) -> dict:
        out: dict[str, Any] = dict(self.n)
        out['late_fraction'] = self.n['late_ticks'] / self.n['ticks'] if self.n['ticks'] else 0.0
        for name, arr in (('u_latency', self._lat), ('tick_lateness', self._late_s)):
            v = arr[np.isfinite(arr)]
            for p in (50, 99):
                out[f'{name}_p{p}_us'] = float(np.percentile(v, p)) * 1e6 if v.size else math.nan
            out[f'{name}_max_us'] = float(v.max()) * 1e6 if v.size else math.nan
        out['histograms'] = self.histograms()
        return out

    def histograms(self) -> dict:
        """``{'edges_us': [...], 'tick_lateness': counts, 'u_latency': counts}`` (bin i holds
        edges[i] ≤ v < edges[i+1]; the last bin is open)."""
        return {'edges_us': list(HIST_EDGES_US), 'tick_lateness': list(self.hist_lateness),
                'u_latency': list(self.hist_latency)}


def format_histogram(edges_us, counts, label: str) -> str:
    """One text line per non-empty bin: ``label  lo-hi us  count  share``."""
    total = sum(counts) or 1
    lines = [f'{label} histogram ({sum(counts)} ticks):']
    for i, c in enumerate(counts):
        if not c:
            continue
        hi = f'{edges_us[i + 1]:g}' if i + 1 < len(edges_us) else 'inf'
        lines.append(f'  {edges_us[i]:>7g} - {hi:>7} us  {c:>9d}  {100.0 * c / total:7.3f} %')
    return '\n'.join(lines)


# --------------------------------------------------------------------------------------------
# the host
class ControlHost:
    """The controllers and the dither of one sample source, called by its clock.

    Parameters
    ----------
    owner : rclpy.node.Node
        The sample source's node (logging).
    dt : float
        Sample period (s): what a late tick is measured against.
    frame : int
        Samples per frame of the published streams (e.g. 10 ms worth).
    """

    def __init__(self, owner: Any, dt: float, frame: int):
        self.owner = owner
        self.dt = float(dt)
        self.streams = FrameStreams(frame)
        self.controllers: dict[str, HostedController] = {}
        self.active: HostedController | None = None
        self.active_topic: str | None = None
        self._others: list[HostedController] = []
        self._dither: Callable[[int], float] | None = None
        self._u_prev: float | None = None
        self._y = self._x = 0.0
        #: u(k) without a driving controller: 0.0, or K zeros for a plant of K actuators
        self.zero_u: Any = 0.0
        self._delta: float | None = None
        self.stats = TickStats(dt)

    def add_controller(self, ctrl: HostedController) -> None:
        """Compose a controller node (its ``join_host(self)`` must have run)."""
        self.controllers[ctrl.host_topic] = ctrl
        self.select(self.active_topic)

    def set_dither(self, delta: Callable[[int], float] | None) -> None:
        """``delta(k)`` → δ(k), called once per sample before the controllers."""
        self._dither = delta

    def stream(self, publisher: Any, frame: int | None = None, channels: int = 1,
               vector: bool | None = None) -> FrameStream:
        """A framed stream over a ScalarPublisher (push from the clock thread); ``channels``
        values a sample, an array (``vector``, default: channels > 1) or a scalar."""
        return self.streams.add(publisher, frame, channels, vector)

    def select(self, topic: str | None) -> None:
        """The controller publishing on ``topic`` drives (None / unknown: none, u = 0); call at
        a sample boundary on the clock thread."""
        self.active_topic = topic
        self.active = self.controllers.get(topic) if topic is not None else None
        self._others = [c for c in self.controllers.values() if c is not self.active]

    def control(self, k: int, y: float, x: float = math.nan) -> float:
        """u(k) of the active controller from y(k) (and x(k)); :attr:`zero_u` without one.
        With a multichannel plant y(k) and u(k) are arrays (M and K values)."""
        self._y, self._x = y, x
        self._delta = self._dither(k) if self._dither is not None else None
        active = self.active
        if active is None:
            return self.zero_u
        return active.host_step(k, y, self._u_prev, self._delta, x)

    def finish(self, k: int, u_applied: float, deadline: float | None = None) -> None:
        """After u(k) was applied: the non-driving controllers take sample k (they stay
        identified for a swap), then one waiting frame is published — on a sample clock
        (``deadline``: tick k's, time.monotonic) only while less than half the period has
        gone since the deadline, so that a publish does not push the next tick late (the frames
        wait for a quieter tick; there are several ticks for each frame)."""
        for c in self._others:
            c.host_step(k, self._y, self._u_prev, self._delta, self._x)
        self._u_prev = u_applied
        if deadline is None or time.monotonic() - deadline < 0.5 * self.dt:
            self.streams.publish_one()

    def block(self, k0: int, y: np.ndarray, apply: Callable[[int, float], float],
              x: np.ndarray | None = None) -> np.ndarray:
        """A block clock (audio callback): u(k0 … k0+len(y)−1). ``apply(k, u)`` applies u(k)
        and returns the u actually applied (e.g. after clipping)."""
        out = np.empty(len(y))
        for i in range(len(y)):
            k = k0 + i
            u = self.control(k, float(y[i]), math.nan if x is None else float(x[i]))
            out[i] = u
            self.finish(k, apply(k, u))
        return out

    def flush(self) -> dict:
        return self.streams.flush()


# --------------------------------------------------------------------------------------------
# the wall clock and the process's real-time hygiene
#: the interpreter's thread switch interval while a sample clock runs (s)
SWITCH_INTERVAL_S = 1e-4


def _low_timer_slack() -> None:
    """Linux: 1 µs timer slack for the calling thread (default 50 µs). Best effort."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)      # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass


def realtime_setup(priority: int = 0, cpu: int = -1, lock_memory: bool = True) -> list[str]:
    """Process-wide real-time hygiene, best effort; returns one line per measure saying what
    was done or why not. ``cpu`` ≥ 0 pins the process (every thread) to that CPU; ``priority``
    > 0 asks SCHED_FIFO for every thread (needs CAP_SYS_NICE / an rtprio limit); ``lock_memory``
    asks ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (needs CAP_IPC_LOCK or a large memlock limit)."""
    out = []
    if cpu >= 0:
        try:
            tids = os.listdir('/proc/self/task')
            for tid in tids:
                os.sched_setaffinity(int(tid), {cpu})
            out.append(f'cpu_affinity: pinned to CPU {cpu} ({len(tids)} threads)')
        except (OSError, ValueError) as exc:
            out.append(f'cpu_affinity {cpu}: not possible ({exc})')
    if lock_memory:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(3) == 0:            # MCL_CURRENT | MCL_FUTURE
                out.append('lock_memory: mlockall done (no page faults on the sample path)')
            else:
                err = ctypes.get_errno()
                out.append(f'lock_memory: mlockall not permitted ({os.strerror(err)}; needs '
                           'CAP_IPC_LOCK or ulimit -l unlimited); memory may be paged')
        except (OSError, AttributeError) as exc:
            out.append(f'lock_memory: mlockall unavailable ({exc})')
    if priority > 0:
        out.append(set_fifo(priority))
    return out


def set_fifo(priority: int, tid: int = 0) -> str:
    """SCHED_FIFO ``priority`` for thread ``tid`` (0 = the caller); the message says the outcome."""
    if not hasattr(os, 'sched_setscheduler'):
        return f'realtime_priority {priority}: no SCHED_FIFO on this platform'
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
        return f'realtime_priority: SCHED_FIFO {priority} for thread {tid or threading.get_native_id()}'
    except (PermissionError, OSError) as exc:
        return (f'realtime_priority {priority}: SCHED_FIFO not permitted ({exc.strerror or exc}; '
                'needs CAP_SYS_NICE or an rtprio limit, e.g. `ulimit -r 99` / limits.conf); '
                'normal scheduling')


class _Clocks:
    """The process's running sample clocks (the host's and the plant node's own): while any runs,
    the interpreter's thread switch interval is at most :data:`SWITCH_INTERVAL_S` (the executor
    thread must hand the GIL over at the deadline: a holder is asked to release it after 5 ms by
    default), and while any that asks for it runs, the garbage collector is held (what exists is
    frozen, collection off). The first clock to start saves the settings it changes, the last to
    stop restores them."""

    def __init__(self):
        self._lock = threading.Lock()
        self._running: list = []
        self._holding_gc: list = []
        self._interval = 0.0
        self._gc_enabled = True

    def start(self, owner, hold_gc: bool = False) -> None:
        with self._lock:
            if not self._running:
                self._interval = sys.getswitchinterval()
            self._running.append(owner)
            sys.setswitchinterval(min(self._interval, SWITCH_INTERVAL_S))
            if hold_gc:
                if not self._holding_gc:
                    self._gc_enabled = gc.isenabled()
                    gc.collect()
                    gc.freeze()             # what exists now is never scanned again
                    gc.disable()
                self._holding_gc.append(owner)

    def stop(self, owner) -> None:
        with self._lock:
            self._running.remove(owner)
            if owner in self._holding_gc:
                self._holding_gc.remove(owner)
                if not self._holding_gc:
                    gc.unfreeze()
                    if self._gc_enabled:
                        gc.enable()
            if not self._running:
                sys.setswitchinterval(self._interval)


#: every running sample clock of the process
CLOCKS = _Clocks()


class SampleClock:
    """A wall-clock sample clock on its own thread: ``tick(k, t_deadline)`` at
    t_start + k·dt (absolute deadlines, no drift), slept to with a 1 µs timer slack.

    A tick that starts more than ``dt`` after its deadline is an overrun (counted); the clock
    then restarts from now instead of firing the missed ticks back to back. While the clock runs
    the GIL switch interval is :data:`SWITCH_INTERVAL_S` (the executor thread hands the GIL over
    in time) and (``hold_gc``) the garbage collector is frozen and disabled (no collection pause
    on the sample path); both are restored when the last clock stops. ``priority`` > 0: SCHED_FIFO for the
    clock thread (:attr:`messages` says whether it was granted)."""

    def __init__(self, dt: float, tick: Callable[[int, float], None], priority: int = 0,
                 name: str = 'sample-clock', log: Callable[[str], object] | None = None,
                 hold_gc: bool = True):
        self.dt = float(dt)
        self.hold_gc = bool(hold_gc)
        self.log = log
        self.tick = tick
        self.priority = int(priority)
        self.stop_event = threading.Event()
        self.overruns = 0
        self.messages: list[str] = []
        self.t_start: float | None = None
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self.stop_event.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _main(self) -> None:
        _low_timer_slack()
        if self.priority > 0:
            self.messages.append(set_fifo(self.priority))
            if self.log is not None:
                self.log(self.messages[-1])
        CLOCKS.start(self, hold_gc=self.hold_gc)
        try:
            self._run()
        finally:
            CLOCKS.stop(self)

    def _run(self) -> None:
        dt = self.dt
        stop = self.stop_event
        clock = time.monotonic
        self.t_start = t_next = clock() + dt
        k = 0
        while not stop.is_set():
            deadline = t_next
            wait = deadline - clock()
            if wait > 0.0:
                time.sleep(wait)
            elif wait < -dt:
                self.overruns += 1       # the tick is measured against its own deadline
                t_next = clock()
            self.tick(k, deadline)
            k += 1
            t_next += dt
