"""The paper's experiments and their sections of the report.

Table 2 (the brute-force tunings under every reading of the paper's error),
Table 3 (responsiveness, eq. 10, on the four test signals, raw and smoothed, on
the combined vehicle of Fig. 1 and on the subsystem models), Fig. 2, the
paper's averages, the sensitivity runs, the findings and the explanations.
Only the paper's values are typed in (``data/paper.toml``); every other number
comes from the run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import reference as refmod
from ..control import DEFAULT_ETA, DEFAULT_PHI, R_TRACK, Status, design_pi, design_smc
from ..engine import CombinedDesign, Settings, simulate_vehicle
from ..errors import ValidationError
from ..files import packaged_toml
from ..metrics import DEFAULT_EPSILON
from ..plots import DPI, Output
from ..search import StudyConfig, default_config, run_study
from ..simulation import param_names, simulate
from ..thrusters import default_model
from ..vehicle import Vehicle
from .experiment import experiment
from .figures import ERROR_UNITS, draw_figure2
from .render import Section, fmt, fmt_params

CHANNEL = {"surge": 0, "heading": 1, "diving": 2}
SIGNALS = refmod.TEST_SIGNALS
SUBSYSTEMS = ("surge", "heading", "diving")

#: ``progress(stage, fraction)``: what a long run reports as it goes.
ProgressFn = Callable[[str, float], None]


def paper_values() -> dict:
    """The paper's Table 2, Table 3 and averages (``data/paper.toml``)."""
    return packaged_toml("paper.toml")


# ------------------------------------------------------------------ Table 3
def _combined_design(v: Vehicle, params: dict, eta: float, phi: float) -> CombinedDesign:
    return CombinedDesign(
        design_pi(v, params["surge"][0], params["surge"][1]),
        design_smc(v, "heading", [params["heading"]]),
        design_smc(v, "diving", [params["diving"]]),
        eta,
        phi,
        eta,
        phi,
    )


def _cell(res, ch: int | None) -> dict:
    """Responsiveness, error and thrust figures of a one-candidate result."""

    def pick(a):
        a = np.asarray(a)
        return float(a[0] if a.ndim == 1 else a[0, ch])

    return {
        "R": pick(res.responsiveness),
        "normalised": pick(res.normalised_responsiveness),
        "excluded": int(pick(res.excluded_samples)),
        "iae": pick(res.iae),
        "sae": pick(res.sae),
        "status": res.status_names[0],
        "peak_thrust": float(np.max(res.thrust_peak[0])),
        "thrust_tv": float(np.sum(res.thrust_tv[0])),
        "thrust_int_sq": float(np.sum(res.thrust_integral_sq[0])),
    }


def table3(
    v: Vehicle,
    params: dict,
    *,
    model: str = "combined",
    desired: str = "paper",
    eta: float = DEFAULT_ETA,
    phi: float = DEFAULT_PHI,
    dt: float = 0.01,
    duration: float = refmod.TEST_DURATION,
    omega_o: float = 2.0,
    epsilon: float = DEFAULT_EPSILON,
) -> dict:
    """Responsiveness of the three controllers on Table 3's signals, raw and smoothed.

    Parameters
    ----------
    params : dict
        ``{"surge": (zeta_s, omega_ns), "heading": (h_h1..h_h3), "diving": (h_d1..h_d4)}``.
    model : {"combined", "subsystem"}
        ``combined``: the vehicle of Fig. 1 (allocation, all three controllers, the
        other channels commanded to zero); ``subsystem``: each loop on its own model.
    epsilon : float
        Eq. (10)'s exclusion threshold, a fraction of max |d|.

    Returns
    -------
    dict
        ``[subsystem][raw|smoothed][signal] -> figures`` (R in percent, eq. 10).
    """
    settings = Settings(dt=dt, desired=desired, epsilon=epsilon)
    out: dict = {}
    cd = _combined_design(v, params, eta, phi) if model == "combined" else None
    for sub in SUBSYSTEMS:
        out[sub] = {}
        for smooth in (False, True):
            row = {}
            for sig in SIGNALS:
                ref = refmod.make(
                    sig, sub, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o
                )
                if model == "combined":
                    res = simulate_vehicle(v, cd, **{sub: ref}, settings=settings)
                    row[sig] = _cell(res, CHANNEL[sub])
                else:
                    res = simulate(v, sub, params[sub], ref, eta=eta, phi=phi, settings=settings)
                    row[sig] = _cell(res, None)
            out[sub]["smoothed" if smooth else "raw"] = row
    return out


def averages(t3: dict, key: str = "R") -> dict:
    """The averages the paper quotes, computed from a Table 3."""

    def mean(vals):
        vals = [x for x in vals if x is not None and math.isfinite(x)]
        return float(np.mean(vals)) if vals else float("nan")

    out = {}
    for sub in t3:
        for kind in ("raw", "smoothed"):
            out[f"{kind}_{sub}"] = mean([t3[sub][kind][s][key] for s in SIGNALS])
    for kind in ("raw", "smoothed"):
        out[f"{kind}_overall"] = mean([t3[sub][kind][s][key] for sub in t3 for s in SIGNALS])
    return out


def paper_table3_mean(paper: dict, kind: str) -> float:
    """Mean of the paper's own Table 3 cells of one kind (``raw`` or ``smoothed``)."""
    t = paper["table3"]
    return float(np.mean([t[sub][kind][s] for sub in t for s in SIGNALS]))


# ------------------------------------------------------------------ Fig. 2
def figure2(
    v: Vehicle, params: dict, path: Path, *, eta=DEFAULT_ETA, phi=DEFAULT_PHI, dt: float = 0.01
) -> dict:
    """Heading response and thrusts for the raw and the smoothed schedule (Fig. 2).

    Draws the figure into ``path`` and returns the figures of both runs.
    """
    cd = _combined_design(v, params, eta, phi)
    runs, figs = [], {}
    for smooth in (False, True):
        ref = refmod.make("schedule", "heading", dt=dt, smooth=smooth)
        res = simulate_vehicle(v, cd, heading=ref, settings=Settings(dt=dt), record=1)
        label = f"heading, {'smoothed' if smooth else 'raw'} schedule, combined vehicle"
        runs.append((label, res.trajectory(0)))
        figs["smoothed" if smooth else "raw"] = _cell(res, CHANNEL["heading"])
    # a vehicle file's thrusters are simulated; ideal ones get a T200's limits for scale
    model = v.thrusters or default_model()
    draw_figure2(
        runs,
        params["heading"],
        path,
        limits=model.limits_for(v.n_thrusters),
        limits_label="thrust limits (applied)" if v.thrusters else "T200 limits (not applied)",
    )
    return figs


