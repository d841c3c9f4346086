"""Numerical cores of anc_suite (no ROS): estimators, STR, PDC, FIR/LMS/FxLMS, IMC, dither,
metrics, and above them the composition (:mod:`anc_control.registry`,
:mod:`anc_control.experiment`, :func:`simulate`). No rclpy import anywhere below this package.

The core classes (``SelfTuningRegulator``, ``PlantDisturbanceCanceler``, ``FeedforwardFxLMS``,
``Dither``, …) are exported lazily, by the name of the class each section of the registry
builds; :func:`simulate` and :class:`SimResult` are imported here at once, because ``simulate``
is both a function and its module's name (a lazy export would be shadowed by the module once
something imported it)."""
from anc_control.simulate import SimResult, simulate

__all__ = ['single_blas_thread', 'RLS', 'Projection', 'make_estimator', 'attenuation_db',
           'run_metrics', 'SimResult', 'simulate']

#: the lazily exported names outside the registry: name → module
_OTHERS = {
    'single_blas_thread': 'anc_control.blas', 'RLS': 'anc_control.estimators',
    'Projection': 'anc_control.estimators', 'make_estimator': 'anc_control.estimators',
    'attenuation_db': 'anc_control.metrics', 'run_metrics': 'anc_control.metrics',
}


def _cores() -> dict:
    """Class name → ``module:class`` of every core of the registry that lives in this package."""
    from anc_control.registry import SECTIONS

    return {ref.partition(':')[2]: ref for s in SECTIONS.values()
            if (ref := s.core).startswith('anc_control.') and not s.selector}


def __getattr__(name: str):
    import importlib

    if name in _OTHERS:
        return getattr(importlib.import_module(_OTHERS[name]), name)
    ref = _cores().get(name)
    if ref is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    module, _, attr = ref.partition(':')
    return getattr(importlib.import_module(module), attr)
