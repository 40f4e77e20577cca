"""A study in a store, and the run that fills it (steps 5-11).

:func:`run_study` walks the levels of a :class:`~auvtune.search.Plan` (the
grid, then the refinement steps, decided as it goes), claims chunks of
candidates, has them evaluated where the executor runs them and writes each
result to the store as it arrives; a study resumes where it stopped and
several processes can share it. :class:`Study` reads a stored study back: its
configuration, counts, ranking (step 11: errors ascending), the refinement's
levels and the Pareto front of error against thrust effort.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from .._version import __version__
from ..control import Status
from ..executors import make_executor
from ..scenarios import ROBUST_FIELDS, pareto_front
from ..store import (
    EFFORT_COLUMN,
    ERROR_COLUMN,
    KEY_COLUMNS,
    MAX_PARAMS,
    LevelInfo,
    Store,
    StudyInfo,
    mismatch_error,
    new_owner,
    open_store,
)
from ..validation import Integer, ListOf, Real, String, check, invalid
from .config import EXTRA_PARAMS, StudyConfig
from .evaluate import evaluate_task
from .grid import ExplicitSpace
from .plan import (
    DEFAULT_CHUNK,
    DEFAULT_MAX_CANDIDATES,
    MAX_CANDIDATES,
    LevelPlan,
    Plan,
    make_plan,
)
from .refine import refine_candidates

#: The options of a run (keywords of :func:`run_study`, None: the default), as the command
#: line names them.
RUN_OPTIONS = {
    "--study": String(nonempty=True, desc="a non-empty name"),
    "--max-candidates": MAX_CANDIDATES,
    "--chunk-size": Integer(lo=1, desc="a positive integer"),
}


def check_run_options(name, max_candidates, chunk_size) -> tuple:
    """A run's ``--study``, ``--max-candidates`` and ``--chunk-size`` (each None or checked
    by :data:`RUN_OPTIONS`; a name of blanks is refused too)."""
    given = {"--study": name, "--max-candidates": max_candidates, "--chunk-size": chunk_size}
    name, max_candidates, chunk_size = (
        None if v is None else check(k, v, RUN_OPTIONS[k]) for k, v in given.items()
    )
    if name is not None and not name.strip():
        raise invalid("--study", name, RUN_OPTIONS["--study"].describe())
    return name, max_candidates, chunk_size


#: Shorter than this (seconds), a stage took no measurable time and has no rate.
MEASURABLE = 1e-6


def format_rate(count: int, seconds: float) -> str:
    """``5,506/s``: ``count`` per second, or ``-`` when nothing ran or no time was measured.

    >>> format_rate(12_720, 2.31), format_rate(0, 0.05), format_rate(10, 0.0)
    ('5,506/s', '-', '-')
    """
    if count <= 0 or not seconds >= MEASURABLE:
        return "-"
    return f"{count / seconds:,.0f}/s"


def format_value(x: float | None, negative: bool | None = False, short: bool = False) -> str:
    """A parameter as Table 2 prints it: plain decimals, zero as ``-0`` on a negative range.

    Parameters
    ----------
    x : float or None
        None and NaN print ``nan``.
    negative : bool or None
        Print a zero as ``-0`` (the range is negative); None: when ``x`` is -0.0.
    short : bool
        Six significant digits (``%g``: 0.00001 prints ``1e-05``) instead of
        every decimal down to 1e-10.
    """
    if x is None:
        return "nan"
    x = float(x)
    if math.isnan(x):
        return "nan"
    if x == 0:
        minus = math.copysign(1.0, x) < 0 if negative is None else negative
        return "-0" if minus else "0"
    if short:
        return f"{x:g}"
    return f"{x:.10f}".rstrip("0").rstrip(".")


def format_values(values, negative: bool | None = False, short: bool = False) -> str:
    """``[2, 40]``: parameter values as :func:`format_value` prints them."""
    return f"[{', '.join(format_value(v, negative, short) for v in values)}]"


def format_params(names, values, negative: bool | None = False) -> str:
    """``[zeta_s, omega_ns] = [2, 40]``: the form of Table 2's last column."""
    return f"[{', '.join(names)}] = {format_values(values, negative)}"


@dataclasses.dataclass(frozen=True)
class Trial:
    """One evaluated candidate, as stored."""

    level: int
    index: int
    names: tuple[str, ...]
    params: tuple[float, ...]
    extras: dict
    error: float | None
    sae: float | None
    iae: float | None
    responsiveness: float | None
    normalised_responsiveness: float | None
    excluded_samples: int | None
    status: str
    reason: str | None
    thrust_peak: float | None
    thrust_tv: float | None
    thrust_int_sq: float | None

    def label(self, negative: bool = False) -> str:
        return format_params(self.names, self.params, negative)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["params"] = list(self.params)
        d["names"] = list(self.names)
        return d


