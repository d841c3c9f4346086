"""The compiled kernels (anc_core.kernels) against their references.

Each compiled kernel gives its numpy reference's result bit for bit (the same operations in the
same order), and its own loops' run uncompiled (``py_func``), on random inputs, bad samples and
live changes of its settings; ``simulate`` with the compiled kernels equals
``ANC_KERNELS=python`` (run in a subprocess) sample for sample; the package keeps working with an
unwritable cache directory and without numba.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anc_control.estimators import RLS, Projection
from anc_core import kernels as K
from anc_plants import make_plant

ROOT = Path(__file__).resolve().parents[1]
HYP = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

needs_numba = pytest.mark.skipif(not K.numba_available(), reason='numba is not installed')


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / max(1e-300, float(np.abs(b).max())))


def _rls_state(n, delta, rng):
    P = np.asfortranarray(np.eye(n) * delta)
    return P, np.zeros(n), np.empty(n), np.empty(n)


def _run_rls(fn, phis, ys, delta, lams, trace_max, check=None):
    """Feed a stream through one rls_update implementation (λ may change every sample: a live
    change); returns θ, s·P, the statuses, errors and windups. ``check(state, args, result)`` is
    called after each update with the state before it."""
    n = phis.shape[1]
    P, theta, prev, pphi = _rls_state(n, delta, None)
    s = 1.0
    codes, errs, winds = [], [], []
    for phi, y, lam in zip(phis, ys, lams, strict=True):
        before = (P.copy(), theta.copy(), s)
        args = (phi, float(y), 0.0, False, float(lam))
        res = fn(P, theta, prev, pphi, *args, s, trace_max)
        if check is not None:
            check(before, args, res, P, theta)
        code, err, s_new, windup = res
        codes.append(int(code))
        errs.append(float(err))
        winds.append(bool(windup))
        if code == K.RLS_OK:
            s = s_new
        elif code in (K.RLS_THETA_OVERFLOW, K.RLS_P_LOST):
            P[:] = np.eye(n) * delta
            s = 1.0
    return theta, P * s, codes, errs, winds


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 16), steps=st.integers(1, 30),
       delta=st.floats(0.1, 1e3), lam=st.floats(0.9, 1.0), scale=st.floats(0.01, 10.0),
       tight=st.booleans(), live=st.booleans())
def test_rls_kernel_equals_loops_and_reference(seed, n, steps, delta, lam, scale, tight, live):
    """Over a stream: the compiled kernel equals its loops bit for bit and keeps P exactly
    symmetric; at every update the reference, started from the same state, gives the same
    status, error, scale, windup, θ and P bit for bit."""
    rng = np.random.default_rng(seed)
    phis = scale * rng.standard_normal((steps, n))
    ys = phis @ rng.standard_normal(n) + 0.1 * rng.standard_normal(steps)
    # a live change of λ halfway (the settings are arguments of every call)
    lams = np.where(np.arange(steps) < steps // 2, lam, 1.0) if live else np.full(steps, lam)
    trace_max = 0.5 * n * delta if tight else 1e4 * n * max(delta, 1.0)

    def check(before, args, res, P, theta):
        P0, th0, s0 = before
        Pr, thr, prev, pphi = P0.copy(order='F'), th0.copy(), np.empty(n), np.empty(n)
        ref = K.REFERENCE['rls_update'](Pr, thr, prev, pphi, *args, s0, trace_max)
        assert res == ref
        assert np.array_equal(P, Pr) and np.array_equal(theta, thr)

    got = _run_rls(K.compiled()['rls_update'], phis, ys, delta, lams, trace_max, check)
    loops = _run_rls(K.compiled()['rls_update'].py_func, phis, ys, delta, lams, trace_max)
    for a, b in zip(got, loops, strict=True):          # bit for bit
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert np.array_equal(got[1], got[1].T)


@needs_numba
@pytest.mark.parametrize('bad', ['nan-phi', 'inf-y', 'overflow'])
def test_rls_kernel_bad_samples_match_reference(bad):
    """A non-finite regressor or measurement: status 'bad error', nothing touched; a finite one
    whose step overflows θ: θ restored. Both implementations agree on each."""
    n = 6
    rng = np.random.default_rng(3)
    phi = rng.standard_normal(n)
    y = 1.0
    if bad == 'nan-phi':
        phi[2] = math.nan
    elif bad == 'inf-y':
        y = math.inf
    else:
        phi = np.full(n, 1e200)
        y = 1e300
    out = {}
    for name, fn in (('numba', K.compiled()['rls_update']), ('python', K.REFERENCE['rls_update'])):
        P, theta, prev, pphi = _rls_state(n, 1e3, None)
        theta[:] = 0.5
        P0, th0 = P.copy(), theta.copy()
        code, err, s, _ = fn(P, theta, prev, pphi, phi, y, 0.0, False, 1.0, 1.0, 1e9)
        out[name] = code
        assert np.array_equal(theta, th0)
        if code == K.RLS_BAD_ERROR:
            assert np.array_equal(P, P0) and not math.isfinite(err)
    assert out['numba'] == out['python']
    assert out['numba'] == (K.RLS_BAD_ERROR if bad != 'overflow' else K.RLS_SKIPPED)


def _use(monkeypatch, impl: str) -> None:
    """Bind the kernel names the cores call to one implementation (as ANC_KERNELS does)."""
    table = K.compiled() if impl == 'numba' else K.REFERENCE
    for name in K.KERNEL_NAMES:
        monkeypatch.setattr(K, name, table[name])


@needs_numba
@pytest.mark.parametrize('reset_threshold', [0.0, 25.0])
@pytest.mark.parametrize('forgetting', [1.0, 0.99])
def test_rls_class_compiled_equals_reference(monkeypatch, reset_threshold, forgetting):
    """The estimator class on either implementation: θ, P, the error sequence and every
    counter bit for bit, through a jump in the system (change detection), a live change of λ,
    the windup guard and a bad sample (ValueError, nothing changed); and to rounding the
    textbook formulas' covariance (symmetric by construction)."""
    rng = np.random.default_rng(11)
    n, steps = 12, 600
    phis = rng.standard_normal((steps, n))
    th_true = np.where(np.arange(steps)[:, None] < 300, 1.0, -2.0) * rng.standard_normal(n)
    ys = np.einsum('ij,ij->i', phis, th_true) + 0.01 * rng.standard_normal(steps)
    runs = {}
    for impl in ('numba', 'python'):
        _use(monkeypatch, impl)
        est = RLS(n, delta=100.0, forgetting=forgetting, trace_max=1e3,
                  reset_threshold=reset_threshold)
        errs = []
        for k in range(steps):
            if k == 400:
                est.forgetting = 0.995              # a live change
            if k == 450:
                before = est.theta.copy()
                with pytest.raises(ValueError):
                    est.update(np.full(n, math.nan), 1.0)
                assert np.array_equal(est.theta, before)
            errs.append(est.update(phis[k], ys[k]))
        runs[impl] = (est.theta.copy(), est.P.copy(), np.array(errs),
                      (est.windup_events, est.skipped, est.resets, est.change_resets))
    a, b = runs['numba'], runs['python']
    assert a[3] == b[3] and a[3][0] > 0
    assert all(np.array_equal(x, y) for x, y in zip(a[:3], b[:3], strict=True))
    assert np.array_equal(a[1], a[1].T)


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), steps=st.integers(1, 30),
       eta=st.floats(0.01, 1.99), c=st.floats(0.1, 10.0), scale=st.floats(0.01, 1e3))
