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
  :meth:`FeedforwardFxLMS.load_model`), not adapted. Either way the model copy runs the
  coefficients that passed the pole guard (:mod:`anc_control.poles`).

θ = [a_1..a_n, b_1..b_m] in the :mod:`anc_control.armax` convention (n = ``model_n``,
m = ``model_m``): an ``identifier`` node with ``scheme: B`` supplies it in the split form.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.armax import Y_LIMIT, Y_LIMIT_PARAM
from anc_control.delayline import DelayLine
from anc_control.dither import DISTRIBUTIONS, Dither
from anc_control.estimators import RLS
from anc_control.fir import FxLMS
from anc_control.poles import guarded
from anc_control.schema import MAX_ORDER, Param, Schema

__all__ = ['FeedforwardFxLMS', 'FEEDFORWARD_SCHEMA', 'SECONDARY_MODELS']

SECONDARY_MODELS = ('online', 'given')

#: regularisation of the normalised FxLMS step
_EPS = 1e-12

#: forgetting factor of the reference-frequency fit (a memory of 1000 samples: follows a
#: drifting tachometer)
_TONE_FORGETTING = 0.999

#: samples before the model regression starts: the fit of the notch frequency (from a clean x,
#: at quadrature lag, ≈ 4 quarter periods) and the notch's own transient settle first
_WARMUP = 200

#: settings whose change re-sizes and resets the secondary-path model
_MODEL_KEYS = ('model_n', 'model_m', 'model_forgetting', 'notch_radius')

