"""Plant simulators against physics computed independently of the simulator (issue 2)."""
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

import anc_plants
from anc_compose.experiment import EXPERIMENTS
from anc_plants import make_plant

# ------------------------------------------------------------------------------------------
# isolator


def _iso_continuous(m1=1.0, m2=0.2, k1=1.0, k2=1.0, b1=0.1, b2=0.1):
    """The 2-DOF equations of motion written out here, independently of the simulator."""
    A = np.array([[0, 1, 0, 0],
                  [-(k1 + k2) / m1, -(b1 + b2) / m1, k2 / m1, b2 / m1],
                  [0, 0, 0, 1],
                  [k2 / m2, b2 / m2, -k2 / m2, -b2 / m2]], dtype=float)
    Bu = np.array([[0.0], [-1 / m1], [0.0], [1 / m2]])
    Bd = np.array([[0.0], [1 / m1], [0.0], [0.0]])
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    return A, Bu, Bd, C


def test_isolator_natural_frequencies_and_default_frequency():
    M = np.diag([1.0, 0.2])
    K = np.array([[2.0, -1.0], [-1.0, 1.0]])
    w = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real))
    np.testing.assert_allclose(w, [0.8986, 2.4885], atol=1e-4)
    q = make_plant('isolator')
    np.testing.assert_allclose(q.natural_frequencies(), w, rtol=1e-12)
    assert q.params['disturbance_frequency_hz'] * 2 * math.pi == pytest.approx(w[0], rel=1e-12)
    assert q.dt == 0.05
    assert q.period_samples == round(2 * math.pi / w[0] / 0.05) == 140


def _sim_u(plant, u):
    plant.reset(0)
    return np.array([0.0] + [plant.step(v) for v in u[:-1]])


@pytest.mark.filterwarnings('ignore::scipy.signal.BadCoefficients')  # num[0] = 0 (strictly proper)
@pytest.mark.parametrize('params', [{}, {'k2': 1.7, 'b1': 0.3, 'm2': 0.5}])
def test_isolator_discrete_model_matches_cont2discrete(params):
    A, Bu, _, C = _iso_continuous(**params)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, Bu, C, np.zeros((1, 1))), 0.05, method='zoh')
    n = 400
    _, h_ref = signal.dimpulse((Ad, Bd, Cd, Dd, 0.05), n=n)
    _, s_ref = signal.dstep((Ad, Bd, Cd, Dd, 0.05), n=n)
    q = make_plant('isolator', disturbance_amplitude=0.0, noise_std=0.0, **params)
    imp = np.zeros(n)
    imp[0] = 1.0
    np.testing.assert_allclose(_sim_u(q, imp), h_ref[0][:, 0], atol=1e-9)
    np.testing.assert_allclose(_sim_u(q, np.ones(n)), s_ref[0][:, 0], atol=1e-9)
    np.testing.assert_allclose(q.impulse_response(n), h_ref[0][:, 0], atol=1e-12)
    num, den = q.transfer_function()
    _, h_tf = signal.dimpulse((num, den, 0.05), n=n)
    np.testing.assert_allclose(h_tf[0][:, 0], h_ref[0][:, 0], atol=1e-9)


def test_isolator_spec_orders_of_magnitude():
    """SPEC §6: H2 norm of the u→y impulse response ≈ 0.41; unit first-mode force ≈ 9 rms."""
    q = make_plant('isolator', noise_std=0.0, steady_start=True)
    h = q.impulse_response(20000)
    assert np.sqrt(np.sum(h ** 2)) == pytest.approx(0.41, abs=0.01)
    q.reset(0)
    d = np.array([q.step(0.0) for _ in range(1400)])   # 10 periods, steady state from k = 0
    assert np.sqrt(np.mean(d ** 2)) == pytest.approx(9.04, abs=0.05)
    # the steady-state amplitude equals |G_d(jω1)| of the continuous model
    A, _, Bd, C = _iso_continuous()
    w = q.params['disturbance_frequency_hz'] * 2 * math.pi
    G = (C @ np.linalg.solve(1j * w * np.eye(4) - A, Bd))[0, 0]
    assert 0.5 * (d.max() - d.min()) == pytest.approx(abs(G), rel=1e-3)
    # noise floor of the defaults: 20 log10(rms d / noise_std)
    assert 20 * math.log10(np.sqrt(np.mean(d ** 2)) / 0.05) == pytest.approx(45.1, abs=0.1)


def _iso_reference(t_end, amp, w, phi, x0, u_of_t=None):
    A, Bu, Bd, C = _iso_continuous()

    def f(t, x):
        u = 0.0 if u_of_t is None else u_of_t(t)
        return A @ x + Bd[:, 0] * amp * math.sin(w * t + phi) + Bu[:, 0] * u

    t_eval = np.arange(0, t_end + 1e-12, 0.05)
    sol = solve_ivp(f, (0, t_eval[-1]), x0, t_eval=t_eval, method='DOP853', rtol=1e-12, atol=1e-13,
                    max_step=0.01)
    return (C @ sol.y)[0]


