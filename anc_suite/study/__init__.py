"""``anc study``: the paper's comparison end to end.

:mod:`~anc_suite.study.runs` (the runs: their table, lengths, configurations and rules),
:mod:`~anc_suite.study.graph_runs` (seed 1 through the node graph into a bag),
:mod:`~anc_suite.study.measures` (what one seed's run measured),
:mod:`~anc_suite.study.seeds` (the other seeds as jobs), :mod:`~anc_suite.study.aggregate` (the
rows, their intervals and the paired comparisons), :mod:`~anc_suite.study.scenarios` (the
non-stationary runs), :mod:`~anc_suite.study.jobs` (local processes or a Dask cluster),
:mod:`~anc_suite.study.figures`, :mod:`~anc_suite.study.tables`,
:mod:`~anc_suite.study.conclusions` (the verdicts and their mechanisms),
:mod:`~anc_suite.study.report` (the report and the README's block),
:mod:`~anc_suite.study.scenario_report` (the scenario study's) and :mod:`~anc_suite.study.pipeline`
(:func:`run_study` and the command). Their public names are available from this package.
"""
from anc_suite.study.aggregate import *  # noqa: F401,F403
from anc_suite.study.aggregate import __all__ as _aggregate_all
from anc_suite.study.conclusions import *  # noqa: F401,F403
from anc_suite.study.conclusions import __all__ as _conclusions_all
from anc_suite.study.measures import *  # noqa: F401,F403
from anc_suite.study.measures import __all__ as _measures_all
from anc_suite.study.pipeline import *  # noqa: F401,F403
from anc_suite.study.pipeline import __all__ as _pipeline_all
from anc_suite.study.report import *  # noqa: F401,F403
from anc_suite.study.report import __all__ as _report_all
from anc_suite.study.runs import *  # noqa: F401,F403
from anc_suite.study.runs import __all__ as _runs_all
from anc_suite.study.scenario_report import *  # noqa: F401,F403
from anc_suite.study.scenario_report import __all__ as _scenario_report_all
from anc_suite.study.seeds import *  # noqa: F401,F403
from anc_suite.study.seeds import __all__ as _seeds_all
from anc_suite.study.tables import *  # noqa: F401,F403
from anc_suite.study.tables import __all__ as _tables_all

__all__ = [*_runs_all, *_measures_all, *_seeds_all, *_aggregate_all, *_tables_all, *_conclusions_all,
           *_report_all, *_scenario_report_all, *_pipeline_all]
