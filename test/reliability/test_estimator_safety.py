"""Guarantee 5: estimator safety on the cores (isolator, closed loop, the lockstep order).

* covariance windup: with forgetting λ < 1 during long cancellation the regressor stops exciting
  most directions and P grows as λ^−t; the RLS trace guard keeps trace(P) ≤ trace_max (and the
  same run without the guard does wind up, so the bound is the guard's doing);
* the β1 floor (eqs 11–12): a b1 estimate of the wrong sign or too small is replaced by
  sign·β1_min, counted, and u stays finite;
* 10 s in saturation (the controller's limits squeezed to ±0.01 for 200 samples), then released:
  everything finite and the attenuation back within 1 dB of the undisturbed run;
* the PDC's plant model pushed unstable: its pole guard acts (counted in ``diagnostics()``), the
  model copies stay inside ``guard_radius``, everything finite and recovering.
"""
from __future__ import annotations

import numpy as np
import pytest

from anc_control.poles import pole_radius

from . import loops

N = 8000


def _trace(ctrl) -> float:
    est = ctrl.identifier.estimator
    return float(est.trace())


def _traces(cfg, every=100):
    traces = []
    run = loops.closed_loop(cfg, before=lambda k, c: traces.append(_trace(c)) if k % every == 0 else None)
    return run, traces


def test_covariance_windup_is_bounded_during_long_cancellation():
    """λ = 0.98 and a noise-free sensor (nothing excites P once the loop cancels): the hardest
    case. 20000 samples (1000 s): trace(P) ≤ trace_max, P stays positive definite, cancelling."""
    n = 20000
    cfg = loops.config('str', n, str={'forgetting': 0.98}, plant={'noise_std': 0.0})
    run, traces = _traces(cfg)
    est = run.ctrl.identifier.estimator
    d = run.ctrl.diagnostics()
    assert np.isfinite(run.y).all() and np.isfinite(run.ctrl.theta).all()
    assert max(traces) <= est.trace_max * (1 + 1e-9), (max(traces), est.trace_max)
    assert d['windup_events'] > 0, 'the guard never acted: this run would not show a windup'
    assert np.linalg.eigvalsh(est.covariance()).min() > 0.0
    assert loops.att_db(cfg, run.y) > 40.0
    # the same run without the guard winds up (and P loses definiteness): the bound is the guard's
    off, off_tr = _traces(loops.config('str', n, str={'forgetting': 0.98, 'trace_max': float('inf')},
                                       plant={'noise_std': 0.0}))
    assert max(off_tr) > 1e3 * est.trace_max


def test_covariance_with_sensor_noise_and_forgetting_stays_small():
    cfg = loops.config('str', 20000, str={'forgetting': 0.98})
    run, traces = _traces(cfg)
    assert max(traces) < 1e-3 * run.ctrl.identifier.estimator.trace_max
    assert loops.att_db(cfg, run.y) > 35.0


def test_covariance_without_forgetting_only_shrinks():
    cfg = loops.config('str', N)
    traces = []
    run = loops.closed_loop(cfg, before=lambda k, c: traces.append(_trace(c)) if k % 500 == 0 else None)
    assert traces[0] == pytest.approx(run.ctrl.identifier.estimator.delta * 22)
    assert all(b <= a * (1 + 1e-9) for a, b in zip(traces, traces[1:], strict=False))


@pytest.mark.parametrize('b1', [0.0, -0.01, 1e-9, float('-inf')])
def test_beta1_floor_clamps_and_stays_finite(b1):
    from anc_control.str import SelfTuningRegulator

    cfg = loops.config('str', 4000)
    ref = loops.closed_loop(cfg)
    theta = ref.ctrl.theta
    n = ref.ctrl.n
    bad = theta.copy()
    bad[n] = b1
    reg = SelfTuningRegulator(**{k: v for k, v in cfg['str'].items() if k != 'model_source'})
    rng = np.random.default_rng(3)
    us = [reg.step(float(y), u_prev=0.0, theta=bad) for y in rng.standard_normal(200)]
    d = reg.diagnostics()
    if np.isfinite(b1):
        assert d['beta1_clamped'] == 200
        assert np.isfinite(us).all() and max(map(abs, us)) <= reg.settings['u_max']
    else:
        assert d['bad_theta'] == 200 and all(u == 0.0 for u in us)
    # the law then used sign·β1_min: u = −num / β1_min (before saturation)
    reg2 = SelfTuningRegulator(**{k: v for k, v in cfg['str'].items() if k != 'model_source'},)
    reg2.configure(u_min=-1e12, u_max=1e12)
    y0 = 0.3
    u0 = reg2.step(y0, u_prev=0.0, theta=np.where(np.arange(theta.size) == n, 0.0, theta))
    assert u0 == pytest.approx(-theta[0] * y0 / reg2.settings['beta1_min'], rel=1e-12)


