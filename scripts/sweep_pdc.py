#!/usr/bin/env python3
"""The PDC sweep on the isolator: FxLMS η × dither amplitude for online schemes A, B and C.

Every cell (η, dither amplitude U(±a)) runs every scheme over ``--seeds`` seeds of the study's
seed rule (seed i shifts the plant's and the dither's seeds of ``config/isolator.yaml`` by
i − 1), in-process (:func:`anc_compose.simulate`), every other setting as the config. The
metrics are the study's (:func:`anc_suite.measures.seed_metrics`): the attenuation over the final
10 %, diverged (never averaged as a dB value), converged (the running attenuation has flattened),
the expected dither floor. Per cell and scheme: the mean over the seeds that did not diverge with
its 95 % Student-t interval, diverged k/N, converged k/N. Then the rule :data:`RULE` picks the
defaults (η, amplitude) from the grid, and the script prints the picked cell next to the
config's.

The jobs (one per cell and seed: the three schemes share the uncontrolled reference) run on
local processes, or with ``--scheduler ADDRESS`` on a Dask distributed cluster
(:mod:`anc_suite.study.jobs`, the runners of ``anc study``); both give the same numbers.

``--axes delta,regressor,loop_gain`` runs the one-axis mode instead: RLS δ (schemes A, B, C),
the RLS regressor (A, B, C) and the offline-C loop gain, one value at a time around the config.

    python scripts/sweep_pdc.py [--seeds 10] [--samples 10000] [--etas 1e-9,...]
        [--amplitudes 0.5,...] [--workers N | --scheduler ADDRESS] [--out docs/sweep]
    python scripts/sweep_pdc.py --axes delta,regressor,loop_gain [...]

Writes ``OUT/grid.json`` (every run, every cell, the pick) and ``OUT/grid.md`` (the tables), or
``OUT/axes.json`` / ``OUT/axes.md``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from anc_compose.experiment import load_experiment  # noqa: E402
from anc_control.stats import paired_difference  # noqa: E402
from anc_suite.study import (
    aggregate,  # noqa: E402
    seeds,  # noqa: E402
)
from anc_suite.study import runs as study  # noqa: E402
from anc_suite.study.jobs import job_runner  # noqa: E402

PLANT = 'isolator'
ETAS = (3e-9, 7e-9, 1e-8)
AMPLITUDES = (2.0, 3.0, 5.0)
SCHEMES = ('A', 'B', 'C')
#: the scheme whose attenuation the rule maximises (the paper's best PDC, Figure 4)
RULE_SCHEME = 'B'
RULE = ('a cell (η, dither amplitude) is admissible if no scheme (A, B, C) diverged on any seed '
        'and every seed of every scheme converged; the best is the admissible cell with the '
        'largest mean attenuation of scheme B; an admissible cell ties with the best if the '
        'paired per-seed difference of its scheme-B attenuation to the best\'s (the same seeds) '
        'has a 95 % interval reaching 0 (not significantly worse); the defaults are the tied '
        'cell with the smallest η (the most margin from divergence), at equal η the one with '
        'the larger scheme-B mean')

#: the one-axis mode: (axis, pdc parameter, values, architectures)
AXES = {
    'delta': ('delta', (1e2, 1e4, 1e6), ('online-A', 'online-B', 'online-C')),
    'regressor': ('regressor', ('prewhitened', 'equation_error', 'output_error'),
                  ('online-A', 'online-B', 'online-C')),
    'loop_gain': ('loop_gain', (0.05, 0.1, 0.15, 0.2, 1.0), ('offline-C',)),
}

#: the per-run fields of seed_metrics kept in the JSON
RUN_FIELDS = ('attenuation_db', 'diverged', 'converged', 'trend_db', 'trend_db_ci95',
              'convergence_s', 'floor_db_expected', 'u_saturated_fraction', 'pp_final')


def _arch(arch: str) -> dict:
    tuning, scheme = arch.split('-')
    return {'tuning': tuning, 'scheme': scheme}


def _run(key, pdc: dict, dither: dict, seed: int) -> dict:
    sections = {'pdc': dict(pdc)}
    if dither:
        sections['dither'] = dict(dither)
    over = study._overrides(PLANT, sections, seed)
    over.setdefault('plant', {})['actuation_topic'] = 'pdc/u'
    return {'key': key, 'controller': 'pdc', 'overrides': over}


def grid_jobs(etas, amplitudes, schemes, seeds: int, samples: int) -> list[dict]:
    """One :func:`anc_suite.seeds.run_seed_group` job per cell and seed (seed offsets 0 … seeds−1),
    its runs the schemes; run keys ``(scheme, eta, amplitude)``."""
    jobs = []
    for eta in etas:
        for amp in amplitudes:
            for seed in range(seeds):
                runs = [_run((s, eta, amp), {'tuning': 'online', 'scheme': s, 'eta': eta},
                             {'amplitude': amp}, seed) for s in schemes]
                jobs.append({'plant': PLANT, 'samples': samples, 'seed': seed, 'runs': runs})
    return jobs


def axes_jobs(axes, seeds: int, samples: int) -> list[dict]:
    """One job per axis value and seed; run keys ``(axis, architecture, value)``."""
    jobs = []
    for axis in axes:
        param, values, archs = AXES[axis]
        for value in values:
            for seed in range(seeds):
                runs = [_run((axis, arch, value), {**_arch(arch), param: value}, {}, seed)
                        for arch in archs]
                jobs.append({'plant': PLANT, 'samples': samples, 'seed': seed, 'runs': runs})
    return jobs


def run_jobs(jobs: list[dict], scheduler: str | None, workers: int | None,
             progress=None) -> tuple[dict, str]:
    """Run the jobs; returns ``({(key, seed): metrics}, where they ran)``."""
    per_seed = {}
    with job_runner(seeds.run_seed_group, scheduler, workers) as runner:
        futures = [runner.submit(job) for job in jobs]
        for i, fut in enumerate(futures, 1):
            for item in runner.result(fut):
                per_seed[(item['key'], item['seed'])] = item['metrics']
            if progress is not None:
                progress(i, len(futures))
        where = runner.where
    return per_seed, where


def _stats(per_seed: dict, key, seeds: int) -> dict:
    fields = aggregate._stats_fields(per_seed, key, seeds)
    ms = [per_seed[(key, s)] for s in range(seeds)]
    fields['floor_db_expected_mean'] = float(sum(m['floor_db_expected'] for m in ms) / len(ms))
    return fields


def summarise_grid(per_seed: dict, etas, amplitudes, schemes, seeds: int) -> list[dict]:
    """One row per scheme and cell: the study's per-row statistics (:func:`aggregate._stats_fields`)."""
    return [{'scheme': s, 'eta': eta, 'amplitude': amp, **_stats(per_seed, (s, eta, amp), seeds)}
            for s in schemes for eta in etas for amp in amplitudes]


