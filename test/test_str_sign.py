"""The STR's sign of b1: the Python API takes the known sign as any number equal to ±1, and
``beta1_sign_tracking`` turns the law's sign after a reversed actuator."""
from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_control.str import SelfTuningRegulator


@pytest.mark.parametrize('sign, expected', [(1.0, 1), (-1.0, -1), (np.int64(-1), -1),
                                            (np.float64(1.0), 1), (1, 1)])
def test_a_number_equal_to_plus_or_minus_one_is_accepted_as_the_int(sign, expected):
    s = SelfTuningRegulator(n=4, m=4, beta1_sign=sign)
    assert s.settings['beta1_sign'] == expected and type(s.settings['beta1_sign']) is int
    s.configure(beta1_sign=-expected * 1.0)
    assert s.settings['beta1_sign'] == -expected


@pytest.mark.parametrize('sign', [0.5, 2, True, float('nan'), '1'])
def test_anything_else_is_refused_naming_the_parameter(sign):
    with pytest.raises(ValueError, match='beta1_sign'):
        SelfTuningRegulator(n=4, m=4, beta1_sign=sign)


def _flipping_loop(strc, gains, seed=0, noise=0.01):
    """y(k) = g(k)·u(k−1) + 0.8·sin(0.3 k) + noise: a one-step plant whose gain ``gains[k]``
    may change sign; returns y, u and the law's sign at every sample."""
    rng = np.random.default_rng(seed)
    n = len(gains)
    y, u, sign = np.zeros(n), np.zeros(n), np.zeros(n)
    u_prev = 0.0
    for k in range(n):
        y[k] = gains[k] * u_prev + 0.8 * math.sin(0.3 * k) + noise * rng.standard_normal()
        u[k] = u_prev = strc.step(y[k], u_prev=u_prev)
        sign[k] = strc.diagnostics()['beta1_sign_now']
    return y, u, sign


def _str(**kw):
    return SelfTuningRegulator(n=3, m=2, beta1_min=0.05, u_min=-20.0, u_max=20.0,
                               forgetting=0.98, **kw)


def test_a_reversed_actuator_turns_the_law_after_the_hold_and_back_again():
    gains = np.r_[np.full(1500, 1.0), np.full(1500, -1.0), np.full(1500, 1.0)]
    strc = _str(beta1_sign_tracking=True, beta1_sign_hold=20)
    y, u, sign = _flipping_loop(strc, gains)
    assert (sign[:1500] == 1).all()
    assert (sign[1600:3000] == -1).all() and (sign[3100:] == 1).all()
    turn = int(np.argmax(sign[1500:] == -1))
    assert 20 <= turn <= 60                 # the hold, plus the estimate's own few samples
    assert strc.diagnostics()['sign_flips'] == 2
    for a, b in ((1000, 1500), (2500, 3000), (4000, 4500)):   # each span: ≥ 10 dB below the tone
        assert np.std(y[a:b]) < 0.3 * 0.8 / math.sqrt(2)
    assert np.isfinite(u).all() and np.abs(u).max() <= 20.0


def test_without_tracking_the_law_keeps_its_known_sign_and_loses_the_loop():
    gains = np.r_[np.full(1500, 1.0), np.full(1500, -1.0)]
    strc = _str()
    y, _, sign = _flipping_loop(strc, gains)
    assert (sign == 1).all() and strc.diagnostics()['sign_flips'] == 0
    assert np.std(y[2500:]) > 0.5 * 0.8 / math.sqrt(2)


def test_no_evidence_is_taken_before_n_plus_m_samples_nor_while_frozen():
    # the plant reversed from the first sample: the turn comes hold samples after sample n + m
    strc = _str(beta1_sign_tracking=True, beta1_sign_hold=5)
    _, _, sign = _flipping_loop(strc, np.full(200, -1.0))
    first = int(np.argmax(sign == -1))
    assert first >= 3 + 2 + 5 - 1 and strc.diagnostics()['sign_flips'] == 1
    frozen = _str(beta1_sign_tracking=True, beta1_sign_hold=5)
    _flipping_loop(frozen, np.full(1000, 1.0))
    frozen.configure(freeze=True)
    _, _, sign = _flipping_loop(frozen, np.full(1000, -1.0))
    assert (sign == 1).all() and frozen.diagnostics()['sign_flips'] == 0


def test_a_reset_or_a_set_of_the_sign_gives_the_law_the_parameters_sign(caplog):
    strc = _str(beta1_sign_tracking=True, beta1_sign_hold=10)
    with caplog.at_level(logging.WARNING, logger='anc_control.str'):
        _flipping_loop(strc, np.r_[np.full(500, 1.0), np.full(500, -1.0), np.full(500, 1.0),
                                   np.full(500, -1.0)])
    assert strc.diagnostics()['sign_flips'] == 3
    assert len([r for r in caplog.records if 'other sign' in r.getMessage()]) == 1
    assert strc.diagnostics()['beta1_sign_now'] == -1
    strc.configure(beta1_sign=-1)           # a set: the law takes it (here the same sign)
    assert strc.diagnostics()['beta1_sign_now'] == -1
    strc.configure(beta1_sign=1)
    assert strc.diagnostics()['beta1_sign_now'] == 1
    strc.configure(beta1_sign=-1)
    strc.reset()
    assert strc.diagnostics()['beta1_sign_now'] == -1 and strc.diagnostics()['sign_flips'] == 0
    strc.configure(beta1_sign_tracking=False, beta1_sign=1)
    assert strc.diagnostics()['beta1_sign_now'] == 1


@pytest.mark.parametrize('bad', [0, -3, 1.5, 'x'])
def test_the_hold_is_refused_outside_its_domain(bad):
    with pytest.raises(ValueError, match='beta1_sign_hold'):
        _str(beta1_sign_hold=bad)


def _db(r, a, b):
    return 20 * math.log10(np.std(r.y_uncontrolled[a:b]) / np.std(r.y[a:b]))


def test_the_isolators_str_follows_its_reversed_actuator_and_is_unchanged_before():
    """The isolator's actuator reversed at sample 6000: with the known sign the STR amplifies;
    tracking, the law turns once and the STR is back within 3 dB of its level before the
    change over the last 2,000 samples; before the change its samples are those without."""
    from anc_plants import plant_class

    k0, n = 6000, 10000
    onset = {'scenario': 'secondary-change', 'scenario_onset_s': k0 * plant_class('isolator').dt}

    def run(section):
        return simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n,
                         'str': {'reset_threshold': 25.0, **section}, 'plant': onset})

    known, tracking = run({}), run({'beta1_sign_tracking': True})
    assert np.array_equal(known.u[:k0], tracking.u[:k0])
    before = _db(tracking, k0 - 2000, k0)
    assert before > 30.0
    assert _db(known, n - 2000, n) < 3.0     # the law clamped at the wrong sign: no attenuation
    assert _db(tracking, n - 2000, n) > before - 3.0
    d = tracking.diagnostics
    assert d['sign_flips'] == 1 and d['beta1_sign_now'] == -1
