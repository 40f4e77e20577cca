"""Pre-flight: what a study will cost before anything is run.

:func:`make_plan` counts the candidates of every level (exactly for a grid, an
upper bound for a refinement step), times design, simulation and storage on a
short calibration sample, estimates the database size, and refuses a grid
over the candidate limit with those figures and a feasible refinement that
reaches the same accuracy.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from .. import reference as refmod
from .._version import __version__
from ..errors import GridTooLargeError, ValidationError
from ..kernels import N_ACC
from ..resources import grid_alternative, preflight
from ..store import LevelInfo, SQLiteStore
from ..validation import Integer, check, invalid
from .config import RefineSpec, StudyConfig
from .evaluate import Evaluator
from .grid import DIGITS, CandidateSpace
from .refine import refine_steps, window_bound

#: Default ceiling of a grid; ``--max-candidates`` changes it. At ~8,000
#: candidates/s on two cores this is about ten minutes of simulation.
DEFAULT_MAX_CANDIDATES = 5_000_000
#: ``--max-candidates`` (None: :data:`DEFAULT_MAX_CANDIDATES`).
MAX_CANDIDATES = Integer(lo=1, desc="a positive integer")
#: Candidates per chunk: the unit of work, claim and commit.
DEFAULT_CHUNK = 4096
#: Float64 figures the kernels keep per run of a chunk: three tracking channels of
#: accumulators, five thrusters' statistics, the final state, the step count.
_PER_RUN = 3 * N_ACC + 5 * 3 + 12 + 1


@dataclasses.dataclass
class LevelPlan:
    level: int
    kind: str
    accuracy: float
    count: int  # exact for a grid level, an upper bound for a refinement step (with its moves)
    exact: bool
    excluded: int = 0
    unconstrained: int = 0
    prev: float | None = None  # the step refined from (refinement steps)
    step: int = 0  # position in the plan (a step's levels share it)
    centres_from: tuple = ()  # levels whose best cells a refinement level is centred on
    exclude_from: tuple = ()  # levels whose candidates it does not repeat
    window: int = 0  # upper bound of one refinement level at this step


@dataclasses.dataclass
class Plan:
    """Pre-flight figures of a study.

    Attributes
    ----------
    levels : list of LevelPlan
    candidates : int
        Candidates to evaluate (refinement levels counted at their upper bound).
    excluded : int
        Sets of the grid left out by the constraint.
    rate : float
        Calibrated candidates per second (design + simulation + storage).
    seconds : float
        Estimated time.
    db_bytes : float
        Estimated database growth.
    notes : list of str
        What the plan decided (refinement path, verification skipped, ...).
    """

    config: StudyConfig
    levels: list[LevelPlan]
    candidates: int
    excluded: int
    unconstrained: int
    rate: float
    seconds: float
    db_bytes: float
    max_candidates: int
    notes: list[str]
    stage_rates: dict

    def as_dict(self) -> dict:
        return {
            "candidates": self.candidates,
            "excluded": self.excluded,
            "unconstrained": self.unconstrained,
            "rate": self.rate,
            "seconds": self.seconds,
            "db_bytes": self.db_bytes,
            "max_candidates": self.max_candidates,
            "notes": self.notes,
            "levels": [dataclasses.asdict(lv) for lv in self.levels],
        }

    def lines(self) -> list[str]:
        """The pre-flight report, one line each."""
        c = self.config
        g = c.grid
        out = [f"{c.subsystem}: {describe_grid(c)}"]
        lv0 = self.levels[0]
        if g.constraint == "zero":
            out.append(
                f"constraint exactly one zero eigenvalue: {lv0.count:,} of "
                f"{lv0.unconstrained:,} sets at accuracy {lv0.accuracy:g} meet it "
                f"({lv0.excluded:,} left out)"
            )
        for lv in self.levels:
            if lv.exact:
                out.append(
                    f"{'grid' if lv.kind == 'grid' else lv.kind} at accuracy {lv.accuracy:g}: "
                    f"{lv.count:,} candidates"
                )
            else:
                out.append(
                    f"refinement step to accuracy {lv.accuracy:g}: at most {lv.count:,} "
                    f"candidates ({lv.window:,} per level, with re-centring)"
                )
        bound = "" if all(lv.exact for lv in self.levels) else "at most "
        out.append(
            f"estimated {bound}{human_seconds(self.seconds)} at {self.rate:,.0f} candidates/s "
            f"(calibrated), database {bound or '~'}{human_bytes(self.db_bytes)}"
        )
        out += self.notes
        return out


def describe_grid(c: StudyConfig) -> str:
    g = c.grid
    parts = []
    if g.params:
        for name, ax in zip(c.names, c.axes()):
            parts.append(f"{name} {ax.lo:g}..{ax.hi:g} step {ax.step:g}")
        text = "product of " + ", ".join(parts)
    else:
        what = {
            "combinations": "sets of {k} distinct values",
            "multiset": "sets of {k} values, repeats allowed",
            "product": "ordered tuples of {k} values",
        }[g.enumerate].format(k=len(c.names))
        text = (
            f"{g.enumerate}: {what} ({', '.join(c.names)}) from the {c.axes()[0].n:,} values "
            f"{g.range[0]:g}..{g.range[1]:g} at accuracy {g.accuracy:g}"
        )
    for name, ax in c.extra_axes():
        text += f"; {name} {ax.lo:g}..{ax.hi:g} step {ax.step:g}"
    return text


def human_seconds(s: float) -> str:
    if not math.isfinite(s):
        return "unknown"
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 2 * 86400:
        return f"{s / 3600:.1f} h"
    if s < 2 * 365.25 * 86400:
        return f"{s / 86400:.1f} days"
    return f"{s / (365.25 * 86400):.3g} years"


def human_bytes(b: float) -> str:
    for unit, f in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= f:
            return f"{b / f:.3g} {unit}"
    return f"{b:.0f} B"


def _calibrate(config: StudyConfig, space: CandidateSpace, m: int = 512) -> dict:
    """Time design, simulation and storage on a random sample of the grid."""
    rng = np.random.default_rng(12345)
    ev = Evaluator(config)
    m = int(min(m, max(space.count, 1)))
    params, extras = space.sample(m, rng)
    ev(params[:1], {k: v[:1] for k, v in extras.items()})  # load the compiled kernels first
    cols, t = ev(params, extras)
    st = SQLiteStore(":memory:")
    info = st.open_study("calibration", {}, "x", __version__)
    reps = 4
    st.ensure_level(info.id, LevelInfo(0, "grid", 1.0, m * reps, 0, m, {}))
    t0 = time.perf_counter()
    for _ in range(reps):
        ch = st.claim(info.id, 0, "calibration:0:x")[0]
        st.write_chunk(info.id, ch, "calibration:0:x", np.arange(ch.lo, ch.hi), cols)
    ts = time.perf_counter() - t0
    pages = (
        st.con.execute("PRAGMA page_count").fetchone()[0]
        * st.con.execute("PRAGMA page_size").fetchone()[0]
    )
    st.close()
    eps = 1e-9
    return {
        "design": m / max(t["design"], eps),
        "simulate": m / max(t["simulate"], eps),
        "storage": m * reps / max(ts, eps),
        "bytes_per_row": pages / (m * reps),
    }


def _plan_levels(config: StudyConfig, max_candidates: int):
    """Levels of a study with their sizes (no calibration, never raises for size)."""
    g = config.grid
    notes: list[str] = []
    levels: list[LevelPlan] = []
    if config.refining:
        rf = config.refine
        steps = refine_steps(rf.coarse, g.accuracy, rf.factor)
        sp = config.space(rf.coarse)
        levels.append(
            LevelPlan(
                0, "grid", rf.coarse, sp.count, True, sp.unconstrained - sp.count, sp.unconstrained
            )
        )
        for l in range(1, len(steps)):
            one = window_bound(config, steps[l], steps[l - 1])
            levels.append(
                LevelPlan(
                    l,
                    "refine",
                    steps[l],
                    one * (1 + rf.moves),
                    False,
                    prev=steps[l - 1],
                    window=one,
                    step=l,
                )
            )
        full = config.space()
        notes.append(
            f"refinement: the complete grid at accuracy {g.accuracy:g} would be "
            f"{full.count:.4g} candidates; reaching it from accuracy {rf.coarse:g} in "
            f"{len(steps) - 1} step(s) ({' -> '.join(f'{s:g}' for s in steps)}) around the best "
            f"{rf.keep} cell(s), "
            f"re-centred up to {rf.moves} time(s) per step while the best moves"
        )
        if rf.verify:
            if full.count <= max_candidates:
                levels.append(
                    LevelPlan(
                        len(steps),
                        "exhaustive",
                        g.accuracy,
                        full.count,
                        True,
                        full.unconstrained - full.count,
                        full.unconstrained,
                        step=len(steps),
                    )
                )
                notes.append(
                    f"verification: the complete grid at accuracy {g.accuracy:g} ({full.count:,} "
                    "candidates) runs too, to measure the refinement's gap"
                )
            else:
                notes.append(
                    f"verification skipped: the complete grid has {full.count:.4g} candidates "
                    f"(> --max-candidates {max_candidates:,})"
                )
        space0 = sp
    else:
        space0 = config.space()
        levels.append(
            LevelPlan(
                0,
                "grid",
                g.accuracy,
                space0.count,
                True,
                space0.unconstrained - space0.count,
                space0.unconstrained,
            )
        )
    return levels, space0, notes


def check_memory(config: StudyConfig, candidates: int, chunk_size: int | None = None) -> int:
    """Refuse a study whose arrays would exceed the resource limits, before building any.

    What a sweep holds at once: its references (one per searched omega_o) with their
    desired states, the scenario set's series (robust studies) and the kernels' figures of
    one chunk of candidates x scenarios. Returns the bytes.

    Raises
    ------
    auvtune.resources.ResourceError
        Over the sample or the memory limit (:mod:`auvtune.resources`): the candidates x
        samples x scenarios, the memory, the limit and a feasible dt or duration.
    """
    r = config.reference
    dt = float(config.settings.dt)
    if r.duration is not None:
        duration = float(r.duration)
    elif r.signal == "schedule":
        duration = refmod.SCHEDULE_DURATION
    else:
        duration = refmod.TEST_DURATION
    intervals = duration / dt
    K1 = int(round(intervals)) + 1 if math.isfinite(intervals) else int(sys.float_info.max)
    refs = 1
    for name, ax in config.extra_axes():
        if name == "omega_o":
            refs = max(refs, len(ax.values()))
    S = config.robust.scenarios.size if config.robust is not None else 1
    runs = min(DEFAULT_CHUNK if chunk_size is None else int(chunk_size), max(candidates, 1)) * S
    arrays = [
        ("references", (refs, 4, K1)),
        ("desired states", (refs, 2, K1, 4)),
        ("chunk figures", (runs, _PER_RUN)),
    ]
    if config.robust is not None:
        arrays.append(("scenario series", (S, K1, 21)))
    return preflight(
        "duration / dt",
        f"{duration:g} s / {dt:g} s",
        arrays,
        samples=K1,
        counts=f"{candidates:,} candidates x {K1:,} samples x {S:,} scenario(s)",
        alternative=grid_alternative(duration, dt),
    )


def _check_some_stable(config: StudyConfig) -> None:
    """Refuse a sliding-mode grid whose range holds no negative value: every surface it
    places has its non-zero eigenvalues in the right half-plane, so every candidate
    diverges (the sweep would store nothing but failures)."""
    g = config.grid
    if config.subsystem != "surge" and not g.params and min(g.range) >= 0 and max(g.range) > 0:
        lo, hi = g.range
        raise invalid(
            "grid.range",
            f"{lo:g}:{hi:g}",
            "a range reaching below 0 (the sliding surface's eigenvalues: a positive one "
            "is unstable, so this grid holds no candidate that can succeed)",
        )


def make_plan(
    config: StudyConfig,
    max_candidates: int | None = DEFAULT_MAX_CANDIDATES,
    calibrate: bool = True,
    chunk_size: int | None = None,
) -> Plan:
    """Pre-flight: count the candidates, estimate time and database size, refuse an oversized grid.

    ``max_candidates`` (:data:`MAX_CANDIDATES`): the limit; None for the default.
    ``chunk_size``: candidates per chunk (None: :data:`DEFAULT_CHUNK`), for the memory
    estimate (:func:`check_memory`).

    Raises
    ------
    ValidationError
        ``max_candidates`` is not a positive integer; the grid has no candidate.
    GridTooLargeError
        The grid has more than ``max_candidates`` candidates. The message gives
        the count, the estimated time and database size, and a refinement that
        reaches the same accuracy.
    auvtune.resources.ResourceError
        The study's arrays exceed a resource limit (:func:`check_memory`).
    """
    if max_candidates is None:
        max_candidates = DEFAULT_MAX_CANDIDATES
    max_candidates = check("--max-candidates", max_candidates, MAX_CANDIDATES)
    _check_some_stable(config)
    levels, space0, notes = _plan_levels(config, max_candidates)
    total = sum(lv.count for lv in levels)
    check_memory(config, total, chunk_size)
    if calibrate and space0.count > 0:
        # refinement spends its time at the fine accuracy: calibrate on a sample of that grid
        rates = _calibrate(config, config.space() if config.refining else space0)
    else:
        rates = {"design": 5e5, "simulate": 8e3, "storage": 2e5, "bytes_per_row": 150.0}
    rate = 1.0 / (1 / rates["design"] + 1 / rates["simulate"] + 1 / rates["storage"])
    plan = Plan(
        config,
        levels,
        total,
        levels[0].excluded,
        levels[0].unconstrained,
        rate,
        total / rate,
        total * rates["bytes_per_row"],
        max_candidates,
        notes,
        rates,
    )
    if space0.count == 0:
        raise invalid("grid", describe_grid(config), "a grid with at least one candidate")
    if total > max_candidates:
        err = GridTooLargeError(_too_large(config, plan))
        err.plan = plan  # for callers that name their own field (reproduce's settings)
        raise err
    return plan


def _too_large(config: StudyConfig, plan: Plan) -> str:
    g = config.grid
    if config.refining:  # the count is the levels' bound, the constraint's is the first's
        head = (
            f"{config.subsystem} refinement: at most {plan.candidates:,} candidates over its "
            f"{len(plan.levels)} levels"
        )
    else:
        what = "sets with exactly one zero" if g.constraint == "zero" else "candidates"
        extra = (
            f" ({plan.unconstrained:.3g} without the constraint)" if g.constraint == "zero" else ""
        )
        head = f"{config.subsystem} grid: {plan.candidates:.3g} {what}{extra}"
    msg = (
        f"{head} ({describe_grid(config)}) exceed --max-candidates = {plan.max_candidates:,}: "
        f"estimated {human_seconds(plan.seconds)} at {plan.rate:,.0f} candidates/s and a "
        f"{human_bytes(plan.db_bytes)} database; nothing was run"
    )
    alt = suggest_refinement(config, plan.max_candidates)
    if alt is not None:
        coarse, cfg, levels, total = alt
        msg += (
            f". Feasible: refinement, --refine {coarse:g} (complete grid at accuracy {coarse:g}, "
            f"{levels[0].count:,} candidates, then {len(levels) - 1} step(s) down to "
            f"{g.accuracy:g} around the best {cfg.refine.keep} cells: at most "
            f"{total:,} candidates, about {human_seconds(total / plan.rate)})"
        )
    elif config.refining:
        msg += ". Expected a coarser --refine, a smaller --keep or a larger --max-candidates"
    return msg


def suggest_refinement(config: StudyConfig, max_candidates: int):
    """A coarse accuracy whose refinement reaches ``config``'s accuracy within the limit.

    Returns ``(coarse, config with that refinement, its levels, candidates)``, or None.
    """
    g = config.grid
    if g.params:
        return None
    base = config.refine or RefineSpec(coarse=g.accuracy)
    factor = base.factor
    for m in range(1, 40):
        coarse = float(np.round(g.accuracy * factor**m, DIGITS))
        if coarse > abs(g.range[1] - g.range[0]):
            return None
        try:
            cfg = dataclasses.replace(
                config, refine=dataclasses.replace(base, coarse=coarse, verify=False)
            )
            if cfg.space(coarse).count > 10_000:
                continue
            levels, _, _ = _plan_levels(cfg, max_candidates)
        except (ValidationError, GridTooLargeError):
            continue
        total = sum(lv.count for lv in levels)
        if total > max_candidates:
            continue
        return coarse, cfg, levels, total
    return None