def _admissible(rows: list[dict], eta: float, amp: float, schemes, converged: bool) -> bool:
    for r in rows:
        if r['eta'] == eta and r['amplitude'] == amp and r['scheme'] in schemes:
            if r['diverged'] or (converged and r['converged_seeds'] != r['seeds']):
                return False
    return True


def pick_defaults(per_seed: dict, rows: list[dict], seeds: int, schemes=SCHEMES,
                  scheme: str = RULE_SCHEME, require_converged: bool = True) -> dict | None:
    """Apply :data:`RULE` to the grid (``require_converged=False``: the rule without its
    convergence condition); ``None`` if no cell is admissible, else the picked cell
    ``{'eta', 'amplitude', 'mean_db', 'ci95', 'best': {...}, 'tied': [...], 'admissible': [...]}``."""
    ours = {(r['eta'], r['amplitude']): r for r in rows if r['scheme'] == scheme}
    admissible = [c for c in ours if _admissible(rows, *c, schemes, require_converged)]
    if not admissible:
        return None
    best = max(admissible, key=lambda c: (ours[c]['attenuation_db_mean'], -c[0]))

    def att(c):
        return aggregate._att_or_nan(per_seed, (scheme, *c), seeds)

    tied = []
    for c in admissible:
        d = paired_difference(att(c), att(best))
        if c == best or d['ci95'][1] >= 0.0:
            tied.append(c)
    pick = min(tied, key=lambda c: (c[0], -ours[c]['attenuation_db_mean']))

    def cell(c):
        return {'eta': c[0], 'amplitude': c[1], 'mean_db': ours[c]['attenuation_db_mean'],
                'ci95': ours[c]['attenuation_db_ci95']}

    return {**cell(pick), 'scheme': scheme, 'require_converged': require_converged,
            'best': cell(best), 'tied': [cell(c) for c in sorted(tied)],
            'admissible': [list(c) for c in sorted(admissible)]}