def test_isolator_exact_disturbance_vs_fine_reference_integration():
    amp, phi = 2.5, 0.7
    q = make_plant('isolator', disturbance_amplitude=amp, disturbance_phase=phi, noise_std=0.0,
                   steady_start=False)
    w = q.params['disturbance_frequency_hz'] * 2 * math.pi
    n = 300
    y = np.array([q.reset(0)] + [q.step(0.0) for _ in range(n - 1)])
    ref = _iso_reference((n - 1) * 0.05, amp, w, phi, np.zeros(4))
    np.testing.assert_allclose(y, ref, atol=1e-8)
    # with u: ZOH input is integrated exactly as well (u changes at sample instants)
    u = np.sin(0.3 * np.arange(n))
    q.reset(0)
    y = np.array([0.0] + [q.step(v) for v in u[:-1]])
    ref = _iso_reference((n - 1) * 0.05, amp, w, phi, np.zeros(4),
                         u_of_t=lambda t: u[min(int(t / 0.05 + 1e-9), n - 1)])
    np.testing.assert_allclose(y, ref, atol=2e-6)


def test_isolator_steady_start_is_the_periodic_solution():
    amp, phi = 1.0, 0.3
    q = make_plant('isolator', disturbance_amplitude=amp, disturbance_phase=phi, noise_std=0.0,
                   steady_start=True)
    A, _, Bd, C = _iso_continuous()
    w = q.params['disturbance_frequency_hz'] * 2 * math.pi
    G = (C @ np.linalg.solve(1j * w * np.eye(4) - A, Bd))[0, 0]
    t = np.arange(500) * 0.05
    expected = amp * np.imag(G * np.exp(1j * (w * t + phi)))
    d = [q.reset(0)] + [q.step(0.0) for _ in range(499)]
    np.testing.assert_allclose(d, expected, atol=1e-9)


# ------------------------------------------------------------------------------------------
# all plants: common behaviour

PLANT_NAMES = list(EXPERIMENTS)      # the paper's plants


def _available(name):
    try:
        anc_plants.plant_class(name)
    except ImportError:
        return False
    return True


plants_param = pytest.mark.parametrize(
    'name', [pytest.param(n, marks=pytest.mark.skipif(not _available(n), reason='not yet landed'))
             for n in PLANT_NAMES])


@plants_param
def test_superposition_and_d_is_the_disturbance_only_response(name):
    q = make_plant(name, noise_std=0.0, hysteresis=False) if name == 'magnetostrictive' else \
        make_plant(name, noise_std=0.0)
    rng = np.random.default_rng(3)
    u = rng.uniform(-1, 1, 300)
    q.reset(0)
    y_both, d = [], []
    for v in u:
        y_both.append(q.step(v))
        d.append(q.d)
    q.reset(0)
    y_d = np.array([q.step(0.0) for _ in u])
    np.testing.assert_allclose(d, y_d, atol=1e-12)
    q0 = make_plant(name, noise_std=0.0, disturbance_amplitude=0.0,
                    **({'hysteresis': False} if name == 'magnetostrictive' else {}))
    q0.reset(0)
    y_u = np.array([q0.step(v) for v in u])
    scale = np.max(np.abs(y_both))
    np.testing.assert_allclose(np.array(y_both), y_u + y_d, atol=1e-10 * scale)
    q0.reset(0)
    y_2u = np.array([q0.step(2 * v) for v in u])
    np.testing.assert_allclose(y_2u, 2 * y_u, atol=1e-10 * scale)


@plants_param
def test_determinism_by_seed(name):
    q = make_plant(name, noise_std=0.1, seed=5)
    u = np.linspace(-0.5, 0.5, 200)
    a = [q.reset()] + [q.step(v) for v in u]
    b = [q.reset()] + [q.step(v) for v in u]
    assert a == b
    n5 = [q.noise for _ in [q.reset(5)]] + [q.step(v) * 0 + q.noise for v in u]
    n6 = [q.noise for _ in [q.reset(6)]] + [q.step(v) * 0 + q.noise for v in u]
    assert not np.allclose(n5, n6)
    assert np.std(n5) == pytest.approx(0.1, rel=0.25)
    q2 = make_plant(name, noise_std=0.1, seed=6)
    c = [q2.reset()] + [q2.step(v) for v in u]
    q.reset(6)
    assert c == [q.reset(6)] + [q.step(v) for v in u]
    # the noise-free disturbance response does not depend on the seed
    q.reset(5)
    d5 = [q.step(0.0) - q.noise for _ in range(50)]
    q.reset(6)
    d6 = [q.step(0.0) - q.noise for _ in range(50)]
    np.testing.assert_allclose(d5, d6, atol=1e-12)


