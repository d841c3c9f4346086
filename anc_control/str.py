"""Self-tuning regulator (Figure 1 of the paper): direct one-step-ahead minimum-variance control.

Each sample k the estimator is updated with y(k) and the actuation actually applied at k−1
(eqs 4–5 RLS, or eq 18 projection), then the law (9) with y* = 0 and the simplification (10)

    u(k) = −(a_1 y(k) + … + a_n y(k−n+1) + b_2 u(k−1) + … + b_m u(k−m+1)) / b_1

is evaluated with b_1 constrained in sign and magnitude (eqs 11–12) and u saturated to
[u_min, u_max]. θ = [a_1…a_n, b_1…b_m] as in :mod:`anc_control.armax`.

With ``delay`` d > 1 the law is Åström & Wittenmark's d-step-ahead minimum-variance law (direct
self-tuning): θ = [r_1…r_n, s_1…s_m] of the predictor y(k+d) = R(q⁻¹) y(k) + S(q⁻¹) u(k) is
estimated from the regressor delayed by d (:mod:`anc_control.dstep`) and the same expression,
with b → s, sets the d-step prediction to 0; s_1 is guarded by the β1 bounds (11)–(12).
"""
from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import cast

import numpy as np

from anc_control.armax import IDENTIFIER_SCHEMA, Y_LIMIT_PARAM
from anc_control.dstep import DStepTracker
from anc_control.estimators import RLS
from anc_control.schema import Param, PreparedChange, Schema
from anc_control.supervisor import SUPERVISOR_PARAMS, make_supervisor
from anc_control.tracking import (
    TRACE_PARAM,
    TRACKING_PARAM,
    ConstantTraceRLS,
    check_tracking,
    make_identifier,
)
from anc_core import kernels as _K
from anc_core.core import Core

__all__ = ['SelfTuningRegulator', 'STR_PARAMETERS', 'STR_SCHEMA']

_EST = IDENTIFIER_SCHEMA

#: the parameters of :class:`SelfTuningRegulator` (the estimator's are the identifier's)
STR_SCHEMA = Schema({
    'n': replace(_EST['n'], rebuilds=('estimator',)), 'm': replace(_EST['m'], rebuilds=('estimator',)),
    'estimator': replace(_EST['algorithm'], rebuilds=('estimator',)), 'delta': _EST['delta'],
    'forgetting': _EST['forgetting'], 'eta': _EST['eta'], 'c': _EST['c'],
    'trace_max': _EST['trace_max'], 'reset_threshold': _EST['reset_threshold'],
    'reset_value': _EST['reset_value'], 'tracking': TRACKING_PARAM, 'trace': TRACE_PARAM,
    'beta1_min': Param(1e-3, 0.0, math.inf, lo_open=True, unit='output units per actuation unit',
                       doc='lower bound |β1|min of |b1|, eqs (11)–(12); keep it below the true |b1|'),
    'beta1_sign': Param(1, kind=int, choices=(1, -1), unit='1', doc='known sign of b1'),
    'beta1_sign_tracking': Param(False, kind=bool,
                                 doc='follow a reversed actuator: when the estimate of b1 has '
                                     'the other sign than the law\'s, beyond beta1_min, for '
                                     'beta1_sign_hold samples in a row, the law takes that sign '
                                     '(counted in sign_flips, logged once); off: beta1_sign is '
                                     'the known sign of eqs (11)-(12), as in the paper'),
    'beta1_sign_hold': Param(20, 1, 10_000_000, kind=int, unit='samples',
                             doc='samples in a row the estimate of b1 has the other sign before '
                                 'beta1_sign_tracking turns the law\'s sign'),
    'u_min': Param(-10.0, -math.inf, 0.0, finite=False, unit='actuation units',
                   doc='lower saturation of u (< u_max; 0 is the safe output)'),
    'u_max': Param(10.0, 0.0, math.inf, finite=False, unit='actuation units',
                   doc='upper saturation of u'),
    'y_limit': Y_LIMIT_PARAM,
    'freeze': Param(False, kind=bool,
                    doc='fixed baseline: hold θ (no estimator update, the law keeps the held θ, '
                        'an external model is ignored); the paper\'s motivating comparison; '
                        'off resumes adaptation from the held state'),
    'delay': Param(1, 1, 1000, kind=int, unit='samples',
                   rebuilds=('delay',),
                   doc='horizon d of the minimum-variance law: 1 = the one-step law (9); d > 1 '
                       'estimates the d-step predictor y(k+d) = R y(k) + S u(k) directly (for a '
                       'dead time of d−1 samples) and sets its prediction to 0'),
    **SUPERVISOR_PARAMS,
}, label='STR')

