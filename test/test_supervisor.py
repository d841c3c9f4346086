"""The supervisor (anc_control.supervisor): it measures the uncontrolled level with c held at 0,
trips only when y stays above it, fades u linearly to 0, restarts the adaptation once, counts
every action and logs each kind once; in the feedforward FxLMS it stops the amplification after
the duct's secondary path flips, where the FxLMS alone amplifies."""
import math

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_control.feedforward import FeedforwardFxLMS
from anc_control.supervisor import Supervisor


def _tone(amp: float, n: int, k0: int = 0) -> np.ndarray:
    """A tone of period 25 samples: whole periods in the half windows the level is measured on."""
    return amp * np.sin(2 * np.pi / 25 * np.arange(k0, k0 + n))


def test_it_measures_the_level_then_trips_fades_and_restarts_once():
    lines = []
    sup = Supervisor(window=200, hold=50, fade=40, margin_db=1.0, log=lines.append)
    gains = [sup.step(v) for v in _tone(1.0, 199)]
    assert gains == [0.0] * 199 and not sup.adapt                 # c held at 0 while measuring
    assert sup.step(0.0) == 0.0
    assert sup.level == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert sup.adapt
    gains = [sup.step(v) for v in _tone(0.1, 3000, 200)]           # attenuating: runs on
    assert gains == [1.0] * 3000 and sup.trips == 0
    # amplifying by 6 dB: the running rms passes the level + 1 dB, then `hold` samples later the
    # trip; then the fade, linear to 0 over 40 samples, adaptation held
    g = []
    for v in _tone(2.0, 2000, 3200):
        g.append(sup.step(v))
        if sup.trips:
            break
    assert sup.trips == 1 and 50 <= len(g) < 2000
    fade = [g[-1]] + [sup.step(v) for v in _tone(2.0, 39)]
    assert np.allclose(fade, 1.0 - np.arange(1, 41) / 40.0)
    assert sup.take_restart() and not sup.take_restart()            # once
    assert sup.restarts == 1 and sup.state == 'measure' and math.isnan(sup.level)
    # a second trip and restart: counted, not logged again
    for v in _tone(2.0, 200):
        sup.step(v)
    assert sup.level == pytest.approx(2 / math.sqrt(2), rel=0.02)   # measured afresh
    for v in _tone(5.0, 5000):
        sup.step(v)
        if sup.restarts == 2:
            break
    assert sup.trips == 2 and sup.restarts == 2
    assert len(lines) == 2 and 'fading u to 0' in lines[0] and 'restarted' in lines[1]
    assert sup.diagnostics()['supervisor_trips'] == 2


def test_an_actuator_on_its_limit_holds_the_adaptation_but_not_the_detector():
    """observe_u: a smaller applied u while the controller drives holds the adaptation and the
    model for that sample (counted, logged once); a replay's rounding, a controller that never
    drove and a larger applied u do not; the detector still trips a saturated loop that
    amplifies."""
    lines = []
    sup = Supervisor(window=200, hold=50, fade=40, margin_db=1.0, log=lines.append)
    for v in _tone(1.0, 200):
        sup.step(v)
    assert sup.state == 'run'
    # never matched (a controller watching another's loop): not its limit
    sup.observe_u(1.0, 0.5)
    sup.step(0.1)
    assert sup.adapt and sup.limited == 0
    sup.observe_u(0.7, 0.7 * (1 + 1e-12))          # rounding: it drives
    sup.step(0.1)
    assert sup.adapt and not sup.hold_model
    sup.observe_u(2.0, 0.5)                        # clipped
    assert not sup.adapt and sup.hold_model and sup.limited == 1
    sup.step(0.1)
    sup.observe_u(0.5, 0.9)                        # applied more than sent: not a limit
    assert sup.adapt
    for v in _tone(3.0, 2000, 300):                # amplifying while clipped: still faded
        sup.observe_u(2.0, 0.5)
        sup.step(v)
        if sup.trips:
            break
    assert sup.trips == 1 and 1 < sup.limited <= 1 + 1000
    assert sum('limit' in line for line in lines) == 1
    assert sup.diagnostics()['supervisor_limited'] == sup.limited


