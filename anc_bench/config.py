"""The cases of ``config/bench.yaml``: which experiments and controllers the controller,
``simulate`` and host cases run (the registry's controllers, the experiments' parameter files)."""
from __future__ import annotations

from functools import lru_cache
from typing import Any

__all__ = ['bench_cases']

_KEYS = {'controllers': ({'experiment', 'controller'}, {'section'}),
         'simulate': ({'experiment', 'controller'}, {'section'}),
         'hosts': ({'experiment', 'controllers', 'rate_hz'}, {'events'}),
         'audio': ({'rate_hz', 'period', 'params'}, set())}


def _check(group: str, name: str, case: Any, where: str) -> dict:
    from anc_compose.experiment import EXPERIMENTS
    from anc_compose.registry import CONTROLLERS

    need, may = _KEYS[group]
    if group == 'hosts' and isinstance(case, dict) and 'params' in case:
        need, may = {'params', 'controllers', 'rate_hz'}, {'channels'}
    if not isinstance(case, dict) or not need <= set(case) <= need | may:
        raise ValueError(f'{where}: {group}.{name} needs {sorted(need)} (and may have '
                         f'{sorted(may)}), got {case!r}')
    if group == 'audio':
        rate, period = case['rate_hz'], case['period']
        if not (isinstance(rate, int) and rate > 0 and isinstance(period, int) and period > 0
                and period & (period - 1) == 0 and isinstance(case['params'], str)):
            raise ValueError(f'{where}: {group}.{name}: rate_hz a positive integer, period a power '
                             f'of two (frames), params a parameter file, got {case!r}')
        return dict(case)
    if group == 'hosts' and 'params' in case:
        if not (isinstance(case['params'], str) and case['controllers'] == ['fxlms']
                and isinstance(case['rate_hz'], int) and case['rate_hz'] > 0
                and (int(case.get('channels', 2)) >= 2)):
            raise ValueError(f'{where}: {group}.{name}: params a parameter file of a '
                             'multichannel plant, controllers [fxlms], rate_hz a positive integer, '
                             f'channels >= 2 if given, got {case!r}')
        return dict(case)
    ctrls = case['controllers'] if group == 'hosts' else [case['controller']]
    if case['experiment'] not in EXPERIMENTS or not ctrls or any(c not in CONTROLLERS
                                                                 for c in ctrls):
        raise ValueError(f'{where}: {group}.{name}: experiment must be one of {EXPERIMENTS} and '
                         f'controllers of {tuple(CONTROLLERS)}, got {case!r}')
    for ev in case.get('events') or []:
        if not (isinstance(ev, list) and len(ev) == 4 and 0.0 < float(ev[0]) < 1.0):
            raise ValueError(f'{where}: {group}.{name}: an event is [fraction in (0, 1), node, '
                             f'parameter, value], got {ev!r}')
    return dict(case)


@lru_cache(maxsize=None)
def bench_cases(path: str | None = None) -> dict:
    """``{group: {case name: case}}`` of ``config/bench.yaml`` (or ``path``), checked (ValueError
    names the file, the case and what is wrong)."""
    import yaml

    from anc_core.paths import config_dir

    where = path or str(config_dir() / 'bench.yaml')
    with open(where, encoding='utf-8') as fh:
        doc = yaml.safe_load(fh)
    if not isinstance(doc, dict) or set(doc) != set(_KEYS):
        raise ValueError(f'{where}: must hold exactly the groups {sorted(_KEYS)}')
    return {g: {str(n): _check(g, str(n), c, where) for n, c in (doc[g] or {}).items()}
            for g in _KEYS}
