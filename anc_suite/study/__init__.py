"""``anc study``: the paper's comparison end to end.

:mod:`~anc_suite.study.runs` (the runs, their seeds and metrics, the paired statistics),
:mod:`~anc_suite.study.scenarios` (the non-stationary runs), :mod:`~anc_suite.study.jobs` (local
processes or a Dask cluster), :mod:`~anc_suite.study.report` (figures, tables, verdicts) and
:mod:`~anc_suite.study.pipeline` (:func:`run_study` and the command). The public names of runs,
report and pipeline are available from this package.
"""
from anc_suite.study.pipeline import *  # noqa: F401,F403
from anc_suite.study.pipeline import __all__ as _pipeline_all
from anc_suite.study.report import *  # noqa: F401,F403
from anc_suite.study.report import __all__ as _report_all
from anc_suite.study.runs import *  # noqa: F401,F403
from anc_suite.study.runs import __all__ as _runs_all

__all__ = [*_runs_all, *_report_all, *_pipeline_all]
