"""The whole reproduction: every experiment in turn, timed, then the report's files."""

from __future__ import annotations

import dataclasses
import functools
import json
import multiprocessing
import time
from pathlib import Path

import numpy as np

from .. import kernels, plots
from .. import reference as refmod
from .._version import __version__
from ..control import DEFAULT_ETA, DEFAULT_PHI, design_smc, smc_model
from ..dynamics import SUBSYSTEMS
from ..engine import Settings, simulate_open_loop
from ..errors import GridTooLargeError, ValidationError
from ..scenarios import RobustSpec, load_scenarios
from ..search import DEFAULT_MAX_CANDIDATES, MemoryStore, describe_grid, make_plan, run_study
from ..sysid import experiment_samples, model_names, reproduce_table1
from ..thrusters import default_model
from ..validation import invalid, message
from ..vehicle import Vehicle, default_vehicle
from .controllers import controllers_section, controllers_study, grid_config
from .experiment import Experiment, changed_fields, experiment, load_experiment, using_experiment
from .explain import check_search_db, explain_section
from .explain import explain as explain_table3
from .paper import (
    QUICK_OUTPUT,
    ProgressFn,
    averages,
    explanations,
    figure2,
    findings,
    paper_optimum_under_model,
    paper_sections,
    paper_table3_mean,
    paper_values,
    reading_name,
    sensitivity,
    study_config,
    table1_section,
    table2,
    table2_causes,
    table3,
)
from .render import Section, fmt_params, render_html, render_markdown, write_json
from .robust import robust_section, robust_study, tracking_config

__all__ = [
    "QUICK_OUTPUT",
    "Stopwatch",
    "build_sections",
    "render_report",
    "reproduce",
]

TITLE = "auvtune reproduction of Yusof et al.: brute-forced and smoothed AUV controllers"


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


def build_sections(res: dict, figs: dict[str, Path]) -> list[Section]:
    """Turn the results of :func:`reproduce` into report sections."""
    secs = paper_sections(res, figs["fig2"])
    if res.get("table1"):
        secs.append(table1_section(res["table1"]))
    if res.get("explain"):
        secs.append(explain_section(res["explain"], res["paper"], figs["fig2"].parent))
    if res.get("robust"):  # beyond the paper
        dt = res["config"]["dt"]
        secs.append(robust_section(res["robust"], figs["fig2"].parent, dt=dt))
        if res["robust"].get("controllers"):
            secs += controllers_section(
                res["robust"]["controllers"],
                figs["fig2"].parent,
                scenarios=len(res["robust"]["scenario_names"]),
                dt=dt,
            )
    s = Section("Run time per stage")
    s.tables.append(
        ("", ["stage", "seconds"], [[k, f"{v:.2f}"] for k, v in res["timing"].items()])
    )
    secs.append(s)
    return secs


def _depth_weight(v: Vehicle, params) -> tuple[float, float] | None:
    """|h_z| of the diving sliding surface at ``params``, and the largest of its other
    weights (``None`` where the design places fewer eigenvalues than ``params`` holds)."""
    model = smc_model(v, "diving")
    if model.reduced or "z_n" not in model.states:
        return None
    h = np.abs(np.asarray(design_smc(v, "diving", [list(params)]).h[0], float))
    k = model.states.index("z_n")
    return float(h[k]), float(np.delete(h, k).max())


def _r_only(tab: dict, key: str = "R") -> dict:
    return {
        sub: {k: {sig: d[key] for sig, d in row.items()} for k, row in t.items()}
        for sub, t in tab.items()
    }


#: The grid steps of the small studies :func:`compile_realistic` runs (a few candidates).
_WARM_ACCURACY = {"surge": 40.0, "heading": 20.0, "diving": 2.5}


