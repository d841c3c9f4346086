"""Compiled per-sample kernels (numba) with their numpy references beside them.

Each kernel is a plain function over float64 arrays and scalars that the cores call from their
per-sample paths: the RLS and projection updates, the minimum-variance law's sums, the linear
plants' state update (per sample, and over a block of known inputs: the open-loop runs), the
magnetostrictive stack's sample (its two hysteresis operators and linear paths), FIR and LMS
arithmetic and the delay lines' block push. Every kernel ``k``
exists twice:

* ``REFERENCE[k]``: numpy, vectorised, the one ``ANC_KERNELS=python`` selects;
* ``compiled()[k]``: explicit loops compiled by numba (``cache=True, nogil=True``, numpy's error
  model, no fastmath: no re-association, no contraction into FMA, IEEE NaN and inf). One kernel
  fuses on purpose: the ARX polynomials at a complex point (``arx_at``) reproduce numpy's
  complex product, which numpy's own loops fuse on CPUs with FMA (probed at import:
  ``NUMPY_CMUL_FUSED``).

Both do the same floating-point operations in the same order — every sum left to right from 0.0
(numpy's ``add.accumulate`` where the loops accumulate) — so they agree bit for bit, and a run
with either gives the same samples (``test/test_kernels.py``); the loops also run uncompiled as
``compiled()[k].py_func``. The fixed order is the point: a closed adaptive loop amplifies a
difference in the last bit to a visibly different trajectory, so a reference that summed in
another order (BLAS) could not check a kernel's run. The references are slower than the BLAS
calls the cores made before (a 200-parameter RLS update ≈ 100 µs instead of 10 µs).

The environment variable ``ANC_KERNELS`` (``numba``, the default, or ``python``) is read once,
at import; :func:`active` says which set the module's names (``rls_update``, …) are bound to.
numba is imported at the first need — :func:`ready`, which the cores call when they are built
(it also loads every kernel, so that no sample pays for it), or a first kernel call — so a
process that builds no core does not pay its import. Without numba (not installed, or failing
to import) the references are used and one warning line says so.

Compiled code is cached in ``$NUMBA_CACHE_DIR`` when the user set it, else in
``$XDG_CACHE_HOME/anc_suite/numba`` (``~/.cache/anc_suite/numba``); a cache directory that cannot
be written is not used (the kernels are then compiled in each process, nothing breaks).
``python -m anc_core.kernels --warm`` compiles every kernel into the cache (``make venv`` runs it)
and prints the compile time; ``--bench`` prints each kernel's µs per call, compiled against
reference.
"""
from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ['active', 'cache_dir', 'numba_available', 'warm', 'ready', 'bench_kernels', 'KERNEL_NAMES',
           'compiled', 'REFERENCE', 'RLS_OK', 'RLS_BAD_ERROR', 'RLS_SKIPPED', 'RLS_THETA_OVERFLOW',
           'RLS_P_LOST', 'MC_X', 'MC_XH', 'MC_D', 'MC_U', 'MC_DF', 'MC_YIN', 'MC_YF']

#: the ``rls_update`` status codes: done, non-finite a-priori error (nothing touched), skipped
#: (non-positive / non-finite innovation variance or gain: nothing touched), θ overflowed (θ
#: restored from ``prev``: the caller resets P), P lost (overflow or no positive diagonal: the
#: caller resets P; θ is updated)
RLS_OK, RLS_BAD_ERROR, RLS_SKIPPED, RLS_THETA_OVERFLOW, RLS_P_LOST = 0, 1, 2, 3, 4


def _default_cache_dir() -> str:
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'anc_suite', 'numba')


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
        return True
    except OSError:
        return False


_REQUESTED = os.environ.get('ANC_KERNELS', 'numba').strip().lower() or 'numba'
if _REQUESTED not in ('numba', 'python'):
    sys.stderr.write(f"anc_core.kernels: ANC_KERNELS={_REQUESTED!r} is not 'numba' or 'python'; "
                     f"using the compiled kernels\n")
    _REQUESTED = 'numba'

_CACHE_DIR = os.environ.get('NUMBA_CACHE_DIR') or _default_cache_dir()
_CACHE_OK = _writable(_CACHE_DIR)

# numba is imported at the first need (a core built, a kernel called), not with this module: a
# process that builds no core (a recorder, the command line) does not pay its import
_numba: Any = None
_NUMBA_ERROR: str | None = None
_TRIED = False


def _load_numba() -> bool:
    """Import numba once (NUMBA_CACHE_DIR set first, unless the user set it); False, with one
    warning line when the compiled kernels were asked for, if it fails."""
    global _numba, _NUMBA_ERROR, _TRIED
    if not _TRIED:
        _TRIED = True
        user_dir = bool(os.environ.get('NUMBA_CACHE_DIR'))
        if not user_dir and _CACHE_OK:
            os.environ['NUMBA_CACHE_DIR'] = _CACHE_DIR
        try:
            import numba
            if not user_dir and _CACHE_OK:        # numba imported earlier by someone else
                setattr(numba.config, 'CACHE_DIR', _CACHE_DIR)  # noqa: B010 - untyped config
            _numba = numba
        except Exception as exc:  # noqa: BLE001 - any import failure falls back to the references
            _NUMBA_ERROR = f'{type(exc).__name__}: {exc}'
            if _REQUESTED == 'numba':
                sys.stderr.write(f'anc_core.kernels: numba unavailable ({_NUMBA_ERROR}); running '
                                 f'the numpy reference kernels (pip install -r requirements.txt '
                                 f'for the compiled ones)\n')
    return _numba is not None


def _jit(fn: Callable) -> Callable:
    """numba.njit with the suite's options: numpy's error model, so that a float division by
    zero gives inf or NaN as in the numpy references (numba's default raises
    ZeroDivisionError)."""
    return _numba.njit(cache=_CACHE_OK, nogil=True, error_model='numpy')(fn)


def numba_available() -> bool:
    """numba imports (the compiled kernels exist); imports it on the first call."""
    return _load_numba()


def active() -> str:
    """``'numba'`` (compiled kernels) or ``'python'`` (the numpy references): ``ANC_KERNELS``,
    read at import, and whether numba imports."""
    return 'numba' if (_REQUESTED == 'numba' and _load_numba()) else 'python'


def cache_dir() -> str | None:
    """The directory the compiled kernels are cached in (None: not cached, e.g. read-only)."""
    return _CACHE_DIR if (_CACHE_OK and _load_numba()) else None


# -- sums in one fixed order ------------------------------------------------------------------
# Every sum runs left to right from 0.0, in the compiled loops and in the references alike
# (numpy's add.accumulate is sequential; 0.0 + the last partial sum equals the loop's value,
# zeros' signs included): the two implementations round identically, bit for bit.

def _seq_dot(a, a0, b, b0, n):
    """Σ_{i<n} a[a0+i]·b[b0+i], left to right from 0.0."""
    acc = 0.0
    for i in range(n):
        acc += a[a0 + i] * b[b0 + i]
    return acc


_seq_dot_nb: Callable = _seq_dot       # compiled by _compile (the loops call these names)


def _seq_sum_np(v) -> float:
    """Σ v left to right from 0.0 (numpy)."""
    return 0.0 + float(np.add.accumulate(v)[-1]) if v.size else 0.0


def _seq_dot_np(a, b) -> float:
    return _seq_sum_np(a * b)


def _seq_rows_np(M):
    """Row sums of M, each left to right from 0.0 (numpy)."""
    return 0.0 + np.add.accumulate(M, axis=1)[:, -1]


# -- RLS --------------------------------------------------------------------------------------
# The covariance is P = s·_P with _P Fortran-ordered and kept whole (anc_control.estimators.RLS):
# pφ = s·_P φ down the columns, the update adds the exactly symmetric term c·(pφ_i·pφ_j).

def _rls_scale(err, s, diag, trace_max):
    """The windup guard on trace(P) = s·diag; returns (status, err, s, windup)."""
    tr = s * diag
    windup = False
    if tr > trace_max:
        if math.isfinite(tr):
            s *= trace_max / tr
        else:                      # s/λ or the trace overflowed: set the trace directly
            s = trace_max / diag
        windup = True
    if not (0.0 < s < math.inf and 0.0 < diag < math.inf):
        return RLS_P_LOST, err, s, windup
    return RLS_OK, err, s, windup


_rls_scale_nb: Callable = _rls_scale


def _rls_update_ref(P, theta, prev, pphi, phi, y, err, have_err, lam, s, trace_max):
    """One RLS update in place (θ, _P, pφ; ``prev`` keeps θ before it); ``err`` is the a-priori
    error when ``have_err``, else computed. Returns (status, err, s, windup): see RLS_*."""
    if not have_err:
        err = y - _seq_dot_np(phi, theta)
        if not math.isfinite(err):
            return RLS_BAD_ERROR, err, s, False
    pphi[:] = _seq_rows_np(P * phi)
    pphi *= s
    denom = lam + _seq_dot_np(phi, pphi)
    if not (denom > 0.0 and math.isfinite(denom)):
        return RLS_SKIPPED, err, s, False
    gain = err / denom
    if not math.isfinite(gain):
        return RLS_SKIPPED, err, s, False
    prev[:] = theta
    theta += gain * pphi
    if not math.isfinite(_seq_sum_np(np.abs(theta))):
        theta[:] = prev
        return RLS_THETA_OVERFLOW, err, s, False
    c = -1.0 / (denom * s)
    P += c * np.outer(pphi, pphi)
    diag = _seq_sum_np(np.diagonal(P))
    if lam != 1.0:
        s /= lam
    return _rls_scale(err, s, diag, trace_max)


