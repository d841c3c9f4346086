"""``realtime_host``: the plant simulator with the controllers and the dither composed into its
sample clock, in one process (the ros2_control way; :mod:`anc_suite.ros.host`).

Every node stays an rclpy node with its parameters, services and counters (``plant``, the
controllers named in the plant's ``host_controllers`` — default: the one of
``actuation_topic`` — and ``dither`` when a controller takes the dither from the topic); the
parameter file's sections configure them as for the separate executables::

    realtime_host --ros-args --params-file config/duct.yaml -p plant:mode:=realtime \\
        -p 'plant:host_controllers:=[str, pdc]' -p plant:max_samples:=180000

(``-p node:name:=value`` sets one node's parameter; under a ``-r __ns:=…`` remap neither it
nor a file's ``plant:`` section matches: write the sections as ``/**/plant:``.)

On the sample path the clock calls the active controller's core directly: no message, executor
or other process lies between y(k) and u(k). Every topic (``plant/y``, ``plant/u``, ``plant/d``,
``plant/x``, ``str/u``, ``pdc/u``, ``pdc/c``, ``pdc/d_hat``, ``dither/delta``) is published in
frames of ``host_frame_s`` (10 ms) for the recorder and monitors: a subscriber in another process
sees every index once. The clock starts once every stream has a subscriber as plant/y does (a
recorder started first gets index 0 of each), or after ``start_delay_s`` when nobody listens.
The live swap (the plant's ``actuation_topic``) and retunes (any controller parameter) are
validated on the executor thread and applied by the clock at a sample boundary.

``mode: lockstep`` runs the same loop as fast as it goes (no wall clock); ``realtime`` ticks at
the plant's rate (late ticks, tick lateness and y → u latency with histograms in the exit
report). The split form (``model_source: topic``) and the identifier are not hosted.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from rclpy.node import Node

from anc_compose.node_params import OPEN_LOOP
from anc_compose.registry import CONTROLLERS
from anc_msgs_py import TOPICS, sample_qos
from anc_suite.nodes.controller import ControllerNode
from anc_suite.nodes.dither import DitherGenerator
from anc_suite.nodes.fxlms_controller import MultichannelFxlmsController
from anc_suite.nodes.plant import DRIVERS, PlantSimulator, histogram_report
from anc_suite.registry import node_class
from anc_suite.ros.host import ControlHost, SampleClock, apply_at_boundary, realtime_setup
from anc_suite.ros.publish import ScalarPublisher
from anc_suite.ros.runner import run_node

__all__ = ['HostedPlant', 'build_host', 'compose', 'host_controllers', 'main']

#: lockstep in the host: samples run per watchdog callback
HOST_BATCH = 200

#: realtime in the host: the executor thread's timers once the clock runs (s). Each timer
#: callback holds the GIL for tens of µs; a tick that falls on one waits for it (measured: the
#: plant's 10 ms watchdog and two controllers' 50 ms ones put 150–333 µs of lateness on ≈ 1 %
#: of the 3 kHz ticks)
HOSTED_TIMER_S = 0.25


class HostedPlant(PlantSimulator):
    """The plant node with a :class:`~anc_suite.ros.host.ControlHost` in its sample clock
    (:meth:`attach_host`): no actuation subscriptions; each tick computes u(k) through
    ``host.control``, applies it and pushes y, x, d, the applied u and the tick's timing into
    the host's framed streams. ``actuation_topic`` chooses the driving controller at a sample
    boundary. Same parameters as the plant node."""

    MULTICHANNEL = True

    def __init__(self, node_name: str = 'plant', **kwargs):
        self.host: ControlHost | None = None
        self.host_nodes: list[Node] = []
        self._sclock: SampleClock | None = None    # realtime: the sample clock
        super().__init__(node_name, **kwargs)

    def attach_host(self, host: ControlHost, nodes=()) -> None:
        """Run ``host``'s controllers in this plant's clock; ``nodes``: the composed nodes,
        destroyed with this one."""
        self.host = host
        self.defer_change_log = True       # changes are applied on the sample clock
        self.host_nodes = list(nodes)
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        if self._rt_reader is not None:
            self._rt_reader.destroy_node()
            self._rt_reader, self._rt_subs = None, {}
        M, K = self.channels
        multi = (M, K) != (1, 1)           # y, d and u are arrays, of one channel too
        self._streams = (host.stream(self._pub_y, channels=M, vector=multi),
                         host.stream(self._pub_x),
                         host.stream(self._pub_d, channels=M, vector=multi),
                         host.stream(self._pub_u, channels=K, vector=multi))
        if multi:
            host.zero_u = np.zeros(K)
        qos = sample_qos()
        self._timing = (host.stream(ScalarPublisher(self, TOPICS['tick_lateness'], qos)),
                        host.stream(ScalarPublisher(self, TOPICS['u_latency'], qos)))
        host.select(self._host_topic())

    def _host_topic(self) -> str | None:
        return None if self.actuation_topic == OPEN_LOOP else self.actuation_topic

    def host_gate_open(self) -> bool:
        """Start when plant/y has a subscriber (a recorder, a monitor) and every stream has as
        many as plant/y (so a recorder that subscribes to everything gets index 0 of each), or
        when nobody listens at all and ``start_delay_s`` passed (see the watchdog)."""
        assert self.host is not None
        want = self._pub_y.subscription_count()
        return want > 0 and all(s.pub.subscription_count() >= want
                                for s in self.host.streams.streams)

    def start(self) -> None:
        self.host_start()

    def host_start(self, clock: bool | None = None) -> None:
        """Reset the plant to y(0) and (``clock``, default: ``mode`` is realtime) start the
        wall-clock sample clock; without it the caller drives :meth:`host_tick` itself (a
        lockstep run: the samples of :func:`anc_compose.simulate`)."""
        t0 = self.begin_run()
        if t0 is None:
            return
        self._t_report = t0
        if clock is None:
            clock = self.mode == 'realtime'
        if clock:
            self._sclock = SampleClock(self.dt, self.host_tick, int(self.param('realtime_priority')),
                                       name='plant-clock', log=self.get_logger().info)
            self._sclock.start()
            self.get_logger().info(f'realtime host: sample clock started at {1.0 / self.dt:g} Hz '
                                   f'driven by {self.actuation_topic}')
            self._slow_timers()

    def _slow_timers(self) -> None:
        """The clock runs: the executor thread's timers (this node's watchdog, the controllers')
        every :data:`HOSTED_TIMER_S` instead of every 10–50 ms."""
        self._timer.cancel()                # (we may be in its callback: cancelled, not destroyed)
        self._timer = self.create_timer(HOSTED_TIMER_S, self._watchdog)
        for node in self.host_nodes:
            if isinstance(node, ControllerNode):
                node.set_watchdog_period(HOSTED_TIMER_S)



    def host_tick(self, _k: int = 0, deadline: float | None = None) -> None:
        """One sample in the host (the clock thread): boundary (queued changes, a swap), u(k)
        from the active controller, the plant's step, the streams, the other controllers."""
        t0 = time.monotonic()
        if self.finished:
            return
        k = self.k
        host = self.host
        assert host is not None
        if self._pending or self._scheduled:
            if apply_at_boundary(self, self._lock, k):
                host.select(self._host_topic())
        for hook in self._boundary_hooks:
            hook(k)
        plant = self.plant
        yk, x, d = self._yk, plant.x, plant.d
        u = host.control(k, yk, x)
        if self._u_shape is not None:      # a switch's fade (anc_suite.ros.switch)
            u = self._u_shape(k, u)
        t_u = time.monotonic()
        self._yk = plant.step(u)
        ua = plant.u_applied
        self._last_ua = ua
        s_y, s_x, s_d, s_u = self._streams
        s_y.push(k, yk)
        s_x.push(k, x)
        s_d.push(k, d)
        s_u.push(k, ua)
        h = self.history
        if h is not None and k < self._hn:
            h['y'][k], h['d'][k], h['x'][k] = yk, d, x
            h['u_cmd'][k], h['u'][k] = u, ua
            h['driver'][k] = DRIVERS.get(host.active_topic, 0) if host.active is not None else 0
        n = self._n
        n['samples'] += 1
        if host.active is None:
            n['held'] += 1
        self.k = k + 1
        if deadline is not None:
            late, lat = t0 - deadline, t_u - t0
            host.stats.record(k, late, lat)
            self._timing[0].push(k, late * 1e6)
            self._timing[1].push(k, lat * 1e6)
        host.finish(k, ua, deadline)
        if self.max_samples and self.k >= self.max_samples:
            self._finish()

    def _watchdog(self) -> None:
        """Hosted, on the executor thread: the start gate, the changes applied by the clock
        (logged here), then the 5 s progress line."""
        self.flush_change_log()
        now = time.monotonic()
        if not self.started:
            if self.host_gate_open() or now - self._t_created >= float(self.param('start_delay_s')):
                self.host_start()
            return
        if self.finished:
            return
        if self._sclock is None:
            # lockstep in the host: as fast as it goes, a batch per callback (the executor
            # serves parameter requests between batches)
            for _ in range(HOST_BATCH):
                if self.finished:
                    return
                self.host_tick()
            return
        if now - self._t_report >= 5.0:
            self._t_report = now
            c = self.host.stats.n if self.host is not None else {}
            ticks = c.get('ticks', 0)
            self.get_logger().info(f'realtime host: {ticks} ticks, {c.get("late_ticks", 0)} late '
                                   f'({c.get("late_ticks", 0) / max(ticks, 1):.4f})')

    def _host_counters(self, out: dict) -> dict:
        assert self.host is not None
        timing = self.host.stats.counters()
        timing.pop('histograms')
        out.update(timing)
        out['overruns'] = self._sclock.overruns if self._sclock is not None else 0
        out['held_ticks'] = self._n['held']
        out['frames_waiting'] = self.host.streams.backlog()
        if self._t_start is not None:
            end = self._t_end if self._t_end is not None else time.monotonic()
            out['samples_per_s'] = self._n['samples'] / max(end - self._t_start, 1e-9)
        return out

    def _host_report(self) -> str:
        assert self.host is not None
        c = self.counters()
        hist = self.host.stats.histograms()
        lines = [f'plant (realtime host): {c["samples"]} samples; realtime: {c["ticks"]} ticks, '
                 f'{c["late_ticks"]} late (late fraction {c["late_fraction"]:.4f}), '
                 f'{c["held_ticks"]} held (no controller), {c["overruns"]} clock overruns, '
                 f'y(k) -> u(k) latency p50 {c["u_latency_p50_us"]:.0f} us, p99 '
                 f'{c["u_latency_p99_us"]:.0f} us, tick lateness p50 '
                 f'{c["tick_lateness_p50_us"]:.0f} us, p99 {c["tick_lateness_p99_us"]:.0f} us, '
                 f'{c["late_runs"]} runs of late ticks (longest {c["late_run_max"]} from '
                 f'k={c["late_run_max_at"]})']
        if c['ticks']:
            lines.append(histogram_report(hist['tick_lateness'], hist['u_latency']))
        for node in self.host_nodes:
            report = getattr(node, 'exit_report', None)
            if report is not None:
                lines.append(report())
        return '\n'.join(lines)

    # -- the plant node's hooks, hosted ---------------------------------------------------------
    def counters(self) -> dict:
        """The plant's sample counters plus the host's timing (ticks, late_ticks, late_fraction,
        late runs, y → u latency and tick lateness p50/p99/max in µs, overruns, held_ticks:
        ticks without a controller, frames_waiting)."""
        out: dict = dict(self._n)
        out.update(self._response_at_tone())
        if self.host is None:
            return out
        return self._host_counters(out)

    def exit_report(self) -> str:
        return self._host_report() if self.host is not None else super().exit_report()

    def realtime_priority(self) -> int:
        """0: the console script leaves the scheduling alone (the clock thread asks for
        SCHED_FIFO itself, :func:`build_host` the executor thread's)."""
        return 0

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until every subscriber acknowledged every stream of the host."""
        if self.host is None:
            return super().flush(timeout_s)
        end = time.monotonic() + timeout_s
        ok = True
        for s in self.host.streams.streams:
            ok = s.pub.wait_acked(max(0.0, end - time.monotonic())) and ok
        return ok

    def flush_frames(self) -> dict:
        """The node is stopping: the clock stops and every stream's frames go out."""
        if self.host is None:
            return super().flush_frames()
        if self._sclock is not None:
            self._sclock.stop()
        return self.host.flush()

    def _finish(self) -> None:
        if self.host is not None:
            self.flush_change_log()
            if self._sclock is not None:
                self._sclock.stop_event.set()
            self.host.flush()
        super()._finish()

    def destroy_node(self):
        if self._sclock is not None:
            self._sclock.stop()
        for node in self.host_nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the host is going away anyway
                pass
        self.host_nodes = []
        return super().destroy_node()


