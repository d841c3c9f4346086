"""Scale-out of the study's seed jobs: a Dask ``distributed`` cluster gives exactly the numbers of
a plain in-process loop, ``anc study --scheduler`` the study of the local process pool, and
``scripts/sweep_pdc.py --scheduler`` the sweep of the local process pool.

The cluster and the local pools live in subprocesses: this process starts no process of its own
(multiprocessing's resource tracker would outlive the session and trip the suite's hygiene check).
"""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from anc_suite import study
from anc_suite.study import jobs as job_runners
from anc_suite.study import seeds

pytest.importorskip('distributed')


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


CLUSTER = """
import sys
from distributed import LocalCluster
with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
    print(c.scheduler_address, flush=True)
    sys.stdin.read()
"""


@pytest.fixture(scope='module')
def cluster_address():
    proc = subprocess.Popen([sys.executable, '-c', CLUSTER], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        address = proc.stdout.readline().strip()
        assert address.startswith('tcp://'), address
        yield address
    finally:
        proc.stdin.close()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_seed_jobs_identical_on_dask_and_in_process(cluster_address):
    specs = [s for s in study.RUNS if s.id in ('isolator/str', 'isolator/pdc-online-B', 'duct/pdc-online-B')]
    samples = {'isolator': 1500, 'duct': 1200}
    jobs = seeds._seed_jobs(specs, samples, 3, sensitivity=False)
    # 2 plants x seeds 2, 3 (seed 1's PDC models come from its graph run)
    assert len(jobs) == 4
    runner = job_runners.DaskJobs(study.run_seed_group, cluster_address)
    try:
        futures = [runner.submit(job) for job in jobs]
        dask = [item for f in futures for item in runner.result(f)]
    finally:
        runner.close()
    inline = [item for job in jobs for item in study.run_seed_group(job)]
    assert len(dask) == len(inline) == 6      # 3 runs x seeds 2, 3
    for a, b in zip(dask, inline, strict=True):
        assert (a['key'], a['seed']) == (b['key'], b['seed'])
        assert a['metrics'].keys() == b['metrics'].keys()
        for k in a['metrics']:
            assert _same(a['metrics'][k], b['metrics'][k]), (a['key'], a['seed'], k)


@pytest.mark.slow
def test_study_command_with_scheduler_matches_the_local_run(cluster_address, tmp_path):
    """`anc study --scheduler ADDRESS` writes the same runs and comparisons as the local run (two
    whole quick studies, 25-45 s: a slow test; the seed jobs and the sweep are compared on the
    cluster in the default run)."""
    docs = []
    for extra in ([], ['--scheduler', cluster_address]):
        out = tmp_path / ('dask' if extra else 'local')
        proc = subprocess.run([sys.executable, '-m', 'anc_suite.cli', 'study', '--quick', '--seeds', '3',
                               '--run', 'isolator/pdc-online-A', '--run', 'isolator/pdc-online-B',
                               '--no-sensitivity', '--no-scenarios', '--out', str(out),
                               *extra], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        docs.append(json.loads((out / 'study.json').read_text()))
    local, dask = docs
    volatile = {'samples_per_s', 'bag'}
    for a, b in zip(local['runs'], dask['runs'], strict=True):
        assert a.keys() == b.keys()
        for k in a.keys() - volatile:
            assert _same(a[k], b[k]), (a['id'], k)
    assert len(local['comparisons']) == 1                   # B - A
    assert local['comparisons'] == dask['comparisons']


def test_sweep_with_scheduler_matches_the_local_run(cluster_address, tmp_path):
    """`scripts/sweep_pdc.py --scheduler ADDRESS`: the same runs, cells and pick as local processes
    (a grid of 2 cells x 2 seeds, schemes A, B, C, short runs)."""
    script = Path(__file__).resolve().parent.parent / 'scripts' / 'sweep_pdc.py'
    docs = []
    for extra in (['--workers', '1'], ['--scheduler', cluster_address]):
        out = tmp_path / ('dask' if '--scheduler' in extra else 'local')
        proc = subprocess.run([sys.executable, str(script), '--seeds', '2', '--samples', '2000',
                               '--etas', '7e-9,2e-8', '--amplitudes', '3', '--out', str(out), *extra],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-3000:]
        docs.append(json.loads((out / 'grid.json').read_text()))
    local, dask = docs
    assert local['meta']['where'] == '1 local process'
    assert dask['meta']['where'] == f'the Dask cluster at {cluster_address}'
    assert len(local['runs']) == 2 * 2 * 3 and len(local['cells']) == 2 * 3
    assert any(math.isfinite(r['attenuation_db']) and r['attenuation_db'] > 3 for r in local['runs'])
    for key in ('runs', 'cells', 'pick'):
        assert _same(local[key], dask[key]), key