def compile_realistic(dt: float = 0.01) -> None:
    """Run a few candidates of each subsystem through the path of the studies on real
    thrusters (the packaged scenarios, T200 thrusters), so that numba compiles their
    kernels, or loads them from its cache.

    :func:`reproduce` runs it in a second process while it works on the paper's part:
    on a first run (an empty cache) those kernels are then compiled beside it, not after
    it (the sliding-mode and PI kernels on real thrusters take 15-20 s to compile).
    """
    vt = default_vehicle().with_thrusters(default_model())
    spec = RobustSpec(load_scenarios(), statistic="mean")
    for sub, acc in _WARM_ACCURACY.items():
        cfg = study_config(sub, True, dt=dt, vehicle=vt)
        cfg = cfg.replace(grid=dataclasses.replace(cfg.grid, accuracy=acc), refine=None)
        run_study(
            dataclasses.replace(cfg, robust=spec, table2=None), MemoryStore(), calibrate=False
        )


def compile_vehicle() -> None:
    """One open-loop run of the 6-DOF model, so that numba compiles the combined vehicle's
    kernel (Table 3, Fig. 2, identification), or loads it from its cache."""
    simulate_open_loop(default_vehicle(), np.zeros((1, 11, 6)), 0.01)


def _compile_quietly(robust: bool) -> None:
    """What the second process compiles, the kernels the run needs first first: the
    combined vehicle's, then with ``robust`` the realistic ones. Whatever stops it
    (Ctrl-C, an error), it says nothing; the run compiles what it still lacks itself."""
    try:
        if not kernels.vehicle_cached():
            compile_vehicle()
        if robust:
            compile_realistic()
    except BaseException:
        pass


def _compiling_beside(robust: bool):
    """A second process compiling the kernels the paper's part reaches late (the combined
    vehicle's) and, with ``robust``, the realistic ones (:func:`_compile_quietly`; a
    daemon: it ends with the run); None when numba's cache holds them already (the
    process would cost a warm run about 2 s of the second core for nothing)."""
    if kernels.vehicle_cached() and (not robust or kernels.realistic_cached()):
        return None
    proc = multiprocessing.get_context("spawn").Process(
        target=_compile_quietly, args=(robust,), daemon=True
    )
    proc.start()
    return proc


#: How long the run waits for the second process before it compiles what it needs itself.
COMPILE_WAIT = 300.0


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
    explain: bool | dict = False,
    settings: Experiment | None = None,
) -> dict:
    """Reproduce the paper's experiments and write the report into ``out_dir``.

    Runs, on one vehicle, Table 2, the paper's optima under our model, Table 3,
    Fig. 2, the sensitivity runs, Table 1 (identification) and, with
    ``robust``, the section beyond the paper (:func:`robust_study`), run after,
    and independent of, everything the paper's part computes. ``quick``:
    coarser grids and shorter identification experiments (the settings' ``[quick]``), and
    the figures as smaller PNGs only (:data:`QUICK_OUTPUT`). ``explain``: also search the
    assumptions the paper leaves open for the sets that best explain its Table 3
    (:func:`auvtune.report.explain.explain`; ``data/explain.toml``'s grid, or a dict of
    the same form). ``settings``: the reproduction's own settings
    (:func:`~auvtune.report.experiment.load_experiment`; ``data/reproduce.toml``'s when
    None), written into results.json; every grid they give is counted before anything
    runs (:func:`check_grids`). Writes ``report.html`` (self-contained),
    ``report.md``, ``results.json``, the SQLite databases and the figures; returns the
    results dictionary written to ``results.json``.
    """
    v = vehicle or default_vehicle()
    for sub in ("heading", "diving"):  # the paper's part needs both SMC designs
        model = smc_model(v, sub)
        if not model.stable:
            raise invalid(
                "--vehicle",
                v.name,
                f"a vehicle whose {sub} model is controllable, or whose modes its input cannot "
                f"reach are stable, as the sliding-mode design needs (rank {model.order} of "
                f"{model.A.shape[0]}; unreachable eigenvalues {np.round(model.free, 4).tolist()})",
            )
    if explain:  # an explain.db this version cannot resume is refused before anything runs
        check_search_db(Path(out_dir) / "explain.db")
    with (
        using_experiment(settings if settings is not None else experiment()),
        plots.output(QUICK_OUTPUT if quick else plots.Output()),
    ):
        check_grids(v, quick=quick, dt=dt, robust=robust)
        return _reproduce(
            Path(out_dir),
            v,
            quick=quick,
            progress=progress,
            eta=eta,
            phi=phi,
            dt=dt,
            robust=robust,
            explain=explain,
        )


