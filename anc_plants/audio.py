"""The numerical half of the ``audio_io`` adapter and of the simulated rig (no ROS, no audio API).

A sound card runs at its own rate ``card_rate`` (48 kHz, …) in blocks of frames; the controllers
run at ``control_rate``, card_rate / an integer ``factor``. :class:`AudioLoop` sits between:

* **input** (the error microphone): full-scale samples × ``y_per_fs`` (calibration: physical
  units of y per digital full scale) → an anti-alias low-pass (Butterworth, ``aa_order``, cut-off
  ``aa_cutoff`` × the control Nyquist; IIR, so its delay is a fraction of a control sample
  instead of the (N−1)/2 samples of a linear-phase FIR) → every ``factor``-th sample is y(k);
* **control**: ``control(k, y) -> u`` (the in-process controller), then the soft limits
  ``u_min``/``u_max``, then the actuator's **hard limits** — the largest |u| ``u_abs_max`` and
  the slew rate ``slew_max`` (units/s): whatever the controller asks, the applied u(k) obeys both,
  and each sample clipped is counted;
* **output** (the secondary loudspeaker): u(k) held over its ``factor`` card samples (the
  zero-order hold the plant models assume) → the same low-pass as reconstruction filter (it
  removes the hold's steps, the images above the control band) → ÷ ``u_per_fs`` (physical units
  of u per digital full scale) → clipped to ±1 full scale (counted).

At factor 1 (control at the card's rate) neither filter is there: nothing is decimated or held,
every frame is a control sample.

**Safe output**: a fault — the controller raises or returns a non-finite u — or
:meth:`AudioLoop.stop` fades u from its last value to 0 along a raised cosine over ``fade_s``
seconds (rounded up to whole control samples); u then stays 0 (``state`` = ``'safe'``). The
hard limits hold during the fade too.

:class:`RigPath` is the simulated acoustic path of the end-to-end test and of
``anc_suite.testing.jackrig``: an FIR at the card rate plus a tone and seeded sensor noise.
:func:`estimate_delay` measures a loop's latency from a probe and its response.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

# imported here, not in the block functions: a first import inside an audio callback takes
# longer than many periods (measured: ~100 xruns at 5.3 ms periods)
from scipy.signal import butter, lfilter, sosfilt, sosfilt_zi

from anc_core.schema import Param, Schema

__all__ = ['AudioLoop', 'RigPath', 'AUDIO_SCHEMA', 'decimation_factor', 'estimate_delay',
           'lowpass_sos']

AUDIO_SCHEMA = Schema({
    'card_rate': Param(None, 1000.0, 768000.0, unit='Hz', read_only=True,
                       doc="the sound card's sample rate (None: the server's or the device's; "
                           'set: checked against it at start)'),
    'control_rate': Param(2000.0, 1.0, 768000.0, unit='Hz', read_only=True,
                          doc='the controllers\' sample rate; card_rate / control_rate must be '
                              'an integer (the decimation factor)'),
    'y_per_fs': Param(1.0, 0.0, 1e9, lo_open=True, unit='y units / full scale',
                      doc='input calibration: y in physical units (Pa, m/s², V …) of a '
                          'full-scale input sample'),
    'u_per_fs': Param(1.0, 0.0, 1e9, lo_open=True, unit='u units / full scale',
                      doc='output calibration: u in physical units (V, N …) of a full-scale '
                          'output sample'),
    'u_min': Param(-1.0, -1e9, 1e9, unit='u units', doc='soft lower limit of u (live)'),
    'u_max': Param(1.0, -1e9, 1e9, unit='u units', doc='soft upper limit of u (live)'),
    'u_abs_max': Param(1.0, 0.0, 1e9, lo_open=True, unit='u units', read_only=True,
                       doc='hard limit: the largest |u| the actuator tolerates (fixed at start)'),
    'slew_max': Param(math.inf, 0.0, math.inf, lo_open=True, finite=False, read_only=True,
                      unit='u units/s',
                      doc='hard limit: the largest |du/dt| the actuator tolerates (fixed at '
                          'start; inf = none)'),
    'fade_s': Param(0.05, 0.0, 10.0, lo_open=True, unit='s', read_only=True,
                    doc='safe output: on a fault or at stop, u fades to 0 within this time'),
    'aa_order': Param(6, 1, 16, kind=int, unit='1', read_only=True,
                      doc='order of the anti-alias / reconstruction Butterworth low-pass'),
    'aa_cutoff': Param(0.8, 0.05, 0.99, unit='1', read_only=True,
                       doc='their cut-off as a fraction of the control Nyquist frequency'),
}, label='audio_io')

#: the parameters that shape the filters and rates (fixed once the loop runs)
_FIXED = tuple(n for n, p in AUDIO_SCHEMA.items() if p.read_only)


def decimation_factor(card_rate: float, control_rate: float) -> int:
    """card_rate / control_rate as an integer (ValueError when it is not one)."""
    ratio = card_rate / control_rate
    factor = round(ratio)
    if factor < 1 or abs(ratio - factor) > 1e-9 * ratio:
        raise ValueError(f'card_rate / control_rate must be an integer, got {card_rate:g} / '
                         f'{control_rate:g} = {ratio:.6g} (choose a control_rate that divides '
                         f'the card rate, e.g. {card_rate / max(factor, 1):g} Hz)')
    return int(factor)


def lowpass_sos(card_rate: float, factor: int, order: int, cutoff: float) -> np.ndarray:
    """Butterworth low-pass at ``cutoff`` × (card_rate / factor / 2), second-order sections at
    the card rate (unit gain at DC)."""
    fc = cutoff * card_rate / factor / 2.0
    return np.asarray(butter(order, fc, 'lowpass', fs=card_rate, output='sos'), dtype=np.float64)


class AudioLoop:
    """The card-rate ↔ control-rate loop of the adapter (see the module docstring).

    Parameters
    ----------
    control : callable ``(k, y) -> u`` or None
        The controller (None: open loop, u = 0).
    applied : callable ``(k, y, u_applied) -> None`` or None
        Told every control sample's y(k) and the u(k) actually applied (for publishing).
    **params
        :data:`AUDIO_SCHEMA`.
    """

    def __init__(self, control: Callable[[int, float], float] | None = None,
                 applied: Callable[[int, float, float], None] | None = None, **params):
        p = AUDIO_SCHEMA.complete(params)
        if not p['u_min'] < p['u_max']:
            raise ValueError(f"u_min must be < u_max, got {p['u_min']!r} >= {p['u_max']!r}")
        self.params = p
        self.control = control
        self.applied = applied
        if p['card_rate'] is None:
            raise ValueError("card_rate must be given (the audio server's or device's rate)")
        self.card_rate = float(p['card_rate'])
        self.factor = decimation_factor(self.card_rate, p['control_rate'])
        self.control_rate = self.card_rate / self.factor
        self.dt = 1.0 / self.control_rate
        # factor 1: nothing is decimated or held, so there is nothing to filter
        self._sos = (None if self.factor == 1 else
                     lowpass_sos(self.card_rate, self.factor, p['aa_order'], p['aa_cutoff']))
        self._fade_n = max(1, math.ceil(p['fade_s'] / self.dt - 1e-9))
        self.reset()

    def reset(self) -> None:
        """Start again: filters at rest, k = 0, u = 0, state ``'run'``, counters cleared."""
        if self._sos is not None:
            zi = sosfilt_zi(self._sos)
            self._zi_in = zi * 0.0
            self._zi_out = zi * 0.0
        self.k = 0                  # index of the next control sample
        #: the last control sample is end − 1 (None: no end); after it the output holds 0
        self.end: int | None = None
        self._phase = 0             # card samples until the next control instant
        self._u = 0.0               # the u applied last (held)
        self.state = 'run'
        self.fault = ''
        self._fade_j = 0
        self._fade_u0 = 0.0
        self._ask = False
        self.counts = {'blocks': 0, 'frames': 0, 'samples': 0, 'clipped_abs': 0,
                       'clipped_slew': 0, 'clipped_soft': 0, 'clipped_output': 0, 'faults': 0}

    def configure(self, **changes) -> None:
        """Live changes of the soft limits and the calibration (the others are fixed: refused)."""
        fixed = sorted(set(changes) & set(_FIXED))
        if fixed:
            raise ValueError(f'{", ".join(fixed)} cannot change while the loop runs (fixed at '
                             f'start)')
        new = {**self.params, **AUDIO_SCHEMA.check(changes)}
        if not new['u_min'] < new['u_max']:
            raise ValueError(f"u_min must be < u_max, got {new['u_min']!r} >= {new['u_max']!r}")
        self.params = new

    # -- safe output ------------------------------------------------------------------------
    def stop(self, reason: str = 'stop', *, ask: bool = True) -> None:
        """Fade u to 0 within ``fade_s`` (from the next control sample on). ``ask``: the
        controller is still called during the fade (its output unused: it keeps identifying and
        its topics stay complete); a fault stops asking it."""
        if self.state == 'run':
            self.state = 'fading'
            self.fault = reason
            self._ask = ask
            self._fade_j = 0
            self._fade_u0 = self._u

    @property
    def fade_samples(self) -> int:
        """Control samples of the fade (⌈fade_s · control rate⌉)."""
        return self._fade_n

    def _fault(self, reason: str) -> None:
        self.counts['faults'] += 1
        self.stop(reason, ask=False)

    def _command(self, k: int, y: float) -> float:
        """The u(k) asked for: the controller's within the soft limits, or the fade's."""
        if self.state == 'run':
            if self.control is None:
                return 0.0
            try:
                u = float(self.control(k, y))
            except Exception as exc:     # noqa: BLE001 - any controller failure → safe output
                self._fault(f'controller raised {type(exc).__name__}: {exc}')
            else:
                if math.isfinite(u):
                    p = self.params
                    if u < p['u_min'] or u > p['u_max']:
                        self.counts['clipped_soft'] += 1
                        u = min(max(u, p['u_min']), p['u_max'])
                    return u
                self._fault(f'controller returned {u!r}')
        if self.state == 'fading':
            if self._ask and self.control is not None:
                try:
                    self.control(k, y)
                except Exception:      # noqa: BLE001 - fading anyway
                    self._ask = False
            j = self._fade_j = self._fade_j + 1
            if j >= self._fade_n:
                self.state = 'safe'
                return 0.0
            return self._fade_u0 * 0.5 * (1.0 + math.cos(math.pi * j / self._fade_n))
        return 0.0

    def _hard(self, u: float) -> float:
        """u within the actuator's hard limits (|u| and the slew from the last u), counted."""
        p = self.params
        lim = p['u_abs_max']
        if u > lim or u < -lim:
            self.counts['clipped_abs'] += 1
            u = lim if u > 0 else -lim
        step = p['slew_max'] * self.dt
        last = self._u
        if u - last > step:
            self.counts['clipped_slew'] += 1
            u = last + step
        elif last - u > step:
            self.counts['clipped_slew'] += 1
            u = last - step
        return u

    # -- the block ----------------------------------------------------------------------------
    def process(self, x_in: np.ndarray, out: np.ndarray) -> None:
        """One block: ``x_in`` = the input frames (full scale), ``out`` (same length) is filled
        with the output frames (full scale, within ±1)."""
        n = x_in.shape[0]
        if self._sos is None:
            self._process_per_frame(np.asarray(x_in, dtype=np.float64), out)
            return
        yb, self._zi_in = sosfilt(self._sos, np.asarray(x_in, dtype=np.float64)
                                  * self.params['y_per_fs'], zi=self._zi_in)
        held = np.empty(n)
        f = self.factor
        i = self._phase             # the first control instant in this block
        start = 0
        end = self.end
        while i < n:
            held[start:i] = self._u
            if end is not None and self.k >= end:
                self._u = 0.0
                self.state = 'safe'
                held[i:] = 0.0
                start = n
                break
            y = float(yb[i])
            u = self._hard(self._command(self.k, y))
            self._u = u
            if self.applied is not None:
                self.applied(self.k, y, u)
            self.k += 1
            start = i
            i += f
        held[start:] = self._u
        self._phase = i - n
        ob, self._zi_out = sosfilt(self._sos, held, zi=self._zi_out)
        self._emit(ob, out)

    def _process_per_frame(self, x_in: np.ndarray, out: np.ndarray) -> None:
        """:meth:`process` at factor 1: every frame is a control sample, no filter, no hold."""
        ys = (x_in * self.params['y_per_fs']).tolist()
        us: list[float] = []
        end, applied, command, hard = self.end, self.applied, self._command, self._hard
        k = self.k
        for y in ys:
            if end is not None and k >= end:
                self._u = 0.0
                self.state = 'safe'
                us.extend([0.0] * (len(ys) - len(us)))
                break
            u = hard(command(k, y))
            self._u = u
            if applied is not None:
                applied(k, y, u)
            k += 1
            self.k = k
            us.append(u)
        self._emit(np.array(us, dtype=np.float64), out)

    def _emit(self, ob: np.ndarray, out: np.ndarray) -> None:
        """The output block ``ob`` (u units) to full scale into ``out``, clipped (counted)."""
        n = ob.shape[0]
        ob /= self.params['u_per_fs']
        over = np.abs(ob) > 1.0
        if over.any():
            self.counts['clipped_output'] += int(over.sum())
            np.clip(ob, -1.0, 1.0, out=ob)
        out[:] = ob
        c = self.counts
        c['blocks'] += 1
        c['frames'] += n
        c['samples'] = self.k


