"""Timing primitives and machine description for ``anc bench``.

Per-sample cases time every call with :func:`time.perf_counter_ns` (≈ 0.1 µs resolution and
overhead here) and report the median over the timed samples; peers are timed *interleaved* in
blocks on the same data, so that a load change on a shared machine hits them alike.
"""
from __future__ import annotations

import datetime as _dt
import importlib.metadata as _md
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ['SkipCase', 'summarize', 'time_steps', 'time_interleaved', 'machine_info', 'load_average']


class SkipCase(Exception):
    """A case cannot run because a component it measures is unavailable."""


def summarize(ns: np.ndarray) -> dict:
    """Statistics (µs) of per-sample times given in nanoseconds."""
    us = np.asarray(ns, dtype=np.float64) / 1e3
    if us.size == 0:
        raise ValueError('no timed samples')
    q = np.percentile(us, [10, 90, 99])
    return {'us_per_sample': float(np.median(us)), 'mean_us': float(us.mean()),
            'p10_us': float(q[0]), 'p90_us': float(q[1]), 'p99_us': float(q[2]),
            'max_us': float(us.max()), 'timed_samples': int(us.size)}


def time_steps(step: Callable[[int], object], n_samples: int, warmup: int) -> np.ndarray:
    """Call ``step(k)`` for k = 0 … warmup + n_samples − 1; return the ns of the last n_samples."""
    if n_samples < 1 or warmup < 0:
        raise ValueError(f'n_samples must be >= 1 and warmup >= 0, got {n_samples}, {warmup}')
    clock = time.perf_counter_ns
    for k in range(warmup):
        step(k)
    out = np.empty(n_samples, dtype=np.int64)
    for i in range(n_samples):
        k = warmup + i
        t0 = clock()
        step(k)
        out[i] = clock() - t0
    return out


def time_interleaved(steps: dict[str, Callable[[int], object]], n_samples: int, warmup: int,
                     block: int = 250, settle: int = 5) -> dict[str, np.ndarray]:
    """Time several implementations on the same sample stream, alternating in blocks.

    Each ``steps[name](k)`` processes sample k of the shared data (in order, k = 0, 1, …). All run
    their ``warmup`` samples first (untimed); then they take turns for ``block`` samples each, and
    the first ``settle`` samples of every turn (cold caches after the switch) are run but not timed.
    Returns ns per timed sample for each name (n_samples − settle·turns of them).
    """
    if block <= settle:
        raise ValueError(f'block must be > settle, got {block}, {settle}')
    clock = time.perf_counter_ns
    for step in steps.values():
        for k in range(warmup):
            step(k)
    out: dict[str, list[int]] = {name: [] for name in steps}
    k0 = warmup
    end = warmup + n_samples
    while k0 < end:
        k1 = min(k0 + block, end)
        for name, step in steps.items():
            rec = out[name]
            for k in range(k0, k1):
                t0 = clock()
                step(k)
                dt = clock() - t0
                if k - k0 >= settle:
                    rec.append(dt)
        k0 = k1
    return {name: np.asarray(v, dtype=np.int64) for name, v in out.items()}


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _version(dist: str) -> str | None:
    try:
        return _md.version(dist)
    except _md.PackageNotFoundError:
        return None


def _git_revision() -> str | None:
    root = Path(__file__).resolve().parent.parent
    if not (root / '.git').exists():
        return None
    try:
        rev = subprocess.run(['git', '-C', str(root), 'rev-parse', '--short', 'HEAD'],
                             capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(['git', '-C', str(root), 'status', '--porcelain', '--untracked-files=no'],
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if rev.returncode != 0:
        return None
    return rev.stdout.strip() + ('-dirty' if dirty.stdout.strip() else '')


def _blas_info() -> list[dict]:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    keys = ('user_api', 'internal_api', 'version', 'num_threads', 'threading_layer', 'architecture')
    out = []
    for lib in threadpool_info():
        entry = {k: lib.get(k) for k in keys}
        entry['library'] = os.path.basename(lib.get('filepath') or '')
        out.append(entry)
    return out


def machine_info() -> dict:
    """CPU, cores, BLAS libraries with their thread counts, versions, load — for the JSON."""
    usable: int | None
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        'cpu_model': _cpu_model(),
        'logical_cores': os.cpu_count(),
        'usable_cores': usable,
        'platform': platform.platform(),
        'python': sys.version.split()[0],
        'numpy': np.__version__,
        'scipy': _version('scipy'),
        'padasip': _version('padasip'),
        'rclpy': _version('ros-rclpy'),
        'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)'),
        'blas': _blas_info(),
        'env': {k: os.environ[k] for k in ('OPENBLAS_CORETYPE', 'OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS',
                                            'MKL_NUM_THREADS') if k in os.environ},
        'git_revision': _git_revision(),
        'date_utc': _dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ'),
        'load_average_start': load_average(),
    }
