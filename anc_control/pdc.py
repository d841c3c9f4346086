"""Widrow–Walach plant disturbance canceler (PDC), paper §3, Figures 2–5.

Blocks (all per sample, no allocation in the hot path beyond the RLS update):

* **plant model** — ARMAX ``ŷ(k) = Σ_{i=1..n} a_i ŷ(k−i) + Σ_{j=1..m} b_j w(k−j)`` with the STR's
  n, m, tuned by RLS (eqs 4–5). Which input ``w`` it regresses on is the *dithering scheme*:
  A — the total plant input u; B — the dither δ only; C — the dither δ, with the response of an
  extra model copy driven by the controller output c removed from the modelling error.
  Which signal feeds the AR part is the ``regressor`` option (see *Notes*).
* **model copies** — output-error filters with the *guarded* coefficients (see ``guard_radius``):
  the copy driven by u gives the disturbance estimate ``d̂(k) = y(k) − P̂[u](k)``; the copy driven
  by d̂ gives the filtered-x signal; scheme C adds the copy driven by c; offline tuning adds the
  copy driven by the second dither.
* **controller** — FIR filter of length ℓ, input x = d̂, output c(k); u(k) = c(k) + δ(k).
  Online (Figures 3–5): filtered-x LMS (13)–(16), ``g_j ← g_j − η·y(k)·x̄(k−j)`` with
  ``x̄ = P̂[x]``. Offline (Figure 2): a second dither δ₂ (internal, seeded) through a model copy
  gives s = P̂[δ₂]; an FIR Q is learned by direct LMS as the delayed inverse model,
  ``Q[s](k) ≈ δ₂(k − Δ)``, and copied into the loop as ``c = −Q[d̂]``.

Sign and time conventions: at step k the controller knows y(k), u(k−1) (``u_prev``) and δ(k);
every model copy's output at k uses its input up to k−1 (the plant's one-sample delay), so
``x̄(k) = P̂[x](k)`` is exactly ∂y(k)/∂g_0 under the model.
"""
from __future__ import annotations

import math

import numpy as np

from anc_control.estimators import RLS
from anc_control.pdc_model import ModelCopy, Ring, stabilise

__all__ = ['PlantDisturbanceCanceler', 'TUNINGS', 'SCHEMES', 'REGRESSORS']

TUNINGS = ('offline', 'online')
SCHEMES = ('A', 'B', 'C')
REGRESSORS = ('prewhitened', 'steiglitz_mcbride', 'prewhitened_oe', 'equation_error', 'output_error')

_ORDER_KEYS = ('n', 'm')
_FIR_KEYS = ('fir_length',)


def _int_ge(name, value, lo):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < lo:
        raise ValueError(f'{name} must be an integer >= {lo}, got {value!r}')
    return int(value)


def _float_in(name, value, lo, hi, lo_open=True, hi_open=True):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number in {"(" if lo_open else "["}{lo}, {hi}'
                         f'{")" if hi_open else "]"}, got {value!r}') from None
    ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok or math.isnan(v):
        raise ValueError(f'{name} must be in {"(" if lo_open else "["}{lo}, {hi}'
                         f'{")" if hi_open else "]"}, got {value!r}')
    return v


def _choice(name, value, choices):
    if value not in choices:
        raise ValueError(f'{name} must be one of {choices}, got {value!r}')
    return value


