"""1-D acoustic duct with primary and secondary loudspeakers and a microphone (Shaw §6, Fig. 15).

Digital-waveguide model at fs = 3 kHz. Plane waves travel c/fs = 0.1143 m per sample (c = 343
m/s), so a duct of ``n_sections`` = N sections is L = N·c/fs long and every position is a node
i = 0..N of that grid (integer delays, no fractional-delay interpolation). The pressure at node
i is p_i = r_i + l_i (right- and left-going waves). Per sample::

    r_i(k+1) = g·r_{i−1}(k)  (i ≥ 1),          l_i(k+1) = g·l_{i+1}(k)  (i ≤ N−1)
    r_0(k+1) = R_0·l_0(k+1),                   l_N(k+1) = R_N·r_N(k+1)
    a source at node s adds e(k+1)/2 to r_s and to l_s (a point source radiates both ways)

with the propagation loss g = 10^(−α·Δx/20) per section and the end reflection coefficients
R_0 (``reflection_start``, the closed end behind the primary speaker) and R_N
(``reflection_end``, the far end). The duct's modes are where R_0 R_N g^{2N} e^{−jω·2N/fs} is
real and positive: for R_0 > 0 > R_N, f_n = (2n−1)·c/(4L); for R_0, R_N > 0, f_n = n·c/(2L).

Loudspeakers (electro-acoustic mass–spring–damper; drive voltage → injected pressure)::

    G_spk(s) = K · (ω_s/Q) s / (s² + (ω_s/Q) s + ω_s²)          (K = peak gain, Pa/V, at f_s)

The secondary speaker is driven by u through the DAC (zero-order hold) and a Butterworth
low-pass (cut-off ``lowpass_cutoff_hz`` = 300 Hz, ``lowpass_order`` 1 by default, or 2); the
continuous chain
ZOH → low-pass → speaker is discretised exactly and its output sampled at the sample instants.
The primary speaker is driven by the tone A·sin(2π·120 t + φ) (V), integrated exactly (harmonic
oscillator state). The microphone gives y = S_mic·p_mic (V).

The reference ``x`` (``plant/x``) is an upstream microphone at ``reference_node`` (between the
speakers by default): x = S_ref·p_ref + noise (V). By superposition p_ref has a part from the
primary speaker (the disturbance path's waveguide state) and, with ``reference_feedback`` on, a
part from the secondary speaker (the u path's waveguide state): the acoustic feedback of a
feedforward controller, x = x_p + F[u]. The reference's noise is a stream of its own (as for
every plant), so y and d are the same with any reference setting. ``reference_sensor:
tachometer`` gives the other plants' tachometer sine instead.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from .base import LinearPlant, Param

__all__ = ['DuctPlant', 'SOUND_SPEED', 'waveguide_matrix', 'REFERENCE_SENSORS']

SOUND_SPEED = 343.0  # m/s (air at 20 °C)

#: the duct's reference sensors: an upstream microphone (default) or the tachometer sine
REFERENCE_SENSORS = ('microphone', 'tachometer')


def waveguide_matrix(n: int, r0: float, rn: float, g: float, rho: float = 1.0) -> np.ndarray:
    """Transition matrix of the waveguide state [r_0..r_N, l_0..l_N] (size 2N+2).

    ``rho`` = c / 343 m/s: the sections a wave travels per sample (the grid is fixed at 343 m/s).
    1: integer delays (exact). Otherwise the wave arriving at node i comes from the fractional
    position i − rho, linearly interpolated between the two nearest nodes (behind an end, the
    image of the reflected wave: r_−1 = R_0·l_1, l_N+1 = R_N·r_N−1). The linear interpolation
    is a slight low-pass: with rho = 1.03 it damps 120 Hz by 0.008 dB per sample of travel.
    """
    size = 2 * (n + 1)
    W = np.zeros((size, size))
    R = lambda i: i          # noqa: E731  index of r_i
    L = lambda i: n + 1 + i  # noqa: E731  index of l_i
    if rho == 1.0:
        for i in range(1, n + 1):
            W[R(i), R(i - 1)] = g
        for i in range(0, n):
            W[L(i), L(i + 1)] = g
        W[R(0), L(1)] = r0 * g
        W[L(n), R(n - 1)] = rn * g
        return W
    # the arrival at node i from position i − rho: weights (w_near, w_far) of the nodes i − 1 and
    # (rho > 1) i − 2, or (rho < 1) i − 1 and i
    if rho > 1.0:
        eps = rho - 1.0
        near, far, step_far = g * (1.0 - eps), g * eps, 2
    else:
        near, far, step_far = g * rho, g * (1.0 - rho), 0
    for i in range(1, n + 1):
        W[R(i), R(i - 1)] += near
        j = i - step_far
        if j >= 0:
            W[R(i), R(j)] += far
        else:                   # behind the end: the image of l_1
            W[R(i), L(1)] += far * r0
    for i in range(0, n):
        W[L(i), L(i + 1)] += near
        j = i + step_far
        if j <= n:
            W[L(i), L(j)] += far
        else:
            W[L(i), R(n - 1)] += far * rn
    W[R(0)] = r0 * W[L(0)]
    W[L(n)] = rn * W[R(n)]
    return W


def _speaker(fs_hz: float, q: float, k: float):
    """State space (A, B, C) of K·(ω/Q)s/(s² + (ω/Q)s + ω²)."""
    w = 2 * math.pi * fs_hz
    A = np.array([[0.0, 1.0], [-w * w, -w / q]])
    B = np.array([0.0, 1.0])
    C = np.array([0.0, k * w / q])
    return A, B, C


def _butter(fc_hz: float, order: int):
    """State space (A, B, C) of the analog Butterworth low-pass of order 1 (ω/(s + ω)) or 2
    (ω²/(s² + √2 ω s + ω²)), as 2-state systems (order 1: the second state is unused)."""
    w = 2 * math.pi * fc_hz
    if order == 1:
        A = np.array([[-w, 0.0], [0.0, -1.0]])
        B = np.array([1.0, 0.0])
        C = np.array([w, 0.0])
        return A, B, C
    A = np.array([[0.0, 1.0], [-w * w, -math.sqrt(2.0) * w]])
    B = np.array([0.0, 1.0])
    C = np.array([w * w, 0.0])
    return A, B, C


class DuctPlant(LinearPlant):
    """1-D acoustic duct, digital waveguide at fs = 3 kHz (paper §6).

    Parameters (keyword; see docs/plants.md)
    ----------
    n_sections : int in [4, 400]
        Duct length in sections of c/fs = 0.1143 m (default 22 → L = 2.515 m).
    primary_node, secondary_node : int in [1, n_sections − 1]
        Speaker positions (nodes; default 1 and 16 → 0.114 m and 1.829 m from the closed end).
    mic_node : int in [0, n_sections]
        Microphone position (default 16: at the secondary speaker, 1.829 m).
    reflection_start : float in [−1, 1]
        Pressure reflection coefficient of the end at node 0 (default 0.9, closed end).
    reflection_end : float in [−1, 1]
        Reflection coefficient of the far end (default −0.5: open end into an absorbing
        termination).
    loss_db_per_m : float in [0, 10]
        Plane-wave propagation loss (default 0.05 dB/m).
    sound_speed_m_per_s : float in [300, 400]
        Speed of sound (default 343 m/s, air at 20 °C; about +0.6 m/s per °C). The waveguide's
        grid stays that of 343 m/s (the duct's geometry); another speed moves the waves a
        fractional number of sections per sample, linearly interpolated (see
        :func:`waveguide_matrix`).
    speaker_fs_hz : float in (0, 1500)
        Resonance of both loudspeakers (default 80 Hz).
    speaker_q : float in [0.05, 100]
        Total Q of both loudspeakers (default 0.7).
    primary_gain_pa_per_v, secondary_gain_pa_per_v : float in (0, 1e6]
        Peak injected pressure per volt (default 10 Pa/V each).
    actuator_polarity : {1, -1}
        Sign of the secondary speaker's drive (default 1; -1: its leads reversed, the u→y and
        u→x paths' phase moves 180°).
    lowpass_cutoff_hz : float in (0, 1500)
        Cut-off of the Butterworth smoothing filter after the DAC (default 300 Hz).
    lowpass_order : int in [1, 2]
        Order of that filter (default 1, an RC smoothing filter). With order 2 the ZOH-sampled
        u→y path has a sampling zero outside the unit circle (z ≈ −2.79, relative degree 3),
        which a one-step-ahead minimum-variance STR cannot invert.
    mic_sensitivity_v_per_pa : float in (0, 1e6]
        Microphone + preamplifier sensitivity (default 0.10711 V/Pa, calibrated so that the
        default uncontrolled microphone amplitude is 1.125 V).
    reference_sensor : {'microphone', 'tachometer'}
        What ``plant/x`` is (default the upstream microphone).
    reference_node : int in [0, n_sections]
        Node of the reference microphone (default 4: 0.457 m from the closed end, 3 sections
        downstream of the primary speaker and 12 = 1.372 m upstream of the secondary one).
    reference_feedback : bool
        The secondary speaker's sound reaches the reference microphone (default true: the
        acoustic feedback path F, x = x_p + F[u]); false: the reference hears the primary only.
    reference_sensitivity_v_per_pa : float in (0, 1e6]
        Reference microphone sensitivity (default 0.10711 V/Pa, as the error microphone).
    reference_noise_std : float in [0, inf)
        Reference microphone noise, V (default 0.01).
    disturbance_amplitude : float in [0, 1e9]
        Primary speaker drive amplitude, V (default 1.0).
    disturbance_frequency_hz : float in [1, 1500)
        Tone frequency (default 120 Hz).
    noise_std : float in [0, 1e9]
        Microphone noise, V (default 0.005).
    u_min, u_max : float
        DAC/amplifier limits on u, V (default −5, 5).
    seed, steady_start, disturbance_phase, schedule…
        As for every plant (:mod:`anc_plants.base`; ``steady_start`` false by default: from
        rest, the disturbance switched on at k = 0). Schedulable: reflection_start,
        reflection_end, loss_db_per_m, speaker_fs_hz, speaker_q, the gains, actuator_polarity,
        lowpass_cutoff_hz, mic_sensitivity_v_per_pa, disturbance_amplitude,
        disturbance_frequency_hz, noise_std (the geometry is fixed).
    """

    name = 'duct'
    dt = 1.0 / 3000.0
    study_samples = 12000
    quick_samples = 2400
    y_unit = 'V'
    u_unit = 'V'
    PARAMS = {
        'n_sections': Param(22, 4, 400, kind=int, unit='sections', schedulable=False,
                            doc='duct length in sections'),
        'primary_node': Param(1, 1, 399, kind=int, unit='node', schedulable=False,
                              doc='primary speaker node'),
        'secondary_node': Param(16, 1, 399, kind=int, unit='node', schedulable=False,
                                doc='secondary speaker node'),
        'mic_node': Param(16, 0, 400, kind=int, unit='node', schedulable=False, doc='microphone node'),
        'reflection_start': Param(0.9, -1.0, 1.0, unit='1', doc='reflection coefficient at node 0'),
        'reflection_end': Param(-0.5, -1.0, 1.0, unit='1', doc='reflection coefficient at node N'),
        'loss_db_per_m': Param(0.05, 0.0, 10.0, unit='dB/m', doc='propagation loss'),
        'sound_speed_m_per_s': Param(SOUND_SPEED, 300.0, 400.0, unit='m/s',
                                     doc='speed of sound (the grid stays that of 343 m/s; '
                                         'other speeds: fractional travel, linear interpolation)'),
        'speaker_fs_hz': Param(80.0, 0.0, 1500.0, lo_open=True, hi_open=True, unit='Hz',
                               doc='loudspeaker resonance'),
        'speaker_q': Param(0.7, 0.05, 100.0, unit='1', doc='loudspeaker total Q'),
        'primary_gain_pa_per_v': Param(10.0, 0.0, 1e6, lo_open=True, unit='Pa/V',
                                       doc='primary speaker peak pressure per volt'),
        'secondary_gain_pa_per_v': Param(10.0, 0.0, 1e6, lo_open=True, unit='Pa/V',
                                         doc='secondary speaker peak pressure per volt'),
        'actuator_polarity': Param(1.0, kind=float, choices=(1.0, -1.0), unit='1',
                                   doc='sign of the actuator path: 1 as wired, -1 with '
                                       'the secondary speaker leads reversed (a polarity flip: 180 '
                                       'degrees at every frequency)'),
        'lowpass_cutoff_hz': Param(300.0, 0.0, 1500.0, lo_open=True, hi_open=True, unit='Hz',
                                   doc='cut-off of the Butterworth low-pass after the DAC'),
        'lowpass_order': Param(1, 1, 2, kind=int, unit='1', schedulable=False,
                               doc='order of the Butterworth low-pass after the DAC (1 or 2)'),
        'mic_sensitivity_v_per_pa': Param(0.10711, 0.0, 1e6, lo_open=True, unit='V/Pa',
                                          doc='microphone sensitivity'),
        'reference_sensor': Param('microphone', kind=str, choices=REFERENCE_SENSORS,
                                  schedulable=False,
                                  doc='plant/x: the upstream reference microphone, or a '
                                      'tachometer sine at the disturbance frequency'),
        'reference_node': Param(4, 0, 400, kind=int, unit='node', schedulable=False,
                                doc='reference microphone node (in [0, n_sections]; default '
                                    'between the primary and the secondary speaker)'),
        'reference_feedback': Param(True, kind=bool, schedulable=False,
                                    doc='the secondary speaker reaches the reference microphone '
                                        '(acoustic feedback x = x_p + F[u]); false: primary only'),
        'reference_sensitivity_v_per_pa': Param(0.10711, 0.0, 1e6, lo_open=True, unit='V/Pa',
                                                doc='reference microphone sensitivity'),
    }
    #: closed lower bound of disturbance_frequency_hz (Hz)
    FREQ_MIN = 1.0
    COMMON_DEFAULTS = {'disturbance_amplitude': 1.0, 'disturbance_frequency_hz': 120.0,
                       'noise_std': 0.005, 'u_min': -5.0, 'u_max': 5.0}
    UNITS = {'disturbance_amplitude': 'V', 'disturbance_frequency_hz': 'Hz', 'noise_std': 'V',
             'u_min': 'V', 'u_max': 'V', 'reference_noise_std': 'V'}

    def _validate(self, values: dict) -> None:
        super()._validate(values)
        n = values['n_sections']
        for key in ('primary_node', 'secondary_node'):
            if not 1 <= values[key] <= n - 1:
                raise ValueError(f'{key} must be an integer in [1, n_sections − 1 = {n - 1}], '
                                 f'got {values[key]!r}')
        for key in ('mic_node', 'reference_node'):
            if not 0 <= values[key] <= n:
                raise ValueError(f"{key} must be an integer in [0, n_sections = {n}], "
                                 f"got {values[key]!r}")

    @property
    def section_length_m(self) -> float:
        """Δx = c/fs (m)."""
        return SOUND_SPEED * self.dt

    @property
    def length_m(self) -> float:
        return self.params['n_sections'] * self.section_length_m

    def mode_frequencies(self, n_modes: int = 10) -> np.ndarray:
        """Analytic resonance frequencies (Hz) of the duct for its length and end conditions."""
        p = self.params
        c_over = p['sound_speed_m_per_s'] / self.length_m
        prod = p['reflection_start'] * p['reflection_end']
        if prod == 0.0:
            return np.array([])
        n = np.arange(1, n_modes + 1)
        return (2 * n - 1) * c_over / 4 if prod < 0 else n * c_over / 2

    def _waveguide(self):
        p = self.params
        n = p['n_sections']
        c = p['sound_speed_m_per_s']
        g = 10.0 ** (-p['loss_db_per_m'] * (c * self.dt) / 20.0)
        W = waveguide_matrix(n, p['reflection_start'], p['reflection_end'], g, c / SOUND_SPEED)
        return W, n

    def _node_vectors(self, n, at: str = 'mic_node'):
        """``(inj, c)``: the injection vector of a source at a node, and the pressure read-out
        p_i = r_i + l_i at the node ``params[at]`` (the microphone, or the reference's)."""
        size = 2 * (n + 1)

        def inj(s):
            b = np.zeros(size)
            b[s] = 0.5
            b[n + 1 + s] = 0.5
            return b

        m = self.params[at]
        c = np.zeros(size)
        c[m] = 1.0
        c[n + 1 + m] = 1.0
        return inj, c

    def _build_paths(self) -> None:
        p = self.params
        dt = self.dt
        W, n = self._waveguide()
        nw = W.shape[0]
        inj, cmic = self._node_vectors(n)
        smic = p['mic_sensitivity_v_per_pa']
        # secondary chain: ZOH u → Butterworth → speaker, exact
        Af, Bf, Cf = _butter(p['lowpass_cutoff_hz'], p['lowpass_order'])
        As, Bs, Cs = _speaker(p['speaker_fs_hz'], p['speaker_q'], p['secondary_gain_pa_per_v'])
        Ac = np.zeros((4, 4))
        Ac[:2, :2] = Af
        Ac[2:, 2:] = As
        Ac[2:, :2] = np.outer(Bs, Cf)
        M = np.zeros((5, 5))
        M[:4, :4] = Ac
        M[:2, 4] = Bf
        E = self._expm(M * dt)
        Phc, Gac = E[:4, :4], E[:4, 4]
        Cc = np.concatenate([np.zeros(2), Cs])
        bs = inj(p['secondary_node'])
        Au = np.zeros((nw + 4, nw + 4))
        Au[:nw, :nw] = W
        Au[:nw, nw:] = np.outer(bs, Cc @ Phc)
        Au[nw:, nw:] = Phc
        Bu = np.concatenate([bs * (Cc @ Gac), Gac])
        if p['actuator_polarity'] != 1.0:       # the drive reversed: the input vector negated
            Bu *= p['actuator_polarity']
        self._Au, self._Bu = Au, Bu
        self._Cu = np.concatenate([cmic * smic, np.zeros(4)])
        # primary chain: tone (oscillator) → speaker, exact
        Ap, Bp, Cp = _speaker(p['speaker_fs_hz'], p['speaker_q'], p['primary_gain_pa_per_v'])
        w = 2 * math.pi * p['disturbance_frequency_hz']
        Z = np.zeros((4, 4))
        Z[:2, :2] = Ap
        Z[:2, 2] = Bp * p['disturbance_amplitude']
        Z[2, 3] = w
        Z[3, 2] = -w
        P = self._expm(Z * dt)
        P[2:, :2] = 0.0
        Cz = np.concatenate([Cp, np.zeros(2)])
        bp = inj(p['primary_node'])
        Ad = np.zeros((nw + 4, nw + 4))
        Ad[:nw, :nw] = W
        Ad[:nw, nw:] = np.outer(bp, Cz @ P)
        Ad[nw:, nw:] = P
        self._Ad = Ad
        self._Cd = np.concatenate([cmic * smic, np.zeros(4)])
        # a scenario's source voltage s(k) on the primary speaker, held over the sample (ZOH)
        Ms = np.zeros((3, 3))
        Ms[:2, :2] = Ap
        Ms[:2, 2] = Bp
        Gp = self._expm(Ms * dt)[:2, 2]
        self._Bs = np.concatenate([bp * (Cp @ Gp), Gp, np.zeros(2)])
        self._z_plant = list(range(nw + 2))
        self._osc = [nw + 2, nw + 3]
        # the reference microphone: the same waveguide read at reference_node, on both states
        cref = self._node_vectors(n, 'reference_node')[1] * p['reference_sensitivity_v_per_pa']
        self._Cref_d = np.concatenate([cref, np.zeros(4)])
        self._Cref_u = self._Cref_d.copy() if p['reference_feedback'] else np.zeros(nw + 4)

    def _build(self) -> None:
        super()._build()
        self._cref = np.concatenate([self._Cref_u, self._Cref_d])   # on the stacked state
        self._ref_mic = self.params['reference_sensor'] == 'microphone'

    def _reference(self) -> float:
        """x(k): the reference microphone S_ref·(p_ref from the primary + from the secondary
        when ``reference_feedback``) + its noise; or the tachometer sine."""
        if not self._ref_mic:
            return super()._reference()
        # ndarray.dot: the same product as @ without the ufunc dispatch (≈ 1 µs per sample)
        return (float(self._cref.dot(self._x))
                + self.params['reference_noise_std'] * self._reference_noise())

    def feedback_impulse_response(self, n: int) -> np.ndarray:
        """Impulse response f(0..n−1) of the acoustic feedback path u (V) → reference x (V), as
        the plant applies it: x(k) = x_p(k) + Σ f(i)·u(k−i) + noise, f(0) = 0. Zeros with
        ``reference_feedback`` off or the tachometer reference."""
        n = Param(1, 1, 10**8, kind=int).check('n', n)
        f = np.zeros(n)
        if self.params['reference_sensor'] == 'tachometer':
            return f
        x = self._Bu.copy()
        for i in range(1, n):
            f[i] = self._Cref_u @ x
            x = self._Au @ x
        return f

    def primary_impulse_response(self, n: int, at: str = 'microphone') -> np.ndarray:
        """Impulse response h_p(0..n−1) from the sampled primary drive w(k) (V) to the microphone
        (V), exact for the plant's tone: Σ h_p(i)·w(k−i) with w(k) = A·sin(2πf·k·dt + φ) is the
        disturbance d(k) (up to the truncation at n samples). ``at='reference'``: to the
        reference microphone instead (its primary part x_p, noise-free).

        The primary speaker is driven by the continuous tone (integrated exactly), so its state
        over a sample interval depends on w(k) and w(k+1) (for a tone the pair determines the
        sinusoid): x(k+1) = Φ x(k) + g₀ w(k) + g₁ w(k+1). With ξ = x − g₁w this is a causal
        system with a direct term; h_p(0) = C g₁. Another frequency sees a slightly different
        response (the continuous drive between the samples is then another sinusoid).
        """
        n = Param(1, 1, 10**7, kind=int).check('n', n)
        if at not in ('microphone', 'reference'):
            raise ValueError(f"at must be 'microphone' or 'reference', got {at!r}")
        p = self.params
        dt = self.dt
        W, nn = self._waveguide()
        nw = W.shape[0]
        inj, cmic = self._node_vectors(nn, 'mic_node' if at == 'microphone' else 'reference_node')
        Ap, Bp, Cp = _speaker(p['speaker_fs_hz'], p['speaker_q'], p['primary_gain_pa_per_v'])
        w = 2 * math.pi * p['disturbance_frequency_hz']
        Z = np.zeros((4, 4))
        Z[:2, :2] = Ap
        Z[:2, 2] = Bp                      # unit amplitude: w = s₁
        Z[2, 3] = w
        Z[3, 2] = -w
        P = expm(Z * dt)
        Phi, Gam = P[:2, :2], P[:2, 2:]
        c, s = math.cos(w * dt), math.sin(w * dt)
        # s(k) = [w(k), (w(k+1) − cos·w(k))/sin] for a unit tone
        g0 = Gam[:, 0] - Gam[:, 1] * c / s
        g1 = Gam[:, 1] / s
        bp = inj(p['primary_node'])
        F = np.zeros((nw + 2, nw + 2))     # [waveguide; speaker], as the duct's d path
        F[:nw, :nw] = W
        F[:nw, nw:] = np.outer(bp, Cp @ Phi)
        F[nw:, nw:] = Phi
        Gm = np.zeros((nw + 2, 2))
        Gm[:nw] = np.outer(bp, Cp)
        Gm[nw:] = np.eye(2)
        G0, G1 = Gm @ g0, Gm @ g1
        sens = p['mic_sensitivity_v_per_pa' if at == 'microphone' else 'reference_sensitivity_v_per_pa']
        cd = np.concatenate([cmic, np.zeros(2)]) * sens
        h = np.empty(n)
        h[0] = cd @ G1
        x = F @ G1 + G0
        for i in range(1, n):
            h[i] = cd @ x
            x = F @ x
        return h

    def acoustic_impulse_response(self, n: int, source: str = 'secondary') -> np.ndarray:
        """Pressure at the microphone (Pa) for a unit pressure injection e(1) = 1 at the source.

        The waveguide alone (no speaker, filter or microphone dynamics); h[0] = 0.
        """
        if source not in ('primary', 'secondary'):
            raise ValueError(f"source must be 'primary' or 'secondary', got {source!r}")
        n = Param(1, 1, 10**7, kind=int).check('n', n)
        W, nn = self._waveguide()
        inj, cmic = self._node_vectors(nn)
        x = inj(self.params[f'{source}_node'])
        h = np.zeros(n)
        for i in range(1, n):
            h[i] = cmic @ x
            x = W @ x
        return h

    def waveguide_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of the waveguide transition matrix (its poles in z)."""
        return np.linalg.eigvals(self._waveguide()[0])
