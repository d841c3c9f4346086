"""``bag_recorder`` [recorder]: records the suite's topics into a crash-safe rosbag2 split bag.

Raw (serialized) subscriptions on an internal node that is in no executor: a writer thread takes
the waiting messages in batches (``take_message``, ≈3 µs each, receive timestamps from the
middleware) and writes them into the open segment of an
:class:`anc_suite.bag_writer.SegmentedBagWriter` (mcap or sqlite3), so the executor that runs
the graph does no per-message work for the recorder. The segment is closed every
``split_every_s``; after each closed segment the bag's ``metadata.yaml`` is rewritten atomically, so
a SIGKILL loses at most the open segment. SIGINT / SIGTERM / :meth:`BagRecorder.close` take what
has arrived, write everything and the final metadata. The subscriptions are reliable with a
history of ``READER_DEPTH`` messages per topic (≥ 1 s at 10 kHz between two rounds of taking).

Parameters: the registry's ``recorder`` section (:func:`anc_compose.node_params.recorder_params`;
their units and domains are in ``docs/parameters.md``). All are fixed for the life of the bag
(read-only) except ``split_every_s``; ``topics`` defaults to every topic of
``anc_msgs_py.TOPICS`` and of the registry's controllers; ``output`` is a checked path, never
evaluated.

In one process with the graph it records (:class:`anc_suite.ros.graph.NodeGraph`), a writer thread is
a second Python thread that competes with the graph's executor for the GIL: every hand-over of the
GIL costs both threads a wake-up and their caches. With ``writer_thread: false`` the same rounds
of taking and writing run between the graph's callbacks instead (measured on the recorded
isolator graph: ≈ 1.3 × the samples/s). A split (closing one segment and opening the next,
≈ 5–7 ms) then pauses that executor once per ``split_every_s``; crash safety and what a bag
contains are the same in both modes.
"""
from __future__ import annotations

import atexit
import sys
import threading
import time
import weakref
from typing import Any

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.subscription import RCLError, Subscription
from rclpy.timer import Timer

import anc_msgs_py
from anc_compose.registry import SECTIONS
from anc_suite.bag import writer as bag_writer
from anc_suite.ros.consumer import reader_node, take_subscription, take_waiting
from anc_suite.ros.params import declare_param, plain_value

#: every parameter of the node: the registry's ``recorder`` section (no core)
RECORDER_SPECS = SECTIONS['recorder'].node_schema()
#: history depth of the recorder's reliable subscriptions: ≥ 1 s of 10 kHz messages may wait
READER_DEPTH = 10000
_POLL_S = 0.005      # idle wait between rounds of taking messages
_BUSY = 2000         # a round that moved at least this many messages starts the next at once
_MAX_TAKE = 5000     # messages taken per topic per round
_QOS_CHECK_S = 0.2   # how often the publishers' durability is looked at
#: a finished plant run's bag is closed once every topic has moved on, at the latest this late (s)
RUN_CLOSE_S = 5.0
#: samples a re-send repeats at most (the dither's frames ahead): an index back at 0 from beyond
#: this begins a new plant run
RESEND_SPAN = 1000


def _close_at_exit(ref) -> None:
    """A recorder its owner forgot to close still finishes its bag when the interpreter exits."""
    node = ref()
    if node is not None and not node._closed:
        try:
            node.close()
        except Exception:  # noqa: BLE001 - nothing left to report to at exit
            pass


