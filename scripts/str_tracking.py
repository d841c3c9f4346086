"""The STR's tracking after a scenario's change, per seed: attenuation before the change and at
the end of the segment after it, as the scenario study measures them (anc_suite.study).

    python scripts/str_tracking.py --plant magnetostrictive --scenario drift --seeds 5 \
        --set tracking=constant_trace --set trace=100

Each seed s (0-based) offsets the plant's and the dither's seeds together by s, as
``anc study --seeds`` does; the run starts from the configuration file's state, reaches the
scenario's onset (config/scenarios.yaml) and runs its after-segment. ``--set KEY=VALUE`` sets an
STR parameter on top of the scenario study's own (reset_threshold 25). Prints one line per seed
and the mean change (dB after − dB before) with its 95 % confidence interval; ``--paired`` runs
the study's own STR on the same seeds too and gives the paired difference of dB after (the
--set STR minus the study's) with its 95 % confidence interval.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


def _value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def run_seed(plant: str, scenario: str, seed: int, settings: dict, paired: bool = False) -> dict:
    from anc_compose.simulate import Lockstep, resolve_config
    from anc_suite.study.runs import _overrides
    from anc_suite.study.scenario_study import _lengths, _study_sections, seed_metrics, window_of

    k0, n, dt = _lengths(plant, False)
    onset = k0 * dt
    first = max(0, k0 - int(round(0.1 * k0)))
    ys = {}
    for kind in ('none', 'str', 'base') if paired else ('none', 'str'):
        sections = ({} if kind == 'none' else
                    {'str': {**_study_sections('str'), **(settings if kind == 'str' else {})}})
        over = _overrides(plant, sections, seed)
        over.setdefault('plant', {})['scenario_onset_s'] = onset
        ctrl = 'none' if kind == 'none' else 'str'
        run = Lockstep(resolve_config({'experiment': plant, 'controller': ctrl, 'samples': n,
                                       **over}))
        run.advance(k0 - 2)
        run.plant.select_scenario(scenario, onset)
        run.advance(n)
        finite = bool(np.isfinite(run.y).all() and np.isfinite(run.u).all())
        ys[kind] = (run.y[first:].copy(), finite)
        if kind == 'str':
            diag = run.ctrl.diagnostics() if hasattr(run.ctrl, 'diagnostics') else {}
    m = seed_metrics(ys['none'][0], ys['str'][0], ys['str'][1], k0 - first, window_of(plant, n), dt)
    m['change_resets'] = diag.get('change_resets')
    if paired:
        b = seed_metrics(ys['none'][0], ys['base'][0], ys['base'][1], k0 - first,
                         window_of(plant, n), dt)
        m['base'] = b
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--plant', default='magnetostrictive')
    ap.add_argument('--scenario', default='drift')
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE')
    ap.add_argument('--paired', action='store_true',
                    help="also the study's own STR on the same seeds: the paired difference")
    args = ap.parse_args(argv)
    settings = {}
    for item in args.set:
        if '=' not in item:
            print(f'--set takes KEY=VALUE, got {item!r}', file=sys.stderr)
            return 2
        key, val = item.split('=', 1)
        settings[key] = _value(val)
    from anc_control.blas import single_blas_thread
    from anc_control.stats import mean_ci

    deltas, pairs = [], []
    print(f'{args.plant} {args.scenario} STR {settings or "(study settings)"}')
    print('seed  dB before  dB after  after-before  diverged  change_resets'
          + ('  | study STR: before  after  diverged' if args.paired else ''))
    with single_blas_thread():
        for s in range(args.seeds):
            try:
                m = run_seed(args.plant, args.scenario, s, settings, args.paired)
            except ValueError as exc:
                print(f'error: {exc}', file=sys.stderr)
                return 2
            d = m['db_after'] - m['db_before']
            if not m['diverged'] and math.isfinite(d):
                deltas.append(d)
            line = (f'{s:4d}  {m["db_before"]:9.2f}  {m["db_after"]:8.2f}  {d:12.2f}  '
                    f'{str(m["diverged"]):8s}  {m["change_resets"]!s:13s}')
            if args.paired:
                b = m['base']
                line += f'  | {b["db_before"]:17.2f}  {b["db_after"]:5.2f}  {b["diverged"]}'
                if not (m['diverged'] or b['diverged']):
                    pairs.append(m['db_after'] - b['db_after'])
            print(line)
    mean, ci = mean_ci(deltas)
    print(f'mean after-before {mean:.2f} dB, 95 % CI [{ci[0]:.2f}, {ci[1]:.2f}] '
          f'over {len(deltas)} of {args.seeds} seeds (diverged: {args.seeds - len(deltas)})')
    if args.paired:
        mean, ci = mean_ci(pairs)
        print(f'paired dB after (--set STR - study STR) {mean:.2f} dB, 95 % CI '
              f'[{ci[0]:.2f}, {ci[1]:.2f}] over {len(pairs)} seeds neither diverged in')
    return 0


if __name__ == '__main__':
    sys.exit(main())