# ------------------------------------------------------------------ findings
def findings(t3: dict, paper: dict) -> list[dict]:
    """Which of the paper's claims hold here, decided from the numbers."""
    out = []
    cells = [(sub, s) for sub in t3 for s in SIGNALS]
    raised = [(sub, s) for sub, s in cells if t3[sub]["smoothed"][s]["R"] > t3[sub]["raw"][s]["R"]]

    def gone(sub, s):  # a run that diverged has no R to compare
        runs = [t3[sub][k][s] for k in ("raw", "smoothed")]
        return " (diverged)" if any(c.get("status", "ok") != "ok" for c in runs) else ""

    lower = [f"{sub}/{s}{gone(sub, s)}" for sub, s in cells if (sub, s) not in raised]
    out.append(
        {
            "claim": "Smoothing raises responsiveness in every cell",
            "holds": len(raised) == len(cells),
            "evidence": f"{len(raised)} of {len(cells)} cells raised"
            + (f"; not raised: {', '.join(lower)}" if lower else ""),
        }
    )
    sm = [(f"{sub}/{s}", t3[sub]["smoothed"][s]["R"]) for sub, s in cells]
    below = [
        f"{c} ({r:.1f} %)" if np.isfinite(r) else f"{c} (diverged)" for c, r in sm if not r > 85.0
    ]
    out.append(
        {
            "claim": "Every smoothed value is above 85 %",
            "holds": not below,
            "evidence": "all above 85 %" if not below else "below 85 %: " + ", ".join(below),
        }
    )
    av = averages(t3)
    best = {kind: max(t3, key=lambda sub: av[f"{kind}_{sub}"]) for kind in ("raw", "smoothed")}
    out.append(
        {
            "claim": "The PI (surge) is the most responsive controller",
            "holds": best["raw"] == "surge" and best["smoothed"] == "surge",
            "evidence": "; ".join(
                f"{kind}: mean R " + ", ".join(f"{sub} {av[f'{kind}_{sub}']:.2f} %" for sub in t3)
                for kind in ("raw", "smoothed")
            ),
        }
    )
    ratios_tv, ratios_pk = [], []
    for sub, s in cells:
        r, m = t3[sub]["raw"][s], t3[sub]["smoothed"][s]
        if r["thrust_tv"] > 0:
            ratios_tv.append(m["thrust_tv"] / r["thrust_tv"])
        if r["peak_thrust"] > 0:
            ratios_pk.append(m["peak_thrust"] / r["peak_thrust"])
    out.append(
        {
            "claim": "Under smoothed references the thrust changes more gradually",
            "holds": bool(ratios_tv) and max(ratios_tv) < 1.0,
            "evidence": (
                f"total variation smoothed/raw: median {np.median(ratios_tv):.3f}, "
                f"max {max(ratios_tv):.3f}; "
                f"peak |f| smoothed/raw: median {np.median(ratios_pk):.3f}, "
                f"max {max(ratios_pk):.3f} "
                f"over {len(ratios_tv)} cells"
            )
            if ratios_tv
            else "no thrust recorded",
        }
    )
    return out


# ------------------------------------------------------------------ sensitivity
def sensitivity(v: Vehicle, params: dict, *, dt: float = 0.01) -> dict:
    """How the assumptions the paper leaves open move the numbers.

    Varies one assumption at a time from the defaults: the mass m (not in the
    paper), the SMC switching gain eta (not in the paper), the sliding-mode loops'
    desired states (paper vs feasible), eq. (10)'s exclusion threshold epsilon (the
    paper's "near zero" has no number), and reports the Table 3 averages, the
    sinusoid cells (the ones epsilon moves most) and the Table 2 errors of the
    paper's surge and heading optima under both error readings.
    """
    out: dict = {"mass": {}, "eta": {}, "desired": {}, "epsilon": {}}
    tried = experiment().sensitivity
    for m in tried["m"]:
        vm = v.replace(m=m)
        t3 = table3(vm, params, model="combined", dt=dt)
        out["mass"][m] = {"averages": averages(t3), **_table2_errors(vm, params, dt=dt)}
    for eta in tried["eta"]:
        t3 = table3(v, params, model="combined", eta=eta, dt=dt)
        out["eta"][eta] = {"averages": averages(t3), **_table2_errors(v, params, eta=eta, dt=dt)}
    for mode in ("paper", "feasible"):
        t3 = table3(v, params, model="combined", desired=mode, dt=dt)
        out["desired"][mode] = {"averages": averages(t3)}
    for eps in tried["epsilon"]:
        t3 = table3(v, params, model="combined", epsilon=eps, dt=dt)
        out["epsilon"][eps] = {
            "averages": averages(t3),
            "sinusoid": {
                sub: {k: t3[sub][k]["sinusoid"]["R"] for k in ("raw", "smoothed")}
                for sub in SUBSYSTEMS
            },
        }
    return out


#: Eigenvalues of an optimum this many of its last accuracy's steps apart are said to be
#: the grid's nearest to a repeated one.
NEAR_REPEATED = 3


def _table2_errors(v: Vehicle, params: dict, *, eta=DEFAULT_ETA, dt=0.01) -> dict:
    out = {}
    for sub in SUBSYSTEMS:
        for smooth in (False, True):
            ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
            r = simulate(v, sub, params[sub], ref, eta=eta, settings=Settings(dt=dt))
            key = f"{sub}_{'smoothed' if smooth else 'raw'}"
            out[key] = {"sae": float(r.sae[0]), "iae": float(r.iae[0])}
    return {"table2_errors": out}


# ------------------------------------------------------------------ Table 2
READINGS = [(err, smooth) for smooth in (False, True) for err in ("sum", "integral")]


def reading_name(error: str, smooth: bool) -> str:
    """``bare sum, raw``: one reading of the paper's error (the sum or the integral, eq. 11)
    on the raw or the smoothed schedule."""
    return f"{'bare sum' if error == 'sum' else 'integral'}, {'smoothed' if smooth else 'raw'}"


#: What a quick run writes its figures as: a preview's figures are indicative only, and of
#: the time its 10 figures took, the SVG and the PDF were 46 %; a 100 dpi PNG (matplotlib's
#: default, legible on screen) takes a quarter less than a 200 dpi one.
QUICK_OUTPUT = Output(formats=("png",), dpi=100)


def study_config(sub: str, quick: bool = False, **over) -> StudyConfig:
    """Table 2's study of ``sub`` (:func:`auvtune.search.default_config` with ``over``).

    ``quick``: the coarser grid of ``data/reproduce.toml``'s ``[quick]``
    (:func:`~auvtune.report.experiment.experiment`; ``accuracy``: the grid's; ``refine_to``:
    where the refinement stops).
    """
    q = experiment().quick[sub] if quick else {}
    if "accuracy" in q:
        over["accuracy"] = q["accuracy"]
    cfg = default_config(sub, **over)
    if "refine_to" in q:
        cfg = cfg.replace(grid=dataclasses.replace(cfg.grid, accuracy=q["refine_to"]))
    return cfg


def _about(n: int) -> str:
    """A count too large to write out, to two digits: ``1.7e17``."""
    if n < 1e6:
        return f"{n:,}"
    mantissa, exponent = f"{n:.2g}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _same_params(a, b) -> bool:
    return (
        a is not None and len(a) == len(b) and bool(np.allclose(np.abs(a), np.abs(b), atol=1e-9))
    )


