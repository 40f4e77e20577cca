"""``auvtune experiment``, ``auvtune identify``, ``auvtune validate``: synthetic logs,
grey-box identification from logs, and a check on logs not fitted on."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich.markup import escape
from rich.table import Table

from .. import sysid
from ..errors import ValidationError
from ..plots import plot_compare, plot_residual_correlation
from ..validation import Real, check, invalid
from ..vehicle import load_vehicle
from .app import cli
from .options import INTEGER, NUMBER, Checked, OutputPath, declared, option, options, read_value
from .output import apart, console, emit_json, say, say_err, show_table


def _sysid_pairs(items, option: str, parse) -> dict:
    """``NAME=VALUE`` options (repeatable, or comma-separated) into a dict."""
    out = {}
    for item in items:
        for part in str(item).split(","):
            if not part.strip():
                continue
            name, eq, value = part.partition("=")
            if not eq or not name.strip():
                raise invalid(option, part, "NAME=VALUE")
            out[name.strip()] = parse(value.strip(), f"{option} {name.strip()}")
    return out


def _sysid_number(text: str, field: str) -> float:
    """A number for the identification to check (it names the parameter when it refuses)."""
    return check(field, read_value(text, NUMBER), NUMBER)


def _sysid_range(text: str, field: str) -> tuple[float, float]:
    """``LOWER:UPPER``; an empty side (or -inf, inf) leaves it open."""
    lo, colon, hi = text.partition(":")
    if not colon:
        raise invalid(field, text, "LOWER:UPPER (e.g. N_rdot=-5:5)")
    return (
        float("-inf") if lo.strip() in ("", "-inf") else _sysid_number(lo, field),
        float("inf") if hi.strip() in ("", "inf") else _sysid_number(hi, field),
    )


@cli.command("experiment", short_help="Write a synthetic identification log of a model.")
@options(
    "--model",
    option(
        "--vehicle",
        help="The true vehicle (default: the paper's BlueROV, Table 1's final estimates).",
    ),
)
@click.option("--excitation", default="prbs", show_default=True, type=declared("--excitation"))
@click.option(
    "--duration",
    default=None,
    type=Checked(NUMBER),
    help="Seconds (default: the model's, 120).",
)
@click.option(
    "--rate", default=50.0, show_default=True, type=Checked(NUMBER), help="Sampling rate (Hz)."
)
@click.option(
    "--noise",
    default="realistic",
    show_default=True,
    help="Sensor noise std: 'realistic' (0.01 m/s, 0.01 rad/s, 0.5 deg, 1 cm), one number in SI "
    "units for every output, or OUTPUT=STD,...",
)
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=Checked(INTEGER),
    help="Seeds excitation and noise.",
)
@click.option(
    "--inputs",
    "inputs_kind",
    default="forces",
    show_default=True,
    type=declared("--inputs"),
    help="Log generalised forces, thrusts f1..f5 or T200 PWM pwm1..pwm5 (whole microseconds).",
)
@click.option(
    "--amplitude", multiple=True, metavar="INPUT=VALUE", help="Input amplitude (N or N m)."
)
@click.option(
    "--out",
    "out_file",
    required=True,
    type=OutputPath(),
    help="The log CSV to write.",
)
@option("--json")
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
    """Write a synthetic log of MODEL: excitation, simulation, sensor noise (test
    identifiability first)."""
    amplitude = _sysid_pairs(amplitude, "--amplitude", _sysid_number)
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
        amplitude=amplitude,
        pwm=inputs_kind == "pwm",
    )
    tr = exp.truth
    comments = [
        f"auvtune experiment: model {m.name} ({m.title}), {excitation}, {exp.samples} samples "
        f"at {rate:g} Hz, seed {seed}",
        f"vehicle: {v.name} ({v.source}); inputs {', '.join(m.inputs)} amplitude "
        + ", ".join(f"{k} = {a:g}" for k, a in tr["amplitude"].items()),
        "sensor noise std: " + ", ".join(f"{k} = {s:g}" for k, s in tr["noise_std"].items()),
        "true parameters: " + ", ".join(f"{k} = {val:g}" for k, val in tr["parameters"].items()),
    ]
    if m.overrides:
        comments.append(
            "model assumptions: " + ", ".join(f"{k} = {val:g}" for k, val in m.overrides.items())
        )
    sysid.write_log(
        out_file, exp, inputs=inputs_kind, forces=m.inputs, vehicle=v, comments=comments
    )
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


def _log_options(f):
    """The options that say how logs are read (identify, validate)."""
    for deco in reversed(
        [
            click.option(
                "--map",
                "maps",
                multiple=True,
                metavar="[FILE:]COL=FIELD[*FACTOR]",
                help="Which log column is which field (time, time_ns, f1..fn, pwm1..pwmn, "
                "cmd_surge.. and gain through the vehicle's mixer, X..N, u..r, z_n); COL[i]: "
                "element i of an array-valued column.",
            ),
            click.option(
                "--where",
                "wheres",
                multiple=True,
                metavar="COL=TEXT|COL>NUMBER",
                help="Use only the rows that pass (repeat: all must): COL=TEXT, COL!=TEXT, "
                "COL>NUMBER (>=, <, <=), e.g. mode=hold:DY, depth_m>0.2. Rows left out split "
                "the log like a gap.",
            ),
            click.option(
                "--derive-window",
                default=sysid.logs.DERIVE_WINDOW,
                show_default=True,
                type=Checked(NUMBER),
                help="Window (s) of the Savitzky-Golay derivative of an output the log lacks "
                "(r from psi, w from z_n).",
            ),
            click.option(
                "--dt",
                default=None,
                type=Checked(NUMBER),
                help="Grid interval for joining topic files (s).",
            ),
            click.option(
                "--max-gap",
                default=None,
                type=Checked(NUMBER),
                help="Split the log at gaps longer than this (s).",
            ),
        ]
    ):
        f = deco(f)
    return f


_DELAY_HELP = "Input delay: the vehicle acts on each command this much later (whole samples)."


#: An input delay (s): at most a minute (longer is a unit mistake).
_DELAY = Real(lo=0.0, hi=60.0, unit="s", desc="a delay in [0, 60] s, or auto")


_VALIDATE_DELAY = Real(lo=0.0, hi=60.0, unit="s", desc="a delay in [0, 60] s")


def _recorded_delay(v, model: str) -> float:
    """The input delay a vehicle file's identification of ``model`` found (0 if none)."""
    prov = v.provenance
    if prov.get("model") != model or "input_delay_s" not in prov:
        return 0.0
    # a hand-edited value is refused, not dropped: the fit would silently run without it
    return check(
        "provenance.input_delay_s", prov["input_delay_s"], _VALIDATE_DELAY, source=v.source
    )


