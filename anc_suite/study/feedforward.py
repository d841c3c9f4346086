"""Feedforward FxLMS on the duct's upstream reference microphone, against STR and PDC-B.

Run as ``python -m anc_suite.study.feedforward [--seeds N] [--json FILE]`` (``make feedforward``
writes ``results/feedforward.json``; the measurement the docs quote is
``docs/feedforward/duct.json``, made by ``python -m anc_suite.study.feedforward --seeds 10
--workers 2 --json docs/feedforward/duct.json``).
Seed s shifts every seed of the loop
together (the plant's, the dither node's, the controllers' own dither seeds) by s − 1.
Every run goes through :func:`anc_compose.simulate` (the node graph gives the same samples in
lockstep). The duct's reference microphone hears the secondary speaker (``reference_feedback``
on, the plant default) in every run.

* **tone** — the duct experiment's 120 Hz tone (``config/duct.yaml``; 20,000 samples): FxLMS
  with its online (dither) secondary-path model and feedback neutralisation ``none``,
  ``online`` or ``given`` (the offline model below); STR and PDC-B of the file. Attenuation as in
  the study: RMS of y uncontrolled / controlled over the final 10 %.
* **broadband** — the scenario ``broadband`` from the start (band-limited noise over the duct's
  control band, ``config/scenarios.yaml``; 30,000 samples): FxLMS with both paths modelled
  offline (``secondary_model: given``, ``feedback_model: given`` or ``none``), and with the
  secondary path identified online from a U(±0.15 V) dither (``secondary_model: online_fir``,
  no neutralisation: case ``online_fir``, :data:`BROADBAND_ONLINE`); STR and PDC-B of the
  file. Attenuation over the *coherent band* — the widest run of frequencies inside the
  scenario's band where the magnitude-squared coherence of x and d in the uncontrolled run
  (``scipy.signal.coherence``, Welch, 1024-sample segments) is at least ``COHERENCE_MIN`` — from
  Welch spectra of y over the last third of the run.

The offline models come from one run of the plant with the primary source off and u = U(±0.5 V)
white noise for 20,000 samples (before control, as a user would measure them): a least-squares
ARX(50, 50) u → y (:func:`anc_control.fitting.fit_arx`) and FIR(128) u → x
(:func:`~anc_control.fitting.fit_fir`).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['CASES', 'FEEDFORWARD', 'COHERENCE_MIN', 'offline_models', 'coherent_band', 'band_attenuation_db',
           'run_case', 'measure', 'main']

FS = 3000.0
NPERSEG = 1024
#: coherence of x and d that counts as "the reference is coherent with d"
COHERENCE_MIN = 0.9
SAMPLES = {'tone': 20000, 'broadband': 30000}
#: offline identification: samples, the white-noise amplitude (V), ARX orders, FIR taps
OFFLINE: dict[str, Any] = {'samples': 20000, 'amplitude': 0.5, 'n': 50, 'm': 50, 'taps': 128, 'seed': 0}
#: the broadband FxLMS: W length and step (normalised), chosen on seed 1 among
#: (64, 128, 256) taps × μ in 0.01 … 0.2 (μ ≥ 0.1 diverges)
BROADBAND_FXLMS: dict[str, Any] = {'fir_length': 128, 'mu': 0.03, 'dither_amplitude': 0.0}
#: the broadband FxLMS with its secondary path identified online (``secondary_model:
#: online_fir``): the FIR of the dither fitted jointly with 128 reference taps, W held for the
#: first second; no neutralisation (the ``none`` case's settings otherwise)
BROADBAND_ONLINE: dict[str, Any] = {**BROADBAND_FXLMS, 'secondary_model': 'online_fir',
                                    'model_n': 1, 'model_m': 64, 'model_reference_taps': 128,
                                    'model_forgetting': 0.9999, 'model_delta': 100.0,
                                    'dither_amplitude': 0.15, 'adapt_after': 3000}
#: the feedback neutralisations of the feedforward controller per scenario (the broadband runs
#: model both paths offline: no online neutralisation)
NEUTRALISATIONS = {'tone': ('none', 'online', 'given'),
                   'broadband': ('none', 'given', 'online_fir')}
#: the broadband case ``online_fir``: no neutralisation, the secondary path identified online


def _feedforward() -> str:
    """The registry's first controller on the plant's reference (the FxLMS)."""
    from anc_compose.registry import CONTROLLERS

    found = [c.name for c in CONTROLLERS.values() if c.reference]
    if not found:
        raise ValueError('the feedforward study needs a controller on the reference (plant/x)')
    return found[0]


def _baselines() -> tuple:
    """The paper's controllers of the duct (its runs in ``config/study.yaml``)."""
    from anc_suite.study.runs import RUNS

    return tuple(dict.fromkeys(r.controller for r in RUNS
                               if r.plant == 'duct' and r.paper_db is not None))


