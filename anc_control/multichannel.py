"""Multichannel feedforward FxLMS: K actuators, M sensors, J references, online path models.

:class:`MultichannelFxLMS` drives K actuators from J reference signals x_j through K × J FIR
filters W_kj of length ℓ and minimises the sum of the M squared sensor signals::

    u_k(k)    = Σ_j W_kj[x_j](k) + δ_k(k)                           (δ_k: actuator k's dither)
    x̂_mkj(k)  = Ŝ_mk[x_j](k)                                        (the filtered references)
    f_m(k)    = y_m(k) − Σ_k Ŝ_mk[δ_k](k)                           (y without the modelled dither)
    W_kj     ← W_kj − μ Σ_m f_m(k) x̂_mkj / (ε + Σ_mkj ‖x̂_mkj‖²)     (normalised, stable for μ < 2)

Ŝ_mk is an FIR model [ŝ_1..ŝ_L] of the secondary path from actuator k to sensor m (L =
``model_taps``; lag 1 first: u(k) first reaches y(k+1)). ``secondary_model: online`` identifies
all M × K of them while controlling, from independent white dithers (one per actuator, one seeded
generator): Eriksson's auxiliary-noise method without a modelling delay — per sensor, a
normalised LMS on the regressor D(k) = [δ_k(k−i)] (all K dithers, lags 1..L)::

    Ŝ_m ← Ŝ_m + μ_s g_m D / (ε + ‖D‖²),      g_m = the modelling error of sensor m

The disturbance and the controller's response are in y too, and far larger than the dither's
response: as the modelling error's noise they make the models converge slowly and, while W
changes them, wander. Two ways take them out (the dithers are uncorrelated with the references,
so neither biases the models):

* ``model_notch`` (default, a tonal reference): both sides of the regression pass the
  pole-zero notch H at the first reference's frequency (fitted from x, as the single-channel
  FxLMS does): g_m = H[y_m] − Ŝ_m·H[D]. The tones leave; ``notch_radius`` 0.9 is wide enough
  that the tone's amplitude changes while W converges do not pass it.
* ``canceller_taps`` > 0 with the notch off (any reference): the auxiliary filter of Bao et al.,
  B_m on the references, g_m = f_m − B_m[x], B_m ← B_m + μ_b g_m X_b / (ε + ‖X_b‖²): it takes
  the part of f_m that the references predict out of the modelling error.

Either way the models know little at the tone itself (no dither power survives the notch or the
canceller there), the one frequency a tonal W needs. ``tone_probe`` measures it: in each
identification phase the actuators add the first reference, sign-modulated in Hadamard blocks
(:class:`_ToneProbe`), and when W starts each model gets the least-norm change of its taps that
gives it the measured response at ω̂.

``given``: Ŝ = ``model_paths`` (M × K × L values, e.g. measured), not adapted.

With M = K = J = 1 this is the normalised FxLMS on an FIR model; the single-channel
:class:`anc_control.feedforward.FeedforwardFxLMS` (ARX model, notch-prewhitened RLS) is what
``make_controller('fxlms', …)`` builds for one sensor and one actuator.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.armax import Y_LIMIT_PARAM
from anc_control.dither import DISTRIBUTIONS
from anc_control.schema import Param, Schema
from anc_control.supervisor import SUPERVISOR_PARAMS, make_supervisor
from anc_control.tone import WARMUP, ToneFit, block_phasor, unit_basis
from anc_core import kernels as _K
from anc_core.core import Core

__all__ = ['MultichannelFxLMS', 'MULTICHANNEL_FXLMS_SCHEMA', 'make_multichannel_fxlms']

#: regularisation of the normalised steps
_EPS = 1e-12
#: dither values drawn at a time (the same stream in any chunks; small enough that a draw
#: costs a sample clock a few µs)
_BLOCK = 64

#: the parameters of :class:`MultichannelFxLMS`; a change of one tagged ``structure`` rebuilds
#: the controller (a reset: W, the models and the histories)
MULTICHANNEL_FXLMS_SCHEMA = Schema({
    'sensors': Param(1, 1, 256, kind=int, unit='1', rebuilds=('structure',),
                                                    doc='number M of sensors (length of y)'),
    'actuators': Param(1, 1, 256, kind=int, unit='1', rebuilds=('structure',),
                                                      doc='number K of actuators (length of u)'),
    'references': Param(1, 1, 64, kind=int, unit='1',
                        rebuilds=('structure',),
                        doc='number J of reference signals (length of x; a scalar x for 1)'),
    'reference': Param('external', kind=str, choices=('external', 'internal'),
                       rebuilds=('structure',),
                       doc='external: x from the caller (a tachometer, a reference mic); '
                           'internal: x = d̂ = y − Ŝ[u], the disturbance estimate of the '
                           'models (feedback IMC-FxLMS; references = sensors)'),
    'fir_length': Param(16, 1, 100_000, kind=int, unit='samples',
                        rebuilds=('structure',),
                        doc='length ℓ of each of the K × J FIRs W_kj on the references'),
    'mu': Param(0.05, 0.0, math.inf, lo_open=True, unit='1 (normalized) or 1/(y·x̂)',
                doc='FxLMS step μ; below 2 when normalized (by the total filtered-reference '
                    'power)'),
    'normalized': Param(True, kind=bool, doc='normalised FxLMS: step μ/(ε + Σ‖x̂‖²)'),
    'adapt_after': Param(2000, 0, math.inf, kind=int, unit='samples',
                         doc='hold W for this many samples (while the online models converge: '
                             'W on models far off diverges)'),
    'secondary_model': Param('online', kind=str, choices=('online', 'given'),
                             rebuilds=('structure',),
                             doc='online: identify the M × K FIR models from the dithers; '
                                 'given: model_paths, not adapted'),
    'model_taps': Param(32, 1, 100_000, kind=int, unit='samples',
                        rebuilds=('structure',),
                        doc='length L of each FIR path model [ŝ_1..ŝ_L] (lags 1..L)'),
    'model_mu': Param(0.05, 0.0, 2.0, lo_open=True, hi_open=True, unit='1',
                      doc='normalised LMS step of the online path models'),
    'model_mu_after': Param(0.005, 0.0, 2.0, hi_open=True, nullable=True, unit='1',
                            doc='the models\' step once W adapts (after adapt_after samples); '
                                'None: model_mu; 0: the models are held while W converges'),
    'model_paths': Param([], kind=list, unit='y per u',
                         rebuilds=('structure',),
                         doc='the path models, M × K × L values (sensor-major, then actuator, '
                             'then lag 1..L): the given ones, or the online start; empty: zeros'),
    'model_notch': Param(True, kind=bool,
                         rebuilds=('structure',),
                         doc='prewhiten the modelling regression by the notch at the first '
                             'reference\'s frequency (for a tonal reference)'),
    'notch_radius': Param(0.9, 0.0, 0.999, unit='1',
                          rebuilds=('structure',),
                          doc='pole radius ρ of that notch (0 = the FIR notch); wide enough to '
                              'take out the tone while W changes its amplitude'),
    'canceller_taps': Param(0, 0, 1024, kind=int, unit='samples',
                            rebuilds=('structure',),
                            doc='taps per reference of the filter B_m that takes the '
                                'reference-correlated part out of the modelling error (0: none)'),
    'canceller_mu': Param(0.05, 0.0, 2.0, lo_open=True, hi_open=True, unit='1',
                          doc='normalised LMS step of that filter'),
    'dither_amplitude': Param(0.03, 0.0, math.inf, unit='actuation units',
                              rebuilds=('structure',),
                              doc='amplitude of each actuator\'s internal dither'),
    'dither_distribution': Param('uniform', kind=str, choices=DISTRIBUTIONS,
                                 rebuilds=('structure',),
                                 doc='distribution of the internal dithers'),
    'seed': Param(0, 0, math.inf, kind=int, nullable=True, unit='1',
                  rebuilds=('structure',),
                  doc='seed of the internal dithers (one generator, K independent streams); '
                      'None: OS entropy'),
    'u_min': Param(-math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='lower limit of every u_k (< u_max; -inf: none)'),
    'u_max': Param(math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='upper limit of every u_k (inf: none)'),
    'y_limit': Y_LIMIT_PARAM,
    'tone_probe': Param(0.0, 0.0, math.inf, unit='actuation units',
                        rebuilds=('structure',),
                        doc='amplitude of the tonal probe of each identification phase (0: '
                            'none): the first reference, sign-modulated per actuator in blocks, '
                            'measures the paths at its frequency; the models are corrected '
                            'there when W starts (not while frozen; needs an external '
                            'reference)'),
    'tone_probe_block': Param(512, 2, 1_000_000, kind=int, unit='samples',
                              rebuilds=('structure',),
                              doc='samples per block of the probe\'s signs; each block is '
                                  'measured after its first model_taps samples'),
    'freeze': Param(False, kind=bool, doc='hold W, the path models and B while acting'),
    **SUPERVISOR_PARAMS,
}, label='multichannel FxLMS')


def _validate(raw: dict) -> dict:
    q = MULTICHANNEL_FXLMS_SCHEMA.complete(raw)
    if q['normalized'] and not q['mu'] < 2.0:
        raise ValueError(f"mu must be in (0, 2) with normalized, got {q['mu']!r}")
    if not q['u_min'] < q['u_max']:
        raise ValueError(f"u_min must be < u_max, got u_min={q['u_min']!r}, u_max={q['u_max']!r}")
    size = q['sensors'] * q['actuators'] * q['model_taps']
    mp = q['model_paths']
    if mp and len(mp) != size:
        raise ValueError(f"model_paths must have sensors × actuators × model_taps = {size} values "
                         f"(or none), got {len(mp)}")
    if mp and not all(math.isfinite(float(v)) for v in mp):
        raise ValueError('model_paths must be finite')
    if q['reference'] == 'internal' and q['references'] != q['sensors']:
        raise ValueError(f"references must equal sensors ({q['sensors']}) with reference "
                         f"internal (x = d̂, one per sensor), got {q['references']}")
    if q['tone_probe'] > 0.0:
        if q['reference'] != 'external' or q['secondary_model'] != 'online':
            raise ValueError('tone_probe needs reference external and secondary_model online '
                             '(its carrier is the first reference; it corrects online models)')
        if q['tone_probe_block'] <= q['model_taps'] + 16:
            raise ValueError(f"tone_probe_block must exceed model_taps + 16 = "
                             f"{q['model_taps'] + 16} (each block is measured after the paths' "
                             f"transient), got {q['tone_probe_block']}")
        need = WARMUP + _hadamard(q['actuators']).shape[0] * q['tone_probe_block']
        if q['adapt_after'] < need:
            raise ValueError(f"adapt_after must be >= {need} with tone_probe (the warm-up and "
                             f"one cycle of probe blocks), got {q['adapt_after']}")
    if q['secondary_model'] == 'given' and not mp:
        raise ValueError('secondary_model given needs model_paths (sensors × actuators × '
                         'model_taps values)')
    return q


def _hadamard(k: int) -> np.ndarray:
    """The probe's signs: columns 1..k of the Sylvester Hadamard matrix of the smallest order
    2^n > k (rows: blocks). Each column sums to 0 over the rows and the columns are orthogonal,
    so over a cycle of blocks the actuators' probes and the constant disturbance separate."""
    h = np.ones((1, 1))
    while h.shape[0] <= k:
        h = np.block([[h, h], [h, -h]])
    return h[:, 1:k + 1]