def _rls_update_loops(P, theta, prev, pphi, phi, y, err, have_err, lam, s, trace_max):
    n = theta.shape[0]
    if not have_err:
        err = y - _seq_dot_nb(phi, 0, theta, 0, n)
        if not math.isfinite(err):
            return RLS_BAD_ERROR, err, s, False
    for i in range(n):
        pphi[i] = 0.0
    for j in range(n):
        pj = phi[j]
        for i in range(n):
            pphi[i] += P[i, j] * pj
    for i in range(n):
        pphi[i] *= s
    denom = lam + _seq_dot_nb(phi, 0, pphi, 0, n)
    if not (denom > 0.0 and math.isfinite(denom)):
        return RLS_SKIPPED, err, s, False
    gain = err / denom
    if not math.isfinite(gain):
        return RLS_SKIPPED, err, s, False
    tot = 0.0
    for i in range(n):
        prev[i] = theta[i]
        theta[i] += gain * pphi[i]
        tot += abs(theta[i])
    if not math.isfinite(tot):
        for i in range(n):
            theta[i] = prev[i]
        return RLS_THETA_OVERFLOW, err, s, False
    c = -1.0 / (denom * s)
    diag = 0.0
    for j in range(n):
        pj = pphi[j]
        for i in range(n):
            P[i, j] += c * (pphi[i] * pj)
        diag += P[j, j]
    if lam != 1.0:
        s /= lam
    return _rls_scale_nb(err, s, diag, trace_max)


_rls_update_nb: Callable = _rls_update_loops


# -- projection (normalised gradient) ---------------------------------------------------------

def _projection_update_ref(theta, scratch, phi, y, eta, c):
    """θ += η φ e / (c + φᵀφ) in place; returns (status, err): 0 done, 1 non-finite error,
    2 step or result non-finite (θ untouched)."""
    err = y - _seq_dot_np(phi, theta)
    if not math.isfinite(err):
        return 1, err
    step = eta * err / (c + _seq_dot_np(phi, phi))
    if not math.isfinite(step):
        return 2, err
    scratch[:] = theta + step * phi
    if not math.isfinite(_seq_sum_np(np.abs(scratch))):
        return 2, err
    theta[:] = scratch
    return 0, err


def _projection_update_loops(theta, scratch, phi, y, eta, c):
    n = theta.shape[0]
    err = y - _seq_dot_nb(phi, 0, theta, 0, n)
    if not math.isfinite(err):
        return 1, err
    step = eta * err / (c + _seq_dot_nb(phi, 0, phi, 0, n))
    if not math.isfinite(step):
        return 2, err
    tot = 0.0
    for i in range(n):
        scratch[i] = theta[i] + step * phi[i]
        tot += abs(scratch[i])
    if not math.isfinite(tot):
        return 2, err
    for i in range(n):
        theta[i] = scratch[i]
    return 0, err


# -- the minimum-variance law's sums ----------------------------------------------------------

def _mv_sum_ref(th, n, yv, uv, mu):
    """Σ_{i<n} θ_i y_i + Σ_{j<mu} θ_{n+1+j} u_j (the MV law's numerator; mu = m − 1)."""
    num = _seq_dot_np(th[:n], yv[:n])
    if mu > 0:
        num += _seq_dot_np(th[n + 1:n + 1 + mu], uv[:mu])
    return num


def _mv_sum_loops(th, n, yv, uv, mu):
    num = _seq_dot_nb(th, 0, yv, 0, n)
    if mu > 0:
        num += _seq_dot_nb(th, n + 1, uv, 0, mu)
    return num


_mv_sum_nb: Callable = _mv_sum_loops


# -- the STR's sample: ARX histories, RLS, law ------------------------------------------------

def _str_rls_step_ref(ybuf, yp, ubuf, up, phi, u, y, P, theta, prev, pphi, lam, s, trace_max):
    """One sample of the direct STR on an RLS identifier: push u(k−1) into the input history
    (doubled ring buffer ubuf at position up, length m), form φ(k−1) = [y history, u history],
    update θ with y(k) (:func:`rls_update`), push y(k) into the output history (ybuf, yp, n)
    and return the law's sum over the new histories (:func:`mv_sum`). Returns (status, err, s,
    windup, yp, up, num)."""
    n = ybuf.shape[0] // 2
    m = ubuf.shape[0] // 2
    up = _push(ubuf, up, m, u)
    phi[:n] = ybuf[yp:yp + n]
    phi[n:] = ubuf[up:up + m]
    code, err, s, windup = _rls_update_ref(P, theta, prev, pphi, phi, y, 0.0, False, lam, s,
                                           trace_max)
    yp = _push(ybuf, yp, n, y)
    num = _mv_sum_ref(theta, n, ybuf[yp:yp + n], ubuf[up:up + m], m - 1)
    return code, err, s, windup, yp, up, num


def _str_regressor(ybuf, yp, ubuf, up, phi, u):
    """The STR kernels' first step: push u(k−1) into the input history (doubled ring buffer
    ubuf at position up) and form φ(k−1) = [y history, u history] in ``phi``; returns the new
    input position."""
    n = ybuf.shape[0] // 2
    m = ubuf.shape[0] // 2
    up = _push_nb(ubuf, up, m, u)
    for i in range(n):
        phi[i] = ybuf[yp + i]
    for i in range(m):
        phi[n + i] = ubuf[up + i]
    return up


_str_regressor_nb: Callable = _str_regressor


def _str_rls_step_loops(ybuf, yp, ubuf, up, phi, u, y, P, theta, prev, pphi, lam, s, trace_max):
    n = ybuf.shape[0] // 2
    m = ubuf.shape[0] // 2
    up = _str_regressor_nb(ybuf, yp, ubuf, up, phi, u)
    code, err, s, windup = _rls_update_nb(P, theta, prev, pphi, phi, y, 0.0, False, lam, s,
                                          trace_max)
    yp = _push_nb(ybuf, yp, n, y)
    num = _mv_sum_nb(theta, n, ybuf[yp:yp + n], ubuf[up:up + m], m - 1)
    return code, err, s, windup, yp, up, num


def _str_dstep_step_ref(ybuf, yp, ubuf, up, phi, ring, ri, filled, oldv, u, y, P, theta, prev,
                        pphi, lam, s, trace_max):
    """One sample of the d-step STR on an RLS identifier (:class:`anc_control.dstep.
    DStepTracker`): push u(k−1), form φ(k−1), keep it in the ring of the last d−1 regressors
    (``ring``, next row ``ri``, ``filled`` rows held) and update θ with the one of d−1 samples
    earlier (copied into ``oldv``) and y(k) — no update while the ring fills — then push y(k) and
    return the law's sum. Returns (status, err, s, windup, yp, up, ri, filled, num); status −1:
    no update."""
    n = ybuf.shape[0] // 2
    m = ubuf.shape[0] // 2
    up = _push(ubuf, up, m, u)
    phi[:n] = ybuf[yp:yp + n]
    phi[n:] = ubuf[up:up + m]
    rows = ring.shape[0]
    have_old = filled == rows
    if have_old:
        oldv[:] = ring[ri]
    ring[ri] = phi
    ri = (ri + 1) % rows
    filled = min(filled + 1, rows)
    code, err, windup = -1, math.nan, False
    if have_old:
        code, err, s, windup = _rls_update_ref(P, theta, prev, pphi, oldv, y, 0.0, False, lam, s,
                                               trace_max)
    yp = _push(ybuf, yp, n, y)
    num = _mv_sum_ref(theta, n, ybuf[yp:yp + n], ubuf[up:up + m], m - 1)
    return code, err, s, windup, yp, up, ri, filled, num


def _str_dstep_step_loops(ybuf, yp, ubuf, up, phi, ring, ri, filled, oldv, u, y, P, theta, prev,
                          pphi, lam, s, trace_max):
    n = ybuf.shape[0] // 2
    m = ubuf.shape[0] // 2
    up = _str_regressor_nb(ybuf, yp, ubuf, up, phi, u)
    rows = ring.shape[0]
    have_old = filled == rows
    if have_old:
        for i in range(n + m):
            oldv[i] = ring[ri, i]
    for i in range(n + m):
        ring[ri, i] = phi[i]
    ri = (ri + 1) % rows
    filled = min(filled + 1, rows)
    code = -1
    err = math.nan
    windup = False
    if have_old:
        code, err, s, windup = _rls_update_nb(P, theta, prev, pphi, oldv, y, 0.0, False, lam, s,
                                              trace_max)
    yp = _push_nb(ybuf, yp, n, y)
    num = _mv_sum_nb(theta, n, ybuf[yp:yp + n], ubuf[up:up + m], m - 1)
    return code, err, s, windup, yp, up, ri, filled, num


# -- linear plants ----------------------------------------------------------------------------

def _add_columns(MT, row0, x, acc):
    """acc[i] += Σ_j MT[row0 + j, i]·x[j], j ascending (a matrix given transposed, by its
    columns)."""
    for j in range(x.shape[0]):
        xj = x[j]
        for i in range(acc.shape[0]):
            acc[i] += MT[row0 + j, i] * xj


_add_columns_nb: Callable = _add_columns


def _linear_advance_ref(AT, x, B, u, Bsrc, src, cu, cd):
    """x ← A x + B u (+ Bsrc·src when src ≠ 0) in place, A given as Aᵀ (C order: its rows are
    A's columns, which the loop runs down); returns (cu·x, cd·x)."""
    v = _seq_rows_np(AT.T * x) + B * u
    if src != 0.0:
        v += Bsrc * src
    x[:] = v
    return _seq_dot_np(cu, v), _seq_dot_np(cd, v)