class Study:
    """A study in a store: its configuration, levels, counts and ranking.

    Obtain one from :func:`run_study` or :func:`load_study`. A study that opened its store
    from a path closes it with :meth:`close`, or at the end of a ``with`` block::

        with run_study(config, "auvtune.db") as study:
            best = study.best()
    """

    def __init__(
        self, store: Store, info: StudyInfo, stats: dict | None = None, plan: Plan | None = None
    ):
        self.store, self.info = store, info
        self.config = StudyConfig.from_dict(info.config, source=f"study {info.name!r}")
        self.stats = stats or {}
        self.plan = plan
        self.owns_store = False  # set where the store was opened for this study alone

    def close(self) -> None:
        """Close the store if this study opened it (a path); a store given is the giver's."""
        if self.owns_store:
            self.store.close()

    def __enter__(self) -> Study:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def name(self) -> str:
        return self.info.name

    @property
    def error(self) -> str:
        return self.config.error

    @property
    def levels(self) -> list[LevelInfo]:
        return self.store.levels(self.info.id)

    @property
    def negative(self) -> bool:
        g = self.config.grid
        return min(g.range) < 0 and max(g.range) <= 0

    def _trial(self, row: dict) -> Trial:
        names = self.config.names
        extras = {}
        for k in EXTRA_PARAMS:
            if row.get(k) is not None:
                extras[k] = row[k]
        ecol = ERROR_COLUMN[self.config.error]
        return Trial(
            row["level"],
            row["idx"],
            names,
            tuple(row[f"p{j + 1}"] for j in range(len(names))),
            extras,
            row[ecol],
            row["sae"],
            row["iae"],
            row["responsiveness"],
            row["normalised_responsiveness"],
            None if row["excluded_samples"] is None else int(row["excluded_samples"]),
            row["status"],
            row["reason"],
            row["thrust_peak"],
            row["thrust_tv"],
            row["thrust_int_sq"],
        )

    def top(self, k: int = 10, level: int | None = None, distinct: bool = True) -> list[Trial]:
        """The ``k`` best ok candidates, ascending error (step 11).

        ``distinct`` drops repeats of a parameter set evaluated again at a finer
        refinement level (a centre is part of its own window).
        """
        by = ERROR_COLUMN[self.config.error]
        nlev = max(1, len(self.levels))
        rows = self.store.top(self.info.id, k * nlev if distinct else k, by=by, level=level)
        out, seen = [], set()
        for r in rows:
            t = self._trial(r)
            key = (t.params, tuple(sorted(t.extras.items())))
            if distinct and key in seen:
                continue
            seen.add(key)
            out.append(t)
            if len(out) == k:
                break
        return out

    def best(self, level: int | None = None) -> Trial | None:
        """The best ok candidate (of one level, or of the whole study)."""
        t = self.top(1, level)
        return t[0] if t else None

    def counts(self) -> dict:
        """Trials stored (``candidates``), ``ok``, ``failed`` (design failed), ``diverged``,
        ``pruned`` (stopped early, objective.prune), ``excluded`` (left out by the
        constraint), ``expected`` and ``complete``."""
        c = self.store.counts(self.info.id)
        levels = self.levels
        expected = sum(lv.count for lv in levels)
        done = all(
            self.store.chunk_counts(self.info.id, lv.level)["done"] == lv.n_chunks for lv in levels
        )
        # a run that ended normally walked the whole schedule (refinement levels are made as it
        # goes)
        finished = any(r["state"] == "complete" for r in self.store.runs(self.info.id))
        complete = bool(levels) and done and finished and c["total"] == expected
        return {
            "candidates": c["total"],
            "ok": c["ok"],
            "failed": c["design-failed"],
            "diverged": c["diverged"],
            "pruned": c["pruned"],
            "excluded": levels[0].excluded if levels else 0,
            "expected": expected,
            "complete": complete,
        }

    @property
    def seconds(self) -> float:
        """Compute seconds of every run of the study: complete, interrupted, failed, lost
        (up to its last committed chunk) and still running (likewise)."""
        return float(sum(r["seconds"] or 0.0 for r in self.store.runs(self.info.id)))

    def describe_run(self) -> str:
        """What the run that returned this study did, in one line for the command line.

        ``12,720 candidates in 2.31 s (5,506/s; design 1,020,000/s, simulation
        6,010/s, storage 251,000/s)``; a stage that took no measurable time has
        ``-`` for its rate, and a run that evaluated nothing says so instead.
        """
        s = self.stats
        n = s.get("evaluated", 0)
        if not n:
            lost = s.get("lost_chunks", 0)
            if lost:
                return f"nothing stored (another process took over its {lost:,} chunk(s))"
            return "nothing to do (every candidate was already stored)"
        stages = ", ".join(
            f"{label} {format_rate(n, s[key])}"
            for label, key in (
                ("design", "design_s"),
                ("simulation", "simulate_s"),
                ("storage", "storage_s"),
            )
        )
        return (
            f"{n:,} candidates in {s['seconds']:.2f} s ({format_rate(n, s['seconds'])}; {stages})"
        )

    def trials(self, level: int | None = None) -> Iterator[Trial]:
        """Every stored trial, by level then index."""
        for r in self.store.trials(self.info.id, level):
            yield self._trial(r)

    def edges(self, trial: Trial) -> list[str]:
        """Parameters of ``trial`` on the edge of their range.

        Table 2's optima are: the range was too small. The required zero of an
        eigenvalue set is not an edge: it is fixed.
        """
        out = []
        cfg = self.config
        zero = cfg.grid.constraint == "zero"
        for name, v, ax in zip(cfg.names, trial.params, cfg.axes(cfg.grid.accuracy)):
            if v is None or (zero and v == 0) or ax.n == 1:
                continue
            if abs(v - ax.lo) <= 1e-9 * max(1, abs(ax.lo)) or abs(v - ax.hi) <= 1e-9 * max(
                1, abs(ax.hi)
            ):
                out.append(
                    f"{name} = {format_value(v, self.negative)} (range {ax.lo:g}..{ax.hi:g})"
                )
        for name, ax in cfg.extra_axes():
            v = trial.extras.get(name)
            if v is not None and ax.n > 1 and (abs(v - ax.lo) < 1e-12 or abs(v - ax.hi) < 1e-12):
                out.append(f"{name} = {v:g} (range {ax.lo:g}..{ax.hi:g})")
        return out

    def refinement(self) -> dict | None:
        """Per-level bests and, when verification ran, the gap to the exhaustive optimum."""
        levels = self.levels
        if len(levels) <= 1 and not any(lv.kind != "grid" for lv in levels):
            return None
        out = {"levels": []}
        for lv in levels:
            b = self.best(lv.level)
            out["levels"].append(
                {
                    "level": lv.level,
                    "kind": lv.kind,
                    "accuracy": lv.accuracy,
                    "count": lv.count,
                    "best_error": None if b is None else b.error,
                    "best_params": None if b is None else list(b.params),
                }
            )
        search = [
            x for x in out["levels"] if x["kind"] != "exhaustive" and x["best_error"] is not None
        ]
        ex = [
            x for x in out["levels"] if x["kind"] == "exhaustive" and x["best_error"] is not None
        ]
        if search:
            best = min(search, key=lambda x: x["best_error"])
            out["refined_best_error"], out["refined_best_params"] = (
                best["best_error"],
                best["best_params"],
            )
            out["coarse_best_error"] = search[0]["best_error"]
        if search and ex:
            out["exhaustive_best_error"] = ex[0]["best_error"]
            out["exhaustive_best_params"] = ex[0]["best_params"]
            same = out["refined_best_params"] == ex[0]["best_params"]
            # the same candidate in another batch can differ in the last bit: call it no gap
            out["gap"] = 0.0 if same else out["refined_best_error"] - ex[0]["best_error"]
            out["found_exhaustive_optimum"] = same
        return out

    # ---- error against thrust effort ----
    def effort(self, effort: str | None = None) -> str:
        """The effort measure meant by ``effort`` (checked): itself, else the robust study's
        choice, else ``int_sq``."""
        eff = effort or (self.config.robust.effort if self.config.robust is not None else "int_sq")
        return check("--effort", eff, ROBUST_FIELDS["effort"])

    def pareto(self, effort: str | None = None, level: int | None = None) -> list[Trial]:
        """The Pareto front of error against thrust effort: the ok trials no other beats on both.

        ``effort``: ``"int_sq"`` (integral of f^2 summed over the thrusters,
        ``thrust_int_sq``) or ``"tv"`` (total variation, ``thrust_tv``);
        default the robust study's choice, else ``int_sq``. Streamed page by
        page (only the front so far is kept), ascending error; a parameter
        set repeated at a finer refinement level counts once.
        """
        col = EFFORT_COLUMN[self.effort(effort)]
        ecol = ERROR_COLUMN[self.config.error]
        front: list[dict] = []
        page: list[dict] = []
        seen = set()

        def merge(rows):
            if not rows:
                return rows
            e = np.array([r[ecol] for r in rows], np.float64)
            f = np.array([r[col] for r in rows], np.float64)
            return [rows[i] for i in pareto_front(e, f)]

        for r in self.store.trials(self.info.id, level):
            if r["status"] != "ok" or r[ecol] is None or r[col] is None:
                continue
            key = tuple(r[f"p{j + 1}"] for j in range(MAX_PARAMS)) + tuple(
                r[k] for k in EXTRA_PARAMS
            )
            if key in seen:
                continue
            seen.add(key)
            page.append(r)
            if len(page) >= 5000:
                front, page = merge(front + page), []
        front = merge(front + page)
        return [self._trial(r) for r in front]

    def weighted(self, weights, effort: str | None = None, level: int | None = None) -> list[dict]:
        """The best candidate by error + lambda x effort, for each lambda of ``weights``.

        The objective weighs thrust effort (``effort`` as :meth:`pareto`) against the error
        the study ranks by; lambda = 0 is the paper's objective. For lambda >= 0 a minimiser
        of a weighted sum is on the Pareto front, so every lambda is answered from the
        front of every stored candidate, without simulating again. On a refined study the
        candidates are those the refinement chose by the error alone.

        Returns one dict per lambda: ``weight``, ``trial``, ``effort`` and ``objective``.
        """
        ws = [
            float(w) for w in check("weights", list(weights), ListOf(Real(lo=0.0), nonempty=True))
        ]
        eff = self.effort(effort)
        front = self.pareto(eff, level)
        out = []
        for w in ws:
            if not front:
                out.append({"weight": w, "trial": None, "effort": None, "objective": None})
                continue
            f = [getattr(t, EFFORT_COLUMN[eff]) for t in front]
            obj = [t.error + w * x for t, x in zip(front, f)]
            i = int(np.argmin(obj))  # the first (lowest error) of equal objectives
            out.append({"weight": w, "trial": front[i], "effort": f[i], "objective": obj[i]})
        return out

    def summary(self) -> dict:
        """JSON-ready summary: ``best`` (params, error), counts, seconds, levels, Table 2.

        ``seconds`` is the study's (:attr:`seconds`, every run's); a study returned by
        :func:`run_study` adds ``run``, this run's own figures (:attr:`stats`).
        """
        b = self.best()
        c = self.counts()
        out = {
            "study": self.name,
            "subsystem": self.config.subsystem,
            "error_measure": self.config.error,
            "best": None
            if b is None
            else {
                "params": dict(zip(b.names, b.params)),
                "extras": b.extras,
                "error": b.error,
                "sae": b.sae,
                "iae": b.iae,
                "level": b.level,
                "index": b.index,
                "label": b.label(self.negative),
                "responsiveness": b.responsiveness,
                "edge": self.edges(b),
            },
            "candidates": c["candidates"],
            "excluded": c["excluded"],
            "failed": c["failed"],
            "diverged": c["diverged"],
            "pruned": c["pruned"],
            "ok": c["ok"],
            "expected": c["expected"],
            "complete": c["complete"],
            "seconds": self.seconds,
            "levels": [
                {"level": lv.level, "kind": lv.kind, "accuracy": lv.accuracy, "count": lv.count}
                for lv in self.levels
            ],
        }
        if self.stats:
            out["run"] = dict(self.stats)
        ref = self.refinement()
        if ref:
            out["refinement"] = ref
        if self.config.table2:
            out["table2"] = self.config.table2
        return out


