#!/usr/bin/env python3
"""The 4 speakers × 4 microphones room (examples/room/room4x4_*.npy) under the multichannel FxLMS
with online path models, over N seeds (plant and dither seeds varied together), in-process: the
settings and the seed run of :mod:`anc_suite.study.multichannel` (``anc study --multichannel``
writes the same as a report), any length, printed.

Prints per seed the attenuation at each error microphone and over all four and the study's
label (an equivalence test on the trend over the second half), then the mean over
the seeds that did not diverge with its 95 % t interval, the diverged count, and the zone of
quiet: the mean attenuation at the 5 × 5 monitor microphones (a 1 m × 1 m grid in the plane of
the error microphones) as a table; ``--figure FILE`` draws it with the error microphones and
the speakers marked.

    python scripts/room4x4_seeds.py [--seeds 10] [--samples 40000] [--workers 2]
        [--figure docs/figures/room4x4_zone.png] [--json FILE]
    python scripts/room4x4_seeds.py --step-cost 4 8     # CPU per sample of the controller core
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from anc_suite.study.multichannel import CONTROLLER, room_row, zone_figure
from anc_suite.study.multichannel import run_seed as _run_seed


def run_seed(seed: int, samples: int) -> dict:
    return _run_seed({'seed': seed, 'samples': samples})


def _figure(path: str, grid_db: np.ndarray, samples: int, seeds: int) -> None:
    zone_figure(path, grid_db, samples, seeds, f'python scripts/room4x4_seeds.py --samples {samples}')


def step_cost(channels: int, steps: int = 4000) -> float:
    """CPU µs per sample of the controller core (the room's settings) on a ``channels`` ×
    ``channels`` plant with 256-tap random paths, W adapting (process time, one thread)."""
    import time

    from anc_compose.simulate import make_controller
    from anc_control.blas import single_blas_thread

    rng = np.random.default_rng(0)
    y = rng.standard_normal((steps, channels))
    x = np.sin(0.377 * np.arange(steps))
    ctl = make_controller('fxlms', {**CONTROLLER, 'adapt_after': 0, 'tone_probe': 0.0,
                                    'sensors': channels, 'actuators': channels})
    with single_blas_thread():
        t0 = time.process_time()
        for k in range(steps):
            ctl.step(y[k], x=x[k])
        return (time.process_time() - t0) / steps * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--samples', type=int, default=40000)
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--figure', default='')
    ap.add_argument('--json', default='')
    ap.add_argument('--step-cost', type=int, nargs='*', metavar='CHANNELS',
                    help='only time the controller core on CHANNELS × CHANNELS plants')
    args = ap.parse_args(argv)
    if args.step_cost is not None:
        for c in args.step_cost or [4, 8]:
            if c < 1:
                print('error: --step-cost channels must be >= 1', file=sys.stderr)
                return 2
            print(f'{c} x {c}: {step_cost(c):.0f} µs of CPU per sample (255-tap path models, '
                  f'{c * c} of them)')
        return 0
    if args.seeds < 1 or args.samples < 10 or args.workers < 1:
        print('error: --seeds and --workers must be >= 1, --samples >= 10', file=sys.stderr)
        return 2
    seeds = list(range(1, args.seeds + 1))
    with ProcessPoolExecutor(args.workers) as pool:
        out = list(pool.map(run_seed, seeds, [args.samples] * len(seeds)))
    print(f'seed  {"  ".join(f"mic{m + 1:d} dB" for m in range(4))}  overall dB  diverged  '
          'label (trend over the second half, 95 % CI)')
    for r in out:
        lo, hi = r['trend_db_ci95']
        print(f'{r["seed"]:4d}  ' + '  '.join(f'{v:8.1f}' for v in r['attenuation_db'])
              + f'  {r["overall_db"]:10.1f}  {str(r["diverged"]):8s}  {r["label"]} '
              f'[{lo:+.1f}, {hi:+.1f}] dB')
    row = room_row(out)
    print(f'diverged: {row["diverged"]} of {len(out)}; converged: {row["converged"]} of {len(out)}')
    if 'mean_db' in row:
        ci = row['mean_db_ci95']
        print(f'mean over the error mics: {row["mean_db"]:.1f} dB, 95 % CI [{ci[0]:.1f}, '
              f'{ci[1]:.1f}] ({len(out) - row["diverged"]} seeds)')
        for j, mic in enumerate(row['mics']):
            print(f'  mic{j + 1}: {mic["db"]:.1f} dB [{mic["ci95"][0]:.1f}, {mic["ci95"][1]:.1f}]')
        co = row['overall_db_ci95']
        print(f'overall (sum of the four powers): {row["overall_db"]:.1f} dB [{co[0]:.1f}, '
              f'{co[1]:.1f}]')
        grid = np.asarray(row['zone_db'])
        print('zone of quiet, mean attenuation (dB) at the 5 × 5 monitor mics '
              '(rows: y ascending; columns: x ascending):')
        for line in grid.reshape(5, 5):
            print('  ' + ' '.join(f'{v:6.1f}' for v in line))
        if args.figure:
            _figure(args.figure, grid, args.samples, len(out) - row['diverged'])
            print(f'figure: {args.figure}')
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=lambda v: (
            None if isinstance(v, float) and not math.isfinite(v) else v)) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
