"""The shipped duct FxLMS (``config/duct.yaml``'s ``fxlms`` section) on a FIR plant built here,
from numpy arrays: its secondary path's polarity flips half-way (issue "Robust adaptation").

    python scripts/fir_flip.py --seeds 5                       # unsupervised
    python scripts/fir_flip.py --seeds 5 --supervised          # supervisor: true (carry)
    python scripts/fir_flip.py --seeds 5 --resonance-hz 600 --bandwidth-hz 80
    python scripts/fir_flip.py --seeds 5 --set tone_track=true  # a change of the section
    python scripts/fir_flip.py --seeds 5 --at start             # the first half, from rest

The plant: 3 kHz, a 4-sample dead time, then a speaker-like resonance (a decaying sine at
``--resonance-hz`` with bandwidth ``--bandwidth-hz``, 64 taps) scaled to gain 0.3 at the tone;
the primary path 8 samples of delay and an exponential decay (gain 0.47 at the tone); a 150 Hz
tone with its tachometer reference; sensor noise 0.002. The flip is applied at the plant's input
(the speaker's leads reversed: the plant gets −u from sample N/2 on, the controller is told the
u it sent). Seed i shifts the plant's seed and the FxLMS's own dither seed by i − 1. dB = the
uncontrolled run's rms over the controlled one's, over 0.4 s windows: before the flip and
ending 1.4, 2 and 5 s after it (``--at start``: after the start, the unflipped first half;
``--no-flip``: the path never flips). A diverged run shows as a negative dB, never averaged
away. ``--set name=value`` (YAML values, repeatable) changes the controller section.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import yaml

from anc_compose.experiment import load_experiment
from anc_compose.registry import CONTROLLERS
from anc_plants import make_plant

FS = 3000.0
TONE_HZ = 150.0


def paths(resonance_hz: float, bandwidth_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """The secondary path (dead time, resonance; gain 0.3 at the tone) and the primary path."""
    t = np.arange(64) / FS
    res = np.exp(-2 * math.pi * bandwidth_hz * t) * np.sin(2 * math.pi * resonance_hz * t)
    s = np.concatenate([np.zeros(4), res])
    w = 2 * math.pi * TONE_HZ / FS
    s *= 0.3 / abs(np.sum(s * np.exp(-1j * w * np.arange(s.size))))
    p = np.concatenate([np.zeros(8), 0.15 * np.exp(-np.arange(40) / 10.0)])
    return s, p


def run(section: dict, s: np.ndarray, p: np.ndarray, seed: int, n: int, k0: int | None):
    """y of the controlled run (flip at k0) and of the uncontrolled one; the controller."""
    ys, core = {}, None
    for mode in ('control', 'open'):
        ctrl = CONTROLLERS['fxlms'].make_core(section) if mode == 'control' else None
        core = ctrl or core
        plant = make_plant('fir', secondary_path=s, primary_path=p, dt=1 / FS,
                           disturbance_frequency_hz=TONE_HZ, disturbance_amplitude=1.0,
                           noise_std=0.002, seed=seed)
        y = np.empty(n)
        yk, u_prev = plant.reset(seed), None
        for k in range(n):
            y[k] = yk
            u = 0.0 if ctrl is None else ctrl.step(yk, x=plant.x, u_prev=u_prev)
            sign = -1.0 if k0 is not None and k >= k0 else 1.0
            yk = plant.step(sign * u)
            u_prev = sign * plant.u_applied
        ys[mode] = y
    return ys['control'], ys['open'], core


def _db(y: np.ndarray, y0: np.ndarray, end: int, window: int) -> float:
    """Attenuation over the window ending at ``end`` (−inf once y is not finite)."""
    a, b = y0[end - window:end], y[end - window:end]
    return 20 * math.log10(np.std(a) / np.std(b)) if np.isfinite(b).all() else -math.inf


def parse_set(items, prog: str) -> dict | None:
    """``--set NAME=VALUE`` items as settings of the fxlms core (values read as YAML); None
    after one line on stderr naming the bad item."""
    schema = CONTROLLERS['fxlms'].core_schema()
    changes = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or name not in schema:
            print(f'{prog}: --set wants NAME=VALUE with a parameter of the fxlms core, got '
                  f'{item!r}', file=sys.stderr)
            return None
        changes[name] = yaml.safe_load(value)
    return changes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--samples', type=int, default=30000, help='the flip at half of them')
    ap.add_argument('--supervised', action='store_true', help='supervisor: true')
    ap.add_argument('--restart', default='carry', choices=('carry', 'zero'))
    ap.add_argument('--resonance-hz', type=float, default=180.0)
    ap.add_argument('--bandwidth-hz', type=float, default=30.0)
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='change the controller section (YAML value), repeatable')
    ap.add_argument('--at', default='flip', choices=('flip', 'start'),
                    help='the "after" windows end that long after the flip or the start')
    ap.add_argument('--no-flip', action='store_true', help='the path never flips')
    args = ap.parse_args(argv)
    changes = parse_set(args.set, 'fir_flip')
    if changes is None:
        return 2
    window = int(0.4 * FS)
    if args.seeds < 1 or args.samples < 2 * int(5.0 * FS) or not 0 < args.resonance_hz < FS / 2:
        print(f'fir_flip: --seeds >= 1, --samples >= {2 * int(5.0 * FS)} and a resonance below '
              f'{FS / 2:g} Hz', file=sys.stderr)
        return 2
    n, k0 = args.samples, args.samples // 2
    s, p = paths(args.resonance_hz, args.bandwidth_hz)
    schema = CONTROLLERS['fxlms'].core_schema()
    base = {k: v for k, v in load_experiment('duct')['fxlms'].items() if k in schema}
    base.update(changes)
    t0 = 0 if args.at == 'start' else k0
    print(f'| seed | before | 1.4 s after {args.at} | 2 s | 5 s | supervisor trips | '
          f'tone jumps |')
    print('|---|---|---|---|---|---|---|')
    for i in range(1, args.seeds + 1):
        section = dict(base, seed=int(base.get('seed', 0)) + i - 1)
        if args.supervised:
            section.update(supervisor=True, supervisor_restart=args.restart)
        y, y0, core = run(section, s, p, i, n, None if args.no_flip else k0)
        after = [_db(y, y0, t0 + int(t * FS), window) for t in (1.4, 2.0, 5.0)]
        diag = core.diagnostics()
        trips = diag.get('supervisor_trips', '—')
        jumps = diag.get('tone_track_jumps', '—')
        print(f'| {i} | {_db(y, y0, k0, window):.1f} | ' + ' | '.join(f'{v:.1f}' for v in after)
              + f' | {trips} | {jumps} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