def test_projection_kernel_equals_loops_and_reference(seed, n, steps, eta, c, scale):
    rng = np.random.default_rng(seed)
    phis = scale * rng.standard_normal((steps, n))
    ys = phis @ rng.standard_normal(n)
    res = {}
    for name, fn in (('numba', K.compiled()['projection_update']),
                     ('loops', K.compiled()['projection_update'].py_func),
                     ('python', K.REFERENCE['projection_update'])):
        theta, scratch = np.zeros(n), np.empty(n)
        out = [fn(theta, scratch, phi, float(y), eta, c) for phi, y in zip(phis, ys, strict=True)]
        res[name] = (theta, [o[0] for o in out], np.array([o[1] for o in out]))
    for other in ('loops', 'python'):
        assert res['numba'][1] == res[other][1]
        assert np.array_equal(res['numba'][0], res[other][0])
        assert np.array_equal(res['numba'][2], res[other][2])


@needs_numba
@pytest.mark.parametrize('impl', ['numba', 'python'])
def test_projection_class_bad_sample_policy(monkeypatch, impl):
    """Non-finite data raise (θ untouched); a finite sample whose step overflows is skipped."""
    _use(monkeypatch, impl)
    for _ in range(1):
        p = Projection(3)
        with pytest.raises(ValueError):
            p.update([1.0, math.inf, 0.0], 1.0)
        p.theta[:] = 1e308
        assert not math.isfinite(p.update([1e10, 1e10, 1e10], 0.0))
        assert p.skipped == 1 and np.all(p.theta == 1e308)


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), m=st.integers(1, 60))
def test_mv_sum_dot_axpy_fir(seed, n, m):
    rng = np.random.default_rng(seed)
    th = rng.standard_normal(n + m)
    yv, uv = rng.standard_normal(n), rng.standard_normal(m)
    for name, args in (('mv_sum', (th, n, yv, uv, m - 1)), ('dot', (yv, rng.standard_normal(n)))):
        got = K.compiled()[name](*args)
        assert got == K.compiled()[name].py_func(*args) == K.REFERENCE[name](*args)
    w1, w2 = yv.copy(), yv.copy()
    x = rng.standard_normal(n)
    K.compiled()['axpy'](w1, 0.3, x)
    K.REFERENCE['axpy'](w2, 0.3, x)
    assert np.array_equal(w1, w2)           # one multiply-add per element: the same rounding
    # an FIR over a block equals pushing its samples one by one, in both implementations
    L = n
    xs = rng.standard_normal(m)
    outs = {}
    for name, impl in (('numba', K.compiled()), ('python', K.REFERENCE)):
        buf, out = np.zeros(2 * L), np.empty(m)
        p = impl['fir_block'](yv, buf, 0, L, xs, out)
        buf2, p2, out2 = np.zeros(2 * L), 0, np.empty(m)
        for k in range(m):
            p2, out2[k] = impl['fir_push'](yv, buf2, p2, L, float(xs[k]))
        assert p == p2 and np.array_equal(buf, buf2) and np.array_equal(out, out2)
        outs[name] = out
    assert np.array_equal(outs['numba'], outs['python'])


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), src=st.sampled_from([0.0, 0.7]))
def test_linear_advance_kernel(seed, n, src):
    rng = np.random.default_rng(seed)
    A = 0.3 * rng.standard_normal((n, n))
    B, Bs, cu, cd = (rng.standard_normal(n) for _ in range(4))
    x1 = rng.standard_normal(n)
    x2, x3 = x1.copy(), x1.copy()
    AT = np.ascontiguousarray(A.T)
    for k in range(20):
        u = float(np.sin(k))
        a = K.compiled()['linear_advance'](AT, x1, B, u, Bs, src, cu, cd)
        b = K.compiled()['linear_advance'].py_func(AT, x2, B, u, Bs, src, cu, cd)
        c = K.REFERENCE['linear_advance'](AT, x3, B, u, Bs, src, cu, cd)
        assert a == b == c and np.array_equal(x1, x2) and np.array_equal(x1, x3)


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), ns=st.integers(1, 8), n_play=st.integers(1, 6),
       on=st.booleans(), src=st.sampled_from([0.0, 0.3]))