@plants_param
def test_amplifier_limits_and_bad_input(name):
    q = make_plant(name, u_min=-0.5, u_max=0.25, noise_std=0.0)
    q.reset(0)
    q.step(3.0)
    assert q.u_applied == 0.25
    q.step(-3.0)
    assert q.u_applied == -0.5
    q.step(0.1)
    assert q.u_applied == 0.1
    y = q.step(float('nan'))
    assert q.u_applied == 0.0 and math.isfinite(y) and q.bad_inputs == 1
    assert q.k == 4
    q.reset()
    assert q.k == 0 and q.u_applied == 0.0


SCHEDULE_PARAM = {'isolator': ('k2', 2.0), 'magnetostrictive': ('disturbance_amplitude', 0.0),
                  'duct': ('mic_sensitivity_v_per_pa', 0.2)}


@plants_param
@pytest.mark.parametrize('form', ['dicts', 'flat'])
def test_schedule_jump_takes_effect_at_the_right_sample(name, form):
    param, value = SCHEDULE_PARAM[name]
    base = make_plant(name, noise_std=0.0)
    k_jump = 37
    t = k_jump * base.dt
    if form == 'dicts':
        q = make_plant(name, noise_std=0.0, schedule=[{'t': t, 'param': param, 'value': value}])
    else:
        q = make_plant(name, noise_std=0.0, schedule_param=[param], schedule_time_s=[t],
                       schedule_value=[value], schedule_ramp_s=[0.0])
    u = np.sin(0.2 * np.arange(120))
    ref = [base.reset(0)] + [base.step(v) for v in u]
    y = [q.reset(0)] + [q.step(v) for v in u]
    # y(0..k_jump) unchanged; y(k_jump+1) (the first output of the new interval) differs
    np.testing.assert_array_equal(y[:k_jump + 1], ref[:k_jump + 1])
    assert abs(y[k_jump + 1] - ref[k_jump + 1]) > 1e-9
    assert q.params[param] == value
    # reset restores the initial parameters and replays the schedule
    y2 = [q.reset(0)] + [q.step(v) for v in u]
    assert y2 == y


@plants_param
def test_schedule_ramp_is_linear(name):
    param, value = SCHEDULE_PARAM[name]
    q = make_plant(name, noise_std=0.0,
                   schedule=[{'t': 10 * make_plant(name).dt, 'param': param, 'value': value,
                              'ramp_s': 20 * make_plant(name).dt}])
    v0 = q.params[param]
    q.reset(0)
    seen = []
    for _ in range(40):
        q.step(0.0)
        seen.append(q.params[param])
    assert seen[9] == v0
    assert seen[20] == pytest.approx(v0 + (value - v0) * 0.5)
    assert seen[35] == value


