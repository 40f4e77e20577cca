"""Command-line interface: a thin layer over the library API.

Every deliberate error (:class:`~auvtune.errors.AuvtuneError`) becomes one line
on stderr and exit code 2; click's own usage errors also exit with 2.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from ._version import __version__
from . import reference as refmod
from .control import STATUS_NAMES
from .errors import AuvtuneError, ValidationError

console = Console()
err_console = Console(stderr=True)


def parse_floats(text: str, option: str) -> list[float]:
    """Parse ``"0,-39,-40"`` into floats, naming the option on failure."""
    try:
        vals = [float(x) for x in text.split(",") if x.strip() != ""]
    except ValueError:
        raise ValidationError(f"{option} = {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise ValidationError(f"{option} = {text!r}: expected comma-separated numbers")
    return vals


def emit_json(obj) -> None:
    """Print one strict JSON object (non-finite numbers as null)."""
    from .report import jsonable

    click.echo(json.dumps(jsonable(obj), allow_nan=False))


@click.group()
@click.version_option(__version__, prog_name="auvtune")
def cli():
    """auvtune: model, tune and check the motion controllers of a small AUV."""


# ----------------------------------------------------------------- vehicle show
@cli.group()
def vehicle():
    """Inspect vehicle files."""


@vehicle.command("show")
@click.argument("file", required=False, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def vehicle_show(file, as_json):
    """Print a vehicle's parameters and derived quantities (default: the paper's BlueROV)."""
    from .dynamics import SUBSYSTEMS, linear_model, thruster_matrix, velocity_model
    from .vehicle import SCHEMA, load_vehicle

    v = load_vehicle(file)
    lin = {}
    for s in SUBSYSTEMS:
        A, b = linear_model(v, s)
        lin[s] = {"A": A, "b": b, "eigenvalues": np.linalg.eigvals(A)}
    vel_eig = np.linalg.eigvals(velocity_model(v))
    if as_json:
        emit_json(
            {
                "name": v.name,
                "source": v.source,
                "parameters": v.parameters(),
                "W": v.W,
                "effective": v.effective,
                "assumptions": v.assumptions,
                "linear_models": {
                    s: {
                        "A": d["A"],
                        "b": d["b"],
                        "eigenvalues": [[float(e.real), float(e.imag)] for e in d["eigenvalues"]],
                    }
                    for s, d in lin.items()
                },
                "velocity_eigenvalues": [[float(e.real), float(e.imag)] for e in vel_eig],
                "thruster_matrix": thruster_matrix(v),
                "thruster_model": None
                if v.thrusters is None
                else {**v.thrusters.to_dict(), "force_limits": _force_limits(v)},
            }
        )
        return
    console.print(f"[bold]{v.name}[/bold]  ({v.source})")
    if v.description:
        console.print(v.description)
    t = Table(title="Parameters", show_lines=False)
    t.add_column("section")
    t.add_column("parameters")
    for sec, fields in SCHEMA.items():
        t.add_row(sec, "  ".join(f"{f}={getattr(v, f):g}" for f in fields))
    console.print(t)
    for k, text in v.assumptions.items():
        console.print(f"[yellow]assumption[/yellow] {k}: {text}")
    t = Table(title="Effective masses and inertias (eqs. 2-4 denominators)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for k, val in v.effective.items():
        t.add_row(k, f"{val:.6g}")
    t.add_row("W = m g", f"{v.W:.6g}")
    console.print(t)
    for s, d in lin.items():
        with np.printoptions(precision=4, suppress=True):
            console.print(f"[bold]{s}[/bold] linear model x_dot = A x + b u")
            console.print(
                f"A =\n{d['A']}\nb = {d['b']}\neigenvalues = {np.round(d['eigenvalues'], 5)}"
            )
    stable = bool(np.all(vel_eig.real < 0))
    console.print(
        f"velocity states (u, v, w, p, q, r) open-loop eigenvalues: "
        f"{np.round(vel_eig.real, 4)} -> {'stable' if stable else 'NOT stable'}"
    )
    with np.printoptions(precision=3, suppress=True):
        console.print(f"thruster matrix T (eq. 9), tau = T f:\n{thruster_matrix(v)}")
    if v.thrusters is None:
        console.print(
            _esc(
                "thrusters: ideal (unlimited, instant; add a [thruster_model] table for real ones)"
            )
        )
        return
    m = v.thrusters
    same = len(set(m.f_min)) == 1 and len(set(m.f_max)) == 1

    def limits(x):
        return f"{x[0]:.4g}" if same else "[" + ", ".join(f"{y:.4g}" for y in x) + "]"

    console.print(
        _esc(
            f"thrusters: {m.curve or 'custom'}, f_i from {limits(m.f_min)} to {limits(m.f_max)} N"
            f"{'' if m.limits else ' (limits off)'}, lag {m.lag:g} s, dead band {m.dead_band:g} N, "
            f"{m.allocation} allocation"
            + (f" {' > '.join(m.priority)}" if m.allocation == "priority" else "")
        )
    )
    for ax, (lo, hi) in _force_limits(v).items():
        console.print(f"  {ax} alone: {lo:.4g} .. {hi:.4g} {'N m' if ax == 'N' else 'N'}")


def _force_limits(v) -> dict:
    """What the thrusters can give on each demanded axis alone (ThrusterModel.force_limits)."""
    from .allocation import allocation_matrix

    return v.thrusters.force_limits(allocation_matrix(v))


# -------------------------------------------------------------------- simulate
@cli.command()
@click.argument("subsystem", type=click.Choice(["surge", "heading", "diving"]))
@click.option(
    "--params",
    "params_text",
    required=True,
    help="Design parameters: zeta_s,omega_ns (surge); h_h1,h_h2,h_h3 (heading); "
    "h_d1,h_d2,h_d3,h_d4 (diving). Use --params=-0,-39,-40 for negatives.",
)
@click.option(
    "--signal",
    default="schedule",
    show_default=True,
    help="schedule (Table 2), step, ramp, parabolic or sinusoid.",
)
@click.option("--smooth", is_flag=True, help="Pass the reference through the smoothing filter.")
@click.option(
    "--omega-o", default=2.0, show_default=True, type=float, help="Smoothing filter omega_o."
)
@click.option("--eta", default=None, type=float, help="SMC switching gain eta (default 1).")
@click.option(
    "--phi",
    default=None,
    type=float,
    help="SMC boundary layer phi (default 1, the paper's tanh(s)).",
)
@click.option(
    "--dt", default=0.01, show_default=True, type=float, help="Controller sample interval (s)."
)
@click.option(
    "--substeps", default=1, show_default=True, type=int, help="Plant integration steps per dt."
)
@click.option("--method", default="rk4", show_default=True, type=click.Choice(["rk4", "euler"]))
@click.option(
    "--duration",
    default=None,
    type=float,
    help="Duration (s); default 30 for the schedule, 10 for test signals.",
)
@click.option(
    "--desired",
    default="paper",
    show_default=True,
    type=click.Choice(["paper", "feasible"]),
    help="Heading desired state: as eq. (7) implies, or with the feasible sway v_d.",
)
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Vehicle TOML file (default: the paper's BlueROV).",
)
@click.option(
    "--thrusters",
    default=None,
    help="'t200', 'ideal' or a TOML file with [thruster_model] (default: the vehicle file's, else ideal).",
)
@click.option(
    "--current",
    "current_text",
    default=None,
    metavar="V_N,V_E,V_D",
    help="Constant ocean current in the NED frame (m/s), e.g. --current=-0.2,0,0.",
)
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=click.Path(file_okay=False),
    help="Write trajectory.csv and response.png here.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def simulate(
    subsystem,
    params_text,
    signal,
    smooth,
    omega_o,
    eta,
    phi,
    dt,
    substeps,
    method,
    duration,
    desired,
    vehicle_file,
    thrusters,
    current_text,
    out_dir,
    as_json,
):
    """Simulate one controller of SUBSYSTEM (surge, heading, diving) and print its figures."""
    from .control import DEFAULT_ETA, DEFAULT_PHI
    from .engine import Settings
    from .simulation import check_params, trajectory_columns
    from .simulation import simulate as run
    from .vehicle import load_vehicle

    v = load_vehicle(vehicle_file)
    params = check_params(subsystem, parse_floats(params_text, "--params"))
    if signal not in refmod.SIGNALS:
        raise ValidationError(
            f"--signal = {signal!r}: expected one of {', '.join(refmod.SIGNALS)}"
        )
    settings = Settings(dt=dt, substeps=substeps, method=method, desired=desired)
    ref = refmod.make(signal, subsystem, dt=dt, duration=duration, smooth=smooth, omega_o=omega_o)
    eta = DEFAULT_ETA if eta is None else eta
    phi = DEFAULT_PHI if phi is None else phi
    if thrusters is not None:  # without the option: the vehicle file's thrusters, else ideal
        v = _thrusters_option(thrusters, v)
    current = None
    if current_text is not None:
        current = parse_floats(current_text, "--current")
        if len(current) != 3:
            raise ValidationError(
                f"--current = {current_text!r}: expected three numbers V_N,V_E,V_D (m/s)"
            )
    res = run(
        v, subsystem, params, ref, eta=eta, phi=phi, settings=settings, record=1, current=current
    )
    summary = res.summary(0)
    if subsystem != "surge":
        from .control import design_smc

        d = design_smc(v, subsystem, params)
        summary["design_reason"] = d.reason(0)
        summary["k"] = d.k[0].tolist()
        summary["h"] = d.h[0].tolist()
    out = {
        "subsystem": subsystem,
        "params": params[0].tolist(),
        "signal": signal,
        "smoothed": smooth,
        "eta": eta if subsystem != "surge" else None,
        "phi": phi if subsystem != "surge" else None,
        "dt": dt,
        "duration": float((ref.steps - 1) * dt),
        "vehicle": v.name,
        "thrusters": "ideal" if v.thrusters is None else v.thrusters.to_dict(),
        "current": current,
        **summary,
    }
    if out_dir and res.status[0] != 1:
        from .plots import plot_response

        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        tr = res.trajectory(0)
        cols = trajectory_columns(subsystem) + tuple(c for c in tr if c.endswith("_applied"))
        with (d / "trajectory.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for row in zip(*(tr[c] for c in cols)):
                w.writerow([f"{x:.10g}" for x in row])
        tracked = {"surge": "u", "heading": "psi", "diving": "z_n"}[subsystem]
        label = (
            f"{subsystem} {signal}{' (smoothed)' if smooth else ''}, params {params[0].tolist()}"
        )
        plot_response([(label, tr)], d / "response.png", tracked=tracked)
        out["files"] = [str(d / "trajectory.csv"), str(d / "response.png")]
    if as_json:
        emit_json(out)
    if res.status[0] == 1:
        # A set that cannot be designed is bad input for a single simulation.
        from .errors import DesignError

        raise DesignError(
            f"--params = {params[0].tolist()}: design failed: {summary.get('design_reason')}"
        )
    if as_json:
        return
    t = Table(title=f"{subsystem} on {signal}{' (smoothed)' if smooth else ''}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    t.add_row("status", STATUS_NAMES[int(res.status[0])])
    t.add_row("sum of |e| over samples (sae)", f"{summary['sae']:.6g}")
    t.add_row("integral of |e| (iae = sae dt)", f"{summary['iae']:.6g}")
    t.add_row("responsiveness eq. (10) %", f"{summary['responsiveness']:.4g}")
    t.add_row(
        "  excluded near-zero samples", f"{summary['excluded_samples']} of {summary['samples']}"
    )
    t.add_row("normalised responsiveness %", f"{summary['normalised_responsiveness']:.4g}")
    t.add_row("peak |f_i| (N)", ", ".join(f"{x:.4g}" for x in summary["peak_thrust"]))
    t.add_row(
        "total variation of f_i (N)",
        ", ".join(f"{x:.4g}" for x in summary["thrust_total_variation"]),
    )
    if v.thrusters is not None:
        t.add_row("time in saturation (s)", f"{summary['time_in_saturation']:.4g}")
    console.print(t)
    for f in out.get("files", []):
        console.print(f"wrote {f}")


# ---- reproduce (report) ----
@cli.command()
@click.option(
    "--out",
    "out_dir",
    default="auvtune-report",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Directory for report.html, report.md, results.json, results.db and figures.",
)
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Vehicle TOML file (default: the paper's BlueROV).",
)
@click.option(
    "--quick", is_flag=True, help="Coarser grids for a fast look (figures indicative only)."
)
@click.option("--eta", default=None, type=float, help="SMC switching gain eta (default 1).")
@click.option("--phi", default=None, type=float, help="SMC boundary layer phi (default 1).")
def reproduce(out_dir, vehicle_file, quick, eta, phi):
    """Reproduce the paper's Tables 2-3 and Fig. 2 and write a report beside the paper's numbers."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .control import DEFAULT_ETA, DEFAULT_PHI
    from .report import reproduce as run
    from .vehicle import load_vehicle

    v = load_vehicle(vehicle_file)
    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task("starting", total=None)

        def progress(stage, frac):
            bar.update(task, description=stage)

        res = run(
            out_dir,
            v,
            quick=quick,
            progress=progress,
            eta=DEFAULT_ETA if eta is None else eta,
            phi=DEFAULT_PHI if phi is None else phi,
        )
    from .report import SIGNALS, fmt, fmt_params

    paper = res["paper"]
    t = Table(title="Table 2: our optimum (reading that reproduces the row) vs the paper's")
    for c in ("controller", "reading", "ours", "min error", "paper", "paper error"):
        t.add_column(c)
    for sub in ("surge", "heading", "diving"):
        r = res["table2"][sub]
        t.add_row(
            sub,
            r["reading"],
            fmt_params(r["params"]),
            fmt(r["error"], 4),
            fmt_params(paper["table2"][sub]["params"]),
            f"{paper['table2'][sub]['error']:.2f}",
        )
    console.print(t)
    t = Table(title="Table 3: responsiveness R_t % on the combined vehicle, ours / paper")
    t.add_column("controller")
    for s in SIGNALS:
        t.add_column(s, justify="right")
    for sub in ("surge", "heading", "diving"):
        for kind in ("raw", "smoothed"):
            t.add_row(
                f"{sub} ({kind})",
                *[
                    f"{fmt(res['table3'][sub][kind][s])} / {paper['table3'][sub][kind][s]:.2f}"
                    for s in SIGNALS
                ],
            )
    console.print(t)
    for f in res["findings"]:
        mark = "[green]holds[/green]" if f["holds"] else "[red]does not hold[/red]"
        console.print(f"{f['claim']}: {mark} ({f['evidence']})")
    t = Table(title="Time per stage")
    t.add_column("stage")
    t.add_column("s", justify="right")
    for k, val in res["timing"].items():
        t.add_row(k, f"{val:.2f}")
    console.print(t)
    console.print(f"report: {Path(out_dir) / 'report.html'}")


