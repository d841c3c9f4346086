"""The 4 speakers × 4 microphones room (examples/room/room4x4_*.npy, made by make_room_4x4.py with
pyroomacoustics) under the multichannel FxLMS with online path models."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate_multichannel import simulate_multichannel
from anc_plants import make_plant
from anc_suite.study.multichannel import CONTROLLER, PLANT  # the row's settings

ROOM = Path(__file__).resolve().parents[1] / 'examples' / 'room'


def test_the_files_match_their_provenance():
    prov = json.loads((ROOM / 'room4x4_provenance.json').read_text())
    S = np.load(ROOM / 'room4x4_secondary.npy')
    P = np.load(ROOM / 'room4x4_primary.npy')
    Sg = np.load(ROOM / 'room4x4_grid_secondary.npy')
    Pg = np.load(ROOM / 'room4x4_grid_primary.npy')
    L = prov['taps']
    assert S.shape == (4, 4, L) and P.shape == (4, L)
    assert Sg.shape == (25, 4, L) and Pg.shape == (25, L) and len(prov['grid_mics_m']) == 25
    assert np.all(S[:, :, 0] == 0.0)            # the converter's sample: strictly proper
    # the direct sound: 1 + distance/343·2000 samples after u (±1 for the resampling filter)
    spk, mic = np.array(prov['speakers_m']), np.array(prov['error_mics_m'])
    for m in range(4):
        for k in range(4):
            lag = 1 + np.linalg.norm(spk[k] - mic[m]) / 343.0 * prov['fs_hz']
            assert abs(int(np.argmax(np.abs(S[m, k]))) - lag) <= 1.5 or \
                np.abs(S[m, k, :int(lag) - 1]).max() < 0.2 * np.abs(S[m, k]).max()
    p = make_plant('fir', **PLANT)
    assert (p.sensors, p.actuators) == (4, 4)


@pytest.mark.parametrize('seed', [8, pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(2, marks=pytest.mark.slow)])  # 1, 2: make test-slow
def test_15_db_at_the_error_mics_of_the_room(seed):
    """A 120 Hz tone (a room mode), 40000 samples (20 s): the mean over the four error mics
    ≥ 15 dB, none diverged. Seed 8 diverged before the tone probe (its models were 96° off at
    the tone in one direction). The 10-seed figures and the zone of quiet: docs/multichannel.md."""
    r = simulate_multichannel(PLANT, CONTROLLER, 40000, seed=seed)
    assert not r.diverged, r.attenuation_db
    assert float(np.mean(r.attenuation_db)) >= 15.0, r.attenuation_db
    assert np.all(r.attenuation_db >= 10.0), r.attenuation_db
    assert np.all(np.abs(r.u) <= 5.0)


def test_simulate_multichannel_monitor_and_uncontrolled_reference():
    """A monitor with the plant's own paths and no sensor noise sees exactly the noise-free
    plant; the uncontrolled reference is what a plant driven by zeros gives, bit for bit."""
    rng = np.random.default_rng(0)
    S = rng.standard_normal((2, 3, 10)) * np.exp(-0.4 * np.arange(10))
    S[:, :, :2] = 0.0
    P = rng.standard_normal((2, 6))
    plant = {'secondary_path': S, 'primary_path': P, 'noise_std': 0.0,
             'disturbance_frequency_hz': 50.0}
    ctl = {'model_taps': 10, 'dither_amplitude': 0.05, 'adapt_after': 500, 'mu': 0.05}
    r = simulate_multichannel(plant, ctl, 3000, seed=2,
                              monitor={'secondary_path': S, 'primary_path': P})
    assert r.y.shape == (3000, 2) and r.u.shape == (3000, 3) and not r.diverged
    np.testing.assert_array_equal(r.monitor, r.y)
    np.testing.assert_array_equal(r.monitor_attenuation_db, r.attenuation_db)
    q = make_plant('fir', **{**plant, 'seed': 2})
    y0 = [q.reset()] + [q.step(np.zeros(3)) for _ in range(2999)]
    np.testing.assert_array_equal(r.y_uncontrolled, np.array(y0))
    assert np.all(r.attenuation_db > 10.0), r.attenuation_db
    with pytest.raises(ValueError, match='not a multichannel plant'):
        simulate_multichannel({'secondary_path': S[0, 0]}, ctl, 100)


@pytest.mark.slow
def test_the_tone_probe_gives_models_that_are_right_at_the_tone():
    """Seed 8, the 8 s of identification (W held): without the probe the models are off by
    more than their own size at 120 Hz and one eigenvalue of Ŝ(ω₀)ᴴS(ω₀) lies beyond 90° (W
    then diverges); with it they are within 10 % and every eigenvalue within 10°."""
    from anc_compose.simulate import make_controller
    from anc_compose.simulate_multichannel import _multichannel_plant

    S = np.load(ROOM / 'room4x4_secondary.npy')
    w0 = 2 * np.pi * PLANT['disturbance_frequency_hz'] * PLANT['dt']
    true = S @ np.exp(-1j * w0 * np.arange(S.shape[2]))

    def identified(probe: float):
        p = _multichannel_plant({**PLANT, 'seed': 8}, 'plant')
        ctl = make_controller('fxlms', {**CONTROLLER, 'tone_probe': probe, 'sensors': 4,
                                        'actuators': 4, 'seed': 9})
        y = p.reset()
        for _ in range(CONTROLLER['adapt_after'] + 2):
            y = p.step(ctl.step(y, x=p.x))
        Sh = ctl.secondary_paths
        model = Sh @ np.exp(-1j * w0 * np.arange(1, Sh.shape[2] + 1))
        angle = np.degrees(np.abs(np.angle(np.linalg.eigvals(model.conj().T @ true))).max())
        return np.linalg.norm(model - true) / np.linalg.norm(true), angle

    err, angle = identified(0.0)
    assert err > 1.0 and angle > 90.0, (err, angle)
    err, angle = identified(CONTROLLER['tone_probe'])
    assert err < 0.1 and angle < 10.0, (err, angle)


def test_the_example_parameter_file_is_the_rows_settings():
    """examples/room/room4x4_host.yaml (the realtime host's room) runs the row's plant and
    controller: the same values, the dither seed the plant seed + 1."""
    import yaml

    doc = yaml.safe_load((ROOM / 'room4x4_host.yaml').read_text())
    plant, ctl = doc['plant']['ros__parameters'], dict(doc['fxlms']['ros__parameters'])
    root = ROOM.parents[1]
    for key, value in PLANT.items():
        got = plant[key]
        if key.endswith('_path'):
            got = str(root / got)
        assert got == value, key
    assert ctl.pop('seed') == plant['seed'] + 1
    assert ctl == CONTROLLER


def test_anc_study_multichannel_writes_the_row(tmp_path):
    """``anc study --multichannel --quick --seeds 2``: the json, the report with the row and
    each seed's label, the zone figure; the row's numbers are the seeds' (mean, counts)."""
    from anc_suite import cli

    out = tmp_path / 'res'
    assert cli.main(['study', '--multichannel', '--quick', '--seeds', '2', '--workers', '2',
                     '--out', str(out)]) == 0
    doc = json.loads((out / 'multichannel.json').read_text())
    assert [r['seed'] for r in doc['per_seed']] == [1, 2] and doc['samples'] == 40000
    row = doc['row']
    assert row['diverged'] == 0 and row['seeds'] == 2
    means = [float(np.mean(r['attenuation_db'])) for r in doc['per_seed']]
    assert row['mean_db'] == pytest.approx(np.mean(means)) and row['mean_db'] > 15.0
    text = (out / 'multichannel.md').read_text()
    assert '`room4x4/fxlms`' in text and 'still improving' in text
    assert (out / 'figures' / 'room4x4_zone.png').stat().st_size > 10_000
