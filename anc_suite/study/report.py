"""The study's report: figures, tables, verdicts with their mechanisms, and the README's
results block."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from anc_compose.experiment import EXPERIMENTS, load_experiment
from anc_compose.registry import CONTROLLERS
from anc_suite.study.aggregate import comparisons
from anc_suite.study.cells import ci, num
from anc_suite.study.runs import (
    CONVERGED_RULE,
    DIVERGED_RULE,
    FLOOR_RULE,
    PAPER_FIGURE,
    UNITS,
    VERDICT_RULE,
    _time_unit,
)
from anc_suite.study.seeds import SENSITIVITY_SEEDS

__all__ = ['results_table', 'model_table', 'comparisons_table', 'sensitivity_table', 'conclusions',
           'mechanisms', 'conclusions_markdown', 'update_readme', 'README_BEGIN', 'README_END',
           'README_CONCLUSIONS_BEGIN', 'README_CONCLUSIONS_END', 'scenario_study_section',
           'scenario_study_table', 'scenario_acceptance', 'scenario_study_figures',
           'write_scenario_study_section']



def _figures(doc: dict, arrays: dict, figures: Path) -> dict:
    from anc_control.metrics import running_attenuation_db
    from anc_suite.bag import plots

    made = {}
    rows = {r['id']: r for r in doc['runs']}
    for run_id, arr in arrays.items():
        plant = run_id.split('/')[0]
        y_unit, u_unit = UNITS[plant]
        t = np.arange(arr['y'].size) * arr['dt']
        fig_no = PAPER_FIGURE.get(run_id)
        slug = run_id.replace('/', '-')
        path = figures / (f'fig{fig_no:02d}-{slug}.png' if fig_no else f'beyond-{slug}.png')
        cf = f' (cf. paper Fig. {fig_no})' if fig_no else ' (beyond the paper)'
        plots.plot_time_response(
            t, arr['y'], path, y_reference=arr['y_ref'], u=arr['u'],
            title=f'{run_id}: time response{cf}; '
                  f'{rows[run_id]["attenuation_db"]:.1f} dB',
            y_unit=y_unit, u_unit=u_unit, time_unit=_time_unit(plant))
        made[run_id] = [path]
    for plant in dict.fromkeys(r.split('/')[0] for r in arrays):
        ids = [r for r in arrays if r.startswith(plant + '/')]
        made[f'{plant}/convergence'] = [_convergence_figure(plant, ids, arrays, rows, figures,
                                                            running_attenuation_db)]
        first = arrays[ids[0]]
        half = first['y_ref'].size // 2
        signals = {'uncontrolled': first['y_ref'][half:]}
        for r in ids:
            signals[r.split('/', 1)[1]] = arrays[r]['y'][half:]
        y_unit = UNITS[plant][0]
        tone = 1.0 / (first['period'] * first['dt']) if first.get('period') else None
        # a tone far below Nyquist (the isolator's 0.143 against 10) would hug the left edge
        zoom = (0.0, 6.0 * tone) if tone and 6.0 * tone < 0.25 / first['dt'] else None
        made[f'{plant}/spectra'] = [plots.plot_spectrum(
            signals, first['dt'], figures / f'spectra-{plant}.png',
            title=f'{plant}: output spectrum before and after control (second half of each run)',
            y_unit=y_unit, freq_unit='Hz' if _time_unit(plant) == 's' else 'cycles per time unit',
            nperseg=min(8192 if zoom else 2048, half), tone=tone, xlim=zoom)]
    return made


def _convergence_figure(plant, ids, arrays, rows, figures, running):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 3.8))
    for i, r in enumerate(ids):
        arr = arrays[r]
        window = max(arr['period'] * 4, arr['y'].size // 100, 1)
        centres, db = running(arr['y_ref'], arr['y'], window)
        ax.plot(centres * arr['dt'], db, lw=1.2, color=f'C{i}',
                label=f'{r.split("/", 1)[1]} (final {rows[r]["attenuation_db"]:.1f} dB)')
        floor = rows[r].get('floor_db_expected')
        if floor is not None and math.isfinite(floor):   # the best the noise / dither allow
            ax.axhline(floor, color=f'C{i}', lw=0.9, ls='--', alpha=0.8,
                       label=f'{r.split("/", 1)[1]} expected floor {floor:.1f} dB')
    return _save_running_figure(fig, ax, plant, f'{plant}: convergence — running attenuation over '
                                'windows of ≥ 4 disturbance periods',
                                figures / f'convergence-{plant}.png')


def _save_running_figure(fig, ax, plant: str, title: str, path: Path) -> Path:
    """Label, finish and write a running-attenuation figure; returns its path."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(f'time ({_time_unit(plant)})')
    ax.set_ylabel('running attenuation (dB)')
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _scenario_figures(doc: dict, curves: dict, figures: Path) -> dict:
    """Seed 1's running attenuation of each scenario's runs, with the change marked."""
    made = {}
    for scen in doc.get('scenarios') or []:
        ids = [r['id'] for r in scen['runs'] if r['id'] in curves]
        if not ids:
            continue
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt

        dt = scen['change']['time'] / scen['change']['sample']
        fig, ax = plt.subplots(figsize=(9, 3.8))
        for i, rid in enumerate(ids):
            c = curves[rid]
            ax.plot(np.asarray(c['centres']) * dt, c['db'], lw=1.2, color=f'C{i}',
                    label=f'scheme {rid.rsplit("-", 1)[1]}')
        ax.axvline(scen['change']['time'], color='k', lw=0.8, ls='--', label='the change')
        path = _save_running_figure(
            fig, ax, scen['plant'], f'{scen["id"]}: {scen["change"]["param"]} × '
            f'{scen["change"]["factor"]:g} at sample {scen["change"]["sample"]} (seed 1)',
            figures / f'scenario-{scen["id"].replace("/", "-")}.png')
        made[f'{scen["id"]} (running attenuation, seed 1)'] = [path]
    return made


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