def _log_notes(exps) -> list[str]:
    """What reading the logs did to them (rows left out or repeated, segments dropped,
    rates derived), each note once."""
    return list(dict.fromkeys(n for e in exps for n in e.notes))


def _say_log_notes(exps, what: str = "") -> None:
    for n in _log_notes(exps):
        say_err(f"note{what}: {escape(n)}")


def _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap, delay=0.0):
    return sysid.load_experiments(
        list(logs),
        list(maps),
        outputs=m.outputs,
        dt=dt,
        max_gap=max_gap,
        vehicle=v,
        where=list(wheres),
        derive_window=derive_window,
        delay=delay,
    )


def _one_log_per_holdout(args: list[str], logs) -> None:
    """Refuse a log typed right after ``--holdout``'s value: ``--holdout a b`` holds out
    ``a`` and fits ``b`` (the option takes one log; the shell cannot tell), which would put
    a log meant as held out into the fit without a word."""
    fitted = {str(x) for x in logs}
    for i, arg in enumerate(args[:-1]):
        if arg.startswith("--holdout="):
            value, nxt = arg.split("=", 1)[1], args[i + 1]
        elif arg == "--holdout" and i + 2 < len(args):
            value, nxt = args[i + 1], args[i + 2]
        else:
            continue
        if nxt in fitted:
            raise invalid(
                "--holdout",
                value,
                f"one log per --holdout ({nxt!r} after it would be fitted, not held out): "
                "repeat --holdout for each held-out log, or give the logs to fit before it",
            )


