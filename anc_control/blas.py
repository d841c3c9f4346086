"""One BLAS thread for per-sample work.

The cores do level-2 BLAS on vectors of a few hundred elements per sample (RLS with 200
parameters: ``dsymv`` + ``dsyr`` on a 200×200 covariance). Handing such small operations to a pool
of BLAS threads costs more than it saves: on the 2-core development machine the duct PDC took
≈ 370 µs per sample with OpenBLAS's default threads against ≈ 30–100 µs with one. Every per-sample
loop of the suite (``simulate``, the nodes, the graph, the benchmarks) runs inside
:func:`single_blas_thread`.
"""
from __future__ import annotations

import contextlib

__all__ = ['single_blas_thread']


@contextlib.contextmanager
def single_blas_thread():
    """Limit BLAS (OpenBLAS/MKL/BLIS) to one thread inside the block, restoring it afterwards."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api='blas'):
        yield
