"""The benchmark suite (issue 6): fast paths change no result, and ``anc bench`` runs every case.

Speed targets are *not* asserted here (they live in ``anc bench``'s JSON); these tests check that
the optimised estimators agree with plain references to 1e-9 and that the bench's output has the
documented shape with every case either measured or honestly skipped.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anc_bench import CASE_NAMES, TARGETS, evaluate_targets
from anc_bench.cases import NumpyNaiveRLS
from anc_bench.timing import summarize, time_interleaved
from anc_control.estimators import RLS, Projection
from anc_suite import registry
from anc_suite.cli import ros as cli_ros


# -- plain references (textbook eqs 4-5 and 18, full matrices, no BLAS calls) -------------------
def reference_rls(phis, ys, delta, lam, trace_max):
    n = phis.shape[1]
    P = np.eye(n) * delta
    theta = np.zeros(n)
    errors, windups = [], 0
    for phi, y in zip(phis, ys, strict=True):
        err = y - phi @ theta
        errors.append(err)
        pphi = P @ phi
        denom = lam + phi @ pphi
        theta = theta + pphi * err / denom
        P = (P - np.outer(pphi, pphi) / denom) / lam
        tr = np.trace(P)
        if tr > trace_max:
            P = P * (trace_max / tr)
            windups += 1
    return theta, P, np.array(errors), windups


def reference_projection(phis, ys, eta, c):
    theta = np.zeros(phis.shape[1])
    errors = []
    for phi, y in zip(phis, ys, strict=True):
        err = y - phi @ theta
        errors.append(err)
        theta = theta + eta * phi * err / (c + phi @ phi)
    return theta, np.array(errors)


def _stream(seed, n, steps, scale):
    rng = np.random.default_rng(seed)
    phis = scale * rng.standard_normal((steps, n))
    ys = phis @ rng.standard_normal(n) + 0.1 * rng.standard_normal(steps)
    return phis, ys


def _close(a, b, tol=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max()) <= tol * max(1.0, float(np.abs(b).max()))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), steps=st.integers(1, 80),
       delta=st.floats(0.1, 1e3), lam=st.floats(0.9, 1.0), scale=st.floats(0.1, 10.0),
       guard=st.sampled_from([None, 'tight']))
def test_rls_fast_path_equals_reference(seed, n, steps, delta, lam, scale, guard):
    phis, ys = _stream(seed, n, steps, scale)
    # 'tight' makes the windup guard act (trace bound below the initial n·δ)
    trace_max = 0.5 * n * delta if guard == 'tight' else 1e4 * n * max(delta, 1.0)
    est = RLS(n, delta=delta, forgetting=lam, trace_max=trace_max)
    errors = np.array([est.update(phi, y) for phi, y in zip(phis, ys, strict=True)])
    theta, P, ref_errors, windups = reference_rls(phis, ys, delta, lam, trace_max)
    assert _close(est.theta, theta)
    assert _close(errors, ref_errors)
    assert _close(est.covariance(), P)
    assert math.isclose(est.trace(), np.trace(P), rel_tol=1e-9)
    assert est.windup_events == windups


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 250), steps=st.integers(1, 60),
       eta=st.floats(0.01, 1.99), c=st.floats(1e-3, 10.0), scale=st.floats(0.01, 10.0))
def test_projection_fast_path_equals_reference(seed, n, steps, eta, c, scale):
    phis, ys = _stream(seed, n, steps, scale)
    est = Projection(n, eta=eta, c=c)
    errors = np.array([est.update(phi, y) for phi, y in zip(phis, ys, strict=True)])
    theta, ref_errors = reference_projection(phis, ys, eta, c)
    assert _close(est.theta, theta)
    assert _close(errors, ref_errors)


def test_rls_200_matches_the_numpy_naive_peer():
    phis, ys = _stream(3, 200, 400, 1.0)
    fast, naive = RLS(200, delta=1000.0), NumpyNaiveRLS(200, delta=1000.0)
    for phi, y in zip(phis, ys, strict=True):
        assert math.isclose(fast.update(phi, y), naive.update(phi, y), rel_tol=1e-9, abs_tol=1e-9)
    assert _close(fast.theta, naive.theta)
    assert _close(fast.covariance(), naive.P)


def test_forgetting_scale_folds_back_into_P_without_changing_results():
    # one excited direction, λ = 0.5: the others grow as 2^k, so the internal scale passes 1e100
    # and is folded into the matrix; P, θ and the trace must still be the textbook values
    n, steps = 4, 400
    phis = np.zeros((steps, n))
    phis[:, 0] = np.linspace(0.5, 1.5, steps)
    ys = 2.0 * phis[:, 0]
    est = RLS(n, delta=1.0, forgetting=0.5, trace_max=math.inf)
    for phi, y in zip(phis, ys, strict=True):
        est.update(phi, y)
    theta, P, _, _ = reference_rls(phis, ys, 1.0, 0.5, math.inf)
    assert est.trace() > 1e100
    assert math.isclose(est.trace(), np.trace(P), rel_tol=1e-9)
    assert _close(est.theta, theta)
    assert np.allclose(est.covariance(), P, rtol=1e-9, atol=0.0)


def test_assigning_P_resets_the_covariance_and_the_scale():
    est = RLS(3, delta=10.0, forgetting=0.9)
    for phi in np.eye(3):
        est.update(phi, 1.0)
    est.P = np.eye(3) * 5.0          # covariance resetting, as ArxIdentifier.configure(delta=…) does
    assert est.trace() == pytest.approx(15.0)
    before = est.theta.copy()
    est.update(np.array([1.0, 0.0, 0.0]), 0.0)
    assert est.theta[0] == pytest.approx(before[0] - 5.0 / (0.9 + 5.0) * before[0])
    with pytest.raises(ValueError, match='P must have shape'):
        est.P = np.eye(2)


@pytest.mark.parametrize('cls', [RLS, Projection])
@pytest.mark.parametrize('bad', ['nan_phi', 'inf_phi', 'ninf_phi', 'nan_y', 'inf_y'])
@pytest.mark.parametrize('theta_zero', [True, False])
def test_non_finite_input_raises_and_leaves_state(cls, bad, theta_zero):
    n = 5
    est = cls(n)
    if not theta_zero:
        for phi, y in zip(*_stream(1, n, 10, 1.0), strict=True):
            est.update(phi, y)
    theta = est.theta.copy()
    P = est.covariance().copy() if isinstance(est, RLS) else None
    phi, y = np.ones(n), 1.0
    if bad.endswith('phi'):
        phi[2] = {'nan_phi': np.nan, 'inf_phi': np.inf, 'ninf_phi': -np.inf}[bad]
    else:
        y = {'nan_y': np.nan, 'inf_y': np.inf}[bad]
    with pytest.raises(ValueError, match='non-finite'):
        est.update(phi, y)
    assert np.array_equal(est.theta, theta)
    if P is not None:
        assert np.array_equal(est.covariance(), P)


def test_time_interleaved_feeds_every_runner_the_same_samples_in_order():
    seen = {'a': [], 'b': []}
    steps = {name: (lambda k, name=name: seen[name].append(k)) for name in seen}
    times = time_interleaved(steps, n_samples=23, warmup=4, block=10, settle=2)
    assert seen['a'] == seen['b'] == list(range(27))
    # turns of 10, 10, 3 samples, the first 2 of each untimed
    assert all(v.size == 23 - 3 * 2 for v in times.values())
    stats = summarize(times['a'])
    assert stats['timed_samples'] == 17 and stats['p10_us'] <= stats['us_per_sample'] <= stats['p90_us']


def test_targets_compute_ratios_and_report_unmeasured_as_none():
    cases = [{'name': 'rls-200', 'us_per_sample': 10.0},
             {'name': 'padasip-rls-200', 'us_per_sample': 500.0},
             {'name': 'numpy-naive-rls-200', 'us_per_sample': 30.0},
             {'name': 'graph-isolator-str', 'us_per_sample': 100.0, 'samples_per_s': 10000.0},
             {'name': 'rclpy-pingpong', 'us_per_sample': 25.0, 'round_trips_per_s': 40000.0},
             {'name': 'realtime-3khz', 'us_per_sample': None, 'late_fraction': 0.02},
             {'name': 'realtime-2khz', 'us_per_sample': None, 'skipped': 'not landed'}]
    t = {x['id']: x for x in evaluate_targets(cases)}
    assert set(t) == {tid for tid, *_ in TARGETS}
    assert t['rls-200-us']['met'] is True
    assert t['rls-200-vs-padasip']['value'] == pytest.approx(50.0) and t['rls-200-vs-padasip']['met']
    assert t['rls-200-vs-numpy-naive']['value'] == pytest.approx(3.0)
    assert t['rls-200-vs-numpy-naive']['met'] is False
    assert t['graph-vs-pingpong']['value'] == pytest.approx(0.25) and t['graph-vs-pingpong']['met']
    assert t['realtime-3khz-measured']['met'] is True
    assert t['realtime-2khz-late']['met'] is None and t['realtime-2khz-late']['value'] is None
    assert t['pdc-duct-us']['met'] is None
    assert t['realtime-host-bags-complete']['value'] is None


def test_the_host_bag_target_needs_every_host_case_complete():
    cases = [{'name': 'realtime-host-duct-str-3khz', 'us_per_sample': None, 'bag_complete': True},
             {'name': 'realtime-host-duct-pdc-3khz', 'us_per_sample': None, 'bag_complete': False}]
    t = {x['id']: x for x in evaluate_targets(cases)}
    assert t['realtime-host-bags-complete']['value'] == 0.0
    assert t['realtime-host-bags-complete']['met'] is False
    t = {x['id']: x for x in evaluate_targets(cases[:1])}
    assert t['realtime-host-bags-complete']['met'] is True


#: the ``anc`` console script, run by this interpreter
ANC = [sys.executable, '-c', 'import sys; from anc_suite.cli import main; sys.exit(main())']


def test_unknown_case_is_a_user_error():
    proc = subprocess.run([*ANC, 'bench', '--case', 'no-such-case'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert 'no case matches' in proc.stderr and 'rls-200' in proc.stderr


#: which module each case measures: a skipped case is only acceptable while that is missing
_CASE_NEEDS = {
    'str-duct': [('anc_plants.duct', 'DuctPlant')], 'str-duct-rls': [('anc_plants.duct', 'DuctPlant')],
    'str-isolator': [('anc_plants.isolator', 'IsolatorPlant')],
    'str-magnetostrictive': [('anc_plants.magnetostrictive', 'MagnetostrictivePlant')],
    'pdc-duct': [('anc_plants.duct', 'DuctPlant'), ('anc_control.pdc', 'PlantDisturbanceCanceler')],
    'pdc-isolator-B': [('anc_plants.isolator', 'IsolatorPlant'),
                       ('anc_control.pdc', 'PlantDisturbanceCanceler')],
    'graph-isolator-str': [('anc_suite.ros.graph', 'NodeGraph')],
    'realtime-2khz': [('anc_suite.nodes.plant', None), ('anc_suite.nodes.str_controller', None)],
    'realtime-3khz': [('anc_suite.nodes.plant', None), ('anc_suite.nodes.str_controller', None)],
}


def _missing(module, attr) -> bool:
    """The module is absent, still the 'not implemented yet' placeholder, or lacks ``attr``."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError:
        return True
    return hasattr(mod, 'not_implemented') or (attr is not None and not hasattr(mod, attr))


