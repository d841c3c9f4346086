"""The scenario study's report (``make scenarios``): its figures, a table per plant, the
acceptance lines and the section written into the README and the docs."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from anc_suite.study.cells import ci, num
from anc_suite.study.runs import (
    _time_unit,
)
from anc_suite.study.scenario_configs import DOCS, FROZEN_OF, JUDGED

__all__ = ['scenario_study_section', 'scenario_study_table', 'scenario_acceptance',
           'scenario_study_figures', 'write_scenario_study_section']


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
             f'y after − before (dB) | re-convergence ({unit}) | peak excursion (dB) | diverged | '
             f'model error at the tone (dB) | actions after the change |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for r in doc['rows']:
        if r['plant'] != plant:
            continue
        lines.append(f'| {r["scenario"]} ({unc.get(r["scenario"], math.nan):+.1f} dB) | '
                     f'`{r["controller"]}` | {num(r["db_before_mean"])} | '
                     f'{num(r["db_after_mean"])}{ci(r["db_after_ci95"])} | {num(_rise(r))} | '
                     f'{num(r["reconvergence_s"], 2 if plant != "isolator" else 0)} | '
                     f'{num(r["peak_excursion"])} | {r["diverged"]}/{r["seeds"]} | '
                     f'{num(r.get("model_error_db_mean"))} | {_actions(r.get("actions"))} |')
    return '\n'.join(lines)


def _actions(actions: dict | None) -> str:
    """The non-zero action counters of a row (summed over its seeds), or —."""
    parts = [f'{k.replace("supervisor_", "")} {v}' for k, v in (actions or {}).items() if v]
    return ', '.join(parts) or '—'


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
        jump = {c: _rise(by[(p, 'jump', c)]) for c in (*JUDGED, *FROZEN_OF)
                if (p, 'jump', c) in by}
        out['jump'][p] = jump
        hits = []
        for (pp, s, c), r in by.items():
            if pp != p or c not in FROZEN_OF:
                continue
            loss = _fixed_loss(r)
            twin = FROZEN_OF[c]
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
        ok = all(math.isfinite(jump.get(c, math.nan)) and jump[c] <= 3.0 for c in JUDGED)
        judged = ' and '.join(f'`{c}`' for c in JUDGED)
        lines.append(f'- {p}, jump: y after re-convergence against before: {cells} — {judged} '
                     f'{"all within" if ok else "NOT all within"} 3 dB.')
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
             'Configurations (`config/scenarios.yaml`): '
             + '; '.join(f'`{name}` {doc}'.rstrip() for name, doc in DOCS.items()) + '.\n',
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