@plants_param
def test_cli_smoke(name):
    code = (f"import anc_plants as p; q = p.make_plant('{name}', disturbance_amplitude=0.0, "
            "noise_std=0.0); q.reset(0); print(q.step(1.0))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert math.isfinite(float(out.stdout.strip()))
    assert float(out.stdout.strip()) != 0.0


BAD = [
    ('isolator', {'m1': 0.0}, 'm1'),
    ('isolator', {'k2': -1.0}, 'k2'),
    ('isolator', {'b1': -0.1}, 'b1'),
    ('isolator', {'noise_std': -1.0}, 'noise_std'),
    ('isolator', {'disturbance_amplitude': float('nan')}, 'disturbance_amplitude'),
    ('isolator', {'disturbance_frequency_hz': 11.0}, 'disturbance_frequency_hz'),
    ('isolator', {'u_min': 1.0, 'u_max': -1.0}, 'u_min'),
    ('isolator', {'seed': -1}, 'seed'),
    ('isolator', {'seed': 1.5}, 'seed'),
    ('isolator', {'steady_start': 'yes'}, 'steady_start'),
    ('isolator', {'bogus': 1.0}, 'bogus'),
    ('isolator', {'schedule': [{'t': 1.0, 'param': 'bogus', 'value': 1.0}]}, 'param'),
    ('isolator', {'schedule': [{'t': -1.0, 'param': 'k2', 'value': 1.0}]}, 't'),
    ('isolator', {'schedule': [{'t': 1.0, 'param': 'k2', 'value': -1.0}]}, 'k2'),
    ('isolator', {'schedule_param': ['k2'], 'schedule_time_s': [1.0], 'schedule_value': []},
     'schedule_value'),
    ('magnetostrictive', {'hysteresis': 2}, 'hysteresis'),
    ('magnetostrictive', {'m_top_kg': 0.0}, 'm_top_kg'),
    ('magnetostrictive', {'disturbance_frequency_hz': 1500.0}, 'disturbance_frequency_hz'),
    ('duct', {'reflection_end': 1.5}, 'reflection_end'),
    ('duct', {'reflection_start': -1.01}, 'reflection_start'),
    ('duct', {'mic_node': 1000}, 'mic_node'),
    ('duct', {'lowpass_cutoff_hz': 2000.0}, 'lowpass_cutoff_hz'),
    ('nosuchplant', {}, 'plant'),
]


@pytest.mark.parametrize('name,params,word', BAD)
def test_bad_parameters_rejected(name, params, word):
    if name in PLANT_NAMES and not _available(name):
        pytest.skip('not yet landed')
    with pytest.raises(ValueError, match=word):
        make_plant(name, **params)


@plants_param
def test_step_is_cheap(name):
    import time
    q = make_plant(name)
    q.reset(0)
    for _ in range(200):
        q.step(0.1)
    t0 = time.perf_counter()
    for _ in range(2000):
        q.step(0.1)
    us = (time.perf_counter() - t0) / 2000 * 1e6
    assert us < 100, f'{name}: {us:.1f} µs per step'


# ------------------------------------------------------------------------------------------
# magnetostrictive


def _pi_reference(v, radii, weights, w0):
    """Prandtl–Ishlinskii written out independently: plays out = max(v−r, min(v+r, out))."""
    st = np.zeros(len(radii))
    out = np.empty(len(v))
    for k, x in enumerate(v):
        st = np.maximum(x - np.asarray(radii), np.minimum(x + np.asarray(radii), st))
        out[k] = w0 * x + np.dot(weights, st)
    return out


def test_magnetostrictive_calibration_pp():
    q = make_plant('magnetostrictive', steady_start=True)
    assert q.dt == 1 / 2000 and q.period_samples == 33
    y = np.array([q.reset(1)] + [q.step(0.0) for _ in range(2000)])
    assert np.ptp(y) == pytest.approx(34.56, rel=0.02)
    assert np.ptp(y[:34]) == pytest.approx(34.56, rel=0.02)   # steady from the first period


def test_magnetostrictive_static_gain():
    g = 4.762
    q = make_plant('magnetostrictive', disturbance_amplitude=0.0, noise_std=0.0, hysteresis=False)
    q.reset(0)
    y = [q.step(1.0) for _ in range(200)]
    assert y[-1] == pytest.approx(g, rel=1e-9)
    # with hysteresis, from the virgin state: H[1 V] = w0 + Σ w_i max(0, 1 − r_i)
    q = make_plant('magnetostrictive', disturbance_amplitude=0.0, noise_std=0.0)
    q.reset(0)
    y = [q.step(1.0) for _ in range(200)]
    radii = np.array([0.5, 1.0, 1.5, 2.0])
    h1 = 0.6 + 0.1 * np.sum(np.maximum(0.0, 1.0 - radii))
    assert y[-1] == pytest.approx(g * h1, rel=1e-9)


def test_magnetostrictive_resonance_and_short_response():
    m_mid, m_top, k, c = 0.5, 1.0, 1e7, 2200.0
    M = np.diag([m_mid, m_top])
    K = np.array([[2 * k, -k], [-k, k]])
    Cm = np.array([[2 * c, -c], [-c, c]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, Cm)]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 0]
    fn = np.sort(np.abs(lam)) / (2 * np.pi)
    q = make_plant('magnetostrictive', hysteresis=False, noise_std=0.0, disturbance_amplitude=0.0)
    f_model, zeta = q.modes()
    np.testing.assert_allclose(f_model, fn, rtol=1e-9)
    assert f_model[0] == pytest.approx(333.3, abs=0.5) and zeta[0] == pytest.approx(0.23, abs=0.01)
    # simulated u→y impulse response: resonant peak near the first mode, gone within 31 samples
    imp = np.zeros(4096)
    imp[0] = 1.0
    q.reset(0)
    h = np.array([0.0] + [q.step(v) for v in imp[:-1]])
    H = np.abs(np.fft.rfft(h))
    f = np.fft.rfftfreq(h.size, q.dt)
    f_peak = f[np.argmax(H)]
    assert 0.85 * fn[0] < f_peak < 1.05 * fn[0]
    assert H.max() > 1.1 * H[0]
    assert H[0] == pytest.approx(4.762, rel=1e-6)
    assert np.max(np.abs(h[32:])) < 0.005 * np.max(np.abs(h))
    np.testing.assert_allclose(q.impulse_response(200), h[:200], atol=1e-12)