def test_stack_advance_kernel(seed, ns, n_play, on, src):
    """The stack's sample (two hysteresis operators, both linear paths) compiled, as loops and
    as the numpy reference: the same outputs, states and plays, bit for bit, over inputs that
    sweep the plays through both of their limits."""
    rng = np.random.default_rng(seed)
    PhiT = 0.3 * rng.standard_normal((4, 4))
    HT = 0.3 * rng.standard_normal((4 + ns, 4))
    Bu = rng.standard_normal(4)
    r = np.sort(rng.uniform(0.1, 2.0, n_play))
    w = rng.uniform(0.0, 0.3, n_play)
    runs = []
    for impl in (K.compiled()['stack_advance'], K.compiled()['stack_advance'].py_func,
                 K.REFERENCE['stack_advance']):
        xu, xd, e, stu, std = np.zeros(4), np.zeros(4), np.zeros(ns), np.zeros(n_play), np.zeros(n_play)
        th, out = 0.1, []
        for k in range(60):
            u = 3.0 * math.sin(0.21 * k)
            yu, d, th = impl(PhiT, HT, Bu, xu, xd, e, u, k % 7 != 0, th, 0.05, 2.5, src, r, w,
                             0.6, stu, std, on, 2)
            out.append((yu, d, th))
        runs.append((out, np.concatenate([xu, xd, e, stu, std])))
    (a, sa), (b, sb), (c, sc) = runs
    assert a == b == c
    assert np.array_equal(sa, sb) and np.array_equal(sa, sc)
    if on:
        assert np.any(sa[-2 * n_play:] != 0.0)


def test_the_stacks_hysteresis_operator_is_the_plants():
    """The analysis operator (:meth:`hysteresis_operator`) and the plant's own kernel path give
    the same static response: the plant at rest, no disturbance, u held."""
    q = make_plant('magnetostrictive', disturbance_amplitude=0.0, noise_std=0.0)
    q.reset(0)
    H = q.hysteresis_operator()
    for v in (1.0, 2.5, -0.7, 0.3):
        y = [q.step(v) for _ in range(300)][-1]
        assert y == pytest.approx(q.params['gain_upper_um_per_v'] * H(v), rel=1e-9)


def test_active_names_the_bound_set():
    K.ready()
    assert K.active() in ('numba', 'python')
    impl = K.compiled() if K.active() == 'numba' else K.REFERENCE
    assert all(getattr(K, name) is impl[name] for name in K.KERNEL_NAMES)


# -- whole runs and the process environment ------------------------------------------------------

_SIM = textwrap.dedent('''
    import json, sys
    import numpy as np
    from anc_core import kernels
    from anc_compose.simulate import simulate
    cfg = json.loads(sys.argv[1])
    r = simulate(cfg, with_reference=False)
    np.save(sys.argv[2], np.stack([r.y, r.u_cmd, r.c]))
    print(kernels.active())
''')


def _python_env(**extra) -> dict:
    env = {**os.environ, 'OPENBLAS_NUM_THREADS': '1', **extra}
    return env


@needs_numba
@pytest.mark.parametrize('cfg', [
    {'experiment': 'isolator', 'controller': 'str', 'samples': 2500},
    {'experiment': 'duct', 'controller': 'pdc', 'samples': 1500,
     'pdc': {'tuning': 'online', 'scheme': 'B'}},
    {'experiment': 'isolator', 'controller': 'pdc', 'samples': 2500, 'pdc': {'scheme': 'C'}},
    {'experiment': 'isolator', 'controller': 'imc', 'samples': 2500},
], ids=['isolator-str', 'duct-pdc-B', 'isolator-pdc-C', 'isolator-imc'])
def test_simulate_compiled_equals_python_reference(cfg, tmp_path):
    from anc_compose.simulate import simulate
    assert K.active() == 'numba'
    out = tmp_path / 'ref.npy'
    proc = subprocess.run([sys.executable, '-c', _SIM, json.dumps(cfg), str(out)],
                          env=_python_env(ANC_KERNELS='python'), capture_output=True, text=True,
                          timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == 'python'
    ref = np.load(out)
    r = simulate(cfg, with_reference=False)
    got = np.stack([r.y, r.u_cmd, r.c])
    assert np.abs(ref).max() > 0.0
    assert np.array_equal(got, ref)       # the acceptance asks 1e-9 relative; they are identical


def _kernel_probe(env: dict, build_core: bool = True) -> subprocess.CompletedProcess:
    """A process that runs one RLS update (building the estimator loads every kernel) or, with
    ``build_core`` False, one kernel called directly (only it compiled)."""
    run = ('est = RLS(3)\ne = est.update(np.array([1.0, 2.0, 3.0]), 1.0)\n' if build_core else
           'e = 1.0 - K.dot(np.array([1.0, 2.0, 3.0]), np.zeros(3))\n')
    code = ('import numpy as np\n'
            'from anc_core import kernels as K\n'
            'from anc_control.estimators import RLS\n'
            + run + 'print(K.active(), K.cache_dir(), repr(e))\n')
    return subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


@needs_numba
def test_unwritable_cache_directory_still_runs(tmp_path):
    """A cache directory that cannot be written (read-only for this user; as root, a path below
    a regular file) compiles in the process and runs, with no traceback."""
    if os.geteuid() == 0:
        blocker = tmp_path / 'file'
        blocker.write_text('x')
        cache = blocker / 'numba'
    else:
        cache = tmp_path / 'ro'
        cache.mkdir()
        cache.chmod(0o555)
    proc = _kernel_probe(_python_env(NUMBA_CACHE_DIR=str(cache)), build_core=False)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    active, where, err = proc.stdout.split()
    assert (active, where, float(err)) == ('numba', 'None', 1.0)


def test_env_selects_python_and_missing_numba_falls_back(tmp_path):
    proc = _kernel_probe(_python_env(ANC_KERNELS='python'))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] == 'python' and proc.stderr == ''
    # numba failing to import (a module of that name that raises): one warning line, the
    # references, the same result
    fake = tmp_path / 'fake'
    fake.mkdir()
    (fake / 'numba.py').write_text("raise ImportError('numba is broken here')\n")
    env = _python_env(PYTHONPATH=os.pathsep.join([str(fake), os.environ.get('PYTHONPATH', '')]))
    env.pop('ANC_KERNELS', None)
    proc = _kernel_probe(env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[0] == 'python' and float(proc.stdout.split()[2]) == 1.0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'numba unavailable' in lines[0] and 'numba is broken' in lines[0]


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), m=st.integers(1, 12),
       steps=st.integers(1, 30))
