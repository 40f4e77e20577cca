"""``auvtune tune``: the brute-force search of one controller's design parameters, and
what it shares with the robust search (its options, the run with its progress)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math

import click
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from .. import search
from ..errors import ValidationError
from ..simulation import LAG_AWARE_NAMES, PARAM_NAMES
from ..store import check_database_path
from ..validation import invalid
from .app import AuvtuneCommand, cli
from .options import (
    INTEGER,
    NUMBER,
    OPTIONS,
    SUBSYSTEM,
    THRUSTERS_HELP,
    Checked,
    check_samples,
    check_sliding_mode,
    check_smoothing,
    controller_overrides,
    declared,
    gathered,
    option,
    options,
    read_list,
    vehicle_option,
    with_overrides,
)
from .output import PlainLog, emit_json, err_console, say, say_err
from .results import print_study
from .signals import stop


def _parse_grids(items, subsystem: str) -> tuple[dict, dict]:
    """Repeated ``NAME=START:STOP:STEP`` -> (design-parameter grids, extra searched parameters)."""
    # the lag-aware design's names too: the study refuses the extra one without it
    names = LAG_AWARE_NAMES.get(subsystem, PARAM_NAMES[subsystem])
    extras = search.SEARCHABLE["surge" if subsystem == "surge" else "smc"]
    params, extra = {}, {}
    for item in items:
        name, sep, spec = item.partition("=")
        name = name.strip()
        if not sep:
            raise invalid("--grid", item, "NAME=START:STOP:STEP")
        if name not in names and name not in extras:
            raise ValidationError(
                f"--grid {name}: unknown parameter of {subsystem}: expected one of "
                f"{', '.join(names + tuple(extras))}"
            )
        triple = read_list(f"--grid {name}", spec, OPTIONS["--grid"], sep=":")
        (params if name in names else extra)[name] = triple
    return params, extra


def _grid_overrides(subsystem: str, range_, grids) -> dict:
    """The search-config overrides of --range and --grid (None: the study's)."""
    params, extra = _parse_grids(grids, subsystem)
    return {"range": range_, "params": params or None, "search": extra or None}


@dataclasses.dataclass(frozen=True)
class StudyOptions:
    """What both searches may change in the study file's configuration (else Table 2's row):
    ``--study-file``, ``--accuracy``, ``--range``, ``--grid``, ``--error``, ``--smooth/--raw``
    (None: the study's)."""

    study_file: str | None
    accuracy: float | None
    range_: tuple | None
    grids: tuple[str, ...]
    error: str | None
    smooth: bool | None

    def config(self, subsystem: str):
        """The study file's configuration (its subsystem must be SUBSYSTEM) or Table 2's row."""
        if not self.study_file:
            return search.default_config(subsystem)
        cfg = search.load_config(self.study_file)
        if cfg.subsystem != subsystem:
            raise ValidationError(
                f"--study-file {self.study_file}: subsystem = {cfg.subsystem!r}: "
                f"expected {subsystem!r}"
            )
        return cfg

    def overrides(self, subsystem: str, **own) -> dict:
        """The keywords of ``StudyConfig.replace``: these options', a command's ``own``, then
        the grids'. The library checks the keywords in this order and refuses the first bad
        one: ``own`` keeps the order of the command's values."""
        return dict(
            accuracy=self.accuracy,
            error=self.error,
            smooth=self.smooth,
            **own,
            **_grid_overrides(subsystem, self.range_, self.grids),
        )


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """Where a search is stored and how it runs: ``--db``, ``--study``, ``--executor``,
    ``--scheduler``, ``--max-candidates``, ``--chunk-size``."""

    db: str
    study_name: str | None
    executor: str
    scheduler: str | None
    max_candidates: int | None
    chunk_size: int | None

    def check(self) -> None:
        """Refuse ``--executor dask`` without the scheduler's address."""
        if self.executor == "dask" and not self.scheduler:
            raise invalid(
                "--scheduler",
                self.scheduler,
                "ADDRESS (e.g. tcp://host:8786) with --executor dask",
            )


def run_search(cfg, run: RunOptions, *, label: str, quiet: bool, preflight=(), levels=False):
    """Pre-flight (printed on stderr unless ``quiet``), then ``search.run_study`` behind a
    progress bar (candidates/s, ETA); Ctrl-C or SIGTERM says how to resume. Returns (study,
    plan)."""
    db = run.db
    try:
        check_database_path(db, create=True)
        search.check_study_name(cfg, db, run.study_name)
        limit = search.DEFAULT_MAX_CANDIDATES if run.max_candidates is None else run.max_candidates
        plan = search.make_plan(cfg, limit, chunk_size=run.chunk_size)
    except KeyboardInterrupt as exc:
        stop(exc, "interrupted in the pre-flight: nothing was run")
    if not quiet:
        for line in [*preflight, *plan.lines()]:
            say_err(escape(f"pre-flight: {line}"))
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
        plain = PlainLog() if not quiet else None
        exact = all(lp.exact for lp in plan.levels)

        def progress(p):
            desc = label
            if levels and not exact:
                # a refinement's count is known level by level: the bar follows the level,
                # the description says where in the plan it is
                desc += f" step {p.level + 1}/{p.levels}"
                if p.accuracy is not None:
                    desc += f" (accuracy {p.accuracy:g}"
                    desc += f", pass {p.passes})" if p.passes > 1 else ")"
                done, total = (p.level_done, p.level_total) if p.level_total else (p.done, p.done)
                bar.update(task, completed=done, total=total, rate=p.rate, description=desc)
                if plain is not None:
                    left = (total - done) / p.rate if p.rate > 0 else math.inf
                    plain.sweep(desc, done, total, left, f"; {p.done:,} in all")
                return
            bar.update(task, completed=p.done, total=p.total, rate=p.rate, description=desc)
            if plain is not None:
                plain.sweep(desc, p.done, p.total, p.eta)

        try:
            with _quiet_dask(run.executor == "dask"):
                study = search.run_study(
                    cfg,
                    db,
                    run.study_name,
                    executor=run.executor,
                    scheduler=run.scheduler,
                    chunk_size=run.chunk_size,
                    progress=progress,
                    notice=lambda text: say_err(escape(text)),
                    plan=plan,
                )
        except KeyboardInterrupt as exc:
            stop_sweep(exc, db)
    return study, plan


@contextlib.contextmanager
def _quiet_dask(on: bool):
    """distributed's own log off while a sweep runs on it: a scheduler lost mid-run is one
    line from the executor, not that line after distributed's reconnection tracebacks."""
    if on:
        import distributed  # noqa: F401  (its loggers exist, with the levels it gives them)
    names = {n for n in logging.root.manager.loggerDict if n.split(".")[0] == "distributed"}
    logs = [logging.getLogger(n) for n in sorted(names | {"distributed"})] if on else []
    before = [log.level for log in logs]
    for log in logs:
        log.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for log, level in zip(logs, before):
            log.setLevel(level)


def stop_sweep(exc: KeyboardInterrupt, *dbs) -> None:
    """Answer an interrupted sweep: where its finished chunks are, and how to resume."""
    where = (
        ", ".join(str(d) for d in dbs[:-1]) + f" and {dbs[-1]}" if len(dbs) > 1 else str(dbs[0])
    )
    stop(exc, f"interrupted: every finished chunk is in {where}; run the same command to resume")


def _table2_defaults() -> str:
    """The per-subsystem defaults of tune (Table 2's rows, read from the packaged study
    files), for its help's epilog."""
    lines = ["\b", "Defaults (Table 2's rows):"]
    for sub in ("surge", "heading", "diving"):
        c = search.default_config(sub)
        g, rf = c.grid, c.refine
        lo, hi = g.range
        grid = f"accuracy {g.accuracy:g} over {lo:g}..{hi:g}"
        if rf is not None:
            grid += f" (refined from {rf.coarse:g})"
        ref = "smoothed" if c.reference.smooth else "raw"
        error = "bare sum" if c.error == "sum" else "integral"
        smc = "" if sub == "surge" else f", eta {c.eta:g}, phi {c.phi:g}"
        lines.append(f"  {sub}: {grid}; error: {error} on the {ref} schedule{smc}")
    lines.append(f"  all: dt {search.default_config('surge').settings.dt:g} s, RK4")
    return "\n".join(lines)


class _Table2Epilog(AuvtuneCommand):
    """A command whose help ends with :func:`_table2_defaults`, read when the help is shown
    (not on every start of the command line)."""

    def format_epilog(self, ctx, formatter):
        self.epilog = _table2_defaults()
        super().format_epilog(ctx, formatter)


@cli.command(
    cls=_Table2Epilog, short_help="Brute-force search of a controller's design parameters."
)
@click.argument("subsystem", type=Checked(SUBSYSTEM))
@options("--accuracy", "--range")
@click.option(
    "--enumerate",
    "mode",
    default=None,
    type=declared("--enumerate"),
    help="Sets of distinct values, ordered tuples, or sets with repeats.",
)
@click.option(
    "--constraint",
    default=None,
    type=declared("--constraint"),
    help="zero: only eigenvalue sets with exactly one zero (default for SMC); none: all, "
    "refusals recorded.",
)
@options("--grid", "--error", "--smooth", "--signal")
@click.option("--duration", default=None, type=Checked(NUMBER), help="Reference duration (s).")
@click.option("--omega-o", default=None, type=Checked(NUMBER), help="Smoothing filter omega_o.")
@option("search --eta")
@click.option("--phi", default=None, type=Checked(NUMBER), help="SMC boundary layer phi.")
@option("--desired")
@click.option("--dt", default=None, type=Checked(NUMBER), help="Controller sample interval (s).")
@option("--vehicle")
@option("--refine")
@option("--no-refine")
@click.option(
    "--keep", default=None, type=Checked(INTEGER), help="Refinement: best cells refined per level."
)
@click.option(
    "--moves",
    default=None,
    type=Checked(INTEGER),
    help="Refinement: re-centrings per step while the best moves (default 3).",
)
@click.option(
    "--verify",
    is_flag=True,
    help="Refinement: also run the complete fine grid and report the gap.",
)
@click.option(
    "--prune",
    default=None,
    type=Checked(INTEGER),
    metavar="K",
    help="Stop a candidate once its running error passes the K-th best finished one of its "
    "level (stored as pruned, its error a lower bound): the best K are those of a full run. "
    "Default: every candidate runs to the end.",
)
@options(
    "--controller",
    "--antiwindup",
    "--tracking-time",
    "--bound-switching",
    option("--thrusters", help=f"{THRUSTERS_HELP}, or the study file's vehicle's, else ideal)."),
    "--study-file",
    "--db",
    "--study",
    "--executor",
    "--scheduler",
    "--max-candidates",
    "--chunk-size",
    "--json",
)
@gathered(opts=StudyOptions, run=RunOptions)
def tune(
    subsystem,
    mode,
    constraint,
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
    prune,
    controller,
    antiwindup,
    tracking_time,
    bound_switching,
    thrusters,
    opts,
    run,
    as_json,
):
    """Brute-force search of SUBSYSTEM's design parameters (the paper's steps 1-11), stored
    in --db.

    Defaults are Table 2's rows. Running the same command again resumes the study.
    """
    check_sliding_mode(subsystem)
    if refine is not None and no_refine:
        raise invalid("--refine", refine, "either --refine or --no-refine, not both")
    run.check()
    cfg = opts.config(subsystem)
    over = opts.overrides(
        subsystem,
        enumerate=mode,
        constraint=constraint,
        signal=signal,
        duration=duration,
        omega_o=omega_o,
        eta=eta,
        phi=phi,
        desired=desired,
        dt=dt,
        vehicle=vehicle_file
        if thrusters is None
        else vehicle_option(vehicle_file, thrusters, default=cfg.vehicle),
        prune=prune,
        **controller_overrides(subsystem, controller, antiwindup, bound_switching),
        tracking_time=tracking_time,
    )
    if no_refine:
        over["refine"] = None
    elif refine is not None:
        over["refine"] = refine
    cfg = with_overrides(cfg, over)
    if thrusters not in (None, "ideal"):  # Table 2's figures are the ideal vehicle's
        cfg = dataclasses.replace(cfg, table2=None)
    if keep is not None or moves is not None or verify:
        cfg = cfg.replace(keep=keep, moves=moves, verify=True if verify else None)
    check_smoothing(cfg.reference.smooth)
    check_samples(cfg.reference.signal, cfg.reference.duration, cfg.settings.dt, opts.study_file)
    study, plan = run_search(cfg, run, label=subsystem, quiet=as_json, levels=True)
    if as_json:
        emit_json({**study.summary(), "db": str(run.db), "preflight": plan.as_dict()})
        return
    print_study(study, 10)
    say(escape(f"this run: {study.describe_run()}; study {study.name!r} in {run.db}"))