def _linear_advance_loops(AT, x, B, u, Bsrc, src, cu, cd):
    n = x.shape[0]
    new = np.zeros(n)
    _add_columns_nb(AT, 0, x, new)
    yu = 0.0
    d = 0.0
    for i in range(n):
        v = new[i] + B[i] * u
        if src != 0.0:
            v += Bsrc[i] * src
        x[i] = v
        yu += cu[i] * v
        d += cd[i] * v
    return yu, d


_linear_advance_nb: Callable = _linear_advance_loops


def _linear_block_ref(AT, x, B, u, cu, cd, yu, d, ph, inc, wrap):
    """:func:`_linear_advance_ref` (without a source) for each input of the block ``u``: yu[i],
    d[i] = (cu·x, cd·x) after input i; and the reference's phase advanced by ``inc`` a sample,
    kept in (−π, π] (``wrap`` = 2π): returns the last phase."""
    for i in range(u.shape[0]):
        yu[i], d[i] = _linear_advance_ref(AT, x, B, u[i], B, 0.0, cu, cd)
        ph = ph + inc
        if ph > 0.5 * wrap:
            ph = ph - wrap
    return ph


def _linear_block_loops(AT, x, B, u, cu, cd, yu, d, ph, inc, wrap):
    for t in range(u.shape[0]):
        yu[t], d[t] = _linear_advance_nb(AT, x, B, u[t], B, 0.0, cu, cd)
        ph = ph + inc
        if ph > 0.5 * wrap:
            ph = ph - wrap
    return ph


# -- the magnetostrictive stack ----------------------------------------------------------------
# Two linear paths, each behind a Prandtl–Ishlinskii hysteresis (anc_plants.magnetostrictive):
# H[v] = w0·v + Σ w_i·p_i with the plays p_i ← min(max(p_i, v − r_i), v + r_i), summed left to
# right from w0·v. The disturbance's field drive is sampled at ``ns`` sub-steps a sample.

def _play_ref(v, r, w, w0, st, on):
    """H[v] with the plays ``st`` updated in place (numpy); v itself when ``on`` is False."""
    if not on:
        return v
    st[:] = np.minimum(np.maximum(st, v - r), v + r)
    return float(np.add.accumulate(np.concatenate(([w0 * v], w * st)))[-1])


def _stack_advance_ref(PhiT, HT, Bu, xu, xd, e, u, u_path, th, w, amp, s, r, pw, w0, stu, std,
                       on, iy):
    """One sample of the stack in place: with ``u_path``, xu ← Φ xu + Bu·H_u[u]; then the
    disturbance's drive e_j = H_d[amp·sin(θ + w (j + ½)) + s] at the ns sub-steps and
    xd ← [Φ G] [xd; e] (``HT`` = [Φ G]ᵀ, ``PhiT`` = Φᵀ). H_u and H_d are two operators of the
    same plays (radii ``r``, weights ``pw``, ``w0``), each with its own states (``stu``,
    ``std``). Returns (xu[iy], xd[iy], θ + w·ns)."""
    if u_path:
        h = _play_ref(u, r, pw, w0, stu, on)
        xu[:] = _seq_rows_np(PhiT.T * xu) + Bu * h
    ns = e.shape[0]
    for j in range(ns):
        e[j] = _play_ref(amp * math.sin(th + w * (j + 0.5)) + s, r, pw, w0, std, on)
    xd[:] = _seq_rows_np(HT.T * np.concatenate((xd, e)))
    return float(xu[iy]), float(xd[iy]), th + w * ns


def _play(v, r, w, w0, st, on):
    if not on:
        return v
    out = w0 * v
    for i in range(st.shape[0]):
        lo = v - r[i]
        hi = v + r[i]
        p = st[i]
        if p < lo:
            p = lo
        if p > hi:
            p = hi
        st[i] = p
        out += w[i] * p
    return out


_play_nb: Callable = _play


def _stack_advance_loops(PhiT, HT, Bu, xu, xd, e, u, u_path, th, w, amp, s, r, pw, w0, stu, std,
                         on, iy):
    n = xu.shape[0]
    if u_path:
        h = _play_nb(u, r, pw, w0, stu, on)
        new = np.zeros(n)
        _add_columns_nb(PhiT, 0, xu, new)
        for i in range(n):
            xu[i] = new[i] + Bu[i] * h
    ns = e.shape[0]
    for j in range(ns):
        e[j] = _play_nb(amp * math.sin(th + w * (j + 0.5)) + s, r, pw, w0, std, on)
    acc = np.zeros(n)
    _add_columns_nb(HT, 0, xd, acc)
    _add_columns_nb(HT, n, e, acc)
    for i in range(n):
        xd[i] = acc[i]
    return xu[iy], xd[iy], th + w * ns


# -- FIR / LMS / delay lines ------------------------------------------------------------------

def _dot_ref(a, b):
    """aᵀb (an FIR output: weights · newest-first history)."""
    return _seq_dot_np(a, b)


def _dot_loops(a, b):
    return _seq_dot_nb(a, 0, b, 0, a.shape[0])


def _axpy_ref(w, g, x):
    """w ← w + g·x in place (an LMS / FxLMS weight update)."""
    w += g * x


def _axpy_loops(w, g, x):
    for i in range(w.shape[0]):
        w[i] += g * x[i]


def _delay_push_block_ref(buf, p, L, xs):
    """Push xs (oldest first) into a doubled ring buffer of length L at position p; returns the
    new position (anc_control.delayline.DelayLine)."""
    for x in xs:
        p -= 1
        if p < 0:
            p = L - 1
        buf[p] = x
        buf[p + L] = x
    return p


_delay_push_block_loops = _delay_push_block_ref


def _fir_push_ref(w, buf, p, L, x):
    """Push x into the delay line (buf, p, L); returns (new position, w · [x(k), x(k−1), …])."""
    p -= 1
    if p < 0:
        p = L - 1
    buf[p] = x
    buf[p + L] = x
    return p, _seq_dot_np(w, buf[p:p + L])


def _fir_push_loops(w, buf, p, L, x):
    p -= 1
    if p < 0:
        p = L - 1
    buf[p] = x
    buf[p + L] = x
    return p, _seq_dot_nb(w, 0, buf, p, L)


def _fir_block_ref(w, buf, p, L, xs, out):
    """FIR filter a block: each x of xs pushed as by :func:`fir_push`, out[k] its output;
    returns the new position."""
    for k in range(xs.shape[0]):
        p, out[k] = _fir_push_ref(w, buf, p, L, float(xs[k]))
    return p


def _fir_block_loops(w, buf, p, L, xs, out):
    for k in range(xs.shape[0]):
        p -= 1
        if p < 0:
            p = L - 1
        buf[p] = xs[k]
        buf[p + L] = xs[k]
        out[k] = _seq_dot_nb(w, 0, buf, p, L)
    return p


# -- the PDC's sample: prewhitened regression with the tone notch, RLS, FxLMS -----------------
# (anc_control.pdc.PlantDisturbanceCanceler; the common path of every study row: the other
# regressors, the projection estimator, a change detector, bad samples, external models and the
# offline controller stay in Python)

#: ``pdc_identify`` status: done; a model copy left its plausibility bound (nothing after the
#: copies was done: the caller restarts the copies and finishes the sample itself)
PDC_OK, PDC_COPY_BOUND = 0, 1


def _push(buf, p, L, x):
    """Push x into a doubled ring buffer of length L at position p; returns the new position."""
    p -= 1
    if p < 0:
        p = L - 1
    buf[p] = x
    buf[p + L] = x
    return p


_push_nb: Callable = _push


def _arx_copy_ref(th, n, ybuf, yp, ubuf, up, u):
    """An output-error ARX copy's step (:meth:`anc_control.armax.ArxModel.step`): push u, return
    ŷ = θ_a·[ŷ history] + θ_b·[u history] and push it. Returns (ŷ, yp, up)."""
    Ly = ybuf.shape[0] // 2
    Lu = ubuf.shape[0] // 2
    up = _push(ubuf, up, Lu, u)
    yhat = _seq_dot_np(th[:n], ybuf[yp:yp + Ly]) + _seq_dot_np(th[n:], ubuf[up:up + Lu])
    return yhat, _push(ybuf, yp, Ly, yhat), up


def _arx_copy_loops(th, n, ybuf, yp, ubuf, up, u):
    Ly = ybuf.shape[0] // 2
    Lu = ubuf.shape[0] // 2
    up = _push_nb(ubuf, up, Lu, u)
    yhat = _seq_dot_nb(th, 0, ybuf, yp, Ly) + _seq_dot_nb(th, n, ubuf, up, Lu)
    return yhat, _push_nb(ybuf, yp, Ly, yhat), up


_arx_copy_nb: Callable = _arx_copy_loops


def _notch_fit(vh, vp, v, nn, nd, lam, h):
    """The tone notch's forgetting least squares (h₁ = 2 cos ω̂, h₂ = −1) on the noise-model
    signal v, then v pushed into its history (vh, vp); returns (nn, nd, vp). Scalar code: the
    reference and the compiled loops are this one function (compiled by :func:`compiled`)."""
    L = vh.shape[0] // 2
    v0 = vh[vp]
    nn = lam * nn + (v + vh[vp + 1]) * v0
    nd = lam * nd + v0 * v0
    if not (math.isfinite(nn) and math.isfinite(nd)):
        nn = 0.0
        nd = 0.0
        for i in range(2 * L):
            vh[i] = 0.0
        vp = 0
    if nd > 0.0:
        q = nn / nd
        h[0] = 2.0 if q > 2.0 else (-2.0 if q < -2.0 else q)
        h[1] = -1.0
    vp -= 1                       # the push (_push, inlined: this function is compiled as is)
    if vp < 0:
        vp = L - 1
    vh[vp] = v
    vh[vp + L] = v
    return nn, nd, vp