def _of_controllers(info: StudyInfo) -> bool:
    """A study of controllers: every study but another kind of search sharing the store's
    chunks and runs (the paper's open assumptions, ``kind = "explain"``)."""
    return info.config.get("kind", "controllers") == "controllers"


def load_study(store: Store | str | Path, name: str | None = None) -> Study:
    """Open a stored study of controllers (the only one in the store when ``name`` is
    None)."""
    st = open_store(store, create=False)
    if name is None:
        all_ = [i for i in st.studies() if _of_controllers(i)]
        if len(all_) != 1:
            raise invalid(
                "--study",
                None,
                f"a study name ({len(all_)} studies in {st.where}: "
                f"{', '.join(s.name for s in all_) or 'none'})",
            )
        return _owning(Study(st, all_[0]), store)
    name = check("--study", name, RUN_OPTIONS["--study"])
    info = st.get_study(name)
    if info is None:
        names = ", ".join(s.name for s in st.studies()) or "none"
        raise invalid("--study", name, f"one of {names} (the studies in {st.where})")
    if not _of_controllers(info):
        raise invalid(
            "--study",
            name,
            "a study of controllers (this one is a search of the paper's open assumptions, "
            "`reproduce --explain`: `auvtune results` ranks its sets)",
        )
    return _owning(Study(st, info), store)


