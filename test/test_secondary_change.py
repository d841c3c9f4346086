"""The secondary-change scenarios: the actuator→sensor path of every plant turns by more than 90°
of phase at the disturbance frequency from the onset (measured from the plant's response to a
small tone and from its model), the primary path changes with it in secondary-primary-change,
and runs without the change stay what they were, bit for bit."""
import math

import numpy as np
import pytest

from anc_compose.experiment import EXPERIMENTS
from anc_compose.simulate import simulate
from anc_plants import make_plant

PLANTS = tuple(EXPERIMENTS)
K0 = 300                          # the onset sample of the cheap runs
#: samples after the onset before the identification window (the old response has died away)
SETTLE = {'isolator': 3000, 'duct': 1500, 'magnetostrictive': 600}


def _tone_response(plant: str, scenario: str, amp: float) -> tuple[complex, complex, float]:
    """(S before, S after, f): the u→y response at the disturbance frequency f identified by a
    lock-in over whole periods of the plant's response y − d − noise to u = amp·sin(ωk) in
    windows before the onset and after the settling time."""
    p0 = make_plant(plant)
    f = p0.params['disturbance_frequency_hz']
    per = 1.0 / (f * p0.dt)
    win = int(round(per * max(4, math.ceil(600 / per))))          # whole periods (≥ 600 samples)
    k_on = max(K0, SETTLE[plant] + win)                            # the window before ends here
    p = make_plant(plant, seed=2, scenario=scenario, scenario_onset_s=k_on * p0.dt)
    n = k_on + SETTLE[plant] + win
    w = 2 * math.pi * f * p0.dt
    u = amp * np.sin(w * np.arange(n))
    yu = np.empty(n)
    yu[0] = 0.0
    for k in range(n - 1):
        y = p.step(u[k])
        yu[k + 1] = y - p.d - p.noise

    def lockin(a: int) -> complex:
        e = np.exp(-1j * w * np.arange(a, a + win))
        return complex(np.dot(yu[a:a + win], e) / np.dot(u[a:a + win], e))

    return lockin(k_on - win), lockin(k_on + SETTLE[plant]), f


def _phase_deg(ratio: complex) -> float:
    return abs(math.degrees(math.atan2(ratio.imag, ratio.real)))


@pytest.mark.parametrize('plant', PLANTS)
@pytest.mark.parametrize('scenario', ['secondary-change', 'secondary-primary-change'])
def test_the_secondary_path_turns_by_more_than_90_degrees_at_the_tone(plant, scenario):
    amp = {'isolator': 1.0, 'duct': 0.2, 'magnetostrictive': 0.5}[plant]
    s_before, s_after, f = _tone_response(plant, scenario, amp)
    assert _phase_deg(s_after / s_before) > 90.0
    # a polarity flip: the same magnitude, 180° (the stack's hysteresis is rate independent
    # and odd, so its describing function keeps the magnitude as well)
    assert _phase_deg(s_after / s_before) == pytest.approx(180.0, abs=2.0)
    assert abs(s_after) == pytest.approx(abs(s_before), rel=0.02)
    # the model the plant exposes agrees before and after
    p = make_plant(plant, scenario=scenario, scenario_onset_s=10 * make_plant(plant).dt)
    m_before = complex(p.frequency_response([f])[0])
    for _ in range(12):
        p.step(0.0)
    m_after = complex(p.frequency_response([f])[0])
    assert _phase_deg(m_after / m_before) == pytest.approx(180.0, abs=1e-6)
    if plant != 'magnetostrictive':                           # linear u paths: the same response
        assert abs(s_before / m_before - 1.0) < 0.02
        assert abs(s_after / m_after - 1.0) < 0.02


@pytest.mark.parametrize('plant', PLANTS)
def test_with_the_primary_change_the_disturbance_grows_by_its_factor(plant):
    """secondary-primary-change: the uncontrolled tone at the sensor 1.5 × (+3.5 dB) once the
    change has rung in; secondary-change alone leaves it as it was."""
    dt = make_plant(plant).dt
    n = K0 + 2 * SETTLE[plant]
    rms = {}
    for name in ('none', 'secondary-change', 'secondary-primary-change'):
        p = make_plant(plant, seed=1, scenario=name, scenario_onset_s=K0 * dt)
        d = np.array([p.d] + [(p.step(0.0), p.d)[1] for _ in range(n - 1)])
        rms[name] = (np.sqrt(np.mean(d[:K0] ** 2)), np.sqrt(np.mean(d[-SETTLE[plant]:] ** 2)))
    assert rms['secondary-change'] == rms['none']
    before, after = rms['secondary-primary-change']
    assert before == rms['none'][0]
    assert after / rms['none'][1] == pytest.approx(1.5, rel=0.03)


@pytest.mark.parametrize('plant, controller', [
    ('isolator', 'str'), ('duct', 'fxlms'), ('magnetostrictive', 'pdc')])
def test_runs_without_the_change_are_unchanged(plant, controller):
    """A controlled run with the change is the nominal run up to the onset, sample for sample,
    and differs from it after; its uncontrolled run is the nominal uncontrolled run throughout
    (u ≡ 0 does not see the actuator's sign); the default polarity is the plant as wired."""
    n = 2 * K0
    dt = make_plant(plant).dt
    cfg = {'experiment': plant, 'controller': controller, 'samples': n}
    nom = simulate(cfg)
    chg = simulate({**cfg, 'plant': {'scenario': 'secondary-change', 'scenario_onset_s': K0 * dt}})
    assert np.array_equal(chg.y[:K0], nom.y[:K0]) and np.array_equal(chg.u[:K0], nom.u[:K0])
    assert not np.array_equal(chg.y[K0 + 1:], nom.y[K0 + 1:])
    assert np.array_equal(chg.y_uncontrolled, nom.y_uncontrolled)
    wired = simulate({**cfg, 'plant': {'actuator_polarity': 1.0}}, with_reference=False)
    assert np.array_equal(wired.y, nom.y) and np.array_equal(wired.u, nom.u)


def test_the_polarity_takes_only_a_sign():
    for bad in (0.0, 0.5, -2.0):
        with pytest.raises(ValueError, match='actuator_polarity must be one of'):
            make_plant('duct', actuator_polarity=bad)
    p = make_plant('isolator', actuator_polarity=-1.0)
    q = make_plant('isolator')
    assert np.array_equal(p.impulse_response(50), -q.impulse_response(50))


def test_a_malformed_companion_change_is_refused():
    from anc_plants.scenarios import scenario_changes

    entry = {'kind': 'param', 'param': 'actuator_polarity', 'path': [[0.0, -1.0]]}
    assert [c['param'] for c in scenario_changes(entry)] == ['actuator_polarity']
    with pytest.raises(ValueError, match='must have keys param, path'):
        scenario_changes({**entry, 'with': [{'param': 'k1'}]})
    with pytest.raises(ValueError, match='must be a list'):
        scenario_changes({**entry, 'with': {'param': 'k1', 'path': [[0.0, 2.0]]}})
