"""Performance measures of SPEC §8, computed from sample arrays (in-process runs and bags alike)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ['rms', 'attenuation_db', 'tail', 'peak_to_peak', 'running_attenuation_db',
           'convergence_time', 'floor_db', 'run_metrics']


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


def floor_db(y_uncontrolled, y_floor, fraction: float = 0.1) -> float:
    """The best attenuation allowed when ``y_floor`` (sensor noise, plus the dither's own response
    for the PDC) stays at the output: 20·log10(RMS y uncontrolled / RMS y_floor)."""
    return _db(rms(tail(y_uncontrolled, fraction)), rms(tail(y_floor, fraction)))


def run_metrics(y_uncontrolled, y_controlled, y_floor, dt: float, period_samples: int,
                window: int | None = None, fraction: float = 0.1) -> dict:
    """All SPEC §8 metrics of one run: attenuation_db, pp_initial, pp_final, convergence_s, floor_db."""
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
