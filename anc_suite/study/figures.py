"""The study's figures: each run's time response against the paper's, the running attenuation of
each plant's runs, and the scenarios' curves."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from anc_suite.study.runs import (
    PAPER_FIGURE,
    UNITS,
    _time_unit,
)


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
