"""``anc study``: the paper's comparison end to end through the node graph (SPEC §8, issue 5).

Every run of SPEC §8 (and one uncontrolled reference run per plant) goes through the node graph in
one process, lockstep, and is recorded to a bag. The metrics are computed from the bags, then
``DIR/report.md``, ``DIR/figures/*.png`` and ``DIR/study.json`` are written.
"""
from __future__ import annotations

import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from anc_control.experiment import load_experiment
from anc_control.metrics import run_metrics
from anc_control.simulate import floor_response, resolve_config

__all__ = ['RUNS', 'RunSpec', 'run_study', 'register']


@dataclass(frozen=True)
class RunSpec:
    """One row of the study."""

    id: str
    plant: str
    controller: str        # 'str' | 'pdc'
    architecture: str      # the paper's figure of the architecture: fig1 … fig5
    paper_db: float
    overrides: dict = field(default_factory=dict)
    paper_pp: tuple | None = None      # (initial, final) peak-to-peak the paper reports
    paper_note: str = ''

    @property
    def slug(self) -> str:
        return self.id.replace('/', '-')


def _pdc(tuning: str, scheme: str) -> dict:
    return {'pdc': {'tuning': tuning, 'scheme': scheme}}


#: the runs of SPEC §8 in the paper's order
RUNS = (
    RunSpec('isolator/str', 'isolator', 'str', 'fig1', 40.0),
    RunSpec('isolator/pdc-offline-C', 'isolator', 'pdc', 'fig2', 4.07, _pdc('offline', 'C')),
    RunSpec('isolator/pdc-online-A', 'isolator', 'pdc', 'fig3', 12.58, _pdc('online', 'A')),
    RunSpec('isolator/pdc-online-B', 'isolator', 'pdc', 'fig4', 22.16, _pdc('online', 'B')),
    RunSpec('isolator/pdc-online-C', 'isolator', 'pdc', 'fig5', 18.56, _pdc('online', 'C')),
    RunSpec('magnetostrictive/str', 'magnetostrictive', 'str', 'fig1', 21.2, paper_pp=(34.56, 3.0)),
    RunSpec('magnetostrictive/pdc-online-B', 'magnetostrictive', 'pdc', 'fig4', 5.66,
            _pdc('online', 'B'), paper_pp=(34.56, 18.0)),
    RunSpec('duct/str', 'duct', 'str', 'fig1', 32.7, paper_pp=(2 * 1.125, 2 * 0.0625),
            paper_note='the paper says 32.7 dB; its amplitudes 1.125 → 0.0625 V imply '
                       f'{20 * math.log10(1.125 / 0.0625):.1f} dB'),
    RunSpec('duct/pdc-online-B', 'duct', 'pdc', 'fig4', 17.0, _pdc('online', 'B'),
            paper_pp=(2 * 0.86, 2 * 0.14),
            paper_note='the paper says 17 dB; its amplitudes 0.86 → 0.14 V imply '
                       f'{20 * math.log10(0.86 / 0.14):.1f} dB'),
)

#: the paper's figure numbers of each run's time response
PAPER_FIGURE = {
    'isolator/str': 7, 'isolator/pdc-offline-C': 8, 'isolator/pdc-online-A': 9,
    'isolator/pdc-online-B': 10, 'isolator/pdc-online-C': 11, 'magnetostrictive/str': 13,
    'magnetostrictive/pdc-online-B': 14, 'duct/str': 16, 'duct/pdc-online-B': 17,
}

UNITS = {'isolator': ('', ''), 'magnetostrictive': ('µm', 'V'), 'duct': ('V', 'V')}


def _time_unit(plant: str) -> str:
    """The isolator of the paper is non-dimensional (ΔT = 0.05 time units)."""
    return 'non-dimensional' if plant == 'isolator' else 's'

#: samples of each plant in the full and in the quick study
SAMPLES = {'isolator': 10000, 'magnetostrictive': 10000, 'duct': 12000}
QUICK_SAMPLES = {'isolator': 3000, 'magnetostrictive': 2000, 'duct': 2400}


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------