def test_str_rls_step_kernel(seed, n, m, steps):
    """The fused STR sample (histories, RLS, law sums) in the three implementations."""
    rng = np.random.default_rng(seed)
    data = rng.standard_normal((steps, 2))
    res = {}
    for name, fn in (('numba', K.compiled()['str_rls_step']),
                     ('loops', K.compiled()['str_rls_step'].py_func),
                     ('python', K.REFERENCE['str_rls_step'])):
        yb, ub, phi = np.zeros(2 * n), np.zeros(2 * m), np.zeros(n + m)
        P = np.asfortranarray(np.eye(n + m) * 100.0)
        th, prev, pphi = np.zeros(n + m), np.empty(n + m), np.empty(n + m)
        yp = up = 0
        s = 1.0
        outs = []
        for u, y in data:
            code, err, s2, wind, yp, up, num = fn(yb, yp, ub, up, phi, float(u), float(y), P, th,
                                                  prev, pphi, 0.99, s, 1e5)
            if code == K.RLS_OK:
                s = s2
            outs.append((code, err, s2, wind, yp, up, num))
        res[name] = (outs, th, P, yb, ub)
    for other in ('loops', 'python'):
        assert res['numba'][0] == res[other][0]
        assert all(np.array_equal(a, b) for a, b in zip(res['numba'][1:], res[other][1:], strict=True))


@pytest.mark.parametrize('estimator', ['rls', 'projection'])
def test_str_step_block_equals_repeated_step(estimator):
    """A card's block through step_block equals the samples one by one: bad samples, dither
    and a live change between blocks included."""
    from anc_control.str import SelfTuningRegulator
    kw = dict(n=3, m=4, estimator=estimator, beta1_min=0.05, u_min=-5.0, u_max=5.0)
    a, b = SelfTuningRegulator(**kw), SelfTuningRegulator(**kw)
    rng = np.random.default_rng(5)
    ys = np.sin(0.3 * np.arange(256)) + 0.1 * rng.standard_normal(256)
    ys[[17, 100]] = [math.nan, math.inf]
    dith = 0.01 * rng.standard_normal(256)
    got, want = [], []
    for blk in range(4):
        sl = slice(64 * blk, 64 * (blk + 1))
        if blk == 2:
            for c in (a, b):
                c.configure(u_max=1.0)
        got.append(a.step_block(ys[sl], dither=dith[sl]))
        want += [b.step(float(y), dither=float(d)) for y, d in zip(ys[sl], dith[sl], strict=True)]
    assert np.array_equal(np.concatenate(got), np.array(want))
    assert np.abs(np.concatenate(got)).max() == 5.0
    assert a.diagnostics() == b.diagnostics() and a.diagnostics()['bad_samples'] == 2
    with pytest.raises(ValueError, match='dither'):
        a.step_block(ys[:8], dither=dith[:4])


def test_delay_line_extend_equals_pushes():
    from anc_control.delayline import DelayLine
    rng = np.random.default_rng(2)
    for length, block in ((5, 3), (5, 12), (64, 64), (7, 1)):
        a, b = DelayLine(length), DelayLine(length)
        for _ in range(3):
            xs = rng.standard_normal(block)
            a.extend(xs)
            for x in xs:
                b.push(float(x))
            assert np.array_equal(a.view(), b.view())


# -- the PDC's fused sample ---------------------------------------------------------------------

def _pdc_state(n: int, m: int, rng) -> dict:
    L = max(n, m, 3)
    z = np.zeros
    return {'phi': z(n + m), 'tg': 0.05 * rng.standard_normal(n + m), 'h': z(2), 'r': z(2),
            'bufs': [z(2 * L) for _ in range(6)] + [z(4)] + [z(2 * n), z(2 * m), z(2 * n), z(2 * m)],
            'ptrs': [0] * 11, 'P': np.asfortranarray(np.eye(n + m) * 100.0), 'theta': z(n + m),
            'prev': np.empty(n + m), 'pphi': np.empty(n + m), 'nn': 0.0, 'nd': 0.0, 's': 1.0}


def _pdc_call(fn, st, y, u, c, scheme, n, rho, bound):
    b, p = st['bufs'], st['ptrs']
    # the histories in the kernel's order: u_in, d_in, z, zf, wf, then v (2), the copies' y/u
    uin, din, zh, zf, wf = b[0], b[1], b[2], b[3], b[4]
    out = fn(y, u, c, scheme, n, rho, rho * rho, bound, 0.999, st['nn'], st['nd'], 0.995, st['s'],
             1e7, st['phi'], st['tg'], st['h'], st['r'], uin, p[0], din, p[1], zh, p[2], zf, p[3],
             wf, p[4], b[6], p[5], b[7], p[6], b[8], p[7], b[9], p[8], b[10], p[9], st['P'],
             st['theta'], st['prev'], st['pphi'])
    (status, yu, yc, target, code, err, s, windup, st['nn'], st['nd'], p[0], p[4], p[2], p[3],
     p[5], p[6], p[7], p[8], p[9]) = out
    if code == K.RLS_OK and status == K.PDC_OK:
        st['s'] = s
    # the dither line is the caller's (pushed after the sample): a plain push here
    p[1] = p[1] - 1 if p[1] > 0 else din.size // 2 - 1
    din[p[1]] = din[p[1] + din.size // 2] = 0.3 * y
    return out


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), m=st.integers(1, 12),
       scheme=st.sampled_from([0, 1, 2]), rho=st.sampled_from([0.0, 0.9]),
       bad=st.sampled_from([None, 'nan-history', 'bound']))
