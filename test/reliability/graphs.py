"""In-process node graphs of the real nodes (one context, one EventsExecutor) for the
reliability tests, with an optional fault injector between the plant and ``plant/y``.

The injector (:class:`Relay`) is a plain rclpy node: the plant publishes on ``raw/y`` (a remap),
the relay decodes every frame and re-publishes it on ``plant/y``, replacing the value of chosen
sample indices (a bad sample *on the topic*, exactly what a faulty sensor driver would send).
"""
from __future__ import annotations

import time

import numpy as np

import anc_msgs_py
from anc_compose.experiment import load_experiment


def section(name: str, experiment: str = 'isolator', **over) -> dict:
    d = dict(load_experiment(experiment).get(name, {}))
    d.update(over)
    return d


class Relay:
    """raw/y → plant/y (or raw/x → plant/x with ``signal='x'``), replacing ``bad[k]`` at sample
    k (every copy of it, re-sends included)."""

    def __init__(self, ros, bad: dict, signal: str = 'y'):
        from std_msgs.msg import Float64MultiArray

        self.bad = dict(bad)
        self.node = ros.raw_node(f'relay_{signal}')
        self.pub = self.node.create_publisher(Float64MultiArray, f'plant/{signal}',
                                              anc_msgs_py.sample_qos())
        self.sub = self.node.create_subscription(Float64MultiArray, f'raw/{signal}', self._cb,
                                                 anc_msgs_py.sample_qos())
        self.forwarded = 0

    def _cb(self, msg):
        k, v = anc_msgs_py.decode(msg)
        if k in self.bad:
            v = np.array([self.bad[k]])
        self.pub.publish(anc_msgs_py.encode(k, v))
        self.forwarded += 1


class Collector:
    """Subscribes a sample topic (raw: the callback only stores the bytes and the arrival time, so
    it keeps up with a lockstep graph running in other processes); decoded on demand."""

    def __init__(self, node, topic: str):
        from std_msgs.msg import Float64MultiArray

        self._raw: list[tuple[float, bytes]] = []
        self._done = 0
        self._items: list[tuple[int, float]] = []
        self._times: dict[int, float] = {}
        self._last = -1
        self.sub = node.create_subscription(Float64MultiArray, topic, self._cb,
                                            anc_msgs_py.sample_qos(), raw=True)

    def _cb(self, raw):
        self._raw.append((time.monotonic(), raw))

    def _decode(self):
        from anc_msgs_py.cdr import decode_frame

        raw = self._raw
        while self._done < len(raw):
            t, buf = raw[self._done]
            self._done += 1
            k0, v = decode_frame(buf)
            for i, x in enumerate(v.tolist()):
                self._items.append((k0 + i, x))
                self._times.setdefault(k0 + i, t)
            if k0 + v.size - 1 > self._last:
                self._last = k0 + v.size - 1

    @property
    def items(self) -> list:
        """Every (index, value) received, in arrival order."""
        self._decode()
        return self._items

    @property
    def times(self) -> dict:
        """Arrival (monotonic) time of the first copy of each index."""
        self._decode()
        return self._times

    def last(self) -> int:
        """Highest index received (−1 for none)."""
        self._decode()
        return self._last

    def by_index(self) -> dict:
        out = {}
        for k, v in self.items:
            out.setdefault(k, v)
        return out


class RosoutLog:
    """Collects /rosout records (rcl_interfaces/msg/Log) of the nodes of this context."""

    def __init__(self, node):
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
        self.records = []
        self.sub = node.create_subscription(Log, '/rosout', self.records.append, qos)

    def warnings(self, name: str) -> list[str]:
        return [r.msg for r in self.records if r.name == name and r.level >= 30]


def isolator_graph(ros, controller: str, samples: int, *, bad=None, plant_over=None, ctrl_over=None,
                   recorder=None, with_dither=False, experiment='isolator', bad_x=None):
    """plant (+ relay of y, + relay of x) + controller (+ dither) (+ recorder) on the isolator
    (or ``experiment``), lockstep.

    Returns a dict of the nodes; the plant keeps the history of all samples.
    """
    from anc_suite.nodes.plant import PlantSimulator

    actuation = f'{controller}/u'
    plant_p = section('plant', experiment, actuation_topic=actuation, max_samples=samples,
                      start_delay_s=10.0, **(plant_over or {}))
    kwargs = {}
    out = {}
    remaps = []
    if bad is not None:
        remaps += ['-r', 'plant/y:=raw/y']
        out['relay'] = Relay(ros, bad)
    if bad_x is not None:
        remaps += ['-r', 'plant/x:=raw/x']
        out['relay_x'] = Relay(ros, bad_x, 'x')
    if remaps:
        kwargs['cli_args'] = ['--ros-args', *remaps]
    plant = ros.node(PlantSimulator, params=plant_p, **kwargs)
    plant.keep_history(samples)
    out['plant'] = plant
    if controller == 'str':
        from anc_suite.nodes.str_controller import StrController
        out['ctrl'] = ros.node(StrController, params=section('str', **(ctrl_over or {})))
    elif controller == 'pdc':
        from anc_suite.nodes.pdc_controller import PdcController
        p = section('pdc', **(ctrl_over or {}))
        if not with_dither:
            d = section('dither')
            p.update(dither_source='internal', dither_amplitude=float(d['amplitude']),
                     seed=int(d['seed']))
        out['ctrl'] = ros.node(PdcController, params=p)
        out['ctrl'].keep_history(samples)
    elif controller == 'fxlms':                 # its own dither (the files' sections)
        from anc_suite.nodes.fxlms_controller import FxlmsController
        out['ctrl'] = ros.node(FxlmsController,
                               params=section('fxlms', experiment, **(ctrl_over or {})))
        out['ctrl'].keep_history(samples)
    if with_dither:
        from anc_suite.nodes.dither import DitherGenerator
        out['dither'] = ros.node(DitherGenerator, params=section('dither'))
    if recorder is not None:
        from anc_suite.nodes.recorder import BagRecorder
        out['recorder'] = ros.node(BagRecorder, params=recorder)
    return out


def run_to_end(ros, g, timeout_s: float) -> bool:
    plant = g['plant']
    return ros.spin_until(lambda: plant.finished, timeout_s)