def _overrides(plant: str, overrides: dict, seed_offset: int) -> dict:
    """Node-section overrides of one run (seed offsets for ``--seeds``)."""
    out = {section: dict(values) for section, values in overrides.items()}
    if seed_offset:
        base = load_experiment(plant)
        out.setdefault('plant', {})['seed'] = int(base['plant'].get('seed', 0)) + seed_offset
        out.setdefault('dither', {})['seed'] = int(base.get('dither', {}).get('seed', 0)) + seed_offset
    return out


def _config(plant: str, controller: str, samples: int, overrides: dict) -> dict:
    """The resolved configuration of a run (what :func:`anc_control.simulate` would run)."""
    return resolve_config({'experiment': plant, 'controller': controller, 'samples': samples,
                           **overrides})


def _graph_run(plant: str, controller: str, samples: int, overrides: dict, bag: Path, run_id: str,
               progress) -> dict:
    """Run one configuration through the node graph (one process, lockstep) into ``bag``."""
    from anc_suite.graph import NodeGraph

    with NodeGraph(plant, controller=controller, samples=samples, record=bag, overrides=overrides,
                   run_id=run_id) as graph:
        graph.plant.on_boundary(lambda k: progress(k) if k % 250 == 0 else None)
        result = graph.run()
    timeouts = result.counters.get('plant', {}).get('timeouts', 0)
    if timeouts:
        raise RuntimeError(f'{run_id}: {timeouts} lockstep timeouts (the plant applied u = 0): '
                           f'{result.counters}')
    return result.counters


def _load(bag: Path) -> dict:
    from anc_suite.bagio import read_bag

    data = read_bag(bag, models=True)
    out = {}
    for name, series in data.series.items():
        out[name.strip('/').split('/', 1)[-1] if name.count('/') > 2 else name.strip('/')] = series
    return {'series': out, 'summary': data.summary, 'models': data.models}


def _dense(series, n: int) -> np.ndarray:
    return series.dense(0, n)


class Progress:
    """One status line per run: samples done, samples/s, time left."""

    def __init__(self, label: str, total: int, stream=None):
        self.label = label
        self.total = total
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()

    def __call__(self, done: int, total: int | None = None) -> None:
        now = time.perf_counter()
        if now - self.last < 0.5 and done < self.total:
            return
        self.last = now
        elapsed = max(now - self.start, 1e-9)
        rate = done / elapsed
        left = (self.total - done) / rate if rate > 0 else math.nan
        line = (f'{self.label:34s} {done:6d}/{self.total} samples  {rate:8.0f} samples/s  '
                f'{left:5.1f} s left')
        if self.tty:
            self.stream.write('\r' + line)
        elif done >= self.total:
            self.stream.write(line + '\n')
        self.stream.flush()

    def finish(self) -> float:
        elapsed = time.perf_counter() - self.start
        rate = self.total / max(elapsed, 1e-9)
        line = f'{self.label:34s} {self.total:6d} samples  {rate:8.0f} samples/s  {elapsed:5.1f} s'
        self.stream.write(('\r' if self.tty else '') + line + '\n')
        self.stream.flush()
        return rate


def _run_recorded(run_id: str, plant: str, controller: str, samples: int, overrides: dict,
                  bag: Path, quiet: bool) -> float:
    prog = Progress(run_id, samples, stream=sys.stderr if not quiet else _Null())
    _graph_run(plant, controller, samples, overrides, bag, run_id, prog)
    return prog.finish()


class _Null:
    def write(self, _s):
        pass

    def flush(self):
        pass