#: every parameter :meth:`SelfTuningRegulator.configure` accepts
STR_PARAMETERS = tuple(STR_SCHEMA)

_ESTIMATOR_KEYS = {'n': 'n', 'm': 'm', 'estimator': 'algorithm', 'delta': 'delta',
                   'forgetting': 'forgetting', 'eta': 'eta', 'c': 'c', 'trace_max': 'trace_max',
                   'reset_threshold': 'reset_threshold', 'reset_value': 'reset_value'}
_LAW_KEYS = ('beta1_min', 'beta1_sign', 'beta1_sign_tracking', 'beta1_sign_hold', 'u_min',
             'u_max', 'y_limit', 'freeze', 'delay', 'tracking', 'trace', *SUPERVISOR_PARAMS)

_LOG = logging.getLogger('anc_control.str')


def _integral_sign(values: dict) -> dict:
    """``values`` with a ``beta1_sign`` that is a number equal to ±1 (1.0, numpy.int64(−1), …)
    as the int the schema takes: the Python API accepts any such number (the ROS parameter
    stays an integer); anything else is left for the schema to refuse."""
    sign = values.get('beta1_sign')
    if (not isinstance(sign, (bool, np.bool_)) and isinstance(sign, (int, float, np.number))
            and sign in (1, -1)):
        return {**values, 'beta1_sign': int(sign)}
    return values


def _checked(values: dict) -> dict:
    """A full STR parameter set checked parameter by parameter, then u_min < u_max."""
    values = _integral_sign(values)
    new = STR_SCHEMA.check(values)
    if not new['u_min'] < new['u_max']:
        raise ValueError(f"u_min must be < u_max, got u_min={values['u_min']!r}, "
                         f"u_max={values['u_max']!r}")
    return new


