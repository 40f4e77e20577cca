"""Beyond the paper: controllers that know the thrusters, against the paper's, on T200s.

:func:`controllers_study` compares, per subsystem over the robust section's scenarios
on T200 thrusters, the paper's controller at the paper's optimum and at its robust optimum
with each new controller at its own robust optimum: the PI with anti-windup for surge
(from the robust section's runs), the lag-aware sliding mode for heading and diving (its
own robust searches here), and the lag-aware design with the switching term bounded by the
thrust. :func:`controllers_section` writes the report's section.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..control import Status
from ..engine import design_force
from ..plots import plot_response
from ..scenarios import RobustSpec, load_scenarios
from ..search import Evaluator, describe_grid, run_scenarios, run_study
from ..simulation import design_candidates, simulate
from ..vehicle import Vehicle
from .experiment import experiment
from .figures import ERROR_UNITS
from .paper import reading_name, study_config
from .render import Section, fmt, fmt_amount
from .robust import (
    AW_KINDS,
    ROBUST_SHOWN_SCENARIO,
    SHOWN_WHY,
    _candidate_rows,
    _edges_text,
    row_params,
)

#: The unit of the force each subsystem's thrust limit is given in (Z for diving).
FORCE_UNITS = {"surge": "N", "heading": "N m", "diving": "N"}

#: Row labels, by role.
LABELS = {
    "paper": "paper's controller at the paper's optimum (Table 2)",
    "nominal": "paper's controller at this run's Table 2 optimum",
    "robust": "paper's controller at its robust optimum",
    "lag_paper": "lag-aware at the paper's optimum, with -1/T added",
    "lag_nominal": "lag-aware at this run's Table 2 optimum, with -1/T added",
    "lag": "lag-aware at its robust optimum",
    "lag_bounded": "lag-aware at its robust optimum, switching bounded by the thrust",
}


#: The tracked state of each subsystem's response figure.
TRACKED_NAME = {"surge": "u", "heading": "psi", "diving": "z_n"}


def label(role: str) -> str:
    if role in LABELS:
        return LABELS[role]
    kind = role.removeprefix("aw_")
    return f"PI with {kind} anti-windup at its robust optimum"


def _rows(cfg, cands: dict, names: list) -> dict:
    """``cands`` (role -> parameters) over ``cfg``'s scenarios; no ideal-vehicle column (a
    lag-aware design is made for the thrusters)."""
    P = np.array(list(cands.values()), float)
    run = run_scenarios(Evaluator(cfg), P)
    nan = {k: np.full(len(P), np.nan) for k in ("sae", "iae", "thrust_peak")}
    rows = _candidate_rows(cands, run, nan, cfg.error, names)[0]
    return {r: _keep(x) for r, x in rows.items()}


def _keep(row: dict) -> dict:
    """A robust-section row with this section's figures only."""
    keys = (
        "params",
        "error_mean",
        "error_worst",
        "responsiveness_mean",
        "saturation_mean_s",
        "saturation_worst_s",
        "tv_mean",
        "diverged_scenarios",
        "peak_thrust",
        "tracking_time",
        "worst_scenario",
        "edges",
    )
    return {k: row[k] for k in keys if k in row}


def grid_config(base, quick: bool, **over):
    """``base`` on this section's grid: the settings' ``[controllers]`` step
    (:func:`experiment`), a complete grid on Table 2's range with no refinement."""
    acc = experiment().controllers[base.subsystem][1 if quick else 0]
    return base.replace(accuracy=acc, refine=None, **over)


def _search(base, scen, db, name: str, quick: bool, **over):
    cfg = dataclasses.replace(
        grid_config(base, quick, **over),
        robust=RobustSpec(scen, statistic="mean"),
        table2=None,
    )
    return run_study(cfg, db, name + ("-quick" if quick else ""), progress=None, calibrate=False)


