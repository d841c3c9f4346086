"""The d-step STR on the example room at a sound card's rate, in lockstep (``simulate``), with the
card's buffering added to the room's secondary path as dead time (issue "Compiled kernels":
the room through the simulated card at 16 kHz).

    python examples/room/make_room.py --fs 16000 --out /tmp/room16k   # needs pyroomacoustics
    python scripts/str_card_rate.py /tmp/room16k --seeds 4 --extra 0 8 16 32

The plant: the room's ``secondary.npy`` (its own dead time: one converter sample and the air,
17 samples at 16 kHz) with ``--extra`` samples more in front (a card's period: 32 frames at
16 kHz is what JACK adds), ``primary.npy`` for a 120 Hz tone, sensor noise 0.005, u within ±5,
from rest. The STR (RLS, ``--n``, ``--m``) runs with ``delay`` = the whole dead time. Seed i is
the plant's seed; dB = the run's attenuation (the uncontrolled run's rms over the controlled
one's, over the run's tail). A diverged or amplifying run shows as a negative dB.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from anc_compose.simulate import simulate


def _dead_time(h: np.ndarray) -> int:
    """Samples before the path's largest tap (its direct sound)."""
    return int(np.argmax(np.abs(h)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('room', type=Path, help='directory with secondary.npy, primary.npy, '
                                            'provenance.json (make_room.py --out)')
    ap.add_argument('--seeds', type=int, default=4)
    ap.add_argument('--extra', type=int, nargs='+', default=[0, 8, 16, 32],
                    help='samples of dead time added in front of the secondary path')
    ap.add_argument('--n', type=int, default=40)
    ap.add_argument('--m', type=int, default=40)
    ap.add_argument('--seconds', type=float, default=3.0)
    a = ap.parse_args(argv)
    try:
        prov = json.loads((a.room / 'provenance.json').read_text())
        h = np.load(a.room / 'secondary.npy')
        primary = a.room / 'primary.npy'
        fs = float(prov['fs_hz'])
    except (OSError, ValueError, KeyError) as exc:
        print(f'str_card_rate: {a.room}: not a room of make_room.py ({exc})', file=sys.stderr)
        return 1
    out = Path('/tmp') / f'str_card_rate_{fs:.0f}'
    out.mkdir(exist_ok=True)
    print(f'room {a.room} at {fs:g} Hz, {h.size} taps, dead time {_dead_time(h)}; '
          f'STR n = {a.n}, m = {a.m}; {a.seconds:g} s from rest')
    for extra in a.extra:
        path = out / f'secondary_plus_{extra}.npy'
        np.save(path, np.concatenate([np.zeros(extra), h[:h.size - extra] if extra else h]))
        delay = _dead_time(h) + extra
        plant = {'plant': 'fir', 'secondary_path': str(path), 'primary_path': str(primary),
                 'dt': 1.0 / fs, 'disturbance_frequency_hz': 120.0, 'disturbance_amplitude': 1.0,
                 'noise_std': 0.005, 'u_min': -5.0, 'u_max': 5.0}
        str_cfg = {'n': a.n, 'm': a.m, 'delay': delay, 'estimator': 'rls', 'beta1_min': 0.01,
                   'u_min': -5.0, 'u_max': 5.0}
        dbs = [simulate({'plant': {**plant, 'seed': seed}, 'controller': 'str',
                         'samples': int(a.seconds * fs), 'str': str_cfg}).metrics['attenuation_db']
               for seed in range(1, a.seeds + 1)]
        print(f'  +{extra:3d} samples (delay {delay:3d}): ' + ', '.join(f'{v:.1f}' for v in dbs)
              + ' dB', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
