"""``auvtune robust`` (every candidate over a scenario set) and ``auvtune scenarios show``."""

from __future__ import annotations

import dataclasses

import click
from rich.markup import escape
from rich.table import Table

from ..scenarios import RobustSpec, load_scenarios
from ..validation import invalid
from ..vehicle import default_vehicle
from .app import cli
from .options import (
    NUMBER,
    SUBSYSTEM,
    THRUSTERS_HELP,
    Checked,
    check_samples,
    check_sliding_mode,
    controller_overrides,
    declared,
    gathered,
    option,
    options,
    vehicle_option,
    with_overrides,
)
from .output import emit_json, say, show_table
from .results import print_pareto, print_study
from .tune import RunOptions, StudyOptions, run_search


def _thrusters_line(v) -> str:
    m = v.thrusters
    if m is None:
        return "ideal"
    return f"{m.curve or 'custom'}, lag {m.lag:g} s, {m.allocation} allocation"


@cli.command("robust", short_help="Robust search: every candidate over a scenario set.")
@click.argument("subsystem", type=Checked(SUBSYSTEM))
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
    type=declared("--statistic"),
    help="Rank by the mean, the worst case or a percentile of the error over the scenarios.",
)
@click.option(
    "--percentile",
    default=90.0,
    show_default=True,
    type=Checked(NUMBER),
    help="With --statistic percentile.",
)
@click.option(
    "--effort",
    default="int_sq",
    show_default=True,
    type=declared("--effort"),
    help="Second objective of the Pareto front: integral of f^2 or total variation.",
)
@options(
    option("--thrusters", help=f"{THRUSTERS_HELP}, else t200)."),
    "--vehicle",
    "--accuracy",
    "--range",
    option(
        "--grid",
        help="Per-parameter grid or an extra searched parameter (eta, phi, omega_o). Repeatable.",
    ),
    option("--error", help="Error measure."),
    option("--smooth", help="Track the smoothed or the raw reference."),
    "search --eta",
    "--refine",
    "--no-refine",
    "--controller",
    "--antiwindup",
    "--tracking-time",
    "--bound-switching",
    option(
        "--study-file",
        help="TOML study file (its [robust] table, if any, wins over --scenarios, --statistic "
        "and --effort).",
    ),
    "--db",
    "--study",
    option("--max-candidates", help="Refuse grids larger than this."),
    option("--chunk-size", help="Candidates per chunk (each runs every scenario)."),
    "--executor",
    "--scheduler",
    "--top",
    "--json",
)
@gathered(opts=StudyOptions, run=RunOptions)
def robust_cmd(
    subsystem,
    scenarios,
    statistic,
    percentile,
    effort,
    thrusters,
    vehicle_file,
    eta,
    refine,
    no_refine,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    opts,
    run,
    k,
    as_json,
):
    """Robust brute-force search: SUBSYSTEM's grid, every candidate over a scenario set.

    Each candidate runs in every scenario (vehicle samples x currents and thrust
    loss, with sensor noise) on real thrusters, and is ranked by --statistic of
    its error; the ranking and the Pareto front of error against thrust effort
    are printed. Defaults: Table 2's grid, the packaged 32 scenarios, T200 thrusters.
    """
    check_sliding_mode(subsystem)
    if refine is not None and no_refine:
        raise invalid("--refine", refine, "either --refine or --no-refine, not both")
    run.check()
    cfg = opts.config(subsystem)
    refined = {"refine": None} if no_refine else ({} if refine is None else {"refine": refine})
    rs = cfg.robust or RobustSpec(
        load_scenarios(scenarios), statistic=statistic, percentile=percentile, effort=effort
    )
    cfg = with_overrides(
        cfg,
        opts.overrides(
            subsystem,
            eta=eta,
            vehicle=vehicle_option(vehicle_file, thrusters, default=cfg.vehicle, fallback="t200"),
            **controller_overrides(subsystem, controller, antiwindup, bound_switching),
            tracking_time=tracking_time,
            robust=rs,
        )
        | refined,
    )
    check_samples(cfg.reference.signal, cfg.reference.duration, cfg.settings.dt, opts.study_file)
    # Table 2's figures are the ideal vehicle's, not this study's
    cfg = dataclasses.replace(cfg, table2=None)
    scen = (
        f"{rs.scenarios.size} scenarios per candidate ({rs.scenarios.name}), ranked by the "
        f"{rs.label} of the error; thrusters: {_thrusters_line(cfg.vehicle)}"
    )
    study, _ = run_search(cfg, run, label=f"{subsystem} robust", quiet=as_json, preflight=[scen])
    if as_json:
        emit_json(
            {
                **study.summary(),
                "db": str(run.db),
                "statistic": rs.statistic,
                "scenarios": rs.scenarios.size,
                "pareto": [t.as_dict() for t in study.pareto()],
            }
        )
        return
    print_study(study, k)
    print_pareto(study)
    say(
        f"study {study.name!r} in {run.db}: `auvtune results --db {run.db} --study {study.name} "
        "--pareto` shows it again"
    )


@cli.group("scenarios")
def scenarios_grp():
    """Scenario sets of the robust search."""


@scenarios_grp.command("show")
@click.argument("file", required=False, default="realistic")
@option("--json")
def scenarios_show(file, as_json):
    """Print a scenario set (default: the packaged 'realistic' one) scenario by scenario."""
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
            escape(r["disturbance"]),
            escape(r["disturbance_detail"]),
        )
    show_table(t)
    if s.description:
        say(escape(s.description))