def controllers_study(
    v: Vehicle,
    vt: Vehicle,
    db: str | Path,
    figdir: Path,
    rob: dict,
    *,
    t2: dict | None = None,
    paper_params: dict | None = None,
    quick: bool = False,
    dt: float = 0.01,
) -> dict:
    """The paper's controllers against the new ones, per subsystem, over the robust scenarios.

    ``rob``: :func:`auvtune.report.robust.robust_study`'s subsystems (its surge and heading
    rows are reused); ``vt``: the vehicle on T200 thrusters; ``paper_params``: Table 2's
    optima by subsystem; ``t2``: this run's Table 2 (the diving row's optimum, the paper's
    being refused by the design).
    """
    scen = load_scenarios()
    names = scen.scenario_names()
    lag = vt.thrusters.lag
    out = {
        "lag": lag,
        "subsystems": {},
        "shown_scenario": names[ROBUST_SHOWN_SCENARIO],
        "scenarios": len(names),
    }
    for sub in ("surge", "heading", "diving"):
        info: dict = {"rows": {}, "studies": {}, "grids": {}}
        base = study_config(sub, quick, dt=dt, vehicle=vt)
        info["unit"] = ERROR_UNITS[sub][1 if base.error == "integral" else 0]
        if sub == "surge":
            srows = rob["subsystems"]["surge"]["rows"]
            for role, key in (("paper", "paper"), ("robust", "robust_mean")):
                if key in srows:
                    info["rows"][role] = _keep(srows[key])
            for kind in AW_KINDS:
                if f"robust_{kind}" in srows:
                    info["rows"][f"aw_{kind}"] = _keep(srows[f"robust_{kind}"])
            cfg = dataclasses.replace(base, robust=RobustSpec(scen, statistic="mean"), table2=None)
            aws = [r for r in info["rows"] if r.startswith("aw_")]
            if "robust" in info["rows"] and aws:
                best = min(aws, key=lambda r: info["rows"][r]["error_mean"])
                shown = [("robust", cfg), (best, cfg.replace(antiwindup=best[3:]))]
                info["figure"] = _response(sub, shown, info["rows"], vt, figdir, names)
            out["subsystems"][sub] = info
            continue
        # the paper's controller: its robust optimum on this section's grid
        st = _search(base, scen, db, f"controllers-{sub}-paper", quick)
        aware = None
        if lag > 0:
            aware = _search(base, scen, db, f"controllers-{sub}-lag-aware", quick, lag_aware=True)
        else:
            info["skipped"] = (
                "the thrusters have no lag (thruster_model.lag = 0): there is nothing for a "
                "lag-aware design to model"
            )
        info["studies"] = {"paper": st.name} | ({"lag": aware.name} if aware else {})
        info["grids"] = {"paper": describe_grid(st.config)} | (
            {"lag": describe_grid(aware.config)} if aware else {}
        )
        cands = {}
        theirs = list((paper_params or {}).get(sub, []))
        ok = len(theirs) == len(base.names)
        if ok and design_candidates(vt, sub, [theirs]).status[0] == Status.OK:
            cands["paper"] = [float(x) for x in theirs]
        else:
            reading = reading_name(base.error, base.reference.smooth)
            mine = ((t2 or {}).get(sub, {}).get("readings", {}).get(reading) or {}).get("params")
            if mine is not None:
                cands["nominal"] = [float(x) for x in mine]
            info["paper_refused"] = ok  # the paper's optimum has a degenerate design
        if st.best() is not None:
            cands["robust"] = [float(x) for x in st.best().params]
        rows = _rows(st.config, cands, names)
        lag_cands = {}
        if aware is not None:
            for role in ("paper", "nominal"):
                if role in cands:
                    lag_cands[f"lag_{role}"] = cands[role] + [-1.0 / lag]
            if aware.best() is not None:
                lag_cands["lag"] = [float(x) for x in aware.best().params]
        if lag_cands:
            rows.update(_rows(aware.config, lag_cands, names))
        info["force_max"] = design_force(vt, sub)
        if "lag" in lag_cands:
            d = design_candidates(vt, sub, [lag_cands["lag"]], lag=lag)
            rows["lag"]["hb"] = float(abs(d.hb[0]))
            if vt.thrusters.limits:
                rows.update(
                    _rows(
                        aware.config.replace(bound_switching=True),
                        {"lag_bounded": lag_cands["lag"]},
                        names,
                    )
                )
        for role in [r for r in ("lag_paper", "lag_nominal") if r in rows]:
            # what the fast design's saturation owes to the sensor noise: the nominal scenario
            # with and without it
            rows[role]["noise_check"] = _without_noise(sub, aware.config, lag_cands[role], vt)
        info["rows"] = rows
        info["edges"] = {
            "paper": st.edges(st.best()) if st.best() else [],
            "lag": aware.edges(aware.best()) if aware and aware.best() else [],
        }
        shown = [
            (r, c)
            for r, c in (("robust", st.config), ("lag", aware and aware.config))
            if r in rows
        ]
        if shown:
            info["figure"] = _response(sub, shown, rows, vt, figdir, names)
        out["subsystems"][sub] = info
    out["winners"] = winners(out)
    return out


