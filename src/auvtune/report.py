"""The reproduction report: the paper's experiments beside ours.

:func:`reproduce` runs, on one vehicle, Table 2 (the brute-force tunings under
every reading of the paper's error), Table 3 (responsiveness on the four test
signals, raw and smoothed, on the combined vehicle of Fig. 1 and on the
subsystem models), Fig. 2, the paper's averages, a set of sensitivity runs and
the findings, and writes ``report.html`` (self-contained), ``report.md``,
``results.json``, the SQLite database and the figures.

Only the paper's values are typed in (``data/paper.toml``); every other number
comes from the run.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import re
import time
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import numpy as np

from ._version import __version__
from . import reference as refmod
from .control import DEFAULT_ETA, DEFAULT_PHI, OK, design_pi, design_smc
from .engine import CombinedDesign, Settings, simulate_vehicle
from .simulation import simulate
from .vehicle import Vehicle, default_vehicle

CHANNEL = {"surge": 0, "heading": 1, "diving": 2}
SIGNALS = refmod.TEST_SIGNALS


def paper_values() -> dict:
    """The paper's Table 2, Table 3 and averages (``data/paper.toml``)."""
    return tomllib.loads(resources.files("auvtune.data").joinpath("paper.toml").read_text())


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


def _figures(res, ch: int | None) -> dict:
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
) -> dict:
    """Responsiveness of the three controllers on Table 3's signals, raw and smoothed.

    Parameters
    ----------
    params : dict
        ``{"surge": (zeta_s, omega_ns), "heading": (h_h1..h_h3), "diving": (h_d1..h_d4)}``.
    model : {"combined", "subsystem"}
        ``combined``: the vehicle of Fig. 1 (allocation, all three controllers, the
        other channels commanded to zero); ``subsystem``: each loop on its own model.

    Returns
    -------
    dict
        ``[subsystem][raw|smoothed][signal] -> figures`` (R in percent).
    """
    settings = Settings(dt=dt, desired=desired)
    out: dict = {}
    cd = _combined_design(v, params, eta, phi) if model == "combined" else None
    for sub in ("surge", "heading", "diving"):
        out[sub] = {}
        for smooth in (False, True):
            row = {}
            for sig in SIGNALS:
                ref = refmod.make(
                    sig, sub, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o
                )
                if model == "combined":
                    res = simulate_vehicle(v, cd, **{sub: ref}, settings=settings)
                    row[sig] = _figures(res, CHANNEL[sub])
                else:
                    res = simulate(v, sub, params[sub], ref, eta=eta, phi=phi, settings=settings)
                    row[sig] = _figures(res, None)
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
    t = paper["table3"]
    return float(np.mean([t[sub][kind][s] for sub in t for s in SIGNALS]))


# ------------------------------------------------------------------ Fig. 2
def figure2(
    v: Vehicle, params: dict, path: Path, *, eta=DEFAULT_ETA, phi=DEFAULT_PHI, dt: float = 0.01
) -> dict:
    """Heading response and thrusts for the raw and the smoothed schedule (Fig. 2)."""
    from .plots import plot_response

    cd = _combined_design(v, params, eta, phi)
    runs, figs = [], {}
    for smooth in (False, True):
        ref = refmod.make("schedule", "heading", dt=dt, smooth=smooth)
        res = simulate_vehicle(v, cd, heading=ref, settings=Settings(dt=dt), record=1)
        label = f"heading, {'smoothed' if smooth else 'raw'} schedule, combined vehicle"
        runs.append((label, res.trajectory(0)))
        figs["smoothed" if smooth else "raw"] = _figures(res, CHANNEL["heading"])
    plot_response(
        runs,
        path,
        title=f"Fig. 2 reproduced: heading SMC {list(params['heading'])}",
        tracked="psi",
    )
    return figs


# ------------------------------------------------------------------ findings
def findings(t3: dict, paper: dict) -> list[dict]:
    """Which of the paper's claims hold here, decided from the numbers."""
    out = []
    cells = [(sub, s) for sub in t3 for s in SIGNALS]
    raised = [(sub, s) for sub, s in cells if t3[sub]["smoothed"][s]["R"] > t3[sub]["raw"][s]["R"]]
    lower = [f"{sub}/{s}" for sub, s in cells if (sub, s) not in raised]
    out.append(
        {
            "claim": "Smoothing raises responsiveness in every cell",
            "holds": len(raised) == len(cells),
            "evidence": f"{len(raised)} of {len(cells)} cells raised"
            + (f"; not raised: {', '.join(lower)}" if lower else ""),
        }
    )
    sm = [(f"{sub}/{s}", t3[sub]["smoothed"][s]["R"]) for sub, s in cells]
    below = [f"{c} ({r:.1f} %)" for c, r in sm if not r > 85.0]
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
                f"total variation smoothed/raw: median {np.median(ratios_tv):.3f}, max {max(ratios_tv):.3f}; "
                f"peak |f| smoothed/raw: median {np.median(ratios_pk):.3f}, max {max(ratios_pk):.3f} "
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
    paper), the SMC switching gain eta (not in the paper), the desired heading
    state (paper vs feasible), and reports the Table 3 averages and the Table 2
    errors of the paper's surge and heading optima under both error readings.
    """
    out: dict = {"mass": {}, "eta": {}, "desired": {}}
    for m in (5.0, 10.0, 20.0):
        vm = v.replace(m=m)
        t3 = table3(vm, params, model="combined", dt=dt)
        out["mass"][m] = {"averages": averages(t3), **_table2_errors(vm, params, dt=dt)}
    for eta in (0.5, 1.0, 2.0, 5.0):
        t3 = table3(v, params, model="combined", eta=eta, dt=dt)
        out["eta"][eta] = {"averages": averages(t3), **_table2_errors(v, params, eta=eta, dt=dt)}
    for mode in ("paper", "feasible"):
        t3 = table3(v, params, model="combined", desired=mode, dt=dt)
        out["desired"][mode] = {"averages": averages(t3)}
    return out


def _table2_errors(v: Vehicle, params: dict, *, eta=DEFAULT_ETA, dt=0.01) -> dict:
    out = {}
    for sub in ("surge", "heading", "diving"):
        for smooth in (False, True):
            ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
            r = simulate(v, sub, params[sub], ref, eta=eta, settings=Settings(dt=dt))
            key = f"{sub}_{'smoothed' if smooth else 'raw'}"
            out[key] = {"sae": float(r.sae[0]), "iae": float(r.iae[0])}
    return {"table2_errors": out}


# ------------------------------------------------------------------ rendering
@dataclasses.dataclass
class Section:
    title: str
    paragraphs: list[str] = dataclasses.field(default_factory=list)
    tables: list[tuple[str, list[str], list[list[str]]]] = dataclasses.field(default_factory=list)
    images: list[tuple[str, Path]] = dataclasses.field(default_factory=list)


def fmt(x, nd=2) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and not math.isfinite(x):
        return "n/a" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.{nd}f}"


def fmt_params(p) -> str:
    def one(x):
        x = float(x)
        if x == 0:
            return "-0" if math.copysign(1, x) < 0 else "0"
        return f"{x:g}"

    return "[" + ", ".join(one(x) for x in p) + "]"


def render_markdown(title: str, sections: list[Section]) -> str:
    lines = [f"# {title}", ""]
    for s in sections:
        lines += [f"## {s.title}", ""]
        for p in s.paragraphs:
            lines += [p, ""]
        for caption, header, rows in s.tables:
            if caption:
                lines += [f"**{caption}**", ""]
            lines.append("| " + " | ".join(header) + " |")
            lines.append("|" + "|".join("---" for _ in header) + "|")
            for r in rows:
                lines.append("| " + " | ".join(r) + " |")
            lines.append("")
        for caption, path in s.images:
            lines += [f"![{caption}]({path.name})", "", f"*{caption}*", ""]
    return "\n".join(lines)


_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.7em;border-bottom:2px solid #345;padding-bottom:.2em}h2{font-size:1.3em;margin-top:1.8em;color:#234}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.92em}th,td{border:1px solid #bbb;padding:.3em .6em;text-align:left}td.num{text-align:right}
th{background:#e8eef4}td:first-child,th:first-child{text-align:left}caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}
tr:nth-child(even) td{background:#f7f9fb}img{max-width:100%;border:1px solid #ccc}figure{margin:1em 0}figcaption{font-style:italic;color:#555}
.ok{color:#176c2a;font-weight:600}.no{color:#a31b1b;font-weight:600}code{background:#f2f2f2;padding:0 .2em}
"""