# ---- tune / results (search) ----
def _parse_range(text: str, option: str) -> tuple[float, float]:
    """``"0:-40"`` -> (0.0, -40.0)."""
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise ValidationError(f"{option} = {text!r}: expected LO:HI, e.g. 0:-40") from None


def _parse_grids(items, subsystem: str) -> tuple[dict, dict]:
    """Repeated ``NAME=START:STOP:STEP`` -> (design-parameter grids, extra searched parameters)."""
    from .search import EXTRA_PARAMS
    from .simulation import PARAM_NAMES

    names = PARAM_NAMES[subsystem]
    extras = EXTRA_PARAMS if subsystem != "surge" else ("omega_o",)
    params, search = {}, {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValidationError(f"--grid = {item!r}: expected NAME=START:STOP:STEP")
        if name not in names and name not in extras:
            raise ValidationError(
                f"--grid {name}: unknown parameter of {subsystem}: expected one of "
                f"{', '.join(names + tuple(extras))}"
            )
        bits = spec.split(":")
        try:
            if len(bits) != 3:
                raise ValueError
            triple = tuple(float(b) for b in bits)
        except ValueError:
            raise ValidationError(
                f"--grid {name} = {spec!r}: expected START:STOP:STEP, e.g. 0:-10:0.5"
            ) from None
        (params if name in names else search)[name] = triple
    return params, search


def _say(text: str) -> None:
    """Print without wrapping: a result line stays one line (and greppable) in any terminal."""
    console.print(text, soft_wrap=True)


def _say_err(text: str) -> None:
    err_console.print(text, soft_wrap=True)


def _esc(text: str) -> str:
    """Escape rich markup: Table 2's ``[h_h1, h_h2, h_h3]`` is not a style tag."""
    from rich.markup import escape

    return escape(text)


def _paper_line(cfg, negative: bool) -> str | None:
    from .search import format_params

    t2 = cfg.table2
    if not t2:
        return None
    return (
        f"paper (Table 2): {t2['error']:g} at {format_params(cfg.names, t2['params'], negative)}"
    )


def _param_cells(study, tr) -> tuple[str, str]:
    """Column header (the parameter names, Table 2's form) and a trial's values (and searched extras)."""
    names, _, values = tr.label(study.negative).partition(" = ")
    if tr.extras and study.config.grid.search:
        values += "  " + ", ".join(
            f"{n}={v:g}" for n, v in tr.extras.items() if n in study.config.grid.search
        )
    return f"{names} =", values


def _ranking_table(study, k: int, level: int | None = None) -> Table:
    cfg = study.config
    title = (
        f"{study.name}: {cfg.subsystem}, error = {'sum of |e| over samples' if cfg.error == 'sum' else 'integral of |e| (sum x dt)'}"
        f", {'smoothed' if cfg.reference.smooth else 'raw'} {cfg.reference.signal}"
    )
    if cfg.robust is not None:
        title += f"; {cfg.robust.label} over {cfg.robust.scenarios.size} scenarios"
    trials = list(study.top(k, level=level))
    head = _param_cells(study, trials[0])[0] if trials else "parameters"
    levels = len(study.levels) > 1 if hasattr(study, "levels") else True
    cols = ["rank", head, "error", "sae", "iae", "R_t %", "peak |f| N"] + (
        ["level"] if levels else []
    )
    rows = [
        [
            str(i),
            _esc(_param_cells(study, tr)[1]),
            f"{tr.error:.6g}",
            f"{tr.sae:.6g}",
            f"{tr.iae:.6g}",
            "-" if tr.responsiveness is None else f"{tr.responsiveness:.2f}",
            "-" if tr.thrust_peak is None else f"{tr.thrust_peak:.4g}",
            str(tr.level),
        ][: len(cols)]
        for i, tr in enumerate(trials, 1)
    ]
    return _table(title, cols, rows, left=head)


def _table(title: str, cols, rows, left: str) -> Table:
    """A rich table whose values never get cut: each column at least as wide as its longest value (headers
    may wrap on a narrow terminal)."""
    t = Table(title=title)
    for j, c in enumerate(cols):
        t.add_column(
            _esc(c),
            justify="left" if c == left else "right",
            min_width=max([len(r[j]) for r in rows] + [1]),
        )
    for r in rows:
        t.add_row(*r)
    return t


def _print_study(study, k: int, level: int | None = None) -> None:
    c = study.counts()
    console.print(_ranking_table(study, k, level))
    _say(
        f"candidates {c['candidates']:,} of {c['expected']:,}"
        f"{'' if c['complete'] else ' (incomplete: run tune again to resume)'}; ok {c['ok']:,}, "
        f"design failed {c['failed']:,}, diverged {c['diverged']:,}; left out by the constraint "
        f"{c['excluded']:,}; {study.seconds:.1f} s of compute"
    )
    b = study.best()
    if b is None:
        _say("[red]no candidate succeeded[/red]")
        return
    edges = study.edges(b)
    if edges:
        _say(
            f"[yellow]optimum on the edge of its range[/yellow]: {_esc('; '.join(edges))}: "
            "the range may be too small to contain the optimum"
        )
    ref = study.refinement()
    if ref:
        for lv in ref["levels"]:
            from .search import format_params

            best = (
                "-"
                if lv["best_params"] is None
                else (
                    f"{format_params(study.config.names, lv['best_params'], study.negative)}  {lv['best_error']:.6g}"
                )
            )
            _say(
                f"level {lv['level']} ({lv['kind']}, accuracy {lv['accuracy']:g}, {lv['count']:,} "
                f"candidates): {_esc(best)}"
            )
        if "gap" in ref:
            same = (
                "found the exhaustive optimum"
                if ref["found_exhaustive_optimum"]
                else "missed the exhaustive optimum"
            )
            _say(
                f"refinement {same}: gap {ref['gap']:.3g} ({ref['refined_best_error']:.6g} vs "
                f"{ref['exhaustive_best_error']:.6g})"
            )
    line = _paper_line(study.config, study.negative)
    if line:
        _say(_esc(f"ours: {b.error:.4g} at {b.label(study.negative)}   {line}"))


def _study_config(study_file, subsystem: str):
    """The study file's configuration (its subsystem must be SUBSYSTEM) or Table 2's row."""
    from . import search

    if not study_file:
        return search.default_config(subsystem)
    cfg = search.load_config(study_file)
    if cfg.subsystem != subsystem:
        raise ValidationError(
            f"--study-file {study_file}: subsystem = {cfg.subsystem!r}: expected {subsystem!r}"
        )
    return cfg


def _run_with_bar(cfg, db, study_name, plan, label: str, quiet: bool, levels: bool = False, **kw):
    """``search.run_study`` behind a progress bar (candidates/s, ETA) on stderr; Ctrl-C says how to resume."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from . import search

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]:>8,.0f} candidates/s"),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
        disable=quiet,
    ) as bar:
        task = bar.add_task(label, total=plan.candidates, rate=0.0)

        def progress(p):
            desc = f"{label} level {p.level + 1}/{p.levels}" if levels else label
            bar.update(task, completed=p.done, total=p.total, rate=p.rate, description=desc)

        try:
            return search.run_study(cfg, db, study_name, progress=progress, plan=plan, **kw)
        except KeyboardInterrupt:
            _say_err(
                f"interrupted: every finished chunk is in {db}; run the same command to resume"
            )
            raise


@cli.command()
@click.argument("subsystem", type=click.Choice(["surge", "heading", "diving"]))
@click.option("--accuracy", type=float, default=None, help="Grid step (Table 2's accuracy).")
@click.option(
    "--range", "range_text", default=None, help="LO:HI of the design parameters, e.g. 0:-40."
)
@click.option(
    "--enumerate",
    "mode",
    default=None,
    type=click.Choice(["combinations", "product", "multiset"]),
    help="Sets of distinct values, ordered tuples, or sets with repeats.",
)
@click.option(
    "--constraint",
    default=None,
    type=click.Choice(["zero", "none"]),
    help="zero: only eigenvalue sets with exactly one zero (default for SMC); none: all, refusals recorded.",
)
@click.option(
    "--grid",
    "grids",
    multiple=True,
    metavar="NAME=START:STOP:STEP",
    help="Per-parameter grid (implies product) or an extra searched parameter (eta, phi, omega_o). Repeatable.",
)
@click.option(
    "--error",
    default=None,
    type=click.Choice(["sum", "integral"]),
    help="Ranking error: bare sum of |e| over the samples, or its integral (sum x dt).",
)
@click.option(
    "--smooth/--raw",
    default=None,
    help="Track the smoothed or the raw reference (default: the study's).",
)
@click.option(
    "--signal", default=None, help="schedule (Table 2), step, ramp, parabolic or sinusoid."
)
@click.option("--duration", default=None, type=float, help="Reference duration (s).")
@click.option("--omega-o", default=None, type=float, help="Smoothing filter omega_o.")
@click.option("--eta", default=None, type=float, help="SMC switching gain eta.")
@click.option("--phi", default=None, type=float, help="SMC boundary layer phi.")
@click.option(
    "--desired",
    default=None,
    type=click.Choice(["paper", "feasible"]),
    help="Heading desired state.",
)
@click.option("--dt", default=None, type=float, help="Controller sample interval (s).")
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Vehicle TOML file (default: the paper's BlueROV).",
)
@click.option(
    "--refine",
    "refine",
    default=None,
    type=float,
    metavar="COARSE",
    help="Coarse-to-fine: complete grid at COARSE, refined down to --accuracy.",
)
@click.option(
    "--no-refine", is_flag=True, help="The complete grid at --accuracy (diving's default refines)."
)
@click.option("--keep", default=None, type=int, help="Refinement: best cells refined per level.")
@click.option(
    "--moves",
    default=None,
    type=int,
    help="Refinement: re-centrings per step while the best moves (default 3).",
)
@click.option(
    "--verify",
    is_flag=True,
    help="Refinement: also run the complete fine grid and report the gap.",
)
@click.option(
    "--study-file", default=None, type=click.Path(dir_okay=False), help="TOML study file."
)
@click.option(
    "--db", default="auvtune.db", show_default=True, help="Results database (SQLite file)."
)
@click.option(
    "--study", "study_name", default=None, help="Study name (default: subsystem and config hash)."
)
@click.option(
    "--executor", default="local", show_default=True, type=click.Choice(["local", "dask"])
)
@click.option("--scheduler", default=None, help="dask scheduler address (with --executor dask).")
@click.option(
    "--max-candidates",
    default=None,
    type=int,
    help="Refuse grids larger than this (default 5,000,000).",
)
@click.option("--chunk-size", default=None, type=int, help="Candidates per chunk (commit unit).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def tune(
    subsystem,
    accuracy,
    range_text,
    mode,
    constraint,
    grids,
    error,
    smooth,
    signal,
    duration,
    omega_o,
    eta,
    phi,
    desired,
    dt,
    vehicle_file,
    refine,
    no_refine,
    keep,
    moves,
    verify,
    study_file,
    db,
    study_name,
    executor,
    scheduler,
    max_candidates,
    chunk_size,
    as_json,
):
    """Brute-force search of SUBSYSTEM's design parameters (the paper's steps 1-11), stored in --db.

    Defaults are Table 2's rows. Running the same command again resumes the study.
    """
    from . import search

    cfg = _study_config(study_file, subsystem)
    params, extra = _parse_grids(grids, subsystem)
    if refine is not None and no_refine:
        raise ValidationError(f"--refine = {refine:g} with --no-refine: expected one of them")
    if executor == "dask" and not scheduler:
        raise ValidationError(
            "--scheduler = None: expected ADDRESS (e.g. tcp://host:8786) with --executor dask"
        )
    if subsystem == "surge" and (eta is not None or phi is not None):
        raise ValidationError(
            "--eta/--phi for surge: expected heading or diving (the PI has no eta, phi)"
        )
    over = dict(
        accuracy=accuracy,
        range=_parse_range(range_text, "--range") if range_text else None,
        enumerate=mode,
        constraint=constraint,
        params=params or None,
        search=extra or None,
        error=error,
        smooth=smooth,
        signal=signal,
        duration=duration,
        omega_o=omega_o,
        eta=eta,
        phi=phi,
        desired=desired,
        dt=dt,
        vehicle=vehicle_file,
    )
    if no_refine:
        over["refine"] = None
    elif refine is not None:
        over["refine"] = refine
    cfg = cfg.replace(**over)
    if keep is not None or moves is not None or verify:
        cfg = cfg.replace(keep=keep, moves=moves, verify=True if verify else None)
    search.check_study_name(cfg, db, study_name)
    plan = search.make_plan(cfg, max_candidates or search.DEFAULT_MAX_CANDIDATES)
    if not as_json:
        for line in plan.lines():
            _say_err(_esc(f"pre-flight: {line}"))
    study = _run_with_bar(
        cfg,
        db,
        study_name,
        plan,
        subsystem,
        as_json,
        levels=True,
        executor=executor,
        scheduler=scheduler,
        chunk_size=chunk_size,
    )
    summary = study.summary()
    if as_json:
        emit_json({**summary, "db": str(db), "preflight": plan.as_dict()})
        return
    _print_study(study, 10)
    run = study.stats
    ev = max(run["evaluated"], 1)
    _say(
        f"this run: {run['evaluated']:,} candidates in {run['seconds']:.2f} s "
        f"({run['evaluated'] / max(run['seconds'], 1e-9):,.0f}/s; design {ev / max(run['design_s'], 1e-9):,.0f}/s, "
        f"simulation {ev / max(run['simulate_s'], 1e-9):,.0f}/s, storage {ev / max(run['storage_s'], 1e-9):,.0f}/s)"
        f"; study {study.name!r} in {db}"
    )


@cli.command()
@click.option("--db", required=True, help="Results database written by `auvtune tune`.")
@click.option(
    "--study",
    "study_name",
    default=None,
    help="Study name (default: every study in the database).",
)
@click.option("--top", "k", default=10, show_default=True, type=int, help="How many to rank.")
@click.option("--level", default=None, type=int, help="Only this refinement level.")
@click.option(
    "--csv",
    "csv_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Export every trial here.",
)
@click.option(
    "--pareto",
    is_flag=True,
    help="Also print the Pareto front of error against thrust effort.",
)
@click.option(
    "--effort",
    default=None,
    type=click.Choice(["int_sq", "tv"]),
    help="Effort of --pareto: integral of f^2 or total variation (default: the study's, else int_sq).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def results(db, study_name, k, level, csv_file, pareto, effort, as_json):
    """Rank a study's candidates ascending by error (step 11) and export its trials."""
    from . import search

    if k < 1:
        raise ValidationError(f"--top = {k}: expected a positive integer")
    studies = [search.load_study(db, study_name)] if study_name else search.list_studies(db)
    if not studies:
        raise ValidationError(
            f"--db = {db!r}: no study: expected a database written by `auvtune tune`"
        )
    if csv_file:
        n = 0
        # one header: the parameters' own names, or p1..p4 and a names column when studies differ
        same = len({s.config.names for s in studies}) == 1
        width = max(len(s.config.names) for s in studies)
        pcols = (
            list(studies[0].config.names)
            if same
            else [f"p{j + 1}" for j in range(width)] + ["names"]
        )
        with open(csv_file, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "study",
                    "level",
                    "index",
                    *pcols,
                    "eta",
                    "phi",
                    "omega_o",
                    "sae",
                    "iae",
                    "responsiveness",
                    "normalised_responsiveness",
                    "excluded_samples",
                    "status",
                    "reason",
                    "thrust_peak",
                    "thrust_tv",
                    "thrust_int_sq",
                ]
            )
            for s in studies:
                pad = (
                    []
                    if same
                    else [""] * (width - len(s.config.names)) + [" ".join(s.config.names)]
                )
                for tr in s.trials(level):
                    w.writerow(
                        [
                            s.name,
                            tr.level,
                            tr.index,
                            *tr.params,
                            *pad,
                            *[tr.extras.get(x, "") for x in ("eta", "phi", "omega_o")],
                            *[
                                "" if v is None else v
                                for v in (
                                    tr.sae,
                                    tr.iae,
                                    tr.responsiveness,
                                    tr.normalised_responsiveness,
                                    tr.excluded_samples,
                                )
                            ],
                            tr.status,
                            tr.reason or "",
                            *[
                                "" if v is None else v
                                for v in (tr.thrust_peak, tr.thrust_tv, tr.thrust_int_sq)
                            ],
                        ]
                    )
                    n += 1
    if as_json:
        emit_json(
            {
                "studies": [
                    {
                        **s.summary(),
                        "top": [t.as_dict() for t in s.top(k, level)],
                        **(
                            {"pareto": [t.as_dict() for t in s.pareto(effort, level)]}
                            if pareto
                            else {}
                        ),
                    }
                    for s in studies
                ],
                **({"csv": csv_file, "rows": n} if csv_file else {}),
            }
        )
        return
    for s in studies:
        _print_study(s, k, level)
        if pareto:
            _print_pareto(s, effort, level)
    if csv_file:
        _say(f"wrote {n:,} rows to {csv_file}")