def test_pdc_identify_kernel(seed, n, m, scheme, rho, bad):
    """The PDC's fused identification half in the three implementations, state carried over
    30 samples, with a non-finite history (the RLS refuses, the notch is not fitted) or a model
    copy beyond its bound (nothing after the copies is done)."""
    rng = np.random.default_rng(seed)
    data = rng.standard_normal((30, 3))
    res = {}
    for name, fn in (('numba', K.compiled()['pdc_identify']),
                     ('loops', K.compiled()['pdc_identify'].py_func),
                     ('python', K.REFERENCE['pdc_identify'])):
        st = _pdc_state(n, m, np.random.default_rng(seed))
        outs = []
        for i, (y, u, c) in enumerate(data):
            if bad == 'nan-history' and i == 12:
                st['bufs'][3][:] = np.nan          # the zf line: φ non-finite
            bound = 1e-9 if bad == 'bound' and i == 20 else 1e6
            outs.append(_pdc_call(fn, st, float(y), float(u), float(c), scheme, n, rho, bound))
        res[name] = (outs, st)
    ref_outs, ref_st = res['numba']
    for other in ('loops', 'python'):
        outs, st_ = res[other]
        for a, b in zip(ref_outs, outs, strict=True):
            assert all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True))
        for key in ('phi', 'h', 'r', 'P', 'theta'):
            assert np.array_equal(ref_st[key], st_[key], equal_nan=True)
        assert all(np.array_equal(x, y, equal_nan=True)
                   for x, y in zip(ref_st['bufs'], st_['bufs'], strict=True))
    if bad == 'bound':
        assert ref_outs[20][0] == K.PDC_COPY_BOUND
    if bad == 'nan-history':
        assert ref_outs[12][4] == K.RLS_BAD_ERROR


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), ell=st.integers(1, 40),
       normalized=st.booleans(), leak=st.sampled_from([0.0, 1e-3]))
def test_fxlms_arx_step_kernel(seed, n, ell, normalized, leak):
    """The FxLMS sample with an ARX secondary-path copy in the three implementations, and equal
    to the class's push_reference / adapt / output to rounding."""
    from anc_control.fir import FxLMS

    rng = np.random.default_rng(seed)
    th = 0.1 * rng.standard_normal(2 * n)
    data = rng.standard_normal((60, 2))
    eta = 0.5 if normalized else 1e-3
    res = {}
    for name, fn in (('numba', K.compiled()['fxlms_arx_step']),
                     ('loops', K.compiled()['fxlms_arx_step'].py_func),
                     ('python', K.REFERENCE['fxlms_arx_step'])):
        g, xl, xbl = np.zeros(ell), np.zeros(2 * ell), np.zeros(2 * ell)
        ay, au = np.zeros(2 * n), np.zeros(2 * n)
        ptr = [0, 0, 0, 0]
        last, pushed, outs = 0.0, 0, []
        for i, (x, e) in enumerate(data):
            c, xbar, ptr[0], ptr[1], ptr[2], ptr[3], pushed = fn(
                g, xl, ptr[0], xbl, ptr[1], th, n, ay, ptr[2], au, ptr[3], float(x), last,
                i % 3 != 0, float(e), eta, normalized, 1e-6, leak, pushed)
            last = float(x)
            outs.append((c, xbar, pushed))
        res[name] = (outs, g)
    for other in ('loops', 'python'):
        assert res['numba'][0] == res[other][0]
        assert np.array_equal(res['numba'][1], res[other][1])
    fx = FxLMS(ell, eta, secondary_arx=(th, n, n), normalized=normalized, eps=1e-6, leak=leak)
    cls = []
    for i, (x, e) in enumerate(data):
        fx.push_reference(float(x))
        if i % 3 != 0:
            fx.adapt(float(e))
        cls.append(fx.output())
    np.testing.assert_allclose(cls, [o[0] for o in res['numba'][0]], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('section', [
    {'scheme': 'A'}, {'scheme': 'C'}, {'tuning': 'offline', 'scheme': 'C'}], ids=['A', 'C', 'offline-C'])
def test_the_pdcs_fused_path_is_its_python_path_to_rounding(section):
    """The PDC's common sample through the fused kernels equals the per-object Python path
    (BLAS sums) to rounding, on the same inputs (y, u, δ from a run): the kernels do the same
    algorithm."""
    from anc_compose.simulate import make_controller, resolve_config, simulate

    cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': 1500,
                          'pdc': section})
    run = simulate(cfg, with_reference=False)
    cores = [make_controller('pdc', cfg['pdc']) for _ in range(2)]
    assert cores[0]._fused
    cores[1]._fused = False
    outs = [[], []]
    for k in range(cfg['samples']):
        for core, out in zip(cores, outs, strict=True):
            out.append(core.step(run.y[k], u_prev=run.u[k - 1] if k else 0.0, dither=run.dither[k]))
    a, b = np.array(outs[0]), np.array(outs[1])
    assert np.abs(a).max() > 0.0
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(a).max())


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), scale=st.sampled_from([0.3, 1.0, 3.0]))
def test_schur_cohn_kernel_is_the_exact_pole_test(seed, n, scale):
    """The step-down in the three implementations gives one answer, and it is the answer of
    the roots the polynomial was built from wherever the largest is not within 1e-3 of the unit
    circle."""
    rng = np.random.default_rng(seed)
    roots = scale * rng.uniform(0.0, 1.0, n) ** 0.5 * np.exp(2j * np.pi * rng.uniform(0, 1, n))
    half = roots[: n // 2]
    roots = np.concatenate([half, np.conj(half)] + ([roots[-1:].real] if n % 2 else []))
    poly = np.real(np.poly(roots))           # 1 + p_1 z^-1 + …: c = p[1:]
    c = np.ascontiguousarray(poly[1:])
    got = {K.compiled()['schur_cohn'](c), bool(K.compiled()['schur_cohn'].py_func(c)),
           K.REFERENCE['schur_cohn'](c)}
    assert len(got) == 1
    rmax = float(np.abs(roots).max())
    if abs(rmax - 1.0) > 1e-3:
        assert got == {rmax < 1.0}


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), steps=st.integers(1, 80))
def test_linear_block_kernel(seed, n, steps):
    """The block kernel of a linear plant: its loops, compiled, and the reference (per-sample
    linear_advance) give the same states, outputs and reference phase, bit for bit."""
    rng = np.random.default_rng(seed)
    AT = np.ascontiguousarray(0.3 * rng.standard_normal((n, n)))
    B, cu, cd = (rng.standard_normal(n) for _ in range(3))
    u = rng.standard_normal(steps)
    x0 = rng.standard_normal(n)
    got = []
    for fn in (K.compiled()['linear_block'], K.compiled()['linear_block'].py_func,
               K.REFERENCE['linear_block']):
        x, yu, d = x0.copy(), np.empty(steps), np.empty(steps)
        ph = fn(AT, x, B, u, cu, cd, yu, d, 3.0, 0.4, 2.0 * math.pi)
        got.append((x, yu, d, ph))
    for x, yu, d, ph in got[1:]:
        assert np.array_equal(x, got[0][0]) and np.array_equal(yu, got[0][1])
        assert np.array_equal(d, got[0][2]) and ph == got[0][3]
    x, yu, d = x0.copy(), np.empty(steps), np.empty(steps)
    for i in range(steps):                      # = the per-sample kernel, sample by sample
        yu[i], d[i] = K.compiled()['linear_advance'](AT, x, B, float(u[i]), B, 0.0, cu, cd)
    assert np.array_equal(yu, got[0][1]) and np.array_equal(x, got[0][0])


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 120), m=st.integers(1, 120),
       scale=st.sampled_from([1e-3, 0.1, 1.0, 30.0]), w=st.floats(0.0, math.pi))
