"""The example room paths (examples/room, generated with pyroomacoustics by make_room.py) as a
``fir`` plant: the files and their provenance, and the STR and the PDC on them."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from anc_compose.simulate import simulate
from anc_plants import make_plant

ROOM = Path(__file__).resolve().parents[1] / 'examples' / 'room'

#: the room at its 120 Hz tone (a mode: |P| ≈ 4 there, d ≈ 2.8 rms); microphone noise 0.005
#: (floor ≈ 55 dB); u limits ±5
PLANT = {'plant': 'fir', 'secondary_path': str(ROOM / 'secondary.npy'),
         'primary_path': str(ROOM / 'primary.npy'), 'dt': 1 / 2000,
         'disturbance_frequency_hz': 120.0, 'disturbance_amplitude': 1.0, 'noise_std': 0.005,
         'u_min': -5.0, 'u_max': 5.0}


def _attenuation(controller: str, seed: int, samples: int, settings: dict,
                 dither: dict | None = None) -> float:
    cfg = {'plant': {**PLANT, 'seed': seed}, 'controller': controller, 'samples': samples,
           controller: settings}
    if dither is not None:
        cfg['dither'] = dither
    return simulate(cfg).metrics['attenuation_db']


def test_the_files_match_their_provenance():
    prov = json.loads((ROOM / 'provenance.json').read_text())
    h = np.load(ROOM / 'secondary.npy')
    hp = np.load(ROOM / 'primary.npy')
    assert prov['fs_hz'] == 2000 and h.size == hp.size == prov['taps']
    assert prov['pyroomacoustics'] and set(prov['materials']) == {
        'east', 'west', 'north', 'south', 'floor', 'ceiling'}
    assert h[0] == 0.0                      # the converter's sample: strictly proper
    # the direct sound of the speaker 0.35 m away: 1 + 0.35/343·2000 ≈ 3.0 samples
    assert int(np.argmax(np.abs(h))) == 3
    assert np.all(np.abs(h[1:3]) < 0.1 * np.abs(h[3]))
    q = make_plant('fir', **{k: v for k, v in PLANT.items() if k != 'plant'})
    assert abs(q.frequency_response(120.0)[0]) > 1.0


@pytest.mark.parametrize('seed', [1, pytest.param(2, marks=pytest.mark.slow)])
def test_str_with_delay_3_on_the_room(seed):
    """The room's dead time is 3 samples (converter + 1 ms of air), so ``delay: 3``; n = m = 20
    (the 400-tap room at its tone). Measured (6000 samples): 30.0, 30.5 dB (seeds 1, 2; floor
    55.6 dB); n = m = 10: 18.5, 19.8 dB; delay 1: −14.3 dB (b₁ ≈ 0: the β₁ floor saturates u)."""
    str_cfg = {'n': 20, 'm': 20, 'estimator': 'rls', 'beta1_min': 0.01, 'u_min': -5.0,
               'u_max': 5.0}
    att3 = _attenuation('str', seed, 6000, {**str_cfg, 'delay': 3})
    att1 = _attenuation('str', seed, 6000, {**str_cfg, 'delay': 1})
    assert att3 >= 25.0, att3
    assert att1 <= att3 - 20.0, (att1, att3)


@pytest.mark.parametrize('seed', [1, pytest.param(2, marks=pytest.mark.slow)])
def test_pdc_online_b_on_the_room(seed):
    """PDC online, scheme B, n = m = 20, ℓ = 40, prewhitened RLS, FxLMS η = 3e-7 held by the
    adaptation gate (30°) while the dither-identified model still turns, dither U(±0.1) (dither
    floor 24.4 dB), from rest. Measured, 12,000 samples: 21.3, 19.3 dB (seeds 1, 2); without
    the gate seed 1 gives −0.9 dB, and η = 1e-6 with the gate −14.3 dB (it amplifies)."""
    pdc = {'n': 20, 'm': 20, 'fir_length': 40, 'tuning': 'online', 'scheme': 'B', 'eta': 3e-7,
           'adapt_gate_deg': 30.0, 'delta': 1e4, 'regressor': 'prewhitened', 'u_min': -5.0,
           'u_max': 5.0}
    att = _attenuation('pdc', seed, 12000, pdc, dither={'amplitude': 0.1})
    assert att >= 8.0, att
