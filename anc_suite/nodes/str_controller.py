"""``str_controller`` [str]: the self-tuning regulator of Figure 1 as a ROS 2 node.

Subscribes ``plant/y``, ``plant/u`` (the applied actuation) and — with ``model_source: topic`` —
``identifier/model``; publishes ``str/u``. Sample k is computed when y(k), u_applied(k−1) (k > 0)
and, in split form, the identifier's model for k are in: exactly the order of
:func:`anc_compose.simulate`, so lockstep runs are sample-for-sample identical to it.

Forms (``model_source``)
------------------------
* ``internal`` — direct form: the node's own estimator (``estimator``, ``delta``, …).
* ``topic`` — Figure 1's split form: the ``identifier`` node estimates θ (it must run
  ``scheme: A`` with the same n, m and estimator settings; then u is bit-identical to the direct
  form). The model of sample k is awaited when ``k % model_every == 0`` (set ``model_every`` to
  the identifier's ``publish_every``). If it does not arrive within ``input_timeout_s`` the STR
  holds the last model (``model_fallback: hold``) or falls back to its own estimator started from
  the last model (``model_fallback: internal``), warns, and re-engages as soon as the identifier
  publishes again.

The inputs, the split form's hold and fallback and the parameters are those of every controller
node (:class:`anc_suite.nodes.controller.ControllerNode`); a controller that is not driving the
plant keeps running, so it stays identified and can take over at a swap.
"""
from __future__ import annotations

import sys

from anc_suite.nodes.controller import ControllerNode
from anc_suite.ros.runner import run_node

__all__ = ['StrController', 'main']


class StrController(ControllerNode):
    """Self-tuning regulator node over :class:`anc_control.str.SelfTuningRegulator` (the
    registry's ``str``).

    Parameters
    ----------
    node_name : str
        Node name (default ``str``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    kind = 'str'


def main(argv=None) -> int:
    """Console script ``str_controller``."""
    return run_node(StrController, argv, name='str_controller')


if __name__ == '__main__':
    sys.exit(main())
