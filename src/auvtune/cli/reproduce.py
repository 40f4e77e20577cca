"""``auvtune reproduce``: the paper's Tables 1-3, Fig. 2 and a report, in one folder; and
``auvtune report``, that report written again from the folder."""

from __future__ import annotations

import datetime
from pathlib import Path

import click
from rich.markup import escape
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from .. import report
from .._version import __version__
from ..dynamics import SUBSYSTEMS
from ..errors import StudyMismatchError
from ..files import packaged_text
from ..report.explain import check_search_db
from ..validation import invalid
from ..vehicle import load_vehicle
from .app import cli
from .options import OutputPath, option, options
from .output import PlainLog, console, err_console, say, say_err, show_table
from .tune import stop_sweep


def _write_settings(out: str) -> None:
    """The packaged settings file, with a header, to a file that does not exist yet."""
    p = Path(out)
    head = (
        f"# Written by 'auvtune reproduce --write-settings' (auvtune {__version__}) on "
        f"{datetime.date.today()}.\n"
        "# Edit the values, then run: auvtune reproduce --settings THIS_FILE\n"
        "# (every grid it gives is counted before anything runs).\n\n"
    )
    try:
        with open(p, "x", encoding="utf-8") as fh:
            fh.write(head + packaged_text("reproduce.toml"))
    except FileExistsError:
        raise invalid("--write-settings", out, "a file that does not exist yet") from None
    except OSError as exc:
        raise invalid(
            "--write-settings", out, f"a file that can be written ({exc.strerror})"
        ) from None
    report.load_experiment(p)  # what was written is read back as --settings reads it
    say(f"wrote {escape(str(p))}: run auvtune reproduce --settings {escape(str(p))}")


