"""``pdc_controller`` [pdc]: the Widrow–Walach plant disturbance canceler (Figures 2–5) as a
ROS 2 node.

Subscribes ``plant/y``, ``plant/u`` (applied actuation), ``dither/delta`` (``dither_source:
topic``, the default: the ``dither`` node's frames) and, with ``model_source: topic``,
``identifier/model``; publishes ``pdc/u`` (controller output + dither), ``pdc/c`` (controller
output alone) and ``pdc/d_hat`` (the disturbance estimate d̂(k) = y(k) − P̂[u](k), in frames
of up to 50 samples, transient-local and always sent, so a recorder that matches late still
gets it from k = 0: compare it with ``plant/d``).
Sample k is computed when y(k), u_applied(k−1), δ(k) and (split form) the model
for k are in — the order of :func:`anc_compose.simulate`, so lockstep runs are identical to it.

``model_source: topic`` replaces the PDC's own RLS plant model by the identifier's: the
identifier must run the PDC's scheme (``scheme: B`` for PDC scheme B, ``A`` for A; C is only
approximated, see :mod:`anc_suite.nodes.identifier`) with the PDC's n, m, ``delta`` and
``forgetting``, and the PDC ``regressor: equation_error`` (the identifier is a plain ARX
estimator; it cannot reproduce the core's default prewhitened regression). The model (hence u)
is then bit-identical to the internal one (tested). The model copies take it through the PDC's
pole guard as usual. If the identifier stops, the last model is held
(``model_fallback: hold``) or the own estimator resumes (``internal``) after
``input_timeout_s``. A missing dither sample is replaced by 0 after
``input_timeout_s`` (counted in ``dither_missing``).

Switching ``scheme``, ``eta``, ``tuning``, ``fir_length`` and the orders while running is the
core's ``configure`` applied at a sample boundary; orders and ``fir_length`` re-size and reset.
The inputs, the fallbacks and the parameters are those of every controller node
(:class:`anc_suite.nodes.controller.ControllerNode`); this class adds ``pdc/c`` and
``pdc/d_hat``.
"""
from __future__ import annotations

import sys
import time

from anc_msgs_py import TOPICS
from anc_suite.nodes.controller import ControllerNode
from anc_suite.ros.publish import FramedSamples, ScalarPublisher
from anc_suite.ros.runner import run_node

__all__ = ['PdcController', 'main']


class PdcController(ControllerNode):
    """PDC node over :class:`anc_control.pdc.PlantDisturbanceCanceler` (the registry's ``pdc``).

    Parameters
    ----------
    node_name : str
        Node name (default ``pdc``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    kind = 'pdc'

    def setup_outputs(self, qos) -> None:
        self._pub_c = ScalarPublisher(self, TOPICS['pdc_c'], qos)
        self._pub_dhat = ScalarPublisher(self, TOPICS['pdc_d_hat'], qos)
        self._dhat_frames = FramedSamples(self._pub_dhat)

    def published(self, k: int, u: float) -> None:
        self._pub_c.publish(k, self.core.c)
        self._dhat_frames.push(k, self.core.d_hat, time.monotonic())

    def republish(self, j: int) -> None:
        self._pub_c.publish(j, self._last[2])

    def host_outputs(self, host) -> None:
        self._c_stream = host.stream(self._pub_c)
        self._dhat_stream = host.stream(self._pub_dhat)

    def host_published(self, k: int, u: float) -> None:
        core = self.core
        self._c_stream.push(k, core.c)
        self._dhat_stream.push(k, core.d_hat)

    def refresh_publishers(self) -> None:
        if self.host is not None:
            return                    # hosted: d̂ goes out in the host's frames
        self._dhat_frames.flush_if_old(time.monotonic())

    def flush_frames(self) -> dict:
        """Send the d̂ samples still held (the node is stopping); ``{topic: frames sent}``."""
        self._dhat_frames.flush()
        return {self._dhat_frames.topic: self._dhat_frames.sent}


def main(argv=None) -> int:
    """Console script ``pdc_controller``."""
    return run_node(PdcController, argv, name='pdc_controller')


if __name__ == '__main__':
    sys.exit(main())
