"""The duct's feedforward FxLMS (or another controller of the duct's file) after its secondary
path flips (scenario secondary-change), with and without the supervisor, per seed (the study's
seed rule: plant and dither seeds together):

    python scripts/fxlms_supervisor.py --seeds 5 --onset 5000 --after 4200
        [--controller fxlms|pdc|imc] [--restart carry|zero]

Each run starts from rest (the configuration file's FxLMS, online models), converges for
``--onset`` samples, then the speaker's polarity flips; printed: the attenuation (dB against the
run's uncontrolled twin) over the last 0.4 s before the flip and over the last 0.4 s of the run,
and the supervisor's trips and restarts.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from anc_compose.registry import CONTROLLERS


def _db(r, a: int, b: int) -> float:
    return 20.0 * math.log10(float(np.sqrt(np.mean(r.y_uncontrolled[a:b] ** 2))
                                   / np.sqrt(np.mean(r.y[a:b] ** 2))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--onset', type=int, default=5000, help='samples before the flip')
    ap.add_argument('--after', type=int, default=4200, help='samples after the flip')
    ap.add_argument('--scenario', default='secondary-change')
    ap.add_argument('--controller', default='fxlms',
                    choices=tuple(n for n, c in CONTROLLERS.items() if c.dither),
                    help='a controller of the registry with a dithered path model')
    ap.add_argument('--restart', default='carry', choices=('carry', 'zero'),
                    help="the supervisor's restart (supervisor_restart)")
    args = ap.parse_args(argv)
    if args.onset < 1200 or args.after < 1200:
        print('--onset and --after must be at least 1200 samples (the 0.4 s windows)',
              file=sys.stderr)
        return 2
    from anc_compose.simulate import simulate
    from anc_suite.study.runs import _overrides

    dt = 1.0 / 3000.0
    k0, n = args.onset, args.onset + args.after
    ctrl = args.controller
    print(f'duct {ctrl} {args.scenario} at sample {k0}, {n} samples; dB over 1200 samples; '
          f'supervisor_restart {args.restart}')
    print('seed  alone: before  end    | supervised: before  end   trips  restarts  carried')
    for seed in range(1, args.seeds + 1):
        line = f'{seed:4d}'
        for sup in (False, True):
            # the study's seed rule: the plant's seed (1 in the file) and the FxLMS's own dither
            # seed shifted together by seed - 1
            over = _overrides('duct', {ctrl: {'supervisor': sup,
                                              'supervisor_restart': args.restart},
                                       'plant': {'scenario': args.scenario,
                                                 'scenario_onset_s': k0 * dt}}, seed - 1)
            r = simulate({'experiment': 'duct', 'controller': ctrl, 'samples': n, **over})
            line += f'  {_db(r, k0 - 1200, k0):13.1f}  {_db(r, n - 1200, n):5.1f}'
            if sup:
                d = r.diagnostics
                line += (f'  {d["supervisor_trips"]:5d}  {d["supervisor_restarts"]:8d}'
                         f'  {d["supervisor_carried"]:7d}')
            else:
                line += '  |'
        print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