def test_arx_at_kernel_is_numpys_response_bit_for_bit(seed, n, m, scale, w):
    """The ARX responses at e^{-jw}: the compiled loops, the loops run uncompiled (the exact
    fused multiply-add in rationals) and numpy (np.polyval, complex division) agree bit for
    bit — with the product numpy computes on this CPU (fused or not: NUMPY_CMUL_FUSED)."""
    rng = np.random.default_rng(seed)
    ths = scale * rng.standard_normal((2, n + m))
    z = complex(np.exp(-1j * np.asarray(w)))
    outs = []
    for fn in (K.compiled()['arx_at'], K.compiled()['arx_at'].py_func, K.REFERENCE['arx_at']):
        out = np.full((2, 2), 0.0)
        fn(_read_only_view(ths), n, m, z.real, z.imag, K.NUMPY_CMUL_FUSED, out)
        outs.append(out)
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])
    a = np.concatenate(([1.0], -ths[0, :n]))
    b = np.concatenate(([0.0], ths[0, n:]))
    want = np.polyval(b[::-1], np.asarray(z)) / np.asarray(np.polyval(a[::-1], np.asarray(z)))
    assert complex(*outs[0][0]) == complex(want)
    # A = 1 - z^-1 vanishes at w = 0: NaN from each
    for fn in (K.compiled()['arx_at'], K.compiled()['arx_at'].py_func, K.REFERENCE['arx_at']):
        out = np.zeros((1, 2))
        fn(np.array([[1.0, 1.0]]), 1, 1, 1.0, 0.0, K.NUMPY_CMUL_FUSED, out)
        assert np.isnan(out).all()


def _read_only_view(a):
    v = a.view()
    v.flags.writeable = False
    return v


def test_numpy_product_probe_names_what_numpy_computes():
    """NUMPY_CMUL_FUSED is right about this numpy: its complex product equals the fused or the
    plain formula, on many pairs, as the flag says."""
    rng = np.random.default_rng(4)
    fused = plain = 0
    for _ in range(300):
        a, b = complex(*rng.standard_normal(2)), complex(*rng.standard_normal(2))
        got = complex(np.asarray(a) * np.asarray(b))
        f = complex(K._fma_exact(a.real, b.real, -(a.imag * b.imag)),
                    K._fma_exact(a.real, b.imag, a.imag * b.real))
        fused += got == f
        plain += got == a * b
    assert (fused == 300) if K.NUMPY_CMUL_FUSED else (plain == 300)


def test_arx_frequency_response_one_frequency_equals_the_array_path():
    """The scalar path (the kernel) and the array path (np.polyval over an array) of
    arx_frequency_response give the same complex numbers, NaN where A vanishes."""
    from anc_control.armax import arx_frequency_response, arx_frequency_responses_at

    rng = np.random.default_rng(9)
    for n, m in ((0, 1), (2, 3), (100, 100), (7, 1)):
        th = 0.3 * rng.standard_normal(n + m)
        ws = rng.uniform(0.0, math.pi, 6)
        arr = arx_frequency_response(th, n, m, ws)
        one = [arx_frequency_response(th, n, m, float(w)) for w in ws]
        assert one == list(arr)
        assert arx_frequency_responses_at((th, 2.0 * th), n, m, float(ws[0])) == [
            one[0], arx_frequency_response(2.0 * th, n, m, float(ws[0]))]
    # A(z) = 1 - z^-1 vanishes at w = 0: NaN, as the array path says
    assert all(math.isnan(v.real) for v in (arx_frequency_response([1.0, 1.0], 1, 1, 0.0),
                                            arx_frequency_response([1.0, 1.0], 1, 1, [0.0])[0]))


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 120),
       radius=st.sampled_from([0.9, 0.99, 0.999, 1.0]), scale=st.sampled_from([0.3, 1.0, 3.0]),
       bad=st.sampled_from([None, 'nan', 'inf', 'huge']))
