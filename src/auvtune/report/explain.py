"""Which of the assumptions the paper leaves open explain its Table 3: a brute-force search.

The paper never states the mass, the sliding-mode gains eta and phi, the test signals'
duration and amplitude, eq. (10)'s treatment of small references, whether each loop ran
alone or on the combined vehicle, or the integrator. :func:`explain` tries every
combination of the values in ``data/explain.toml`` and scores each by its distance to the
paper: the mean, over Table 3's 24 cells and the Table 2 rows whose optimum the vehicle's
design takes, of |ours - paper| in points (a Table 2 error as 100 |ours / paper - 1|).

The score separates by subsystem: surge's cells do not depend on eta, heading's not on the
diving loop's eta (on the combined vehicle the loops not under test run with eta = phi = 1;
commanded to zero they hardly act, so there the separation is an approximation). Each
subsystem is simulated once per combination of what it depends on (its eta and phi values
as one batch), eq. (10) is applied to the recorded runs for every epsilon, and the joint
scores are sums of the parts, so the whole product is scored without simulating it.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import sqlite3
import time

import numpy as np

from .. import reference as refmod
from ..control import design_pi, design_smc
from ..engine import CombinedDesign, Settings, simulate_vehicle
from ..errors import ValidationError
from ..files import packaged_toml
from ..metrics import responsiveness
from ..plots import plot_cells
from ..simulation import param_names, simulate
from ..validation import ListOf, Options, Real, String, Table, check_fields
from ..vehicle import Vehicle
from .paper import READINGS, SIGNALS, SUBSYSTEMS, ProgressFn, paper_values, reading_name
from .render import Section, fmt

#: The order of the assumptions in every array and table of the search.
NAMES = (
    "m",
    "eta_heading",
    "eta_diving",
    "phi",
    "duration",
    "amplitude",
    "desired",
    "epsilon",
    "model",
    "method",
)
#: What each subsystem's figures depend on (the others leave them unchanged).
_SMC_DEPENDS = ("phi", "duration", "amplitude", "desired", "epsilon", "model", "method")
DEPENDS = {
    "surge": ("m", "duration", "amplitude", "epsilon", "model", "method"),
    "heading": ("m", "eta_heading", *_SMC_DEPENDS),
    "diving": ("m", "eta_diving", *_SMC_DEPENDS),
}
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

_POSITIVE = ListOf(Real(lo=0.0, closed="neither"), nonempty=True, unique=True)
GRID_FIELDS = {
    "m": _POSITIVE,
    "eta": ListOf(Real(lo=0.0), nonempty=True, unique=True),
    "phi": _POSITIVE,
    "duration": ListOf(Real(lo=0.5, hi=600.0), nonempty=True, unique=True),
    "amplitude": _POSITIVE,
    "desired": ListOf(Options("paper", "feasible"), nonempty=True, unique=True),
    "epsilon": ListOf(Real(lo=0.0, hi=0.5), nonempty=True, unique=True),
    "model": ListOf(Options("subsystem", "combined"), nonempty=True, unique=True),
    "method": ListOf(Options("rk4", "euler"), nonempty=True, unique=True),
}


def load_grid(data: dict | None = None) -> tuple[dict, dict]:
    """The assumptions' values and the reproduction's defaults (``data/explain.toml``
    unless ``data`` gives the same tables), validated; each default among its values."""
    data = packaged_toml("explain.toml") if data is None else data
    top = check_fields(
        data, {"assumptions": Table(), "defaults": Table()}, required=("assumptions", "defaults")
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
    grid = {k: list(v) for k, v in grid.items()}
    for k, v in defaults.items():
        if v not in grid[k]:
            raise ValidationError(
                f"defaults.{k} = {v!r}: expected one of assumptions.{k} {grid[k]}"
            )
    return grid, dict(defaults)


def _axes(grid: dict) -> dict[str, list]:
    """The search's axes in :data:`NAMES` order (eta twice: one per SMC loop)."""
    return {
        "m": grid["m"],
        "eta_heading": grid["eta"],
        "eta_diving": grid["eta"],
        "phi": grid["phi"],
        "duration": grid["duration"],
        "amplitude": grid["amplitude"],
        "desired": grid["desired"],
        "epsilon": grid["epsilon"],
        "model": grid["model"],
        "method": grid["method"],
    }


