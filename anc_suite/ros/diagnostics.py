"""``/diagnostics`` from every node: a small updater in the manner of ROS's diagnostic_updater
(which has no wheel).

Every ``diagnostics_period_s`` (default 1 s; 0 = off) a process publishes one
``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` with one ``DiagnosticStatus`` per node
it runs (a realtime host: the plant and each composed node). A status is named by the node's
fully qualified name, carries the node's counters as key/values (gaps, timeouts, late ticks,
refusals, resets, xruns — whatever the node counts) plus the measured sample rate, and a level:

* **ERROR**: the node's core diverged or is in a fallback: a non-finite output, new
  ``bad_samples``, a split-form controller on its own estimator (``model_fallback: internal``
  after the identifier fell silent), an audio fault;
* **WARN**: in the last period the late ticks exceeded :data:`LATE_WARN` of the ticks, or
  timeouts, gaps, input timeouts, missing dither, xruns or refused switches were counted, or the
  measured rate is off the expected one by more than the tolerance (:class:`FrequencyCheck`);
* **STALE**: the node had been taking samples and took none for :data:`STALE_PERIODS` periods
  (it stopped hearing its inputs);
* **OK** otherwise (also a node that waits for its first sample, is inactive or has finished).

The counters read here are the cheap ones (the plant's sample counters, the host's tick counts),
never the percentiles of a realtime plant: the updater runs on the executor thread while a
sample clock may be ticking.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from anc_compose.node_params import DIAGNOSTICS_PARAMS

__all__ = ['DIAGNOSTICS_PARAMS', 'TOPIC', 'LATE_WARN', 'STALE_PERIODS', 'FrequencyCheck',
           'NodeStatus', 'Updater', 'attach_diagnostics']

#: the parameter every node of the suite declares
TOPIC = '/diagnostics'
#: how often an :class:`Updater` counts its readers (a new one gets a status at once)
MATCH_POLL_S = 0.1
#: statuses sent to a new reader, one a poll, from the poll that saw it
MATCH_BURST = 5
#: WARN when more than this fraction of a period's ticks were late
LATE_WARN = 0.01
#: STALE after this many periods without a sample (having had some)
STALE_PERIODS = 3
#: counters whose increase in a period means WARN (as the nodes name them)
WARN_ON = ('timeouts', 'gaps', 'input_timeouts', 'dither_missing', 'model_timeouts', 'xruns',
           'bad_messages', 'overruns', 'switches_refused', 'publish_failures')
#: what each kind of node counts its progress in (the first present is used)
PROGRESS = ('processed', 'samples', 'frames', 'blocks', 'messages')


class FrequencyCheck:
    """diagnostic_updater's FrequencyStatus: events counted between :meth:`update` calls give a
    rate; outside ``[expected·(1 − tolerance), expected·(1 + tolerance)]`` it warns (an expected
    rate of 0: only measured)."""

    def __init__(self, expected_hz: float = 0.0, tolerance: float = 0.1):
        self.expected_hz = float(expected_hz)
        self.tolerance = float(tolerance)
        self._last: tuple[float, float] | None = None
        self.rate_hz = math.nan

    def update(self, count: float, now: float) -> str | None:
        """The count so far at ``now``: the warning text, or None."""
        last, self._last = self._last, (float(count), now)
        if last is None or now <= last[1]:
            return None
        self.rate_hz = (count - last[0]) / (now - last[1])
        exp = self.expected_hz
        if exp > 0 and not (exp * (1 - self.tolerance) <= self.rate_hz <= exp * (1 + self.tolerance)):
            return f'rate {self.rate_hz:.1f} Hz, expected {exp:g} Hz'
        return None


def _scalar_items(counters: dict, prefix: str = ''):
    for name, value in counters.items():
        if isinstance(value, dict):
            yield from _scalar_items(value, f'{prefix}{name}.')
        elif isinstance(value, (bool, int, float, str)) or value is None:
            yield f'{prefix}{name}', value


def light_counters(node: Any) -> dict:
    """The node's counters, the cheap way (see the module docstring)."""
    plant_n = getattr(node, '_n', None)
    if isinstance(plant_n, dict) and 'ticks' in plant_n:      # a plant: its sample counters
        out = dict(plant_n)
        host = getattr(node, 'host', None)
        if host is not None:
            out.update(host.stats.n)
        switch = getattr(node, 'switch', None)
        if switch is not None:
            out.update(switch.counters())
        return out
    for name in ('counters', 'stats'):
        fn = getattr(node, name, None)
        if fn is not None:
            try:
                out = dict(fn())
                if isinstance(out.get('recorded'), dict):           # the recorder
                    out['messages'] = sum(out['recorded'].values())
                return out
            except Exception as exc:  # noqa: BLE001 - a status says so instead of failing
                return {'counters_error': f'{type(exc).__name__}: {exc}'}
    return {}