def _metrics_from_bags(spec: RunSpec, cfg: dict, run_bag: Path, ref_bag: Path) -> tuple[dict, dict]:
    from anc_control.experiment import plant_kwargs
    from anc_plants import make_plant

    n = cfg['samples']
    run = _load(run_bag)['series']
    ref = _load(ref_bag)['series']
    y = _dense(run['plant/y'], n)
    y_ref = _dense(ref['plant/y'], n)
    u = _dense(run['plant/u'], n)
    if np.isnan(y).any() or np.isnan(y_ref).any():
        raise RuntimeError(f'{run_bag}: samples missing from the recorded output')
    dither = _dense(run['dither/delta'], n) if 'dither/delta' in run else np.zeros(n)
    dither = np.nan_to_num(dither)
    name, kwargs = plant_kwargs(cfg['plant'])
    plant = make_plant(name, **kwargs)
    y_floor = floor_response(cfg, dither if spec.controller == 'pdc' else None)
    metrics = run_metrics(y_ref, y, y_floor, plant.dt, plant.period_samples)
    arrays = {'y': y, 'y_ref': y_ref, 'u': u, 'dither': dither, 'dt': plant.dt,
              'period': plant.period_samples}
    return metrics, arrays


def _quiet_nodes() -> None:
    """Node INFO lines (recording started, run summary) would interleave with the progress display;
    warnings and errors still show."""
    import rclpy.logging

    for name in ('plant', 'identifier', 'str', 'pdc', 'dither', 'recorder'):
        rclpy.logging.set_logger_level(name, rclpy.logging.LoggingSeverity.WARN)


def run_study(out: Path, *, quick: bool = False, seeds: int = 1, runs=None, quiet: bool = False) -> dict:
    """Run the study into ``out``; returns the ``study.json`` document."""
    _quiet_nodes()
    out = Path(out)
    bags = out / 'bags'
    figures = out / 'figures'
    for d in (bags, figures):
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
    specs = [s for s in RUNS if runs is None or s.id in runs]
    samples = QUICK_SAMPLES if quick else SAMPLES
    started = time.perf_counter()
    results, arrays = [], {}
    for plant in dict.fromkeys(s.plant for s in specs):
        n = samples[plant]
        for seed in range(seeds):
            tag = f'-seed{seed}' if seeds > 1 else ''
            ref_bag = bags / f'{plant}-uncontrolled{tag}'
            ref_over = _overrides(plant, {}, seed)
            _run_recorded(f'{plant}/uncontrolled{tag}', plant, 'none', n, ref_over, ref_bag, quiet)
            for spec in (s for s in specs if s.plant == plant):
                overrides = _overrides(plant, spec.overrides, seed)
                overrides.setdefault('plant', {})['actuation_topic'] = f'{spec.controller}/u'
                bag = bags / f'{spec.slug}{tag}'
                rate = _run_recorded(spec.id + tag, plant, spec.controller, n, overrides, bag, quiet)
                cfg = _config(plant, spec.controller, n, overrides)
                metrics, arr = _metrics_from_bags(spec, cfg, bag, ref_bag)
                metrics.update(seed=seed, samples_per_s=rate, bag=str(bag.relative_to(out)))
                results.append((spec, metrics))
                if seed == 0:
                    arrays[spec.id] = arr
    doc = {'runs': _aggregate(results, seeds),
           'quick': quick, 'seeds': seeds,
           'created': datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
           'elapsed_s': round(time.perf_counter() - started, 1),
           'command': ('anc study' + (' --quick' if quick else '')
                       + (f' --seeds {seeds}' if seeds > 1 else ''))}
    figs = _figures(doc, arrays, figures)
    (out / 'study.json').write_text(json.dumps(doc, indent=2, allow_nan=True) + '\n', encoding='utf-8')
    (out / 'report.md').write_text(_report(doc, figs, out), encoding='utf-8')
    (out / 'table.md').write_text(results_table(doc) + '\n', encoding='utf-8')
    return doc