def table2_rows(vehicle: Vehicle | None) -> tuple[str, ...]:
    """The Table 2 rows that enter the score on ``vehicle``: those whose printed optimum this
    vehicle's design takes (its count of parameters; the design checks)."""
    if vehicle is None:
        return tuple(TABLE2_READINGS)
    out = []
    for sub in TABLE2_READINGS:
        p = paper_values()["table2"][sub]["params"]
        if len(p) != len(param_names(sub, vehicle)):
            continue
        if sub != "surge" and design_smc(vehicle, sub, [p]).status[0] != 0:
            continue
        out.append(sub)
    return tuple(out)


def explain_plan(grid: dict | None = None, vehicle: Vehicle | None = None) -> dict:
    """The search's size before it runs: assumption sets scored and simulations run."""
    values, _ = load_grid(grid)
    axes = _axes(values)
    n = {k: len(v) for k, v in axes.items()}
    size = math.prod(n.values())
    outer = n["m"] * n["duration"] * n["amplitude"] * n["model"] * n["method"]
    smc = n["desired"] * n["phi"] * 8
    sims = outer * 8 + outer * smc * (n["eta_heading"] + n["eta_diving"])
    # Table 2's rows at the paper's optima (on the subsystem model): once per (m, method)
    per = {"surge": 1, "heading": n["desired"] * n["eta_heading"] * n["phi"]}
    sims += n["m"] * n["method"] * sum(per[sub] for sub in table2_rows(vehicle))
    return {"size": size, "simulations": sims}


def _write_sets(path, score: np.ndarray, axes: dict, order: list[str]) -> None:
    """Every scored set into ``path``'s table ``assumption_sets``, best first (replaced if
    there: a search is one table)."""
    flat = score.ravel()
    rank = np.argsort(flat, kind="stable")
    ix = np.unravel_index(rank, score.shape)
    cols = {n: np.asarray(axes[n], dtype=object)[ix[k]] for k, n in enumerate(order)}
    rows = ((r + 1, float(flat[i]), *(cols[n][r] for n in order)) for r, i in enumerate(rank))
    with contextlib.closing(sqlite3.connect(path)) as con, con:
        con.execute("DROP TABLE IF EXISTS assumption_sets")
        con.execute(
            "CREATE TABLE assumption_sets (rank INTEGER PRIMARY KEY, distance REAL, "
            + ", ".join(f"{n} {'TEXT' if isinstance(axes[n][0], str) else 'REAL'}" for n in order)
            + ")"
        )
        con.executemany(
            f"INSERT INTO assumption_sets VALUES ({', '.join('?' * (2 + len(order)))})", rows
        )


def _reference(sig: str, smooth: bool, duration: float, amplitude: float, dt: float):
    ref = refmod.test_signal(sig, duration, dt, amplitude=amplitude)
    return refmod.smoothed(ref) if smooth else ref