def highlights(rows: list[dict], etas, amplitudes, schemes) -> dict:
    """Per scheme: ``best`` = its cell with the largest mean among those where it never diverged
    (None if none), ``onset`` = per amplitude the smallest η at which it diverged on some seed
    (None: on none)."""
    out = {}
    for s in schemes:
        mine = {(r['eta'], r['amplitude']): r for r in rows if r['scheme'] == s}
        clean = [r for r in mine.values() if not r['diverged'] and math.isfinite(r['attenuation_db_mean'])]
        best = max(clean, key=lambda r: r['attenuation_db_mean'], default=None)
        onset = {}
        for a in amplitudes:
            hit = [e for e in etas if mine[(e, a)]['diverged']]
            onset[f'{a:g}'] = min(hit) if hit else None
        out[s] = {'best': None if best is None else
                  {k: best[k] for k in ('eta', 'amplitude', 'attenuation_db_mean',
                                        'attenuation_db_ci95', 'converged_seeds', 'seeds')},
                  'onset': onset}
    return out


def summarise_axes(per_seed: dict, axes, seeds: int) -> list[dict]:
    out = []
    for axis in axes:
        _param, values, archs = AXES[axis]
        for arch in archs:
            for value in values:
                out.append({'axis': axis, 'architecture': arch, 'value': value,
                            **_stats(per_seed, (axis, arch, value), seeds)})
    return out


def _runs(per_seed: dict, names) -> list[dict]:
    """Every run: its key fields (``names``), its seed (1 … N), the kept metrics."""
    rows = []
    for (key, seed), m in per_seed.items():
        row = dict(zip(names, key, strict=True))
        row['seed'] = seed + 1
        row.update({f: m[f] for f in RUN_FIELDS})
        rows.append(row)
    return sorted(rows, key=lambda r: tuple(str(r[n]) for n in names) + (r['seed'],))


# ----------------------------------------------------------------------------------------------
# markdown
# ----------------------------------------------------------------------------------------------

def _num(v, fmt='.1f') -> str:
    return format(v, fmt) if isinstance(v, float) and math.isfinite(v) else '—'


def _ci(ci) -> str:
    lo, hi = ci
    return f'[{_num(lo)}, {_num(hi)}]' if math.isfinite(lo) and math.isfinite(hi) else ''


def _cell_text(r: dict) -> str:
    text = f'{_num(r["attenuation_db_mean"])} {_ci(r["attenuation_db_ci95"])}'.strip()
    if r['diverged']:
        text += f' ✗{r["diverged"]}'
    if r['converged_seeds'] != r['seeds']:
        text += f' ~{r["converged_seeds"]}'
    return text


def _defaults() -> dict:
    cfg = load_experiment(PLANT)
    return {'eta': float(cfg['pdc']['eta']), 'amplitude': float(cfg['dither']['amplitude']),
            'scheme': cfg['pdc'].get('scheme'), 'notch_radius': cfg['pdc'].get('notch_radius'),
            'regressor': cfg['pdc'].get('regressor'), 'delta': cfg['pdc'].get('delta'),
            'loop_gain': cfg['pdc'].get('loop_gain'), 'fir_length': cfg['pdc'].get('fir_length')}


def _header(meta: dict) -> list[str]:
    d = meta['defaults']
    return [f'Generated by `{meta["command"]}`: {meta["seeds"]} seeds per cell (the study\'s seed '
            f'rule), {meta["samples"]} samples per run, {meta["runs"]} runs on {meta["where"]} in '
            f'{meta["wall_s"]:.0f} s. Every other setting as `config/isolator.yaml` (notch_radius '
            f'{d["notch_radius"]}, regressor {d["regressor"]}, δ {d["delta"]:g}, FIR length '
            f'{d["fir_length"]}, constant FxLMS step); its defaults: η = {d["eta"]:g}, dither '
            f'U(±{d["amplitude"]:g}).', '']


