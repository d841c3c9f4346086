"""The composition of anc_suite, above the plant cores (:mod:`anc_plants`) and the control cores
(:mod:`anc_control`): the registry of every node section and controller
(:mod:`anc_compose.registry`), the nodes' own settings (:mod:`anc_compose.node_params`), the
experiments' parameter files (:mod:`anc_compose.experiment`) and the in-process runs
(:func:`simulate`, :mod:`anc_compose.simulate_multichannel`). No rclpy import here.

The core classes of the registry (``SelfTuningRegulator``, ``PlantDisturbanceCanceler``,
``FeedforwardFxLMS``, ``Dither``, …) are exported lazily, by the name of the class each section
builds; :func:`simulate` and :class:`SimResult` are imported at once (``simulate`` is both a
function and its module's name: a lazy export would be shadowed by the module once something
imported it)."""
from anc_compose.simulate import SimResult, simulate

__all__ = ['SimResult', 'simulate']


def _cores() -> dict:
    """Class name → ``module:class`` of every core of the registry (not the plant's, whose
    class the ``plant`` parameter chooses)."""
    from anc_compose.registry import SECTIONS

    return {ref.partition(':')[2]: ref for s in SECTIONS.values()
            if (ref := s.core) and not s.selector}


def __getattr__(name: str):
    import importlib

    ref = _cores().get(name)
    if ref is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    module, _, attr = ref.partition(':')
    return getattr(importlib.import_module(module), attr)
