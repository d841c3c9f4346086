"""``pdc_controller`` [pdc]: the Widrow–Walach plant disturbance canceler (Figures 2–5) as a
ROS 2 node.

Subscribes ``plant/y``, ``plant/u`` (applied actuation), ``dither/delta`` (``dither_source:
topic``, the default: the ``dither`` node's frames) and, with ``model_source: topic``,
``identifier/model``; publishes ``pdc/u`` (controller output + dither), ``pdc/c`` (controller
output alone) and, while anyone subscribes, ``pdc/d_hat`` (the disturbance estimate
d̂(k) = y(k) − P̂[u](k), in frames of up to 50 samples: compare it with ``plant/d``).
Sample k is computed when y(k), u_applied(k−1), δ(k) and (split form) the model
for k are in — the order of :func:`anc_control.simulate`, so lockstep runs are identical to it.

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
"""
from __future__ import annotations

import sys
import time

import numpy as np

from anc_control.pdc import FORGETTING_MIN, REGRESSORS, SCHEMES, TUNINGS, PlantDisturbanceCanceler
from anc_msgs_py import TOPICS, sample_qos
from anc_suite.nodes._base import (
    MAX_ORDER,
    Float64MultiArray,
    FramedSamples,
    SampleConsumer,
    ScalarPublisher,
    Spec,
    complete_specs,
    core_defaults,
    decode_raw,
    run_node,
)
from anc_suite.nodes.str_controller import MODEL_SPECS, ModelInput

__all__ = ['PdcController', 'main', 'pdc_specs']


def pdc_specs() -> list[Spec]:
    d = core_defaults(PlantDisturbanceCanceler)
    f = {k: float(v) for k, v in d.items() if isinstance(v, float)}
    specs = [
        Spec('n', d['n'], 'AR order of the plant model (≥ 1); a change re-sizes and resets the '
             'model and the controller.', lo=1, hi=MAX_ORDER),
        Spec('m', d['m'], 'Input order of the plant model (≥ 1); a change re-sizes and resets.',
             lo=1, hi=MAX_ORDER),
        Spec('fir_length', d['fir_length'], 'Controller FIR length ℓ (≥ 1); a change re-sizes '
             'and resets the controller.', lo=1, hi=1_000_000),
        Spec('tuning', d['tuning'], 'Controller tuning: online = filtered-x LMS (Figures 3–5), '
             'offline = direct-LMS delayed inverse model (Figure 2).', choices=TUNINGS),
        Spec('scheme', d['scheme'], 'Dithering scheme of the plant modelling: A = total input u, '
             'B = dither only, C = dither with the controller-output copy removed.',
             choices=SCHEMES),
        Spec('eta', f['eta'], 'FxLMS learning rate η of eq (15), in (0, inf) ((0, 2) when '
             'normalized).', lo=0.0),
        Spec('delta', f['delta'], 'RLS P(−1) = δ·I of the plant model, in (0, inf).', lo=0.0),
        Spec('forgetting', f['forgetting'], f'RLS forgetting factor in [{FORGETTING_MIN:g}, 1] (below, '
             'the plant model diverges); a change resets the model.', lo=FORGETTING_MIN, hi=1.0),
        Spec('regressor', d['regressor'], 'What feeds the AR part of the model regression.',
             choices=REGRESSORS),
        Spec('normalized', bool(d['normalized']), 'Extension (off = the paper): normalised FxLMS.'),
        Spec('noise_model', d.get('noise_model', 'notch'), 'Prewhitening filter H of the '
             'prewhitened regressor: notch (one tone) or ar (AR(noise_order)).',
             choices=('notch', 'ar')),
        Spec('noise_order', d.get('noise_order', 2), 'Order ≥ 1 of the ar noise model.', lo=1,
             hi=1000),
        Spec('noise_forgetting', float(d.get('noise_forgetting', 0.999)), 'Forgetting factor in '
             '(0, 1] of the noise-model fit.', lo=0.0, hi=1.0),
        Spec('notch_radius', float(d.get('notch_radius', 0.0)), 'Pole radius rho in [0, 0.999] '
             'of the pole-zero notch (1 - h1 q^-1 + q^-2)/(1 - rho h1 q^-1 + rho^2 q^-2) that '
             'prewhitens the modelling regression (noise_model notch only; 0 = the FIR notch '
             'alone; online tuning only: offline tuning uses the FIR notch). Changing it resets the '
             'plant model.', lo=0.0, hi=0.999),
        Spec('noise_input', d.get('noise_input', 'signal'), 'What the noise model is fitted to: '
             'the modelling signal, or the modelling residual.', choices=('signal', 'residual')),
        Spec('adapt_after', d.get('adapt_after', 0), 'Extension: hold the FxLMS weights for this '
             'many samples (≥ 0; 0 = the paper).', lo=0),
        Spec('inverse_normalized', bool(d.get('inverse_normalized', True)), 'Offline tuning: '
             'normalise the inverse-model LMS step (mu_inverse in (0, 2) then).'),
        Spec('loop_gain', float(d.get('loop_gain', 1.0)), 'Offline tuning, extension: gain κ in '
             '(0, 1] of the copy of Q in the loop (1 = the paper).', lo=0.0, hi=1.0),
        Spec('mu_inverse', f['mu_inverse'], 'Offline tuning: LMS step of the inverse model, in '
             '(0, inf).', lo=0.0),
        Spec('modelling_delay', d['modelling_delay'], 'Offline tuning: modelling delay Δ in '
             '[1, fir_length] samples.', lo=1, hi=1_000_000),
        Spec('dither2_amplitude', f['dither2_amplitude'], 'Offline tuning: amplitude of the second '
             'dither, > 0.', lo=0.0),
        Spec('guard_radius', f['guard_radius'], 'Largest pole modulus allowed in the model copies, '
             'in (0, 1).', lo=0.0, hi=1.0),
        Spec('dither_amplitude', f['dither_amplitude'], 'Internal dither (dither_source: internal) '
             'amplitude ≥ 0.', lo=0.0),
        Spec('dither_distribution', d['dither_distribution'], 'Internal dither distribution.',
             choices=('uniform', 'gaussian')),
        Spec('seed', int(d['seed'] or 0), 'Seed ≥ 0 of the internal dithers.', lo=0),
        Spec('u_min', float(d['u_min']), 'Lower limit of u (u_min < u_max; -inf = none).'),
        Spec('u_max', float(d['u_max']), 'Upper limit of u (inf = none).'),
        Spec('guard_every', None, 'Check the model poles every this many samples (≥ 1; unset: '
             'max(10, 2n)).', lo=1, kind='integer'),
        Spec('dither_source', 'topic', 'Where δ(k) comes from: topic (dither/delta, the dither '
             'node) or internal (the core\'s own generator: dither_amplitude, seed).',
             choices=('topic', 'internal'), core=False),
    ]
    return complete_specs(specs + MODEL_SPECS, PlantDisturbanceCanceler)