#: Short names of the anti-windup kinds, for figure titles.
_AW_SHORT = {
    "back-calculation": "back-calculation",
    "back-calculation-delivered": "delivered",
    "conditional": "conditional",
}


def _upper(text: str) -> str:
    return text[:1].upper() + text[1:]


def short_label(role: str, sub: str) -> str:
    """A row's name in a figure's panel title."""
    if role.startswith("aw_"):
        return f"PI + anti-windup ({_AW_SHORT[role[3:]]}), robust optimum"
    paper = "eq. (5)'s PI" if sub == "surge" else "eqs. (7)-(8)"
    return {"robust": f"{paper}, robust optimum", "lag": "lag-aware, robust optimum"}.get(
        role, label(role)
    )


def _response(sub: str, shown: list, rows: dict, vt: Vehicle, figdir: Path, names) -> str:
    """The response figure of the rows ``shown`` ((role, study configuration) pairs) in the
    scenario the robust section shows; returns its file name."""
    s0 = ROBUST_SHOWN_SCENARIO
    runs = []
    for role, cfg in shown:
        ev = Evaluator(cfg)
        r1 = _run_one(sub, ev, rows[role], vt, ev.scenario_arrays().scenario(s0), record=1)
        runs.append((f"{short_label(role, sub)} {row_params(rows[role])}", r1.trajectory(0)))
    return plot_response(
        runs,
        figdir / f"controllers_{sub}_response.png",
        title=f"{sub} in scenario '{names[s0]}' on T200 thrusters",
        tracked=TRACKED_NAME[sub],
        limits=vt.thrusters.limits_for(vt.n_thrusters),
        limits_label="T200 limits (applied)",
    ).name


def _run_one(sub: str, ev: Evaluator, row: dict, vt: Vehicle, environment, record: int = 0):
    """One row's controller (its parameters and tracking time, the design of the evaluator's
    study) on the study's reference in ``environment``."""
    cfg = ev.config
    p = np.array([row["params"]])
    d = design_candidates(
        vt,
        sub,
        p,
        antiwindup=cfg.antiwindup,
        tracking_time=row.get("tracking_time", cfg.tracking_time),
        lag=cfg.design_lag,
    )
    return simulate(
        vt,
        sub,
        p,
        ev.refs[0],
        eta=cfg.eta,
        phi=cfg.phi,
        settings=cfg.settings,
        record=record,
        environment=environment,
        design=d,
        bound_switching=cfg.bound_switching,
    )


def _without_noise(sub: str, cfg, params, vt: Vehicle) -> dict:
    """Error and time in saturation of ``params`` in the first scenario (nominal vehicle,
    still water), with its sensor noise and without."""
    ev = Evaluator(cfg)  # the scenario set built once for both runs
    env = ev.scenario_arrays().scenario(0)
    out = {}
    for key, e in (("noise", env), ("no_noise", dataclasses.replace(env, noise=None))):
        r = _run_one(sub, ev, {"params": params}, vt, e)
        ok = r.status[0] == Status.OK
        out[key] = {
            "error": float((r.sae if cfg.error == "sum" else r.iae)[0]) if ok else math.inf,
            "saturation_s": float(r.time_in_saturation[0]) if ok else math.nan,
        }
    return out


def winners(res: dict) -> dict:
    """Per subsystem: the new controller with the least mean error against the paper's
    controller at its robust optimum, and the ratio."""
    out = {}
    for sub, info in res["subsystems"].items():
        rows = info["rows"]
        base = rows.get("robust")
        new = {
            r: x
            for r, x in rows.items()
            if r.startswith(("aw_", "lag"))
            and r not in ("lag_paper", "lag_nominal")
            and math.isfinite(x["error_mean"])
        }
        if base is None or not new:
            continue
        best = min(new, key=lambda r: new[r]["error_mean"])
        ratio = (
            base["error_mean"] / new[best]["error_mean"] if new[best]["error_mean"] > 0 else 1.0
        )
        out[sub] = {"best": best, "ratio": ratio, "wins": ratio > 1.001}
    return out


