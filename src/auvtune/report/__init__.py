"""The reproduction report: the paper's experiments beside ours.

:func:`reproduce` runs, on one vehicle, Table 2 (the brute-force tunings under
every reading of the paper's error), Table 3 (responsiveness on the four test
signals, raw and smoothed, on the combined vehicle of Fig. 1 and on the
subsystem models), Fig. 2, the paper's averages, a set of sensitivity runs and
the findings, and the robust tuning beyond the paper, and writes
``report.html`` (self-contained), ``report.md``, ``results.json``, the SQLite
databases and the figures.

One concern per module: :mod:`~auvtune.report.paper` (the paper's experiments
and their sections), :mod:`~auvtune.report.robust` (beyond the paper),
:mod:`~auvtune.report.explain` (the search of the paper's open assumptions),
:mod:`~auvtune.report.figures` (every figure), :mod:`~auvtune.report.render`
(Markdown, HTML, JSON) and :mod:`~auvtune.report.reproduce` (the whole run).
The paper's values are typed in once (``data/paper.toml``), and the values the
reproduction tries beside them are its settings (``data/reproduce.toml``,
:mod:`~auvtune.report.experiment`); every other number comes from the run.
"""

from __future__ import annotations

from .controllers import controllers_section, controllers_study
from .experiment import Experiment, experiment, load_experiment, using_experiment
from .explain import explain, explain_plan, explain_section, stored_searches
from .explain import plan_lines as explain_plan_lines
from .paper import (
    CHANNEL,
    QUICK_OUTPUT,
    READINGS,
    SIGNALS,
    ProgressFn,
    averages,
    explanations,
    figure2,
    findings,
    paper_optimum_under_model,
    paper_sections,
    paper_table3_mean,
    paper_values,
    reading_name,
    sensitivity,
    study_config,
    table1_section,
    table2,
    table3,
)
from .render import Section, fmt, fmt_params, jsonable, render_html, render_markdown, write_json
from .reproduce import Stopwatch, build_sections, check_grids, render_report, reproduce
from .robust import (
    ROBUST_SHOWN_SCENARIO,
    robust_explanations,
    robust_section,
    robust_study,
)

__all__ = [
    "CHANNEL",
    "QUICK_OUTPUT",
    "READINGS",
    "ROBUST_SHOWN_SCENARIO",
    "SIGNALS",
    "Experiment",
    "ProgressFn",
    "Section",
    "Stopwatch",
    "averages",
    "build_sections",
    "check_grids",
    "render_report",
    "controllers_section",
    "controllers_study",
    "experiment",
    "explain",
    "explain_plan",
    "explain_plan_lines",
    "stored_searches",
    "explain_section",
    "explanations",
    "figure2",
    "findings",
    "fmt",
    "fmt_params",
    "jsonable",
    "load_experiment",
    "using_experiment",
    "paper_optimum_under_model",
    "paper_sections",
    "paper_table3_mean",
    "paper_values",
    "reading_name",
    "render_html",
    "render_markdown",
    "reproduce",
    "robust_explanations",
    "robust_section",
    "robust_study",
    "sensitivity",
    "study_config",
    "table1_section",
    "table2",
    "table3",
    "write_json",
]