class RigPath:
    """A simulated acoustic path at the card rate: y = h * u + A·sin(2πf t + φ) + noise.

    Parameters
    ----------
    h : array_like
        The u → y impulse response at the card rate (full scale in, full scale out).
    card_rate : float
        Hz.
    tone_hz, tone_amplitude : float
        The disturbance tone at the microphone (full scale).
    noise_std : float
        Sensor noise (full scale rms), seeded by ``seed``.
    """

    def __init__(self, h, card_rate: float, tone_hz: float, tone_amplitude: float,
                 noise_std: float = 0.0, seed: int = 0):
        self.h = np.ascontiguousarray(h, dtype=np.float64)
        if self.h.ndim != 1 or self.h.size == 0 or not np.isfinite(self.h).all():
            raise ValueError('h must be a non-empty finite vector')
        self.card_rate = float(card_rate)
        self.tone_hz = float(tone_hz)
        self.tone_amplitude = float(tone_amplitude)
        self.noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)
        self._zi = np.zeros(self.h.size - 1)
        self.n = 0                  # card samples so far

    def process(self, u: np.ndarray) -> np.ndarray:
        """y for the block of card-rate inputs ``u``."""
        m = u.shape[0]
        if self._zi.size:
            yu, self._zi = lfilter(self.h, [1.0], np.asarray(u, dtype=np.float64), zi=self._zi)
        else:
            yu = self.h[0] * np.asarray(u, dtype=np.float64)
        t = (self.n + np.arange(m)) / self.card_rate
        y = yu + self.tone_amplitude * np.sin(2.0 * np.pi * self.tone_hz * t)
        if self.noise_std > 0.0:
            y += self.noise_std * self._rng.standard_normal(m)
        self.n += m
        return y


