#!/usr/bin/env python3
"""Online-PDC schemes A, B, C on one plant over N seeds, with a PDC setting changed, in-process.

Runs the study's seed jobs (:func:`anc_suite.seeds.run_seed_group`: ``anc_compose.simulate``,
the study's seed rule, divergence and convergence labels) on local processes and prints, per
scheme, the mean attenuation with its 95 % t interval, the diverged and converged counts, and the
paired differences B − A, C − A, B − C over the same seeds (diverged seeds left out).

    python scripts/pdc_seeds.py --set normalized=true --set eta=0.001 [--plant isolator]
        [--seeds 10] [--samples 10000] [--workers 2] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import yaml

from anc_control.stats import mean_ci, paired_difference, verdict
from anc_suite.study import runs as study
from anc_suite.study import seeds


def _jobs(plant: str, pdc: dict, schemes, seeds: int, samples: int) -> list[dict]:
    jobs = []
    for seed in range(seeds):
        runs = []
        for scheme in schemes:
            over = study._overrides(plant, {'pdc': {'tuning': 'online', 'scheme': scheme, **pdc}},
                                    seed)
            over.setdefault('plant', {})['actuation_topic'] = 'pdc/u'
            runs.append({'key': scheme, 'controller': 'pdc', 'overrides': over})
        jobs.append({'plant': plant, 'samples': samples, 'seed': seed, 'runs': runs})
    return jobs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--plant', default='isolator')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='a pdc parameter (YAML value), repeatable')
    ap.add_argument('--schemes', nargs='+', default=['A', 'B', 'C'])
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--samples', type=int, default=10000)
    ap.add_argument('--workers', type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument('--json', default=None)
    args = ap.parse_args(argv)
    pdc = {}
    for item in args.set:
        name, sep, value = item.partition('=')
        if not sep:
            ap.error(f'--set wants NAME=VALUE, got {item!r}')
        value = yaml.safe_load(value)
        if isinstance(value, str):             # YAML 1.1 reads 3e-6 (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        pdc[name] = value
    jobs = _jobs(args.plant, pdc, args.schemes, args.seeds, args.samples)
    with ProcessPoolExecutor(max_workers=args.workers) as ex:
        items = [i for group in ex.map(seeds.run_seed_group, jobs) for i in group]
    per = {}
    for it in items:
        per.setdefault(it['key'], {})[it['seed']] = it['metrics']

    def att(scheme):
        return [math.nan if per[scheme][s]['diverged'] else per[scheme][s]['attenuation_db']
                for s in range(args.seeds)]

    out = {'plant': args.plant, 'pdc': pdc, 'seeds': args.seeds, 'samples': args.samples,
           'command': 'python scripts/pdc_seeds.py ' + ' '.join(sys.argv[1:] if argv is None else argv),
           'schemes': {}, 'pairs': []}
    print(f'{args.plant}, pdc {pdc}, {args.seeds} seeds x {args.samples} samples')
    for s in args.schemes:
        finite = [v for v in att(s) if math.isfinite(v)]
        mean, ci = mean_ci(finite) if finite else (math.nan, [math.nan, math.nan])
        ms = per[s].values()
        row = {'attenuation_db_mean': mean, 'attenuation_db_ci95': ci,
               'diverged': sum(m['diverged'] for m in ms), 'converged': sum(m['converged'] for m in ms),
               'floor_db_expected': per[s][0]['floor_db_expected']}
        out['schemes'][s] = row
        print(f'  {s}: {mean:6.2f} dB [{ci[0]:.2f}, {ci[1]:.2f}]  diverged {row["diverged"]}/{args.seeds}'
              f'  converged {row["converged"]}/{args.seeds}'
              f'  expected floor {row["floor_db_expected"]:.1f} dB')
    for a, b in (('B', 'A'), ('C', 'A'), ('B', 'C')):
        if a in per and b in per:
            d = paired_difference(att(a), att(b))
            d.update(a=a, b=b, verdict=verdict(d['ci95']))
            out['pairs'].append(d)
            print(f'  {a} - {b}: {d["mean_db"]:+.2f} dB [{d["ci95"][0]:.2f}, {d["ci95"][1]:.2f}] '
                  f'over {d["seeds"]} seeds')
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