def table2(
    v: Vehicle,
    db: str | Path,
    *,
    quick: bool = False,
    eta: float = DEFAULT_ETA,
    phi: float = DEFAULT_PHI,
    dt: float = 0.01,
    progress: ProgressFn | None = None,
) -> dict:
    """Table 2's three brute-force tunings under the four readings of the error.

    Each (row, reading) is one study in ``db`` (every candidate stored). The
    diving row reaches Table 2's accuracy (0.00001) by refinement from the
    complete accuracy-1 grid; its levels are returned.

    Returns
    -------
    dict
        ``[subsystem]`` with ``readings`` (one entry per reading), and the
        reading that reproduces the paper's row (same optimum first, then the
        closest minimum) as ``reading``, ``params``, ``error``.
    """
    paper = paper_values()["table2"]
    out: dict = {}
    for sub in SUBSYSTEMS:
        readings = {}
        for err, smooth in READINGS:
            over = dict(error=err, smooth=smooth, vehicle=v, dt=dt)
            if sub != "surge":
                over.update(eta=eta, phi=phi)
            cfg = study_config(sub, quick, **over)
            name = (
                f"table2-{sub}-{err}-{'smoothed' if smooth else 'raw'}{'-quick' if quick else ''}"
            )
            label = reading_name(err, smooth)
            if progress:
                progress(f"Table 2 {sub}: {label}", 0.0)
            study = run_study(cfg, db, name, calibrate=False)
            b = study.best()
            c = study.counts()
            summ = study.summary()
            readings[label] = {
                "study": name,
                "params": None if b is None else [float(x) for x in b.params],
                "error": None if b is None else float(b.error),
                "sae": None if b is None else b.sae,
                "iae": None if b is None else b.iae,
                "candidates": c["candidates"],
                "excluded": c["excluded"],
                "failed": c["failed"],
                "diverged": c["diverged"],
                "edge": [] if b is None else study.edges(b),
                "levels": summ["levels"],
                "refinement": summ.get("refinement"),
                "accuracy": cfg.grid.accuracy,
            }
        pv = paper[sub]
        key = min(
            readings,
            key=lambda k: (
                0 if _same_params(readings[k]["params"], pv["params"]) else 1,
                abs(
                    (readings[k]["error"] if readings[k]["error"] is not None else 1e300)
                    - pv["error"]
                ),
            ),
        )
        row = {
            "readings": readings,
            "reading": key,
            "params": readings[key]["params"],
            "error": readings[key]["error"],
        }
        lv = readings[key]["levels"]
        if len(lv) > 1:
            by_acc: dict = {}
            for x in lv:
                by_acc.setdefault(x["accuracy"], []).append(x["count"])
            # the complete grid the paper's accuracy asks for, counted, not enumerated
            row["literal_sets"] = cfg.space(pv["accuracy"]).count
            row["note"] = (
                f"reached by refinement in {len(lv)} levels (complete grid at accuracy "
                f"{lv[0]['accuracy']:g}, then around the best cells; candidates per accuracy, "
                "re-centred searches counted in): "
                + ", ".join(f"{a:g}: {sum(c):,}" for a, c in by_acc.items())
                + f". The literal grid at accuracy {pv['accuracy']:g} has about "
                f"{_about(row['literal_sets'])} sets and is refused by the pre-flight check. "
                "The refinement is a local search: it "
                "finds the best of the fine grid near the coarse grid's best cells, not the "
                "best of the whole fine grid, which no run enumerates."
                + _other_refinements(readings, key)
            )
            rep = _repeated_eigenvalue(
                v, sub, readings[key]["params"], key, lv[-1]["accuracy"], eta=eta, phi=phi, dt=dt
            )
            if rep:
                row["repeated"] = rep
                row["note"] += (
                    f" Two of the optimum's eigenvalues, {rep['pair'][0]:.6g} and "
                    f"{rep['pair'][1]:.6g}, are {rep['steps']} "
                    f"step{'s' if rep['steps'] != 1 else ''} of the last accuracy apart, and "
                    "the grid holds sets of distinct values only. With the pair "
                    f"made one double eigenvalue at their mean, which the design allows, the "
                    f"error is {rep['error']:.10g} against {readings[key]['error']:.10g}: the "
                    "digits that tell the two apart are the grid's, not the optimum's."
                )
        # the exact discretisation holds for the linear heading model only
        linear = v.Y_vv == 0 and v.N_rr == 0
        if sub == "heading" and row["params"] is not None and linear:
            row["exact"] = _exact_vs_rk4(v, row["params"], key, eta=eta, phi=phi, dt=dt)
        out[sub] = row
    return out


def _other_refinements(readings: dict, key: str) -> str:
    """How the readings other than ``key`` refined: the same levels and candidates as
    ``key``'s, or their own (a smoothed reference changes the landscape the refinement
    follows)."""

    def size(r):
        return len(r["levels"]), sum(x["count"] for x in r["levels"])

    own = size(readings[key])
    groups: dict = {}
    for k, r in readings.items():
        if k != key and len(r["levels"]) > 1:
            groups.setdefault(size(r), []).append(k)
    if not groups:
        return ""
    parts = [
        f"{' and '.join(names)}: "
        + ("the same" if sig == own else f"{sig[0]} levels, {sig[1]:,} candidates")
        for sig, names in groups.items()
    ]
    return f" The other readings: {'; '.join(parts)}."


def _repeated_eigenvalue(v: Vehicle, sub, params, reading, step, *, eta, phi, dt):
    """The error of ``params`` with its closest pair of eigenvalues, when they are at most
    :data:`NEAR_REPEATED` grid steps apart, made one double eigenvalue; None otherwise."""
    if sub == "surge" or params is None:
        return None
    lam = sorted(float(x) for x in params)
    gaps = [(b - a, i) for i, (a, b) in enumerate(zip(lam, lam[1:]))]
    gap, i = min(gaps)
    if gap > NEAR_REPEATED * step * (1 + 1e-9) or lam[i] == 0.0 or lam[i + 1] == 0.0:
        return None
    mid = (lam[i] + lam[i + 1]) / 2
    merged = [mid if x in (lam[i], lam[i + 1]) else x for x in params]
    err, smooth = next((e, sm) for e, sm in READINGS if reading_name(e, sm) == reading)
    ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
    r = simulate(v, sub, merged, ref, eta=eta, phi=phi, settings=Settings(dt=dt))
    if r.status[0] != Status.OK:
        return None
    return {
        "pair": [lam[i + 1], lam[i]],
        "steps": int(round(gap / step)),
        "params": merged,
        "error": float(r.sae[0] if err == "sum" else r.iae[0]),
    }


def _exact_vs_rk4(v: Vehicle, params, reading: str, *, eta, phi, dt) -> dict:
    """The heading optimum's error under ``reading`` with RK4 (the tuning's) and with the
    exact discretisation of the linear heading model: how much integration error the
    figures carry."""
    err, smooth = next((e, sm) for e, sm in READINGS if reading_name(e, sm) == reading)
    ref = refmod.make("schedule", "heading", dt=dt, smooth=smooth)
    got = {}
    for method in ("rk4", "exact"):
        r = simulate(
            v, "heading", params, ref, eta=eta, phi=phi, settings=Settings(dt=dt, method=method)
        )
        got[method] = float(r.sae[0] if err == "sum" else r.iae[0])
    got["relative"] = abs(got["exact"] - got["rk4"]) / abs(got["exact"])
    return got


def paper_optimum_under_model(v: Vehicle, paper: dict, *, dt: float = 0.01) -> dict:
    """The paper's Table 2 optima simulated under our model, all four readings."""
    out = {}
    for sub in SUBSYSTEMS:
        p = paper["table2"][sub]["params"]
        row = {"params": p}
        n = len(param_names(sub, v))
        if len(p) != n:
            row["design"] = f"this vehicle's {sub} design places {n} eigenvalues, not {len(p)}"
            row.update({reading_name(err, smooth): None for err, smooth in READINGS})
            out[sub] = row
            continue
        forced = None
        if sub != "surge":
            d = design_smc(v, sub, [p])
            row["design"] = "ok" if d.status[0] == Status.OK else d.reason(0)
            if d.status[0] != Status.OK and d.reason_code[0] == R_TRACK:
                # what the refused design would do: the check set aside, the result flagged
                forced = design_smc(v, sub, [p], track_tol=0.0)
                if forced.status[0] != Status.OK:
                    forced = None
        for err, smooth in READINGS:
            ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
            r = simulate(v, sub, p, ref, settings=Settings(dt=dt))
            val = float(r.sae[0] if err == "sum" else r.iae[0])
            row[reading_name(err, smooth)] = val if r.status[0] == Status.OK else None
            if forced is not None:
                f = simulate(v, sub, p, ref, settings=Settings(dt=dt), design=forced)
                fv = float(f.sae[0] if err == "sum" else f.iae[0])
                row.setdefault("check_set_aside", {})[reading_name(err, smooth)] = (
                    fv if f.status[0] == Status.OK else None
                )
        out[sub] = row
    return out