# ---- identify / experiment (sysid) ----
SYSID_MODELS = ("surge", "heave", "roll", "pitch", "yaw", "heading", "diving")


def _sysid_pairs(items, option: str, parse) -> dict:
    """``NAME=VALUE`` options (repeatable, or comma-separated) into a dict."""
    out = {}
    for item in items:
        for part in str(item).split(","):
            if not part.strip():
                continue
            name, eq, value = part.partition("=")
            if not eq or not name.strip():
                raise ValidationError(f"{option} {part!r}: expected NAME=VALUE")
            out[name.strip()] = parse(value.strip(), f"{option} {part!r}")
    return out


def _sysid_float(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValidationError(f"{where}: expected a number") from None


def _sysid_range(text: str, where: str) -> tuple[float, float]:
    lo, colon, hi = text.partition(":")
    if not colon:
        raise ValidationError(f"{where}: expected NAME=LOWER:UPPER (e.g. N_rdot=-5:5)")
    return (
        float("-inf") if lo.strip() in ("", "-inf") else _sysid_float(lo, where),
        float("inf") if hi.strip() in ("", "inf") else _sysid_float(hi, where),
    )


@cli.command("experiment")
@click.option(
    "--model", required=True, type=click.Choice(SYSID_MODELS), help="Table 1 row to excite."
)
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="The true vehicle (default: the paper's BlueROV, Table 1's final estimates).",
)
@click.option(
    "--excitation",
    default="prbs",
    show_default=True,
    type=click.Choice(["steps", "prbs", "multisine"]),
)
@click.option("--duration", default=None, type=float, help="Seconds (default: the model's, 120).")
@click.option("--rate", default=50.0, show_default=True, type=float, help="Sampling rate (Hz).")
@click.option(
    "--noise",
    default="realistic",
    show_default=True,
    help="Sensor noise std: 'realistic' (0.01 m/s, 0.01 rad/s, 0.5 deg, 1 cm), one number in SI "
    "units for every output, or OUTPUT=STD,...",
)
@click.option("--seed", default=0, show_default=True, type=int, help="Seeds excitation and noise.")
@click.option(
    "--inputs",
    "inputs_kind",
    default="forces",
    show_default=True,
    type=click.Choice(["forces", "thrusts", "pwm"]),
    help="Log generalised forces, thrusts f1..f5 or T200 PWM pwm1..pwm5 (whole microseconds).",
)
@click.option(
    "--amplitude", multiple=True, metavar="INPUT=VALUE", help="Input amplitude (N or N m)."
)
@click.option(
    "--out",
    "out_file",
    required=True,
    type=click.Path(dir_okay=False),
    help="The log CSV to write.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def experiment_cmd(
    model,
    vehicle_file,
    excitation,
    duration,
    rate,
    noise,
    seed,
    inputs_kind,
    amplitude,
    out_file,
    as_json,
):
    """Write a synthetic log of MODEL: excitation, simulation, sensor noise (test identifiability first)."""
    from . import sysid
    from .sysid import write_log
    from .vehicle import load_vehicle

    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    exp = sysid.experiment(
        m,
        v,
        excitation=excitation,
        duration=duration,
        rate=rate,
        noise=noise,
        seed=seed,
        amplitude=_sysid_pairs(amplitude, "--amplitude", _sysid_float),
        pwm=inputs_kind == "pwm",
    )
    tr = exp.truth
    comments = [
        f"auvtune experiment: model {m.name} ({m.title}), {excitation}, {exp.samples} samples at {rate:g} Hz, "
        f"seed {seed}",
        f"vehicle: {v.name} ({v.source}); inputs {', '.join(m.inputs)} amplitude "
        + ", ".join(f"{k} = {a:g}" for k, a in tr["amplitude"].items()),
        "sensor noise std: " + ", ".join(f"{k} = {s:g}" for k, s in tr["noise_std"].items()),
        "true parameters: " + ", ".join(f"{k} = {val:g}" for k, val in tr["parameters"].items()),
    ]
    if m.overrides:
        comments.append(
            "model assumptions: " + ", ".join(f"{k} = {val:g}" for k, val in m.overrides.items())
        )
    write_log(out_file, exp, inputs=inputs_kind, forces=m.inputs, vehicle=v, comments=comments)
    info = {
        "out": out_file,
        "model": m.name,
        "samples": exp.samples,
        "rate": rate,
        "excitation": excitation,
        "seed": seed,
        "inputs": inputs_kind,
        "noise_std": tr["noise_std"],
        "true_parameters": tr["parameters"],
        "amplitude": tr["amplitude"],
    }
    if as_json:
        emit_json(info)
        return
    click.echo(
        f"wrote {out_file}: {m.title}, {excitation}, {exp.samples} samples at {rate:g} Hz, "
        f"noise " + ", ".join(f"{k} {s:g}" for k, s in tr["noise_std"].items())
    )


