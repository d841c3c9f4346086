"""``audio_io`` [audio_io]: a sound card as the plant — a JACK client or PortAudio
(``sounddevice``) — with the controllers composed into its process.

The card's callback is the sample clock. Each block: the error sensor's input frames go through
:class:`anc_plants.audio.AudioLoop` (calibration, anti-alias decimation to the control rate);
every control sample k calls the active hosted controller's core directly
(:class:`anc_suite.ros.host.ControlHost`), then the soft and the actuator's hard limits, and u is
held, smoothed and written to the output frames. The topics are those of ``plant_simulator`` that
a rig has — ``plant/y`` (y(k), physical units) and ``plant/u`` (the u(k) applied) — plus every
hosted controller's (``str/u``, …), in frames of ``host_frame_s`` for a recorder or monitor in
another process. There is no ``plant/d`` or ``plant/x`` (a rig has no ground truth and no
reference sensor).

Sequence: the node opens the client (bad channel numbers, a missing server or library: a
one-line error, exit 1), waits (at most ``start_delay_s``) for a subscriber on plant/y, then runs:
``probe_s`` of white noise to measure the loop latency (:func:`anc_plants.audio.estimate_delay`;
logged and, with ``probe_sets_delay``, set as the hosted controllers' ``delay``), ``open_loop_s``
with u = 0, then the controller of ``actuation_topic`` drives. After ``max_samples``, at Ctrl-C /
SIGTERM, when a controller fails, or when the server goes away, u fades to 0 within ``fade_s``.

The actuator's hard limits (``u_abs_max``, ``slew_max``) and ``fade_s`` are read-only: fixed at
start from the parameter file, a live set is refused by rclpy with the reason. Samples clipped
by them, xruns and faults are counted (:meth:`AudioIO.counters`, the exit report).
"""
from __future__ import annotations

import gc
import importlib
import math
import sys
import threading
import time
from typing import Any

import numpy as np
from rclpy.parameter import Parameter

from anc_compose.node_params import OPEN_LOOP
from anc_compose.registry import CONTROLLERS, SECTIONS
from anc_msgs_py import TOPICS, sample_qos
from anc_plants.audio import AudioLoop, estimate_delay
from anc_suite.nodes.realtime_host import compose
from anc_suite.ros.host import ControlHost, FrameStreams, apply_at_boundary, set_fifo
from anc_suite.ros.params import SampleNode
from anc_suite.ros.publish import ScalarPublisher
from anc_suite.ros.runner import run_node

__all__ = ['AudioIO', 'JackBackend', 'SoundDeviceBackend', 'main']

SECTION = SECTIONS['audio_io']
SPECS = SECTION.node_schema()

#: the interpreter's thread switch interval while the card runs (s), as the host's clock
SWITCH_INTERVAL_S = 1e-4

#: the probe's longest lag in the latency fit (control samples)
PROBE_MAX_LAG = 200


#: the callbacks whose processing times the p50 / p99 of the exit report are taken over (the
#: last ones; 65,536 periods of 64 frames at 16 kHz: 262 s)
BLOCK_TIMES = 1 << 16

#: the publishing thread's period (s): frames go out at most this much after they are full
DRAIN_PERIOD_S = 0.005


class DeferredStreams(FrameStreams):
    """The host's framed streams, published by a thread of their own instead of the clock:
    the audio thread only queues frames (a ``deque`` append) and never enters the middleware,
    whose writer locks a normal-priority DDS thread may hold while a loaded machine preempts it
    (measured: one 60 ms block, 11 xruns, in 4 s under a load average of 8)."""

    def publish_one(self) -> bool:
        return False

    def drain(self) -> int:
        """Publish every frame waiting (the publishing thread); returns how many."""
        return sum(s.publish_ready() for s in self.streams)


def _fifo_priority() -> int:
    """The calling thread's SCHED_FIFO / SCHED_RR priority (0: normal scheduling)."""
    import os

    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            return int(os.sched_getparam(0).sched_priority)
    except (AttributeError, OSError):
        pass
    return 0