def _owning(study: Study, given) -> Study:
    """``study``, closing its store when closed if that store was opened from ``given``, a
    path."""
    study.owns_store = not isinstance(given, Store)
    return study


def check_study_name(
    config: StudyConfig, store: Store | str | Path, name: str | None = None
) -> None:
    """Raise :class:`~auvtune.errors.StudyMismatchError` now if ``name`` holds another config.

    The CLI calls it before the pre-flight calibration so that a wrong
    ``--study`` fails at once; :func:`run_study` checks again atomically.
    """
    p = store if isinstance(store, Store) else Path(store)
    if not isinstance(p, Store) and not p.exists():
        return
    st = open_store(store, create=False)
    info = st.get_study(name or config.default_name())
    if info is not None and info.identity != config.identity():
        raise mismatch_error(info.name, st.where, info.config, config.to_dict())


def list_studies(store: Store | str | Path) -> list[Study]:
    """Every study of controllers of a store."""
    st = open_store(store, create=False)
    return [Study(st, info) for info in st.studies() if _of_controllers(info)]


# ============================================================================ running
@dataclasses.dataclass
class Progress:
    """What a progress callback receives after every chunk.

    ``total`` is the pre-flight's figure (refinement steps at their upper bound), fixed for
    the run, so ``done / total`` never goes back; a refinement that needs fewer candidates
    ends below it, and the last call has ``total == done``. ``level`` is the plan's step
    (0 the complete grid, then one per accuracy) of ``levels``; ``passes`` counts the
    step's searches so far (1, then one more per re-centring).
    """

    done: int
    total: int
    level: int
    levels: int
    rate: float
    seconds: float
    passes: int = 1
    accuracy: float | None = None
    #: the current level's candidates done and its count (exact, known when it starts)
    level_done: int = 0
    level_total: int = 0

    @property
    def eta(self) -> float:
        """Seconds left at the current rate (at most: the total is an upper bound)."""
        return (self.total - self.done) / self.rate if self.rate > 0 else float("inf")


