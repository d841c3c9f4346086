"""The study's tables in markdown: the results, the models at the tone, the paired comparisons and
the STR's sensitivity grid."""
from __future__ import annotations

import math

from anc_suite.study.cells import ci, num

__all__ = ['results_table', 'model_table', 'comparisons_table', 'sensitivity_table']


def _pp(v) -> str:
    if v is None or not math.isfinite(v):
        return '—'
    return f'{v:.3g}'


def _mean_cell(r: dict) -> str:
    """Mean [95 % CI] of a row over its non-diverged seeds; 'diverged k/N' where any diverged."""
    n, k = r.get('seeds', 1), r.get('diverged', 0)
    if n and k >= n:
        return f'diverged {k}/{n}'
    mean = r['attenuation_db_mean'] if 'attenuation_db_mean' in r else r['attenuation_db']
    cell = num(mean) + ci(r.get('attenuation_db_ci95'))
    if k:
        cell += f'; diverged {k}/{n}'
    if r.get('model_off'):
        cell += f'; model off {r["model_off"]}/{n}'
    return cell


def _pp_mean_cell(r: dict) -> str:
    """The paper's measure (peak-to-peak over the last period): mean [95 % CI] over the seeds
    that did not diverge."""
    if 'attenuation_db_pp_mean' not in r:
        return num(r.get('attenuation_db_pp', math.nan))
    return num(r['attenuation_db_pp_mean']) + ci(r.get('attenuation_db_pp_ci95'))


def _converged_cell(r: dict) -> str:
    """Seed 1's label ('converged' = the trend interval inside ±1 dB) with its trend and interval,
    the reasons where it diverged, and how many seeds converged."""
    if 'converged' not in r and 'label' not in r:
        return '—'
    label = r.get('label', 'converged' if r.get('converged') else 'undetermined')
    if label == 'diverged' or 1 in r.get('diverged_seeds', []):
        reasons = r.get('diverged_reasons') or []
        cell = 'diverged' + (f' ({", ".join(reasons)})' if reasons else '')
    else:
        cell = label
        if label == 'model off' and math.isfinite(r.get('model_phase_error_deg_at_tone', math.nan)):
            cell += f' ({r["model_phase_error_deg_at_tone"]:+.0f}° at the tone)'
        trend = r.get('trend_db')
        if trend is not None and math.isfinite(trend):
            cell += f' ({trend:+.1f} dB{ci(r.get("trend_db_ci95") or [math.nan, math.nan])})'
    if 'converged_seeds' in r:
        cell += f'; {r["converged_seeds"]}/{r.get("seeds", 1)} converged'
    return cell