def _validate(p: dict) -> dict:
    """Check a full parameter set; returns the normalised copy. ValueError names the parameter."""
    q = dict(p)
    q['n'] = _int_ge('n', p['n'], 1)
    q['m'] = _int_ge('m', p['m'], 1)
    q['fir_length'] = _int_ge('fir_length', p['fir_length'], 1)
    q['tuning'] = _choice('tuning', p['tuning'], TUNINGS)
    q['scheme'] = _choice('scheme', p['scheme'], SCHEMES)
    q['regressor'] = _choice('regressor', p['regressor'], REGRESSORS)
    q['normalized'] = bool(p['normalized'])
    if q['normalized']:
        q['eta'] = _float_in('eta', p['eta'], 0.0, 2.0)
    else:
        q['eta'] = _float_in('eta', p['eta'], 0.0, math.inf)
    q['delta'] = _float_in('delta', p['delta'], 0.0, math.inf)
    q['forgetting'] = _float_in('forgetting', p['forgetting'], 0.0, 1.0, hi_open=False)
    q['dither_amplitude'] = _float_in('dither_amplitude', p['dither_amplitude'], 0.0, math.inf,
                                      lo_open=False)
    q['dither_distribution'] = _choice('dither_distribution', p['dither_distribution'],
                                       ('uniform', 'gaussian'))
    q['inverse_normalized'] = bool(p['inverse_normalized'])
    q['loop_gain'] = _float_in('loop_gain', p['loop_gain'], 0.0, 1.0, hi_open=False)
    q['mu_inverse'] = _float_in('mu_inverse', p['mu_inverse'], 0.0,
                                2.0 if q['inverse_normalized'] else math.inf)
    q['modelling_delay'] = _int_ge('modelling_delay', p['modelling_delay'], 1)
    if q['modelling_delay'] > q['fir_length']:
        raise ValueError(f"modelling_delay must be in [1, fir_length={q['fir_length']}], "
                         f"got {p['modelling_delay']!r}")
    q['dither2_amplitude'] = _float_in('dither2_amplitude', p['dither2_amplitude'], 0.0, math.inf)
    q['guard_radius'] = _float_in('guard_radius', p['guard_radius'], 0.0, 1.0)
    q['noise_order'] = _int_ge('noise_order', p['noise_order'], 1)
    q['noise_forgetting'] = _float_in('noise_forgetting', p['noise_forgetting'], 0.0, 1.0,
                                      hi_open=False)
    if p['guard_every'] is None:
        q['guard_every'] = max(10, 2 * q['n'])
    else:
        q['guard_every'] = _int_ge('guard_every', p['guard_every'], 1)
    for name in ('u_min', 'u_max'):
        v = float(p[name])
        if math.isnan(v):
            raise ValueError(f'{name} must be a number (±inf allowed), got {p[name]!r}')
        q[name] = v
    if not q['u_min'] < q['u_max']:
        raise ValueError(f"u_min must be < u_max, got u_min={p['u_min']!r}, u_max={p['u_max']!r}")
    if p['seed'] is not None:
        q['seed'] = _int_ge('seed', p['seed'], 0)
    return q


