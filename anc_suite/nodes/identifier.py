"""``system_identifier`` [identifier]: the plant estimator of Figure 1 (and the PDC's plant
modelling, Figures 3–5) as a ROS 2 node.

Subscribes ``plant/y`` and ``plant/u`` (and, by ``scheme``, ``dither/delta`` and ``pdc/c``);
publishes ``identifier/model`` — θ = [a_1…a_n, b_1…b_m] of
``y(k) = Σ a_i y(k−i) + Σ b_j w(k−j)`` with the sample index k of the last y used — every
``publish_every`` samples.

Schemes (which input w the model regresses on):

* ``A`` — w = the applied actuation u (Figure 1's STR split form, and PDC scheme A);
* ``B`` — w = the dither δ only (PDC scheme B); with the PDC's default equation-error regressor
  and equal ``delta``/``forgetting`` the model is the PDC's own estimate;
* ``C`` — w = δ, with the response of a model copy driven by the PDC's output c (``pdc/c``)
  removed from y before the update. The copy here uses the raw estimate (the PDC core's internal
  copy uses its pole-guarded one), so it is close to, not identical with, the PDC's own model.

Sample k is processed when y(k), u_applied(k−1) and the scheme's inputs for k−1 are in; a
missing dither or c sample is replaced by 0 after ``input_timeout_s`` (counted).
"""
from __future__ import annotations

import sys
from typing import Any

from rclpy.subscription import Subscription
from std_msgs.msg import Float64MultiArray

from anc_compose.registry import SECTIONS
from anc_control.armax import ArxIdentifier, ArxModel
from anc_msgs_py import TOPICS, model_qos, sample_qos
from anc_msgs_py.cdr import FrameEncoder, decode_scalar
from anc_suite.ros.consumer import SampleConsumer
from anc_suite.ros.lifecycle import LIFECYCLE_PARAMS, ManagedNode
from anc_suite.ros.publish import PublishFailures, publish_counted
from anc_suite.ros.runner import run_node

__all__ = ['SystemIdentifier', 'main', 'IDENTIFIER_SPECS']

#: every parameter of the node: the registry's ``identifier`` section (the estimator's
#: :data:`anc_control.armax.IDENTIFIER_SCHEMA` and the node's own)
IDENTIFIER_SPECS = SECTIONS['identifier'].node_schema()


