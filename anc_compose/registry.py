"""The registry: every section of a parameter file (one per node) and every controller.

A :class:`Section` names its core, the core's schema, the node's own parameters
(:mod:`anc_compose.node_params`) and the defaults where the node's differ from the core's; a
:class:`Controller` adds the topic it publishes u on, whether it takes the dither, its driver
code in the plant's record and its relative cost; the inputs it steps on are its core's
declaration (``inputs``). What lists nodes or controllers reads it: the configuration check
of :func:`anc_compose.simulate` and ``anc study``, the nodes' declarations, the graph, the
study, the bench, ``docs/parameters.md`` and (through :mod:`anc_suite.registry`, which adds
each section's node class and executable) the console scripts and ``anc run``.
The plants are :data:`anc_plants.PLANTS`.

Adding a controller: its core (with a schema and its ``inputs``), its node (a thin subclass of
:class:`anc_suite.nodes.controller.ControllerNode`), an entry in :data:`CONTROLLERS` (with the
next free driver ``code``) and one in :data:`anc_suite.registry.NODES`, its section in the
parameter files, its tests.
"""
from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from anc_compose import node_params
from anc_control.schema import Schema

__all__ = ['Section', 'Controller', 'CONTROLLERS', 'SECTIONS', 'section', 'controller',
           'actuation_topics', 'driver_codes', 'job_cost']


def _load(ref: str):
    module, _, attr = ref.partition(':')
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class Section:
    """One section of a parameter file: a node, its core and all its parameters.

    Parameters
    ----------
    name : str
        The section name = the node name (``plant``, ``str``, …).
    core : str
        ``'module:attribute'`` of the core class ('' = no core); with ``selector``, of a
        function of the selector's value that returns the class.
    schema : str
        ``'module:attribute'`` of the core's :class:`~anc_control.schema.Schema` ('' = none);
        with ``selector``, of a function of the selector's value that returns it.
    node_params : Schema
        The node's own parameters (``node=True``).
    defaults : mapping
        Defaults of the section that differ from the core's (the node and simulate use them).
    fixed_core : bool
        The core's parameters are fixed at start (read-only on the node; the plant's physics).
    selector : str or None
        The node parameter that chooses the core (``plant``), if any.
    """

    name: str
    core: str
    schema: str
    node_params: Schema
    defaults: Mapping[str, Any] = field(default_factory=dict)
    fixed_core: bool = False
    selector: str | None = None

    def _chosen(self, values: Mapping) -> tuple:
        if self.selector is None:
            return ()
        return (values.get(self.selector, self.node_params[self.selector].default),)

    def core_class(self, values: Mapping | None = None):
        """The core class (for the selector's value in ``values``)."""
        return _load(self.core)(*self._chosen(values or {})) if self.selector else _load(self.core)

    def core_schema(self, values: Mapping | None = None) -> Schema:
        """The core's parameters as the node declares them (defaults of the section)."""
        if not self.schema:
            return Schema()
        obj = _load(self.schema)
        core = obj(*self._chosen(values or {})) if self.selector else obj
        if self.fixed_core:
            core = core.updated(read_only=True)
        return core.with_defaults(self.defaults)

    def node_schema(self, values: Mapping | None = None) -> Schema:
        """The parameters the node declares: its own, then the core's."""
        out = self.node_params | self.core_schema(values)
        out.label = self.name
        return out

    def full_schema(self, values: Mapping | None = None) -> Schema:
        """Every parameter of the section: :meth:`node_schema` and rclpy's own
        (``use_sim_time``)."""
        out = self.node_schema(values) | node_params.ROS_PARAMS
        out.label = self.name
        return out

    def check(self, values: Mapping) -> dict:
        """``values`` checked against :meth:`full_schema` (ValueError names the parameter)."""
        return self.full_schema(values).check(values)

    def core_args(self, values: Mapping) -> dict:
        """The core's keyword arguments for the section ``values``: checked, completed with the
        defaults; unset values (a default of None, an empty list) are left out, as by the node."""
        schema = self.full_schema(values)
        full = schema.complete(values)
        core = self.core_schema(values)
        return {n: v for n, v in full.items()
                if n in core and not (v == [] or (v is None and core[n].default is None))}

    def make_core(self, values: Mapping):
        """The core object of the section ``values`` (what the node builds)."""
        return self.core_class(values)(**self.core_args(values))