def host_controllers(plant: PlantSimulator) -> list[str]:
    """The controllers to compose: the plant's ``host_controllers`` (checked against the
    registry), else the one driving ``actuation_topic`` (none in open loop)."""
    names = plant.param('host_controllers') or []
    if not names:
        topic = plant.actuation_topic
        names = [c for c, e in CONTROLLERS.items() if e.topic == topic]
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise ValueError(f'host_controllers: unknown controller(s) {unknown}; choose from '
                         f'{", ".join(CONTROLLERS)}')
    if len(set(names)) != len(names):
        raise ValueError(f'host_controllers: {names} names a controller twice')
    return list(names)


def _make(section: str, overrides: dict | None, kw: dict, cls: Any = None) -> Any:
    from anc_suite.ros.graph import to_parameters

    params = to_parameters((overrides or {}).get(section, {}))
    return (cls or node_class(section))(parameter_overrides=params, **kw)


def compose(host: ControlHost, names, overrides: dict | None = None, *,
            channels: tuple = (1, 1), **node_kwargs) -> list:
    """Build the controller nodes ``names`` (registry names) and, when one of them takes the
    dither from the topic, the dither node; join them to ``host``. Returns the nodes built (the
    caller adds them to its executor and destroys them); on an error none is left.

    ``channels``: the plant's (M sensors, K actuators). A multichannel plant takes the
    multichannel FxLMS (``fxlms``, :class:`MultichannelFxlmsController`); the other controllers
    are single-channel (ValueError naming them)."""
    multi = tuple(channels) != (1, 1)
    if multi:
        single = [n for n in names if n != 'fxlms']
        if single:
            raise ValueError(f'host_controllers: {single} are single-channel; a plant of '
                             f'{channels[1]} actuators × {channels[0]} sensors takes fxlms '
                             '(the multichannel FxLMS)')
    nodes: list[Any] = []
    try:
        ctrls: list[ControllerNode] = [
            _make(name, overrides, {**node_kwargs, 'channels': tuple(channels)},
                  MultichannelFxlmsController) if multi else _make(name, overrides, node_kwargs)
            for name in names]
        nodes.extend(ctrls)
        if any(c.dither_source == 'topic' for c in ctrls):
            dither: DitherGenerator = _make('dither', overrides, node_kwargs)
            nodes.append(dither)
            dither.join_host(host)
            host.set_dither(dither.host_delta)
        for c in ctrls:
            c.join_host(host)
            host.add_controller(c)
    except BaseException:
        for node in nodes:
            node.destroy_node()
        raise
    return nodes