class _ToneProbe:
    """The tonal probe of one identification phase and the paths' responses it measures.

    In block b (``block`` samples) actuator k adds ``amp``·a_k(b)·c(k), with c the first
    reference normalised to a unit sinusoid (c = x/e, s = x_q/e, x_q = (x(k−1) − x(k)cos ω̂)/sin ω̂
    its quadrature, e = √(x² + x_q²)) and a_k(b) = ±1 the Hadamard signs. After the paths'
    transient (``settle`` samples) each sensor is fitted y_m ≈ α c + β s over the rest of the
    block (:func:`anc_control.tone.block_phasor`): its phasor Z_m(b) = α − jβ =
    D_m + amp Σ_k a_k(b) S_mk(ω) (D_m the disturbance's, constant relative to x). The least
    squares over the blocks with an intercept gives S(ω) (M × K complex)."""

    def __init__(self, sensors: int, actuators: int, amp: float, block: int, settle: int):
        self.H = _hadamard(actuators)
        self.M, self.amp, self.block, self.settle = sensors, amp, block, settle
        self.rows: list = []
        self.phasors: list = []
        self._acc = np.zeros(3)              # Σc², Σs², Σcs
        self._ys = np.zeros((2, sensors))    # Σy·c, Σy·s
        self._bad = False                    # a bad sample in this block: it is not used

    def signs(self, j: int) -> np.ndarray:
        """a(b) of the block that phase sample j ≥ 0 is in."""
        return self.H[(j // self.block) % self.H.shape[0]]

    def observe(self, j: int, y: np.ndarray | None, c: float = 0.0, s: float = 0.0) -> None:
        """Phase sample j's y (measured from the block's ``settle``-th sample on); y None: a
        bad sample (no probe sent), and its block is not used."""
        i = j % self.block
        if y is None:
            self._bad = True
        elif i >= self.settle:
            self._acc += (c * c, s * s, c * s)
            self._ys[0] += y * c
            self._ys[1] += y * s
        if i == self.block - 1:
            cc, ss, cs = self._acc
            z = None if self._bad else block_phasor(cc, ss, cs, self._ys[0], self._ys[1])
            if z is not None:
                self.rows.append(np.concatenate(([1.0], self.signs(j))))
                self.phasors.append(z)
            self._acc[:] = 0.0
            self._ys[:] = 0.0
            self._bad = False

    def paths(self) -> np.ndarray | None:
        """S(ω) (M, K) from the blocks so far, or None before one full cycle."""
        if len(self.rows) < self.H.shape[0]:
            return None
        R = np.array(self.rows)
        coef = np.linalg.lstsq(R, np.array(self.phasors), rcond=None)[0]   # (1 + K, M)
        out = coef[1:].T / self.amp
        return out if np.isfinite(out).all() else None


class _Ring:
    """A history of vectors, newest first, as a contiguous (n, *shape) view (a doubled ring);
    its position is ``pos[slot]`` (the kernels push into the rings too)."""

    def __init__(self, n: int, shape: tuple, pos: np.ndarray, slot: int):
        self.n = n
        self.buf = np.zeros((2 * n, *shape))
        self._pos, self._slot = pos, slot

    @property
    def pos(self) -> int:
        return int(self._pos[self._slot])

    def push(self, v) -> None:
        p = int(self._pos[self._slot]) - 1
        if p < 0:
            p = self.n - 1
        self._pos[self._slot] = p
        self.buf[p] = v
        self.buf[p + self.n] = v

    def window(self, n: int) -> np.ndarray:
        """The n ≤ self.n newest entries, newest first (a view)."""
        p = int(self._pos[self._slot])
        return self.buf[p:p + n]


class MultichannelFxLMS(Core):
    """Multichannel feedforward FxLMS with online (or given) FIR path models; see the module
    docstring and :data:`MULTICHANNEL_FXLMS_SCHEMA` for the parameters (ValueError naming the
    parameter).

    Notes
    -----
    ``step(y, *, x=None, u_prev=None, dither=None, theta=None)`` at sample k: y(k) (M values), x(k) (J
    values; a scalar when J = 1; None with ``reference: internal``), ``u_prev`` (u applied at
    k−1, K values: the internal reference's model input; else ignored), δ(k) (K
    values; None → the internal dithers), an external model θ (M × K × L values or an array of
    that shape; used instead of the own one for this sample, which is then not adapted).
    Returns u(k) (K values); ``self.c`` = u − δ.

    *Bad samples*: y or x non-finite or beyond ``y_limit`` anywhere: u = δ (clipped), c = 0,
    nothing adapted, counted in ``bad_samples``; the histories go on (a bad x enters as 0).
    Non-finite W or models restart from zero (``fir_resets``, ``model_resets``).
    """

    SCHEMA = MULTICHANNEL_FXLMS_SCHEMA
    ALLOCATES = frozenset({'structure'})

    @classmethod
    def _validate(cls, raw) -> dict:
        return _validate(raw)

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        p = self._p
        M, K, J = self.M, self.K, self.J = p['sensors'], p['actuators'], p['references']
        lw, L, Lb = self._lw, self._L, self._Lb = p['fir_length'], p['model_taps'], \
            p['canceller_taps']
        self.W = np.zeros((K, J, lw))
        # the models lag-major, Ŝ[m, i, k] = ŝ_mk,i+1: the histories are (lag, channel) windows
        self._S = np.zeros((M, L, K))
        if p['model_paths']:
            self._S[:] = np.asarray(p['model_paths'], dtype=np.float64).reshape(
                M, K, L).transpose(0, 2, 1)
        self._B = np.zeros((M, Lb * J))
        self._pos = pos = np.zeros(7, dtype=np.int64)
        self._x = _Ring(max(lw, L + 1, Lb, 1), (J,), pos, _K.MC_X)   # x(k), x(k−1), …
        self._xh = _Ring(lw, (M, K, J), pos, _K.MC_XH)      # x̂(k), x̂(k−1), …
        self._d = _Ring(L + 1, (K,), pos, _K.MC_D)          # δ(k−1), δ(k−2), … (after the push)
        self._u = _Ring(L, (K,), pos, _K.MC_U)              # u(k−1), … (internal reference)
        self._df = _Ring(max(L, 2), (K,), pos, _K.MC_DF)    # H[δ](k−1), …
        self._yin = _Ring(3, (M,), pos, _K.MC_YIN)          # y(k), y(k−1), y(k−2) (a bad y held)
        self._yf = _Ring(2, (M,), pos, _K.MC_YF)            # H[y](k−1), H[y](k−2)
        self._tone = ToneFit()
        seed = p['seed'] if p['seed'] is not None else np.random.SeedSequence().entropy
        self._rng = np.random.default_rng(seed)
        self._dbuf = self._draw()
        self._di = 0
        self._k = 0
        self.u = np.zeros(K)
        self.c = np.zeros(K)
        self.dither = np.zeros(K)
        self.f = np.zeros(M)
        self._cnt = {'bad_samples': 0, 'bad_inputs': 0, 'saturated': 0, 'fir_resets': 0,
                     'model_resets': 0}
        self._k0 = 0          # the sample the adaptation (re)started at: W held adapt_after more
        self._sup = make_supervisor(p)
        self._probe = self._new_probe()
        _K.ready()                 # the kernels loaded before the first sample, not at it
        self.tone_paths = None    # the paths at the reference's frequency the last probe measured
        self._cnt['tone_corrections'] = 0

    def _new_probe(self):
        p = self._p
        if p['tone_probe'] <= 0.0:
            return None
        return _ToneProbe(self.M, self.K, p['tone_probe'], p['tone_probe_block'], self._L)

    def _draw(self) -> np.ndarray:
        a = self._p['dither_amplitude']
        if self._p['dither_distribution'] == 'uniform':
            return self._rng.uniform(-a, a, (_BLOCK, self.K))
        return a * self._rng.standard_normal((_BLOCK, self.K))

    def reset(self) -> None:
        """Back to the initial state (W = 0, the models = model_paths or 0, B = 0, histories and
        counters zeroed, the internal dithers restarted)."""
        self._build()

    # ------------------------------------------------------------------ properties
    @property
    def secondary_paths(self) -> np.ndarray:
        """The path models Ŝ (M, K, L), lag 1 first (a copy)."""
        return self._S.transpose(0, 2, 1).copy()

    @property
    def weights(self) -> np.ndarray:
        """The FIRs W (K, J, ℓ) (the live array)."""
        return self.W

    def load_model(self, paths) -> None:
        """Set the path models Ŝ (M × K × L values): the given ones, or the online start."""
        arr = np.asarray(paths, dtype=np.float64)
        shape = (self.M, self.K, self._L)
        if arr.size != self._S.size or not np.isfinite(arr).all():
            raise ValueError(f'paths must be {self._S.size} finite values (M, K, L) = '
                             f'{shape}, got shape {arr.shape}')
        self._S[:] = arr.reshape(shape).transpose(0, 2, 1)

    # configure, prepare, apply_prepared: anc_core.core.Core. A change of the structure, the
    # models or the dithers (the parameters tagged 'structure') resets the controller, the
    # supervisor's settings rebuild the supervisor, the rest takes effect at the next step.
    def _apply(self, old: dict, new: dict, parts: frozenset) -> None:
        if 'structure' in parts:
            self._build()
        elif 'supervisor' in parts:
            self._sup = make_supervisor(new)

    # ------------------------------------------------------------------ the sample step
    def _vector(self, name: str, v, n: int) -> np.ndarray:
        arr = np.array(v, dtype=np.float64).reshape(-1)
        if arr.size != n:
            raise ValueError(f'{name} must have {n} values, got {arr.size}')
        return arr

    def _dither(self, dither) -> np.ndarray:
        if dither is None:
            i = self._di
            if i >= _BLOCK:
                self._dbuf = self._draw()
                i = 0
            self._di = i + 1
            return self._dbuf[i].copy()
        delta = self._vector('dither', dither, self.K)
        bad = ~(np.isfinite(delta) & (np.abs(delta) <= self._p['y_limit']))
        if bad.any():
            delta[bad] = 0.0
            self._cnt['bad_inputs'] += int(bad.sum())
        return delta

    def step(self, y, *, x=None, u_prev=None, dither=None, theta=None) -> np.ndarray:
        """One sample (see the class notes); returns u(k) (K values)."""
        p = self._p
        y = self._vector('y', y, self.M)
        S = self._S
        external = theta is not None
        if external:
            S = np.ascontiguousarray(np.asarray(theta, dtype=np.float64).reshape(
                self.M, self.K, self._L).transpose(0, 2, 1))
        if p['reference'] == 'internal':
            # d̂(k) = y(k) − Ŝ[u](k): u(k−1) the applied one when given and finite
            if u_prev is not None:
                up = self._vector('u_prev', u_prev, self.K)
                if np.isfinite(up).all():
                    self._u.buf[self._u.pos] = up
                    self._u.buf[self._u.pos + self._u.n] = up
                else:
                    self._cnt['bad_inputs'] += 1
            x = y - S.reshape(self.M, -1) @ self._u.window(self._L).reshape(-1)
        else:
            x = self._vector('x', x, self.J)
        delta = self._dither(dither)
        lim = p['y_limit']
        ay, ax = float(np.abs(y).max()), float(np.abs(x).max())     # NaN: not <= lim
        good = ay <= lim and ax <= lim and ay < math.inf and ax < math.inf
        self._k += 1
        if self._probe is not None:
            delta = self._probed(delta, y, x, good)
        if not good:
            self._cnt['bad_samples'] += 1
        adapt = good and not p['freeze']
        L, Lb = self._L, self._Lb
        online = adapt and not external and p['secondary_model'] == 'online'
        notch, rho = p['model_notch'], p['notch_radius']
        if notch and good and not p['freeze']:
            self._tone.update(float(x[0]))
        # the first half (anc_core.kernels.mc_models): H[y](k) with the notch; f = y − Ŝ[δ];
        # the filtered references x̂[m, k, j] = Σ_i Ŝ[m, i, k] x_j(k−1−i) and x(k) into their
        # histories; prewhitened, the models' NLMS
        f = np.empty(self.M)
        if not _K.mc_models(S, self._x.buf, self._xh.buf, self._d.buf, self._df.buf,
                            self._yin.buf, self._yf.buf, self._pos, y, x, good, notch,
                            self._tone.h, rho, notch and online and self._k > WARMUP,
                            self._model_mu(), _EPS, f):
            self._S[:] = 0.0
            self._cnt['model_resets'] += 1
        if not notch and online:
            self._identify(f, self._d.window(L), Lb)
        sup, gain, mu = self._sup, 1.0, p['mu']
        if sup is not None:       # on the mean square over the sensors
            gain = sup.step(math.sqrt(float(y @ y) / self.M) if good else None)
            if sup.take_restart():
                self._restart()
            mu *= sup.scale
        # the second half (mc_output): W's step, u = gain·W[x] + δ clipped, δ, u and H[δ] into
        # their histories
        fxlms = adapt and self._k - self._k0 > p['adapt_after'] and (sup is None or sup.adapt)
        u = np.empty(self.K)
        sat, reset = _K.mc_output(self.W, f, self._xh.buf, self._x.buf, self._d.buf,
                                  self._u.buf, self._df.buf, self._pos, delta, mu,
                                  p['normalized'], fxlms, _EPS, gain, p['u_min'], p['u_max'],
                                  good, notch, self._tone.h, rho, u)
        if reset:
            self._cnt['fir_resets'] += 1
        if sat:
            self._cnt['saturated'] += int(sat)
        self.u, self.c, self.dither, self.f = u, u - delta, delta, f
        return u.copy()

    def _probed(self, delta: np.ndarray, y: np.ndarray, x: np.ndarray,
                good: bool) -> np.ndarray:
        """The tonal probe's part of sample k: in the identification phase (from WARMUP on, W
        held) δ gains the probe and y is measured; at the phase's end the models are
        corrected at the reference's frequency (:meth:`_tone_correct`)."""
        pr, j = self._probe, self._k - self._k0 - WARMUP
        if not self._p['model_notch'] and good and not self._p['freeze']:
            self._tone.update(float(x[0]))
        if j < 0 or pr is None:
            return delta
        if self._k - self._k0 > self._p['adapt_after']:
            self._tone_correct()
            return delta
        w = self._tone.w
        basis = None
        if good and math.isfinite(w) and 1e-6 < w < math.pi - 1e-6:
            basis = unit_basis(float(x[0]), float(self._x.window(1)[0, 0]), w)
        if basis is None:
            pr.observe(j, None)
            return delta
        c, s, _e = basis
        pr.observe(j, y, c, s)
        return delta + pr.amp * c * pr.signs(j)

    def _tone_correct(self) -> None:
        """The probe's measured paths S(ω̂) into the FIR models: to each Ŝ_mk the least-norm
        change of its taps that gives it that response at ω̂ (its other frequencies change
        least); then the probe stops until the next identification phase."""
        pr, self._probe = self._probe, None
        St, w = pr.paths(), self._tone.w
        if St is None or not math.isfinite(w) or self._p['freeze']:
            return
        lags = np.arange(1, self._L + 1)
        A = np.stack([np.cos(w * lags), -np.sin(w * lags)])            # (2, L)
        Sh = np.einsum('mik,i->mk', self._S, np.exp(-1j * w * lags))   # Ŝ(ω̂) (M, K)
        E = St - Sh
        coef = np.linalg.solve(A @ A.T, np.stack([E.real, E.imag]).reshape(2, -1))
        self._S += (A.T @ coef).reshape(self._L, self.M, self.K).transpose(1, 0, 2)
        self.tone_paths = St
        self._cnt['tone_corrections'] += 1

    def _model_mu(self) -> float:
        p = self._p
        if self._k - self._k0 > p['adapt_after'] and p['model_mu_after'] is not None:
            return p['model_mu_after']
        return p['model_mu']

    def _restart(self) -> None:
        """The supervisor's restart (after its fade): W back to 0 and held for ``adapt_after``
        samples again, while the path models (kept) go on at ``model_mu``: a second
        identification phase before W adapts on them."""
        self.W[:] = 0.0
        self._k0 = self._k
        self._probe = self._new_probe()

    def _identify(self, f: np.ndarray, D: np.ndarray, Lb: int) -> None:
        """The models' half of a sample: per sensor, NLMS on the dither regressor D with the
        error f − B[x], and B's own NLMS on the references."""
        p = self._p
        g = f
        if Lb:
            Xb = self._x.window(Lb).T.reshape(-1)               # (J·Lb): x_j(k..k−Lb+1)
            g = f - self._B @ Xb
            self._B += (p['canceller_mu'] / (_EPS + float(Xb @ Xb))) * np.outer(g, Xb)
            if self._k <= WARMUP:
                return          # B first: the disturbance in g would stay in Ŝ for ~L·K/μ_s
        dd = float(np.vdot(D, D))
        if dd > 0.0:
            self._S += (self._model_mu() / (_EPS + dd)) * g[:, None, None] * D[None, :, :]
        if not (np.isfinite(self._S).all() and np.isfinite(self._B).all()):
            self._S[:] = 0.0
            self._B[:] = 0.0
            self._cnt['model_resets'] += 1

    # ------------------------------------------------------------------ diagnostics
    @property
    def bad_samples(self) -> int:
        """The samples counted bad so far (``diagnostics()['bad_samples']``, without the dict)."""
        return self._cnt['bad_samples']

    def diagnostics(self) -> dict:
        """Counters: ``samples``, ``bad_samples``, ``bad_inputs`` (non-finite or implausible
        dither entries replaced by 0), ``saturated`` (clipped u entries), ``fir_resets``,
        ``model_resets``; with the supervisor its counters (``supervisor_trips``, …)."""
        out = {'samples': self._k, **self._cnt}
        if self._sup is not None:
            out.update(self._sup.diagnostics())
        return out


def make_multichannel_fxlms(values: dict) -> MultichannelFxLMS:
    """The multichannel FxLMS of a controller section's core values (the registry's ``fxlms``
    with ``sensors`` or ``actuators`` > 1)."""
    return MultichannelFxLMS(**values)