@cli.command("identify")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@click.option(
    "--model", required=True, type=click.Choice(SYSID_MODELS), help="Table 1 row to fit."
)
@click.option(
    "--method",
    default="both",
    show_default=True,
    type=click.Choice(["sim", "pem", "both"]),
    help="sim: simulation error (nlgreyest-like); pem: k-step prediction error (pem-like).",
)
@click.option(
    "--map",
    "maps",
    multiple=True,
    metavar="[FILE:]COL=FIELD[*FACTOR]",
    help="Which log column is which field (time, time_ns, f1..f5, pwm1..pwm5, X..N, u..r, z_n).",
)
@click.option(
    "--free",
    "free",
    multiple=True,
    metavar="NAME",
    help="Parameter to estimate (repeat; default: the model's).",
)
@click.option(
    "--bound", "bounds", multiple=True, metavar="NAME=LO:HI", help="Bounds of a free parameter."
)
@click.option(
    "--initial",
    "initial",
    multiple=True,
    metavar="NAME=VALUE",
    help="Starting value of a free parameter, or the value of a fixed one.",
)
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Values of the parameters not freed (default: the paper's BlueROV).",
)
@click.option(
    "--horizon", default=1, show_default=True, type=int, help="pem prediction horizon (samples)."
)
@click.option("--dt", default=None, type=float, help="Grid interval for joining topic files (s).")
@click.option(
    "--max-gap", default=None, type=float, help="Split the log at gaps longer than this (s)."
)
@click.option(
    "--out",
    "out_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Write the identified vehicle TOML (with provenance) here.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def identify_cmd(
    logs,
    model,
    method,
    maps,
    free,
    bounds,
    initial,
    vehicle_file,
    horizon,
    dt,
    max_gap,
    out_file,
    as_json,
):
    """Estimate MODEL's parameters from LOGS (CSV files or directories of topic CSVs, one per experiment)."""
    from rich.markup import escape

    from . import sysid
    from .sysid import load_experiments
    from .vehicle import load_vehicle

    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    exps = load_experiments(
        list(logs), list(maps), outputs=m.outputs, dt=dt, max_gap=max_gap, vehicle=v
    )
    free_list = [p.strip() for item in free for p in item.split(",") if p.strip()] or None
    res = sysid.identify(
        exps,
        m,
        method=method,
        free=free_list,
        vehicle=v,
        horizon=horizon,
        bounds=_sysid_pairs(bounds, "--bound", _sysid_range),
        initial=_sysid_pairs(initial, "--initial", _sysid_float),
    )
    written = None
    if out_file:
        sysid.identified_vehicle(res, logs=logs).save(out_file)
        written = out_file
    if as_json:
        emit_json(
            {
                **{k: val for k, val in res.items() if k != "estimators"},
                "logs": list(logs),
                "table1_row": sysid.table1_row(res),
                "vehicle_file": written,
            }
        )
        return
    row = sysid.table1_row(res)
    t = Table(title=f"Table 1 row: {escape(m.title)} ({len(exps)} experiment(s))")
    for c in (
        "Motion",
        "Initial guessed values",
        "sim",
        "nlgreyest",
        "pem",
        "Final estimated values",
    ):
        t.add_column(c, justify="right" if c in ("sim", "nlgreyest", "pem") else "left")

    def pct(x):
        return "-" if x != x else f"{x:.1f}"

    t.add_row(
        escape(row["motion"]),
        escape(row["initial"]),
        pct(row["sim"]),
        pct(row["nlgreyest"]),
        pct(row["pem"]),
        escape(row["final"] + f"  ({row['final_method']})"),
    )
    console.print(t)
    d = Table(title="Estimates (95 % intervals from the Jacobian)")
    d.add_column("parameter")
    d.add_column("initial", justify="right")
    for meth in res["methods"]:
        d.add_column(f"{meth} estimate +- std error [95 %]", justify="right")
    for p in res["free"]:
        cells = [p, f"{res['initial'][p]:.5g}"]
        for meth in res["methods"]:
            est, se = res["estimates"][meth][p], res["std_errors"][meth][p]
            lo, hi = res["conf_int"][meth][p]
            cells.append(
                f"{est:.5g} +- {se:.2g} [{lo:.4g}, {hi:.4g}]"
                if se == se and se != float("inf")
                else f"{est:.5g} (not identifiable)"
            )
        d.add_row(*map(escape, cells))
    first = res["methods"][0]
    for name in res["combinations"][first]:
        cells = [name, ""]
        for meth in res["methods"]:
            c = res["combinations"][meth].get(name, {})
            ok = c.get("identifiable")
            cells.append(
                f"{c['estimate']:.5g} +- {c['std_error']:.2g}" if ok else "not identifiable"
            )
        d.add_row(*map(escape, cells))
    console.print(d)
    f = Table(title="NRMSE fit % per output (MATLAB compare: 100 (1 - |y - yhat| / |y - mean y|))")
    f.add_column("output")
    cols = ["initial"] + res["methods"]
    for c in cols:
        f.add_column(
            {"initial": "initial (sim)", "sim": "nlgreyest-like", "pem": "pem-like"}[c],
            justify="right",
        )
    for o in res["outputs"]:
        f.add_row(o, *[pct(res["fit"][c][o]) for c in cols])
    console.print(f)
    for meth in res["methods"]:
        for w in res["warnings"][meth]:
            console.print(f"[yellow]warning[/yellow] ({meth}): {escape(w)}")
    console.print(
        "noise std estimated: "
        + "; ".join(
            f"{meth}: " + ", ".join(f"{k} {s:.3g}" for k, s in res["noise_std"][meth].items())
            for meth in res["methods"]
        )
    )
    if written:
        console.print(f"wrote {written}")


