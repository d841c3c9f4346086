"""The compiled kernels' cases of ``anc bench``.

* ``kernel-*`` — µs per sample of each kernel of :mod:`anc_core.kernels`, compiled against its
  numpy reference on the same arguments, timed interleaved (as the cores call them: once per
  sample from Python; the block kernels per sample of a 64-sample block).
* ``kernels-jit`` — the first-call cost: a fresh process compiling every kernel into an empty
  cache, then a second process loading them from it (what a node start pays), and the import
  of numba itself.
* ``simulate-isolator-str-kernels``, ``simulate-duct-pdc-B-kernels`` — ``simulate`` in one
  process with the compiled kernels and in another with ``ANC_KERNELS=python``, alternated; µs
  (wall and CPU) per sample of each and their ratio; the outputs' digest must agree (the two
  runs give the same samples).
"""
from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable

import numpy as np

from anc_bench.config import bench_cases
from anc_bench.timing import SkipCase, summarize, time_interleaved

__all__ = ['KERNEL_CASES', 'SIMULATE_CASES', 'run_kernel_group', 'run_jit_case', 'run_simulate_case']

#: case name → (kernel, size); the sizes of the paper's isolator STR (n = m = 11) and of a
#: 150-tap FIR
KERNEL_CASES = {
    'kernel-rls-update-22': ('rls_update', 22),
    'kernel-rls-update-200': ('rls_update', 200),
    'kernel-str-rls-step-11-11': ('str_rls_step', 11),
    'kernel-projection-update-22': ('projection_update', 22),
    'kernel-mv-sum-11-11': ('mv_sum', 11),
    'kernel-linear-advance-8': ('linear_advance', 8),
    'kernel-linear-block-8': ('linear_block', 8),
    'kernel-fir-push-150': ('fir_push', 150),
    'kernel-fir-block-150': ('fir_block', 150),
    'kernel-delay-push-block-150': ('delay_push_block', 150),
    'kernel-arx-copy-11-11': ('arx_copy', 11),
    'kernel-pdc-identify-11-11': ('pdc_identify', 11),
    'kernel-fxlms-arx-step-150': ('fxlms_arx_step', 150),
    'kernel-schur-cohn-100': ('schur_cohn', 100),
}

#: case name → simulate configuration: the ``simulate`` cases of ``config/bench.yaml``
SIMULATE_CASES: dict[str, dict] = {
    n: {'experiment': c['experiment'], 'controller': c['controller'],
        **({c['controller']: dict(c['section'])} if c.get('section') else {})}
    for n, c in bench_cases()['simulate'].items()}

_BLOCK = 64      # samples per call of the block kernels (fir_block, delay_push_block, linear_block)


def _call(fn, args, k):
    return fn(*args)