def _level_space(config: StudyConfig, study: Study, plan: Plan, lp: LevelPlan):
    """The candidate space of a level: a grid (by index) or a refinement window (rows)."""
    if lp.kind in ("grid", "exhaustive"):
        sp = config.space(lp.accuracy)
        return sp, {"accuracy": lp.accuracy}, sp.count
    prev = lp.prev
    top = _group_best(study, lp.centres_from, config.refine.keep)
    centers = [(t.params, t.extras) for t in top]
    if not centers:
        return None, {"centers": []}, 0
    P, X, dropped = refine_candidates(config, centers, lp.accuracy, prev)
    if lp.exclude_from:
        names = [n for n, _ in config.extra_axes()]
        n = len(config.names)
        at = list(range(n)) + [KEY_COLUMNS.index(x) for x in names]
        # the key columns only: a Trial (or a dict) per stored row cost most of a
        # refinement's time
        stored = [
            np.array(study.store.keys(study.info.id, lv), np.float64).reshape(-1, len(KEY_COLUMNS))
            for lv in lp.exclude_from
        ]
        seen = np.concatenate(stored)[:, at]
        cand = np.column_stack([P, *(np.asarray(X[x], np.float64) for x in names)])
        keep = ~np.isin(_row_bytes(cand), _row_bytes(seen[~np.isnan(seen).any(axis=1)]))
        P, X = P[keep], {n: v[keep] for n, v in X.items()}
    info = {
        "centers": [list(c[0]) + [c[1].get(n) for n, _ in config.extra_axes()] for c in centers],
        "step": lp.accuracy,
        "previous_step": prev,
        "dropped_by_constraint": dropped,
    }
    return ExplicitSpace(P, X), info, len(P)


def _row_bytes(a: np.ndarray) -> np.ndarray:
    """The rows of a 2-D float array as single values (their bytes), to compare rows whole.

    With ``-0.0`` read as ``0.0``, two rows without NaN have equal bytes exactly when their
    numbers are equal (``==``); the caller drops the stored rows with a NaN, so that a NaN
    matches nothing, as under ``==``.
    """
    a = np.ascontiguousarray(np.asarray(a, np.float64) + 0.0)  # -0.0 + 0.0 is 0.0
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


def _group_best(study: Study, levels, k: int) -> list[Trial]:
    """The ``k`` best distinct candidates over several levels."""
    rows = sorted(
        (t for lv in levels for t in study.top(k, level=lv)),
        key=lambda t: (t.error, t.level, t.index),
    )
    out, seen = [], set()
    for t in rows:
        key = (t.params, tuple(sorted(t.extras.items())))
        if key not in seen:
            seen.add(key)
            out.append(t)
    return out[:k]