class NodeStatus:
    """The status of one node, from the change of its counters since the last call."""

    def __init__(self, node: Any, period_s: float):
        self.node = node
        self.period_s = float(period_s)
        self._prev: dict = {}
        self._progress_t: float | None = None
        self._progress = -1.0
        dt = getattr(node, 'dt', None)
        realtime = getattr(node, 'mode', '') == 'realtime' and dt is not None
        self.freq = FrequencyCheck(1.0 / float(dt) if realtime and dt else 0.0)

    def status(self, now: float):
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # type: ignore[import-untyped]

        node = self.node
        c = light_counters(node)
        prev, self._prev = self._prev, c
        level, notes = DiagnosticStatus.OK, []

        def raise_to(lvl, text):
            nonlocal level
            if ord(lvl) > ord(level):
                level = lvl
            notes.append(text)

        state = getattr(node, 'lifecycle_state', None)
        active = state in (None, 'active')
        key = next((k for k in PROGRESS if isinstance(c.get(k), (int, float))), None)
        progress = float(c[key]) if key else -1.0
        if key and progress != self._progress:
            self._progress, self._progress_t = progress, now
        finished = bool(getattr(node, 'finished', False))
        # ERROR: diverged or in a fallback
        last = getattr(node, '_last', None)
        # (a multichannel node's u and y are arrays: every entry counts)
        if isinstance(last, tuple) and len(last) >= 2 and not np.isfinite(last[1]).all():
            raise_to(DiagnosticStatus.ERROR, 'non-finite output')
        yk = getattr(node, '_yk', 0.0)
        if isinstance(yk, (float, np.ndarray)) and not np.isfinite(yk).all():
            raise_to(DiagnosticStatus.ERROR, 'non-finite y')
        bad = c.get('core_bad_samples', 0)
        if prev and bad > prev.get('core_bad_samples', 0):
            raise_to(DiagnosticStatus.ERROR, f'{bad} bad samples (safe output, no update)')
        model = getattr(node, 'model', None)
        if getattr(model, 'lost', False) and getattr(node, 'model_fallback', '') == 'internal':
            raise_to(DiagnosticStatus.ERROR, 'fallback: own estimator (no identifier/model)')
        if c.get('fault') or c.get('state') == 'fault':
            raise_to(DiagnosticStatus.ERROR, f'fault: {c.get("fault")}')
        # WARN: what went wrong in the last period
        if prev:
            ticks = c.get('ticks', 0) - prev.get('ticks', 0)
            late = c.get('late_ticks', 0) - prev.get('late_ticks', 0)
            if ticks > 0 and late > LATE_WARN * ticks:
                raise_to(DiagnosticStatus.WARN, f'{late} late ticks of {ticks} in the last period')
            for name in WARN_ON:
                grew = c.get(name, 0) - prev.get(name, 0)
                if isinstance(grew, (int, float)) and grew > 0:
                    raise_to(DiagnosticStatus.WARN, f'{name} +{grew:g}')
            if getattr(model, 'lost', False) and level == DiagnosticStatus.OK:
                raise_to(DiagnosticStatus.WARN, 'holding the last model (no identifier/model)')
        if key and active and not finished:
            warn = self.freq.update(progress, now)
            if warn is not None and self._progress_t is not None and progress > 0:
                raise_to(DiagnosticStatus.WARN, warn)
        # STALE: it had samples and has heard nothing for a while
        if (key and active and not finished and progress > 0 and self._progress_t is not None
                and now - self._progress_t >= STALE_PERIODS * self.period_s):
            raise_to(DiagnosticStatus.STALE,
                     f'no sample for {now - self._progress_t:.1f} s (inputs not heard)')
        if not notes:
            if not active:
                notes.append(f'{state} (lifecycle)')
            elif finished:
                notes.append('finished')
            elif key and progress <= 0:
                notes.append('waiting for the first sample')
            else:
                rate = self.freq.rate_hz
                notes.append(f'{progress:.0f} {key}' + (f', {rate:.0f} Hz' if math.isfinite(rate) else ''))
        values = [KeyValue(key=k, value=str(v)) for k, v in _scalar_items(c)]
        if state is not None:
            values.append(KeyValue(key='lifecycle_state', value=str(state)))
        if math.isfinite(self.freq.rate_hz):
            values.append(KeyValue(key='rate_hz', value=f'{self.freq.rate_hz:.3f}'))
        name = node.get_fully_qualified_name()
        return DiagnosticStatus(level=level, name=name, message='; '.join(notes),
                                hardware_id=type(node).__name__, values=values)


