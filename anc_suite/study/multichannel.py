"""The multichannel row: the 4 speakers × 4 microphones room (examples/room/room4x4_*.npy) under
the multichannel FxLMS with online path models and its tonal probe, over seeds.

``anc study --multichannel`` (``make multichannel``) runs seeds 1 … N in-process
(:func:`anc_compose.simulate_multichannel`; the realtime host gives the same samples in
lockstep, ``test/test_multichannel_host.py``) on the study's job runner, plant and dither seeds
varied together (dither seed = plant seed + 1), and writes ``multichannel.json``,
``multichannel.md`` (the row: the mean over the error mics and overall with their 95 %
intervals, per microphone, the diverged and converged counts, each seed's label; the zone of
quiet at the 5 × 5 monitor microphones) and ``figures/room4x4_zone.png``. A seed's label is the
study's (:func:`anc_control.metrics.trend_label`: an equivalence test on the trend of the running
attenuation over the second half) on the summed power of the error mics. Seeds that diverged are
counted, not averaged. ``scripts/room4x4_seeds.py`` prints the same per seed.
"""
from __future__ import annotations

import json
import math
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from anc_core.paths import config_dir

__all__ = ['PLANT', 'CONTROLLER', 'MONITOR', 'SAMPLES', 'QUICK_SAMPLES', 'run_seed',
           'room_row', 'zone_figure', 'room_table', 'run_multichannel_study']

ROOM = config_dir().parent / 'examples' / 'room'

#: the room at its 120 Hz tone (a mode); microphone noise 0.005; u limits ±5 per speaker
PLANT: dict[str, Any] = {'secondary_path': str(ROOM / 'room4x4_secondary.npy'),
         'primary_path': str(ROOM / 'room4x4_primary.npy'), 'dt': 1 / 2000,
         'disturbance_frequency_hz': 120.0, 'noise_std': 0.005, 'u_min': -5.0, 'u_max': 5.0}
#: the controller: full-length path models (255 taps), notch-prewhitened identification from
#: 0.05 dithers at step 0.2 while W (4 taps per speaker) is held for the first 16000 samples
#: (8 s), with a 0.05 tonal probe that measures the paths at the tone; then at step 0.005
#: while W converges
CONTROLLER: dict[str, Any] = {
    'model_taps': 255, 'model_mu': 0.2, 'model_mu_after': 0.005, 'notch_radius': 0.99,
    'dither_amplitude': 0.05, 'adapt_after': 16000, 'mu': 0.02, 'fir_length': 4,
    'tone_probe': 0.05}
#: the 5 × 5 grid of monitor microphones (the zone of quiet)
MONITOR = {'secondary_path': str(ROOM / 'room4x4_grid_secondary.npy'),
           'primary_path': str(ROOM / 'room4x4_grid_primary.npy')}
#: the row's run: 60 s at 2 kHz (W from 8 s on; at 20 s the seeds are still improving)
SAMPLES = 120000
#: ``--quick``: 20 s
QUICK_SAMPLES = 40000


