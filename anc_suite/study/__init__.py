"""``anc study``: the paper's comparison end to end.

:mod:`~anc_suite.study.runs` (the runs: their table, lengths, configurations and rules),
:mod:`~anc_suite.study.graph_runs` (seed 1 through the node graph into a bag),
:mod:`~anc_suite.study.measures` (what one seed's run measured),
:mod:`~anc_suite.study.seeds` (the other seeds as jobs), :mod:`~anc_suite.study.aggregate` (the
rows, their intervals and the paired comparisons), :mod:`~anc_suite.study.scenarios` (the
non-stationary runs), :mod:`~anc_suite.study.jobs` (local processes or a Dask cluster),
:mod:`~anc_suite.study.report` (figures, tables, verdicts) and :mod:`~anc_suite.study.pipeline`
(:func:`run_study` and the command). Their public names are available from this package.
"""
from anc_suite.study.aggregate import *  # noqa: F401,F403
from anc_suite.study.aggregate import __all__ as _aggregate_all
from anc_suite.study.measures import *  # noqa: F401,F403
from anc_suite.study.measures import __all__ as _measures_all
from anc_suite.study.pipeline import *  # noqa: F401,F403
from anc_suite.study.pipeline import __all__ as _pipeline_all
from anc_suite.study.report import *  # noqa: F401,F403
from anc_suite.study.report import __all__ as _report_all
from anc_suite.study.runs import *  # noqa: F401,F403
from anc_suite.study.runs import __all__ as _runs_all
from anc_suite.study.seeds import *  # noqa: F401,F403
from anc_suite.study.seeds import __all__ as _seeds_all

__all__ = [*_runs_all, *_measures_all, *_seeds_all, *_aggregate_all, *_report_all, *_pipeline_all]