#: the realtime host cases: their quick runs are a slow test of their own (≈ 1 min)
HOST = [n for n in CASE_NAMES if n.startswith('realtime-host-')]
#: the discovery cases (every executable started, ≈ 40 s quick): a slow test of their own too
DISCOVERY = [n for n in CASE_NAMES if n.startswith('discovery-')]
#: the sound-card cases: their own JACK servers; test_audio_io.py runs one
AUDIO = [n for n in CASE_NAMES if n.startswith('audio-')]


@pytest.mark.slow     # ≈ 40 s alone after the workers, of make test's budget: make test-slow
@pytest.mark.serial   # its timing cases (realtime pace, a node's parameters within 20 s of its
# start) are what a loaded machine breaks: run alone, after the workers
def test_quick_bench_writes_every_case_to_json(tmp_path):
    selected = [n for n in CASE_NAMES if n not in HOST and n not in DISCOVERY and n not in AUDIO]
    doc = _quick_bench(tmp_path, *[arg for n in selected for arg in ('--case', n)], timeout=300)
    names = [c['name'] for c in doc['cases']]
    assert names == selected
    for case in doc['cases']:
        assert 'us_per_sample' in case
        assert 'error' not in case, case
        if 'skipped' in case:
            assert case['us_per_sample'] is None and case['skipped']
            needs = _CASE_NEEDS.get(case['name'])
            assert needs and any(_missing(m, a) for m, a in needs), \
                f'{case["name"]} skipped although what it measures is there: {case["skipped"]}'
            continue
        measured = [case.get(k) for k in ('us_per_sample', 'samples_per_s', 'late_fraction',
                                          'median_s', 'first_call_compile_s')]
        assert any(v is not None for v in measured), case
        if case['us_per_sample'] is not None:
            assert math.isfinite(case['us_per_sample']) and case['us_per_sample'] > 0
        if case['name'] not in ('graph-isolator-str', 'discovery-parameters',
                                'discovery-first-sample', 'kernels-jit') and not (
                case['name'].startswith(('realtime', 'simulate-'))):
            # per-sample timed cases: the median of many individually timed samples
            assert case['timed_samples'] >= 100
            assert case['p10_us'] <= case['us_per_sample'] <= case['p90_us']
    by_name = {c['name']: c for c in doc['cases']}
    rls = by_name['rls-200']
    assert rls['theta_max_rel_diff_vs_naive'] <= 1e-9
    if 'skipped' not in by_name['padasip-rls-200']:
        assert by_name['padasip-rls-200']['theta_max_rel_diff_vs_naive'] <= 1e-6
    for name, case in by_name.items():
        if 'replay_max_abs_diff' in case:          # the timed replay redid the recorded loop
            assert case['replay_max_abs_diff'] <= 1e-12, name
    for name, case in by_name.items():
        if name.startswith('simulate-') and 'skipped' not in case:
            # the two runs gave the same samples; the ratio is of the two measured rates
            assert case['outputs_identical'] is True, name
            assert case['ratio_vs_python'] == pytest.approx(
                case['python_us_per_sample'] / case['us_per_sample'])
        if name.startswith('kernel-') and 'skipped' not in case:
            assert case['python_us_per_sample'] > 0 and case['ratio_vs_python'] > 0
    jit = by_name['kernels-jit']
    if 'skipped' not in jit:          # a compile into an empty cache, then a load from it
        assert set(jit['compile_per_kernel_s']) == set(jit['cached_per_kernel_s'])
        assert jit['first_call_compile_s'] > 0 and jit['first_call_cached_s'] > 0
    graph = by_name['graph-isolator-str']
    if 'skipped' not in graph:       # the graph did the lockstep run that simulate() does
        assert graph['samples'] == doc['settings']['graph_samples']
        assert graph['max_abs_diff_vs_simulate'] <= 1e-9
        assert graph['us_per_sample'] == pytest.approx(1e6 / graph['samples_per_s'])
        # the rate is over the samples after the warm-up; the whole run's rate is there too
        assert 0 < graph['warmup_samples'] < graph['samples']
        assert graph['rate_samples'] == graph['samples'] - 1 - graph['warmup_samples']
        assert graph['samples_per_s_whole_run'] > 0
    for name in ('realtime-2khz', 'realtime-3khz'):
        case = by_name[name]
        if 'skipped' not in case:
            assert case['ticks'] == round(case['rate_hz'] * doc['settings']['realtime_s'])
            assert 0.0 <= case['late_fraction'] <= 1.0
            assert case['late_ticks'] <= case['ticks'] - case['held_ticks']
            for ref in ('bare_clock_late_fraction', 'pingpong_late_fraction'):
                assert 0.0 <= case[ref] <= 1.0, (name, ref)
    assert [t['id'] for t in doc['targets']] == [tid for tid, *_ in TARGETS]
    for t in doc['targets']:          # each verdict is its comparison of the measured value
        if t['value'] is None:
            assert t['met'] is None, t
        elif t['op'] == '<=':
            assert t['met'] is (t['value'] <= t['threshold']), t
        elif t['op'] == '>=':
            assert t['met'] is (t['value'] >= t['threshold']), t
        else:
            assert t['op'] == 'measured' and t['met'] is True, t
    m = doc['machine']
    for key in ('cpu_model', 'logical_cores', 'blas', 'numpy', 'scipy', 'load_average_start',
                'load_average_end', 'blas_during_bench'):
        assert key in m, key
    assert all(b['num_threads'] == 1 for b in m['blas_during_bench'])
    assert doc['settings']['quick'] is True