# ---- realistic vehicle / robust ----
def _thrusters_option(text, vehicle):
    """``--thrusters``: 'ideal', 't200' or a TOML file with [thruster_model]; None: the vehicle file's, else t200."""
    from .thrusters import default_model, load_model

    if text is None:
        return (
            vehicle if vehicle.thrusters is not None else vehicle.with_thrusters(default_model())
        )
    if text == "ideal":
        return vehicle.with_thrusters(None)
    return vehicle.with_thrusters(load_model(text))


def _print_pareto(study, effort=None, level=None) -> None:
    """The Pareto front of error against thrust effort, ascending error."""
    front = study.pareto(effort, level)
    eff = effort or (study.config.robust.effort if study.config.robust is not None else "int_sq")
    label = {"int_sq": "integral f^2 (N^2 s)", "tv": "total variation (N)"}[eff]
    head = _param_cells(study, front[0])[0] if front else "parameters"
    rows = [
        [
            _esc(_param_cells(study, tr)[1]),
            f"{tr.error:.6g}",
            f"{tr.thrust_int_sq if eff == 'int_sq' else tr.thrust_tv:.6g}",
            "-" if tr.thrust_peak is None else f"{tr.thrust_peak:.4g}",
            "-" if tr.responsiveness is None else f"{tr.responsiveness:.2f}",
        ]
        for tr in front
    ]
    t = _table(
        f"{study.name}: Pareto front, error against thrust effort ({len(front)} candidates)",
        [head, "error", f"effort: {label}", "peak |f| N", "R_t %"],
        rows,
        left=head,
    )
    console.print(t)


