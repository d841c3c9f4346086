"""The control cores of anc_suite (no ROS): estimators, the STR, the PDC, FIR/LMS/FxLMS, the
feedback IMC, the multichannel FxLMS, dither, metrics. They stand on the ground floor
(:mod:`anc_core`) only: nothing here imports :mod:`anc_plants` or the composition above both
(:mod:`anc_compose`: the registry, the parameter files, :func:`anc_compose.simulate`).

A few building blocks are exported lazily from here; the controllers from their modules
(``anc_control.pdc.PlantDisturbanceCanceler``, …) or, by the registry's names, from
:mod:`anc_compose`."""

__all__ = ['single_blas_thread', 'RLS', 'Projection', 'make_estimator', 'attenuation_db',
           'run_metrics']

#: the lazily exported names: name → module
_EXPORTS = {
    'single_blas_thread': 'anc_control.blas', 'RLS': 'anc_control.estimators',
    'Projection': 'anc_control.estimators', 'make_estimator': 'anc_control.estimators',
    'attenuation_db': 'anc_control.metrics', 'run_metrics': 'anc_control.metrics',
}


def __getattr__(name: str):
    import importlib

    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(_EXPORTS[name]), name)
