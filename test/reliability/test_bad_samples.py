"""Guarantee 1: bad samples (NaN, ±Inf, 1e300) on plant/y into a running STR and PDC, and on
plant/y or plant/x into the feedforward FxLMS.

For that sample the controller outputs its documented safe value (STR: u = 0; PDC and FxLMS:
c = 0, u = δ(k) — docs/design.md and the cores' docstrings), leaves θ, P and the filter weights
(FxLMS: and its feedback model F̂) untouched, counts it, and recovers on the next good sample; the
attenuation at the end of the run is within 1 dB of the same run without bad samples. Tested on
the cores directly and through the nodes on the topic.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from . import loops

BAD = {'nan': math.nan, '+inf': math.inf, '-inf': -math.inf, '1e300': 1e300}
#: bad samples well after convergence; k + 1 not a multiple of the PDC guard period (22)
BAD_AT = (3001, 4501, 6001)
N = 8000


def _params(kind):
    # 1e300 is finite but beyond the cores' plausibility bound y_limit (default 1e12): a bad sample
    return [pytest.param(kind, v, id=f'{kind}-{name}') for name, v in BAD.items()]


@pytest.fixture(scope='module')
def undisturbed():
    cache = {}

    def get(kind):
        if kind not in cache:
            cfg = loops.config(kind, N)
            cache[kind] = (cfg, loops.closed_loop(cfg))
        return cache[kind]
    return get


@pytest.mark.parametrize('kind, value', _params('str') + _params('pdc'))
def test_core_bad_sample_is_safe_untouched_counted_and_recovered(kind, value, undisturbed):
    cfg, ref = undisturbed(kind)
    snap = [k for k in BAD_AT] + [k + 1 for k in BAD_AT]
    run = loops.closed_loop(cfg, inject=lambda k, y: value if k in BAD_AT else y,
                            snapshot_at=snap)
    for k in BAD_AT:
        pre, post, u = run.snapshots[k]
        # the documented safe value
        if kind == 'str':
            assert u == 0.0
        else:
            assert post.c == 0.0 and u == pytest.approx(run.dither[k], abs=0.0)
        # θ, P and the filter weights untouched by the bad sample
        a, b = loops.state_arrays(pre), loops.state_arrays(post)
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f'{name} changed at k={k}')
        # recovery: the next good sample is used again (θ moves) and gives a finite output
        pre1, post1, u1 = run.snapshots[k + 1]
        assert math.isfinite(u1)
        assert not np.array_equal(loops.state_arrays(pre1)['theta'],
                                  loops.state_arrays(post1)['theta']), 'no update after the bad sample'
    assert run.ctrl.diagnostics()['bad_samples'] == len(BAD_AT)
    assert np.isfinite(run.y).all() and np.isfinite(run.u).all()
    a_ref = loops.att_db(cfg, ref.y)
    a_bad = loops.att_db(cfg, run.y)
    assert abs(a_bad - a_ref) <= 1.0, f'attenuation {a_bad:.2f} dB vs {a_ref:.2f} dB undisturbed'


def test_str_attenuates_in_the_reference_run(undisturbed):
    """The comparison above is meaningful: the undisturbed STR cancels (config/isolator.yaml)."""
    cfg, ref = undisturbed('str')
    assert loops.att_db(cfg, ref.y) > 30.0


def test_core_burst_of_bad_samples_recovers():
    """Fifty consecutive NaN samples (2.5 time units of the isolator) once the STR has converged
    from rest: still safe, counted, recovered by the end of the run."""
    n = 10000
    cfg = loops.config('str', n)
    ref = loops.closed_loop(cfg)
    burst = range(5000, 5050)
    run = loops.closed_loop(cfg, inject=lambda k, y: math.nan if k in burst else y)
    assert np.all(run.u[5000:5050] == 0.0)
    assert run.ctrl.diagnostics()['bad_samples'] == 50
    assert abs(loops.att_db(cfg, run.y) - loops.att_db(cfg, ref.y)) <= 1.0


#: the FxLMS on the duct's reference microphone, feedback on, online neutralisation: seven
#: consecutive bad samples, on y and on x (the same on the cores and through the nodes)
FX_SECTION = {'feedback_model': 'online', 'feedback_taps': 32}
FX_N, FX_AT = 2000, 1500
FX_BAD_Y = {FX_AT + 1: math.nan, FX_AT + 3: math.inf, FX_AT + 5: -math.inf, FX_AT + 7: 1e300}
FX_BAD_X = {FX_AT + 2: math.nan, FX_AT + 4: -math.inf, FX_AT + 6: 1e300}
FX_BAD = sorted([*FX_BAD_Y, *FX_BAD_X])
_fx_runs: dict = {}


def _fx_core(n: int = FX_N, shift: int = 0, snapshots: bool = True):
    """The core run of ``n`` samples with the bad samples ``shift`` later (cached)."""
    key = (n, shift)
    if key not in _fx_runs:
        cfg = loops.config('fxlms', n, experiment='duct', fxlms=FX_SECTION)
        by = {k + shift: v for k, v in FX_BAD_Y.items()}
        bx = {k + shift: v for k, v in FX_BAD_X.items()}
        snap = [k + shift for k in FX_BAD] + [k + 1 + shift for k in FX_BAD] if snapshots else []
        _fx_runs[key] = (cfg, loops.closed_loop(cfg, inject=lambda k, y: by.get(k, y),
                                                inject_x=lambda k, x: bx.get(k, x),
                                                snapshot_at=snap))
    return _fx_runs[key]


def test_fxlms_core_bad_y_or_x_is_safe_untouched_counted_and_recovered():
    _, run = _fx_core()
    for k in FX_BAD:
        pre, post, u = run.snapshots[k]
        assert post.c == 0.0 and u == post.dither, (k, post.c, u)
        a, b = loops.state_arrays(pre), loops.state_arrays(post)
        assert set(a) >= {'theta', 'P', 'w', 'feedback_path', 'feedback_P'}
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f'{name} changed at k={k}')
        pre1, post1, u1 = run.snapshots[k + 1]
        assert math.isfinite(u1)
        if k + 1 not in FX_BAD:
            assert not np.array_equal(pre1.weights, post1.weights), 'W not adapted after it'
    d = run.ctrl.diagnostics()
    assert d['bad_samples'] == len(FX_BAD) and d['feedback_resets'] == 0 and d['fir_resets'] == 0
    assert np.isfinite(run.y).all() and np.isfinite(run.u).all()


@pytest.mark.slow
def test_fxlms_core_recovers_within_1_db_after_bad_samples():
    """The seven bad samples at 2 s (converged: 35 dB), then 3000 samples: the attenuation over
    the final 10 % is within 1 dB of the undisturbed run (measured: back within 1 dB 2000 samples
    after, ±0.5 dB from 2500 on)."""
    n, shift = 9000, 6000 - FX_AT
    cfg, run = _fx_core(n, shift, snapshots=False)
    ref = loops.closed_loop(cfg)
    a_ref, a_bad = loops.att_db(cfg, ref.y), loops.att_db(cfg, run.y)
    print(f'fxlms on the duct: {a_ref:.2f} dB undisturbed, {a_bad:.2f} dB with {len(FX_BAD)} bad')
    assert a_ref > 30.0
    assert abs(a_bad - a_ref) <= 1.0, f'attenuation {a_bad:.2f} dB vs {a_ref:.2f} dB undisturbed'


# --------------------------------------------------------------------------------------------
# through the nodes, on the topic
NODE_N = 2500
#: NaN, +Inf, −Inf within 0.01 s of wall time (one throttle window), well after convergence
NODE_BAD = {1501: math.nan, 1503: math.inf, 1505: -math.inf}
NODE_HUGE = {1501: 1e300}
_runs: dict = {}


def _node_run(ros, kind, variant):
    """One graph run per (controller, variant), shared by the tests of this module."""
    from .graphs import RosoutLog, isolator_graph, run_to_end

    key = (kind, variant)
    if key not in _runs:
        bad = {'none': {}, 'bad': NODE_BAD, 'huge': NODE_HUGE}[variant]
        g = isolator_graph(ros, kind, NODE_N, bad=bad)
        log = RosoutLog(g['relay'].node)
        finished = run_to_end(ros, g, 60.0)
        # the plant's exit report on /rosout is the last record of the run: wait for it (bounded)
        ros.spin_until(lambda: any(r.name == 'plant' and 'samples' in r.msg for r in log.records), 5.0)
        _runs[key] = {'finished': finished, 'k': g['plant'].k, 'history': g['plant'].history,
                      'ctrl_history': getattr(g['ctrl'], 'history', None),
                      'counters': g['ctrl'].counters(), 'warnings': log.warnings(kind),
                      'log_names': {rec.name for rec in log.records}}
    return _runs[key]


def _check_node_run(ros, kind, variant, bad):
    r = _node_run(ros, kind, variant)
    assert r['finished'], f'plant stopped at k={r["k"]}'
    h = r['history']
    for k in bad:
        if kind == 'str':
            assert h['u_cmd'][k] == 0.0, f'u({k}) = {h["u_cmd"][k]} is not the safe value'
        else:                         # the documented safe value: c = 0, u = δ(k)
            ch = r['ctrl_history']
            assert ch['c'][k] == 0.0 and h['u_cmd'][k] == ch['dither'][k], (ch['c'][k], h['u_cmd'][k])
        assert math.isfinite(h['u_cmd'][k + 1])
    c = r['counters']
    assert c['core_bad_samples'] == len(bad)
    assert c['processed'] == NODE_N and c['gaps'] == 0
    assert np.isfinite(h['y']).all()
    # the same graph without the bad samples: attenuation within 1 dB
    ref = _node_run(ros, kind, 'none')
    cfg = loops.config(kind, NODE_N)
    a_ref = loops.att_db(cfg, ref['history']['y'])
    a_bad = loops.att_db(cfg, h['y'])
    assert abs(a_bad - a_ref) <= 1.0, f'{a_bad:.2f} dB vs {a_ref:.2f} dB undisturbed'


@pytest.mark.parametrize('kind', ['str', 'pdc'])
def test_node_nan_and_inf_on_topic_are_safe_counted_and_recovered(ros, kind):
    _check_node_run(ros, kind, 'bad', NODE_BAD)


@pytest.mark.parametrize('kind', ['str', 'pdc'])
def test_node_1e300_on_topic_is_safe_counted_and_recovered(ros, kind):
    try:
        _check_node_run(ros, kind, 'huge', NODE_HUGE)
    except ValueError as exc:     # the core's exception out of spin_once
        pytest.fail(f'the node raised: {exc}')


@pytest.mark.parametrize('kind', ['str', 'pdc'])
def test_node_logs_bad_samples_throttled(ros, kind):
    r = _node_run(ros, kind, 'bad')
    assert 'plant' in r['log_names'], 'the /rosout capture itself does not work'
    warns = r['warnings']
    assert 1 <= len(warns) < len(NODE_BAD), f'{kind} warnings: {warns}'


def test_fxlms_node_bad_y_and_x_on_topic_are_safe_counted_and_recovered(ros):
    """fxlms_controller on the duct (reference microphone, feedback on, online neutralisation):
    NaN/±Inf/1e300 on plant/y and on plant/x, each replaced on the topic by a relay. The node
    gives exactly the core's samples with the same bad samples (so the core tests' guarantees
    hold for it), with the safe values and the counters."""
    from .graphs import isolator_graph, run_to_end

    g = isolator_graph(ros, 'fxlms', FX_N, bad=FX_BAD_Y, bad_x=FX_BAD_X, experiment='duct',
                       ctrl_over=FX_SECTION)
    assert run_to_end(ros, g, 60.0), f'plant stopped at k={g["plant"].k}'
    h, ch, c = g['plant'].history, g['ctrl'].history, g['ctrl'].counters()
    for k in FX_BAD:
        assert ch['c'][k] == 0.0 and h['u_cmd'][k] == ch['dither'][k], (k, ch['c'][k], h['u_cmd'][k])
        assert math.isfinite(h['u_cmd'][k + 1])
    assert c['core_bad_samples'] == len(FX_BAD)
    assert c['processed'] == FX_N and c['gaps'] == 0 and c['reference_missing'] == 0
    _, core = _fx_core()
    assert float(np.max(np.abs(h['y'] - core.y))) == 0.0          # lockstep: the core's run
    assert float(np.max(np.abs(h['u_cmd'] - core.u))) == 0.0
    assert np.isfinite(h['y']).all()
