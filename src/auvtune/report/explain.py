"""Which of the assumptions the paper leaves open explain its Table 3: a brute-force search.

The paper never states the mass, the sliding-mode gains eta and phi, the test signals'
duration and amplitude, eq. (10)'s treatment of small references, whether each loop ran
alone or on the combined vehicle, or the integrator. :func:`explain` tries every
combination of the values in ``data/explain.toml`` and scores each by its distance to the
paper: the mean, over Table 3's 24 cells and the Table 2 rows whose optimum the vehicle's
design takes, of |ours - paper| in points (a Table 2 error as 100 |ours / paper - 1|).

The search is a study of the results store, as a search of controllers is: its sets are
enumerated by index (a :class:`~auvtune.search.grid.ProductSpace` of the assumptions'
:class:`~auvtune.search.grid.Choices`), evaluated a chunk at a time on an executor (in
process, or dask), and committed with their chunk to the table ``assumption_sets``, so an
interrupted search keeps what it wrote and resumes where it stopped. Refinement levels then
bisect the numeric assumptions around the best set so far (``[refine]`` of the grid file).

A subsystem's figures depend on its own assumptions only (:data:`DEPENDS`): surge's cells
not on eta, heading's not on the diving loop's eta (on the combined vehicle the loops not
under test run with eta = phi = 1; commanded to zero they hardly act, so there the
separation is an approximation). A chunk simulates each subsystem once per combination of
the assumptions its runs depend on (its eta and phi values as one batch; eq. (10)'s epsilon
applied to the recorded runs), and a process remembers those figures for the chunks after,
so the search costs the simulations of its parts, not of its product.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import sqlite3
import time
import tomllib
from pathlib import Path

import numpy as np

from .. import reference as refmod
from .._version import __version__
from ..control import design_pi, design_smc
from ..engine import CombinedDesign, Settings, simulate_vehicle
from ..errors import GridTooLargeError, ValidationError
from ..executors import make_executor
from ..files import packaged_toml
from ..metrics import responsiveness, responsiveness_every_sample
from ..plots import plot_cells
from ..resources import BoundedCache
from ..search.grid import DIGITS, Choices, ProductSpace
from ..search.plan import DEFAULT_CHUNK, DEFAULT_MAX_CANDIDATES, human_bytes, human_seconds
from ..search.study import RUN_OPTIONS, check_run_options, recorded_run, resume_level, work_level
from ..simulation import param_names, simulate
from ..store import LevelInfo, MemoryStore, Store, new_owner, open_store
from ..validation import (
    Integer,
    ListOf,
    Options,
    Real,
    String,
    Table,
    check,
    check_fields,
    invalid,
)
from ..vehicle import Vehicle, vehicle_from_dict
from .paper import READINGS, SIGNALS, SUBSYSTEMS, ProgressFn, paper_values, reading_name
from .render import Section, fmt

#: The order of the assumptions in every array and table of the search.
NAMES = (
    "m",
    "eta_heading",
    "eta_diving",
    "phi_heading",
    "phi_diving",
    "duration",
    "amplitude",
    "desired",
    "epsilon",
    "model",
    "method",
)
#: What each subsystem's figures depend on (the others leave them unchanged).
_SMC_DEPENDS = ("duration", "amplitude", "desired", "epsilon", "model", "method")
DEPENDS = {
    "surge": ("m", "duration", "amplitude", "epsilon", "model", "method"),
    "heading": ("m", "eta_heading", "phi_heading", *_SMC_DEPENDS),
    "diving": ("m", "eta_diving", "phi_diving", *_SMC_DEPENDS),
}
#: A loop's own sliding-mode gains, searched as one batch of its runs.
_GAINS = ("eta_heading", "eta_diving", "phi_heading", "phi_diving")
#: What a subsystem's runs depend on: the rest of :data:`DEPENDS` (its eta and phi, the
#: candidates of one batch; epsilon, applied to the recorded runs) is not simulated apart.
RUN_AXES = {
    sub: tuple(a for a in d if a not in (*_GAINS, "epsilon")) for sub, d in DEPENDS.items()
}
#: And a Table 2 row's: its schedule is fixed, and its error is not eq. (10)'s.
TABLE2_AXES = {"surge": ("m", "method"), "heading": ("m", "desired", "method")}
#: The assumptions a refinement level bisects (amounts; the others are readings).
NUMERIC = ("m", *_GAINS, "duration", "amplitude", "epsilon")
#: Table 3's cells in the order of every array and table of the search:
#: (subsystem, raw or smoothed, signal).
CELLS = tuple(
    (sub, kind, sig) for sub in SUBSYSTEMS for kind in ("raw", "smoothed") for sig in SIGNALS
)
#: A cell (or Table 2 row) that cannot be computed under a set (a run diverged, every
#: sample left out) counts this many points.
PENALTY = 100.0
#: Cells further than this from the paper under the best set are listed as unexplained.
UNEXPLAINED = 5.0
#: Table 2's rows that enter the score, under the reading that reproduces each.
TABLE2_READINGS = {"surge": "bare sum, smoothed", "heading": "integral, raw"}
#: The table of the results store the sets are written to, and the study's default name.
TABLE = "assumption_sets"
STUDY = "explain"

_POSITIVE = ListOf(Real(lo=0.0, closed="neither"), nonempty=True, unique=True)
GRID_FIELDS = {
    "m": _POSITIVE,
    "eta": ListOf(Real(lo=0.0), nonempty=True, unique=True),
    "phi": _POSITIVE,
    "duration": ListOf(Real(lo=0.5, hi=600.0), nonempty=True, unique=True),
    "amplitude": _POSITIVE,
    "desired": ListOf(Options("paper", "feasible"), nonempty=True, unique=True),
    "epsilon": ListOf([Real(lo=0.0, hi=0.5), Options("none")], nonempty=True, unique=True),
    "model": ListOf(Options("subsystem", "combined"), nonempty=True, unique=True),
    "method": ListOf(Options("rk4", "euler"), nonempty=True, unique=True),
}
REFINE_FIELDS = {"levels": Integer(lo=0, hi=20)}


def load_grid(data: dict | None = None) -> tuple[dict, dict, int]:
    """The assumptions' values, the reproduction's defaults (each among its values) and the
    refinement levels after the grid (``data/explain.toml`` unless ``data`` gives the same
    tables; ``[refine]`` is optional: none), validated."""
    data = packaged_toml("explain.toml") if data is None else data
    top = check_fields(
        data,
        {"assumptions": Table(), "defaults": Table(), "refine": Table()},
        required=("assumptions", "defaults"),
    )
    grid = check_fields(
        top["assumptions"], GRID_FIELDS, prefix="assumptions.", required=tuple(GRID_FIELDS)
    )
    defaults = check_fields(
        top["defaults"],
        dict.fromkeys(GRID_FIELDS, [Real(), String()]),
        prefix="defaults.",
        required=tuple(GRID_FIELDS),
    )
    refine = check_fields(top.get("refine", {}), REFINE_FIELDS, prefix="refine.")
    grid = {k: list(v) for k, v in grid.items()}
    for k, v in defaults.items():
        if v not in grid[k]:
            raise ValidationError(
                f"defaults.{k} = {v!r}: expected one of assumptions.{k} {grid[k]}"
            )
    return grid, dict(defaults), int(refine.get("levels", 0))


def _axes(grid: dict) -> dict[str, list]:
    """The search's axes in :data:`NAMES` order (eta and phi twice: one per SMC loop)."""
    return {n: grid[n.split("_")[0] if n in _GAINS else n] for n in NAMES}