def _inline(text: str) -> str:
    t = html.escape(text)
    # `code` spans and **bold**, the two inline forms the report uses
    parts = t.split("`")
    t = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    parts = t.split("**")
    t = "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
    return t.replace("HOLDS", '<span class="ok">holds</span>').replace(
        "FAILS", '<span class="no">does not hold</span>'
    )


_NUMERIC = re.compile(r"^\s*[-+]?(\d|\[|inf|n/a)")


def render_html(title: str, sections: list[Section]) -> str:
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for s in sections:
        out.append(f"<h2>{html.escape(s.title)}</h2>")
        for p in s.paragraphs:
            out.append(f"<p>{_inline(p)}</p>")
        for caption, header, rows in s.tables:
            out.append("<table>")
            if caption:
                out.append(f"<caption>{_inline(caption)}</caption>")
            out.append("<tr>" + "".join(f"<th>{_inline(h)}</th>" for h in header) + "</tr>")
            for r in rows:
                out.append(
                    "<tr>"
                    + "".join(
                        f'<td class="{"num" if _NUMERIC.match(c) else "txt"}">{_inline(c)}</td>'
                        for c in r
                    )
                    + "</tr>"
                )
            out.append("</table>")
        for caption, path in s.images:
            data = base64.b64encode(Path(path).read_bytes()).decode()
            out.append(
                f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    out.append("</body></html>")
    return "\n".join(out)


def jsonable(o):
    """Plain, strict-JSON data: numpy values to Python, NaN and infinities to null, keys to str."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return jsonable(o.item())
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    return o


def write_json(path: Path, obj) -> None:
    Path(path).write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False))


class Stopwatch:
    """Wall-clock time per stage, printed at the end of a run."""

    def __init__(self):
        self.stages: list[tuple[str, float]] = []
        self._t = time.perf_counter()

    def lap(self, name: str) -> float:
        now = time.perf_counter()
        self.stages.append((name, now - self._t))
        self._t = now
        return self.stages[-1][1]

    @property
    def total(self) -> float:
        return sum(s for _, s in self.stages)


ProgressFn = Callable[[str, float], None]


# ------------------------------------------------------------------ the whole run
READINGS = [(err, smooth) for smooth in (False, True) for err in ("sum", "integral")]


def reading_name(error: str, smooth: bool) -> str:
    return f"{'bare sum' if error == 'sum' else 'integral'}, {'smoothed' if smooth else 'raw'}"


#: --quick: coarser grids (a fast look; the figures are indicative only)
QUICK_OVERRIDES = {
    "surge": {"accuracy": 2.0},
    "heading": {"accuracy": 2.0},
    "diving": {"refine_to": 0.1},
}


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
    from .search import default_config, run_study

    paper = paper_values()["table2"]
    out: dict = {}
    for sub in ("surge", "heading", "diving"):
        readings = {}
        for err, smooth in READINGS:
            over = dict(error=err, smooth=smooth, vehicle=v, dt=dt)
            if sub != "surge":
                over.update(eta=eta, phi=phi)
            q = QUICK_OVERRIDES[sub] if quick else {}
            if "accuracy" in q:
                over["accuracy"] = q["accuracy"]
            cfg = default_config(sub, **over)
            if "refine_to" in q:
                cfg = cfg.replace(grid=dataclasses.replace(cfg.grid, accuracy=q["refine_to"]))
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
            row["note"] = (
                f"reached by refinement in {len(lv)} levels (complete grid at accuracy "
                f"{lv[0]['accuracy']:g}, then around the best cells; candidates per accuracy, "
                "re-centred searches counted in): "
                + ", ".join(f"{a:g}: {sum(c)}" for a, c in by_acc.items())
                + f". The literal grid at accuracy {pv['accuracy']:g} has about 1.7e17 sets and is refused by the pre-flight check."
            )
        out[sub] = row
    return out


def paper_optimum_under_model(v: Vehicle, paper: dict, *, dt: float = 0.01) -> dict:
    """The paper's Table 2 optima simulated under our model, all four readings."""
    from .control import design_smc

    out = {}
    for sub in ("surge", "heading", "diving"):
        p = paper["table2"][sub]["params"]
        row = {"params": p}
        if sub != "surge":
            d = design_smc(v, sub, [p])
            row["design"] = "ok" if d.status[0] == OK else d.reason(0)
        for err, smooth in READINGS:
            ref = refmod.make("schedule", sub, dt=dt, smooth=smooth)
            r = simulate(v, sub, p, ref, settings=Settings(dt=dt))
            val = float(r.sae[0] if err == "sum" else r.iae[0])
            row[reading_name(err, smooth)] = val if r.status[0] == OK else None
        out[sub] = row
    return out


def _t3_rows(t3: dict, paper: dict | None, key: str = "R") -> list[list[str]]:
    rows = []
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            row = [f"{sub} ({kind})"]
            for s in SIGNALS:
                ours = t3[sub][kind][s]
                cell = f"{fmt(ours[key])}"
                if key == "R":
                    cell += f" ({fmt(ours['normalised'])})"
                if paper is not None:
                    pv = paper["table3"][sub][kind][s]
                    cell += f" / {pv:.2f} / {fmt(ours[key] - pv, 2) if math.isfinite(ours[key]) else 'n/a'}"
                row.append(cell)
            rows.append(row)
    return rows


def build_sections(res: dict, figs: dict[str, Path]) -> list[Section]:
    """Turn the results of :func:`reproduce` into report sections."""
    paper = res["paper"]
    secs: list[Section] = []
    cfg = res["config"]
    s = Section("Set-up")
    s.paragraphs += [
        f"Vehicle **{cfg['vehicle']}**: {cfg['vehicle_description']}. Mass m = {cfg['m']} kg "
        f"({cfg['mass_assumption']}). Sample interval dt = {cfg['dt']} s, RK4, all initial conditions zero.",
        f"Sliding-mode switching gain eta = {cfg['eta']}, boundary layer phi = {cfg['phi']} (the paper "
        "gives neither; it writes tanh(s), i.e. phi = 1). Responsiveness (eq. 10) leaves out samples with "
        f"|d| < {cfg['epsilon']} max|d| (the number left out is given); the normalised form "
        "100 (1 - sum|d - a| / sum|d|) is given beside it in parentheses.",
        f"Test signals (Table 3): unit step, ramp t, parabola t^2/2 and sin t over {cfg['test_duration']} s; "
        "smoothing filter zeta = 1, omega_o = 2. auvtune "
        + cfg["version"]
        + (" -- QUICK run: coarser grids, figures are indicative only." if cfg["quick"] else "."),
    ]
    secs.append(s)

    # Table 2
    t2 = res["table2"]
    s = Section("Table 2: brute-force tuning under the four readings of the paper's error")
    s.paragraphs.append(
        "The paper minimises a 'sum of absolute error' without saying whether it is the bare sum over the "
        "samples (sae) or the integral (iae = sae dt), nor whether it tuned on the raw or the smoothed schedule. "
        "Each row was tuned under all four readings; every candidate is in `results.db`. A candidate on the edge "
        "of its range is flagged (edge): the range was too small."
    )
    header = [
        "controller",
        "reading",
        "candidates (excluded / failed)",
        "our optimum",
        "our min error",
        "paper optimum",
        "paper error",
        "difference",
        "same optimum?",
    ]
    rows = []
    for sub in ("surge", "heading", "diving"):
        pv = paper["table2"][sub]
        for name, r in t2[sub]["readings"].items():
            same = r["params"] is not None and np.allclose(
                np.abs(r["params"]), np.abs(pv["params"]), atol=1e-9
            )
            rows.append(
                [
                    sub,
                    name,
                    f"{r['candidates']} ({r['excluded']} / {r['failed']})",
                    fmt_params(r["params"]) + (" (edge)" if r.get("edge") else ""),
                    fmt(r["error"], 4),
                    fmt_params(pv["params"]),
                    fmt(pv["error"], 2),
                    fmt(r["error"] - pv["error"], 3) if r["error"] is not None else "-",
                    "yes" if same else "no",
                ]
            )
    s.tables.append(("Table 2 reproduced: ours / paper's / difference", header, rows))
    match_rows = []
    for sub in ("surge", "heading", "diving"):
        pv = paper["table2"][sub]
        best = min(
            t2[sub]["readings"].items(),
            key=lambda kv: (
                0
                if kv[1]["params"] is not None
                and np.allclose(np.abs(kv[1]["params"]), np.abs(pv["params"]), atol=1e-9)
                else 1,
                abs((kv[1]["error"] if kv[1]["error"] is not None else 1e300) - pv["error"]),
            ),
        )
        match_rows.append(
            [
                sub,
                best[0],
                fmt_params(best[1]["params"]),
                fmt(best[1]["error"], 4),
                fmt(pv["error"], 2),
            ]
        )
    s.tables.append(
        (
            "Reading that best reproduces each row (same optimum first, then closest minimum)",
            ["controller", "reading", "optimum", "min error", "paper error"],
            match_rows,
        )
    )
    for sub in ("surge", "heading", "diving"):
        if t2[sub].get("note"):
            s.paragraphs.append(f"**{sub}**: {t2[sub]['note']}")
    po = res["paper_optima"]
    rows = []
    for sub in ("surge", "heading", "diving"):
        r = po[sub]
        rows.append(
            [sub, fmt_params(r["params"]), r.get("design", "ok")]
            + [fmt(r[reading_name(e, sm)], 4) for e, sm in READINGS]
        )
    s.tables.append(
        (
            "The paper's optima evaluated under our model",
            ["controller", "paper optimum", "design"]
            + [reading_name(e, sm) for e, sm in READINGS],
            rows,
        )
    )
    secs.append(s)

    # Table 3
    s = Section("Table 3: responsiveness on the test signals")
    p3 = res["table3_params"]
    s.paragraphs.append(
        "Evaluated on the **combined vehicle of Fig. 1**: thrust allocation pinv(T) and all three controllers "
        "active, the channels not under test commanded to zero. Parameters: surge "
        f"{fmt_params(p3['surge'])}, heading {fmt_params(p3['heading'])}, diving {fmt_params(p3['diving'])} "
        f"({res['table3_params_note']}). Each cell: ours R_t % (normalised %) / paper / difference."
    )
    hdr = ["controller"] + list(SIGNALS)
    s.tables.append(
        ("Table 3 reproduced (combined vehicle)", hdr, _t3_rows(res["table3"]["combined"], paper))
    )
    s.tables.append(
        (
            "Same parameters on the subsystem models (each loop alone): R_t % (normalised %)",
            hdr,
            _t3_rows(res["table3"]["subsystem"], None),
        )
    )
    rows = []
    for sub in ("heading", "diving"):
        hf = res["table3"]["combined_feasible"][sub]
        hp = res["table3"]["combined"][sub]
        for kind in ("raw", "smoothed"):
            rows.append(
                [f"{sub}, paper x_d ({kind})"]
                + [f"{fmt(hp[kind][x]['R'])} ({fmt(hp[kind][x]['normalised'])})" for x in SIGNALS]
            )
            rows.append(
                [f"{sub}, feasible x_d ({kind})"]
                + [f"{fmt(hf[kind][x]['R'])} ({fmt(hf[kind][x]['normalised'])})" for x in SIGNALS]
            )
    s.tables.append(
        (
            "SMC loops: the 'paper' desired state of eqs. (7)-(8) against the 'feasible' one "
            "(heading: v_d from the sway model; diving: q_d, theta_d from the pitch model), combined vehicle",
            hdr,
            rows,
        )
    )
    ex_rows = []
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            ex_rows.append(
                [f"{sub} ({kind})"]
                + [str(res["table3"]["combined"][sub][kind][x]["excluded"]) for x in SIGNALS]
            )
    s.tables.append(
        (
            f"Samples left out of eq. (10) (|d| < epsilon max|d|), of {res['config']['test_samples']}",
            hdr,
            ex_rows,
        )
    )
    secs.append(s)

    # averages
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
        ("raw_overall", "overall, raw (abstract)", pa["raw_overall_abstract"]),
        ("raw_overall", "overall, raw (mean of paper's Table 3)", res["paper_raw_mean"]),
    ):
        rows.append([label, fmt(av[key]), fmt(avn[key]), fmt(avf[key]), f"{pv:.2f}"])
    s.tables.append(
        (
            "Mean responsiveness (%), combined vehicle",
            [
                "average",
                "ours, R_t eq. (10)",
                "ours, normalised",
                "ours, R_t with feasible x_d",
                "paper",
            ],
            rows,
        )
    )
    s.paragraphs.append(
        f"The abstract's {paper['averages']['raw_overall_abstract']:.2f} % for non-smooth signals is not the mean of "
        f"the paper's own Table 3 non-smooth cells, which is {res['paper_raw_mean']:.2f} %."
    )
    secs.append(s)

    # Fig. 2
    s = Section("Fig. 2: heading response and thrusts, raw and smoothed")
    f2 = res["figure2"]
    s.paragraphs.append(
        f"Table 2's heading schedule on the combined vehicle. Raw: peak |f| {fmt(f2['raw']['peak_thrust'], 1)} N, "
        f"total variation {fmt(f2['raw']['thrust_tv'], 1)} N; smoothed: peak |f| {fmt(f2['smoothed']['peak_thrust'], 1)} N, "
        f"total variation {fmt(f2['smoothed']['thrust_tv'], 1)} N."
    )
    s.images.append(
        (
            "Heading response (top) and thrusts f1..f5 (bottom) for the raw and the smoothed schedule",
            figs["fig2"],
        )
    )
    secs.append(s)

    # findings
    s = Section("Findings: which of the paper's claims hold here")
    rows = [
        [f["claim"], "HOLDS" if f["holds"] else "FAILS", f["evidence"]] for f in res["findings"]
    ]
    s.tables.append(("", ["claim", "here", "evidence (from this run)"], rows))
    s.paragraphs += res.get("explanations", [])
    secs.append(s)

    # sensitivity
    sen = res["sensitivity"]
    s = Section("Sensitivity: what the open assumptions do")
    rows = []
    for group, label in (("mass", "m (kg)"), ("eta", "eta"), ("desired", "heading x_d")):
        for val, d in sen[group].items():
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
                "surge [2,40] sae (smoothed sched.)",
                "heading [-0,-39,-40] iae (raw sched.)",
            ],
            rows,
        )
    )
    secs.append(s)

    if res.get("table1"):
        secs.append(table1_section(res["table1"]))
    if res.get("robust"):  # beyond the paper
        secs.append(robust_section(res["robust"], figs["fig2"].parent))

    s = Section("Run time per stage")
    s.tables.append(
        ("", ["stage", "seconds"], [[k, f"{v:.2f}"] for k, v in res["timing"].items()])
    )
    secs.append(s)
    return secs


