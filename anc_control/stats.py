"""Statistics of the study over seeds: means with t confidence intervals, paired differences and
the verdicts drawn from them.

A study row is run over several seeds (plant noise and dither seeds shifted together), so each
figure is a sample mean. Two rows run over the *same* seeds are compared by their per-seed
differences (a paired comparison): the disturbance and noise realisations cancel out of the
difference, which makes the comparison much sharper than two independent intervals.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['CONFIDENCE', 'EQUIVALENCE_DB', 'mean_ci', 'paired_difference', 'verdict']

#: two-sided confidence level of every interval of the study
CONFIDENCE = 0.95

#: a paired difference whose whole interval lies inside ±EQUIVALENCE_DB is read as "no difference"
#: (an equivalence test: the data then rule out a difference larger than this)
EQUIVALENCE_DB = 0.5


def _t_quantile(p: float, dof: int) -> float:
    from scipy.stats import t
    return float(t.ppf(p, dof))


def mean_ci(values, confidence: float = CONFIDENCE) -> tuple[float, list[float]]:
    """Mean of ``values`` and its two-sided Student-t confidence interval ``[lo, hi]``.

    mean ± t_{(1+c)/2, N−1} · s / √N with s the sample standard deviation (ddof = 1). Non-finite
    values are an error (diverged runs are excluded by the caller, not averaged). With one value
    the interval is [nan, nan]; with none the mean is nan too.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    if not np.isfinite(x).all():
        raise ValueError('mean_ci: non-finite values (exclude diverged runs first)')
    if x.size == 0:
        return math.nan, [math.nan, math.nan]
    mean = float(x.mean())
    if x.size < 2:
        return mean, [math.nan, math.nan]
    sem = float(x.std(ddof=1)) / math.sqrt(x.size)
    half = _t_quantile(0.5 + confidence / 2.0, x.size - 1) * sem
    return mean, [mean - half, mean + half]


def paired_difference(a, b, confidence: float = CONFIDENCE) -> dict:
    """Per-seed differences ``a − b`` over the seeds where both are finite.

    ``a`` and ``b`` are sequences over the same seeds (index i = the same seed in both); a seed
    where either is NaN (a diverged run) is left out and counted in ``excluded``.
    Returns ``{'mean_db', 'ci95', 'seeds', 'excluded'}``.
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f'paired_difference: {a.size} values against {b.size}')
    keep = np.isfinite(a) & np.isfinite(b)
    mean, ci = mean_ci(a[keep] - b[keep], confidence)
    return {'mean_db': mean, 'ci95': ci, 'seeds': int(keep.sum()), 'excluded': int((~keep).sum())}


def verdict(ci, expected_sign: int = 1, equivalence: float = EQUIVALENCE_DB) -> str:
    """'agree', 'disagree' or 'not resolved' for a claimed difference of sign ``expected_sign``.

    - agree: the whole interval lies on the claimed side of 0;
    - disagree: the whole interval lies on the other side of 0, or inside ±``equivalence``
      (the data rule out a difference of the claimed sign larger than ``equivalence``);
    - not resolved: otherwise (also with fewer than two seeds, when there is no interval).
    """
    lo, hi = (float(v) for v in ci)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 'not resolved'
    if expected_sign < 0:
        lo, hi = -hi, -lo
    if lo > 0.0:
        return 'agree'
    if hi < 0.0 or (lo > -equivalence and hi < equivalence):
        return 'disagree'
    return 'not resolved'
