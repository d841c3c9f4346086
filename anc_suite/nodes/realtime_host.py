"""``realtime_host``: the plant simulator with the controllers and the dither composed into its
sample clock, in one process (the ros2_control way; :mod:`anc_suite.ros.host`).

Every node stays an rclpy node with its parameters, services and counters (``plant``, the
controllers named in the plant's ``host_controllers`` — default: the one of
``actuation_topic`` — and ``dither`` when a controller takes the dither from the topic); the
parameter file's sections configure them as for the separate executables::

    realtime_host --ros-args --params-file config/duct.yaml -p plant:mode:=realtime \\
        -p 'plant:host_controllers:=[str, pdc]' -p plant:max_samples:=180000

(``-p node:name:=value`` sets one node's parameter; under a ``-r __ns:=…`` remap neither it
nor a file's ``plant:`` section matches: write the sections as ``/**/plant:``.)

On the sample path the clock calls the active controller's core directly: no message, executor
or other process lies between y(k) and u(k). Every topic (``plant/y``, ``plant/u``, ``plant/d``,
``plant/x``, ``str/u``, ``pdc/u``, ``pdc/c``, ``pdc/d_hat``, ``dither/delta``) is published in
frames of ``host_frame_s`` (10 ms) for the recorder and monitors: a subscriber in another process
sees every index once. The clock starts once every stream has a subscriber as plant/y does (a
recorder started first gets index 0 of each), or after ``start_delay_s`` when nobody listens.
The live swap (the plant's ``actuation_topic``) and retunes (any controller parameter) are
validated on the executor thread and applied by the clock at a sample boundary.

``mode: lockstep`` runs the same loop as fast as it goes (no wall clock); ``realtime`` ticks at
the plant's rate (late ticks, tick lateness and y → u latency with histograms in the exit
report). The split form (``model_source: topic``) and the identifier are not hosted.
"""
from __future__ import annotations

import sys
from typing import Any

from anc_control.registry import CONTROLLERS
from anc_suite.nodes.controller import ControllerNode
from anc_suite.nodes.dither import DitherGenerator
from anc_suite.nodes.plant import PlantSimulator
from anc_suite.registry import node_class
from anc_suite.ros.host import ControlHost, realtime_setup
from anc_suite.ros.runner import run_node

__all__ = ['build_host', 'compose', 'host_controllers', 'main']


def host_controllers(plant: PlantSimulator) -> list[str]:
    """The controllers to compose: the plant's ``host_controllers`` (checked against the
    registry), else the one driving ``actuation_topic`` (none in open loop)."""
    names = plant.param('host_controllers') or []
    if not names:
        topic = plant.actuation_topic
        names = [c for c, e in CONTROLLERS.items() if e.topic == topic]
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise ValueError(f'host_controllers: unknown controller(s) {unknown}; choose from '
                         f'{", ".join(CONTROLLERS)}')
    if len(set(names)) != len(names):
        raise ValueError(f'host_controllers: {names} names a controller twice')
    return list(names)


def _make(section: str, overrides: dict | None, kw: dict) -> Any:
    from anc_suite.ros.graph import to_parameters

    params = to_parameters((overrides or {}).get(section, {}))
    return node_class(section)(parameter_overrides=params, **kw)


def compose(host: ControlHost, names, overrides: dict | None = None, **node_kwargs) -> list:
    """Build the controller nodes ``names`` (registry names) and, when one of them takes the
    dither from the topic, the dither node; join them to ``host``. Returns the nodes built (the
    caller adds them to its executor and destroys them); on an error none is left."""
    nodes: list[Any] = []
    try:
        ctrls: list[ControllerNode] = [_make(name, overrides, node_kwargs) for name in names]
        nodes.extend(ctrls)
        if any(c.dither_source == 'topic' for c in ctrls):
            dither: DitherGenerator = _make('dither', overrides, node_kwargs)
            nodes.append(dither)
            dither.join_host()
            host.set_dither(dither.host_delta)
        for c in ctrls:
            c.join_host(host)
            host.add_controller(c)
    except BaseException:
        for node in nodes:
            node.destroy_node()
        raise
    return nodes


def build_host(overrides: dict | None = None, *, hygiene: bool = False, **node_kwargs
               ) -> PlantSimulator:
    """The plant node with its host attached (controllers and dither composed).

    ``overrides``: ``{section: {parameter: value}}`` (in-process use; a console script takes its
    parameters from ``--ros-args``). ``hygiene``: also pin the CPU / lock memory as the plant's
    parameters say (:func:`anc_suite.ros.host.realtime_setup`; the console script does).
    ``node_kwargs`` (``context=``, ``namespace=``) go to every node. The other nodes are in
    ``plant.host_nodes``; add them to the executor with the plant.
    """
    plant = _make('plant', overrides, node_kwargs)
    try:
        frame = max(1, int(round(float(plant.param('host_frame_s')) / plant.dt)))
        host = ControlHost(plant, plant.dt, frame)
        nodes = compose(host, host_controllers(plant), overrides, **node_kwargs)
        plant.attach_host(host, nodes)
    except BaseException:
        plant.destroy_node()
        raise
    if hygiene:
        # this thread spins the executor: SCHED_FIFO one below the clock, so that when it holds
        # the GIL at a tick it gets a CPU at once to hand it over (no priority inversion)
        log = plant.get_logger()
        prio = int(plant.param('realtime_priority'))
        for line in realtime_setup(max(prio - 1, 0), int(plant.param('cpu_affinity')),
                                   bool(plant.param('lock_memory'))):
            log.info(line)
    return plant


def main(argv=None) -> int:
    """Console script ``realtime_host``."""
    return run_node(lambda: build_host(hygiene=True), argv, name='realtime_host')


if __name__ == '__main__':
    sys.exit(main())