def table1_section(t1: dict) -> Section:
    """Table 1 (system identification) section, from :func:`auvtune.sysid.reproduce_table1` output."""
    s = Section("Table 1: system identification on synthetic experiments")
    noise: dict = {}
    for r in t1.get("rows", []):  # each row's experiment measures its own outputs
        if isinstance(r.get("noise_std"), dict):
            noise.update(r["noise_std"])
    s.paragraphs.append(
        t1.get("description", "")
        + f" Excitation {t1.get('excitation')} at {t1.get('rate')} Hz, seed {t1.get('seed')}"
        + (
            f", sensor noise (std, SI units) {', '.join(f'{k} {v:g}' for k, v in noise.items())}"
            if noise
            else ""
        )
        + ". The fit is MATLAB compare's NRMSE, 100 (1 - ||y - y_hat|| / ||y - mean(y)||), averaged over the outputs. "
        "Parameters the data cannot separate from a partner are held (see docs/sysid.md)."
    )
    rows = []
    for r in t1.get("rows", []):
        est = r["estimates"]["sim"]
        se = r["std_errors"]["sim"]
        rows.append(
            [
                r["motion"],
                ", ".join(f"{k} = {v:g}" for k, v in r["initial"].items()),
                f"{fmt(r['fit_mean']['sim'], 1)} ({fmt(r['paper_fit'].get('sim'), 1)})",
                f"{fmt(r['fit_mean']['nlgreyest'], 1)} ({fmt(r['paper_fit'].get('nlgreyest'), 1)})",
                f"{fmt(r['fit_mean']['pem'], 1)} ({fmt(r['paper_fit'].get('pem'), 1)})",
                ", ".join(f"{k} = {est[k]:.4g} +- {se[k]:.2g}" for k in est),
                ", ".join(f"{k} = {v:g}" for k, v in r["true"].items()),
                ", ".join(f"{k}" for k in r["held"]) or "-",
            ]
        )
    s.tables.append(
        (
            "Ours (paper's in brackets): fit % of the initial guess (sim), the simulation-error "
            "estimator (nlgreyest) and the prediction-error estimator (pem); simulation-error "
            "estimates +- standard error",
            [
                "motion",
                "initial guess",
                "sim",
                "nlgreyest",
                "pem",
                "estimates",
                "truth (Table 1 final)",
                "held",
            ],
            rows,
        )
    )
    return s