def check_grids(v: Vehicle, *, quick: bool = False, dt: float = 0.01, robust: bool = True):
    """Count every grid the settings in force give (:func:`experiment`) before anything runs.

    The quick run's Table 2 grids, and with ``robust`` the grids on real thrusters and
    back-calculation's tracking times: each is counted as :func:`~auvtune.search.make_plan`
    counts it (without timing it).

    Raises
    ------
    GridTooLargeError
        One of them is too large to run, in one line naming its settings field, its value
        and the count (and the settings file, if they came from one).
    ValidationError
        One of them is refused otherwise (a step that does not divide its range), named
        the same way.
    """
    e = experiment()
    vt = v.with_thrusters(v.thrusters or default_model())
    checks = []  # (field, value, the config it gives): built in the loop, which may refuse
    if quick:
        for sub in SUBSYSTEMS:
            # refine_to, where given, sets the finest step; else accuracy is the grid's
            key = "refine_to" if "refine_to" in e.quick[sub] else "accuracy"
            checks.append(
                (
                    f"quick.{sub}.{key}",
                    e.quick[sub][key],
                    functools.partial(study_config, sub, True, dt=dt, vehicle=v),  # as table2
                )
            )
    if robust:
        col = "quick" if quick else "accuracy"

        def controllers(sub, **over):  # the configs controllers_study searches
            return grid_config(study_config(sub, quick, dt=dt, vehicle=vt), quick, **over)

        def tracking():  # the config robust_study searches for back-calculation
            surge = study_config("surge", quick, dt=dt, vehicle=vt)
            return tracking_config(dataclasses.replace(surge, antiwindup="back-calculation"))

        for sub in ("heading", "diving"):
            acc = e.controllers[sub][1 if quick else 0]
            checks.append((f"controllers.{sub}.{col}", acc, functools.partial(controllers, sub)))
            if vt.thrusters.lag > 0:
                aware = functools.partial(controllers, sub, lag_aware=True)
                checks.append((f"controllers.{sub}.{col}", acc, aware))
        checks.append(("robust.tracking_times", list(e.tracking_times), tracking))
    for name, value, build in checks:
        try:
            cfg = build()
            make_plan(cfg, calibrate=False)
        except GridTooLargeError as exc:
            plan = getattr(exc, "plan", None)
            what = (
                f"{plan.candidates:.3g} candidates ({describe_grid(cfg)})"
                if plan is not None
                else str(exc)
            )
            raise GridTooLargeError(
                message(
                    name,
                    value,
                    f"a grid of at most {DEFAULT_MAX_CANDIDATES:,} candidates, the most a "
                    f"reproduction runs (this one: {what}; nothing was run)",
                    source=e.source,
                )
            ) from None
        except ValidationError as exc:  # a step that does not divide its range, ...
            expected = getattr(exc, "expected", None) or str(exc)
            raise invalid(name, value, expected, source=e.source) from None
    # the values the later stages take, refused now rather than after Table 2 has run
    if quick:  # Table 1's synthetic logs are this long
        try:
            for model in model_names():
                experiment_samples(model, e.identification_duration)
        except ValidationError as exc:  # GridTooLargeError included: too many samples
            expected = getattr(exc, "expected", None) or str(exc)
            raise invalid(
                "quick.identification_duration",
                e.identification_duration,
                expected,
                source=e.source,
            ) from None
    for m in e.sensitivity["m"]:
        try:
            v.replace(m=m)
        except ValidationError as exc:  # m - X_udot = 0, a mass out of range
            what = f"{exc.field} = {exc.value}: expected {exc.expected}" if exc.expected else exc
            raise invalid(
                "sensitivity.m", m, f"a mass the vehicle takes (with it, {what})", source=e.source
            ) from None