def _by_id(doc):
    return {r['id']: r for r in doc['runs']}


def _combine(verdicts: list[str]) -> str:
    if not verdicts:
        return 'not run'
    if len(set(verdicts)) == 1:
        return verdicts[0]
    return 'in part: ' + ', '.join(verdicts)


def _cmp_text(c: dict) -> str:
    short = f'{c["a"].split("/", 1)[1]} − {c["b"].split("/", 1)[1]}'
    if c['a'].split('/')[0] != 'isolator' or 'str' in c['a']:
        short = f'{c["a"].split("/")[0]}: ' + short
    paper = f', paper {c["paper_db"]:+.2f} dB' if c.get('paper_db') is not None else ''
    if not c['seeds']:      # every seed left out: no difference to state
        return (f'{short}: no paired seed{paper} ({c["verdict"]}), '
                f'{c.get("excluded_diverged", 0)} seed(s) left out as diverged')
    out = (f'{short} = {c["mean_db"]:+.2f} dB{ci(c["ci95"], 2)} over {c["seeds"]} paired seeds'
           f'{paper} ({c["verdict"]})')
    if c.get('excluded_diverged'):
        out += f', {c["excluded_diverged"]} seed(s) left out as diverged'
    return out


def conclusions(doc: dict) -> list[tuple[str, str, str]]:
    """(conclusion, verdict, evidence) for each of the paper's four conclusions.

    Each verdict comes from the paired comparisons of ``doc['comparisons']`` (their 95 %
    intervals, see :func:`anc_control.stats.verdict`); a conclusion resting on several
    comparisons agrees (disagrees) only if all of them do, else it is "in part".
    """
    comps = doc.get('comparisons')
    if comps is None:
        comps = comparisons(doc['runs'])
    rows = _by_id(doc)
    iso = 'isolator/pdc-online-'

    def find(a=None, b=None, prefix=None):
        return [c for c in comps if (a is None or c['a'] == a) and (b is None or c['b'] == b)
                and (prefix is None or c['a'].startswith(prefix))]

    out = []
    sel = [c for c in comps if c['a'].endswith('/str')]
    ev = []
    for c in sel:
        s, p = rows.get(c['a']), rows.get(c['b'])
        text = _cmp_text(c)
        if s and p:
            text += (f'; convergence (mean over seeds) STR {num(s.get("convergence_s_mean"), 2)} '
                     f'vs {p["id"].split("/", 1)[1]} {num(p.get("convergence_s_mean"), 2)} '
                     f'{_time_unit(s["plant"])}')
        ev.append(text)
    out.append(('1. The STR outperforms the PDC: more attenuation and faster convergence in every example.',
                _combine([c['verdict'] for c in sel]), '; '.join(ev) or 'no runs'))
    sel = find(iso + 'B', 'isolator/pdc-offline-C')
    out.append(('2. Online FxLMS tuning beats offline tuning by the direct LMS (Fig. 10 vs Fig. 8).',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    sel = find(iso + 'B', iso + 'A') + find(iso + 'C', iso + 'A')
    out.append(('3. Dithering schemes B and C improve on scheme A.',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    sel = find(iso + 'B', iso + 'A') + find(iso + 'B', iso + 'C') + find(iso + 'B', 'isolator/pdc-offline-C')
    out.append(('4. On the isolator, the PDC of Fig. 4 (online FxLMS, scheme B) is the best PDC.',
                _combine([c['verdict'] for c in sel]), '; '.join(map(_cmp_text, sel)) or 'no runs'))
    return out


def _model_drift(row: dict | None) -> tuple[float, float, float, float] | None:
    """(first, last, min, max) of a PDC run's model gain ratio at the tone over its run."""
    hist = [h for h in (row or {}).get('model_at_tone_history', []) if math.isfinite(h[1])]
    if not hist:
        return None
    ratios = [h[1] for h in hist]
    return ratios[0], ratios[-1], min(ratios), max(ratios)


def _mechanism_str(rows: dict, comps: list) -> str:
    best = [c['b'] for c in comps if c['a'] == 'isolator/str']
    s, b = rows.get('isolator/str'), rows.get(best[0]) if best else None
    if not (s and b):
        return ''
    return ('the STR\'s one-step minimum-variance law cancels the predicted output at every '
            'sample, so only the sensor noise limits it (isolator: expected floor '
            f'{num(s.get("floor_db_expected_mean"))} dB), while a PDC must inject a dither that '
            'reaches y and adapts its filter by small gradient steps: the best isolator PDC '
            f'({b["id"].split("/", 1)[1]}) ends at {num(b.get("attenuation_db_mean"))} dB '
            f'against its dither floor of {num(b.get("floor_db_expected_mean"))} dB')


def _mechanism_offline(rows: dict) -> str:
    off, b = rows.get('isolator/pdc-offline-C'), rows.get('isolator/pdc-online-B')
    if not (off and b and 'model_gain_ratio_at_tone' in off):
        return ''
    kappa = load_experiment('isolator').get('pdc', {}).get('loop_gain', 1.0)
    return ('offline tuning copies an inverse model learned on the plant model, and its model '
            '(identified with the FIR notch, which offline tuning keeps) has '
            f'{num(off["model_gain_ratio_at_tone"], 2)}× the true gain at the tone with '
            f'{num(off["model_phase_error_deg_at_tone"], 0)}° phase error (seed 1), so the copy '
            f'is mis-scaled and needs the reduced loop gain κ = {kappa:g} to stay stable; online '
            'FxLMS adapts on the measured y itself, where a model error costs speed, not the '
            f'final level (scheme B\'s model: {num(b.get("model_gain_ratio_at_tone"), 2)}×, '
            f'{num(b.get("model_phase_error_deg_at_tone"), 0)}°)')


def _mechanism_schemes(rows: dict) -> str:
    a = _model_drift(rows.get('isolator/pdc-online-A'))
    b = _model_drift(rows.get('isolator/pdc-online-B'))
    if a is None or b is None:
        return ''
    if abs(a[1] - 1.0) > abs(b[1] - 1.0):
        return ('scheme A regresses on u = c + δ, and c is built from d̂, so it is correlated '
                'with the disturbance left in y: as c grows, A\'s model gain at the tone goes '
                f'from {a[0]:.2f}× to {a[1]:.2f}× the true plant\'s over the run (seed 1), '
                f'while B\'s, regressing on the dither alone, stays within {b[2]:.2f}–{b[3]:.2f}×; '
                'the worse model gives a worse disturbance estimate and a worse filtered-x')
    return ('the models at the tone do not explain the difference here: A\'s gain ratio ends at '
            f'{a[1]:.2f}×, B\'s at {b[1]:.2f}× (seed 1)')


def _mechanism_best(rows: dict, comps: list) -> str:
    def find(a, b):
        return [c for c in comps if c['a'] == 'isolator/pdc-' + a and c['b'] == 'isolator/pdc-' + b]
    bc = find('online-B', 'online-C')
    if not bc:
        return ''
    out = ('B and C identify on the same dither; under a stationary tone they differ only by C\'s '
           'copy of the controller output\'s response, which changes little '
           f'({bc[0]["mean_db"]:+.2f} dB B − C)')
    others = find('online-B', 'online-A') + find('online-B', 'offline-C')
    if others and all(c['verdict'] == 'agree' for c in others):
        out += '; B beats A and offline C for the reasons of conclusions 2 and 3'
    return out


def mechanisms(doc: dict) -> list[str]:
    """One sentence per conclusion of :func:`conclusions`: the mechanism behind its verdict,
    with the study's own numbers ('' where the runs that show it are missing)."""
    rows = _by_id(doc)
    comps = doc.get('comparisons') or comparisons(doc['runs'])
    return [_mechanism_str(rows, comps), _mechanism_offline(rows), _mechanism_schemes(rows),
            _mechanism_best(rows, comps)]


def conclusions_markdown(doc: dict) -> str:
    """The verdict list of the report and the README, with the rule that produced it and the
    mechanism behind each verdict."""
    rule = doc.get('verdict_rule', VERDICT_RULE)
    command = doc.get('command', 'anc study')
    lines = [f'Verdicts from {rule}; produced by '
             f'`{command}`:', '']
    for (text, verdict, evidence), why in zip(conclusions(doc), mechanisms(doc), strict=True):
        lines.append(f'- {text} — **{verdict}**: {evidence}.')
        if why:
            lines.append(f'  *Mechanism:* {why[0].upper() + why[1:]}.')
    return '\n'.join(lines)


def _parameters_section() -> str:
    lines = []
    for plant in EXPERIMENTS:
        cfg = load_experiment(plant)
        lines.append(f'**{plant}** (`config/{plant}.yaml`):\n')
        for node in ('plant', *CONTROLLERS, 'dither'):
            params = cfg.get(node, {})
            text = ', '.join(f'{k}={v}' for k, v in params.items())
            lines.append(f'- `{node}`: {text}')
        lines.append('')
    sweep = Path(__file__).resolve().parent.parent / 'docs' / 'sweep' / 'README.md'
    if sweep.is_file():
        lines.append('The PDC defaults come from the sensitivity sweep in `docs/sweep/` '
                     '(`scripts/sweep_pdc.py`); its summary:\n')
        lines.append(sweep.read_text(encoding='utf-8').strip())
    return '\n'.join(lines)


def _report_notes(doc: dict) -> list[str]:
    """The report's notes under the results table: runs that beat their floor, the duct
    figures of the paper, and the PDC's plant model at the tone."""
    parts: list[str] = []
    errors = doc.get('errors') or []
    if errors:
        parts.append('## Errors of the study\n')
        parts.append('A seed that beats its exact floor (by more than the interval of the margin) '
                     'is a bug of the simulation or of the metrics, not a result:\n')
        parts += [f'- {e}' for e in errors]
        parts.append('')
    notes = [r for r in doc['runs'] if r.get('paper_note')]
    if notes:
        parts.append('## The duct figures of the paper\n')
        for r in notes:
            parts.append(f'- `{r["id"]}`: {r["paper_note"]}; we measured (dB, mean [95 % CI]) '
                         f'{_mean_cell(r)}.')
        parts.append('')
    models = model_table(doc)
    if models:
        parts.append('## The PDC\'s plant model at the disturbance frequency\n')
        parts.append('Seed 1, at the end of the run: the gain of the plant model the PDC runs (its '
                     'pole-guarded copies; more than 90° off at the tone is labelled model off) '
                     'at the disturbance tone divided by the true plant\'s, and the phase error. The '
                     'controller needs the model right at the tone; a model with the wrong gain or '
                     'phase there mistunes the FxLMS and mis-estimates the disturbance. The last '
                     'column is that estimate against the truth: 20·log10(rms(d̂ − d) / rms(d)) over '
                     'the last 10 % of the run, from the bag\'s `pdc/d_hat` and `plant/d` '
                     '(`anc bag info` prints it too); it includes the sensor noise, which d̂ '
                     'contains and d does not.\n')
        parts.append(models)
        parts.append('')
    return parts


def _report(doc: dict, figs: dict, out: Path) -> str:
    from anc_suite.study.scenarios import scenarios_section

    rows = _by_id(doc)
    parts = ['# anc_suite study: STR vs PDC (J. Shaw), reproduced through the node graph\n',
             f'Created {doc["created"]} by `{doc["command"]}` in {doc["elapsed_s"]} s '
             f'({"quick, shortened runs" if doc["quick"] else "full-length runs"}; {doc["seeds"]} seed(s)). '
             'Seed 1 of every run went through the ROS 2 node graph (plant, controller, dither, '
             'recorder in one process, lockstep); its numbers and the figures were computed from its '
             'bag. The other seeds ran in-process (`anc_compose.simulate`, sample for sample '
             'identical to the graph) as independent jobs.\n',
             '## Results\n', results_table(doc), '',
             f'Every run starts from {doc.get("start", "rest")} (plant at rest, zero weights, the '
             'disturbance switched on at k = 0, as the paper). '
             'our dB rms = mean over the seeds that did not diverge of 20·log10(RMS y uncontrolled / RMS y '
             'controlled) over the final 10 % of the run (uncontrolled run with the same seeds), with its '
             '95 % Student-t interval; our dB p-p = the paper\'s measure, 20·log10 of the peak-to-peak '
             'of y uncontrolled over controlled over the last disturbance period, mean and interval '
             'likewise ((p-p) marks a paper figure that is such a ratio). seed 1 dB = the node-graph run, '
             'the one in the bag. floor dB: exact = by superposition (a plant copy with the same seeds '
             'driven by the controller output without the dither; what the noise and the dither leave), '
             'linearised = the sensor-noise variance plus the dither variance through the plant\'s linear '
             'u→y impulse response. Label: seed 1\'s, from the 95 % interval of the running '
             'attenuation\'s change over the second half. Convergence = '
             'time after which the running attenuation stays within 3 dB of its final value. '
             'Peak-to-peak over the first and last disturbance period.\n',
             f'- Seeds: {doc.get("seed_rule", "")}.',
             f'- Diverged: {doc.get("diverged_rule", DIVERGED_RULE)}.',
             f'- Converged: {doc.get("converged_rule", CONVERGED_RULE)}.',
             f'- Floor: {doc.get("floor_rule", FLOOR_RULE)}.', '']
    parts += _report_notes(doc)
    parts.append('## Paired comparisons\n')
    parts.append(comparisons_table(doc))
    parts.append('')
    parts.append('## The paper\'s conclusions against our numbers\n')
    parts.append(conclusions_markdown(doc))
    parts.append('')
    scen = scenarios_section(doc)
    if scen:
        parts.append(scen)
    sens = sensitivity_table(doc)
    if sens:
        parts.append('## STR sensitivity: what sets the isolator\'s 40 dB\n')
        parts.append('The STR on the isolator against the sensor noise (`plant.noise_std`) and the u '
                     'limits (`plant.u_min/u_max` = `str.u_min/u_max`), every other setting as '
                     '`config/isolator.yaml`, in-process, over the first '
                     f'{min(doc["seeds"], SENSITIVITY_SEEDS)} seeds (each cell its own uncontrolled '
                     'run with the same noise_std). ' + _sensitivity_summary(doc) + '\n')
        parts.append(sens)
        parts.append('')
    saved = saved_scenario_study_section(out)
    if saved:
        parts.append(saved)
        parts.append('')
    parts.append('## Figures\n')
    for key, paths in figs.items():
        for p in paths:
            rel = Path(p).relative_to(out)
            caption = key
            if key in PAPER_FIGURE:
                caption = f'{key} — paper Fig. {PAPER_FIGURE[key]}'
            elif key in rows:
                caption = f'{key} — beyond the paper'
            parts.append(f'![{caption}]({rel})\n')
    parts.append('## Parameters and their justification\n')
    parts.append(_parameters_section())
    return '\n'.join(parts) + '\n'


README_BEGIN = '<!-- study-table:begin -->'
README_END = '<!-- study-table:end -->'
README_CONCLUSIONS_BEGIN = '<!-- study-conclusions:begin -->'
README_CONCLUSIONS_END = '<!-- study-conclusions:end -->'


def _replace_block(text: str, begin: str, end: str, body: str) -> str:
    head, rest = text.split(begin, 1)
    _old, tail = rest.split(end, 1)
    return f'{head}{begin}\n{body}\n{end}{tail}'


def update_readme(readme: Path, doc: dict) -> None:
    """Replace the results between the study markers of ``readme`` (and the verdicts between the
    conclusions markers, where the README has them)."""
    text = readme.read_text(encoding='utf-8')
    if README_BEGIN not in text or README_END not in text:
        raise ValueError(f'{readme}: no {README_BEGIN} … {README_END} markers')
    # no date here: the README is a user's guide (study.json has the date and the duration)
    body = (f'Produced by `{doc["command"]}` (its date and duration: '
            f'`results/study.json`):\n\n{results_table(doc)}\n\n'
            f'our dB = mean over the seeds that did not diverge, with its 95 % Student-t interval; '
            f'seed 1 dB = the node-graph run in the bag. Seeds: {doc.get("seed_rule", "")}. '
            f'Diverged: {doc.get("diverged_rule", DIVERGED_RULE)}. Converged: '
            f'{doc.get("converged_rule", CONVERGED_RULE)}. Floor: {doc.get("floor_rule", FLOOR_RULE)}. '
            f'Start: from {doc.get("start", "rest")}. dB p-p = the paper\'s measure (peak-to-peak over '
            f'the last disturbance period); (p-p) marks a paper figure that is such a ratio.')
    if doc.get('errors'):
        body += '\n\n**Errors of the study:** ' + '; '.join(doc['errors']) + '.'
    if doc.get('comparisons'):
        body += '\n\nPaired comparisons (the same seeds):\n\n' + comparisons_table(doc)
    sens = sensitivity_table(doc)
    if sens:
        body += ('\n\nSTR sensitivity on the isolator (sensor noise_std × u limits, every other '
                 'setting as `config/isolator.yaml`):\n\n' + sens)
    text = _replace_block(text, README_BEGIN, README_END, body)
    if README_CONCLUSIONS_BEGIN in text and README_CONCLUSIONS_END in text:
        text = _replace_block(text, README_CONCLUSIONS_BEGIN, README_CONCLUSIONS_END,
                              conclusions_markdown(doc))
    readme.write_text(text, encoding='utf-8')


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------



# ----------------------------------------------------------------------------------------------
# the scenario study (anc study --scenarios): its figures and its section of report.md
# ----------------------------------------------------------------------------------------------

SCENARIO_STUDY_BEGIN = '<!-- scenario-study:begin -->'
SCENARIO_STUDY_END = '<!-- scenario-study:end -->'


def _rise(row: dict) -> float:
    """Controlled output after re-convergence against before the change, dB (from the means)."""
    a, b = row.get('y_rms_after_mean'), row.get('y_rms_before_mean')
    if not a or not b:
        return math.nan
    return 20.0 * math.log10(a / b)


def scenario_study_figures(doc: dict, curves: dict, figures: Path) -> dict:
    """One figure per plant: the running attenuation through the change of every scenario (one
    panel each), one curve per controller (mean over the seeds that did not diverge)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    made: dict = {}
    plants = list(dict.fromkeys(r['plant'] for r in doc['rows']))
    change = {(u['plant'], u['scenario']): u['change_s'] for u in doc['uncontrolled']}
    for plant in plants:
        scens = list(dict.fromkeys(r['scenario'] for r in doc['rows'] if r['plant'] == plant))
        ctrls = list(dict.fromkeys(r['controller'] for r in doc['rows'] if r['plant'] == plant))
        fig, axes = plt.subplots(len(scens), 1, figsize=(9, 2.1 * len(scens) + 0.6),
                                 sharex=True, squeeze=False)
        for ax, scen in zip(axes[:, 0], scens, strict=True):
            for i, ctrl in enumerate(ctrls):
                cs = curves.get((plant, scen, ctrl))
                if not cs:
                    continue
                t = cs[0][0]
                k = min(len(c[1]) for c in cs)
                db = np.mean([c[1][:k] for c in cs], axis=0)
                ax.plot(t[:k], db, lw=1.1, color=f'C{i}', label=ctrl)
            ax.axvline(change[(plant, scen)], color='k', lw=0.8, ls='--')
            ax.set_ylabel(f'{scen}\n(dB)', fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(loc='lower left', fontsize=7, ncol=len(ctrls))
        axes[0, 0].set_title(f'{plant}: running attenuation through the change (dashed), mean '
                             f'over {doc["seeds"]} seeds')
        axes[-1, 0].set_xlabel(f'time ({_time_unit(plant)})')
        fig.tight_layout()
        path = figures / f'scenarios-{plant}.png'
        fig.savefig(path, dpi=100)
        plt.close(fig)
        made[plant] = str(path)
    return made


def scenario_study_table(doc: dict, plant: str) -> str:
    """Markdown table of one plant's scenario × controller rows."""
    unit = 'time units' if plant == 'isolator' else 's'
    unc = {u['scenario']: u['uncontrolled_change_db'] for u in doc['uncontrolled']
           if u['plant'] == plant}
    lines = [f'| scenario (uncontrolled change) | controller | dB before | dB after [95 % CI] | '
             f'y after − before (dB) | re-convergence ({unit}) | peak excursion (dB) | diverged |',
             '|---|---|---|---|---|---|---|---|']
    for r in doc['rows']:
        if r['plant'] != plant:
            continue
        lines.append(f'| {r["scenario"]} ({unc.get(r["scenario"], math.nan):+.1f} dB) | '
                     f'`{r["controller"]}` | {num(r["db_before_mean"])} | '
                     f'{num(r["db_after_mean"])}{ci(r["db_after_ci95"])} | {num(_rise(r))} | '
                     f'{num(r["reconvergence_s"], 2 if plant != "isolator" else 0)} | '
                     f'{num(r["peak_excursion"])} | {r["diverged"]}/{r["seeds"]} |')
    return '\n'.join(lines)


def _fixed_loss(row: dict) -> float:
    """A fixed baseline's rise after the change (dB): from the means; +inf when it diverged on
    most seeds (its output after the change at or above the uncontrolled one: it lost all of
    its attenuation, and more)."""
    if row['diverged'] * 2 > row['seeds']:
        return math.inf
    return _rise(row)


def scenario_acceptance(doc: dict) -> dict:
    """The issue's checks on the rows: after each jump, STR and PDC-B back within 3 dB (mean
    y rms after re-convergence against before); per plant, the scenarios where a fixed
    baseline rises by >= 6 dB (or diverges on most seeds) while the same controller adapting
    stays within 3 dB without diverging on any seed (``fixed`` against ``pdc-B``, ``fixed-str``
    against ``str``: the difference is the adaptation alone)."""
    by = {(r['plant'], r['scenario'], r['controller']): r for r in doc['rows']}
    plants = list(dict.fromkeys(r['plant'] for r in doc['rows']))
    out: dict = {'jump': {}, 'matters': {}}
    for p in plants:
        jump = {c: _rise(by[(p, 'jump', c)]) for c in ('str', 'pdc-B', 'fixed', 'fixed-str')
                if (p, 'jump', c) in by}
        out['jump'][p] = jump
        hits = []
        for (pp, s, c), r in by.items():
            if pp != p or c not in ('fixed', 'fixed-str'):
                continue
            loss = _fixed_loss(r)
            twin = {'fixed': 'pdc-B', 'fixed-str': 'str'}[c]
            adapt = {a: _rise(by[(p, s, a)]) for a in (twin,) if (p, s, a) in by}
            ok = [a for a, v in adapt.items() if math.isfinite(v) and v <= 3.0
                  and not by[(p, s, a)]['diverged']]
            if loss >= 6.0 and ok:
                hits.append({'scenario': s, 'fixed': c, 'fixed_rise_db': loss,
                             'adaptive': {a: adapt[a] for a in ok}})
        out['matters'][p] = hits
    return out


def _acceptance_lines(doc: dict) -> list[str]:
    acc = scenario_acceptance(doc)
    lines = []
    for p, jump in acc['jump'].items():
        if not jump:
            continue
        cells = ', '.join(f'`{c}` {v:+.1f} dB' for c, v in jump.items() if math.isfinite(v))
        ok = all(math.isfinite(jump.get(c, math.nan)) and jump[c] <= 3.0 for c in ('str', 'pdc-B'))
        lines.append(f'- {p}, jump: y after re-convergence against before: {cells} — STR and '
                     f'PDC-B {"both within" if ok else "NOT both within"} 3 dB.')
    for p, hits in acc['matters'].items():
        if hits:
            txt = '; '.join(
                f'{h["scenario"]}: `{h["fixed"]}` '
                + ('diverged on most seeds' if math.isinf(h['fixed_rise_db'])
                   else f'{h["fixed_rise_db"]:+.1f} dB')
                + ', ' + ', '.join(f'`{a}` {v:+.1f} dB' for a, v in h['adaptive'].items())
                for h in hits)
            lines.append(f'- {p}: adaptation matters (a frozen controller rises by ≥ 6 dB or '
                         f'diverges while the same controller adapting stays within 3 dB) in {txt}.')
        else:
            lines.append(f'- {p}: no scenario where a frozen controller rises by 6 dB or more while '
                         f'the same controller adapting stays within 3 dB.')
    return lines


def scenario_study_section(doc: dict, out: Path | None = None) -> str:
    """The report's section of the scenario study (between its markers)."""
    parts = [SCENARIO_STUDY_BEGIN, '## Beyond the paper: changing plants and disturbances\n',
             f'Created {doc["created"]} by `{doc["command"]}` in {doc["elapsed_s"]} s '
             f'({doc["where"]}, {doc.get("cpu_s", math.nan):.0f} CPU-s in the jobs; '
             f'{doc["seeds"]} seeds{", quick" if doc["quick"] else ""}). Each '
             'plant runs its nominal configuration (`config/<plant>.yaml`) to the scenario onset '
             '(the end of the study\'s nominal run), then each scenario of `config/scenarios.yaml` '
             'from there, in-process (`anc_compose.simulate`\'s loop, branched at the onset). '
             'Controllers: `str`, `pdc-B` (online, dither scheme B) and `fxlms` (feedforward on '
             '`plant/x`) adapt throughout; `fixed` is the PDC-B frozen at the end of its nominal '
             'run (`freeze`: plant model, disturbance model and FIR weights held), `fixed-str` '
             'the STR frozen likewise.\n',
             f'dB before = attenuation against the uncontrolled run of the same scenario and seed '
             f'over the final {doc["before_fraction"]:.0%} of the nominal part; dB after = over the '
             f'final {doc["after_fraction"]:.0%} of the part after the change; y after − before = '
             '20·log10 of the mean rms of the controlled output after re-convergence over its mean '
             'rms before (the uncontrolled level itself changes with the plant: the column in '
             'brackets is the uncontrolled output\'s change). Means over the seeds that did not '
             f'diverge; {doc["reconvergence_rule"]}; {doc["peak_rule"]}. Diverged = a non-finite '
             'output, or the controlled output at or above the uncontrolled one before or after '
             'the change. Rows: `results/scenarios.json`.\n', '### Checks\n']
    parts += _acceptance_lines(doc)
    parts.append('')
    for plant in dict.fromkeys(r['plant'] for r in doc['rows']):
        parts.append(f'### {plant}\n')
        parts.append(scenario_study_table(doc, plant))
        parts.append('')
        fig = doc.get('figures', {}).get(plant)
        if fig:
            rel = Path(fig).relative_to(out) if out is not None else Path(fig)
            parts.append(f'![{plant}: running attenuation through the change]({rel})\n')
    parts.append(SCENARIO_STUDY_END)
    return '\n'.join(parts)


def write_scenario_study_section(out: Path, doc: dict) -> Path:
    """Put the scenario study's section into ``out/report.md``: replace it where it is, else
    append it (a report without one, or no report yet)."""
    path = Path(out) / 'report.md'
    section = scenario_study_section(doc, Path(out))
    text = path.read_text(encoding='utf-8') if path.is_file() else ''
    if SCENARIO_STUDY_BEGIN in text and SCENARIO_STUDY_END in text:
        head, rest = text.split(SCENARIO_STUDY_BEGIN, 1)
        text = head + section + rest.split(SCENARIO_STUDY_END, 1)[1]
    else:
        text = (text.rstrip('\n') + '\n\n' if text else '') + section + '\n'
    path.write_text(text, encoding='utf-8')
    return path


def saved_scenario_study_section(out: Path) -> str:
    """The section of the scenario study saved in ``out/scenario_study.json`` ('' when none):
    ``anc study`` keeps it in the report it rewrites."""
    import json

    path = Path(out) / 'scenario_study.json'
    if not path.is_file():
        return ''
    return scenario_study_section(json.loads(path.read_text(encoding='utf-8')), Path(out))
