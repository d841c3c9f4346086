"""The duct experiment's FxLMS (``config/duct.yaml``'s ``fxlms`` section, 20,000 samples) with
and without the tone tracker (``tone_track``, on in the file): attenuation over the final 10 %
per seed and the paired difference's mean with its 95 % confidence interval
(:func:`anc_control.stats.mean_ci`). "off" is the section with ``tone_track: false``.

    python scripts/tone_track_duct.py --seeds 5
    python scripts/tone_track_duct.py --seeds 5 --set tone_track_probe=0.0

Seed s shifts the plant's seed and the FxLMS's own dither seed by s − 1 (as scripts/fir_flip.py
and the feedforward study do). ``--set name=value`` (YAML values, repeatable) changes the
tracked run's section on top of ``tone_track: true``.
"""
from __future__ import annotations

import argparse
import math
import sys

from fir_flip import parse_set  # scripts/ is this script's directory: on sys.path

from anc_compose.experiment import load_experiment
from anc_compose.simulate import simulate
from anc_control.stats import mean_ci


def attenuation(seed: int, changes: dict, samples: int) -> float:
    """Attenuation (dB) of the duct's FxLMS with ``changes`` at seed ``seed``."""
    file = load_experiment('duct')
    plant_seed = int(file['plant'].get('seed', 1)) + seed - 1
    ctrl_seed = int(file['fxlms'].get('seed', 0)) + seed - 1
    res = simulate({'experiment': 'duct', 'controller': 'fxlms', 'samples': samples,
                    'plant': {'seed': plant_seed}, 'fxlms': {'seed': ctrl_seed, **changes}})
    return float(res.metrics['attenuation_db'])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--samples', type=int, default=20000)
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    args = ap.parse_args(argv)
    given = parse_set(args.set, 'tone_track_duct')
    if given is None:
        return 2
    changes: dict = {'tone_track': True, **given}
    print(f'tracked: {changes}')
    print('| seed | off dB | on dB | on − off |')
    print('|---|---|---|---|')
    diffs = []
    for s in range(1, args.seeds + 1):
        off = attenuation(s, {'tone_track': False}, args.samples)
        on = attenuation(s, changes, args.samples)
        diffs.append(on - off)
        print(f'| {s} | {off:.1f} | {on:.1f} | {on - off:+.1f} |', flush=True)
    finite = [d for d in diffs if math.isfinite(d)]
    mean, (lo, hi) = mean_ci(finite)
    print(f'paired difference on − off: {mean:+.2f} dB [{lo:+.2f}, {hi:+.2f}] (95 %, '
          f'{len(finite)} of {len(diffs)} seeds finite)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