class PdcController(SampleConsumer):
    """PDC node over :class:`anc_control.pdc.PlantDisturbanceCanceler`.

    Parameters
    ----------
    node_name : str
        Node name (default ``pdc``).
    parameter_overrides : list of rclpy.parameter.Parameter, optional
        Initial parameter values.
    **node_kwargs
        Passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, node_name: str = 'pdc', *, parameter_overrides=None, **node_kwargs):
        super().__init__(node_name, pdc_specs(), parameter_overrides=parameter_overrides,
                         **node_kwargs)
        self.core = PlantDisturbanceCanceler(**self.core_params())
        self.dither_source = self.param('dither_source')
        self.model_source = self.param('model_source')
        self.model_every = int(self.param('model_every'))
        self.model_fallback = self.param('model_fallback')
        self.input_timeout_s = float(self.param('input_timeout_s'))
        qos = sample_qos()
        self._pub_u = ScalarPublisher(self, TOPICS['pdc_u'], qos)
        self._pub_c = ScalarPublisher(self, TOPICS['pdc_c'], qos)
        self._pub_dhat = ScalarPublisher(self, TOPICS['pdc_d_hat'], qos)
        self._dhat_frames = FramedSamples(self._pub_dhat)
        self._dbuf: dict[int, float] = {}
        self._sub_d = None
        self._dither_lost = False
        self.extra = {'dither_missing': 0, 'dither_frames': 0}
        self._last = (-1, 0.0, 0.0)
        self.history = None
        self.model = ModelInput(self, lambda: self.core.n + self.core.m)
        self._inputs_for_sources()
        self.setup_inputs()
        self.start_watchdog()
        self.ready()

    def _inputs_for_sources(self) -> None:
        if self.dither_source == 'topic' and self._sub_d is None:
            self._sub_d = self.create_subscription(Float64MultiArray, TOPICS['dither'], self._on_d,
                                                   sample_qos(), raw=True)
        if self.model_source == 'topic':
            self.model.ensure()

    def keep_history(self, n: int) -> None:
        """In-process: keep δ(k), c(k) and d̂(k) of the first ``n`` samples (NaN = not
        processed)."""
        self.history = {'dither': np.full(n, np.nan), 'c': np.full(n, np.nan),
                        'd_hat': np.full(n, np.nan)}
        self._hn = n

    def _on_d(self, raw) -> None:
        try:
            k0, values = decode_raw(raw)
        except ValueError:
            self._cnt['bad_messages'] += 1
            return
        kn = self.k_next
        buf = self._dbuf
        for i, v in enumerate(values.tolist()):
            j = k0 + i
            if kn is None or j >= kn:
                buf[j] = v
        self.extra['dither_frames'] += 1
        if self._dither_lost:
            self._dither_lost = False
            self.get_logger().info(f'dither/delta back at k={k0}')
        self.on_extra_input()

    # -- parameters -----------------------------------------------------------------------------
    def validate_changes(self, changes: dict) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        self.try_configure(self.core, core)

    def apply_changes(self, changes: dict, k: int) -> None:
        core = {n: v for n, v in changes.items() if self._specs[n].core}
        if core:
            self.core.configure(**core)
            if 'n' in core or 'm' in core:
                self.model.held = None
        for name in ('dither_source', 'model_source', 'model_fallback'):
            if name in changes:
                setattr(self, name, changes[name])
        if 'model_every' in changes:
            self.model_every = int(changes['model_every'])
        if 'input_timeout_s' in changes:
            self.input_timeout_s = float(changes['input_timeout_s'])
        self._inputs_for_sources()

    # -- samples --------------------------------------------------------------------------------
    def extra_ready(self, k: int) -> bool:
        if self.dither_source == 'topic' and not self._dither_lost and k not in self._dbuf:
            return False
        if self.model_source == 'topic':
            return self.model.ready(k, self.model_every)
        return True

    def on_input_timeout(self, k: int) -> bool | None:
        if (self.dither_source == 'topic' and k not in self._dbuf
                and self.extra['dither_frames'] == 0 and self.count_publishers(TOPICS['dither'])):
            # start-up: a dither node exists but has not reached us yet (discovery): wait
            self.get_logger().info(f'waiting for the first dither/delta frame (k={k})',
                                   throttle_duration_sec=2.0)
            return True
        if self.dither_source == 'topic' and k not in self._dbuf:
            self._dither_lost = True
            self.get_logger().warning(
                f'no dither/delta for k={k} within {self.input_timeout_s:g} s: using δ = 0 until it '
                f'is back ({self.extra["dither_frames"]} frames so far, '
                f'{self.count_publishers(TOPICS["dither"])} publishers)')
        if self.model_source == 'topic' and not self.model.ready(k, self.model_every):
            self.model.timeout(k, self.model_fallback)
            if self.model_fallback == 'internal' and self.model.held is not None:
                self.core.load_model(self.model.held)   # the own estimator resumes from it

    def process(self, k: int, y: float, u_prev) -> None:
        core = self.core
        if self.dither_source == 'topic':
            delta = self._dbuf.pop(k, None)
            if delta is None:
                delta = 0.0
                self.extra['dither_missing'] += 1
        else:
            delta = None
        theta = None
        if self.model_source == 'topic':
            theta = self.model.take(k)
            if self.model.lost and self.model_fallback == 'internal':
                theta = None                  # the own estimator until the identifier is back
        u = self.step_checked(core, k, y, u_prev=u_prev, dither=delta, theta=theta)
        c = core.c
        self._last = (k, u, c)
        self._pub_u.publish(k, u)
        self._pub_c.publish(k, c)
        self._dhat_frames.push(k, core.d_hat, time.monotonic())
        h = self.history
        if h is not None and k < self._hn:
            h['c'][k] = c
            h['dither'][k] = core.dither
            h['d_hat'][k] = core.d_hat

    def refresh_publishers(self) -> None:
        self._pub_dhat.refresh()
        self._dhat_frames.flush_if_old(time.monotonic())

    def flush_frames(self) -> dict:
        """Send the d̂ samples still held (the node is stopping); ``{topic: frames sent}``."""
        self._dhat_frames.flush()
        return {self._dhat_frames.topic: self._dhat_frames.sent}

    def realtime_priority(self) -> int:
        return int(self.param('realtime_priority'))

    def on_duplicate(self, j: int) -> None:
        if j == self._last[0]:
            self._pub_u.publish(j, self._last[1])
            self._pub_c.publish(j, self._last[2])

    def counters(self) -> dict:
        out = self.input_counters()
        out.update(self.extra)
        out.update(self.model.counts)
        out.update(self.core_counters())
        return out

    def exit_report(self) -> str:
        c = self.counters()
        return (f'pdc: {c["processed"]} samples, {c["gaps"]} gaps, {c["duplicates"]} duplicates, '
                f'{c["dither_missing"]} missing dither samples')


def main(argv=None) -> int:
    """Console script ``pdc_controller``."""
    return run_node(PdcController, argv, name='pdc_controller')


if __name__ == '__main__':
    sys.exit(main())
