"""Hostile inputs for the adaptive controllers in their plants' loops (issue "Robust
adaptation"): after the controller has converged, a span with a sensor stuck at its last value
(``stuck``), a dead sensor (``dead``: 0), an actuator that saturates at a third of the largest
|u| before the span, the controller told the u applied (``saturating``), or a path that flips
sign every 300 samples, the controller told the u it sent (``flipping``); then the recovery.
``test/test_hostile_inputs.py`` runs these cases and asserts on them; from the command line::

    python scripts/hostile_inputs.py --seeds 3                 # every case, every input
    python scripts/hostile_inputs.py --input saturating --no-supervisor

prints the dB over the last quarter of the recovery against the uncontrolled twin, per seed.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from anc_compose.simulate import Lockstep, resolve_config
from anc_suite.study.runs import _overrides

__all__ = ['CASES', 'HOSTILE', 'LENGTHS', 'run_hostile', 'main']

#: (samples before the hostile span, its length, the recovery after it) per plant
LENGTHS = {'isolator': (16000, 4000, 12000), 'duct': (12000, 3000, 12000),
           'magnetostrictive': (10000, 2000, 10000)}
#: every adaptive controller with a supervisor, on a plant it is tuned for
CASES = [('isolator', 'str', {}), ('isolator', 'pdc', {'tuning': 'online', 'scheme': 'B'}),
         ('isolator', 'imc', {}), ('duct', 'fxlms', {}), ('magnetostrictive', 'pdc', {})]
HOSTILE = ('stuck', 'dead', 'saturating', 'flipping')
FLIP_EVERY = 300
#: the saturating actuator's range: this fraction of the largest |u| before the span
SATURATE_AT = 1.0 / 3.0


def run_hostile(plant: str, kind: str, section: dict, hostile: str | None, seed: int = 1):
    """The loop of :func:`anc_compose.simulate` (plant and dither seeds offset together by
    ``seed``) with the hostile span (None: none); returns (dB over the last quarter of the
    recovery against the uncontrolled twin, the commanded u, the controller at the end)."""
    n0, h, r = LENGTHS[plant]
    n = n0 + h + r
    over = _overrides(plant, {kind: dict(section)}, seed)
    run = Lockstep(resolve_config({'experiment': plant, 'controller': kind, 'samples': n, **over}))
    ref = Lockstep(resolve_config({'experiment': plant, 'controller': 'none', 'samples': n,
                                   **over})).advance(n)
    p, c, dither = run.plant, run.ctrl, run.dither_gen
    yk, u_prev, stuck, lim = run.yk, None, None, math.inf
    y, u_cmd = np.empty(n), np.empty(n)
    for k in range(n):
        y[k] = yk
        on = hostile is not None and n0 <= k < n0 + h
        y_in = yk
        if on and hostile == 'stuck':
            stuck = yk if stuck is None else stuck
            y_in = stuck
        elif on and hostile == 'dead':
            y_in = 0.0
        if run.dithered:
            u = c.step(y_in, x=p.x, u_prev=u_prev,
                       dither=None if dither is None else dither.sample())
        else:
            u = c.step(y_in, x=p.x, u_prev=u_prev)
        u_cmd[k] = u
        if on and hostile == 'saturating':
            if k == n0:      # a third of the largest |u| of the last 1000 samples
                lim = SATURATE_AT * float(np.max(np.abs(u_cmd[n0 - 1000:n0])))
            applied = min(max(u, -lim), lim)
            yk = p.step(applied)
            u_prev = applied
        elif on and hostile == 'flipping':
            sign = -1.0 if ((k - n0) // FLIP_EVERY) % 2 else 1.0
            yk = p.step(sign * u)         # the leads reversed; the controller is told what it sent
            u_prev = p.u_applied * sign
        else:
            yk = p.step(u)
            u_prev = p.u_applied
    tail = slice(n - r // 4, n)
    db = 20.0 * math.log10(float(np.std(ref.y[tail]) / np.std(y[tail])))
    return db, u_cmd, c



def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', type=int, default=3)
    ap.add_argument('--input', choices=HOSTILE, action='append',
                    help='hostile input (repeatable; default: every one)')
    ap.add_argument('--no-supervisor', action='store_true',
                    help='the controllers as their files configure them (default: supervisor on)')
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error('--seeds must be >= 1')
    inputs = a.input or list(HOSTILE)
    print(f'{"plant":17s} {"controller":10s} {"input":11s} dB per seed 1..{a.seeds}')
    for plant, kind, section in CASES:
        sec = dict(section) if a.no_supervisor else {**section, 'supervisor': True}
        for hostile in [None, *inputs]:
            dbs = [run_hostile(plant, kind, sec, hostile, s)[0] for s in range(1, a.seeds + 1)]
            print(f'{plant:17s} {kind:10s} {hostile or "none":11s} '
                  + ', '.join(f'{v:.1f}' for v in dbs), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