# ------------------------------------------------------------------ causes
def table2_causes(v: Vehicle, t2: dict, po: dict, paper: dict, *, dt: float = 0.01) -> dict:
    """Why our error at the paper's Table 2 optimum is not the paper's: the values of the
    switching gain eta (heading, diving) and of the mass m (neither in the paper) at which
    it equals the paper's, each with the other at its default, under the reading that best
    reproduces the row (``t2[sub]["reading"]``); ``po``: the paper's optima under our model.

    Each is found by bisection between two neighbouring tried values (``data/reproduce.toml``'s
    ``[causes]``)
    the paper's error falls between, to 1e-4 relative: ``name`` holds the first such value
    (``None`` when there is none), ``name_all`` every one, as the error need not be
    monotonic in it. Rows whose paper optimum the design refuses are left out.
    """
    out = {}
    for sub in SUBSYSTEMS:
        key = t2[sub]["reading"]
        pv = paper["table2"][sub]
        if po[sub].get("design", "ok") != "ok" or po[sub].get(key) is None:
            continue
        row = {"params": pv["params"]}
        err, smooth = next((e, sm) for e, sm in READINGS if reading_name(e, sm) == key)
        ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)

        def error(name, x, sub=sub, err=err, ref=ref, row=row):
            try:
                veh = v.replace(m=x) if name == "m" else v
            except ValidationError:  # a mass that leaves an effective mass of 0
                return math.nan
            eta = x if name == "eta" else DEFAULT_ETA
            r = simulate(veh, sub, row["params"], ref, eta=eta, settings=Settings(dt=dt))
            if r.status[0] != Status.OK:
                return math.nan
            return float(r.sae[0] if err == "sum" else r.iae[0])

        found = {"reading": key, "ours": po[sub][key], "paper": pv["error"], "m_default": v.m}
        for name, xs in experiment().causes.items():
            if name == "eta" and sub == "surge":
                continue
            roots = []
            ys = [error(name, x) - pv["error"] for x in xs]
            for (a, ya), (b, yb) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
                if ya == 0 and roots and roots[-1] == a:
                    continue  # a tried value that is a root closes one bracket and opens the next
                if math.isfinite(ya) and math.isfinite(yb) and ya * yb <= 0:
                    converged = False
                    for _ in range(40):
                        mid = math.sqrt(a * b)  # geometric: the values span decades
                        ym = error(name, mid) - pv["error"]
                        if not math.isfinite(ym):
                            break  # a run diverged inside the bracket: no value to give
                        if ya * ym <= 0:
                            b, yb = mid, ym
                        else:
                            a, ya = mid, ym
                        if b / a - 1 < 1e-4:
                            converged = True
                            break
                    if converged:
                        roots.append(math.sqrt(a * b))
            # every crossing between the tried values (the error need not be monotonic)
            found[name] = roots[0] if roots else None
            found[f"{name}_all"] = roots
        out[sub] = found
    return out


def _tried(sub: str) -> str:
    """The open values :func:`table2_causes` tries for ``sub``, as text."""
    return "; ".join(
        f"{k} = " + ", ".join(f"{x:g}" for x in xs)
        for k, xs in experiment().causes.items()
        if k != "eta" or sub != "surge"
    )


# ------------------------------------------------------------------ explanations
def _diving_optimum(po: dict, p3, av: dict, paper_dive: str, reduced, m_w) -> str:
    """Why Table 3's diving row differs from the paper's: its optimum, on this vehicle."""
    if "diving" in reduced:
        return (
            f"**Diving optimum.** The paper's diving optimum {fmt_params(po['params'])}"
            " has four eigenvalues; on this vehicle Z reaches heave and depth only (Z_q = M_w = "
            "0: pitch is out of its reach), so the design places two and Table 3 uses this "
            f"run's optimum {fmt_params(p3)}. Mean diving R_t raw "
            f"{fmt(av['raw_diving'])} %, smoothed {fmt(av['smoothed_diving'])} %, against the "
            f"paper's {paper_dive}."
        )
    means = f"(mean raw {fmt(av['raw_diving'])} %, smoothed {fmt(av['smoothed_diving'])} %)"
    weak = m_w is not None and abs(m_w) <= WEAK_COUPLING
    coupling = (
        f"The diving pair is nearly uncontrollable from Z alone (M_w = {m_w:g}), which also "
        f"weighs on our diving responsiveness {means}, against the paper's {paper_dive}."
        if weak
        else f"Our diving responsiveness is {means[1:-1]}, against the paper's {paper_dive}."
    )
    if po.get("design", "ok") == "ok":
        return (
            f"**Diving optimum.** The paper's diving optimum {fmt_params(po['params'])} passes "
            "the design checks here. " + coupling
        )
    why = (
        "its near-zero eigenvalue leaves h almost orthogonal to the depth, so the controller "
        "would hardly see z_n. "
        if str(po.get("design", "")).startswith("degenerate h")
        else ""
    )
    return (
        f"**Diving optimum.** The paper's diving optimum {fmt_params(po['params'])} "
        f"is refused by the design checks here ({po.get('design')}): " + why + coupling
    )


#: A heave-to-pitch coupling M_w this small (N m s/m) leaves the pitch nearly out of Z's
#: reach: the report says so of the diving pair.
WEAK_COUPLING = 1e-3


