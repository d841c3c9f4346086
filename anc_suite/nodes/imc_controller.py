"""``imc_controller`` [imc]: feedback IMC-FxLMS, the single-sensor feedback ANC, as a ROS 2 node
(:class:`anc_control.imc.FeedbackImcFxLMS`).

Subscribes ``plant/y``, ``plant/u`` (applied actuation: the input of its internal model Ŝ,
whose output it subtracts from y to regenerate the disturbance d̂ = y − Ŝ[u]), ``dither/delta``
(``dither_source: topic``, the default; ``internal``: the core's own dither) and, with
``model_source: topic``, ``identifier/model`` (the secondary-path model: an identifier with
``scheme: B`` and the orders ``model_n``, ``model_m``); publishes ``imc/u`` (W[d̂] + dither),
an actuation topic of the plant: swappable live with the other controllers'. Sample k is
computed when y(k), u_applied(k−1), δ(k) and (split form) the model for k are in — the order of
:func:`anc_compose.simulate`, so lockstep runs are identical to it. It needs no reference: the
inputs, fallbacks and parameters are those of every controller node
(:class:`anc_suite.nodes.controller.ControllerNode`).
"""
from __future__ import annotations

import sys

from anc_suite.nodes.controller import ControllerNode
from anc_suite.ros.runner import run_node

__all__ = ['ImcController', 'main']


class ImcController(ControllerNode):
    """IMC-FxLMS node over :class:`anc_control.imc.FeedbackImcFxLMS` (the registry's ``imc``).

    Parameters
    ----------
    node_name : str
        Node name (default ``imc``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    kind = 'imc'


def main(argv=None) -> int:
    """Console script ``imc_controller``."""
    return run_node(ImcController, argv, name='imc_controller')


if __name__ == '__main__':
    sys.exit(main())