def estimate_delay(u: np.ndarray, y: np.ndarray, max_lag: int, threshold: float = 0.5,
                   tones: int = 2) -> int:
    """A loop's latency in samples from a white probe ``u`` and the response ``y``: the least-
    squares FIR u → y of ``max_lag`` + 1 taps, and the first lag whose |tap| reaches
    ``threshold`` × the largest (ValueError when the response is not there).

    The disturbance is usually a tone, much larger at y than the probe's response: the fit also
    takes a constant and a sine and cosine at each of the ``tones`` strongest spectral peaks of
    y (found by an FFT), so that the tones do not leak into the taps (a 0.5 s probe 15 dB under
    a tone picked a lag one too early without them).

    This is the STR's ``delay``: the d-step law divides by the predictor's first u-coefficient,
    so it must be the main arrival. The filters' leading edge gives a small tap before it (e.g.
    0.06 before 0.25); taking that one as the start puts a zero of the predictor far outside the
    unit circle, and the minimum-variance law then amplifies (measured through the adapter:
    −2 to −8 dB against 60 dB and more with the main arrival)."""
    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if u.shape != y.shape or u.ndim != 1 or u.size < 4 * (max_lag + 1):
        raise ValueError(f'need u and y of one length ≥ {4 * (max_lag + 1)}, got {u.shape}, '
                         f'{y.shape}')
    n = u.size
    cols = [np.r_[np.zeros(j), u[:n - j]] for j in range(max_lag + 1)]
    t = np.arange(n)
    cols.append(np.ones(n))
    nfft = 1 << int(math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft(y * np.hanning(n), nfft))
    spec[0] = 0.0
    for _ in range(tones):
        i = int(np.argmax(spec))
        w = 2.0 * math.pi * i / nfft
        cols += [np.cos(w * t), np.sin(w * t)]
        spec[max(0, i - 16):i + 17] = 0.0       # the next peak elsewhere
    theta, *_ = np.linalg.lstsq(np.stack(cols, axis=1), y, rcond=None)
    h = theta[:max_lag + 1]
    peak = float(np.max(np.abs(h)))
    if not peak > 0.0:
        raise ValueError('no response to the probe (the loop is open?)')
    return int(np.flatnonzero(np.abs(h) >= threshold * peak)[0])