@cli.command("identify", short_help="Identify a model's parameters from logs (grey box).")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@option("--model", help="Table 1 row to fit.")
@click.option(
    "--method",
    default="both",
    show_default=True,
    type=declared("identify --method"),
    help="sim: simulation error (nlgreyest-like); pem: k-step prediction error (pem-like).",
)
@click.option(
    "--free",
    "free",
    multiple=True,
    metavar="NAME",
    help="Parameter to estimate (repeat; default: the model's).",
)
@click.option(
    "--bound",
    "bounds",
    multiple=True,
    metavar="NAME=LO:HI",
    help="Bounds of a free parameter (replace its physical ones; -inf and inf allowed).",
)
@click.option(
    "--physical/--no-physical",
    default=True,
    show_default=True,
    help="Keep each axis physical where its start is: effective mass >= 1 % of the rigid "
    "body's, damping derivatives <= 0.",
)
@click.option(
    "--initial",
    "initial",
    multiple=True,
    metavar="NAME=VALUE",
    help="Starting value of a free parameter, or the value of a fixed one.",
)
@option("--vehicle", help="Values of the parameters not freed (default: the paper's BlueROV).")
@click.option(
    "--horizon",
    default=1,
    show_default=True,
    type=Checked(INTEGER),
    help="pem prediction horizon (samples).",
)
@click.option(
    "--out",
    "out_file",
    default=None,
    type=OutputPath(),
    help="Write the identified vehicle TOML (with provenance) here.",
)
@_log_options
@click.option(
    "--substeps",
    default="auto",
    show_default=True,
    metavar="N|auto",
    help="RK4 steps per sample of the simulated model. auto: 1, 2, 4, ... until halving "
    "the step no longer moves the fitted model's simulation (a coarse log's stiff fit "
    "would otherwise fit the integrator's error).",
)
@click.option(
    "--delay",
    default="0",
    show_default=True,
    metavar="SECONDS|auto",
    help=f"{_DELAY_HELP} auto searches 0 to {sysid.estimators.MAX_SEARCHED_DELAY:g} s and "
    "keeps the best fit (the vehicle file "
    "written records it).",
)
@click.option(
    "--start",
    default="vehicle",
    show_default=True,
    type=click.Choice(["vehicle", "equation-error"]),
    help="Where the simulation-error fit starts: the vehicle's values, or the equation-error "
    "estimate (least squares of the rate equations at the logged states: no simulation, so "
    "no runaway from a poor first guess).",
)
@click.option(
    "--across",
    is_flag=True,
    help="Also intervals from the spread across experiments: each log (or segment) left out "
    "in turn and the rest refitted (needs 3 or more).",
)
@click.option(
    "--name",
    "name",
    default=None,
    help="Name of the vehicle --out writes (default: the base vehicle's name + -identified).",
)
@click.option(
    "--holdout",
    "holdout",
    multiple=True,
    type=click.Path(),
    help="A log kept out of the fit (repeat): the identified model's fit on it is reported "
    "beside the fit on LOGS.",
)
@option("--json")
def identify_cmd(
    logs,
    model,
    method,
    free,
    bounds,
    physical,
    initial,
    vehicle_file,
    horizon,
    out_file,
    maps,
    wheres,
    derive_window,
    dt,
    max_gap,
    substeps,
    delay,
    start,
    across,
    name,
    holdout,
    as_json,
):
    """Estimate MODEL's parameters from LOGS (CSV files or directories of topic CSVs, one per
    experiment)."""
    bounds = _sysid_pairs(bounds, "--bound", _sysid_range)
    initial = _sysid_pairs(initial, "--initial", _sysid_number)
    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    free_list = [p.strip() for item in free for p in item.split(",") if p.strip()] or None
    _one_log_per_holdout(click.get_current_context().meta.get("auvtune.args", []), logs)
    overlap = {Path(x).resolve() for x in holdout} & {Path(x).resolve() for x in logs}
    if overlap:
        raise invalid(
            "--holdout",
            str(sorted(overlap)[0]),
            "a log not among the logs fitted (a held-out fit on fitted data says nothing)",
        )
    auto = delay == "auto"
    delay_s = 0.0 if auto else check("--delay", _sysid_number(delay, "--delay"), _DELAY)
    steps = check(
        "--substeps", read_value(substeps, INTEGER), sysid.estimators.ESTIMATOR_FIELDS["substeps"]
    )
    # the logs are read once; each delay tried shifts their inputs
    read = _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap)
    fit_args = dict(
        method=method,
        free=free_list,
        vehicle=v,
        horizon=horizon,
        bounds=bounds,
        initial=initial,
        start=start,
        physical=physical,
        substeps=steps,
    )
    searched, res = [], None
    if auto:
        delay_s, searched, res = sysid.search_delay(read, m, **fit_args)
    exps = [sysid.delay_inputs(e, delay_s) for e in read]
    if res is None or across:  # the search fits without the across-experiment intervals
        res = sysid.identify(exps, m, across=across, **fit_args)
    res["input_delay"] = delay_s
    if searched:
        res["delay_search"] = [{"delay": d, "fit": f} for d, f in searched]
    held = (
        _load_logs(holdout, m, v, maps, wheres, derive_window, dt, max_gap, delay_s)
        if holdout
        else []
    )
    written = None
    test = None
    if held:
        test = sysid.compare(held, m.name, sysid.identified_vehicle(res, logs=logs))
        res["test_fit"] = test["fit"]
        res["holdout"] = list(holdout)
    final = sysid.estimators.final_method(res)
    refused = sysid.estimators.not_determined(res, final)
    if out_file and not refused:
        sysid.identified_vehicle(res, logs=logs, name=name).save(out_file)
        written = out_file
    if as_json:
        emit_json(
            {
                **{k: val for k, val in res.items() if k != "estimators"},
                "logs": list(logs),
                "table1_row": sysid.table1_row(res),
                "vehicle_file": written,
                # why --out wrote no file (the error line on stderr says it too)
                "not_written": refused if out_file else None,
                "log_notes": _log_notes(exps),
                **({"holdout_notes": _log_notes(held)} if held else {}),
            }
        )
        if out_file and refused:
            raise _not_determined(out_file, refused)
        return
    _say_log_notes(exps)
    if held:
        _say_log_notes(held, " (held out)")
    _print_identification(res, m, len(exps))
    for meth, a in res.get("across", {}).items():
        say(
            f"{meth}: 95 % intervals across the {a['experiments']} experiments (each left out "
            "in turn): "
            + ", ".join(f"{p} [{lo:.4g}, {hi:.4g}]" for p, (lo, hi) in a["conf_int"].items())
        )
    if searched:
        say(
            "input delay searched (mean fit %): "
            + ", ".join(f"{d:g} s {f:.1f}" for d, f in searched)
            + f"; kept {delay_s:g} s (validate with --delay {delay_s:g})"
        )
    began = res.get("start", {}).get("sim")
    if began and start == "equation-error":
        say(
            "started from the equation-error estimate: "
            + ", ".join(f"{p} = {x:.5g}" for p, x in began["values"].items())
            if began["start"] == "equation-error"
            else escape(began.get("note", ""))
        )
    for note in res.get("bounds", []):
        say(escape(note))
    kept = [p for p in (*m.parameters, "m") if p not in res["free"]]
    given = {p: initial[p] for p in kept if p in (initial or {})}
    say(
        f"not estimated, taken from {escape(v.source)}: "
        + ", ".join(f"{p} = {getattr(v, p):g}" for p in kept if p not in given)
        + " (and every parameter of the other axes)"
        + (
            "; set by --initial: " + ", ".join(f"{p} = {x:g}" for p, x in given.items())
            if given
            else ""
        )
    )
    if test is not None:
        train = res["fit"][sysid.estimators.final_method(res)] if "fit" in res else {}
        say(
            "fit % on the held-out logs (not used for fitting): "
            + ", ".join(f"{o} {test['fit'][o]:.1f}" for o in test["outputs"])
            + (
                "; on the fitted logs: " + ", ".join(f"{o} {train[o]:.1f}" for o in train)
                if train
                else ""
            )
        )
    if written:
        console.print(f"wrote {written}")
    elif out_file and refused:
        raise _not_determined(out_file, refused)


