"""Beyond the paper: the PI and heading grids tuned on real thrusters over a set of scenarios.

:func:`robust_study` runs the robust sweeps, compares the paper's optimum, this
run's nominal optimum and the robust optima scenario by scenario, and takes the
paper's optimum apart feature by feature (thrust limits, lag, sensor noise);
:func:`robust_explanations` and :func:`robust_section` turn that into the
report's text. See ``docs/realistic.md`` for the model.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..allocation import allocation_matrix
from ..control import Status
from ..environment import Environment
from ..scenarios import RobustSpec, load_scenarios
from ..search import Evaluator, describe_grid, run_scenarios, run_study
from ..simulation import simulate
from ..thrusters import default_model
from ..vehicle import Vehicle
from .experiment import experiment
from .figures import ERROR_UNITS, draw_robust_pareto, draw_robust_response, draw_robust_scenarios
from .paper import ProgressFn, paper_values, reading_name, study_config
from .render import Section, fmt, fmt_amount, fmt_params

#: Scenario whose time response the report plots (vehicle 0 = nominal, in the head current).
ROBUST_SHOWN_SCENARIO = 1
#: Why that scenario, for the figures' captions.
SHOWN_WHY = (
    "the nominal vehicle: only the current, the thrusters and the sensor noise differ from the "
    "ideal case"
)

#: The candidates the robust section compares, as its tables name them.
ROLES = {
    "paper": "paper's optimum (Table 2)",
    "nominal": "nominal optimum (ideal vehicle, this run)",
    "robust_mean": "robust optimum (mean)",
    "robust_worst": "robust optimum (worst case)",
}


#: The surge PI's anti-windup kinds the robust section compares with eq. (5)'s PI.
AW_KINDS = ("back-calculation", "back-calculation-delivered", "conditional")


def role_label(n: str) -> str:
    """A compared candidate's name in the tables (anti-windup roles: ``paper_<kind>``,
    ``robust_<kind>``)."""
    if n in ROLES:
        return ROLES[n]
    where, kind = n.split("_", 1)
    at = "paper's optimum (Table 2)" if where == "paper" else "its robust optimum (mean)"
    return f"PI with {kind} anti-windup at {at}"


def row_params(row: dict) -> str:
    """A compared candidate's parameters as the tables print them, with the tracking time
    where back-calculation's was searched."""
    tt = row.get("tracking_time")
    return fmt_params(row["params"]) + ("" if tt is None else f", T_t = {tt:g} s")


def tracking_config(cfg):
    """``cfg`` (a back-calculation PI) with its tracking time T_t searched beside the gains,
    over the settings' ``robust.tracking_times`` (:func:`experiment`)."""
    return cfg.replace(search={"tracking_time": experiment().tracking_times})


def _antiwindup_rows(base, scen, db, quick, v, paper_params, names) -> dict:
    """The surge PI with each anti-windup kind: its robust study (mean; back-calculation's
    tracking time searched beside the gains), then the paper's optimum (with the default
    tracking time) and its own robust optimum over the scenarios and on the ideal vehicle."""
    rows, studies = {}, {}
    for kind in AW_KINDS:
        cfg = dataclasses.replace(
            base, robust=RobustSpec(scen, statistic="mean"), table2=None, antiwindup=kind
        )
        searched = tracking_config(cfg) if kind.startswith("back-") else cfg
        st = run_study(
            searched,
            db,
            f"robust-surge-mean-{kind}{'-quick' if quick else ''}",
            progress=None,
            calibrate=False,
        )
        studies[kind] = st.name
        if paper_params is not None:
            rows.update(_evaluate({f"paper_{kind}": paper_params}, cfg, v, names)[0])
        b = st.best()
        if b is None:
            continue
        role = f"robust_{kind}"
        tt = b.extras.get("tracking_time")
        extras = None if tt is None else {"tracking_time": np.array([tt])}
        found = _evaluate({role: [float(x) for x in b.params]}, searched, v, names, extras)[0]
        if tt is not None:
            found[role]["tracking_time"] = float(tt)
        found[role]["edges"] = st.edges(b)  # an optimum on its search's edge is said to be
        rows.update(found)
    return {"rows": rows, "studies": studies}