def test_poles_inside_scaled_kernel_is_the_exact_pole_test(seed, n, radius, scale, bad):
    """The compiled pole test (scaling, sum bound, step-down in one call), its loops and its
    reference answer as the exact step-down of c = -a / r^i; a non-finite or overflowing
    coefficient: not inside."""
    rng = np.random.default_rng(seed)
    roots = scale * rng.uniform(0.0, 1.0, n) ** 0.5 * np.exp(2j * np.pi * rng.uniform(0, 1, n))
    half = roots[: n // 2]
    roots = np.concatenate([half, np.conj(half)] + ([roots[-1:].real] if n % 2 else []))
    a = -np.real(np.poly(roots))[1:]
    if bad is not None:
        a[rng.integers(n)] = {'nan': math.nan, 'inf': math.inf, 'huge': 1e308}[bad]
    scale_v = radius ** np.arange(1, n + 1)
    with np.errstate(over='ignore', invalid='ignore'):
        c = -a / scale_v
        exact = bool(np.isfinite(c).all()) and bool(K._schur_cohn_ref(c))
    got = {bool(K.compiled()['poles_inside_scaled'](a, scale_v)),
           bool(K.compiled()['poles_inside_scaled'].py_func(a, scale_v)),
           bool(K.REFERENCE['poles_inside_scaled'](a, scale_v))}
    assert got == {exact}
    if bad in ('nan', 'inf'):
        assert got == {False}


def test_the_pole_test_at_a_radius_whose_powers_underflow_says_not_inside():
    """A guard radius so small that its powers underflow to 0 (the parameter's open lower
    bound, 5e-324): c = -a / 0 is not finite, so not inside — compiled, loops and reference alike,
    no ZeroDivisionError."""
    from anc_control import poles

    scale = np.array([5e-324, 0.0, 0.0, 0.0])
    for a in (np.zeros(4), np.array([0.1, 0.0, 0.0, 0.0])):
        for fn in (K.compiled()['poles_inside_scaled'],
                   K.compiled()['poles_inside_scaled'].py_func,
                   K.REFERENCE['poles_inside_scaled']):
            with np.errstate(divide='ignore', invalid='ignore'):
                assert not fn(a, scale)
        assert not poles.poles_inside(a, 5e-324)


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), m=st.integers(1, 12),
       d=st.integers(2, 9), steps=st.integers(1, 60))
def test_str_dstep_step_kernel(seed, n, m, d, steps):
    """The d-step STR's fused sample: compiled, its loops and the reference give the same
    histories, ring, θ, P, statuses and law sums, bit for bit (no update while the ring fills)."""
    runs = []
    for fn in (K.compiled()['str_dstep_step'], K.compiled()['str_dstep_step'].py_func,
               K.REFERENCE['str_dstep_step']):
        st_ = {'ybuf': np.zeros(2 * n), 'ubuf': np.zeros(2 * m), 'phi': np.zeros(n + m),
               'ring': np.zeros((d - 1, n + m)), 'old': np.zeros(n + m),
               'P': np.asfortranarray(np.eye(n + m) * 100.0), 'theta': np.zeros(n + m),
               'prev': np.empty(n + m), 'pphi': np.empty(n + m)}
        yp = up = ri = filled = 0
        s = 1.0
        out = []
        r = np.random.default_rng(seed)
        for _ in range(steps):
            code, err, s, windup, yp, up, ri, filled, num = fn(
                st_['ybuf'], yp, st_['ubuf'], up, st_['phi'], st_['ring'], ri, filled, st_['old'],
                float(r.standard_normal()), float(r.standard_normal()), st_['P'], st_['theta'],
                st_['prev'], st_['pphi'], 0.99, s, 1e9)
            out.append((int(code), err, s, bool(windup), yp, up, ri, filled, num))
        runs.append((out, {k: v.copy() for k, v in st_.items() if k not in ('prev', 'pphi')}))
    for out, arrays in runs[1:]:
        assert repr(out) == repr(runs[0][0])          # NaN errors compare as text
        for k, v in arrays.items():
            assert np.array_equal(v, runs[0][1][k]), k
    assert [o[0] for o in runs[0][0][:d - 1]] == [-1] * min(d - 1, steps)