def build_host(overrides: dict | None = None, *, hygiene: bool = False, **node_kwargs
               ) -> HostedPlant:
    """The plant node with its host attached (controllers and dither composed).

    ``overrides``: ``{section: {parameter: value}}`` (in-process use; a console script takes its
    parameters from ``--ros-args``). ``hygiene``: also pin the CPU / lock memory as the plant's
    parameters say (:func:`anc_suite.ros.host.realtime_setup`; the console script does).
    ``node_kwargs`` (``context=``, ``namespace=``) go to every node. The other nodes are in
    ``plant.host_nodes``; add them to the executor with the plant.
    """
    plant: HostedPlant = _make('plant', overrides, node_kwargs, HostedPlant)
    try:
        frame = max(1, int(round(float(plant.param('host_frame_s')) / plant.dt)))
        host = ControlHost(plant, plant.dt, frame)
        nodes = compose(host, host_controllers(plant), overrides, channels=plant.channels,
                        **node_kwargs)
        plant.attach_host(host, nodes)
    except BaseException:
        plant.destroy_node()
        raise
    if hygiene:
        # this thread spins the executor: SCHED_FIFO one below the clock, so that when it holds
        # the GIL at a tick it gets a CPU at once to hand it over (no priority inversion)
        log = plant.get_logger()
        prio = int(plant.param('realtime_priority'))
        for line in realtime_setup(max(prio - 1, 0), int(plant.param('cpu_affinity')),
                                   bool(plant.param('lock_memory'))):
            log.info(line)
    return plant


def main(argv=None) -> int:
    """Console script ``realtime_host``."""
    return run_node(lambda: build_host(hygiene=True), argv, name='realtime_host')


if __name__ == '__main__':
    sys.exit(main())