@pytest.mark.parametrize('hyst', [True, False])
def test_magnetostrictive_hysteresis_loop_area(hyst):
    a, f = 4.0, 1.0   # quasi-static: 1 Hz, far below the 333 Hz resonance
    q = make_plant('magnetostrictive', hysteresis=hyst, disturbance_amplitude=0.0, noise_std=0.0)
    n = int(round(1 / (f * q.dt)))
    u = a * np.sin(2 * np.pi * f * q.dt * np.arange(2 * n))
    q.reset(0)
    y = np.array([q.step(v) for v in u])          # y(k+1) vs u(k)
    uu, yy = u[n:], y[n:]                          # second (steady) period
    area = 0.5 * abs(np.dot(uu, np.roll(yy, -1)) - np.dot(yy, np.roll(uu, -1)))
    radii = np.array([0.5, 1.0, 1.5, 2.0])
    expected = 4.762 * np.sum(0.1 * 4 * radii * (a - radii))   # Σ w_i 4 r_i (a − r_i) × gain
    assert q.hysteresis_operator().loop_area(a) * 4.762 == pytest.approx(expected if hyst else 0.0)
    if hyst:
        assert area == pytest.approx(expected, rel=0.05)
        # and the static curve is the PI operator applied to the input
        ref = 4.762 * _pi_reference(u, radii, np.full(4, 0.1), 0.6)
        np.testing.assert_allclose(y, ref, atol=0.01 * a * 4.762)
    else:
        assert area < 0.03 * expected
        np.testing.assert_allclose(y, 4.762 * u, atol=0.01 * a * 4.762)


def test_magnetostrictive_upper_actuator_can_cancel_within_limits():
    """Least-squares sinusoidal u cancelling the 60 Hz response needs 3–6 V, inside ±10 V."""
    kw = dict(noise_std=0.0, hysteresis=False)
    q = make_plant('magnetostrictive', **kw)
    n = 1000
    k = np.arange(n)
    w = 2 * np.pi * 60 * q.dt
    d = np.array([q.reset(0)] + [q.step(0.0) for _ in range(n - 1)])
    q0 = make_plant('magnetostrictive', disturbance_amplitude=0.0, **kw)
    cols = []
    for base in (np.sin(w * k), np.cos(w * k)):
        q0.reset(0)
        cols.append(np.array([0.0] + [q0.step(v) for v in base[:-1]]))
    X = np.column_stack(cols)[200:]
    c, *_ = np.linalg.lstsq(X, -d[200:], rcond=None)
    amp = math.hypot(*c)
    assert 3.0 <= amp <= 6.0
    resid = d[200:] + X @ c
    assert np.std(resid) < 0.01 * np.std(d)
    # the same drive on the hysteretic plant cancels most of it too (identical actuators)
    qh = make_plant('magnetostrictive', noise_std=0.0)
    u = c[0] * np.sin(w * k) + c[1] * np.cos(w * k)
    yh = np.array([qh.reset(0)] + [qh.step(v) for v in u[:-1]])
    assert np.ptp(yh[200:]) < 0.3 * np.ptp(d)


# ------------------------------------------------------------------------------------------
# duct

C_AIR, FS_DUCT = 343.0, 3000.0


def test_duct_calibration_amplitude_and_authority():
    q = make_plant('duct', steady_start=True)
    assert q.dt == 1 / 3000 and q.period_samples == 25
    y = np.array([q.reset(1)] + [q.step(0.0) for _ in range(3000)])
    assert 0.5 * np.ptp(y) == pytest.approx(1.125, rel=0.02)
    qn = make_plant('duct', noise_std=0.0, steady_start=True)
    d = np.array([qn.reset(0)] + [qn.step(0.0) for _ in range(3000)])
    assert 0.5 * np.ptp(d) == pytest.approx(1.125, rel=0.002)
    assert 0.5 * np.ptp(d[:26]) == pytest.approx(1.125, rel=0.002)   # steady from the start
    # least-squares 120 Hz drive that cancels it: |u| of order 1 V, residual tiny (linear plant)
    q0 = make_plant('duct', noise_std=0.0, disturbance_amplitude=0.0)
    k = np.arange(d.size)
    w = 2 * np.pi * 120 / FS_DUCT
    cols = []
    for base in (np.sin(w * k), np.cos(w * k)):
        q0.reset(0)
        cols.append(np.array([0.0] + [q0.step(v) for v in base[:-1]]))
    X = np.column_stack(cols)[600:]
    c, *_ = np.linalg.lstsq(X, -d[600:], rcond=None)
    assert 0.3 < math.hypot(*c) < 3.0
    assert np.std(d[600:] + X @ c) < 0.01 * np.std(d)


def test_duct_mode_frequencies_match_analytic():
    n_sec = 22
    L = n_sec * C_AIR / FS_DUCT
    for r_end, expected in [(-0.5, (2 * np.arange(1, 6) - 1) * C_AIR / (4 * L)),   # closed–open
                            (0.7, np.arange(1, 6) * C_AIR / (2 * L))]:           # closed–closed
        q = make_plant('duct', reflection_end=r_end)
        assert q.length_m == pytest.approx(L)
        ev = q.waveguide_eigenvalues()
        f = np.sort(np.angle(ev[np.abs(ev) > 1e-6])) * FS_DUCT / (2 * np.pi)
        f = f[f > 1.0]
        np.testing.assert_allclose(f[:5], expected, atol=1e-6)
        np.testing.assert_allclose(q.mode_frequencies(5), expected, rtol=1e-12)