def explanations(
    t3: dict,
    t2: dict,
    po: dict,
    sen: dict,
    paper: dict,
    params: dict | None = None,
    reduced: tuple[str, ...] = (),
    causes: dict | None = None,
    m_w: float | None = None,
    h_depth: tuple[float, float] | None = None,
) -> list[str]:
    """Trace the differences from the paper to modelling assumptions, citing this run's numbers.

    ``params``: Table 3's parameters (default: the paper's surge and heading optima);
    ``reduced``: the subsystems whose design on this vehicle places fewer eigenvalues than
    the paper's (:func:`auvtune.control.smc_model`), where the paper's couplings are absent;
    ``m_w``: the vehicle's heave-to-pitch coupling M_w (the paper's Table 1: 0.0001), through
    which alone Z reaches the pitch; ``h_depth``: |h_z|, the weight of the depth in Table 3's
    diving sliding surface, and the largest weight of its other states.
    """
    out = []
    comb = t3["combined"]
    av = averages(comb)
    p3 = params or {sub: paper["table2"][sub]["params"] for sub in SUBSYSTEMS}
    paper_dive = (
        f"({np.mean([paper['table3']['diving']['raw'][s] for s in SIGNALS]):.2f} / "
        f"{paper['averages']['smoothed_diving']:.2f} %)"
    )
    # 1. The diving optimum.
    out.append(_diving_optimum(po["diving"], p3["diving"], av, paper_dive, reduced, m_w))
    # 1b. Table 2's errors at the paper's own optima.
    for sub, c in (causes or {}).items():
        what = []
        if c.get("eta") is not None:
            etas = " or ".join(f"{x:.3g}" for x in c.get("eta_all") or [c["eta"]])
            what.append(f"eta = {etas} (with m = {c['m_default']:g} kg)")
        if c.get("m") is not None:
            other = f" (with eta = {DEFAULT_ETA:g})" if sub != "surge" else ""
            ms = " or ".join(f"{x:.3g}" for x in c.get("m_all") or [c["m"]])
            what.append(f"m = {ms} kg{other}")
        head = (
            f"**{sub.capitalize()} error at the paper's optimum.** Under the {c['reading']} "
            f"reading our error there is {fmt(c['ours'], 4)} against the paper's "
            f"{c['paper']:g}. "
        )
        if what:
            out.append(
                head
                + "What the paper leaves open moves it that far: it equals the paper's at "
                + " or at ".join(what)
                + f" (found by bisection between the values tried, {_tried(sub)}). "
                "So the values the paper leaves open can account for the difference; one "
                "number matched by one free value does not say which value the paper used."
            )
        else:
            out.append(
                head + "No value of eta or m in the range tried reaches the paper's: "
                "unexplained here."
            )
    # 2. Smoothing and eq. (10) near zero.
    sm_lower = [
        (sub, s)
        for sub in comb
        for s in SIGNALS
        if comb[sub]["smoothed"][s]["R"] <= comb[sub]["raw"][s]["R"]
    ]
    if sm_lower:
        norm_up = [
            c
            for c in sm_lower
            if comb[c[0]]["smoothed"][c[1]]["normalised"] > comb[c[0]]["raw"][c[1]]["normalised"]
        ]
        feas = t3.get("combined_feasible", {})
        feas_lower = [
            (a, b)
            for a, b in sm_lower
            if a in feas and feas[a]["smoothed"][b]["R"] <= feas[a]["raw"][b]["R"]
        ]
        part = (
            "the metric is a large part of the cause"
            if 2 * len(norm_up) >= len(sm_lower)
            else "the metric is only part of the cause: the loop itself tracks the smoothed "
            "schedule worse"
        )
        out.append(
            "**Smoothing and eq. (10).** Smoothing does not raise R_t in "
            f"{len(sm_lower)} cells ({', '.join(f'{a}/{b}' for a, b in sm_lower)}). The "
            "smoothed desired signal starts at 0 and grows slowly, so eq. (10) divides by small "
            "|d| on many early samples (see the table of left-out samples: the threshold only "
            "removes the smallest). But the normalised form, which weights samples by |d|, is "
            f"higher with smoothing in only {len(norm_up)} of these cells, so {part}"
            + (
                f". With the feasible desired states (below) smoothing still lowers R_t in "
                f"{len(feas_lower)} of them: what remains is the loop's response to the gentler "
                "schedule, not a target the model cannot follow."
                if feas
                else "."
            )
        )
    # 3. Desired states.
    fav = averages(t3["combined_feasible"])
    feas = t3["combined_feasible"]["heading"]
    gains = [
        feas[k][s]["R"] - comb["heading"][k][s]["R"]
        for k in ("raw", "smoothed")
        for s in ("ramp", "parabolic", "sinusoid")
    ]
    means = (
        f"surge {fmt(fav['smoothed_surge'])} %, heading {fmt(fav['smoothed_heading'])} %, diving "
        f"{fmt(fav['smoothed_diving'])} % (paper: {paper['averages']['smoothed_surge']:.2f}, "
        f"{paper['averages']['smoothed_heading']:.2f}, "
        f"{paper['averages']['smoothed_diving']:.2f} %)."
    )
    changes = f"{fmt(min(gains))} to {fmt(max(gains))} points"
    if "heading" in reduced and "diving" in reduced:
        out.append(
            "**Desired states.** On this vehicle sway and yaw, heave and pitch are decoupled "
            "(Y_r = N_v = Z_q = M_w = 0), so eqs. (7)-(8)'s targets (v_d = 0; q_d = theta_d = 0) "
            "are trajectories of the models: the 'feasible' desired state changes the heading "
            f"R_t on ramps, parabolas and sinusoids by {changes}, and the smoothed means become "
            + means
        )
    else:
        out.append(
            "**Desired states.** Eq. (7) implies v_d = 0, which the "
            "sway model cannot follow while r_d is not 0 (Y_r r couples yaw rate into sway), so "
            "ramps, parabolas and sinusoids keep a steady error; with the 'feasible' desired "
            f"state the heading R_t changes by {changes} on those signals. Eq. (8)'s diving "
            "target (z_dot_d, 0, 0, z_d) is not a trajectory of the model either (M_w w drives "
            "pitch), and "
            + (
                f"the sliding surface weighs depth with |h_z| = {h_depth[0]:.2g} against "
                f"{h_depth[1]:.2g} for the largest of the other states, so the small violation "
                "becomes a large depth error"
                if h_depth
                else "the violation shows as a depth error"
            )
            + ". With feasible desired states the smoothed means become "
            + means
        )
    # 4. eta and the mass.
    e = sen["eta"]
    ek = sorted(e)
    spread = {
        kind: max(e[k]["averages"][f"{kind}_overall"] for k in ek)
        - min(e[k]["averages"][f"{kind}_overall"] for k in ek)
        for kind in ("raw", "smoothed")
    }
    out.append(
        "**Switching gain eta (not in the paper).** Mean R_t over all controllers, "
        "raw / smoothed: "
        + ", ".join(
            f"{fmt(e[k]['averages']['raw_overall'])} / "
            f"{fmt(e[k]['averages']['smoothed_overall'])} % (eta = {k:g})"
            for k in ek
        )
        + f" (spread {fmt(spread['raw'])} / {fmt(spread['smoothed'])} points); the heading row's "
        f"Table 2 error at {fmt_params(p3['heading'])} (integral, raw schedule): "
        + ", ".join(f"{fmt(e[k]['table2_errors']['heading_raw']['iae'], 3)}" for k in ek)
        + ". eta / phi is the rate at which s returns to 0 after a jump of the reference, a pole "
        "the eigenvalue search does not move, so eta weighs on raw steps and on Table 2's "
        "raw-schedule errors. A smoothed reference starts at rest and the feed-forward "
        "h^T xdot_d keeps s at 0, so there eta hardly matters."
    )
    m = sen["mass"]
    mk = sorted(m)
    mass_spread = max(m[k]["averages"]["smoothed_overall"] for k in mk) - min(
        m[k]["averages"]["smoothed_overall"] for k in mk
    )
    out.append(
        "**Mass m (not in the paper).** Mean smoothed R_t: "
        + ", ".join(f"{fmt(m[k]['averages']['smoothed_overall'])} % (m = {k:g} kg)" for k in mk)
        + f"; surge {fmt_params(p3['surge'])} sae on the smoothed schedule: "
        + ", ".join(f"{fmt(m[k]['table2_errors']['surge_smoothed']['sae'], 3)}" for k in mk)
        + ". The PI loop keeps its closed-loop poles whatever m (eq. 6 contains m - X_udot); "
        "its zero -K_i / K_p = -omega_ns^2 (m - X_udot) / (2 zeta_s omega_ns (m - X_udot) - X_u) "
        "moves with m, and with it the surge error above"
        + (
            "; the sliding-mode loops are designed on linear models that contain m as well, "
            "so what m moves is what those models leave out (quadratic damping, the couplings "
            "of the 6-DOF vehicle, W = m g in the restoring moments)"
            if "heading" in reduced and "diving" in reduced
            else "; the SMC loops with the 'paper' desired states are not, because m enters "
            "the sway and heave models whose infeasible targets set the steady errors"
        )
        + f" (spread of mean smoothed R_t over these masses: {fmt(mass_spread)} points)."
    )
    return out


# ------------------------------------------------------------------ sections
def _setup_section(res: dict) -> Section:
    cfg = res["config"]
    s = Section("Set-up")
    s.paragraphs += [
        f"Vehicle **{cfg['vehicle']}**: {cfg['vehicle_description']}. Mass m = {cfg['m']} kg "
        f"({cfg['mass_assumption'].rstrip('.')}). Sample interval dt = {cfg['dt']} s, RK4, "
        "all initial conditions zero.",
        f"Sliding-mode switching gain eta = {cfg['eta']}, boundary layer phi = {cfg['phi']} "
        "(the paper gives no eta, and writes tanh(s): phi = 1). Responsiveness (eq. 10) "
        f"leaves out samples with |d| < {cfg['epsilon']} max|d| (the number left out is "
        "given); the normalised form 100 (1 - sum|d - a| / sum|d|) is given beside it.",
        "Test signals (Table 3): unit step, ramp t, parabola t^2/2 and sin t over "
        f"{cfg['test_duration']} s; smoothing filter zeta = 1, omega_o = 2. auvtune "
        + cfg["version"]
        + (" -- QUICK run: coarser grids, figures are indicative only." if cfg["quick"] else "."),
        (
            f"Every figure is in `figures/` as a {QUICK_OUTPUT.dpi} dpi PNG (embedded here); "
            f"a quick run writes no SVG or PDF, the full run a {DPI} dpi PNG with an SVG and "
            "a PDF of the same name."
            if cfg["quick"]
            else f"Every figure is in `figures/` as a {DPI} dpi PNG (embedded here), an SVG "
            "and a PDF of the same name."
        )
        + " Angles are in degrees in the figures and in the signals' descriptions; the "
        "errors and eq. (10) are computed in SI units, so an error is in the unit of the "
        "tracked quantity (m/s for surge, rad for heading, m for depth; times seconds for "
        "the integral), thrusts in N.",
        _settings_text(cfg),
    ]
    return s