def _import_backend(module: str, backend: str, package: str, library: str, apt: str) -> Any:
    """Import an audio backend's Python ``module``; ValueError (one line, naming what to install)
    when its ``package`` or its system ``library`` (from the distribution's ``apt``) is missing."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ValueError(f'backend {backend}: the Python package {package} is missing ({exc}); '
                         f'pip install {package}') from None
    except OSError as exc:
        raise ValueError(f'backend {backend}: the {library} library is missing ({exc}); '
                         f'apt-get install {apt}') from None

class JackBackend:
    """A JACK client with one input (``<name>:in``) and one output (``<name>:out``).

    Raises ValueError (one line) for a missing library, a missing server or a bad channel/port.
    """

    def __init__(self, client_name: str, server: str, input_channel: int, output_channel: int,
                 input_port: str = '', output_port: str = ''):
        jack = _import_backend('jack', 'jack', 'JACK-Client', 'JACK', 'jackd2')
        self._jack = jack
        name = server or 'the default'
        try:
            self.client = jack.Client(client_name, servername=server or None,
                                      no_start_server=True)
        except jack.JackOpenError as exc:
            raise ValueError(f'backend jack: cannot connect to JACK server {name!r} ({exc}): is '
                             f'it running? Start one, e.g. jackd -d alsa -r 48000 -p 256 (a '
                             f'sound card) or jackd -d dummy -r 48000 -p 256 (no hardware)'
                             ) from None
        try:
            self.rate = float(self.client.samplerate)
            self.blocksize = int(self.client.blocksize)
            self._source = self._port('input', input_channel, input_port, capture=True)
            self._sink = self._port('output', output_channel, output_port, capture=False)
            self.inport = self.client.inports.register('in')
            self.outport = self.client.outports.register('out')
        except BaseException:
            self.client.close()
            raise
        self.xruns = 0
        self.failed = ''
        self.on_xrun: Any = None
        self._fn: Any = None
        self.client.set_xrun_callback(self._xrun)
        self.client.set_shutdown_callback(self._shutdown)
        self.client.set_process_callback(self._process)

    def _port(self, what: str, channel: int, port: str, capture: bool) -> str | None:
        if port:
            try:
                self.client.get_port_by_name(port)
            except self._jack.JackError:
                raise ValueError(f'{what}_port {port!r}: no such JACK port') from None
            return port
        if channel == 0:
            return None
        kind = 'capture' if capture else 'playback'
        ports = [p.name for p in self.client.get_ports(is_physical=True, is_audio=True,
                                                       is_output=capture, is_input=not capture)]
        if channel > len(ports):
            raise ValueError(f'{what}_channel {channel}: the server has {len(ports)} {kind} '
                             f'channel(s) ({", ".join(ports) or "none"}); channels count from 1')
        return ports[channel - 1]

    def _xrun(self, _delay_us: float) -> None:
        self.xruns += 1
        if self.on_xrun is not None:
            self.on_xrun()

    def _shutdown(self, _status, reason: str) -> None:
        self.failed = f'the JACK server shut down: {reason}'

    def _process(self, frames: int) -> None:
        fn = self._fn
        out = self.outport.get_array()
        if fn is None:
            out[:] = 0.0
            return
        fn(self.inport.get_array(), out)

    def start(self, process) -> None:
        """Activate with ``process(in_frames, out_frames)`` and connect the ports."""
        self._fn = process
        self.client.activate()
        if self._source is not None:
            self.client.connect(self._source, self.inport)
        if self._sink is not None:
            self.client.connect(self.outport, self._sink)

    def stop(self) -> None:
        self._fn = None
        try:
            self.client.deactivate()
        except self._jack.JackError:
            pass

    def close(self) -> None:
        self._fn = None
        try:
            self.client.close()
        except self._jack.JackError:
            pass


class SoundDeviceBackend:
    """A PortAudio duplex stream (``sounddevice``): one input and one output channel of
    ``device``. Raises ValueError (one line) for a missing library or a bad device/channel."""

    def __init__(self, device: str, card_rate: float | None, blocksize: int,
                 input_channel: int, output_channel: int):
        sd = _import_backend('sounddevice', 'sounddevice', 'sounddevice', 'PortAudio',
                             'libportaudio2')
        dev: Any = int(device) if device.isdigit() else (device or None)
        infos = {}
        for kind in ('input', 'output'):
            try:
                infos[kind] = sd.query_devices(dev, kind) if dev is not None else \
                    sd.query_devices(kind=kind)
            except (ValueError, sd.PortAudioError) as exc:
                raise ValueError(f'device {device or "(default)"!r}, {kind}: {exc}') from None
        for what, ch in (('input', input_channel), ('output', output_channel)):
            info = infos[what]
            have = int(info[f'max_{what}_channels'])
            if ch < 1 or ch > have:
                raise ValueError(f'{what}_channel {ch}: device {info["name"]!r} has {have} '
                                 f'{what} channel(s); channels count from 1')
        info = infos['input']
        self.rate = float(card_rate or info['default_samplerate'])
        self.blocksize = int(blocksize)
        self._ic, self._oc = input_channel - 1, output_channel - 1
        self.xruns = 0
        self.failed = ''
        self.on_xrun: Any = None
        self._fn: Any = None
        self._tmp = np.zeros(self.blocksize)
        try:
            self.stream = sd.Stream(device=dev, samplerate=self.rate, blocksize=self.blocksize,
                                    channels=(input_channel, output_channel), dtype='float32',
                                    callback=self._callback)
        except sd.PortAudioError as exc:
            raise ValueError(f'device {info["name"]!r}: {exc}') from None

    def _callback(self, indata, outdata, frames, _time, status) -> None:
        if status.input_overflow or status.output_underflow:
            self.xruns += 1
            if self.on_xrun is not None:
                self.on_xrun()
        outdata[:] = 0.0
        fn = self._fn
        if fn is None:
            return
        tmp = self._tmp if self._tmp.size == frames else np.zeros(frames)
        fn(indata[:, self._ic], tmp)
        outdata[:, self._oc] = tmp

    def start(self, process) -> None:
        self._fn = process
        self.stream.start()

    def stop(self) -> None:
        self._fn = None
        self.stream.stop()

    def close(self) -> None:
        self._fn = None
        self.stream.close()


class AudioIO(SampleNode):
    """The adapter node (see the module docstring).

    Parameters
    ----------
    node_name : str
        Default ``audio_io``.
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Its parameters (``--ros-args`` work as usual).
    controller_overrides : dict, optional
        In-process: ``{section: {parameter: value}}`` of the hosted controllers (a console
        script takes them from ``--params-file``, by node name).
    **node_kwargs
        To every node (``context=``, ``namespace=``).
    """

    def __init__(self, node_name: str = 'audio_io', *, parameter_overrides=None,
                 controller_overrides: dict | None = None, **node_kwargs):
        self._lock = threading.RLock()
        self.host: ControlHost | None = None
        self.host_nodes: list[Any] = []
        self.backend: JackBackend | SoundDeviceBackend | None = None
        self.started = self.finished = False
        self.exit_status = 0
        self._xruns_total = 0
        self.latency_samples: int | None = None
        super().__init__(node_name, SPECS, parameter_overrides=parameter_overrides, **node_kwargs)
        try:
            self._setup(controller_overrides, node_kwargs)
        except BaseException:
            self._teardown()
            raise
        self.ready()

    # -- set-up ---------------------------------------------------------------------------------
    def _open_backend(self) -> JackBackend | SoundDeviceBackend:
        p = self.param
        if p('backend') == 'jack':
            return JackBackend(p('client_name'), p('server'), p('input_channel'),
                               p('output_channel'), p('input_port'), p('output_port'))
        return SoundDeviceBackend(p('device'), p('card_rate'), p('blocksize'),
                                  p('input_channel'), p('output_channel'))

    def _setup(self, controller_overrides: dict | None, node_kwargs: dict) -> None:
        names = list(self.param('host_controllers') or [])
        self.actuation_topic = self.param('actuation_topic')
        if not names:
            names = [c for c, e in CONTROLLERS.items() if e.topic == self.actuation_topic]
        unknown = [n for n in names if n not in CONTROLLERS]
        if unknown:
            raise ValueError(f'host_controllers: unknown controller(s) {unknown}; choose from '
                             f'{", ".join(CONTROLLERS)}')
        self.backend = backend = self._open_backend()
        core = self.core_params()
        rate = core.get('card_rate')
        if rate is not None and not math.isclose(rate, backend.rate, rel_tol=1e-9):
            raise ValueError(f'card_rate {rate:g} Hz: the server/device runs at '
                             f'{backend.rate:g} Hz')
        self.loop = AudioLoop(control=self._control, applied=self._applied,
                              **{**core, 'card_rate': backend.rate})
        fs = self.loop.control_rate
        frame = max(1, round(float(self.param('host_frame_s')) * fs))
        self.host = host = ControlHost(self, self.loop.dt, frame)
        host.streams = DeferredStreams(frame)
        self.host_nodes = compose(host, names, controller_overrides, **node_kwargs)
        qos = sample_qos()
        self._pub_y = ScalarPublisher(self, TOPICS['y'], qos)
        self._s_y = host.stream(self._pub_y)
        self._s_u = host.stream(ScalarPublisher(self, TOPICS['u_applied'], qos))
        host.select(self._topic())
        self.max_samples = int(self.param('max_samples'))
        self.loop.end = self.max_samples or None
        self._n_probe = round(float(self.param('probe_s')) * fs)
        self._n_open = self._n_probe + round(float(self.param('open_loop_s')) * fs)
        amp = float(self.param('probe_amplitude'))
        self._probe = np.random.default_rng(0).uniform(-amp, amp, self._n_probe)
        self._probe_y = np.zeros(self._n_probe)
        self._probe_u = np.zeros(self._n_probe)
        self._probed = self._n_probe == 0
        self._t_created = time.monotonic()
        self._t_report = 0.0
        self._t_start: float | None = None
        self._switch = sys.getswitchinterval()
        self._drain_stop = threading.Event()
        self._drainer = threading.Thread(target=self._drain_loop, name='audio_io-publish',
                                         daemon=True)
        self.xrun_at: list[int] = []          # the control sample index at each xrun (first 100)
        self.xruns_setup = 0                  # xruns before k = 0 (not in the run)
        self.block_max_s = 0.0                # the longest block's processing time (s) …
        self.block_max_at = -1                # … and its first control sample
        self._block_s = np.zeros(BLOCK_TIMES)  # the last BLOCK_TIMES blocks' processing times
        self._blocks_timed = 0
        self.audio_priority: int | None = None  # SCHED_FIFO priority of the audio thread (0: none)
        self._exec_prio_set = False
        backend.on_xrun = self._on_xrun
        backend.start(self._process)
        self._timer = self.create_timer(0.02, self._watchdog)
        self.get_logger().info(
            f'{self.param("backend")}: card {backend.rate:g} Hz, {backend.blocksize} frames per '
            f'block ({1e3 * backend.blocksize / backend.rate:.2f} ms), control {fs:g} Hz '
            f'(factor {self.loop.factor}); hosted: {", ".join(names) or "none"}; hard limits '
            f'|u| <= {self.loop.params["u_abs_max"]:g}, slew <= {self.loop.params["slew_max"]:g}'
            f'/s; fade {self.loop.fade_samples} samples')

    def _topic(self) -> str | None:
        return None if self.actuation_topic == OPEN_LOOP else self.actuation_topic

    # -- the audio thread -----------------------------------------------------------------------
    def _on_xrun(self) -> None:
        if not self.started:
            self.xruns_setup += 1       # before k = 0: activation, connections, the gate
        elif len(self.xrun_at) < 100:
            self.xrun_at.append(self.loop.k)

    def _process(self, x_in, out) -> None:
        if self.audio_priority is None:
            self.audio_priority = _fifo_priority()
        if not self.started or self.finished:
            out[:] = 0.0
            return
        t0 = time.perf_counter()
        k0 = self.loop.k
        try:
            self.loop.process(x_in, out)
        except Exception as exc:       # noqa: BLE001 - never let the audio thread die
            out[:] = 0.0
            self.loop.stop(f'{type(exc).__name__}: {exc}')
            self.loop.state = 'safe'
        took = time.perf_counter() - t0
        self._block_s[self._blocks_timed % BLOCK_TIMES] = took
        self._blocks_timed += 1
        if took > self.block_max_s:
            self.block_max_s, self.block_max_at = took, k0

    def _control(self, k: int, y: float) -> float:
        host = self.host
        assert host is not None
        if self.has_pending and apply_at_boundary(self, self._lock, k):
            host.select(self._topic())
        u = host.control(k, y)
        if k < self._n_open:
            return float(self._probe[k]) if k < self._n_probe else 0.0
        return u

    def _applied(self, k: int, y: float, u: float) -> None:
        self._s_y.push(k, y)
        self._s_u.push(k, u)
        if k < self._n_probe:
            self._probe_y[k] = y
            self._probe_u[k] = u
        try:
            assert self.host is not None
            self.host.finish(k, u)
        except Exception as exc:      # noqa: BLE001 - a failing controller → fade out
            self.loop.counts['faults'] += 1
            self.loop.stop(f'controller failed: {type(exc).__name__}: {exc}')
        if self.max_samples and k + 1 >= self.max_samples - self.loop.fade_samples:
            self.loop.stop('max_samples')     # u(max_samples − 1) = 0: the run ends faded out

    # -- the executor thread ----------------------------------------------------------------------
    def gate_open(self) -> bool:
        """A subscriber on plant/y, and every stream has as many (a recorder gets index 0)."""
        assert self.host is not None
        want = self._pub_y.subscription_count()
        return want > 0 and all(s.pub.subscription_count() >= want
                                for s in self.host.streams.streams)

    def _watchdog(self) -> None:
        now = time.monotonic()
        backend = self.backend
        if self.finished or backend is None:
            return
        if not self._exec_prio_set and self.audio_priority is not None:
            self._exec_prio_set = True
            self._executor_priority()
        if not self.started:
            if self.gate_open() or now - self._t_created >= float(self.param('start_delay_s')):
                gc.freeze()
                gc.disable()
                sys.setswitchinterval(SWITCH_INTERVAL_S)
                self._t_start = self._t_report = now
                self._drainer.start()
                self.started = True
            return
        if backend.failed:
            self.get_logger().error(backend.failed)
            self.exit_status = 1
            self.loop.stop(backend.failed)
            self._finish()
            return
        if not self._probed and self.loop.k > self._n_probe:
            self._probed = True
            self._measured()
        if self.loop.state == 'safe':
            self._finish()
        elif now - self._t_report >= 5.0:
            self._t_report = now
            self.get_logger().info(self._progress())

    def _executor_priority(self) -> None:
        """The executor thread (this one) at SCHED_FIFO one below the audio thread: when it
        holds the interpreter lock as a block is due, it keeps a CPU and hands the lock over at
        the next switch interval, instead of being preempted by other work on a loaded machine
        while the audio thread waits for it (priority inversion; measured under a load average
        of 19: 15 xruns in 8 s without, see README)."""
        prio = self.audio_priority or 0
        if prio <= 1:
            self.get_logger().info('the audio thread runs without SCHED_FIFO: normal scheduling')
            return
        self.get_logger().info(set_fifo(prio - 1))

    def _measured(self) -> None:
        lag = min(PROBE_MAX_LAG, max(1, self._n_probe // 8 - 1))
        try:
            d = estimate_delay(self._probe_u, self._probe_y, lag)
        except ValueError as exc:
            self.get_logger().error(f'latency probe: {exc}')
            return
        self.latency_samples = d
        fs = self.loop.control_rate
        self.get_logger().info(f'latency probe: the loop u -> y takes {d} control samples '
                               f'({1e3 * d / fs:.2f} ms)')
        if not self.param('probe_sets_delay'):
            return
        for node in self.host_nodes:
            if node.has_parameter('delay'):
                r = node.set_parameters([Parameter('delay', value=int(d))])[0]
                if not r.successful:
                    self.get_logger().error(f'{node.get_name()}: delay {d} refused: {r.reason}')

    def _progress(self) -> str:
        c = self.counters()
        return (f'{c["samples"]} samples, {c["xruns"]} xruns, clipped |u| {c["clipped_abs"]} '
                f'slew {c["clipped_slew"]}, state {c["state"]}')

    def _drain_loop(self) -> None:
        streams = self.host.streams if self.host is not None else None
        assert isinstance(streams, DeferredStreams)
        prio = self.audio_priority or 0
        if prio > 1:         # like the executor: it may hold the interpreter lock when a block is due
            set_fifo(prio - 1)
        while not self._drain_stop.wait(DRAIN_PERIOD_S):
            streams.drain()

    def _stop_drain(self) -> None:
        self._drain_stop.set()
        if self._drainer.is_alive() and self._drainer is not threading.current_thread():
            self._drainer.join(5.0)

    def _finish(self) -> None:
        if self.finished:
            return
        if self.backend is not None:
            self.backend.stop()
        self._stop_drain()
        self.finished = True
        self._restore()
        if self.host is not None:
            self.host.flush()

    def _restore(self) -> None:
        sys.setswitchinterval(self._switch)
        gc.enable()
        gc.unfreeze()

    # -- parameters ---------------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        core = {n: v for n, v in changes.items() if SPECS[n].core}
        if core:
            AudioLoop(**{**self.loop.params, **core})      # the core's checks (u_min < u_max)

    def apply_changes(self, changes: dict, k: int) -> None:
        core = {n: v for n, v in changes.items() if SPECS[n].core}
        if core:
            self.loop.configure(**core)
        if 'actuation_topic' in changes:
            self.actuation_topic = changes['actuation_topic']
        if 'max_samples' in changes:
            self.max_samples = int(changes['max_samples'])
            self.loop.end = self.max_samples or None

    def _post_set(self, parameters) -> None:
        with self._lock:                # the audio thread applies the queue (it only tries)
            super()._post_set(parameters)

    # -- stopping, counters ---------------------------------------------------------------------------
    def fade_out(self, timeout_s: float | None = None) -> bool:
        """Fade u to 0 now and wait (bounded) until it is there; True if it is."""
        if self.finished or not self.started:
            return True
        self.loop.stop('shutdown')
        wait = timeout_s if timeout_s is not None else float(self.loop.params['fade_s']) + 1.0
        end = time.monotonic() + wait
        while self.loop.state != 'safe' and time.monotonic() < end:
            time.sleep(0.005)
        return self.loop.state == 'safe'

    def flush_frames(self) -> dict:
        """Ctrl-C / SIGTERM: fade out, stop the card, send the frames still held."""
        self.fade_out()
        self._finish()
        return {}

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until every subscriber acknowledged what was published."""
        end = time.monotonic() + timeout_s
        ok = True
        if self.host is not None:
            for s in self.host.streams.streams:
                ok = s.pub.wait_acked(max(0.0, end - time.monotonic())) and ok
        return ok

    def counters(self) -> dict:
        c: dict[str, Any] = dict(self.loop.counts)
        total = self.backend.xruns if self.backend is not None else self._xruns_total
        c['xruns'] = total - self.xruns_setup
        c['xruns_setup'] = self.xruns_setup
        c['state'] = self.loop.state
        c['fault'] = self.loop.fault
        c['xrun_at'] = list(self.xrun_at)
        c['block_max_us'] = self.block_max_s * 1e6
        c['block_max_at'] = self.block_max_at
        timed = self._block_s[:min(self._blocks_timed, BLOCK_TIMES)] * 1e6
        c['block_p50_us'], c['block_p99_us'] = (
            (float(np.percentile(timed, 50)), float(np.percentile(timed, 99))) if timed.size
            else (math.nan, math.nan))
        c['latency_samples'] = self.latency_samples
        c['card_rate'] = self.loop.card_rate
        c['control_rate'] = self.loop.control_rate
        c['blocksize'] = self.backend.blocksize if self.backend is not None else 0
        if self._t_start is not None:
            c['seconds'] = time.monotonic() - self._t_start
        return c

    def exit_report(self) -> str:
        c = self.counters()
        lat = 'not measured' if c['latency_samples'] is None else \
            f'{c["latency_samples"]} control samples'
        lines = [f'audio_io: {c["samples"]} samples at {c["control_rate"]:g} Hz ({c["frames"]} '
                 f'frames at {c["card_rate"]:g} Hz in {c["blocks"]} blocks of {c["blocksize"]}), '
                 f'{c["xruns"]} xruns (at k = {c["xrun_at"][:10]}; {c["xruns_setup"]} before '
                 f'k = 0); '
                 f'clipped: |u| {c["clipped_abs"]}, slew {c["clipped_slew"]}, '
                 f'soft {c["clipped_soft"]}, output {c["clipped_output"]}; faults {c["faults"]}; '
                 f'loop latency {lat}; end: {c["fault"] or "running"} ({c["state"]}); '
                 f'callback p50 {c["block_p50_us"]:.0f} us, p99 {c["block_p99_us"]:.0f} us, '
                 f'longest {c["block_max_us"]:.0f} us (from k={c["block_max_at"]}) of a '
                 f'{1e6 * c["blocksize"] / c["card_rate"]:.0f} us period']
        for node in self.host_nodes:
            report = getattr(node, 'exit_report', None)
            if report is not None:
                lines.append(report())
        return '\n'.join(lines)

    def close(self) -> None:
        if self.started and not self.finished:
            self.fade_out()
        if self.backend is not None:
            self._xruns_total = self.backend.xruns
            self.backend.close()
            self.backend = None

    def _teardown(self) -> None:
        if self.backend is not None:
            self._xruns_total = self.backend.xruns
            self.backend.close()
            self.backend = None
        for node in self.host_nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - going away anyway
                pass
        self.host_nodes = []

    def destroy_node(self):
        self.close()
        if hasattr(self, '_drain_stop'):
            self._stop_drain()
        if self.started and not self.finished:
            self._restore()
        self._teardown()
        return super().destroy_node()


def main(argv=None) -> int:
    """Console script ``audio_io``."""
    return run_node(AudioIO, argv, name='audio_io')


if __name__ == '__main__':
    sys.exit(main())