def _pairs(axes: dict, sub: str) -> tuple[np.ndarray, np.ndarray]:
    """The eta and phi of a subsystem's batch: every pair of its loop's eta values and the
    phi values, phi fastest (surge: one candidate, no eta or phi)."""
    if sub == "surge":
        return np.ones(1), np.ones(1)
    pairs = list(itertools.product(axes[f"eta_{sub}"], axes["phi"]))
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def _pair_index(sub: str, j: int, nphi: int) -> dict:
    """The axes' indices of candidate ``j`` of a :func:`_pairs` batch."""
    return {} if sub == "surge" else {f"eta_{sub}": j // nphi, "phi": j % nphi}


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


def _table2_terms(vehicle, axes: dict, shape: dict, rows2, target: dict, dt: float):
    """Table 2's rows at the paper's optima on the subsystem models, for every mass, method
    and (SMC) desired state, eta and phi; the same for every test signal, exclusion rule and
    model of a set, so broadcast over those. Returns the terms (100 |ours / paper - 1|,
    :data:`PENALTY` where not computed), the errors and the simulations run."""
    printed = paper_values()["table2"]
    terms = {sub: np.full([shape[a] for a in DEPENDS[sub]], PENALTY) for sub in rows2}
    errors = {sub: np.full([shape[a] for a in DEPENDS[sub]], np.nan) for sub in rows2}
    n_sims = 0
    for sub in rows2:
        err, smooth = next(
            (e, sm) for e, sm in READINGS if reading_name(e, sm) == TABLE2_READINGS[sub]
        )
        ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
        want = float(target["table2"][sub]["error"])
        eta, phi = _pairs(axes, sub)
        rows = np.repeat([printed[sub]["params"]], len(eta), axis=0)
        kw = {} if sub == "surge" else {"eta": eta, "phi": phi}
        desireds = [None] if sub == "surge" else range(shape["desired"])
        for im, imeth, ides in itertools.product(
            range(shape["m"]), range(shape["method"]), desireds
        ):
            try:
                vm = vehicle.replace(m=axes["m"][im])
            except ValidationError:  # no such vehicle: its terms stay the penalty
                continue
            desired = axes["desired"][ides] if ides is not None else "paper"
            settings = Settings(dt=dt, method=axes["method"][imeth], desired=desired)
            res = simulate(vm, sub, rows, ref, settings=settings, **kw)
            n_sims += len(eta)
            got = res.sae if err == "sum" else res.iae
            for j in range(len(eta)):
                idx = {"m": im, "method": imeth, **_pair_index(sub, j, shape["phi"])}
                if ides is not None:
                    idx["desired"] = ides
                sel = tuple(idx[a] if a in idx else slice(None) for a in DEPENDS[sub])
                ok = res.status[j] == 0 and math.isfinite(float(got[j]))
                terms[sub][sel] = 100.0 * abs(float(got[j]) / want - 1.0) if ok else PENALTY
                errors[sub][sel] = float(got[j])
    return terms, errors, n_sims


def _r(run, eps: float) -> float:
    if run is None:
        return math.nan
    r, _ = responsiveness(run[0], run[1], eps)
    return r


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
        ``{"assumptions": ..., "defaults": ...}`` as ``data/explain.toml``.
    top : int
        How many of the best sets to return.
    db : path, optional
        An SQLite file to write every scored set to (table ``assumption_sets``: rank,
        distance, the assumptions; ascending by distance).

    Returns
    -------
    dict
        ``size`` (sets scored), ``simulations``, ``seconds``; ``top``: the best sets with
        their distance, their 24 cells and Table 2 errors; ``default``: the same for the
        reproduction's own set; ``closes``: per assumption, the best distance with it free
        and the rest at the defaults, and with it at its default and the rest free;
        ``unexplained``: the cells still more than :data:`UNEXPLAINED` points off under the
        best set; ``claims``: the paper's claims under the best set.
    """
    say = progress or (lambda stage, frac: None)
    values, defaults = load_grid(grid)
    axes = _axes(values)
    paper = target or paper_values()
    t0 = time.perf_counter()
    shape = {k: len(v) for k, v in axes.items()}
    n_sims = 0
    # per subsystem: cells (its own axes..., 2 kinds x 4 signals) and its Table 2 term
    cells = {sub: np.full([shape[a] for a in DEPENDS[sub]] + [8], np.nan) for sub in SUBSYSTEMS}
    rows2 = table2_rows(vehicle)
    t2, t2err, n_sims = _table2_terms(vehicle, axes, shape, rows2, paper, dt)
    outer = list(
        itertools.product(
            range(shape["m"]),
            range(shape["duration"]),
            range(shape["amplitude"]),
            range(shape["model"]),
            range(shape["method"]),
        )
    )
    plan = explain_plan(grid, vehicle)
    shown = -1
    for step, (im, idur, iamp, imod, imeth) in enumerate(outer):
        tenth = 10 * step // len(outer)
        if tenth != shown:  # a stage line per tenth, with the time left at the rate so far
            shown = tenth
            el = time.perf_counter() - t0
            left = f", about {el / step * (len(outer) - step):.0f} s left" if step else ""
            say(
                f"explain: {plan['size']:,} assumption sets, {plan['simulations']:,} "
                f"simulations: {10 * tenth} %{left}",
                step / len(outer),
            )
        try:
            vm = vehicle.replace(m=axes["m"][im])
        except ValidationError:  # a mass that leaves an effective mass of 0: no such vehicle
            continue
        model, method = axes["model"][imod], axes["method"][imeth]
        base = {"m": im, "duration": idur, "amplitude": iamp, "model": imod, "method": imeth}
        for sub in SUBSYSTEMS:
            eta, phi = _pairs(axes, sub)
            for ides in range(shape["desired"]) if sub != "surge" else [None]:
                desired = axes["desired"][ides] if ides is not None else "paper"
                for c, (smooth, sig) in enumerate(itertools.product((False, True), SIGNALS)):
                    ref = _reference(
                        sig, smooth, axes["duration"][idur], axes["amplitude"][iamp], dt
                    )
                    runs = _runs(vm, sub, params, ref, eta, phi, desired, model, method, dt)
                    n_sims += len(runs)
                    for j, run in enumerate(runs):
                        idx = {**base, **_pair_index(sub, j, shape["phi"])}
                        if ides is not None:
                            idx["desired"] = ides
                        for ieps, eps in enumerate(axes["epsilon"]):
                            idx["epsilon"] = ieps
                            key = tuple(idx[a] for a in DEPENDS[sub])
                            cells[sub][key + (c,)] = _r(run, eps)
    say(f"explain: {plan['size']:,} assumption sets: 100 %", 1.0)
    pv = np.array([paper["table3"][a][b][c] for a, b, c in CELLS]).reshape(len(SUBSYSTEMS), 8)
    # the joint score over the whole product, by broadcasting each part onto NAMES' axes
    order = list(NAMES)

    def spread(a, deps):
        extra = a.ndim - len(deps)
        perm = [deps.index(n) for n in order if n in deps]
        a = np.transpose(a, perm + list(range(len(deps), len(deps) + extra)))
        kept = [n for n in order if n in deps]
        full = [shape[n] if n in kept else 1 for n in order]
        return a.reshape(full + list(a.shape[len(deps) :]))

    dist_cells = {}
    total = 0.0
    for i, sub in enumerate(SUBSYSTEMS):
        d = np.abs(cells[sub] - pv[i])
        d = np.where(np.isfinite(d), d, PENALTY)
        dist_cells[sub] = spread(d, DEPENDS[sub])
        total = total + dist_cells[sub].sum(axis=-1)
    for sub in rows2:
        total = total + spread(t2[sub], DEPENDS[sub])
    terms = 24 + len(rows2)
    score = total / terms
    size = int(score.size)
    flat = score.ravel()
    best = np.argsort(flat, kind="stable")[:top]

    def describe_set(flat_index):
        ix = np.unravel_index(flat_index, score.shape)
        sel = dict(zip(order, ix))
        out = {
            "assumptions": {n: axes[n][sel[n]] for n in order},
            "distance": float(flat[flat_index]),
            "cells": {},
            "table2_terms": {},
        }
        for sub in SUBSYSTEMS:
            vals = cells[sub][tuple(sel[a] for a in DEPENDS[sub])]
            out["cells"][sub] = {
                kind: {
                    sig: float(x) if math.isfinite(x) else None
                    for sig, x in zip(SIGNALS, vals[4 * k : 4 * k + 4])
                }
                for k, kind in enumerate(("raw", "smoothed"))
            }
        out["table2"] = {}
        for sub in rows2:
            key = tuple(sel[a] for a in DEPENDS[sub])
            out["table2_terms"][sub] = float(t2[sub][key])
            err = float(t2err[sub][key])
            out["table2"][sub] = {
                "reading": TABLE2_READINGS[sub],
                "error": err if math.isfinite(err) else None,
            }
        return out

    dflt = {**defaults, "eta_heading": defaults["eta"], "eta_diving": defaults["eta"]}
    dix = tuple(axes[n].index(dflt[n]) for n in order)
    d_default = float(score[dix])
    closes = {}
    for a, n in enumerate(order):
        sl = tuple(slice(None) if k == a else dix[k] for k in range(len(order)))
        one = score[sl]
        fixed = np.take(score, dix[a], axis=a)
        closes[n] = {
            "best_value": axes[n][int(np.argmin(one))],
            "alone": float(one.min()),
            "closed_points": d_default - float(one.min()),
            "with_it_at_default": float(fixed.min()),
            "needed_points": float(fixed.min()) - float(flat[best[0]]),
        }
    if db is not None:
        _write_sets(db, score, axes, order)
    top_sets = [describe_set(i) for i in best]
    b = top_sets[0]
    unexplained = []
    for sub, k, s in CELLS:
        ours, theirs = b["cells"][sub][k][s], paper["table3"][sub][k][s]
        if ours is None or abs(ours - theirs) > UNEXPLAINED:
            unexplained.append({"cell": f"{sub}/{k}/{s}", "ours": ours, "paper": theirs})
    raised = [
        (sub, s)
        for sub in SUBSYSTEMS
        for s in SIGNALS
        if b["cells"][sub]["smoothed"][s] is not None
        and b["cells"][sub]["raw"][s] is not None
        and b["cells"][sub]["smoothed"][s] > b["cells"][sub]["raw"][s]
    ]
    above = [
        (sub, s)
        for sub in SUBSYSTEMS
        for s in SIGNALS
        if (b["cells"][sub]["smoothed"][s] or -math.inf) > 85.0
    ]
    return {
        "grid": values,
        "vehicle_m": float(vehicle.m),
        "defaults": defaults,
        "size": size,
        "simulations": n_sims,
        "seconds": time.perf_counter() - t0,
        "terms": terms,
        "table2_rows": list(rows2),
        "top": top_sets,
        "default": describe_set(int(np.ravel_multi_index(dix, score.shape))),
        "closes": closes,
        "unexplained": unexplained,
        "claims": {
            "smoothing raises every cell": {"holds": len(raised) == 12, "cells": len(raised)},
            "every smoothed value above 85 %": {"holds": len(above) == 12, "cells": len(above)},
        },
    }


# ------------------------------------------------------------------ the report's section
def _set_text(a: dict) -> str:
    return (
        f"m {a['m']:g} kg, eta {a['eta_heading']:g} / {a['eta_diving']:g}, phi {a['phi']:g}, "
        f"{a['duration']:g} s x {a['amplitude']:g}, x_d {a['desired']}, epsilon "
        f"{a['epsilon']:g}, {a['model']}, {a['method']}"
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
        + " (eta chosen per sliding-mode loop) was scored by its distance to the paper: the "
        f"mean over {ex['terms']} terms (Table 3's 24 cells in points"
        + (
            f"; the {' and '.join(ex['table2_rows'])} row(s) of Table 2 as 100 |ours / paper "
            "- 1| at the paper's optima, the rows whose optimum this vehicle's design takes"
            if ex["table2_rows"]
            else "; no Table 2 row: this vehicle's design takes none of the paper's optima"
        )
        + f") of |ours - paper|. {ex['size']:,} sets were "
        f"scored from {ex['simulations']:,} simulations in {ex['seconds']:.0f} s (the figures "
        "of a subsystem depend on its own assumptions only, so each subsystem is simulated "
        "once per combination of those and the sets' scores are sums)."
        + (
            f" Every scored set is in `{ex['db']}` (table `assumption_sets`)."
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
        f"{own} ({_set_text(ex['default']['assumptions'])}) is "
        f"{fmt(d0)} points from the paper on average; the best set "
        f"({_set_text(ex['top'][0]['assumptions'])}) is {fmt(d1)}."
    )
    s.tables.append(
        (
            f"The {len(ex['top'])} sets closest to the paper",
            ["rank", "distance (points)", "assumptions"],
            [
                [str(i + 1), fmt(t["distance"], 3), _set_text(t["assumptions"])]
                for i, t in enumerate(ex["top"])
            ],
        )
    )
    s.tables.append(
        (
            "What each assumption does: the best distance with it alone changed from the "
            "reproduction's set, and the best with every other free but it at the "
            "reproduction's value (how much the best set needs it)",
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
