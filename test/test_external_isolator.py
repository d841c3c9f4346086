"""The shipped isolator PDC against an isolator written outside the suite
(:mod:`external_isolator`: its own physics, disturbance, noise, dither and seeds), from rest."""
from __future__ import annotations

import external_isolator as ext
import numpy as np
import pytest


def test_the_outside_isolator_has_the_suites_physics_and_level():
    """Uncontrolled, the outside loop and the suite's isolator agree (same physics, different
    integrators: Runge-Kutta against the matrix exponential), so the comparison below is a
    comparison of controllers."""
    from anc_compose.simulate import _open_loop, resolve_config

    n = 4000
    y = ext.run([None], n, [5])[0]
    cfg = resolve_config({'experiment': 'isolator', 'controller': 'pdc', 'samples': n,
                          'plant': {'noise_std': 0.0}})
    y_suite = _open_loop(cfg, None)
    tail = slice(-n // 10, None)
    assert np.std(y[tail]) == pytest.approx(np.std(y_suite[tail]), rel=2e-3)
    assert 8.5 < np.std(y[tail]) < 9.8


def test_scheme_b_attenuates_and_beats_scheme_a_on_three_seeds():
    res = ext.study(3, 20000)
    assert all(db >= 15.0 for db in res['B']), res
    assert all(b > a for a, b in zip(res['A'], res['B'], strict=True)), res


@pytest.mark.slow
def test_scheme_b_attenuates_15_db_and_beats_scheme_a_over_ten_seeds():
    """The issue's figure: B ≥ 15 dB mean and B − A > 0 with its 95 % interval, 10 seeds."""
    res = ext.study(10, 20000)
    a, b = np.array(res['A']), np.array(res['B'])
    assert np.isfinite(a).all() and np.isfinite(b).all()
    mean, lo, hi = ext.paired_difference(a, b)
    print(f'A {a.mean():.2f} dB, B {b.mean():.2f} dB, B - A {mean:+.2f} [{lo:+.2f}, {hi:+.2f}]')
    assert b.mean() >= 15.0
    assert lo > 0.0