def _pick_line(pick: dict | None, ncells: int) -> str:
    if pick is None:
        return '**No cell is admissible**: the rule picks nothing.'
    b = pick['best']
    return (f'**η = {pick["eta"]:g}, dither U(±{pick["amplitude"]:g})**: scheme {pick["scheme"]} '
            f'{_num(pick["mean_db"], ".2f")} dB {_ci(pick["ci95"])}. Best admissible cell: '
            f'η = {b["eta"]:g}, U(±{b["amplitude"]:g}), {_num(b["mean_db"], ".2f")} dB '
            f'{_ci(b["ci95"])}; tied with it: '
            + ', '.join(f'(η {c["eta"]:g}, U(±{c["amplitude"]:g}), {_num(c["mean_db"], ".2f")} dB)'
                        for c in pick['tied'])
            + f'; {len(pick["admissible"])} of {ncells} cells admissible.')


def _is(pick: dict | None, eta: float, amp: float) -> bool:
    return pick is not None and (pick['eta'], pick['amplitude']) == (eta, amp)


def _pick_text(doc: dict) -> list[str]:
    meta, rows, pick = doc['meta'], doc['cells'], doc['pick']
    d = meta['defaults']
    ncells = len({(r['eta'], r['amplitude']) for r in rows})
    lines = ['## The defaults the rule picks', '', f'Rule: {meta["rule"]}.', '',
             'Picked: ' + _pick_line(pick, ncells), '']
    loose = doc.get('pick_without_convergence')
    if 'pick_without_convergence' in doc:
        lines += ['For reference (not the rule): without its convergence condition (no scheme '
                  'diverged on any seed is then the only admissibility test) the same steps pick '
                  + _pick_line(loose, ncells), '']
    cur = [r for r in rows if r['eta'] == d['eta'] and r['amplitude'] == d['amplitude']]
    if cur:
        verdict = ('It is the picked cell.' if _is(pick, d['eta'], d['amplitude'])
                   else 'It is **not** the picked cell'
                   + (' (it is the one picked without the convergence condition).'
                      if _is(loose, d['eta'], d['amplitude']) else '.'))
        lines.append(f'The config\'s cell (η = {d["eta"]:g}, U(±{d["amplitude"]:g})): '
                     + '; '.join(f'{r["scheme"]} {_cell_text(r)}, diverged {r["diverged"]}/{r["seeds"]}, '
                                 f'converged {r["converged_seeds"]}/{r["seeds"]}' for r in cur)
                     + '. ' + verdict)
    else:
        lines.append(f'The config\'s cell (η = {d["eta"]:g}, U(±{d["amplitude"]:g})) is not in the grid.')
    return lines + ['']


def _highlights_text(doc: dict) -> list[str]:
    lines = ['## Highlights', '']
    for s, h in doc['highlights'].items():
        b = h['best']
        best = ('diverged in every cell' if b is None else
                f'best cell where it never diverged: η = {b["eta"]:g}, U(±{b["amplitude"]:g}), '
                f'{_num(b["attenuation_db_mean"], ".2f")} dB {_ci(b["attenuation_db_ci95"])}, '
                f'converged {b["converged_seeds"]}/{b["seeds"]}')
        onset = ', '.join(f'U(±{a}) {"none" if e is None else f"{e:g}"}'
                          for a, e in h['onset'].items())
        lines.append(f'- Scheme {s}: {best}. Smallest η with a diverged seed: {onset}.')
    return lines + ['']


def grid_markdown(doc: dict) -> str:
    meta, rows = doc['meta'], doc['cells']
    etas, amps = meta['etas'], meta['amplitudes']
    lines = ['# PDC sweep on the isolator: FxLMS η × dither amplitude, online schemes A, B, C', '']
    lines += _header(meta)
    lines += _pick_text(doc)
    lines += _highlights_text(doc)
    lines += ['## Mean attenuation per scheme', '',
              'Each entry: mean attenuation (dB, final 10 %) over the seeds that did not diverge '
              '[95 % Student-t interval]; ✗k = k seeds diverged (left out of the mean), ~c = only '
              'c seeds converged. Rows η, columns the dither amplitude a of U(±a); the last row '
              'is the expected dither floor (sensor noise plus the dither through the plant, mean '
              'over the seeds), the best any PDC can reach.', '']
    by = {(r['scheme'], r['eta'], r['amplitude']): r for r in rows}
    for s in meta['schemes']:
        lines += [f'### Scheme {s}', '',
                  '| η | ' + ' | '.join(f'U(±{a:g})' for a in amps) + ' |',
                  '|---|' + '---|' * len(amps)]
        for eta in etas:
            lines.append(f'| {eta:g} | ' + ' | '.join(_cell_text(by[(s, eta, a)]) for a in amps) + ' |')
        lines.append('| floor | ' + ' | '.join(_num(by[(s, etas[0], a)]['floor_db_expected_mean'])
                                               for a in amps) + ' |')
        lines.append('')
    lines += ['## Every cell', '',
              '| scheme | η | dither | mean dB | 95 % CI | diverged | converged | expected floor dB |',
              '|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["scheme"]} | {r["eta"]:g} | U(±{r["amplitude"]:g}) | '
                     f'{_num(r["attenuation_db_mean"], ".2f")} | {_ci(r["attenuation_db_ci95"])} | '
                     f'{r["diverged"]}/{r["seeds"]} | {r["converged_seeds"]}/{r["seeds"]} | '
                     f'{_num(r["floor_db_expected_mean"])} |')
    return '\n'.join(lines) + '\n'