def test_duct_resonances_from_impulse_response_spectrum():
    q = make_plant('duct', reflection_start=0.99, reflection_end=-0.99, loss_db_per_m=0.0,
                   primary_node=3, mic_node=20)
    h = q.acoustic_impulse_response(2 ** 15, source='primary')
    H = np.abs(np.fft.rfft(h, 2 ** 18))
    f = np.fft.rfftfreq(2 ** 18, 1 / FS_DUCT)
    band = f < 400
    Hb, fb = H[band], f[band]
    peaks = fb[1:-1][(Hb[1:-1] > Hb[:-2]) & (Hb[1:-1] > Hb[2:]) & (Hb[1:-1] > 5 * np.median(Hb))]
    L = 22 * C_AIR / FS_DUCT
    expected = (2 * np.arange(1, 7) - 1) * C_AIR / (4 * L)
    expected = expected[expected < 400]
    assert len(peaks) == len(expected)
    np.testing.assert_allclose(peaks, expected, atol=0.1)


def test_duct_propagation_delay_first_arrival():
    q = make_plant('duct', primary_node=1, secondary_node=10, mic_node=16)
    dx = C_AIR / FS_DUCT
    for src, node in (('primary', 1), ('secondary', 10)):
        delay = int(round(abs(16 - node) * dx / C_AIR * FS_DUCT))
        h = q.acoustic_impulse_response(200, source=src)
        first = int(np.flatnonzero(np.abs(h) > 0)[0])
        assert first == 1 + delay
        assert h[first] == pytest.approx(0.5 * 10 ** (-0.05 * delay * dx / 20))
    # the full u→y path (DAC, low-pass, speaker, duct, microphone) by simulation
    q0 = make_plant('duct', primary_node=1, secondary_node=10, mic_node=16, noise_std=0.0,
                    disturbance_amplitude=0.0)
    q0.reset(0)
    h = np.array([0.0, q0.step(1.0)] + [q0.step(0.0) for _ in range(100)])
    assert np.all(h[:7] == 0.0) and abs(h[7]) > 1e-4
    # colocated default: the response starts at the first sample (β1 ≠ 0)
    hd = make_plant('duct').impulse_response(200)
    assert abs(hd[1]) > 0.05 * np.max(np.abs(hd))


@pytest.mark.filterwarnings('ignore::scipy.signal.BadCoefficients')
@pytest.mark.parametrize('order', [1, 2])
def test_duct_electroacoustic_chain_vs_cont2discrete(order):
    """Anechoic, lossless duct, mic at the secondary: u→y = S·ZOH(low-pass·speaker)."""
    q = make_plant('duct', reflection_start=0.0, reflection_end=0.0, loss_db_per_m=0.0,
                   noise_std=0.0, disturbance_amplitude=0.0, lowpass_order=order)
    wc, ws, Q, K, S = 2 * np.pi * 300, 2 * np.pi * 80, 0.7, 10.0, 0.10711
    bl, al = signal.butter(order, wc, analog=True)
    num = np.polymul(bl, [K * ws / Q, 0.0])
    den = np.polymul(al, [1.0, ws / Q, ws ** 2])
    dsys = signal.cont2discrete((num, den), 1 / FS_DUCT, method='zoh')
    n = 300
    _, h_ref = signal.dimpulse((np.squeeze(dsys[0]), dsys[1], 1 / FS_DUCT), n=n)
    # a point source injects e/2 each way; the microphone at the source sees r + l = e
    np.testing.assert_allclose(q.impulse_response(n), S * h_ref[0][:, 0], atol=1e-12)


@pytest.mark.filterwarnings('ignore::scipy.signal.BadCoefficients')
def test_duct_default_is_minimum_phase_and_second_order_filter_is_not():
    """Why lowpass_order defaults to 1: ZOH of relative degree 3 puts a zero outside |z| = 1."""
    zmax = {}
    for order in (1, 2):
        A, B, C = make_plant('duct', lowpass_order=order).state_space()
        z, _, _ = signal.ss2zpk(A, B[:, None], C[None, :], np.zeros((1, 1)))
        zmax[order] = np.max(np.abs(z))
    assert zmax[1] < 1.0 + 1e-6
    assert zmax[2] == pytest.approx(2.79, abs=0.05)


