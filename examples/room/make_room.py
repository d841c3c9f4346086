"""Generate the example room paths (examples/room/*.npy) with pyroomacoustics.

A small furnished room (image-source model; one material per surface from pyroomacoustics'
measured absorption tables, frequency-dependent in octave bands from 125 Hz, air absorption), a
noise source in a corner, a secondary loudspeaker near the error microphone. pyroomacoustics'
default DC-removal high-pass (``rir_hpf_enable``) is switched off: it runs zero-phase
(``sosfiltfilt``) and so puts a slow negative baseline *before* the direct sound, a non-causal
artefact that a secondary path must not have. In its place, causal high-passes model the
sources' low-frequency roll-off (a closed room's image sum has a large gain near DC): the
secondary loudspeaker a 2nd-order Butterworth at ``SPEAKER_HPF_HZ``, the noise source one at
``NOISE_HPF_HZ``. The impulse responses are computed at
``FS_SIM``, resampled to the control rate ``FS`` (scipy.signal.resample_poly: its anti-alias
filter), put on a causal time base and truncated to ``TAPS`` samples:

* ``secondary.npy`` — u → y: the secondary speaker to the error microphone, with one sample of
  converter delay in front (h(0) = 0: u(k) first reaches y(k+1)), so h(j) = the room's response at
  t = (j − 1)/FS;
* ``primary.npy`` — w → d: the noise source to the error microphone, on the same time base
  (no converter delay: it is a disturbance, not an actuation).

Only this script needs pyroomacoustics (``pip install pyroomacoustics``); the suite and its tests
load the committed .npy files. Run it from the repository root::

    python examples/room/make_room.py            # rewrites examples/room/*.npy and provenance.json
    python examples/room/make_room.py --fs 16000 --out /tmp/room16k    # the room at 16 kHz

``--fs`` (a divisor of ``FS_SIM``) sets the control rate (the paths keep 0.2 s: ``TAPS`` at
2 kHz, 3200 samples at 16 kHz), ``--out`` another directory for the files.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyroomacoustics as pra
from scipy.signal import butter, resample_poly, sosfilt

HERE = Path(__file__).resolve().parent

FS_SIM = 16000          # Hz, the image-source simulation
FS = 2000               # Hz, the control rate of the shipped paths
TAPS = 400              # samples at FS kept (0.2 s)
ROOM = [4.0, 3.0, 2.5]  # m, shoebox
MAX_ORDER = 30          # image-source reflection order
SPEAKER_HPF_HZ = 60.0   # the secondary loudspeaker's roll-off (2nd order)
NOISE_HPF_HZ = 20.0     # the noise source's roll-off (2nd order)
MATERIALS = {'east': 'plasterboard', 'west': 'plasterboard', 'north': 'brickwork',
             'south': 'glass_window', 'floor': 'carpet_cotton',
             'ceiling': 'ceiling_fibre_absorber'}
SOURCE_NOISE = [3.6, 2.6, 0.4]      # m: the noise source (a machine in a corner)
SOURCE_SPEAKER = [1.5, 1.2, 1.1]    # m: the secondary loudspeaker
MIC = [1.5, 1.55, 1.1]              # m: the error microphone, 0.35 m in front of the speaker


def _room() -> pra.ShoeBox:
    pra.constants.set('rir_hpf_enable', False)
    room = pra.ShoeBox(ROOM, fs=FS_SIM, materials=pra.make_materials(**MATERIALS),
                       max_order=MAX_ORDER, air_absorption=True, ray_tracing=False)
    room.add_source(SOURCE_SPEAKER)
    room.add_source(SOURCE_NOISE)
    room.add_microphone(MIC)
    room.compute_rir()
    return room


def _at_control_rate(rir: np.ndarray, offset: int, hpf_hz: float, fs: int = FS) -> np.ndarray:
    """Drop pyroomacoustics' fractional-delay offset (``offset`` samples at FS_SIM, t = 0 is then
    the source's emission), apply the source's causal roll-off, resample to FS (scaled by
    FS_SIM/FS so that the response describes the same continuous system at the new rate); the
    whole response (truncate it to TAPS)."""
    h = np.asarray(rir, dtype=np.float64)[offset:]
    h = sosfilt(butter(2, hpf_hz, 'highpass', fs=FS_SIM, output='sos'), h)
    if fs == FS_SIM:
        return h
    return resample_poly(h, 1, FS_SIM // fs) * (FS_SIM / fs)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--fs', type=int, default=FS, help=f'control rate, Hz (default {FS})')
    ap.add_argument('--out', type=Path, default=HERE, help='directory of the files')
    a = ap.parse_args(argv)
    if a.fs <= 0 or FS_SIM % a.fs:
        ap.error(f'--fs must divide the simulation rate {FS_SIM} Hz')
    fs, out = a.fs, a.out
    out.mkdir(parents=True, exist_ok=True)
    taps = TAPS * fs // FS
    room = _room()
    offset = pra.constants.get('frac_delay_length') // 2
    h_speaker = _at_control_rate(room.rir[0][0], offset, SPEAKER_HPF_HZ, fs)
    h_noise = _at_control_rate(room.rir[0][1], offset, NOISE_HPF_HZ, fs)
    secondary = np.concatenate([[0.0], h_speaker[:taps - 1]])     # one sample of converter delay
    np.save(out / 'secondary.npy', secondary)
    np.save(out / 'primary.npy', h_noise[:taps])
    dist = float(np.linalg.norm(np.subtract(SOURCE_SPEAKER, MIC)))
    rt60 = room.measure_rt60()
    provenance = {
        'generator': 'examples/room/make_room.py',
        'pyroomacoustics': pra.__version__, 'numpy': np.__version__,
        'model': 'ShoeBox image-source model, octave-band materials, air absorption, no ray tracing',
        'room_m': ROOM, 'max_order': MAX_ORDER, 'materials': MATERIALS,
        'absorption_coeffs': {n: pra.Material(n).absorption_coeffs
                              for n in sorted(set(MATERIALS.values()))},
        'absorption_bands_hz': [125 * 2 ** i for i in range(7)],
        'rir_hpf_enable': False,
        'source_noise_m': SOURCE_NOISE, 'source_speaker_m': SOURCE_SPEAKER, 'mic_m': MIC,
        'speaker_to_mic_m': round(dist, 3), 'fs_simulation_hz': FS_SIM, 'fs_hz': fs,
        'taps': taps, 'speaker_hpf_hz': SPEAKER_HPF_HZ, 'noise_hpf_hz': NOISE_HPF_HZ,
        'energy_kept_secondary_primary': [
            round(float(np.sum(h[:taps] ** 2) / np.sum(h ** 2)), 4) for h in (h_speaker, h_noise)],
        'rt60_s_speaker_noise': [round(float(v), 3) for v in rt60[0]],
        'secondary': 'secondary.npy: u -> y, h(0) = 0 (one sample of converter delay)',
        'primary': 'primary.npy: w -> d (no converter delay)',
    }
    (out / 'provenance.json').write_text(json.dumps(provenance, indent=2) + '\n')
    print(json.dumps(provenance, indent=2))


if __name__ == '__main__':
    main()