def _not_determined(out_file, reason: str) -> ValidationError:
    """The refusal to write a vehicle file holding estimates the logs do not determine."""
    return invalid("--out", out_file, f"estimates the logs determine (not written: {reason})")


@cli.command("validate", short_help="Check a vehicle file on logs it was not fitted on.")
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@option("--model", help="Table 1 row whose outputs are compared.")
@option("--vehicle", help="The vehicle file to check (its parameters are simulated, none fitted).")
@_log_options
@click.option(
    "--out",
    "out_dir",
    default=None,
    type=OutputPath(directory=True),
    help="Write compare.png/.svg/.pdf (measured against simulated, residuals) and "
    "residuals.png/.svg/.pdf (their autocorrelation, their correlation with the inputs) here.",
)
@click.option(
    "--delay",
    default=None,
    metavar="SECONDS",
    help=f"{_DELAY_HELP} Default: the delay the vehicle file's identification of this model "
    "found (identify records it), else 0.",
)
@option("--json")
def validate_cmd(
    logs, model, vehicle_file, maps, wheres, derive_window, dt, max_gap, delay, out_dir, as_json
):
    """Check a vehicle file on LOGS it was not identified on (MATLAB's compare): fit % per
    file and overall, residual whiteness, and the figures."""
    v = load_vehicle(vehicle_file)
    m = sysid.get_model(model)
    if delay is None:
        d = _recorded_delay(v, m.name)
        if d:
            say_err(f"input delay {d:g} s (recorded by the vehicle file's identification)")
    else:
        d = check("--delay", _sysid_number(delay, "--delay"), _VALIDATE_DELAY)
    exps = _load_logs(logs, m, v, maps, wheres, derive_window, dt, max_gap, d)
    res = sysid.compare(exps, m.name, v)
    files = _per_file(res)
    resid = sysid.analysis.residual_test(res)
    written = []
    if out_dir:
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        written += plot_compare(res, d / "compare.png")
        written += plot_residual_correlation(res, resid, d / "residuals.png")
    if as_json:
        emit_json(
            {
                "model": m.name,
                "vehicle": v.name,
                "outputs": res["outputs"],
                "fit": res["fit"],
                "files": files,
                "experiments": [
                    {k: e[k] for k in ("source", "samples", "fit")} for e in res["experiments"]
                ],
                # per output: its autocorrelation's worst lag, and per input the
                # cross-correlation's (MATLAB's resid)
                "whiteness": {
                    o: {k: r[k] for k in ("worst", "lag", "band", "white")}
                    for o, r in resid.items()
                },
                "cross_correlation": {
                    o: {
                        u: {k: c[k] for k in c if k != "cross_correlation"}
                        for u, c in r["inputs"].items()
                    }
                    for o, r in resid.items()
                },
                "figures": [str(p) for p in written],
                "log_notes": _log_notes(exps),
            }
        )
        return
    _say_log_notes(exps)
    t = Table(title=f"Fit % (NRMSE) of {escape(v.name)}, model {m.name}, on {len(logs)} log(s)")
    t.add_column("log")
    t.add_column("experiments", justify="right")
    t.add_column("samples", justify="right")
    for o in res["outputs"]:
        t.add_column(f"{o} fit %", justify="right")
    for name, f in files.items():
        t.add_row(
            escape(name),
            str(f["experiments"]),
            f"{f['samples']:,}",
            *(f"{f['fit'][o]:.1f}" for o in res["outputs"]),
        )
    t.add_row(
        "all",
        str(len(res["experiments"])),
        f"{sum(e['samples'] for e in res['experiments']):,}",
        *(f"{res['fit'][o]:.1f}" for o in res["outputs"]),
    )
    show_table(t)
    for o, w in resid.items():
        if not w["white"]:
            worst, band = apart(w["worst"], w["band"])
            say(
                f"[yellow]warning[/yellow]: the {o} residual is not white (autocorrelation "
                f"{worst} at lag {w['lag']}, outside +-{band}): the model "
                "leaves dynamics or coloured noise unexplained, and white-noise intervals "
                "are too narrow"
            )
        for u, c in w["inputs"].items():
            worst, band = apart(c["worst"], c["band"])
            past = f"{worst} at lag {c['lag']}, outside +-{band}"
            if c["closed_loop"]:
                say(
                    f"note: the {o} residual leads {u} ({c['feedback_worst']:.2f} at lag "
                    f"{c['feedback_lag']}): feedback, a closed-loop log"
                    + (
                        f"; its correlation with past {u} ({past}) may be the loop's, not "
                        "the model's (the test cannot tell them apart in a closed loop)"
                        if not c["independent"]
                        else ""
                    )
                )
            elif not c["independent"]:
                say(
                    f"[yellow]warning[/yellow]: the {o} residual correlates with past {u} "
                    f"({past}): part of {u}'s effect is not in the model (missing dynamics, "
                    "a delay or a wrong gain)"
                )
    for p in written:
        console.print(f"wrote {p}")