def _settings_text(cfg: dict) -> str:
    """Where the run's own settings are, and which differed from auvtune's own when it ran."""
    text = (
        "What the run tried beside the paper (the quick grids, the values of the sensitivity "
        "runs and of the search for the causes, the effort weights, the tracking times, the "
        "grids on real thrusters)"
    )
    if "settings" not in cfg:
        return text + " was not recorded: this report is rendered under auvtune's own."
    text += " is in results.json's `config.settings`"
    changed = cfg.get("settings_changed", [])
    if not changed:
        return text + ": auvtune's own, unchanged."
    return text + ", changed from auvtune's own in " + ", ".join(changed) + "."


def _table2_counts(t2: dict, dt: float) -> str:
    """What the count columns of Table 2 say, with this run's numbers."""
    parts = [
        "**The counts.** *Candidates* were designed and simulated; *left out* are the "
        "eigenvalue sets of the grid without exactly one zero, which the sliding-mode design "
        "cannot use (docs/model.md) and which are therefore not enumerated (so a row can leave "
        "out more sets than it simulates); *design failed* were refused by the design checks; "
        "*diverged* left the engine's bound and have no error."
    ]
    for sub in SUBSYSTEMS:
        r = t2[sub]["readings"][t2[sub]["reading"]]
        n, d = r["candidates"], r.get("diverged", 0)
        if d:
            why = (
                "the continuous-time pole placement of eq. (6) is stable for every zeta_s > 0 "
                "and omega_ns > 0 (the grid's zeros put poles on the imaginary axis or at 0), "
                f"but with the zero-order hold and the forward-Euler integral at dt = {dt:g} s "
                "the loop of the large gains is not"
                if sub == "surge"
                else "their closed loops leave the engine's bound"
            )
            # the readings' counts can differ (the smoothed reference is gentler)
            by_count: dict[int, list[str]] = {}
            for name, x in t2[sub]["readings"].items():
                if x.get("diverged", 0) != d:
                    by_count.setdefault(x.get("diverged", 0), []).append(f"'{name}'")
            under = (
                f" under the '{t2[sub]['reading']}' reading ("
                + "; ".join(f"{x:,} under {' and '.join(ns)}" for x, ns in by_count.items())
                + ")"
                if by_count
                else ""
            )
            parts.append(
                f"{sub.capitalize()}: {d:,} of the {n:,} candidates ({100 * d / n:.0f} %) "
                f"diverge{under}: {why}."
            )
        if r["excluded"]:
            parts.append(
                f"{sub.capitalize()}: {r['excluded']:,} sets left out for {n:,} simulated."
            )
    return " ".join(parts)


def _readings_text(t2: dict, paper: dict) -> str:
    """What the chosen readings say together: whether one reading serves every row, and
    which matches stand on the edge of their range."""
    chosen = {sub: t2[sub]["reading"] for sub in SUBSYSTEMS}
    same = [sub for sub in SUBSYSTEMS if _same_params(t2[sub]["params"], paper[sub]["params"])]
    text = "**The readings.** " + (
        f"One reading, '{chosen['surge']}', is closest for every row."
        if len(set(chosen.values())) == 1
        else "No single reading is closest for every row: "
        + ", ".join(f"{sub} under '{k}'" for sub, k in chosen.items())
        + ". The paper presumably used one definition; the table above gives every row "
        "under all four. Its 'ours - paper' column takes the paper's number in each reading's "
        "unit (a bare sum or an integral), so it compares like with like in one reading only."
    )
    if same:
        edge = [sub for sub in same if t2[sub]["readings"][chosen[sub]].get("edge")]
        text += (
            " The same optimum as the paper's is found for "
            + ", ".join(
                sub + (" (on the edge of its range)" if sub in edge else "") for sub in same
            )
            + (
                ": a match on an edge says that the grid's fastest corner wins, more than that "
                "the models agree."
                if edge
                else "."
            )
        )
    else:
        text += " No row has the paper's optimum; the table gives the closest minimum."
    return text


def _table2_section(res: dict) -> Section:
    paper = res["paper"]
    t2 = res["table2"]
    s = Section("Table 2: brute-force tuning under the four readings of the paper's error")
    s.paragraphs.append(
        "The paper minimises a 'sum of absolute error' without saying whether it is the bare sum "
        "over the samples (sae) or the integral (iae = sae dt), nor whether it tuned on the raw "
        "or the smoothed schedule. Each row was tuned under all four readings; every candidate "
        "is in `results.db`. A candidate on the edge of its range is flagged (edge): the range "
        "was too small."
    )
    header = [
        "controller",
        "reading",
        "candidates",
        "left out",
        "design failed",
        "diverged",
        "our optimum",
        "our min error",
        "paper optimum",
        "paper error",
        "ours - paper",
        "same optimum?",
    ]
    rows = []
    for sub in SUBSYSTEMS:
        pv = paper["table2"][sub]
        for name, r in t2[sub]["readings"].items():
            rows.append(
                [
                    sub,
                    name,
                    f"{r['candidates']:,}",
                    f"{r['excluded']:,}",
                    f"{r['failed']:,}",
                    f"{r.get('diverged', 0):,}",
                    fmt_params(r["params"]) + (" (edge)" if r.get("edge") else ""),
                    fmt(r["error"], 4),
                    fmt_params(pv["params"]),
                    fmt(pv["error"], 2),
                    fmt(r["error"] - pv["error"], 3) if r["error"] is not None else "-",
                    "yes" if _same_params(r["params"], pv["params"]) else "no",
                ]
            )
    s.tables.append(("Table 2 reproduced: ours / paper's / difference", header, rows))
    s.paragraphs.append(_table2_counts(t2, res["config"]["dt"]))
    match_rows = []
    for sub in SUBSYSTEMS:
        key = t2[sub]["reading"]  # chosen by table2: same optimum first, then closest minimum
        best = t2[sub]["readings"][key]
        match_rows.append(
            [
                sub,
                key,
                fmt_params(best["params"]),
                fmt(best["error"], 4),
                fmt(paper["table2"][sub]["error"], 2),
                ERROR_UNITS[sub][0 if key.startswith("bare sum") else 1],
            ]
        )
    s.tables.append(
        (
            "Reading that best reproduces each row (same optimum first, then closest minimum)",
            ["controller", "reading", "optimum", "min error", "paper error", "unit"],
            match_rows,
        )
    )
    s.paragraphs.append(_readings_text(t2, paper["table2"]))
    for sub in SUBSYSTEMS:
        if t2[sub].get("note"):
            s.paragraphs.append(f"**{sub}**: {t2[sub]['note']}")
    ex = t2["heading"].get("exact")
    if ex:
        s.paragraphs.append(
            f"**Integration error.** The heading optimum's error ({t2['heading']['reading']}) "
            f"is {fmt(ex['rk4'], 6)} with RK4 at dt = {res['config']['dt']:g} s, as tuned, and "
            f"{fmt(ex['exact'], 6)} "
            "with the linear heading model discretised exactly (matrix exponential, the force "
            f"held over each sample): a relative difference of {ex['relative']:.1e}, far below "
            "the differences between candidates."
        )
    po = res["paper_optima"]
    rows = []
    for sub in SUBSYSTEMS:
        r = po[sub]
        rows.append(
            [sub, fmt_params(r["params"]), r.get("design", "ok")]
            + [fmt(r[reading_name(e, sm)], 4) for e, sm in READINGS]
        )
        if r.get("check_set_aside"):
            rows.append(
                [sub, fmt_params(r["params"]), "run anyway, the tracked-state check set aside"]
                + [fmt(r["check_set_aside"].get(reading_name(e, sm)), 4) for e, sm in READINGS]
            )
            raw = r["check_set_aside"].get("integral, raw")
            if raw is not None:
                s.paragraphs.append(
                    f"**The paper's {sub} optimum.** Its sliding surface hardly weighs the "
                    f"tracked state, so the design refuses it; run anyway, it reaches an "
                    f"integral error of {fmt(raw, 4)} on the raw schedule against the paper's "
                    f"{paper['table2'][sub]['error']:g}: under this model it does not give the "
                    "paper's result."
                )
    s.tables.append(
        (
            "The paper's optima evaluated under our model",
            ["controller", "paper optimum", "design"]
            + [reading_name(e, sm) for e, sm in READINGS],
            rows,
        )
    )
    return s