def results_table(doc: dict) -> str:
    """The markdown results table of a study document."""
    lines = ['| run | architecture | paper dB | our dB rms, mean [95 % CI] | '
             'our dB p-p, mean [95 % CI] | seeds | seed 1 dB | floor dB exact / linearised | '
             'label (seed 1, trend over the second half) | convergence (s, seed 1) | '
             'peak-to-peak initial → final | paper p-p |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in doc['runs']:
        paper = num(r['paper_db'], 2)
        if r.get('paper_note'):
            paper += '*'
        pp_paper = (f'{r["paper_pp"][0]:.3g} → {r["paper_pp"][1]:.3g}' if r.get('paper_pp') else '—')
        seed1 = 'diverged' if 1 in r.get('diverged_seeds', []) else num(r['attenuation_db'])
        floor = num(r.get('floor_db_expected', r['floor_db'])) + ' / ' + num(
            r.get('floor_db_linearised', math.nan))
        if r.get('beats_expected_floor_seeds'):
            floor += ' (ERROR: beaten, see errors)'
        if r.get('paper_pp_ratio'):
            paper += ' (p-p)'
        lines.append(f'| `{r["id"]}` | {r["architecture"]} | {paper} | {_mean_cell(r)} | '
                     f'{_pp_mean_cell(r)} | '
                     f'{r.get("seeds", 1)} | {seed1} | {floor} | {_converged_cell(r)} | '
                     f'{num(r["convergence_s"], 2)} | {_pp(r["pp_initial"])} → {_pp(r["pp_final"])} | '
                     f'{pp_paper} |')
    return '\n'.join(lines)


def model_table(doc: dict) -> str:
    """Markdown table of the PDC runs' model gain ratio and phase error at the tone ('' when
    no run has them)."""
    rows = [r for r in doc['runs'] if 'model_gain_ratio_at_tone' in r]
    if not rows:
        return ''
    lines = ['| run | model gain / true gain at the tone | phase error (deg) | '
             'd̂ − d (dB re d) |', '|---|---|---|---|']
    for r in rows:
        lines.append(f'| `{r["id"]}` | {num(r["model_gain_ratio_at_tone"], 3)} | '
                     f'{num(r["model_phase_error_deg_at_tone"], 1)} | '
                     f'{num(r.get("d_hat_error_db", math.nan), 1)} |')
    return '\n'.join(lines)


def comparisons_table(doc: dict) -> str:
    """The paired comparisons of a study document as a markdown table."""
    lines = ['| claim (paper) | a − b | measure | paper dB | ours dB, mean [95 % CI] | seeds | '
             'verdict |',
             '|---|---|---|---|---|---|---|']
    for c in doc.get('comparisons', []):
        seeds = f'{c["seeds"]}' + (f' ({c["excluded_diverged"]} left out: diverged)'
                                   if c.get('excluded_diverged') else '')
        lines.append(f'| {c["claim"]} | `{c["a"]}` − `{c["b"]}` | {c.get("measure", "rms")} | '
                     f'{num(c.get("paper_db"), 2)} | '
                     f'{num(c["mean_db"], 2)}{ci(c["ci95"], 2)} | {seeds} | **{c["verdict"]}** |')
    lines.append('')
    lines.append(COMPARISON_NOTE)
    return '\n'.join(lines)


#: what the comparisons' measure column means
COMPARISON_NOTE = ('measure: p-p = the paper\'s measure, 20·log10 of the peak-to-peak of y '
                   'uncontrolled over controlled, both over the last disturbance period, per seed; '
                   'used where both of the paper\'s figures are peak-to-peak ratios (the '
                   'magnetostrictive stack: 20·log10(34.56/3) = 21.2, 20·log10(34.56/18) = 5.66); '
                   'rms = 20·log10 of the rms ratio over the final 10 % (the isolator\'s Table I '
                   'and the duct, whose stated dB do not follow from its amplitudes, do not say '
                   'which they are)')


def sensitivity_table(doc: dict) -> str:
    """The STR sensitivity grid (isolator): dB against sensor noise_std and u limits."""
    cells = doc.get('str_sensitivity') or []
    if not cells:
        return ''
    limits = sorted({c['u_limit'] for c in cells})
    noises = sorted({c['noise_std'] for c in cells})
    by = {(c['noise_std'], c['u_limit']): c for c in cells}
    lines = ['| sensor noise_std | ' + ' | '.join(f'u limits ±{lim:g}' for lim in limits)
             + ' | expected floor dB |',
             '|---|' + '---|' * (len(limits) + 1)]
    for ns in noises:
        row = [f'{ns:g}']
        floor = math.nan
        for lim in limits:
            c = by.get((ns, lim))
            if c is None:
                row.append('—')
                continue
            floor = c['floor_db_expected_mean']
            row.append(f'{_mean_cell(c)} (n = {c["seeds"]}; u on a limit '
                       f'{100 * c["u_saturated_fraction_mean"]:.0f} % of the tail)')
        row.append(num(floor))
        lines.append('| ' + ' | '.join(row) + ' |')
    return '\n'.join(lines)


def _sensitivity_summary(doc: dict) -> str:
    """One generated sentence on the grid: the gap to the noise floor, the cost of tight limits."""
    cells = {(c['noise_std'], c['u_limit']): c for c in doc.get('str_sensitivity') or []}
    if not cells:
        return ''
    wide, tight = max(c[1] for c in cells), min(c[1] for c in cells)
    gaps, costs = [], []
    for (ns, lim), c in cells.items():
        if lim == wide and math.isfinite(c['attenuation_db_mean']):
            gaps.append((ns, c['floor_db_expected_mean'] - c['attenuation_db_mean']))
            t = cells.get((ns, tight))
            if t is not None and math.isfinite(t['attenuation_db_mean']):
                costs.append((ns, c['attenuation_db_mean'] - t['attenuation_db_mean']))
    text = ''
    if gaps:
        text += (f'With u limits ±{wide:g} the STR stays '
                 + ', '.join(f'{g:.1f} dB (noise_std {ns:g})' for ns, g in sorted(gaps))
                 + ' below the floor the sensor noise sets')
    if costs and tight != wide:
        text += (f'; limits of ±{tight:g} cost a further '
                 + ', '.join(f'{c:.1f} dB' for _ns, c in sorted(costs)) + ' in the same order')
    return text + '.' if text else ''