def _per_file(res: dict) -> dict:
    """Fit % per log file: the experiments (segments) of a file pooled (an experiment's
    source is its file's name, or its path where two logs share a name)."""
    groups: dict = {}
    for e in res["experiments"]:
        groups.setdefault(e["source"].split(" [segment")[0], []).append(e)
    out = {}
    for name, es in groups.items():
        y = np.vstack([e["measured"] for e in es])
        yh = np.vstack([e["simulated"] for e in es])
        out[name] = {
            "experiments": len(es),
            "samples": int(sum(e["samples"] for e in es)),
            "fit": sysid.analysis.fit_by_output(res["outputs"], y, yh),
        }
    return out


def _print_identification(res: dict, m, n_experiments: int) -> None:
    """Table 1's row, the estimates with their intervals and the fit of one identification."""
    row = sysid.table1_row(res)
    t = Table(title=f"Table 1 row: {escape(m.title)} ({n_experiments} experiment(s))")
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
    show_table(t)
    d = Table(title="Estimates (95 % intervals from the Jacobian)")
    d.add_column("parameter")
    d.add_column("initial", justify="right")
    coloured = res.get("coloured_conf_int", {})
    for meth in res["methods"]:
        d.add_column(f"{meth} estimate +- std error [95 %] (white noise)", justify="right")
        if meth in coloured:
            d.add_column(f"{meth} [95 %] coloured residuals", justify="right")
    for p in res["free"]:
        cells = [p, f"{res['initial'][p]:.5g}"]
        for meth in res["methods"]:
            est, se = res["estimates"][meth][p], res["std_errors"][meth][p]
            lo, hi = res["conf_int"][meth][p]
            ok = se == se and se != float("inf")
            cells.append(
                f"{est:.5g} +- {se:.2g} [{lo:.4g}, {hi:.4g}]"
                if ok
                else f"{est:.5g} (not identifiable)"
            )
            if meth in coloured:
                clo, chi = coloured[meth][p]
                cse = res["coloured_std_errors"][meth][p]
                cells.append(f"+- {cse:.2g} [{clo:.4g}, {chi:.4g}]" if ok else "-")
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
            if meth in coloured:  # a combination has no coloured-residual interval
                cells.append("-")
        d.add_row(*map(escape, cells))
    show_table(d)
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
    steps = res.get("substeps", {})
    if any(n > 1 for n in steps.values()):
        console.print(
            f"integration: RK4, per sample of {res['dt']:.3g} s "
            + ", ".join(f"{meth} {n} step{'s' if n > 1 else ''}" for meth, n in steps.items())
            + " (the fewest at which the fitted simulation no longer depends on the step)"
        )
