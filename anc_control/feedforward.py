"""Feedforward filtered-x LMS on a measured reference (the issue "Beyond the paper", item 4).

The PDC of the paper has to *estimate* its reference (d̂ = y − P̂[u]); a tachometer gives it for
free. :class:`FeedforwardFxLMS` takes the reference x(k) (the plant's ``plant/x``, a sine at the
disturbance frequency) and is assembled from the tested blocks of :mod:`anc_control`:

* **controller** — :class:`~anc_control.fir.FxLMS`: FIR W of length ℓ on x, c(k) = W[x](k),
  ``w ← w − μ·y(k)·x̂(k)`` (eq 15 with e = −y), x̂ = Ŝ[x] from an ARX copy of the secondary-path
  model Ŝ (plant u→y, with its one-sample delay); u(k) = c(k) + δ(k).
* **secondary-path model** — ``secondary_model: online``: identified while controlling with the
  dither only (scheme B of the PDC): :class:`~anc_control.estimators.RLS` on the ARX regression
  ``H[y](k) = Σ a_i H[y](k−i) + Σ b_j H[δ](k−j)``, both sides prewhitened by the pole-zero notch
  H at the reference's frequency (fitted from x by a one-parameter RLS): the disturbance and the
  controller's response, both tones at that frequency, leave the regression, so the dither is
  identified against the sensor noise only. ``given``: Ŝ = ``model_theta`` (or
  :meth:`FeedforwardFxLMS.load_model`), not adapted. ``online_fir`` (a broadband
  disturbance, where the notch has no tone to take out): an FIR b_1..b_m of the dither,
  RLS on ``y(k) = Σ b_j δ(k−j) + Σ g_i x̃(k−i+1)`` with ``model_reference_taps`` taps g of the
  reference (θ = [0…0, b]). The dither is independent of the disturbance and of W[x̃], so b is
  unbiased; the g take the part of y coherent with the reference out of the regression's error,
  and W adapts on y less the model's response to the dither. A forgetting factor below 1 lets
  g follow W while it adapts. Either way the model copy runs the coefficients that passed the
  pole guard (:mod:`anc_control.poles`).

θ = [a_1..a_n, b_1..b_m] in the :mod:`anc_control.armax` convention (n = ``model_n``,
m = ``model_m``): an ``identifier`` node with ``scheme: B`` supplies it in the split form.

* **feedback neutralisation** (optional, ``feedback_model``): a reference microphone that hears
  the secondary speaker measures x = x_p + F[u] (the duct's ``reference_feedback``); the
  controller then subtracts its model's output, x̃(k) = x(k) − Σ_{i=1..L} f̂_i u(k−i) (u the
  actuation applied, ``u_prev``), and W and the filtered reference run on x̃.
  ``given``: f̂ = ``feedback_theta`` (measured offline, e.g. with
  :func:`anc_control.fitting.fit_fir` on a white-noise run with the primary source off), not
  adapted (:class:`~anc_control.neutraliser.FeedbackNeutraliser`). ``online``:
  RLS on ``H[x](k) = Σ f_i H[u](k−i)``, prewhitened by the same notch H as the secondary-path
  model, so the tone of x (x_p and the controller's own tonal feedback) leaves the regression and
  the broadband part of u (the dither) identifies F; meant for a tonal reference (a broadband x_p
  is not removed by the notch and biases the estimate: model F offline then). ``none``: x̃ = x.

* **tone tracking** (optional, ``tone_track``): the notch leaves the dither nothing at the tone,
  the one frequency a tonal W needs, so the model there is interpolation, and a sign flip of the
  path (or a fast phase change) is never seen by the online model. The
  :class:`~anc_control.tone_track.ToneTracker` measures S(ω̂) from block phasors of y and of
  u(k−1) against the unit sinusoid of x̃ (u without its dither; a small sign-alternating tonal
  probe keeps it excited): complex
  RLS with forgetting on the differences of consecutive blocks (the disturbance's phasor drops
  out; a pair of blocks whose reference levels differ by > 5 % is left out), an isolated
  outlier (a step of the disturbance) left out, two in a row taken. Once its estimate is good
  enough (8 blocks, then its standard error), the model copy gets, at every guard and every
  new estimate, the least-norm change of its b that makes its response at ω̂ the estimate (poles
  kept), until ω̂ moves by > 2 % from where it was measured (then the online model alone,
  until the tracker has measured it there); when the estimate
  turns by > 90° from the last block's, W's response at the tone is turned back by the same
  angle (``tone_track_jump: rotate``; ``keep``, ``zero``). Counted in ``tone_track_uses``
  (model copies corrected) and ``tone_track_jumps``.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.armax import Y_LIMIT_PARAM, arx_frequency_response
from anc_control.delayline import DelayLine
from anc_control.dither import DISTRIBUTIONS, Dither
from anc_control.estimators import RLS
from anc_control.fir import FxLMS
from anc_control.fitting import fit_arx, fit_fir
from anc_control.neutraliser import FeedbackNeutraliser
from anc_control.poles import guarded
from anc_control.schema import MAX_ORDER, Param, Schema
from anc_control.supervisor import SUPERVISOR_PARAMS, carrier_counts, make_carrier, make_supervisor
from anc_control.tone import WARMUP, ToneFit, notch
from anc_control.tone_track import ToneTracker, correct_arx_at, rotate_fir_at
from anc_core.core import Core

#: ``fit_fir`` and ``fit_arx`` (:mod:`anc_control.fitting`) stay importable from here
__all__ = ['FeedforwardFxLMS', 'FEEDFORWARD_SCHEMA', 'SECONDARY_MODELS', 'FEEDBACK_MODELS',
           'fit_fir', 'fit_arx']

SECONDARY_MODELS = ('online', 'given', 'online_fir')
#: the feedback neutralisation's model of the secondary speaker → reference path
FEEDBACK_MODELS = ('none', 'given', 'online')
#: what a jump (> 90°) of the tracked S(ω̂) does to W
TONE_TRACK_JUMPS = ('keep', 'rotate', 'zero')
#: the tracked S(ω̂) is the path's response at the ω̂ it was measured at: once the reference's
#: frequency has moved by more than this fraction of it (the duct's path changes by ~15 % in
#: gain over 2 % of its tone), the correction is dropped until the tracker measures it again
TONE_TRACK_FREQ_TOL = 0.02

#: regularisation of the normalised FxLMS step
_EPS = 1e-12
#: samples of the ``online_fir`` model's quality estimate (and the dither schedule's block)
SCHEDULE_BLOCK = 256

#: the parameters of :class:`FeedforwardFxLMS`
FEEDFORWARD_SCHEMA = Schema({
    'fir_length': Param(16, 1, 1_000_000, kind=int, unit='samples',
                        rebuilds=('fir',),
                        doc='length ℓ of the FIR W on the reference; a change re-sizes and resets W'),
    'mu': Param(0.01, 0.0, math.inf, lo_open=True, unit='1 (normalized) or 1/(y·x̂)',
                doc='FxLMS step μ of w ← w − μ·y·x̂; below 2 when normalized'),
    'normalized': Param(True, kind=bool, doc='normalised FxLMS: step μ/(ε + ‖x̂‖²)'),
    'adapt_after': Param(0, 0, math.inf, kind=int, unit='samples',
                         doc='hold W for this many samples (while the online model converges)'),
    'secondary_model': Param('online', kind=str, choices=SECONDARY_MODELS,
                             doc='online: identify Ŝ with the dither (scheme B, notch-prewhitened '
                                 'RLS; a tonal reference); online_fir: an FIR b_1..b_m of the '
                                 'dither, fitted jointly with the reference\'s path to y (no '
                                 'notch; broadband disturbances); given: Ŝ = model_theta (or '
                                 'load_model), not adapted'),
    'model_reference_taps': Param(128, 0, 4096, kind=int, unit='samples',
                                  rebuilds=('model',),
                                  doc='online_fir: taps of x̃(k)..x̃(k−L+1) in the joint regression '
                                      '(they take the disturbance, coherent with the reference, '
                                      'out of the model\'s error; 0: the dither alone)'),
    'model_n': Param(4, 1, MAX_ORDER, kind=int, unit='samples',
                     rebuilds=('model',),
                     doc='AR order n of the secondary-path model; a change re-sizes and resets it'),
    'model_m': Param(4, 1, MAX_ORDER, kind=int, unit='samples',
                     rebuilds=('model',),
                     doc='input order m of the secondary-path model; a change re-sizes and resets it'),
    'model_theta': Param([], kind=list, unit='1',
                         rebuilds=('model_theta',),
                         doc='secondary-path model [a_1..a_n, b_1..b_m]: the given one, or the '
                             'online estimate\'s start; empty: zeros'),
    'model_delta': Param(1e4, 0.0, math.inf, lo_open=True, unit='1',
                         rebuilds=('covariance',),
                         doc='RLS initial covariance P(−1) = δ·I of the online model'),
    'model_forgetting': Param(1.0, 0.5, 1.0, unit='1',
                              rebuilds=('model',),
                              doc='RLS forgetting factor of the online model; a change resets it'),
    'notch_radius': Param(0.99, 0.0, 0.999, unit='1',
                          rebuilds=('model', 'feedback'),
                          doc='pole radius ρ of the prewhitening notch at the reference frequency '
                              '(0 = the FIR notch); a change resets the model'),
    'guard_radius': Param(0.999, 0.0, 1.0, lo_open=True, hi_open=True, unit='1',
                          doc='largest pole modulus allowed in the model copy'),
    'dither_amplitude': Param(1.0, 0.0, math.inf, unit='actuation units',
                              rebuilds=('dither',),
                              doc='amplitude of the internal dither (step without dither)'),
    'dither_schedule': Param(False, kind=bool,
                             doc='online_fir: scale the internal dither by the model\'s own '
                                 'estimate of its error, sqrt(NMSE / 10^(dither_target_nmse_db/10)) '
                                 'within [dither_floor, 1], block by block (more dither while the '
                                 'model is poor, little once it is good)'),
    'dither_target_nmse_db': Param(-20.0, -80.0, 0.0, unit='dB',
                                   doc='dither_schedule: the model NMSE at which the dither has '
                                       'its full amplitude'),
    'dither_floor': Param(0.1, 0.0, 1.0, unit='1',
                          doc='dither_schedule: the smallest factor on the dither amplitude'),
    'dither_distribution': Param('uniform', kind=str, choices=DISTRIBUTIONS,
                                 rebuilds=('dither',),
                                 doc='distribution of the internal dither'),
    'seed': Param(0, 0, math.inf, kind=int, nullable=True, unit='1',
                  rebuilds=('dither',),
                  doc='seed of the internal dither; None: OS entropy'),
    'u_min': Param(-math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='lower limit of u (< u_max; -inf: none)'),
    'u_max': Param(math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='upper limit of u (inf: none)'),
    'y_limit': Y_LIMIT_PARAM,
    'freeze': Param(False, kind=bool,
                    doc='fixed baseline: hold the model θ (an external θ is ignored), the notch, '
                        'the feedback model and W while acting; off resumes adaptation from the '
                        'held state'),
    'feedback_model': Param('none', kind=str, choices=FEEDBACK_MODELS,
                            rebuilds=('feedback',),
                            doc='feedback neutralisation x̃ = x − F̂[u]: none; given (F̂ = '
                                'feedback_theta, not adapted); online (notch-prewhitened RLS on '
                                'u, for a tonal reference); a change resets F̂'),
    'feedback_taps': Param(64, 1, 4096, kind=int, unit='samples',
                           rebuilds=('feedback',),
                           doc='length L of the FIR F̂ = [f_1..f_L] of the secondary speaker → '
                               'reference path (u(k−1)..u(k−L)); a change resets F̂'),
    'feedback_theta': Param([], kind=list, unit='reference units per actuation unit',
                            rebuilds=('feedback',),
                            doc='F̂ = [f_1..f_L] (feedback_taps values): the given path, or the '
                                'online estimate\'s start; empty: zeros'),
    'feedback_delta': Param(1e4, 0.0, math.inf, lo_open=True, unit='1',
                            rebuilds=('feedback',),
                            doc='RLS initial covariance δ·I of the online feedback model'),
    'tone_track': Param(False, kind=bool, rebuilds=('tone_track',),
                        doc='track the secondary path at the reference\'s tone: block phasors of '
                            'y on u (RLS on consecutive blocks\' differences, a sign-alternating '
                            'tonal probe) and the model copy corrected to it there (needs a tonal '
                            'reference, model_m >= 2)'),
    'tone_track_probe': Param(0.005, 0.0, math.inf, unit='actuation units',
                              rebuilds=('tone_track',),
                              doc='amplitude of the tone tracker\'s probe: the unit sinusoid of the '
                                  'reference, its sign alternating block by block, added to u'),
    'tone_track_block': Param(128, 16, 1_000_000, kind=int, unit='samples',
                              rebuilds=('tone_track',),
                              doc='samples per block of the tone tracker; each is fitted over its '
                                  'last half (the path\'s transient first); >= 2 tone periods'),
    'tone_track_forgetting': Param(0.9, 0.5, 1.0, unit='1 per block',
                                   rebuilds=('tone_track',),
                                   doc='forgetting factor per block of the tone tracker\'s RLS'),
    'tone_track_jump': Param('rotate', kind=str, choices=TONE_TRACK_JUMPS,
                             doc='when the tracked S(ω̂) turns by > 90° between blocks: keep W, '
                                 'rotate W\'s response at the tone by the same angle back, or '
                                 'zero W'),
    **SUPERVISOR_PARAMS,
}, label='FxLMS')


def _validate(p: dict) -> dict:
    q = FEEDFORWARD_SCHEMA.check(p)
    if q['normalized'] and not q['mu'] < 2.0:
        raise ValueError(f"mu must be in (0, 2) with normalized, got {p['mu']!r}")
    if not q['u_min'] < q['u_max']:
        raise ValueError(f"u_min must be < u_max, got u_min={p['u_min']!r}, u_max={p['u_max']!r}")
    th = q['model_theta']
    if th and len(th) != q['model_n'] + q['model_m']:
        raise ValueError(f"model_theta must have model_n + model_m = {q['model_n'] + q['model_m']} "
                         f"values (or none), got {len(th)}")
    if th and not all(math.isfinite(float(v)) for v in th):
        raise ValueError('model_theta must be finite')
    fb = q['feedback_theta']
    if fb and len(fb) != q['feedback_taps']:
        raise ValueError(f"feedback_theta must have feedback_taps = {q['feedback_taps']} values "
                         f"(or none), got {len(fb)}")
    if fb and not all(math.isfinite(float(v)) for v in fb):
        raise ValueError('feedback_theta must be finite')
    if q['dither_schedule'] and q['secondary_model'] != 'online_fir':
        raise ValueError(f"dither_schedule needs secondary_model online_fir (its estimate of the "
                         f"model's error), got {q['secondary_model']!r}")
    if q['tone_track']:
        if q['model_m'] < 2:
            raise ValueError(f"tone_track needs model_m >= 2 (two b's set the model's gain and "
                             f"phase at the tone), got {q['model_m']}")
        if q['tone_track_jump'] == 'rotate' and q['fir_length'] < 2:
            raise ValueError(f"tone_track_jump rotate needs fir_length >= 2, got {q['fir_length']}")
    return q


class FeedforwardFxLMS(Core):
    """Feedforward FxLMS on a measured reference, with an online (dither) or given secondary-path
    model. See the module docstring; parameters and domains are :data:`FEEDFORWARD_SCHEMA`'s
    (ValueError naming the parameter; μ < 2 when normalized, u_min < u_max, len(model_theta) =
    n + m, len(feedback_theta) = feedback_taps are checked after them).

    Notes
    -----
    ``step(y, *, x, u_prev=None, dither=None, theta=None)`` at sample k: y(k), the reference x(k),
    u applied at k−1 (None, non-finite or beyond ``y_limit`` → the own last u; used only by the
    feedback neutralisation: the secondary-path model's input is the dither alone), δ(k) (None →
    the internal dither), an external model θ (split form; None → the own). Returns
    u(k) = c(k) + δ(k) (+ the tone tracker's probe) clipped to [u_min, u_max]; ``self.c`` is then
    u − δ (− the probe, ``self.probe``).

    *Bad samples*: y or x non-finite, or |y| or |x| > ``y_limit``: u = δ(k) (clipped), c = 0;
    W, θ, P, F̂ and the notch untouched; counted in ``bad_samples``. The histories go on (a bad y
    is held, a bad x enters the reference as 0), so the sample clock and the dither go on.

    *Freeze* (like the STR's and the PDC's): the model (RLS, guard, an external θ), the feedback
    model F̂ and the notch are held, W is held; the controller keeps acting. Off resumes from the
    held state.
    """

    #: the signals it steps on: y(k) and the reference x(k)
    inputs: tuple[str, ...] = ('y', 'x')

    SCHEMA = FEEDFORWARD_SCHEMA
    ALLOCATES = frozenset({'model', 'dither', 'feedback', 'fir', 'model_theta', 'tone_track'})

    @classmethod
    def _validate(cls, raw) -> dict:
        return _validate(raw)

    @classmethod
    def _raw_values(cls, values: dict, base) -> dict:
        for key in ('model_theta', 'feedback_theta'):     # kept as lists (None: empty)
            if key in values:
                values[key] = list(values[key] if values[key] is not None else [])
        return values

    def _build(self) -> None:
        self._zero_counters()
        self._build_model()
        self._build_fir()
        self._build_dither()
        self._fb = FeedbackNeutraliser(self._p)
        self._build_supervisor()

    def _build_supervisor(self) -> None:
        p = self._p
        self._sup = make_supervisor(p)
        self._carrier = make_carrier(p, self._sup, lambda: self._tone.w, self._model_at)

    # ------------------------------------------------------------------ construction
    def _build_model(self) -> None:
        p = self._p
        n, m = p['model_n'], p['model_m']
        self._n, self._m = n, m
        self.rls = RLS(n + m, delta=p['model_delta'], forgetting=p['model_forgetting'])
        self._theta_g = np.zeros(n + m)          # the guarded model the copy runs
        self._phi = np.zeros(n + m)
        self._d_in = DelayLine(max(m, 3))       # δ(k−1), δ(k−2), … (pushed after each step)
        self._y_in = DelayLine(3)               # y(k), y(k−1), y(k−2) (a bad y held)
        self._yf = DelayLine(max(n, 2))         # H[y]
        self._df = DelayLine(max(m, 2))         # H[δ]
        self._tone = ToneFit()                 # ω̂ of the reference
        self._since_guard = 0
        self._joint: RLS | None = None
        if p['secondary_model'] == 'online_fir':
            # the FIR of the dither and the reference's taps, regressed on y itself
            lr = p['model_reference_taps']
            self._joint = RLS(m + lr, delta=p['model_delta'], forgetting=p['model_forgetting'])
            self._phi_j = np.zeros(m + lr)
            self._xt_in = DelayLine(max(lr, 1))     # x̃(k), x̃(k−1), …
        self._dscale = 1.0                      # the schedule's factor on the internal dither
        self._nmse_est = math.nan               # the model's own estimate of its NMSE
        self._e2, self._ne = 0.0, 0             # the joint regression's a-priori errors, a block
        self._build_track()
        if p['model_theta']:
            self.rls.theta[:] = np.asarray(p['model_theta'], dtype=np.float64)
            self._guard(self.rls.theta)

    def _build_track(self) -> None:
        p = self._p
        self._track = (ToneTracker(p['tone_track_probe'], p['tone_track_block'],
                                   p['tone_track_forgetting']) if p['tone_track'] else None)
        self._s_use: complex | None = None     # the tracked S(ω̂) the model copy is corrected to
        self._s_ref: complex | None = None     # the one W was last measured against (jumps)
        self._w_use = math.nan                 # the ω̂ that S was measured at
        self._blocks_used = 0                  # the tracker's block count when S was last taken
        self.probe = 0.0

    def _build_fir(self) -> None:
        p = self._p
        self._fx = FxLMS(p['fir_length'], p['mu'], secondary_arx=(self._theta_g, self._n, self._m),
                         normalized=p['normalized'], eps=_EPS)

    def _build_dither(self) -> None:
        p = self._p
        self._dither = Dither(p['dither_amplitude'], p['dither_distribution'], p['seed'])

    def _zero_counters(self) -> None:
        self.c = self.u = self.dither = 0.0
        self._k = 0
        self._cnt = {'bad_samples': 0, 'bad_inputs': 0, 'saturated': 0, 'fir_resets': 0,
                     'guard_actions': 0, 'guard_checks': 0, 'guard_reverts': 0, 'bad_theta': 0}
        if self._p['tone_track']:
            self._cnt.update(tone_track_uses=0, tone_track_jumps=0, tone_track_dropped=0)
        self._model_hold_until = 0     # the secondary-path model holds up to this sample

    def reset(self) -> None:
        """Back to the initial state (θ = model_theta or 0, P = δI, W = 0, histories and
        counters zeroed, the internal dither restarted)."""
        self._build()

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return self._n

    @property
    def m(self) -> int:
        return self._m

    @property
    def theta(self) -> np.ndarray:
        """The secondary-path estimate [a_1..a_n, b_1..b_m] (a copy)."""
        return self.rls.theta.copy()

    @property
    def theta_model(self) -> np.ndarray:
        """The guarded coefficients the model copy runs (a copy)."""
        return self._theta_g.copy()

    @property
    def feedback_path(self) -> np.ndarray:
        """The feedback neutralisation's model F̂ = [f_1..f_L] (a copy; zeros with
        ``feedback_model: none``)."""
        return self._fb.f.copy()

    @property
    def weights(self) -> np.ndarray:
        """The FIR W on the reference (the live array of the :class:`FxLMS`)."""
        return self._fx.g

    def load_model(self, theta) -> None:
        """Set the model θ = [a_1..a_n, b_1..b_m] (P kept): the given secondary path, or the
        online estimate's new start; the copy takes it through the pole guard at once."""
        th = np.asarray(theta, dtype=np.float64)
        if th.shape != (self._n + self._m,) or not np.isfinite(th).all():
            raise ValueError(f'theta must be finite with shape (n+m,) = ({self._n + self._m},), '
                             f'got {th.shape}')
        self.rls.theta[:] = th
        self._guard(th)

    # ------------------------------------------------------------------ live retuning
    # (configure, prepare, apply_prepared: anc_core.core.Core) A change of model_n, model_m,
    # model_forgetting or notch_radius re-sizes and resets the model (W is rebuilt too: its copy
    # has the model's orders), fir_length resets W, model_delta resets P (θ kept), model_theta is
    # loaded, the dither settings rebuild the internal dither, freeze holds or releases (nothing
    # reset), the feedback_* settings (and notch_radius) rebuild the feedback model F̂ and its u
    # history; the rest takes effect at the next step.
    def _apply(self, old: dict, new: dict, parts: frozenset) -> None:
        if (old['secondary_model'] != new['secondary_model']
                and 'online_fir' in (old['secondary_model'], new['secondary_model'])):
            parts = parts | {'model'}       # to or from the joint regression: its own RLS
        if 'model' in parts:
            self._build_model()
            self._build_fir()
        else:
            if 'covariance' in parts:
                for rls in (self.rls, self._joint):
                    if rls is not None:
                        rls.delta = new['model_delta']
                        rls.P = np.asfortranarray(np.eye(rls.n) * new['model_delta'])
            if 'fir' in parts:
                self._build_fir()
            if new['model_theta'] and 'model_theta' in parts:
                self.load_model(new['model_theta'])
        self._fx.eta, self._fx.normalized = new['mu'], new['normalized']
        if 'dither' in parts:
            self._build_dither()
        if 'feedback' in parts:
            self._fb = FeedbackNeutraliser(new)
        if 'tone_track' in parts and 'model' not in parts:
            self._build_track()
            if new['tone_track']:
                self._cnt.setdefault('tone_track_uses', 0)
                self._cnt.setdefault('tone_track_jumps', 0)
                self._cnt.setdefault('tone_track_dropped', 0)
            self._guard(self.rls.theta)               # the copy without the old correction
        if 'supervisor' in parts:
            self._build_supervisor()
        if not new['dither_schedule']:
            self._dscale = 1.0                        # the dither at its amplitude again
        if self._sup is not None:
            self._fx.eta = new['mu'] * self._sup.scale

    # ------------------------------------------------------------------ the guard
    def _guard(self, th: np.ndarray) -> None:
        """Give the model copy ``th`` if its poles are inside ``guard_radius``; project them onto
        it when marginally unstable (order ≤ 16); keep the last accepted model otherwise
        (:func:`anc_control.poles.guarded`)."""
        self._cnt['guard_checks'] += 1
        n = self._n
        if not np.isfinite(th).all():
            self._cnt['guard_actions'] += 1
            self._cnt['guard_reverts'] += 1
            return
        a_new, rmax = guarded(th[:n], self._p['guard_radius'])
        if rmax is not None:                       # projected or kept: the guard acted
            self._cnt['guard_actions'] += 1
        if a_new is None:
            self._cnt['guard_reverts'] += 1
            return
        self._theta_g[:n] = a_new
        self._theta_g[n:] = th[n:]
        self._correct_at_tone()
        if hasattr(self, '_fx'):
            self._fx.set_secondary_path(arx=(self._theta_g, n, self._m))

    def _correct_at_tone(self) -> None:
        """The tone tracker's S(ω̂), once measured, into the model copy: the least-norm change
        of its b that gives it that response at ω̂ (its poles kept)."""
        s_use = getattr(self, '_s_use', None)
        if s_use is None:
            return
        w = self._tone.w
        if not abs(w - self._w_use) <= TONE_TRACK_FREQ_TOL * self._w_use:
            self._s_use = self._s_ref = None  # measured at another frequency: not S(ω̂) now;
            self._cnt['tone_track_dropped'] += 1  # the model alone until it is measured again
            return
        if correct_arx_at(self._theta_g, self._n, self._m, w, s_use):
            self._cnt['tone_track_uses'] += 1

    def _tracked(self) -> None:
        """A tracker block ended: its S(ω̂) (when ready) becomes the model copy's response at
        the tone; a turn of > 90° from the S that W last converged against is a jump: W kept,
        its response at the tone turned back by the same angle (rotate) or zeroed
        (``tone_track_jump``)."""
        tr = self._track
        if tr is None or not tr.ready or tr.blocks == self._blocks_used:
            return                           # until its estimate is good enough, and new
        self._blocks_used = tr.blocks
        S, w = tr.S, self._tone.w
        if not (math.isfinite(abs(S)) and abs(S) > 0.0 and math.isfinite(w)):
            return
        ref = self._s_ref
        if ref is not None and (S * ref.conjugate()).real < 0.0:
            self._cnt['tone_track_jumps'] += 1
            how = self._p['tone_track_jump']
            if how == 'rotate':
                r = ref / S
                rotate_fir_at(self._fx.g, w, r / abs(r))
            elif how == 'zero':
                self._fx.g[:] = 0.0
        self._s_ref = S
        self._s_use, self._w_use = S, w
        self._correct_at_tone()
        self._fx.set_secondary_path(arx=(self._theta_g, self._n, self._m))

    # ------------------------------------------------------------------ the sample step
    def _inputs(self, y, x, dither) -> tuple[float, float, float, bool]:
        """δ(k) (checked), y, x as floats and whether the sample is good."""
        lim = self._p['y_limit']
        delta = self._dither.sample() * self._dscale if dither is None else float(dither)
        if not (math.isfinite(delta) and -lim <= delta <= lim):
            delta = 0.0                      # a non-finite or implausible dither: none
            self._cnt['bad_inputs'] += 1
        y, x = float(y), float(x)
        good = math.isfinite(y) and -lim <= y <= lim and math.isfinite(x) and -lim <= x <= lim
        return delta, y, x, good

    def step(self, y: float, *, x: float | None = None, u_prev: float | None = None,
             dither: float | None = None, theta=None) -> float:
        """One sample (see the class notes); returns u(k). ``x`` is the reference x(k): None is
        a caller's error (ValueError), not a bad sample."""
        if x is None:
            raise ValueError('the feedforward FxLMS steps on the reference: step(y, x=x(k), …)')
        th_ext = None
        if theta is not None:
            th_ext = np.asarray(theta, dtype=np.float64)
            if th_ext.shape != (self._n + self._m,):
                raise ValueError(f'theta must have shape (n+m,) = ({self._n + self._m},), '
                                 f'got {th_ext.shape}')
        u_last = self.u                      # u(k−1): the applied one when given and plausible
        applied = None
        if u_prev is not None:
            up = float(u_prev)
            if math.isfinite(up) and abs(up) <= self._p['y_limit']:
                u_last = applied = up
            else:
                self._cnt['bad_inputs'] += 1
        sup = self._sup
        if sup is not None:                  # the actuator on its limit (supervisor notes)
            sup.observe_u(self.u, applied)
            if sup.hold_model:               # the clipped dither stays in the regression n + m
                self._model_hold_until = self._k + 1 + self._n + self._m
        delta, y, x, good = self._inputs(y, x, dither)
        self._k += 1
        if not good:
            self._cnt['bad_samples'] += 1
        xt = self._fb.neutralise(u_last, x if good else 0.0)
        self._identify(y, x, good, th_ext, self._k <= self._model_hold_until, xt)
        self._fb.identify(x, good, self._tone.h, self._p['notch_radius'],
                          not self._p['freeze'] and self._k > WARMUP)
        probe = 0.0
        if self._track is not None and not self._p['freeze']:
            # u(k−1) without its dither: the dither's leakage into a block's phasor has no
            # S(ω̂)-response in y's, and in the regressor it would dilute the estimate
            probe, ended = self._track.observe(y, xt, u_last - self.dither, self._tone.w, good)
            if ended:
                self._tracked()
        u = self._control(y, xt if good else 0.0, good, delta, probe)
        self._d_in.push(delta)               # the probe is not in the model's regression (with
        return u                             # it the duct's online model diverged, measured)

    def _identify(self, y: float, x: float, good: bool, th_ext, hold: bool = False,
                  xt: float = 0.0) -> None:
        """The model half of a sample: the notch frequency from x, the prewhitened regression
        φ(k−1) → H[y](k), the RLS (online, own model; not while ``hold``: the actuator clipped
        a u still in the regression) and the pole guard; ``online_fir``: the joint regression
        [δ(k−1..k−m), x̃(k..k−L+1)] → y(k) instead (:meth:`_identify_fir`)."""
        p = self._p
        frozen = p['freeze']
        self._y_in.push(y if good else self._y_in.last())
        if good and not frozen:
            self._tone.update(x)
        h = self._tone.h
        rho = p['notch_radius']
        self._df.push(notch(self._d_in.view(3), self._df.view(2), h, rho))   # H[δ](k−1)
        n = self._n
        phi = self._phi
        phi[:n] = self._yf.view(n)
        phi[n:] = self._df.view(self._m)
        target = notch(self._y_in.view(), self._yf.view(2), h, rho)          # H[y](k)
        own = th_ext is None and p['secondary_model'] == 'online'
        if self._joint is not None:
            self._identify_fir(y, xt, good and th_ext is None and not frozen and not hold)
        if good and own and not frozen and self._k > WARMUP and not hold:
            try:
                self.rls.update(phi, target)
            except ValueError:
                self.rls.skipped += 1
        self._yf.push(target)
        self._since_guard += 1
        if self._since_guard >= max(10, 2 * n) and not frozen:
            self._since_guard = 0
            if th_ext is None:
                self._guard(self.rls.theta)
            elif np.isfinite(th_ext).all():
                self._guard(th_ext)
            else:
                self._cnt['bad_theta'] += 1

    def _identify_fir(self, y: float, xt: float, update: bool) -> None:
        """``online_fir``: x̃(k) into its history; with ``update``, the joint RLS on
        [δ(k−1)..δ(k−m), x̃(k)..x̃(k−L+1)] → y(k), and the model θ = [0…0, b] of its first m
        coefficients (a FIR: no poles). The dither is independent of the disturbance and of
        W[x̃], so b is unbiased; the reference's taps fit the part of y coherent with x̃ (the
        disturbance and the control's response), which leaves the model's error with the
        incoherent rest only."""
        joint = self._joint
        assert joint is not None
        self._xt_in.push(xt)
        if not update:
            return
        m, lr = self._m, self._p['model_reference_taps']
        phi = self._phi_j
        phi[:m] = self._d_in.view(m)
        if lr:
            phi[m:] = self._xt_in.view(lr)
        try:
            err = joint.update(phi, y)
        except ValueError:
            self.rls.skipped += 1
            return
        th = self.rls.theta
        th[:self._n] = 0.0
        th[self._n:] = joint.theta[:m]
        self._e2 += err * err
        self._ne += 1
        if self._ne >= SCHEDULE_BLOCK:
            self._schedule()

    def _schedule(self) -> None:
        """A block of the joint regression ended: the model's own NMSE estimate — the a-priori
        error's mean square times the trace of b's block of P (b's variances), over ‖b‖² — and,
        with ``dither_schedule``, the dither's factor for the next block."""
        joint = self._joint
        assert joint is not None
        p = self._p
        b = self.rls.theta[self._n:]
        bb = float(np.dot(b, b))
        var = self._e2 / self._ne * joint.trace_of(self._m)
        self._e2, self._ne = 0.0, 0
        self._nmse_est = var / bb if bb > 0.0 and math.isfinite(var) else math.inf
        if p['dither_schedule']:
            target = 10.0 ** (p['dither_target_nmse_db'] / 10.0)
            f = math.sqrt(self._nmse_est / target) if math.isfinite(self._nmse_est) else 1.0
            self._dscale = min(1.0, max(p['dither_floor'], f))

    def _control(self, y: float, x: float, good: bool, delta: float, probe: float = 0.0) -> float:
        """The controller half: x̂(k) = Ŝ[x](k), W adapted on e = −y(k), u = W[x](k) + δ(k)."""
        p = self._p
        fx = self._fx
        sup = self._sup                      # the supervisor's gain on c and its restart
        gain = 1.0 if sup is None else sup.step(y if good else None)   # it looks at y only
        adapt = good and self._k > p['adapt_after'] and not p['freeze'] and (
            sup is None or sup.adapt)
        err = y
        if self._joint is not None and good:  # the model's dither response out of W's error
            err = y - float(np.dot(self._theta_g[self._n:], self._d_in.view(self._m)))
        if good and fx.has_arx_path:
            c = fx.step_arx(x, -err, adapt)  # push x̂, the step, W[x](k) in one kernel call
        else:
            fx.push_reference(x)
            if adapt:
                fx.adapt(-err)
            c = fx.output() if good else 0.0
        if not math.isfinite(c):             # diverged weights: restart W from 0
            c = 0.0
            fx.g[:] = 0.0
            self._cnt['fir_resets'] += 1
        if sup is not None:
            c *= gain
            car = self._carrier              # restart: carry, the last good W is kept
            if car is not None:
                car.keep(sup, fx.g)
            if sup.take_restart():           # W from 0, the online models alert (P = δ·I)
                fx.g[:] = 0.0
                fx.eta = p['mu'] * sup.scale     # backed off (supervisor_backoff)
                for rls in (self.rls, self._fb.rls, self._joint):
                    if rls is not None:
                        rls.P = np.asfortranarray(np.eye(rls.n) * rls.delta)
                if car is not None:
                    car.restarted()
            elif car is not None and (w := car.carry(sup, fx.g.size)) is not None:
                fx.g[:] = w                  # the level measured: the kept W, carried over
        u = c + delta + probe if probe else c + delta
        if u > p['u_max']:
            u = p['u_max']
            self._cnt['saturated'] += 1
        elif u < p['u_min']:
            u = p['u_min']
            self._cnt['saturated'] += 1
        self.c, self.u, self.dither = u - delta, u, delta
        if probe:
            self.c, self.probe = u - delta - probe, probe
        return u

    def _model_at(self, omega: float) -> complex:
        """The guarded model's response at ``omega`` rad/sample."""
        return arx_frequency_response(self._theta_g, self._n, self._m, omega)

    # ------------------------------------------------------------------ diagnostics
    def model_at_tone(self) -> tuple[float, float, float]:
        """``(ω̂ rad/sample, |Ŝ(e^{jω̂})|, ∠Ŝ in degrees)`` of the guarded model at the
        reference's fitted frequency; NaNs before a reference was seen."""
        w = self._tone.w
        if not math.isfinite(w):
            return math.nan, math.nan, math.nan
        resp = arx_frequency_response(self._theta_g, self._n, self._m, w)
        return w, float(abs(resp)), float(np.degrees(np.angle(resp)))

    def diagnostics(self) -> dict:
        """Counters: ``samples``, ``bad_samples`` (y or x non-finite or beyond y_limit),
        ``bad_inputs`` (a non-finite or implausible dither replaced by 0, a non-finite u_prev),
        ``saturated``, ``fir_resets`` (non-finite W reset to 0), ``guard_actions``,
        ``guard_checks``, ``guard_reverts``, ``bad_theta`` (non-finite external models),
        ``rls_skipped``, ``rls_resets``, ``feedback_resets`` (a non-finite F̂[u]: F̂ restarted
        from 0), ``feedback_rls_skipped``; and the model at the reference frequency: ``tone_rad``,
        ``model_gain_at_tone``, ``model_phase_deg_at_tone`` (compare with the plant's
        ``gain_at_tone`` and ``phase_deg_at_tone``). With ``tone_track``: ``tone_track_uses``
        (model copies corrected to the tracked S(ω̂)), ``tone_track_jumps`` (turns > 90°),
        ``tone_track_blocks`` (block differences used), ``tone_track_skipped`` (blocks left out:
        a bad sample, no tone in the reference), ``tone_track_level_steps`` (pairs of blocks
        left out: the reference's level moved), ``tone_track_discarded`` (outliers left out:
        steps of the disturbance), ``tone_track_dropped`` (corrections dropped: ω̂ moved by more
        than ``TONE_TRACK_FREQ_TOL`` from where S was measured), ``tone_track_ready`` and the
        estimate ``tone_track_gain``, ``tone_track_phase_deg``."""
        w, gain, phase = self.model_at_tone()
        out: dict[str, float] = {'samples': self._k, **self._cnt,
                                 'rls_skipped': self.rls.skipped, 'rls_resets': self.rls.resets,
                                 'feedback_resets': self._fb.resets,
                                 'feedback_rls_skipped': self._fb.rls.skipped}
        out.update(tone_rad=w, model_gain_at_tone=gain, model_phase_deg_at_tone=phase)
        if self._joint is not None:
            est = self._nmse_est
            out.update(model_nmse_est_db=10.0 * math.log10(est) if 0.0 < est < math.inf
                       else math.nan, dither_scale=self._dscale)
        tr = self._track
        if tr is not None:
            s = tr.S if tr.blocks else complex(math.nan, math.nan)
            out.update(tone_track_blocks=tr.blocks, tone_track_skipped=tr.skipped,
                       tone_track_discarded=tr.discarded, tone_track_level_steps=tr.level_steps,
                       tone_track_ready=int(tr.ready), tone_track_gain=abs(s),
                       tone_track_phase_deg=math.degrees(math.atan2(s.imag, s.real)))
        if self._sup is not None:
            out.update(self._sup.diagnostics())
            out.update(carrier_counts(self._carrier))
        return out