@cli.command("robust")
@click.argument("subsystem", type=click.Choice(["surge", "heading", "diving"]))
@click.option(
    "--scenarios",
    default="realistic",
    show_default=True,
    help="Scenario set: 'realistic' (the packaged 32) or a TOML file (docs/realistic.md).",
)
@click.option(
    "--statistic",
    default="mean",
    show_default=True,
    type=click.Choice(["mean", "worst", "percentile"]),
    help="Rank by the mean, the worst case or a percentile of the error over the scenarios.",
)
@click.option(
    "--percentile",
    default=90.0,
    show_default=True,
    type=float,
    help="With --statistic percentile.",
)
@click.option(
    "--effort",
    default="int_sq",
    show_default=True,
    type=click.Choice(["int_sq", "tv"]),
    help="Second objective of the Pareto front: integral of f^2 or total variation.",
)
@click.option(
    "--thrusters",
    default=None,
    help="'t200', 'ideal' or a TOML file with [thruster_model] (default: the vehicle file's, else t200).",
)
@click.option(
    "--vehicle",
    "vehicle_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="Vehicle TOML file (default: the paper's BlueROV).",
)
@click.option("--accuracy", type=float, default=None, help="Grid step (Table 2's accuracy).")
@click.option(
    "--range", "range_text", default=None, help="LO:HI of the design parameters, e.g. 0:-40."
)
@click.option(
    "--grid",
    "grids",
    multiple=True,
    metavar="NAME=START:STOP:STEP",
    help="Per-parameter grid or an extra searched parameter (eta, phi, omega_o). Repeatable.",
)
@click.option(
    "--error", default=None, type=click.Choice(["sum", "integral"]), help="Error measure."
)
@click.option("--smooth/--raw", default=None, help="Track the smoothed or the raw reference.")
@click.option("--eta", default=None, type=float, help="SMC switching gain eta.")
@click.option(
    "--study-file",
    default=None,
    type=click.Path(dir_okay=False),
    help="TOML study file (its [robust] table, if any, wins over --scenarios/--statistic/--effort).",
)
@click.option(
    "--db", default="auvtune.db", show_default=True, help="Results database (SQLite file)."
)
@click.option(
    "--study", "study_name", default=None, help="Study name (default: subsystem and config hash)."
)
@click.option("--max-candidates", default=None, type=int, help="Refuse grids larger than this.")
@click.option(
    "--chunk-size", default=None, type=int, help="Candidates per chunk (each runs every scenario)."
)
@click.option(
    "--executor", default="local", show_default=True, type=click.Choice(["local", "dask"])
)
@click.option("--scheduler", default=None, help="dask scheduler address (with --executor dask).")
@click.option("--top", "k", default=10, show_default=True, type=int, help="How many to rank.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def robust_cmd(
    subsystem,
    scenarios,
    statistic,
    percentile,
    effort,
    thrusters,
    vehicle_file,
    accuracy,
    range_text,
    grids,
    error,
    smooth,
    eta,
    study_file,
    db,
    study_name,
    max_candidates,
    chunk_size,
    executor,
    scheduler,
    k,
    as_json,
):
    """Robust brute-force search: SUBSYSTEM's grid, every candidate over a scenario set.

    Each candidate runs in every scenario (vehicle samples x currents and thrust
    loss, with sensor noise) on real thrusters, and is ranked by --statistic of
    its error; the ranking and the Pareto front of error against thrust effort
    are printed. Defaults: Table 2's grid, the packaged 32 scenarios, T200 thrusters.
    """
    import dataclasses

    from . import search
    from .scenarios import RobustSpec, load_scenarios
    from .vehicle import load_vehicle

    if k < 1:
        raise ValidationError(f"--top = {k}: expected a positive integer")
    cfg = _study_config(study_file, subsystem)
    if subsystem == "surge" and eta is not None:
        raise ValidationError("--eta for surge: expected heading or diving (the PI has no eta)")
    params, extra = _parse_grids(grids, subsystem)
    veh = load_vehicle(vehicle_file) if vehicle_file else cfg.vehicle
    rs = cfg.robust or RobustSpec(
        load_scenarios(scenarios), statistic=statistic, percentile=percentile, effort=effort
    )
    cfg = cfg.replace(
        accuracy=accuracy,
        range=_parse_range(range_text, "--range") if range_text else None,
        params=params or None,
        search=extra or None,
        error=error,
        smooth=smooth,
        eta=eta,
        vehicle=_thrusters_option(thrusters, veh),
        robust=rs,
    )
    cfg = dataclasses.replace(
        cfg, table2=None
    )  # Table 2's figures are the ideal vehicle's, not this study's
    search.check_study_name(cfg, db, study_name)
    plan = search.make_plan(cfg, max_candidates or search.DEFAULT_MAX_CANDIDATES)
    if not as_json:
        _say_err(
            _esc(
                f"pre-flight: {rs.scenarios.size} scenarios per candidate ({rs.scenarios.name}), ranked by "
                f"the {rs.label} of the error; thrusters: "
                + (
                    "ideal"
                    if cfg.vehicle.thrusters is None
                    else f"{cfg.vehicle.thrusters.curve or 'custom'}, lag {cfg.vehicle.thrusters.lag:g} s, "
                    f"{cfg.vehicle.thrusters.allocation} allocation"
                )
            )
        )
        for line in plan.lines():
            _say_err(_esc(f"pre-flight: {line}"))
    study = _run_with_bar(
        cfg,
        db,
        study_name,
        plan,
        f"{subsystem} robust",
        as_json,
        chunk_size=chunk_size,
        executor=executor,
        scheduler=scheduler,
    )
    if as_json:
        emit_json(
            {
                **study.summary(),
                "db": str(db),
                "statistic": rs.statistic,
                "scenarios": rs.scenarios.size,
                "pareto": [t.as_dict() for t in study.pareto()],
            }
        )
        return
    _print_study(study, k)
    _print_pareto(study)
    _say(
        f"study {study.name!r} in {db}: `auvtune results --db {db} --study {study.name} --pareto` shows it again"
    )


@cli.group("scenarios")
def scenarios_grp():
    """Scenario sets of the robust search."""


@scenarios_grp.command("show")
@click.argument("file", required=False, default="realistic")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def scenarios_show(file, as_json):
    """Print a scenario set (default: the packaged 'realistic' one) scenario by scenario."""
    from .scenarios import load_scenarios
    from .vehicle import default_vehicle

    s = load_scenarios(file)
    rows = s.table(default_vehicle())
    if as_json:
        emit_json({"scenarios": s.to_dict(), "table": rows})
        return
    t = Table(
        title=f"{s.name}: {s.size} scenarios ({s.uncertainty.samples} vehicle samples x "
        f"{len(s.disturbances)} disturbance cases){', sensor noise' if s.noise.on else ''}"
    )
    for c in ("scenario", "vehicle sample", "disturbance", "what"):
        t.add_column(c)
    for r in rows:
        t.add_row(
            str(r["scenario"]),
            str(r["vehicle_sample"]),
            _esc(r["disturbance"]),
            _esc(r["disturbance_detail"]),
        )
    console.print(t)
    if s.description:
        _say(_esc(s.description))


def main(argv=None) -> None:
    """Entry point: run the CLI, turning auvtune errors into one line and exit code 2."""
    try:
        cli.main(args=argv, prog_name="auvtune", standalone_mode=False)
    except click.exceptions.Abort:
        err_console.print("aborted")
        sys.exit(130)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(2 if exc.exit_code == 2 else exc.exit_code)
    except AuvtuneError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