def _table3_section(res: dict) -> Section:
    paper = res["paper"]
    s = Section("Table 3: responsiveness on the test signals")
    p3 = res["table3_params"]
    s.paragraphs.append(
        "Evaluated on the **combined vehicle of Fig. 1**: thrust allocation pinv(T) and all three "
        "controllers active, the channels not under test commanded to zero. Parameters: surge "
        f"{fmt_params(p3['surge'])}, heading {fmt_params(p3['heading'])}, diving "
        f"{fmt_params(p3['diving'])} ({res['table3_params_note']})."
    )
    comb, alone = res["table3"]["combined"], res["table3"]["subsystem"]
    cells = [(sub, kind, x) for sub in SUBSYSTEMS for kind in ("raw", "smoothed") for x in SIGNALS]

    def r_of(t3, sub, kind, x, key="R"):
        c = t3[sub][kind][x]
        return c["status"] if c.get("status", "ok") != "ok" else fmt(c[key])

    rows = []
    for sub, kind, x in cells:
        pv = paper["table3"][sub][kind][x]
        ours = comb[sub][kind][x]
        ok = ours.get("status", "ok") == "ok" and math.isfinite(ours["R"])
        rows.append(
            [
                sub,
                kind,
                x,
                r_of(comb, sub, kind, x),
                r_of(comb, sub, kind, x, "normalised"),
                f"{pv:.2f}",
                fmt(ours["R"] - pv, 2) if ok else "n/a",
            ]
        )
    s.tables.append(
        (
            "Table 3 reproduced (combined vehicle)",
            [
                "controller",
                "reference",
                "signal",
                "ours R_t %",
                "ours normalised %",
                "paper R_t %",
                "ours - paper (points)",
            ],
            rows,
        )
    )
    negative = [f"{sub}/{kind}/{x}" for sub, kind, x in cells if comb[sub][kind][x]["R"] < 0]
    if negative:
        s.paragraphs.append(
            f"R_t below 0 ({', '.join(negative)}): eq. (10) averages |d - a| / |d| over the "
            "samples, and where |d| is small (just above the threshold) one sample's error "
            "can exceed the reference many times over; the normalised form, which weighs "
            "each sample by |d|, stays in 0..100 for a loop that tracks at all."
        )
    same = all(r_of(comb, *c) == r_of(alone, *c) for c in cells) and all(
        r_of(comb, *c, "normalised") == r_of(alone, *c, "normalised") for c in cells
    )
    if same:
        s.paragraphs.append(
            "On the subsystem models (each loop alone, same parameters) every R_t and its "
            "normalised form equal the combined vehicle's to the two decimals shown: with the "
            "other channels commanded to zero they do not disturb the loop under test here."
        )
    else:
        s.tables.append(
            (
                "Same parameters on the subsystem models (each loop alone)",
                ["controller", "reference", "signal", "R_t %", "normalised %", "combined R_t %"],
                [
                    [sub, kind, x]
                    + [r_of(alone, sub, kind, x), r_of(alone, sub, kind, x, "normalised")]
                    + [r_of(comb, sub, kind, x)]
                    for sub, kind, x in cells
                ],
            )
        )
    rows = []
    for sub in ("heading", "diving"):
        for kind in ("raw", "smoothed"):
            for x in SIGNALS:
                rows.append(
                    [sub, kind, x]
                    + [
                        r_of(comb, sub, kind, x),
                        r_of(res["table3"]["combined_feasible"], sub, kind, x),
                    ]
                )
    s.tables.append(
        (
            "SMC loops: R_t % with the 'paper' desired state of eqs. (7)-(8) and with the "
            "'feasible' one (heading: v_d from the sway model; diving: q_d, theta_d from the "
            "pitch model), combined vehicle",
            ["controller", "reference", "signal", "paper x_d", "feasible x_d"],
            rows,
        )
    )
    hdr = ["controllers"] + list(SIGNALS)
    ex_rows = []
    for kind in ("raw", "smoothed"):
        # the count depends on the signal; controllers whose counts agree share a row
        by_counts: dict[tuple, list[str]] = {}
        for sub in SUBSYSTEMS:
            c = tuple(res["table3"]["combined"][sub][kind][x]["excluded"] for x in SIGNALS)
            by_counts.setdefault(c, []).append(sub)
        for c, subs in by_counts.items():
            ex_rows.append([f"{', '.join(subs)} ({kind})"] + [f"{n:,}" for n in c])
    s.tables.append(
        (
            f"Samples left out of eq. (10) (|d| < epsilon max|d|), of "
            f"{res['config']['test_samples']}",
            hdr,
            ex_rows,
        )
    )
    return s


def _averages_section(res: dict) -> Section:
    paper = res["paper"]
    s = Section("The paper's averages")
    av = res["averages"]
    avn = averages(res["table3"]["combined"], "normalised")
    avf = averages(res["table3"]["combined_feasible"])
    pa = paper["averages"]
    rows = []
    for key, label, pv in (
        ("smoothed_surge", "surge, smoothed", pa["smoothed_surge"]),
        ("smoothed_heading", "heading, smoothed", pa["smoothed_heading"]),
        ("smoothed_diving", "diving, smoothed", pa["smoothed_diving"]),
        ("smoothed_overall", "overall, smoothed", pa["smoothed_overall"]),
        (
            "raw_overall",
            "overall, raw",
            f"{pa['raw_overall_abstract']:.2f} (abstract), {res['paper_raw_mean']:.2f} (mean "
            "of its Table 3)",
        ),
    ):
        pv = pv if isinstance(pv, str) else f"{pv:.2f}"
        rows.append([label, fmt(av[key]), fmt(avn[key]), fmt(avf[key]), pv])
    s.tables.append(
        (
            "Mean responsiveness (%), combined vehicle",
            [
                "average",
                "ours, R_t eq. (10)",
                "ours, normalised",
                "ours, R_t with feasible x_d (not the paper's design)",
                "paper",
            ],
            rows,
        )
    )
    s.paragraphs.append(
        f"The abstract's {pa['raw_overall_abstract']:.2f} % for non-smooth signals is not the "
        "mean of the paper's own Table 3 non-smooth cells, which is "
        f"{res['paper_raw_mean']:.2f} %."
    )
    return s