def test_duct_exact_tone_integration():
    """Anechoic duct: steady mic signal = S·A·½·|G_spk(jω)| delayed by the travel time."""
    A, phi = 0.8, 0.4
    q = make_plant('duct', reflection_start=0.0, reflection_end=0.0, loss_db_per_m=0.0,
                   noise_std=0.0, disturbance_amplitude=A, disturbance_phase=phi, steady_start=True)
    ws, Q, K, S, w = 2 * np.pi * 80, 0.7, 10.0, 0.10711, 2 * np.pi * 120
    G = K * (ws / Q) * 1j * w / ((1j * w) ** 2 + (ws / Q) * 1j * w + ws ** 2)
    D = 16 - 1
    t = np.arange(400) / FS_DUCT
    expected = 0.5 * S * A * np.imag(G * np.exp(1j * (w * (t - D / FS_DUCT) + phi)))
    d = np.array([q.reset(0)] + [q.step(0.0) for _ in range(399)])
    np.testing.assert_allclose(d, expected, atol=1e-9)
    q = make_plant('duct', reflection_start=0.0, reflection_end=0.0, loss_db_per_m=0.0,
                   noise_std=0.0, disturbance_amplitude=A, disturbance_phase=phi, steady_start=False)
    d = np.array([q.reset(0)] + [q.step(0.0) for _ in range(999)])
    t = np.arange(1000) / FS_DUCT
    expected = 0.5 * S * A * np.imag(G * np.exp(1j * (w * (t - D / FS_DUCT) + phi)))
    assert np.all(d[:D + 1] == 0.0)                               # nothing before the wave arrives
    np.testing.assert_allclose(d[600:], expected[600:], atol=1e-6)  # speaker transient has decayed


def test_duct_response_length_fits_the_controller_models():
    h = make_plant('duct').impulse_response(3000)
    e = np.cumsum(h ** 2) / np.sum(h ** 2)
    assert e[150] > 0.9


@pytest.mark.parametrize('form', ['dicts', 'flat'])
def test_duct_reflection_change_is_heard_after_the_travel_time(form):
    """A jump of the far-end reflection at k0 reaches the mic (node 16 of 22) 6 samples later."""
    k0 = 40
    t = k0 / FS_DUCT
    if form == 'dicts':
        q = make_plant('duct', noise_std=0.0, schedule=[{'t': t, 'param': 'reflection_end', 'value': 0.0}])
    else:
        q = make_plant('duct', noise_std=0.0, schedule_param=['reflection_end'], schedule_time_s=[t],
                       schedule_value=[0.0])
    base = make_plant('duct', noise_std=0.0)
    y = [q.reset(0)] + [q.step(0.0) for _ in range(80)]
    ref = [base.reset(0)] + [base.step(0.0) for _ in range(80)]
    np.testing.assert_array_equal(y[:k0 + 7], ref[:k0 + 7])
    assert abs(y[k0 + 7] - ref[k0 + 7]) > 1e-4


def test_magnetostrictive_linear_part_vs_cont2discrete():
    m_mid, m_top, k, c, g = 0.5, 1.0, 1e7, 2200.0, 4.762
    A = np.array([[0, 1, 0, 0],
                  [-2 * k / m_mid, -2 * c / m_mid, k / m_mid, c / m_mid],
                  [0, 0, 0, 1],
                  [k / m_top, c / m_top, -k / m_top, -c / m_top]])
    B = np.array([[0.0], [-k / m_mid * g], [0.0], [k / m_top * g]])
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    dsys = signal.cont2discrete((A, B, C, np.zeros((1, 1))), 1 / 2000, method='zoh')
    _, h_ref = signal.dimpulse(dsys, n=100)
    q = make_plant('magnetostrictive', hysteresis=False, disturbance_amplitude=0.0, noise_std=0.0)
    np.testing.assert_allclose(q.impulse_response(100), h_ref[0][:, 0], atol=1e-9)


def test_disturbance_frequency_change_keeps_the_phase_continuous():
    """A frequency jump re-times the oscillator without a jump in the force (isolator, exact)."""
    k0 = 100
    q = make_plant('isolator', noise_std=0.0,
                   schedule=[{'t': k0 * 0.05, 'param': 'disturbance_frequency_hz', 'value': 0.3}])
    # the oscillator state [sin, cos] (the last two states) stays on the unit circle, and its
    # phase advances by ω·Δt per sample before and after the jump, with no phase jump
    q.reset(0)
    s = []
    for _ in range(200):
        q.step(0.0)
        s.append(q._x[-2:].copy())
    s = np.array(s)
    np.testing.assert_allclose(np.hypot(s[:, 0], s[:, 1]), 1.0, atol=1e-12)
    dphi = np.diff(np.unwrap(np.arctan2(s[:, 0], s[:, 1])))
    w0 = q._init_params['disturbance_frequency_hz'] * 2 * np.pi * 0.05
    np.testing.assert_allclose(dphi[:k0 - 1], w0, atol=1e-12)
    np.testing.assert_allclose(dphi[k0:], 2 * np.pi * 0.3 * 0.05, atol=1e-12)


