"""Widrow–Walach plant disturbance canceler (PDC), paper §3, Figures 2–5.

The canceler is assembled from the tested blocks of :mod:`anc_control`:

* **plant model** — ARMAX ``ŷ(k) = Σ_{i=1..n} a_i ŷ(k−i) + Σ_{j=1..m} b_j w(k−j)`` with the STR's
  n, m, estimated by :class:`~anc_control.estimators.RLS` (eqs 4–5), or given from outside
  (``step(theta=…)``, e.g. the identifier node's model). Which input ``w`` it regresses on is the
  *dithering scheme*: A — the total plant input u; B — the dither δ only; C — the dither δ, with
  the response of an extra model copy driven by the controller output c removed from the
  modelling error. Which signal feeds the AR part is the ``regressor`` option (see *Notes*).
* **model copies** — :class:`~anc_control.armax.ArxModel` output-error copies that run the
  *guarded* coefficients (:mod:`anc_control.poles`, ``guard_radius``): the copy driven by u gives
  the disturbance estimate ``d̂(k) = y(k) − P̂[u](k)``; scheme C adds the copy driven by c; offline
  tuning the copy driven by the second dither.
* **controller** — FIR filter of length ℓ, input x = d̂, output c(k); u(k) = c(k) + δ(k).
  Online (Figures 3–5): :class:`~anc_control.fir.FxLMS` (13)–(16) with the guarded model as its
  secondary path, ``g_j ← g_j − η·y(k)·x̄(k−j)``, ``x̄ = P̂[x]``. Offline (Figure 2): a second dither
  δ₂ (internal, seeded) through a model copy gives s = P̂[δ₂]; an FIR Q learns the delayed inverse
  model ``Q[s](k) ≈ δ₂(k − Δ)`` by :class:`~anc_control.fir.LMS` and is copied into the loop as
  ``c = −κ·Q[d̂]``.
* histories — :class:`~anc_control.delayline.DelayLine`.

Sign and time conventions: at step k the controller knows y(k), u(k−1) (``u_prev``) and δ(k);
every model copy's output at k uses its input up to k−1 (the plant's one-sample delay), so
``x̄(k) = P̂[x](k)`` is exactly ∂y(k)/∂g_0 under the model.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import replace
from typing import cast

import numpy as np

from anc_control.armax import (
    RESET_THRESHOLD_PARAM,
    RESET_VALUE_PARAM,
    Y_LIMIT_PARAM,
    ArxModel,
    arx_frequency_response,
    arx_frequency_responses_at,
)
from anc_control.delayline import DelayLine
from anc_control.dither import DISTRIBUTIONS
from anc_control.estimators import RLS, Projection
from anc_control.fir import LMS, FxLMS
from anc_control.poles import guarded, refused, stabilise
from anc_control.schema import MAX_ORDER, Param, Schema
from anc_control.supervisor import SUPERVISOR_PARAMS, carrier_counts, make_carrier, make_supervisor
from anc_core import kernels as _K
from anc_core.core import Core

__all__ = ['PlantDisturbanceCanceler', 'PDC_SCHEMA', 'TUNINGS', 'SCHEMES', 'REGRESSORS']

TUNINGS = ('offline', 'online')
SCHEMES = ('A', 'B', 'C')
REGRESSORS = ('prewhitened', 'equation_error', 'output_error')
NOISE_MODELS = ('notch', 'ar')
NOISE_INPUTS = ('signal', 'residual')
ESTIMATORS = ('rls', 'projection')

#: a model copy whose output exceeds this many times the largest plausible |y| measured so far
#: (or y_limit) holds an overflow: the model copies and the controller restart (``model_resets``)
COPY_FACTOR = 1e3
#: a controller output beyond this many times the actuator's reach (max |u_min|, |u_max|; y_limit
#: without limits) holds diverged weights: the controller restarts (``fir_resets``)
C_FACTOR = 1e3

#: smallest RLS forgetting factor accepted (an effective memory of 2 samples; below it the
#: plant model of an ARMAX of the paper's orders cannot be identified at all)
FORGETTING_MIN = 0.5

#: largest pole radius ρ of the pole-zero notch (ρ → 1: an ever narrower notch, ever longer
#: transients)
NOTCH_RADIUS_MAX = 0.999

#: regularisation of the normalised steps (FxLMS and the offline inverse LMS)
_EPS = 1e-12


def _notch_radius(p: dict) -> float:
    """The pole radius of the prewhitening notch in effect: ``notch_radius`` for online tuning,
    0 (the FIR notch) for offline tuning."""
    return p['notch_radius'] if p['tuning'] == 'online' else 0.0


#: the parameters of :class:`PlantDisturbanceCanceler`
PDC_SCHEMA = Schema({
    'n': Param(11, 1, MAX_ORDER, kind=int, unit='samples',
               rebuilds=('model',),
               doc='AR order of the plant model; a change re-sizes and resets the model'),
    'm': Param(11, 1, MAX_ORDER, kind=int, unit='samples',
               rebuilds=('model',),
               doc='input order of the plant model; a change re-sizes and resets the model'),
    'fir_length': Param(150, 1, 1_000_000, kind=int, unit='samples',
                        rebuilds=('fir',),
                        doc='controller FIR length ℓ; a change re-sizes and resets the controller'),
    'tuning': Param('online', kind=str, choices=TUNINGS,
                    doc='online: filtered-x LMS (Figures 3–5); offline: direct-LMS delayed '
                        'inverse model (Figure 2)'),
    'scheme': Param('B', kind=str, choices=SCHEMES,
                    doc='dithering scheme of the plant modelling: A total input u, B dither only, '
                        'C dither with the controller-output copy removed'),
    'eta': Param(1.5e-7, 0.0, math.inf, lo_open=True, unit='1/(y·x̄)',
                 doc='FxLMS learning rate η of eq (15); below 2 when normalized'),
    'dither_amplitude': Param(1.0, 0.0, math.inf, unit='actuation units',
                              rebuilds=('dither',),
                              doc='amplitude of the internal dither (step without dither)'),
    'seed': Param(0, 0, math.inf, kind=int, nullable=True, unit='1',
                  rebuilds=('dither',),
                  doc='seed of the internal dithers (+ 1: the offline second dither); None: OS '
                      'entropy'),
    'u_min': Param(-math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='lower limit of u (< u_max; -inf: none)'),
    'u_max': Param(math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='upper limit of u (inf: none)'),
    'delta': Param(1e4, 0.0, math.inf, lo_open=True, unit='1',
                   rebuilds=('covariance',),
                   doc='RLS initial covariance P(−1) = δ·I of the plant model'),
    'forgetting': Param(1.0, FORGETTING_MIN, 1.0, unit='1',
                        rebuilds=('model',),
                        doc='RLS forgetting factor of the plant model (below 0.5 it diverges); a '
                            'change resets the model'),
    'reset_threshold': RESET_THRESHOLD_PARAM,
    'reset_value': replace(RESET_VALUE_PARAM, default=1e4),
    'y_limit': Y_LIMIT_PARAM,
    'regressor': Param('prewhitened', kind=str, choices=REGRESSORS,
                       doc='what feeds the AR part of the model regression'),
    'noise_model': Param('notch', kind=str, choices=NOISE_MODELS,
                         rebuilds=('model',),
                         doc='prewhitening filter H: notch (one tone) or ar (AR(noise_order))'),
    'noise_order': Param(2, 1, 1000, kind=int, unit='1',
                         rebuilds=('model',),
                         doc='order of the ar noise model (the notch is order 2)'),
    'noise_forgetting': Param(0.999, 0.0, 1.0, lo_open=True, unit='1',
                              rebuilds=('model',),
                              doc='forgetting factor of the noise-model fit'),
    'noise_input': Param('signal', kind=str, choices=NOISE_INPUTS,
                         doc='what the noise model is fitted to: the modelling signal or residual'),
    'normalized': Param(False, kind=bool, doc='extension (off = the paper): normalised FxLMS'),
    'adapt_after': Param(0, 0, math.inf, kind=int, unit='samples',
                         doc='extension: hold the FxLMS weights (offline: keep the copy of Q out '
                             'of the loop) for this many samples (0 = the paper)'),
    'adapt_gate_deg': Param(0.0, 0.0, 180.0, unit='deg',
                            doc='extension: hold the FxLMS weights while the model\'s phase at the '
                                'tone moved by more than this over the gate span (0 = off, the '
                                'paper)'),
    'adapt_gate_span': Param(2000, 1, math.inf, kind=int, unit='samples',
                             doc='longest span of the adaptation gate\'s phase comparison (it '
                                 'compares with the model of min(k/2, span) samples ago)'),
    'estimator': Param('rls', kind=str, choices=ESTIMATORS,
                       rebuilds=('model',),
                       doc='plant-model estimator: RLS, eqs (4)-(5), or projection, eq (18); a '
                           'change resets the model'),
    'projection_eta': Param(0.5, 0.0, 2.0, lo_open=True, hi_open=True, unit='1',
                            rebuilds=('model',),
                            doc='projection estimator: step η of eq (18); a change resets the model'),
    'projection_c': Param(1.0, 0.0, math.inf, lo_open=True, unit='1',
                          rebuilds=('model',),
                          doc='projection estimator: denominator constant of eq (18) (the paper: 1)'),
    'mu_inverse': Param(0.03, 0.0, math.inf, lo_open=True, unit='1',
                        doc='offline tuning: LMS step of the inverse model; below 2 when '
                            'inverse_normalized'),
    'inverse_normalized': Param(True, kind=bool,
                                doc='offline tuning: normalise the inverse-model LMS step'),
    'modelling_delay': Param(5, 1, 1_000_000, kind=int, unit='samples',
                             doc='offline tuning: modelling delay Δ of the inverse, at most fir_length'),
    'dither2_amplitude': Param(1.0, 0.0, math.inf, lo_open=True, unit='actuation units',
                               doc='offline tuning: amplitude of the second (uniform) dither'),
    'loop_gain': Param(1.0, 0.0, 1.0, lo_open=True, unit='1',
                       doc='offline tuning, extension: gain κ of the copy of Q in the loop '
                           '(1 = the paper)'),
    'guard_radius': Param(0.999, 0.0, 1.0, lo_open=True, hi_open=True, unit='1',
                          doc='largest pole modulus allowed in the model copies'),
    'guard_every': Param(None, 1, math.inf, kind=int, unit='samples',
                         doc='check the model poles every this many samples; unset: max(10, 2n)'),
    'dither_distribution': Param('uniform', kind=str, choices=DISTRIBUTIONS,
                                 rebuilds=('dither',),
                                 doc='distribution of the internal dither'),
    'notch_radius': Param(0.0, 0.0, NOTCH_RADIUS_MAX, unit='1',
                          rebuilds=('model',),
                          doc='pole radius ρ of the pole-zero prewhitening notch (0 = the FIR notch '
                              'alone; online tuning, noise_model notch only); a change resets the '
                              'model'),
    'freeze': Param(False, kind=bool,
                    doc='fixed baseline: hold the plant model θ and its copies, the noise model '
                        'and the controller weights (FxLMS online, Q offline) while acting; the '
                        'paper\'s motivating comparison; off resumes adaptation from the held '
                        'state'),
    **SUPERVISOR_PARAMS,
}, label='PDC')


def _validate(p: dict) -> dict:
    """Check a full parameter set: each parameter, then the rules between them; returns the
    normalised copy. ValueError names the parameter."""
    q = PDC_SCHEMA.check(p)
    if q['normalized'] and not q['eta'] < 2.0:
        raise ValueError(f"eta must be in (0, 2) with normalized, got {p['eta']!r}")
    if q['inverse_normalized'] and not q['mu_inverse'] < 2.0:
        raise ValueError(f"mu_inverse must be in (0, 2) with inverse_normalized, "
                         f"got {p['mu_inverse']!r}")
    if q['modelling_delay'] > q['fir_length']:
        raise ValueError(f"modelling_delay must be in [1, fir_length={q['fir_length']}], "
                         f"got {p['modelling_delay']!r}")
    if q['notch_radius'] > 0.0 and q['noise_model'] != 'notch':
        raise ValueError(f"notch_radius > 0 needs noise_model 'notch', got "
                         f"{q['noise_model']!r}")
    if not q['u_min'] < q['u_max']:
        raise ValueError(f"u_min must be < u_max, got u_min={p['u_min']!r}, u_max={p['u_max']!r}")
    if q['noise_model'] == 'notch':
        q['noise_order'] = 2
    if q['guard_every'] is None:
        q['guard_every'] = max(10, 2 * q['n'])
    return q


class PlantDisturbanceCanceler(Core):
    """Adaptive plant disturbance canceler (Widrow–Walach), offline or online tuned, scheme A/B/C.

    The parameters (below, from :data:`PDC_SCHEMA`):

    * ``n``, ``m``: the paper uses the STR's orders. ``fir_length`` ℓ is also the length of the
      offline inverse model Q.
    * ``tuning``: 'online' — filtered-x LMS (Figures 3–5); 'offline' — a direct-LMS delayed
      inverse model trained on a second dither and copied into the loop (Figure 2).
    * ``scheme``: the plant model's input is u (A), δ (B), or δ with the c-copy removed (C).
    * ``eta`` (units 1/(y·x̄) per sample) scales with the plant and the model's gain: 7e-9
      isolator, 1e-7 magnetostrictive, 2e-6 duct (``config/*.yaml``; the isolator's grid is in
      ``docs/sweep``).
    * ``seed`` + 1 seeds the offline second dither. ``u_min``, ``u_max`` clip u(k); the
      controller's share is then c = u − δ.
    * ``y_limit``: a bad y is handled exactly like a non-finite one (see *Notes*); an applied
      |u_prev| above it is replaced by the own last output, and a non-finite or implausible
      ``dither`` by 0.0, both counted in ``bad_inputs``.
    * ``regressor`` (see *Notes*): 'prewhitened' (default) — equation error on the modelling
      signal and the model input both filtered by the disturbance's noise model H;
      'equation_error' — the paper-literal φ = [measured signal; input]; 'output_error' — the
      model's own output in the AR part (pseudo-linear regression).
    * ``noise_model``: 'notch' — H = 1 − h₁q⁻¹ + q⁻² with h₁ = 2cos ω̂ fitted by forgetting
      least squares (one tone); 'ar' — AR(``noise_order``) fitted by RLS. With ``notch_radius``
      ρ > 0 the notch is the pole-zero H = (1 − h₁q⁻¹ + q⁻²) / (1 − ρh₁q⁻¹ + ρ²q⁻²), zeros on
      the unit circle at ω̂, poles just inside: it removes the tone but leaves the rest of the
      band, so the model is fitted right up to the tone. Online tuning only: offline tuning
      always uses the FIR notch (its inverse copy gave about 0 dB on the isolator with the
      pole-zero notch, and diverged at larger ``loop_gain``); a switch of ``tuning`` that
      changes the notch in effect resets the plant model.
    * ``noise_input``: the noise model is fitted to the modelling signal itself (dominated by
      the disturbance; default) or to the modelling residual (signal − model copy).
    * ``adapt_after``: offline tuning, c = 0 for as long (the inverse Q learning meanwhile).
      ``mu_inverse``: the step is μ/‖s‖² (scale-free) with ``inverse_normalized``.
      ``loop_gain`` κ: c = −κ·Q[d̂].
    * ``guard_every``: between checks the copies keep the last accepted (stable) coefficients.
    * ``freeze``: the canceler keeps acting but adapts nothing — the plant-model RLS is not
      updated, the notch not fitted, the model copies keep their coefficients (the pole guard
      adopts no new model; an external ``theta`` is ignored) and the controller weights are
      held (FxLMS online, the inverse Q offline); histories, model copies, dithers, bad-sample
      handling and the weight reset on a non-finite output go on; off resumes adaptation from
      the held state (nothing is reset).

    The domains are those of :data:`PDC_SCHEMA` (ValueError naming the parameter); the rules
    between parameters (η < 2 when normalized, μ < 2 when inverse_normalized, Δ ≤ ℓ,
    notch_radius > 0 only with the notch, u_min < u_max) are checked after them.

    Notes
    -----
    *Which signal feeds the AR part.* With the paper-literal equation-error regressor the AR part
    sees the measured output, so it *absorbs* the sinusoidal disturbance: the estimate grows a
    pole pair on (or outside) the unit circle at the disturbance frequency — high effective SNR,
    but the model's frequency response at exactly that frequency is meaningless and the copies
    have marginal poles (the guard projects or refuses them). On the isolator the disturbance sits on the
    first resonance, so this breaks schemes B and C (−18 … −29 dB for every η tried). The
    output-error regressor sees the disturbance as noise (≈ −32 dB SNR with U(±1)) and does not
    converge in 10000 samples. Prewhitening both sides by the disturbance's own notch removes
    the tone from the regression, so the AR part models the plant only. The FIR notch alone is
    wide: near the isolator's tone (0.045 rad/sample) it acts as a double differencer over both
    modes, and the model ends at 0.11 × the plant's gain at the tone with a 48° phase error, for
    every scheme (the study's ``model_gain_ratio_at_tone``). The pole-zero notch
    (``notch_radius`` ρ > 0) keeps the band next to the tone: with ρ = 0.9 the isolator's scheme B
    model ends within about 10 % and 5° (measured, 10,000 samples), and since the model's gain
    scales the filtered-x, η must be retuned with it (``config/isolator.yaml``; the η × dither
    grid with this notch is in ``docs/sweep``).

    *Non-finite or implausible y* (|y| > ``y_limit``). The sample is counted (``bad_samples``),
    θ, P and all weights are left untouched, the disturbance estimate of that sample is taken as
    0, and the output is the safe value c = 0, u = δ(k) (the dither alone, clipped), so the
    identification excitation and the sample clock go on.

    *Estimator overflow.* Should an RLS update overflow θ or P (see
    :class:`anc_control.estimators.RLS`), θ is restored, P reset to δ·I and the event counted in
    ``rls_resets``; :meth:`step` never raises for any y, u_prev, dither.
    """

    SCHEMA = PDC_SCHEMA
    #: a change of these rebuilds (allocates): the plant model (RLS, copies, noise model), the
    #: controller filters, the internal dithers
    ALLOCATES = frozenset({'model', 'fir', 'dither'})

    @classmethod
    def _validate(cls, raw) -> dict:
        return _validate(raw)

    def parts_changed(self, old, new) -> frozenset:
        """The schema's tags, and ``model`` when a switch of ``tuning`` changes the notch in
        effect (:func:`_notch_radius`)."""
        parts = super().parts_changed(old, new)
        return parts | {'model'} if _notch_radius(new) != _notch_radius(old) else parts

    def _build(self) -> None:
        self._build_model()
        self._build_fir()
        self._build_dither()
        self._zero_counters()
        self._build_supervisor()
        self._cache_settings()

    def _build_supervisor(self) -> None:
        p = self._p
        self._sup = make_supervisor(p)
        self._carrier = make_carrier(p, self._sup, self._tone_w, self._model_at)

    # ------------------------------------------------------------------ construction / reset
    def _cache_settings(self) -> None:
        """The per-sample settings as attributes (the sample step reads these, not ``_p``):
        refreshed whenever ``_p`` changes (``__init__``, :meth:`configure`)."""
        p = self._p
        self._scheme = p['scheme']
        self._pw = p['regressor'] == 'prewhitened'
        self._rho = _notch_radius(p) if self._pw else 0.0
        self._rho2 = self._rho * self._rho
        self._scheme_code = 'ABC'.index(p['scheme'])
        # the δ-driven copy is needed only by these options (scheme A: the u-copy serves)
        self._need_yw = p['regressor'] == 'output_error' or p['noise_input'] == 'residual'
        self._reg_ee = p['regressor'] == 'equation_error'
        self._residual = p['noise_input'] != 'signal'
        self._notch = p['noise_model'] == 'notch'
        self._noise_lam = p['noise_forgetting']
        self._frozen = p['freeze']
        self._guard_every = p['guard_every']
        self._lim = p['y_limit']
        self._online = p['tuning'] == 'online'
        self._adapt_after = p['adapt_after']
        self._gate_deg = p['adapt_gate_deg']
        self._gate_span = p['adapt_gate_span']
        if not self._gate_deg > 0.0:
            self._gate_open = True
        self._copy_limit = min(self._lim, COPY_FACTOR * self._y_peak) if self._y_peak > 0 else self._lim
        self._loop_gain = p['loop_gain']
        sup = getattr(self, '_sup', None)
        if sup is not None:                    # a supervisor's backoffs so far
            self._loop_gain *= sup.scale
        self._u_min, self._u_max = p['u_min'], p['u_max']
        reach = max(abs(p['u_min']), abs(p['u_max']))
        self._c_limit = C_FACTOR * reach if math.isfinite(reach) else self._lim
        # the common path of a good sample in one kernel call each half (anc_core.kernels
        # pdc_identify, fxlms_arx_step): the prewhitened regression with the tone notch, the
        # RLS without a change detector, nothing frozen; every other option runs in Python
        self._fused = (self._pw and self._notch and p['noise_order'] == 2 and not self._residual
                       and not self._need_yw and p['estimator'] == 'rls'
                       and not p['reset_threshold'] > 0.0 and not self._frozen)

    def _build_model(self) -> None:
        p = self._p
        n, m = p['n'], p['m']
        self._n, self._m = n, m
        if p['estimator'] == 'projection':
            self.rls: RLS | Projection = Projection(n + m, eta=p['projection_eta'],
                                                    c=p['projection_c'])
        else:
            self.rls = RLS(n + m, delta=p['delta'], forgetting=p['forgetting'],
                           reset_threshold=p['reset_threshold'], reset_value=p['reset_value'])
        # the adaptation gate: (k, guarded θ) at the guard checks of the last gate span
        self._snapshots: list = []
        self._gate_open = not p['adapt_gate_deg'] > 0.0
        self._phase_change = math.nan
        # the guarded model [a_1..a_n, b_1..b_m] every model copy runs (see _guard)
        self._theta_g = np.zeros(n + m)
        self._a = self._theta_g[:n]
        self._b = self._theta_g[n:]
        self._phi = np.zeros(n + m)
        # regression histories (newest first)
        nq = p['noise_order']
        self._u_in = DelayLine(max(m, nq + 1))   # applied input u
        self._d_in = DelayLine(max(m, nq + 1))   # dither δ
        self._z_hist = DelayLine(max(n, nq))     # measured modelling signal
        self._zf = DelayLine(max(n, nq))         # prewhitened modelling signal
        self._wf = DelayLine(max(m, nq))         # prewhitened model input
        self._v_hist = DelayLine(nq)             # noise-model regressor
        self._nm = RLS(nq, delta=p['delta'], forgetting=p['noise_forgetting'])
        self._h = np.zeros(nq)         # guarded noise-model (prewhitening) coefficients
        self._r = np.zeros(2)          # pole-zero notch: feedback coefficients ρh₁, ρ²h₂
        self._nn = 0.0                 # notch estimator sums
        self._nd = 0.0
        # output-error copies of the guarded model, driven by u, by δ and by c (scheme C)
        self._cp_u = ArxModel(n, m)
        self._cp_d = ArxModel(n, m)
        self._cp_c = ArxModel(n, m)

    def _build_fir(self) -> None:
        p = self._p
        ell = p['fir_length']
        self._ell = ell
        # online: filtered-x LMS on x = d̂, its x̄ from a copy of the guarded model
        self._fx = FxLMS(ell, p['eta'], secondary_arx=(self._theta_g, self._n, self._m),
                         normalized=p['normalized'], eps=_EPS)
        # offline: the delayed inverse Q by direct LMS on s = P̂[δ₂], target δ₂(k − Δ)
        self._inv = LMS(ell, p['mu_inverse'], normalized=p['inverse_normalized'], eps=_EPS)
        self._cp_s = ArxModel(self._n, self._m)
        self._dq_hist = DelayLine(ell + 1)

    def _build_dither(self) -> None:
        p = self._p
        from anc_control.dither import Dither
        self._dither = Dither(p['dither_amplitude'], p['dither_distribution'], p['seed'])
        seed2 = None if p['seed'] is None else p['seed'] + 1
        self._rng2 = np.random.default_rng(seed2)

    def _zero_counters(self) -> None:
        self.c = 0.0
        self.u = 0.0
        self.d_hat = 0.0
        self.dither = 0.0
        self._k = 0
        self._bad_theta = 0
        self._bad = 0
        self._bad_inputs = 0
        self._sat = 0
        self._fir_resets = 0
        self._guard_count = 0
        self._guard_reverts = 0
        self._noise_guard = 0
        self._guard_checks = 0
        self._max_radius = 0.0
        self._guard_refusals = 0
        self._model_resets = 0
        self._held = 0
        self._y_peak = 0.0

    def reset(self) -> None:
        """Back to the initial state: θ = 0, P = δI, zero weights and histories, counters 0,
        internal dithers restarted, the supervisor measuring afresh."""
        self._build()

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return self._n

    @property
    def m(self) -> int:
        return self._m

    @property
    def fir_length(self) -> int:
        return self._ell

    @property
    def scheme(self) -> str:
        return self._p['scheme']

    @property
    def tuning(self) -> str:
        return self._p['tuning']

    @property
    def theta(self) -> np.ndarray:
        """The RLS plant-model estimate ``[a_1..a_n, b_1..b_m]`` (a copy)."""
        return self.rls.theta.copy()

    @property
    def theta_model(self) -> np.ndarray:
        """The guarded coefficients the model copies use, ``[a_1..a_n, b_1..b_m]`` (a copy)."""
        return np.concatenate((self._a, self._b))

    @property
    def weights(self) -> np.ndarray:
        """The FIR controller weights in the loop, c = weights·[x(k)…x(k−ℓ+1)] (offline: −κ·Q)."""
        if self._p['tuning'] == 'offline':
            return -self._loop_gain * self._inv.w
        return self._fx.g.copy()

    @property
    def g(self) -> np.ndarray:
        """The online (FxLMS) controller weights g (the live array of the :class:`FxLMS`)."""
        return self._fx.g

    @property
    def q(self) -> np.ndarray:
        """The offline inverse model Q (the live weights of the inverse :class:`LMS`)."""
        return self._inv.w

    def load_model(self, theta) -> None:
        """Set the own estimator's plant model θ = [a_1..a_n, b_1..b_m] (P is kept): e.g. to
        resume own estimation from a model that came from outside (``step(theta=…)``). The
        copies take it through the pole guard at its next check: an unstable or implausibly large
        model is refused there and the copies keep their last accepted model (a non-finite or
        mis-shaped one is refused here, ValueError)."""
        th = np.asarray(theta, dtype=np.float64)
        if th.shape != (self._n + self._m,) or not np.isfinite(th).all():
            raise ValueError(f'theta must be finite with shape (n+m,) = ({self._n + self._m},), '
                             f'got {th.shape}')
        self.rls.theta[:] = th

    def diagnostics(self) -> dict:
        """Counters: ``samples``, ``bad_samples`` (non-finite y or |y| > y_limit),
        ``bad_inputs`` (non-finite or implausible u_prev replaced), ``saturated`` (u clipped),
        ``guard_actions`` (estimates the guard projected or kept out), ``guard_checks``,
        ``max_pole_radius`` (the raw estimate's largest pole modulus at the last check the guard
        acted; above order 16 an upper bound, see :func:`anc_control.poles.guarded`),
        ``fir_resets`` (non-finite
        weights reset to 0), ``rls_skipped``, ``rls_windup``, ``rls_resets`` (θ restored and
        P = δ·I after an overflow, plant model and noise model; and the plant model's resets on
        a detected change), ``rls_change_resets`` (those on a detected change), ``bad_theta``
        (non-finite external models ignored), ``guard_refusals`` (models the guard refused: a
        marginal estimate whose projection failed the pole test or whose order is too high to
        project, or a model whose input part is implausibly large
        for the applied inputs), ``model_resets`` (restarts after a model copy overflowed: the
        copies, the guarded model and the controller back to zero), ``adapt_held`` (samples the
        adaptation gate held FxLMS), ``model_phase_change_deg`` (the gate's last measure: how far
        the guarded model's phase at the tone moved over the gate span; NaN while unknown); and
        the model at the tone: ``tone_rad`` (the notch's
        frequency estimate ω̂, rad/sample; NaN without a notch), ``model_gain_at_tone`` and
        ``model_phase_deg_at_tone`` (the guarded model's response P̂(e^{jω̂}), output units per
        actuation unit and degrees) — compare them with the plant's ``gain_at_tone`` and
        ``phase_deg_at_tone`` for the model error where the controller needs the model."""
        w, gain, phase = self.model_at_tone()
        return {
            'samples': self._k,
            'bad_samples': self._bad,
            'bad_inputs': self._bad_inputs,
            'saturated': self._sat,
            'guard_actions': self._guard_count,
            'guard_checks': self._guard_checks,
            'guard_reverts': self._guard_reverts,
            'noise_guard_actions': self._noise_guard,
            'max_pole_radius': self._max_radius,
            'fir_resets': self._fir_resets,
            'rls_skipped': self.rls.skipped,
            'rls_windup': self.rls.windup_events,
            'rls_resets': getattr(self.rls, 'resets', 0) + self._nm.resets,
            'rls_change_resets': getattr(self.rls, 'change_resets', 0),
            'guard_refusals': self._guard_refusals,
            'model_resets': self._model_resets,
            'adapt_held': self._held,
            'model_phase_change_deg': self._phase_change,
            'bad_theta': self._bad_theta,
            'tone_rad': w,
            'model_gain_at_tone': gain,
            'model_phase_deg_at_tone': phase,
            **({} if self._sup is None else {
                **self._sup.diagnostics(), **carrier_counts(self._carrier)}),
        }

    def model_at_tone(self) -> tuple[float, float, float]:
        """``(ω̂, |P̂(e^{jω̂})|, ∠P̂(e^{jω̂}) in degrees)``: the notch's tone estimate and the
        guarded model's response there; NaNs while no tone estimate exists (no notch, or before
        the notch has seen a signal)."""
        p = self._p
        if p['regressor'] != 'prewhitened' or p['noise_model'] != 'notch' or not self._nd > 0.0:
            return math.nan, math.nan, math.nan
        w = math.acos(min(1.0, max(-1.0, 0.5 * float(self._h[0]))))
        from anc_control.armax import arx_frequency_response

        resp = arx_frequency_response(np.concatenate((self._a, self._b)), self._n, self._m, w)
        return w, float(abs(resp)), float(np.degrees(np.angle(resp)))

    # ------------------------------------------------------------------ live retuning
    # configure, prepare, apply_prepared: anc_core.core.Core (the node's live parameters).
    # A change of n, m, forgetting, the noise-model settings, the estimator or the notch in
    # effect re-sizes and resets the plant model (RLS, copies, noise model); fir_length re-sizes
    # and resets the controller filters; delta resets the covariance to δI (θ kept);
    # reset_threshold / reset_value retune the plant model's change detector and freeze holds
    # or releases every adaptation, neither resetting anything; the dither settings and seed
    # rebuild the internal dithers; everything else (scheme, eta, tuning, limits, …) takes
    # effect at the next step. Switching offline → online starts the FxLMS weights from the
    # offline controller.
    def _apply(self, old: dict, new: dict, parts: frozenset) -> None:
        if 'supervisor' in parts:
            self._build_supervisor()
        self._cache_settings()                 # the loop gain with the supervisor's backoffs
        if 'model' in parts:
            self._build_model()
            self._build_fir()
        elif 'covariance' in parts and isinstance(self.rls, RLS):
            self.rls.delta = new['delta']
            self.rls.P = np.asfortranarray(np.eye(self.rls.n) * new['delta'])
        if isinstance(self.rls, RLS):
            self.rls.set_resetting(new['reset_threshold'], new['reset_value'])
        if 'fir' in parts:
            self._build_fir()
        fx, inv = self._fx, self._inv
        fx.eta, fx.normalized = new['eta'], new['normalized']
        inv.mu, inv.normalized = new['mu_inverse'], new['inverse_normalized']
        if 'dither' in parts:
            self._build_dither()
        if self._sup is not None:              # the step backed off by the restarts so far
            fx.eta = new['eta'] * self._sup.scale
        if old['tuning'] == 'offline' and new['tuning'] == 'online':
            fx.g[:] = -self._loop_gain * inv.w

    # ------------------------------------------------------------------ the guard
    def _guard(self, th: np.ndarray) -> None:
        """Every ``guard_every`` samples: give the model copies the RLS estimate if its poles are
        inside ``guard_radius``; project them onto it when the estimate is marginally unstable
        (max |pole| < 1/guard_radius), of order ≤ 16 and the projection passes the pole test
        (:func:`anc_control.poles.guarded`); keep the last accepted model when it is far outside
        (projecting a wild estimate would pile many poles onto the guard circle), when the
        projection failed the test or the order is too high to project, or when the model's input
        part would already answer the applied inputs beyond the copies' plausibility bound (a
        huge model). Then the adaptation gate's measure."""
        n = self._n
        self._guard_checks += 1
        if (self._p['regressor'] == 'prewhitened'
                and self._p['noise_model'] == 'ar' and self._h.size != 2):
            h_new, changed, _ = stabilise(self._nm.theta, 1.0)
            if changed:
                self._noise_guard += 1
            if h_new is not None:
                self._h[:] = h_new
        if not np.isfinite(th).all():
            self._guard_count += 1
            self._guard_reverts += 1
            self._update_gate()
            return
        radius = self._p['guard_radius']
        a_new, rmax = guarded(th[:n], radius)
        if rmax is not None:                       # projected or kept: the guard acted
            self._max_radius = rmax
            self._guard_count += 1
        if a_new is not None:
            with np.errstate(over='ignore', invalid='ignore'):
                answer = abs(float(th[n:].dot(self._u_in.view(self._m))))
            if not answer <= self._copy_limit:     # a huge input part (or an overflow)
                a_new = None
                self._guard_refusals += 1
        elif refused(a_new, rmax, radius):
            self._guard_refusals += 1
        if a_new is None:
            self._guard_reverts += 1
            self._update_gate()
            return
        self._a[:] = a_new
        self._b[:] = th[n:]
        self._fx.set_secondary_path(arx=(self._theta_g, n, self._m))
        self._update_gate()

    def _update_gate(self) -> None:
        """The adaptation gate's measure, from the controller's own data (no true plant): how far
        the guarded model's phase at the notch's tone estimate ω̂ moved since the model of
        min(k/2, ``adapt_gate_span``) samples ago. A model still moving by more than
        ``adapt_gate_deg`` is not yet a model FxLMS can follow (its x̄ may be 90° off), so the
        gate holds the weights until successive models agree; an absent tone estimate or model
        keeps it closed. Off (``adapt_gate_deg`` 0): always open."""
        if not self._gate_deg > 0.0:
            self._gate_open = True
            return
        k = self._k
        snaps = self._snapshots
        snaps.append((k, self._theta_g.copy()))
        horizon = k - self._gate_span - 2 * self._guard_every
        while snaps and snaps[0][0] < horizon:
            snaps.pop(0)
        target = k - min(k // 2, self._gate_span)
        then = None
        for ks, th in snaps:                       # the newest snapshot at or before the target
            if ks <= target:
                then = th
            else:
                break
        w = self._tone_w()
        now_r = then_r = None
        if math.isfinite(w):
            models = (self._theta_g,) if then is None else (self._theta_g, then)
            # NaN where A vanishes: not a response
            found = [r if cmath.isfinite(r) else None
                     for r in arx_frequency_responses_at(models, self._n, self._m, w)]
            now_r = found[0]
            then_r = found[1] if then is not None else None
        if now_r is None or then_r is None or now_r == 0 or then_r == 0:
            self._phase_change = math.nan
            self._gate_open = False
            return
        self._phase_change = abs(math.degrees(cmath.phase(now_r / then_r)))
        self._gate_open = self._phase_change <= self._gate_deg

    def _tone_w(self) -> float:
        """The notch's estimate of the tone, rad/sample (NaN without one)."""
        p = self._p
        if p['regressor'] != 'prewhitened' or p['noise_model'] != 'notch' or not self._nd > 0.0:
            return math.nan
        return math.acos(min(1.0, max(-1.0, 0.5 * float(self._h[0]))))

    def _model_at(self, omega: float) -> complex:
        """The guarded model's response at ``omega`` rad/sample."""
        return arx_frequency_response(self._theta_g, self._n, self._m, omega)

    def _restart(self, model: bool) -> None:
        """After an overflow: clear everything that can still hold it — the plant-model copies
        (u, δ, c and the offline s copy), the regression histories derived from them, the FxLMS
        weights, reference and filtered-x lines and its secondary-path copy, the offline inverse —
        so the controller starts again from zero weights and is never left dead. ``model``: the
        overflow was in a model copy, so the guarded model is dropped as well (zero, until the
        guard accepts the estimator's next model). The estimator keeps θ and P."""
        for cp in (self._cp_u, self._cp_d, self._cp_c, self._cp_s):
            cp.reset()
        for line in (self._z_hist, self._zf, self._wf, self._v_hist):
            line.clear()
        if model:
            self._theta_g[:] = 0.0
            self._fx.set_secondary_path(arx=(self._theta_g, self._n, self._m))
            self._snapshots.clear()
            self._gate_open = self._gate_deg <= 0.0
            self._model_resets += 1
        else:
            self._fir_resets += 1
        self._fx.reset()
        self._inv.reset()
        self.c = 0.0

    # ------------------------------------------------------------------ the sample step
    def step(self, y: float, *, x: float | None = None, u_prev: float | None = None,
             dither: float | None = None, theta=None) -> float:
        """One sample: y = y(k) (``x``, the plant's reference, is taken and not used: the PDC
        estimates its own, d̂), ``u_prev`` = u applied at k−1 (None → own last output),
        ``dither`` = δ(k) (None → internal generator), ``theta`` = an external plant model
        [a_1..a_n, b_1..b_m] (None → the own RLS estimate; given, the RLS is not updated and the
        model copies take ``theta`` through the pole guard; a non-finite one is ignored and
        counted in ``bad_theta``, the last accepted model is kept). Returns u(k) = c(k) + δ(k),
        clipped to [u_min, u_max]; ``self.c`` is c(k), ``self.dither`` δ(k), ``self.d_hat``
        d̂(k)."""
        th_ext = None
        if theta is not None:
            th_ext = np.asarray(theta, dtype=np.float64)
            if th_ext.shape != (self._n + self._m,):
                raise ValueError(f'theta must have shape (n+m,) = ({self._n + self._m},), '
                                 f'got {th_ext.shape}')
        lim = self._lim
        delta_k = self._dither.sample() if dither is None else float(dither)
        if not (math.isfinite(delta_k) and -lim <= delta_k <= lim):
            delta_k = 0.0                 # a non-finite or implausible dither: none this sample
            self._bad_inputs += 1
        u_last = self.u if u_prev is None else float(u_prev)
        applied: float | None = None if u_prev is None else u_last
        if not (math.isfinite(u_last) and -lim <= u_last <= lim):
            u_last = self.u if -lim <= self.u <= lim else 0.0
            applied = None
            self._bad_inputs += 1
        if self._sup is not None:          # the actuator on its limit (supervisor notes)
            self._sup.observe_u(self.u, applied)
        y = float(y)
        good = math.isfinite(y) and -lim <= y <= lim
        if good and abs(y) > self._y_peak:       # the scale of the copies' plausibility bound
            self._y_peak = abs(y)
            self._copy_limit = min(lim, COPY_FACTOR * self._y_peak)
        yu = self._identify(y, good, u_last, th_ext)
        # ---- disturbance estimate, controller
        x_k = (y - yu) if good else 0.0
        self.d_hat = x_k
        u = self._control(y, good, x_k, delta_k)
        self._d_in.push(delta_k)
        return u

    def _identify(self, y: float, good: bool, u_last: float, th_ext) -> float:
        """The plant-model half of a sample: regressor φ(k−1), model copies at k, the RLS (or
        the external model ``th_ext``), the noise model and the pole guard. Returns the u-driven
        copy's output P̂[u](k)."""
        if good and th_ext is None and self._fused:
            return self._identify_fused(y, u_last)
        # (ndarray.dot below is np.dot without its __array_function__ dispatch: the same routine)
        n, m = self._n, self._m
        u_in, d_in = self._u_in, self._d_in
        u_in.push(u_last)                   # histories up to k−1 (δ pushed after the last step)
        scheme = self._scheme
        phi = self._phi
        w_in = u_in if scheme == 'A' else d_in
        pw = self._pw
        rho = self._rho
        z_hist = self._z_hist
        if pw:
            # both sides filtered by the disturbance's noise model H = 1 − Σ h_i q^−i
            h = self._h
            zf, wf = self._zf, self._wf
            wv = w_in.view(h.size + 1)
            fw = wv[0] - float(h.dot(wv[1:]))
            if rho > 0.0:                   # pole-zero notch: feedback of the filtered signal
                r = self._r
                r[0], r[1] = rho * h[0], self._rho2 * h[1]
                fw += float(r.dot(wf.view(2)))
            wf.push(fw)
            phi[:n] = zf.view(n)
            phi[n:] = wf.view(m)
        elif self._reg_ee:
            phi[:n] = z_hist.view(n)
            phi[n:] = w_in.view(m)
        else:
            phi[:n] = (self._cp_u if scheme == 'A' else self._cp_d).y_history
            phi[n:] = w_in.view(m)
        # model copies at k (inputs up to k−1)
        tg = self._theta_g
        yu = self._cp_u.step(tg, u_last)
        yc = self._cp_c.step(tg, self.c) if scheme == 'C' else 0.0
        if scheme == 'A':
            yw = yu
        elif self._need_yw:
            yw = self._cp_d.step(tg, d_in.last())   # needed only by these options
        else:
            yw = 0.0
        bound = self._copy_limit
        if not (-bound <= yu <= bound and -bound <= yc <= bound and -bound <= yw <= bound):
            # a copy holds an overflow (or NaN): restart the copies, the model and the controller
            self._restart(model=True)
            yu = yc = yw = 0.0
        self._identify_tail(y, good, yu, yc, yw, th_ext)
        return yu

    def _identify_fused(self, y: float, u_last: float) -> float:
        """:meth:`_identify` of a good sample on the common path (``_fused``): everything up to
        the guard in one kernel call (:func:`anc_core.kernels.pdc_identify`, the same steps as
        below in one fixed summation order)."""
        rls = cast(RLS, self.rls)          # _fused: the estimator is an RLS
        u_in, d_in, zh, zf, wf, vh = (self._u_in, self._d_in, self._z_hist, self._zf, self._wf,
                                      self._v_hist)
        cuy, cuu = self._cp_u._y, self._cp_u._u
        ccy, ccu = self._cp_c._y, self._cp_c._u
        phi = self._phi
        (status, yu, _yc, target, code, err, s, windup, self._nn, self._nd, u_in._p, wf._p, zh._p,
         zf._p, vh._p, cuy._p, cuu._p, ccy._p, ccu._p) = _K.pdc_identify(
            y, u_last, self.c, self._scheme_code, self._n, self._rho, self._rho2,
            self._copy_limit, self._noise_lam, self._nn, self._nd, rls.forgetting, rls._scale,
            rls.trace_max, phi, self._theta_g, self._h, self._r, u_in._buf, u_in._p, d_in._buf,
            d_in._p, zh._buf, zh._p, zf._buf, zf._p, wf._buf, wf._p, vh._buf, vh._p, cuy._buf,
            cuy._p, cuu._buf, cuu._p, ccy._buf, ccy._p, ccu._buf, ccu._p, rls._P, rls.theta,
            rls._theta_prev, rls._pphi)
        if status != _K.PDC_OK:
            # a copy holds an overflow (or NaN): restart the copies, the model and the controller
            # and finish the sample as the Python path does
            self._restart(model=True)
            self._identify_tail(y, True, 0.0, 0.0, 0.0, None)
            return 0.0
        try:
            rls.take_status(code, err, s, windup, phi, target)
        except ValueError:
            rls.skipped += 1
        self._k = k = self._k + 1
        if k % self._guard_every == 0:
            self._guard(rls.theta)
        return yu

    def _identify_tail(self, y: float, good: bool, yu: float, yc: float, yw: float,
                       th_ext) -> None:
        """The rest of :meth:`_identify` after the model copies: the target, the RLS (or the
        external model), the noise model, the histories and the guard."""
        pw, rho, z_hist, phi = self._pw, self._rho, self._z_hist, self._phi
        h, zf = self._h, self._zf
        # modelling signal: y, minus the c-copy's response in scheme C; held when y is bad
        z = (y - yc) if good else z_hist.last()
        target = z
        if pw:
            target = z - float(h.dot(z_hist.view(h.size)))
            if rho > 0.0:
                target += float(self._r.dot(zf.view(2)))
        frozen = self._frozen
        if good:
            try:
                if th_ext is None and not frozen:
                    self.rls.update(phi, target)
                if pw:
                    self._fit_noise_model(z - yw if self._residual else z, not frozen)
            except ValueError:
                self.rls.skipped += 1
        else:
            self._bad += 1
        if pw:
            zf.push(target)
        z_hist.push(z)
        self._k = k = self._k + 1
        if k % self._guard_every == 0 and not frozen:
            if th_ext is None:
                self._guard(self.rls.theta)
            elif np.isfinite(th_ext).all():
                self._guard(th_ext)
            else:
                self._bad_theta += 1

    def _control(self, y: float, good: bool, x_k: float, delta_k: float) -> float:
        """The controller half of a sample: FxLMS (online) or the inverse LMS (offline) on
        x(k) = d̂(k), then u(k) = c(k) + δ(k) clipped to the limits."""
        fx = self._fx
        online = self._online
        sup = self._sup                    # the supervisor's gain on c (None: no supervisor)
        gain = 1.0 if sup is None else sup.step(y if good else None)   # it looks at y only
        if online and good and self._fused:
            # push x(k), the step, c(k) in one kernel call (FxLMS.step_arx)
            adapt = False
            if self._k > self._adapt_after and (sup is None or sup.adapt):
                if self._gate_open:
                    adapt = True
                else:
                    self._held += 1
            c = fx.step_arx(x_k, -y, adapt)
            return self._output(c, gain, delta_k)
        fx.push_reference(x_k)             # x(k) = d̂(k), x̄(k) = P̂[x](k) from x up to k−1
        if online:
            if good and self._k > self._adapt_after and not self._frozen and (
                    sup is None or sup.adapt):
                if self._gate_open:
                    fx.adapt(-y)           # eq (15): e(k) = y*(k) − y(k), y* = 0
                else:
                    self._held += 1
        else:
            self._offline_update(good)
        if not good:
            c = 0.0
        elif online:
            c = fx.output()
        else:
            if self._k > self._adapt_after:
                c = -self._loop_gain * float(self._inv.w.dot(fx.x_line.view()))
            else:
                c = 0.0                    # Q's copy enters the loop after adapt_after samples
        return self._output(c, gain, delta_k)

    def _output(self, c: float, gain: float, delta_k: float) -> float:
        """c(k) checked (a diverged controller restarts from 0), the supervisor's gain and
        restart, u(k) = c(k) + δ(k) clipped to the limits."""
        sup = self._sup
        if not -self._c_limit <= c <= self._c_limit:
            # diverged weights (non-finite, or far beyond what the actuator can apply, where the
            # loop would sit on its limits for good): restart the controller from 0
            c = 0.0
            self._restart(model=False)
        if sup is not None:
            c *= gain
            car = self._carrier if self._online else None    # restart: carry (online W)
            if car is not None:
                car.keep(sup, self._fx.g)
            if sup.take_restart():
                self._supervisor_restart(sup.scale)
                if car is not None:
                    car.restarted()
            elif car is not None and (w := car.carry(sup, self._fx.g.size)) is not None:
                self._fx.g[:] = w            # the level measured: the kept W, carried over
        u = c + delta_k
        if u > self._u_max:
            u = self._u_max
            self._sat += 1
        elif u < self._u_min:
            u = self._u_min
            self._sat += 1
        self.c, self.u, self.dither = u - delta_k, u, delta_k   # c: the share of what is sent
        return u

    def _supervisor_restart(self, scale: float) -> None:
        """The supervisor faded u out: the controller starts over from zero weights (FxLMS,
        the offline inverse), with its step backed off to ``scale`` times the
        set one (η online, κ offline). The plant model keeps θ and P: it is identified from the
        dither, which went on through the fade."""
        fx = self._fx
        fx.reset()
        self._inv.reset()
        fx.eta = self._p['eta'] * scale
        self._loop_gain = self._p['loop_gain'] * scale

    def _fit_noise_model(self, v: float, adapt: bool = True) -> None:
        """One update of the prewhitening filter H from the noise-model signal v(k) (``adapt``
        False: v only enters the history, H and its fit are held)."""
        if not adapt:
            self._v_hist.push(v)
            return
        if self._notch:
            # tone notch H = 1 − h₁q⁻¹ + q⁻²: h₁ = 2cos ω̂ by forgetting least squares
            vv = self._v_hist.view(2)
            v0 = vv[0]
            lam = self._noise_lam
            with np.errstate(over='ignore', invalid='ignore'):
                self._nn = lam * self._nn + (v + vv[1]) * v0
                self._nd = nd = lam * self._nd + v0 * v0
            if not (math.isfinite(self._nn) and math.isfinite(nd)):
                # an overflow in the sums (a huge y): start the tone fit afresh, h kept
                self._nn = self._nd = nd = 0.0
                self._v_hist.clear()
            if nd > 0.0:
                h = self._h
                h[0] = min(2.0, max(-2.0, self._nn / nd))
                h[1] = -1.0
        else:
            self._nm.update(self._v_hist.view(self._nm.n), v)
            hn = self._nm.theta
            if hn.size == 2:      # accept when the roots are on/inside the unit circle
                if -1.0 <= hn[1] <= 1.0 and abs(hn[0]) <= 1.0 - hn[1]:
                    self._h[:] = hn
                else:
                    self._noise_guard += 1
        self._v_hist.push(v)

    def _offline_update(self, good: bool) -> None:
        """Figure 2: the second dither through a model copy, s = P̂[δ₂]; the inverse Q learns
        Q[s](k) ≈ δ₂(k − Δ) by direct LMS (weights untouched on a bad sample)."""
        p = self._p
        hist = self._dq_hist
        s_k = self._cp_s.step(self._theta_g, hist.last())     # δ₂ up to k−1
        target = hist.at(p['modelling_delay'] - 1)            # δ₂(k − Δ)
        err = target - self._inv.step(s_k, target if good and not p['freeze'] else None)
        if not (math.isfinite(err) and math.isfinite(s_k)):
            self._restart(model=False)
        hist.push(p['dither2_amplitude'] * (2.0 * self._rng2.random() - 1.0))