def _evaluate(cands: dict, config, v: Vehicle, names: list, extras: dict | None = None) -> tuple:
    """The candidates ``cands`` (role -> parameters; ``extras``: their searched extras, one
    value each) over ``config``'s scenarios and on the ideal vehicle ``v`` in still water
    (what the paper's search saw): their rows, (N, S) errors and times in saturation
    (:func:`_candidate_rows`), the run and its evaluator."""
    P = np.array(list(cands.values()))
    ev = Evaluator(config)
    run = run_scenarios(ev, P, extras)
    ideal = Evaluator(dataclasses.replace(config, vehicle=v, robust=None))(P, extras or {})[0]
    rows, err, sat = _candidate_rows(cands, run, ideal, config.error, names)
    return rows, err, sat, run, ev


def _candidate_rows(cands: dict, run, ideal: dict, error: str, scenario_names: list) -> tuple:
    """Per compared candidate: its figures over the scenarios and on the ideal vehicle.

    ``run``: the :class:`~auvtune.search.ScenarioRun` of the candidates ``cands``
    (role -> parameters); ``ideal``: their columns on the ideal vehicle.
    Returns the rows and the (N, S) error and time in saturation.
    """
    res = run.result
    err = run.per_candidate(res.sae if error == "sum" else res.iae)
    sat = run.per_candidate(res.time_in_saturation)
    peak = run.per_candidate(res.thrust_peak.max(axis=1))
    effort = run.per_candidate(res.thrust_integral_sq.sum(axis=1))
    tv = run.per_candidate(res.thrust_tv.sum(axis=1))
    resp = run.per_candidate(res.responsiveness)
    status = run.per_candidate(res.status)
    rows = {}
    for i, n in enumerate(cands):
        ok = np.isfinite(err[i])
        rows[n] = {
            "params": cands[n],
            "ideal_error": float(ideal["sae" if error == "sum" else "iae"][i]),
            "ideal_peak_thrust": float(ideal["thrust_peak"][i]),
            "error_mean": float(err[i].mean()) if ok.all() else math.inf,
            "error_worst": float(err[i].max()) if ok.all() else math.inf,
            "error_nominal_scenario": float(err[i, 0]),
            "worst_scenario": scenario_names[int(np.nanargmax(np.where(ok, err[i], np.inf)))],
            "responsiveness_mean": float(np.nanmean(resp[i])),
            "responsiveness_worst": float(np.nanmin(resp[i])),
            "peak_thrust": float(np.nanmax(peak[i])),
            "saturation_mean_s": float(np.nanmean(sat[i])),
            "saturation_worst_s": float(np.nanmax(sat[i])),
            "effort_mean": float(np.nanmean(effort[i])),
            # the thrusts' total variation summed over the thrusters (N): chattering
            "tv_mean": float(np.nanmean(tv[i])),
            "diverged_scenarios": int(np.sum(status[i] != Status.OK)),
            "per_scenario": {
                "error": err[i].tolist(),
                "saturation_s": sat[i].tolist(),
                "peak_thrust": peak[i].tolist(),
            },
        }
    return rows, err, sat


def _ablation(vt: Vehicle, sub: str, cands: dict, cfg, ref, noise) -> dict:
    """Each thruster feature alone, on the nominal vehicle in still water.

    ``cfg``: the robust study's configuration; ``ref``: its reference;
    ``noise``: one scenario's sensor noise.
    """
    th = vt.thrusters
    variants = {
        "ideal": (False, None),
        "limits only": (dataclasses.replace(th, lag=0.0), None),
        "lag only": (dataclasses.replace(th, limits=False), None),
        "limits and lag": (th, None),
        "sensor noise only": (False, noise),
        "limits, lag and noise": (th, noise),
    }
    out = {}
    for n, p in cands.items():
        row = {}
        for label, (thr, nz) in variants.items():
            r1 = simulate(
                vt,
                sub,
                [p],
                ref,
                eta=cfg.eta,
                phi=cfg.phi,
                settings=cfg.settings,
                environment=Environment(thrusters=thr, noise=nz),
            )
            ok = r1.status[0] == Status.OK
            row[label] = {
                "error": float((r1.sae if cfg.error == "sum" else r1.iae)[0]),
                "status": r1.status_names[0],
                "saturation_s": float(r1.time_in_saturation[0]) if ok else None,
                "effort": float(r1.thrust_integral_sq[0].sum()) if ok else None,
            }
        out[n] = row
    return out


