"""``str_controller`` [str]: the self-tuning regulator of Figure 1 as a ROS 2 node.

Subscribes ``plant/y``, ``plant/u`` (the applied actuation) and — with ``model_source: topic`` —
``identifier/model``; publishes ``str/u``. Sample k is computed when y(k), u_applied(k−1) (k > 0)
and, in split form, the identifier's model for k are in: exactly the order of
:func:`anc_control.simulate`, so lockstep runs are sample-for-sample identical to it.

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

A controller that is not driving the plant keeps running: it sees y and the u that was actually
applied, so it stays identified and can take over at a swap.
"""
from __future__ import annotations

import sys

import numpy as np

from anc_control.str import SelfTuningRegulator
from anc_msgs_py import TOPICS, decode_model, model_qos, sample_qos
from anc_suite.nodes._base import (
    MAX_ORDER,
    Float64MultiArray,
    SampleConsumer,
    ScalarPublisher,
    Spec,
    complete_specs,
    core_defaults,
    rt_priority_spec,
    run_node,
)

__all__ = ['StrController', 'main', 'str_specs', 'MODEL_SPECS']

#: node-only parameters shared by the controllers that can take the identifier's model
MODEL_SPECS = [
    Spec('model_source', 'internal', 'Where the plant model comes from: internal (own estimator) '
         'or topic (identifier/model, split form).', choices=('internal', 'topic'), core=False),
    Spec('model_every', 1, 'Split form: the model of sample k is awaited when k % model_every == 0 '
         '(= the identifier\'s publish_every).', lo=1, hi=1_000_000, core=False),
    Spec('model_fallback', 'hold', 'Split form, when the identifier stops: hold the last model, or '
         'fall back to the own estimator (started from the last model).',
         choices=('hold', 'internal'), core=False),
    Spec('input_timeout_s', 0.5, 'Seconds to wait for an awaited model / dither sample before '
         'the fallback (s, > 0; keep it below the plant\'s actuation_timeout_s).',
         lo=1e-3, hi=3600.0, core=False),
    rt_priority_spec('(y(k) in → u(k) out within one sample period in a realtime loop)'),
]


def str_specs() -> list[Spec]:
    d = core_defaults(SelfTuningRegulator)
    specs = [
        Spec('n', d['n'], 'ARX order of past outputs (n ≥ 1); a change re-sizes and resets the '
             'estimator.', lo=1, hi=MAX_ORDER),
        Spec('m', d['m'], 'ARX order of past inputs (m ≥ 1); a change re-sizes and resets the '
             'estimator.', lo=1, hi=MAX_ORDER),
        Spec('estimator', d['estimator'], 'Identification algorithm: RLS eqs (4)–(5) or projection '
             'eq (18); a change resets the estimator.', choices=('rls', 'projection')),
        Spec('delta', float(d['delta']), 'RLS initial covariance P(−1) = δ·I, δ in (0, inf); a '
             'change re-initialises P.', lo=0.0),
        Spec('forgetting', float(d['forgetting']), 'RLS forgetting factor λ in (0, 1] (1 = paper).',
             lo=0.0, hi=1.0),
        Spec('eta', float(d['eta']), 'Projection step η in (0, 2).', lo=0.0, hi=2.0),
        Spec('c', float(d['c']), 'Projection denominator constant, in (0, inf) (paper: 1).', lo=0.0),
        Spec('beta1_min', float(d['beta1_min']), 'Lower bound |β1|min of |b1|, eqs (11)–(12), in '
             '(0, inf).', lo=0.0),
        Spec('beta1_sign', int(d['beta1_sign']), 'Known sign of b1.', choices=(1, -1)),
        Spec('u_min', float(d['u_min']), 'Lower saturation of u (u_min ≤ 0 < u_max).'),
        Spec('u_max', float(d['u_max']), 'Upper saturation of u (u_min < 0 ≤ u_max).'),
        Spec('trace_max', None, 'RLS covariance windup bound on trace(P) (> 0; unset: the '
             'estimator\'s default).', lo=0.0, kind='double'),
    ]
    return complete_specs(specs + MODEL_SPECS, SelfTuningRegulator)


