"""Scale-out of the study's seed jobs: a Dask ``distributed`` cluster gives exactly the numbers of
the local process pool (and of a plain in-process loop)."""
import json
import math
import subprocess
import sys

import pytest

from anc_suite import study

distributed = pytest.importorskip('distributed')


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope='module')
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


def _run(runner, jobs):
    try:
        futures = [runner.submit(job) for job in jobs]
        runner.graph_done()
        return [item for f in futures for item in runner.result(f)]
    finally:
        runner.close()


def test_seed_jobs_identical_on_dask_and_local_processes(cluster):
    specs = [s for s in study.RUNS if s.id in ('isolator/str', 'isolator/pdc-online-B', 'duct/pdc-online-B')]
    samples = {'isolator': 1500, 'duct': 1200}
    jobs = study._seed_jobs(specs, samples, 3, sensitivity=False)
    assert len(jobs) == 4                                   # 2 plants x seeds 2, 3
    local = _run(study._LocalJobs(2), jobs)
    dask = _run(study._DaskJobs(cluster.scheduler_address), jobs)
    inline = [item for job in jobs for item in study.run_seed_group(job)]
    assert len(local) == len(dask) == len(inline) == 6
    for a, b, c in zip(local, dask, inline, strict=True):
        assert (a['key'], a['seed']) == (b['key'], b['seed']) == (c['key'], c['seed'])
        assert a['metrics'].keys() == b['metrics'].keys()
        for k in a['metrics']:
            assert _same(a['metrics'][k], b['metrics'][k]), (a['key'], a['seed'], k)
            assert _same(a['metrics'][k], c['metrics'][k]), (a['key'], a['seed'], k)


def test_study_command_with_scheduler_matches_the_local_run(cluster, tmp_path):
    """`anc study --scheduler ADDRESS` writes the same runs and comparisons as the local run."""
    docs = []
    for extra in ([], ['--scheduler', cluster.scheduler_address]):
        out = tmp_path / ('dask' if extra else 'local')
        proc = subprocess.run([sys.executable, '-m', 'anc_suite.cli', 'study', '--quick', '--seeds', '3',
                               '--run', 'isolator/pdc-online-A', '--run', 'isolator/pdc-online-B',
                               '--no-sensitivity', '--out', str(out),
                               *extra], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        docs.append(json.loads((out / 'study.json').read_text()))
    local, dask = docs
    volatile = {'samples_per_s', 'bag'}
    for a, b in zip(local['runs'], dask['runs'], strict=True):
        assert {k: v for k, v in a.items() if k not in volatile} == \
               {k: v for k, v in b.items() if k not in volatile}
    assert len(local['comparisons']) == 1                   # B - A
    assert local['comparisons'] == dask['comparisons']
