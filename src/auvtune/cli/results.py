"""``auvtune results``, and the rankings every search prints: the best candidates, the
Pareto front of error against thrust effort, weighted scores, CSV export."""

from __future__ import annotations

import collections
import itertools

import click
from rich.markup import escape
from rich.table import Table

from .. import search
from ..errors import ValidationError
from ..report.explain import NAMES as ASSUMPTIONS
from ..report.explain import ranked_sets, set_text, stored_searches, stored_sets
from ..store import EFFORT_COLUMN
from ..validation import Real, invalid
from .app import cli
from .options import Checked, OutputPath, declared, option, options
from .output import emit_json, say, say_err, show_table, write_csv


def _paper_line(cfg, negative: bool) -> str | None:
    t2 = cfg.table2
    if not t2:
        return None
    return (
        f"paper (Table 2): {t2['error']:g} at "
        f"{search.format_params(cfg.names, t2['params'], negative)}"
    )


def _param_cells(study, tr) -> tuple[str, str]:
    """Column header (the parameter names, Table 2's form) and a trial's values (and searched
    extras)."""
    names, _, values = tr.label(study.negative).partition(" = ")
    if tr.extras and study.config.grid.search:
        values += "  " + ", ".join(
            f"{n}={search.format_value(v, None, short=True)}"
            for n, v in tr.extras.items()
            if n in study.config.grid.search
        )
    return names, values