def _aggregate(results, seeds: int) -> list:
    rows = []
    specs = {s.id: s for s, _ in results}
    for spec in specs.values():
        ms = [m for s, m in results if s.id == spec.id]
        first = ms[0]
        row = {'id': spec.id, 'plant': spec.plant, 'controller': spec.controller,
               'architecture': spec.architecture, 'paper_db': spec.paper_db}
        for key in ('attenuation_db', 'pp_initial', 'pp_final', 'convergence_s', 'floor_db'):
            vals = np.array([m[key] for m in ms], dtype=float)
            row[key] = float(vals.mean())
            if seeds > 1:
                row[key + '_std'] = float(vals.std(ddof=1))
        row['samples'] = first['samples']
        row['bag'] = first['bag']
        row['samples_per_s'] = round(float(np.mean([m['samples_per_s'] for m in ms])), 1)
        if spec.paper_note:
            row['paper_note'] = spec.paper_note
        if spec.paper_pp:
            row['paper_pp'] = list(spec.paper_pp)
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------------------------
# figures and report
# ----------------------------------------------------------------------------------------------

def _figures(doc: dict, arrays: dict, figures: Path) -> dict:
    from anc_control.metrics import running_attenuation_db
    from anc_suite import plots

    made = {}
    rows = {r['id']: r for r in doc['runs']}
    for run_id, arr in arrays.items():
        plant = run_id.split('/')[0]
        y_unit, u_unit = UNITS[plant]
        t = np.arange(arr['y'].size) * arr['dt']
        fig_no = PAPER_FIGURE[run_id]
        path = figures / f'fig{fig_no:02d}-{run_id.replace("/", "-")}.png'
        plots.plot_time_response(
            t, arr['y'], path, y_reference=arr['y_ref'], u=arr['u'],
            title=f'{run_id}: time response (cf. paper Fig. {fig_no}); '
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
        made[f'{plant}/spectra'] = [plots.plot_spectrum(
            signals, first['dt'], figures / f'spectra-{plant}.png',
            title=f'{plant}: output spectrum before and after control (second half of each run)',
            y_unit=y_unit, freq_unit='Hz' if plant != 'isolator' else 'cycles per time unit',
            nperseg=min(2048, half))]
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
    ax.set_xlabel(f'time ({_time_unit(plant)})')
    ax.set_ylabel('running attenuation (dB)')
    ax.set_title(f'{plant}: convergence — running attenuation over windows of ≥ 4 disturbance periods')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    path = figures / f'convergence-{plant}.png'
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(v, digits=1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    return f'{v:.{digits}f}'


def _pp(v) -> str:
    if v is None or not math.isfinite(v):
        return '—'
    return f'{v:.3g}'


def results_table(doc: dict) -> str:
    """The markdown results table of a study document."""
    lines = ['| run | architecture | paper dB | our dB | floor dB | convergence (s) | '
             'peak-to-peak initial → final | paper p-p |',
             '|---|---|---|---|---|---|---|---|']
    for r in doc['runs']:
        ours = _fmt(r['attenuation_db'])
        if 'attenuation_db_std' in r:
            ours += f' ± {_fmt(r["attenuation_db_std"])}'
        paper = _fmt(r['paper_db'], 2)
        if r.get('paper_note'):
            paper += '*'
        pp_paper = (f'{r["paper_pp"][0]:.3g} → {r["paper_pp"][1]:.3g}' if r.get('paper_pp') else '—')
        lines.append(f'| `{r["id"]}` | {r["architecture"]} | {paper} | {ours} | {_fmt(r["floor_db"])} | '
                     f'{_fmt(r["convergence_s"], 2)} | {_pp(r["pp_initial"])} → {_pp(r["pp_final"])} | '
                     f'{pp_paper} |')
    return '\n'.join(lines)


def _by_id(doc):
    return {r['id']: r for r in doc['runs']}


#: attenuation differences below this are not read as one architecture beating another (dB; the
#: seed-to-seed spread of the PDC runs is ≈ 1 dB, see docs/sweep/)
MARGIN_DB = 0.5


def conclusions(doc: dict) -> list[tuple[str, str, str]]:
    """(conclusion, verdict, evidence) for each of the paper's four conclusions, from the numbers.

    "Better" means by more than :data:`MARGIN_DB`; convergence times are compared at the
    resolution of the running-attenuation windows (equal times are a tie, not "faster").
    """
    rows = _by_id(doc)
    out = []

    def att(i):
        return rows[i]['attenuation_db'] if i in rows else math.nan

    def conv(i):
        return rows[i]['convergence_s'] if i in rows else math.nan

    ev, more_all, faster_all = [], True, True
    for plant in ('isolator', 'magnetostrictive', 'duct'):
        s = f'{plant}/str'
        pdcs = [i for i in rows if i.startswith(plant + '/pdc')]
        if s not in rows or not pdcs:
            continue
        best = max(pdcs, key=att)
        fastest = min(conv(i) for i in pdcs)
        more = att(s) > att(best) + MARGIN_DB
        faster = conv(s) < fastest
        more_all &= more
        faster_all &= faster
        speed = 'faster' if faster else ('a tie' if conv(s) == fastest else 'slower')
        ev.append(f'{plant}: STR {_fmt(att(s))} dB, converged at {_fmt(conv(s), 2)} s; best PDC '
                  f'({best.split("/")[1]}) {_fmt(att(best))} dB, fastest PDC {_fmt(fastest, 2)} s '
                  f'(convergence: {speed})')
    verdict = ('agree' if more_all and faster_all else
               'agree on attenuation; convergence in part' if more_all else 'disagree (in part)')
    out.append(('1. The STR outperforms the PDC: more attenuation and faster convergence in every example.',
                verdict, '; '.join(ev)))

    a, b = att('isolator/pdc-online-B'), att('isolator/pdc-offline-C')
    out.append(('2. Online FxLMS tuning beats offline tuning by the direct LMS (Fig. 10 vs Fig. 8).',
                'agree' if a > b + MARGIN_DB else 'disagree',
                f'online-B {_fmt(a)} dB vs offline-C {_fmt(b)} dB'))

    aa, bb, cc = att('isolator/pdc-online-A'), att('isolator/pdc-online-B'), att('isolator/pdc-online-C')
    b_up, c_up = bb > aa + MARGIN_DB, cc > aa + MARGIN_DB
    if b_up and c_up:
        verdict = 'agree'
    elif b_up or c_up:
        verdict = 'disagree (in part)'
    elif max(abs(bb - aa), abs(cc - aa)) <= MARGIN_DB:
        verdict = f'disagree: no difference beyond {MARGIN_DB:g} dB'
    else:
        verdict = 'disagree'
    out.append(('3. Dithering schemes B and C improve on scheme A.', verdict,
                f'A {_fmt(aa, 2)} dB, B {_fmt(bb, 2)} dB, C {_fmt(cc, 2)} dB'))

    pdcs = sorted((i for i in rows if i.startswith('isolator/pdc')), key=att, reverse=True)
    if not pdcs:
        out.append(('4. On the isolator, the PDC of Fig. 4 (online FxLMS, scheme B) is the best PDC.',
                    'not run', 'no PDC runs'))
        return out
    best = pdcs[0]
    runner = pdcs[1] if len(pdcs) > 1 else None
    if best != 'isolator/pdc-online-B':
        verdict = 'disagree'
    elif runner is not None and att(best) - att(runner) <= MARGIN_DB:
        verdict = f'a tie: best, but within {MARGIN_DB:g} dB of {runner.split("/")[1]}'
    else:
        verdict = 'agree'
    evidence = ', '.join(f'{i.split("/")[1]} {_fmt(att(i), 2)} dB' for i in pdcs)
    out.append(('4. On the isolator, the PDC of Fig. 4 (online FxLMS, scheme B) is the best PDC.',
                verdict, evidence))
    return out


def _parameters_section() -> str:
    lines = []
    for plant in ('isolator', 'magnetostrictive', 'duct'):
        cfg = load_experiment(plant)
        lines.append(f'**{plant}** (`config/{plant}.yaml`):\n')
        for node in ('plant', 'str', 'pdc', 'dither'):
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


def _report(doc: dict, figs: dict, out: Path) -> str:
    rows = _by_id(doc)
    parts = ['# anc_suite study: STR vs PDC (J. Shaw), reproduced through the node graph\n',
             f'Created {doc["created"]} by `{doc["command"]}` in {doc["elapsed_s"]} s '
             f'({"quick, shortened runs" if doc["quick"] else "full-length runs"}; {doc["seeds"]} seed(s)). '
             'Every run went through the ROS 2 node graph (plant, controller, dither, recorder in one '
             'process, lockstep) and every number below was computed from its bag.\n',
             '## Results\n', results_table(doc), '',
             'dB = 20·log10(RMS y uncontrolled / RMS y controlled) over the final 10 % of the run '
             '(uncontrolled run with the same seeds). floor dB = the best attenuation the sensor noise '
             '(and for the PDC the dither\'s own response at the output) allows. Convergence = time '
             'after which the running attenuation stays within 3 dB of its final value. '
             'Peak-to-peak over the first and last disturbance period.\n']
    notes = [r for r in doc['runs'] if r.get('paper_note')]
    if notes:
        parts.append('## The duct figures of the paper\n')
        for r in notes:
            parts.append(f'- `{r["id"]}`: {r["paper_note"]}; we measured {_fmt(r["attenuation_db"])} dB.')
        parts.append('')
    parts.append('## The paper\'s conclusions against our numbers\n')
    for text, verdict, evidence in conclusions(doc):
        parts.append(f'- {text} — **{verdict}**: {evidence}.')
    parts.append('')
    parts.append('## Figures\n')
    for key, paths in figs.items():
        for p in paths:
            rel = Path(p).relative_to(out)
            caption = key
            if key in rows:
                caption = f'{key} — paper Fig. {PAPER_FIGURE[key]}'
            parts.append(f'![{caption}]({rel})\n')
    parts.append('## Parameters and their justification\n')
    parts.append(_parameters_section())
    return '\n'.join(parts) + '\n'


README_BEGIN = '<!-- study-table:begin -->'
README_END = '<!-- study-table:end -->'


def update_readme(readme: Path, doc: dict) -> None:
    """Replace the results table between the study markers of ``readme``."""
    text = readme.read_text(encoding='utf-8')
    if README_BEGIN not in text or README_END not in text:
        raise ValueError(f'{readme}: no {README_BEGIN} … {README_END} markers')
    head, rest = text.split(README_BEGIN, 1)
    _old, tail = rest.split(README_END, 1)
    block = (f'{README_BEGIN}\nProduced by `{doc["command"]}` on {doc["created"]} '
             f'({doc["elapsed_s"]} s on this 2-core machine):\n\n{results_table(doc)}\n{README_END}')
    readme.write_text(head + block + tail, encoding='utf-8')


# ----------------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------------

def register(sub) -> None:
    p = sub.add_parser('study', help='run the paper\'s comparison through the node graph (SPEC §8)')
    p.add_argument('--quick', action='store_true', help='shortened runs (every run id kept), for CI')
    p.add_argument('--out', default='results', help='output directory (default: results)')
    p.add_argument('--json', default=None, help='also write study.json to this file')
    p.add_argument('--seeds', type=int, default=1, help='seeds per run (mean and spread reported)')
    p.add_argument('--run', action='append', default=None, metavar='ID',
                   help='only this run id (repeatable); default all')
    p.add_argument('--update-readme', default=None, metavar='README',
                   help='replace the results table between the study markers of this README')
    p.set_defaults(func=_main)


def _main(args) -> int:
    from anc_suite.cli import CliError

    if args.seeds < 1:
        raise CliError('--seeds must be >= 1')
    known = {s.id for s in RUNS}
    for r in args.run or []:
        if r not in known:
            raise CliError(f'unknown run id {r!r}; known: {", ".join(sorted(known))}')
    out = Path(args.out)
    doc = run_study(out, quick=args.quick, seeds=args.seeds, runs=args.run)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2) + '\n', encoding='utf-8')
    if args.update_readme:
        update_readme(Path(args.update_readme), doc)
    print(results_table(doc))
    print(f'\nreport: {out / "report.md"}  figures: {out / "figures"}  json: {out / "study.json"}')
    return 0
