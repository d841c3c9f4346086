"""What a live retune costs the sample clock: the core's ``configure`` against the split path.

Usage: ``python scripts/retune_cost.py [repeats]`` (run it with ``PYTHONPATH`` set to the tree
to measure, e.g. two checkouts one after the other; a tree whose cores have no ``prepare`` only
reports ``configure``).

The cores of ``config/magnetostrictive.yaml`` (PDC, STR; FxLMS: its section), each run for 2000
samples of noise first, then a change alternated between two values (PDC η, STR forgetting,
FxLMS mu), ``repeats`` times (default 2000). Wall time (``time.perf_counter``) of

* ``configure`` — what the clock thread ran per change before the split;
* ``apply_prepared`` — what the clock thread runs now (``prepare`` ran on the executor thread);
* ``prepare`` — the executor thread's share.

Prints median and p99 in µs. The machine's other load moves the p99.
"""
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from anc_compose.registry import CONTROLLERS

CHANGES = {'pdc': ('eta', 1.0e-7, 2.0e-7), 'str': ('forgetting', 1.0, 0.9995),
           'fxlms': ('mu', 0.01, 0.02)}


def _core(kind: str, section: dict):
    entry = CONTROLLERS[kind]
    names = set(entry.core_schema(section))
    core = entry.core_class(section)(**{k: v for k, v in section.items() if k in names})
    rng = np.random.default_rng(0)
    for y, x in rng.normal(size=(2000, 2)):
        core.step(float(y), x=float(x))
    return core


def _stats(ts: list[float]) -> str:
    us = sorted(1e6 * t for t in ts)
    return f'median {statistics.median(us):7.1f} µs, p99 {us[int(0.99 * (len(us) - 1))]:7.1f} µs'


def main(repeats: int = 2000) -> None:
    cfg = {str(k).split('/')[-1]: v for k, v in yaml.safe_load(Path(__file__).resolve().parents[1]
           .joinpath('config', 'magnetostrictive.yaml').read_text()).items()}
    for kind, (name, a, b) in CHANGES.items():
        core = _core(kind, cfg[kind]['ros__parameters'])
        t_conf, t_prep, t_apply = [], [], []
        for i in range(repeats):
            v = b if i % 2 == 0 else a
            t0 = time.perf_counter()
            core.configure(**{name: v})
            t_conf.append(time.perf_counter() - t0)
        if hasattr(core, 'prepare'):
            for i in range(repeats):
                v = b if i % 2 == 0 else a
                t0 = time.perf_counter()
                prepared = core.prepare(**{name: v})
                t1 = time.perf_counter()
                core.apply_prepared(prepared)
                t2 = time.perf_counter()
                t_prep.append(t1 - t0)
                t_apply.append(t2 - t1)
        print(f'{kind} {name}: configure       {_stats(t_conf)}')
        if t_apply:
            print(f'{kind} {name}: apply_prepared  {_stats(t_apply)}  (clock thread)')
            print(f'{kind} {name}: prepare         {_stats(t_prep)}  (executor thread)')


if __name__ == '__main__':
    main(*(int(a) for a in sys.argv[1:2]))