def test_y_at_the_uncontrolled_level_or_a_short_burst_does_not_trip():
    sup = Supervisor(window=200, hold=300, fade=40, margin_db=1.0, log=lambda s: None)
    for v in _tone(1.0, 200):
        sup.step(v)
    rng = np.random.default_rng(0)
    for v in _tone(1.0, 20000, 200) + 0.05 * rng.standard_normal(20000):
        sup.step(v)                                                 # uncontrolled: no control
    assert sup.trips == 0
    for v in _tone(3.0, 40):             # above the level for fewer than hold samples (≈ 170)
        sup.step(v)
    for v in _tone(0.1, 3000):
        sup.step(v)
    assert sup.trips == 0


def test_bad_samples_hold_the_detector():
    sup = Supervisor(window=10, hold=5, fade=5, log=lambda s: None)
    for v in (1.0, None, math.nan, -1.0) * 5:
        sup.step(v)
    assert sup.level == pytest.approx(1.0) and sup.state == 'run'
    for _ in range(1000):
        assert sup.step(None) == 1.0
    assert sup.trips == 0


def test_the_fxlms_takes_it_by_parameter_and_is_unchanged_without_it():
    with pytest.raises(ValueError, match='supervisor_hold must be'):
        FeedforwardFxLMS(supervisor=True, supervisor_hold=0)
    with pytest.raises(ValueError, match=r"unknown FxLMS parameter\(s\): \['supervisr'\]"):
        FeedforwardFxLMS(supervisr=True)
    a, b = FeedforwardFxLMS(), FeedforwardFxLMS(supervisor=False)
    rng = np.random.default_rng(1)
    for y, x in rng.standard_normal((500, 2)):
        assert a.step(y, x=x) == b.step(y, x=x)
    assert 'supervisor_trips' not in a.diagnostics()
    c = FeedforwardFxLMS(supervisor=True)
    c.configure(supervisor_window=100)
    assert c.settings['supervisor_window'] == 100
    assert c.diagnostics()['supervisor_trips'] == 0


def test_after_the_duct_secondary_path_flips_the_supervised_fxlms_stops_amplifying():
    """The duct's FxLMS with its online models alone (the tone tracker off) converged from
    rest over the study's 4 s, then the speaker's polarity flips: alone it amplifies for a
    second; supervised, it trips, fades u to 0 and restarts, and over the last 0.4 s of the run
    y is below the uncontrolled level. The restart carries the W kept before the flip through
    the re-identified model's change at the tone (``supervisor_restart: carry``): measured
    11.2 dB at the end, against 6.6 dB from W = 0 (``zero``)."""
    k0, after = 12000, 4200
    dt = 1.0 / 3000.0
    res = {}
    for sup in (False, True, 'zero'):
        cfg = {'experiment': 'duct', 'controller': 'fxlms', 'samples': k0 + after,
               'fxlms': {'supervisor': bool(sup), 'tone_track': False,
                         'supervisor_restart': 'zero' if sup == 'zero' else 'carry'},
               'plant': {'seed': 2, 'scenario': 'secondary-change', 'scenario_onset_s': k0 * dt}}
        res[sup] = simulate(cfg)

    def db(r, a, b):
        return 20 * math.log10(np.sqrt(np.mean(r.y_uncontrolled[a:b] ** 2))
                               / np.sqrt(np.mean(r.y[a:b] ** 2)))

    tail = (k0 + after - 1200, k0 + after)
    assert db(res[False], k0 - 1200, k0) > 20.0 and db(res[True], k0 - 1200, k0) > 20.0
    assert db(res[False], *tail) < -3.0                 # the FxLMS alone amplifies
    assert db(res[True], *tail) > 3.0                   # supervised: attenuates again
    diag = res[True].diagnostics
    assert diag['supervisor_trips'] >= 1 and diag['supervisor_restarts'] >= 1
    assert np.max(np.abs(res[True].u[k0:])) < 5.0       # never at the amplifier's limit
    assert diag['supervisor_carried'] == 1 and res['zero'].diagnostics['supervisor_carried'] == 0
    assert db(res[True], *tail) > db(res['zero'], *tail) + 3.0    # the carried W is ahead


