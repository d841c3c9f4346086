"""Independent jobs on local processes or on a Dask ``distributed`` cluster.

``anc study`` (its in-process seeds) and ``scripts/sweep_pdc.py`` (its cells and seeds) hand
their jobs to the runner :func:`job_runner` returns: by default local processes
(``concurrent.futures``), with ``scheduler`` the Dask cluster at that address. The job function
must be a pure function of its job, importable by the workers (a module-level function of an
installed package): then both runners give the same numbers.
"""
from __future__ import annotations

import os

__all__ = ['DaskJobs', 'Jobs', 'LocalJobs', 'job_runner', 'workers']


def workers(n: int | None = None) -> int:
    """``n`` if given, else the CPUs this process may run on."""
    if n:
        return int(n)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class Jobs:
    """A job runner: ``submit(job)`` returns a future, ``result(future)`` its value; ``where``
    says where the jobs run. A context manager (``close`` on exit)."""

    where = ''

    def submit(self, job):
        raise NotImplementedError

    @staticmethod
    def result(future):
        return future.result()

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalJobs(Jobs):
    """``fn(job)`` on ``workers`` local processes (``concurrent.futures``; spawned, not forked: a
    caller running ROS has threads a fork would not carry over). ``initializer`` runs once in
    every worker."""

    def __init__(self, fn, workers: int, initializer=None):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.fn = fn
        self.pool = ProcessPoolExecutor(max_workers=workers, initializer=initializer,
                                        mp_context=multiprocessing.get_context('spawn'))
        self.where = f'{workers} local process{"es" if workers != 1 else ""}'

    def submit(self, job):
        return self.pool.submit(self.fn, job)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskJobs(Jobs):
    """``fn(job)`` on the Dask ``distributed`` cluster at ``address`` (``--scheduler``)."""

    def __init__(self, fn, address: str):
        from distributed import Client

        self.fn = fn
        self.client = Client(address, timeout=30)
        self.where = f'the Dask cluster at {address}'

    def submit(self, job):
        return self.client.submit(self.fn, job, pure=False)

    def close(self) -> None:
        self.client.close()


def job_runner(fn, scheduler: str | None = None, n_workers: int | None = None,
               initializer=None) -> Jobs:
    """The Dask cluster at ``scheduler`` if given, else ``n_workers`` local processes (default:
    the CPUs available; ``initializer`` applies to local processes only)."""
    if scheduler:
        return DaskJobs(fn, scheduler)
    return LocalJobs(fn, workers(n_workers), initializer=initializer)