@pytest.mark.skipif(not Path('/dev/shm').is_dir(), reason='no /dev/shm')
def test_shm_cleanup_removes_only_unused_new_fastdds_files():
    from anc_suite.ros.shm import clean_shm
    from anc_suite.ros.shm import shm_files as _shm_files

    tag = f'fastdds_anc_bench_test_{os.getpid()}'
    before = _shm_files()
    dead, live = Path(f'/dev/shm/{tag}_dead'), Path(f'/dev/shm/{tag}_live')
    companions = [Path(f'/dev/shm/{tag}_dead_el'), Path(f'/dev/shm/{tag}_live_el')]
    for p in (dead, live, *companions):
        p.write_bytes(b'x')
    old = Path(f'/dev/shm/{tag}_old')
    try:
        with open(live, 'rb'):                      # a live segment: it and its lock file stay
            removed = clean_shm(before)
        assert f'{tag}_dead' in removed and f'{tag}_dead_el' in removed
        assert live.exists() and companions[1].exists()
        assert not dead.exists() and not companions[0].exists()
        old.write_bytes(b'x')                       # present in the snapshot: never touched
        assert f'{tag}_old' not in clean_shm(_shm_files())
        assert old.exists()
    finally:
        for p in (dead, live, old, *companions):
            p.unlink(missing_ok=True)