def _schedule(config: StudyConfig, plan: Plan, study: Study):
    """The levels of a run, decided as it goes: the plan's grid and steps, plus re-centrings.

    Yields ``(level plan, space, info, count)``. A refinement step starts with
    one level around the best cells of the step before. While a level improves
    on the best found so far at its step, the step is searched again around its
    best cells, skipping what was already evaluated at that step (at most
    ``refine.moves`` times, and never as an empty level). The decisions read
    only stored results, so a resumed or a second cooperating process takes
    the same path.
    """
    L = 0
    prev_group: list[int] = []
    for lp in plan.levels:
        if lp.kind != "refine":
            lp = dataclasses.replace(lp, level=L)
            yield (lp, *_level_space(config, study, plan, lp))
            prev_group = [L]
            L += 1
            continue
        group: list[int] = []
        for move in range(config.refine.moves + 1):
            if move == 0:
                lv = dataclasses.replace(
                    lp, level=L, kind="refine", count=lp.window, centres_from=tuple(prev_group)
                )
            else:
                lv = dataclasses.replace(
                    lp,
                    level=L,
                    kind="recentre",
                    count=lp.window,
                    centres_from=tuple(group),
                    exclude_from=tuple(group),
                )
            space, info, count = _level_space(config, study, plan, lv)
            if space is None or (move > 0 and count == 0):
                break
            before = _group_best(study, group or prev_group, 1)
            yield lv, space, info, count
            group.append(L)
            L += 1
            new = study.best(L - 1)
            if new is None or not before or not new.error < before[0].error:
                break
        if not group:
            return
        prev_group = group


class _Best:
    """The prune bound of a level: its K-th best finished error (``objective.prune``).

    K is the prune count, or refine.keep when larger (a level's best ``keep`` re-centre
    the next one). A candidate pruned at this bound is worse than K finished ones of its
    own level, so it is in neither the study's top K nor the level's top ``keep``. The
    level's stored trials seed it (a resumed run); every chunk written updates it.
    """

    def __init__(self, store, study: int, level: int, config: StudyConfig):
        self.k = None
        if config.prune is not None:
            keep = config.refine.keep if config.refining else 0
            self.k = max(config.prune, keep)
        self.col = ERROR_COLUMN[config.error]
        self.errors = np.empty(0)
        if self.k is not None:
            top = store.top(study, self.k, by=self.col, level=level)
            self.errors = np.array([r[self.col] for r in top], np.float64)

    @property
    def bound(self) -> float | None:
        if self.k is None or len(self.errors) < self.k:
            return None
        return float(self.errors.max())

    #: Candidates evaluated, spread over a level, to seed its bound.
    SEED = 512

    def seed(self, space, count: int, cfg_dict: dict, ident: str) -> None:
        """Seed the bound from a sample spread evenly over the level (evaluated here, not
        stored: their chunks evaluate them again). The K-th best of any subset of a level
        is no better than the level's own, so the bound stays exact; candidates are
        enumerated in grid order, and without a seed the first chunks' bound is only as
        good as that corner of the grid."""
        if self.k is None or self.bound is not None or count <= 2 * self.SEED:
            return
        idx = np.unique(np.linspace(0, count - 1, self.SEED).astype(np.int64))
        params, extras = space.decode(idx)
        cols, _ = evaluate_task(cfg_dict, ident, params, extras)
        self.add(cols)

    def add(self, cols: dict) -> None:
        if self.k is None:
            return
        ok = np.asarray(cols["status"]) == Status.OK
        e = np.concatenate([self.errors, np.asarray(cols[self.col], np.float64)[ok]])
        e = e[np.isfinite(e)]
        self.errors = np.sort(e)[: self.k] if len(e) > self.k else e


@contextlib.contextmanager
def recorded_run(store: Store, study: int, owner: str, executor: str):
    """Record a run of ``owner`` on ``study`` from start to end, whichever way it ends.

    Yields a dict whose ``seconds`` is set on the way out. The run ends ``complete``,
    ``failed`` (an exception) or ``interrupted`` (Ctrl-C, or SIGTERM as the CLI raises it),
    with its time and the candidates of the chunks it wrote, counted in the store
    (:meth:`Store.written`: a signal between a chunk's commit and a count kept here would
    leave that chunk out); ``owner``'s claims not written are given back first.
    """
    run_id = store.begin_run(study, owner, executor)
    t0 = time.perf_counter()
    out, state = {"seconds": 0.0}, "complete"
    try:
        yield out
    except Exception:
        state = "failed"
        raise
    except BaseException:  # KeyboardInterrupt: Ctrl-C or SIGTERM
        state = "interrupted"
        raise
    finally:
        try:
            store.release(study, owner)
        finally:
            out["seconds"] = time.perf_counter() - t0
            store.end_run(run_id, store.written(study, owner), out["seconds"], state)