def test_the_shipped_duct_fxlms_with_its_tracker_after_the_flip_alone_and_supervised():
    """config/duct.yaml's FxLMS as shipped (the tone tracker on, ``tone_track_jump: keep``),
    the same flip as above: alone it comes back by itself (measured 17.9 dB over the last
    0.4 s, where the FxLMS without the tracker amplifies); supervised, it trips twice (the
    carried W trips again and is dropped) and ends at 25.9 dB, u well inside the limit by then.
    Before the first trip u reaches the limit for 89 samples: the model copy is right at the
    tone, so W runs away faster after the flip than with the online model alone."""
    k0, after = 12000, 4200
    dt = 1.0 / 3000.0
    res = {}
    for sup in (False, True):
        res[sup] = simulate({'experiment': 'duct', 'controller': 'fxlms', 'samples': k0 + after,
                             'fxlms': {'supervisor': sup},
                             'plant': {'seed': 2, 'scenario': 'secondary-change',
                                       'scenario_onset_s': k0 * dt}})

    def db(r, a, b):
        return 20 * math.log10(np.sqrt(np.mean(r.y_uncontrolled[a:b] ** 2))
                               / np.sqrt(np.mean(r.y[a:b] ** 2)))

    tail = (k0 + after - 1200, k0 + after)
    for r in res.values():
        assert r.diagnostics['tone_track_uses'] > 0
        assert db(r, k0 - 1200, k0) > 30.0
    assert db(res[False], *tail) > 12.0
    diag = res[True].diagnostics
    assert diag['supervisor_trips'] >= 1 and diag['supervisor_carried'] == 1
    assert db(res[True], *tail) > 18.0
    assert np.max(np.abs(res[True].u[tail[0]:])) < 2.5


def test_a_path_that_keeps_flipping_never_drives_u_to_its_limit_when_supervised():
    """The duct's speaker polarity flips every second from 1.5 s on (8 flips in 10 s): alone,
    the FxLMS (its online models alone, the tone tracker off) amplifies by 18–24 dB over whole
    0.5 s windows with u at the amplifier's limit; supervised, every flip costs one trip (each
    window at most a few dB above the uncontrolled level while it is detected) and u stays well
    inside the limit. (With the file's tracker on, the model copy is right at the tone, W runs
    away faster after each flip: u reaches the limit, the worst window is 13.3 dB above the
    uncontrolled level, 11 trips: docs/robust.md.)"""
    n, w = 30000, 1500
    times = [1.5 + i for i in range(8)]
    sched = {'schedule_param': ['actuator_polarity'] * 8, 'schedule_time_s': times,
             'schedule_value': [-1.0 if i % 2 == 0 else 1.0 for i in range(8)]}
    worst, peak, trips = {}, {}, {}
    for sup in (False, True):
        r = simulate({'experiment': 'duct', 'controller': 'fxlms', 'samples': n,
                      'fxlms': {'supervisor': sup, 'tone_track': False},
                      'plant': {'seed': 3, **sched}})
        dbs = [20 * math.log10(np.sqrt(np.mean(r.y_uncontrolled[a:a + w] ** 2))
                               / np.sqrt(np.mean(r.y[a:a + w] ** 2))) for a in range(0, n, w)]
        worst[sup], peak[sup] = min(dbs), float(np.max(np.abs(r.u)))
        trips[sup] = r.diagnostics.get('supervisor_trips')
    assert worst[False] < -12.0 and peak[False] == 5.0
    assert worst[True] > -8.0 and peak[True] < 4.5
    assert trips[True] == 8


def test_the_level_is_the_settled_half_of_the_window_and_each_restart_backs_off_the_step():
    """After a fade the plant still rings: the first half of the measurement window (here 10×
    the level) does not enter the level. With backoff 0.5 the step factor halves at each
    restart: 1, 0.5, 0.25."""
    sup = Supervisor(window=100, hold=20, fade=10, margin_db=1.0, backoff=0.5, log=lambda s: None)
    assert sup.scale == 1.0
    for v in np.r_[_tone(10.0, 50), _tone(1.0, 50, 50)]:
        sup.step(v)
    assert sup.level == pytest.approx(1 / math.sqrt(2), rel=1e-9)
    scales = []
    for amp in (4.0, 16.0):               # 12 dB above the level: trip, fade, restart
        for v in _tone(amp, 2000):
            sup.step(v)
            if sup.take_restart():
                scales.append(sup.scale)
                break
        for v in _tone(amp, 100):         # the level measured afresh at this amplitude
            sup.step(v)
        assert sup.level == pytest.approx(amp / math.sqrt(2), rel=1e-9)
    assert scales == [0.5, 0.25] and sup.diagnostics()['supervisor_scale'] == 0.25
    with pytest.raises(ValueError, match='backoff'):
        Supervisor(backoff=0.0)