@dataclass(frozen=True)
class Controller(Section):
    """A controller section.

    Parameters
    ----------
    topic : str
        The topic it publishes u(k) on (a value of the plant's ``actuation_topic``).
    topics : tuple of str
        Every topic it publishes (``topic`` first).
    dither : bool
        It takes the identification dither δ(k) (``step(..., dither=δ)``; the dither node, or its
        core's own generator with ``dither_source: internal``).
    split : bool
        ``NodeGraph(split=True)`` makes it take its model from the identifier (Figure 1's split
        form).
    code : int
        Its ``driver`` code in the plant's per-sample record (≥ 1, unique, never reused: a
        recorded bag keeps its meaning whatever controllers are added later).
    cost : int
        Its CPU cost per sample relative to an open-loop plant run (the study's job order).
    c_topic : str
        The topic of its control part c(k) (u before the dither is added), '' = none (the study
        then takes c = u − δ).
    loop_model : bool
        Its loop runs on its plant model P̂ (the PDC): the study records the model's snapshots
        and judges its phase at the tone ("model off" beyond 90°).
    study_row : bool
        ``anc study`` runs it on every plant as a row beyond the paper (its section as each
        parameter file gives it; the paper's runs are ``config/study.yaml``).
    """

    topic: str = ''
    topics: tuple = ()
    dither: bool = False
    split: bool = False
    #: ``'module:function'`` of the multichannel core, built from the section's values when they
    #: give ``sensors`` or ``actuators`` > 1 ('' = single-channel only)
    multichannel: str = ''
    code: int = 0
    cost: int = 1
    c_topic: str = ''
    loop_model: bool = False
    study_row: bool = False

    @property
    def inputs(self) -> tuple:
        """The signals its core steps on, as the core declares them (``inputs``: ``'y'`` and,
        for a controller on the plant's reference, ``'x'``)."""
        return tuple(getattr(self.core_class(), 'inputs', ('y',)))

    @property
    def reference(self) -> bool:
        """It takes the plant's reference x(k) (``plant/x``; ``step(y, x=x, …)``)."""
        return 'x' in self.inputs

    def make_core(self, values: Mapping):
        sizes = {k: values[k] for k in ('sensors', 'actuators') if k in values}
        if self.multichannel and sizes:
            if any(v != 1 for v in sizes.values()):
                return _load(self.multichannel)(
                    {k: v for k, v in values.items() if k not in self.node_params})
            values = {k: v for k, v in values.items() if k not in sizes}
        return super().make_core(values)


def _controller_params(dither: bool) -> Schema:
    if dither:
        return node_params.CONTROLLER_PARAMS | node_params.DITHER_INPUT_PARAMS
    return node_params.CONTROLLER_PARAMS


#: the controllers (the first is the default of a run and of the plant's ``actuation_topic``)
CONTROLLERS: dict[str, Controller] = {
    'str': Controller('str', 'anc_control.str:SelfTuningRegulator', 'anc_control.str:STR_SCHEMA',
                      _controller_params(False), topic='str/u', topics=('str/u',), split=True,
                      code=1, cost=4),
    'pdc': Controller('pdc', 'anc_control.pdc:PlantDisturbanceCanceler',
                      'anc_control.pdc:PDC_SCHEMA', _controller_params(True), topic='pdc/u',
                      topics=('pdc/u', 'pdc/c', 'pdc/d_hat'), dither=True, code=2, cost=10,
                      c_topic='pdc/c', loop_model=True),
    'fxlms': Controller('fxlms', 'anc_control.feedforward:FeedforwardFxLMS',
                        'anc_control.feedforward:FEEDFORWARD_SCHEMA', _controller_params(True),
                        topic='fxlms/u', topics=('fxlms/u',), dither=True, code=3, cost=4,
                        multichannel='anc_control.multichannel:make_multichannel_fxlms'),
    'imc': Controller('imc', 'anc_control.imc:FeedbackImcFxLMS', 'anc_control.imc:IMC_SCHEMA',
                      _controller_params(True), topic='imc/u', topics=('imc/u',), dither=True,
                      code=4, cost=4, study_row=True),
}


def actuation_topics() -> tuple:
    """The topics a controller drives the plant on (``str/u``, ``pdc/u``, …)."""
    return tuple(c.topic for c in CONTROLLERS.values())


def driver_codes() -> dict:
    """``{actuation topic: code}`` of the plant's per-sample ``driver`` record (None → 0: no
    controller drove the sample): each controller's own ``code``."""
    codes = {c.topic: c.code for c in CONTROLLERS.values()}
    if len(set(codes.values())) != len(codes) or min(codes.values()) < 1:
        raise ValueError(f'the controllers\' driver codes must be unique and >= 1, got {codes}')
    return {None: 0, **codes}


def job_cost(kind: str) -> int:
    """The relative CPU cost per sample of a run of ``kind`` ('none' or a controller)."""
    return 1 if kind == 'none' else controller(kind).cost


def _recorded_topics() -> list:
    from anc_msgs_py import TOPICS

    out = list(TOPICS.values())
    out += [t for c in CONTROLLERS.values() for t in c.topics if t not in out]
    return out


def _plants() -> tuple:
    from anc_plants import PLANTS

    return tuple(PLANTS)


#: every section of a parameter file, in the order of the docs
SECTIONS: dict[str, Section] = {
    'plant': Section('plant', 'anc_plants:plant_class', 'anc_plants:plant_schema',
                     node_params.plant_params(_plants(), actuation_topics()), fixed_core=True,
                     selector='plant'),
    'identifier': Section('identifier', 'anc_control.armax:ArxIdentifier',
                          'anc_control.armax:IDENTIFIER_SCHEMA', node_params.IDENTIFIER_PARAMS),
    **CONTROLLERS,
    'dither': Section('dither', 'anc_control.dither:Dither', 'anc_control.dither:DITHER_SCHEMA',
                      node_params.DITHER_PARAMS, defaults={'seed': 7}),
    'recorder': Section('recorder', '', '', node_params.recorder_params(_recorded_topics(),
                                                                         _plants())),
    'audio_io': Section('audio_io', 'anc_plants.audio:AudioLoop', 'anc_plants.audio:AUDIO_SCHEMA',
                        node_params.audio_io_params(actuation_topics())),
}


def section(name: str) -> Section:
    """The section ``name``; ValueError naming the valid ones otherwise."""
    if name not in SECTIONS:
        raise ValueError(f'unknown node section {name!r}; valid: {", ".join(SECTIONS)}')
    return SECTIONS[name]


def controller(name: str) -> Controller:
    """The controller ``name``; ValueError naming the valid ones otherwise."""
    if name not in CONTROLLERS:
        raise ValueError(f'controller must be one of {", ".join(CONTROLLERS)}, got {name!r}')
    return CONTROLLERS[name]
