"""The study's conclusions: each of the paper's claims with the verdict of its paired comparison,
and the mechanisms behind them, from the rows."""
from __future__ import annotations

import math

from anc_compose.experiment import load_experiment
from anc_suite.study.aggregate import comparisons
from anc_suite.study.cells import ci, num
from anc_suite.study.runs import (
    VERDICT_RULE,
    _time_unit,
)

__all__ = ['conclusions', 'mechanisms', 'conclusions_markdown']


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