class Updater:
    """One process's diagnostics: a timer on ``owner`` publishing the statuses of ``nodes``
    (``owner`` first) on ``/diagnostics`` every ``period_s``, the first at once, and once more
    whenever a reader matches."""

    def __init__(self, owner: Any, nodes, period_s: float):
        from diagnostic_msgs.msg import DiagnosticArray  # type: ignore[import-untyped]

        self.owner = owner
        self.period_s = float(period_s)
        self.statuses = [NodeStatus(n, period_s) for n in nodes]
        self._array = DiagnosticArray
        self.pub = owner.create_publisher(DiagnosticArray, TOPIC, 10)
        self.published = 0
        self.timer = owner.create_timer(self.period_s, self.publish)
        # a reader that matches (a monitor started later, or discovery that took a while under
        # load) gets a status at once, not up to a period later: the readers are counted every
        # MATCH_POLL_S (the events executor the nodes spin does not deliver matched events)
        self._readers = 0
        self._burst = 0
        self.match_timer = owner.create_timer(min(MATCH_POLL_S, self.period_s), self._poll_readers)
        self.publish()

    def publish(self) -> None:
        now = time.monotonic()
        msg = self._array(status=[s.status(now) for s in self.statuses])
        msg.header.stamp = self.owner.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.published += 1

    def _poll_readers(self) -> None:
        count = self.pub.get_subscription_count()
        if count > self._readers:
            # the writer has matched a new reader; the reader may match the writer a little
            # later (a volatile reader drops what came before): the status once now and on the
            # next few polls
            self._burst = MATCH_BURST
        self._readers = count
        if self._burst > 0:
            self._burst -= 1
            self.publish()

    def close(self) -> None:
        self.timer.cancel()
        self.match_timer.cancel()


def attach_diagnostics(node: Any, nodes=None) -> Updater | None:
    """Publish the statuses of ``nodes`` (default: ``node`` and a realtime host's composed
    nodes) from ``node`` at its ``diagnostics_period_s`` (declared here on a node that has not:
    the recorder); None when it is 0 or diagnostic_msgs is not installed (logged)."""
    if not node.has_parameter('diagnostics_period_s'):
        from rclpy.exceptions import InvalidParameterValueException

        from anc_suite.ros.params import descriptor

        p = DIAGNOSTICS_PARAMS['diagnostics_period_s']
        try:
            node.declare_parameter('diagnostics_period_s', p.default, descriptor(p))
        except InvalidParameterValueException:
            pass
    period = float(node.get_parameter('diagnostics_period_s').value or 0.0)
    if not period > 0.0:
        return None
    try:
        import diagnostic_msgs.msg  # type: ignore[import-untyped]  # noqa: F401
    except ImportError:
        node.get_logger().warning('no /diagnostics: diagnostic_msgs is not installed '
                                  '(pip install ros-diagnostic-msgs)')
        return None
    if nodes is None:
        nodes = [node, *getattr(node, 'host_nodes', ())]
    return Updater(node, nodes, period)