def _to_rosbags_qos(profile):
    """Convert an rclpy QoSProfile to a rosbags ``Qos``."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    def t(d):
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    def enum(cls, value, fallback):
        try:
            return cls(int(value))
        except (ValueError, TypeError):
            return cls(fallback)

    return Qos(enum(QosHistory, profile.history, 3), int(profile.depth),
               enum(QosReliability, profile.reliability, 3), enum(QosDurability, profile.durability, 3),
               t(profile.deadline), t(profile.lifespan), enum(QosLiveliness, profile.liveliness, 4),
               t(profile.liveliness_lease_duration), bool(profile.avoid_ros_namespace_conventions))


def _check_label(value: str) -> str | None:
    if len(value) > 200:
        return 'run_id must be at most 200 characters'
    if not value.isprintable():
        return 'run_id must contain printable characters only'
    return None


class BagRecorder(Node):
    """Node recording topics to a crash-safe rosbag2 split bag (see module docstring).

    Parameters
    ----------
    node_name : str
        Node name (default ``recorder``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values (validated like a ``set``; invalid ones raise
        ``rclpy.exceptions.InvalidParameterValueException``).
    split_runs : bool
        Write each plant run into a bag of its own (``output``, ``output-run2``, …): what the
        console script does. In-process (default False) the graph owns the run.
    **node_kwargs
        Passed to ``rclpy.node.Node`` (``context``, ``namespace``, ``cli_args``, …).
    """

    def __init__(self, node_name: str = 'recorder', *, parameter_overrides=None,
                 split_runs: bool = False, **node_kwargs):
        #: one bag per plant run (the console script): see :meth:`_by_run`
        self.split_runs = bool(split_runs)
        self._closed = False
        self._thread: threading.Thread | None = None
        self._timer: Timer | None = None
        self._writer: bag_writer.SegmentedBagWriter | None = None
        self._subs: list[Subscription[Any]] = []
        self._queues: dict[str, Subscription[Any]] = {}
        self._error: str | None = None
        self._reader: Node | None = None
        self._durable: set[str] = set()      # topics read transient-local
        # plant runs (_by_run): the current run, its writers, each topic's run and last index
        self._plant_run = 1
        self._runs: dict[int, Any] = {}
        self._closing: dict[int, tuple[Any, float]] = {}
        self._topic_run: dict[str, int] = {}
        self._topic_hi: dict[str, int] = {}
        self._stragglers = 0
        self.output: Any = ''       # the bag of the first run (set by _open_bag)
        self._qos_check_at = 0.0
        super().__init__(node_name, parameter_overrides=parameter_overrides, **node_kwargs)
        try:
            self._setup(node_name)
        except BaseException:
            self._closed = True
            if self._writer is not None:
                self._writer.abort()
            if self._reader is not None:
                self._reader.destroy_node()
            super().destroy_node()
            raise

    def _setup(self, node_name: str) -> None:
        self.add_on_set_parameters_callback(self._on_set)
        p = self._declare_parameters()
        self._split_every_s = float(p['split_every_s'])
        self._open_bag(p)
        self._runs[1] = self._writer
        self._y_topic = self.resolve_topic_name(anc_msgs_py.TOPICS['y'])
        self._subscribe(p['topics'])
        self._stats_lock = threading.Lock()
        self._recorded = {name: 0 for name in self._queues}
        self._stop = threading.Event()
        self._io_lock = threading.Lock()     # executor mode: a poll and close() from another thread
        self._timer = None
        if p['writer_thread']:
            self._thread = threading.Thread(target=self._run, name=f'{node_name}-bag-writer',
                                            daemon=True)
            self._thread.start()
        else:
            self._timer = self.create_timer(_POLL_S, self._poll)
        atexit.register(_close_at_exit, weakref.ref(self))
        self.get_logger().info(f'recording {len(self._queues)} topics to {self.output} '
                               f'({p["storage"]}, split every {self._split_every_s:g} s)')

    def _declare_parameters(self) -> dict:
        """Declare the parameters (module docstring); returns their values by name."""
        for name, param in RECORDER_SPECS.items():
            declare_param(self, name, param)
        return {name: plain_value(self.get_parameter(name).value) for name in RECORDER_SPECS}

    def _open_bag(self, p: dict, run: int = 1) -> None:
        """Create the bag writer of plant run ``run`` (the first segment opens with the first
        message): ``output``, then ``output-run2``, ``output-run3`` … for the runs that follow."""
        self._bag_params = p
        output = (p['output'] or self._default_output()) if run == 1 else f'{self.output}-run{run}'
        if run > 1:
            p = {**p, 'run_id': f'{p["run_id"] or "run"}-{run}'[:200]}
        dt = float(p['sample_period_s'])
        custom = bag_writer.suite_metadata(dt=dt if dt > 0 else None, plant=p['plant'] or None,
                                      run_id=p['run_id'] or None,
                                      period_samples=int(p['period_samples']) or None)
        try:
            self._writer = bag_writer.SegmentedBagWriter(output, storage=p['storage'], custom_data=custom,
                                                    overwrite=bool(p['overwrite']), fsync=bool(p['fsync']))
        except (ValueError, bag_writer.BagError) as exc:     # a bad path, or the writer's packages
            raise ValueError(f'recorder: {exc}') from None
        if run == 1:
            self.output = self._writer.path

    def _subscribe(self, topics) -> None:
        """Raw subscriptions on an internal node that is in no executor: the recorder takes the
        serialized messages itself, in batches (≈3 µs per message instead of ≈18 µs through an
        executor callback), from its own thread or from a timer (writer_thread)."""
        model_topic = anc_msgs_py.TOPICS['model']
        self._reader = reader = reader_node(self, 'reader')
        for rel in topics:
            name = self.resolve_topic_name(rel)          # namespace and this node's remappings
            if name in self._queues:
                continue
            # the sample streams' writers are transient-local: this reader gets their history
            base = (anc_msgs_py.model_qos() if rel.endswith(model_topic)
                    else anc_msgs_py.sample_qos(durable=True))
            base.depth = max(base.depth, READER_DEPTH)
            sub = take_subscription(reader, name, base)
            if not rel.endswith(model_topic):
                self._durable.add(name)
            self._queues[name] = sub
            self._subs.append(sub)

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _validate(param) -> str | None:
        """Why ``param`` is refused (its domain, then the checks of the texts), or None."""
        spec = RECORDER_SPECS.get(param.name)
        if spec is None:
            return None
        name, value = param.name, plain_value(param.value)
        try:
            spec.check(name, value)
        except ValueError as exc:
            return str(exc)
        if name == 'topics':
            if not value:
                return 'topics must list at least one topic'
            for t in value:
                if not t or any(c.isspace() for c in t) or not all(
                        c.isalnum() or c in '/_~{}' for c in t):
                    return f'topics: {t!r} is not a valid topic name'
        elif name == 'run_id':
            return _check_label(value)
        elif name == 'output' and value:
            if '\x00' in value or len(value) > 4096:
                return 'output must be a path without NUL characters (at most 4096 characters)'
        return None

    def _on_set(self, params) -> SetParametersResult:
        for param in params:
            reason = self._validate(param)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        for param in params:
            if param.name == 'split_every_s':
                self._split_every_s = float(param.value)     # the writer thread reads it per poll
        return SetParametersResult(successful=True)

    def _default_output(self) -> str:
        import pathlib
        base = bag_writer.default_bag_name()
        name, i = base, 1
        while pathlib.Path(name).exists():
            name, i = f'{base}-{i}', i + 1
        return name

    # -- recording ---------------------------------------------------------------------------
    def _offered_qos(self, name: str):
        try:
            infos = self.get_publishers_info_by_topic(name)
            profiles = tuple(_to_rosbags_qos(i.qos_profile) for i in infos)
        except Exception:  # noqa: BLE001 - graph query after shutdown
            profiles = ()
        if not profiles:
            rel = anc_msgs_py.TOPICS['model']
            profiles = (_to_rosbags_qos(anc_msgs_py.model_qos() if name.endswith(rel)
                                        else anc_msgs_py.sample_qos()),)
        return profiles

    def _take(self) -> int:
        """Take every message waiting in the subscriptions (bounded per round) and write it."""
        writer = self._writer
        assert writer is not None      # opened in _setup, never unset
        moved = 0
        # plant/y first: a new run it begins is known before the other topics' messages of the
        # round are split by run
        order = sorted(self._queues.items(), key=lambda e: e[0] != self._y_topic)
        for name, sub in order:
            items = [(info.get('received_timestamp') or time.time_ns(), raw)
                     for raw, info in take_waiting(sub, _MAX_TAKE)]
            if not items:
                continue
            for run, part in self._by_run(name, items):
                writer = self._run_writer(run)
                if writer is None:          # a straggler of a run whose bag is closed
                    self._stragglers += len(part)
                    continue
                if name not in writer.topics:
                    writer.add_topic(bag_writer.TopicSpec(name, anc_msgs_py.MSG_TYPE,
                                                          self._offered_qos(name)))
                writer.write_batch(name, part)
            with self._stats_lock:
                self._recorded[name] += len(items)
            moved += len(items)
        return moved

    # -- plant runs: one bag each -------------------------------------------------------------
    def _by_run(self, name: str, items: list) -> list[tuple[int, list]]:
        """Split a topic's messages by plant run (the console script; in-process, where the
        graph owns the runs, everything goes to the one bag): a topic whose index goes back
        begins the next run, or follows it when another topic began it already."""
        from anc_msgs_py.cdr import sample_frame

        if not self.split_runs:
            return [(1, items)]
        out: list[tuple[int, list]] = []
        run = self._topic_run.get(name, 1)
        hi = self._topic_hi.get(name, -1)
        is_y = name == self._y_topic
        for item in items:
            frame = sample_frame(item[1])
            if frame is not None:
                k0, _off, count = frame
                # its index went back: y to 0 (y(0) is never re-sent after y(1)), another
                # topic to 0 from far beyond what a re-send repeats (a controller's u(0) can
                # come before the new plant's y(0) has been discovered), or behind once y or
                # another topic moved on
                back = (k0 == 0 and hi > 0 if is_y else
                        (k0 == 0 and hi >= RESEND_SPAN) or (run < self._plant_run and k0 < hi))
                if back:
                    if run == self._plant_run:
                        self._new_run(name, hi)
                    run, hi = self._plant_run, -1
                hi = max(hi, k0 + count - 1)
            if out and out[-1][0] == run:
                out[-1][1].append(item)
            else:
                out.append((run, [item]))
        self._topic_run[name], self._topic_hi[name] = run, hi
        return out

    def _new_run(self, topic: str, k_last: int) -> None:
        """plant/y is back at k = 0: open the next run's bag (the previous one closes once its
        topics have moved on, or RUN_CLOSE_S later)."""
        self._plant_run += 1
        prev = self._writer
        self._open_bag(self._bag_params, self._plant_run)
        self._runs[self._plant_run] = self._writer
        self._closing[self._plant_run - 1] = (prev, time.monotonic() + RUN_CLOSE_S)
        assert self._writer is not None
        self.get_logger().info(f'recorder: new plant run {self._plant_run} ({topic} back at k=0 after '
                               f'k={k_last}): recording it to {self._writer.path}')

    def _run_writer(self, run: int):
        return self._writer if run == self._plant_run else self._runs.get(run)

    def _close_finished_runs(self, force: bool = False) -> None:
        now = time.monotonic()
        for run, (writer, deadline) in list(self._closing.items()):
            moved = all(self._topic_run.get(t, 1) > run for t in writer.topics)
            if force or moved or now >= deadline:
                writer.close()
                del self._closing[run]
                self._runs.pop(run, None)

    def _round(self) -> int:
        """One round: take what is waiting, write it, split when the segment is old enough."""
        moved = self._take()
        if self._closing:
            self._close_finished_runs()
        now = time.monotonic()
        if now >= self._qos_check_at:
            self._qos_check_at = now + _QOS_CHECK_S
            self._follow_volatile_writers()
        assert self._writer is not None
        if self._writer.segment_age_s >= self._split_every_s:
            self._writer.split()
        return moved

    def _follow_volatile_writers(self) -> None:
        """A transient-local reader matches no volatile writer (one of another program): a topic
        that has one is read volatile from then on (logged; what it published before is lost)."""
        from rclpy.qos import DurabilityPolicy

        reader = self._reader
        if reader is None:
            return
        for name in [n for n in self._durable if n in self._queues]:
            try:
                infos = reader.get_publishers_info_by_topic(name)
            except Exception:  # noqa: BLE001 - graph query during shutdown
                return
            if not any(i.qos_profile.durability == DurabilityPolicy.VOLATILE for i in infos):
                continue
            self._durable.discard(name)
            old = self._queues[name]
            qos = anc_msgs_py.sample_qos()
            qos.depth = max(qos.depth, READER_DEPTH)
            sub = take_subscription(reader, name, qos)
            self._queues[name] = sub
            self._subs = [sub if s is old else s for s in self._subs]
            reader.destroy_subscription(old)
            self.get_logger().info(f'recorder: {name} has a volatile publisher: reading it '
                                   'volatile (samples it published before now are not recorded)')

    def _finish(self) -> None:
        """Take whatever has arrived until now, then close the bag (final metadata)."""
        try:
            while self._take():
                pass
        except (InvalidHandle, RCLError):
            pass
        self._close_finished_runs(force=True)
        assert self._writer is not None
        self._writer.close()
        if self._stragglers:
            self.get_logger().warning(f'recorder: {self._stragglers} messages of a finished run '
                                      'came after its bag was closed: not recorded')

    def _failed(self, exc: BaseException) -> None:
        self._error = f'{type(exc).__name__}: {exc}'
        self.get_logger().error(f'bag writer failed: {self._error}')
        try:
            assert self._writer is not None
            self._writer.abort()
        except Exception:  # noqa: BLE001
            pass

    def _run(self) -> None:
        """The writer thread (``writer_thread: true``)."""
        try:
            while not self._stop.is_set():
                try:
                    moved = self._round()
                except (InvalidHandle, RCLError) as exc:        # context shut down under us
                    self.get_logger().warning(f'recorder: stopped taking messages: {exc}')
                    break
                if moved < _BUSY:
                    self._stop.wait(_POLL_S)
            self._finish()
        except Exception as exc:  # noqa: BLE001 - report, never kill the process silently
            self._failed(exc)

    def _poll(self) -> None:
        """The executor timer (``writer_thread: false``): rounds until little is left (bounded)."""
        assert self._timer is not None     # this is its callback
        with self._io_lock:
            if self._closed or self._error:
                return
            try:
                for _ in range(4):
                    if self._round() < _BUSY:
                        break
            except (InvalidHandle, RCLError) as exc:
                self.get_logger().warning(f'recorder: stopped taking messages: {exc}')
                self._timer.cancel()
            except Exception as exc:  # noqa: BLE001 - report, keep the executor running
                self._timer.cancel()
                self._failed(exc)

    def stats(self) -> dict:
        """Counters: messages written per topic, closed segments, writer error."""
        with self._stats_lock:
            recorded = dict(self._recorded)
        return {'bag': str(self.output), 'recorded': recorded, 'queued': 0,
                'segments': len(self._writer.segments) if self._writer else 0, 'error': self._error}

    def received(self) -> dict:
        """Messages taken (and written) per topic so far, e.g. to spin until a run's last sample
        has arrived before :meth:`close`."""
        with self._stats_lock:
            return dict(self._recorded)

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop recording: flush every queued message, close the bag, write final metadata."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout_s)
        elif self._timer is not None:
            self._timer.cancel()
            with self._io_lock:
                if not self._error:
                    try:
                        self._finish()
                    except Exception as exc:  # noqa: BLE001 - reported below
                        self._failed(exc)
        if self._reader is not None:
            self._reader.destroy_node()
            self._reader = None
        self._subs = []
        if self._error:
            raise RuntimeError(f'recorder: bag writer failed: {self._error}')

    def destroy_node(self):
        try:
            self.close()
        finally:
            super().destroy_node()


def plant_facts(ros_args) -> list:
    """``sample_period_s``, ``plant`` and ``period_samples`` for the bag, from the plant section
    of the parameters files the recorder was started with (the walk-through's
    ``--params-file config/isolator.yaml``), unless the recorder's own section or a ``-p`` sets
    them: so that ``anc bag analyze`` and ``anc bag plot`` know the time axis. Parameter
    overrides (empty when there is no plant section or it cannot be read)."""
    from rclpy.parameter import Parameter

    from anc_compose.experiment import plant_kwargs
    from anc_plants import make_plant

    wanted = ('sample_period_s', 'plant', 'period_samples')
    given = {n for _node, n, _v in ros_args.params}
    plant_section: dict = {}
    for secs in ros_args.sections.values():
        for key, body in secs.items():
            last = key.rstrip('/').rsplit('/', 1)[-1]
            if last in ('recorder', '**', '*'):
                given |= set(body)
            elif last == 'plant':
                plant_section.update(body)
    if not plant_section or all(n in given for n in wanted):
        return []
    try:
        name, kwargs = plant_kwargs(plant_section)
        plant = make_plant(name, **kwargs)
        dt = float(plant.dt)
    except Exception:  # noqa: BLE001 - a plant section the plant node will refuse itself
        return []
    out: list[Parameter] = []
    if 'sample_period_s' not in given and dt > 0:
        out.append(Parameter('sample_period_s', value=dt))
    if 'plant' not in given and name in RECORDER_SPECS['plant'].choices:
        out.append(Parameter('plant', value=str(name)))
    f = getattr(plant, 'params', {}).get('disturbance_frequency_hz')
    if 'period_samples' not in given and f and dt > 0 and round(1.0 / (f * dt)) > 1:
        out.append(Parameter('period_samples', value=int(round(1.0 / (float(f) * dt)))))
    return out


#: after SIGINT / SIGTERM the console recorder keeps taking messages until none has come for
#: DRAIN_QUIET_S, at most DRAIN_MAX_S: what its readers hold goes into the bag (a sample a
#: writer must still repeat after a lost delivery, on its next heartbeat, may come too late)
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 2.0


def _drain(node, executor) -> None:
    """Spin (the timer mode takes in the executor; the writer thread takes on its own) until
    the messages taken stop changing for DRAIN_QUIET_S, or DRAIN_MAX_S have passed."""
    end = time.monotonic() + DRAIN_MAX_S
    last, t_last = sum(node.received().values()), time.monotonic()
    while rclpy.ok() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        now = sum(node.received().values())
        if now != last:
            last, t_last = now, time.monotonic()
        elif time.monotonic() - t_last >= DRAIN_QUIET_S:
            return


def main(argv=None):
    """Console script ``bag_recorder``: accepts ``--ros-args``; SIGINT/SIGTERM close the bag
    (after taking what is still arriving, :func:`_drain`)."""
    import signal

    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor

    from anc_suite.ros.args import node_problems, preflight
    from anc_suite.ros.runner import _without_program, init_or_say, known_sections

    args = sys.argv if argv is None else list(argv)
    done, ros_args = preflight('bag_recorder', _without_program(args))
    if done is not None:
        return done
    from rclpy.signals import SignalHandlerOptions

    # SIGINT and SIGTERM only end the loop: rclpy's own SIGINT handler would shut the context
    # down first, and the messages its readers already hold (a plant that outran the recorder
    # and has exited) would be lost instead of taken and written by close()
    if not init_or_say('bag_recorder', args, signal_handler_options=SignalHandlerOptions.NO):
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    node = None
    status = 0
    try:
        try:
            node = BagRecorder(parameter_overrides=plant_facts(ros_args), split_runs=True)
        except (ValueError, rclpy.exceptions.InvalidParameterValueException,
                rclpy.exceptions.ParameterException) as exc:
            print(f'bag_recorder: {exc}', file=sys.stderr)
            return 2
        problems = [] if ros_args is None else node_problems(ros_args, [node], known_sections())
        if problems:
            for line in problems:
                print(f'bag_recorder: {line}', file=sys.stderr)
            node.close()
            node.destroy_node()
            node = None
            return 1
        from anc_suite.ros.diagnostics import attach_diagnostics

        attach_diagnostics(node)        # /diagnostics: this node's status
        executor = EventsExecutor()
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        _drain(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.close()
                st = node.stats()
                print(f'bag_recorder: wrote {sum(st["recorded"].values())} messages to {st["bag"]}',
                      file=sys.stderr)
            except RuntimeError as exc:
                print(f'bag_recorder: {exc}', file=sys.stderr)
                status = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
