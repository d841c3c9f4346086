"""Non-stationary runs of the study: the disturbance changes mid-run and the controller must follow.

The paper's third conclusion — dithering schemes B and C improve on scheme A — is stated for a
non-stationary controller output. Under a stationary tone the prewhitened modelling regression
notches the tone out of both sides, so the tonal part of the controller output c leaves scheme
A's model input; what remains of c, and can correlate with the disturbance, is its non-tonal
part: the transients while the controller converges, and after the disturbance changes. A
scenario here steps a disturbance parameter of the plant at a stated sample, after the PDCs
have converged, and measures how each scheme comes back.

Each scenario is data (:data:`SCENARIOS`). Its runs go through :func:`anc_compose.simulate` as
jobs of the study's job runner (:func:`anc_suite.study.run_seed_group`); the metrics of one seed
come from :func:`scenario_metrics`, the rows and the paired comparisons over the seeds from
:func:`scenario_rows` and :func:`scenario_comparisons`, the report's section from
:func:`scenarios_section`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from anc_suite.study.cells import ci, num

__all__ = ['SCENARIOS', 'Scenario', 'AFTER_FRACTION', 'RECONVERGENCE_RULE', 'scenario_overrides',
           'scenario_metrics', 'scenario_rows', 'scenario_comparisons', 'scenario_table',
           'scenario_comparisons_table', 'scenarios_section']

#: the attenuation after the change is measured over this final fraction of the post-change
#: segment (a quarter: 2000 samples, 14 disturbance periods, of the full run's 8000)
AFTER_FRACTION = 0.25

RECONVERGENCE_RULE = (
    're-convergence time = samples from the change to the start of the first running-attenuation '
    'window (windows of the study\'s running attenuation, laid from the change on) whose '
    'attenuation is at least the after-change attenuation (over the final quarter of the '
    'post-change segment) minus 1 dB; 0 = it never fell more than 1 dB below that level. A seed '
    'has not re-converged when its post-change running attenuation has not flattened (the '
    'converged rule applied to the post-change segment) or never comes that close; it is counted, '
    'not averaged. A diverged seed (the diverged rule, over the whole run or the part before the '
    'change) is counted as diverged, never averaged into any figure')


@dataclass(frozen=True)
class Scenario:
    """A run whose disturbance changes at ``change_sample``: ``param`` of the plant becomes
    ``factor`` × its configured value; the run goes on to ``samples``. ``quick`` = the
    (change_sample, samples) of ``anc study --quick``. ``base`` = the study run id of each
    scheme whose configuration the scenario repeats (its seeds and settings): when the
    change comes at the study's run length, that run's metrics come from the scenario run's
    samples before the change (the plant's schedule has not acted yet: the same samples)."""

    id: str
    plant: str
    param: str
    factor: float
    change_sample: int
    samples: int
    quick: tuple[int, int]
    schemes: tuple[str, ...]
    description: str
    why: str

    def lengths(self, quick: bool) -> tuple[int, int]:
        """(change sample, samples) of the full or the quick study."""
        return self.quick if quick else (self.change_sample, self.samples)

    def base(self, scheme: str) -> str:
        return f'{self.plant}/pdc-online-{scheme}'

    def run_id(self, scheme: str) -> str:
        return f'{self.id}/pdc-online-{scheme}'


SCENARIOS = (
    Scenario(
        id='isolator/disturbance-step', plant='isolator', param='disturbance_frequency_hz',
        factor=0.95, change_sample=20000, samples=28000, quick=(3000, 6000),
        schemes=('A', 'B', 'C'),
        description=('the disturbance tone steps down by 5 % in frequency (phase-continuous) at '
                     'the end of the study\'s run, after the PDCs have converged, and the run goes '
                     'on for 57 periods; PDC online FxLMS, schemes A, B and C, every other setting '
                     'as config/isolator.yaml'),
        why=('−5 % moves the tone from the first mode\'s peak to about its lower half-power point '
             '(uncontrolled output −3.2 dB, so the tone stays well above the dither floor), where '
             'the plant\'s u→y phase at the tone is 42° from the old one at almost the same gain '
             '(×0.92): the controller output must take a new phase relative to the disturbance, '
             'so its weights must re-converge, and the plant model must be right at the new tone. '
             'Measured alternatives: +5 % crosses the −90° point and the gain falls to ×0.45 (the '
             'FxLMS slows about 5×), and up to 4 of 10 seeds of B and C had not flattened 8,000-'
             '10,000 samples later; ±10 % leaves the resonance (uncontrolled −7.5 to −8 dB; B and C '
             'still climbing 10,000 samples later, 3 seeds); an amplitude step (×2, ×0.5; 3 seeds) '
             'changes c only in scale, which the linear FIR follows with the same weights: the '
             'levels moved with the disturbance-to-dither ratio, and there was little to re-learn')),
)


def _by_id() -> dict:
    return {s.id: s for s in SCENARIOS}


def scenario_overrides(scen: Scenario, base_plant: dict, change_sample: int, dt: float) -> dict:
    """The plant-section overrides that make the change: a one-event schedule in the plant node's
    flat form. The event acts over the sample interval (k0 − 1, k0], so y(k0) (and d(k0)) is the
    first output with the new value; y(0) … y(k0 − 1) are those of the unchanged run."""
    value = float(base_plant[scen.param]) * scen.factor
    return {'schedule_param': [scen.param], 'schedule_time_s': [(change_sample - 1) * dt],
            'schedule_value': [value]}


def scenario_metrics(y_ref, y, u, change_sample: int, window: int) -> dict:
    """The metrics of one seed of a scenario run, from its arrays.

    ``attenuation_before_db``: over the final 10 % of the samples before the change (the study's
    attenuation of the unchanged run); ``converged_before``: the converged rule on that part;
    ``attenuation_after_db``: over the final :data:`AFTER_FRACTION` of the samples from the
    change on; ``reconverged`` and ``reconvergence_samples`` (:func:`anc_control.metrics.
    reconvergence` on the running attenuation in ``window``-sample windows from the change);
    ``diverged``: the diverged rule over the whole run or over the part before the change.
    """
    from anc_control.metrics import (
        attenuation_db,
        flat_trend,
        is_diverged,
        reconvergence,
        running_attenuation_db,
        trend_label,
    )

    y_ref, y, u = (np.asarray(a, dtype=np.float64) for a in (y_ref, y, u))
    k0, n = int(change_sample), int(y.size)
    diverged = bool(is_diverged(y_ref, y, u) or is_diverged(y_ref[:k0], y[:k0], u[:k0]))
    centres, db = running_attenuation_db(y_ref[:k0], y[:k0], window)
    before = attenuation_db(y_ref[:k0], y[:k0])
    after = attenuation_db(y_ref[k0:], y[k0:], AFTER_FRACTION)
    _c, db_after = running_attenuation_db(y_ref[k0:], y[k0:], window)
    r = reconvergence(db_after, after, window, n - k0)
    return {'attenuation_before_db': float(before), 'attenuation_after_db': float(after),
            'converged_before': trend_label(flat_trend(centres, db, k0)[1]) == 'converged'
                                and not diverged,
            'reconverged': bool(r['reconverged']) and not diverged,
            'reconvergence_samples': r['samples'] if not diverged else None,
            'diverged': diverged, 'samples': n, 'change_sample': k0, 'window': int(window)}


# ----------------------------------------------------------------------------------------------
# over the seeds
# ----------------------------------------------------------------------------------------------

def _values(ms: list, key: str) -> list[float]:
    """Per seed (None = missing): the value, NaN where the seed diverged (or, for the
    re-convergence, did not re-converge)."""
    out = []
    for m in ms:
        if m is None or m['diverged']:
            out.append(math.nan)
        elif key == 'reconvergence_samples':
            out.append(float(m[key]) if m['reconverged'] else math.nan)
        else:
            out.append(float(m[key]))
    return out


def scenario_rows(per_seed: dict, seeds: int, quick: bool) -> list[dict]:
    """The ``scenarios`` entries of study.json: one per scenario, its runs (one per scheme)
    with means and 95 % intervals over the seeds, and its paired comparisons.

    ``per_seed[(run id, seed)]`` holds :func:`scenario_metrics` (plus the plant's ``dt``)."""
    from anc_control.stats import mean_ci

    out = []
    for scen in SCENARIOS:
        if not any((scen.run_id(s), 0) in per_seed for s in scen.schemes):
            continue
        k0, n = scen.lengths(quick)
        step = next(float(m['dt']) for (key, _s), m in per_seed.items()
                    if key.startswith(scen.id + '/'))
        runs, window = [], None
        for scheme in scen.schemes:
            rid = scen.run_id(scheme)
            ms = [per_seed.get((rid, s)) for s in range(seeds)]
            present = [m for m in ms if m is not None]
            window = window or (present[0]['window'] if present else None)
            row: dict[str, Any] = {'id': rid, 'scheme': scheme, 'base': scen.base(scheme),
                                   'seeds': len(present)}
            for key in ('attenuation_before_db', 'attenuation_after_db', 'reconvergence_samples'):
                vals = _values(ms, key)
                row[f'{key}_mean'], row[f'{key}_ci95'] = mean_ci([v for v in vals if math.isfinite(v)])
                row[f'{key}_seeds'] = [None if not math.isfinite(v) else round(v, 4) for v in vals]
            lost = [x - y for x, y in zip(row['attenuation_after_db_seeds'],
                                          row['attenuation_before_db_seeds'], strict=True)
                    if x is not None and y is not None]
            row['attenuation_change_db_mean'], row['attenuation_change_db_ci95'] = mean_ci(lost)
            row['reconvergence_s_mean'] = row['reconvergence_samples_mean'] * step
            row['reconvergence_s_ci95'] = [v * step for v in row['reconvergence_samples_ci95']]
            row['diverged'] = sum(1 for m in present if m['diverged'])
            row['diverged_seeds'] = [s + 1 for s, m in enumerate(ms) if m is not None and m['diverged']]
            row['not_reconverged'] = sum(1 for m in present if not m['diverged'] and not m['reconverged'])
            row['not_reconverged_seeds'] = [s + 1 for s, m in enumerate(ms) if m is not None
                                            and not m['diverged'] and not m['reconverged']]
            row['converged_before_seeds'] = sum(1 for m in present if m['converged_before'])
            runs.append(row)
        out.append({'id': scen.id, 'plant': scen.plant, 'scenario': scen.id.split('/', 1)[1],
                    'description': scen.description, 'why': scen.why,
                    'change': {'param': scen.param, 'factor': scen.factor,
                               'sample': k0, 'time': k0 * step, 'samples': n,
                               'samples_after': n - k0, 'window': window,
                               'after_window': max(1, int(round(AFTER_FRACTION * (n - k0)))),
                               'quick': quick},
                    'runs': runs, 'comparisons': scenario_comparisons(runs, window)})
    return out


#: (a, b) of each paired comparison, in the paper's sense: a improves on b
PAIRS = (('B', 'A'), ('C', 'A'), ('B', 'C'))


def scenario_comparisons(runs: list[dict], window: int | None) -> list[dict]:
    """Paired differences a − b over the same seeds for the after-change attenuation (claim:
    > 0 dB) and the re-convergence time (claim: < 0, a re-converges sooner; "no difference"
    = the interval inside ± one running window, the time's resolution). Seeds where either
    diverged, or for the time either did not re-converge, are left out and counted."""
    from anc_control.stats import EQUIVALENCE_DB, paired_difference, verdict

    by = {r['scheme']: r for r in runs}
    out = []
    for a, b in PAIRS:
        if a not in by or b not in by:
            continue
        ra, rb = by[a], by[b]
        for metric, sign, eq in (('attenuation_after_db', 1, EQUIVALENCE_DB),
                                 ('reconvergence_samples', -1, float(window or 0))):
            va = [math.nan if v is None else v for v in ra[f'{metric}_seeds']]
            vb = [math.nan if v is None else v for v in rb[f'{metric}_seeds']]
            k = min(len(va), len(vb))
            d = paired_difference(va[:k], vb[:k])
            c = {'a': ra['id'], 'b': rb['id'], 'metric': metric,
                 'claim': (f'scheme {a} attenuates more than scheme {b} after the change'
                           if sign > 0 else f'scheme {a} re-converges sooner than scheme {b}'),
                 'ci95': d['ci95'], 'seeds': d['seeds'], 'excluded': d['excluded'],
                 'verdict': verdict(d['ci95'], sign, eq)}
            if metric == 'attenuation_after_db':
                c['mean_db'] = d['mean_db']
            else:
                c['mean'] = d['mean_db']
            out.append(c)
    return out


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------

def scenario_table(scen: dict) -> str:
    """Markdown table of one scenario's runs."""
    unit = 'time units' if scen['plant'] == 'isolator' else 's'
    lines = ['| run | dB before the change | dB after the change | after − before (dB) | '
             f're-convergence (samples) | re-convergence ({unit}) | seeds | converged before | '
             'diverged | not re-converged |', '|---|---|---|---|---|---|---|---|---|---|']
    for r in scen['runs']:
        lines.append(
            f'| `{r["id"]}` | '
            f'{num(r["attenuation_before_db_mean"])}{ci(r["attenuation_before_db_ci95"])} | '
            f'{num(r["attenuation_after_db_mean"])}{ci(r["attenuation_after_db_ci95"])} | '
            f'{num(r["attenuation_change_db_mean"])}{ci(r["attenuation_change_db_ci95"])} | '
            f'{num(r["reconvergence_samples_mean"], 0)}{ci(r["reconvergence_samples_ci95"], 0)} | '
            f'{num(r["reconvergence_s_mean"])}{ci(r["reconvergence_s_ci95"])} | {r["seeds"]} | '
            f'{r["converged_before_seeds"]}/{r["seeds"]} | {r["diverged"]} | '
            f'{r["not_reconverged"]} |')
    return '\n'.join(lines)


def scenario_comparisons_table(scen: dict) -> str:
    """Markdown table of one scenario's paired comparisons."""
    lines = ['| claim | a − b | metric | mean [95 % CI] | seeds | verdict |',
             '|---|---|---|---|---|---|']
    for c in scen['comparisons']:
        dB = c['metric'] == 'attenuation_after_db'
        mean = c['mean_db'] if dB else c['mean']
        unit = 'dB' if dB else 'samples'
        digits = 2 if dB else 0
        seeds = f'{c["seeds"]}' + (f' ({c["excluded"]} left out)' if c['excluded'] else '')
        lines.append(f'| {c["claim"]} | `{c["a"].rsplit("-", 1)[1]}` − `{c["b"].rsplit("-", 1)[1]}` | '
                     f'{"after-change dB" if dB else "re-convergence"} | '
                     f'{num(mean, digits)}{ci(c["ci95"], digits)} {unit} | {seeds} | '
                     f'**{c["verdict"]}** |')
    return '\n'.join(lines)


def _summary(scen: dict) -> str:
    """One generated sentence on what the change cost each scheme and how it came back."""
    parts = []
    for r in scen['runs']:
        lost, rec = r['attenuation_change_db_mean'], r['reconvergence_samples_mean']
        if not math.isfinite(lost):
            continue
        text = (f'scheme {r["scheme"]} ends {abs(lost):.1f} dB {"below" if lost < 0 else "above"} '
                f'its level before the change')
        if math.isfinite(rec):
            text += (' and is never more than 1 dB below its new level after the change'
                     if rec == 0 else
                     f' and comes back to within 1 dB of its new level {rec:.0f} samples after '
                     f'the change (mean)')
        parts.append(text)
    return ('; '.join(parts)[0].upper() + '; '.join(parts)[1:] + '.') if parts else ''


def scenarios_section(doc: dict) -> str:
    """The report's section on the non-stationary runs ('' when the study ran none)."""
    scens = doc.get('scenarios') or []
    if not scens:
        return ''
    parts = ['## Conclusion 3 under its own condition: a change of the disturbance\n',
             'The paper finds dithering schemes B and C better than scheme A "for the case when the '
             'controller output is non-stationary". Under a stationary tone the prewhitened '
             'modelling regression notches the tone out of both sides, so the tonal part of the '
             'controller output c does not reach scheme A\'s model; what can still bias it is c\'s '
             'non-tonal part, correlated with the disturbance: while converging, and after the '
             'disturbance changes. These runs change the disturbance after the PDCs have '
             'converged and measure how each scheme comes back. In-process '
             '(`anc_compose.simulate`, sample for sample the node graph), seeds as in the main '
             'table.\n']
    for scen in scens:
        ch = scen['change']
        parts.append(f'### `{scen["id"]}`\n')
        parts.append(f'{scen["description"][0].upper()}{scen["description"][1:]}. '
                     f'`plant.{ch["param"]}` × {ch["factor"]:g} from sample {ch["sample"]} '
                     f'(time {ch["time"]:g}; y({ch["sample"]}) is the first output with the new '
                     f'value); the run ends at {ch["samples"]} samples'
                     f'{" (quick study: shortened)" if ch.get("quick") else ""}.\n')
        parts.append(f'Why this size: {scen["why"]}.\n')
        parts.append(scenario_table(scen))
        parts.append('')
        parts.append(f'dB before = over the final 10 % of the samples before the change (the main '
                     f'table\'s run, the same samples); dB after = over the final '
                     f'{ch["after_window"]} samples; after − before = their difference per seed; '
                     f'mean [95 % CI] over the seeds that did not diverge (re-convergence: that '
                     f're-converged), running windows of {ch["window"]} samples. Converged before = '
                     f'seeds whose part before the change meets the converged rule. '
                     f'{_summary(scen)}\n')
        parts.append(scenario_comparisons_table(scen))
        parts.append('')
    parts.append(f'- Re-convergence: {doc.get("reconvergence_rule", RECONVERGENCE_RULE)}.')
    parts.append('- Verdicts: paired differences over the same seeds, 95 % Student-t interval; '
                 'agree = on the claimed side of 0; disagree = on the other side, or inside ±0.5 dB '
                 '(after-change dB) or ± one running window (re-convergence): no difference; '
                 'otherwise not resolved.')
    parts.append('')
    return '\n'.join(parts)