def table2_rows(vehicle: Vehicle | None) -> tuple[str, ...]:
    """The Table 2 rows that enter the score on ``vehicle``: those whose printed optimum this
    vehicle's design takes (its count of parameters; the design checks)."""
    if vehicle is None:
        return tuple(TABLE2_READINGS)
    out, printed = [], paper_values()["table2"]
    for sub in TABLE2_READINGS:
        p = printed[sub]["params"]
        if len(p) != len(param_names(sub, vehicle)):
            continue
        if sub != "surge" and design_smc(vehicle, sub, [p]).status[0] != 0:
            continue
        out.append(sub)
    return tuple(out)


# ------------------------------------------------------------------ what the search is
def search_record(
    vehicle: Vehicle,
    params: dict,
    target: dict,
    grid: dict,
    defaults: dict,
    refine: int,
    dt: float,
) -> dict:
    """The search's configuration as the results store records it: everything its sets'
    distances depend on (the vehicle, the design parameters, the figures explained, the
    grid, the time step and auvtune's version)."""
    rows2 = table2_rows(vehicle)
    return {
        "kind": "explain",
        "vehicle": {"name": vehicle.name, "toml": vehicle.to_toml()},
        "params": {k: [float(x) for x in np.atleast_1d(v)] for k, v in params.items()},
        "target": {
            "table3": {
                a: {
                    b: {c: float(target["table3"][a][b][c]) for c in SIGNALS}
                    for b in ("raw", "smoothed")
                }
                for a in SUBSYSTEMS
            },
            "table2": {sub: float(target["table2"][sub]["error"]) for sub in rows2},
        },
        "assumptions": grid,
        "defaults": defaults,
        "refine": {"levels": refine},
        "dt": dt,
        "auvtune_version": __version__,
    }


def record_identity(record: dict) -> str:
    """The hash of a search's record: the same record, the same study (resumed)."""
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class _Search:
    """What a process needs of a record to evaluate its sets (parsed once per process)."""

    def __init__(self, record: dict):
        self.vehicle = vehicle_from_dict(tomllib.loads(record["vehicle"]["toml"]))
        self.params = {k: np.asarray(v, np.float64) for k, v in record["params"].items()}
        self.dt = float(record["dt"])
        t3 = record["target"]["table3"]
        self.paper = np.array([t3[a][b][c] for a, b, c in CELLS]).reshape(len(SUBSYSTEMS), 8)
        self.table2 = dict(record["target"]["table2"])
        self.terms = len(CELLS) + len(self.table2)
        # the designs whose Table 2 errors are compared: the paper's printed optima
        printed = paper_values()["table2"]
        self.optima = {sub: printed[sub]["params"] for sub in self.table2}


_SEARCHES = BoundedCache(8)
#: Figures a process keeps for the chunks after (numbers held; a grid's blocks are small).
FIGURES_MAX = 4_000_000
_FIGURES = BoundedCache(FIGURES_MAX)


def forget_figures() -> None:
    """Forget the figures this process remembers (a benchmark or a test that times or counts
    a search's simulations from scratch)."""
    _FIGURES.clear()


def _search(record: dict, identity: str) -> _Search:
    got = _SEARCHES.get(identity)
    if got is None:
        got = _Search(record)
        _SEARCHES.put(identity, got, size=1)
    return got


# ------------------------------------------------------------------ simulating
def _reference(sig: str, smooth: bool, duration: float, amplitude: float, dt: float):
    ref = refmod.test_signal(sig, duration, dt, amplitude=amplitude)
    return refmod.smoothed(ref) if smooth else ref


def _pairs(sub: str, etas, phis) -> tuple[np.ndarray, np.ndarray]:
    """The eta and phi of a subsystem's batch: every pair of its loop's eta values and the
    phi values, phi fastest (surge: one candidate, no eta or phi)."""
    if sub == "surge":
        return np.ones(1), np.ones(1)
    pairs = list(itertools.product(etas, phis))
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def _runs(v, sub, params, ref, eta, phi, desired, model, method, dt):
    """The recorded (desired, actual) of each (eta, phi) candidate of a subsystem's run."""
    n = len(eta)
    settings = Settings(dt=dt, method=method, desired=desired)
    if model == "subsystem":
        rows = np.repeat(np.atleast_2d(params[sub]), n, axis=0)
        kw = {"eta": eta, "phi": phi} if sub != "surge" else {}
        res = simulate(v, sub, rows, ref, settings=settings, record=n, **kw)
    else:
        design = CombinedDesign(
            design_pi(v, params["surge"][0], params["surge"][1]),
            design_smc(v, "heading", np.repeat([params["heading"]], n, axis=0)),
            design_smc(v, "diving", np.repeat([params["diving"]], n, axis=0)),
            eta if sub == "heading" else 1.0,
            phi if sub == "heading" else 1.0,
            eta if sub == "diving" else 1.0,
            phi if sub == "diving" else 1.0,
        )
        res = simulate_vehicle(v, design, settings=settings, record=n, **{sub: ref})
    out = []
    for i in range(n):
        if res.status[i] != 0:
            out.append(None)
            continue
        tr = res.trajectory(i)
        out.append((np.asarray(tr["desired"]), np.asarray(tr["actual"])))
    return out