def _figure2_section(res: dict, path: Path) -> Section:
    s = Section("Fig. 2: heading response and thrusts, raw and smoothed")
    f2 = res["figure2"]
    s.paragraphs.append(
        "Table 2's heading schedule on the combined vehicle. Raw: peak |f| "
        f"{fmt(f2['raw']['peak_thrust'], 1)} N, total variation {fmt(f2['raw']['thrust_tv'], 1)} "
        f"N; smoothed: peak |f| {fmt(f2['smoothed']['peak_thrust'], 1)} N, total variation "
        f"{fmt(f2['smoothed']['thrust_tv'], 1)} N. Where the heading runs ahead of the "
        "smoothed desired signal at a transition, the cause is the paper's desired states, "
        "not a time shift: they hold v_d = 0, which the model cannot keep while it turns, "
        "and on the sliding surface s = 0 the heading is then psi_d - (h_v v + h_r (r - r_d)) "
        "/ h_psi, off psi_d while the vehicle sways (docs/model.md; the sensitivity runs' "
        "feasible x_d removes it)."
    )
    s.images.append(
        (
            "Heading response (top) and thrusts f1..f5 (bottom) for the raw and the smoothed "
            "schedule",
            path,
        )
    )
    return s


def _findings_section(res: dict) -> Section:
    s = Section("Findings: which of the paper's claims hold here")
    rows = [
        [f["claim"], "HOLDS" if f["holds"] else "FAILS", f["evidence"]] for f in res["findings"]
    ]
    s.tables.append(("", ["claim", "here", "evidence (from this run)"], rows))
    s.paragraphs += res.get("explanations", [])
    return s


def _sensitivity_section(res: dict) -> Section:
    sen = res["sensitivity"]
    p3 = res["table3_params"]
    s = Section("Sensitivity: what the open assumptions do")
    rows = []
    groups = (
        ("mass", "m (kg)"),
        ("eta", "eta"),
        ("desired", "heading and diving x_d"),
        ("epsilon", "eq. (10) epsilon"),
    )
    for group, label in groups:
        for val, d in sen.get(group, {}).items():
            a = d["averages"]
            e = d.get("table2_errors", {})
            rows.append(
                [
                    f"{label} = {val}",
                    fmt(a["raw_overall"]),
                    fmt(a["smoothed_overall"]),
                    fmt(a["smoothed_surge"]),
                    fmt(a["smoothed_heading"]),
                    fmt(a["smoothed_diving"]),
                    fmt(e.get("surge_smoothed", {}).get("sae"), 3) if e else "-",
                    fmt(e.get("heading_raw", {}).get("iae"), 3) if e else "-",
                ]
            )
    s.tables.append(
        (
            "One assumption varied at a time (combined vehicle, Table 3 parameters)",
            [
                "assumption",
                "mean R raw",
                "mean R smoothed",
                "surge sm.",
                "heading sm.",
                "diving sm.",
                f"surge {fmt_params(p3['surge'])} sae (smoothed sched.)",
                f"heading {fmt_params(p3['heading'])} iae (raw sched.)",
            ],
            rows,
        )
    )
    eps = {float(k): x for k, x in sen.get("epsilon", {}).items()}  # JSON's keys are text
    if len(eps) > 1:
        lo, hi = min(eps), max(eps)
        moves = "; ".join(
            f"{sub} {kind} from {fmt(eps[lo]['sinusoid'][sub][kind])} to "
            f"{fmt(eps[hi]['sinusoid'][sub][kind])}"
            for sub in SUBSYSTEMS
            for kind in ("raw", "smoothed")
        )
        s.paragraphs.append(
            "**Eq. (10)'s threshold.** The paper leaves out the samples where the desired "
            f"value is near zero without saying how near; this run takes epsilon = "
            f"{DEFAULT_EPSILON:g} of max |d|. The sinusoid cells depend on it most, as the sine "
            f"passes through zero twice a period. From epsilon = {lo:g} to {hi:g} the "
            f"sinusoid's R (%) goes: {moves}. Those cells, and every mean that includes "
            "them, say as much about the threshold as about the loop; the normalised form "
            "(Table 3) does not divide by small |d|."
        )
    return s


def paper_sections(res: dict, fig2: Path) -> list[Section]:
    """The report's sections on the paper's experiments, from the results of ``reproduce``.

    ``res["table3"]`` holds the detailed cells (:func:`table3`); ``fig2`` is the
    PNG of Fig. 2.
    """
    return [
        _setup_section(res),
        _table2_section(res),
        _table3_section(res),
        _averages_section(res),
        _figure2_section(res, fig2),
        _findings_section(res),
        _sensitivity_section(res),
    ]


def table1_section(t1: dict) -> Section:
    """Table 1 (system identification) section, from :func:`auvtune.sysid.reproduce_table1`."""
    s = Section(
        "Table 1: system identification on synthetic experiments (a check of the estimators)"
    )
    noise: dict = {}
    for r in t1.get("rows", []):  # each row's experiment measures its own outputs
        if isinstance(r.get("noise_std"), dict):
            noise.update(r["noise_std"])
    s.paragraphs.append(
        t1.get("description", "")
        + f" Excitation {t1.get('excitation')} at {t1.get('rate')} Hz, seed {t1.get('seed')}"
        + (
            ", sensor noise (std, SI units) "
            + ", ".join(
                f"{k} {v:.3g}"
                + (f" ({math.degrees(v):.2g} deg)" if k in ("phi", "theta", "psi") else "")
                for k, v in noise.items()
            )
            if noise
            else ""
        )
        + (f", {t1['duration']:g} s per experiment" if t1.get("duration") else "")
        + ". The fit is MATLAB compare's NRMSE, 100 (1 - ||y - y_hat|| / ||y - mean(y)||), "
        "averaged over the outputs. The data are made by the model the estimators fit, so "
        "this checks the estimators; the paper identified its vehicle from its own logs, and "
        "its fit % (in brackets) is a point of reference, not a number to match. Parameters "
        "the data cannot separate from a partner are held"
        + (
            " at the values that made the data (Table 1's final estimates), which favours the fit"
            if t1.get("hold") == "final"
            else ""
        )
        + " (see docs/sysid.md). The prediction-error estimator predicts one step from the "
        "measured state, which carries the sensor noise: its estimates are biased toward more "
        "damping and less inertia, and its intervals are not calibrated (docs/sysid.md), "
        "whatever its fit %."
    )
    rows = []
    for r in t1.get("rows", []):
        cells = []
        for meth in ("sim", "pem"):
            est, se = r["estimates"][meth], r["std_errors"][meth]
            cells.append(", ".join(f"{k} = {est[k]:.4g} +- {se[k]:.2g}" for k in est))
        held = {m: list(c.values()) for m, c in r["covered"].items()}
        rows.append(
            [
                r["motion"],
                ", ".join(f"{k} = {v:g}" for k, v in r["initial"].items()),
                f"{fmt(r['fit_mean']['sim'], 1)} ({fmt(r['paper_fit'].get('sim'), 1)})",
                f"{fmt(r['fit_mean']['nlgreyest'], 1)} "
                f"({fmt(r['paper_fit'].get('nlgreyest'), 1)})",
                f"{fmt(r['fit_mean']['pem'], 1)} ({fmt(r['paper_fit'].get('pem'), 1)})",
                *cells,
                ", ".join(f"{k} = {v:g}" for k, v in r["true"].items()),
                "; ".join(
                    f"{'nlgreyest' if m == 'sim' else m} {sum(h)} of {len(h)}"
                    for m, h in held.items()
                ),
                ", ".join(f"{k}" for k in r["held"]) or "-",
            ]
        )
    s.tables.append(
        (
            "Ours (paper's in brackets): fit % of the initial guess (sim), the simulation-error "
            "estimator (nlgreyest) and the prediction-error estimator (pem); each estimator's "
            "estimates +- standard error, and how many true values its 95 % intervals hold",
            [
                "motion",
                "initial guess",
                "sim",
                "nlgreyest",
                "pem",
                "nlgreyest estimates",
                "pem estimates",
                "truth (Table 1 final)",
                "true values in the 95 % intervals",
                "held",
            ],
            rows,
        )
    )
    return s
