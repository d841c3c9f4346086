"""Figures for bag analysis and the study report (matplotlib, Agg backend, PNG files).

Plain functions: arrays in, one PNG out (returns the path). Every axis is labelled with its unit,
every figure has a title and a legend where more than one curve is drawn.
"""
from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ['plot_time_response', 'plot_running_attenuation', 'plot_spectrum', 'plot_model_response',
           'model_frequency_response', 'welch_spectrum', 'plot_timing_histograms',
           'plot_channel_attenuation']

_DPI = 110


def _save(fig, path) -> Path:
    path = Path(os.fspath(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _time_label(dt_known: bool) -> str:
    return 'time (s)' if dt_known else 'sample index'


def plot_time_response(t, y_controlled, path, *, y_reference=None, u=None, title='Time response',
                       y_unit='', u_unit='', reference_label='uncontrolled', controlled_label='controlled',
                       time_unit='s', max_points: int = 20000) -> Path:
    """Output y over time (reference vs controlled) and, if given, the actuation u below it.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time of each sample (``time_unit``; seconds, or sample index with ``time_unit=''``).
    y_controlled : array_like, shape (N,)
        Controlled output y(k).
    path : str or os.PathLike
        PNG file to write (parent directories are created).
    y_reference : array_like, shape (N,), optional
        Uncontrolled / reference output drawn behind y.
    u : array_like, shape (N,), optional
        Actuation u(k), drawn in a second panel.
    y_unit, u_unit : str
        Units shown in the axis labels ('' for non-dimensional).
    max_points : int
        Curves longer than this are decimated for drawing (min/max envelope kept by striding).
    """
    t = np.asarray(t, dtype=float)
    step = max(1, t.size // max(1, int(max_points)))
    rows = 2 if u is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(9, 3.2 * rows), sharex=True, squeeze=False)
    ax = axes[0, 0]
    yu = f' ({y_unit})' if y_unit else ''
    if y_reference is not None:
        ax.plot(t[::step], np.asarray(y_reference, dtype=float)[::step], color='0.6', lw=0.8,
                label=reference_label)
    ax.plot(t[::step], np.asarray(y_controlled, dtype=float)[::step], color='C0', lw=0.8,
            label=controlled_label)
    ax.set_ylabel(f'output y{yu}')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='upper right')
    if u is not None and _draw_u(axes[1, 0], t, np.asarray(u, dtype=float), u_unit, time_unit):
        # the same room on the right of y's panel: both time axes line up
        from mpl_toolkits.axes_grid1 import make_axes_locatable  # type: ignore[import-untyped]

        make_axes_locatable(ax).append_axes('right', size='28%', pad=0.45).set_visible(False)
    axes[-1, 0].set_xlabel(f'time ({time_unit})' if time_unit else 'sample index')
    return _save(fig, path)


#: a u longer than this many samples is drawn as its envelope (plus a zoom on its last samples)
U_ENVELOPE_MIN = 2000
#: samples of u the zoom shows
U_ZOOM = 60


def _draw_u(ax, t: np.ndarray, u: np.ndarray, u_unit: str, time_unit: str) -> bool:
    """The actuation panel. A long u that rings near the Nyquist rate (the STR cancels the
    sampling zero near −1) would be a solid block at this scale: it is drawn as its envelope
    (min and max per block of samples) with its running rms, and an inset shows the last
    ``U_ZOOM`` samples as the steps the actuator applies. True when the zoom was drawn."""
    uu = f' ({u_unit})' if u_unit else ''
    ax.set_ylabel(f'actuation u{uu}')
    ax.grid(True, alpha=0.3)
    ok = np.isfinite(u)
    if u.size < U_ENVELOPE_MIN or ok.sum() < U_ENVELOPE_MIN:
        ax.plot(t, u, color='C3', lw=0.8, label='u applied')
        ax.legend(loc='upper right')
        return False
    block = max(2, u.size // 200)
    nb = u.size // block
    ub = u[:nb * block].reshape(nb, block)
    tb = t[:nb * block].reshape(nb, block)[:, block // 2]
    with np.errstate(invalid='ignore'):
        lo, hi = np.nanmin(ub, axis=1), np.nanmax(ub, axis=1)
        p10, p90 = np.nanpercentile(ub, [10, 90], axis=1)
        rms_b = np.sqrt(np.nanmean(ub * ub, axis=1))
    ax.fill_between(tb, lo, hi, color='C3', alpha=0.12, lw=0, label=f'min–max per {block} samples')
    ax.fill_between(tb, p10, p90, color='C3', alpha=0.3, lw=0, label='10–90 % per block')
    ax.plot(tb, rms_b, color='k', lw=1.0, label='rms per block')
    ax.legend(loc='upper left', fontsize=7, ncol=3)
    last = np.flatnonzero(ok)[-1]
    k0 = max(0, last - U_ZOOM + 1)
    from mpl_toolkits.axes_grid1 import make_axes_locatable  # type: ignore[import-untyped]

    zoom = make_axes_locatable(ax).append_axes('right', size='28%', pad=0.45)
    zoom.step(t[k0:last + 1], u[k0:last + 1], where='post', color='C3', lw=0.8)
    zoom.set_title(f'u: the last {last - k0 + 1} samples', fontsize=8)
    zoom.set_xlabel(f'time ({time_unit})' if time_unit else 'sample index', fontsize=8)
    zoom.tick_params(labelsize=7)
    zoom.grid(True, alpha=0.3)
    return True


def plot_running_attenuation(t_centres, db, path, *, final_db=None, title='Running attenuation',
                             convergence_s=None, time_unit='s', tolerance_db: float = 3.0) -> Path:
    """Attenuation in dB per window over time, with the final value and its ±tolerance band.

    Parameters
    ----------
    t_centres : array_like
        Window centres (``time_unit``).
    db : array_like
        Attenuation of each window, dB (20·log10 of RMS ratio; positive = quieter).
    final_db : float, optional
        Final attenuation (dB) drawn as a dashed line with a ±``tolerance_db`` band.
    convergence_s : float, optional
        Convergence time, drawn as a vertical line.
    """
    t_centres = np.asarray(t_centres, dtype=float)
    db = np.asarray(db, dtype=float)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    ax.plot(t_centres, db, marker='.', ms=3, lw=1, color='C0', label='running attenuation')
    if final_db is not None and np.isfinite(final_db):
        ax.axhline(final_db, color='k', ls='--', lw=0.8, label=f'final {final_db:.1f} dB')
        ax.axhspan(final_db - tolerance_db, final_db + tolerance_db, color='k', alpha=0.07,
                   label=f'±{tolerance_db:g} dB')
    if convergence_s is not None and np.isfinite(convergence_s):
        ax.axvline(convergence_s, color='C2', lw=1, label=f'converged {convergence_s:.3g} {time_unit}')
    ax.set_xlabel(f'time ({time_unit})' if time_unit else 'sample index')
    ax.set_ylabel('attenuation (dB)')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right')
    return _save(fig, path)


def welch_spectrum(x, dt: float, nperseg: int | None = None):
    """Welch power spectral density of x: ``(f in Hz (1/time unit), PSD in unit²/Hz)``."""
    from scipy.signal import welch

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if nperseg is None:
        nperseg = int(min(x.size, max(64, 2 ** int(np.log2(max(2, x.size // 8))))))
    return welch(x, fs=1.0 / dt, nperseg=max(1, min(nperseg, x.size)))


def plot_spectrum(signals, dt: float, path, *, title='Output spectrum', y_unit='', freq_unit='Hz',
                  nperseg: int | None = None, tone: float | None = None,
                  xlim: tuple[float, float] | None = None) -> Path:
    """Welch PSDs of several signals on one log-scale plot.

    Parameters
    ----------
    signals : dict of str to array_like
        Label → samples (e.g. ``{'before (uncontrolled)': y0, 'after (controlled)': y}``).
    dt : float
        Sample period (s, or 1 for per-sample units), > 0.
    tone : float, optional
        The disturbance frequency, marked with a vertical line.
    xlim : (float, float), optional
        The frequency axis's range (e.g. around a low tone).
    """
    if not dt > 0:
        raise ValueError(f'dt must be > 0, got {dt!r}')
    fig, ax = plt.subplots(figsize=(9, 3.6))
    styles = ('-', '--', '-.', ':')
    for i, (label, x) in enumerate(signals.items()):
        x = np.asarray(x, dtype=float)
        if x.size < 8:
            continue
        f, p = welch_spectrum(x, dt, nperseg)
        # later curves thinner and dashed: two that coincide (schemes B and C) both show
        ax.semilogy(f, np.maximum(p, 1e-300), lw=max(0.7, 1.6 - 0.3 * i), ls=styles[i % 4],
                    color=f'C{i}', label=label)
    if tone is not None and tone > 0:
        ax.axvline(tone, color='k', lw=0.6, alpha=0.5, ls=':', label=f'tone {tone:.3g} {freq_unit}')
    if xlim is not None:
        ax.set_xlim(*xlim)
    unit = f'{y_unit}²/{freq_unit}' if y_unit else f'1/{freq_unit}'
    ax.set_xlabel(f'frequency ({freq_unit})')
    ax.set_ylabel(f'PSD ({unit})')
    ax.set_title(title)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='upper right')
    return _save(fig, path)


def model_frequency_response(theta, n: int, m: int, f, dt: float) -> np.ndarray:
    """Complex frequency response of the ARX model θ = [a_1..a_n, b_1..b_m] at frequencies ``f``
    (Hz, with sample period ``dt`` s): B(z⁻¹)/A(z⁻¹), A = 1 − Σ a_i z⁻ⁱ, B = Σ b_j z⁻ʲ."""
    from anc_control.armax import arx_frequency_response

    return np.asarray(arx_frequency_response(theta, n, m, 2 * np.pi * np.asarray(f, dtype=float) * dt))


def plot_model_response(f, responses, path, *, title='Plant frequency response', freq_unit='Hz',
                        y_unit='', u_unit='') -> Path:
    """Magnitude (dB) and phase (deg) of several frequency responses (e.g. identified vs true).

    Parameters
    ----------
    f : array_like
        Frequencies (``freq_unit``).
    responses : dict of str to complex array_like
        Label → complex response at ``f``.
    """
    f = np.asarray(f, dtype=float)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.6), sharex=True)
    styles = ['-', '--', ':', '-.']
    for i, (label, h) in enumerate(responses.items()):
        h = np.asarray(h, dtype=complex)
        with np.errstate(divide='ignore'):
            ax1.semilogx(f, 20 * np.log10(np.abs(h)), ls=styles[i % 4], color=f'C{i}', lw=1.2, label=label)
        ax2.semilogx(f, np.degrees(np.unwrap(np.angle(h))), ls=styles[i % 4], color=f'C{i}', lw=1.2,
                 label=label)
    gain = f' ({y_unit}/{u_unit})' if (y_unit or u_unit) else ''
    ax1.set_ylabel(f'|H| (dB{", " + gain.strip(" ()") if gain else ""})')
    ax1.set_title(title)
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc='best')
    ax2.set_ylabel('phase (deg)')
    ax2.set_xlabel(f'frequency ({freq_unit})')
    ax2.grid(True, alpha=0.3)
    ax2.legend(loc='best')
    return _save(fig, path)


def plot_timing_histograms(lateness_us, latency_us, path, *, period_us: float | None = None,
                           title='Sample clock timing') -> Path:
    """Histograms (log counts, log-spaced bins) of the per-tick lateness (wake-up − deadline) and
    of the y(k) → u(k) latency of a realtime host run, µs; ``period_us`` drawn as the late
    limit (a tick is late when lateness + latency exceeds one period)."""
    lateness = np.asarray(lateness_us, dtype=float)
    latency = np.asarray(latency_us, dtype=float)
    both = np.concatenate([lateness[np.isfinite(lateness)], latency[np.isfinite(latency)]])
    hi = max(float(both.max()) if both.size else 1.0, (period_us or 1.0) * 1.5, 10.0)
    edges = np.geomspace(1.0, hi * 1.01, 60)         # below 1 µs counted in the first bin
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, values, label, color in ((axes[0], lateness, 'tick lateness', 'C0'),
                                     (axes[1], latency, 'y(k) → u(k) latency', 'C1')):
        v = values[np.isfinite(values)]
        ax.hist(np.clip(v, 1.0, None), bins=edges, color=color, alpha=0.8,
                label=f'{label}: {v.size} ticks, p99 {np.percentile(v, 99) if v.size else np.nan:.0f} µs')
        if period_us:
            ax.axvline(period_us, color='k', ls='--', lw=0.8, label=f'one period ({period_us:.0f} µs)')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xlabel(f'{label} (µs)')
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[0].set_ylabel('ticks')
    fig.suptitle(title)
    return _save(fig, path)


def plot_channel_attenuation(t_centres, db, path, *, overall_db=None, final_db=None,
                             title='Running attenuation per channel', time_unit='s') -> Path:
    """The running attenuation of each channel of a multichannel topic, and overall.

    Parameters
    ----------
    t_centres : array_like
        Window centres (``time_unit``), W values.
    db : array_like
        Attenuation per window and channel, (W, C) dB (20·log10 of the RMS ratio).
    overall_db : array_like, optional
        Attenuation of the summed powers per window (W values), drawn in black.
    final_db : array_like, optional
        Each channel's final attenuation (C values), in the legend.
    """
    t_centres = np.asarray(t_centres, dtype=float)
    db = np.atleast_2d(np.asarray(db, dtype=float))
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for j in range(db.shape[1]):
        label = f'channel {j}'
        if final_db is not None and np.isfinite(final_db[j]):
            label += f' (final {final_db[j]:.1f} dB)'
        ax.plot(t_centres, db[:, j], lw=1, color=f'C{j % 10}', label=label)
    if overall_db is not None:
        ax.plot(t_centres, np.asarray(overall_db, dtype=float), lw=1.6, color='k',
                label='overall (summed powers)')
    ax.set_xlabel(f'time ({time_unit})' if time_unit else 'sample index')
    ax.set_ylabel('attenuation (dB)')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=7, ncol=2 if db.shape[1] > 4 else 1)
    return _save(fig, path)