def _r(run, eps) -> float:
    """Eq. (10) of a recorded run under an exclusion rule: ``"none"`` (every sample, as
    printed) or the threshold epsilon."""
    if run is None:
        return math.nan
    if eps == "none":
        return responsiveness_every_sample(run[0], run[1])
    r, _ = responsiveness(run[0], run[1], eps)
    return r


def _with_mass(vehicle: Vehicle, m: float) -> Vehicle | None:
    try:
        return vehicle.replace(m=m)
    except ValidationError:  # a mass that leaves an effective mass of 0: no such vehicle
        return None


def _cells(s: _Search, sub: str, run: dict, etas, phis, epsilons) -> tuple[np.ndarray, int]:
    """A subsystem's 8 Table 3 cells under one combination ``run`` of :data:`RUN_AXES`, for
    every (eta, phi, epsilon): shape (eta, phi, epsilon, 8), NaN where not computed; and the
    simulations it ran."""
    ne, nphi = (1, 1) if sub == "surge" else (len(etas), len(phis))
    out = np.full((ne, nphi, len(epsilons), 8), np.nan)
    vm = _with_mass(s.vehicle, run["m"])
    if vm is None:
        return out, 0
    eta, phi = _pairs(sub, etas, phis)
    desired = run.get("desired", "paper")
    sims = 0
    for c, (smooth, sig) in enumerate(itertools.product((False, True), SIGNALS)):
        ref = _reference(sig, smooth, run["duration"], run["amplitude"], s.dt)
        runs = _runs(vm, sub, s.params, ref, eta, phi, desired, run["model"], run["method"], s.dt)
        sims += len(runs)
        for j, rec in enumerate(runs):
            for k, eps in enumerate(epsilons):
                out[j // nphi, j % nphi, k, c] = _r(rec, eps)
    return out, sims


def _table2(s: _Search, sub: str, run: dict, etas, phis) -> tuple[np.ndarray, int]:
    """A Table 2 row's error at the paper's optimum under ``run`` (:data:`TABLE2_AXES`), for
    every (eta, phi): shape (eta, phi), NaN where not computed; and the simulations run."""
    ne, nphi = (1, 1) if sub == "surge" else (len(etas), len(phis))
    out = np.full((ne, nphi), np.nan)
    vm = _with_mass(s.vehicle, run["m"])
    if vm is None:
        return out, 0
    err, smooth = next(
        (e, sm) for e, sm in READINGS if reading_name(e, sm) == TABLE2_READINGS[sub]
    )
    ref = refmod.make("schedule", sub, dt=s.dt, smooth=smooth)
    eta, phi = _pairs(sub, etas, phis)
    rows = np.repeat([s.optima[sub]], len(eta), axis=0)
    kw = {} if sub == "surge" else {"eta": eta, "phi": phi}
    settings = Settings(dt=s.dt, method=run["method"], desired=run.get("desired", "paper"))
    res = simulate(vm, sub, rows, ref, settings=settings, **kw)
    got = np.asarray(res.sae if err == "sum" else res.iae, np.float64)
    ok = (np.asarray(res.status) == 0) & np.isfinite(got)
    out.ravel()[:] = np.where(ok, got, np.nan)
    return out, len(eta)


def _remembered(identity: str, compute, s: _Search, sub: str, run: dict, *axes):
    """``compute(s, sub, run, *axes)``'s figures and simulations, from this process's
    memory (no simulation) when a chunk before asked for them."""
    key = (identity, compute.__name__, sub, tuple(sorted(run.items())), *map(tuple, axes))
    got = _FIGURES.get(key)
    if got is not None:
        return got, 0
    figures, sims = compute(s, sub, run, *axes)
    figures.setflags(write=False)
    _FIGURES.put(key, figures, size=figures.size)
    return figures, sims


def evaluate_sets(
    record: dict, identity: str, axes: dict, idx, details: bool = False
) -> tuple[dict, dict]:
    """The distance to the paper of the sets ``idx`` of a level (a chunk's evaluation).

    Parameters
    ----------
    record, identity : dict, str
        The search (:func:`search_record`, :func:`record_identity`).
    axes : dict
        The level's values of every assumption (:data:`NAMES`): its sets are their product,
        last name fastest.
    idx : array of int
        The sets to evaluate, by index in that product.
    details : bool
        Also return each set's cells and Table 2 errors.

    Returns
    -------
    cols : dict
        The columns of the store's ``assumption_sets`` (``assumptions`` as JSON,
        ``distance``, ``status``).
    info : dict
        ``simulations`` run for it (figures remembered from an earlier chunk cost none) and
        ``seconds``; with ``details``, ``cells`` (N, 3, 8), ``table2_errors`` and
        ``table2_terms`` (N, rows).
    """
    t0 = time.perf_counter()
    s = _search(record, identity)
    idx = np.asarray(idx, np.int64)
    space = ProductSpace([Choices(axes[n], n) for n in NAMES])
    ix = space.unrank(idx)
    col = {n: k for k, n in enumerate(NAMES)}
    N = len(idx)
    cells = np.empty((N, len(SUBSYSTEMS), 8))
    rows2 = list(s.table2)
    t2 = np.empty((N, len(rows2)))
    sims = 0
    for si, sub in enumerate(SUBSYSTEMS):
        # surge's runs take neither eta nor phi: one candidate per combination
        etas, phis = ([1.0], [1.0]) if sub == "surge" else (axes[f"eta_{sub}"], axes[f"phi_{sub}"])
        ie = np.zeros(N, np.int64) if sub == "surge" else ix[:, col[f"eta_{sub}"]]
        ip = np.zeros(N, np.int64) if sub == "surge" else ix[:, col[f"phi_{sub}"]]
        jobs = [(_cells, RUN_AXES[sub])]
        if sub in s.table2:
            jobs.append((_table2, TABLE2_AXES[sub]))
        for compute, names in jobs:
            keys, inv = np.unique(ix[:, [col[n] for n in names]], axis=0, return_inverse=True)
            inv = inv.ravel()
            for g, key in enumerate(keys):
                run = {n: axes[n][k] for n, k in zip(names, key)}
                rows = np.flatnonzero(inv == g)
                if compute is _cells:
                    block, n = _remembered(
                        identity, _cells, s, sub, run, etas, phis, axes["epsilon"]
                    )
                    cells[rows, si] = block[ie[rows], ip[rows], ix[rows, col["epsilon"]]]
                else:
                    block, n = _remembered(identity, _table2, s, sub, run, etas, phis)
                    t2[rows, rows2.index(sub)] = block[ie[rows], ip[rows]]
                sims += n
    d = np.abs(cells - s.paper)
    d = np.where(np.isfinite(d), d, PENALTY)
    want = np.array([s.table2[sub] for sub in rows2])
    terms2 = np.where(np.isfinite(t2), 100.0 * np.abs(t2 / want - 1.0), PENALTY)
    distance = (d.sum(axis=(1, 2)) + terms2.sum(axis=1)) / s.terms
    complete = np.isfinite(cells).all(axis=(1, 2)) & np.isfinite(t2).all(axis=1)
    values = {n: np.asarray(axes[n], dtype=object)[ix[:, col[n]]] for n in NAMES}
    cols = {
        "assumptions": [
            json.dumps({n: values[n][i] for n in NAMES}, separators=(",", ":")) for i in range(N)
        ],
        "distance": distance,
        "status": np.where(complete, "ok", "partial").tolist(),
    }
    info = {"simulations": sims, "seconds": time.perf_counter() - t0}
    if details:
        info.update(cells=cells, table2_errors=t2, table2_terms=terms2, rows=rows2)
    return cols, info


# ------------------------------------------------------------------ levels and pre-flight
def _bisect(values, best) -> list:
    """The values a refinement tries on one axis: the best one and the midpoints between it
    and its neighbours among ``values`` (every value the levels before tried on the axis;
    an axis of one value stays as it is)."""
    if isinstance(best, str):  # a reading among the numbers (epsilon's "none")
        return [best]
    v = sorted({x for x in values if not isinstance(x, str)})
    i = v.index(best)
    out = {best}
    if i > 0:
        out.add(round((v[i - 1] + best) / 2, DIGITS) + 0.0)
    if i + 1 < len(v):
        out.add(round((best + v[i + 1]) / 2, DIGITS) + 0.0)
    return sorted(out)


def refine_axes(tried: dict, best: dict) -> dict:
    """A refinement level's axes around the ``best`` set: its numeric assumptions bisected
    between the values ``tried`` so far (:data:`NUMERIC`, :func:`_bisect`), its readings
    held at the best set's."""
    return {n: _bisect(tried[n], best[n]) if n in NUMERIC else [best[n]] for n in NAMES}


def _count(axes: dict) -> int:
    return math.prod(len(axes[n]) for n in NAMES)


def _simulations(axes: dict, rows2) -> int:
    """The simulations a level's sets need (each subsystem's runs once per combination)."""
    n = {k: len(v) for k, v in axes.items()}
    sims = 0
    for sub in SUBSYSTEMS:
        batch = 1 if sub == "surge" else n[f"eta_{sub}"] * n[f"phi_{sub}"]
        sims += 8 * batch * math.prod(n[a] for a in RUN_AXES[sub])
    for sub in rows2:
        batch = 1 if sub == "surge" else n["eta_heading"] * n["phi_heading"]
        sims += batch * math.prod(n[a] for a in TABLE2_AXES[sub])
    return sims


def _refine_bound(axes: dict, levels: int) -> int:
    """The most sets a refinement level can hold: three values per numeric axis of more
    than one value, one per reading."""
    if not levels:
        return 0
    return math.prod(3 if len(axes[n]) > 1 else 1 for n in NUMERIC)


def _middle_duration(axes: dict) -> float:
    """The grid's duration nearest to the mean of its durations (the one timed)."""
    mean = float(np.mean(axes["duration"]))
    return min(axes["duration"], key=lambda d: abs(d - mean))


def _calibrate(record: dict, identity: str, axes: dict) -> dict[str, float]:
    """Seconds per combination of a subsystem's runs (its 8 test signals, its eta and phi
    values as one batch), per (surge or heading, model), timed at the grid's middle
    duration after a first call has loaded (or compiled) the kernels."""
    s = _search(record, identity)
    mid = _middle_duration(axes)
    out = {}
    for model in axes["model"]:
        run = {
            "m": axes["m"][0],
            "duration": mid,
            "amplitude": axes["amplitude"][0],
            "model": model,
            "method": axes["method"][0],
            "desired": axes["desired"][0],
        }
        for sub in ("surge", "heading"):  # diving's pace is heading's
            args = (s, sub, run, axes["eta_heading"], axes["phi_heading"], axes["epsilon"])
            _cells(*args)  # the kernels loaded: what is timed is the search's own pace
            t0 = time.perf_counter()
            _cells(*args)
            out[(sub, model)] = time.perf_counter() - t0
    return out


def stand_in_params(vehicle: Vehicle) -> dict:
    """Design parameters that time a search as well as its own (a run's cost is its samples,
    not its gains): eigenvalues 0, -1, -2, ... of each subsystem's count on ``vehicle``
    (one zero, as the sliding-mode design needs), and surge's PI pole pair (2, 40)."""
    out = {"surge": [2.0, 40.0]}
    for sub in ("heading", "diving"):
        out[sub] = [-float(k) + 0.0 for k in range(len(param_names(sub, vehicle)))]
    return out


def explain_plan(
    grid: dict | None = None,
    vehicle: Vehicle | None = None,
    *,
    params: dict | None = None,
    dt: float = 0.01,
    calibrate: bool = False,
    max_sets: int | None = None,
) -> dict:
    """The search's pre-flight: its size, simulations, time and database before it runs.

    Returns ``size`` (the grid's sets), ``simulations`` (theirs), ``refine_levels`` and
    ``refine_sets`` (at most per level), ``database_bytes`` (about); with ``calibrate``
    (needs ``vehicle``; ``params`` default :func:`stand_in_params`), ``seconds``: the time
    the grid's simulations take at the rate of one combination per model timed here.

    Raises
    ------
    GridTooLargeError
        More sets than ``max_sets`` (default: the limit of a study's candidates).
    """
    values, defaults, levels = load_grid(grid)
    axes = _axes(values)
    size = _count(axes)
    limit = DEFAULT_MAX_CANDIDATES if max_sets is None else max_sets
    if size > limit:
        n = {k: len(v) for k, v in values.items()}
        biggest = max(n, key=n.get)
        raise GridTooLargeError(
            f"assumptions: {size:,} sets ({' x '.join(str(x) for x in n.values())}): expected at "
            f"most {limit:,}; e.g. fewer values of assumptions.{biggest} ({n[biggest]})"
        )
    rows2 = table2_rows(vehicle)
    per_row = len(json.dumps({n: axes[n][-1] for n in NAMES}, separators=(",", ":"))) + 40
    bound = _refine_bound(axes, levels)
    out = {
        "size": size,
        "simulations": _simulations(axes, rows2),
        "refine_levels": levels,
        "refine_sets": bound,
        "database_bytes": (size + levels * bound) * per_row,
    }
    if calibrate:
        if vehicle is None:
            raise ValueError("calibrate needs the vehicle")
        params = params or stand_in_params(vehicle)
        record = search_record(vehicle, params, paper_values(), values, defaults, levels, dt)
        per = _calibrate(record, record_identity(record), axes)
        n = {k: len(v) for k, v in axes.items()}
        # every subsystem's combinations at the timed pace of its model, the durations at
        # their mean over the timed one's (a run's cost is about its samples)
        scale = float(np.mean(axes["duration"])) / _middle_duration(axes)
        out["seconds"] = scale * sum(
            per[("surge" if sub == "surge" else "heading", model)]
            * math.prod(n[a] for a in RUN_AXES[sub] if a != "model")
            for sub in SUBSYSTEMS
            for model in axes["model"]
        )
    return out


def plan_lines(plan: dict) -> list[str]:
    """The pre-flight as the command line prints it."""
    more = (
        f" and up to {plan['refine_levels']} refinement level(s) of at most "
        f"{plan['refine_sets']:,} sets"
        if plan["refine_levels"]
        else ""
    )
    took = f", about {human_seconds(plan['seconds'])}" if "seconds" in plan else ""
    return [
        f"pre-flight: explain: {plan['size']:,} assumption sets{more}, "
        f"{plan['simulations']:,} simulations for the grid{took}; "
        f"database about {human_bytes(plan['database_bytes'])}"
    ]


# ------------------------------------------------------------------ the search
def _stored_levels(st, study: int) -> dict[int, dict]:
    return {lv.level: lv.info["axes"] for lv in st.levels(study)}


def _run_levels(st, study: int, search: tuple, axes: dict, levels: int, work: tuple, say):
    """Score the grid's sets, then each refinement level's, chunk by chunk, into ``st``.

    ``search`` is the record and its identity; ``work`` the executor, the owner of the
    claims, the chunk size and the counts to update (``evaluated``, ``simulations``). A
    level's axes are decided from stored results only (a stored level keeps the axes it
    was given), so a resumed run takes the same path.
    """
    record, ident = search
    exe, owner, cs, stats = work
    t0 = time.perf_counter()
    stored = _stored_levels(st, study)
    tried: dict = {n: [] for n in NAMES}
    for L in range(levels + 1):
        if L in stored:  # a resumed level keeps the axes it was given
            level_axes = stored[L]
        elif L == 0:
            level_axes = axes
        else:
            best = json.loads(st.top(study, 1, by="distance", table=TABLE)[0]["assumptions"])
            level_axes = refine_axes(tried, best)
            if not any(set(level_axes[n]) - set(tried[n]) for n in NAMES):
                break  # no value left between those tried: nothing new to score
        for n in NAMES:
            tried[n] += level_axes[n]
        count = _count(level_axes)
        lv, written, lost, _ = resume_level(
            st,
            study,
            LevelInfo(
                L,
                "grid" if L == 0 else "refine",
                0.0,
                count,
                0,
                min(cs, count),
                {
                    "axes": level_axes,
                    "simulations": _simulations(level_axes, record["target"]["table2"]),
                },
            ),
            table=TABLE,
        )
        stats["redone_rows"] = stats.get("redone_rows", 0) + lost

        def submit(ch, la=level_axes):
            return exe.submit(evaluate_sets, record, ident, la, np.arange(ch.lo, ch.hi))

        shown = -1
        for ch, (cols, ran) in work_level(st, study, lv.level, owner, exe, submit):
            if st.write_chunk(study, ch, owner, np.arange(ch.lo, ch.hi), cols, table=TABLE):
                stats["evaluated"] += ch.hi - ch.lo
                written += ch.hi - ch.lo
            stats["simulations"] += ran["simulations"]
            frac = written / count
            if int(10 * frac) != shown:  # a stage line per tenth, with the time left
                shown = int(10 * frac)
                el = time.perf_counter() - t0
                done = stats["evaluated"]
                left = (count - written) * el / done if done else math.nan
                say(
                    f"explain: level {L} ({'grid' if L == 0 else 'refine'}): "
                    f"{count:,} sets: {100 * frac:.0f} %"
                    + (f", about {left:.0f} s left" if math.isfinite(left) and frac < 1 else ""),
                    frac,
                )


def check_search_db(db) -> None:
    """Refuse, as one line, an ``explain.db`` that an earlier auvtune wrote: its sets in a
    table of their own (ranked, one column per assumption), with nothing to resume from.
    Anything else is the results store's to judge when it opens the file."""
    if db is None or isinstance(db, Store) or not Path(db).is_file():
        return
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True)) as con:
            names = {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
            cols = {r[1] for r in con.execute("PRAGMA table_info(assumption_sets)")}
    except sqlite3.DatabaseError:
        return  # not SQLite: the store says so
    if names == {TABLE} and "rank" in cols:
        raise invalid(
            "explain.db",
            str(db),
            "a search database of this auvtune (this one holds the ranked sets of an "
            "earlier version's search, which kept nothing to resume: remove it, or give "
            "another --out, to search again)",
        )


def explain(
    vehicle: Vehicle,
    params: dict,
    *,
    target: dict | None = None,
    grid: dict | None = None,
    dt: float = 0.01,
    top: int = 10,
    progress: ProgressFn | None = None,
    db=None,
    name: str | None = None,
    executor=None,
    scheduler: str | None = None,
    chunk_size: int | None = None,
    max_sets: int | None = None,
) -> dict:
    """Search the open assumptions for the sets that best explain Table 3 (and Table 2).

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle whose mass is varied (its other parameters as they are).
    params : dict
        Table 3's design parameters per subsystem (the reproduction's).
    target : dict, optional
        The figures to explain, in the paper's form (``table3[sub][raw|smoothed][signal]``
        and ``table2[sub]["error"]``); default: the paper's (``data/paper.toml``).
    grid : dict, optional
        ``{"assumptions": ..., "defaults": ..., "refine": ...}`` as ``data/explain.toml``.
    top : int
        How many of the best sets to return.
    db : Store or path, optional
        The results store of the search (an SQLite file: created, or resumed when it holds
        the same search); default an in-memory store.
    name : str, optional
        The study's name in the store (default ``explain``).
    executor, scheduler
        Where chunks run, as for :func:`auvtune.search.run_study`.
    chunk_size : int, optional
        Sets per chunk (the unit of work and of commit).
    max_sets : int, optional
        The pre-flight's limit on the grid's sets.

    Returns
    -------
    dict
        ``size`` (sets of the grid), ``refined`` (sets of the refinement levels),
        ``levels``, ``simulations`` (run by this call), ``seconds`` (the study's, over every
        run), ``evaluated`` and ``resumed_from``; ``top``: the best distinct sets of every
        level with their distance, their 24 cells and Table 2 errors; ``default``: the same
        for the reproduction's own set; ``closes``: on the grid, per assumption, the best
        distance with it free and the rest at the defaults, and with it at its default and
        the rest free; ``unexplained``: the cells still more than :data:`UNEXPLAINED` points
        off under the best set; ``claims``: the paper's claims under the best set.
    """
    say = progress or (lambda stage, frac: None)
    # checked before anything is opened or run, as a study's options are
    name, max_sets, chunk_size = check_run_options(name, max_sets, chunk_size)
    top = check("top", top, RUN_OPTIONS["--chunk-size"])
    values, defaults, levels = load_grid(grid)
    axes = _axes(values)
    paper = target or paper_values()
    plan = explain_plan(grid, vehicle, max_sets=max_sets)
    record = search_record(vehicle, params, paper, values, defaults, levels, dt)
    ident = record_identity(record)
    check_search_db(db)
    st = open_store(MemoryStore() if db is None else db)
    try:  # a store opened here (a path, or in memory) is closed here, however it ends
        info = st.open_study(name or STUDY, record, ident, __version__)
        exe, own = make_executor(executor, scheduler)
        owner = new_owner()
        cs = DEFAULT_CHUNK if chunk_size is None else chunk_size
        stats = {"evaluated": 0, "simulations": 0}
        done_before = st.counts(info.id, table=TABLE)["total"]
        t0 = time.perf_counter()
        try:
            with recorded_run(st, info.id, owner, exe.name):
                _run_levels(
                    st, info.id, (record, ident), axes, levels, (exe, owner, cs, stats), say
                )
        finally:
            if own:
                exe.close()
        result = _results(st, info.id, record, ident, axes, defaults, top)
        result.update(
            grid=values,
            vehicle_m=float(vehicle.m),
            defaults=defaults,
            size=plan["size"],
            grid_simulations=plan["simulations"],
            simulations=stats["simulations"],
            evaluated=stats["evaluated"],
            # what earlier runs left and this one kept: a chunk whose rows another tool
            # deleted is evaluated again, and counts as this run's
            resumed_from=done_before - stats.get("redone_rows", 0),
            seconds=sum(r["seconds"] or 0.0 for r in st.runs(info.id)),
            this_run_seconds=time.perf_counter() - t0,
            study=info.name,
        )
    finally:
        if st is not db:
            st.close()
    return result


def _describe(record: dict, identity: str, level_axes: dict, picks: list[tuple]) -> list:
    """The distance, cells and Table 2 errors of each ``(level, index)`` of ``picks``
    (evaluated on their level's axes, so a process that ran the search simulates nothing)."""
    out = {}
    for L in sorted({lv for lv, _ in picks}):
        idx = sorted({i for lv, i in picks if lv == L})
        cols, info = evaluate_sets(record, identity, level_axes[L], idx, details=True)
        for j, i in enumerate(idx):
            d = {
                "level": L,
                "assumptions": json.loads(cols["assumptions"][j]),
                "distance": float(cols["distance"][j]),
                "cells": {},
                "table2_terms": {},
                "table2": {},
            }
            for si, sub in enumerate(SUBSYSTEMS):
                d["cells"][sub] = {
                    kind: {
                        sig: float(x) if math.isfinite(x) else None
                        for sig, x in zip(SIGNALS, info["cells"][j, si, 4 * k : 4 * k + 4])
                    }
                    for k, kind in enumerate(("raw", "smoothed"))
                }
            for r, sub in enumerate(info["rows"]):
                err = float(info["table2_errors"][j, r])
                d["table2_terms"][sub] = float(info["table2_terms"][j, r])
                d["table2"][sub] = {
                    "reading": TABLE2_READINGS[sub],
                    "error": err if math.isfinite(err) else None,
                }
            out[(L, i)] = d
    return [out[p] for p in picks]


def _results(st, study: int, record: dict, identity: str, axes: dict, defaults: dict, k: int):
    """What the stored sets say: the best ones, the reproduction's, what each assumption
    closes and needs (on the grid, level 0), the cells left unexplained, the paper's claims."""
    order = list(NAMES)
    shape = tuple(len(axes[n]) for n in order)
    score = np.empty(math.prod(shape))
    for r in st.trials(study, 0, table=TABLE):
        score[r["idx"]] = r["distance"]
    score = score.reshape(shape)
    levels = st.levels(study)
    # the best distinct sets over every level (a refinement holds its centre again)
    picks = [(r["level"], r["idx"]) for r in ranked_sets(st, study, k)]
    dflt = {n: defaults[n.split("_")[0] if n in _GAINS else n] for n in NAMES}
    dix = tuple(axes[n].index(dflt[n]) for n in order)
    d_default = float(score[dix])
    level_axes = {lv.level: lv.info["axes"] for lv in levels}
    *top_sets, default = _describe(
        record, identity, level_axes, [*picks, (0, int(np.ravel_multi_index(dix, shape)))]
    )
    d_best = top_sets[0]["distance"]
    closes = {}
    for a, n in enumerate(order):
        sl = tuple(slice(None) if j == a else dix[j] for j in range(len(order)))
        one = score[sl]
        fixed = np.take(score, dix[a], axis=a)
        closes[n] = {
            "best_value": axes[n][int(np.argmin(one))],
            "alone": float(one.min()),
            "closed_points": d_default - float(one.min()),
            "with_it_at_default": float(fixed.min()),
            "needed_points": float(fixed.min()) - float(score.min()),
        }
    b = top_sets[0]
    target = record["target"]["table3"]
    unexplained = []
    for sub, kind, sig in CELLS:
        ours, theirs = b["cells"][sub][kind][sig], target[sub][kind][sig]
        if ours is None or abs(ours - theirs) > UNEXPLAINED:
            unexplained.append({"cell": f"{sub}/{kind}/{sig}", "ours": ours, "paper": theirs})
    raised = [
        (sub, sig)
        for sub in SUBSYSTEMS
        for sig in SIGNALS
        if b["cells"][sub]["smoothed"][sig] is not None
        and b["cells"][sub]["raw"][sig] is not None
        and b["cells"][sub]["smoothed"][sig] > b["cells"][sub]["raw"][sig]
    ]
    above = [
        (sub, sig)
        for sub in SUBSYSTEMS
        for sig in SIGNALS
        if (b["cells"][sub]["smoothed"][sig] or -math.inf) > 85.0
    ]
    return {
        "terms": len(CELLS) + len(record["target"]["table2"]),
        "table2_rows": list(record["target"]["table2"]),
        "levels": [
            {
                "level": lv.level,
                "kind": lv.kind,
                "sets": lv.count,
                "simulations": lv.info["simulations"],
                "axes": lv.info["axes"],
            }
            for lv in levels
        ],
        "refined": sum(lv.count for lv in levels if lv.level > 0),
        "grid_best": float(score.min()),
        "top": top_sets,
        "default": default,
        "improved_by_refinement": d_best < float(score.min()),
        "closes": closes,
        "unexplained": unexplained,
        "claims": {
            "smoothing raises every cell": {"holds": len(raised) == 12, "cells": len(raised)},
            "every smoothed value above 85 %": {"holds": len(above) == 12, "cells": len(above)},
        },
    }


# ------------------------------------------------------------------ reading a stored search
def is_search(info) -> bool:
    """Whether a stored study (a :class:`~auvtune.store.StudyInfo`) is a search of the
    paper's open assumptions."""
    return info.config.get("kind") == "explain"


@contextlib.contextmanager
def _reading(store):
    """``store`` to read from: itself, or the file at a path, closed after."""
    st = open_store(store, create=False)
    try:
        yield st
    finally:
        if st is not store:
            st.close()


def stored_searches(store, name: str | None = None) -> list:
    """The assumption searches of a store (the one called ``name``, if it is one)."""
    with _reading(store) as st:
        return [i for i in st.studies() if is_search(i) and (name is None or i.name == name)]


def ranked_sets(
    store, study: int, k: int, level: int | None = None, distinct: bool = True
) -> list[dict]:
    """The ``k`` sets of the stored search ``study`` (its id) nearest to the paper, of one
    level or of all, ascending by distance: level, index, distance, status and the
    assumptions by name. With ``distinct``, a set that several levels scored (a
    refinement's centre) is listed once, at its first level."""
    with _reading(store) as st:
        levels = 1 if level is not None or not distinct else len(st.levels(study))
        rows = st.top(study, k * levels, by="distance", level=level, table=TABLE)
    out, seen = [], set()
    for r in rows:
        if distinct and r["assumptions"] in seen:
            continue
        seen.add(r["assumptions"])
        out.append({**r, "assumptions": json.loads(r["assumptions"])})
    return out[:k]


def stored_sets(store, study: int, level: int | None = None):
    """Every set of the stored search ``study``, by level and index (as
    :func:`ranked_sets`)."""
    with _reading(store) as st:
        for r in st.trials(study, level, table=TABLE):
            yield {**r, "assumptions": json.loads(r["assumptions"])}


# ------------------------------------------------------------------ the report's section
def set_text(a: dict) -> str:
    """An assumption set in one line."""
    return (
        f"m {a['m']:g} kg, eta {a['eta_heading']:g} / {a['eta_diving']:g}, phi "
        f"{a['phi_heading']:g} / {a['phi_diving']:g}, "
        f"{a['duration']:g} s x {a['amplitude']:g}, x_d {a['desired']}, epsilon "
        f"{a['epsilon'] if isinstance(a['epsilon'], str) else format(a['epsilon'], 'g')}, "
        f"{a['model']}, {a['method']}"
    )


def explain_section(ex: dict, paper: dict, figdir) -> Section:
    """The search's results as a report section, with its figure (``explain_cells.png``)."""
    s = Section("Explaining Table 3: the paper's open assumptions searched")
    g = ex["grid"]
    s.paragraphs.append(
        "The paper does not state the mass, eta and phi, the test signals' duration and "
        "amplitude, the desired states, eq. (10)'s exclusion of small references, whether "
        "each loop ran alone or on the combined vehicle, or the integrator. Every combination "
        "of "
        + "; ".join(f"{k} {', '.join(str(x) for x in v)}" for k, v in g.items())
        + " (eta and phi chosen per sliding-mode loop) was scored by its distance to the "
        f"paper: the mean over {ex['terms']} terms (Table 3's 24 cells in points"
        + (
            f"; the {' and '.join(ex['table2_rows'])} row(s) of Table 2 as 100 |ours / paper "
            "- 1| at the paper's optima, the rows whose optimum this vehicle's design takes"
            if ex["table2_rows"]
            else "; no Table 2 row: this vehicle's design takes none of the paper's optima"
        )
        + f") of |ours - paper|. {ex['size']:,} sets of the grid"
        + (
            f" and {ex['refined']:,} of {len(ex['levels']) - 1} refinement level(s) (each "
            "bisecting the numeric assumptions around the best set so far)"
            if ex.get("refined")
            else ""
        )
        + f" were scored from {sum(lv['simulations'] for lv in ex['levels']):,} simulations "
        f"in {ex['seconds']:.0f} s (the figures of a subsystem depend on its own assumptions "
        "only, so each subsystem is simulated once per combination of those and the sets' "
        "scores are sums)."
        + (
            f" Every scored set is in `{ex['db']}` (study `{ex['study']}`, table "
            "`assumption_sets`: the set as JSON, its distance, and `partial` where a figure "
            "could not be computed and counts as a penalty)."
            if ex.get("db")
            else ""
        )
    )
    d0, d1 = ex["default"]["distance"], ex["top"][0]["distance"]
    m0, mv = (
        ex["default"]["assumptions"]["m"],
        ex.get("vehicle_m", ex["default"]["assumptions"]["m"]),
    )
    own = (
        "The reproduction's own set"
        if m0 == mv
        else f"The grid's reference set (the reproduction's readings, but m {m0:g} kg, not the "
        f"vehicle's {mv:g} kg)"
    )
    s.paragraphs.append(
        f"{own} ({set_text(ex['default']['assumptions'])}) is "
        f"{fmt(d0)} points from the paper on average; the best set "
        f"({set_text(ex['top'][0]['assumptions'])}) is {fmt(d1)}"
        + (
            f" (the grid's best: {fmt(ex['grid_best'])}; refinement moved the amounts "
            "between the grid's values)."
            if ex.get("improved_by_refinement")
            else "."
        )
    )
    levels = {lv["level"]: lv["kind"] for lv in ex.get("levels", [])}
    s.tables.append(
        (
            f"The {len(ex['top'])} sets closest to the paper",
            ["rank", "distance (points)", "assumptions", "found on"],
            [
                [
                    str(i + 1),
                    fmt(t["distance"], 3),
                    set_text(t["assumptions"]),
                    "the grid"
                    if levels.get(t.get("level"), "grid") == "grid"
                    else f"refinement level {t['level']}",
                ]
                for i, t in enumerate(ex["top"])
            ],
        )
    )
    s.tables.append(
        (
            "What each assumption does, on the grid: the best distance with it alone changed "
            "from the reproduction's set, and the best with every other free but it at the "
            "reproduction's value (how much the grid's best set needs it)",
            [
                "assumption",
                "best value alone",
                "distance alone",
                "closes (points)",
                "best without it",
                "needed (points)",
            ],
            [
                [
                    n,
                    str(c["best_value"]),
                    fmt(c["alone"]),
                    fmt(c["closed_points"]),
                    fmt(c["with_it_at_default"]),
                    fmt(c["needed_points"]),
                ]
                for n, c in ex["closes"].items()
            ],
        )
    )
    best, dflt, pt3 = ex["top"][0]["cells"], ex["default"]["cells"], paper["table3"]
    rows = [
        [a, b, c, f"{pt3[a][b][c]:.2f}", fmt(dflt[a][b][c]), fmt(best[a][b][c])]
        for a, b, c in CELLS
    ]
    s.tables.append(
        (
            "Table 3 cells: the paper, the reproduction's set and the best-explaining set (R_t %)",
            ["controller", "reference", "signal", "paper", "reproduction's set", "best set"],
            rows,
        )
    )
    s.tables.append(
        (
            f"Distance per cell of the {len(ex['top'])} closest sets: |ours - paper| in points "
            "(sets by rank; a cell not computed counts "
            f"{PENALTY:g})",
            ["controller", "reference", "signal", *(f"#{i + 1}" for i in range(len(ex["top"])))],
            [
                [a, b, c]
                + [
                    fmt(
                        PENALTY
                        if t["cells"][a][b][c] is None
                        else abs(t["cells"][a][b][c] - pt3[a][b][c])
                    )
                    for t in ex["top"]
                ]
                for a, b, c in CELLS
            ]
            + [
                ["Table 2", sub, "100 |ours / paper - 1|"]
                + [fmt(t["table2_terms"][sub]) for t in ex["top"]]
                for sub in ex["table2_rows"]
            ],
        )
    )
    path = plot_cells(
        [f"{a} {b} {c}" for a, b, c in CELLS],
        [
            (label, [t[a][b][c] for a, b, c in CELLS], colour)
            for label, t, colour in (
                ("paper", pt3, "k"),
                ("reproduction's set", dflt, "0.6"),
                ("best-explaining set", best, "C0"),
            )
        ],
        figdir / "explain_cells.png",
        ylabel="responsiveness R_t (%)",
        title="Table 3: the paper against the reproduction's and the best-explaining assumptions",
    )
    un = ex["unexplained"]
    s.paragraphs.append(
        (
            f"Still more than {UNEXPLAINED:g} points from the paper under the best set, so "
            "not explained by any assumption of the grid: "
            + ", ".join(f"{u['cell']} ({fmt(u['ours'])} against {u['paper']:.2f})" for u in un)
            + "."
        )
        if un
        else f"Every cell is within {UNEXPLAINED:g} points of the paper under the best set."
    )
    c = ex["claims"]
    s.paragraphs.append(
        "The paper's claims under the best set: smoothing raises every cell "
        f"{'HOLDS' if c['smoothing raises every cell']['holds'] else 'FAILS'} "
        f"({c['smoothing raises every cell']['cells']} of 12 raised); every smoothed value "
        f"above 85 % {'HOLDS' if c['every smoothed value above 85 %']['holds'] else 'FAILS'} "
        f"({c['every smoothed value above 85 %']['cells']} of 12)."
    )
    s.images.append(
        (
            "Table 3 cells: the paper (black), the reproduction's assumptions (grey) and the "
            "best-explaining ones (blue)",
            path,
        )
    )
    return s