# ---------------------------------------------------------------- domain extremes
def _extremes():
    out = []
    for name in EXPERIMENTS:
        for pname, spec in type(make_plant(name)).param_specs().items():
            if spec.kind not in (float, int) or pname == 'seed':
                continue
            for case, bound, is_open, inward in (('low', spec.lo, spec.lo_open, math.inf),
                                                 ('high', spec.hi, spec.hi_open, -math.inf)):
                if not math.isfinite(bound):
                    continue
                if is_open:
                    bound = math.nextafter(bound, inward) if spec.kind is float else \
                        bound + (1 if inward > 0 else -1)
                v = int(bound) if spec.kind is int else float(bound)
                out.append(pytest.param(name, pname, v, id=f'{name}-{pname}-{case}'))
    return out


@pytest.mark.parametrize('plant, param, value', _extremes())
def test_every_parameter_at_both_ends_of_its_domain(plant, param, value):
    """The valid extremes of every declared parameter (the nearest value inside an open bound):
    the plant either works (200 samples of finite output with a random input) or refuses the
    combination with a ValueError naming a parameter — never another exception, never NaN."""
    names = set(type(make_plant(plant)).param_specs())
    try:
        p = make_plant(plant, **{param: value})
    except ValueError as exc:
        assert any(n in str(exc) for n in names), str(exc)
        assert param in ('u_min', 'u_max') or param.endswith('node') or param == 'n_sections', \
            f'{param}={value!r} inside its domain refused: {exc}'
        return
    rng = np.random.default_rng(0)
    y = [p.reset(0)] + [p.step(float(u)) for u in rng.uniform(p.params['u_min'] / 2,
                                                                p.params['u_max'] / 2, 200)]
    assert np.isfinite(y).all() and math.isfinite(p.d)
    assert 1 <= p.period_samples <= 10**7


@pytest.mark.parametrize('plant, param, lo', [
    ('isolator', 'm1', 1e-3), ('isolator', 'm2', 1e-3), ('isolator', 'k1', 1e-3),
    ('isolator', 'k2', 1e-3), ('isolator', 'disturbance_frequency_hz', 1e-4),
    ('magnetostrictive', 'm_mid_kg', 1e-3), ('magnetostrictive', 'm_top_kg', 1e-3),
    ('magnetostrictive', 'disturbance_frequency_hz', 1.0), ('duct', 'speaker_q', 0.05),
    ('duct', 'disturbance_frequency_hz', 1.0)])
def test_closed_positive_lower_bounds(plant, param, lo):
    spec = type(make_plant(plant)).param_specs()[param]
    assert spec.lo == lo and not spec.lo_open
    make_plant(plant, **{param: lo})
    for bad in (math.nextafter(lo, 0.0), 5e-324, 0.0):
        with pytest.raises(ValueError, match=param):
            make_plant(plant, **{param: bad})


def test_derived_frequency_below_the_bound_is_refused():
    """isolator: the default frequency is derived from m1, m2, k1, k2 — a derived value below
    the domain is refused with a ValueError naming it (not a ZeroDivisionError)."""
    with pytest.raises(ValueError, match='disturbance_frequency_hz'):
        make_plant('isolator', m1=1e6, m2=1e6, k1=1e-3, k2=1e-3)


def test_non_finite_discretised_model_is_refused():
    p = make_plant('isolator')
    p._check_model()
    p._Au[0, 0] = math.nan
    with pytest.raises(ValueError, match='m1=1.0, m2=0.2'):
        p._check_model()


@pytest.mark.parametrize('experiment', ['isolator', 'duct', 'magnetostrictive'])
def test_step_block_is_steps_bit_for_bit(experiment):
    """``step_block`` (the open-loop runs of ``simulate``: one kernel call for a linear plant)
    gives what ``step`` gives sample by sample: outputs, sensor noise, the state after it (k, x,
    d, u applied, bad inputs) and the samples that follow, through non-finite and clipped
    inputs and across the noise buffers' refills."""
    from anc_compose.registry import SECTIONS
    from anc_compose.simulate import resolve_config
    from anc_plants.base import Plant

    cfg = resolve_config({'experiment': experiment, 'controller': 'none', 'samples': 10})
    a, b = (SECTIONS['plant'].make_core(cfg['plant']) for _ in range(2))
    a.reset(3)
    b.reset(3)
    rng = np.random.default_rng(1)
    for n in (1, 5, 4100, 9000, 3):
        u = 3.0 * rng.standard_normal(n)
        if n > 10:
            u[7:10] = (np.nan, np.inf, 1e9)
        na, nb = np.empty(n), np.empty(n)
        ya = a.step_block(u, noise=na)
        yb = Plant.step_block(b, u, noise=nb)        # the per-sample loop
        assert np.array_equal(ya, yb) and np.array_equal(na, nb)
        assert (a.k, a.x, a.d, a.noise, a.u_applied, a.bad_inputs) == \
            (b.k, b.x, b.d, b.noise, b.u_applied, b.bad_inputs)
    for k in range(50):
        assert a.step(0.1 * k) == b.step(0.1 * k) and a.x == b.x
    assert a.bad_inputs == b.bad_inputs > 0