def resume_level(store: Store, study: int, info: LevelInfo, table: str = "trials"):
    """:meth:`Store.ensure_level`, and what became of the level's stored rows:
    ``(level, kept, lost, chunks_redone)``. A chunk marked done whose rows were deleted
    outside auvtune is put back to evaluate and its other rows removed: ``lost`` counts
    them, the deleted ones aside. The rows are counted again only when chunks went back
    (the chunks table is the cheap one to read)."""
    had = store.counts(study, info.level, table=table)["total"]
    todo = store.chunk_counts(study, info.level)["todo"] if had else 0
    lv = store.ensure_level(study, info)
    redo = store.chunk_counts(study, info.level)["todo"] - todo if had else 0
    kept = store.counts(study, info.level, table=table)["total"] if redo > 0 else had
    return lv, kept, had - kept, redo


def work_level(
    store: Store,
    study: int,
    level: int,
    owner: str,
    exe,
    submit: Callable,
    waiting: Callable[[str], None] | None = None,
):
    """The chunks of a level as they finish: ``(chunk, result)``, until none is left.

    Claims a chunk at a time while the executor has a free slot and hands it to
    ``submit(chunk)``, which returns the executor's handle of its evaluation; the caller
    writes each result (under ``owner``'s claim). When the chunks left are held by another
    process, it waits, and takes them over if their owner is gone or its lease expires;
    ``waiting`` is told who holds them and until when, each time that changes.
    """
    pending: dict = {}
    told = None
    while True:
        while len(pending) < exe.slots:
            claimed = store.claim(study, level, owner, 1)
            if not claimed:
                break
            pending[submit(claimed[0])] = claimed[0]
        if not pending:
            cc = store.chunk_counts(study, level)
            if cc["todo"] == 0 and cc["claimed"] == 0:
                return
            holders = store.holders(study, level)
            held = {o: n for o, (n, _) in holders.items() if o != owner}
            if waiting is not None and held and held != told:
                told = held
                waiting(waiting_text(holders, owner))
            time.sleep(0.2)
            continue
        handle, result = exe.next_done(pending)
        yield pending.pop(handle), result


def waiting_text(holders: dict[str, tuple[int, float]], owner: str, now=None) -> str:
    """One line on the chunks a run waits for: who holds them and until when."""
    now = time.time() if now is None else now
    parts = []
    for o, (n, until) in holders.items():
        if o == owner:
            continue
        stamp = time.strftime("%H:%M:%S UTC", time.gmtime(until))
        left = max(until - now, 0.0)
        parts.append(f"{n} chunk{'s' if n != 1 else ''} by {o} until {stamp} ({left:,.0f} s)")
    return (
        "waiting for the chunks another run holds: "
        + "; ".join(parts)
        + ". Its claims run on while it writes; they are taken over when they run out, or at "
        "once if that process is seen gone (a process on another host cannot be checked). "
        "Ctrl-C keeps every written chunk."
    )