def _reproduce(
    out: Path,
    v: Vehicle,
    *,
    quick: bool,
    progress: ProgressFn | None,
    eta: float,
    phi: float,
    dt: float,
    robust: bool,
    explain: bool | dict,
) -> dict:
    """:func:`reproduce` on the checked vehicle ``v``, its figures written as
    :func:`auvtune.plots.active_output` says."""
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    paper = paper_values()
    watch = Stopwatch()
    say = progress or (lambda stage, frac: None)

    beside = _compiling_beside(robust)
    say("Table 2: brute-force tunings", 0.0)
    db = out / "results.db"
    t2 = table2(v, db, quick=quick, eta=eta, phi=phi, dt=dt, progress=say)
    watch.lap("table 2 (tuning)")

    say("paper optima under our model", 0.0)
    po = paper_optimum_under_model(v, paper, dt=dt)
    causes = table2_causes(v, t2, po, paper, dt=dt)
    # Table 3 uses Table 2's optimised parameters. Surge and heading: the paper's optima
    # (valid designs here). Diving: the paper's optimum is degenerate under the design
    # checks, so our own optimum (integral reading, raw schedule) stands in; so does ours
    # for a subsystem whose design has fewer parameters on this vehicle than the paper's.
    own_key = reading_name("integral", False)
    p3, ours = {}, []
    for sub in ("surge", "heading"):
        mine = len(t2[sub]["readings"][own_key]["params"])
        if len(paper["table2"][sub]["params"]) == mine:
            p3[sub] = list(paper["table2"][sub]["params"])
        else:
            p3[sub] = list(t2[sub]["readings"][own_key]["params"])
            ours.append(sub)
    p3["diving"] = list(t2["diving"]["readings"][own_key]["params"])
    kept = [sub for sub in ("surge", "heading") if sub not in ours]
    note = (
        (f"{' and '.join(kept)}: the paper's Table 2 optima; " if kept else "")
        + f"diving: the paper's optimum {fmt_params(paper['table2']['diving']['params'])} "
        f"is refused by the design checks ({po['diving'].get('design')}), so our diving "
        f"optimum ({own_key}) is used"
        + "".join(
            f"; {sub}: this vehicle's design places {len(p3[sub])} eigenvalues, not the "
            f"paper's {len(paper['table2'][sub]['params'])}, so our optimum ({own_key}) is used"
            for sub in ours
        )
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
    fig2_path = figdir / "fig2_heading.png"
    fig2 = figure2(v, p3, fig2_path, eta=eta, phi=phi, dt=dt)
    watch.lap("fig. 2")

    say("sensitivity runs", 0.0)
    sen = sensitivity(v, p3, dt=dt)
    watch.lap("sensitivity")

    say("Table 1: identification", 0.0)
    # --quick: shorter experiments than each model's default
    t1 = reproduce_table1(seed=0, duration=experiment().identification_duration if quick else None)
    watch.lap("table 1 (identification)")

    rob = None
    if beside is not None:  # the kernels it compiles are the ones used from here on
        beside.join(COMPILE_WAIT)
        if beside.is_alive():
            beside.terminate()
    if robust:  # beyond the paper: reads the paper's part, changes nothing in it
        say("beyond the paper: robust tuning on T200 thrusters", 0.0)
        # its own database: results.db holds Table 2's trials only
        rob = robust_study(
            v, out / "robust.db", figdir, t2=t2, paper=paper, quick=quick, progress=say, dt=dt
        )
        watch.lap("robust tuning")
        say("beyond the paper: controllers that know the thrusters", 0.0)
        rob["controllers"] = controllers_study(
            v,
            v.with_thrusters(v.thrusters or default_model()),
            out / "robust.db",
            figdir,
            rob,
            t2=t2,
            paper_params={k: r["params"] for k, r in paper["table2"].items()},
            quick=quick,
            dt=dt,
        )
        watch.lap("controllers on real thrusters")

    ex = None
    if explain:  # which open assumptions explain Table 3 (data/explain.toml)
        say("explaining Table 3: the open assumptions", 0.0)
        grid = explain if isinstance(explain, dict) else None  # a grid of one's own
        ex = explain_table3(v, p3, grid=grid, dt=dt, progress=say, db=out / "explain.db")
        ex["db"] = "explain.db"
        watch.lap("explaining table 3")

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
            # what the run tried beside the paper: `auvtune report` renders under these again
            "settings": experiment().to_data(),
            "settings_changed": changed_fields(experiment()),
        },
        "paper": paper,
        "paper_raw_mean": paper_table3_mean(paper, "raw"),
        "table2": t2,
        "paper_optima": po,
        # eta and m (not in the paper) at which our error at its optimum equals its error
        "table2_causes": causes,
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
        "explanations": explanations(
            t3,
            t2,
            po,
            sen,
            paper,
            params=p3,
            reduced=tuple(sub for sub in ("heading", "diving") if smc_model(v, sub).reduced),
            causes=causes,
            m_w=v.M_w,
            h_depth=_depth_weight(v, p3["diving"]),
        ),
        "sensitivity": sen,
        "table1": t1,
        "robust": rob,
        "explain": ex,
    }
    watch.lap("findings")
    res["timing"] = dict(watch.stages)
    res["timing"]["total"] = watch.total
    # The report renders the detailed Table 3 cells; results.json keeps both views.
    view = dict(res)
    view["table3"] = t3
    _write_report(out, build_sections(view, {"fig2": fig2_path}))
    write_json(out / "results.json", res)
    return res


