"""The study's rows from the seeds: means over the seeds that did not diverge with their 95 %
intervals, the counts, the floor errors, and the paired comparisons between runs."""
from __future__ import annotations

import math

import numpy as np

from anc_compose.experiment import EXPERIMENTS
from anc_suite.study.seeds import (
    SENSITIVITY_LIMITS,
    SENSITIVITY_NOISE,
    SENSITIVITY_SEEDS,
    _is_base_sensitivity_cell,
)

__all__ = ['floor_errors', 'comparisons']


def _seed_values(per_seed: dict, key: str, seeds: int, field_: str) -> list:
    return [per_seed[(key, s)][field_] if (key, s) in per_seed else math.nan for s in range(seeds)]


def _att_or_nan(per_seed: dict, key: str, seeds: int) -> list[float]:
    """Attenuation per seed, NaN where the run diverged or is missing."""
    out = []
    for s in range(seeds):
        m = per_seed.get((key, s))
        out.append(math.nan if m is None or m['diverged'] else float(m['attenuation_db']))
    return out


def _stats_fields(per_seed: dict, key: str, seeds: int) -> dict:
    from anc_control.stats import mean_ci

    att = _att_or_nan(per_seed, key, seeds)
    finite = [a for a in att if math.isfinite(a)]
    ms = [per_seed[(key, s)] for s in range(seeds) if (key, s) in per_seed]
    mean, ci = mean_ci(finite)
    pp = [float(m.get('attenuation_db_pp', math.nan)) for m in ms if not m['diverged']]
    pp_mean, pp_ci = mean_ci([v for v in pp if math.isfinite(v)])
    beaten = [s + 1 for s in range(seeds) if (key, s) in per_seed
              and per_seed[(key, s)].get('beats_floor', False)]
    labels: dict[str, int] = {}
    for m in ms:
        label = m.get('label', 'converged' if m['converged'] else 'undetermined')
        labels[label] = labels.get(label, 0) + 1
    return {'seeds': len(ms), 'attenuation_db_mean': mean, 'attenuation_db_ci95': ci,
            'attenuation_db_pp_mean': pp_mean, 'attenuation_db_pp_ci95': pp_ci,
            'attenuation_db_pp_seeds': [round(float(m.get('attenuation_db_pp', math.nan)), 4)
                                        for m in ms],
            'label_counts': labels,
            'diverged_reasons_seeds': {str(s + 1): per_seed[(key, s)].get('diverged_reasons', [])
                                       for s in range(seeds) if (key, s) in per_seed
                                       and per_seed[(key, s)]['diverged']},
            'diverged': sum(1 for m in ms if m['diverged']),
            'diverged_seeds': [s + 1 for s in range(seeds)
                               if (key, s) in per_seed and per_seed[(key, s)]['diverged']],
            'converged_seeds': sum(1 for m in ms if m['converged']),
            'model_off': sum(1 for m in ms if m.get('model_off', False)),
            'model_off_seeds': [s + 1 for s in range(seeds) if (key, s) in per_seed
                                and per_seed[(key, s)].get('model_off', False)],
            'beats_expected_floor_seeds': beaten,
            'attenuation_db_seeds': [round(float(m['attenuation_db']), 4) for m in ms]}


def _aggregate(specs, per_seed: dict, seeds: int) -> list:
    from anc_control.stats import mean_ci

    rows = []
    for spec in specs:
        first = per_seed[(spec.id, 0)]
        row = {'id': spec.id, 'plant': spec.plant, 'controller': spec.controller,
               'architecture': spec.architecture, 'paper_db': spec.paper_db}
        for key in ('attenuation_db', 'attenuation_db_pp', 'pp_initial', 'pp_final',
                    'convergence_s', 'floor_db', 'floor_db_expected', 'floor_db_linearised',
                    'floor_margin_db', 'u_saturated_fraction', 'trend_db'):
            row[key] = float(first[key])
        row['converged'] = bool(first['converged'])
        row['label'] = first['label']
        row['diverged_reasons'] = list(first['diverged_reasons'])
        row['resets_in_tail'] = int(first['resets_in_tail'])
        row['floor_margin_ci95'] = list(first['floor_margin_ci95'])
        row['trend_db_ci95'] = list(first['trend_db_ci95'])
        row['floor_expected_linearised'] = bool(first.get('floor_expected_linearised', False))
        if 'd_hat_error_db' in first:
            row['d_hat_error_db'] = float(first['d_hat_error_db'])
        if (spec.id, 'model') in per_seed:
            model = dict(per_seed[(spec.id, 'model')])
            row['model_at_tone_history'] = model.pop('model_at_tone_history', [])
            row.update({k: float(v) for k, v in model.items()})
        for k in ('model_gain_ratio_at_tone', 'model_phase_error_deg_at_tone'):
            if k in first:      # the model the controller runs at the end (the diverged rule's)
                row[k] = float(first[k])
        row.update(_stats_fields(per_seed, spec.id, seeds))
        conv = [v for v, d in zip(_seed_values(per_seed, spec.id, seeds, 'convergence_s'),
                                  _seed_values(per_seed, spec.id, seeds, 'diverged'), strict=True)
                if d is False and math.isfinite(v)]
        row['convergence_s_mean'], row['convergence_s_ci95'] = mean_ci(conv)
        row['floor_db_expected_mean'] = float(np.mean(
            _seed_values(per_seed, spec.id, seeds, 'floor_db_expected')))
        row['floor_db_linearised_mean'] = float(np.mean(
            _seed_values(per_seed, spec.id, seeds, 'floor_db_linearised')))
        row['samples'] = first['samples']
        row['bag'] = first['bag']
        row['samples_per_s'] = round(float(first['samples_per_s']), 1)
        if spec.paper_note:
            row['paper_note'] = spec.paper_note
        if spec.paper_pp:
            row['paper_pp'] = list(spec.paper_pp)
            row['paper_db_pp'] = _db_ratio(*spec.paper_pp)
        row['paper_pp_ratio'] = bool(spec.paper_pp_ratio)
        rows.append(row)
    return rows


