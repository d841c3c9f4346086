"""Two stacked magnetostrictive actuators (Shaw §5, Figure 12) at fs = 2 kHz.

The lower actuator sits on the ground and carries an interface mass; the upper actuator sits on
the interface and carries the top plate. Each actuator rod is a spring–damper whose free
elongation e (µm) is set by its drive: the rod force is k·(Δx − e) + c·Δx'. With x_m the
interface and x_t the top displacement (µm; the equations are linear, so µm can be used
throughout with k in N/m, c in N·s/m, masses in kg)::

    m_mid x_m'' = −k_lo (x_m − e_lo) − c_lo x_m' + k_up (x_t − x_m − e_up) + c_up (x_t' − x_m')
    m_top x_t'' = −k_up (x_t − x_m − e_up) − c_up (x_t' − x_m')
    y = x_t + noise     (µm)

    e_lo = g_lo · H_lo[v_d(t)],   v_d(t) = A sin(2π f t + φ)    (field drive of the lower, V)
    e_up = g_up · H_up[u]                                       (amplifier input of the upper, V)

H is a rate-independent Prandtl–Ishlinskii hysteresis operator with unit major-loop gain,
H[v] = w0·v + Σ w_i·play_{r_i}[v] with w0 = 1 − f_h, w_i = f_h/n, r_i = W·i/n
(``hysteresis=False`` makes H the identity). Both actuators are operated about a magnetic bias
point, so the model describes the bipolar small-signal strain about that point.

u is held over each sample (ZOH), and because H is rate independent, H[u] is held too: the u
path is discretised exactly (matrix exponential). The disturbance field is a continuous
sinusoid: its hysteresis output is evaluated at the mid-points of ``disturbance_substeps``
sub-intervals per sample and held over each (error at 60 Hz < 1e-5 relative with 4 sub-steps).
"""
from __future__ import annotations

import math

import numpy as np

from anc_core import kernels as _K

from .base import LinearModelMixin, Param, Plant

__all__ = ['MagnetostrictivePlant', 'stack_matrices', 'PrandtlIshlinskii']


def stack_matrices(m_mid, m_top, k_lo, k_up, c_lo, c_up):
    """Continuous model x' = A x + B_lo e_lo + B_up e_up, y = C x with x = [x_m, x_m', x_t, x_t']."""
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-(k_lo + k_up) / m_mid, -(c_lo + c_up) / m_mid, k_up / m_mid, c_up / m_mid],
                  [0.0, 0.0, 0.0, 1.0],
                  [k_up / m_top, c_up / m_top, -k_up / m_top, -c_up / m_top]])
    B_lo = np.array([0.0, k_lo / m_mid, 0.0, 0.0])
    B_up = np.array([0.0, -k_up / m_mid, 0.0, k_up / m_top])
    C = np.array([0.0, 0.0, 1.0, 0.0])
    return A, B_lo, B_up, C


class PrandtlIshlinskii:
    """Prandtl–Ishlinskii operator H[v] = w0·v + Σ w_i·play_{r_i}[v] (rate independent).

    Parameters
    ----------
    radii : sequence of float > 0
        Play-operator thresholds r_i (input units).
    weights : sequence of float >= 0
        Play weights w_i (same length as ``radii``).
    w0 : float
        Weight of the linear (zero-threshold) term.

    The play operator is out = max(v − r, min(v + r, out_prev)); all plays start at 0. For a
    symmetric periodic input of amplitude a ≥ r the loop of play r is a parallelogram of area
    4·r·(a − r).
    """

    __slots__ = ('radii', 'weights', 'w0', 'state', 'enabled')

    def __init__(self, radii, weights, w0, enabled=True):
        self.radii = [float(r) for r in radii]
        self.weights = [float(w) for w in weights]
        self.w0 = float(w0)
        self.enabled = bool(enabled)
        self.state = [0.0] * len(self.radii)

    def reset(self):
        self.state = [0.0] * len(self.radii)

    def __call__(self, v: float) -> float:
        if not self.enabled:
            return v
        out = self.w0 * v
        st = self.state
        for i, r in enumerate(self.radii):
            p = st[i]
            lo = v - r
            hi = v + r
            if p < lo:
                p = lo
            elif p > hi:
                p = hi
            st[i] = p
            out += self.weights[i] * p
        return out

    def loop_area(self, a: float) -> float:
        """Area of the steady loop (input, output) for a symmetric input of amplitude a."""
        if not self.enabled:
            return 0.0
        return sum(4.0 * w * r * (a - r) for r, w in zip(self.radii, self.weights, strict=True) if r < a)


