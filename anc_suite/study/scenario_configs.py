"""The scenario study's configurations (the rows of its table): ``study.configurations`` of
``config/scenarios.yaml``, each a controller of the registry with its section's settings,
adapting or frozen at the onset."""
from __future__ import annotations

__all__ = ['CONTROLLERS', 'DOCS', 'FROZEN_OF', 'JUDGED']


def _configurations() -> dict:
    """The ``study.configurations`` of ``config/scenarios.yaml``: name → its entry, checked
    (ValueError names the file, the configuration and what is wrong)."""
    from anc_compose.registry import CONTROLLERS as REGISTRY
    from anc_plants.scenarios import load_scenarios

    where = 'config/scenarios.yaml, study.configurations'
    confs = (load_scenarios().get('study') or {}).get('configurations')
    if not isinstance(confs, dict) or not confs:
        raise ValueError(f'{where}: must map configuration names to entries')
    keys = {'controller', 'section', 'frozen_of', 'judged', 'doc'}
    for name, c in confs.items():
        if not isinstance(c, dict) or set(c) - keys or c.get('controller') not in REGISTRY:
            raise ValueError(f'{where}: {name!r} needs `controller` (one of {tuple(REGISTRY)}) '
                             f'and only {sorted(keys)}, got {c!r}')
        if not isinstance(c.get('doc', ''), str):
            raise ValueError(f'{where}: {name!r}: doc must be a phrase, got {c["doc"]!r}')
        twin = c.get('frozen_of')
        if twin is not None and (twin not in confs or confs[twin]['controller'] != c['controller']
                                 or confs[twin].get('frozen_of')):
            raise ValueError(f'{where}: {name!r}: frozen_of must name an adapting configuration '
                             f'of the same controller, got {twin!r}')
    return confs


_CONFIGURATIONS = _configurations()

#: the configurations of the table (its rows' ``controller`` column): name → (the registry's
#: controller, section overrides, frozen at k0)
CONTROLLERS = {name: (c['controller'], {c['controller']: dict(c['section'])} if c.get('section')
                      else {}, 'frozen_of' in c)
               for name, c in _CONFIGURATIONS.items()}

#: what each configuration is (its ``doc``), for the report
DOCS = {name: ' '.join(str(c.get('doc', '')).split()) for name, c in _CONFIGURATIONS.items()}

#: a frozen configuration → the same controller adapting
FROZEN_OF = {name: c['frozen_of'] for name, c in _CONFIGURATIONS.items() if 'frozen_of' in c}

#: the configurations whose re-convergence after the jump the report checks (within 3 dB)
JUDGED = tuple(name for name, c in _CONFIGURATIONS.items() if c.get('judged'))
