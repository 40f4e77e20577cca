"""The brute-force search of the paper (steps 1-11, Table 2) as a tool.

The paper tunes each controller by trying every set of design parameters on a
grid (step 2: an accuracy and a range; step 5: "all combinations"), simulating
each (steps 7-8), saving every set with its error (step 9) and sorting the
errors ascending (step 11). This package does the same for grids of any size:

* **Grids** (:class:`GridSpec`, :mod:`.config`): an accuracy and a range shared
  by the design parameters, enumerated as ``combinations`` (distinct values,
  unordered: step 6 starts from (0, -1, -2)), ``product`` (ordered tuples) or
  ``multiset`` (unordered, repeats allowed); or one grid per parameter
  (product); plus extra searched parameters (eta, phi, the smoothing filter's
  omega_o).
* **Constraint**: the sliding-mode design needs exactly one zero eigenvalue
  (docs/model.md). By default only the sets that have it are
  enumerated, directly (the zero plus a combination of the others), and the
  number left out is reported; ``constraint = "none"`` enumerates everything
  and records the refusals with their reason.
* **Enumeration by index** (:mod:`.grid`): a candidate is an integer. Ranking
  and unranking (the combinatorial number system for sets, mixed radix for
  tuples) turn indices into parameters chunk by chunk, so memory does not
  grow with the grid.
* **Evaluation** (:class:`Evaluator`, :mod:`.evaluate`): design and simulate
  a chunk of candidates on the nominal vehicle, or over every scenario of a
  robust study (:func:`run_scenarios`).
* **Pre-flight** (:func:`make_plan`, :mod:`.plan`): candidates, estimated time
  from a short calibration run, database size; a grid over the limit is
  refused with those figures and a feasible alternative.
* **Refinement** (:mod:`.refine`): coarse-to-fine around the best cells down
  to the requested accuracy (Table 2's diving accuracy of 0.00001 is reachable
  only this way), each level recorded in the same study.
* **Results** (:func:`run_study`, :class:`Study`, :mod:`.study`) go to a
  :mod:`auvtune.store` (SQLite by default), one transaction per chunk; a study
  resumes where it stopped and several processes can share it. Chunks run
  in-process or on a dask cluster (:mod:`auvtune.executors`).

Example
-------
>>> from auvtune import search
>>> cfg = search.default_config("heading", accuracy=10, range=(0, -40))
>>> study = search.run_study(cfg, search.MemoryStore(), progress=None)
>>> study.best().params
(0.0, -30.0, -40.0)
"""

from ..store import MemoryStore, SQLiteStore
from .config import (
    CONSTRAINTS,
    ERRORS,
    EXTRA_PARAMS,
    MODES,
    SEARCHABLE,
    GridSpec,
    ReferenceSpec,
    RefineSpec,
    StudyConfig,
    default_config,
    load_config,
)
from .evaluate import (
    Evaluator,
    ScenarioRun,
    evaluate_robust,
    evaluate_task,
    run_scenarios,
)
from .grid import (
    Axis,
    CandidateSpace,
    ExplicitSpace,
    ProductSpace,
    SetSpace,
    rank_combinations,
    unrank_combinations,
)
from .plan import (
    DEFAULT_MAX_CANDIDATES,
    LevelPlan,
    Plan,
    describe_grid,
    human_bytes,
    human_seconds,
    make_plan,
    suggest_refinement,
)
from .refine import refine_candidates, refine_steps
from .study import (
    DEFAULT_CHUNK,
    Progress,
    Study,
    Trial,
    check_study_name,
    format_params,
    format_value,
    format_values,
    list_studies,
    load_study,
    run_study,
)

__all__ = [
    "Axis",
    "SetSpace",
    "ProductSpace",
    "CandidateSpace",
    "ExplicitSpace",
    "rank_combinations",
    "unrank_combinations",
    "GridSpec",
    "RefineSpec",
    "ReferenceSpec",
    "StudyConfig",
    "default_config",
    "load_config",
    "MODES",
    "CONSTRAINTS",
    "ERRORS",
    "EXTRA_PARAMS",
    "SEARCHABLE",
    "Evaluator",
    "evaluate_task",
    "evaluate_robust",
    "ScenarioRun",
    "run_scenarios",
    "refine_steps",
    "refine_candidates",
    "suggest_refinement",
    "make_plan",
    "Plan",
    "LevelPlan",
    "describe_grid",
    "human_seconds",
    "human_bytes",
    "run_study",
    "load_study",
    "list_studies",
    "check_study_name",
    "Study",
    "Trial",
    "Progress",
    "MemoryStore",
    "SQLiteStore",
    "format_value",
    "format_values",
    "format_params",
    "DEFAULT_MAX_CANDIDATES",
    "DEFAULT_CHUNK",
]