def robust_study(
    v: Vehicle,
    db: str | Path,
    figdir: Path,
    *,
    t2: dict | None = None,
    paper: dict | None = None,
    quick: bool = False,
    progress: ProgressFn | None = None,
    dt: float = 0.01,
) -> dict:
    """The robust sweeps: the PI and heading grids over the packaged realistic scenarios,
    T200 thrusters.

    For surge and heading: Table 2's grid (``quick``: accuracy 2) evaluated in
    every scenario of ``data/scenarios/realistic.toml`` (uncertainty x
    currents and thrust loss, sensor noise) on the vehicle with the packaged
    thruster model, ranked by the mean error (the study's reading of Table 2)
    and by the worst case; then the paper's optimum, this run's nominal
    optimum (ideal vehicle, ``t2``) and the robust optima side by side,
    scenario by scenario. Writes three figures per subsystem into ``figdir``.
    """
    say = progress or (lambda stage, frac: None)
    vt = v.with_thrusters(v.thrusters or default_model())
    scen = load_scenarios()
    names = scen.scenario_names()
    out = {
        "db": Path(db).name,
        "scenarios": scen.to_dict(),
        "scenario_names": names,
        "scenario_table": scen.table(v),
        "thrusters": vt.thrusters.to_dict(),
        "n_thrusters": vt.n_thrusters,
        "subsystems": {},
        # what the thrusters can give on each demanded axis alone (N, N m)
        "force_limits": vt.thrusters.force_limits(allocation_matrix(vt)),
    }
    for sub in ("surge", "heading"):
        say(f"robust {sub}: {scen.size} scenarios per candidate", 0.0)
        base = study_config(sub, quick, dt=dt, vehicle=vt)
        studies = {}
        for stat in ("mean", "worst"):
            cfg = dataclasses.replace(base, robust=RobustSpec(scen, statistic=stat), table2=None)
            studies[stat] = run_study(
                cfg,
                db,
                f"robust-{sub}-{stat}{'-quick' if quick else ''}",
                progress=None,
                calibrate=False,
            )
        st = studies["mean"]
        reading = reading_name(base.error, base.reference.smooth)
        cands = {}
        theirs = [float(x) for x in (paper or paper_values())["table2"][sub]["params"]]
        if len(theirs) == len(base.names):  # not on a vehicle whose design has fewer
            cands["paper"] = theirs
        nominal = ((t2 or {}).get(sub, {}).get("readings", {}).get(reading) or {}).get("params")
        if nominal is not None:
            cands["nominal"] = [float(x) for x in nominal]
        for stat, s_ in studies.items():
            b = s_.best()
            if b is not None:
                cands[f"robust_{stat}"] = [float(x) for x in b.params]
        rows, err, sat, run, ev = _evaluate(cands, st.config, v, names)
        aw = None
        if sub == "surge":  # the anti-windup PI beside eq. (5)'s
            aw = _antiwindup_rows(base, scen, db, quick, v, cands.get("paper"), names)
            rows = {**rows, **aw["rows"]}
        front = st.pareto()
        c = st.counts()
        info = {
            "study": st.name,
            "grid": describe_grid(st.config),
            "candidates": c["candidates"],
            "ok": c["ok"],
            "diverged": c["diverged"],
            "error_reading": reading,
            "seconds": st.seconds,
            "candidate_scenario_runs": c["candidates"] * scen.size,
            "rows": rows,
            "edges": st.edges(st.best()) if st.best() else [],
            "pareto": [
                {"params": list(t.params), "error": t.error, "effort": t.thrust_int_sq}
                for t in front
            ],
            "worst_case_study": studies["worst"].name,
            "antiwindup_studies": (aw or {}).get("studies", {}),
            "weighted": _weighted(st),
        }
        p_dist = draw_robust_scenarios(
            figdir / f"robust_{sub}_scenarios.png",
            sub,
            cands,
            err,
            sat,
            reading=reading,
            disturbances=[d.name for d in scen.disturbances],
        )
        allt = [t for t in st.trials() if t.status == "ok"]
        p_par = draw_robust_pareto(
            figdir / f"robust_{sub}_pareto.png",
            sub,
            cands,
            rows,
            effort=[t.thrust_int_sq for t in allt],
            error=[t.error for t in allt],
            pareto=info["pareto"],
            reading=reading,
            scenarios=scen.size,
        )
        shown = {n: cands[n] for n in ("paper", "robust_mean") if n in cands}
        arr = run.arrays
        s0 = ROBUST_SHOWN_SCENARIO
        cfg = st.config
        rr = simulate(
            vt,
            sub,
            np.array(list(shown.values())),
            ev.refs[0],
            eta=cfg.eta,
            phi=cfg.phi,
            settings=cfg.settings,
            record=len(shown),
            environment=arr.scenario(s0),
        )
        p_resp = draw_robust_response(
            figdir / f"robust_{sub}_response.png",
            sub,
            shown,
            [rr.trajectory(i) for i in range(len(shown))],
            names[s0],
            limits=vt.thrusters.limits_for(vt.n_thrusters),
        )
        info["figures"] = {"scenarios": p_dist.name, "pareto": p_par.name, "response": p_resp.name}
        info["ablation"] = _ablation(vt, sub, shown, cfg, ev.refs[0], arr.noise[0])
        out["subsystems"][sub] = info
        say(f"robust {sub}", 1.0)
    out["explanations"] = robust_explanations(out)
    return out