#: the feedforward controller of the study
FEEDFORWARD = _feedforward()

def _cases() -> tuple:
    out: list = []
    for sc, modes in NEUTRALISATIONS.items():
        out += [(sc, FEEDFORWARD, nz) for nz in modes]
        out += [(sc, c, None) for c in _baselines()]
    return tuple(out)


#: (scenario, controller, feedback neutralisation) of every case: the feedforward controller
#: with each neutralisation, then the paper's controllers on the duct
CASES = _cases()


def _plant_section(scenario: str, seed: int) -> dict:
    out: dict = {'seed': int(seed)}
    if scenario != 'tone':
        out.update(scenario=scenario, scenario_onset_s=0.0)
    return out


def _seed_sections(scenario: str, seed: int) -> dict:
    """The sections of plant seed ``seed``: the study's seed rule (:func:`anc_suite.study.runs.
    _overrides`) from ``config/duct.yaml``'s plant seed — every seed of the loop shifted
    together (plant, dither node, the controllers' own dither), so that the seeds are
    independent draws of the dither too, not one dither draw with ten plants."""
    from anc_compose.experiment import load_experiment
    from anc_suite.study.runs import _overrides

    base = int(load_experiment('duct')['plant'].get('seed', 0))
    out = _overrides('duct', {}, int(seed) - base) if int(seed) != base else {}
    out['plant'] = {**out.get('plant', {}), **_plant_section(scenario, seed)}
    return out


def offline_models(seed: int = OFFLINE['seed'], samples: int = OFFLINE['samples'],
                   amplitude: float = OFFLINE['amplitude'], n: int = OFFLINE['n'],
                   m: int = OFFLINE['m'], taps: int = OFFLINE['taps']) -> dict:
    """The secondary path (ARX(n, m) u → y) and the feedback path (FIR u → x) of the duct
    experiment's plant, fitted by least squares on a white-noise run with the primary off."""
    from anc_compose.registry import SECTIONS
    from anc_compose.simulate import resolve_config
    from anc_control.fitting import fit_arx, fit_fir

    cfg = resolve_config({'experiment': 'duct', 'controller': 'none', 'samples': samples})
    plant = SECTIONS['plant'].make_core({**cfg['plant'], 'disturbance_amplitude': 0.0})
    rng = np.random.default_rng(seed)
    u = amplitude * (2.0 * rng.random(samples) - 1.0)
    y = np.empty(samples)
    x = np.empty(samples)
    y[0] = plant.reset(seed)
    x[0] = plant.x
    for k in range(samples - 1):
        y[k + 1] = plant.step(u[k])
        x[k + 1] = plant.x
    return {'model_n': n, 'model_m': m, 'model_theta': [float(v) for v in fit_arx(u, y, n, m)],
            'feedback_taps': taps, 'feedback_theta': [float(v) for v in fit_fir(u, x, taps)]}


def coherent_band(x, d, band, fs: float = FS, threshold: float = COHERENCE_MIN) -> dict:
    """The widest run of Welch frequencies inside ``band`` = [lo, hi] Hz where the coherence of
    ``x`` and ``d`` is ≥ ``threshold``: ``{'band_hz': [f_lo, f_hi], 'coherence_min',
    'coherence_mean'}`` (band_hz None when no frequency qualifies)."""
    from scipy.signal import coherence

    f, c = coherence(np.asarray(x, float), np.asarray(d, float), fs=fs, nperseg=NPERSEG)
    inside = (f >= band[0]) & (f <= band[1])
    ok = inside & (c >= threshold)
    best, start = (0, 0), None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    if best[1] == best[0]:
        return {'band_hz': None, 'coherence_min': math.nan, 'coherence_mean': math.nan}
    sel = slice(*best)
    return {'band_hz': [float(f[best[0]]), float(f[best[1] - 1])],
            'coherence_min': float(c[sel].min()), 'coherence_mean': float(c[sel].mean())}


def band_attenuation_db(y_ref, y, band, fs: float = FS) -> float:
    """10·log10 of the power of ``y_ref`` over that of ``y`` in ``band`` = [lo, hi] Hz (Welch)."""
    from scipy.signal import welch

    f, p0 = welch(np.asarray(y_ref, float), fs=fs, nperseg=NPERSEG)
    _, p1 = welch(np.asarray(y, float), fs=fs, nperseg=NPERSEG)
    sel = (f >= band[0]) & (f <= band[1])
    den = float(p1[sel].sum())
    return 10.0 * math.log10(float(p0[sel].sum()) / den) if den > 0 else math.inf


