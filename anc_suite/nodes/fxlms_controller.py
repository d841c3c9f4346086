"""``fxlms_controller`` [fxlms]: feedforward filtered-x LMS on the plant's reference as a ROS 2
node (:class:`anc_control.feedforward.FeedforwardFxLMS`).

Subscribes ``plant/y``, ``plant/u`` (applied actuation), ``plant/x`` (the reference x(k), a
tachometer-like sine at the disturbance frequency), ``dither/delta`` (``dither_source: topic``,
the default; ``internal``: the core's own dither) and, with ``model_source: topic``,
``identifier/model`` (the secondary-path model: an identifier with ``scheme: B`` and the orders
``model_n``, ``model_m``); publishes ``fxlms/u`` (W[x] + dither), the third actuation topic of
the plant: swappable live with ``str/u`` and ``pdc/u``. Sample k is computed when y(k),
u_applied(k−1), x(k), δ(k) and (split form) the model for k are in — the order of
:func:`anc_compose.simulate`, so lockstep runs are identical to it.

A missing x(k) is waited for like the dither: at start-up while a ``plant/x`` publisher exists
and none has arrived yet, else for ``input_timeout_s``; then the sample is processed with
x = NaN — a bad sample for the core (u = δ only, nothing adapts), counted in
``reference_missing`` — until the reference is back. The inputs, fallbacks and parameters are
otherwise those of every controller node (:class:`anc_suite.nodes.controller.ControllerNode`).
"""
from __future__ import annotations

import math
import sys

import numpy as np
from std_msgs.msg import Float64MultiArray

from anc_control.multichannel import MULTICHANNEL_FXLMS_SCHEMA, MultichannelFxLMS
from anc_control.schema import Schema
from anc_msgs_py import TOPICS, sample_qos
from anc_suite.nodes.controller import ControllerNode
from anc_suite.ros.lifecycle import LIFECYCLE_PARAMS
from anc_suite.ros.runner import run_node

__all__ = ['FxlmsController', 'MultichannelFxlmsController', 'main']

#: reference samples kept at most for samples not processed yet
_X_KEEP = 4096