#: the parameters of :class:`FeedforwardFxLMS`
FEEDFORWARD_SCHEMA = Schema({
    'fir_length': Param(16, 1, 1_000_000, kind=int, unit='samples',
                        doc='length ℓ of the FIR W on the reference; a change re-sizes and resets W'),
    'mu': Param(0.01, 0.0, math.inf, lo_open=True, unit='1 (normalized) or 1/(y·x̂)',
                doc='FxLMS step μ of w ← w − μ·y·x̂; below 2 when normalized'),
    'normalized': Param(True, kind=bool, doc='normalised FxLMS: step μ/(ε + ‖x̂‖²)'),
    'adapt_after': Param(0, 0, math.inf, kind=int, unit='samples',
                         doc='hold W for this many samples (while the online model converges)'),
    'secondary_model': Param('online', kind=str, choices=SECONDARY_MODELS,
                             doc='online: identify Ŝ with the dither (scheme B, notch-prewhitened '
                                 'RLS); given: Ŝ = model_theta (or load_model), not adapted'),
    'model_n': Param(4, 1, MAX_ORDER, kind=int, unit='samples',
                     doc='AR order n of the secondary-path model; a change re-sizes and resets it'),
    'model_m': Param(4, 1, MAX_ORDER, kind=int, unit='samples',
                     doc='input order m of the secondary-path model; a change re-sizes and resets it'),
    'model_theta': Param([], kind=list, unit='1',
                         doc='secondary-path model [a_1..a_n, b_1..b_m]: the given one, or the '
                             'online estimate\'s start; empty: zeros'),
    'model_delta': Param(1e4, 0.0, math.inf, lo_open=True, unit='1',
                         doc='RLS initial covariance P(−1) = δ·I of the online model'),
    'model_forgetting': Param(1.0, 0.5, 1.0, unit='1',
                              doc='RLS forgetting factor of the online model; a change resets it'),
    'notch_radius': Param(0.99, 0.0, 0.999, unit='1',
                          doc='pole radius ρ of the prewhitening notch at the reference frequency '
                              '(0 = the FIR notch); a change resets the model'),
    'guard_radius': Param(0.999, 0.0, 1.0, lo_open=True, hi_open=True, unit='1',
                          doc='largest pole modulus allowed in the model copy'),
    'dither_amplitude': Param(1.0, 0.0, math.inf, unit='actuation units',
                              doc='amplitude of the internal dither (step without dither)'),
    'dither_distribution': Param('uniform', kind=str, choices=DISTRIBUTIONS,
                                 doc='distribution of the internal dither'),
    'seed': Param(0, 0, math.inf, kind=int, nullable=True, unit='1',
                  doc='seed of the internal dither; None: OS entropy'),
    'u_min': Param(-math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='lower limit of u (< u_max; -inf: none)'),
    'u_max': Param(math.inf, -math.inf, math.inf, finite=False, unit='actuation units',
                   doc='upper limit of u (inf: none)'),
    'y_limit': Y_LIMIT_PARAM,
    'freeze': Param(False, kind=bool,
                    doc='fixed baseline: hold the model θ (an external θ is ignored), the notch '
                        'and W while acting; off resumes adaptation from the held state'),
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
    return q


#: longest lag of the reference-frequency fit (samples): tones down to π/(2·MAX_LAG) rad/sample
#: are fitted at quadrature
_MAX_LAG = 5000


class _ToneFit:
    """The reference's frequency ω̂ (rad/sample) by least squares on
    ``x(k) + x(k−2L) = 2cos(Lω)·x(k−L)`` with forgetting: first L = 1, then the lag L ≈ π/(2ω̂)
    that puts Lω near quadrature, where a noisy x biases the fit least and ω is L times better
    resolved than with L = 1 (at the isolator's 0.045 rad/sample, L = 1 leaves ω̂ ≈ 15 % off with
    a 0.01 reference noise; L = 35 about 0.02 %)."""

    def __init__(self, forgetting: float = _TONE_FORGETTING):
        self.lam = forgetting
        self.hist = DelayLine(2 * _MAX_LAG + 1)
        self.lag = 1
        self.num = self.den = 0.0
        self.count = 0
        self.w = math.nan

    def update(self, x: float) -> None:
        hist = self.hist
        hist.push(x)
        self.count += 1
        L = self.lag
        if self.count <= 2 * L:
            return
        a, b, c = hist.at(0), hist.at(L), hist.at(2 * L)
        self.num = self.lam * self.num + (a + c) * b
        self.den = self.lam * self.den + b * b
        if self.den <= 0.0:
            return
        cl = min(2.0, max(-2.0, self.num / self.den))
        self.w = math.acos(0.5 * cl) / L
        want = min(_MAX_LAG, max(1, int(round(0.5 * math.pi / self.w)))) if self.w > 0 else L
        if self.count > 4 * L + 20 and abs(want - L) > max(1, L // 10):
            self.lag, self.num, self.den = want, 0.0, 0.0     # refit at the better lag

    @property
    def h(self) -> float:
        """2 cos ω̂ (0.0 before a fit: no notch frequency yet)."""
        return 2.0 * math.cos(self.w) if math.isfinite(self.w) else 0.0


def _notch(v: np.ndarray, f: np.ndarray, h: float, rho: float) -> float:
    """One output of the pole-zero notch H = (1 − h q⁻¹ + q⁻²) / (1 − ρh q⁻¹ + ρ² q⁻²):
    ``v`` = [v(k), v(k−1), v(k−2)], ``f`` = [f(k−1), f(k−2)] (its past outputs)."""
    out = v[0] - h * v[1] + v[2]
    if rho > 0.0:
        out += rho * h * f[0] - rho * rho * f[1]
    return float(out)


class FeedforwardFxLMS:
    """Feedforward FxLMS on a measured reference, with an online (dither) or given secondary-path
    model. See the module docstring; parameters and domains are :data:`FEEDFORWARD_SCHEMA`'s
    (ValueError naming the parameter; μ < 2 when normalized, u_min < u_max, len(model_theta) =
    n + m are checked after them).

    Notes
    -----
    ``step(y, x, u_prev=None, dither=None, theta=None)`` at sample k: y(k), the reference x(k),
    u applied at k−1 (not used: the model input is the dither alone), δ(k) (None → the internal
    dither), an external model θ (split form; None → the own). Returns u(k) = c(k) + δ(k) clipped
    to [u_min, u_max]; ``self.c`` is then u − δ.

    *Bad samples*: y or x non-finite, or |y| or |x| > ``y_limit``: u = δ(k) (clipped), c = 0;
    W, θ, P and the notch untouched; counted in ``bad_samples``. The histories go on (a bad y is
    held, a bad x enters the reference as 0), so the sample clock and the dither go on.

    *Freeze* (like the STR's and the PDC's): the model (RLS, guard, an external θ) and the notch
    are held, W is held; the controller keeps acting. Off resumes from the held state.
    """

    def __init__(self, fir_length: int = 16, mu: float = 0.01, normalized: bool = True,
                 adapt_after: int = 0, secondary_model: str = 'online', model_n: int = 4,
                 model_m: int = 4, model_theta=None, model_delta: float = 1e4,
                 model_forgetting: float = 1.0, notch_radius: float = 0.99,
                 guard_radius: float = 0.999, dither_amplitude: float = 1.0,
                 dither_distribution: str = 'uniform', seed: int | None = 0,
                 u_min: float = -math.inf, u_max: float = math.inf, y_limit: float = Y_LIMIT,
                 freeze: bool = False):
        raw = dict(fir_length=fir_length, mu=mu, normalized=normalized, adapt_after=adapt_after,
                   secondary_model=secondary_model, model_n=model_n, model_m=model_m,
                   model_theta=list(model_theta) if model_theta is not None else [],
                   model_delta=model_delta, model_forgetting=model_forgetting,
                   notch_radius=notch_radius, guard_radius=guard_radius,
                   dither_amplitude=dither_amplitude, dither_distribution=dither_distribution,
                   seed=seed, u_min=u_min, u_max=u_max, y_limit=y_limit, freeze=freeze)
        self._raw = raw
        self._p = _validate(raw)
        self._zero_counters()
        self._build_model()
        self._build_fir()
        self._build_dither()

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
        self._tone = _ToneFit()                 # ω̂ of the reference
        self._since_guard = 0
        if p['model_theta']:
            self.rls.theta[:] = np.asarray(p['model_theta'], dtype=np.float64)
            self._guard(self.rls.theta)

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

    def reset(self) -> None:
        """Back to the initial state (θ = model_theta or 0, P = δI, W = 0, histories and
        counters zeroed, the internal dither restarted)."""
        self._zero_counters()
        self._build_model()
        self._build_fir()
        self._build_dither()

    # ------------------------------------------------------------------ properties
    @property
    def params(self) -> dict:
        """The current (validated) settings."""
        return dict(self._p)

    @property
    def n(self) -> int:
        return self._n

    @property
    def m(self) -> int:
        return self._m

    @property
    def y_limit(self) -> float:
        return self._p['y_limit']

    @property
    def freeze(self) -> bool:
        return self._p['freeze']

    @property
    def theta(self) -> np.ndarray:
        """The secondary-path estimate [a_1..a_n, b_1..b_m] (a copy)."""
        return self.rls.theta.copy()

    @property
    def theta_model(self) -> np.ndarray:
        """The guarded coefficients the model copy runs (a copy)."""
        return self._theta_g.copy()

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
    def configure(self, **changes) -> None:
        """Change settings between samples; all validated first (ValueError, nothing changed).
        ``model_n``/``model_m``/``model_forgetting``/``notch_radius`` re-size and reset the model
        (W is rebuilt too: its copy has the model's orders), ``fir_length`` resets W,
        ``model_delta`` resets P (θ kept), ``model_theta`` is loaded, the dither settings rebuild
        the internal dither, ``freeze`` holds or releases (nothing reset); the rest takes effect
        at the next step."""
        unknown = set(changes) - set(self._raw)
        if unknown:
            raise ValueError(f'unknown FxLMS parameter(s): {sorted(unknown)}')
        raw = {**self._raw, **changes}
        if 'model_theta' in changes:
            raw['model_theta'] = list(changes['model_theta'] or [])
        new = _validate(raw)
        old = self._p
        self._raw, self._p = raw, new
        if any(new[k] != old[k] for k in _MODEL_KEYS):
            self._build_model()
            self._build_fir()
        else:
            if new['model_delta'] != old['model_delta']:
                self.rls.delta = new['model_delta']
                self.rls.P = np.asfortranarray(np.eye(self.rls.n) * new['model_delta'])
            if new['fir_length'] != old['fir_length']:
                self._build_fir()
            if new['model_theta'] and new['model_theta'] != old['model_theta']:
                self.load_model(new['model_theta'])
        self._fx.eta, self._fx.normalized = new['mu'], new['normalized']
        if any(new[k] != old[k] for k in ('dither_amplitude', 'dither_distribution', 'seed')):
            self._build_dither()

    # ------------------------------------------------------------------ the guard
    def _guard(self, th: np.ndarray) -> None:
        """Give the model copy ``th`` if its poles are inside ``guard_radius``; project them onto
        it when marginally unstable; keep the last accepted model when far outside."""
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
        if hasattr(self, '_fx'):
            self._fx.set_secondary_path(arx=(self._theta_g, n, self._m))

    # ------------------------------------------------------------------ the sample step
    def _inputs(self, y, x, dither) -> tuple[float, float, float, bool]:
        """δ(k) (checked), y, x as floats and whether the sample is good."""
        lim = self._p['y_limit']
        delta = self._dither.sample() if dither is None else float(dither)
        if not (math.isfinite(delta) and -lim <= delta <= lim):
            delta = 0.0                      # a non-finite or implausible dither: none
            self._cnt['bad_inputs'] += 1
        y, x = float(y), float(x)
        good = math.isfinite(y) and -lim <= y <= lim and math.isfinite(x) and -lim <= x <= lim
        return delta, y, x, good

    def step(self, y: float, x: float, u_prev: float | None = None, dither: float | None = None,
             theta=None) -> float:
        """One sample (see the class notes); returns u(k)."""
        th_ext = None
        if theta is not None:
            th_ext = np.asarray(theta, dtype=np.float64)
            if th_ext.shape != (self._n + self._m,):
                raise ValueError(f'theta must have shape (n+m,) = ({self._n + self._m},), '
                                 f'got {th_ext.shape}')
        if u_prev is not None and not math.isfinite(float(u_prev)):
            self._cnt['bad_inputs'] += 1     # not used (the model input is δ): only counted
        delta, y, x, good = self._inputs(y, x, dither)
        self._k += 1
        if not good:
            self._cnt['bad_samples'] += 1
        self._identify(y, x, good, th_ext)
        u = self._control(y, x if good else 0.0, good, delta)
        self._d_in.push(delta)
        return u

    def _identify(self, y: float, x: float, good: bool, th_ext) -> None:
        """The model half of a sample: the notch frequency from x, the prewhitened regression
        φ(k−1) → H[y](k), the RLS (online, own model) and the pole guard."""
        p = self._p
        frozen = p['freeze']
        self._y_in.push(y if good else self._y_in.last())
        if good and not frozen:
            self._tone.update(x)
        h = self._tone.h
        rho = p['notch_radius']
        self._df.push(_notch(self._d_in.view(3), self._df.view(2), h, rho))   # H[δ](k−1)
        n = self._n
        phi = self._phi
        phi[:n] = self._yf.view(n)
        phi[n:] = self._df.view(self._m)
        target = _notch(self._y_in.view(), self._yf.view(2), h, rho)          # H[y](k)
        own = th_ext is None and p['secondary_model'] == 'online'
        if good and own and not frozen and self._k > _WARMUP:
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

    def _control(self, y: float, x: float, good: bool, delta: float) -> float:
        """The controller half: x̂(k) = Ŝ[x](k), W adapted on e = −y(k), u = W[x](k) + δ(k)."""
        p = self._p
        fx = self._fx
        fx.push_reference(x)
        if good and self._k > p['adapt_after'] and not p['freeze']:
            fx.adapt(-y)
        c = fx.output() if good else 0.0
        if not math.isfinite(c):             # diverged weights: restart W from 0
            c = 0.0
            fx.g[:] = 0.0
            self._cnt['fir_resets'] += 1
        u = c + delta
        if u > p['u_max']:
            u = p['u_max']
            self._cnt['saturated'] += 1
        elif u < p['u_min']:
            u = p['u_min']
            self._cnt['saturated'] += 1
        self.c, self.u, self.dither = u - delta, u, delta
        return u

    # ------------------------------------------------------------------ diagnostics
    def model_at_tone(self) -> tuple[float, float, float]:
        """``(ω̂ rad/sample, |Ŝ(e^{jω̂})|, ∠Ŝ in degrees)`` of the guarded model at the
        reference's fitted frequency; NaNs before a reference was seen."""
        w = self._tone.w
        if not math.isfinite(w):
            return math.nan, math.nan, math.nan
        n, m = self._n, self._m
        zinv = np.exp(-1j * w)
        powers = zinv ** np.arange(1, max(n, m) + 1)
        den = 1.0 - np.dot(self._theta_g[:n], powers[:n])
        if den == 0:
            return w, math.nan, math.nan
        resp = np.dot(self._theta_g[n:], powers[:m]) / den
        return w, float(abs(resp)), float(np.degrees(np.angle(resp)))

    def diagnostics(self) -> dict:
        """Counters: ``samples``, ``bad_samples`` (y or x non-finite or beyond y_limit),
        ``bad_inputs`` (a non-finite or implausible dither replaced by 0, a non-finite u_prev),
        ``saturated``, ``fir_resets`` (non-finite W reset to 0), ``guard_actions``,
        ``guard_checks``, ``guard_reverts``, ``bad_theta`` (non-finite external models),
        ``rls_skipped``, ``rls_resets``; and the model at the reference frequency: ``tone_rad``,
        ``model_gain_at_tone``, ``model_phase_deg_at_tone`` (compare with the plant's
        ``gain_at_tone`` and ``phase_deg_at_tone``)."""
        w, gain, phase = self.model_at_tone()
        out: dict[str, float] = {'samples': self._k, **self._cnt,
                                 'rls_skipped': self.rls.skipped, 'rls_resets': self.rls.resets}
        out.update(tone_rad=w, model_gain_at_tone=gain, model_phase_deg_at_tone=phase)
        return out
