"""Generate the 4 speakers × 4 microphones room (examples/room/room4x4_*.npy) with pyroomacoustics.

The room, its materials, the noise source and the processing of every impulse response are
those of ``make_room.py`` (image sources at 16 kHz, the sources' causal high-passes, resampled to
2 kHz); the layout is a listening zone: four error microphones on a 0.4 m square at head height
in the middle of the room, four secondary loudspeakers on a 1.2 m square around them, and a
grid of 5 × 5 monitor microphones over 1 m × 1 m in the same plane (the zone of quiet is the
attenuation there while the controller minimises it at the error microphones). Written:

* ``room4x4_secondary.npy`` — S (4, 4, TAPS): speaker k → error mic m, with one sample of
  converter delay in front (S[:, :, 0] = 0);
* ``room4x4_primary.npy`` — P (4, TAPS): the noise source → error mic m;
* ``room4x4_grid_secondary.npy`` (25, 4, TAPS) and ``room4x4_grid_primary.npy`` (25, TAPS):
  the same for the monitor microphones (row-major over the grid, x fastest);
* ``room4x4_provenance.json`` — the geometry, the versions, the truncation and the energy kept.

TAPS = 256 samples (0.128 s, the direct sound and the early reflections; the energy kept per
path is in the provenance): the files stay small (≈ 0.3 MB together) and a tone's steady state
is reached within the run. Run from the repository root (``pip install pyroomacoustics``)::

    python examples/room/make_room_4x4.py
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyroomacoustics as pra

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import make_room  # noqa: E402  (the single-microphone room: its room, materials, processing)

FS, FS_SIM, ROOM, MAX_ORDER = make_room.FS, make_room.FS_SIM, make_room.ROOM, make_room.MAX_ORDER
MATERIALS, SOURCE_NOISE = make_room.MATERIALS, make_room.SOURCE_NOISE
SPEAKER_HPF_HZ, NOISE_HPF_HZ = make_room.SPEAKER_HPF_HZ, make_room.NOISE_HPF_HZ
_at_control_rate = make_room._at_control_rate

TAPS = 256
HEIGHT = 1.1
CENTRE = (1.9, 1.4)
ERROR_MICS = [[CENTRE[0] + dx, CENTRE[1] + dy, HEIGHT] for dx in (-0.2, 0.2) for dy in (-0.2, 0.2)]
SPEAKERS = [[CENTRE[0] + dx, CENTRE[1] + dy, HEIGHT] for dx in (-0.6, 0.6) for dy in (-0.6, 0.6)]
GRID_X = [CENTRE[0] + v for v in np.linspace(-0.5, 0.5, 5)]
GRID_Y = [CENTRE[1] + v for v in np.linspace(-0.5, 0.5, 5)]
GRID = [[float(x), float(y), HEIGHT] for y in GRID_Y for x in GRID_X]


def main() -> None:
    pra.constants.set('rir_hpf_enable', False)
    room = pra.ShoeBox(ROOM, fs=FS_SIM, materials=pra.make_materials(**MATERIALS),
                       max_order=MAX_ORDER, air_absorption=True, ray_tracing=False)
    for s in SPEAKERS:
        room.add_source(s)
    room.add_source(SOURCE_NOISE)
    mics = ERROR_MICS + GRID
    room.add_microphone_array(np.array(mics).T)
    room.compute_rir()
    offset = pra.constants.get('frac_delay_length') // 2
    n_mic = len(mics)
    sec = np.zeros((n_mic, len(SPEAKERS), TAPS))
    pri = np.zeros((n_mic, TAPS))
    kept_s, kept_p = [], []
    for m in range(n_mic):
        for k in range(len(SPEAKERS)):
            h = _at_control_rate(room.rir[m][k], offset, SPEAKER_HPF_HZ)
            sec[m, k, 1:] = h[:TAPS - 1]            # one sample of converter delay
            kept_s.append(float(np.sum(h[:TAPS - 1] ** 2) / np.sum(h ** 2)))
        h = _at_control_rate(room.rir[m][len(SPEAKERS)], offset, NOISE_HPF_HZ)
        pri[m] = h[:TAPS]
        kept_p.append(float(np.sum(h[:TAPS] ** 2) / np.sum(h ** 2)))
    ne = len(ERROR_MICS)
    np.save(HERE / 'room4x4_secondary.npy', sec[:ne])
    np.save(HERE / 'room4x4_primary.npy', pri[:ne])
    np.save(HERE / 'room4x4_grid_secondary.npy', sec[ne:])
    np.save(HERE / 'room4x4_grid_primary.npy', pri[ne:])
    provenance = {
        'generator': 'examples/room/make_room_4x4.py (room, materials, processing: make_room.py)',
        'pyroomacoustics': pra.__version__, 'numpy': np.__version__,
        'room_m': ROOM, 'max_order': MAX_ORDER, 'materials': MATERIALS,
        'source_noise_m': SOURCE_NOISE, 'speakers_m': SPEAKERS, 'error_mics_m': ERROR_MICS,
        'grid_mics_m': GRID, 'grid_shape': [len(GRID_Y), len(GRID_X)],
        'fs_simulation_hz': FS_SIM, 'fs_hz': FS, 'taps': TAPS,
        'speaker_hpf_hz': SPEAKER_HPF_HZ, 'noise_hpf_hz': NOISE_HPF_HZ,
        'energy_kept_secondary_min_mean': [round(min(kept_s), 4), round(float(np.mean(kept_s)), 4)],
        'energy_kept_primary_min_mean': [round(min(kept_p), 4), round(float(np.mean(kept_p)), 4)],
        'truncation': f'each response cut to its first {TAPS} samples at {FS} Hz (no window)',
        'secondary': 'room4x4_secondary.npy: (M=4, K=4, L): speaker k -> error mic m, S[:, :, 0] = 0',
        'primary': 'room4x4_primary.npy: (M=4, L): noise source -> error mic m',
        'grid': 'room4x4_grid_*.npy: the same for the 25 monitor mics (row-major, x fastest)',
    }
    (HERE / 'room4x4_provenance.json').write_text(json.dumps(provenance, indent=2) + '\n')
    print(json.dumps({k: provenance[k] for k in ('energy_kept_secondary_min_mean',
                                                  'energy_kept_primary_min_mean')}))


if __name__ == '__main__':
    main()
