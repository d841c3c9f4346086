"""The study's performance measures, computed from sample arrays (in-process runs and bags alike)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ['rms', 'attenuation_db', 'tail', 'peak_to_peak', 'running_attenuation_db',
           'convergence_time', 'floor_db', 'run_metrics', 'is_diverged', 'has_flattened',
           'expected_floor_db', 'flat_trend', 'flat_trend_db', 'model_error_at', 'FLAT_DB',
           'FLAT_SPAN', 'RECONVERGED_DB', 'reconvergence', 'trend_label', 'TREND_LABELS',
           'diverged_reasons', 'model_off', 'MODEL_PHASE_LIMIT_DEG', 'attenuation_db_pp', 'floor_margin']

#: a run has converged when the straight line fitted to its running attenuation over the final
#: FLAT_SPAN of the run changes by less than FLAT_DB across that span, significantly (its 95 %
#: interval wholly inside ±FLAT_DB, :func:`trend_label`: an equivalence test; an interval that
#: merely overlaps ±FLAT_DB is undetermined, not converged). Half the run: near the dither floor
#: the windows scatter by ±2-3 dB, and the isolator's windows are 560 samples; over the last
#: 30 % of a 10000-sample PDC run (5 windows) the line rose 0.9 dB while the run went on to gain
#: 2.2 dB more by 30000 samples
FLAT_DB = 1.0
FLAT_SPAN = 0.5

#: the labels of a run's trend over the second half (:func:`trend_label`); a run is labelled
#: 'diverged' (:func:`diverged_reasons`) or 'model off' (:func:`model_off`) instead
TREND_LABELS = ('converged', 'still improving', 'falling', 'undetermined')

#: a PDC whose plant model is off by more than this at the disturbance tone has a model the
#: FxLMS step cannot be trusted with away from the loop's fixed point (there the filtered-x
#: step's sign flips at 90°): the run is labelled 'model off', never 'converged'
MODEL_PHASE_LIMIT_DEG = 90.0

#: after a change of the disturbance, a run has re-converged from the first running-attenuation
#: window that comes back to within RECONVERGED_DB below its final post-change level
RECONVERGED_DB = 1.0


def rms(x) -> float:
    """Root mean square of a 1-D array (NaN for an empty one)."""
    x = np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def tail(x, fraction: float = 0.1) -> np.ndarray:
    """The final ``fraction`` of a run (at least one sample)."""
    x = np.asarray(x, dtype=np.float64)
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f'fraction must be in (0, 1], got {fraction!r}')
    n = max(1, int(round(fraction * x.size)))
    return x[x.size - n:]


def _db(num: float, den: float) -> float:
    if den == 0.0:
        return math.inf
    if num == 0.0:
        return -math.inf
    return 20.0 * math.log10(num / den)


def attenuation_db(y_uncontrolled, y_controlled, fraction: float = 0.1) -> float:
    """20·log10(RMS y uncontrolled / RMS y controlled) over the final ``fraction`` of the run."""
    return _db(rms(tail(y_uncontrolled, fraction)), rms(tail(y_controlled, fraction)))


def peak_to_peak(y, period_samples: int, where: str) -> float:
    """Peak-to-peak of ``y`` over the first (``where='initial'``) or last (``'final'``) period."""
    y = np.asarray(y, dtype=np.float64)
    p = max(1, min(int(period_samples), y.size))
    seg = y[:p] if where == 'initial' else y[y.size - p:]
    return float(np.ptp(seg)) if seg.size else math.nan


def attenuation_db_pp(y_uncontrolled, y_controlled, period_samples: int) -> float:
    """The paper's measure: 20·log10 of the peak-to-peak of y uncontrolled over that of y
    controlled, both over the last disturbance period of the run."""
    return _db(peak_to_peak(y_uncontrolled, period_samples, 'final'),
               peak_to_peak(y_controlled, period_samples, 'final'))


def running_attenuation_db(y_uncontrolled, y_controlled, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Attenuation in dB over consecutive windows of ``window`` samples.

    Returns ``(centres, db)``: the centre sample index of each window and its attenuation.
    """
    yu = np.asarray(y_uncontrolled, dtype=np.float64)
    yc = np.asarray(y_controlled, dtype=np.float64)
    n = min(yu.size, yc.size)
    w = max(1, int(window))
    count = n // w
    if count == 0:
        return np.zeros(0), np.zeros(0)
    pu = np.sqrt(np.mean(yu[:count * w].reshape(count, w) ** 2, axis=1))
    pc = np.sqrt(np.mean(yc[:count * w].reshape(count, w) ** 2, axis=1))
    with np.errstate(divide='ignore', invalid='ignore'):
        db = 20.0 * np.log10(pu / pc)
    centres = np.arange(count) * w + w / 2.0
    return centres, db