def controllers_section(
    res: dict, figdir: Path, scenarios: int | None = None, dt: float | None = None
) -> list[Section]:
    """Report sections: the paper's controllers against those that know the thrusters (an
    overview with the winner per subsystem, then one section per subsystem).

    ``scenarios``: the robust section's scenario count, for results that do not record
    their own (written before they did); ``dt``: the run's sample interval."""
    s = Section("Beyond the paper: controllers that know the thrusters")
    lag = res["lag"]
    n = res.get("scenarios", scenarios)
    s.paragraphs.append(
        "The robust section can only choose gentler gains of the paper's controllers. Here "
        f"controllers that know the thrusters are searched over the same {n} scenarios on T200 "
        "thrusters and compared with the paper's: for surge the PI with anti-windup "
        "(back-calculation on the force the limits let through or on the force the lagged "
        "thrusters deliver, or conditional integration; the robust section's searches), for "
        "heading and diving the sliding mode designed on the plant with the thrust lag as one "
        f"more state (T F_dot = u - F, T = {lag:g} s: one more eigenvalue, and a gain and a "
        "surface entry on the applied force, which the controller follows with its own model "
        "of the lag and the limits). The lag-aware design is also run with its switching term "
        "bounded by the thrust the thrusters give on the axis (eta and phi lowered together, "
        "their ratio kept). Errors are means over the scenarios (the robust section's "
        "reading); thrust TV is the total variation of the applied thrusts summed over the "
        "thrusters, a measure of chattering. Every figure is measured in this run."
    )
    summary = []
    for sub, w in res.get("winners", {}).items():
        rows = res["subsystems"][sub]["rows"]
        base, best = rows["robust"], rows[w["best"]]
        summary.append(
            [
                sub,
                fmt(base["error_mean"], 3),
                label(w["best"]),
                fmt(best["error_mean"], 3),
                f"{w['ratio']:.3g}",
                "yes" if w["wins"] else "no",
            ]
        )
    s.tables.append(
        (
            "The winner per subsystem: the best new controller at its robust optimum against "
            f"the paper's controller at its robust optimum (mean error over the {n} scenarios)",
            [
                "subsystem",
                "paper's controller, robust optimum",
                "best new controller",
                "its error",
                "paper's / new",
                "new wins?",
            ],
            summary,
        )
    )
    s.paragraphs.append(
        "In the tables below, *saturation s* is the time during which the T200 limits cut "
        "the thrust demanded (the allocation's, before the lag), summed over the run; the "
        "figures draw the thrust delivered, which the lag keeps off the limit lines while the "
        "demand is being cut. *R_t* is eq. (10)'s responsiveness, averaged over the scenarios."
    )
    out = [s]
    for sub, info in res["subsystems"].items():
        t = Section(f"Controllers on T200 thrusters: {sub}")
        out.append(t)
        if info.get("skipped"):
            t.paragraphs.append(f"No lag-aware rows: {info['skipped']}.")
        if info.get("paper_refused"):
            t.paragraphs.append(
                "The paper's own optimum is refused by the design (its sliding surface does not "
                "see the tracked state), so this run's Table 2 optimum stands in for it."
            )
        w = res.get("winners", {}).get(sub)
        if w:
            base, best = info["rows"]["robust"], info["rows"][w["best"]]
            t.paragraphs.append(
                (
                    f"{_upper(label(w['best']))} wins: mean error "
                    f"{fmt(best['error_mean'], 3)} against {fmt(base['error_mean'], 3)} for the "
                    f"paper's controller at its robust optimum: a {w['ratio']:.3g} times "
                    "smaller error"
                    + _edges_text(best, dt)
                    + _responsiveness_text(best, base)
                    + "."
                    if w["wins"]
                    else f"No new controller wins: the best, {label(w['best'])}, reaches "
                    f"{fmt(best['error_mean'], 3)} against {fmt(base['error_mean'], 3)} for the "
                    f"paper's controller at its robust optimum ({1 / w['ratio']:.3g} times its "
                    "error)."
                )
                + _why(info, lag, sub)
            )
        what = f"{n} scenarios on T200 thrusters"
        grids = info.get("grids") or {}
        if grids:
            what += f"; the paper's controller searched on {grids['paper']}" + (
                f", the lag-aware on {grids['lag']}" if "lag" in grids else ""
            )
            what += " (complete grids)"
        t.tables.append(
            (
                f"{sub}: {what}",
                [
                    "controller",
                    "parameters",
                    f"error, mean ({info['unit']})",
                    "error, worst",
                    "R_t %, mean",
                    "saturation s, mean",
                    "thrust TV N, mean",
                    "diverged",
                ],
                [
                    [
                        label(r),
                        row_params(x),
                        fmt(x["error_mean"], 3),
                        fmt(x["error_worst"], 3),
                        fmt(x.get("responsiveness_mean"), 1),
                        fmt(x["saturation_mean_s"], 2),
                        fmt_amount(x.get("tv_mean")),
                        str(x["diverged_scenarios"]),
                    ]
                    for r, x in info["rows"].items()
                ],
            )
        )
        if info.get("figure"):
            t.images.append(
                (
                    f"{sub}: the paper's controller and the best new one at their robust optima "
                    f"in scenario '{res['shown_scenario']}' ({SHOWN_WHY}; response on top, "
                    "applied thrusts below, T200 limits drawn)",
                    figdir / info["figure"],
                )
            )
    return out