def run_study(
    config: StudyConfig,
    store: Store | str | Path = "auvtune.db",
    name: str | None = None,
    *,
    executor=None,
    scheduler: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    notice: Callable[[str], None] | None = None,
    max_candidates: int | None = DEFAULT_MAX_CANDIDATES,
    chunk_size: int | None = None,
    plan: Plan | None = None,
    calibrate: bool = True,
) -> Study:
    """Run (or resume) a study: every candidate designed, simulated and stored (steps 5-11).

    Parameters
    ----------
    config : StudyConfig
    store : Store or path
        Results store; a path opens (or creates) an SQLite file.
    name : str, optional
        Study name; default ``<subsystem>-<identity[:8]>``, so running the same
        configuration again resumes it. A name taken by another configuration
        raises :class:`~auvtune.errors.StudyMismatchError`.
    executor : None, "local", "dask" or an executor object
        Where chunks run (:mod:`auvtune.executors`); ``"dask"`` needs ``scheduler``.
    progress : callable, optional
        Called with a :class:`Progress` after every chunk.
    notice : callable, optional
        Called with a line of text when the run waits: for chunks another run holds (who
        holds them, and until when, each time that changes), or for a dask scheduler's
        first worker.
    max_candidates : int, optional
        Pre-flight limit (:func:`make_plan`; None: the default).
    chunk_size : int, optional
        Candidates per chunk for new levels (a stored level keeps its own).
    plan : Plan, optional
        A plan already made (the CLI prints it first).

    Returns
    -------
    Study
        With ``stats``: seconds, candidates evaluated by this run and the
        seconds per stage (design, simulate, storage). Opened from a path, its store is
        closed by :meth:`Study.close` (or a ``with`` block).
    """
    # checked before the pre-flight calibration, so a bad option fails at once
    name, max_candidates, chunk_size = check_run_options(name, max_candidates, chunk_size)
    plan = plan or make_plan(config, max_candidates, calibrate=calibrate, chunk_size=chunk_size)
    st = open_store(store)
    name = name or config.default_name()
    cs = DEFAULT_CHUNK if chunk_size is None else chunk_size
    info = st.open_study(name, config.to_dict(), config.identity(), __version__)
    study = _owning(Study(st, info, plan=plan), store)
    exe, own = make_executor(executor, scheduler, notice)
    owner = new_owner()
    cfg_dict, ident = config.to_dict(), config.identity()
    stats = {
        "evaluated": 0,
        "design_s": 0.0,
        "simulate_s": 0.0,
        "storage_s": 0.0,
        "decode_s": 0.0,
        "lost_chunks": 0,
        "executor": exe.name,
    }
    done_before = st.counts(info.id)["total"]
    done = done_before
    # from here every way out records the run, with its time (a signal too: SIGTERM
    # arrives as an interrupt when the CLI runs it)
    t_start = time.perf_counter()
    try:
        with recorded_run(st, info.id, owner, exe.name) as run:
            # the pre-flight's bound, fixed for the run (a bar whose total moves tells nothing)
            total = max(plan.candidates, done_before)
            passes: dict = {}
            for lp, space, linfo, count in _schedule(config, plan, study):
                passes[lp.step] = passes.get(lp.step, 0) + 1
                linfo["kind"] = lp.kind
                lv, kept, lost, redo = resume_level(
                    st,
                    info.id,
                    LevelInfo(
                        lp.level,
                        lp.kind,
                        lp.accuracy,
                        count,
                        lp.excluded,
                        min(cs, max(count, 1)),
                        linfo,
                    ),
                )
                if lost:
                    done -= lost
                    stats["redone_rows"] = stats.get("redone_rows", 0) + lost
                    if notice is not None:
                        notice(
                            f"level {lv.level}: {redo} chunk{'s' if redo != 1 else ''} marked "
                            "done had rows missing (deleted outside auvtune?): evaluated again"
                        )
                level_start = done - kept
                best = _Best(st, info.id, lv.level, config)
                best.seed(space, count, cfg_dict, ident)

                def submit(ch, space=space, best=best):
                    t0 = time.perf_counter()
                    params, extras = space.decode(np.arange(ch.lo, ch.hi))
                    stats["decode_s"] += time.perf_counter() - t0
                    return exe.submit(evaluate_task, cfg_dict, ident, params, extras, best.bound)

                for ch, (cols, times) in work_level(
                    st, info.id, lv.level, owner, exe, submit, notice
                ):
                    stats["design_s"] += times["design"]
                    stats["simulate_s"] += times["simulate"]
                    t0 = time.perf_counter()
                    ok = st.write_chunk(info.id, ch, owner, np.arange(ch.lo, ch.hi), cols)
                    stats["storage_s"] += time.perf_counter() - t0
                    if ok:
                        best.add(cols)
                        n = ch.hi - ch.lo
                        stats["evaluated"] += n
                        done += n
                    else:
                        stats["lost_chunks"] += 1
                    if progress is not None:
                        el = time.perf_counter() - t_start
                        progress(
                            Progress(
                                done,
                                max(total, done),
                                lp.step,
                                len(plan.levels),
                                stats["evaluated"] / el if el > 0 else 0.0,
                                el,
                                passes[lp.step],
                                lp.accuracy,
                                done - level_start,
                                count,
                            )
                        )
        if progress is not None and plan.levels:  # done, and recorded so: the bar ends full
            el = time.perf_counter() - t_start
            rate = stats["evaluated"] / el if el > 0 else 0.0
            last = plan.levels[-1]
            progress(
                Progress(
                    done,
                    done,
                    last.step,
                    len(plan.levels),
                    rate,
                    el,
                    passes.get(last.step, 1),
                    last.accuracy,
                )
            )
    finally:
        if own:
            exe.close()
    stats["seconds"] = run["seconds"]
    stats["resumed_from"] = done_before - stats.pop("redone_rows", 0)
    study.stats = stats
    return study