def _r_only(tab: dict, key: str = "R") -> dict:
    return {
        sub: {k: {sig: d[key] for sig, d in row.items()} for k, row in t.items()}
        for sub, t in tab.items()
    }


def reproduce(
    out_dir: str | Path = "auvtune-report",
    vehicle: Vehicle | None = None,
    *,
    quick: bool = False,
    progress: ProgressFn | None = None,
    eta: float = DEFAULT_ETA,
    phi: float = DEFAULT_PHI,
    dt: float = 0.01,
    robust: bool = True,
) -> dict:
    """Reproduce the paper's experiments and write the report into ``out_dir``.

    ``robust`` adds the section beyond the paper (:func:`robust_study`),
    run after, and independent of, everything the paper's part computes.
    Returns the results dictionary written to ``results.json``.
    """
    v = vehicle or default_vehicle()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    paper = paper_values()
    watch = Stopwatch()
    say = progress or (lambda stage, frac: None)

    say("Table 2: brute-force tunings", 0.0)
    db = out / "results.db"
    t2 = table2(v, db, quick=quick, eta=eta, phi=phi, dt=dt, progress=say)
    watch.lap("table 2 (tuning)")

    say("paper optima under our model", 0.0)
    po = paper_optimum_under_model(v, paper, dt=dt)
    # Table 3 uses Table 2's optimised parameters. Surge and heading: the paper's optima
    # (valid designs here). Diving: the paper's optimum is degenerate under the design
    # checks, so our own optimum (integral reading, raw schedule) stands in.
    p3 = {
        "surge": list(paper["table2"]["surge"]["params"]),
        "heading": list(paper["table2"]["heading"]["params"]),
    }
    dive_key = reading_name("integral", False)
    p3["diving"] = list(t2["diving"]["readings"][dive_key]["params"])
    note = (
        "surge and heading: the paper's Table 2 optima; diving: the paper's optimum "
        f"{fmt_params(paper['table2']['diving']['params'])} is refused by the design checks "
        f"({po['diving'].get('design')}), so our diving optimum ({dive_key}) is used"
    )
    watch.lap("paper optima")

    say("Table 3", 0.0)
    t3 = {
        "combined": table3(v, p3, model="combined", eta=eta, phi=phi, dt=dt),
        "subsystem": table3(v, p3, model="subsystem", eta=eta, phi=phi, dt=dt),
        "combined_feasible": table3(
            v, p3, model="combined", desired="feasible", eta=eta, phi=phi, dt=dt
        ),
    }
    watch.lap("table 3")

    say("Fig. 2", 0.0)
    fig2 = figure2(v, p3, figdir / "fig2_heading.png", eta=eta, phi=phi, dt=dt)
    watch.lap("fig. 2")

    say("sensitivity runs", 0.0)
    sen = sensitivity(v, p3, dt=dt)
    watch.lap("sensitivity")

    t1 = None
    try:
        from . import sysid  # noqa: F401
    except ImportError:
        sysid = None
    if sysid is not None and hasattr(sysid, "reproduce_table1"):
        say("Table 1: identification", 0.0)
        # --quick: shorter experiments (30 s instead of each model's default)
        t1 = sysid.reproduce_table1(seed=0, duration=30.0 if quick else None)
        watch.lap("table 1 (identification)")

    rob = None
    if robust:  # beyond the paper: reads the paper's part, changes nothing in it
        say("beyond the paper: robust tuning on T200 thrusters", 0.0)
        # its own database: results.db holds Table 2's trials only
        rob = robust_study(
            v, out / "robust.db", figdir, t2=t2, paper=paper, quick=quick, progress=say, dt=dt
        )
        watch.lap("robust tuning")

    av = averages(t3["combined"])
    res = {
        "config": {
            "vehicle": v.name,
            "vehicle_description": v.description,
            "m": v.m,
            "mass_assumption": v.assumptions.get("m", "given in the vehicle file"),
            "dt": dt,
            "eta": eta,
            "phi": phi,
            "epsilon": Settings().epsilon,
            "test_duration": refmod.TEST_DURATION,
            "test_samples": int(round(refmod.TEST_DURATION / dt)) + 1,
            "quick": quick,
            "version": __version__,
        },
        "paper": paper,
        "paper_raw_mean": paper_table3_mean(paper, "raw"),
        "table2": t2,
        "paper_optima": po,
        "table3_params": p3,
        "table3_params_note": note,
        # results.json: table3.{surge,heading,diving}.{raw,smoothed}.{signal} in percent
        # (combined vehicle); the other models and every figure of each cell beside it.
        "table3": _r_only(t3["combined"]),
        "table3_normalised": _r_only(t3["combined"], "normalised"),
        "table3_subsystem": _r_only(t3["subsystem"]),
        "table3_feasible": _r_only(t3["combined_feasible"]),
        "table3_detail": t3,
        "averages": av,
        "figure2": fig2,
        "findings": findings(t3["combined"], paper),
        "explanations": explanations(t3, t2, po, sen, paper),
        "sensitivity": sen,
        "table1": t1,
        "robust": rob,
    }
    watch.lap("findings")
    res["timing"] = dict(watch.stages)
    res["timing"]["total"] = watch.total
    # The report renders the detailed Table 3 cells; results.json keeps both views.
    view = dict(res)
    view["table3"] = t3
    sections = build_sections(view, {"fig2": figdir / "fig2_heading.png"})
    title = "auvtune reproduction of Yusof et al.: brute-forced and smoothed AUV controllers"
    (out / "report.md").write_text(render_markdown(title, sections))
    (out / "report.html").write_text(render_html(title, sections))
    write_json(out / "results.json", res)
    return res