@pytest.mark.parametrize('delay', [2, 5, 42])
def test_the_dstep_strs_fused_sample_is_its_python_path(delay, monkeypatch):
    """The STR with a d-step law on its own RLS (the sound-card loop): the fused kernel sample
    gives the Python path's outputs, θ and P bit for bit, through bad y samples, a bad u_prev
    and the ring filling."""
    from anc_control.estimators import RLS
    from anc_control.str import SelfTuningRegulator

    def make():
        return SelfTuningRegulator(n=4, m=6, delay=delay, estimator='rls', beta1_min=1e-3,
                                   u_min=-0.5, u_max=0.5)

    fused, plain = make(), make()
    plain.identifier.estimator.__class__ = type('RLSNotFused', (RLS,), {})  # the Python path
    calls = [0]
    kernel = K.str_dstep_step

    def counted(*args):
        calls[0] += 1
        return kernel(*args)

    monkeypatch.setattr(K, 'str_dstep_step', counted)
    rng = np.random.default_rng(delay)
    ys = 0.1 * np.sin(0.07 * np.arange(1500)) + 0.01 * rng.standard_normal(1500)
    ys[[300, 301, 777]] = [np.nan, 1e30, np.inf]
    got = {}
    for name, c in (('fused', fused), ('plain', plain)):
        outs = []
        for k, y in enumerate(ys):
            up = np.nan if k == 500 else None
            outs.append(c.step(float(y), u_prev=up))
        est = c.identifier.estimator
        got[name] = (np.array(outs), est.theta.copy(), est.covariance(), c.identifier.updates)
    assert np.array_equal(got['fused'][0], got['plain'][0])
    assert np.array_equal(got['fused'][1], got['plain'][1])
    assert np.array_equal(got['fused'][2], got['plain'][2])
    assert got['fused'][3] == got['plain'][3] > 0
    assert calls[0] == 1500 - 3              # every good sample of the fused STR, none of plain


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), iters=st.integers(1, 12))
def test_pole_bound_kernel_brackets_the_largest_pole(seed, n, iters):
    """The bisection of pole tests: compiled, loops and reference return the same bound, and it
    lies above the largest root modulus and within (hi - lo)/2^iters of it."""
    rng = np.random.default_rng(seed)
    roots = rng.uniform(0.2, 1.2, n) * np.exp(2j * np.pi * rng.uniform(0, 1, n))
    half = roots[: n // 2]
    roots = np.concatenate([half, np.conj(half)] + ([roots[-1:].real] if n % 2 else []))
    a = np.ascontiguousarray(-np.real(np.poly(roots))[1:])
    roots = np.roots(np.concatenate(([1.0], -a)))      # the polynomial's own (rounded) roots
    rmax = float(np.abs(roots).max())
    lo, hi = 0.5 * rmax, 1.5 * rmax
    with np.errstate(over='ignore', invalid='ignore', divide='ignore'):
        got = {K.compiled()['pole_bound'](a, lo, hi, iters),
               K.compiled()['pole_bound'].py_func(a, lo, hi, iters),
               K.REFERENCE['pole_bound'](a, lo, hi, iters)}
    assert len(got) == 1
    bound = got.pop()
    step = (hi - lo) / 2 ** iters
    assert rmax * (1 - 1e-6) < bound <= rmax * (1 + 1e-6) + step


@needs_numba
@HYP
@given(seed=st.integers(0, 2**32 - 1), M=st.integers(1, 4), K_=st.integers(1, 4),
       J=st.integers(1, 2), L=st.integers(2, 12), notch=st.booleans(), normalized=st.booleans(),
       bad=st.sampled_from([None, 'nan-y', 'inf-x']))
def test_multichannel_fxlms_kernels(seed, M, K_, J, L, notch, normalized, bad):
    """The multichannel FxLMS's two halves of a sample (mc_models, mc_output) compiled, as
    loops and as the numpy reference, driven as the controller drives them (every ring, the
    notch, the models' NLMS, W's step, clipping and a bad sample): the same u, f, models, W and
    histories, bit for bit."""
    rng = np.random.default_rng(seed)
    ell = 3
    Sm0 = 0.3 * rng.standard_normal((M, L, K_))
    ys = rng.standard_normal((50, M))
    xs = np.sin(0.3 * np.arange(50))[:, None] * np.ones(J) + 0.1 * rng.standard_normal((50, J))
    ds = 0.3 * rng.standard_normal((50, K_))
    if bad == 'nan-y':
        ys[17, 0] = np.nan
    elif bad == 'inf-x':
        xs[23, 0] = np.inf
    runs = []
    for models, output in ((K.compiled()['mc_models'], K.compiled()['mc_output']),
                           (K.compiled()['mc_models'].py_func, K.compiled()['mc_output'].py_func),
                           (K.REFERENCE['mc_models'], K.REFERENCE['mc_output'])):
        S, W = Sm0.copy(), np.zeros((K_, J, ell))
        bufs = [np.zeros((2 * max(ell, L + 1), J)), np.zeros((2 * ell, M, K_, J)),
                np.zeros((2 * (L + 1), K_)), np.zeros((2 * L, K_)), np.zeros((2 * max(L, 2), K_)),
                np.zeros((6, M)), np.zeros((4, M))]
        xb, xhb, db, ub, dfb, yinb, yfb = bufs
        pos = np.zeros(7, dtype=np.int64)
        out = []
        for k in range(50):
            y, x = ys[k], xs[k]
            good = bool(np.isfinite(y).all() and np.isfinite(x).all())
            f = np.empty(M)
            ok = models(S, xb, xhb, db, dfb, yinb, yfb, pos, y, x, good, notch, 1.6, 0.9,
                        good and k > 5, 0.2, 1e-12, f)
            u = np.empty(K_)
            sat, reset = output(W, f, xhb, xb, db, ub, dfb, pos, ds[k], 0.05, normalized,
                                good and k > 10, 1e-12, 0.5 if k % 9 == 0 else 1.0, -0.2, 0.2,
                                good, notch, 1.6, 0.9, u)
            out.append((bool(ok), int(sat), bool(reset), u.tobytes(), f.tobytes()))
        runs.append((out, [S.tobytes(), W.tobytes(), pos.tobytes()] + [b.tobytes() for b in bufs]))
    (a, sa), (b, sb), (c, sc) = runs
    assert a == b == c
    assert sa == sb == sc
    assert any(o[1] for o in a)                  # the limits were reached


_SIM_MC = textwrap.dedent('''
    import sys
    import numpy as np
    from anc_core import kernels
    from anc_compose.simulate_multichannel import simulate_multichannel
    rng = np.random.default_rng(3)
    S = rng.standard_normal((3, 2, 16)) * np.exp(-0.3 * np.arange(16))
    S[:, :, :2] = 0.0
    P = rng.standard_normal((3, 8)) * np.exp(-0.3 * np.arange(8))
    plant = {'secondary_path': S, 'primary_path': P, 'dt': 1 / 2000,
             'disturbance_frequency_hz': 130.0, 'noise_std': 0.002}
    ctl = {'model_taps': 16, 'adapt_after': 1500, 'dither_amplitude': 0.02, 'mu': 0.05,
           'tone_probe': 0.02, 'tone_probe_block': 64, 'fir_length': 4}
    r = simulate_multichannel(plant, ctl, 3000, seed=5)
    np.save(sys.argv[1], np.concatenate([r.y, r.u], axis=1))
    print(kernels.active())
''')


@needs_numba
def test_simulate_multichannel_compiled_equals_python_reference(tmp_path):
    """A 3 × 2 plant under the multichannel FxLMS with its tonal probe: ANC_KERNELS=python (a
    subprocess) and the compiled kernels give the same y and u, bit for bit."""
    outs = {}
    for impl in ('python', 'numba'):
        out = tmp_path / f'{impl}.npy'
        proc = subprocess.run([sys.executable, '-c', _SIM_MC, str(out)],
                              env=_python_env(ANC_KERNELS=impl), capture_output=True, text=True,
                              timeout=300, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == impl
        outs[impl] = np.load(out)
    assert np.abs(outs['numba']).max() > 0.0
    assert np.array_equal(outs['python'], outs['numba'])