def _responsiveness_text(best: dict, base: dict) -> str:
    """The two rows' mean eq. (10) beside the error ratio: a ratio between two loops that
    hardly track is no claim of good control."""
    a, b = best.get("responsiveness_mean"), base.get("responsiveness_mean")
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return ""
    return f", with a mean responsiveness (eq. (10)) of {fmt(a, 1)} % against {fmt(b, 1)} %" + (
        ": neither tracks the schedule closely" if max(a, b) < 50 else ""
    )


def _why(info: dict, lag: float, sub: str) -> str:
    """What the rows say beyond the winner, from their numbers (the noise check and h^T b
    measured in this run)."""
    r = info["rows"]
    out = ""
    role = "paper" if "paper" in r else "nominal"
    first, lp = r.get(role), r.get(f"lag_{role}")
    if first is not None and lp is not None:
        whose = "the paper's optimum" if role == "paper" else "this run's Table 2 optimum"
        out += (
            f" Designed with the lag, {whose} plus -1/T = {-1 / lag:g} goes "
            f"from {fmt(first['error_mean'], 3)} to {fmt(lp['error_mean'], 3)} (saturated "
            f"{fmt(first['saturation_mean_s'], 1)} s -> {fmt(lp['saturation_mean_s'], 1)} s on "
            "average)."
        )
        nc = lp.get("noise_check")
        if nc:
            a, b = nc["noise"]["saturation_s"], nc["no_noise"]["saturation_s"]
            out += (
                f" On the nominal vehicle in still water it saturates {fmt(a, 1)} s with the "
                f"sensor noise and {fmt(b, 1)} s without: "
                + (
                    "the noise, amplified by the fast design's gains, drives it to the limits."
                    if b < 0.5 * a
                    else "it meets the limits on the reference itself, noise or not."
                )
            )
    lb, la = r.get("lag_bounded"), r.get("lag")
    if lb is not None and la is not None:
        worse = lb["error_mean"] > la["error_mean"]
        out += (
            f" Bounding the switching term by the thrust gives {fmt(lb['error_mean'], 3)} "
            f"against {fmt(la['error_mean'], 3)}: " + ("it loses." if worse else "it helps here.")
        )
        hb, fmax = la.get("hb"), info.get("force_max")
        if hb is not None and fmax is not None and math.isfinite(fmax):
            out += (
                f" The bound holds the switching term to the {fmax:.3g} {FORCE_UNITS[sub]} the "
                "thrusters give on the axis; with |h^T b| = {hb:.3g} it then moves s by at most "
                f"|h^T b| F_max = {hb * fmax:.3g} per second, against eta = 1 without it."
            )
    return out