class PlantDisturbanceCanceler:
    """Adaptive plant disturbance canceler (Widrow–Walach), offline or online tuned, scheme A/B/C.

    Parameters
    ----------
    n, m : int
        Orders of the ARMAX plant model (AR, input), ≥ 1 — the paper uses the STR's orders.
    fir_length : int
        Controller FIR length ℓ ≥ 1 (also the length of the offline inverse model Q).
    tuning : {'online', 'offline'}
        'online' — filtered-x LMS (Figures 3–5); 'offline' — direct-LMS delayed inverse model
        trained on a second dither and copied into the loop (Figure 2).
    scheme : {'A', 'B', 'C'}
        Dithering scheme of the plant modelling (model input u; δ; δ with the c-copy removed).
    eta : float
        FxLMS learning rate η of eq. (15), in (0, ∞) (units 1/y² per step; (0, 2) when
        ``normalized``). Default 1e-4 (isolator sweep, ``docs/sweep``).
    dither_amplitude : float
        Amplitude ≥ 0 of the internal dither used when :meth:`step` is called without
        ``dither`` (U(±a) or N(0, a²), see ``dither_distribution``), actuation units.
    seed : int or None
        Seed ≥ 0 of the internal dither (and, + 1, of the offline second dither).
    u_min, u_max : float
        Actuation limits (u_min < u_max; ±inf = none); u(k) is clipped to them.
    delta : float
        RLS initial covariance P(−1) = δ·I, 0 < δ < ∞.
    forgetting : float
        RLS forgetting factor λ ∈ (0, 1] (1 = the paper).
    regressor : {'equation_error', 'output_error'}
        What feeds the AR part of the RLS regressor: the measured modelling signal (y, or
        y − P̂[c] in scheme C) — equation error, the default — or the model's own output
        (pseudo-linear output error). See *Notes*.
    normalized : bool
        Extension, off by default: normalised FxLMS, step η/(ε + ‖x̄‖²).
    mu_inverse : float
        Offline tuning: direct-LMS step size of the inverse model Q, in (0, ∞).
    modelling_delay : int
        Offline tuning: modelling delay Δ of the delayed inverse, 1 ≤ Δ ≤ ℓ samples.
    dither2_amplitude : float
        Offline tuning: amplitude of the second (internal, uniform) dither, > 0.
    guard_radius : float
        Stability guard: largest pole modulus allowed in the model copies, 0 < r < 1.
    guard_every : int or None
        Check the model's poles every this many samples (None → max(10, 2n)); between checks
        the copies keep the last checked (stable) coefficients.

    Notes
    -----
    *Which signal feeds the AR part.* With the equation-error regressor the AR part sees the
    measured output, so it can *absorb* a sinusoidal disturbance (the model grows a pole–zero
    pair on the unit circle at the disturbance frequency): the identification's effective SNR is
    high and the model converges in a few hundred samples, but the raw estimate has marginal
    poles, and an output-error copy of it diverges — hence the guard. The output-error
    (pseudo-linear) regressor sees the disturbance as noise (≈ −32 dB SNR on the isolator with a
    U(±1) dither) and converges far more slowly. ``docs/sweep/README.md`` has the comparison.

    *Non-finite y.* The sample is counted (``bad_samples``), θ, P and all weights are left
    untouched, the disturbance estimate of that sample is taken as 0, and the output is the safe
    value c = 0, u = δ(k) (the dither alone, clipped), so the identification excitation and the
    sample clock go on.
    """

    def __init__(self, n: int = 11, m: int = 11, fir_length: int = 150, tuning: str = 'online',
                 scheme: str = 'B', eta: float = 1e-4, dither_amplitude: float = 1.0,
                 seed: int | None = 0, u_min: float = -math.inf, u_max: float = math.inf,
                 delta: float = 1e4, forgetting: float = 1.0,
                 regressor: str = 'prewhitened', normalized: bool = False,
                 mu_inverse: float = 0.05, modelling_delay: int = 2,
                 dither2_amplitude: float = 1.0, guard_radius: float = 0.999,
                 guard_every: int | None = None, dither_distribution: str = 'uniform',
                 noise_order: int = 2, noise_forgetting: float = 0.999,
                 inverse_normalized: bool = False, loop_gain: float = 1.0):
        raw = dict(n=n, m=m, fir_length=fir_length, tuning=tuning, scheme=scheme, eta=eta,
                   dither_amplitude=dither_amplitude, seed=seed, u_min=u_min, u_max=u_max,
                   delta=delta, forgetting=forgetting, regressor=regressor, normalized=normalized,
                   mu_inverse=mu_inverse, modelling_delay=modelling_delay,
                   dither2_amplitude=dither2_amplitude, guard_radius=guard_radius,
                   guard_every=guard_every, dither_distribution=dither_distribution,
                   noise_order=noise_order, noise_forgetting=noise_forgetting,
                   inverse_normalized=inverse_normalized, loop_gain=loop_gain)
        self._raw = raw
        self._p = _validate(raw)
        self._build_model()
        self._build_fir()
        self._build_dither()
        self._zero_counters()

    # ------------------------------------------------------------------ construction / reset
    def _build_model(self) -> None:
        p = self._p
        n, m, ell = p['n'], p['m'], p['fir_length']
        self._n, self._m = n, m
        self.rls = RLS(n + m, delta=p['delta'], forgetting=p['forgetting'])
        self._a = np.zeros(n)          # guarded AR coefficients used by every copy
        self._b = np.zeros(m)          # guarded input coefficients
        self._phi = np.zeros(n + m)
        # input histories (newest first)
        nq = p['noise_order']
        self._u_in = Ring(max(m, nq + 1))
        self._d_in = Ring(max(m, nq + 1))  # dither δ
        self._c_in = Ring(m)           # controller output c
        self._q_in = Ring(m)           # second dither δ₂ (offline)
        self._z_hist = Ring(max(n, nq))  # measured modelling signal (equation error AR part)
        self._zf = Ring(max(n, nq))    # prewhitened modelling signal
        self._wf = Ring(max(m, nq))    # prewhitened model input
        self._v_hist = Ring(nq)        # modelling residual (noise-model regressor)
        self._nm = RLS(nq, delta=p['delta'], forgetting=p['noise_forgetting'])
        self._x = Ring(max(ell, m))    # controller input x = d̂
        keep = ell
        self._cp_u = ModelCopy(n, m, self._a, self._b, self._u_in, keep=nq + 1)
        self._cp_d = ModelCopy(n, m, self._a, self._b, self._d_in, keep=nq + 1)
        self._yf = Ring(max(n, nq))    # prewhitened model-copy output (output-error AR part)
        self._zff = Ring(n)            # Steiglitz–McBride: prewhitened then 1/Â filtered
        self._wff = Ring(max(n, m))
        self._cp_c = ModelCopy(n, m, self._a, self._b, self._c_in)
        self._cp_x = ModelCopy(n, m, self._a, self._b, self._x, keep=keep)
        self._cp_s = ModelCopy(n, m, self._a, self._b, self._q_in, keep=keep)
        self._guard_count = 0
        self._max_radius = 0.0

    def _build_fir(self) -> None:
        ell = self._p['fir_length']
        self._ell = ell
        self.g = np.zeros(ell)         # online FIR weights: c = g·x
        self.q = np.zeros(ell)         # offline inverse model: c = −q·x
        self._dq_hist = Ring(ell + 1)  # δ₂ history for the delayed target
        if self._x.L < max(ell, self._m):
            self._x = Ring(max(ell, self._m))
            self._cp_x = ModelCopy(self._n, self._m, self._a, self._b, self._x, keep=ell)
        elif self._cp_x.out.L < ell:
            self._cp_x = ModelCopy(self._n, self._m, self._a, self._b, self._x, keep=ell)
        if self._cp_s.out.L < ell:
            self._cp_s = ModelCopy(self._n, self._m, self._a, self._b, self._q_in, keep=ell)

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
        self._last_delta = 0.0
        self._k = 0
        self._bad = 0
        self._sat = 0
        self._fir_resets = 0
        self._guard_count = 0
        self._guard_checks = 0
        self._max_radius = 0.0

    def reset(self) -> None:
        """Back to the initial state: θ = 0, P = δI, zero weights and histories, counters 0,
        internal dithers restarted."""
        self._build_model()
        self._build_fir()
        self._build_dither()
        self._zero_counters()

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
        """The FIR controller weights in the loop (c = weights·[x(k)…x(k−ℓ+1)])."""
        return (-self.q if self._p['tuning'] == 'offline' else self.g).copy()

    def diagnostics(self) -> dict:
        """Counters: ``samples``, ``bad_samples`` (non-finite y), ``saturated`` (u clipped),
        ``guard_actions`` (model copies' poles projected), ``guard_checks``,
        ``max_pole_radius`` (of the raw estimate at the last check), ``fir_resets`` (non-finite
        weights reset to 0), ``rls_skipped``, ``rls_windup``."""
        return {
            'samples': self._k,
            'bad_samples': self._bad,
            'saturated': self._sat,
            'guard_actions': self._guard_count,
            'guard_checks': self._guard_checks,
            'max_pole_radius': self._max_radius,
            'fir_resets': self._fir_resets,
            'rls_skipped': self.rls.skipped,
            'rls_windup': self.rls.windup_events,
        }

    # ------------------------------------------------------------------ live retuning
    def configure(self, **changes) -> None:
        """Change settings between samples (the node's live parameters).

        All changes are validated together first; on error nothing changes (ValueError names
        the parameter). A change of ``n`` or ``m`` re-sizes and resets the plant model (RLS,
        copies); ``fir_length`` re-sizes and resets the controller filters; ``delta`` resets the
        covariance to δI (θ kept); ``dither_amplitude``/``dither_distribution``/``seed`` rebuild
        the internal dither; everything else (``scheme``, ``eta``, ``tuning``, limits, …) takes
        effect at the next step. Switching offline → online starts the FxLMS weights from the
        offline controller.
        """
        unknown = set(changes) - set(self._raw)
        if unknown:
            raise ValueError(f'unknown PDC parameter(s): {sorted(unknown)}')
        raw = dict(self._raw)
        raw.update(changes)
        new = _validate(raw)
        old = self._p
        self._raw, self._p = raw, new
        if any(new[k] != old[k] for k in _ORDER_KEYS) or new['forgetting'] != old['forgetting']:
            self._build_model()
            self._build_fir()
        elif new['delta'] != old['delta']:
            self.rls.delta = new['delta']
            self.rls.P = np.asfortranarray(np.eye(self.rls.n) * new['delta'])
        if new['fir_length'] != old['fir_length']:
            self._build_fir()
        if any(new[k] != old[k] for k in ('dither_amplitude', 'dither_distribution', 'seed')):
            self._build_dither()
        if old['tuning'] == 'offline' and new['tuning'] == 'online' and self.g.size == self.q.size:
            self.g[:] = -self.q

    # ------------------------------------------------------------------ the guard
    def _guard(self) -> None:
        n = self._n
        th = self.rls.theta
        self._guard_checks += 1
        if not np.isfinite(th).all():
            self._guard_count += 1
            return
        a_new, changed, rmax = stabilise(th[:n], self._p['guard_radius'])
        self._max_radius = rmax
        if changed:
            self._guard_count += 1
        self._a[:] = a_new
        self._b[:] = th[n:]

    # ------------------------------------------------------------------ the sample step
    def step(self, y: float, u_prev: float | None = None, dither: float | None = None) -> float:
        """One sample: y = y(k), ``u_prev`` = u applied at k−1 (None → own last output),
        ``dither`` = δ(k) (None → internal generator). Returns u(k) = c(k) + δ(k), clipped to
        [u_min, u_max]; ``self.c`` is c(k)."""
        p = self._p
        n, m, ell = self._n, self._m, self._ell
        delta_k = self._dither.sample() if dither is None else float(dither)
        u_last = self.u if u_prev is None else float(u_prev)
        if not math.isfinite(u_last):
            u_last = self.u
        # ---- histories up to k−1 (δ, c, x pushed at the end of the previous step)
        self._u_in.push(u_last)
        y = float(y)
        good = math.isfinite(y)
        scheme = p['scheme']
        # ---- regressor φ(k−1) (before the copies advance)
        phi = self._phi
        w_in = self._u_in if scheme == 'A' else self._d_in
        reg = p['regressor']
        pw = reg in ('prewhitened', 'prewhitened_oe', 'steiglitz_mcbride')
        sm = reg == 'steiglitz_mcbride'
        if pw:
            # both sides filtered by the disturbance's noise model H = 1 − Σ h_i q^−i
            h = self._nm.theta
            nq = h.size
            wv = w_in.view(nq + 1)
            self._wf.push(wv[0] - float(np.dot(h, wv[1:])))
            if sm:      # and by 1/Â (the guarded model's AR part): output-error weighting
                self._wff.push(self._wf.last() + float(np.dot(self._a, self._wff.view(n))))
                phi[:n] = self._zff.view(n)
                phi[n:] = self._wff.view(m)
            else:
                phi[:n] = (self._zf if reg == 'prewhitened' else self._yf).view(n)
                phi[n:] = self._wf.view(m)
        elif reg == 'equation_error':
            phi[:n] = self._z_hist.view(n)
            phi[n:] = w_in.view(m)
        else:
            phi[:n] = (self._cp_u if scheme == 'A' else self._cp_d).out.view(n)
            phi[n:] = w_in.view(m)
        # ---- model copies at k (inputs up to k−1)
        yu = self._cp_u.output()
        yc = self._cp_c.output() if scheme == 'C' else 0.0
        yw = self._cp_d.output() if scheme != 'A' else yu
        # modelling signal: y, minus the c-copy's response in scheme C; held when y is bad
        z = (y - yc) if good else self._z_hist.last()
        # ---- identification (RLS)
        if pw:
            target = z - float(np.dot(self._nm.theta, self._z_hist.view(self._nm.n)))
            zf = target
            if sm:
                target = zf + float(np.dot(self._a, self._zff.view(n)))
        else:
            target = z
        if good:
            try:
                self.rls.update(phi, target)
                if pw:
                    v = z - yw         # the modelling residual: disturbance (+ controlled) response
                    self._nm.update(self._v_hist.view(self._nm.n), v)
                    self._v_hist.push(v)
            except ValueError:
                self.rls.skipped += 1
        else:
            self._bad += 1
        if pw:
            self._zf.push(zf)
            if sm:
                self._zff.push(target)
            ow = (self._cp_u if scheme == 'A' else self._cp_d).out.view(self._nm.n + 1)
            self._yf.push(ow[0] - float(np.dot(self._nm.theta, ow[1:])))
        self._z_hist.push(z)
        self._k += 1
        if self._k % p['guard_every'] == 0:
            self._guard()
        # ---- disturbance estimate, controller input
        x_k = (y - yu) if good else 0.0
        self.d_hat = x_k
        online = p['tuning'] == 'online'
        if online:
            xbar = self._cp_x.output()     # x̄(k) = P̂[x](k), x up to k−1
            if good:
                xv = self._cp_x.out.view(ell)
                if p['normalized']:
                    mu = p['eta'] / (1e-12 + float(np.dot(xv, xv)))
                else:
                    mu = p['eta']
                self.g -= (mu * y) * xv
                if not math.isfinite(self.g[0]) or not math.isfinite(xbar):
                    self.g[:] = 0.0
                    self._fir_resets += 1
        else:
            # second dither through a model copy, direct LMS towards δ₂(k − Δ)
            s_k = self._cp_s.output()
            sv = self._cp_s.out.view(ell)
            target = self._dq_hist.buf[self._dq_hist.i + p['modelling_delay'] - 1]
            err = target - float(np.dot(self.q, sv))
            if p['inverse_normalized']:
                self.q += (p['mu_inverse'] * err / (1e-12 + float(np.dot(sv, sv)))) * sv
            else:
                self.q += (p['mu_inverse'] * err) * sv
            if not (math.isfinite(err) and math.isfinite(s_k)):
                self.q[:] = 0.0
                self._fir_resets += 1
            d2 = p['dither2_amplitude'] * (2.0 * self._rng2.random() - 1.0)
            self._q_in.push(d2)
            self._dq_hist.push(d2)
        self._x.push(x_k)
        xv = self._x.view(ell)
        if not good:
            c = 0.0
        elif online:
            c = float(np.dot(self.g, xv))
        else:
            c = -p['loop_gain'] * float(np.dot(self.q, xv))
        if not math.isfinite(c):
            c = 0.0
        u = c + delta_k
        if u > p['u_max']:
            u = p['u_max']
            self._sat += 1
        elif u < p['u_min']:
            u = p['u_min']
            self._sat += 1
        c = u - delta_k                 # the controller's share of what is sent
        self.c, self.u = c, u
        self._d_in.push(delta_k)
        self._c_in.push(c)
        self._last_delta = delta_k
        return u
