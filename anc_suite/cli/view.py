"""``anc view``: a Foxglove WebSocket server (subprotocol ``foxglove.sdk.v1``) on 127.0.0.1
bridging the running graph's topics to a browser (Foxglove) as they appear.

Every topic the graph has is bridged once discovered (a look every ``--discover-s``):

* the per-sample topics (``std_msgs/msg/Float64MultiArray`` frames of the suite: ``plant/y``,
  ``plant/u``, ``str/u``, …) go out as **stamped batches** in JSON (jsonschema advertised): every
  ``--batch-s`` one message ``{stamp, k: [...], value: [...], decimation, last: {k, value}}``,
  at most ``--max-rate-hz`` samples per second of each topic (every d-th index, d from the
  measured rate), so a browser keeps up with a 2–3 kHz loop and plots against the stamp;
* every other topic (``/diagnostics``, ``/rosout``, ``identifier/model``, the lifecycle
  ``transition_event`` …) goes out as it is, CDR with its ``ros2msg`` schema (the message
  definition text, from rosbags' type store).

Open https://app.foxglove.dev (or Foxglove desktop) → *Open connection* →
``ws://127.0.0.1:8765``. Ctrl-C stops it.
"""
from __future__ import annotations

import math
import signal
import threading
import time
from typing import Any

__all__ = ['register', 'main_view', 'ViewBridge', 'SAMPLE_SCHEMA']

#: the JSON schema of a batch of one per-sample topic
SAMPLE_SCHEMA = {
    'type': 'object',
    'title': 'anc_suite sample batch',
    'properties': {
        'stamp': {'type': 'object', 'properties': {'sec': {'type': 'integer'},
                                                   'nsec': {'type': 'integer'}}},
        'k': {'type': 'array', 'items': {'type': 'integer'}, 'description': 'sample indices'},
        'value': {'type': 'array', 'items': {'type': 'number'}, 'description': 'the samples'},
        'decimation': {'type': 'integer', 'description': 'every how many-th index is sent'},
        'last': {'type': 'object', 'properties': {'k': {'type': 'integer'},
                                                  'value': {'type': 'number'}}},
    },
}

_FRAME_TYPE = 'std_msgs/msg/Float64MultiArray'


def register(subparsers) -> None:
    """Add ``view`` to the ``anc`` dispatcher."""
    p = subparsers.add_parser('view', help='Foxglove WebSocket server bridging the running '
                              "graph's topics (ws://127.0.0.1:8765)",
                              description=__doc__.split('\n\n')[0])
    p.add_argument('--host', default='127.0.0.1', help='address to serve on (default 127.0.0.1)')
    p.add_argument('--port', type=int, default=8765, help='port (default 8765)')
    p.add_argument('--max-rate-hz', type=float, default=200.0,
                   help='at most this many samples per second of a per-sample topic (default 200)')
    p.add_argument('--batch-s', type=float, default=0.05,
                   help='a per-sample topic goes out in batches this often (default 0.05 s)')
    p.add_argument('--discover-s', type=float, default=0.5,
                   help='look for new topics this often (default 0.5 s)')
    p.add_argument('--seconds', type=float, default=0.0, help='stop after this long (0: Ctrl-C)')
    p.set_defaults(func=main_view)


