"""Numerical cores of anc_suite (no ROS): estimators, STR, PDC, FIR/LMS/FxLMS, dither,
metrics and the in-process :func:`simulate`. No rclpy import anywhere below this package."""
from anc_control.blas import single_blas_thread
from anc_control.estimators import RLS, Projection, make_estimator
from anc_control.metrics import attenuation_db, run_metrics
from anc_control.simulate import SimResult, simulate

__all__ = ['single_blas_thread', 'RLS', 'Projection', 'make_estimator', 'attenuation_db',
           'run_metrics', 'SimResult', 'simulate']


def __getattr__(name):  # lazy: the controllers land in their own modules
    if name == 'SelfTuningRegulator':
        from anc_control.str import SelfTuningRegulator
        return SelfTuningRegulator
    if name == 'PlantDisturbanceCanceler':
        from anc_control.pdc import PlantDisturbanceCanceler
        return PlantDisturbanceCanceler
    if name == 'FeedforwardFxLMS':
        from anc_control.feedforward import FeedforwardFxLMS
        return FeedforwardFxLMS
    if name == 'Dither':
        from anc_control.dither import Dither
        return Dither
    raise AttributeError(name)