def _weighted(st) -> dict:
    """The best candidate by error + lambda x effort (mean over the scenarios) for each
    weight of the settings' ``robust.weights`` (:func:`experiment`) times lambda_0."""
    b = st.best()
    if b is None or not b.thrust_int_sq:
        return {"lambda0": None, "rows": []}
    lam0 = b.error / b.thrust_int_sq
    sweep = experiment().weights
    rows = st.weighted([lam0 * x for x in sweep], "int_sq")
    return {
        "lambda0": lam0,
        "rows": [
            {
                "relative": x,
                "weight": r["weight"],
                "params": list(r["trial"].params),
                "error": r["trial"].error,
                "effort": r["effort"],
            }
            for x, r in zip(sweep, rows)
            if r["trial"] is not None
        ],
    }


def _edges_text(row: dict, dt: float | None = None) -> str:
    """`` (on the edge of its search: ...)`` for a row whose optimum is, else ''; a tracking
    time equal to the run's sample interval ``dt`` says why the search goes no lower."""
    edges = row.get("edges") or []
    if not edges:
        return ""
    why = ""
    tt = row.get("tracking_time")
    if dt is not None and tt is not None and math.isclose(tt, dt, rel_tol=1e-9):
        why = (
            f"; T_t = {tt:g} s is the sample interval, below which the discrete "
            "correction dt / T_t overshoots"
        )
    return f" (on the edge of its search: {'; '.join(edges)}{why})"


def _antiwindup_text(rows: dict, dt: float | None = None) -> str:
    """Which surge controller wins over the scenarios, measured: eq. (5)'s PI at its robust
    optimum against each anti-windup at its own, and what each does to the paper's gains."""
    base = rows.get("robust_mean")
    parts = ["**Surge: anti-windup against eq. (5)'s PI** (mean error over the scenarios)."]
    best = None
    for kind in AW_KINDS:
        r = rows.get(f"robust_{kind}")
        if r is None:
            continue
        if best is None or r["error_mean"] < best[1]["error_mean"]:
            best = (kind, r)
        pa, pk = rows.get("paper"), rows.get(f"paper_{kind}")
        if pa is not None and pk is not None:
            parts.append(
                f"{kind}: the paper's {fmt_params(pa['params'])} goes from "
                f"{fmt(pa['error_mean'], 3)} to {fmt(pk['error_mean'], 3)} (saturated "
                f"{fmt(pa['saturation_mean_s'], 1)} s -> {fmt(pk['saturation_mean_s'], 1)} s "
                "on average), its own robust optimum "
                f"{row_params(r)} reaches {fmt(r['error_mean'], 3)}" + _edges_text(r, dt) + "."
            )
    if best is not None and base is not None:
        gain = base["error_mean"] / best[1]["error_mean"] if best[1]["error_mean"] > 0 else 1.0
        winner = f"the PI with {best[0]} anti-windup" if gain > 1.001 else "eq. (5) itself"
        parts.append(
            f"Best robust surge controller: {winner}"
            f" ({fmt(min(best[1]['error_mean'], base['error_mean']), 3)} against eq. (5)'s "
            f"{fmt(base['error_mean'], 3)} at its robust optimum {fmt_params(base['params'])}"
            + (
                f": a {gain:.3g} times smaller error)."
                if gain > 1.001
                else "): no anti-windup wins at the robust gains, which rarely saturate; "
                "anti-windup rescues aggressive gains instead)."
            )
        )
    return " ".join(parts)


