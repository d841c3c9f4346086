"""The node half of the registry: for every section of :data:`anc_compose.registry.SECTIONS`,
its node class and its console script.

Plain data without imports of the package, so that ``setup.py`` reads it without numpy or rclpy
(it loads this file by path). ``setup.py`` (console scripts), ``anc run``
(:data:`anc_suite.cli.ros.EXECUTABLES`), the graph, the study and the bench read it; the
executable names are what users and launch files know: keep them.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ['Node', 'NODES', 'COMPOSED', 'EXECUTABLES', 'CLI', 'node_class', 'executable']


@dataclass(frozen=True)
class Node:
    """A node of the suite.

    Parameters
    ----------
    executable : str
        Its console script (``ros2 run anc_suite <executable>``, ``anc run <executable>``).
    module : str
        The module holding the node class and ``main``.
    cls : str
        The node class's name in ``module``.
    needs : str
        What the machine must offer before the node can start ('' = nothing): a node that
        needs hardware or an audio server is left out of the tables that start every node
        (the reliability parameter table, the discovery timing of ``anc bench``); its own
        tests start what it needs.
    """

    executable: str
    module: str
    cls: str
    needs: str = ''

    @property
    def entry_point(self) -> str:
        """``module:main``, the console script's target."""
        return f'{self.module}:main'


#: section (= node name) → node, in the order of the console scripts
NODES = {
    'plant': Node('plant_simulator', 'anc_suite.nodes.plant', 'PlantSimulator'),
    'identifier': Node('system_identifier', 'anc_suite.nodes.identifier', 'SystemIdentifier'),
    'str': Node('str_controller', 'anc_suite.nodes.str_controller', 'StrController'),
    'pdc': Node('pdc_controller', 'anc_suite.nodes.pdc_controller', 'PdcController'),
    'fxlms': Node('fxlms_controller', 'anc_suite.nodes.fxlms_controller', 'FxlmsController'),
    'imc': Node('imc_controller', 'anc_suite.nodes.imc_controller', 'ImcController'),
    'dither': Node('dither_generator', 'anc_suite.nodes.dither', 'DitherGenerator'),
    'recorder': Node('bag_recorder', 'anc_suite.nodes.recorder', 'BagRecorder'),
    'audio_io': Node('audio_io', 'anc_suite.nodes.audio_io', 'AudioIO',
                     needs='a JACK server or a PortAudio device'),
}

#: executables that compose several nodes in one process (no section of their own)
COMPOSED = {
    'realtime_host': Node('realtime_host', 'anc_suite.nodes.realtime_host', 'HostedPlant'),
}

#: executable → ``module:main`` of every node's console script, then the composed ones
EXECUTABLES = {n.executable: n.entry_point for n in (*NODES.values(), *COMPOSED.values())}

#: the command line's console script
CLI = ('anc', 'anc_suite.cli:main')


def node_class(section: str) -> type:
    """The node class of ``section`` (imports its module: rclpy)."""
    node = NODES[section]
    return getattr(importlib.import_module(node.module), node.cls)


def executable(section: str) -> str:
    """The console script of ``section``."""
    return NODES[section].executable