class SystemIdentifier(SampleConsumer, ManagedNode):
    """Identifier node over :class:`anc_control.armax.ArxIdentifier`.

    Parameters
    ----------
    node_name : str
        Node name (default ``identifier``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = 'identifier', *, parameter_overrides=None, **node_kwargs):
        super().__init__(node_name, IDENTIFIER_SPECS | LIFECYCLE_PARAMS,
                         parameter_overrides=parameter_overrides, **node_kwargs)
        self.core = ArxIdentifier(**self.core_params())
        self.scheme = self.param('scheme')
        self.publish_every = int(self.param('publish_every'))
        self.input_timeout_s = float(self.param('input_timeout_s'))
        self._pub = self.create_publisher(Float64MultiArray, TOPICS['model'], model_qos())
        self._pub_failures = PublishFailures(self, TOPICS['model'])
        #: someone subscribes to identifier/model: asked per sample until true, then refreshed
        #: by the watchdog (~20 Hz)
        self._heard = False
        self._make_msg()
        self._dbuf: dict[int, float] = {}
        self._dbuf_seen = False
        self._cbuf: dict[int, float] = {}
        self._sub_d: Subscription[Any] | None = None
        self._sub_c: Subscription[Any] | None = None
        self._copy: ArxModel | None = None
        self._subscribe_scheme()
        self.extra = {'dither_missing': 0, 'c_missing': 0, 'published': 0}
        self.setup_inputs(intake_period_s=float(self.param('intake_period_s')))
        self.start_watchdog()
        self.ready()
        self.start_lifecycle()          # autostart (default): active, as an unmanaged node

    def lifecycle_cleanup(self) -> None:
        """Back to unconfigured: a fresh estimator from the current parameters."""
        self.core = ArxIdentifier(**self.core_params())

    def _make_msg(self) -> None:
        n, m = self.core.n, self.core.m
        self._model_nm = (n, m)
        self._raw = FrameEncoder.model(n, m)     # serialized model frames (no message conversion)

    def _subscribe_scheme(self) -> None:
        if self.scheme in ('B', 'C') and self._sub_d is None:
            self._sub_d = self.create_subscription(Float64MultiArray, TOPICS['dither'], self._on_d,
                                                   sample_qos(), raw=True)
        if self.scheme == 'C':
            if self._sub_c is None:
                self._sub_c = self.create_subscription(Float64MultiArray, TOPICS['pdc_c'],
                                                       self._on_c, sample_qos(), raw=True)
            self._copy = ArxModel(self.core.n, self.core.m)
        else:
            self._copy = None

    def _on_d(self, raw) -> None:
        if self.buffer_frame(raw, self._dbuf) is None:
            return
        self._dbuf_seen = True
        self.on_extra_input()

    def _on_c(self, raw) -> None:
        try:
            j, c = decode_scalar(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return
        self._cbuf[j] = c
        self.on_extra_input()

    # -- parameters -----------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        self.core.prepare(**core)

    def apply_changes(self, changes: dict, k: int) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        if core:
            self.core.configure(**core)
        if 'scheme' in changes and changes['scheme'] != self.scheme:
            self.scheme = changes['scheme']
            self.core.reset()
            self._subscribe_scheme()
        elif self._copy is not None and ('n' in core or 'm' in core):
            self._copy = ArxModel(self.core.n, self.core.m)
        if 'publish_every' in changes:
            self.publish_every = int(changes['publish_every'])
        if 'input_timeout_s' in changes:
            self.input_timeout_s = float(changes['input_timeout_s'])
        if self._model_nm != (self.core.n, self.core.m):
            self._make_msg()

    # -- samples --------------------------------------------------------------------------------
    def extra_ready(self, k: int) -> bool:
        if self.scheme == 'A' or k == self.k_first:
            return True
        if (k - 1) not in self._dbuf:
            return False
        return self.scheme != 'C' or (k - 1) in self._cbuf

    def on_input_timeout(self, k: int) -> bool | None:
        if not self._dbuf_seen and self.count_publishers(TOPICS['dither']):
            # start-up: a dither node exists but has not reached us yet (discovery): wait
            self.get_logger().info(f'waiting for the first dither/delta frame (k={k})',
                                   throttle_duration_sec=2.0)
            return True
        if (k - 1) not in self._dbuf:
            self._dbuf[k - 1] = 0.0
            self.extra['dither_missing'] += 1
        if self.scheme == 'C' and (k - 1) not in self._cbuf:
            self._cbuf[k - 1] = 0.0
            self.extra['c_missing'] += 1
        self.get_logger().warning(f'scheme {self.scheme}: input for k={k - 1} missing after '
                               f'{self.input_timeout_s:g} s: using 0', throttle_duration_sec=5.0)
        return None

    def process(self, k: int, y: float, u_prev) -> None:
        if not self.lifecycle_active:
            self._dbuf.pop(k - 1, None)    # inactive: the sample is taken, no model published
            self._cbuf.pop(k - 1, None)
            return
        core = self.core
        if self.scheme == 'A':
            core.update(y, 0.0 if u_prev is None else u_prev)
        else:
            w = self._dbuf.pop(k - 1, 0.0)
            if len(self._dbuf) > 100000:
                for old in [j for j in self._dbuf if j < k]:
                    del self._dbuf[old]
            if self.scheme == 'C':
                c = self._cbuf.pop(k - 1, 0.0)
                assert self._copy is not None      # scheme C keeps a copy (_subscribe_scheme)
                yc = self._copy.step(core.estimator.theta, c)
                core.update(y - yc, w)
            else:
                core.update(y, w)
        if k % self.publish_every == 0 and (self._heard or self._model_heard()):
            if publish_counted(self._pub, self._raw.frame(k, core.estimator.theta),
                               self._pub_failures):
                self.extra['published'] += 1

    def _model_heard(self) -> bool:
        self._heard = self._pub.get_subscription_count() > 0
        return self._heard

    def refresh_publishers(self) -> None:
        if self._heard:
            self._model_heard()

    def counters(self) -> dict:
        out = self.input_counters()
        out.update(self.extra)
        out.update(self.core_counters())
        return out

    def exit_report(self) -> str:
        c = self.counters()
        return (f'identifier: {c["processed"]} samples, {c["published"]} models, {c["gaps"]} gaps, '
                f'{c["duplicates"]} duplicates')


def main(argv=None) -> int:
    """Console script ``system_identifier``."""
    return run_node(SystemIdentifier, argv, name='system_identifier')


if __name__ == '__main__':
    sys.exit(main())