def axes_markdown(doc: dict) -> str:
    meta, rows = doc['meta'], doc['cells']
    d = meta['defaults']
    lines = ['# PDC one-axis sweeps on the isolator: RLS δ, RLS regressor, offline loop gain', '']
    lines += _header(meta)
    lines += ['One setting varied at a time, every other as the config (* = the config\'s value). '
              'mean dB over the seeds that did not diverge [95 % Student-t interval].', '']
    titles = {'delta': 'RLS δ (P(−1) = δI)', 'regressor': 'RLS regressor',
              'loop_gain': 'Loop gain of the copied inverse model, offline-C (Figure 2)'}
    for axis in meta['axes']:
        lines += [f'## {titles[axis]}', '',
                  '| architecture | value | mean dB | 95 % CI | diverged | converged | expected floor dB |',
                  '|---|---|---|---|---|---|---|']
        for r in (r for r in rows if r['axis'] == axis):
            star = '*' if r['value'] == d.get(axis) else ''
            value = f'{r["value"]:g}' if isinstance(r['value'], float) else str(r['value'])
            lines.append(f'| {r["architecture"]} | {value}{star} | '
                         f'{_num(r["attenuation_db_mean"], ".2f")} | {_ci(r["attenuation_db_ci95"])} | '
                         f'{r["diverged"]}/{r["seeds"]} | {r["converged_seeds"]}/{r["seeds"]} | '
                         f'{_num(r["floor_db_expected_mean"])} |')
        lines.append('')
    return '\n'.join(lines).rstrip('\n') + '\n'


README_BEGIN = '<!-- sweep-grid:begin -->'
README_END = '<!-- sweep-grid:end -->'


def update_readme(readme: Path, doc: dict) -> bool:
    """Replace the block between the sweep markers of ``readme`` (if it has them) by the grid's
    command, the pick and the highlights; True if replaced."""
    if not readme.is_file():
        return False
    text = readme.read_text(encoding='utf-8')
    if README_BEGIN not in text or README_END not in text:
        return False
    m = doc['meta']
    body = [f'Produced by `{m["command"]}` ({m["runs"]} runs on {m["where"]}, {m["wall_s"]:.0f} s); '
            'the tables are in [`grid.md`](grid.md), every run in `grid.json`.', '']
    body += [line.replace('## ', '### ', 1) if line.startswith('## ') else line
             for line in _pick_text(doc) + _highlights_text(doc)]
    head, rest = text.split(README_BEGIN, 1)
    _old, tail = rest.split(README_END, 1)
    body_text = '\n'.join(body).strip('\n')
    readme.write_text(f'{head}{README_BEGIN}\n{body_text}\n{README_END}{tail}', encoding='utf-8')
    return True


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------