class FxlmsController(ControllerNode):
    """FxLMS node over :class:`anc_control.feedforward.FeedforwardFxLMS` (the registry's
    ``fxlms``).

    Parameters
    ----------
    node_name : str
        Node name (default ``fxlms``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    kind = 'fxlms'

    def __init__(self, node_name: str | None = None, **kwargs):
        self._xbuf: dict[int, float] = {}
        self._x_lost = False
        self.reference = {'reference_frames': 0, 'reference_missing': 0}
        super().__init__(node_name, **kwargs)
        self._sub_x = self.create_subscription(Float64MultiArray, TOPICS['x'], self._on_x,
                                               sample_qos(), raw=True)

    def _on_x(self, raw) -> None:
        k0 = self.buffer_frame(raw, self._xbuf, skip_past=True)
        if k0 is None:
            return
        self.reference['reference_frames'] += 1
        if len(self._xbuf) > _X_KEEP:
            kn = self.k_next or 0
            for j in [j for j in self._xbuf if j < kn]:
                del self._xbuf[j]
        if self._x_lost:
            self._x_lost = False
            self.get_logger().info(f'plant/x back at k={k0}')
        self.on_extra_input()

    def extra_ready(self, k: int) -> bool:
        if not self._x_lost and k not in self._xbuf:
            return False
        return super().extra_ready(k)

    def on_input_timeout(self, k: int) -> bool | None:
        if k not in self._xbuf and not self._x_lost:
            if self.reference['reference_frames'] == 0 and self.count_publishers(TOPICS['x']):
                self.get_logger().info(f'waiting for the first plant/x sample (k={k})',
                                       throttle_duration_sec=2.0)
                return True
            self._x_lost = True
            self.get_logger().warning(f'no plant/x for k={k} within {self.input_timeout_s:g} s: '
                                      'no control (u = dither) until it is back')
        return super().on_input_timeout(k)

    def step_checked(self, core, k: int, y: float, **kwargs) -> float:
        x = self._xbuf.pop(k, None)
        if x is None:
            self.reference['reference_missing'] += 1
            x = math.nan                   # a bad sample for the core: u = δ, nothing adapts
        return super().step_checked(core, k, y, x=x, **kwargs)

    def join_host(self, host) -> None:
        super().join_host(host)
        self.destroy_subscription(self._sub_x)      # the host passes x(k)

    def host_core_step(self, core, k: int, y: float, u_prev, delta, x: float) -> float:
        self._xbuf[k] = x
        return self.step_checked(core, k, y, u_prev=u_prev, dither=delta, theta=None)

    def counters(self) -> dict:
        out = super().counters()
        out.update(self.reference)
        return out


class MultichannelFxlmsController(FxlmsController):
    """The ``fxlms`` node over :class:`anc_control.multichannel.MultichannelFxLMS`, for a plant
    of K actuators × M sensors in the realtime host (:func:`anc_suite.nodes.realtime_host.compose`
    builds it for a multichannel plant; per-sample topics between processes carry one channel).

    Its parameters are the multichannel FxLMS's (``sensors``, ``actuators``, ``model_taps``,
    ``tone_probe``, …; docs/multichannel.md) and the controller nodes' own; ``sensors`` and
    ``actuators`` default to the plant's and must equal them. The dithers are the core's own
    (``dither_source: internal``, the default here; the dither node is single-channel). u(k)
    goes out on ``fxlms/u`` as a K-channel stream.

    Parameters
    ----------
    channels : (int, int)
        The plant's (M sensors, K actuators).
    """

    def __init__(self, node_name: str | None = None, *, channels=(1, 1), **kwargs):
        self._channels = (int(channels[0]), int(channels[1]))
        self.u_channels, self.u_vector = self._channels[1], True
        super().__init__(node_name, **kwargs)
        problem = self._problem()
        if problem:
            name = self.get_name()
            self.destroy_node()
            raise ValueError(f'{name}: {problem}')

    def _problem(self) -> str:
        M, K = self._channels
        core: MultichannelFxLMS = self.core
        if (core.M, core.K) != (M, K):
            return (f'sensors {core.M}, actuators {core.K}, but the plant has {M} sensors and '
                    f'{K} actuators')
        if self.dither_source == 'topic':
            return ('dither_source topic: the dither node is single-channel; the multichannel '
                    'FxLMS makes its K dithers (dither_source internal)')
        if self.model_source == 'topic':
            return 'model_source topic (the split form) is single-channel'
        return ''

    def node_specs(self) -> Schema:
        M, K = self._channels
        node = self.entry.node_params.with_defaults({'dither_source': 'internal'})
        return node | MULTICHANNEL_FXLMS_SCHEMA.with_defaults(
            {'sensors': M, 'actuators': K}) | LIFECYCLE_PARAMS

    def make_core(self):
        return MultichannelFxLMS(**self.core_params())

    def keep_history(self, n: int) -> None:
        """In-process: c(k) and δ(k) (n × K each) of the first ``n`` samples."""
        K = self._channels[1]
        self.history = {name: np.full((n, K), np.nan) for name in ('dither', 'c')}
        self._hn = n

    def host_core_step(self, core, k: int, y, u_prev, delta, x: float):
        """u(k) (K values) from y(k) (M values) and x(k); a sample the core counted bad is
        logged (throttled) as the single-channel nodes do."""
        before = core.bad_samples
        u = core.step(y, x=x, u_prev=u_prev)
        n = core.bad_samples
        if n > before:
            self.get_logger().warning(
                f'non-finite/implausible y({k}) or x({k}) = {x!r}: safe output, no update '
                f'({n} so far)', throttle_duration_sec=5.0)
        return u


def main(argv=None) -> int:
    """Console script ``fxlms_controller``."""
    return run_node(FxlmsController, argv, name='fxlms_controller')


if __name__ == '__main__':
    sys.exit(main())
