"""Offline least-squares fits of a plant's paths from a recorded run (before control, as a user
would measure them): the FIR of the secondary speaker → reference path (:func:`fit_fir`, for
``feedback_model: given``) and the ARX secondary path (:func:`fit_arx`, for
``secondary_model: given``)."""
from __future__ import annotations

import numpy as np

from anc_control.schema import MAX_ORDER, Param

__all__ = ['fit_fir', 'fit_arx']


def fit_fir(u, x, taps: int) -> np.ndarray:
    """Least-squares FIR f = [f_1..f_taps] with x(k) ≈ Σ_{i=1..taps} f_i·u(k−i) (one sample of
    delay, as a plant's u → reference path) from a record of u and x (equal lengths, more than
    2·taps samples): the offline model of the feedback path for ``feedback_model: given``."""
    taps = Param(1, 1, 4096, kind=int).check('taps', taps)
    u = np.asarray(u, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if u.shape != x.shape or u.ndim != 1 or u.size <= 2 * taps:
        raise ValueError(f'u and x must be 1-D of equal length > 2·taps = {2 * taps}, '
                         f'got {u.shape} and {x.shape}')
    if not (np.isfinite(u).all() and np.isfinite(x).all()):
        raise ValueError('u and x must be finite')
    n = u.size
    X = np.column_stack([u[taps - i:n - i] for i in range(1, taps + 1)])
    return np.linalg.lstsq(X, x[taps:], rcond=None)[0]


def fit_arx(u, y, n: int, m: int) -> np.ndarray:
    """Least-squares ARX θ = [a_1..a_n, b_1..b_m] with y(k) = Σ a_i y(k−i) + Σ b_j u(k−j) from a
    record of u and y (equal lengths, more than 2·(n + m) samples): the offline secondary-path
    model for ``secondary_model: given``."""
    n = Param(1, 1, MAX_ORDER, kind=int).check('n', n)
    m = Param(1, 1, MAX_ORDER, kind=int).check('m', m)
    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if u.shape != y.shape or u.ndim != 1 or u.size <= 2 * (n + m):
        raise ValueError(f'u and y must be 1-D of equal length > 2·(n + m) = {2 * (n + m)}, '
                         f'got {u.shape} and {y.shape}')
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise ValueError('u and y must be finite')
    k0, N = max(n, m), u.size
    cols = [y[k0 - i:N - i] for i in range(1, n + 1)] + [u[k0 - j:N - j] for j in range(1, m + 1)]
    return np.linalg.lstsq(np.column_stack(cols), y[k0:], rcond=None)[0]