def _fxlms_section(scenario: str, neutralise: str, models: dict) -> dict:
    if neutralise == 'online_fir':
        return {**BROADBAND_ONLINE, 'feedback_model': 'none'}
    fb = {'feedback_model': neutralise, 'feedback_taps': models['feedback_taps']}
    if neutralise == 'given':
        fb['feedback_theta'] = models['feedback_theta']
    if scenario == 'tone':
        return fb
    return {**BROADBAND_FXLMS, **fb, 'secondary_model': 'given', 'model_n': models['model_n'],
            'model_m': models['model_m'], 'model_theta': models['model_theta']}


def run_case(job) -> dict:
    """One (scenario, controller, neutralisation, seed, models, band) job: its metrics."""
    from anc_compose.simulate import simulate
    from anc_control.blas import single_blas_thread
    from anc_control.metrics import attenuation_db, is_diverged

    scenario, ctrl, neutralise, seed, models, band = job
    n = SAMPLES[scenario]
    cfg: dict = {'experiment': 'duct', 'controller': ctrl, 'samples': n,
                 **_seed_sections(scenario, seed)}
    if ctrl == FEEDFORWARD:
        cfg[ctrl] = {**cfg.get(ctrl, {}), **_fxlms_section(scenario, neutralise, models)}
    with single_blas_thread():
        res = simulate(cfg)
    y0, y = res.y_uncontrolled, res.y
    out = {'scenario': scenario, 'controller': ctrl, 'neutralisation': neutralise,
           'seed': int(seed), 'diverged': bool(is_diverged(y0, y, res.u))}
    db = attenuation_db(y0, y, 0.1) if np.isfinite(y).all() else math.nan
    out['attenuation_db'] = float(db)
    if band is not None:
        tail = slice(2 * n // 3, n)
        out['band_db'] = (band_attenuation_db(y0[tail], y[tail], band)
                          if np.isfinite(y).all() else math.nan)
    return out


def _coherence(seeds) -> dict:
    """The coherent band of the broadband scenario, from each seed's uncontrolled run (the
    band common to all seeds; the coherence's minimum and mean over the seeds)."""
    from anc_compose.simulate import simulate
    from anc_plants.scenarios import scenario_spec

    band = scenario_spec('duct', 'broadband')['band']
    found = []
    for s in seeds:
        res = simulate({'experiment': 'duct', 'controller': 'none', 'samples': SAMPLES['broadband'],
                        'plant': _plant_section('broadband', s)}, with_reference=False)
        found.append(coherent_band(res.x, res.d, band))
    if any(c['band_hz'] is None for c in found):
        return {'scenario_band_hz': list(band), 'band_hz': None, 'per_seed': found}
    lo = max(c['band_hz'][0] for c in found)
    hi = min(c['band_hz'][1] for c in found)
    return {'scenario_band_hz': [float(b) for b in band], 'band_hz': [lo, hi],
            'coherence_min': min(c['coherence_min'] for c in found),
            'coherence_mean': float(np.mean([c['coherence_mean'] for c in found])),
            'threshold': COHERENCE_MIN}


def _summary(rows: list[dict], key: str) -> dict:
    from anc_control.stats import mean_ci

    ok = [r[key] for r in rows if not r['diverged'] and math.isfinite(r[key])]
    mean, ci = mean_ci(ok) if ok else (math.nan, [math.nan, math.nan])
    return {'mean_db': mean, 'ci95': ci, 'seeds': len(rows), 'diverged': sum(r['diverged'] for r in rows),
            'min_db': min(ok) if ok else math.nan}


def measure(seeds=range(1, 11), workers: int | None = None, progress=None) -> dict:
    """Every case of :data:`CASES` over ``seeds``: per-case summaries (mean, 95 % CI, diverged),
    the paired differences of the neutralisation, the coherent band and every row."""
    from anc_control.stats import paired_difference
    from anc_suite.study.jobs import job_runner

    seeds = [int(s) for s in seeds]
    models = offline_models()
    coh = _coherence(seeds)
    band = coh['band_hz']
    jobs = [(sc, c, nz, s, models, band if sc == 'broadband' else None)
            for sc, c, nz in CASES for s in seeds]
    with job_runner(run_case, n_workers=workers) as runner:
        futures = [runner.submit(j) for j in jobs]
        rows = []
        for i, fut in enumerate(futures):
            rows.append(runner.result(fut))
            if progress is not None:
                progress(i + 1, len(futures))
    summary, comparisons = [], []
    for sc, c, nz in CASES:
        mine = [r for r in rows if (r['scenario'], r['controller'], r['neutralisation']) == (sc, c, nz)]
        entry = {'scenario': sc, 'controller': c, 'neutralisation': nz,
                 'attenuation': _summary(mine, 'attenuation_db')}
        if sc == 'broadband':
            entry['band'] = _summary(mine, 'band_db')
        summary.append(entry)
    key = {'tone': 'attenuation_db', 'broadband': 'band_db'}
    for sc, a, b in (('tone', 'online', 'none'), ('tone', 'given', 'none'),
                     ('broadband', 'given', 'none'), ('broadband', 'online_fir', 'none')):
        va = [r[key[sc]] if not r['diverged'] else math.nan for r in rows
              if r['scenario'] == sc and r['controller'] == FEEDFORWARD and r['neutralisation'] == a]
        vb = [r[key[sc]] if not r['diverged'] else math.nan for r in rows
              if r['scenario'] == sc and r['controller'] == FEEDFORWARD and r['neutralisation'] == b]
        comparisons.append({'scenario': sc, 'a': f'{FEEDFORWARD}/{a}', 'b': f'{FEEDFORWARD}/{b}',
                            **paired_difference(va, vb)})
    return {'seeds': seeds,
            'seed_rule': ('seed s = the plant seed; every other seed of the loop (the dither '
                          'node\'s, the PDC\'s and the FxLMS\'s own dither) shifted by s minus '
                          'config/duct.yaml\'s plant seed, together'),
            'samples': SAMPLES, 'offline': OFFLINE, 'coherence': coh,
            'broadband_fxlms': BROADBAND_FXLMS, 'broadband_online': BROADBAND_ONLINE,
            'summary': summary, 'comparisons': comparisons,
            'rows': rows}


def _fmt(s: dict) -> str:
    lo, hi = s['ci95']
    div = f", {s['diverged']} diverged" if s['diverged'] else ''
    return f"{s['mean_db']:.1f} [{lo:.1f}, {hi:.1f}] (min {s['min_db']:.1f}{div})"


def table(doc: dict) -> str:
    """The measurement as a markdown table (one line per case) and the paired differences."""
    coh = doc['coherence']
    band = coh.get('band_hz')
    lines = ['| scenario | controller | neutralisation | dB (final 10 %) | dB over the coherent band |',
             '|---|---|---|---|---|']
    for e in doc['summary']:
        bd = _fmt(e['band']) if 'band' in e else ''
        lines.append(f"| {e['scenario']} | {e['controller']} | {e['neutralisation'] or ''} | "
                     f"{_fmt(e['attenuation'])} | {bd} |")
    lines.append('')
    lines.append('Broadband `online_fir`: no neutralisation, the secondary path identified online '
                 '(`secondary_model: online_fir`); the other broadband cases model it offline.')
    if band:
        lines.append(f"Coherent band (coherence of x and d ≥ {coh['threshold']}, uncontrolled, every "
                     f"seed): {band[0]:.1f}–{band[1]:.1f} Hz of the scenario's "
                     f"{coh['scenario_band_hz'][0]:g}–{coh['scenario_band_hz'][1]:g} Hz; coherence "
                     f"min {coh['coherence_min']:.3f}, mean {coh['coherence_mean']:.3f}.")
    for c in doc['comparisons']:
        lo, hi = c['ci95']
        lines.append(f"{c['scenario']}: {c['a']} − {c['b']} = {c['mean_db']:+.2f} dB "
                     f"[{lo:+.2f}, {hi:+.2f}] over {c['seeds']} paired seeds")
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m anc_suite.study.feedforward',
                                 description='FxLMS on the duct reference microphone vs STR, PDC-B')
    ap.add_argument('--seeds', type=int, default=10, help='plant seeds 1..N (default 10)')
    ap.add_argument('--workers', type=int, default=None, help='local processes (default: CPUs)')
    ap.add_argument('--json', type=Path, default=None, help='write the measurement here')
    args = ap.parse_args(argv)
    if args.seeds < 2:
        print('--seeds must be at least 2 (a confidence interval needs two)', file=sys.stderr)
        return 2
    doc = measure(range(1, args.seeds + 1), args.workers,
                  progress=lambda i, n: print(f'{i}/{n} runs', file=sys.stderr, flush=True))
    doc['command'] = ('python -m anc_suite.study.feedforward --seeds '
                      f'{args.seeds}' + (f' --workers {args.workers}' if args.workers else '')
                      + (f' --json {args.json}' if args.json is not None else ''))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    print(table(doc))
    return 0


if __name__ == '__main__':
    sys.exit(main())