def convergence_time(centres, db, final_db: float, dt: float, tolerance_db: float = 3.0) -> float:
    """Time (s) from which the running attenuation stays within ``tolerance_db`` of ``final_db``.

    The start of the first window after which every window is within tolerance; the run length if
    even the last window is not.
    """
    centres = np.asarray(centres)
    db = np.asarray(db)
    if db.size == 0 or not math.isfinite(final_db):
        return math.nan
    inside = np.abs(db - final_db) <= tolerance_db
    if not inside[-1]:
        return float(centres[-1] * dt)
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return 0.0
    width = centres[1] - centres[0] if centres.size > 1 else 2 * centres[0]
    first_inside = outside[-1] + 1
    return float((centres[first_inside] - width / 2.0) * dt)


def reconvergence(db, final_db: float, window: int, n_samples: int,
                  tolerance_db: float = RECONVERGED_DB) -> dict:
    """How long a run took to come back after a change of its disturbance.

    ``db`` is the running attenuation of the samples after the change, in consecutive windows
    of ``window`` samples that start at the change (:func:`running_attenuation_db` of the
    post-change segment, ``n_samples`` long); ``final_db`` is the attenuation over the final
    part of that segment. The run has re-converged at the start of the first window whose
    attenuation is at least ``final_db − tolerance_db`` (0: it never fell by more than the
    tolerance), provided the curve has also flattened by the end (:func:`has_flattened` over the
    segment: a curve still rising or falling has not settled at ``final_db``). Returns
    ``{'reconverged': bool, 'samples': int | None}``; ``samples`` is None unless re-converged.
    """
    d = np.asarray(db, dtype=np.float64)
    w = max(1, int(window))
    if d.size == 0 or not math.isfinite(final_db):
        return {'reconverged': False, 'samples': None}
    centres = np.arange(d.size) * w + w / 2.0
    inside = np.flatnonzero(np.isfinite(d) & (d >= final_db - tolerance_db))
    if inside.size == 0 or not has_flattened(centres, d, int(n_samples)):
        return {'reconverged': False, 'samples': None}
    return {'reconverged': True, 'samples': int(inside[0]) * w}


def floor_db(y_uncontrolled, y_floor, fraction: float = 0.1) -> float:
    """The best attenuation allowed when ``y_floor`` (sensor noise, plus the dither's own response
    for the PDC) stays at the output: 20·log10(RMS y uncontrolled / RMS y_floor)."""
    return _db(rms(tail(y_uncontrolled, fraction)), rms(tail(y_floor, fraction)))