def _write_report(out: Path, sections: list[Section]) -> tuple[Path, Path]:
    md, page = out / "report.md", out / "report.html"
    # both rendered before either is written: a failure leaves the old pair as it was
    texts = {md: render_markdown(TITLE, sections, base=out), page: render_html(TITLE, sections)}
    for path, text in texts.items():
        # UTF-8 as every file auvtune reads and writes (report.html says so in its head)
        path.write_text(text, encoding="utf-8")
    return md, page


def render_report(out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` again from a reproduction's folder.

    Every number the report states is in the folder's ``results.json``, and every figure
    in ``figures/``: nothing is simulated. The tables, their formats and the sections'
    own text are this version's; the explanations, notes and findings are the run's, as
    results.json holds them. A folder written by this version comes out the same to the
    byte. Returns the two paths.
    """
    out = Path(out_dir)
    path = out / "results.json"
    if not path.is_file():
        raise invalid(
            "folder", str(out), "a folder auvtune reproduce wrote (it holds no results.json)"
        )
    try:
        res = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc).splitlines()[0]
        raise invalid("folder", str(out), f"a readable results.json ({why})") from None
    config = res.get("config") if isinstance(res, dict) else None
    made_by = config.get("version") if isinstance(config, dict) else None
    if made_by is None or "table3_detail" not in res:
        raise invalid("folder", str(out), "a results.json that auvtune reproduce wrote")
    try:
        # a folder from before the settings were recorded: the packaged ones
        recorded = config.get("settings")
        if "settings" in config and not isinstance(recorded, dict):
            raise invalid("config.settings", recorded, "a table")
        settings = experiment() if recorded is None else load_experiment(recorded)
    except ValidationError as exc:
        raise invalid(
            "folder", str(out), f"a results.json whose config.settings are valid ({exc})"
        ) from None
    try:
        with using_experiment(settings):
            sections = build_sections(
                dict(res, table3=res["table3_detail"]),
                {"fig2": out / "figures" / "fig2_heading.png"},
            )
    except (KeyError, TypeError, IndexError, ValueError, AttributeError) as exc:
        what = f"lacks {exc}" if isinstance(exc, KeyError) else f"holds a value it cannot ({exc})"
        raise invalid(
            "folder",
            str(out),
            f"results of a reproduction this version can render (written by auvtune "
            f"{made_by}; its results.json {what}; run auvtune reproduce again)",
        ) from None
    missing = [p for s in sections for _, p in s.images if not Path(p).is_file()]
    if missing:
        more = f", and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise invalid(
            "folder",
            str(out),
            f"the figures its report shows ({missing[0]} is missing{more}; run auvtune "
            "reproduce again)",
        )
    try:
        return _write_report(out, sections)
    except OSError as exc:
        raise invalid(
            "folder", str(out), f"a folder report.md and report.html can be written in ({exc})"
        ) from None