class _SampleTopic:
    """A per-sample topic: decoded frames → decimated, stamped JSON batches."""

    def __init__(self, channel: Any, max_rate_hz: float):
        self.channel = channel
        self.max_rate_hz = max_rate_hz
        self.k: list[int] = []
        self.v: list[float | None] = []
        self.decimation = 1
        self.last: tuple[int, float] | None = None
        self._count = 0
        self._t_rate = time.monotonic()
        self.bad = 0

    def take(self, raw: bytes) -> None:
        from anc_msgs_py.cdr import decode_frame

        try:
            k0, values = decode_frame(raw)
        except ValueError:
            self.bad += 1
            return
        d = self.decimation
        for i, v in enumerate(values.tolist()):
            j = k0 + i
            if j % d == 0:
                self.k.append(j)
                self.v.append(v if math.isfinite(v) else None)   # (JSON has no NaN)
        self._count += len(values)
        if len(values):
            self.last = (k0 + len(values) - 1, float(values[-1]))

    def flush(self, now_ns: int) -> None:
        t = time.monotonic()
        if t - self._t_rate >= 1.0:                  # the decimation from the measured rate
            rate = self._count / (t - self._t_rate)
            self.decimation = max(1, math.ceil(rate / self.max_rate_hz))
            self._count, self._t_rate = 0, t
        if not self.k:
            return
        k_last, v_last = self.last if self.last is not None else (self.k[-1], math.nan)
        msg = {'stamp': {'sec': now_ns // 10**9, 'nsec': now_ns % 10**9}, 'k': self.k,
               'value': self.v, 'decimation': self.decimation,
               'last': {'k': k_last, 'value': v_last if math.isfinite(v_last) else None}}
        self.channel.log(msg, log_time=now_ns)
        self.k, self.v = [], []


class ViewBridge:
    """The rclpy side of ``anc view``: discovers topics, subscribes raw, logs to Foxglove
    channels (the server must be running in this process)."""

    def __init__(self, node: Any, max_rate_hz: float = 200.0, batch_s: float = 0.05,
                 discover_s: float = 0.5):
        from rosbags.typesys import Stores, get_typestore

        self.node = node
        self.max_rate_hz = float(max_rate_hz)
        self.typestore = get_typestore(Stores.LATEST)
        self.topics: dict[str, Any] = {}
        self.skipped: dict[str, str] = {}
        self._subs: list[Any] = []
        self._samples: list[tuple[Any, _SampleTopic]] = []
        from anc_suite.ros.consumer import reader_node

        # the per-sample topics are taken in rounds from a node in no executor (a few µs a
        # message instead of an executor dispatch each: a 2 kHz plant has four such topics)
        self.reader = reader_node(node, 'reader')
        self.batch_s, self.discover_s = float(batch_s), float(discover_s)
        self._next = [0.0, 0.0]           # the next flush, the next look for topics (monotonic)
        self.discover()

    def due(self) -> None:
        """Take what the per-sample topics have; flush and discover when their time has come
        (the spinning loop calls it)."""
        from anc_suite.ros.consumer import take_waiting

        for sub, topic in self._samples:
            while True:
                got = take_waiting(sub, 1000)
                for raw, _info in got:
                    topic.take(raw)
                if len(got) < 1000:
                    break
        now = time.monotonic()
        if now >= self._next[0]:
            self._next[0] = now + self.batch_s
            self.flush()
        if now >= self._next[1]:
            self._next[1] = now + self.discover_s
            self.discover()

    def discover(self) -> None:
        from anc_msgs_py import TOPICS

        model = '/' + TOPICS['model']
        for name, types in self.node.get_topic_names_and_types():
            if name in self.topics or name in self.skipped or name.split('/')[-1].startswith('_'):
                continue
            if len(types) != 1:
                self.skipped[name] = f'{len(types)} types'
                continue
            kind = types[0]
            try:
                if kind == _FRAME_TYPE and not name.endswith(model):
                    self._add_samples(name)
                else:
                    self._add_raw(name, kind)
            except (KeyError, ValueError, ImportError, AttributeError) as exc:
                self.skipped[name] = f'{kind}: {exc}'
                self.node.get_logger().warning(f'anc view: {name} ({kind}) not bridged: {exc}')

    def _add_samples(self, name: str) -> None:
        import foxglove

        from anc_msgs_py import sample_qos
        from anc_suite.ros.consumer import take_subscription

        ch = foxglove.Channel(name, schema=SAMPLE_SCHEMA, message_encoding='json')
        topic = _SampleTopic(ch, self.max_rate_hz)
        self._samples.append((take_subscription(self.reader, name, sample_qos()), topic))
        self.topics[name] = topic

    def _add_raw(self, name: str, kind: str) -> None:
        import importlib

        import foxglove
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        pkg, _, cls = kind.rpartition('/')
        msg_type = getattr(importlib.import_module(pkg.replace('/', '.')), cls)  # pkg.msg.Type
        msgdef, _ = self.typestore.generate_msgdef(kind)
        ch = foxglove.Channel(name, schema=foxglove.Schema(name=kind, encoding='ros2msg',
                                                           data=msgdef.encode()),
                              message_encoding='cdr')
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)   # matches any writer

        def cb(raw, ch=ch):
            ch.log(raw, log_time=time.time_ns())

        self._subs.append(self.node.create_subscription(msg_type, name, cb, qos, raw=True))
        self.topics[name] = ch

    def flush(self) -> None:
        now = time.time_ns()
        for _sub, topic in self._samples:
            topic.flush(now)

    def close(self) -> None:
        self.reader.destroy_node()


def main_view(args) -> int:
    from anc_suite.cli import CliError

    try:
        import foxglove
    except ImportError:
        raise CliError('anc view needs the foxglove-sdk package (pip install foxglove-sdk)') from None
    if not 0 < args.port < 65536:
        raise CliError(f'--port must be in 1..65535, got {args.port}')
    if not (args.max_rate_hz > 0 and args.batch_s > 0 and args.discover_s > 0):
        raise CliError('--max-rate-hz, --batch-s and --discover-s must be > 0')
    import rclpy
    from rclpy.experimental import EventsExecutor

    from anc_suite.ros.dds import use_package_profile

    try:
        server = foxglove.start_server(name='anc view', host=args.host, port=args.port)
    except Exception as exc:  # noqa: BLE001 - the SDK's own error type: one line
        raise CliError(f'cannot serve on {args.host}:{args.port}: {exc}') from None
    use_package_profile()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node('anc_view', context=ctx, start_parameter_services=False)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    ex = EventsExecutor(context=ctx)      # (one callback per message at 2-3 kHz: the fast one)
    try:
        bridge = ViewBridge(node, args.max_rate_hz, args.batch_s, args.discover_s)
        ex.add_node(node)
        print(f'anc view: ws://{args.host}:{server.port} (subprotocol foxglove.sdk.v1); '
              'Ctrl-C stops', flush=True)
        end = time.monotonic() + args.seconds if args.seconds > 0 else math.inf
        while not stop.is_set() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
            bridge.due()
        print(f'anc view: bridged {len(bridge.topics)} topics', flush=True)
        bridge.close()
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        server.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    return 0