def test_the_supervised_offline_pdc_whose_loop_goes_unstable_is_faded_and_backed_off():
    """Isolator, offline tuning, scheme C, the shipped settings, seed 10 of the study (offset 9),
    from rest: unsupervised, the copy of Q in the loop goes unstable (y rings at the second mode,
    then u sits on its ±100 limits, the model drifts to ~12× the plant's gain) and the run ends
    worse than uncontrolled (−21.9 dB at the study's 20,000 samples). Supervised (the shipped
    supervisor settings), the supervisor trips, restarts with the loop gain halved, and the run
    attenuates; u stays far from its limits."""
    from anc_suite.study import runs

    n = 12000
    res = {}
    for sup in (False, True):
        over = runs._overrides('isolator', {'pdc': {'tuning': 'offline', 'scheme': 'C',
                                                    'supervisor': sup}}, 9)
        res[sup] = simulate(runs._config('isolator', 'pdc', n, over))

    def db(r):
        return 20 * math.log10(np.sqrt(np.mean(r.y_uncontrolled[-2000:] ** 2))
                               / np.sqrt(np.mean(r.y[-2000:] ** 2)))

    assert db(res[False]) < 0.0 and np.mean(np.abs(res[False].u[-2000:])) > 50.0
    assert db(res[True]) > 2.0
    diag = res[True].diagnostics
    assert diag['supervisor_trips'] >= 1 and diag['supervisor_scale'] <= 0.5
    assert np.max(np.abs(res[True].u[n // 2:])) < 50.0


def test_after_max_restarts_the_supervisor_gives_up_and_holds_the_gain_at_0():
    lines = []
    sup = Supervisor(window=100, hold=20, fade=10, margin_db=1.0, max_restarts=1,
                     log=lines.append)
    for v in _tone(1.0, 100):
        sup.step(v)
    for v in _tone(4.0, 2000):            # trip, fade, restart (1 of 1)
        sup.step(v)
        if sup.take_restart():
            break
    for v in _tone(1.0, 100):             # measured afresh at 1.0
        sup.step(v)
    gains = [sup.step(v) for v in _tone(4.0, 2000)]   # the second trip: the last resort
    assert sup.given_up and sup.restarts == 1 and sup.trips == 2
    assert gains[-1500:] == [0.0] * 1500 and not sup.adapt and not sup.take_restart()
    assert [sup.step(v) for v in _tone(0.1, 500)] == [0.0] * 500     # for good
    assert sup.diagnostics()['supervisor_state'] == 3
    assert sum('gave up after 1 restarts' in line for line in lines) == 1


def test_the_supervised_str_that_cannot_follow_a_polarity_flip_gives_up_instead_of_cycling():
    """The isolator's actuator is reversed at sample 6000: the STR's b₁ has a known sign, so it
    cannot follow. Supervised without a limit, every restart runs the law against the flipped
    plant again (y 13–16 dB above the uncontrolled level between the trips); with
    supervisor_max_restarts 1 the second trip leaves u at 0: over the last 1,400 samples y is
    the uncontrolled y and u is 0. Without the supervisor the STR's samples are those of
    supervisor: false."""
    from anc_plants import plant_class

    k0, n = 6000, 14000
    onset = {'scenario': 'secondary-change', 'scenario_onset_s': k0 * plant_class('isolator').dt}

    def run(str_section):
        return simulate({'experiment': 'isolator', 'controller': 'str', 'samples': n,
                         'str': str_section, 'plant': onset})

    def db(r, a, b):
        return 20 * math.log10(np.std(r.y_uncontrolled[a:b]) / np.std(r.y[a:b]))

    plain, off = run({}), run({'supervisor': False})
    assert np.array_equal(plain.u, off.u) and 'supervisor_trips' not in plain.diagnostics
    cycling = run({'supervisor': True})
    given_up = run({'supervisor': True, 'supervisor_max_restarts': 1})
    assert db(cycling, k0 + 600, k0 + 2400) < -10.0 and cycling.diagnostics['supervisor_restarts'] >= 2
    d = given_up.diagnostics
    assert d['supervisor_state'] == 3 and d['supervisor_restarts'] == 1
    assert abs(db(given_up, n - 1400, n)) < 0.5 and not given_up.u[n - 1400:].any()


@pytest.mark.parametrize('ratio', [-1.0, 0.5j, 2.0 * np.exp(1j * 2.5), 0.3 - 0.1j])
def test_carry_weights_turns_w_at_the_tone_by_the_models_change(ratio):
    """The carried FIR's response at the tone is W's times r_old / r_new (a sign flip of the path
    model flips W); nothing to carry for a zero model or a tone at 0."""
    from anc_control.supervisor import carry_weights

    rng = np.random.default_rng(5)
    w, omega = rng.standard_normal(16), 0.4
    r_new = 0.7 * np.exp(-1j * 0.9)
    out = carry_weights(w, ratio * r_new, r_new, omega)
    z = np.exp(-1j * omega * np.arange(16))
    assert out is not None and out.shape == w.shape
    h1 = -complex(ratio).imag / np.sin(omega)
    h0 = complex(ratio).real - h1 * np.cos(omega)
    assert abs((h0 + h1 * np.exp(-1j * omega)) - ratio) < 1e-12
    np.testing.assert_allclose(out, np.convolve(w, [h0, h1])[:16], rtol=0, atol=1e-12)
    if ratio == -1.0:
        np.testing.assert_allclose(out, -w, atol=1e-12)
    # the two-tap filter turns the whole FIR's response at the tone by the ratio (out is that
    # FIR cut to W's length)
    assert abs(np.dot(np.convolve(w, [h0, h1]), np.exp(-1j * omega * np.arange(17)))
               - ratio * np.dot(w, z)) < 1e-9
    assert carry_weights(w, 1.0, 0.0, omega) is None and carry_weights(w, 1.0, 1.0, 0.0) is None


def test_a_w_kept_before_the_filter_was_resized_is_not_carried():
    """The carrier keeps W's taps; after a live ``fir_length`` change it carries nothing (the
    restart starts W from 0) instead of writing a W of the old length."""
    from anc_control.supervisor import MEASURE, RUN, WeightCarrier

    class Sup:
        state, ms, level = RUN, 0.1, 1.0
        below = True

    model = [1.0 + 0.0j]
    car = WeightCarrier(1, lambda: 0.3, lambda om: model[0])
    car.keep(Sup(), np.ones(8))
    car.restarted()
    sup = Sup()
    sup.state = MEASURE
    model[0] = -1.0 + 0.0j                                   # the re-identified model
    assert car.carry(sup, 8) is None and car.pending          # not yet
    sup.state = RUN
    assert car.carry(sup, 16) is None and not car.pending
    model[0] = 1.0 + 0.0j
    car.keep(Sup(), np.ones(16))
    car.restarted()
    model[0] = -1.0 + 0.0j
    np.testing.assert_allclose(car.carry(Sup(), 16), -np.ones(16))
    assert car.carried == 1


def test_a_carried_w_that_trips_again_is_not_carried_twice():
    """Escalation: a restart carries the kept W; when the supervisor trips again before y has
    been below the level (nothing kept since), the next restart starts W from 0 instead
    (``dropped``); once a new W is kept, the restart after it carries again."""
    from anc_control.supervisor import RUN, WeightCarrier

    class Sup:
        state, ms, level = RUN, 0.1, 1.0
        below = True

    above = Sup()
    above.below = False
    model = [1.0 + 0.0j]
    car = WeightCarrier(1, lambda: 0.3, lambda om: model[0])
    car.keep(Sup(), np.ones(8))
    car.restarted()
    model[0] = -1.0 + 0.0j
    np.testing.assert_allclose(car.carry(Sup(), 8), -np.ones(8))
    for _ in range(50):                      # the carried W amplifies: nothing is kept
        car.keep(above, np.full(8, 5.0))
    car.restarted()                          # the trip's restart: W from 0
    assert not car.pending and car.carry(Sup(), 8) is None
    assert (car.carried, car.dropped) == (1, 1)
    car.keep(Sup(), np.full(8, 2.0))         # W from 0 converged: kept
    car.restarted()
    assert car.pending and car.dropped == 1
    np.testing.assert_allclose(car.carry(Sup(), 8), np.full(8, 2.0))   # model unchanged now
    assert car.carried == 2