class MagnetostrictivePlant(LinearModelMixin, Plant):
    """Two stacked magnetostrictive actuators with hysteresis (paper §5), fs = 2 kHz.

    Parameters (keyword; see docs/plants.md for the choice of the defaults)
    ----------
    m_mid_kg, m_top_kg : float in [1e-3, 1e3]
        Interface and top masses (default 0.5, 1.0 kg).
    k_lower_n_per_m, k_upper_n_per_m : float in (0, 1e12]
        Rod stiffnesses (default 1e7 N/m each, i.e. 10 N/µm).
    c_lower_ns_per_m, c_upper_ns_per_m : float in [0, 1e9]
        Rod damping (default 2200 N·s/m each: modes 333 Hz, ζ = 0.23 and 1075 Hz, ζ = 0.74).
    gain_lower_um_per_v, gain_upper_um_per_v : float in (0, 1e6]
        Static free-strain gains (µm per V of drive, major-loop gain of H); default 4.762
        (calibrated so that the default uncontrolled top moves 34.56 µm peak-to-peak).
    actuator_polarity : {1, -1}
        Sign of the upper (control) actuator's gain (default 1; -1: reversed, the u path's
        phase moves 180°).
    hysteresis : bool
        Prandtl–Ishlinskii hysteresis on both actuator inputs (default True).
    hysteresis_width_v : float in (0, 1e3]
        Largest play threshold W (default 2.0 V).
    hysteresis_fraction : float in [0, 1)
        Share f_h of the play operators in the unit major-loop gain (default 0.4).
    n_play : int in [1, 50]
        Number of play operators (default 4; thresholds W·i/n).
    disturbance_substeps : int in [1, 64]
        Sub-steps per sample for the hysteresis of the continuous disturbance field (default 4).
    disturbance_amplitude : float in [0, 1e9]
        Amplitude of the lower actuator's field drive, V (default 4.0).
    disturbance_frequency_hz : float in [1, 1000)
        Field frequency (default 60 Hz).
    noise_std : float in [0, 1e9]
        Displacement-sensor noise, µm (default 0.02).
    u_min, u_max : float
        Amplifier limits on u, V (default −10, 10).
    seed, steady_start, disturbance_phase, schedule…
        As for every plant (:mod:`anc_plants.base`); schedulable: the masses, stiffnesses,
        damping, gains, actuator_polarity, disturbance_amplitude, disturbance_frequency_hz, noise_std.
    """

    name = 'magnetostrictive'
    dt = 1.0 / 2000.0
    study_samples = 10000
    quick_samples = 2000
    y_unit = 'µm'
    u_unit = 'V'
    PARAMS = {
        'm_mid_kg': Param(0.5, 1e-3, 1e3, unit='kg', doc='interface mass'),
        'm_top_kg': Param(1.0, 1e-3, 1e3, unit='kg', doc='top plate mass'),
        'k_lower_n_per_m': Param(1e7, 0.0, 1e12, lo_open=True, unit='N/m', doc='lower rod stiffness'),
        'k_upper_n_per_m': Param(1e7, 0.0, 1e12, lo_open=True, unit='N/m', doc='upper rod stiffness'),
        'c_lower_ns_per_m': Param(2200.0, 0.0, 1e9, unit='N s/m', doc='lower rod damping'),
        'c_upper_ns_per_m': Param(2200.0, 0.0, 1e9, unit='N s/m', doc='upper rod damping'),
        'gain_lower_um_per_v': Param(4.762, 0.0, 1e6, lo_open=True, unit='µm/V',
                                     doc='free-strain gain of the lower actuator'),
        'gain_upper_um_per_v': Param(4.762, 0.0, 1e6, lo_open=True, unit='µm/V',
                                     doc='free-strain gain of the upper actuator'),
        'actuator_polarity': Param(1.0, kind=float, choices=(1.0, -1.0), unit='1',
                                   doc='sign of the actuator path: 1 as wired, -1 with '
                                       'the upper actuator drive reversed (a polarity flip: 180 '
                                       'degrees at every frequency)'),
        'hysteresis': Param(True, kind=bool, schedulable=False, doc='Prandtl–Ishlinskii hysteresis on'),
        'hysteresis_width_v': Param(2.0, 0.0, 1e3, lo_open=True, unit='V', schedulable=False,
                                    doc='largest play threshold'),
        'hysteresis_fraction': Param(0.4, 0.0, 1.0, hi_open=True, unit='1', schedulable=False,
                                     doc='share of the play operators in the major-loop gain'),
        'n_play': Param(4, 1, 50, kind=int, unit='1', schedulable=False, doc='number of play operators'),
        'disturbance_substeps': Param(4, 1, 64, kind=int, unit='1', schedulable=False,
                                      doc='sub-steps per sample for the disturbance hysteresis'),
    }
    #: closed lower bound of disturbance_frequency_hz (Hz; the steady-start warm-up is one period)
    FREQ_MIN = 1.0
    COMMON_DEFAULTS = {'disturbance_amplitude': 4.0, 'disturbance_frequency_hz': 60.0,
                       'noise_std': 0.02, 'u_min': -10.0, 'u_max': 10.0}
    UNITS = {'disturbance_amplitude': 'V', 'disturbance_frequency_hz': 'Hz', 'noise_std': 'µm',
             'u_min': 'V', 'u_max': 'V'}

    #: warm-up before k = 0 when ``steady_start`` (whole disturbance periods, at least this long)
    WARMUP_S = 0.1

    def _make_pi(self) -> PrandtlIshlinskii:
        p = self.params
        n = p['n_play']
        fh = p['hysteresis_fraction']
        radii = [p['hysteresis_width_v'] * (i + 1) / n for i in range(n)]
        return PrandtlIshlinskii(radii, [fh / n] * n, 1.0 - fh, enabled=p['hysteresis'])

    def continuous_model(self):
        """(A, B_lo, B_up, C) of the linear stack (inputs: free elongations, µm)."""
        p = self.params
        return stack_matrices(p['m_mid_kg'], p['m_top_kg'], p['k_lower_n_per_m'], p['k_upper_n_per_m'],
                              p['c_lower_ns_per_m'], p['c_upper_ns_per_m'])

    def modes(self):
        """(frequencies in Hz, damping ratios) of the stack's two modes, ascending."""
        A = self.continuous_model()[0]
        lam = np.linalg.eigvals(A)
        lam = lam[lam.imag >= 0]
        wn = np.abs(lam)
        order = np.argsort(wn)
        return wn[order] / (2 * math.pi), (-lam.real / wn)[order]

    def _build(self) -> None:
        p = self.params
        A, B_lo, B_up, C = self.continuous_model()
        dt = self.dt
        M = np.zeros((6, 6))
        M[:4, :4] = A
        M[:4, 4] = B_up * p['gain_upper_um_per_v']
        if p['actuator_polarity'] != 1.0:       # the upper actuator's gain sign
            M[:4, 4] *= p['actuator_polarity']
        M[:4, 5] = B_lo * p['gain_lower_um_per_v']
        E = self._expm(M * dt)
        Phi = E[:4, :4]
        self._Au = Phi
        self._Bu = E[:4, 4].copy()
        self._Cu = C.copy()
        ns = p['disturbance_substeps']
        Es = self._expm(M * (dt / ns))
        phi_s, gam_s = Es[:4, :4], Es[:4, 5]
        G = np.empty((4, ns))
        v = gam_s.copy()
        for j in range(ns - 1, -1, -1):       # column j: Φ_s^(ns−1−j) Γ_s
            G[:, j] = v
            v = phi_s @ v
        self._PhiT = np.ascontiguousarray(Phi.T)
        self._HT = np.ascontiguousarray(np.hstack((Phi, G)).T)   # [Φ G]ᵀ: the disturbance path
        self._ns = ns
        self._wsub = 2 * math.pi * p['disturbance_frequency_hz'] * dt / ns
        self._amp = p['disturbance_amplitude']
        self._c = C

    def _reset_state(self) -> None:
        pi = self._make_pi()
        self._pi = (np.array(pi.radii), np.array(pi.weights), pi.w0, pi.enabled)
        self._stu = np.zeros(len(pi.radii))      # the plays of H_up (u) and H_lo (disturbance)
        self._std = np.zeros(len(pi.radii))
        self._xu = np.zeros(4)
        self._xd = np.zeros(4)
        self._ebuf = np.zeros(self._ns)
        self._tone = 1.0
        self._theta = self.params['disturbance_phase']
        _K.ready()                              # kernels loaded before the first sample
        if self.params['steady_start']:
            f = self.params['disturbance_frequency_hz']
            periods = math.ceil(self.WARMUP_S * f)
            n_warm = math.ceil(periods / (f * self.dt))
            # start at t0 = −n_warm·dt: phase φ − ω n_warm dt, then run the disturbance path to k = 0
            self._theta -= 2 * math.pi * f * n_warm * self.dt
            for _ in range(n_warm):
                self._step_paths(0.0, False, self._amp, 0.0)
            self._theta = self.params['disturbance_phase']
        self.d = float(self._c @ self._xd)

    def _step_paths(self, u: float, u_path: bool, amp: float, s: float) -> tuple[float, float]:
        """One sample of both paths (only the disturbance's without ``u_path``) in one kernel
        call, the field drive amp·sin(θ) + s over the sample's sub-steps."""
        r, w, w0, on = self._pi
        yu, d, self._theta = _K.stack_advance(self._PhiT, self._HT, self._Bu, self._xu, self._xd,
                                              self._ebuf, u, u_path, self._theta, self._wsub, amp,
                                              s, r, w, w0, self._stu, self._std, on, 2)
        return yu, d

    def _tone_off(self) -> None:
        self._tone = 0.0

    def _advance(self, u: float) -> tuple[float, float]:
        # with a scenario's source the drive is tone·A sin(θ) + s(k), s held over the sample
        # (the tone factor is 0 once a source replaced it)
        if self._src_on:
            return self._step_paths(u, True, self._amp * self._tone, self.source)
        return self._step_paths(u, True, self._amp, 0.0)

    def hysteresis_operator(self) -> PrandtlIshlinskii:
        """A fresh hysteresis operator with the current settings (for analysis)."""
        return self._make_pi()