def _ranking_table(study, k: int, level: int | None = None) -> Table:
    cfg = study.config
    error = "sum of |e| over samples" if cfg.error == "sum" else "integral of |e| (sum x dt)"
    title = (
        f"{study.name}: {cfg.subsystem}, error = {error}"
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
            escape(_param_cells(study, tr)[1]),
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
    """A rich table whose values never get cut: each column at least as wide as its longest
    value (headers may wrap on a narrow terminal)."""
    t = Table(title=title)
    for j, c in enumerate(cols):
        t.add_column(
            escape(c),
            justify="left" if c == left else "right",
            min_width=max([len(r[j]) for r in rows] + [1]),
        )
    for r in rows:
        t.add_row(*r)
    return t


def _fast_edges(study, best, edges: list[str]) -> list[str]:
    """The edges of ``edges`` at the fast end of an ideal-thruster study's range: the most
    negative eigenvalue (heading, diving) or the largest omega_ns (surge)."""
    cfg = study.config
    if cfg.vehicle.thrusters is not None or cfg.robust is not None:
        return []
    out = []
    for name, v, ax in zip(cfg.names, best.params, cfg.axes(cfg.grid.accuracy)):
        text = next((e for e in edges if e.startswith(f"{name} = ")), None)
        if text is None or name == "zeta_s":
            continue
        far = max(ax.lo, ax.hi, key=abs)
        if abs(v - far) <= 1e-9 * max(1.0, abs(far)):
            out.append(text)
    return out


def print_study(study, k: int, level: int | None = None) -> None:
    c = study.counts()
    show_table(_ranking_table(study, k, level))
    say(
        f"candidates {c['candidates']:,} of {c['expected']:,}"
        f"{'' if c['complete'] else ' (incomplete: run tune again to resume)'}; ok {c['ok']:,}, "
        f"design failed {c['failed']:,}, diverged {c['diverged']:,}"
        + (
            f", pruned {c['pruned']:,} (stopped once worse than the best "
            f"{study.config.prune}: their errors are lower bounds)"
            if c["pruned"]
            else ""
        )
        + f"; left out by the constraint {c['excluded']:,}; {study.seconds:.1f} s of compute"
    )
    b = study.best()
    if b is None:
        say("[red]no candidate succeeded[/red]")
        # why: the commonest reasons among the first failures stored
        why = collections.Counter(
            t.reason for t in itertools.islice(study.trials(), 10_000) if t.reason
        )
        for reason, n in why.most_common(3):
            say(f"  {n:,} x {escape(reason)}")
        return
    shown = study.top(k, level)
    errs = [t.error for t in shown if t.error is not None]
    if len(errs) > 1 and study.refinement() and max(errs) - min(errs) <= 5e-7 * abs(min(errs)):
        say(
            f"the {len(errs)} best agree to 6 digits ({min(errs):.6g}): the refinement has "
            "converged: their parameters differ by less than the error can tell apart"
        )
    edges = study.edges(b)
    fast = _fast_edges(study, b, edges)
    slow = [e for e in edges if e not in fast]
    if fast:
        say(
            f"optimum at the fast end of its range: {escape('; '.join(fast))}: on ideal "
            "thrusters the error has no effort term, so the fastest design tends to win and a "
            "wider range moves the optimum with its edge until the sample interval stops it; "
            + escape(
                "what bounds it on a vehicle is the thrust it has (a [thruster_model] in the "
                "vehicle file, or `auvtune robust`)"
            )
        )
    if slow:
        say(
            f"[yellow]optimum on the edge of its range[/yellow]: {escape('; '.join(slow))}: "
            "the range may be too small to contain the optimum"
        )
    ref = study.refinement()
    if ref:
        for lv in ref["levels"]:
            if lv["best_params"] is None:
                best = "-"
            else:
                shown = search.format_params(study.config.names, lv["best_params"], study.negative)
                best = f"{shown}  {lv['best_error']:.6g}"
            say(
                f"level {lv['level']} ({lv['kind']}, accuracy {lv['accuracy']:g}, {lv['count']:,} "
                f"candidates): {escape(best)}"
            )
        if "gap" in ref:
            same = (
                "found the exhaustive optimum"
                if ref["found_exhaustive_optimum"]
                else "missed the exhaustive optimum"
            )
            say(
                f"refinement {same}: gap {ref['gap']:.3g} ({ref['refined_best_error']:.6g} vs "
                f"{ref['exhaustive_best_error']:.6g})"
            )
    line = _paper_line(study.config, study.negative)
    if line:
        say(escape(f"ours: {b.error:.4g} at {b.label(study.negative)}   {line}"))


#: How the tables name each thrust effort measure.
EFFORT_LABELS = {"int_sq": "integral f^2 (N^2 s)", "tv": "total variation (N)"}


def print_pareto(study, effort=None, level=None) -> None:
    """The Pareto front of error against thrust effort, ascending error."""
    front = study.pareto(effort, level)
    eff = study.effort(effort)
    label = EFFORT_LABELS[eff]
    head = _param_cells(study, front[0])[0] if front else "parameters"
    rows = [
        [
            escape(_param_cells(study, tr)[1]),
            f"{tr.error:.6g}",
            f"{getattr(tr, EFFORT_COLUMN[eff]):.6g}",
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
    show_table(t)


def _print_weighted(study, weights, effort=None, level=None) -> None:
    """The best candidate by error + lambda x effort for each lambda."""
    rows = study.weighted(weights, effort, level)
    label = EFFORT_LABELS[study.effort(effort)]
    shown = [r for r in rows if r["trial"] is not None]
    head = _param_cells(study, shown[0]["trial"])[0] if shown else "parameters"
    t = _table(
        f"{study.name}: best by error + lambda x effort ({label})",
        ["lambda", head, "error", "effort", "error + lambda x effort"],
        [
            [f"{r['weight']:g}", escape(_param_cells(study, r["trial"])[1])]
            + [f"{r['trial'].error:.6g}", f"{r['effort']:.6g}", f"{r['objective']:.6g}"]
            for r in shown
        ],
        left=head,
    )
    show_table(t)


#: Columns of ``results --csv`` after the parameters' (``pcols``).
CSV_EXTRAS = ("eta", "phi", "omega_o", "tracking_time")


CSV_FIGURES = ("sae", "iae", "responsiveness", "normalised_responsiveness", "excluded_samples")


CSV_THRUST = ("thrust_peak", "thrust_tv", "thrust_int_sq")


def _csv_rows(studies, level, same: bool, width: int):
    """Every trial of ``studies`` as a row of ``results --csv``."""

    def blank(v):
        return "" if v is None else v

    for s in studies:
        pad = [] if same else [""] * (width - len(s.config.names)) + [" ".join(s.config.names)]
        for tr in s.trials(level):
            yield [
                s.name,
                tr.level,
                tr.index,
                *tr.params,
                *pad,
                *[tr.extras.get(x, "") for x in CSV_EXTRAS],
                *[blank(getattr(tr, f)) for f in CSV_FIGURES],
                tr.status,
                tr.reason or "",
                *[blank(getattr(tr, f)) for f in CSV_THRUST],
            ]


def _export_csv(path, studies, level) -> int:
    """``results --csv``: one header (the parameters' own names, or p1, p2, .. and a names column
    when the studies differ), every trial; returns the rows written."""
    same = len({s.config.names for s in studies}) == 1
    width = max(len(s.config.names) for s in studies)
    pcols = (
        list(studies[0].config.names) if same else [f"p{j + 1}" for j in range(width)] + ["names"]
    )
    header = [
        "study",
        "level",
        "index",
        *pcols,
        *CSV_EXTRAS,
        *CSV_FIGURES,
        "status",
        "reason",
        *CSV_THRUST,
    ]
    return write_csv(path, header, _csv_rows(studies, level, same, width))


def _check_level(studies, level: int | None) -> None:
    """Refuse a --level that a study does not have, naming the levels it has: ``studies``
    as ``(name, levels)`` pairs."""
    if level is None:
        return
    for name, levels in studies:
        have = [lv.level for lv in levels]
        if level not in have:
            listed = ", ".join(map(str, have)) if have else "none"
            raise invalid("--level", level, f"a level of study {name!r} (it has: {listed})")


def _results_of_searches(db, infos, k, level, csv_file, pareto, weights, as_json) -> None:
    """``results`` on a database of assumption searches: each one's best sets."""
    for opt, given in (("--pareto", pareto), ("--weights", weights)):
        if given:
            raise invalid(
                opt,
                given,
                f"a study of controllers ({db} holds a search of the paper's open "
                "assumptions, ranked by its distance to the paper only)",
            )
    with search.SQLiteStore(db, create=False) as st:
        _check_level([(info.name, st.levels(info.id)) for info in infos], level)
        n = 0
        if csv_file:
            names = list(ASSUMPTIONS)
            rows = (
                [
                    info.name,
                    r["level"],
                    r["idx"],
                    *(r["assumptions"][a] for a in names),
                    r["distance"],
                    r["status"],
                ]
                for info in infos
                for r in stored_sets(st, info.id, level)
            )
            header = ["study", "level", "index", *names, "distance", "status"]
            n = write_csv(csv_file, header, rows)
        ranked = {info.name: ranked_sets(st, info.id, k, level) for info in infos}
        counts = {info.name: st.counts(info.id, table="assumption_sets") for info in infos}
    if as_json:
        emit_json(
            {
                "searches": [
                    {"name": name, "sets": counts[name], "top": top}
                    for name, top in ranked.items()
                ],
                **({"csv": csv_file, "rows": n} if csv_file else {}),
            }
        )
        return
    for name, top in ranked.items():
        c = counts[name]
        show_table(
            _table(
                f"{name}: the paper's open assumptions, the sets nearest to the paper",
                ["rank", "assumptions", "distance (points)", "status", "level"],
                [
                    [
                        str(i),
                        escape(set_text(r["assumptions"])),
                        f"{r['distance']:.4g}",
                        r["status"],
                        str(r["level"]),
                    ]
                    for i, r in enumerate(top, 1)
                ],
                left="assumptions",
            )
        )
        say(
            f"sets {c['total']:,}; partial {c['partial']:,} (a figure not computed counts "
            "as a penalty); the report's section says what each assumption closes"
        )
    if csv_file:
        say(f"wrote {n:,} rows to {csv_file}")


@cli.command(short_help="Rank a study's candidates by error; CSV, Pareto front.")
@click.option(
    "--db",
    required=True,
    help="Results database written by `auvtune tune` or `robust` (and by `reproduce`: "
    "results.db, robust.db, explain.db).",
)
@options(option("--study", help="Study name (default: every study in the database)."), "--top")
@click.option(
    "--level", default=None, type=declared("--level"), help="Only this refinement level."
)
@click.option(
    "--csv",
    "csv_file",
    default=None,
    type=OutputPath(),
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
    type=declared("--effort"),
    help="Effort of --pareto: integral of f^2 or total variation (default: the study's, else "
    "int_sq).",
)
@click.option(
    "--weight",
    "weights",
    multiple=True,
    type=Checked(Real(lo=0.0)),
    metavar="LAMBDA",
    help="Also the best candidate by error + LAMBDA x effort (--effort; repeat for a sweep; "
    "0 is the paper's objective). LAMBDA is in the error's unit per the effort's: per N^2 s "
    "for int_sq, per N for tv.",
)
@option("--json")
def results(db, study_name, k, level, csv_file, pareto, effort, weights, as_json):
    """Rank a study's candidates ascending by error (the paper's step 11) and export its trials; a
    search of the paper's open assumptions (`reproduce --explain`): its sets by distance."""
    sets = stored_searches(db, study_name)
    if sets:
        _results_of_searches(db, sets, k, level, csv_file, pareto, weights, as_json)
        others = [] if study_name else [s.name for s in search.list_studies(db)]
        if others:  # a file written through the API can hold both kinds
            say_err(
                f"{db} also holds {len(others)} "
                f"{'study' if len(others) == 1 else 'studies'} of controllers "
                f"({', '.join(others[:3])}{', ...' if len(others) > 3 else ''}): "
                "--study NAME ranks one"
            )
        return
    studies = [search.load_study(db, study_name)] if study_name else search.list_studies(db)
    if not studies:
        raise ValidationError(
            f"--db = {db!r}: no study: expected a database written by `auvtune tune`"
        )
    # one snapshot: a sweep writing meanwhile does not make the counts and the ranking of
    # two different moments
    with studies[0].store.snapshot():
        _print_results(studies, k, level, csv_file, pareto, effort, weights, as_json)


def _print_results(studies, k, level, csv_file, pareto, effort, weights, as_json) -> None:
    _check_level([(s.name, s.levels) for s in studies], level)
    n = _export_csv(csv_file, studies, level) if csv_file else 0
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
                        **(
                            {
                                "weighted": [
                                    {**w, "trial": w["trial"] and w["trial"].as_dict()}
                                    for w in s.weighted(weights, effort, level)
                                ]
                            }
                            if weights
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
        print_study(s, k, level)
        if pareto:
            print_pareto(s, effort, level)
        if weights:
            _print_weighted(s, weights, effort, level)
    if csv_file:
        say(f"wrote {n:,} rows to {csv_file}")
