"""Plant simulators of the three experiments of Shaw's comparative study (no ROS imports).

``make_plant(name, **params)`` builds one of

* ``'isolator'`` — :class:`anc_plants.isolator.IsolatorPlant`, the paper's 2-DOF system (§4);
* ``'magnetostrictive'`` — :class:`anc_plants.magnetostrictive.MagnetostrictivePlant` (§5);
* ``'duct'`` — :class:`anc_plants.duct.DuctPlant`, 1-D acoustic duct (§6);
* ``'fir'``, ``'lti'`` — :class:`anc_plants.data.FirPlant`, :class:`anc_plants.data.LtiPlant`:
  your own plant from impulse responses (arrays or files) or discrete transfer functions.

All share the streaming API of :class:`anc_plants.base.Plant` (``reset``, ``step``, ``d``,
``noise``, ``u_applied``, ``k``, ``dt``, ``period_samples``). See docs/plants.md.
"""
from __future__ import annotations

import importlib

from .base import Param, Plant, parse_schedule

#: the plant registry: plant name → "module:class"
PLANTS = {
    'isolator': 'isolator:IsolatorPlant',
    'magnetostrictive': 'magnetostrictive:MagnetostrictivePlant',
    'duct': 'duct:DuctPlant',
    'fir': 'data:FirPlant',
    'lti': 'data:LtiPlant',
}

#: the plants defined by the user's data (impulse responses, transfer functions): no experiment
#: parameter file of their own
DATA_PLANTS = frozenset({'fir', 'lti'})

__all__ = ['PLANTS', 'DATA_PLANTS', 'Param', 'Plant', 'make_plant', 'plant_class', 'plant_schema',
           'parse_schedule']


def plant_class(name: str) -> type[Plant]:
    """The :class:`Plant` subclass for ``name`` ∈ {isolator, magnetostrictive, duct, fir, lti}."""
    if name not in PLANTS:
        raise ValueError(f'plant must be one of {sorted(PLANTS)}, got {name!r}')
    mod, cls = PLANTS[name].split(':')
    return getattr(importlib.import_module(f'{__name__}.{mod}'), cls)


def plant_schema(name: str):
    """Every parameter of the plant ``name`` (:meth:`anc_plants.base.Plant.schema`)."""
    return plant_class(name).schema()


def make_plant(name: str, **params) -> Plant:
    """Build the plant ``name`` with keyword parameters (see each class and docs/plants.md).

    Raises
    ------
    ValueError
        Unknown plant name, unknown parameter, or a value outside its valid range (the message
        names the parameter and the range).
    """
    if name in DATA_PLANTS:
        # paths of several actuators or sensors: the K-input, M-output plants
        from .multichannel import multichannel_class

        mc = multichannel_class(name, params)
        if mc is not None:
            return mc(**params)
    return plant_class(name)(**params)