class ModelInput:
    """The ``identifier/model`` input of a controller: buffering, awaiting, hold and fallback."""

    def __init__(self, node: SampleConsumer, n_params):
        self.node = node
        self.n_params = n_params      # callable → current n + m expected
        self.buf: dict[int, np.ndarray] = {}
        self.held: np.ndarray | None = None
        self.lost = False
        self.counts = {'models': 0, 'model_mismatch': 0, 'model_timeouts': 0, 'bad_models': 0}
        self.sub = None

    def ensure(self) -> None:
        """Subscribe to identifier/model (only when the split form is used: no cost otherwise)."""
        if self.sub is None:
            self.sub = self.node.create_subscription(Float64MultiArray, TOPICS['model'],
                                                     self._on_model, model_qos())

    def _on_model(self, msg) -> None:
        try:
            frame = decode_model(msg)
        except ValueError:
            self.counts['bad_models'] += 1
            return
        node = self.node
        kn = node.k_next
        if kn is not None and frame.k < kn:
            return
        self.counts['models'] += 1
        self.buf[frame.k] = frame.theta
        if len(self.buf) > 1000:
            for old in sorted(self.buf)[:500]:
                del self.buf[old]
        if self.lost:
            self.lost = False
            node.get_logger().info(f'identifier/model back at k={frame.k}: using the identifier again')
        node.on_extra_input()

    def awaited(self, k: int, every: int) -> bool:
        return not self.lost and k % every == 0

    def ready(self, k: int, every: int) -> bool:
        return not self.awaited(k, every) or k in self.buf

    def take(self, k: int) -> np.ndarray | None:
        """The model to use at k (the awaited one, else the held one); None → none yet."""
        th = self.buf.pop(k, None)
        if th is not None:
            if th.size != self.n_params():
                self.counts['model_mismatch'] += 1
                self.node.get_logger().warning(
                    f'identifier/model has {th.size} coefficients, this node needs '
                    f'{self.n_params()} (n + m): ignored', throttle_duration_sec=5.0)
            else:
                self.held = th
        for old in [j for j in self.buf if j < k]:
            del self.buf[old]
        return self.held

    def timeout(self, k: int, fallback: str) -> None:
        self.lost = True
        self.counts['model_timeouts'] += 1
        what = ('holding the last model' if fallback == 'hold' or self.held is None
                else 'falling back to the own estimator')
        if self.held is None:
            what = 'no model received yet: using the own estimator'
        self.node.get_logger().warning(f'no identifier/model for k={k} within '
                                    f'{self.node.input_timeout_s:g} s: {what}')


class StrController(SampleConsumer):
    """Self-tuning regulator node over :class:`anc_control.str.SelfTuningRegulator`.

    Parameters
    ----------
    node_name : str
        Node name (default ``str``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = 'str', *, parameter_overrides=None, **node_kwargs):
        super().__init__(node_name, str_specs(), parameter_overrides=parameter_overrides,
                         **node_kwargs)
        self.core = SelfTuningRegulator(**self.core_params())
        self.model_source = self.param('model_source')
        self.model_every = int(self.param('model_every'))
        self.model_fallback = self.param('model_fallback')
        self.input_timeout_s = float(self.param('input_timeout_s'))
        self._pub = ScalarPublisher(self, TOPICS['str_u'], sample_qos())
        self._last = (-1, 0.0)
        self._own = False             # fallback: own estimator (split form, identifier lost)
        self.setup_inputs()
        self.model = ModelInput(self, lambda: self.core.n + self.core.m)
        if self.model_source == 'topic':
            self.model.ensure()
        self.start_watchdog()
        self.ready()

    # -- parameters -----------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        self.try_configure(self.core, core)

    def apply_changes(self, changes: dict, k: int) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        if core:
            self.core.configure(**core)
        for name in ('model_source', 'model_fallback'):
            if name in changes:
                setattr(self, name, changes[name])
        if self.model_source == 'topic':
            self.model.ensure()
        if 'model_every' in changes:
            self.model_every = int(changes['model_every'])
        if 'input_timeout_s' in changes:
            self.input_timeout_s = float(changes['input_timeout_s'])
        if 'n' in changes or 'm' in changes:
            self.model.held = None

    # -- samples --------------------------------------------------------------------------------
    def extra_ready(self, k: int) -> bool:
        if self.model_source != 'topic':
            return True
        return self.model.ready(k, self.model_every)

    def on_input_timeout(self, k: int) -> None:
        if self.model_source == 'topic':
            self.model.timeout(k, self.model_fallback)
            if self.model_fallback == 'internal' and self.model.held is not None:
                self.core.identifier.estimator.theta[:] = self.model.held

    def process(self, k: int, y: float, u_prev) -> None:
        core = self.core
        if self.model_source == 'topic':
            theta = self.model.take(k)
            if theta is None or (self.model.lost and self.model_fallback == 'internal'):
                u = self.step_checked(core, k, y, u_prev=u_prev)
            else:
                u = self.step_checked(core, k, y, u_prev=u_prev, theta=theta)
        else:
            u = self.step_checked(core, k, y, u_prev=u_prev)
        self._last = (k, u)
        self._pub.publish(k, u)

    def on_duplicate(self, j: int) -> None:
        if j == self._last[0]:
            self._pub.publish(j, self._last[1])

    def realtime_priority(self) -> int:
        return int(self.param('realtime_priority'))

    def counters(self) -> dict:
        out = self.input_counters()
        out.update(self.model.counts)
        out.update(self.core_counters())
        return out

    def exit_report(self) -> str:
        c = self.counters()
        return (f'str: {c["processed"]} samples, {c["gaps"]} gaps, {c["duplicates"]} duplicates, '
                f'{c["model_timeouts"]} model timeouts')


def main(argv=None) -> int:
    """Console script ``str_controller``."""
    return run_node(StrController, argv, name='str_controller')


if __name__ == '__main__':
    sys.exit(main())