def run_kernel_group(s) -> list[dict]:
    """Every ``kernel-*`` case (compiled and reference interleaved on the same arguments)."""
    from anc_core import kernels as K
    if not K.numba_available():
        raise SkipCase('numba is not installed (pip install -r requirements.txt)')
    K.warm()
    out = []
    for name, (kernel, n) in KERNEL_CASES.items():
        per = _BLOCK if kernel in ('fir_block', 'delay_push_block', 'linear_block') else 1
        impls: dict[str, Callable[[int], object]] = {}
        for impl, table in (('numba', K.compiled()), ('python', K.REFERENCE)):
            args = K._sample_args(kernel, n, np.random.default_rng(s.seed))
            impls[impl] = functools.partial(_call, table[kernel], args)
        times = time_interleaved(impls, max(200, s.samples // per), min(s.warmup, 100))
        num = summarize(times['numba'] / per)
        ref = summarize(times['python'] / per)
        out.append({'name': name, **num, 'kernel': kernel, 'size': n, 'samples_per_call': per,
                    'python_us_per_sample': ref['us_per_sample'],
                    'ratio_vs_python': ref['us_per_sample'] / num['us_per_sample'],
                    'data': 'seeded N(0, 1) arguments of the types the cores pass'})
    return out


def _child_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != 'ANC_KERNELS'}
    env.update(OPENBLAS_NUM_THREADS='1', **extra)
    return env


_JIT_CHILD = '''
import json, time
t0 = time.perf_counter()
import numba  # noqa: F401
t1 = time.perf_counter()
from anc_core import kernels
t2 = time.perf_counter()
per = kernels.warm()
t3 = time.perf_counter()
print(json.dumps({'numba_import_s': t1 - t0, 'module_import_s': t2 - t1, 'warm_s': t3 - t2,
                  'per_kernel_s': per, 'cache_dir': kernels.cache_dir()}))
'''


def _jit_run(cache: str) -> dict:
    proc = subprocess.run([sys.executable, '-c', _JIT_CHILD], env=_child_env(NUMBA_CACHE_DIR=cache),
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else
                           f'exit {proc.returncode}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_jit_case(s) -> list[dict]:
    """``kernels-jit``: compile into an empty cache, then load from it, in fresh processes."""
    from anc_core import kernels as K
    if not K.numba_available():
        raise SkipCase('numba is not installed (pip install -r requirements.txt)')
    with tempfile.TemporaryDirectory(prefix='anc-bench-numba-') as cache:
        cold = _jit_run(cache)
        warm = _jit_run(cache)
    return [{'name': 'kernels-jit', 'us_per_sample': None,
             'first_call_compile_s': cold['warm_s'], 'first_call_cached_s': warm['warm_s'],
             'numba_import_s': warm['numba_import_s'],
             'compile_per_kernel_s': cold['per_kernel_s'],
             'cached_per_kernel_s': warm['per_kernel_s'], 'kernels': len(cold['per_kernel_s']),
             'data': 'python -m anc_core.kernels --warm equivalent in a fresh process: an empty '
                     'NUMBA_CACHE_DIR (compile), then the same directory again (load)'}]


_SIM_CHILD = '''
import hashlib, json, sys, time
import numpy as np
from anc_core import kernels
from anc_compose.simulate import simulate
cfg = json.loads(sys.argv[1])
simulate(dict(cfg, samples=200), with_reference=False)          # warm-up: imports, kernels
w0, c0 = time.perf_counter(), time.process_time()
r = simulate(cfg, with_reference=False)
w1, c1 = time.perf_counter(), time.process_time()
n = cfg['samples']
digest = hashlib.sha256(np.stack([r.y, r.u_cmd]).tobytes()).hexdigest()
print(json.dumps({'kernels': kernels.active(), 'wall_us': (w1 - w0) / n * 1e6,
                  'cpu_us': (c1 - c0) / n * 1e6, 'digest': digest}))
'''


def _sim_run(cfg: dict, mode: str) -> dict:
    proc = subprocess.run([sys.executable, '-c', _SIM_CHILD, json.dumps(cfg)],
                          env=_child_env(ANC_KERNELS=mode), capture_output=True, text=True,
                          timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else
                           f'exit {proc.returncode}')
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    if res['kernels'] != mode:
        raise RuntimeError(f'asked for ANC_KERNELS={mode}, the child ran {res["kernels"]}')
    return res


def run_simulate_case(name: str, s) -> dict:
    """``simulate`` with the compiled kernels against ``ANC_KERNELS=python``, alternated in fresh
    processes (2 rounds, 1 when quick); the best round of each."""
    from anc_core import kernels as K
    if not K.numba_available():
        raise SkipCase('numba is not installed (pip install -r requirements.txt)')
    samples = 600 if s.quick else 4000
    cfg = {**SIMULATE_CASES[name], 'samples': samples}
    rounds = 1 if s.quick else 2
    runs: dict[str, list[dict]] = {'numba': [], 'python': []}
    for _ in range(rounds):
        for mode in ('numba', 'python'):
            runs[mode].append(_sim_run(cfg, mode))
    best = {m: min(r, key=lambda x: x['wall_us']) for m, r in runs.items()}
    cpu = {m: min(x['cpu_us'] for x in r) for m, r in runs.items()}
    digests = {x['digest'] for r in runs.values() for x in r}
    return {'name': name, 'us_per_sample': best['numba']['wall_us'],
            'python_us_per_sample': best['python']['wall_us'],
            'ratio_vs_python': best['python']['wall_us'] / best['numba']['wall_us'],
            'cpu_us_per_sample': cpu['numba'], 'python_cpu_us_per_sample': cpu['python'],
            'cpu_ratio_vs_python': cpu['python'] / cpu['numba'],
            'outputs_identical': len(digests) == 1, 'samples': samples, 'rounds': rounds,
            'wall_us_all_rounds': {m: [round(x['wall_us'], 2) for x in r] for m, r in runs.items()},
            'config': cfg,
            'data': 'simulate(config, with_reference=False) after a 200-sample warm-up, in a fresh '
                    'process per run, ANC_KERNELS=numba and =python alternated'}