def run_metrics(y_uncontrolled, y_controlled, y_floor, dt: float, period_samples: int,
                window: int | None = None, fraction: float = 0.1) -> dict:
    """All metrics of one run: attenuation_db, pp_initial, pp_final, convergence_s, floor_db."""
    y_controlled = np.asarray(y_controlled, dtype=np.float64)
    att = attenuation_db(y_uncontrolled, y_controlled, fraction)
    if window is None:
        window = max(int(period_samples) * 4, y_controlled.size // 100, 1)
    centres, db = running_attenuation_db(y_uncontrolled, y_controlled, window)
    return {
        'attenuation_db': att,
        'pp_initial': peak_to_peak(y_controlled, period_samples, 'initial'),
        'pp_final': peak_to_peak(y_controlled, period_samples, 'final'),
        'convergence_s': convergence_time(centres, db, att, dt),
        'floor_db': floor_db(y_uncontrolled, y_floor, fraction) if y_floor is not None else math.nan,
        'samples': int(y_controlled.size),
    }


def is_diverged(y_uncontrolled, y_controlled, u=None, fraction: float = 0.1) -> bool:
    """True if the run diverged: any non-finite y (or u), or the controlled output's RMS over
    the final ``fraction`` at or above the uncontrolled one's (control made the output worse).

    Actuator saturation alone is not divergence: the STR on the isolator with u limits of ±10 sits
    on its limits most of the time and still attenuates by ≈ 35 dB; a loop that has run away
    shows as an output above the uncontrolled level (e.g. the PDC's equation-error regressor on
    the isolator: u on its ±100 limits, y RMS ≈ 90 against 9 uncontrolled).
    """
    yc = np.asarray(y_controlled, dtype=np.float64)
    if not np.isfinite(yc).all():
        return True
    if u is not None and not np.isfinite(np.asarray(u, dtype=np.float64)).all():
        return True
    return not attenuation_db(y_uncontrolled, yc, fraction) > 0.0


def flat_trend_db(centres, db, n_samples: int, span: float = FLAT_SPAN) -> float:
    """Change (dB) of the least-squares line through the running attenuation windows whose
    centres lie in the final ``span`` of the run, across that span (> 0: still improving);
    NaN with fewer than 3 finite windows there."""
    return flat_trend(centres, db, n_samples, span)[0]


def flat_trend(centres, db, n_samples: int, span: float = FLAT_SPAN,
               confidence: float = 0.95) -> tuple[float, list[float]]:
    """:func:`flat_trend_db` and its two-sided Student-t interval ``[lo, hi]`` (from the
    slope's standard error, k − 2 degrees of freedom for k windows); NaNs with < 3 windows."""
    c = np.asarray(centres, dtype=np.float64)
    d = np.asarray(db, dtype=np.float64)
    sel = (c >= (1.0 - span) * n_samples) & np.isfinite(d)
    k = int(sel.sum())
    if k < 3:
        return math.nan, [math.nan, math.nan]
    from scipy.stats import linregress, t

    fit = linregress(c[sel], d[sel])
    scale = span * n_samples
    trend = float(fit.slope * scale)
    half = float(t.ppf(0.5 + confidence / 2.0, k - 2) * fit.stderr * scale)
    return trend, [trend - half, trend + half]


def has_flattened(centres, db, n_samples: int, span: float = FLAT_SPAN,
                  tolerance_db: float = FLAT_DB) -> bool:
    """Whether a running attenuation curve has flattened by the end of the run.

    Not flattened when the 95 % interval of the line of :func:`flat_trend` lies wholly beyond
    ±``tolerance_db`` (a rise or fall over the final ``span`` that the window-to-window noise
    cannot explain: still improving, or drifting away); flattened otherwise. False with fewer
    than 3 windows.
    """
    trend, (lo, hi) = flat_trend(centres, db, n_samples, span)
    if not math.isfinite(trend):
        return False
    return bool(not (lo > tolerance_db or hi < -tolerance_db))


def trend_label(ci, tolerance_db: float = FLAT_DB) -> str:
    """The label of a run from the 95 % interval ``ci = [lo, hi]`` of its trend
    (:func:`flat_trend`: the change of the running attenuation across the second half), by an
    equivalence test: 'converged' when the whole interval lies inside ±``tolerance_db`` (the data
    rule out a change larger than that); 'still improving' when it lies wholly above
    +``tolerance_db``, 'falling' wholly below −``tolerance_db``; 'undetermined' otherwise (also
    without an interval: fewer than 3 windows)."""
    lo, hi = (float(v) for v in ci)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 'undetermined'
    if -tolerance_db < lo and hi < tolerance_db:
        return 'converged'
    if lo > tolerance_db:
        return 'still improving'
    if hi < -tolerance_db:
        return 'falling'
    return 'undetermined'


def diverged_reasons(y_uncontrolled, y_controlled, u=None, fraction: float = 0.1,
                     resets_in_tail: int = 0) -> list[str]:
    """Why a run counts as diverged (empty: it did not). The reasons, in this order:

    - ``non-finite``: any y (or u) sample is NaN or infinite;
    - ``worse than uncontrolled``: the controlled RMS over the final ``fraction`` is at or above
      the uncontrolled one's (:func:`is_diverged`);
    - ``reset in the tail``: the controller restarted a part of itself (its FIR weights, its
      plant model: ``resets_in_tail`` > 0) during the final ``fraction`` — a controller that
      keeps resetting is dead however small its output, and its attenuation near 0 dB would
      otherwise read as a sign.

    A PDC whose plant model is off at the tone is not a reason by itself (:func:`model_off`).
    At the tone its loop gives y = d·(1 + P̂C)/(1 − (P − P̂)C); FxLMS steps along the filtered
    reference P̂·d̂ = P̂·d/(1 − (P − P̂)C) while the true gradient is ∂y/∂C = P·d/(1 − (P − P̂)C)²,
    so the step's phase error is arg P/(P̂·(1 − (P − P̂)C)): arg P/P̂ at C = 0, but 0 where
    1 + P̂C = 0, whatever P̂. A model that is wrong from the start turns the adaptation round,
    and the output shows it (worse than uncontrolled, resets); a model that goes wrong near the
    fixed point (scheme A's, biased by the controller's output) limits or slows the attenuation
    without turning it round.
    """
    out = []
    yc = np.asarray(y_controlled, dtype=np.float64)
    if not np.isfinite(yc).all() or (
            u is not None and not np.isfinite(np.asarray(u, dtype=np.float64)).all()):
        out.append('non-finite')
    elif not attenuation_db(y_uncontrolled, yc, fraction) > 0.0:
        out.append('worse than uncontrolled')
    if resets_in_tail > 0:
        out.append('reset in the tail')
    return out


def model_off(model_phase_error_deg: float | None) -> bool:
    """A PDC's final plant model is off at the tone: its phase error against the true plant at
    the disturbance frequency (deg) is beyond ±:data:`MODEL_PHASE_LIMIT_DEG`, or NaN (no finite
    model); None (no model to judge): False. Such a run is never labelled converged (its label
    is ``model off``), whatever its trend."""
    if model_phase_error_deg is None:
        return False
    return not abs(model_phase_error_deg) <= MODEL_PHASE_LIMIT_DEG


def floor_margin(y_controlled, y_floor, period_samples: int,
                 fraction: float = 0.1, confidence: float = 0.95) -> tuple[float, list[float]]:
    """By how much a run beats its floor: attenuation − floor over the final ``fraction``
    (= 20·log10(RMS y_floor / RMS y controlled) there), and its Student-t interval from the
    scatter of that difference over the tail's disturbance periods (windows of one period, at
    least 10 samples). > 0 beyond its interval: the run beats its floor, which a controller
    cannot do (its output still holds the floor's part); NaN without a finite run or floor."""
    yc = tail(y_controlled, fraction)
    yf = tail(y_floor, fraction)
    if not (np.isfinite(yc).all() and np.isfinite(yf).all()) or yc.size == 0:
        return math.nan, [math.nan, math.nan]
    margin = _db(rms(yf), rms(yc))
    w = max(10, int(period_samples))
    count = yc.size // w
    if count < 2 or not math.isfinite(margin):
        return margin, [math.nan, math.nan]
    pc = np.sqrt(np.mean(yc[:count * w].reshape(count, w) ** 2, axis=1))
    pf = np.sqrt(np.mean(yf[:count * w].reshape(count, w) ** 2, axis=1))
    with np.errstate(divide='ignore', invalid='ignore'):
        d = 20.0 * np.log10(pf / pc)
    d = d[np.isfinite(d)]
    if d.size < 2:
        return margin, [math.nan, math.nan]
    from scipy.stats import t

    half = float(t.ppf(0.5 + confidence / 2.0, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size))
    return margin, [margin - half, margin + half]


def expected_floor_db(y_uncontrolled, impulse_response, dither_variance: float, noise_std: float,
                      fraction: float = 0.1) -> float:
    """The analytic expected floor: the attenuation left when the output holds only the sensor
    noise and the dither's own response through the plant.

    A white dither δ of variance σ²_δ applied from k = 0 gives at y(k) the mean square
    σ²_δ·Σ_{j≤k} h(j)² (h = the plant's u→y impulse response); the white sensor noise adds σ²_n.
    Averaged over the final ``fraction`` of the run:
    floor = 20·log10(RMS y uncontrolled / √(mean over the tail of σ²_n + σ²_δ·Σ_{j≤k} h(j)²)).
    """
    yu = tail(y_uncontrolled, fraction)
    n = np.asarray(y_uncontrolled).size
    h = np.asarray(impulse_response, dtype=np.float64)
    cum = np.cumsum(h * h)
    k = np.arange(n - yu.size, n)
    energy = cum[np.minimum(k, cum.size - 1)]
    ms = float(np.mean(noise_std ** 2 + dither_variance * energy))
    return _db(rms(yu), math.sqrt(ms))


def model_error_at(theta, n: int, m: int, true_response: complex, frequency: float,
                   dt: float) -> tuple[float, float]:
    """How an ARX model ``theta = [a_1..a_n, b_1..b_m]`` (the PDC's plant model) matches the
    true u→y response at one frequency.

    ``true_response`` is the true plant's complex response at ``frequency`` (cycles per time
    unit; sample period ``dt``). Returns ``(gain_ratio, phase_error_deg)``: |Ĝ| / |G| and the
    angle of Ĝ / G in degrees, in (−180, 180]; NaN for a non-finite model or a zero response.
    """
    from anc_control.armax import arx_frequency_response

    theta = np.asarray(theta, dtype=np.float64)
    if not np.isfinite(theta).all() or not np.isfinite(true_response) or true_response == 0:
        return math.nan, math.nan
    model = arx_frequency_response(theta, n, m, 2.0 * np.pi * float(frequency) * float(dt))
    ratio = model / complex(true_response)
    return float(abs(ratio)), float(np.degrees(np.angle(ratio)))