_notch_fit_nb: Callable = _notch_fit


def _pdc_identify_ref(y, u_last, c, scheme, n, rho, rho2, bound, noise_lam, nn, nd, lam, s,
                      trace_max, phi, tg, h, r, uin, uin_p, din, din_p, zh, zh_p, zf, zf_p, wf,
                      wf_p, vh, vh_p, cuy, cuy_p, cuu, cuu_p, ccy, ccy_p, ccu, ccu_p, P, theta,
                      prev, pphi):
    """The plant-model half of a PDC sample (scheme 0 A, 1 B, 2 C), prewhitened by the tone
    notch H = 1 − h₁q⁻¹ − h₂q⁻² (pole-zero with radius ``rho`` > 0), on a good y: push u(k−1),
    the filtered input wf, φ(k−1) = [zf history, wf history], the model copies ŷ_u (and ŷ_c in
    scheme C); within the copies' bound: the target, the RLS update (:func:`rls_update`), the
    notch fit on z (skipped when φ or the target is non-finite), zf and z pushed. Returns
    (status, ŷ_u, ŷ_c, target, rls status, err, s, windup, nn, nd, uin_p, wf_p, zh_p, zf_p, vh_p,
    cuy_p, cuu_p, ccy_p, ccu_p)."""
    m = phi.shape[0] - n
    uin_p = _push(uin, uin_p, uin.shape[0] // 2, u_last)
    if scheme == 0:
        fw = uin[uin_p] - _seq_dot_np(h, uin[uin_p + 1:uin_p + 3])
    else:
        fw = din[din_p] - _seq_dot_np(h, din[din_p + 1:din_p + 3])
    if rho > 0.0:
        r[0] = rho * h[0]
        r[1] = rho2 * h[1]
        fw += _seq_dot_np(r, wf[wf_p:wf_p + 2])
    wf_p = _push(wf, wf_p, wf.shape[0] // 2, fw)
    phi[:n] = zf[zf_p:zf_p + n]
    phi[n:] = wf[wf_p:wf_p + m]
    yu, cuy_p, cuu_p = _arx_copy_ref(tg, n, cuy, cuy_p, cuu, cuu_p, u_last)
    yc = 0.0
    if scheme == 2:
        yc, ccy_p, ccu_p = _arx_copy_ref(tg, n, ccy, ccy_p, ccu, ccu_p, c)
    yw = yu if scheme == 0 else 0.0
    if not (-bound <= yu <= bound and -bound <= yc <= bound and -bound <= yw <= bound):
        return (PDC_COPY_BOUND, yu, yc, 0.0, RLS_OK, 0.0, s, False, nn, nd, uin_p, wf_p, zh_p,
                zf_p, vh_p, cuy_p, cuu_p, ccy_p, ccu_p)
    z = y - yc
    target = z - _seq_dot_np(h, zh[zh_p:zh_p + 2])
    if rho > 0.0:
        target += _seq_dot_np(r, zf[zf_p:zf_p + 2])
    code, err, s, windup = _rls_update_ref(P, theta, prev, pphi, phi, target, 0.0, False, lam, s,
                                           trace_max)
    if code != RLS_BAD_ERROR or (math.isfinite(target) and bool(np.isfinite(phi).all())):
        nn, nd, vh_p = _notch_fit(vh, vh_p, z, nn, nd, noise_lam, h)
    zf_p = _push(zf, zf_p, zf.shape[0] // 2, target)
    zh_p = _push(zh, zh_p, zh.shape[0] // 2, z)
    return (PDC_OK, yu, yc, target, code, err, s, windup, nn, nd, uin_p, wf_p, zh_p, zf_p, vh_p,
            cuy_p, cuu_p, ccy_p, ccu_p)


def _pdc_identify_loops(y, u_last, c, scheme, n, rho, rho2, bound, noise_lam, nn, nd, lam, s,
                        trace_max, phi, tg, h, r, uin, uin_p, din, din_p, zh, zh_p, zf, zf_p, wf,
                        wf_p, vh, vh_p, cuy, cuy_p, cuu, cuu_p, ccy, ccy_p, ccu, ccu_p, P, theta,
                        prev, pphi):
    m = phi.shape[0] - n
    uin_p = _push_nb(uin, uin_p, uin.shape[0] // 2, u_last)
    if scheme == 0:
        fw = uin[uin_p] - _seq_dot_nb(h, 0, uin, uin_p + 1, 2)
    else:
        fw = din[din_p] - _seq_dot_nb(h, 0, din, din_p + 1, 2)
    if rho > 0.0:
        r[0] = rho * h[0]
        r[1] = rho2 * h[1]
        fw += _seq_dot_nb(r, 0, wf, wf_p, 2)
    wf_p = _push_nb(wf, wf_p, wf.shape[0] // 2, fw)
    for i in range(n):
        phi[i] = zf[zf_p + i]
    for i in range(m):
        phi[n + i] = wf[wf_p + i]
    yu, cuy_p, cuu_p = _arx_copy_nb(tg, n, cuy, cuy_p, cuu, cuu_p, u_last)
    yc = 0.0
    if scheme == 2:
        yc, ccy_p, ccu_p = _arx_copy_nb(tg, n, ccy, ccy_p, ccu, ccu_p, c)
    yw = yu if scheme == 0 else 0.0
    if not (-bound <= yu <= bound and -bound <= yc <= bound and -bound <= yw <= bound):
        return (PDC_COPY_BOUND, yu, yc, 0.0, RLS_OK, 0.0, s, False, nn, nd, uin_p, wf_p, zh_p,
                zf_p, vh_p, cuy_p, cuu_p, ccy_p, ccu_p)
    z = y - yc
    target = z - _seq_dot_nb(h, 0, zh, zh_p, 2)
    if rho > 0.0:
        target += _seq_dot_nb(r, 0, zf, zf_p, 2)
    code, err, s, windup = _rls_update_nb(P, theta, prev, pphi, phi, target, 0.0, False, lam, s,
                                          trace_max)
    fit = code != RLS_BAD_ERROR or math.isfinite(target)
    if code == RLS_BAD_ERROR and fit:
        for i in range(n + m):
            if not math.isfinite(phi[i]):
                fit = False
                break
    if fit:
        nn, nd, vh_p = _notch_fit_nb(vh, vh_p, z, nn, nd, noise_lam, h)
    zf_p = _push_nb(zf, zf_p, zf.shape[0] // 2, target)
    zh_p = _push_nb(zh, zh_p, zh.shape[0] // 2, z)
    return (PDC_OK, yu, yc, target, code, err, s, windup, nn, nd, uin_p, wf_p, zh_p, zf_p, vh_p,
            cuy_p, cuu_p, ccy_p, ccu_p)


def _fxlms_arx_step_ref(g, xl, xl_p, xbl, xbl_p, th, n, ay, ay_p, au, au_p, x, last_x, adapt, e,
                        eta, normalized, eps, leak, pushed):
    """One FxLMS sample with an ARX secondary-path copy (:class:`anc_control.fir.FxLMS`:
    ``push_reference(x)``, ``adapt(e)`` when ``adapt``, ``output()``): x̄ = P̂[x] from x up to
    k−1 (``last_x``), g ← (1 − γ)g + μ e x̄-line (normalised: no step until the line is full).
    Returns (c, x̄, xl_p, xbl_p, ay_p, au_p, pushed)."""
    L = g.shape[0]
    xl_p = _push(xl, xl_p, L, x)
    xbar, ay_p, au_p = _arx_copy_ref(th, n, ay, ay_p, au, au_p, last_x)
    xbl_p = _push(xbl, xbl_p, L, xbar)
    if pushed < L:
        pushed += 1
    if adapt:
        xb = xbl[xbl_p:xbl_p + L]
        mu = eta
        step = True
        if normalized:
            if pushed < L:
                step = False
            else:
                mu = eta / (eps + _seq_dot_np(xb, xb))
        if step:
            if leak:
                g *= 1.0 - leak
            g += (mu * e) * xb
    return _seq_dot_np(g, xl[xl_p:xl_p + L]), xbar, xl_p, xbl_p, ay_p, au_p, pushed


def _fxlms_arx_step_loops(g, xl, xl_p, xbl, xbl_p, th, n, ay, ay_p, au, au_p, x, last_x, adapt,
                          e, eta, normalized, eps, leak, pushed):
    L = g.shape[0]
    xl_p = _push_nb(xl, xl_p, L, x)
    xbar, ay_p, au_p = _arx_copy_nb(th, n, ay, ay_p, au, au_p, last_x)
    xbl_p = _push_nb(xbl, xbl_p, L, xbar)
    if pushed < L:
        pushed += 1
    if adapt:
        mu = eta
        step = True
        if normalized:
            if pushed < L:
                step = False
            else:
                mu = eta / (eps + _seq_dot_nb(xbl, xbl_p, xbl, xbl_p, L))
        if step:
            if leak:
                for i in range(L):
                    g[i] *= 1.0 - leak
            a = mu * e
            for i in range(L):
                g[i] += a * xbl[xbl_p + i]
    return _seq_dot_nb(g, 0, xl, xl_p, L), xbar, xl_p, xbl_p, ay_p, au_p, pushed


# -- the multichannel FxLMS (anc_control.multichannel.MultichannelFxLMS) ---------------------
# S: the M × K path models lag-major (M, L, K); W: (K, J, ℓ). The histories are doubled rings,
# newest first (anc_control.multichannel._Ring): buffers of 2n rows, their positions in
# ``pos`` (MC_X, MC_XH, MC_D, MC_U, MC_DF, MC_YIN, MC_YF); the window of the n newest rows is
# buf[p:p+n]. Rows: x (J), x̂ (M, K, J), δ and u (K), H[δ] (K), y and H[y] (M).

MC_X, MC_XH, MC_D, MC_U, MC_DF, MC_YIN, MC_YF = range(7)


def _mc_at(pos, slot, n):
    """The position after a push into a ring of n rows."""
    p = pos[slot] - 1
    if p < 0:
        p = n - 1
    pos[slot] = p
    return p


_mc_at_nb: Callable = _mc_at       # compiled by compiled() (the loops call these names)


def _mc_notch(v0, v1, v2, o0, o1, h, rho):
    """One output of the tone notch (1 − h q⁻¹ + q⁻²)/(1 − ρh q⁻¹ + ρ² q⁻²): inputs v(k),
    v(k−1), v(k−2), past outputs o(k−1), o(k−2); scalars (the loops) or arrays (the references),
    in one order of operations."""
    r = v0 - h * v1 + v2
    if rho > 0.0:
        r = r + rho * h * o0 - rho * rho * o1
    return r


_mc_notch_nb: Callable = _mc_notch


def _mc_lag_sums(S, m, B, b0, col, out):
    """out[k] = Σ_i S[m, i, k]·B[b0 + i, c] over the lags i, left to right from 0.0, with c = k
    (col < 0) or c = col: four actuators' sums side by side in registers (independent chains),
    each in the reference's order."""
    L, K = S.shape[1], S.shape[2]
    k = 0
    while k + 4 <= K:
        a0 = a1 = a2 = a3 = 0.0
        if col < 0:
            for i in range(L):
                a0 += S[m, i, k] * B[b0 + i, k]
                a1 += S[m, i, k + 1] * B[b0 + i, k + 1]
                a2 += S[m, i, k + 2] * B[b0 + i, k + 2]
                a3 += S[m, i, k + 3] * B[b0 + i, k + 3]
        else:
            for i in range(L):
                b = B[b0 + i, col]
                a0 += S[m, i, k] * b
                a1 += S[m, i, k + 1] * b
                a2 += S[m, i, k + 2] * b
                a3 += S[m, i, k + 3] * b
        out[k] = a0
        out[k + 1] = a1
        out[k + 2] = a2
        out[k + 3] = a3
        k += 4
    while k < K:
        a0 = 0.0
        c = k if col < 0 else col
        for i in range(L):
            a0 += S[m, i, k] * B[b0 + i, c]
        out[k] = a0
        k += 1


_mc_lag_sums_nb: Callable = _mc_lag_sums


def _mc_models_ref(S, xb, xhb, db, dfb, yinb, yfb, pos, y, x, good, notch, h, rho, fit, mu_s,
                   eps, f):
    """The first half of a sample: with ``notch`` y(k) (a bad one: the last held) and H[y](k)
    into their rings; f = y − Ŝ[δ] (0 for a bad sample); the filtered references
    x̂[m, k, j] = Σ_i S[m, i, k]·x_j(k−1−i) and x(k) (0 for a bad sample) into their rings; with
    ``fit`` the notch-prewhitened NLMS S += (μ_s/(ε + ‖Df‖²))·g_m·Df, g = H[y] − S·Df (before
    the update). Every sum over (lag, actuator) runs over the lags for each actuator, then over
    the actuators. Returns False when S is no longer finite."""
    M, L, K = S.shape

    def paths(A):           # Σ_k Σ_i S[m, i, k]·A[i, k] per sensor, in that order
        return _seq_rows_np(0.0 + np.add.accumulate(S * A[None, :, :], axis=1)[:, -1, :])

    px, pd, pdf = pos[MC_X], pos[MC_D], pos[MC_DF]
    D, Df, xw = db[pd:pd + L], dfb[pdf:pdf + L], xb[px:px + L]
    target = None
    if notch:
        newest = y if good else yinb[pos[MC_YIN]].copy()
        p = _mc_at(pos, MC_YIN, yinb.shape[0] // 2)
        yinb[p] = newest
        yinb[p + yinb.shape[0] // 2] = newest
        v, o = yinb[p:p + 3], yfb[pos[MC_YF]:pos[MC_YF] + 2]
        target = _mc_notch(v[0], v[1], v[2], o[0], o[1], h, rho)
        q = _mc_at(pos, MC_YF, yfb.shape[0] // 2)
        yfb[q] = target
        yfb[q + yfb.shape[0] // 2] = target
    f[:] = y - paths(D) if good else 0.0
    xh = np.empty((M, K, xb.shape[1]))
    for j in range(xb.shape[1]):
        xh[:, :, j] = 0.0 + np.add.accumulate(S * xw[:, j][None, :, None], axis=1)[:, -1, :]
    p = _mc_at(pos, MC_X, xb.shape[0] // 2)
    xb[p] = x if good else 0.0
    xb[p + xb.shape[0] // 2] = xb[p]
    p = _mc_at(pos, MC_XH, xhb.shape[0] // 2)
    xhb[p] = xh
    xhb[p + xhb.shape[0] // 2] = xh
    if not fit or target is None:
        return True
    g = target - paths(Df)
    dd = _seq_sum_np(0.0 + np.add.accumulate(Df * Df, axis=0)[-1])
    if dd > 0.0:
        S += ((mu_s / (eps + dd)) * g)[:, None, None] * Df[None, :, :]
    return bool(np.isfinite(S).all())


def _mc_models_loops(S, xb, xhb, db, dfb, yinb, yfb, pos, y, x, good, notch, h, rho, fit, mu_s,
                     eps, f):
    M, L, K = S.shape
    J = xb.shape[1]
    px, pd, pdf = pos[MC_X], pos[MC_D], pos[MC_DF]
    target = np.zeros(M)
    if notch:
        ny = yinb.shape[0] // 2
        old = pos[MC_YIN]
        p = _mc_at_nb(pos, MC_YIN, ny)
        for m in range(M):
            v = y[m] if good else yinb[old, m]
            yinb[p, m] = v
            yinb[p + ny, m] = v
        nf = yfb.shape[0] // 2
        o = pos[MC_YF]
        for m in range(M):
            target[m] = _mc_notch_nb(yinb[p, m], yinb[p + 1, m], yinb[p + 2, m], yfb[o, m],
                                     yfb[o + 1, m], h, rho)
        q = _mc_at_nb(pos, MC_YF, nf)
        for m in range(M):
            yfb[q, m] = target[m]
            yfb[q + nf, m] = target[m]
    per = np.empty(K)
    for m in range(M):
        _mc_lag_sums_nb(S, m, db, pd, -1, per)
        acc = 0.0
        for k in range(K):
            acc += per[k]
        f[m] = y[m] - acc if good else 0.0
    nx = xb.shape[0] // 2
    nh = xhb.shape[0] // 2
    ph = _mc_at_nb(pos, MC_XH, nh)
    for j in range(J):
        for m in range(M):
            _mc_lag_sums_nb(S, m, xb, px, j, per)
            for k in range(K):
                xhb[ph, m, k, j] = per[k]
                xhb[ph + nh, m, k, j] = per[k]
    p = _mc_at_nb(pos, MC_X, nx)
    for j in range(J):
        v = x[j] if good else 0.0
        xb[p, j] = v
        xb[p + nx, j] = v
    if not (fit and notch):
        return True
    sq = np.zeros(K)
    for i in range(L):
        for k in range(K):
            sq[k] += dfb[pdf + i, k] * dfb[pdf + i, k]
    dd = 0.0
    for k in range(K):
        dd += sq[k]
    ok = True
    if dd > 0.0:
        coef = mu_s / (eps + dd)
        for m in range(M):
            _mc_lag_sums_nb(S, m, dfb, pdf, -1, per)
            acc = 0.0
            for k in range(K):
                acc += per[k]
            gm = coef * (target[m] - acc)
            for i in range(L):
                for k in range(K):
                    v = S[m, i, k] + gm * dfb[pdf + i, k]
                    S[m, i, k] = v
                    if v - v != 0.0:        # inf or NaN
                        ok = False
        return ok
    for m in range(M):
        for i in range(L):
            for k in range(K):
                if S[m, i, k] - S[m, i, k] != 0.0:
                    return False
    return True


def _mc_output_ref(W, f, xhb, xb, db, ub, dfb, pos, delta, mu, normalized, adapt, eps, gain,
                   umin, umax, good, notch, h, rho, u):
    """The second half: with ``adapt`` the FxLMS step W[k, j, l] −= s·Σ_m f_m·x̂[l, m, k, j]
    (over the sensors; s = μ/(ε + ‖x̂‖²) normalised, the squares left to right in memory order,
    else μ); c[k] = Σ_j Σ_l W[k, j, l]·x_j(k−l) (0 for a bad sample; non-finite: W and c set
    to 0); u = gain·c + δ clipped to [umin, umax]; δ and u into their rings and, with
    ``notch``, H[δ]. Returns (the clipped entries, whether W was reset)."""
    K, J, ell = W.shape
    Xh = xhb[pos[MC_XH]:pos[MC_XH] + ell]
    xwin = xb[pos[MC_X]:pos[MC_X] + ell]
    if adapt:
        step = mu / (eps + _seq_dot_np(Xh.reshape(-1), Xh.reshape(-1))) if normalized else mu
        grad = 0.0 + np.add.accumulate(f[None, :, None, None] * Xh, axis=1)[:, -1]   # (ℓ, K, J)
        W -= step * grad.transpose(1, 2, 0)
    c = _seq_rows_np((W * xwin.T[None, :, :]).reshape(K, J * ell)) if good else np.zeros(K)
    reset = not bool(np.isfinite(c).all())
    if reset:
        W[:] = 0.0
        c = np.zeros(K)
    u[:] = c * gain + delta
    sat = int(np.count_nonzero((u > umax) | (u < umin)))
    np.clip(u, umin, umax, out=u)
    for buf, slot, row in ((db, MC_D, delta), (ub, MC_U, u)):
        n = buf.shape[0] // 2
        p = _mc_at(pos, slot, n)
        buf[p] = row
        buf[p + n] = row
    if notch:
        p, q = pos[MC_D], pos[MC_DF]
        v, o = db[p:p + 3], dfb[q:q + 2]
        r = _mc_notch(v[0], v[1], v[2], o[0], o[1], h, rho)
        n = dfb.shape[0] // 2
        p = _mc_at(pos, MC_DF, n)
        dfb[p] = r
        dfb[p + n] = r
    return sat, reset


def _mc_output_loops(W, f, xhb, xb, db, ub, dfb, pos, delta, mu, normalized, adapt, eps, gain,
                     umin, umax, good, notch, h, rho, u):
    K, J, ell = W.shape
    M = f.shape[0]
    ph, px = pos[MC_XH], pos[MC_X]
    if adapt:
        step = mu
        if normalized:
            vv = 0.0
            for a in range(ell):
                for m in range(M):
                    for k in range(K):
                        for j in range(J):
                            vv += xhb[ph + a, m, k, j] * xhb[ph + a, m, k, j]
            step = mu / (eps + vv)
        g = np.empty((K, J))
        for a in range(ell):
            g[:] = 0.0
            for m in range(M):
                fm = f[m]
                for k in range(K):
                    for j in range(J):
                        g[k, j] += fm * xhb[ph + a, m, k, j]
            for k in range(K):
                for j in range(J):
                    W[k, j, a] = W[k, j, a] - step * g[k, j]
    c = np.zeros(K)
    reset = False
    if good:
        for k in range(K):
            acc = 0.0
            for j in range(J):
                for a in range(ell):
                    acc += W[k, j, a] * xb[px + a, j]
            c[k] = acc
            if not math.isfinite(acc):
                reset = True
    if reset:
        W[:] = 0.0
        c[:] = 0.0
    sat = 0
    for k in range(K):
        v = c[k] * gain + delta[k]
        if v > umax or v < umin:
            sat += 1
            v = umax if v > umax else umin
        u[k] = v
    nd = db.shape[0] // 2
    p = _mc_at_nb(pos, MC_D, nd)
    for k in range(K):
        db[p, k] = delta[k]
        db[p + nd, k] = delta[k]
    nu = ub.shape[0] // 2
    q = _mc_at_nb(pos, MC_U, nu)
    for k in range(K):
        ub[q, k] = u[k]
        ub[q + nu, k] = u[k]
    if notch:
        o = pos[MC_DF]
        n = dfb.shape[0] // 2
        r = _mc_at_nb(pos, MC_DF, n)
        for k in range(K):
            v = _mc_notch_nb(db[p, k], db[p + 1, k], db[p + 2, k], dfb[o, k], dfb[o + 1, k], h,
                             rho)
            dfb[r, k] = v
            dfb[r + n, k] = v
    return sat, reset


# -- the pole test's exact step (anc_control.poles) --------------------------------------------

def _schur_cohn_ref(c):
    """Schur–Cohn step-down of c(z) = 1 + c_1 z⁻¹ + … + c_n z⁻ⁿ (``c`` = [c_1 … c_n], not
    changed): True when every root has modulus < 1. Each step c' = (c − k c̃)/(1 − k²) element
    by element (the same IEEE operations in either implementation: the same answer)."""
    cl = c.tolist()
    for i in range(len(cl), 0, -1):
        k = cl[i - 1]
        if not -1.0 < k < 1.0:
            return False
        if i > 1:                     # |k| < 1: k·k < 1, the divisor is positive
            d = 1.0 - k * k
            cl = [(cl[j] - k * cl[i - 2 - j]) / d for j in range(i - 1)]
    return True


def _schur_cohn_loops(c):
    n = c.shape[0]
    a = c.copy()
    b = np.empty(n)
    for i in range(n, 0, -1):
        k = a[i - 1]
        if not -1.0 < k < 1.0:
            return False
        if i > 1:
            d = 1.0 - k * k
            for j in range(i - 1):
                b[j] = (a[j] - k * a[i - 2 - j]) / d
            for j in range(i - 1):
                a[j] = b[j]
    return True


def _poles_inside_scaled_ref(a, scale):
    """Whether every root of z^n − a_1 z^(n−1) − … − a_n lies inside the radius r whose powers
    ``scale`` = [r, r², …, rⁿ] are: c_i = −a_i / r^i, then the sufficient test Σ|c_i| < 1 −
    1e-9, else the exact step-down (:func:`_schur_cohn_ref`). The answer is the step-down's
    (the sum test accepts only with a margin the step-down also accepts)."""
    c = -a / scale
    if not np.isfinite(c).all():
        return False
    with np.errstate(over='ignore', invalid='ignore'):
        if _seq_sum_np(np.abs(c)) < 1.0 - 1e-9:
            return True
    return _schur_cohn_ref(c)


def _poles_inside_scaled_loops(a, scale):
    n = a.shape[0]
    c = np.empty(n)
    s = 0.0
    for i in range(n):
        c[i] = -a[i] / scale[i]
        if not math.isfinite(c[i]):
            return False
        s += abs(c[i])
    if s < 1.0 - 1e-9:
        return True
    return _schur_cohn_nb(c)


_schur_cohn_nb: Callable = lambda c: _schur_cohn_ref(c)   # noqa: E731 - bound in compiled()


def _pole_bound_ref(a, lo, hi, iters):
    """Bisection of the largest pole modulus ρ of z^n − a_1 z^(n−1) − … − a_n, given lo ≤ ρ
    (not every pole inside lo) and hi > ρ (every pole inside hi): ``iters`` halvings, each a pole
    test at the midpoint r (powers r, r², … by repeated multiplication, then as
    :func:`_poles_inside_scaled_ref`); returns the final hi, an upper bound of ρ within
    (hi − lo) / 2^iters."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if _poles_inside_scaled_ref(a, np.multiply.accumulate(np.full(a.size, mid))):
            hi = mid
        else:
            lo = mid
    return hi


def _pole_bound_loops(a, lo, hi, iters):
    n = a.shape[0]
    scale = np.empty(n)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        p = mid
        scale[0] = p
        for i in range(1, n):
            p = p * mid
            scale[i] = p
        if _poles_inside_scaled_nb(a, scale):
            hi = mid
        else:
            lo = mid
    return hi


_poles_inside_scaled_nb: Callable = lambda a, s: _poles_inside_scaled_ref(a, s)  # noqa: E731


# -- a real polynomial at a complex point (the models' frequency responses) -------------------
# np.polyval's Horner step y <- y*z + p_i runs through numpy's complex multiply, which on CPUs
# with FMA numpy's dispatch fuses: re = fma(yr, zr, -(yi*zi)), im = fma(yr, zi, yi*zr). The
# loops reproduce whichever product numpy computes here (``fused``, probed once: NUMPY_CMUL_FUSED)
# with an exact fused multiply-add, so kernel and reference agree bit for bit.

def _fma_exact(x, y, z):
    """x·y + z rounded once (exact rational arithmetic; the loops' helper run uncompiled)."""
    from fractions import Fraction
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return x * y + z
    return float(Fraction(x) * Fraction(y) + Fraction(z))


def _numpy_cmul_fused() -> bool:
    """Whether numpy's complex128 product rounds each part once (its FMA loops)."""
    a, b = complex(0.1, 0.7), complex(-0.3, 1.9)
    for _ in range(64):
        got = complex(np.asarray(a) * np.asarray(b))
        if got != a * b:
            return got == complex(_fma_exact(a.real, b.real, -(a.imag * b.imag)),
                                  _fma_exact(a.real, b.imag, a.imag * b.real))
        a, b = complex(a.imag + 0.013, a.real * 1.37), complex(b.real * 0.71 + 0.1, b.imag - 0.37)
    return False


#: numpy's complex product on this CPU is fused (probed at import)
NUMPY_CMUL_FUSED = _numpy_cmul_fused()


def _arx_at_ref(ths, n, m, zr, zi, fused, out):
    """The frequency responses B/A at z⁻¹ = zr + j·zi of the ARX models θ = [a_1..a_n,
    b_1..b_m] (the rows of ``ths``), as numpy computes them: A = 1 − Σ a_i z⁻ⁱ and B = Σ b_j z⁻ʲ
    by ``np.polyval``, the quotient by numpy's complex division; row r of ``out`` = (real,
    imag), NaN where A vanishes (``fused``: the loops' switch for numpy's product, see
    NUMPY_CMUL_FUSED)."""
    z = np.asarray(complex(zr, zi))
    for r in range(ths.shape[0]):
        th = ths[r]
        den = np.asarray(np.polyval(np.concatenate(([1.0], -th[:n]))[::-1], z))
        num = np.asarray(np.polyval(np.concatenate(([0.0], th[n:n + m]))[::-1], z))
        q = complex(math.nan, math.nan) if den == 0 else complex(num / den)
        out[r, 0], out[r, 1] = q.real, q.imag


_fma_nb: Callable = _fma_exact


def _horner_step(yr, yi, zr, zi, c, fused):
    """One step y ← y·z + c of np.polyval (c real), numpy's complex product."""
    if fused:
        tr = _fma_nb(yr, zr, -(yi * zi))
        ti = _fma_nb(yr, zi, yi * zr)
    else:
        tr = yr * zr - yi * zi
        ti = yr * zi + yi * zr
    return tr + c, ti + 0.0


def _cdiv_numpy(a, b, c, d):
    """(a + jb) / (c + jd) as numpy's complex division computes it (Smith's method, one
    reciprocal; the caller excludes c = d = 0)."""
    if abs(c) >= abs(d):
        rat = d / c
        scl = 1.0 / (c + d * rat)
        return (a + b * rat) * scl, (b - a * rat) * scl
    rat = c / d
    scl = 1.0 / (d + c * rat)
    return (a * rat + b) * scl, (b * rat - a) * scl


def _arx_at_loops(ths, n, m, zr, zi, fused, out):
    # A's coefficients highest power first: −a_n … −a_1, 1; B's: b_m … b_1, 0
    for r in range(ths.shape[0]):
        dr = 0.0
        di = 0.0
        for i in range(n):
            dr, di = _horner_step_nb(dr, di, zr, zi, -ths[r, n - 1 - i], fused)
        dr, di = _horner_step_nb(dr, di, zr, zi, 1.0, fused)
        nr = 0.0
        ni = 0.0
        for i in range(m):
            nr, ni = _horner_step_nb(nr, ni, zr, zi, ths[r, n + m - 1 - i], fused)
        nr, ni = _horner_step_nb(nr, ni, zr, zi, 0.0, fused)
        if dr == 0.0 and di == 0.0:
            out[r, 0] = math.nan
            out[r, 1] = math.nan
        else:
            out[r, 0], out[r, 1] = _cdiv_nb(nr, ni, dr, di)


_cdiv_nb: Callable = _cdiv_numpy


_horner_step_nb: Callable = _horner_step


def _make_fma() -> Callable:
    """A compiled exact fused multiply-add (LLVM's llvm.fma), callable from numba and Python."""
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def fma(typingctx, x, y, z):
        def codegen(context, builder, signature, args):
            return builder.fma(*args)
        return types.float64(types.float64, types.float64, types.float64), codegen

    def fma_f64(x, y, z):
        return fma(x, y, z)  # type: ignore[call-arg]  # (typingctx is numba's)
    return _jit(fma_f64)


KERNEL_NAMES = ('rls_update', 'projection_update', 'mv_sum', 'str_rls_step', 'str_dstep_step',
                'linear_advance',
                'linear_block', 'dot',
                'axpy', 'delay_push_block', 'fir_push', 'fir_block', 'arx_copy', 'pdc_identify',
                'fxlms_arx_step', 'schur_cohn', 'arx_at', 'poles_inside_scaled', 'pole_bound',
                'stack_advance', 'mc_models', 'mc_output')

#: the numpy references, by kernel name
REFERENCE: dict[str, Callable] = {
    'rls_update': _rls_update_ref, 'projection_update': _projection_update_ref,
    'mv_sum': _mv_sum_ref, 'str_rls_step': _str_rls_step_ref,
    'str_dstep_step': _str_dstep_step_ref,
    'linear_advance': _linear_advance_ref, 'linear_block': _linear_block_ref, 'dot': _dot_ref,
    'axpy': _axpy_ref, 'delay_push_block': _delay_push_block_ref, 'fir_push': _fir_push_ref,
    'fir_block': _fir_block_ref, 'arx_copy': _arx_copy_ref, 'pdc_identify': _pdc_identify_ref,
    'fxlms_arx_step': _fxlms_arx_step_ref, 'schur_cohn': _schur_cohn_ref,
    'arx_at': _arx_at_ref, 'poles_inside_scaled': _poles_inside_scaled_ref,
    'pole_bound': _pole_bound_ref, 'stack_advance': _stack_advance_ref,
    'mc_models': _mc_models_ref, 'mc_output': _mc_output_ref}

_COMPILED: dict[str, Callable] = {}

_LOOPS: dict[str, Callable] = {
    'rls_update': _rls_update_loops, 'projection_update': _projection_update_loops,
    'mv_sum': _mv_sum_loops, 'str_rls_step': _str_rls_step_loops,
    'str_dstep_step': _str_dstep_step_loops,
    'linear_advance': _linear_advance_loops, 'linear_block': _linear_block_loops, 'dot': _dot_loops,
    'axpy': _axpy_loops,
    'delay_push_block': _delay_push_block_loops, 'fir_push': _fir_push_loops,
    'fir_block': _fir_block_loops, 'arx_copy': _arx_copy_loops, 'pdc_identify': _pdc_identify_loops,
    'fxlms_arx_step': _fxlms_arx_step_loops, 'schur_cohn': _schur_cohn_loops,
    'arx_at': _arx_at_loops, 'poles_inside_scaled': _poles_inside_scaled_loops,
    'pole_bound': _pole_bound_loops, 'stack_advance': _stack_advance_loops,
    'mc_models': _mc_models_loops, 'mc_output': _mc_output_loops}


def compiled() -> dict[str, Callable]:
    """The compiled kernels (numba dispatchers: ``.py_func`` is the loop), by name; imports
    numba and makes them on the first call (RuntimeError without numba)."""
    global _seq_dot_nb, _rls_scale_nb, _rls_update_nb, _mv_sum_nb, _push_nb, _arx_copy_nb
    global _notch_fit_nb, _linear_advance_nb, _fma_nb, _horner_step_nb, _schur_cohn_nb
    global _poles_inside_scaled_nb, _cdiv_nb, _str_regressor_nb, _play_nb, _add_columns_nb
    global _mc_at_nb, _mc_lag_sums_nb, _mc_notch_nb
    if not _COMPILED:
        if not _load_numba():
            raise RuntimeError(f'the compiled kernels need numba ({_NUMBA_ERROR})')
        # the helpers first: the loops that call them are compiled against these globals
        _seq_dot_nb = _jit(_seq_dot)
        _fma_nb = _make_fma()
        _horner_step_nb = _jit(_horner_step)
        _cdiv_nb = _jit(_cdiv_numpy)
        _schur_cohn_nb = _jit(_schur_cohn_loops)
        _poles_inside_scaled_nb = _jit(_poles_inside_scaled_loops)
        _rls_scale_nb = _jit(_rls_scale)
        _rls_update_nb = _jit(_rls_update_loops)
        _mv_sum_nb = _jit(_mv_sum_loops)
        _push_nb = _jit(_push)
        _str_regressor_nb = _jit(_str_regressor)
        _arx_copy_nb = _jit(_arx_copy_loops)
        _notch_fit_nb = _jit(_notch_fit)
        _add_columns_nb = _jit(_add_columns)
        _linear_advance_nb = _jit(_linear_advance_loops)
        _play_nb = _jit(_play)
        _mc_at_nb = _jit(_mc_at)
        _mc_notch_nb = _jit(_mc_notch)
        _mc_lag_sums_nb = _jit(_mc_lag_sums)
        made = {'rls_update': _rls_update_nb, 'mv_sum': _mv_sum_nb, 'arx_copy': _arx_copy_nb,
                'linear_advance': _linear_advance_nb, 'schur_cohn': _schur_cohn_nb,
                'poles_inside_scaled': _poles_inside_scaled_nb}
        _COMPILED.update({name: made.get(name) or _jit(fn) for name, fn in _LOOPS.items()})
    return _COMPILED


def _bind() -> dict[str, Callable]:
    """Bind the module's kernel names to the active set; returns it."""
    table = compiled() if active() == 'numba' else REFERENCE
    globals().update(table)
    return table


def _first_call(name: str) -> Callable:
    """What a kernel name is bound to until the first call: bind the active set, then call."""
    def call(*args):
        return _bind()[name](*args)
    call.__name__ = name
    return call


_START = REFERENCE if _REQUESTED == 'python' else {n: _first_call(n) for n in KERNEL_NAMES}
rls_update = _START['rls_update']
projection_update = _START['projection_update']
mv_sum = _START['mv_sum']
str_rls_step = _START['str_rls_step']
str_dstep_step = _START['str_dstep_step']
linear_advance = _START['linear_advance']
linear_block = _START['linear_block']
dot = _START['dot']
axpy = _START['axpy']
delay_push_block = _START['delay_push_block']
fir_push = _START['fir_push']
fir_block = _START['fir_block']
arx_copy = _START['arx_copy']
pdc_identify = _START['pdc_identify']
fxlms_arx_step = _START['fxlms_arx_step']
schur_cohn = _START['schur_cohn']
arx_at = _START['arx_at']
poles_inside_scaled = _START['poles_inside_scaled']
pole_bound = _START['pole_bound']
stack_advance = _START['stack_advance']
mc_models = _START['mc_models']
mc_output = _START['mc_output']


# -- warm-up and micro-benchmarks -------------------------------------------------------------

def _sample_args(name: str, n: int, rng: np.random.Generator) -> tuple:
    """Arguments of the types the cores pass, for kernel ``name`` at size n."""
    v = rng.standard_normal
    if name == 'rls_update':
        return (np.asfortranarray(np.eye(n) * 1000.0), np.zeros(n), np.empty(n), np.empty(n), v(n),
                float(v()), 0.0, False, 1.0, 1.0, 1e4 * n * 1000.0)
    if name == 'projection_update':
        return (np.zeros(n), np.empty(n), v(n), float(v()), 0.5, 1.0)
    if name == 'mv_sum':
        return (v(2 * n), n, v(n), v(n), n - 1)
    if name == 'str_rls_step':
        m = n
        return (np.zeros(2 * n), 0, np.zeros(2 * m), 0, np.zeros(n + m), float(v()), float(v()),
                np.asfortranarray(np.eye(n + m) * 1000.0), np.zeros(n + m), np.empty(n + m),
                np.empty(n + m), 1.0, 1.0, 1e4 * (n + m) * 1000.0)
    if name == 'str_dstep_step':
        m, d = n, 4
        return (np.zeros(2 * n), 0, np.zeros(2 * m), 0, np.zeros(n + m), np.zeros((d - 1, n + m)),
                0, d - 1, np.zeros(n + m), float(v()), float(v()),
                np.asfortranarray(np.eye(n + m) * 1000.0), np.zeros(n + m), np.empty(n + m),
                np.empty(n + m), 1.0, 1.0, 1e4 * (n + m) * 1000.0)
    if name == 'linear_advance':
        return (0.9 * np.eye(n), v(n), v(n), float(v()), v(n), 0.0, v(n), v(n))
    if name == 'linear_block':
        return (0.9 * np.eye(n), v(n), v(n), v(64), v(n), v(n), np.empty(64), np.empty(64), 0.0,
                0.01, 2.0 * math.pi)
    if name in ('dot',):
        return (v(n), v(n))
    if name == 'axpy':
        return (v(n), float(v()), v(n))
    if name == 'delay_push_block':
        return (np.zeros(2 * n), 0, n, v(64))
    if name == 'fir_push':
        return (v(n), np.zeros(2 * n), 0, n, float(v()))
    if name == 'fir_block':
        return (v(n), np.zeros(2 * n), 0, n, v(64), np.empty(64))
    if name == 'arx_copy':
        return (0.1 * v(2 * n), n, np.zeros(2 * n), 0, np.zeros(2 * n), 0, float(v()))
    if name == 'pdc_identify':
        m, L = n, max(n, 3)
        z = np.zeros
        return (float(v()), float(v()), float(v()), 1, n, 0.9, 0.81, 1e6, 0.999, 0.0, 0.0, 1.0,
                1.0, 1e4 * (n + m) * 1000.0, z(n + m), 0.1 * v(n + m), z(2), z(2), z(2 * L), 0,
                v(2 * L), 0, z(2 * L), 0, z(2 * L), 0, z(2 * L), 0, z(4), 0, z(2 * n), 0, z(2 * m),
                0, z(2 * n), 0, z(2 * m), 0, np.asfortranarray(np.eye(n + m) * 1000.0), z(n + m),
                np.empty(n + m), np.empty(n + m))
    if name == 'fxlms_arx_step':        # n: the FIR's length; an ARX copy of orders ≤ 11
        L, na = n, min(n, 11)
        return (v(L), np.zeros(2 * L), 0, np.zeros(2 * L), 0, 0.1 * v(2 * na), na,
                np.zeros(2 * na), 0, np.zeros(2 * na), 0, float(v()), float(v()), True, float(v()),
                1e-3, False, 1e-6, 0.0, 0)
    if name == 'schur_cohn':
        return (0.5 * v(n) / n,)
    if name == 'poles_inside_scaled':
        return (0.5 * v(n) / n, 0.999 ** np.arange(1, n + 1))
    if name == 'pole_bound':
        return (0.5 * v(n) / n, 0.999, 1.0 / 0.999, 8)
    if name == 'arx_at':
        return (0.1 * v((2, 2 * n)), n, n, math.cos(0.3), -math.sin(0.3), NUMPY_CMUL_FUSED,
                np.empty((2, 2)))
    if name == 'stack_advance':         # n: the disturbance's sub-steps
        r = np.array([0.5, 1.0, 1.5, 2.0])
        return (0.5 * np.eye(4), 0.1 * v((4 + n, 4)), v(4), np.zeros(4), np.zeros(4), np.zeros(n),
                float(v()), True, 0.0, 0.05, 4.0, 0.0, r, np.full(4, 0.1), 0.6, np.zeros(4),
                np.zeros(4), True, 2)
    if name in ('mc_models', 'mc_output'):   # n: the models' lags; 4 × 4, one reference, ℓ 4
        M, K, ell = 4, 4, 4
        z = np.zeros
        rings = (z((2 * max(ell, n + 1), 1)), z((2 * ell, M, K, 1)), z((2 * (n + 1), K)),
                 z((2 * n, K)), z((2 * max(n, 2), K)), z((6, M)), z((4, M)), z(7, dtype=np.int64))
        if name == 'mc_models':
            xb, xhb, db, _ub, dfb, yinb, yfb, pos = rings
            return (0.01 * v((M, n, K)), xb, xhb, db, dfb, yinb, yfb, pos, v(M), v(1), True,
                    True, 1.8, 0.99, True, 0.05, 1e-12, np.empty(M))
        xb, xhb, db, ub, dfb, _yinb, _yfb, pos = rings
        return (z((K, 1, ell)), v(M), xhb, xb, db, ub, dfb, pos, v(K), 0.02, True, True, 1e-12,
                1.0, -5.0, 5.0, True, True, 1.8, 0.99, np.empty(K))
    raise KeyError(name)


def _read_only(a):
    v = a.view()
    v.flags.writeable = False
    return v


#: kernels whose array arguments may come read-only (a model θ from a message, a history view)
_READ_ONLY_ARGS = {'mv_sum': (0, 2, 3), 'dot': (0, 1), 'fir_push': (0,), 'arx_at': (0,),
                   'poles_inside_scaled': (0,), 'pole_bound': (0,)}


def warm(verbose: bool = False) -> dict[str, float]:
    """Compile (or load from the cache) every kernel for the argument types the cores pass
    (also with read-only inputs where a core may pass them); returns the seconds each took (0
    without numba). The first call of the first kernel in a process also sets numba up."""
    out: dict[str, float] = {}
    rng = np.random.default_rng(0)
    table = compiled() if numba_available() else {}
    for name in KERNEL_NAMES:
        t0 = time.perf_counter()
        if table:
            fn = table[name]
            fn(*_sample_args(name, 4, rng))
            if name in _READ_ONLY_ARGS:
                args = list(_sample_args(name, 4, rng))
                for i in _READ_ONLY_ARGS[name]:
                    args[i] = _read_only(args[i])
                fn(*args)
        out[name] = time.perf_counter() - t0
        if verbose:
            print(f'{name:18s} {out[name]:.3f} s')
    return out


_READY = False


def ready() -> None:
    """Load the compiled kernels once per process (from the cache; compiled if it is empty), so
    that no sample pays it: the cores call this when they are built (an estimator, a plant),
    before their first sample. Nothing to do with the references."""
    global _READY
    table = _bind()
    if not _READY:
        _READY = True
        if table is not REFERENCE:
            warm()


def bench_kernels(sizes: dict[str, int] | None = None, repeat: int = 2000) -> list[dict]:
    """µs per call of each kernel, compiled and reference, on the same arguments (called from
    Python once per sample, as the cores do)."""
    sizes = {'rls_update': 22, 'projection_update': 22, 'mv_sum': 11, 'str_rls_step': 11,
             'str_dstep_step': 15,
             'linear_advance': 8, 'linear_block': 8, 'arx_copy': 11, 'pdc_identify': 11,
             'fxlms_arx_step': 150, 'schur_cohn': 100, 'arx_at': 100, 'poles_inside_scaled': 100,
             'pole_bound': 100,
             'dot': 150, 'axpy': 150, 'delay_push_block': 150, 'fir_push': 150, 'fir_block': 150,
             'stack_advance': 2, 'mc_models': 255, 'mc_output': 255, **(sizes or {})}
    rows = []
    for name in KERNEL_NAMES:
        n = sizes[name]
        res = {}
        for impl, fn in (('numba', compiled()[name]), ('python', REFERENCE[name])):
            args = _sample_args(name, n, np.random.default_rng(1))
            fn(*args)
            best = math.inf
            for _ in range(5):
                t0 = time.perf_counter_ns()
                for _ in range(repeat // 5):
                    fn(*args)
                best = min(best, (time.perf_counter_ns() - t0) / (repeat // 5) / 1e3)
            res[impl] = best
        per = 64 if name in ('delay_push_block', 'fir_block', 'linear_block') else 1
        rows.append({'kernel': name, 'size': n, 'samples_per_call': per,
                     'numba_us': res['numba'] / per, 'python_us': res['python'] / per,
                     'ratio': res['python'] / res['numba']})
    return rows


def _main(argv: list[str] | None = None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog='python -m anc_core.kernels',
                                description='Compile the compiled kernels into the cache (--warm) '
                                            'or time them against their references (--bench).')
    p.add_argument('--warm', action='store_true', help='compile every kernel into the cache')
    p.add_argument('--bench', action='store_true', help='µs per call, compiled vs reference')
    args = p.parse_args(argv)
    from anc_core import kernels as mod  # the importable module (its cache entries), not __main__
    if args.warm or not args.bench:
        t0 = time.perf_counter()
        mod.warm()
        where = mod.cache_dir() or 'not cached (cache directory not writable)'
        state = 'compiled' if mod.numba_available() else 'numba unavailable: nothing to compile'
        print(f'anc_core.kernels: {len(mod.KERNEL_NAMES)} kernels {state} in '
              f'{time.perf_counter() - t0:.2f} s; cache: {where}')
    if args.bench:
        for r in mod.bench_kernels():
            print(f"{r['kernel']:18s} n={r['size']:<4d} numba {r['numba_us']:8.3f} us  "
                  f"python {r['python_us']:8.3f} us  ratio {r['ratio']:6.1f}")
    return 0


if __name__ == '__main__':
    sys.exit(_main())