def _quick_bench(tmp_path, *args, timeout: float = 600) -> dict:
    """``anc bench --quick --json F *args`` as a user runs it: exit 0, the JSON document."""
    out = tmp_path / 'bench.json'
    proc = subprocess.run([*ANC, 'bench', '--quick', '--json', str(out), *args],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(out.read_text())


@pytest.mark.slow
def test_quick_bench_discovery_cases(tmp_path):
    """The discovery cases, quick: how long a node takes to answer for its parameters and the
    plant to see its first u, per start, in the discovery range the bench states."""
    doc = _quick_bench(tmp_path, *[a for n in DISCOVERY for a in ('--case', n)])
    assert [c['name'] for c in doc['cases']] == DISCOVERY
    for case in doc['cases']:
        assert 'error' not in case and 'skipped' not in case, case
        assert case['discovery_range'], case
    by_name = {c['name']: c for c in doc['cases']}
    disc = by_name['discovery-parameters']
    # every executable that starts on any machine (audio_io needs an audio server)
    needs_server = {n.executable for n in registry.NODES.values() if n.needs}
    assert needs_server == {'audio_io'}
    assert set(disc['per_executable']) == set(cli_ros.EXECUTABLES) - needs_server
    assert 0 < disc['median_s'] <= disc['max_s'] < 20.0
    first = by_name['discovery-first-sample']
    assert 0 < first['median_s'] <= first['max_s'] < 30.0 and len(first['seconds']) >= 1


@pytest.mark.slow
def test_quick_bench_host_cases(tmp_path):
    """The realtime host cases, quick (short runs): every field the acceptance needs, the bag
    complete, the histograms consistent with the ticks."""
    doc = _quick_bench(tmp_path, '--case', 'realtime-host-*')
    assert [c['name'] for c in doc['cases']] == HOST
    for case in doc['cases']:
        assert 'error' not in case and 'skipped' not in case, case
        assert case['ticks'] == round(case['rate_hz'] * case['duration_s'])
        assert 0.0 <= case['late_fraction'] <= 1.0 and case['u_latency_p99_us'] > 0
        assert case['bag_complete'] is True, case['bag_topics']
        for ref in ('bare_clock_late_fraction', 'pingpong_late_fraction'):
            assert 0.0 <= case[ref] <= 1.0
        hist = case['histograms']
        assert sum(hist['tick_lateness']) == sum(hist['u_latency']) == case['ticks']
    swap = next(c for c in doc['cases'] if c['name'] == 'realtime-host-swap-magnetostrictive-2khz')
    assert [(e['node'], e['parameter']) for e in swap['events']] == [
        ('plant', 'actuation_topic'), ('pdc', 'eta'), ('plant', 'actuation_topic'), ('str', 'forgetting')]


def test_a_multichannel_host_case_runs_its_file_with_synthetic_paths(tmp_path):
    """realtime-host-8x8-2khz: the room's parameter file with 8 × 8 random paths of the room's
    length written next to the bag, every section matching the nodes under the namespace."""
    import yaml

    from anc_bench import host_cases

    bag = tmp_path / 'bag'
    rec, host = host_cases._host_commands('realtime-host-8x8-2khz', '/ns', 1000, bag)
    pf = next(Path(a) for a in host if a.endswith('.yaml'))
    doc = yaml.safe_load(pf.read_text())
    plant = doc['/**/plant']['ros__parameters']
    assert plant['max_samples'] == 1000 and plant['actuation_topic'] == 'fxlms/u'
    S, P = np.load(plant['secondary_path']), np.load(plant['primary_path'])
    room = np.load(Path(__file__).resolve().parents[1] / "examples/room/room4x4_secondary.npy")
    assert S.shape == (8, 8, room.shape[2]) and P.shape == (8, room.shape[2])
    assert np.all(S[:, :, :3] == 0.0) and host_cases._plant_channels('realtime-host-8x8-2khz') == 8
    assert host_cases._plant_channels('realtime-host-room4x4-2khz') == 4
    assert '/**/fxlms' in doc