def explanations(t3: dict, t2: dict, po: dict, sen: dict, paper: dict) -> list[str]:
    """Trace the differences from the paper to modelling assumptions, citing this run's numbers."""
    out = []
    comb = t3["combined"]
    av = averages(comb)
    # 1. The diving optimum.
    out.append(
        f"**Diving optimum.** The paper's diving optimum {fmt_params(po['diving']['params'])} is refused by the "
        f"design checks here ({po['diving'].get('design')}): a second eigenvalue at -0.00001 leaves h almost "
        "orthogonal to the depth, so the controller would hardly see z_n. The literal Table 1 diving pair is nearly "
        "uncontrollable from Z alone (M_w = 0.0001), which also keeps our diving responsiveness "
        f"(mean raw {fmt(av['raw_diving'])} %, smoothed {fmt(av['smoothed_diving'])} %) away from the paper's "
        f"({np.mean([paper['table3']['diving']['raw'][s] for s in SIGNALS]):.2f} / {paper['averages']['smoothed_diving']:.2f} %)."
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
        out.append(
            "**Smoothing and eq. (10).** Where smoothing does not raise R_t "
            f"({', '.join(f'{a}/{b}' for a, b in sm_lower)}), the cause is the metric as much as the loop: the "
            "smoothed desired signal starts at 0 and grows slowly, so eq. (10) divides by small |d| on many early "
            "samples (see the table of left-out samples: the threshold only removes the smallest). "
            f"The normalised form, which weights samples by |d|, is higher with smoothing in {len(norm_up)} of these "
            f"{len(sm_lower)} cells."
        )
    # 3. Desired states.
    fav = averages(t3["combined_feasible"])
    feas = t3["combined_feasible"]["heading"]
    gains = [
        feas[k][s]["R"] - comb["heading"][k][s]["R"]
        for k in ("raw", "smoothed")
        for s in ("ramp", "parabolic", "sinusoid")
    ]
    out.append(
        "**Desired states (the largest single cause).** Eq. (7) implies v_d = 0, which the sway model cannot follow "
        "while r_d is not 0 (Y_r r couples yaw rate into sway), so ramps, parabolas and sinusoids keep a steady "
        f"error; with the 'feasible' desired state the heading R_t changes by {fmt(min(gains))} to {fmt(max(gains))} "
        "points on those signals. Eq. (8)'s diving target (z_dot_d, 0, 0, z_d) is not a trajectory of the model "
        "either (M_w w drives pitch), and the sliding surface sees depth only through |h_z| ~ 1e-4, so the small "
        "violation becomes a large depth error. With feasible desired states the smoothed means become "
        f"surge {fmt(fav['smoothed_surge'])} %, heading {fmt(fav['smoothed_heading'])} %, diving "
        f"{fmt(fav['smoothed_diving'])} % (paper: {paper['averages']['smoothed_surge']:.2f}, "
        f"{paper['averages']['smoothed_heading']:.2f}, {paper['averages']['smoothed_diving']:.2f} %)."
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
        "**Switching gain eta (not in the paper).** Mean R_t over all controllers, raw / smoothed: "
        + ", ".join(
            f"{fmt(e[k]['averages']['raw_overall'])} / {fmt(e[k]['averages']['smoothed_overall'])} % (eta = {k:g})"
            for k in ek
        )
        + f" (spread {fmt(spread['raw'])} / {fmt(spread['smoothed'])} points); the heading row's Table 2 error at "
        "[-0, -39, -40] (integral, raw schedule): "
        + ", ".join(f"{fmt(e[k]['table2_errors']['heading_raw']['iae'], 3)}" for k in ek)
        + ". eta / phi is the rate at which s returns to 0 after a jump of the reference, a pole the eigenvalue "
        "search does not move, so eta weighs on raw steps and on Table 2's raw-schedule errors. A smoothed "
        "reference starts at rest and the feed-forward h^T xdot_d keeps s at 0, so there eta hardly matters."
    )
    m = sen["mass"]
    mk = sorted(m)
    out.append(
        "**Mass m (not in the paper).** Mean smoothed R_t: "
        + ", ".join(f"{fmt(m[k]['averages']['smoothed_overall'])} % (m = {k:g} kg)" for k in mk)
        + "; surge [2, 40] sae on the smoothed schedule: "
        + ", ".join(f"{fmt(m[k]['table2_errors']['surge_smoothed']['sae'], 3)}" for k in mk)
        + ". The PI loop is insensitive to m (pole placement, eq. 6, contains m - X_udot, so the closed loop "
        "keeps its poles); the SMC loops with the 'paper' desired states are not, because m enters the sway and "
        "heave models whose infeasible targets set the steady errors "
        f"(spread of mean smoothed R_t over these masses: "
        f"{fmt(max(m[k]['averages']['smoothed_overall'] for k in mk) - min(m[k]['averages']['smoothed_overall'] for k in mk))} points)."
    )
    return out


# ---- beyond the paper: robust tuning on a realistic vehicle ----
#: Scenario whose time response the report plots (vehicle 0 = nominal, in the head current).
ROBUST_SHOWN_SCENARIO = 1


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
    """The robust sweeps: the PI and heading grids over the packaged 32 scenarios on T200 thrusters.

    For surge and heading: Table 2's grid (``quick``: accuracy 2) evaluated in
    every scenario of ``data/scenarios/realistic.toml`` (uncertainty x
    currents and thrust loss, sensor noise) on the vehicle with the packaged
    thruster model, ranked by the mean error (the study's reading of Table 2)
    and by the worst case; then the paper's optimum, this run's nominal
    optimum (ideal vehicle, ``t2``) and the robust optima side by side,
    scenario by scenario. Writes three figures per subsystem into ``figdir``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import search
    from .allocation import allocation_matrix
    from .plots import plot_response
    from .scenarios import RobustSpec, load_scenarios, per_candidate, run_scenarios
    from .thrusters import default_model

    say = progress or (lambda stage, frac: None)
    vt = v.with_thrusters(v.thrusters or default_model())
    scen = load_scenarios()
    out = {
        "db": Path(db).name,
        "scenarios": scen.to_dict(),
        "scenario_names": scen.scenario_names(),
        "scenario_table": scen.table(v),
        "thrusters": vt.thrusters.to_dict(),
        "subsystems": {},
        # what the five thrusters can give on each demanded axis alone (N, N m): ThrusterModel.force_interval
        "force_limits": {
            ax: list(vt.thrusters.force_interval(allocation_matrix(vt)[:, j]))
            for ax, j in (("X", 0), ("Z", 2), ("N", 5))
        },
    }
    for sub in ("surge", "heading"):
        say(f"robust {sub}: {scen.size} scenarios per candidate", 0.0)
        base = search.default_config(
            sub, dt=dt, vehicle=vt, **({"accuracy": 2.0} if quick else {})
        )
        studies = {}
        for stat in ("mean", "worst"):
            cfg = dataclasses.replace(base, robust=RobustSpec(scen, statistic=stat), table2=None)
            studies[stat] = search.run_study(
                cfg,
                db,
                f"robust-{sub}-{stat}{'-quick' if quick else ''}",
                progress=None,
                calibrate=False,
            )
        st = studies["mean"]
        reading = reading_name(base.error, base.reference.smooth)
        cands = {"paper": [float(x) for x in (paper or paper_values())["table2"][sub]["params"]]}
        nominal = ((t2 or {}).get(sub, {}).get("readings", {}).get(reading) or {}).get("params")
        if nominal is not None:
            cands["nominal"] = [float(x) for x in nominal]
        for stat, s_ in studies.items():
            b = s_.best()
            if b is not None:
                cands[f"robust_{stat}"] = [float(x) for x in b.params]
        names = list(cands)
        P = np.array([cands[n] for n in names])
        ev = search.Evaluator(st.config)
        res, _, _, _, _, _ = run_scenarios(ev, P)
        S, nP = scen.size, len(P)
        err = per_candidate(res.sae if base.error == "sum" else res.iae, nP)
        sat = per_candidate(res.time_in_saturation, nP)
        peak = per_candidate(res.thrust_peak.max(axis=1), nP)
        effort = per_candidate(res.thrust_integral_sq.sum(axis=1), nP)
        resp = per_candidate(res.responsiveness, nP)
        # the same candidates on the ideal vehicle in still water (what the paper's search saw)
        ideal = search.Evaluator(dataclasses.replace(base, vehicle=v, robust=None))(P, {})[0]
        rows = {}
        for i, n in enumerate(names):
            ok = np.isfinite(err[i])
            rows[n] = {
                "params": cands[n],
                "ideal_error": float(ideal["sae" if base.error == "sum" else "iae"][i]),
                "ideal_peak_thrust": float(ideal["thrust_peak"][i]),
                "error_mean": float(err[i].mean()) if ok.all() else math.inf,
                "error_worst": float(err[i].max()) if ok.all() else math.inf,
                "error_nominal_scenario": float(err[i, 0]),
                "worst_scenario": scen.scenario_names()[
                    int(np.nanargmax(np.where(ok, err[i], np.inf)))
                ],
                "responsiveness_mean": float(np.nanmean(resp[i])),
                "responsiveness_worst": float(np.nanmin(resp[i])),
                "peak_thrust": float(np.nanmax(peak[i])),
                "saturation_mean_s": float(np.nanmean(sat[i])),
                "saturation_worst_s": float(np.nanmax(sat[i])),
                "effort_mean": float(np.nanmean(effort[i])),
                "diverged_scenarios": int(np.sum(per_candidate(res.status, nP)[i] != OK)),
                "per_scenario": {
                    "error": err[i].tolist(),
                    "saturation_s": sat[i].tolist(),
                    "peak_thrust": peak[i].tolist(),
                },
            }
        front = st.pareto()
        c = st.counts()
        info = {
            "study": st.name,
            "grid": search.describe_grid(st.config),
            "candidates": c["candidates"],
            "ok": c["ok"],
            "diverged": c["diverged"],
            "error_reading": reading,
            "seconds": st.seconds,
            "candidate_scenario_runs": c["candidates"] * S,
            "rows": rows,
            "edges": st.edges(st.best()) if st.best() else [],
            "pareto": [
                {"params": list(t.params), "error": t.error, "effort": t.thrust_int_sq}
                for t in front
            ],
            "worst_case_study": studies["worst"].name,
        }
        # -- figures
        col = {"paper": "k", "nominal": "0.5", "robust_mean": "C0", "robust_worst": "C2"}
        lab = {
            "paper": "paper's optimum",
            "nominal": "nominal optimum (ideal vehicle)",
            "robust_mean": "robust optimum (mean)",
            "robust_worst": "robust optimum (worst case)",
        }
        # one marker per distinct parameter set, labelled with every role it has
        first: dict = {}
        for n in names:
            first.setdefault(tuple(cands[n]), []).append(n)
        plotted = [(ns[0], " = ".join(lab[m] for m in ns)) for ns in first.values()]
        fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
        x = np.arange(S)
        for j, (n, text) in enumerate(plotted):
            i = names.index(n)
            off = (j - len(plotted) / 2) * 0.12
            ax[0].semilogy(
                x + off, err[i], "o", color=col[n], ms=4, label=f"{text} {fmt_params(cands[n])}"
            )
            ax[1].plot(x + off, sat[i], "o", color=col[n], ms=4)
        for d in range(1, S // len(scen.disturbances)):
            for a in ax:
                a.axvline(d * len(scen.disturbances) - 0.5, color="0.85", lw=0.8)
        ax[0].set_ylabel(f"error ({reading})")
        ax[0].legend(fontsize=8, loc="best")
        ax[0].grid(alpha=0.3, which="both")
        ax[1].set_ylabel("time in saturation (s)")
        ax[1].set_xlabel(
            "scenario (vehicle sample x disturbance: still, head current, cross current, thrust loss)"
        )
        ax[1].grid(alpha=0.3)
        fig.suptitle(f"{sub}: the optima across the {S} scenarios (T200 thrusters)")
        fig.tight_layout()
        p_dist = figdir / f"robust_{sub}_scenarios.png"
        fig.savefig(p_dist, dpi=110)
        plt.close(fig)
        allt = [t for t in st.trials() if t.status == "ok"]
        fig, ax = plt.subplots(figsize=(7.5, 5.5))
        ax.loglog(
            [t.thrust_int_sq for t in allt],
            [t.error for t in allt],
            ".",
            color="0.75",
            ms=3,
            label=f"every candidate ({len(allt)})",
        )
        ax.loglog(
            [t["effort"] for t in info["pareto"]],
            [t["error"] for t in info["pareto"]],
            "-o",
            color="C3",
            ms=4,
            lw=1.2,
            label=f"Pareto front ({len(front)})",
        )
        for n, text in plotted:
            r = rows[n]
            if math.isfinite(r["error_mean"]):
                ax.loglog(
                    [r["effort_mean"]],
                    [r["error_mean"]],
                    "*",
                    color=col[n],
                    ms=13,
                    label=f"{text} {fmt_params(cands[n])}",
                )
        ax.set_xlabel(
            "thrust effort: integral of f^2 over the 5 thrusters, mean over scenarios (N^2 s)"
        )
        ax.set_ylabel(f"error ({reading}), mean over scenarios")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        ax.set_title(f"{sub}: error against thrust effort, {S} scenarios, T200 thrusters")
        fig.tight_layout()
        p_par = figdir / f"robust_{sub}_pareto.png"
        fig.savefig(p_par, dpi=110)
        plt.close(fig)
        shown = [n for n in ("paper", "robust_mean") if n in cands]
        arr = ev._scenario_arrays
        s0 = ROBUST_SHOWN_SCENARIO
        cfg = st.config
        rr = simulate(
            vt,
            sub,
            np.array([cands[n] for n in shown]),
            ev.refs[0],
            eta=cfg.eta,
            phi=cfg.phi,
            settings=cfg.settings,
            record=len(shown),
            vehicles=arr.vehicles[arr.veh_idx[s0]][None],
            disturbance=arr.tloss[s0],
            current=arr.current[s0],
            noise=arr.noise[s0],
        )
        p_resp = figdir / f"robust_{sub}_response.png"
        plot_response(
            [(f"{lab[n]} {fmt_params(cands[n])}", rr.trajectory(i)) for i, n in enumerate(shown)],
            p_resp,
            title=f"{sub} in scenario '{scen.scenario_names()[s0]}' on T200 thrusters",
            tracked="u" if sub == "surge" else "psi",
        )
        info["figures"] = {"scenarios": p_dist.name, "pareto": p_par.name, "response": p_resp.name}
        # what does it: each feature alone, on the nominal vehicle in still water
        th = vt.thrusters
        variants = {
            "ideal": (False, None),
            "limits only": (dataclasses.replace(th, lag=0.0), None),
            "lag only": (dataclasses.replace(th, limits=False), None),
            "limits and lag": (th, None),
            "sensor noise only": (False, arr.noise[0]),
            "limits, lag and noise": (th, arr.noise[0]),
        }
        info["ablation"] = {}
        for n in shown:
            row = {}
            for label, (thr, nz) in variants.items():
                r1 = simulate(
                    vt,
                    sub,
                    [cands[n]],
                    ev.refs[0],
                    eta=cfg.eta,
                    phi=cfg.phi,
                    settings=cfg.settings,
                    thrusters=thr,
                    noise=nz,
                )
                e1 = float((r1.sae if base.error == "sum" else r1.iae)[0])
                row[label] = {
                    "error": e1,
                    "status": r1.status_names[0],
                    "saturation_s": float(r1.time_in_saturation[0])
                    if r1.status[0] == OK
                    else None,
                    "effort": float(r1.thrust_integral_sq[0].sum())
                    if r1.status[0] == OK
                    else None,
                }
            info["ablation"][n] = row
        out["subsystems"][sub] = info
        say(f"robust {sub}", 1.0)
    out["explanations"] = robust_explanations(out)
    return out


def robust_explanations(rob: dict) -> list[str]:
    """Why the robust optimum differs from the paper's (or does not), from this run's numbers."""
    lag = rob["thrusters"]["lag"]
    fmax = max(rob["thrusters"]["max_forward"])
    fmin = min(rob["thrusters"]["max_reverse"])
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
                + f"The robust optimum is the paper's {fmt_params(pa['params'])}: on this grid the "
                "fastest design also copes best with the scenarios, so real thrusters and disturbances do not "
                "change the choice here."
            )
            continue
        ratio = (
            pa["error_mean"] / ro["error_mean"]
            if math.isfinite(pa["error_mean"]) and ro["error_mean"] > 0
            else math.inf
        )
        within = pa["ideal_peak_thrust"] <= min(fmax, -fmin)
        txt = (
            head
            + f"The paper's optimum {fmt_params(pa['params'])} peaks at {fmt(pa['ideal_peak_thrust'], 1)} N per "
            f"thruster on ideal thrusters ({'within' if within else 'beyond'} what a T200 gives: {fmax:.1f} N "
            f"forward, {-fmin:.1f} N reverse); the T200 also answers with a {lag:g} s lag. On real thrusters it spends {fmt(pa['saturation_mean_s'], 1)} s of the run in saturation on average "
            f"(worst {fmt(pa['saturation_worst_s'], 1)} s) and its mean error over the 32 scenarios is "
            f"{fmt(pa['error_mean'], 3)}, {ratio:.3g} times the robust optimum's {fmt(ro['error_mean'], 3)} "
            f"({fmt_params(ro['params'])}; worst case {fmt(pa['error_worst'], 3)} against {fmt(ro['error_worst'], 3)})."
        )
        ab = info.get("ablation", {}).get("paper")
        if ab:

            def one(label):
                x = ab[label]
                return "diverges" if x["status"] != "ok" else fmt(x["error"], 3)

            txt += (
                f" What does it, on the nominal vehicle in still water: error {one('ideal')} with ideal "
                f"thrusters, {one('limits only')} with the thrust limits alone, {one('lag only')} with the lag "
                f"alone, {one('limits and lag')} with both, {one('sensor noise only')} with sensor noise alone."
            )
            bad = {
                k: (math.inf if v["status"] != "ok" else v["error"])
                for k, v in ab.items()
                if k != "ideal"
            }
            worst_single = max(
                ("limits only", "lag only", "sensor noise only"), key=lambda k: bad[k]
            )
            txt += f" The single feature that hurts it most is the {worst_single.replace(' only', '')}."
        if sub == "surge":
            w_p, w_r = pa["params"][1], ro["params"][1]
            txt += (
                f" The PI places its closed-loop poles at omega_ns = {w_p:g} rad/s, {w_p * lag:.3g} times the "
                f"thrusters' corner frequency 1/T = {1 / lag:g} rad/s; eq. (6) does not know the lag, and with it "
                f"in the loop those poles move. The robust optimum keeps omega_ns = {w_r:g} rad/s"
                f"{', below' if w_r < 1 / lag else ', near'} the thrusters' bandwidth. Where the demand meets the "
                "limits, the integral of eq. (5) winds up (the paper's PI has no anti-windup)."
            )
        else:
            nlo, nhi = rob["force_limits"]["N"]
            txt += (
                f" The heading design with eigenvalues {fmt_params(pa['params'])} has large gains: the thrust it "
                f"asks for ({fmt(pa['ideal_peak_thrust'], 0)} N per thruster at its peak on ideal thrusters) is far "
                f"beyond a T200's {-fmin:.1f} N in reverse (the yaw thrusters f3, f4 together make "
                f"{nlo:.2f} to {nhi:.2f} N m), and with the lag and noise in the loop it "
                f"rings at the limits. The robust optimum {fmt_params(ro['params'])} keeps one slow eigenvalue "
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


def robust_section(rob: dict, figdir: Path) -> Section:
    """Report section: the paper's optimum and the robust optimum on the realistic vehicle."""
    s = Section("Beyond the paper: real thrusters, disturbances and robust tuning")
    th = rob["thrusters"]
    s.paragraphs.append(
        f"The paper tunes an ideal vehicle. Here the same grids (PI and heading, Table 2's ranges) are searched on "
        f"the same vehicle with five T200 thrusters ({max(th['max_forward']):.1f} N forward, "
        f"{min(th['max_reverse']):.1f} N reverse, first-order lag {th['lag']:g} s, {th['allocation']} allocation "
        f"{' > '.join(th['priority'])}), every candidate in each of {len(rob['scenario_names'])} scenarios: "
        f"{rob['scenarios']['uncertainty']['samples']} vehicle samples (sample 0 the nominal vehicle, the others every "
        f"coefficient within +-{rob['scenarios']['uncertainty']['percent']:g} %) times "
        f"{len(rob['scenarios']['disturbances'])} disturbance cases ("
        + "; ".join(
            f"{d['disturbance']}: {d['disturbance_detail']}"
            for d in rob["scenario_table"][: len(rob["scenarios"]["disturbances"])]
        )
        + "), with sensor noise on every state the controllers read (the same noise for every candidate). "
        "Candidates are ranked by the mean of the error over the scenarios (also by the worst case). "
        "See docs/realistic.md for the model."
    )
    for sub, info in rob["subsystems"].items():
        rows = []
        lab = {
            "paper": "paper's optimum (Table 2)",
            "nominal": "nominal optimum (ideal vehicle, this run)",
            "robust_mean": "robust optimum (mean)",
            "robust_worst": "robust optimum (worst case)",
        }
        for n, r in info["rows"].items():
            rows.append(
                [
                    lab[n],
                    fmt_params(r["params"]),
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
                f"{sub}: {info['grid']}; {info['candidates']:,} candidates x 32 scenarios = "
                f"{info['candidate_scenario_runs']:,} runs in {info['seconds']:.1f} s; error = {info['error_reading']}",
                [
                    "candidate",
                    "parameters",
                    "error, ideal vehicle",
                    "error, mean of 32",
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
        ab = info.get("ablation", {})
        if ab:
            labels = list(next(iter(ab.values())))
            s.tables.append(
                (
                    f"{sub}: one feature at a time, nominal vehicle in still water (error; time in saturation)",
                    ["candidate"] + labels,
                    [
                        [lab[n]]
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
            f"{sub}: the Pareto front of error against thrust effort (integral of f^2) has {len(front)} of "
            f"{info['ok']:,} candidates, from {fmt_params(front[0]['params'])} (least error, "
            f"{fmt(front[0]['error'], 3)} at {front[0]['effort']:.4g} N^2 s) to {fmt_params(front[-1]['params'])} "
            f"(least effort, {fmt(front[-1]['error'], 3)} at {front[-1]['effort']:.4g} N^2 s); "
            f"`auvtune results --db {rob.get('db', 'robust.db')} --study {info['study']} --pareto` prints it."
            if front
            else f"{sub}: no candidate succeeded in every scenario."
        )
        f = info["figures"]
        s.images.append(
            (
                f"{sub}: error (top, log scale) and time in saturation (bottom) of each optimum in each "
                "scenario",
                figdir / f["scenarios"],
            )
        )
        s.images.append(
            (
                f"{sub}: every candidate's mean error against its mean thrust effort, the Pareto front and "
                "the optima",
                figdir / f["pareto"],
            )
        )
        s.images.append(
            (
                f"{sub}: the paper's and the robust optimum in scenario '{rob['scenario_names'][ROBUST_SHOWN_SCENARIO]}'"
                " (response on top, applied thrusts below)",
                figdir / f["response"],
            )
        )
    s.paragraphs += rob.get("explanations", [])
    return s