@cli.command(short_help="Reproduce the paper: Tables 1-3, Fig. 2, a report.")
@click.option(
    "--out",
    "out_dir",
    default="auvtune-report",
    show_default=True,
    type=OutputPath(directory=True),
    help="Directory for report.html, report.md, results.json, the databases (results.db, "
    "robust.db; explain.db with --explain) and figures.",
)
@option("--vehicle")
@click.option(
    "--quick",
    is_flag=True,
    help="Coarser grids for a fast look (figures indicative only, as 100 dpi PNG only: the "
    "full run writes each as a 200 dpi PNG, an SVG and a PDF).",
)
@options("--eta", option("--phi", help="SMC boundary layer phi (default 1)."))
@click.option(
    "--explain",
    is_flag=True,
    help="Also search the assumptions the paper leaves open (mass, eta, phi, test signals, "
    "desired states, eq. (10)'s exclusion, model, integrator) for the sets that best explain "
    "its Table 3, kept in explain.db and resumed there (its size and time in the pre-flight; "
    "data/explain.toml).",
)
@click.option(
    "--settings",
    "settings_file",
    default=None,
    type=click.Path(),
    help="What the run tries beside the paper (quick grids, sensitivity and causes values, "
    "effort weights, tracking times, grids on real thrusters): a TOML file of the form of "
    "auvtune's packaged data/reproduce.toml (the default; --write-settings writes a copy). "
    "results.json records the settings used.",
)
@click.option(
    "--write-settings",
    "settings_out",
    default=None,
    type=OutputPath(),
    help="Write auvtune's own settings (data/reproduce.toml, its comments included) to a new "
    "file, to edit and give to --settings, and run nothing.",
)
def reproduce(out_dir, vehicle_file, quick, eta, phi, explain, settings_file, settings_out):
    """Reproduce the paper's Tables 1-3 and Fig. 2, and its controllers on T200 thrusters over
    32 scenarios, and write a report beside the paper's numbers."""
    if settings_out is not None:
        _write_settings(settings_out)
        return
    v = load_vehicle(vehicle_file)
    settings = None if settings_file is None else report.load_experiment(settings_file)
    with report.using_experiment(settings or report.experiment()):
        report.check_grids(v, quick=quick)  # before the progress bar: its one line alone
    if explain:
        check_search_db(Path(out_dir) / "explain.db")  # before the pre-flight's timing
        for line in report.explain_plan_lines(report.explain_plan(vehicle=v, calibrate=True)):
            say_err(line)
    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task("starting", total=None)
        plain = PlainLog()

        def progress(stage, frac):
            bar.update(task, description=stage)
            plain.stage(stage)

        try:
            res = report.reproduce(
                out_dir,
                v,
                quick=quick,
                progress=progress,
                eta=eta,
                phi=phi,
                explain=explain,
                settings=settings,
            )
        except KeyboardInterrupt as exc:
            dbs = ["results.db", "robust.db"] + (["explain.db"] if explain else [])
            stop_sweep(exc, *(Path(out_dir) / d for d in dbs))
        except StudyMismatchError as exc:
            # reproduce names its studies itself: what the user can change is the folder
            raise StudyMismatchError(
                str(exc).replace(
                    "(use another --study name or --db)",
                    f"(--out {str(out_dir)!r} holds a reproduction by another configuration or "
                    "version of auvtune: give another --out, or remove that folder)",
                )
            ) from None
    paper = res["paper"]
    if res.get("table1", {}).get("rows"):
        t = Table(title="Table 1: fit % on synthetic logs, ours / paper, and the true values")
        for c in (
            "motion",
            "sim (initial)",
            "nlgreyest",
            "pem",
            "true values in the 95 % intervals",
        ):
            t.add_column(c, justify="left" if c == "motion" else "right")
        for r in res["table1"]["rows"]:
            fits = [
                f"{r['fit_mean'][k]:.1f} / {r['paper_fit'][k]:.1f}"
                for k in ("sim", "nlgreyest", "pem")
            ]
            held = "; ".join(
                f"{'nlgreyest' if m == 'sim' else m} {sum(c.values())} of {len(c)}"
                for m, c in r["covered"].items()
            )
            t.add_row(r["motion"], *fits, held)
        show_table(t)
    t = Table(
        title="Table 2: our optimum under the reading closest to the paper's row (the same "
        "optimum, else the nearest error) vs the paper's"
    )
    for c in ("controller", "reading", "ours", "min error", "paper", "paper error"):
        t.add_column(c)
    for sub in SUBSYSTEMS:
        r = res["table2"][sub]
        t.add_row(
            sub,
            r["reading"],
            report.fmt_params(r["params"]),
            report.fmt(r["error"], 4),
            report.fmt_params(paper["table2"][sub]["params"]),
            f"{paper['table2'][sub]['error']:.2f}",
        )
    show_table(t)
    t = Table(title="Table 3: responsiveness R_t % on the combined vehicle, ours / paper")
    t.add_column("controller")
    for s in report.SIGNALS:
        t.add_column(s, justify="right")
    for sub in SUBSYSTEMS:
        for kind in ("raw", "smoothed"):
            t.add_row(
                f"{sub} ({kind})",
                *[
                    f"{report.fmt(res['table3'][sub][kind][s])} / "
                    f"{paper['table3'][sub][kind][s]:.2f}"
                    for s in report.SIGNALS
                ],
            )
    show_table(t)
    for f in res["findings"]:
        mark = "[green]holds[/green]" if f["holds"] else "[red]does not hold[/red]"
        console.print(f"{f['claim']}: {mark} ({f['evidence']})")
    t = Table(title="Time per stage")
    t.add_column("stage")
    t.add_column("s", justify="right")
    for k, val in res["timing"].items():
        t.add_row(k, f"{val:.2f}")
    show_table(t)
    console.print(f"report: {Path(out_dir) / 'report.html'}")


@cli.command("report", short_help="Write a reproduction's report again from its results.json.")
@click.argument("folder", required=False, default="auvtune-report", type=click.Path())
def report_cmd(folder):
    """Write FOLDER's report.md and report.html again from its results.json and figures, as
    this version writes them; nothing is simulated (default folder: auvtune-report)."""
    for path in report.render_report(folder):
        say(f"wrote {escape(str(path))}")