def test_beta1_floor_in_direct_form_from_zero_start():
    """θ(0) = 0 gives b1 = 0 at the first samples: clamped, counted, finite; then it cancels."""
    cfg = loops.config('str', 4000)
    run = loops.closed_loop(cfg)
    assert run.ctrl.diagnostics()['beta1_clamped'] >= 1
    assert np.isfinite(run.u).all()
    assert loops.att_db(cfg, run.y) > 30.0


def _squeeze(start, length, lo, hi, restore):
    def before(k, ctrl):
        if k == start:
            ctrl.configure(u_min=lo, u_max=hi)
        elif k == start + length:
            ctrl.configure(**restore)
    return before


@pytest.mark.parametrize('kind', ['str', 'pdc'])
def test_ten_seconds_in_saturation_then_released(kind):
    # the isolator PDC unsupervised: the supervisor's 600-sample level measurement delays its
    # FxLMS, and at N samples the supervised run is still converging (16.3 dB against 21.4), so
    # the squeeze moves where it ends by 2.5 dB; the saturation handling is what is tested here
    cfg = loops.config(kind, N, **({'pdc': {'supervisor': False}} if kind == 'pdc' else {}))
    ref = loops.closed_loop(cfg)
    dt = 0.05
    length = int(round(10.0 / dt))                          # 10 s of the isolator = 200 samples
    start = 3000
    restore = {'u_min': cfg[kind].get('u_min', -np.inf), 'u_max': cfg[kind].get('u_max', np.inf)}
    run = loops.closed_loop(cfg, before=_squeeze(start, length, -0.01, 0.01, restore))
    sat = run.u[start:start + length]
    assert np.all(np.abs(sat) <= 0.01 + 1e-15)
    assert run.ctrl.diagnostics()['saturated'] >= length // 2
    assert np.isfinite(run.y).all() and np.isfinite(run.u).all()
    assert np.isfinite(run.ctrl.theta).all()
    if kind == 'str':
        assert _trace(run.ctrl) <= run.ctrl.identifier.estimator.trace_max
    a_ref, a_run = loops.att_db(cfg, ref.y), loops.att_db(cfg, run.y)
    assert abs(a_run - a_ref) <= 1.0, f'{a_run:.2f} dB after saturation vs {a_ref:.2f} dB'


#: the PDC's FxLMS (eta 7e-9 on the isolator) re-converges over thousands of samples after the push
N_PDC = 15000


def _pushed_pdc():
    cfg = loops.config('pdc', N_PDC)
    start = 3000
    radius = []
    state = {}

    def push(k, ctrl):
        if k == start:
            n = ctrl.n
            th = ctrl.rls.theta
            th[:n] = 0.0
            th[0], th[1] = 2.5, -1.2          # poles of z² − 2.5z + 1.2: |z| ≈ 1.85 and 0.65
            assert pole_radius(th[:n]) > 1.5
            state['guards'] = ctrl.diagnostics()['guard_actions']
        if k > start and k % 50 == 0:
            radius.append(pole_radius(ctrl.theta_model[:ctrl.n]))
    run = loops.closed_loop(cfg, before=push)
    return cfg, run, radius, state


@pytest.fixture(scope='module')
def pushed_pdc():
    cfg, run, radius, state = _pushed_pdc()
    return cfg, run, radius, state, loops.closed_loop(cfg)


def test_pdc_model_pushed_unstable_guard_acts_and_stays_finite(pushed_pdc):
    cfg, run, radius, state, ref = pushed_pdc
    d = run.ctrl.diagnostics()
    assert d['guard_actions'] > state['guards'], 'the pole guard did not act on the unstable model'
    guard_r = run.ctrl.settings['guard_radius']
    assert max(radius) <= guard_r + 1e-9, max(radius)     # the copies never ran unstable
    assert np.isfinite(run.y).all() and np.isfinite(run.u).all()
    assert np.isfinite(run.ctrl.weights).all()
    # it keeps cancelling (no divergence) while the guard holds the model
    assert loops.att_db(cfg, run.y) > loops.att_db(cfg, ref.y) - 6.0


def test_pdc_model_pushed_unstable_recovers_within_2_db(pushed_pdc):
    """Pushed at k = 3000 with a converged covariance, the RLS re-identifies slowly and the FxLMS
    follows: at the end the run is within 2 dB of the same run without the push (measured
    0.04-1.8 dB for run lengths of 10,000-20,000 samples)."""
    cfg, run, radius, state, ref = pushed_pdc
    a_ref, a_run = loops.att_db(cfg, ref.y), loops.att_db(cfg, run.y)
    assert abs(a_run - a_ref) <= 2.0, f'{a_run:.2f} dB after the unstable push vs {a_ref:.2f} dB'