def _db_ratio(a: float, b: float) -> float:
    return 20.0 * math.log10(a / b)


def floor_errors(rows: list) -> list[str]:
    """The study's errors: one line per row with a seed that beats its exact floor by more than
    its interval (``beats_expected_floor_seeds``) — a controller cannot take out the part of y
    that the noise and its own dither put there, so such a seed is a bug to find."""
    return [f'{r.get("id", r.get("run"))}: seed(s) {", ".join(map(str, r["beats_expected_floor_seeds"]))} '
            'beat the exact floor by more than the interval of the margin'
            for r in rows if r.get('beats_expected_floor_seeds')]


def _sensitivity_rows(per_seed: dict, seeds: int, rows: list) -> list:
    out = []
    base = next((r for r in rows if r['id'] == 'isolator/str'), None)
    for noise in SENSITIVITY_NOISE:
        for lim in SENSITIVITY_LIMITS:
            key = ('isolator/str' if _is_base_sensitivity_cell(noise, lim)
                   else f'sensitivity/{noise:g}/{lim:g}')
            if key == 'isolator/str' and base is None:
                continue
            nseeds = min(seeds, SENSITIVITY_SEEDS)
            fields = _stats_fields(per_seed, key, nseeds)
            ms = [per_seed[(key, s)] for s in range(nseeds) if (key, s) in per_seed]
            out.append({'plant': 'isolator', 'controller': 'str', 'noise_std': noise,
                        'u_limit': lim, 'run': key, **fields,
                        'floor_db_expected_mean': float(np.mean([m['floor_db_expected'] for m in ms])),
                        'u_saturated_fraction_mean': float(np.mean([m['u_saturated_fraction']
                                                                    for m in ms]))})
    return out


def _paired(rows: list, a: str, b: str, claim: str, paper_diff: float | None) -> dict | None:
    """The paired comparison a − b. Where both rows' paper figures are peak-to-peak ratios
    (``paper_pp_ratio``), in the paper's measure (our ``attenuation_db_pp`` per seed, the paper's
    difference from its peak-to-peak amplitudes); otherwise in rms dB."""
    from anc_control.stats import paired_difference, verdict

    by = {r['id']: r for r in rows}
    if a not in by or b not in by:
        return None
    pp = bool(by[a].get('paper_pp_ratio') and by[b].get('paper_pp_ratio')
              and 'attenuation_db_pp_seeds' in by[a] and 'attenuation_db_pp_seeds' in by[b])
    field_ = 'attenuation_db_pp_seeds' if pp else 'attenuation_db_seeds'
    va = _masked(by[a], field_)
    vb = _masked(by[b], field_)
    n = min(len(va), len(vb))
    d = paired_difference(va[:n], vb[:n])
    if pp and 'paper_db_pp' in by[a] and 'paper_db_pp' in by[b]:
        paper_diff = round(by[a]['paper_db_pp'] - by[b]['paper_db_pp'], 2)
    return {'a': a, 'b': b, 'claim': claim, 'measure': 'p-p' if pp else 'rms',
            'mean_db': d['mean_db'], 'ci95': d['ci95'],
            'seeds': d['seeds'], 'excluded_diverged': d['excluded'],
            'paper_db': paper_diff, 'verdict': verdict(d['ci95'], 1)}


def _masked(row: dict, field_: str = 'attenuation_db_seeds') -> list[float]:
    """Attenuation per seed of a row (``field_``: rms or p-p), NaN for its diverged seeds."""
    bad = set(row.get('diverged_seeds', []))
    return [math.nan if i + 1 in bad else float(v) for i, v in enumerate(row[field_])]


def comparisons(rows: list) -> list:
    """The paired comparisons of the study, each claim with the paper's sign (a − b > 0)."""
    by = {r['id']: r for r in rows}
    out = []

    def paper(a, b):
        return round(by[a]['paper_db'] - by[b]['paper_db'], 2) if a in by and b in by else None

    iso = 'isolator/pdc-online-'
    for a, b in ((iso + 'B', iso + 'A'), (iso + 'C', iso + 'A'), (iso + 'B', iso + 'C')):
        claim = f'scheme {a[-1]} improves on scheme {b[-1]} (isolator, online FxLMS)'
        out.append(_paired(rows, a, b, claim, paper(a, b)))
    out.append(_paired(rows, iso + 'B', 'isolator/pdc-offline-C',
                       'online FxLMS tuning beats offline tuning (isolator)',
                       paper(iso + 'B', 'isolator/pdc-offline-C')))
    for plant in EXPERIMENTS:
        s = f'{plant}/str'
        pdcs = [r for r in rows if r['id'].startswith(plant + '/pdc')]
        if s not in by or not pdcs:
            continue
        best = max(pdcs, key=lambda r: (-math.inf if not math.isfinite(r['attenuation_db_mean'])
                                        else r['attenuation_db_mean']))
        out.append(_paired(rows, s, best['id'], f'the STR attenuates more than the best PDC ({plant})',
                           paper(s, best['id'])))
    return [c for c in out if c is not None]
