#!/usr/bin/env python3
"""The PDC of one experiment over N independent seeds, from rest, in-process.

Each seed i shifts every seed of the run by i together — the plant's, the dither node's and the
PDC core's own (its internal and offline second dither): the study's seed rule,
:func:`anc_suite.study.runs._overrides` —
the plant starts from rest (``steady_start: false``) with zero weights, and each run goes
through :class:`anc_compose.simulate.Lockstep`. Printed per scheme: every seed's attenuation
over the last 10 % of the run, its trend label, the resets and the model's phase error at the
tone, then the mean with its 95 % t interval over the seeds that did not diverge, the diverged
count, and the paired differences between schemes (diverged seeds left out).

A run is **diverged** when its output is non-finite, when it is not better than uncontrolled over
the tail, when the controller reset (the FIR weights, or the plant model after an overflow)
during the tail (the study's rule, :func:`anc_control.metrics.diverged_reasons`). A run whose
plant model ends more than 90° off at the tone is labelled ``model off`` (counted, averaged, never
converged: :func:`anc_control.metrics.model_off`). Otherwise its trend label is ``converged`` when
the 95 % interval of the running attenuation's trend over the second half lies inside ±1 dB,
``still improving`` / ``falling`` when it lies wholly above / below, else ``undetermined``
(:func:`anc_control.metrics.trend_label`).

    python scripts/tune_pdc.py --plant duct --schemes B --seeds 10 --samples 24000 \\
        --set normalized=true --set eta=0.001 [--dither amplitude=0.5] [--workers 2] [--json F]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor

import yaml

from anc_compose.simulate import Lockstep, resolve_config
from anc_control.metrics import (
    TREND_LABELS,
    diverged_reasons,
    flat_trend,
    model_error_at,
    model_off,
    running_attenuation_db,
    trend_label,
)
from anc_control.stats import mean_ci, paired_difference
from anc_suite.study.runs import SAMPLES as STUDY_SAMPLES
from anc_suite.study.runs import _overrides

#: the attenuation (and the tail that must see no reset) is over this final fraction of a run
TAIL = 0.1
_RESETS = ('fir_resets', 'model_resets', 'rls_resets', 'supervisor_restarts')


def _value(text: str):
    v = yaml.safe_load(text)
    if isinstance(v, str):              # YAML 1.1 reads 3e-6 (no dot) as a string
        try:
            v = float(v)
        except ValueError:
            pass
    return v


def _pairs(items, ap) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep:
            ap.error(f'want NAME=VALUE, got {item!r}')
        out[name] = _value(value)
    return out


def config(plant: str, scheme: str, seed: int, samples: int, pdc: dict, dither: dict,
           steady: bool = False) -> dict:
    """The resolved run of seed offset ``seed``: every seed of the run shifted together."""
    sections = {'plant': {'steady_start': steady, 'actuation_topic': 'pdc/u'},
                'dither': dict(dither),
                'pdc': {'tuning': 'online', 'scheme': scheme, **pdc}}
    return resolve_config({'experiment': plant, 'controller': 'pdc', 'samples': samples,
                           **_overrides(plant, sections, seed)})


def run_one(job: dict) -> dict:
    """One seed: attenuation, trend label, resets in the tail, model error at the tone."""
    cfg = config(job['plant'], job['scheme'], job['seed'], job['samples'], job['pdc'],
                 job['dither'], job.get('steady', False))
    n = cfg['samples']
    loop = Lockstep(cfg)
    ctrl = loop.ctrl
    assert ctrl is not None                  # a PDC run
    tail_start = n - max(1, int(round(TAIL * n)))
    loop.advance(tail_start)
    before = ctrl.diagnostics()
    loop.advance(n)
    res = loop.result(with_reference=True)
    after = res.diagnostics
    plant = loop.plant
    m = res.metrics
    att = float(m['attenuation_db'])
    window = max(int(plant.period_samples) * 4, n // 100, 1)
    centres, db = running_attenuation_db(res.y_uncontrolled, res.y, window)
    trend, (lo, hi) = flat_trend(centres, db, n)
    label = trend_label((lo, hi))
    f = float(plant.params['disturbance_frequency_hz'])
    pdc = cfg['pdc']
    ratio, phase = model_error_at(ctrl.theta_model,
                                  int(pdc['n']), int(pdc['m']),
                                  complex(plant.frequency_response(f)[0]), f, plant.dt)
    tail_resets = {k: int(after.get(k, 0)) - int(before.get(k, 0)) for k in _RESETS}
    reasons = diverged_reasons(res.y_uncontrolled, res.y, res.u, TAIL,
                               resets_in_tail=sum(tail_resets.values()))
    if not reasons and model_off(phase):
        label = 'model off'
    return {'scheme': job['scheme'], 'seed': job['seed'], 'attenuation_db': att,
            'trend_db': trend, 'trend_ci95': [lo, hi], 'label': label,
            'gain_ratio': ratio, 'phase_error_deg': phase, 'tail_resets': tail_resets,
            'resets': {k: int(after.get(k, 0)) for k in _RESETS},
            'guard_refusals': int(after.get('guard_refusals', 0)),
            'hold_samples': int(after.get('adapt_held', 0)),
            'supervisor_trips': int(after.get('supervisor_trips', 0)),
            'diverged': bool(reasons), 'why': reasons}


def summary(rows: list[dict], schemes, seeds: list[int]) -> dict:
    out: dict = {'schemes': {}, 'pairs': []}

    def att(s):
        by = {r['seed']: r for r in rows if r['scheme'] == s}
        return [math.nan if by[i]['diverged'] else by[i]['attenuation_db'] for i in seeds]

    for s in schemes:
        vals = att(s)
        fin = [v for v in vals if math.isfinite(v)]
        mean, ci = mean_ci(fin) if fin else (math.nan, [math.nan, math.nan])
        mine = [r for r in rows if r['scheme'] == s]
        out['schemes'][s] = {
            'attenuation_db_mean': mean, 'attenuation_db_ci95': ci,
            'attenuation_db_min': min(fin) if fin else math.nan,
            'diverged': sum(r['diverged'] for r in mine), 'seeds': len(mine),
            'converged': sum(r['label'] == 'converged' for r in mine),
            'labels': {lab: sum(r['label'] == lab for r in mine)
                       for lab in (*TREND_LABELS, 'model off')}}
    for i, a in enumerate(schemes):
        for b in schemes[i + 1:]:
            d = paired_difference(att(b), att(a))
            d.update(a=b, b=a)
            out['pairs'].append(d)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--plant', default='isolator', choices=sorted(STUDY_SAMPLES))
    ap.add_argument('--schemes', nargs='+', default=['B'], choices=['A', 'B', 'C'])
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='a pdc parameter (YAML value), repeatable')
    ap.add_argument('--dither', action='append', default=[], metavar='NAME=VALUE',
                    help='a dither parameter (amplitude, distribution), repeatable')
    ap.add_argument('--seeds', type=int, default=10)
    ap.add_argument('--first-seed', type=int, default=0)
    ap.add_argument('--samples', type=int, default=None,
                    help='samples per run (default: the study length of the plant)')
    ap.add_argument('--steady', action='store_true', help='steady-state start instead of rest')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--quiet', action='store_true', help='no per-seed lines')
    ap.add_argument('--json', default=None)
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        ap.error('--seeds and --workers must be >= 1')
    pdc, dither = _pairs(args.set, ap), _pairs(args.dither, ap)
    samples = args.samples or STUDY_SAMPLES[args.plant]
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    jobs = [{'plant': args.plant, 'scheme': s, 'seed': i, 'samples': samples, 'pdc': pdc,
             'dither': dither, 'steady': args.steady}
            for s in args.schemes for i in seeds]
    try:
        config(args.plant, args.schemes[0], seeds[0], samples, pdc, dither)
    except ValueError as exc:
        print(f'tune_pdc: {exc}', file=sys.stderr)
        return 2
    with ProcessPoolExecutor(max_workers=args.workers) as ex:
        rows = list(ex.map(run_one, jobs))
    start = 'steady' if args.steady else 'rest'
    print(f'{args.plant} PDC {pdc} dither {dither}, seeds {seeds[0]}-{seeds[-1]} x {samples} '
          f'samples from {start}')
    if not args.quiet:
        for r in rows:
            print(f"  {r['scheme']} seed {r['seed']:3d}: {r['attenuation_db']:7.2f} dB  "
                  f"{r['label']:12s} trend {r['trend_db']:+6.2f} [{r['trend_ci95'][0]:+.2f}, "
                  f"{r['trend_ci95'][1]:+.2f}]  model x{r['gain_ratio']:.2f} "
                  f"{r['phase_error_deg']:+6.1f} deg  resets {r['resets']}"
                  f"{'  supervisor trips ' + str(r['supervisor_trips']) if r['supervisor_trips'] else ''}"
                  f"{'  DIVERGED: ' + ', '.join(r['why']) if r['diverged'] else ''}")
    out = summary(rows, args.schemes, seeds)
    for s, row in out['schemes'].items():
        ci = row['attenuation_db_ci95']
        print(f"  {s}: {row['attenuation_db_mean']:6.2f} dB [{ci[0]:.2f}, {ci[1]:.2f}] "
              f"min {row['attenuation_db_min']:.2f}  diverged {row['diverged']}/{row['seeds']}  "
              f"labels {row['labels']}")
    for d in out['pairs']:
        print(f"  {d['a']} - {d['b']}: {d['mean_db']:+.2f} dB [{d['ci95'][0]:.2f}, "
              f"{d['ci95'][1]:.2f}] over {d['seeds']} seeds")
    if args.json:
        out.update(plant=args.plant, pdc=pdc, dither=dither, seeds=seeds, samples=samples,
                   start=start, runs=rows,
                   command='python scripts/tune_pdc.py ' + ' '.join(sys.argv[1:] if argv is None
                                                                     else argv))
        with open(args.json, 'w', encoding='utf-8') as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
