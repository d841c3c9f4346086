"""Guarantee 1: bad samples (NaN, ±Inf, 1e300) on plant/y into a running STR and PDC.

For that sample the controller outputs its documented safe value (STR: u = 0; PDC: c = 0, u = δ(k)
— DESIGN.md and the PDC docstring), leaves θ, P and the filter weights untouched, counts it, and
recovers on the next good sample; the attenuation at the end of the run is within 1 dB of the
same run without bad samples. Tested on the cores directly and through the nodes on the topic.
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

HUGE_XFAIL = ('1e300 is finite, and the cores only treat non-finite y as bad: '
              'anc_control/str.py SelfTuningRegulator.step feeds it to the RLS (θ corrupted, then '
              'ArxIdentifier.update raises ValueError from RLS.update at the next sample) and '
              'anc_control/pdc.py PlantDisturbanceCanceler.step updates the RLS/FxLMS with it. Fix: '
              'treat |y| > a plausibility bound (e.g. a y_limit parameter, default 1e12 output units) '
              'exactly like a non-finite y in both step() methods (count in bad_samples, safe '
              'output, no update).')


def _params(kind):
    marks = []
    out = []
    for name, v in BAD.items():
        marks = [pytest.mark.xfail(strict=True, reason=HUGE_XFAIL)] if name == '1e300' else []
        out.append(pytest.param(kind, v, id=f'{kind}-{name}', marks=marks))
    return out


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
    """Fifty consecutive NaN samples (2.5 s of the isolator): still safe, counted, recovered."""
    n = 6000
    cfg = loops.config('str', n)
    ref = loops.closed_loop(cfg)
    burst = range(3000, 3050)
    run = loops.closed_loop(cfg, inject=lambda k, y: math.nan if k in burst else y)
    assert np.all(run.u[3000:3050] == 0.0)
    assert run.ctrl.diagnostics()['bad_samples'] == 50
    assert abs(loops.att_db(cfg, run.y) - loops.att_db(cfg, ref.y)) <= 1.0