def _ablation_error(ab: dict, label: str) -> str:
    x = ab[label]
    return "diverges" if x["status"] != "ok" else fmt(x["error"], 3)


def robust_explanations(rob: dict) -> list[str]:
    """Why the robust optimum differs from the paper's (or does not), from this run's numbers."""
    lag = rob["thrusters"]["lag"]
    fmax = float(np.max(rob["thrusters"]["max_forward"]))  # one number, or one per thruster
    fmin = float(np.min(rob["thrusters"]["max_reverse"]))
    out = []
    for sub, info in rob["subsystems"].items():
        rows = info["rows"]
        pa, ro = rows.get("paper"), rows.get("robust_mean")
        if pa is None or ro is None:
            continue
        same = pa["params"] == ro["params"]
        head = f"**{sub.capitalize()}.** "
        if same:
            out.append(
                head
                + f"The robust optimum is the paper's {fmt_params(pa['params'])}: on this grid "
                "the fastest design also copes best with the scenarios, so real thrusters and "
                "disturbances do not change the choice here."
            )
            continue
        ratio = (
            pa["error_mean"] / ro["error_mean"]
            if math.isfinite(pa["error_mean"]) and ro["error_mean"] > 0
            else math.inf
        )
        within = pa["ideal_peak_thrust"] <= min(fmax, -fmin)
        txt = (
            head + f"The paper's optimum {fmt_params(pa['params'])} peaks at "
            f"{fmt(pa['ideal_peak_thrust'], 1)} N per thruster on ideal thrusters "
            f"({'within' if within else 'beyond'} what a T200 gives: {fmax:.1f} N "
            f"forward, {-fmin:.1f} N reverse); the T200 also answers with a {lag:g} s lag. On "
            f"real thrusters it spends {fmt(pa['saturation_mean_s'], 1)} s of the run in "
            "saturation on average "
            f"(worst {fmt(pa['saturation_worst_s'], 1)} s) and its mean error over the "
            f"{len(rob['scenario_names'])} scenarios is "
            f"{fmt(pa['error_mean'], 3)}, {ratio:.3g} times the robust optimum's "
            f"{fmt(ro['error_mean'], 3)} "
            f"({fmt_params(ro['params'])}; worst case {fmt(pa['error_worst'], 3)} against "
            f"{fmt(ro['error_worst'], 3)})."
        )
        ab = info.get("ablation", {}).get("paper")
        if ab:
            txt += (
                " What does it, on the nominal vehicle in still water: error "
                f"{_ablation_error(ab, 'ideal')} with ideal "
                f"thrusters, {_ablation_error(ab, 'limits only')} with the thrust limits alone, "
                f"{_ablation_error(ab, 'lag only')} with the lag "
                f"alone, {_ablation_error(ab, 'limits and lag')} with both, "
                f"{_ablation_error(ab, 'sensor noise only')} with sensor noise alone."
            )
            bad = {
                k: (math.inf if v["status"] != "ok" else v["error"])
                for k, v in ab.items()
                if k != "ideal"
            }
            worst_single = max(
                ("limits only", "lag only", "sensor noise only"), key=lambda k: bad[k]
            )
            txt += (
                " The single feature that hurts it most is the "
                f"{worst_single.replace(' only', '')}."
            )
        if sub == "surge" and lag > 0:
            w_p, w_r = pa["params"][1], ro["params"][1]
            txt += (
                f" The PI places its closed-loop poles at omega_ns = {w_p:g} rad/s, "
                f"{w_p * lag:.3g} times the "
                f"thrusters' corner frequency 1/T = {1 / lag:g} rad/s; eq. (6) does not know the "
                "lag, and with it "
                f"in the loop those poles move. The robust optimum keeps omega_ns = {w_r:g} rad/s"
                f"{', below' if w_r < 1 / lag else ', near'} the thrusters' bandwidth. Where the "
                "demand meets the "
                "limits, the integral of eq. (5) winds up (the paper's PI has no anti-windup)."
            )
        else:
            nlo, nhi = rob["force_limits"]["N"]
            txt += (
                " The heading design with eigenvalues "
                f"{fmt_params(pa['params'])} has large gains: the thrust it "
                f"asks for ({fmt(pa['ideal_peak_thrust'], 0)} N per thruster at its peak on ideal "
                "thrusters) is far "
                f"beyond a T200's {-fmin:.1f} N in reverse (the yaw thrusters f3, f4 together "
                "make "
                f"{nlo:.2f} to {nhi:.2f} N m), and with the lag and noise in the loop it "
                "rings at the limits. The robust optimum "
                f"{fmt_params(ro['params'])} keeps one slow eigenvalue "
                f"(peak {fmt(ro['peak_thrust'], 1)} N per thruster, in saturation "
                f"{fmt(ro['saturation_mean_s'], 2)} s on average)."
            )
        rw = rows.get("robust_worst")
        if rw is not None:
            txt += " Ranked by the worst case instead of the mean the optimum is " + (
                "the same."
                if rw["params"] == ro["params"]
                else f"{fmt_params(rw['params'])} (worst case {fmt(rw['error_worst'], 3)} against "
                f"{fmt(ro['error_worst'], 3)} for the mean's optimum)."
            )
        if info["edges"]:
            txt += (
                f" The robust optimum sits on the edge of its range ({'; '.join(info['edges'])})."
            )
        out.append(txt)
    return out


