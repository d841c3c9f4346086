"""Experiment configurations: the ``config/<name>.yaml`` parameter files as plain dicts.

A parameter file is in ``ros__parameters`` form, one section per node (``plant``, ``identifier``,
``str``, ``pdc``, ``dither``, ``recorder``), so the same file serves ``--params-file`` for the
nodes and :func:`anc_compose.simulate` in-process.
"""
from __future__ import annotations

import copy
import functools
import os
from pathlib import Path

import yaml

from anc_core.paths import config_dir
from anc_plants import DATA_PLANTS, PLANTS

__all__ = ['EXPERIMENTS', 'config_dir', 'load_experiment', 'plant_kwargs']

#: the experiments: one parameter file ``config/<plant>.yaml`` per plant of the paper (the
#: data-defined plants of the registry have none of their own)
EXPERIMENTS = tuple(p for p in PLANTS if p not in DATA_PLANTS)


def _strip(doc: dict, path) -> dict:
    if not isinstance(doc, dict):
        raise ValueError(f'{path}: a parameter file must map node names to sections')
    out = {}
    for node, section in doc.items():
        name = str(node).lstrip('/').split('/')[-1]
        if not isinstance(section, dict) or 'ros__parameters' not in section:
            raise ValueError(f'{path}: section {node!r} has no ros__parameters')
        params = section['ros__parameters'] or {}
        if not isinstance(params, dict):
            raise ValueError(f'{path}: {node}.ros__parameters must be a mapping')
        out[name] = dict(params)
    return out


def load_experiment(name_or_path: str | os.PathLike) -> dict:
    """Read an experiment by name (``isolator``, ``magnetostrictive``, ``duct``) or file path.

    Returns ``{node_name: {parameter: value}}``. Raises ValueError / FileNotFoundError with the
    offending file named.
    """
    text = str(name_or_path)
    path = Path(text)
    if text in EXPERIMENTS and not path.exists():
        path = config_dir() / f'{text}.yaml'
    if not path.is_file():
        raise FileNotFoundError(f'no such experiment or parameter file: {text}')
    st = path.stat()
    return copy.deepcopy(_parsed(str(path.resolve()), st.st_mtime_ns, st.st_size, str(path)))


#: libyaml's parser when PyYAML has it (the same constructors: the same values, ~10× faster)
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


@functools.lru_cache(maxsize=32)
def _parsed(path: str, _mtime_ns: int, _size: int, shown: str) -> dict:
    """The sections of the parameter file ``path`` as it is on disk (cached per modification
    time and size: a run of many in-process seeds parses each file once; callers get copies);
    errors name the file as ``shown``."""
    with open(path, encoding='utf-8') as fh:
        try:
            doc = yaml.load(fh, Loader=_LOADER)
        except yaml.YAMLError as exc:
            raise ValueError(f'{shown}: not valid YAML: {exc}') from exc
    return _strip(doc, shown)


def plant_kwargs(plant_section: dict) -> tuple[str, dict]:
    """Split a plant section into ``(plant name, make_plant keyword arguments)``: the plant's
    parameters by the registry's plant section (checked, with the defaults), not the node's."""
    from anc_compose.registry import SECTIONS

    section = SECTIONS['plant']
    values = copy.deepcopy(plant_section)
    name = values.get('plant', section.node_params['plant'].default)
    return name, section.core_args(values)