class SelfTuningRegulator(Core):
    """Direct self-tuning regulator with one-step-ahead minimum-variance law, eqs (1)–(12).

    The parameters (below, from :data:`STR_SCHEMA`; ValueError naming a parameter outside its
    domain, and u_min < u_max, checked after them):

    * ``n``, ``m``: the paper's orders are isolator 11/11, magnetostrictive 1/31, duct 50/150.
    * ``beta1_min`` must be below the true |b_1| of the plant, or the loop gain is reduced.
    * ``freeze``: the regulator keeps acting but adapts nothing — the estimator is not updated
      (its histories are) and the law keeps the θ held when freeze was switched on (in the
      split form the last external θ; ``step(theta=…)`` is then ignored); bad samples and the
      b_1 constraint are handled as always; off resumes from the held state (nothing reset).
    * ``delay`` d > 1: for a plant whose u→y path has a dead time of d−1 samples beyond the
      ZOH's one (b_1 = … = b_{d−1} = 0) the one-step law divides by a b_1 that is only noise;
      the regulator then estimates the d-step predictor y(k+d) = r_1 y(k) + … + r_n y(k−n+1) +
      s_1 u(k) + … + s_m u(k−m+1) from the pairs (φ(k−d), y(k)) — θ is [r…, s…] — and
      chooses u(k) so that this prediction is 0 (Åström & Wittenmark, Adaptive Control, §4.3);
      s_1 takes b_1's place in ``beta1_min``, ``beta1_sign``; a bad sample is replaced by its
      d-step prediction; an external ``theta`` (split form) must be the d-step predictor's.
    * ``tracking: constant_trace`` (fixed at construction): the constant-trace RLS of
      :mod:`anc_control.tracking`, alert for slow drifts (``reset_threshold`` then resets its P
      to the isotropic one of the same trace); 'reset' is the RLS above bit for bit. It needs
      ``estimator: rls`` (ValueError with projection, at construction and on a live change).
    * ``beta1_sign_tracking`` (off by default: the paper's b_1 of known sign): the estimator
      goes on estimating b_1 unconstrained (only the law's b_1 is clamped), and a reversed
      actuator shows within a few samples as an estimate of the other sign. When it stays of
      the other sign, by more than ``beta1_min``, for ``beta1_sign_hold`` samples in a row, the
      law takes that sign and P goes back to δ·I (``sign_flips``, ``beta1_sign_now`` in
      :meth:`diagnostics`; logged once); it turns back the same way. Samples are counted from
      the (n + m + 1)-th since the start or a reset: an estimate from fewer samples than it
      has parameters says nothing of b_1's sign. A reset, or a set of ``beta1_sign``, gives
      the law the parameter's sign again. Frozen, nothing is tracked.
    * The supervisor: u = the law's output times the supervisor's gain (0 while it measures
      the uncontrolled level, faded after a trip); a restart resets P to δ·I (θ kept);
      ``supervisor_backoff`` has no step to act on here.

    Notes
    -----
    ``step(y, *, x=None, u_prev=None, dither=None, theta=None)`` (docs/design.md, controller API):

    * ``u_prev`` is the actuation the plant applied at k−1; None → this regulator's own last
      (saturated) output. The estimator always regresses on this applied value.
    * ``dither``: optional probing signal δ(k) *added* to the law's output before saturation
      (None or 0 → the paper's STR, which has no dither).
    * ``theta``: a parameter vector from outside (split form: identifier node → model topic →
      STR); the law uses it and the internal estimator is not updated (its histories are).
      Given the θ of an :class:`~anc_control.armax.ArxIdentifier` fed the same y, u_prev, the
      output is bit-identical to the direct form.
    * a non-finite ``y``, or |y| > ``y_limit``, is a bad sample: u = 0.0 (the safe value), θ
      and P untouched, counted in ``bad_samples``; the model prediction takes its place in the
      output history. A non-finite or wrongly shaped external ``theta`` gives 0.0 / ValueError
      respectively.
    * No finite or non-finite y, u_prev, dither makes :meth:`step` raise, at this sample or a
      later one: the histories only hold finite, plausible values.
    """

    SCHEMA = STR_SCHEMA
    #: a change of these re-sizes and resets the estimator and the histories (n, m, estimator)
    #: or rebuilds the d-step tracker (delay)
    ALLOCATES = frozenset({'estimator', 'delay'})

    @classmethod
    def _validate(cls, raw) -> dict:
        return _checked(raw)

    @classmethod
    def _raw_values(cls, values: dict, base) -> dict:
        return _integral_sign(values)

    def _build(self) -> None:
        p = self._p
        self._law = {k: p[k] for k in _LAW_KEYS}
        # tracking 'reset': the plain ArxIdentifier (its RLS); 'constant_trace': anc_control.tracking
        self.identifier = make_identifier(p['tracking'], p['trace'],
                                          **{v: p[k] for k, v in _ESTIMATOR_KEYS.items()},
                                          y_limit=p['y_limit'])
        self._new_tracker()
        self._zero_counters()
        self._sup = make_supervisor(self._law)
        self._new_sign()
        self._u_last = 0.0
        self.c = 0.0
        self._ext: np.ndarray | None = None     # the last finite external θ the law used
        self._held: np.ndarray | None = None    # frozen: the held θ (None: the estimator's)

    def _new_tracker(self) -> None:
        """d > 1: the d-step predictor's estimation (:mod:`anc_control.dstep`); d = 1: None, the
        identifier itself (the paper's law, unchanged)."""
        d = self._law['delay']
        self._dstep = DStepTracker(self.identifier, d) if d > 1 else None

    def _zero_counters(self) -> None:
        self._counts = {'samples': 0, 'beta1_clamped': 0, 'saturated': 0, 'bad_samples': 0,
                        'bad_theta': 0, 'non_finite_output': 0, 'sign_flips': 0}

    def _new_sign(self) -> None:
        """The law's sign of b1 back to the ``beta1_sign`` parameter; no evidence against it."""
        self._sign = self._law['beta1_sign']
        self._against = 0               # samples in a row the estimate had the other sign
        self._sign_logged = False

    def _track_sign(self, b1: float) -> None:
        """``beta1_sign_tracking``: count the samples in a row whose estimate ``b1`` has the
        other sign than the law's by more than ``beta1_min``; at ``beta1_sign_hold`` the law
        takes the estimate's sign (a reversed actuator), counted and logged once."""
        law = self._law
        if not b1 * self._sign <= -law['beta1_min']:
            self._against = 0
            return
        self._against += 1
        if self._against < law['beta1_sign_hold']:
            return
        self._sign = -self._sign
        self._against = 0
        self._counts['sign_flips'] += 1
        self._alert()                   # the rest of θ is the old plant's too: P = δ·I
        if not self._sign_logged:
            self._sign_logged = True
            _LOG.warning('STR: the estimate of b1 had the other sign for %d samples: the law '
                         'now takes b1 of sign %+d (the actuator reversed?; counted in '
                         'sign_flips, logged once)', law['beta1_sign_hold'], self._sign)

    # -- settings (the constructor, settings, configure: anc_core.core.Core) ------------------
    @property
    def n(self) -> int:
        return self.identifier.n

    @property
    def m(self) -> int:
        return self.identifier.m

    def prepare(self, **changes) -> PreparedChange:
        """Validate ``changes`` against the current settings (ValueError naming the parameter)
        and compute the new settings of the law and the identifier, touching nothing: the
        expensive half of :meth:`configure`, for another thread than the sample clock (see
        :class:`~anc_control.schema.PreparedChange`). ``n``, ``m``, ``estimator`` re-size and
        reset the estimator and histories; ``delta`` re-initialises P; ``delay`` rebuilds the
        d-step tracker; others take effect from the next sample. ``freeze`` on holds the θ the
        law used last; off resumes adaptation from it (neither resets anything)."""
        prepared = super().prepare(**changes)
        raw, new, parts = prepared.new
        for key in ('tracking', 'trace'):       # the estimator's kind: fixed at construction
            if new[key] != self._p[key]:
                raise ValueError(f'{key} is fixed at start (construct a new STR to change it)')
        check_tracking(new['tracking'], new['estimator'])
        ident = {v: new[k] for k, v in _ESTIMATOR_KEYS.items() if k in changes}
        if 'y_limit' in changes:        # the internal identifier refuses the same samples
            ident['y_limit'] = new['y_limit']
        ident_new = self.identifier.prepare(**ident) if ident else None
        return PreparedChange(prepared.changes, prepared.base, (raw, new, parts, ident_new),
                              prepared.rebuilds)

    def apply_prepared(self, prepared: PreparedChange) -> bool:
        """Apply a change from :meth:`prepare` (the cheap half of :meth:`configure`); True when
        the estimator was re-sized and reset; :class:`~anc_control.schema.StaleChange` and
        nothing changed when the settings changed since it was prepared."""
        raw, new, parts, ident_new = prepared.new
        return super().apply_prepared(replace(prepared, new=(raw, new, (parts, ident_new))))

    def _apply(self, old: dict, new: dict, parts_ident) -> bool:
        parts, ident_new = parts_ident
        self._law = {k: new[k] for k in _LAW_KEYS}
        if new['freeze'] and not old['freeze']:
            self._held = None if self._ext is None else self._ext.copy()
        elif not new['freeze']:
            self._held = None
        rebuilt = self.identifier.apply_prepared(ident_new) if ident_new is not None else False
        if rebuilt:                     # a held θ of the old size is gone: the new estimator's
            self._ext = self._held = None
        if rebuilt or 'delay' in parts:
            self._new_tracker()
        if 'supervisor' in parts:
            self._sup = make_supervisor(self._law)
        if old['beta1_sign'] != new['beta1_sign'] or not new['beta1_sign_tracking']:
            self._new_sign()            # a sign set (or tracking off): the law takes it
        return rebuilt

    def load_model(self, theta) -> None:
        """Set the own estimator's θ = [a_1…a_n, b_1…b_m] (P is kept): e.g. to resume the own
        estimation from a model that came from outside (``step(theta=…)``)."""
        th = np.asarray(theta, dtype=np.float64)
        if th.shape != (self.n + self.m,) or not np.isfinite(th).all():
            raise ValueError(f'theta must be finite with shape (n+m,) = ({self.n + self.m},), '
                             f'got {th.shape}')
        self.identifier.estimator.theta[:] = th
        self._ext = self._held = None       # frozen, the law now holds the loaded θ

    def reset(self) -> None:
        """θ = 0, P = δ·I, zero histories and last output; counters zeroed (``freeze``, a
        setting, is kept: the held θ is then the zero estimate)."""
        self._ext = self._held = None
        self.identifier.reset()
        self.identifier.updates = self.identifier.bad_samples = self.identifier.bad_inputs = 0
        est = self.identifier.estimator
        est.windup_events = 0
        est.skipped = 0
        est.resets = 0
        if isinstance(est, (RLS, ConstantTraceRLS)):
            est.change_resets = 0
        self._zero_counters()
        self._sup = make_supervisor(self._law)
        self._new_sign()
        if self._dstep is not None:
            self._dstep.reset()
        self._u_last = 0.0
        self.c = 0.0

    # -- per sample -------------------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """The internal estimate [a_1…a_n, b_1…b_m] (a copy)."""
        return self.identifier.theta

    @property
    def u_last(self) -> float:
        """The last (saturated) output."""
        return self._u_last

    def step(self, y: float, *, x: float | None = None, u_prev: float | None = None,
             dither: float | None = None, theta=None) -> float:
        """One sample: update with y(k) and the applied u(k−1), return u(k). See class notes
        (``x``, the plant's reference, is taken and not used: the STR steps on y alone)."""
        counts = self._counts
        counts['samples'] += 1
        ident = self.identifier
        track = self._dstep or ident    # d > 1: θ from the regressor delayed by d (dstep)
        lim = self._law['y_limit']
        if u_prev is None:
            u_prev = self._u_last
        else:
            u_prev = float(u_prev)
            if not (math.isfinite(u_prev) and -lim <= u_prev <= lim):   # replaced, counted
                u_prev = math.nan
        y = float(y)
        if not (math.isfinite(y) and -lim <= y <= lim):   # non-finite or implausible: bad
            counts['bad_samples'] += 1
            track.observe(math.nan, u_prev)   # keeps histories aligned, θ/P untouched
            if self._sup is not None:
                self._sup.step(None)          # the detector holds
            return self._out(0.0)
        est = ident.estimator
        num = None
        if (theta is None and self._dstep is None and type(est) is RLS
                and not est.reset_threshold > 0.0 and not self._law['freeze']):
            # the paper's loop (own RLS, one-step law): the identifier's update and the law's
            # sums in one kernel call on its histories and covariance; the same operations as
            # ident.update(y, u_prev) followed by the law below
            model = ident.model
            yl, ul = model._y, model._u
            code, err, s, windup, yl._p, ul._p, num = _K.str_rls_step(
                yl._buf, yl._p, ul._buf, ul._p, model._phi, ident._clean_u(u_prev), y, est._P,
                est.theta, est._theta_prev, est._pphi, est.forgetting, est._scale, est.trace_max)
            if code == _K.RLS_OK and not windup and 1e-100 < s < 1e100:
                est._scale = s                 # take_status's common case, inlined
            else:
                est.take_status(code, err, s, windup, model._phi, y)
            ident.updates += 1
            self._ext = None
            th = est.theta
        elif (theta is None and self._dstep is not None and type(est) is RLS
                and not est.reset_threshold > 0.0 and not self._law['freeze']):
            num = self._dstep_fused(y, u_prev)
            self._ext = None
            th = est.theta
        elif self._law['freeze']:          # fixed baseline: histories only, the held θ
            track.observe(y, u_prev)
            th = ident.estimator.theta if self._held is None else self._held
        elif theta is None:
            track.update(y, u_prev)
            th = ident.estimator.theta
            self._ext = None
        else:
            th = np.asarray(theta, dtype=np.float64)
            if th.shape != (ident.n + ident.m,):
                raise ValueError(f'theta must have shape ({ident.n + ident.m},) = (n+m,), '
                                 f'got {th.shape}')
            track.observe(y, u_prev)
            if not np.isfinite(th).all():
                counts['bad_theta'] += 1
                return self._out(0.0)
            self._ext = th
        n = ident.n
        law = self._law
        b1 = th[n]
        if (law['beta1_sign_tracking'] and not law['freeze']
                and self._counts['samples'] > n + ident.m):
            self._track_sign(b1)
        sign = self._sign
        if not b1 * sign >= law['beta1_min']:
            b1 = law['beta1_min'] * sign
            counts['beta1_clamped'] += 1
        if num is None:
            model = ident.model
            num = _K.mv_sum(th, n, model._y.view(), model._u.view(), ident.m - 1)
        return self._output(-num / b1, y, dither)

    def _dstep_fused(self, y: float, u_prev: float) -> float:
        """The d-step tracker on the own RLS for a good y(k): its update (the regressor of
        d − 1 samples earlier) and the law's sums in one kernel call, the same operations as
        ``self._dstep.update(y, u_prev)`` and the law's :func:`~anc_core.kernels.mv_sum`;
        returns the sum."""
        ident = self.identifier
        est = cast(RLS, ident.estimator)
        ds, model = self._dstep, ident.model
        assert ds is not None
        yl, ul = model._y, model._u
        (code, err, s, windup, yl._p, ul._p, ds._i, ds._filled, num) = _K.str_dstep_step(
            yl._buf, yl._p, ul._buf, ul._p, model._phi, ds._ring, ds._i, ds._filled, ds._old,
            ident._clean_u(u_prev), y, est._P, est.theta, est._theta_prev, est._pphi,
            est.forgetting, est._scale, est.trace_max)
        if code >= 0:                       # −1: the ring is still filling, no update
            if code == _K.RLS_OK and not windup and 1e-100 < s < 1e100:
                est._scale = s              # take_status's common case, inlined
            else:
                est.take_status(code, err, s, windup, ds._old, y)
            ident.updates += 1
        return num

    def _output(self, u: float, y: float, dither: float | None) -> float:
        """The law's output u: times the supervisor's gain, plus the dither, saturated."""
        counts, law, sup = self._counts, self._law, self._sup
        if sup is not None:                   # the supervisor's gain on the law's output
            u *= sup.step(y)
            if sup.take_restart():            # the estimator alert again: P = δ·I (θ kept)
                self._alert()
        if dither is not None:
            u += float(dither)
        if not math.isfinite(u):
            counts['non_finite_output'] += 1
            return self._out(0.0)
        if u > law['u_max']:
            u = law['u_max']
            counts['saturated'] += 1
        elif u < law['u_min']:
            u = law['u_min']
            counts['saturated'] += 1
        return self._out(u)

    def _alert(self) -> None:
        """After the supervisor's fade or a turn of the law's sign: the estimator's covariance
        back to δ·I (θ kept), so that it follows what changed; the law has no step to back
        off."""
        est = self.identifier.estimator
        if isinstance(est, (RLS, ConstantTraceRLS)):
            est.P = np.eye(est.n) * est.delta

    def _out(self, u: float) -> float:
        self._u_last = u
        self.c = u
        return u

    def step_block(self, ys, dither=None, out=None) -> np.ndarray:
        """:meth:`step` over a block of measurements y(k) … y(k+B−1), each with u_prev = the own
        last output (a card's callback: the card applies what it was sent) and δ from ``dither``
        (None, or an array of the block's length); returns the B outputs (written into ``out``
        when given, a float64 array of that length). Equal to B calls of :meth:`step`, sample
        for sample; bad samples are handled as there."""
        ys = np.asarray(ys, dtype=np.float64).ravel()
        dv = None if dither is None else np.asarray(dither, dtype=np.float64).ravel()
        if dv is not None and dv.shape != ys.shape:
            raise ValueError(f'dither must have the block\'s length {ys.size}, got {dv.size}')
        if out is None:
            out = np.empty(ys.size)
        elif out.shape != ys.shape:
            raise ValueError(f'out must have the block\'s length {ys.size}, got {out.shape}')
        step = self.step
        for k, yk in enumerate(ys.tolist()):
            out[k] = step(yk, dither=None if dv is None else float(dv[k]))
        return out

    def run(self, y_seq, u_applied=None) -> np.ndarray:
        """Batch helper: :meth:`step` over a recorded y sequence (open-loop replay); ``u_applied``
        (same length) gives u_prev(k) = u_applied[k−1], else the own outputs are used."""
        y_seq = np.asarray(y_seq, dtype=np.float64)
        out = np.empty(y_seq.size)
        if u_applied is not None:
            u_applied = np.asarray(u_applied, dtype=np.float64)
            if u_applied.shape != y_seq.shape:
                raise ValueError(f'u_applied must have the shape of y_seq {y_seq.shape}, '
                                 f'got {u_applied.shape}')
        for k in range(y_seq.size):
            if u_applied is None:
                up = None
            else:
                up = float(u_applied[k - 1]) if k else 0.0
            out[k] = self.step(y_seq[k], u_prev=up)
        return out

    def diagnostics(self) -> dict:
        """Counters: samples, beta1_clamped, saturated, bad_samples (non-finite or |y| >
        y_limit), bad_theta, non_finite_output, sign_flips (``beta1_sign_tracking``; with
        beta1_sign_now, the sign the law takes now), and the estimator's updates, windup_events,
        skipped_updates, bad_inputs (non-finite or implausible u_prev), covariance_resets (all
        resets of P), change_resets (those on a detected change, ``reset_threshold``); plus
        trace_P (RLS) for monitoring."""
        out: dict[str, float] = dict(self._counts)
        out['beta1_sign_now'] = self._sign
        d = self.identifier.diagnostics()
        out['updates'] = d['updates']
        out['windup_events'] = d['windup_events']
        out['skipped_updates'] = d['skipped_updates']
        out['bad_inputs'] = d['bad_inputs']
        out['covariance_resets'] = d['covariance_resets']
        out['change_resets'] = d['change_resets']
        est = self.identifier.estimator
        if hasattr(est, 'trace'):
            out['trace_P'] = est.trace()
        if self._sup is not None:
            out.update(self._sup.diagnostics())
        return out