def _unit(sub: str, reading: str) -> str:
    """The unit of ``sub``'s error under ``reading`` (``bare sum, raw``...)."""
    return ERROR_UNITS[sub][0 if reading.startswith("bare sum") else 1]


def robust_section(rob: dict, figdir: Path, dt: float | None = None) -> Section:
    """Report section: the paper's optimum and the robust optimum on the realistic vehicle
    (``dt``: the run's sample interval, which a tracking time at it is said to be)."""
    s = Section("Beyond the paper: real thrusters, disturbances and robust tuning")
    th = rob["thrusters"]
    n_scen = len(rob["scenario_names"])
    s.paragraphs.append(
        "The paper tunes an ideal vehicle. Here the same grids (PI and heading, Table 2's "
        "ranges) are searched on "
        f"the same vehicle with {rob.get('n_thrusters', 5)} T200 thrusters "
        f"({float(np.max(th['max_forward'])):.1f} N forward, "
        f"{float(np.min(th['max_reverse'])):.1f} N reverse, first-order lag {th['lag']:g} s, "
        f"{th['allocation']} allocation "
        f"{' > '.join(th['priority'])}), every candidate in each of "
        f"{len(rob['scenario_names'])} scenarios: "
        f"{rob['scenarios']['uncertainty']['samples']} vehicle samples (sample 0 the nominal "
        "vehicle, the others every "
        f"coefficient drawn uniformly within +-{rob['scenarios']['uncertainty']['percent']:g} "
        f"%, seed {rob['scenarios']['uncertainty'].get('seed', '-')}; the scenario set "
        f"'{rob['scenarios'].get('name', '-')}') times "
        f"{len(rob['scenarios']['disturbances'])} disturbance cases ("
        + "; ".join(
            f"{d['disturbance']}: {d['disturbance_detail']}"
            for d in rob["scenario_table"][: len(rob["scenarios"]["disturbances"])]
        )
        + "), with sensor noise on every state the controllers read (the same noise for every "
        "candidate). Candidates are ranked by the mean of the error over the scenarios (also by "
        "the worst case). See docs/realistic.md for the model."
    )
    for sub, info in rob["subsystems"].items():
        rows = []
        for n, r in info["rows"].items():
            rows.append(
                [
                    role_label(n),
                    row_params(r),
                    fmt(r["ideal_error"], 3),
                    fmt(r["error_mean"], 3),
                    fmt(r["error_worst"], 3),
                    r["worst_scenario"],
                    fmt(r["responsiveness_mean"]),
                    fmt(r["responsiveness_worst"]),
                    fmt(r["peak_thrust"], 1),
                    f"{fmt(r['saturation_mean_s'], 2)} / {fmt(r['saturation_worst_s'], 2)}",
                    str(r["diverged_scenarios"]),
                ]
            )
        s.tables.append(
            (
                f"{sub}: {info['grid']}; {info['candidates']:,} candidates x {n_scen} scenarios = "
                f"{info['candidate_scenario_runs']:,} runs in {info['seconds']:.1f} s; "
                f"error = {info['error_reading']}, in {_unit(sub, info['error_reading'])}",
                [
                    "candidate",
                    "parameters",
                    "error, ideal vehicle",
                    f"error, mean of {n_scen}",
                    "error, worst",
                    "worst scenario",
                    "R_t % mean",
                    "R_t % worst",
                    "peak |f| N",
                    "saturation s mean / worst",
                    "diverged",
                ],
                rows,
            )
        )
        if any(n.partition("_")[2] in AW_KINDS for n in info["rows"]):
            s.paragraphs.append(_antiwindup_text(info["rows"], dt))
        ab = info.get("ablation", {})
        if ab:
            labels = list(next(iter(ab.values())))
            s.tables.append(
                (
                    f"{sub}: one feature at a time, nominal vehicle in still water "
                    "(error; time in saturation)",
                    ["candidate"] + labels,
                    [
                        [role_label(n)]
                        + [
                            (
                                "diverged"
                                if x["status"] != "ok"
                                else f"{fmt(x['error'], 3)}; {fmt(x['saturation_s'], 1)} s"
                            )
                            for x in row.values()
                        ]
                        for n, row in ab.items()
                    ],
                )
            )
        front = info["pareto"]
        s.paragraphs.append(
            f"{sub}: the Pareto front of error against thrust effort (integral of f^2) has "
            f"{len(front)} of "
            f"{info['ok']:,} candidates, from {fmt_params(front[0]['params'])} (least error, "
            f"{fmt(front[0]['error'], 3)} at {front[0]['effort']:.4g} N^2 s) to "
            f"{fmt_params(front[-1]['params'])} "
            f"(least effort, {fmt(front[-1]['error'], 3)} at {front[-1]['effort']:.4g} N^2 s); "
            f"`auvtune results --db {rob.get('db', 'robust.db')} --study {info['study']} "
            "--pareto` prints it."
            if front
            else f"{sub}: no candidate succeeded in every scenario."
        )
        wt = info.get("weighted") or {}
        if wt.get("rows"):
            lam0 = wt["lambda0"]
            s.tables.append(
                (
                    f"{sub}: the best candidate by error + lambda x effort (means over the "
                    f"{n_scen} scenarios; effort the integral of f^2), lambda in units of "
                    "lambda_0 = "
                    f"{lam0:.3g} ({_unit(sub, info['error_reading'])}) / (N^2 s) (the "
                    "error-only optimum's error over its effort)",
                    ["lambda / lambda_0", "parameters", "error, mean", "effort, mean (N^2 s)"],
                    [
                        [f"{r['relative']:g}", fmt_params(r["params"]), fmt(r["error"], 3)]
                        + [fmt_amount(r["effort"])]
                        for r in wt["rows"]
                    ],
                )
            )
            moved = [r for r in wt["rows"] if r["params"] != wt["rows"][0]["params"]]
            s.paragraphs.append(
                f"{sub}: the tables above rank by the error alone (lambda = 0), the paper's "
                "objective, so that the robust optimum answers the paper's question on real "
                "thrusters; the effort weight is a choice the paper does not make, so the "
                "report sweeps it instead of choosing one. "
                + (
                    f"At lambda = lambda_0 (error and effort weighed equally at the optimum's "
                    f"scale) the choice is {fmt_params(wt['rows'][3]['params'])}; it first "
                    "departs from the error-only optimum between "
                    f"{wt['rows'][wt['rows'].index(moved[0]) - 1]['relative']:g} and "
                    f"{moved[0]['relative']:g} lambda_0, the sweep's weights on either side."
                    if moved and len(wt["rows"]) > 3
                    else "No weight of the sweep changes the choice: the error-only optimum "
                    "also spends the least thrust among the candidates near its error."
                )
            )
        f = info["figures"]
        s.images.append(
            (
                f"{sub}: error (top; on a log scale when the errors span a factor of 3 or "
                "more) and time in saturation (bottom) of each optimum in each scenario",
                figdir / f["scenarios"],
            )
        )
        s.images.append(
            (
                f"{sub}: every candidate's mean error against its mean thrust effort, the Pareto "
                "front and the optima",
                figdir / f["pareto"],
            )
        )
        s.images.append(
            (
                f"{sub}: the paper's and the robust optimum in scenario "
                f"'{rob['scenario_names'][ROBUST_SHOWN_SCENARIO]}'"
                f" ({SHOWN_WHY}; response on top, applied thrusts below)",
                figdir / f["response"],
            )
        )
    s.paragraphs += rob.get("explanations", [])
    return s