def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(','))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seeds', type=int, default=10, help='seeds per cell (default 10)')
    ap.add_argument('--samples', type=int, default=study.SAMPLES[PLANT])
    ap.add_argument('--etas', type=_floats, default=ETAS, help='comma-separated FxLMS η values')
    ap.add_argument('--amplitudes', type=_floats, default=AMPLITUDES,
                    help='comma-separated dither amplitudes a of U(±a)')
    ap.add_argument('--schemes', default=','.join(SCHEMES), help='comma-separated online schemes')
    ap.add_argument('--axes', default=None, metavar='AXES',
                    help=f'the one-axis mode instead of the grid: a comma-separated subset of '
                         f'{",".join(AXES)}')
    ap.add_argument('--workers', type=int, default=None,
                    help='local processes (default: the CPUs available)')
    ap.add_argument('--scheduler', default=None, metavar='ADDRESS',
                    help='run the jobs on the Dask distributed cluster at ADDRESS')
    ap.add_argument('--out', default=str(Path(__file__).resolve().parent.parent / 'docs' / 'sweep'))
    args = ap.parse_args(argv)
    if args.seeds < 2 or args.samples < 100:
        ap.error('--seeds must be >= 2 (an interval needs two) and --samples >= 100')
    if args.workers is not None and args.workers < 1:
        ap.error('--workers must be >= 1')
    schemes = tuple(args.schemes.split(','))
    if not set(schemes) <= set(SCHEMES):
        ap.error(f'--schemes: a subset of {",".join(SCHEMES)}')
    axes = tuple(args.axes.split(',')) if args.axes else ()
    if not set(axes) <= set(AXES):
        ap.error(f'--axes: a subset of {",".join(AXES)}')
    if axes:
        jobs = axes_jobs(axes, args.seeds, args.samples)
    else:
        jobs = grid_jobs(args.etas, args.amplitudes, schemes, args.seeds, args.samples)
    t0 = time.perf_counter()
    step = max(1, len(jobs) // 10)

    def progress(done, total):
        if done % step == 0 or done == total:
            print(f'{done}/{total} jobs, {time.perf_counter() - t0:.0f} s', file=sys.stderr, flush=True)

    per_seed, where = run_jobs(jobs, args.scheduler, args.workers, progress)
    command = 'python scripts/sweep_pdc.py' + ''.join(
        f' {a}' for a in (sys.argv[1:] if argv is None else argv))
    meta = {'command': command, 'plant': PLANT, 'seeds': args.seeds, 'samples': args.samples,
            'runs': len(per_seed), 'jobs': len(jobs), 'where': where,
            'wall_s': round(time.perf_counter() - t0, 1), 'defaults': _defaults(),
            'diverged_rule': study.DIVERGED_RULE, 'converged_rule': study.CONVERGED_RULE}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if axes:
        meta['axes'] = list(axes)
        doc = {'meta': meta, 'cells': summarise_axes(per_seed, axes, args.seeds),
               'runs': _runs(per_seed, ('axis', 'architecture', 'value'))}
        name, text = 'axes', axes_markdown(doc)
    else:
        meta.update(etas=list(args.etas), amplitudes=list(args.amplitudes), schemes=list(schemes),
                    rule=RULE, rule_scheme=RULE_SCHEME)
        rows = summarise_grid(per_seed, args.etas, args.amplitudes, schemes, args.seeds)
        ok = RULE_SCHEME in schemes
        pick = pick_defaults(per_seed, rows, args.seeds, schemes) if ok else None
        loose = (pick_defaults(per_seed, rows, args.seeds, schemes, require_converged=False)
                 if ok else None)
        doc = {'meta': meta, 'pick': pick, 'pick_without_convergence': loose,
               'highlights': highlights(rows, args.etas, args.amplitudes, schemes), 'cells': rows,
               'runs': _runs(per_seed, ('scheme', 'eta', 'amplitude'))}
        name, text = 'grid', grid_markdown(doc)
        d = meta['defaults']
        for label, pk in (('the rule picks', pick), ('without its convergence condition', loose)):
            if pk is None:
                print(f'{label}: no admissible cell')
            else:
                print(f'{label}: eta = {pk["eta"]:g}, dither U(+-{pk["amplitude"]:g}), scheme '
                      f'{RULE_SCHEME} {pk["mean_db"]:.2f} dB [{pk["ci95"][0]:.2f}, {pk["ci95"][1]:.2f}]'
                      + (' = config/isolator.yaml' if _is(pk, d['eta'], d['amplitude']) else ''))
        print(f'config/isolator.yaml: eta = {d["eta"]:g}, dither U(+-{d["amplitude"]:g})')
    (out / f'{name}.json').write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    (out / f'{name}.md').write_text(text, encoding='utf-8')
    print(f'wrote {out / name}.json and {name}.md ({len(per_seed)} runs on {where}, '
          f'{meta["wall_s"]:.0f} s)')
    if not axes and update_readme(out / 'README.md', doc):
        print(f'updated the sweep block of {out / "README.md"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