def _label(r) -> tuple[str, list]:
    from anc_control.metrics import flat_trend, running_attenuation_db, trend_label

    n = r.y.shape[0]
    centres, db = running_attenuation_db(np.sqrt(np.sum(r.y_uncontrolled ** 2, axis=1)),
                                         np.sqrt(np.sum(r.y ** 2, axis=1)), max(1, n // 100))
    _trend, ci = flat_trend(centres, db, n)
    return ('diverged' if r.diverged else trend_label(ci)), [float(v) for v in ci]


def run_seed(job: dict) -> dict:
    """One seed of the room (``job`` = ``{'seed', 'samples'}``): attenuation per error mic and
    overall, diverged, the label and its trend interval, the monitor mics' attenuation. A pure
    function of ``job`` (the local pool and a Dask cluster give the same numbers)."""
    from anc_compose.simulate_multichannel import simulate_multichannel

    seed, samples = int(job['seed']), int(job['samples'])
    with np.errstate(over='ignore', invalid='ignore'):      # a diverging seed: counted
        r = simulate_multichannel(PLANT, CONTROLLER, samples, seed=seed, monitor=MONITOR)
    label, ci = _label(r)
    return {'seed': seed, 'attenuation_db': r.attenuation_db.tolist(),
            'overall_db': r.attenuation_overall_db, 'diverged': r.diverged,
            'label': label, 'trend_db_ci95': ci,
            'monitor_db': (r.monitor_attenuation_db.tolist()
                           if r.monitor_attenuation_db is not None else [])}


def room_row(seeds: list) -> dict:
    """The row of the per-seed results: the mean over the error mics and overall with their
    95 % t intervals over the seeds that did not diverge, per mic, the counts, the zone grid."""
    from anc_control.stats import mean_ci

    ok = [r for r in seeds if not r['diverged']]
    row: dict = {'seeds': len(seeds), 'diverged': len(seeds) - len(ok),
                 'converged': sum(r['label'] == 'converged' for r in seeds)}
    if ok:
        m, ci = mean_ci([float(np.mean(r['attenuation_db'])) for r in ok])
        row['mean_db'], row['mean_db_ci95'] = m, list(ci)
        o, oci = mean_ci([r['overall_db'] for r in ok])
        row['overall_db'], row['overall_db_ci95'] = o, list(oci)
        row['mics'] = [dict(zip(('db', 'ci95'), (mj, list(cj)), strict=True)) for mj, cj in
                       (mean_ci([r['attenuation_db'][j] for r in ok])
                        for j in range(len(ok[0]['attenuation_db'])))]
        row['zone_db'] = np.mean([r['monitor_db'] for r in ok], axis=0).tolist()
    return row


def zone_figure(path, grid_db, samples: int, seeds: int, command: str) -> Path:
    """The zone of quiet: the mean attenuation at the monitor mics, with the error mics and the
    speakers marked (the room's provenance file gives their places)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    grid_db = np.asarray(grid_db, dtype=float)
    prov = json.loads((ROOM / 'room4x4_provenance.json').read_text())
    g = np.array(prov['grid_mics_m'])
    rows, cols = prov['grid_shape']
    xs, ys = g[:cols, 0], g[::cols, 1]
    fig, ax = plt.subplots(figsize=(5.2, 4.8))
    im = ax.pcolormesh(xs, ys, grid_db.reshape(rows, cols), shading='nearest', cmap='viridis')
    for j, (x, y) in enumerate(zip(g[:, 0], g[:, 1], strict=True)):
        ax.text(x, y, f'{grid_db[j]:.0f}', ha='center', va='center', fontsize=7, color='w')
    e = np.array(prov['error_mics_m'])
    s = np.array(prov['speakers_m'])
    ax.plot(e[:, 0], e[:, 1], 'rx', ms=9, mew=2, label='error microphones')
    ax.plot(s[:, 0], s[:, 1], 'ks', ms=7, label='speakers')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')
    ax.set_aspect('equal')
    ax.set_xlim(s[:, 0].min() - 0.1, s[:, 0].max() + 0.1)
    ax.set_ylim(s[:, 1].min() - 0.1, s[:, 1].max() + 0.1)
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=7)
    fig.colorbar(im, label='attenuation (dB)')
    ax.set_title(f'zone of quiet at 120 Hz: mean of {seeds} seeds, {samples} samples\n'
                 f'{command}', fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _ci(v, ci) -> str:
    return f'{v:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]'


def room_table(doc: dict) -> str:
    """The row (markdown) and each seed's line."""
    row = doc['row']
    mean = _ci(row['mean_db'], row['mean_db_ci95']) if 'mean_db' in row else '—'
    overall = _ci(row['overall_db'], row['overall_db_ci95']) if 'overall_db' in row else '—'
    mics = ', '.join(_ci(m['db'], m['ci95']) for m in row.get('mics', []))
    lines = ['| run | dB mean over the error mics [95 % CI] | dB overall [95 % CI] | per mic | '
             'seeds | diverged | converged |',
             '|---|---|---|---|---|---|---|',
             f"| `room4x4/fxlms` (4 × 4, multichannel FxLMS) | {mean} | {overall} | {mics} | "
             f"{row['seeds']} | {row['diverged']}/{row['seeds']} | "
             f"{row['converged']}/{row['seeds']} |", '',
             '| seed | mic dB | overall dB | label (trend over the second half, 95 % CI) |',
             '|---|---|---|---|']
    for r in doc['per_seed']:
        lo, hi = r['trend_db_ci95']
        lines.append(f"| {r['seed']} | {' / '.join(f'{v:.1f}' for v in r['attenuation_db'])} | "
                     f"{r['overall_db']:.1f} | {r['label']} [{lo:+.1f}, {hi:+.1f}] dB |")
    return '\n'.join(lines)


def run_multichannel_study(out, *, seeds: int = 10, quick: bool = False,
                           workers: int | None = None, scheduler: str | None = None) -> dict:
    """Run the room's seeds into ``out`` (see the module docstring); returns the document."""
    from anc_suite.study.jobs import job_runner

    out = Path(out)
    samples = QUICK_SAMPLES if quick else SAMPLES
    command = 'anc study --multichannel' + (' --quick' if quick else '') + \
        (f' --seeds {seeds}' if seeds != 10 else '')
    started = time.perf_counter()
    with job_runner(run_seed, scheduler, workers) as runner:
        futures = [runner.submit({'seed': s, 'samples': samples}) for s in range(1, seeds + 1)]
        per_seed = [runner.result(f) for f in futures]
    doc: dict[str, Any] = {'command': command, 'samples': samples, 'dt': PLANT['dt'], 'plant': PLANT,
           'controller': CONTROLLER, 'seed_rule': 'seed s: the plant seed s, the dither seed s + 1',
           'per_seed': per_seed, 'row': room_row(per_seed),
           'created': datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
           'elapsed_s': round(time.perf_counter() - started, 1)}
    out.mkdir(parents=True, exist_ok=True)
    text = ['# The 4 × 4 room (multichannel, beyond the paper)', '',
            f"Created {doc['created']} by `{command}` in {doc['elapsed_s']} s: {seeds} seeds of "
            f'{samples} samples ({samples * PLANT["dt"]:g} s) from rest, in-process '
            '(`anc_compose.simulate_multichannel`; the realtime host gives the same samples). '
            'Attenuation over the last 10 % against the same seeds with u ≡ 0; seeds that '
            'diverged are counted, not averaged; the label is the study\'s equivalence test on '
            'the trend over the second half (summed power at the error mics).', '',
            room_table(doc)]
    if 'zone_db' in doc['row']:
        fig = zone_figure(out / 'figures' / 'room4x4_zone.png', doc['row']['zone_db'], samples,
                          seeds - doc['row']['diverged'], command)
        text += ['', f'![zone of quiet]({fig.relative_to(out)})']
    (out / 'multichannel.json').write_text(json.dumps(doc, indent=1, default=lambda v: (
        None if isinstance(v, float) and not math.isfinite(v) else v)) + '\n', encoding='utf-8')
    (out / 'multichannel.md').write_text('\n'.join(text) + '\n', encoding='utf-8')
    return doc
