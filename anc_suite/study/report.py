"""The study's report (``DIR/report.md``: the tables, the conclusions, the figures, the rules and
the parameters) and the README's results block (:func:`update_readme`)."""
from __future__ import annotations

from pathlib import Path

from anc_compose.experiment import EXPERIMENTS, load_experiment
from anc_compose.registry import CONTROLLERS
from anc_suite.study.conclusions import _by_id, conclusions_markdown
from anc_suite.study.runs import (
    CONVERGED_RULE,
    DIVERGED_RULE,
    FLOOR_RULE,
    PAPER_FIGURE,
)
from anc_suite.study.scenario_report import saved_scenario_study_section
from anc_suite.study.seeds import SENSITIVITY_SEEDS
from anc_suite.study.tables import (
    _mean_cell,
    _sensitivity_summary,
    comparisons_table,
    model_table,
    results_table,
    sensitivity_table,
)

__all__ = ['update_readme', 'README_BEGIN', 'README_END', 'README_CONCLUSIONS_BEGIN',
           'README_CONCLUSIONS_END']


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
